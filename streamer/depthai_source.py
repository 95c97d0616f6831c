"""DepthAI (OAK) body-pose source, depthai 3.x.

With a camera: Camera (CAM_A colour) + StereoDepth (CAM_B/CAM_C) ->
SpatialDetectionNetwork running a keypoint (pose) model -> host queue of
``dai.SpatialImgDetections``.  Each detection is one person; its
``SpatialKeypoint`` s carry 3-D camera coordinates from stereo depth.

Axis convention.  DepthAI reports spatial coordinates in millimetres in a
left-handed camera frame: X to the right of the image, Y up, Z forward
(away from the camera).  Frames leave this module in metres in the
right-handed, y-up *Kinect camera-space* convention the datasets use:
``x = -X / 1000`` (towards the camera's left), ``y = Y / 1000`` (up),
``z = Z / 1000`` (away from the camera).  Negating X makes a person's left
side come out as in Kinect recordings, so left/right actions keep their
meaning.

The network does not track identities: it reports each frame's people in no
fixed order.  :class:`DepthAISource` follows each person by their torso
(:mod:`~tabow.streamer.person_tracks`), so person streams are
``<camera>/<track>``, one track per person for as long as they stay in view;
a person unseen for a second ends their stream (an end-of-stream) and is a
new track when seen again.  A frame's seq counts the network's outputs (one
per camera frame it processed, those the host's queue dropped included), so a
stream's seq gaps are the network's frames in which its person was not seen,
or which were lost, at the rate the frames state.  A keypoint whose confidence is below
``min_confidence`` or whose depth is zero (no stereo match) becomes NaN, the
protocol's lost-joint marker.
"""

from __future__ import annotations

import datetime
import logging
from collections import Counter, deque
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import numpy as np

from .errors import FormatError
from .layouts import get_layout
from .person_tracks import PersonTracker, person_centre, torso_joints
from .protocol import MAX_COORD_M, EndOfStream, FrameMessage
from .sources import FrameSource, SourceItem

log = logging.getLogger(__name__)

MODELS = ("coco-17", "blazepose-33")
# HubAI keypoint models known to emit the layout's joints in its order.
DEFAULT_MODEL_IDS = {"coco-17": "luxonis/yolov8-nano-pose-estimation:coco-512x288"}
# depthai's camera frame is left-handed; the protocol's x points the other way.
_AXES = np.asarray([-1.0, 1.0, 1.0], np.float32)
# Metres per unit of a message's LengthUnit, by its name (millimetres unless the depth node says otherwise).
_UNIT_METRES = {"MILLIMETER": 1e-3, "CENTIMETER": 1e-2, "METER": 1.0, "INCH": 0.0254, "FOOT": 0.3048}
# Keypoints the network is less sure of are sent as lost joints (NaN).
DEFAULT_MIN_CONFIDENCE = 0.3


# Messages in a row whose keypoints are not the layout's before reading stops: the network is another one.
MISMATCHES_TO_STOP = 3


class NoDeviceError(RuntimeError):
    """No DepthAI device is reachable."""


def _dai() -> Any:
    # Imported lazily: depthai loads a large native library and probes USB at import.
    import depthai

    return depthai


def find_device(device_id: str | None = None) -> Any:
    """The ``dai.DeviceInfo`` of the device ``device_id`` names (its id, or name: an IP address), else of the
    first available one; raises :class:`NoDeviceError` if there is none, or none of that id."""
    dai = _dai()
    devices = dai.Device.getAllAvailableDevices()
    if not devices:
        raise NoDeviceError(
            "no DepthAI device found: no OAK camera on USB or the network "
            "(check the cable, USB permissions/udev rules, or container device access)"
        )
    if device_id is None:
        return devices[0]
    for info in devices:
        if device_id in (info.getDeviceId(), info.name):
            return info
    raise NoDeviceError(f"no DepthAI device {device_id!r}; the devices found: "
                        + ", ".join(f"{d.getDeviceId()} ({d.name})" for d in devices))


def keypoints_to_frame(detections: Any, layout: str, stream_prefix: str, seq: int, t: float,
                       fps: float = 30.0, min_confidence: float = DEFAULT_MIN_CONFIDENCE) -> list[FrameMessage]:
    """Convert one ``dai.SpatialImgDetections`` into one frame per detected person.

    Parameters
    ----------
    detections : dai.SpatialImgDetections
        A real depthai message; each detection's keypoints must number the layout's J.
    layout : str
        ``"coco-17"`` or ``"blazepose-33"``.
    stream_prefix : str
        Camera name; person ``p`` becomes stream ``<stream_prefix>/<p>``.
    seq, t : int, float
        Sequence number (the network's output count) and capture time (seconds) of the camera frame.
    fps : float
        Nominal frame rate.
    min_confidence : float
        Keypoints below this confidence become NaN.

    Returns
    -------
    list of FrameMessage
        Joints (J, 3) float32 metres (see the module's axis convention) and
        conf (J,) float32 in [0, 1].

    A detection without keypoints (a box alone) gives no frame; a keypoint whose depth is not positive, whose
    coordinates or confidence are not finite, or which lies over 100 m away, is lost (NaN).

    Raises
    ------
    FormatError
        If a detection's keypoint count does not match the layout (the network gives another), or the
        message's length unit is one it cannot convert.
    """
    n_joints = get_layout(layout).n_joints
    axes = _AXES * _metres_per_unit(detections, f"{stream_prefix} seq {seq}")
    frames = []
    for person, detection in enumerate(detections.detections):
        keypoints = detection.getKeypoints()
        if not keypoints:
            continue
        if len(keypoints) != n_joints:
            raise LayoutMismatch(len(keypoints), layout, f"{stream_prefix} seq {seq}", person)
        raw = np.asarray(
            [(k.spatialCoordinates.x, k.spatialCoordinates.y, k.spatialCoordinates.z, k.confidence)
             for k in keypoints],
            np.float32,
        )
        # depthai leaves an unscored keypoint at -1: fall back on the person's score.
        scored = np.where(raw[:, 3] < 0, detection.confidence, raw[:, 3])
        conf = np.nan_to_num(scored, nan=0.0).clip(0, 1).astype(np.float32)
        joints = raw[:, :3] * axes
        lost = ((conf < min_confidence) | ~(raw[:, 2] > 0) | ~np.isfinite(joints).all(axis=1)
                | (np.abs(joints) > MAX_COORD_M).any(axis=1))
        joints[lost] = np.nan
        frames.append(FrameMessage(f"{stream_prefix}/{person}", seq, t, layout, joints, fps, conf))
    return frames


class LayoutMismatch(FormatError):
    """A detection's keypoints are not the layout's: the pose network gives another."""

    def __init__(self, n_keypoints: int, layout: str, where: str, person: int):
        self.n_keypoints = n_keypoints
        others = [name for name in MODELS if get_layout(name).n_joints == n_keypoints]
        hint = f" (--layout {others[0]}?)" if others else ""
        super().__init__(f"detection {person} has {n_keypoints} keypoints, layout {layout} needs "
                         f"{get_layout(layout).n_joints}{hint}", path=where)


def _metres_per_unit(detections: Any, where: str) -> float:
    """Metres per unit of the message's coordinates: its ``unit`` (depthai 3), millimetres when it has none."""
    unit = getattr(detections, "unit", None)
    if unit is None:
        return 1e-3
    name = getattr(unit, "name", str(unit))
    if name not in _UNIT_METRES:
        raise FormatError(f"coordinates in length unit {name}, which is none of {', '.join(_UNIT_METRES)}",
                          path=where)
    return _UNIT_METRES[name]


def _seconds(stamp: datetime.timedelta) -> float:
    return stamp.total_seconds()


# A gap in the capture times from which on the host is taken to have dropped outputs (seconds, and beyond every
# recent interval by half): shorter ones are a network's irregular outputs or a rate changing.
STALL_S = 0.25

# Intervals after which a rate far from the nominal one is stated, before the full measurement.
PROVISIONAL_INTERVALS = 5


class MeasuredRate:
    """The frame rate a camera delivers, from its frames' capture times.

    A pose network may run slower than the camera's nominal rate, and the engine sizes its windows in frames
    from the rate each frame states.  The rate stated stays ``nominal`` until ``n`` intervals have been
    seen and is then their mean.  When the mean of the last ``n`` moves by more than ``change`` from the rate
    stated, the intervals are measured afresh, and the rate they give is stated if it differs so too: the
    engine resizes a stream's windows at each change, so neither jitter nor a passing burst may reach it,
    and a changed rate is measured on intervals all its own.  A rate under half or over one and a half times
    the nominal one is stated after 5 intervals already, and a clock set back by more than an interval (a
device restarted) starts the measurement afresh.  (The median of 15 intervals, before, stated
    10 and 15 fps by turns for a network keeping up with every 2nd or 3rd camera frame.)
    """

    def __init__(self, nominal: float, n: int = 30, change: float = 0.15):
        self.fps = float(nominal)
        self.change = float(change)
        self._times: deque[float] = deque(maxlen=n + 1)
        self._measured = self._remeasuring = False

    def update(self, t: float) -> float:
        """The rate to state for a frame captured at ``t`` (seconds)."""
        if self._times and t <= self._times[-1]:
            if t < self._times[-1] - 1.0 / self.fps:
                # A clock set back (the device restarted): the rate is measured afresh from here, or the
                # times before it held the rate stated until the clock passed them again.
                self._times = deque([t], maxlen=self._times.maxlen)
                self._measured = self._remeasuring = False
            return self.fps
        self._times.append(t)
        if len(self._times) < self._times.maxlen:
            if not self._measured and len(self._times) > PROVISIONAL_INTERVALS:
                # A network far slower than the camera (2 fps of 30) is stated so before its 30 intervals.
                early = (len(self._times) - 1) / (self._times[-1] - self._times[0])
                if abs(early - self.fps) > 0.5 * self.fps:
                    self.fps = round(early, 1)
            return self.fps
        # The mean interval, not the median: a network keeping up with every 2nd or 3rd camera frame has
        # intervals of whole camera frames, whose median flips between two rates.
        measured = (len(self._times) - 1) / (self._times[-1] - self._times[0])
        moved = abs(measured - self.fps) > self.change * self.fps
        if not self._measured or (moved and self._remeasuring):
            self.fps, self._measured, self._remeasuring = round(measured, 1), True, False
        elif moved:
            # Measured afresh on the intervals from here: a burst passes, a new rate holds.
            self._times, self._remeasuring = deque([t], maxlen=self._times.maxlen), True
        else:
            self._remeasuring = False
        return self.fps


class DepthAISource(FrameSource):
    """Live body-pose frames from a DepthAI pipeline, one stream per person.

    Parameters
    ----------
    model : {"coco-17", "blazepose-33"}
        Layout of the pose network's keypoints.
    camera : str
        Stream prefix.
    fps : float
        The camera's nominal frame rate; frames state the rate measured from their capture times once
        there are enough of them (:class:`MeasuredRate`).
    model_id : str, optional
        HubAI model id or NN archive path; defaults per ``model`` where one is known.
    min_confidence : float
        Keypoints below this confidence are sent as NaN.
    timeout_s : float
        Iteration ends when no detections message (the network sends one per camera frame, with or without
        people) arrives for this long; ``counters["timeouts"]`` then says so.
    tracker : PersonTracker, optional
        Follows each person across frames (default: :class:`~tabow.streamer.person_tracks.PersonTracker`'s
        defaults).
    device_id : str, optional
        The device :meth:`open` opens (its id, or name: an IP address); default the first found.

    Use :meth:`open` for a camera, or :meth:`attach` to read
    ``SpatialImgDetections`` from a node of a pipeline built elsewhere (a
    host-only ``dai.Pipeline(False)`` in tests).  Always :meth:`close`
    (or use as a context manager): a pipeline left running hangs the
    process at exit.  ``counters`` holds ``messages``, ``frames``,
    ``rejected`` (messages whose detections did not convert), ``untracked``
    (detections without a single joint seen, which no track can take, or
    duplicating another of their frame), ``timeouts`` and ``lost`` (the
    device's queue closed under it).  Keypoints that are not the layout's
    in :data:`MISMATCHES_TO_STOP` messages in a row raise :class:`LayoutMismatch`.
    """

    speed = 0.0

    def __init__(self, model: str = "coco-17", camera: str = "oak", fps: float = 30.0,
                 model_id: str | None = None, min_confidence: float = DEFAULT_MIN_CONFIDENCE, timeout_s: float = 2.0,
                 tracker: PersonTracker | None = None, device_id: str | None = None):
        if model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        self.model = model
        self.camera = camera
        self.fps = float(fps)
        self.model_id = model_id or DEFAULT_MODEL_IDS.get(model)
        self.min_confidence = float(min_confidence)
        self.timeout_s = float(timeout_s)
        self.tracker = tracker if tracker is not None else PersonTracker()
        self.device_id = device_id
        self.rate = MeasuredRate(fps)
        self.counters: Counter[str] = Counter()
        self._pipeline: Any = None
        self._owned = self._closing = False
        self._queue: Any = None
        self._last_seq: dict[str, int] = {}  # streams sent a frame and not yet their end
        self._next_seq, self._last_t = 0, None  # the next message's seq, and the last one's capture time
        self._intervals: deque[float] = deque(maxlen=30)  # the latest intervals between messages, stalls left out

    def open(self) -> DepthAISource:
        """Find a device, build Camera -> StereoDepth -> SpatialDetectionNetwork -> host, start it."""
        if self.model_id is None:
            raise ValueError(f"no default pose model for {self.model}: pass model_id (HubAI id or NN archive)")
        info = find_device(self.device_id)
        self._closing = False
        dai = _dai()
        pipeline = dai.Pipeline(dai.Device(info))
        try:
            colour = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A)
            left = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
            right = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
            stereo = pipeline.create(dai.node.StereoDepth).build(
                left.requestOutput((640, 400), fps=self.fps), right.requestOutput((640, 400), fps=self.fps))
            network = pipeline.create(dai.node.SpatialDetectionNetwork).build(
                colour, stereo, self.model_id, fps=self.fps)
            self._queue = network.out.createOutputQueue(maxSize=4, blocking=False)
            pipeline.start()
        except Exception:
            pipeline.stop()
            pipeline.wait()
            raise
        self._pipeline, self._owned = pipeline, True
        return self

    def attach(self, pipeline: Any, output: Any) -> DepthAISource:
        """Read detections from ``output`` (a node output) of a pipeline the caller owns, not yet started."""
        self._pipeline, self._owned, self._closing = pipeline, False, False
        self._queue = output.createOutputQueue(maxSize=16, blocking=True)
        return self

    def __iter__(self) -> Iterator[SourceItem]:
        if self._queue is None:
            raise RuntimeError("DepthAISource: call open() or attach() first")
        dai = _dai()
        timeout = datetime.timedelta(seconds=self.timeout_s)
        torso = torso_joints(self.model)
        mismatched = 0
        while True:
            try:
                message = self._queue.get(timeout)
            except dai.MessageQueue.QueueException:  # closed: the pipeline stopped, or the device was lost
                if self._owned and not self._closing:
                    self.counters["lost"] += 1
                    log.warning("the camera's queue closed: its device was lost (unplugged?); stopping")
                break
            if message is None:
                # A timeout.  The network sends a message per camera frame, people or none: a stalled device.
                self.counters["timeouts"] += 1
                log.warning("no detections message for %.1f s: the camera stalled or was unplugged; stopping",
                            self.timeout_s)
                break
            self.counters["messages"] += 1
            t = _seconds(message.getTimestamp())
            seq = self._network_seq(t)
            try:
                frames = keypoints_to_frame(message, self.model, self.camera, seq, t, self.rate.update(t),
                                            self.min_confidence)
            except LayoutMismatch as exc:
                self.counters["rejected"] += 1
                mismatched += 1
                if mismatched >= MISMATCHES_TO_STOP:
                    # The people already followed get their ends, as when reading stops any other way.
                    yield from self.unended()
                    raise exc from None
                continue
            except FormatError as exc:
                self.counters["rejected"] += 1
                log.warning("DepthAI detections skipped: %s", exc)
                continue
            mismatched = 0
            yield from self._tracked(frames, t, torso)
        yield from self.unended()

    def _network_seq(self, t: float) -> int:
        """The seq of the detections message captured at ``t``: the network's own count of its outputs, not the
        camera's frame number (a network keeping up with every 2nd or 3rd camera frame states its own rate, at
        which the engine read 2 of 3 frames as lost), counting the outputs the host's queue dropped, which
        leave a gap of whole intervals in the times, as lost."""
        step = None if self._last_t is None else t - self._last_t
        if step is not None and step > 0:
            recent = self._intervals
            # A stall: longer than any interval of late (a network's outputs come 1-3 camera frames apart) and
            # long enough to matter to a window; a new rate's first intervals, or jitter, are neither.
            if recent and step > max(STALL_S, 1.5 * max(recent)):
                self._next_seq += round(step / float(np.median(recent))) - 1
            else:
                recent.append(step)
        self._last_t = t
        seq, self._next_seq = self._next_seq, self._next_seq + 1
        return seq

    def _tracked(self, frames: list[FrameMessage], t: float, torso: np.ndarray) -> Iterator[SourceItem]:
        """One camera frame's people (at time ``t``) on their tracks' streams, then the end of each track gone
        too long."""
        if frames:
            centres = np.stack([person_centre(f.joints, torso) for f in frames])
            for frame, track in zip(frames, self.tracker.assign(centres, t)):
                if track is None:
                    self.counters["untracked"] += 1
                    continue
                self.counters["frames"] += 1
                frame = replace(frame, stream=f"{self.camera}/{track}")
                self._last_seq[frame.stream] = frame.seq
                yield frame
        for track in self.tracker.expire(t):
            stream = f"{self.camera}/{track.id}"
            if stream in self._last_seq:
                yield EndOfStream(stream, self._last_seq.pop(stream) + 1)

    def unended(self) -> list[EndOfStream]:
        """The end of each stream that has had a frame and not yet its end, which it is now counted as having
        had: what to send when reading stops early (Ctrl-C in ``tabow camera``)."""
        ends = [EndOfStream(stream, seq + 1) for stream, seq in self._last_seq.items()]
        self._last_seq.clear()
        return ends

    def close(self) -> None:
        """Stop and join the pipeline if this source started it."""
        self._closing = True
        if self._owned and self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline.wait()
        self._pipeline = self._queue = None

    def __enter__(self) -> DepthAISource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
