"""The two frame-feature variants (body block 8 and distances only, both with a 0.2 s span) as one engine
ensemble on CMU mocap6, against each alone, with the settings every take chooses fixed (cmu_data.FIXED).

    python experiments/cmu_feature_ensemble.py --data ../shared/data
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import threadpoolctl

from cmu_data import FIXED, arguments, protocol, takes
from tabow.tools import cmu_eval
from tabow.tools.stream_eval import FrameFeatures, StreamEvalConfig, frame_predictions, replay


def main() -> None:
    args = arguments(__doc__.splitlines()[0]).parse_args()
    threadpoolctl.threadpool_limits(limits=1, user_api="blas")
    all_takes = takes(args.data)
    measured = protocol()
    body = measured.train_candidates()[0]
    variants = [body, {**body, "features": FrameFeatures(0, body["features"].velocity_span_s)}]
    predictions: dict[str, list[np.ndarray]] = {"body": [], "distances": [], "ensemble": []}
    for test, take in enumerate(all_takes):
        others = [k for k in range(len(all_takes)) if k != test]
        first, second = [replace(cmu_eval.train_on(all_takes, others, v, StreamEvalConfig(), measured),
                                 null_threshold=None) for v in variants]
        for name, primary, members in (("body", first, []), ("distances", second, []),
                                       ("ensemble", first, [second])):
            decisions = replay(primary, take, stream=f"s{test}", members=members, **FIXED)
            predictions[name].append(frame_predictions(decisions, take.n_frames))
        truth = np.asarray(take.frame_labels, str)
        print(f"take {take.source}: " + ", ".join(f"{name} {np.mean(p[-1] == truth):.4f}"
                                                  for name, p in predictions.items()), flush=True)
    truth = np.concatenate([np.asarray(t.frame_labels, str) for t in all_takes])
    print("all takes: " + ", ".join(f"{name} {np.mean(np.concatenate(p) == truth):.4f}"
                                     for name, p in predictions.items()))


if __name__ == "__main__":
    main()
