"""MSRC-12: the models ``tabow train msrc12`` makes, served as the README says, on one fold's test persons.

    python experiments/msrc_served.py --data ../shared/data --fold 0
    python experiments/msrc_served.py --data ../shared/data --fold 0 --layout coco-17   # the camera's joints

Runs ``tabow train msrc12 --subjects <the fold's training persons> --dnpdl-atoms 40``, with and without
``--body-components 8``, into a temporary folder, then ``tabow eval msrc12 --model … --member … --persons
<the fold's test persons>``, which serves the pair as ``tabow serve --model … --member …`` does, with the
serving settings the bundle carries (30 FISTA steps, the neighbour veto, concentration power 0, null
threshold 0.25), replays each test stream under the name a fold gives it and prints the action-point F1.
These are the settings fold 1 (``--fold 0``) chose in ``tabow eval msrc12``, so there the figure must be
that fold's.  With ``--layout coco-17`` both models train on the streams re-expressed in the camera's
COCO-17 keypoints (``tabow train --layout``), and the engine maps the Kinect test streams into them.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from tabow.streamer.datasets import load_msrc12
from tabow.tools.cli import dataset_dir, main as tabow
from tabow.tools.msrc12_config import Msrc12Config
from tabow.tools.msrc12_eval import person_folds

from msrc_folds import fold_arguments

def main() -> None:
    parser = fold_arguments(__doc__.splitlines()[0], taus=False)
    parser.add_argument("--layout", choices=["coco-17"], help="train in this layout (tabow train --layout)")
    args = parser.parse_args()
    persons = sorted({s.person for s in load_msrc12(dataset_dir("msrc12", args.data))})
    test = person_folds(persons, Msrc12Config().folds)[args.fold]
    subjects = [f"p{p:02d}" for p in persons if p not in test]
    with tempfile.TemporaryDirectory() as folder:
        lead, member = Path(folder) / "msrc12.npz", Path(folder) / "msrc12-body.npz"
        train = ["train", "msrc12", "--data", args.data, "--subjects", *subjects, "--dnpdl-atoms", "40",
                 *(["--layout", args.layout] if args.layout else [])]
        tabow([*train, "--out", str(lead)])
        tabow([*train, "--body-components", "8", "--out", str(member)])
        print(f"fold {args.fold}: test persons {test}")
        tabow(["eval", "msrc12", "--data", args.data, "--model", str(lead), "--member", str(member),
               "--persons", *map(str, test)])


if __name__ == "__main__":
    main()
