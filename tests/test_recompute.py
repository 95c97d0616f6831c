"""The bench's compiled from-scratch TA-BoW equals the batch encoder's, window after window."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tabow.models.adjacency import ADJACENCIES
from tabow.models.encoding import ta_bow
from tabow.tools.recompute import ScratchTABoW


@settings(max_examples=150, deadline=None)
@given(data=st.data(), n_words=st.integers(1, 6), adjacency=st.sampled_from(ADJACENCIES))
def test_scratch_equals_batch_on_arbitrary_sequences(data, n_words, adjacency):
    codes = np.asarray(data.draw(st.lists(st.integers(0, n_words - 1), max_size=40)), dtype=np.int64)
    out = np.full(3 * n_words, np.nan)
    np.testing.assert_array_equal(ScratchTABoW(n_words, adjacency).vector(codes, out), ta_bow(codes, n_words,
                                                                                              adjacency))


@pytest.mark.parametrize("adjacency", ADJACENCIES)
def test_one_scratch_object_gives_every_window_of_a_sticky_stream_exactly(adjacency):
    # One object for all windows, as the bench uses it: what one window leaves in the scratch matrices must
    # not leak into the next.
    rng = np.random.default_rng(7)
    n_words, length = 9, 60
    codes = np.repeat(rng.integers(0, n_words, 300), rng.integers(1, 8, 300)).astype(np.int64)
    scratch, out = ScratchTABoW(n_words, adjacency), np.empty(3 * n_words)
    for end in range(1, len(codes) + 1, 7):
        window = codes[max(0, end - length):end]
        np.testing.assert_array_equal(scratch.vector(window, out), ta_bow(window, n_words, adjacency))
    assert not scratch._forward.any() and not scratch._backward.any()


def test_scratch_refuses_what_the_batch_encoder_refuses():
    with pytest.raises(ValueError, match="n_words must be >= 1"):
        ScratchTABoW(0)
    with pytest.raises(ValueError, match="adjacency must be one of"):
        ScratchTABoW(4, "runs")
