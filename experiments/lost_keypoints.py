"""Generated clips and streams whose camera loses a few keypoints now and then, for `tabow eval stream`.

    python experiments/lost_keypoints.py --out DIR [--share 0.3] [--layout coco-17]
    tabow eval stream --train DIR/train --streams DIR/streams

A pose network rates the wrists and ankles lowest and a camera sends them lost (NaN) when it is unsure: here
each of those four joints is lost in runs of about eight frames covering ``--share`` of the time, in the
training clips (seven generated actions, three performers, six clips each) and in four continuous streams of
other performers alike.  ``--share 0`` writes the same motion undamaged.  Prints how many frames lost a joint.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from tabow.streamer.clip import save_clip
from tabow.streamer.generated import MotionGenerator
from tabow.streamer.layouts import get_layout

FLAKY = ("wrist", "ankle")


def damaged(positions: np.ndarray, joints: list[int], share: float, rng: np.random.Generator) -> np.ndarray:
    """``positions`` with each of ``joints`` NaN in runs of about 8 frames covering ``share`` of them."""
    out = positions.copy()
    for j in joints:
        t = 0
        while t < len(out):
            run = int(rng.geometric(1 / 8))
            if rng.random() < share:
                out[t:t + run, j] = np.nan
            t += run
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--share", type=float, default=0.3)
    parser.add_argument("--layout", default="coco-17")
    args = parser.parse_args()
    rng = np.random.default_rng(5)
    layout = get_layout(args.layout)
    joints = [j for j, name in enumerate(layout.joints) if any(k in name for k in FLAKY)]
    (args.out / "train").mkdir(parents=True, exist_ok=True)
    (args.out / "streams").mkdir(parents=True, exist_ok=True)
    lost = total = 0
    for k, clip in enumerate(MotionGenerator(layout=args.layout, seed=3).library(n_per_class=6, n_subjects=3)):
        positions = damaged(clip.positions, joints, args.share, rng)
        lost, total = lost + int(np.isnan(positions).any(axis=(1, 2)).sum()), total + len(positions)
        save_clip(args.out / "train" / f"{k:03d}.npz", dataclasses.replace(clip, positions=positions))
    for k in range(4):
        stream = MotionGenerator(layout=args.layout, seed=100 + k).stream(n_segments=8)
        positions = damaged(stream.positions, joints, args.share, rng)
        lost, total = lost + int(np.isnan(positions).any(axis=(1, 2)).sum()), total + len(positions)
        save_clip(args.out / "streams" / f"s{k}.npz", dataclasses.replace(stream, positions=positions))
    print(f"{', '.join(layout.joints[j] for j in joints)} lost: {lost} of {total} frames lost a joint")


if __name__ == "__main__":
    main()
