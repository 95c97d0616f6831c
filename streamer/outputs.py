"""Checks on files and folders about to be written, made before the work that fills them.

A recording, a trained model or an evaluation's report can take minutes to make; finding only then that its
folder is missing loses it.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

from .errors import FormatError
from .npz import KIND_NAMES, npz_kind

# What a command writes, by the ``kind`` its check is given: the project's archives, and reports (which no
# archive of the project's is, so each of those is kept).
WRITTEN_NAMES = {**KIND_NAMES, "report": "a report"}


def check_output_file(path: str | Path, suffix: str | None = None, kind: str | None = None) -> None:
    """Refuse a file that could not be written where it is named, or would be written under another name,
    or would replace one of the project's files of another kind.

    Parameters
    ----------
    path : path
        The file to be written; it may exist (it is replaced).
    suffix : str, optional
        The ending it must have: numpy's ``savez`` adds ``.npz`` to a name without it.
    kind : str, optional
        What is written, as :func:`~tabow.streamer.npz.npz_kind` names it (``"model"``, ``"recording"``), or
        ``"report"`` (JSON): an existing ``.npz`` of another kind (a clip a model would be trained on, a model
        a recording would end) is refused; one of the same kind is replaced, as a retrained model replaces the
        one served.

    Raises
    ------
    ValueError
        The name does not end in ``suffix``.
    OSError
        Its folder is missing (:class:`FileNotFoundError`), not a folder (:class:`NotADirectoryError`) or
        cannot be written (:class:`PermissionError`); the path is a folder (:class:`IsADirectoryError`);
        or it holds a file of another kind (:class:`FileExistsError`).
    """
    path = Path(path)
    if suffix is not None and path.suffix != suffix:
        raise ValueError(f"{path} must end in {suffix}: it would be written as {path}{suffix}")
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "a folder, not a file to write", str(path))
    folder = path.parent
    if not folder.exists():
        raise FileNotFoundError(errno.ENOENT, "no folder to write it in", str(folder))
    _check_folder(folder)
    if kind is not None and path.is_file():
        _check_replaceable(path, kind)


def _check_replaceable(path: Path, kind: str) -> None:
    try:
        found = npz_kind(path)
    except FormatError:
        return  # not readable as an archive at all: nothing of the project's is lost by replacing it
    if found != kind:
        raise FileExistsError(errno.EEXIST, f"{KIND_NAMES[found]}, which this would replace with "
                              f"{WRITTEN_NAMES[kind]}; remove it or name another file", str(path))


def check_output_folder(path: str | Path) -> None:
    """Refuse a folder that could not be made, or written into: its nearest existing part must be a writable
    folder (the folders below it are created).

    Raises
    ------
    OSError
        The nearest existing part is not a folder (:class:`NotADirectoryError`) or cannot be written
        (:class:`PermissionError`).
    """
    existing = Path(path).absolute()
    while not existing.exists():
        existing = existing.parent
    _check_folder(existing)


def _check_folder(folder: Path) -> None:
    if not folder.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "not a folder to write in", str(folder))
    if not os.access(folder, os.W_OK):
        raise PermissionError(errno.EACCES, "cannot write in", str(folder))
