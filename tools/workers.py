"""Forked worker processes for the offline tools, each on one BLAS and one OpenMP thread.

Fork, not spawn: a worker starts at once, does not re-import the caller's main module, and receives
what :func:`shared_map` shares with it by inheriting the parent's memory instead of by pickling (a
split's frame features or clip encodings can be hundreds of megabytes).  One thread per worker: the
workers are what uses the cores, and GNU OpenMP is not fork-safe once its thread pool has started.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import threadpoolctl

# In a worker process: what the pool's initializer handed it.
_shared: Any = None


def fork_context(n_jobs: int) -> multiprocessing.context.BaseContext | None:
    """The start method for worker processes, or None to run in this process.

    None for ``n_jobs`` < 2, off Linux, on one core, and inside a worker process (the MSRC-12 evaluation
    trains folds in workers; those must not fork workers of their own).
    """
    if n_jobs < 2 or not sys.platform.startswith("linux") or multiprocessing.parent_process() is not None:
        return None
    if len(os.sched_getaffinity(0)) < 2:
        return None
    return multiprocessing.get_context("fork")


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """BLAS and OpenMP limited to one thread inside the block, so results do not depend on the core count."""
    with threadpoolctl.threadpool_limits(limits=1):
        yield


_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Have Linux stop this worker process when the process that forked it dies: a `tabow eval` killed
    (SIGTERM, SIGKILL) would otherwise leave its workers computing on for the rest of their jobs.

    Strictly, Linux signals when the *thread* that forked the worker ends; every pool here is opened and
    shut inside one call of the thread that uses it, so that thread outlives its workers' jobs.
    """
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):  # not glibc/Linux: fork_context forks only on Linux anyway
        return
    parent = multiprocessing.parent_process()
    if parent is not None and os.getppid() != parent.pid:  # it died before the request was made
        os._exit(1)


@contextlib.contextmanager
def process_pool(workers: int, context: multiprocessing.context.BaseContext,
                 initializer: Callable[..., None] | None = None, initargs: tuple = ()) -> Iterator[ProcessPoolExecutor]:
    """A :class:`ProcessPoolExecutor` of ``workers`` processes that ends them at once when the block is left by
    an exception (a KeyboardInterrupt above all), cancelling the jobs not yet started.

    Leaving ``with ProcessPoolExecutor(...)`` waits for the running jobs (and starts the queued ones): a
    ``kill -INT`` of `tabow train`, which its calibration worker never gets, took about 95 s to act on; a
    Ctrl-C reaches a terminal's whole process group, but each worker then carried on with the next job.
    """
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=initializer, initargs=initargs)
    try:
        yield pool
    except BaseException:
        _end_now(pool)
        raise
    pool.shutdown(wait=True)


def _end_now(pool: ProcessPoolExecutor) -> None:
    if hasattr(pool, "terminate_workers"):  # Python 3.14 on
        pool.terminate_workers()
        return
    processes = list((getattr(pool, "_processes", None) or {}).values())  # the pool's own record of them
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(5.0)


def dying_with_this_process() -> Callable[[], None] | None:
    """A ``preexec_fn`` for :class:`subprocess.Popen` that has Linux send the child SIGTERM when this process
    dies, as :func:`die_with_parent` does for a forked worker (None elsewhere): a `tabow bench` killed left its
    `tabow serve` running with no parent.  The child is forked by the thread that starts it, and Linux signals
    when that thread ends: start it from a thread that outlives it (the main one)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # looked up here: the child only calls it
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def set_death_signal() -> None:
        prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # it died before the request was made
            os._exit(1)

    return set_death_signal


def _one_thread() -> None:
    die_with_parent()
    threadpoolctl.threadpool_limits(limits=1)


def _install(shared: Any) -> None:
    global _shared
    _shared = shared
    _one_thread()


def _call(fn: Callable[..., Any], job: tuple) -> Any:
    return fn(_shared, *job)


def shared_map(fn: Callable[..., Any], shared: Any, jobs: Sequence[tuple], workers: int) -> list[Any]:
    """``[fn(shared, *job) for job in jobs]``, in up to ``workers`` forked processes when :func:`fork_context`
    allows them.

    ``fn`` must be a module-level function (it is pickled by name); ``shared`` reaches the workers by fork.
    Results come in the order of ``jobs``.
    """
    context = fork_context(workers)
    if context is None or len(jobs) < 2:
        return [fn(shared, *job) for job in jobs]
    with process_pool(min(workers, len(jobs)), context, _install, (shared,)) as pool:
        return list(pool.map(_call, [fn] * len(jobs), jobs))


def map_jobs(fn: Callable[..., Any], jobs: Sequence[tuple], workers: int) -> Iterator[tuple[int, Any]]:
    """``(k, fn(*jobs[k]))`` in the order of ``jobs``, each as soon as it and those before it are done, in up to
    ``workers`` forked processes on one thread each when :func:`fork_context` allows them.

    Each job is pickled to its worker (a stream protocol's folds and takes; ``fn`` goes by name), where
    :func:`shared_map` hands one large input to every worker by fork instead.
    """
    context = fork_context(workers)
    if context is None or len(jobs) < 2:
        for k, job in enumerate(jobs):
            yield k, fn(*job)
        return
    with process_pool(min(workers, len(jobs)), context, _one_thread) as pool:
        futures = [pool.submit(fn, *job) for job in jobs]
        for k, future in enumerate(futures):
            yield k, future.result()
