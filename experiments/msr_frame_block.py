"""A frame featurizer with one more static block, for the MSR-Action3D frame-block experiments.

``msr_hand_direction.py`` and ``msr_bone_directions.py`` each add a block computed from the body-frame joint
coordinates; this holds what they share: the block after the featurizer's own static blocks (so its rate
and acceleration follow), zero on degenerate frames, and its own group for the per-block codebooks.
"""

from __future__ import annotations

import numpy as np

from tabow.models.body import body_frame, body_frame_joints
from tabow.models.features import output_columns
from tabow.models.frames import COLUMN_GROUPINGS, SIMPLIFIED, FrameFeaturizer
from tabow.streamer.layouts import get_layout


class ExtraBlockFeaturizer(FrameFeaturizer):
    """:class:`FrameFeaturizer` with :meth:`extra_block`'s ``extra_columns`` after its own static blocks."""

    extra_columns = 0

    def extra_block(self, coordinates: np.ndarray, degenerate: np.ndarray) -> np.ndarray:
        """The block's columns ``(T, extra_columns)`` from body-frame joint coordinates ``(T, J, 3)``.

        ``degenerate`` ``(T,)`` marks the frames with no body frame, whose rows are zeroed afterwards.
        """
        raise NotImplementedError

    def layout_joints(self, clips) -> tuple[str, ...]:
        """Joint names of the layout the featurizer works in (the clips' own, or its simplification)."""
        return get_layout(SIMPLIFIED.get(clips[0].layout, clips[0].layout)).joints

    def _static_blocks(self, positions):
        normalised = self.normalizer_.transform(self._simplified(positions))
        coordinates, degenerate = body_frame(normalised, tuple(body_frame_joints(self.layout_)))
        block = self.extra_block(coordinates, degenerate)
        block[~np.isfinite(block)] = 0.0
        block[degenerate] = 0.0
        return [*super()._static_blocks(positions), block]

    def _n_static(self):
        return super()._n_static() + self.extra_columns

    def column_groups(self, by):
        if by not in COLUMN_GROUPINGS:
            raise ValueError(f"column groups by {by!r}; known: {', '.join(COLUMN_GROUPINGS)}")
        sizes = [self.lpp_.components_.shape[1], *(self._block_size(b) for b in self._position_blocks()),
                 self.extra_columns]
        columns = output_columns(sizes, self._n_derivatives())
        if by == "derivative":
            return list(columns)
        bounds = np.cumsum([0, *sizes])
        return [columns[:, lo:hi].ravel() for lo, hi in zip(bounds[:-1], bounds[1:])]
