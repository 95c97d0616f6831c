"""numba's cache where neither the sources' folder nor the user's cache folder can be written, and damaged."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from permissions import permissions_enforced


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


# A tabow kernel called directly, or loaded from the cache while numba compiles a kernel that calls it.
_KERNEL_RUN = """
import sys
import numpy as np
import tabow.tools  # noqa: F401  (as every tabow command does)
from numba import njit
from tabow.models.retrieval import _chi2_rows

@njit
def caller(h, H, rows, out):
    _chi2_rows(h, H, rows, out)

out = np.empty(2)
h, H = np.array([1.0, 2.0, 3.0]), np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 1.0]])
(caller if sys.argv[1] == "nested" else _chi2_rows)(h, H, np.arange(2), out)
print(out.tolist())
"""


def _run_kernel(cache: Path, how: str, prefix: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    return subprocess.run([*prefix, sys.executable, "-c", _KERNEL_RUN, how], env=env, capture_output=True,
                          text=True, timeout=300)


def _kernel_files(cache: Path) -> tuple[Path, Path]:
    (index,) = cache.rglob("retrieval._chi2_rows-*.nbi")
    (data,) = cache.rglob("retrieval._chi2_rows-*.nbc")
    return index, data


@pytest.mark.parametrize(("damage", "how"), [("overwritten", "direct"), ("emptied", "nested"),
                                             ("index cut", "nested")])
def test_a_damaged_kernel_cache_is_removed_and_the_kernel_compiled_again(tmp_path, damage, how):
    assert _run_kernel(tmp_path, how).stdout.strip() == "[0.0, 1.0]"
    index, data = _kernel_files(tmp_path)
    # As a full disk or a power cut while numba writes leaves them: numba raised at every later start.
    if damage == "overwritten":
        data.write_text("garbage\n")
    elif damage == "emptied":
        data.write_bytes(b"")
    else:
        index.write_bytes(index.read_bytes()[:20])
    run = _run_kernel(tmp_path, how)
    assert run.returncode == 0 and run.stdout.strip() == "[0.0, 1.0]", run.stderr
    (warning,) = [line for line in run.stderr.splitlines() if "could not be loaded" in line]
    assert str(index.parent) in warning and data.name in warning and index.name in warning
    # Cached afresh: the next start loads it without a word.
    again = _run_kernel(tmp_path, how)
    assert again.stdout.strip() == "[0.0, 1.0]" and "could not be loaded" not in again.stderr


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root, to give the cache's files to another user")
def test_a_damaged_kernel_cache_that_cannot_be_removed_names_the_folder_to_delete(tmp_path):
    enforced = permissions_enforced()
    assert _run_kernel(tmp_path, "direct").returncode == 0
    index, data = _kernel_files(tmp_path)
    data.write_text("garbage\n")
    # Another user's files in a folder numba may write in but not remove them from (a sticky folder).
    folder = index.parent
    folder.chmod(0o1777)
    for path in (folder, index, data):
        os.chown(path, 65534, 65534)
    run = _run_kernel(tmp_path, "nested", enforced)
    assert run.returncode != 0
    last = run.stderr.strip().splitlines()[-1]
    assert str(folder) in last and "delete that folder" in last and data.name in last
