"""Bone-length normalisation (DESIGN §4.2, paper eq. 4).

Every joint is re-placed at its parent plus the unit bone direction times a
reference bone length, from the root outwards.  Because the re-placed position
of a joint is the root plus the sum of the scaled unit bones on its path, the
whole tree is one product with a fixed 0/1 ancestor matrix: no sequential loop
over bones is needed, per frame or per clip.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted

from tabow.streamer.layouts import Layout, get_layout


def path_matrix(layout: Layout) -> np.ndarray:
    """(J, J-1) 0/1 matrix: entry [j, b] is 1 when bone b (in ``layout.bones()`` order) lies on the root→j path."""
    bones = layout.bones()
    bone_of_child = np.full(layout.n_joints, -1)
    bone_of_child[bones[:, 1]] = np.arange(len(bones))
    out = np.zeros((layout.n_joints, len(bones)))
    for j in range(layout.n_joints):
        k = j
        while layout.parents[k] >= 0:
            out[j, bone_of_child[k]] = 1.0
            k = layout.parents[k]
    return out


class BoneLengthNormalizer(TransformerMixin, BaseEstimator):
    """Re-scale every bone to a reference length learned from training frames.

    Parameters
    ----------
    layout : str
        Layout registry name of the positions.

    Attributes
    ----------
    bone_lengths_ : ndarray, shape (J,)
        Mean length of the bone ending at each joint (0 for the root; 0 for a bone no frame holds).
    n_fit_frames_ : int
        Frames the lengths were averaged over.
    n_bone_frames_ : ndarray, shape (J,) int
        Frames that held each bone, both its ends (0 for the root).  Only after :meth:`fit`.
    """

    def __init__(self, layout: str = "kinect-v1"):
        self.layout = layout

    def fit(self, positions_list: Sequence[np.ndarray], y: Any = None,
            valid_list: Sequence[np.ndarray] | None = None) -> "BoneLengthNormalizer":
        """Learn the mean bone lengths.

        Parameters
        ----------
        positions_list : sequence of ndarray, each (T_i, J, 3)
            A lost joint is NaN or inf: each bone's mean is over the frames that hold both its ends.
        y : ignored
            The clips' labels, which a :class:`~sklearn.pipeline.Pipeline` passes second.
        valid_list : sequence of ndarray, each (T_i,) bool, optional
            Frames to use (give it by name).
        """
        layout = get_layout(self.layout)
        bones = layout.bones()
        total = np.zeros(len(bones))
        seen = np.zeros(len(bones), dtype=np.int64)
        count = 0
        for k, positions in enumerate(positions_list):
            positions = self._check(positions, layout, f"positions_list[{k}]")
            keep = np.isfinite(positions).all(axis=2).any(axis=1)
            if valid_list is not None:
                keep &= np.asarray(valid_list[k], dtype=bool)
            frames = positions[keep].astype(np.float64)
            lengths = np.linalg.norm(frames[:, bones[:, 1]] - frames[:, bones[:, 0]], axis=2)
            held = np.isfinite(lengths)
            total += np.where(held, lengths, 0.0).sum(axis=0)
            seen += held.sum(axis=0)
            count += len(frames)
        if not seen.any():
            raise ValueError("BoneLengthNormalizer.fit: no valid (valid-marked) frame holds a bone")
        bone_lengths = np.zeros(layout.n_joints)
        bone_lengths[bones[:, 1]] = total / np.maximum(seen, 1)
        self.n_bone_frames_ = np.zeros(layout.n_joints, dtype=np.int64)
        self.n_bone_frames_[bones[:, 1]] = seen
        return self._set_reference(layout, bone_lengths, count)

    @classmethod
    def from_bone_lengths(cls, layout: str, bone_lengths: np.ndarray, n_fit_frames: int = 0) -> "BoneLengthNormalizer":
        """A fitted normalizer from saved reference lengths (J,) (entry j: the bone ending at joint j)."""
        normalizer = cls(layout)
        spec = get_layout(layout)
        bone_lengths = np.asarray(bone_lengths, dtype=np.float64)
        if bone_lengths.shape != (spec.n_joints,) or not np.all(np.isfinite(bone_lengths)):
            raise ValueError(f"bone_lengths must be {spec.n_joints} finite values for {layout}, got {bone_lengths.shape}")
        return normalizer._set_reference(spec, bone_lengths, n_fit_frames)

    def _set_reference(self, layout: Layout, bone_lengths: np.ndarray, count: int) -> "BoneLengthNormalizer":
        bones = layout.bones()
        self.bone_lengths_ = bone_lengths
        self.n_fit_frames_ = count
        self.bones_ = bones
        self.path_ = path_matrix(layout)
        self.root_ = layout.root
        return self

    @staticmethod
    def _check(positions: np.ndarray, layout: Layout, what: str) -> np.ndarray:
        positions = np.asarray(positions)
        if positions.ndim != 3 or positions.shape[1:] != (layout.n_joints, 3):
            raise ValueError(f"{what} has shape {positions.shape}, expected (T, {layout.n_joints}, 3) for {layout.name}")
        return positions

    def transform(self, positions: np.ndarray | Sequence[np.ndarray]) -> np.ndarray | list[np.ndarray]:
        """Normalised positions, of one clip or of each of a sequence of clips (what :meth:`fit` takes).

        Parameters
        ----------
        positions : ndarray, shape (T, J, 3), or sequence of ndarray, each (T_i, J, 3)
            One clip's frames, or clips as :meth:`fit` takes them (so ``fit_transform`` and a
            :class:`~sklearn.pipeline.Pipeline` take one ``X``).

        Returns
        -------
        ndarray, shape (T, J, 3), float64, or list of them
            An array for one (T, J, 3) array, else a list, one per clip.  Root kept in place; a zero-length
            bone contributes nothing (no NaN).
        """
        check_is_fitted(self, "bone_lengths_")
        layout = get_layout(self.layout)
        if isinstance(positions, np.ndarray) and positions.ndim == 3:
            return self._normalised(self._check(positions, layout, "positions").astype(np.float64))
        return [self._normalised(self._check(p, layout, f"positions[{k}]").astype(np.float64))
                for k, p in enumerate(positions)]

    def _normalised(self, positions: np.ndarray) -> np.ndarray:
        """One clip's (T, J, 3) float64 positions with every bone at its reference length."""
        bones = self.bones_
        vectors = positions[:, bones[:, 1]] - positions[:, bones[:, 0]]
        norms = np.linalg.norm(vectors, axis=2, keepdims=True)
        scale = np.divide(self.bone_lengths_[bones[:, 1], None], norms, out=np.zeros_like(norms), where=norms > 0)
        root = positions[:, self.root_][:, None, :]
        return root + np.einsum("jb,tbd->tjd", self.path_, vectors * scale)
