"""Streaming evaluations (DESIGN §8, stream level): what every stream protocol shares (their command lines
are :mod:`~tabow.tools.stream_commands`).

Every test stream is replayed frame by frame through the same engine the
server runs (:class:`~tabow.engine.recognizer.Engine` fed the
``FrameMessage``s of a :class:`~tabow.streamer.sources.ClipSource`), in
process so a full dataset takes minutes.  Two readings of the decisions:

- *detections*: each ``action`` event (one per performance of an action,
  see :class:`~tabow.engine.decisions.HysteresisSmoother`) is a detection of
  its label at the time of the decision's newest frame (MSRC-12 action points,
  :mod:`~tabow.tools.msrc12_eval`);
- *per-frame labels*: every frame carries the smoothed label of the latest
  decision at or before it, '' before the first decision and while the
  engine reports no known action (CMU mocap6, :mod:`~tabow.tools.cmu_eval`, and held-out streams).

Training never sees a test person or take: MSRC-12 runs leave-persons-out
folds, CMU leave-one-take-out.
"""

from __future__ import annotations

import logging
from collections.abc import Collection, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tabow.engine.decisions import (EVENT_ACTION, EVENT_END, EVENT_START, HysteresisSmoother, SegmentEvent,
                                    Smoothed, neighbor_vetoes)
from tabow.engine.recognizer import DECISION_RATE_HZ, Decision, Engine
from tabow.streamer.clip import Clip
from tabow.streamer.sources import ClipSource

from . import stream_metrics
from .reports import pyplot, save_figure
from .training import TrainConfig

log = logging.getLogger(__name__)

METHOD = "ta-bow+dnp-dl"
SEGMENT_EVENTS = (EVENT_START, EVENT_END)


@dataclass(frozen=True)
class FrameFeatures:
    """A frame-feature variant of the trained bundles (the :class:`TrainConfig` fields of the same names)."""

    body_components: int = 0
    velocity_span_s: float = 0.0
    heading_components: int = 0
    acceleration: bool = False


@dataclass
class StreamEvalConfig:
    """Parameters of the streaming protocols (all written into the JSON's ``config``).

    Attributes
    ----------
    tolerance_s : float
        MSRC-12: a detection matches an action point of its gesture when
        ``|t_detection - t_action_point| <= tolerance_s``.
    folds : int
        MSRC-12: leave-persons-out folds over the persons present.
    before_s, after_s : float
        MSRC-12: a training gesture instance is the span ``[ap - before_s, ap + after_s]``.
    background_margin_s : float
        MSRC-12: frames farther than this from every action point train the background class.
        At 1.0 s the development F1 (distances only, τ 0.01, veto on) read 0.756 (fold 0) and 0.784
        (fold 1) against 0.742 and 0.796 at 1.5 s (commit ``f4a8b1e``), so 1.5 stays.
    instance_shifts_s : tuple of float
        MSRC-12: each action point also gives its instance span moved by these offsets (timing jitter).
        Default none: with -0.2 and 0.2 s the development F1 (distances only, τ 0.01, veto on) fell
        from 0.742 to 0.710 (fold 0) and from 0.796 to 0.772 (fold 1) at commit ``f4a8b1e``.
    speed_factors : tuple of float
        MSRC-12: each training clip also gives copies performed this many times as fast
        (:func:`~tabow.tools.augmentation.resample_speed`), since persons differ much in speed.  Default
        none: with 0.8 and 1.25 the same development F1 read 0.728 (fold 0) and 0.797 (fold 1), against 0.742 and 0.796.
    max_per_class : tuple of int
        MSRC-12: candidate caps on the training instances per class (drawn at random), chosen with
        the null threshold on the development persons (ties: the smaller); the cap bounds the training
        time of a fold (measured back to back in one run: 9.4 s at 150 per class, 14.6 s at 300).
        Without ``null_thresholds`` the first is used.  Default 300 alone: with 150 and 300 as
        candidates every fold chose 300 on its development persons (commit ``a1f3927``), and each
        candidate costs a bundle per feature candidate; 1000 (no cap) read 0.832 / 0.875 on the
        development persons of folds 1 and 2 against 0.861 / 0.858 (commit ``454856f``).
    null_thresholds : tuple of float
        MSRC-12: candidate null-rejection thresholds; each fold picks the one of best action-point F1
        on a development split of its own training persons (a fifth of them, ``dev_streams`` streams
        at most), then trains on all of them.  Empty: keep the threshold ``train_bundle`` calibrates.
        The rejection score of a 13-class MSRC-12 decision at τ = 0.001 is small (median 0.03-0.07
        on development persons), hence candidates up to 0.1.  These are the candidates of every τ
        without its own in ``tau_null_thresholds``.
    taus : tuple of float
        MSRC-12: candidate DNP-DL τ of the live decisions (the l1 weight of the query code), chosen
        with the null threshold on the same development persons (ties: the earlier in this order).
        τ is a decision parameter, so a candidate costs a re-coding of the training windows and a
        replay of the development streams per bundle, not a bundle.  Only with ``null_thresholds``;
        otherwise the τ of ``train``.  With 0.001 and 0.01 every fold chose 0.01 (thresholds 0.15-0.3)
        and the five folds reached action-point F1 0.758 against 0.745 at 0.001 alone (commit ``c28f59a``).
    tau_null_thresholds : dict of float to tuple of float
        MSRC-12: the null-threshold candidates of a τ whose rejection score lies elsewhere.  A
        sparser code (larger τ) puts more of itself on one class: at τ = 0.01 the score's median on
        development persons is 0.12-0.22 (0.03-0.07 at τ = 0.001) and its 90th percentile 0.5-0.84,
        and the best development threshold was 0.2-0.3, hence candidates 0.1-0.5.
    code_iters : tuple of int
        MSRC-12: candidate FISTA steps per live decision (the engine's ``code_iter``), chosen with the
        null threshold on the same development persons (ties: the fewer steps).  Only with
        ``null_thresholds``; otherwise the engine's default.  Default 30 alone: with 8 and 30 as
        candidates every fold chose 30 (commit ``a1f3927``), and each costs a replay of the
        development streams per bundle.
    dnpdl_atoms : tuple of int or None
        MSRC-12: candidate DNP-DL atoms per class (None: the default size), chosen with the null
        threshold on the same development persons (ties: the earlier).  Each costs a bundle per cap and
        features.  Default the default size and 40: on the development splits of folds 1 and 2, 40 atoms
        reached F1 0.782 / 0.804 against 0.742 / 0.796 (distances only, τ 0.01, veto on), and as a
        candidate four folds of five chose it: action-point F1 0.782 against 0.769 (commit ``47bebd0``).
    still_quantile : float or None
        MSRC-12: the lead bundle's stillness threshold is this quantile of the 1 s pose spreads of the
        gesture instances it trains on (the training clips other than background), and the development
        persons choose it kept or off beside the null threshold.  Costs no replay: every decision says
        whether it was still.  None: no stillness threshold.  On fold 1's development persons (τ 0.001,
        veto on) 0.01 / 0.05 read 0.817 / 0.823 against 0.807 without (``experiments/msrc_stillness.py``).
    action_delay_target_s : float or None
        MSRC-12: after the choice, each gesture whose detections on the development persons come
        earlier than this (their median time from the nearest action point, within 2 s of one) has its
        ``action`` events reported that much later (the engine's ``action_delays``), so its median
        lands here.  None (the default): no delays.  A confidence peaks when the 1 s window covers the
        performance best, which for a bow comes before its action point (on the development persons of
        folds 1 and 2 its median detection is 0.56 / 0.21 s early, and no other gesture's is early), and
        a bow detected over 1 s early is a miss and a false alarm at once.  With the candidate every fold
        chose, on those persons (F1 0.861 / 0.858 without), targets of 0 / 0.2 / 0.4 s read 0.875 / 0.875
        / 0.859 and 0.862 / 0.867 / 0.858 with delays measured on the same persons, but 0.870 / 0.869 /
        0.854 and 0.852 / 0.844 / 0.828 cross-fitted (each half of the persons read with the delays of
        the other half): measured on two persons the delays do not carry to others
        (``experiments/msrc_action_delays.py``).
    concentration_powers : tuple of float
        MSRC-12: candidates of the engine's ``concentration_power`` (the decision's confidence is the
        margin of its class scores times the code concentration to this power), chosen with the null
        threshold on the same development persons (ties: the earlier).  Costs no replay: every decision
        carries its scores and concentration (exact with one window length, the protocol's; see
        ``smooth_again``).  Default 1 (the rejection score) and 0 (the margin
        alone): on the development persons of folds 1 and 2 at τ 0.001 the margin alone read
        F1 0.860 / 0.858 against 0.823 / 0.841, at τ 0.01 0.840 / 0.839 against 0.829 / 0.872
        (the ensemble with 40 atoms, best over threshold, veto and stillness; ``experiments/msrc_power.py``);
        as a candidate four folds of five chose the margin alone, and action-point F1 reached 0.839
        against 0.832 (commit ``93e8fc2``).
    power_null_thresholds : dict of float to tuple of float
        MSRC-12: the null-threshold candidates of a concentration power other than 1 (at every τ; a
        power without its own takes the τ's); the margin alone is larger than its product with the
        concentration (best development thresholds 0.25 at τ 0.001, 0.5-0.6 at τ 0.01).
    neighbor_vetoes : tuple of bool
        MSRC-12: candidates of the engine's ``neighbor_veto`` (the χ² nearest training instance of the
        winning window must be of the classifier's best class), chosen with the null threshold on the
        same development persons (ties: the earlier).  Costs no replay: every decision carries its
        neighbours.  Default off and on: over the five folds the veto was chosen in four and action-point
        F1 reached 0.769 against 0.758 without it as a candidate (commit ``a250e6a``).
    body_components, velocity_spans : tuple of int, tuple of float
        MSRC-12: candidate frame features, every combination of :class:`TrainConfig`'s
        ``body_components`` and ``velocity_span_s``, chosen with the null threshold on the same
        development persons (ties: the earlier in this order).  Each costs a bundle per cap.
        Without ``null_thresholds`` the first of each.  Default: the distances-only features and the
        body-frame block of 8 PCA dimensions, both with a 0.2 s velocity span; over the five folds
        these candidates reached action-point F1 0.745 against 0.721 for the distances-only features
        alone (the body block chosen in two folds).
    heading_components, accelerations : tuple of int, tuple of bool
        MSRC-12: further frame-feature candidates (``TrainConfig.heading_components`` and
        ``acceleration``), combined with every body block and span; default off.
    feature_ensembles : tuple of bool
        MSRC-12: candidates of deciding with one frame-feature variant (False) or with all of them
        together (True: one bundle per variant at the same cap, atoms and τ, an engine ensemble whose
        decisions average the bundles' class scores, see ``StreamRecognizer``'s ``members``), chosen
        with the null threshold on the same development persons (ties: the earlier).  An ensemble
        candidate costs a replay per cap, atoms size and τ, and the fold a bundle per variant.  Default
        both: every fold chose the ensemble, and action-point F1 reached 0.809 against 0.782 without it
        (commit ``70984c7``; on the development persons of folds 1 and 2, 0.807 / 0.862 against
        0.792 / 0.828 for the best single variant).
    enter, exit : int
        The engine's hysteresis (decisions to adopt / to drop a label).
    decision_rate_hz : float
        The engine's decisions per second in every replay (``StreamRecognizer``'s ``decision_rate_hz``).
    window_lengths_s : tuple of float, optional
        Engine and training window lengths; None: the protocol's default.
    n_words, adjacency : int, str
        Codebook size and TA-BoW adjacency of the trained bundles.
    iou : float
        Segment F1 overlap threshold.
    workers : int
        Processes running folds in parallel.
    seed : int
        Seed of the training-instance draw and of training.
    train : dict
        Further :class:`TrainConfig` fields (the DNP-DL ``code_iter`` bounds the engine's cost per decision).
        On the development persons (distances only, τ 0.01, veto on; fold 0 / fold 1, commit ``f4a8b1e``)
        20 alternations instead of 8 read 0.744 / 0.799 against 0.742 / 0.796, within noise.  Atoms per
        class are chosen per fold (``dnpdl_atoms``).
    """

    tolerance_s: float = 1.0
    folds: int = 5
    before_s: float = 1.2
    after_s: float = 0.3
    background_margin_s: float = 1.5
    instance_shifts_s: tuple[float, ...] = ()
    speed_factors: tuple[float, ...] = ()
    window_lengths_s: tuple[float, ...] | None = None
    n_words: int = 64
    adjacency: str = "run"
    max_per_class: tuple[int, ...] = (300,)
    null_thresholds: tuple[float, ...] = (0.02, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1)
    taus: tuple[float, ...] = (0.001, 0.01)
    tau_null_thresholds: dict = field(default_factory=lambda: {0.01: (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5)})
    code_iters: tuple[int, ...] = (30,)
    dnpdl_atoms: tuple[int | None, ...] = (None, 40)
    neighbor_vetoes: tuple[bool, ...] = (False, True)
    concentration_powers: tuple[float, ...] = (1.0, 0.0)
    power_null_thresholds: dict = field(default_factory=lambda: {0.0: (0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6)})
    still_quantile: float | None = 0.05
    action_delay_target_s: float | None = None
    body_components: tuple[int, ...] = (0, 8)
    velocity_spans: tuple[float, ...] = (0.2,)
    heading_components: tuple[int, ...] = (0,)
    accelerations: tuple[bool, ...] = (False,)
    feature_ensembles: tuple[bool, ...] = (False, True)
    dev_streams: int = 100
    enter: int = 2
    exit: int = 3
    decision_rate_hz: float = DECISION_RATE_HZ
    iou: float = 0.5
    workers: int = 2
    seed: int = 0
    train: dict = field(default_factory=lambda: {"dnpdl": {"max_iter": 8, "code_iter": 100}})

    def train_config(self, default_windows: tuple[float, ...], calibrate_null: bool = True,
                     features: FrameFeatures | None = None, tau: float | None = None,
                     n_atoms: int | None = None) -> TrainConfig:
        windows = tuple(self.window_lengths_s or default_windows)
        chosen = asdict(features) if features is not None else {}
        if tau is not None or n_atoms is not None:
            dnpdl = {**self.train.get("dnpdl", {})}
            dnpdl.update({} if tau is None else {"tau": tau})
            dnpdl.update({} if n_atoms is None else {"n_atoms": n_atoms})
            chosen["dnpdl"] = dnpdl
        return TrainConfig(n_words=self.n_words, adjacency=self.adjacency, window_lengths_s=windows,
                           random_state=self.seed, calibrate_null=calibrate_null, **{**self.train, **chosen})

    def thresholds_at(self, tau: float, power: float = 1.0) -> tuple[float, ...]:
        """The null-threshold candidates of decisions at ``tau`` and concentration power ``power``, in
        increasing order."""
        if power != 1.0 and power in self.power_null_thresholds:
            return tuple(sorted(self.power_null_thresholds[power]))
        return tuple(sorted(self.tau_null_thresholds.get(tau, self.null_thresholds)))

    def feature_candidates(self) -> list[FrameFeatures]:
        """The MSRC-12 frame-feature candidates in tie-breaking order."""
        return [FrameFeatures(b, v, h, a) for b in dict.fromkeys(self.body_components)
                for v in dict.fromkeys(self.velocity_spans) for h in dict.fromkeys(self.heading_components)
                for a in dict.fromkeys(self.accelerations)]

    def engine_options(self) -> dict[str, float]:
        """The :class:`Engine` options every replay of the protocol shares."""
        return {"enter": self.enter, "exit": self.exit, "decision_rate_hz": self.decision_rate_hz}


# -- replay ----------------------------------------------------------------------------------------


def replay(bundle: Any, clip: Clip, stream: str = "eval", **options: Any) -> list[Decision]:
    """Every decision the engine (built with ``options``) makes on ``clip`` replayed as one stream."""
    engine = Engine(bundle, **options)
    decisions = []
    for message in ClipSource(clip, stream=stream, speed=0):
        decision = engine.process(message, now=0.0)
        if decision is not None:
            decisions.append(decision)
    return decisions


def frame_predictions(decisions: Sequence[Decision], n_frames: int) -> np.ndarray:
    """Per frame, the smoothed label of the latest decision at or before it ('' for none).

    Returns
    -------
    ndarray, shape (n_frames,), str
    """
    return _latest_labels([d.seq for d in decisions], [d.label for d in decisions], n_frames)


def _latest_labels(seqs: Sequence[int], labels: Sequence[str | None], n_frames: int) -> np.ndarray:
    """Per frame, the label at the latest of ``seqs`` at or before it ('' for None and before the first)."""
    ends = np.asarray(seqs, dtype=np.intp)
    named = np.asarray([label or "" for label in labels] + [""], dtype=str)
    return named[np.searchsorted(ends, np.arange(n_frames), side="right") - 1]


def detections(decisions: Sequence[Decision], times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Times (from ``times``, indexed by seq) and labels of the decisions' ``action`` events."""
    return _actions(((d.seq, d.events) for d in decisions), times)


def _actions(seq_events: Iterable[tuple[int, Sequence[SegmentEvent]]], times: np.ndarray,
             ) -> tuple[np.ndarray, np.ndarray]:
    """Times and labels of the ``action`` events among (seq, events) pairs."""
    found = [(times[min(seq, len(times) - 1)], e.label) for seq, events in seq_events for e in events
             if e.kind == EVENT_ACTION]
    return np.asarray([t for t, _ in found], dtype=float), np.asarray([lab for _, lab in found], dtype=str)


def cut(clip: Clip, start: int, stop: int, label: str) -> Clip:
    """Frames ``[start, stop)`` of a clip as a labelled clip of its own."""
    valid = None if clip.valid is None else clip.valid[start:stop]
    return replace(clip, positions=clip.positions[start:stop], valid=valid, frame_labels=None, label=label,
                   source=f"{clip.source}[{start}:{stop}]")


def label_segments(clip: Clip, min_frames: int = 2) -> list[Clip]:
    """A continuous recording cut into one clip per run of equal ``frame_labels`` (background '' left out)."""
    return [cut(clip, s, e, name) for name, s, e in stream_metrics.segments(clip.frame_labels)
            if name and e - s >= min_frames]


# -- per-frame protocols (CMU mocap6, held-out streams) ---------------------------------------------


@dataclass
class FrameRun:
    """Truth and prediction of one replayed stream."""

    name: str
    fps: float
    truth: np.ndarray
    pred: np.ndarray


def run_frames(bundle: Any, streams: Sequence[Clip], config: StreamEvalConfig,
               **engine_options: Any) -> list[FrameRun]:
    """Replay each labelled stream (through an engine with ``engine_options`` too) and read per-frame
    predictions."""
    runs = []
    for k, clip in enumerate(streams):
        decisions = replay(bundle, clip, stream=f"s{k}", **config.engine_options(), **engine_options)
        runs.append(FrameRun(Path(clip.source or f"stream{k}").name, clip.fps, np.asarray(clip.frame_labels, str),
                             frame_predictions(decisions, clip.n_frames)))
    return runs


def frame_row(runs: Sequence[FrameRun], iou: float) -> dict[str, Any]:
    """The result row of per-frame protocols, over all runs' frames."""
    truth = np.concatenate([r.truth for r in runs])
    pred = np.concatenate([r.pred for r in runs])
    seg = stream_metrics.segment_f1(truth, pred, iou=iou)
    delays = np.concatenate([stream_metrics.time_to_label(r.truth, r.pred, r.fps).delays_s for r in runs])
    hit = delays[~np.isnan(delays)]
    per_class_acc = stream_metrics.per_class_frame_accuracy(truth, pred)
    per_class = {name: {"frame_accuracy": acc,
                        "segment_f1": seg.per_label[name].f1 if name in seg.per_label else 0.0}
                 for name, acc in per_class_acc.items()}
    return {
        "method": METHOD,
        "frame_accuracy": stream_metrics.frame_accuracy(truth, pred),
        "segment_f1": seg.overall.f1,
        "segment_precision": seg.overall.precision,
        "segment_recall": seg.overall.recall,
        "time_to_label_median_s": float(np.median(hit)) if len(hit) else None,
        "time_to_label_missed": float(1 - len(hit) / len(delays)) if len(delays) else None,
        "frames": int(len(truth)),
        "per_class": per_class,
        "streams": [{"stream": r.name, "frame_accuracy": stream_metrics.frame_accuracy(r.truth, r.pred)}
                    for r in runs],
    }


def downsample(clip: Clip, fps: float | None) -> Clip:
    """Every n-th frame so the rate is about ``fps`` (unchanged when None or already slower)."""
    step = 1 if fps is None else max(1, int(round(clip.fps / fps)))
    if step == 1:
        return clip
    labels = None if clip.frame_labels is None else clip.frame_labels[::step]
    valid = None if clip.valid is None else clip.valid[::step]
    return replace(clip, positions=clip.positions[::step], fps=clip.fps / step, valid=valid, frame_labels=labels)


# -- re-deciding replayed decisions (the protocols' searches) ---------------------------------------


def smooth_again(decisions: Sequence[Decision], threshold: float, options: dict[str, Any],
                 neighbor_veto: bool = False, still: bool = True,
                 concentration_power: float = 1.0, null_classes: Collection[str] = ()) -> list[Decision]:
    """The decisions of an engine with null threshold ``threshold``, from those of one without a threshold.

    Null rejection and smoothing act after classification and never feed back
    into it, so the windows' labels and confidences are the same at every
    threshold: only the raw labels below ``threshold`` (and, with
    ``neighbor_veto``, those their nearest library clip contradicts) become
    None and the smoother (built as the engine builds it) runs again.

    Parameters
    ----------
    decisions : sequence of Decision
        One stream's decisions from an engine whose bundle has no null threshold.  A decision
        without a raw label or scores is the end of the stream (its events come from resetting the
        smoother) and is left out.
    threshold : float
    options : dict
        The engine's options; its ``enter``, ``exit`` and ``action_delays`` (if any) are read.
    neighbor_veto : bool
        The engine's ``neighbor_veto``; the decisions must come from an engine without it.
    still : bool
        Whether a still decision (``Decision.still``) is "no action", as the engine with the bundle's
        stillness threshold makes it; False names it by its scores, as the engine without one would.
    concentration_power : float
        The engine's ``concentration_power``; the decisions must come from an engine at 1 with at
        least two classes in their ``scores`` (the confidence is re-derived from them) and one window
        length (with several, the window a decision goes by depends on the power too).
    null_classes : collection of str
        The bundle's ``null_classes``: a decision naming one has no raw label.

    Returns
    -------
    list of Decision

    See Also
    --------
    resmoothed_frames, resmoothed_detections : what the protocols' searches read of these decisions, without
        building them.
    """
    return [replace(d, label=smoothed.label, raw_label=raw, confidence=confidence, events=smoothed.events)
            for d, raw, confidence, smoothed in _resmoothed(decisions, threshold, options, neighbor_veto, still,
                                                             concentration_power, null_classes)]


def resmoothed_frames(decisions: Sequence[Decision], n_frames: int, threshold: float, options: dict[str, Any],
                      still: bool = True) -> np.ndarray:
    """``frame_predictions(smooth_again(decisions, threshold, options, still=still), n_frames)``.

    The CMU protocol's search re-smooths every inner fold's decisions thousands of times; building a
    Decision per decision each time was most of its run time.
    """
    seqs, labels = [], []
    for d, _, _, smoothed in _resmoothed(decisions, threshold, options, False, still, 1.0, ()):
        seqs.append(d.seq)
        labels.append(smoothed.label)
    return _latest_labels(seqs, labels, n_frames)


def resmoothed_detections(decisions: Sequence[Decision], times: np.ndarray, threshold: float,
                          options: dict[str, Any], neighbor_veto: bool = False, still: bool = True,
                          concentration_power: float = 1.0, null_classes: Collection[str] = (),
                          ) -> tuple[np.ndarray, np.ndarray]:
    """``detections(smooth_again(decisions, …), times)``: the MSRC-12 search's view, without building decisions."""
    return _actions(((d.seq, smoothed.events) for d, _, _, smoothed in _resmoothed(
        decisions, threshold, options, neighbor_veto, still, concentration_power, null_classes)), times)


def _resmoothed(decisions: Sequence[Decision], threshold: float, options: dict[str, Any], neighbor_veto: bool,
                still: bool, concentration_power: float, null_classes: Collection[str],
                ) -> Iterator[tuple[Decision, str | None, float, Smoothed]]:
    """Per decision kept by :func:`smooth_again`: it, its raw label, its confidence and what the smoother made of it."""
    smoother = HysteresisSmoother(enter=options["enter"], exit=options["exit"],
                                  action_delays=options.get("action_delays"))
    for d in decisions:
        if d.raw_label is None and not d.scores:
            continue
        named = d.raw_label if d.raw_label is not None else d.scores[0][0]
        confidence = d.confidence if concentration_power == 1.0 else powered_confidence(d, concentration_power)
        known = confidence >= threshold and not (still and d.still) and named not in null_classes \
            and not (neighbor_veto and neighbor_vetoes(named, d.neighbors))
        raw = named if known else None
        yield d, raw, confidence, smoother.update(raw, confidence, d.t)


def powered_confidence(d: Decision, power: float) -> float:
    """A decision's confidence at another ``concentration_power``: ``margin_confidence`` of its two best
    scores, as the engine computes it, in plain floats (the searches derive it millions of times; the same
    operations on the same doubles give the same value)."""
    if len(d.scores) < 2:
        return d.confidence
    first, second = d.scores[0][1], d.scores[1][1]
    return (1.0 - second / first) * d.concentration ** power if first > 0 else 0.0


# -- whole clips replayed one by one (HDM05 replay) ---------------------------------------------


def clip_replay_row(bundle: Any, clips: Sequence[Clip], config: StreamEvalConfig,
                    settle_s: float = 1.0, **engine_options: Any) -> dict[str, Any]:
    """Each clip replayed alone (through an engine with ``engine_options`` too): the share of its decisions
    after ``settle_s`` that name its class."""
    shares, nulls, per_class = [], [], {}
    for k, clip in enumerate(clips):
        # Decisions that begin or end a segment are left out (the stream's last one ends it);
        # an ``action`` event leaves the label as it is.
        labels = [d.label for d in replay(bundle, clip, f"clip{k}", **config.engine_options(), **engine_options)
                  if d.seq >= settle_s * clip.fps and not any(e.kind in SEGMENT_EVENTS for e in d.events)]
        if not labels:
            continue
        share = float(np.mean([label == clip.label for label in labels]))
        shares.append(share)
        nulls.append(float(np.mean([label is None for label in labels])))
        per_class.setdefault(clip.label, []).append(share)
    shares_arr = np.asarray(shares)
    return {
        "method": "ta-bow+dnp-dl",
        "decision_accuracy": float(shares_arr.mean()),
        "clips_at_90": float(np.mean(shares_arr >= 0.9)),
        "null_share": float(np.mean(nulls)),
        "clips": len(shares),
        "per_class": {label: {"decision_accuracy": float(np.mean(v))} for label, v in sorted(per_class.items())},
    }


# -- reports ----------------------------------------------------------------------------------------


def markdown_table(row: dict[str, Any]) -> str:
    """The overall figures of one result row and its per-class breakdown as Markdown."""
    columns = [k for k in ("f1", "precision", "recall", "latency_median_s", "latency_p90_s", "frame_accuracy",
                           "segment_f1", "time_to_label_median_s", "decision_accuracy", "clips_at_90", "null_share")
               if k in row]
    lines = ["| class | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns),
             f"| **all** ({row['method']}) | " + " | ".join(_cell(row.get(k)) for k in columns) + " |"]
    for name, figures in row["per_class"].items():
        lines.append(f"| {name} | " + " | ".join(_cell(figures.get(k)) for k in columns) + " |")
    return "\n".join(lines)


def _cell(value: Any) -> str:
    return "" if value is None else f"{value:.3f}"


def plot_frame_runs(directory: str | Path, runs: Sequence[FrameRun], prefix: str) -> list[Path]:
    """One PNG per stream: true and predicted label over time as two coloured bands."""
    plt = pyplot()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    names = sorted({*np.concatenate([r.truth for r in runs]).tolist(), *np.concatenate([r.pred for r in runs])})
    index = {n: i for i, n in enumerate(names)}
    written = []
    for k, run in enumerate(runs):
        bands = np.stack([[index[x] for x in run.truth], [index[x] for x in run.pred]])
        fig, ax = plt.subplots(figsize=(10, 2.4))
        image = ax.imshow(bands, aspect="auto", interpolation="nearest", cmap="tab20", vmin=0, vmax=19,
                          extent=(0, len(run.truth) / run.fps, 1.5, -0.5))
        ax.set_yticks([0, 1], ["truth", "prediction"])
        ax.set_xlabel("time (s)")
        ax.set_title(f"{run.name}: frame accuracy {stream_metrics.frame_accuracy(run.truth, run.pred):.3f}")
        bar = fig.colorbar(image, ax=ax, ticks=range(len(names)))
        bar.ax.set_yticklabels([n or "(none)" for n in names], fontsize=6)
        written.append(save_figure(fig, directory / f"{prefix}-{k:02d}-timeline.png"))
    return written
