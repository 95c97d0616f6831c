"""Where numba keeps the compiled kernels of tabow's ``@njit(cache=True)`` functions.

numba caches them beside their source (``__pycache__``) or in the user's cache folder (``$XDG_CACHE_HOME`` or
``~/.cache``, under ``numba``).  Where it can write neither, as for a system-wide install run by a service
account whose home does not exist, or a read-only container, every cached kernel raised at import ("cannot
cache function …: no locator available"), so not even ``tabow --help`` ran.  The cache then goes to a folder
of the temporary directory.  numba reads ``NUMBA_CACHE_DIR`` when it is first imported, so each tabow package
that compiles kernels calls :func:`choose_cache_dir` before any of its modules imports numba.

A kernel's cache files damaged on the disk (a full disk or a power cut while numba wrote them) made numba raise
at the kernel's first call, ``invalid literal for int()``, ``EOFError`` or ``UnpicklingError``, naming no file,
and so at every later start: :func:`recover_damaged_kernels` removes them and compiles the kernel again.
"""

from __future__ import annotations

import errno
import glob
import logging
import os
import sys
from pathlib import Path

from tabow.streamer.file_writes import private_temp_folder

log = logging.getLogger(__name__)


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


def recover_damaged_kernels() -> None:
    """Make a tabow kernel whose cache files numba cannot load compile afresh instead of raising.

    numba loads a cached kernel at its first call, or while it compiles another kernel that calls it; any
    error there (unpickling a file cut short or overwritten can raise almost anything) now removes that
    kernel's index (``.nbi``) and compiled code (``.nbc``) from the cache folder numba keeps it in, warns
    naming them, and lets numba compile and cache the kernel again.  A cache that cannot be mended so
    raises ``OSError`` naming the folder to delete.  Other packages' kernels are left to numba.  Imports
    numba: call it after :func:`choose_cache_dir`.
    """
    try:
        from numba.core import caching
        load = caching.Cache.load_overload
    except (ImportError, AttributeError):  # another numba's internals: leave its caching as it is
        log.debug("numba has no numba.core.caching.Cache.load_overload; damaged kernel caches are not mended")
        return
    if getattr(load, "_tabow_recovers", False):
        return

    def load_overload(cache, sig, target_context):
        try:
            return load(cache, sig, target_context)
        except Exception as exc:
            if not getattr(cache._py_func, "__module__", "").startswith("tabow."):
                raise
            _remove_kernel_cache(Path(cache._cache_path), cache._impl.filename_base, exc)
            return None  # numba then compiles the kernel and saves it anew

    load_overload._tabow_recovers = True
    caching.Cache.load_overload = load_overload


def _remove_kernel_cache(folder: Path, base: str, exc: Exception) -> None:
    """Remove the cache files numba keeps for one kernel (``<base>.nbi``, ``<base>.<n>.nbc``) in ``folder``."""
    pattern = glob.escape(base)
    files = sorted({*folder.glob(f"{pattern}.nbi"), *folder.glob(f"{pattern}.*.nbc")})
    try:
        for file in files:
            file.unlink(missing_ok=True)
    except OSError as error:
        raise OSError(error.errno or errno.EIO,
                      f"numba's kernel cache in {folder} is damaged ({type(exc).__name__}: {exc}) and "
                      f"{Path(error.filename or folder).name} cannot be removed ({error.strerror}); "
                      "delete that folder") from exc
    log.warning("numba's compiled kernel %s in %s could not be loaded (%s: %s): removed %s; compiling it again",
                base, folder, type(exc).__name__, exc, ", ".join(file.name for file in files) or "no file")
