"""The motion generator: seeded, kinematically sound, upright, and with distinguishable classes."""

from __future__ import annotations

import numpy as np
import pytest

from tabow.streamer.generated import ACTIONS, MotionGenerator
from tabow.streamer.layouts import get_layout


def bone_lengths(positions: np.ndarray, layout: str) -> np.ndarray:
    """(T, J-1) lengths of every parent-child bone."""
    bones = get_layout(layout).bones()
    return np.linalg.norm(positions[:, bones[:, 1]] - positions[:, bones[:, 0]], axis=-1)


def runs(labels: np.ndarray) -> list[tuple[str, int, int]]:
    edges = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    starts, ends = np.r_[0, edges], np.r_[edges, len(labels)]
    return [(str(labels[s]), int(s), int(e)) for s, e in zip(starts, ends)]


def test_same_seed_same_output_different_seed_different():
    a = MotionGenerator(seed=7).stream(n_segments=3)
    b = MotionGenerator(seed=7).stream(n_segments=3)
    c = MotionGenerator(seed=8).stream(n_segments=3)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.frame_labels, b.frame_labels)
    assert a.positions.shape != c.positions.shape or not np.allclose(a.positions, c.positions)


@pytest.mark.parametrize("layout", ["kinect-v1", "hdm05", "hdm05-23", "msr-action3d", "coco-17"])
def test_clip_shape_layout_and_labels(layout):
    clip = MotionGenerator(layout=layout, fps=15.0).clip("squat", duration_s=2.0, subject="ann")
    n_joints = get_layout(layout).n_joints
    assert clip.positions.shape == (30, n_joints, 3)
    assert clip.positions.dtype == np.float32
    assert (clip.layout, clip.label, clip.subject, clip.fps) == (layout, "squat", "ann", 15.0)
    assert clip.valid.shape == (30,) and clip.valid.all()


def test_repetitions_set_the_length():
    gen = MotionGenerator(seed=1)
    short = gen.clip("bow", repetitions=1)
    long = gen.clip("bow", repetitions=4)
    # bow's cycle is 2.5 s, plus a 0.6 s ramp at each end, at 30 fps
    assert short.n_frames == round((1 * 2.5 + 1.2) * 30)
    assert long.n_frames == round((4 * 2.5 + 1.2) * 30)


@pytest.mark.parametrize("layout", ["kinect-v1", "hdm05"])
def test_bone_lengths_constant_per_performer_and_differ_across_performers(layout):
    gen = MotionGenerator(layout=layout, noise=0.0, seed=3)
    first = bone_lengths(gen.clip("jumping-jack", subject="a").positions, layout)
    again = bone_lengths(gen.clip("kick-left", subject="a").positions, layout)
    other = bone_lengths(gen.clip("jumping-jack", subject="b").positions, layout)
    assert np.ptp(first, axis=0).max() < 1e-5
    np.testing.assert_allclose(again, first[:1].repeat(len(again), 0), atol=1e-5)
    assert np.abs(other[0] - first[0]).max() > 0.01


def test_performers_vary_in_size_within_human_range():
    gen = MotionGenerator(noise=0.0, seed=5)
    head = get_layout("kinect-v1").index("head")
    heights = np.array([gen.clip("bow", subject=f"p{i}").positions[0, head, 1] for i in range(12)])
    # head-centre height of a 1.75 m reference is about 1.62 m; scales 0.8-1.2 times per-bone proportions
    assert heights.min() > 1.62 * 0.8 * 0.85 and heights.max() < 1.62 * 1.2 * 1.15
    assert np.ptp(heights) > 0.1


@pytest.mark.parametrize("action", ACTIONS)
def test_skeleton_stands_upright_on_the_floor(action):
    layout = get_layout("kinect-v1")
    clip = MotionGenerator(noise=0.0, seed=2).clip(action)
    feet = [layout.index(j) for j in ("ankle_left", "foot_left", "ankle_right", "foot_right")]
    head_y = clip.positions[:, layout.index("head"), 1]
    feet_y = clip.positions[:, feet, 1]
    assert (head_y > feet_y.max(axis=1) + 0.3).all()
    floor = feet_y.min(axis=1)
    hop = 0.07 * 1.2 if action == "jumping-jack" else 1e-5
    assert (floor > -1e-5).all() and (floor < hop).all()


def test_classes_separate_with_nearest_centroid_across_performers():
    clips = MotionGenerator(seed=0).library(n_per_class=8, n_subjects=4)

    def features(clip):
        # per-joint motion energy, blind to where the performer stands and faces and to body size
        energy = clip.positions.var(axis=0).sum(axis=1)
        return energy / np.linalg.norm(energy)

    x = np.array([features(c) for c in clips])
    y = np.array([c.label for c in clips])
    train = np.array([c.subject in ("s1", "s2") for c in clips])
    centroids = np.array([x[train & (y == a)].mean(axis=0) for a in ACTIONS])
    distance = np.linalg.norm(x[~train, None] - centroids[None], axis=-1)
    predicted = np.asarray(ACTIONS)[distance.argmin(axis=1)]
    # chance is 1/7; seeds 0-11 score 0.82-1.0 (jumping-jack and arm-circle share most arm energy)
    assert (predicted == y[~train]).mean() >= 0.8


def test_library_covers_every_class_and_subject():
    clips = MotionGenerator(seed=0).library(n_per_class=3, n_subjects=2)
    assert len(clips) == 3 * len(ACTIONS)
    assert sorted({c.label for c in clips}) == sorted(ACTIONS)
    assert {c.subject for c in clips} == {"s1", "s2"}


@pytest.mark.parametrize("fill", ["zero", "nan"])
def test_dropped_frames_are_flagged_and_blank(fill):
    clip = MotionGenerator(dropout=0.2, seed=4, dropout_fill=fill).clip("punch", duration_s=60.0)
    lost = ~clip.valid
    assert 0.1 < lost.mean() < 0.3
    if fill == "zero":
        assert (clip.positions[lost] == 0).all()
    else:
        assert np.isnan(clip.positions[lost]).all()
    assert np.isfinite(clip.positions[~lost]).all() and (np.abs(clip.positions[~lost]).sum(axis=(1, 2)) > 0).all()
    # lost tracking comes in runs, not isolated frames
    assert len([r for r in runs(lost) if r[0] == "True"]) < lost.sum() / 2


def test_stream_labels_cover_the_segments_in_order():
    actions = ["wave-right", "squat", "punch", "bow"]
    clip = MotionGenerator(noise=0.0, seed=9).stream(actions, idle_s=(0.5, 1.0))
    assert clip.label == "" and clip.frame_labels.shape == (clip.n_frames,)
    spans = runs(clip.frame_labels)
    assert [s[0] for s in spans] == ["", "wave-right", "", "squat", "", "punch", "", "bow", ""]
    gaps = np.array([e - s for label, s, e in spans if label == ""])
    assert (gaps >= 0.5 * 30 - 1).all() and (gaps <= 1.0 * 30 + 1).all()

    speed = np.linalg.norm(np.diff(clip.positions, axis=0), axis=-1).sum(axis=1)
    moving = np.array([speed[s:e - 1].mean() for label, s, e in spans if label])
    idle = np.array([speed[s:e - 1].mean() for label, s, e in spans if not label])
    assert moving.min() > 2 * idle.max()


def test_stream_transitions_are_smooth():
    clip = MotionGenerator(noise=0.0, seed=12).stream(n_segments=6, idle_s=(0.0, 0.5))
    step = np.linalg.norm(np.diff(clip.positions, axis=0), axis=-1)
    # a hand at 7.5 m/s moves 0.25 m a frame at 30 fps; a cut between poses (arms up to arms down) jumps ~1 m
    assert step.max() < 0.25


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="unknown action 'jog'"):
        MotionGenerator().clip("jog")
    with pytest.raises(ValueError, match="no generator rig reaches layout 'blazepose-33'"):
        MotionGenerator(layout="blazepose-33")
    with pytest.raises(ValueError, match="dropout"):
        MotionGenerator(dropout=1.0)
    with pytest.raises(ValueError, match="seed must be a whole number >= 0 .*, got None"):
        MotionGenerator(seed=None)
    with pytest.raises(ValueError, match="stream actions"):
        MotionGenerator().stream(["bow", "idle"])
    with pytest.raises(ValueError, match="frames"):
        MotionGenerator().clip("bow", duration_s=0.01)


def test_every_clip_of_a_generator_has_an_id_of_its_own():
    # The demo named a decision's three nearest library clips, and every clip of an action was
    # generated:seed=0:<action>, so the three read alike.
    library = MotionGenerator(seed=0).library(n_per_class=5, n_subjects=3)
    sources = [c.source for c in library]
    assert len(set(sources)) == len(sources)
    assert sources[:2] == [f"generated:seed=0:{library[0].label}:s1:1", f"generated:seed=0:{library[0].label}:s2:2"]
