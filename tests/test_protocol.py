"""Wire protocol v1: round trips, every rejection reason, and fuzzing."""

from __future__ import annotations

import dataclasses
import warnings

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tabow.streamer.errors import FormatError
from tabow.streamer.protocol import (
    MAX_MESSAGE_BYTES,
    EndOfStream,
    FrameEncoder,
    FrameMessage,
    HealthMessage,
    ProtocolError,
    ResultMessage,
    decode,
    encode,
    encode_eos,
    encode_frame,
    encode_health,
    encode_result,
)


def _frame(layout: str = "coco-17", n_joints: int = 17, conf: bool = True) -> FrameMessage:
    rng = np.random.default_rng(0)
    return FrameMessage(
        stream="cam0/1",
        seq=42,
        t=12.25,
        layout=layout,
        joints=rng.uniform(-2, 2, (n_joints, 3)).astype(np.float32),
        fps=30.0,
        conf=rng.uniform(0, 1, n_joints).astype(np.float32) if conf else None,
    )


def _result() -> ResultMessage:
    return ResultMessage(
        stream="cam0/1",
        seq=99,
        t=3.5,
        label="squat",
        confidence=0.75,
        scores=[{"label": "squat", "score": 0.75}, {"label": "hop", "score": 0.2}],
        window=(40, 99),
        neighbors=[{"clip": "HDM_bd_squat1Reps_001_120", "label": "squat", "chi2": 0.125}],
        latency_ms=4.5,
        event="start",
    )


def _raw(topic: str, payload: dict) -> bytes:
    return topic.encode() + b" " + msgpack.packb(payload, use_bin_type=True)


def _frame_payload(**changes) -> dict:
    payload = {
        "v": 1,
        "stream": "s",
        "seq": 1,
        "t": 0.5,
        "layout": "kinect-v1",
        "joints": np.zeros((20, 3), "<f4").tobytes(),
        "fps": 30.0,
    }
    payload.update(changes)
    return {k: v for k, v in payload.items() if v is not _DROP}


_DROP = object()


def _reason(data: bytes) -> str:
    with pytest.raises(ProtocolError) as info:
        decode(data)
    return info.value.reason


@pytest.mark.parametrize("layout,n_joints", [("coco-17", 17), ("kinect-v1", 20), ("hdm05", 31), ("blazepose-33", 33)])
def test_frame_round_trip(layout: str, n_joints: int) -> None:
    frame = _frame(layout, n_joints)
    data = encode_frame(frame)
    assert data.startswith(b"frame.cam0/1 ")
    back = decode(data)
    assert isinstance(back, FrameMessage)
    assert (back.stream, back.seq, back.t, back.layout, back.fps) == ("cam0/1", 42, 12.25, layout, 30.0)
    assert back.joints.dtype == np.float32 and back.joints.shape == (n_joints, 3)
    np.testing.assert_array_equal(back.joints, frame.joints)
    np.testing.assert_array_equal(back.conf, frame.conf)
    assert encode(back) == data


def test_frame_without_conf_round_trips() -> None:
    back = decode(encode_frame(_frame(conf=False)))
    assert back.conf is None


def test_nan_joints_are_accepted_and_marked_invalid() -> None:
    frame = _frame()
    frame.joints[[2, 5]] = np.nan
    frame.joints[7, 1] = np.nan
    back = decode(encode_frame(frame))
    expected = np.ones(17, bool)
    expected[[2, 5, 7]] = False
    np.testing.assert_array_equal(back.valid, expected)


def test_a_frame_with_every_joint_lost_goes_without_a_warning() -> None:
    frame = _frame()
    frame.joints[:] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's "All-NaN slice encountered" came from the coordinate check
        back = decode(encode_frame(frame))
    assert not back.valid.any()


def test_zero_joints_are_lost_but_a_root_relative_skeletons_root() -> None:
    """The server's rule (docs/protocol.md, Lost joints): Kinect's zeros are lost, a root at the origin is not
    while all its children are present."""
    frame = _frame(layout="kinect-v1", n_joints=20)
    frame.joints[0] = 0.0  # hip_center, the root
    frame.joints[7] = 0.0
    expected = np.ones(20, bool)
    expected[7] = False
    np.testing.assert_array_equal(decode(encode_frame(frame)).valid, expected)
    frame.joints[1] = 0.0  # a child too: a Kinect's lost torso
    expected[[0, 1]] = False
    np.testing.assert_array_equal(decode(encode_frame(frame)).valid, expected)
    frame.joints[:] = 0.0
    assert not decode(encode_frame(frame)).valid.any()


def test_eos_result_health_round_trip() -> None:
    assert decode(encode_eos(EndOfStream("a/b", 7))) == EndOfStream("a/b", 7)
    result = _result()
    data = encode_result(result)
    assert data.startswith(b"result.cam0/1 ")
    assert decode(data) == result
    none = ResultMessage("x", 1, 0.0, None, 0.1, [], (0, 1), [], 0.0, None)
    assert decode(encode_result(none)) == none
    for event in ("end", "action"):
        assert decode(encode_result(dataclasses.replace(result, event=event))).event == event
    for why in ("still", "null-class", "below-threshold", "veto", "settling"):
        assert decode(encode_result(dataclasses.replace(none, why=why))).why == why
    for ended in ("eos", "idle", "gap", "restart", "reload", "stop"):
        assert decode(encode_result(dataclasses.replace(none, event="end", ended=ended))).ended == ended
    health = HealthMessage({"frames_in": 10, "dropped": 2, "queue_depth": 0.5, "streams": {"x": 3}})
    data = encode_health(health)
    assert data.startswith(b"health ")
    assert decode(data) == health


def test_protocol_error_is_a_format_error() -> None:
    with pytest.raises(FormatError):
        decode(b"garbage")


@pytest.mark.parametrize(
    "data,reason",
    [
        (b"nospace", "no-topic"),
        (b" \x81\xa1v\x01", "no-topic"),
        ("frame.\u00e9 ".encode() + msgpack.packb({"v": 1}), "no-topic"),
        (b"frame.s \xc1", "not-msgpack"),
        (b"frame.s " + msgpack.packb({"v": 1, "stream": "s"})[:-2], "not-msgpack"),
        (b"frame.s " + msgpack.packb({"v": 1}) + b"\x00", "not-msgpack"),
        (b"frame.s " + msgpack.packb([1, 2]), "type"),
        (b"frame.s " + msgpack.packb({1: 2}), "not-msgpack"),
        (b"frame.s " + msgpack.packb({"stream": "s"}), "version"),
        (b"frame.s " + msgpack.packb({"v": 2}), "version"),
        (b"frame.s " + msgpack.packb({"v": True}), "version"),
        (b"other.s " + msgpack.packb({"v": 1}), "topic"),
        (b"x" * (MAX_MESSAGE_BYTES + 1), "too-large"),
    ],
)
def test_envelope_rejections(data: bytes, reason: str) -> None:
    assert _reason(data) == reason


@pytest.mark.parametrize(
    "changes,reason",
    [
        ({"seq": _DROP}, "missing-field"),
        ({"joints": _DROP}, "missing-field"),
        ({"fps": _DROP}, "missing-field"),
        ({"layout": _DROP}, "missing-field"),
        ({"stream": "other"}, "topic-mismatch"),
        ({"seq": "1"}, "type"),
        ({"seq": 1.0}, "type"),
        ({"seq": True}, "type"),
        ({"t": "now"}, "type"),
        ({"fps": False}, "type"),
        ({"joints": [0.0] * 60}, "type"),
        ({"joints": np.zeros((17, 3), "<f4").tobytes()}, "shape"),
        ({"joints": np.zeros(61, "<f4").tobytes()}, "shape"),
        ({"conf": np.zeros(3, "<f4").tobytes()}, "shape"),
        ({"layout": "kinect-v9"}, "layout"),
        ({"layout": 3}, "type"),
        ({"joints": np.full((20, 3), np.inf, "<f4").tobytes()}, "non-finite"),
        ({"joints": np.full((20, 3), 101.0, "<f4").tobytes()}, "absurd-value"),
        ({"conf": np.full(20, np.nan, "<f4").tobytes()}, "non-finite"),
        ({"conf": np.full(20, 1.5, "<f4").tobytes()}, "absurd-value"),
        ({"t": float("nan")}, "non-finite"),
        ({"t": float("inf")}, "non-finite"),
        ({"t": -1.0}, "absurd-value"),
        ({"fps": 0.0}, "absurd-value"),
        ({"fps": -30.0}, "absurd-value"),
        ({"fps": 1001.0}, "absurd-value"),
        ({"seq": -1}, "absurd-value"),
        ({"seq": 2**64 - 1}, "absurd-value"),
        ({"eos": 1}, "type"),
    ],
)
def test_frame_rejections(changes: dict, reason: str) -> None:
    assert _reason(_raw("frame.s", _frame_payload(**changes))) == reason


@pytest.mark.parametrize("scale, hint", [(1000.0, "centimetres or millimetres?"), (20000.0, "millimetres?"),
                                         (1e6, None)])
def test_coordinates_beyond_the_limit_are_refused_naming_the_stream_and_a_unit_they_fit(scale, hint) -> None:
    joints = (np.full((20, 3), 1.7, "<f4") * np.float32(scale)).tobytes()
    with pytest.raises(ProtocolError) as info:
        decode(_raw("frame.cam/mm", _frame_payload(stream="cam/mm", joints=joints)))
    assert info.value.reason == "absurd-value"
    assert info.value.detail.startswith("stream 'cam/mm': 'joints' has a coordinate beyond 100.0 m")
    assert (hint in info.value.detail) if hint else "?" not in info.value.detail  # 1,700 km: no unit fits


def test_frame_accepts_unknown_fields_and_nil_conf() -> None:
    joints = np.ones((20, 3), "<f4").tobytes()
    back = decode(_raw("frame.s", _frame_payload(extra="ignored", conf=None, joints=joints)))
    assert back.conf is None and back.valid.all()


@pytest.mark.parametrize("binary", [{"v", "stream", "seq", "t", "layout", "joints", "fps"}, {"seq"}, {"fps"}])
def test_bin_map_keys_are_refused_as_not_msgpack_saying_keys_must_be_str(binary) -> None:
    """A C encoder packing its keys with msgpack_pack_bin: the reason says so, not that 'v' is missing."""
    payload = {k.encode() if k in binary else k: v for k, v in _frame_payload().items()}
    with pytest.raises(ProtocolError) as info:
        decode(_raw("frame.s", payload))
    assert info.value.reason == "not-msgpack" and "not str" in info.value.detail


def _detail(data: bytes) -> tuple[str, str]:
    with pytest.raises(ProtocolError) as info:
        decode(data)
    return info.value.reason, info.value.detail


def test_rejections_a_producer_meets_first_name_the_fix() -> None:
    body = msgpack.packb(_frame_payload(), use_bin_type=True)
    # The topic and the payload as two ZeroMQ frames: each part says to send one frame.
    for part in (b"frame.s", body, b"frame.s "):
        reason, detail = _detail(part)
        assert reason in ("no-topic", "not-msgpack") and "one ZeroMQ frame" in detail, (part[:10], detail)
    name = "x" * 260
    reason, detail = _detail(_raw(f"frame.{name}", _frame_payload(stream=name)))
    assert reason == "no-topic" and "over 256 bytes" in detail
    reason, detail = _detail(b"frame.a b " + msgpack.packb(_frame_payload(stream="a b"), use_bin_type=True))
    assert reason == "not-msgpack" and "without spaces" in detail
    # An old encoder's bytes as msgpack str: not UTF-8 (the usual case), or by chance UTF-8.
    for joints in (np.full((20, 3), 1.5, "<f4").tobytes(), b"\x20" * 240):
        reason, detail = _detail(b"frame.s " + msgpack.packb(_frame_payload(joints=joints), use_bin_type=False))
        assert reason in ("not-msgpack", "type") and "as bin" in detail and "joints" in detail, detail


@pytest.mark.parametrize("eos", [False, None])
def test_a_frame_may_say_it_is_no_end_of_stream(eos) -> None:
    """A producer serialising one struct with all its fields for frames and ends of stream sends eos false."""
    back = decode(_raw("frame.s", _frame_payload(eos=eos)))
    assert isinstance(back, FrameMessage) and back.seq == 1
    assert decode(_raw("frame.s", {"v": 1, "stream": "s", "seq": 4, "eos": True})) == EndOfStream("s", 4)


def test_stream_names_are_checked() -> None:
    assert _reason(_raw("frame.", _frame_payload(stream=""))) == "absurd-value"
    assert _reason(_raw("frame.s", _frame_payload(stream=b"s"))) == "type"
    with pytest.raises(ProtocolError):
        encode_frame(FrameMessage("a b", 0, 0.0, "coco-17", np.zeros((17, 3)), 30.0))
    with pytest.raises(ProtocolError) as info:
        encode_frame(FrameMessage("a", 0, 0.0, "coco-17", np.zeros((20, 3)), 30.0))
    assert info.value.reason == "shape"


@given(seq=st.integers(0, (1 << 63) - 1), t=st.floats(0.0, 1e12), fps=st.floats(0.5, 1000.0),
       joints=st.lists(st.floats(-50, 50, width=32) | st.just(float("nan")), min_size=51, max_size=51))
def test_frame_encoder_writes_the_bytes_encode_frame_writes(seq: int, t: float, fps: float, joints: list) -> None:
    positions = np.asarray(joints, dtype=np.float32).reshape(17, 3)
    expected = encode_frame(FrameMessage("cam/1", seq, t, "coco-17", positions, fps))
    assert FrameEncoder("cam/1", "coco-17", fps).encode(seq, t, positions.astype("<f4").tobytes()) == expected


@pytest.mark.parametrize("change, reason", [
    ({"t": float("nan")}, "non-finite"), ({"t": -1.0}, "absurd-value"), ({"fps": 0.0}, "absurd-value"),
    ({"fps": 5000.0}, "absurd-value"), ({"seq": -1}, "absurd-value"), ({"seq": 1 << 63}, "absurd-value"),
    ({"seq": 1.5}, "type"), ({"seq": float("nan")}, "type"), ({"joints": np.full((17, 3), np.inf)}, "non-finite"),
    ({"joints": np.full((17, 3), 500.0)}, "absurd-value"), ({"conf": np.full(17, 2.0)}, "absurd-value"),
    ({"conf": np.full(17, np.nan)}, "non-finite")])
def test_what_decode_refuses_in_a_frame_the_encoders_refuse_as_they_encode(change, reason) -> None:
    # A sensor bridge sending these learnt of them only from the server's invalid count.
    frame = dataclasses.replace(FrameMessage("cam", 0, 0.0, "coco-17", np.zeros((17, 3)), 30.0), **change)
    with pytest.raises(ProtocolError) as info:
        encode_frame(frame)
    assert info.value.reason == reason
    if set(change) <= {"t", "seq"}:
        with pytest.raises(ProtocolError) as info:
            FrameEncoder("cam", "coco-17", 30.0).encode(frame.seq, frame.t, bytes(12 * 17))
        assert info.value.reason == reason
    with pytest.raises(ProtocolError, match="'seq' = -1"):
        encode(EndOfStream("cam", -1))
    with pytest.raises(ProtocolError, match="'fps' = 0.0 must be positive"):
        FrameEncoder("cam", "coco-17", 0.0)
    assert decode(encode_frame(FrameMessage("cam", np.float64(5.0), 0.0, "coco-17", np.zeros((17, 3)), 30.0))).seq == 5
    # Joints in anything holding their bytes; an array of the wrong type says how many bytes it has.
    joints = np.zeros((17, 3), "<f4")
    assert FrameEncoder("cam", "coco-17", 30.0).encode(0, 0.0, joints) == \
        FrameEncoder("cam", "coco-17", 30.0).encode(0, 0.0, joints.tobytes())
    with pytest.raises(ProtocolError, match="joints are 408 bytes, expected 204"):
        FrameEncoder("cam", "coco-17", 30.0).encode(0, 0.0, np.zeros((17, 3)))


def test_frame_encoder_checks_stream_layout_and_size_up_front() -> None:
    with pytest.raises(ProtocolError):
        FrameEncoder("a b", "coco-17", 30.0)
    with pytest.raises(ProtocolError) as info:
        FrameEncoder("a", "no-such-layout", 30.0)
    assert info.value.reason == "layout"
    with pytest.raises(ProtocolError) as info:
        FrameEncoder("a", "coco-17", 30.0).encode(0, 0.0, bytes(12 * 20))
    assert info.value.reason == "shape"


def _result_payload(**changes) -> dict:
    payload = msgpack.unpackb(encode_result(_result()).split(b" ", 1)[1])
    payload.update(changes)
    return {k: v for k, v in payload.items() if v is not _DROP}


def test_tabow_listen_has_words_for_every_way_a_stream_ends() -> None:
    from tabow.streamer.protocol import STREAM_END_REASONS
    from tabow.tools.live import STREAM_ENDS

    assert set(STREAM_ENDS) == set(STREAM_END_REASONS)


def test_a_result_without_why_or_ended_from_an_older_server_decodes_with_none() -> None:
    assert decode(_raw("result.cam0/1", _result_payload(why=_DROP))).why is None
    assert decode(_raw("result.cam0/1", _result_payload(ended=_DROP))).ended is None


@pytest.mark.parametrize(
    "changes,reason",
    [
        ({"label": _DROP}, "missing-field"),
        ({"window": _DROP}, "missing-field"),
        ({"label": 3}, "type"),
        ({"confidence": float("nan")}, "non-finite"),
        ({"scores": {"label": "x"}}, "type"),
        ({"scores": [["x", 1.0]]}, "type"),
        ({"scores": [{"label": "x"}]}, "missing-field"),
        ({"neighbors": [{"clip": "c", "label": "l", "chi2": "far"}]}, "type"),
        ({"window": [1, 2, 3]}, "shape"),
        ({"window": [5, 2]}, "absurd-value"),
        ({"window": [-1, 2]}, "absurd-value"),
        ({"window": [0.5, 2]}, "type"),
        ({"latency_ms": -3.0}, "absurd-value"),
        ({"event": "middle"}, "absurd-value"),
        ({"why": "bored"}, "absurd-value"),
        ({"why": 2}, "type"),
        ({"ended": "bored"}, "absurd-value"),
        ({"ended": 2}, "type"),
        ({"stream": "x"}, "topic-mismatch"),
    ],
)
def test_result_rejections(changes: dict, reason: str) -> None:
    assert _reason(_raw("result.cam0/1", _result_payload(**changes))) == reason


@pytest.mark.parametrize(
    "counters,reason",
    [
        ("many", "type"),
        ({"frames": "3"}, "type"),
        ({"frames": float("inf")}, "non-finite"),
        ({"streams": {"a": {"b": 1}}}, "type"),
    ],
)
def test_health_rejections(counters, reason: str) -> None:
    assert _reason(_raw("health", {"v": 1, "counters": counters})) == reason
    assert _reason(_raw("health", {"v": 1})) == "missing-field"


def test_oversized_containers_are_refused_by_msgpack_limits() -> None:
    huge_list = {"v": 1, "counters": {}, "pad": list(range(5000))}
    assert _reason(_raw("health", huge_list)) == "not-msgpack"
    assert _reason(b"health " + b"\xdd\xff\xff\xff\xff") == "not-msgpack"


_VALID = [encode_frame(_frame()), encode_result(_result()), encode_eos(EndOfStream("s", 3)),
          encode_health(HealthMessage({"a": 1}))]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_raise_only_protocol_error(data: bytes) -> None:
    try:
        decode(data)
    except ProtocolError:
        pass


@settings(max_examples=400, deadline=None)
@given(
    st.sampled_from(_VALID),
    st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1, max_size=6),
    st.integers(0, 10_000),
)
def test_mutated_messages_raise_only_protocol_error(data: bytes, flips: list, cut: int) -> None:
    mutated = bytearray(data)
    for position, value in flips:
        mutated[position % len(mutated)] = value
    for candidate in (bytes(mutated), data[: cut % len(data)]):
        try:
            decode(candidate)
        except ProtocolError:
            pass


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.sampled_from(["v", "stream", "seq", "t", "layout", "joints", "fps", "conf", "eos"]),
                       st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(),
                                 st.text(max_size=8), st.binary(max_size=300),
                                 st.lists(st.integers(), max_size=3))))
def test_random_payloads_raise_only_protocol_error(payload: dict) -> None:
    try:
        data = _raw("frame.s", payload)
    except (OverflowError, TypeError):
        return
    try:
        decode(data)
    except ProtocolError:
        pass


_RESULT = ResultMessage("cam", 3, 0.1, "wave", 0.5, [{"label": "wave", "score": 0.5}], (1, 3),
                        [{"clip": "c1", "label": "wave", "chi2": 0.2}])


@pytest.mark.parametrize("change, reason", [
    ({"confidence": float("nan")}, "non-finite"), ({"t": -1.0}, "absurd-value"), ({"window": (3, 1)}, "absurd-value"),
    ({"event": "peak"}, "absurd-value"), ({"why": "bored"}, "absurd-value"), ({"label": 5}, "type"),
    ({"scores": [{"label": "wave", "score": float("inf")}]}, "non-finite"),
    ({"neighbors": [{"clip": "c", "label": "wave", "chi2": 0.1}] * 1025}, "absurd-value"),
    ({"neighbors": [{"clip": "c" * 5000, "label": "wave", "chi2": 0.1}]}, "absurd-value")])
def test_what_decode_refuses_in_a_result_encode_refuses(change, reason) -> None:
    assert decode(encode(_RESULT)) == _RESULT
    with pytest.raises(ProtocolError) as info:
        encode(dataclasses.replace(_RESULT, **change))
    assert info.value.reason == reason


@pytest.mark.parametrize("counters, reason", [({"frames": float("nan")}, "non-finite"), ({"frames": "3"}, "type"),
                                               ({"a": {"b": {"c": 1}}}, "type"), ({3: 1}, "type")])
def test_what_decode_refuses_in_health_encode_refuses(counters, reason) -> None:
    with pytest.raises(ProtocolError) as info:
        encode(HealthMessage(counters))
    assert info.value.reason == reason
