"""Codebook of frame features: k-means centres, nearest-centre codewords (DESIGN §4.5)."""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.cluster import KMeans, MiniBatchKMeans
from sklearn.utils.validation import check_array, check_is_fitted


class Codebook(BaseEstimator):
    """k-means codebook.

    Parameters
    ----------
    n_words : int
        Number of codewords w.
    random_state : int or None
    n_init : int
        k-means restarts.
    minibatch_above : int
        Use MiniBatchKMeans when fitting on more rows than this.

    Attributes
    ----------
    cluster_centers_ : ndarray, shape (n_words, d)
    inertia_ : float
    """

    def __init__(self, n_words: int = 50, random_state: int | None = 0, n_init: int = 4, minibatch_above: int = 50000):
        self.n_words = n_words
        self.random_state = random_state
        self.n_init = n_init
        self.minibatch_above = minibatch_above

    def fit(self, X: np.ndarray, y=None):
        """Cluster rows ``(n, d)`` into ``n_words`` centres."""
        X = check_array(X, dtype=np.float64)
        if not 1 <= self.n_words <= len(X):
            raise ValueError(f"n_words must be in [1, {len(X)}] (n_samples = {len(X)}), got {self.n_words}")
        if len(X) > self.minibatch_above:
            km = MiniBatchKMeans(self.n_words, n_init=self.n_init, random_state=self.random_state, batch_size=4096)
        else:
            km = KMeans(self.n_words, n_init=self.n_init, random_state=self.random_state)
        km.fit(X)
        self.inertia_ = float(km.inertia_)
        return self._set_centers(km.cluster_centers_)

    @classmethod
    def from_centers(cls, centers: np.ndarray, **params) -> "Codebook":
        """A fitted codebook from saved centres (w, d)."""
        centers = check_array(centers, dtype=np.float64)
        return cls(n_words=len(centers), **params)._set_centers(centers)

    def _set_centers(self, centers: np.ndarray) -> "Codebook":
        self.cluster_centers_, self.n_features_in_ = centers, centers.shape[1]
        self._half_sq_norms = 0.5 * np.einsum("kd,kd->k", self.cluster_centers_, self.cluster_centers_)
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Nearest-centre codeword of each row ``(n, d)``, shape (n,), int64."""
        check_is_fitted(self, "cluster_centers_")
        X = check_array(X, dtype=np.float64)
        if X.shape[1] != self.cluster_centers_.shape[1]:
            raise ValueError(f"X has {X.shape[1]} features, but Codebook is expecting "
                             f"{self.cluster_centers_.shape[1]} features as input")
        # argmin ‖x − c‖² = argmin (½‖c‖² − x·c): one matrix product, no (n, w, d) tensor.
        return np.argmin(self._half_sq_norms - X @ self.cluster_centers_.T, axis=1).astype(np.int64)
