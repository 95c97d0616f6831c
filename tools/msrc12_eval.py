"""MSRC-12 action points (DESIGN §8, stream level): ``tabow eval msrc12``, and what ``tabow train msrc12``
trains on.

Each fold leaves persons out.  Its training persons give the gesture instances around their action points and
the background between them, a class whose decisions are no action; a fifth of them, the development persons,
choose the fold's live settings (:class:`LiveSettings`: features, τ, null threshold, neighbour veto, atoms,
ensemble, stillness, confidence) by action-point F1, replayed once per candidate bundle and re-decided for the
rest (:func:`~tabow.tools.stream_eval.resmoothed_detections`).  The test persons' streams are then replayed
through the engine the server runs, and each ``action`` event within the tolerance of an action point of its
gesture detects it.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from tabow.engine.recognizer import LIVE_CODE_ITER, Decision
from tabow.models.serving import ServingSettings
from tabow.streamer.clip import Clip

from . import stream_metrics
from .augmentation import resample_speed
from .msrc12_config import Msrc12Config
from .reports import pyplot, save_figure
from .stream_eval import METHOD, FrameFeatures, cut, detections, replay, resmoothed_detections
from .training import TrainConfig, still_threshold_of, train_bundle, train_bundles
from .workers import map_jobs

log = logging.getLogger(__name__)

BACKGROUND = "background"
# How a model of MSRC-12's gestures is served (its bundle's serving settings, from `tabow train msrc12`): as
# folds 1 and 5 of the protocol chose on their development persons (fold 4 the same with 20 atoms).
MSRC12_SERVING = ServingSettings(code_iter=30, neighbor_veto=True, concentration_power=0.0, null_threshold=0.25)


def msrc12_training_clips(streams: Sequence[Any], config: Msrc12Config, max_per_class: int) -> list[Clip]:
    """Gesture instances around each action point, and background spans far from all of them (``max_per_class``
    of each label at most), each kept instance with its time-shifted and speed-resampled copies.

    The cap draws among the unshifted instances, so ``instance_shifts_s`` and ``speed_factors`` add copies
    of the same instances rather than replacing some of them.
    """
    base: list[Clip] = []
    shifted: list[list[Clip]] = []
    for s in streams:
        times, points = s.times, np.asarray([p.time_s for p in s.action_points])
        for p in s.action_points:
            clip = _instance(s, p.time_s, config, 0.0)
            if clip is not None:
                base.append(clip)
                shifted.append([c for shift in config.instance_shifts_s
                                if (c := _instance(s, p.time_s, config, shift)) is not None])
        far = np.abs(times[:, None] - points[None, :]).min(axis=1) > config.background_margin_s if len(points) \
            else np.ones(len(times), dtype=bool)
        runs = stream_metrics.segments(np.where(far, BACKGROUND, ""))
        for name, a, b in runs:
            if name and b - a >= config.before_s * s.clip.fps:
                base.append(cut(s.clip, a, b, BACKGROUND))
                shifted.append([])
    keep = _cap_mask([c.label for c in base], max_per_class, config.seed)
    kept = [c for k in np.flatnonzero(keep) for c in (base[k], *shifted[k])]
    return [r for c in kept for r in (c, *(resample_speed(c, f) for f in config.speed_factors))]


def _instance(stream: Any, point_s: float, config: Msrc12Config, shift_s: float) -> Clip | None:
    """The gesture instance ``[ap - before_s, ap + after_s]`` moved by ``shift_s``; None under two frames."""
    start = point_s - config.before_s + shift_s
    a, b = np.searchsorted(stream.times, [start, point_s + config.after_s + shift_s])
    if b - a < 2:
        return None
    clip = cut(stream.clip, int(a), int(b), stream.clip.label)
    return clip if shift_s == 0.0 else replace(clip, source=f"{clip.source}{shift_s:+g}s")


def _cap_mask(labels: Sequence[str], limit: int, seed: int) -> np.ndarray:
    """Boolean mask keeping at most ``limit`` entries of each label, drawn at random."""
    rng = np.random.default_rng(seed)
    labels = np.asarray(labels)
    keep = np.zeros(len(labels), dtype=bool)
    for label in np.unique(labels):
        members = np.flatnonzero(labels == label)
        keep[rng.permutation(members)[:limit]] = True
    return keep


def person_folds(persons: Sequence[int], n_folds: int) -> list[list[int]]:
    """Persons dealt round-robin into ``n_folds`` test groups (sorted, so folds are reproducible)."""
    persons = sorted(set(persons))
    n_folds = max(1, min(n_folds, len(persons)))
    return [persons[k::n_folds] for k in range(n_folds)]


@dataclass
class PointRun:
    """Action points and detections of one replayed MSRC-12 stream."""

    name: str
    person: int
    truth_times: np.ndarray
    truth_labels: np.ndarray
    det_times: np.ndarray
    det_labels: np.ndarray
    null_threshold: float | None = None
    code_iter: int | None = None
    tau: float | None = None


@dataclass(frozen=True)
class LiveSettings:
    """What a fold chose on its development persons: training instances per class, null threshold, FISTA steps,
    frame features, the DNP-DL τ of the decisions, the neighbour veto, atoms per class and whether every
    frame-feature candidate decides together (``ensemble``; ``features`` is then the first, whose bundle's
    library gives the neighbours), whether a still body is no action (``still``), the engine's
    ``concentration_power``, its ``action_delays`` (label, seconds) and its ``end_actions`` (the gestures whose
    ``action`` events come at their segments' ends), measured with the rest chosen; and
    where it was chosen: the development persons (``dev_persons``) and the F1 it read on them (``dev_f1``)."""

    max_per_class: int
    null_threshold: float
    code_iter: int
    features: FrameFeatures = FrameFeatures()
    tau: float = 0.001
    neighbor_veto: bool = False
    n_atoms: int | None = None
    ensemble: bool = False
    still: bool = False
    concentration_power: float = 1.0
    action_delays: tuple[tuple[str, float], ...] = ()
    end_actions: tuple[str, ...] = ()
    dev_persons: tuple[int, ...] = ()
    dev_f1: float | None = None


def msrc12_fold(root: str, train_persons: list[int], test_persons: list[int], config: Msrc12Config,
                max_streams: int | None, gestures: list[int] | None = None,
                ) -> tuple[list[PointRun], LiveSettings | None]:
    """Train on ``train_persons``' streams, replay (up to ``max_streams`` of) ``test_persons``' (of ``gestures``).

    Returns the test streams' runs and the settings chosen on the development persons (None without
    ``null_thresholds``: then the first cap and features and the calibrated threshold).
    """
    from tabow.streamer.datasets import load_msrc12

    bundle, code_iter, chosen, members = msrc12_fold_bundle(
        load_msrc12(root, persons=train_persons, gestures=gestures), config)
    test = load_msrc12(root, persons=test_persons, gestures=gestures)[:max_streams]
    return msrc12_replay(bundle, test, config, code_iter, members=members, **fold_options(chosen)), chosen


def msrc12_fold_bundle(train: Sequence[Any], config: Msrc12Config,
                       ) -> tuple[Any, int, LiveSettings | None, list[Any]]:
    """The bundle (and ensemble members) a fold's test streams are replayed into, trained on all its ``train`` streams.

    Returns
    -------
    bundle : ModelBundle
        With the chosen features, τ and null threshold (without ``null_thresholds``: the first cap and
        features, the τ of ``config.train`` and the calibrated threshold).
    code_iter : int
        FISTA steps per live decision.
    chosen : LiveSettings or None
        What the development persons chose.
    members : list of ModelBundle
        The engine's ensemble members (the other frame-feature variants when ``chosen.ensemble``), else empty.
    """
    chosen = select_live_settings(train, config) if config.null_thresholds else None
    if chosen is None:
        bundle = train_bundle(msrc12_training_clips(train, config, config.max_per_class[0]),
                              msrc12_train_config(config, features=config.feature_candidates()[0]))
        return bundle, LIVE_CODE_ITER, None, []
    # A threshold chosen on development persons replaces the calibrated one, so none is calibrated then;
    # τ goes into the DNP-DL parameters, so the bundle's classifier (and any engine loading it) decides with it.
    clips = msrc12_training_clips(train, config, chosen.max_per_class)
    variants = config.feature_candidates() if chosen.ensemble else [chosen.features]
    windows = [None, *config.member_window_lengths_s] if chosen.ensemble else [None]
    bundle, *members = [train_bundle(clips, msrc12_train_config(config, calibrate_null=False, features=features,
                                                                tau=chosen.tau, n_atoms=chosen.n_atoms,
                                                                window_s=window_s))
                        for window_s in windows for features in variants]
    still = gesture_still_threshold(bundle, clips, config.still_quantile) if chosen.still else None
    return replace(bundle, null_threshold=chosen.null_threshold, still_threshold=still), chosen.code_iter, chosen, \
        members


def msrc12_train_config(config: Msrc12Config, window_s: float | None = None, **options: Any) -> TrainConfig:
    """The :class:`TrainConfig` of an MSRC-12 bundle (``options``: those of ``StreamEvalConfig.train_config``):
    1 s windows (``window_s`` alone: an ensemble member's own), the background between gestures a class whose
    decisions are no action, and (when it calibrates) the stillness threshold the ``still_quantile`` of the
    gesture instances' spreads."""
    train = replace(config.train_config((1.0,), **options), null_classes=(BACKGROUND,),
                    still_quantile=config.still_quantile)
    return train if window_s is None else replace(train, window_lengths_s=(float(window_s),))


def gesture_still_threshold(bundle: Any, clips: Sequence[Clip], quantile: float | None) -> float | None:
    """The ``quantile`` of the 1 s pose spreads of the gesture instances among ``clips`` (those not of the
    bundle's null classes; None: none)."""
    return still_threshold_of(bundle.featurizer, [c for c in clips if c.label not in bundle.null_classes], 1.0,
                              quantile)


def fold_options(chosen: LiveSettings | None) -> dict[str, Any]:
    """Engine options besides the FISTA budget that a fold's choice sets."""
    return {} if chosen is None else {"neighbor_veto": chosen.neighbor_veto,
                                      "concentration_power": chosen.concentration_power,
                                      "action_delays": dict(chosen.action_delays),
                                      "end_actions": chosen.end_actions}


def select_live_settings(streams: Sequence[Any], config: Msrc12Config) -> LiveSettings:
    """The candidate cap, features, τ, threshold and FISTA budget of best action-point F1 on held-out training persons.

    Ties go to the smaller cap, then the single features before their ensemble, then the earlier features,
    then the earlier atoms size, then the earlier τ, then the fewer steps, then the earlier concentration
    power, then the lower threshold.  A bundle is trained per cap, features and atoms size and re-decided
    at each τ over the same dictionary (:func:`train_bundles`); the development streams are replayed once per
    bundle (or ensemble), τ and budget without a threshold, and each threshold's decisions
    are derived from those by :func:`~tabow.tools.stream_eval.smooth_again`.
    """
    fit, dev, dev_persons = development_split(streams, config)
    options = config.engine_options()
    candidates, scores, best_found, best_score = [], [], None, -1.0
    for partial, bundle, members in candidate_bundles(fit, config):
        for code_iter in sorted(set(config.code_iters or (LIVE_CODE_ITER,))):
            replayed = [replay(bundle, s.clip, stream=stream_name(s, k), code_iter=code_iter, members=members,
                               **options) for k, s in enumerate(dev)]
            stillness = (False, True) if bundle.still_threshold is not None else (False,)
            for power, still, veto in itertools.product(dict.fromkeys(config.concentration_powers), stillness,
                                                        dict.fromkeys(config.neighbor_vetoes)):
                for t in config.thresholds_at(partial.tau, power):
                    candidates.append(replace(partial, null_threshold=t, code_iter=code_iter, neighbor_veto=veto,
                                              still=still, concentration_power=power))
                    found = [resmoothed_detections(d, s.times, t, options, veto, still, power, bundle.null_classes)
                             for s, d in zip(dev, replayed)]
                    scores.append(point_row([detected_run(s, *f, t) for s, f in zip(dev, found)],
                                            config.tolerance_s)["f1"])
                    if scores[-1] > best_score:
                        best_score, best_found, best_replayed = scores[-1], found, (replayed, bundle.null_classes)
    best = replace(candidates[int(np.argmax(scores))], dev_persons=tuple(sorted(dev_persons)),
                   dev_f1=float(max(scores)))
    log.info("chosen on persons %s: %s (F1 %s)", sorted(dev_persons), describe_settings(best),
             ", ".join(f"{describe_settings(c)}: {f:.3f}" for c, f in zip(candidates, scores)))
    if config.end_action_margin is not None:
        best = replace(best, end_actions=end_actions_for(dev, *best_replayed, best, config))
        log.info("action events at the segments' ends on persons %s: %s", sorted(dev_persons),
                 ", ".join(best.end_actions) or "none")
    if config.action_delay_target_s is None:
        return best
    delays = action_delays_for(dev, best_found, config.action_delay_target_s, min_count=ACTION_DELAY_MIN_DETECTIONS)
    log.info("action delays on persons %s: %s", sorted(dev_persons), delays or "none")
    return replace(best, action_delays=tuple(sorted(delays.items())))


def end_actions_for(dev: Sequence[Any], decisions: Sequence[Sequence[Any]], null_classes: Sequence[str],
                    chosen: LiveSettings, config: Msrc12Config) -> tuple[str, ...]:
    """The gestures whose development F1 with their ``action`` events at their segments' ends beats that at
    their confidence peaks by more than ``config.end_action_margin``, with the rest of ``chosen``.

    ``decisions`` are the development streams' replays by ``chosen``'s bundle, without a threshold.  A
    gesture's events match its own action points only, so its F1 does not depend on where the others'
    events come: one resmoothing with every gesture at its ends gives each one's.
    """
    gestures = sorted({s.clip.label for s in dev})
    rows = []
    for end_actions in ((), gestures):
        options = {**config.engine_options(), "end_actions": end_actions}
        found = [resmoothed_detections(d, s.times, chosen.null_threshold, options, chosen.neighbor_veto,
                                       chosen.still, chosen.concentration_power, null_classes)
                 for s, d in zip(dev, decisions)]
        rows.append(point_row([detected_run(s, *f, chosen.null_threshold) for s, f in zip(dev, found)],
                              config.tolerance_s)["per_class"])
    peaks, ends = rows
    return tuple(g for g in gestures if g in peaks and g in ends
                 and ends[g]["f1"] > peaks[g]["f1"] + config.end_action_margin)


# A gesture with fewer detections near its action points on the development persons keeps its events at its
# peaks (an MSRC-12 fold's development persons perform each gesture in several streams of about ten).
ACTION_DELAY_MIN_DETECTIONS = 10


def action_delays_for(streams: Sequence[Any], found: Sequence[tuple[np.ndarray, np.ndarray]], target_s: float,
                      reach_s: float = 2.0, min_count: int = ACTION_DELAY_MIN_DETECTIONS) -> dict[str, float]:
    """Per gesture, how much later its detections must be reported for their median offset to be ``target_s``.

    Parameters
    ----------
    streams : sequence of MSRC12Stream
        Each repeats one gesture (its clip's label) at its action points.
    found : sequence of (times, labels)
        Each stream's detections (seconds, gestures).
    target_s : float
        The median time from the action point a gesture's detections should have.
    reach_s : float
        Only detections of the stream's gesture within this many seconds of an action point count.
    min_count : int
        A gesture with fewer such detections gets no delay.

    Returns
    -------
    dict of str to float
        Delays in seconds (rounded to 0.01 s), only for gestures whose median is earlier than ``target_s``.
    """
    offsets: dict[str, list[float]] = {}
    for stream, (times, labels) in zip(streams, found):
        points = np.asarray([p.time_s for p in stream.action_points], dtype=float)
        mine = np.asarray(times, dtype=float)[np.asarray(labels) == stream.clip.label]
        if len(points) == 0 or len(mine) == 0:
            continue
        nearest = mine - points[np.abs(mine[:, None] - points[None, :]).argmin(axis=1)]
        offsets.setdefault(stream.clip.label, []).extend(nearest[np.abs(nearest) <= reach_s].tolist())
    delays = {label: round(target_s - float(np.median(o)), 2) for label, o in offsets.items() if len(o) >= min_count}
    return {label: d for label, d in sorted(delays.items()) if d > 0}


def development_split(streams: Sequence[Any], config: Msrc12Config) -> tuple[list[Any], list[Any], set[int]]:
    """Streams that fit the candidate bundles, development streams (of ``config.dev_persons``, or without them
    the last fifth of the persons), those persons."""
    persons = sorted({s.person for s in streams})
    dev_persons = set(config.dev_persons) & set(persons) if config.dev_persons else \
        set(persons[len(persons) - max(1, len(persons) // 5):])
    fit = [s for s in streams if s.person not in dev_persons]
    dev = [s for s in streams if s.person in dev_persons][:config.dev_streams]
    if not fit or not dev:
        raise ValueError("choosing the null threshold needs streams of at least two training persons")
    return fit, dev, dev_persons


def candidate_bundles(fit: Sequence[Any], config: Msrc12Config,
                       ) -> Iterator[tuple[LiveSettings, Any, list[Any]]]:
    """Per cap, features, atoms and τ (in tie-break order), the settings so far, the bundle trained on ``fit``
    and its ensemble members (then the ensembles of every features candidate, per atoms and τ)."""
    taus = list(dict.fromkeys(config.taus))
    variants = config.feature_candidates()
    ensembles = True in config.feature_ensembles and len(variants) > 1
    for cap in sorted(set(config.max_per_class)):
        clips = msrc12_training_clips(fit, config, cap)
        trained = {}
        for features, atoms in itertools.product(variants, dict.fromkeys(config.dnpdl_atoms)):
            train = msrc12_train_config(config, calibrate_null=False, features=features, tau=taus[0], n_atoms=atoms)
            bundles = train_bundles(clips, train, [{"tau": tau} for tau in taus])
            for window_s in config.member_window_lengths_s if ensembles else ():
                scaled = train_bundles(clips, replace(train, window_lengths_s=(window_s,)), [{"tau": t} for t in taus])
                trained.update({(features, atoms, tau, window_s): b for tau, b in zip(taus, scaled)})
            # The decisions say whether they were still; the choice keeps or drops the gate (smooth_again).
            still = gesture_still_threshold(bundles[0], clips, config.still_quantile)
            bundles = [replace(b, still_threshold=still) for b in bundles]
            for tau, bundle in zip(taus, bundles):
                if False in config.feature_ensembles or not ensembles:
                    yield LiveSettings(cap, 0.0, LIVE_CODE_ITER, features, tau, n_atoms=atoms), bundle, []
                if ensembles:
                    trained[features, atoms, tau] = bundle
        if ensembles:
            for atoms, tau in itertools.product(dict.fromkeys(config.dnpdl_atoms), taus):
                first, *members = [trained[features, atoms, tau] for features in variants] + [
                    trained[features, atoms, tau, window_s] for window_s in config.member_window_lengths_s
                    for features in variants]
                yield LiveSettings(cap, 0.0, LIVE_CODE_ITER, variants[0], tau, n_atoms=atoms, ensemble=True), \
                    first, members


def describe_settings(settings: LiveSettings) -> str:
    """cap/threshold/steps/body/span/heading/acceleration/tau(/veto) of one candidate, for the log."""
    f = settings.features
    return (f"{settings.max_per_class}/{settings.null_threshold:.3g}/{settings.code_iter}/"
            f"{f.body_components}/{f.velocity_span_s:g}/{f.heading_components}/{int(f.acceleration)}/{settings.tau:g}"
            + ("/veto" if settings.neighbor_veto else "") + (f"/atoms {settings.n_atoms}" if settings.n_atoms else "")
            + ("/ensemble" if settings.ensemble else "") + ("/still" if settings.still else "")
            + (f"/power {settings.concentration_power:g}" if settings.concentration_power != 1.0 else "")
            + "".join(f"/{label} +{d:g} s" for label, d in settings.action_delays))


def msrc12_replay(bundle: Any, streams: Sequence[Any], config: Msrc12Config,
                  code_iter: int = LIVE_CODE_ITER, **engine_options: Any) -> list[PointRun]:
    """Replay MSRC-12 streams (``code_iter`` FISTA steps per decision, further ``engine_options``) and collect
    action points and detections.

    Each run records the threshold, steps and τ its decisions were made with (τ: the bundle classifier's).
    """
    options = {**config.engine_options(), "code_iter": code_iter, **engine_options}
    return [replace(point_run(s, replay(bundle, s.clip, stream=stream_name(s, k), **options), bundle.null_threshold),
                    code_iter=code_iter, tau=float(bundle.classifier.tau)) for k, s in enumerate(streams)]


def stream_name(stream: Any, k: int) -> str:
    # The engine places decisions at a phase fixed by the stream's name: the same name, the same decisions.
    return f"p{stream.person}-{k}"


def point_run(stream: Any, decisions: Sequence[Decision], null_threshold: float | None) -> PointRun:
    """One MSRC-12 stream's action points and the detections among its decisions."""
    return detected_run(stream, *detections(decisions, stream.times), null_threshold)


def detected_run(stream: Any, det_times: np.ndarray, det_labels: np.ndarray,
                 null_threshold: float | None) -> PointRun:
    """One MSRC-12 stream's action points and detections (times in seconds and gestures)."""
    return PointRun(Path(stream.clip.source).name, stream.person,
                    np.asarray([p.time_s for p in stream.action_points], dtype=float),
                    np.full(len(stream.action_points), stream.clip.label), det_times, det_labels, null_threshold)


def point_row(runs: Sequence[PointRun], tolerance_s: float) -> dict[str, Any]:
    """The MSRC-12 result row: matches made per stream, counted over all streams."""
    per_stream = [stream_metrics.match_action_points(r.truth_times, r.truth_labels, r.det_times, r.det_labels,
                                                     tolerance_s) for r in runs]
    true_labels = np.concatenate([r.truth_labels for r in runs])
    det_labels = np.concatenate([r.det_labels for r in runs])
    matched = np.concatenate([s.match_labels for s in per_stream])
    latencies = np.concatenate([s.latencies_s for s in per_stream])
    overall = stream_metrics.PRF.from_counts(len(true_labels), len(det_labels), len(matched))
    per_class = {}
    for name in sorted(set(true_labels.tolist()) | set(det_labels.tolist())):
        prf = stream_metrics.PRF.from_counts(int((true_labels == name).sum()), int((det_labels == name).sum()),
                                             int((matched == name).sum()))
        per_class[name] = {**prf.to_dict(), **_latency(latencies[matched == name])}
    persons = sorted({r.person for r in runs})
    by_person = {}
    for person in persons:
        mine = [s for s, r in zip(per_stream, runs) if r.person == person]
        prf = stream_metrics.PRF.from_counts(sum(s.overall.n_true for s in mine), sum(s.overall.n_pred for s in mine),
                                             sum(s.overall.n_matched for s in mine))
        by_person[f"p{person:02d}"] = prf.f1
    return {"method": METHOD, "tolerance_s": tolerance_s, "f1": overall.f1, "precision": overall.precision,
            "recall": overall.recall, **_latency(latencies), "n_action_points": overall.n_true,
            "n_detections": overall.n_pred, "streams": len(runs),
            "null_thresholds": sorted({r.null_threshold for r in runs if r.null_threshold is not None}),
            "code_iters": sorted({r.code_iter for r in runs if r.code_iter is not None}),
            "taus": sorted({r.tau for r in runs if r.tau is not None}),
            "per_class": per_class, "per_person_f1": by_person}


def _latency(latencies: np.ndarray) -> dict[str, float | None]:
    if len(latencies) == 0:
        return {"latency_median_s": None, "latency_p90_s": None}
    return {"latency_median_s": float(np.median(latencies)), "latency_p90_s": float(np.percentile(latencies, 90))}


def rotated_dev_persons(folds: Sequence[Sequence[int]], k: int) -> tuple[int, ...]:
    """Fold ``k``'s development persons when they rotate: a fifth of its training persons (at least one), taken
    from fold ``k + 1``'s test persons (the first fold's after the last), spread evenly over them."""
    following = sorted(folds[(k + 1) % len(folds)])
    n_train = sum(len(f) for j, f in enumerate(folds) if j != k)
    n_dev = min(len(following), max(1, n_train // 5))
    return tuple(following[int(i)] for i in np.round(np.linspace(0, len(following) - 1, n_dev)))


def fold_config(config: Msrc12Config, folds: Sequence[Sequence[int]], k: int) -> Msrc12Config:
    """``config`` as fold ``k`` of ``folds`` runs it: with its rotated development persons when
    ``config.dev_rotation`` (and none given)."""
    if not config.dev_rotation or config.dev_persons or len(folds) < 2:
        return config
    return replace(config, dev_persons=rotated_dev_persons(folds, k))


def evaluate_msrc12(root: str, persons: Sequence[int], config: Msrc12Config, max_streams: int | None,
                    say: Callable[[str], None], gestures: Sequence[int] | None = None,
                    ) -> tuple[dict[str, Any], list[PointRun]]:
    """Leave-persons-out folds over ``persons`` (streams of ``gestures``, default all); one row over all."""
    folds = person_folds(persons, config.folds)
    per_fold = None if max_streams is None else max(1, -(-max_streams // len(folds)))
    gestures = None if gestures is None else list(gestures)
    jobs = [(root, sorted(set(persons) - set(test)), test, fold_config(config, folds, k), per_fold, gestures)
            for k, test in enumerate(folds)]
    runs: list[PointRun] = []
    fold_rows = []
    for k, (batch, chosen) in map_jobs(msrc12_fold, jobs, config.workers):
        fold = point_row(batch, config.tolerance_s)
        say(f"fold {k + 1}/{len(folds)} (test persons {folds[k]}): F1 {fold['f1']:.3f}, decoded at tau "
            + "/".join(f"{tau:g}" for tau in fold["taus"]) + (
                "" if chosen is None
                else f", chose {describe_settings(chosen)} (cap/threshold/steps/body/span/heading/acceleration/tau)"
                     f" on persons {list(chosen.dev_persons)} (development F1 {chosen.dev_f1:.3f})"))
        # "taus": what the test streams' engine decoded with, from the fold's bundle (one value).
        fold_rows.append({"test_persons": folds[k], "f1": fold["f1"], "taus": fold["taus"],
                          "chosen": None if chosen is None else asdict(chosen)})
        runs += batch
    return {**point_row(runs, config.tolerance_s), "folds": fold_rows}, runs


def plot_point_runs(directory: str | Path, runs: Sequence[PointRun], prefix: str, limit: int = 12) -> list[Path]:
    """Action points (truth) and detections on a time line, one PNG per stream (the first ``limit``)."""
    plt = pyplot()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for k, run in enumerate(runs[:limit]):
        fig, ax = plt.subplots(figsize=(10, 2.4))
        ax.vlines(run.truth_times, 0.55, 1.45, colors="k", label="action point")
        right = run.det_labels == run.truth_labels[0] if len(run.truth_labels) else np.zeros(len(run.det_labels), bool)
        ax.vlines(run.det_times[right], -0.45, 0.45, colors="tab:green", label="detection (stream's gesture)")
        ax.vlines(run.det_times[~right], -0.45, 0.45, colors="tab:red", label="detection (other gesture)")
        for t, label in zip(run.det_times[~right], run.det_labels[~right]):
            ax.text(t, -0.5, label, rotation=90, fontsize=5, va="top")
        ax.set_yticks([0, 1], ["detections", "truth"])
        ax.set_ylim(-2.5, 1.6)
        ax.set_xlabel("time (s)")
        ax.set_title(f"{run.name} ({run.truth_labels[0] if len(run.truth_labels) else '?'})")
        ax.legend(fontsize=6, loc="upper right")
        written.append(save_figure(fig, directory / f"{prefix}-{k:02d}-timeline.png"))
    return written
