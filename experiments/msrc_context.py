"""MSRC-12, one fold's ensemble candidate on its development persons, re-decided with a stream context.

    python experiments/msrc_context.py --data ../shared/data --fold 0

Trains the candidate every fold of the protocol chose (both frame-feature variants as one ensemble, 40 atoms,
τ 0.001), replays the development persons once without a context and without a threshold, then re-derives
the decisions (``with_context``: exactly the scores an engine with that context mixes) at each context
half-life and weight, and prints the best F1 over null thresholds 0.1-0.3 (mixing in the context lowers the
margins) with the engine's event logic, the margin alone as the confidence, the veto and the stillness
threshold (as ``msrc_event_logic.py`` scores it).  The first line is the candidate without a context.
"""

from __future__ import annotations

from msrc_event_logic import ENGINE, best, gated
from msrc_folds import replayed_on_command_line
from tabow.engine.context import with_context

HALF_LIVES_S = (3.0, 5.0, 10.0, 20.0, 60.0)
WEIGHTS = (0.1, 0.2, 0.35, 0.5)
# Mixing in the context lowers the margins, so the thresholds reach below the protocol's 0.2.
THRESHOLDS = (0.1, 0.15, 0.2, 0.25, 0.3)


def main() -> None:
    replayed = replayed_on_command_line(__doc__.splitlines()[0])
    dev, decisions, classes = replayed.dev, replayed.decisions, replayed.classes
    print(f"no context: {best(dev, [gated(d) for d in decisions], ENGINE, thresholds=THRESHOLDS)}", flush=True)
    for half_life in HALF_LIVES_S:
        for weight in WEIGHTS:
            leaning = [gated(with_context(d, classes, half_life, weight)) for d in decisions]
            found = best(dev, leaning, ENGINE, thresholds=THRESHOLDS)
            print(f"half-life {half_life:g} s, weight {weight:g}: {found}", flush=True)


if __name__ == "__main__":
    main()
