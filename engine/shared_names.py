"""Two sources publishing under one stream name, told apart by their sequence numbers.

A camera started twice under one ``--name``, or two replays given one ``--stream``, interleave frames whose
``seq`` follow two lines.  To the stream each frame of the other line looked like its source restarting (seq
back) or dropping frames (seq forward): it started afresh at every frame, decided nothing and counted the
jumps as dropped frames, and neither source's results came.

Per stream the line it follows and the line it last jumped away from are kept, and a frame goes to the line
it continues most closely.  One that continues the line left takes the stream back to it: a source's frame
late across a restart, a wild seq, a renumbering with one frame out of order do that once or twice.  Two
sources do it at every frame: once the stream has gone back and forth ``CONFIRM_SWAPS`` times within
``SWAP_WINDOW_S``, a frame of the line left is the other source's, dropped and counted, and the line followed
keeps its results.  It is followed until it falls silent for ``SILENT_S`` (its source stopped without an end
of stream); a late frame of the line left (a restarted source's last ones) is dropped.  Three sources under
one name are not told apart: each frame then starts a line of its own, as before.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Collection
from dataclasses import dataclass

from tabow.streamer.stream_rules import REORDER_FRAMES

logger = logging.getLogger(__name__)

# A line's next frame may come this many seqs on (frames dropped on the way) and still continue it.
STEP_FRAMES = 240
# How long a line left by a jump may come back as another source's.
HOLD_S = 2.0
# Going back and forth this often, this quickly, between two lines is two sources, not one source's accident.
CONFIRM_SWAPS = 3
SWAP_WINDOW_S = 1.0
# A followed line this long without a frame has lost its source: the line left is followed again.
SILENT_S = 0.5
# A name is warned of when this many frames of another source have been dropped.
WARN_AFTER = 10


@dataclass
class _Line:
    newest: int
    seen_at: float

    def gap(self, seq: int) -> int | None:
        """How far ``seq`` is from this line's next frame, or None when it does not continue the line (out of
        order by more than ``REORDER_FRAMES``, or over ``STEP_FRAMES`` on)."""
        if not self.newest - REORDER_FRAMES <= seq <= self.newest + STEP_FRAMES:
            return None
        return abs(seq - self.newest - 1)

    def take(self, seq: int, now: float) -> None:
        self.newest, self.seen_at = max(self.newest, seq), now


class SharedNames:
    """Per stream, the seq line its frames follow and the one it last jumped away from.

    One owner: the server's loop calls :meth:`is_other_source` on every frame and end of stream before the
    engine sees it, :meth:`forget` when a stream ends and :meth:`retain` as streams expire.
    """

    def __init__(self) -> None:
        self._followed: dict[str, _Line] = {}
        self._left: dict[str, _Line] = {}
        self._swaps: dict[str, deque[float]] = {}
        self._dropped: dict[str, int] = {}
        self.dropped_frames = 0
        self.dropped_ends = 0

    def is_other_source(self, stream: str, seq: int, now: float, end: bool = False) -> bool:
        """Whether the frame (or, with ``end``, the end of stream) ``seq`` of ``stream``, arriving at ``now``,
        is another source's, or a late frame of the line the stream left: dropped (and counted) if so."""
        followed = self._followed.get(stream)
        if followed is None:
            self._followed[stream] = _Line(seq, now)
            return False
        left = self._left.get(stream)
        if left is not None and now - left.seen_at >= HOLD_S:
            del self._left[stream]  # gone: a jump to a new line is a restart, or a new source
            left = None
        to_followed, to_left = followed.gap(seq), None if left is None else left.gap(seq)
        if to_left is not None and (to_followed is None or to_left < to_followed):
            return self._of_line_left(stream, followed, left, seq, now, end)
        if to_followed is not None:
            followed.take(seq, now)
            return False
        self._left[stream] = followed  # a restart, or another source's first frame
        self._followed[stream] = _Line(seq, now)
        return False

    def _of_line_left(self, stream: str, followed: _Line, left: _Line, seq: int, now: float, end: bool) -> bool:
        """A frame continuing the line left: dropped when late or when two sources alternate, else the
        stream goes back to that line."""
        late = seq <= left.newest
        left.take(seq, now)
        if late or (self._two_sources(stream) and now - followed.seen_at < SILENT_S):
            self._count(stream, followed.newest, seq, end, warn=not late)
            return True
        self._followed[stream], self._left[stream] = left, followed
        swaps = self._swaps.setdefault(stream, deque(maxlen=CONFIRM_SWAPS))
        if self._two_sources(stream) and now - followed.seen_at >= SILENT_S:
            swaps.clear()  # the source followed fell silent: the other one's alone now
        else:
            swaps.append(now)
        return False

    def _two_sources(self, stream: str) -> bool:
        swaps = self._swaps.get(stream)
        return swaps is not None and len(swaps) == CONFIRM_SWAPS and swaps[-1] - swaps[0] <= SWAP_WINDOW_S

    def _count(self, stream: str, followed: int, seq: int, end: bool, warn: bool) -> None:
        if end:
            self.dropped_ends += 1
        else:
            self.dropped_frames += 1
        if not warn:
            return
        count = self._dropped[stream] = self._dropped.get(stream, 0) + 1
        if count == WARN_AFTER:
            logger.warning("stream %s: frames of two sources under one name, one numbering its frames near seq %d "
                           "and the other near %d; the second's are dropped (health.shared_name_frames): give "
                           "each source a stream name of its own (tabow replay --stream, tabow camera --name)",
                           stream, followed, seq)

    def forget(self, stream: str) -> None:
        """The stream ended: its next frame starts a line afresh."""
        for table in (self._followed, self._left, self._swaps):
            table.pop(stream, None)

    def retain(self, streams: Collection[str]) -> None:
        """Forget every stream but ``streams`` (the live ones), so names that come and go hold no memory."""
        for table in (self._followed, self._left, self._swaps, self._dropped):
            for stream in [s for s in table if s not in streams]:
                del table[stream]
