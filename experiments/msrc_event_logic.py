"""MSRC-12, one fold's ensemble candidate on its development persons: the event logic around its decisions.

    python experiments/msrc_event_logic.py --data ../shared/data --fold 0
    python experiments/msrc_event_logic.py --data ../shared/data --fold 0 --cap 2000

Trains the candidate every fold of the protocol chose (both frame-feature variants as one ensemble, 40 atoms,
τ 0.001, at most ``--cap`` training instances per class), replays the development persons once without a
threshold, and prints the best F1 over null thresholds 0.2-0.3 (the margin alone, veto and stillness on):
with the engine's event logic; with one of its settings changed (hysteresis, the peak detector's drop and
dip, the refractory time); and with the peaks taken of another signal than the decision's confidence.
"""

from __future__ import annotations

from dataclasses import replace

from msrc_folds import ensemble_config, fold_arguments, replayed_candidate
from tabow.engine.decisions import HysteresisSmoother, PeakDetector, neighbor_vetoes
from tabow.tools.msrc12_config import Msrc12Config
from tabow.tools.msrc12_eval import BACKGROUND, detected_run, point_row
from tabow.tools.stream_eval import detections, powered_confidence

THRESHOLDS = (0.2, 0.25, 0.3)
TOLERANCE_S = Msrc12Config().tolerance_s
ENGINE = {"enter": 2, "exit": 3, "drop": 0.1, "dip": 0.15, "refractory_s": 1.5}
CHANGES = {"enter": (1, 3), "exit": (1, 2, 5, 8), "drop": (0.05, 0.2, 0.3), "dip": (0.1, 0.25, 0.35),
           "refractory_s": (1.0, 1.25, 1.75, 2.0)}
SIGNALS = {"top score": lambda d: d.scores[0][1], "rejection score": lambda d: d.confidence,
           "concentration": lambda d: d.concentration, "score gap": lambda d: d.scores[0][1] - d.scores[1][1]}


def gated(decisions):
    """Per decision: it, its label, its margin-alone confidence, and whether veto and stillness let it stand."""
    rows = []
    for d in decisions:
        if d.raw_label is None and not d.scores:
            continue
        named = d.raw_label if d.raw_label is not None else d.scores[0][0]
        stands = not d.still and named != BACKGROUND and not neighbor_vetoes(named, d.neighbors)
        rows.append((d, named, powered_confidence(d, 0.0), stands))
    return rows


def f1(dev, rows_per_stream, threshold, settings, signal=None):
    """Action-point F1 with the event logic ``settings``; peaks of ``signal`` (default: the confidence)."""
    runs = []
    for stream, rows in zip(dev, rows_per_stream):
        smoother = HysteresisSmoother(enter=settings["enter"], exit=settings["exit"],
                                      refractory_s=settings["refractory_s"],
                                      peaks=PeakDetector(settings["drop"], settings["dip"]))
        out = []
        for d, named, margin, stands in rows:
            raw = named if stands and margin >= threshold else None
            smoothed = smoother.update(raw, margin if signal is None else signal(d), d.t)
            out.append(replace(d, label=smoothed.label, raw_label=raw, events=smoothed.events))
        runs.append(detected_run(stream, *detections(out, stream.times), threshold))
    return point_row(runs, TOLERANCE_S)


def best(dev, rows, settings, signal=None, thresholds=THRESHOLDS) -> str:
    scored = [(f1(dev, rows, t, settings, signal), t) for t in thresholds]
    row, t = max(scored, key=lambda s: s[0]["f1"])
    return f"F1 {row['f1']:.4f} (P {row['precision']:.3f}, R {row['recall']:.3f}) at threshold {t:g}"


def main() -> None:
    parser = fold_arguments(__doc__.splitlines()[0], taus=False)
    parser.add_argument("--cap", type=int, default=300, help="training instances per class (the protocol's 300)")
    args = parser.parse_args()
    config = replace(ensemble_config(args), max_per_class=(args.cap,))
    print(f"at most {args.cap} training instances per class", flush=True)
    replayed = replayed_candidate(args.data, args.fold, config)
    dev, rows = replayed.dev, [gated(d) for d in replayed.decisions]
    print(f"engine's event logic {ENGINE}: {best(dev, rows, ENGINE)}", flush=True)
    for name, values in CHANGES.items():
        for value in values:
            print(f"{name} {value}: {best(dev, rows, {**ENGINE, name: value})}", flush=True)
    for name, signal in SIGNALS.items():
        print(f"peaks of the {name}: {best(dev, rows, ENGINE, signal)}", flush=True)


if __name__ == "__main__":
    main()
