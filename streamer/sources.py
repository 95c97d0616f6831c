"""Frame sources: iterators of :class:`FrameMessage` / :class:`EndOfStream`.

Every source carries the capture time of each frame (``FrameMessage.t``) and
a ``speed`` that publishers use to pace a replay (1 = real time, N = N times
faster, 0 = as fast as possible).  Sources do not sleep themselves: pacing is
the publisher's job, so the same source can feed a socket or a test directly.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np
import zmq

from .clip import Clip
from .endpoints import bind as bind_endpoint, check_endpoint, warn_if_exposed
from .handshakes import HandshakeWatch, KeyRefusals
from .protocol import (MAX_COORD_M, MAX_FPS, EndOfStream, FrameEncoder, FrameMessage, Message, ProtocolError, decode,
                       encode)
from .subscriber import arrivals, sub_socket

log = logging.getLogger(__name__)

SourceItem = FrameMessage | EndOfStream


class FrameSource:
    """Base of all frame sources: an iterable of frames with a replay ``speed``."""

    speed: float = 1.0

    def __iter__(self) -> Iterator[SourceItem]:
        raise NotImplementedError

    def encoded(self) -> Iterator[tuple[float | None, bytes]]:
        """The messages on the wire: ``(capture time, bytes)`` per frame, ``(None, bytes)`` for the others.

        Publishers send these; sources that can encode faster than one
        :func:`~tabow.streamer.protocol.encode` per message override it.
        """
        for msg in self:
            yield (msg.t if isinstance(msg, FrameMessage) else None), encode(msg)


def check_speed(speed: float) -> float:
    speed = float(speed)
    if not np.isfinite(speed) or speed < 0:
        raise ValueError(f"speed must be >= 0 (0 = as fast as possible), got {speed}")
    return speed


def check_streamable(clip: Clip) -> None:
    """Refuse (ValueError naming it) a clip whose frames the wire protocol would refuse, every one of them:
    faster than its highest frame rate, or not in metres (coordinates beyond its 100 m)."""
    if clip.fps > MAX_FPS:
        raise ValueError(f"clip {clip.source or '?'}: {clip.fps:g} fps, above the protocol's {MAX_FPS:g}; a server "
                         "would refuse every frame")
    extent = float(np.max(np.abs(clip.positions), initial=0.0, where=np.isfinite(clip.positions)))
    if extent > MAX_COORD_M:
        raise ValueError(f"clip {clip.source or '?'}: coordinates reach {extent:.4g}, beyond the protocol's "
                         f"{MAX_COORD_M:g} m (not metres: millimetres?); a server would refuse every frame")


class ClipSource(FrameSource):
    """Replay a :class:`Clip` as one stream.

    Parameters
    ----------
    clip : Clip
        Positions (T, J, 3); frames with ``valid`` False are sent as all-NaN
        joints (not skipped) so the receiver sees and counts lost tracking.
    stream : str
        Stream name on the wire.
    speed : float
        Replay speed for the publisher (1 real time, N faster, 0 unpaced).
    loop : bool
        Restart at the end; seq and t keep increasing across laps, and no
        end-of-stream is sent.
    start_seq : int
        Sequence number of the first frame.
    start_t : float
        Capture time of the first frame, seconds.
    """

    def __init__(self, clip: Clip, stream: str = "replay", speed: float = 1.0, loop: bool = False,
                 start_seq: int = 0, start_t: float = 0.0):
        if clip.n_frames == 0:
            raise ValueError(f"clip {clip.source or '?'} has no frames")
        self.clip = clip
        self.stream = stream
        self.speed = check_speed(speed)
        self.loop = loop
        self.start_seq = int(start_seq)
        self.start_t = float(start_t)

    def _positions(self) -> np.ndarray:
        positions = self.clip.positions.copy()
        positions[~self.clip.valid_mask()] = np.nan
        return positions

    def __iter__(self) -> Iterator[SourceItem]:
        positions = self._positions()
        n, fps = len(positions), self.clip.fps
        offset = 0
        while True:
            for i in range(n):
                k = offset + i
                yield FrameMessage(self.stream, self.start_seq + k, self.start_t + k / fps,
                                   self.clip.layout, positions[i], fps)
            offset += n
            if not self.loop:
                yield EndOfStream(self.stream, self.start_seq + offset)
                return

    def encoded(self) -> Iterator[tuple[float | None, bytes]]:
        """The same messages as iteration gives, encoded by one :class:`FrameEncoder` (replay's fast path)."""
        positions = np.ascontiguousarray(self._positions(), dtype="<f4")
        n, fps = len(positions), self.clip.fps
        encoder = FrameEncoder(self.stream, self.clip.layout, fps)
        data, size = memoryview(positions.reshape(-1)).cast("B"), positions[0].nbytes
        offset = 0
        while True:
            for i in range(n):
                k = offset + i
                t = self.start_t + k / fps
                yield t, encoder.encode(self.start_seq + k, t, data[i * size:(i + 1) * size])
            offset += n
            if not self.loop:
                yield None, encode(EndOfStream(self.stream, self.start_seq + offset))
                return


class PlaylistSource(FrameSource):
    """Several clips of one layout replayed one after another as one stream, each at its own frame rate.

    Seq and capture time run on across the clips (a clip starts one of its predecessor's frame periods
    after that clip's last frame), so a receiver sees one stream whose rate may change between clips, as a
    server follows a camera that changes its rate. Frames with ``valid`` False are sent as all-NaN joints,
    as :class:`ClipSource` sends them.

    Parameters
    ----------
    clips : sequence of Clip
        In play order; all of one layout, none empty.
    stream, speed, loop
        As for :class:`ClipSource`; a loop replays the whole list.

    Raises
    ------
    ValueError
        No clips, an empty one, or clips of several layouts (named), which one stream cannot carry.
    """

    def __init__(self, clips: Sequence[Clip], stream: str = "replay", speed: float = 1.0, loop: bool = False):
        if not clips:
            raise ValueError("no clips to play")
        layouts = sorted({c.layout for c in clips})
        if len(layouts) > 1:
            raise ValueError(f"the clips are in several layouts ({', '.join(layouts)}); one stream holds one")
        empty = [c.source or "?" for c in clips if c.n_frames == 0]
        if empty:
            raise ValueError(f"clip {empty[0]} has no frames")
        self.clips = list(clips)
        self.stream = stream
        self.speed = check_speed(speed)
        self.loop = loop

    def _parts(self) -> Iterator[ClipSource]:
        """One unlooped :class:`ClipSource` per clip, starting where the one before it ended."""
        seq, t = 0, 0.0
        while True:
            for clip in self.clips:
                yield ClipSource(clip, self.stream, self.speed, start_seq=seq, start_t=t)
                seq, t = seq + clip.n_frames, t + clip.n_frames / clip.fps
            if not self.loop:
                return

    def _end(self) -> EndOfStream:
        """The one end of stream, after the last clip of an unlooped play."""
        return EndOfStream(self.stream, sum(c.n_frames for c in self.clips))

    def __iter__(self) -> Iterator[SourceItem]:
        for part in self._parts():
            yield from (item for item in part if isinstance(item, FrameMessage))
        yield self._end()

    def encoded(self) -> Iterator[tuple[float | None, bytes]]:
        """The same messages as iteration gives, each clip's frames encoded by its own :class:`FrameEncoder`."""
        for part in self._parts():
            yield from ((t, data) for t, data in part.encoded() if t is not None)
        yield None, encode(self._end())


class GeneratedSource(FrameSource):
    """Generated motion (``tabow.streamer.generated.MotionGenerator``) as a live stream.

    Parameters
    ----------
    stream : str
        Stream name on the wire.
    speed, loop
        As for :class:`ClipSource`.
    generator : dict, optional
        Keyword arguments of ``MotionGenerator``.
    **stream_kwargs
        Keyword arguments of ``MotionGenerator.stream``, which returns a Clip.
    """

    def __init__(self, stream: str = "generated", speed: float = 1.0, loop: bool = False,
                 generator: dict[str, Any] | None = None, **stream_kwargs: Any):
        self.stream = stream
        self.speed = check_speed(speed)
        self.loop = loop
        self.generator = dict(generator or {})
        self.stream_kwargs = stream_kwargs

    def __iter__(self) -> Iterator[SourceItem]:
        yield from self._clip_source()

    def encoded(self) -> Iterator[tuple[float | None, bytes]]:
        yield from self._clip_source().encoded()

    def _clip_source(self) -> ClipSource:
        # Imported lazily: generated motion is optional for every other source.
        from .generated import MotionGenerator

        return ClipSource(MotionGenerator(**self.generator).stream(**self.stream_kwargs), self.stream, self.speed,
                          self.loop)


_KINDS = {FrameMessage: "frames", EndOfStream: "eos"}


class ZmqFrameSource(FrameSource):
    """Frames received on a ZeroMQ SUB socket, decoded and validated.

    Undecodable messages are counted by reason in ``counters`` (keys
    ``received``, ``frames``, ``eos``, ``other`` (results, health), ``rejected``
    and ``rejected.<reason>``)
    and logged, never raised.  A bound source logs the handshakes it refused,
    by reason, as a server does.

    Parameters
    ----------
    endpoint : str
        ZeroMQ endpoint, e.g. ``tcp://127.0.0.1:5555``.
    bind : bool
        Bind (the receiving server's role) instead of connecting.
    topics : tuple of str
        Subscription prefixes.
    rcvhwm : int
        Receive high-water mark: the queue bound of a slow consumer.
    timeout_ms : int or None
        Iteration ends after this long without a message; None waits forever.
    context : zmq.Context, optional
        Defaults to the process-wide instance.
    secure : callable, optional
        Called with the socket before it binds or connects, e.g. a
        :class:`~tabow.engine.curve.ServerKeys`' ``secure`` to take frames only
        from CURVE clients (the context then needs that key's authenticator).
        A connecting source with a client's ``secure`` is connected again when
        the server refuses its key (``key_refused``), as a
        :class:`~tabow.streamer.subscriber.ResultSubscriber` is.
    """

    speed = 0.0

    def __init__(self, endpoint: str, bind: bool = False, topics: tuple[str, ...] = ("frame.",),
                 rcvhwm: int = 1000, timeout_ms: int | None = 1000, context: zmq.Context | None = None,
                 secure: Callable[[zmq.Socket], None] | None = None):
        self.endpoint = endpoint = check_endpoint(endpoint)
        self.timeout_ms = timeout_ms
        self.counters: Counter[str] = Counter()
        self._socket = sub_socket(context, topics, rcvhwm)
        self._watch: HandshakeWatch | KeyRefusals | None = None
        try:
            if secure is not None:
                secure(self._socket)
            # Watched from before the bind or connect, so no handshake goes unseen.  A source sending with the
            # wrong keys (or none) reaches a bound recorder's loop no more than a server's, so the recorder too
            # is told of it by a monitor; a connecting one whose key the server refuses is connected again.
            if bind:
                self._watch = HandshakeWatch({"frames": self._socket}, curve=secure is not None)
                if secure is None:
                    warn_if_exposed(endpoint, log, "send it frames")
                bind_endpoint(self._socket, endpoint)
                self.endpoint = self._socket.getsockopt(zmq.LAST_ENDPOINT).decode()
            else:
                if secure is not None:
                    self._watch = KeyRefusals(self._socket)
                    self._watch.connected(endpoint)
                self._socket.connect(endpoint)
        except BaseException:
            self.close()
            raise
        self._poller = zmq.Poller()
        self._poller.register(self._socket, zmq.POLLIN)
        for monitor in self._watch.monitors if self._watch is not None else ():
            self._poller.register(monitor, zmq.POLLIN)

    def receive(self, timeout_ms: float | None) -> Message | None:
        """Next message that decodes, or None when ``timeout_ms`` passes without one (None: no limit).

        Rejected messages do not extend the wait, so a caller polling in slices (``tabow record``) still
        sees its deadline and its stop request under a flood of garbage.
        """
        for data in arrivals(self._poller, self._socket, timeout_ms, self._watch):
            self.counters["received"] += 1
            try:
                message = decode(data)
            except ProtocolError as exc:
                self.counters["rejected"] += 1
                self.counters[f"rejected.{exc.reason}"] += 1
                log.warning("rejected message from %s: %s", self.endpoint, exc)
                continue
            self.counters[_KINDS.get(type(message), "other")] += 1
            return message
        return None

    def __iter__(self) -> Iterator[Message]:
        while (message := self.receive(self.timeout_ms)) is not None:
            yield message

    @property
    def key_refused(self) -> bool:
        """Whether the server a connecting source reaches refused its CURVE key at the last try."""
        return isinstance(self._watch, KeyRefusals) and bool(self._watch.refused)

    def close(self) -> None:
        try:
            if isinstance(self._watch, KeyRefusals):
                self._watch.close()
            elif self._watch is not None:
                self._watch.close([self._socket])
        finally:
            self._socket.close(linger=0)

    def __enter__(self) -> ZmqFrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
