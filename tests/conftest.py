"""Shared fixtures: where the real datasets are, and whether missing data fails or skips."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def data_root() -> Path:
    """``$TABOW_DATA`` if set, else ``../shared/data`` beside the repository."""
    env = os.environ.get("TABOW_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


def require_dataset(name: str) -> Path:
    """Path of one dataset folder; skips the test when absent, fails instead under TABOW_REQUIRE_DATA=1."""
    path = data_root() / name
    if not path.is_dir():
        message = f"dataset {name!r} not found at {path} (set TABOW_DATA)"
        if os.environ.get("TABOW_REQUIRE_DATA") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture(scope="session")
def hdm05_dir() -> Path:
    return require_dataset("hdm05")


@pytest.fixture(scope="session")
def hdm05_sample_dir() -> Path:
    return require_dataset("hdm05-sample")


@pytest.fixture(scope="session")
def msr_dir() -> Path:
    return require_dataset("msr-action3d")


@pytest.fixture(scope="session")
def msrc12_dir() -> Path:
    return require_dataset("msrc12")


@pytest.fixture(scope="session")
def cmu_dir() -> Path:
    return require_dataset("cmu-mocap6")
