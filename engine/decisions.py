"""Null rejection and decision smoothing: pure functions and small state machines.

"No known action" is a real answer: a window whose sparse code does not
commit to one class is rejected against a threshold calibrated on held-out
scores.  Accepted labels then pass a hysteresis so the label a user sees does
not flicker between decisions, and label changes become ``start``/``end``
segment events.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tabow.models.classifier import SparseCodeClassifier

EVENT_START = "start"
EVENT_END = "end"


def rejection_score(E: np.ndarray, V: np.ndarray, atom_classes: np.ndarray) -> np.ndarray:
    """How clearly each query belongs to one known class; higher is more known.

    The score is the product of two indices in [0, 1]:

    - the residual margin ``1 - e_best / e_second`` over the class residuals
      (0 when the two best classes explain the query equally well);
    - the sparsity concentration index of the code (Wright et al., 2009),
      ``(C * max_i ||v_i||_1 / ||v||_1 - 1) / (C - 1)`` where ``v_i`` are the
      coefficients on class i's atoms (0 for a code spread evenly over the
      classes, 1 for a code on one class only).

    A query of an action the dictionary never saw tends to spread its code
    and to be explained about equally badly by several classes, so both
    factors fall; the product is low when either does.

    Parameters
    ----------
    E : ndarray, shape (n, C)
        Class residuals e_i (smaller = better), as from ``SparseCodeClassifier.residuals``.
    V : ndarray, shape (n, K)
        Sparse codes over the whole dictionary.
    atom_classes : ndarray of int, shape (K,)
        Class index in ``[0, C)`` of each dictionary atom.

    Returns
    -------
    ndarray, shape (n,), float64, values in [0, 1]
    """
    E = np.atleast_2d(np.asarray(E, dtype=np.float64))
    V = np.atleast_2d(np.asarray(V, dtype=np.float64))
    atom_classes = np.asarray(atom_classes, dtype=np.intp)
    n, n_classes = E.shape
    if V.shape[0] != n or V.shape[1] != atom_classes.shape[0]:
        raise ValueError(f"V has shape {V.shape}; expected ({n}, {atom_classes.shape[0]}) to match E and atom_classes")
    if atom_classes.size and (atom_classes.min() < 0 or atom_classes.max() >= n_classes):
        raise ValueError(f"atom_classes must lie in [0, {n_classes})")
    if n_classes == 1:
        return np.ones(n)
    margin = SparseCodeClassifier.confidence_from_residuals(E)
    return margin * concentration_index(V, atom_classes, n_classes)


def concentration_index(V: np.ndarray, atom_classes: np.ndarray, n_classes: int) -> np.ndarray:
    """Sparsity concentration index per row of V (n, K); 0 for an all-zero code."""
    mass = np.zeros((V.shape[0], n_classes))
    np.add.at(mass.T, atom_classes, np.abs(V).T)
    total = mass.sum(axis=1)
    top = mass.max(axis=1)
    share = np.divide(top, total, out=np.zeros_like(top), where=total > 0)
    sci = (n_classes * share - 1.0) / (n_classes - 1.0)
    return np.where(total > 0, np.clip(sci, 0.0, 1.0), 0.0)


def calibrate_null_threshold(
    scores_known: np.ndarray,
    scores_unknown: np.ndarray | None = None,
    target_false_reject: float = 0.05,
) -> float:
    """A threshold on :func:`rejection_score`: accept a decision iff ``score >= threshold``.

    Parameters
    ----------
    scores_known : ndarray, shape (n,)
        Scores of held-out queries of known classes.
    scores_unknown : ndarray, shape (m,), optional
        Scores of queries of actions outside the training classes.
    target_false_reject : float in [0, 1)
        Largest fraction of known queries that may be rejected.

    Returns
    -------
    float
        Without unknowns, the ``target_false_reject`` quantile of the known
        scores.  With unknowns, among thresholds that keep the false-reject
        rate within the target, the one with the lowest balanced error
        (mean of false-reject and false-accept rates), placed midway between
        neighbouring scores so it does not sit on a training sample.
    """
    known = _finite_scores(scores_known, "scores_known")
    if not 0.0 <= target_false_reject < 1.0:
        raise ValueError(f"target_false_reject must be in [0, 1), got {target_false_reject}")
    # The largest threshold rejecting at most the target share of known scores.
    n_allowed = int(np.floor(target_false_reject * known.size))
    ceiling = float(np.sort(known)[n_allowed])
    if scores_unknown is None:
        return ceiling
    unknown = _finite_scores(scores_unknown, "scores_unknown")
    values = np.unique(np.concatenate([known, unknown]))
    values = values[values <= ceiling]
    candidates = np.concatenate([[values[0]], (values[1:] + values[:-1]) / 2, [ceiling]])
    false_reject = (known[None, :] < candidates[:, None]).mean(axis=1)
    false_accept = (unknown[None, :] >= candidates[:, None]).mean(axis=1)
    balanced = (false_reject + false_accept) / 2
    return float(candidates[np.argmin(balanced)])


def _finite_scores(scores: np.ndarray, name: str) -> np.ndarray:
    scores = np.asarray(scores, dtype=np.float64).ravel()
    if scores.size == 0:
        raise ValueError(f"{name} is empty")
    if not np.all(np.isfinite(scores)):
        raise ValueError(f"{name} contains NaN or inf")
    return scores


@dataclass(frozen=True)
class SegmentEvent:
    """An action segment beginning (``kind="start"``) or ending (``"end"``)."""

    kind: str
    label: str


@dataclass(frozen=True)
class Smoothed:
    """The smoothed label after one decision and the events that decision caused."""

    label: str | None
    events: tuple[SegmentEvent, ...] = ()


class HysteresisSmoother:
    """Adopt a label after ``enter`` consistent decisions, drop it after ``exit`` dissenting ones.

    Parameters
    ----------
    enter : int
        Consecutive decisions for the same label needed to adopt it.
    exit : int
        Consecutive decisions disagreeing with the current label (another
        label or none) needed to drop it.
    min_confidence : float
        Decisions with a lower confidence count as "no action".
    """

    def __init__(self, enter: int = 2, exit: int = 3, min_confidence: float = 0.0) -> None:
        if enter < 1 or exit < 1:
            raise ValueError(f"enter and exit must be >= 1, got enter={enter}, exit={exit}")
        self.enter = int(enter)
        self.exit = int(exit)
        self.min_confidence = float(min_confidence)
        self._clear()

    @property
    def label(self) -> str | None:
        """The currently adopted label (None: no action)."""
        return self._label

    def reset(self) -> tuple[SegmentEvent, ...]:
        """Forget all state; returns the ``end`` event of a segment still open."""
        events = () if self._label is None else (SegmentEvent(EVENT_END, self._label),)
        self._clear()
        return events

    def _clear(self) -> None:
        self._label: str | None = None
        self._candidate: str | None = None
        self._candidate_count = 0
        self._dissent = 0

    def update(self, label: str | None, confidence: float = 1.0) -> Smoothed:
        """Feed one raw decision; returns the smoothed label and any segment events."""
        raw = label if label is not None and confidence >= self.min_confidence else None
        if raw == self._label:
            self._dissent = 0
            self._candidate, self._candidate_count = None, 0
            return Smoothed(self._label)
        self._dissent += 1
        if raw == self._candidate:
            self._candidate_count += 1
        else:
            self._candidate, self._candidate_count = raw, 1
        events: list[SegmentEvent] = []
        if raw is not None and self._candidate_count >= self.enter:
            if self._label is not None:
                events.append(SegmentEvent(EVENT_END, self._label))
            events.append(SegmentEvent(EVENT_START, raw))
            self._label = raw
            self._candidate, self._candidate_count = None, 0
        elif self._label is not None and self._dissent >= self.exit:
            # A label streak still under way is kept: it may yet reach ``enter``.
            events.append(SegmentEvent(EVENT_END, self._label))
            self._label = None
        else:
            return Smoothed(self._label)
        self._dissent = 0
        return Smoothed(self._label, tuple(events))
