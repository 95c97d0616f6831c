"""ZeroMQ endpoints: whether one is well formed, whether a bound one reaches beyond this machine, and the
warning when it does unsecured."""

from __future__ import annotations

import logging
import socket

# Endpoints no other machine can reach.
_LOCAL_PREFIXES = ("tcp://127.", "tcp://localhost:", "tcp://[::1]", "ws://127.", "ws://localhost:", "ws://[::1]",
                   "wss://127.", "wss://localhost:", "wss://[::1]", "ipc://", "inproc://")


# ZeroMQ's transports; its own refusal of anything else says only "Invalid argument".
TRANSPORTS = ("tcp://", "ipc://", "inproc://", "pgm://", "epgm://", "ws://", "wss://", "tipc://", "vmci://")
ENDPOINT_FORM = "an endpoint looks like tcp://127.0.0.1:5555 (or ipc://PATH)"


def check_endpoint(endpoint: str | bytes) -> str:
    """``endpoint`` as text (given as bytes too, as pyzmq takes it), if it names a transport and, for tcp, a
    host and a port 0-65535 or ``*``.

    Raises
    ------
    ValueError
        Naming the endpoint and what it lacks.  ZeroMQ itself takes a larger port modulo 65536, binding
        or connecting where nobody looks, and says only "Invalid argument" of a missing transport.
    """
    text = endpoint.decode("utf-8", errors="replace") if isinstance(endpoint, bytes) else endpoint
    if not isinstance(text, str) or not text.startswith(TRANSPORTS):
        raise ValueError(f"{endpoint!r} names no transport: {ENDPOINT_FORM}")
    if text.startswith("tcp://"):
        host, colon, port = text[len("tcp://"):].rpartition(":")
        if not colon or not host:
            raise ValueError(f"{endpoint!r} needs a host and a port: {ENDPOINT_FORM}")
        if port != "*" and not (port.isdigit() and int(port) <= 65535):
            raise ValueError(f"{endpoint!r}: the port must be 0-65535 or *, got {port!r}")
    return text


def unresolved_host(endpoint: str) -> str | None:
    """The host of a ``tcp://`` or ``ws(s)://`` endpoint when it does not resolve here, else None (an address,
    ``*``, a name that resolves, another transport).  A connecting socket says nothing of it: ZeroMQ resolves
    in the background and retries, so a mistyped host looks like a server that is not running."""
    transport, _, rest = endpoint.partition("://")
    if transport not in ("tcp", "ws", "wss"):
        return None
    host = rest.rpartition(";")[2].partition("/")[0].rpartition(":")[0].strip("[]")  # [src;]host:port[/path]
    if not host or host == "*":
        return None
    try:
        socket.getaddrinfo(host, None)
    except (OSError, UnicodeError):  # socket.gaierror, or a name no resolver takes (a label over 63 bytes)
        return host
    return None


def is_local(endpoint: str) -> bool:
    """Whether ``endpoint`` is loopback, IPC or in-process."""
    return endpoint.startswith(_LOCAL_PREFIXES)


def warn_if_exposed(endpoint: str, log: logging.Logger, exposure: str = "inject frames and read results") -> None:
    """Unless ``endpoint`` is local, log that a socket bound there without CURVE keys lets anyone who reaches
    it do what ``exposure`` says."""
    if not is_local(endpoint):
        log.warning("%s is not loopback and has no CURVE keys: anyone who reaches it can %s (use --curve-keys)",
                    endpoint, exposure)
