"""Forked workers: the policy for when there are any, and results equal to a loop in this process."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import threadpoolctl

from tabow.tools.workers import fork_context, map_jobs, shared_map

TWO_CORES = len(os.sched_getaffinity(0)) > 1


def _nested_fork_context_is_none() -> bool:
    return fork_context(2) is None


def test_no_workers_from_a_worker_process_or_when_asked_for_one():
    assert fork_context(1) is None
    # The MSRC-12 evaluation trains folds in worker processes; those must not fork workers of their own.
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("fork")) as pool:
        assert pool.submit(_nested_fork_context_is_none).result()


def _row_product(shared: dict, row: int, scale: float) -> tuple[int, float, int]:
    openmp = [info["num_threads"] for info in threadpoolctl.threadpool_info() if info["user_api"] == "openmp"]
    return os.getpid(), float(shared["matrix"][row] @ shared["vector"]) * scale, max(openmp, default=1)


def test_shared_map_returns_what_a_loop_returns_in_the_order_of_the_jobs():
    rng = np.random.default_rng(0)
    shared = {"matrix": rng.normal(size=(12, 50)), "vector": rng.normal(size=50)}
    jobs = [(row, 1.0 + row) for row in range(12)]
    serial = shared_map(_row_product, shared, jobs, workers=1)
    parallel = shared_map(_row_product, shared, jobs, workers=2)
    assert [value for _, value, _ in parallel] == [value for _, value, _ in serial]
    assert {pid for pid, _, _ in serial} == {os.getpid()}
    if TWO_CORES:
        assert os.getpid() not in {pid for pid, _, _ in parallel}
        assert {threads for _, _, threads in parallel} == {1}


def _fails(shared: None, row: int) -> int:
    if row == 2:
        raise ValueError(f"row {row} is bad")
    return row


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_job_raises_its_own_error_in_the_caller(workers):
    with pytest.raises(ValueError, match="row 2 is bad"):
        shared_map(_fails, None, [(k,) for k in range(4)], workers)
    with pytest.raises(ValueError, match="row 2 is bad"):
        list(map_jobs(_fails, [(None, k) for k in range(4)], workers))


def _job_product(row: int, scale: float) -> tuple[int, float, int]:
    return _row_product({"matrix": np.eye(12), "vector": np.arange(12.0)}, row, scale)


def test_map_jobs_yields_what_a_loop_returns_in_the_order_of_the_jobs_on_one_thread_per_worker():
    jobs = [(row, 1.0 + row) for row in range(6)]
    serial = list(map_jobs(_job_product, jobs, workers=1))
    parallel = list(map_jobs(_job_product, jobs, workers=2))
    assert [k for k, _ in parallel] == list(range(6))
    assert [value for _, (_, value, _) in parallel] == [value for _, (_, value, _) in serial] == [
        row * (1.0 + row) for row in range(6)]
    assert {pid for _, (pid, _, _) in serial} == {os.getpid()}
    if TWO_CORES:
        assert os.getpid() not in {pid for _, (pid, _, _) in parallel}
        assert {threads for _, (_, _, threads) in parallel} == {1}


_ORPHANS = """
import os, sys, time
from tabow.tools.workers import map_jobs, shared_map

def job(*args):
    with open(os.path.join(sys.argv[1], str(os.getpid())), "w"):
        pass
    time.sleep(120)

try:
    if sys.argv[2] == "map_jobs":
        list(map_jobs(job, [(), (), ()], 2))
    else:
        shared_map(job, None, [(), (), ()], 2)
except KeyboardInterrupt:
    sys.exit(130)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has died
    except FileNotFoundError:
        return False


@contextlib.contextmanager
def _forked_workers(folder: Path, pool: str):
    """A process running :data:`_ORPHANS` with ``pool``, once its two workers have started; yields it and their
    pids, and kills whatever of them is left."""
    parent = subprocess.Popen([sys.executable, "-c", _ORPHANS, str(folder), pool])
    try:
        deadline = time.monotonic() + 60
        while len(list(folder.iterdir())) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        workers = [int(p.name) for p in folder.iterdir()]
        assert len(workers) == 2 and all(_alive(pid) for pid in workers)
        yield parent, workers
    finally:
        parent.kill()
        for pid in [int(p.name) for p in folder.iterdir()]:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.skipif(not TWO_CORES, reason="workers fork only with two cores")
@pytest.mark.parametrize("pool", ["map_jobs", "shared_map"])
def test_workers_die_with_the_process_that_forked_them(pool, tmp_path):
    with _forked_workers(tmp_path, pool) as (parent, workers):
        parent.send_signal(signal.SIGKILL)  # no chance to shut its pool down
        parent.wait(10)
        deadline = time.monotonic() + 10
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_alive(pid) for pid in workers)


@pytest.mark.skipif(not TWO_CORES, reason="workers fork only with two cores")
@pytest.mark.parametrize("pool", ["map_jobs", "shared_map"])
def test_an_interrupt_of_the_process_that_forked_workers_ends_them_and_their_jobs_at_once(pool, tmp_path):
    with _forked_workers(tmp_path, pool) as (parent, workers):
        # `kill -INT` of the parent alone, as a script or supervisor sends it: the workers never get it, and
        # leaving the pool waited for their two-minute jobs, then ran the third.
        parent.send_signal(signal.SIGINT)
        assert parent.wait(60) == 130
        assert not any(_alive(pid) for pid in workers) and len(list(tmp_path.iterdir())) == 2
