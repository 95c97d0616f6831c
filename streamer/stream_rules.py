"""How a receiver reads a stream's seq and frame rate: the rules the live engine follows and a recording's
conversion to clips follows alike (one place, as the engine sits above the streamer)."""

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
