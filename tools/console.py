"""The ``tabow`` console script.

It holds a server's SIGHUP before importing the command line: those imports take about a second, in which a
hangup (a retraining script's, racing the server's start) would end the process.  A Ctrl-C in them is the
one-line interruption every command's is, not a traceback through numba's imports.
"""

from __future__ import annotations

import sys


def entry() -> int:
    """Run ``tabow`` with ``sys.argv``'s arguments."""
    command = next((arg for arg in sys.argv[1:] if not arg.startswith("-")), None)
    try:
        if command == "serve":
            from tabow.tools.hangups import hold

            hold()
        from tabow.tools.cli import entry as run

        return run()
    except KeyboardInterrupt:
        # As tabow.tools.cli.main says it of an interrupt inside a command (this one came before the command ran).
        print(f"tabow{' ' + command if command else ''}: interrupted", file=sys.stderr)
        return 130
