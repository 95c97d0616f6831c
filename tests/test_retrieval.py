"""χ² retrieval and retrieval metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from tabow.models.retrieval import (
    Library,
    Neighbor,
    average_precision,
    chi2_distances,
    mean_average_precision,
    precision_at_k,
    precision_recall_curve,
)


def test_chi2_by_hand_with_zeros():
    h = np.array([0.5, 0.5, 0.0, 0.0])
    H = np.array([[0.5, 0.5, 0.0, 0.0], [0.25, 0.25, 0.5, 0.0], [0.0, 0.0, 0.0, 1.0]])
    # Row 1: ½[(.25²/.75)·2 + .5²/.5] = ½[1/6 + 1/2] = 1/3; row 2: ½[.5 + .5 + 1] = 1 (disjoint support).
    np.testing.assert_allclose(chi2_distances(h, H), [0.0, 1 / 3, 1.0])
    assert np.isfinite(chi2_distances(np.zeros(4), np.zeros((2, 4)))).all()
    with pytest.raises(ValueError, match=r"\(D,\) and \(n, D\)"):
        chi2_distances(h, np.zeros((2, 3)))


@pytest.fixture
def library():
    vectors = np.array([[1.0, 0, 0], [0.9, 0.1, 0], [0, 1.0, 0], [0, 0.8, 0.2], [0, 0, 1.0]])
    return Library(vectors, np.array(["a1", "a2", "b1", "b2", "c1"]), np.array(["a", "a", "b", "b", "c"]))


def test_query_ranks_by_chi2_within_classes(library):
    h = np.array([0.8, 0.2, 0.0])
    top = library.query(h, k=3)
    assert [n.clip for n in top] == ["a2", "a1", "b1"]
    assert isinstance(top[0], Neighbor) and top[0].label == "a"
    assert top[0].chi2 == pytest.approx(chi2_distances(h, library.vectors[1:2])[0])
    assert [n.clip for n in library.query(h, classes=["b", "c"], k=10)] == ["b1", "b2", "c1"]
    assert library.query(h, classes=["zzz"]) == []
    with pytest.raises(ValueError, match="5 vectors"):
        Library(library.vectors, ["x"], ["y"])


def test_average_precision_by_hand():
    assert average_precision([True, False, True, False]) == pytest.approx((1 + 2 / 3) / 2)
    assert average_precision([False, False, True]) == pytest.approx(1 / 3)
    assert average_precision([False, False]) == 0.0
    assert average_precision([True, True]) == 1.0


def test_map_precision_at_k_and_curve(library):
    queries = np.array([[0.8, 0.2, 0.0], [0.0, 0.1, 0.9]])
    labels = np.array(["a", "b"])
    # Query 1 ranks a2 a1 b1 b2 c1: AP 1.  Query 2 (label b) ranks c1 b2 b1 …: AP (1/2 + 2/3) / 2.
    assert mean_average_precision(queries, labels, library) == pytest.approx((1 + (1 / 2 + 2 / 3) / 2) / 2)
    assert precision_at_k(queries, labels, library, k=2) == pytest.approx((1 + 0.5) / 2)
    recall, precision = precision_recall_curve(queries, labels, library, recall_levels=[0.0, 0.5, 1.0])
    np.testing.assert_allclose(recall, [0, 0.5, 1])
    # Query 2: precision 0, 1/2, 2/3 at recall 0, 1/2, 1, so its interpolated precision is 2/3 at every level.
    np.testing.assert_allclose(precision, [(1 + 2 / 3) / 2] * 3)
    _, only_b = precision_recall_curve(queries[1:], labels[1:], library, recall_levels=[0.0, 0.5, 1.0])
    np.testing.assert_allclose(only_b, [2 / 3] * 3)
    assert precision_recall_curve(queries, labels, library)[1].shape == (11,)
    with pytest.raises(ValueError, match="k must be"):
        precision_at_k(queries, labels, library, k=9)


def test_query_restricted_to_classes_ranks_only_their_clips_by_chi2():
    rng = np.random.default_rng(4)
    vectors = rng.random((30, 12))
    labels = np.array(["a", "b", "c"])[np.arange(30) % 3]
    library = Library(vectors, [f"clip{i}" for i in range(30)], labels)
    h = rng.random(12)
    got = library.query(h, classes=["c", "a", "c"], k=25)
    keep = np.flatnonzero(labels != "b")
    expected = keep[np.argsort(chi2_distances(h, vectors[keep]), kind="stable")]
    assert [n.clip for n in got] == [f"clip{i}" for i in expected]
    np.testing.assert_allclose([n.chi2 for n in got], np.sort(chi2_distances(h, vectors[keep])), rtol=1e-12)
    assert library.query(h, classes=["nobody"]) == []
    with pytest.raises(ValueError, match="shape"):
        library.query(h[:5])
