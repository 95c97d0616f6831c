"""HDM05 on the training actors only: the live decision's FISTA budget and the codebook's k-means restarts.

    python experiments/hdm05_dev_budget.py --data ../shared/data

A model trained on bd and bk (``tabow train``'s defaults) replays dg's clips one by one, as ``tabow eval hdm05
--protocol replay`` replays the test actors' into a model of all three: at 4, 8, 12, 16 and 30 FISTA steps per
decision (the engine's ``LIVE_CODE_ITER`` is 8), and trained with 1, 2 and 4 k-means restarts of the codebook
(``TrainConfig.codebook_restarts`` is 1), each training timed.  The test actors are not replayed.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from tabow.streamer.datasets import load_hdm05
from tabow.tools import stream_eval
from tabow.tools.cli import dataset_dir
from tabow.tools.training import TrainConfig, train_bundle

TRAIN, HELD = ("bd", "bk"), ("dg",)
STEPS = (4, 8, 12, 16, 30)
RESTARTS = (1, 2, 4)


def _say(what: str, row: dict) -> None:
    print(f"{what}: per clip {row['decision_accuracy']:.4f}, pooled {row['decision_accuracy_pooled']:.4f} "
          f"({row['decisions']} decisions, {row['clips']} clips)", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    root = dataset_dir("hdm05", args.data)
    train, clips = load_hdm05(root, actors=TRAIN, cache=True), load_hdm05(root, actors=HELD, cache=True)
    config = stream_eval.StreamEvalConfig()
    first = None
    for restarts in RESTARTS:
        bundle = train_bundle(train, TrainConfig(codebook_restarts=restarts))
        timings = bundle.metadata["timings"]
        centres = bundle.codebook.cluster_centers_
        same = "" if first is None else \
            f"; codebook {'equal to' if np.allclose(centres, first) else 'not'} the 1-restart one's"
        print(f"{restarts} restart(s): codebook {timings['codebook_s']:.1f} s of {timings['total_s']:.1f} s of "
              f"training{same}", flush=True)
        if first is not None:
            _say(f"{restarts} restarts, the engine's FISTA steps", stream_eval.clip_replay_row(bundle, clips, config))
            continue
        first = centres
        for steps in STEPS:
            _say(f"1 restart, {steps} FISTA steps", stream_eval.clip_replay_row(bundle, clips, config, code_iter=steps))


if __name__ == "__main__":
    main()
