"""A stop request asked for by a signal handler, which may run inside the request's own wait."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from tabow.tools.stop_request import StopRequest


def _asked_inside_its_wait(stop: StopRequest) -> None:
    # Where a handler can find its thread: in Event.wait, between taking the event's lock and waiting on it.
    with stop._cond:
        stop.by_signal(signal.SIGINT)


def test_a_stop_asked_by_a_handler_inside_its_wait_returns_and_sets_the_request():
    stop = StopRequest()
    handler = threading.Thread(target=_asked_inside_its_wait, args=(stop,), daemon=True)
    handler.start()
    handler.join(5.0)
    assert not handler.is_alive()  # Event.set there waited for ever on the lock its own thread held
    assert stop.is_set() and stop.wait(0) and stop.status() == 130


def test_a_thread_waiting_on_a_request_wakes_when_a_signal_asks_for_the_stop():
    stop = StopRequest()
    woke = threading.Event()
    waiter = threading.Thread(target=lambda: woke.set() if threading.Event.wait(stop, 30.0) else None, daemon=True)
    waiter.start()
    stop.by_signal(signal.SIGTERM)
    waiter.join(10.0)
    assert woke.is_set() and stop.status() == 0


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_request_made_before_a_fork_wakes_a_waiting_thread_in_the_child():
    # The child has the parent's request but not the parent's relay thread.
    stop = StopRequest()
    pid = os.fork()
    if pid == 0:
        woke = threading.Event()
        waiter = threading.Thread(target=lambda: threading.Event.wait(stop, 30.0) and woke.set(), daemon=True)
        waiter.start()
        time.sleep(0.1)
        stop.by_signal(signal.SIGTERM)
        os._exit(0 if woke.wait(10.0) else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
