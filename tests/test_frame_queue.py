"""The server's frame queue: bounded, in arrival order, overflowing on the stream with the most frames queued."""

from __future__ import annotations

import random
from collections import Counter

import pytest

from tabow.engine.frame_queue import END_MARK, FrameQueue


def message(stream: str, n: int, end: bool = False) -> bytes:
    return f"frame.{stream} ".encode() + (END_MARK if end else b"\x00") + n.to_bytes(4, "big")


@pytest.mark.parametrize("size, max_ends, pops, empties", [(20, 5, 0.3, False), (20, 5, 0.48, True),
                                                          (6, 30, 0.45, True)])
def test_random_traffic_keeps_order_bounds_and_drops_from_the_most_queued_stream(size, max_ends, pops, empties):
    # Queues that empty and overflow again and again: a short queue is a plain deque, a longer one accounts
    # for its streams, and a drop is due only in the second.
    rng = random.Random(3)
    queue, kept, emptied, drops = FrameQueue(size=size, max_ends=max_ends), [], 0, 0
    for n in range(20000):
        if rng.random() < pops and kept:
            emptied += len(kept) == 1
            assert queue.popleft()[1] == kept.pop(0)
            continue
        stream = rng.choice("abcdefgh" if rng.random() < 0.7 else "a")  # stream a floods now and then
        data = message(stream, n, end=rng.random() < 0.02)
        frames = Counter(d.split(b" ")[0] for d in kept if END_MARK not in d)
        dropped = queue.append(float(n), data)
        drops += dropped
        after = [d for _, d in queue]
        assert dropped == (len(after) == len(kept))
        if dropped:
            gone = [d for d in kept + [data] if d not in after]
            assert len(gone) == 1
            if END_MARK in gone[0]:
                assert gone[0] == next(d for d in kept + [data] if END_MARK in d)  # the oldest end
            else:
                key = gone[0].split(b" ")[0]
                counts = frames + Counter([data.split(b" ")[0]] if END_MARK not in data else [])
                assert counts[key] == max(counts.values())
                assert gone[0] == next(d for d in kept if d.split(b" ")[0] == key and END_MARK not in d)
        kept = after
        assert len(queue) == len(kept)
        assert sum(END_MARK not in d for d in kept) <= size and sum(END_MARK in d for d in kept) <= max_ends
    assert (emptied > 10) == empties and drops > 10


def test_a_flood_beside_a_thousand_queued_streams_drops_its_own_frames_from_a_compact_queue():
    # Each drop had scanned every stream queued and the queue from its head (a fuzzer's thousand topics made
    # every message of a flood cost a thousand steps); now dropped entries are swept out as they pile up.
    queue = FrameQueue(size=1000, max_ends=64)
    for k in range(1000):
        queue.append(0.0, message(f"s{k}", 0))
    for n in range(5000):
        assert queue.append(0.0, message("flood", n))
    assert len(queue) == 1000 and len(queue._items) <= 2 * 1000 + 64
    assert [d for _, d in queue][:999] == [message(f"s{k}", 0) for k in range(1, 1000)]
