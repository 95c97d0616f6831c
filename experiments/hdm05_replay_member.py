"""HDM05 replay: a second model of other frame features beside the default one (an ensemble, as ``tabow
serve --member``), chosen on the training actors.

    python experiments/hdm05_replay_member.py --data ../shared/data

Each training actor's clips (bd, bk, dg) are replayed one by one into models trained on the other two, as
``tabow eval hdm05 --protocol replay`` replays the test actors' into models of all three: the default
features, the body block with the velocity over 0.2 s, the 0.2 s velocity alone, and the default model with
each of the other two as its member, each at window length power 0 and 2.  The figures are pooled over the
three folds; the test actors are not replayed.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from tabow.streamer.datasets import load_hdm05
from tabow.tools import stream_eval
from tabow.tools.cli import dataset_dir
from tabow.tools.protocols import HDM05_MEMBER_FEATURES, HDM05_TRAIN_ACTORS
from tabow.tools.training import TrainConfig, train_bundle

FEATURES = {"default": {}, "body": HDM05_MEMBER_FEATURES, "velocity": {"velocity_span_s": 0.2}}
SERVED = {"default": ("default", ()), "body": ("body", ()), "velocity": ("velocity", ()),
          "default+body": ("default", ("body",)), "default+velocity": ("default", ("velocity",))}
POWERS = (0.0, 2.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    root = dataset_dir("hdm05", args.data)
    hits = {(name, power): 0.0 for name in SERVED for power in POWERS}
    shares = {key: [] for key in hits}
    total = 0
    for held in HDM05_TRAIN_ACTORS:
        train = load_hdm05(root, actors=tuple(a for a in HDM05_TRAIN_ACTORS if a != held), cache=True)
        clips = load_hdm05(root, actors=(held,), cache=True)
        bundles = {name: train_bundle(train, TrainConfig(**features)) for name, features in FEATURES.items()}
        counts = set()
        for (name, power) in hits:
            model, members = SERVED[name]
            row = stream_eval.clip_replay_row(bundles[model], clips, stream_eval.StreamEvalConfig(),
                                              window_length_power=power, members=[bundles[m] for m in members])
            counts.add(row["decisions"])
            hits[name, power] += row["decision_accuracy_pooled"] * row["decisions"]
            shares[name, power].append(row["decision_accuracy"])
            print(f"-> {held}, {name}, power {power:g}: per clip {row['decision_accuracy']:.4f}, pooled "
                  f"{row['decision_accuracy_pooled']:.4f}", flush=True)
        (judged,) = counts  # every variant judges the same decisions: which ones depends on the clips alone
        total += judged
    for name, power in hits:
        print(f"{name:17s} power {power:g}: pooled over the three folds {hits[name, power] / total:.4f}, mean of the "
              f"folds' per-clip means {np.mean(shares[name, power]):.4f} ({total} decisions)")


if __name__ == "__main__":
    main()
