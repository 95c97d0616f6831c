"""ResultSubscriber over real ZeroMQ sockets on loopback: a server's results and health, validated."""

from __future__ import annotations

import time

import msgpack
import pytest
import zmq

from engine_support import small_bundle
from tabow.engine.server import RecognitionServer
from tabow.streamer.protocol import HealthMessage, ResultMessage, encode
from tabow.streamer.subscriber import ResultSubscriber

RESULT = ResultMessage("cam/0", 7, 0.25, "squat", 0.8, [{"label": "squat", "score": 0.7}], (1, 7),
                       [{"clip": "c1", "label": "squat", "chi2": 0.1}], 3.0, "end", "still")
GARBAGE = [b"result.x \x01", b"result.x " + msgpack.packb({"v": 1, "label": 3}), b"health \x90",
           b"result.cam/0 " + msgpack.packb({"v": 2})]


@pytest.fixture()
def publisher():
    with zmq.Context() as context, context.socket(zmq.PUB) as pub:
        pub.linger = 0
        port = pub.bind_to_random_port("tcp://127.0.0.1")
        yield context, pub, f"tcp://127.0.0.1:{port}"


def _joined(pub: zmq.Socket, results: ResultSubscriber) -> None:
    """Send health until the subscriber hears one (a SUB joins a PUB late), then drain what came."""
    for _ in range(100):
        pub.send(encode(HealthMessage({"frames": 0})))
        if results.receive(timeout_ms=50) is not None:
            break
    while results.receive(timeout_ms=100) is not None:
        pass


def test_results_and_health_arrive_validated_and_garbage_is_counted_not_raised(publisher):
    context, pub, endpoint = publisher
    skipped = []
    def skip(topic, error):
        skipped.append((topic, error.reason))

    with ResultSubscriber(endpoint, context=context, on_skip=skip) as results:
        _joined(pub, results)
        before = results.counters.copy()
        for data in [*GARBAGE, encode(RESULT), encode(HealthMessage({"frames": 12, "invalid": 4}))]:
            pub.send(data)
        first, second = results.receive(timeout_ms=2000), results.receive(timeout_ms=2000)
        assert results.receive(timeout_ms=200) is None
    assert first.topic == "result.cam/0" and first.message == RESULT
    assert first.payload["why"] == "still" and first.payload["event"] == "end" and first.payload["v"] == 1
    assert isinstance(second.message, HealthMessage) and second.message.counters == {"frames": 12, "invalid": 4}
    assert skipped == [("result.x", "type"), ("result.x", "missing-field"), ("health", "type"),
                       ("result.cam/0", "version")]
    counted = results.counters - before
    assert counted["received"] == 6 and counted["results"] == 1 and counted["health"] == 1
    assert counted["skipped"] == 4 and counted["skipped.type"] == 2 and counted["skipped.version"] == 1


def test_a_wait_filled_with_garbage_still_ends_at_its_timeout(publisher):
    context, pub, endpoint = publisher
    with ResultSubscriber(endpoint, context=context, on_skip=lambda *_: None) as results:
        _joined(pub, results)
        start = time.monotonic()
        for data in GARBAGE * 50:
            pub.send(data)
        assert results.receive(timeout_ms=300) is None
        assert time.monotonic() - start < 5.0
        assert results.counters["skipped"] == 4 * 50


def test_a_subscription_to_one_stream_hears_only_it_from_a_running_server():
    from engine_support import generated_stream
    from tabow.streamer.sources import ClipSource

    clip = generated_stream()
    server = RecognitionServer(small_bundle(), "tcp://127.0.0.1:*", "tcp://127.0.0.1:*")
    with server.serve_in_thread(), ResultSubscriber(server.results_address, ("result.b",)) as results, \
            zmq.Context.instance().socket(zmq.PUB) as source:
        source.linger = 0
        source.connect(server.frames_address)
        time.sleep(0.3)  # the frames subscription reaches the server (slow joiner)
        for a, b in list(zip(ClipSource(clip, "a"), ClipSource(clip, "b")))[:150]:
            source.send(encode(a))
            source.send(encode(b))
            time.sleep(0.002)
        heard = []
        while (delivery := results.receive(timeout_ms=1500)) is not None:
            heard.append(delivery)
    assert heard and {d.message.stream for d in heard} == {"b"} and {d.topic for d in heard} == {"result.b"}
    assert results.counters["health"] == 0 and results.counters["skipped"] == 0


def test_the_protocol_documents_example_prints_the_starts_of_a_served_stream(capsys):
    import re
    import threading
    from pathlib import Path

    from engine_support import generated_stream
    from tabow.streamer.sources import ClipSource

    text = Path(__file__).resolve().parents[1].joinpath("docs", "protocol.md").read_text()
    example = re.search(r"## A consumer with tabow installed.*?```python\n(.*?)```", text, re.S).group(1)
    server = RecognitionServer(small_bundle(), "tcp://127.0.0.1:*", "tcp://127.0.0.1:*")
    with server.serve_in_thread(), zmq.Context.instance().socket(zmq.PUB) as source:
        source.linger = 0
        source.connect(server.frames_address)
        example = example.replace("tcp://127.0.0.1:5556", server.results_address).replace("5000", "1500")
        consumer = threading.Thread(target=exec, args=(example, {}))
        consumer.start()
        time.sleep(0.5)  # both subscriptions reach their publishers (slow joiner)
        for frame in ClipSource(generated_stream(), "cam/0"):
            source.send(encode(frame))
            time.sleep(0.002)
        consumer.join(30)
    lines = capsys.readouterr().out.splitlines()
    assert lines and all(re.fullmatch(r"cam/0 [\w-]+ [0-9.]+ \[.*\]", line) for line in lines)


def test_one_topic_given_as_a_string_is_refused_not_split_into_characters():
    # ResultSubscriber(endpoint, "result.a") subscribed to "r", "e", ...: every result of every stream.
    with pytest.raises(TypeError, match=r"topics is the string 'result.a'; give a sequence of topics"):
        ResultSubscriber("tcp://127.0.0.1:5999", "result.a")
