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
import time
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from tabow.engine.decisions import EVENT_ACTION, HysteresisSmoother, SegmentEvent, Smoothed, neighbor_vetoes
from tabow.engine.recognizer import DECISION_RATE_HZ, Decision, Engine
from tabow.streamer.clip import Clip
from tabow.streamer.sources import ClipSource

from . import stream_metrics
from .reports import pyplot, save_figure
from .training import TrainConfig

log = logging.getLogger(__name__)

METHOD = "ta-bow+dnp-dl"
# How the per-class tables name the frames of no action (truth '').
NO_ACTION = "(no action)"


@dataclass(frozen=True)
class FrameFeatures:
    """A frame-feature variant of the trained bundles (the :class:`TrainConfig` fields of the same names)."""

    body_components: int = 0
    velocity_span_s: float = 0.0
    heading_components: int = 0
    acceleration: bool = False


@dataclass
class StreamEvalConfig:
    """Parameters every streaming protocol shares (all written into the JSON's ``config``); MSRC-12's
    folds add their own (:class:`~tabow.tools.msrc12_config.Msrc12Config`).

    Attributes
    ----------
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
        On MSRC-12's development persons (distances only, τ 0.01, veto on; fold 0 / fold 1, commit ``f4a8b1e``)
        20 alternations instead of 8 read 0.744 / 0.799 against 0.742 / 0.796, within noise.  Atoms per
        class are MSRC-12's choice per fold (``Msrc12Config.dnpdl_atoms``).
    """

    window_lengths_s: tuple[float, ...] | None = None
    n_words: int = 64
    adjacency: str = "run"
    enter: int = 2
    exit: int = 3
    decision_rate_hz: float = DECISION_RATE_HZ
    iou: float = 0.5
    workers: int = 2
    seed: int = 0
    train: dict = field(default_factory=lambda: {"dnpdl": {"max_iter": 8, "code_iter": 100}})

    def __post_init__(self) -> None:
        # A misspelt ``train`` key would otherwise fail in each fold's training, after the data is read.
        unknown = sorted(set(self.train) - {f.name for f in fields(TrainConfig)})
        if unknown:
            raise ValueError(f"train has no TrainConfig field {', '.join(map(repr, unknown))}")
        self.train_config((1.0,))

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


# A replay of many long recordings says how far it is at most this often.
PROGRESS_EVERY_S = 10.0


def run_frames(bundle: Any, streams: Sequence[Clip], config: StreamEvalConfig,
               progress: Callable[[str], None] | None = None, **engine_options: Any) -> list[FrameRun]:
    """Replay each labelled stream (through an engine with ``engine_options`` too) and read per-frame
    predictions; ``progress`` is told how many are done every ``PROGRESS_EVERY_S``."""
    runs = []
    said = time.monotonic()
    for k, clip in enumerate(streams):
        decisions = replay(bundle, clip, stream=f"s{k}", **config.engine_options(), **engine_options)
        runs.append(FrameRun(Path(clip.source or f"stream{k}").name, clip.fps, np.asarray(clip.frame_labels, str),
                             frame_predictions(decisions, clip.n_frames)))
        if progress is not None and k + 1 < len(streams) and time.monotonic() - said >= PROGRESS_EVERY_S:
            progress(f"replayed {k + 1} of {len(streams)} streams")
            said = time.monotonic()
    return runs


def frame_row(runs: Sequence[FrameRun], iou: float) -> dict[str, Any]:
    """The result row of per-frame protocols, over all runs' frames."""
    truth = np.concatenate([r.truth for r in runs])
    pred = np.concatenate([r.pred for r in runs])
    # Segments are found within each run, so one stream's last segment never joins the next one's first.
    breaks = np.cumsum([len(r.truth) for r in runs])[:-1]
    seg = stream_metrics.segment_f1(truth, pred, iou=iou, breaks=breaks)
    # Per run, each at its own rate.
    timed = [stream_metrics.time_to_label(r.truth, r.pred, r.fps) for r in runs]
    delays = np.concatenate([t.delays_s for t in timed])
    labels = np.concatenate([t.labels for t in timed])
    per_class_acc = stream_metrics.per_class_frame_accuracy(truth, pred)
    per_class = {name: {"frame_accuracy": acc,
                        "segment_f1": seg.per_label[name].f1 if name in seg.per_label else 0.0,
                        "time_to_label_median_s": _median_hit(delays[labels == name]),
                        "time_to_label_missed": _missed(delays[labels == name])}
                 for name, acc in per_class_acc.items() if name}
    if "" in per_class_acc:
        # The background's frame recall: how much of "no action" the engine left unlabelled.
        per_class[NO_ACTION] = {"frame_accuracy": per_class_acc[""]}
    return {
        "method": METHOD,
        "frame_accuracy": stream_metrics.frame_accuracy(truth, pred),
        "action_frame_accuracy": _number(stream_metrics.action_frame_accuracy(truth, pred)),
        "segment_f1": seg.overall.f1,
        "segment_precision": seg.overall.precision,
        "segment_recall": seg.overall.recall,
        "time_to_label_median_s": _median_hit(delays),
        "time_to_label_missed": _missed(delays),
        "frames": int(len(truth)),
        "per_class": per_class,
        "streams": [{"stream": r.name, "frame_accuracy": stream_metrics.frame_accuracy(r.truth, r.pred),
                     "action_frame_accuracy": _number(stream_metrics.action_frame_accuracy(r.truth, r.pred))}
                    for r in runs],
    }


def _number(x: float) -> float | None:
    """NaN (nothing to score: a stream without actions) as None, so rows stay valid JSON."""
    return None if np.isnan(x) else float(x)


def _median_hit(delays: np.ndarray) -> float | None:
    """The median of the delays of segments ever labelled right (NaN: never); None when there is none.

    The segments never labelled right are not in it: :func:`_missed` is their share, which every table and
    row gives beside it.
    """
    hit = delays[~np.isnan(delays)]
    return float(np.median(hit)) if len(hit) else None


def _missed(delays: np.ndarray) -> float | None:
    """The share of segments never labelled right (delay NaN), which :func:`_median_hit` leaves out; None when
    there is no segment."""
    return float(np.isnan(delays).mean()) if len(delays) else None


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
        without a raw label or scores is the end of the stream: its events come from resetting the
        smoother, as the engine does where the stream ends (``ended`` eos, idle or stop), and it is left
        out elsewhere.
    threshold : float
    options : dict
        The engine's options; its ``enter``, ``exit``, ``action_delays`` and ``end_actions`` (if any) are read.
    neighbor_veto : bool
        The engine's ``neighbor_veto``; the decisions must come from an engine without it, and without a
        context (the veto judges the windows' own best class, which a context's mixed scores hide).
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
    for d, _, _, smoothed in _resmoothed(decisions, threshold, options, False, still, 1.0, (), ends=False):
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


# The ends of a stream that does not go on, which confirm a peak still rising (HysteresisSmoother.reset).
FINAL_ENDS = ("eos", "idle", "stop")


def _resmoothed(decisions: Sequence[Decision], threshold: float, options: dict[str, Any], neighbor_veto: bool,
                still: bool, concentration_power: float, null_classes: Collection[str], ends: bool = True,
                ) -> Iterator[tuple[Decision, str | None, float, Smoothed]]:
    """Per decision kept by :func:`smooth_again`: it, its raw label, its confidence and what the smoother made of it.

    The end of a stream that ends there (``ended`` eos, idle or stop) resets the smoother as the engine's does,
    with ``ends``: the action of a performance still rising when the stream ended is the engine's too.
    """
    smoother = HysteresisSmoother(enter=options["enter"], exit=options["exit"],
                                  action_delays=options.get("action_delays"),
                                  end_actions=options.get("end_actions", ()))
    for d in decisions:
        if d.raw_label is None and not d.scores:
            events = smoother.reset(d.t) if ends and d.ended in FINAL_ENDS else ()
            if events:  # the engine sends an end of stream only with events
                yield d, None, 0.0, Smoothed(None, events)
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
    after ``settle_s`` that name its class.

    Every decision counts, those that begin or end a segment too; the ``end`` sent as the clip's stream
    ends is no decision.  ``decision_accuracy`` is the mean over clips of each clip's share,
    ``decision_accuracy_pooled`` the share of all the clips' decisions (long clips weigh more); a clip
    that ends before its first decision after ``settle_s`` is not judged, and ``clips_too_short`` counts
    those.
    """
    hits, counts, nulls, per_class = [], [], [], {}
    for k, clip in enumerate(clips):
        labels = [d.label for d in replay(bundle, clip, f"clip{k}", **config.engine_options(), **engine_options)
                  if d.seq >= settle_s * clip.fps and d.ended is None]
        if not labels:
            continue
        hits.append(sum(label == clip.label for label in labels))
        counts.append(len(labels))
        nulls.append(sum(label is None for label in labels))
        per_class.setdefault(clip.label, []).append((hits[-1], counts[-1]))
    shares = np.asarray(hits) / np.maximum(counts, 1)
    return {
        "method": "ta-bow+dnp-dl",
        "decision_accuracy": float(shares.mean()) if counts else None,
        "decision_accuracy_pooled": float(sum(hits) / sum(counts)) if counts else None,
        "clips_at_90": float(np.mean(shares >= 0.9)) if counts else None,
        "null_share": float(sum(nulls) / sum(counts)) if counts else None,
        "clips": len(counts),
        "clips_too_short": len(clips) - len(counts),
        "decisions": int(sum(counts)),
        "per_class": {label: {"decision_accuracy": float(np.mean([h / n for h, n in v])),
                              "decision_accuracy_pooled": sum(h for h, _ in v) / sum(n for _, n in v),
                              "clips": len(v), "decisions": sum(n for _, n in v)}
                      for label, v in sorted(per_class.items())},
    }


# -- reports ----------------------------------------------------------------------------------------


def markdown_table(row: dict[str, Any]) -> str:
    """The overall figures of one result row and its per-class breakdown as Markdown; the median time to label
    (over the segments ever labelled right) has the share never labelled right beside it."""
    columns = [k for k in ("f1", "precision", "recall", "latency_median_s", "latency_p90_s", "frame_accuracy",
                           "action_frame_accuracy", "segment_f1", "time_to_label_median_s", "time_to_label_missed",
                           "decision_accuracy", "decision_accuracy_pooled", "clips_at_90", "null_share", "clips",
                           "clips_too_short", "decisions")
               if k in row]
    lines = ["| class | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns),
             f"| **all** ({row['method']}) | " + " | ".join(_cell(row.get(k)) for k in columns) + " |"]
    for name, figures in row["per_class"].items():
        lines.append(f"| {name} | " + " | ".join(_cell(figures.get(k)) for k in columns) + " |")
    return "\n".join(lines)


def _cell(value: Any) -> str:
    if value is None:
        return ""
    return str(value) if isinstance(value, int) else f"{value:.3f}"


def plot_frame_runs(directory: str | Path, runs: Sequence[FrameRun], prefix: str) -> list[Path]:
    """One PNG per stream: true and predicted label over time as two coloured bands."""
    plt = pyplot()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    names = sorted({*np.concatenate([r.truth for r in runs]).tolist(), *np.concatenate([r.pred for r in runs])})
    index = {n: i for i, n in enumerate(names)}
    colours = label_colours(len(names))
    written = []
    for k, run in enumerate(runs):
        bands = np.stack([[index[x] for x in run.truth], [index[x] for x in run.pred]])
        fig, ax = plt.subplots(figsize=(10, 2.4))
        # One colour per label and one band of the colour bar each, its tick in the band's middle.
        image = ax.imshow(bands, aspect="auto", interpolation="nearest", cmap=colours, vmin=-0.5,
                          vmax=len(names) - 0.5, extent=(0, len(run.truth) / run.fps, 1.5, -0.5))
        ax.set_yticks([0, 1], ["truth", "prediction"])
        ax.set_xlabel("time (s)")
        ax.set_title(f"{run.name}: frame accuracy {stream_metrics.frame_accuracy(run.truth, run.pred):.3f}, "
                     f"in actions {stream_metrics.action_frame_accuracy(run.truth, run.pred):.3f}")
        bar = fig.colorbar(image, ax=ax, ticks=range(len(names)))
        bar.ax.set_yticklabels([n or NO_ACTION for n in names], fontsize=8 if len(names) <= 12 else 6)
        written.append(save_figure(fig, directory / f"{prefix}-{k:02d}-timeline.png"))
    return written


def label_colours(n: int):
    """A colour map of ``n`` distinct colours: tab20's up to 20 labels, beyond that evenly spaced hues (tab20
    alone gave every label past the 20th the 20th's colour)."""
    from matplotlib.colors import ListedColormap

    plt = pyplot()
    source = plt.get_cmap("tab20").colors[:n] if n <= 20 else plt.get_cmap("hsv")(np.linspace(0, 1, n, endpoint=False))
    return ListedColormap(source)
