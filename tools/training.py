"""Training a model bundle from labelled clips: the offline pipeline end to end.

Stages (each timed, DESIGN §4): frame featurizer (bone normalisation,
pairwise distances, LPP), k-means codebook, TA-BoW of whole clips and of
windows cut at the engine's window lengths, DNP-DL (INN Laplacians inside),
and the null-rejection threshold, calibrated on held-out windows against
windows that straddle two clips of different classes (what the live engine
sees between actions).

The threshold is cross-fitted: the clips fall into folds, and for each fold a
probe DNP-DL fitted without it scores its windows, so every clip's windows
are scored once by a model that never saw them.  The probes and the final
DNP-DL are independent, so with ``n_jobs=2`` the probes fit in a second
process while the final model fits in this one, and the calibration and
DNP-DL timings overlap.
"""

from __future__ import annotations

import hashlib
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from tabow.engine.decisions import calibrate_null_threshold, rejection_score
from tabow.engine.stillness import calibrate_still_threshold, window_spreads
from tabow.models.adjacency import ADJACENCIES
from tabow.models.bundle import ModelBundle
from tabow.models.codebook import Codebook
from tabow.models.dictionary import DNPDL
from tabow.models.encoding import encode_codewords
from tabow.models.frames import FrameFeaturizer, usable_frames, usable_positions
from tabow.models.retrieval import Library
from tabow.models.serving import ServingSettings
from tabow.streamer.clip import Clip
from tabow.streamer.protocol import MAX_FPS
from tabow.tools.workers import die_with_parent, fork_context, one_thread, process_pool

log = logging.getLogger(__name__)
# Beyond this a clip's body is not in metres: arms spread and a tall actor's height are about 2 m.
MAX_BODY_EXTENT_M = 3.0


class NullCalibrationError(ValueError):
    """Training's null calibration found nothing to calibrate on: its held-out probes named no window right.

    Too few clips per class to hold some out.  The message says so and names no remedy, which depends on
    the caller: more clips, or (in Python) ``TrainConfig(calibrate_null=False)`` and a threshold of one's own.
    """


@dataclass
class TrainConfig:
    """Parameters of :func:`train_bundle` (all of them land in the bundle's metadata)."""

    n_words: int = 128
    n_components: int = 20
    velocity: bool = True
    standardize: bool = True
    # Beyond the paper (FrameFeaturizer): the body-frame and heading-frame blocks' PCA dimensions and the
    # velocity's span, 0 = off; acceleration adds each block's second derivative.
    body_components: int = 0
    velocity_span_s: float = 0.0
    heading_components: int = 0
    acceleration: bool = False
    input_power: float = 0.5
    adjacency: str = "run"
    window_lengths_s: tuple[float, ...] = (1.0, 2.0, 3.0)
    window_hop_s: float = 0.5
    max_lpp_samples: int = 6000
    max_codebook_frames: int = 40000
    # k-means restarts.  With a bd+bk model replaying dg (training actors only), 1, 2 and 4 restarts
    # gave the same codebook and 95.5 % of decisions right; each restart is 2 s of an HDM05 training.
    codebook_restarts: int = 1
    # Folds of the null calibration's cross-fit, so every clip's windows are scored once.  One held-out
    # quarter of the demo's library left its threshold to the lowest few of ~130 windows (0.02-0.33 over
    # six draws).
    calibration_folds: int = 2
    target_false_reject: float = 0.05
    # A held-out window's error (its right class rejected, a wrong one accepted) costs 1, a straddling
    # window accepted this much.  On the demo's generated motion the score hardly tells a still body
    # from an acting one: weight 1 took 12 points off the decisions right in actions to say no action
    # in 78 % of a long stillness; the stillness threshold below says it in all of it for under 2 points
    # (README, experiments/demo_null.py).  So by default only the held-out windows' errors count.
    straddle_weight: float = 0.0
    # Share of the training windows of the shortest length whose pose spread counts as still (the
    # engine says "no action" below it, engine/stillness.py); None: no stillness threshold.  Calibrated
    # with the null threshold, so not without calibrate_null.
    still_quantile: float | None = 0.01
    # False: no calibration probe and no threshold, for callers that choose the threshold themselves
    # (the MSRC-12 evaluation picks it on development persons); the probes are half the training time.
    calibrate_null: bool = True
    # Labels trained as classes whose decisions are no action (the bundle's null_classes: MSRC-12's
    # background between gestures); the stillness quantile is taken over the other clips.
    null_classes: tuple[str, ...] = ()
    dnpdl: dict = field(default_factory=dict)
    # The engine options the bundle is served with (ModelBundle.serving): a protocol's, none by default.
    serving: ServingSettings = ServingSettings()
    random_state: int = 0
    # Processes for the two independent DNP-DL fits (calibration probe and final model); 1 fits them in turn.
    n_jobs: int = 2

    def __post_init__(self) -> None:
        # One name given where names are wanted would be taken a character at a time.
        for name in ("null_classes", "window_lengths_s"):
            if isinstance(getattr(self, name), (str, bytes, int, float)):
                raise TypeError(f"TrainConfig: {name} is {getattr(self, name)!r}; give a sequence, e.g. "
                                f"({getattr(self, name)!r},)")
        if not isinstance(self.serving, ServingSettings):
            raise TypeError(f"TrainConfig: serving is {self.serving!r}; give a ServingSettings")
        # A float count (n_words=16.0) ran the features and codebook, then failed in DNP-DL.
        counts = ("n_words", "n_components", "body_components", "heading_components", "max_lpp_samples",
                  "max_codebook_frames", "codebook_restarts", "calibration_folds", "random_state", "n_jobs")
        wrong = [f"{name} is {getattr(self, name)!r}" for name in counts
                 if isinstance(getattr(self, name), bool) or not isinstance(getattr(self, name), (int, np.integer))]
        if wrong:
            raise TypeError(f"TrainConfig: {', '.join(wrong)}; give whole numbers")
        for name in counts:  # numpy's, as Python's: the bundle's metadata is JSON
            setattr(self, name, int(getattr(self, name)))
        # A model trained on a negative window or no words is silently useless; say so before any work.
        problems = [f"{name} must be {want}, got {getattr(self, name)!r}" for name, ok, want in (
            ("n_words", self.n_words >= 1, ">= 1"), ("n_components", self.n_components >= 1, ">= 1"),
            ("body_components", self.body_components >= 0, ">= 0"),
            ("heading_components", self.heading_components >= 0, ">= 0"),
            # A bundle's loader refuses a span over its shortest window (models.bundle_file.featurizer_params).
            ("velocity_span_s", math.isfinite(self.velocity_span_s) and 0 <= self.velocity_span_s
             <= min(self.window_lengths_s, default=math.inf), "finite, >= 0 and at most the shortest window"),
            ("input_power", math.isfinite(self.input_power) and self.input_power > 0, "finite, > 0"),
            ("adjacency", self.adjacency in ADJACENCIES, " or ".join(map(repr, ADJACENCIES))),
            ("window_lengths_s", bool(self.window_lengths_s) and all(math.isfinite(w) and w > 0
                                                                     for w in self.window_lengths_s),
             "one or more finite lengths > 0"),
            ("window_hop_s", math.isfinite(self.window_hop_s) and self.window_hop_s > 0, "finite, > 0"),
            ("still_quantile", self.still_quantile is None or 0 < self.still_quantile < 1, "None or in (0, 1)"),
            ("max_lpp_samples", self.max_lpp_samples >= 1, ">= 1"),
            ("max_codebook_frames", self.max_codebook_frames >= 1, ">= 1"),
            ("codebook_restarts", self.codebook_restarts >= 1, ">= 1"),
            ("calibration_folds", self.calibration_folds >= 2, ">= 2"),
            ("target_false_reject", 0 < self.target_false_reject < 1, "in (0, 1)"),
            ("straddle_weight", math.isfinite(self.straddle_weight) and self.straddle_weight >= 0, "finite, >= 0"),
            ("n_jobs", self.n_jobs >= 1, ">= 1"),
        ) if not ok]
        # A misspelt key would otherwise fail only when DNP-DL is fitted, after the features and codebook.
        known = DNPDL().get_params()
        unknown = sorted(set(self.dnpdl) - set(known))
        if unknown:
            problems.append(f"dnpdl has no parameter {', '.join(map(repr, unknown))}; it takes {', '.join(known)}")
        if problems:
            raise ValueError("TrainConfig: " + "; ".join(problems))


@dataclass
class WindowSet:
    """Codeword windows cut from clips: each window's codewords, label and source clip."""

    codewords: list[np.ndarray]
    labels: np.ndarray
    clip_index: np.ndarray


def cut_windows(codes: Sequence[np.ndarray], labels: Sequence[str], fps: Sequence[float],
                lengths_s: Sequence[float], hop_s: float) -> WindowSet:
    """Every whole clip plus windows of each length (seconds) at ``hop_s`` steps inside it."""
    windows, window_labels, owners = [], [], []
    for k, (c, label, rate) in enumerate(zip(codes, labels, fps)):
        windows.append(c)
        window_labels.append(label)
        owners.append(k)
        hop = max(1, round(hop_s * rate))
        for length_s in lengths_s:
            length = max(2, round(length_s * rate))
            for start in range(0, len(c) - length + 1, hop):
                windows.append(c[start:start + length])
                window_labels.append(label)
                owners.append(k)
    return WindowSet(windows, np.asarray(window_labels), np.asarray(owners))


def straddling_windows(codes: Sequence[np.ndarray], labels: Sequence[str], fps: Sequence[float],
                       lengths_s: Sequence[float], seed: int, n: int = 200) -> list[np.ndarray]:
    """Windows that join the end of one clip to the start of a clip of another class."""
    rng = np.random.default_rng(seed)
    labels = np.asarray(labels)
    out = []
    for _ in range(n * 4):
        if len(out) >= n:
            break
        a, b = rng.integers(len(codes), size=2)
        if labels[a] == labels[b]:
            continue
        length = max(2, round(float(rng.choice(lengths_s)) * fps[a]))
        half = length // 2
        if len(codes[a]) < half or len(codes[b]) < length - half:
            continue
        out.append(np.concatenate([codes[a][-half:], codes[b][:length - half]]))
    return out


def calibration_folds(labels: np.ndarray, n_folds: int, seed: int) -> np.ndarray:
    """Fold of each clip for the null calibration's cross-fit, -1 for a clip never held out.

    Each class's clips are dealt over the folds in a random order, so every fold holds about the same
    share of every class.  A class's only clip is never held out: no probe would know its class.
    """
    if n_folds < 2:
        raise ValueError(f"calibration_folds must be at least 2, got {n_folds}")
    rng = np.random.default_rng(seed)
    folds = np.full(len(labels), -1, dtype=np.intp)
    for label in np.unique(labels):
        members = rng.permutation(np.flatnonzero(labels == label))
        if len(members) > 1:
            folds[members] = (rng.integers(n_folds) + np.arange(len(members))) % n_folds
    return folds


def _scores(model: DNPDL, vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rejection scores of vectors under a fitted DNP-DL model, and the class each is named."""
    clf = model.classifier_
    codes = clf.sparse_code(vectors)
    residuals = clf.residuals_from_codes(vectors, codes)
    named = clf.classes[np.argmin(residuals, axis=1)]
    return rejection_score(residuals, codes, clf.atom_classes), named


def _probe_scores(vectors: np.ndarray, labels: np.ndarray, folds: np.ndarray, unknown: np.ndarray | None,
                  params: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, float]:
    """Fit one calibration probe per fold and score the windows it did not see.

    Parameters
    ----------
    vectors : ndarray, shape (n, 3w)
        TA-BoW of every window of the clips.
    labels : ndarray, shape (n,)
    folds : ndarray, shape (n,)
        Calibration fold of each window's clip (-1: never held out; all -1: one probe fitted on all
        windows scores them, optimistic but all there is).
    unknown : ndarray, shape (u, 3w), or None
        Windows straddling two clips of different classes; every probe scores them.
    params : dict
        DNPDL parameters.

    Returns
    -------
    known_scores : ndarray, shape (m,)
        Each held-out window's score under the probe that did not see it (m = windows with a fold).
    known_correct : ndarray of bool, shape (m,)
        Whether that probe named the window's class.
    unknown_scores : ndarray, shape (u * n_folds,), or None
    seconds : float
        Time taken here (in the worker process when the fits run in parallel).
    """
    start = time.perf_counter()
    held_outs = [folds == fold for fold in np.unique(folds[folds >= 0])]
    # Every class with one clip: nothing can be held out, so the one probe scores its own windows.
    splits = [(~held, held) for held in held_outs] or [(np.ones(len(labels), dtype=bool),) * 2]
    known, correct, straddles = [], [], []
    for fit, held in splits:
        probe = DNPDL(**params).fit(vectors[fit], labels[fit])
        scores, named = _scores(probe, vectors[held])
        known.append(scores)
        correct.append(named == labels[held])
        if unknown is not None:
            straddles.append(_scores(probe, unknown)[0])
    unknown_scores = np.concatenate(straddles) if straddles else None
    return np.concatenate(known), np.concatenate(correct), unknown_scores, time.perf_counter() - start


def _probe_scores_in_worker(*args: object) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, float]:
    """:func:`_probe_scores` with one BLAS and one OpenMP thread: the parent process uses the other core."""
    with one_thread():
        return _probe_scores(*args)


def train_bundle(clips: Sequence[Clip], config: TrainConfig | None = None,
                 progress: Callable[[str], None] | None = None,
                 extra_windows: Sequence[Clip] = ()) -> ModelBundle:
    """Fit the whole offline pipeline on labelled clips and return the model bundle.

    ``extra_windows`` are further labelled training windows taken as they are, for example windows
    across the boundary of two actions in a continuous recording, which no clip holds.  Their frames
    fit the features and the codebook as the clips' do (on CMU mocap6 leaving them out of that fit
    cost 3.4 points of per-frame accuracy), and each is one DNP-DL training window, not cut into
    shorter ones; they are not in the library and not in the null calibration.
    """
    return _train(clips, config or TrainConfig(), progress, extra_windows).bundle


def train_bundles(clips: Sequence[Clip], config: TrainConfig | None, decisions: Sequence[dict],
                  progress: Callable[[str], None] | None = None,
                  extra_windows: Sequence[Clip] = ()) -> list[ModelBundle]:
    """One bundle per set of DNP-DL decision parameters, all over one learnt pipeline and dictionary.

    The dictionary does not depend on the decision parameters (``DECISION_PARAMS`` of
    :mod:`tabow.models.dictionary`), so each further bundle costs a re-coding of the training windows
    (:meth:`DNPDL.with_decision`), not a training: the MSRC-12 evaluation validates τ this way.  Each
    bundle equals the one :func:`train_bundle` gives with those parameters in ``config.dnpdl``.

    Parameters
    ----------
    clips, config, progress, extra_windows
        As :func:`train_bundle`.  ``config.calibrate_null`` must be False when a set changes a
        parameter: the calibrated threshold holds for the decisions it was calibrated on only.
    decisions : sequence of dict
        Values of ``DECISION_PARAMS`` per bundle; an empty dict keeps ``config.dnpdl``'s.

    Returns
    -------
    list of ModelBundle
        In the order of ``decisions``.
    """
    config = config or TrainConfig()
    trained = _train(clips, config, progress, extra_windows)
    changed = [params for params in decisions if not trained.decides_with(params)]
    if changed and config.calibrate_null:
        raise ValueError(f"decision parameters {changed} differ from those the null threshold is calibrated for; "
                         "train with calibrate_null=False and choose the threshold per decision")
    return [trained.redecided(params) for params in decisions]


@dataclass
class _Trained:
    """A trained bundle with the DNP-DL estimator and windows its classifier came from."""

    bundle: ModelBundle
    model: DNPDL
    vectors: np.ndarray
    labels: np.ndarray

    def decides_with(self, params: dict) -> bool:
        """Whether the bundle's classifier already has these decision parameters."""
        current = self.model.get_params()
        return all(current[name] == value for name, value in params.items())

    def redecided(self, params: dict) -> ModelBundle:
        """The bundle with its classifier rebuilt at ``params`` over the same dictionary."""
        if self.decides_with(params):
            return self.bundle
        model = self.model.with_decision(self.vectors, self.labels, **params)
        config = dict(self.bundle.metadata["config"])
        config["dnpdl"] = {**config.get("dnpdl", {}), **params}
        return replace(self.bundle, classifier=model.classifier_, metadata={**self.bundle.metadata, "config": config})


# The share of clips left out of training (for too few usable frames) above which training warns.
LEFT_OUT_WARNING = 0.01


def _warn_of_slow_clips(clips: Sequence[Clip], shortest_s: float) -> None:
    """Name the clips whose frame rate leaves the shortest window under two frames (an fps off by a factor,
    which would shape the codebook, thresholds and windows without a word)."""
    slow = [c for c in clips if round(c.fps * shortest_s) < 2]
    if slow:
        log.warning("%d of %d clips are too slow for the %g s window, which holds under two of their frames "
                    "(fps wrong?): %s", len(slow), len(clips), shortest_s,
                    some_of([f"{c.source or c.label} ({c.fps:g} fps)" for c in slow]))


def _body_extents(clips: Sequence[Clip]) -> np.ndarray:
    """Each clip's median over its usable frames of a frame's largest extent along an axis (m in metres)."""
    return np.array([np.median(np.ptp(usable_positions(c), axis=1).max(axis=1)) for c in clips])


def some_of(names: Sequence[str], shown: int = 3) -> str:
    """The first ``shown`` of ``names`` and how many more: ``a, b, c and 4 more``."""
    more = f" and {len(names) - shown} more" if len(names) > shown else ""
    return ", ".join(names[:shown]) + more


def near_names(names: set[str]) -> list[list[str]]:
    """The groups of ``names`` that differ only in case or spacing (``Squat``, ``squat ``)."""
    groups: dict[str, list[str]] = {}
    for name in sorted(names):
        groups.setdefault(" ".join(name.split()).casefold(), []).append(name)
    return [group for group in groups.values() if len(group) > 1]


def warn_of_near_labels(labels: set[str]) -> None:
    """Warn of labels that differ only in case or spacing: each is a class of its own, which a folder gathered
    from several people easily holds by mistake."""
    near = near_names(labels)
    if near:
        log.warning("labels that differ only in case or spacing are classes of their own: %s",
                    "; ".join(", ".join(map(repr, names)) for names in near))


def warn_of_copies(clips: Sequence[Clip]) -> None:
    """Warn of clips whose frames are another clip's, byte for byte: a file copied into a folder twice trains
    twice, under another label it teaches one motion as two classes, and under another subject it is tested on
    what it was trained on."""
    first: dict[bytes, Clip] = {}
    copies: list[tuple[Clip, Clip]] = []
    for clip in clips:
        digest = hashlib.blake2b(str(clip.positions.shape).encode(), digest_size=16)
        digest.update(np.ascontiguousarray(clip.positions).view(np.uint8))
        key = digest.digest()
        if key in first:
            copies.append((first[key], clip))
        else:
            first[key] = clip
    if not copies:
        return
    relabelled = [(a, b) for a, b in copies if a.label != b.label]
    shown = relabelled or copies
    log.warning("%d clip(s) repeat another's frames exactly, %d of them under another label (%s)",
                len(copies), len(relabelled),
                some_of([f"{b.source or 'a clip'} = {a.source or 'a clip'}"
                         + (f" ({b.label!r} and {a.label!r})" if a.label != b.label else "") for a, b in shown]))


def _train(clips: Sequence[Clip], config: TrainConfig, progress: Callable[[str], None] | None,
           extra_windows: Sequence[Clip]) -> _Trained:
    """:func:`train_bundle`, keeping the DNP-DL estimator and its training windows."""
    recordings = [c.source or f"clip {k}" for k, c in enumerate(clips) if c.is_recording]
    if recordings:
        raise ValueError(f"{recordings[0]}{f' and {len(recordings) - 1} more' if len(recordings) > 1 else ''}: a "
                         "continuous recording (frame_labels, no clip label); train on its label segments "
                         "(tools.cmu_eval.recording_training_set)")
    warn_of_near_labels({c.label for c in clips} - {""})
    warn_of_copies(clips)
    usable = [bool(c.label) and usable_frames(c).sum() >= 2 for c in clips]
    kept = [c for c, ok in zip(clips, usable) if ok]
    if len(kept) < len(clips):
        unlabelled = sum(not c.label for c in clips)
        # A few instances lost to tracking among thousands (MSRC-12's folds) are routine; unlabelled clips or
        # a larger share say something is wrong with the data.
        level = logging.WARNING if unlabelled or len(kept) < (1 - LEFT_OUT_WARNING) * len(clips) else logging.INFO
        left = [c.source or f"clip {k}" for k, (c, ok) in enumerate(zip(clips, usable)) if not ok]
        log.log(level, "training on %d of %d clips: %d have no label, %d fewer than two usable frames (marked "
                "valid, at most a quarter of their joints lost): %s",
                len(kept), len(clips), unlabelled, len(clips) - unlabelled - len(kept), some_of(left))
        lost = sorted({c.label for c in clips if c.label} - {c.label for c in kept})
        if lost:
            log.warning("classes not learnt, none of their clips having two usable frames: %s",
                        ", ".join(map(repr, lost)))
    clips = kept
    extra = [w for w in extra_windows if w.label and usable_frames(w).sum() >= 2]
    if len({c.label for c in clips}) < 2:
        found = sorted({c.label for c in clips})
        raise ValueError("training needs labelled clips of at least two classes; "
                         + (f"all {len(clips)} usable clips are of class {found[0]!r}" if found
                            else "no clip is labelled and usable"))
    labels = {c.label for c in clips}
    absent = sorted(set(config.null_classes) - labels)
    if absent:
        raise ValueError(f"null classes {absent} label no training clip")
    # The engine refuses a model whose end actions it lacks: refused here, not at `tabow serve`.
    absent = sorted(set(config.serving.end_actions or ()) - labels)
    if absent:
        raise ValueError(f"end actions {absent} label no training clip; its classes: {', '.join(sorted(labels))}")
    # Per clip: one clip in millimetres among clips in metres moves no median, yet sets the bone lengths and
    # the stillness threshold a thousandfold.
    extents = _body_extents(clips)
    large = np.flatnonzero(extents > MAX_BODY_EXTENT_M)
    if large.size:
        named = some_of([f"{clips[k].source or f'clip {k}'} ({extents[k]:.3g})" for k in large])
        log.warning("%d of %d clips' bodies span over %g (the median frame's largest extent): not metres, as clips "
                    "are (millimetres or centimetres?): %s", large.size, len(clips), MAX_BODY_EXTENT_M, named)
    _warn_of_slow_clips(clips, min(config.window_lengths_s))
    rate = float(np.median([c.fps for c in clips]))
    if rate > MAX_FPS:
        # The bundle states the clips' median rate, and a bundle over the protocol's is refused on load.
        raise ValueError(f"the clips' median frame rate is {rate:g} fps, over the protocol's {MAX_FPS:g}: a model of "
                         "them could not be served; resample them to a rate a sensor sends")
    longest_s = max(c.n_frames / c.fps for c in clips)
    for length_s in (w for w in config.window_lengths_s if w > longest_s):
        log.warning("no training clip is as long as the %g s window (the longest is %.3g s): it learns from whole "
                    "clips only, and a live stream's first decision waits for %g s of frames", length_s, longest_s,
                    length_s)
    say = progress or (lambda message: None)
    timings: dict[str, float] = {}
    start = time.perf_counter()

    say(f"features: {len(clips)} clips")
    featurizer = FrameFeaturizer(clips[0].layout, n_components=config.n_components,
                                 max_lpp_samples=config.max_lpp_samples, velocity=config.velocity,
                                 velocity_span_s=config.velocity_span_s, standardize=config.standardize,
                                 body_components=config.body_components,
                                 heading_components=config.heading_components, acceleration=config.acceleration,
                                 random_state=config.random_state).fit([*clips, *extra])
    frames = [featurizer.transform_clip(c) for c in clips]
    extra_frames = [featurizer.transform_clip(w) for w in extra]
    timings["features_s"] = time.perf_counter() - start

    say(f"codebook: {config.n_words} words")
    t0 = time.perf_counter()
    all_frames = np.concatenate([*frames, *extra_frames])
    rng = np.random.default_rng(config.random_state)
    if len(all_frames) > config.max_codebook_frames:
        all_frames = all_frames[rng.choice(len(all_frames), config.max_codebook_frames, replace=False)]
    codebook = Codebook(n_words=config.n_words, random_state=config.random_state,
                        n_init=config.codebook_restarts).fit(all_frames)
    codes = [codebook.predict(f) for f in frames]
    timings["codebook_s"] = time.perf_counter() - t0

    labels = np.asarray([c.label for c in clips])
    fps = [c.fps for c in clips]
    windows = cut_windows(codes, labels, fps, config.window_lengths_s, config.window_hop_s)
    vectors = encode_codewords(windows.codewords, config.n_words, adjacency=config.adjacency)
    extra_codes = [codebook.predict(f) for f in extra_frames]
    fit_vectors = np.vstack([vectors, encode_codewords(extra_codes, config.n_words, adjacency=config.adjacency)]) \
        if extra else vectors
    fit_labels = np.asarray([*windows.labels, *(w.label for w in extra)])

    dnpdl = {"random_state": config.random_state, "input_power": config.input_power, **config.dnpdl}
    # A threshold the serving settings carry replaces the calibrated one wherever the bundle is served, and
    # the calibration is most of a training's time (85 of 100 s for MSRC-12's bundle).
    if config.calibrate_null and config.serving.null_threshold is None:
        model, threshold = _fit_and_calibrate(vectors, windows, codes, labels, fps, fit_vectors, fit_labels,
                                              dnpdl, config, say, timings)
    else:
        reason = "the serving settings' threshold replaces it" if config.calibrate_null else "no null calibration"
        say(f"DNP-DL: {len(fit_vectors)} windows ({reason})")
        t0 = time.perf_counter()
        model, threshold = DNPDL(**dnpdl).fit(fit_vectors, fit_labels), None
        timings["dnpdl_s"] = time.perf_counter() - t0

    actions = [c for c in clips if c.label not in config.null_classes]
    still = still_threshold_of(featurizer, actions, min(config.window_lengths_s), config.still_quantile) \
        if config.calibrate_null else None
    whole = np.flatnonzero(np.r_[True, np.diff(windows.clip_index) != 0])
    library = Library(vectors=vectors[whole], clip_ids=np.asarray(clip_ids(clips)), labels=labels)
    timings["total_s"] = time.perf_counter() - start
    metadata = {
        "config": asdict(config),
        "timings": timings,
        "training_data": {
            "clips": len(clips),
            "windows": len(fit_vectors),
            "extra_windows": len(extra),
            "frames": int(sum(len(f) for f in frames)),
            "classes": {str(k): int(v) for k, v in zip(*np.unique(labels, return_counts=True))},
            "subjects": sorted({c.subject for c in clips}),
            "lpp_samples": int(featurizer.lpp_.n_fit_samples_),
        },
        "dnpdl_objective": [float(x) for x in model.objective_],
        "dnpdl_converged": bool(model.converged_),
    }
    log.info("trained on %d clips (%d windows) in %.1f s", len(clips), len(fit_vectors), timings["total_s"])
    bundle = ModelBundle(featurizer=featurizer, codebook=codebook, classifier=model.classifier_, library=library,
                         adjacency=config.adjacency, window_lengths_s=tuple(config.window_lengths_s),
                         null_threshold=threshold, fps=float(np.median(fps)), still_threshold=still,
                         null_classes=tuple(config.null_classes), serving=config.serving, metadata=metadata)
    return _Trained(bundle, model, fit_vectors, fit_labels)


def _fit_and_calibrate(vectors: np.ndarray, windows: WindowSet, codes: list[np.ndarray], labels: np.ndarray,
                       fps: list[float], fit_vectors: np.ndarray, fit_labels: np.ndarray, dnpdl: dict,
                       config: TrainConfig, say: Callable[[str], None],
                       timings: dict[str, float]) -> tuple[DNPDL, float]:
    """The final DNP-DL and the null threshold its calibration probes give (beside it when a core is free)."""
    folds = calibration_folds(labels, config.calibration_folds, config.random_state)[windows.clip_index]
    straddle = straddling_windows(codes, labels, fps, config.window_lengths_s, config.random_state)
    unknown = encode_codewords(straddle, config.n_words, adjacency=config.adjacency) if straddle else None
    probe_args = (vectors, windows.labels, folds, unknown, dnpdl)
    context = fork_context(config.n_jobs)
    if context is None:
        say(f"null threshold: {config.calibration_folds} held-out folds")
        known_scores, known_correct, unknown_scores, calibration_s = _probe_scores(*probe_args)
        say(f"DNP-DL: {len(fit_vectors)} windows")
        t0 = time.perf_counter()
        model = DNPDL(**dnpdl).fit(fit_vectors, fit_labels)
        dnpdl_s = time.perf_counter() - t0
    else:
        say(f"null threshold ({config.calibration_folds} held-out folds, second process) and DNP-DL: "
            f"{len(fit_vectors)} windows")
        with process_pool(1, context, die_with_parent) as pool:
            probe = pool.submit(_probe_scores_in_worker, *probe_args)
            t0 = time.perf_counter()
            # The caller's BLAS threads, not the worker's one: a reload of the bundle in this process
            # then rebuilds this classifier to the bit.
            model = DNPDL(**dnpdl).fit(fit_vectors, fit_labels)
            dnpdl_s = time.perf_counter() - t0
            known_scores, known_correct, unknown_scores, calibration_s = probe.result()
    timings["calibration_s"], timings["dnpdl_s"] = calibration_s, dnpdl_s
    if not known_correct.any():
        raise NullCalibrationError("null calibration: the probes named no held-out window's class right (too few "
                                   "clips per class?)")
    return model, calibrate_null_threshold(known_scores, unknown_scores, config.target_false_reject,
                                           known_correct=known_correct, unknown_weight=config.straddle_weight)


def still_threshold_of(featurizer: FrameFeaturizer, clips: Sequence[Clip], window_s: float,
                       quantile: float | None) -> float | None:
    """The ``quantile`` of the clips' pose spreads over windows of ``window_s`` seconds (see
    :mod:`tabow.engine.stillness`) of their usable frames; None without a quantile or when no clip fills a
    window.

    Frames of lost tracking (marked invalid, or with over a quarter of their joints lost) are left out, as
    the engine skips them: the zeros a Kinect reports for a lost body would be windows of no spread, read
    as a performer standing still (12 of MSRC-12's 6,243 gesture instances hold no two usable frames); a
    usable frame's few lost joints are filled as the engine fills them.
    """
    if quantile is None:
        return None
    # A clip whose window is one frame (a frame period given as its rate) has windows of no spread at all.
    spreads = [window_spreads(featurizer.normalised_joints(usable_positions(c)), n)
               for c in clips if (n := round(window_s * c.fps)) >= 2]
    spreads = np.concatenate(spreads) if spreads else np.zeros(0)
    if spreads.size == 0:
        log.warning("no clip fills a %g s window with usable frames: no stillness threshold", window_s)
        return None
    threshold = calibrate_still_threshold(spreads, quantile)
    if threshold < 1e-9:
        # Under a nanometre: hardly a live window's spread is below it, so the engine would never say "still".
        log.warning("the stillest %g of the training windows do not move at all (clips of a motionless class, or "
                    "frames repeated?): a stillness threshold of %.3g m calls hardly any body still", quantile,
                    threshold)
    return threshold


def clip_ids(clips: Sequence[Clip]) -> list[str]:
    """Short ids for library clips: each file's name, with as many of its folders as tell it from the other
    clips' (``s01/a01_t1.npz`` and ``s02/a01_t1.npz``, where a subject's takes share their names)."""
    parts = [_path_parts(c.source) if c.source else (f"{c.label}/{c.subject}",) for c in clips]
    # The fewest folders that tell apart as many clips as any depth does: a clip given twice stays twice, and
    # does not stretch every id to its whole path.
    by_depth = [["/".join(p[-depth:]) for p in parts] for depth in range(1, max(map(len, parts), default=1) + 1)]
    distinct = [len(set(ids)) for ids in by_depth]
    return by_depth[distinct.index(max(distinct))] if by_depth else []


def _path_parts(source: str) -> tuple[str, ...]:
    """A path's folders and name, without its root (``/`` would join into ``//work``)."""
    path = Path(source)
    return path.relative_to(path.anchor).parts if path.anchor else path.parts
