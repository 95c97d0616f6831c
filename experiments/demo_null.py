"""The demo's no-action thresholds over draws of its generated library, at several straddle weights.

    python experiments/demo_null.py --seeds 0 1 2 3 4 5 --weights 0 0.05 1
    python experiments/demo_null.py --weights 0 0.05 0.2 1 --still-quantile none

For each seed, trains the demo's model (``tabow demo --seed S``: 35 generated clips of three performers)
once per ``TrainConfig.straddle_weight`` (with the stillness quantile given, or none) and replays two streams of an unseen performer through the
engine: the demo's own stream (idle gaps of 0.5-1.5 s) and one with gaps of 5-8 s.  Prints, summed over
the seeds, how many decisions during actions name the true action, how many between actions say no
action, and how many of the long gaps' decisions at least 2 s (the longest window) into a gap say no
action; the same with null threshold 0 (the stillness threshold, if any, kept) beside them.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import replace

import numpy as np
import threadpoolctl

from tabow.streamer.clip import Clip
from tabow.streamer.generated import MotionGenerator
from tabow.tools.demo import demo_train_config, generated_plan
from tabow.tools.stream_eval import replay
from tabow.tools.training import TrainConfig, train_bundle


def idle_run(labels: np.ndarray) -> np.ndarray:
    """Per frame, how many frames the idle gap it is in has lasted (0 during actions)."""
    out = np.zeros(len(labels), dtype=np.intp)
    for i, idle in enumerate(labels == ""):
        out[i] = (out[i - 1] + 1 if i else 1) if idle else 0
    return out


def tally(bundle, stream: Clip, deep_s: float) -> np.ndarray:
    """[right in actions, decisions in actions, no action between, decisions between, no action deep in
    a gap, decisions deep in a gap] over one replay."""
    truth = stream.frame_labels
    decisions = [d for d in replay(bundle, stream) if d.scores]
    seq = np.minimum([d.seq for d in decisions], len(truth) - 1)
    said = np.asarray([d.label or "" for d in decisions])
    true = truth[seq]
    acting = true != ""
    deep = idle_run(truth)[seq] >= deep_s * stream.fps
    return np.array([np.sum(said[acting] == true[acting]), acting.sum(), np.sum(said[~acting] == ""),
                     (~acting).sum(), np.sum(said[deep] == ""), deep.sum()])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(6)))
    parser.add_argument("--weights", type=float, nargs="+", default=[0.0, 0.05, 0.2, 1.0])
    parser.add_argument("--words", type=int, default=32, help="as tabow demo --words")
    parser.add_argument("--segments", type=int, default=6, help="as tabow demo --segments")
    parser.add_argument("--still-quantile", type=lambda t: None if t == "none" else float(t),
                        default=TrainConfig.still_quantile, help="TrainConfig.still_quantile ('none': no stillness)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    threadpoolctl.threadpool_limits(1)
    totals: dict[str, np.ndarray] = {}
    for seed in args.seeds:
        plan = generated_plan(seed, args.segments, words=None)
        long_gaps = MotionGenerator(seed=seed + 1).stream(n_segments=8, idle_s=(5.0, 8.0))
        for weight in args.weights:
            config = replace(demo_train_config(args.words), straddle_weight=weight, still_quantile=args.still_quantile)
            bundle = train_bundle(plan.train, config)
            runs = {f"straddle weight {weight:g}": bundle, "null threshold 0": replace(bundle, null_threshold=0.0)}
            if weight != args.weights[0]:
                runs.pop("null threshold 0")
            for name, model in runs.items():
                counts = np.r_[tally(model, plan.stream, 2.0), tally(model, long_gaps, 2.0)]
                totals[name] = totals.get(name, 0) + counts
            print(f"seed {seed} weight {weight:g}: threshold {bundle.null_threshold:.3f}", flush=True)
    stillness = "no stillness threshold" if args.still_quantile is None else f"still quantile {args.still_quantile:g}"
    print(f"| {stillness} | demo stream: right in actions | no action between | long gaps: right in actions | "
          "no action 2 s into a gap |\n|---|---|---|---|---|")
    for name, c in totals.items():
        print(f"| {name} | {c[0]}/{c[1]} ({c[0] / c[1]:.1%}) | {c[2]}/{c[3]} | {c[6]}/{c[7]} ({c[6] / c[7]:.1%}) | "
              f"{c[10]}/{c[11]} ({c[10] / c[11]:.1%}) |")


if __name__ == "__main__":
    main()
