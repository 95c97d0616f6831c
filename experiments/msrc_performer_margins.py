"""MSRC-12, one fold's ensemble candidate on its development persons: margins scaled by the stream's own.

    python experiments/msrc_performer_margins.py --data ../shared/data --fold 0 [--dev-rotation]

A performer whose gestures look unlike the training persons' gets low margins on every decision, and the
null threshold rejects them all (persons 18 and 2, the two weakest test persons, read F1 0.62 and 0.66 in the
README's MSRC-12 run, the others 0.79-0.95).  A per-performer threshold scales
each decision's margin (the protocol's confidence at concentration power 0, ``1 - second / best``) by
``ref / q90``, where ``q90`` is the 90 % quantile of the margins of the stream's decisions that named a
gesture over the last ``window`` seconds, clipped to a range, and 1 until ``MIN_RECENT`` such decisions have
been seen.  This trains the candidate every fold of the protocol chose (as ``msrc_event_logic.py``), replays
the development persons once, and prints the F1 (veto and stillness on) at each threshold, unscaled and with
each scaling.
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace
from typing import Any, Sequence

import numpy as np

from msrc_folds import replayed_on_command_line, rethresholded
from tabow.tools.msrc12_eval import BACKGROUND, detected_run, point_row
from tabow.tools.stream_eval import detections

THRESHOLDS = (0.2, 0.25, 0.3, 0.35)
WINDOWS_S = (20.0, 60.0)
REFERENCES = (0.45, 0.55)
FACTOR_RANGES = ((0.8, 1.5), (0.67, 2.0))
MIN_RECENT = 20
QUANTILE = 0.9


def margin(d: Any) -> float:
    """The decision's margin of its best class over the second (0 without two scored classes)."""
    if len(d.scores) < 2 or d.scores[0][1] <= 0:
        return 0.0
    return 1.0 - d.scores[1][1] / d.scores[0][1]


def scaled(decisions: Sequence[Any], times: np.ndarray, window_s: float, ref: float,
           factor_range: tuple[float, float]) -> list[Any]:
    """One stream's decisions with each margin scaled by ``ref`` over the stream's recent 90 % quantile.

    The second score is rewritten so that ``1 - second / best`` is the scaled margin (at most 1): the
    re-derivation at concentration power 0 reads the confidence from the scores, and the best class, hence the
    veto, stays.  Only the decisions before a decision set its factor (a live engine could do the same).
    """
    recent: deque[tuple[float, float]] = deque()
    out = []
    for d in decisions:
        if len(d.scores) < 2:
            out.append(d)
            continue
        t = float(times[min(d.seq, len(times) - 1)])
        while recent and t - recent[0][0] > window_s:
            recent.popleft()
        factor = 1.0
        if len(recent) >= MIN_RECENT:
            q = float(np.quantile([m for _, m in recent], QUANTILE))
            factor = float(np.clip(ref / max(q, 1e-6), *factor_range))
        own = margin(d)
        if d.scores[0][0] != BACKGROUND:
            recent.append((t, own))
        best = d.scores[0]
        second = (d.scores[1][0], best[1] * (1.0 - min(1.0, own * factor)))
        out.append(replace(d, scores=(best, second, *d.scores[2:])))
    return out


def f1_at(dev: Sequence[Any], decisions: Sequence[Sequence[Any]], config: Any, threshold: float) -> float:
    """Action-point F1 over ``dev`` at ``threshold`` with the veto, the stillness gate and the margin alone."""
    runs = [detected_run(s, *detections(rethresholded(d, config, threshold, veto=True, power=0.0), s.times),
                         threshold) for s, d in zip(dev, decisions)]
    return point_row(runs, config.tolerance_s)["f1"]


def print_row(name: str, dev: Sequence[Any], decisions: Sequence[Sequence[Any]], config: Any) -> None:
    """One line: the F1 at every threshold of :data:`THRESHOLDS` and the best of them."""
    scores = [f1_at(dev, decisions, config, t) for t in THRESHOLDS]
    sweep = " ".join(f"{t:g}:{f:.4f}" for t, f in zip(THRESHOLDS, scores))
    print(f"{name}: {sweep}; best {max(scores):.4f}", flush=True)


def main() -> None:
    replayed = replayed_on_command_line(__doc__.splitlines()[0])
    dev, config = replayed.dev, replayed.config
    print_row("unscaled", dev, replayed.decisions, config)
    for window_s in WINDOWS_S:
        for ref in REFERENCES:
            for factor_range in FACTOR_RANGES:
                decisions = [scaled(d, s.times, window_s, ref, factor_range) for s, d in zip(dev, replayed.decisions)]
                print_row(f"window {window_s:g} s, ref {ref:g}, factor {factor_range[0]:g}-{factor_range[1]:g}",
                          dev, decisions, config)


if __name__ == "__main__":
    main()
