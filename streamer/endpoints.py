"""Whether a bound ZeroMQ endpoint reaches beyond this machine, and the warning when it does unsecured."""

from __future__ import annotations

import logging

# Endpoints no other machine can reach.
_LOCAL_PREFIXES = ("tcp://127.", "tcp://localhost:", "tcp://[::1]", "ipc://", "inproc://")


def is_local(endpoint: str) -> bool:
    """Whether ``endpoint`` is loopback, IPC or in-process."""
    return endpoint.startswith(_LOCAL_PREFIXES)


def warn_if_exposed(endpoint: str, log: logging.Logger, exposure: str = "inject frames and read results") -> None:
    """Unless ``endpoint`` is local, log that a socket bound there without CURVE keys lets anyone who reaches
    it do what ``exposure`` says."""
    if not is_local(endpoint):
        log.warning("%s is not loopback and has no CURVE keys: anyone who reaches it can %s (use --curve-keys)",
                    endpoint, exposure)
