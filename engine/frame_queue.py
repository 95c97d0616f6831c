"""The server's queue of messages waiting to be recognised, and who pays when it overflows.

A server that falls behind (a replay at ``--speed 0``, a starved CPU) must drop frames to stay live.
Dropping the oldest message of the whole queue made the streams pay by where their frames sat in a
source's bursts: one publisher sending 200 streams in a fixed order lost the last streams of each burst
for seconds at a time, some of them ended as idle while still in view, and the rest lost nothing; one
fast source starved every other stream.  Here the stream with the most frames queued loses its oldest,
so a flood pays for itself and every stream keeps a share of the queue.  Ends of stream are kept, so a
stream still ends at once.

A drop costs O(1) however many streams are queued (a fuzzer's topics are as many as its messages): each
stream's entries sit in a deque of their own, a dropped entry is marked and skipped when the queue's head
reaches it, and the streams are bucketed by how many frames they have queued.  That bookkeeping cost a
server keeping up about 1.3 us a message against 0.1 us for a plain deque (a scratch timing), so it is
kept only while it can matter: a queue too short for any drop to be due is a plain deque, and takes on
the streams' accounts when it grows past that, until it empties.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator

from tabow.streamer.protocol import MAX_TOPIC_BYTES

# An end of stream's msgpack key "eos" and its true (a frame holds them only by chance, in its joints' bytes).
END_MARK = b"\xa3eos\xc3"


def stream_key(data: bytes) -> bytes:
    """The topic a message was published under (``frame.<stream>``), without decoding it."""
    end = data.find(b" ", 0, MAX_TOPIC_BYTES)
    return data[:end] if end >= 0 else data[:MAX_TOPIC_BYTES]


class FrameQueue:
    """Undecoded messages in arrival order, bounded, overflowing fairly.

    Parameters
    ----------
    size : int
        Frames held; one more drops the oldest frame of the stream with the most frames queued.
    max_ends : int
        Ends of stream held beyond ``size`` (a live stream sends one at a time); past it the oldest end goes.
    """

    def __init__(self, size: int, max_ends: int) -> None:
        self.size = int(size)
        self.max_ends = int(max_ends)
        # Entries are [arrival, data, key, alive] lists, shared by the queue and their stream's deque; key None
        # marks an end of stream.
        self._items: deque[list] = deque()
        self._by_key: dict[bytes | None, deque[list]] = {}
        self._buckets: dict[int, dict[bytes, None]] = {}  # frames queued -> the streams with that many
        self._most = 0
        self._alive = 0
        self._n_ends = 0
        # Up to this many messages no drop can be due, frames or ends: they wait in arrival order alone.
        self._plain: deque[tuple[float, bytes]] = deque()
        self._plain_up_to = min(self.size, self.max_ends)
        self._fair = False

    def __len__(self) -> int:
        return self._alive if self._fair else len(self._plain)

    def __iter__(self) -> Iterator[tuple[float, bytes]]:
        """The queued (arrival, message) pairs, oldest first."""
        if not self._fair:
            return iter(self._plain)
        return ((arrival, data) for arrival, data, _, alive in self._items if alive)

    def append(self, arrival: float, data: bytes) -> bool:
        """Queue a message; whether an older one was dropped to make room."""
        if not self._fair:
            if len(self._plain) < self._plain_up_to:
                self._plain.append((arrival, data))
                return False
            self._fair = True
            for queued in self._plain:
                self._append_fairly(*queued)
            self._plain.clear()
        return self._append_fairly(arrival, data)

    def popleft(self) -> tuple[float, bytes]:
        if not self._fair:
            return self._plain.popleft()
        while not self._items[0][3]:
            self._items.popleft()
        entry = self._items.popleft()
        self._by_key[entry[2]].popleft()
        self._forget(entry[2])
        if not self._alive:
            self._items.clear()
            self._fair = False
        return entry[0], entry[1]

    def _append_fairly(self, arrival: float, data: bytes) -> bool:
        key = None if END_MARK in data else stream_key(data)
        entry = [arrival, data, key, True]
        self._items.append(entry)
        self._by_key.setdefault(key, deque()).append(entry)
        self._alive += 1
        if key is None:
            self._n_ends += 1
        else:
            self._move(key, len(self._by_key[key]) - 1)
        if self._n_ends > self.max_ends:
            self._drop(None)
        elif self._alive - self._n_ends > self.size:
            self._drop(next(iter(self._buckets[self._most])))
        else:
            return False
        if len(self._items) > 2 * self._alive + 64:  # dropped entries far from the head: sweep them out
            self._items = deque(entry for entry in self._items if entry[3])
        return True

    def _drop(self, key: bytes | None) -> None:
        """Drop the oldest message under ``key`` (None: the oldest end of stream)."""
        self._by_key[key].popleft()[3] = False
        self._forget(key)

    def _forget(self, key: bytes | None) -> None:
        """One message under ``key`` left the queue."""
        self._alive -= 1
        if key is None:
            self._n_ends -= 1
        else:
            self._move(key, len(self._by_key[key]) + 1)
        if not self._by_key[key]:
            del self._by_key[key]

    def _move(self, key: bytes, was: int) -> None:
        """Rebucket ``key``, which had ``was`` frames queued and has as many as its deque holds now."""
        now = len(self._by_key.get(key, ()))
        if was:
            bucket = self._buckets[was]
            del bucket[key]
            if not bucket:
                del self._buckets[was]
        if now:
            self._buckets.setdefault(now, {})[key] = None
        if now > self._most:
            self._most = now
        while self._most and self._most not in self._buckets:
            self._most -= 1
