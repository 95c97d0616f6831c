"""The project's ``.npz`` files (clips, recordings, model bundles): writing them whole, and opening them once it is
known they are archives."""

from __future__ import annotations

import zipfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from .errors import FormatError
from .file_writes import replace_file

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
    """Which of the project's files an ``.npz`` archive is, by its entries (:func:`kind_of_entries`).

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
    return kind_of_entries(files)


def kind_of_entries(files: Iterable[str]) -> str:
    """Which of the project's files an archive of these entries is: ``"clip"`` (``positions``), ``"model"``
    (``metadata``), ``"recording"`` (``format``; reading it says what else is wrong) or ``"other"`` (none of
    these: numpy's archive of something else)."""
    files = set(files)
    return next((kind for key, kind in (("positions", "clip"), ("metadata", "model"), ("format", "recording"))
                 if key in files), "other")


def write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """``np.savez_compressed`` of ``arrays``, the file appearing whole or not at all
    (:func:`~tabow.streamer.file_writes.replace_file`); returns the path written (``.npz`` appended when
    missing, as numpy does)."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    return replace_file(path, lambda file: np.savez_compressed(file, **arrays))
