"""ZeroMQ CURVE keys for a server whose sockets leave the machine (DESIGN §6).

A key directory holds the server's pair and the public keys of the clients
allowed in::

    DIR/server.key            server public key (give it to every client)
    DIR/server.key_secret     server secret key (stays with the server)
    DIR/clients/NAME.key      an allowed client's public key
    DIR/clients/NAME.key_secret
                              that client's secret key (give it to that client only)

Deleting ``clients/NAME.key`` revokes a client at the next server start, or when a running ``tabow serve``
gets SIGHUP (:meth:`~tabow.engine.server.RecognitionServer.reload_keys`, which also cuts the connections
already made, since keys are checked only at a handshake); adding one admits it the same way.
Keys are the Z85 certificate files of :mod:`zmq.auth`; they are read as text,
never executed.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path

import zmq
import zmq.auth
from zmq.utils import z85
from zmq.auth.thread import ThreadAuthenticator

from tabow.streamer.errors import FormatError

logger = logging.getLogger(__name__)

SERVER_NAME = "server"
CLIENTS_DIR = "clients"
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


@dataclass(frozen=True)
class CurvePair:
    """One CURVE key pair, Z85-encoded (40 bytes each); ``secret`` is None for a public-only certificate."""

    public: bytes
    secret: bytes | None


def check_key_name(name: str) -> str:
    """``name`` if it can name a client's key files; ValueError saying what a name may hold otherwise."""
    if not _NAME.match(name) or name == SERVER_NAME:
        raise ValueError(f"key name {name!r} must be letters, digits, '_', '-', '.' and not {SERVER_NAME!r}")
    return name


def generate_keys(directory: str | Path, clients: tuple[str, ...] = ("client",)) -> list[Path]:
    """Create the server pair and one pair per client, each unless present; returns the files written.

    A pair is present when either of its files is: a new one would lock out the server's clients, or the
    client, that hold it, and a folder with ``server.key`` alone is a client's copy of the server's public
    key.  A public file missing beside its secret is written again from it (and returned).  To replace a
    pair, delete its two files first.  Each pair is written in a private temporary folder
    and moved into place, so a secret key is never readable by other users, not even while it is written.
    """
    directory = Path(directory)
    clients_dir = directory / CLIENTS_DIR
    names = [check_key_name(c) for c in clients]  # before any folder is made
    clients_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for folder, name in [(directory, SERVER_NAME), *((clients_dir, name) for name in names)]:
        public, secret = folder / f"{name}.key", folder / f"{name}.key_secret"
        if not public.exists() and secret.exists():
            written.append(_write_public(public, read_pair(secret).public))
        elif not public.exists():
            written += _create_pair(folder, name)
    return written


def _write_public(path: Path, public: bytes) -> Path:
    """Write ``path``, the public certificate of a pair whose secret is kept, in :mod:`zmq.auth`'s format."""
    staging = path.with_name(f".{path.name}.tmp")
    staging.write_text(f"#   ZeroMQ CURVE Public Certificate, written by tabow keys from {path.name}_secret\n\n"
                       f"metadata\ncurve\n    public-key = \"{public.decode('ascii')}\"\n")
    os.replace(staging, path)
    return path


def _create_pair(folder: Path, name: str) -> list[Path]:
    """``zmq.auth.create_certificates(folder, name)`` with the secret made 0600 before it appears in ``folder``."""
    staging = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=folder))  # mode 0700
    try:
        public, secret = (Path(p) for p in zmq.auth.create_certificates(staging, name))
        secret.chmod(0o600)
        placed = [folder / public.name, folder / secret.name]
        os.replace(secret, placed[1])
        os.replace(public, placed[0])
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return placed


def read_pair(path: str | Path, missing: str = "run `tabow keys`") -> CurvePair:
    """Read a ``.key`` or ``.key_secret`` certificate; FormatError naming the file when it is not one.

    ``missing`` says, when the file is not there, where it comes from.  A secret key other users can read
    is logged as a warning: anyone who can read it can pass for its owner.
    """
    path = Path(path)
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise FormatError(f"CURVE certificate not found ({missing})", path) from None
    except OSError as exc:
        raise FormatError(f"cannot read it ({exc.strerror or exc})", path) from exc
    if not stat.S_ISREG(mode):
        raise FormatError(f"CURVE certificate not found: not a file ({missing})", path)
    try:
        public, secret = zmq.auth.load_certificate(path)
    except PermissionError as exc:
        raise FormatError(f"cannot read it ({exc.strerror})", path) from exc
    except (ValueError, OSError, UnicodeDecodeError) as exc:
        raise FormatError(f"not a CURVE certificate ({exc})", path) from exc
    keys = [k for k in (public, secret) if k is not None]
    if public is None or not all(len(k) == 40 and _is_z85(k) for k in keys):
        raise FormatError("not a CURVE certificate (keys must be 40 Z85 characters)", path)
    if secret is not None and zmq.curve_public(secret) != public:
        # Else a server refused a client holding it as one with "another server's public key".
        raise FormatError("its secret key is not its public key's (one of them was changed): make the pair "
                          "again (delete its two files, run `tabow keys`, and hand the new ones out)", path)
    if secret is not None and mode & 0o077:
        logger.warning("%s: secret key readable by other users (mode %o); chmod 600 it", path, mode & 0o777)
    return CurvePair(public, secret)


def read_public(path: str | Path, missing: str = "run `tabow keys`") -> bytes:
    """The public key of a ``.key`` certificate (see :func:`read_pair`); FormatError naming the file when it
    holds a secret key too: a secret copied where a public key belongs (``server.key_secret`` as a client's
    ``server.key``) connected silently, leaving the server's secret on the client's machine."""
    pair = read_pair(path, missing)
    if pair.secret is not None:
        raise FormatError("holds a secret key where only a public key belongs (a .key_secret copied as .key?): "
                          "delete this copy, put the public .key file here, and keep the secret where it was made",
                          path)
    return pair.public


def _is_z85(key: bytes) -> bool:
    try:
        z85.decode(key)
    except (KeyError, ValueError, TypeError):
        return False
    return True


@dataclass(frozen=True)
class ServerKeys:
    """What a CURVE server needs: its own pair and the folder of allowed client keys."""

    pair: CurvePair
    clients_dir: Path

    @classmethod
    def load(cls, directory: str | Path) -> ServerKeys:
        """Read ``DIR/server.key_secret`` and check ``DIR/clients`` holds at least one client key."""
        directory = Path(directory)
        public_only = (directory / f"{SERVER_NAME}.key").exists()
        pair = read_pair(directory / f"{SERVER_NAME}.key_secret",
                         "this folder holds only the server's public key, as a client's does; serve with the "
                         "folder `tabow keys` made" if public_only else "run `tabow keys`")
        if pair.secret is None:
            raise FormatError("certificate has no secret key", directory / f"{SERVER_NAME}.key_secret")
        public_path = directory / f"{SERVER_NAME}.key"
        if public_only and read_public(public_path) != pair.public:
            raise FormatError(f"is not the public key of {SERVER_NAME}.key_secret beside it, so clients given it "
                              "cannot reach this server: delete it and run `tabow keys` to write it again from the "
                              "secret, then give it to every client", public_path)
        keys = cls(pair, directory / CLIENTS_DIR)
        if not keys.allowed_clients():
            raise FormatError("no allowed client keys (clients/*.key); run `tabow keys`", keys.clients_dir)
        return keys

    def allowed_clients(self) -> dict[str, bytes]:
        """The public key of each client ``clients_dir`` allows now, by name (``NAME.key``); FormatError naming
        the folder or a key file that does not read."""
        try:
            paths = sorted(p for p in self.clients_dir.iterdir() if p.suffix == ".key")
        except FileNotFoundError:
            return {}
        except OSError as exc:
            raise FormatError(f"cannot read the folder of allowed client keys ({exc.strerror or exc})",
                              self.clients_dir) from exc
        return {path.stem: read_public(path) for path in paths}

    def authenticator(self, context: zmq.Context) -> ThreadAuthenticator:
        """A started ZAP handler admitting only the clients in ``clients_dir``; ``stop()`` it when done."""
        auth = ThreadAuthenticator(context, log=logger)
        auth.start()
        auth.configure_curve(domain="*", location=str(self.clients_dir))
        return auth

    def secure(self, sock: zmq.Socket) -> None:
        """Make ``sock`` a CURVE server (call before bind)."""
        sock.curve_secretkey = self.pair.secret
        sock.curve_publickey = self.pair.public
        sock.curve_server = True


@dataclass(frozen=True)
class ClientKeys:
    """What a CURVE client needs: its own pair and the server's public key."""

    pair: CurvePair
    server_public: bytes

    @classmethod
    def load(cls, directory: str | Path, name: str = "client") -> ClientKeys:
        """Read ``DIR/server.key`` and ``DIR/clients/NAME.key_secret``; FormatError naming a missing or bad file."""
        directory = Path(directory)
        origin = "copy it from the server's key folder, made there by `tabow keys`"
        server = read_public(directory / f"{SERVER_NAME}.key", origin)
        path = directory / CLIENTS_DIR / f"{check_key_name(name)}.key_secret"
        client = read_pair(path, origin)
        if client.secret is None:
            raise FormatError("certificate has no secret key", path)
        return cls(client, server)

    def secure(self, sock: zmq.Socket) -> None:
        """Make ``sock`` a CURVE client of that server (call before connect)."""
        sock.curve_secretkey = self.pair.secret
        sock.curve_publickey = self.pair.public
        sock.curve_serverkey = self.server_public


def secure_client(sock: zmq.Socket, directory: str | Path, name: str = "client") -> None:
    """Make ``sock`` a CURVE client of the server whose keys are in ``directory`` (call before connect).

    Reads ``DIR/server.key`` and ``DIR/clients/NAME.key_secret``.
    """
    ClientKeys.load(directory, name).secure(sock)
