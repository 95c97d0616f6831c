"""SIGHUP held while ``tabow serve`` starts: its default action would end the process before the server can
take it as the request to reload its model."""

from __future__ import annotations

import signal
import threading
from typing import Any


class HeldHangups:
    """SIGHUP noted (``came``) instead of ending the process, for a reload once the server serves;
    ``release()`` puts the previous handler back.  Only the main thread may set handlers (and not every
    platform has SIGHUP): elsewhere this notes nothing."""

    def __init__(self) -> None:
        self.came = False
        self._previous = None
        if hasattr(signal, "SIGHUP") and threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGHUP, self._note)

    def _note(self, *_: Any) -> None:
        self.came = True

    def release(self) -> None:
        """Put the previous handler back and stop holding."""
        previous = self.handover()
        if previous is not None:
            signal.signal(signal.SIGHUP, previous)

    def handover(self) -> Any:
        """Stop holding, leaving whatever handler is installed now (one a caller put in place of the hold's);
        returns the handler before the hold, for the caller to put back in its turn (None: none was held)."""
        global _held
        previous, self._previous = self._previous, None
        if _held is self:
            _held = None
        return previous


_held: HeldHangups | None = None


def hold() -> HeldHangups:
    """The hangups held since the first call not yet released: the console script holds them before its
    imports, and ``tabow serve`` goes on holding the same until it serves."""
    global _held
    if _held is None:
        _held = HeldHangups()
    return _held
