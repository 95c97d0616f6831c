"""Training: windows cut at the engine's lengths, the null threshold, the bundle's contents."""

from __future__ import annotations

import dataclasses
import os
import re

import numpy as np
import pytest

from tabow.models.serving import ServingSettings
from tabow.streamer.generated import MotionGenerator
from tabow.tools.stream_eval import cut
from tabow.tools.training import (TrainConfig, calibration_folds, cut_windows, straddling_windows,
                                  train_bundle, train_bundles)
from tabow.tools.workers import fork_context


def test_cut_windows_covers_whole_clips_and_windows():
    codes = [np.arange(30) % 4, np.arange(12) % 3]
    windows = cut_windows(codes, ["a", "b"], [10.0, 10.0], lengths_s=(1.0, 2.0), hop_s=0.5)
    # Clip 0 (30 frames): itself, 1 s windows at 0,5,…,20 (5), 2 s windows at 0,5,10 (3); clip 1: itself, 1 s at 0.
    assert [len(w) for w in windows.codewords] == [30] + [10] * 5 + [20] * 3 + [12, 10]
    assert list(windows.clip_index) == [0] * 9 + [1, 1]
    assert list(windows.labels) == ["a"] * 9 + ["b", "b"]
    np.testing.assert_array_equal(windows.codewords[2], codes[0][5:15])


def test_straddling_windows_join_two_classes():
    codes = [np.zeros(20, int), np.ones(20, int), np.zeros(20, int)]
    out = straddling_windows(codes, ["a", "b", "a"], [10.0] * 3, (1.0,), seed=0, n=10)
    assert len(out) == 10
    for w in out:
        assert len(w) == 10 and set(w) == {0, 1}


@pytest.fixture(scope="module")
def generated_bundle():
    clips = MotionGenerator(seed=1).library(n_per_class=4, n_subjects=2)
    config = TrainConfig(n_words=16, n_components=10, window_lengths_s=(1.0, 2.0), window_hop_s=1.0)
    config.dnpdl = {"max_iter": 5}
    return train_bundle(clips, config), clips


def test_bundle_recognises_unseen_performer(generated_bundle):
    bundle, _ = generated_bundle
    test = MotionGenerator(seed=77).library(n_per_class=2, n_subjects=1)
    vectors = []
    from tabow.models.encoding import encode_codewords

    codes = [bundle.codebook.predict(bundle.featurizer.transform_clip(c)) for c in test]
    vectors = encode_codewords(codes, bundle.n_words, adjacency=bundle.adjacency)
    predicted = bundle.classifier.predict(vectors)
    accuracy = np.mean(predicted == np.asarray([c.label for c in test]))
    assert accuracy >= 0.7


def test_calibration_folds_deal_each_class_over_every_fold():
    labels = np.array(["a"] * 7 + ["b"] * 4 + ["c"])
    folds = calibration_folds(labels, 3, seed=0)
    assert folds[-1] == -1  # c's only clip: no probe would know its class
    for label in ("a", "b"):
        counts = np.bincount(folds[labels == label], minlength=3)
        assert counts.max() - counts.min() <= 1 and counts.sum() == (labels == label).sum()
    assert not np.array_equal(folds, calibration_folds(labels, 3, seed=1))
    with pytest.raises(ValueError, match="calibration_folds"):
        calibration_folds(labels, 1, seed=0)


def test_the_stillness_threshold_is_the_quantile_of_the_shortest_windows_spreads():
    from tabow.engine.stillness import window_spreads

    clips = MotionGenerator(seed=1).library(n_per_class=2, n_subjects=1)
    params = dict(n_words=8, n_components=6, window_lengths_s=(1.0, 2.0), window_hop_s=1.0, dnpdl={"max_iter": 3},
                  n_jobs=1)
    bundle = train_bundle(clips, TrainConfig(still_quantile=0.2, **params))
    spreads = np.concatenate([window_spreads(bundle.featurizer.normalised_joints(c.positions), round(c.fps))
                              for c in clips])
    assert bundle.still_threshold == pytest.approx(np.quantile(spreads, 0.2))
    assert train_bundle(clips, TrainConfig(still_quantile=None, **params)).still_threshold is None


def test_frames_of_lost_tracking_do_not_count_as_a_still_body():
    from dataclasses import replace

    from tabow.tools.training import still_threshold_of

    clips = MotionGenerator(seed=1).library(n_per_class=2, n_subjects=1)
    bundle = train_bundle(clips, TrainConfig(n_words=8, n_components=6, window_lengths_s=(1.0,), window_hop_s=1.0,
                                             dnpdl={"max_iter": 3}, n_jobs=1))
    # A Kinect that loses the body reports zeros: two seconds of them in the middle of every clip.
    lost = []
    for c in clips:
        gap = np.zeros((round(2 * c.fps), *c.positions.shape[1:]), dtype=c.positions.dtype)
        half = len(c.positions) // 2
        valid = np.r_[c.valid_mask()[:half], np.zeros(len(gap), bool), c.valid_mask()[half:]]
        lost.append(replace(c, positions=np.concatenate([c.positions[:half], gap, c.positions[half:]]), valid=valid))
    whole = still_threshold_of(bundle.featurizer, clips, 1.0, 0.05)
    assert whole > 0
    # The gap joins the clip's halves, so a few windows span the seam; the lost frames add none of their own.
    assert still_threshold_of(bundle.featurizer, lost, 1.0, 0.05) == pytest.approx(whole, rel=0.1)
    # Zeros the clip does not mark lost are no skeleton all the same, as the live engine has them.
    unmarked = [replace(c, valid=None) for c in lost]
    assert still_threshold_of(bundle.featurizer, unmarked, 1.0, 0.05) == pytest.approx(whole, rel=0.1)
    # A clip whose rate is its frame period (1/15 for 15 fps) has one-frame windows, of no spread: none count.
    period = replace(clips[0], fps=1 / 15)
    assert still_threshold_of(bundle.featurizer, [*clips, period], 1.0, 0.05) == whole


def test_clips_faster_than_the_protocol_are_refused_before_training():
    clips = [dataclasses.replace(c, fps=2000.0) for c in MotionGenerator(seed=1).library(n_per_class=1, n_subjects=2)]
    with pytest.raises(ValueError, match="median frame rate is 2000 fps, over the protocol's 1000"):
        train_bundle(clips, TrainConfig(n_words=8, n_components=6, window_lengths_s=(1.0,), n_jobs=1))


def test_library_clip_ids_keep_the_folders_that_tell_takes_of_one_name_apart():
    from tabow.tools.training import clip_ids

    clips = MotionGenerator(seed=1).library(n_per_class=1, n_subjects=1)[:3]
    sources = ["data/s01/take1.npz", "data/s02/take1.npz", "data/s01/take2.npz"]
    named = [dataclasses.replace(c, source=s) for c, s in zip(clips, sources)]
    assert clip_ids(named) == ["s01/take1.npz", "s02/take1.npz", "s01/take2.npz"]
    assert clip_ids(named[::2]) == ["take1.npz", "take2.npz"]
    # A clip given twice stays twice without stretching every id to its whole path; no source: label/subject.
    twice = [dataclasses.replace(c, source=s) for c, s in zip(clips, ["/data/a.npz", "/data/a.npz", "/data/b.npz"])]
    assert clip_ids(twice) == ["a.npz", "a.npz", "b.npz"]
    unnamed = [dataclasses.replace(c, source="") for c in clips[:2]]
    assert clip_ids(unnamed) == [f"{c.label}/{c.subject}" for c in unnamed]


def test_null_classes_reach_the_bundle_and_stay_out_of_the_stillness_quantile():
    from tabow.engine.stillness import window_spreads

    clips = MotionGenerator(seed=1).library(n_per_class=2, n_subjects=1)
    null = clips[0].label
    params = dict(n_words=8, n_components=6, window_lengths_s=(1.0,), window_hop_s=1.0, dnpdl={"max_iter": 3},
                  n_jobs=1, still_quantile=0.2)
    bundle = train_bundle(clips, TrainConfig(null_classes=(null,), **params))
    assert bundle.null_classes == (null,) and null in bundle.classes
    spreads = np.concatenate([window_spreads(bundle.featurizer.normalised_joints(c.positions), round(c.fps))
                              for c in clips if c.label != null])
    assert bundle.still_threshold == pytest.approx(np.quantile(spreads, 0.2))
    with pytest.raises(ValueError, match="null classes \\['nothing'\\] label no training clip"):
        train_bundle(clips, TrainConfig(null_classes=("nothing",), **params))


def test_training_refuses_end_actions_of_no_class_and_warns_of_a_window_no_clip_fills(caplog):
    clips = MotionGenerator(seed=1).library(n_per_class=2, n_subjects=1)
    params = dict(n_words=8, n_components=6, window_hop_s=1.0, dnpdl={"max_iter": 3}, n_jobs=1)
    # An end action the engine would refuse the model for is refused before training.
    with pytest.raises(ValueError, match="end actions \\['nosuch'\\] label no training clip; its classes: "):
        train_bundle(clips, TrainConfig(serving=ServingSettings(end_actions=("nosuch",)), **params))
    # A window no clip fills trains (on whole clips) but says what it means for a live stream.
    train_bundle(clips, TrainConfig(window_lengths_s=(1.0, 100.0), **params))
    longest = max(c.n_frames / c.fps for c in clips)
    assert f"no training clip is as long as the 100 s window (the longest is {longest:.1f} s)" in caplog.text
    assert "the 1 s window" not in caplog.text and "not metres" not in caplog.text


def test_training_on_clips_not_in_metres_says_so(caplog):
    clips = MotionGenerator(seed=1).library(n_per_class=2, n_subjects=1)
    params = dict(n_words=8, n_components=6, window_lengths_s=(1.0,), window_hop_s=1.0, dnpdl={"max_iter": 3},
                  n_jobs=1)
    train_bundle([dataclasses.replace(c, positions=c.positions * 1000) for c in clips], TrainConfig(**params))
    assert f"{len(clips)} of {len(clips)} clips' bodies span over 3 (the median frame's largest extent): not " \
        "metres" in caplog.text
    caplog.clear()
    # One clip in millimetres among clips in metres, named.
    one = [dataclasses.replace(clips[0], positions=clips[0].positions * 1000, source="takes/mm.npz"), *clips[1:]]
    train_bundle(one, TrainConfig(**params))
    assert re.search(rf"1 of {len(clips)} clips' bodies span over 3 .*: takes/mm\.npz \(\d\.\d\de\+03\)",
                     caplog.text)


def test_a_clip_too_slow_for_its_windows_is_named(caplog):
    clips = MotionGenerator(seed=1).library(n_per_class=2, n_subjects=1)
    params = dict(n_words=8, n_components=6, window_lengths_s=(1.0,), window_hop_s=1.0, dnpdl={"max_iter": 3},
                  n_jobs=1)
    slow = [dataclasses.replace(clips[0], fps=1e-6, source="takes/slow.npz"), *clips[1:]]
    train_bundle(slow, TrainConfig(**params))
    assert f"1 of {len(clips)} clips are too slow for the 1 s window, which holds under two of their frames " \
        "(fps wrong?): takes/slow.npz (1e-06 fps)" in caplog.text


def test_a_stillness_threshold_of_zero_is_warned_of(caplog):
    clips = MotionGenerator(seed=1).library(n_per_class=2, n_subjects=1)
    frozen = [dataclasses.replace(c, label="statue", positions=np.repeat(c.positions[:1], c.n_frames, axis=0))
              for c in clips]
    bundle = train_bundle([*clips, *frozen], TrainConfig(n_words=8, n_components=6, window_lengths_s=(1.0,),
                                                         dnpdl={"max_iter": 2}, n_jobs=1))
    assert bundle.still_threshold < 1e-9
    assert "the stillest 0.01 of the training windows do not move at all" in caplog.text


def test_one_clip_per_class_still_calibrates():
    clips = MotionGenerator(seed=2).library(n_per_class=1, n_subjects=1)
    bundle = train_bundle(clips, TrainConfig(n_words=8, n_components=6, window_lengths_s=(1.0,), window_hop_s=1.0,
                                             dnpdl={"max_iter": 3}, n_jobs=1))
    assert 0.0 <= bundle.null_threshold <= 1.0


def test_bundle_records_training(generated_bundle):
    bundle, clips = generated_bundle
    meta = bundle.metadata
    assert meta["training_data"]["clips"] == len(clips)
    assert meta["training_data"]["windows"] > len(clips)
    assert set(meta["timings"]) >= {"features_s", "codebook_s", "dnpdl_s", "total_s"}
    assert 0.0 <= bundle.null_threshold <= 1.0
    assert len(bundle.library) == len(clips)
    assert sorted(bundle.classes) == sorted({c.label for c in clips})
    objective = meta["dnpdl_objective"]
    assert objective[-1] <= objective[0]


def test_probe_in_a_second_process_gives_the_same_bundle():
    clips = MotionGenerator(seed=1).library(n_per_class=4, n_subjects=2)
    params = dict(n_words=16, n_components=10, window_lengths_s=(1.0, 2.0), window_hop_s=1.0, dnpdl={"max_iter": 5})
    if len(os.sched_getaffinity(0)) > 1:
        assert fork_context(2) is not None
    serial = train_bundle(clips, TrainConfig(n_jobs=1, **params))
    parallel = train_bundle(clips, TrainConfig(n_jobs=2, **params))
    # The worker's probes run on one BLAS thread; their iterative sparse codes carry the rounding
    # differences on, so the scores agree to about five digits.
    assert parallel.null_threshold == pytest.approx(serial.null_threshold, rel=1e-4, abs=1e-9)
    np.testing.assert_allclose(parallel.classifier.dictionary, serial.classifier.dictionary, atol=1e-12)
    np.testing.assert_allclose(parallel.classifier.class_mean_codes, serial.classifier.class_mean_codes, atol=1e-12)
    assert list(parallel.metadata["timings"]) == list(serial.metadata["timings"])



def test_without_null_calibration_the_same_classifier_and_no_threshold():
    clips = MotionGenerator(seed=1).library(n_per_class=4, n_subjects=2)
    params = dict(n_words=16, n_components=10, window_lengths_s=(1.0, 2.0), window_hop_s=1.0, dnpdl={"max_iter": 5},
                  n_jobs=1)
    calibrated = train_bundle(clips, TrainConfig(**params))
    uncalibrated = train_bundle(clips, TrainConfig(calibrate_null=False, **params))
    assert calibrated.null_threshold is not None and uncalibrated.null_threshold is None
    assert calibrated.still_threshold > 0 and uncalibrated.still_threshold is None
    assert "calibration_s" not in uncalibrated.metadata["timings"]
    np.testing.assert_array_equal(uncalibrated.classifier.dictionary, calibrated.classifier.dictionary)

def test_bundles_redecided_at_another_tau_equal_those_trained_at_it():
    clips = MotionGenerator(seed=1).library(n_per_class=4, n_subjects=2)
    params = dict(n_words=16, n_components=10, window_lengths_s=(1.0, 2.0), window_hop_s=1.0, n_jobs=1,
                  calibrate_null=False)
    first, other = train_bundles(clips, TrainConfig(dnpdl={"max_iter": 5}, **params), [{}, {"tau": 0.01}])
    trained = train_bundle(clips, TrainConfig(dnpdl={"max_iter": 5, "tau": 0.01}, **params))
    assert (first.classifier.tau, other.classifier.tau) == (0.001, 0.01)
    assert other.metadata["config"]["dnpdl"] == trained.metadata["config"]["dnpdl"] == {"max_iter": 5, "tau": 0.01}
    # One dictionary, one featurizer: only the decision differs.
    assert other.classifier.dictionary is first.classifier.dictionary and other.featurizer is first.featurizer
    np.testing.assert_allclose(other.classifier.dictionary, trained.classifier.dictionary, atol=1e-12)
    np.testing.assert_allclose(other.classifier.class_mean_codes, trained.classifier.class_mean_codes, atol=1e-12)
    assert not np.allclose(other.classifier.class_mean_codes, first.classifier.class_mean_codes)


def test_a_calibrated_threshold_is_not_carried_to_another_tau():
    clips = MotionGenerator(seed=1).library(n_per_class=2, n_subjects=1)
    config = TrainConfig(n_words=8, n_components=6, window_lengths_s=(1.0,), dnpdl={"max_iter": 2}, n_jobs=1)
    with pytest.raises(ValueError, match="calibrated"):
        train_bundles(clips, config, [{"tau": 0.01}])


def test_training_needs_two_classes_and_says_which_clips_it_left_out(caplog):
    clips = MotionGenerator(seed=1).library(n_per_class=2, n_subjects=1)
    one_class = [c for c in clips if c.label == clips[0].label]
    with pytest.raises(ValueError, match=f"two classes; all 2 usable clips are of class '{clips[0].label}'"):
        train_bundle(one_class)
    unlabelled = dataclasses.replace(clips[-1], label="", source="takes/unnamed.npz")
    with pytest.raises(ValueError, match="two classes"):
        train_bundle([*one_class, unlabelled])
    assert ("training on 2 of 3 clips: 1 have no label, 0 fewer than two usable frames (marked valid, at most a "
            "quarter of their joints lost): takes/unnamed.npz") in caplog.text
    assert [r.levelname for r in caplog.records if "training on" in r.getMessage()] == ["WARNING"]
    # A class whose every clip is left out is named: the model will not know it.
    other = [c for c in clips if c.label != clips[0].label]
    frozen = dataclasses.replace(one_class[0], positions=one_class[0].positions[:1], valid=None)
    train_bundle([*other, frozen], TrainConfig(n_words=8, n_components=6, window_lengths_s=(1.0,),
                                               dnpdl={"max_iter": 2}, n_jobs=1, calibrate_null=False))
    assert f"classes not learnt, none of their clips having two usable frames: '{clips[0].label}'" in caplog.text


def test_a_few_clips_lost_to_tracking_among_many_are_left_out_without_a_warning(caplog):
    clips = MotionGenerator(seed=1).library(n_per_class=30, n_subjects=4)
    lost = dataclasses.replace(clips[0], valid=np.zeros(clips[0].n_frames, bool))
    config = TrainConfig(n_words=8, n_components=6, window_lengths_s=(1.0,), dnpdl={"max_iter": 2}, n_jobs=1,
                         calibrate_null=False)
    with caplog.at_level("INFO", logger="tabow.tools.training"):
        train_bundle([lost, *clips[1:]], config)
    said = [r for r in caplog.records if "training on" in r.getMessage()]
    assert [r.levelname for r in said] == ["INFO"] and len(clips) > 100
    assert f"training on {len(clips) - 1} of {len(clips)} clips: 0 have no label, 1 fewer" in said[0].getMessage()


def test_a_recording_is_refused_by_name_not_dropped():
    clips = MotionGenerator(seed=1).library(n_per_class=2, n_subjects=1)
    stream = MotionGenerator(seed=2).stream(n_segments=2)
    with pytest.raises(ValueError, match="generated:seed=2:stream: a continuous recording"):
        train_bundle([*clips, stream])


def test_extra_windows_train_the_dictionary_but_stay_out_of_the_library():
    clips = MotionGenerator(seed=1).library(n_per_class=4, n_subjects=2)
    # Windows of a label no clip has: only the classifier can know it, from these windows alone.
    extra = [cut(c, 0, c.n_frames // 2, "half") for c in clips[:6]]
    config = TrainConfig(n_words=16, n_components=10, window_lengths_s=(1.0,), window_hop_s=1.0,
                         dnpdl={"max_iter": 3}, n_jobs=1)
    plain = train_bundle(clips, config)
    bundle = train_bundle(clips, config, extra_windows=extra)
    assert "half" in set(bundle.classifier.classes) and "half" not in set(plain.classifier.classes)
    assert "half" not in set(bundle.library.labels) and len(bundle.library) == len(clips)
    assert bundle.metadata["training_data"]["extra_windows"] == len(extra)
    assert bundle.metadata["training_data"]["windows"] == plain.metadata["training_data"]["windows"] + len(extra)


@pytest.mark.parametrize("changes, says", [
    ({"window_lengths_s": (-1.0,)}, "window_lengths_s must be one or more finite lengths > 0"),
    ({"window_lengths_s": ()}, "window_lengths_s must be"),
    ({"n_words": 0, "n_components": 0}, "n_words must be >= 1, got 0; n_components must be >= 1"),
    ({"velocity_span_s": float("nan")}, "velocity_span_s must be finite"),
    # Its bundle would not load: a rate over more time than a decision's window is no frame feature.
    ({"velocity_span_s": 1.5, "window_lengths_s": (1.0, 2.0)}, "velocity_span_s must be finite, >= 0 and at most the "
                                                               "shortest window, got 1.5"),
    ({"still_quantile": 1.0}, "still_quantile must be None or in"),
    ({"adjacency": "runs"}, "adjacency must be 'run' or 'transition'"),
    ({"dnpdl": {"omegaa": 0.1, "max_iter": 2}}, "dnpdl has no parameter 'omegaa'; it takes code_iter, eta,"),
    ({"codebook_restarts": 0}, "codebook_restarts must be >= 1, got 0"),
    ({"calibration_folds": 1}, "calibration_folds must be >= 2, got 1"),
    ({"target_false_reject": 0.0}, "target_false_reject must be in (0, 1)"),
    ({"straddle_weight": -1.0}, "straddle_weight must be finite, >= 0"),
    ({"n_jobs": 0, "max_lpp_samples": 0}, "max_lpp_samples must be >= 1, got 0; n_jobs must be >= 1"),
])
def test_a_training_config_that_would_train_a_useless_model_is_refused(changes, says):
    with pytest.raises(ValueError, match=re.escape(says)):
        TrainConfig(**changes)


@pytest.mark.parametrize("changes, says", [({"null_classes": "background"}, "null_classes is 'background'"),
                                           ({"window_lengths_s": 1.0}, "window_lengths_s is 1.0"),
                                           ({"serving": {"enter": 1}}, "give a ServingSettings"),
                                           ({"n_words": 16.0, "random_state": None},
                                            "n_words is 16.0, random_state is None; give whole numbers")])
def test_a_value_given_where_a_sequence_or_settings_belong_is_refused_by_name(changes, says):
    # "background" was taken as ten one-letter class names; 1.0 failed deep in training.
    with pytest.raises(TypeError, match=re.escape(says)):
        TrainConfig(**changes)


def test_numpy_counts_are_taken_as_whole_numbers_the_bundles_json_can_hold():
    config = TrainConfig(n_words=np.int64(8), random_state=np.int32(2))
    assert (type(config.n_words), type(config.random_state)) == (int, int) and config.n_words == 8
