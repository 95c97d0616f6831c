"""Baseline classifiers of the paper's Tables IV/V (DESIGN §8): nearest neighbours, SVMs, DTW.

Vector baselines work on BoW / TA-BoW vectors.  :class:`DTWNearestNeighbor`
works on per-frame feature sequences; its DTW is an anti-diagonal sweep over a
block of many (query, reference) pairs at once, so the Python loop runs once
per diagonal of a block instead of once per cell of every pair.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.distance import cdist
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.neighbors import KNeighborsClassifier
from sklearn.svm import SVC, LinearSVC
from sklearn.utils.validation import check_array, check_is_fitted, check_X_y

# Elements of the (rows, m, D) temporary in the histogram-intersection kernel.
_HIK_CHUNK = 1 << 22


def one_nn_euclidean() -> KNeighborsClassifier:
    """1-NN with Euclidean distance."""
    return KNeighborsClassifier(n_neighbors=1)


def one_nn_cosine() -> KNeighborsClassifier:
    """1-NN with cosine distance."""
    return KNeighborsClassifier(n_neighbors=1, metric="cosine", algorithm="brute")


def linear_svm(C: float = 1.0) -> LinearSVC:
    """Linear SVM (one-vs-rest)."""
    return LinearSVC(C=C, max_iter=20000)


def histogram_intersection_kernel(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """K[a, b] = Σ_k min(X[a, k], Y[b, k]); X (n, D), Y (m, D) → (n, m)."""
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    out = np.empty((len(X), len(Y)))
    rows = max(1, _HIK_CHUNK // max(1, Y.size))
    for start in range(0, len(X), rows):
        out[start:start + rows] = np.minimum(X[start:start + rows, None, :], Y[None]).sum(axis=2)
    return out


class HistogramIntersectionSVC(ClassifierMixin, BaseEstimator):
    """SVM with the histogram-intersection kernel on non-negative histograms.

    Parameters
    ----------
    C : float
        Soft-margin penalty.

    Attributes
    ----------
    svc_ : sklearn.svm.SVC
        Fitted on the precomputed training kernel.
    X_fit_ : ndarray, shape (n, D)
    classes_ : ndarray
    """

    def __init__(self, C: float = 1.0):
        self.C = C

    def fit(self, X: np.ndarray, y: np.ndarray):
        X, y = check_X_y(X, y, dtype=np.float64)
        if (X < 0).any():
            raise ValueError("Negative values in data passed to HistogramIntersectionSVC: it needs non-negative "
                             "histograms (the kernel is PSD only then)")
        self.X_fit_, self.n_features_in_ = X, X.shape[1]
        self.svc_ = SVC(C=self.C, kernel="precomputed").fit(histogram_intersection_kernel(X, X), y)
        self.classes_ = self.svc_.classes_
        return self

    def _kernel(self, X: np.ndarray) -> np.ndarray:
        check_is_fitted(self, "svc_")
        X = check_array(X, dtype=np.float64)
        if X.shape[1] != self.X_fit_.shape[1]:
            raise ValueError(f"X has {X.shape[1]} features, but HistogramIntersectionSVC is expecting "
                             f"{self.X_fit_.shape[1]} features as input")
        return histogram_intersection_kernel(X, self.X_fit_)

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.positive_only = True  # histograms: fit refuses negative entries
        return tags

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        K = self._kernel(X)  # first: an unfitted model raises NotFittedError there, not an AttributeError
        return self.svc_.decision_function(K)

    def predict(self, X: np.ndarray) -> np.ndarray:
        K = self._kernel(X)
        return self.svc_.predict(K)


def vector_baselines() -> dict[str, BaseEstimator]:
    """The vector classifiers of the paper's tables, by report name."""
    return {
        "1nn-euclidean": one_nn_euclidean(),
        "1nn-cosine": one_nn_cosine(),
        "linear-svm": linear_svm(),
        "hik-svm": HistogramIntersectionSVC(),
    }


def derivative_estimate(sequence: np.ndarray) -> np.ndarray:
    """Keogh & Pazzani's derivative: ((q_i − q_{i−1}) + (q_{i+1} − q_{i−1}) / 2) / 2, ends copied inwards.

    Parameters
    ----------
    sequence : ndarray, shape (T, d), T >= 3

    Returns
    -------
    ndarray, shape (T, d)
    """
    q = np.asarray(sequence, dtype=np.float64)
    if len(q) < 3:
        raise ValueError(f"derivative DTW needs sequences of at least 3 frames, got {len(q)}")
    out = np.empty_like(q)
    out[1:-1] = ((q[1:-1] - q[:-2]) + (q[2:] - q[:-2]) / 2) / 2
    out[0], out[-1] = out[1], out[-2]
    return out


def _pad(seqs: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Zero-padded (n, T_max, d) stack and the lengths (n,)."""
    lengths = np.array([len(s) for s in seqs])
    out = np.zeros((len(seqs), lengths.max(), seqs[0].shape[1]))
    for k, s in enumerate(seqs):
        out[k, :len(s)] = s
    return out, lengths


def _block_costs(queries: np.ndarray, references: np.ndarray) -> np.ndarray:
    """Euclidean frame distances of every (query, reference) pair: (a·b, Tq, Tr)."""
    a, tq, d = queries.shape
    b, tr, _ = references.shape
    flat = cdist(queries.reshape(-1, d), references.reshape(-1, d))
    return flat.reshape(a, tq, b, tr).transpose(0, 2, 1, 3).reshape(a * b, tq, tr)


def _band(cost: np.ndarray, nq: np.ndarray, nr: np.ndarray, window: int) -> None:
    """Set cells farther than ``window`` frames from each pair's length-scaled diagonal to inf, in place."""
    slope = (nr - 1) / np.maximum(nq - 1, 1)
    i = np.arange(cost.shape[1])[None, :, None]
    j = np.arange(cost.shape[2])[None, None, :]
    cost[np.abs(j - i * slope[:, None, None]) > window] = np.inf


def _sweep(cost: np.ndarray, nq: np.ndarray, nr: np.ndarray) -> np.ndarray:
    """DTW totals of padded pairs: anti-diagonal s holds cells i + j = s, stored at index i + 1."""
    n_pairs, tq, tr = cost.shape
    end_i, end_s = nq - 1, nq + nr - 2
    ends = np.argsort(end_s, kind="stable")
    bounds = np.searchsorted(end_s[ends], np.arange(tq + tr))
    total = np.empty(n_pairs)
    prev2 = np.full((n_pairs, tq + 1), np.inf)
    prev1 = prev2.copy()
    prev1[:, 1] = cost[:, 0, 0]
    for s in range(tq + tr - 1):
        if s > 0:
            lo, hi = max(0, s - tr + 1), min(s, tq - 1) + 1
            ii = np.arange(lo, hi)
            cur = np.full((n_pairs, tq + 1), np.inf)
            best = np.minimum(np.minimum(prev2[:, lo:hi], prev1[:, lo:hi]), prev1[:, lo + 1:hi + 1])
            cur[:, lo + 1:hi + 1] = cost[:, ii, s - ii] + best
            prev2, prev1 = prev1, cur
        done = ends[bounds[s]:bounds[s + 1]]
        total[done] = prev1[done, end_i[done] + 1]
    return total


def dtw_distances(
    queries: Sequence[np.ndarray],
    references: Sequence[np.ndarray],
    window: int | None = None,
    block: tuple[int, int] = (8, 32),
) -> np.ndarray:
    """DTW distance (sum of Euclidean frame distances on the best warping path) of every pair.

    Parameters
    ----------
    queries : sequence of ndarray, each (T_a, d)
    references : sequence of ndarray, each (T_b, d)
    window : int or None
        Sakoe-Chiba band half-width in frames around each pair's length-scaled
        diagonal; None allows any warping.  Pairs the band disconnects get inf.
    block : (int, int)
        Queries × references swept together; both are taken in length order so
        a block pads little.

    Returns
    -------
    ndarray, shape (n_queries, n_references)
    """
    if window is not None and window < 1:
        raise ValueError(f"window must be >= 1 frame or None, got {window}")
    q_order = np.argsort([len(s) for s in queries], kind="stable")
    r_order = np.argsort([len(s) for s in references], kind="stable")
    out = np.empty((len(queries), len(references)))
    for qs in np.array_split(q_order, max(1, -(-len(queries) // block[0]))):
        q_pad, nq = _pad([queries[k] for k in qs])
        for rs in np.array_split(r_order, max(1, -(-len(references) // block[1]))):
            r_pad, nr = _pad([references[k] for k in rs])
            cost = _block_costs(q_pad, r_pad)
            pair_q, pair_r = np.repeat(nq, len(rs)), np.tile(nr, len(qs))
            if window is not None:
                _band(cost, pair_q, pair_r, window)
            out[np.ix_(qs, rs)] = _sweep(cost, pair_q, pair_r).reshape(len(qs), len(rs))
    return out


def _check_sequences(X: Sequence[np.ndarray], what: str, n_features: int | None = None) -> list[np.ndarray]:
    seqs = [np.asarray(s, dtype=np.float64) for s in X]
    if not seqs:
        raise ValueError(f"{what}: no sequences")
    d = seqs[0].shape[-1] if n_features is None else n_features
    for k, s in enumerate(seqs):
        if s.ndim != 2 or s.shape[1] != d or len(s) == 0:
            raise ValueError(f"{what}: sequence {k} has shape {s.shape}, expected (T > 0, {d})")
        if not np.isfinite(s).all():
            raise ValueError(f"{what}: sequence {k} has NaN or inf")
    return seqs


class DTWNearestNeighbor(ClassifierMixin, BaseEstimator):
    """1-NN classifier of frame-feature sequences under (derivative) DTW.

    Parameters
    ----------
    derivative : bool
        Compare Keogh & Pazzani derivative estimates instead of the features (DDTW).
    window : int or None
        Sakoe-Chiba band half-width in (downsampled) frames; None = unconstrained.
    downsample : int
        Keep every ``downsample``-th frame (e.g. 4 turns 120 fps into 30 fps).

    Attributes
    ----------
    sequences_ : list of ndarray
        Prepared (downsampled, differentiated) training sequences.
    labels_ : ndarray, shape (n,)
    classes_ : ndarray
    """

    def __init__(self, derivative: bool = False, window: int | None = None, downsample: int = 1):
        self.derivative = derivative
        self.window = window
        self.downsample = downsample

    def _prepare(self, X: Sequence[np.ndarray], what: str, n_features: int | None = None) -> list[np.ndarray]:
        if self.downsample < 1:
            raise ValueError(f"downsample must be >= 1, got {self.downsample}")
        seqs = [s[::self.downsample] for s in _check_sequences(X, what, n_features)]
        return [derivative_estimate(s) for s in seqs] if self.derivative else seqs

    def fit(self, X: Sequence[np.ndarray], y: np.ndarray):
        """Store the training sequences (list of (T_i, d)) and their labels (n,)."""
        y = np.asarray(y)
        if len(y) != len(X):
            raise ValueError(f"{len(X)} sequences but {len(y)} labels")
        self.sequences_ = self._prepare(X, "DTWNearestNeighbor.fit")
        self.labels_ = y
        self.classes_ = np.unique(y)
        return self

    def distances(self, X: Sequence[np.ndarray]) -> np.ndarray:
        """DTW distances of each query to each training sequence, (n_queries, n_train)."""
        check_is_fitted(self, "sequences_")
        queries = self._prepare(X, "DTWNearestNeighbor.predict", self.sequences_[0].shape[1])
        return dtw_distances(queries, self.sequences_, self.window)

    def predict(self, X: Sequence[np.ndarray]) -> np.ndarray:
        """Label of the DTW-nearest training sequence of each query, (n_queries,)."""
        distances = self.distances(X)  # first: an unfitted model raises NotFittedError there
        return self.labels_[np.argmin(distances, axis=1)]
