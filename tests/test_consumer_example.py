"""docs/consumer.py, run as a subprocess against a real results publisher."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tabow.streamer.protocol import HealthMessage, ResultMessage
from tabow.streamer.publishers import Publisher

CONSUMER = Path(__file__).resolve().parents[1] / "docs" / "consumer.py"


def _result(seq: int, label: str | None) -> ResultMessage:
    neighbors = [{"clip": "HDM_bd_squat1Reps_001_120", "label": "squat", "chi2": 0.25}] if label else []
    return ResultMessage("cam/0", seq, seq / 30, label, 0.8, [{"label": "squat", "score": 0.8}],
                         (max(0, seq - 30), seq), neighbors, 3.0, "start" if seq == 30 else None,
                         None if label else "still")


def test_consumer_prints_results_and_health() -> None:
    with Publisher("tcp://127.0.0.1:*", bind=True, linger_ms=0) as pub:
        proc = subprocess.Popen([sys.executable, str(CONSUMER), pub.endpoint, "--count", "3", "--timeout", "10"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert pub.wait_for_subscribers(2, timeout_s=20.0)
            pub.publish(_result(30, "squat"))
            pub.publish(HealthMessage({"frames_in": 31, "dropped": 0}))
            pub.publish(_result(33, None))
            out, err = proc.communicate(timeout=20)
        finally:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    lines = out.splitlines()
    assert len(lines) == 3
    assert "cam/0 seq=30 label=squat confidence=0.80" in lines[0]
    assert "HDM_bd_squat1Reps_001_120[squat] chi2=0.250" in lines[0] and "event=start" in lines[0]
    assert lines[1] == "health dropped=0 frames_in=31"
    assert "label=(no action: still)" in lines[2] and "neighbours: -" in lines[2]


def test_consumer_times_out_without_a_publisher() -> None:
    with Publisher("tcp://127.0.0.1:*", bind=True, linger_ms=0) as pub:
        proc = subprocess.run([sys.executable, str(CONSUMER), pub.endpoint, "--count", "1", "--timeout", "0.3"],
                              capture_output=True, text=True, timeout=20)
    assert proc.returncode == 1 and "timeout" in proc.stderr
