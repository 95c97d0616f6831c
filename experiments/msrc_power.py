"""MSRC-12: the decision's confidence with and without the code concentration, on one fold's development persons.

    python experiments/msrc_power.py --data ../shared/data --fold 0

Trains the candidate every fold of the protocol chose (both frame-feature variants as one ensemble, 40
atoms per class, the lead bundle's stillness threshold the 5 % quantile of its gesture instances' 1 s
pose spreads) on the fold's fitting persons, once; replays the development persons through the engine
at each τ; then prints, per τ and concentration power, the best development F1 over the protocol's
null thresholds, the veto and the stillness gate (what a fold would choose among them), and the F1 at
every threshold with the veto and the gate on.
"""

from __future__ import annotations

import itertools
from tabow.tools.msrc12_eval import candidate_bundles

from msrc_folds import THRESHOLDS, dev_f1, ensemble_config, fold_arguments, fold_development_split, replay_ensemble


def main() -> None:
    parser = fold_arguments(__doc__.splitlines()[0])
    parser.add_argument("--powers", type=float, nargs="+", default=[1.0, 0.5, 0.0])
    args = parser.parse_args()
    base = ensemble_config(args)
    # The margin alone is larger than its product with the concentration: its best thresholds reach 0.6.
    thresholds = (*THRESHOLDS, 0.6, 0.7)
    fit, dev = fold_development_split(args.data, args.fold, base)
    for settings, bundle, members in candidate_bundles(fit, base):
        decisions = replay_ensemble(dev, [bundle, *members], base)
        for power in args.powers:
            candidates = itertools.product(thresholds, (False, True), (False, True))
            best = max((dev_f1(dev, decisions, base, t, veto, still, power), t, veto, still)
                       for t, veto, still in candidates)
            print(f"fold {args.fold} tau {settings.tau:g} power {power:g}: best F1 {best[0]:.3f} at threshold "
                  f"{best[1]:g}, veto {best[2]}, stillness {best[3]}", flush=True)
            sweep = " ".join(f"{t:g}:{dev_f1(dev, decisions, base, t, True, True, power):.3f}" for t in thresholds)
            print(f"  veto and stillness on: {sweep}", flush=True)


if __name__ == "__main__":
    main()
