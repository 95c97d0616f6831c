"""INN weights and Laplacian: a hand-worked example, the ε stop, graph properties."""

from __future__ import annotations

import numpy as np
import pytest

from tabow.models.inn import inn_laplacian, inn_weights

# Four points on a line; λ = 1/2 gives step weights 1/3, 2/9, 4/27.
LINE = np.array([[0.0], [1.0], [3.5], [10.0]])


def test_hand_worked_weights_with_repeats() -> None:
    # Row 0 (y=0): q = 0 → pick 1, q = −0.5 → pick 1 (y itself, at 0.5, is
    #   excluded), q = −1.25 → pick 1: C[0,1] = 1/3 + 2/9 + 4/27 = 19/27.
    # Row 1 (y=1): pick 0, q = 1.5 → 0 (1.5 < 2.0), q = 2.25 → 3.5 (1.25 < 2.25).
    # Row 2 (y=3.5): pick 1, q = 4.75 → 1 (3.75 < 4.75 < 5.25), q = 6.625 → 10.
    # Row 3 (y=10): pick 3.5 three times (q = 13.25, 18.125 move away from it).
    expected = np.array(
        [
            [0, 19 / 27, 0, 0],
            [5 / 9, 0, 4 / 27, 0],
            [0, 5 / 9, 0, 4 / 27],
            [0, 0, 19 / 27, 0],
        ]
    )
    C = inn_weights(LINE, n_steps=3, lam=0.5, eps=0.0)
    np.testing.assert_allclose(C, expected, rtol=0, atol=1e-12)


def test_eps_stop() -> None:
    # After one step row 0's residual is |0 − 1/3·1| = 1/3 ≤ 0.4: it stops.
    # Row 1's residuals are 1, 1, then |1 − 4/27·3.5| ≈ 0.48 > 0.4: all 3 steps.
    C = inn_weights(LINE, n_steps=3, lam=0.5, eps=0.4)
    np.testing.assert_allclose(C[0], [0, 1 / 3, 0, 0], atol=1e-12)
    np.testing.assert_allclose(C[1], [5 / 9, 0, 4 / 27, 0], atol=1e-12)
    residual = np.abs(LINE[:, 0] - C @ LINE[:, 0])
    assert residual[0] <= 0.4 < residual[1:].min()


def test_weight_mass_and_diagonal_on_random_data() -> None:
    rng = np.random.default_rng(3)
    X = rng.random((40, 6))
    lam, steps = 0.5, 5
    C = inn_weights(X, n_steps=steps, lam=lam, eps=0.0)
    assert np.all(np.diag(C) == 0)
    assert np.all(C >= 0)
    # Without an early stop every row holds Σ_k λ/(1+λ)^k = 1 − (1+λ)^−K.
    np.testing.assert_allclose(C.sum(axis=1), 1 - (1 + lam) ** -steps)
    assert np.all((C > 0).sum(axis=1) <= steps)


def test_laplacian_properties() -> None:
    rng = np.random.default_rng(4)
    X = rng.dirichlet(np.ones(12), size=30)
    L = inn_laplacian(X, n_steps=4)
    np.testing.assert_allclose(L, L.T, atol=1e-15)
    np.testing.assert_allclose(L.sum(axis=1), 0, atol=1e-12)
    assert np.all(L[~np.eye(30, dtype=bool)] <= 0)
    assert np.linalg.eigvalsh(L).min() > -1e-12
    C = inn_weights(X, n_steps=4)
    off = -(L - np.diag(np.diag(L)))
    np.testing.assert_allclose(off, (C + C.T) / 2, atol=1e-15)


def test_sparse_output_matches_dense() -> None:
    X = np.random.default_rng(5).random((15, 3))
    np.testing.assert_array_equal(inn_laplacian(X, as_sparse=True).toarray(), inn_laplacian(X))
    np.testing.assert_array_equal(inn_weights(X, as_sparse=True).toarray(), inn_weights(X))


def test_single_sample_gives_zero() -> None:
    assert np.array_equal(inn_weights(np.ones((1, 4))), np.zeros((1, 1)))
    assert np.array_equal(inn_laplacian(np.ones((1, 4))), np.zeros((1, 1)))


def test_duplicate_rows_pick_each_other() -> None:
    X = np.array([[1.0, 2.0], [1.0, 2.0], [5.0, 5.0]])
    C = inn_weights(X, n_steps=1)
    assert C[0, 1] == pytest.approx(1 / 3) and C[1, 0] == pytest.approx(1 / 3)


@pytest.mark.parametrize(
    "X, kwargs, message",
    [
        (np.ones(4), {}, "2-D"),
        (np.array([[0.0, np.nan], [1.0, 1.0]]), {}, "NaN"),
        (np.ones((3, 2)), {"n_steps": 0}, "n_steps"),
        (np.ones((3, 2)), {"lam": 0.0}, "lam"),
        (np.ones((3, 2)), {"eps": -1.0}, "eps"),
    ],
)
def test_bad_input(X: np.ndarray, kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        inn_weights(X, **kwargs)
