"""``tabow bench fuzz`` and ``tabow bench soak``: a live server under hostile and long-running input.

The fuzz run fires random and mutated messages at a server on loopback, checks
that every message was received and every reject counted, then replays a
valid stream and checks its results equal those of a fresh engine fed the
same frames.  The soak run starts ``tabow serve`` as its own process, feeds
it S streams at F Hz for M minutes and samples the server's resident memory;
its verdict, like the fuzz run's, is ``ok``: the server lived, took every
frame, and its memory grew within the bar.  A server that dies mid-run ends
the run, whose report holds what was measured until then.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import msgpack
import numpy as np
import zmq

from tabow.engine.recognizer import Engine
from tabow.engine.server import RecognitionServer, check_window_memory
from tabow.streamer.clip import Clip
from tabow.streamer.errors import FormatError
from tabow.streamer.protocol import (
    FRAME_PREFIX, HEALTH_TOPIC, RESULT_PREFIX, EndOfStream, FrameMessage, ProtocolError, ResultMessage, decode, encode,
    encode_eos, encode_frame,
)
from tabow.streamer.subscriber import ResultSubscriber

from . import arguments

if TYPE_CHECKING:
    from tabow.models.bundle import ModelBundle

logger = logging.getLogger(__name__)

LOOPBACK = "tcp://127.0.0.1:*"
CHUNK = 500
NASTY = [b"", b"nan", b"inf", b"\x00", b"\xff", b"\xc1", b"\xdf\xff\xff\xff\xff", b"\xc6\x7f\xff\xff\xff", b" "]
FIELD_VALUES = [None, True, -1, 0, 1, 2**63, -2**63, 1e308, float("nan"), float("inf"), "", "kinect-v1", "coco-17",
                "cam/0", b"", b"\0" * 240, b"\0" * 12, [], {}, [1, 2], {"a": 1}]


def quick_bundle(layout: str = "kinect-v1", seed: int = 3):
    """A small model trained on generated motion, for runs that are given no model."""
    from tabow.streamer.generated import MotionGenerator
    from tabow.tools.training import TrainConfig, train_bundle

    clips = MotionGenerator(layout, seed=seed).library(n_per_class=3, n_subjects=2)
    config = TrainConfig(n_words=32, n_components=10, window_lengths_s=(1.0, 2.0), window_hop_s=0.5)
    config.dnpdl = {"max_iter": 5}
    return train_bundle(clips, config)


def check_clip(bundle, seed: int = 17, segments: int = 4) -> Clip:
    """A generated continuous stream in the model's layout and frame rate."""
    from tabow.streamer.generated import MotionGenerator

    return MotionGenerator(bundle.input_layout, fps=bundle.fps, seed=seed).stream(n_segments=segments)


def clip_frames(clip: Clip, stream: str, start_seq: int = 0) -> list[FrameMessage]:
    return [FrameMessage(stream, start_seq + k, k / clip.fps, clip.layout, p, clip.fps)
            for k, p in enumerate(clip.positions)]


def result_key(msg: ResultMessage) -> tuple:
    """What a result must reproduce exactly: seq, label, window and event (not timing)."""
    return msg.seq, msg.label, tuple(msg.window), msg.event


def reference_results(bundle, frames: list[FrameMessage], **options) -> list[tuple]:
    """:func:`result_key` of every result a fresh engine gives for ``frames``: what a clean server must answer."""
    engine = Engine(bundle, **options)
    out = []
    for frame in [*frames, EndOfStream(frames[-1].stream, frames[-1].seq + 1)]:
        decision = engine.process(frame, now=0.0)
        if decision is not None:
            out += [result_key(m) for m in decision.to_messages()]
    return out


class FuzzMessages:
    """Random, mutated and structurally random wire messages, from one seed.

    Parameters
    ----------
    seeds : list of bytes
        Valid encoded messages to mutate.
    seed : int
        Random seed; the same seed gives the same messages.
    """

    def __init__(self, seeds: list[bytes], seed: int = 0) -> None:
        self.seeds = seeds
        self.rng = np.random.default_rng(seed)

    def __iter__(self) -> Iterator[bytes]:
        makers = (self.random_bytes, self.mutated, self.mutated, self.random_map)
        while True:
            yield makers[self.rng.integers(len(makers))]()

    def random_bytes(self) -> bytes:
        prefix = [b"", b"frame.", b"frame.cam/0 ", b"result.x ", b"health "][self.rng.integers(5)]
        return prefix + self.rng.bytes(int(self.rng.integers(0, 600)))

    def mutated(self) -> bytes:
        data = bytearray(self.seeds[self.rng.integers(len(self.seeds))])
        for _ in range(int(self.rng.integers(1, 5))):
            at = int(self.rng.integers(len(data))) if data else 0
            op = self.rng.integers(4)
            if op == 0 and data:
                data[at] ^= 1 << int(self.rng.integers(8))
            elif op == 1:
                del data[at:]
            elif op == 2:
                data[at:at] = NASTY[self.rng.integers(len(NASTY))]
            else:
                del data[at:at + int(self.rng.integers(1, 32))]
        return bytes(data)

    def random_map(self) -> bytes:
        keys = ["v", "stream", "seq", "t", "layout", "joints", "conf", "fps", "eos", "label", "window", "counters"]
        chosen = self.rng.choice(keys, size=int(self.rng.integers(1, len(keys))), replace=False)
        payload = {str(k): FIELD_VALUES[self.rng.integers(len(FIELD_VALUES))] for k in chosen}
        payload.setdefault("v", 1)
        return b"frame.cam/0 " + msgpack.packb(payload, use_bin_type=True)


def expected_outcome(data: bytes) -> str:
    """How a server must treat ``data``: ``rejected``, ``frame`` or ``eos``."""
    if not data.startswith(FRAME_PREFIX.encode("ascii")):
        return "rejected"  # a result or health decodes, but is no frame
    try:
        msg = decode(data)
    except ProtocolError:
        return "rejected"
    if isinstance(msg, FrameMessage):
        return "frame"
    return "eos" if isinstance(msg, EndOfStream) else "rejected"


@dataclass
class FuzzReport:
    """What a live fuzz run sent, what the server counted, and whether a valid stream still came out right."""

    sent: int = 0
    expected_rejected: int = 0
    expected_frames: int = 0
    expected_eos: int = 0
    received: int = 0
    rejected: int = 0
    limit_rejected: int = 0
    engine_frames: int = 0
    shared_name_frames: int = 0
    overflow: int = 0
    server_errors: int = 0
    reasons: dict[str, int] = field(default_factory=dict)
    check_results: int = 0
    check_mismatches: int = 0
    elapsed_s: float = 0.0

    @property
    def ok(self) -> bool:
        counted = self.rejected - self.limit_rejected == self.expected_rejected
        # A fuzzed seq may read as another source's line under the stream's name: dropped and counted.
        framed = self.engine_frames + self.limit_rejected + self.shared_name_frames == self.expected_frames
        delivered = self.received == self.sent
        return (self.server_errors == 0 and delivered and self.overflow == 0 and counted
                and framed and self.check_results > 0 and self.check_mismatches == 0)


def wait_until(condition: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


# Deep queues on the harnesses' own sockets: what they send or receive is never dropped on their side.
QUEUE = 100_000


def frame_publisher(context: zmq.Context, address: str) -> zmq.Socket:
    """A PUB socket connected to a server's frames endpoint."""
    sock = context.socket(zmq.PUB)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.SNDHWM, QUEUE)
    sock.connect(address)
    return sock


def _collect(results: ResultSubscriber, stop: threading.Event, out: list[ResultMessage]) -> None:
    while not stop.is_set():
        delivery = results.receive(timeout_ms=50)
        if delivery is not None:
            out.append(delivery.message)


def _connect(pub: zmq.Socket, server: RecognitionServer, timeout_s: float = 10.0) -> int:
    """Send probes until the server counts one (ZeroMQ's slow joiner); returns the probes it received."""
    deadline = time.monotonic() + timeout_s
    while server.health()["received"] == 0:
        if time.monotonic() > deadline:
            raise RuntimeError("server never received a probe")
        pub.send(b"frame.probe not-msgpack")
        time.sleep(0.05)
    time.sleep(0.2)  # a probe still in flight lands before the count is read
    return server.health()["received"]


def _fire(pub: zmq.Socket, server: RecognitionServer, messages: Iterator[bytes], n: int,
          report: FuzzReport, progress: Callable[[str], None]) -> None:
    """Send ``n`` fuzz messages in chunks, letting the server drain each so no frame is dropped for speed."""
    for start in range(0, n, CHUNK):
        for _ in range(min(CHUNK, n - start)):
            data = next(messages)
            outcome = expected_outcome(data)
            report.expected_rejected += outcome == "rejected"
            report.expected_frames += outcome == "frame"
            report.expected_eos += outcome == "eos"
            pub.send(data)
            report.sent += 1
        if not wait_until(lambda: server.health()["received"] == report.sent and server.health()["queue_depth"] == 0,
                          30.0):
            raise RuntimeError(f"server stopped receiving: {server.health()['received']} of {report.sent}")
        if (start // CHUNK) % 20 == 0:
            progress(f"fuzz: {start + min(CHUNK, n - start)} of {n} messages sent")


def run_fuzz(bundle, n_messages: int, seed: int = 0, idle_s: float = 1.0,
             progress: Callable[[str], None] = logger.info) -> FuzzReport:
    """Fuzz a live server on loopback, then check a valid stream; see :class:`FuzzReport`."""
    clip = check_clip(bundle, seed + 17)
    frames = clip_frames(clip, "fuzz-check/0")
    seeds = [encode(f) for f in clip_frames(clip, "cam/0")[:50]] + [encode_eos(EndOfStream("cam/0", 50))]
    report = FuzzReport()
    start = time.perf_counter()
    server = RecognitionServer(bundle, LOOPBACK, LOOPBACK, idle_s=idle_s, poll_ms=20)
    results: list[ResultMessage] = []
    stop = threading.Event()
    with zmq.Context() as context, server.serve_in_thread():
        sub = ResultSubscriber(server.results_address, (RESULT_PREFIX,), rcvhwm=QUEUE, context=context)
        pub = frame_publisher(context, server.frames_address)
        collector = threading.Thread(target=_collect, args=(sub, stop, results), daemon=True)
        collector.start()
        try:
            report.sent = report.expected_rejected = _connect(pub, server)
            _fire(pub, server, iter(FuzzMessages(seeds, seed)), n_messages, report, progress)
            # Fuzzed streams must expire before the check, so it cannot be refused by the stream limit.
            wait_until(lambda: server.health()["streams"] == 0, 10 * idle_s + 5)
            _replay(pub, server, frames, clip.fps, report)
        finally:
            stop.set()
            collector.join(5.0)
            sub.close()
            pub.close()
        _fill_counters(report, server.health(), len(server.errors))
    _compare(report, [result_key(r) for r in results if r.stream == "fuzz-check/0"], reference_results(bundle, frames))
    report.elapsed_s = time.perf_counter() - start
    return report


def _replay(pub: zmq.Socket, server: RecognitionServer, frames: list[FrameMessage], fps: float,
            report: FuzzReport) -> None:
    ends = server.health()["ends"]
    for frame in frames:
        pub.send(encode_frame(frame))
        time.sleep(0.25 / fps)
    pub.send(encode_eos(EndOfStream(frames[0].stream, frames[-1].seq + 1)))
    report.sent += len(frames) + 1
    report.expected_frames += len(frames)
    report.expected_eos += 1
    if not wait_until(lambda: server.health()["ends"] > ends, 30.0):
        raise RuntimeError("the check stream never ended")
    time.sleep(0.3)  # the last results are still on their way to the subscriber


def _fill_counters(report: FuzzReport, health: dict, errors: int) -> None:
    reasons = dict(health["invalid_reasons"])
    report.received = health["received"]
    report.rejected = health["rejected"]
    report.limit_rejected = reasons.get("stream-limit", 0) + reasons.get("window-memory", 0)
    report.engine_frames = health["frames"]
    report.shared_name_frames = health["shared_name_frames"]
    report.overflow = health["overflow"]
    report.server_errors = errors
    report.reasons = reasons


def _compare(report: FuzzReport, results: list[tuple], reference: list[tuple]) -> None:
    report.check_results = len(results)
    report.check_mismatches = sum(a != b for a, b in zip(results, reference)) + abs(len(results) - len(reference))


# The hardening issue's bar: a server's resident memory grows by at most this much over a 30-minute soak.
SOAK_GROWTH_BAR_MB = 5.0


@dataclass
class SoakReport:
    """Resident memory of a server process over a long run, with its frame counters.

    ``server_exit`` and ``died_after_s`` are set when the server process died mid-run: the samples and
    counters are then those measured until its death.
    """

    minutes: float
    streams: int
    hz: float
    sent: int = 0
    samples: list[tuple[float, float]] = field(default_factory=list)
    rss_start_mb: float = 0.0
    rss_end_mb: float = 0.0
    rss_max_mb: float = 0.0
    growth_mb: float = 0.0
    health: dict = field(default_factory=dict)
    server_exit: int | None = None
    died_after_s: float | None = None

    @property
    def lost(self) -> int:
        """Frames sent that the server's engine never took (queue overflow, the sockets, a dead server)."""
        return self.sent - int(self.health.get("frames", 0))

    @property
    def ok(self) -> bool:
        """The server lived through the run, took every frame in order, and its memory grew within the bar."""
        h = self.health
        return (self.server_exit is None and bool(self.samples) and bool(h) and self.lost == 0
                and h.get("overflow", 0) == 0 and h.get("dropped", 0) == 0
                and self.growth_mb <= SOAK_GROWTH_BAR_MB)


def rss_mb(pid: int) -> float | None:
    """Resident set size of process ``pid`` in MiB; None once it has none (exited, a zombie, or gone)."""
    try:
        with open(f"/proc/{pid}/status") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except FileNotFoundError:
        pass
    return None


def _free_endpoint() -> str:
    with zmq.Context() as context, context.socket(zmq.PUB) as sock:
        sock.setsockopt(zmq.LINGER, 0)
        sock.bind(LOOPBACK)
        return sock.getsockopt_string(zmq.LAST_ENDPOINT)


def start_server(model: Path, idle_s: float = 10.0, max_streams: int | None = None) -> tuple[subprocess.Popen, str, str]:
    """``tabow serve`` as a child process on two free loopback ports (its default stream limit unless given),
    stopped by Linux if this process dies first."""
    from .workers import dying_with_this_process

    frames, results = _free_endpoint(), _free_endpoint()
    limit = [] if max_streams is None else ["--max-streams", str(max_streams)]
    process = subprocess.Popen([sys.executable, "-m", "tabow.tools.cli", "serve", "--model", str(model),
                                "--frames", frames, "--results", results, "--idle", str(idle_s), *limit],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               preexec_fn=dying_with_this_process())
    return process, frames, results


class HealthWatch:
    """The latest ``health`` counters of a server, read by a thread from its results socket."""

    def __init__(self, context: zmq.Context, endpoint: str) -> None:
        self.latest: dict = {}
        self._stop = threading.Event()
        self._health = ResultSubscriber(endpoint, (HEALTH_TOPIC,), context=context)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            delivery = self._health.receive(timeout_ms=100)
            if delivery is not None:
                self.latest = delivery.message.counters

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._health.close()


def _soak_clips(bundle, streams: int) -> list[Clip]:
    """One generated clip per stream, looped by the soak run."""
    return [check_clip(bundle, seed=100 + s, segments=3) for s in range(streams)]


def run_soak(model: Path, minutes: float, streams: int, hz: float, sample_s: float = 5.0,
             warmup_s: float = 20.0, progress: Callable[[str], None] = logger.info) -> SoakReport:
    """Feed ``streams`` streams at ``hz`` into a ``tabow serve`` process for ``minutes``; sample its memory."""
    from tabow.models.bundle import ModelBundle

    clips = _soak_clips(ModelBundle.load(model), streams)
    report = SoakReport(minutes, streams, hz)
    process, frames_endpoint, results_endpoint = start_server(model)
    try:
        with zmq.Context() as context:
            watch = HealthWatch(context, results_endpoint)
            pub = frame_publisher(context, frames_endpoint)
            try:
                try:
                    wait_for_server(pub, watch, process)
                except RuntimeError:
                    if process.poll() is None:
                        raise  # alive but never answering: there is no run to report
                    report.server_exit, report.died_after_s = process.returncode, 0.0
                    progress(f"soak: the server process died before the run started (exit code {process.returncode})")
                    return report
                _soak_loop(pub, clips, hz, minutes * 60, sample_s, warmup_s, process, report, progress)
                if report.server_exit is None:
                    # The health message after the last frame was recognised holds every frame's count.
                    wait_until(lambda: watch.latest.get("frames", 0) >= report.sent, 5.0)
                    time.sleep(1.5)
                report.health = dict(watch.latest)  # a dead server's last: what it counted until its death
            finally:
                pub.close()
                watch.close()
    finally:
        process.terminate()
        process.wait(10)
    return report


def wait_for_server(pub: zmq.Socket, watch: HealthWatch, process: subprocess.Popen, timeout_s: float = 60.0) -> None:
    """Probe until the server process's health counts a received message, so no soak frame is lost to start-up."""
    deadline = time.monotonic() + timeout_s
    while watch.latest.get("received", 0) == 0:
        if process.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"server process did not come up (exit code {process.poll()})")
        pub.send(b"frame.probe not-msgpack")
        time.sleep(0.1)


def _soak_loop(pub: zmq.Socket, clips: list[Clip], hz: float, duration_s: float, sample_s: float, warmup_s: float,
               process: subprocess.Popen, report: SoakReport, progress: Callable[[str], None]) -> None:
    """Send the streams' frames at ``hz`` for ``duration_s`` and sample the server's memory; stops early, saying
    so in ``report``, when the server process dies."""
    start = time.monotonic()
    next_sample = start + min(warmup_s, duration_s / 4)
    k = 0
    while (now := time.monotonic()) - start < duration_s:
        if process.poll() is not None:
            report.server_exit, report.died_after_s = process.returncode, round(now - start, 1)
            progress(f"soak: the server process died after {now - start:.0f} s (exit code {process.returncode})")
            break
        for s, clip in enumerate(clips):
            pub.send(encode_frame(FrameMessage(f"soak/{s}", k, k / hz, clip.layout, clip.positions[k % clip.n_frames],
                                               hz)))
        report.sent += len(clips)
        k += 1
        if now >= next_sample:
            rss = rss_mb(process.pid)
            if rss is not None:  # None: it died since the poll above, which the next turn sees
                report.samples.append((round(now - start, 1), rss))
            next_sample = now + sample_s
            if rss is not None and len(report.samples) % 12 == 1:
                progress(f"soak: {now - start:.0f} s, server RSS {rss:.1f} MiB")
        delay = start + k / hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    rss = [r for _, r in report.samples] or [r for r in [rss_mb(process.pid)] if r is not None]
    if rss:
        report.rss_start_mb, report.rss_end_mb, report.rss_max_mb = rss[0], rss[-1], max(rss)
        report.growth_mb = rss[-1] - rss[0]


def servable_bundle(path: str, command: str) -> ModelBundle:
    """The bundle at ``path`` if ``tabow serve`` with its default limits would serve it; SystemExit saying why not
    (the benches' servers are child processes whose refusal would otherwise be an exit code)."""
    from tabow.models.bundle import ModelBundle

    try:
        bundle = ModelBundle.load(path)
    except (FormatError, ValueError) as exc:
        raise SystemExit(f"tabow bench {command}: {exc}") from None
    try:
        check_window_memory(bundle)
    except ValueError as exc:
        raise SystemExit(f"tabow bench {command}: {path}: tabow serve would refuse it: {exc}") from None
    return bundle


def _model(path: str | None, keep: Path) -> Path:
    if path:
        servable_bundle(path, "soak")
        return Path(path)
    return quick_bundle().save(keep / "quick-model.npz")


def cmd_fuzz(args: argparse.Namespace) -> int:
    bundle = servable_bundle(args.model, "fuzz") if args.model else quick_bundle()
    report = run_fuzz(bundle, args.messages, seed=args.seed, progress=lambda m: print(m, file=sys.stderr))
    print(json.dumps({**asdict(report), "ok": report.ok}, indent=2))
    return 0 if report.ok else 1


def cmd_soak(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory() as keep:
        try:
            report = run_soak(_model(args.model, Path(keep)), args.minutes, args.streams, args.hz,
                              progress=lambda m: print(m, file=sys.stderr))
        except RuntimeError as exc:  # a server that never answered: nothing ran to report
            raise SystemExit(f"tabow bench soak: {exc}") from None
    print(json.dumps({**asdict(report), "lost": report.lost, "ok": report.ok}, indent=2))
    if report.server_exit is not None:
        when = f"after {report.died_after_s:g} s of {args.minutes * 60:g}" if report.sent else "before the run started"
        print(f"tabow bench soak: the server process died {when} (exit code {report.server_exit}); the report holds "
              "what was measured until then", file=sys.stderr)
    return 0 if report.ok else 1


def add_parsers(sub) -> None:
    p = sub.add_parser("fuzz", help="fire random and mutated messages at a live server, then check a valid stream; "
                                    "prints a JSON report")
    p.add_argument("--messages", type=arguments.positive_int, default=100_000,
                   help="messages to send (default 100000)")
    p.add_argument("--model", help="model bundle (default: a small model trained on generated motion)")
    p.add_argument("--seed", type=arguments.whole_number, default=0, help="seed of the messages (default 0)")
    p.set_defaults(func=cmd_fuzz)

    p = sub.add_parser("soak", help="run a server process under S streams at F Hz for M minutes; prints a JSON "
                                    "report of its memory and exits 1 unless it lived, took every frame and grew "
                                    f"by at most {SOAK_GROWTH_BAR_MB:g} MiB")
    p.add_argument("--minutes", type=arguments.positive_number, default=30.0, help="how long (default 30)")
    p.add_argument("--streams", type=arguments.positive_int, default=8, help="concurrent streams (default 8)")
    p.add_argument("--hz", type=arguments.frame_rate, default=120.0, help="each stream's rate (default 120)")
    p.add_argument("--model", help="model bundle (default: a small model trained on generated motion)")
    p.set_defaults(func=cmd_soak)
