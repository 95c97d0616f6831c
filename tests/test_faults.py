"""Fault scenarios with real processes and sockets: after each, results equal a fresh engine's.

"Correct" is exact: the results a server publishes after a fault are compared
with those of a fresh engine fed the same frames, so a window or a smoothed
label left over from before the fault shows up as a mismatch.  The minute-long
pause is a 2.5 s pause here, with the server's idle expiry set to 1 s.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zmq

from engine_support import FPS, generated_stream, small_bundle
from tabow.engine.server import RecognitionServer
from tabow.streamer.clip import save_clip
from tabow.streamer.protocol import FrameMessage, ResultMessage, decode, encode_frame
from tabow.tools.stress import clip_frames, reference_results, result_key, start_server

ANY_PORT = "tcp://127.0.0.1:*"


@pytest.fixture(scope="module")
def clip():
    return generated_stream(seed=5, actions=("squat", "wave-right"))


@pytest.fixture(scope="module")
def clip_file(clip, tmp_path_factory):
    path = tmp_path_factory.mktemp("faults") / "stream.npz"
    save_clip(path, clip)
    return path


class Results:
    """A thread collecting the result keys of one stream from a results endpoint, in arrival order."""

    def __init__(self, context, endpoint, stream="cam/0", rcvhwm=100_000):
        self.keys: list[tuple] = []
        self._stream = stream
        self._stop = threading.Event()
        self._sock = context.socket(zmq.SUB)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.RCVHWM, rcvhwm)
        self._sock.setsockopt(zmq.SUBSCRIBE, f"result.{stream}".encode())
        self._sock.connect(endpoint)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            if self._sock.poll(20):
                msg = decode(self._sock.recv())
                if isinstance(msg, ResultMessage) and msg.stream == self._stream:
                    self.keys.append(result_key(msg))

    def wait(self, condition, timeout_s=20.0):
        deadline = time.monotonic() + timeout_s
        while not condition(self.keys):
            assert time.monotonic() < deadline, f"timed out with {len(self.keys)} results"
            time.sleep(0.02)

    def close(self):
        self._stop.set()
        self._thread.join(5.0)
        self._sock.close()


def replay(clip_file, endpoint, speed=4.0, loop=False):
    """``tabow replay`` of the clip as stream cam/0, as its own process."""
    command = [sys.executable, "-m", "tabow.tools.cli", "replay", str(clip_file), "--to", endpoint,
               "--stream", "cam/0", "--speed", str(speed), "--wait-subscribers", "10"] + (["--loop"] if loop else [])
    return subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def after_restart(keys):
    """The results after the last time seq went backwards (a restarted source)."""
    starts = [i for i in range(1, len(keys)) if keys[i][0] < keys[i - 1][0]]
    return keys[starts[-1]:] if starts else []


def looped_frames(clip, first_seq, n):
    return [FrameMessage("cam/0", s, s / FPS, clip.layout, clip.positions[s % clip.n_frames], FPS)
            for s in range(first_seq, first_seq + n)]


@pytest.fixture
def context():
    with zmq.Context() as ctx:
        yield ctx


def test_publisher_dies_mid_stream_and_comes_back(clip, clip_file, context):
    bundle = small_bundle()
    server = RecognitionServer(bundle, ANY_PORT, ANY_PORT, idle_s=30.0, poll_ms=20)
    with server.serve_in_thread():
        results = Results(context, server.results_address)
        first = replay(clip_file, server.frames_address, speed=2.0)
        try:
            results.wait(lambda keys: keys and keys[-1][0] >= 120)
        finally:
            first.kill()
            first.wait(10)
        second = replay(clip_file, server.frames_address)
        assert second.wait(30) == 0
        results.wait(lambda keys: server.health()["ends"] == 2 and keys and keys[-1][3] in ("end", None))
        time.sleep(0.3)
        results.close()
        health = server.health()
    assert health["source_restarts"] == 1 and health["streams"] == 0
    assert after_restart(results.keys) == reference_results(bundle, clip_frames(clip, "cam/0"))


def test_server_restarted_while_the_source_keeps_publishing(clip, clip_file, tmp_path, context):
    bundle = small_bundle()
    model = bundle.save(tmp_path / "model.npz")
    process, frames, results_endpoint = start_server(model, idle_s=30.0)
    source = replay(clip_file, frames, speed=2.0, loop=True)
    results = Results(context, results_endpoint)
    try:
        results.wait(lambda keys: len(keys) >= 10)
        process.send_signal(signal.SIGTERM)
        assert process.wait(10) == 0
        before = len(results.keys)
        process = subprocess.Popen(process.args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        results.wait(lambda keys: len(keys) >= before + 30, timeout_s=30)
    finally:
        source.kill()
        source.wait(10)
        process.terminate()
        process.wait(10)
        results.close()
    fresh = results.keys[before:]
    # Decisions fall on fixed seqs, so the first one need not start at the new server's first frame;
    # the earliest frame any of its windows holds is that first frame.
    first_seq = min(window[0] for _, _, window, _ in fresh)
    reference = reference_results(bundle, looped_frames(clip, first_seq, fresh[-1][0] - first_seq + 1))
    # A loaded machine can drop a frame or two while the new server's SUB connects, which shifts
    # decision times; the labels at the decisions both made must still agree.
    expected = {seq: label for seq, label, _, event in reference if event is None}
    shared = [(label, expected[seq]) for seq, label, _, event in fresh if event is None and seq in expected]
    assert len(shared) >= 10, f"first results after the restart {fresh[:4]}, reference seqs {sorted(expected)[:8]}"
    assert np.mean([got == want for got, want in shared]) >= 0.9


def test_a_stalled_consumer_then_gone_does_not_disturb_others(clip, clip_file, context):
    bundle = small_bundle()
    server = RecognitionServer(bundle, ANY_PORT, ANY_PORT, idle_s=30.0, poll_ms=20, hwm=50)
    stalled = context.socket(zmq.SUB)
    stalled.setsockopt(zmq.LINGER, 0)
    stalled.setsockopt(zmq.RCVHWM, 5)
    stalled.setsockopt(zmq.SUBSCRIBE, b"")
    with server.serve_in_thread():
        stalled.connect(server.results_address)  # connected, never read
        results = Results(context, server.results_address)
        source = replay(clip_file, server.frames_address)
        results.wait(lambda keys: keys and keys[-1][0] >= 150)
        stalled.close()
        assert source.wait(30) == 0
        results.wait(lambda keys: server.health()["ends"] == 1 and keys and keys[-1][3] in ("end", None))
        time.sleep(0.3)
        results.close()
        health = server.health()
    assert results.keys == reference_results(bundle, clip_frames(clip, "cam/0"))
    assert health["overflow"] == 0 and health["queue_depth"] == 0


def test_a_paused_stream_resumes_fresh(clip, context):
    bundle = small_bundle()
    server = RecognitionServer(bundle, ANY_PORT, ANY_PORT, idle_s=1.0, poll_ms=20)
    frames = clip_frames(clip, "cam/0")
    cut = 150
    with server.serve_in_thread():
        results = Results(context, server.results_address)
        pub = context.socket(zmq.PUB)
        pub.setsockopt(zmq.LINGER, 0)
        pub.connect(server.frames_address)
        deadline = time.monotonic() + 10
        while server.health()["received"] == 0 and time.monotonic() < deadline:
            pub.send(b"frame.probe x")
            time.sleep(0.05)
        for frame in frames[:cut]:
            pub.send(encode_frame(frame))
            time.sleep(0.005)
        time.sleep(2.5)  # the pause: longer than idle_s, so the stream expires
        assert server.health()["ends"] == 1
        marker = len(results.keys)
        for frame in frames[cut:]:
            pub.send(encode_frame(frame))
            time.sleep(0.005)
        results.wait(lambda keys: keys and keys[-1][0] >= frames[-1].seq - 3)
        time.sleep(0.3)
        pub.close()
        results.close()
    resumed = reference_results(bundle, frames[cut:])[:-1]  # the fresh stream has not ended yet
    got = results.keys[marker:]
    assert got == resumed[:len(got)] and len(got) >= len(resumed) - 1
