"""MSRC-12, one fold's ensemble candidate on its development persons: action events reported later per gesture.

    python experiments/msrc_action_delays.py --data ../shared/data --fold 0

Trains the candidate every fold of the protocol chose (both frame-feature variants as one ensemble, 40 atoms,
τ 0.001), replays the development persons once without a threshold, and prints, at null thresholds 0.2-0.3
(the margin alone, veto and stillness on): the F1 of the engine's events; then per target of
``action_delays_for`` the delays it gives and the F1 with them, both measured on all development persons
(in-sample, as the protocol measures its choices) and cross-fitted (each half of the persons read with the
delays of the other half).
"""

from __future__ import annotations


from msrc_folds import replayed_on_command_line
from tabow.tools.msrc12_eval import BACKGROUND, action_delays_for, detected_run, point_row
from tabow.tools.stream_eval import resmoothed_detections

THRESHOLDS = (0.2, 0.25, 0.3)
TARGETS = (0.0, 0.2, 0.4)


def found_at(dev, decisions, config, threshold, delays=None):
    """Each development stream's detections (times, gestures) at ``threshold`` with ``delays``."""
    options = {**config.engine_options(), "action_delays": delays or {}}
    return [resmoothed_detections(d, s.times, threshold, options, True, True, 0.0, (BACKGROUND,))
            for s, d in zip(dev, decisions)]


def score(dev, found, config) -> dict:
    return point_row([detected_run(s, *f, None) for s, f in zip(dev, found)], config.tolerance_s)


def cross_fitted(dev, decisions, config, threshold, target):
    """Detections of each half of the persons with the delays the other half's detections give."""
    persons = sorted({s.person for s in dev})
    halves = [set(persons[0::2]), set(persons[1::2])]
    plain = found_at(dev, decisions, config, threshold)
    found = [None] * len(dev)
    for half, other in ((halves[0], halves[1]), (halves[1], halves[0])):
        source = [k for k, s in enumerate(dev) if s.person in other]
        delays = action_delays_for([dev[k] for k in source], [plain[k] for k in source], target)
        mine = [k for k, s in enumerate(dev) if s.person in half]
        for k, f in zip(mine, found_at([dev[k] for k in mine], [decisions[k] for k in mine], config, threshold,
                                       delays)):
            found[k] = f
    return found


def main() -> None:
    replayed = replayed_on_command_line(__doc__.splitlines()[0])
    dev, decisions, config = replayed.dev, replayed.decisions, replayed.config
    best = {}
    for t in THRESHOLDS:
        plain = found_at(dev, decisions, config, t)
        row = score(dev, plain, config)
        best.setdefault("none", []).append((row["f1"], t, row["latency_median_s"], {}))
        for target in TARGETS:
            delays = action_delays_for(dev, plain, target)
            row = score(dev, found_at(dev, decisions, config, t, delays), config)
            best.setdefault(f"target {target:g} s", []).append((row["f1"], t, row["latency_median_s"], delays))
            crossed = score(dev, cross_fitted(dev, decisions, config, t, target), config)
            best.setdefault(f"target {target:g} s, cross-fitted", []).append(
                (crossed["f1"], t, crossed["latency_median_s"], {}))
    for name, rows in best.items():
        f1, t, latency, delays = max(rows, key=lambda r: r[0])
        shown = ", ".join(f"{label} +{d:g} s" for label, d in delays.items())
        print(f"{name}: F1 {f1:.4f} at threshold {t:g}, median latency {latency:.2f} s"
              + (f"; delays {shown}" if shown else ""), flush=True)


if __name__ == "__main__":
    main()
