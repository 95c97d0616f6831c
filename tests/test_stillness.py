"""Stillness: the pose spread of a window, batch and live, its threshold, and the engine's use of it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from engine_support import FPS, generated_stream, small_bundle
from tabow.engine.frame_path import FramePath
from tabow.engine.recognizer import StreamRecognizer
from tabow.engine.stillness import PoseRing, calibrate_still_threshold, window_spreads
from tabow.streamer.generated import MotionGenerator
from tabow.streamer.protocol import FrameMessage


def test_spread_of_a_hand_worked_window():
    # Two joints: one still, one jumping 0.1 m either side of its mean along x.
    joints = np.zeros((4, 2, 3))
    joints[:, 1, 0] = [0.1, -0.1, 0.1, -0.1]
    np.testing.assert_allclose(window_spreads(joints, 4), [0.05])
    np.testing.assert_allclose(window_spreads(joints, 2), [0.05, 0.05, 0.05])
    assert window_spreads(joints, 5).shape == (0,)
    with pytest.raises(ValueError, match="n_frames"):
        window_spreads(joints, 0)


def test_the_live_ring_equals_the_batch_spread_as_it_wraps():
    joints = np.random.default_rng(0).normal(size=(47, 6, 3))
    ring = PoseRing(10, 6)
    live = []
    for frame in joints:
        assert ring.spread() is None or ring.full
        ring.push(frame)
        live.append(ring.spread())
    assert live[:9] == [None] * 9
    np.testing.assert_allclose(live[9:], window_spreads(joints, 10), rtol=1e-12)
    ring.clear()
    assert ring.spread() is None


def test_the_threshold_is_a_quantile_of_training_spreads():
    spreads = np.linspace(0.0, 1.0, 101)
    assert calibrate_still_threshold(spreads, 0.01) == pytest.approx(0.01)
    with pytest.raises(ValueError, match="quantile"):
        calibrate_still_threshold(spreads, 1.0)
    with pytest.raises(ValueError, match="NaN"):
        calibrate_still_threshold(np.array([0.1, np.nan]), 0.01)
    with pytest.raises(ValueError, match="no training window"):
        calibrate_still_threshold(np.array([]), 0.01)


def test_the_frame_path_holds_the_featurizers_normalised_joints():
    bundle = small_bundle()
    clip = MotionGenerator("kinect-v1", fps=FPS, seed=4).clip("squat")
    path = FramePath(bundle.frame_model())
    state, index = path.new_state(), np.arange(20, dtype=np.int64)
    batch = bundle.featurizer.normalised_joints(clip.positions)
    for t in range(0, 40, 7):
        path.code(clip.positions[t], index, state, clip.fps, 0.25)
        np.testing.assert_allclose(path.joints(state), batch[t], atol=1e-9)


def _idle_then_action(seconds_idle: float = 4.0):
    generator = MotionGenerator("kinect-v1", fps=FPS, seed=5)
    idle = generator.clip("idle", duration_s=seconds_idle, subject="s1")
    act = generator.clip("squat", subject="s1", repetitions=4)
    positions = np.concatenate([idle.positions, act.positions])
    return [FrameMessage("cam", s, s / FPS, "kinect-v1", p.copy(), FPS) for s, p in enumerate(positions)], idle.n_frames


def test_a_still_body_is_no_action_and_a_moving_one_is_named():
    bundle = small_bundle(null_threshold=0.0)
    messages, n_idle = _idle_then_action()
    # Between the still performer and the squats of the same generator.
    threshold = float(np.median(window_spreads(bundle.featurizer.normalised_joints(
        np.stack([m.joints for m in messages[:n_idle]])), round(FPS))) * 1.5)
    for still_threshold, still_named in ((None, True), (threshold, False)):
        recognizer = StreamRecognizer(replace(bundle, still_threshold=still_threshold))
        decisions = [d for d in map(recognizer.process, messages) if d is not None]
        # Decisions whose shortest window lies wholly in the still part, and those wholly in the squats.
        still = [d for d in decisions if round(FPS) <= d.seq < n_idle]
        moving = [d for d in decisions if d.seq >= n_idle + 2 * round(FPS)]
        assert still and moving
        assert any(d.raw_label is not None for d in still) == still_named
        assert np.mean([d.raw_label == "squat" for d in moving]) > 0.8


def test_a_stream_restart_forgets_the_still_frames():
    bundle = replace(small_bundle(null_threshold=0.0), still_threshold=1e6)  # every full window is still
    recognizer = StreamRecognizer(bundle)
    stream = generated_stream()
    messages = [FrameMessage("cam", s, s / FPS, "kinect-v1", p.copy(), FPS) for s, p in
                enumerate(stream.positions[:90])]
    decisions = [d for d in map(recognizer.process, messages) if d is not None]
    assert all(d.raw_label is None for d in decisions if d.seq >= round(FPS))
    recognizer.reset()
    # Until the shortest window is full again, nothing counts as still.
    early = [d for d in map(recognizer.process, messages[:round(FPS) - 1]) if d is not None and d.scores]
    assert early and all(d.raw_label is not None for d in early)
