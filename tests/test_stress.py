"""The live fuzz and soak runners, small: exact accounting, and a server process's memory sampled."""

from __future__ import annotations

from engine_support import small_bundle
from tabow.tools.stress import FuzzMessages, expected_outcome, run_fuzz, run_soak


def test_fuzz_messages_are_reproducible_and_mixed():
    seeds = [b"frame.cam/0 \x81\xa1v\x01"]
    first = [m for _, m in zip(range(300), FuzzMessages(seeds, seed=4))]
    assert first == [m for _, m in zip(range(300), FuzzMessages(seeds, seed=4))]
    assert "rejected" in {expected_outcome(m) for m in first}
    assert expected_outcome(b"result.x \x81\xa1v\x01") == expected_outcome(b"frames.cam x") == "rejected"


def test_live_fuzz_counts_every_message_and_the_check_stream_is_exact():
    report = run_fuzz(small_bundle(), 2000, seed=1, idle_s=0.5)
    assert report.server_errors == 0 and report.overflow == 0
    assert report.received == report.sent
    assert report.rejected - report.limit_rejected == report.expected_rejected > 1000
    assert report.check_results > 50 and report.check_mismatches == 0
    assert report.ok


def test_soak_samples_the_server_process(tmp_path):
    model = small_bundle().save(tmp_path / "model.npz")
    report = run_soak(model, minutes=0.1, streams=2, hz=30.0, sample_s=1.0, warmup_s=1.0)
    assert len(report.samples) >= 3 and report.rss_max_mb > 10
    assert report.health["frames"] > 0.8 * report.sent and report.health["streams"] == 2
