"""``tabow bench``: what the live path costs, measured in one run so the ratios hold on a noisy machine.

Sections (``--only`` picks some): per-frame cost of the engine by stage,
without decisions, with them at the live rate and with the per-joint
confidence check on, and its incremental windows against computing their
TA-BoW from scratch (the batch NumPy encoder, and a compiled kernel of the
window's own speed class), per frame and per decision; decision cost (sparse
code, class scores, retrieval) over dictionary sizes, cold and warm-started;
end-to-end latency over real ZeroMQ loopback sockets; as-fast-as-possible
replay, and a frame's encoding as replay encodes it and message by message;
training time; memory; and, with the optional ``tabow[peers]`` extra,
the cost and accuracy of two standard time-series classifiers (tslearn 1-NN
DTW, aeon MiniRocket) on the same windows.  Every figure carries median, p90
and p99 and the run's conditions; every timed recognizer (and peer) is warmed
up first, as the server warms its engine, so no figure holds a kernel's
compilation.  With ``--data`` the model is trained on
HDM05 and the stream is held-out HDM05 clips; without, both come from
generated motion.
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import json
import logging
import os
import tempfile
import threading
import time
import tracemalloc
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zmq

from tabow.engine.limits import ServerLimits
from tabow.streamer.clip import Clip, back_to_back
from tabow.streamer.file_writes import replace_text

from . import arguments, faults, stress

log = logging.getLogger(__name__)

SECTIONS = ("per-frame", "decision", "e2e", "replay", "train", "memory", "peers")
NO_DECISIONS = 10**9
# The per-frame row with the per-joint confidence check on: every frame carries conf, the check a threshold.
CONF_CHECK = 0.3
PEER_MODULES = ("tslearn", "aeon")
# The windows of both set-ups' models (tabow train's defaults), known before training: --seconds is checked
# against the first decision they allow.
WINDOWS_S = (1.0, 2.0, 3.0)
PEERS_MISSING = "the peers section needs tslearn and aeon: pip install 'tabow[peers]'"


@dataclass
class BenchSetup:
    """The model under test, the recording it is fed and where both came from."""

    bundle: Any
    stream: Clip
    source: str
    train_timings: dict[str, float]
    # The labelled clips the model was trained on: the peers are fitted on the same ones.
    train_clips: list[Clip] = field(default_factory=list)


def summary(samples_us: Sequence[float]) -> dict[str, float]:
    """Median, p90 and p99 (and the sample count) of timings in µs."""
    x = np.asarray(samples_us, dtype=np.float64)
    if x.size == 0:
        return {"median_us": float("nan"), "p90_us": float("nan"), "p99_us": float("nan"), "n": 0}
    median, p90, p99 = np.percentile(x, [50, 90, 99])
    return {"median_us": float(median), "p90_us": float(p90), "p99_us": float(p99), "n": int(x.size)}


def time_calls(fn: Callable[[int], Any], n: int) -> np.ndarray:
    """µs of each of ``n`` calls ``fn(i)``."""
    out = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        start = clock()
        fn(i)
        out[i] = clock() - start
    return out / 1000.0


# ---------------------------------------------------------------- set-up


def _at_rate(clip: Clip, fps: float) -> Clip:
    """The clip resampled by frame index to ``fps`` (nearest frame): a stream at the benchmark's rate."""
    n = max(2, int(round(clip.n_frames * fps / clip.fps)))
    index = np.minimum(np.round(np.arange(n) * clip.fps / fps).astype(int), clip.n_frames - 1)
    labels = None if clip.frame_labels is None else clip.frame_labels[index]
    return Clip(clip.positions[index], fps, clip.layout, source=clip.source, frame_labels=labels)


def generated_setup(quick: bool, fps: float) -> BenchSetup:
    from tabow.streamer.generated import MotionGenerator
    from tabow.tools.training import TrainConfig, train_bundle

    library = MotionGenerator(fps=fps, seed=0).library(n_per_class=3 if quick else 6, n_subjects=3)
    config = TrainConfig(n_words=32 if quick else 64, window_lengths_s=WINDOWS_S)
    config.dnpdl = {"max_iter": 4} if quick else {}
    bundle = train_bundle(library, config)
    stream = MotionGenerator(fps=fps, seed=1).stream(n_segments=4 if quick else 12)
    return BenchSetup(bundle, stream, f"generated motion ({len(library)} clips, kinect-v1, {fps:g} fps)",
                      bundle.metadata["timings"], library)


def hdm05_root(data: str) -> Path:
    """The HDM05 folder under ``data``, refused in one line unless it holds clips of the protocol's training
    actors and test actors (the bench trains on the first and streams the second)."""
    from tabow.tools.cli import dataset_dir, hdm05_actors
    from tabow.tools.protocols import HDM05_TEST_ACTORS, HDM05_TRAIN_ACTORS

    root = dataset_dir("hdm05", data)
    have = set(hdm05_actors(root))
    if not have:
        raise SystemExit(f"tabow bench: --data {data}: no HDM05 clips in {root} (HDM_<actor>_*.amc with their "
                         f"HDM_<actor>.asf); the bench trains on HDM05's actors {', '.join(HDM05_TRAIN_ACTORS)} "
                         f"and streams {', '.join(HDM05_TEST_ACTORS)}")
    for role, actors in (("training", HDM05_TRAIN_ACTORS), ("test", HDM05_TEST_ACTORS)):
        missing = [a for a in actors if a not in have]
        if missing:
            raise SystemExit(f"tabow bench: --data {data}: {root} holds no HDM05 clips of the {role} actor"
                             f"{'s' if len(missing) > 1 else ''} {', '.join(missing)} (its actors: "
                             f"{', '.join(sorted(have))}); the bench trains on {', '.join(HDM05_TRAIN_ACTORS)} "
                             f"and streams {', '.join(HDM05_TEST_ACTORS)}")
    return root


def hdm05_setup(data: str, quick: bool, seed: int = 0) -> BenchSetup:
    """Train on HDM05's cross-actor training actors (bd, bk, dg; every fourth of their clips when quick) and
    stream clips of its test actors (mm, tr) back to back."""
    from tabow.streamer import datasets
    from tabow.tools.protocols import HDM05_TEST_ACTORS, HDM05_TRAIN_ACTORS
    from tabow.tools.training import TrainConfig, train_bundle

    root = hdm05_root(data)
    train = datasets.load_hdm05(root, actors=HDM05_TRAIN_ACTORS, cache=True)
    test = datasets.load_hdm05(root, actors=HDM05_TEST_ACTORS, cache=True)
    if quick:
        train = train[::4]
    bundle = train_bundle(train, TrainConfig(window_lengths_s=WINDOWS_S))
    rng = np.random.default_rng(seed)
    picked = [test[i] for i in rng.choice(len(test), size=min(6 if quick else 30, len(test)), replace=False)]
    stream = back_to_back(picked, source="hdm05 test actors")
    return BenchSetup(bundle, stream, f"HDM05 (train {len(train)} clips of bd, bk, dg; stream {len(picked)} "
                      f"clips of mm, tr)", bundle.metadata["timings"], list(train))


def frames_of(clip: Clip, stream: str = "bench") -> list:
    from tabow.streamer.protocol import FrameMessage

    return [FrameMessage(stream, i, i / clip.fps, clip.layout, clip.positions[i], clip.fps)
            for i in range(clip.n_frames)]


# ---------------------------------------------------------------- per frame


def _warm_up(bundle: Any, frames: list, **options: Any) -> None:
    """Run a throwaway recognizer with ``options`` over ``frames`` until it has decided twice (deciding at every
    frame), so the timed runs meet no kernel's compilation or cache load: the server does the same at start-up
    (``Engine.warm_up``), and a cold numba cache put seconds of compiling into a "warm" decision's p99."""
    from tabow.engine.recognizer import StreamRecognizer

    recognizer = StreamRecognizer(bundle, **{**options, "hop": 1})
    decided = 0
    for frame in frames:
        decided += recognizer.process(frame) is not None
        if decided >= 2:  # the first decision solves cold, the second warm-started
            return


def _engine_row(us: np.ndarray) -> dict[str, Any]:
    return {**summary(us), "mean_us": float(np.mean(us)) if us.size else float("nan")}


def bench_per_frame(setup: BenchSetup, window_s: float = 3.0) -> dict[str, Any]:
    """Per-frame cost of the engine (without decisions, with them at the live rate, with the per-joint
    confidence check on), its stages, and its incremental windows against computing their TA-BoW from scratch,
    per frame and per decision."""
    from dataclasses import replace

    from tabow.engine.frame_path import FramePath
    from tabow.engine.recognizer import StreamRecognizer
    from tabow.engine.window import SlidingTABoW
    from tabow.models.encoding import ta_bow

    from .recompute import ScratchTABoW

    b, clip = setup.bundle, setup.stream
    frames = frames_of(clip)
    n = len(frames)
    _warm_up(b, frames)
    recognizer = StreamRecognizer(b, hop=NO_DECISIONS)
    total = time_calls(lambda i: recognizer.process(frames[i]), n)
    # The same frames as the server recognises them: a decision every hop frames, its cost on that frame.
    deciding = StreamRecognizer(b)
    live = time_calls(lambda i: deciding.process(frames[i]), n)
    conf = np.full(frames[0].joints.shape[0], 0.9, dtype=np.float32)
    conf_frames = [replace(f, conf=conf) for f in frames]
    _warm_up(b, conf_frames, min_joint_confidence=CONF_CHECK)
    checked = StreamRecognizer(b, hop=NO_DECISIONS, min_joint_confidence=CONF_CHECK)
    with_conf = time_calls(lambda i: checked.process(conf_frames[i]), n)
    path = FramePath(b.frame_model())
    state, index = path.new_state(), np.arange(path.n_input_joints, dtype=np.int64)
    joints = np.ascontiguousarray(clip.positions, dtype=np.float32)
    fused = time_calls(lambda i: path.code(joints[i], index, state, clip.fps, 0.25), n)
    stage_calls = path.stages(joints[n // 2], index, state, clip.fps, 0.25)
    stage_us = {name: time_calls(lambda i, call=call: call(), n) for name, call in stage_calls.items()}
    codes = np.ascontiguousarray(b.codebook.predict(b.featurizer.transform_positions(clip.positions, clip.fps)),
                                 dtype=np.int64)
    values = codes.tolist()  # the engine pushes Python ints, as its frame kernel returns them
    length = max(1, round(window_s * clip.fps))
    window = SlidingTABoW(b.n_words, length, b.adjacency)
    push = time_calls(lambda i: window.push(values[i]), n)
    vector = time_calls(lambda i: window.vector(), min(n, 2000))
    start = min(length, n - 1)
    n_recompute = min(n - start, 2000)
    recompute = time_calls(lambda i: ta_bow(codes[max(0, start + i - length):start + i], b.n_words, b.adjacency),
                           n_recompute)
    scratch, out = ScratchTABoW(b.n_words, b.adjacency), np.empty(3 * b.n_words)
    scratch.vector(codes[:start], out)  # compiles or loads the kernel, untimed
    compiled = time_calls(lambda i: scratch.vector(codes[max(0, start + i - length):start + i], out), n_recompute)
    n_windows = len(recognizer.window_frames)
    stages = {name: summary(us) for name, us in stage_us.items()}
    stages["frame to codeword, one compiled call"] = summary(fused)
    stages[f"window update (x{n_windows} windows)"] = summary(push * n_windows)
    accounted = np.median(fused) + n_windows * np.median(push)
    stages["sequence checks + bookkeeping (rest)"] = summary(total - accounted)
    result = _engine_row(total)
    result.update(
        deciding={**_engine_row(live), "hop": _frames(deciding.hop_)},
        conf_check={**_engine_row(with_conf), "min_joint_confidence": CONF_CHECK},
        stages=stages,
        stages_called_alone=list(stage_us),
        window_frames=length,
        window_push=summary(push),
        window_vector=summary(vector),
        recompute=summary(recompute),
        recompute_ratio=float(np.median(recompute) / np.median(push)),
        recompute_compiled=summary(compiled),
        compiled_ratio=float(np.median(compiled) / np.median(push)),
        # Between two decisions a stream takes hop frames, or, where that is no whole number, one more or less.
        per_decision=_per_decision(b, codes, deciding.window_frames, max(1, round(deciding.hop_))),
    )
    return result


def _frames(hop: int | Fraction) -> int | float:
    """Frames between decisions as JSON takes them: a whole number as an int."""
    return hop if isinstance(hop, int) else float(hop)


def _per_decision(bundle: Any, codes: np.ndarray, lengths: Sequence[int], hop: int) -> dict[str, Any]:
    """What a decision's windows cost between two decisions: pushed incrementally (``hop`` frames into each
    window, then each read), or computed from scratch at the decision by the compiled kernel."""
    from tabow.engine.window import SlidingTABoW

    from .recompute import ScratchTABoW

    windows = [SlidingTABoW(bundle.n_words, n, bundle.adjacency) for n in lengths]
    longest = max(lengths)
    values = codes.tolist()
    for code in values[:longest]:
        for window in windows:
            window.push(code)
    rows = np.zeros((len(lengths), 3 * bundle.n_words))
    ends = list(range(longest + hop, len(values) + 1, hop))
    scratch = ScratchTABoW(bundle.n_words, bundle.adjacency)

    def incremental(k: int) -> None:
        for code in values[ends[k] - hop:ends[k]]:
            for window in windows:
                window.push(code)
        for window, row in zip(windows, rows):
            window.vector(out=row)

    def from_scratch(k: int) -> None:
        for n, row in zip(lengths, rows):
            scratch.vector(codes[ends[k] - n:ends[k]], row)

    pushed = time_calls(incremental, len(ends))
    recomputed = time_calls(from_scratch, len(ends))
    ratio = float(np.median(pushed) / np.median(recomputed)) if ends else float("nan")
    return {"hop": int(hop), "windows": [int(n) for n in lengths], "incremental": summary(pushed),
            "from_scratch": summary(recomputed), "incremental_over_scratch": ratio}


# ---------------------------------------------------------------- decisions


def _timed_decisions(bundle: Any, frames: list, **options: Any) -> tuple[np.ndarray, list[Any], tuple[int, ...]]:
    """µs of every frame that produced a decision, the decisions, and the recognizer's window lengths in frames."""
    from tabow.engine.recognizer import StreamRecognizer

    _warm_up(bundle, frames, **options)
    recognizer = StreamRecognizer(bundle, **options)
    times, decisions = [], []
    clock = time.perf_counter_ns
    for frame in frames:
        start = clock()
        decision = recognizer.process(frame)
        elapsed = clock() - start
        if decision is not None:
            times.append(elapsed / 1000.0)
            decisions.append(decision)
    return np.asarray(times), decisions, recognizer.window_frames


def _top_class(decision: Any) -> str | None:
    return decision.scores[0][0] if decision.scores else None


def _decision_us(bundle: Any, frames: list, **options: Any) -> tuple[np.ndarray, list[str | None]]:
    """µs of every frame that produced a decision, and the decisions' top classes."""
    times, decisions, _ = _timed_decisions(bundle, frames, **options)
    return times, [_top_class(d) for d in decisions]


def _sized_classifier(bundle: Any, n_atoms: int, seed: int) -> Any:
    """A classifier of ``n_atoms`` random unit atoms over the model's classes and feature size."""
    from tabow.models.classifier import SparseCodeClassifier

    rng = np.random.default_rng(seed)
    clf = bundle.classifier
    n_classes = len(clf.classes)
    D = np.abs(rng.normal(size=(clf.n_features, n_atoms)))
    D /= np.linalg.norm(D, axis=0)
    owners = np.arange(n_atoms) % n_classes
    means = np.abs(rng.normal(scale=0.05, size=(n_classes, n_atoms)))
    return SparseCodeClassifier(D, owners, means, clf.classes, tau=clf.tau, omega=clf.omega)


def bench_decision(setup: BenchSetup, atom_sizes: Sequence[int], max_frames: int) -> dict[str, Any]:
    """Decision cost of the model (live budget, warm; exact, cold) and over dictionary sizes."""
    from dataclasses import replace

    frames = frames_of(setup.stream)[:max_frames]
    warm, warm_labels = _decision_us(setup.bundle, frames)
    cold, exact_labels = _decision_us(setup.bundle, frames, code_iter=None, code_tol=None, warm_start=False)
    agree = float(np.mean([a == b for a, b in zip(warm_labels, exact_labels)])) if warm_labels else float("nan")
    # An ensemble's members each code the stream's windows: the model twice is what a second member costs.
    paired, _ = _decision_us(setup.bundle, frames, members=[setup.bundle])
    result = summary(warm)
    result.update(model_atoms=int(setup.bundle.classifier.dictionary.shape[1]), cold_exact=summary(cold),
                  live_agrees_with_exact=agree, ensemble_of_two=summary(paired), sizes=[])
    short = frames[: max(1, len(frames) // 3)]
    for k in atom_sizes:
        bundle = replace(setup.bundle, classifier=_sized_classifier(setup.bundle, k, seed=k))
        w, _ = _decision_us(bundle, short)
        c, _ = _decision_us(bundle, short, code_iter=None, code_tol=None, warm_start=False)
        result["sizes"].append({"atoms": int(k), "warm": summary(w), "cold": summary(c)})
    return result


# ---------------------------------------------------------------- end to end


def _e2e_run(model: Path, clip: Clip, hz: float, n_streams: int, seconds: float) -> dict[str, Any]:
    """Publish ``n_streams`` copies of ``clip`` at ``hz`` into a ``tabow serve`` process; time sent → received."""
    from tabow.streamer.protocol import FrameMessage, encode

    n_frames = max(1, int(seconds * hz))
    names = [f"bench/{k}" for k in range(n_streams)]
    # Encoded before the clock starts: the sender's own cost is not the server's latency.
    messages = [[encode(FrameMessage(name, i, i / hz, clip.layout, clip.positions[i % clip.n_frames], hz))
                 for name in names] for i in range(n_frames)]
    sent: dict[tuple[str, int], float] = {}
    latencies: list[float] = []
    in_server: list[float] = []
    # The server's own queue bounds: a server that falls behind drops (counted), it does not hide a backlog.
    # Its stream limit is raised to the run's count: the search for the most streams held measures
    # capacity, not the default limit.
    process, frames_endpoint, results_endpoint = stress.start_server(model, max_streams=max(n_streams, ServerLimits.max_streams))
    context = zmq.Context.instance()
    health = stress.HealthWatch(context, results_endpoint)
    sub = context.socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, b"result.")
    sub.connect(results_endpoint)
    pub = context.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.setsockopt(zmq.SNDHWM, 100000)
    pub.connect(frames_endpoint)
    try:
        stress.wait_for_server(pub, health, process)
        time.sleep(0.3)  # the results subscription reaches the server (slow joiner)
        baseline = dict(health.latest)
        # This process holds a trained model and everything the benchmark loaded: a full collection
        # walking it would be counted as the server's latency.
        gc.freeze()
        done = threading.Event()
        receiver = threading.Thread(target=_receive_results, args=(sub, sent, latencies, in_server, done), daemon=True)
        receiver.start()
        start = time.perf_counter()
        for i, batch in enumerate(messages):
            delay = start + i / hz - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            for name, data in zip(names, batch):
                sent[(name, i)] = time.perf_counter()
                pub.send(data)
        time.sleep(0.5)
        done.set()
        receiver.join(2.0)
        expected = baseline["received"] + n_frames * n_streams
        # Every frame in (or lost on the way) and the queue recognised: the counters then hold every frame's fate.
        stress.wait_until(lambda: health.latest.get("received", 0) >= expected
                          and health.latest.get("queue_depth", 1) == 0, 3.0)
        latest = dict(health.latest)
    finally:
        health.close()
        pub.close()
        sub.close()
        process.terminate()
        process.wait(10)
    x, inside = np.asarray(latencies), np.asarray(in_server)
    lost = frame_losses(n_frames * n_streams, baseline, latest)
    return {
        "hz": hz, "streams": n_streams, "frames": n_frames * n_streams, "results": int(x.size),
        "p50_ms": float(np.median(x)) if x.size else float("nan"),
        "p90_ms": float(np.percentile(x, 90)) if x.size else float("nan"),
        "p99_ms": float(np.percentile(x, 99)) if x.size else float("nan"),
        # The server's own share (frame read off its socket → result sent: its ``latency_ms``); the rest is
        # the sockets, the wait before the frame is read, and this client.
        "server_p50_ms": float(np.median(inside)) if inside.size else float("nan"),
        "server_p99_ms": float(np.percentile(inside, 99)) if inside.size else float("nan"),
        # Frames the engine never recognised, each once; "lost" says where.
        "drops": lost.pop("total"),
        "lost": lost,
    }


def frame_losses(sent: int, before: dict[str, Any], after: dict[str, Any]) -> dict[str, int]:
    """The frames of a run (``sent`` of them) a server never recognised, each counted once, by where it lost them.

    ``before`` and ``after`` are the server's health counters around the run.  A frame is lost on the sockets
    (sent, never received: a high-water mark), in the server's full queue (``overflow``) or refused as invalid
    (``invalid``: a stream limit, a frame the engine could not use).  The engine's ``dropped`` (sequence gaps)
    is not added: a frame lost on the sockets or in the queue is the very gap its stream then sees, so adding it
    counted each such frame twice.

    Returns
    -------
    dict
        ``sockets``, ``queue``, ``invalid`` and their ``total``.
    """
    def grew(key: str) -> int:
        return int(after.get(key, 0)) - int(before.get(key, 0))

    lost = {"sockets": max(0, sent - grew("received")), "queue": grew("overflow"), "invalid": grew("invalid")}
    return {**lost, "total": sum(lost.values())}


def _receive_results(sub: zmq.Socket, sent: dict, latencies: list, in_server: list, done: threading.Event) -> None:
    poller = zmq.Poller()
    poller.register(sub, zmq.POLLIN)
    while not done.is_set():
        if not poller.poll(50):
            continue
        while True:
            try:
                data = sub.recv(zmq.NOBLOCK)
            except zmq.Again:
                break
            now = time.perf_counter()
            msg = msgpack.unpackb(data.partition(b" ")[2], raw=False)
            at = sent.get((msg.get("stream"), msg.get("seq")))
            if at is not None and not msg.get("event"):
                latencies.append((now - at) * 1000.0)
                in_server.append(float(msg.get("latency_ms", float("nan"))))


def bench_e2e(setup: BenchSetup, rates: Sequence[float], stream_counts: Sequence[int], seconds: float,
              search_max: bool) -> dict[str, Any]:
    """Latency grid over rates × stream counts, and the most streams held at the top rate without drops."""
    with tempfile.TemporaryDirectory() as folder:
        model = setup.bundle.save(Path(folder) / "model.npz")
        runs = []
        for hz in rates:
            clip = _at_rate(setup.stream, hz)
            for n in stream_counts:
                runs.append(_e2e_run(model, clip, hz, n, seconds))
                log.info("e2e %s", runs[-1])
        top = max(rates)
        # A run that got no result measured nothing: it held nothing either.
        held = max((r["streams"] for r in runs if r["hz"] == top and r["drops"] == 0 and r["results"]), default=0)
        if search_max and held == max(stream_counts):
            clip = _at_rate(setup.stream, top)
            n = held * 2
            while n <= 256:
                run = _e2e_run(model, clip, top, n, seconds)
                runs.append(run)
                if run["drops"] or not run["results"]:
                    break
                held, n = n, n * 2
    return {"runs": runs, "max_streams_without_drops": {"hz": top, "streams": held, "searched": search_max}}


# ---------------------------------------------------------------- replay, train, memory


def bench_replay(setup: BenchSetup, repeats: int = 4) -> dict[str, Any]:
    """As-fast-as-possible replay: ``tabow replay --speed 0`` into a subscriber, the engine fed as fast, and a
    frame's encoding, by replay's one ``FrameEncoder`` and by ``encode_frame``."""
    from tabow.engine.recognizer import StreamRecognizer
    from tabow.streamer.clip import save_clip

    b, clip = setup.bundle, setup.stream
    recording = Clip(np.concatenate([clip.positions] * repeats), clip.fps, clip.layout, source=clip.source)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "stream.npz"
        save_clip(path, recording)
        delivered, seconds = _replay_delivered(path, recording.n_frames)
    frames = frames_of(clip)
    _warm_up(b, frames)
    recognizer = StreamRecognizer(b)
    start = time.perf_counter()
    n_decisions = sum(recognizer.process(f) is not None for f in frames)
    engine_s = time.perf_counter() - start
    encoder_us, encode_frame_us = _encode_us(clip)
    return {
        "frames": recording.n_frames,
        "delivered": delivered,
        "frames_per_s": delivered / seconds,
        "engine_frames_per_s": clip.n_frames / engine_s,
        "engine_decisions": int(n_decisions),
        "encode_us_per_frame": float(np.median(encoder_us)),
        "encode_frame_us_per_frame": float(np.median(encode_frame_us)),
        "encode": summary(encoder_us),
        "encode_frame": summary(encode_frame_us),
    }


def _encode_us(clip: Clip, n_max: int = 5000) -> tuple[np.ndarray, np.ndarray]:
    """µs per frame of encoding the stream as replay does (one ``FrameEncoder``, the joints' bytes sliced from
    the clip's) and message by message (``encode_frame``, which checks and packs every field of every frame)."""
    from tabow.streamer.protocol import FrameEncoder, encode_frame

    positions = np.ascontiguousarray(clip.positions, dtype="<f4")
    data, size = memoryview(positions.reshape(-1)).cast("B"), positions[0].nbytes
    encoder = FrameEncoder("bench", clip.layout, clip.fps)
    frames = frames_of(clip)
    n = min(len(frames), n_max)
    fast = time_calls(lambda i: encoder.encode(i, i / clip.fps, data[i * size:(i + 1) * size]), n)
    each = time_calls(lambda i: encode_frame(frames[i]), n)
    return fast, each


def _replay_delivered(path: Path, n_frames: int) -> tuple[int, float]:
    """Frames a subscriber receives from ``tabow replay PATH --speed 0``, and the seconds from first to last."""
    import subprocess
    import sys

    context = zmq.Context.instance()
    with context.socket(zmq.SUB) as sub:
        sub.setsockopt(zmq.LINGER, 0)
        sub.setsockopt(zmq.RCVHWM, 0)
        sub.setsockopt(zmq.SUBSCRIBE, b"frame.")
        # A receive timeout rather than a poll per message: the counting loop must outpace the replay it times.
        sub.setsockopt(zmq.RCVTIMEO, 5000)
        port = sub.bind_to_random_port("tcp://127.0.0.1")
        command = [sys.executable, "-m", "tabow.tools.cli", "replay", str(path), "--to", f"tcp://127.0.0.1:{port}",
                   "--speed", "0", "--wait-subscribers", "20"]
        replay = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        count, first, last = 0, 0.0, 0.0
        try:
            while count <= n_frames:  # every frame, then the end-of-stream marker
                try:
                    sub.recv()
                except zmq.Again:
                    break
                last = time.perf_counter()
                first = first or last
                count += 1
        finally:
            replay.wait(30)
    frames_received = min(count, n_frames)
    return frames_received, max(last - first, 1e-9)


def bench_train(setup: BenchSetup) -> dict[str, Any]:
    """Seconds per training stage, as timed by ``train_bundle``."""
    t = setup.train_timings
    return {"stages_s": {k[:-2]: float(v) for k, v in t.items() if k != "total_s"}, "total_s": float(t["total_s"])}


def bench_memory(setup: BenchSetup, n_streams: int = 8) -> dict[str, Any]:
    """Traced allocations of a saved-and-loaded model and of streams with full windows."""
    from tabow.engine.recognizer import StreamRecognizer
    from tabow.models.bundle import ModelBundle

    with tempfile.TemporaryDirectory() as folder:
        path = setup.bundle.save(Path(folder) / "model.npz")
        tracemalloc.start()
        before = tracemalloc.get_traced_memory()[0]
        model = ModelBundle.load(path)
        model_bytes = tracemalloc.get_traced_memory()[0] - before
        frames = frames_of(setup.stream)[: round(max(model.window_lengths_s) * setup.stream.fps) + 1]
        before = tracemalloc.get_traced_memory()[0]
        streams = [StreamRecognizer(model, stream=f"s{k}") for k in range(n_streams)]
        for recognizer in streams:
            for frame in frames:
                recognizer.process(frame)
        per_stream = (tracemalloc.get_traced_memory()[0] - before) / n_streams
        tracemalloc.stop()
    return {"model_kb": model_bytes / 1024, "per_stream_kb": per_stream / 1024, "streams_measured": n_streams}


# ---------------------------------------------------------------- peers


def peers_installed() -> bool:
    """Whether the optional ``tabow[peers]`` extra (tslearn and aeon) is importable."""
    return all(importlib.util.find_spec(name) is not None for name in PEER_MODULES)


def _resampled(x: np.ndarray, n: int) -> np.ndarray:
    """``x`` (T, d) linearly interpolated along time to ``n`` frames; the first and last frames are kept."""
    at = np.linspace(0.0, len(x) - 1, n)
    low = np.floor(at).astype(int)
    high = np.minimum(low + 1, len(x) - 1)
    weight = (at - low)[:, None]
    return x[low] * (1.0 - weight) + x[high] * weight


def peer_training_windows(features: Sequence[np.ndarray], labels: Sequence[str], length: int,
                          hop: int) -> tuple[np.ndarray, np.ndarray]:
    """The peers' training windows of one length, cut as the engine cuts its own.

    Parameters
    ----------
    features : sequence of ndarray, each (T_i, d)
        Frame features of the training clips, at the stream's frame rate.
    labels : sequence of str
        Their classes.
    length, hop : int
        Window length and step in frames.

    Returns
    -------
    windows : ndarray, shape (n, length, d)
        Every whole clip linearly resampled to ``length`` frames, then every ``length``-frame
        window inside it at ``hop``-frame steps.
    window_labels : ndarray, shape (n,)
    """
    windows: list[np.ndarray] = []
    window_labels: list[str] = []
    for x, label in zip(features, labels):
        windows.append(_resampled(x, length))
        windows += [x[start:start + length] for start in range(0, len(x) - length + 1, hop)]
        window_labels += [label] * (len(windows) - len(window_labels))
    return np.stack(windows), np.asarray(window_labels)


def _peer_models(seed: int) -> dict[str, tuple[str, Callable[[], Any], bool]]:
    """Each peer's title, a factory of an unfitted classifier, and whether it takes (n, d, T) rather than (n, T, d)."""
    from aeon.classification.convolution_based import MiniRocketClassifier
    from tslearn.neighbors import KNeighborsTimeSeriesClassifier

    return {
        "tslearn_dtw_1nn": ("tslearn 1-NN DTW",
                            lambda: KNeighborsTimeSeriesClassifier(n_neighbors=1, metric="dtw"), False),
        "aeon_minirocket": ("aeon MiniRocket",
                            lambda: MiniRocketClassifier(n_jobs=1, random_state=seed), True),
    }


def _plurality(labels: Sequence[str]) -> str:
    """The most frequent of ``labels`` (shortest window first); a tie goes to the longest window's."""
    counts = {label: labels.count(label) for label in labels}
    most = max(counts.values())
    return next(label for label in reversed(labels) if counts[label] == most)


def bench_peers(setup: BenchSetup, n_points: int = 200, seed: int = 0) -> dict[str, Any]:
    """Cost per decision and accuracy of tslearn 1-NN DTW and aeon MiniRocket next to the engine's.

    The engine runs over the whole stream as it does live, timing each frame that decides.
    ``n_points`` of its decisions, evenly spaced, are kept among those whose every window is full
    of finite frame features and whose newest frame is labelled.  At each, a peer classifies the
    windows of every engine length that end at that frame, as the engine does (frame features from
    the engine's own featurizer, computed beforehand and not timed); its cost is the sum over the
    lengths, its label the plurality of its per-length labels (a tie: the longest window's).  A
    label is right when it is the newest frame's class (for the engine: its top class, before null
    rejection and smoothing).  Each peer is fitted per length on :func:`peer_training_windows` of
    the model's training clips; the fit is timed apart, after an untimed fit of a few windows (aeon compiles its
    kernels in its first fit).

    Returns
    -------
    dict
        ``tabow`` and one entry per peer (``tslearn_dtw_1nn``, ``aeon_minirocket``), each with the
        µs summary per decision and ``accuracy``; the peers add ``ratio`` (peer median ÷ tabow
        median), ``accuracy_by_window``, ``by_window`` (µs per length), ``fit_s`` and
        ``training_windows``; and the sampling and thread counts.
    """
    if not peers_installed():
        raise RuntimeError(PEERS_MISSING)
    import numba
    import threadpoolctl

    # One core against one core: the CLI limits BLAS to one thread, and numba (the engine's
    # kernels and the peers') would otherwise use both cores.
    numba.set_num_threads(1)
    b, clip = setup.bundle, setup.stream
    if clip.frame_labels is None or not setup.train_clips:
        raise ValueError("the peers section needs a stream with frame labels and the training clips")
    times, decisions, lengths = _timed_decisions(b, frames_of(clip))
    features = b.featurizer.transform_positions(clip.positions, clip.fps)
    # Non-finite rows (frames the engine skips or fills) in the trailing longest window rule a point out.
    bad_before = np.concatenate([[0], np.cumsum(~np.isfinite(features).all(axis=1))])
    longest = max(lengths)
    usable = [k for k, d in enumerate(decisions) if d.seq >= longest - 1 and clip.frame_labels[d.seq]
              and bad_before[d.seq + 1] == bad_before[d.seq + 1 - longest]]
    if not usable:
        raise ValueError("no decision of the stream has full windows and a labelled frame")
    picked = [usable[i] for i in np.unique(np.linspace(0, len(usable) - 1, n_points).round().astype(int))]
    seqs = [decisions[k].seq for k in picked]
    truth = np.asarray([clip.frame_labels[s] for s in seqs])
    tabow_us = times[picked]
    result: dict[str, Any] = {
        "points": len(picked), "usable_decisions": len(usable), "decisions": len(decisions),
        "window_frames": list(lengths),
        "threads": {"numba": int(numba.get_num_threads()),
                    "blas": max((lib["num_threads"] for lib in threadpoolctl.threadpool_info()
                                 if lib["user_api"] == "blas"), default=0)},
        "tabow": {**summary(tabow_us), "accuracy": float(np.mean([_top_class(decisions[k]) == t
                                                                    for k, t in zip(picked, truth)]))},
    }
    train = [b.featurizer.transform_clip(c) for c in setup.train_clips]
    train = [x if c.fps == clip.fps else _resampled(x, max(2, round(len(x) * clip.fps / c.fps)))
             for x, c in zip(train, setup.train_clips)]
    train_labels = [c.label for c in setup.train_clips]
    hop = max(1, round(b.metadata["config"]["window_hop_s"] * clip.fps))
    tabow_median = float(np.median(tabow_us))
    for name, (title, make, channels_first) in _peer_models(seed).items():
        order = (0, 2, 1) if channels_first else (0, 1, 2)
        models, fit_s, n_train = {}, 0.0, {}
        for length in lengths:
            X, y = peer_training_windows(train, train_labels, length, hop)
            if not models:
                # aeon compiles its numba kernels in its first fit: a fit of two windows a class first, untimed,
                # keeps the compilation out of fit_s, as the engine's and the peers' predictions are warmed.
                few = np.concatenate([np.flatnonzero(y == label)[:2] for label in np.unique(y)])
                make().fit(np.ascontiguousarray(X[few].transpose(order)), y[few])
            start = time.perf_counter()
            models[length] = make().fit(np.ascontiguousarray(X.transpose(order)), y)
            fit_s += time.perf_counter() - start
            n_train[length] = len(y)
        windows = [{n: np.ascontiguousarray(features[None, s - n + 1:s + 1].transpose(order)) for n in lengths}
                   for s in seqs]
        for length, model in models.items():
            model.predict(windows[0][length])  # compiles the peer's kernels for this shape, untimed
        us = {n: np.empty(len(seqs)) for n in lengths}
        said: dict[int, list[str]] = {n: [] for n in lengths}
        clock = time.perf_counter_ns
        for i, window in enumerate(windows):
            for length, model in models.items():
                start = clock()
                label = model.predict(window[length])[0]
                us[length][i] = (clock() - start) / 1000.0
                said[length].append(str(label))
        total = np.sum([us[n] for n in lengths], axis=0)
        labels = [_plurality([said[n][i] for n in lengths]) for i in range(len(seqs))]
        seconds = {n: f"{n / clip.fps:g} s" for n in lengths}
        result[name] = {
            **summary(total), "title": title,
            "ratio": float(np.median(total) / tabow_median),
            "accuracy": float(np.mean(np.asarray(labels) == truth)),
            "accuracy_by_window": {seconds[n]: float(np.mean(np.asarray(said[n]) == truth)) for n in lengths},
            "by_window": {seconds[n]: summary(us[n]) for n in lengths},
            "fit_s": fit_s, "training_windows": {seconds[n]: n_train[n] for n in lengths},
        }
        log.info("peers %s: median %.0f µs per decision, accuracy %.3f", name, np.median(total),
                 result[name]["accuracy"])
    return result


# ---------------------------------------------------------------- report


def conditions(setup: BenchSetup, args: argparse.Namespace) -> dict[str, Any]:
    b = setup.bundle
    return {
        "cpus": os.cpu_count(), "load_avg_1m": os.getloadavg()[0], "source": setup.source,
        "frame_rate_hz": setup.stream.fps, "window_s": list(b.window_lengths_s), "w": b.n_words,
        "atoms": int(b.classifier.dictionary.shape[1]), "features": int(b.featurizer.n_features_out),
        "quick": bool(args.quick), "e2e_streams": list(args.e2e_streams), "e2e_hz": list(args.e2e_hz),
    }


def _row(name: str, s: dict[str, float], unit: str = "µs") -> str:
    return f"| {name} | {s['median_us']:.1f} | {s['p90_us']:.1f} | {s['p99_us']:.1f} | {unit} |"


def markdown(results: dict[str, Any]) -> str:
    lines = ["| figure | median | p90 | p99 | unit |", "|---|---|---|---|---|"]
    if "per_frame" in results:
        lines += _per_frame_rows(results["per_frame"])
    if "decision" in results:
        d = results["decision"]
        lines.append(_row(f"decision, {d['model_atoms']} atoms, live (warm)", d))
        lines.append(_row(f"decision, {d['model_atoms']} atoms, exact (cold)", d["cold_exact"]))
        lines.append(f"| live class = exact class | {100 * d['live_agrees_with_exact']:.1f} % | | | decisions |")
        if "ensemble_of_two" in d:
            lines.append(_row("decision, two-model ensemble (the model twice), live (warm)", d["ensemble_of_two"]))
        for row in d["sizes"]:
            lines.append(_row(f"decision, {row['atoms']} random atoms, warm", row["warm"]))
            lines.append(_row(f"decision, {row['atoms']} random atoms, cold", row["cold"]))
    for run in results.get("e2e", []):
        lines += _e2e_rows(run)
    if "e2e_max_streams" in results:
        m = results["e2e_max_streams"]
        held = "streams held" if m["searched"] else "most streams run (no search: --quick)"
        lines.append(f"| {held} at {m['hz']:g} Hz without drops | {m['streams']} | | | streams |")
    if "replay" in results:
        r = results["replay"]
        lines.append(f"| replay, `tabow replay --speed 0` to a subscriber ({r['delivered']} of {r['frames']} "
                     f"frames) | {r['frames_per_s']:.0f} | | | frames/s |")
        lines.append(f"| replay recognised by the engine, frame by frame | {r['engine_frames_per_s']:.0f} | | | frames/s |")
        lines.append(_row("replay: a frame encoded by one FrameEncoder (replay's path)", r["encode"]))
        lines.append(_row("replay: a frame encoded by encode_frame (every field checked and packed)",
                          r["encode_frame"]))
    if "train" in results:
        t = results["train"]
        lines += [f"| train: {k} | {v:.2f} | | | s |" for k, v in t["stages_s"].items()]
        lines.append(f"| train: total | {t['total_s']:.2f} | | | s |")
    if "memory" in results:
        m = results["memory"]
        lines.append(f"| memory: loaded model | {m['model_kb']:.0f} | | | KiB |")
        lines.append(f"| memory: per stream | {m['per_stream_kb']:.0f} | | | KiB |")
    peers = results.get("peers")
    if peers is not None:
        lines += _peer_rows(peers)
    c = results["conditions"]
    lines.append("")
    lines.append(f"Conditions: {c['source']}; {c['cpus']} CPUs (load {c['load_avg_1m']:.2f}); "
                 f"{c['frame_rate_hz']:g} Hz streams (e2e: its rates above); windows {c['window_s']} s; "
                 f"w = {c['w']}; {c['atoms']} atoms.")
    if peers is not None and "skipped" not in peers:
        t = peers["threads"]
        lines[-1] += (f" Peers and tabow timed on {t['blas']} BLAS and {t['numba']} numba thread(s), at "
                      f"{peers['points']} of {peers['usable_decisions']} decisions with full windows.")
    return "\n".join(lines)


def _e2e_rows(run: dict[str, Any]) -> list[str]:
    name = (f"e2e {run['hz']:g} Hz × {run['streams']} stream{'s' if run['streams'] != 1 else ''}, frame sent → "
            f"result received ({_losses(run)})")
    if not run["results"]:
        return [f"| {name}: not measured, no result in the run | | | | ms |"]
    return [f"| {name} | {run['p50_ms']:.2f} | {run['p90_ms']:.2f} | {run['p99_ms']:.2f} | ms |",
            f"|   of which in the server (its latency_ms: frame read → result sent) | {run['server_p50_ms']:.2f} | | "
            f"{run['server_p99_ms']:.2f} | ms |"]


def _losses(run: dict[str, Any]) -> str:
    """How many of a run's frames were lost, and where."""
    if not run["drops"]:
        return "no frame lost"
    where = {"queue": "in the server's full queue", "sockets": "on the sockets", "invalid": "refused as invalid"}
    parts = [f"{run['lost'][key]:,} {text}" for key, text in where.items() if run["lost"].get(key)]
    return f"{run['drops']:,} of {run['frames']:,} frames lost: {', '.join(parts)}"


def _per_frame_rows(p: dict[str, Any]) -> list[str]:
    d, c, per = p["deciding"], p["conf_check"], p["per_decision"]
    rate = f"a decision every {d['hop']:.3g} frames"
    rows = [_row("per frame per stream (engine, no decisions)", p)]
    alone = set(p.get("stages_called_alone", ()))
    rows += [_row(f"  stage: {name}" + (" (called alone)" if name in alone else ""), s)
             for name, s in p["stages"].items()]
    rows += [_row(f"per frame per stream (engine, {rate}: deciding frames included)", d),
             f"|   mean per frame: no decisions / {rate} | {p['mean_us']:.1f} / {d['mean_us']:.1f} | | | µs |",
             _row(f"per frame per stream, conf sent, --min-joint-confidence {c['min_joint_confidence']:g} "
                  f"(no decisions)", c),
             _row(f"window update, one {p['window_frames']}-frame window (incremental push)", p["window_push"]),
             _row("  its TA-BoW from scratch, batch NumPy encoder (models.encoding.ta_bow)", p["recompute"]),
             _row("  its TA-BoW from scratch, compiled (one pass over the window's runs)", p["recompute_compiled"]),
             f"| batch NumPy recompute ÷ incremental push | {p['recompute_ratio']:.0f}× | | | ratio |",
             f"| compiled recompute ÷ incremental push | {p['compiled_ratio']:.1f}× | | | ratio |"]
    windows = ", ".join(map(str, per["windows"]))
    rows += [_row(f"per decision, windows of {windows} frames: incremental ({per['hop']} pushes into each, "
                  f"then each read)", per["incremental"]),
             _row("per decision: every window computed from scratch at the decision (compiled)", per["from_scratch"]),
             f"| per decision: incremental ÷ from scratch | {per['incremental_over_scratch']:.1f}× | | | ratio |"]
    return rows


def _peer_rows(p: dict[str, Any]) -> list[str]:
    if "skipped" in p:
        return [f"| peers: skipped ({p['skipped']}) | | | | |"]
    t = p["tabow"]
    rows = [_row(f"peers: tabow decision, all {len(p['window_frames'])} windows", t),
            f"|   tabow accuracy (top class = frame's class) | {100 * t['accuracy']:.1f} % | | | decisions |"]
    for name in ("tslearn_dtw_1nn", "aeon_minirocket"):
        peer = p[name]
        by_window = ", ".join(f"{length} {100 * a:.1f} %" for length, a in peer["accuracy_by_window"].items())
        rows += [_row(f"peers: {peer['title']}, all {len(p['window_frames'])} windows", peer),
                 f"|   ÷ tabow decision | {peer['ratio']:.0f}× | | | ratio |",
                 f"|   accuracy (by window: {by_window}) | {100 * peer['accuracy']:.1f} % | | | decisions |",
                 f"|   fit on {sum(peer['training_windows'].values())} windows (after an untimed warm-up fit) | "
                 f"{peer['fit_s']:.2f} | | | s |"]
    return rows


E2E_HZ, E2E_STREAMS = [30.0, 120.0], [1, 4, 16]
# The options of `tabow bench` itself (dest: flag), which its modes (fuzz, soak, faults) do not take.
BENCH_OPTIONS = {"data": "--data", "only": "--only", "quick": "--quick", "bench_json": "--json", "e2e_hz": "--hz",
                 "e2e_streams": "--streams", "seconds": "--seconds"}


def run(args: argparse.Namespace) -> int:
    args.e2e_hz, args.e2e_streams = args.e2e_hz or E2E_HZ, args.e2e_streams or E2E_STREAMS
    if args.seconds is None:
        args.seconds = 1.5 if args.quick else 10.0
    only = set(args.only or SECTIONS)
    if "peers" in only and not peers_installed():
        if args.only:
            raise SystemExit(f"tabow bench: {PEERS_MISSING}")
        only.discard("peers")
    if "e2e" in only:
        _check_seconds(args.seconds)
    if args.data:
        hdm05_root(args.data)
    fps = 120.0
    setup = hdm05_setup(args.data, args.quick) if args.data else generated_setup(args.quick, fps)
    if setup.stream.fps != fps:
        setup.stream = _at_rate(setup.stream, fps)
    results: dict[str, Any] = {"conditions": conditions(setup, args)}
    if "per-frame" in only:
        results["per_frame"] = bench_per_frame(setup)
    if "decision" in only:
        sizes = (50, 200) if args.quick else (50, 100, 250, 500, 1000)
        results["decision"] = bench_decision(setup, sizes, 1200 if args.quick else 8000)
    if "e2e" in only:
        e2e = bench_e2e(setup, args.e2e_hz, args.e2e_streams, args.seconds, not args.quick)
        results["e2e"] = e2e["runs"]
        results["e2e_max_streams"] = e2e["max_streams_without_drops"]
    if "replay" in only:
        results["replay"] = bench_replay(setup)
    if "train" in only:
        results["train"] = bench_train(setup)
    if "memory" in only:
        results["memory"] = bench_memory(setup, 2 if args.quick else 8)
    if "peers" in only:
        results["peers"] = bench_peers(setup, 10 if args.quick else 200)
    elif not args.only:
        results["peers"] = {"skipped": PEERS_MISSING}
    print(markdown(results))
    if args.bench_json:
        from .reports import finite

        replace_text(args.bench_json, json.dumps(finite(results), indent=2, allow_nan=False))
    return 0


def first_decision_s(windows_s: Sequence[float] = WINDOWS_S) -> float:
    """When a fresh stream's first decision can come at the latest, in seconds from its first frame: its shortest
    window ``MIN_FILL`` full, then its next decision slot."""
    from tabow.engine.recognizer import DECISION_RATE_HZ, MIN_FILL

    return MIN_FILL * min(windows_s) + 1.0 / DECISION_RATE_HZ


def _check_seconds(seconds: float) -> None:
    """Refuse an e2e run too short for any stream to decide: it would measure no latency at all."""
    from tabow.engine.recognizer import MIN_FILL

    first = first_decision_s()
    if seconds < first:
        raise SystemExit(f"tabow bench: --seconds {seconds:g} is shorter than a stream's first decision ({first:g} s: "
                         f"its shortest window, {min(WINDOWS_S):g} s, {MIN_FILL:.0%} full, then its next decision "
                         f"slot), so the e2e runs would measure nothing; give at least --seconds {first:g}")


def _without_bench_options(mode: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """``mode`` refusing the options of ``tabow bench`` itself, given before the mode's name, which it ignores."""
    def checked(args: argparse.Namespace) -> int:
        given = [flag for dest, flag in BENCH_OPTIONS.items() if getattr(args, dest) not in (None, False)]
        if given:
            raise SystemExit(f"tabow bench {args.mode}: {', '.join(given)} "
                             f"{'is an option' if len(given) == 1 else 'are options'} of `tabow bench` itself, "
                             f"which {args.mode} does not take; see `tabow bench {args.mode} -h`")
        return mode(args)
    return checked


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="measure the live path: per frame, decisions, end to end, replay, training, "
                                     "and against peers with tabow[peers]")
    p.add_argument("--data", help="a folder holding hdm05/ (or the hdm05 folder); default: generated motion")
    p.add_argument("--only", nargs="+", choices=SECTIONS, help="run only these sections")
    p.add_argument("--quick", action="store_true", help="a short run (small model, short e2e runs)")
    p.add_argument("--json", dest="bench_json", type=arguments.output_file(kind="report"),
                   help="also write the results as JSON here")
    p.add_argument("--hz", dest="e2e_hz", type=arguments.frame_rate, nargs="+",
                   help=f"e2e frame rates (default {' '.join(f'{hz:g}' for hz in E2E_HZ)})")
    p.add_argument("--streams", dest="e2e_streams", type=arguments.positive_int, nargs="+",
                   help=f"e2e concurrent stream counts (default {' '.join(map(str, E2E_STREAMS))})")
    p.add_argument("--seconds", type=arguments.positive_number,
                   help="e2e seconds per configuration (default 10, 1.5 with --quick; 10 s gives about 1,300 results "
                        "at 120 Hz x 16 streams for the p99)")
    p.set_defaults(func=run)
    # Hostile and long-running load and faults are benchmarks of the server too: `tabow bench fuzz`, `soak`, `faults`.
    modes = p.add_subparsers(dest="mode", metavar="{fuzz,soak,faults}")
    stress.add_parsers(modes)
    faults.add_parsers(modes)
    for mode in modes.choices.values():
        mode.set_defaults(func=_without_bench_options(mode.get_default("func")))
