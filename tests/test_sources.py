"""Frame sources: clip replay (seq, time, invalid frames, looping) and the ZeroMQ subscriber."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import zmq

from tabow.streamer.clip import Clip
from tabow.streamer.protocol import EndOfStream, FrameMessage, encode, encode_frame
from tabow.streamer.sources import ClipSource, GeneratedSource, PlaylistSource, ZmqFrameSource, check_streamable


def msr_clip(msr_dir: Path, name: str = "a20_s02_e03_skeleton3D.txt") -> Clip:
    """A real MSR-Action3D sequence (x y z c per joint line); all-zero frames are lost tracking."""
    rows = np.loadtxt(msr_dir / name, dtype=np.float32).reshape(-1, 20, 4)
    positions = rows[..., :3]
    return Clip(positions, 15.0, "msr-action3d", source=name, valid=np.abs(positions).sum(axis=(1, 2)) > 0)


def test_clip_source_sends_every_frame_with_invalid_ones_as_nan(msr_dir: Path) -> None:
    clip = msr_clip(msr_dir)
    items = list(ClipSource(clip, stream="msr", start_seq=5))
    frames, eos = items[:-1], items[-1]
    assert len(frames) == clip.n_frames and eos == EndOfStream("msr", 5 + clip.n_frames)
    assert [f.seq for f in frames] == list(range(5, 5 + clip.n_frames))
    np.testing.assert_allclose([f.t for f in frames], np.arange(clip.n_frames) / 15.0)
    lost = np.array([not f.valid.any() for f in frames])
    np.testing.assert_array_equal(lost, ~clip.valid)
    assert lost.sum() == 33
    kept = np.flatnonzero(clip.valid)[0]
    np.testing.assert_array_equal(frames[kept].joints, clip.positions[kept])
    assert all(f.layout == "msr-action3d" and f.fps == 15.0 for f in frames)
    assert not np.isnan(clip.positions).any()


def test_clip_source_loop_keeps_seq_and_time_monotonic() -> None:
    clip = Clip(np.random.default_rng(1).normal(size=(4, 17, 3)), 10.0, "coco-17")
    frames = list(itertools.islice(ClipSource(clip, loop=True), 10))
    assert all(isinstance(f, FrameMessage) for f in frames)
    assert [f.seq for f in frames] == list(range(10))
    np.testing.assert_allclose([f.t for f in frames], np.arange(10) / 10.0)
    np.testing.assert_array_equal(frames[5].joints, clip.positions[1])


def test_clip_source_encoded_is_its_messages_encoded(msr_dir: Path) -> None:
    source = ClipSource(msr_clip(msr_dir), stream="msr", start_seq=3, start_t=1.5)
    messages = list(source)
    encoded = list(source.encoded())
    assert [data for _, data in encoded] == [encode(m) for m in messages]
    assert [t for t, _ in encoded] == [m.t if isinstance(m, FrameMessage) else None for m in messages]


def test_looping_and_generated_sources_encode_their_messages() -> None:
    clip = Clip(np.random.default_rng(1).normal(size=(4, 17, 3)), 10.0, "coco-17")
    looped = ClipSource(clip, loop=True)
    assert [d for _, d in itertools.islice(looped.encoded(), 10)] == [encode(m) for m in itertools.islice(looped, 10)]
    generated = GeneratedSource(stream="gen", speed=0)
    assert [d for _, d in itertools.islice(generated.encoded(), 30)] == \
        [encode(m) for m in itertools.islice(generated, 30)]


def test_a_playlist_plays_clips_at_their_own_rates_as_one_stream(msr_dir: Path) -> None:
    slow = msr_clip(msr_dir)
    fast = Clip(np.random.default_rng(2).normal(size=(6, 20, 3)), 60.0, "msr-action3d", source="fast")
    source = PlaylistSource([slow, fast, slow], stream="mix")
    items = list(source)
    frames, n = items[:-1], slow.n_frames
    assert items[-1] == EndOfStream("mix", 2 * n + 6) and all(isinstance(f, FrameMessage) for f in frames)
    assert [f.seq for f in frames] == list(range(2 * n + 6))
    assert [f.fps for f in frames] == [15.0] * n + [60.0] * 6 + [15.0] * n
    t = np.array([f.t for f in frames])
    np.testing.assert_allclose(t[:n + 7], np.r_[np.arange(n) / 15.0, n / 15.0 + np.arange(7) / 60.0])
    assert np.all(np.diff(t) > 0)
    assert sum(not f.valid.any() for f in frames) == 2 * 33  # lost tracking stays lost
    encoded = list(source.encoded())
    assert [data for _, data in encoded] == [encode(m) for m in items]
    assert [t for t, _ in encoded] == [m.t if isinstance(m, FrameMessage) else None for m in items]
    looped = PlaylistSource([fast, slow], loop=True)
    assert [f.seq for f in itertools.islice(looped, 2 * (n + 6))] == list(range(2 * (n + 6)))
    with pytest.raises(ValueError, match=r"several layouts \(coco-17, msr-action3d\)"):
        PlaylistSource([slow, Clip(np.zeros((2, 17, 3)), 10.0, "coco-17")])
    with pytest.raises(ValueError, match="clip empty has no frames"):
        PlaylistSource([slow, Clip(np.zeros((0, 20, 3)), 10.0, "msr-action3d", source="empty")])
    # A clip in millimetres, or faster than the protocol carries, would be sent frame by frame only for a server
    # to refuse every one; offline (an evaluation's replay) it plays.
    millimetres = Clip(np.full((3, 20, 3), 1500.0), 10.0, "msr-action3d", source="mm")
    with pytest.raises(ValueError, match=r"clip mm: coordinates reach 1500, .* \(not metres: millimetres\?\)"):
        check_streamable(millimetres)
    with pytest.raises(ValueError, match=r"clip fast: 2000 fps, above the protocol's 1000"):
        check_streamable(Clip(np.zeros((3, 20, 3)), 2000.0, "msr-action3d", source="fast"))
    assert len(list(ClipSource(millimetres))) == 4
    check_streamable(slow)


def test_clip_source_rejects_bad_speed() -> None:
    clip = Clip(np.zeros((2, 17, 3)), 10.0, "coco-17")
    with pytest.raises(ValueError, match="speed"):
        ClipSource(clip, speed=-1)


def test_generated_source_streams_generated_motion() -> None:
    pytest.importorskip("tabow.streamer.generated")
    items = list(itertools.islice(GeneratedSource(stream="gen", speed=0), 50))
    frames = [m for m in items if isinstance(m, FrameMessage)]
    assert frames and all(f.stream == "gen" for f in frames)
    assert [f.seq for f in frames] == list(range(len(frames)))


def test_zmq_source_decodes_and_counts_rejections() -> None:
    clip = Clip(np.random.default_rng(2).normal(size=(3, 20, 3)), 30.0, "kinect-v1")
    good = [encode_frame(f) for f in ClipSource(clip, stream="k") if isinstance(f, FrameMessage)]
    bad = [b"frame.k not msgpack \xc1", b"frame.k " + b"\x81\xa1v\x02", b"frame.k-without-space"]
    with ZmqFrameSource("tcp://127.0.0.1:*", bind=True, timeout_ms=300) as source:
        pub = zmq.Context.instance().socket(zmq.PUB)
        pub.setsockopt(zmq.LINGER, 0)
        try:
            pub.connect(source.endpoint)
            # The bound SUB hands its subscription over only while serviced: poll until it arrives.
            probe = encode_frame(FrameMessage("probe", 0, 0.0, "kinect-v1", np.zeros((20, 3)), 30.0))
            for _ in range(100):
                pub.send(probe)
                if source.receive(20) is not None:
                    break
            for data in [good[0], *bad, *good[1:]]:
                pub.send(data)
            received = [m for m in source if m.stream == "k"]
        finally:
            pub.close(linger=0)
    assert [m.seq for m in received] == [0, 1, 2]
    counters = source.counters
    assert counters["rejected"] == 3
    assert counters["rejected.not-msgpack"] == 1 and counters["rejected.version"] == 1
    assert counters["rejected.no-topic"] == 1
    assert counters["frames"] >= 4


def test_a_wait_filled_with_rejected_messages_still_ends_at_its_timeout() -> None:
    import threading
    import time

    with ZmqFrameSource("tcp://127.0.0.1:*", bind=True, timeout_ms=50) as source:
        stop = threading.Event()

        def flood() -> None:  # garbage faster than the wait: before, each reject restarted it
            with zmq.Context.instance().socket(zmq.PUB) as pub:
                pub.linger = 0
                pub.connect(source.endpoint)
                while not stop.is_set():
                    pub.send(b"frame.k not msgpack \xc1")
                    time.sleep(0.001)

        def wait() -> None:  # the source's one owner from here on
            for _ in range(200):  # until the flood arrives (a bound SUB hands its subscription over when serviced)
                source.receive(10)
                if source.counters["rejected"]:
                    break
            got.append(source.receive(300))

        got: list = []
        flooder, waiting = threading.Thread(target=flood), threading.Thread(target=wait)
        flooder.start()
        waiting.start()
        waiting.join(10.0)
        hung = waiting.is_alive()
        stop.set()  # a hung wait ends once the flood does
        flooder.join()
        waiting.join()
    assert not hung and got == [None] and source.counters["rejected"] > 10


def test_zmq_source_times_out_when_idle() -> None:
    with ZmqFrameSource("tcp://127.0.0.1:*", bind=True, timeout_ms=50) as source:
        assert list(source) == []
        assert source.receive(10) is None
