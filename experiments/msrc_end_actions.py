"""MSRC-12, one fold's ensemble candidate on its development persons: action events at a segment's end.

    python experiments/msrc_end_actions.py --data ../shared/data --fold 0 --dev-rotation

The engine reports an ``action`` event where the held label's confidence peaks.  A gesture whose moment
is when it is done can peak before that moment by a time that varies from one performance to the next,
which a fixed delay (``msrc_action_delays.py``) cannot follow; the end of its segment can.  This trains the
candidate every fold of the protocol chose, replays the development persons once, and prints, at null
thresholds 0.2-0.3 (the margin alone, veto and stillness on): each gesture's F1 with its events at the
peaks and at its segments' ends (the engine's ``end_actions``); then the overall F1 when the gestures whose
F1 at the end beats that at the peaks by more than a margin take their events there, chosen on all
development persons (in-sample, as the protocol measures its choices) and cross-fitted (each half of the
persons read with the gestures the other half chooses).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from msrc_folds import replayed_on_command_line
from tabow.tools.msrc12_eval import BACKGROUND, LiveSettings, detected_run, end_actions_for, point_row
from tabow.tools.stream_eval import resmoothed_detections

THRESHOLDS = (0.2, 0.25, 0.3)
MARGINS = (0.0, 0.02, 0.05)


def settings_at(threshold: float) -> LiveSettings:
    """The decisions' settings every fold chose but the threshold: the margin alone, veto and stillness on."""
    return LiveSettings(300, threshold, 30, neighbor_veto=True, still=True, concentration_power=0.0)


def runs_at(dev: Sequence[Any], decisions: Sequence[Any], config, threshold: float, end_actions) -> list:
    """Each development stream's action points and detections at ``threshold`` with ``end_actions``."""
    options = {**config.engine_options(), "end_actions": tuple(end_actions)}
    return [detected_run(s, *resmoothed_detections(d, s.times, threshold, options, True, True, 0.0, (BACKGROUND,)),
                         threshold) for s, d in zip(dev, decisions)]


def scored(dev: Sequence[Any], decisions: Sequence[Any], config, threshold: float, end_actions) -> dict:
    """The development streams' action-point row at ``threshold`` with ``end_actions``."""
    return point_row(runs_at(dev, decisions, config, threshold, end_actions), config.tolerance_s)


def chosen(dev, decisions, config, threshold: float, margin: float) -> tuple[str, ...]:
    """The gestures the protocol's :func:`end_actions_for` gives these streams at ``threshold`` and ``margin``."""
    return end_actions_for(dev, decisions, (BACKGROUND,), settings_at(threshold),
                           replace(config, end_action_margin=margin))


def cross_fitted(dev, decisions, config, threshold: float, margin: float) -> dict:
    """The row of each half of the persons read with the gestures the other half chooses."""
    persons = sorted({s.person for s in dev})
    halves = [[j for j, s in enumerate(dev) if s.person in persons[k::2]] for k in (0, 1)]
    parts = [([dev[j] for j in half], [decisions[j] for j in half]) for half in halves]
    picks = [chosen(*part, config, threshold, margin) for part in parts]
    runs = [run for part, other in zip(parts, reversed(picks)) for run in runs_at(*part, config, threshold, other)]
    return {**point_row(runs, config.tolerance_s), "picks": picks}


def main() -> None:
    replayed = replayed_on_command_line(__doc__.splitlines()[0])
    dev, decisions, config, classes = replayed.dev, replayed.decisions, replayed.config, replayed.classes
    gestures = [c for c in classes if c != BACKGROUND]
    best: dict[str, list] = {}
    for t in THRESHOLDS:
        peak, end = scored(dev, decisions, config, t, ()), scored(dev, decisions, config, t, gestures)
        print(f"threshold {t:g}: F1 {peak['f1']:.4f} at the peaks, {end['f1']:.4f} at every segment's end; per "
              "gesture " + ", ".join(f"{g} {peak['per_class'][g]['f1']:.3f} / {end['per_class'][g]['f1']:.3f}"
                                     for g in sorted(peak["per_class"])), flush=True)
        best.setdefault("the peaks (the engine)", []).append((peak["f1"], t, peak["latency_median_s"], ""))
        for margin in MARGINS:
            picks = chosen(dev, decisions, config, t, margin)
            row = scored(dev, decisions, config, t, picks)
            best.setdefault(f"margin {margin:g}, in-sample", []).append(
                (row["f1"], t, row["latency_median_s"], ", ".join(picks)))
            crossed = cross_fitted(dev, decisions, config, t, margin)
            best.setdefault(f"margin {margin:g}, cross-fitted", []).append(
                (crossed["f1"], t, crossed["latency_median_s"], " | ".join(", ".join(p) for p in crossed["picks"])))
    for name, rows in best.items():
        f1, t, latency, picks = max(rows, key=lambda r: r[0])
        print(f"{name}: F1 {f1:.4f} at threshold {t:g}, median latency {latency:.2f} s"
              + (f"; at the end: {picks}" if picks else ""), flush=True)


if __name__ == "__main__":
    main()
