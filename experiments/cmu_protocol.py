"""CMU mocap6 leave-one-take-out with protocol fields overridden from JSON.

    python experiments/cmu_protocol.py --data ../shared/data '{"window_sets": [[0.4, 0.8]]}'
    python experiments/cmu_protocol.py '{"config": {"train": {"dnpdl": {"max_iter": 8, "code_iter": 100, "n_atoms": 40}}}}'

Keys are ``TakeProtocol`` fields; ``config`` holds ``StreamEvalConfig`` fields.  Prints the mean inner-fold
accuracy of the five takes' choices (what decides), the test accuracy, segment F1 and median time to label.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np

from cmu_data import arguments, takes
from tabow.tools import cmu_eval
from tabow.tools.stream_eval import StreamEvalConfig


def _tuples(value):
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def main() -> None:
    parser = arguments(__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="?", default="{}", help="JSON object of protocol fields")
    args = parser.parse_args()
    overrides = json.loads(args.overrides)
    config = replace(StreamEvalConfig(workers=2, decision_rate_hz=cmu_eval.DECISION_RATE_HZ),
                     **overrides.pop("config", {}))
    protocol = replace(cmu_eval.TakeProtocol(), **{k: _tuples(v) for k, v in overrides.items()})
    row, _ = cmu_eval.evaluate(takes(args.data), config, protocol, print)
    inner = np.mean([fold["validation_accuracy"] for fold in row["folds"]])
    lag = row["time_to_label_median_s"]
    print(f"{args.overrides}: inner folds {inner:.4f}, test frame accuracy {row['frame_accuracy']:.4f}, "
          f"segment F1 {row['segment_f1']:.3f}, median time to label "
          f"{'none (no change labelled)' if lag is None else f'{lag:.2f} s'}")


if __name__ == "__main__":
    main()
