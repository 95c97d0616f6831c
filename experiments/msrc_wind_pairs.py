"""MSRC-12: who winds twice per Wind it up performance (the tagstreams only: no skeleton is read).

    python experiments/msrc_wind_pairs.py --data ../shared/data

Most persons perform Wind it up once per performance, about 2-4 s apart; a few wind twice, and the
tagstream marks each wind, so their action points come in pairs under 1.5 s apart while their
performances stay 3-4 s apart.  The engine reports at most one ``action`` event per 1.5 s per label, so
the two winds of a pair get an event each only when the first one's comes early and the second one's late.
Prints, per person, the instruction modality, the Wind it up action points and the share of them that
follow the one before within 1.5 s; then the persons of each fold's development split (rotated, as
``--dev-rotation`` takes them, and the protocol's last fifth) and how many of them wind twice.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from tabow.streamer.datasets import msrc12_files, parse_msrc12_name
from tabow.streamer.msrc12 import read_tagstream
from tabow.tools.cli import dataset_dir
from tabow.tools.msrc12_config import Msrc12Config
from tabow.tools.msrc12_eval import development_split, fold_config, person_folds

WIND_IT_UP = 5
PAIR_GAP_S = 1.5
# A person winds twice when this share of their gaps is a pair's: among the 30 it is 36-69 % or none.
TWICE_SHARE = 0.3


def tagged_streams(root: Path) -> list[SimpleNamespace]:
    """Person, modality, gesture and action points of every tagstream that ``load_msrc12`` reads (those with
    a csv), without reading the csvs: the gaps between action points do not need the skeletons."""
    streams = []
    for tags, _ in msrc12_files(root):
        name = parse_msrc12_name(tags)
        streams.append(SimpleNamespace(person=name.person, modality=name.modality, gesture=name.gesture,
                                       action_points=read_tagstream(tags)))
    return streams


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="../shared/data")
    args = parser.parse_args()
    streams = tagged_streams(Path(dataset_dir("msrc12", args.data)))
    gaps, points, modality = defaultdict(list), defaultdict(int), {}
    for s in streams:
        modality[s.person] = s.modality
        if s.gesture == WIND_IT_UP:
            times = np.sort([p.time_s for p in s.action_points])
            gaps[s.person].extend(np.diff(times))
            points[s.person] += len(times)
    twice = set()
    for person in sorted(modality):
        share = float(np.mean(np.asarray(gaps[person]) < PAIR_GAP_S)) if gaps[person] else 0.0
        if share >= TWICE_SHARE:
            twice.add(person)
        print(f"p{person:02d} modality {modality[person]}: {points[person]} Wind it up action points, "
              f"{share:.0%} within {PAIR_GAP_S} s of the one before", flush=True)
    print(f"wind twice ({TWICE_SHARE:.0%} or more of the gaps under {PAIR_GAP_S} s): {sorted(twice)}")
    persons = sorted(modality)
    folds = person_folds(persons, 5)
    for rotation in (True, False):
        config = Msrc12Config(dev_rotation=rotation)
        for k, test in enumerate(folds):
            train = [s for s in streams if s.person not in test]
            _, _, dev = development_split(train, fold_config(config, folds, k))
            print(f"{'rotated' if rotation else 'last fifth'}, fold {k + 1}: development persons {sorted(dev)}, "
                  f"{len(dev & twice)} of them wind twice")


if __name__ == "__main__":
    main()
