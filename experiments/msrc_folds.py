"""What the MSRC-12 development-person experiments share: a fold's split and the F1 of re-derived decisions.

Imported by ``msrc_context.py`` and ``msrc_seeds.py`` (run from the repository root, so this directory is
on the path).
"""

from __future__ import annotations

from typing import Any, Sequence

from tabow.streamer.datasets import load_msrc12
from tabow.tools.cli import dataset_dir
from tabow.tools.stream_eval import (StreamEvalConfig, _development_split, person_folds, point_row, point_run,
                                     smooth_again)


def fold_development_split(data: str, fold: int, config: StreamEvalConfig) -> tuple[list[Any], list[Any]]:
    """The fitting and development streams inside the training persons of leave-persons-out fold ``fold``."""
    root = str(dataset_dir("msrc12", data))
    persons = sorted({s.person for s in load_msrc12(root)})
    test = person_folds(persons, config.folds)[fold]
    fit, dev, _ = _development_split(load_msrc12(root, persons=sorted(set(persons) - set(test))), config)
    return fit, dev


def dev_f1(dev: Sequence[Any], decisions: Sequence[Sequence[Any]], config: StreamEvalConfig, threshold: float,
           veto: bool) -> float:
    """Action-point F1 over ``dev`` of decisions (from an engine without a threshold) re-derived at ``threshold``."""
    options = config.engine_options()
    return point_row([point_run(s, smooth_again(d, threshold, options, veto), threshold)
                      for s, d in zip(dev, decisions)], config.tolerance_s)["f1"]
