"""Pairwise joint distances, the per-frame pose feature (DESIGN §4.3, paper eq. 2–3).

``d(i, j) = ‖p_j − p_i‖`` for every ``j > i``, in ``numpy.triu_indices`` order:
m = J(J−1)/2 values per frame, invariant to translation and rotation.  Also the
frame span of the velocity features (:func:`velocity_span_frames`), shared by the
batch featurizer and the live engine's compiled frame path.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def pair_indices(n_joints: int) -> tuple[np.ndarray, np.ndarray]:
    """Joint index pairs ``(i, j)`` with ``j > i``, each of shape (J(J−1)/2,), row-major."""
    if n_joints < 2:
        raise ValueError(f"pairwise distances need at least 2 joints, got {n_joints}")
    i, j = np.triu_indices(n_joints, k=1)
    return i.astype(np.intp), j.astype(np.intp)


def velocity_span_frames(span_s: float, fps: float) -> int:
    """Usable frames k the rate of change reaches back: 1 for ``span_s`` 0, else max(1, round(span_s · fps))."""
    return max(1, round(span_s * fps)) if span_s > 0 else 1


def output_columns(block_sizes: Sequence[int], n_derivatives: int) -> np.ndarray:
    """(n_derivatives, sum(block_sizes)) frame-feature column of each static feature and of its derivatives.

    The frame featurizer's order, shared by the batch featurizer and the live
    kernel: each block (LPP, body, heading), then its rate, then its
    acceleration ([LPP, LPP rate, LPP acceleration, body, body rate, …]), as
    many of the three as ``n_derivatives``.  Row k, column i is where
    derivative k of static feature i goes.
    """
    columns = np.zeros((n_derivatives, sum(block_sizes)), dtype=np.int64)
    start = static = 0
    for size in block_sizes:
        for k in range(n_derivatives):
            columns[k, static:static + size] = start + k * size + np.arange(size)
        start += n_derivatives * size
        static += size
    return columns


def pairwise_distances(positions: np.ndarray) -> np.ndarray:
    """Pairwise joint distances of every frame.

    Parameters
    ----------
    positions : ndarray, shape (T, J, 3)

    Returns
    -------
    ndarray, shape (T, J(J−1)/2), float64
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[2] != 3:
        raise ValueError(f"positions must have shape (T, J, 3), got {positions.shape}")
    i, j = pair_indices(positions.shape[1])
    # One coordinate plane at a time: three (T, m) passes instead of a (T, m, 3) difference reduced over
    # its short last axis, which took twice as long; the sums x² + y² + z² are added in the same order.
    squared = np.zeros((positions.shape[0], i.size))
    for plane in np.ascontiguousarray(np.moveaxis(positions, 2, 0)):
        difference = plane[:, j] - plane[:, i]
        difference *= difference
        squared += difference
    return np.sqrt(squared, out=squared)


class FrameDistances:
    """Per-frame pairwise distances with preallocated buffers, for the live path.

    Parameters
    ----------
    n_joints : int
    """

    def __init__(self, n_joints: int):
        self.first, self.second = pair_indices(n_joints)
        self._positions = np.empty((n_joints, 3))
        self._a = np.empty((len(self.first), 3))
        self._b = np.empty((len(self.first), 3))

    @property
    def n_features(self) -> int:
        return len(self.first)

    def __call__(self, positions: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Distances of one frame ``(J, 3)`` into ``out`` (shape (m,), allocated when None)."""
        if out is None:
            out = np.empty(len(self.first))
        np.copyto(self._positions, positions)  # float32 frames become float64 without allocating
        np.take(self._positions, self.second, axis=0, out=self._b)
        np.take(self._positions, self.first, axis=0, out=self._a)
        self._b -= self._a
        np.einsum("pd,pd->p", self._b, self._b, out=out)
        return np.sqrt(out, out=out)


def pairwise_distances_frame(positions: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Pairwise distances of one frame.

    Parameters
    ----------
    positions : ndarray, shape (J, 3)
    out : ndarray, shape (J(J−1)/2,), optional
        Written in place when given.

    Returns
    -------
    ndarray, shape (J(J−1)/2,), float64
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"positions must have shape (J, 3), got {positions.shape}")
    return FrameDistances(positions.shape[0])(positions, out)
