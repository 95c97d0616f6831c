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
from tabow.models.body import body_frame, body_frame_joints
from tabow.models.features import output_columns, velocity_span_frames
from tabow.models.frames import COLUMN_GROUPINGS, SIMPLIFIED, FrameFeaturizer
from tabow.streamer.layouts import get_layout
from tabow.tools.cli import main

HAND_COLUMNS = 6
STILL_M = 0.02


class HandDirectionFeaturizer(FrameFeaturizer):
    """:class:`FrameFeaturizer` with the hand-direction block after its own static blocks."""

    def fit(self, clips, y=None):
        self.hand_fps_ = float(np.median([c.fps for c in clips]))
        joints = get_layout(SIMPLIFIED.get(clips[0].layout, clips[0].layout)).joints
        self.hands_ = [joints.index("hand_left"), joints.index("hand_right")]
        return super().fit(clips, y)

    def _static_blocks(self, positions):
        normalised = self.normalizer_.transform(self._simplified(positions))
        coordinates, degenerate = body_frame(normalised, tuple(body_frame_joints(self.layout_)))
        hands = coordinates[:, self.hands_]
        span = velocity_span_frames(self.velocity_span_s or 0.2, self.hand_fps_)
        motion = hands - hands[np.maximum(np.arange(len(hands)) - span, 0)]
        speed = np.linalg.norm(motion, axis=2, keepdims=True)
        direction = np.where(speed > STILL_M, motion / np.maximum(speed, STILL_M), 0.0).reshape(len(hands), -1)
        direction[~np.isfinite(direction)] = 0.0
        direction[degenerate] = 0.0
        return [*super()._static_blocks(positions), direction]

    def _n_static(self):
        return super()._n_static() + HAND_COLUMNS

    def column_groups(self, by):
        if by not in COLUMN_GROUPINGS:
            raise ValueError(f"column groups by {by!r}; known: {', '.join(COLUMN_GROUPINGS)}")
        sizes = [self.lpp_.components_.shape[1], *(self._block_size(b) for b in self._position_blocks()),
                 HAND_COLUMNS]
        columns = output_columns(sizes, self._n_derivatives())
        if by == "derivative":
            return list(columns)
        bounds = np.cumsum([0, *sizes])
        return [columns[:, lo:hi].ravel() for lo, hi in zip(bounds[:-1], bounds[1:])]


if __name__ == "__main__":
    evaluation.FrameFeaturizer = HandDirectionFeaturizer
    sys.exit(main(sys.argv[1:]))
