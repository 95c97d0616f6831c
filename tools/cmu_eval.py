"""CMU mocap6 leave-one-take-out, with every setting chosen inside the training takes.

The takes are continuous: one exercise follows another, every frame carries
an exercise label, and the live label at frame t may only use frames up to
t.  Two things follow.

- *Training windows across boundaries.*  A window that ends just after a
  change of exercise mostly holds the new one, and the truth at its end frame
  is the new one; cut only inside segments, the dictionary never sees such a
  window, and the label lags each change by most of a window.  So besides the
  windows inside each segment, training takes the windows that end after a
  change and are at least ``boundary_share`` new, labelled with the new
  exercise (:func:`boundary_windows`).
- *Settings chosen on training takes.*  For each test take, the engine's
  null threshold, hysteresis and first-decision fill (and, given several,
  the codebook sizes and window sets) are the ones of best per-frame
  accuracy on the other takes, each predicted by a model trained on the rest
  (:func:`inner_pairs`).  A model trained on all takes but two serves the
  inner folds of both test takes it leaves out, so 5 takes need 10 inner
  models per training setting, not 20.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from tabow.engine.recognizer import MIN_FILL, Decision
from tabow.models.serving import ServingSettings
from tabow.streamer.clip import Clip

from . import stream_metrics
from .stream_eval import (FrameFeatures, FrameRun, StreamEvalConfig, cut, frame_predictions, frame_row, label_segments,
                          replay, resmoothed_frames)
from .training import TrainConfig, train_bundle
from .workers import map_jobs

log = logging.getLogger(__name__)

CALIBRATED = "calibrated"

# The protocol's decisions per second (``tabow eval cmu-mocap6 --decision-rate`` overrides it).  With the
# hysteresis grids below, spanning about 0.2 s (enter) and 0.67 s (exit), and boundary windows every 0.1 s,
# the inner folds read 0.7593 / 0.7559 at seeds 0 / 1 against 0.7572 / 0.7548 at 10 Hz (enter 1-3, exit
# 1-6 decisions there): the label follows each change of exercise sooner.
DECISION_RATE_HZ = 30.0
# How a model of the takes is served (its bundle's serving settings, from `tabow train cmu-mocap6`): at the
# protocol's rate, entering a label at once, as every take's inner folds choose, and bridging 12 decisions
# (0.4 s) of no action, among the exits the five takes choose (20, 20, 1, 15 and 12 at the README's run).
SERVING = ServingSettings(decision_rate_hz=DECISION_RATE_HZ, enter=1, exit=12)
# TakeProtocol.boundary_share's default: a window across a change trains the new label once half of it is new.
BOUNDARY_SHARE = 0.5


@dataclass
class TakeProtocol:
    """CMU-specific parameters (written into the result row's ``protocol``).

    Attributes
    ----------
    window_sets : tuple of tuple of float
        Candidate engine (and training) window lengths, seconds; several are chosen between by the
        inner folds.  With the 1, 2 and 3 s of other protocols the label lagged each change of
        exercise by 1.2 s (median) in takes whose segments last 2 to 10 s.
    word_grid : tuple of int
        Candidate codebook sizes.  Given (0.5, 1) and (1, 2, 3) s and 64 and 128 words, the inner
        folds of every test take chose (0.5, 1) s and 128 words: those are the defaults, one
        candidate each, so a run trains 15 models instead of 45.
    body_components_grid : tuple of int
        Candidate sizes of the frame features' body-frame block (``TrainConfig.body_components``;
        0: distances only).
    velocity_span_grid : tuple of float
        Candidate spans of the frame features' velocity (``TrainConfig.velocity_span_s``; 0: between
        consecutive frames).  Every combination with ``body_components_grid`` is a candidate.  Given
        the old features (0, 0) and (8, 0.2 s), the inner folds of every test take chose (8, 0.2 s),
        which is the default, one candidate (a run trains 15 models, not 30).  (8, 0.1 s) had lower
        inner-fold accuracy than (8, 0.2 s) in four takes of five (mean 0.749 against 0.758).  Those
        choices were made on decisions replayed from batch-featurized frames, before the live frame
        kernel computed the body block; every replay now goes through the live engine.
    heading_components_grid, acceleration_grid : tuple of int, tuple of bool
        Candidate heading-frame block sizes and acceleration on/off (``TrainConfig.heading_components``,
        ``acceleration``), crossed with the above.  Off: as the only candidate beside body 8 and the
        0.2 s span, each lowered the mean inner-fold accuracy or left it within noise (heading 8:
        0.757, acceleration 0.749, both 0.751, against 0.756; test 77.0 / 76.3 / 76.4 % against 78.8).
    boundary_share : float
        A window across a change of label trains the new label when at least this share of it is new
        (0.5: the new label is the window's majority); 0 cuts no boundary windows.
    boundary_hop_s : float or None
        Boundary windows end every ``boundary_hop_s``; None: at every decision of the config's
        ``decision_rate_hz`` (every 1/30 s at :data:`DECISION_RATE_HZ`), since against every 0.1 s the
        inner folds read 0.7654 / 0.7588 against 0.7593 / 0.7559 at seeds 0 / 1
        (test 79.1 / 78.2 % against 79.5 / 78.9 %: the inner folds decide, not the test takes).
    null_thresholds : tuple of float
        Candidate null thresholds besides each model's calibrated one; 0 never rejects.
    still_grid : tuple of bool
        Whether the model's stillness threshold is kept (True) or dropped; both are candidates, since
        the takes label every frame with an exercise, the pauses between repetitions included.
    enter_grid, exit_grid : tuple of int
        Candidate hysteresis, in decisions (at :data:`DECISION_RATE_HZ`, up to 0.2 and 0.67 s).  Every
        take chooses to enter at once and to bridge gaps of "no action" of 6-12 decisions (0.2-0.4 s):
        each exercise runs on with pauses in it, and frames of no label are all wrong.
    min_fills : tuple of float
        Candidate shares of the shortest window a take's first decision waits for (the engine's
        ``min_fill``): every frame before it counts as wrong, about 1 % of all frames at 0.75.
    input_power : float
        The power DNP-DL maps every window's TA-BoW through (``TrainConfig.input_power``, 0.5 elsewhere;
        this one replaces any ``input_power`` in the config's ``train``).
        As the only value, 0.3 gave mean inner-fold accuracies of 0.7697 / 0.7627 at seeds 0 / 1 against
        0.7654 / 0.7588 at 0.5 (at seed 0, 0.2: 0.7693, 0.4: 0.7689, 1.0: 0.7601), so 0.3 it is; the test
        takes read 78.7 / 77.9 % against 79.1 / 78.2 %, and the inner folds decide.  At seed 2 the two tie
        (0.7619 against 0.7625; test 79.7 against 79.4 %).
    window_hop_s : float
        Seconds between the training windows cut inside each label segment (``TrainConfig.window_hop_s``,
        0.5 elsewhere; this one replaces any ``window_hop_s`` in the config's ``train``).  Boundary windows
        end at every decision, so at 0.5 s they were nearly as many as the segments' own windows.
        As the only change, 0.1 s gave mean inner-fold accuracies of 0.7783 / 0.7767 at seeds 0 / 1 against
        0.7697 / 0.7627 at 0.5 s (0.25 s: 0.7756 at seed 0), so 0.1 s it is; the test takes read 80.2 /
        79.0 % against 78.7 / 77.9 %.  1/30 s read 0.7806 / 0.7788, inside one seed's spread (about 0.003),
        at three times the segment windows, so 0.1 s stays (test 79.2 / 79.8 %).
    """

    window_sets: tuple[tuple[float, ...], ...] = ((0.5, 1.0),)
    word_grid: tuple[int, ...] = (128,)
    body_components_grid: tuple[int, ...] = (8,)
    velocity_span_grid: tuple[float, ...] = (0.2,)
    heading_components_grid: tuple[int, ...] = (0,)
    acceleration_grid: tuple[bool, ...] = (False,)
    boundary_share: float = BOUNDARY_SHARE
    boundary_hop_s: float | None = None
    null_thresholds: tuple[float, ...] = (0.0, 0.01, 0.02, 0.05)
    still_grid: tuple[bool, ...] = (True, False)
    enter_grid: tuple[int, ...] = (1, 2, 3, 4, 6)
    exit_grid: tuple[int, ...] = (1, 2, 3, 4, 6, 9, 12, 15, 20)
    min_fills: tuple[float, ...] = (MIN_FILL, 0.5, 0.25, 0.1)
    input_power: float = 0.3
    window_hop_s: float = 0.1

    def train_candidates(self) -> list[dict[str, Any]]:
        """The training settings to choose between: every window set, codebook size and frame-feature variant.

        The plainest features come first in each group, so they win ties.
        """
        return [{"n_words": w, "window_lengths_s": tuple(s), "features": FrameFeatures(b, v, h, a)}
                for s in self.window_sets for w in self.word_grid
                for b in self.body_components_grid for v in self.velocity_span_grid
                for h in self.heading_components_grid for a in self.acceleration_grid]


@dataclass(frozen=True)
class Choice:
    """The settings a test take is replayed with, and their accuracy on its inner folds."""

    train: dict[str, Any]
    null_threshold: float | str
    enter: int
    exit: int
    validation_accuracy: float
    min_fill: float = MIN_FILL
    still: bool = True

    def bundle_threshold(self, calibrated: float | None) -> float | None:
        """The bundle's threshold under this choice (None: no rejection)."""
        threshold = calibrated if self.null_threshold == CALIBRATED else float(self.null_threshold)
        return threshold or None


def boundary_windows(take: Clip, lengths_s: Sequence[float], share: float, hop_s: float) -> list[Clip]:
    """Windows across each change of label in ``take``, labelled with the label they end in.

    A window of ``L`` frames ending ``e`` frames after a change (frames
    ``[c + e - L, c + e)``) is kept when ``share * L <= e < L`` — at least
    ``share`` of it is new, and some of it is not — and it starts after the
    change before (no window spans two changes).  Frames labelled '' bound a
    segment like a label does but give no window.

    Parameters
    ----------
    take : Clip
        A continuous recording with ``frame_labels``.
    lengths_s : sequence of float
        Window lengths, seconds.
    share : float in (0, 1]
    hop_s : float
        Window ends are ``hop_s`` apart.

    Returns
    -------
    list of Clip
    """
    if not 0.0 < share <= 1.0:
        raise ValueError(f"share must be in (0, 1], got {share}")
    hop = max(1, round(hop_s * take.fps))
    runs = stream_metrics.segments(take.frame_labels)
    out = []
    for (before, first, _), (label, change, stop) in zip(runs[:-1], runs[1:]):
        if not before or not label:
            continue
        for length in sorted({max(2, round(s * take.fps)) for s in lengths_s}):
            for end in range(change + int(np.ceil(share * length)), min(change + length, stop + 1), hop):
                if end - length >= first:
                    out.append(cut(take, end - length, end, label))
    return out


def recording_training_set(clips: Sequence[Clip], lengths_s: Sequence[float], share: float = BOUNDARY_SHARE,
                           hop_s: float = 1.0 / DECISION_RATE_HZ) -> tuple[list[Clip], list[Clip]]:
    """What training takes from clips and continuous recordings: (clips, boundary windows).

    A recording (``frame_labels`` given, no clip label) gives its label segments and, unless ``share`` is
    0, its :func:`boundary_windows`, by default as this protocol cuts them (ending at each of its decisions);
    a labelled clip is taken as it is.
    """
    recordings = [c for c in clips if c.is_recording]
    plain = [c for c in clips if not c.is_recording]
    segments = [seg for take in recordings for seg in label_segments(take)]
    windows = [] if share <= 0 else [w for take in recordings
                                     for w in boundary_windows(take, lengths_s, share, hop_s)]
    return [*plain, *segments], windows


def boundary_hop_s(config: StreamEvalConfig, protocol: TakeProtocol) -> float:
    """Seconds between the ends of boundary windows: the protocol's, else one decision interval."""
    return 1.0 / config.decision_rate_hz if protocol.boundary_hop_s is None else protocol.boundary_hop_s


def candidate_train_config(candidate: dict[str, Any], config: StreamEvalConfig,
                           protocol: TakeProtocol) -> TrainConfig:
    """The training configuration of one of :meth:`TakeProtocol.train_candidates`."""
    windows = candidate["window_lengths_s"]
    train_config = replace(config, n_words=candidate["n_words"], window_lengths_s=windows).train_config(
        windows, features=candidate.get("features", FrameFeatures()))
    return replace(train_config, input_power=protocol.input_power, window_hop_s=protocol.window_hop_s)


def default_train_config() -> TrainConfig:
    """What ``tabow train cmu-mocap6`` trains with: the protocol's first (by default only) training candidate,
    served as :data:`SERVING` says."""
    protocol = TakeProtocol()
    config = candidate_train_config(protocol.train_candidates()[0],
                                    StreamEvalConfig(decision_rate_hz=DECISION_RATE_HZ), protocol)
    return replace(config, serving=SERVING)


def train_on(takes: Sequence[Clip], indices: Sequence[int], candidate: dict[str, Any], config: StreamEvalConfig,
             protocol: TakeProtocol) -> Any:
    """A bundle trained on the label segments and boundary windows of ``takes[indices]``."""
    segments, extra = recording_training_set([takes[k] for k in indices], candidate["window_lengths_s"],
                                             protocol.boundary_share, boundary_hop_s(config, protocol))
    return train_bundle(segments, candidate_train_config(candidate, config, protocol), extra_windows=extra)


def inner_pairs(n_takes: int, test: int) -> list[tuple[tuple[int, ...], int]]:
    """The inner folds of test take ``test``: (training takes, validation take), each take but ``test`` validating once.

    The training takes are all but ``test`` and the validation take, so the
    same model serves the inner fold of the test take's partner.
    """
    others = [k for k in range(n_takes) if k != test]
    return [(tuple(k for k in others if k != v), v) for v in others]


def validation_replays(takes: Sequence[Clip], indices: tuple[int, ...], candidate: dict[str, Any],
                       config: StreamEvalConfig, protocol: TakeProtocol,
                       ) -> tuple[float | None, dict[tuple[int, float], list[Decision]]]:
    """Train on ``takes[indices]``; the calibrated threshold and the decisions without rejection.

    Returns
    -------
    calibrated : float or None
    decisions : dict
        Per (other take, min_fill of ``protocol.min_fills``), that take's decisions.
    """
    bundle = train_on(takes, indices, candidate, config, protocol)
    # Replayed once per fill without rejection: each candidate threshold and hysteresis re-smooths these decisions.
    unthresholded = replace(bundle, null_threshold=None)
    rest = [k for k in range(len(takes)) if k not in indices]
    return bundle.null_threshold, {
        (k, fill): replay(unthresholded, takes[k], stream=f"s{k}", **config.engine_options(), min_fill=fill)
        for k in rest for fill in protocol.min_fills}


def settings_accuracy(replays: Sequence[tuple[list[Decision], float | None, np.ndarray]], threshold: float | str,
                      enter: int, exit: int, still: bool = True) -> float:
    """Per-frame accuracy over several streams of decisions re-smoothed with one null threshold and hysteresis.

    Parameters
    ----------
    replays : sequence of (decisions without rejection, calibrated threshold, frame truth)
    threshold : float or ``CALIBRATED``
    enter, exit : int
    still : bool
        Whether still decisions are "no action" (the model's stillness threshold kept).
    """
    truth, pred = [], []
    for decisions, calibrated, frames in replays:
        t = (calibrated or 0.0) if threshold == CALIBRATED else float(threshold)
        pred.append(resmoothed_frames(decisions, len(frames), t, {"enter": enter, "exit": exit}, still))
        truth.append(frames)
    return stream_metrics.frame_accuracy(np.concatenate(truth), np.concatenate(pred))


def choose(candidates: Sequence[tuple[dict[str, Any], float]],
           replays: Sequence[Sequence[tuple[list[Decision], float | None, np.ndarray]]],
           protocol: TakeProtocol, fixed: dict[str, int]) -> Choice:
    """The settings of best per-frame accuracy on the inner folds (ties: the first in grid order).

    Parameters
    ----------
    candidates : sequence of (dict, float)
        Training settings and the engine's ``min_fill``; ``replays[i]`` are the inner folds' replays
        under ``candidates[i]``.
    replays : sequence of sequence of (decisions, calibrated threshold, frame truth)
    protocol : TakeProtocol
    fixed : dict
        ``enter`` or ``exit`` given on the command line, left out of the search.
    """
    enters = (fixed["enter"],) if "enter" in fixed else protocol.enter_grid
    exits = (fixed["exit"],) if "exit" in fixed else protocol.exit_grid
    best: Choice | None = None
    for (train, fill), folds in zip(candidates, replays):
        for still, threshold, enter, exit in itertools.product(protocol.still_grid,
                                                               (CALIBRATED, *protocol.null_thresholds), enters, exits):
            accuracy = settings_accuracy(folds, threshold, enter, exit, still)
            if best is None or accuracy > best.validation_accuracy:
                best = Choice(train, threshold, enter, exit, accuracy, fill, still)
    if best is None:
        raise ValueError("no candidate settings to choose between")
    return best


def held_out_fold(takes: Sequence[Clip], test: int, choice: Choice, config: StreamEvalConfig,
                  protocol: TakeProtocol) -> tuple[FrameRun, float | None]:
    """Train on every take but ``test`` with the chosen settings and replay ``test`` through the engine."""
    bundle = train_on(takes, [k for k in range(len(takes)) if k != test], choice.train, config, protocol)
    threshold = choice.bundle_threshold(bundle.null_threshold)
    still = bundle.still_threshold if choice.still else None
    clip = takes[test]
    decisions = replay(replace(bundle, null_threshold=threshold, still_threshold=still), clip, stream=f"s{test}",
                       enter=choice.enter, exit=choice.exit, min_fill=choice.min_fill,
                       decision_rate_hz=config.decision_rate_hz)
    run = FrameRun(Path(clip.source or f"take{test}").name, clip.fps, np.asarray(clip.frame_labels, str),
                   frame_predictions(decisions, clip.n_frames))
    return run, threshold


def _features(train: dict[str, Any]) -> str:
    """A candidate's frame features for the progress line."""
    f = train.get("features", FrameFeatures())
    return (f"body {f.body_components}, velocity span {f.velocity_span_s:g} s, heading {f.heading_components}, "
            f"acceleration {'on' if f.acceleration else 'off'}")


def evaluate(takes: Sequence[Clip], config: StreamEvalConfig, protocol: TakeProtocol,
             say: Callable[[str], None], fixed: dict[str, int] | None = None) -> tuple[dict[str, Any], list[FrameRun]]:
    """Leave-one-take-out with inner folds: one row over all takes' frames, plus each take's choice.

    Parameters
    ----------
    takes : sequence of Clip
        At least three continuous recordings with ``frame_labels``.
    config : StreamEvalConfig
        Training budget (``train``), adjacency, IoU, workers, seed.
    protocol : TakeProtocol
    say : callable
        Progress messages.
    fixed : dict, optional
        ``enter`` / ``exit`` not to choose.
    """
    n = len(takes)
    if n < 3:
        raise ValueError(f"leave-one-take-out with inner folds needs at least 3 takes, got {n}")
    fixed = fixed or {}
    trains = protocol.train_candidates()
    subsets = list(itertools.combinations(range(n), n - 2))
    keys = list(itertools.product(range(len(trains)), subsets))
    say(f"inner folds: {len(keys)} models on {n - 2} takes each")
    inner: dict[tuple[int, tuple[int, ...]], tuple[float | None, dict[tuple[int, float], list[Decision]]]] = {}
    jobs = [(takes, subset, trains[c], config, protocol) for c, subset in keys]
    for k, result in map_jobs(validation_replays, jobs, config.workers):
        inner[keys[k]] = result
    candidates = [(c, fill) for c in range(len(trains)) for fill in protocol.min_fills]
    choices = []
    for test in range(n):
        replays = [[(inner[c, subset][1][v, fill], inner[c, subset][0], np.asarray(takes[v].frame_labels, str))
                    for subset, v in inner_pairs(n, test)] for c, fill in candidates]
        choices.append(choose([(trains[c], fill) for c, fill in candidates], replays, protocol, fixed))
        log.info("take %d: chose %s", test, choices[-1])
    runs, folds = [], []
    for test, (run, threshold) in map_jobs(held_out_fold, [(takes, k, choices[k], config, protocol) for k in range(n)],
                                       config.workers):
        c = choices[test]
        say(f"take {run.name}: frame accuracy {stream_metrics.frame_accuracy(run.truth, run.pred):.3f} "
            f"(chosen: w={c.train['n_words']}, windows {c.train['window_lengths_s']} s, "
            f"features {_features(c.train)}, "
            f"null {c.null_threshold}, stillness {'kept' if c.still else 'off'}, "
            f"enter {c.enter}, exit {c.exit}, min_fill {c.min_fill}; inner folds {c.validation_accuracy:.3f})")
        runs.append(run)
        folds.append({"stream": run.name, **asdict(c), "bundle_null_threshold": threshold})
    row = frame_row(runs, config.iou)
    row["folds"] = folds
    row["protocol"] = asdict(protocol)
    row["decision_rate_hz"] = config.decision_rate_hz
    return row, runs
