"""`tabow bench faults`, short: each record is complete and the stale count sees a stream that did not start afresh.

The times themselves are the benchmark's business, not a test's: only their
presence and how they relate are checked here.
"""

from __future__ import annotations

import json

import pytest

from engine_support import small_bundle
from tabow.engine.recognizer import StreamRecognizer
from tabow.tools.faults import (FaultSetup, FaultTimings, Recovery, assess, fault_clip, looped_frame, markdown,
                               run_faults)

SHORT = dict(before_s=1.5, after_s=0.5)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return small_bundle().save(tmp_path_factory.mktemp("fault-bench") / "model.npz")


def test_a_pause_record_is_complete_and_its_times_relate(model):
    # Exact agreement after each fault is tests/test_faults.py's job; a loaded machine can let one
    # result of this short run race the idle expiry, so the counts are reported, not pinned, here.  The
    # benchmark's own pause and expiry: with a 0.5 s expiry a sender stalled by a loaded machine ended the
    # stream a second time.
    report = run_faults(model, hz=30.0, scenarios=("pause",), timings=FaultTimings(**SHORT))
    [paused] = report["scenarios"]
    assert paused["results"] > 0 and paused["first_correct_s"] is not None
    assert paused["stale"] + paused["missing"] <= paused["results"] // 2
    assert paused["first_result_s"] <= paused["first_correct_s"] <= paused["live_s"]
    assert paused["window_fill_s"] == pytest.approx(22 / 30) and paused["startup_s"] == 0  # 23 of 30 frames
    assert paused["beyond_s"] == pytest.approx(paused["first_correct_s"] - paused["window_fill_s"])
    assert paused["server"]["dropped"] == 0 and paused["server"]["ends"] == 1  # the pause expired the stream
    table = markdown(report)
    assert "| pause |" in table and "30 Hz" in table
    assert json.loads(json.dumps(report)) == report


def test_a_pause_shorter_than_the_idle_expiry_is_counted_stale(model):
    # The server keeps the stream through a short pause, so the windows after it still hold frames
    # from before: not what a fresh engine fed the resumed frames gives.
    report = run_faults(model, hz=30.0, scenarios=("pause",), timings=FaultTimings(**SHORT, pause_s=0.3, idle_s=5.0))
    record = report["scenarios"][0]
    assert record["server"]["ends"] == 0
    assert record["stale"] > 0


def test_assess_counts_stale_and_missing_results_and_times_the_first_correct():
    reference = [(10, "a", (1, 10), None), (13, "a", (4, 13), None), (16, "b", (7, 16), None),
                 (16, "b", (7, 16), "start")]
    after = [(100.5, (9, "x", (0, 9), None)), (101.0, reference[0]), (101.2, reference[2]), (101.3, reference[3])]
    record = assess(Recovery("test", "now", window_fill_s=0.5), after, cleared=100.0, reference=reference,
                    due=lambda seq: 100.4 + (seq - 10) / 8)
    assert (record.results, record.stale, record.missing) == (4, 1, 1)
    assert record.first_result_s == pytest.approx(0.5) and record.first_correct_s == pytest.approx(1.0)
    assert record.first_correct_age_s == pytest.approx(0.6) and record.beyond_s == pytest.approx(0.5)
    assert record.live_s == pytest.approx(1.2)  # the first correct result whose newest frame is < 0.1 s old


@pytest.mark.parametrize("hz", [2.0, 3.0, 7.0, 30.0, 120.0])
def test_the_inherent_window_fill_is_the_time_of_the_frame_that_allows_the_first_decision(hz):
    # At 2 Hz the 1 s window is 2 frames, and the second, 0.5 s after the first, allows a decision; counting
    # MIN_FILL of the window's seconds (0.75 s) put the first result before its inherent time.
    bundle = small_bundle()
    setup = FaultSetup(None, bundle, fault_clip(bundle, hz), FaultTimings())
    recognizer = StreamRecognizer(bundle, hop=1)  # a decision at every frame: no decision grid
    first = next(seq for seq in range(10 * round(hz)) if recognizer.process(looped_frame(setup.clip, seq)))
    assert setup.fill_s == pytest.approx(first / hz)
