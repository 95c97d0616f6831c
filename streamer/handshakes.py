"""Peers a server refused, told by its sockets' monitors.

A peer whose handshake fails never reaches the server's loop: without this a source started without keys
at a CURVE server, or with another server's key, or with keys at a server without them, sends into silence
while the server logs nothing (pyzmq's authenticator says DENIED at DEBUG only).  libzmq tells a bound
socket's monitor why each handshake failed, not who the peer was, and a refused peer reconnects every
~100 ms, so the refusals are counted by reason for ``health`` and logged at a limited rate.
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
                          "clients/ of the server's key folder and restart the server)",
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
        self.counts: dict[str, int] = {}
        self._logged: dict[str, tuple[float, int]] = {}

    def read(self, monitor: zmq.Socket) -> None:
        """Count every event waiting on ``monitor``."""
        while monitor.poll(0):
            event = recv_monitor_message(monitor)
            reason = refusal_reason(event["event"], event["value"], self.curve)
            self.counts[reason] = self.counts.get(reason, 0) + 1
            hint = _HINTS["hung-up-plain" if reason == "hung-up" and not self.curve else reason]
            self._log(reason, hint, self._names[monitor], event["endpoint"].decode(errors="replace"))

    def read_ready(self, ready: dict[zmq.Socket, int]) -> None:
        """Count the events of every monitor a poll found ``ready``."""
        for monitor in self.monitors:
            if monitor in ready:
                self.read(monitor)

    def _log(self, reason: str, hint: str, socket_name: str, endpoint: str) -> None:
        now = time.monotonic()
        last = self._logged.get(reason)
        if last is not None and now - last[0] < LOG_EVERY_S:
            return
        since = self.counts[reason] - (last[1] if last else 0)
        # A refusal that goes on is as wrong at its thirtieth second as at its first: both at WARNING.
        logger.log(logging.WARNING, "refused %s on the %s socket %s (%d refusal(s)%s)", hint, socket_name,
                   endpoint, since, "" if last is None else f" in the last {now - last[0]:.0f} s")
        self._logged[reason] = (now, self.counts[reason])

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
