"""The recognition server over real ZeroMQ sockets on loopback."""

from __future__ import annotations

import gc
import os
import threading
import time
from dataclasses import replace

import msgpack
import numpy as np
import pytest
import zmq

from engine_support import FPS, generated_stream, small_bundle
from tabow.engine.limits import ServerLimits
from tabow.engine.server import RecognitionServer
from tabow.models.bundle import ModelBundle
from tabow.models.retrieval import Library
from tabow.streamer.protocol import EndOfStream, FrameMessage, decode, encode_eos, encode_frame

ANY_PORT = "tcp://127.0.0.1:*"


@pytest.fixture(scope="module")
def bundle():
    return small_bundle()


@pytest.fixture
def server(bundle):
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20)
    with srv.serve_in_thread():
        yield srv


@pytest.fixture
def context():
    with zmq.Context() as ctx:
        yield ctx


def subscriber(context, address, topics=(b"result.", b"health")):
    sock = context.socket(zmq.SUB)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVTIMEO, 100)
    for topic in topics:
        sock.setsockopt(zmq.SUBSCRIBE, topic)
    sock.connect(address)
    return sock


def publisher(context, address):
    sock = context.socket(zmq.PUB)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.SNDHWM, 100000)
    sock.connect(address)
    return sock


def read_until(sock, done, timeout_s=15.0):
    """Plain pyzmq + msgpack reader: (topic, payload) pairs until ``done(messages)`` or timeout."""
    messages = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not done(messages):
        try:
            raw = sock.recv()
        except zmq.Again:
            continue
        topic, _, body = raw.partition(b" ")
        messages.append((topic.decode("ascii"), msgpack.unpackb(body, raw=False)))
    return messages


def wait_connected(pub, results, server):
    """Beat the slow joiner: publish garbage until the server's health shows it arrived."""
    def seen(messages):
        return any(t == "health" and p["counters"]["received"] > 0 for t, p in messages)

    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        pub.send(b"frame.probe not-msgpack")
        if seen(read_until(results, seen, timeout_s=0.3)):
            return
    raise AssertionError("server never received the probe")


def send_generated(context, srv, results, n_frames):
    """Publish the first ``n_frames`` of the generated stream as ``cam/0``, once ``results`` hears ``srv``;
    returns the publisher."""
    pub = publisher(context, srv.frames_address)
    wait_connected(pub, results, srv)
    positions = generated_stream().positions
    for k in range(n_frames):
        pub.send(encode_frame(FrameMessage("cam/0", k, k / FPS, "kinect-v1", positions[k], FPS)))
        time.sleep(0.002)
    return pub


def test_garbage_is_counted_while_a_valid_stream_is_recognised(server, context):
    results = subscriber(context, server.results_address)
    pub = publisher(context, server.frames_address)
    wait_connected(pub, results, server)
    garbage = [
        b"frame.x \x91\x01",  # msgpack array, not a map
        b"frame.no-space-so-no-topic",
        b"frame.x " + msgpack.packb({"v": 2, "stream": "x", "seq": 0}),
        b"frame.x " + msgpack.packb({"v": 1, "stream": "y", "seq": 0, "eos": True}),
        b"frame.x " + msgpack.packb({"v": 1, "stream": "x", "seq": 0, "t": 0.0, "layout": "kinect-v1",
                                     "joints": b"\x00" * 12, "fps": 30.0}),
    ]
    clip = generated_stream()
    for k, positions in enumerate(clip.positions[:240]):
        pub.send(encode_frame(FrameMessage("cam/0", k, k / FPS, "kinect-v1", positions, FPS)))
        if k % 40 == 0:
            for message in garbage:
                pub.send(message)
        time.sleep(0.002)
    pub.send(encode_eos(EndOfStream("cam/0", 240)))

    def finished(messages):
        return any(t == "health" and p["counters"]["ends"] == 1 for t, p in messages)

    messages = read_until(results, finished)
    outcomes = [p for t, p in messages if t == "result.cam/0"]
    health = [p["counters"] for t, p in messages if t == "health"][-1]
    assert len(outcomes) > 50
    labels = {p["label"] for p in outcomes}
    assert {"squat", "wave-right"} & labels
    first = outcomes[0]
    assert set(first) >= {"v", "stream", "seq", "t", "label", "confidence", "scores", "window", "neighbors",
                          "latency_ms", "event"}
    assert first["window"][1] == first["seq"] and first["latency_ms"] >= 0
    assert all(n.keys() == {"clip", "label", "chi2"} for p in outcomes for n in p["neighbors"])
    assert health["frames"] == 240 and health["decisions"] >= len({p["seq"] for p in outcomes}) - 1
    reasons = health["invalid_reasons"]
    assert reasons["no-topic"] == 6 and reasons["version"] == 6 and reasons["topic-mismatch"] == 6
    assert reasons["shape"] == 6 and reasons["type"] == 6
    assert health["invalid"] >= 30 and health["dropped"] == 0
    for key in ("frames", "invalid", "dropped", "decisions", "streams", "queue_depth"):
        assert key in health


def test_two_streams_are_recognised_independently_and_gaps_counted(server, context):
    results = subscriber(context, server.results_address)
    pub = publisher(context, server.frames_address)
    wait_connected(pub, results, server)
    clip = generated_stream()
    for k, positions in enumerate(clip.positions[:150]):
        pub.send(encode_frame(FrameMessage("cam/0", k, k / FPS, "kinect-v1", positions, FPS)))
        if k % 10 != 7:  # cam/1 loses every tenth frame on the way
            pub.send(encode_frame(FrameMessage("cam/1", k, k / FPS, "kinect-v1", positions, FPS)))
        time.sleep(0.002)

    def both(messages):
        return any(t == "health" and p["counters"]["frames"] == 285 for t, p in messages)

    messages = read_until(results, both)
    streams = {p["stream"] for t, p in messages if t.startswith("result.")}
    health = [p["counters"] for t, p in messages if t == "health"][-1]
    assert streams == {"cam/0", "cam/1"}
    assert health["streams"] == 2 and health["dropped"] == 15


def test_a_multipart_frame_is_refused_saying_to_send_one_zeromq_frame(server, context, caplog):
    """The tutorial style, topic and payload as two frames of one message: each part is refused, and the log
    says what to do."""
    caplog.set_level("WARNING", logger="tabow.engine.server")
    results = subscriber(context, server.results_address)
    pub = publisher(context, server.frames_address)
    wait_connected(pub, results, server)
    frame = encode_frame(FrameMessage("cam/0", 0, 0.0, "kinect-v1", generated_stream().positions[0], FPS))
    topic, _, body = frame.partition(b" ")
    pub.send_multipart([topic, body])

    def counted(messages):  # beside the probes, not-msgpack
        return any(t == "health" and sum(n for reason, n in p["counters"]["invalid_reasons"].items()
                                         if reason != "not-msgpack") >= 2 for t, p in messages)

    health = [p["counters"] for t, p in read_until(results, counted) if t == "health"][-1]
    assert health["invalid_reasons"]["no-topic"] == 2 and "topic" not in health["invalid_reasons"]
    told = [r.getMessage() for r in caplog.records if "rejected message: no-topic" in r.getMessage()]
    assert told and all("as one ZeroMQ frame, not as a multipart message" in m for m in told)


def test_a_stream_in_millimetres_is_refused_naming_the_stream_and_the_unit(server, context, caplog):
    """A bridge that forgot to divide by 1000: the log names the stream whose frames are refused, and why."""
    caplog.set_level("WARNING", logger="tabow.engine.server")
    results = subscriber(context, server.results_address)
    pub = publisher(context, server.frames_address)
    wait_connected(pub, results, server)
    joints = (generated_stream().positions[0] * 1000).astype("<f4").tobytes()
    pub.send(b"frame.cam/mm " + msgpack.packb({"v": 1, "stream": "cam/mm", "seq": 0, "t": 0.0, "layout": "kinect-v1",
                                                "joints": joints, "fps": FPS}))

    def counted(messages):
        return any(t == "health" and p["counters"]["invalid_reasons"].get("absurd-value") for t, p in messages)

    assert read_until(results, counted)
    told = [r.getMessage() for r in caplog.records if "rejected message: absurd-value" in r.getMessage()]
    assert told and "stream 'cam/mm': 'joints' has a coordinate beyond 100.0 m" in told[0]
    assert "millimetres? the protocol's joints are metres" in told[0]


def test_a_late_frame_is_counted_out_of_order_and_a_source_starting_over_ends_the_stream(server, context, caplog):
    caplog.set_level("INFO", logger="tabow.engine.server")
    results = subscriber(context, server.results_address)
    pub = publisher(context, server.frames_address)
    wait_connected(pub, results, server)
    clip = generated_stream()
    # seq 0-150, 149 again late, 151-200; then the source starts over at 0.
    order = [*range(151), 149, *range(151, 201), *range(0, 40)]
    for k in order:
        pub.send(encode_frame(FrameMessage("cam/0", k, k / FPS, "kinect-v1", clip.positions[k], FPS)))
        time.sleep(0.002)

    def all_in(messages):
        return any(t == "health" and p["counters"]["frames"] == len(order) for t, p in messages)

    messages = read_until(results, all_in)
    health = [p["counters"] for t, p in messages if t == "health"][-1]
    assert health["out_of_order"] == 1 and health["source_restarts"] == 1 and health["dropped"] == 0
    # The segment open when the source started over ends where its frames did, saying so.
    assert [p["ended"] for t, p in messages if t == "result.cam/0" and p["seq"] == 201] == ["restart"]
    # At -v the log follows the stream: its first frame, and its first again after the source started over.
    firsts = [r.getMessage() for r in caplog.records if "cam/0: first frame" in r.getMessage()]
    assert firsts == ["stream cam/0: first frame, seq 0, layout kinect-v1 at 30 fps"] * 2


def test_two_sources_under_one_stream_name_are_told_apart_and_the_first_followed(server, context, caplog):
    results = subscriber(context, server.results_address)
    pub = publisher(context, server.frames_address)
    wait_connected(pub, results, server)
    clip = generated_stream()
    # A second camera started under the same name, its frames numbered from 5000, on another clock.
    for k in range(150):
        pub.send(encode_frame(FrameMessage("cam/0", 100 + k, k / FPS, "kinect-v1", clip.positions[k], FPS)))
        if k >= 30:
            pub.send(encode_frame(FrameMessage("cam/0", 5000 + k, 900 + k / FPS, "kinect-v1", clip.positions[k],
                                               FPS)))
        time.sleep(0.002)
    pub.send(encode_eos(EndOfStream("cam/0", 5150)))  # the second stops, and its end is not the first's
    for k in range(150, 200):
        pub.send(encode_frame(FrameMessage("cam/0", 100 + k, k / FPS, "kinect-v1", clip.positions[k], FPS)))
        time.sleep(0.002)

    def all_in(messages):
        return any(t == "health" and p["counters"]["frames"] + p["counters"]["shared_name_frames"] == 320
                   for t, p in messages)

    messages = read_until(results, all_in)
    health = [p["counters"] for t, p in messages if t == "health"][-1]
    # The stream goes back and forth between the two lines a few times, then follows the first: the second's
    # other frames and its end of stream are dropped. Each flip between the two had restarted the stream and
    # counted 4,900 frames dropped.
    assert health["shared_name_frames"] >= 115 and health["shared_name_ends"] == 1
    assert health["source_restarts"] <= 3 and health["dropped"] <= 3 * 4900
    results_of_first = [p for t, p in messages if t == "result.cam/0" and p.get("event") != "end"]
    assert len(results_of_first) > 20 and all(p["seq"] < 5000 for p in results_of_first)
    assert "stream cam/0: frames of two sources under one name" in caplog.text


def generated_sender(server, context):
    """A subscriber to ``server``'s results, and what sends it the generated stream's frames of the given seqs as
    stream cam/0, connected."""
    results = subscriber(context, server.results_address)
    pub = publisher(context, server.frames_address)
    wait_connected(pub, results, server)
    positions = generated_stream().positions

    def send(seqs):
        for k in seqs:
            pub.send(encode_frame(FrameMessage("cam/0", k, k / FPS, "kinect-v1", positions[k], FPS)))
            time.sleep(0.002)

    return results, send


def test_a_reload_ends_every_stream_and_serves_the_new_model_on_the_same_sockets(server, context):
    results, send = generated_sender(server, context)
    send(range(150))
    read_until(results, lambda m: any(t == "health" and p["counters"]["frames"] == 150 for t, p in m))
    held = server.engine.streams["cam/0"].label
    other = small_bundle(body_components=8, velocity_span_s=0.2)
    server.reload(other)
    ended = read_until(results, lambda m: any(t == "health" and p["counters"]["reloads"] == 1 for t, p in m))
    send(range(150, 300))
    later = read_until(results, lambda m: any(t == "health" and p["counters"]["frames"] == 300 for t, p in m))
    assert server.engine.bundle is other and server.engine.streams["cam/0"].bundle is other
    assert held is not None and [(p["event"], p["label"], p["ended"]) for t, p in ended if t.startswith("result.")] \
        == [("end", held, "reload")]
    assert any(t.startswith("result.") and p["seq"] >= 150 for t, p in later)
    # A model the engine cannot take is refused, counted, and the one serving stays.
    server.reload(small_bundle(), window_lengths_s=(-1.0,))
    refused = read_until(results, lambda m: any(t == "health" and p["counters"]["reloads_refused"] == 1
                                                for t, p in m))
    health = [p["counters"] for t, p in refused if t == "health"][-1]
    assert health["reloads"] == 1 and health["frames"] == 300
    assert server.engine.bundle is other and not server.errors


def test_a_reload_whose_model_cannot_decide_is_refused_and_the_running_model_decides_on(server, context, caplog):
    # 10^12 FISTA steps pass every check of the options; before a trial decision, the reload took them and
    # every later frame failed (the momentum table cannot be allocated), the good model gone.
    results, send = generated_sender(server, context)
    running = server.engine.bundle
    send(range(100))
    read_until(results, lambda m: any(t == "health" and p["counters"]["frames"] == 100 for t, p in m))
    server.reload(small_bundle(body_components=8, velocity_span_s=0.2), code_iter=10**12)
    read_until(results, lambda m: any(t == "health" and p["counters"]["reloads_refused"] == 1 for t, p in m))
    send(range(100, 200))
    later = read_until(results, lambda m: any(t == "health" and p["counters"]["frames"] == 200 for t, p in m))
    health = [p["counters"] for t, p in later if t == "health"][-1]
    assert health["reloads"] == 0 and health["reloads_refused"] == 1
    assert "internal-error" not in health["invalid_reasons"]
    assert server.engine.bundle is running and "code_iter" not in server.engine.options
    assert any(t == "result.cam/0" and p["seq"] >= 100 for t, p in later)
    assert "reload refused, the running model stays: MemoryError" in caplog.text and not server.errors


def test_a_reload_at_the_stream_limit_keeps_the_slots_of_the_streams_it_ended(bundle, context):
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20,
                            limits=ServerLimits(max_streams=2))
    positions = generated_stream().positions
    with srv.serve_in_thread():
        results = subscriber(context, srv.results_address)
        pub = publisher(context, srv.frames_address)
        wait_connected(pub, results, srv)

        def send(streams, seqs):
            for k in seqs:
                for name in streams:
                    pub.send(encode_frame(FrameMessage(name, k, k / FPS, "kinect-v1", positions[k], FPS)))
                time.sleep(0.002)

        def refused(n):
            health = read_until(results, lambda m: any(
                t == "health" and p["counters"]["invalid_reasons"].get("stream-limit") == n for t, p in m))
            return [p["counters"] for t, p in health if t == "health"][-1]["invalid_reasons"]["stream-limit"]

        send(["cam/0", "cam/1", "oak/9"], range(30))
        assert refused(30) == 30  # oak/9 came when both slots were taken
        assert sorted(srv.engine.streams) == ["cam/0", "cam/1"]
        srv.reload(bundle)
        read_until(results, lambda m: any(t == "health" and p["counters"]["reloads"] == 1 for t, p in m))
        # After the reload the refused stream's frames come first: the slots stay the followed streams'.
        send(["oak/9"], range(30, 40))
        send(["cam/0", "cam/1", "oak/9"], range(40, 60))
        assert refused(30 + 10 + 20) == 60
        assert sorted(srv.engine.streams) == ["cam/0", "cam/1"]


def test_a_stopping_server_ends_every_open_segment_and_says_its_last_counts(bundle, context):
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20)
    with srv.serve_in_thread():
        results = subscriber(context, srv.results_address)
        pub = send_generated(context, srv, results, 150)  # open until read: closing drops queued frames
        read_until(results, lambda m: any(t == "health" and p["counters"]["frames"] == 150 for t, p in m))
        held = srv.engine.streams["cam/0"].label
        latency = srv.health()["latency_ms_mean"]
        pub.close()
    last = read_until(results, lambda m: any(t == "health" for t, _ in m), timeout_s=2.0)
    assert held is not None
    ends = [(p["event"], p["label"], p["seq"], p["ended"]) for t, p in last if t == "result.cam/0"]
    assert ends == [("end", held, 150, "stop")]
    health = [p["counters"] for t, p in last if t == "health"][-1]
    assert health["streams"] == 0 and health["ends"] == 1 and health["uptime_s"] > 0
    # The ends answer no frame: they leave the latency of the deciding frames as it was.
    assert health["latency_ms_mean"] == latency


def test_reloads_leave_no_frozen_garbage_behind(bundle, tmp_path):
    # The server freezes what it holds so that collections never walk it; the model a reload replaces
    # must not stay frozen with it, or a server reloaded now and then grows for ever.
    path = bundle.save(tmp_path / "model.npz")
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, health_interval_s=0.05, poll_ms=20, freeze_gc=True)
    with srv.serve_in_thread():
        frozen = []
        for k in range(1, 6):
            srv.reload(ModelBundle.load(path))
            deadline = time.monotonic() + 10.0
            while srv.health()["reloads"] < k and time.monotonic() < deadline:
                time.sleep(0.01)
            frozen.append(gc.get_freeze_count())
    assert srv.health()["reloads"] == 5 and not srv.errors
    # Each reload of this model leaves about 150 objects in cycles (measured before the fix).
    assert frozen[-1] - frozen[1] < 100, frozen


@pytest.mark.parametrize("option, value, says", [("queue_size", 0, "queue_size must be >= 1 frame"),
                                                 ("health_interval_s", 0.0, "health_interval_s must be finite"),
                                                 ("poll_ms", -5, "poll_ms must be >= 1 ms"),
                                                 ("hwm", -1, "hwm must be >= 0"), ("linger_ms", -5, "linger_ms")])
def test_a_server_refuses_options_it_could_not_run_with_by_name(bundle, option, value, says):
    # queue_size 0 dropped every frame, health_interval_s 0 spun a core on health messages.
    with pytest.raises(ValueError, match=says):
        RecognitionServer(bundle, ANY_PORT, ANY_PORT, **{option: value})


def test_only_a_server_asked_to_freezes_the_processs_objects(bundle):
    gc.unfreeze()
    RecognitionServer(bundle, ANY_PORT, ANY_PORT)
    # A program embedding the server keeps its own cycles collectable.
    assert gc.get_freeze_count() == 0
    RecognitionServer(bundle, ANY_PORT, ANY_PORT, freeze_gc=True)
    assert gc.get_freeze_count() > 0
    gc.unfreeze()


def test_a_stop_asked_for_before_the_loop_runs_is_kept(bundle):
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, poll_ms=20)
    srv.stop()
    thread = threading.Thread(target=srv.run)
    thread.start()
    thread.join(5.0)
    assert not thread.is_alive()
    assert not srv.wait_bound(0.0)  # a run that ended holds no sockets


def test_a_server_run_again_binds_afresh_and_its_uptime_carries_on(bundle):
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, poll_ms=20)
    with srv.serve_in_thread():
        first = srv.frames_address
        time.sleep(0.05)
    up = srv.health()["uptime_s"]
    assert not srv.wait_bound(0.0)
    with srv.serve_in_thread():
        assert srv.wait_bound(0.0) and srv.frames_address is not None
        # The counters carry on over the runs, so uptime does not fall (a fall says every counter restarted).
        assert srv.health()["uptime_s"] > up
    assert first is not None


def test_server_stops_cleanly_and_frees_its_ports(bundle):
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, poll_ms=20)
    thread = threading.Thread(target=srv.run)
    thread.start()
    assert srv.wait_bound(5.0)
    address = srv.frames_address
    srv.stop()
    thread.join(5.0)
    assert not thread.is_alive()
    # The same port binds again at once: nothing was left lingering.
    again = RecognitionServer(bundle, address, ANY_PORT, poll_ms=20)
    with again.serve_in_thread():
        assert again.frames_address == address


def test_a_taken_port_is_reported_not_hung(bundle, context):
    taken = context.socket(zmq.PUB)
    taken.setsockopt(zmq.LINGER, 0)
    taken.bind(ANY_PORT)
    address = taken.getsockopt_string(zmq.LAST_ENDPOINT)
    srv = RecognitionServer(bundle, address, ANY_PORT, poll_ms=20)
    with pytest.raises(RuntimeError, match="did not start"):
        with srv.serve_in_thread(timeout_s=5.0):
            pass
    taken.close()
    # On a free port the same server starts, the failed start's stop not ending the new run at once (a free
    # port of its own: the closed socket's port is released by its context's I/O thread, some time later).
    srv.frames_endpoint = ANY_PORT
    thread = threading.Thread(target=srv.run)
    thread.start()
    try:
        time.sleep(0.2)  # the failed start's error counts for wait_bound until the new run has begun
        assert srv.wait_bound(5.0)
        time.sleep(0.1)
        assert thread.is_alive()
    finally:
        srv.stop()
        thread.join(5.0)


def test_an_ipc_endpoint_another_server_holds_is_refused_and_a_left_socket_file_is_taken(bundle, context):
    import socket
    import tempfile
    from pathlib import Path

    # A folder of a short path: a unix socket's path is limited to about 107 bytes.
    with tempfile.TemporaryDirectory(prefix="tabow-ipc-") as folder:
        frames, results = (f"ipc://{folder}/{name}" for name in ("frames", "results"))
        first = RecognitionServer(bundle, frames, results, health_interval_s=0.2, poll_ms=20)
        with first.serve_in_thread():
            second = RecognitionServer(bundle, frames, f"ipc://{folder}/other", poll_ms=20)
            with pytest.raises(RuntimeError, match=f"Address already in use .*another process is bound to {folder}"):
                with second.serve_in_thread(timeout_s=5.0):
                    pass
            # The first server still has its endpoint: ZeroMQ had removed its socket file for the second.
            sub = subscriber(context, results)
            pub = publisher(context, frames)
            wait_connected(pub, sub, first)
            pub.close()
            sub.close()
        left = Path(folder) / "left"  # a socket file its process left behind: no one is bound to it
        with socket.socket(socket.AF_UNIX) as gone:
            gone.bind(str(left))
        note = Path(folder) / "note"  # not a socket: ZeroMQ's bind would have removed it
        note.write_text("keep me")
        with pytest.raises(RuntimeError, match="note exists and is no socket"):
            with RecognitionServer(bundle, f"ipc://{note}", f"ipc://{left}").serve_in_thread(timeout_s=5.0):
                pass
        assert note.read_text() == "keep me"
        with RecognitionServer(bundle, f"ipc://{folder}/frames", f"ipc://{left}").serve_in_thread(timeout_s=5.0):
            pass


def test_a_burst_is_recognised_deciding_streams_first_each_in_its_order(bundle):
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT)
    clip = generated_stream()
    streams = [f"cam/{k}" for k in range(4)]
    seq = 0
    while not srv.engine.due(FrameMessage(streams[2], seq, seq / FPS, clip.layout, clip.positions[seq], FPS)) or \
            any(srv.engine.due(FrameMessage(s, seq, seq / FPS, clip.layout, clip.positions[seq], FPS))
                for s in streams if s != streams[2]):
        for name in streams:
            srv.engine.process(FrameMessage(name, seq, seq / FPS, clip.layout, clip.positions[seq], FPS), now=0.0)
        seq += 1
    burst = [encode_frame(FrameMessage(name, seq, seq / FPS, clip.layout, clip.positions[seq], FPS))
             for name in streams]
    burst.insert(1, b"frame.x garbage")
    burst.append(encode_frame(FrameMessage(streams[2], seq + 1, (seq + 1) / FPS, clip.layout,
                                           clip.positions[seq + 1], FPS)))
    ordered = srv._deciding_first([(0.0, data) for data in burst])
    assert [(m.stream, m.seq) for _, m in ordered] == \
        [(streams[2], seq), (streams[2], seq + 1), (streams[0], seq), (streams[1], seq), (streams[3], seq)]
    assert srv.health()["rejected"] == 1
    # From an end on, arrival order: the end moved ahead would free its stream's slot for frames that came later.
    ended = srv._deciding_first([(0.0, burst[0]), (0.0, encode_eos(EndOfStream(streams[1], seq))), (0.0, burst[3])])
    assert [(type(m).__name__, m.stream) for _, m in ended] == \
        [("FrameMessage", streams[0]), ("EndOfStream", streams[1]), ("FrameMessage", streams[2])]


def test_health_queue_depth_is_bounded(bundle):
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, queue_size=8)
    for k in range(50):
        srv._enqueue(time.monotonic(), b"frame.x garbage")
    health = srv.health()
    assert health["queue_depth"] == 8 and health["overflow"] == 42
    assert np.isfinite(health["latency_ms_mean"])


def test_the_confidence_floor_holds_over_the_wire(bundle, context):
    """Frames whose unsure hand is wrong, sent with its conf, are answered as the same frames with the hand NaN."""
    clip = generated_stream()
    conf = np.ones(20, np.float32)
    conf[7] = 0.1
    unsure, lost = [], []
    for k, positions in enumerate(clip.positions[:120]):
        wrong, missing = positions.copy(), positions.copy()
        if k % 3 == 1:
            wrong[7] += 0.8
            missing[7] = np.nan
        unsure.append(FrameMessage("cam/0", k, k / FPS, "kinect-v1", wrong, FPS, conf if k % 3 == 1 else None))
        lost.append(FrameMessage("cam/0", k, k / FPS, "kinect-v1", missing, FPS))

    def served(frames):
        srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20,
                                min_joint_confidence=0.3)
        with srv.serve_in_thread():
            results = subscriber(context, srv.results_address)
            pub = publisher(context, srv.frames_address)
            wait_connected(pub, results, srv)
            for frame in frames:
                pub.send(encode_frame(frame))
            messages = read_until(results, lambda m: any(t == "health" and p["counters"]["frames"] == len(frames)
                                                         for t, p in m))
            filled = [p["counters"] for t, p in messages if t == "health"][-1]["filled"]
            pub.close()
            results.close()
        return [(p["seq"], p["label"], round(p["confidence"], 6)) for t, p in messages if t == "result.cam/0"], filled

    got, filled = served(unsure)
    assert len(got) > 20 and filled == 40
    assert (got, filled) == served(lost)


def test_a_server_refuses_an_endpoint_zeromq_would_bind_elsewhere(bundle):
    # ZeroMQ binds port 70000 as 4464, where no source looks.
    with pytest.raises(ValueError, match="'tcp://127.0.0.1:70000': the port must be 0-65535"):
        RecognitionServer(bundle, ANY_PORT, "tcp://127.0.0.1:70000")


def test_an_endpoint_beyond_loopback_without_keys_is_bound_with_a_warning(bundle, caplog):
    from tabow.streamer.sources import ZmqFrameSource

    exposed = "tcp://0.0.0.0:*"
    start = f"{exposed} is not loopback and has no CURVE keys: anyone who reaches it can"
    # Each socket is warned of for what it exposes: before, the frames socket's warning said results too.
    for frames, results, said in ((exposed, ANY_PORT, [f"{start} inject frames (the frames socket) (use "
                                                       "--curve-keys)", f"{start} send it frames (use --curve-keys)"]),
                                  (ANY_PORT, exposed, [f"{start} read its results and health (the results socket) "
                                                       "(use --curve-keys)"]),
                                  (ANY_PORT, ANY_PORT, [])):
        caplog.clear()
        srv = RecognitionServer(bundle, frames, results, poll_ms=20)
        with caplog.at_level("WARNING"):
            with srv.serve_in_thread():
                assert srv.frames_address is not None
            if frames == exposed:
                with ZmqFrameSource(frames, bind=True) as recorder:  # what tabow record binds
                    assert recorder.endpoint != frames
        assert [r.getMessage() for r in caplog.records if "not loopback" in r.getMessage()] == said


LINUX_LO = pytest.mark.skipif(not os.path.exists("/sys/class/net/lo"), reason="no Linux loopback interface lo")


@pytest.mark.parametrize("endpoint, local", [
    pytest.param("tcp://lo:*", True, marks=LINUX_LO), ("tcp://localhost:5555", True), ("tcp://127.0.0.2:5555", True),
    ("tcp://[::1]:5555", True),
    ("ipc:///tmp/tabow.sock", True), ("inproc://frames", True), ("ws://127.0.0.1:5555/frames", True),
    ("tcp://0.0.0.0:5555", False), ("tcp://*:5555", False), ("tcp://192.0.2.1:5555", False),
    ("tcp://no-such-host.invalid:5555", False), ("pgm://lo;239.192.1.1:5555", False)])
def test_an_endpoint_is_local_by_what_it_resolves_to_not_by_how_it_is_written(endpoint, local):
    from tabow.streamer.endpoints import is_local

    # Before, tcp://lo:5555 (ZeroMQ binds an interface by its name, here on 127.0.0.1) was warned of as exposed.
    assert is_local(endpoint) is local


@LINUX_LO
def test_a_socket_bound_on_the_loopback_interface_by_name_is_not_warned_of(bundle, caplog):
    srv = RecognitionServer(bundle, "tcp://lo:*", "tcp://lo:*", poll_ms=20)
    with caplog.at_level("WARNING"), srv.serve_in_thread():
        assert srv.frames_address.startswith("tcp://127.0.0.1:")
    assert "not loopback" not in caplog.text


def test_a_result_the_protocol_cannot_carry_is_counted_unsent_and_the_server_goes_on(bundle, context, caplog):
    # Library clips named past the protocol's 4 KiB string limit: every result naming neighbours is unsendable.
    library = bundle.library
    long_names = Library(library.vectors, np.asarray([name + "x" * 5000 for name in library.clip_ids]),
                         library.labels)
    srv = RecognitionServer(replace(bundle, library=long_names), ANY_PORT, ANY_PORT, health_interval_s=0.2,
                            poll_ms=20)
    with srv.serve_in_thread():
        results = subscriber(context, srv.results_address)
        pub = send_generated(context, srv, results, 150)  # open until read: closing drops queued frames
        messages = read_until(results, lambda m: any(t == "health" and p["counters"]["frames"] == 150
                                                     for t, p in m))
        health = [p["counters"] for t, p in messages if t == "health"][-1]
        assert health["unsent"] > 0 and health["unsent"] + health["published"] >= health["decisions"] > 0
        assert not [p for t, p in messages if t.startswith("result.") and p["neighbors"]]
        assert srv.errors == []
        pub.close()
    assert "result of stream cam/0 not sent" in caplog.text


def test_messages_under_any_other_topic_are_counted_not_filtered_unseen(server, context):
    # A bridge's topic typo: ZeroMQ's frame. filter dropped every such message, with nothing counted or said.
    results = subscriber(context, server.results_address)
    pub = publisher(context, server.frames_address)
    wait_connected(pub, results, server)
    frame = encode_frame(FrameMessage("cam", 0, 0.0, "kinect-v1", np.zeros((20, 3), np.float32), FPS))
    for topic in (b"frames.cam", b"Frame.cam", b"cam", b"result.cam", b"health"):
        pub.send(topic + frame[len(b"frame.cam"):])
    messages = read_until(results, lambda m: any(t == "health" and p["counters"]["invalid_reasons"].get("topic") == 5
                                                 for t, p in m))
    health = [p["counters"] for t, p in messages if t == "health"][-1]
    assert health["invalid_reasons"]["topic"] == 5 and health["frames"] == 0
    pub.close()


def test_an_end_of_stream_survives_a_queue_overflow(bundle, context):
    # Replays at --speed 0 flooded the queue, and the end of the stream that finished first was dropped with the
    # frames: its segment stayed open until it idled out, and ended as "idle".
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20, queue_size=20, idle_s=60.0)
    with srv.serve_in_thread():
        results = subscriber(context, srv.results_address)
        pub = send_generated(context, srv, results, 150)
        read_until(results, lambda m: any(t == "health" and p["counters"]["frames"] == 150 for t, p in m))
        held = srv.engine.streams["cam/0"].label
        positions = generated_stream(seed=5).positions
        for k in range(3000):
            pub.send(encode_frame(FrameMessage("flood", k, k / FPS, "kinect-v1", positions[k % len(positions)], FPS)))
            if k == 1500:
                pub.send(encode_eos(EndOfStream("cam/0", 150)))
        messages = read_until(results, lambda m: any(t == "result.cam/0" and p["ended"] for t, p in m), timeout_s=10)
        health = srv.health()
        pub.close()
    assert held is not None and health["overflow"] > 0
    assert [(p["event"], p["ended"]) for t, p in messages if t == "result.cam/0" and p["ended"]] == [("end", "eos")]


def test_a_flood_beside_a_stream_on_one_publisher_pays_for_itself(bundle, context):
    """A fast stream sharing a publisher with a live one loses its own frames when the server falls behind."""
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20, queue_size=20, idle_s=60.0)
    with srv.serve_in_thread():
        results = subscriber(context, srv.results_address)
        pub = publisher(context, srv.frames_address)
        wait_connected(pub, results, srv)
        positions = generated_stream(seed=5).positions
        for k in range(3000):
            pub.send(encode_frame(FrameMessage("flood", k, k / FPS, "kinect-v1", positions[k % len(positions)], FPS)))
            if k % 20 == 0:
                pub.send(encode_frame(FrameMessage("probe", k // 20, k / 20 / FPS, "kinect-v1", positions[k // 20],
                                                   FPS)))
        read_until(results, lambda m: any(t == "health" and p["counters"]["received"] >= 3150
                                          and p["counters"]["queue_depth"] == 0 for t, p in m))
        probe, flood = (srv.engine.streams[name].counters for name in ("probe", "flood"))
        health = srv.health()
        pub.close()
    assert health["overflow"] > 0 and flood.dropped > 0
    assert (probe.frames, probe.dropped) == (150, 0)

def test_each_stream_the_stream_limit_refuses_is_named_once(bundle, caplog):
    # The rate-limited refusal named one stream in ten seconds: which cameras waited was anyone's guess.
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, limits=ServerLimits(max_streams=1))
    clip = generated_stream()
    frame = FrameMessage("a", 0, 0.0, clip.layout, clip.positions[0], FPS)
    srv.engine.process(frame, now=0.0)
    with caplog.at_level("WARNING", logger="tabow.engine.server"):
        assert not any(srv._within_limits(replace(frame, stream=name)) for name in ("b", "c", "b", "c", "d"))
    named = [r.getMessage() for r in caplog.records if "waits for a slot" in r.getMessage()]
    assert [m.split("'")[1] for m in named] == ["b", "c", "d"]
    assert srv.health()["invalid_reasons"]["stream-limit"] == 5

def test_ends_of_stream_are_kept_beyond_the_queue_up_to_one_per_live_stream_and_more(bundle):
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, queue_size=4, limits=ServerLimits(max_streams=2))
    for k in range(10):
        srv._enqueue(0.0, encode_eos(EndOfStream(f"s{k}", 1)))
    health = srv.health()
    assert health["overflow"] == 0 and health["queue_depth"] == 10
    frame = FrameMessage("cam", 0, 0.0, "kinect-v1", np.ones((20, 3), np.float32), FPS)
    for seq in range(5):
        srv._enqueue(0.0, encode_frame(replace(frame, seq=seq)))
    srv._enqueue(0.0, encode_eos(EndOfStream("s10", 1)))
    # The oldest frame goes, not an end; the ends stay in their order.
    assert srv.health()["overflow"] == 1 and len(srv._frames) == 15
    assert [data[6:9] for _, data in srv._frames][-6:] == [b"s9 ", b"cam", b"cam", b"cam", b"cam", b"s10"]
    for k in range(11, 70):
        srv._enqueue(0.0, encode_eos(EndOfStream(f"s{k}", 1)))
    # Past 2 + 64 ends, the oldest ends go: a flood of ends cannot grow the queue without bound.
    assert srv.health()["overflow"] == 1 + 70 - 66 and srv.health()["queue_depth"] == 4 + 66


def test_a_full_queue_drops_from_the_stream_with_the_most_frames_queued(bundle):
    # Dropping the queue's oldest message made streams pay by where they sat in a source's bursts: one publisher
    # of 200 streams lost its last streams' frames for seconds, and one fast source starved all others.
    srv = RecognitionServer(bundle, ANY_PORT, ANY_PORT, queue_size=10)
    frame = FrameMessage("flood", 0, 0.0, "kinect-v1", np.ones((20, 3), np.float32), FPS)
    sent = []
    for seq in range(30):
        sent.append(("flood", seq))
        if seq % 6 == 0:
            sent.append(("cam", seq // 6))
    for stream, seq in sent:
        srv._enqueue(0.0, encode_frame(replace(frame, stream=stream, seq=seq)))
    kept = [(m.stream, m.seq) for m in (decode(data) for _, data in srv._frames)]
    assert srv.health()["overflow"] == len(sent) - 10
    assert kept == [(s, q) for s, q in sent if s == "cam" or q >= 25]  # in arrival order, cam's all kept
