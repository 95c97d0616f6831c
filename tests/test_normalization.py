"""Bone-length normalisation: reference lengths, directions kept, live path equal to batch path."""

from __future__ import annotations

import numpy as np
import pytest

from tabow.models.normalization import BoneLengthNormalizer, path_matrix
from tabow.streamer.layouts import get_layout

LAYOUT = get_layout("kinect-v1")


def random_skeleton(rng: np.random.Generator, n_frames: int, lengths: np.ndarray) -> np.ndarray:
    """Frames of random bone directions with fixed per-bone lengths (indexed by child joint)."""
    out = np.zeros((n_frames, LAYOUT.n_joints, 3))
    out[:, LAYOUT.root] = rng.normal(size=(n_frames, 3))
    for parent, child in LAYOUT.bones():
        direction = rng.normal(size=(n_frames, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        out[:, child] = out[:, parent] + direction * lengths[child]
    return out


def bone_lengths(positions: np.ndarray) -> np.ndarray:
    bones = LAYOUT.bones()
    return np.linalg.norm(positions[:, bones[:, 1]] - positions[:, bones[:, 0]], axis=2)


@pytest.fixture
def two_performers():
    rng = np.random.default_rng(0)
    small = rng.uniform(0.05, 0.4, LAYOUT.n_joints)
    large = small * 1.5
    return rng, small, large, [random_skeleton(rng, 30, small), random_skeleton(rng, 10, large)]


def test_reference_is_mean_over_frames_and_output_bones_have_it(two_performers):
    rng, small, large, clips = two_performers
    norm = BoneLengthNormalizer("kinect-v1").fit(clips)
    expected = (30 * small + 10 * large) / 40
    expected[LAYOUT.root] = 0
    np.testing.assert_allclose(norm.bone_lengths_, expected)
    assert norm.n_fit_frames_ == 40
    out = norm.transform(clips[1])
    bones = LAYOUT.bones()
    np.testing.assert_allclose(bone_lengths(out), np.broadcast_to(expected[bones[:, 1]], (10, len(bones))))


def test_directions_and_root_are_kept(two_performers):
    _, _, _, clips = two_performers
    norm = BoneLengthNormalizer("kinect-v1").fit(clips)
    src, out = clips[1], norm.transform(clips[1])
    bones = LAYOUT.bones()
    unit = lambda p: (p[:, bones[:, 1]] - p[:, bones[:, 0]]) / bone_lengths(p)[..., None]  # noqa: E731
    np.testing.assert_allclose(unit(out), unit(src), atol=1e-12)
    np.testing.assert_allclose(out[:, LAYOUT.root], src[:, LAYOUT.root])


def test_already_reference_sized_skeleton_is_unchanged():
    rng = np.random.default_rng(3)
    lengths = rng.uniform(0.1, 0.3, LAYOUT.n_joints)
    clip = random_skeleton(rng, 5, lengths)
    norm = BoneLengthNormalizer("kinect-v1").fit([clip])
    np.testing.assert_allclose(norm.transform(clip), clip, atol=1e-12)


def test_zero_length_bone_keeps_child_at_parent_without_nan(two_performers):
    _, _, _, clips = two_performers
    norm = BoneLengthNormalizer("kinect-v1").fit(clips)
    frame = clips[0][:1].copy()
    hand = LAYOUT.index("hand_left")
    frame[0, hand] = frame[0, LAYOUT.index("wrist_left")]
    out = norm.transform(frame)
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out[0, hand], out[0, LAYOUT.index("wrist_left")])


def test_invalid_frames_and_lost_joints_are_ignored_in_fit():
    rng = np.random.default_rng(4)
    lengths = rng.uniform(0.1, 0.3, LAYOUT.n_joints)
    clip = random_skeleton(rng, 6, lengths)
    clip[1] *= 10  # marked invalid below
    clip[2, 5] = np.nan  # its bones are left out of that frame, the others kept
    clip[3] = np.nan
    valid = np.array([True, False, True, True, True, True])
    norm = BoneLengthNormalizer("kinect-v1").fit([clip], valid_list=[valid])
    assert norm.n_fit_frames_ == 4
    expected = lengths.copy()
    expected[LAYOUT.root] = 0
    np.testing.assert_allclose(norm.bone_lengths_, expected)
    touching = {5, *np.flatnonzero(np.asarray(LAYOUT.parents) == 5)}
    held = np.array([0 if j == LAYOUT.root else 3 if j in touching else 4 for j in range(LAYOUT.n_joints)])
    np.testing.assert_array_equal(norm.n_bone_frames_, held)


def test_a_bone_no_frame_holds_has_no_length():
    rng = np.random.default_rng(5)
    clip = random_skeleton(rng, 4, rng.uniform(0.1, 0.3, LAYOUT.n_joints))
    leaf = int(LAYOUT.bones()[-1, 1])
    clip[:, leaf] = np.nan
    norm = BoneLengthNormalizer("kinect-v1").fit([clip])
    assert norm.bone_lengths_[leaf] == 0 and norm.n_bone_frames_[leaf] == 0
    assert np.isfinite(norm.transform(np.nan_to_num(clip))).all()


def test_bad_input():
    with pytest.raises(ValueError, match=r"positions_list\[0\] has shape \(4, 19, 3\)"):
        BoneLengthNormalizer("kinect-v1").fit([np.zeros((4, 19, 3))])
    with pytest.raises(ValueError, match="no valid"):
        BoneLengthNormalizer("kinect-v1").fit([np.full((2, 20, 3), np.nan)])


def test_path_matrix_counts_bones_to_root():
    path = path_matrix(LAYOUT)
    assert path.shape == (20, 19)
    assert path[LAYOUT.root].sum() == 0
    assert path[LAYOUT.index("hand_left")].sum() == 6  # hip, spine, shoulder centre, shoulder, elbow, wrist


def test_transform_takes_what_fit_takes_so_a_pipeline_runs_on_one_x():
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import FunctionTransformer

    rng = np.random.default_rng(7)
    lengths = rng.uniform(0.1, 0.3, LAYOUT.n_joints)
    # Equal lengths too: a list of (T, J, 3) clips of one T is still clips, not one clip.
    clips = [random_skeleton(rng, n, lengths * s) for n, s in ((5, 1.0), (7, 1.3), (5, 0.8))]
    norm = BoneLengthNormalizer("kinect-v1").fit(clips)
    out = BoneLengthNormalizer("kinect-v1").fit_transform(clips)
    assert isinstance(out, list) and [o.shape for o in out] == [c.shape for c in clips]
    for o, c in zip(out, clips):
        np.testing.assert_array_equal(o, norm.transform(c))  # one (T, J, 3) array stays an array
    # In a Pipeline, with labels passed as y (not taken for valid_list).
    pipe = make_pipeline(BoneLengthNormalizer("kinect-v1"),
                         FunctionTransformer(lambda xs: np.stack([x.mean(axis=(0, 1)) for x in xs])))
    assert pipe.fit_transform(clips, ["a", "b", "a"]).shape == (3, 3)
    np.testing.assert_allclose(pipe.transform(clips[:2]), pipe[-1].transform(norm.transform(clips[:2])))
    with pytest.raises(ValueError, match=r"positions\[1\] has shape \(5, 19, 3\)"):
        norm.transform([clips[0], np.zeros((5, 19, 3))])
