"""MSRC-12, one fold's ensemble candidate on its development persons: a refractory time per gesture.

    python experiments/msrc_refractory.py --data ../shared/data --fold 0

Wind it up is performed faster than any other gesture: about a fifth of its action points follow the one
before within 1 s, and hardly any of another gesture's do (the script prints the shares first), so the
engine's one refractory time of 1.5 s (no second ``action`` event of a label sooner) cannot detect them.
This trains the candidate every fold of the protocol chose (as ``msrc_event_logic.py``), replays the
development persons once, and prints the best F1 over null thresholds 0.2-0.3 with the engine's 1.5 s for
every gesture, with one shorter time for every gesture, and with each gesture's own time from the gaps
between its action points in the fitting persons' streams (a quantile of them times a factor, at most 1.5
s), per gesture as well.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import replace

import numpy as np

from msrc_event_logic import ENGINE, THRESHOLDS, TOLERANCE_S, gated
from msrc_folds import replayed_on_command_line
from tabow.engine.decisions import EVENT_ACTION, HysteresisSmoother, PeakDetector
from tabow.tools.msrc12_eval import detected_run, point_row
from tabow.tools.stream_eval import detections


def gesture_gaps(streams) -> dict[str, np.ndarray]:
    """Per gesture, the seconds between consecutive action points of its streams."""
    gaps = defaultdict(list)
    for s in streams:
        gaps[s.clip.label].extend(np.diff(np.sort([a.time_s for a in s.action_points])))
    return {label: np.asarray(g) for label, g in gaps.items()}


def learned_times(gaps: dict[str, np.ndarray], quantile: float, factor: float, cap: float = 1.5) -> dict:
    return {label: min(cap, factor * float(np.quantile(g, quantile))) for label, g in gaps.items() if len(g)}


def row(dev, rows_per_stream, threshold, refractory: dict[str, float], default: float):
    """Action-point F1 with the engine's event logic but a refractory time per label."""
    runs = []
    for stream, rows in zip(dev, rows_per_stream):
        smoother = HysteresisSmoother(enter=ENGINE["enter"], exit=ENGINE["exit"], refractory_s=0.0,
                                      peaks=PeakDetector(ENGINE["drop"], ENGINE["dip"]))
        last: dict[str, float] = {}
        out = []
        for d, named, margin, stands in rows:
            raw = named if stands and margin >= threshold else None
            smoothed = smoother.update(raw, margin, d.t)
            events = []
            for event in smoothed.events:
                if event.kind == EVENT_ACTION:
                    if d.t - last.get(event.label, -np.inf) < refractory.get(event.label, default):
                        continue
                    last[event.label] = d.t
                events.append(event)
            out.append(replace(d, label=smoothed.label, raw_label=raw, events=tuple(events)))
        runs.append(detected_run(stream, *detections(out, stream.times), threshold))
    return point_row(runs, TOLERANCE_S)


def best(dev, rows, refractory, default=ENGINE["refractory_s"]) -> str:
    scored = [(row(dev, rows, t, refractory, default), t) for t in THRESHOLDS]
    found, t = max(scored, key=lambda s: s[0]["f1"])
    wind = found["per_class"].get("Wind it up", {})
    return (f"F1 {found['f1']:.4f} (P {found['precision']:.3f}, R {found['recall']:.3f}) at threshold {t:g}; "
            f"Wind it up F1 {wind.get('f1', float('nan')):.3f} R {wind.get('recall', float('nan')):.3f}")


def main() -> None:
    replayed = replayed_on_command_line(__doc__.splitlines()[0])
    dev, gaps = replayed.dev, gesture_gaps(replayed.fit)
    for label, g in sorted(gaps.items()):
        print(f"{label}: {np.mean(g < 1.0):.0%} of its action points within 1 s of the one before, "
              f"{np.mean(g < 1.5):.0%} within 1.5 s", flush=True)
    rows = [gated(d) for d in replayed.decisions]
    print(f"1.5 s for every gesture (the engine's): {best(dev, rows, {})}", flush=True)
    for default in (1.0, 0.75, 0.5):
        print(f"{default} s for every gesture: {best(dev, rows, {}, default)}", flush=True)
    for quantile in (0.01, 0.05, 0.1):
        for factor in (0.7, 0.9):
            times = learned_times(gaps, quantile, factor)
            shown = ", ".join(f"{k} {v:.2f}" for k, v in sorted(times.items()) if v < 1.5)
            print(f"per gesture, {factor} x the {quantile} quantile of its gaps ({shown}; others 1.5): "
                  f"{best(dev, rows, times)}", flush=True)


if __name__ == "__main__":
    main()
