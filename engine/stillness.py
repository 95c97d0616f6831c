"""Stillness: how far a body moves within a window, so a person standing still is "no action".

The rejection score of :mod:`tabow.engine.decisions` asks how clearly a window
belongs to one class.  A window of someone standing still is coded from the
rest poses every action starts and ends with, so it can look like any class
and its score says little (on generated motion, windows of a still performer
scored as high as windows of actions).  What does tell it apart is that the
joints hardly move: the *pose spread* of a window is the mean over joints of
the spread (root-mean-square distance from the joint's mean position) of
the bone-normalised, root-relative joint over the window's frames.  Sensor
jitter of a few millimetres keeps it above zero; an action moves some joint
by tens of centimetres.

The threshold is calibrated on the training windows of the engine's shortest
length (:func:`calibrate_still_threshold`), and the engine compares the
spread of the newest frames over that length against it (:class:`PoseRing`).
"""

from __future__ import annotations

import numpy as np
from numba import njit


def window_spreads(joints: np.ndarray, n_frames: int) -> np.ndarray:
    """Pose spread of every window of ``n_frames`` consecutive frames.

    Parameters
    ----------
    joints : ndarray, shape (T, J, 3)
        Bone-normalised joints with the root at the origin (``FrameFeaturizer.normalised_joints``).
    n_frames : int

    Returns
    -------
    ndarray, shape (max(T - n_frames + 1, 0),)
        Metres.
    """
    joints = np.asarray(joints, dtype=np.float64)
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    if len(joints) < n_frames:
        return np.zeros(0)
    # Windows from prefix sums: a centred copy keeps the subtraction of squares well conditioned.
    centred = joints - joints.mean(axis=0)
    zero = np.zeros((1, *joints.shape[1:]))
    first = np.cumsum(np.concatenate([zero, centred]), axis=0)
    second = np.cumsum(np.concatenate([zero, centred * centred]), axis=0)
    mean = (first[n_frames:] - first[:-n_frames]) / n_frames
    mean_sq = (second[n_frames:] - second[:-n_frames]) / n_frames
    variance = np.maximum(mean_sq - mean * mean, 0.0).sum(axis=2)
    return np.sqrt(variance).mean(axis=1)


def calibrate_still_threshold(spreads: np.ndarray, quantile: float) -> float:
    """The ``quantile`` of the training windows' pose spreads: a window below it is "still".

    Parameters
    ----------
    spreads : ndarray, shape (n,)
        Pose spreads of training windows of actions (:func:`window_spreads`).
    quantile : float in [0, 1)
        Share of those training windows that would be called still.
    """
    spreads = np.asarray(spreads, dtype=np.float64).ravel()
    if spreads.size == 0:
        raise ValueError("no training window to calibrate the stillness threshold on")
    if not np.all(np.isfinite(spreads)):
        raise ValueError("pose spreads contain NaN or inf")
    if not 0.0 <= quantile < 1.0:
        raise ValueError(f"quantile must be in [0, 1), got {quantile}")
    return float(np.quantile(spreads, quantile))


@njit(cache=True, nogil=True)
def _ring_spread(ring):
    """Pose spread of the frames of ``ring`` (n, J, 3), two passes, no allocation."""
    count, n_joints = ring.shape[0], ring.shape[1]
    total = 0.0
    for j in range(n_joints):
        variance = 0.0
        for d in range(3):
            mean = 0.0
            for t in range(count):
                mean += ring[t, j, d]
            mean /= count
            for t in range(count):
                diff = ring[t, j, d] - mean
                variance += diff * diff
        total += np.sqrt(variance / count)
    return total / n_joints


class PoseRing:
    """The newest frames' normalised joints of one stream, for the pose spread of its shortest window.

    Parameters
    ----------
    n_frames : int
        Frames the spread is taken over (the shortest window at the stream's frame rate).
    n_joints : int
        Joints of the model's layout.
    """

    def __init__(self, n_frames: int, n_joints: int) -> None:
        if n_frames < 1:
            raise ValueError(f"n_frames must be >= 1, got {n_frames}")
        self.n_frames = int(n_frames)
        self._ring = np.zeros((self.n_frames, n_joints, 3))
        self._count = 0
        self._next = 0

    @property
    def full(self) -> bool:
        return self._count == self.n_frames

    def push(self, joints: np.ndarray) -> None:
        """Add one frame's joints, shape (J, 3), forgetting the oldest once full."""
        self._ring[self._next] = joints
        self._next = (self._next + 1) % self.n_frames
        self._count = min(self._count + 1, self.n_frames)

    def clear(self) -> None:
        self._count = 0
        self._next = 0

    def resized(self, n_frames: int) -> "PoseRing":
        """A ring of ``n_frames`` holding this one's newest frames (as many as fit), oldest first."""
        ring = PoseRing(n_frames, self._ring.shape[1])
        for k in range(max(0, self._count - ring.n_frames), self._count):
            ring.push(self._ring[(self._next - self._count + k) % self.n_frames])
        return ring

    def spread(self, min_frames: int | None = None) -> float | None:
        """Pose spread of the held frames (metres), or None until ``min_frames`` (default ``n_frames``) are
        held, and always with fewer than two: one frame's spread is 0 however the body moves.

        Fewer frames than ``n_frames`` span less of a movement, whose spread grows with the time it spans, so
        theirs is scaled by ``n_frames / held`` to compare with a threshold set on whole windows; a still
        body's jitter stays far below it.
        """
        held = self._count
        if held < max(2, self.n_frames if min_frames is None else min_frames):
            return None
        if held == self.n_frames:
            return float(_ring_spread(self._ring))
        # Before the ring is full its frames are its first ``held`` rows (``clear`` starts it at row 0).
        return float(_ring_spread(self._ring[:held])) * self.n_frames / held
