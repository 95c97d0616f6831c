"""tabow.tools: the command line, training and evaluations (the application layer)."""

import os
from pathlib import Path

from tabow.models.numba_cache import choose_cache_dir, recover_damaged_kernels

# OpenMP threads with no work sleep instead of spinning. scikit-learn's k-means runs one OpenMP
# thread per core; on the shared 2-core machine the spinning ones took the cores from those with
# work and HDM05's codebook took 19.5 s instead of 11.5 s (same centres). libgomp reads this once,
# when scikit-learn loads it, so it is set here, before any tool imports scikit-learn; a value the
# caller set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
choose_cache_dir(Path(__file__).parent)  # tools.bench compiles kernels of its own
# The engine's folder too, before numba is imported next: every command runs the engine's kernels.
choose_cache_dir(Path(__file__).parents[1] / "engine")
# Every command (serve, train, eval, bench, demo) runs kernels a damaged cache would stop.
recover_damaged_kernels()
