"""The engine's check of a stream's orientation (engine/recognizer.py, UPSIDE_DOWN) on real and turned streams.

A y-down skeleton (an image-style camera frame) or a z-up one (a robotics or game-engine frame) sent to a model
with a heading block (models/body.py, WORLD_UP) is read wrong, and its bones fit as well as upright ones.  For
each dataset, a small model is trained on a few of its clips (only its layout matters to the check), and each
clip is cut into blocks of BONE_SAMPLES usable frames, each the start of a stream (a stream may start with its
person lying down, as the end of HDM05's lieDownFloor clips has them): per block, the median over its frames of
the cosine between the root-to-head direction and the vertical (FramePath.head_heights).  Prints, per dataset
and orientation, the smallest, 1st-percentile, median and largest block median, and how many blocks, and
streams starting at their clip's first frame, the check warns of.

Run from the repository root: ``python experiments/orientation_check.py --data ../shared/data``.
"""

from __future__ import annotations

import argparse
import logging
import warnings

import numpy as np

from tabow.engine.frame_path import FramePath
from tabow.engine.recognizer import BONE_SAMPLES, UPSIDE_DOWN, StreamRecognizer
from tabow.streamer.clip import Clip
from tabow.streamer.datasets import load_cmu_mocap6, load_hdm05, load_msr_action3d, load_msrc12
from tabow.streamer.generated import MotionGenerator
from tabow.streamer.protocol import FrameMessage
from tabow.tools.training import TrainConfig, train_bundle

# The protocol's y-up coordinates as a y-down source sends them (x, -y, z: a camera's image axes) and as a
# z-up one does (x, -z, y: its vertical in the third coordinate).
TURNS = {"y up": lambda p: p, "y down": lambda p: p * np.float32([1, -1, 1]),
         "z up": lambda p: np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)}


def block_medians(path: FramePath, clips: list[Clip], turn) -> tuple[np.ndarray, np.ndarray]:
    """Each block's median head height (NaN: head or root never seen), and each clip's first block's."""
    blocks, firsts = [], []
    for clip in clips:
        usable = turn(clip.positions[clip.valid_mask()].astype(np.float64))
        n = len(usable) // BONE_SAMPLES
        heights = path.head_heights(usable[: n * BONE_SAMPLES])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a block whose head or root was never seen
            medians = np.nanmedian(heights.reshape(n, BONE_SAMPLES), axis=1) if n else np.zeros(0)
        blocks.append(medians)
        firsts.append(medians[:1])
    return np.concatenate(blocks), np.concatenate(firsts)


def warned(bundle, clips: list[Clip], turn) -> int:
    """How many of the clips' streams the engine counted in odd_orientations, fed their first frames."""
    count = 0
    for k, clip in enumerate(clips):
        recognizer = StreamRecognizer(bundle, stream=f"c{k}")
        positions, valid = turn(clip.positions), clip.valid_mask()
        for t in range(min(clip.n_frames, 4 * BONE_SAMPLES)):
            joints = positions[t] if valid[t] else np.full_like(positions[t], np.nan)
            recognizer.process(FrameMessage(f"c{k}", t, t / clip.fps, clip.layout,
                                            np.ascontiguousarray(joints, dtype=np.float32), clip.fps))
        count += recognizer.counters.odd_orientations
    return count


def report(name: str, bundle, clips: list[Clip]) -> None:
    path = FramePath(bundle.frame_model())
    for turn_name, turn in TURNS.items():
        blocks, firsts = block_medians(path, clips, turn)
        seen = blocks[np.isfinite(blocks)]
        print(f"{name:28s} {turn_name:6s} blocks {len(seen):5d}: median head height min {seen.min():+.2f} "
              f"1% {np.percentile(seen, 1):+.2f} median {np.median(seen):+.2f} max {seen.max():+.2f}; "
              f"blocks below {UPSIDE_DOWN:+.2f} {int((seen < UPSIDE_DOWN).sum()):5d}; streams {len(clips):4d} "
              f"warned {warned(bundle, clips, turn):4d}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="folder holding hdm05/, msr-action3d/, msrc12/, cmu-mocap6/")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    config = TrainConfig(n_words=32, calibrate_null=False)
    hdm = load_hdm05(f"{args.data}/hdm05")
    hdm_model = train_bundle(hdm[::10], config)
    report("hdm05", hdm_model, hdm)
    report("hdm05 lieDownFloor", hdm_model, [c for c in hdm if c.label == "lieDownFloor"])
    report("cmu mocap6 (hdm05 model)", hdm_model, load_cmu_mocap6(f"{args.data}/cmu-mocap6"))
    msr = load_msr_action3d(f"{args.data}/msr-action3d")
    report("msr-action3d", train_bundle(msr[::10], config), msr)
    msrc = [s.clip for s in load_msrc12(f"{args.data}/msrc12")]
    report("msrc-12", train_bundle(msrc[::60], config), msrc)
    generated = MotionGenerator(layout="kinect-v1", seed=4).library(n_per_class=2, n_subjects=3)
    report("generated kinect-v1", train_bundle(MotionGenerator(layout="kinect-v1", seed=5).library(
        n_per_class=2, n_subjects=3), config), generated)


if __name__ == "__main__":
    main()
