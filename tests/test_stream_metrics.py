"""Streaming-protocol scores on hand-worked cases: every expected number is derived in the comments."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from tabow.tools.stream_metrics import (
    PRF,
    action_frame_accuracy,
    frame_accuracy,
    frame_confusion,
    match_action_points,
    per_class_frame_accuracy,
    segment_f1,
    segments,
    time_to_label,
)


def frames(*runs: tuple[str, int]) -> np.ndarray:
    """Per-frame labels from (label, length) runs."""
    return np.concatenate([np.full(n, label, dtype="<U8") for label, n in runs])


# truth: a@1.0, a@2.0, b@5.0, b@8.0
# detections: a@1.1, a@1.9, a@2.05, b@5.6, a@8.2, b@8.25; tolerance 0.3
# same-label pairs within 0.3: (t0,d0) 0.1, (t1,d1) 0.1, (t1,d2) 0.05, (t3,d5) 0.25
#   (b@5.6 is 0.6 from b@5.0; a@8.2 has the wrong label for b@8.0)
# the largest one-to-one set holds t0, t1 and t3 (t2 has no pair): t0 with d0, t3 with d5, and t1 with d2
#   rather than d1, the nearer of its two (total 0.4 against 0.45).
TRUTH_T, TRUTH_L = [1.0, 2.0, 5.0, 8.0], ["a", "a", "b", "b"]
DET_T, DET_L = [1.1, 1.9, 2.05, 5.6, 8.2, 8.25], ["a", "a", "a", "b", "a", "b"]


def test_action_points_maximum_matching_and_scores():
    scores = match_action_points(TRUTH_T, TRUTH_L, DET_T, DET_L, tolerance_s=0.3)
    np.testing.assert_array_equal(scores.matches, [[0, 0], [1, 2], [3, 5]])
    np.testing.assert_allclose(scores.latencies_s, [0.1, 0.05, 0.25])
    # overall: 3 matched of 4 true and 6 detections: P = 1/2, R = 3/4, F1 = 2 * 3/8 / (5/4) = 3/5
    assert scores.overall == PRF(0.5, 0.75, pytest.approx(0.6), 4, 6, 3)
    # a: 2 of 2 true, 2 of 4 detections -> P 1/2, R 1, F1 = 2 * 1/2 / (3/2) = 2/3
    assert scores.per_label["a"] == PRF(0.5, 1.0, pytest.approx(2 / 3), 2, 4, 2)
    # b: 1 of 2 true, 1 of 2 detections -> P = R = F1 = 1/2
    assert scores.per_label["b"] == PRF(0.5, 0.5, 0.5, 2, 2, 1)
    assert scores.macro_f1 == pytest.approx((2 / 3 + 1 / 2) / 2)


def test_action_points_to_dict_is_json_with_latency_statistics():
    summary = match_action_points(TRUTH_T, TRUTH_L, DET_T, DET_L, tolerance_s=0.3).to_dict()
    json.dumps(summary, allow_nan=False)
    # matched latencies 0.1, 0.05, 0.25: mean 0.4 / 3, median 0.1; a alone: 0.1 and 0.05, mean 0.075
    assert summary["overall"]["latency"]["mean_s"] == pytest.approx(0.4 / 3)
    assert summary["overall"]["latency"]["median_s"] == pytest.approx(0.1)
    assert summary["per_label"]["a"]["latency"]["mean_s"] == pytest.approx(0.075)
    assert summary["per_label"]["b"]["latency"]["n"] == 1


def test_one_detection_matches_one_action_point_and_tolerance_is_inclusive():
    # two true a's at 0.0 and 1.0, one detection at 0.5: both exactly 0.5 away; it matches one of them
    scores = match_action_points([0.0, 1.0], ["a", "a"], [0.5], ["a"], tolerance_s=0.5)
    assert len(scores.matches) == 1 and scores.matches[0, 1] == 0
    assert (scores.overall.precision, scores.overall.recall) == (1.0, 0.5)
    assert match_action_points([0.0], ["a"], [0.5], ["a"], tolerance_s=0.49).overall.n_matched == 0


def test_matching_pairs_what_closest_first_would_leave_unmatched():
    # a@0 and a@1.5 with detections at 0.8 and 2.4, tolerance 1: the closest pair (1.5, 0.8) first would
    # leave 0 and 2.4 with nothing; the one-to-one matching pairs 0 with 0.8 and 1.5 with 2.4
    scores = match_action_points([0.0, 1.5], ["a", "a"], [0.8, 2.4], ["a", "a"], tolerance_s=1.0)
    np.testing.assert_array_equal(scores.matches, [[0, 0], [1, 1]])
    np.testing.assert_allclose(scores.latencies_s, [0.8, 0.9])
    assert scores.overall.f1 == 1.0


def _largest_matching_brute_force(truth_t, truth_l, det_t, det_l, tolerance_s):
    """The size of the largest one-to-one matching and its least total distance, over every assignment."""
    best = (0, 0.0)
    for chosen in itertools.product(range(-1, len(det_t)), repeat=len(truth_t)):
        used = [j for j in chosen if j >= 0]
        if len(used) != len(set(used)):
            continue
        pairs = [(i, j) for i, j in enumerate(chosen) if j >= 0]
        if all(truth_l[i] == det_l[j] and abs(det_t[j] - truth_t[i]) <= tolerance_s for i, j in pairs):
            size, total = len(pairs), sum(abs(det_t[j] - truth_t[i]) for i, j in pairs)
            if size > best[0] or (size == best[0] and total < best[1] - 1e-12):
                best = (size, total)
    return best


def test_matching_is_the_largest_and_nearest_on_random_events():
    rng = np.random.default_rng(7)
    for _ in range(200):
        n, m = rng.integers(0, 5), rng.integers(0, 6)
        truth_t, det_t = np.sort(rng.uniform(0, 6, n)), rng.uniform(0, 6, m)
        truth_l, det_l = rng.choice(["a", "b"], n), rng.choice(["a", "b"], m)
        scores = match_action_points(truth_t, truth_l, det_t, det_l, tolerance_s=1.0)
        size, total = _largest_matching_brute_force(truth_t, truth_l, det_t, det_l, 1.0)
        assert len(scores.matches) == size
        assert np.abs(scores.latencies_s).sum() == pytest.approx(total)
        assert len(set(scores.matches[:, 1].tolist())) == size
        assert (truth_l[scores.matches[:, 0]] == det_l[scores.matches[:, 1]]).all()


def test_early_detections_have_negative_latency():
    scores = match_action_points([3.0], ["x"], [2.8], ["x"], tolerance_s=0.5)
    np.testing.assert_allclose(scores.latencies_s, [-0.2])


def test_action_points_with_nothing_detected_or_nothing_true():
    none_found = match_action_points([1.0, 2.0], ["a", "b"], [], [], tolerance_s=0.3)
    assert none_found.overall == PRF(0.0, 0.0, 0.0, 2, 0, 0)
    assert none_found.to_dict()["overall"]["latency"]["mean_s"] is None
    nothing_true = match_action_points([], [], [1.0], ["a"], tolerance_s=0.3)
    assert nothing_true.overall == PRF(0.0, 0.0, 0.0, 0, 1, 0)


def test_action_point_input_errors_are_named():
    with pytest.raises(ValueError, match="tolerance_s"):
        match_action_points([1.0], ["a"], [1.0], ["a"], tolerance_s=-1)
    with pytest.raises(ValueError, match="detections"):
        match_action_points([1.0], ["a"], [1.0, 2.0], ["a"], tolerance_s=0.1)
    with pytest.raises(ValueError, match="finite"):
        match_action_points([np.nan], ["a"], [1.0], ["a"], tolerance_s=0.1)


# frame:  0   1   2   3   4   5   6   7
# truth:  ''  ''  a   a   a   b   b   ''
# pred:   ''  a   a   ''  a   b   a   b
TRUTH_F = np.array(["", "", "a", "a", "a", "b", "b", ""])
PRED_F = np.array(["", "a", "a", "", "a", "b", "a", "b"])


def test_frame_accuracy_scores_every_frame_and_action_frame_accuracy_the_actions():
    # all 8 frames, right at 0, 2, 4, 5 -> 4/8: saying "a" over the background at 1 and "b" at 7 costs
    assert frame_accuracy(TRUTH_F, PRED_F) == pytest.approx(0.5)
    # frames in actions 2..6, right at 2, 4, 5 -> 3/5
    assert action_frame_accuracy(TRUTH_F, PRED_F) == pytest.approx(3 / 5)
    assert frame_accuracy(TRUTH_F, PRED_F, ignore="") == pytest.approx(3 / 5)
    # A labeller that never says "no action" is perfect in the actions only.
    assert frame_accuracy(["", "", "a"], ["a", "a", "a"]) == pytest.approx(1 / 3)
    assert action_frame_accuracy(["", "", "a"], ["a", "a", "a"]) == 1.0
    assert frame_accuracy(["", ""], ["", ""]) == 1.0
    assert np.isnan(action_frame_accuracy(["", ""], ["a", ""]))


def test_per_class_frame_accuracy():
    # a: frames 2, 3, 4 -> right at 2, 4 = 2/3; b: frames 5, 6 -> right at 5 = 1/2; '': frames 0, 1, 7 -> 1/3
    assert per_class_frame_accuracy(TRUTH_F, PRED_F) == {"": pytest.approx(1 / 3), "a": pytest.approx(2 / 3),
                                                         "b": 0.5}
    assert per_class_frame_accuracy(TRUTH_F, PRED_F, ignore="") == {"a": pytest.approx(2 / 3), "b": 0.5}


def test_frame_row_reports_both_accuracies_and_the_background_class():
    from tabow.tools.stream_eval import NO_ACTION, FrameRun, frame_row, markdown_table

    row = frame_row([FrameRun("one", 10.0, TRUTH_F, PRED_F), FrameRun("quiet", 10.0, np.array(["", ""]),
                                                                      np.array(["", "a"]))], 0.5)
    assert row["frame_accuracy"] == pytest.approx(5 / 10)
    assert row["action_frame_accuracy"] == pytest.approx(3 / 5)
    assert row["per_class"][NO_ACTION] == {"frame_accuracy": pytest.approx(2 / 5)}
    assert "" not in row["per_class"]
    assert row["streams"] == [{"stream": "one", "frame_accuracy": 0.5, "action_frame_accuracy": pytest.approx(0.6)},
                              {"stream": "quiet", "frame_accuracy": 0.5, "action_frame_accuracy": None}]
    table = markdown_table(row)
    assert "action_frame_accuracy" in table.splitlines()[0] and f"| {NO_ACTION} | 0.400 |" in table
    # Time to label stays over the action segments: a, b of the first stream.
    assert row["time_to_label_median_s"] == pytest.approx(0.0)


def test_frame_rows_and_tables_give_the_share_never_labelled_beside_the_median_time_to_label():
    from tabow.tools.stream_eval import FrameRun, frame_row, markdown_table

    # a: labelled 0.1 s in; b: at once; c: never, so not in the median, and a third of the segments.
    row = frame_row([FrameRun("one", 10.0, np.array(["a", "a", "b", "b", "c", "c"]),
                              np.array(["", "a", "b", "b", "", ""]))], 0.5)
    assert row["time_to_label_median_s"] == pytest.approx(0.05)
    assert row["time_to_label_missed"] == pytest.approx(1 / 3)
    assert (row["per_class"]["c"]["time_to_label_median_s"], row["per_class"]["c"]["time_to_label_missed"]) == \
        (None, 1.0)
    assert row["per_class"]["a"]["time_to_label_missed"] == 0.0
    header, _, overall, *classes = markdown_table(row).splitlines()
    columns = [c.strip() for c in header.split("|")[1:-1]]
    assert columns.index("time_to_label_missed") == columns.index("time_to_label_median_s") + 1
    assert overall.split("|")[1 + columns.index("time_to_label_missed")].strip() == "0.333"
    assert classes[2].split("|")[1 + columns.index("time_to_label_missed")].strip() == "1.000"


def test_frame_confusion_counts():
    labels, counts = frame_confusion(TRUTH_F, PRED_F)
    assert labels == ("", "a", "b")
    # '' frames 0,1,7 -> '', a, b; a frames 2,3,4 -> a, '', a; b frames 5,6 -> b, a
    np.testing.assert_array_equal(counts, [[1, 1, 1], [1, 2, 0], [0, 1, 1]])
    labels, counts = frame_confusion(TRUTH_F, PRED_F, labels=["b", "a"])
    np.testing.assert_array_equal(counts, [[1, 1], [0, 2]])


def test_segments_are_runs_with_exclusive_ends():
    assert segments(TRUTH_F) == [("", 0, 2), ("a", 2, 5), ("b", 5, 7), ("", 7, 8)]
    assert segments([]) == []
    assert segments(["x"]) == [("x", 0, 1)]


# truth: a[0,10)  ''[10,15)  b[15,25)  ''[25,30)  a[30,34)
# pred:  a[0,8) ''[8,10) a[10,13) ''[13,17) b[17,20) ''[20,21) b[21,25) ''[25,30) a[30,34)
#   a[0,8)   vs a[0,10): IoU 8/10 = 0.8
#   a[10,13) overlaps no true a: IoU 0
#   b[17,20) vs b[15,25): IoU 3/10 = 0.3
#   b[21,25) vs b[15,25): IoU 4/10 = 0.4
#   a[30,34) vs a[30,34): IoU 1
SEG_TRUTH = frames(("a", 10), ("", 5), ("b", 10), ("", 5), ("a", 4))
SEG_PRED = frames(("a", 8), ("", 2), ("a", 3), ("", 4), ("b", 3), ("", 1), ("b", 4), ("", 5), ("a", 4))


def test_segment_f1_at_half_iou():
    scores = segment_f1(SEG_TRUTH, SEG_PRED, iou=0.5)
    # TP = the two a's with IoU 0.8 and 1; 3 true and 5 predicted segments:
    # P = 2/5, R = 2/3, F1 = 2 (2/5)(2/3) / (2/5 + 2/3) = (8/15) / (16/15) = 1/2
    assert scores.overall == PRF(0.4, pytest.approx(2 / 3), pytest.approx(0.5), 3, 5, 2)
    # a: 2 of 2 true, 2 of 3 predicted: P 2/3, R 1, F1 = 2 (2/3) / (5/3) = 4/5; b: nothing matched
    assert scores.per_label["a"] == PRF(pytest.approx(2 / 3), 1.0, pytest.approx(0.8), 2, 3, 2)
    assert scores.per_label["b"] == PRF(0.0, 0.0, 0.0, 1, 2, 0)
    json.dumps(scores.to_dict(), allow_nan=False)


def test_segment_f1_matches_each_true_segment_once():
    scores = segment_f1(SEG_TRUTH, SEG_PRED, iou=0.25)
    # in time order b[17,20) comes first and takes b[15,25) (0.3 >= 0.25); b[21,25), though its IoU
    # is higher, finds it taken -> false positive
    # TP 3 of 5 predicted, 3 of 3 true: P 3/5, R 1, F1 = 2 (3/5) / (8/5) = 3/4; b: P 1/2, R 1, F1 2/3
    assert scores.overall == PRF(0.6, 1.0, pytest.approx(0.75), 3, 5, 3)
    assert scores.per_label["b"] == PRF(0.5, 1.0, pytest.approx(2 / 3), 1, 2, 1)


def test_segment_f1_takes_the_best_overlapping_true_segment():
    # truth a[0,4) ''[4,5) a[5,10); one predicted a[0,10): IoU 4/10 with the first, 5/10 with the second
    truth = frames(("a", 4), ("", 1), ("a", 5))
    pred = frames(("a", 10))
    scores = segment_f1(truth, pred, iou=0.5)
    # matched to the second: P 1/1, R 1/2, F1 2/3
    assert scores.overall == PRF(1.0, 0.5, pytest.approx(2 / 3), 2, 1, 1)
    assert segment_f1(truth, pred, iou=0.6).overall.n_matched == 0


def test_segment_f1_of_streams_laid_end_to_end_finds_segments_within_each():
    # Stream 1: a b, predicted right; stream 2: b a, its b missed.  Joined, the first stream's b and the
    # second's b made one true segment the two predicted b's could not match, and the right counts are lost.
    truth = frames(("a", 5), ("b", 5), ("b", 5), ("a", 5))
    pred = frames(("a", 5), ("b", 5), ("", 5), ("a", 5))
    assert segment_f1(truth, pred, iou=0.5, breaks=[10]).overall == PRF(1.0, 0.75, pytest.approx(6 / 7), 4, 3, 3)
    from tabow.tools.stream_eval import FrameRun, frame_row

    runs = [FrameRun("one", 10.0, truth[:10], pred[:10]), FrameRun("two", 10.0, truth[10:], pred[10:])]
    assert frame_row(runs, 0.5)["segment_f1"] == pytest.approx(6 / 7)


def test_time_to_label_per_segment():
    # fps 10; truth ''[0,2) a[2,7) b[7,10) a[10,12)
    truth = frames(("", 2), ("a", 5), ("b", 3), ("a", 2))
    pred = np.array(["", "", "b", "b", "a", "a", "a", "a", "b", "b", "b", "b"])
    result = time_to_label(truth, pred, fps=10.0)
    np.testing.assert_array_equal(result.labels, ["a", "b", "a"])
    np.testing.assert_array_equal(result.starts, [2, 7, 10])
    np.testing.assert_array_equal(result.ends, [7, 10, 12])
    # a[2,7): first right at frame 4 -> 2 frames = 0.2 s; b[7,10): right at 8 -> 0.1 s; a[10,12): never
    np.testing.assert_allclose(result.delays_s, [0.2, 0.1, np.nan])
    table = result.per_label()
    assert table["a"] == {"n": 2, "missed": 0.5, "mean_s": pytest.approx(0.2), "median_s": pytest.approx(0.2)}
    assert table["b"] == {"n": 1, "missed": 0.0, "mean_s": pytest.approx(0.1), "median_s": pytest.approx(0.1)}
    assert result.to_dict()["overall"]["mean_s"] == pytest.approx(0.15)
    json.dumps(result.to_dict(), allow_nan=False)


def test_time_to_label_does_not_count_a_correct_frame_of_the_next_segment():
    # a[0,2) predicted b b; b[2,4) predicted b b: the first correct frame after a's start is frame 2, outside a
    result = time_to_label(["a", "a", "b", "b"], ["b", "b", "b", "b"], fps=2.0)
    np.testing.assert_allclose(result.delays_s, [np.nan, 0.0])


def test_frame_metric_input_errors_are_named():
    with pytest.raises(ValueError, match="equal length"):
        frame_accuracy(["a", "b"], ["a"])
    with pytest.raises(ValueError, match="iou"):
        segment_f1(["a"], ["a"], iou=0.0)
    with pytest.raises(ValueError, match="fps"):
        time_to_label(["a"], ["a"], fps=0)
