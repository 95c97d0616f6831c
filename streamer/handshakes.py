"""Peers a server refused, told by its sockets' monitors.

A peer whose handshake fails never reaches the server's loop: without this a source started without keys
at a CURVE server, or with another server's key, or with keys at a server without them, sends into silence
while the server logs nothing (pyzmq's authenticator says DENIED at DEBUG only).  libzmq tells a bound
socket's monitor why each handshake failed, not who the peer was, and a refused peer reconnects every
~100 ms, so the refusals are counted by reason for ``health`` and logged at a limited rate, each socket's
apart (which tells sources from consumers).
"""

from __future__ import annotations

import logging
import time

import zmq
from zmq.utils.monitor import recv_monitor_message

logger = logging.getLogger(__name__)

_EVENTS = (zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_AUTH
           | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL)
# Each reason's first refusal is logged, then one line per LOG_EVERY_S with the count since.
LOG_EVERY_S = 30.0

# reason → what the peer lacks, for the log line.
_HINTS = {
    "no-curve": "a peer without CURVE keys (a source or consumer started without --curve-keys)",
    "curve-peer": "a peer using CURVE keys, which this server, started without --curve-keys, does not",
    "wrong-server-key": "a peer holding another server's public key (copy this server's server.key to it)",
    "unknown-client-key": "a peer whose client key is not among the allowed (add its public key to "
                          "clients/ of the server's key folder and send the server SIGHUP)",
    "hung-up": "a peer that hung up in the handshake (a client without CURVE keys, whose side saw it first, or "
               "one not speaking ZeroMQ)",
    "hung-up-plain": "a peer that hung up in the handshake (a client using CURVE keys, which this server, "
                     "started without --curve-keys, does not, or one not speaking ZeroMQ)",
    "other": "a peer whose handshake failed",
}


def refusal_reason(event: int, value: int, curve: bool) -> str:
    """The ``health.refused_handshakes`` key of a monitor event's failure on a server with CURVE keys or not."""
    if event == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
        return "unknown-client-key"
    if event == zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL:
        return "hung-up"
    if value == zmq.PROTOCOL_ERROR_ZMTP_MECHANISM_MISMATCH:
        return "no-curve" if curve else "curve-peer"
    if value == zmq.PROTOCOL_ERROR_ZMTP_CRYPTOGRAPHIC:
        return "wrong-server-key"
    return "other"


class HandshakeWatch:
    """Monitors of a server's sockets, counting the handshakes each refused.

    One owner: the server's loop registers :attr:`monitors` with its poller and calls :meth:`read` on the
    ready ones; :meth:`close` closes them before their sockets close.
    """

    def __init__(self, sockets: dict[str, zmq.Socket], curve: bool) -> None:
        self.curve = curve
        self._names = {}
        self.monitors: list[zmq.Socket] = []
        try:
            for name, sock in sockets.items():
                monitor = sock.get_monitor_socket(_EVENTS)
                monitor.linger = 0
                self._names[monitor] = name
                self.monitors.append(monitor)
        except zmq.ZMQError:
            # A monitor left open would hang the context's term() at the server's exit.
            self.close(list(sockets.values()))
            raise
        self.counts: dict[str, int] = {}  # by reason, both sockets (health's refused_handshakes)
        # By socket and reason, for the log: a line naming the frames socket counts that socket's alone.
        self._socket_counts: dict[tuple[str, str], int] = {}
        self._logged: dict[tuple[str, str], tuple[float, int]] = {}

    def read(self, monitor: zmq.Socket) -> None:
        """Count every event waiting on ``monitor``."""
        while monitor.poll(0):
            event = recv_monitor_message(monitor)
            reason = refusal_reason(event["event"], event["value"], self.curve)
            self.counts[reason] = self.counts.get(reason, 0) + 1
            key = (self._names[monitor], reason)
            self._socket_counts[key] = self._socket_counts.get(key, 0) + 1
            self._log(key, event["endpoint"].decode(errors="replace"))

    def read_ready(self, ready: dict[zmq.Socket, int]) -> None:
        """Count the events of every monitor a poll found ``ready``."""
        for monitor in self.monitors:
            if monitor in ready:
                self.read(monitor)

    def _log(self, key: tuple[str, str], endpoint: str) -> None:
        socket_name, reason = key
        now = time.monotonic()
        last = self._logged.get(key)
        if last is not None and now - last[0] < LOG_EVERY_S:
            return
        count = self._socket_counts[key]
        since = count - (last[1] if last else 0)
        hint = _HINTS["hung-up-plain" if reason == "hung-up" and not self.curve else reason]
        # A refusal that goes on is as wrong at its thirtieth second as at its first: both at WARNING.
        logger.log(logging.WARNING, "refused %s on the %s socket %s (%d refusal(s)%s)", hint, socket_name,
                   endpoint, since, "" if last is None else f" in the last {now - last[0]:.0f} s")
        self._logged[key] = (now, count)

    def close(self, sockets: list[zmq.Socket]) -> None:
        """Stop monitoring ``sockets`` and close the monitors, whatever the first step raises."""
        try:
            for sock in sockets:
                try:
                    sock.disable_monitor()
                except zmq.ZMQError:
                    logger.debug("could not stop monitoring a socket", exc_info=True)
        finally:
            for monitor in self.monitors:
                monitor.close()


# A client refused for its key tries again after these seconds, doubling from the first to the last: libzmq
# never does by itself, and each try costs the server a ZAP request and a counted refusal.
RETRY_FIRST_S = 0.5
RETRY_MAX_S = 5.0


class KeyRefusals:
    """A CURVE client socket's monitor, reconnecting each endpoint whose server refused this client's key.

    libzmq takes a server's refusal of an unknown client key (ZAP's status 400) for a protocol error and
    never reconnects that endpoint, where every other refusal (no keys, another server's key) retries every
    ~100 ms: a source or consumer refused once stayed silent after its key was allowed and the server
    restarted.  Here each refused endpoint is disconnected and connected again after a back-off, from
    :data:`RETRY_FIRST_S` doubling to :data:`RETRY_MAX_S`; the first refusal is logged at WARNING with what
    to do, and the handshake that gets through at last.

    One owner: the socket's owner polls :attr:`monitors` with its socket, calls :meth:`read_ready` with what
    the poll found (and after a poll that found nothing, so a retry falls due) and bounds each wait by
    :meth:`wait_ms`; :meth:`close` closes the monitor before the socket closes.
    """

    def __init__(self, sock: zmq.Socket, retry_first_s: float = RETRY_FIRST_S,
                 retry_max_s: float = RETRY_MAX_S) -> None:
        self._socket = sock
        self._monitor = sock.get_monitor_socket(zmq.EVENT_HANDSHAKE_FAILED_AUTH | zmq.EVENT_HANDSHAKE_SUCCEEDED)
        self._monitor.linger = 0
        self.monitors = [self._monitor]
        self.retry_first_s, self.retry_max_s = float(retry_first_s), float(retry_max_s)
        self._connected: set[str] = set()
        self._due: dict[str, float] = {}  # refused endpoint -> when it is connected again
        self._delay: dict[str, float] = {}  # refused endpoint -> the back-off after its next refusal
        self.refusals = 0
        self.refused: set[str] = set()  # endpoints whose last handshake was a refusal of this client's key

    def connected(self, endpoint: str) -> None:
        """Note that the owner connected ``endpoint`` (a bound endpoint's refusals are of its peers, not ours)."""
        self._connected.add(endpoint)

    def wait_ms(self, timeout_ms: float | None) -> float | None:
        """``timeout_ms`` (None: no limit), or less when a retry falls due sooner."""
        if not self._due:
            return timeout_ms
        due_ms = max(0.0, min(self._due.values()) - time.monotonic()) * 1000.0
        return due_ms if timeout_ms is None else min(timeout_ms, due_ms)

    def read_ready(self, ready: dict[zmq.Socket, int] | None = None) -> None:
        """Read the monitor's events if ``ready`` holds it (None: look), then reconnect what is due."""
        if ready is None or self._monitor in ready:
            while self._monitor.poll(0):
                event = recv_monitor_message(self._monitor)
                self._take(event["event"], event["endpoint"].decode(errors="replace"))
        if self._due:
            now = time.monotonic()
            for endpoint in [e for e, due in self._due.items() if due <= now]:
                del self._due[endpoint]
                try:
                    self._socket.disconnect(endpoint)
                except zmq.ZMQError:  # the refused connection is gone already; connecting again is what counts
                    logger.debug("disconnecting refused %s", endpoint, exc_info=True)
                self._socket.connect(endpoint)

    def _take(self, event: int, endpoint: str) -> None:
        # The event names the address connected to: a host name resolved (localhost: 127.0.0.1).
        if endpoint not in self._connected:
            if len(self._connected) != 1:
                return
            endpoint = next(iter(self._connected))
        if event == zmq.EVENT_HANDSHAKE_SUCCEEDED:
            if endpoint in self.refused:
                logger.warning("the CURVE server at %s admits this client's key now", endpoint)
            self.refused.discard(endpoint)
            self._delay.pop(endpoint, None)
            return
        self.refusals += 1
        if endpoint not in self.refused and endpoint not in self._delay:
            logger.warning("the CURVE server at %s refused this client's key: its public key (clients/NAME.key "
                           "beside the NAME.key_secret this client uses) is not in the clients/ folder of the "
                           "server's key folder; copy it there and send the server SIGHUP (or restart it). Trying "
                           "again every %g s at most", endpoint, self.retry_max_s)
        self.refused.add(endpoint)
        delay = self._delay.get(endpoint, self.retry_first_s)
        self._due[endpoint] = time.monotonic() + delay
        self._delay[endpoint] = min(2 * delay, self.retry_max_s)

    def close(self) -> None:
        """Stop monitoring the socket and close the monitor (the socket stays the owner's to close)."""
        try:
            self._socket.disable_monitor()
        except zmq.ZMQError:
            logger.debug("could not stop monitoring a socket", exc_info=True)
        finally:
            self._monitor.close()
