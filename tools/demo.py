"""``tabow demo``: train, serve, replay and print live labels, end to end over real ZeroMQ sockets.

With no data it trains on generated motion and replays a generated stream of
a performer the model never saw; with ``--data`` it trains on HDM05's
training actors (bd, bk, dg) and replays held-out clips of the test actors
back to back, or with ``--dataset cmu-mocap6`` trains on four CMU takes as
their evaluation does and replays the fifth, one exercise after another.
Either way the frames go through ``FramePublisher`` →
``RecognitionServer`` → a plain SUB socket, exactly as in deployment.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tabow.streamer.clip import Clip, back_to_back
from tabow.models.serving import ServingSettings
from tabow.tools.arguments import null_threshold, positive_int, replay_speed, still_threshold, whole_number
from tabow.tools.live import with_still_threshold
from tabow.tools.stop_request import StopRequest

if TYPE_CHECKING:
    from tabow.tools.training import TrainConfig


# Codebook size of the generated and HDM05 demos (tabow demo --words).
DEMO_WORDS = 32


@dataclass
class DemoPlan:
    """What the demo trains on and with (the config's serving settings say how the server decides), and what
    it replays."""

    train: list[Clip]
    stream: Clip
    description: str
    config: TrainConfig
    extra_windows: list[Clip] = field(default_factory=list)


def generated_plan(seed: int, segments: int, words: int | None) -> DemoPlan:
    from tabow.streamer.generated import MotionGenerator

    library = MotionGenerator(seed=seed).library(n_per_class=5, n_subjects=3)
    stream = MotionGenerator(seed=seed + 1).stream(n_segments=segments)
    return DemoPlan(library, stream, "generated motion (7 actions, 3 performers; an unseen performer streams)",
                    demo_train_config(words or DEMO_WORDS))


def hdm05_plan(data: str, seed: int, words: int | None, n_clips: int = 8) -> DemoPlan:
    from tabow.streamer import datasets
    from tabow.tools.cli import dataset_dir
    from tabow.tools.protocols import HDM05_TEST_ACTORS, HDM05_TRAIN_ACTORS

    root = dataset_dir("hdm05", data)
    train = datasets.load_hdm05(root, actors=HDM05_TRAIN_ACTORS, cache=True)
    test = datasets.load_hdm05(root, actors=HDM05_TEST_ACTORS, cache=True)
    for clips, actors in ((train, HDM05_TRAIN_ACTORS), (test, HDM05_TEST_ACTORS)):
        if not clips:
            raise SystemExit(f"tabow demo: no HDM05 clips of {', '.join(actors)} in {root} (HDM_<actor>_*.amc with "
                             "their HDM_<actor>.asf); --dataset cmu-mocap6 streams a CMU take instead")
    rng = np.random.default_rng(seed)
    picked = [test[i] for i in rng.choice(len(test), size=min(n_clips, len(test)), replace=False)]
    stream = back_to_back(picked, source="hdm05 test actors")
    # A folder holding some of the actors names those it has, not the protocol's five.
    description = (f"HDM05: train {', '.join(sorted({c.subject for c in train}))} ({len(train)} clips); stream "
                   f"{len(picked)} clips of {', '.join(sorted({c.subject for c in picked}))}")
    return DemoPlan(train, stream, description, demo_train_config(words or DEMO_WORDS))


def cmu_plan(data: str, seed: int, words: int | None) -> DemoPlan:
    """Train on four CMU mocap6 takes as the evaluation does, stream the fifth (the shortest at seed 0).

    The server decides as such a model is served (:data:`~tabow.tools.cmu_eval.SERVING`): 30 times a
    second, entering a label at once and bridging 12 decisions of no action.
    """
    from tabow.streamer import datasets
    from tabow.tools.cli import dataset_dir
    from tabow.tools.cmu_eval import default_train_config, recording_training_set

    root = dataset_dir("cmu-mocap6", data)
    takes = datasets.load_cmu_mocap6(root, cache=True)
    if len(takes) < 2:
        raise SystemExit(f"tabow demo: {len(takes)} CMU mocap6 takes in {root}; it trains on all but one and "
                         "streams that one")
    test = int(np.argsort([t.n_frames for t in takes], kind="stable")[seed % len(takes)])
    config = default_train_config()
    if words:
        config = replace(config, n_words=words)
    train, extra = recording_training_set([t for k, t in enumerate(takes) if k != test], config.window_lengths_s)
    name = Path(takes[test].source or f"take {test}").stem
    return DemoPlan(train, takes[test], f"CMU mocap6: train the other four takes ({len(train)} exercise segments, "
                    f"{len(extra)} windows across changes); stream take {name}", config, extra)


PLANS = {"hdm05": hdm05_plan, "cmu-mocap6": cmu_plan}


def demo_train_config(words: int) -> TrainConfig:
    """What the demo trains with: windows of 1 and 2 s and a short DNP-DL, so it starts in seconds."""
    from tabow.tools.training import TrainConfig

    return TrainConfig(n_words=words, window_lengths_s=(1.0, 2.0), window_hop_s=0.5, dnpdl={"max_iter": 8})


def _listen(endpoint: str, stop: threading.Event, out: list[dict], truth: np.ndarray | None, every: int,
            closed: Callable[[], None]) -> None:
    """Print results as they arrive (validated as any subscriber's): every event, and one decision in
    ``every`` between them; call ``closed`` and stop when the reader of the output has gone away."""
    from tabow.streamer.protocol import RESULT_PREFIX
    from tabow.streamer.subscriber import ResultSubscriber

    with ResultSubscriber(endpoint, (RESULT_PREFIX,)) as results:
        while not stop.is_set():
            delivery = results.receive(timeout_ms=100)
            if delivery is None:
                continue
            msg = delivery.payload
            out.append(msg)
            if msg.get("event") == "end" or len(out) % every and not msg.get("event"):
                continue
            true = truth[min(msg["seq"], len(truth) - 1)] if truth is not None else ""
            near = ", ".join(f"{n['clip']}" for n in msg["neighbors"][:3])
            label = msg["label"] or f"(no action: {msg['why']})"
            event = f" [{msg['event']}]" if msg.get("event") else ""
            try:
                print(f"  t={msg['t']:6.2f}s  truth {true or '(idle)':>14}  ->  {label:<14} conf "
                      f"{msg['confidence']:.2f}{event}  {msg['latency_ms']:5.1f} ms  neighbours: {near}", flush=True)
            except BrokenPipeError:  # `tabow demo | head`: it was this thread's traceback, and the stream went on
                closed()
                return


def run(args: argparse.Namespace) -> int:
    from tabow.engine.limits import ServerLimits, window_bytes
    from tabow.engine.recognizer import DECISION_RATE_HZ
    from tabow.engine.server import RecognitionServer, on_stop_signals
    from tabow.streamer.publishers import FramePublisher
    from tabow.streamer.sources import ClipSource
    from tabow.tools.training import train_bundle

    start = time.perf_counter()
    if args.dataset and not args.data:
        raise SystemExit(f"tabow demo: --dataset {args.dataset} needs --data, the folder holding it (without both, "
                         "the demo runs on generated motion)")
    plan = PLANS[args.dataset or "hdm05"](args.data, args.seed, args.words) if args.data else \
        generated_plan(args.seed, args.segments, args.words)
    print(f"tabow demo: {plan.description}")
    try:
        bundle = train_bundle(plan.train, plan.config, extra_windows=plan.extra_windows,
                              progress=lambda m: print(f"  [{time.perf_counter() - start:5.1f} s] train: {m}",
                                                       flush=True))
    except ValueError as exc:  # what the training data cannot take, as tabow train says it: more words than frames
        raise SystemExit(f"tabow demo: {exc}") from None
    settings = ServingSettings(null_threshold=args.null_threshold).over(bundle.serving)
    bundle = with_still_threshold(settings.apply(bundle), args.still_threshold)
    print(f"  model: {len(bundle.classes)} classes, w={bundle.n_words}, "
          f"trained in {bundle.metadata['timings']['total_s']:.1f} s; "
          f"null threshold {_threshold(bundle.null_threshold, args.null_threshold)}, "
          f"stillness threshold {_threshold(bundle.still_threshold, args.still_threshold, ' m')}")
    results: list[dict] = []
    stop = threading.Event()
    # The demo streams its own stream to its own model: the window-memory limit only needs to let it in.
    own = window_bytes(bundle.n_words, bundle.window_lengths_s, plan.stream.fps)
    limits = ServerLimits(max_window_bytes=max(ServerLimits.max_window_bytes, own))
    server = RecognitionServer(bundle, "tcp://127.0.0.1:*", "tcp://127.0.0.1:*", limits=limits,
                               **settings.engine_options())
    # About two printed decisions a second at any decision rate.
    every = max(1, round((settings.decision_rate_hz or DECISION_RATE_HZ) / 2))
    interrupted, output_closed = StopRequest(), threading.Event()

    def close_output() -> None:
        output_closed.set()
        interrupted.set()  # the stream ends at once

    with server.serve_in_thread():
        listener = threading.Thread(target=_listen, args=(server.results_address, stop, results,
                                                          plan.stream.frame_labels, every, close_output), daemon=True)
        listener.start()
        time.sleep(0.3)  # let the result subscription reach the server's PUB (slow joiner)
        print(f"  server: frames {server.frames_address}, results {server.results_address}; "
              f"replaying {plan.stream.duration:.1f} s at {args.speed}x")
        with FramePublisher(server.frames_address) as publisher, ExitStack() as signals:
            # Ctrl-C (SIGTERM, a hangup) while streaming ends the stream and still prints what the server said of it.
            signals.callback(on_stop_signals(interrupted.by_signal, hangup=True))
            publisher.wait_for_subscribers(1, 5.0)
            publisher.replay(ClipSource(plan.stream, "demo", speed=args.speed), stop=interrupted)
        if output_closed.is_set():
            raise BrokenPipeError  # what `tabow` says of a reader gone: nothing, exit status 141, as listen's
        if interrupted.is_set():
            print("  stopped: the stream ends here")
        time.sleep(0.5)
        stop.set()
        listener.join(2.0)
        health = server.health()
    summarise(results, plan.stream, health)
    print(f"done in {time.perf_counter() - start:.1f} s")
    return interrupted.status()  # 130 after a Ctrl-C, as every command stopped by one


def _threshold(value: float | None, given: float | None, unit: str = "") -> str:
    """A threshold for the model line: its value, whether the command line gave it, or "none"."""
    text = "none" if value is None else f"{value:.3g}{unit}"
    return text + (" (given)" if given is not None else "")


def _one_result_per_decision(results: list[dict]) -> dict[tuple[str, int], dict]:
    """A decision publishes one result per event; an ``end`` carries the label it ends, not the new one."""
    out: dict[tuple[str, int], dict] = {}
    for r in results:
        key = (r["stream"], r["seq"])
        if r.get("event") == "end":
            out.setdefault(key, {**r, "label": None})
        else:
            out[key] = r
    return out


def summarise(results: list[dict], stream: Clip, health: dict) -> None:
    """Decision accuracy against the stream's frame labels, and the server's counters."""
    truth = stream.frame_labels
    # The `end` sent when the stream ends (its `ended` says why) closes a segment and is no decision (the server
    # does not count it as one either), wherever the stream ended: at its last frame or at a Ctrl-C.
    decisions = [r for r in _one_result_per_decision(results).values()
                 if r.get("ended") is None and r["seq"] < len(truth)]
    scored = [(truth[r["seq"]], r["label"] or "") for r in decisions]
    acted = [(t, p) for t, p in scored if t]
    correct = sum(t == p for t, p in acted)
    idle = [p for t, p in scored if not t]
    latency = np.median([r["latency_ms"] for r in decisions]) if decisions else float("nan")
    between = f", between them {idle.count('')}/{len(idle)} say no action" if idle else ""
    print(f"  {len(decisions)} decisions, {sum(1 for r in results if r.get('event') == 'start')} segments; "
          f"during actions {correct}/{len(acted)} decisions name the true action{between}; "
          f"median latency in the server {latency:.1f} ms (its latency_ms: frame read → result sent)")
    print(f"  health: frames {health.get('frames')}, invalid {health.get('invalid')}, "
          f"dropped {health.get('dropped')}, decisions {health.get('decisions')}")


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="train, serve, replay and print live labels (generated motion without --data)")
    p.add_argument("--data", help="a folder holding the dataset's folder (or that folder itself)")
    p.add_argument("--dataset", choices=sorted(PLANS),
                   help="with --data: HDM05 (the default: train bd, bk, dg; stream clips of mm and tr back to back) "
                        "or CMU mocap6 (train four takes; stream the fifth, the shortest unless --seed picks another)")
    p.add_argument("--speed", type=replay_speed, default=2.0, help="replay speed (1 = real time)")
    p.add_argument("--words", type=positive_int, help=f"codebook size ({DEMO_WORDS}; cmu-mocap6: its evaluation's 128)")
    p.add_argument("--seed", type=whole_number, default=0,
                   help="the draw of the generated library and stream (with --data: of the clips or take "
                        "streamed)")
    p.add_argument("--segments", type=positive_int, default=6, help="actions in the generated stream")
    p.add_argument("--null-threshold", type=null_threshold, metavar="T",
                   help="decisions less confident than T say no action, instead of the calibrated threshold")
    p.add_argument("--still-threshold", type=still_threshold, metavar="M",
                   help="a body whose joints spread less than M metres over the shortest window is no action, "
                        "instead of the calibrated stillness threshold (0: never)")
    p.set_defaults(func=run)
