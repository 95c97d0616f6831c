"""HDM05 replay: how much a decision prefers its longer windows (``window_length_power``), chosen on the
training actors.

    python experiments/hdm05_window_length_power.py --data ../shared/data

Each training actor's clips (bd, bk, dg) are replayed one by one into a model trained on the other two, as
``tabow eval hdm05 --protocol replay`` replays the test actors' into a model of all three, at each power
of the grid; the figures are pooled over the three folds.  A decision goes by the window of highest
confidence times its length to the power (0: confidence alone, the engine's default).  The test actors
are not replayed.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from tabow.streamer.datasets import load_hdm05
from tabow.tools import stream_eval
from tabow.tools.cli import dataset_dir
from tabow.tools.protocols import HDM05_TRAIN_ACTORS
from tabow.tools.training import TrainConfig, train_bundle

POWERS = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--powers", type=float, nargs="+", default=list(POWERS))
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    root = dataset_dir("hdm05", args.data)
    hits = {power: 0.0 for power in args.powers}
    shares = {power: [] for power in args.powers}
    total = 0
    for held in HDM05_TRAIN_ACTORS:
        others = tuple(a for a in HDM05_TRAIN_ACTORS if a != held)
        bundle = train_bundle(load_hdm05(root, actors=others, cache=True), TrainConfig())
        clips = load_hdm05(root, actors=(held,), cache=True)
        counts = set()
        for power in args.powers:
            row = stream_eval.clip_replay_row(bundle, clips, stream_eval.StreamEvalConfig(),
                                              window_length_power=power)
            counts.add(row["decisions"])
            hits[power] += row["decision_accuracy_pooled"] * row["decisions"]
            shares[power].append(row["decision_accuracy"])
            print(f"{'+'.join(others)} -> {held}, power {power:g}: per clip {row['decision_accuracy']:.4f}, "
                  f"pooled {row['decision_accuracy_pooled']:.4f} ({row['decisions']} decisions)", flush=True)
        (judged,) = counts  # every power judges the same decisions: which ones depends on the clips alone
        total += judged
    for power in args.powers:
        print(f"power {power:g}: pooled over the three folds {hits[power] / total:.4f}, mean of the folds' "
              f"per-clip means {np.mean(shares[power]):.4f} ({total} decisions)")


if __name__ == "__main__":
    main()
