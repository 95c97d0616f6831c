"""What the MSRC-12 development-person experiments share: a fold's split, ensemble replays, re-derived F1.

Imported by the ``msrc_*.py`` development-person scripts (run from the repository root, so this directory is
on the path).
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import dataclass, replace
from typing import Any, Sequence

import threadpoolctl

from tabow.streamer.datasets import load_msrc12
from tabow.tools.cli import dataset_dir
from tabow.tools.msrc12_config import Msrc12Config
from tabow.tools.msrc12_eval import (BACKGROUND, candidate_bundles, development_split, fold_config, person_folds,
                                     point_row, point_run, stream_name)
from tabow.tools.stream_eval import replay, smooth_again


def fold_arguments(description: str, taus: bool = True, development: bool = True) -> argparse.ArgumentParser:
    """A parser with the scripts' shared ``--data``, ``--fold``, (for scripts that split off development
    persons) ``--dev-rotation`` and (for scripts that decide at several) ``--taus``; without it, ``taus`` is
    the τ most folds of the protocol chose, 0.001."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--data", default="../shared/data")
    parser.add_argument("--fold", type=int, default=0, help="which of the 5 leave-persons-out folds (0-4)")
    if development:
        parser.add_argument("--dev-rotation", action="store_true",
                            help="the fold's development persons are four of the next fold's test persons "
                                 "(Msrc12Config.dev_rotation), not the last fifth of its training persons")
    if taus:
        parser.add_argument("--taus", type=float, nargs="+", default=[0.001, 0.01],
                            help="DNP-DL tau of the decisions (the dictionaries are learnt at the first)")
    else:
        parser.set_defaults(taus=[0.001])
    return parser


def ensemble_config(args: argparse.Namespace) -> Msrc12Config:
    """The candidate every fold of the protocol chose (both frame-feature variants as one ensemble, 40 atoms
    per class) at ``args.taus``; logs warnings only and runs BLAS on one thread, as ``tabow`` does (two
    threads spin against each other on the shared 2-core machine)."""
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    threadpoolctl.threadpool_limits(limits=1, user_api="blas")
    return replace(Msrc12Config(), dnpdl_atoms=(40,), feature_ensembles=(True,), taus=tuple(args.taus),
                   dev_rotation=args.dev_rotation)


def fold_development_split(data: str, fold: int, config: Msrc12Config) -> tuple[list[Any], list[Any]]:
    """The fitting and development streams inside the training persons of leave-persons-out fold ``fold``, as
    the protocol splits them (the last fifth, or rotated as ``Msrc12Config.dev_rotation`` says)."""
    root = str(dataset_dir("msrc12", data))
    persons = sorted({s.person for s in load_msrc12(root)})
    folds = person_folds(persons, config.folds)
    test = folds[fold]
    fit, dev, _ = development_split(load_msrc12(root, persons=sorted(set(persons) - set(test))),
                                    fold_config(config, folds, fold))
    return fit, dev


def dev_f1(dev: Sequence[Any], decisions: Sequence[Sequence[Any]], config: Msrc12Config, threshold: float,
           veto: bool, still: bool = True, power: float = 1.0) -> float:
    """Action-point F1 over ``dev`` of decisions (from an engine without a threshold) re-derived at ``threshold``
    (``still``: with the stillness gate the decisions carry; ``power``: the engine's concentration power; see
    ``smooth_again``)."""
    return point_row([point_run(s, rethresholded(d, config, threshold, veto, still, power), threshold)
                      for s, d in zip(dev, decisions)], config.tolerance_s)["f1"]


def rethresholded(decisions: Sequence[Any], config: Msrc12Config, threshold: float, veto: bool, still: bool = True,
                  power: float = 1.0) -> list[Any]:
    """One stream's decisions (from an engine without a threshold) as the engine at ``threshold``, ``veto``,
    ``still`` and concentration power ``power`` makes them, the background no action (``smooth_again``)."""
    return smooth_again(decisions, threshold, config.engine_options(), veto, still, power, (BACKGROUND,))


THRESHOLDS = (0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)


def replay_ensemble(dev: Sequence[Any], bundles: Sequence[Any], config: Msrc12Config) -> list[list[Any]]:
    """Every development stream's decisions from an engine ensemble of ``bundles`` (the first leads), without a
    threshold, at the protocol's FISTA budget; every class's score is kept (``top_k``)."""
    first, *members = bundles
    top_k = len(first.classifier.classes)
    return [replay(first, s.clip, stream=stream_name(s, k), members=members, top_k=top_k,
                   code_iter=config.code_iters[0], **config.engine_options()) for k, s in enumerate(dev)]


@dataclass
class ReplayedCandidate:
    """A fold's fitting and development streams, and the development streams' decisions (as
    :func:`replay_ensemble` makes them) from the first candidate of ``config``, trained on the fitting ones,
    whose classes these are (in the order of ``Decision.evidence``)."""

    fit: list[Any]
    dev: list[Any]
    decisions: list[list[Any]]
    classes: list[str]
    config: Msrc12Config


def replayed_candidate(data: str, fold: int, config: Msrc12Config) -> ReplayedCandidate:
    """Fold ``fold``'s development persons replayed through the first candidate of ``config``; prints how long
    training and replay took."""
    start = time.time()
    fit, dev = fold_development_split(data, fold, config)
    _, bundle, members = next(iter(candidate_bundles(fit, config)))
    decisions = replay_ensemble(dev, [bundle, *members], config)
    print(f"fold {fold + 1}: trained and replayed {len(dev)} streams in {time.time() - start:.0f} s", flush=True)
    return ReplayedCandidate(fit, dev, decisions, [str(c) for c in bundle.classifier.classes], config)


def replayed_on_command_line(description: str) -> ReplayedCandidate:
    """:func:`replayed_candidate` of the candidate every fold chose (:func:`ensemble_config`, τ 0.001) on the
    fold of the command line's ``--data`` and ``--fold``."""
    args = fold_arguments(description, taus=False).parse_args()
    return replayed_candidate(args.data, args.fold, ensemble_config(args))


def print_sweep(name: str, dev: Sequence[Any], decisions: Sequence[Sequence[Any]], config: Msrc12Config,
                still: bool = True) -> None:
    """The development F1 at every threshold of :data:`THRESHOLDS`, without and with the neighbour veto
    (``still``: with the stillness gate the decisions carry)."""
    for veto in (False, True):
        sweep = " ".join(f"{t:g}:{dev_f1(dev, decisions, config, t, veto, still):.3f}" for t in THRESHOLDS)
        print(f"{name} veto={veto}: {sweep}", flush=True)
