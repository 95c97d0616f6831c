"""Server limits: message size, stream count and window memory are bounded, counted, and never fatal."""

from __future__ import annotations

import time
from dataclasses import replace

import msgpack
import pytest
import zmq

from engine_support import FPS, generated_stream, small_bundle
from tabow.engine.limits import ServerLimits, window_bytes
from tabow.engine.server import RecognitionServer
from tabow.engine.window import SlidingTABoW
from tabow.streamer.protocol import FrameMessage, encode_frame
from tabow.tools.stress import HealthWatch, start_server, wait_for_server, wait_until
from test_server import publisher, read_until, subscriber, wait_connected

ANY_PORT = "tcp://127.0.0.1:*"


@pytest.fixture
def context():
    with zmq.Context() as ctx:
        yield ctx


def frame(stream, k, fps=FPS, positions=None):
    positions = generated_stream().positions[k] if positions is None else positions
    return encode_frame(FrameMessage(stream, k, k / fps, "kinect-v1", positions, fps))


def padded(stream, k, size):
    """A valid frame carrying an extra field, so it is ``size`` bytes or more."""
    topic, _, body = frame(stream, k).partition(b" ")
    payload = msgpack.unpackb(body, raw=False)
    payload["pad"] = b"\0" * size
    return topic + b" " + msgpack.packb(payload, use_bin_type=True)


@pytest.mark.parametrize("n_words, seconds, fps", [(16, (1.0, 2.0), 30.0), (500, (1.0, 2.0, 3.0), 30.0),
                                                    (64, (0.5, 1.0), 120.0)])
def test_window_memory_is_what_the_windows_hold(n_words, seconds, fps):
    lengths = [round(s * fps) for s in seconds]
    held = sum(SlidingTABoW(n_words, n).nbytes for n in lengths)
    assert window_bytes(n_words, seconds, fps) == held + 2 * 16 * max(lengths)


def test_window_memory_grows_with_words_and_rate():
    base = window_bytes(16, (1.0, 2.0), 30.0)
    assert window_bytes(16, (1.0, 2.0), 1000.0) > base
    assert window_bytes(64, (1.0, 2.0), 30.0) > base


def test_a_model_no_stream_could_be_served_with_is_refused_and_one_its_own_rate_would_be_warned_of(caplog):
    bundle = small_bundle()
    lengths = bundle.window_lengths_s
    least = window_bytes(bundle.n_words, lengths, 1.0)
    expected = f"windows \\({len(lengths)} of {bundle.n_words} words\\) .* every frame would be refused"
    with pytest.raises(ValueError, match=expected):
        RecognitionServer(bundle, ANY_PORT, ANY_PORT, limits=ServerLimits(max_window_bytes=least - 1))
    at_rate = window_bytes(bundle.n_words, lengths, bundle.fps)
    RecognitionServer(bundle, ANY_PORT, ANY_PORT, limits=ServerLimits(max_window_bytes=at_rate - 1))
    assert f"streams at the model's {bundle.fps:g} fps need" in caplog.text
    caplog.clear()
    RecognitionServer(bundle, ANY_PORT, ANY_PORT, limits=ServerLimits(max_window_bytes=at_rate))
    assert "fps need" not in caplog.text


def test_an_ensembles_members_windows_count_against_the_limit():
    bundle = small_bundle()
    one = window_bytes(bundle.n_words, bundle.window_lengths_s, 1.0)
    RecognitionServer(bundle, ANY_PORT, ANY_PORT, limits=ServerLimits(max_window_bytes=one))
    n, w = len(bundle.window_lengths_s), bundle.n_words
    with pytest.raises(ValueError, match=f"windows \\({n} of {w} words \\+ {n} of {w} words\\)"):
        RecognitionServer(bundle, ANY_PORT, ANY_PORT, limits=ServerLimits(max_window_bytes=one), members=[bundle])


def test_a_member_with_longer_windows_of_its_own_counts_them():
    bundle = small_bundle()
    longer = replace(bundle, window_lengths_s=tuple(3 * s for s in bundle.window_lengths_s))
    both = window_bytes(bundle.n_words, bundle.window_lengths_s, 1.0) \
        + window_bytes(bundle.n_words, longer.window_lengths_s, 1.0)
    RecognitionServer(bundle, ANY_PORT, ANY_PORT, limits=ServerLimits(max_window_bytes=both), members=[longer])
    with pytest.raises(ValueError, match="every frame would be refused"):
        RecognitionServer(bundle, ANY_PORT, ANY_PORT, limits=ServerLimits(max_window_bytes=both - 1), members=[longer])


def test_tabow_serve_takes_the_window_memory_limit(tmp_path, capsys):
    from tabow.tools.cli import main

    model = small_bundle().save(tmp_path / "model.npz")
    assert main(["serve", "--model", str(model), "--frames", ANY_PORT, "--results", ANY_PORT,
                 "--max-window-mib", "0.001"]) == 2
    assert "over the limit of 0.001 MiB: every frame would be refused" in capsys.readouterr().err


def test_limits_must_be_positive():
    with pytest.raises(ValueError, match="max_streams"):
        ServerLimits(max_streams=0)


def test_exceeding_each_limit_is_counted_and_a_valid_stream_still_recognised(context):
    bundle = small_bundle()
    lengths = bundle.window_lengths_s
    limits = ServerLimits(max_message_bytes=1000, max_streams=2,
                          max_window_bytes=window_bytes(bundle.n_words, lengths, 120.0))
    server = RecognitionServer(bundle, ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20, limits=limits)
    clip = generated_stream()
    with server.serve_in_thread():
        results = subscriber(context, server.results_address)
        pub = publisher(context, server.frames_address)
        wait_connected(pub, results, server)
        for k in range(240):
            pub.send(frame("cam/0", k))
            if k % 40 == 0:
                pub.send(padded("cam/0", k, 2000))  # too large for the decoder
                pub.send(frame("cam/1", k))  # the second stream is allowed
                pub.send(frame(f"extra/{k}", 0))  # a third is not
                pub.send(frame("fast", k, fps=500.0, positions=clip.positions[k]))  # windows too large
            time.sleep(0.002)

        def done(messages):
            return any(t == "health" and p["counters"]["accepted"] >= 246 for t, p in messages)

        messages = read_until(results, done)
        # A message beyond the socket cap makes ZeroMQ drop that peer; the server carries on.
        pub.send(padded("cam/0", 0, limits.socket_max_bytes + 1))
        late = publisher(context, server.frames_address)
        wait_connected(late, results, server)
        health = server.health()
    reasons = health["invalid_reasons"]
    assert reasons["too-large"] == 6 and reasons["stream-limit"] == 6 and reasons["window-memory"] == 6
    assert health["streams"] == 2
    labels = {p["label"] for t, p in messages if t == "result.cam/0"}
    assert {"squat", "wave-right"} & labels
    assert not any(t.startswith("result.extra") or t == "result.fast" for t, _ in messages)


def test_serve_takes_its_stream_limit_from_the_command_line(context, tmp_path):
    model = small_bundle().save(tmp_path / "model.npz")
    process, frames, results = start_server(model, max_streams=1)
    watch = HealthWatch(context, results)
    pub = context.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.connect(frames)

    def refused():
        return watch.latest.get("invalid_reasons", {}).get("stream-limit", 0)

    try:
        wait_for_server(pub, watch, process)
        for k in range(50):
            pub.send(frame("cam/0", k))
            pub.send(frame("cam/1", k))
            time.sleep(0.005)
        wait_until(lambda: refused() >= 50, 10.0)
        health = watch.latest
    finally:
        watch.close()
        pub.close()
        process.terminate()
        process.wait(10)
    assert health["streams"] == 1 and refused() == 50
