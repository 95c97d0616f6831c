"""The ``tabow`` console script.

It holds a server's SIGHUP before importing the command line: those imports take about a second, in which a
hangup (a retraining script's, racing the server's start) would end the process.
"""

from __future__ import annotations

import sys


def entry() -> int:
    """Run ``tabow`` with ``sys.argv``'s arguments."""
    command = next((arg for arg in sys.argv[1:] if not arg.startswith("-")), None)
    if command == "serve":
        from tabow.tools.hangups import hold

        hold()
    from tabow.tools.cli import entry as run

    return run()
