"""MSR-Action3D: would averaging the best-validated ta-bow+dnp-dl candidates beat choosing one?

    python experiments/msr_ensemble.py --data ../shared/data --out /tmp/msr-ensemble   # ~30 min
    python experiments/msr_ensemble.py --data ../shared/data --out /tmp/small --words 32 --pyramid off  # any tabow eval flags
    python experiments/msr_ensemble.py --analyse /tmp/msr-ensemble

The first form runs the validation grid of ``tabow eval msr-action3d --protocol as-cross-subject
--methods ta-bow+dnp-dl`` (the same configuration, folds and candidates) and keeps every candidate's
class residuals on every validation fold and, fitted on all training subjects, on the test subjects;
one ``.npz`` per AS set.  The second decides, by nested validation only, how many of the best
candidates to average (each held-out fold ranks candidates on the other folds), then prints the test
accuracy of that choice beside the protocol's single best.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np
import threadpoolctl

from tabow.tools import protocols
from tabow.tools.cli import build_parser, eval_config, load_clips
from tabow.tools.evaluation import (EvalConfig, decision_grid, encoding_keys, make_classifier, prepare_split,
                                   split_folds)

log = logging.getLogger("msr_ensemble")
SIZES = (1, 2, 3, 5, 8, 10, 12, 20, 30, 50, 100, 200, 720)
# The sizes nested validation chooses among (ties: the smaller), as branch wip-ens's --dnpdl-ensemble default.
CHOICE = (1, 2, 5, 10, 20, 50, 100, 200)


def collect(data: str, out: Path, eval_args: list[str], subsets: list[str] | None = None) -> None:
    """Validation and test residuals of every candidate, per AS set (``eval_args``: further ``tabow eval`` flags)."""
    args = build_parser().parse_args(["eval", "msr-action3d", "--data", data, "--methods", "ta-bow+dnp-dl", *eval_args])
    config = eval_config(args)
    clips = load_clips("msr-action3d", data)
    out.mkdir(parents=True, exist_ok=True)
    grid = decision_grid("dnp-dl", config)
    for split in protocols.msr_splits(clips, "as-cross-subject"):
        if subsets and split.subset not in subsets:
            continue
        start = time.perf_counter()
        variants = [prepare_split(clips, split, config, {"ta-bow"}, len(clips), v) for v in config.feature_variants()]
        first = variants[0]
        train, test = np.asarray(split.train), np.asarray(split.test)
        y = first.y_train
        folds = split_folds(first, config)
        names, val, tst = [], [], []
        for v, candidate in enumerate(variants):
            for key in encoding_keys("ta-bow", config):
                X = candidate.encodings[key]
                per_fold = [_residuals(config, grid, X[train][tr], y[tr], X[train][va]) for tr, va in folds]
                val.append(np.stack([np.concatenate(f, axis=0) for f in zip(*per_fold)]))
                tst.append(np.stack(_residuals(config, grid, X[train], y, X[test])))
                _, w, pyramid, blocks, n = key
                names += [f"{candidate.variant} w={w} pyramid={pyramid} blocks={blocks} codebooks={n} {p}"
                          for p in grid]
            log.info("%s variant %d/%d done, %.0f s", split.subset, v + 1, len(variants), time.perf_counter() - start)
        order = np.concatenate([va for _, va in folds])
        fold_of = np.concatenate([np.full(len(va), k) for k, (_, va) in enumerate(folds)])
        np.savez(out / f"{split.subset}.npz", names=np.asarray(names), val=np.concatenate(val), test=np.concatenate(tst),
                 y_val=y[order], fold=fold_of, y_test=first.y_test, classes=np.unique(y))


def _residuals(config: EvalConfig, grid: list[dict], X_fit: np.ndarray, y_fit: np.ndarray,
               X_eval: np.ndarray) -> list[np.ndarray]:
    """Class residuals (n_eval, C) at each decision parameter set, over one learnt dictionary."""
    model = make_classifier("dnp-dl", config, **grid[0]).fit(X_fit, y_fit)
    return [(model.with_decision(X_fit, y_fit, **p) if k else model).residuals(X_eval) for k, p in enumerate(grid)]


def relative(E: np.ndarray) -> np.ndarray:
    """Residuals over their row mean: scale-free, so candidates of different encodings can be summed."""
    return E / np.maximum(E.mean(axis=-1, keepdims=True), np.finfo(float).tiny)


def accuracy(E: np.ndarray, members: np.ndarray, y: np.ndarray, classes: np.ndarray) -> float:
    return float(np.mean(classes[np.argmin(relative(E[members]).sum(axis=0), axis=1)] == y))


def analyse(folder: Path) -> None:
    if not any(folder.glob("*.npz")):
        raise SystemExit(f"{folder} holds no *.npz runs: give the --out folder of a run of this script")
    chosen, single = [], []
    for path in sorted(folder.glob("*.npz")):
        z = np.load(path)
        val, test, y_val, fold, y_test, classes = (z[k] for k in ("val", "test", "y_val", "fold", "y_test", "classes"))
        folds = np.unique(fold)
        correct = classes[np.argmin(val, axis=2)] == y_val
        fold_acc = np.stack([correct[:, fold == f].mean(axis=1) for f in folds], axis=1)
        nested = {}
        for k in SIZES:
            accs = []
            for f in folds:
                rank = np.argsort(-fold_acc[:, folds != f].mean(axis=1), kind="stable")[:k]
                accs.append(accuracy(val[:, fold == f], rank, y_val[fold == f], classes))
            nested[k] = float(np.mean(accs))
        rank = np.argsort(-fold_acc.mean(axis=1), kind="stable")
        tests = {k: accuracy(test, rank[:k], y_test, classes) for k in SIZES}
        print(f"{path.stem}: best single validation {fold_acc.mean(axis=1).max():.3f} ({z['names'][rank[0]]})")
        print("  K      " + " ".join(f"{k:>6d}" for k in SIZES))
        print("  nested " + " ".join(f"{nested[k]:6.3f}" for k in SIZES))
        print("  test   " + " ".join(f"{tests[k]:6.3f}" for k in SIZES))
        k = max(CHOICE, key=lambda size: (nested[size], -size))
        chosen.append(tests[k])
        single.append(tests[1])
        print(f"  nested validation chooses K = {k} of {CHOICE}: test {tests[k]:.3f} (single best {tests[1]:.3f})")
    print(f"mean test: chosen K {np.mean(chosen):.3f}, single best {np.mean(single):.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="../shared/data")
    parser.add_argument("--out", type=Path, default=Path("/tmp/msr-ensemble"))
    parser.add_argument("--analyse", type=Path)
    parser.add_argument("--subsets", nargs="+", help="AS sets to collect (default: all three)")
    args, eval_args = parser.parse_known_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    # One BLAS thread, as `tabow` runs: on a shared 2-core machine more threads spin against each other.
    threadpoolctl.threadpool_limits(limits=1, user_api="blas")
    for name in ("tabow.models", "tabow.tools"):
        logging.getLogger(name).setLevel(logging.WARNING)
    if args.analyse:
        analyse(args.analyse)
    else:
        collect(args.data, args.out, eval_args, args.subsets)


if __name__ == "__main__":
    main()
