"""The project's ``.npz`` files (clips, recordings, model bundles): writing them whole, and opening them once it is
known they are archives."""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import stat
import zipfile
from pathlib import Path

import numpy as np

from .errors import FormatError

# A zip archive's first bytes: a local file header, or the end record of an empty archive.
ZIP_SIGNATURES = (b"PK\x03\x04", b"PK\x05\x06")


def open_npz(path: str | Path, error: type[FormatError] = FormatError) -> np.lib.npyio.NpzFile:
    """``np.load(path, allow_pickle=False)`` of an ``.npz`` archive, to be used as a context manager.

    Without this check numpy takes a file that is not a zip archive for a pickle (refused with advice to
    trust it) or for one ``.npy`` array (which has no entries).

    Raises
    ------
    FormatError
        Of type ``error``, naming the file: it cannot be opened, or it is not a zip archive.
    """
    try:
        with open(path, "rb") as file:
            head = file.read(8)
    except OSError as exc:
        raise error(f"cannot open it ({exc.strerror or exc})", path) from exc
    if head[:4] not in ZIP_SIGNATURES:
        raise error(f"not an .npz archive (it begins {head!r}; an .npz file is a zip archive)", path)
    return np.load(path, allow_pickle=False)


# What each kind of the project's archives is called in messages.
KIND_NAMES = {"clip": "a clip file", "model": "a model bundle", "recording": "a recording",
              "other": "an .npz archive that is no tabow clip, model bundle or recording"}


def npz_kind(path: str | Path) -> str:
    """Which of the project's files an ``.npz`` archive is, by its entries: ``"clip"`` (``positions``),
    ``"model"`` (``metadata``), ``"recording"`` (``format``; reading it says what else is wrong) or
    ``"other"`` (none of these: numpy's archive of something else).

    Raises
    ------
    FormatError
        Naming the file: it cannot be opened, is not a zip archive, or its directory is unreadable (truncated).
    """
    try:
        with open_npz(path) as data:
            files = set(data.files)
    except FormatError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise FormatError(f"not a readable .npz file (truncated?): {exc}", path) from exc
    return next((kind for key, kind in (("positions", "clip"), ("metadata", "model"), ("format", "recording"))
                 if key in files), "other")


def write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """``np.savez_compressed`` of ``arrays``, the file appearing whole or not at all; returns the path written
    (``.npz`` appended when missing, as numpy does).

    The archive is written beside ``path`` and renamed over it, so a reader never meets a half-written
    file: a server reloading its model (SIGHUP) while ``tabow train --out`` rewrites it, or a reader still
    holding the old file open, which keeps reading the old one.  A failed write leaves any earlier file and
    raises ``OSError`` naming ``path``.  A file rewritten keeps its permissions (and its owner and group
    where the writer may set them): a recording of people made private stays private.  A symbolic link is
    followed, so the file it names is rewritten and the link stays; a hard link is not kept.
    """
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    partial = None
    try:
        target = _link_target(path)
        partial = _partial_name(target)
        fd = os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # 0o666 less the umask, as numpy's
        with os.fdopen(fd, "wb") as file:
            if target.exists():
                _keep_access(file.fileno(), target.stat())
            np.savez_compressed(file, **arrays)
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
