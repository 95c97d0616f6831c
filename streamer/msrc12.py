"""MSRC-12 Kinect gesture streams: skeleton ``.csv`` (or ``.csv.xz``) and ``.tagstream`` action points.

A csv line is a timestamp in microseconds and 20 joints ``x y z w`` in the
Kinect SDK v1 order (layout ``kinect-v1``), Kinect camera metres with y up;
frames with no tracked skeleton are all zeros. A tagstream is a header
``XQPCTick;Tag`` then ``tick;G<k> <name>`` lines, the moments at which each
gesture should be recognised.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .clip import Clip
from .errors import FormatError
from .layouts import KINECT_V1
from .textlines import numeric_table, read_lines

log = logging.getLogger(__name__)

NOMINAL_FPS = 30.0
TAGSTREAM_HEADER = "XQPCTick;Tag"
# The tagstream's performance-counter ticks run at 49.875 MHz; the dataset's
# documented conversion rounds to the nearest microsecond.
TICKS_PER_MS = 49875
GESTURE_NAMES = {
    1: "lift outstretched arms", 2: "Duck", 3: "Push right", 4: "Goggles", 5: "Wind it up", 6: "Shoot",
    7: "Bow", 8: "Throw", 9: "Had enough", 10: "Change weapon", 11: "Beat both", 12: "Kick",
}


@dataclass(frozen=True)
class ActionPoint:
    """A moment at which a gesture should be recognised.

    Attributes
    ----------
    time_s : float
        Seconds on the csv clock, relative to the csv's first timestamp when
        one was given to :func:`read_tagstream`, else from the clock's origin.
    gesture : int
        Gesture id, 1-12.
    name : str
        Gesture name as written in the tagstream.
    """

    time_s: float
    gesture: int
    name: str


@dataclass
class MSRC12Stream:
    """One MSRC-12 recording: the skeleton clip, its frame times and its action points.

    Attributes
    ----------
    clip : Clip
        Layout ``kinect-v1``, label the gesture's name, subject ``p<person>``.
    times : ndarray, shape (T,)
        Seconds of each frame from the first.
    action_points : list of ActionPoint
        Times relative to the first frame.
    gesture : int
        Gesture id, 1-12.
    person : int
    modality : str
        Instruction modality code ``"<a>_<b>"`` from the file name.
    """

    clip: Clip
    times: np.ndarray
    action_points: list[ActionPoint]
    gesture: int
    person: int
    modality: str

    def labelled_recording(self, before_s: float, after_s: float) -> Clip:
        """The stream as a continuous recording (no clip label, ``frame_labels``): each frame from ``before_s``
        before an action point to ``after_s`` after it labelled with the gesture, the rest '' (no action).

        ``tabow convert msrc12`` writes it with the spans of the gesture instances ``tabow eval msrc12`` trains
        on (``Msrc12Config``), so that ``tabow eval stream`` and ``tabow train clips`` can use it.
        """
        labels = np.full(self.clip.n_frames, "", dtype=object)
        for point in self.action_points:
            a, b = np.searchsorted(self.times, [point.time_s - before_s, point.time_s + after_s])
            labels[a:b] = self.clip.label
        return replace(self.clip, label="", frame_labels=labels.astype(str))


def tick_to_us(tick: int) -> float:
    """A tagstream tick as microseconds on the csv's clock."""
    return (tick * 1000 + TICKS_PER_MS / 2) / TICKS_PER_MS


def _read_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps (T,) µs and positions (T, 20, 3) of a skeleton csv."""
    values, line_numbers = numeric_table(path, 1 + 4 * KINECT_V1.n_joints)
    stamps = values[:, 0]
    if not np.all(np.isfinite(stamps)):
        bad = int(np.flatnonzero(~np.isfinite(stamps))[0])
        raise FormatError(f"timestamp {stamps[bad]} is not a finite number", path, int(line_numbers[bad]))
    with np.errstate(over="ignore", invalid="ignore"):
        steps = np.diff(stamps)
    if not np.all(np.isfinite(steps)):
        bad = int(np.flatnonzero(~np.isfinite(steps))[0]) + 1
        raise FormatError(f"timestamp {stamps[bad]:.6g} is out of range after {stamps[bad - 1]:.6g}", path,
                          int(line_numbers[bad]))
    if np.any(steps <= 0):
        bad = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise FormatError(f"timestamp {stamps[bad]:.0f} does not increase", path, int(line_numbers[bad]))
    positions = values[:, 1:].reshape(-1, KINECT_V1.n_joints, 4)[..., :3]
    return stamps, positions


def _clip(path: str | Path, stamps: np.ndarray, positions: np.ndarray, label: str, subject: str) -> Clip:
    fps = 1e6 / np.median(np.diff(stamps)) if len(stamps) > 1 else NOMINAL_FPS
    return Clip(
        positions=positions,
        fps=fps,
        layout=KINECT_V1.name,
        label=label,
        subject=subject,
        source=str(path),
        valid=np.any(positions != 0, axis=(1, 2)),
    )


def read_msrc12_csv(path: str | Path, *, label: str = "", subject: str = "") -> tuple[Clip, np.ndarray]:
    """Read an MSRC-12 skeleton csv (plain or ``.xz``).

    Returns
    -------
    clip : Clip
        positions (T, 20, 3) metres, layout ``kinect-v1``, fps from the median
        timestamp step, ``valid`` False on all-zero frames.
    times : ndarray, shape (T,)
        Seconds from the first frame.

    Raises
    ------
    FormatError
        Empty or unreadable file, a line without 81 numbers, timestamps that are
        not finite or do not increase.
    """
    stamps, positions = _read_csv(path)
    return _clip(path, stamps, positions, label, subject), (stamps - stamps[0]) / 1e6


def read_tagstream(path: str | Path, start_us: float | None = None) -> list[ActionPoint]:
    """Read the action points of a ``.tagstream`` file.

    Parameters
    ----------
    path : str or Path
    start_us : float, optional
        The csv's first timestamp (µs); times are then relative to it.

    Raises
    ------
    FormatError
        A missing header, a line not ``tick;G<k> <name>``, a non-integer tick.
    """
    lines = read_lines(path)
    if lines[0].strip().decode("latin-1") != TAGSTREAM_HEADER:
        raise FormatError(f"expected header {TAGSTREAM_HEADER!r}", path, 1)
    offset = 0.0 if start_us is None else start_us
    points = []
    for number, raw in enumerate(lines[1:], start=2):
        text = raw.strip().decode("latin-1")
        if text:
            points.append(_action_point(text, offset, path, number))
    return points


def _ascii_digits(text: str) -> bool:
    return text.isascii() and text.isdigit()


def _action_point(text: str, offset_us: float, path: str | Path, line: int) -> ActionPoint:
    tick, sep, tag = text.partition(";")
    code, _, name = tag.strip().partition(" ")
    # str.isdigit() also accepts digits int() refuses (superscripts, other scripts): ASCII only.
    if not sep or not code.startswith("G") or not _ascii_digits(code[1:]):
        raise FormatError(f"expected 'tick;G<k> <name>', got {text!r}", path, line)
    if not _ascii_digits(tick.strip()):
        raise FormatError(f"tick {tick!r} is not a non-negative integer", path, line)
    return ActionPoint(float(tick_to_us(int(tick)) - offset_us) / 1e6, int(code[1:]), name.strip())


def read_msrc12_stream(
    csv_path: str | Path,
    tagstream_path: str | Path | None,
    *,
    gesture: int,
    person: int,
    modality: str,
) -> MSRC12Stream:
    """Read a csv and its tagstream (when there is one) as an :class:`MSRC12Stream`.

    Action points outside the recording are kept but logged, since a detector
    can never hit them.
    """
    stamps, positions = _read_csv(csv_path)
    clip = _clip(csv_path, stamps, positions, GESTURE_NAMES.get(gesture, f"G{gesture}"), f"p{person:02d}")
    points = [] if tagstream_path is None else read_tagstream(tagstream_path, stamps[0])
    times = (stamps - stamps[0]) / 1e6
    outside = [p.time_s for p in points if not 0 <= p.time_s <= times[-1]]
    if outside:
        log.warning("%s: %d action points outside the %.1f s stream: %s", tagstream_path, len(outside), times[-1], outside)
    return MSRC12Stream(clip, times, points, gesture, person, modality)
