"""Test helper: a bound SUB socket serviced by a thread, collecting raw messages."""

from __future__ import annotations

import threading
import time

import zmq


class Capture:
    """Collects raw messages on a bound SUB until ``stop`` (or ``eos_count`` end-of-stream markers).

    The socket is polled continuously from a thread, as a server would: a
    bound SUB only hands its subscriptions to a newly connected publisher
    while its owner services it.
    """

    def __init__(self, topics: tuple[bytes, ...] = (b"",), eos_count: int | None = None, rcvhwm: int = 100_000):
        self.messages: list[bytes] = []
        self._eos_left = eos_count
        self._stop = threading.Event()
        self._socket = zmq.Context.instance().socket(zmq.SUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.RCVHWM, rcvhwm)
        for topic in topics:
            self._socket.setsockopt(zmq.SUBSCRIBE, topic)
        self._socket.bind("tcp://127.0.0.1:*")
        self.endpoint = self._socket.getsockopt(zmq.LAST_ENDPOINT).decode()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        deadline = time.monotonic() + 20.0
        while not self._stop.is_set() and time.monotonic() < deadline:
            if not self._socket.poll(20):
                continue
            data = self._socket.recv()
            self.messages.append(data)
            if self._eos_left is not None and b"\xa3eos\xc3" in data:
                self._eos_left -= 1
                if self._eos_left == 0:
                    return

    def wait(self, timeout_s: float = 10.0) -> list[bytes]:
        """Wait for the end-of-stream count (or the timeout) and return what arrived."""
        self._thread.join(timeout_s)
        return self.messages

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._socket.close(linger=0)

    def __enter__(self) -> Capture:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
