"""MSRC-12: gesture instances of lost tracking, and what they did to a fold's stillness threshold.

    python experiments/msrc_lost_tracking.py --data ../shared/data --fold 0

Counts, over every person's gesture instances (uncapped), those without two usable frames and those that
lose some. Then, on the fold's capped training instances, prints the stillness threshold computed as
``tabow eval msrc12`` computes it (the 5 % quantile of the 1 s pose spreads over usable frames) beside the
one that the whole instances, lost frames included, give. The fold's distances-only featurizer supplies the
normalised joints.
"""

from __future__ import annotations

import numpy as np

from tabow.engine.stillness import calibrate_still_threshold, window_spreads
from tabow.models.frames import usable_frames
from tabow.streamer.datasets import load_msrc12
from tabow.tools.cli import dataset_dir
from tabow.tools.msrc12_config import Msrc12Config
from tabow.tools.msrc12_eval import (BACKGROUND, gesture_still_threshold, msrc12_train_config, msrc12_training_clips,
                                     person_folds)
from tabow.tools.training import train_bundle

from msrc_folds import fold_arguments


def main() -> None:
    args = fold_arguments(__doc__.splitlines()[0], taus=False, development=False).parse_args()
    root = dataset_dir("msrc12", args.data)
    config = Msrc12Config()
    streams = load_msrc12(root)
    every = [c for c in msrc12_training_clips(streams, config, len(streams) * 100) if c.label != BACKGROUND]
    usable = [int(usable_frames(c).sum()) for c in every]
    print(f"{len(every)} gesture instances: {sum(u < 2 for u in usable)} without two usable frames, "
          f"{sum(2 <= u < c.n_frames for u, c in zip(usable, every))} more losing some")
    test = person_folds(sorted({s.person for s in streams}), config.folds)[args.fold]
    clips = msrc12_training_clips([s for s in streams if s.person not in test], config, config.max_per_class[0])
    bundle = train_bundle(clips, msrc12_train_config(config, calibrate_null=False,
                                                     features=config.feature_candidates()[0]))
    gestures = [c for c in clips if c.label != BACKGROUND]
    whole = np.concatenate([window_spreads(bundle.featurizer.normalised_joints(c.positions), round(c.fps))
                            for c in gestures])
    kept = gesture_still_threshold(bundle, clips, config.still_quantile)
    print(f"fold {args.fold}: stillness threshold {kept:.5f} m over usable frames, "
          f"{calibrate_still_threshold(whole[np.isfinite(whole)], config.still_quantile):.5f} m "
          f"with lost frames ({sum(usable_frames(c).sum() < 2 for c in gestures)} training instances without two "
          "usable frames)")


if __name__ == "__main__":
    main()
