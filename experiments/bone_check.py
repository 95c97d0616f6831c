"""The engine's bone check (engine/recognizer.py, BONE_SAMPLES and ODD_BONE) on real and permuted streams.

For each dataset, a small model is trained on a few of its clips (only its reference bone lengths matter to
the check), and the first frames of every clip are fed to a fresh StreamRecognizer as a stream of their
own: in their layout's order, and with their joints in a wrong order.  Prints, per case, how many streams
the check warned of and the smallest, median and largest differences it saw.

Run from the repository root: ``python experiments/bone_check.py --data ../shared/data``.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from tabow.engine.frame_path import FramePath
from tabow.engine.recognizer import BONE_SAMPLES, StreamRecognizer
from tabow.streamer.clip import Clip
from tabow.streamer.datasets import load_hdm05, load_msr_action3d, load_msrc12
from tabow.streamer.generated import MotionGenerator
from tabow.streamer.layouts import mapping
from tabow.streamer.protocol import FrameMessage
from tabow.tools.training import TrainConfig, train_bundle


class NotedPath(FramePath):
    """The engine's frame path, noting what each bone check found."""

    def __init__(self, model) -> None:
        super().__init__(model)
        self.found: list[tuple[str, str, float, float] | None] = []

    def worst_bone(self, samples: np.ndarray) -> tuple[str, str, float, float] | None:
        self.found.append(super().worst_bone(samples))
        return self.found[-1]


def differences(bundle, clips: list[Clip], order: np.ndarray | None = None,
                layout: str | None = None) -> tuple[np.ndarray, int]:
    """Each clip's largest bone length difference (in mean bones) as the check found it (NaN: not judged), and
    how many of the clips' streams the engine counted in odd_skeletons."""
    out, odd = [], 0
    for k, clip in enumerate(clips):
        path = NotedPath(bundle.frame_model())
        engine = StreamRecognizer(bundle, stream=f"c{k}", frame_path=path)
        positions = clip.positions if order is None else clip.positions[:, order]
        valid = clip.valid_mask()
        for t in range(min(clip.n_frames, 4 * BONE_SAMPLES)):
            joints = positions[t] if valid[t] else np.full_like(positions[t], np.nan)
            engine.process(FrameMessage(f"c{k}", t, t / clip.fps, layout or clip.layout,
                                        np.ascontiguousarray(joints, dtype=np.float32), clip.fps))
        found = path.found[0] if path.found else None
        out.append(np.nan if found is None else abs(found[2] - found[3]))
        odd += engine.counters.odd_skeletons
    return np.asarray(out), odd


def report(name: str, found: tuple[np.ndarray, int]) -> None:
    diffs, odd = found
    judged = diffs[np.isfinite(diffs)]
    print(f"{name:42s} streams {len(diffs):4d} judged {len(judged):4d} warned {odd:4d}  "
          f"difference in mean bones: min {judged.min():.2f} median {np.median(judged):.2f} max {judged.max():.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="folder holding hdm05/, msr-action3d/ and msrc12/")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    config = TrainConfig(n_words=32, calibrate_null=False)
    rng = np.random.default_rng(0)

    msr = load_msr_action3d(f"{args.data}/msr-action3d")
    kinect = [Clip(c.positions[:, mapping("msr-action3d", "kinect-v1")], c.fps, "kinect-v1", label=c.label,
                   subject=c.subject, source=c.source, valid=c.valid) for c in msr]
    msr_model = train_bundle(msr[::10], config)
    report("msr-action3d, msr-action3d model", differences(msr_model, msr))
    kinect_model = train_bundle(kinect[::10], config)
    report("msr-action3d as kinect-v1, kinect-v1 model", differences(kinect_model, kinect))
    report("msr-action3d file order sent as kinect-v1", differences(kinect_model, msr, layout="kinect-v1"))
    msrc = [s.clip for s in load_msrc12(f"{args.data}/msrc12")]
    report("msrc-12, msr-action3d's kinect-v1 model", differences(kinect_model, msrc))
    report("msrc-12 in a random order", differences(kinect_model, msrc[::5], order=rng.permutation(20)))
    hdm = load_hdm05(f"{args.data}/hdm05")
    hdm_model = train_bundle(hdm[::10], config)
    report("hdm05, hdm05 model", differences(hdm_model, hdm))
    report("hdm05 in a random order", differences(hdm_model, hdm[::5], order=rng.permutation(31)))
    coco = MotionGenerator(layout="coco-17", seed=4).library(n_per_class=2, n_subjects=3)
    coco_model = train_bundle(MotionGenerator(layout="coco-17", seed=5).library(n_per_class=2, n_subjects=3), config)
    report("generated coco-17, coco-17 model", differences(coco_model, coco))
    report("generated coco-17 in a random order", differences(coco_model, coco, order=rng.permutation(17)))


if __name__ == "__main__":
    main()
