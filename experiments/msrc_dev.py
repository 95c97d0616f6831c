"""MSRC-12: one fold's choice on its development persons, with Msrc12Config fields overridden from JSON.

    python experiments/msrc_dev.py --data ../shared/data --fold 0 \\
        '{"taus": [0.01, 0.03, 0.1], "wide_thresholds": true, "body_components": [0], "neighbor_vetoes": [true]}'

Logs every candidate's development F1 on the fold's development persons as the protocol takes them (the last
fifth of its training persons; with ``"dev_rotation": true`` four of the next fold's test persons).
``wide_thresholds`` gives every τ from 0.01 up the null thresholds 0.1-0.7.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import replace

import threadpoolctl

from tabow.streamer.datasets import load_msrc12
from tabow.tools.cli import dataset_dir
from tabow.tools.msrc12_config import Msrc12Config
from tabow.tools.msrc12_eval import fold_config, person_folds, select_live_settings

WIDE = (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6, 0.7)


def config_fields(overrides: dict) -> dict:
    """Msrc12Config field values from parsed JSON: lists become the tuples the config holds."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="../shared/data")
    parser.add_argument("--fold", type=int, default=0, help="which of the 5 leave-persons-out folds (0-4)")
    parser.add_argument("overrides", nargs="?", default="{}")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    # One BLAS thread, as `tabow` runs: on a shared 2-core machine more threads spin against each other.
    threadpoolctl.threadpool_limits(limits=1, user_api="blas")
    for name in ("tabow.tools.training", "tabow.models"):
        logging.getLogger(name).setLevel(logging.WARNING)
    overrides = json.loads(args.overrides)
    wide = overrides.pop("wide_thresholds", False)
    config = replace(Msrc12Config(), **config_fields(overrides))
    if wide:
        config.tau_null_thresholds = {tau: WIDE for tau in config.taus if tau >= 0.01}
    root = str(dataset_dir("msrc12", args.data))
    persons = sorted({s.person for s in load_msrc12(root)})
    folds = person_folds(persons, 5)
    test = folds[args.fold]
    chosen = select_live_settings(load_msrc12(root, persons=sorted(set(persons) - set(test))),
                                  fold_config(config, folds, args.fold))
    print(f"{args.overrides}: chose {chosen}")


if __name__ == "__main__":
    main()
