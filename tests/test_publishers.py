"""Publishers on real loopback sockets: slow joiners, pacing, high-water marks."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zmq

from tabow.streamer.clip import Clip
from tabow.streamer.protocol import EndOfStream, FrameMessage, HealthMessage, decode, encode_frame
from tabow.streamer.publishers import MAX_PAUSE_S, FramePublisher, Publisher
from tabow.streamer.sources import ClipSource
from zmq_capture import Capture


def _clip(n: int = 30, fps: float = 30.0) -> Clip:
    return Clip(np.random.default_rng(3).normal(size=(n, 20, 3)), fps, "kinect-v1")


def test_wait_for_subscribers_times_out_without_one() -> None:
    with Publisher("tcp://127.0.0.1:*", bind=True, linger_ms=0) as pub:
        assert not pub.wait_for_subscribers(1, timeout_s=0.2)
        assert pub.subscriptions == 0


def test_a_stop_ends_the_wait_for_subscribers() -> None:
    stop = threading.Event()
    threading.Timer(0.2, stop.set).start()
    with Publisher("tcp://127.0.0.1:*", bind=True, linger_ms=0) as pub:
        start = time.monotonic()
        assert not pub.wait_for_subscribers(1, timeout_s=30.0, stop=stop)
        assert time.monotonic() - start < 10.0


def test_frames_reach_a_bound_subscriber_after_waiting_for_it() -> None:
    with Capture(eos_count=1) as capture, FramePublisher(capture.endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, timeout_s=5.0)
        sent = pub.replay(ClipSource(_clip(), stream="k", speed=0))
        messages = [decode(m) for m in capture.wait()]
    assert sent == 31 and pub.sent == 31
    assert [m.seq for m in messages] == list(range(31))


def test_a_stopped_replay_ends_each_stream_it_sent_frames_of() -> None:
    stop = threading.Event()
    interleaved = [m for pair in zip(ClipSource(_clip(), stream="a"), ClipSource(_clip(), stream="b")) for m in pair]

    def stopping_after(n: int):
        for k, message in enumerate(interleaved):
            if k == n:
                stop.set()
            yield message

    with Capture(eos_count=2) as capture, FramePublisher(capture.endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, timeout_s=5.0)
        sent = pub.replay(stopping_after(9), speed=0, stop=stop)
        messages = [decode(m) for m in capture.wait()]
    assert sent == 11
    assert [(m.stream, m.seq) for m in messages[:9]] == [(m.stream, m.seq) for m in interleaved[:9]]
    assert sorted(messages[9:], key=lambda m: m.stream) == [EndOfStream("a", 5), EndOfStream("b", 4)]


def test_a_stop_ends_a_paced_replay_without_waiting_out_its_pause() -> None:
    stop = threading.Event()
    slow = ClipSource(_clip(n=3, fps=0.1), stream="k")  # a frame every 10 s
    threading.Timer(0.2, stop.set).start()
    with Capture(eos_count=1) as capture, FramePublisher(capture.endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, timeout_s=5.0)
        start = time.monotonic()
        pub.replay(slow, speed=1, stop=stop)
        assert time.monotonic() - start < 5.0
        messages = [decode(m) for m in capture.wait()]
    assert [type(m) for m in messages] == [FrameMessage, EndOfStream] and messages[1].seq == 1


def test_bound_publisher_sees_each_connected_subscriber() -> None:
    context = zmq.Context.instance()
    with Publisher("tcp://127.0.0.1:*", bind=True, linger_ms=0) as pub:
        subs = [context.socket(zmq.SUB) for _ in range(2)]
        try:
            for sub in subs:
                sub.setsockopt(zmq.LINGER, 0)
                sub.setsockopt(zmq.SUBSCRIBE, b"health")
                sub.connect(pub.endpoint)
            assert pub.wait_for_subscribers(2, timeout_s=5.0)
            pub.publish(HealthMessage({"frames_in": 7}))
            for sub in subs:
                assert sub.poll(5000)
                assert decode(sub.recv()) == HealthMessage({"frames_in": 7})
        finally:
            for sub in subs:
                sub.close(linger=0)


def test_a_publisher_says_whether_anyone_subscribes_without_waiting() -> None:
    context = zmq.Context.instance()
    with Publisher("tcp://127.0.0.1:*", bind=True, linger_ms=0) as pub:
        assert not pub.has_subscribers()
        sub = context.socket(zmq.SUB)
        try:
            sub.setsockopt(zmq.LINGER, 0)
            sub.setsockopt(zmq.SUBSCRIBE, b"frame.")
            sub.connect(pub.endpoint)
            deadline = time.monotonic() + 5.0
            while not pub.has_subscribers() and time.monotonic() < deadline:
                time.sleep(0.01)
            assert pub.has_subscribers()
        finally:
            sub.close(linger=0)


def _paced_on_a_given_clock(source: ClipSource) -> tuple[float, list[float]]:
    """Replay ``source`` on a clock that only its sleeps advance: the time it ends at, and each sleep."""
    now = [0.0]
    slept: list[float] = []

    def sleep(seconds: float) -> None:
        slept.append(seconds)
        now[0] += seconds

    with Capture(eos_count=1) as capture, FramePublisher(capture.endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, 5.0)
        pub.replay(source, clock=lambda: now[0], sleep=sleep)
        capture.wait()
    return now[0], slept


def test_replay_paces_by_capture_time_on_the_given_clock() -> None:
    ended, slept = _paced_on_a_given_clock(ClipSource(_clip(n=11, fps=10.0), speed=2.0))
    # 10 gaps of 0.1 s of capture time at 2x speed: 0.5 s of replay.
    assert ended == pytest.approx(0.5)
    assert len(slept) == 10


def test_a_pause_longer_than_a_wait_can_take_is_waited_in_steps_and_a_stop_ends_it() -> None:
    ended, slept = _paced_on_a_given_clock(ClipSource(_clip(n=2, fps=10.0), speed=1e-9))
    # 0.1 s of capture time at 1e-9x: 1e8 s, waited a day at a time.
    assert ended == pytest.approx(1e8) and max(slept) == MAX_PAUSE_S
    stop = threading.Event()
    threading.Timer(0.2, stop.set).start()
    with Capture(eos_count=1) as capture, FramePublisher(capture.endpoint, linger_ms=0) as pub:
        assert pub.wait_for_subscribers(1, 5.0)
        pub.replay(ClipSource(_clip(n=3), stream="k", speed=1e-300), stop=stop)  # Event.wait overflowed
        messages = [decode(m) for m in capture.wait()]
    assert [type(m) for m in messages] == [FrameMessage, EndOfStream]


def small_queue_subscriber() -> tuple[zmq.Socket, int]:
    """A bound SUB whose queues fill after a few messages, and its port."""
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.RCVHWM, 10)
    sub.setsockopt(zmq.RCVBUF, 4096)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    return sub, sub.bind_to_random_port("tcp://127.0.0.1")


def test_send_high_water_mark_bounds_the_queue_and_receivers_see_gaps() -> None:
    sub, port = small_queue_subscriber()
    try:
        with FramePublisher(f"tcp://127.0.0.1:{port}", sndhwm=10, linger_ms=0) as pub:
            for _ in range(200):
                if pub.wait_for_subscribers(1, 0.02):
                    break
                sub.poll(10)
            joints = np.zeros((20, 3), np.float32)
            n_sent = 20_000
            for seq in range(n_sent):
                pub.send_bytes(encode_frame(FrameMessage("k", seq, seq / 30, "kinect-v1", joints, 30.0)))
            seqs = []
            while sub.poll(300):
                seqs.append(decode(sub.recv()).seq)
    finally:
        sub.close(linger=0)
    assert pub.sent == n_sent
    assert 0 < len(seqs) < n_sent
    gaps = int(np.sum(np.diff(seqs) - 1))
    assert gaps > 0 and gaps + len(seqs) <= n_sent
    assert np.all(np.diff(seqs) > 0)


def test_an_unpaced_replay_waits_for_a_slow_subscriber_instead_of_dropping() -> None:
    sub, port = small_queue_subscriber()
    clip = Clip(np.random.default_rng(0).normal(size=(3000, 20, 3)).astype(np.float32), 30.0, "kinect-v1")
    seqs: list[int] = []

    def slow_reader() -> None:
        while sub.poll(1000):
            msg = decode(sub.recv())
            if isinstance(msg, FrameMessage):
                seqs.append(msg.seq)
            if len(seqs) % 500 == 0:
                time.sleep(0.05)  # a consumer that stalls now and then

    reader = threading.Thread(target=slow_reader)
    try:
        with FramePublisher(f"tcp://127.0.0.1:{port}", sndhwm=10, linger_ms=1000) as pub:
            for _ in range(200):  # a bound SUB sends its subscription when its own socket is used
                if pub.wait_for_subscribers(1, 0.02):
                    break
                sub.poll(10)
            reader.start()
            sent = pub.replay(ClipSource(clip, stream="k", speed=0))
        reader.join(10)
    finally:
        sub.close(linger=0)
    assert sent == clip.n_frames + 1 and pub.dropped == 0
    assert seqs == list(range(clip.n_frames))


def _free_port() -> int:
    with zmq.Context() as context, context.socket(zmq.SUB) as probe:
        return probe.bind_to_random_port("tcp://127.0.0.1")


@pytest.mark.parametrize("immediate", [False, True])
def test_a_live_publisher_keeps_no_frame_for_a_server_that_was_away(immediate: bool) -> None:
    # A camera sends while its server restarts: queued, those frames reach the next server late and at once.
    endpoint = f"tcp://127.0.0.1:{_free_port()}"

    def frames(n: int, start: int):
        return [m for m in ClipSource(_clip(n), stream="cam", speed=0, start_seq=start) if isinstance(m, FrameMessage)]

    with zmq.Context() as context, FramePublisher(endpoint, linger_ms=0, immediate=immediate) as pub:
        _server(context, pub, endpoint)[0].close()
        time.sleep(0.3)  # the server is gone; the camera goes on
        pub.replay(frames(50, 0), speed=0, wait_when_full=False)
        sub, stale = _server(context, pub, endpoint)
        sub.close()
    assert stale == ([] if immediate else list(range(50)))


def _server(context: zmq.Context, pub: FramePublisher, endpoint: str) -> tuple[zmq.Socket, list]:
    """A SUB bound to ``endpoint``, once a probe ``pub`` sends has reached it; the seqs that came before it."""
    probe = FrameMessage("probe", 0, 0.0, "kinect-v1", np.zeros((20, 3), np.float32), 30.0)
    sub = context.socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, b"frame.")
    sub.bind(endpoint)
    came = []
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        pub.publish(probe)
        while sub.poll(20):
            msg = decode(sub.recv())
            if msg.stream == "probe":
                return sub, came
            came.append(msg.seq)
    raise AssertionError("the publisher never reached the server")


def test_an_unpaced_replay_says_when_its_server_stops_taking_frames_and_when_one_takes_them_again(caplog) -> None:
    endpoint = f"tcp://127.0.0.1:{_free_port()}"
    done = threading.Event()
    with zmq.Context() as context, FramePublisher(endpoint, sndhwm=10, linger_ms=0, stall_ms=20) as pub:
        _server(context, pub, endpoint)[0].close()  # the server dies: the queue kept for its return fills

        def restarted_server() -> None:  # takes every frame
            with context.socket(zmq.SUB) as sub:
                sub.setsockopt(zmq.LINGER, 0)
                sub.setsockopt(zmq.SUBSCRIBE, b"")
                sub.bind(endpoint)
                while not done.is_set():
                    if sub.poll(20):
                        sub.recv()

        server = threading.Thread(target=restarted_server)

        def frames():
            for k, msg in enumerate(ClipSource(_clip(400), stream="cam", speed=0)):
                if k == 60:  # a new server starts
                    server.start()
                yield msg

        with caplog.at_level("WARNING", logger="tabow.streamer.publishers"):
            pub.replay(frames(), speed=0)
        done.set()
        server.join(10)
    said = [r.getMessage() for r in caplog.records]
    assert 0 < pub.dropped < 60 and pub.sent > 300
    assert len(said) == 3 and "the subscriber is not taking frames (3 in a row waited 20 ms each" in said[0]
    assert f"the subscriber takes frames again, after {pub.dropped} dropped" in said[1]
    assert f"{pub.dropped} messages dropped by subscribers that stalled" in said[2]
