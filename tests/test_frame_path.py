"""The compiled per-frame path equals the batch featurizer + codebook, and handles lost joints as specified."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from synthetic_motion import labelled_clips

from tabow.engine.frame_path import FramePath
from tabow.models.bundle_file import FrameModel
from tabow.models.codebook import Codebook
from tabow.models.frames import FrameFeaturizer
from tabow.models.lost_joints import LOST_JOINTS, NO_SKELETON
from tabow.streamer.clip import Clip
from tabow.streamer.datasets import load_msr_action3d, load_msrc12
from tabow.streamer.generated import MotionGenerator
from tabow.streamer.layouts import get_layout, mapping

# (body_components, velocity_span_s): the paper's features, and each option beyond it, alone and together.
OPTIONS = [(0, 0.0), (0, 0.2), (8, 0.0), (8, 0.2)]
options = pytest.mark.parametrize("body_components, velocity_span_s", OPTIONS)


def fitted(clips, velocity=True, standardize=True, n_words=24, body_components=0, velocity_span_s=0.0, **options):
    feat = FrameFeaturizer(n_components=6, n_neighbors=10, velocity=velocity, standardize=standardize,
                           body_components=body_components, velocity_span_s=velocity_span_s,
                           max_lpp_samples=2000, **options).fit(clips)
    book = Codebook(n_words=n_words, n_init=1).fit(np.concatenate(feat.transform(clips)))
    return feat, book


def live_codes(path, clip, wire_layout=None):
    """Codes and features of every frame of ``clip`` through the path, sent in ``wire_layout`` (default the clip's).

    Returns codes (T,), features (T, n_features) with NaN rows where the frame got no codeword, and the state.
    """
    wire_layout = wire_layout or clip.layout
    index = mapping(wire_layout, path.input_layout).astype(np.int64)
    positions = clip.positions
    if wire_layout != clip.layout:
        # The wire frame holds the clip's joints where the mapping reads them, and junk elsewhere.
        positions = np.full((clip.n_frames, get_layout(wire_layout).n_joints, 3), 7.0, dtype=np.float32)
        positions[:, index] = clip.positions
    state = path.new_state()
    frames = np.ascontiguousarray(positions, dtype=np.float32)
    codes = np.empty(len(frames), dtype=np.int64)
    features = np.full((len(frames), len(path.features(state))), np.nan)
    for t, frame in enumerate(frames):
        codes[t] = path.code(frame, index, state, clip.fps, 0.25)
        if codes[t] >= 0:
            features[t] = path.features(state)
    return codes, features, state


def assert_live_equals_batch(codes, features, feat, book, batch_features):
    """The coded frames' codewords equal the batch path's, their features equal it to rounding."""
    usable = codes >= 0
    np.testing.assert_array_equal(codes[usable], book.predict(batch_features))
    np.testing.assert_allclose(features[usable], batch_features, rtol=0, atol=1e-8)


@pytest.fixture(scope="module")
def kinect_clips():
    return labelled_clips("kinect-v1", n_classes=3, per_class=3)


@pytest.mark.parametrize("velocity", [True, False])
def test_codes_equal_the_batch_path(kinect_clips, velocity):
    feat, book = fitted(kinect_clips, velocity=velocity, standardize=velocity)
    path = FramePath(FrameModel.of(feat, book))
    for clip in kinect_clips[::4]:
        codes, features, _ = live_codes(path, clip)
        assert (codes >= 0).all()
        assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(clip))


@pytest.fixture(scope="module")
def generated_clips():
    return MotionGenerator(seed=5).library(n_per_class=2, n_subjects=2)


@options
def test_codes_and_features_equal_the_batch_path_on_generated_motion(generated_clips, body_components,
                                                                     velocity_span_s):
    feat, book = fitted(generated_clips, n_words=32, body_components=body_components,
                        velocity_span_s=velocity_span_s)
    path = FramePath(FrameModel.of(feat, book))
    # Other frame rates than the training clips' (the span is k = 3, 6 and 24 frames), tracking lost
    # now and then, and a stream longer than the span's history at the protocol's top rate.
    for fps, seed in ((15.0, 21), (30.0, 22), (120.0, 23)):
        test = MotionGenerator(fps=fps, seed=seed, dropout=0.1).stream(n_segments=3)
        codes, features, state = live_codes(path, test)
        assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(test))
        assert (codes < 0).sum() == (~test.valid_mask()).sum() > 0
    assert (codes >= 0).sum() > len(state.history)


@options
def test_codes_and_features_equal_the_batch_path_on_real_msr_action3d(msr_dir, body_components, velocity_span_s):
    clips = load_msr_action3d(msr_dir, subjects=(1, 2, 3), actions=(1, 2, 8))
    feat, book = fitted(clips, n_words=64, body_components=body_components, velocity_span_s=velocity_span_s)
    path = FramePath(FrameModel.of(feat, book))
    for clip in clips[:6]:
        codes, features, _ = live_codes(path, clip)
        # Kinect's untracked frames are all zeros: refused live, skipped by the batch path alike.
        assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(clip))
        assert (codes < 0).sum() == (~clip.valid_mask()).sum()


@options
def test_codes_and_features_equal_the_batch_path_on_real_msrc12(msrc12_dir, body_components, velocity_span_s):
    clips = [s.clip for s in load_msrc12(msrc12_dir, persons=[4, 5], gestures=[5])]
    feat, book = fitted(clips, n_words=64, body_components=body_components, velocity_span_s=velocity_span_s)
    path = FramePath(FrameModel.of(feat, book))
    for clip in clips:
        codes, features, state = live_codes(path, clip)
        assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(clip))
        assert (codes < 0).sum() == (~clip.valid_mask()).sum()
        assert (codes >= 0).sum() > len(state.history)  # the history ring wraps


def test_a_frame_in_another_layout_is_mapped_first():
    clips = labelled_clips("kinect-v1", n_classes=2, per_class=2)
    feat, book = fitted(clips, body_components=4, velocity_span_s=0.2)
    path = FramePath(FrameModel.of(feat, book))
    codes, features, _ = live_codes(path, clips[0], wire_layout="kinect-v2")
    assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(clips[0]))


def test_lost_joints_are_filled_from_the_previous_frame_or_the_frame_is_refused(kinect_clips):
    feat, book = fitted(kinect_clips)
    path = FramePath(FrameModel.of(feat, book))
    clip = kinect_clips[1]
    frames = np.ascontiguousarray(clip.positions, dtype=np.float32)
    index = np.arange(20, dtype=np.int64)
    state = path.new_state()
    damaged = frames[3].copy()
    damaged[[4, 9]] = np.nan
    parents = np.asarray(get_layout("kinect-v1").parents)
    root = int(np.flatnonzero(parents < 0)[0])
    around = [root, *np.flatnonzero(parents == root)]
    rootless = frames[2].copy()
    rootless[around] = 0.0  # a Kinect that lost its hip centre lost the joints around it too
    # A root never seen, nor any of its children: nowhere to start the body from.
    assert path.code(rootless, index, state, clip.fps, 0.25) == LOST_JOINTS
    rootless = frames[2].copy()
    rootless[root] = np.nan
    assert path.code(rootless, index, state, clip.fps, 0.25) >= 0 and state.filled
    # It stands at its first child's position (bones run root outwards).
    first_child = get_layout("kinect-v1").bones()[0, 1]
    np.testing.assert_array_equal(state.positions[root], frames[2][first_child])
    state.reset()
    # Joints never seen yet sit at their parents' (their bones collapsed), so the stream starts.
    assert path.code(damaged, index, state, clip.fps, 0.25) >= 0 and state.filled
    first = frames[3].astype(np.float64)
    first[4] = first[parents[4]]
    first[9] = first[parents[9]]
    np.testing.assert_array_equal(state.positions, first)
    state.reset()
    assert path.code(frames[2], index, state, clip.fps, 0.25) >= 0 and not state.filled
    assert path.code(damaged, index, state, clip.fps, 0.25) >= 0 and state.filled
    filled = frames[3].copy()
    filled[[4, 9]] = frames[2][[4, 9]]
    np.testing.assert_array_equal(state.positions, filled)
    zeros = frames[4].copy()
    zeros[:6] = 0.0  # Kinect reports lost joints as exact zeros; 6 of 20 is over a quarter
    assert path.code(zeros, index, state, clip.fps, 0.25) == LOST_JOINTS
    np.testing.assert_array_equal(state.positions, filled)  # a refused frame leaves the state alone
    assert path.code(np.zeros_like(frames[4]), index, state, clip.fps, 0.25) == NO_SKELETON
    inf = frames[4].copy()
    inf[7, 1] = np.inf
    assert path.code(inf, index, state, clip.fps, 0.25) >= 0 and state.filled


@options
def test_filled_frames_code_as_the_batch_path_on_the_filled_clip(kinect_clips, body_components, velocity_span_s):
    feat, book = fitted(kinect_clips, body_components=body_components, velocity_span_s=velocity_span_s)
    path = FramePath(FrameModel.of(feat, book))
    clip = kinect_clips[1]
    damaged, filled = clip.positions.copy(), clip.positions.copy()
    # A shoulder (spanning the body frame) and an elbow lost, and a refused frame between.
    for t in range(3, clip.n_frames, 5):
        damaged[t, [4, 9]] = np.nan
        filled[t, [4, 9]] = filled[t - 1, [4, 9]]
    damaged[15, :8] = 0.0
    codes, features, _ = live_codes(path, dataclasses.replace(clip, positions=damaged))
    assert codes[15] == LOST_JOINTS and (np.delete(codes, 15) >= 0).all()
    assert_live_equals_batch(codes, features, feat, book, feat.transform_positions(np.delete(filled, 15, axis=0),
                                                                                   clip.fps))


@options
def test_a_clip_with_lost_joints_codes_offline_as_live(kinect_clips, body_components, velocity_span_s):
    """Offline features are the live ones: lost joints filled the same way, the same frames refused."""
    feat, book = fitted(kinect_clips, body_components=body_components, velocity_span_s=velocity_span_s)
    path = FramePath(FrameModel.of(feat, book))
    clip = kinect_clips[2]
    damaged = clip.positions.copy()
    damaged[:4, 7] = np.nan  # never seen at the start: at its parent's
    for t in range(5, clip.n_frames, 4):
        damaged[t, [4, 9, 15]] = np.nan
    damaged[11, 3] = 0.0  # Kinect's lost joint
    damaged[20, :6] = np.nan  # over a quarter: refused
    damaged[21] = 0.0  # no skeleton
    lost = dataclasses.replace(clip, positions=damaged)
    codes, features, _ = live_codes(path, lost)
    assert (codes == LOST_JOINTS).sum() == 1 and (codes == NO_SKELETON).sum() == 1
    assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(lost))


@options
def test_a_root_relative_clip_codes_offline_as_live_with_its_root_at_the_origin(kinect_clips, body_components,
                                                                                velocity_span_s):
    """A game engine's or hip-centred tracker's skeleton has its root at exactly (0, 0, 0) in every frame: the
    root is present there, live and offline, and only a lost torso (the root's children zero too) loses it."""
    feat, book = fitted(kinect_clips, body_components=body_components, velocity_span_s=velocity_span_s)
    path = FramePath(FrameModel.of(feat, book))
    clip = kinect_clips[2]
    root = get_layout("kinect-v1").root
    relative = clip.positions - clip.positions[:, root:root + 1]
    assert (relative[:, root] == 0).all()
    whole = dataclasses.replace(clip, positions=relative)
    codes, features, state = live_codes(path, whole)
    assert (codes >= 0).all() and not state.filled
    assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(whole))
    damaged = relative.copy()
    damaged[6, 7] = 0.0  # a lost hand, as Kinect reports it: filled
    torso = [root, *get_layout("kinect-v1").root_children]
    damaged[9, torso] = 0.0  # a lost torso: the root lost with it, and filled from its last position
    damaged[12] = 0.0  # no skeleton
    lost = dataclasses.replace(clip, positions=damaged)
    codes, features, _ = live_codes(path, lost)
    assert codes[12] == NO_SKELETON and (np.delete(codes, 12) >= 0).all()
    assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(lost))
    filled = relative.copy()
    filled[6, 7] = filled[5, 7]
    filled[9, torso] = filled[8, torso]
    np.testing.assert_allclose(features[np.delete(np.arange(clip.n_frames), 12)],
                               feat.transform_positions(np.delete(filled, 12, axis=0), clip.fps), rtol=0, atol=1e-8)


@options
def test_reset_forgets_the_previous_frames_and_a_stream_shorter_than_the_span_reaches_its_first(
        kinect_clips, body_components, velocity_span_s):
    feat, book = fitted(kinect_clips, body_components=body_components, velocity_span_s=velocity_span_s)
    path = FramePath(FrameModel.of(feat, book))
    clip = kinect_clips[2]
    _, _, state = live_codes(path, clip)
    state.reset()
    index = np.arange(20, dtype=np.int64)
    restart = np.ascontiguousarray(clip.positions[7:10], dtype=np.float32)  # 3 frames; the span is 6 at 30 fps
    codes = np.array([path.code(f, index, state, clip.fps, 0.25) for f in restart])
    # Rates reach back to the restart's first frame (0 on it), exactly as the batch path on a clip starting there.
    batch = feat.transform_positions(clip.positions[7:10], clip.fps)
    np.testing.assert_array_equal(codes, book.predict(batch))
    np.testing.assert_allclose(path.features(state), batch[-1], rtol=0, atol=1e-8)


def test_a_degenerate_body_frame_gets_the_pca_centre_as_in_batch(kinect_clips):
    feat, book = fitted(kinect_clips, body_components=8, velocity_span_s=0.2)
    path = FramePath(FrameModel.of(feat, book))
    layout = get_layout("kinect-v1")
    clip = kinect_clips[0]
    positions = clip.positions.copy()
    # Zero-length hip and shoulder bones: both hips at the hip centre, both shoulders at the shoulder
    # centre, so there is no left-right axis.
    for side in ("left", "right"):
        positions[10:14, layout.index(f"hip_{side}")] = positions[10:14, layout.index("hip_center")]
        positions[10:14, layout.index(f"shoulder_{side}")] = positions[10:14, layout.index("shoulder_center")]
    degenerate = dataclasses.replace(clip, positions=positions)
    batch = feat.transform_clip(degenerate)
    body = slice(12, 20)  # after the 6 LPP features and their rates
    np.testing.assert_allclose(batch[10:14, body] * feat.feature_scale_[body] + feat.feature_mean_[body], 0.0,
                               atol=1e-12)
    codes, features, _ = live_codes(path, degenerate)
    assert_live_equals_batch(codes, features, feat, book, batch)


def test_zero_length_bone_gives_finite_features_equal_to_batch(kinect_clips):
    feat, book = fitted(kinect_clips, body_components=8)
    path = FramePath(FrameModel.of(feat, book))
    layout = get_layout("kinect-v1")
    clip = kinect_clips[0]
    positions = clip.positions.copy()
    positions[:, layout.index("hand_left")] = positions[:, layout.index("wrist_left")]
    damaged = Clip(positions, clip.fps, clip.layout)
    codes, features, _ = live_codes(path, damaged)
    assert np.isfinite(features).all()
    assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(damaged))


def test_parts_that_do_not_fit_are_refused(kinect_clips):
    feat, book = fitted(kinect_clips)
    narrow = Codebook.from_centers(book.cluster_centers_[:, :5])
    with pytest.raises(ValueError, match="codebook centres"):
        FramePath(FrameModel.of(feat, narrow))
    body, body_book = fitted(kinect_clips, body_components=4)
    model = FrameModel.of(body, body_book)
    with pytest.raises(ValueError, match="needs the body projection"):
        FramePath(dataclasses.replace(model, body_basis=None))
    with pytest.raises(ValueError, match="body projection"):
        FramePath(dataclasses.replace(model, body_basis=model.body_basis[:-3]))


# The heading-frame block and acceleration, alone, together and beside the body block.
HEADING_OPTIONS = pytest.mark.parametrize("options", [
    dict(heading_components=3, velocity_span_s=0.2),
    dict(acceleration=True),
    dict(acceleration=True, velocity_span_s=0.2),
    dict(body_components=4, heading_components=2, acceleration=True, velocity_span_s=0.2),
])


@HEADING_OPTIONS
def test_heading_block_and_acceleration_codes_equal_the_batch_path(kinect_clips, options):
    feat, book = fitted(kinect_clips, **options)
    path = FramePath(FrameModel.of(feat, book))
    assert len(path.features(path.new_state())) == feat.n_features_out
    for clip in kinect_clips[::4]:
        codes, features, _ = live_codes(path, clip)
        assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(clip))


def test_acceleration_equals_the_batch_path_past_the_rings_length(generated_clips):
    feat, book = fitted(generated_clips, n_words=32, heading_components=3, acceleration=True, velocity_span_s=0.2)
    path = FramePath(FrameModel.of(feat, book))
    test = MotionGenerator(fps=120.0, seed=23, dropout=0.1).stream(n_segments=3)
    codes, features, state = live_codes(path, test)
    assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(test))
    assert (codes >= 0).sum() > len(state.rates)  # the rates' ring wraps


@HEADING_OPTIONS
def test_heading_block_and_acceleration_equal_the_batch_path_on_real_msr_action3d(msr_dir, options):
    clips = load_msr_action3d(msr_dir, subjects=(1, 2, 3), actions=(1, 2, 8))
    feat, book = fitted(clips, n_words=64, **options)
    path = FramePath(FrameModel.of(feat, book))
    for clip in clips[:6]:
        codes, features, _ = live_codes(path, clip)
        assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(clip))
        assert (codes < 0).sum() == (~clip.valid_mask()).sum()


def test_acceleration_after_a_reset_reaches_back_to_the_restart_as_batch(kinect_clips):
    feat, book = fitted(kinect_clips, heading_components=3, acceleration=True, velocity_span_s=0.2)
    path = FramePath(FrameModel.of(feat, book))
    clip = kinect_clips[2]
    _, _, state = live_codes(path, clip)
    state.reset()
    index = np.arange(20, dtype=np.int64)
    restart = np.ascontiguousarray(clip.positions[7:11], dtype=np.float32)  # shorter than the 6-frame span
    codes = np.array([path.code(f, index, state, clip.fps, 0.25) for f in restart])
    batch = feat.transform_positions(clip.positions[7:11], clip.fps)
    np.testing.assert_array_equal(codes, book.predict(batch))
    np.testing.assert_allclose(path.features(state), batch[-1], rtol=0, atol=1e-8)


def test_a_heading_model_without_its_projection_is_refused(kinect_clips):
    feat, book = fitted(kinect_clips, heading_components=3)
    model = FrameModel.of(feat, book)
    with pytest.raises(ValueError, match="needs the heading projection"):
        FramePath(dataclasses.replace(model, heading_basis=None))
    with pytest.raises(ValueError, match="heading projection"):
        FramePath(dataclasses.replace(model, heading_basis=model.heading_basis[:, :-1]))


def test_position_weight_codes_equal_the_batch_path(kinect_clips):
    # The weight is folded into feature_scale_, which the kernel divides by: nothing of its own to compute.
    feat, book = fitted(kinect_clips, body_components=4, velocity_span_s=0.2, position_weight=2.0)
    path = FramePath(FrameModel.of(feat, book))
    for clip in kinect_clips[::4]:
        codes, features, _ = live_codes(path, clip)
        assert_live_equals_batch(codes, features, feat, book, feat.transform_clip(clip))


@pytest.mark.parametrize("options, block, absent", [
    (dict(body_components=8, velocity_span_s=0.2), "body frame (axes, project)", "heading frame (axes, project)"),
    (dict(heading_components=3, acceleration=True, velocity_span_s=0.2), "heading frame (axes, project)",
     "body frame (axes, project)"),
])
def test_stages_redo_the_frame_with_the_position_blocks(kinect_clips, options, block, absent):
    feat, book = fitted(kinect_clips, **options)
    path = FramePath(FrameModel.of(feat, book))
    clip = kinect_clips[0]
    index = np.arange(20, dtype=np.int64)
    state = path.new_state()
    frames = np.ascontiguousarray(clip.positions, dtype=np.float32)
    for frame in frames[:9]:
        path.code(frame, index, state, clip.fps, 0.25)
    want = path.code(frames[9], index, state, clip.fps, 0.25)
    stages = path.stages(frames[9], index, state, clip.fps, 0.25)
    assert block in stages and absent not in stages
    assert [call() for call in stages.values()][-1] == want
