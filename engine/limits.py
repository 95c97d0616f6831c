"""Resource limits of the recognition server: what one peer or one stream may cost.

Exceeding a limit rejects the message (counted under the limit's reason and
logged) and never stops the server.
"""

from __future__ import annotations

from dataclasses import dataclass

# ZeroMQ itself drops a peer's connection for a message this many times the
# decoder's cap, so an absurd message is never buffered whole.
SOCKET_CAP_FACTOR = 16
# A window's state (engine.window): a header of 6, two w×w matrices, five w-vectors and two run arrays of
# its length, all int32.
_WINDOW_HEADER = 6
_INT32 = 4
_DEQUE_ENTRY = 16


@dataclass(frozen=True)
class ServerLimits:
    """Configurable bounds, with defaults safe for a small machine.

    Attributes
    ----------
    max_message_bytes : int
        Longest frame message decoded (a 33-joint frame is under 1 KiB);
        longer ones are rejected as ``too-large``.  ZeroMQ disconnects a
        peer sending more than ``SOCKET_CAP_FACTOR`` times this.
    max_streams : int
        Live streams at once; frames of further streams are rejected as
        ``stream-limit`` until one ends or expires.
    max_window_bytes : int
        Memory one stream's sliding windows may take (it grows with the
        codebook size and the frame rate a stream claims); frames needing
        more are rejected as ``window-memory``.
    """

    max_message_bytes: int = 64 * 1024
    max_streams: int = 32
    max_window_bytes: int = 8 * 1024 * 1024

    def __post_init__(self) -> None:
        for name in ("max_message_bytes", "max_streams", "max_window_bytes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    @property
    def socket_max_bytes(self) -> int:
        return self.max_message_bytes * SOCKET_CAP_FACTOR


def window_bytes(n_words: int, window_lengths_s: tuple[float, ...], fps: float) -> int:
    """Memory of one stream's windows at ``fps``.

    Each window's state (:class:`~tabow.engine.window.SlidingTABoW`) is two w×w int32 matrices, five
    w-vectors and two run arrays of its length; the stream keeps two deques (codes and seqs, about 16 bytes
    an entry) as long as its longest window.
    """
    lengths = [max(1, round(s * fps)) for s in window_lengths_s]
    states = sum(_WINDOW_HEADER + 2 * n_words * n_words + 5 * n_words + 2 * n for n in lengths)
    return states * _INT32 + 2 * _DEQUE_ENTRY * max(lengths)
