"""MSR-Action3D: each limb end's displacement from where the clip began, aimed at AS2's arm gestures.

    python experiments/msr_initial_offset.py eval msr-action3d --data ../shared/data \\
        --protocol as-cross-subject --methods ta-bow+dnp-dl --json msr-offset.json   # ~15 min

Runs ``tabow eval`` (any of its arguments) with every frame carrying 24 more static columns: the body-frame
position of each elbow, wrist, hand and foot minus its mean over the clip's first three usable frames (the
"initial" part of EigenJoints, Yang and Tian 2012). MSR-Action3D's performers start every clip at rest, so
the displacement says how far and which way a limb has gone in the action, apart from where that performer
holds it at rest; the body-frame block mixes the two. The block is its own group for the per-block
codebooks. Offline only: a live window has no start of the action to measure from.
"""

from __future__ import annotations

import sys

import numpy as np

import tabow.tools.evaluation as evaluation
from msr_frame_block import ExtraBlockFeaturizer
from tabow.tools.cli import main

LIMB_ENDS = [f"{joint}_{side}" for joint in ("elbow", "wrist", "hand", "foot") for side in ("left", "right")]
REFERENCE_FRAMES = 3


class InitialOffsetFeaturizer(ExtraBlockFeaturizer):
    """The limb ends' displacements from the clip's start after the featurizer's own static blocks."""

    extra_columns = 3 * len(LIMB_ENDS)

    def fit(self, clips, y=None):
        joints = self.layout_joints(clips)
        self.limb_ends_ = np.array([joints.index(name) for name in LIMB_ENDS])
        return super().fit(clips, y)

    def extra_block(self, coordinates, degenerate):
        ends = coordinates[:, self.limb_ends_]
        usable = np.flatnonzero(~degenerate & np.isfinite(ends).all(axis=(1, 2)))[:REFERENCE_FRAMES]
        if len(usable) == 0:
            return np.zeros((len(ends), self.extra_columns))
        return (ends - ends[usable].mean(axis=0)).reshape(len(ends), -1)


if __name__ == "__main__":
    evaluation.FrameFeaturizer = InitialOffsetFeaturizer
    sys.exit(main(sys.argv[1:]))
