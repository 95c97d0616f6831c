"""Locality Preserving Projection (He & Niyogi, NIPS 2004), DESIGN §4.4.

PCA first (keeping a share of the variance), then a k-nearest-neighbour graph
with heat-kernel weights, and the generalized eigenproblem
``Xᵀ L X a = λ Xᵀ D X a`` whose smallest eigenvectors span the projection.
The kernel width defaults to the mean squared neighbour distance so that it
follows the data's scale (the paper's absolute t = 3.7 does not transfer).
"""

from __future__ import annotations

import logging
from numbers import Integral

import numpy as np
import scipy.linalg
import scipy.sparse
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.neighbors import NearestNeighbors
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_array, check_is_fitted

log = logging.getLogger(__name__)

# Relative ridge on Xᵀ D X: keeps the right-hand matrix positive definite when PCA leaves near-null directions.
_RIDGE = 1e-8


def stratified_subsample(
    n: int, max_samples: int, groups: np.ndarray | None, random_state: np.random.RandomState
) -> np.ndarray:
    """Sorted indices of at most ``max_samples`` of ``n`` rows, each group keeping its share (at least one row)."""
    if n <= max_samples:
        return np.arange(n)
    if groups is None:
        return np.sort(random_state.choice(n, size=max_samples, replace=False))
    _, group = np.unique(np.asarray(groups), return_inverse=True)
    sizes = np.bincount(group)
    quota = np.maximum(1, np.floor(sizes * (max_samples / n))).astype(int)
    perm = random_state.permutation(n)
    perm = perm[np.argsort(group[perm], kind="stable")]
    rank = np.arange(n) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    return np.sort(perm[rank < quota[group[perm]]])


def _pca_basis(x: np.ndarray, energy: float, at_least: int) -> tuple[np.ndarray, float]:
    """Principal axes (m, p) keeping ``energy`` of the variance and at least ``at_least`` axes, and the energy kept."""
    _, singular, vt = np.linalg.svd(x, full_matrices=False)
    variance = singular**2
    share = np.cumsum(variance) / variance.sum()
    p = max(int(np.searchsorted(share, energy - 1e-12) + 1), min(at_least, len(share)))
    return vt[:p].T, float(share[p - 1])


class LocalityPreservingProjection(TransformerMixin, BaseEstimator):
    """Linear projection preserving the k-NN neighbourhoods of training frames.

    Parameters
    ----------
    n_components : int or None
        Output dimension d; None keeps every PCA dimension.
    n_neighbors : int
        k of the neighbour graph.
    pca_energy : float in (0, 1]
        Share of variance the PCA step keeps; it keeps at least ``n_components`` axes
        even when fewer already hold that share, so the output has the asked dimension.
    kernel_width : float or None
        Heat-kernel t in ``exp(-‖x_i − x_j‖² / t)``; None sets it to the mean squared neighbour distance.
    max_samples : int
        At most this many rows are used by ``fit``.
    random_state : int or None

    Attributes
    ----------
    mean_ : ndarray, shape (m,)
    components_ : ndarray, shape (m, d)
        ``transform(X) = (X - mean_) @ components_``.
    eigenvalues_ : ndarray, shape (d,)
        Generalized eigenvalues, ascending (smaller = more local).
    n_pca_components_ : int
    pca_energy_kept_ : float
    kernel_width_ : float
    n_fit_samples_ : int
    """

    def __init__(
        self,
        n_components: int | None = None,
        n_neighbors: int = 30,
        pca_energy: float = 0.99,
        kernel_width: float | None = None,
        max_samples: int = 6000,
        random_state: int | None = 0,
    ):
        self.n_components = n_components
        self.n_neighbors = n_neighbors
        self.pca_energy = pca_energy
        self.kernel_width = kernel_width
        self.max_samples = max_samples
        self.random_state = random_state

    def _validate(self, n: int) -> None:
        if self.n_components is not None and (not isinstance(self.n_components, Integral) or self.n_components < 1):
            raise ValueError(f"n_components must be None or a positive integer, got {self.n_components!r}")
        if not 0 < self.pca_energy <= 1:
            raise ValueError(f"pca_energy must be in (0, 1], got {self.pca_energy}")
        if self.n_neighbors < 1:
            raise ValueError(f"n_neighbors must be >= 1, got {self.n_neighbors}")
        if n <= self.n_neighbors:
            raise ValueError(f"LPP needs more than n_neighbors={self.n_neighbors} samples, got n_samples = {n}")
        if self.kernel_width is not None and not self.kernel_width > 0:
            raise ValueError(f"kernel_width must be positive, got {self.kernel_width}")

    def _weights(self, z: np.ndarray) -> tuple[scipy.sparse.csr_matrix, float]:
        """Symmetric heat-kernel k-NN weight matrix (n, n) and the kernel width used."""
        n = len(z)
        distances, neighbors = NearestNeighbors(n_neighbors=self.n_neighbors + 1).fit(z).kneighbors(z)
        # Column 0 is normally the point itself; duplicates may swap it, so drop self-pairs by index.
        rows = np.repeat(np.arange(n), self.n_neighbors + 1)
        cols, sq = neighbors.ravel(), distances.ravel() ** 2
        keep = rows != cols
        rows, cols, sq = rows[keep], cols[keep], sq[keep]
        width = float(self.kernel_width) if self.kernel_width is not None else float(sq.mean())
        width = width if width > 0 else 1.0
        w = scipy.sparse.csr_matrix((np.exp(-sq / width), (rows, cols)), shape=(n, n))
        return w.maximum(w.T).tocsr(), width

    def fit(self, X: np.ndarray, y: np.ndarray | None = None):
        """Learn the projection from the rows of ``X`` (n, m).

        ``y`` (n,), clip or class ids (inside a Pipeline the target), stratifies the subsample.
        """
        X = check_array(X, dtype=np.float64)
        groups = None if y is None else np.asarray(y)
        if groups is not None and len(groups) != len(X):
            raise ValueError(f"y has {len(groups)} entries for {len(X)} samples")
        self._validate(len(X))
        rng = check_random_state(self.random_state)
        idx = stratified_subsample(len(X), self.max_samples, groups, rng)
        x = X[idx]
        self.mean_ = x.mean(axis=0)
        x = x - self.mean_
        basis, self.pca_energy_kept_ = _pca_basis(x, self.pca_energy, self.n_components or 0)
        z = x @ basis
        weights, self.kernel_width_ = self._weights(z)
        degree = np.asarray(weights.sum(axis=1)).ravel()
        laplacian = scipy.sparse.diags(degree) - weights
        lhs = z.T @ (laplacian @ z)
        rhs = z.T @ (degree[:, None] * z)
        rhs += _RIDGE * np.trace(rhs) / len(rhs) * np.eye(len(rhs))
        d = basis.shape[1] if self.n_components is None else min(self.n_components, basis.shape[1])
        if self.n_components is not None and self.n_components > basis.shape[1]:
            log.warning("LPP: n_components=%d exceeds the data's %d dimensions; using %d",
                        self.n_components, basis.shape[1], d)
        values, vectors = scipy.linalg.eigh(lhs, rhs, subset_by_index=[0, d - 1])
        # Fix each eigenvector's sign (largest entry positive) so refits give identical projections.
        vectors *= np.sign(vectors[np.abs(vectors).argmax(axis=0), np.arange(d)])
        self.components_ = basis @ vectors
        self.n_features_in_ = X.shape[1]
        self.eigenvalues_ = values
        self.n_pca_components_ = basis.shape[1]
        self.n_fit_samples_ = len(idx)
        log.info("LPP: %d samples, PCA %d dims (%.3f energy), t=%.4g, d=%d",
                 len(idx), basis.shape[1], self.pca_energy_kept_, self.kernel_width_, d)
        return self

    @classmethod
    def from_projection(cls, mean: np.ndarray, components: np.ndarray, **params) -> "LocalityPreservingProjection":
        """A fitted projection from saved ``mean`` (m,) and ``components`` (m, d)."""
        mean = np.asarray(mean, dtype=np.float64)
        components = np.asarray(components, dtype=np.float64)
        if mean.ndim != 1 or components.ndim != 2 or components.shape[0] != mean.shape[0]:
            raise ValueError(f"LPP mean {mean.shape} and components {components.shape} do not fit together")
        lpp = cls(**params)
        lpp.mean_, lpp.components_, lpp.n_features_in_ = mean, components, len(mean)
        return lpp

    def transform(self, X: np.ndarray) -> np.ndarray:
        """Project rows ``(n, m)`` to ``(n, d)``."""
        check_is_fitted(self, "components_")
        X = check_array(X, dtype=np.float64)
        if X.shape[1] != len(self.mean_):
            raise ValueError(f"X has {X.shape[1]} features, but LocalityPreservingProjection is expecting "
                             f"{len(self.mean_)} features as input")
        return (X - self.mean_) @ self.components_
