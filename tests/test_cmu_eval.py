"""CMU leave-one-take-out: boundary windows, inner folds and the choice of engine settings."""

from __future__ import annotations

import numpy as np
import pytest

from tabow.engine.recognizer import Decision
from tabow.streamer.clip import Clip
from tabow.tools import cmu_eval
from tabow.tools.cmu_eval import CALIBRATED, Choice, TakeProtocol, boundary_windows, choose, inner_pairs
from tabow.tools.stream_eval import FrameFeatures, StreamEvalConfig

FPS = 10.0


def _take(labels: list[str]) -> Clip:
    positions = np.zeros((len(labels), 20, 3), dtype=np.float32)
    return Clip(positions, FPS, "kinect-v1", source="take", frame_labels=np.asarray(labels))


def test_boundary_windows_end_in_the_new_label_and_are_at_least_half_new():
    take = _take(["a"] * 30 + ["b"] * 30 + [""] * 5 + ["c"] * 30)
    windows = boundary_windows(take, (1.0,), share=0.5, hop_s=0.1)
    # a→b only: b ends before '' (no label on one side), and ''→c has none either.
    assert len(windows) == 5
    for w in windows:
        start, stop = (int(x) for x in w.source.rsplit("[", 1)[1].rstrip("]").split(":"))
        assert stop - start == 10 and w.label == "b"
        assert 5 <= (take.frame_labels[start:stop] == "b").sum() < 10
        assert (take.frame_labels[start:stop] == "a").sum() >= 1


def test_boundary_windows_never_span_two_changes_and_share_one_gives_none():
    take = _take(["a"] * 30 + ["b"] * 4 + ["c"] * 30)
    for w in boundary_windows(take, (1.0,), share=0.5, hop_s=0.1):
        start, stop = (int(x) for x in w.source.rsplit("[", 1)[1].rstrip("]").split(":"))
        assert len(set(take.frame_labels[start:stop])) == 2
    assert boundary_windows(take, (1.0, 2.0), share=1.0, hop_s=0.1) == []
    with pytest.raises(ValueError, match="share"):
        boundary_windows(take, (1.0,), share=0.0, hop_s=0.1)


def test_inner_pairs_leave_the_test_take_out_and_share_models_between_two_test_takes():
    pairs = {test: inner_pairs(5, test) for test in range(5)}
    for test, folds in pairs.items():
        assert sorted(v for _, v in folds) == [k for k in range(5) if k != test]
        for train, v in folds:
            assert len(train) == 3 and test not in train and v not in train
            # The model trained here is the one the partner test take uses to validate on ``test``.
            assert (train, test) in pairs[v]


def _decisions(truth: np.ndarray, confidence: float, every: int = 10) -> list[Decision]:
    """One decision every ``every`` frames, its raw label the truth at that frame."""
    return [Decision("s", seq, seq / FPS, truth[seq], truth[seq], confidence, window=(max(0, seq - 9), seq))
            for seq in range(9, len(truth), every)]


def test_choice_drops_a_threshold_that_rejects_right_labels_and_a_lagging_hysteresis():
    truth = np.asarray(["a"] * 100 + ["b"] * 100 + ["a"] * 100)
    replays = [[(_decisions(truth, 0.03), 0.04, truth)]]
    protocol = TakeProtocol(null_thresholds=(0.0, 0.05), enter_grid=(1, 3), exit_grid=(1, 3))
    choice = choose([({"n_words": 8, "window_lengths_s": (1.0,)}, 0.75)], replays, protocol, {})
    # Every raw label is right: the calibrated 0.04 and 0.05 reject them all, enter 3 lags each change.
    assert (choice.null_threshold, choice.enter, choice.exit) == (0.0, 1, 1)
    assert choice.validation_accuracy == pytest.approx(273 / 300)
    fixed = choose([({"n_words": 8, "window_lengths_s": (1.0,)}, 0.75)], replays, protocol, {"enter": 3})
    assert fixed.enter == 3 and fixed.validation_accuracy < choice.validation_accuracy


def test_choice_picks_the_training_candidate_of_better_inner_folds():
    truth = np.asarray(["a"] * 100 + ["b"] * 100)
    wrong = np.asarray(["b"] * 100 + ["a"] * 100)
    right = [(_decisions(truth, 0.5), None, truth)]
    confused = [(_decisions(wrong, 0.5), None, truth)]
    candidates = [({"n_words": 8, "window_lengths_s": (1.0,)}, 0.75), ({"n_words": 16, "window_lengths_s": (1.0,)}, 0.25)]
    choice = choose(candidates, [confused, right], TakeProtocol(), {})
    assert choice.train["n_words"] == 16 and choice.min_fill == 0.25


def test_calibrated_choice_keeps_the_bundles_threshold_and_zero_means_none():
    calibrated = Choice({}, CALIBRATED, 1, 1, 0.5)
    assert calibrated.bundle_threshold(0.07) == 0.07 and calibrated.bundle_threshold(None) is None
    assert Choice({}, 0.0, 1, 1, 0.5).bundle_threshold(0.07) is None
    assert Choice({}, 0.02, 1, 1, 0.5).bundle_threshold(0.07) == 0.02



def test_train_candidates_cross_every_feature_variant_with_plain_features_first():
    protocol = TakeProtocol(window_sets=((0.5, 1.0),), word_grid=(64, 128), body_components_grid=(0, 8),
                            velocity_span_grid=(0.0, 0.2))
    candidates = protocol.train_candidates()
    assert len(candidates) == 8
    assert {(c["n_words"], c["features"].body_components, c["features"].velocity_span_s) for c in candidates} == {
        (w, b, v) for w in (64, 128) for b in (0, 8) for v in (0.0, 0.2)}
    # Ties go to the first candidate: the distances-only, frame-to-frame features of each codebook size.
    assert candidates[0]["features"] == FrameFeatures(0, 0.0)


def test_train_on_passes_the_candidates_frame_features_and_the_protocols_power_and_hop_to_training(monkeypatch):
    seen = {}

    def fake_train_bundle(clips, config, extra_windows=()):
        seen["config"] = config
        return "bundle"

    monkeypatch.setattr(cmu_eval, "train_bundle", fake_train_bundle)
    take = _take(["a"] * 30 + ["b"] * 30)
    candidate = {"n_words": 16, "window_lengths_s": (1.0,), "features": FrameFeatures(8, 0.1, 4, True)}
    protocol = TakeProtocol(input_power=0.4, window_hop_s=0.2)
    given = StreamEvalConfig(train={"dnpdl": {"max_iter": 3}, "input_power": 0.5, "window_hop_s": 0.5})
    assert cmu_eval.train_on([take], [0], candidate, given, protocol) == "bundle"
    config = seen["config"]
    assert (config.n_words, config.window_lengths_s, config.body_components, config.velocity_span_s,
            config.heading_components, config.acceleration) == (16, (1.0,), 8, 0.1, 4, True)
    assert (config.input_power, config.window_hop_s, config.dnpdl) == (0.4, 0.2, {"max_iter": 3})


def test_boundary_windows_end_at_every_decision_unless_the_protocol_fixes_their_hop(monkeypatch):
    seen = {}

    def fake_train_bundle(clips, config, extra_windows=()):
        seen["ends"] = sorted(int(w.source.split(":")[1].rstrip("]")) for w in extra_windows)
        return "bundle"

    monkeypatch.setattr(cmu_eval, "train_bundle", fake_train_bundle)
    labels = np.asarray(["a"] * 90 + ["b"] * 90)
    take = Clip(np.zeros((180, 20, 3), dtype=np.float32), 30.0, "kinect-v1", source="take", frame_labels=labels)
    candidate = {"n_words": 16, "window_lengths_s": (1.0,)}
    ends = {}
    for rate, hop_s in ((30.0, None), (10.0, None), (30.0, 0.1)):
        cmu_eval.train_on([take], [0], candidate, StreamEvalConfig(decision_rate_hz=rate),
                          TakeProtocol(boundary_hop_s=hop_s))
        ends[rate, hop_s] = seen["ends"]
    # A 1 s window is at least half new from frame 105 on and wholly new at 120.
    assert ends[30.0, None] == list(range(105, 120))
    assert ends[10.0, None] == ends[30.0, 0.1] == list(range(105, 120, 3))
