"""DNP-DL: objective, FDDL special case, atoms, accuracy, Laplacian effect, sklearn contract."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import Normalizer
from sklearn.utils.estimator_checks import parametrize_with_checks
from threadpoolctl import threadpool_limits

from tabow.models.classifier import SparseCodeClassifier
from tabow.models.dictionary import DNPDL, MAX_ATOMS
from tabow.models.inn import inn_laplacian


@pytest.fixture(autouse=True)
def one_blas_thread():
    """Small matrices on a shared 2-core machine: BLAS threads only contend."""
    with threadpool_limits(1):
        yield


def dirichlet_classes(n_classes: int, n_per_class: int, dim: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """L1-normalised histograms, each class drawn around its own random profile."""
    rng = np.random.default_rng(seed)
    alphas = 30.0 * rng.dirichlet(np.full(dim, 0.5), size=n_classes) + 0.05
    X = np.vstack([rng.dirichlet(alpha, size=n_per_class) for alpha in alphas])
    return X, np.repeat(np.arange(n_classes), n_per_class)


def split(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    X, y = dirichlet_classes(5, 40, 45, seed)
    train = np.arange(y.size) % 2 == 0
    return X[train], y[train], X[~train], y[~train]


def explicit_objective(model: DNPDL, X: np.ndarray, y: np.ndarray, with_laplacian: bool) -> float:
    """The FDDL objective (IJCV 2014 eq. 5), written term by term, plus the DNP-DL term."""
    W, V, owner = model.dictionary_, model.codes_, model.atom_classes_
    labels = np.searchsorted(model.classes_, y)
    overall = V.mean(axis=0)
    total = model.lambda1 * np.abs(V).sum() + model.lambda2 * model.eta * np.sum(V**2)
    for i in range(model.classes_.size):
        A_i, V_i = X[labels == i], V[labels == i]
        total += np.sum((A_i - V_i @ W.T) ** 2)
        total += np.sum((A_i - V_i[:, owner == i] @ W[:, owner == i].T) ** 2)
        for j in range(model.classes_.size):
            if j != i:
                total += np.sum((V_i[:, owner == j] @ W[:, owner == j].T) ** 2)
        m_i = V_i.mean(axis=0)
        total += model.lambda2 * (np.sum((V_i - m_i) ** 2) - V_i.shape[0] * np.sum((m_i - overall) ** 2))
        if with_laplacian:
            L = inn_laplacian(A_i, model.inn_steps, model.inn_lambda, model.inn_eps)
            total += model.lambda3 * np.trace(V_i.T @ L @ V_i)
    return float(total)


def laplacian_energy(model: DNPDL, X: np.ndarray, y: np.ndarray) -> float:
    return sum(
        float(np.trace(model.codes_[y == c].T @ inn_laplacian(X[y == c]) @ model.codes_[y == c]))
        for c in model.classes_
    )


def test_objective_falls_monotonically_on_random_data() -> None:
    rng = np.random.default_rng(7)
    X = rng.random((90, 30))
    y = rng.integers(0, 3, size=90)
    model = DNPDL(n_atoms=6, max_iter=15, tol=0.0).fit(X, y)
    objective = np.array(model.objective_)
    assert model.n_iter_ == 15 and objective.size == 15
    assert np.all(np.diff(objective) <= 1e-10 * objective[:-1])
    assert objective[-1] < objective[0]


def test_a_fit_says_whether_its_tolerance_or_its_iteration_cap_ended_it(caplog) -> None:
    rng = np.random.default_rng(7)
    X, y = rng.random((90, 30)), rng.integers(0, 3, size=90)
    with caplog.at_level(logging.INFO, logger="tabow.models.dictionary"):
        capped = DNPDL(n_atoms=6, max_iter=3, tol=0.0).fit(X, y)
        loose = DNPDL(n_atoms=6, max_iter=50, tol=0.5).fit(X, y)
    assert not capped.converged_ and capped.n_iter_ == 3
    assert loose.converged_ and loose.n_iter_ < 50
    said = [r.getMessage() for r in caplog.records if "DNP-DL fitted" in r.getMessage()]
    assert "stopped at max_iter, last relative change" in said[0] and said[1].endswith("; converged)")


def test_code_step_reaches_the_minimiser_of_the_written_out_objective() -> None:
    # Small problem; sweeps of the code step with many FISTA iterations, the dictionary fixed, must reach
    # the codes that minimise the objective written term by term: its gradient (central differences,
    # exact for a quadratic) meets the l1 subgradient, g = −λ1 sign(v) where v ≠ 0 and |g| ≤ λ1 where v = 0.
    X, y = dirichlet_classes(3, 6, 12, seed=5)
    model = DNPDL(n_atoms=3, lambda3=0.3, fista_iter=3000, max_iter=2).fit(X, y)
    labels = np.searchsorted(model.classes_, y)
    blocks = model._class_blocks(X, labels)
    W = model.dictionary_
    own = model.atom_classes_[None, :] == labels[:, None]
    V = model.codes_
    for _ in range(40):
        V = model._update_codes(V, W, X @ W, own, labels, blocks)

    def smooth(codes: np.ndarray) -> float:
        model.codes_ = codes
        return explicit_objective(model, X, y, with_laplacian=True) - model.lambda1 * np.abs(codes).sum()

    gradient = np.zeros_like(V)
    for index in np.ndindex(V.shape):
        step = np.zeros_like(V)
        step[index] = 1e-4
        gradient[index] = (smooth(V + step) - smooth(V - step)) / 2e-4
    nonzero = V != 0
    assert nonzero.any()
    np.testing.assert_allclose(gradient[nonzero], -model.lambda1 * np.sign(V[nonzero]), atol=1e-6)
    assert np.all(np.abs(gradient[~nonzero]) <= model.lambda1 + 1e-6)


@pytest.mark.parametrize("lambda3", [0.0, 0.3])
def test_logged_objective_is_fddl_plus_laplacian_term(lambda3: float) -> None:
    X, y, _, _ = split()
    model = DNPDL(n_atoms=4, lambda3=lambda3, max_iter=5).fit(X, y)
    assert model.objective_[-1] == pytest.approx(explicit_objective(model, X, y, lambda3 > 0), rel=1e-9)


def test_lambda3_zero_is_fddl_whatever_the_graph() -> None:
    X, y, _, _ = split()
    fddl = DNPDL(lambda3=0.0, inn_steps=1, max_iter=4).fit(X, y)
    other_graph = DNPDL(lambda3=0.0, inn_steps=5, inn_lambda=2.0, max_iter=4).fit(X, y)
    np.testing.assert_array_equal(fddl.dictionary_, other_graph.dictionary_)
    np.testing.assert_array_equal(fddl.codes_, other_graph.codes_)


def test_fitted_state_shapes_and_unit_atoms() -> None:
    X, y, _, _ = split()
    labels = np.array(["a", "b", "c", "d", "e"])[y]
    model = DNPDL(max_iter=5).fit(X, labels)
    K = model.dictionary_.shape[1]
    assert model.dictionary_.shape == (45, 5 * 20)  # default: min(class size 20, cap 20)
    np.testing.assert_allclose(np.linalg.norm(model.dictionary_, axis=0), 1.0)
    np.testing.assert_array_equal(model.atom_classes_, np.repeat(np.arange(5), 20))
    assert model.class_mean_codes_.shape == (5, K)
    assert model.codes_.shape == (X.shape[0], K)
    assert list(model.classes_) == ["a", "b", "c", "d", "e"]
    assert 1 <= model.n_iter_ <= 5 and len(model.objective_) == model.n_iter_
    np.testing.assert_allclose(
        model.class_mean_codes_[1], model.sparse_code(X[labels == "b"]).mean(axis=0), atol=1e-6
    )


def test_atoms_asked_beyond_a_class_size_are_capped_there_and_logged(caplog) -> None:
    X, y, _, _ = split()
    small = np.flatnonzero(y == 0)[:7]  # class 0 keeps 7 vectors, the others their 20
    keep = np.r_[small, np.flatnonzero(y != 0)]
    with caplog.at_level(logging.INFO, logger="tabow.models.dictionary"):
        model = DNPDL(n_atoms=12, max_iter=2).fit(X[keep], y[keep])
    assert np.bincount(model.atom_classes_).tolist() == [7, 12, 12, 12, 12]
    assert "12 atoms per class asked, 1 classes have fewer training vectors and take one atom per vector: 0 7" \
        in caplog.text


def test_a_dictionary_of_more_atoms_than_it_may_hold_is_refused_before_any_work() -> None:
    X, y = np.ones((4, 3)), np.array([0, 0, 1, 1])
    with pytest.raises(ValueError, match=f"n_atoms {MAX_ATOMS} x 2 classes = {2 * MAX_ATOMS:,} atoms, over the"):
        DNPDL(n_atoms=MAX_ATOMS).fit(X, y)


def test_dead_atoms_are_reinitialised_from_worst_reconstructed_samples() -> None:
    X, y, _, _ = split()
    # |∇| at V = 0 is at most 4 for unit atoms and ‖a‖ ≤ 1: λ1 = 10 zeroes every code.
    model = DNPDL(n_atoms=3, lambda1=10.0, init="random", max_iter=3, tol=0.0).fit(X, y)
    assert not np.any(model.codes_)
    W = model.dictionary_
    np.testing.assert_allclose(np.linalg.norm(W, axis=0), 1.0)
    for c in range(5):
        A_c = X[y == c]
        # With V = 0 the residuals are the samples: the 3 largest become the atoms.
        largest = A_c[np.argsort(np.linalg.norm(A_c, axis=1))[::-1][:3]]
        expected = largest.T / np.linalg.norm(largest, axis=1)
        np.testing.assert_allclose(W[:, model.atom_classes_ == c], expected, atol=1e-12)
    assert model.objective_[-1] == pytest.approx(2 * np.sum(X**2))


@pytest.mark.parametrize("init", ["pca", "random"])
def test_separable_histograms_are_classified(init: str) -> None:
    X_train, y_train, X_test, y_test = split(seed=11)
    model = DNPDL(init=init, max_iter=10).fit(X_train, y_train)
    assert np.mean(model.predict(X_test) == y_test) >= 0.95
    confidence = model.confidence(X_test)
    assert confidence.shape == (X_test.shape[0],) and np.all((confidence >= 0) & (confidence <= 1))
    proba = model.predict_proba(X_test)
    np.testing.assert_array_equal(model.classes_[proba.argmax(axis=1)], model.predict(X_test))


def test_laplacian_term_pulls_neighbour_codes_together() -> None:
    X, y, _, _ = split(seed=3)
    plain = DNPDL(lambda3=0.0, max_iter=8).fit(X, y)
    graph = DNPDL(lambda3=0.5, max_iter=8).fit(X, y)
    assert laplacian_energy(graph, X, y) < 0.9 * laplacian_energy(plain, X, y)


def test_rebuilt_classifier_predicts_identically() -> None:
    X_train, y_train, X_test, _ = split(seed=5)
    model = DNPDL(max_iter=5).fit(X_train, y_train)
    rebuilt = SparseCodeClassifier(
        model.dictionary_.copy(), model.atom_classes_.copy(), model.class_mean_codes_.copy(),
        model.classes_.copy(), tau=model.tau, omega=model.omega, max_iter=model.code_iter,
    )
    np.testing.assert_array_equal(rebuilt.predict(X_test), model.predict(X_test))
    np.testing.assert_array_equal(rebuilt.residuals(X_test), model.residuals(X_test))


def test_a_new_decision_over_the_same_dictionary_predicts_as_a_fresh_fit() -> None:
    X_train, y_train, X_test, _ = split(seed=6)
    model = DNPDL(max_iter=5, input_power=0.5).fit(X_train, y_train)
    for params in ({"tau": 0.1}, {"tau": 0.03, "omega": 0.0}):
        fresh = DNPDL(max_iter=5, input_power=0.5, **params).fit(X_train, y_train)
        other = model.with_decision(X_train, y_train, **params)
        np.testing.assert_allclose(other.residuals(X_test), fresh.residuals(X_test), rtol=1e-12, atol=1e-12)
        assert other.get_params()["tau"] == params["tau"]
    # The original keeps its own decision.
    assert model.tau == 0.001 and model.classifier_.tau == 0.001


@pytest.mark.parametrize("change, message", [
    ({"lambda2": 0.5}, "only tau"),
    ({"tau": -1.0}, "tau must be"),
])
def test_a_new_decision_changes_decision_parameters_only(change: dict, message: str) -> None:
    X_train, y_train, _, _ = split(seed=6)
    model = DNPDL(max_iter=2).fit(X_train, y_train)
    with pytest.raises(ValueError, match=message):
        model.with_decision(X_train, y_train, **change)
    with pytest.raises(ValueError, match="training vectors"):
        model.with_decision(X_train[:-1], y_train[:-1], tau=0.1)
    with pytest.raises(ValueError, match="not fitted on"):
        model.with_decision(X_train, np.where(y_train == 0, 99, y_train), tau=0.1)


def test_pipeline_clone_and_params() -> None:
    X_train, y_train, X_test, y_test = split(seed=9)
    pipe = Pipeline([("l1", Normalizer(norm="l1")), ("dnpdl", DNPDL(max_iter=6, lambda3=0.1))])
    pipe.fit(X_train * 7.0, y_train)
    assert np.mean(pipe.predict(X_test * 3.0) == y_test) >= 0.95
    params = pipe.get_params()
    assert params["dnpdl__lambda3"] == 0.1 and params["dnpdl__init"] == "pca"
    copy = clone(pipe.named_steps["dnpdl"]).set_params(lambda2=0.2)
    assert copy.get_params()["lambda2"] == 0.2 and not hasattr(copy, "dictionary_")
    assert pipe.score(X_test, y_test) == np.mean(pipe.predict(X_test) == y_test)


def test_fit_is_deterministic_for_a_seed() -> None:
    X, y, _, _ = split()
    a = DNPDL(init="random", random_state=4, max_iter=3).fit(X, y)
    b = DNPDL(init="random", random_state=4, max_iter=3).fit(X, y)
    np.testing.assert_array_equal(a.dictionary_, b.dictionary_)


@pytest.mark.parametrize(
    "params, X, y, message",
    [
        ({}, np.ones((4, 3)), np.zeros(4), "at least 2 classes"),
        ({}, np.array([[np.nan, 1.0], [1.0, 1.0]]), np.array([0, 1]), "NaN"),
        ({"init": "kmeans"}, np.ones((4, 3)), np.array([0, 0, 1, 1]), "init"),
        ({"n_atoms": 0}, np.ones((4, 3)), np.array([0, 0, 1, 1]), "n_atoms"),
        ({"lambda3": -1.0}, np.ones((4, 3)), np.array([0, 0, 1, 1]), "lambda3"),
        ({"input_power": 0.0}, np.ones((4, 3)), np.array([0, 0, 1, 1]), "input_power must be finite and > 0"),
    ],
)
def test_bad_input_is_rejected(params: dict, X: np.ndarray, y: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DNPDL(**params).fit(X, y)


def test_unfitted_and_wrong_width() -> None:
    X, y, _, _ = split()
    with pytest.raises(NotFittedError):
        DNPDL().predict(X)
    model = DNPDL(max_iter=2).fit(X, y)
    with pytest.raises(ValueError, match="features"):
        model.predict(X[:, :-1])
    with pytest.raises(ValueError, match="expected input of shape"):
        model.sparse_code(X[:, :-1])


def test_single_sample_class() -> None:
    X, y, _, _ = split()
    X = np.vstack([X, np.full((1, X.shape[1]), 1.0 / X.shape[1])])
    y = np.append(y, 9)
    model = DNPDL(max_iter=3).fit(X, y)
    assert np.sum(model.atom_classes_ == 5) == 1
    assert model.predict(X[-1:])[0] == 9


def test_binary_decision_is_log_odds_of_proba() -> None:
    X, y, X_test, _ = split(seed=2)
    keep, keep_test = y < 2, slice(0, 30)
    model = DNPDL(max_iter=4).fit(X[keep], y[keep])
    decision = model.decision_function(X_test[keep_test])
    proba = model.predict_proba(X_test[keep_test])
    assert decision.shape == (30,)
    np.testing.assert_allclose(decision, np.log(proba[:, 1] / proba[:, 0]))
    np.testing.assert_array_equal(model.predict(X_test[keep_test]), model.classes_[(decision > 0).astype(int)])


@parametrize_with_checks([DNPDL(max_iter=2, code_iter=100)])
def test_sklearn_estimator_checks(estimator, check) -> None:
    check(estimator)
