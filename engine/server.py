"""The recognition server: skeleton frames in over ZeroMQ, results and health out (DESIGN §6).

One thread owns both sockets and runs one poller loop:

- it drains the SUB socket (bound; sources connect their PUB to it) into a
  bounded queue, stamping each message's arrival time; when the recogniser
  falls behind, the oldest queued frames go (counted as ``overflow``; the
  stream then sees a sequence gap);
- it decodes, validates and recognises the queued frames in arrival order,
  publishing each decision on the PUB socket at once (``latency_ms`` is frame
  arrival to publish);
- between batches it expires idle streams and sends the ``health`` counters
  once per interval.

ZeroMQ's I/O thread buffers incoming messages without the GIL, so a second
Python thread would add only hand-offs and GIL contention to every frame's
latency.  No message can stop the loop: every undecodable or invalid one,
and every one beyond a :class:`~tabow.engine.limits.ServerLimits` bound, is
counted by reason and logged at a limited rate.  With CURVE keys both
sockets are CURVE servers and only the clients whose public keys are listed
are admitted; :meth:`RecognitionServer.reload_keys` reads the list again.
"""

from __future__ import annotations

import gc
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zmq

from tabow.streamer.endpoints import bind, check_endpoint, warn_if_exposed
from tabow.streamer.handshakes import HandshakeWatch
from tabow.streamer.stream_rules import REORDER_FRAMES
from tabow.streamer.protocol import (
    FRAME_PREFIX,
    MAX_TOPIC_BYTES,
    EndOfStream,
    FrameMessage,
    HealthMessage,
    ProtocolError,
    decode,
    encode_health,
    encode_result,
    split_topic,
)

from .curve import ServerKeys
from .frame_queue import FrameQueue
from .limits import ServerLimits, window_bytes
from .recognizer import Engine
from .shared_names import SharedNames

logger = logging.getLogger(__name__)

_FRAME_TOPIC = FRAME_PREFIX.encode("ascii")
# Ends of stream a full queue keeps beyond one per live stream.
_KEPT_ENDS = 64

# Streams the stream limit names in the log as it first refuses each (a fuzzer's names are not kept forever).
_NAMED_REFUSALS = 1000

# Frames recognised between two drains of the socket.
_BATCH = 64

# Frame rates whose window memory is remembered (sources send one rate each, a fuzzer any).
_MAX_CACHED_RATES = 256

# How long a socket unbound to cut its peers off may take to bind its address again (libzmq closes the
# listener on its I/O thread, so the first bind can find the port still held).
_REBIND_S = 2.0


@dataclass(frozen=True)
class KeyChange:
    """What reading the allowed client keys again changed, by key name (``clients/NAME.key``)."""

    added: tuple[str, ...]
    removed: tuple[str, ...]
    replaced: tuple[str, ...]  # the same name, another public key

    @property
    def cuts(self) -> bool:
        """Whether a client admitted before may be refused now, so connected peers must handshake again."""
        return bool(self.removed or self.replaced)

    def describe(self) -> str:
        """``added a, b; removed c`` or ``no change``."""
        parts = [f"{what} {', '.join(names)}" for what, names in
                 (("added", self.added), ("removed", self.removed), ("replaced", self.replaced)) if names]
        return "; ".join(parts) or "no change"


class RateLimitedLog:
    """Log each kind of problem at most once per ``interval_s``, saying how many were suppressed."""

    def __init__(self, log: logging.Logger, interval_s: float = 10.0, level: int = logging.WARNING) -> None:
        self.log = log
        self.interval_s = interval_s
        self.level = level
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def __call__(self, key: str, message: str, *args: Any) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -float("inf")) < self.interval_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return
        suppressed = self._suppressed.pop(key, 0)
        self._last[key] = now
        suffix = f" ({suppressed} more since last report)" if suppressed else ""
        self.log.log(self.level, message + suffix, *args)


class RecognitionServer:
    """Recognise every stream published to ``frames_endpoint``; publish results on ``results_endpoint``.

    Parameters
    ----------
    bundle : ModelBundle or LiveModel
        Trained models.
    frames_endpoint : str
        Where the SUB socket binds (``tcp://127.0.0.1:*`` picks a free port;
        see :attr:`frames_address`).
    results_endpoint : str
        Where the PUB socket binds (results and health).
    idle_s : float
        Streams silent this long are expired.
    health_interval_s : float
        Period of the ``health`` message.
    hwm : int
        ZeroMQ receive/send high-water mark of each socket.
    queue_size : int
        Bound of the queue of frames waiting to be recognised.
    linger_ms : int
        How long closing the PUB socket may wait to flush results.
    poll_ms : int
        Poll timeout: the longest the loop takes to notice ``stop()``.
    limits : ServerLimits, optional
        Message size, stream count and per-stream window memory bounds.
    curve_keys : str, Path or ServerKeys, optional
        Key directory (see :mod:`tabow.engine.curve`): authenticate and
        encrypt both sockets.  Without it, an endpoint that is not loopback is
        bound with a warning: anyone who reaches it can inject frames and read results.
    freeze_gc : bool
        Freeze the process's objects from the garbage collector once the model is loaded (and again after
        each reload), as ``tabow serve`` does: a full collection walking numba, LLVM and the model stalled
        the loop for milliseconds.  Off by default, since a program embedding the server has objects of its
        own, whose cycles would then never be collected.
    **recognizer_options
        Passed to each :class:`~tabow.engine.recognizer.StreamRecognizer`.  The bundle's own serving
        settings are not read here: :func:`tabow.models.serving.served` gives the bundle and options that
        serve it as ``tabow serve`` does.
        ZeroMQ delivers one publisher's messages in order, so a seq going
        backwards means the source restarted: the server ends the old stream
        (its open segment ends, its windows and smoothed label go) before the
        new frames start a fresh one, counted as ``source_restarts``.
    """

    def __init__(
        self,
        bundle: Any,
        frames_endpoint: str = "tcp://127.0.0.1:5555",
        results_endpoint: str = "tcp://127.0.0.1:5556",
        idle_s: float = 10.0,
        health_interval_s: float = 1.0,
        hwm: int = 1000,
        queue_size: int = 1000,
        linger_ms: int = 200,
        poll_ms: int = 100,
        limits: ServerLimits | None = None,
        curve_keys: str | Path | ServerKeys | None = None,
        freeze_gc: bool = False,
        **recognizer_options: Any,
    ) -> None:
        # Each failed later with a socket error naming no parameter, or ran and dropped every frame, or spun.
        for name, value, ok, want in (
                ("health_interval_s", health_interval_s, math.isfinite(health_interval_s) and health_interval_s > 0,
                 "finite seconds > 0"),
                ("hwm", hwm, hwm >= 0, ">= 0 messages (0: no limit)"),
                ("queue_size", queue_size, queue_size >= 1, ">= 1 frame"),
                ("linger_ms", linger_ms, linger_ms >= 0, ">= 0 ms"), ("poll_ms", poll_ms, poll_ms >= 1, ">= 1 ms")):
            if not ok:
                raise ValueError(f"{name} must be {want}, got {value}")
        self.frames_endpoint = check_endpoint(frames_endpoint)
        self.results_endpoint = check_endpoint(results_endpoint)
        self.health_interval_s = float(health_interval_s)
        self.hwm = int(hwm)
        self.linger_ms = int(linger_ms)
        self.poll_ms = int(poll_ms)
        self.limits = limits or ServerLimits()
        self.curve = ServerKeys.load(curve_keys) if isinstance(curve_keys, (str, Path)) else curve_keys
        self._window_shape = _window_shape(bundle, recognizer_options)
        check_window_memory(bundle, self.limits, **recognizer_options)
        self.engine = Engine(bundle, idle_s=idle_s, **recognizer_options)
        self.engine.warm_up()
        # Everything loaded so far (numba, LLVM, the model) lives as long as the server: a full
        # collection that walked it all stalled the loop for milliseconds (the e2e tail), and
        # frozen objects are never walked again.
        self.freeze_gc = bool(freeze_gc)
        if self.freeze_gc:
            gc.freeze()
        self._window_bytes: dict[float, int] = {}
        self._expiry_s = min(self.engine.idle_s / 2, 0.25)
        self.frames_address: str | None = None
        self.results_address: str | None = None
        self.queue_size = int(queue_size)
        self._frames = FrameQueue(self.queue_size, self.limits.max_streams + _KEPT_ENDS)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._bound = threading.Event()
        self._errors: list[BaseException] = []
        self._received = 0
        self._overflow = 0
        self._published = 0
        self._unsent = 0
        self._source_restarts = 0
        self._last_seq: dict[str, int] = {}
        self._shared_names = SharedNames()
        self._decode_errors: dict[str, int] = {}
        self._latency_sum_ms = 0.0
        self._latency_n = 0
        self._started: float | None = None
        self._watch: HandshakeWatch | None = None
        self._held_slots: dict[str, float] = {}  # stream -> until when a reload holds its slot (_slot_for)
        self._refused_names: set[str] = set()  # streams the stream limit refused, each named once in the log
        self._warn = RateLimitedLog(logger)
        self._pending: tuple[Any, dict[str, Any]] | None = None
        self._reloads = 0
        self._reloads_refused = 0
        self._auth: Any = None  # the running authenticator (a ThreadAuthenticator), under _lock
        self._allowed: dict[str, bytes] = {}  # the client keys it admits, by name
        self._cut_peers = False  # the loop's next turn makes every peer handshake again

    def stop(self) -> None:
        """Ask the loop to finish; safe from any thread or a signal handler."""
        self._stop.set()

    def reload(self, bundle: Any, **recognizer_options: Any) -> None:
        """Serve ``bundle`` with ``recognizer_options`` (as the constructor's) from the loop's next turn.

        Safe from any thread; the sockets, their peers and the counters stay.  Every stream ends (its open
        segment's end is published) and starts afresh under the new model with its next frame.  A model the
        engine or the window-memory limit refuses is logged and counted (``reloads_refused``), and the
        running one stays.  A later call before the loop's turn replaces an earlier one.
        """
        with self._lock:
            self._pending = (bundle, recognizer_options)

    def reload_counts(self) -> tuple[int, int]:
        """Models taken and reloads refused since start (``health``'s ``reloads``, ``reloads_refused``), without
        building the whole payload: a reloader waits on them."""
        with self._lock:
            return self._reloads, self._reloads_refused

    def refuse_reload(self, reason: str) -> None:
        """Count (``reloads_refused``) and log a reload refused before it reached :meth:`reload`: a model file
        that no longer reads, say.  The running model stays."""
        with self._lock:
            self._reloads_refused += 1
        logger.info("reload refused, the running model stays: %s", reason)

    def reload_keys(self) -> KeyChange | None:
        """Read the allowed client keys (``clients/`` of the key folder) again and admit only those from now on.

        Safe from any thread.  ZAP runs only at a handshake, so when a key was removed or replaced the loop's
        next turn unbinds both sockets and binds them again: every connected peer is cut off and reconnects
        (about 0.1 s; results published meanwhile are lost to it, a live source's frames too), and a revoked
        one is refused.  If an address cannot be bound again within 2 s (another process took the port in
        between) the server stops with that error rather than serve on without the socket.  A socket bound
        as ``ipc://*`` is not cut (its path cannot be bound again), and a warning says so.

        Returns
        -------
        KeyChange or None
            The names added, removed and replaced; None without CURVE keys or while the server does not run
            (the next run reads the folder anyway).

        Raises
        ------
        FormatError
            Naming the folder or a key file that does not read; the clients allowed so far stay.
        """
        if self.curve is None:
            return None
        allowed = self.curve.allowed_clients()
        with self._lock:
            if self._auth is None:
                return None
            before, self._allowed = self._allowed, allowed
            self._auth.configure_curve(domain="*", location=str(self.curve.clients_dir))
            change = KeyChange(tuple(sorted(allowed.keys() - before.keys())),
                               tuple(sorted(before.keys() - allowed.keys())),
                               tuple(sorted(n for n in allowed.keys() & before.keys() if allowed[n] != before[n])))
            self._cut_peers = self._cut_peers or change.cuts
        logger.info("client keys in %s read again: %s", self.curve.clients_dir, change.describe())
        return change

    def run(self) -> None:
        """Serve until :meth:`stop` (or SIGINT/SIGTERM when called from the main thread)."""
        restore = on_stop_signals(lambda _: self.stop())
        # A stop asked for before this run began is kept (the flag is cleared as a run ends): clearing it here
        # raced a stop() from the thread that started this one.  The last run's failures are not this one's.
        self._errors.clear()
        try:
            self._warn_if_exposed()
            with zmq.Context() as context, ExitStack() as stack:
                if self.curve is not None:
                    allowed = self.curve.allowed_clients()
                    auth = self.curve.authenticator(context)
                    stack.callback(self._stop_authenticator, auth)
                    with self._lock:
                        self._auth, self._allowed = auth, allowed
                frames = stack.enter_context(self._socket(context, zmq.SUB, self.frames_endpoint, 0))
                results = stack.enter_context(self._socket(context, zmq.PUB, self.results_endpoint, self.linger_ms))
                self._watch = HandshakeWatch({"frames": frames, "results": results}, curve=self.curve is not None)
                stack.callback(self._watch.close, [frames, results])
                self.frames_address = frames.getsockopt_string(zmq.LAST_ENDPOINT)
                self.results_address = results.getsockopt_string(zmq.LAST_ENDPOINT)
                # The counters carry on over runs, so uptime does too (a fall in it says they restarted).
                if self._started is None:
                    self._started = time.monotonic()
                self._bound.set()
                self._loop(frames, results)
        except BaseException as exc:  # raised to the caller; kept for serve_in_thread, whose caller reads errors
            self._errors.append(exc)
            raise
        finally:
            # The signal handlers go first: a second Ctrl-C inside Event.clear would set it on its own lock.
            restore()
            self._bound.clear()
            self._stop.clear()

    def _stop_authenticator(self, auth: Any) -> None:
        with self._lock:
            self._auth = None
        auth.stop()

    def _cut_off_peers(self, frames: zmq.Socket, results: zmq.Socket) -> None:
        """Unbind both sockets and bind them again, so every peer handshakes again under the keys allowed now
        (a revoked client's connection outlived its key: ZAP runs only at a handshake)."""
        with self._lock:
            self._cut_peers = False
        self._drain(frames)  # what came before the cut is taken, not lost with the connections
        for sock, endpoint, address in ((frames, self.frames_endpoint, self.frames_address),
                                        (results, self.results_endpoint, self.results_address)):
            if endpoint == "ipc://*":
                # libzmq deletes the folder it made for a wildcard ipc path as the socket unbinds: the path
                # could not be bound again and the server stopped.  Its peers keep their connections.
                logger.warning("%s (bound as ipc://*) cannot be bound again at the same path: its connected "
                               "clients keep their connections under the keys they had until the server restarts",
                               address)
                continue
            sock.unbind(address)
            deadline = time.monotonic() + _REBIND_S
            while True:
                try:
                    bind(sock, address)
                    break
                except zmq.ZMQError as exc:
                    if exc.errno != zmq.EADDRINUSE or time.monotonic() > deadline:
                        raise
                    time.sleep(0.01)
        logger.info("every peer cut off to handshake again under the client keys allowed now")

    def _loop(self, frames: zmq.Socket, results: zmq.Socket) -> None:
        poller = zmq.Poller()
        for sock in (frames, *self._watch.monitors):
            poller.register(sock, zmq.POLLIN)
        now = time.monotonic()
        next_expiry, next_health = now + self._expiry_s, now + self.health_interval_s
        while not self._stop.is_set():
            if self._cut_peers:
                self._cut_off_peers(frames, results)
            if self._pending is not None:
                for decision in self._apply_reload():
                    self._send_decision(results, time.monotonic(), decision, timed=False)
            wait_s = 0.0 if self._frames else min(self.poll_ms / 1000, next_expiry - now, next_health - now)
            ready = dict(poller.poll(max(0, int(wait_s * 1000))))
            if frames in ready:
                self._drain(frames)
            if any(monitor in ready for monitor in self._watch.monitors):
                with self._lock:
                    self._watch.read_ready(ready)
            # A bounded batch between drains: new arrivals are seen (and overflow counted) while
            # a backlog is worked off, and expiry and health keep their schedule.
            batch = [self._frames.popleft() for _ in range(min(len(self._frames), _BATCH))]
            for arrival, msg in self._deciding_first(batch):
                for decision in self._recognise(arrival, msg):
                    self._send_decision(results, arrival, decision)
            now = time.monotonic()
            if now >= next_expiry:
                # Expire before the next frames, so a stream resuming after a long pause starts fresh.
                with self._lock:
                    expired = self.engine.expire(now)
                    self._last_seq = {s: q for s, q in self._last_seq.items() if s in self.engine.streams}
                    self._shared_names.retain(self.engine.streams)
                for decision in expired:
                    self._send_decision(results, now, decision, timed=False)
                next_expiry = now + self._expiry_s
            if now >= next_health:
                results.send(encode_health(HealthMessage(self.health())))
                next_health = now + self.health_interval_s
        self._end_on_stop(results)

    def _end_on_stop(self, results: zmq.Socket) -> None:
        """End every live stream, so no subscriber is left holding a segment the server will never end, and
        say the final counts; the results socket's linger gives them time to leave."""
        with self._lock:
            ended = self.engine.end_all()
            self._last_seq.clear()
        now = time.monotonic()
        for decision in ended:
            self._send_decision(results, now, decision, timed=False)
        results.send(encode_health(HealthMessage(self.health())))
        logger.info("stopped: %d open segments ended", len(ended))

    def _apply_reload(self) -> list[Any]:
        """Take the pending model (see :meth:`reload`); returns the ended streams' decisions."""
        with self._lock:
            (bundle, options), self._pending = self._pending, None
            before, self._window_shape = self._window_shape, _window_shape(bundle, options)
            live = list(self.engine.streams)
            try:
                check_window_memory(bundle, self.limits, **options)
                ended = self.engine.replace_model(bundle, **options)
            except Exception as exc:  # noqa: BLE001 - whatever the new model breaks, the running one stays
                self._window_shape = before
                self._reloads_refused += 1
                logger.error("reload refused, the running model stays: %s: %s", type(exc).__name__, exc)
                return []
            self._window_bytes.clear()
            self._last_seq.clear()
            until = time.monotonic() + self.engine.idle_s
            self._held_slots = {stream: until for stream in live}
            # The old model's cycles are frozen with the rest, or tracked since the last freeze: one
            # collection (about 80 ms, once per reload) frees them before the new model is frozen, so
            # reloads do not pile frozen garbage up.
            if self.freeze_gc:
                gc.unfreeze()
                gc.collect()
                gc.freeze()
            self._reloads += 1
        logger.info("reloaded: %d classes, layout %s; %d open segments ended", len(bundle.classes),
                    bundle.input_layout, len(ended))
        return ended

    def _drain(self, frames: zmq.Socket) -> None:
        # Bounded, so that a flood faster than recv cannot keep the loop from recognising.
        for _ in range(self.queue_size + _BATCH):
            try:
                data = frames.recv(zmq.NOBLOCK)
            except zmq.Again:
                return
            self._received += 1
            self._enqueue(time.monotonic(), data)

    @contextmanager
    def serve_in_thread(self, timeout_s: float = 10.0) -> Iterator[RecognitionServer]:
        """Run the server in a background thread while the block runs; sockets are bound on entry."""
        # The block starts a run of its own: a stop or error left from before it must not end or fail it (run()
        # called as a thread's target keeps a stop asked for before it began, as that races the thread's start).
        self._stop.clear()
        self._errors.clear()
        thread = threading.Thread(target=self._run_quietly, name="tabow-server", daemon=True)
        thread.start()
        if not self.wait_bound(timeout_s):
            self.stop()
            thread.join(timeout_s)
            if not thread.is_alive():  # it ended; a thread still starting keeps the stop and ends when it binds
                self._stop.clear()
            raise RuntimeError(f"server did not start: {self._errors[0] if self._errors else 'timeout'}")
        try:
            yield self
        finally:
            self.stop()
            thread.join(timeout_s)
            if thread.is_alive():
                raise RuntimeError("server loop did not stop")

    def health(self) -> dict[str, Any]:
        """Current counters (the payload of the ``health`` message)."""
        with self._lock:
            counters = self.engine.counters()
            decode_errors = dict(self._decode_errors)
            refused = dict(self._watch.counts) if self._watch is not None else {}
        reasons = counters["invalid_reasons"]
        for reason, count in decode_errors.items():
            reasons[reason] = reasons.get(reason, 0) + count
        counters["invalid"] += sum(decode_errors.values())
        counters.update(
            rejected=sum(decode_errors.values()),
            received=self._received,
            overflow=self._overflow,
            source_restarts=self._source_restarts,
            shared_name_frames=self._shared_names.dropped_frames,
            shared_name_ends=self._shared_names.dropped_ends,
            reloads=self._reloads,
            reloads_refused=self._reloads_refused,
            published=self._published,
            unsent=self._unsent,
            queue_depth=len(self._frames),
            latency_ms_mean=self._latency_sum_ms / self._latency_n if self._latency_n else 0.0,
            uptime_s=0.0 if self._started is None else time.monotonic() - self._started,
            refused_handshakes=refused,
        )
        return counters

    @property
    def errors(self) -> list[BaseException]:
        """Failures that stopped a thread of the last run (empty while healthy)."""
        return list(self._errors)

    def wait_bound(self, timeout_s: float) -> bool:
        """Wait until both sockets are bound; False on timeout or when the server failed."""
        deadline = time.monotonic() + timeout_s
        while not self._bound.wait(0.05):
            if self._errors or time.monotonic() > deadline:
                return False
        return not self._errors

    def _run_quietly(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # noqa: BLE001 - kept in self._errors for the thread's owner
            # No caller sees this thread's exception: the log is where a server dying mid-run shows.
            logger.error("server stopped: %s", exc, exc_info=logger.isEnabledFor(logging.DEBUG))

    def _stream_window_bytes(self, fps: float) -> int:
        """Memory of one stream's windows at ``fps``, the ensemble members' included."""
        return _shape_bytes(self._window_shape, fps)

    def _warn_if_exposed(self) -> None:
        if self.curve is None:
            # Each socket's own exposure: the frames socket takes frames, the results socket gives results out.
            warn_if_exposed(self.frames_endpoint, logger, "inject frames (the frames socket)")
            warn_if_exposed(self.results_endpoint, logger, "read its results and health (the results socket)")

    def _socket(self, context: zmq.Context, kind: int, endpoint: str, linger_ms: int) -> zmq.Socket:
        sock = context.socket(kind)
        sock.setsockopt(zmq.LINGER, linger_ms)
        sock.setsockopt(zmq.RCVHWM if kind == zmq.SUB else zmq.SNDHWM, self.hwm)
        if self.curve is not None:
            self.curve.secure(sock)
        if kind == zmq.SUB:
            sock.setsockopt(zmq.MAXMSGSIZE, self.limits.socket_max_bytes)
            # Every topic, not only frame.: a sender's topic typo is then counted and logged (topic), where
            # ZeroMQ's own filter dropped its every message unseen.
            sock.setsockopt(zmq.SUBSCRIBE, b"")
        try:
            bind(sock, endpoint)
        except zmq.ZMQError:
            sock.close(0)
            raise
        return sock

    def _enqueue(self, arrival: float, data: bytes) -> None:
        # A live consumer wants the newest frames: the oldest of the most queued stream goes.
        if self._frames.append(arrival, data):
            self._overflow += 1
            self._warn("overflow", "recogniser behind: frame queue full, dropping the oldest frames of the streams "
                       "with the most queued")

    def _deciding_first(self, batch: list[tuple[float, bytes]]) -> list[tuple[float, FrameMessage | EndOfStream]]:
        """The batch's valid messages, those of streams about to decide first (each stream's order kept).

        Sixteen streams' frames arrive as one burst; a frame that decides would
        otherwise wait for every frame queued ahead of it (about 1.6 ms of the
        burst on a slow 2-core machine) before its own result.
        """
        decoded = [(arrival, msg) for arrival, msg in ((a, self._decoded(data)) for a, data in batch)
                   if msg is not None]
        # From the first end of stream on, arrival order: an end moved ahead freed its slot for a refused
        # stream's frame that came after frames refused before it.
        ahead = next((k for k, (_, msg) in enumerate(decoded) if isinstance(msg, EndOfStream)), len(decoded))
        head, rest = decoded[:ahead], decoded[ahead:]
        with self._lock:
            urgent = {msg.stream for _, msg in head if self.engine.due(msg)}
        if not urgent:
            return decoded
        return [item for item in head if item[1].stream in urgent] + \
            [item for item in head if item[1].stream not in urgent] + rest

    def _decoded(self, data: bytes) -> FrameMessage | EndOfStream | None:
        """The frame or end-of-stream in ``data``; None (counted, logged) for anything else."""
        if not data.startswith(_FRAME_TOPIC):
            try:
                split_topic(data)  # no topic at all (a multipart message's payload part) is told so
            except ProtocolError as exc:
                self._count_decode_error(exc.reason, str(exc))
                return None
            topic = bytes(data[:MAX_TOPIC_BYTES]).partition(b" ")[0]
            shown = repr(topic[:40]) + ("..." if len(topic) > 40 else "")
            self._count_decode_error("topic", f"topic {shown} is not frame.<stream>: this socket takes frames")
            return None
        try:
            return decode(data, max_size=self.limits.max_message_bytes)  # a frame. topic: a frame or its end
        except ProtocolError as exc:
            self._count_decode_error(exc.reason, str(exc))
            return None

    def _recognise(self, arrival: float, msg: FrameMessage | EndOfStream) -> list[Any]:
        """Recognise one decoded message; returns the decisions it caused (the old stream's end first)."""
        decisions = []
        if self._shared_names.is_other_source(msg.stream, msg.seq, arrival, end=isinstance(msg, EndOfStream)):
            return decisions
        if isinstance(msg, FrameMessage):
            if not self._within_limits(msg):
                return []
            with self._lock:
                ended = self.engine.end_if_idle(msg.stream, arrival)
            if ended is not None:
                self._last_seq.pop(msg.stream, None)
                decisions.append(ended)
            decisions += self._end_if_restarted(msg)
            if msg.stream not in self.engine.streams:
                logger.info("stream %s: first frame, seq %d, layout %s at %g fps", msg.stream, msg.seq, msg.layout,
                            msg.fps)
        else:
            logger.info("stream %s: end of stream before seq %d", msg.stream, msg.seq)
            self._last_seq.pop(msg.stream, None)
            self._shared_names.forget(msg.stream)
        try:
            with self._lock:
                decision = self.engine.process(msg)
        except Exception as exc:  # noqa: BLE001 - one bad frame must not stop the server
            logger.debug("frame of stream %s failed", msg.stream, exc_info=True)
            self._count_decode_error("internal-error", f"{type(exc).__name__}: {exc}")
            return decisions
        if decision is not None:
            decisions.append(decision)
        return decisions

    def _end_if_restarted(self, msg: FrameMessage) -> list[Any]:
        """End a stream whose seq went back further than a late frame's would, so nothing of the old source
        leaks into the new one; a frame at most ``REORDER_FRAMES`` behind the newest is out of order, which
        the stream counts and drops."""
        last = self._last_seq.get(msg.stream)
        if last is None or msg.seq >= last - REORDER_FRAMES:
            self._last_seq[msg.stream] = msg.seq if last is None else max(last, msg.seq)
            return []
        logger.info("stream %s restarted (seq %d after %d): ending the old stream", msg.stream, msg.seq, last)
        self._source_restarts += 1
        self._last_seq[msg.stream] = msg.seq
        with self._lock:
            decision = self.engine.end(msg.stream, last + 1, "restart")
        return [] if decision is None else [decision]

    def _within_limits(self, msg: FrameMessage) -> bool:
        """False (counted and logged) when the frame would open a stream too many or too large windows."""
        need = self._window_bytes.get(msg.fps)
        if need is None:
            need = self._stream_window_bytes(msg.fps)
            if len(self._window_bytes) < _MAX_CACHED_RATES:
                self._window_bytes[msg.fps] = need
        if need > self.limits.max_window_bytes:
            self._count_decode_error("window-memory", f"stream {msg.stream!r} at {msg.fps:g} fps needs {need} "
                                     f"bytes of windows > {self.limits.max_window_bytes}")
            return False
        if msg.stream not in self.engine.streams and not self._slot_for(msg.stream):
            self._count_decode_error("stream-limit", f"stream {msg.stream!r} refused: "
                                     f"{self.limits.max_streams} streams are live")
            if len(self._refused_names) < _NAMED_REFUSALS and msg.stream not in self._refused_names:
                # The rate-limited line names one stream of many: an operator needs to know which cameras wait.
                self._refused_names.add(msg.stream)
                logger.warning("stream %r waits for a slot: %d streams are live (tabow serve --max-streams)",
                               msg.stream, self.limits.max_streams)
            return False
        return True

    def _slot_for(self, stream: str) -> bool:
        """Whether a stream not live may start: under the stream limit, counting the slots a reload holds for
        the streams it ended, each until the stream comes back (it takes its own) or its idle time passes, so
        a reload at the limit does not hand the people being followed over to those refused."""
        now = time.monotonic()
        for name in [name for name, until in self._held_slots.items() if until < now]:
            del self._held_slots[name]
        if self._held_slots.pop(stream, None) is not None:
            return True
        return len(self.engine.streams) + len(self._held_slots) < self.limits.max_streams

    def _count_decode_error(self, reason: str, detail: str) -> None:
        with self._lock:
            self._decode_errors[reason] = self._decode_errors.get(reason, 0) + 1
        self._warn(reason, "rejected message: %s", detail)

    def _send_decision(self, sock: zmq.Socket, arrival: float, decision: Any, timed: bool = True) -> None:
        """Publish ``decision``'s results; ``timed``: it answers a message that arrived at ``arrival``, whose
        latency counts in ``latency_ms_mean`` (the ends of expiry, reload and stop answer none)."""
        latency_ms = (time.monotonic() - arrival) * 1000.0
        for message in decision.to_messages(latency_ms):
            try:
                data = encode_result(message)
            except ProtocolError as exc:
                # A result no receiver could decode is the engine's fault, not the stream's: say it, go on.
                self._unsent += 1
                self._warn("unsent", "result of stream %s not sent: %s", message.stream, exc)
                continue
            sock.send(data)
            self._published += 1
        if timed:
            self._latency_sum_ms += latency_ms
            self._latency_n += 1




def check_window_memory(bundle: Any, limits: ServerLimits | None = None, **options: Any) -> None:
    """Refuse a model whose windows no stream could have within ``limits`` (ValueError: what ``tabow serve``
    says), and warn when a stream at the model's own frame rate would be refused (its windows grow with the
    rate a stream claims).  ``options`` are the server's recognizer options (window lengths, members)."""
    limit = (limits or ServerLimits()).max_window_bytes
    shape = _window_shape(bundle, options)

    def need(fps: float) -> int:
        return _shape_bytes(shape, fps)

    if need(1.0) > limit:
        windows = " + ".join(f"{len(lengths)} of {n_words} words" for n_words, lengths in shape)
        raise ValueError(f"the model's windows ({windows}) need {need(1.0) / 2**20:.3g} MiB a "
                         f"stream, over the limit of {limit / 2**20:.3g} MiB: every frame would be refused "
                         "(ServerLimits.max_window_bytes; tabow serve --max-window-mib)")
    if need(bundle.fps) > limit:
        logger.warning("streams at the model's %g fps need %.3g MiB of windows, over the limit of %.3g MiB: "
                       "their frames will be refused (tabow serve --max-window-mib)", bundle.fps,
                       need(bundle.fps) / 2**20, limit / 2**20)


def _window_shape(bundle: Any, options: dict[str, Any]) -> tuple[tuple[int, tuple[float, ...]], ...]:
    """Per model whose windows every stream keeps, its word count and window lengths (an ensemble's members
    follow every stream with windows of their own codebooks and, unless the options give lengths, their
    own bundles' lengths)."""
    given = options.get("window_lengths_s")
    models = (bundle, *options.get("members", ()))
    return tuple((m.n_words, tuple(given or m.window_lengths_s)) for m in models)


def _shape_bytes(shape: tuple[tuple[int, tuple[float, ...]], ...], fps: float) -> int:
    """Memory of one stream's windows at ``fps`` (see :func:`_window_shape`)."""
    return sum(window_bytes(n_words, lengths, fps) for n_words, lengths in shape)


def on_stop_signals(action: Callable[[int], None], hangup: bool = False) -> Callable[[], None]:
    """Make SIGINT and SIGTERM (and with ``hangup`` SIGHUP: a terminal closed, an ssh session dropped) call
    ``action`` with the signal's number instead of raising or killing; returns what restores them.

    ``tabow serve`` leaves SIGHUP out: to a server it is the request to reload its model.  Only the main
    thread may set handlers: called from another (a server in a thread, a test running the CLI), it leaves
    them as they are.  ``action`` runs in the handler, between two bytecodes of the main thread: it must not
    take a lock that thread may hold (``Event.set`` of an event the thread waits on; use
    :meth:`tabow.tools.stop_request.StopRequest.by_signal`)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    signals = (signal.SIGINT, signal.SIGTERM) + ((signal.SIGHUP,) if hangup and hasattr(signal, "SIGHUP") else ())
    previous = {sig: signal.signal(sig, lambda signum, _: action(signum)) for sig in signals}

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    return restore
