"""Wire protocol v1: one ZeroMQ frame per message, ``<ascii topic> <msgpack map>``.

Topics: ``frame.<stream>`` (skeleton frames and end-of-stream markers),
``result.<stream>`` (recognition results) and ``health`` (server counters).
Arrays travel as raw little-endian float32 bytes.  :func:`decode` trusts
nothing: every field it reads is checked and any defect raises
:class:`ProtocolError` with a short machine-readable ``reason`` code, so a
receiver can count rejections by reason and carry on.

Lost joints: a source sends a joint it lost as NaN, or as exactly (0, 0, 0) as
the Kinect SDKs do (a root at the origin with all its children present
excepted: a root-relative skeleton's).  Such joints are accepted and reported through
:attr:`FrameMessage.valid` (:func:`~tabow.streamer.layouts.lost_joints`), while
infinities, coordinates beyond :data:`MAX_COORD_M`, implausible frame rates
and negative sequence numbers are rejected.  See ``docs/protocol.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from .errors import FormatError
from .layouts import LAYOUTS, get_layout

VERSION = 1
MAX_MESSAGE_BYTES = 1 << 20
MAX_TOPIC_BYTES = 256
MAX_STR_BYTES = 4096
MAX_ITEMS = 1024
MAX_COORD_M = 100.0
MAX_FPS = 1000.0
MAX_SEQ = (1 << 63) - 1
EVENTS = ("start", "end", "action")
# Why a result names no action: the body hardly moves, the classifier named a no-action class (MSRC-12's
# background), the confidence is below the null threshold, the nearest library clip vetoed the class, or a
# label is named but not yet adopted by the hysteresis.
NO_ACTION_REASONS = ("still", "null-class", "below-threshold", "veto", "settling")
# How a stream ended, on the ``end`` sent as it ends: its end of stream, no frame for the idle time, frames
# missing over its longest window, its source started over, the server took another model, or it stopped.
STREAM_END_REASONS = ("eos", "idle", "gap", "restart", "reload", "stop")

FRAME_PREFIX = "frame."
RESULT_PREFIX = "result."
HEALTH_TOPIC = "health"

_F32 = np.dtype("<f4")

# Stream names already checked by check_stream_name: a live stream sends the same name at every
# frame, and its checks were a tenth of a frame's decoding.  Bounded, so a flood of new names
# costs only their checks.
_valid_streams: set[str] = set()
_MAX_VALID_STREAMS = 4096


class ProtocolError(FormatError):
    """A message that does not follow wire protocol v1.

    Parameters
    ----------
    reason : str
        Machine-readable code: ``not-msgpack``, ``no-topic``, ``topic``,
        ``topic-mismatch``, ``version``, ``missing-field``, ``type``,
        ``shape``, ``layout``, ``non-finite``, ``absurd-value``, ``too-large``.
    detail : str
        Human-readable explanation naming the field at fault.
    """

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


@dataclass
class FrameMessage:
    """One skeleton frame of one stream.

    Attributes
    ----------
    stream : str
        Stream name (``<camera>/<person>`` for multi-person sources).
    seq : int
        Per-stream sequence number, >= 0; gaps mean dropped frames.
    t : float
        Capture time in seconds on the source's clock.
    layout : str
        Layout registry name; fixes J.
    joints : ndarray, shape (J, 3), float32
        Positions in metres; NaN, or exactly (0, 0, 0) but for a root-relative skeleton's root, marks a
        lost joint (:attr:`valid`).
    fps : float
        Nominal frame rate of the source.
    conf : ndarray, shape (J,), float32, optional
        Per-joint confidence in [0, 1].
    """

    stream: str
    seq: int
    t: float
    layout: str
    joints: np.ndarray
    fps: float
    conf: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        """(J,) bool: False for the joints the source lost, as the server takes them: a NaN coordinate, or
        exactly (0, 0, 0) but for the root while all its children are present
        (:func:`~tabow.streamer.layouts.lost_joints`)."""
        return ~get_layout(self.layout).lost(self.joints)


@dataclass
class EndOfStream:
    """The last message of a stream; ``seq`` is one past the last frame's seq."""

    stream: str
    seq: int


@dataclass
class ResultMessage:
    """One recognition decision for one stream.

    Attributes
    ----------
    stream, seq, t
        The stream and the newest frame (seq, capture time) the decision covers.
    label : str or None
        Recognised action, None for "no known action".
    confidence : float
        Confidence of the decision's best class (``scores[0]``): ``label``'s, unless the hysteresis still
        holds an earlier label, or the decision names no action.
    scores : list of {"label": str, "score": float}
        Top classes, best first.
    window : (int, int)
        First and last seq of the window that was classified.
    neighbors : list of {"clip": str, "label": str, "chi2": float}
        Nearest library clips by chi-square distance, nearest first.
    latency_ms : float
        Frame arrival to result publish, milliseconds.
    event : {"start", "end", "action"} or None
        ``start``/``end``: a segment of one label begins or ends; ``action``: one
        performance of the held label was recognised (one per repetition).
    why : str or None
        With ``label`` None and no event, why it names no action (one of :data:`NO_ACTION_REASONS`); on an
        ``end`` event after which no action is named, why none is.
    ended : str or None
        On an ``end`` sent as the stream ends, how it ended (one of :data:`STREAM_END_REASONS`); else None.
    """

    stream: str
    seq: int
    t: float
    label: str | None
    confidence: float
    scores: list[dict[str, Any]] = field(default_factory=list)
    window: tuple[int, int] = (0, 0)
    neighbors: list[dict[str, Any]] = field(default_factory=list)
    latency_ms: float = 0.0
    event: str | None = None
    why: str | None = None
    ended: str | None = None


@dataclass
class HealthMessage:
    """Server counters, published about once a second.

    ``counters`` maps names to numbers, or to one nested level of
    name -> number maps (for example per-stream counters).
    """

    counters: dict[str, Any]


Message = FrameMessage | EndOfStream | ResultMessage | HealthMessage


def _pack(topic: str, payload: dict[str, Any]) -> bytes:
    return topic.encode("ascii") + b" " + msgpack.packb(payload, use_bin_type=True)


def _f32_bytes(array: np.ndarray, shape: tuple[int, ...], name: str) -> bytes:
    array = np.asarray(array)
    if array.shape != shape:
        raise ProtocolError("shape", f"{name} has shape {array.shape}, expected {shape}")
    return np.ascontiguousarray(array, dtype=_F32).tobytes()


def encode_frame(msg: FrameMessage) -> bytes:
    """Serialise a frame; topic ``frame.<stream>``.  Raises :class:`ProtocolError` for what :func:`decode`
    refuses (a seq outside [0, 2**63), a time that is not finite seconds >= 0, a rate outside (0, MAX_FPS],
    inf or absurd coordinates, confidences outside [0, 1]): a sender learns it here, not from a server's count."""
    check_stream_name(msg.stream)
    n_joints = _layout_joints(msg.layout)
    joints = _f32_bytes(msg.joints, (n_joints, 3), "joints")
    conf = None if msg.conf is None else _f32_bytes(msg.conf, (n_joints,), "conf")
    check_values(np.frombuffer(joints, _F32), None if conf is None else np.frombuffer(conf, _F32), msg.stream)
    payload: dict[str, Any] = {
        "v": VERSION,
        "stream": msg.stream,
        "seq": _seq_value(msg.seq),
        "t": _finite_in("t", float(msg.t), low=0.0),
        "layout": msg.layout,
        "joints": joints,
        "fps": _rate(float(msg.fps)),
    }
    if conf is not None:
        payload["conf"] = conf
    return _pack(FRAME_PREFIX + msg.stream, payload)


class FrameEncoder:
    """Encodes the frames of one stream, byte for byte as :func:`encode_frame` does, at a fraction of its cost.

    Replay sends hundreds of thousands of frames whose stream, layout and frame
    rate never change: those are checked and packed once, and each frame packs
    only its seq, time and joint bytes.  Its seq and time are checked as
    :func:`encode_frame` checks them; the joint values are the caller's to check
    (a clip's are when it is read).

    Parameters
    ----------
    stream, layout : str
    fps : float
    """

    def __init__(self, stream: str, layout: str, fps: float):
        check_stream_name(stream)
        self.n_joints = _layout_joints(layout)
        _rate(float(fps))
        pack = msgpack.Packer(use_bin_type=True).pack
        self._head = ((FRAME_PREFIX + stream).encode("ascii") + b" " + b"\x87"  # a map of 7 entries
                      + pack("v") + pack(VERSION) + pack("stream") + pack(stream) + pack("seq"))
        self._t_key = pack("t")
        n_bytes = 12 * self.n_joints
        self._joints_key = pack("layout") + pack(layout) + pack("joints") + _bin_header(n_bytes)
        self._tail = pack("fps") + pack(float(fps))
        self._pack = pack

    def encode(self, seq: int, t: float, joints: bytes | memoryview) -> bytes:
        """One frame: ``joints`` the (J, 3) little-endian float32 positions as bytes (12 J of them)."""
        # In bytes, whatever holds them (an array's len() is its rows); their values are the caller's to check.
        n_bytes = memoryview(joints).nbytes
        if n_bytes != 12 * self.n_joints:
            raise ProtocolError("shape", f"joints are {n_bytes} bytes, expected {12 * self.n_joints} "
                                         f"({self.n_joints} joints of 3 little-endian float32)")
        return b"".join((self._head, self._pack(_seq_value(seq)), self._t_key,
                         self._pack(_finite_in("t", float(t), low=0.0)), self._joints_key, joints, self._tail))


def _bin_header(n_bytes: int) -> bytes:
    """msgpack's bin header for ``n_bytes`` (what ``packb(bytes)`` writes before the data)."""
    return msgpack.packb(bytes(n_bytes), use_bin_type=True)[:-n_bytes]


def encode_eos(msg: EndOfStream) -> bytes:
    """Serialise an end-of-stream marker; topic ``frame.<stream>``."""
    check_stream_name(msg.stream)
    seq = _seq_value(msg.seq)
    return _pack(FRAME_PREFIX + msg.stream, {"v": VERSION, "stream": msg.stream, "seq": seq, "eos": True})


def encode_result(msg: ResultMessage) -> bytes:
    """Serialise a result; topic ``result.<stream>``.  Raises :class:`ProtocolError` for what :func:`decode`
    refuses (a NaN confidence, an unknown event, a reversed window, more than ``MAX_ITEMS`` neighbours, ...)."""
    check_stream_name(msg.stream)
    payload = {
        "v": VERSION,
        "stream": msg.stream,
        "seq": int(msg.seq),
        "t": float(msg.t),
        "label": msg.label,
        "confidence": float(msg.confidence),
        "scores": [{"label": s["label"], "score": float(s["score"])} for s in msg.scores],
        "window": [int(msg.window[0]), int(msg.window[1])],
        "neighbors": [
            {"clip": n["clip"], "label": n["label"], "chi2": float(n["chi2"])} for n in msg.neighbors
        ],
        "latency_ms": float(msg.latency_ms),
        "event": msg.event,
        "why": msg.why,
        "ended": msg.ended,
    }
    _check_result(payload)
    data = _pack(RESULT_PREFIX + msg.stream, payload)
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError("too-large", f"{len(data)} bytes > cap {MAX_MESSAGE_BYTES}")
    return data


def _check_result(payload: dict[str, Any]) -> None:
    """Refuse what :func:`_decode_result` would in a payload :func:`encode_result` built (its numbers are floats
    and ints already): the same reasons, at a quarter of decoding's cost on every result sent."""
    scores, neighbors = payload["scores"], payload["neighbors"]
    numbers = (payload["t"], payload["confidence"], payload["latency_ms"], *(s["score"] for s in scores),
               *(n["chi2"] for n in neighbors))
    if not all(map(math.isfinite, numbers)):
        raise ProtocolError("non-finite", f"a number of the result is not finite: {numbers}")
    first, last = payload["window"]
    _index(payload["seq"], "'seq'")
    if not (payload["t"] >= 0 and payload["latency_ms"] >= 0 and 0 <= first <= last <= MAX_SEQ):
        raise ProtocolError("absurd-value", f"t {payload['t']}, latency_ms {payload['latency_ms']} or window "
                                            f"[{first}, {last}] out of range")
    for key, known in (("event", EVENTS), ("why", NO_ACTION_REASONS), ("ended", STREAM_END_REASONS)):
        if payload[key] is not None and payload[key] not in known:
            raise ProtocolError("absurd-value", f"{key!r} is {payload[key]!r}, expected one of {known} or nil")
    strings = [*(s["label"] for s in scores), *(text for n in neighbors for text in (n["clip"], n["label"]))]
    if not all(isinstance(s, str) for s in strings) or not isinstance(payload["label"], (str, type(None))):
        raise ProtocolError("type", "a label or clip of the result is not a string")
    # Only a string of over a quarter of the limit in characters can be over it in UTF-8 bytes.
    longest = max(map(len, strings), default=0)
    if max(longest, len(payload["label"] or "")) > MAX_STR_BYTES // 4 or max(len(scores), len(neighbors)) > MAX_ITEMS:
        _check_lengths(payload)


def encode_health(msg: HealthMessage) -> bytes:
    """Serialise server counters; topic ``health``.  Raises :class:`ProtocolError` as :func:`encode_result`."""
    payload = {"v": VERSION, "counters": msg.counters}
    _counters(payload)
    _check_lengths(payload)
    data = _pack(HEALTH_TOPIC, payload)
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError("too-large", f"{len(data)} bytes > cap {MAX_MESSAGE_BYTES}")
    return data


def _check_lengths(value: Any) -> None:
    """Refuse strings and containers longer than :func:`decode` unpacks, so a receiver never refuses what was
    sent."""
    if isinstance(value, str):
        if len(value) > MAX_STR_BYTES // 4 and len(value.encode("utf-8")) > MAX_STR_BYTES:
            raise ProtocolError("absurd-value", f"a string of {len(value.encode('utf-8'))} bytes > {MAX_STR_BYTES}")
    elif isinstance(value, (list, dict)):
        if len(value) > MAX_ITEMS:
            raise ProtocolError("absurd-value", f"{len(value)} items > {MAX_ITEMS}")
        for item in (value.items() if isinstance(value, dict) else value):
            if isinstance(item, tuple):
                _check_lengths(item[0])
                _check_lengths(item[1])
            else:
                _check_lengths(item)


def encode(msg: Message) -> bytes:
    """Serialise any protocol record with the matching ``encode_*``."""
    encoder = _ENCODERS.get(type(msg))
    if encoder is None:
        raise TypeError(f"not a protocol message: {type(msg).__name__}")
    return encoder(msg)


_ENCODERS = {
    FrameMessage: encode_frame,
    EndOfStream: encode_eos,
    ResultMessage: encode_result,
    HealthMessage: encode_health,
}


def split_topic(data: bytes) -> tuple[str, memoryview]:
    """Topic and msgpack payload of a raw message, checking only the topic part."""
    if isinstance(data, memoryview):
        data = data.tobytes()
    space = data.find(b" ", 0, MAX_TOPIC_BYTES + 1)
    if space <= 0:
        raise ProtocolError("no-topic", _why_no_topic(data))
    raw_topic = bytes(data[:space])
    if not raw_topic.isascii() or not raw_topic.decode("ascii").isprintable():
        raise ProtocolError("no-topic", _why_no_topic(data) if _starts_with_map(data) else
                            "topic is not printable ASCII")
    return raw_topic.decode("ascii"), memoryview(data)[space + 1:]


# What a producer sending topic and payload as two ZeroMQ frames (the multipart style of ZeroMQ's tutorials)
# is told of each part.
_ONE_FRAME = "send the topic, a space and the msgpack map as one ZeroMQ frame, not as a multipart message"


def _starts_with_map(data: bytes) -> bool:
    """Whether ``data`` opens with a msgpack map header (fixmap, map 16, map 32): a payload without its topic."""
    return bool(data) and (0x80 <= data[0] <= 0x8F or data[0] in (0xDE, 0xDF))


def _why_no_topic(data: bytes) -> str:
    """What is wrong with a message whose topic :func:`split_topic` does not find, in words that say the fix."""
    if _starts_with_map(data):
        return f"message is a msgpack map with no '<topic> ' before it: {_ONE_FRAME}"
    head = bytes(data[:MAX_TOPIC_BYTES + 1])
    if head.isascii() and head.decode("ascii").isprintable():
        if len(data) <= MAX_TOPIC_BYTES:
            return f"message is a topic alone ({head.decode('ascii')!r}), no payload: {_ONE_FRAME}"
        return (f"topic is over {MAX_TOPIC_BYTES} bytes (a stream name is 1 to "
                f"{MAX_TOPIC_BYTES - len(RESULT_PREFIX)} characters)")
    return "message has no '<topic> ' prefix"


def decode(data: bytes, max_size: int = MAX_MESSAGE_BYTES) -> Message:
    """Parse and validate one wire message.

    Parameters
    ----------
    data : bytes
        The single ZeroMQ frame.
    max_size : int
        Messages longer than this are refused before parsing.

    Returns
    -------
    FrameMessage, EndOfStream, ResultMessage or HealthMessage

    Raises
    ------
    ProtocolError
        For anything that is not a well-formed v1 message.
    """
    return decode_with_payload(data, max_size)[0]


def decode_with_payload(data: bytes, max_size: int = MAX_MESSAGE_BYTES) -> tuple[Message, str, dict[str, Any]]:
    """:func:`decode`, also returning the topic and the msgpack map as sent (for printing or forwarding it
    whole); raises :class:`ProtocolError` as :func:`decode` does."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError("type", f"message is {type(data).__name__}, not bytes")
    if len(data) > max_size:
        raise ProtocolError("too-large", f"{len(data)} bytes > cap {max_size}")
    topic, body = split_topic(data)
    payload = _unpack(body, max_size)
    if topic.startswith(FRAME_PREFIX):
        return _decode_frame_topic(topic[len(FRAME_PREFIX):], payload), topic, payload
    if topic.startswith(RESULT_PREFIX):
        return _decode_result(topic[len(RESULT_PREFIX):], payload), topic, payload
    if topic == HEALTH_TOPIC:
        return HealthMessage(_counters(payload)), topic, payload
    raise ProtocolError("topic", f"unknown topic {topic!r}")


def _unpack(body: memoryview, max_size: int) -> dict[str, Any]:
    try:
        payload = msgpack.unpackb(
            body,
            raw=False,
            strict_map_key=True,
            max_bin_len=max_size,
            max_str_len=MAX_STR_BYTES,
            max_array_len=MAX_ITEMS,
            max_map_len=MAX_ITEMS,
            max_ext_len=0,
        )
    except (ValueError, TypeError, msgpack.UnpackException, RecursionError) as exc:
        raise ProtocolError("not-msgpack", _why_not_msgpack(body, exc)) from None
    if not isinstance(payload, dict):
        raise ProtocolError("type", f"payload is a {type(payload).__name__}, not a map")
    version = payload.get("v")
    if type(version) is not int or version != VERSION:
        _check_keys(payload)
        raise ProtocolError("version", f"'v' is {version!r}, expected {VERSION}")
    return payload


def _check_keys(payload: dict[Any, Any]) -> None:
    """Refuse a map with bin keys (msgpack lets str and bin keys through), which otherwise reads as one
    missing its fields; called only once a field is found missing, so a good message pays nothing."""
    key = next((k for k in payload if not isinstance(k, str)), None)
    if key is not None:
        raise ProtocolError("not-msgpack", f"map key {key!r} is msgpack {type(key).__name__}, not str: keys must "
                                           "be packed as str (msgpack-c: msgpack_pack_str, not _bin)")


def _why_not_msgpack(body: memoryview, exc: Exception) -> str:
    """What is wrong with a payload that does not decode, naming the fix where the cause is a common one."""
    if isinstance(exc, UnicodeDecodeError):
        # An encoder that packs bytes as msgpack str (msgpack-python's use_bin_type=False, the old raw type).
        return ("payload does not decode: a msgpack str holds bytes that are not UTF-8; pack 'joints' and 'conf' "
                "as bin, not str (msgpack-python: use_bin_type=True; msgpack-c: msgpack_pack_bin)")
    # A stream name with a space: the topic ended at the space, and the payload starts with the name's rest.
    space = body[:MAX_TOPIC_BYTES].tobytes().find(b" ")
    rest = body[:space].tobytes()
    if space > 0 and rest.isascii() and rest.decode("ascii").isprintable() and _starts_with_map(body[space + 1:]):
        return (f"payload does not decode: it starts with {rest.decode('ascii')!r} and a space, as if the topic held "
                "a space; stream names are printable ASCII without spaces")
    if not len(body):
        return f"no payload after the topic: {_ONE_FRAME}"
    return f"payload does not decode ({type(exc).__name__})"


def _get(payload: dict[str, Any], key: str, types: type | tuple[type, ...]) -> Any:
    if key not in payload:
        _check_keys(payload)
        raise ProtocolError("missing-field", f"no {key!r}")
    value = payload[key]
    # bool is an int subclass; a msgpack true must not pass for a number.
    if isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise ProtocolError("type", f"{key!r} is a bool")
    if not isinstance(value, types):
        raise ProtocolError("type", f"{key!r} is {type(value).__name__}")
    return value


def _number(payload: dict[str, Any], key: str, low: float = -math.inf, high: float = math.inf) -> float:
    return _finite_in(key, float(_get(payload, key, (int, float))), low, high)


def _finite_in(key: str, value: float, low: float = -math.inf, high: float = math.inf) -> float:
    if not math.isfinite(value):
        raise ProtocolError("non-finite", f"{key!r} is {value}")
    if not low <= value <= high:
        raise ProtocolError("absurd-value", f"{key!r} = {value} outside [{low}, {high}]")
    return value


def _rate(fps: float) -> float:
    fps = _finite_in("fps", fps, high=MAX_FPS)
    if fps <= 0:
        raise ProtocolError("absurd-value", f"'fps' = {fps} must be positive")
    return fps


def _seq_value(value: Any) -> int:
    """A seq given to an encoder as a whole number of any kind (numpy's, a float 5.0), never truncated from a
    fraction, and in the protocol's range."""
    whole = isinstance(value, (int, np.integer)) or (isinstance(value, (float, np.floating)) and
                                                     math.isfinite(value) and float(value).is_integer())
    if isinstance(value, bool) or not whole:
        raise ProtocolError("type", f"'seq' is {value!r}, not a whole number")
    return _index(int(value), "'seq'")


def _index(value: Any, name: str) -> int:
    if type(value) is not int:
        raise ProtocolError("type", f"{name} is {type(value).__name__}, not an integer")
    if not 0 <= value <= MAX_SEQ:
        raise ProtocolError("absurd-value", f"{name} = {value} outside [0, 2**63)")
    return value


def _seq(payload: dict[str, Any]) -> int:
    if "seq" not in payload:
        _check_keys(payload)
        raise ProtocolError("missing-field", "no 'seq'")
    return _index(payload["seq"], "'seq'")


def check_stream_name(stream: Any) -> str:
    """``stream`` if it can name a stream in a topic; :class:`ProtocolError` saying why not otherwise."""
    if not isinstance(stream, str):
        raise ProtocolError("type", f"stream is {type(stream).__name__}")
    if not stream or len(stream) > MAX_TOPIC_BYTES - len(RESULT_PREFIX):
        raise ProtocolError("absurd-value", f"stream name length {len(stream)}")
    if not stream.isascii() or not stream.isprintable() or " " in stream:
        raise ProtocolError("type", f"stream name {stream!r} is not printable ASCII without spaces")
    return stream


def _stream(topic_stream: str, payload: dict[str, Any]) -> str:
    stream = payload.get("stream")
    if type(stream) is str and stream == topic_stream and stream in _valid_streams:
        return stream
    stream = check_stream_name(_get(payload, "stream", str))
    if stream != topic_stream:
        raise ProtocolError("topic-mismatch", f"topic names stream {topic_stream!r}, payload {stream!r}")
    if len(_valid_streams) < _MAX_VALID_STREAMS:
        _valid_streams.add(stream)
    return stream


def _layout_joints(layout: Any) -> int:
    found = LAYOUTS.get(layout) if isinstance(layout, str) else None
    if found is None:
        raise ProtocolError("layout", f"unknown layout {layout!r}")
    return found.n_joints


def _f32_array(payload: dict[str, Any], key: str, count: int) -> np.ndarray:
    raw = payload.get(key)
    if type(raw) is not bytes:
        if isinstance(raw, str):
            raise ProtocolError("type", f"{key!r} is a msgpack str, not bin: pack it as bin (msgpack-python: "
                                        "use_bin_type=True; msgpack-c: msgpack_pack_bin)")
        raw = _get(payload, key, bytes)
    if len(raw) != count * _F32.itemsize:
        raise ProtocolError("shape", f"{key!r} has {len(raw)} bytes, expected {count} float32 = {count * 4}")
    return np.frombuffer(raw, dtype=_F32).astype(np.float32)


def _decode_frame_topic(topic_stream: str, payload: dict[str, Any]) -> FrameMessage | EndOfStream:
    stream = _stream(topic_stream, payload)
    seq = _seq(payload)
    eos = payload.get("eos")
    if eos is True:
        return EndOfStream(stream, seq)
    # A frame may say it is none (a struct serialised with all its fields): false or nil.
    if eos is not None and eos is not False:
        raise ProtocolError("type", f"'eos' is {eos!r}, expected true (end of stream), or false or nil (a frame)")
    layout = _get(payload, "layout", str)
    n_joints = _layout_joints(layout)
    joints = _f32_array(payload, "joints", n_joints * 3).reshape(n_joints, 3)
    conf = None if payload.get("conf") is None else _f32_array(payload, "conf", n_joints)
    check_values(joints, conf, stream)
    t = _number(payload, "t", low=0.0)
    fps = _rate(_number(payload, "fps"))
    return FrameMessage(stream, seq, t, layout, joints, fps, conf)


def check_values(joints: np.ndarray, conf: np.ndarray | None, stream: str | None = None) -> None:
    """Raise :class:`ProtocolError` unless a frame's coordinates (any shape) and confidences are as the protocol
    allows them: NaN joints (lost) but no inf or coordinate beyond MAX_COORD_M metres; confidences finite in
    [0, 1].  The error names ``stream``, when given, and says when the coordinates fit another length unit."""
    # One reduction for the usual frame; NaN (a lost joint, allowed) also fails this test.
    if not float(np.abs(joints).max()) <= MAX_COORD_M:
        magnitude = np.abs(joints)
        where = "" if stream is None else f"stream {stream!r}: "
        if np.isinf(magnitude).any():
            raise ProtocolError("non-finite", f"{where}'joints' contains inf")
        beyond = magnitude > MAX_COORD_M  # False for NaN: an all-lost frame is no reduction over nothing
        if beyond.any():
            largest = float(magnitude[beyond].max())
            # A bridge that did not divide by 1000 (or 100) sends a room's metres as these.
            unit = "centimetres or millimetres" if largest <= 100 * MAX_COORD_M else \
                "millimetres" if largest <= 1000 * MAX_COORD_M else None
            hint = "" if unit is None else f" ({unit}? the protocol's joints are metres)"
            raise ProtocolError("absurd-value", f"{where}'joints' has a coordinate beyond {MAX_COORD_M} m, "
                                f"{largest:.4g}{hint}")
    if conf is not None:
        where = "" if stream is None else f"stream {stream!r}: "
        if not np.isfinite(conf).all():
            raise ProtocolError("non-finite", f"{where}'conf' contains NaN or inf")
        if ((conf < 0) | (conf > 1)).any():
            raise ProtocolError("absurd-value", f"{where}'conf' outside [0, 1]")


def _optional_str(payload: dict[str, Any], key: str) -> str | None:
    value = payload.get(key)
    if value is not None and not isinstance(value, str):
        raise ProtocolError("type", f"{key!r} is {type(value).__name__}")
    return value


def _records(payload: dict[str, Any], key: str, str_keys: tuple[str, ...], number: str) -> list[dict[str, Any]]:
    items = _get(payload, key, list)
    out = []
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise ProtocolError("type", f"{key}[{i}] is {type(item).__name__}, not a map")
        record = {k: _get(item, k, str) for k in str_keys}
        record[number] = _number(item, number)
        out.append(record)
    return out


def _decode_result(topic_stream: str, payload: dict[str, Any]) -> ResultMessage:
    stream = _stream(topic_stream, payload)
    window = _get(payload, "window", list)
    if len(window) != 2:
        raise ProtocolError("shape", f"'window' has {len(window)} items, expected 2")
    first, last = (_index(w, "'window' item") for w in window)
    if first > last:
        raise ProtocolError("absurd-value", f"'window' [{first}, {last}] is reversed")
    if "label" not in payload:
        _check_keys(payload)
        raise ProtocolError("missing-field", "no 'label'")
    event = _optional_str(payload, "event")
    if event is not None and event not in EVENTS:
        raise ProtocolError("absurd-value", f"'event' is {event!r}, expected one of {EVENTS} or nil")
    why = _optional_str(payload, "why")  # absent from a server before it: nil
    if why is not None and why not in NO_ACTION_REASONS:
        raise ProtocolError("absurd-value", f"'why' is {why!r}, expected one of {NO_ACTION_REASONS} or nil")
    ended = _optional_str(payload, "ended")  # absent from a server before it: nil
    if ended is not None and ended not in STREAM_END_REASONS:
        raise ProtocolError("absurd-value", f"'ended' is {ended!r}, expected one of {STREAM_END_REASONS} or nil")
    return ResultMessage(
        stream=stream,
        seq=_seq(payload),
        t=_number(payload, "t", low=0.0),
        label=_optional_str(payload, "label"),
        confidence=_number(payload, "confidence"),
        scores=_records(payload, "scores", ("label",), "score"),
        window=(first, last),
        neighbors=_records(payload, "neighbors", ("clip", "label"), "chi2"),
        latency_ms=_number(payload, "latency_ms", low=0.0),
        event=event,
        why=why,
        ended=ended,
    )


def _counter_map(counters: dict[Any, Any], nested: bool) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in counters.items():
        if not isinstance(name, str):
            raise ProtocolError("type", f"counter name {name!r} is not a string")
        if nested and isinstance(value, dict):
            out[name] = _counter_map(value, nested=False)
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ProtocolError("type", f"counter {name!r} is {type(value).__name__}")
        if not np.isfinite(value):
            raise ProtocolError("non-finite", f"counter {name!r} is {value}")
        out[name] = value
    return out


def _counters(payload: dict[str, Any]) -> dict[str, Any]:
    return _counter_map(_get(payload, "counters", dict), nested=True)
