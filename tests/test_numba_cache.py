"""numba's cache where neither the sources' folder nor the user's cache folder can be written."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path


def _chosen(package: Path, home: Path) -> str:
    """NUMBA_CACHE_DIR as a fresh interpreter (numba not yet imported) leaves it for ``package`` and ``home``."""
    code = ("import os; from pathlib import Path; from tabow.models.numba_cache import choose_cache_dir; "
            f"choose_cache_dir(Path({str(package)!r})); print(os.environ.get('NUMBA_CACHE_DIR'))")
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env["HOME"] = str(home)
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_numba_caches_in_the_temporary_directory_where_it_can_write_nowhere_else(tmp_path):
    # Nothing can be made below a plain file, whoever runs this (root included).
    blocker = tmp_path / "file"
    blocker.write_text("")
    user = getattr(os, "getuid", lambda: "user")()
    assert _chosen(blocker / "pkg", blocker) == str(Path(tempfile.gettempdir()) / f"tabow-numba-{user}")
    # Where the user's cache folder, or the sources', can be made, numba keeps its own choice.
    assert _chosen(blocker / "pkg", tmp_path / "home") == "None"
    assert _chosen(tmp_path / "pkg", blocker) == "None"
