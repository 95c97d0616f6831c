"""``tabow demo``: train, serve, replay and print live labels, end to end over real ZeroMQ sockets.

With no data it trains on generated motion and replays a generated stream of
a performer the model never saw; with ``--data`` it trains on HDM05's
training actors (bd, bk, dg) and replays held-out clips of the test actors
back to back.  Either way the frames go through ``FramePublisher`` →
``RecognitionServer`` → a plain SUB socket, exactly as in deployment.
"""

from __future__ import annotations

import argparse
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import msgpack
import numpy as np
import zmq

from tabow.streamer.clip import Clip
from tabow.tools.live import null_threshold, still_threshold, with_thresholds

if TYPE_CHECKING:
    from tabow.tools.training import TrainConfig


@dataclass
class DemoPlan:
    """What the demo trains on and what it replays."""

    train: list[Clip]
    stream: Clip
    description: str


def generated_plan(seed: int, segments: int) -> DemoPlan:
    from tabow.streamer.generated import MotionGenerator

    library = MotionGenerator(seed=seed).library(n_per_class=5, n_subjects=3)
    stream = MotionGenerator(seed=seed + 1).stream(n_segments=segments)
    return DemoPlan(library, stream, "generated motion (7 actions, 3 performers; an unseen performer streams)")


def hdm05_plan(data: str, seed: int, n_clips: int = 8) -> DemoPlan:
    from tabow.streamer import datasets
    from tabow.tools.cli import dataset_dir
    from tabow.tools.protocols import HDM05_TEST_ACTORS, HDM05_TRAIN_ACTORS

    root = dataset_dir("hdm05", data)
    train = datasets.load_hdm05(root, actors=HDM05_TRAIN_ACTORS, cache=True)
    test = datasets.load_hdm05(root, actors=HDM05_TEST_ACTORS, cache=True)
    rng = np.random.default_rng(seed)
    picked = [test[i] for i in rng.choice(len(test), size=min(n_clips, len(test)), replace=False)]
    positions = np.concatenate([c.positions for c in picked])
    labels = np.concatenate([np.full(c.n_frames, c.label) for c in picked])
    stream = Clip(positions, picked[0].fps, picked[0].layout, source="hdm05 test actors", frame_labels=labels)
    return DemoPlan(train, stream, f"HDM05: train bd, bk, dg ({len(train)} clips); stream {len(picked)} clips of mm, tr")


def demo_train_config(words: int) -> TrainConfig:
    """What the demo trains with: windows of 1 and 2 s and a short DNP-DL, so it starts in seconds."""
    from tabow.tools.training import TrainConfig

    return TrainConfig(n_words=words, window_lengths_s=(1.0, 2.0), window_hop_s=0.5, dnpdl={"max_iter": 8})


def _listen(endpoint: str, stop: threading.Event, out: list[dict], truth: np.ndarray | None, fps: float) -> None:
    """Print results as they arrive (the same decoding any plain consumer does)."""
    context = zmq.Context.instance()
    with context.socket(zmq.SUB) as sub:
        sub.setsockopt(zmq.LINGER, 0)
        sub.setsockopt(zmq.SUBSCRIBE, b"result.")
        sub.connect(endpoint)
        poller = zmq.Poller()
        poller.register(sub, zmq.POLLIN)
        while not stop.is_set():
            if not poller.poll(100):
                continue
            msg = msgpack.unpackb(sub.recv().partition(b" ")[2], raw=False)
            out.append(msg)
            if msg.get("event") == "end" or len(out) % 5 and not msg.get("event"):
                continue
            true = truth[min(msg["seq"], len(truth) - 1)] if truth is not None else ""
            near = ", ".join(f"{n['clip']}" for n in msg["neighbors"][:3])
            label = msg["label"] or "(no action)"
            print(f"  t={msg['t']:6.2f}s  truth {true or '(idle)':>14}  ->  {label:<14} conf {msg['confidence']:.2f}"
                  f"  {msg['latency_ms']:5.1f} ms  neighbours: {near}", flush=True)


def run(args: argparse.Namespace) -> int:
    from tabow.engine.server import RecognitionServer
    from tabow.streamer.publishers import FramePublisher
    from tabow.streamer.sources import ClipSource
    from tabow.tools.training import train_bundle

    start = time.perf_counter()
    plan = hdm05_plan(args.data, args.seed) if args.data else generated_plan(args.seed, args.segments)
    print(f"tabow demo: {plan.description}")
    bundle = train_bundle(plan.train, demo_train_config(args.words),
                          progress=lambda m: print(f"  [{time.perf_counter() - start:5.1f} s] train: {m}", flush=True))
    bundle = with_thresholds(bundle, args)
    print(f"  model: {len(bundle.classes)} classes, w={bundle.n_words}, "
          f"trained in {bundle.metadata['timings']['total_s']:.1f} s; "
          f"null threshold {_threshold(bundle.null_threshold, args.null_threshold)}, "
          f"stillness threshold {_threshold(bundle.still_threshold, args.still_threshold, ' m')}")
    results: list[dict] = []
    stop = threading.Event()
    server = RecognitionServer(bundle, "tcp://127.0.0.1:*", "tcp://127.0.0.1:*")
    with server.serve_in_thread():
        listener = threading.Thread(target=_listen, args=(server.results_address, stop, results,
                                                          plan.stream.frame_labels, plan.stream.fps), daemon=True)
        listener.start()
        time.sleep(0.3)  # let the result subscription reach the server's PUB (slow joiner)
        print(f"  server: frames {server.frames_address}, results {server.results_address}; "
              f"replaying {plan.stream.duration:.1f} s at {args.speed}x")
        with FramePublisher(server.frames_address) as publisher:
            publisher.wait_for_subscribers(1, 5.0)
            publisher.replay(ClipSource(plan.stream, "demo", speed=args.speed))
        time.sleep(0.5)
        stop.set()
        listener.join(2.0)
        health = server.health()
    summarise(results, plan.stream, health)
    print(f"done in {time.perf_counter() - start:.1f} s")
    return 0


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
    decisions = list(_one_result_per_decision(results).values())
    scored = [(truth[min(r["seq"], len(truth) - 1)], r["label"] or "") for r in decisions]
    acted = [(t, p) for t, p in scored if t]
    correct = sum(t == p for t, p in acted)
    idle = [p for t, p in scored if not t]
    latency = np.median([r["latency_ms"] for r in decisions]) if decisions else float("nan")
    print(f"  {len(decisions)} decisions, {sum(1 for r in results if r.get('event') == 'start')} segments; "
          f"during actions {correct}/{len(acted)} decisions name the true action, between them "
          f"{idle.count('')}/{len(idle)} say no action; median latency {latency:.1f} ms")
    print(f"  health: frames {health.get('frames')}, invalid {health.get('invalid')}, "
          f"dropped {health.get('dropped')}, decisions {health.get('decisions')}")


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="train, serve, replay and print live labels (generated motion without --data)")
    p.add_argument("--data", help="a folder holding hdm05/ (or the hdm05 folder itself)")
    p.add_argument("--speed", type=float, default=2.0, help="replay speed (1 = real time)")
    p.add_argument("--words", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--segments", type=int, default=6, help="actions in the generated stream")
    p.add_argument("--null-threshold", type=null_threshold, metavar="T",
                   help="decisions less confident than T say no action, instead of the calibrated threshold")
    p.add_argument("--still-threshold", type=still_threshold, metavar="M",
                   help="a body whose joints spread less than M metres over the shortest window is no action, "
                        "instead of the calibrated stillness threshold (0: never)")
    p.set_defaults(func=run)
