"""A stream context on CMU mocap6: each take's decisions re-derived with several context half-lives and
weights, with the settings every take chooses fixed (cmu_data.FIXED), against none.

    python experiments/cmu_context.py --data ../shared/data
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import threadpoolctl

from cmu_data import FIXED, arguments, protocol, takes
from tabow.engine.context import with_context
from tabow.tools import cmu_eval
from tabow.tools.stream_eval import StreamEvalConfig, frame_predictions, replay, smooth_again

CONTEXTS = [(h, w) for h in (0.5, 1.0, 2.0, 5.0) for w in (0.2, 0.35, 0.5)]


def main() -> None:
    args = arguments(__doc__.splitlines()[0]).parse_args()
    threadpoolctl.threadpool_limits(limits=1, user_api="blas")
    all_takes = takes(args.data)
    measured = protocol()
    candidate = measured.train_candidates()[0]
    replays = []
    for test, take in enumerate(all_takes):
        others = [k for k in range(len(all_takes)) if k != test]
        bundle = replace(cmu_eval.train_on(all_takes, others, candidate, StreamEvalConfig(), measured),
                         null_threshold=None)
        replays.append(([str(c) for c in bundle.classes], replay(bundle, take, stream=f"s{test}", **FIXED)))
    smoothing = {"enter": FIXED["enter"], "exit": FIXED["exit"]}
    truth = [np.asarray(t.frame_labels, str) for t in all_takes]
    for context in [None, *CONTEXTS]:
        right = []
        for (classes, decisions), take, frames in zip(replays, all_takes, truth):
            if context is not None:
                decisions = with_context(decisions, classes, *context)
            right.append(frame_predictions(smooth_again(decisions, 0.0, smoothing), take.n_frames) == frames)
        name = "none" if context is None else f"half-life {context[0]:g} s, weight {context[1]:g}"
        print(f"{name}: {np.mean(np.concatenate(right)):.4f} (takes "
              + " / ".join(f"{np.mean(r):.3f}" for r in right) + ")", flush=True)


if __name__ == "__main__":
    main()
