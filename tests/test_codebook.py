"""k-means codebook: assignments are the nearest centres, batch and per-frame."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.utils.estimator_checks import parametrize_with_checks

from tabow.models.codebook import Codebook


@pytest.fixture(scope="module")
def blobs() -> np.ndarray:
    rng = np.random.default_rng(0)
    centres = rng.normal(scale=10, size=(6, 5))
    return (centres[:, None, :] + rng.normal(size=(6, 80, 5))).reshape(-1, 5)


def test_assignments_are_argmin_distance(blobs):
    book = Codebook(n_words=6, random_state=0).fit(blobs)
    assert book.cluster_centers_.shape == (6, 5)
    queries = np.random.default_rng(1).normal(scale=10, size=(200, 5))
    brute = np.linalg.norm(queries[:, None] - book.cluster_centers_[None], axis=2).argmin(axis=1)
    np.testing.assert_array_equal(book.predict(queries), brute)


def test_recovers_well_separated_clusters(blobs):
    labels = Codebook(n_words=6, random_state=0).fit(blobs).predict(blobs).reshape(6, 80)
    assert all(len(np.unique(row)) == 1 for row in labels)
    assert len(np.unique(labels[:, 0])) == 6


def test_minibatch_for_large_inputs(blobs):
    book = Codebook(n_words=6, random_state=0, minibatch_above=100).fit(blobs)
    labels = book.predict(blobs).reshape(6, 80)
    assert len(np.unique(labels[:, 0])) == 6


def test_bad_input(blobs):
    with pytest.raises(ValueError, match="n_words must be in"):
        Codebook(n_words=1000).fit(blobs)
    book = Codebook(n_words=3).fit(blobs)
    with pytest.raises(ValueError, match="5"):
        book.predict(blobs[:, :2])


# scikit-learn's own checks of the estimator contract (fit validates and returns self, unfitted use raises
# NotFittedError, n_features_in_, no parameter changed by fit, pipelines, pickling, ...).
@parametrize_with_checks([Codebook(n_words=3)])
def test_sklearn_estimator_checks(estimator, check) -> None:
    check(estimator)
