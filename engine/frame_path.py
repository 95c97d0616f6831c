"""The engine's per-frame path, compiled: joints in, codeword out (DESIGN §5).

One call per frame does what the batch path does in several array passes:
lost-joint check and fill → bone-length normalisation → pairwise distances →
LPP projection → standardisation (+ velocity) → nearest codeword.  At a few
hundred numbers per frame, a chain of NumPy calls costs more in dispatch than
in arithmetic, so the chain is one numba kernel over preallocated buffers:
no allocation and no Python-level loop per frame.  The batch path
(:meth:`FrameFeaturizer.transform_clip`, :meth:`Codebook.predict`) stays the
reference; the tests hold the two equal.  The path is built from the model's
arrays (:class:`~tabow.models.bundle_file.FrameModel`), not from the fitted
estimators, so a server can load it without scikit-learn.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from tabow.models.bundle_file import FrameModel
from tabow.models.features import pair_indices
from tabow.streamer.layouts import get_layout, mapping

# Kernel status codes (a codeword is >= 0).
NO_SKELETON = -1
LOST_JOINTS = -2

# Rows of the scaling table: standardised pose = (pose - mean) * gain;
# standardised rate = ((pose - previous) * fps - rate_mean) / rate_scale.
_POSE_MEAN, _POSE_GAIN, _RATE_MEAN, _RATE_SCALE = range(4)


@njit(cache=True, nogil=True)
def _gather_checked(joints, index, positions, incoming, max_lost_fraction, have_previous):
    """Map the wire joints onto the model's input layout, filling lost joints from ``positions``.

    Returns 0 (all joints present), 1 (some filled), NO_SKELETON or LOST_JOINTS;
    ``positions`` is only written when the frame is usable.
    """
    n = index.shape[0]
    n_lost = 0
    for j in range(n):
        src = index[j]
        x, y, z = joints[src, 0], joints[src, 1], joints[src, 2]
        incoming[j, 0], incoming[j, 1], incoming[j, 2] = x, y, z
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)) or (x == 0.0 and y == 0.0 and z == 0.0):
            incoming[j, 0] = np.nan
            n_lost += 1
    if n_lost == n:
        return NO_SKELETON
    if n_lost > max_lost_fraction * n or (n_lost > 0 and not have_previous):
        return LOST_JOINTS
    for j in range(n):
        if not np.isnan(incoming[j, 0]):
            positions[j, 0], positions[j, 1], positions[j, 2] = incoming[j, 0], incoming[j, 1], incoming[j, 2]
    return 1 if n_lost else 0


@njit(cache=True, nogil=True)
def _pose_features(positions, bones, reference, pairs, lpp_mean, components, joints_out, distances, pose):
    """LPP pose features of one frame: scaled bones summed down the tree, all joint-pair distances, projected."""
    joints_out[:] = 0.0  # the root sits at the origin: every distance is translation-free
    for b in range(bones.shape[0]):
        child_in, parent_in, child, parent = bones[b, 0], bones[b, 1], bones[b, 2], bones[b, 3]
        vx = positions[child_in, 0] - positions[parent_in, 0]
        vy = positions[child_in, 1] - positions[parent_in, 1]
        vz = positions[child_in, 2] - positions[parent_in, 2]
        norm = np.sqrt(vx * vx + vy * vy + vz * vz)
        # A zero-length bone keeps scale 0 (contributes nothing), as in the batch normaliser.
        scale = reference[b] / norm if norm > 0 else 0.0
        joints_out[child, 0] = joints_out[parent, 0] + vx * scale
        joints_out[child, 1] = joints_out[parent, 1] + vy * scale
        joints_out[child, 2] = joints_out[parent, 2] + vz * scale
    for p in range(pairs.shape[0]):
        a, c = pairs[p, 0], pairs[p, 1]
        dx = joints_out[a, 0] - joints_out[c, 0]
        dy = joints_out[a, 1] - joints_out[c, 1]
        dz = joints_out[a, 2] - joints_out[c, 2]
        distances[p] = np.sqrt(dx * dx + dy * dy + dz * dz) - lpp_mean[p]
    pose[:] = 0.0
    for p in range(components.shape[0]):
        weight = distances[p]
        for k in range(components.shape[1]):
            pose[k] += weight * components[p, k]


@njit(cache=True, nogil=True)
def _standardised(pose, previous, have_previous, fps, scaling, velocity, features):
    """Standardised features of the frame; with ``velocity``, the rate since the previous usable frame too."""
    d = pose.shape[0]
    for k in range(d):
        features[k] = (pose[k] - scaling[_POSE_MEAN, k]) * scaling[_POSE_GAIN, k]
    if velocity:
        for k in range(d):
            rate = (pose[k] - previous[k]) * fps if have_previous else 0.0
            features[d + k] = (rate - scaling[_RATE_MEAN, k]) / scaling[_RATE_SCALE, k]
            previous[k] = pose[k]


@njit(cache=True, nogil=True)
def _nearest(features, centers_t, half_sq_norms, scores):
    """Index of the nearest centre: argmin ½‖c‖² − c·x (ties to the lowest index, as NumPy's argmin)."""
    scores[:] = half_sq_norms
    for j in range(centers_t.shape[0]):
        x = features[j]
        for k in range(centers_t.shape[1]):
            scores[k] -= centers_t[j, k] * x
    best = 0
    for k in range(1, scores.shape[0]):
        if scores[k] < scores[best]:
            best = k
    return best


@njit(cache=True, nogil=True)
def _frame_code(joints, index, max_lost_fraction, fps, positions, incoming, previous, flags, work,
                bones, reference, pairs, lpp_mean, components, scaling, velocity, centers_t, half_sq_norms):
    status = _gather_checked(joints, index, positions, incoming, max_lost_fraction, flags[0] == 1)
    if status < 0:
        return status
    flags[0] = 1
    flags[2] = status
    n_joints, n_pairs, d = reference.shape[0] + 1, pairs.shape[0], components.shape[1]
    joints_out = work[:3 * n_joints].reshape(n_joints, 3)
    offset = 3 * n_joints
    distances = work[offset:offset + n_pairs]
    offset += n_pairs
    pose = work[offset:offset + d]
    offset += d
    features = work[offset:offset + centers_t.shape[0]]
    offset += centers_t.shape[0]
    scores = work[offset:offset + centers_t.shape[1]]
    _pose_features(positions, bones, reference, pairs, lpp_mean, components, joints_out, distances, pose)
    _standardised(pose, previous, flags[1] == 1, fps, scaling, velocity, features)
    flags[1] = 1
    return _nearest(features, centers_t, half_sq_norms, scores)


class FramePath:
    """The compiled per-frame path of one model, shared by all its streams.

    Parameters
    ----------
    model : FrameModel
        The arrays of the per-frame pipeline (``ModelBundle.frame_model()``,
        ``LiveModel.frame``, or ``FrameModel.of(featurizer, codebook)``).
    """

    def __init__(self, model: FrameModel) -> None:
        unsupported = {"body_components": model.body_components, "velocity_span_s": model.velocity_span_s}
        if any(unsupported.values()):
            raise ValueError(f"the live frame path computes pose distances and frame-to-frame velocity only; "
                             f"this model also uses {unsupported}")
        self.input_layout = model.input_layout
        self.n_input_joints = get_layout(self.input_layout).n_joints
        self.n_words = model.n_words
        self.velocity = bool(model.velocity)
        simplified = mapping(self.input_layout, model.layout)
        bones = get_layout(model.layout).bones()
        parent, child = bones[:, 0], bones[:, 1]
        self._bones = np.ascontiguousarray(np.stack([simplified[child], simplified[parent], child, parent], axis=1),
                                           dtype=np.int64)
        self._reference = np.ascontiguousarray(np.asarray(model.bone_lengths)[child], dtype=np.float64)
        n_joints = len(simplified)
        self._pairs = np.ascontiguousarray(np.stack(pair_indices(n_joints), axis=1), dtype=np.int64)
        self._lpp_mean = np.ascontiguousarray(model.lpp_mean, dtype=np.float64)
        self._components = np.ascontiguousarray(model.lpp_components, dtype=np.float64)
        d = self._components.shape[1]
        mean, scale = model.feature_mean, model.feature_scale
        rate_mean, rate_scale = (mean[d:], scale[d:]) if self.velocity else (np.zeros(d), np.ones(d))
        self._scaling = np.ascontiguousarray(np.stack([mean[:d], 1.0 / scale[:d], rate_mean, rate_scale]))
        centers = np.asarray(model.centers, dtype=np.float64)
        self._centers_t = np.ascontiguousarray(centers.T)
        self._half_sq_norms = 0.5 * np.einsum("kd,kd->k", centers, centers)
        self._check_shapes(n_joints, centers)
        self._work_size = 3 * n_joints + len(self._pairs) + d + centers.shape[1] + centers.shape[0]
        self._model = (self._bones, self._reference, self._pairs, self._lpp_mean, self._components,
                       self._scaling, self.velocity, self._centers_t, self._half_sq_norms)

    def _check_shapes(self, n_joints: int, centers: np.ndarray) -> None:
        """The kernel does not bounds-check, so every array it indexes must agree here, once."""
        n_pairs, d = self._components.shape
        n_features = 2 * d if self.velocity else d
        problems = []
        if len(self._bones) != n_joints - 1 or len(self._reference) != n_joints - 1:
            problems.append(f"{len(self._bones)} bones and {len(self._reference)} bone lengths for {n_joints} joints")
        if self._bones.size and (self._bones.min() < 0 or self._bones[:, :2].max() >= self.n_input_joints
                                 or self._bones[:, 2:].max() >= n_joints):
            problems.append("bone joint indices outside the layouts")
        if n_pairs != len(self._pairs) or self._lpp_mean.shape != (n_pairs,):
            problems.append(f"LPP of {n_pairs} rows and mean {self._lpp_mean.shape} for {len(self._pairs)} joint pairs")
        if centers.ndim != 2 or centers.shape[1] != n_features:
            problems.append(f"codebook centres {centers.shape} for {n_features} features")
        if not np.all(np.isfinite(self._scaling)) or not np.all(self._scaling[_RATE_SCALE] > 0):
            problems.append("feature scaling not finite and positive")
        if problems:
            raise ValueError(f"model parts of layout {self.input_layout!r} do not fit together: " + "; ".join(problems))

    def new_state(self) -> "FrameState":
        """Per-stream buffers: the last usable positions, the previous pose, flags and scratch space."""
        d = self._components.shape[1]
        return FrameState(
            positions=np.zeros((self.n_input_joints, 3)),
            incoming=np.zeros((self.n_input_joints, 3)),
            previous=np.zeros(d),
            flags=np.zeros(3, dtype=np.int64),
            work=np.zeros(self._work_size),
        )

    def code(self, joints: np.ndarray, index: np.ndarray, state: "FrameState", fps: float,
             max_lost_fraction: float) -> int:
        """Codeword of one frame, or ``NO_SKELETON`` / ``LOST_JOINTS``.

        Parameters
        ----------
        joints : ndarray, shape (J_wire, 3), float32
            The frame as received, in its own layout.
        index : ndarray, shape (n_input_joints,), int64
            Wire joint of each of the model's input joints (``mapping``).
        state : FrameState
            The stream's; updated in place (``state.filled`` tells whether
            lost joints were filled).
        fps : float
            The stream's frame rate (velocity is per second).
        max_lost_fraction : float
            A frame with more lost joints (NaN, inf or exactly zero) than this
            share is unusable; one with fewer takes them from the previous
            usable frame.
        """
        return _frame_code(joints, index, max_lost_fraction, fps, state.positions, state.incoming,
                           state.previous, state.flags, state.work, *self._model)


    def stages(self, joints: np.ndarray, index: np.ndarray, state: "FrameState", fps: float,
               max_lost_fraction: float) -> dict[str, Callable[[], object]]:
        """Each stage of :meth:`code` as its own call on ``state``'s buffers, for ``tabow bench``.

        Run one after another (after one :meth:`code` of the same frame), they redo that
        frame; each pays a kernel call of its own, so their sum exceeds :meth:`code`.
        """
        bones, reference, pairs, lpp_mean, components, scaling, velocity, centers_t, half_sq_norms = self._model
        n_joints, n_pairs, d = len(reference) + 1, len(pairs), components.shape[1]
        work = state.work
        joints_out = work[:3 * n_joints].reshape(n_joints, 3)
        distances = work[3 * n_joints:3 * n_joints + n_pairs]
        pose = work[3 * n_joints + n_pairs:3 * n_joints + n_pairs + d]
        features = work[3 * n_joints + n_pairs + d:3 * n_joints + n_pairs + d + len(centers_t)]
        scores = work[3 * n_joints + n_pairs + d + len(centers_t):]
        return {
            "validate + map joints": lambda: _gather_checked(joints, index, state.positions, state.incoming,
                                                             max_lost_fraction, True),
            "pose features (normalise, distances, project)": lambda: _pose_features(
                state.positions, bones, reference, pairs, lpp_mean, components, joints_out, distances, pose),
            "standardise + velocity": lambda: _standardised(pose, state.previous, True, fps, scaling, velocity,
                                                            features),
            "codeword": lambda: _nearest(features, centers_t, half_sq_norms, scores),
        }


@dataclass
class FrameState:
    """One stream's buffers for :class:`FramePath` (flags: has positions, has previous pose, last filled)."""

    positions: np.ndarray
    incoming: np.ndarray
    previous: np.ndarray
    flags: np.ndarray
    work: np.ndarray

    @property
    def filled(self) -> bool:
        """Whether the last usable frame had lost joints filled in."""
        return bool(self.flags[2])

    def reset(self) -> None:
        """Forget the previous frame (a new stream, or a restart)."""
        self.flags[:] = 0
