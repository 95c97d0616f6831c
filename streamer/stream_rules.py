"""How a receiver reads a stream's seq, frame rate and clock: the rules the live engine follows and a recording's
conversion to clips follows alike (one place, as the engine sits above the streamer)."""

import numpy as np

# How far behind the newest seq a frame may come and still be a late frame of the same source (out of order:
# counted and dropped by its stream) rather than a restarted source's (which ends the stream): a quarter of a
# second at 120 Hz.  A source restarted before it sent this many frames is taken for one out of order until
# its seqs pass the old ones.
REORDER_FRAMES = 30

# A frame rate further than RATE_CHANGE from the windows' rebuilds them once it has held for RATE_SETTLE
# frames in a row: a source that works its rate out from arrival times jitters, and rebuilding on every
# jittered frame emptied the windows each time.
RATE_CHANGE = 0.10
RATE_SETTLE = 10

# A clock t that runs over CLOCK_FAST times faster than seq at the stated frame rate is not in seconds: a
# source sending milliseconds (a Kinect bridge's, JavaScript's Date.now()), microseconds or 100 ns ticks.
# Its streams are timed by seq and rate instead, as a clock that stands still is.  A source whose clock is
# in seconds would have to deliver under a twentieth of the rate it states to trip it.
CLOCK_FAST = 20.0


def clock_scale(t: np.ndarray, seq: np.ndarray, fps: np.ndarray) -> float:
    """Units of ``t`` per second of a stream's frames ``(T,)``: 1, or where ``t`` runs over CLOCK_FAST times
    faster than ``seq`` at ``fps``, the median of that ratio over the steps where both move on."""
    dt, dseq = np.diff(np.asarray(t, np.float64)), np.diff(np.asarray(seq, np.float64))
    steps = (dseq > 0) & (dt > 0)
    if not steps.any():
        return 1.0
    ratio = float(np.median(dt[steps] * np.asarray(fps, np.float64)[1:][steps] / dseq[steps]))
    return ratio if ratio > CLOCK_FAST else 1.0
