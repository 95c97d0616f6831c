"""MSRC-12: one fold's frame-feature ensemble on its development persons, re-decided with a stream context.

    python experiments/msrc_context.py --data ../shared/data --fold 0

Trains the ensemble candidate every fold of the protocol chose (both frame-feature variants, 40 atoms per
class, dictionaries learnt at the first τ and re-decided at each, as the protocol does) on the fold's
fitting persons, replays its development persons once per τ through the engine without a context (at the
protocol's FISTA budget), then re-derives the decisions (``with_context`` and ``smooth_again``, exactly what an engine with
those settings decides) at each context half-life and weight and prints the best development F1 over the
null thresholds, with and without the neighbour veto.  The row "none" is the ensemble without a context,
with its F1 at every threshold.
"""

from __future__ import annotations


from tabow.engine.context import with_context
from tabow.tools.msrc12_eval import candidate_bundles

from msrc_folds import (THRESHOLDS, dev_f1, ensemble_config, fold_arguments, fold_development_split, print_sweep,
                        replay_ensemble)

HALF_LIVES_S = (5.0, 10.0, 20.0, 60.0)
WEIGHTS = (0.2, 0.35, 0.5)


def best_f1(dev, decisions, config) -> tuple[float, float, bool]:
    return max((dev_f1(dev, decisions, config, t, v), t, v) for t in THRESHOLDS for v in (False, True))


def main() -> None:
    parser = fold_arguments(__doc__.splitlines()[0])
    args = parser.parse_args()
    config = ensemble_config(args)
    fit, dev = fold_development_split(args.data, args.fold, config)
    for settings, bundle, members in candidate_bundles(fit, config):
        classes = [str(c) for c in bundle.classifier.classes]
        decisions = replay_ensemble(dev, [bundle, *members], config)
        report(f"fold {args.fold} tau {settings.tau:g}", dev, decisions, classes, config)


def report(name: str, dev, decisions, classes, config) -> None:
    print_sweep(f"{name} none", dev, decisions, config)
    for half_life in HALF_LIVES_S:
        for weight in WEIGHTS:
            leaning = [with_context(d, classes, half_life, weight) for d in decisions]
            f1, threshold, veto = best_f1(dev, leaning, config)
            print(f"{name} half-life {half_life:g} s weight {weight:g}: F1 {f1:.3f} (threshold {threshold:g}, "
                  f"veto {veto})", flush=True)


if __name__ == "__main__":
    main()
