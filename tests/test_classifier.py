"""The eq. 24–26 sparse-code classifier: lasso coder, class residuals, scores."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.linear_model import Lasso

from tabow.models.classifier import BLOCK_ROWS, SparseCodeClassifier, soft_threshold

N_FEATURES, ATOMS_PER_CLASS, N_CLASSES = 60, 8, 3


@pytest.fixture()
def coder() -> SparseCodeClassifier:
    rng = np.random.default_rng(0)
    D = rng.random((N_FEATURES, ATOMS_PER_CLASS * N_CLASSES))
    D /= np.linalg.norm(D, axis=0)
    atom_classes = np.repeat(np.arange(N_CLASSES), ATOMS_PER_CLASS)
    means = rng.random((N_CLASSES, D.shape[1])) * 0.1
    return SparseCodeClassifier(
        D, atom_classes, means, np.array(["walk", "kick", "jump"]), tau=0.001, omega=0.05,
        max_iter=20000, tol=1e-13,
    )


@pytest.fixture()
def queries() -> np.ndarray:
    return np.random.default_rng(1).dirichlet(np.ones(N_FEATURES), size=12)


def test_soft_threshold() -> None:
    np.testing.assert_allclose(soft_threshold(np.array([-2.0, -0.5, 0.0, 0.3, 1.5]), 0.5), [-1.5, 0, 0, 0, 1.0])


def test_sparse_code_matches_sklearn_lasso(coder: SparseCodeClassifier, queries: np.ndarray) -> None:
    # sklearn minimises (1/2n)‖h − Dv‖² + α‖v‖₁ with n = D's rows, so α = τ/(2n).
    lasso = Lasso(alpha=coder.tau / (2 * N_FEATURES), fit_intercept=False, tol=1e-14, max_iter=200000)
    expected = np.array([lasso.fit(coder.dictionary, h).coef_ for h in queries])
    V = coder.sparse_code(queries)
    assert V.shape == (12, ATOMS_PER_CLASS * N_CLASSES)
    np.testing.assert_allclose(V, expected, atol=1e-6)
    assert np.count_nonzero(V) < V.size  # the l1 term really sparsifies


def test_warm_start_and_single_row(coder: SparseCodeClassifier, queries: np.ndarray) -> None:
    V = coder.sparse_code(queries)
    warm = SparseCodeClassifier(
        coder.dictionary, coder.atom_classes, coder.class_mean_codes, coder.classes, max_iter=3
    )
    np.testing.assert_allclose(warm.sparse_code(queries, warm_start=V), V, atol=1e-9)
    np.testing.assert_allclose(coder.sparse_code(queries[0]), V[:1], atol=1e-12)


def test_rows_are_coded_in_blocks_like_one_at_a_time(coder: SparseCodeClassifier) -> None:
    # More rows than one block, with a last block of 7: every row gets its own lasso solution.
    queries = np.random.default_rng(2).dirichlet(np.ones(N_FEATURES), size=2 * BLOCK_ROWS + 7)
    V = coder.sparse_code(queries)
    single = np.vstack([coder.sparse_code(h) for h in queries[[0, BLOCK_ROWS - 1, BLOCK_ROWS, -1]]])
    np.testing.assert_allclose(V[[0, BLOCK_ROWS - 1, BLOCK_ROWS, -1]], single, atol=1e-9)
    assert np.all(np.isfinite(V)) and np.count_nonzero(np.abs(V).sum(axis=1)) == len(queries)


def test_residuals_match_definition(coder: SparseCodeClassifier, queries: np.ndarray) -> None:
    V = coder.sparse_code(queries)
    E = coder.residuals_from_codes(queries, V)
    for i in range(N_CLASSES):
        mine = coder.atom_classes == i
        recon = np.sum((queries - V[:, mine] @ coder.dictionary[:, mine].T) ** 2, axis=1)
        to_mean = np.sum((V - coder.class_mean_codes[i]) ** 2, axis=1)
        np.testing.assert_allclose(E[:, i], recon + coder.omega * to_mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(coder.residuals(queries), E)
    warm = 0.5 * V
    both = coder.code_and_residuals(queries, warm_start=warm, max_iter=3, tol=0.0)
    alone = coder.sparse_code(queries, warm_start=warm, max_iter=3, tol=0.0)
    np.testing.assert_array_equal(both[0], alone)
    np.testing.assert_allclose(both[1], coder.residuals_from_codes(queries, alone), rtol=1e-12)


def test_residuals_of_interleaved_and_sparse_codes_match_definition(queries: np.ndarray) -> None:
    # Atoms of a class need not be adjacent, and zero coefficients are skipped by the kernel.
    rng = np.random.default_rng(2)
    D = rng.random((N_FEATURES, 20))
    D /= np.linalg.norm(D, axis=0)
    atom_classes = rng.permutation(np.arange(20) % 4)
    means = rng.random((4, 20)) * 0.1
    coder = SparseCodeClassifier(D, atom_classes, means, np.array(list("abcd")), omega=0.3)
    V = rng.normal(size=(len(queries), 20)) * (rng.random((len(queries), 20)) < 0.3)
    E = coder.residuals_from_codes(queries, V)
    for i in range(4):
        mine = atom_classes == i
        recon = np.sum((queries - V[:, mine] @ D[:, mine].T) ** 2, axis=1)
        to_mean = np.sum((V - means[i]) ** 2, axis=1)
        np.testing.assert_allclose(E[:, i], recon + 0.3 * to_mean, rtol=1e-9, atol=1e-12)


def test_predict_confidence_proba_agree(coder: SparseCodeClassifier, queries: np.ndarray) -> None:
    E = coder.residuals(queries)
    predicted = coder.predict(queries)
    np.testing.assert_array_equal(predicted, coder.classes[np.argmin(E, axis=1)])
    np.testing.assert_allclose(coder.decision_function(queries), -E)
    confidence = coder.confidence(queries)
    ordered = np.sort(E, axis=1)
    np.testing.assert_allclose(confidence, (ordered[:, 1] - ordered[:, 0]) / ordered[:, 1])
    assert np.all((confidence >= 0) & (confidence <= 1))
    proba = coder.predict_proba(queries)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    np.testing.assert_array_equal(coder.classes[np.argmax(proba, axis=1)], predicted)


def test_atom_of_a_class_is_classified_as_that_class(coder: SparseCodeClassifier) -> None:
    atoms = coder.dictionary.T[[0, ATOMS_PER_CLASS, 2 * ATOMS_PER_CLASS + 3]]
    no_means = SparseCodeClassifier(
        coder.dictionary, coder.atom_classes, np.zeros_like(coder.class_mean_codes), coder.classes
    )
    np.testing.assert_array_equal(no_means.predict(atoms), ["walk", "kick", "jump"])
    assert np.all(no_means.confidence(atoms) > 0.5)


def test_confidence_and_proba_edge_cases() -> None:
    E = np.array([[0.0, 0.0, 1.0], [0.0, 2.0, 3.0], [1.0, 1.0, 1.0]])
    np.testing.assert_allclose(SparseCodeClassifier.confidence_from_residuals(E), [0.0, 1.0, 0.0])
    np.testing.assert_allclose(
        SparseCodeClassifier.proba_from_residuals(E), [[0.5, 0.5, 0], [1, 0, 0], [1 / 3, 1 / 3, 1 / 3]]
    )
    assert SparseCodeClassifier.confidence_from_residuals(np.ones((2, 1))).tolist() == [0.0, 0.0]


def test_bad_arrays_are_rejected(coder: SparseCodeClassifier) -> None:
    with pytest.raises(ValueError, match="expected input of shape"):
        coder.sparse_code(np.ones((2, N_FEATURES + 1)))
    with pytest.raises(ValueError, match="atom_classes"):
        SparseCodeClassifier(coder.dictionary, coder.atom_classes[:-1], coder.class_mean_codes, coder.classes)
    with pytest.raises(ValueError, match="class_mean_codes"):
        SparseCodeClassifier(coder.dictionary, coder.atom_classes, coder.class_mean_codes[:2], coder.classes)
    with pytest.raises(ValueError, match="NaN"):
        SparseCodeClassifier(coder.dictionary * np.nan, coder.atom_classes, coder.class_mean_codes, coder.classes)


def test_input_power_is_applied_to_queries_as_in_training():
    from tabow.models.dictionary import DNPDL

    rng = np.random.default_rng(5)
    X = np.vstack([rng.dirichlet(np.full(12, 0.3) + 2 * (np.arange(12) // 4 == k), size=15) for k in range(3)])
    y = np.repeat(["a", "b", "c"], 15)
    model = DNPDL(input_power=0.5, max_iter=5, random_state=0).fit(X, y)
    assert model.classifier_.input_power == 0.5
    plain = SparseCodeClassifier(model.dictionary_, model.atom_classes_, model.class_mean_codes_, model.classes_,
                                 tau=model.tau, omega=model.omega)
    # The classifier with the map equals the one without it fed mapped queries.
    np.testing.assert_allclose(model.classifier_.residuals(X), plain.residuals(np.sqrt(X)))
    assert np.mean(model.predict(X) == y) >= 0.9


def test_single_precision_codes_match_double_to_float32_rounding(coder: SparseCodeClassifier,
                                                                  queries: np.ndarray) -> None:
    V64, E64 = coder.code_and_residuals(queries, max_iter=50, tol=0.0)
    V32, E32 = coder.code_and_residuals(queries, max_iter=50, tol=0.0, single=True)
    assert V32.dtype == np.float32 and E32.dtype == np.float64
    np.testing.assert_allclose(V32, V64, atol=1e-4 * np.abs(V64).max())
    np.testing.assert_allclose(E32, E64, rtol=1e-3)
    assert np.array_equal(E32.argmin(axis=1), E64.argmin(axis=1))
