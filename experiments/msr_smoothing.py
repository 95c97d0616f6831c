"""MSR-Action3D: the joints smoothed over time before any feature, against the Kinect's frame-to-frame jitter.

    TABOW_SMOOTH_SIGMA=1.0 python experiments/msr_smoothing.py eval msr-action3d --data ../shared/data \\
        --protocol as-cross-subject --methods ta-bow+dnp-dl --json msr-smooth.json   # ~15 min

Runs ``tabow eval`` (any of its arguments) on clips whose joint positions are filtered by a Gaussian of
``TABOW_SMOOTH_SIGMA`` frames (default 1.0) over each clip's usable frames (across any gap of lost tracking
between them), training and test clips alike,
as the moving-pose descriptor (Zanfir et al. 2013) smooths before its derivatives: the rate and acceleration
blocks are differences of noisy positions.  Offline only: the filter is centred, so a live window would lag
by its half-width.
"""

from __future__ import annotations

import os
import sys
from dataclasses import replace

import numpy as np
from scipy.ndimage import gaussian_filter1d

import tabow.tools.cli as cli
from tabow.models.frames import usable_frames

SIGMA = float(os.environ.get("TABOW_SMOOTH_SIGMA", "1.0"))
LOAD_CLIPS = cli.load_clips  # the reader the evaluation calls, before it is replaced below


def smoothed(clip):
    """``clip`` with its usable frames' joints filtered along time (the other frames as they were)."""
    usable = usable_frames(clip)
    if usable.sum() < 3:
        return clip
    positions = clip.positions.copy()
    positions[usable] = gaussian_filter1d(clip.positions[usable].astype(np.float64), SIGMA, axis=0,
                                          mode="nearest").astype(np.float32)
    return replace(clip, positions=positions)


def load_smoothed(*args, **kwargs):
    return [smoothed(clip) for clip in LOAD_CLIPS(*args, **kwargs)]


if __name__ == "__main__":
    cli.load_clips = load_smoothed
    sys.exit(cli.main(sys.argv[1:]))
