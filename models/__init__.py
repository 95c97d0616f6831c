"""tabow.models."""

from pathlib import Path

from .numba_cache import choose_cache_dir

choose_cache_dir(Path(__file__).parent)
