"""Which frames a model uses and how their lost joints are filled, offline as the live engine does."""

from __future__ import annotations

import dataclasses

import numpy as np
from synthetic_motion import labelled_clips, motion_clip

from tabow.models.frames import FrameFeaturizer, usable_frames, usable_positions
from tabow.models.lost_joints import fill_lost_joints
from tabow.streamer.layouts import get_layout

KINECT = get_layout("kinect-v1")


def test_lost_joints_keep_their_last_position_or_stand_at_their_parent():
    clip = motion_clip("kinect-v1", 0, n_frames=8)
    positions = clip.positions.copy()
    child = int(KINECT.bones()[5, 1])
    parent = int(KINECT.parents[child])
    positions[:2, child] = np.nan  # never seen yet
    positions[4:6, child] = 0.0  # lost after it was seen
    valid = np.ones(8, bool)
    valid[3] = False  # a frame never sent: not the last position
    filled, usable, lost = fill_lost_joints(positions, valid, "kinect-v1", "kinect-v1")
    np.testing.assert_array_equal(usable, valid)
    np.testing.assert_array_equal(filled[:2, child], positions[:2, parent])
    np.testing.assert_array_equal(filled[4:6, child], positions[[2, 2], child])
    others = np.delete(np.arange(KINECT.n_joints), child)
    np.testing.assert_array_equal(filled[valid][:, others], positions[valid][:, others])
    assert lost[:, child].sum() == 4 and lost.sum() == 4


def test_frames_over_a_quarter_lost_or_without_a_root_to_start_from_are_not_used():
    clip = motion_clip("kinect-v1", 0, n_frames=6)
    positions = clip.positions.copy()
    positions[1, :6] = np.nan  # 6 of 20
    positions[2, :5] = np.nan  # 5 of 20: filled
    positions[3] = 0.0  # no skeleton
    root = KINECT.root
    positions[0, [root, *np.flatnonzero(np.asarray(KINECT.parents) == root)]] = np.nan  # no root to start from
    damaged = dataclasses.replace(clip, positions=positions)
    np.testing.assert_array_equal(usable_frames(damaged), [False, False, True, False, True, True])
    kept = usable_positions(damaged)
    assert kept.shape == (3, 20, 3) and np.isfinite(kept).all()
    assert np.isnan(usable_positions(damaged, observed=True)[0, :5]).all()


def test_a_complete_clip_is_used_as_it_is():
    clip = motion_clip("kinect-v1", 1, n_frames=5)
    np.testing.assert_array_equal(usable_positions(clip), clip.positions)
    assert usable_frames(clip).all()


def test_reference_bone_lengths_come_from_the_bones_seen_whole():
    clips = labelled_clips("kinect-v1", n_classes=2, per_class=2)
    feat = FrameFeaturizer(n_components=4, n_neighbors=10).fit(clips)
    damaged = []
    for k, clip in enumerate(clips):
        positions = clip.positions.copy()
        positions[1::2, 7 + k] = np.nan  # lost in every other frame: filled from a frame before, a stale bone
        damaged.append(dataclasses.replace(clip, positions=positions))
    lost = FrameFeaturizer(n_components=4, n_neighbors=10).fit(damaged)
    np.testing.assert_allclose(lost.normalizer_.bone_lengths_, feat.normalizer_.bone_lengths_, rtol=1e-5)
    assert lost.n_fit_frames_ == feat.n_fit_frames_


def test_a_root_never_seen_whole_is_measured_as_filled():
    clips = labelled_clips("kinect-v1", n_classes=2, per_class=2)
    root = KINECT.root
    damaged = []
    for clip in clips:
        positions = clip.positions.copy()
        positions[:, root] = np.nan  # stands at its first child's in every frame
        damaged.append(dataclasses.replace(clip, positions=positions))
    feat = FrameFeaturizer(n_components=4, n_neighbors=10).fit(damaged)
    children = np.flatnonzero(np.asarray(KINECT.parents) == root)
    assert (feat.normalizer_.bone_lengths_[children] > 0).sum() == len(children) - 1
    assert np.isfinite(feat.transform_clip(damaged[0])).all()


def test_a_root_at_the_origin_is_lost_only_with_a_child():
    """Kinect reports a lost joint at exactly (0, 0, 0); a root-relative skeleton has its root there always."""
    clip = motion_clip("kinect-v1", 0, n_frames=6)
    root, children = KINECT.root, KINECT.root_children
    relative = clip.positions - clip.positions[:, root:root + 1]
    filled, usable, lost = fill_lost_joints(relative, np.ones(6, bool), "kinect-v1", "kinect-v1")
    assert usable.all() and not lost.any() and filled is relative
    relative[2, [root, *children]] = 0.0  # a Kinect that lost its lower torso (a frame of MSRC-12's P1_1_1_p28)
    relative[3, 7] = 0.0
    relative[4] = 0.0
    relative[5, children[0]] = 0.0  # one child lost: the root at the origin may be a camera's lost one
    filled, usable, lost = fill_lost_joints(relative, np.ones(6, bool), "kinect-v1", "kinect-v1")
    np.testing.assert_array_equal(usable, [True, True, True, True, False, True])
    assert lost[2].sum() == 1 + len(children) and lost[3].tolist() == [j == 7 for j in range(20)] and lost[4].all()
    assert np.flatnonzero(lost[5]).tolist() == [root, children[0]]
    np.testing.assert_array_equal(filled[2, [root, *children]], relative[1, [root, *children]])
    np.testing.assert_array_equal(lost, KINECT.lost(relative))
