"""Publishers: one XPUB socket each, sending protocol messages.

XPUB rather than PUB so a publisher sees subscriptions arrive and can wait
for its subscribers before the first message (ZeroMQ's "slow joiner": a
subscriber that connects just before a message misses it).  Like PUB, XPUB
drops messages silently once the send high-water mark is reached; receivers
count sequence gaps.  An unpaced replay (speed 0) is the exception: "as fast
as possible" means as fast as the subscribers' sockets take the frames, so it
waits at the high-water mark instead of dropping, for at most ``stall_ms`` per
message before it gives that message up (counted in ``dropped``; a few in a
row are warned of, and the recovery after them).  A
``tabow serve`` takes every frame off its socket into a bounded queue of its
own, so it never holds the publisher back: what it cannot recognise in time
it drops, oldest first (its health's ``overflow``).  Pace a replay (speed N)
into a server to keep every frame.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Iterator

import zmq

from .endpoints import bind as bind_endpoint, check_endpoint
from .handshakes import KeyRefusals
from .protocol import EndOfStream, FrameMessage, Message, decode, encode
from .sources import FrameSource

log = logging.getLogger(__name__)

# Messages in a row an unpaced replay gives up, each after waiting ``stall_ms``, before it says that its
# subscriber is not taking frames: a server that died leaves its queue full, and each frame then waits 2 s.
STALLS_SAID = 3
# The longest single wait of a paced replay, seconds; a longer pause is waited in such steps.  A wait of a
# frame at a tiny speed (1e-300) overflowed Event.wait and time.sleep.
MAX_PAUSE_S = 86400.0


class Publisher:
    """Owner of one XPUB socket that sends wire-protocol messages.

    Parameters
    ----------
    endpoint : str
        ZeroMQ endpoint; ``tcp://127.0.0.1:*`` with ``bind=True`` picks a free port
        (read it back from ``endpoint``).
    bind : bool
        Bind the endpoint (a server publishing results) or connect to it
        (a source feeding a server's bound SUB).
    sndhwm : int
        Send high-water mark; beyond it messages are dropped, memory stays bounded.
    linger_ms : int
        How long ``close`` may wait to flush queued messages: long enough that
        a finished replay is delivered, bounded so exit never hangs.
    context : zmq.Context, optional
        Defaults to the process-wide instance.
    stall_ms : int
        In an unpaced replay, how long one message may wait for a subscriber
        that is not taking frames before it is dropped.
    secure : callable, optional
        Called with the socket before its first bind or connect, e.g. a
        :class:`~tabow.engine.curve.ClientKeys`' ``secure`` to feed a CURVE server.
    immediate : bool
        Queue messages only for peers connected now (``ZMQ_IMMEDIATE``): a live
        source's frames are dropped while its server is away (restarting, say),
        instead of reaching the next server seconds late, all at once.

    A publisher with ``secure`` that connects watches its handshakes: a server that refuses its key is
    connected again after a back-off (:class:`~tabow.streamer.handshakes.KeyRefusals`), so allowing the key
    lets it in without a restart of the source; ``key_refused`` says whether the last try was refused.
    """

    def __init__(self, endpoint: str, bind: bool = False, sndhwm: int = 1000, linger_ms: int = 1000,
                 context: zmq.Context | None = None, stall_ms: int = 2000,
                 secure: Callable[[zmq.Socket], None] | None = None, immediate: bool = False):
        check_endpoint(endpoint)  # before the socket, so a refused endpoint leaves none open
        self._socket = (context or zmq.Context.instance()).socket(zmq.XPUB)
        if secure is not None:
            secure(self._socket)
        self._socket.setsockopt(zmq.IMMEDIATE, int(immediate))
        self._socket.setsockopt(zmq.LINGER, linger_ms)
        self._socket.setsockopt(zmq.SNDHWM, sndhwm)
        # Pass every subscription up, not only the first per topic, so each subscriber is seen.
        self._socket.setsockopt(zmq.XPUB_VERBOSE, 1)
        self.endpoints: list[str] = []
        self.subscriptions = 0
        self.sent = 0
        self.dropped = 0
        self.stall_ms = int(stall_ms)
        self._refusals: KeyRefusals | None = None
        self._next_look = 0.0
        self._poller = zmq.Poller()
        self._poller.register(self._socket, zmq.POLLIN)
        try:
            if secure is not None and not bind:
                self._refusals = KeyRefusals(self._socket)
                self._poller.register(self._refusals.monitors[0], zmq.POLLIN)
            self.connect(endpoint, bind)
        except BaseException:
            self.close()
            raise

    def connect(self, endpoint: str, bind: bool = False) -> str:
        """Bind or connect one more endpoint; returns it (resolved when bound)."""
        endpoint = check_endpoint(endpoint)
        if bind:
            bind_endpoint(self._socket, endpoint)
            endpoint = self._socket.getsockopt(zmq.LAST_ENDPOINT).decode()
        else:
            self._socket.connect(endpoint)
            if self._refusals is not None:
                self._refusals.connected(endpoint)
        self.endpoints.append(endpoint)
        return endpoint

    @property
    def endpoint(self) -> str:
        return self.endpoints[0]

    @property
    def key_refused(self) -> bool:
        """Whether a server this publisher connects to refused its CURVE key at the last try."""
        return self._refusals is not None and bool(self._refusals.refused)

    def _drain_subscriptions(self, timeout_ms: int) -> None:
        deadline = time.monotonic() + timeout_ms / 1000
        while True:
            left_ms = max(0.0, deadline - time.monotonic()) * 1000
            wait_ms = left_ms if self._refusals is None else self._refusals.wait_ms(left_ms)
            ready = dict(self._poller.poll(wait_ms))
            if self._refusals is not None:
                self._refusals.read_ready(ready)
            if self._socket in ready or wait_ms == left_ms:
                break
        if self._socket not in ready:
            return
        while True:
            try:
                event = self._socket.recv(zmq.NOBLOCK)
            except zmq.Again:
                return
            self.subscriptions += 1 if event[:1] == b"\x01" else -1

    def has_subscribers(self) -> bool:
        """Whether a subscriber is connected now (the subscriptions that came are counted first, not waited for)."""
        self._drain_subscriptions(0)
        return self.subscriptions > 0

    def wait_for_subscribers(self, n: int = 1, timeout_s: float = 5.0, stop: threading.Event | None = None) -> bool:
        """Block until ``n`` subscriptions have arrived; False if ``timeout_s`` passes first, or ``stop`` is set
        (looked at every 200 ms)."""
        deadline = time.monotonic() + timeout_s
        while self.subscriptions < n:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or (stop is not None and stop.is_set()):
                return False
            wait_s = remaining if stop is None else min(remaining, 0.2)
            self._drain_subscriptions(max(1, int(wait_s * 1000)))
        return True

    def send_bytes(self, data: bytes) -> None:
        """Send one already-encoded message (dropped at the high-water mark, or after waiting there)."""
        if self._refusals is not None and (now := time.monotonic()) >= self._next_look:
            self._refusals.read_ready()  # a send never waits on the monitor: one look a tenth of a second
            self._next_look = now + 0.1
        try:
            # Copied: for messages of a few hundred bytes a copy is cheaper than zero-copy's bookkeeping.
            self._socket.send(data)
        except zmq.Again:
            self.dropped += 1
            return
        self.sent += 1

    def wait_at_high_water_mark(self, wait: bool) -> None:
        """Wait (up to ``stall_ms`` per message) when a subscriber's queue is full, instead of dropping."""
        self._socket.setsockopt(zmq.XPUB_NODROP, int(wait))
        self._socket.setsockopt(zmq.SNDTIMEO, self.stall_ms if wait else -1)

    def publish(self, msg: Message) -> None:
        """Encode and send one protocol message."""
        self.send_bytes(encode(msg))

    def close(self) -> None:
        try:
            if self._refusals is not None:
                self._refusals.close()
        finally:
            self._socket.close()

    def __enter__(self) -> Publisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FramePublisher(Publisher):
    """Publishes frames into a recognition server's SUB socket (connects by default)."""

    def replay(self, source: Iterable[Message], speed: float | None = None,
               clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
               stop: threading.Event | None = None, wait_when_full: bool | None = None) -> int:
        """Send a source's messages paced by their capture times, until the source ends or ``stop`` is set.

        Parameters
        ----------
        source : iterable of messages
            Usually a :class:`~tabow.streamer.sources.FrameSource`.
        speed : float, optional
            1 real time, N times faster, 0 as fast as the subscribers take
            the messages; defaults to the source's own ``speed`` attribute
            (else 1).
        clock, sleep
            Monotonic clock and sleep, seconds.
        stop : threading.Event, optional
            Set (by another thread, or from a signal handler through
            :meth:`tabow.tools.stop_request.StopRequest.by_signal`) to stop early: each stream sent a frame
            and not yet its end gets an end-of-stream then, so that a server ends it at once instead of when
            it idles out.  While pacing, replay waits on it instead of calling ``sleep``, so a handler must
            not call a plain Event's ``set``: it can find the wait holding the event's lock, and hang.
        wait_when_full : bool, optional
            At a subscriber's high-water mark, wait (up to ``stall_ms`` a message) rather than drop; default
            only unpaced (``speed`` 0), so a replay as fast as possible loses nothing.  A live source, paced by
            its sensor, passes False: it must never stall for a server that is not taking frames.

        Returns
        -------
        int
            Number of messages sent (``dropped`` counts the others), the end-of-stream markers of a stop
            included.
        """
        speed = float(getattr(source, "speed", 1.0) if speed is None else speed)
        if speed < 0:
            raise ValueError(f"speed must be >= 0, got {speed}")
        waits = speed == 0 if wait_when_full is None else wait_when_full
        self.wait_at_high_water_mark(waits)
        stalls = _Stalls(self) if waits else None
        start = clock()
        first_t: float | None = None
        sent_before = self.sent
        pause = sleep if stop is None else stop.wait
        last: dict[bytes, bytes] = {}  # each topic's last message, kept only when a stop may come
        topic = b"\0"  # the last message's "<topic> ", so that a run of one stream's frames slices none
        for t, data in _wire_messages(source):
            if speed > 0 and t is not None:
                first_t = t if first_t is None else first_t
                due = start + (t - first_t) / speed
                while (delay := due - clock()) > 0 and not (stop is not None and stop.is_set()):
                    pause(min(delay, MAX_PAUSE_S))
            if stop is not None:
                if stop.is_set():
                    self._end_streams(last.values())
                    break
                if not data.startswith(topic):
                    topic = data[:data.find(b" ") + 1]
                last[topic] = data
            self.send_bytes(data)
            if stalls is not None:
                stalls.look()
        self.wait_at_high_water_mark(False)
        if self.dropped:
            log.warning("replay to %s: %d messages dropped by subscribers that stalled", self.endpoints, self.dropped)
        log.debug("replayed %d messages to %s", self.sent - sent_before, self.endpoints)
        return self.sent - sent_before

    def _end_streams(self, last_messages: Iterable[bytes]) -> None:
        """An end-of-stream for each stream whose last message sent was a frame."""
        for data in last_messages:
            msg = decode(data)
            if isinstance(msg, FrameMessage):
                self.publish(EndOfStream(msg.stream, msg.seq + 1))


class _Stalls:
    """Says, once, when a replay waiting at its subscribers' high-water mark has given up :data:`STALLS_SAID`
    messages in a row (the subscriber takes none: a server gone, or stuck), and again when one gets through;
    until now a replay into a dead server went on for hours without a word, and said so only at its end."""

    def __init__(self, publisher: Publisher) -> None:
        self._publisher = publisher
        self._dropped = publisher.dropped
        self._in_a_row = 0

    def look(self) -> None:
        """Look at the message just sent."""
        dropped, self._dropped = self._publisher.dropped - self._dropped, self._publisher.dropped
        if dropped:
            self._in_a_row += dropped
            if self._in_a_row == STALLS_SAID:
                log.warning("replay to %s: the subscriber is not taking frames (%d in a row waited %d ms each "
                            "and were dropped): has the server stopped? Still trying", self._publisher.endpoints,
                            self._in_a_row, self._publisher.stall_ms)
            return
        if self._in_a_row >= STALLS_SAID:
            log.warning("replay to %s: the subscriber takes frames again, after %d dropped",
                        self._publisher.endpoints, self._in_a_row)
        self._in_a_row = 0


def _wire_messages(source: Iterable[Message]) -> Iterator[tuple[float | None, bytes]]:
    """``(capture time or None, bytes)`` of each message: a FrameSource's own encoding, else one encode each."""
    if isinstance(source, FrameSource):
        return source.encoded()
    return ((msg.t if isinstance(msg, FrameMessage) else None, encode(msg)) for msg in source)
