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


def test_a_partly_filled_ring_spreads_over_its_frames_scaled_and_a_resized_one_keeps_the_newest():
    joints = np.random.default_rng(1).normal(size=(14, 4, 3))
    ring = PoseRing(10, 4)
    ring.push(joints[0])
    assert ring.spread(1) is None  # one frame has no spread, however the body moves
    for frame in joints[1:7]:
        ring.push(frame)
    assert ring.spread() is None and ring.spread(8) is None
    # Scaled to the whole ring's 10 frames, as a movement's spread grows with the time it spans.
    np.testing.assert_allclose(ring.spread(7), window_spreads(joints[:7], 7)[0] * 10 / 7, rtol=1e-12)
    for frame in joints[7:]:
        ring.push(frame)
    smaller, larger = ring.resized(4), ring.resized(20)
    np.testing.assert_allclose(smaller.spread(), window_spreads(joints[-4:], 4)[0], rtol=1e-12)
    np.testing.assert_allclose(larger.spread(10), window_spreads(joints[-10:], 10)[0] * 2, rtol=1e-12)
    assert larger.spread() is None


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
    assert recognizer._still.spread(2) is None  # the frames before the restart are forgotten


def test_a_source_restarted_after_a_still_spell_is_judged_on_its_new_frames():
    bundle = small_bundle(null_threshold=0.0)
    messages, n_idle = _idle_then_action()
    threshold = float(np.median(window_spreads(bundle.featurizer.normalised_joints(
        np.stack([m.joints for m in messages[:n_idle]])), round(FPS))) * 1.5)
    recognizer = StreamRecognizer(replace(bundle, still_threshold=threshold), restart_gap=50)
    still = [d for d in map(recognizer.process, messages[:n_idle]) if d is not None]
    assert still and all(d.why == "still" for d in still)
    # The squats numbered from 0 again: a restarted source, whose first decisions see none of the still frames.
    squats = [replace(m, seq=k, t=m.t) for k, m in enumerate(messages[n_idle + round(FPS):])]
    after = [d for d in map(recognizer.process, squats[:2 * round(FPS)]) if d is not None and d.scores]
    assert recognizer.counters.restarts == 1
    assert after and not any(d.still for d in after)


def test_a_body_still_from_the_streams_first_frame_starts_no_action():
    bundle = small_bundle(null_threshold=0.0)
    messages, n_idle = _idle_then_action()
    threshold = float(np.median(window_spreads(bundle.featurizer.normalised_joints(
        np.stack([m.joints for m in messages[:n_idle]])), round(FPS))) * 1.5)
    recognizer = StreamRecognizer(replace(bundle, still_threshold=threshold))
    # The first decisions come at three quarters of the shortest window, before a full window of frames.
    decisions = [d for d in map(recognizer.process, messages[:n_idle]) if d is not None]
    assert decisions and decisions[0].seq < round(FPS) - 1
    assert all(d.why == "still" and not d.events for d in decisions)


def test_stillness_goes_by_the_models_shortest_window_whatever_windows_serve_it():
    bundle = small_bundle(null_threshold=0.0)
    messages, n_idle = _idle_then_action()
    # A threshold inside the squats' 1 s spreads, so the shorter 0.5 s spreads would be judged otherwise.
    threshold = float(np.median(window_spreads(bundle.featurizer.normalised_joints(
        np.stack([m.joints for m in messages[n_idle:]])), round(FPS))))
    still = replace(bundle, still_threshold=threshold)
    # Served with a 0.5 s window besides: the spread is still taken over the model's 1 s, as calibrated.
    plain, shorter = StreamRecognizer(still), StreamRecognizer(still, window_lengths_s=(0.5, *bundle.window_lengths_s))
    judged = [{d.seq: d.still for d in map(r.process, messages) if d is not None} for r in (plain, shorter)]
    common = sorted(set(judged[0]) & set(judged[1]) - set(range(round(FPS))))
    assert len(common) > 20 and any(judged[0][s] for s in common) and not all(judged[0][s] for s in common)
    assert [judged[1][s] for s in common] == [judged[0][s] for s in common]
