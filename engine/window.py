"""The sliding window's TA-BoW, updated in O(w) per frame (DESIGN §5).

The window keeps its codeword sequence as runs (codeword, length) in a ring
buffer.  A frame entering or leaving changes at most one entry of the forward
matrix F and one of the backward matrix B, so only that entry's row maximum
(h^F) or column maximum (h^B) can change.  A rise updates the maximum at
once; a fall of the entry that held it only marks the row stale, and the
stale rows are rescanned (over w codewords each) when the vector is read, at
a decision, instead of on every frame.  The result equals, to the count, the
batch :func:`tabow.models.encoding.ta_bow` of the same frames.

All of a window's state is one int32 array, and push and read are numba
kernels over it: a frame touches a handful of integers, so the cost is the
call itself, and one array argument keeps that call cheap.  A push allocates
nothing.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from tabow.models.adjacency import ADJACENCIES


# State layout: six scalars (head, runs, frames; w, L, run adjacency, kept in the state so a
# kernel call passes one array), then F (w×w), B transposed (w×w; B^T[i, t] = B[t, i], so each
# h^B_i is a row maximum too), the counts [h1F, h1, h1B, ...] (3w), the stale flags of the F and
# B^T rows (w each), and the ring of runs: codes (L), then lengths (L).
_HEAD, _N_RUNS, _N_FRAMES, _N_WORDS, _LENGTH, _BY_RUN, _HEADER = range(7)


def _state_size(w: int, length: int) -> int:
    return _HEADER + 2 * w * w + 5 * w + 2 * length


@njit(cache=True, nogil=True, inline="always")
def _raise(state, matrix, counts, stale, k_counts, w, i, t, step):
    """Entry (i, t) of a row-max matrix grows by ``step``; the row's maximum follows at once."""
    k = matrix + i * w + t
    value = state[k] + step
    state[k] = value
    if value > state[k_counts]:
        # Above even a stale maximum (an upper bound): the row's true maximum.
        state[k_counts] = value
        state[stale + i] = 0


@njit(cache=True, nogil=True, inline="always")
def _lower(state, matrix, counts, stale, k_counts, w, i, t, step):
    """Entry (i, t) shrinks by ``step``; if it held the row's maximum, the row is rescanned at read."""
    k = matrix + i * w + t
    old = state[k]
    state[k] = old - step
    if old == state[k_counts]:
        state[stale + i] = 1


@njit(cache=True, nogil=True)
def _push(state, code):
    """Append ``code``; returns False (and changes nothing) when it is not a codeword."""
    w, length, by_run = state[_N_WORDS], state[_LENGTH], state[_BY_RUN] == 1
    if code < 0 or code >= w:
        return False
    forward = _HEADER
    backward = forward + w * w
    counts = backward + w * w
    stale_f = counts + 3 * w
    stale_b = stale_f + w
    run_code = stale_b + w
    run_len = run_code + length
    if state[_N_FRAMES] == length:
        _evict(state, w, length, by_run, forward, backward, counts, stale_f, stale_b, run_code, run_len)
    state[counts + 3 * code + 1] += 1
    state[_N_FRAMES] += 1
    head, n_runs = state[_HEAD], state[_N_RUNS]
    if n_runs > 0:
        last = (head + n_runs - 1) % length
        last_code = state[run_code + last]
        if last_code == code:
            state[run_len + last] += 1
            if n_runs > 1 and by_run:
                before = (last - 1) % length
                prev = state[run_code + before]
                _raise(state, forward, counts, stale_f, counts + 3 * prev, w, prev, code, 1)
            return True
        backward_step = state[run_len + last] if by_run else 1
        _raise(state, forward, counts, stale_f, counts + 3 * last_code, w, last_code, code, 1)
        _raise(state, backward, counts, stale_b, counts + 3 * code + 2, w, code, last_code, backward_step)
    slot = (head + n_runs) % length
    state[run_code + slot] = code
    state[run_len + slot] = 1
    state[_N_RUNS] = n_runs + 1
    return True


@njit(cache=True, nogil=True)
def _evict(state, w, length, by_run, forward, backward, counts, stale_f, stale_b, run_code, run_len):
    first = state[_HEAD]
    first_code = state[run_code + first]
    state[counts + 3 * first_code + 1] -= 1
    state[_N_FRAMES] -= 1
    state[run_len + first] -= 1
    removed = state[run_len + first] == 0
    if state[_N_RUNS] > 1:
        second = (first + 1) % length
        second_code = state[run_code + second]
        k_forward = counts + 3 * first_code
        k_backward = counts + 3 * second_code + 2
        if by_run:
            _lower(state, backward, counts, stale_b, k_backward, w, second_code, first_code, 1)
            if removed:
                _lower(state, forward, counts, stale_f, k_forward, w, first_code, second_code,
                       state[run_len + second])
        elif removed:
            _lower(state, forward, counts, stale_f, k_forward, w, first_code, second_code, 1)
            _lower(state, backward, counts, stale_b, k_backward, w, second_code, first_code, 1)
    if removed:
        state[_HEAD] = (first + 1) % length
        state[_N_RUNS] -= 1


@njit(cache=True, nogil=True)
def _read(state, normalize, out):
    """Rescan stale rows, then write the counts (L1-normalised if asked) into ``out``."""
    w = state[_N_WORDS]
    forward = _HEADER
    backward = forward + w * w
    counts = backward + w * w
    stale_f = counts + 3 * w
    stale_b = stale_f + w
    for i in range(w):
        for stale, matrix, column in ((stale_f, forward, 0), (stale_b, backward, 2)):
            if state[stale + i]:
                best = 0
                row = matrix + i * w
                for t in range(w):
                    if state[row + t] > best:
                        best = state[row + t]
                state[counts + 3 * i + column] = best
                state[stale + i] = 0
    total = 0
    for k in range(3 * w):
        total += state[counts + k]
    divisor = float(total) if normalize and total > 0 else 1.0
    for k in range(3 * w):
        out[k] = state[counts + k] / divisor


class SlidingTABoW:
    """TA-BoW counts of the last ``length`` codewords of a stream.

    Parameters
    ----------
    n_words : int
        Codebook size w; codewords are integers in ``[0, w)``.
    length : int
        Window length in frames (>= 1).
    adjacency : {"run", "transition"}
        ``"run"``: F and B count the frames of the adjacent run (the paper);
        ``"transition"``: they count each run boundary once.
    """

    def __init__(self, n_words: int, length: int, adjacency: str = "run") -> None:
        if int(n_words) < 1:
            raise ValueError(f"n_words must be >= 1, got {n_words}")
        if int(length) < 1:
            raise ValueError(f"window length must be >= 1 frame, got {length}")
        if adjacency not in ADJACENCIES:
            raise ValueError(f"adjacency must be one of {ADJACENCIES}, got {adjacency!r}")
        self.n_words = int(n_words)
        self.length = int(length)
        self.adjacency = adjacency
        self._by_run = adjacency == "run"
        self._state = np.zeros(_state_size(self.n_words, self.length), dtype=np.int32)
        self._state[[_N_WORDS, _LENGTH, _BY_RUN]] = self.n_words, self.length, self._by_run

    def __len__(self) -> int:
        return int(self._state[_N_FRAMES])

    @property
    def full(self) -> bool:
        """True once the window holds ``length`` frames."""
        return self._state[_N_FRAMES] == self.length

    @property
    def nbytes(self) -> int:
        """Memory held by the window's state."""
        return self._state.nbytes

    def clear(self) -> None:
        """Empty the window."""
        self._state[:_N_WORDS] = 0
        self._state[_HEADER:] = 0

    def push(self, codeword: int) -> None:
        """Append one frame's codeword, evicting the oldest frame when the window is full."""
        if not _push(self._state, codeword):
            raise ValueError(f"codeword {codeword} outside [0, {self.n_words})")

    def vector(self, normalize: bool = True, out: np.ndarray | None = None) -> np.ndarray:
        """The window's TA-BoW.

        Parameters
        ----------
        normalize : bool
            L1-normalise (an empty window stays all zeros).
        out : ndarray, shape (3w,), float64, optional
            Where to write the result.

        Returns
        -------
        ndarray, shape (3w,), float64
            ``[h1F, h1, h1B, ..., hwF, hw, hwB]``.
        """
        shape = (3 * self.n_words,)
        if out is None:
            out = np.empty(shape, dtype=np.float64)
        elif out.shape != shape or out.dtype != np.float64:
            raise ValueError(f"out has shape {out.shape} and dtype {out.dtype}, expected {shape} float64")
        _read(self._state, normalize, out)
        return out
