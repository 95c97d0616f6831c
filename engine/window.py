"""The sliding window's TA-BoW, updated in O(w) per frame (DESIGN §5).

The window keeps its codeword sequence as runs (codeword, length) in a ring
buffer.  A frame entering or leaving changes at most one entry of the forward
matrix F and one of the backward matrix B, so only that entry's row maximum
(h^F) or column maximum (h^B) can change; it is recomputed over w codewords
only when the entry that held the maximum decreases.  The result equals, to
the count, the batch :func:`tabow.models.encoding.ta_bow` of the same frames.
"""

from __future__ import annotations

from array import array

import numpy as np

ADJACENCIES = ("run", "transition")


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
        w = self.n_words
        self._forward = np.zeros((w, w), dtype=np.int64)
        # Stored transposed, B^T[i, t] = B[t, i], so each h^B_i is a contiguous row max.
        self._backward_t = np.zeros((w, w), dtype=np.int64)
        self._forward_rows = list(self._forward)
        self._backward_rows = list(self._backward_t)
        # Columns: h^F, h, h^B, so ravel() is already [h1F, h1, h1B, ...].
        self._counts = np.zeros((w, 3), dtype=np.int64)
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
        self._forward[...] = 0
        self._backward_t[...] = 0
        self._counts[...] = 0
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
        flat = self._counts.reshape(-1)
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

    def _append(self, code: int) -> None:
        counts = self._counts
        counts[code, 1] += 1
        self._n_frames += 1
        if self._n_runs == 0:
            self._start_run(code)
            return
        last = self._slot(self._n_runs - 1)
        last_code = self._run_code[last]
        if last_code == code:
            self._run_len[last] += 1
            if self._n_runs > 1 and self.adjacency == "run":
                self._raise_forward(self._run_code[self._slot(self._n_runs - 2)], code, 1)
            return
        backward_step = 1 if self.adjacency == "transition" else self._run_len[last]
        self._start_run(code)
        self._raise_forward(last_code, code, 1)
        self._raise_backward(last_code, code, backward_step)

    def _evict(self) -> None:
        first = self._head
        first_code = self._run_code[first]
        self._counts[first_code, 1] -= 1
        self._n_frames -= 1
        self._run_len[first] -= 1
        removed = self._run_len[first] == 0
        if self._n_runs > 1:
            second = self._slot(1)
            second_code = self._run_code[second]
            if self.adjacency == "run":
                self._lower_backward(first_code, second_code, 1)
                if removed:
                    self._lower_forward(first_code, second_code, self._run_len[second])
            elif removed:
                self._lower_forward(first_code, second_code, 1)
                self._lower_backward(first_code, second_code, 1)
        if removed:
            self._head = (self._head + 1) % self.length
            self._n_runs -= 1

    def _slot(self, k: int) -> int:
        """Ring-buffer index of the k-th run of the window (0 = oldest)."""
        return (self._head + k) % self.length

    def _start_run(self, code: int) -> None:
        slot = self._slot(self._n_runs)
        self._run_code[slot] = code
        self._run_len[slot] = 1
        self._n_runs += 1

    def _raise_forward(self, i: int, t: int, step: int) -> None:
        value = self._forward[i, t] + step
        self._forward[i, t] = value
        if value > self._counts[i, 0]:
            self._counts[i, 0] = value

    def _raise_backward(self, t: int, i: int, step: int) -> None:
        value = self._backward_t[i, t] + step
        self._backward_t[i, t] = value
        if value > self._counts[i, 2]:
            self._counts[i, 2] = value

    def _lower_forward(self, i: int, t: int, step: int) -> None:
        old = self._forward[i, t]
        self._forward[i, t] = old - step
        if old == self._counts[i, 0]:
            self._counts[i, 0] = self._forward_rows[i].max()

    def _lower_backward(self, t: int, i: int, step: int) -> None:
        old = self._backward_t[i, t]
        self._backward_t[i, t] = old - step
        if old == self._counts[i, 2]:
            self._counts[i, 2] = self._backward_rows[i].max()
