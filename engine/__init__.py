"""tabow.engine."""

from pathlib import Path

from tabow.models.numba_cache import choose_cache_dir

choose_cache_dir(Path(__file__).parent)
