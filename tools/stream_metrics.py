"""Scores of the streaming protocols: action-point detection, per-frame accuracy, segments, time to label.

Pure functions over arrays (numpy; scipy for the action-point matching).  Ratios whose denominator is empty
(precision with no detections, recall with no truth) are 0; averages over
nothing are NaN, written as ``None`` by the ``to_dict`` methods so that the
dictionaries are valid JSON.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment


@dataclass(frozen=True)
class PRF:
    """Precision, recall and F1 from match counts.

    Attributes
    ----------
    precision, recall, f1 : float
        ``n_matched / n_pred``, ``n_matched / n_true`` and their harmonic mean (0 when undefined).
    n_true, n_pred, n_matched : int
        True events, predicted events and matched pairs.
    """

    precision: float
    recall: float
    f1: float
    n_true: int
    n_pred: int
    n_matched: int

    @classmethod
    def from_counts(cls, n_true: int, n_pred: int, n_matched: int) -> PRF:
        precision = n_matched / n_pred if n_pred else 0.0
        recall = n_matched / n_true if n_true else 0.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
        return cls(precision, recall, f1, int(n_true), int(n_pred), int(n_matched))

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _number(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


def _latency_summary(latencies: np.ndarray) -> dict:
    if len(latencies) == 0:
        return {"n": 0, "mean_s": None, "median_s": None, "mean_abs_s": None}
    return {"n": int(len(latencies)), "mean_s": float(latencies.mean()), "median_s": float(np.median(latencies)),
            "mean_abs_s": float(np.abs(latencies).mean())}


def _prf_table(true_labels: np.ndarray, pred_labels: np.ndarray, matched_labels: np.ndarray) -> dict[str, PRF]:
    """PRF per label from the labels of the true events, the predicted events and the matched pairs."""
    names = sorted(set(true_labels.tolist()) | set(pred_labels.tolist()))
    return {name: PRF.from_counts(int((true_labels == name).sum()), int((pred_labels == name).sum()),
                                  int((matched_labels == name).sum())) for name in names}


def _macro_f1(per_label: dict[str, PRF]) -> float:
    return float(np.mean([s.f1 for s in per_label.values()])) if per_label else float("nan")


@dataclass
class ActionPointScores:
    """Action-point detection scores (MSRC-12 protocol).

    Attributes
    ----------
    tolerance_s : float
        Half-width of the window within which a detection may match a true action point.
    overall : PRF
        Micro-averaged over all gestures.
    per_label : dict of str to PRF
        One entry per gesture seen in the truth or the detections.
    matches : ndarray, shape (M, 2), int
        ``(truth index, detection index)`` of each matched pair.
    latencies_s : ndarray, shape (M,)
        Detection time minus action-point time of each matched pair (negative: early).
    match_labels : ndarray, shape (M,), str
        Gesture of each matched pair.
    """

    tolerance_s: float
    overall: PRF
    per_label: dict[str, PRF]
    matches: np.ndarray
    latencies_s: np.ndarray
    match_labels: np.ndarray = field(repr=False)

    @property
    def macro_f1(self) -> float:
        """Unweighted mean of the per-gesture F1 (NaN with no gestures)."""
        return _macro_f1(self.per_label)

    def to_dict(self) -> dict:
        """JSON-ready summary: overall and per-gesture PRF and latency statistics."""
        return {
            "tolerance_s": self.tolerance_s,
            "overall": {**self.overall.to_dict(), "macro_f1": _number(self.macro_f1),
                        "latency": _latency_summary(self.latencies_s)},
            "per_label": {
                name: {**prf.to_dict(), "latency": _latency_summary(self.latencies_s[self.match_labels == name])}
                for name, prf in self.per_label.items()
            },
        }


def _events(times, labels, what: str) -> tuple[np.ndarray, np.ndarray]:
    times = np.asarray(times, dtype=float)
    labels = np.asarray(labels, dtype=str)
    if times.ndim != 1 or labels.shape != times.shape:
        raise ValueError(f"{what}: times {times.shape} and labels {labels.shape} must be 1-D of equal length")
    if not np.isfinite(times).all():
        raise ValueError(f"{what}: times must be finite (bad entries at {np.flatnonzero(~np.isfinite(times))[:5]})")
    return times, labels


def match_action_points(truth_times, truth_labels, det_times, det_labels, tolerance_s: float) -> ActionPointScores:
    """Match detections to true action points of the same gesture within ``±tolerance_s``.

    The matching is one to one and as large as the tolerance allows: of all
    sets of same-gesture pairs within the tolerance in which each action point
    and each detection takes part at most once, the largest, and among those
    the one of least total ``|det - truth|`` (the maximum matching of event
    evaluation, as in mir_eval's onset scores).  Matching closest pairs first
    can leave both an action point and a detection unmatched where they could
    have been paired: with action points at 0 and 1.5 s, detections at 0.8 and
    2.4 s and a tolerance of 1 s, closest first pairs 1.5 with 0.8 and stops.

    Parameters
    ----------
    truth_times : array_like, shape (N,)
        Times (seconds) of the true action points.
    truth_labels : array_like, shape (N,), str
        Gesture of each true action point.
    det_times : array_like, shape (M,)
        Times (seconds) of the detections.
    det_labels : array_like, shape (M,), str
        Gesture of each detection.
    tolerance_s : float
        Largest ``|det - truth|`` (seconds) of a match, >= 0.

    Returns
    -------
    ActionPointScores
    """
    if not (tolerance_s >= 0):
        raise ValueError(f"tolerance_s must be >= 0, got {tolerance_s}")
    t_times, t_labels = _events(truth_times, truth_labels, "truth")
    d_times, d_labels = _events(det_times, det_labels, "detections")
    gap = d_times[None, :] - t_times[:, None]
    pairs = [_maximum_matching(gap, (t_labels == name)[:, None] & (d_labels == name)[None, :], tolerance_s)
             for name in np.intersect1d(t_labels, d_labels)]
    matches = np.concatenate(pairs or [np.empty((0, 2), dtype=np.intp)])
    matches = matches[np.argsort(matches[:, 0], kind="stable")]
    match_labels = t_labels[matches[:, 0]]
    return ActionPointScores(
        tolerance_s=float(tolerance_s),
        overall=PRF.from_counts(len(t_times), len(d_times), len(matches)),
        per_label=_prf_table(t_labels, d_labels, match_labels),
        matches=matches,
        latencies_s=gap[matches[:, 0], matches[:, 1]],
        match_labels=match_labels,
    )


def _maximum_matching(gap: np.ndarray, allowed: np.ndarray, tolerance_s: float) -> np.ndarray:
    """The largest one-to-one set of ``allowed`` pairs with ``|gap| <= tolerance_s``, of least total ``|gap|``.

    ``gap`` and ``allowed`` have shape (N, M); returns (truth index, detection index) rows, shape (K, 2).
    """
    allowed = allowed & (np.abs(gap) <= tolerance_s)
    rows, cols = np.flatnonzero(allowed.any(axis=1)), np.flatnonzero(allowed.any(axis=0))
    if len(rows) == 0:
        return np.empty((0, 2), dtype=np.intp)
    cost = np.abs(gap[np.ix_(rows, cols)])
    # A pair out of tolerance costs more than any whole matching of allowed pairs, so the assignment of
    # least cost first holds as many allowed pairs as can be, then the nearest of them.
    forbidden = tolerance_s * min(len(rows), len(cols)) + 1.0
    cost = np.where(allowed[np.ix_(rows, cols)], cost, forbidden)
    r, c = linear_sum_assignment(cost)
    kept = cost[r, c] < forbidden
    return np.column_stack([rows[r[kept]], cols[c[kept]]]).astype(np.intp)


def _label_pair(truth, pred) -> tuple[np.ndarray, np.ndarray]:
    truth = np.asarray(truth, dtype=str)
    pred = np.asarray(pred, dtype=str)
    if truth.ndim != 1 or truth.shape != pred.shape:
        raise ValueError(f"truth {truth.shape} and pred {pred.shape} must be 1-D per-frame labels of equal length")
    return truth, pred


def frame_accuracy(truth, pred, ignore: str | None = None) -> float:
    """Fraction of frames predicted correctly, by default over every frame.

    A frame whose truth is ``''`` (no action) is right when the prediction is ``''`` too, so saying an
    action over the background costs what any other wrong frame costs.

    Parameters
    ----------
    truth, pred : array_like, shape (T,), str
        True and predicted label of every frame.
    ignore : str or None
        Frames whose true label is ``ignore`` are not scored (None, the default, scores all);
        :func:`action_frame_accuracy` is this with ``ignore=''``.

    Returns
    -------
    float
        Accuracy over the scored frames; NaN when none is scored.
    """
    truth, pred = _label_pair(truth, pred)
    scored = np.ones(len(truth), dtype=bool) if ignore is None else truth != ignore
    return float((truth[scored] == pred[scored]).mean()) if scored.any() else float("nan")


def action_frame_accuracy(truth, pred, background: str = "") -> float:
    """Fraction of the frames inside actions (truth not ``background``) predicted correctly.

    What a prediction over the background costs does not show here: a labeller that never says "no
    action" loses nothing; read it beside :func:`frame_accuracy`.

    Parameters
    ----------
    truth, pred : array_like, shape (T,), str
    background : str
        The "no action" label.

    Returns
    -------
    float
        NaN when no frame is in an action.
    """
    return frame_accuracy(truth, pred, ignore=background)


def per_class_frame_accuracy(truth, pred, ignore: str | None = None) -> dict[str, float]:
    """Per true class, the fraction of its frames predicted correctly (frame recall).

    Parameters
    ----------
    truth, pred : array_like, shape (T,), str
    ignore : str or None
        A true label left out of the table (None, the default, keeps every one, ``''`` included).

    Returns
    -------
    dict of str to float
    """
    truth, pred = _label_pair(truth, pred)
    names, index = np.unique(truth, return_inverse=True)
    correct = np.bincount(index, weights=truth == pred, minlength=len(names))
    total = np.bincount(index, minlength=len(names))
    return {str(n): float(c / t) for n, c, t in zip(names, correct, total) if n != ignore}


def frame_confusion(truth, pred, labels=None) -> tuple[tuple[str, ...], np.ndarray]:
    """Frame counts by true (rows) and predicted (columns) label.

    Parameters
    ----------
    truth, pred : array_like, shape (T,), str
    labels : sequence of str, optional
        Row/column order; by default every label seen, sorted.  Frames with a
        label outside ``labels`` are not counted.

    Returns
    -------
    labels : tuple of str, length K
    counts : ndarray, shape (K, K), int
    """
    truth, pred = _label_pair(truth, pred)
    names = np.unique(np.concatenate([truth, pred])) if labels is None else np.asarray(labels, dtype=str)
    rows, cols = _positions(truth, names), _positions(pred, names)
    keep = (rows >= 0) & (cols >= 0)
    k = len(names)
    counts = np.bincount(rows[keep] * k + cols[keep], minlength=k * k).reshape(k, k)
    return tuple(str(n) for n in names), counts


def _positions(values: np.ndarray, names: np.ndarray) -> np.ndarray:
    """Index of each value in ``names``, -1 where absent."""
    if len(names) == 0:
        return np.full(len(values), -1, dtype=np.intp)
    order = np.argsort(names, kind="stable")
    at = np.minimum(np.searchsorted(names[order], values), len(names) - 1)
    return np.where(names[order][at] == values, order[at], -1)


def _runs(labels: np.ndarray, breaks: Sequence[int] = ()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Labels, starts and (exclusive) ends of the runs of equal labels; a run also ends at each of ``breaks``
    (frame indices where another stream begins), so no run spans two streams."""
    if len(labels) == 0:
        return labels[:0], np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    edges = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    edges = np.union1d(edges, [b for b in breaks if 0 < b < len(labels)]).astype(np.intp)
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(labels)]])
    return labels[starts], starts, ends


def segments(labels) -> list[tuple[str, int, int]]:
    """Runs of equal labels.

    Parameters
    ----------
    labels : array_like, shape (T,), str

    Returns
    -------
    list of (label, start, end)
        Every run, background included, in time order; ``end`` is exclusive.
    """
    labels = np.asarray(labels, dtype=str)
    if labels.ndim != 1:
        raise ValueError(f"labels must be 1-D per-frame labels, got shape {labels.shape}")
    names, starts, ends = _runs(labels)
    return [(str(n), int(s), int(e)) for n, s, e in zip(names, starts, ends)]


@dataclass
class SegmentScores:
    """Segment-level detection scores.

    Attributes
    ----------
    iou : float
        Intersection-over-union threshold of a match.
    overall : PRF
        Micro-averaged over all labels.
    per_label : dict of str to PRF
    """

    iou: float
    overall: PRF
    per_label: dict[str, PRF]

    @property
    def macro_f1(self) -> float:
        return _macro_f1(self.per_label)

    def to_dict(self) -> dict:
        return {"iou": self.iou, "overall": {**self.overall.to_dict(), "macro_f1": _number(self.macro_f1)},
                "per_label": {name: prf.to_dict() for name, prf in self.per_label.items()}}


def segment_f1(truth, pred, iou: float = 0.5, ignore: str | None = "",
               breaks: Sequence[int] = ()) -> SegmentScores:
    """Segment precision, recall and F1 at an IoU threshold.

    Predicted segments are taken in time order; each is a true positive when
    some still-unmatched true segment of the same label overlaps it with
    IoU >= ``iou``, and it then takes the one of highest IoU (ties: the
    earlier).  Segments labelled ``ignore`` (background) are neither
    predicted nor true events.  Streams laid end to end are told apart by
    ``breaks``: a segment never runs from one stream into the next.

    Parameters
    ----------
    truth, pred : array_like, shape (T,), str
        Per-frame labels.
    iou : float
        Threshold in (0, 1].
    ignore : str or None
        Background label.
    breaks : sequence of int
        Frame indices where another stream begins, when ``truth`` and ``pred`` join several.

    Returns
    -------
    SegmentScores
    """
    if not (0 < iou <= 1):
        raise ValueError(f"iou must be in (0, 1], got {iou}")
    truth, pred = _label_pair(truth, pred)
    t_names, t_starts, t_ends = _runs(truth, breaks)
    p_names, p_starts, p_ends = _runs(pred, breaks)
    t_keep, p_keep = t_names != ignore, p_names != ignore
    t_names, t_starts, t_ends = t_names[t_keep], t_starts[t_keep], t_ends[t_keep]
    p_names, p_starts, p_ends = p_names[p_keep], p_starts[p_keep], p_ends[p_keep]
    inter = np.clip(np.minimum(p_ends[:, None], t_ends) - np.maximum(p_starts[:, None], t_starts), 0, None)
    union = (p_ends - p_starts)[:, None] + (t_ends - t_starts) - inter
    overlap = np.where(p_names[:, None] == t_names, inter / union, 0.0)
    free = np.ones(len(t_names), dtype=bool)
    matched = []
    for k in range(len(p_names)):
        candidates = np.where(free, overlap[k], -1.0)
        best = int(np.argmax(candidates)) if len(candidates) else -1
        if best >= 0 and candidates[best] >= iou:
            free[best] = False
            matched.append(p_names[k])
    matched_labels = np.asarray(matched, dtype=str)
    return SegmentScores(float(iou), PRF.from_counts(len(t_names), len(p_names), len(matched_labels)),
                         _prf_table(t_names, p_names, matched_labels))


@dataclass
class TimeToLabel:
    """Per true segment, the delay from its start to the first correctly predicted frame inside it.

    Attributes
    ----------
    labels : ndarray, shape (N,), str
    starts, ends : ndarray, shape (N,), int
        Frame span of each true segment (end exclusive).
    delays_s : ndarray, shape (N,)
        Seconds to the first correct frame; NaN when the segment is never labelled correctly.

    The means and medians leave the NaN segments out; ``missed`` is their share, to be read beside them.
    """

    labels: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    delays_s: np.ndarray

    def per_label(self) -> dict[str, dict]:
        """Per label: segment count, fraction never labelled, mean and median delay of the others."""
        table = {}
        for name in sorted(set(self.labels.tolist())):
            delays = self.delays_s[self.labels == name]
            hit = delays[~np.isnan(delays)]
            table[name] = {"n": int(len(delays)), "missed": float(1 - len(hit) / len(delays)),
                           "mean_s": _number(hit.mean()) if len(hit) else None,
                           "median_s": _number(np.median(hit)) if len(hit) else None}
        return table

    def to_dict(self) -> dict:
        hit = self.delays_s[~np.isnan(self.delays_s)]
        overall = {"n": int(len(self.delays_s)),
                   "missed": float(1 - len(hit) / len(self.delays_s)) if len(self.delays_s) else None,
                   "mean_s": float(hit.mean()) if len(hit) else None,
                   "median_s": float(np.median(hit)) if len(hit) else None}
        return {"overall": overall, "per_label": self.per_label()}


def time_to_label(truth, pred, fps: float, ignore: str | None = "") -> TimeToLabel:
    """Time from the start of each true segment to its first correctly predicted frame.

    Parameters
    ----------
    truth, pred : array_like, shape (T,), str
        Per-frame labels.
    fps : float
        Frame rate, to turn frames into seconds.
    ignore : str or None
        Background label: its segments are not scored.

    Returns
    -------
    TimeToLabel
        Delays ``(N,)`` in seconds (0 when the first frame is right), NaN for
        segments never predicted correctly.
    """
    if not (fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    truth, pred = _label_pair(truth, pred)
    names, starts, ends = _runs(truth)
    keep = names != ignore
    names, starts, ends = names[keep], starts[keep], ends[keep]
    n = len(truth)
    # First correct frame at or after each frame: a reversed running minimum.
    correct_at = np.where(truth == pred, np.arange(n), n)
    next_correct = np.minimum.accumulate(correct_at[::-1])[::-1]
    first = next_correct[starts]
    delays = np.where(first < ends, (first - starts) / fps, np.nan)
    return TimeToLabel(names, starts, ends, delays.astype(float))
