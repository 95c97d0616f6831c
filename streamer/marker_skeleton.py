"""A skeleton from optical markers: the ``kinect-v1`` joints of a full-body marker set.

The marker names are those of Vicon's full-body sets (Plug-in Gait and its
relatives, as in HDM05's C3D files): head ``LFHD RFHD LBHD RBHD``, torso ``C7
CLAV T10 STRN``, ``LSHO LELB LWRA LWRB LFIN`` per arm, the pelvis's front and
back markers (``LASI``/``LFWT``, ``LPSI``/``LBWT`` per side), ``LKNE LANK LTOE``
per leg; the right side's with ``R``.  A joint is the mean of the markers
that sit around it (the wrist between its two markers, the head among its
four); the hip joints, which no marker touches, are placed from the pelvis
markers by Bell, Pedersen and Brand's regression (J. Biomech. 1990): 36 % of
the distance between the front pelvis markers to the side, 19 % behind and
30 % below their midpoint.  Markers sit on the skin, a few centimetres from
the joint centres of an animation skeleton; the recogniser normalises bone
lengths, so what matters is that every clip places them alike.

Positions become ``kinect-v1``'s y-up metres: the file's up axis (its
``POINT:Y_SCREEN``, else +Z) is turned onto +y by the smallest rotation that
does so.  Optical markers drop out one at a time (an arm across the body
hides a wrist marker), so a joint is the mean of those of its markers that
were seen, and is lost (NaN, as the wire protocol marks a lost joint) only
when none was; the hips are lost when a front pelvis marker or both back ones
were not seen.  A frame is valid while any joint is seen: the live engine
fills a few lost joints from the frames before, and offline a frame with a
lost joint is not used.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .c3d import C3DMarkers, read_c3d
from .clip import Clip
from .errors import FormatError
from .layouts import KINECT_V1

# Marker names per joint, side-free: "{s}" is the side's letter (L or R).  Alternatives are separated by "|".
_MARKERS = {
    "spine": ("T10", "STRN"),
    "shoulder_center": ("C7", "CLAV"),
    "head": ("LFHD", "RFHD", "LBHD", "RBHD"),
    "shoulder": ("{s}SHO",),
    "elbow": ("{s}ELB",),
    "wrist": ("{s}WRA", "{s}WRB"),
    "hand": ("{s}FIN",),
    "knee": ("{s}KNE",),
    "ankle": ("{s}ANK",),
    "foot": ("{s}TOE",),
}
_PELVIS = {"front": "{s}ASI|{s}FWT", "back": "{s}PSI|{s}BWT"}
# Bell, Pedersen & Brand (1990): the hip joint centre from the midpoint of the front pelvis markers, in units
# of their distance, along (lateral, posterior, inferior).
BELL_HIP = (0.36, 0.19, 0.30)

# Rotations taking each axis to +y (the smallest: 90 degrees about another axis, 180 for -y).
_TO_Y_UP = {
    "+Y": np.eye(3),
    "-Y": np.diag([1.0, -1.0, -1.0]),
    "+Z": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),
    "-Z": np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),
    "+X": np.array([[0, -1.0, 0], [1.0, 0, 0], [0, 0, 1.0]]),
    "-X": np.array([[0, 1.0, 0], [-1.0, 0, 0], [0, 0, 1.0]]),
}
UP_AXES = tuple(_TO_Y_UP)


class _Markers:
    """Marker lookup by name over one file, with the missing names collected for one error."""

    def __init__(self, markers: C3DMarkers):
        self.index = {label.upper(): k for k, label in enumerate(markers.labels)}
        self.missing: list[str] = []

    def columns(self, names: tuple[str, ...], side: str = "") -> list[int]:
        found = []
        for name in names:
            options = name.format(s=side).split("|")
            column = next((self.index[o] for o in options if o in self.index), None)
            if column is None:
                self.missing.append("/".join(options))
            else:
                found.append(column)
        return found


def _seen_mean(points: np.ndarray, seen: np.ndarray, columns: list[int]) -> np.ndarray:
    """(T, 3): the mean of the seen markers among ``columns`` per frame, NaN where none was seen."""
    weight = seen[:, columns].astype(np.float64)
    total = np.einsum("tm,tmc->tc", weight, np.where(seen[:, columns, None], points[:, columns], 0.0))
    count = weight.sum(axis=1, keepdims=True)
    return np.divide(total, count, out=np.full_like(total, np.nan), where=count > 0)


def _hip_joints(points: np.ndarray, seen: np.ndarray, front: tuple[list[int], list[int]],
                back: tuple[list[int], list[int]]) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) hip joint centres, shape (T, 3) each, from the pelvis markers (in y-up axes)."""
    left_front, right_front = (_seen_mean(points, seen, c) for c in front)
    rear = _seen_mean(points, seen, back[0] + back[1])
    middle = (left_front + right_front) / 2
    width = np.linalg.norm(left_front - right_front, axis=1, keepdims=True)
    lateral = (left_front - right_front) / np.maximum(width, 1e-9)
    forward = middle - rear
    forward -= np.sum(forward * lateral, axis=1, keepdims=True) * lateral
    forward /= np.maximum(np.linalg.norm(forward, axis=1, keepdims=True), 1e-9)
    up = np.cross(forward, lateral)
    side, behind, below = BELL_HIP
    offset = width * (-behind * forward - below * up)
    return middle + offset + width * side * lateral, middle + offset - width * side * lateral


def marker_clip(markers: C3DMarkers, up: str | None = None, *, label: str = "", subject: str = "") -> Clip:
    """The ``kinect-v1`` clip of a full-body marker set (see the module docstring).

    Parameters
    ----------
    markers : C3DMarkers
        From :func:`~tabow.streamer.c3d.read_c3d`.
    up : str, optional
        The file's up axis (``"+Z"``, ``"+Y"``, …); None: the file's own.

    Raises
    ------
    FormatError
        A marker the joints need is absent (all of them named), or an unknown up axis.
    """
    axis = (up or markers.up).upper()
    if axis not in _TO_Y_UP:
        raise FormatError(f"up axis {axis!r} is not one of {', '.join(_TO_Y_UP)}", markers.source)
    points = markers.points.astype(np.float64) @ _TO_Y_UP[axis].T
    lookup = _Markers(markers)
    pelvis = {part: tuple(lookup.columns((name,), s) for s in "LR") for part, name in _PELVIS.items()}
    joint_columns: dict[str, list[int]] = {}
    for joint, names in _MARKERS.items():
        if "{s}" in names[0]:
            for side, letter in (("left", "L"), ("right", "R")):
                joint_columns[f"{joint}_{side}"] = lookup.columns(names, letter)
        else:
            joint_columns[joint] = lookup.columns(names)
    if lookup.missing:
        raise FormatError(f"no marker {', '.join(lookup.missing)} of the full-body marker set a skeleton needs "
                          f"(markers: {' '.join(markers.labels)})", markers.source)
    hips = _hip_joints(points, markers.seen, pelvis["front"], pelvis["back"])
    joints = {name: _seen_mean(points, markers.seen, columns) for name, columns in joint_columns.items()}
    joints.update(hip_left=hips[0], hip_right=hips[1], hip_center=(hips[0] + hips[1]) / 2)
    positions = np.stack([joints[name] for name in KINECT_V1.joints], axis=1)
    valid = np.isfinite(positions).all(axis=2).any(axis=1)
    positions[~valid] = 0.0
    return Clip(positions=positions, fps=markers.rate, layout=KINECT_V1.name, label=label, subject=subject,
                source=markers.source, valid=valid)


def read_c3d_clip(path: str | Path, up: str | None = None, *, label: str = "", subject: str = "") -> Clip:
    """Read a C3D file of a full-body marker set as a ``kinect-v1`` clip (:func:`marker_clip`)."""
    return marker_clip(read_c3d(path), up, label=label, subject=subject)
