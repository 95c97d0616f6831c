"""MSR-Action3D: the arms' bone directions in the body frame as a frame block, aimed at AS2's arm gestures.

    python experiments/msr_bone_directions.py eval msr-action3d --data ../shared/data \\
        --protocol as-cross-subject --methods ta-bow+dnp-dl --json msr-bones.json   # ~15 min

Runs ``tabow eval`` (any of its arguments) with every frame carrying twelve more static columns: the unit
direction of each upper arm (shoulder to elbow) and forearm (elbow to wrist) in the body frame.  Pairwise
distances tell how bent an arm is but not which way it points; the body-frame block tells where the joints
are, mixing each arm's pose with the performer's proportions.  The directions say how the arm alone is
posed.  The block is its own group for the per-block codebooks.  Offline only: the live frame kernel has no
such block.
"""

from __future__ import annotations

import sys

import numpy as np

import tabow.tools.evaluation as evaluation
from msr_frame_block import ExtraBlockFeaturizer
from tabow.tools.cli import main

ARM_BONES = [(f"shoulder_{side}", f"elbow_{side}") for side in ("left", "right")] + \
            [(f"elbow_{side}", f"wrist_{side}") for side in ("left", "right")]


class BoneDirectionFeaturizer(ExtraBlockFeaturizer):
    """The arms' bone directions after the featurizer's own static blocks."""

    extra_columns = 3 * len(ARM_BONES)

    def fit(self, clips, y=None):
        joints = self.layout_joints(clips)
        self.bone_ends_ = np.array([[joints.index(a), joints.index(b)] for a, b in ARM_BONES])
        return super().fit(clips, y)

    def extra_block(self, coordinates, degenerate):
        bones = coordinates[:, self.bone_ends_[:, 1]] - coordinates[:, self.bone_ends_[:, 0]]
        length = np.linalg.norm(bones, axis=2, keepdims=True)
        return np.divide(bones, length, out=np.zeros_like(bones), where=length > 0).reshape(len(bones), -1)


if __name__ == "__main__":
    evaluation.FrameFeaturizer = BoneDirectionFeaturizer
    sys.exit(main(sys.argv[1:]))
