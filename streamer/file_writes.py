"""Files replaced whole (written beside their path and renamed over it), and private folders for caches."""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import signal
import stat
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO


def replace_file(path: str | Path, write: Callable[[BinaryIO], object]) -> Path:
    """Write ``path`` with ``write(file)``, the file appearing whole or not at all; returns ``path``.

    The file is written beside ``path`` and renamed over it, so a reader never meets a half-written
    file: a server reloading its model (SIGHUP) while ``tabow train --out`` rewrites it, or a reader still
    holding the old file open, which keeps reading the old one.  A failed write leaves any earlier file and
    raises ``OSError`` naming ``path``.  A file rewritten keeps its permissions (and its owner and group
    where the writer may set them): a recording of people made private stays private.  A symbolic link is
    followed, so the file it names is rewritten and the link stays; a hard link is not kept.  In the main
    thread the stop signals wait for the write to end (:func:`_stop_signals_held`).
    """
    path = Path(path)
    partial = None
    with _stop_signals_held():
        try:
            target = _link_target(path)
            partial = _partial_name(target)
            fd = os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # 0o666 less the umask, as open's
            with os.fdopen(fd, "wb") as file:
                if target.exists():
                    _keep_access(file.fileno(), target.stat())
                write(file)
                file.flush()
                _sync(file.fileno())
            os.replace(partial, target)
        except BaseException as exc:
            if partial is not None:
                with contextlib.suppress(OSError):
                    partial.unlink(missing_ok=True)
            if isinstance(exc, OSError):
                reason = f"cannot write {path}: {exc.strerror or exc}"
                raise (OSError(exc.errno, reason) if exc.errno else OSError(reason)) from exc
            raise
    return path


@contextlib.contextmanager
def _stop_signals_held() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP held while the block runs, then delivered to the handlers there before it.

    A signal whose default action ends the process (a hangup as the terminal closes, SIGTERM) ended it in
    the middle of a write, leaving the hidden partial file and no file, and a KeyboardInterrupt left no file;
    held, each acts once the file is whole.  Only the main thread may set handlers: elsewhere none is held.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    held = [sig for sig in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None))
            if sig is not None and signal.getsignal(sig) is not None]  # None: a handler not set from Python
    previous = {sig: signal.signal(sig, lambda signum, _: came.append(signum)) for sig in held}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for signum in dict.fromkeys(came):
            signal.raise_signal(signum)


def replace_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` whole or not at all (:func:`replace_file`): a report an evaluation
    took an hour for is never left half-written."""
    return replace_file(path, lambda file: file.write(text.encode("utf-8")))


def _link_target(path: Path) -> Path:
    """The file a symbolic link names (``path`` itself when it is none)."""
    if not path.is_symlink():
        return path
    try:
        return path.resolve()
    except RuntimeError as exc:  # Python 3.11 raises this on a loop of links
        raise OSError(errno.ELOOP, "a loop of symbolic links") from exc


def _partial_name(target: Path) -> Path:
    """Where ``target`` is written before it is renamed: hidden, unique and within the 255 bytes a name may take
    (a name near that limit is cut, in whole characters)."""
    stem = target.name.encode()[:200].decode(errors="ignore")
    return target.with_name(f".{stem}.{secrets.token_hex(4)}.partial")


def _keep_access(fd: int, before: os.stat_result) -> None:
    os.fchmod(fd, stat.S_IMODE(before.st_mode))
    # Only a privileged writer may give the file back to its owner; the group (a server's) is worth a try.
    for uid in (before.st_uid, -1):
        with contextlib.suppress(PermissionError):
            os.fchown(fd, uid, before.st_gid)
            return


def _sync(fd: int) -> None:
    """Flush the file to the disk before it replaces the old one; file systems that cannot (some network and
    FUSE mounts) keep what they have."""
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
            raise


def private_temp_folder(prefix: str) -> Path:
    """``<tmp>/<prefix>-<uid>``, made private to this user, so later runs find their cache again; a fresh
    folder of random name when that one is not this user's own and private (numba's cache index is a
    pickle: a folder another user could write in would run their code)."""
    uid = getattr(os, "getuid", lambda: None)()
    folder = Path(tempfile.gettempdir()) / f"{prefix}-{uid if uid is not None else 'user'}"
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
        st = folder.lstat()
        if stat.S_ISDIR(st.st_mode) and (uid is None or st.st_uid == uid) and not st.st_mode & 0o077:
            return folder
    except OSError:
        pass
    return Path(tempfile.mkdtemp(prefix=f"{prefix}-"))
