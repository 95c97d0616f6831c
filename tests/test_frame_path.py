"""The compiled per-frame path equals the batch featurizer + codebook, and handles lost joints as specified."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from synthetic_motion import labelled_clips

from tabow.engine.frame_path import LOST_JOINTS, NO_SKELETON, FramePath
from tabow.models.bundle_file import FrameModel
from tabow.models.codebook import Codebook
from tabow.models.frames import FrameFeaturizer
from tabow.streamer.clip import Clip
from tabow.streamer.datasets import load_msr_action3d
from tabow.streamer.layouts import get_layout, mapping


def fitted(clips, velocity=True, standardize=True, n_words=24):
    feat = FrameFeaturizer(n_components=6, n_neighbors=10, velocity=velocity, standardize=standardize).fit(clips)
    book = Codebook(n_words=n_words, n_init=1).fit(np.concatenate(feat.transform(clips)))
    return feat, book


def live_codes(path, clip, wire_layout=None):
    """Codes of every frame of ``clip`` through the path, sent in ``wire_layout`` (default the clip's)."""
    wire_layout = wire_layout or clip.layout
    index = mapping(wire_layout, path.input_layout).astype(np.int64)
    positions = clip.positions
    if wire_layout != clip.layout:
        # The wire frame holds the clip's joints where the mapping reads them, and junk elsewhere.
        positions = np.full((clip.n_frames, get_layout(wire_layout).n_joints, 3), 7.0, dtype=np.float32)
        positions[:, index] = clip.positions
    state = path.new_state()
    frames = np.ascontiguousarray(positions, dtype=np.float32)
    return np.array([path.code(f, index, state, clip.fps, 0.25) for f in frames]), state


def placed(clips):
    """The clips away from the origin: a joint exactly at (0, 0, 0) is Kinect's mark of a lost joint."""
    return [dataclasses.replace(c, positions=(c.positions + [0.1, 0.9, 2.0]).astype(np.float32)) for c in clips]


@pytest.fixture(scope="module")
def kinect_clips():
    return placed(labelled_clips("kinect-v1", n_classes=3, per_class=3))


@pytest.mark.parametrize("velocity", [True, False])
def test_codes_equal_the_batch_path(kinect_clips, velocity):
    feat, book = fitted(kinect_clips, velocity=velocity, standardize=velocity)
    path = FramePath(FrameModel.of(feat, book))
    for clip in kinect_clips[::4]:
        codes, _ = live_codes(path, clip)
        np.testing.assert_array_equal(codes, book.predict(feat.transform_clip(clip)))


def test_codes_equal_the_batch_path_on_real_msr_action3d(msr_dir):
    clips = load_msr_action3d(msr_dir, subjects=(1, 2, 3), actions=(1, 2, 8))
    feat, book = fitted(clips, n_words=64)
    path = FramePath(FrameModel.of(feat, book))
    for clip in clips[:6]:
        codes, _ = live_codes(path, clip)
        # Kinect's untracked frames are all zeros: refused live, skipped by the batch path alike.
        np.testing.assert_array_equal(codes[codes >= 0], book.predict(feat.transform_clip(clip)))
        assert (codes < 0).sum() == (~clip.valid_mask()).sum()


def test_a_frame_in_another_layout_is_mapped_first():
    clips = placed(labelled_clips("kinect-v1", n_classes=2, per_class=2))
    feat, book = fitted(clips)
    path = FramePath(FrameModel.of(feat, book))
    codes, _ = live_codes(path, clips[0], wire_layout="kinect-v2")
    np.testing.assert_array_equal(codes, book.predict(feat.transform_clip(clips[0])))


def test_lost_joints_are_filled_from_the_previous_frame_or_the_frame_is_refused(kinect_clips):
    feat, book = fitted(kinect_clips)
    path = FramePath(FrameModel.of(feat, book))
    clip = kinect_clips[1]
    frames = np.ascontiguousarray(clip.positions, dtype=np.float32)
    index = np.arange(20, dtype=np.int64)
    state = path.new_state()
    damaged = frames[3].copy()
    damaged[[4, 9]] = np.nan
    assert path.code(damaged, index, state, clip.fps, 0.25) == LOST_JOINTS  # nothing to fill from yet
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


def test_reset_forgets_the_previous_frame_for_velocity(kinect_clips):
    feat, book = fitted(kinect_clips)
    path = FramePath(FrameModel.of(feat, book))
    clip = kinect_clips[2]
    codes, state = live_codes(path, clip)
    state.reset()
    index = np.arange(20, dtype=np.int64)
    fresh = path.code(np.ascontiguousarray(clip.positions[7], dtype=np.float32), index, state, clip.fps, 0.25)
    # A first frame has rate 0, exactly as the batch path's first frame of a clip starting there.
    assert fresh == book.predict(feat.transform_positions(clip.positions[7:9], clip.fps))[0]


def test_zero_length_bone_gives_finite_features_equal_to_batch(kinect_clips):
    feat, book = fitted(kinect_clips)
    path = FramePath(FrameModel.of(feat, book))
    layout = get_layout("kinect-v1")
    clip = kinect_clips[0]
    positions = clip.positions.copy()
    positions[:, layout.index("hand_left")] = positions[:, layout.index("wrist_left")]
    damaged = Clip(positions, clip.fps, clip.layout)
    codes, _ = live_codes(path, damaged)
    np.testing.assert_array_equal(codes, book.predict(feat.transform_clip(damaged)))


def test_parts_that_do_not_fit_are_refused(kinect_clips):
    feat, book = fitted(kinect_clips)
    narrow = Codebook.from_centers(book.cluster_centers_[:, :5])
    with pytest.raises(ValueError, match="codebook centres"):
        FramePath(FrameModel.of(feat, narrow))


def test_a_model_with_features_the_kernel_does_not_compute_is_refused(kinect_clips):
    feat, book = fitted(kinect_clips)
    feat.body_components = 4
    with pytest.raises(ValueError, match="body_components"):
        FramePath(FrameModel.of(feat, book))
