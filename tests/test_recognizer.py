"""Per-stream recognition and the multi-stream engine, on a bundle trained from generated motion."""

from __future__ import annotations

import logging
import math
import zlib
from dataclasses import replace
from fractions import Fraction

import numpy as np
import pytest

from engine_support import FPS, generated_stream, small_bundle
from tabow.engine.recognizer import RATE_SETTLE, Engine, StreamRecognizer, decision_phase
from tabow.models.encoding import ta_bow
from tabow.streamer.layouts import convert
from tabow.streamer.generated import MotionGenerator
from tabow.streamer.protocol import EndOfStream, FrameMessage, encode
from tabow.streamer.stream_rules import REORDER_FRAMES


@pytest.fixture(scope="module")
def bundle():
    return small_bundle()


@pytest.fixture(scope="module")
def stream():
    return generated_stream()


def frames(clip, name="cam/0", layout="kinect-v1", fps=FPS):
    positions = clip.positions if layout == clip.layout else convert(clip.positions, clip.layout, layout)
    return [FrameMessage(name, s, s / fps, layout, p.copy(), fps) for s, p in enumerate(positions)]


def run(recognizer, messages):
    return [d for d in (recognizer.process(m) for m in messages) if d is not None]


def summary(decisions):
    return [(d.seq, d.raw_label, d.label, round(d.confidence, 9)) for d in decisions]


def test_stream_actions_are_recognised_with_windows_and_neighbours(bundle, stream):
    recognizer = StreamRecognizer(bundle, top_k=3)
    decisions = run(recognizer, frames(stream))
    assert recognizer.hop_ == 3  # 10 Hz at 30 fps
    assert len(decisions) > 100
    truth = stream.frame_labels
    during_actions = [d for d in decisions if truth[d.window[0]] and truth[d.window[0]] == truth[d.seq]]
    correct = np.mean([d.label == truth[d.seq] for d in during_actions])
    assert correct > 0.7, f"{correct:.2f} of in-action decisions correct"
    lengths = {round(s * FPS) for s in bundle.window_lengths_s}
    shortest = min(lengths)
    for d in decisions:
        # Until the shortest window is full, it decides on the frames it holds (at least min_fill).
        held = d.window[1] - d.window[0] + 1
        assert d.window[1] == d.seq and (held in lengths or recognizer.min_fill * shortest <= held < shortest)
        assert 0.0 <= d.confidence <= 1.0
        assert 1 <= len(d.neighbors) <= 3
        assert [n.chi2 for n in d.neighbors] == sorted(n.chi2 for n in d.neighbors)
        assert {n.label for n in d.neighbors} <= {label for label, _ in d.scores[:2]}
    events = [(e.kind, e.label) for d in decisions for e in d.events]
    assert ("start", "squat") in events and ("start", "punch") in events
    assert recognizer.counters.decisions == len(decisions)


def test_an_end_action_class_reports_its_actions_with_its_segments_ends(bundle, stream):
    at_peaks = run(StreamRecognizer(bundle), frames(stream))
    at_ends = run(StreamRecognizer(bundle, end_actions=("squat",)), frames(stream))
    assert [d.label for d in at_ends] == [d.label for d in at_peaks]
    def kinds(decisions, label):
        return [[e.kind for e in d.events if e.label == label] for d in decisions]
    ends = kinds(at_ends, "squat")
    assert any(k == ["action", "end"] for k in ends)
    assert all("action" not in k or k == ["action", "end"] for k in ends)
    assert kinds(at_ends, "punch") == kinds(at_peaks, "punch")


def test_a_stream_ending_mid_performance_reports_its_action(bundle, stream):
    messages = frames(stream)
    full = run(Engine(bundle), messages)
    # Each action its label held before confirms a peak still rising one decision earlier: a stream ended just
    # before that decision's frame ends mid-rise.
    cuts = [(d.seq, e.label) for d in full for e in d.events
            if e.kind == "action" and d.seq > 0 and not any(s.kind == "start" and s.label == e.label for s in d.events)]
    assert len(cuts) >= 3
    for seq, label in cuts[:3]:
        engine = Engine(bundle)
        assert summary(run(engine, messages[:seq])) == summary([d for d in full if d.seq < seq])
        end = engine.process(EndOfStream("cam/0", seq), now=0.0)
        assert end.ended == "eos" and [(e.kind, e.label) for e in end.events] == [("action", label), ("end", label)]


@pytest.mark.parametrize("body_components, velocity_span_s", [(0, 0.0), (0, 0.2), (8, 0.0), (8, 0.2)])
def test_decision_windows_equal_batch_ta_bow_of_the_batch_codewords(stream, body_components, velocity_span_s):
    bundle = small_bundle(None, body_components, velocity_span_s)
    codes = bundle.codebook.predict(bundle.featurizer.transform_clip(stream))
    decisions = run(StreamRecognizer(bundle, top_k=3), frames(stream))
    assert len(decisions) > 100
    for d in decisions:
        # The neighbours are the χ² nearest library clips to the deciding window's TA-BoW vector.
        first, last = d.window
        vector = ta_bow(codes[first:last + 1], bundle.n_words, bundle.adjacency)
        want = bundle.library.query(vector, classes=[label for label, _ in d.scores[:2]], k=3)
        assert [n.clip for n in d.neighbors] == [n.clip for n in want]
        np.testing.assert_allclose([n.chi2 for n in d.neighbors], [n.chi2 for n in want], rtol=1e-12, atol=0)


@pytest.mark.parametrize("min_fill", [0.75, 1.0])
def test_first_decision_once_the_shortest_window_is_usable_and_all_on_seq_buckets(bundle, stream, min_fill):
    shortest = min(round(s * FPS) for s in bundle.window_lengths_s)
    usable = int(np.ceil(min_fill * shortest))
    for start in (0, 7):  # joined at another frame: the same bucket frames decide
        recognizer = StreamRecognizer(bundle, stream="cam/3", min_fill=min_fill)
        decisions = run(recognizer, frames(stream, name="cam/3")[start:start + 200])
        hop, phase = recognizer.hop_, recognizer._phase
        first = decisions[0]
        # The first bucket frame at which the shortest window holds at least min_fill of itself.
        assert start + usable - 1 <= first.seq < start + usable - 1 + hop and (first.seq + phase) % hop == 0
        held = min(first.seq - start + 1, shortest)
        assert first.window == (first.seq - held + 1, first.seq) and first.window_s == pytest.approx(held / FPS)
        later = [d.seq for d in decisions[1:]]
        assert later and all((seq + phase) % hop == 0 for seq in later)
        assert np.all(np.diff(later) == hop)


def _decided_seqs(bundle, fps: float, rate: float) -> tuple[list[int], StreamRecognizer]:
    clip = MotionGenerator("kinect-v1", fps=fps, seed=5).stream(n_segments=2)
    recognizer = StreamRecognizer(bundle, decision_rate_hz=rate)
    return [d.seq for d in run(recognizer, frames(clip, name="cam/2", fps=fps))], recognizer


@pytest.mark.parametrize("fps, rate, hop", [(30.0, 10.0, 3), (120.0, 10.0, 12), (120.0, 30.0, 4), (15.0, 5.0, 3),
                                            (15.0, 15.0, 1), (15.0, 30.0, 1), (30.0, 7.5, 4),
                                            (30.58, 10.0, 3), (29.97, 10.0, 3), (12.0, 2.4, 5), (24.0, 4.8, 5)])
def test_a_whole_hop_decides_on_the_frames_it_always_did(bundle, fps, rate, hop):
    # The protocols' figures were measured so: every first frame of a hop-long bucket of seq + phase.  So are
    # MSRC-12's, whose rates from its timestamps are 29.99-30.58 fps, and decimal rates binary cannot hold.
    seqs, recognizer = _decided_seqs(bundle, fps, rate)
    assert recognizer.hop_ == hop and type(recognizer.hop_) is int
    assert len(seqs) > 20 and all((seq + recognizer._phase) % hop == 0 for seq in seqs)
    assert np.all(np.diff(seqs) == hop)


@pytest.mark.parametrize("fps, rate", [(25.0, 10.0), (90.0, 12.0), (45.0, 10.0), (30.0, 4.0), (15.0, 10.0)])
def test_decisions_hold_the_rate_where_the_frame_rate_is_no_whole_multiple_of_it(bundle, fps, rate):
    # Rounded to a whole hop, 25 fps at 10 Hz decided 12.5 times a second and 90 fps at 12 Hz 11.25 times.
    seqs, recognizer = _decided_seqs(bundle, fps, rate)
    frames_per_decision = Fraction(fps) / Fraction(rate)
    assert recognizer.hop_ == frames_per_decision

    def slot(seq: int) -> int:
        return math.floor((seq + recognizer._phase) / frames_per_decision)
    assert len(seqs) > 20
    # One decision a slot, on its first frame, from the first slot after the shortest window was 3/4 full.
    usable = math.ceil(recognizer.min_fill * recognizer.window_frames[0])
    assert seqs[0] == next(s for s in range(usable - 1, seqs[-1]) if slot(s) != slot(s - 1))
    assert all(slot(s) != slot(s - 1) for s in seqs) and np.all(np.diff([slot(s) for s in seqs]) == 1)
    assert set(np.diff(seqs).tolist()) <= {math.floor(frames_per_decision), math.ceil(frames_per_decision)}
    # So over the stream the decisions come ``rate`` times a second, to within one decision.
    assert abs((seqs[-1] - seqs[0]) / fps * rate - (len(seqs) - 1)) < 1


def test_an_engine_fed_by_hand_takes_a_restarted_source_as_the_server_does_given_its_restart_gap(bundle, stream):
    # A source numbering its frames afresh after 450 without an end of stream (the Engine docstring says so).
    first_run = frames(stream, name="rst")[:450]
    library_default = Engine(bundle)
    run(library_default, first_run + first_run)
    counted = library_default.counters()
    assert (counted["out_of_order"], counted["restarts"], counted["accepted"]) == (449, 0, 450)
    engine = Engine(bundle, restart_gap=REORDER_FRAMES + 1)
    decisions = run(engine, first_run + first_run)
    counted = engine.counters()
    assert (counted["out_of_order"], counted["restarts"], counted["accepted"]) == (0, 1, 900)
    ended = [d for d in decisions if d.ended is not None]
    assert [(d.ended, d.seq) for d in ended] == [("restart", 450)] and ended[0].events[-1].kind == "end"
    # Afresh: the second run is recognised as a new stream of its frames would be.
    again = decisions[decisions.index(ended[0]) + 1:]
    assert summary(again) == summary(run(Engine(bundle), first_run))


def test_due_foretells_every_decision_of_a_stream(bundle, stream):
    engine = Engine(bundle)
    due, decided = [], []
    for message in frames(stream, name="cam/5")[:300]:
        due.append(engine.due(message))
        decided.append(engine.process(message, now=0.0) is not None)
    due, decided = np.asarray(due), np.asarray(decided)
    first = int(np.argmax(decided))
    # Before its first decision a stream's due frames find the windows not yet usable; after it, due is exact.
    assert decided.sum() > 10 and not decided[~due].any()
    np.testing.assert_array_equal(due[first:], decided[first:])
    assert not engine.due(FrameMessage("never-seen", 0, 0.0, "kinect-v1", stream.positions[0], FPS))


def test_one_sources_numbered_streams_decide_on_consecutive_frames():
    hop = 12
    slots = [(decision_phase(f"oak/{k}") % hop) for k in range(16)]
    assert sorted(slots[:hop]) == list(range(hop))  # 12 people of one camera: every frame of a hop once
    assert max(slots.count(s) for s in set(slots)) == 2
    assert decision_phase("oak/3") == decision_phase("oak/3") != decision_phase("cam/3")
    assert decision_phase("lab") == zlib.crc32(b"lab") and decision_phase("a/b") == zlib.crc32(b"a/b")


def test_result_messages_carry_one_event_each(bundle, stream):
    decisions = run(StreamRecognizer(bundle), frames(stream))
    switch = next(d for d in decisions if len(d.events) == 2)
    messages = switch.to_messages(latency_ms=1.5)
    assert [(m.event, m.label) for m in messages] == [(e.kind, e.label) for e in switch.events]
    plain = next(d for d in decisions if not d.events).to_messages()
    assert len(plain) == 1 and plain[0].event is None


def test_skipped_frames_never_reach_the_window(bundle, stream):
    clean = frames(stream)
    dirty, seq = [], 0
    rng = np.random.default_rng(0)
    for k, frame in enumerate(clean):
        if k % 7 == 3:
            dirty.append(FrameMessage(frame.stream, seq, frame.t, frame.layout, np.zeros((20, 3), np.float32), FPS))
            seq += 1
        if k % 11 == 5:
            lost = frame.joints.copy()
            lost[rng.choice(20, 12, replace=False)] = np.nan
            dirty.append(FrameMessage(frame.stream, seq, frame.t, frame.layout, lost, FPS))
            seq += 1
        dirty.append(FrameMessage(frame.stream, seq, frame.t, frame.layout, frame.joints, FPS))
        seq += 1
    recognizer = StreamRecognizer(bundle)
    got = summary(run(recognizer, dirty))
    # An engine that never saw the unusable frames (it sees their seqs as gaps) decides the same.
    usable = [f for f in dirty if np.isfinite(f.joints).sum() > 30 and f.joints.any()]
    want = summary(run(StreamRecognizer(bundle), usable))
    assert len(usable) == len(clean) and len(got) > 50
    assert got == want
    counts = recognizer.counters
    assert counts.invalid_reasons == {"no-skeleton": len(clean[3::7]), "lost-joints": len(clean[5::11])}
    assert counts.accepted == len(clean) and counts.dropped == 0


def test_a_few_lost_joints_are_filled_from_the_previous_frame(bundle, stream):
    clean = frames(stream)[:120]
    holed = [FrameMessage(f.stream, f.seq, f.t, f.layout, f.joints.copy(), FPS) for f in clean]
    for f in holed[1::4]:
        f.joints[7] = np.nan  # a hand lost now and then
    recognizer = StreamRecognizer(bundle)
    decisions = run(recognizer, holed)
    assert recognizer.counters.filled == len(holed[1::4])
    assert recognizer.counters.invalid == 0
    assert all(np.isfinite(d.confidence) for d in decisions)
    # A hand lost from the very first frame on, as a camera that never sees it: the stream is still named.
    handless = [FrameMessage(f.stream, f.seq, f.t, f.layout, f.joints.copy(), FPS) for f in clean]
    for f in handless:
        f.joints[7] = np.nan
    fresh = StreamRecognizer(bundle)
    named = run(fresh, handless)
    assert fresh.counters.invalid == 0 and fresh.counters.filled == len(handless)
    assert named and any(d.label is not None for d in named)
    rootless = FrameMessage("x", 0, 0.0, "kinect-v1", clean[0].joints.copy(), FPS)
    rootless.joints[[0, 1, 12, 16]] = np.nan  # the hips' centre and every joint next to it
    root_lost = StreamRecognizer(bundle)
    root_lost.process(rootless)
    assert root_lost.counters.invalid_reasons == {"lost-joints": 1}


def test_joints_below_the_confidence_floor_are_lost_as_nan_ones_are(bundle, stream):
    clean = frames(stream)[:150]
    unsure = [FrameMessage(f.stream, f.seq, f.t, f.layout, f.joints.copy(), FPS, np.ones(20, np.float32))
              for f in clean]
    lost = [FrameMessage(f.stream, f.seq, f.t, f.layout, f.joints.copy(), FPS) for f in clean]
    for u, n in zip(unsure[1::3], lost[1::3]):
        u.joints[7] += 0.8  # a hand the sensor is unsure of, and wrong about
        u.conf[7] = 0.1
        n.joints[7] = np.nan
    floored = StreamRecognizer(bundle, min_joint_confidence=0.3)
    assert summary(run(floored, unsure)) == summary(run(StreamRecognizer(bundle), lost))
    assert floored.counters.filled == len(unsure[1::3]) and floored.counters.invalid == 0
    trusting = StreamRecognizer(bundle)
    assert summary(run(trusting, unsure)) != summary(run(StreamRecognizer(bundle), lost))
    assert trusting.counters.filled == 0
    with pytest.raises(ValueError, match="min_joint_confidence"):
        StreamRecognizer(bundle, min_joint_confidence=1.5)


def test_gaps_duplicates_and_reordering_are_counted_and_ignored(bundle, stream):
    clean = frames(stream)[:200]
    messy = []
    for k, frame in enumerate(clean):
        messy.append(frame)
        if k % 10 == 4:
            messy.append(frame)  # duplicate
        if k % 25 == 9:
            messy.append(clean[k - 3])  # late, out of order
    recognizer = StreamRecognizer(bundle)
    assert summary(run(recognizer, messy)) == summary(run(StreamRecognizer(bundle), clean))
    assert recognizer.counters.duplicates == len(clean[4::10])
    assert recognizer.counters.out_of_order == len(clean[9::25])
    gappy = StreamRecognizer(bundle)
    run(gappy, [f for f in clean if f.seq % 5 != 0 or f.seq == 0])
    assert gappy.counters.dropped == len(range(5, 200, 5))


def test_a_gap_longer_than_the_windows_starts_fresh_windows(bundle, stream):
    clean = frames(stream)
    longest = max(round(s * FPS) for s in bundle.window_lengths_s)
    after = clean[150 + longest:]
    recognizer = StreamRecognizer(bundle)
    run(recognizer, clean[:150])
    label_before = recognizer.label
    resumed = run(recognizer, after)
    assert label_before is not None
    # The segment open before the gap ends, reported with the first frame after it, where its frames did: one
    # past its last seq, at its last frame's time.
    end = resumed.pop(0)
    assert (end.seq, end.t, end.window) == (150, clean[149].t, (150, 150))
    assert [(e.kind, e.label) for e in end.events] == [("end", label_before)]
    # A recogniser that saw only the frames after the gap decides the same: nothing from before leaks.
    assert summary(resumed) == summary(run(StreamRecognizer(bundle), after))
    assert recognizer.counters.gap_resets == 1 and recognizer.counters.dropped == longest
    shorter = StreamRecognizer(bundle)
    run(shorter, clean[:150] + clean[150 + longest - 1:])
    assert shorter.counters.gap_resets == 0


def test_a_restarted_source_starts_afresh(bundle, stream):
    recognizer = StreamRecognizer(bundle, restart_gap=50)
    run(recognizer, frames(stream)[:100])
    run(recognizer, frames(stream)[:10])
    assert recognizer.counters.restarts == 1 and recognizer.counters.out_of_order == 0


def test_mappable_layouts_are_converted_and_others_rejected(bundle, stream, caplog):
    as_kinect = run(StreamRecognizer(bundle), frames(stream)[:150])
    msr = StreamRecognizer(bundle)
    as_msr = run(msr, frames(stream, layout="msr-action3d")[:150])
    assert summary(as_msr) == summary(as_kinect)
    # Its own copy of the shared, read-only mapping: numba compiled a second frame kernel for a read-only
    # index, a second's stall at such a stream's first frame.
    assert msr._maps["msr-action3d"][0].flags.writeable
    coco = StreamRecognizer(bundle)
    coco.process(FrameMessage("c", 0, 0.0, "coco-17", np.ones((17, 3), np.float32), FPS))
    wrong_shape = FrameMessage("c", 1, 0.0, "kinect-v1", np.ones((25, 3), np.float32), FPS)
    coco.process(wrong_shape)
    assert coco.counters.invalid_reasons == {"layout": 1, "shape": 1}
    assert "layout 'coco-17' cannot be mapped to 'kinect-v1'; a model trained with `tabow train … --layout " \
        "coco-17` takes it" in caplog.text


def test_an_engine_warns_once_of_a_layout_every_passer_by_brings(bundle, caplog):
    # A camera's people, each a stream of a layout the model cannot take: one warning, not one a person.
    caplog.set_level(logging.INFO, logger="tabow.engine.recognizer")
    engine = Engine(bundle)
    for k in range(5):
        engine.process(FrameMessage(f"oak/{k}", 0, 0.0, "coco-17", np.ones((17, 3), np.float32), FPS), now=0.0)
    unmappable = [r for r in caplog.records if "cannot be mapped" in r.getMessage()]
    assert [r.levelno for r in unmappable] == [logging.WARNING] + [logging.INFO] * 4
    assert engine.counters()["invalid_reasons"] == {"layout": 5}


def test_windows_follow_a_changing_frame_rate(bundle, stream):
    recognizer = StreamRecognizer(bundle)
    run(recognizer, frames(stream)[:90])
    assert recognizer.window_frames == (30, 60)
    run(recognizer, frames(stream, fps=31.0)[90:200])
    assert recognizer.counters.resizes == 0  # within 10 %
    faster = frames(stream, fps=60.0)[200:400]
    run(recognizer, faster[:RATE_SETTLE - 1])
    assert recognizer.counters.resizes == 0  # not yet: the new rate has to hold for RATE_SETTLE frames
    decisions = run(recognizer, faster[RATE_SETTLE - 1:])
    assert recognizer.counters.resizes == 1
    assert recognizer.window_frames == (60, 120) and recognizer.hop_ == 6
    assert decisions and all(d.window_s in (1.0, 2.0) for d in decisions)


@pytest.mark.parametrize("other_fps", [34.0, 40.0])
def test_a_jittering_frame_rate_keeps_the_windows(bundle, stream, other_fps):
    # A source that works its rate out from arrival times: every other frame's fps off by over 10 %.
    steady = run(StreamRecognizer(bundle), frames(stream)[:300])
    messages = [replace(m, fps=other_fps) if m.seq % 2 else m for m in frames(stream)[:300]]
    recognizer = StreamRecognizer(bundle)
    jittered = run(recognizer, messages)
    assert recognizer.counters.resizes == 0 and recognizer.window_frames == (30, 60)
    assert [(d.seq, d.raw_label) for d in jittered] == [(d.seq, d.raw_label) for d in steady]


@pytest.mark.parametrize("clock", ["still", "backwards"])
def test_a_source_clock_that_stands_still_or_steps_back_times_events_by_seq(bundle, stream, clock, caplog):
    def actions(messages):
        return [(d.seq, e.label) for d in run(StreamRecognizer(bundle), messages) for e in d.events
                if e.kind == "action"]

    right = frames(stream)
    broken = [replace(m, t=0.0 if clock == "still" else 100.0 - m.seq / FPS) for m in right]
    expected = actions(right)
    assert len(expected) > 3  # several actions, each after the refractory time of the last
    assert actions(broken) == expected
    assert caplog.text.count("its clock t stood still or went back at seq 1") == 1


@pytest.mark.parametrize("units_per_s, epoch", [(1e3, 0.0), (1e6, 0.0), (1e7, 0.0), (1e6, 1.7e15), (1e9, 1.7e18)])
def test_a_source_clock_not_in_seconds_times_events_by_seq(bundle, stream, units_per_s, epoch, caplog):
    # Milliseconds, microseconds, 100 ns ticks: read as seconds, the 1.5 s refractory time would pass in a frame.
    # From an epoch in microseconds or nanoseconds (time.time_ns(), ROS stamps) too, where a float64 cannot add
    # a frame's 1/fps to t: an event clock kept there stood still, and each label had one action per stream.
    def actions(messages):
        return [(d.seq, e.label) for d in run(StreamRecognizer(bundle), messages) for e in d.events
                if e.kind == "action"]

    right = frames(stream)
    expected = actions(right)
    assert len(expected) > 3
    assert actions([replace(m, t=epoch + m.t * units_per_s) for m in right]) == expected
    assert caplog.text.count("runs") == 1 and "not in seconds" in caplog.text
    # A renumbering a frame later on that clock is a restart, not 1000 dropped frames: read as seconds, its
    # step is time enough for them.
    recognizer = StreamRecognizer(bundle)
    scaled = [replace(m, t=m.t * units_per_s) for m in right[:60]]
    run(recognizer, scaled + [replace(scaled[-1], seq=1059, t=scaled[-1].t + units_per_s / FPS)])
    assert recognizer.counters.restarts == 1 and recognizer.counters.dropped == 0


def test_a_source_restarted_from_an_epoch_clock_onto_one_from_zero_goes_on_deciding_its_actions(bundle, stream):
    # The clock's origin stayed at the epoch (1.7e18 ns): the restarted stream's event clock stood at -1.7e18.
    def actions(recognizer, messages):
        return [e.label for d in run(recognizer, messages) for e in d.events if e.kind == "action"]

    right = frames(stream)
    recognizer = StreamRecognizer(bundle, restart_gap=100)
    actions(recognizer, [replace(m, t=1.7e18 + m.t * 1e9) for m in right])
    assert actions(recognizer, right) == actions(StreamRecognizer(bundle), right)
    assert recognizer.counters.restarts == 1


@pytest.mark.parametrize("sent", [15.0, 60.0, 120.0])
def test_a_stated_rate_its_clock_does_not_run_at_is_warned_of_and_counted(bundle, stream, sent, caplog):
    # A bridge stating a default 30 fps for a camera at another rate: windows of other lengths, silently.
    recognizer = StreamRecognizer(bundle)
    run(recognizer, [replace(m, t=m.seq / sent) for m in frames(stream)[:200]])
    assert recognizer.counters.rate_mismatches == 1
    assert caplog.text.count("rate_mismatches") == 1
    assert f"stream cam/0: it states 30 fps, and its clock t says {sent:g} frames a second" in caplog.text


@pytest.mark.parametrize("clock", ["jitter", "bursts", "pause", "still", "drops", "epoch-ns", "33 fps", "slow start",
                                   "long bursts", "two pauses", "late pauses"])
def test_a_clock_at_the_stated_rate_is_no_rate_mismatch(bundle, stream, clock, caplog):
    right = frames(stream)[:200]
    messages = {
        "jitter": [replace(m, t=m.t + np.random.default_rng(m.seq).normal(0, 0.015)) for m in right],
        "bursts": [replace(m, t=(m.seq // 5) * 5 / FPS + 0.001 * (m.seq % 5)) for m in right],  # stamped on arrival
        "pause": [replace(m, t=m.t + 10.0 * (m.seq >= 15)) for m in right],
        "still": [replace(m, t=5.0) for m in right],
        "drops": [m for m in right if m.seq % 2 or m.seq % 7 == 0],
        "epoch-ns": [replace(m, t=1.7e18 + 1e9 * m.t) for m in right],
        "33 fps": [replace(m, t=m.seq / 33.0) for m in right],  # within the 30 % a rate may be off
        # A camera's first 12 frames at 10 fps; bursts of 15; pauses the review's edge_cases.py had counted.
        "slow start": [replace(m, t=m.seq / 10.0 if m.seq < 12 else 1.2 + (m.seq - 12) / FPS) for m in right],
        "long bursts": [replace(m, t=(m.seq // 15) * 15 / FPS + 0.001 * (m.seq % 15)) for m in right],
        "two pauses": [replace(m, t=m.t + 10.0 * (m.seq >= 5) + 10.0 * (m.seq >= 20)) for m in right],
        "late pauses": [replace(m, t=m.t + 10.0 * (m.seq >= 40) + 10.0 * (m.seq >= 55)) for m in right],
    }[clock]
    recognizer = StreamRecognizer(bundle)
    run(recognizer, messages)
    assert recognizer.counters.rate_mismatches == 0 and "rate_mismatches" not in caplog.text


def test_a_rate_that_falls_as_its_frames_state_is_not_taken_for_a_clock_in_another_unit(bundle, stream, caplog):
    # 30 fps, then 1 fps, stated so: until the windows follow (10 frames), seq at the old rate runs 30 times slower.
    right = frames(stream)[:200]
    slower = [replace(m, fps=1.0, t=right[99].t + (m.seq - 99)) if m.seq >= 100 else m for m in right]
    recognizer = StreamRecognizer(bundle)
    run(recognizer, slower)
    assert "not in seconds" not in caplog.text and recognizer.window_frames[0] == 1


def test_a_pause_in_a_clock_in_seconds_is_not_taken_for_another_unit(bundle, stream, caplog):
    # The source stopped 10 s and went on with the next seq: one step, not the RATE_SETTLE a unit needs.
    right = frames(stream)
    paused = [replace(m, t=m.t + 10.0) if m.seq >= 150 else m for m in right]
    decisions = run(StreamRecognizer(bundle), paused)
    assert "not in seconds" not in caplog.text and decisions


def test_after_one_step_back_the_event_clock_runs_at_the_sources_rate_again(bundle, stream):
    # A source that says 30 fps and sends 33 a second (within RATE_CHANGE), its clock jittering back once.
    def actions(messages):
        return [(d.seq, e.label) for d in run(StreamRecognizer(bundle), messages) for e in d.events
                if e.kind == "action"]

    fast = [replace(m, t=m.seq / 33.0) for m in frames(stream)]
    jittered = [replace(m, t=m.t - 0.05) if m.seq == 20 else m for m in fast]
    assert len(actions(fast)) > 3 and actions(jittered) == actions(fast)


def test_a_wild_seq_restarts_the_stream_instead_of_counting_its_jump_as_dropped(bundle, stream):
    clean = frames(stream)[:240]
    recognizer = StreamRecognizer(bundle)
    before = run(recognizer, clean[:120])
    assert before[-1].label is not None
    wild = replace(clean[120], seq=2**62)  # 1/30 s after the last frame, 2**62 seqs on
    ended = recognizer.process(wild)
    assert recognizer.counters.restarts == 1 and recognizer.counters.dropped == 0
    assert ended is not None and [e.kind for e in ended.events] == ["end"] and ended.seq == 120
    run(recognizer, clean[121:])  # the source's own seqs again: far behind the wild one, a restart too
    assert recognizer.counters.restarts == 2 and recognizer.counters.dropped == 0
    # A real gap, its frames' time passing on the source's clock, counts them.
    gapped = StreamRecognizer(bundle)
    run(gapped, clean[:100] + clean[200:])
    assert gapped.counters.dropped == 100 and gapped.counters.gap_resets == 1 and gapped.counters.restarts == 0


def test_an_end_sent_as_a_stream_ends_says_how_it_ended(bundle, stream):
    clean = frames(stream)[:240]
    longest = max(round(s * FPS) for s in bundle.window_lengths_s)

    def ended(act):
        engine = Engine(bundle, idle_s=5.0)
        held = [d for d in (engine.process(m, now=0.0) for m in clean[:120]) if d is not None]
        assert held[-1].label is not None
        ends = [m for d in act(engine) if d is not None for m in d.to_messages() if m.event == "end"]
        assert len(ends) == 1 and ends[0].label == held[-1].label
        return ends[0].ended

    assert ended(lambda e: [e.process(EndOfStream("cam/0", 120))]) == "eos"
    assert ended(lambda e: e.expire(now=6.0)) == "idle"
    assert ended(lambda e: [e.process(clean[120 + longest], now=0.1)]) == "gap"
    assert ended(lambda e: [e.process(replace(clean[120], seq=2**62), now=0.1)]) == "restart"
    assert ended(lambda e: e.replace_model(bundle)) == "reload"
    assert ended(lambda e: e.end_all()) == "stop"
    with pytest.raises(ValueError, match="ended must be one of"):
        Engine(bundle).end("cam/0", 1, "bored")
    # Ends inside a running stream (the hysteresis dropping a label) say nothing of the sort.
    decisions = run(StreamRecognizer(bundle), frames(stream))
    inside = [m for d in decisions for m in d.to_messages() if m.event == "end"]
    assert inside and all(m.ended is None for m in inside)


def test_the_end_of_a_stream_at_the_last_seq_carries_a_seq_the_protocol_takes(bundle, stream):
    from tabow.streamer.protocol import MAX_SEQ, decode, encode

    late = [replace(m, seq=MAX_SEQ - 119 + m.seq) for m in frames(stream)[:120]]
    recognizer = StreamRecognizer(bundle, stream="cam/0")
    assert run(recognizer, late)[-1].label is not None
    ended = recognizer.finish(MAX_SEQ + 1)
    assert ended.seq == MAX_SEQ
    for message in ended.to_messages():
        assert decode(encode(message)).seq == MAX_SEQ


def test_null_threshold_rejects_unconvincing_windows():
    strict = small_bundle(null_threshold=1.01)
    decisions = run(StreamRecognizer(strict), frames(generated_stream())[:300])
    assert decisions and all(d.raw_label is None and d.label is None for d in decisions)
    assert {d.why for d in decisions} == {"below-threshold"}
    assert {m.why for d in decisions for m in d.to_messages() if m.event is None} == {"below-threshold"}


def test_every_decision_without_a_label_says_why(bundle, stream):
    decisions = run(StreamRecognizer(bundle, enter=3), frames(stream))
    labelled = [d for d in decisions if d.label is not None]
    assert labelled and all(d.why is None for d in labelled)
    # A class named before the hysteresis adopts it is settling; a rejected one says what rejected it.
    assert decisions[0].raw_label is not None and decisions[0].why == "settling"
    assert {d.why for d in decisions if d.label is None} <= {"settling", "below-threshold"}
    still = replace(bundle, still_threshold=1e9)
    full = [d for d in run(StreamRecognizer(still), frames(stream)[:200]) if d.window_s >= min(still.window_lengths_s)]
    assert full and {d.rejected for d in full} == {"still"} and all(d.still for d in full)
    # The label held through the exit hysteresis has no why; once dropped, the body's stillness is why.
    assert {d.why for d in full if d.label is None} == {"still"}
    # Moving, then frozen on one pose: the label the movement adopted ends because the body is still.
    moving = frames(stream)[:150]
    frozen = [replace(moving[-1], seq=moving[-1].seq + k, t=moving[-1].t + k / FPS) for k in range(1, 100)]
    held = replace(bundle, still_threshold=1e-6)
    ends = [m for d in run(StreamRecognizer(held), moving + frozen) for m in d.to_messages() if m.event == "end"]
    assert ends and all(m.label is not None and m.why == "still" for m in ends)
    background = replace(bundle, null_classes=(str(bundle.classes[0]),))
    named = [d for d in run(StreamRecognizer(background), frames(stream)) if d.scores[0][0] == bundle.classes[0]]
    assert named and {d.rejected for d in named} == {"null-class"}


def test_frames_of_an_impossible_rate_from_python_are_counted_not_crashed_on(bundle, stream):
    # The wire decoder refuses them; a program feeding the engine directly has no decoder in between.
    engine = Engine(bundle)
    good = frames(stream, "cam/0")[:40]
    for k, fps in enumerate([0.0, float("nan"), float("inf"), -30.0]):
        assert engine.process(replace(good[k], fps=fps), now=0.0) is None
    decisions = [engine.process(f, now=0.0) for f in good[4:]]
    counts = engine.counters()
    assert counts["invalid_reasons"] == {"absurd-value": 4} and counts["accepted"] == 36
    assert any(d is not None for d in decisions)


def test_engine_creates_expires_and_ends_streams(bundle, stream):
    engine = Engine(bundle, idle_s=5.0)
    a, b = frames(stream, "cam/0")[:240], frames(stream, "cam/1")[:120]
    decisions = []
    for k, frame in enumerate(a):
        decisions.append(engine.process(frame, now=k / FPS))
        if k < len(b):
            decisions.append(engine.process(b[k], now=k / FPS))
    assert engine.counters()["streams"] == 2
    expired = engine.expire(now=len(b) / FPS + 6.0)
    assert set(engine.streams) == {"cam/0"}
    assert all(e.kind == "end" for d in expired for e in d.events)
    assert engine.end_if_idle("cam/0", now=len(a) / FPS + 4.0) is None
    end = engine.process(EndOfStream("cam/0", 240), now=9.0)
    counts = engine.counters()
    assert counts["streams"] == 0 and counts["ends"] == 2
    assert counts["frames"] == 360 and counts["decisions"] == sum(d is not None for d in decisions)
    assert end is not None and end.events[0].kind == "end" and end.label is None
    # An end as the stream ends is at its end-of-stream's seq, and at the time of the last frame it sent.
    assert (end.seq, end.t) == (240, a[-1].t) and end.window == (240, 240)
    assert [(d.seq, d.t) for d in expired] == [(b[-1].seq + 1, b[-1].t)]


def test_a_replaced_model_ends_every_stream_and_serves_the_next_frames_as_a_fresh_engine_would(bundle, stream):
    other = small_bundle(body_components=8, velocity_span_s=0.2)
    engine = Engine(bundle, idle_s=60.0)
    a, b = frames(stream, "cam/0"), frames(stream, "cam/1")
    for k in range(150):
        engine.process(a[k], now=k / FPS)
        engine.process(b[k], now=k / FPS)
    held = {s for s, r in engine.streams.items() if r.label is not None}
    before = engine.counters()
    ended = engine.replace_model(other, top_k=2)
    assert engine.bundle is other and not engine.streams and engine.options == {"top_k": 2}
    assert {d.stream for d in ended} == held and all(e.kind == "end" for d in ended for e in d.events)
    after = [engine.process(f, now=5.0 + k / FPS) for k, f in enumerate(a[150:400])]
    fresh = Engine(other, idle_s=60.0, top_k=2)
    expected = [fresh.process(f, now=5.0 + k / FPS) for k, f in enumerate(a[150:400])]
    assert any(after) and after == expected
    counts = engine.counters()
    assert counts["frames"] == before["frames"] + 250 and counts["ends"] == before["ends"] + 2
    # What the engine cannot take changes nothing: the model serving stays, and so do its streams.
    with pytest.raises(ValueError, match="window"):
        engine.replace_model(bundle, window_lengths_s=(-1.0,))
    assert engine.bundle is other and set(engine.streams) == {"cam/0"} and engine.options == {"top_k": 2}


def test_a_frame_after_a_pause_ends_the_paused_stream_first(bundle, stream):
    engine = Engine(bundle, idle_s=1.0)
    clip_frames = frames(stream)
    for k, frame in enumerate(clip_frames[:150]):
        engine.process(frame, now=k / FPS)
    label_before = engine.streams["cam/0"].label
    ended = engine.end_if_idle("cam/0", now=150 / FPS + 1.5)  # before any periodic expire ran
    assert "cam/0" not in engine.streams and engine.ends == 1
    if label_before is not None:
        assert [e.kind for e in ended.events] == ["end"] and ended.events[0].label == label_before
    fresh = [engine.process(f, now=5.0 + k / FPS) for k, f in enumerate(clip_frames[150:])]
    reference = run(StreamRecognizer(bundle, stream="cam/0"), clip_frames[150:])
    assert summary([d for d in fresh if d is not None]) == summary(reference)


def test_warm_up_decides_on_a_made_up_stream_and_leaves_the_engine_untouched(bundle, stream):
    engine = Engine(bundle)
    assert engine.warm_up() >= 1
    assert engine.streams == {} and engine.counters()["frames"] == 0
    warmed = [engine.process(f, now=0.0) for f in frames(stream)[:200]]
    fresh = run(StreamRecognizer(bundle, stream="cam/0"), frames(stream)[:200])
    assert summary([d for d in warmed if d is not None]) == summary(fresh)


def _class_scores(decision):
    return dict(decision.scores)


@pytest.mark.parametrize("gap", [0, 150])
def test_an_ensemble_of_one_model_twice_decides_as_the_model_alone(bundle, stream, gap):
    # A gap longer than the windows resets the stream; the member must restart on the same frame.
    messages = frames(stream)
    messages = messages[:200] + messages[200 + gap:]
    alone = run(StreamRecognizer(bundle, stream="cam/0"), messages)
    twice = run(StreamRecognizer(bundle, stream="cam/0", members=[bundle]), messages)
    assert len(alone) > 50
    assert [(d.seq, d.raw_label, d.label) for d in twice] == [(d.seq, d.raw_label, d.label) for d in alone]
    assert [d.confidence for d in twice] == pytest.approx([d.confidence for d in alone], rel=1e-6, abs=1e-9)


def test_an_ensemble_averages_its_models_class_scores_and_code_concentration(bundle, stream):
    other = small_bundle(body_components=4, velocity_span_s=0.2)
    n_classes = len(bundle.classes)
    options = dict(stream="cam/0", top_k=n_classes)
    first = run(StreamRecognizer(bundle, **options), frames(stream))
    second = run(StreamRecognizer(other, **options), frames(stream))
    both = run(StreamRecognizer(bundle, members=[other], **options), frames(stream))
    assert [d.seq for d in both] == [d.seq for d in first] == [d.seq for d in second]
    changed = 0
    for a, b, e in zip(first, second, both):
        mean = {c: (p + _class_scores(b)[c]) / 2 for c, p in _class_scores(a).items()}
        assert _class_scores(e) == pytest.approx(mean, rel=1e-9)
        best, runner_up = sorted(mean.values(), reverse=True)[:2]
        concentrations = [d.confidence / (1 - d.scores[1][1] / d.scores[0][1]) for d in (a, b)]
        assert e.confidence == pytest.approx((1 - runner_up / best) * np.mean(concentrations), rel=1e-5, abs=1e-9)
        assert e.scores[0][0] == max(mean, key=mean.get)
        changed += e.scores[0][0] != a.scores[0][0]
    # The member's windows run on its own features: some decisions name another class than the bundle alone.
    assert changed > 0


def test_an_ensemble_member_keeps_its_own_window_lengths(bundle, stream):
    # A member trained for longer windows: the ensemble is multi-scale, each model coding its own windows.
    longest = max(bundle.window_lengths_s)
    other = replace(small_bundle(body_components=4, velocity_span_s=0.2), window_lengths_s=(longest,))
    options = dict(stream="cam/0", top_k=len(bundle.classes))
    ensemble = StreamRecognizer(bundle, members=[other], **options)
    both = run(ensemble, frames(stream))
    assert ensemble._members[0].window_lengths_s == (longest,)
    first = {d.seq: _class_scores(d) for d in run(StreamRecognizer(bundle, **options), frames(stream))}
    second = {d.seq: _class_scores(d) for d in run(StreamRecognizer(other, **options), frames(stream))}
    assert set(second) < set(first) == {d.seq for d in both}
    for d in both:
        alone = [first[d.seq]] + ([second[d.seq]] if d.seq in second else [])
        mean = {c: np.mean([scores[c] for scores in alone]) for c in first[d.seq]}
        assert _class_scores(d) == pytest.approx(mean, rel=1e-9)
    given = StreamRecognizer(bundle, members=[other], window_lengths_s=bundle.window_lengths_s)
    assert given._members[0].window_lengths_s == bundle.window_lengths_s


def test_an_ensemble_member_of_other_classes_is_refused(bundle):
    renamed = replace(bundle, classifier=replace(bundle.classifier, classes=bundle.classifier.classes[::-1].copy()))
    with pytest.raises(ValueError, match="ensemble member 0 has classes"):
        StreamRecognizer(bundle, members=[renamed])


def test_engine_streams_share_the_ensemble(bundle, stream):
    other = small_bundle(body_components=4, velocity_span_s=0.2)
    engine = Engine(bundle, members=[other])
    assert engine.warm_up() >= 1
    got = [engine.process(f, now=0.0) for f in frames(stream)[:200]]
    reference = run(StreamRecognizer(bundle, stream="cam/0", members=[other]), frames(stream)[:200])
    assert summary([d for d in got if d is not None]) == summary(reference)


@pytest.mark.parametrize("members", [0, 1])
def test_a_context_decides_as_its_decisions_rederived_from_a_context_free_engine(bundle, stream, members):
    from tabow.engine.context import with_context
    from tabow.tools.stream_eval import smooth_again

    others = [small_bundle(body_components=4, velocity_span_s=0.2)] if members else []
    options = dict(stream="cam/0", top_k=len(bundle.classes), members=others)
    plain = run(StreamRecognizer(bundle, **options), frames(stream))
    leaning = run(StreamRecognizer(bundle, context_half_life_s=20.0, context_weight=0.6, **options), frames(stream))
    rederived = smooth_again(with_context(plain, bundle.classes, 20.0, 0.6), 0.0, {"enter": 2, "exit": 3})
    assert summary(leaning) == summary(rederived)
    assert [d.scores for d in leaning] == [d.scores for d in rederived]
    assert [d.evidence for d in leaning] == [d.evidence for d in plain]
    assert [d.neighbors for d in leaning] == [d.neighbors for d in plain]
    # Leaning on the past changes some decisions, and holds the label longer after each change of action.
    assert sum(a.raw_label != b.raw_label for a, b in zip(leaning, plain)) > 0


def test_a_context_of_weight_zero_changes_nothing(bundle, stream):
    plain = run(StreamRecognizer(bundle, stream="cam/0"), frames(stream))
    weightless = run(StreamRecognizer(bundle, stream="cam/0", context_half_life_s=5.0, context_weight=0.0),
                     frames(stream))
    assert summary(weightless) == summary(plain)
    for d in plain:
        assert d.confidence == pytest.approx((1 - d.scores[1][1] / d.scores[0][1]) * d.concentration, rel=1e-6)
        assert sum(d.evidence) == pytest.approx(1.0)


@pytest.mark.parametrize("members", [0, 1])
def test_a_concentration_power_decides_as_its_decisions_rederived_from_an_engine_at_power_one(bundle, stream,
                                                                                              members):
    import dataclasses

    from tabow.tools.stream_eval import smooth_again

    others = [small_bundle(body_components=4, velocity_span_s=0.2)] if members else []
    # One window length: with several, the window a decision goes by depends on the power too.
    options = dict(stream="cam/0", members=others, window_lengths_s=(1.0,))
    plain = run(StreamRecognizer(bundle, **options), frames(stream))
    margins = sorted(1 - d.scores[1][1] / d.scores[0][1] for d in plain)
    threshold = margins[len(margins) // 3]
    thresholded = dataclasses.replace(bundle, null_threshold=threshold)
    margin_only = run(StreamRecognizer(thresholded, concentration_power=0.0, **options), frames(stream))
    for d in margin_only:
        assert d.confidence == pytest.approx(1 - d.scores[1][1] / d.scores[0][1], rel=1e-12)
    # The stream's final decision (a one-frame window) only carries events; smooth_again leaves it out.
    rederived = smooth_again(plain, threshold, {"enter": 2, "exit": 3}, concentration_power=0.0)
    assert summary(margin_only[:len(rederived)]) == summary(rederived)
    assert [d.events for d in margin_only[:len(rederived)]] == [d.events for d in rederived]
    # The margin alone keeps decisions the rejection score at the same threshold would have rejected.
    at_one = run(StreamRecognizer(thresholded, **options), frames(stream))
    assert sum(d.raw_label is not None for d in margin_only) > sum(d.raw_label is not None for d in at_one)


@pytest.mark.parametrize("members", [0, 1])
def test_a_window_length_power_prefers_the_longer_windows(bundle, stream, members):
    others = [small_bundle(body_components=4, velocity_span_s=0.2)] if members else []
    options = dict(stream="cam/0", top_k=len(bundle.classes), members=others)
    plain = run(StreamRecognizer(bundle, **options), frames(stream))
    recognizer = StreamRecognizer(bundle, window_length_power=2.0, **options)
    preferring = run(recognizer, frames(stream))
    # The members choose their windows so too: a decision averages each model's winning window's scores.
    assert [member.window_length_power for member in recognizer._members] == [2.0] * members
    longest = max(bundle.window_lengths_s)
    assert [d.seq for d in preferring] == [d.seq for d in plain]
    # Some decisions move to a longer window, none to a shorter one; the confidence is that window's own.
    moved = [(a, b) for a, b in zip(preferring, plain) if a.window_s != b.window_s]
    assert moved and all(a.window_s > b.window_s for a, b in moved)
    assert sum(d.window_s == pytest.approx(longest) for d in preferring) > \
        sum(d.window_s == pytest.approx(longest) for d in plain)
    if not members:
        for d in preferring:
            assert d.confidence == pytest.approx((1 - d.scores[1][1] / d.scores[0][1]) * d.concentration, rel=1e-6)


@pytest.mark.parametrize("options, match", [({"context_half_life_s": 5.0, "context_weight": 1.0}, "weight"),
                                            ({"context_half_life_s": 0.0, "context_weight": 0.5}, "half-life"),
                                            ({"min_fill": 2.0}, "min_fill"),
                                            ({"concentration_power": -1.0}, "concentration_power"),
                                            ({"concentration_power": float("nan")}, "concentration_power"),
                                            ({"window_length_power": -0.5}, "window_length_power"),
                                            ({"code_iter": 0}, "code_iter must be None or >= 1"),
                                            ({"neighbors_classes": 0}, "neighbors_classes must be >= 1"),
                                            ({"max_lost_fraction": 2.0}, "max_lost_fraction must be in"),
                                            ({"restart_gap": 0}, "restart_gap must be >= 1"),
                                            ({"action_delays": {"nope": 1.0}}, "\\['nope'\\] are not classes"),
                                            ({"action_delays": {"squat": -1.0}}, "are not seconds >= 0"),
                                            ({"window_length_power": float("inf")}, "window_length_power"),
                                            ({"end_actions": ("Bow",)}, "end_actions \\['Bow'\\] are not classes"),
                                            ({"top_k": 0}, "top_k must be >= 1"),
                                            ({"idle_s": -1.0}, "idle_s must be finite and > 0")])
def test_an_engine_refuses_bad_stream_options_before_any_frame(bundle, options, match):
    with pytest.raises(ValueError, match=match):
        Engine(bundle, **options)


@pytest.mark.parametrize("rate, hop", [(30.0, 1), (15.0, 2), (100.0, 1), (4.0, Fraction(15, 2))])
def test_decision_rate_sets_the_hop_at_the_streams_frame_rate(bundle, stream, rate, hop):
    recognizer = StreamRecognizer(bundle, decision_rate_hz=rate)
    decisions = run(recognizer, frames(stream)[:200])
    assert recognizer.hop_ == hop
    # 4 Hz at 30 fps: every 7 or 8 frames, by turns.
    assert set(np.diff([d.seq for d in decisions[1:]])) == {math.floor(hop), math.ceil(hop)}


@pytest.mark.parametrize("rate", [0.0, -5.0, float("nan"), float("inf")])
def test_decision_rate_must_be_a_positive_finite_number(bundle, rate):
    with pytest.raises(ValueError, match="decision_rate_hz"):
        StreamRecognizer(bundle, decision_rate_hz=rate)


@pytest.mark.parametrize("offset", [1e3, 1e30])
def test_coordinates_built_in_python_are_checked_as_the_decoder_checks_them(bundle, stream, offset, caplog):
    # A skeleton 1 km away or more (the wire refuses beyond 100 m) had every frame taken and named.
    caplog.set_level("INFO", logger="tabow.engine.recognizer")
    good = frames(stream)[:200]
    recognizer = StreamRecognizer(bundle, stream="cam/0")
    far = [replace(f, joints=f.joints + np.float32(offset)) for f in good[:100]]
    assert run(recognizer, far) == []
    assert recognizer.counters.invalid_reasons == {"absurd-value": 100} and recognizer.counters.accepted == 0
    assert caplog.text.count("as the wire protocol refuses it") == 1 and "stream 'cam/0'" in caplog.text
    assert run(recognizer, good[100:]) and recognizer.counters.accepted == 100


def test_frames_built_in_python_are_checked_as_the_decoder_checks_them(bundle, stream):
    good = frames(stream)[:40]
    recognizer = StreamRecognizer(bundle, stream="cam/0")
    bad = [replace(good[0], t=float("nan")), replace(good[1], t=-1.0), replace(good[2], seq=-5),
           replace(good[3], conf=np.ones(7, np.float32))]  # a conf of the wrong length, at min confidence 0
    assert [recognizer.process(f) for f in bad] == [None] * 4
    assert recognizer.counters.invalid_reasons == {"non-finite": 1, "absurd-value": 2, "shape": 1}
    # A NaN confidence is no confidence: with a floor, a frame of them all is lost, not taken as certain.
    floor = StreamRecognizer(bundle, stream="cam/0", min_joint_confidence=0.5)
    floor.process(replace(good[0], conf=np.full(20, np.nan, np.float32)))
    assert floor.counters.invalid_reasons == {"no-skeleton": 1}


def test_a_recognizer_without_a_stream_name_takes_its_first_frames(bundle, stream):
    named = StreamRecognizer(bundle, stream="cam/0")
    unnamed = StreamRecognizer(bundle)
    messages = frames(stream)[:200]
    decisions = run(unnamed, messages)
    assert {d.stream for d in decisions} == {"cam/0"}
    # The same decisions, on the same frames, as a recognizer given the name: its phase follows the name.
    assert summary(decisions) == summary(run(named, messages))
    assert all(encode(m) for d in decisions for m in d.to_messages())


@pytest.mark.parametrize("option", ["stream", "warned", "member_paths"])
def test_an_engine_refuses_the_options_it_sets_for_each_stream(bundle, option):
    with pytest.raises(ValueError, match=f"{option}: set by the engine for each stream"):
        Engine(bundle, **{option: None})


@pytest.mark.parametrize("end_seq, end_at, dropped", [(65, 120, 0), (0, 120, 0), (170, 170, 50), (10**9, 10**9, 0)])
def test_an_end_of_stream_never_goes_back_and_counts_the_frames_it_says_were_lost(bundle, stream, end_seq, end_at,
                                                                                 dropped):
    engine = Engine(bundle)
    held = [d for d in (engine.process(m, now=0.0) for m in frames(stream)[:120]) if d is not None]
    assert held[-1].label is not None
    end = engine.process(EndOfStream("cam/0", end_seq), now=0.0)
    # Before the frames it had, the end still follows them; past them by a wild jump, nothing is counted.
    assert end.seq == end_at and [m.seq for m in end.to_messages()] == [end_at]
    assert engine.counters()["dropped"] == dropped


def test_a_streams_unusable_frames_are_said_once_and_counted_always(bundle, stream, caplog):
    recognizer = StreamRecognizer(bundle, stream="cam/0")
    good = frames(stream)[:40]
    lost = [replace(f, joints=np.full_like(f.joints, np.nan)) if 10 <= k < 20 else f for k, f in enumerate(good)]
    half = [replace(f, joints=np.where(np.arange(20)[:, None] < 12, np.nan, f.joints).astype(np.float32))
            if 25 <= k < 30 else f for k, f in enumerate(lost)]
    with caplog.at_level(logging.INFO, logger="tabow.engine.recognizer"):
        run(recognizer, half)
    assert recognizer.counters.invalid_reasons == {"no-skeleton": 10, "lost-joints": 5}
    said = [r.getMessage() for r in caplog.records if "left out of its windows" in r.getMessage()]
    assert said == ["stream cam/0: seq 10 has no joint seen, left out of its windows (health "
                    "invalid_reasons.no-skeleton counts such frames)",
                    "stream cam/0: seq 25 has over 25% of its joints lost, left out of its windows (health "
                    "invalid_reasons.lost-joints counts such frames)"]


def test_with_a_context_the_veto_judges_the_windows_own_best_class(bundle, stream):
    from tabow.engine.decisions import neighbor_vetoes

    recognizer = StreamRecognizer(bundle, neighbor_veto=True, context_half_life_s=10.0, context_weight=0.6)
    decisions = [d for d in run(recognizer, frames(stream)) if d.evidence and d.rejected in (None, "veto")]
    names = [str(c) for c in bundle.classifier.classes]
    own = [names[int(np.argmax(d.evidence))] for d in decisions]
    assert any(o != d.scores[0][0] for o, d in zip(own, decisions))  # the context moved some decisions' best
    vetoed = [neighbor_vetoes(o, d.neighbors) for o, d in zip(own, decisions)]
    assert [d.rejected == "veto" for d in decisions] == vetoed


def test_a_skeleton_lost_as_long_as_the_longest_window_ends_the_segment_and_starts_fresh_windows(bundle, stream):
    clean = frames(stream)
    longest = max(round(s * FPS) for s in bundle.window_lengths_s)
    # A Kinect losing the body sends frames on, with no joint seen: seqs and times go on, the skeleton does not.
    lost = [replace(f, joints=np.full_like(f.joints, np.nan)) for f in clean[150:150 + longest + 20]]
    after = clean[150 + longest + 20:]
    recognizer = StreamRecognizer(bundle, stream="cam/0")
    run(recognizer, clean[:150])
    held = recognizer.label
    during = run(recognizer, lost)
    assert held is not None
    # The segment ends as the loss reaches the longest window, where the usable frames ended.
    assert [(d.seq, d.t, d.ended, [(e.kind, e.label) for e in d.events]) for d in during] == \
        [(150, clean[149].t, "gap", [("end", held)])]
    resumed = run(recognizer, after)
    # Nothing from before the loss decides after it (its first windows reached back 20 s on MSRC-12).
    assert resumed and min(d.window[0] for d in resumed) >= after[0].seq
    assert summary(resumed) == summary(run(StreamRecognizer(bundle, stream="cam/0"), after))
    assert recognizer.counters.gap_resets == 1
    shorter = StreamRecognizer(bundle, stream="cam/0")
    run(shorter, clean[:150] + lost[:longest - 1] + clean[150 + longest - 1:])
    assert shorter.counters.gap_resets == 0


@pytest.mark.parametrize("epoch, units_per_s", [(0.0, 1.0), (1.7e9, 1.0), (0.0, 1e3), (1.7e18, 1e9)])
def test_a_performance_is_not_reported_twice_across_a_reload(bundle, stream, epoch, units_per_s):
    # From an epoch too: the stream after the reload counts its event clock from the same origin; and on a clock
    # in milliseconds or epoch nanoseconds, whose event clock so far is put into seconds once that is seen.
    messages = [replace(m, t=epoch + m.t * units_per_s) for m in frames(stream)]
    engine = Engine(bundle)
    decisions = [engine.process(m, now=0.0) for m in messages]
    actions = [(d.t, e.label) for d in decisions if d is not None for e in d.events if e.kind == "action"]
    assert actions
    t_action, label = actions[0]
    engine = Engine(bundle)
    at = next(k for k, m in enumerate(messages) if m.t >= t_action)
    for m in messages[:at + 1]:
        engine.process(m, now=0.0)
    engine.replace_model(bundle)
    later = [engine.process(m, now=0.0) for m in messages[at + 1:]]
    again = [d.t for d in later if d is not None for e in d.events if e.kind == "action" and e.label == label]
    assert not again or (again[0] - t_action) / units_per_s >= 1.5


def test_a_reload_mid_performance_leaves_its_action_to_the_new_model(bundle, stream):
    # A rising peak confirmed at the reload and the same performance's peak a refractory time later, seen by the
    # new model's windows, were two actions for one performance (at 12 of 72 cuts of a generated stream).
    messages = frames(stream)
    for cut in range(45, len(messages) - 30, 7):
        engine = Engine(bundle)
        for m in messages[:cut + 1]:
            engine.process(m, now=0.0)
        at_reload = [e for d in engine.replace_model(bundle) for e in d.events if e.kind == "action"]
        assert not at_reload, f"an action at a reload after frame {cut}"


def test_a_skeleton_lost_with_frames_missing_too_and_a_late_frame_after_the_reset(bundle, stream):
    clean = frames(stream)
    longest = max(round(s * FPS) for s in bundle.window_lengths_s)
    # Every other frame of the loss never came: fewer unusable frames than the window, over more seqs.
    lost = [replace(f, joints=np.full_like(f.joints, np.nan)) for f in clean[150:150 + longest + 20:2]]
    recognizer = StreamRecognizer(bundle, stream="cam/0")
    run(recognizer, clean[:150] + lost)
    assert recognizer.counters.gap_resets == 1
    # The stream goes on from the frame that reset it: a late frame is out of order, not a fresh start.
    run(recognizer, [clean[150]])
    assert recognizer.counters.out_of_order == 1 and recognizer.counters.gap_resets == 1


def test_an_ensembles_unusable_frames_are_said_once_for_the_stream(bundle, stream, caplog):
    recognizer = StreamRecognizer(bundle, stream="cam/0", members=[bundle])
    lost = [replace(f, joints=np.full_like(f.joints, np.nan)) if k == 5 else f
            for k, f in enumerate(frames(stream)[:20])]
    with caplog.at_level(logging.INFO, logger="tabow.engine.recognizer"):
        run(recognizer, lost)
    assert sum("left out of its windows" in r.getMessage() for r in caplog.records) == 1


def test_a_skeleton_lost_then_frames_missing_resets_on_the_next_usable_frame(bundle, stream):
    clean = frames(stream)
    longest = max(round(s * FPS) for s in bundle.window_lengths_s)
    lost = [replace(f, joints=np.full_like(f.joints, np.nan)) for f in clean[150:180]]
    after = clean[150 + longest + 10:]  # the frames between the loss and these never came
    recognizer = StreamRecognizer(bundle, stream="cam/0")
    decisions = run(recognizer, clean[:150] + lost + after)
    assert recognizer.counters.gap_resets == 1
    assert min(d.window[0] for d in decisions if d.seq >= after[0].seq and d.window != (d.seq, d.seq)) >= after[0].seq


def test_an_end_action_ended_by_a_lost_skeleton_times_its_refractory_start_where_the_skeleton_was_last(bundle,
                                                                                                       stream):
    clean = frames(stream)
    longest = max(round(s * FPS) for s in bundle.window_lengths_s)
    probe = StreamRecognizer(bundle, stream="cam/0")
    run(probe, clean[:150])
    recognizer = StreamRecognizer(bundle, stream="cam/0", end_actions=(probe.label,))
    lost = [replace(f, joints=np.full_like(f.joints, np.nan)) for f in clean[150:150 + longest + 5]]
    ended = [d for d in run(recognizer, clean[:150] + lost) if d.ended == "gap"]
    assert [(e.kind, e.label) for e in ended[0].events] == [("action", probe.label), ("end", probe.label)]
    assert recognizer.last_actions[probe.label] <= clean[149].t


def test_a_reload_ends_an_end_action_segment_without_its_action(bundle, stream):
    probe = StreamRecognizer(bundle, stream="cam/0")
    run(probe, frames(stream)[:150])
    engine = Engine(bundle, end_actions=(probe.label,))
    for m in frames(stream)[:150]:
        engine.process(m, now=0.0)
    ends = engine.replace_model(bundle, end_actions=(probe.label,))
    assert [(e.kind, e.label) for d in ends for e in d.events] == [("end", probe.label)]


@pytest.mark.parametrize("turn, warned", [("y up", 0), ("y down", 1), ("y down, x mirrored", 1), ("z up", 0)])
def test_a_stream_upside_down_is_warned_of_once(bundle, stream, turn, warned, caplog):
    """y down, as an image's axes are: every frame accepted and its bones fit, so only its head below its root says
    so.  z up is not told from a person lying along the camera's axis, and not warned of."""
    caplog.set_level(logging.WARNING, logger="tabow.engine.recognizer")
    p = stream.positions
    turned = {"y up": p, "y down": p * np.float32([1, -1, 1]), "y down, x mirrored": p * np.float32([-1, -1, 1]),
              "z up": np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)}[turn]
    recognizer = StreamRecognizer(bundle, stream="cam/0")
    run(recognizer, frames(replace(stream, positions=turned)))
    assert recognizer.counters.odd_orientations == warned and recognizer.counters.odd_skeletons == 0
    said = [r.getMessage() for r in caplog.records if "odd_orientations" in r.getMessage()]
    assert len(said) == warned and all(m.startswith("stream cam/0: its head is below its root") for m in said)


@pytest.mark.parametrize("lost_in, stretched", [(0, False), (10, False), (2, True)])
def test_a_window_stretched_by_frames_lost_inside_it_says_its_span_and_is_counted(bundle, stream, lost_in, stretched,
                                                                                  caplog):
    # Every other frame lost: the windows hold their frames over twice their seconds, and had said nothing.
    caplog.set_level(logging.WARNING, logger="tabow.engine.recognizer")
    recognizer = StreamRecognizer(bundle, stream="cam/0")
    decisions = [d for d in run(recognizer, [m for m in frames(stream) if not lost_in or m.seq % lost_in])
                 if d.scores]
    spans = [d.span_s / d.window_s for d in decisions]
    assert all(d.span_s == (d.window[1] - d.window[0] + 1) / FPS for d in decisions)
    if stretched:
        assert max(spans) > 1.9 and recognizer.counters.stretched_decisions == sum(r > 1.25 for r in spans) > 0
        assert caplog.text.count("stretched_decisions") == 1 and "stream cam/0: a decision's window" in caplog.text
    else:
        assert max(spans) <= 1.25 and recognizer.counters.stretched_decisions == 0
        assert "stretched_decisions" not in caplog.text


def test_a_stream_whose_bones_do_not_fit_the_models_is_warned_of_once(bundle, stream, caplog):
    """Joints sent in another order than their layout's (MSR-Action3D's file order as kinect-v1) are accepted
    frame by frame; the stream's bone lengths against the model's say so, once, in the log and in health."""
    caplog.set_level(logging.WARNING, logger="tabow.engine.recognizer")
    right = StreamRecognizer(bundle, stream="right")
    run(right, frames(stream, "right"))
    assert right.counters.odd_skeletons == 0 and "do not fit" not in caplog.text
    msr_order = replace(stream, positions=convert(stream.positions, "kinect-v1", "msr-action3d"))
    wrong = StreamRecognizer(bundle, stream="wrong")
    run(wrong, frames(msr_order, "wrong"))
    assert wrong.counters.accepted == right.counters.accepted and wrong.counters.odd_skeletons == 1
    warned = [r.getMessage() for r in caplog.records if "do not fit" in r.getMessage()]
    assert len(warned) == 1 and "stream wrong:" in warned[0] and "layout 'kinect-v1'" in warned[0]
    # Its root-relative copy fits (the root at the origin is present, not lost).
    relative = replace(stream, positions=stream.positions - stream.positions[:, :1])
    centred = StreamRecognizer(bundle, stream="centred")
    run(centred, frames(relative, "centred"))
    assert centred.counters.odd_skeletons == 0 and centred.counters.filled == 0
