"""Shared by the CMU experiment scripts: the takes, and training with the settings every take chooses."""

from __future__ import annotations

import argparse
from dataclasses import replace

from tabow.streamer.datasets import load_cmu_mocap6
from tabow.tools import cmu_eval
from tabow.tools.cli import dataset_dir
from tabow.tools.stream_eval import StreamEvalConfig, replay

# What the inner folds of every take chose, or nearly every, when the protocol decided at 10 Hz with enter
# and exit among 1-3 (README, CMU mocap6); these scripts' figures were measured so, and replay at 10 Hz.
FIXED = {"enter": 1, "exit": 1, "min_fill": 0.1}


def protocol() -> cmu_eval.TakeProtocol:
    """The protocol these scripts' figures were measured with: DNP-DL's input power 0.5 and training windows
    every 0.5 s inside the segments, as before the protocol took 0.3 and 0.1 s."""
    return cmu_eval.TakeProtocol(input_power=0.5, window_hop_s=0.5)


def arguments(description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--data", default="../shared/data", help="datasets root or the cmu-mocap6 folder")
    return parser


def takes(data: str):
    return load_cmu_mocap6(dataset_dir("cmu-mocap6", data), cache=True)


def held_out_decisions(takes, test: int, seed: int = 0, **engine):
    """Decisions on ``takes[test]`` of a model trained on the others with the default candidate, no rejection."""
    measured = protocol()
    candidate = measured.train_candidates()[0]
    others = [k for k in range(len(takes)) if k != test]
    bundle = cmu_eval.train_on(takes, others, candidate, StreamEvalConfig(seed=seed), measured)
    return replay(replace(bundle, null_threshold=None), takes[test], stream=f"s{test}", **{**FIXED, **engine})
