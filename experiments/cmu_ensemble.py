"""K models of different codebook and DNP-DL seeds, their class scores summed per decision, against one."""

from __future__ import annotations

from collections import Counter
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from cmu_data import arguments, held_out_decisions, takes


def _scores(job):
    all_takes, test, seed = job
    return [(d.seq, d.raw_label or "", dict(d.scores)) for d in held_out_decisions(all_takes, test, seed=seed)]


def _frames(seqs: np.ndarray, labels: list[str], n: int) -> np.ndarray:
    latest = np.searchsorted(seqs, np.arange(n), side="right") - 1
    return np.asarray(labels + [""], dtype=str)[latest]


def main() -> None:
    parser = arguments(__doc__)
    parser.add_argument("--models", type=int, default=3)
    args = parser.parse_args()
    all_takes = takes(args.data)
    jobs = [(all_takes, t, s) for t in range(len(all_takes)) for s in range(args.models)]
    with ProcessPoolExecutor(2) as pool:
        runs = list(pool.map(_scores, jobs))
    truth, single, fused = [], [], []
    for t, take in enumerate(all_takes):
        mine = runs[t * args.models:(t + 1) * args.models]
        seqs = np.array([seq for seq, _, _ in mine[0]])
        summed = [sum((Counter(run[i][2]) for run in mine), Counter()) for i in range(len(seqs))]
        truth.append(np.asarray(take.frame_labels, str))
        single.append(_frames(seqs, [label for _, label, _ in mine[0]], take.n_frames))
        fused.append(_frames(seqs, [max(s, key=s.get) if s else "" for s in summed], take.n_frames))
    truth_all = np.concatenate(truth)
    print(f"one model {np.mean(np.concatenate(single) == truth_all):.4f}, "
          f"{args.models} summed {np.mean(np.concatenate(fused) == truth_all):.4f}")


if __name__ == "__main__":
    main()
