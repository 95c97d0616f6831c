"""ZeroMQ endpoints: whether one is well formed, whether a bound one reaches beyond this machine, and the
warning when it does unsecured."""

from __future__ import annotations

import errno
import ipaddress
import logging
import os
import socket
import stat
from pathlib import Path

import zmq

# Transports no other machine can reach.
_LOCAL_TRANSPORTS = ("ipc", "inproc")
# Linux's flag of a loopback interface in /sys/class/net/NAME/flags.
_IFF_LOOPBACK = 0x8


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


def _host(endpoint: str) -> str | None:
    """The host of a ``tcp://`` or ``ws(s)://`` endpoint (``[src;]host:port[/path]``), None for other transports."""
    transport, _, rest = endpoint.partition("://")
    if transport not in ("tcp", "ws", "wss"):
        return None
    return rest.rpartition(";")[2].partition("/")[0].rpartition(":")[0].strip("[]")


def unresolved_host(endpoint: str) -> str | None:
    """The host of a ``tcp://`` or ``ws(s)://`` endpoint when it does not resolve here, else None (an address,
    ``*``, a name that resolves, another transport).  A connecting socket says nothing of it: ZeroMQ resolves
    in the background and retries, so a mistyped host looks like a server that is not running."""
    host = _host(endpoint)
    if not host or host == "*":
        return None
    try:
        socket.getaddrinfo(host, None)
    except (OSError, UnicodeError):  # socket.gaierror, or a name no resolver takes (a label over 63 bytes)
        return host
    return None


def bind(sock: zmq.Socket, endpoint: str) -> None:
    """Bind ``sock`` to ``endpoint``, refusing an ``ipc://`` path that another process is bound to, as a tcp
    port in use is refused.

    ZeroMQ removes whatever is at an ipc path before binding it, so a second server silently took the first
    one's endpoint (the first then heard nothing more), or removed a file that was no socket at all.  A socket
    file no process holds, left by one that ended, is taken.  Two processes checking at the same instant can
    still both bind.

    Raises
    ------
    zmq.ZMQError
        ``EADDRINUSE`` when a process is bound to the path, ``EEXIST`` when the path is no socket; or
        ZeroMQ's own error.
    """
    path = endpoint[len("ipc://"):] if endpoint.startswith("ipc://") else ""
    # "*" asks ZeroMQ for a fresh name, "@" is Linux's abstract namespace, where a second bind fails by itself.
    if path and path != "*" and not path.startswith("@"):
        _refuse_held_path(endpoint, path)
    sock.bind(endpoint)


def _refuse_held_path(endpoint: str, path: str) -> None:
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return  # nothing there (or nothing this process may look at, which ZeroMQ's bind then reports)
    if not stat.S_ISSOCK(mode):
        raise zmq.ZMQError(errno.EEXIST, f"{path} exists and is no socket (addr={endpoint!r}): binding there "
                                         "would remove it")
    # A datagram connect to a stream socket's path fails at once with EPROTOTYPE when a process is bound
    # there, and ECONNREFUSED when none is, without a connection the bound server would see (a stream
    # connect is a peer hanging up in its handshake, which it logs as a refused one).
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(path)
        except OSError as exc:
            if exc.errno != errno.EPROTOTYPE:
                return  # ECONNREFUSED: a file left by a process that ended; or a check this path cannot take
    raise zmq.ZMQError(zmq.EADDRINUSE, f"Address already in use (addr={endpoint!r}): another process is bound to "
                                       f"{path}")


def is_local(endpoint: str) -> bool:
    """Whether a socket bound at ``endpoint`` is out of other machines' reach: IPC, in-process, or a host that
    is a loopback address, a loopback interface's name (ZeroMQ binds ``tcp://lo:5555`` on 127.0.0.1), or a
    name resolving to loopback addresses alone.  Anything else, ``*`` and a name that does not resolve
    included, is taken as exposed."""
    host = _host(endpoint)
    if host is None:
        return endpoint.partition("://")[0] in _LOCAL_TRANSPORTS
    if not host or host == "*":
        return False
    try:
        return ipaddress.ip_address(host.partition("%")[0]).is_loopback
    except ValueError:
        pass
    # ZeroMQ takes an interface's name before a host name when it binds.
    if host in {name for _, name in socket.if_nameindex()}:
        try:
            return bool(int(Path(f"/sys/class/net/{host}/flags").read_text(), 16) & _IFF_LOOPBACK)
        except (OSError, ValueError):  # no sysfs (not Linux): not known to be loopback
            return False
    try:
        addresses = {info[4][0] for info in socket.getaddrinfo(host, None)}
    except (OSError, UnicodeError):
        return False
    return bool(addresses) and all(ipaddress.ip_address(a.partition("%")[0]).is_loopback for a in addresses)


def warn_if_exposed(endpoint: str, log: logging.Logger, exposure: str) -> None:
    """Unless ``endpoint`` is local, log that a socket bound there without CURVE keys lets anyone who reaches
    it do what ``exposure`` says."""
    if not is_local(endpoint):
        log.warning("%s is not loopback and has no CURVE keys: anyone who reaches it can %s (use --curve-keys)",
                    endpoint, exposure)
