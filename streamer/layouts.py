"""Skeleton layouts: joint names, parent trees, left/right pairs and mappings.

A layout names J joints in a fixed order, gives each joint's parent (a tree
rooted at the pelvis or hip centre, parent -1 for the root) and the
left/right mirror pairs.  Mappings between layouts are index arrays: joint
``k`` of the target layout is joint ``index[k]`` of the source layout.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Layout:
    """A named skeleton layout.

    Attributes
    ----------
    name : str
        Registry name, e.g. ``"kinect-v1"``.
    joints : tuple of str, length J
        Joint names in storage order.
    parents : tuple of int, length J
        Parent index of each joint, -1 for the root.
    mirror : tuple of (int, int)
        Left/right joint pairs.
    """

    name: str
    joints: tuple[str, ...]
    parents: tuple[int, ...]
    mirror: tuple[tuple[int, int], ...] = field(default=())

    def __post_init__(self) -> None:
        if len(self.joints) != len(self.parents):
            raise ValueError(f"layout {self.name}: {len(self.joints)} joints but {len(self.parents)} parents")
        roots = [i for i, p in enumerate(self.parents) if p < 0]
        if len(roots) != 1:
            raise ValueError(f"layout {self.name}: needs exactly one root, has {roots}")

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def root(self) -> int:
        return self.parents.index(-1)

    @property
    def root_children(self) -> np.ndarray:
        """Indices of the joints whose parent is the root."""
        return np.flatnonzero(np.asarray(self.parents) == self.root)

    def lost(self, positions: np.ndarray) -> np.ndarray:
        """(..., J) bool: the joints of ``positions`` (..., J, 3) lost, by :func:`lost_joints`."""
        return lost_joints(positions, self.root, self.root_children)

    def index(self, joint: str) -> int:
        """Index of a joint by name."""
        return self.joints.index(joint)

    def topological_order(self) -> np.ndarray:
        """Joint indices ordered so that every parent precedes its children."""
        children: dict[int, list[int]] = {i: [] for i in range(self.n_joints)}
        for j, p in enumerate(self.parents):
            if p >= 0:
                children[p].append(j)
        order, stack = [], [self.root]
        while stack:
            j = stack.pop()
            order.append(j)
            stack.extend(reversed(children[j]))
        if len(order) != self.n_joints:
            raise ValueError(f"layout {self.name}: parents do not form a tree")
        return np.asarray(order, dtype=np.intp)

    def bones(self) -> np.ndarray:
        """(J-1, 2) array of (parent, child) pairs in topological order."""
        order = self.topological_order()
        return np.asarray([(self.parents[j], j) for j in order if self.parents[j] >= 0], dtype=np.intp)


def lost_joints(positions: np.ndarray, root: int, children: np.ndarray) -> np.ndarray:
    """(..., J) bool: the joints of ``positions`` (..., J, 3) a source lost (docs/protocol.md, "Lost joints").

    A joint is lost when a coordinate is not finite, or when it is at exactly (0, 0, 0), the Kinect SDKs'
    mark of a joint not tracked, except the ``root`` while all its ``children`` are present: a root-relative
    skeleton (a game engine's, a hip-centred tracker's) has its root at the origin in every frame, while a
    Kinect that lost its hip centre has lost joints around it too (and a root lost for a frame keeps its last
    position, the origin, anyway).  A frame of zeros has no joint present.
    :func:`tabow.models.lost_joints.gather_checked` applies the same rule frame by frame in the live kernel.
    """
    positions = np.asarray(positions)
    zero = (positions == 0).all(axis=-1)
    lost = ~np.isfinite(positions).all(axis=-1) | zero
    lost[..., root] &= ~(zero[..., root] & ~lost[..., children].any(axis=-1))
    return lost


def _mirror(joints: tuple[str, ...], left: str = "l", right: str = "r") -> tuple[tuple[int, int], ...]:
    """Pairs of joints whose names differ only by a left/right prefix."""
    pairs = []
    for i, name in enumerate(joints):
        if name.startswith(left):
            other = right + name[len(left):]
            if other in joints:
                pairs.append((i, joints.index(other)))
    return tuple(pairs)


def _subset(base: Layout, name: str, drop: set[str]) -> tuple[Layout, np.ndarray]:
    """A layout keeping ``base``'s joints not in ``drop``, re-parented to the nearest kept ancestor."""
    keep = [i for i, j in enumerate(base.joints) if j not in drop]
    new_index = {old: new for new, old in enumerate(keep)}
    parents = []
    for old in keep:
        p = base.parents[old]
        while p >= 0 and p not in new_index:
            p = base.parents[p]
        parents.append(new_index[p] if p >= 0 else -1)
    joints = tuple(base.joints[i] for i in keep)
    return Layout(name, joints, tuple(parents), _mirror(joints)), np.asarray(keep, dtype=np.intp)


# Acclaim ASF/AMC as in HDM05 and CMU: joint 0 is the root position, every other
# joint is the end point of the bone of that name, in the ASF's bone order.
_ACCLAIM_BONES = (
    "root", "lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes",
    "rhipjoint", "rfemur", "rtibia", "rfoot", "rtoes",
    "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head",
    "lclavicle", "lhumerus", "lradius", "lwrist", "lhand", "lfingers", "lthumb",
    "rclavicle", "rhumerus", "rradius", "rwrist", "rhand", "rfingers", "rthumb",
)
_ACCLAIM_PARENT_NAMES = {
    "lhipjoint": "root", "lfemur": "lhipjoint", "ltibia": "lfemur", "lfoot": "ltibia", "ltoes": "lfoot",
    "rhipjoint": "root", "rfemur": "rhipjoint", "rtibia": "rfemur", "rfoot": "rtibia", "rtoes": "rfoot",
    "lowerback": "root", "upperback": "lowerback", "thorax": "upperback", "lowerneck": "thorax",
    "upperneck": "lowerneck", "head": "upperneck",
    "lclavicle": "thorax", "lhumerus": "lclavicle", "lradius": "lhumerus", "lwrist": "lradius",
    "lhand": "lwrist", "lfingers": "lhand", "lthumb": "lwrist",
    "rclavicle": "thorax", "rhumerus": "rclavicle", "rradius": "rhumerus", "rwrist": "rradius",
    "rhand": "rwrist", "rfingers": "rhand", "rthumb": "rwrist",
}
HDM05 = Layout(
    "hdm05",
    _ACCLAIM_BONES,
    tuple(-1 if b == "root" else _ACCLAIM_BONES.index(_ACCLAIM_PARENT_NAMES[b]) for b in _ACCLAIM_BONES),
    _mirror(_ACCLAIM_BONES),
)
# The paper's simplification (§III-A): 31 -> 23 joints.
HDM05_23, _HDM05_TO_23 = _subset(
    HDM05, "hdm05-23", {"ltoes", "rtoes", "lfingers", "rfingers", "lthumb", "rthumb", "lradius", "rradius"}
)

_KINECT_V1_JOINTS = (
    "hip_center", "spine", "shoulder_center", "head",
    "shoulder_left", "elbow_left", "wrist_left", "hand_left",
    "shoulder_right", "elbow_right", "wrist_right", "hand_right",
    "hip_left", "knee_left", "ankle_left", "foot_left",
    "hip_right", "knee_right", "ankle_right", "foot_right",
)
KINECT_V1 = Layout(
    "kinect-v1",
    _KINECT_V1_JOINTS,
    (-1, 0, 1, 2, 2, 4, 5, 6, 2, 8, 9, 10, 0, 12, 13, 14, 0, 16, 17, 18),
    ((4, 8), (5, 9), (6, 10), (7, 11), (12, 16), (13, 17), (14, 18), (15, 19)),
)

_KINECT_V2_JOINTS = (
    "spine_base", "spine_mid", "neck", "head",
    "shoulder_left", "elbow_left", "wrist_left", "hand_left",
    "shoulder_right", "elbow_right", "wrist_right", "hand_right",
    "hip_left", "knee_left", "ankle_left", "foot_left",
    "hip_right", "knee_right", "ankle_right", "foot_right",
    "spine_shoulder", "hand_tip_left", "thumb_left", "hand_tip_right", "thumb_right",
)
KINECT_V2 = Layout(
    "kinect-v2",
    _KINECT_V2_JOINTS,
    (-1, 0, 20, 2, 20, 4, 5, 6, 20, 8, 9, 10, 0, 12, 13, 14, 0, 16, 17, 18, 1, 7, 6, 11, 10),
    ((4, 8), (5, 9), (6, 10), (7, 11), (12, 16), (13, 17), (14, 18), (15, 19), (21, 23), (22, 24)),
)

# MSR-Action3D's own order (Vemulapalli et al. 2014 body model), 0-based here.
_MSR_JOINTS = (
    "shoulder_left", "shoulder_right", "shoulder_center", "spine", "hip_left", "hip_right", "hip_center",
    "elbow_left", "elbow_right", "wrist_left", "wrist_right", "hand_left", "hand_right",
    "knee_left", "knee_right", "ankle_left", "ankle_right", "foot_left", "foot_right", "head",
)
_MSR_BONES_1BASED = (
    (7, 4), (4, 3), (3, 20), (3, 1), (3, 2), (1, 8), (2, 9), (8, 10), (9, 11), (10, 12), (11, 13),
    (7, 5), (7, 6), (5, 14), (6, 15), (14, 16), (15, 17), (16, 18), (17, 19),
)
_msr_parents = [-1] * 20
for _p, _c in _MSR_BONES_1BASED:
    _msr_parents[_c - 1] = _p - 1
MSR_ACTION3D = Layout(
    "msr-action3d",
    _MSR_JOINTS,
    tuple(_msr_parents),
    ((0, 1), (4, 5), (7, 8), (9, 10), (11, 12), (13, 14), (15, 16), (17, 18)),
)

_COCO_JOINTS = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)
# COCO has no pelvis: the tree is rooted at the left hip, the right hip hangs off it.
COCO_17 = Layout(
    "coco-17",
    _COCO_JOINTS,
    (5, 0, 0, 1, 2, 11, 12, 5, 6, 7, 8, -1, 11, 11, 12, 13, 14),
    ((1, 2), (3, 4), (5, 6), (7, 8), (9, 10), (11, 12), (13, 14), (15, 16)),
)

_BLAZEPOSE_JOINTS = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye", "right_eye_outer",
    "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky", "right_pinky",
    "left_index", "right_index", "left_thumb", "right_thumb", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel", "right_heel",
    "left_foot_index", "right_foot_index",
)
BLAZEPOSE_33 = Layout(
    "blazepose-33",
    _BLAZEPOSE_JOINTS,
    (11, 0, 1, 2, 0, 4, 5, 3, 6, 0, 0, 23, 24, 11, 12, 13, 14, 15, 16, 15, 16, 15, 16,
     -1, 23, 23, 24, 25, 26, 27, 28, 27, 28),
    _mirror(_BLAZEPOSE_JOINTS, "left_", "right_"),
)

LAYOUTS: dict[str, Layout] = {
    layout.name: layout
    for layout in (HDM05, HDM05_23, KINECT_V1, KINECT_V2, MSR_ACTION3D, COCO_17, BLAZEPOSE_33)
}

# (source, target) -> index into the source's joints for each target joint.
MAPPINGS: dict[tuple[str, str], np.ndarray] = {
    ("hdm05", "hdm05-23"): _HDM05_TO_23,
    ("kinect-v2", "kinect-v1"): np.asarray([0, 1, 20, 3, *range(4, 20)], dtype=np.intp),
    ("msr-action3d", "kinect-v1"): np.asarray(
        [6, 3, 2, 19, 0, 7, 9, 11, 1, 8, 10, 12, 4, 13, 15, 17, 5, 14, 16, 18], dtype=np.intp
    ),
    ("blazepose-33", "coco-17"): np.asarray(
        [0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28], dtype=np.intp
    ),
}
MAPPINGS[("kinect-v1", "msr-action3d")] = np.argsort(MAPPINGS[("msr-action3d", "kinect-v1")]).astype(np.intp)


def _into_coco(layout: Layout, head: str, limbs: dict[str, str]) -> np.ndarray:
    """The COCO-17 joints of a body-tracking layout: its ``head`` for the five face points, which such
    layouts do not have, and ``limbs[coco name]`` for the rest."""
    names = layout.joints
    return np.asarray([names.index(head) if k < 5 else names.index(limbs[joint])
                       for k, joint in enumerate(_COCO_JOINTS)], dtype=np.intp)


# Into COCO-17, the camera's layout, so that a model trained on mocap or Kinect data serves `tabow camera`
# (`tabow train --layout coco-17`).  The face points all become the head: the bone-length normaliser then
# learns face bones of length 0 and puts a camera's eyes and ears on its nose, as in training.
_SIDES = ("left", "right")
MAPPINGS[("kinect-v1", "coco-17")] = _into_coco(KINECT_V1, "head", {
    f"{side}_{part}": f"{part}_{side}" for side in _SIDES for part in ("shoulder", "elbow", "wrist", "hip", "knee",
                                                                      "ankle")})
# HDM05: a joint is its bone's end point (the shoulder ends the clavicle, the wrist the wrist bone: the radius
# ends two thirds down the forearm, DESIGN §3).
MAPPINGS[("hdm05", "coco-17")] = _into_coco(HDM05, "head", {
    f"{side}_{coco}": f"{side[0]}{bone}" for side in _SIDES
    for coco, bone in (("shoulder", "clavicle"), ("elbow", "humerus"), ("wrist", "wrist"), ("hip", "hipjoint"),
                       ("knee", "femur"), ("ankle", "tibia"))})
for _source in ("msr-action3d", "kinect-v2"):
    MAPPINGS[(_source, "coco-17")] = MAPPINGS[(_source, "kinect-v1")][MAPPINGS[("kinect-v1", "coco-17")]]
# Shared by every engine and reader of the process: an index array a caller changed would remap everyone's joints.
for _index in MAPPINGS.values():
    _index.setflags(write=False)


def get_layout(name: str) -> Layout:
    """Look up a layout by registry name; raises KeyError naming the known ones."""
    try:
        return LAYOUTS[name]
    except KeyError:
        raise KeyError(f"unknown layout {name!r}; known: {', '.join(sorted(LAYOUTS))}") from None


def mapping(source: str, target: str) -> np.ndarray:
    """Index array mapping ``source`` joints onto ``target`` joints."""
    if source == target:
        return np.arange(get_layout(source).n_joints, dtype=np.intp)
    try:
        return MAPPINGS[(source, target)]
    except KeyError:
        raise KeyError(f"no mapping from layout {source!r} to {target!r}") from None


def reaches(source: str, target: str) -> bool:
    """Whether positions in layout ``source`` can be re-expressed in ``target`` (:func:`convert`); never
    for a name no layout has."""
    return source in LAYOUTS and target in LAYOUTS and (source == target or (source, target) in MAPPINGS)


def convert(positions: np.ndarray, source: str, target: str) -> np.ndarray:
    """Positions ``(..., J_source, 3)`` re-expressed in the ``target`` layout ``(..., J_target, 3)``; raises
    ValueError when ``positions`` are not ``source``'s joints in 3-D."""
    positions = np.asarray(positions)
    joints = get_layout(source).n_joints
    if positions.ndim < 2 or positions.shape[-2:] != (joints, 3):
        raise ValueError(f"positions have shape {positions.shape}; layout {source!r} takes (..., {joints}, 3)")
    return positions[..., mapping(source, target), :]
