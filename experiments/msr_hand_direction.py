"""MSR-Action3D: a hand-direction frame block, aimed at AS2's drawing gestures.

    python experiments/msr_hand_direction.py eval msr-action3d --data ../shared/data \\
        --protocol as-cross-subject --methods ta-bow+dnp-dl --json msr-hand.json   # ~15 min

Runs ``tabow eval`` (any of its arguments) with every frame carrying six more static columns: the unit
direction of each hand's motion in the body frame over the velocity span (0.2 s when the variant has none;
zero while the hand moves less than 2 cm), so the rate and acceleration that follow are how the stroke
turns.  Draw x, draw tick and draw circle differ in the directions of their strokes more than in their
poses.  The block is its own group for the per-block codebooks.  Offline only: the live frame kernel has no
such block.
"""

from __future__ import annotations

import sys

import numpy as np

import tabow.tools.evaluation as evaluation
from msr_frame_block import ExtraBlockFeaturizer
from tabow.models.features import velocity_span_frames
from tabow.tools.cli import main

STILL_M = 0.02


class HandDirectionFeaturizer(ExtraBlockFeaturizer):
    """The hands' motion directions after the featurizer's own static blocks."""

    extra_columns = 6

    def fit(self, clips, y=None):
        self.hand_fps_ = float(np.median([c.fps for c in clips]))
        joints = self.layout_joints(clips)
        self.hands_ = [joints.index("hand_left"), joints.index("hand_right")]
        return super().fit(clips, y)

    def extra_block(self, coordinates, degenerate):
        hands = coordinates[:, self.hands_]
        span = velocity_span_frames(self.velocity_span_s or 0.2, self.hand_fps_)
        motion = hands - hands[np.maximum(np.arange(len(hands)) - span, 0)]
        speed = np.linalg.norm(motion, axis=2, keepdims=True)
        return np.where(speed > STILL_M, motion / np.maximum(speed, STILL_M), 0.0).reshape(len(hands), -1)


if __name__ == "__main__":
    evaluation.FrameFeaturizer = HandDirectionFeaturizer
    sys.exit(main(sys.argv[1:]))
