"""The per-frame feature pipeline on generated and real clips."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from synthetic_motion import labelled_clips, motion_clip

from tabow.models.frames import FrameFeaturizer, body_frame, body_frame_joints, world_up
from tabow.streamer.clip import Clip


@pytest.fixture(scope="module")
def kinect_clips():
    return labelled_clips("kinect-v1", n_classes=3, per_class=3)


def test_hdm05_is_simplified_to_23_joints():
    clips = labelled_clips("hdm05", n_classes=2, per_class=2, n_frames=40)
    feat = FrameFeaturizer(n_components=5, n_neighbors=10).fit(clips)
    assert (feat.input_layout_, feat.layout_) == ("hdm05", "hdm05-23")
    assert feat.lpp_.mean_.shape == (253,)
    assert feat.transform_clip(clips[0]).shape == (40, 5)


def test_invalid_frames_are_skipped(kinect_clips):
    clip = kinect_clips[0]
    valid = np.ones(clip.n_frames, dtype=bool)
    valid[:5] = False
    positions = clip.positions.copy()
    positions[10] = np.nan
    damaged = Clip(positions, clip.fps, clip.layout, valid=valid)
    feat = FrameFeaturizer(n_components=4, n_neighbors=10).fit([damaged, *kinect_clips[1:]])
    assert feat.n_fit_frames_ == sum(c.n_frames for c in kinect_clips) - 6
    out = feat.transform_clip(damaged)
    assert out.shape == (clip.n_frames - 6, 4) and np.isfinite(out).all()
    np.testing.assert_allclose(out[:5], feat.transform_clip(clip)[5:10])


def test_same_motion_by_a_larger_rotated_performer_gives_the_same_features(kinect_clips):
    feat = FrameFeaturizer(n_components=6, n_neighbors=10).fit(kinect_clips)
    base = motion_clip("kinect-v1", 1, seed=7)
    moved = motion_clip("kinect-v1", 1, seed=7, scale=1.3, rotation=Rotation.random(random_state=1).as_matrix(),
                        offset=np.array([1.0, 0.2, 2.5]))
    np.testing.assert_allclose(feat.transform_clip(moved), feat.transform_clip(base), atol=1e-4)


def test_lpp_subsample_is_bounded_and_stratified(kinect_clips):
    feat = FrameFeaturizer(n_components=3, n_neighbors=10, max_lpp_samples=90).fit(kinect_clips)
    assert feat.n_fit_frames_ == 9 * 60
    assert feat.lpp_.n_fit_samples_ == 90


def test_layout_errors(kinect_clips):
    with pytest.raises(ValueError, match="clip 1 .* has layout 'hdm05', expected 'kinect-v1'"):
        FrameFeaturizer().fit([kinect_clips[0], motion_clip("hdm05", 0)])
    feat = FrameFeaturizer(n_components=3, n_neighbors=10).fit(kinect_clips)
    with pytest.raises(ValueError, match="featurizer expects 'kinect-v1'"):
        feat.transform_clip(motion_clip("hdm05", 0))
    with pytest.raises(ValueError, match="usable frames"):
        FrameFeaturizer(n_neighbors=30).fit([motion_clip("kinect-v1", 0, n_frames=10)])


def read_msr(path) -> Clip:
    """MSR-Action3D skeleton text: 20 lines of ``x y z c`` per frame; all-zero frames are untracked."""
    rows = np.loadtxt(path, dtype=np.float64)
    positions = rows[:, :3].reshape(-1, 20, 3)
    return Clip(positions, 15.0, "msr-action3d", valid=np.abs(positions).sum(axis=(1, 2)) > 0, source=str(path))


@pytest.mark.data
def test_real_msr_clips(msr_dir):
    clips = [read_msr(msr_dir / f"a{a:02d}_s0{s}_e01_skeleton3D.txt") for a in (2, 6, 14, 20) for s in (1, 3)]
    feat = FrameFeaturizer(n_components=20).fit(clips)
    assert feat.layout_ == "msr-action3d" and feat.lpp_.mean_.shape == (190,)
    assert feat.lpp_.pca_energy_kept_ >= 0.99
    assert feat.n_fit_frames_ == sum(int(c.valid.sum()) for c in clips)
    features = feat.transform_clip(clips[0])
    assert features.shape == (clips[0].valid.sum(), 20) and np.isfinite(features).all()


def test_velocity_and_standardisation(kinect_clips):
    feat = FrameFeaturizer(n_components=6, n_neighbors=10, velocity=True, standardize=True).fit(kinect_clips)
    assert feat.n_features_out == 12
    train = np.concatenate([feat.transform_clip(c) for c in kinect_clips])
    np.testing.assert_allclose(train.mean(axis=0), 0.0, atol=1e-9)
    np.testing.assert_allclose(train.std(axis=0), 1.0, atol=1e-9)
    clip = kinect_clips[2]
    pose = feat.pose_features(clip.positions)
    raw_rate = np.diff(pose, axis=0) * clip.fps
    scaled = feat.transform_clip(clip)
    np.testing.assert_allclose(scaled[1:, 6:] * feat.feature_scale_[6:] + feat.feature_mean_[6:], raw_rate,
                               atol=1e-9)
    # A motion played twice as fast has twice the rate of change per second.
    fast = Clip(clip.positions[::2], clip.fps, clip.layout)
    fast_rate = feat.transform_clip(fast)[1:, 6:] * feat.feature_scale_[6:] + feat.feature_mean_[6:]
    assert np.abs(fast_rate).mean() > 1.5 * np.abs(raw_rate).mean()


def test_velocity_needs_fps(kinect_clips):
    feat = FrameFeaturizer(n_components=4, n_neighbors=10, velocity=True).fit(kinect_clips)
    with pytest.raises(ValueError, match="positive fps"):
        feat.transform_positions(kinect_clips[0].positions)


def test_body_frame_is_invariant_to_a_global_rotation_and_translation():
    rng = np.random.default_rng(3)
    positions = rng.normal(size=(15, 20, 3))
    joints = tuple(body_frame_joints("msr-action3d"))
    moved = positions @ Rotation.random(random_state=4).as_matrix().T + np.array([0.5, -2.0, 3.0])
    base, degenerate = body_frame(positions, joints)
    np.testing.assert_allclose(body_frame(moved, joints)[0], base, atol=1e-9)
    assert not degenerate.any()
    # The axes are orthonormal: the hips' midpoint is the origin and the shoulders' midpoint lies on +y.
    left_hip, right_hip, left_shoulder, right_shoulder = joints
    np.testing.assert_allclose(base[:, left_hip] + base[:, right_hip], 0.0, atol=1e-9)
    shoulders = 0.5 * (base[:, left_shoulder] + base[:, right_shoulder])
    np.testing.assert_allclose(shoulders[:, [0, 2]], 0.0, atol=1e-9)
    np.testing.assert_allclose(shoulders[:, 1], np.linalg.norm(
        0.5 * (positions[:, left_shoulder] + positions[:, right_shoulder] - positions[:, left_hip]
               - positions[:, right_hip]), axis=1), rtol=1e-9)


def test_body_frame_flags_degenerate_frames():
    joints = tuple(body_frame_joints("kinect-v1"))
    positions = np.random.default_rng(5).normal(size=(3, 20, 3))
    positions[1] = 1.0  # every joint at one point: no spine
    positions[2, list(joints)] = [[0, 0, 0], [0, 0, 0], [0, 1, 0], [0, 1, 0]]  # left and right coincide
    coordinates, degenerate = body_frame(positions, joints)
    assert degenerate.tolist() == [False, True, True]
    assert np.all(coordinates[1:] == 0.0) and np.isfinite(coordinates).all()


def test_body_block_features(kinect_clips):
    feat = FrameFeaturizer(n_components=6, n_neighbors=10, velocity=True, standardize=True,
                           body_components=4).fit(kinect_clips)
    assert feat.n_features_out == 2 * (6 + 4)
    plain = FrameFeaturizer(n_components=6, n_neighbors=10, velocity=True, standardize=True).fit(kinect_clips)
    clip = kinect_clips[1]
    # The distance block and its rate come first, unchanged by the body block.
    np.testing.assert_allclose(feat.transform_clip(clip)[:, :12], plain.transform_clip(clip), atol=1e-9)
    moved = motion_clip("kinect-v1", 1, seed=7, scale=1.3, rotation=Rotation.random(random_state=2).as_matrix(),
                        offset=np.array([-1.0, 0.5, 2.0]))
    np.testing.assert_allclose(feat.transform_clip(moved), feat.transform_clip(motion_clip("kinect-v1", 1, seed=7)),
                               atol=1e-4)
    # A degenerate frame (the skeleton collapsed to a point) gets the PCA centre: finite, as the training mean.
    positions = clip.positions.copy()
    positions[5] = positions[5, 0]
    body = feat.transform_positions(positions, clip.fps)[5, 12:16]
    np.testing.assert_allclose(body * feat.feature_scale_[12:16] + feat.feature_mean_[12:16], 0.0, atol=1e-9)


def test_body_block_needs_a_known_layout():
    clips = labelled_clips("hdm05", n_classes=2, per_class=2, n_frames=40)
    FrameFeaturizer(n_components=3, n_neighbors=10, body_components=2).fit(clips)  # hdm05-23 is known
    with pytest.raises(ValueError, match="no body frame"):
        body_frame_joints("hdm05")


def test_velocity_span(kinect_clips):
    feat = FrameFeaturizer(n_components=4, n_neighbors=10, velocity=True, velocity_span_s=0.1).fit(kinect_clips)
    clip = kinect_clips[0]  # 30 fps: the span is 3 frames
    pose = feat.pose_features(clip.positions)
    rate = feat.transform_clip(clip)[:, 4:]
    np.testing.assert_allclose(rate[3:], (pose[3:] - pose[:-3]) * clip.fps / 3, atol=1e-9)
    np.testing.assert_allclose(rate[1:3], (pose[1:3] - pose[0]) * clip.fps / np.array([[1.0], [2.0]]), atol=1e-9)
    assert np.all(rate[0] == 0.0)
    # At twice the frame rate the same span covers twice the frames, so a motion's rate is unchanged.
    slow = Clip(np.repeat(clip.positions, 2, axis=0)[1:], 2 * clip.fps, clip.layout)
    np.testing.assert_allclose(feat.transform_clip(slow)[7::2, 4:], rate[4:], atol=1e-9)


def test_heading_frame_keeps_the_vertical():
    rng = np.random.default_rng(6)
    positions = rng.normal(size=(15, 20, 3))
    joints = tuple(body_frame_joints("msr-action3d"))
    up = world_up("msr-action3d")
    base, degenerate = body_frame(positions, joints, up)
    assert not degenerate.any()
    # A turn about the vertical and a shift change nothing; each joint's height above the hips is kept.
    turned = positions @ Rotation.from_rotvec(1.1 * up).as_matrix().T + np.array([0.5, -2.0, 3.0])
    np.testing.assert_allclose(body_frame(turned, joints, up)[0], base, atol=1e-9)
    hips = 0.5 * (positions[:, joints[0]] + positions[:, joints[1]])
    np.testing.assert_allclose(base[..., 1], positions[..., 1] - hips[:, None, 1], atol=1e-9)
    # A lean (a tilt away from the vertical) is seen, unlike in the body frame.
    tilted = positions @ Rotation.from_rotvec([0.4, 0.0, 0.0]).as_matrix().T
    assert np.abs(body_frame(tilted, joints, up)[0] - base).max() > 0.1
    np.testing.assert_allclose(body_frame(tilted, joints)[0], body_frame(positions, joints)[0], atol=1e-9)


def test_heading_block_features(kinect_clips):
    feat = FrameFeaturizer(n_components=6, n_neighbors=10, velocity=True, standardize=True, body_components=4,
                           heading_components=3).fit(kinect_clips)
    assert feat.n_features_out == 2 * (6 + 4 + 3)
    body = FrameFeaturizer(n_components=6, n_neighbors=10, velocity=True, standardize=True,
                           body_components=4).fit(kinect_clips)
    clip = kinect_clips[1]
    # The heading block comes after the distance and body blocks, which it leaves as they are.
    np.testing.assert_allclose(feat.transform_clip(clip)[:, :20], body.transform_clip(clip), atol=1e-9)
    turn = Rotation.from_rotvec(0.8 * world_up("kinect-v1")).as_matrix()
    turned = motion_clip("kinect-v1", 1, seed=7, rotation=turn, offset=np.array([-1.0, 0.5, 2.0]))
    plain = motion_clip("kinect-v1", 1, seed=7)
    np.testing.assert_allclose(feat.transform_clip(turned), feat.transform_clip(plain), atol=1e-4)
    tilt = Rotation.from_rotvec([0.5, 0.0, 0.0]).as_matrix()
    tilted = feat.transform_clip(motion_clip("kinect-v1", 1, seed=7, rotation=tilt))
    np.testing.assert_allclose(tilted[:, :20], feat.transform_clip(plain)[:, :20], atol=1e-4)
    assert np.abs(tilted[:, 20:23] - feat.transform_clip(plain)[:, 20:23]).max() > 0.1


def test_heading_block_needs_a_known_vertical():
    clips = labelled_clips("coco-17", n_classes=2, per_class=2, n_frames=40)
    FrameFeaturizer(n_components=3, n_neighbors=10, body_components=2).fit(clips)  # a body frame exists
    with pytest.raises(ValueError, match="no world vertical"):
        FrameFeaturizer(n_components=3, n_neighbors=10, heading_components=2).fit(clips)


def test_acceleration(kinect_clips):
    feat = FrameFeaturizer(n_components=4, n_neighbors=10, velocity=True, velocity_span_s=0.1,
                           acceleration=True).fit(kinect_clips)
    assert feat.n_features_out == 12
    clip = kinect_clips[0]  # 30 fps: the span is 3 frames
    features = feat.transform_clip(clip)
    rate, acceleration = features[:, 4:8], features[:, 8:]
    np.testing.assert_allclose(acceleration[3:], (rate[3:] - rate[:-3]) * clip.fps / 3, atol=1e-9)
    assert np.all(acceleration[0] == 0.0)
    with pytest.raises(ValueError, match="acceleration needs velocity"):
        FrameFeaturizer(n_components=4, n_neighbors=10, acceleration=True).fit(kinect_clips)


def test_position_weight_scales_the_position_blocks_only(kinect_clips):
    params = dict(n_components=6, n_neighbors=10, velocity=True, standardize=True, body_components=4)
    plain = FrameFeaturizer(**params).fit(kinect_clips)
    weighted = FrameFeaturizer(**params, position_weight=2.0).fit(kinect_clips)
    clip = kinect_clips[1]
    np.testing.assert_allclose(weighted.transform_clip(clip)[:, :12], plain.transform_clip(clip)[:, :12], atol=1e-9)
    np.testing.assert_allclose(weighted.transform_clip(clip)[:, 12:], 2.0 * plain.transform_clip(clip)[:, 12:],
                               atol=1e-9)
    with pytest.raises(ValueError, match="position_weight must be positive"):
        FrameFeaturizer(**params, position_weight=0.0).fit(kinect_clips)


def test_column_groups_split_the_columns_by_block_or_by_derivative_order(kinect_clips):
    feat = FrameFeaturizer(n_components=4, n_neighbors=10, velocity=True, acceleration=True, body_components=3,
                           heading_components=2).fit(kinect_clips)
    # Columns: [LPP 0-3, rate 4-7, acc 8-11, body 12-14, rate 15-17, acc 18-20, heading 21-22, rate 23-24, acc 25-26].
    by_block = feat.column_groups("feature")
    assert [g.tolist() for g in by_block] == [list(range(0, 12)), list(range(12, 21)), list(range(21, 27))]
    by_order = feat.column_groups("derivative")
    assert [g.tolist() for g in by_order] == [[0, 1, 2, 3, 12, 13, 14, 21, 22], [4, 5, 6, 7, 15, 16, 17, 23, 24],
                                              [8, 9, 10, 11, 18, 19, 20, 25, 26]]
    plain = FrameFeaturizer(n_components=4, n_neighbors=10).fit(kinect_clips)
    assert [g.tolist() for g in plain.column_groups("feature")] == [[0, 1, 2, 3]]
    with pytest.raises(ValueError, match="known: feature, derivative"):
        feat.column_groups("joint")
