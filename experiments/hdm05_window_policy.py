"""HDM05 replay: which of the engine's windows (1, 2 and 3 s) a live decision goes by.

    python experiments/hdm05_window_policy.py --data ../shared/data                # development: bd+bk, dg
    python experiments/hdm05_window_policy.py --data ../shared/data --policy P --test   # bd+bk+dg, mm+tr

The engine decides by the window of the highest rejection score (``best_of_windows``).  A 1 s window sees
part of a motion: the end of a basketball throw, arms up, reads as grabHighR with more confidence than the
3 s window that holds the whole throw.  The other policies here:

- ``mean``: the class scores (inverse residuals, each window's summing to 1) averaged over the usable
  windows, their concentration indices too, as an ensemble's members are; neighbours from the longest;
- ``longest``: the longest usable window alone.

Each policy replays the development actor's clips (a model trained on bd and bk replaying dg, as the
live FISTA budget was chosen), and with ``--test`` the protocol's test clips (trained on bd, bk and dg),
scored as ``tabow eval hdm05 --protocol replay`` scores them: the mean over clips of each clip's share of
decisions after its first second naming its class, and the share of all those decisions.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

import tabow.engine.recognizer as recognizer
from tabow.engine.decisions import best_of_windows, concentration_index
from tabow.streamer.datasets import load_hdm05
from tabow.tools import stream_eval
from tabow.tools.cli import dataset_dir
from tabow.tools.training import TrainConfig, train_bundle


def _proba(E: np.ndarray) -> np.ndarray:
    """Each row's inverse-residual class scores, summing to 1 (an exact fit takes all)."""
    exact = E <= 0.0
    inverse = np.where(exact.any(axis=1, keepdims=True), exact.astype(float), 1.0 / np.maximum(E, 1e-300))
    return inverse / inverse.sum(axis=1, keepdims=True)


def mean_of_windows(E, V, atom_classes, power=1.0, weights=None):
    """``best_of_windows``' returns for the windows' mean class scores, the longest window named best."""
    _, scores, _, _ = best_of_windows(E, V, atom_classes, power)
    concentration = concentration_index(np.asarray(V, dtype=np.float64), np.asarray(atom_classes), E.shape[1])
    return len(E) - 1, scores, _proba(np.asarray(E, dtype=np.float64)).mean(axis=0), float(concentration.mean())


def longest_window(E, V, atom_classes, power=1.0, weights=None):
    """``best_of_windows``' returns for the longest usable window alone."""
    last = len(E) - 1
    _, scores, proba, concentration = best_of_windows(E[last:], V[last:], atom_classes, power)
    full = np.empty(len(E))
    full[:] = scores[0]
    return last, full, proba, concentration


POLICIES = {"max": best_of_windows, "mean": mean_of_windows, "longest": longest_window}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--policy", nargs="+", default=list(POLICIES), choices=list(POLICIES))
    parser.add_argument("--test", action="store_true", help="train on bd, bk, dg and replay mm, tr")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    root = dataset_dir("hdm05", args.data)
    train_actors, test_actors = (("bd", "bk", "dg"), ("mm", "tr")) if args.test else (("bd", "bk"), ("dg",))
    bundle = train_bundle(load_hdm05(root, actors=train_actors, cache=True), TrainConfig())
    clips = load_hdm05(root, actors=test_actors, cache=True)
    for name in args.policy:
        recognizer.best_of_windows = POLICIES[name]
        row = stream_eval.clip_replay_row(bundle, clips, stream_eval.StreamEvalConfig())
        worst = sorted(row["per_class"].items(), key=lambda kv: kv[1]["decision_accuracy_pooled"])[:3]
        print(f"{name:8s} {'+'.join(train_actors)} -> {'+'.join(test_actors)}: per clip {row['decision_accuracy']:.4f}"
              f", pooled {row['decision_accuracy_pooled']:.4f}, clips at 90 % {row['clips_at_90']:.3f}, "
              f"no action {row['null_share']:.3f} ({row['clips']} clips); lowest: "
              + ", ".join(f"{k} {v['decision_accuracy_pooled']:.3f}" for k, v in worst), flush=True)


if __name__ == "__main__":
    main()
