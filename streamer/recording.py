"""Recordings: frames captured off the wire, stored as ``.npz`` (no pickle), replayable byte for byte.

A recording keeps, per stream, every frame's seq, t, fps, joints and conf
(exactly as float32/float64 values, NaN bit patterns included) plus the
arrival order of all messages across streams.  Because the encoder is
canonical, re-encoding a recorded message yields the bytes that were
received, so ``tabow replay recording.npz`` is indistinguishable on the
wire from the original publisher (for messages a tabow encoder produced;
unknown extra fields of foreign publishers are not kept).
"""

from __future__ import annotations

import collections
import functools
import heapq
import itertools
import logging
import tempfile
import threading
import time
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import zmq

from .clip import Clip
from .errors import FormatError
from .layouts import get_layout
from .npz import open_npz, write_npz
from .outputs import check_output_file
from .protocol import (MAX_COORD_M, MAX_FPS, EndOfStream, FrameMessage, ProtocolError, check_stream_name,
                       encode)
from .sources import FrameSource, SourceItem, ZmqFrameSource, check_speed
from .stream_rules import RATE_CHANGE, RATE_SETTLE, REORDER_FRAMES, clock_scale

log = logging.getLogger(__name__)

FORMAT = "tabow-recording-1"
# A recorded stream starts a new clip about where a server starts a new stream (stream_rules: a restarted
# source, a rate that changed and held), and where frames are missing over more than this pause (the
# server's default idle time), which are not filled in.
RESTART_PAUSE_S = 10.0


@dataclass
class RecordedStream:
    """All frames of one stream in arrival order.

    Attributes
    ----------
    stream, layout : str
    seq : ndarray (N,) int64
    t : ndarray (N,) float64
        Capture times, seconds (or the units of a source whose clock is not: :meth:`clock_scale`).
    fps : ndarray (N,) float64
    joints : ndarray (N, J, 3) float32
    conf : ndarray (N, J) float32
        Meaningful where ``has_conf``.
    has_conf : ndarray (N,) bool
    eos_seq : int or None
        Seq of the end-of-stream marker, None if none arrived.
    """

    stream: str
    layout: str
    seq: np.ndarray
    t: np.ndarray
    fps: np.ndarray
    joints: np.ndarray
    conf: np.ndarray
    has_conf: np.ndarray
    eos_seq: int | None = None

    @property
    def n_frames(self) -> int:
        return len(self.seq)

    def clock_scale(self) -> float:
        """Units of ``t`` per second: 1, or what a source whose clock is not in seconds (milliseconds, ticks)
        sends per second, told as the engine tells it, by ``t`` running over 20 times faster than ``seq``."""
        return clock_scale(self.t, self.seq, self.fps) if self.n_frames > 1 else 1.0

    def seconds(self) -> np.ndarray:
        """Capture times in seconds, (N,) float64: ``t`` over :meth:`clock_scale`."""
        return self.t / self.clock_scale()

    def message(self, i: int) -> FrameMessage:
        """Frame ``i`` as the message it was received as."""
        return FrameMessage(self.stream, int(self.seq[i]), float(self.t[i]), self.layout, self.joints[i],
                            float(self.fps[i]), self.conf[i] if self.has_conf[i] else None)

    def to_clips(self) -> list[Clip]:
        """The stream as Clips on their seq grids: missing (dropped) seqs become invalid all-NaN frames.

        A source that started over under the stream's name starts a new clip, so its runs are not spliced
        and a renumbering is not filled in frame by frame: its seq back by more than 30 (as the server tells
        a restart from late frames, which a restart within 30 seqs of the old run passes for), or over a
        second ahead while its clock ``t`` moved less than half that time (the server waits for its longest
        window's worth, which a recording does not know), or a pause in ``t`` over 10 s (the server's
        default idle time).  A frame rate that changed and held starts a new clip too, at its own rate.
        """
        if self.n_frames == 0:
            raise ValueError(f"stream {self.stream} has no frames")
        return [self._grid_clip(run) for run in self.runs()]

    def runs(self, restarts: list[int] | None = None, rate_changes: list[int] | None = None) -> list[np.ndarray]:
        """The frames (indices in arrival order) of each run of the source, split where it started over (see
        :meth:`to_clips`) and where its frame rate changed (a clip has one rate); ``restarts`` and
        ``rate_changes``, when given, are :meth:`restarts`' and :meth:`rate_changes`' (each a pass over
        every frame), which a caller that reports them has worked out already."""
        restarts = self.restarts() if restarts is None else restarts
        rate_changes = self.rate_changes() if rate_changes is None else rate_changes
        return np.split(np.arange(self.n_frames), sorted(set(restarts) | set(rate_changes)))

    def rate_changes(self) -> list[int]:
        """Indices of the frames where the stated rate changed and held, as a live stream's windows follow it:
        by over 10 % for 10 frames in a row (a rate worked out from arrival times jitters without moving)."""
        changes, rate, moved = [], float(self.fps[0]), 0
        for i in range(1, self.n_frames):
            moved = moved + 1 if abs(self.fps[i] - rate) > RATE_CHANGE * rate else 0
            if moved == RATE_SETTLE:
                changes.append(i - RATE_SETTLE + 1)
                rate, moved = float(np.median(self.fps[i - RATE_SETTLE + 1:i + 1])), 0
        return changes

    def restarts(self) -> list[int]:
        """Indices (arrival order) of the frames where the source started over."""
        times = self.seconds()
        starts, top, top_t = [], int(self.seq[0]), float(times[0])
        for i in range(1, self.n_frames):
            seq, t = int(self.seq[i]), float(times[i])
            jump, elapsed, fps = seq - top, t - top_t, float(self.fps[i])
            # A gap of over a second whose clock moved less than half its frames' time is a renumbering.
            restarted = jump < -REORDER_FRAMES or (jump > 0 and elapsed > RESTART_PAUSE_S) or (
                jump > max(1.0, fps) and elapsed < 0.5 * jump / fps)
            if restarted:
                starts.append(i)
            if restarted or jump > 0:
                top, top_t = seq, t
        return starts

    def _grid_clip(self, frames: np.ndarray) -> Clip:
        seqs, first = np.unique(self.seq[frames], return_index=True)
        positions = np.full((int(seqs[-1] - seqs[0]) + 1, self.joints.shape[1], 3), np.nan, np.float32)
        positions[seqs - seqs[0]] = self.joints[frames[first]]
        valid = ~np.isnan(positions).all(axis=(1, 2))
        return Clip(positions, float(np.median(self.fps[frames])), self.layout, source=self.stream, valid=valid)


@dataclass
class Recording:
    """Streams plus the cross-stream arrival order.

    ``order`` is (M, 2) int64: (stream index, frame index) per message; a frame
    index equal to the stream's ``n_frames`` is its end-of-stream marker.
    """

    streams: list[RecordedStream]
    order: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    # Why the recorder stopped (``record``'s), for the person who ran it; not written to the file.
    stopped_by: str = ""
    # Whether, at the end, the CURVE server a connecting recorder reached refused its key (``record``'s).
    key_refused: bool = False

    def messages(self) -> Iterator[SourceItem]:
        for s, i in self.order:
            yield self.message(int(s), int(i))

    def message(self, s: int, i: int) -> SourceItem:
        """Row ``(s, i)`` of ``order``: frame ``i`` of stream ``s``, or its end-of-stream when ``i`` is its
        frame count."""
        stream = self.streams[s]
        return EndOfStream(stream.stream, stream.eos_seq) if i == stream.n_frames else stream.message(i)


class _Builder:
    """Accumulates received messages per stream.

    A stream name whose frames come back after its end of stream, or in another layout, opens a new stream
    under the same name (a person back in view, a source restarted with another network): the recording
    keeps every frame.
    """

    def __init__(self) -> None:
        self.index: dict[str, int] = {}  # each name's latest stream
        self.names: list[str] = []
        self.layouts: list[str] = []
        self.frames: list[list[FrameMessage]] = []
        self.eos: list[int | None] = []
        self.order: list[tuple[int, int]] = []

    def add(self, msg: SourceItem) -> None:
        s = self.index.get(msg.stream)
        if s is None and isinstance(msg, EndOfStream):
            return
        if isinstance(msg, EndOfStream):
            if self.eos[s] is None:
                self.eos[s] = msg.seq
                self.order.append((s, -1))
            return
        if s is None or msg.layout != self.layouts[s] or self.eos[s] is not None:
            if s is not None:
                log.info("stream %s: frame %d opens a new stream of that name (%s)", msg.stream, msg.seq,
                         "after its end" if self.eos[s] is not None else f"layout {msg.layout}")
            s = self.index[msg.stream] = len(self.layouts)
            self.names.append(msg.stream)
            self.layouts.append(msg.layout)
            self.frames.append([])
            self.eos.append(None)
        self.order.append((s, len(self.frames[s])))
        self.frames[s].append(msg)

    def build(self) -> Recording:
        streams = [_stack(name, self.layouts[s], self.frames[s], self.eos[s]) for s, name in enumerate(self.names)]
        order = np.asarray(self.order, np.int64).reshape(-1, 2)
        eos_rows = order[:, 1] < 0
        order[eos_rows, 1] = [streams[s].n_frames for s in order[eos_rows, 0]]
        return Recording(streams, order)

    @property
    def n_frames(self) -> int:
        return sum(map(len, self.frames))

    def done(self) -> bool:
        return bool(self.eos) and all(e is not None for e in self.eos)


def _stack(name: str, layout: str, frames: list[FrameMessage], eos: int | None) -> RecordedStream:
    n_joints = get_layout(layout).n_joints
    has_conf = np.asarray([f.conf is not None for f in frames], bool)
    conf = np.zeros((len(frames), n_joints), np.float32)
    for i in np.flatnonzero(has_conf):
        conf[i] = frames[i].conf
    return RecordedStream(
        stream=name,
        layout=layout,
        seq=np.asarray([f.seq for f in frames], np.int64),
        t=np.asarray([f.t for f in frames], np.float64),
        fps=np.asarray([f.fps for f in frames], np.float64),
        joints=np.asarray([f.joints for f in frames], np.float32).reshape(-1, n_joints, 3),
        conf=conf,
        has_conf=has_conf,
        eos_seq=eos,
    )


def record(endpoint: str, out_path: str | Path, *, duration_s: float | None = None,
           max_frames: int | None = None, bind: bool = True, stop_on_eos: bool = True,
           idle_timeout_s: float = 5.0, rcvhwm: int = 100_000,
           ready: Callable[[str], None] | None = None, context: zmq.Context | None = None,
           secure: Callable[[zmq.Socket], None] | None = None, stop: threading.Event | None = None,
           before_write: Callable[[Recording], None] | None = None) -> Recording:
    """Subscribe to frames and write a recording of what came.

    It waits for the first message as long as ``duration_s`` allows (a camera may take seconds to start),
    and stops on whichever comes first: ``duration_s``, ``max_frames``, every stream's end, ``idle_timeout_s``
    without a message after the first, or ``stop``.  Nothing is written when no frame came.

    Parameters
    ----------
    endpoint : str
        Where publishers send frames; bound by default (the recorder stands in
        for a server, sources connect to it).
    out_path : path
        ``.npz`` file to write.
    duration_s, max_frames : optional
        Stop after this long / this many frames.
    bind : bool
        Bind rather than connect ``endpoint``.
    stop_on_eos : bool
        Stop once every stream seen has sent its end-of-stream and no other has started for
        :data:`EOS_GRACE_S`.
    idle_timeout_s : float
        Stop after this long without any message, once one has come.
    rcvhwm : int
        Receive high-water mark.
    ready : callable, optional
        Called with the resolved endpoint once the socket is up (useful with
        ``tcp://127.0.0.1:*``, which binds a free port).
    context, secure : optional
        The ZeroMQ context (default: the process-wide one) and what secures the
        socket before it binds or connects (:class:`ZmqFrameSource`).
    stop : threading.Event, optional
        Set (from a signal handler or another thread) to stop and write what came so far; it is looked at
        every :data:`STOP_POLL_MS` milliseconds.
    before_write : callable, optional
        Called with the recording just before it is written: hours of frames take seconds to write, which
        ``tabow record`` says.

    Returns
    -------
    Recording
        What was written (no stream when nothing was).

    Raises
    ------
    ValueError
        ``out_path`` does not end in ``.npz`` (numpy would write it under another name), before anything
        is received.
    OSError
        ``out_path``'s folder is missing or not writable, before anything is received: a recording that
        cannot be written is not made.
    """
    check_output_file(out_path, ".npz")
    builder = _Builder()
    with ZmqFrameSource(endpoint, bind=bind, rcvhwm=rcvhwm, context=context, secure=secure) as source:
        if ready is not None:
            ready(source.endpoint)
        stopped_by = _receive_into(builder, source, duration_s, max_frames, stop_on_eos, idle_timeout_s, stop)
        if source.counters["rejected"]:
            log.warning("recording %s: %d undecodable messages skipped: %s", out_path,
                        source.counters["rejected"], dict(source.counters))
        key_refused = source.key_refused
    recording = replace(builder.build(), stopped_by=stopped_by, key_refused=key_refused)
    if recording.streams:
        if before_write is not None:
            before_write(recording)
        _save_or_rescue(out_path, recording)
    return recording


def _save_or_rescue(out_path: str | Path, recording: Recording) -> None:
    """Write ``recording``; when that fails (a full disk, a folder removed meanwhile), write it into a new
    folder of the temporary directory instead, so a session held in memory for hours is not lost, and raise
    the failure naming where it went."""
    try:
        save_recording(out_path, recording)
    except OSError as exc:
        try:
            rescued = Path(tempfile.mkdtemp(prefix="tabow-record-")) / Path(out_path).name
            save_recording(rescued, recording)
        except OSError as again:
            raise OSError(exc.errno, f"{exc.strerror or exc}; nor could it be kept in the temporary "
                                     f"directory: {again.strerror or again}") from exc
        log.error("recording kept at %s instead of %s", rescued, out_path)
        raise OSError(exc.errno, f"{exc.strerror or exc}; what came is kept at {rescued} instead") from exc


STOP_POLL_MS = 200
# Once every stream seen has ended, how long the recorder waits for another to start before it stops:
# sources launched together start a moment apart, and the first one's end had stopped it before the next.
EOS_GRACE_S = 1.0
# How long a stop (or the end of --duration) may spend reading the frames already queued on the socket: an
# unpaced replay fills the queue (rcvhwm, 100,000 frames), which takes about 6 s to read at the 17,000 a
# second of a loaded 2-core machine.
DRAIN_S = 10.0


def _receive_into(builder: _Builder, source: ZmqFrameSource, duration_s: float | None, max_frames: int | None,
                  stop_on_eos: bool, idle_timeout_s: float, stop: threading.Event | None) -> str:
    """:func:`record`'s loop: polls in slices of at most :data:`STOP_POLL_MS`, so that ``stop`` is seen.
    Returns why it stopped."""
    now = time.monotonic()
    deadline = np.inf if duration_s is None else now + duration_s
    idle_deadline = np.inf  # from the first message on
    ended_deadline = np.inf  # from when every stream seen has ended, while none starts again
    while not (stop is not None and stop.is_set()):
        now = time.monotonic()
        if now >= min(deadline, idle_deadline, ended_deadline):
            if now >= ended_deadline:
                return "every stream ended"
            if now >= deadline:
                return f"the {duration_s:g} s duration passed" + _drain(builder, source, max_frames)
            return f"nothing came for {idle_timeout_s:g} s"
        wait_ms = min(STOP_POLL_MS, (min(deadline, idle_deadline, ended_deadline) - now) * 1000)
        msg = source.receive(max(0, int(wait_ms)))
        if msg is None:
            continue
        idle_deadline = time.monotonic() + idle_timeout_s
        if isinstance(msg, (FrameMessage, EndOfStream)):
            builder.add(msg)
        if max_frames is not None and builder.n_frames >= max_frames:
            return f"{max_frames} frames came"
        ended_deadline = time.monotonic() + EOS_GRACE_S if stop_on_eos and builder.done() else np.inf
    return "asked to stop" + _drain(builder, source, max_frames)


def _drain(builder: _Builder, source: ZmqFrameSource, max_frames: int | None) -> str:
    """Take the messages already queued on the socket, for up to :data:`DRAIN_S`: they came before the stop,
    and a Ctrl-C had left them out (50,000 of an unpaced replay's).  Returns what to add to why the recorder
    stopped: that some were left, when reading had not emptied the socket by then."""
    deadline = time.monotonic() + DRAIN_S
    while max_frames is None or builder.n_frames < max_frames:
        msg = source.receive(0)
        if msg is None:
            break
        if isinstance(msg, (FrameMessage, EndOfStream)):
            builder.add(msg)
        if time.monotonic() >= deadline:
            return f"; after {DRAIN_S:g} s of reading the frames that had come, those still queued were left"
    return ""


def save_recording(path: str | Path, recording: Recording) -> None:
    """Write ``recording`` as ``.npz``."""
    arrays: dict[str, np.ndarray] = {
        "format": np.str_(FORMAT),
        "streams": np.asarray([s.stream for s in recording.streams], dtype=str),
        "order": recording.order,
    }
    for k, s in enumerate(recording.streams):
        arrays.update({
            f"{k}.layout": np.str_(s.layout), f"{k}.seq": s.seq, f"{k}.t": s.t, f"{k}.fps": s.fps,
            f"{k}.joints": s.joints, f"{k}.conf": s.conf, f"{k}.has_conf": s.has_conf,
            f"{k}.eos_seq": np.int64(-1 if s.eos_seq is None else s.eos_seq),
        })
    write_npz(path, arrays)


def read_recording(path: str | Path) -> Recording:
    """Read a recording; raises :class:`FormatError` naming the file and the defect."""
    path = Path(path)
    try:
        with open_npz(path) as data:
            if "format" not in data.files or str(data["format"]) != FORMAT:
                raise FormatError(f"not a {FORMAT} file (no or wrong 'format' entry)", path)
            names = _typed(data, "streams", "U", 1, path).tolist()
            unknown = sorted(set(data.files) - {"format", "streams", "order"}
                             - {f"{k}.{key}" for k in range(len(names)) for key in _STREAM_KEYS})
            if unknown:
                raise FormatError(f"recording has unknown entries {unknown[:5]}", path)
            streams = [_read_stream(data, k, name, path) for k, name in enumerate(names)]
            order = _typed(data, "order", "iu", 2, path).astype(np.int64)
            if order.shape[1:] != (2,):
                raise FormatError(f"order has shape {order.shape}, expected (M, 2)", path)
    except FormatError:
        raise
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise FormatError(f"not a readable recording ({exc})", path) from exc
    _check_order(order, streams, path)
    return Recording(streams, order)


# Each stream's entries (``<k>.<key>``), their dtype kinds and dimensions.
_STREAM_KEYS = {"layout": ("U", 0), "seq": ("iu", 1), "t": ("f", 1), "fps": ("f", 1), "joints": ("f", 3),
                "conf": ("f", 2), "has_conf": ("b", 1), "eos_seq": ("iu", 0)}


def _typed(data: np.lib.npyio.NpzFile, key: str, kinds: str, ndim: int, path: Path) -> np.ndarray:
    """Entry ``key``, refused (naming it) unless of one of the dtype ``kinds`` with ``ndim`` dimensions."""
    value = data[key]
    if value.dtype.kind not in kinds or value.ndim != ndim:
        raise FormatError(f"entry {key} is a {value.ndim}-d {value.dtype} array; expected {ndim}-d of dtype kind "
                          f"{' or '.join(kinds)}", path)
    return value


def _read_stream(data: np.lib.npyio.NpzFile, k: int, name: str, path: Path) -> RecordedStream:
    try:
        check_stream_name(name)
    except ProtocolError as exc:
        raise FormatError(f"stream {k}: {exc.detail}", path) from None
    a = {key: _typed(data, f"{k}.{key}", kinds, ndim, path) for key, (kinds, ndim) in _STREAM_KEYS.items()}
    layout = str(a["layout"])
    try:
        n_joints = get_layout(layout).n_joints
    except KeyError as exc:
        raise FormatError(f"stream {name}: {exc.args[0]}", path) from None
    eos = int(a["eos_seq"])
    stream = RecordedStream(
        name, layout, a["seq"].astype(np.int64), a["t"].astype(np.float64), a["fps"].astype(np.float64),
        a["joints"].astype(np.float32), a["conf"].astype(np.float32), a["has_conf"], None if eos < 0 else eos,
    )
    n = stream.n_frames
    shapes = {"t": stream.t.shape == (n,), "fps": stream.fps.shape == (n,), "has_conf": stream.has_conf.shape == (n,),
              "joints": stream.joints.shape == (n, n_joints, 3), "conf": stream.conf.shape == (n, n_joints)}
    bad = [key for key, ok in shapes.items() if not ok]
    if bad or stream.seq.ndim != 1:
        raise FormatError(f"stream {name}: arrays {bad or ['seq']} do not match {n} frames of {layout}", path)
    _check_values(stream, path)
    return stream


def _check_values(stream: RecordedStream, path: Path) -> None:
    """Refuse a stream holding a frame the wire protocol would reject (``tabow record`` keeps only frames it
    accepted, so such a file was altered or damaged), naming the frame."""
    with np.errstate(invalid="ignore"):
        magnitude = np.abs(stream.joints).max(axis=(1, 2), initial=0.0, where=~np.isnan(stream.joints))
        conf_ok = (~stream.has_conf[:, None] | ((stream.conf >= 0) & (stream.conf <= 1))).all(axis=1)
    checks = {
        "a negative seq": stream.seq < 0,
        "a time that is negative or not finite": ~(np.isfinite(stream.t) & (stream.t >= 0)),
        f"a frame rate outside (0, {MAX_FPS:g}]": ~((stream.fps > 0) & (stream.fps <= MAX_FPS)),
        f"a coordinate that is infinite or beyond {MAX_COORD_M:g} m": ~(magnitude <= MAX_COORD_M),
        "a confidence outside [0, 1]": ~conf_ok,
    }
    for what, wrong in checks.items():
        if wrong.any():
            frame = int(np.flatnonzero(wrong)[0])
            raise FormatError(f"stream {stream.stream}: frame {frame} (seq {stream.seq[frame]}) has {what}, which "
                              "the protocol refuses", path)


def _check_order(order: np.ndarray, streams: list[RecordedStream], path: Path) -> None:
    if len(order) and not (0 <= order[:, 0].min() and order[:, 0].max() < len(streams)):
        raise FormatError("order names a stream that is not in the file", path)
    limits = np.asarray([s.n_frames + (s.eos_seq is not None) for s in streams], np.int64)
    if len(order) and ((order[:, 1] < 0) | (order[:, 1] >= limits[order[:, 0]])).any():
        raise FormatError("order names a frame that is not in the file", path)


def load_recording(path: str | Path) -> list[RecordedStream]:
    """The streams of a recording file."""
    return read_recording(path).streams


def recording_clips(path: str | Path) -> list[Clip]:
    """Each stream of a recording file that has frames, as unlabelled clips on its seq grid (one per run of
    its source, :meth:`RecordedStream.to_clips`), their ``source`` ``<path>#<stream>``."""
    return [replace(clip, source=f"{path}#{s.stream}") for s in load_recording(path) if s.n_frames
            for clip in s.to_clips()]


class RecordingSource(FrameSource):
    """Re-publishes a recording's messages, each recorded stream's in its arrival order, paced by capture time.

    Each recorded stream keeps its own clock's intervals and begins where the playback stands when its
    first frame comes in the arrival order, and so does each run of a source that started over within it
    with its clock set back: streams from sources whose clocks disagree (two cameras, a source started again
    under the same name) play at their own rates, neither bursting nor stalling.  Paced (``speed`` > 0), the
    streams' messages go out in the order of their paced times, so a stream captured faster than real time
    (sent with ``tabow replay --speed 0``) holds none of those playing beside it up (one that starts after
    it starts where the playback then stands); unpaced, in the recording's arrival order.

    Parameters
    ----------
    path : path
        A recording written by :func:`record`.
    speed : float
        1 real time, N faster, 0 as fast as possible.
    loop : bool
        Play it again at the end, until stopped.  The first lap is the recording byte for byte; each
        further lap's frames carry on every stream's seq from where the lap before left it and its times from
        one frame interval after the lap's last frame, as a looped clip does, and no end-of-stream is sent.
    """

    def __init__(self, path: str | Path, speed: float = 1.0, loop: bool = False):
        self.path = path
        self.recording = read_recording(path)
        self.speed = check_speed(speed)
        self.loop = loop

    def __iter__(self) -> Iterator[SourceItem]:
        for lap, rows in self._laps():
            for s, i in rows:
                yield self._message(lap, int(s), int(i))

    def encoded(self) -> Iterator[tuple[float | None, bytes]]:
        """As :meth:`FrameSource.encoded`, the time each frame is paced by on one playback clock: its capture
        time in seconds moved by its recorded stream's offset, set when that stream's first frame comes (and
        again where its source started over); in paced order when ``speed`` > 0 (see the class).  A lap after
        the first is paced as the first, one frame interval after the lap before ends."""
        self._warn_of_clocks()
        paced = frame = order = None
        for lap, rows in self._laps():
            if paced is None:  # the first lap's pacing serves them all
                paced, frame = self._pacing(rows)
                order = range(len(rows)) if self.speed == 0 else _paced_order(rows[:, 0], paced)
                shift = float(np.ptp(paced[frame])) + self._frame_interval if frame.any() else 0.0
            for k in order:
                s, i = int(rows[k, 0]), int(rows[k, 1])
                yield (float(paced[k]) + lap * shift if frame[k] else None), encode(self._message(lap, s, i))

    def _pacing(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each row's paced time, shape (M,), and whether it is a frame (an end of stream is paced with its
        stream's last frame).  A stream's offset is set at its first frame and again where its source
        started over: a pause over 10 s, told as a restart, so replays without its gap (the server ends the
        segment at the jump instead of on idle), since a clock set to a new origin ahead would stall the
        replay for the whole jump and a recording keeps no arrival times to tell the two apart."""
        streams = self.recording.streams
        restarts = [frozenset(stream.restarts()) if stream.n_frames else frozenset() for stream in streams]
        offsets: dict[int, float] = {}  # per recorded stream, from its capture clock to the playback's
        last: dict[int, float] = {}  # per recorded stream, its last frame's paced time
        now: float | None = None
        paced, frame = np.empty(len(rows)), np.zeros(len(rows), bool)
        for k, (s, i) in enumerate(rows.tolist()):
            if i == streams[s].n_frames:
                paced[k] = last.get(s, now or 0.0)
                continue
            t = float(streams[s].t[i]) / self._scales[s]
            if i == 0 or i in restarts[s]:
                offsets[s] = (t if now is None else now) - t
            paced[k] = last[s] = t + offsets[s]
            frame[k] = True
            now = paced[k] if now is None else max(now, paced[k])
        return paced, frame

    @functools.cached_property
    def _scales(self) -> list[float]:
        """Each recorded stream's clock units per second (worked out once: a median over all its frames)."""
        return [s.clock_scale() for s in self.recording.streams]

    def _warn_of_clocks(self) -> None:
        for s, scale in zip(self.recording.streams, self._scales):
            if scale != 1.0:
                log.warning("%s: stream %s's clock t runs %.3g times faster than its seq at its frame rate (not "
                            "in seconds: milliseconds?); it is paced as %.3g units a second", self.path,
                            s.stream, scale, scale)

    def _laps(self) -> Iterator[tuple[int, np.ndarray]]:
        """Each lap's (recorded stream, frame) rows in arrival order: the recording's, or, looping, the same
        without the ends of stream, lap after lap."""
        order = self.recording.order
        if not self.loop:
            yield 0, order
            return
        if not any(s.n_frames for s in self.recording.streams):
            return
        frames = order[[i < self.recording.streams[s].n_frames for s, i in order.tolist()]]
        for lap in itertools.count():
            yield lap, frames

    @functools.cached_property
    def _frame_interval(self) -> float:
        """Seconds between frames at the recording's median frame rate (0 without frames)."""
        streams = [s for s in self.recording.streams if s.n_frames]
        return 1.0 / float(np.median(np.concatenate([s.fps for s in streams]))) if streams else 0.0

    @functools.cached_property
    def _lap_seconds(self) -> float:
        """Seconds a lap moves every frame's time by: the recording's span and one frame interval."""
        streams = [s for s in self.recording.streams if s.n_frames]
        if not streams:
            return 0.0
        return max(s.seconds()[-1] for s in streams) - min(s.seconds()[0] for s in streams) + self._frame_interval

    @functools.cached_property
    def _seq_spans(self) -> dict[str, int]:
        """Per name, over every recorded stream of it (a person back in view), the seqs a lap moves its
        frames' seq by, so laps never overlap."""
        lows, highs = {}, {}
        for s in (s for s in self.recording.streams if s.n_frames):
            lows[s.stream] = min(lows.get(s.stream, s.seq.min()), s.seq.min())
            highs[s.stream] = max(highs.get(s.stream, s.seq.max()), s.seq.max())
        return {name: int(highs[name]) - int(lows[name]) + 1 for name in lows}

    def _message(self, lap: int, s: int, i: int) -> SourceItem:
        """Row ``(s, i)`` of the recording as lap ``lap`` sends it."""
        msg = self.recording.message(s, i)
        if lap == 0:
            return msg
        scale = self._scales[s]
        return replace(msg, seq=msg.seq + lap * self._seq_spans[msg.stream], t=msg.t + lap * self._lap_seconds * scale)


def _paced_order(streams: np.ndarray, paced: np.ndarray) -> list[int]:
    """Rows in the order of their paced times, each stream's rows kept in their own order (a stream's late or
    repeated frames go out where it sent them): a merge of the streams by the paced time of each one's next
    row, ties to the row that arrived first."""
    queues: dict[int, collections.deque] = {}
    for k, s in enumerate(streams.tolist()):
        queues.setdefault(s, collections.deque()).append(k)
    heap = [(paced[q[0]], q[0], s) for s, q in queues.items()]
    heapq.heapify(heap)
    order = []
    while heap:
        _, k, s = heapq.heappop(heap)
        order.append(k)
        queue = queues[s]
        queue.popleft()
        if queue:
            heapq.heappush(heap, (paced[queue[0]], queue[0], s))
    return order
