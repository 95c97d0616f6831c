"""A tabow server's results and health, as a Python program receives them.

One SUB socket connected to a server's results endpoint; every message it takes is decoded and validated
by the wire protocol (:func:`~tabow.streamer.protocol.decode_with_payload`). A message that is not protocol v1 (another
program on the port, a newer server) is counted and handed to ``on_skip``, never raised, so a consumer
keeps going::

    with ResultSubscriber("tcp://127.0.0.1:5556") as results:
        while (delivery := results.receive(timeout_ms=5000)) is not None:
            if isinstance(delivery.message, ResultMessage):
                print(delivery.message.stream, delivery.message.label)

``docs/consumer.py`` does the same with pyzmq and msgpack alone, for programs that do not import tabow.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import zmq

from .endpoints import check_endpoint
from .handshakes import HandshakeWatch, KeyRefusals
from .protocol import HEALTH_TOPIC, RESULT_PREFIX, HealthMessage, ProtocolError, ResultMessage, decode_with_payload

log = logging.getLogger(__name__)

SkipHandler = Callable[[str, ProtocolError], None]


@dataclass(frozen=True)
class Delivery:
    """One message a server published.

    Attributes
    ----------
    topic : str
        ``result.<stream>`` or ``health``.
    message : ResultMessage or HealthMessage
        The message, validated.
    payload : dict
        Its msgpack map as sent (for printing or forwarding it whole).
    """

    topic: str
    message: ResultMessage | HealthMessage
    payload: dict[str, Any]


def sub_socket(context: zmq.Context | None, topics: Sequence[str], rcvhwm: int) -> zmq.Socket:
    """A SUB socket of ``context`` (None: the process-wide one) subscribed to ``topics``, with no linger and a
    receive high-water mark of ``rcvhwm`` messages."""
    if isinstance(topics, (str, bytes)):  # taken a character at a time, "r" alone matches every result
        raise TypeError(f"topics is the string {topics!r}; give a sequence of topics, e.g. ({topics!r},)")
    sock = (context or zmq.Context.instance()).socket(zmq.SUB)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVHWM, rcvhwm)
    for topic in topics:
        sock.setsockopt(zmq.SUBSCRIBE, topic.encode("ascii"))
    return sock


def arrivals(poller: zmq.Poller, sock: zmq.Socket, timeout_ms: float | None,
             watch: HandshakeWatch | KeyRefusals | None = None) -> Iterator[bytes]:
    """Raw messages of ``sock`` (registered with ``poller``) as they come, until ``timeout_ms`` have passed
    since the call (None: no limit).  A receiver that refuses some goes on with the next; however many
    arrive, the wait ends on time, so a flood of garbage cannot hold a caller that polls in slices.
    ``watch``'s monitors, registered with ``poller`` too, are read as they become ready (and a
    :class:`KeyRefusals`' retries made as they fall due)."""
    deadline = None if timeout_ms is None else time.monotonic() + timeout_ms / 1000.0
    while True:
        left = None if deadline is None else max(0.0, deadline - time.monotonic()) * 1000.0
        wait = left if not isinstance(watch, KeyRefusals) else watch.wait_ms(left)
        ready = dict(poller.poll(wait))
        if watch is not None:
            watch.read_ready(ready)
        if sock in ready:
            yield sock.recv()
        elif not ready and wait == left:  # the caller's time is up, not a retry's
            return
        if deadline is not None and time.monotonic() >= deadline:
            return


def _log_skip(topic: str, error: ProtocolError) -> None:
    log.warning("skipped a message on %r that is not wire protocol v1 (%s)", topic, error)


class ResultSubscriber:
    """Results and health of a tabow server, decoded and validated.

    Parameters
    ----------
    endpoint : str
        The server's results endpoint (``tabow serve --results``), connected to, so the subscriber
        reconnects to a restarted server.
    topics : sequence of str
        Subscription prefixes: ``result.`` (every stream), ``result.<stream> `` (one: without the trailing space
        every stream whose name begins so), ``health``.
    rcvhwm : int
        Receive high-water mark of this socket's own queue.  It does not make a slow consumer read the newest
        results: the kernel's socket buffers and the server's send queue (1000 messages) hold thousands more,
        so after a stall it reads the oldest held, and what came once they were full was lost.  A consumer that
        wants the latest only reads everything waiting and keeps the last of each stream.
    context : zmq.Context, optional
        Defaults to the process-wide instance.
    secure : callable, optional
        Called with the socket before it connects, e.g. a :class:`~tabow.engine.curve.ClientKeys`'
        ``secure`` for a server with ``--curve-keys``.  A server that refuses the key is connected again
        after a back-off (:class:`~tabow.streamer.handshakes.KeyRefusals`), so allowing the key there lets
        this subscriber in; ``key_refused`` says whether the last try was refused.
    on_skip : callable, optional
        Called with the topic and the :class:`ProtocolError` of each message that is not a v1 result or
        health; default: a logged warning.

    Attributes
    ----------
    counters : Counter
        ``received``, ``results``, ``health``, ``skipped`` and ``skipped.<reason>``.
    """

    def __init__(self, endpoint: str, topics: Sequence[str] = (RESULT_PREFIX, HEALTH_TOPIC), *, rcvhwm: int = 1000,
                 context: zmq.Context | None = None, secure: Callable[[zmq.Socket], None] | None = None,
                 on_skip: SkipHandler | None = None):
        self.endpoint = check_endpoint(endpoint)
        self.counters: Counter[str] = Counter()
        self._on_skip = on_skip or _log_skip
        self._socket = sub_socket(context, topics, rcvhwm)
        self._refusals: KeyRefusals | None = None
        self._poller = zmq.Poller()
        self._poller.register(self._socket, zmq.POLLIN)
        try:
            if secure is not None:
                secure(self._socket)
                self._refusals = KeyRefusals(self._socket)
                self._refusals.connected(self.endpoint)
                self._poller.register(self._refusals.monitors[0], zmq.POLLIN)
            self._socket.connect(endpoint)
        except BaseException:
            self.close()
            raise

    @property
    def key_refused(self) -> bool:
        """Whether the server refused this subscriber's CURVE key at the last try."""
        return self._refusals is not None and bool(self._refusals.refused)

    def receive(self, timeout_ms: float | None = None) -> Delivery | None:
        """The next result or health message; None once ``timeout_ms`` pass without one (None: no limit).

        Skipped messages do not end the wait.
        """
        for data in arrivals(self._poller, self._socket, timeout_ms, self._refusals):
            delivery = self._take(data)
            if delivery is not None:
                return delivery
        return None

    def _take(self, data: bytes) -> Delivery | None:
        self.counters["received"] += 1
        try:
            message, topic, payload = decode_with_payload(data)
            if not isinstance(message, (ResultMessage, HealthMessage)):
                raise ProtocolError("topic", f"a {topic!r} message is neither a result nor health")
        except ProtocolError as exc:
            self.counters["skipped"] += 1
            self.counters[f"skipped.{exc.reason}"] += 1
            self._on_skip(data.partition(b" ")[0].decode("ascii", errors="replace"), exc)
            return None
        kind = "results" if isinstance(message, ResultMessage) else "health"
        self.counters[kind] += 1
        return Delivery(topic, message, payload)

    def __iter__(self) -> Iterator[Delivery]:
        """Every message as it comes, without end: the caller breaks out (a socket has one owner, so another
        thread cannot close it under a waiting loop)."""
        while True:
            delivery = self.receive()
            if delivery is not None:
                yield delivery

    def close(self) -> None:
        try:
            if self._refusals is not None:
                self._refusals.close()
        finally:
            self._socket.close()

    def __enter__(self) -> ResultSubscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
