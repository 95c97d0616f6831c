"""The lasso solver behind the sparse-code classifier: FISTA with adaptive restart, compiled.

Each query row is its own problem, argmin_v ‖h − Dv‖² + τ‖v‖₁, solved from a
starting code; a block of rows iterates together until its largest change
is within the tolerance.  An iteration is one product with the Gram matrix
and one fused pass for the gradient step, soft threshold, restart test and
momentum, where NumPy needed a dozen calls and as many passes.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit

# Convergence is tested every few iterations, as the NumPy solver did; the test itself is cheap
# here, but the same cadence keeps both solvers' stopping points comparable.
CHECK_EVERY = 4

# Up to this many rows (a live decision has one row per window) a product with the Gram matrix or
# the dictionary is a compiled loop over the rows' nonzero entries instead of a BLAS call: at 3 rows
# x 213 atoms a Gram product cost 41 us through sgemm from compiled code and 14 us in the loop, and a
# TA-BoW window has only about 7 % of its entries nonzero, so its correlation with the dictionary
# costs a few us instead of 36.
SPARSE_PRODUCT_ROWS = 8


@njit(cache=True, nogil=True)
def _sparse_rows_product(Y, G, out):
    """out = Y @ G, visiting only Y's nonzero entries."""
    n, K = Y.shape
    out[:] = 0.0
    for i in range(n):
        for m in range(K):
            y = Y[i, m]
            if y != 0.0:
                for j in range(G.shape[1]):
                    out[i, j] += y * G[m, j]


@lru_cache(maxsize=None)
def momentum_table(n: int) -> np.ndarray:
    """FISTA's momentum (t_k − 1)/t_{k+1} after k steps since a restart (t_1 = 1), shape (n + 2,)."""
    t = np.ones(n + 3)
    for k in range(1, n + 2):
        t[k + 1] = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t[k] * t[k]))
    table = np.zeros(n + 2)
    table[1:] = (t[1:n + 2] - 1.0) / t[2:n + 3]
    return table


def rows_product(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B, shape (n, B.shape[1]); for a few rows, by the loop over A's nonzero entries.

    A and B must share a dtype (float32 or float64).
    """
    if A.shape[0] > SPARSE_PRODUCT_ROWS:
        return A @ B
    out = np.empty((A.shape[0], B.shape[1]), dtype=A.dtype)
    _sparse_rows_product(np.ascontiguousarray(A), np.ascontiguousarray(B), out)
    return out


@njit(cache=True, nogil=True)
def _fista_rows(V, step_corr, step_gram, threshold, momentum, max_iter, tol):
    n, K = V.shape
    Y, V_next, delta = V.copy(), np.empty_like(V), np.empty_like(V)
    product = np.empty_like(V)
    since_restart = np.zeros(n, dtype=np.int64)
    for k in range(max_iter):
        if n <= SPARSE_PRODUCT_ROWS:
            _sparse_rows_product(Y, step_gram, product)
        else:
            np.dot(Y, step_gram, product)  # BLAS: the one part worth a library call for many rows
        change, largest = 0.0, 0.0
        for i in range(n):
            uphill = 0.0
            for m in range(K):
                z = Y[i, m] - product[i, m] + step_corr[i, m]
                z = z - threshold if z > threshold else (z + threshold if z < -threshold else 0.0)
                V_next[i, m] = z
                d = z - V[i, m]
                delta[i, m] = d
                uphill += (Y[i, m] - z) * d
            # Adaptive restart (O'Donoghue & Candès): momentum pointing uphill restarts from
            # t = 1, which keeps FISTA fast on correlated atoms.
            since_restart[i] = 1 if uphill > 0 else since_restart[i] + 1
            beta = momentum[since_restart[i]]
            for m in range(K):
                V[i, m] = V_next[i, m]
                Y[i, m] = V_next[i, m] + beta * delta[i, m]
                change = max(change, abs(delta[i, m]))
                largest = max(largest, abs(V_next[i, m]))
        if (k % CHECK_EVERY == CHECK_EVERY - 1 or k == max_iter - 1) and change <= tol * max(1.0, largest):
            return


def fista(V: np.ndarray, correlations: np.ndarray, step_gram: np.ndarray, lipschitz: float, tau: float,
          max_iter: int, tol: float) -> np.ndarray:
    """Lasso codes by FISTA, each row until its largest change is within ``tol`` or ``max_iter`` steps.

    Parameters
    ----------
    V : ndarray, shape (n, K), float64 or float32
        Starting codes (zeros for a cold start); overwritten with the result.
        The iterations run in its precision.
    correlations : ndarray, shape (n, K)
        hᵀD of each query.
    step_gram : ndarray, shape (K, K)
        (2/L)·DᵀD.
    lipschitz : float
        L = 2·λ_max(DᵀD), > 0.
    tau : float
        The ℓ1 weight τ.
    max_iter : int
    tol : float
        Relative to max(1, ‖v‖∞).

    Returns
    -------
    ndarray, shape (n, K)
        ``V``, holding the codes.
    """
    step = 1.0 / lipschitz
    # Everything in V's precision: one float64 operand would turn the product back into a dgemm.
    step_corr = np.ascontiguousarray((2.0 * step) * correlations, dtype=V.dtype)
    _fista_rows(V, step_corr, np.ascontiguousarray(step_gram, dtype=V.dtype), tau * step,
                momentum_table(int(max_iter)), int(max_iter), float(tol))
    return V
