"""A stop that a signal handler may ask for, and the exit status that says who asked.

Python runs a signal handler in the main thread between two of its bytecodes, and that may be inside
``threading.Event.wait`` while it holds the event's lock: an ``Event.set`` in the handler then waits for a
lock its own thread holds, for ever.  ``tabow replay`` paces its frames with ``stop.wait``, so a stop signal
hung it, rarely (a scratch loop of waits hit it within seconds; the suite's SIGHUP test once in CI).  A
handler therefore only notes the signal and puts the request on a SimpleQueue, whose ``put`` is reentrant,
and a thread of this module's own sets the event.
"""

from __future__ import annotations

import os
import queue
import signal
import threading

_relay_guard = threading.Lock()
_relay: tuple[queue.SimpleQueue[threading.Event], threading.Thread] | None = None


def _relay_queue() -> queue.SimpleQueue[threading.Event]:
    """The queue whose events the relay thread sets, the thread started when none runs (a forked child has
    the parent's queue but not its thread)."""
    global _relay
    with _relay_guard:
        if _relay is None or not _relay[1].is_alive():
            requests: queue.SimpleQueue[threading.Event] = queue.SimpleQueue()
            thread = threading.Thread(target=_set_each, args=(requests,), name="tabow-stop-relay", daemon=True)
            thread.start()
            _relay = (requests, thread)
        return _relay[0]


def _set_each(requests: queue.SimpleQueue[threading.Event]) -> None:
    while True:
        requests.get().set()


def _relay_again_in_child() -> None:
    """A forked child has the parent's requests but no relay thread: one of its own, if the parent had one."""
    global _relay, _relay_guard
    _relay_guard = threading.Lock()  # another thread of the parent's may have held it as the process forked
    had, _relay = _relay is not None, None
    if had:
        _relay_queue()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_relay_again_in_child)


class StopRequest(threading.Event):
    """Set by the first stop signal (give :meth:`by_signal` to :func:`~tabow.engine.server.on_stop_signals`),
    whose number ``signum`` keeps: the status a command exits with says who stopped it (:meth:`status`)."""

    def __init__(self) -> None:
        super().__init__()
        self.signum: int | None = None
        _relay_queue()

    def by_signal(self, signum: int) -> None:
        """Ask to stop, noting ``signum`` if it is the first signal to ask; safe in a signal handler.

        :meth:`is_set` is true from here on; a thread in :meth:`wait` wakes as the relay thread sets the
        event, at once."""
        if self.signum is None:
            self.signum = signum
        _relay[0].put(self)  # the module's relay of now: a forked child's, not the parent's

    def is_set(self) -> bool:
        return self.signum is not None or super().is_set()

    def wait(self, timeout: float | None = None) -> bool:
        # Asked by a signal: true without taking the lock, which the interrupted wait may hold.
        return self.signum is not None or super().wait(timeout)

    def status(self, finished: int = 0) -> int:
        """The exit status of a command that did what a stop asks of it (its streams ended, what came written):
        128 + the signal's number (130, 129) when a person interrupted it, with Ctrl-C or by closing its
        terminal, as a shell reports a command those signals ended; ``finished``, the status of the command's
        own end, when it was not stopped or SIGTERM stopped it, a supervisor's way to stop it (timeout,
        docker stop, systemd), to which 0 says it stopped cleanly."""
        interrupts = {signal.SIGINT} | ({signal.SIGHUP} if hasattr(signal, "SIGHUP") else set())
        return 128 + self.signum if self.signum in interrupts else finished
