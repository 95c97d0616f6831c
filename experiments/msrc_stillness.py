"""MSRC-12: does the stillness threshold help one fold's development persons?

    python experiments/msrc_stillness.py --data ../shared/data --fold 0 --taus 0.001 --quantiles 0.01 0.05

Trains the candidate every fold of the protocol chose (both frame-feature variants as one ensemble, 40
atoms per class) on the fold's fitting persons, once.  For each quantile, the lead bundle's stillness
threshold is that quantile of the 1 s pose spreads of its gesture instances (the protocol's training
clips other than background), and the development persons are replayed through the engine; then the
development F1 at every null threshold is printed with the still decisions as "no action" and as the
engine without a stillness threshold would name them.
"""

from __future__ import annotations

from dataclasses import replace

from tabow.tools.msrc12_eval import candidate_bundles, gesture_still_threshold, msrc12_training_clips

from msrc_folds import ensemble_config, fold_arguments, fold_development_split, print_sweep, replay_ensemble


def main() -> None:
    parser = fold_arguments(__doc__.splitlines()[0])
    parser.add_argument("--quantiles", type=float, nargs="+", default=[0.01, 0.05])
    args = parser.parse_args()
    base = ensemble_config(args)
    fit, dev = fold_development_split(args.data, args.fold, base)
    for settings, bundle, members in candidate_bundles(fit, base):
        clips = msrc12_training_clips(fit, base, settings.max_per_class)
        for q in args.quantiles:
            still = gesture_still_threshold(bundle, clips, q)
            decisions = replay_ensemble(dev, [replace(bundle, still_threshold=still), *members], base)
            n_still = sum(d.still for ds in decisions for d in ds)
            n_all = sum(len(ds) for ds in decisions)
            print(f"fold {args.fold} tau {settings.tau:g} quantile {q:g}: threshold {still:.4f} m, "
                  f"{n_still}/{n_all} decisions still", flush=True)
            for gate in (False, True):
                print_sweep(f"  stillness {'on' if gate else 'off'}", dev, decisions, base, still=gate)


if __name__ == "__main__":
    main()
