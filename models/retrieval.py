"""Chi-square retrieval over TA-BoW vectors (DESIGN §4.10, paper eq. 27) and retrieval metrics."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numba import njit

# Bound of the per-library cache of class combinations' rows (queries name any classes they like).
MAX_CACHED_CLASS_SETS = 4096


@njit(cache=True, nogil=True)
def _chi2_rows(h, H, rows, out):
    """χ² of ``h`` to the listed rows of ``H``: a live decision's retrieval, without copying the rows."""
    for k in range(rows.shape[0]):
        total = 0.0
        g = H[rows[k]]
        for d in range(h.shape[0]):
            s = h[d] + g[d]
            if s != 0.0:
                diff = h[d] - g[d]
                total += diff * diff / s
        out[k] = 0.5 * total


def chi2_distances(h: np.ndarray, H: np.ndarray) -> np.ndarray:
    """χ² distance of one histogram to many: ½ Σ (h − g)² / (h + g), with 0/0 counted as 0.

    Parameters
    ----------
    h : ndarray, shape (D,)
    H : ndarray, shape (n, D)

    Returns
    -------
    ndarray, shape (n,)
    """
    h = np.asarray(h, dtype=np.float64)
    H = np.atleast_2d(np.asarray(H, dtype=np.float64))
    if h.ndim != 1 or H.shape[1] != h.shape[0]:
        raise ValueError(f"chi2_distances: h has shape {h.shape}, H has shape {H.shape}; need (D,) and (n, D)")
    total = h + H
    diff = h - H
    terms = np.divide(diff * diff, total, out=np.zeros_like(total), where=total != 0)
    return 0.5 * terms.sum(axis=1)


@dataclass(frozen=True)
class Neighbor:
    """One retrieved library clip."""

    clip: str
    label: str
    chi2: float


@dataclass
class Library:
    """Encoded library clips.

    Attributes
    ----------
    vectors : ndarray, shape (n, D)
    clip_ids : ndarray, shape (n,), str
    labels : ndarray, shape (n,), str
    """

    vectors: np.ndarray
    clip_ids: np.ndarray
    labels: np.ndarray

    def __post_init__(self) -> None:
        self.vectors = np.atleast_2d(np.asarray(self.vectors, dtype=np.float64))
        self.clip_ids = np.asarray(self.clip_ids, dtype=str)
        self.labels = np.asarray(self.labels, dtype=str)
        n = len(self.vectors)
        if self.clip_ids.shape != (n,) or self.labels.shape != (n,):
            raise ValueError(f"Library: {n} vectors but clip_ids {self.clip_ids.shape} and labels {self.labels.shape}")
        self.vectors = np.ascontiguousarray(self.vectors)
        self._rows_of = {str(label): np.flatnonzero(self.labels == label) for label in np.unique(self.labels)}
        # Rows of each class combination asked for so far: a live stream asks for the same few again
        # and again, ten times a second.
        self._candidates: dict[tuple[str, ...], np.ndarray] = {}
        self._clip_id_list, self._label_list = self.clip_ids.tolist(), self.labels.tolist()

    def __len__(self) -> int:
        return len(self.vectors)

    def query(self, h: np.ndarray, classes: Iterable[str] | None = None, k: int = 10) -> list[Neighbor]:
        """The ``k`` nearest library clips by χ², restricted to ``classes`` when given, nearest first."""
        h = np.ascontiguousarray(h, dtype=np.float64)
        if h.shape != self.vectors.shape[1:]:
            raise ValueError(f"query has shape {h.shape}, library vectors {self.vectors.shape[1:]}")
        candidates = np.arange(len(self)) if classes is None else self._rows_of_classes(tuple(map(str, classes)))
        dist = np.empty(len(candidates))
        _chi2_rows(h, self.vectors, candidates, dist)
        top = np.argsort(dist, kind="stable")[:k]
        return [Neighbor(self._clip_id_list[j], self._label_list[j], float(d))
                for j, d in zip(candidates[top].tolist(), dist[top].tolist())]

    def _rows_of_classes(self, classes: tuple[str, ...]) -> np.ndarray:
        rows = self._candidates.get(classes)
        if rows is None:
            empty = np.zeros(0, dtype=np.intp)
            rows = np.sort(np.concatenate([empty, *(self._rows_of.get(c, empty) for c in dict.fromkeys(classes))]))
            if len(self._candidates) < MAX_CACHED_CLASS_SETS:
                self._candidates[classes] = rows
        return rows


def average_precision(relevant_sorted: np.ndarray) -> float:
    """Mean of the precision at each relevant rank of one ranking (0 when nothing is relevant).

    Parameters
    ----------
    relevant_sorted : ndarray, shape (n,), bool
        Relevance of the ranked items, best first.
    """
    rel = np.asarray(relevant_sorted, dtype=bool)
    hits = np.flatnonzero(rel)
    if hits.size == 0:
        return 0.0
    return float(np.mean(np.arange(1, hits.size + 1) / (hits + 1)))


def _relevance(queries: np.ndarray, labels: np.ndarray, library: Library) -> np.ndarray:
    """(q, n) bool: library items ranked by χ² for each query, True where the label matches."""
    queries = np.atleast_2d(np.asarray(queries, dtype=np.float64))
    labels = np.asarray(labels, dtype=str)
    if len(labels) != len(queries):
        raise ValueError(f"{len(queries)} query vectors but {len(labels)} labels")
    order = np.stack([np.argsort(chi2_distances(q, library.vectors), kind="stable") for q in queries])
    return library.labels[order] == labels[:, None]


def mean_average_precision(queries: np.ndarray, labels: np.ndarray, library: Library) -> float:
    """Mean over queries (q, D) with labels (q,) of the average precision of the full χ² ranking of ``library``."""
    return float(np.mean([average_precision(r) for r in _relevance(queries, labels, library)]))


def precision_at_k(queries: np.ndarray, labels: np.ndarray, library: Library, k: int = 10) -> float:
    """Mean share of same-label clips among each query's ``k`` nearest library clips."""
    if not 1 <= k <= len(library):
        raise ValueError(f"k must be in [1, {len(library)}], got {k}")
    return float(_relevance(queries, labels, library)[:, :k].mean())


def precision_recall_curve(
    queries: np.ndarray, labels: np.ndarray, library: Library, recall_levels: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Interpolated precision averaged over queries at fixed recall levels.

    Interpolated precision at recall r is the best precision at any rank whose recall is ≥ r.
    Queries without a relevant library clip are skipped.

    Returns
    -------
    recall : ndarray, shape (r,)
        ``recall_levels``, default 0, 0.1, …, 1.
    precision : ndarray, shape (r,)
    """
    recall = np.linspace(0, 1, 11) if recall_levels is None else np.asarray(recall_levels, dtype=np.float64)
    rel = _relevance(queries, labels, library)
    rel = rel[rel.any(axis=1)]
    if len(rel) == 0:
        raise ValueError("precision_recall_curve: no query has a relevant library clip")
    hits = np.cumsum(rel, axis=1)
    precision = hits / np.arange(1, rel.shape[1] + 1)
    recall_at = hits / hits[:, -1:]
    # Best precision at recall ≥ r: a suffix maximum along the ranking, read at the first rank reaching r.
    best_after = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
    first = np.stack([np.searchsorted(r, recall - 1e-12) for r in recall_at])
    return recall, np.take_along_axis(best_after, np.minimum(first, rel.shape[1] - 1), axis=1).mean(axis=0)
