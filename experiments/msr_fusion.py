"""MSR-Action3D: do ta-bow+dnp-dl and ta-bow+svm-hik decide better together than DNP-DL alone?

    python experiments/msr_fusion.py --data ../shared/data                      # ~25 min
    python experiments/msr_fusion.py --data ../shared/data --random-state 1     # any tabow eval flags

The two are the protocol's best methods (90.6 and 90.0 % on the AS mean) and learn different things from
the same TA-BoW vectors: a dictionary's class residuals and a kernel machine's margins.  Per AS set, each
chooses its own candidate exactly as ``tabow eval msr-action3d --protocol as-cross-subject`` does.  Each
validation fold is then decided by both chosen candidates, fitted on the fold's training part, scoring a
clip by ``alpha`` times DNP-DL's class scores plus ``1 - alpha`` times the SVM's, each standardised over
the classes of that clip.  The ``alpha`` of the best validation accuracy, pooled over the folds (ties: the
larger, so DNP-DL alone wins a tie), decides the test subjects with both fitted on the whole training split.
Every ``alpha``'s test accuracy is printed as well, for the record; only the chosen one is the method's.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from tabow.tools import protocols
from tabow.tools.cli import build_parser, eval_config, load_clips
from tabow.tools.evaluation import (Choice, EvalConfig, SplitData, best_index, make_classifier, prepare_split,
                                   split_folds, validation_scores)
from tabow.tools.workers import one_thread

log = logging.getLogger("msr_fusion")
METHODS = ("ta-bow+dnp-dl", "ta-bow+svm-hik")
ALPHAS = (1.0, 0.75, 0.5, 0.25, 0.0)


def standardised(scores: np.ndarray) -> np.ndarray:
    """Each row (one clip's class scores) to mean 0 and standard deviation 1, shape kept."""
    centred = scores - scores.mean(axis=1, keepdims=True)
    return centred / np.maximum(centred.std(axis=1, keepdims=True), 1e-12)


def class_scores(variants: list[SplitData], method: str, config: EvalConfig, choice: Choice,
                 fit: np.ndarray, evaluate: np.ndarray) -> np.ndarray:
    """Standardised class scores (n_evaluate, C) of ``method``'s candidate fitted on rows ``fit`` of the split."""
    data = variants[choice.variant]
    X = data.encodings[choice.key]
    model = make_classifier(method.split("+", 1)[1], config, **choice.params).fit(X[fit], data.labels[fit])
    return standardised(model.decision_function(X[evaluate]))


def fused_accuracies(scores: tuple[np.ndarray, np.ndarray], classes: np.ndarray, y: np.ndarray) -> list[float]:
    """Accuracy at each of :data:`ALPHAS` of ``alpha * scores[0] + (1 - alpha) * scores[1]``."""
    return [float(np.mean(classes[np.argmax(a * scores[0] + (1 - a) * scores[1], axis=1)] == y)) for a in ALPHAS]


def fuse_split(clips, split, config: EvalConfig) -> dict:
    """One AS set: both methods' choices, the validated ``alpha`` and every ``alpha``'s test accuracy."""
    variants = [prepare_split(clips, split, config, {"ta-bow"}, len(clips), v) for v in config.feature_variants()]
    choices = []
    for method in METHODS:
        candidates = validation_scores(variants, method, config)
        choices.append(candidates[best_index(candidates)])
        log.info("%s %s: %s %s cv %.3f", split.subset, method, variants[choices[-1].variant].variant,
                 choices[-1].key[1:], choices[-1].cv_accuracy)
    train, test = np.asarray(split.train), np.asarray(split.test)
    classes = np.unique(variants[0].y_train)
    folds = split_folds(variants[0], config)
    validation_y = np.concatenate([variants[0].y_train[va] for _, va in folds])
    validation = tuple(np.concatenate([class_scores(variants, m, config, c, train[tr], train[va]) for tr, va in folds])
                       for m, c in zip(METHODS, choices))
    test_scores = tuple(class_scores(variants, m, config, c, train, test) for m, c in zip(METHODS, choices))
    cv = fused_accuracies(validation, classes, validation_y)
    return {"subset": split.subset, "cv": cv, "test": fused_accuracies(test_scores, classes, variants[0].y_test),
            "chosen": int(np.argmax(cv))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True)
    known, rest = parser.parse_known_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    config = eval_config(build_parser().parse_args(["eval", "msr-action3d", "--data", known.data, *rest]))
    clips = load_clips("msr-action3d", known.data)
    with one_thread():
        rows = [fuse_split(clips, split, config) for split in protocols.msr_splits(clips, "as-cross-subject")]
    print("| set | " + " | ".join(f"alpha {a}: cv / test %" for a in ALPHAS) + " | chosen |")
    print("|---" * (len(ALPHAS) + 2) + "|")
    for r in rows:
        cells = [f"{100 * c:.1f} / {100 * t:.1f}" for c, t in zip(r["cv"], r["test"])]
        print(f"| {r['subset']} | " + " | ".join(cells) + f" | {ALPHAS[r['chosen']]} |")
    dnpdl = np.mean([r["test"][0] for r in rows])
    svm = np.mean([r["test"][-1] for r in rows])
    fused = np.mean([r["test"][r["chosen"]] for r in rows])
    print(f"AS mean: ta-bow+dnp-dl {100 * dnpdl:.1f} %, ta-bow+svm-hik {100 * svm:.1f} %, "
          f"fused at the validated alpha {100 * fused:.1f} %")


if __name__ == "__main__":
    main()
