"""Null rejection scores, threshold calibration and the hysteresis smoother."""

from __future__ import annotations

import numpy as np
import pytest

from tabow.engine.decisions import (
    EVENT_END,
    EVENT_START,
    HysteresisSmoother,
    SegmentEvent,
    calibrate_null_threshold,
    concentration_index,
    rejection_score,
)

ATOMS = np.array([0, 0, 1, 1, 2, 2])


def test_score_is_high_for_a_committed_query_and_zero_for_an_ambiguous_one():
    E = np.array([[0.1, 1.0, 1.0], [0.5, 0.5, 0.9], [0.1, 1.0, 1.0]])
    V = np.array([[0.7, 0.3, 0, 0, 0, 0], [0.7, 0, 0, 0, 0, 0], [0.2, 0, 0.2, 0, 0.2, 0]])
    score = rejection_score(E, V, ATOMS)
    assert score.shape == (3,)
    assert score[0] == pytest.approx(0.9)
    assert score[1] == 0.0  # two classes tie on the residual
    assert score[2] == pytest.approx(0.0)  # the code is spread evenly over all classes
    assert np.all((score >= 0) & (score <= 1))


def test_score_ranks_more_concentrated_codes_higher():
    E = np.tile([0.2, 0.8, 0.9], (3, 1))
    V = np.array([[1.0, 0, 0, 0, 0, 0], [1.0, 0, 0.5, 0, 0, 0], [1.0, 0, 0.9, 0, 0.9, 0]])
    score = rejection_score(E, V, ATOMS)
    assert score[0] > score[1] > score[2]


def test_concentration_index_of_a_zero_code_is_zero_and_negative_weights_count_by_magnitude():
    V = np.array([[0.0] * 6, [-1.0, 0, 0, 0, 0, 0]])
    np.testing.assert_allclose(concentration_index(V, ATOMS, 3), [0.0, 1.0])


def test_score_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="V has shape"):
        rejection_score(np.ones((2, 3)), np.ones((2, 5)), ATOMS)
    with pytest.raises(ValueError, match="atom_classes"):
        rejection_score(np.ones((1, 2)), np.ones((1, 6)), ATOMS)


def test_threshold_without_unknowns_rejects_the_target_share_of_known_scores():
    known = np.random.default_rng(0).uniform(size=1000)
    threshold = calibrate_null_threshold(known, target_false_reject=0.05)
    rejected = np.mean(known < threshold)
    assert 0.04 <= rejected <= 0.05


def test_threshold_with_unknowns_separates_disjoint_score_clusters():
    rng = np.random.default_rng(1)
    known = rng.uniform(0.4, 1.0, size=200)
    unknown = rng.uniform(0.0, 0.2, size=200)
    threshold = calibrate_null_threshold(known, unknown, target_false_reject=0.05)
    assert unknown.max() < threshold <= known.min()
    # without unknowns the threshold would sit higher and reject 5 % of the known
    assert threshold < calibrate_null_threshold(known, target_false_reject=0.05)


def test_threshold_never_exceeds_the_false_reject_budget_when_clusters_overlap():
    rng = np.random.default_rng(2)
    known = rng.normal(0.6, 0.1, size=500)
    unknown = rng.normal(0.5, 0.1, size=500)
    threshold = calibrate_null_threshold(known, unknown, target_false_reject=0.1)
    assert np.mean(known < threshold) <= 0.1


def test_threshold_refuses_bad_scores():
    with pytest.raises(ValueError, match="NaN"):
        calibrate_null_threshold(np.array([0.5, np.nan]))
    with pytest.raises(ValueError, match="empty"):
        calibrate_null_threshold(np.array([]))
    with pytest.raises(ValueError, match="target_false_reject"):
        calibrate_null_threshold(np.array([0.5]), target_false_reject=1.0)


def run(smoother: HysteresisSmoother, labels):
    return [smoother.update(label) for label in labels]


def test_label_is_adopted_after_enter_decisions_and_dropped_after_exit():
    out = run(HysteresisSmoother(enter=3, exit=2), ["a", "a", "a", "a", None, "a", None, None, None])
    assert [o.label for o in out] == [None, None, "a", "a", "a", "a", "a", None, None]
    events = [(i, e) for i, o in enumerate(out) for e in o.events]
    assert events == [(2, SegmentEvent(EVENT_START, "a")), (7, SegmentEvent(EVENT_END, "a"))]


def test_single_flickers_do_not_change_the_label():
    out = run(HysteresisSmoother(enter=2, exit=3), ["a", "a", "b", "a", "c", "a", "b", "a"])
    assert [o.label for o in out][1:] == ["a"] * 7
    assert sum(len(o.events) for o in out) == 1


def test_a_switch_ends_the_old_segment_and_starts_the_new_one():
    out = run(HysteresisSmoother(enter=2, exit=5), ["a", "a", "b", "b"])
    assert out[3].label == "b"
    assert out[3].events == (SegmentEvent(EVENT_END, "a"), SegmentEvent(EVENT_START, "b"))


def test_a_new_label_streak_survives_the_old_label_being_dropped():
    out = run(HysteresisSmoother(enter=3, exit=2), ["a", "a", "a", "b", "b", "b"])
    assert [o.label for o in out] == [None, None, "a", "a", None, "b"]
    assert out[4].events == (SegmentEvent(EVENT_END, "a"),)
    assert out[5].events == (SegmentEvent(EVENT_START, "b"),)


def test_low_confidence_counts_as_no_action():
    smoother = HysteresisSmoother(enter=1, exit=1, min_confidence=0.5)
    assert smoother.update("a", 0.4).label is None
    assert smoother.update("a", 0.6).label == "a"
    assert smoother.update("a", 0.1).events == (SegmentEvent(EVENT_END, "a"),)


def test_reset_closes_an_open_segment():
    smoother = HysteresisSmoother(enter=1, exit=1)
    smoother.update("a")
    assert smoother.reset() == (SegmentEvent(EVENT_END, "a"),)
    assert smoother.label is None
    assert smoother.reset() == ()


def test_smoother_refuses_zero_counts():
    with pytest.raises(ValueError, match="enter and exit"):
        HysteresisSmoother(enter=0)
