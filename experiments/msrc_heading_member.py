"""MSRC-12: does a heading-frame model as a third ensemble member help one fold's development persons?

    python experiments/msrc_heading_member.py --data ../shared/data --fold 0

The protocol's ensemble candidate pairs a distances-only model with a body-frame one (40 atoms per class,
dictionaries learnt at the first τ and re-decided at each).  The body frame tells Goggles from Had enough
but loses the torso pitch that tells Bow from Duck; the heading frame (joints about the hip centre in a
frame that turns only about the vertical, ``heading_components``) keeps both, and alone it replayed as
well as the body block.  Trains the pair and a distances + heading model on the fold's fitting persons,
replays the development persons through the engine at the protocol's FISTA budget with the pair, then
with all three as one ensemble, and prints every null threshold's development F1 with and without the
neighbour veto.
"""

from __future__ import annotations

from dataclasses import replace

from tabow.tools.msrc12_eval import candidate_bundles

from msrc_folds import ensemble_config, fold_arguments, fold_development_split, print_sweep, replay_ensemble


def main() -> None:
    parser = fold_arguments(__doc__.splitlines()[0])
    parser.add_argument("--heading", type=int, default=8, help="heading-frame block dimensions of the third model")
    args = parser.parse_args()
    pair = ensemble_config(args)
    heading = replace(pair, body_components=(0,), heading_components=(args.heading,), feature_ensembles=(False,))
    fit, dev = fold_development_split(args.data, args.fold, pair)
    models = {settings.tau: [bundle, *members] for settings, bundle, members in candidate_bundles(fit, pair)}
    for settings, bundle, _ in candidate_bundles(fit, heading):
        models[settings.tau].append(bundle)
    for tau, bundles in models.items():
        for n in (2, 3):
            name = f"fold {args.fold} tau {tau:g} models {n}"
            print_sweep(name, dev, replay_ensemble(dev, bundles[:n], pair), pair)


if __name__ == "__main__":
    main()
