"""Augmented copies of training clips: the other side (mirrored) and other speeds (resampled in time).

Copies train only: an evaluation appends them after the original clips and
adds their indices to the split's training part, so a validation fold never
scores a copy, and a copy keeps its original's subject, so subject-grouped
validation folds keep the two together.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from tabow.streamer.clip import Clip
from tabow.streamer.layouts import get_layout

from .protocols import Split


def mirror_clip(clip: Clip) -> Clip:
    """The clip performed with the other side: x negated and every left/right joint pair swapped.

    Any reflection with the swap is the same mirrored performer up to a rotation,
    so negating x serves every layout.
    """
    swap = np.arange(get_layout(clip.layout).n_joints)
    for left, right in get_layout(clip.layout).mirror:
        swap[left], swap[right] = right, left
    positions = clip.positions[:, swap] * np.array([-1.0, 1.0, 1.0], dtype=np.float32)
    return Clip(positions, clip.fps, clip.layout, clip.label, clip.subject, f"{clip.source}#mirror", clip.valid)


def resample_speed(clip: Clip, factor: float) -> Clip:
    """The clip performed ``factor`` times as fast, at the same frame rate (linear interpolation in time).

    Frame ``k`` of the result lies at source time ``k * factor`` (in frames), so a factor below 1 gives a
    longer, slower clip.  A resampled frame is valid when both source frames it interpolates are.
    """
    n = len(clip.positions)
    t = np.arange(0.0, n - 1 + 1e-9, factor)
    lo = np.minimum(np.floor(t).astype(int), n - 1)
    hi = np.minimum(lo + 1, n - 1)
    w = (t - lo).astype(np.float32)[:, None, None]
    positions = ((1 - w) * clip.positions[lo] + w * clip.positions[hi]).astype(clip.positions.dtype)
    valid = None if clip.valid is None else clip.valid[lo] & (clip.valid[hi] | (w[:, 0, 0] == 0))
    return replace(clip, positions=positions, valid=valid, frame_labels=None, source=f"{clip.source}x{factor:g}")


def with_augmented_training(clips: Sequence[Clip], split: Split, mirror: bool = False,
                            speed_factors: Sequence[float] = ()) -> tuple[list[Clip], Split]:
    """``clips`` plus copies of each training clip, and the split with the copies training too.

    Each training clip gets a mirrored copy when ``mirror`` and one copy per speed factor (of the
    original, not of the mirrored copy).
    """
    train = [clips[i] for i in split.train]
    copies = [mirror_clip(c) for c in train] if mirror else []
    copies += [resample_speed(c, f) for f in speed_factors for c in train]
    extra = tuple(range(len(clips), len(clips) + len(copies)))
    return [*clips, *copies], Split(split.subset, split.train + extra, split.test, split.seed)
