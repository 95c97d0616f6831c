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


def test_a_shared_temporary_folder_of_the_cache_s_name_is_not_taken(tmp_path, monkeypatch):
    from tabow.streamer.file_writes import private_temp_folder

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    planted = tmp_path / f"tabow-numba-{os.getuid()}"
    planted.mkdir(mode=0o777)
    planted.chmod(0o777)  # as another user could have made it, for us to load their pickles
    chosen = private_temp_folder("tabow-numba")
    assert chosen != planted and chosen.parent == tmp_path and chosen.stat().st_mode & 0o077 == 0


def test_numba_caches_in_the_temporary_directory_where_it_can_write_nowhere_else(tmp_path):
    # Nothing can be made below a plain file, whoever runs this (root included).
    blocker = tmp_path / "file"
    blocker.write_text("")
    chosen = Path(_chosen(blocker / "pkg", blocker))
    # A folder of the temporary directory only this user may write in: numba's cache index is a pickle.
    assert chosen.parent == Path(tempfile.gettempdir()) and chosen.name.startswith("tabow-numba-")
    assert chosen.stat().st_mode & 0o077 == 0 and chosen.stat().st_uid == os.getuid()
    # Where the user's cache folder, or the sources', can be made, numba keeps its own choice.
    assert _chosen(blocker / "pkg", tmp_path / "home") == "None"
    assert _chosen(tmp_path / "pkg", blocker) == "None"
