"""MSRC-12: does an engine ensemble over codebook seeds help one fold's development persons?

    python experiments/msrc_seeds.py --data ../shared/data --fold 0 --seeds 0 1

Trains the candidate every fold of the protocol chose (both frame-feature variants, 40 atoms per class,
dictionaries learnt at the first τ and re-decided at each) once per seed (the k-means codebook, the
DNP-DL initialisation and the training-instance cap all follow it) on the fold's fitting persons, then
replays the development persons through the engine at the protocol's FISTA budget, first with the first
seed's pair of models, then with every seed's models as one ensemble, and prints the best development F1
over the null thresholds with and without the neighbour veto.  A 1 s window of MSRC-12 holds 30 frames,
so its histogram over one codebook is sparse, as an MSR-Action3D clip's is (where 8 codebooks gained).
"""

from __future__ import annotations

import time
from dataclasses import replace

from tabow.tools.msrc12_eval import candidate_bundles

from msrc_folds import ensemble_config, fold_arguments, fold_development_split, print_sweep, replay_ensemble


def main() -> None:
    parser = fold_arguments(__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    args = parser.parse_args()
    base = ensemble_config(args)
    fit, dev = fold_development_split(args.data, args.fold, base)
    models = {}
    for seed in args.seeds:
        start = time.perf_counter()
        for settings, bundle, members in candidate_bundles(fit, replace(base, seed=seed)):
            models.setdefault(settings.tau, []).extend([bundle, *members])
        print(f"seed {seed}: trained in {time.perf_counter() - start:.0f} s", flush=True)
    for tau, bundles in models.items():
        for n in sorted({2, len(bundles)}):
            name = f"fold {args.fold} tau {tau:g} models {n}"
            print_sweep(name, dev, replay_ensemble(dev, bundles[:n], base), base)


if __name__ == "__main__":
    main()
