"""MSR-Action3D: does averaging the protocol's choices at several random states beat one of them?

    python experiments/msr_seed_ensemble.py --data ../shared/data --out /tmp/msr-seeds            # ~50 min
    python experiments/msr_seed_ensemble.py --data ../shared/data --out /tmp/msr-seeds --seeds 3 4
    python experiments/msr_seed_ensemble.py --analyse /tmp/msr-seeds

The first form runs ``tabow eval msr-action3d --protocol as-cross-subject --methods ta-bow+dnp-dl
--random-state S`` for each seed S (its own validation folds, k-means codebooks and DNP-DL draw; each
seed's candidate chosen on the training subjects as the protocol chooses it) and keeps the chosen
model's class residuals on the test subjects, one ``.npz`` per seed and AS set.  The second prints each
seed's test accuracy and that of the seeds together: each test clip goes to the class of least residual
summed over the seeds, each seed's residuals divided by their row mean (the rule is fixed before any test
figure is seen; nothing here is chosen on the test subjects).

The seeds' protocol figures differ by up to 1.6 points (90.6 / 90.6 / 89.0 %), mostly through which of
hundreds of near-equal candidates three small validation folds pick; averaging the picks removes part of
that selection noise instead of betting on one draw.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np

from msr_ensemble import relative
from tabow.tools import protocols
from tabow.tools.cli import build_parser, eval_config, load_clips
from tabow.tools.evaluation import best_index, make_classifier, prepare_split, validation_scores
from tabow.tools.workers import one_thread

log = logging.getLogger("msr_seed_ensemble")
METHOD = "ta-bow+dnp-dl"


def collect(data: str, out: Path, seeds: list[int], eval_args: list[str]) -> None:
    """Each seed's chosen candidate fitted on the training subjects, its test residuals saved per AS set."""
    clips = load_clips("msr-action3d", data)
    out.mkdir(parents=True, exist_ok=True)
    for seed in seeds:
        args = build_parser().parse_args(["eval", "msr-action3d", "--data", data, "--methods", METHOD,
                                          "--random-state", str(seed), *eval_args])
        config = eval_config(args)
        for split in protocols.msr_splits(clips, "as-cross-subject"):
            start = time.perf_counter()
            variants = [prepare_split(clips, split, config, {"ta-bow"}, len(clips), v)
                        for v in config.feature_variants()]
            choices = validation_scores(variants, METHOD, config)
            choice = choices[best_index(choices, config.selection)]
            data_, train, test = variants[choice.variant], list(split.train), list(split.test)
            vectors = data_.encodings[choice.key]
            model = make_classifier("dnp-dl", config, **choice.params).fit(vectors[train], data_.y_train)
            residuals = model.residuals(vectors[test])
            accuracy = float(np.mean(model.classes_[np.argmin(residuals, axis=1)] == data_.y_test))
            name = f"{data_.variant} {choice.key[1:]} {choice.params}"
            log.info("seed %d %s: validation %.3f test %.3f (%s), %.0f s", seed, split.subset, choice.cv_accuracy,
                     accuracy, name, time.perf_counter() - start)
            np.savez(out / f"seed{seed}-{split.subset}.npz", residuals=residuals, y_test=data_.y_test,
                     classes=model.classes_, chosen=np.asarray(name), cv_accuracy=choice.cv_accuracy)


def analyse(folder: Path) -> None:
    """Per AS set, each seed's test accuracy and the seeds' together; then the means over the sets."""
    if not any(folder.glob("seed*-*.npz")):
        raise SystemExit(f"{folder} holds no seed*-*.npz runs: give the --out folder of a run of this script")
    subsets = sorted({p.stem.split("-", 1)[1] for p in folder.glob("seed*-*.npz")})
    means: dict[str, list[float]] = {}
    for subset in subsets:
        runs = {int(p.stem.split("-", 1)[0][4:]): np.load(p) for p in folder.glob(f"seed*-{subset}.npz")}
        seeds = sorted(runs)
        classes, y = runs[seeds[0]]["classes"], runs[seeds[0]]["y_test"]
        for seed in seeds:
            if not (np.array_equal(runs[seed]["classes"], classes) and np.array_equal(runs[seed]["y_test"], y)):
                raise ValueError(f"{folder}: seed {seed}'s {subset} has other classes or test clips")
        row = {}
        for seed in seeds:
            row[f"seed {seed}"] = float(np.mean(classes[np.argmin(runs[seed]["residuals"], axis=1)] == y))
        summed = sum(relative(runs[seed]["residuals"]) for seed in seeds)
        row[f"seeds {' '.join(map(str, seeds))} together"] = float(np.mean(classes[np.argmin(summed, axis=1)] == y))
        wrong = np.stack([classes[np.argmin(runs[seed]["residuals"], axis=1)] != y for seed in seeds])
        print(f"{subset}: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in row.items()) +
              f"; of {len(y)} clips {int(wrong.all(axis=0).sum())} wrong at every seed, "
              f"{int((wrong.any(axis=0) & ~wrong.all(axis=0)).sum())} at some")
        for k, v in row.items():
            means.setdefault(k, []).append(v)
    print("mean over " + ", ".join(subsets) + ": " +
          ", ".join(f"{k} {100 * np.mean(v):.1f} %" for k, v in means.items() if len(v) == len(subsets)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="../shared/data")
    parser.add_argument("--out", type=Path, default=Path("/tmp/msr-seeds"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--analyse", type=Path)
    args, eval_args = parser.parse_known_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    for name in ("tabow.models", "tabow.tools"):
        logging.getLogger(name).setLevel(logging.WARNING)
    if args.analyse:
        analyse(args.analyse)
    else:
        with one_thread():  # as evaluate() runs, so each seed's figures are the protocol's
            collect(args.data, args.out, args.seeds, eval_args)


if __name__ == "__main__":
    main()
