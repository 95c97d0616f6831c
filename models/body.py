"""The body frame: joint positions seen from the skeleton's own hips and shoulders (beyond the paper).

NumPy only (no scikit-learn), so the live engine's compiled frame path can
take the same joint table and threshold as the batch featurizer.
"""

from __future__ import annotations

import numpy as np

from tabow.streamer.layouts import get_layout

# The four joints spanning the body frame, per simplified layout: left hip, right hip, left
# shoulder, right shoulder (HDM05: a joint is its bone's end point, so the hip is the end of
# ``lhipjoint`` and the shoulder the end of ``lclavicle``).  Centre joints are not used, so
# layouts without them (COCO) work the same way.
BODY_FRAME_JOINTS = {
    "hdm05-23": ("lhipjoint", "rhipjoint", "lclavicle", "rclavicle"),
    "kinect-v1": ("hip_left", "hip_right", "shoulder_left", "shoulder_right"),
    "kinect-v2": ("hip_left", "hip_right", "shoulder_left", "shoulder_right"),
    "msr-action3d": ("hip_left", "hip_right", "shoulder_left", "shoulder_right"),
    "coco-17": ("left_hip", "right_hip", "left_shoulder", "right_shoulder"),
    "blazepose-33": ("left_hip", "right_hip", "left_shoulder", "right_shoulder"),
}

# The world's vertical, per simplified layout, where the capture fixes it: Kinect (and the MSR-Action3D
# files, Kinect real-world metres) and HDM05's ASF/AMC are y up.  Camera-image layouts (COCO, BlazePose)
# have no known vertical, so they have no heading frame.
WORLD_UP = {
    "hdm05-23": (0.0, 1.0, 0.0),
    "kinect-v1": (0.0, 1.0, 0.0),
    "kinect-v2": (0.0, 1.0, 0.0),
    "msr-action3d": (0.0, 1.0, 0.0),
}

# A body axis shorter than this (metres, after bone normalisation) has no direction.
DEGENERATE_AXIS = 1e-6


def body_frame(positions: np.ndarray, joints: tuple[int, int, int, int],
               up: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions in each frame's own body frame, or in its heading frame.

    The origin is the midpoint of the hips; y points from it to the midpoint of
    the shoulders; x is the left-to-right direction (right hip − left hip plus
    right shoulder − left shoulder, so a twisted torso or one badly tracked pair
    still gives an axis) with its y part removed; z = x × y.  The result is
    invariant to a global rotation and translation of the skeleton.  With
    ``up`` (the world's vertical), y is that fixed axis instead: the frame
    turns only about the vertical (the heading), so a leaning torso, a bend or
    an arm raised against gravity stay visible, and the result is invariant to
    a translation and a rotation about the vertical only.

    Parameters
    ----------
    positions : ndarray, shape (T, J, 3)
    joints : (left hip, right hip, left shoulder, right shoulder) joint indices
    up : ndarray, shape (3,), optional
        Unit world vertical; None: the body's own spine.

    Returns
    -------
    coordinates : ndarray, shape (T, J, 3), float64
        Row ``[t, j]`` is joint j in frame t's body axes (x, y, z).  Zero on
        degenerate frames.
    degenerate : ndarray, shape (T,), bool
        Frames whose spine or left-right axis is shorter than
        :data:`DEGENERATE_AXIS` (after the y part is removed), so no body frame exists.
    """
    positions = np.asarray(positions, dtype=np.float64)
    left_hip, right_hip, left_shoulder, right_shoulder = (positions[:, j] for j in joints)
    origin = 0.5 * (left_hip + right_hip)
    up = 0.5 * (left_shoulder + right_shoulder) - origin if up is None else np.broadcast_to(up, origin.shape)
    up_norm = np.linalg.norm(up, axis=1, keepdims=True)
    y = np.divide(up, up_norm, out=np.zeros_like(up), where=up_norm > DEGENERATE_AXIS)
    lateral = (right_hip - left_hip) + (right_shoulder - left_shoulder)
    lateral -= np.einsum("td,td->t", lateral, y)[:, None] * y
    lateral_norm = np.linalg.norm(lateral, axis=1, keepdims=True)
    x = np.divide(lateral, lateral_norm, out=np.zeros_like(lateral), where=lateral_norm > DEGENERATE_AXIS)
    degenerate = (up_norm[:, 0] <= DEGENERATE_AXIS) | (lateral_norm[:, 0] <= DEGENERATE_AXIS)
    axes = np.stack([x, y, np.cross(x, y)], axis=2)  # (T, 3, 3), columns x, y, z
    coordinates = np.einsum("tjd,tdk->tjk", positions - origin[:, None, :], axes)
    coordinates[degenerate] = 0.0
    return coordinates, degenerate


def body_frame_joints(layout: str) -> np.ndarray:
    """(4,) indices of the joints spanning the body frame in ``layout`` (see :data:`BODY_FRAME_JOINTS`)."""
    if layout not in BODY_FRAME_JOINTS:
        raise ValueError(f"no body frame is defined for layout {layout!r}; known: {', '.join(BODY_FRAME_JOINTS)}")
    spec = get_layout(layout)
    return np.asarray([spec.index(name) for name in BODY_FRAME_JOINTS[layout]], dtype=np.intp)


def world_up(layout: str) -> np.ndarray:
    """(3,) unit vertical of ``layout`` (see :data:`WORLD_UP`)."""
    if layout not in WORLD_UP:
        raise ValueError(f"no world vertical is known for layout {layout!r}; known: {', '.join(WORLD_UP)}")
    return np.asarray(WORLD_UP[layout], dtype=np.float64)
