"""Running a process that meets file permissions, root included."""

from __future__ import annotations

import os
import shutil

import pytest


def permissions_enforced() -> tuple[str, ...]:
    """The command prefix under which a process meets file permissions: none for a user; for root, setpriv
    dropping the capabilities that override them (skips the test where it is missing)."""
    if os.geteuid() != 0:
        return ()
    if not shutil.which("setpriv"):
        pytest.skip("root ignores file permissions, and setpriv, to make it meet them, is missing")
    return ("setpriv", "--bounding-set=-dac_override,-dac_read_search,-fowner", "--inh-caps=-all")
