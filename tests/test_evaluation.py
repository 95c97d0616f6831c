"""Clip-level evaluation: mirrored training clips, the temporal-pyramid encoding, subject-grouped folds, the
feature-variant grid, several codebooks, one codebook per block of feature columns and features refitted per
validation fold."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from synthetic_motion import labelled_clips

from tabow.models.codebook import Codebook
from tabow.models.encoding import encode_codewords
from tabow.models.frames import FrameFeaturizer, body_frame, body_frame_joints
from tabow.streamer.layouts import get_layout
from tabow.tools.evaluation import (
    Choice, EvalConfig, Validation, _cv_accuracies, _cv_accuracy, _cv_folds, _repeated_cv_folds, _validated, best_index,
    decision_grid, encode_channels, encode_clips, evaluate, idf_weighted, make_classifier, prepare_folds,
    prepare_split, split_folds, true_class_margins,
)
from tabow.tools.augmentation import mirror_clip, with_augmented_training
from tabow.tools.protocols import Split
from tabow.tools.workers import one_thread


def _labelled(n_classes=3, per_class=4):
    """``per_class`` clips of each class, clip k of a class performed by subject s<k> (so subject folds exist)."""
    clips = labelled_clips("kinect-v1", n_classes=n_classes, per_class=per_class, n_frames=40)
    return [replace(c, subject=f"s{k % per_class}") for k, c in enumerate(clips)]


def test_mirror_swaps_sides_in_the_body_frame():
    clip = _labelled()[0]
    mirrored = mirror_clip(clip)
    np.testing.assert_array_equal(mirror_clip(mirrored).positions, clip.positions)
    swap = np.arange(20)
    for left, right in get_layout("kinect-v1").mirror:
        swap[left], swap[right] = right, left
    joints = tuple(body_frame_joints("kinect-v1"))
    original, _ = body_frame(clip.positions, joints)
    seen, _ = body_frame(mirrored.positions, joints)
    # The mirrored performer's left hand is where the original's right hand was, across the body's midline.
    np.testing.assert_allclose(seen, original[:, swap] * [-1.0, 1.0, 1.0], atol=1e-5)


def test_mirrored_copies_train_only_and_keep_their_subject():
    clips = _labelled()
    split = Split("x", tuple(range(0, 12, 2)), tuple(range(1, 12, 2)))
    more, augmented = with_augmented_training(clips, split, mirror=True)
    assert len(more) == 12 + 6 and augmented.test == split.test
    assert augmented.train == split.train + tuple(range(12, 18))
    assert [c.subject for c in more[12:]] == [clips[i].subject for i in split.train]
    data = prepare_split(more, augmented, EvalConfig(word_grid=(8,), n_components=4), {"ta-bow"}, n_original=12)
    assert data.augmented.tolist() == [False] * 12 + [True] * 6
    assert data.encodings[("ta-bow", 8, False, "off", 1)].shape == (18, 24)


def test_speed_copies_follow_the_mirrored_ones_and_train_only():
    clips = _labelled()
    split = Split("x", tuple(range(0, 12, 2)), tuple(range(1, 12, 2)))
    more, augmented = with_augmented_training(clips, split, mirror=True, speed_factors=(0.8, 1.25))
    assert len(more) == 12 + 3 * 6 and augmented.test == split.test
    assert augmented.train == split.train + tuple(range(12, 30))
    originals = [clips[i] for i in split.train]
    # Each speed's copies are of the originals, in the split's order, with their subjects and labels.
    for k, factor in enumerate((0.8, 1.25)):
        copies = more[18 + 6 * k: 24 + 6 * k]
        assert [c.source for c in copies] == [f"{c.source}x{factor:g}" for c in originals]
        assert [(c.label, c.subject) for c in copies] == [(c.label, c.subject) for c in originals]
        assert [c.n_frames for c in copies] == [len(np.arange(0.0, c.n_frames - 1 + 1e-9, factor)) for c in originals]
    unchanged, same = with_augmented_training(clips, split)
    assert unchanged == list(clips) and same == split


@pytest.mark.parametrize("by_subject, subjects", [(False, None), (True, "s1")])
def test_a_validation_clips_copies_never_train_beside_it_in_folds_of_clips(by_subject, subjects):
    # Folds of clips, not subjects: asked for, or one training subject (no subject folds to make).
    clips = [c if subjects is None else replace(c, subject=subjects) for c in _labelled()]
    split = Split("x", tuple(range(0, 12, 2)), tuple(range(1, 12, 2)))
    more, augmented = with_augmented_training(clips, split, mirror=True, speed_factors=(0.8,))
    config = EvalConfig(word_grid=(8,), n_components=4, cv_by_subject=by_subject, cv_folds=3)
    data = prepare_split(more, augmented, config, {"ta-bow"}, n_original=12)
    train = np.asarray(augmented.train)
    origin = {**{i: i for i in split.train}, **{12 + k: split.train[k % 6] for k in range(12)}}
    folds = split_folds(data, config)
    assert folds
    for fit, validate in folds:
        validating = {origin[i] for i in train[validate]}
        assert validating and not validating & {origin[i] for i in train[fit]}


def test_pyramid_is_whole_then_halves_and_sums_to_one():
    codes = [np.array([0, 0, 1, 2, 2, 2, 1, 0]), np.array([3, 1])]
    vectors = encode_clips(codes, 4, "ta-bow", "run", pyramid=True)
    assert vectors.shape == (2, 3 * 12)
    np.testing.assert_allclose(vectors.sum(axis=1), 1.0)
    np.testing.assert_allclose(vectors[:, :12] * 3, encode_codewords(codes, 4))
    np.testing.assert_allclose(vectors[0, 24:] * 3, encode_codewords([codes[0][4:]], 4)[0])


def test_evaluate_with_the_body_block_and_augmentation():
    clips = _labelled(per_class=6)
    train = tuple(i for i, c in enumerate(clips) if int(c.subject[1:]) % 2 == 0)
    split = Split("x", train, tuple(i for i in range(len(clips)) if i not in train))
    config = EvalConfig(word_grid=(8,), svm_c_grid=(1.0,), n_components=4, body_components_grid=(3,),
                        velocity_span_grid=(0.1,), mirror_train=True)
    (run,) = evaluate(clips, [split], ["ta-bow+svm-hik"], config)
    assert len(run.y_true) == len(split.test) and 0.0 <= run.accuracy <= 1.0
    assert run.params["body_components"] == 3 and run.params["velocity_span_s"] == 0.1


def test_the_feature_variant_is_chosen_by_cross_validation_on_training_subjects(monkeypatch):
    clips = _labelled(per_class=6)
    train = tuple(i for i, c in enumerate(clips) if int(c.subject[1:]) % 2 == 0)
    split = Split("x", train, tuple(i for i in range(len(clips)) if i not in train))
    # One process: the fake below counts its calls, and a worker's calls stay in the worker.
    config = EvalConfig(word_grid=(8,), svm_c_grid=(1.0,), n_components=4, body_components_grid=(0, 3),
                        velocity_span_grid=(0.0,), pyramid_grid=(False, True), workers=1)
    assert config.feature_variants() == [{"body_components": 0, "velocity_span_s": 0.0},
                                         {"body_components": 3, "velocity_span_s": 0.0}]
    seen = []

    def fake_cv(estimator, views, y, folds, margins=False):
        # Validation rows index training rows only; later candidates score higher.
        assert all(len(va) and max(va) < len(train) for _, va in folds)
        assert len(views) == len(folds) and all(X.shape == views[0].shape for X in views)
        seen.append(views[0].shape)
        return Validation(float(len(seen)))

    monkeypatch.setattr("tabow.tools.evaluation._cv_accuracy", fake_cv)
    (run,) = evaluate(clips, [split], ["ta-bow+svm-linear"], config)
    # Grid order: variant, then pyramid off (24 values) and on (72); the last candidate scores best.
    assert [shape[1] for shape in seen] == [24, 72, 24, 72]
    assert run.params["body_components"] == 3 and run.params["pyramid"] and run.params["cv_accuracy"] == 4.0
    assert run.params["codebook_blocks"] == "off"


def test_frame_options_join_every_feature_variant():
    config = EvalConfig(word_grid=(8,), n_components=4, body_components_grid=(0, 3), velocity_span_grid=(0.1,),
                        frame_options={"acceleration": True})
    assert config.feature_variants() == [{"acceleration": True, "body_components": 0, "velocity_span_s": 0.1},
                                         {"acceleration": True, "body_components": 3, "velocity_span_s": 0.1}]
    clips = _labelled()
    split = Split("x", tuple(range(0, 12, 2)), tuple(range(1, 12, 2)))
    data = prepare_split(clips, split, config, {"bow"}, variant=config.feature_variants()[1])
    assert data.frames[0].shape[1] == 3 * (4 + 3)  # distances and body block, each with rate and acceleration


def test_several_codebooks_concatenate_their_encodings():
    clips = _labelled()
    split = Split("x", tuple(range(0, 12, 2)), tuple(range(1, 12, 2)))
    one = prepare_split(clips, split, EvalConfig(word_grid=(8,), n_components=4), {"bow"})
    three = prepare_split(clips, split, EvalConfig(word_grid=(8,), n_components=4, codebooks_grid=(3,)), {"bow"})
    vectors = three.encodings[("bow", 8, False, "off", 3)]
    assert vectors.shape == (12, 24)
    np.testing.assert_allclose(vectors.sum(axis=1), 1.0)
    # The first codebook is the single-codebook run's.
    np.testing.assert_allclose(vectors[:, :8] * 3, one.encodings[("bow", 8, False, "off", 1)])


def test_idf_weighs_words_that_few_training_clips_hold_higher_from_training_rows_only():
    vectors = np.array([[0.5, 0.5, 0.0], [0.5, 0.0, 0.5], [1.0, 0.0, 0.0], [0.0, 0.5, 0.5]])
    weighted = idf_weighted(vectors, [0, 1, 2])
    np.testing.assert_allclose(weighted.sum(axis=1), 1.0)
    # Word 0 is in all three training rows (weight 1), words 1 and 2 in one (1 + log 2).
    rare = 1.0 + np.log(2.0)
    np.testing.assert_allclose(weighted[0], np.array([1.0, rare, 0.0]) / (1.0 + rare))
    np.testing.assert_allclose(weighted[3], [0.0, 0.5, 0.5])
    np.testing.assert_allclose(weighted[2], vectors[2])


def test_idf_is_applied_to_every_encoding_of_a_split():
    clips = _labelled()
    split = Split("x", tuple(range(0, 12, 2)), tuple(range(1, 12, 2)))
    config = EvalConfig(word_grid=(8,), n_components=4, codebooks_grid=(2,))
    plain = prepare_split(clips, split, config, {"ta-bow"})
    weighted = prepare_split(clips, split, replace(config, idf=True), {"ta-bow"})
    key = ("ta-bow", 8, False, "off", 2)
    np.testing.assert_allclose(weighted.encodings[key], idf_weighted(plain.encodings[key], list(split.train)))


def test_a_codebooks_grid_holds_each_number_of_the_largest_runs_codebooks():
    clips = _labelled()
    split = Split("x", tuple(range(0, 12, 2)), tuple(range(1, 12, 2)))
    config = EvalConfig(word_grid=(8,), n_components=4, codebooks_grid=(1, 3))
    grid = prepare_split(clips, split, config, {"ta-bow"})
    three = prepare_split(clips, split, replace(config, codebooks_grid=(3,)), {"ta-bow"})
    np.testing.assert_array_equal(grid.encodings[("ta-bow", 8, False, "off", 3)],
                                  three.encodings[("ta-bow", 8, False, "off", 3)])
    np.testing.assert_allclose(grid.encodings[("ta-bow", 8, False, "off", 1)],
                               three.encodings[("ta-bow", 8, False, "off", 3)][:, :24] * 3)
    assert ("ta-bow", 8, False, "off", 2) not in grid.encodings


def test_channels_are_encoded_side_by_side_and_weigh_alike():
    channels = [[np.array([0, 0, 1, 2]), np.array([3, 3, 1])], [np.array([1, 1, 1, 0]), np.array([2, 2, 0])]]
    vectors = encode_channels(channels, 4, "ta-bow", "run", pyramid=True)
    assert vectors.shape == (2, 2 * 3 * 12)
    np.testing.assert_allclose(vectors.sum(axis=1), 1.0)
    np.testing.assert_allclose(vectors[:, :36] * 2, encode_clips(channels[0], 4, "ta-bow", "run", pyramid=True))
    np.testing.assert_allclose(vectors[:, 36:] * 2, encode_clips(channels[1], 4, "ta-bow", "run", pyramid=True))


def test_codebook_blocks_quantise_each_feature_block_separately():
    clips = _labelled()
    split = Split("x", tuple(range(0, 12, 2)), tuple(range(1, 12, 2)))
    variant = {"body_components": 3, "velocity_span_s": 0.0, "heading_components": 2, "acceleration": True}
    config = EvalConfig(word_grid=(8,), n_components=4, codebooks_grid=(2,), pyramid_grid=(False, True),
                        codebook_blocks_grid=("off", "feature", "derivative"))
    data = prepare_split(clips, split, config, {"ta-bow"}, variant=variant)
    plain = prepare_split(clips, split, replace(config, codebook_blocks_grid=("off",)), {"ta-bow"}, variant=variant)
    for pyramid, parts in ((False, 1), (True, 3)):
        # Off is the one codebook over the whole frame vector, as without the grid.
        np.testing.assert_array_equal(data.encodings[("ta-bow", 8, pyramid, "off", 2)],
                                      plain.encodings[("ta-bow", 8, pyramid, "off", 2)])
        for blocks in ("feature", "derivative"):  # three groups each: LPP / body / heading, static / rate / acc
            vectors = data.encodings[("ta-bow", 8, pyramid, blocks, 2)]
            assert vectors.shape == (12, 2 * 3 * parts * 24)
            np.testing.assert_allclose(vectors.sum(axis=1), 1.0)
            # Each codebook seed, and within it each group, holds an equal share.
            shares = vectors.reshape(12, 2, 3, -1).sum(axis=3)
            np.testing.assert_allclose(shares, 1.0 / 6)
    # The body block's channel of the first seed is a codebook fitted on the body columns alone.
    featurizer = FrameFeaturizer("kinect-v1", n_components=4, max_lpp_samples=config.max_lpp_samples,
                                 velocity=True, standardize=True, random_state=0, **variant)
    featurizer.fit([clips[i] for i in split.train])
    body = featurizer.column_groups("feature")[1]
    assert body.tolist() == list(range(12, 21))
    train_frames = np.concatenate([data.frames[i] for i in split.train])
    codebook = Codebook(n_words=8, random_state=0).fit(train_frames[:, body])
    assert codebook.cluster_centers_.shape == (8, 9)
    expected = encode_clips([codebook.predict(f[:, body]) for f in data.frames], 8, "ta-bow", "run", False)
    vectors = data.encodings[("ta-bow", 8, False, "feature", 2)]
    np.testing.assert_allclose(vectors[:, 24:48] * 2 * 3, expected)


def test_codebook_blocks_are_cross_validated():
    clips = _labelled(per_class=6)
    train = tuple(i for i, c in enumerate(clips) if int(c.subject[1:]) % 2 == 0)
    split = Split("x", train, tuple(i for i in range(len(clips)) if i not in train))
    config = EvalConfig(word_grid=(8,), n_components=4, body_components_grid=(3,), velocity_span_grid=(0.0,),
                        codebook_blocks_grid=("off", "feature"), dnpdl={"max_iter": 4})
    (run,) = evaluate(clips, [split], ["ta-bow+dnp-dl"], config)
    assert run.params["codebook_blocks"] in ("off", "feature") and 0.0 <= run.accuracy <= 1.0


@pytest.mark.parametrize("favoured", [1, 3])
def test_the_number_of_codebooks_is_chosen_by_validation(monkeypatch, favoured):
    clips = _labelled(per_class=6)
    train = tuple(i for i, c in enumerate(clips) if int(c.subject[1:]) % 2 == 0)
    split = Split("x", train, tuple(i for i in range(len(clips)) if i not in train))
    config = EvalConfig(word_grid=(8,), n_components=4, body_components_grid=(0,), velocity_span_grid=(0.0,),
                        codebooks_grid=(1, 3), workers=1)
    widths = []

    def favouring_cv(estimator, views, y, folds, margins=False):
        widths.append(views[0].shape[1])
        return Validation(1.0 if views[0].shape[1] == 8 * favoured else 0.5)

    monkeypatch.setattr("tabow.tools.evaluation._cv_accuracy", favouring_cv)
    (run,) = evaluate(clips, [split], ["bow+svm-linear"], config)
    assert sorted(set(widths)) == [8, 24]
    assert run.params["codebooks"] == favoured and run.params["cv_accuracy"] == 1.0


def _refit_setup():
    clips = _labelled(per_class=6)
    train = tuple(i for i, c in enumerate(clips) if int(c.subject[1:]) % 2 == 0)
    split = Split("x", train, tuple(i for i in range(len(clips)) if i not in train))
    config = EvalConfig(word_grid=(8,), n_components=4, body_components_grid=(0, 3), velocity_span_grid=(0.0,),
                        cv_refit=True)
    return clips, split, config


def test_refitted_folds_never_see_their_validation_clips():
    clips, split, config = _refit_setup()
    first = prepare_split(clips, split, config, {"ta-bow"})
    folds = split_folds(first, config)
    assert len(folds) == 3
    refitted = prepare_folds(clips, split, config, {"ta-bow"}, first)
    # Another performance of one validation clip of fold 0: that fold's features and codebooks, fitted without
    # it, encode every other clip as before; the split's own, fitted on all training clips, do not.
    tr, va = folds[0]
    moved = list(clips)
    changed = split.train[va[0]]
    moved[changed] = replace(clips[changed], positions=clips[changed].positions[::-1].copy())
    again = prepare_folds(moved, split, config, {"ta-bow"}, first)
    key = ("ta-bow", 8, False, "off", 1)
    for v in range(len(config.feature_variants())):
        np.testing.assert_array_equal(again[0][v].encodings[key][tr], refitted[0][v].encodings[key][tr])
    whole = prepare_split(moved, split, config, {"ta-bow"})
    rows = list(np.asarray(split.train)[tr])
    assert not np.array_equal(whole.encodings[key][rows], first.encodings[key][rows])


def test_refitted_folds_each_validate_on_their_own_encodings(monkeypatch):
    clips, split, config = _refit_setup()
    seen = []

    def recording_cv(estimator, views, y, folds, margins=False):
        seen.append(views)
        return Validation(0.5)

    monkeypatch.setattr("tabow.tools.evaluation._cv_accuracy", recording_cv)
    (run,) = evaluate(clips, [split], ["bow+svm-linear"], replace(config, workers=1))
    # One call per (variant, w, C); each fold's view is its own matrix of every training clip.
    assert len(seen) == len(config.feature_variants()) * len(config.svm_c_grid)
    for views in seen:
        assert len(views) == 3 and all(X.shape[0] == len(split.train) for X in views)
        assert not np.array_equal(views[0], views[1])
    assert 0.0 <= run.accuracy <= 1.0


def test_unknown_codebook_blocks_are_refused():
    clips = _labelled()
    split = Split("x", tuple(range(0, 12, 2)), tuple(range(1, 12, 2)))
    with pytest.raises(ValueError, match="codebook blocks 'joint'"):
        prepare_split(clips, split, EvalConfig(word_grid=(8,), n_components=4, codebook_blocks_grid=("joint",)),
                      {"bow"})


def test_more_folds_than_subjects_gives_one_fold_per_subject():
    y = np.repeat(["a", "b"], 6)
    groups = np.tile(["s1", "s2", "s3"], 4)
    folds = _cv_folds(y, groups, folds=5, seed=0)
    assert len(folds) == 3
    for train, validation in folds:
        assert len(set(groups[validation])) == 1 and set(groups[validation]).isdisjoint(groups[train])


def test_repeated_folds_are_distinct_subject_partitions_the_first_as_one_partition():
    y = np.tile(np.repeat(["a", "b"], 3), 5)
    groups = np.repeat(["s1", "s2", "s3", "s4", "s5"], 6)
    folds = _repeated_cv_folds(y, groups, folds=3, repeats=3, seed=0)
    assert len(folds) == 9
    assert [va.tolist() for _, va in folds[:3]] == [va.tolist() for _, va in _cv_folds(y, groups, 3, seed=0)]
    partitions = {frozenset(frozenset(groups[va]) for _, va in folds[k:k + 3]) for k in (0, 3, 6)}
    assert len(partitions) == 3
    for train, validation in folds:
        assert set(groups[validation]).isdisjoint(groups[train])
        assert len(train) + len(validation) == len(y)


def test_repeats_stop_at_the_partitions_the_subjects_admit():
    y = np.tile(["a", "b"], 6)
    groups = np.repeat(["s1", "s2", "s3"], 4)
    assert len(_repeated_cv_folds(y, groups, folds=3, repeats=4, seed=0)) == 3


def test_dnpdl_taus_validated_over_one_dictionary_per_fold_score_as_a_fit_per_tau():
    rng = np.random.default_rng(0)
    profiles = rng.dirichlet(np.full(30, 0.3), size=3)
    # Overlapping classes, so the values of τ score differently.
    X = np.vstack([rng.dirichlet(5 * p + 0.05, size=12) for p in profiles])
    y = np.repeat(["a", "b", "c"], 12)
    folds = _cv_folds(y, np.tile(["s1", "s2", "s3"], 12), folds=3, seed=0)
    config = EvalConfig(dnpdl={"max_iter": 4}, dnpdl_input_power=0.5)
    grid = [{"tau": 0.001, "omega": 0.05}, {"tau": 0.1, "omega": 0.05}, {"tau": 0.3, "omega": 0.0}]
    views = [X] * len(folds)
    expected = [_cv_accuracy(make_classifier("dnp-dl", config, **params), views, y, folds, margins=True)
                for params in grid]
    assert len({e.accuracy for e in expected}) == 3
    got = _cv_accuracies("dnp-dl", replace(config, selection="accuracy-margin"), grid, views, y, folds)
    assert [g.accuracy for g in got] == [e.accuracy for e in expected]
    np.testing.assert_allclose([g.margin for g in got], [e.margin for e in expected], rtol=1e-12)
    # Choosing by accuracy alone, no class scores are asked for.
    assert all(np.isnan(g.margin) for g in _cv_accuracies("dnp-dl", config, grid, views, y, folds))
    # A fold's accuracy and margin are its predictions' and its decision scores', from one coding.
    tr, va = folds[0]
    model = make_classifier("dnp-dl", config, **grid[1]).fit(X[tr], y[tr])
    accuracy, margin = _validated(model, X[va], y[va], margins=True)
    assert accuracy == np.mean(model.predict(X[va]) == y[va])
    assert margin == pytest.approx(np.mean(true_class_margins(model.decision_function(X[va]), y[va], model.classes_)))


def test_true_class_margins_are_signed_and_scaled():
    scores = np.array([[3.0, 1.0, 0.0], [1.0, 3.0, 2.0], [-1.0, -1.0, -4.0]])
    margins = true_class_margins(scores, np.array(["a", "a", "b"]), np.array(["a", "b", "c"]))
    # Right by 2 of 4; wrong by 2 of 4 against the best other (b, not c); a tie is 0.
    np.testing.assert_allclose(margins, [0.5, -0.5, 0.0])
    # A validation row of a class the fold's training part lacks, sorting after every class or between them.
    unseen = true_class_margins(scores, np.array(["z", "ab", "a"]), np.array(["a", "b", "c"]))
    np.testing.assert_allclose(unseen, [-1.0, -1.0, 0.0])


def test_validation_chooses_by_accuracy_then_order_or_margin_or_by_margin_alone():
    choices = [Choice(0, ("ta-bow", w, False, "off", 1), {}, acc, margin)
               for w, acc, margin in [(8, 0.5, 0.9), (16, 0.75, 0.1), (32, 0.75, 0.3), (64, 0.75 - 1e-12, 0.8)]]
    assert best_index(choices) == 1
    assert best_index(choices, "accuracy-margin") == 3
    assert best_index(choices[:3], "accuracy-margin") == 2
    assert best_index(choices, "margin") == 0
    unscored = [replace(c, cv_margin=float("nan")) for c in choices]
    assert best_index(unscored, "accuracy-margin") == best_index(unscored, "margin") == 1
    with pytest.raises(ValueError, match="unknown selection 'random'"):
        best_index(choices, "random")


def test_the_dnpdl_decision_grid_is_tau_by_omega_with_the_papers_omega_first():
    config = EvalConfig(dnpdl_tau_grid=(0.01, 0.1))
    assert decision_grid("dnp-dl", config) == [{"tau": 0.01, "omega": 0.05}, {"tau": 0.01, "omega": 0.0},
                                               {"tau": 0.1, "omega": 0.05}, {"tau": 0.1, "omega": 0.0}]
    assert decision_grid("svm-hik", config) == [{"C": 1.0}, {"C": 10.0}, {"C": 100.0}]
    assert decision_grid("1nn-cosine", config) == [{}]


def test_worker_processes_give_the_runs_of_one_process():
    clips = _labelled(per_class=6)
    train = tuple(i for i, c in enumerate(clips) if int(c.subject[1:]) % 2 == 0)
    split = Split("x", train, tuple(i for i in range(len(clips)) if i not in train))
    config = EvalConfig(word_grid=(6, 8), n_components=4, body_components_grid=(0, 3), velocity_span_grid=(0.0,),
                        codebooks_grid=(1, 2), dnpdl={"max_iter": 4}, workers=1)
    methods = ["ta-bow+dnp-dl", "bow+svm-hik"]
    serial = evaluate(clips, [split], methods, config)
    parallel = evaluate(clips, [split], methods, replace(config, workers=2))
    for one, many in zip(serial, parallel, strict=True):
        assert (many.method, many.accuracy, many.map, many.y_pred) == (one.method, one.accuracy, one.map, one.y_pred)
        assert many.params == one.params
    # The k-means fits ran in the workers; a split's encodings are the same to the bit.
    with one_thread():
        alone = prepare_split(clips, split, config, {"ta-bow"})
        shared = prepare_split(clips, split, replace(config, workers=2), {"ta-bow"})
    assert alone.encodings.keys() == shared.encodings.keys()
    for key, vectors in alone.encodings.items():
        np.testing.assert_array_equal(shared.encodings[key], vectors)


@pytest.mark.parametrize("shared", [False, True])
def test_a_shared_choice_takes_the_candidate_of_best_validation_averaged_over_the_splits(monkeypatch, shared):
    clips = _labelled(per_class=6)
    even = tuple(i for i, c in enumerate(clips) if int(c.subject[1:]) % 2 == 0)
    odd = tuple(i for i in range(len(clips)) if i not in even)
    splits = [Split("a", even, odd), Split("b", odd, even)]
    # One process, so the fake's calls come in order: split a's four candidates (w 6 then 8, each at C 1 then
    # 10), then split b's.  Each split alone prefers another; averaged, w 8 at C 1 wins.
    scores = iter([0.9, 0.2, 0.6, 0.1, 0.1, 0.3, 0.7, 0.8])
    monkeypatch.setattr("tabow.tools.evaluation._cv_accuracy", lambda *args: Validation(next(scores)))
    config = EvalConfig(word_grid=(6, 8), svm_c_grid=(1.0, 10.0), n_components=4, body_components_grid=(0,),
                        velocity_span_grid=(0.0,), workers=1, shared_choice=shared)
    runs = evaluate(clips, splits, ["ta-bow+svm-linear", "dtw-1nn"], config)
    # Split by split, method by method, whether the choice is shared or not.
    methods = ("ta-bow+svm-linear", "dtw-1nn")
    assert [(run.subset, run.method) for run in runs] == [(s, m) for s in "ab" for m in methods]
    a, b = runs[0], runs[2]
    chosen = [(run.subset, run.params["n_words"], run.params["C"], run.params["cv_accuracy"]) for run in (a, b)]
    if shared:
        assert chosen == [("a", 8, 1.0, 0.6), ("b", 8, 1.0, 0.7)]
        assert a.params["shared_cv_accuracy"] == b.params["shared_cv_accuracy"] == pytest.approx(0.65)
    else:
        assert chosen == [("a", 6, 1.0, 0.9), ("b", 8, 10.0, 0.8)]
        assert "shared_cv_accuracy" not in a.params


@pytest.mark.parametrize("selection", ["accuracy", "accuracy-margin"])
def test_the_margin_settles_ties_in_accuracy(monkeypatch, selection):
    clips = _labelled(per_class=6)
    even = tuple(i for i, c in enumerate(clips) if int(c.subject[1:]) % 2 == 0)
    split = Split("x", even, tuple(i for i in range(len(clips)) if i not in even))
    asked = []

    def tied_cv(estimator, views, y, folds, margins=False):
        # Every candidate equally accurate; the second C separates the validation clips best.
        asked.append(margins)
        return Validation(0.5, estimator.C / 100 if margins else float("nan"))

    monkeypatch.setattr("tabow.tools.evaluation._cv_accuracy", tied_cv)
    config = EvalConfig(word_grid=(6,), svm_c_grid=(1.0, 10.0, 5.0), n_components=4, body_components_grid=(0,),
                        velocity_span_grid=(0.0,), workers=1, selection=selection)
    (run,) = evaluate(clips, [split], ["ta-bow+svm-linear"], config)
    assert set(asked) == {selection != "accuracy"}
    if selection != "accuracy":
        assert run.params["C"] == 10.0 and run.params["cv_margin"] == pytest.approx(0.1)
    else:
        assert run.params["C"] == 1.0 and "cv_margin" not in run.params


def test_validation_margins_of_real_classifiers_lie_in_minus_one_to_one():
    clips = _labelled(per_class=6)
    even = tuple(i for i, c in enumerate(clips) if int(c.subject[1:]) % 2 == 0)
    split = Split("x", even, tuple(i for i in range(len(clips)) if i not in even))
    config = EvalConfig(word_grid=(6,), n_components=4, body_components_grid=(0,), velocity_span_grid=(0.0,),
                        dnpdl={"max_iter": 4}, workers=1, selection="margin")
    runs = evaluate(clips, [split], ["ta-bow+dnp-dl", "bow+svm-hik", "bow+1nn-cosine"], config)
    dnpdl, hik, nn = runs
    assert -1.0 <= dnpdl.params["cv_margin"] <= 1.0 and -1.0 <= hik.params["cv_margin"] <= 1.0
    # 1-NN has no class scores: its only candidate keeps the order.
    assert "cv_margin" not in nn.params


def test_an_unknown_selection_is_refused_before_any_work():
    clips = _labelled()
    split = Split("x", tuple(range(0, 12, 2)), tuple(range(1, 12, 2)))
    with pytest.raises(ValueError, match="unknown selection 'best'; known: accuracy, accuracy-margin, margin"):
        evaluate(clips, [split], ["ta-bow+dnp-dl"], EvalConfig(selection="best"))


def test_a_split_of_no_validation_fold_says_nothing_was_validated(caplog):
    clips = labelled_clips("kinect-v1", 3, 1, seed=3)  # one clip a class, each its own subject: no fold
    split = Split("tiny", tuple(range(len(clips))), tuple(range(len(clips))))
    config = EvalConfig(word_grid=(8,), n_components=4, codebooks_grid=(1,), workers=1)
    evaluate(clips, [split], ["bow+1nn-euclidean"], config)
    assert "make no validation folds" in caplog.text and "the first of the candidates is taken" in caplog.text


def test_a_report_of_nothing_measured_is_standard_json(tmp_path):
    import json

    from tabow.tools.reports import write_json

    # A split whose training clips make no validation folds has no validation accuracy: NaN, which JSON lacks.
    rows = [{"method": "m", "params": [{"cv_accuracy": float("nan"), "scores": np.array([1.0, np.inf])}]}]
    write_json(tmp_path / "r.json", "clips", "cross-subject", rows, {"threshold": np.float64("nan")})
    text = (tmp_path / "r.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    payload = json.loads(text)
    assert payload["results"][0]["params"][0] == {"cv_accuracy": None, "scores": [1.0, None]}
    assert payload["config"] == {"threshold": None}


def test_each_run_records_the_values_no_grid_chose_those_it_chose_and_what_its_times_cover():
    clips = _labelled(per_class=6)
    even = tuple(i for i, c in enumerate(clips) if int(c.subject[1:]) % 2 == 0)
    split = Split("x", even, tuple(i for i in range(len(clips)) if i not in even))
    config = EvalConfig(word_grid=(6,), n_components=4, body_components_grid=(0,), velocity_span_grid=(0.0,),
                        dnpdl={"max_iter": 4, "lambda2": 0.02}, workers=1)
    dnpdl, hik, dtw = evaluate(clips, [split], ["ta-bow+dnp-dl", "bow+svm-hik", "dtw-1nn"], config)
    # DNP-DL's λ1-3 and η are not cross-validated (config.dnpdl is {} by default): the run says what it used.
    assert dnpdl.params["fixed"] == {"lpp_n_neighbors": 30, "n_atoms": None, "eta": 1.0, "lambda1": 0.005,
                                     "lambda2": 0.02, "lambda3": 0.05, "input_power": config.dnpdl_input_power,
                                     "code_iter": 500}
    assert {"tau", "omega", "n_words"} <= set(dnpdl.params["chosen"]) and "lambda1" not in dnpdl.params["chosen"]
    assert all(name in dnpdl.params for name in dnpdl.params["chosen"])
    assert hik.params["fixed"] == {"lpp_n_neighbors": 30} and "C" in hik.params["chosen"]
    assert dtw.params["fixed"] == {"lpp_n_neighbors": 30} and dtw.params["chosen"] == []
    # fit_s and predict_s cover different work per method, and each row says which.
    from tabow.tools.reports import aggregate

    rows = {row["method"]: row for row in aggregate([dnpdl, hik, dtw])}
    assert rows["ta-bow+dnp-dl"]["timing"] == rows["bow+svm-hik"]["timing"] != rows["dtw-1nn"]["timing"]
    assert "predict_s: the classifier's predict on the test vectors only" in rows["bow+svm-hik"]["timing"]
    assert "predict_s: every test-to-training (derivative) DTW distance" in rows["dtw-1nn"]["timing"]


def test_retrieval_ranks_the_classifiers_classes_first_and_codebook_runs_add_the_chi2_alone_map(monkeypatch):
    from tabow.tools import evaluation
    from tabow.tools.reports import aggregate

    # Histograms that say nothing of their class: ranked after a classifier that is always right, every query
    # still finds its class first; precision@10 is capped at 5/10 by the 5 library clips of each class.
    rng = np.random.default_rng(0)
    y_train, train = np.repeat(np.array(["a", "b", "c"]), 5), rng.dirichlet(np.ones(16), 15)
    y_test, test = np.array(["a", "b", "c"] * 4), rng.dirichlet(np.ones(16), 12)
    right = np.array([[y, *sorted({"a", "b", "c"} - {y})] for y in y_test])
    assert evaluation._retrieval_scores(test, train, y_test, y_train, right)[:2] == (1.0, 0.5)
    assert evaluation._retrieval_scores(test, train, y_test, y_train, None)[0] < 0.7
    # Each codebook run also gives the mAP of its vectors ranked by χ² alone, which its rows carry.
    clips = _labelled(per_class=6)
    even = tuple(i for i, c in enumerate(clips) if int(c.subject[1:]) % 2 == 0)
    split = Split("x", even, tuple(i for i in range(len(clips)) if i not in even))
    config = EvalConfig(word_grid=(6,), n_components=4, body_components_grid=(0,), velocity_span_grid=(0.0,),
                        workers=1)
    hik, dtw = evaluate(clips, [split], ["bow+svm-hik", "dtw-1nn"], config)
    monkeypatch.setattr(evaluation, "_class_orders", lambda model, vectors: None)
    (unguided,) = evaluate(clips, [split], ["bow+svm-hik"], config)
    assert hik.map_chi2_unguided == unguided.map == unguided.map_chi2_unguided and dtw.map_chi2_unguided is None
    rows = {row["method"]: row for row in aggregate([hik, dtw])}
    assert rows["bow+svm-hik"]["map_chi2_unguided"] == hik.map_chi2_unguided
    assert rows["bow+svm-hik"]["map"] == hik.map and "map_chi2_unguided" not in rows["dtw-1nn"]
