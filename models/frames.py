"""The per-frame feature pipeline: simplify → normalise bones → pairwise distances → LPP (DESIGN §4 steps 1–4).

Optionally (``body_components > 0``, beyond the paper) a second block of body-frame
joint positions — the skeleton seen from its own hips and shoulders — reduced by PCA;
likewise (``heading_components > 0``) a block in the heading frame, which keeps the
world vertical; and (``acceleration``) each block's second derivative.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.decomposition import PCA
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted

from tabow.streamer.clip import Clip
from tabow.streamer.layouts import convert, get_layout

from .body import body_frame, body_frame_joints, world_up
from .features import output_columns, pairwise_distances, velocity_span_frames
from .lost_joints import fill_lost_joints
from .lpp import LocalityPreservingProjection, stratified_subsample
from .normalization import BoneLengthNormalizer

log = logging.getLogger(__name__)

# FrameFeaturizer.column_groups: the ways its output columns split into groups.
COLUMN_GROUPINGS = ("feature", "derivative")

# The paper's skeleton simplification (§III-A); layouts not listed are used as they are.
SIMPLIFIED = {"hdm05": "hdm05-23"}


def usable_frames(clip: Clip) -> np.ndarray:
    """(T,) bool: the frames the live engine would use: marked valid, at most a quarter of their joints lost
    (NaN, inf or exactly zero; see :func:`~tabow.models.lost_joints.fill_lost_joints`)."""
    return _filled(clip)[1]


def usable_positions(clip: Clip, observed: bool = False) -> np.ndarray:
    """The usable frames' joints, shape (T_usable, J, 3), lost joints filled as the live engine fills them
    (``observed``: left NaN instead)."""
    filled, usable, lost = _filled(clip)
    if observed and lost.any():
        return np.where(lost[usable][..., None], np.nan, filled[usable])
    return filled[usable]


def _filled(clip: Clip) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return fill_lost_joints(clip.positions, clip.valid_mask(), clip.layout, SIMPLIFIED.get(clip.layout, clip.layout))


class FrameFeaturizer(TransformerMixin, BaseEstimator):
    """Learned per-frame pose features.

    Parameters
    ----------
    layout : str or None
        Layout of the input clips; None takes it from the first training clip.
    n_components : int
        LPP output dimension d.
    n_neighbors, pca_energy :
        LPP parameters (paper: k = 30, 99 % energy).
    max_lpp_samples : int
        Frames the LPP is fitted on, stratified by clip.
    velocity : bool
        Append the pose features' rate of change (per second, backward
        difference between consecutive usable frames; 0 on a stream's first
        frame).  Pose alone cannot tell a motion from its reverse or a fast
        swing from a slow one; measured, it is the largest accuracy lever.
    velocity_span_s : float
        0 (default): the rate is taken between consecutive usable frames.
        Otherwise between each frame and the one k = max(1, round(span · fps))
        usable frames back, divided by k/fps (frames nearer the start than k
        reach back to the first frame), so the rate spans about the same time
        at any frame rate and a noisy 15 fps skeleton is differenced over more
        than one frame.
    standardize : bool
        Scale every output dimension to zero mean and unit variance over the
        training frames, so k-means weighs pose and velocity dimensions alike.
    body_components : int
        0 (default): distances only.  Otherwise append a second block: every
        joint of the bone-normalised skeleton in its own body frame
        (:func:`body_frame`), reduced by PCA to this many dimensions (and, with
        ``velocity``, their rate of change).  Distances are blind to the
        direction of a motion relative to the body (a hand drawing a tick or a
        cross); body-frame positions are not.  Degenerate frames get the PCA
        centre.
    heading_components : int
        0 (default): off.  Otherwise append a block of every joint relative to
        the hip centre in the heading frame (:func:`body_frame` with the
        layout's world vertical, :data:`WORLD_UP`), reduced by PCA to this many
        dimensions (and their rates with ``velocity``).  The body frame turns
        with the torso, so it cannot see a lean, a bend or a raised arm against
        gravity; this frame keeps the vertical.
    acceleration : bool
        With ``velocity``, also append each block's second derivative (the rate
        of its rate, over the same span), as the "moving pose" descriptor does
        (Zanfir et al. 2013).
    position_weight : float
        Factor on the body and heading blocks (and their rates) after scaling:
        with ``standardize`` every dimension weighs alike in k-means, so the
        20 distance dimensions outvote 8 body dimensions; this moves that
        balance (k-means' squared distances count them weight² times).  It is
        folded into ``feature_scale_``.
    random_state : int or None

    Attributes
    ----------
    input_layout_ : str
    layout_ : str
        Layout after simplification.
    normalizer_ : BoneLengthNormalizer
    lpp_ : LocalityPreservingProjection
    n_fit_frames_ : int
        Usable training frames (bone lengths are averaged over all of them).
    body_axes_ : ndarray, shape (4,)
        Indices (simplified layout) of the left hip, right hip, left and right
        shoulder; only with ``body_components`` or ``heading_components``.
    body_mean_ : ndarray, shape (3 J,)
    body_components_ : ndarray, shape (3 J, body_components)
        PCA of the flattened body-frame positions; only with ``body_components``.
    heading_mean_ : ndarray, shape (3 J,)
    heading_components_ : ndarray, shape (3 J, heading_components)
        PCA of the flattened heading-frame positions; only with ``heading_components``.
    feature_mean_, feature_scale_ : ndarray, shape (n_features_out,)
        Standardisation (0 and 1 when ``standardize`` is False).  Columns are
        [LPP, LPP rate, LPP acceleration, body, body rate, body acceleration,
        heading, heading rate, heading acceleration], each block present when
        on, each rate with ``velocity``, each acceleration with ``acceleration``.
    """

    def __init__(
        self,
        layout: str | None = None,
        n_components: int = 20,
        n_neighbors: int = 30,
        pca_energy: float = 0.99,
        max_lpp_samples: int = 6000,
        velocity: bool = False,
        velocity_span_s: float = 0.0,
        standardize: bool = False,
        body_components: int = 0,
        heading_components: int = 0,
        acceleration: bool = False,
        position_weight: float = 1.0,
        random_state: int | None = 0,
    ):
        self.layout = layout
        self.n_components = n_components
        self.n_neighbors = n_neighbors
        self.pca_energy = pca_energy
        self.max_lpp_samples = max_lpp_samples
        self.velocity = velocity
        self.velocity_span_s = velocity_span_s
        self.standardize = standardize
        self.body_components = body_components
        self.heading_components = heading_components
        self.acceleration = acceleration
        self.position_weight = position_weight
        self.random_state = random_state

    def _check_layout(self, clips: Sequence[Clip]) -> str:
        if len(clips) == 0:
            raise ValueError("FrameFeaturizer.fit: no clips")
        expected = self.layout or clips[0].layout
        for k, clip in enumerate(clips):
            if clip.layout != expected:
                raise ValueError(f"clip {k} ({clip.source or '?'}) has layout {clip.layout!r}, expected {expected!r}")
        return expected

    def fit(self, clips: Sequence[Clip], y=None):
        """Learn bone lengths and the LPP projection from the usable frames of ``clips``."""
        if self.acceleration and not self.velocity:
            raise ValueError("FrameFeaturizer: acceleration needs velocity")
        if not self.position_weight > 0:
            raise ValueError(f"FrameFeaturizer: position_weight must be positive, got {self.position_weight}")
        self.input_layout_ = self._check_layout(clips)
        self.layout_ = SIMPLIFIED.get(self.input_layout_, self.input_layout_)
        frames = [self._simplified(usable_positions(c)) for c in clips]
        sizes = np.array([len(f) for f in frames])
        if sizes.sum() <= self.n_neighbors:
            raise ValueError(f"FrameFeaturizer.fit: {sizes.sum()} usable frames, need more than {self.n_neighbors}")
        self.normalizer_ = self._fit_normalizer(clips, frames)
        groups = np.repeat(np.arange(len(frames)), sizes)
        # Subsample before computing distances: HDM05's ~80 000 frames × 253 distances need not all exist.
        idx = stratified_subsample(len(groups), self.max_lpp_samples, groups, check_random_state(self.random_state))
        positions = np.concatenate(frames)[idx]
        self.lpp_ = LocalityPreservingProjection(
            n_components=self.n_components,
            n_neighbors=self.n_neighbors,
            pca_energy=self.pca_energy,
            max_samples=len(idx),
            random_state=self.random_state,
        ).fit(pairwise_distances(self.normalizer_.transform(positions)))
        self.n_fit_frames_ = int(sizes.sum())
        log.info("FrameFeaturizer: %d clips, %d usable frames, LPP on %d", len(clips), self.n_fit_frames_, len(idx))
        if self._position_blocks():
            self.body_axes_ = body_frame_joints(self.layout_)
            normalised = self.normalizer_.transform(np.concatenate(frames))
            for block in self._position_blocks():
                self._fit_position_block(block, normalised)
        mean, scale = np.zeros(self._n_out()), np.ones(self._n_out())
        if self.standardize:
            self._set_scaling(mean, scale)
            raw = np.concatenate([self.transform_clip(c) for c in clips])
            spread = raw.std(axis=0)
            mean, scale = raw.mean(axis=0), np.where(spread > 0, spread, 1.0)
        # Dividing the scale multiplies the scaled features: the position blocks follow the distance block.
        scale[self.lpp_.components_.shape[1] * self._n_derivatives():] /= self.position_weight
        self._set_scaling(mean, scale)
        return self

    def _fit_normalizer(self, clips: Sequence[Clip], frames: list[np.ndarray]) -> BoneLengthNormalizer:
        """Reference bone lengths from the bones seen whole: a filled joint's bone is stale or collapsed.  A
        bone no frame holds whole (a camera that never sees a root at its place) is measured as filled, as
        the live engine will see it."""
        seen = BoneLengthNormalizer(self.layout_).fit([self._simplified(usable_positions(c, observed=True))
                                                       for c in clips])
        unseen = seen.n_bone_frames_ == 0
        unseen[get_layout(self.layout_).root] = False
        if not unseen.any():
            return seen
        log.info("FrameFeaturizer: the bones to %s are never seen whole; measured as the live engine fills them",
                 ", ".join(get_layout(self.layout_).joints[j] for j in np.flatnonzero(unseen)))
        filled = BoneLengthNormalizer(self.layout_).fit(frames)
        lengths = np.where(unseen, filled.bone_lengths_, seen.bone_lengths_)
        return BoneLengthNormalizer.from_bone_lengths(self.layout_, lengths, seen.n_fit_frames_)

    def _simplified(self, positions: np.ndarray) -> np.ndarray:
        """Input-layout frames ``(T, J_in, 3)`` in the simplified layout."""
        return convert(np.asarray(positions), self.input_layout_, self.layout_)

    def _block_size(self, block: str) -> int:
        """PCA dimension of position block ``block`` ("body" or "heading")."""
        return {"body": self.body_components, "heading": self.heading_components}[block]

    def _position_blocks(self) -> list[str]:
        """The joint-position blocks that are on, in column order."""
        return [block for block in ("body", "heading") if self._block_size(block)]

    def _block_coordinates(self, block: str, normalised: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T, J, 3) joint coordinates of ``block``'s frame and the (T,) degenerate frames (:func:`body_frame`)."""
        up = world_up(self.layout_) if block == "heading" else None
        return body_frame(normalised, tuple(self.body_axes_), up)

    def _fit_position_block(self, block: str, normalised: np.ndarray) -> None:
        """PCA of ``block``'s coordinates of bone-normalised training frames ``(N, J, 3)`` (all: PCA is cheap)."""
        n = self._block_size(block)
        coordinates, degenerate = self._block_coordinates(block, normalised)
        flat = coordinates[~degenerate].reshape(int((~degenerate).sum()), -1)
        if len(flat) <= n:
            raise ValueError(f"FrameFeaturizer.fit: {len(flat)} frames with a {block} frame, "
                             f"need more than {block}_components={n}")
        pca = PCA(n_components=n, svd_solver="full").fit(flat)
        self._set_projection(block, pca.mean_, pca.components_.T)
        log.info("FrameFeaturizer: %s-frame PCA on %d frames (%d degenerate) keeps %.1f %% of the variance",
                 block, len(flat), int(degenerate.sum()), 100 * pca.explained_variance_ratio_.sum())

    def _set_projection(self, block: str, mean: np.ndarray, components: np.ndarray) -> None:
        """Set ``block``'s PCA as attributes ``<block>_mean_`` and ``<block>_components_``."""
        mean, components = np.asarray(mean, dtype=np.float64), np.asarray(components, dtype=np.float64)
        n_in, n = 3 * get_layout(self.layout_).n_joints, self._block_size(block)
        if mean.shape != (n_in,) or components.shape != (n_in, n):
            raise ValueError(f"{block} projection must be a ({n_in},) mean and ({n_in}, {n}) "
                             f"components, got {mean.shape} and {components.shape}")
        setattr(self, f"{block}_mean_", mean)
        setattr(self, f"{block}_components_", components)

    def _n_static(self) -> int:
        return self.lpp_.components_.shape[1] + sum(self._block_size(b) for b in self._position_blocks())

    def _n_derivatives(self) -> int:
        """Columns per static column: itself, its rate with ``velocity``, its acceleration with ``acceleration``."""
        return 1 + bool(self.velocity) + bool(self.velocity and self.acceleration)

    def _n_out(self) -> int:
        return self._n_static() * self._n_derivatives()

    def _set_scaling(self, mean: np.ndarray, scale: np.ndarray) -> None:
        mean, scale = np.asarray(mean, dtype=np.float64), np.asarray(scale, dtype=np.float64)
        if mean.shape != (self._n_out(),) or scale.shape != mean.shape or not np.all(scale > 0):
            raise ValueError(f"feature scaling must be {self._n_out()} means and positive scales, "
                             f"got {mean.shape} and {scale.shape}")
        self.feature_mean_, self.feature_scale_ = mean, scale

    @classmethod
    def from_parts(cls, input_layout: str, normalizer: BoneLengthNormalizer, lpp: LocalityPreservingProjection,
                   n_fit_frames: int = 0, feature_mean: np.ndarray | None = None,
                   feature_scale: np.ndarray | None = None,
                   body_projection: tuple[np.ndarray, np.ndarray] | None = None,
                   heading_projection: tuple[np.ndarray, np.ndarray] | None = None, **params) -> "FrameFeaturizer":
        """A fitted featurizer from saved parts (the model bundle rebuilds it this way).

        ``body_projection`` and ``heading_projection`` are those blocks' PCAs
        (mean (3 J,), components (3 J, n)), each required when ``params`` turn
        its block on.
        """
        featurizer = cls(input_layout, **params)
        featurizer.input_layout_ = input_layout
        featurizer.layout_ = SIMPLIFIED.get(input_layout, input_layout)
        if normalizer.layout != featurizer.layout_:
            raise ValueError(f"normalizer layout {normalizer.layout!r} does not match {featurizer.layout_!r}")
        featurizer.normalizer_ = normalizer
        featurizer.lpp_ = lpp
        featurizer.n_fit_frames_ = n_fit_frames
        projections = {"body": body_projection, "heading": heading_projection}
        for block in featurizer._position_blocks():
            if projections[block] is None:
                raise ValueError(f"{block}_components={featurizer._block_size(block)} needs the {block} projection")
            featurizer.body_axes_ = body_frame_joints(featurizer.layout_)
            featurizer._set_projection(block, *projections[block])
        n_out = featurizer._n_out()
        featurizer._set_scaling(np.zeros(n_out) if feature_mean is None else feature_mean,
                                np.ones(n_out) if feature_scale is None else feature_scale)
        return featurizer

    def column_groups(self, by: str) -> list[np.ndarray]:
        """Output column indices of each feature group, in column order; together they cover every column once.

        Parameters
        ----------
        by : {"feature", "derivative"}
            "feature": one group per block (LPP, body, heading that are on),
            each with its rate and acceleration.  "derivative": one group per
            derivative order (all static columns, all rates, all
            accelerations).

        Returns
        -------
        list of ndarray of int
        """
        check_is_fitted(self, "lpp_")
        if by not in COLUMN_GROUPINGS:
            raise ValueError(f"column groups by {by!r}; known: {', '.join(COLUMN_GROUPINGS)}")
        sizes = [self.lpp_.components_.shape[1], *(self._block_size(b) for b in self._position_blocks())]
        columns = output_columns(sizes, self._n_derivatives())
        if by == "derivative":
            return list(columns)
        bounds = np.cumsum([0, *sizes])
        return [columns[:, lo:hi].ravel() for lo, hi in zip(bounds[:-1], bounds[1:])]

    @property
    def n_features_out(self) -> int:
        check_is_fitted(self, "lpp_")
        return self._n_out()

    def pose_features(self, positions: np.ndarray) -> np.ndarray:
        """LPP pose features of every frame ``(T, J_in, 3)`` → ``(T, d)``; frames with NaN give NaN rows."""
        check_is_fitted(self, "lpp_")
        return self._distance_block(self.normalizer_.transform(self._simplified(positions)))

    def normalised_joints(self, positions: np.ndarray) -> np.ndarray:
        """Bone-normalised joints of every frame, root at the origin: ``(T, J_in, 3)`` → ``(T, J, 3)``.

        In the simplified layout; what the live frame path builds its features from (and what the
        pose spread of :mod:`tabow.engine.stillness` is taken over).  Frames with NaN give NaN rows.
        """
        check_is_fitted(self, "lpp_")
        normalised = self.normalizer_.transform(self._simplified(positions))
        return normalised - normalised[:, self.normalizer_.root_][:, None, :]

    def _distance_block(self, normalised: np.ndarray) -> np.ndarray:
        return (pairwise_distances(normalised) - self.lpp_.mean_) @ self.lpp_.components_

    def _static_blocks(self, positions: np.ndarray) -> list[np.ndarray]:
        """The per-frame blocks before velocity: [LPP (T, d)] plus each position block that is on (T, n)."""
        check_is_fitted(self, "lpp_")
        normalised = self.normalizer_.transform(self._simplified(positions))
        blocks = [self._distance_block(normalised)]
        for block in self._position_blocks():
            coordinates, degenerate = self._block_coordinates(block, normalised)
            projected = ((coordinates.reshape(len(coordinates), -1) - getattr(self, f"{block}_mean_"))
                         @ getattr(self, f"{block}_components_"))
            projected[degenerate] = 0.0
            blocks.append(projected)
        return blocks

    def transform_positions(self, positions: np.ndarray, fps: float | None = None) -> np.ndarray:
        """Features of consecutive frames ``(T, J_in, 3)`` → ``(T, n_features_out)``.

        ``fps`` is needed with ``velocity``: the rate of change is per second so
        streams of any frame rate compare.
        """
        blocks = self._static_blocks(positions)
        if self.velocity:
            if fps is None or not fps > 0:
                raise ValueError(f"transform_positions: velocity features need a positive fps, got {fps}")
            blocks = [part for block in blocks for part in self._derivatives(block, fps)]
        return (np.hstack(blocks) - self.feature_mean_) / self.feature_scale_

    def _derivatives(self, block: np.ndarray, fps: float) -> list[np.ndarray]:
        """``block`` (T, n), its rate and, with ``acceleration``, the rate of its rate."""
        rate = self._rate(block, fps)
        return [block, rate, self._rate(rate, fps)] if self.acceleration else [block, rate]

    def _rate(self, block: np.ndarray, fps: float) -> np.ndarray:
        """Per-second rate of change of ``block`` (T, n) over ``velocity_span_s`` (0 on the first frame)."""
        span = velocity_span_frames(self.velocity_span_s, fps)
        back = np.maximum(np.arange(len(block)) - span, 0)
        steps = np.arange(len(block)) - back
        rate = np.zeros_like(block)
        rate[1:] = (block[1:] - block[back[1:]]) * (fps / steps[1:, None])
        return rate

    def transform_clip(self, clip: Clip) -> np.ndarray:
        """Features of the usable frames of ``clip``, shape (T_valid, d)."""
        check_is_fitted(self, "lpp_")
        if clip.layout != self.input_layout_:
            raise ValueError(f"clip {clip.source or '?'} has layout {clip.layout!r}, featurizer expects "
                             f"{self.input_layout_!r}")
        return self.transform_positions(usable_positions(clip), clip.fps)

    def transform(self, clips: Sequence[Clip]) -> list[np.ndarray]:
        """Per-clip feature sequences, each (T_valid_i, d)."""
        return [self.transform_clip(c) for c in clips]
