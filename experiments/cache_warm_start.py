"""HDM05's parse cache: the CPU time of a warm start, every one of the 287 clips read from the cache.

    python experiments/cache_warm_start.py --data ../shared/data

Loads all of HDM05 through the cache once (filling it, and the page cache, on a first run), then seven times
more, and prints the median and the least CPU time of those seven (CPU time: the wall clock of a shared machine
swings with its load).  The cache is ``$TABOW_CACHE``'s.
"""

from __future__ import annotations

import argparse
import statistics
import time

from tabow.streamer.datasets import load_hdm05
from tabow.tools.cli import dataset_dir

RUNS = 7


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    args = parser.parse_args()
    root = dataset_dir("hdm05", args.data)
    load_hdm05(root, cache=True)
    times = []
    for _ in range(RUNS):
        start = time.process_time()
        clips = load_hdm05(root, cache=True)
        times.append(time.process_time() - start)
    print(f"{len(clips)} clips from the cache: CPU time median {statistics.median(times):.3f} s, "
          f"least {min(times):.3f} s ({RUNS} runs)")


if __name__ == "__main__":
    main()
