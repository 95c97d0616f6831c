"""MSRC-12, one fold's ensemble candidate on its development persons: a neighbour veto for weak decisions only.

    python experiments/msrc_soft_veto.py --data ../shared/data --fold 0

Recall is what the protocol's figure lacks most, and the veto (a decision whose nearest training window
names its second class is "no action") removes right decisions too.  This trains the candidate every fold
of the protocol chose (as ``msrc_event_logic.py``), replays the development persons once, and prints the
best F1 over null thresholds 0.2-0.3 (margin alone, stillness on) with the veto off, on for every decision
(the protocol's), and on only for decisions whose margin is below a ceiling.
"""

from __future__ import annotations

from msrc_event_logic import ENGINE, best, gated
from msrc_folds import replayed_on_command_line
from tabow.engine.decisions import neighbor_vetoes
from tabow.tools.msrc12_eval import BACKGROUND

CEILINGS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8)


def vetoed_below(rows, ceiling: float):
    """``gated`` rows whose veto stands only below margin ``ceiling`` (0: no veto)."""
    out = []
    for d, named, margin, stands in rows:
        if not stands and not d.still and named != BACKGROUND and neighbor_vetoes(named, d.neighbors):
            stands = margin >= ceiling
        out.append((d, named, margin, stands))
    return out


def main() -> None:
    replayed = replayed_on_command_line(__doc__.splitlines()[0])
    dev, rows = replayed.dev, [gated(d) for d in replayed.decisions]
    print(f"veto on every decision (the protocol's): {best(dev, rows, ENGINE)}", flush=True)
    print(f"no veto: {best(dev, [vetoed_below(r, 0.0) for r in rows], ENGINE)}", flush=True)
    for ceiling in CEILINGS:
        print(f"veto below margin {ceiling:g}: {best(dev, [vetoed_below(r, ceiling) for r in rows], ENGINE)}",
              flush=True)


if __name__ == "__main__":
    main()
