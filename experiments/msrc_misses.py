"""MSRC-12, one fold's ensemble candidate on its development persons: why action points are missed.

    python experiments/msrc_misses.py --data ../shared/data --fold 1

Trains the candidate every fold of the protocol chose (as ``msrc_event_logic.py``), replays the development
persons once and re-derives the engine's decisions at null threshold 0.25 (the margin alone, veto and stillness
on; what folds 1 and 5 of the protocol chose). Each action point the protocol's matching leaves unmatched is put
in the first of these that holds: an ``action`` event of its gesture within the tolerance, which the one-to-one
matching could not free from another point; one 1-2 s away; its gesture adopted within the tolerance but no
event; its gesture a raw label there but never adopted; its gesture on top of the scores there but rejected
(threshold, veto, stillness); its gesture never on top. Then the times of matched detections from their action
points, and of the nearest detection of an unmatched one's gesture beyond the tolerance, late and early.
"""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np

from msrc_folds import replayed_on_command_line, rethresholded
from tabow.tools import stream_metrics
from tabow.tools.msrc12_eval import point_run

THRESHOLD = 0.25
CAUSES = ("event taken by another point", "event 1-2 s away", "adopted, no event", "raw label, never adopted",
          "on top, rejected", "never on top")


def cause(decisions, times: np.ndarray, detections: np.ndarray, point_s: float, gesture: str,
          tolerance_s: float) -> str:
    """Why the action point of ``gesture`` at ``point_s`` was missed (one of :data:`CAUSES`)."""
    if np.any(np.abs(detections - point_s) <= tolerance_s):
        return CAUSES[0]
    if np.any(np.abs(detections - point_s) <= 2.0):
        return CAUSES[1]
    near = [d for d, t in zip(decisions, times) if abs(t - point_s) <= tolerance_s]
    if any(d.label == gesture for d in near):
        return CAUSES[2]
    if any(d.raw_label == gesture for d in near):
        return CAUSES[3]
    if any(d.scores and d.scores[0][0] == gesture for d in near):
        return CAUSES[4]
    return CAUSES[5]


def main() -> None:
    replayed = replayed_on_command_line(__doc__.splitlines()[0])
    tolerance = replayed.config.tolerance_s
    causes: dict[str, Counter] = defaultdict(Counter)
    matched, beyond = [], []
    for stream, raw in zip(replayed.dev, replayed.decisions):
        decisions = rethresholded(raw, replayed.config, THRESHOLD, veto=True, power=0.0)
        run = point_run(stream, decisions, THRESHOLD)
        scores = stream_metrics.match_action_points(run.truth_times, run.truth_labels, run.det_times,
                                                    run.det_labels, tolerance)
        matched.extend(scores.latencies_s)
        gesture = stream.clip.label
        own = run.det_times[run.det_labels == gesture]
        times = stream.times[[d.seq for d in decisions]]
        for k in sorted(set(range(len(run.truth_times))) - set(scores.matches[:, 0].tolist())):
            point_s = run.truth_times[k]
            causes[gesture][cause(decisions, times, own, point_s, gesture, tolerance)] += 1
            if len(own):
                beyond.append(own[np.argmin(np.abs(own - point_s))] - point_s)
    total = Counter()
    for gesture in sorted(causes):
        total.update(causes[gesture])
        print(f"{gesture}: " + ", ".join(f"{c} {causes[gesture][c]}" for c in CAUSES if causes[gesture][c]))
    print("all unmatched: " + ", ".join(f"{c} {total[c]}" for c in CAUSES))
    matched, beyond = np.asarray(matched), np.asarray(beyond)
    p10, p50, p90 = np.percentile(matched, [10, 50, 90])
    print(f"matched detections from their action points: median {p50:+.2f} s, p10 {p10:+.2f}, p90 {p90:+.2f}")
    late = beyond[(beyond > tolerance) & (beyond <= tolerance + 0.25)]
    early = beyond[(beyond < -tolerance) & (beyond >= -tolerance - 0.25)]
    print(f"nearest detection of an unmatched action point's gesture: {len(late)} within 0.25 s beyond the "
          f"tolerance late, {len(early)} early, of {len(beyond)}")


if __name__ == "__main__":
    main()
