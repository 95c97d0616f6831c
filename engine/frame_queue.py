"""The server's queue of messages waiting to be recognised, and who pays when it overflows.

A server that falls behind (a replay at ``--speed 0``, a starved CPU) must drop frames to stay live.
Dropping the oldest message of the whole queue made the streams pay by where their frames sat in a
source's bursts: one publisher sending 200 streams in a fixed order lost the last streams of each burst
for seconds at a time, some of them ended as idle while still in view, and the rest lost nothing; one
fast source starved every other stream.  Here the stream with the most frames queued loses its oldest,
so a flood pays for itself and every stream keeps a share of the queue.  Ends of stream are kept, so a
stream still ends at once.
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
        self._items: deque[tuple[float, bytes, bytes | None]] = deque()  # (arrival, data, key; None: an end)
        self._counts: dict[bytes, int] = {}
        self._n_ends = 0

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[tuple[float, bytes]]:
        """The queued (arrival, message) pairs, oldest first."""
        return ((arrival, data) for arrival, data, _ in self._items)

    def append(self, arrival: float, data: bytes) -> bool:
        """Queue a message; whether an older one was dropped to make room."""
        key = None if END_MARK in data else stream_key(data)
        self._items.append((arrival, data, key))
        if key is None:
            self._n_ends += 1
        else:
            self._counts[key] = self._counts.get(key, 0) + 1
        if self._n_ends > self.max_ends:
            self._drop(None)
            return True
        if len(self._items) - self._n_ends > self.size:
            self._drop(max(self._counts, key=self._counts.__getitem__))
            return True
        return False

    def popleft(self) -> tuple[float, bytes]:
        arrival, data, key = self._items.popleft()
        self._forget(key)
        return arrival, data

    def _drop(self, key: bytes | None) -> None:
        """Drop the oldest message under ``key`` (None: the oldest end of stream)."""
        for k, item in enumerate(self._items):
            if item[2] == key:
                del self._items[k]
                self._forget(key)
                return

    def _forget(self, key: bytes | None) -> None:
        if key is None:
            self._n_ends -= 1
            return
        left = self._counts[key] - 1
        if left:
            self._counts[key] = left
        else:
            del self._counts[key]
