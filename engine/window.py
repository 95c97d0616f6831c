"""The sliding window's TA-BoW, updated in O(w) per frame (DESIGN §5).

The window keeps its codeword sequence as runs (codeword, length) in a ring
buffer.  A frame entering or leaving changes at most one entry of the forward
matrix F and one of the backward matrix B, so only that entry's row maximum
(h^F) or column maximum (h^B) can change.  A rise updates the maximum at
once; a fall of the entry that held it only marks the row stale, and the
stale rows are rescanned (over w codewords each, in one array operation)
when the vector is read, at a decision, instead of on every frame.  The result equals, to
the count, the batch :func:`tabow.models.encoding.ta_bow` of the same frames.

The counts live in ``array('q')`` buffers: a frame touches a handful of
scalars, and indexing an ``array`` costs a fraction of indexing a NumPy array
(no scalar objects are boxed), while NumPy views of the same memory serve the
stale row maxima and the vector read at a decision.  A push allocates no array.
"""

from __future__ import annotations

from array import array

import numpy as np

ADJACENCIES = ("run", "transition")


def _int_buffer(n: int) -> tuple[array, np.ndarray]:
    """A zeroed int64 buffer and a NumPy view sharing its memory."""
    buffer = array("q", bytes(8 * n))
    return buffer, np.frombuffer(buffer, dtype=np.int64)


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
        w = self.n_words
        # F[i, t] at i*w + t; B stored transposed, B^T[i, t] = B[t, i], so each h^B_i is a row max too.
        self._forward, forward = _int_buffer(w * w)
        self._backward_t, backward_t = _int_buffer(w * w)
        self._forward_rows = forward.reshape(w, w)
        self._backward_rows = backward_t.reshape(w, w)
        # Entry 3i + k: k = 0 h^F_i, 1 h_i, 2 h^B_i, so the buffer is already [h1F, h1, h1B, ...].
        self._counts, self._counts_view = _int_buffer(3 * w)
        self._stale_forward, self._stale_forward_view = _int_buffer(w)
        self._stale_backward, self._stale_backward_view = _int_buffer(w)
        self._run_code = array("q", bytes(8 * self.length))
        self._run_len = array("q", bytes(8 * self.length))
        self._head = 0
        self._n_runs = 0
        self._n_frames = 0

    def __len__(self) -> int:
        return self._n_frames

    @property
    def full(self) -> bool:
        """True once the window holds ``length`` frames."""
        return self._n_frames == self.length

    def clear(self) -> None:
        """Empty the window."""
        self._forward_rows[...] = 0
        self._backward_rows[...] = 0
        self._counts_view[...] = 0
        self._stale_forward_view[...] = 0
        self._stale_backward_view[...] = 0
        self._head = 0
        self._n_runs = 0
        self._n_frames = 0

    def push(self, codeword: int) -> None:
        """Append one frame's codeword, evicting the oldest frame when the window is full."""
        code = int(codeword)
        if not 0 <= code < self.n_words:
            raise ValueError(f"codeword {codeword} outside [0, {self.n_words})")
        if self._n_frames == self.length:
            self._evict()
        self._append(code)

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
        self._refresh_maxima()
        flat = self._counts_view
        if out is None:
            out = np.empty(flat.shape, dtype=np.float64)
        elif out.shape != flat.shape:
            raise ValueError(f"out has shape {out.shape}, expected {flat.shape}")
        out[...] = flat
        if normalize:
            total = flat.sum()
            if total > 0:
                out /= total
        return out

    def _refresh_maxima(self) -> None:
        """Rescan the rows whose maximum entry fell since the last read."""
        for stale, rows, column in ((self._stale_forward_view, self._forward_rows, 0),
                                    (self._stale_backward_view, self._backward_rows, 2)):
            rows_to_scan = np.flatnonzero(stale)
            if rows_to_scan.size:
                self._counts_view[3 * rows_to_scan + column] = rows[rows_to_scan].max(axis=1)
                stale[...] = 0

    def _append(self, code: int) -> None:
        self._counts[3 * code + 1] += 1
        self._n_frames += 1
        n_runs = self._n_runs
        if n_runs == 0:
            self._start_run(code)
            return
        last = (self._head + n_runs - 1) % self.length
        last_code = self._run_code[last]
        if last_code == code:
            self._run_len[last] += 1
            if n_runs > 1 and self._by_run:
                self._raise_forward(self._run_code[last - 1], code, 1)  # index -1 wraps like the ring
            return
        backward_step = self._run_len[last] if self._by_run else 1
        self._start_run(code)
        self._raise_forward(last_code, code, 1)
        self._raise_backward(last_code, code, backward_step)

    def _evict(self) -> None:
        first = self._head
        first_code = self._run_code[first]
        self._counts[3 * first_code + 1] -= 1
        self._n_frames -= 1
        self._run_len[first] -= 1
        removed = self._run_len[first] == 0
        if self._n_runs > 1:
            second = (first + 1) % self.length
            second_code = self._run_code[second]
            if self._by_run:
                self._lower_backward(first_code, second_code, 1)
                if removed:
                    self._lower_forward(first_code, second_code, self._run_len[second])
            elif removed:
                self._lower_forward(first_code, second_code, 1)
                self._lower_backward(first_code, second_code, 1)
        if removed:
            self._head = (first + 1) % self.length
            self._n_runs -= 1

    def _start_run(self, code: int) -> None:
        slot = (self._head + self._n_runs) % self.length
        self._run_code[slot] = code
        self._run_len[slot] = 1
        self._n_runs += 1

    def _raise_forward(self, i: int, t: int, step: int) -> None:
        k = i * self.n_words + t
        value = self._forward[k] + step
        self._forward[k] = value
        if value > self._counts[3 * i]:
            # Above even a stale maximum (an upper bound): the row's true maximum.
            self._counts[3 * i] = value
            self._stale_forward[i] = 0

    def _raise_backward(self, t: int, i: int, step: int) -> None:
        k = i * self.n_words + t
        value = self._backward_t[k] + step
        self._backward_t[k] = value
        if value > self._counts[3 * i + 2]:
            self._counts[3 * i + 2] = value
            self._stale_backward[i] = 0

    def _lower_forward(self, i: int, t: int, step: int) -> None:
        k = i * self.n_words + t
        old = self._forward[k]
        self._forward[k] = old - step
        if old == self._counts[3 * i]:
            self._stale_forward[i] = 1

    def _lower_backward(self, t: int, i: int, step: int) -> None:
        k = i * self.n_words + t
        old = self._backward_t[k]
        self._backward_t[k] = old - step
        if old == self._counts[3 * i + 2]:
            self._stale_backward[i] = 1
