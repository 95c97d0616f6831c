"""MSRC-12, one fold's ensemble candidate on its development persons: thresholds on two margins.

    python experiments/msrc_two_margins.py --data ../shared/data --fold 0

The protocol's confidence (the margin alone) is ``1 - second / best`` of the class scores, whichever class
is second.  A decision whose second class is the background is unsure whether anything is performed; one
whose second is another gesture is unsure which, and naming the wrong gesture costs a miss and a false alarm
at once.  This trains the candidate every fold of the protocol chose (as ``msrc_event_logic.py``), replays
the development persons once, and prints the best F1 (veto and stillness on) with the protocol's single
threshold (0.2-0.3) and with a pair: the margin over the background above one, over the best other gesture
above the other.
"""

from __future__ import annotations

from msrc_event_logic import ENGINE, THRESHOLDS, f1, gated
from msrc_folds import replayed_on_command_line
from tabow.tools.msrc12_eval import BACKGROUND

AGAINST_BACKGROUND = (0.1, 0.15, 0.2, 0.25, 0.3, 0.4)
AGAINST_GESTURES = (0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)


def margins(d) -> tuple[float, float]:
    """The best class's margin over the background and over the best other gesture (a class not scored counts
    as 0, so its margin is 1); both 0 when the best class is the background or nothing scores."""
    scores = dict(d.scores)
    named = d.scores[0][0]
    first = d.scores[0][1]
    if first <= 0 or named == BACKGROUND:
        return 0.0, 0.0
    others = [s for c, s in d.scores[1:] if c != BACKGROUND]
    return 1.0 - scores.get(BACKGROUND, 0.0) / first, 1.0 - (max(others) if others else 0.0) / first


def two_gate(rows, background: float, gestures: float):
    """One stream's ``gated`` rows, each standing only where both margins clear their thresholds; the confidence
    is left as it is, for the peaks (``f1`` at threshold 0 then applies this gate alone)."""
    out = []
    for d, named, margin, stands in rows:
        over_background, over_gestures = margins(d)
        out.append((d, named, margin, stands and over_background >= background and over_gestures >= gestures))
    return out


def main() -> None:
    replayed = replayed_on_command_line(__doc__.splitlines()[0])
    dev, rows = replayed.dev, [gated(d) for d in replayed.decisions]
    for t in THRESHOLDS:
        found = f1(dev, rows, t, ENGINE)
        print(f"one threshold {t:g}: F1 {found['f1']:.4f} (P {found['precision']:.3f}, R {found['recall']:.3f})",
              flush=True)
    found = {(b, g): f1(dev, [two_gate(r, b, g) for r in rows], 0.0, ENGINE)
             for b in AGAINST_BACKGROUND for g in AGAINST_GESTURES}
    for b in AGAINST_BACKGROUND:
        line = " ".join(f"{g:g}:{found[b, g]['f1']:.3f}" for g in AGAINST_GESTURES)
        print(f"over the background {b:g}; over the gestures {line}", flush=True)
    (b, g), top = max(found.items(), key=lambda item: item[1]["f1"])
    print(f"best pair: over the background {b:g}, over the gestures {g:g}: F1 {top['f1']:.4f} "
          f"(P {top['precision']:.3f}, R {top['recall']:.3f})", flush=True)


if __name__ == "__main__":
    main()
