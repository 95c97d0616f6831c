"""Null rejection and decision smoothing: pure functions and small state machines.

"No known action" is a real answer: a window whose sparse code does not
commit to one class is rejected against a threshold calibrated on held-out
scores.  Accepted labels then pass a hysteresis so the label a user sees does
not flicker between decisions, and label changes become ``start``/``end``
segment events.  Inside a segment, every peak of the label's confidence is an
``action`` event: one per performance of the action, so a user who repeats a
gesture gets one event per repetition while the label stays held.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

EVENT_START = "start"
EVENT_END = "end"
EVENT_ACTION = "action"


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
    out = np.empty(n)
    _rejection_scores(E, V, atom_classes, n_classes, out, np.empty(n), 1.0)
    return out


@njit(cache=True, nogil=True)
def _rejection_scores(E, V, atom_classes, n_classes, out, concentration, power):
    """margin × concentration index ** ``power`` per row into ``out``, the index alone into
    ``concentration``, in one pass (a live decision paid ~80 µs in NumPy calls).

    At power 1 equal to ``confidence_from_residuals(E) * concentration_index(V, ...)``; the tests hold them so.
    """
    mass = np.zeros(n_classes)
    for i in range(E.shape[0]):
        best, second = np.inf, np.inf
        for c in range(n_classes):
            e = E[i, c]
            if e < best:
                best, second = e, best
            elif e < second:
                second = e
        margin = min(max((second - best) / second, 0.0), 1.0) if second > 0 and second < np.inf else 0.0
        mass[:] = 0.0
        for m in range(V.shape[1]):
            mass[atom_classes[m]] += abs(V[i, m])
        total, top = mass.sum(), mass.max()
        sci = min(max((n_classes * (top / total) - 1.0) / (n_classes - 1.0), 0.0), 1.0) if total > 0 else 0.0
        concentration[i] = sci
        out[i] = margin * sci ** power


@njit(cache=True, nogil=True)
def _best_of_windows(E, V, atom_classes, n_classes, scores, concentration, proba, power, weights):
    """Index of the row (window) of highest rejection score times its ``weights`` entry, with every row's
    score in ``scores``, its concentration index in ``concentration`` and the best row's inverse-residual
    class scores in ``proba``, in one pass.

    ``proba`` equals ``SparseCodeClassifier.proba_from_residuals`` of that row; a live decision
    paid more for those few NumPy calls on 11 numbers than for its residuals.
    """
    _rejection_scores(E, V, atom_classes, n_classes, scores, concentration, power)
    best = 0
    for i in range(1, scores.shape[0]):
        if scores[i] * weights[i] > scores[best] * weights[best]:
            best = i
    exact = 0
    for c in range(n_classes):
        if E[best, c] <= 0.0:
            exact += 1
    total = 0.0
    for c in range(n_classes):
        e = E[best, c]
        p = (1.0 if e <= 0.0 else 0.0) if exact else 1.0 / e
        proba[c] = p
        total += p
    for c in range(n_classes):
        proba[c] /= total
    return best


def best_of_windows(E: np.ndarray, V: np.ndarray, atom_classes: np.ndarray, power: float = 1.0,
                    weights: np.ndarray | None = None) -> tuple[int, np.ndarray, np.ndarray, float]:
    """The window a decision goes by: highest :func:`rejection_score` among the rows (with the
    concentration index to ``power``: 0 goes by the residual margin alone), each times its weight.

    Parameters
    ----------
    E : ndarray, shape (n, C), float64
        Class residuals of the n windows' codes.
    V : ndarray, shape (n, K)
        Their sparse codes.
    atom_classes : ndarray of int, shape (K,)
    power : float
        Power of the concentration index in each row's score (1: :func:`rejection_score`).
    weights : ndarray, shape (n,), float64, optional
        What each row's score counts for in the choice (:func:`length_weights`); default all 1.

    Returns
    -------
    best : int
        Row of the highest weighted score (the first of ties).
    scores : ndarray, shape (n,)
        Every row's rejection score (at ``power``, unweighted: the best row's is the decision's confidence).
    proba : ndarray, shape (C,)
        The best row's inverse-residual class scores, summing to 1.
    concentration : float
        The best row's concentration index (its score is the residual margin times this).
    """
    n, n_classes = E.shape
    scores, concentration, proba = np.empty(n), np.empty(n), np.empty(n_classes)
    if n_classes == 1:
        scores[:] = 1.0
        proba[:] = 1.0
        return 0, scores, proba, 1.0
    weights = np.ones(n) if weights is None else np.ascontiguousarray(weights, dtype=np.float64)
    if weights.shape != (n,):
        raise ValueError(f"weights has shape {weights.shape}; expected ({n},), one per window")
    best = _best_of_windows(np.ascontiguousarray(E, dtype=np.float64), np.ascontiguousarray(V),
                            np.asarray(atom_classes, dtype=np.intp), n_classes, scores, concentration, proba,
                            float(power), weights)
    return int(best), scores, proba, float(concentration[best])


def length_weights(lengths: Sequence[int], power: float) -> np.ndarray:
    """Each window's weight in :func:`best_of_windows` when longer windows are preferred: its length to
    ``power`` (0: all 1, the highest rejection score alone).

    A short window sees part of a motion and may match a part of another class more closely than the
    whole motion matches its own: the end of a basketball throw, arms raised, reads as grabHighR with more
    confidence than the 3 s window holding the throw.

    Parameters
    ----------
    lengths : sequence of int, shape (n,)
        The windows' lengths, in frames or any one unit.
    power : float
        >= 0.

    Returns
    -------
    ndarray, shape (n,), float64
        ``(length / longest) ** power``: only ratios matter to the choice, and at a large power the lengths'
        own powers would overflow to inf (whose ties go to the first, shortest, window).
    """
    lengths = np.asarray(lengths, dtype=np.float64)
    return (lengths / lengths.max()) ** float(power)


def margin_confidence(scores: np.ndarray, concentration: float) -> float:
    """Rejection score from class scores: ``(1 - second / best) * concentration`` (see ``rejection_score``)."""
    if len(scores) < 2:
        return 1.0
    first, second = np.partition(scores, len(scores) - 2)[-1:-3:-1]
    return float((1.0 - second / first) * concentration) if first > 0 else 0.0


def concentration_index(V: np.ndarray, atom_classes: np.ndarray, n_classes: int) -> np.ndarray:
    """Sparsity concentration index per row of V (n, K); 0 for an all-zero code."""
    # A one-hot product, not np.add.at: the same sums at a fraction of the cost per decision.
    mass = np.abs(V) @ (atom_classes[:, None] == np.arange(n_classes)).astype(np.float64)
    total = mass.sum(axis=1)
    top = mass.max(axis=1)
    share = np.divide(top, total, out=np.zeros_like(top), where=total > 0)
    sci = (n_classes * share - 1.0) / (n_classes - 1.0)
    return np.where(total > 0, np.clip(sci, 0.0, 1.0), 0.0)


def neighbor_vetoes(label: str, neighbors: Sequence[Any]) -> bool:
    """Whether the nearest library clip (``neighbors`` nearest first) names another class than ``label``.

    The neighbours come from the decision's best classes only, so this asks the
    χ² nearest neighbour of the winning window to settle the classifier's
    choice between its two best classes; a decision it contradicts is "no
    action".  Without neighbours nothing is vetoed.
    """
    return bool(neighbors) and neighbors[0].label != label


def calibrate_null_threshold(
    scores_known: np.ndarray,
    scores_unknown: np.ndarray | None = None,
    target_false_reject: float = 0.05,
    known_correct: np.ndarray | None = None,
    unknown_weight: float = 1.0,
) -> float:
    """A threshold on :func:`rejection_score`: accept a decision iff ``score >= threshold``.

    Parameters
    ----------
    scores_known : ndarray, shape (n,)
        Scores of held-out queries of known classes.
    scores_unknown : ndarray, shape (m,), optional
        Scores of queries of actions outside the training classes.
    target_false_reject : float in [0, 1)
        Largest fraction of the rightly named known queries that may be rejected.
    known_correct : ndarray of bool, shape (n,), optional
        Whether each known query's class was named right.  Rejecting a wrongly named one is no false
        reject, and accepting it is an error.  Without it every known query counts as named right.
    unknown_weight : float >= 0
        Weight of the unknowns' false-accept rate against the known queries' error rate.

    Returns
    -------
    float
        Among thresholds that reject at most ``target_false_reject`` of the rightly named known
        queries, the one with the lowest known error rate (right ones rejected, wrong ones accepted)
        plus ``unknown_weight`` times the unknowns' false-accept rate, placed midway between
        neighbouring scores so it does not sit on a training sample.  Without unknowns and
        without ``known_correct``: the ``target_false_reject`` quantile of the known scores.
    """
    known = _finite_scores(scores_known, "scores_known")
    if not 0.0 <= target_false_reject < 1.0:
        raise ValueError(f"target_false_reject must be in [0, 1), got {target_false_reject}")
    if not unknown_weight >= 0.0:
        raise ValueError(f"unknown_weight must be >= 0, got {unknown_weight}")
    right = np.ones(known.size, dtype=bool) if known_correct is None else np.asarray(known_correct, dtype=bool)
    if right.shape != known.shape:
        raise ValueError(f"known_correct has shape {right.shape}; expected {known.shape} like scores_known")
    if not right.any():
        raise ValueError("no known query was named right, so no threshold keeps any")
    # The largest threshold rejecting at most the target share of the rightly named known scores.
    n_allowed = int(np.floor(target_false_reject * right.sum()))
    ceiling = float(np.sort(known[right])[n_allowed])
    if scores_unknown is None and known_correct is None:
        return ceiling
    unknown = np.empty(0) if scores_unknown is None else _finite_scores(scores_unknown, "scores_unknown")
    values = np.unique(np.concatenate([known, unknown]))
    values = values[values <= ceiling]
    candidates = np.concatenate([[values[0]], (values[1:] + values[:-1]) / 2, [ceiling]])
    rejected = known[None, :] < candidates[:, None]
    known_error = np.where(right, rejected, ~rejected).mean(axis=1)
    false_accept = (unknown[None, :] >= candidates[:, None]).mean(axis=1) if unknown.size else 0.0
    return float(candidates[np.argmin(known_error + unknown_weight * false_accept)])


def _finite_scores(scores: np.ndarray, name: str) -> np.ndarray:
    scores = np.asarray(scores, dtype=np.float64).ravel()
    if scores.size == 0:
        raise ValueError(f"{name} is empty")
    if not np.all(np.isfinite(scores)):
        raise ValueError(f"{name} contains NaN or inf")
    return scores


@dataclass(frozen=True)
class SegmentEvent:
    """A segment beginning (``kind="start"``) or ending (``"end"``), or one performance inside it (``"action"``)."""

    kind: str
    label: str


@dataclass(frozen=True)
class Smoothed:
    """The smoothed label after one decision and the events that decision caused."""

    label: str | None
    events: tuple[SegmentEvent, ...] = ()


class PeakDetector:
    """The peaks of a label's confidence: where one performance of a repeated action is.

    The confidence of a window peaks when the window covers one performance
    of the action and falls between performances (measured on MSRC-12, where
    each stream repeats one gesture about ten times, 3 s apart).  The detector
    follows the label of the latest decision; a decision naming another label
    or none reads as confidence 0 for the one followed.

    - A rise is a peak once a decision's confidence is below ``1 - drop`` of
      the highest since the rise began, or names another label: a peak is
      known when the confidence has fallen from it.
    - The next rise of the same label counts only after its confidence has
      fallen to ``1 - dip`` of the peak, and it begins when the confidence
      climbs back so that the lowest value in between is ``1 - dip`` of it or
      less: the wobbles of one performance are one peak.

    Parameters
    ----------
    drop : float in (0, 1)
        Relative fall from the highest confidence that confirms a peak.
    dip : float in (0, 1)
        Relative depth of the valley that separates two peaks of one label.
    """

    # Defaults from the development persons (inside the training persons) of the five MSRC-12 folds: dip
    # 0.15 was the best in every fold, and drop 0.1 and 0.2 came within 0.002 of each other in mean F1.
    def __init__(self, drop: float = 0.1, dip: float = 0.15) -> None:
        if not (0.0 < drop < 1.0 and 0.0 < dip < 1.0):
            raise ValueError(f"drop and dip must lie in (0, 1), got drop={drop}, dip={dip}")
        self.drop = float(drop)
        self.dip = float(dip)
        self.reset()

    def reset(self) -> None:
        """Forget the followed label."""
        self._label: str | None = None
        self._state = _RISING
        self._level = 0.0

    def update(self, label: str | None, confidence: float) -> str | None:
        """Feed one decision (its label after null rejection, None for none, and its confidence).

        Returns the label whose peak this decision confirms, or None.
        """
        if label != self._label:
            peaked = self._label if self._state == _RISING else None
            # A label that was not followed rises from confidence 0.
            self._label, self._state, self._level = label, _RISING, confidence
            return peaked
        if label is not None and self._follow(confidence):
            return label
        return None

    def _follow(self, confidence: float) -> bool:
        """One more decision on the followed label; True when it confirms a peak."""
        if self._state == _RISING:
            if confidence >= self._level:
                self._level = confidence
            elif confidence < (1.0 - self.drop) * self._level:
                self._state = _FALLING
                return True
        elif self._state == _FALLING:
            if confidence <= (1.0 - self.dip) * self._level:
                self._state, self._level = _ARMED, confidence
        elif confidence < self._level:
            self._level = confidence
        elif (1.0 - self.dip) * confidence >= self._level:
            self._state, self._level = _RISING, confidence
        return False


def _before_their_end(events: tuple[SegmentEvent, ...], actions: tuple[SegmentEvent, ...],
                      ) -> tuple[SegmentEvent, ...]:
    """A decision's segment ``events`` with the ``actions`` it reports: those of the label whose segment it ends
    just before that ``end`` (a performance is reported inside its segment), the others after all the events
    (a label this decision adopts starts before its action)."""
    end = next((k for k, e in enumerate(events) if e.kind == EVENT_END), len(events))
    ended = events[end].label if end < len(events) else None
    inside = tuple(a for a in actions if a.label == ended)
    return (*events[:end], *inside, *events[end:], *(a for a in actions if a.label != ended))


# PeakDetector states: climbing (level = the highest so far), past a peak (level = the peak),
# in the valley after it (level = the lowest so far).
_RISING, _FALLING, _ARMED = "rising", "falling", "armed"


def checked_action_delays(delays: Mapping[str, float] | None) -> dict[str, float]:
    """``delays`` as a dict of label to seconds, each finite and >= 0 (zeros dropped)."""
    checked = {}
    for label, delay in (delays or {}).items():
        delay = float(delay)
        if not (np.isfinite(delay) and delay >= 0):
            raise ValueError(f"action delay of {label!r} must be finite seconds >= 0, got {delay}")
        if delay:
            checked[str(label)] = delay
    return checked


class HysteresisSmoother:
    """Adopt a label after ``enter`` consistent decisions, drop it after ``exit`` dissenting ones.

    While a label is held, each peak of its confidence (see :class:`PeakDetector`)
    is an ``action`` event: one per performance, so repetitions of a gesture
    are reported one by one although the label and its segment stay.  A peak
    the decision that drops the label confirms (enter or exit 1) is its
    segment's last action, just before its ``end``; one confirmed with the
    decision that adopts the label comes just after its ``start``; one still
    rising when the stream ends is confirmed by the end (:meth:`reset`).

    Parameters
    ----------
    enter : int
        Consecutive decisions for the same label needed to adopt it.
    exit : int
        Consecutive decisions disagreeing with the current label (another
        label or none) needed to drop it.
    min_confidence : float
        Decisions with a lower confidence count as "no action".
    refractory_s : float
        Shortest time between two ``action`` events of one label, seconds
        (applied when :meth:`update` is given times).
    peaks : PeakDetector, optional
        Where the ``action`` events come from; default ``PeakDetector()``.
    action_delays : mapping of str to float, optional
        Seconds after its peak that a label's ``action`` event is reported
        (labels absent: at once; applied when :meth:`update` is given times).
        A confidence peaks when the window covers the performance best, which
        for some actions comes before the moment a user means (on MSRC-12's
        development persons bows peak 0.2-0.6 s before their action points,
        see ``Msrc12Config.action_delay_target_s``); the event is
        held until the first decision that late, whatever the label does
        meanwhile, and :meth:`reset` reports the ones still held.
    end_actions : collection of str, optional
        Labels whose ``action`` event comes with the ``end`` of their segment
        instead of at the peaks of their confidence: one per segment (within
        the refractory time of the last, none).  A segment ends when the
        gesture is done, where a confidence peak can come before the moment a
        user means by a time that varies from one performance to the next.
    """

    # 1.5 s: the best refractory time (of 1, 1.5 and 2 s) on the development persons of four of the five
    # MSRC-12 folds; action points of one gesture there are 1.9 s apart or more in 95 % of cases.
    def __init__(self, enter: int = 2, exit: int = 3, min_confidence: float = 0.0,
                 refractory_s: float = 1.5, peaks: PeakDetector | None = None,
                 action_delays: Mapping[str, float] | None = None, end_actions: Collection[str] = ()) -> None:
        if enter < 1 or exit < 1:
            raise ValueError(f"enter and exit must be >= 1, got enter={enter}, exit={exit}")
        if refractory_s < 0:
            raise ValueError(f"refractory_s must be >= 0, got {refractory_s}")
        self.action_delays = checked_action_delays(action_delays)
        self.end_actions = frozenset(str(label) for label in end_actions)
        self.enter = int(enter)
        self.exit = int(exit)
        self.min_confidence = float(min_confidence)
        self.refractory_s = float(refractory_s)
        self.peaks = peaks if peaks is not None else PeakDetector()
        # Each label's last action time; a clock that went back since starts its refractory time afresh.
        self.last_actions: dict[str, float] = {}
        self._clear()

    @property
    def label(self) -> str | None:
        """The currently adopted label (None: no action)."""
        return self._label

    def reset(self, t: float | None = None, end_actions: bool = True,
              confirm_rising: bool = True) -> tuple[SegmentEvent, ...]:
        """Forget all state but when each label's last ``action`` was (``last_actions``): a stream started afresh on
        the same clock, after a gap or a reload, must not report one performance twice.

        Returns the ``action`` events still held, then (with ``confirm_rising``) the action of a performance of
        the held label whose confidence was still rising, then the ``end`` of a segment still open (with the
        action of one of the ``end_actions``, timed ``t``, the stream's last decision's time, for the refractory
        time after it; without it, if ``end_actions`` is False).

        A stream's end confirms a rising peak as a decision naming no action would (see :class:`PeakDetector`):
        no later decision will see more of that performance, and a stream ending mid-performance (a person
        leaving the camera's view, a clip ending at its action) would lose its last action.  Not where the
        stream goes on (a reload, a restart, a gap: ``confirm_rising`` False): its next windows see the rest of
        that performance and report it once, where a peak confirmed here and the same performance's peak more
        than a refractory time later would be two actions.  Like any confirmed peak it counts only while its
        label is held, at most once per refractory time (timed ``t``), and not for the ``end_actions``, whose
        action comes with the end.
        """
        events = tuple(SegmentEvent(EVENT_ACTION, label) for _, _, label in self._held)
        if self._label is not None:
            if confirm_rising and self._counts(self.peaks.update(None, 0.0), (self._label,), t):
                events += (SegmentEvent(EVENT_ACTION, self._label),)
            end = SegmentEvent(EVENT_END, self._label)
            events += self._ending(end, t) if end_actions else (end,)
        self._clear()
        return events

    def _clear(self) -> None:
        self._label: str | None = None
        self._candidate: str | None = None
        self._candidate_count = 0
        self._dissent = 0
        # Actions peaked but not yet reported: (due time, peak time, label), in peak order.
        self._held: list[tuple[float, float, str]] = []
        self.peaks.reset()

    def update(self, label: str | None, confidence: float = 1.0, t: float | None = None) -> Smoothed:
        """Feed one raw decision; returns the smoothed label and any segment and action events.

        Parameters
        ----------
        label : str or None
            The decision's label after null rejection (None: no known action).
        confidence : float
            Its confidence.
        t : float, optional
            Its time in seconds; without times the refractory time is not applied.
        """
        raw = label if label is not None and confidence >= self.min_confidence else None
        held = self._label
        smoothed = self._hysteresis(raw)
        if self.end_actions and smoothed.events:
            smoothed = Smoothed(smoothed.label, tuple(e for event in smoothed.events for e in self._ending(event, t)))
        # The label held before this decision as well as after it: with enter or exit 1, the decision naming
        # another label or none both confirms the held label's peak and drops the label.
        peaked = self.peaks.update(raw, confidence)
        if self._counts(peaked, (held, smoothed.label), t):
            delay = self.action_delays.get(peaked, 0.0) if t is not None else 0.0
            self._held.append((t + delay if delay else -np.inf, -np.inf if t is None else t, peaked))
        if not self._held:
            return smoothed
        return Smoothed(smoothed.label, _before_their_end(smoothed.events, self._due(t)))

    def _counts(self, peaked: str | None, labels: tuple[str | None, ...], t: float | None) -> bool:
        """Whether a peak of ``peaked`` confirmed at ``t`` is an ``action``: of one of the ``labels`` held, not of
        one of the ``end_actions``, not in the refractory time of its label's last action (else it is the last)."""
        return peaked is not None and peaked in labels and peaked not in self.end_actions \
            and not self._refractory(peaked, t)

    def _ending(self, event: SegmentEvent, t: float | None) -> tuple[SegmentEvent, ...]:
        """``event``, after the ``action`` it brings when it ends a segment of one of the ``end_actions``."""
        if event.kind != EVENT_END or event.label not in self.end_actions or self._refractory(event.label, t):
            return (event,)
        return SegmentEvent(EVENT_ACTION, event.label), event

    def _refractory(self, peaked: str, t: float | None) -> bool:
        """Whether a peak of ``peaked`` at ``t`` falls in the refractory time of its last one (else it is the last)."""
        if t is None:
            return False
        # A clock that went back (a restarted source) starts the refractory time afresh.
        if 0.0 <= t - self.last_actions.get(peaked, -np.inf) < self.refractory_s:
            return True
        self.last_actions[peaked] = t
        return False

    def _due(self, t: float | None) -> tuple[SegmentEvent, ...]:
        """The held actions due at ``t`` (all of them when the clock went back before their peak), in peak order."""
        due, kept = [], []
        for held in self._held:
            (due if t is None or held[0] <= t or t < held[1] else kept).append(held)
        self._held = kept
        return tuple(SegmentEvent(EVENT_ACTION, label) for _, _, label in due)

    def _hysteresis(self, raw: str | None) -> Smoothed:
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
