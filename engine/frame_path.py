"""The engine's per-frame path, compiled: joints in, codeword out (DESIGN §5).

One call per frame does what the batch path does in several array passes:
lost-joint check and fill → bone-length normalisation → pairwise distances →
LPP projection (+ body-frame and heading-frame joints, each PCA-projected) →
standardisation (+ velocity over a span of frames kept in a per-stream ring,
+ acceleration, the velocity's own rate over the same span) → nearest codeword.  At a few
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

from tabow.models.body import DEGENERATE_AXIS, WORLD_UP, body_frame_joints, world_up
from tabow.models.bundle_file import FrameModel
from tabow.models.features import output_columns, pair_indices, velocity_span_frames
from tabow.models.lost_joints import fill_bones, gather_checked
from tabow.streamer.layouts import get_layout
from tabow.streamer.protocol import MAX_COORD_M, MAX_FPS


# The velocity span's history is sized for the fastest stream the protocol accepts, so a stream
# changing its frame rate never needs a larger one; a direct caller going faster gets the span
# cut to this many frames.
MAX_SPAN_FPS = MAX_FPS

# The confidences of a frame that carries none: every joint is rated by its coordinates alone.
_NO_CONF = np.zeros(0, dtype=np.float32)
# The code of a frame with a finite coordinate beyond the wire protocol's limit (the decoder refuses it; frames
# built in Python meet it here: a loop over the joints before gathering them, timed at no measurable cost).
BEYOND_LIMIT = -3

# Entries of FrameState.flags.
_N_SEEN, _FILLED = range(2)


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
def _position_block(joints_out, axes, up, mean, basis, degenerate_axis, block):
    """Body-frame (``up`` empty) or heading-frame (``up`` the world vertical) block of one frame, PCA-projected.

    As :func:`tabow.models.body.body_frame` on the batch normaliser's output (which keeps the
    root in place where ``joints_out`` has it at the origin; both frames are translation-free).
    A degenerate frame gets the PCA centre, 0, as in the batch featurizer.
    """
    block[:] = 0.0
    if basis.shape[1] == 0:
        return
    left_hip, right_hip, left_shoulder, right_shoulder = axes[0], axes[1], axes[2], axes[3]
    ox = 0.5 * (joints_out[left_hip, 0] + joints_out[right_hip, 0])
    oy = 0.5 * (joints_out[left_hip, 1] + joints_out[right_hip, 1])
    oz = 0.5 * (joints_out[left_hip, 2] + joints_out[right_hip, 2])
    if up.shape[0] == 3:
        ux, uy, uz = up[0], up[1], up[2]
    else:
        ux = 0.5 * (joints_out[left_shoulder, 0] + joints_out[right_shoulder, 0]) - ox
        uy = 0.5 * (joints_out[left_shoulder, 1] + joints_out[right_shoulder, 1]) - oy
        uz = 0.5 * (joints_out[left_shoulder, 2] + joints_out[right_shoulder, 2]) - oz
    up_norm = np.sqrt(ux * ux + uy * uy + uz * uz)
    if up_norm <= degenerate_axis:
        return
    yx, yy, yz = ux / up_norm, uy / up_norm, uz / up_norm
    # Left to right: right hip − left hip plus right shoulder − left shoulder, its y part removed.
    lx = (joints_out[right_hip, 0] - joints_out[left_hip, 0]) + (joints_out[right_shoulder, 0]
                                                                 - joints_out[left_shoulder, 0])
    ly = (joints_out[right_hip, 1] - joints_out[left_hip, 1]) + (joints_out[right_shoulder, 1]
                                                                 - joints_out[left_shoulder, 1])
    lz = (joints_out[right_hip, 2] - joints_out[left_hip, 2]) + (joints_out[right_shoulder, 2]
                                                                 - joints_out[left_shoulder, 2])
    along = lx * yx + ly * yy + lz * yz
    lx, ly, lz = lx - along * yx, ly - along * yy, lz - along * yz
    lateral_norm = np.sqrt(lx * lx + ly * ly + lz * lz)
    if lateral_norm <= degenerate_axis:
        return
    xx, xy, xz = lx / lateral_norm, ly / lateral_norm, lz / lateral_norm
    zx, zy, zz = xy * yz - xz * yy, xz * yx - xx * yz, xx * yy - xy * yx  # z = x × y
    for j in range(joints_out.shape[0]):
        rx, ry, rz = joints_out[j, 0] - ox, joints_out[j, 1] - oy, joints_out[j, 2] - oz
        cx = rx * xx + ry * xy + rz * xz - mean[3 * j]
        cy = rx * yx + ry * yy + rz * yz - mean[3 * j + 1]
        cz = rx * zx + ry * zy + rz * zz - mean[3 * j + 2]
        for c in range(basis.shape[1]):
            block[c] += cx * basis[3 * j, c] + cy * basis[3 * j + 1, c] + cz * basis[3 * j + 2, c]


@njit(cache=True, nogil=True)
def _standardised(static, history, rates, n_seen, fps, span_s, velocity, acceleration, slots, mean, scale,
                  features):
    """Standardised features of the frame in the batch featurizer's column order.

    ``static`` holds the blocks before velocity ([LPP, body, heading]);
    ``slots[0, i]`` is the output column of ``static[i]`` and, with ``velocity``,
    ``slots[1, i]`` that of its rate, taken k usable frames back (k = max(1,
    round(span_s · fps)), 1 for span 0, at most the history's length) or back to
    the stream's first frame when fewer came before; 0 on the first.  With
    ``acceleration``, ``slots[2, i]`` is the rate's own rate over the same k
    frames, as the batch path differentiates its rate sequence.  ``history`` and
    ``rates`` are rings of the last static and rate vectors by usable-frame
    count; this frame's are written into them.
    """
    for i in range(static.shape[0]):
        column = slots[0, i]
        features[column] = (static[i] - mean[column]) / scale[column]
    if not velocity:
        return
    capacity = history.shape[0]
    span = max(1, int(np.rint(span_s * fps))) if span_s > 0 else 1
    steps = min(span, capacity, n_seen)
    back = (n_seen - steps) % capacity
    slot = n_seen % capacity  # after the reads: with a full span, the oldest frame is this slot
    for i in range(static.shape[0]):
        rate = (static[i] - history[back, i]) * (fps / steps) if steps else 0.0
        column = slots[1, i]
        features[column] = (rate - mean[column]) / scale[column]
        if acceleration:
            change = (rate - rates[back, i]) * (fps / steps) if steps else 0.0
            column = slots[2, i]
            features[column] = (change - mean[column]) / scale[column]
            rates[slot, i] = rate
        history[slot, i] = static[i]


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
def _work_views(work, n_joints, n_pairs, n_lpp, n_body, n_heading, n_features, n_words):
    """The scratch buffer cut into the kernel's arrays (views, no copy)."""
    joints_out = work[:3 * n_joints].reshape(n_joints, 3)
    offset = 3 * n_joints
    distances = work[offset:offset + n_pairs]
    offset += n_pairs
    n_static = n_lpp + n_body + n_heading
    pose = work[offset:offset + n_lpp]
    body = work[offset + n_lpp:offset + n_lpp + n_body]
    heading = work[offset + n_lpp + n_body:offset + n_static]
    static = work[offset:offset + n_static]
    offset += n_static
    features = work[offset:offset + n_features]
    offset += n_features
    scores = work[offset:offset + n_words]
    return joints_out, distances, pose, body, heading, static, features, scores


@njit(cache=True, nogil=True)
def _frame_code(joints, conf, min_confidence, index, max_lost_fraction, fps, positions, incoming, seen, history,
                rates, flags, work,
                bones, reference, pairs, lpp_mean, components, axes, no_up, body_mean, body_basis, up,
                heading_mean, heading_basis, degenerate_axis, span_s, velocity, acceleration, slots, mean, scale,
                centers_t, half_sq_norms):
    for j in range(joints.shape[0]):
        for c in range(3):
            if abs(joints[j, c]) > MAX_COORD_M and np.isfinite(joints[j, c]):  # an infinite joint is a lost one
                return BEYOND_LIMIT
    status = gather_checked(joints, conf, min_confidence, index, positions, incoming, max_lost_fraction, seen,
                             bones)
    if status < 0:
        return status
    flags[_FILLED] = status
    joints_out, distances, pose, body, heading, static, features, scores = _work_views(
        work, reference.shape[0] + 1, pairs.shape[0], components.shape[1], body_basis.shape[1],
        heading_basis.shape[1], centers_t.shape[0], centers_t.shape[1])
    _pose_features(positions, bones, reference, pairs, lpp_mean, components, joints_out, distances, pose)
    _position_block(joints_out, axes, no_up, body_mean, body_basis, degenerate_axis, body)
    _position_block(joints_out, axes, up, heading_mean, heading_basis, degenerate_axis, heading)
    _standardised(static, history, rates, flags[_N_SEEN], fps, span_s, velocity, acceleration, slots, mean, scale,
                  features)
    flags[_N_SEEN] += 1
    return _nearest(features, centers_t, half_sq_norms, scores)


class FramePath:
    """The compiled per-frame path of one model, shared by all its streams.

    Parameters
    ----------
    model : FrameModel
        The arrays of the per-frame pipeline (``ModelBundle.frame_model()``,
        ``LiveModel.frame``, or ``FrameModel.of(featurizer, codebook)``),
        with or without the body-frame and heading-frame blocks, the velocity
        span and acceleration.
    """

    def __init__(self, model: FrameModel) -> None:
        self.input_layout = model.input_layout
        self.n_input_joints = get_layout(self.input_layout).n_joints
        self.n_words = model.n_words
        self.velocity = bool(model.velocity)
        self.acceleration = bool(model.acceleration)
        if self.acceleration and not self.velocity:
            raise ValueError(f"model of layout {self.input_layout!r} has acceleration without velocity")
        self.velocity_span_s = float(model.velocity_span_s)
        self._bones = fill_bones(self.input_layout, model.layout)
        self._reference = np.ascontiguousarray(np.asarray(model.bone_lengths)[self._bones[:, 2]], dtype=np.float64)
        n_joints = get_layout(model.layout).n_joints
        self._pairs = np.ascontiguousarray(np.stack(pair_indices(n_joints), axis=1), dtype=np.int64)
        self._lpp_mean = np.ascontiguousarray(model.lpp_mean, dtype=np.float64)
        self._components = np.ascontiguousarray(model.lpp_components, dtype=np.float64)
        self._axes = np.ascontiguousarray(body_frame_joints(model.layout), dtype=np.int64) \
            if model.body_components or model.heading_components else np.zeros(4, np.int64)
        self._body = self._position_projection(model, "body", n_joints)
        self._heading = self._position_projection(model, "heading", n_joints)
        # The head and root of the input layout and the world's vertical, for the orientation check.
        names, parents = get_layout(self.input_layout).joints, get_layout(self.input_layout).parents
        self._upright = (names.index("head"), parents.index(-1), np.asarray(WORLD_UP[model.layout])) \
            if "head" in names and model.layout in WORLD_UP else None
        # The heading frame's fixed y axis; the body frame's comes from each frame's spine (none given).
        self._up = np.ascontiguousarray(world_up(model.layout)) if model.heading_components else np.zeros(3)
        n_lpp, n_body, n_heading = self._components.shape[1], self._body[1].shape[1], self._heading[1].shape[1]
        n_derivatives = 1 + self.velocity + self.acceleration
        self._slots = output_columns((n_lpp, n_body, n_heading), n_derivatives)
        self._mean = np.ascontiguousarray(model.feature_mean, dtype=np.float64)
        self._scale = np.ascontiguousarray(model.feature_scale, dtype=np.float64)
        # A span of k frames at the fastest rate the protocol accepts; 1 slot without a span, unused without velocity.
        self._history_size = velocity_span_frames(self.velocity_span_s, MAX_SPAN_FPS) if self.velocity else 1
        centers = np.asarray(model.centers, dtype=np.float64)
        self._centers_t = np.ascontiguousarray(centers.T)
        self._half_sq_norms = 0.5 * np.einsum("kd,kd->k", centers, centers)
        n_static = n_lpp + n_body + n_heading
        self._check_shapes(n_joints, centers, n_static * n_derivatives)
        self._sizes = (n_joints, len(self._pairs), n_lpp, n_body, n_heading, centers.shape[1], centers.shape[0])
        self._model = (self._bones, self._reference, self._pairs, self._lpp_mean, self._components, self._axes,
                       np.zeros(0), *self._body, self._up, *self._heading,
                       DEGENERATE_AXIS, self.velocity_span_s, self.velocity, self.acceleration, self._slots,
                       self._mean, self._scale, self._centers_t, self._half_sq_norms)

    @staticmethod
    def _position_projection(model: FrameModel, block: str, n_joints: int) -> tuple[np.ndarray, np.ndarray]:
        """``block``'s PCA (mean, basis), or empty arrays when the block is off (the kernel skips it)."""
        n = getattr(model, f"{block}_components")
        if not n:
            return np.zeros(0), np.zeros((3 * n_joints, 0))
        mean, basis = getattr(model, f"{block}_mean"), getattr(model, f"{block}_basis")
        if mean is None or basis is None:
            raise ValueError(f"{block}_components={n} needs the {block} projection")
        mean, basis = np.ascontiguousarray(mean, dtype=np.float64), np.ascontiguousarray(basis, dtype=np.float64)
        if basis.shape != (3 * n_joints, n) or mean.shape != (3 * n_joints,):
            raise ValueError(f"model parts of layout {model.input_layout!r} do not fit together: {block} projection "
                             f"{basis.shape} and mean {mean.shape} for {n_joints} joints and {block}_components={n}")
        return mean, basis

    def _check_shapes(self, n_joints: int, centers: np.ndarray, n_features: int) -> None:
        """The kernel does not bounds-check, so every array it indexes must agree here, once."""
        n_pairs, d = self._components.shape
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
        if self._mean.shape != (n_features,) or self._scale.shape != (n_features,):
            problems.append(f"feature scaling {self._mean.shape}, {self._scale.shape} for {n_features} features")
        elif not (np.all(np.isfinite(self._mean)) and np.all(np.isfinite(self._scale)) and np.all(self._scale > 0)):
            problems.append("feature scaling not finite and positive")
        if problems:
            raise ValueError(f"model parts of layout {self.input_layout!r} do not fit together: " + "; ".join(problems))

    def new_state(self) -> "FrameState":
        """Per-stream buffers: the last usable positions, the static-feature and rate histories, flags, scratch.

        Each history holds k = max(1, round(velocity_span_s · MAX_SPAN_FPS)) vectors
        (with ``velocity``; one otherwise), so it fits any frame rate a stream may claim;
        the rates' is used only with ``acceleration``.
        """
        n_joints, n_pairs, n_lpp, n_body, n_heading, n_features, n_words = self._sizes
        n_static = n_lpp + n_body + n_heading
        return FrameState(
            positions=np.zeros((self.n_input_joints, 3)),
            incoming=np.zeros((self.n_input_joints, 3)),
            seen=np.zeros(self.n_input_joints, dtype=np.int8),
            history=np.zeros((self._history_size, n_static)),
            rates=np.zeros((self._history_size if self.acceleration else 1, n_static)),
            flags=np.zeros(2, dtype=np.int64),
            work=np.zeros(3 * n_joints + n_pairs + n_static + n_features + n_words),
        )

    def head_heights(self, samples: np.ndarray) -> np.ndarray | None:
        """How far each frame's head stands above its root along the world's vertical, in head-root lengths, in a
        stream's usable frames ``samples`` (as :meth:`worst_bone` takes them).

        Returns
        -------
        ndarray, shape (N,), or None
            The cosine between the root-to-head direction and the vertical (:data:`~tabow.models.body.WORLD_UP`),
            NaN where either joint was lost; None when the model's layout has no known vertical or no head.
        """
        if self._upright is None:
            return None
        head, root, up = self._upright
        spine = samples[:, head] - samples[:, root]
        with np.errstate(invalid="ignore", divide="ignore"):
            return spine @ up / np.linalg.norm(spine, axis=-1)

    def worst_bone(self, samples: np.ndarray) -> tuple[str, str, float, float] | None:
        """The bone whose length relative to the skeleton's differs most from the model's, in a stream's frames.

        Parameters
        ----------
        samples : ndarray, shape (N, n_input_joints, 3)
            Usable frames as :meth:`code` took them in (``FrameState.incoming``: NaN x for a lost joint).

        Returns
        -------
        (child, parent, length, reference) or None
            The bone's joints (input layout names), its median length over ``samples`` in mean bone lengths
            (of the bones' medians), and the model's reference bone length in the mean of the same bones';
            None when under half the bones were seen whole in any sample.
        """
        child, parent = self._bones[:, 0], self._bones[:, 1]
        lengths = np.linalg.norm(samples[:, child] - samples[:, parent], axis=-1)  # NaN where an end was lost
        seen = np.isfinite(lengths).any(axis=0)
        if seen.sum() * 2 < len(seen):
            return None
        median = np.nanmedian(lengths[:, seen], axis=0)
        reference = self._reference[seen]
        if not median.sum() > 0 or not reference.sum() > 0:
            return None
        share, expected = median / median.mean(), reference / reference.mean()
        worst = int(np.argmax(np.abs(share - expected)))
        names = get_layout(self.input_layout).joints
        bone = np.flatnonzero(seen)[worst]
        return names[child[bone]], names[parent[bone]], float(share[worst]), float(expected[worst])

    def code(self, joints: np.ndarray, index: np.ndarray, state: "FrameState", fps: float,
             max_lost_fraction: float, conf: np.ndarray | None = None, min_confidence: float = 0.0) -> int:
        """Codeword of one frame, or ``NO_SKELETON`` / ``LOST_JOINTS`` / ``BEYOND_LIMIT``.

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
            The stream's frame rate (velocity is per second, and its span is
            counted in frames at this rate).
        max_lost_fraction : float
            A frame with more lost joints (NaN, inf or exactly zero) than this
            share is unusable; one with fewer takes them from the previous
            usable frame, or a joint not seen since the (re)start its parent's
            (the root a child's).
        conf : ndarray, shape (J_wire,), float32, optional
            The frame's per-joint confidences; a joint less confident than
            ``min_confidence`` is lost too.
        """
        return _frame_code(joints, _NO_CONF if conf is None else conf, min_confidence, index, max_lost_fraction, fps,
                           state.positions, state.incoming, state.seen,
                           state.history, state.rates, state.flags, state.work, *self._model)

    def joints(self, state: "FrameState") -> np.ndarray:
        """The bone-normalised, root-relative joints of the last frame coded on ``state`` (a view, (J, 3))."""
        return _work_views(state.work, *self._sizes)[0]

    def features(self, state: "FrameState") -> np.ndarray:
        """The standardised features of the last frame coded on ``state`` (a view, shape (n_features,))."""
        return _work_views(state.work, *self._sizes)[6]

    def stages(self, joints: np.ndarray, index: np.ndarray, state: "FrameState", fps: float,
               max_lost_fraction: float) -> dict[str, Callable[[], object]]:
        """Each stage of :meth:`code` as its own call on ``state``'s buffers, for ``tabow bench``.

        Run one after another (after one :meth:`code` of the same frame), they redo that
        frame; each pays a kernel call of its own, so their sum exceeds :meth:`code`.
        """
        (bones, reference, pairs, lpp_mean, components, axes, no_up, body_mean, body_basis, up, heading_mean,
         heading_basis, degenerate_axis, span_s, velocity, acceleration, slots, mean, scale, centers_t,
         half_sq_norms) = self._model
        joints_out, distances, pose, body, heading, static, features, scores = _work_views(state.work, *self._sizes)
        n_seen = max(int(state.flags[_N_SEEN]) - 1, 0)  # that frame's own place in the history
        stages = {
            "validate + map joints": lambda: gather_checked(joints, _NO_CONF, 0.0, index, state.positions,
                                                             state.incoming, max_lost_fraction, state.seen, bones),
            "pose features (normalise, distances, project)": lambda: _pose_features(
                state.positions, bones, reference, pairs, lpp_mean, components, joints_out, distances, pose),
        }
        if body_basis.shape[1]:
            stages["body frame (axes, project)"] = lambda: _position_block(
                joints_out, axes, no_up, body_mean, body_basis, degenerate_axis, body)
        if heading_basis.shape[1]:
            stages["heading frame (axes, project)"] = lambda: _position_block(
                joints_out, axes, up, heading_mean, heading_basis, degenerate_axis, heading)
        stages["standardise + velocity"] = lambda: _standardised(
            static, state.history, state.rates, n_seen, fps, span_s, velocity, acceleration, slots, mean, scale,
            features)
        stages["codeword"] = lambda: _nearest(features, centers_t, half_sq_norms, scores)
        return stages


@dataclass
class FrameState:
    """One stream's buffers for :class:`FramePath`.

    ``history`` is the ring of the last static feature vectors the velocity span
    reaches back to, ``rates`` that of their rates (for acceleration); ``seen``
    marks the input joints present in a usable frame since the (re)start; ``flags``
    are: usable frames since the (re)start, last frame filled.
    """

    positions: np.ndarray
    incoming: np.ndarray
    seen: np.ndarray
    history: np.ndarray
    rates: np.ndarray
    flags: np.ndarray
    work: np.ndarray

    @property
    def filled(self) -> bool:
        """Whether the last usable frame had lost joints filled in."""
        return bool(self.flags[_FILLED])

    def reset(self) -> None:
        """Forget the previous frames (a new stream, or a restart): positions, and the velocity's history."""
        self.flags[:] = 0
        self.seen[:] = 0
