"""Iterative Nearest Neighbours weights and the within-class INN graph Laplacian.

After Timofte & Van Gool, "Iterative Nearest Neighbors", Pattern Recognition
2015 (DESIGN §4.7). For a vector y the query starts at q = y and, for
k = 1..K, the nearest *other* vector s_k to q receives weight λ/(1+λ)^k and
the query moves away from it, q ← q + λ(q − s_k). Unrolling the update gives
y = Σ_k λ/(1+λ)^k s_k + q_K/(1+λ)^K, so the weights form a convex-like
reconstruction of y from its neighbours whose error shrinks geometrically.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["inn_weights", "inn_laplacian"]

# Queries are advanced in blocks so one step's distance matrix stays small
# even for a class with many thousands of windows.
_BLOCK_ROWS = 1024


def _validate(X: np.ndarray, n_steps: int, lam: float, eps: float) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise ValueError(f"INN expects a 2-D array (n, d); got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("INN input contains NaN or infinite values")
    if int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps must be a positive integer; got {n_steps!r}")
    if not lam > 0:
        raise ValueError(f"lam must be > 0; got {lam!r}")
    if not eps >= 0:
        raise ValueError(f"eps must be >= 0; got {eps!r}")
    return X


def _block_weights(
    X: np.ndarray, rows: np.ndarray, n_steps: int, lam: float, eps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """INN picks of the queries ``rows``, as COO triplets (row, col, weight)."""
    sq_norms = np.einsum("ij,ij->i", X, X)
    targets = X[rows]
    queries = targets.copy()
    recon = np.zeros_like(targets)
    active = np.ones(rows.size, dtype=bool)
    local = np.arange(rows.size)
    out_rows, out_cols, out_vals = [], [], []
    for k in range(1, int(n_steps) + 1):
        idx = local[active]
        q = queries[idx]
        dist = np.einsum("ij,ij->i", q, q)[:, None] + sq_norms[None, :] - 2.0 * q @ X.T
        # The query's own vector is never its neighbour, however close q is.
        dist[np.arange(idx.size), rows[idx]] = np.inf
        picks = np.argmin(dist, axis=1)
        weight = lam / (1.0 + lam) ** k
        out_rows.append(rows[idx])
        out_cols.append(picks)
        out_vals.append(np.full(idx.size, weight))
        neighbours = X[picks]
        recon[idx] += weight * neighbours
        queries[idx] = q + lam * (q - neighbours)
        error = np.linalg.norm(targets[idx] - recon[idx], axis=1)
        active[idx[error <= eps]] = False
        if not active.any():
            break
    return np.concatenate(out_rows), np.concatenate(out_cols), np.concatenate(out_vals)


def inn_weights(
    X: np.ndarray,
    n_steps: int = 5,
    lam: float = 0.5,
    eps: float = 1e-5,
    *,
    as_sparse: bool = False,
) -> np.ndarray | sp.csr_array:
    """INN weights of every row of ``X`` over the other rows.

    Parameters
    ----------
    X : ndarray of shape (n, d)
        The vectors of one class, one per row.
    n_steps : int
        K, the maximum number of INN steps per vector.
    lam : float
        λ > 0; step k adds λ/(1+λ)^k to the picked neighbour's weight.
    eps : float
        A vector stops early once ‖y − Σ_j C[i, j] X_j‖ ≤ eps.
    as_sparse : bool
        Return a CSR array instead of a dense one (each row has at most
        ``n_steps`` non-zeros).

    Returns
    -------
    C : ndarray or csr_array of shape (n, n)
        C[i, j] is the accumulated weight of row j in row i's reconstruction;
        the diagonal is zero. A single vector gets C = 0.
    """
    X = _validate(X, n_steps, lam, eps)
    n = X.shape[0]
    if n < 2:
        C = sp.csr_array((n, n))
        return C if as_sparse else C.toarray()
    parts = [
        _block_weights(X, np.arange(start, min(start + _BLOCK_ROWS, n)), n_steps, lam, eps)
        for start in range(0, n, _BLOCK_ROWS)
    ]
    rows, cols, vals = (np.concatenate(p) for p in zip(*parts))
    # COO → CSR sums duplicate (row, col) entries: a neighbour picked twice accumulates.
    C = sp.csr_array((vals, (rows, cols)), shape=(n, n))
    return C if as_sparse else C.toarray()


def inn_laplacian(
    X: np.ndarray,
    n_steps: int = 5,
    lam: float = 0.5,
    eps: float = 1e-5,
    *,
    as_sparse: bool = False,
) -> np.ndarray | sp.csr_array:
    """Graph Laplacian of the symmetrised INN weights of the rows of ``X``.

    Parameters
    ----------
    X : ndarray of shape (n, d)
        The vectors of one class, one per row.
    n_steps, lam, eps : see :func:`inn_weights`.
    as_sparse : bool
        Return a CSR array instead of a dense one.

    Returns
    -------
    L : ndarray or csr_array of shape (n, n)
        L = diag(C̄·1) − C̄ with C̄ = (C + Cᵀ)/2: symmetric, positive
        semi-definite, rows summing to zero.
    """
    C = inn_weights(X, n_steps, lam, eps, as_sparse=True)
    C_bar = (C + C.T) * 0.5
    degree = np.asarray(C_bar.sum(axis=1)).ravel()
    L = (sp.diags_array(degree) - C_bar).tocsr()
    return L if as_sparse else L.toarray()
