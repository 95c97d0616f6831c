"""Pairwise distance features: size, order, rigid-motion invariance, live path."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from tabow.models.features import FrameDistances, pair_indices, pairwise_distances, pairwise_distances_frame


def test_sizes_match_the_paper():
    assert len(pair_indices(23)[0]) == 253
    assert len(pair_indices(20)[0]) == 190
    i, j = pair_indices(4)
    np.testing.assert_array_equal(i, [0, 0, 0, 1, 1, 2])
    np.testing.assert_array_equal(j, [1, 2, 3, 2, 3, 3])


def test_values_match_scipy_pdist():
    rng = np.random.default_rng(0)
    positions = rng.normal(size=(7, 23, 3))
    feats = pairwise_distances(positions)
    assert feats.shape == (7, 253)
    for t in range(7):
        np.testing.assert_allclose(feats[t], pdist(positions[t]))


def test_equals_the_norm_of_joint_differences_exactly():
    # The coordinate-plane loop adds x² + y² + z² in the order the norm does, so every downstream
    # result (LPP, k-means, the live kernel held equal to this path) is unchanged to the bit.
    rng = np.random.default_rng(4)
    positions = rng.normal(size=(50, 23, 3))
    i, j = pair_indices(23)
    expected = np.linalg.norm(positions[:, j] - positions[:, i], axis=2)
    np.testing.assert_array_equal(pairwise_distances(positions), expected)
    assert pairwise_distances(np.zeros((0, 20, 3))).shape == (0, 190)


def test_invariant_to_rotation_and_translation():
    rng = np.random.default_rng(1)
    positions = rng.normal(size=(5, 20, 3))
    rotation = Rotation.random(random_state=2).as_matrix()
    moved = positions @ rotation.T + np.array([3.0, -1.0, 0.5])
    np.testing.assert_allclose(pairwise_distances(moved), pairwise_distances(positions), atol=1e-12)


def test_frame_path_equals_batch_and_writes_into_out():
    rng = np.random.default_rng(3)
    positions = rng.normal(size=(4, 20, 3)).astype(np.float32)
    batch = pairwise_distances(positions)
    out = np.empty(190)
    live = FrameDistances(20)
    for t in range(4):
        assert pairwise_distances_frame(positions[t], out=out) is out
        np.testing.assert_allclose(out, batch[t], rtol=1e-6)
        np.testing.assert_allclose(live(positions[t]), batch[t], rtol=1e-6)


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"\(T, J, 3\)"):
        pairwise_distances(np.zeros((4, 20)))
    with pytest.raises(ValueError, match=r"\(J, 3\)"):
        pairwise_distances_frame(np.zeros((20, 2)))
    with pytest.raises(ValueError, match="at least 2 joints"):
        pair_indices(1)
