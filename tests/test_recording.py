"""Recordings: capture real messages over loopback, replay them byte for byte, convert to clips."""

from __future__ import annotations

import dataclasses
import itertools
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tabow.streamer.clip import Clip
from tabow.streamer.errors import FormatError
from tabow.streamer.protocol import EndOfStream, FrameMessage, decode, encode_frame
from tabow.streamer.publishers import FramePublisher
from tabow.streamer.recording import RecordedStream, RecordingSource, load_recording, read_recording, record
from tabow.streamer.sources import ClipSource
from test_sources import msr_clip
from zmq_capture import Capture


def _coco_with_conf(n: int = 12) -> list[FrameMessage]:
    rng = np.random.default_rng(4)
    frames = []
    for seq in range(n):
        joints = rng.uniform(-1, 1, (17, 3)).astype(np.float32)
        joints[seq % 17] = np.nan
        conf = rng.uniform(0, 1, 17).astype(np.float32) if seq % 3 else None
        frames.append(FrameMessage("cam/0", seq, 100.0 + seq / 30, "coco-17", joints, 30.0, conf))
    return frames


def _interleaved(msr: Clip) -> list:
    """Two streams interleaved: a real MSR-Action3D take (with lost frames) and a COCO stream with conf."""
    first = list(ClipSource(msr, stream="msr"))
    second = _coco_with_conf() + [EndOfStream("cam/0", 12)]
    messages = []
    for i in range(max(len(first), len(second))):
        messages += first[i:i + 1] + second[i:i + 1]
    return messages


def _start_recorder(path: Path, **kwargs) -> tuple[threading.Thread, str]:
    """Run ``record`` on a free loopback port in a thread; returns the thread and the bound endpoint."""
    bound: queue.Queue[str] = queue.Queue()
    thread = threading.Thread(target=record, args=("tcp://127.0.0.1:*", path),
                              kwargs={"ready": bound.put, **kwargs}, daemon=True)
    thread.start()
    return thread, bound.get(timeout=10.0)


def test_replayed_recording_is_byte_identical(tmp_path: Path, msr_dir: Path) -> None:
    messages = _interleaved(msr_clip(msr_dir))
    path = tmp_path / "take.npz"
    recorder, endpoint = _start_recorder(path)
    with Capture(eos_count=2) as original, \
            FramePublisher(original.endpoint, sndhwm=100_000, linger_ms=0) as pub:
        pub.connect(endpoint)
        assert pub.wait_for_subscribers(2, timeout_s=5.0)
        pub.replay(messages, speed=0)
        sent_bytes = original.wait()
        recorder.join(10.0)
    assert not recorder.is_alive()
    assert len(sent_bytes) == len(messages)

    with Capture(eos_count=2) as again, FramePublisher(again.endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, timeout_s=5.0)
        pub.replay(RecordingSource(path, speed=0))
        replayed = again.wait()
    assert replayed == sent_bytes


def test_recording_contents_and_clip_conversion(tmp_path: Path, msr_dir: Path) -> None:
    clip = msr_clip(msr_dir)
    path = tmp_path / "msr.npz"
    recorder, endpoint = _start_recorder(path)
    source = list(ClipSource(clip, stream="msr", start_seq=100))
    del source[10:15]  # frames dropped on the way: the clip keeps their slots, invalid
    with FramePublisher(endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, 5.0)
        pub.replay(source, speed=0)
        recorder.join(10.0)
    (stream,) = load_recording(path)
    assert stream.stream == "msr" and stream.layout == "msr-action3d"
    assert stream.n_frames == clip.n_frames - 5 and stream.eos_seq == 100 + clip.n_frames
    assert not stream.has_conf.any()
    (back,) = stream.to_clips()
    assert back.n_frames == clip.n_frames and back.fps == 15.0
    expected_valid = clip.valid.copy()
    expected_valid[10:15] = False
    np.testing.assert_array_equal(back.valid, expected_valid)
    np.testing.assert_array_equal(back.positions[back.valid], clip.positions[back.valid])


def test_max_frames_stops_recording(tmp_path: Path) -> None:
    path = tmp_path / "cut.npz"
    recorder, endpoint = _start_recorder(path, max_frames=5, stop_on_eos=False)
    with FramePublisher(endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, 5.0)
        pub.replay(_coco_with_conf(), speed=0)
        recorder.join(10.0)
    (stream,) = load_recording(path)
    assert stream.n_frames == 5 and stream.eos_seq is None
    assert list(stream.seq) == [0, 1, 2, 3, 4]
    assert stream.has_conf.tolist() == [False, True, True, False, True]


def test_recorder_waits_past_its_idle_timeout_for_the_first_frame_and_stop_writes_what_came(tmp_path: Path) -> None:
    path = tmp_path / "live.npz"
    stop = threading.Event()
    recorder, endpoint = _start_recorder(path, idle_timeout_s=0.2, stop_on_eos=False, stop=stop)
    with FramePublisher(endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, 5.0)
        time.sleep(0.6)  # a camera starting: three idle timeouts before its first frame
        pub.replay(_coco_with_conf(), speed=0)
        time.sleep(0.1)  # within the idle timeout: the recorder is still listening
        assert recorder.is_alive() and not path.exists()
        stop.set()
        recorder.join(10.0)
    assert not recorder.is_alive()
    (stream,) = load_recording(path)
    assert stream.n_frames == 12 and stream.eos_seq is None


def test_tabow_record_until_stopped_keeps_recording_past_the_streams_ends(tmp_path: Path) -> None:
    from test_curve import free_endpoint
    from tabow.tools.cli import main

    path, endpoint = tmp_path / "session.npz", free_endpoint()
    recorder = threading.Thread(target=main, args=(["record", endpoint, str(path), "--until-stopped",
                                                    "--duration", "3"],))
    recorder.start()
    left = [dataclasses.replace(f, stream="oak/0") for f in _coco_with_conf(6)]
    back = [dataclasses.replace(f, stream="oak/1", seq=f.seq + 60) for f in _coco_with_conf(6)]
    with FramePublisher(endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, 5.0)
        pub.replay([*left, EndOfStream("oak/0", 6)], speed=0)  # a person leaves the view: their stream ends
        time.sleep(1.0)
        pub.replay([*back, EndOfStream("oak/1", 66)], speed=0)  # and comes back on a new one
        recorder.join(10.0)
    assert not recorder.is_alive()
    assert [(s.stream, s.n_frames) for s in load_recording(path)] == [("oak/0", 6), ("oak/1", 6)]


def test_a_stream_name_that_comes_back_after_its_end_is_recorded_as_a_new_stream(tmp_path: Path) -> None:
    from test_curve import free_endpoint
    from tabow.tools.cli import main

    path, endpoint = tmp_path / "session.npz", free_endpoint()
    recorder = threading.Thread(target=main, args=(["record", endpoint, str(path), "--until-stopped",
                                                    "--duration", "3"],))
    recorder.start()
    first = _coco_with_conf(6)
    again = [dataclasses.replace(f, seq=f.seq + 100) for f in _coco_with_conf(4)]  # the same name, replayed
    with FramePublisher(endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, 5.0)
        pub.replay([*first, EndOfStream(first[0].stream, 6)], speed=0)
        time.sleep(0.5)
        pub.replay([*again, EndOfStream(first[0].stream, 104)], speed=0)
        recorder.join(10.0)
    assert not recorder.is_alive()
    streams = load_recording(path)
    assert [(s.stream, s.n_frames, s.eos_seq) for s in streams] == [(first[0].stream, 6, 6), (first[0].stream, 4, 104)]
    assert [m.seq for m in read_recording(path).messages()] == [*range(6), 6, *range(100, 104), 104]


def test_streams_of_clocks_that_disagree_replay_each_at_its_own_rate(tmp_path: Path) -> None:
    from tabow.streamer import recording

    # Camera A's clock reads 100 s, camera B's 5000 s; B joins after A's 10th frame; then A restarts at 0 s.
    a = _coco_with_conf(30)
    b = [dataclasses.replace(f, stream="cam/1", t=f.t + 4900.0) for f in _coco_with_conf(20)]
    again = [dataclasses.replace(f, t=f.t - 100.0) for f in _coco_with_conf(10)]
    builder = recording._Builder()
    for msg in [*a[:10], *[m for pair in zip(a[10:30], b) for m in pair], EndOfStream("cam/0", 30), *again]:
        builder.add(msg)
    recording.save_recording(tmp_path / "r.npz", builder.build())
    paced = [t for t, _ in recording.RecordingSource(tmp_path / "r.npz").encoded() if t is not None]
    # One playback clock: 30 frames of A at 30 fps, B alongside, A again after its end, never backwards by
    # more than a frame interval or jumping ahead.
    assert paced[0] == a[0].t and max(np.abs(np.diff(paced))) <= 1 / 30 + 1e-9
    assert paced[-1] - paced[0] == pytest.approx((29 + 9) / 30)  # A's 29 intervals, then the restart's 9


def test_a_stream_captured_faster_than_real_time_holds_no_other_stream_up(tmp_path: Path) -> None:
    from tabow.streamer.recording import Recording, save_recording

    # Stream b, replayed with --speed 0 while it was recorded, arrived with a's first frames but its clock
    # spans 10 s; a's 30 frames span 1 s.  Paced in arrival order, a waited behind b's frames for 10 s.
    a = dataclasses.replace(_recorded(list(range(30)), [k / 30 for k in range(30)]), eos_seq=30)
    b = dataclasses.replace(_recorded(list(range(20)), [k / 2 for k in range(20)]), stream="cam/1", eos_seq=20)
    order = [(0, 0), *[(1, k) for k in range(21)], *[(0, k) for k in range(1, 31)]]
    save_recording(tmp_path / "two.npz", Recording([a, b], np.array(order, np.int64)))
    sent = [(t, decode(data)) for t, data in RecordingSource(tmp_path / "two.npz", speed=1).encoded()]
    paced = [t for t, _ in sent if t is not None]
    assert paced == sorted(paced)  # the publisher never sleeps past a message that is due
    times = {name: [t for t, m in sent if t is not None and m.stream == name] for name in ("cam/0", "cam/1")}
    assert times["cam/0"][-1] - times["cam/0"][0] == pytest.approx(29 / 30)
    assert times["cam/1"][-1] - times["cam/1"][0] == pytest.approx(9.5)
    # Each stream's messages in its own order, its end of stream after its last frame; unpaced, as recorded.
    for name, n in (("cam/0", 30), ("cam/1", 20)):
        assert [m.seq for _, m in sent if m.stream == name] == list(range(n + 1))
    unpaced = [decode(data) for _, data in RecordingSource(tmp_path / "two.npz", speed=0).encoded()]
    assert [(m.stream, m.seq) for m in unpaced] == [(m.stream, m.seq) for m in read_recording(tmp_path / "two.npz")
                                                    .messages()]


def test_a_source_that_started_over_within_a_recorded_stream_is_paced_after_its_first_run(tmp_path: Path) -> None:
    from tabow.streamer.recording import Recording, save_recording

    # 90 frames, then seq and clock back to 0 for 90 more with no end of stream between: they went out at
    # once, 3 s of motion in a burst.
    run = list(range(90))
    stream = _recorded(run + run, [k / 30 for k in run] * 2)
    save_recording(tmp_path / "again.npz", Recording([stream], np.array([(0, k) for k in range(180)], np.int64)))
    paced = [t for t, _ in RecordingSource(tmp_path / "again.npz").encoded()]
    assert paced == sorted(paced) and paced[-1] - paced[0] == pytest.approx(2 * 89 / 30)
    # Looped, each lap is paced as the first, a frame interval after the lap before.
    looped = [t for t, _ in itertools.islice(RecordingSource(tmp_path / "again.npz", loop=True).encoded(), 360)]
    assert looped == sorted(looped) and looped[180] - looped[179] == pytest.approx(1 / 30)
    assert looped[180:] == pytest.approx([t + 2 * 89 / 30 + 1 / 30 for t in looped[:180]])


def test_a_stream_that_starts_a_moment_after_the_others_ended_is_recorded_too(tmp_path: Path) -> None:
    # Sources launched together start a moment apart: the first one's end stopped the recorder, and the
    # second stream was lost.
    path, result, bound = tmp_path / "late.npz", [], queue.Queue()
    thread = threading.Thread(target=lambda: result.append(record("tcp://127.0.0.1:*", path, ready=bound.put)),
                              daemon=True)
    thread.start()
    late = [dataclasses.replace(f, stream="cam/1") for f in _coco_with_conf(4)]
    with FramePublisher(bound.get(timeout=10.0), linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, 5.0)
        pub.replay([*_coco_with_conf(6), EndOfStream("cam/0", 6)], speed=0)
        time.sleep(0.4)
        pub.replay([*late, EndOfStream("cam/1", 4)], speed=0)
        thread.join(10.0)
    (recording,) = result
    assert [(s.stream, s.n_frames) for s in recording.streams] == [("cam/0", 6), ("cam/1", 4)]
    assert recording.stopped_by == "every stream ended"


class _StopOnceSent(threading.Event):
    """A stop that comes once every frame is sent, the recorder's loop held until then (once it is subscribed),
    so that all are queued on its socket: a Ctrl-C as an unpaced replay, faster than any recorder, ends."""

    def __init__(self) -> None:
        super().__init__()
        self.subscribed, self.sent = threading.Event(), threading.Event()

    def is_set(self) -> bool:
        return self.subscribed.is_set() and self.sent.wait(30.0)


def test_a_stop_writes_the_frames_already_queued_and_says_when_some_were_left(tmp_path: Path, monkeypatch) -> None:
    from tabow.streamer import recording

    frames = _coco_with_conf(20_000)
    for name, drain_s in (("all.npz", recording.DRAIN_S), ("cut.npz", 0.0)):
        monkeypatch.setattr(recording, "DRAIN_S", drain_s)
        stop, made = _StopOnceSent(), queue.Queue()
        thread, endpoint = _start_recorder(tmp_path / name, stop=stop, stop_on_eos=False, before_write=made.put)
        with FramePublisher(endpoint, linger_ms=5000) as pub:
            assert pub.wait_for_subscribers(1, 10.0)
            stop.subscribed.set()
            pub.replay(frames, speed=0)
        time.sleep(0.1)  # the last frames reach the socket
        stop.sent.set()
        thread.join(30.0)
        stopped_by, kept = made.get(timeout=1).stopped_by, load_recording(tmp_path / name)[0].n_frames
        if drain_s:
            assert (stopped_by, kept) == ("asked to stop", 20_000)
        else:
            assert stopped_by == "asked to stop; after 0 s of reading the frames that had come, those still queued " \
                                 "were left" and kept < 20_000


def test_a_recorder_that_received_nothing_writes_nothing(tmp_path: Path) -> None:
    path = tmp_path / "none.npz"
    assert record("tcp://127.0.0.1:*", path, duration_s=0.3, idle_timeout_s=0.1).streams == []
    assert not path.exists()


def _recorder(path: Path, *flags: str) -> tuple[subprocess.Popen, str]:
    """``tabow record`` on a free loopback port, writing ``path``; returns the process and its endpoint."""
    recorder = subprocess.Popen([sys.executable, "-m", "tabow.tools.cli", "record", "tcp://127.0.0.1:*", str(path),
                                 *flags], stderr=subprocess.PIPE, text=True)
    return recorder, recorder.stderr.readline().split(" on ")[1].split()[0]


# A person's Ctrl-C or closed terminal exits 128 + the signal's number, as a shell reports them; a
# supervisor's SIGTERM the status of the command's own end.
STOP_STATUS = {"SIGINT": 130, "SIGTERM": 0, "SIGHUP": 129}


@pytest.mark.parametrize("name", sorted(STOP_STATUS))
def test_tabow_record_stops_on_a_stop_signal_and_writes_what_came(tmp_path: Path, name: str) -> None:
    path = tmp_path / "session.npz"
    recorder, endpoint = _recorder(path)
    try:
        with FramePublisher(endpoint, linger_ms=0) as pub:
            assert pub.wait_for_subscribers(1, 10.0)
            pub.replay(_coco_with_conf(), speed=0)
            time.sleep(0.3)
        recorder.send_signal(getattr(signal, name))
        assert recorder.wait(10.0) == STOP_STATUS[name], recorder.stderr.read()
    finally:
        recorder.kill()
    err = recorder.stderr.read()
    assert f"writing 12 frames to {path}...\n" in err and f"wrote {path}: 1 stream, 12 frames" in err
    (stream,) = load_recording(path)
    assert stream.n_frames == 12


@pytest.mark.parametrize("name, status", [("SIGINT", 130), ("SIGTERM", 1)])
def test_tabow_record_stopped_before_any_frame_says_so(tmp_path: Path, name: str, status: int) -> None:
    recorder, _ = _recorder(tmp_path / "session.npz")
    try:
        recorder.send_signal(getattr(signal, name))
        assert recorder.wait(10.0) == status
    finally:
        recorder.kill()
    said = recorder.stderr.read()
    assert said == "tabow record: stopped before any frame came on tcp://127.0.0.1:*; nothing written\n"
    assert not list(tmp_path.iterdir())


def test_a_hangup_as_tabow_record_writes_loses_nothing(tmp_path: Path) -> None:
    # The terminal closes just as the recording is written: its handler is there until the file is whole.
    hung_up_while_writing = ("import os, signal, sys, time\n"
                             "from tabow.streamer import recording\n"
                             "from tabow.tools.cli import main\n"
                             "save = recording.save_recording\n"
                             "def hang_up_and_save(path, made):\n"
                             "    os.kill(os.getpid(), signal.SIGHUP)\n"
                             "    time.sleep(0.2)\n"
                             "    save(path, made)\n"
                             "recording.save_recording = hang_up_and_save\n"
                             "sys.exit(main(sys.argv[1:]))\n")
    path = tmp_path / "session.npz"
    recorder = subprocess.Popen([sys.executable, "-c", hung_up_while_writing, "record", "tcp://127.0.0.1:*", str(path),
                                 "--max-frames", "12"], stderr=subprocess.PIPE, text=True)
    try:
        endpoint = recorder.stderr.readline().split(" on ")[1].split()[0]
        with FramePublisher(endpoint, linger_ms=0) as pub:
            assert pub.wait_for_subscribers(1, 10.0)
            pub.replay(_coco_with_conf(), speed=0)
            assert recorder.wait(20.0) == 129  # the hangup's status: it came, and was taken
    finally:
        recorder.kill()
    assert "wrote" in recorder.stderr.read()
    assert [p.name for p in tmp_path.iterdir()] == ["session.npz"] and load_recording(path)[0].n_frames == 12


@pytest.mark.parametrize("name", sorted(STOP_STATUS))
def test_tabow_replay_loop_stops_on_a_stop_signal_and_ends_its_stream(tmp_path: Path, name: str) -> None:
    with Capture(eos_count=1) as capture:
        replay = subprocess.Popen([sys.executable, "-m", "tabow.tools.cli", "replay", "generated", "--loop",
                                   "--speed", "4", "--stream", "cam/0", "--to", capture.endpoint],
                                  stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 20.0
            while len(capture.messages) < 20 and time.monotonic() < deadline:
                time.sleep(0.05)
            replay.send_signal(getattr(signal, name))
            assert replay.wait(10.0) == STOP_STATUS[name]
        finally:
            replay.kill()
        messages = [decode(m) for m in capture.wait()]
    assert "stopped; its streams ended" in replay.stderr.read()
    assert isinstance(messages[-1], EndOfStream) and messages[-1].seq == messages[-2].seq + 1


def test_a_recording_in_a_clip_folder_converts_to_one_unlabelled_clip_per_stream(tmp_path: Path) -> None:
    from tabow.streamer.clip import load_clip, save_clip
    from tabow.streamer.datasets import load_clip_folder
    from tabow.streamer.generated import MotionGenerator
    from tabow.tools.cli import main

    folder = tmp_path / "session"
    folder.mkdir()
    recorder, endpoint = _start_recorder(folder / "take.npz")
    second = [dataclasses.replace(f, stream="cam/1", seq=f.seq + 100) for f in _coco_with_conf(8)]
    with FramePublisher(endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, 5.0)
        pub.replay([*_coco_with_conf(), *second, EndOfStream("cam/0", 12), EndOfStream("cam/1", 108)], speed=0)
        recorder.join(10.0)
    save_clip(folder / "wave.npz", MotionGenerator(seed=1).library(n_per_class=1, n_subjects=1)[0])
    streams = {s.stream: s for s in load_recording(folder / "take.npz")}
    clips = load_clip_folder(folder)
    assert [c.source for c in clips[:2]] == [f"{folder / 'take.npz'}#cam/0", f"{folder / 'take.npz'}#cam/1"]
    assert clips[2].label and not clips[0].label and not clips[1].label
    main(["convert", "clips", "--data", str(folder), "--out", str(tmp_path / "out")])
    for name, stream in (("take.cam-0.npz", "cam/0"), ("take.cam-1.npz", "cam/1")):
        clip = load_clip(tmp_path / "out" / name)
        (expected,) = streams[stream].to_clips()
        assert clip.layout == "coco-17" and clip.label == "" and clip.n_frames == expected.n_frames
        np.testing.assert_array_equal(clip.positions, expected.positions)
    assert (tmp_path / "out" / "wave.npz").exists()


def _recorded(seq: list[int], t: list[float], fps: float = 30.0) -> RecordedStream:
    n = len(seq)
    joints = np.arange(n * 17 * 3, dtype=np.float32).reshape(n, 17, 3) / 1000
    return RecordedStream("cam/0", "coco-17", np.asarray(seq, np.int64), np.asarray(t, np.float64),
                          np.full(n, fps), joints, np.zeros((n, 17), np.float32), np.zeros(n, bool))


def test_a_recorded_source_that_started_over_becomes_clips_of_its_runs_never_spliced_or_filled() -> None:
    run = list(range(40))
    times = [k / 30 for k in run]
    # Dropped frames (a gap its clock agrees with) stay in the clip, invalid; a frame a little late is kept.
    (clip,) = _recorded(run[:20] + run[25:] + [22], times[:20] + times[25:] + [times[22]]).to_clips()
    assert clip.n_frames == 40 and clip.valid.tolist() == [k not in (20, 21, 23, 24) for k in run]
    # Seq back to 0 with no end of stream: a restarted source, whose frames must not replace the first run's.
    restarted = _recorded(run + run[:10], times + [2.0 + x for x in times[:10]]).to_clips()
    assert [c.n_frames for c in restarted] == [40, 10]
    np.testing.assert_array_equal(restarted[1].positions, _recorded(run + run[:10], times * 2).joints[40:])
    # Seq 10^10 ahead a frame later: a renumbering, not 10^10 lost frames; a pause of a minute: a new run.
    renumbered = _recorded(run + [10**10 + k for k in run], times + [times[-1] + (k + 1) / 30 for k in run])
    assert [c.n_frames for c in renumbered.to_clips()] == [40, 40]
    paused = _recorded(run + [41], times + [times[-1] + 60.0])
    assert [c.n_frames for c in paused.to_clips()] == [40, 1]


def test_a_recorded_clock_in_milliseconds_is_read_as_such_not_as_a_pause_per_frame(tmp_path: Path) -> None:
    from tabow.streamer import recording
    from tabow.tools.data_summary import recording_summary

    # Read as seconds, each 33 ms step is a pause over 10 s: a clip per frame, replay 1000 times too slow.
    run = list(range(40))
    ms = [1.7e12 + 1000 * k / 30 for k in run]
    stream = _recorded(run + run[:10], ms + [ms[-1] + 5000 + 1000 * k / 30 for k in run[:10]])
    assert stream.clock_scale() == pytest.approx(1000.0, rel=1e-3)
    assert [c.n_frames for c in stream.to_clips()] == [40, 10]  # the restart is still told
    seconds = _recorded(run, [k / 30 for k in run])
    assert seconds.clock_scale() == 1.0 and len(seconds.to_clips()) == 1
    builder = recording._Builder()
    for i in range(len(run)):
        builder.add(dataclasses.replace(_coco_with_conf(1)[0], seq=run[i], t=ms[i]))
    recording.save_recording(tmp_path / "ms.npz", builder.build())
    paced = [t for t, _ in RecordingSource(tmp_path / "ms.npz").encoded() if t is not None]
    assert paced[-1] - paced[0] == pytest.approx(39 / 30, rel=1e-3)
    (summary,) = recording_summary(tmp_path / "ms.npz")["streams"]
    assert summary["duration_s"] == pytest.approx(39 / 30, rel=1e-3)
    assert summary["clock_units_per_s"] == pytest.approx(1e3, rel=1e-3)
    assert [m.t for m in RecordingSource(tmp_path / "ms.npz")] == ms  # sent as recorded


def test_a_recorded_stream_whose_rate_changed_becomes_a_clip_per_rate_each_at_its_own() -> None:
    # A second at 30 fps, then four at 15 (a camera's pose network slowing down): one clip at the median
    # rate stretched the whole to 6 s.
    seqs = list(range(90))
    times = [k / 30 for k in range(30)] + [1.0 + k / 15 for k in range(60)]
    changed = _recorded(seqs, times)
    changed.fps[30:] = 15.0
    assert [(c.n_frames, c.fps) for c in changed.to_clips()] == [(30, 30.0), (60, 15.0)]
    # A rate worked out from arrival times jitters without moving: one clip.
    jittered = _recorded(seqs, [k / 30 for k in seqs])
    jittered.fps[1::2] = 36.0
    assert len(jittered.to_clips()) == 1


def test_inspect_tells_a_rate_change_from_a_restart_and_many_restarts_from_one_source(tmp_path: Path) -> None:
    from tabow.streamer.recording import Recording, save_recording
    from tabow.tools.data_summary import describe_recording, recording_summary

    changed = _recorded(list(range(40)), [k / 30 for k in range(10)] + [1 / 3 + k / 15 for k in range(30)])
    changed.fps[10:] = 15.0
    # Two cameras under one name, 200 seqs apart, their frames alternating.
    shared = _recorded([k // 2 + 200 * (k % 2) for k in range(60)], [k / 60 for k in range(60)])
    for name, stream in (("changed", changed), ("shared", shared)):
        order = np.array([(0, k) for k in range(stream.n_frames)], np.int64)
        save_recording(tmp_path / f"{name}.npz", Recording([stream], order))
    (summary,) = recording_summary(tmp_path / "changed.npz")["streams"]
    assert (summary["restarts"], summary["rate_changes"]) == (0, 1)
    text = describe_recording(recording_summary(tmp_path / "changed.npz"))
    assert "frame rate changed 1 time(s)" in text and "started over" not in text
    text = describe_recording(recording_summary(tmp_path / "shared.npz"))
    assert "two sources sending under one name?" in text


def test_a_looped_recording_plays_byte_for_byte_then_carries_seq_and_time_on(tmp_path: Path) -> None:
    path = tmp_path / "two.npz"
    recorder, endpoint = _start_recorder(path)
    second = [dataclasses.replace(f, stream="cam/1", seq=f.seq + 100) for f in _coco_with_conf(4)]
    with FramePublisher(endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, 5.0)
        pub.replay([*_coco_with_conf(), *second, EndOfStream("cam/0", 12), EndOfStream("cam/1", 104)], speed=0)
        recorder.join(10.0)
    once = list(RecordingSource(path, speed=0))
    looped = list(itertools.islice(RecordingSource(path, speed=0, loop=True), 3 * 16))
    assert not any(isinstance(m, EndOfStream) for m in looped)
    frames = [m for m in once if isinstance(m, FrameMessage)]
    assert [encode_frame(m) for m in looped[:16]] == [encode_frame(m) for m in frames]
    lap_time = frames[11].t - frames[0].t + 1 / 30
    for lap in (1, 2):
        for m, first in zip(looped[16 * lap:16 * (lap + 1)], frames):
            assert (m.stream, m.seq) == (first.stream, first.seq + lap * (12 if first.stream == "cam/0" else 4))
            assert m.t == pytest.approx(first.t + lap * lap_time)
            np.testing.assert_array_equal(m.joints, first.joints)
    times = [m.t for m in looped if m.stream == "cam/0"]
    assert all(b > a for a, b in zip(times, times[1:]))


def test_laps_of_a_stream_name_that_recurs_never_overlap(tmp_path: Path) -> None:
    from tabow.streamer.recording import Recording, save_recording

    # A person in view, gone (end of stream), back under the same name with a source counting afresh.
    first = dataclasses.replace(_recorded(list(range(10)), [k / 30 for k in range(10)]), eos_seq=10)
    back = _recorded(list(range(5)), [1.0 + k / 30 for k in range(5)])
    order = np.array([(0, k) for k in range(11)] + [(1, k) for k in range(5)], np.int64)
    save_recording(tmp_path / "back.npz", Recording([first, back], order))
    looped = list(itertools.islice(RecordingSource(tmp_path / "back.npz", speed=0, loop=True), 3 * 15))
    laps = [[m.seq for m in looped[15 * k:15 * (k + 1)]] for k in range(3)]
    assert laps[0] == list(range(10)) + list(range(5))
    assert max(laps[0]) < min(laps[1]) and max(laps[1]) < min(laps[2])


def test_bad_recording_files_raise_format_error(tmp_path: Path) -> None:
    not_npz = tmp_path / "x.npz"
    not_npz.write_bytes(b"hello")
    with pytest.raises(FormatError, match="x.npz"):
        read_recording(not_npz)
    wrong = tmp_path / "clip.npz"
    np.savez(wrong, positions=np.zeros((1, 17, 3)))
    with pytest.raises(FormatError, match="tabow-recording-1"):
        read_recording(wrong)
    broken = tmp_path / "broken.npz"
    np.savez(broken, format=np.str_("tabow-recording-1"), streams=np.array(["s"]), order=np.zeros((1, 2), np.int64),
             **{"0.layout": np.str_("coco-17"), "0.seq": np.arange(2), "0.t": np.zeros(2), "0.fps": np.ones(2),
                "0.joints": np.zeros((2, 20, 3), np.float32), "0.conf": np.zeros((2, 17), np.float32),
                "0.has_conf": np.zeros(2, bool), "0.eos_seq": np.int64(-1)})
    with pytest.raises(FormatError, match="joints"):
        read_recording(broken)


def _one_stream_file(path: Path, change: Callable[[dict], None]) -> Path:
    """A valid one-stream recording of 6 frames, with ``change`` applied to its arrays."""
    arrays = {"format": np.str_("tabow-recording-1"), "streams": np.array(["s"]),
              "order": np.stack([np.zeros(6, np.int64), np.arange(6)], axis=1), "0.layout": np.str_("coco-17"),
              "0.seq": np.arange(6), "0.t": np.arange(6) / 30.0, "0.fps": np.full(6, 30.0),
              "0.joints": np.ones((6, 17, 3), np.float32), "0.conf": np.ones((6, 17), np.float32),
              "0.has_conf": np.ones(6, bool), "0.eos_seq": np.int64(-1)}
    arrays["0.joints"][2] = np.nan  # a frame with no skeleton: valid
    change(arrays)
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize("key, index, value, what", [
    ("0.t", 4, np.nan, "a time that is negative or not finite"), ("0.t", 4, -1.0, "a time that is negative"),
    ("0.fps", 4, 0.0, "a frame rate outside"), ("0.fps", 4, 5000.0, "a frame rate outside"),
    ("0.joints", (4, 0, 1), np.inf, "a coordinate that is infinite or beyond 100 m"),
    ("0.joints", (4, 0, 1), 250.0, "a coordinate that is infinite or beyond 100 m"),
    ("0.conf", (4, 3), 1.5, "a confidence outside"), ("0.seq", 4, -2, "a negative seq"),
])
def test_a_recording_holding_a_frame_the_protocol_refuses_is_refused_naming_the_frame(tmp_path, key, index, value,
                                                                                    what):
    assert len(read_recording(_one_stream_file(tmp_path / "good.npz", lambda a: None)).streams[0].t) == 6
    path = _one_stream_file(tmp_path / "bad.npz", lambda a: a[key].__setitem__(index, value))
    with pytest.raises(FormatError, match=f"bad.npz: stream s: frame 4 .*{what}"):
        read_recording(path)


@pytest.mark.parametrize("change, says", [
    (lambda a: a.__setitem__("streams", np.array(["my cam"])), r"stream 0: stream name 'my cam' is not printable"),
    (lambda a: a.__setitem__("streams", np.array([["s"]])), r"entry streams is a 2-d <U1 array; expected 1-d"),
    (lambda a: a.__setitem__("order", a["order"] + 0.5), r"entry order is a 2-d float64 array; expected 2-d of "
                                                          r"dtype kind i or u"),
    (lambda a: a.__setitem__("0.has_conf", np.ones(6, np.int8)), r"entry 0.has_conf is a 1-d int8 array"),
    (lambda a: a.__setitem__("0.seq", np.arange(6) + 0.5), r"entry 0.seq is a 1-d float64 array"),
    (lambda a: a.__setitem__("0.eos_seq", np.array([5, 6])), r"entry 0.eos_seq is a 1-d int64 array; expected 0-d"),
    (lambda a: a.__setitem__("0.notes", np.array([1])), r"recording has unknown entries \['0.notes'\]"),
])
def test_a_recording_entry_of_the_wrong_kind_is_refused_naming_it(tmp_path, change, says):
    with pytest.raises(FormatError, match=f"bad.npz: {says}"):
        read_recording(_one_stream_file(tmp_path / "bad.npz", change))


@pytest.mark.parametrize("name, error, says", [
    ("missing/take.npz", FileNotFoundError, "no folder to write it in"),
    ("afile/take.npz", NotADirectoryError, "not a folder to write in"),
    ("take", ValueError, "would be written as"),
])
def test_a_recording_that_could_not_be_written_is_refused_before_its_socket_opens(tmp_path, name, error, says):
    (tmp_path / "afile").write_text("")
    opened = []
    with pytest.raises(error, match=says):
        record("tcp://127.0.0.1:*", tmp_path / name, duration_s=60, ready=opened.append)
    assert opened == []


def test_tabow_record_refuses_such_a_path_as_a_usage_error(tmp_path, capsys):
    from tabow.tools.cli import build_parser

    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args(["record", "tcp://127.0.0.1:5555", str(tmp_path / "missing" / "take.npz")])
    assert refused.value.code == 2 and "no folder to write it in" in capsys.readouterr().err


def test_replay_refuses_a_recording_of_no_message(tmp_path: Path) -> None:
    from tabow.streamer.recording import Recording, save_recording
    from tabow.tools.live import replay_source

    empty = tmp_path / "empty.npz"
    save_recording(empty, Recording([]))
    assert read_recording(empty).streams == []
    with pytest.raises(SystemExit, match="empty.npz is a recording of no message"):
        replay_source(str(empty), speed=0, loop=False, stream=None)


def test_replay_refuses_a_stream_name_for_a_recording_whose_streams_keep_theirs(tmp_path: Path) -> None:
    from tabow.tools.live import replay_source

    from tabow.streamer import recording

    builder = recording._Builder()
    for msg in _coco_with_conf(3):
        builder.add(msg)
    recording.save_recording(tmp_path / "r.npz", builder.build())
    with pytest.raises(SystemExit, match=r"r.npz is a recording, whose streams keep their names \(cam/0\)"):
        replay_source(str(tmp_path / "r.npz"), speed=0, loop=False, stream="renamed")
    kept = replay_source(str(tmp_path / "r.npz"), speed=0, loop=False, stream=None)
    assert [m.stream for m in kept] == ["cam/0"] * 3


def test_a_recording_that_cannot_be_written_where_asked_is_kept_in_the_temporary_directory(tmp_path: Path) -> None:
    from tabow.streamer.recording import Recording, _save_or_rescue

    stream = _recorded(list(range(5)), [k / 30 for k in range(5)])
    order = np.stack([np.zeros(5, np.int64), np.arange(5)], axis=1)
    # The folder went while the session was held (checked at the start, gone at the end).
    with pytest.raises(OSError, match="cannot write .*gone/session.npz.*; what came is kept at (.*) instead") as info:
        _save_or_rescue(tmp_path / "gone" / "session.npz", Recording([stream], order))
    rescued = Path(str(info.value).rsplit("kept at ", 1)[1].removesuffix(" instead"))
    (back,) = load_recording(rescued)
    np.testing.assert_array_equal(back.joints, stream.joints)
    rescued.unlink()
    rescued.parent.rmdir()
