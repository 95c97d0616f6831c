"""What the 0.5 s and 1 s windows alone say where the engine lags a change of exercise."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import numpy as np

from cmu_data import arguments, held_out_decisions, takes
from tabow.tools.stream_eval import frame_predictions


def _predictions(job):
    all_takes, test = job
    n = all_takes[test].n_frames
    return [frame_predictions(held_out_decisions(all_takes, test, **options), n)
            for options in ({}, {"window_lengths_s": (0.5,)}, {"window_lengths_s": (1.0,)})]


def first_second_after_changes(truth: np.ndarray, fps: float) -> np.ndarray:
    mask = np.zeros(len(truth), bool)
    for change in np.flatnonzero(truth[1:] != truth[:-1]) + 1:
        mask[change:change + int(fps)] = True
    return mask


def main() -> None:
    args = arguments(__doc__).parse_args()
    all_takes = takes(args.data)
    with ProcessPoolExecutor(2) as pool:
        results = list(pool.map(_predictions, [(all_takes, k) for k in range(len(all_takes))]))
    lagging = right = 0
    for take, (both, short, long_) in zip(all_takes, results):
        truth = np.asarray(take.frame_labels, str)
        lag = first_second_after_changes(truth, take.fps) & (both != truth)
        lagging, right = lagging + lag.sum(), right + (short[lag] == truth[lag]).sum()
        print(f"{take.source}: accuracy (0.5, 1) s {np.mean(both == truth):.3f}, 0.5 s alone "
              f"{np.mean(short == truth):.3f}, 1 s alone {np.mean(long_ == truth):.3f}; lagging frames {lag.sum()}, "
              f"0.5 s alone right in {np.mean(short[lag] == truth[lag]):.2f} of them")
    print(f"all takes: the 0.5 s window alone is right in {right / lagging:.3f} of {lagging} lagging frames")


if __name__ == "__main__":
    main()
