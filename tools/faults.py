"""``tabow bench faults``: how long each fault scenario takes to give correct results again.

The four scenarios of ``tests/test_faults.py`` run once each with real
processes on loopback: a ``tabow serve`` process, a source process publishing
a generated stream at a fixed rate, and a consumer thread here that stamps
each result's arrival.  Every time is measured from the moment the fault
clears (the restarted publisher connects; the new server process is started;
the stalled consumer is gone; the paused stream sends again) to
the first result the consumer receives, and to the first *correct* one:
equal to what a fresh engine fed the same frames gives, the tests' definition.

Part of each time is inherent: a stream that starts afresh has no decision
before its shortest window is usable (``MIN_FILL`` of its frames; after a server
restart the frames queued in the source's socket fill it at once), and a
restarted server must import and load its model before it binds.  What lies beyond that is reported apart, as
is every result after the fault that differs from the fresh engine's (stale).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import zmq

from tabow.engine.recognizer import DECISION_RATE_HZ, MIN_FILL, frames_per_decision
from tabow.streamer.clip import Clip
from tabow.streamer.file_writes import replace_text
from tabow.streamer.protocol import FrameMessage, HealthMessage, ResultMessage
from tabow.streamer.subscriber import ResultSubscriber

from . import arguments
from .stress import QUEUE, quick_bundle, reference_results, result_key, servable_bundle, start_server
from .workers import dying_with_this_process

logger = logging.getLogger(__name__)

SCENARIOS = ("publisher-restart", "server-restart", "consumer-stall", "pause")
STREAM = "cam/0"
# Idle expiry of the servers that must keep their stream through the fault (all but the pause).
KEEP_IDLE_S = 60.0
WAIT_S = 30.0
# Slots of the shared status array a source process writes, times in monotonic seconds (the clock
# is system-wide): when its socket connected, the origin of its pacing (frame seq is due at
# ORIGIN + seq / fps), when its first frame after the pause left, and its last seq.
READY, ORIGIN, RESUMED, LAST_SEQ = range(4)


@dataclass
class FaultTimings:
    """How long each phase of a scenario lasts, in seconds.

    Attributes
    ----------
    before_s : float
        Stream time before the fault (results must be flowing by then).
    after_s : float
        Results are collected for this long beyond the inherent time after the fault clears.
    dead_s : float
        How long the killed publisher stays dead.
    stall_s : float
        How long the stalled consumer stays connected without reading.
    pause_s, idle_s : float
        The stream's pause and the server's idle expiry (the pause must be longer).
    """

    before_s: float = 2.0
    after_s: float = 2.0
    dead_s: float = 0.5
    stall_s: float = 3.0
    pause_s: float = 2.5
    idle_s: float = 1.0


@dataclass
class Recovery:
    """One scenario's recovery, times in seconds from the moment the fault cleared.

    Attributes
    ----------
    scenario, clears : str
        The scenario and what "the fault clears" means in it.
    first_result_s, first_correct_s : float or None
        Arrival of the first result after the clear, and of the first equal to the fresh engine's.
    first_correct_age_s : float or None
        How long before its arrival the newest frame of that first correct result was sent.
    live_s : float or None
        Arrival of the first correct result younger than one decision interval: results are
        live again (later than ``first_correct_s`` when the first ones judge queued frames).
    window_fill_s : float
        Inherent: when the stream starts afresh, the time from its first frame to the one that
        makes its shortest window usable (``MIN_FILL`` of its frames, rounded up), else 0.
    startup_s : float
        Inherent for a server restart: process start until both sockets accept connections.
    beyond_s : float or None
        ``first_correct_s`` less the inherent times.
    first_frame_s : float or None
        When the first frame of the fresh stream was sent, relative to the clear (< 0: the
        source's socket had queued it from before the clear).
    results, stale, missing, closing : int
        Results after the clear; those differing from the fresh engine's; the fresh engine's
        results the consumer never got; end events closing the pre-fault stream (not counted).
    server : dict
        The server's last health counters.
    """

    scenario: str
    clears: str
    first_result_s: float | None = None
    first_correct_s: float | None = None
    first_correct_age_s: float | None = None
    live_s: float | None = None
    window_fill_s: float = 0.0
    startup_s: float = 0.0
    beyond_s: float | None = None
    first_frame_s: float | None = None
    results: int = 0
    stale: int = 0
    missing: int = 0
    closing: int = 0
    server: dict[str, Any] = field(default_factory=dict)


def looped_frame(clip: Clip, seq: int, stream: str = STREAM) -> FrameMessage:
    """Frame ``seq`` of the clip looped as one live stream (what a source sends and a reference is fed)."""
    return FrameMessage(stream, seq, seq / clip.fps, clip.layout, clip.positions[seq % clip.n_frames], clip.fps)


def _publish(endpoint: str, clip: Clip, pause_at: int, pause_s: float, status: Any, stop: Any) -> None:
    """A source process: the clip looped at its frame rate until stopped, pausing once before ``pause_at``."""
    from tabow.streamer.publishers import FramePublisher

    with FramePublisher(endpoint) as publisher:
        status[READY] = time.monotonic()
        # As `tabow replay` does by default: frames sent before the server's subscription arrives are lost.
        if not publisher.wait_for_subscribers(1, WAIT_S):
            logger.warning("no subscriber on %s after %g s; publishing anyway", endpoint, WAIT_S)
        status[ORIGIN] = time.monotonic()
        seq = 0
        while not stop.is_set():
            if seq == pause_at:
                status[ORIGIN] += pause_s
            delay = status[ORIGIN] + seq / clip.fps - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if seq == pause_at:
                status[RESUMED] = time.monotonic()
            publisher.publish(looped_frame(clip, seq))
            status[LAST_SEQ] = seq
            seq += 1


class Source:
    """A source process publishing the looped clip into ``endpoint``; see :func:`_publish`.

    Parameters
    ----------
    endpoint : str
        The server's frames endpoint.
    clip : Clip
        Sent at its own frame rate.
    pause_at, pause_s
        Pause ``pause_s`` seconds before frame ``pause_at`` (-1: never).
    """

    def __init__(self, endpoint: str, clip: Clip, pause_at: int = -1, pause_s: float = 0.0) -> None:
        # Spawned, not forked: a forked child would share this process's ZeroMQ context.
        spawn = multiprocessing.get_context("spawn")
        self.fps = clip.fps
        self.status = spawn.Array("d", [float("nan")] * 4, lock=False)
        self._stop = spawn.Event()
        self.process = spawn.Process(target=_publish, args=(endpoint, clip, pause_at, pause_s, self.status, self._stop),
                                     daemon=True)
        self.process.start()

    def at(self, slot: int, timeout_s: float = WAIT_S) -> float:
        """The time in ``slot`` (READY or RESUMED); waits for the source to get there."""
        _wait_for(lambda: not math.isnan(self.status[slot]), timeout_s, "the source never got there")
        return self.status[slot]

    def due(self, seq: int) -> float:
        """When frame ``seq`` (of the last stretch of pacing) was due to be sent."""
        return self.status[ORIGIN] + seq / self.fps

    @property
    def last_seq(self) -> int:
        return -1 if math.isnan(self.status[LAST_SEQ]) else int(self.status[LAST_SEQ])

    def stop(self) -> None:
        """Stop after the current frame; the publisher's linger delivers what it has sent."""
        self._stop.set()
        self.process.join(10)

    def kill(self) -> None:
        """SIGKILL: the publisher dies mid-stream, without closing anything."""
        self.process.kill()
        self.process.join(10)


class Consumer:
    """A thread receiving one stream's results, each with its arrival time, and the server's health.

    Parameters
    ----------
    context : zmq.Context
    endpoint : str
        The server's results endpoint (connected, so it reconnects to a restarted server).
    """

    def __init__(self, context: zmq.Context, endpoint: str, stream: str = STREAM) -> None:
        self.results: list[tuple[float, ResultMessage]] = []
        self.health: dict[str, Any] = {}
        self.health_at = -math.inf
        self._stream = stream
        self._stop = threading.Event()
        self._results = ResultSubscriber(endpoint, rcvhwm=QUEUE, context=context)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            delivery = self._results.receive(timeout_ms=20)
            if delivery is None:
                continue
            arrival, msg = time.monotonic(), delivery.message
            if isinstance(msg, HealthMessage):
                self.health, self.health_at = msg.counters, arrival
            elif isinstance(msg, ResultMessage) and msg.stream == self._stream:
                self.results.append((arrival, msg))

    def after(self, moment: float) -> list[tuple[float, ResultMessage]]:
        """Results that arrived after ``moment`` (monotonic seconds)."""
        return [(arrival, msg) for arrival, msg in self.results if arrival > moment]

    def health_after(self, moment: float) -> dict[str, Any]:
        """The first health counters to arrive after ``moment``; waits for them."""
        _wait_for(lambda: self.health_at > moment, WAIT_S, "no health message")
        return dict(self.health)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._results.close()


def _wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what} within {timeout_s:g} s")
        time.sleep(0.002)


def wait_listening(process: subprocess.Popen, endpoints: tuple[str, ...], timeout_s: float = WAIT_S) -> float:
    """Monotonic time at which every tcp endpoint accepts connections: the server process has bound.

    A plain TCP connect is the probe because it sees the bind itself, not a ZeroMQ reconnect
    interval; ZeroMQ drops the connection that never greets it.
    """
    for endpoint in endpoints:
        host, port = endpoint.removeprefix("tcp://").rsplit(":", 1)

        def accepts() -> bool:
            if process.poll() is not None:
                raise RuntimeError(f"server process exited with {process.returncode} before binding")
            with socket.socket() as probe:
                return probe.connect_ex((host, int(port))) == 0

        _wait_for(accepts, timeout_s, f"server never bound {endpoint}")
    return time.monotonic()


@contextmanager
def served(model: Path, idle_s: float) -> Iterator[tuple[subprocess.Popen, str, str]]:
    """A ``tabow serve`` process, bound on entry; yields (process, frames, results) and stops it on exit."""
    process, frames, results = start_server(model, idle_s)
    try:
        wait_listening(process, (frames, results))
        yield process, frames, results
    finally:
        process.terminate()
        process.wait(10)


@dataclass
class FaultSetup:
    """What every scenario shares: the model (file and loaded), the stream, and the timings."""

    model: Path
    bundle: Any
    clip: Clip
    timings: FaultTimings

    @property
    def hz(self) -> float:
        return self.clip.fps

    @property
    def window_s(self) -> float:
        return float(min(self.bundle.window_lengths_s))

    @property
    def fill_s(self) -> float:
        """How long a fresh stream waits for its first decision: from its first frame to the frame that makes its
        shortest window usable (``MIN_FILL`` of its frames, rounded up to a whole frame, as the engine counts)."""
        frames = max(1, round(self.window_s * self.hz))
        return (max(1, math.ceil(MIN_FILL * frames)) - 1) / self.hz

    def frames(self, first: int, last: int) -> list[FrameMessage]:
        return [looped_frame(self.clip, s) for s in range(first, last + 1)]


def closing_events(after: list[tuple[float, ResultMessage]]) -> int:
    """How many leading results end the pre-fault stream (a finish: an end event on a one-frame window)."""
    n = 0
    while n < len(after) and after[n][1].event == "end" and after[n][1].window[0] == after[n][1].window[1]:
        n += 1
    return n


def assess(record: Recovery, after: list[tuple[float, tuple]], cleared: float, reference: list[tuple],
           due: Callable[[int], float]) -> Recovery:
    """Fill ``record`` from the results after the clear, as (arrival, :func:`result_key`), and the reference.

    A result is correct when the fresh engine gave the same key at the same seq and event;
    ``missing`` counts reference results up to the last received seq that never arrived.
    ``due(seq)`` is when frame ``seq`` was sent.
    """
    expected = {(key[0], key[3]): key for key in reference}
    record.results = len(after)
    for arrival, key in after:
        if record.first_result_s is None:
            record.first_result_s = arrival - cleared
        if expected.get((key[0], key[3])) != key:
            record.stale += 1
            continue
        age = arrival - due(key[2][1])
        if record.first_correct_s is None:
            record.first_correct_s, record.first_correct_age_s = arrival - cleared, age
        if record.live_s is None and age < 1 / DECISION_RATE_HZ:
            record.live_s = arrival - cleared
    if after:
        got = {key for _, key in after}
        last = max(key[0] for _, key in after)
        record.missing = sum(key not in got for key in reference if key[0] <= last)
    if record.first_correct_s is not None:
        record.beyond_s = record.first_correct_s - record.window_fill_s - record.startup_s
    return record


def _assess_stream(record: Recovery, consumer: Consumer, source: Source, cleared: float, first_seq: int,
                   setup: FaultSetup, fresh: bool = True) -> Recovery:
    """Compare the results after the clear with a fresh engine fed the frames from ``first_seq`` on.

    ``fresh``: the stream starts afresh after the clear (its first frame is ``first_seq``), so end
    events closing the old stream are set apart.  Otherwise the stream runs through the fault from
    ``first_seq`` and only the reference from the first result after the clear is compared.
    """
    after = consumer.after(cleared)
    if fresh:
        record.closing = closing_events(after)
        after = after[record.closing:]
        record.first_frame_s = source.due(first_seq) - cleared
    record.server = dict(consumer.health)
    keys = [(arrival, result_key(msg)) for arrival, msg in after]
    last = max([first_seq] + [key[0] for _, key in keys])
    reference = reference_results(setup.bundle, setup.frames(first_seq, last))
    if not fresh and keys:
        reference = [key for key in reference if key[0] >= keys[0][1][0]]
    return assess(record, keys, cleared, reference, source.due)


def _observe(consumer: Consumer, cleared: float, inherent_s: float, setup: FaultSetup) -> None:
    """Collect results until ``after_s`` beyond the inherent time after the clear (and at least one)."""
    until = cleared + inherent_s + setup.timings.after_s
    _wait_for(lambda: time.monotonic() >= until and consumer.after(cleared), inherent_s + setup.timings.after_s
              + WAIT_S, "no result after the fault cleared")


def _results_before(consumer: Consumer, setup: FaultSetup) -> None:
    """Wait until results flow and ``before_s`` of stream has passed: the state a fault interrupts."""
    n = max(3, round((setup.timings.before_s - setup.window_s) * DECISION_RATE_HZ))
    _wait_for(lambda: len(consumer.results) >= n, setup.timings.before_s + WAIT_S, "no results before the fault")


def _finish(source: Source, consumer: Consumer) -> None:
    source.stop()
    time.sleep(0.3)  # results of the last frames are still on their way
    consumer.close()


def publisher_restart(setup: FaultSetup, context: zmq.Context) -> Recovery:
    """The source is killed mid-stream and started again from seq 0; clears when its socket connects."""
    record = Recovery("publisher-restart", "restarted publisher connects", window_fill_s=setup.fill_s)
    with served(setup.model, KEEP_IDLE_S) as (_, frames, results):
        consumer = Consumer(context, results)
        first = Source(frames, setup.clip)
        try:
            _results_before(consumer, setup)
        finally:
            first.kill()
        time.sleep(setup.timings.dead_s)
        second = Source(frames, setup.clip)
        try:
            cleared = second.at(READY)
            _observe(consumer, cleared, record.window_fill_s, setup)
        finally:
            _finish(second, consumer)
    return _assess_stream(record, consumer, second, cleared, 0, setup)


def _first_seq(health: dict[str, Any], last_seq: int) -> int:
    """The first seq of a server's only stream, from its counters once it has every frame up to ``last_seq``."""
    in_sequence = health["frames"] - health["duplicates"] - health["out_of_order"]
    return last_seq + 1 - health["dropped"] - in_sequence


def server_restart(setup: FaultSetup, context: zmq.Context) -> Recovery:
    """The server process is stopped and a new one started on the same endpoints under a live source.

    The new server's first frame is not known in advance (the source's socket queues frames while
    no server is there), so it is read from the new server's counters once the source has stopped.
    """
    # No window fill is inherent here: the frames sent while no server was there wait in the source's
    # socket, and the new server reads them at once, its windows full before its first decision.
    record = Recovery("server-restart", "new server process started", window_fill_s=0.0)
    process, frames, results = start_server(setup.model, KEEP_IDLE_S)
    source = consumer = None
    try:
        wait_listening(process, (frames, results))
        consumer = Consumer(context, results)
        source = Source(frames, setup.clip)
        _results_before(consumer, setup)
        process.send_signal(signal.SIGTERM)
        process.wait(10)
        cleared = time.monotonic()
        process = subprocess.Popen(process.args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                   preexec_fn=dying_with_this_process())
        record.startup_s = wait_listening(process, (frames, results)) - cleared
        _observe(consumer, cleared, record.window_fill_s + record.startup_s, setup)
        source.stop()
        # The health message after the last frame landed holds the counters of every frame.
        first = _first_seq(consumer.health_after(time.monotonic() + 0.2), source.last_seq)
    finally:
        if source is not None:
            source.kill()
        if consumer is not None:
            consumer.close()
        process.terminate()
        process.wait(10)
    return _assess_stream(record, consumer, source, cleared, first, setup)


def consumer_stall(setup: FaultSetup, context: zmq.Context) -> Recovery:
    """A consumer connects and never reads, then vanishes; the other consumer's results must not change.

    The stream never restarts, so nothing is inherent, and the reference is the fresh engine over
    the whole stream.
    """
    record = Recovery("consumer-stall", "stalled consumer gone")
    with served(setup.model, KEEP_IDLE_S) as (_, frames, results):
        stalled = context.socket(zmq.SUB)
        stalled.setsockopt(zmq.LINGER, 0)
        stalled.setsockopt(zmq.RCVHWM, 5)
        stalled.setsockopt(zmq.SUBSCRIBE, b"")
        stalled.connect(results)  # connected, never read
        consumer = Consumer(context, results)
        source = Source(frames, setup.clip)
        try:
            _results_before(consumer, setup)
            time.sleep(setup.timings.stall_s)
            stalled.close()
            cleared = time.monotonic()
            _observe(consumer, cleared, 0.0, setup)
        finally:
            _finish(source, consumer)
    return _assess_stream(record, consumer, source, cleared, 0, setup, fresh=False)


def pause(setup: FaultSetup, context: zmq.Context) -> Recovery:
    """The stream pauses longer than the server's idle expiry, then resumes; it must resume afresh."""
    t = setup.timings
    record = Recovery("pause", f"stream resumes after a {t.pause_s:g} s pause (idle expiry {t.idle_s:g} s)",
                      window_fill_s=setup.fill_s)
    cut = round(t.before_s * setup.hz)
    with served(setup.model, t.idle_s) as (_, frames, results):
        consumer = Consumer(context, results)
        source = Source(frames, setup.clip, pause_at=cut, pause_s=t.pause_s)
        try:
            cleared = source.at(RESUMED, t.before_s + t.pause_s + WAIT_S)
            _observe(consumer, cleared, record.window_fill_s, setup)
        finally:
            _finish(source, consumer)
    return _assess_stream(record, consumer, source, cleared, cut, setup)


RUNNERS: dict[str, Callable[[FaultSetup, zmq.Context], Recovery]] = {
    "publisher-restart": publisher_restart, "server-restart": server_restart,
    "consumer-stall": consumer_stall, "pause": pause,
}


def fault_clip(bundle: Any, hz: float, seed: int = 23) -> Clip:
    """A generated continuous stream in the model's layout at ``hz``, long enough never to loop in a default run."""
    from tabow.streamer.generated import MotionGenerator

    return MotionGenerator(bundle.input_layout, fps=hz, seed=seed).stream(n_segments=4)


def run_faults(model: Path, hz: float = 120.0, scenarios: tuple[str, ...] = SCENARIOS,
               timings: FaultTimings | None = None, progress: Callable[[str], None] = logger.info) -> dict[str, Any]:
    """Run each scenario once against ``tabow serve`` processes; returns the conditions and one Recovery each."""
    from tabow.models.bundle import ModelBundle

    bundle = ModelBundle.load(model)
    setup = FaultSetup(model, bundle, fault_clip(bundle, hz), timings or FaultTimings())
    records = []
    with zmq.Context() as context:
        for name in scenarios:
            progress(f"faults: {name}")
            records.append(RUNNERS[name](setup, context))
    return {
        "conditions": {"hz": hz, "window_lengths_s": list(bundle.window_lengths_s),
                       # A decision every hop frames, as the engine counts them (every frame at low rates).
                       "decision_interval_s": float(frames_per_decision(hz, DECISION_RATE_HZ)) / hz,
                       "cpus": os.cpu_count(),
                       "load_avg_1m": os.getloadavg()[0], "model": str(model), "timings": asdict(setup.timings)},
        "scenarios": [asdict(r) for r in records],
    }


def _seconds(value: float | None) -> str:
    return "never" if value is None else f"{value:.3f}"


def markdown(report: dict[str, Any]) -> str:
    """The scenarios as a Markdown table, with the run's conditions under it."""
    lines = ["| scenario | fault clears when | first result s | first correct s | inherent s | beyond inherent s "
             "| its newest frame's age s | live again s | stale | missing |", "|---" * 10 + "|"]
    for r in report["scenarios"]:
        inherent = f"{r['window_fill_s']:.3f}" + (f" + {r['startup_s']:.3f} start-up" if r["startup_s"] else "")
        times = [r["first_result_s"], r["first_correct_s"], inherent, r["beyond_s"], r["first_correct_age_s"],
                 r["live_s"]]
        cells = [r["scenario"], r["clears"], *(t if isinstance(t, str) else _seconds(t) for t in times),
                 str(r["stale"]), str(r["missing"])]
        lines.append("| " + " | ".join(cells) + " |")
    c = report["conditions"]
    lines += ["", f"One stream at {c['hz']:g} Hz, windows {c['window_lengths_s']} s; a tabow serve process per "
              f"scenario on loopback; {c['cpus']} CPUs, load {c['load_avg_1m']:.2f}. Times run from the fault "
              f"clearing to the consumer receiving the result. Inherent: the shortest window filling to {MIN_FILL:g} of its "
              f"frames (at once after a server restart, from the frames the source queued), and a restarted server "
              f"starting until it binds; decisions fall every {c['decision_interval_s']:g} s, "
              f"so up to that much of what lies beyond is the decision grid."]
    return "\n".join(lines)


def cmd_faults(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory() as keep:
        if args.model:
            servable_bundle(args.model, "faults")
        model = Path(args.model) if args.model else quick_bundle().save(Path(keep) / "quick-model.npz")
        report = run_faults(model, args.hz, tuple(args.scenarios), progress=lambda m: print(m, file=sys.stderr))
    report["conditions"]["model"] = args.model or "a small model trained on generated motion (not saved)"
    print(markdown(report))
    if args.json:
        from .reports import finite

        replace_text(args.json, json.dumps(finite(report), indent=2, allow_nan=False))
    return 0 if all(r["stale"] == 0 and r["first_correct_s"] is not None for r in report["scenarios"]) else 1


def add_parsers(sub) -> None:
    p = sub.add_parser("faults", help="time each fault scenario's recovery to correct results (real processes)")
    p.add_argument("--model", help="model bundle (default: a small model trained on generated motion)")
    p.add_argument("--hz", type=arguments.frame_rate, default=120.0, help="the stream's frame rate")
    p.add_argument("--scenarios", nargs="+", choices=SCENARIOS, default=list(SCENARIOS))
    p.add_argument("--json", type=arguments.output_file(kind="report"), help="also write the results as JSON here")
    p.set_defaults(func=cmd_faults)
