"""Where numba keeps the compiled kernels of tabow's ``@njit(cache=True)`` functions.

numba caches them beside their source (``__pycache__``) or in the user's cache folder (``$XDG_CACHE_HOME`` or
``~/.cache``, under ``numba``).  Where it can write neither, as for a system-wide install run by a service
account whose home does not exist, or a read-only container, every cached kernel raised at import ("cannot
cache function …: no locator available"), so not even ``tabow --help`` ran.  The cache then goes to a folder
of the temporary directory.  numba reads ``NUMBA_CACHE_DIR`` when it is first imported, so each tabow package
that compiles kernels calls :func:`choose_cache_dir` before any of its modules imports numba.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from tabow.streamer.file_writes import private_temp_folder


def choose_cache_dir(package: Path) -> None:
    """Point numba's cache into the temporary directory when it could write neither beside ``package``'s
    sources nor in the user's cache folder (and nobody chose one with ``NUMBA_CACHE_DIR``)."""
    if "NUMBA_CACHE_DIR" in os.environ or "numba" in sys.modules:
        return
    if _can_create(package / "__pycache__") or _can_create(_user_cache()):
        return
    os.environ["NUMBA_CACHE_DIR"] = str(private_temp_folder("tabow-numba"))


def _user_cache() -> Path | None:
    """numba's user-wide cache folder, or None for a user without a home (no HOME, no passwd entry)."""
    if os.environ.get("XDG_CACHE_HOME"):
        return Path(os.environ["XDG_CACHE_HOME"]) / "numba"
    try:
        return Path.home() / ".cache" / "numba"
    except RuntimeError:
        return None


def _can_create(folder: Path | None) -> bool:
    """Whether ``folder`` is, or could be made, a folder this process writes in."""
    if folder is None:
        return False
    for path in (folder, *folder.parents):
        if path.exists():
            return path.is_dir() and os.access(path, os.W_OK | os.X_OK)
    return False
