"""MSRC-12: the models ``tabow train msrc12`` makes, served as the README says, on one fold's test persons.

    python experiments/msrc_served.py --data ../shared/data --fold 0

Runs ``tabow train msrc12 --subjects <the fold's training persons> --dnpdl-atoms 40``, with and without
``--body-components 8``, into a temporary folder; builds the engine ``tabow serve --model … --member …
--code-iter 30 --neighbor-veto --concentration-power 0 --null-threshold 0.25`` builds; replays the fold's
test persons through it, each stream under the name the evaluation gives it; and prints their action-point
F1.  These are the settings fold 1 (``--fold 0``) chose in ``tabow eval msrc12``, so there the figure must be
that fold's.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from tabow.streamer.datasets import load_msrc12
from tabow.streamer.sources import ClipSource
from tabow.tools.cli import build_parser, dataset_dir, main as tabow
from tabow.tools.live import make_server
from tabow.tools.stream_eval import StreamEvalConfig, _stream_name, person_folds, point_row, point_run

from msrc_folds import fold_arguments

SERVE_FLAGS = ["--code-iter", "30", "--neighbor-veto", "--concentration-power", "0", "--null-threshold", "0.25"]


def main() -> None:
    args = fold_arguments(__doc__.splitlines()[0], taus=False).parse_args()
    root = dataset_dir("msrc12", args.data)
    config = StreamEvalConfig()
    persons = sorted({s.person for s in load_msrc12(root)})
    test = person_folds(persons, config.folds)[args.fold]
    subjects = [f"p{p:02d}" for p in persons if p not in test]
    with tempfile.TemporaryDirectory() as folder:
        lead, member = Path(folder) / "msrc12.npz", Path(folder) / "msrc12-body.npz"
        train = ["train", "msrc12", "--data", args.data, "--subjects", *subjects, "--dnpdl-atoms", "40"]
        tabow([*train, "--out", str(lead)])
        tabow([*train, "--body-components", "8", "--out", str(member)])
        serve = build_parser().parse_args(["serve", "--model", str(lead), "--member", str(member), *SERVE_FLAGS])
        engine = make_server(serve).engine
    streams = load_msrc12(root, persons=test)
    runs = []
    for k, stream in enumerate(streams):
        source = ClipSource(stream.clip, stream=_stream_name(stream, k), speed=0)
        decisions = [d for d in (engine.process(message, now=0.0) for message in source) if d is not None]
        runs.append(point_run(stream, decisions, 0.25))
    row = point_row(runs, config.tolerance_s)
    print(f"fold {args.fold} (test persons {test}), {len(streams)} streams: F1 {row['f1']:.3f}, precision "
          f"{row['precision']:.3f}, recall {row['recall']:.3f}, median latency {row['latency_median_s']:.2f} s")


if __name__ == "__main__":
    main()
