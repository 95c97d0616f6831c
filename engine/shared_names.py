"""Two sources publishing under one stream name, told apart by their sequence numbers.

A camera started twice under one ``--name``, or two replays given one ``--stream``, interleave frames whose
``seq`` follow two lines.  To the stream each frame of the other line looked like its source restarting (seq
back) or dropping thousands of frames (seq forward): it started afresh at every frame, decided nothing and
counted the jumps as dropped frames, and neither source's results came.  A frame that continues the line its
stream jumped away from less than ``HOLD_S`` before is the other source's: it is dropped and counted, so the
line the stream follows keeps its results, and the name is warned of.
"""

from __future__ import annotations

import logging
from collections.abc import Collection

from tabow.streamer.stream_rules import REORDER_FRAMES

logger = logging.getLogger(__name__)

# A line's next frame may come this many seqs on (frames dropped on the way) and still continue it.
STEP_FRAMES = 240
# How long a line left by a jump may come back as another source's.
HOLD_S = 2.0
# A late frame of a restarted source's old line is dropped as well, but a name is warned of only when
# more of the other line come.
WARN_AFTER = 3


class SharedNames:
    """Per stream, the seq line its frames follow and the one it last jumped away from.

    One owner: the server's loop calls :meth:`is_other_source` on every frame and end of stream before the
    engine sees it, and :meth:`retain` as streams expire.
    """

    def __init__(self) -> None:
        self._line: dict[str, int] = {}
        self._left: dict[str, tuple[int, float]] = {}
        self._dropped: dict[str, int] = {}
        self.dropped = 0

    def is_other_source(self, stream: str, seq: int, now: float) -> bool:
        """Whether the frame (or end of stream) ``seq`` of ``stream``, arriving at ``now``, is another
        source's: it continues the line the stream left less than ``HOLD_S`` before, not the one it follows."""
        line = self._line.get(stream)
        if line is None or _continues(line, seq):
            self._line[stream] = seq if line is None else max(line, seq)
            return False
        left = self._left.get(stream)
        if left is not None and now - left[1] < HOLD_S and _continues(left[0], seq):
            self._left[stream] = (max(left[0], seq), now)
            self._count(stream, line, seq)
            return True
        self._left[stream] = (line, now)  # a restart, or another source's first frame
        self._line[stream] = seq
        return False

    def _count(self, stream: str, line: int, seq: int) -> None:
        self.dropped += 1
        count = self._dropped[stream] = self._dropped.get(stream, 0) + 1
        if count == WARN_AFTER:
            logger.warning("stream %s: frames of two sources under one name, one numbering its frames near seq %d "
                           "and the other near %d; the second's are dropped (health.shared_name_frames): give "
                           "each source a stream name of its own (tabow replay --stream, tabow camera --name)",
                           stream, line, seq)

    def forget(self, stream: str) -> None:
        """The stream ended: its next frame starts a line afresh."""
        self._line.pop(stream, None)
        self._left.pop(stream, None)

    def retain(self, streams: Collection[str]) -> None:
        """Forget every stream but ``streams`` (the live ones), so names that come and go hold no memory."""
        for table in (self._line, self._left, self._dropped):
            for stream in [s for s in table if s not in streams]:
                del table[stream]


def _continues(line: int, seq: int) -> bool:
    """Whether ``seq`` follows a line whose newest frame is ``line``: out of order by at most
    ``REORDER_FRAMES``, or at most ``STEP_FRAMES`` on."""
    return line - REORDER_FRAMES <= seq <= line + STEP_FRAMES
