"""The compiled FISTA lasso solver against scikit-learn's coordinate descent."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.linear_model import Lasso

from tabow.models.lasso import CHECK_EVERY, SPARSE_PRODUCT_ROWS, fista, momentum_table


def problem(seed: int, n_features: int = 40, n_atoms: int = 30, correlated: bool = False, n_rows: int = 5):
    rng = np.random.default_rng(seed)
    D = rng.random((n_features, n_atoms))
    if correlated:  # near-duplicate atoms: where plain FISTA oscillates and restarts matter
        D[:, 1::2] = D[:, ::2] + 0.01 * rng.random((n_features, n_atoms // 2))
    D /= np.linalg.norm(D, axis=0)
    gram = D.T @ D
    lipschitz = 2.0 * np.linalg.eigvalsh(gram)[-1]
    H = rng.dirichlet(np.ones(n_features), size=n_rows)
    return D, H, gram * (2.0 / lipschitz), lipschitz


@pytest.mark.parametrize("correlated", [False, True])
def test_codes_match_sklearn(correlated):
    tau = 0.002
    D, H, step_gram, lipschitz = problem(3, correlated=correlated)
    V = fista(np.zeros((len(H), D.shape[1])), H @ D, step_gram, lipschitz, tau, 50000, 1e-14)
    # sklearn minimises (1/2n)‖h − Dv‖² + α‖v‖₁ with n = D's rows, so α = τ/(2n).
    lasso = Lasso(alpha=tau / (2 * D.shape[0]), fit_intercept=False, tol=1e-14, max_iter=500000)
    expected = np.array([lasso.fit(D, h).coef_ for h in H])
    objective = lambda C: ((H - C @ D.T) ** 2).sum(axis=1) + tau * np.abs(C).sum(axis=1)  # noqa: E731
    np.testing.assert_allclose(objective(V), objective(expected), rtol=1e-9)
    np.testing.assert_allclose(V, expected, atol=1e-5)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_few_rows_by_the_sparse_product_and_many_by_blas_agree(dtype):
    # A live decision's few rows take the loop over nonzero entries; training's blocks take BLAS.
    D, H, step_gram, lipschitz = problem(11, correlated=True, n_rows=3 * SPARSE_PRODUCT_ROWS)
    corr, gram = (H @ D).astype(dtype), step_gram.astype(dtype)
    many = fista(np.zeros(corr.shape, dtype), corr, gram, lipschitz, 0.002, 12, 0.0)
    few = fista(np.zeros((3, D.shape[1]), dtype), corr[:3], gram, lipschitz, 0.002, 12, 0.0)
    assert np.count_nonzero(few) < few.size  # the sparse product did skip entries
    np.testing.assert_allclose(few, many[:3], atol=1e-12 if dtype == np.float64 else 1e-5)


def test_a_warm_start_at_the_optimum_stops_at_the_first_test():
    D, H, step_gram, lipschitz = problem(5)
    solved = fista(np.zeros((len(H), D.shape[1])), H @ D, step_gram, lipschitz, 0.002, 50000, 1e-13)
    again = fista(solved.copy(), H @ D, step_gram, lipschitz, 0.002, CHECK_EVERY, 1e-9)
    np.testing.assert_allclose(again, solved, atol=1e-9)


def test_the_iteration_budget_is_a_budget():
    D, H, step_gram, lipschitz = problem(7, correlated=True)
    one = fista(np.zeros((len(H), D.shape[1])), H @ D, step_gram, lipschitz, 0.002, 1, 0.0)
    # One step from zero is one soft-thresholded gradient step, nothing more.
    step = (2.0 / lipschitz) * (H @ D)
    threshold = 0.002 / lipschitz
    np.testing.assert_allclose(one, np.sign(step) * np.maximum(np.abs(step) - threshold, 0.0), atol=1e-15)


def test_momentum_starts_at_zero_after_a_restart_and_grows_towards_one():
    table = momentum_table(100)
    assert table[1] == 0.0 and np.all(np.diff(table[1:]) > 0) and table[-1] < 1.0
