"""BoW / TA-BoW encoders: hand-worked vectors, the paper's Fig. 4 point, edge cases."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import Pipeline
from synthetic_motion import labelled_clips

from tabow.models.encoding import ClipEncoder, bow, encode_codewords, ta_bow, ta_bow_raw_matrices
from tabow.models.frames import FrameFeaturizer

# Runs: (0, 2), (1, 3), (0, 1), (2, 2).
SEQ = np.array([0, 0, 1, 1, 1, 0, 2, 2])


def test_ta_bow_run_adjacency_by_hand():
    # h = [3, 3, 2]; F[0,1] = 3, F[1,0] = 1, F[0,2] = 2; B[0,1] = 2, B[1,0] = 3, B[0,2] = 1.
    # h^F = [max(3, 2), 1, 0]; h^B_i = max_t B[t, i] = [3, 2, 1].
    expected = np.array([3, 3, 3, 1, 3, 2, 0, 2, 1], dtype=float)
    np.testing.assert_array_equal(ta_bow(SEQ, 3, normalize=False), expected)
    np.testing.assert_allclose(ta_bow(SEQ, 3), expected / 18)


def test_ta_bow_transition_adjacency_by_hand():
    expected = np.array([1, 3, 1, 1, 3, 1, 0, 2, 1], dtype=float)
    np.testing.assert_array_equal(ta_bow(SEQ, 3, adjacency="transition", normalize=False), expected)


def test_repeated_pair_accumulates_before_the_maximum():
    # Runs (0,1) (1,1) (0,1) (1,2) (0,1) (2,2): 0->1 twice with runs of 1 and 2 frames, so F[0,1] = 3
    # beats F[0,2] = 2; 1->0 twice after runs of 1 and 2 frames, so B[1,0] = 3.
    seq = np.array([0, 1, 0, 1, 1, 0, 2, 2])
    vec = ta_bow(seq, 3, normalize=False)
    assert vec[0] == 3
    h, forward, backward = ta_bow_raw_matrices(seq, 3)
    np.testing.assert_array_equal(h, [3, 3, 2])
    np.testing.assert_array_equal(forward, [[0, 3, 2], [2, 0, 0], [0, 0, 0]])
    np.testing.assert_array_equal(backward, [[0, 2, 1], [3, 0, 0], [0, 0, 0]])
    np.testing.assert_array_equal(vec[0::3], forward.max(axis=1))
    np.testing.assert_array_equal(vec[2::3], backward.max(axis=0))


def test_equal_bow_different_ta_bow():
    first, second = np.array([0, 0, 1, 1]), np.array([1, 1, 0, 0])
    np.testing.assert_array_equal(bow(first, 2), bow(second, 2))
    np.testing.assert_array_equal(ta_bow(first, 2, normalize=False), [2, 2, 0, 0, 2, 2])
    np.testing.assert_array_equal(ta_bow(second, 2, normalize=False), [0, 2, 2, 2, 2, 0])


def test_bow_by_hand_and_normalisation():
    np.testing.assert_array_equal(bow(SEQ, 4, normalize=False), [3, 3, 2, 0])
    np.testing.assert_allclose(bow(SEQ, 4), [3 / 8, 3 / 8, 2 / 8, 0])
    assert ta_bow(SEQ, 4).sum() == pytest.approx(1.0)
    assert ta_bow(SEQ, 4).dtype == np.float64


@pytest.mark.parametrize("adjacency", ["run", "transition"])
def test_edge_cases(adjacency):
    np.testing.assert_array_equal(ta_bow(np.array([], dtype=int), 3, adjacency), np.zeros(9))
    np.testing.assert_array_equal(bow(np.array([], dtype=int), 3), np.zeros(3))
    np.testing.assert_array_equal(ta_bow([2], 3, adjacency, normalize=False), [0, 0, 0, 0, 0, 0, 0, 1, 0])
    np.testing.assert_array_equal(ta_bow([1, 1, 1, 1], 2, adjacency), [0, 0, 0, 0, 1, 0])


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match=r"codewords\[1\] = 3 is outside \[0, 3\)"):
        ta_bow_raw_matrices([0, 3], 3)
    with pytest.raises(ValueError, match="outside"):
        ta_bow([-1, 0], 3)
    with pytest.raises(ValueError, match="adjacency"):
        ta_bow([0, 1], 3, adjacency="frames")
    with pytest.raises(ValueError, match="integers"):
        bow(np.array([0.5, 1.0]), 3)
    with pytest.raises(ValueError, match="kind"):
        encode_codewords([[0]], 3, kind="vlad")


def test_batch_equals_one_at_a_time_and_never_crosses_sequences():
    rng = np.random.default_rng(0)
    seqs = [rng.integers(0, 7, size=n) for n in (0, 1, 5, 40, 40, 3)]
    # Sequences that would form a run across their boundary if concatenated naively.
    seqs += [np.array([4, 4]), np.array([4, 1])]
    for kind in ("ta-bow", "bow"):
        for adjacency in ("run", "transition"):
            batch = encode_codewords(seqs, 7, kind, adjacency)
            single = [ta_bow(s, 7, adjacency) if kind == "ta-bow" else bow(s, 7) for s in seqs]
            np.testing.assert_allclose(batch, np.array(single))


def test_ta_bow_matches_raw_matrices_on_random_sequences():
    rng = np.random.default_rng(1)
    for _ in range(20):
        seq = np.repeat(rng.integers(0, 5, size=12), rng.integers(1, 4, size=12))
        for adjacency in ("run", "transition"):
            h, forward, backward = ta_bow_raw_matrices(seq, 5, adjacency)
            expected = np.stack([forward.max(axis=1), h, backward.max(axis=0)], axis=1).ravel()
            np.testing.assert_array_equal(ta_bow(seq, 5, adjacency, normalize=False), expected)


def test_clip_encoder_in_a_pipeline_separates_generated_classes():
    train = labelled_clips("kinect-v1", n_classes=3, per_class=4, seed=0)
    test = labelled_clips("kinect-v1", n_classes=3, per_class=2, seed=50)
    pipe = Pipeline([
        ("encode", ClipEncoder(FrameFeaturizer(n_components=6, n_neighbors=10), n_words=12)),
        ("classify", KNeighborsClassifier(n_neighbors=1)),
    ])
    pipe.fit(train, [c.label for c in train])
    assert pipe.score(test, [c.label for c in test]) >= 5 / 6
    vectors = pipe.named_steps["encode"].transform(test)
    assert vectors.shape == (6, 36)
    np.testing.assert_allclose(vectors.sum(axis=1), 1.0)
    bow_pipe = clone(pipe).set_params(encode__kind="bow", encode__featurizer__n_components=4)
    bow_pipe.fit(train, [c.label for c in train])
    assert bow_pipe.named_steps["encode"].transform(test).shape == (6, 12)
    assert bow_pipe.named_steps["encode"].featurizer_.n_features_out == 4


def test_clip_encoder_codewords_match_featurizer_and_codebook():
    clips = labelled_clips("kinect-v1", n_classes=2, per_class=2)
    enc = ClipEncoder(FrameFeaturizer(n_components=5, n_neighbors=10), n_words=8, adjacency="transition").fit(clips)
    seqs = enc.codewords(clips)
    expected = enc.codebook_.predict(enc.featurizer_.transform_clip(clips[1]))
    np.testing.assert_array_equal(seqs[1], expected)
    np.testing.assert_allclose(enc.transform(clips)[1], ta_bow(expected, 8, "transition"))
    with pytest.raises(ValueError, match="kind"):
        ClipEncoder(kind="vlad").fit(clips)


def test_featurizer_params_are_reached_through_a_given_featurizer_and_refused_without_one():
    from sklearn.model_selection import GridSearchCV

    from tabow.models.baselines import HistogramIntersectionSVC
    from tabow.streamer.generated import MotionGenerator

    assert not any(key.startswith("featurizer__") for key in ClipEncoder().get_params(deep=True))
    with pytest.raises(ValueError, match=r"featurizer__n_components set a featurizer's parameters, and this encoder "
                                         r"has none .* give one, e\.g\. ClipEncoder\(featurizer=FrameFeaturizer\(\)\)"):
        ClipEncoder().set_params(featurizer__n_components=10)
    given = ClipEncoder(FrameFeaturizer(), n_words=8)
    assert "featurizer__n_components" in given.get_params(deep=True)
    assert clone(given).set_params(featurizer__n_components=5).featurizer.n_components == 5
    both = ClipEncoder().set_params(featurizer=FrameFeaturizer(), featurizer__n_components=5)
    assert both.featurizer.n_components == 5
    clips = MotionGenerator(seed=3).library(n_per_class=3, n_subjects=3)
    X = np.empty(len(clips), dtype=object)
    X[:] = clips
    y = np.array([c.label for c in clips])
    search = GridSearchCV(Pipeline([("enc", given), ("clf", HistogramIntersectionSVC())]),
                          {"enc__featurizer__n_components": [5, 10]}, cv=3, error_score="raise").fit(X, y)
    assert search.best_estimator_["enc"].featurizer_.n_components in (5, 10)
