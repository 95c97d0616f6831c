"""Null rejection scores, threshold calibration and the hysteresis smoother."""

from __future__ import annotations

import numpy as np
import pytest

from tabow.engine.decisions import (
    EVENT_ACTION,
    EVENT_END,
    EVENT_START,
    HysteresisSmoother,
    PeakDetector,
    SegmentEvent,
    best_of_windows,
    calibrate_null_threshold,
    concentration_index,
    length_weights,
    margin_confidence,
    neighbor_vetoes,
    rejection_score,
)

from tabow.models.classifier import SparseCodeClassifier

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


def test_compiled_score_is_the_margin_times_the_concentration_index():
    rng = np.random.default_rng(3)
    E = rng.random((40, 5))
    E[:5, 1] = E[:5, 0]  # ties on the best residual
    E[5:8] = 0.0  # a perfect fit of every class
    V = rng.normal(size=(40, 17)) * (rng.random((40, 17)) < 0.4)
    V[8:10] = 0.0  # empty codes
    atoms = rng.integers(0, 5, size=17)
    expected = SparseCodeClassifier.confidence_from_residuals(E) * concentration_index(V, atoms, 5)
    np.testing.assert_allclose(rejection_score(E, V, atoms), expected, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("seed", range(4))
def test_best_window_is_the_top_score_with_its_class_proba(seed):
    rng = np.random.default_rng(seed)
    E = rng.random((3, 5)) + 0.01
    if seed == 1:
        E[2, [1, 3]] = 0.0  # exact fits share the mass
    if seed == 2:
        E[1] = E[0]  # a tie: the first window wins
    V = rng.normal(size=(3, 17)) * (rng.random((3, 17)) < 0.4)
    V[2, :3] = 5.0  # one window concentrated on class 0's atoms
    atoms = np.sort(rng.integers(0, 5, size=17))
    best, scores, proba, concentration = best_of_windows(E, V, atoms)
    expected = rejection_score(E, V, atoms)
    np.testing.assert_allclose(scores, expected, rtol=1e-12, atol=1e-15)
    assert best == int(np.argmax(expected))
    np.testing.assert_allclose(proba, SparseCodeClassifier.proba_from_residuals(E[best:best + 1])[0], rtol=1e-12)
    assert concentration == pytest.approx(concentration_index(V[best:best + 1], atoms, 5)[0], rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("power", [0.0, 0.5])
def test_best_window_at_a_concentration_power_is_the_top_margin_times_the_powered_index(power):
    rng = np.random.default_rng(7)
    E = rng.random((6, 5)) + 0.01
    V = rng.normal(size=(6, 17)) * (rng.random((6, 17)) < 0.4)
    atoms = np.sort(rng.integers(0, 5, size=17))
    best, scores, proba, concentration = best_of_windows(E, V, atoms, power)
    expected = SparseCodeClassifier.confidence_from_residuals(E) * concentration_index(V, atoms, 5) ** power
    np.testing.assert_allclose(scores, expected, rtol=1e-12, atol=1e-15)
    assert best == int(np.argmax(expected))
    assert concentration == pytest.approx(concentration_index(V[best:best + 1], atoms, 5)[0], rel=1e-12, abs=1e-15)
    # Here the margin alone picks another window than the rejection score.
    assert power != 0.0 or best != int(np.argmax(rejection_score(E, V, atoms)))


def test_weighted_windows_go_by_the_top_score_times_the_weight_and_report_the_unweighted_score():
    rng = np.random.default_rng(3)
    E = rng.random((3, 5)) + 0.01
    V = rng.normal(size=(3, 17)) * (rng.random((3, 17)) < 0.4)
    atoms = np.sort(rng.integers(0, 5, size=17))
    plain = best_of_windows(E, V, atoms)
    # Weights that make the lowest-scoring window win: its own class scores and concentration come back.
    low = int(np.argmin(plain[1]))
    weights = np.where(np.arange(3) == low, 2.0 * plain[1].max() / plain[1][low], 1.0)
    best, scores, proba, concentration = best_of_windows(E, V, atoms, weights=weights)
    assert best == low
    np.testing.assert_array_equal(scores, plain[1])
    np.testing.assert_allclose(proba, SparseCodeClassifier.proba_from_residuals(E[low:low + 1])[0], rtol=1e-12)
    assert concentration == pytest.approx(concentration_index(V[low:low + 1], atoms, 5)[0], rel=1e-12, abs=1e-15)
    with pytest.raises(ValueError, match="weights has shape"):
        best_of_windows(E, V, atoms, weights=np.ones(2))


def test_length_weights_are_the_lengths_to_the_power_over_the_longest():
    np.testing.assert_array_equal(length_weights([30, 60, 90], 0.0), [1.0, 1.0, 1.0])
    np.testing.assert_allclose(length_weights([30, 60, 90], 2.0), [1 / 9, 4 / 9, 1.0])
    # A huge power leaves the longest window's weight 1, not inf (whose ties went to the shortest).
    huge = length_weights([120, 240, 360], 130.0)
    assert np.isfinite(huge).all() and huge[-1] == 1.0
    rng = np.random.default_rng(5)
    E, V = rng.random((3, 4)) + 0.01, rng.normal(size=(3, 9))
    atoms = np.sort(rng.integers(0, 4, size=9))
    assert best_of_windows(E, V, atoms)[1][2] > 0 and best_of_windows(E, V, atoms, weights=huge)[0] == 2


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


def test_wrongly_named_known_queries_are_no_false_rejects():
    rng = np.random.default_rng(3)
    right = rng.uniform(0.3, 1.0, size=185)
    wrong = rng.uniform(0.0, 0.05, size=15)
    known = np.concatenate([right, wrong])
    correct = np.r_[np.ones(185, bool), np.zeros(15, bool)]
    # Counted as known, the wrong ones overfill the 5 % budget and hold the threshold among their scores.
    assert calibrate_null_threshold(known, target_false_reject=0.05) <= wrong.max()
    threshold = calibrate_null_threshold(known, target_false_reject=0.05, known_correct=correct)
    assert wrong.max() < threshold <= right.min()


def test_the_unknowns_weight_moves_the_threshold_between_known_errors_and_false_accepts():
    rng = np.random.default_rng(4)
    known = rng.normal(0.6, 0.15, size=400).clip(0, 1)
    unknown = rng.normal(0.3, 0.15, size=400).clip(0, 1)
    thresholds = [calibrate_null_threshold(known, unknown, 0.2, unknown_weight=w) for w in (0.0, 0.2, 1.0)]
    assert thresholds == sorted(thresholds) and thresholds[0] < thresholds[-1]
    # Weight 0 minimises the known errors alone: without wrongly named ones, nothing rejected.
    assert np.mean(known < thresholds[0]) == 0.0
    assert np.mean(known < thresholds[-1]) <= 0.2


def test_threshold_refuses_bad_scores():
    with pytest.raises(ValueError, match="NaN"):
        calibrate_null_threshold(np.array([0.5, np.nan]))
    with pytest.raises(ValueError, match="empty"):
        calibrate_null_threshold(np.array([]))
    with pytest.raises(ValueError, match="target_false_reject"):
        calibrate_null_threshold(np.array([0.5]), target_false_reject=1.0)
    with pytest.raises(ValueError, match="unknown_weight"):
        calibrate_null_threshold(np.array([0.5]), np.array([0.1]), unknown_weight=-1.0)
    with pytest.raises(ValueError, match="known_correct has shape"):
        calibrate_null_threshold(np.array([0.5, 0.6]), known_correct=np.array([True]))
    with pytest.raises(ValueError, match="named right"):
        calibrate_null_threshold(np.array([0.5, 0.6]), known_correct=np.array([False, False]))


def run(smoother: HysteresisSmoother, labels):
    return [smoother.update(label) for label in labels]


def segment_events(out):
    return [(i, e) for i, o in enumerate(out) for e in o.events if e.kind != EVENT_ACTION]


def test_label_is_adopted_after_enter_decisions_and_dropped_after_exit():
    out = run(HysteresisSmoother(enter=3, exit=2), ["a", "a", "a", "a", None, "a", None, None, None])
    assert [o.label for o in out] == [None, None, "a", "a", "a", "a", "a", None, None]
    assert segment_events(out) == [(2, SegmentEvent(EVENT_START, "a")), (7, SegmentEvent(EVENT_END, "a"))]


def test_single_flickers_do_not_change_the_label():
    out = run(HysteresisSmoother(enter=2, exit=3), ["a", "a", "b", "a", "c", "a", "b", "a"])
    assert [o.label for o in out][1:] == ["a"] * 7
    assert len(segment_events(out)) == 1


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
    # Below min_confidence, 0.1 names no action: it drops "a", and confirms the peak of a's one decision.
    assert smoother.update("a", 0.1).events == (SegmentEvent(EVENT_ACTION, "a"), SegmentEvent(EVENT_END, "a"))


def test_reset_closes_an_open_segment():
    smoother = HysteresisSmoother(enter=1, exit=1)
    smoother.update("a", 1.0)
    smoother.update("a", 0.5)  # confirms the peak: the segment's action is out before the stream ends
    assert smoother.reset() == (SegmentEvent(EVENT_END, "a"),)
    assert smoother.label is None
    assert smoother.reset() == ()


def test_smoother_refuses_zero_counts():
    with pytest.raises(ValueError, match="enter and exit"):
        HysteresisSmoother(enter=0)


def peaks(detector: PeakDetector, decisions):
    """Index and label of each peak the detector confirms over (label, confidence) decisions."""
    return [(i, p) for i, (label, c) in enumerate(decisions) if (p := detector.update(label, c)) is not None]


def test_a_peak_is_confirmed_one_decision_after_it_by_a_fall_of_drop():
    detector = PeakDetector(drop=0.1, dip=0.5)
    # 0.5 rises to 1.0 at index 3; 0.95 is within 10 % of it, 0.8 is not.
    assert peaks(detector, [("a", 0.5), ("a", 0.8), ("a", 0.9), ("a", 1.0), ("a", 0.95), ("a", 0.8)]) == [(5, "a")]


def test_wobbles_are_one_peak_and_a_deep_valley_separates_two():
    detector = PeakDetector(drop=0.1, dip=0.5)
    shallow = [("a", 1.0), ("a", 0.8), ("a", 1.0), ("a", 0.8)]  # never below half of the peak
    assert peaks(detector, shallow) == [(1, "a")]
    # Down to 0.4 (<= half of 1.0) and back up to 0.9 (>= 0.4 / 0.5): a second performance.
    assert peaks(detector, [("a", 0.4), ("a", 0.6), ("a", 0.9), ("a", 0.7)]) == [(3, "a")]


def test_a_rise_too_small_after_the_valley_is_not_a_peak():
    detector = PeakDetector(drop=0.1, dip=0.5)
    assert peaks(detector, [("a", 1.0), ("a", 0.3), ("a", 0.5), ("a", 0.3)]) == [(1, "a")]  # 0.5 < 0.3 / 0.5


def test_another_label_or_none_ends_a_rise():
    detector = PeakDetector()
    assert peaks(detector, [("a", 0.2), ("a", 0.3), ("b", 0.5), (None, 0.01), ("b", 0.4), ("b", 0.1)]) \
        == [(2, "a"), (3, "b"), (5, "b")]


def test_peak_detector_refuses_bad_ratios():
    for drop, dip in ((0.0, 0.5), (0.1, 1.0), (1.0, 0.5)):
        with pytest.raises(ValueError, match="drop and dip"):
            PeakDetector(drop=drop, dip=dip)


def repetitions(n: int, period: int = 30, width: int = 20, rest: float = 0.02) -> list[float]:
    """Confidences of ``n`` performances: a sine bump ``width`` decisions wide every ``period`` decisions."""
    phase = np.arange(n * period) % period
    return list(np.maximum(rest, np.sin(np.pi * phase / width) * (phase < width)))


def test_every_repetition_inside_a_held_segment_is_an_action():
    smoother = HysteresisSmoother(enter=2, exit=3)
    confidences = repetitions(4)
    out = [smoother.update("a", c, t=k / 10) for k, c in enumerate(confidences)]
    assert all(o.label == "a" for o in out[1:])
    assert segment_events(out) == [(1, SegmentEvent(EVENT_START, "a"))]
    actions = [k for k, o in enumerate(out) if SegmentEvent(EVENT_ACTION, "a") in o.events]
    # One per bump: its top is at phase 10 of each 30, and sin(13 pi / 20) = 0.89 is the first
    # confidence 10 % below it.
    assert actions == [13, 43, 73, 103]


def test_actions_closer_than_the_refractory_time_are_one():
    # Performances 1.2 s apart at 10 decisions a second, each confirmed at phase 7 (sin(0.7 pi) = 0.81):
    # at 0.7, 1.9, 3.1 and 4.3 s.
    confidences = repetitions(4, period=12, width=10)
    def count(refractory_s: float, timed: bool = True) -> int:
        smoother = HysteresisSmoother(refractory_s=refractory_s)
        return sum(EVENT_ACTION in (e.kind for e in smoother.update("a", c, t=k / 10 if timed else None).events)
                   for k, c in enumerate(confidences))
    assert count(1.0) == 4
    assert count(1.5) == 2  # 0.7 and 3.1 s
    assert count(1.5, timed=False) == 4  # without times the refractory time is not applied


def test_a_clock_going_back_does_not_silence_actions():
    smoother = HysteresisSmoother(enter=1, exit=3, refractory_s=1.5)
    # The source restarts at t = 0, 10 s after a peak; the next peak must not wait for t = 11.6.
    times_and_confidences = [(10.0, 0.5), (10.1, 0.2), (10.2, 0.1), (0.0, 0.6), (0.1, 0.2)]
    actions = [t for t, c in times_and_confidences
               if any(e.kind == EVENT_ACTION for e in smoother.update("a", c, t=t).events)]
    # 0.5 falling to 0.2 is a peak, 0.1 its valley; 0.6 rises from it, and 0.2 ends that second peak.
    assert actions == [10.1, 0.1]


def _action_times(smoother: HysteresisSmoother, decisions) -> list[tuple[float, str]]:
    return [(t, e.label) for label, c, t in decisions for e in smoother.update(label, c, t=t).events
            if e.kind == EVENT_ACTION]


def test_a_delayed_action_is_reported_at_the_first_decision_that_late():
    confidences = repetitions(2)  # confirmed at decisions 13 and 43 (see above)
    delayed = HysteresisSmoother(action_delays={"a": 0.45, "b": 2.0})
    at_once = HysteresisSmoother(action_delays={"b": 2.0})
    decisions = [("a", c, k / 10) for k, c in enumerate(confidences)]
    assert [k for k, _ in _action_times(at_once, decisions)] == [1.3, 4.3]
    # 1.3 + 0.45 = 1.75 s: reported at the decision of 1.8 s.
    assert _action_times(delayed, decisions) == [(1.8, "a"), (4.8, "a")]


def test_a_delayed_action_survives_the_label_and_the_stream_ending():
    smoother = HysteresisSmoother(enter=1, exit=1, action_delays={"a": 1.0})
    # "a" peaks (confirmed at 0.2 s, due at 1.2 s), then "b" takes over before the action is due.
    decisions = [("a", 0.5, 0.0), ("a", 0.9, 0.1), ("a", 0.3, 0.2), ("b", 0.8, 0.3), ("b", 0.8, 1.3)]
    events = [(t, e) for label, c, t in decisions for e in smoother.update(label, c, t=t).events]
    assert events[-2:] == [(0.3, SegmentEvent(EVENT_START, "b")), (1.3, SegmentEvent(EVENT_ACTION, "a"))]
    # Held at the end of a stream: reset reports it before the open segment's end.
    smoother = HysteresisSmoother(enter=1, exit=3, action_delays={"a": 5.0})
    assert _action_times(smoother, decisions[:3]) == []
    assert smoother.reset() == (SegmentEvent(EVENT_ACTION, "a"), SegmentEvent(EVENT_END, "a"))
    assert smoother.reset() == ()


def test_a_clock_going_back_reports_held_actions_at_once():
    smoother = HysteresisSmoother(enter=1, exit=3, action_delays={"a": 1.0})
    decisions = [("a", 0.5, 10.0), ("a", 0.2, 10.1), ("a", 0.2, 0.0)]
    assert _action_times(smoother, decisions) == [(0.0, "a")]


def test_an_end_action_comes_with_its_segments_end_and_not_at_its_peaks():
    confidences = repetitions(2)  # one held segment, peaks confirmed at decisions 13 and 43 (see above)
    decisions = [("a", c, k / 10) for k, c in enumerate(confidences)] + [(None, 0.0, 6.0 + k / 10) for k in range(3)]
    decisions += [("b", 0.5, 7.0), ("b", 0.9, 7.1), ("b", 0.3, 7.2)]
    smoother = HysteresisSmoother(enter=2, exit=3, end_actions=("a",))
    events = [(t, e) for label, c, t in decisions for e in smoother.update(label, c, t=t).events]
    # "a" ends at the third decision without it (6.2 s): its one action comes just before that end.
    assert [(t, e.kind) for t, e in events if e.label == "a"] == [(0.1, EVENT_START), (6.2, EVENT_ACTION),
                                                                 (6.2, EVENT_END)]
    # Another label keeps its action at its peak, and a stream ending in a held end-action label reports it.
    assert (7.2, SegmentEvent(EVENT_ACTION, "b")) in events
    smoother = HysteresisSmoother(enter=1, exit=3, end_actions=("b",))
    assert _action_times(smoother, decisions[-3:]) == []
    assert smoother.reset() == (SegmentEvent(EVENT_ACTION, "b"), SegmentEvent(EVENT_END, "b"))


def test_end_actions_closer_than_the_refractory_time_are_one():
    # Two segments of "a" whose ends are 0.3 s apart (enter 1, exit 1).
    decisions = [("a", 0.5, 0.0), (None, 0.0, 0.1), ("a", 0.5, 0.2), (None, 0.0, 0.4)]
    def ends(refractory_s: float) -> list[float]:
        return [t for t, _ in _action_times(HysteresisSmoother(enter=1, exit=1, refractory_s=refractory_s,
                                                               end_actions=("a",)), decisions)]
    assert ends(1.5) == [0.1]
    assert ends(0.2) == [0.1, 0.4]


def test_an_end_action_a_reset_reports_starts_the_refractory_time_too():
    # A gap or reload ends a segment of an end-action label: its action counts, so a segment ended 0.7 s later
    # by the stream's fresh windows reports none.
    smoother = HysteresisSmoother(enter=1, exit=1, end_actions=("a",))
    smoother.update("a", 0.5, t=0.4)
    assert smoother.reset(0.5) == (SegmentEvent(EVENT_ACTION, "a"), SegmentEvent(EVENT_END, "a"))
    assert smoother.last_actions == {"a": 0.5}
    events = [e for label, t in (("a", 1.0), (None, 1.2)) for e in smoother.update(label, 0.5, t=t).events]
    assert [e.kind for e in events] == [EVENT_START, EVENT_END]


def test_action_delays_must_be_finite_and_not_negative():
    for delay in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="action delay of 'a'"):
            HysteresisSmoother(action_delays={"a": delay})
    assert HysteresisSmoother(action_delays={"a": 0.0, "b": 0.5}).action_delays == {"b": 0.5}


def test_no_action_for_a_label_that_is_not_held():
    smoother = HysteresisSmoother(enter=3, exit=3)
    # "b" peaks after one decision but is never adopted; "a" is held throughout.
    decisions = [("a", 0.5), ("a", 0.6), ("a", 0.7), ("b", 0.9), ("a", 0.3), ("a", 0.9), ("a", 0.5)]
    events = [e for label, c in decisions for e in smoother.update(label, c).events]
    assert events == [SegmentEvent(EVENT_START, "a"), SegmentEvent(EVENT_ACTION, "a"),
                      SegmentEvent(EVENT_ACTION, "a")]


def test_low_confidence_dips_separate_repetitions():
    smoother = HysteresisSmoother(enter=1, exit=5, min_confidence=0.2)
    # The dips fall under min_confidence (no action) for fewer than ``exit`` decisions: the label stays.
    out = [smoother.update("a", c) for c in [0.3, 0.6, 0.1, 0.1, 0.5, 0.7, 0.4]]
    assert [o.label for o in out] == ["a"] * 7
    assert [k for k, o in enumerate(out) if o.events and o.events[-1].kind == EVENT_ACTION] == [2, 6]


def test_the_decision_that_drops_the_label_reports_its_rising_peak_just_before_the_end():
    # "a" rises to 0.6, then a decision names "b" or none: it confirms a's peak, and at enter or exit 1 drops "a".
    rising = [("a", 0.3), ("a", 0.4), ("a", 0.5), ("a", 0.6)]
    action, end = SegmentEvent(EVENT_ACTION, "a"), SegmentEvent(EVENT_END, "a")
    for enter, exit, then, want in ((2, 3, "b", [action]), (1, 3, "b", [action, end, SegmentEvent(EVENT_START, "b")]),
                                    (2, 1, "b", [action, end]), (2, 1, None, [action, end]),
                                    (1, 1, None, [action, end])):
        smoother = HysteresisSmoother(enter=enter, exit=exit)
        out = [smoother.update(label, c, t=k / 10) for k, (label, c) in enumerate(rising + [(then, 0.6)] * 3)]
        assert list(out[4].events) == want, (enter, exit, then)
        assert sum(e == action for o in out for e in o.events) == 1


def test_a_stream_ending_mid_rise_reports_that_performance():
    smoother = HysteresisSmoother(enter=1, exit=1)
    smoother.update("a", 0.5, t=0.0)
    smoother.update("a", 0.9, t=0.1)
    assert smoother.reset(0.1) == (SegmentEvent(EVENT_ACTION, "a"), SegmentEvent(EVENT_END, "a"))
    assert smoother.last_actions == {"a": 0.1}
    # The rise is forgotten: the fresh stream's first decision starts a segment and confirms no peak...
    assert smoother.update("a", 0.1, t=0.2).events == (SegmentEvent(EVENT_START, "a"),)
    # ...and one still rising at its end within the refractory time of that action is none.
    smoother.update("a", 0.5, t=0.3)
    assert smoother.reset(0.4) == (SegmentEvent(EVENT_END, "a"),)
    # Nor is a rise of a label not held, nor one of an end-action label, whose action the end brings once.
    smoother = HysteresisSmoother(enter=3, exit=3)
    for label, c in (("a", 0.5), ("a", 0.6), ("a", 0.7), ("a", 0.3), ("b", 0.9)):
        smoother.update(label, c)
    assert smoother.reset() == (SegmentEvent(EVENT_END, "a"),)
    smoother = HysteresisSmoother(enter=1, exit=1, end_actions=("a",))
    smoother.update("a", 0.5)
    smoother.update("a", 0.9)
    assert smoother.reset() == (SegmentEvent(EVENT_ACTION, "a"), SegmentEvent(EVENT_END, "a"))


def test_a_stream_that_goes_on_leaves_a_rise_to_the_frames_after_it():
    # A reload, a restart or a gap: the next windows see the rest of the performance and report it once.
    smoother = HysteresisSmoother(enter=1, exit=1)
    smoother.update("a", 0.5, t=0.0)
    smoother.update("a", 0.9, t=0.1)
    assert smoother.reset(0.1, confirm_rising=False) == (SegmentEvent(EVENT_END, "a"),)
    assert "a" not in smoother.last_actions


def test_the_nearest_neighbor_vetoes_a_label_of_another_class_only():
    from tabow.models.retrieval import Neighbor

    near_b = [Neighbor("b-1", "b", 0.1), Neighbor("a-1", "a", 0.2), Neighbor("a-2", "a", 0.3)]
    assert neighbor_vetoes("a", near_b) and not neighbor_vetoes("b", near_b)
    assert not neighbor_vetoes("a", [])


def test_margin_confidence_is_the_rejection_score_of_the_scores():
    assert margin_confidence(np.array([0.2, 0.5, 0.3]), 0.8) == pytest.approx((1 - 0.3 / 0.5) * 0.8)
    assert margin_confidence(np.array([0.5, 0.5]), 1.0) == 0.0
    assert margin_confidence(np.array([1.0]), 0.3) == 1.0
