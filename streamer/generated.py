"""Parametric skeleton motion: actions as joint-rotation trajectories through forward kinematics.

Generated motion feeds tests and the no-data demo; it never stands in for real
data in a reported number.  Every action is a set of joint-rotation terms
(``offset + amplitude * shape(phase)`` on one axis of one joint) added on top of
an idle stance and applied through forward kinematics over a layout's parent
tree, so bone lengths stay exactly constant within a performer.  Layouts are
data: a :class:`Rig` gives rest offsets for the centre and left joints (right
joints are mirrored through the layout's mirror pairs) and names the joints
that play each role; layouts without a rig of their own are reached through a
joint mapping from one that has one (``msr-action3d`` from ``kinect-v1``,
``hdm05-23`` from ``hdm05``).

Frames: the body frame has x to the performer's left, y up and z forward.  The
world frame is y up with the floor at y = 0 and a camera at the origin looking
along +z; performers stand 2-3.5 m away, roughly facing the camera.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .clip import Clip
from .layouts import MAPPINGS, Layout, get_layout

IDLE = "idle"
_AXES = {"x": 0, "y": 1, "z": 2}
_SHAPES = ("sin", "cos", "raise", "pulse", "bounce")


@dataclass(frozen=True)
class Rig:
    """Rest pose and joint roles of one layout, for a reference 1.75 m performer.

    Attributes
    ----------
    layout : str
        Layout registry name.
    offsets : dict of str to (float, float, float)
        Rest offset (metres, body frame) of each centre or left joint from its
        parent; right joints mirror their left partner (x negated).
    roles : dict of str to str
        Role (``"spine"``, ``"l_shoulder"``, ...) to the joint whose rotation
        moves that body part; ``r_`` roles mirror the ``l_`` ones.
    feet : tuple of str
        Left-foot joints; the lowest foot joint of a frame rests on the floor.
    head : str
        The head joint.
    """

    layout: str
    offsets: dict[str, tuple[float, float, float]]
    roles: dict[str, str]
    feet: tuple[str, ...]
    head: str


@dataclass(frozen=True)
class Term:
    """One rotation term: ``offset + amplitude * shape(phase - lag)`` radians about ``axis`` of ``role``.

    Angles follow the left-side convention (positive ``z`` lifts a left limb
    outwards); on ``r_`` roles the ``y`` and ``z`` angles are negated so that
    mirrored actions are written once.
    """

    role: str
    axis: str
    offset: float
    amplitude: float = 0.0
    shape: str = "sin"
    lag: float = 0.0


@dataclass(frozen=True)
class ActionSpec:
    """An action: its cycle period, rotation terms and vertical hop (metres, with its shape)."""

    name: str
    period_s: float
    terms: tuple[Term, ...]
    hop_m: float = 0.0
    hop_shape: str = "bounce"


def _both(role: str, axis: str, offset: float, amplitude: float = 0.0, shape: str = "sin",
          lag: float = 0.0) -> tuple[Term, Term]:
    """The same term on the left and the right limb."""
    return tuple(Term(side + role, axis, offset, amplitude, shape, lag) for side in ("l_", "r_"))


# Bone lengths follow the medians of real MSRC-12 Kinect skeletons (Kinect's joints sit inside the body).
_KINECT_V1_RIG = Rig(
    layout="kinect-v1",
    offsets={
        "hip_center": (0.0, 0.0, 0.0), "spine": (0.0, 0.10, -0.01), "shoulder_center": (0.0, 0.36, 0.0),
        "head": (0.0, 0.17, 0.02), "shoulder_left": (0.17, -0.05, 0.0), "elbow_left": (0.0, -0.25, 0.0),
        "wrist_left": (0.0, -0.23, 0.0), "hand_left": (0.0, -0.08, 0.0), "hip_left": (0.08, -0.07, 0.0),
        "knee_left": (0.0, -0.46, 0.0), "ankle_left": (0.0, -0.39, 0.0), "foot_left": (0.0, -0.05, 0.10),
    },
    roles={
        "spine": "spine", "l_shoulder": "shoulder_left", "l_elbow": "elbow_left", "l_wrist": "wrist_left",
        "l_hip": "hip_left", "l_knee": "knee_left", "l_ankle": "ankle_left",
    },
    feet=("ankle_left", "foot_left"),
    head="head",
)
# Acclaim joints are bone end points: "lclavicle" is the shoulder, "lhumerus" the elbow.
_HDM05_RIG = Rig(
    layout="hdm05",
    offsets={
        "root": (0.0, 0.0, 0.0), "lhipjoint": (0.09, -0.07, 0.0), "lfemur": (0.0, -0.42, 0.0),
        "ltibia": (0.0, -0.41, 0.0), "lfoot": (0.0, -0.05, 0.13), "ltoes": (0.0, 0.0, 0.05),
        "lowerback": (0.0, 0.10, -0.01), "upperback": (0.0, 0.12, 0.0), "thorax": (0.0, 0.13, 0.0),
        "lowerneck": (0.0, 0.10, 0.0), "upperneck": (0.0, 0.06, 0.01), "head": (0.0, 0.08, 0.01),
        "lclavicle": (0.17, 0.08, 0.0), "lhumerus": (0.0, -0.28, 0.0), "lradius": (0.0, -0.125, 0.0),
        "lwrist": (0.0, -0.125, 0.0), "lhand": (0.0, -0.08, 0.0), "lfingers": (0.0, -0.04, 0.0),
        "lthumb": (0.0, -0.04, 0.03),
    },
    roles={
        "spine": "lowerback", "l_shoulder": "lclavicle", "l_elbow": "lhumerus", "l_wrist": "lwrist",
        "l_hip": "lhipjoint", "l_knee": "lfemur", "l_ankle": "ltibia",
    },
    feet=("ltibia", "lfoot", "ltoes"),
    head="head",
)
RIGS: dict[str, Rig] = {rig.layout: rig for rig in (_KINECT_V1_RIG, _HDM05_RIG)}

# Always present under every action: a relaxed stance with slow sway.
_IDLE_SPEC = ActionSpec(IDLE, 4.0, (
    Term("spine", "z", 0.0, 0.025, "sin"), Term("spine", "x", 0.02, 0.02, "cos"),
    *_both("shoulder", "z", 0.08, 0.03, "sin"), *_both("elbow", "x", -0.15, 0.05, "cos"),
    *_both("knee", "x", 0.05),
))
_ACTION_SPECS = (
    ActionSpec("wave-right", 0.7, (
        Term("r_shoulder", "z", 2.3), Term("r_shoulder", "x", -0.3),
        Term("r_elbow", "z", 0.3, 0.5, "sin"), Term("r_wrist", "z", 0.0, 0.3, "sin", 0.1),
    )),
    ActionSpec("punch", 1.0, (
        Term("r_shoulder", "x", -0.6, -0.9, "pulse"), Term("r_shoulder", "z", 0.25),
        Term("r_elbow", "x", -2.0, 1.9, "pulse"), Term("l_shoulder", "x", -0.6), Term("l_elbow", "x", -2.0),
        Term("spine", "y", 0.0, -0.25, "pulse"),
    )),
    ActionSpec("squat", 2.2, (
        *_both("hip", "x", 0.0, -1.5, "raise"), *_both("knee", "x", 0.0, 2.1, "raise"),
        *_both("ankle", "x", 0.0, -0.6, "raise"), Term("spine", "x", 0.0, 0.5, "raise"),
        *_both("shoulder", "x", 0.0, -1.4, "raise", 0.05),
    )),
    ActionSpec("jumping-jack", 1.3, (
        *_both("shoulder", "z", 0.0, 2.7, "raise"), *_both("hip", "z", 0.0, 0.3, "raise"),
    ), hop_m=0.07),
    ActionSpec("kick-left", 1.6, (
        Term("l_hip", "x", 0.0, -1.4, "pulse"), Term("l_knee", "x", 0.0, 1.6, "raise"),
        Term("l_knee", "x", 0.0, -1.5, "pulse"), Term("r_knee", "x", 0.0, 0.15, "raise"),
        *_both("shoulder", "z", 0.0, 0.5, "raise"), Term("spine", "x", 0.0, -0.2, "pulse"),
    )),
    ActionSpec("arm-circle", 1.6, (
        *_both("shoulder", "z", 1.5, 0.45, "cos"), *_both("shoulder", "x", 0.0, 0.45, "sin"),
    )),
    ActionSpec("bow", 2.5, (
        Term("spine", "x", 0.0, 1.1, "raise"), *_both("shoulder", "x", 0.0, -0.8, "raise", 0.03),
        *_both("knee", "x", 0.0, 0.1, "raise"),
    )),
)
SPECS: dict[str, ActionSpec] = {spec.name: spec for spec in (*_ACTION_SPECS, _IDLE_SPEC)}
ACTIONS: tuple[str, ...] = tuple(spec.name for spec in _ACTION_SPECS)

_SCALE_RANGE = (0.8, 1.2)
_PROPORTION_SD = 0.05
_RAMP_S = 0.6
_SUPPORT_SOFTNESS_M = 0.02
_DROPOUT_RUN_S = 0.2
_DEFAULT_CAST = 4


@dataclass(frozen=True)
class _Skeleton:
    """A rig resolved against its layout: index arrays the kinematics need."""

    layout: Layout
    offsets: np.ndarray  # (J, 3) rest offsets of the reference performer
    levels: tuple[np.ndarray, ...]  # joints grouped by tree depth, root level first
    roles: dict[str, int]
    mirror: np.ndarray  # (J,) index of each joint's mirror partner (itself for centre joints)
    feet: np.ndarray
    head: int


def _resolve(rig: Rig) -> _Skeleton:
    layout = get_layout(rig.layout)
    mirror = np.arange(layout.n_joints)
    for a, b in layout.mirror:
        mirror[a], mirror[b] = b, a
    offsets = np.full((layout.n_joints, 3), np.nan)
    for name, offset in rig.offsets.items():
        j = layout.index(name)
        offsets[j] = offset
        offsets[mirror[j]] = (-offset[0], offset[1], offset[2]) if mirror[j] != j else offset
    missing = [layout.joints[j] for j in np.flatnonzero(np.isnan(offsets[:, 0]))]
    if missing:
        raise ValueError(f"rig {rig.layout}: no rest offset for joints {missing}")
    roles = {}
    for role, name in rig.roles.items():
        roles[role] = layout.index(name)
        if role.startswith("l_"):
            roles["r_" + role[2:]] = int(mirror[layout.index(name)])
    depth = np.zeros(layout.n_joints, dtype=int)
    for j in layout.topological_order()[1:]:
        depth[j] = depth[layout.parents[j]] + 1
    levels = tuple(np.flatnonzero(depth == d) for d in range(depth.max() + 1))
    feet = np.asarray([layout.index(f) for f in rig.feet])
    return _Skeleton(layout, offsets, levels, roles, mirror, np.concatenate([feet, mirror[feet]]),
                     layout.index(rig.head))


def _rig_for(layout: str) -> tuple[Rig, np.ndarray | None]:
    """The rig generating ``layout`` and the joint mapping onto it (None when the rig is the layout's own)."""
    get_layout(layout)
    if layout in RIGS:
        return RIGS[layout], None
    for (source, target), index in MAPPINGS.items():
        if target == layout and source in RIGS:
            return RIGS[source], index
    raise ValueError(f"no generator rig reaches layout {layout!r}; rigs: {sorted(RIGS)}, "
                     f"plus layouts mapped from them")


def _wobble(rng: np.random.Generator, t: np.ndarray, n: int = 3, max_hz: float = 0.4) -> np.ndarray:
    """A smooth random signal within [-1, 1]: the mean of a few slow sinusoids."""
    freqs = rng.uniform(0.05, max_hz, n)
    phases = rng.uniform(0, 2 * np.pi, n)
    return np.sin(2 * np.pi * freqs * t[:, None] + phases).mean(axis=1)


def _shape_values(phase: np.ndarray) -> np.ndarray:
    """All waveforms of :data:`_SHAPES` at ``phase`` (cycles): shape (len(_SHAPES), *phase.shape)."""
    s, c = np.sin(2 * np.pi * phase), np.cos(2 * np.pi * phase)
    up = (1 - c) / 2
    return np.stack([s, c, up, up**3, np.abs(s)])


def _envelope(n: int, fps: float) -> np.ndarray:
    """Weight rising smoothly from 0 to 1 over the first and falling over the last ramp of ``n`` frames."""
    t = np.arange(n) / fps
    ramp = min(_RAMP_S, n / fps / 4)
    edge = np.clip(np.minimum(t, t[-1] - t) / ramp, 0, 1)
    return edge * edge * (3 - 2 * edge)


class MotionGenerator:
    """Seeded generator of labelled skeleton clips and continuous streams.

    Parameters
    ----------
    layout : str
        Output layout: ``"kinect-v1"``, ``"hdm05"`` or a layout mapped from one
        of them (``"hdm05-23"``, ``"msr-action3d"``).
    fps : float
        Frame rate of the generated clips.
    noise : float
        Standard deviation (metres) of Gaussian sensor noise added to every coordinate.
    dropout : float
        Expected fraction of frames lost, in runs of about 0.2 s, as a Kinect
        losing tracking; lost frames are filled per ``dropout_fill`` and marked
        False in ``valid``.
    seed : int
        Seed of the numpy Generator; equal seeds and calls give equal output.
    dropout_fill : {"zero", "nan"}
        What a lost frame holds.
    """

    def __init__(self, layout: str = "kinect-v1", fps: float = 30.0, noise: float = 0.005,
                 dropout: float = 0.0, seed: int = 0, dropout_fill: str = "zero"):
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be positive, got {fps}")
        if not (noise >= 0):
            raise ValueError(f"noise must be >= 0, got {noise}")
        if not (0 <= dropout < 1):
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        if dropout_fill not in ("zero", "nan"):
            raise ValueError(f"dropout_fill must be 'zero' or 'nan', got {dropout_fill!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a whole number >= 0 (the motion is reproducible from it), got {seed!r}")
        rig, self._to_layout = _rig_for(layout)
        self.layout, self.fps, self.noise, self.dropout, self.seed = layout, float(fps), noise, dropout, seed
        self.dropout_fill = dropout_fill
        self._skeleton = _resolve(rig)
        self._rng = np.random.default_rng(seed)
        # Clips made so far: each clip's source id counts them, so no two of a generator's clips share one.
        self._n_clips = 0

    # -- performers ---------------------------------------------------------

    def performer(self, subject: str) -> np.ndarray:
        """Bone offsets ``(J_rig, 3)`` of ``subject``'s body: overall scale and per-bone proportions.

        The body depends only on the seed and the subject name, so a subject
        keeps its bone lengths across clips and streams.
        """
        sk = self._skeleton
        rng = np.random.default_rng([self.seed, zlib.crc32(subject.encode())])
        scale = rng.uniform(*_SCALE_RANGE)
        proportion = np.clip(1 + _PROPORTION_SD * rng.standard_normal(len(sk.offsets)), 0.85, 1.15)
        left = np.minimum(np.arange(len(sk.mirror)), sk.mirror)
        return sk.offsets * scale * proportion[left, None]

    def _pick_subject(self) -> str:
        return f"s{self._rng.integers(1, _DEFAULT_CAST + 1)}"

    # -- motion -------------------------------------------------------------

    def _action_angles(self, spec: ActionSpec, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Joint Euler angles ``(n, J, 3)`` and hop ``(n,)`` of one performance, before blending."""
        rng = self._rng
        t = np.arange(n) / self.fps
        speed = rng.uniform(0.8, 1.25) * (1 + 0.15 * _wobble(rng, t))
        phase = rng.uniform(0, 0.15) + np.concatenate([[0.0], np.cumsum(speed[:-1])]) / (self.fps * spec.period_s)
        k = len(spec.terms)
        lag = np.asarray([term.lag for term in spec.terms]) + 0.02 * rng.standard_normal(k)
        gain = (1 + 0.08 * rng.standard_normal(k)) * (1 + 0.08 * _wobble(rng, t))[:, None]
        shape = np.asarray([_SHAPES.index(term.shape) for term in spec.terms])
        waves = _shape_values(phase[:, None] - lag)[shape, :, np.arange(k)].T
        offset = np.asarray([term.offset for term in spec.terms])
        amplitude = np.asarray([term.amplitude for term in spec.terms])
        values = offset * (1 + 0.05 * rng.standard_normal(k)) + amplitude * gain * waves
        hop = spec.hop_m * _shape_values(phase)[_SHAPES.index(spec.hop_shape)]
        return (values @ self._scatter(spec)).reshape(n, -1, 3), hop

    def _scatter(self, spec: ActionSpec) -> np.ndarray:
        """``(terms, J * 3)`` matrix taking term values onto joint axes (terms on one axis add; right y/z mirrored)."""
        sk = self._skeleton
        scatter = np.zeros((len(spec.terms), len(sk.offsets) * 3))
        for i, term in enumerate(spec.terms):
            axis = _AXES[term.axis]
            scatter[i, sk.roles[term.role] * 3 + axis] = -1.0 if term.role.startswith("r_") and axis != 0 else 1.0
        return scatter

    def _forward_kinematics(self, bones: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """Body-frame positions ``(T, J, 3)`` of the root-centred skeleton with local rotations ``angles``."""
        sk = self._skeleton
        n, j = angles.shape[:2]
        local = Rotation.from_euler("ZXY", angles[..., [2, 0, 1]].reshape(-1, 3)).as_matrix().reshape(n, j, 3, 3)
        parents = np.asarray(sk.layout.parents)
        world = np.empty_like(local)
        positions = np.zeros((n, j, 3))
        world[:, sk.levels[0]] = local[:, sk.levels[0]]
        for level in sk.levels[1:]:
            up = parents[level]
            positions[:, level] = positions[:, up] + np.einsum("tkab,kb->tka", world[:, up], bones[level])
            world[:, level] = world[:, up] @ local[:, level]
        return positions

    def _render(self, subject: str, angles: np.ndarray, hop: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World positions ``(T, J_out, 3)`` float32 and ``valid`` ``(T,)`` of one performance."""
        rng = self._rng
        bones = self.performer(subject)
        body = self._plant_feet(self._forward_kinematics(bones, angles),
                                self._forward_kinematics(bones, np.zeros((1, *angles.shape[1:])))[0])
        body[..., 1] += hop[:, None]
        heading = np.pi + rng.uniform(-0.4, 0.4)
        place = np.array([rng.uniform(-0.6, 0.6), 0.0, rng.uniform(2.0, 3.5)])
        t = np.arange(len(angles)) / self.fps
        sway = 0.03 * np.stack([_wobble(rng, t, max_hz=0.2), np.zeros_like(t), _wobble(rng, t, max_hz=0.2)], 1)
        turn = Rotation.from_rotvec([0.0, heading, 0.0]).as_matrix()
        positions = body @ turn.T + place + sway[:, None]
        positions += self.noise * rng.standard_normal(positions.shape)
        valid = ~self._dropped(len(positions))
        positions[~valid] = 0.0 if self.dropout_fill == "zero" else np.nan
        if self._to_layout is not None:
            positions = positions[:, self._to_layout]
        return positions.astype(np.float32), valid

    def _plant_feet(self, body: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Translate each frame so the lowest foot touches the floor and the supporting feet stay put.

        The support is a soft minimum over the foot joints' heights, so the
        anchor glides rather than jumps when the weight passes from one foot
        to the other.
        """
        feet = self._skeleton.feet
        height = body[:, feet, 1]
        support = np.exp(-(height - height.min(axis=1, keepdims=True)) / _SUPPORT_SOFTNESS_M)
        support /= support.sum(axis=1, keepdims=True)
        drift = np.einsum("tf,tfc->tc", support, rest[feet] - body[:, feet])
        drift[:, 1] = -height.min(axis=1)
        return body + drift[:, None]

    def _dropped(self, n: int) -> np.ndarray:
        """Frames lost to tracking failures: runs with geometric lengths covering ``dropout`` of the frames."""
        if self.dropout == 0:
            return np.zeros(n, dtype=bool)
        run = max(1.0, _DROPOUT_RUN_S * self.fps)
        starts = self._rng.random(n) < self.dropout / (run * (1 - self.dropout))
        lengths = self._rng.geometric(1 / run, n)
        frames = np.arange(n)
        reach = np.maximum.accumulate(np.where(starts, frames + lengths, 0))
        return frames < reach

    def _frames_for(self, spec: ActionSpec, duration_s: float | None, repetitions: int | None) -> int:
        if duration_s is None:
            reps = self._rng.integers(2, 5) if repetitions is None else repetitions
            if reps < 1:
                raise ValueError(f"repetitions must be >= 1, got {reps}")
            duration_s = reps * spec.period_s + 2 * _RAMP_S
        n = int(round(duration_s * self.fps))
        if n < 2:
            raise ValueError(f"duration_s={duration_s} gives {n} frames at {self.fps} fps; need at least 2")
        return n

    def _idle_angles(self, n: int) -> np.ndarray:
        return self._action_angles(SPECS[IDLE], n)[0]

    # -- public -------------------------------------------------------------

    def clip(self, action: str, duration_s: float | None = None, subject: str | None = None,
             repetitions: int | None = None) -> Clip:
        """One labelled performance of ``action``.

        Parameters
        ----------
        action : str
            One of :data:`ACTIONS`, or ``"idle"``.
        duration_s : float, optional
            Length in seconds; by default ``repetitions`` cycles plus a ramp in and out.
        subject : str, optional
            Performer name (its body follows from the seed and the name); by
            default one of ``s1`` .. ``s4``.
        repetitions : int, optional
            Number of cycles when ``duration_s`` is not given; by default 2-4.

        Returns
        -------
        Clip
            positions ``(T, J, 3)`` float32 in the generator's layout, ``label``
            = action, ``subject`` set, ``valid`` ``(T,)``, ``source``
            ``generated:seed=<seed>:<action>:<subject>:<n>``, the generator's n-th clip (an id no other
            clip of it shares).
        """
        spec = self._spec(action)
        subject = self._pick_subject() if subject is None else subject
        n = self._frames_for(spec, duration_s, repetitions)
        angles, hop = self._action_angles(spec, n)
        weight = _envelope(n, self.fps)
        if action != IDLE:
            angles = self._idle_angles(n) + weight[:, None, None] * angles
        positions, valid = self._render(subject, angles, weight * hop)
        self._n_clips += 1
        return Clip(positions, self.fps, self.layout, label=action, subject=subject,
                    source=f"generated:seed={self.seed}:{action}:{subject}:{self._n_clips}", valid=valid)

    def library(self, n_per_class: int = 10, n_subjects: int = 4) -> list[Clip]:
        """``n_per_class`` clips of every action in :data:`ACTIONS`, performers ``s1`` .. ``s<n_subjects>`` in turn."""
        if n_per_class < 1 or n_subjects < 1:
            raise ValueError(f"n_per_class and n_subjects must be >= 1, got {n_per_class}, {n_subjects}")
        return [self.clip(action, subject=f"s{i % n_subjects + 1}") for action in ACTIONS for i in range(n_per_class)]

    def stream(self, actions: Sequence[str] | None = None, n_segments: int = 8,
               idle_s: tuple[float, float] = (0.5, 1.5)) -> Clip:
        """A continuous recording of one performer: idle gaps and action segments blended smoothly.

        Parameters
        ----------
        actions : sequence of str, optional
            The actions performed, in order; by default ``n_segments`` drawn at random from :data:`ACTIONS`.
        n_segments : int
            Number of segments when ``actions`` is not given.
        idle_s : (float, float)
            Range of the idle gap (seconds) before every segment and after the last.

        Returns
        -------
        Clip
            ``label`` '' and ``frame_labels`` ``(T,)`` holding each frame's
            action, '' for idle.  A segment's frames, ramps included, carry its label.
        """
        if actions is None:
            actions = [ACTIONS[i] for i in self._rng.integers(len(ACTIONS), size=n_segments)]
        unknown = [a for a in actions if a not in ACTIONS]
        if unknown:
            raise ValueError(f"stream actions {unknown} are not among {', '.join(ACTIONS)}")
        specs = [SPECS[a] for a in actions]
        low, high = idle_s
        if not 0 <= low <= high:
            raise ValueError(f"idle_s must be (low, high) with 0 <= low <= high, got {idle_s}")
        gaps = np.round(self._rng.uniform(low, high, len(specs) + 1) * self.fps).astype(int)
        lengths = [self._frames_for(spec, None, None) for spec in specs]
        starts = np.cumsum(gaps[:-1] + np.concatenate([[0], lengths[:-1]]).astype(int))
        total = int(gaps.sum() + sum(lengths))
        angles, hop = self._idle_angles(total), np.zeros(total)
        labels = np.full(total, "", dtype=f"<U{max([1, *map(len, actions)])}")
        for spec, start, n in zip(specs, starts, lengths):
            part, part_hop = self._action_angles(spec, n)
            weight = _envelope(n, self.fps)
            angles[start:start + n] += weight[:, None, None] * part
            hop[start:start + n] = weight * part_hop
            labels[start:start + n] = spec.name
        subject = self._pick_subject()
        positions, valid = self._render(subject, angles, hop)
        return Clip(positions, self.fps, self.layout, subject=subject, source=f"generated:seed={self.seed}:stream",
                    valid=valid, frame_labels=labels)

    @staticmethod
    def _spec(action: str) -> ActionSpec:
        try:
            return SPECS[action]
        except KeyError:
            raise ValueError(f"unknown action {action!r}; known: {', '.join(ACTIONS)} (and {IDLE!r})") from None
