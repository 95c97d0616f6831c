"""Baseline classifiers: DTW against a brute-force DP, and separation of easy synthetic data."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.utils.estimator_checks import parametrize_with_checks

from tabow.models.baselines import (
    DTWNearestNeighbor,
    HistogramIntersectionSVC,
    derivative_estimate,
    dtw_distances,
    histogram_intersection_kernel,
    vector_baselines,
)


def brute_dtw(a: np.ndarray, b: np.ndarray, window: int | None = None) -> float:
    """Textbook cell-by-cell DTW with the same length-scaled band."""
    n, m = len(a), len(b)
    table = np.full((n + 1, m + 1), np.inf)
    table[0, 0] = 0.0
    slope = (m - 1) / max(n - 1, 1)
    for i in range(n):
        for j in range(m):
            if window is None or abs(j - i * slope) <= window:
                step = min(table[i, j], table[i, j + 1], table[i + 1, j])
                table[i + 1, j + 1] = np.linalg.norm(a[i] - b[j]) + step
    return table[n, m]


def test_dtw_by_hand():
    # 1-D: [0, 1, 2] vs [0, 2]: best path (0,0) (1,0 or 1,1) (2,1): costs 0 + 1 + 0 = 1.
    a, b = np.array([[0.0], [1.0], [2.0]]), np.array([[0.0], [2.0]])
    assert dtw_distances([a], [b])[0, 0] == pytest.approx(1.0)
    # A time-stretched copy costs nothing.
    assert dtw_distances([np.repeat(a, 3, axis=0)], [a])[0, 0] == pytest.approx(0.0)


@pytest.mark.parametrize("window", [None, 2])
def test_dtw_matches_brute_force_on_ragged_blocks(window):
    rng = np.random.default_rng(0)
    queries = [rng.normal(size=(n, 3)) for n in rng.integers(1, 15, 9)]
    refs = [rng.normal(size=(n, 3)) for n in rng.integers(1, 15, 13)]
    got = dtw_distances(queries, refs, window, block=(4, 5))
    expected = np.array([[brute_dtw(a, b, window) for b in refs] for a in queries])
    np.testing.assert_array_equal(np.isinf(got), np.isinf(expected))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(got[finite], expected[finite], rtol=1e-12)
    if window is not None:
        assert np.isinf(expected).any()  # the band really disconnects some pairs of very different lengths


def test_derivative_estimate_by_hand():
    q = np.array([[0.0], [1.0], [4.0], [9.0]])
    # i=1: ((1-0) + (4-0)/2)/2 = 1.5; i=2: ((4-1) + (9-1)/2)/2 = 3.5; ends copy their neighbours.
    np.testing.assert_allclose(derivative_estimate(q)[:, 0], [1.5, 1.5, 3.5, 3.5])
    with pytest.raises(ValueError, match="at least 3 frames"):
        derivative_estimate(q[:2])


def sequences(rng: np.random.Generator, n_per_class: int) -> tuple[list[np.ndarray], np.ndarray]:
    """Class 0: a rising ramp, class 1: a falling ramp, class 2: a bump; random lengths, offsets and noise."""
    seqs, labels = [], []
    for label in range(3):
        for _ in range(n_per_class):
            t = np.linspace(0, 1, rng.integers(20, 50))
            shape = [t, 1 - t, np.sin(np.pi * t)][label]
            offset = rng.normal(scale=0.1, size=2)
            seqs.append(np.stack([shape, 2 * shape], axis=1) + offset + rng.normal(scale=0.05, size=(len(t), 2)))
            labels.append(label)
    return seqs, np.array(labels)


def test_dtw_and_ddtw_classify_easy_sequences():
    rng = np.random.default_rng(1)
    train, ytr = sequences(rng, 5)
    test, yte = sequences(rng, 4)
    for derivative in (False, True):
        model = DTWNearestNeighbor(derivative=derivative, downsample=2).fit(train, ytr)
        assert model.score(test, yte) >= 0.9
    plain = DTWNearestNeighbor().fit(train, ytr).distances(test[:2])
    np.testing.assert_allclose(plain, dtw_distances(test[:2], train))


def test_dtw_rejects_bad_sequences():
    with pytest.raises(ValueError, match=r"sequence 1 has shape \(4, 3\)"):
        DTWNearestNeighbor().fit([np.zeros((5, 2)), np.zeros((4, 3))], [0, 1])
    with pytest.raises(ValueError, match="2 sequences but 1 labels"):
        DTWNearestNeighbor().fit([np.zeros((5, 2))] * 2, [0])
    model = DTWNearestNeighbor().fit([np.zeros((5, 2))], [0])
    with pytest.raises(ValueError, match="expected"):
        model.predict([np.zeros((5, 4))])
    with pytest.raises(ValueError, match="window"):
        dtw_distances([np.zeros((3, 1))], [np.zeros((3, 1))], window=0)


def histograms(rng: np.random.Generator, n_per_class: int) -> tuple[np.ndarray, np.ndarray]:
    """Non-negative L1-normalised histograms: each class concentrates on its own bins."""
    prototypes = np.kron(np.eye(3), np.ones(4)) + 0.2
    x = np.concatenate([rng.dirichlet(p * 5, size=n_per_class) for p in prototypes])
    return x, np.repeat(np.arange(3), n_per_class)


def test_histogram_intersection_kernel_by_hand():
    x = np.array([[0.5, 0.5, 0.0], [0.2, 0.3, 0.5]])
    np.testing.assert_allclose(histogram_intersection_kernel(x, x), [[1.0, 0.5], [0.5, 1.0]])


def test_vector_baselines_separate_easy_histograms():
    rng = np.random.default_rng(2)
    xtr, ytr = histograms(rng, 20)
    xte, yte = histograms(rng, 10)
    for name, model in vector_baselines().items():
        assert clone(model).fit(xtr, ytr).score(xte, yte) >= 0.9, name
    with pytest.raises(ValueError, match="non-negative"):
        HistogramIntersectionSVC().fit(xtr - 1, ytr)


# scikit-learn's own checks of the estimator contract (fit validates and returns self, unfitted use raises
# NotFittedError, n_features_in_, no parameter changed by fit, pipelines, pickling, ...).
@parametrize_with_checks([HistogramIntersectionSVC()])
def test_sklearn_estimator_checks(estimator, check) -> None:
    check(estimator)
