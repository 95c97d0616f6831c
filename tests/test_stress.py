"""The live fuzz and soak runners, small: exact accounting, a server process's memory sampled, and a soak whose
server dies reporting what it measured."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zmq

from engine_support import small_bundle
from tabow.tools.cli import main
from tabow.tools.stress import FuzzMessages, HealthWatch, expected_outcome, run_fuzz, run_soak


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
    assert report.health["frames"] == report.sent and report.health["streams"] == 2
    assert report.server_exit is None and report.lost == 0 and report.ok


def _serving_child() -> tuple[int, str] | None:
    """This process's ``tabow serve`` child: its pid and results endpoint."""
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            ppid = next(line.split()[1] for line in status.read_text().splitlines() if line.startswith("PPid:"))
            argv = (status.parent / "cmdline").read_bytes().decode().split("\0")
        except (OSError, StopIteration):
            continue  # gone meanwhile
        if int(ppid) == os.getpid() and "serve" in argv:
            return int(status.parent.name), argv[argv.index("--results") + 1]
    return None


def _kill_the_server_at_once(killed: list[int]) -> None:
    """SIGKILL the soak's server as soon as it is started, most likely before it answers."""
    deadline = time.monotonic() + 60
    while (child := _serving_child()) is None:
        assert time.monotonic() < deadline, "no server child"
        time.sleep(0.02)
    os.kill(child[0], signal.SIGKILL)
    killed.append(child[0])


def _kill_the_server_once_sampled(killed: list[int]) -> None:
    """Wait for the soak's server, let it run past the soak's first memory sample, then SIGKILL it."""
    deadline = time.monotonic() + 60
    while (child := _serving_child()) is None:
        assert time.monotonic() < deadline, "no server child"
        time.sleep(0.1)
    pid, results = child
    with zmq.Context() as context:
        watch = HealthWatch(context, results)
        try:
            while watch.latest.get("frames", 0) == 0:  # the soak's frames flow
                assert time.monotonic() < deadline, "the server never counted a frame"
                time.sleep(0.1)
        finally:
            watch.close()
    time.sleep(8.0)  # past the first sample (7.5 s into a 30 s run)
    os.kill(pid, signal.SIGKILL)
    killed.append(pid)


def _soak_killed_by(killer: Callable[[list[int]], None], model: Path,
                    capsys: pytest.CaptureFixture) -> tuple[int, dict, str]:
    """``tabow bench soak`` (30 s) with ``killer`` killing its server in a thread: exit code, report, stderr."""
    killed: list[int] = []
    thread = threading.Thread(target=killer, args=(killed,), daemon=True)
    thread.start()
    code = main(["bench", "soak", "--minutes", "0.5", "--streams", "2", "--hz", "30", "--model", str(model)])
    thread.join(5)
    out, err = capsys.readouterr()
    assert killed, "the killer found no server"
    return code, json.loads(out), err


def test_a_soak_whose_server_dies_reports_what_it_measured_and_fails(tmp_path, capsys):
    code, report, err = _soak_killed_by(_kill_the_server_once_sampled, small_bundle().save(tmp_path / "m.npz"), capsys)
    assert code == 1 and report["server_exit"] == -signal.SIGKILL and report["ok"] is False
    assert 0 < report["died_after_s"] < 30 and report["sent"] > 0
    # Measured until the death: the memory samples and the server's last counters.
    assert report["samples"] and report["rss_max_mb"] > 10 and report["health"]["frames"] > 0
    assert f"the server process died after {report['died_after_s']:g} s of 30 (exit code -9)" in err
    assert "Traceback" not in err


def test_a_soak_whose_server_dies_while_starting_says_so_and_fails(tmp_path, capsys):
    code, report, err = _soak_killed_by(_kill_the_server_at_once, small_bundle().save(tmp_path / "m.npz"), capsys)
    assert code == 1 and report["ok"] is False and report["server_exit"] == -signal.SIGKILL
    assert "tabow bench soak: the server process died " in err and "Traceback" not in err
