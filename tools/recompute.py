"""A compiled from-scratch TA-BoW of one window: the bench's baseline of the same speed class as the live window.

The live engine updates each window's TA-BoW incrementally (:class:`tabow.engine.window.SlidingTABoW`, one
numba call per frame).  The batch encoder (:func:`tabow.models.encoding.ta_bow`) computes the same vector from
scratch, but with NumPy calls built for thousands of windows at once, so against one push it measures NumPy's
call overhead more than the incremental design.  This kernel is the from-scratch computation written as the
live window is, one compiled pass over the window's runs; ``tabow bench`` times it against the pushes.  It is
not part of the live path.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from tabow.models.adjacency import ADJACENCIES


@njit(cache=True, nogil=True)
def _from_scratch(codes, n_words, by_run, forward, backward, out):
    """Write the L1-normalised TA-BoW of ``codes`` into ``out``; ``forward`` and ``backward`` (w*w, zero on
    entry) are scratch, zero again on return."""
    out[:] = 0.0
    n = codes.size
    previous, previous_length = -1, 0
    i = 0
    while i < n:
        code = codes[i]
        j = i + 1
        while j < n and codes[j] == code:
            j += 1
        length = j - i
        out[3 * code + 1] += length
        if previous >= 0:
            k = previous * n_words + code
            forward[k] += length if by_run else 1
            backward[k] += previous_length if by_run else 1
            # Entries only grow in one pass, so a running maximum is the row's (column's) maximum.
            if forward[k] > out[3 * previous]:
                out[3 * previous] = forward[k]
            if backward[k] > out[3 * code + 2]:
                out[3 * code + 2] = backward[k]
        previous, previous_length = code, length
        i = j
    # Zero the entries this window touched (a window touches few of the w*w), ready for the next call.
    previous = -1
    i = 0
    while i < n:
        code = codes[i]
        if previous >= 0 and code != previous:
            forward[previous * n_words + code] = 0
            backward[previous * n_words + code] = 0
        previous = code
        i += 1
    total = 0.0
    for k in range(out.size):
        total += out[k]
    if total > 0:
        for k in range(out.size):
            out[k] /= total


class ScratchTABoW:
    """TA-BoW of a codeword window computed from scratch in one compiled pass, equal to the batch encoder's.

    Parameters
    ----------
    n_words : int
        Codebook size w.
    adjacency : {"run", "transition"}
        As :func:`tabow.models.encoding.ta_bow`.
    """

    def __init__(self, n_words: int, adjacency: str = "run") -> None:
        if int(n_words) < 1:
            raise ValueError(f"n_words must be >= 1, got {n_words}")
        if adjacency not in ADJACENCIES:
            raise ValueError(f"adjacency must be one of {ADJACENCIES}, got {adjacency!r}")
        self.n_words = int(n_words)
        self._by_run = adjacency == "run"
        self._forward = np.zeros(self.n_words * self.n_words, dtype=np.int64)
        self._backward = np.zeros(self.n_words * self.n_words, dtype=np.int64)

    def vector(self, codes: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The L1-normalised TA-BoW of ``codes`` (int64, each in ``[0, w)``, unchecked: the bench's own codes),
        written into ``out`` (3w float64) and returned."""
        _from_scratch(codes, self.n_words, self._by_run, self._forward, self._backward, out)
        return out
