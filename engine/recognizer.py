"""Per-stream online recognition: frames in, decisions out (DESIGN §5).

Each frame is checked (sequence, layout, lost joints), featurised, quantised
to a codeword and pushed into one :class:`SlidingTABoW` per window length.
Every ``hop`` frames the full windows are classified, the window whose code
commits most clearly to one class wins, null rejection (a low score, or a
body that hardly moved over the shortest window) and hysteresis turn it
into a label, and the nearest library clips of the top classes are
attached.  Bad input is normal input: every kind is counted, none poisons
the windows.
"""

from __future__ import annotations

import logging
import math
import time
import zlib
from collections import deque
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field, fields
from fractions import Fraction
from functools import lru_cache
from typing import Any

import numpy as np

from tabow.models.lost_joints import MAX_LOST_FRACTION, NO_SKELETON
from tabow.streamer.layouts import get_layout, mapping
from tabow.streamer.protocol import (MAX_FPS, MAX_SEQ, STREAM_END_REASONS, EndOfStream, FrameMessage,
                                     ProtocolError, ResultMessage, check_values)
from tabow.streamer.stream_rules import CLOCK_FAST, RATE_CHANGE, RATE_SETTLE

from .context import ClassContext
from .decisions import (EVENT_END, HysteresisSmoother, SegmentEvent, best_of_windows, length_weights,
                        margin_confidence, neighbor_vetoes)
from .frame_path import BEYOND_LIMIT, FramePath
from .stillness import PoseRing
from .window import SlidingTABoW

logger = logging.getLogger(__name__)

DECISION_RATE_HZ = 10.0
# Share of the shortest window a (re)started stream's first decision needs (see StreamRecognizer).
MIN_FILL = 0.75
# The layouts of pose networks on camera images (tabow camera's), which a coco-17 model takes.
CAMERA_LAYOUTS = ("coco-17", "blazepose-33")
# Each decision's code continues from the previous one (windows 0.1 s apart), so a few FISTA steps
# per decision add up.  Chosen on training actors only (model on HDM05 bd+bk, replaying dg's clips):
# 4, 8, 12, 16 and 30 steps name 95.3, 95.5, 95.2, 95.3 and 95.1 % of decisions correctly, and 8
# costs a quarter of 30.
LIVE_CODE_ITER = 8
LIVE_CODE_TOL = 1e-5
# A stream's first usable frames whose bone lengths are held against the model's, once; and how far a bone's
# length, in mean bone lengths of its skeleton, may stray from the model's before the stream is warned of.
# Over each clip's first 30 usable frames, the real recordings strayed by at most 0.93 (MSRC-12 against
# MSR-Action3D's bones; HDM05, MSR-Action3D and generated coco-17 against their own by at most 0.33), and
# their joints in a wrong order (MSR-Action3D's file order as kinect-v1, random orders) by 1.31 or more
# (experiments/bone_check.py).  Left and right swapped keep every bone's length: not seen.
BONE_SAMPLES = 30
ODD_BONE = 1.15
# The same frames' median head height above the root along the layout's vertical (models/body.py, WORLD_UP), in
# root-to-head lengths, below which a stream is warned of as upside down: y down, as an image's axes are, which a
# model with a heading block reads wrong (MSR-Action3D 0.674 of clips right -> 0.337) while its bones fit.  Over
# every block of 30 usable frames of HDM05 (its lieDownFloor clips lying at their end), CMU mocap6, MSR-Action3D,
# MSRC-12 and generated clips, the lowest median was -0.43 (HDM05, bending to the floor; CMU's -0.37); y down put
# 79 % (HDM05) to 98 % (MSRC-12) of the blocks below -0.7, and warned of 285 of HDM05's 287 streams from their
# first frames, 588 of MSRC-12's 593 and 456 of MSR-Action3D's 557, short clips unjudged
# (experiments/orientation_check.py).
# A z-up stream's head is level with its root, as a person's lying along the camera's axis is: not told apart,
# not warned of.
UPSIDE_DOWN = -0.7
# A decision whose window spans more seqs than this times the frames it holds (frames lost inside it) is counted
# in stretched_decisions: a frame lost in ten does not count, every other one lost does (one in five is at the
# bound, and some of its decisions count).
STRETCHED = 1.25
# A stream's frame steps whose t is held against seq at the stated fps, once, after its first RATE_SKIP (a
# camera's first second may be slower), over single steps, spans of RATE_SPAN frames and the whole (see
# _rates); and how far the rate nearest the stated one may stray from it before the stream is warned of (a
# bridge stating a default 30 fps for a 60 fps camera: windows twice their seconds, HDM05 labels 0.646 right
# against 0.909).  Over the hunt's clocks (tests: RATE_SAMPLES of HDM05 test clips, experiments/clock_rates.py)
# the right rates stayed within 0.05, and rates 2 times off or more were all warned of.  Either way: a rate 1.3
# times the stated one or 1.3 times below it.
RATE_SKIP = 30
RATE_SAMPLES = 30
RATE_SPAN = 10
RATE_MISMATCH = 0.3


def _rates(points: np.ndarray, fps: float) -> tuple[float, float, float]:
    """How many times the stated ``fps`` a clock runs at, from the ``t`` and seq of ``points`` (shape (n, 2)):
    the median of single steps, the median of steps over RATE_SPAN points, and the whole span's."""
    def over(k: int) -> np.ndarray:
        return (points[k:, 0] - points[:-k, 0]) * fps / (points[k:, 1] - points[:-k, 1])
    return float(np.median(over(1))), float(np.median(over(RATE_SPAN))), float(over(len(points) - 1)[0])


# Seconds from a stream's clock origin beyond which a fresh start takes a new one: a float64 there still adds
# a frame's 1/fps (at 2^32 its step is 1e-6 s), and no stream runs 136 years.
FAR_CLOCK = 2.0 ** 32

# How far from whole (a share of the hop) a hop of frames between decisions is taken as whole.
NEAR_WHOLE_HOP = 0.02


@lru_cache(maxsize=256)
def frames_per_decision(fps: float, decision_rate_hz: float) -> int | Fraction:
    """Frames between two decisions of a stream at ``fps`` deciding ``decision_rate_hz`` times a second (at most
    every frame): an int where it is whole within :data:`NEAR_WHOLE_HOP`, else a Fraction.

    A stream decides where ``(seq + phase) // frames_per_decision(...)`` moves on, so the rate holds where
    fps / rate is not whole (25 fps at 10 Hz decides 10 times a second, on 2 of every 5 frames; a rounded hop
    of 2 decided 12.5 times), and a whole hop decides on the frames it always did.  Exact, as integer
    arithmetic: a seq may be up to 2^63 - 1, where a float quotient would skip or repeat decisions.  A rate
    within 2 % of a whole hop's takes the whole hop: a source's measured rate (MSRC-12's 29.99-30.58 fps from
    its timestamps, NTSC's 29.97) or a decimal rate binary cannot hold (12 fps at 1.2 Hz) then decides on the
    frames a whole hop does, not on buckets drifting through them.

    Parameters
    ----------
    fps, decision_rate_hz : float
        > 0.

    Returns
    -------
    int or Fraction
        >= 1.
    """
    frames = fps / decision_rate_hz
    if frames <= 1:
        return 1
    whole = round(frames)
    if abs(frames - whole) <= NEAR_WHOLE_HOP * frames:
        return int(whole)
    return Fraction(frames).limit_denominator(1000)


def decision_phase(stream: str) -> int:
    """Offset of a stream's decision buckets, fixed by its name (the same every run).

    Streams started together would all decide on the same frame and queue behind
    each other; a hash of the name spreads them over the hop.  A name ending in
    ``/<k>`` is the k-th stream of one source (the DepthAI source names each
    tracked person so, and its people arrive with the same seq): the phase is the
    prefix's hash plus k, so one source's streams decide on consecutive frames
    instead of colliding at random.
    """
    prefix, slash, index = stream.rpartition("/")
    if slash and index.isdigit() and len(index) <= 9:
        return zlib.crc32(prefix.encode("utf-8")) + int(index)
    return zlib.crc32(stream.encode("utf-8"))


@dataclass
class StreamCounters:
    """What happened to a stream's frames (or, summed, to all streams')."""

    frames: int = 0
    accepted: int = 0
    invalid: int = 0
    filled: int = 0
    dropped: int = 0
    duplicates: int = 0
    out_of_order: int = 0
    restarts: int = 0
    gap_resets: int = 0
    resizes: int = 0
    decisions: int = 0
    odd_skeletons: int = 0
    odd_orientations: int = 0
    stretched_decisions: int = 0
    rate_mismatches: int = 0
    invalid_reasons: dict[str, int] = field(default_factory=dict)

    def reject(self, reason: str) -> None:
        self.invalid += 1
        self.invalid_reasons[reason] = self.invalid_reasons.get(reason, 0) + 1

    def add(self, other: StreamCounters) -> None:
        """Accumulate ``other`` into these counters."""
        for f in fields(self):
            if f.name != "invalid_reasons":
                setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))
        for reason, count in other.invalid_reasons.items():
            self.invalid_reasons[reason] = self.invalid_reasons.get(reason, 0) + count

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        out["invalid_reasons"] = dict(self.invalid_reasons)
        return out


@dataclass(frozen=True)
class Decision:
    """One decision of one stream.

    Attributes
    ----------
    stream, seq, t
        Stream and the newest frame the decision covers.
    label : str or None
        The smoothed label (None: no known action).
    raw_label : str or None
        This decision's own label after null rejection, before smoothing; None also when the
        classifier names one of the bundle's ``null_classes``.
    confidence : float
        Rejection score of the winning window (see ``rejection_score``), in [0, 1]; with ensemble
        members, the margin of the averaged class scores times the mean code concentration; with a
        context, the margin of the mixed scores times that concentration; with the recognizer's
        ``concentration_power`` p other than 1, the margin times the concentration to the power p.
    scores : tuple of (str, float)
        Top classes by inverse-residual score (mixed with the context, if any), best first.
    window : (int, int)
        First and last seq of the winning window.
    window_s : float
        Its length in seconds (frames held ÷ frame rate; shorter than the
        shortest window length while a (re)started stream fills it).
    span_s : float
        The seconds its frames span by seq (``window``'s seqs ÷ frame rate): longer than ``window_s`` by the
        frames lost or unusable inside it, which the window does not hold (its frames are the last usable ones,
        however far back).  After a rate change it is reckoned at the new rate, as ``window_s`` is.
    neighbors : tuple
        Nearest library clips (``Neighbor`` records with clip, label, chi2).
    events : tuple of SegmentEvent
        The segment starts and ends, and the performances (``action``), this decision caused.
    evidence : tuple of float
        Every class's score from the windows alone (averaged over ensemble members, before any
        context), in the model's class order; empty for a decision that only carries events.
    concentration : float
        The code concentration (before any ``concentration_power``) the confidence is the scores'
        margin times.
    still : bool
        The body hardly moved over the shortest window (only with the bundle's ``still_threshold``), so
        ``raw_label`` is None whatever the scores say.
    rejected : str or None
        Why ``raw_label`` is None: ``"still"``, ``"null-class"``, ``"below-threshold"`` or ``"veto"``
        (the first that holds, in that order); None when it names a class.
    ended : str or None
        For a decision that only ends the stream's open segment as the stream ends, how it ended (one of
        the protocol's ``STREAM_END_REASONS``: ``"eos"``, ``"idle"``, ``"gap"``, ``"restart"``, ``"reload"``,
        ``"stop"``); None otherwise.
    """

    stream: str
    seq: int
    t: float
    label: str | None
    raw_label: str | None
    confidence: float
    scores: tuple[tuple[str, float], ...] = ()
    window: tuple[int, int] = (0, 0)
    window_s: float = 0.0
    span_s: float = 0.0
    neighbors: tuple[Any, ...] = ()
    events: tuple[SegmentEvent, ...] = ()
    evidence: tuple[float, ...] = ()
    concentration: float = 0.0
    still: bool = False
    rejected: str | None = None
    ended: str | None = None

    @property
    def why(self) -> str | None:
        """Why the smoothed label is None (``rejected``, or ``"settling"`` while the hysteresis has not yet
        adopted the class this decision names); None when there is a label."""
        if self.label is not None:
            return None
        return self.rejected if self.raw_label is None else "settling"

    def to_messages(self, latency_ms: float = 0.0) -> list[ResultMessage]:
        """Wire results: one per event, else one with ``why``.

        An ``end`` carries the ended label, and ``why`` when no label follows it, so a consumer can tell a
        performer who stopped (``still``) from a movement the model no longer recognises."""
        base = dict(
            stream=self.stream,
            seq=self.seq,
            t=self.t,
            confidence=self.confidence,
            scores=[{"label": label, "score": score} for label, score in self.scores],
            window=self.window,
            neighbors=[{"clip": n.clip, "label": n.label, "chi2": n.chi2} for n in self.neighbors],
            latency_ms=latency_ms,
        )
        if not self.events:
            return [ResultMessage(label=self.label, event=None, why=self.why, **base)]
        return [ResultMessage(label=e.label, event=e.kind, why=self.why if e.kind == EVENT_END else None,
                              ended=self.ended if e.kind == EVENT_END else None, **base)
                for e in self.events]


class StreamRecognizer:
    """Online recognition state of one skeleton stream.

    Parameters
    ----------
    bundle : ModelBundle or LiveModel
        Trained models (per-frame arrays, classifier, library, adjacency,
        window_lengths_s, null and stillness thresholds, null classes).
    window_lengths_s : tuple of float, optional
        Window lengths in seconds, of this recognizer and its ``members`` alike; default each bundle's own.
    hop : int, optional
        Frames between decisions; default the slower of ``decision_rate_hz`` and
        every frame at the stream's current frame rate (:func:`frames_per_decision`,
        which need not be whole).  Decisions fall on frames whose seq starts a
        hop-long bucket, at a phase fixed by the stream's name.
    decision_rate_hz : float
        Decisions per second without a ``hop`` (10: a label follows a change at
        most 0.1 s after the window does; more cost a window coding each).
    top_k : int
        Library neighbours attached to each decision.
    neighbors_classes : int
        Neighbours are drawn from this many top classes (the paper shows two).
    min_fill : float
        While no window is full (a stream's start, or after a gap or a
        restart), the shortest window decides alone, at the stream's decision
        slots, once it holds this share of its length, so a stream that
        (re)starts is named before a whole window has passed; 1 waits for the
        full window.
    max_lost_fraction : float
        A frame with more lost joints (NaN, inf or exactly zero, a root-relative
        skeleton's root excepted) than this
        share is skipped; one with fewer takes each lost joint from the
        previous accepted frame, or from its parent's (or, the root, a
        child's) when it has not been seen since the stream (re)started.
    min_joint_confidence : float
        A joint whose ``conf`` (when the frame carries one) is below this is
        lost as well; 0, the default, goes by the coordinates alone.
    enter, exit : int
        Hysteresis of the smoothed label (see ``HysteresisSmoother``).
    restart_gap : int
        A seq this far behind the newest one means the source restarted.
    code_iter, code_tol : int or None, float or None
        FISTA budget of each decision's sparse code, warm-started from the
        previous decision's code (windows 0.1 s apart have nearly the same
        code), in single precision; None takes the classifier's own
        "exact"-solve settings (500 steps, which at τ = 0.001 stop short
        of the lasso's minimum), in double precision.  The bundle's calibrated
        null threshold was set on exact solves, and a few steps' codes are
        less concentrated: their confidences run lower than exact ones, so a
        threshold chosen on live decisions (the MSRC-12 protocol's) fits them
        better.
    warm_start : bool
        Start each decision's code from the previous one (False: from zero).
    neighbor_veto : bool
        A decision whose nearest library clip (among the ``neighbors_classes``
        best classes) is of another class than its best is "no action"
        (:func:`~tabow.engine.decisions.neighbor_vetoes`).
    concentration_power : float
        The decision's confidence is the margin of its class scores times the
        code concentration to this power (1: the model's rejection score, on
        which its null threshold was calibrated, by exact solves; 0: the
        margin alone).  The
        window a decision goes by is the one of highest confidence (times its
        length weight).  On MSRC-12's development persons at DNP-DL τ = 0.001
        the margin alone told performances from the rest better (see
        ``Msrc12Config``).
    window_length_power : float
        The window a decision goes by is the one of highest confidence times
        its length to this power (0: confidence alone; see
        :func:`~tabow.engine.decisions.length_weights`).  A short window sees
        part of a motion, which may look like part of another class.
    stream : str, optional
        Stream name put into decisions; by default the stream its first frame names.
    frame_path : FramePath, optional
        The bundle's compiled per-frame path, to share one among many streams.
    members : sequence of ModelBundle or LiveModel
        Further models of the same classes and input layout (an ensemble, e.g.
        of two frame-feature variants, or of window lengths).  Each follows the stream
        with windows of its own, of its bundle's lengths (of ``window_lengths_s``
        when given); a decision averages the models' class scores
        of their winning windows and their codes' concentration, so
        ``confidence`` is the margin of the averaged scores times the mean
        concentration (with no members, exactly the single model's rejection
        score).  Neighbours come from this bundle's library.
    member_paths : sequence of FramePath, optional
        The members' compiled per-frame paths, to share among many streams.
    context_half_life_s, context_weight : float or None, float
        With a half-life, each decision mixes the stream's decayed past class scores into its own
        (:class:`~tabow.engine.context.ClassContext`): a stream that has lately been doing one action
        leans towards it.  Neighbours and the veto still go by the windows' own best classes.
        None (the default) or weight 0: no context.
    action_delays : mapping of str to float, optional
        Seconds after its confidence peak that each label's ``action`` event
        is reported (see ``HysteresisSmoother``); labels absent: at once.
    end_actions : collection of str
        Labels whose ``action`` event comes with the end of their segment instead of at
        their confidence peaks (see ``HysteresisSmoother``).
    warned : set, optional
        Kinds of problem (an unmappable layout, a clock standing still) already warned of, shared among an
        engine's streams: a problem every passer-by of a camera brings is a WARNING once, then INFO per
        stream.  Default a set of this recognizer's own.
    """

    def __init__(
        self,
        bundle: Any,
        window_lengths_s: tuple[float, ...] | None = None,
        hop: int | None = None,
        decision_rate_hz: float = DECISION_RATE_HZ,
        top_k: int = 5,
        neighbors_classes: int = 2,
        min_fill: float = MIN_FILL,
        max_lost_fraction: float = MAX_LOST_FRACTION,
        min_joint_confidence: float = 0.0,
        enter: int = 2,
        exit: int = 3,
        restart_gap: int = 1000,
        code_iter: int | None = LIVE_CODE_ITER,
        code_tol: float | None = LIVE_CODE_TOL,
        warm_start: bool = True,
        neighbor_veto: bool = False,
        concentration_power: float = 1.0,
        window_length_power: float = 0.0,
        stream: str | None = None,
        frame_path: FramePath | None = None,
        members: Sequence[Any] = (),
        member_paths: Sequence[FramePath] | None = None,
        context_half_life_s: float | None = None,
        context_weight: float = 0.0,
        action_delays: Mapping[str, float] | None = None,
        end_actions: Collection[str] = (),
        warned: set | None = None,
    ) -> None:
        lengths = tuple(bundle.window_lengths_s if window_lengths_s is None else window_lengths_s)
        if not lengths or min(lengths) <= 0:
            raise ValueError(f"window lengths must be positive seconds, got {lengths}")
        if hop is not None and hop < 1:
            raise ValueError(f"hop must be >= 1 frame, got {hop}")
        if not (np.isfinite(decision_rate_hz) and decision_rate_hz > 0):
            raise ValueError(f"decision_rate_hz must be finite and > 0, got {decision_rate_hz}")
        if not 0 < min_fill <= 1:
            raise ValueError(f"min_fill must be in (0, 1], got {min_fill}")
        if not 0 <= min_joint_confidence <= 1:
            raise ValueError(f"min_joint_confidence must be in [0, 1], got {min_joint_confidence}")
        if not (np.isfinite(concentration_power) and concentration_power >= 0):
            raise ValueError(f"concentration_power must be finite and >= 0, got {concentration_power}")
        if not (np.isfinite(window_length_power) and window_length_power >= 0):
            raise ValueError(f"window_length_power must be finite and >= 0, got {window_length_power}")
        if top_k < 1:
            raise ValueError(f"top_k must be >= 1 (neighbours and class scores per result), got {top_k}")
        # Each of these ran without complaint and decided wrongly (code_iter 0: every decision no action).
        for name, value, ok, want in (
                ("code_iter", code_iter, code_iter is None or code_iter >= 1, "None or >= 1 FISTA steps"),
                ("neighbors_classes", neighbors_classes, neighbors_classes >= 1, ">= 1 class"),
                ("max_lost_fraction", max_lost_fraction, 0 <= max_lost_fraction <= 1, "in [0, 1]"),
                ("restart_gap", restart_gap, restart_gap >= 1, ">= 1 seq")):
            if not ok:
                raise ValueError(f"{name} must be {want}, got {value}")
        unknown = sorted(set(action_delays or {}) - {str(c) for c in bundle.classifier.classes})
        bad = {k: v for k, v in (action_delays or {}).items() if not (np.isfinite(v) and v >= 0)}
        if unknown or bad:
            raise ValueError(f"action_delays: {f'{unknown} are not classes of the model' if unknown else ''}"
                             f"{'; ' if unknown and bad else ''}{f'{bad} are not seconds >= 0' if bad else ''}")
        self.bundle = bundle
        self.window_lengths_s = tuple(sorted(set(float(s) for s in lengths)))
        # Members keep their own bundles' windows unless lengths are given for all.
        self._member_window_lengths_s = None if window_lengths_s is None else self.window_lengths_s
        self.hop = hop
        self.decision_rate_hz = float(decision_rate_hz)
        self.top_k = int(top_k)
        self.neighbors_classes = int(neighbors_classes)
        self.min_fill = float(min_fill)
        self.max_lost_fraction = float(max_lost_fraction)
        self.min_joint_confidence = float(min_joint_confidence)
        self.restart_gap = int(restart_gap)
        self.code_iter = code_iter
        self.code_tol = code_tol
        self.warm_start = bool(warm_start)
        self.neighbor_veto = bool(neighbor_veto)
        self.concentration_power = float(concentration_power)
        self.window_length_power = float(window_length_power)
        self.stream = stream
        self._phase = 0 if stream is None else decision_phase(stream)
        self.counters = StreamCounters()
        self._layout = bundle.input_layout
        self._maps: dict[str, tuple[np.ndarray, int] | None] = {}
        self._warned = set() if warned is None else warned
        unknown = sorted(set(end_actions) - {str(c) for c in bundle.classifier.classes})
        if unknown:
            raise ValueError(f"end_actions {unknown} are not classes of the model; its classes: "
                             f"{', '.join(str(c) for c in bundle.classifier.classes)}")
        self._smoother = HysteresisSmoother(enter=enter, exit=exit, action_delays=action_delays,
                                            end_actions=end_actions)
        self._fps: float | None = None
        self._rate_moved = 0  # frames in a row at a rate further than RATE_CHANGE from _fps, theirs in _moved_rates
        self._moved_rates = np.zeros(RATE_SETTLE)
        self._clock_warned = False
        self._clock_ratios = np.zeros(RATE_SETTLE)
        # The stream's first t: its event clock counts seconds from there (see _follow_clock).  Kept when the
        # stream starts afresh, and across a reload (Engine), so the refractory times of its actions hold on.
        self.clock_origin: float | None = None
        # The first frames' t and seq, for the rate check (None once it is done).
        self._rate_points: np.ndarray | None = np.zeros((RATE_SAMPLES + 1, 2))
        self._n_rate_points = self._rate_skipped = 0
        self._windows: list[SlidingTABoW] = []
        self._class_names = [str(c) for c in bundle.classifier.classes]
        self._null_classes = frozenset(bundle.null_classes)
        self._path = frame_path if frame_path is not None else FramePath(bundle.frame_model())
        # The first usable frames, for the bone check (None once it is done, and for ensemble members).
        self._bone_samples: np.ndarray | None = np.zeros((BONE_SAMPLES, self._path.n_input_joints, 3))
        self._n_bone_samples = 0
        self._frame_state = self._path.new_state()
        self._joints = self._path.joints(self._frame_state)
        self._still: PoseRing | None = None
        self._gap_events: tuple[SegmentEvent, ...] = ()
        self._told: set[str] = set()  # the reasons of unusable frames logged for this stream
        self._gap_end = (0, 0.0, "gap")  # seq, t and how the stream ended, of the end in _gap_events
        self._members = self._member_recognizers(members, member_paths)
        self._context = None if context_half_life_s is None or not context_weight else \
            ClassContext(len(self._class_names), context_half_life_s, context_weight)
        self._clear_stream_state()

    def _member_recognizers(self, members: Sequence[Any], paths: Sequence[FramePath] | None,
                            ) -> list["StreamRecognizer"]:
        """One recognizer per ensemble member, fed the same frames and never deciding on its own."""
        paths = list(paths) if paths is not None else [None] * len(members)
        if len(paths) != len(members):
            raise ValueError(f"{len(paths)} member frame paths for {len(members)} members")
        out = []
        for k, (member, path) in enumerate(zip(members, paths)):
            if (mismatch := member_mismatch(self.bundle, member)) is not None:
                raise ValueError(f"ensemble member {k} {mismatch}")
            out.append(StreamRecognizer(member, window_lengths_s=self._member_window_lengths_s, hop=self.hop,
                                        decision_rate_hz=self.decision_rate_hz,
                                        min_fill=self.min_fill, max_lost_fraction=self.max_lost_fraction,
                                        min_joint_confidence=self.min_joint_confidence,
                                        restart_gap=self.restart_gap, code_iter=self.code_iter,
                                        code_tol=self.code_tol, warm_start=self.warm_start, stream=self.stream,
                                        concentration_power=self.concentration_power,
                                        window_length_power=self.window_length_power, frame_path=path,
                                        warned=self._warned))
            out[-1]._told = self._told  # the stream's unusable frames are said once, not once per model
            out[-1]._bone_samples = None  # and its bones checked once
        return out

    @property
    def hop_(self) -> int | Fraction:
        """Frames between decisions at the current frame rate: ``hop``, or :func:`frames_per_decision` (a
        Fraction where the frame rate is not a whole multiple of ``decision_rate_hz``)."""
        if self.hop is not None:
            return self.hop
        return frames_per_decision(self._fps or self.decision_rate_hz, self.decision_rate_hz)

    def _bucket_of(self, seq: int) -> int:
        """The decision bucket of ``seq``: ``(seq + phase) // hop_``, in integers alone for a Fraction hop (a
        Fraction's floor division cost every usable frame 1.5-2 µs more than an int's)."""
        hop = self.hop_
        if isinstance(hop, int):
            return (seq + self._phase) // hop
        return (seq + self._phase) * hop.denominator // hop.numerator

    @property
    def window_frames(self) -> tuple[int, ...]:
        """Current window lengths in frames."""
        return tuple(w.length for w in self._windows)

    @property
    def label(self) -> str | None:
        """The current smoothed label."""
        return self._smoother.label

    @property
    def end_actions(self) -> frozenset[str]:
        """The classes whose ``action`` event comes with the end of their segment."""
        return self._smoother.end_actions

    @property
    def last_actions(self) -> dict[str, float]:
        """When each label's last ``action`` was, on the stream's event clock (the refractory time's start): seconds
        from the stream's first ``t``, ``clock_origin``."""
        return self._smoother.last_actions

    def reset(self, t: float | None = None, end_actions: bool = True,
              confirm_rising: bool = True) -> tuple[SegmentEvent, ...]:
        """Forget the stream's frames and decisions (counters stay); returns open segments' end events.

        ``t`` (default: the stream's event clock) times an end action's refractory start; without
        ``end_actions``, a segment of one of the ``end_actions`` ends without its action (a reload: the
        performance goes on, and its action comes with the end of the stream's next segment); without
        ``confirm_rising``, a performance whose confidence was still rising is left to the frames that follow
        (see :meth:`HysteresisSmoother.reset`).
        """
        clock = next((c for c in (t, self._clock) if c is not None and math.isfinite(c)), None)
        self._clear_stream_state()
        for member in self._members:
            member.reset()
        return self._smoother.reset(clock, end_actions=end_actions, confirm_rising=confirm_rising)

    def process(self, frame: FrameMessage) -> Decision | None:
        """Feed one frame; returns a decision on the first accepted frame of each hop of seqs, else None."""
        self.counters.frames += 1
        # As the decoder refuses them, for frames built in Python: a NaN t poisoned the events' clock, and a
        # decision on it could not be encoded.
        if not math.isfinite(frame.t):
            self.counters.reject("non-finite")
            return None
        if not (frame.t >= 0 and 0 <= frame.seq <= MAX_SEQ):
            self.counters.reject("absurd-value")
            return None
        if self.stream is None:
            # Its decisions must name a stream a result can be sent on; its phase follows the name.
            self.stream, self._phase = frame.stream, decision_phase(frame.stream)
            for member in self._members:
                member.stream = frame.stream
        if not self._in_sequence(frame.seq, frame.t):
            return None
        # The seqs deque holds the longest window's usable frames: its length is the capacity, per frame cheaply.
        if self._seqs and frame.seq - self._seqs[-1] - 1 >= self._seqs.maxlen:
            self._lost_track(frame)
        self._last_t = frame.t
        self._follow_clock(frame)
        # After this stream's own sequence check: a gap that reset it has reset the members too.
        for member in self._members:
            member._follow(frame)
        code = self._code_of(frame)
        if code >= 0:
            self._usable_t, self._usable_clock = frame.t, self._clock
            self._push(frame.seq, code)
            if self._still is not None:
                self._still.push(self._joints)
        if self._gap_events:
            # The segment open before a long gap ends, reported with the first frame after it.
            events, self._gap_events = self._gap_events, ()
            seq, t, ended = self._gap_end
            return Decision(self.stream, seq, t, None, None, 0.0, window=(seq, seq), events=events, ended=ended)
        if code < 0:
            return None
        # The first frame of each hop-long bucket of seqs decides, so decisions fall on the same
        # frames whatever frame the stream started at, and a dropped frame does not skip a decision.
        # Only those frames: a stream's first decision waits for the first bucket after its shortest
        # window became usable, so streams started together do not all decide on the frame that
        # makes theirs usable (16 such decisions queued for 6 ms in tabow bench).
        bucket = self._bucket_of(frame.seq)
        if bucket == self._bucket:
            return None
        self._bucket = bucket
        decision = self._decide(frame)
        if decision is not None:
            self.counters.decisions += 1
        return decision

    def _follow_clock(self, frame: FrameMessage) -> None:
        """Advance the clock events are timed by (``_clock``): the frame's ``t`` while it moves on.

        A source clock that stands still or steps back while seq moves on (a restart is told by seq) would
        hold the refractory time open forever or restart it on every frame; there the frames since, at the
        stream's rate, advance it, and it goes on at ``t``'s rate from where it stands once ``t`` moves on.  They
        advance it too where ``t`` runs too fast to be seconds (:meth:`_clock_runs_fast`).  The clock counts from
        the stream's first ``t`` (``clock_origin``): near an epoch in microseconds or nanoseconds (1.7e18) a
        float64 cannot add a frame's 1/fps, so an absolute clock stood still and the refractory time never ended.
        """
        if self.clock_origin is None or (self._clock == -math.inf and abs(frame.t - self.clock_origin) >= FAR_CLOCK):
            # A fresh start on a clock that went back from an epoch (a source restarted, its t from 0): the
            # clock goes on from the last action, as the refractory times it, instead of standing at -1.7e18.
            self.clock_origin = frame.t - max(self.last_actions.values(), default=0.0)
        t = frame.t - self.clock_origin
        if self._rate_points is not None:
            self._judge_rate(t, frame.seq, frame.fps)
        if self._fps is None or self._clock == -math.inf:
            self._clock, self._clock_offset = t, 0.0
        elif t > self._clock_t and not self._clock_runs_fast(t, frame.seq, frame.fps):
            self._clock = t + self._clock_offset
        else:
            if t <= self._clock_t and not self._clock_warned:
                self._clock_warned = True
                self._warn("clock", "stream %s: its clock t stood still or went back at seq %d (%.6g after "
                           "%.6g s); its events are timed by seq and frame rate there", self.stream, frame.seq,
                           frame.t, self._clock_t + self.clock_origin)
            step = (frame.seq - self._clock_seq) / self._fps
            if math.isfinite(t):
                # From here the clock runs at t's rate again, offset by what t lost.
                self._clock_offset += self._clock_t - t + step
            self._clock += step
        if math.isfinite(t):
            self._clock_t = t
        self._clock_seq = frame.seq

    def _clock_runs_fast(self, t: float, seq: int, fps: float) -> bool:
        """Whether the stream's ``t`` is not in seconds: it ran over CLOCK_FAST times faster than its seq at the
        rate the frames state (``fps``, so a rate that fell is not taken for it) for RATE_SETTLE frames in a row
        (a pause moves it on once), so, until the stream starts afresh, its events are timed by seq and rate,
        or a refractory time of 1.5 s would pass in 1.5 ms.  Its units a second are those steps' median."""
        if self._clock_fast:
            return True
        ratio = (t - self._clock_t) * fps / max(seq - self._clock_seq, 1)
        if ratio > CLOCK_FAST:
            self._clock_ratios[self._clock_fast_steps] = ratio
            self._clock_fast_steps += 1
        else:
            self._clock_fast_steps = 0
        if self._clock_fast_steps < RATE_SETTLE:
            return False
        self._clock_fast, self._clock_units_per_s = True, float(np.median(self._clock_ratios))
        # Seconds from here on: the clock so far counted t's units from the origin.
        self._clock /= self._clock_units_per_s
        self._warn("fast clock", "stream %s: its clock t runs %.3g times faster than its seq at %g fps (not in "
                   "seconds: milliseconds?); its events are timed by seq and frame rate", self.stream,
                   self._clock_units_per_s, fps)
        return True

    def _judge_rate(self, t: float, seq: int, fps: float) -> None:
        """Keep ``t`` and ``seq`` of RATE_SAMPLES + 1 of the stream's frames whose clock moved on, and once there
        are that many, say whether ``t`` runs at the rate stated (``fps``, within RATE_MISMATCH): windows are sized
        from ``fps``, so a wrong one gives windows of other lengths than the model's, and wrong labels, unseen.

        The stream's first RATE_SKIP such frames are not kept.  The rate is, of three estimates of the ``t`` step
        per seq (:func:`_rates`), the nearest the stated one: only a rate all three find off is one, as a
        jittered clock moves single steps, a clock stamped as frames arrive in bursts moves single steps and
        short spans, and pauses move spans and the whole, but none moves all three; a dropped frame is a seq
        the step spans.  A clock standing still says nothing of it, and one in other units than seconds
        (:meth:`_clock_runs_fast`) is warned of as that."""
        points, n = self._rate_points, self._n_rate_points
        if n and (t <= points[n - 1, 0] or seq <= points[n - 1, 1]) or not 0.0 < fps <= MAX_FPS:
            return
        if self._rate_skipped < RATE_SKIP:  # a camera's first second may come slower, or in a burst
            self._rate_skipped += 1
            return
        points[n] = t, seq
        self._n_rate_points = n = n + 1
        if n < len(points):
            return
        self._rate_points = None  # once per stream
        ratio = min(_rates(points, fps), key=lambda r: abs(math.log(r)))
        if 1.0 / (1.0 + RATE_MISMATCH) <= ratio <= 1.0 + RATE_MISMATCH or ratio > CLOCK_FAST:
            return
        self.counters.rate_mismatches += 1
        logger.warning("stream %s: it states %.4g fps, and its clock t says %.4g frames a second; its windows are "
                       "sized from the stated rate, so they are not the model's lengths and its labels may be wrong "
                       "(docs/protocol.md, fps). Health counts such streams in rate_mismatches", self.stream, fps,
                       fps / ratio)

    def _follow(self, frame: FrameMessage) -> None:
        """An ensemble member's part of :meth:`process`: the frame into its windows, no decision."""
        if self._in_sequence(frame.seq, frame.t):
            self._last_t = frame.t
            code = self._code_of(frame)
            if code >= 0:
                self._push(frame.seq, code)

    def due(self, seq: int) -> bool:
        """Whether a usable frame ``seq`` would start a new decision bucket (and so decide)."""
        return self._bucket is not None and self._bucket_of(seq) != self._bucket

    def _push(self, seq: int, code: int) -> None:
        self._codes.append(code)
        self._seqs.append(seq)
        for window in self._windows:
            window.push(code)
        self.counters.accepted += 1

    def finish(self, seq: int, ended: str = "eos") -> Decision | None:
        """End the stream at ``seq`` (one past its last frame, or its end-of-stream's), as ``ended`` says it
        ended: reset, and return a decision carrying the open segment's end, if any, at the capture time of
        the last frame it took."""
        last = self._last_seq
        if last is not None and seq <= last:
            seq = last + 1  # an end of stream before frames it had: its end still follows them
        elif last is not None and seq - last - 1 <= self.restart_gap:
            self.counters.dropped += seq - last - 1  # frames its end of stream says were sent, never received
        goes_on = ended in ("reload", "restart")  # the same source's next frames see the rest of its performance
        t, events = self._last_t, self.reset(end_actions=ended != "reload", confirm_rising=not goes_on)
        if not events:
            return None
        seq = min(seq, MAX_SEQ)  # a stream whose last frame had the last seq: its end can carry no later one
        return Decision(self.stream, seq, t, None, None, 0.0, window=(seq, seq), events=events, ended=ended)

    def _clear_stream_state(self) -> None:
        for window in self._windows:
            window.clear()
        if self._still is not None:
            self._still.clear()
        self._frame_state.reset()
        self._codes: deque[int] = deque(maxlen=self._codes_capacity())
        self._seqs: deque[int] = deque(maxlen=self._codes_capacity())
        self._last_seq: int | None = None
        self._last_t = 0.0
        self._usable_t, self._usable_clock = 0.0, -math.inf  # the last usable frame's t and event clock
        self._clock, self._clock_offset, self._clock_t, self._clock_seq = -math.inf, 0.0, -math.inf, 0
        self._clock_fast, self._clock_fast_steps, self._clock_units_per_s = False, 0, 1.0
        self._rate_moved = 0
        self._bucket: int | None = None
        self._warm_codes: np.ndarray | None = None
        if self._context is not None:
            self._context.reset()

    def _codes_capacity(self) -> int:
        return max(self.window_frames, default=1)

    def _in_sequence(self, seq: int, t: float) -> bool:
        last = self._last_seq
        if last is not None and seq <= last:
            if last - seq >= self.restart_gap:
                logger.info("stream %s restarted (seq %d after %d)", self.stream, seq, last)
                self.counters.restarts += 1
                self._start_afresh(last, "restart")
            elif seq == last:
                self.counters.duplicates += 1
                return False
            else:
                self.counters.out_of_order += 1
                return False
        elif last is not None:
            gap = seq - last - 1
            if gap >= self._codes_capacity():
                # Far more frames missing than the source's clock has time for: it numbered its frames afresh
                # (or sent a wild seq), and counting the jump as dropped frames would swamp the count.
                elapsed = (t - self._last_t) / self._clock_units_per_s
                if self._fps is not None and elapsed < 0.5 * gap / self._fps:
                    logger.info("stream %s restarted (seq %d after %d, %.3g s later)", self.stream, seq, last,
                                elapsed)
                    self.counters.restarts += 1
                    ended = "restart"
                else:
                    # Nothing in the windows is adjacent to this frame any more: deciding on them
                    # would name what happened before the gap.
                    logger.info("stream %s: %d frames missing, starting fresh windows", self.stream, gap)
                    self.counters.dropped += gap
                    self.counters.gap_resets += 1
                    ended = "gap"
                self._start_afresh(last, ended)
            else:
                self.counters.dropped += gap
        self._last_seq = seq
        return True

    def _lost_track(self, frame: FrameMessage) -> None:
        """No usable skeleton over as many seqs as the longest window before ``frame`` (frames unusable or
        missing): the windows hold only frames from before, and deciding on them later named a performance
        20 s old.  The open segment ends where the usable frames did, as after a gap in seq, and ``frame``
        starts the fresh windows."""
        last = self._seqs[-1]
        logger.info("stream %s: no usable skeleton from seq %d to %d, starting fresh windows", self.stream,
                    last + 1, frame.seq - 1)
        self.counters.gap_resets += 1
        self._start_afresh(last, "gap", self._usable_t, self._usable_clock)
        self._last_seq = frame.seq

    def _start_afresh(self, last: int, ended: str, t: float | None = None, clock: float | None = None) -> None:
        """Reset the stream after a restart or a long gap (``ended``); the open segment's end goes out with the
        next frame, where its frames ended: one past their last seq ``last``, at that frame's time (``t``, and
        ``clock`` on the event clock; default the last frame's)."""
        self._gap_end = (last + 1, self._last_t if t is None else t, ended)
        self._gap_events = self.reset(clock, confirm_rising=False)

    def _code_of(self, frame: FrameMessage) -> int:
        """The frame's codeword, or -1 after counting why the frame is unusable."""
        known = self._mapping_from(frame.layout)
        if known is None:
            self.counters.reject("layout")
            return -1
        index, n_joints = known
        joints = frame.joints
        if type(joints) is not np.ndarray or joints.dtype != np.float32 or not joints.flags.c_contiguous:
            joints = np.ascontiguousarray(joints, dtype=np.float32)
        if joints.shape != (n_joints, 3):
            self.counters.reject("shape")
            return -1
        conf = frame.conf
        if conf is not None:
            conf = np.ascontiguousarray(conf, dtype=np.float32)  # the decoder's own: no copy
            if conf.shape != (n_joints,):  # at any min_joint_confidence: the frame is not what it says
                self.counters.reject("shape")
                return -1
            if self.min_joint_confidence <= 0:
                conf = None
            elif np.isnan(conf).any():  # in-process only (the decoder refuses it): not confident
                conf = np.nan_to_num(conf, nan=0.0)
        if not 0.0 < frame.fps <= MAX_FPS:  # NaN too: frames built in Python, which the decoder has not checked
            self.counters.reject("absurd-value")
            return -1
        self._follow_rate(frame.fps)
        code = self._path.code(joints, index, self._frame_state, self._fps, self.max_lost_fraction, conf,
                               self.min_joint_confidence)
        if code >= 0:
            self.counters.filled += self._frame_state.filled
            if self._bone_samples is not None:
                self._sample_bones(frame.layout)
        elif code == BEYOND_LIMIT:
            self._refuse_far(frame.seq, joints)
        else:
            reason = "no-skeleton" if code == NO_SKELETON else "lost-joints"
            self.counters.reject(reason)
            if reason not in self._told:
                # Lost tracking is common (Kinect at a frame's edge): said once a stream, counted always.
                self._told.add(reason)
                logger.info("stream %s: seq %d %s, left out of its windows (health invalid_reasons.%s counts "
                            "such frames)", self.stream, frame.seq,
                            "has no joint seen" if reason == "no-skeleton" else
                            f"has over {self.max_lost_fraction:.0%} of its joints lost", reason)
        return code

    def _refuse_far(self, seq: int, joints: np.ndarray) -> None:
        """Count a frame with a coordinate beyond the wire's limit, as the decoder refuses it, and say so once a
        stream: built in Python, a skeleton 1e7 m away had been taken as any other."""
        try:
            # An infinite joint is lost here, as the engine has always taken it; the frame path said it is not one.
            check_values(np.where(np.isinf(joints), np.nan, joints), None, self.stream)
        except ProtocolError as exc:
            self.counters.reject(exc.reason)
            if exc.reason not in self._told:
                self._told.add(exc.reason)
                logger.info("seq %d refused, as the wire protocol refuses it: %s (health invalid_reasons.%s counts "
                            "such frames)", seq, exc.detail, exc.reason)

    def _sample_bones(self, layout: str) -> None:
        """Keep the stream's first usable frames, and once there are BONE_SAMPLES of them, say whether their
        bones fit the model's: a source sending its joints in another order than its layout's (MSR-Action3D's
        file order as kinect-v1) had every frame accepted and almost every label wrong, unseen."""
        samples = self._bone_samples
        samples[self._n_bone_samples] = self._frame_state.incoming
        self._n_bone_samples += 1
        if self._n_bone_samples < len(samples):
            return
        self._bone_samples = None  # once per stream
        self._check_orientation(samples)
        worst = self._path.worst_bone(samples)
        if worst is None or abs(worst[2] - worst[3]) <= ODD_BONE:
            return
        self.counters.odd_skeletons += 1
        child, parent, length, expected = worst
        logger.warning("stream %s: its bones do not fit the model's (the %s-%s bone is %.2f times the skeleton's "
                       "mean bone, %.2f in training): are its joints in the order of layout %r "
                       "(docs/protocol.md, Layouts)? Health counts such streams in odd_skeletons",
                       self.stream, parent, child, length, expected, layout)

    def _check_orientation(self, samples: np.ndarray) -> None:
        """Say whether the stream's first usable frames (``samples``) stand upside down (UPSIDE_DOWN): y down, as an
        image's axes are, had every frame accepted and a heading block's labels wrong, unseen by the bone check."""
        heights = self._path.head_heights(samples)
        if heights is None:
            return
        seen = heights[np.isfinite(heights)]
        if len(seen) < len(heights) / 2 or not float(np.median(seen)) < UPSIDE_DOWN:
            return
        self.counters.odd_orientations += 1
        logger.warning("stream %s: its head is below its root in most of its first %d usable frames (median %.2f "
                       "root-to-head lengths up): is its y axis down, as an image's is? The protocol's y is up "
                       "(docs/protocol.md, Coordinates), and a model with a heading block reads such a stream wrong. "
                       "Health counts such streams in odd_orientations", self.stream, len(heights),
                       float(np.median(seen)))

    def _mapping_from(self, layout: str) -> tuple[np.ndarray, int] | None:
        """Joint index into the model's layout and the joint count of ``layout``, or None if unmappable."""
        if layout not in self._maps:
            try:
                # A copy: the shared mapping is read-only, and numba compiles a second frame kernel, at the
                # stream's first frame (a second's stall), for a read-only index.
                index = np.array(mapping(layout, self._layout), dtype=np.int64)
                self._maps[layout] = (index, get_layout(layout).n_joints)
            except KeyError:
                # A camera's keypoints map onto no body-tracking layout, but every dataset maps into them.
                hint = "; a model trained with `tabow train … --layout coco-17` takes it" \
                    if layout in CAMERA_LAYOUTS else ""
                self._warn(("layout", layout, self._layout), "stream %s: layout %r cannot be mapped to %r%s",
                           self.stream, layout, self._layout, hint)
                self._maps[layout] = None
        return self._maps[layout]

    def _warn(self, kind: Any, message: str, *args: Any) -> None:
        """A WARNING the first time ``kind`` is met among the streams sharing ``warned``, INFO after that."""
        logger.log(logging.INFO if kind in self._warned else logging.WARNING, message, *args)
        self._warned.add(kind)

    def _follow_rate(self, fps: float) -> None:
        if self._fps is not None and abs(fps - self._fps) <= RATE_CHANGE * self._fps:
            self._rate_moved = 0
            return
        if self._fps is not None:
            self._moved_rates[self._rate_moved] = fps
            self._rate_moved += 1
            if self._rate_moved < RATE_SETTLE:
                return
            # The rate those frames hold, not the last one's (a jittering rate's last is any of them).
            fps = float(np.median(self._moved_rates))
            self.counters.resizes += 1
            logger.info("stream %s: frame rate %.3g -> %.3g fps, resizing windows", self.stream, self._fps, fps)
        self._fps, self._rate_moved = fps, 0
        lengths = sorted({max(1, round(s * fps)) for s in self.window_lengths_s})
        self._min_frames = max(1, math.ceil(self.min_fill * lengths[0]))
        n_words = self.bundle.n_words
        self._windows = [SlidingTABoW(n_words, n, self.bundle.adjacency) for n in lengths]
        self._length_weights = length_weights(lengths, self.window_length_power)
        if self.bundle.still_threshold is not None:
            # Over the window the threshold was calibrated on, the model's shortest: spread grows with the time
            # a window spans, so served with a 0.5 s window besides, a third of decisions in actions were still.
            still = max(1, round(min(self.bundle.window_lengths_s) * fps))
            self._still = PoseRing(still, self._joints.shape[0]) if self._still is None else self._still.resized(still)
        self._vectors = np.zeros((len(lengths), 3 * n_words))
        self._codes = deque(self._codes, maxlen=lengths[-1])
        self._seqs = deque(self._seqs, maxlen=lengths[-1])
        recent = list(self._codes)
        for window in self._windows:
            for code in recent[-window.length:]:
                window.push(code)
        self._warm_codes = None

    def _classify(self) -> tuple[int, float, np.ndarray, float] | None:
        """The winning window, its rejection score, class scores and code concentration; None while no window
        is usable."""
        # Shorter windows fill first, so the usable ones are a prefix of the sorted windows.
        n_full = sum(w.full for w in self._windows)
        if not n_full and len(self._windows[0]) >= self._min_frames:
            n_full = 1
        if not n_full:
            return None
        classifier = self.bundle.classifier
        H = self._vectors[:n_full]
        for window, row in zip(self._windows, H):
            window.vector(out=row)
        warm = self._warm_codes if self.warm_start and self._warm_codes is not None \
            and len(self._warm_codes) == n_full else None
        V, E = classifier.code_and_residuals(H, warm_start=warm, max_iter=self.code_iter, tol=self.code_tol,
                                             single=self.code_iter is not None)
        self._warm_codes = V
        best, score, proba, concentration = best_of_windows(E, V, classifier.atom_classes, self.concentration_power,
                                                            self._length_weights[:n_full])
        return best, float(score[best]), proba, concentration

    def _ensemble_scores(self, proba: np.ndarray, concentration: float) -> tuple[float, np.ndarray, float]:
        """Confidence, class scores and code concentration of this model and its members together (see
        ``members``)."""
        probas, concentrations = [proba], [concentration]
        for member in self._members:
            found = member._classify()
            if found is not None:
                probas.append(found[2])
                concentrations.append(found[3])
        mean = np.mean(probas, axis=0)
        if len(mean) == 1:
            return 1.0, mean, 1.0
        concentration = float(np.mean(concentrations))
        return margin_confidence(mean, concentration), mean, concentration

    def _is_still(self) -> bool:
        """Whether the body has hardly moved over the model's shortest window (see :mod:`tabow.engine.stillness`)."""
        # As soon as the first window decides: a stream's first decisions come before the ring is full.
        spread = None if self._still is None else self._still.spread(min(self._min_frames, self._still.n_frames))
        return spread is not None and spread < self.bundle.still_threshold

    def _decide(self, frame: FrameMessage) -> Decision | None:
        found = self._classify()
        if found is None:
            return None
        best, confidence, proba, concentration = found
        if self._members:
            confidence, proba, concentration = self._ensemble_scores(proba, concentration)
        evidence = tuple(proba.tolist())
        order = np.argsort(-proba, kind="stable")
        classes = [self._class_names[k] for k in order.tolist()]
        window_best = classes[0]
        # The windows' own best classes, not the context's, say which clips are near.
        neighbors = self.bundle.library.query(self._vectors[best], classes=classes[: self.neighbors_classes],
                                              k=self.top_k)
        if self._context is not None:
            proba = self._context.update(proba, self._clock)
            confidence = margin_confidence(proba, concentration)
            order = np.argsort(-proba, kind="stable")
            classes = [self._class_names[k] for k in order.tolist()]
        if self.concentration_power != 1.0:
            confidence = margin_confidence(proba, concentration ** self.concentration_power)
        rejected = self._rejection(classes[0], confidence, neighbors, window_best)
        raw = classes[0] if rejected is None else None
        smoothed = self._smoother.update(raw, confidence, t=self._clock)
        length = len(self._windows[best])
        first, last = self._seqs[-length], self._seqs[-1]
        span_s = (last - first + 1) / self._fps
        if span_s > STRETCHED * length / self._fps:
            self._stretched(first, last, length)
        return Decision(
            stream=self.stream,
            seq=frame.seq,
            t=frame.t,
            label=smoothed.label,
            raw_label=raw,
            confidence=confidence,
            scores=tuple((c, float(p)) for c, p in zip(classes[: self.top_k], proba[order[: self.top_k]])),
            window=(first, last),
            window_s=length / self._fps,
            span_s=span_s,
            neighbors=tuple(neighbors),
            events=smoothed.events,
            evidence=evidence,
            concentration=concentration,
            still=rejected == "still",
            rejected=rejected,
        )

    def _stretched(self, first: int, last: int, length: int) -> None:
        """Count a decision whose window of ``length`` frames spans seqs ``first`` to ``last``, over STRETCHED times
        its seconds, and say so once a stream: its frames are the last usable ones however many were lost among
        them, so it covers more time than the model's window (every 2nd frame lost at 60 fps: a 3 s window
        spanned 6 s, and HDM05's labels fell from 0.929 right to 0.747), and its motion looks faster."""
        self.counters.stretched_decisions += 1
        if "stretched" not in self._told:
            self._told.add("stretched")
            self._warn("stretched", "stream %s: a decision's window of %.3g s spans %.3g s of seqs (%d to %d): frames "
                       "lost or unusable inside it (health dropped, invalid_reasons), so it covers more time than the "
                       "model's windows and its label is less sure. Health counts such decisions in "
                       "stretched_decisions", self.stream,
                       length / self._fps, (last - first + 1) / self._fps, first, last)

    def _rejection(self, best: str, confidence: float, neighbors: Sequence[Any], window_best: str) -> str | None:
        """Why a decision naming ``best`` with ``confidence`` says no action (see ``Decision.rejected``); the
        veto judges ``window_best``, the windows' own best class, whatever a context made of it."""
        threshold = self.bundle.null_threshold
        if self._is_still():
            return "still"
        if best in self._null_classes:
            return "null-class"
        if threshold is not None and confidence < threshold:
            return "below-threshold"
        if self.neighbor_veto and neighbor_vetoes(window_best, neighbors):
            return "veto"
        return None


def member_mismatch(model: Any, member: Any, model_name: str = "the model") -> str | None:
    """Why ``member`` cannot follow ``model``'s streams in an ensemble, whose decisions average their class
    scores class by class: its classes, in order, or its input layout are not the model's (``model_name``
    says which model, in the reason).  None when it can."""
    names, theirs = [str(c) for c in model.classifier.classes], [str(c) for c in member.classifier.classes]
    if theirs == names and member.input_layout == model.input_layout:
        return None
    return (f"has classes {theirs} and layout {member.input_layout!r}; {model_name} has {names} and "
            f"{model.input_layout!r}")


class Engine:
    """Recognition state of many streams, created on first frame and expired when idle (:meth:`expire`).

    Parameters
    ----------
    bundle : ModelBundle or LiveModel
    idle_s : float
        A stream without frames for this long is dropped (its open segment ends).
    **options
        Passed to every :class:`StreamRecognizer` (``members``: further models of an ensemble).  The
        bundle's own serving settings are not read here: ``bundle, options = served(bundle)``, then
        ``Engine(bundle, **options)``, with :func:`tabow.models.serving.served`, serves it as ``tabow serve``
        does.

    Notes
    -----
    A source that starts over (its seq back to 0 without an end of stream) is told apart from late frames
    differently here and in the server.  :class:`~tabow.engine.server.RecognitionServer` ends a stream whose
    seq goes back more than ``REORDER_FRAMES`` (30) behind its newest, since ZeroMQ delivers one publisher's
    frames in order; an engine fed by hand goes by its streams' ``restart_gap`` alone (1000 seqs by default),
    so a source restarting after fewer than 1000 frames has its new frames counted as out of order and
    dropped until their seq passes the old run's.  ``Engine(bundle, restart_gap=REORDER_FRAMES + 1)`` (from
    :mod:`tabow.streamer.stream_rules`) ends and restarts such a stream as the server does: its end comes
    with the new run's first frame, ``ended`` "restart", counted in ``restarts`` (the server's own check
    counts ``source_restarts``), and the new run is recognised afresh.  The default is left as it is because
    ``restart_gap`` also bounds the frames an end of stream may say were dropped.
    """

    def __init__(self, bundle: Any, idle_s: float = 10.0, **options: Any) -> None:
        self.bundle = bundle
        if not (np.isfinite(idle_s) and idle_s > 0):
            raise ValueError(f"idle_s must be finite and > 0 seconds, got {idle_s}")
        self.idle_s = float(idle_s)
        self._streams: dict[str, StreamRecognizer] = {}
        self._last_seen: dict[str, float] = {}
        self._warned: set = set()  # shared by its streams (StreamRecognizer's ``warned``)
        self._retired = StreamCounters()
        # Streams a reload ended: their clocks' origins and last actions' times.
        self._reloaded: dict[str, tuple[float | None, dict[str, float]]] = {}
        self.ends = 0
        self._set_model(bundle, options)

    def _set_model(self, bundle: Any, options: dict[str, Any]) -> None:
        """Take ``bundle`` and the recognizer ``options`` for every stream created from now on."""
        options = dict(options)
        # The engine gives each stream these itself; given here, every stream's first frame raised.
        taken = sorted({"stream", "warned", "member_paths"} & set(options))
        if taken:
            raise ValueError(f"{', '.join(taken)}: set by the engine for each stream, not an engine option")
        frame_path = options.pop("frame_path", None) or FramePath(bundle.frame_model())
        # Ensemble members (StreamRecognizer's ``members``): their frame paths, like the bundle's, are shared.
        members = tuple(options.pop("members", ()))
        member_paths = [FramePath(m.frame_model()) for m in members]
        # Streams are created on their first frame; a bad option must fail here, not in the running server.
        StreamRecognizer(bundle, frame_path=frame_path, members=members, member_paths=member_paths, **options)
        self.bundle, self.options = bundle, options
        self._frame_path, self._members, self._member_paths = frame_path, members, member_paths

    def replace_model(self, bundle: Any, **options: Any) -> list[Decision]:
        """Serve ``bundle`` with ``options`` (as the constructor's) from the next frame on.

        A stream's windows hold the old codebook's words, so every stream ends (its open segment's end is
        among the returned decisions) and its next frame starts it afresh under the new model; the counters
        run on.  A bundle or option the engine cannot take (``StreamRecognizer`` refuses it, or a trial
        decision on a made-up stream fails: :meth:`warm_up`) raises before anything changes.
        """
        running = self.bundle, self.options, self._frame_path, self._members, self._member_paths
        try:
            self._set_model(bundle, options)
            self.warm_up()
        except Exception:
            self.bundle, self.options, self._frame_path, self._members, self._member_paths = running
            raise
        self._reloaded = {}  # only the streams this reload ends: a stream gone since keeps no entry
        return self.end_all("reload")

    def end_all(self, ended: str = "stop") -> list[Decision]:
        """End every stream, as its end of stream would (one past its last seq), saying it ``ended`` so;
        returns their segment ends."""
        decisions = [self.end(stream, (recognizer._last_seq or 0) + 1, ended)
                     for stream, recognizer in list(self._streams.items())]
        return [d for d in decisions if d is not None]

    @property
    def streams(self) -> dict[str, StreamRecognizer]:
        return self._streams

    def warm_up(self) -> int:
        """Run every compiled kernel once on a made-up stream, so real frames never wait for compilation, and
        make a trial decision with the engine's options, so a model that cannot decide fails here.

        On a fresh install the kernels compile on first use (seconds); after that
        they load from numba's cache.  The made-up stream is served with every option of the engine's but
        its windows and decision schedule (one 1 s window, a decision every frame): a model that
        loads but cannot make one decision with them (10^12 FISTA steps, whose momentum table cannot be
        allocated) raises here instead of in every frame.  Touches no stream state and no counters;
        returns the number of decisions the made-up stream got.
        """
        layout = self.bundle.input_layout
        joints = (1.0 + np.random.default_rng(0).random((get_layout(layout).n_joints, 3))).astype(np.float32)
        recognizer = StreamRecognizer(self.bundle, **{**self.options, "window_lengths_s": (1.0,), "hop": 1},
                                      frame_path=self._frame_path, members=self._members,
                                      member_paths=self._member_paths)
        # At 2 fps the 1 s window is full from the second frame on, so decisions run too.
        return sum(recognizer.process(FrameMessage("warm-up", seq, seq / 2.0, layout, joints, 2.0)) is not None
                   for seq in range(3))

    def process(self, msg: FrameMessage | EndOfStream, now: float | None = None) -> Decision | None:
        """Route one frame or end-of-stream marker; returns the stream's decision, if any."""
        now = time.monotonic() if now is None else now
        if isinstance(msg, EndOfStream):
            return self.end(msg.stream, msg.seq, "eos")
        recognizer = self._streams.get(msg.stream)
        if recognizer is None:
            recognizer = StreamRecognizer(self.bundle, stream=msg.stream, frame_path=self._frame_path,
                                          members=self._members, member_paths=self._member_paths,
                                          warned=self._warned, **self.options)
            # A stream the reload ended goes on under its clock: one performance is not reported twice.
            recognizer.clock_origin, actions = self._reloaded.pop(msg.stream, (None, {}))
            recognizer.last_actions.update(actions)
            self._streams[msg.stream] = recognizer
        self._last_seen[msg.stream] = now
        return recognizer.process(msg)

    def due(self, msg: FrameMessage) -> bool:
        """Whether ``msg`` would make its stream decide, judged from the stream's state before it.

        Advisory (a frame found unusable does not decide after all): the server uses it to
        recognise such frames ahead of the rest of a burst.
        """
        recognizer = self._streams.get(msg.stream)
        return recognizer is not None and recognizer.due(msg.seq)

    def expire(self, now: float | None = None) -> list[Decision]:
        """Drop streams idle for more than ``idle_s``; returns their segment-end decisions."""
        now = time.monotonic() if now is None else now
        idle = [s for s, seen in self._last_seen.items() if now - seen > self.idle_s]
        return [d for d in (self.end_if_idle(s, now) for s in idle) if d is not None]

    def end_if_idle(self, stream: str, now: float | None = None) -> Decision | None:
        """End ``stream`` if it has been idle for more than ``idle_s``; returns its segment-end decision.

        Called with a frame just arrived, this ends a paused stream even when the
        periodic :meth:`expire` has not yet run, so the frame starts a fresh one.
        """
        now = time.monotonic() if now is None else now
        seen = self._last_seen.get(stream)
        if seen is None or now - seen <= self.idle_s:
            return None
        logger.info("stream %s idle for more than %.3g s: expired", stream, self.idle_s)
        last_seq = self._streams[stream]._last_seq or 0
        return self.end(stream, last_seq + 1, "idle")

    def counters(self) -> dict[str, Any]:
        """Totals over live and retired streams, plus ``streams`` (live) and ``ends``."""
        total = StreamCounters()
        total.add(self._retired)
        for recognizer in self._streams.values():
            total.add(recognizer.counters)
        out = total.as_dict()
        out["streams"] = len(self._streams)
        out["ends"] = self.ends
        return out

    def end(self, stream: str, seq: int, ended: str) -> Decision | None:
        """End ``stream`` at ``seq`` (one past its last frame), saying how it ``ended`` (one of the protocol's
        ``STREAM_END_REASONS``); returns its open segment's end, if any.  A stream not live: None."""
        if ended not in STREAM_END_REASONS:
            raise ValueError(f"ended must be one of {STREAM_END_REASONS}, got {ended!r}")
        recognizer = self._streams.pop(stream, None)
        self._last_seen.pop(stream, None)
        if recognizer is None:
            return None
        self.ends += 1
        decision = recognizer.finish(seq, ended)  # first: an end action it reports is the last action
        if ended == "reload":
            self._reloaded[stream] = (recognizer.clock_origin, dict(recognizer.last_actions))
        self._retired.add(recognizer.counters)  # after the end, which counts the frames it says were lost
        return decision
