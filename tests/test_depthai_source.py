"""DepthAI source on real depthai 3.x objects: conversion, a host-only pipeline, no-device errors."""

from __future__ import annotations

import contextlib
import datetime
from collections.abc import Iterator

import numpy as np
import pytest

dai = pytest.importorskip("depthai")

from tabow.streamer.depthai_source import (  # noqa: E402
    DepthAISource,
    LayoutMismatch,
    MeasuredRate,
    NoDeviceError,
    find_device,
    keypoints_to_frame,
)
from tabow.streamer.person_tracks import PersonTracker, person_centre, torso_joints  # noqa: E402
from tabow.streamer.protocol import EndOfStream, FrameMessage, decode, encode_frame  # noqa: E402


def _detections(people_mm: np.ndarray, conf: np.ndarray, seq: int, t: float) -> "dai.SpatialImgDetections":
    """Real SpatialImgDetections: people_mm (P, J, 3) camera-frame millimetres, conf (P, J)."""
    message = dai.SpatialImgDetections()
    detections = []
    for joints, scores in zip(people_mm, conf):
        detection = dai.SpatialImgDetection()
        detection.confidence = 0.9
        detection.setKeypoints([
            dai.SpatialKeypoint(0.5, 0.5, 0.0, float(x), float(y), float(z), float(c), 0, "")
            for (x, y, z), c in zip(joints, scores)
        ])
        detections.append(detection)
    message.detections = detections
    message.setSequenceNum(seq)
    message.setTimestamp(datetime.timedelta(seconds=t))
    return message


def _people(n_people: int = 2, n_joints: int = 17, seed: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    mm = rng.uniform(-800, 800, (n_people, n_joints, 3)).astype(np.float32)
    mm[..., 2] = rng.uniform(1500, 3000, (n_people, n_joints))
    return mm, rng.uniform(0.5, 1.0, (n_people, n_joints)).astype(np.float32)


def test_conversion_of_real_depthai_messages() -> None:
    mm, conf = _people()
    mm[0, 3, 2] = 0.0  # no stereo match
    conf[1, 7] = 0.1  # below threshold
    frames = keypoints_to_frame(_detections(mm, conf, 9, 1.5), "coco-17", "oak", 9, 1.5, fps=30.0)
    assert [f.stream for f in frames] == ["oak/0", "oak/1"]
    for person, frame in enumerate(frames):
        expected = mm[person] * np.float32(1e-3) * np.array([-1, 1, 1], np.float32)
        keep = frame.valid
        np.testing.assert_allclose(frame.joints[keep], expected[keep], rtol=1e-6)
        np.testing.assert_allclose(frame.conf, conf[person], rtol=1e-6)
        assert (frame.seq, frame.t, frame.layout) == (9, 1.5, "coco-17")
        assert decode(encode_frame(frame)).valid.tolist() == keep.tolist()
    assert not frames[0].valid[3] and frames[0].valid.sum() == 16
    assert not frames[1].valid[7] and frames[1].valid.sum() == 16


def test_conversion_rejects_wrong_keypoint_count() -> None:
    mm, conf = _people(n_joints=17)
    with pytest.raises(LayoutMismatch, match=r"17 keypoints, layout blazepose-33 needs 33 \(--layout coco-17\?\)"):
        keypoints_to_frame(_detections(mm, conf, 0, 0.0), "blazepose-33", "oak", 0, 0.0)


def test_a_bad_keypoint_is_lost_and_a_bare_box_is_skipped_not_the_frame() -> None:
    mm, conf = _people()
    conf[0, 2], mm[0, 4, 0], mm[1, 5, 2] = np.nan, np.inf, 150_000.0  # NaN score, inf, 150 m away
    message = _detections(mm, conf, 3, 0.1)
    message.detections = [message.detections[0], dai.SpatialImgDetection(), message.detections[1]]
    frames = keypoints_to_frame(message, "coco-17", "oak", 3, 0.1)
    assert [f.stream for f in frames] == ["oak/0", "oak/2"]  # the box without keypoints gives no frame
    assert frames[0].valid.sum() == 15 and not frames[0].valid[[2, 4]].any() and frames[0].conf[2] == 0.0
    assert frames[1].valid.sum() == 16 and not frames[1].valid[5]
    decode(encode_frame(frames[0]))  # a frame the protocol takes


def test_coordinates_follow_the_length_unit_the_message_states() -> None:
    mm, conf = _people()
    message = _detections(mm / 1000, conf, 0, 0.0)
    message.unit = dai.LengthUnit.METER
    frames = keypoints_to_frame(message, "coco-17", "oak", 0, 0.0)
    np.testing.assert_allclose(frames[0].joints[:, 2], mm[0, :, 2] / 1000, rtol=1e-5)


class _DetectionPlayer(dai.node.ThreadedHostNode):
    """A host node that emits real SpatialImgDetections built from arrays, as a pose network would."""

    def __init__(self) -> None:
        super().__init__()
        self.out = self.createOutput()
        self.takes: list = []
        self.fps = 30.0
        self.seq_step = 1  # camera frames per network output
        self.times: list[float] | None = None  # capture times, when not one every 1/fps

    def run(self) -> None:
        for k, (mm, conf) in enumerate(self.takes):
            if not self.isRunning():
                return
            t = 10.0 + k / self.fps if self.times is None else self.times[k]
            self.out.send(_detections(mm, conf, k * self.seq_step, t))


def _standing(x_mm: float, n_joints: int, seed: int) -> np.ndarray:
    """A person's keypoints (J, 3) mm around ``x_mm`` across, 2.5 m away, jittering by a few cm."""
    rng = np.random.default_rng(seed)
    mm = rng.uniform(-250, 250, (n_joints, 3)).astype(np.float32)
    mm[:, 0] += x_mm
    mm[:, 2] += 2500
    return mm


def _crowd(xs_mm: list[float], n_joints: int, seq: int) -> tuple[np.ndarray, np.ndarray]:
    """People standing at ``xs_mm`` (in that order in the message), all keypoints confident."""
    people = np.stack([_standing(x, n_joints, seq * 10 + k) for k, x in enumerate(xs_mm)]) if xs_mm else \
        np.zeros((0, n_joints, 3), np.float32)
    return people, np.full(people.shape[:2], 0.9, np.float32)


@contextlib.contextmanager
def _playing(takes: list, model: str = "coco-17", fps: float = 30.0, seq_step: int = 1,
             times: list[float] | None = None) -> Iterator[DepthAISource]:
    """A source reading ``takes`` (people's keypoints per frame, captured at ``fps`` or at ``times``, numbered
    every ``seq_step`` camera frames) through a host-only pipeline."""
    with dai.Pipeline(False) as pipeline:
        player = pipeline.create(_DetectionPlayer)
        player.takes, player.fps, player.seq_step, player.times = takes, fps, seq_step, times
        source = DepthAISource(model=model, camera="cam", timeout_s=0.5).attach(pipeline, player.out)
        pipeline.start()
        try:
            with source:
                yield source
        finally:
            pipeline.stop()
            pipeline.wait()


def test_host_only_pipeline_carries_detections_through_the_source() -> None:
    # One person at -1 m, joined in every other frame by one at +1 m, listed first.
    takes = [_crowd([1000.0, -1000.0] if seq % 2 else [-1000.0], 33, seq) for seq in range(6)]
    with _playing(takes, "blazepose-33") as source:
        items = list(source)
    frames = [m for m in items if isinstance(m, FrameMessage)]
    assert len(frames) == sum(len(mm) for mm, _ in takes) == 9
    assert source.counters["messages"] == 6 and source.counters["frames"] == 9
    # The player sent its takes and fell silent, as a stalled camera does: the source stopped and said so.
    assert source.counters["timeouts"] == 1
    first = [f for f in frames if f.stream == "cam/0"]
    assert [f.seq for f in first] == list(range(6))
    np.testing.assert_allclose([f.t for f in first], 10.0 + np.arange(6) / 30, atol=1e-6)
    np.testing.assert_allclose(first[2].joints[:, 2], takes[2][0][0, :, 2] / 1000, rtol=1e-6)
    # The person at -1 m (x = +1 m once turned to Kinect's axes) keeps stream cam/0 wherever the message lists them.
    assert all(np.nanmean(f.joints[:, 0]) > 0.5 for f in first)
    second = [f for f in frames if f.stream == "cam/1"]
    assert [f.seq for f in second] == [1, 3, 5] and all(np.nanmean(f.joints[:, 0]) < -0.5 for f in second)
    assert {m.stream: m.seq for m in items if isinstance(m, EndOfStream)} == {"cam/0": 6, "cam/1": 6}


def test_a_network_of_another_layout_stops_the_source_naming_the_layout_it_gives() -> None:
    takes = [_crowd([0.0], 17, 0), *(_crowd([0.0], 33, seq) for seq in range(1, 10))]
    read = []
    with _playing(takes, "coco-17") as source:
        with pytest.raises(LayoutMismatch, match=r"33 keypoints, layout coco-17 needs 17 \(--layout blazepose-33\?\)"):
            read.extend(source)
    assert source.counters["messages"] == 4 and source.counters["rejected"] == 3
    # The person followed before gets their end before the source stops.
    assert [(type(m).__name__, m.stream, m.seq) for m in read] == [("FrameMessage", "cam/0", 0),
                                                                    ("EndOfStream", "cam/0", 1)]


def test_a_source_read_in_part_gives_the_ends_of_the_streams_it_started() -> None:
    takes = [_crowd([-1000.0, 1000.0], 17, seq) for seq in range(6)]
    with _playing(takes) as source:
        items = iter(source)
        read = [next(items) for _ in range(5)]  # stopped on person 0's third frame
        ends = source.unended()
    assert [(f.stream, f.seq) for f in read] == [("cam/0", 0), ("cam/1", 0), ("cam/0", 1), ("cam/1", 1), ("cam/0", 2)]
    assert ends == [EndOfStream("cam/0", 3), EndOfStream("cam/1", 2)]
    assert source.unended() == []


def test_a_person_gone_over_a_second_ends_their_stream_and_comes_back_on_a_new_one() -> None:
    here, nobody = (lambda seq: _crowd([0.0], 17, seq)), (lambda seq: _crowd([], 17, seq))
    takes = [here(s) for s in range(5)] + [nobody(s) for s in range(5, 40)] + [here(s) for s in range(40, 45)]
    with _playing(takes) as source:
        items = list(source)
    # 10 + seq/30 s: the person last seen at seq 4 is gone over 1 s at seq 35.
    assert [(m.stream, m.seq, type(m).__name__) for m in items] == [
        *[("cam/0", s, "FrameMessage") for s in range(5)], ("cam/0", 5, "EndOfStream"),
        *[("cam/1", s, "FrameMessage") for s in range(40, 45)], ("cam/1", 45, "EndOfStream")]


def test_a_person_reported_twice_stays_one_track_and_a_clock_stepping_back_keeps_them() -> None:
    tracker = PersonTracker()
    here = np.array([0.0, 0.0, 2.5])
    assert tracker.assign(here[None], 0.0) == [0]
    # Two boxes on one person: the second is a duplicate, not someone new who then takes turns with them.
    assert tracker.assign(np.stack([here + 0.05, here - 0.05]), 1 / 30) in ([0, None], [None, 0])
    ids = [tracker.assign((here + [0.01 * (k % 2), 0, 0])[None], (k + 2) / 30) for k in range(30)]
    assert ids == [[0]] * 30 and [t.id for t in tracker.tracks] == [0]
    # The camera's clock steps back 5 s: the person keeps their track, and it still expires in time.
    assert tracker.assign(here[None], 32 / 30 - 5.0) == [0]
    assert tracker.expire(32 / 30 - 5.0 + 0.5) == [] and [t.id for t in tracker.expire(32 / 30 - 5.0 + 1.1)] == [0]


def test_two_people_who_pass_each_other_keep_their_tracks() -> None:
    tracker = PersonTracker()
    # At one depth, from 1.5 m apart, each walking 1.5 m/s towards and past the other.
    for k in range(60):
        x = 1.5 - 3.0 * k / 59
        ids = tracker.assign(np.array([[x, 0.0, 2.5], [-x, 0.0, 2.5]]), k / 30)
        if abs(x) > 0.2:  # apart: each on their own track (where they overlap, one may be a duplicate)
            assert ids == [0, 1], (k, ids)


def test_tracks_follow_people_through_reordering_and_start_anew_past_their_reach() -> None:
    tracker = PersonTracker(max_jump_m=0.5, max_speed_m_s=2.0, max_gap_s=1.0)
    a, b = np.array([-1.0, 0.0, 2.5]), np.array([1.0, 0.0, 2.5])
    assert tracker.assign(np.stack([a, b]), 0.0) == [0, 1]
    assert tracker.assign(np.stack([b + 0.1, a - 0.1]), 1 / 30) == [1, 0]
    unseen = np.full(3, np.nan)
    assert tracker.assign(np.stack([unseen, a]), 2 / 30) == [None, 0]
    # Person 1 unseen for 0.3 s may have moved 0.5 + 2 * 0.3 = 1.1 m; a jump of 1.5 m is someone new.
    assert tracker.assign(np.stack([b + [1.0, 0, 0], a]), 0.3 + 1 / 30) == [1, 0]
    assert tracker.assign(np.stack([b + [2.5, 0, 0]]), 0.4) == [2]
    # 0 and 1 were last seen at 0.33 s, 2 at 0.4 s.
    assert tracker.expire(1.3) == [] and [t.id for t in tracker.tracks] == [0, 1, 2]
    assert [t.id for t in tracker.expire(1.38)] == [0, 1] and [t.id for t in tracker.tracks] == [2]


def test_a_person_centre_is_their_torso_when_seen_else_any_joint_seen() -> None:
    torso = torso_joints("coco-17")
    joints = np.zeros((17, 3), np.float32)
    joints[torso] = [1.0, 1.0, 2.0]
    joints[0] = [5.0, 5.0, 5.0]  # the nose, far from the torso, does not pull the centre
    np.testing.assert_allclose(person_centre(joints, torso), [1.0, 1.0, 2.0])
    # One shoulder's depth from the wall 2 m behind (stereo at the silhouette's edge) does not move it either.
    joints[torso[0], 2] += 2.0
    np.testing.assert_allclose(person_centre(joints, torso), [1.0, 1.0, 2.0])
    joints[torso] = np.nan
    np.testing.assert_allclose(person_centre(joints, torso), np.nanmedian(joints, axis=0))
    assert np.isnan(person_centre(np.full((17, 3), np.nan, np.float32), torso)).all()


def test_frames_state_the_rate_the_network_delivers_once_it_is_measured() -> None:
    with _playing([_crowd([0.0], 17, seq) for seq in range(45)], fps=12.0) as source:
        frames = [m for m in source if isinstance(m, FrameMessage)]
    # The nominal rate until 5 intervals are seen, 12 being so far from it, then the measured one.
    assert [f.fps for f in frames[:5]] == [30.0] * 5 and [f.fps for f in frames[5:]] == [12.0] * 40


def test_a_network_keeping_up_with_some_camera_frames_states_one_rate() -> None:
    # A 30 fps camera whose network takes every 2nd or 3rd frame (about 11.8 fps): the intervals are 2 or 3
    # camera frames, whose median flipped between 15 and 10 fps and resized the server's windows each time.
    rate, t, rng, stated = MeasuredRate(30.0), 0.0, np.random.default_rng(3), []
    for _ in range(1200):
        t += rng.choice([2, 3], p=[0.46, 0.54]) / 30 + rng.normal(0, 0.003)
        stated.append(rate.update(t))
    changes = sum(a != b for a, b in zip(stated[100:], stated[101:]))
    assert changes <= 1 and abs(stated[-1] - 30 / 2.54) < 1.5


def test_a_network_far_slower_than_the_camera_is_stated_so_early() -> None:
    rate = MeasuredRate(30.0)
    stated = [rate.update(k / 2.0) for k in range(40)]  # 2 fps
    assert stated[:5] == [30.0] * 5 and set(stated[5:]) == {2.0}


def test_a_measured_rate_follows_a_change_but_not_jitter() -> None:
    rate, rng = MeasuredRate(30.0), np.random.default_rng(2)
    times = np.cumsum(1 / 15 * rng.uniform(0.95, 1.05, 90))
    stated = [rate.update(t) for t in times]
    assert set(stated[:5]) == {30.0} and len(set(stated[30:])) == 1 and abs(stated[-1] - 15.0) < 0.5
    faster = times[-1] + np.cumsum(np.full(60, 1 / 30))
    assert [rate.update(t) for t in faster][-1] == 30.0
    assert rate.update(faster[-1]) == 30.0  # a repeated time does not count as an interval


def test_no_device_is_reported() -> None:
    if dai.Device.getAllAvailableDevices():
        pytest.skip("a DepthAI device is connected")
    with pytest.raises(NoDeviceError, match="no DepthAI device found"):
        find_device()
    with pytest.raises(NoDeviceError):
        DepthAISource().open()


def test_source_refuses_unknown_model_and_unopened_use() -> None:
    with pytest.raises(ValueError, match="model"):
        DepthAISource(model="openpose-25")
    with pytest.raises(RuntimeError, match="open"):
        next(iter(DepthAISource()))
    with pytest.raises(ValueError, match="model_id"):
        DepthAISource(model="blazepose-33").open()


def test_a_network_slower_than_the_camera_numbers_its_own_frames() -> None:
    # A 30 fps camera whose network outputs every 3rd frame: seqs step by 3 at the device, by 1 in the streams
    # (the stated 10 fps), so the server reads no frames as lost; a person unseen for 4 outputs is a gap of 4.
    takes = [_crowd([0.0] if k not in range(20, 24) else [], 17, k) for k in range(40)]
    with _playing(takes, fps=10.0, seq_step=3) as source:
        frames = [m for m in source if isinstance(m, FrameMessage)]
    assert [f.seq for f in frames] == [k for k in range(40) if k not in range(20, 24)]
    assert {f.stream for f in frames} == {"cam/0"} and frames[-1].fps == 10.0


def test_one_torso_joints_wild_depth_keeps_the_person_on_their_stream() -> None:
    tracker, torso = PersonTracker(), torso_joints("coco-17")
    ids = []
    for k in range(30):
        joints = _standing(0.0, 17, k) / 1000
        if k % 5 == 2:
            joints[torso[k % 4], 2] += 2.1  # behind the person: the wall, matched at the silhouette's edge
        ids += tracker.assign(person_centre(joints, torso)[None], k / 30)
    assert ids == [0] * 30


def test_a_measured_rate_is_measured_afresh_after_the_clock_steps_back() -> None:
    rate = MeasuredRate(30.0)
    for k in range(60):
        rate.update(100.0 + k / 30)
    # The device restarted, its clock from 0, its network now at 15 fps: the rate follows within a measurement.
    stated = [rate.update(k / 15) for k in range(40)]
    assert stated[0] == 30.0 and stated[-1] == 15.0


def test_outputs_the_hosts_queue_dropped_are_seq_gaps():
    # A host stalled for a second: its queue kept the newest outputs, and the times jump by the 30 it dropped.
    times = [k / 30 for k in range(40)] + [(k + 30) / 30 for k in range(40, 60)]
    with _playing([_crowd([0.0], 17, k) for k in range(60)], times=times) as source:
        frames = [m for m in source if isinstance(m, FrameMessage)]
    assert [f.seq for f in frames] == list(range(40)) + list(range(70, 90))



def test_a_networks_irregular_outputs_are_no_seq_gaps():
    # Outputs 1-3 camera frames apart, then at half the rate: no interval is a stall, no frame is lost.
    steps = np.random.default_rng(0).choice([1, 2, 3], 40).tolist() + [4] * 20
    times = list(np.cumsum(steps) / 30)
    with _playing([_crowd([0.0], 17, k) for k in range(60)], times=times) as source:
        frames = [m for m in source if isinstance(m, FrameMessage)]
    assert [f.seq for f in frames] == list(range(60))
