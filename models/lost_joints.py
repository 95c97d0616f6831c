"""Lost joints: which frames a model can use, and where their lost joints stand (DESIGN §5).

One rule serves the live engine frame by frame (:mod:`tabow.engine.frame_path` calls
:func:`gather_checked` in its kernel) and the offline featurizer clip by clip
(:func:`fill_lost_joints`), so a clip a camera lost a few keypoints of trains on the frames the
server would decide on, filled the same way, instead of on its complete frames alone.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from tabow.streamer.layouts import get_layout, lost_joints, mapping

# gather_checked's refusals (a kernel's codeword is >= 0).
NO_SKELETON = -1
LOST_JOINTS = -2

# The share of a frame's joints that may be lost and filled; a frame with more is not used.
MAX_LOST_FRACTION = 0.25


@njit(cache=True, nogil=True)
def gather_checked(joints, conf, min_confidence, index, positions, incoming, max_lost_fraction, seen, bones):
    """Map the wire joints onto the model's input layout, filling lost joints.

    A joint is lost when it is not finite, exactly zero (but for the root while all its children are present:
    a root-relative skeleton's, :func:`~tabow.streamer.layouts.lost_joints`), or (``conf`` not empty) less
    confident than ``min_confidence``.  A lost joint keeps its last position (``positions``); one not ``seen``
    since the stream (re)started has none, and sits at its parent's (``bones``' input-layout child and
    parent, root outwards), its bone collapsed, and a root never seen at a present child's: a camera
    that never sees a person's feet would otherwise refuse every frame.  Only a lost root with neither
    a position nor a present child refuses the frame, beside too many lost joints.  Returns 0 (all
    joints present), 1 (some filled), NO_SKELETON or LOST_JOINTS; ``positions`` and ``seen`` are only
    written when the frame is usable.
    """
    n = index.shape[0]
    n_lost = 0
    rated = conf.shape[0] > 0
    root = bones[0, 1] if bones.shape[0] else -1
    root_at_origin = False
    for j in range(n):
        src = index[j]
        x, y, z = joints[src, 0], joints[src, 1], joints[src, 2]
        incoming[j, 0], incoming[j, 1], incoming[j, 2] = x, y, z
        at_origin = x == 0.0 and y == 0.0 and z == 0.0
        doubtful = rated and conf[src] < min_confidence
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)) or at_origin or doubtful:
            incoming[j, 0] = np.nan
            n_lost += 1
            if j == root and at_origin and not doubtful:
                root_at_origin = True
    # A root at the origin with all its children present is a root-relative skeleton's (lost_joints' rule).
    if root_at_origin:
        for b in range(bones.shape[0]):
            if bones[b, 1] == root and np.isnan(incoming[bones[b, 0], 0]):
                root_at_origin = False
        if root_at_origin:
            incoming[root, 0] = 0.0
            n_lost -= 1
    if n_lost == n:
        return NO_SKELETON
    if n_lost > max_lost_fraction * n:
        return LOST_JOINTS
    # A root never seen stands at a present child's position (the far hip of a camera's side view).
    stand_in = -1
    if n_lost and bones.shape[0]:
        if not seen[root] and np.isnan(incoming[root, 0]):
            for b in range(bones.shape[0]):
                if bones[b, 1] == root and not np.isnan(incoming[bones[b, 0], 0]):
                    stand_in = bones[b, 0]
                    break
            if stand_in < 0:
                return LOST_JOINTS
    for j in range(n):
        if not np.isnan(incoming[j, 0]):
            positions[j, 0], positions[j, 1], positions[j, 2] = incoming[j, 0], incoming[j, 1], incoming[j, 2]
            seen[j] = 1
    if n_lost:
        if stand_in >= 0:
            positions[root, 0], positions[root, 1], positions[root, 2] = \
                positions[stand_in, 0], positions[stand_in, 1], positions[stand_in, 2]
        for b in range(bones.shape[0]):
            child, parent = bones[b, 0], bones[b, 1]
            if not seen[child]:
                positions[child, 0], positions[child, 1], positions[child, 2] = \
                    positions[parent, 0], positions[parent, 1], positions[parent, 2]
    return 1 if n_lost else 0


def fill_bones(input_layout: str, layout: str) -> np.ndarray:
    """The bones :func:`gather_checked` fills along, shape (B, 4) int64, root outwards.

    Columns: child and parent in ``input_layout``'s joint order, then child and parent in ``layout``'s (the
    model's, which may be a simplification of the input's).
    """
    simplified = mapping(input_layout, layout)
    bones = get_layout(layout).bones()
    parent, child = bones[:, 0], bones[:, 1]
    return np.ascontiguousarray(np.stack([simplified[child], simplified[parent], child, parent], axis=1),
                                dtype=np.int64)


@njit(cache=True, nogil=True)
def _fill_frames(positions, valid, bones, max_lost_fraction, filled, usable):
    """:func:`gather_checked` over a clip's frames in time order, as a stream that starts with the clip."""
    n_joints = positions.shape[1]
    index = np.arange(n_joints)
    state = np.zeros((n_joints, 3))
    incoming = np.zeros((n_joints, 3))
    seen = np.zeros(n_joints, dtype=np.int8)
    no_conf = np.zeros(0, dtype=np.float32)
    for t in range(positions.shape[0]):
        if not valid[t]:
            continue
        status = gather_checked(positions[t], no_conf, 0.0, index, state, incoming, max_lost_fraction, seen, bones)
        if status >= 0:
            usable[t] = True
            filled[t] = state


def fill_lost_joints(positions: np.ndarray, valid: np.ndarray, input_layout: str, layout: str,
                     max_lost_fraction: float = MAX_LOST_FRACTION) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A clip's frames as the live engine takes them.

    Parameters
    ----------
    positions : ndarray, shape (T, J, 3)
        Joints in ``input_layout``; a lost joint is NaN, inf or exactly (0, 0, 0), the root at the origin
        excepted while all its children are present (:func:`~tabow.streamer.layouts.lost_joints`).
    valid : ndarray, shape (T,) bool
        Frames marked valid; the others are skipped, as frames never sent.
    input_layout, layout : str
        The clip's layout and the model's (see :func:`fill_bones`).
    max_lost_fraction : float
        The share of joints a usable frame may have lost.

    Returns
    -------
    filled : ndarray, shape (T, J, 3)
        Usable frames with each lost joint filled (its last position, else its parent's), in the dtype of
        ``positions`` (float64 if it is not floating); the other frames are not to be read.  ``positions``
        itself when nothing is lost.
    usable : ndarray, shape (T,) bool
    lost : ndarray, shape (T, J) bool
        The joints that were lost (and, in a usable frame, filled).
    """
    positions = np.asarray(positions)
    valid = np.asarray(valid, dtype=bool)
    if positions.ndim != 3 or positions.shape[2] != 3 or valid.shape != positions.shape[:1]:
        raise ValueError(f"fill_lost_joints: positions {positions.shape} and valid {valid.shape} do not fit")
    bones = fill_bones(input_layout, layout)
    # The kernel's rule, on the root and its children as it finds them in ``bones``.
    root = int(bones[0, 1]) if len(bones) else 0
    lost = lost_joints(positions, root, bones[bones[:, 1] == root, 0])
    if not lost[valid].any():  # a complete clip (the public datasets): nothing to fill
        return positions, valid.copy(), lost
    filled = np.full(positions.shape, np.nan, dtype=positions.dtype if positions.dtype.kind == "f" else np.float64)
    usable = np.zeros(len(positions), dtype=bool)
    _fill_frames(np.ascontiguousarray(positions), valid, bones, float(max_lost_fraction),
                 filled, usable)
    return filled, usable, lost
