"""The incremental window's TA-BoW equals the batch TA-BoW of the same frames at every step."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import pdist
from sklearn.cluster import KMeans

from tabow.engine.window import SlidingTABoW
from tabow.models.adjacency import ADJACENCIES
from tabow.models.encoding import ta_bow


def assert_matches_batch_at_every_step(codewords, n_words: int, length: int, adjacency: str) -> None:
    window = SlidingTABoW(n_words, length, adjacency)
    recent = np.zeros(0, dtype=np.int64)
    for step, code in enumerate(codewords):
        window.push(code)
        recent = np.asarray(codewords[max(0, step + 1 - length): step + 1], dtype=np.int64)
        expected = ta_bow(recent, n_words, adjacency, normalize=False)
        got = window.vector(normalize=False)
        assert np.array_equal(got, expected), f"step {step}: {got} != {expected}"
        assert len(window) == len(recent)
    np.testing.assert_array_equal(window.vector(), ta_bow(recent, n_words, adjacency))


@settings(max_examples=150, deadline=None)
@given(
    data=st.data(),
    n_words=st.integers(1, 6),
    length=st.integers(1, 12),
    adjacency=st.sampled_from(ADJACENCIES),
)
def test_window_equals_batch_on_arbitrary_sequences(data, n_words, length, adjacency):
    codewords = data.draw(st.lists(st.integers(0, n_words - 1), max_size=40))
    assert_matches_batch_at_every_step(codewords, n_words, length, adjacency)


@pytest.mark.parametrize("adjacency", ADJACENCIES)
@pytest.mark.parametrize("length", [1, 2, 3, 7, 30, 500])
def test_window_equals_batch_on_seeded_sticky_sequences(adjacency, length):
    rng = np.random.default_rng(length)
    n_words = 9
    # Sticky sequences have long runs, like real codewords at 30-120 fps.
    changes = rng.random(400) < 0.3
    codewords = np.where(changes, rng.integers(0, n_words, 400), -1)
    codewords[0] = 0
    for i in range(1, len(codewords)):
        if codewords[i] < 0:
            codewords[i] = codewords[i - 1]
    assert_matches_batch_at_every_step(codewords.tolist(), n_words, length, adjacency)


def read_msr_positions(path) -> np.ndarray:
    """(T, 20, 3) positions of one MSR-Action3D skeleton file, all-zero frames dropped."""
    rows = np.loadtxt(path, dtype=np.float64)
    frames = rows.reshape(-1, 20, 4)[:, :, :3]
    return frames[np.abs(frames).sum(axis=(1, 2)) > 0]


@pytest.mark.data
@pytest.mark.parametrize("adjacency", ADJACENCIES)
def test_window_equals_batch_on_real_msr_codewords(msr_dir, adjacency):
    clips = [read_msr_positions(msr_dir / f"a{a:02d}_s01_e01_skeleton3D.txt") for a in (2, 6, 14)]
    positions = np.concatenate(clips)
    features = np.stack([pdist(frame) for frame in positions])
    n_words = 12
    codewords = KMeans(n_words, n_init=1, random_state=0).fit_predict(features).tolist()
    for length in (1, 2, 15, 30, 45):
        assert_matches_batch_at_every_step(codewords, n_words, length, adjacency)


def test_vector_writes_into_out_and_clear_empties():
    window = SlidingTABoW(3, 4)
    for code in (0, 0, 1, 2, 2, 1):
        window.push(code)
    out = np.full(9, np.nan)
    assert window.vector(out=out) is out
    assert out.sum() == pytest.approx(1.0)
    window.clear()
    assert len(window) == 0
    assert not window.vector().any()
    window.push(1)
    np.testing.assert_array_equal(window.vector(normalize=False), ta_bow(np.array([1]), 3, normalize=False))


def test_window_refuses_bad_arguments():
    with pytest.raises(ValueError, match="window length"):
        SlidingTABoW(4, 0)
    with pytest.raises(ValueError, match="adjacency"):
        SlidingTABoW(4, 3, adjacency="frames")
    window = SlidingTABoW(4, 3)
    with pytest.raises(ValueError, match="codeword 4"):
        window.push(4)
    with pytest.raises(ValueError, match="out has shape"):
        window.vector(out=np.zeros(5))
