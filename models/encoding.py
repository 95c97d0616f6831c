"""BoW and TA-BoW histograms of codeword sequences (DESIGN §4 step 6, paper eq. 5–11).

A codeword sequence is collapsed into runs ``(c_k, len_k)`` with adjacent runs
differing.  With ``h_i`` the frames of codeword ``i``:

* forward matrix ``F[i, t] = Σ_k [c_k = i, c_{k+1} = t] len_{k+1}``,
* backward matrix ``B[t, i] = Σ_k [c_k = t, c_{k+1} = i] len_k``,
* ``h_i^F = max_t F[i, t]`` and ``h_i^B = max_t B[t, i]``,

and TA-BoW is ``[h_1^F, h_1, h_1^B, h_2^F, …]``.  With
``adjacency="transition"`` every run boundary counts once instead of the
frames of the adjacent run.

The batch routine handles many sequences in one pass of array operations
(sequence id folded into the pair keys), because evaluation encodes ~10^5
sliding windows.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin, clone
from sklearn.utils.validation import check_is_fitted

from tabow.streamer.clip import Clip

from .adjacency import ADJACENCIES
from .codebook import Codebook
from .frames import FrameFeaturizer

KINDS = ("ta-bow", "bow")


def _check_adjacency(adjacency: str) -> None:
    if adjacency not in ADJACENCIES:
        raise ValueError(f"adjacency must be one of {ADJACENCIES}, got {adjacency!r}")


def _as_codewords(codewords: np.ndarray, n_words: int, what: str = "codewords") -> np.ndarray:
    """Validated 1-D integer codeword array."""
    arr = np.asarray(codewords)
    if arr.ndim != 1:
        raise ValueError(f"{what} must be 1-D, got shape {arr.shape}")
    if arr.size == 0:
        return arr.astype(np.int64)
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{what} must be integers, got dtype {arr.dtype}")
    bad = np.flatnonzero((arr < 0) | (arr >= n_words))
    if bad.size:
        raise ValueError(
            f"{what}[{bad[0]}] = {arr[bad[0]]} is outside [0, {n_words}) ({bad.size} such entries)"
        )
    return arr.astype(np.int64, copy=False)


def _runs(flat: np.ndarray, seq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs of equal codewords that do not cross sequence boundaries: (codeword, length, sequence id)."""
    boundary = (np.diff(flat) != 0) | (np.diff(seq) != 0)
    starts = np.concatenate(([0], np.flatnonzero(boundary) + 1))
    lengths = np.diff(np.append(starts, flat.size))
    return flat[starts], lengths, seq[starts]


def _flat_codewords(arrays: list[np.ndarray], n_words: int) -> np.ndarray:
    """All sequences concatenated, validated in one pass (not one per window); errors name the sequence."""
    bad_shape = next((k for k, a in enumerate(arrays) if a.ndim != 1), None)
    if bad_shape is not None:
        raise ValueError(f"codeword sequence {bad_shape} must be 1-D, got shape {arrays[bad_shape].shape}")
    flat = np.concatenate([a for a in arrays if a.size])
    try:
        return _as_codewords(flat, n_words)
    except ValueError:
        for k, a in enumerate(arrays):  # slow path, only to name the offending sequence
            _as_codewords(a, n_words, f"codeword sequence {k}")
        raise


def _batch_parts(
    seqs: Sequence[np.ndarray], n_words: int, adjacency: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-sequence h, h^F, h^B, each (n, n_words) float64."""
    _check_adjacency(adjacency)
    if n_words < 1:
        raise ValueError(f"n_words must be >= 1, got {n_words}")
    arrays = [np.asarray(s) for s in seqs]
    n, w = len(arrays), n_words
    h = np.zeros(n * w)
    h_f = np.zeros(n * w)
    h_b = np.zeros(n * w)
    sizes = np.fromiter((a.size for a in arrays), dtype=np.int64, count=n)
    if sizes.sum() == 0:
        return h.reshape(n, w), h_f.reshape(n, w), h_b.reshape(n, w)
    flat = _flat_codewords(arrays, n_words)
    seq = np.repeat(np.arange(n, dtype=np.int64), sizes)
    h += np.bincount(seq * w + flat, minlength=n * w)
    code, length, run_seq = _runs(flat, seq)
    k = np.flatnonzero(run_seq[:-1] == run_seq[1:])
    if k.size:
        first, second, s = code[k], code[k + 1], run_seq[k]
        if adjacency == "run":
            forward_w, backward_w = length[k + 1], length[k]
        else:
            forward_w = backward_w = np.ones(k.size)
        # F and B share the (sequence, first, second) pair keys; sum duplicates, then take maxima.
        keys, inverse = np.unique((s * w + first) * w + second, return_inverse=True)
        forward = np.bincount(inverse, weights=forward_w)
        backward = np.bincount(inverse, weights=backward_w)
        np.maximum.at(h_f, keys // w, forward)
        np.maximum.at(h_b, (keys // (w * w)) * w + keys % w, backward)
    return h.reshape(n, w), h_f.reshape(n, w), h_b.reshape(n, w)


def _l1(x: np.ndarray) -> np.ndarray:
    """Row-wise L1 normalisation; all-zero rows stay zero."""
    total = x.sum(axis=1, keepdims=True)
    return np.divide(x, total, out=np.zeros_like(x), where=total > 0)


def encode_codewords(
    codeword_seqs: Sequence[np.ndarray],
    n_words: int,
    kind: str = "ta-bow",
    adjacency: str = "run",
    normalize: bool = True,
) -> np.ndarray:
    """Encode many codeword sequences at once.

    Parameters
    ----------
    codeword_seqs : sequence of 1-D int arrays
        Codeword sequences in time order (any lengths, empty allowed).
    n_words : int
        Codebook size w.
    kind : {"ta-bow", "bow"}
    adjacency : {"run", "transition"}
        TA-BoW adjacency weighting (ignored for BoW).
    normalize : bool
        L1-normalise each vector.

    Returns
    -------
    ndarray, shape (n, 3 * n_words) for TA-BoW or (n, n_words) for BoW, float64
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    h, h_f, h_b = _batch_parts(codeword_seqs, n_words, adjacency)
    if kind == "bow":
        out = h
    else:
        out = np.stack([h_f, h, h_b], axis=2).reshape(len(h), 3 * n_words)
    return _l1(out) if normalize else out


def ta_bow(codewords: np.ndarray, n_words: int, adjacency: str = "run", normalize: bool = True) -> np.ndarray:
    """TA-BoW vector of one codeword sequence.

    Parameters
    ----------
    codewords : ndarray, shape (T,), int
        Codewords in time order, each in ``[0, n_words)``.
    n_words : int
    adjacency : {"run", "transition"}
    normalize : bool
        L1-normalise over all 3w values (an all-zero vector stays zero).

    Returns
    -------
    ndarray, shape (3 * n_words,), float64
        ``[h_1^F, h_1, h_1^B, h_2^F, …]``.
    """
    return encode_codewords([codewords], n_words, "ta-bow", adjacency, normalize)[0]


def bow(codewords: np.ndarray, n_words: int, normalize: bool = True) -> np.ndarray:
    """Bag-of-words histogram of one codeword sequence, shape (n_words,), float64."""
    return encode_codewords([codewords], n_words, "bow", "run", normalize)[0]


def ta_bow_raw_matrices(
    codewords: np.ndarray, n_words: int, adjacency: str = "run"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unnormalised ingredients of TA-BoW, for checking incremental implementations.

    Returns
    -------
    h : ndarray, shape (n_words,)
        Frames per codeword.
    F : ndarray, shape (n_words, n_words)
        Forward matrix, ``F[i, t]``.
    B : ndarray, shape (n_words, n_words)
        Backward matrix, ``B[t, i]``.
    """
    _check_adjacency(adjacency)
    arr = _as_codewords(codewords, n_words)
    h = np.bincount(arr, minlength=n_words).astype(np.float64)
    forward = np.zeros((n_words, n_words))
    backward = np.zeros((n_words, n_words))
    if arr.size:
        code, length, _ = _runs(arr, np.zeros_like(arr))
        first, second = code[:-1], code[1:]
        if adjacency == "run":
            np.add.at(forward, (first, second), length[1:])
            np.add.at(backward, (first, second), length[:-1])
        else:
            np.add.at(forward, (first, second), 1.0)
            np.add.at(backward, (first, second), 1.0)
    return h, forward, backward


class ClipEncoder(TransformerMixin, BaseEstimator):
    """Clips → BoW or TA-BoW vectors: frame features, a k-means codebook, then the histogram.

    Works as the first step of a :class:`sklearn.pipeline.Pipeline` whose X is a list of :class:`Clip`.

    Parameters
    ----------
    featurizer : FrameFeaturizer or None
        Template of the frame pipeline (cloned on fit); None uses ``FrameFeaturizer(random_state=random_state)``,
        at its defaults.  A given featurizer's parameters are reachable as ``featurizer__<name>``
        (``get_params``, ``set_params``, a grid search); to search them, give one, e.g.
        ``ClipEncoder(FrameFeaturizer())``: with None there is no estimator to set them on, and ``set_params``
        refuses them.
    n_words : int
        Codebook size w.
    kind : {"ta-bow", "bow"}
    adjacency : {"run", "transition"}
    random_state : int or None
        Seeds the codebook (and the default featurizer).

    Attributes
    ----------
    featurizer_ : FrameFeaturizer
    codebook_ : Codebook
    """

    def __init__(
        self,
        featurizer: FrameFeaturizer | None = None,
        n_words: int = 50,
        kind: str = "ta-bow",
        adjacency: str = "run",
        random_state: int | None = 0,
    ):
        self.featurizer = featurizer
        self.n_words = n_words
        self.kind = kind
        self.adjacency = adjacency
        self.random_state = random_state

    def set_params(self, **params: Any) -> "ClipEncoder":
        """As :meth:`sklearn.base.BaseEstimator.set_params`; ``featurizer__<name>`` needs a featurizer given.

        Raises
        ------
        ValueError
            For ``featurizer__<name>`` while ``featurizer`` is None and not given with them.
        """
        nested = sorted(key for key in params if key.startswith("featurizer__"))
        if nested and params.get("featurizer", self.featurizer) is None:
            raise ValueError(f"ClipEncoder.set_params: {', '.join(nested)} set a featurizer's parameters, and this "
                             "encoder has none (featurizer=None uses FrameFeaturizer's defaults); give one, e.g. "
                             "ClipEncoder(featurizer=FrameFeaturizer())")
        return super().set_params(**params)

    def fit(self, clips: Sequence[Clip], y=None):
        """Fit the frame features and the codebook on the usable frames of ``clips``."""
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        _check_adjacency(self.adjacency)
        template = self.featurizer if self.featurizer is not None else FrameFeaturizer(random_state=self.random_state)
        self.featurizer_ = clone(template).fit(clips)
        frames = np.concatenate(self.featurizer_.transform(clips))
        self.codebook_ = Codebook(n_words=self.n_words, random_state=self.random_state).fit(frames)
        return self

    def codewords(self, clips: Sequence[Clip]) -> list[np.ndarray]:
        """Codeword sequence of each clip's usable frames, each (T_valid_i,) int64."""
        check_is_fitted(self, "codebook_")
        return [self.codebook_.predict(f) if len(f) else np.zeros(0, np.int64)
                for f in self.featurizer_.transform(clips)]

    def transform(self, clips: Sequence[Clip]) -> np.ndarray:
        """L1-normalised vectors, shape (n_clips, 3 * n_words) for TA-BoW or (n_clips, n_words) for BoW."""
        return encode_codewords(self.codewords(clips), self.n_words, self.kind, self.adjacency)
