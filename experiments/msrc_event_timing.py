"""MSRC-12: three ways of timing or gating action events, on one fold's development persons.

    python experiments/msrc_event_timing.py --data ../shared/data --fold 0

Trains the candidate every fold of the protocol chose (both frame-feature variants as one ensemble, 40
atoms per class, τ 0.001) on the fold's fitting persons once and replays the development persons at 10 and
30 decisions a second.  With the margin alone as the confidence (power 0), the veto and the stillness gate
on, it prints:

- the best F1 over the null thresholds per decision rate and hysteresis (enter, exit);
- one null threshold per gesture, chosen by coordinate ascent on half the development persons, against one
  threshold for all, both read on the other half (two random halvings);
- events timed by the pose instead of the confidence peak: while a gesture is held, an event where the
  distance of the pose (bone-normalised joints in the heading frame) to that gesture's mean pose at the
  fitting persons' action points has a minimum, within an entry radius and confirmed by a rise.
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path

import numpy as np

from tabow.engine.decisions import HysteresisSmoother, neighbor_vetoes
from tabow.models.body import body_frame, body_frame_joints, world_up
from tabow.models.frames import usable_frames
from tabow.tools.msrc12_eval import BACKGROUND, PointRun, candidate_bundles, point_row, point_run
from tabow.tools.stream_eval import powered_confidence, smooth_again

from msrc_folds import dev_f1, ensemble_config, fold_arguments, fold_development_split, replay_ensemble

THRESHOLDS = (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6)
HYSTERESES = ((2, 3), (3, 5), (4, 6), (6, 9))


def rates_and_hysteresis(dev, replays, config) -> None:
    for rate, decisions in replays.items():
        for enter, exit in HYSTERESES:
            options = replace(config, enter=enter, exit=exit)
            best = max((dev_f1(dev, decisions, options, t, True, True, 0.0), t) for t in THRESHOLDS)
            print(f"{rate:g} Hz, enter {enter}, exit {exit}: best F1 {best[0]:.3f} at threshold {best[1]:g}",
                  flush=True)


def _gated(decisions):
    """Per decision: (decision, class named, confidence at power 0, passes the veto and stillness gate)."""
    return [(d, named, powered_confidence(d, 0.0),
             not d.still and named != BACKGROUND and not neighbor_vetoes(named, d.neighbors))
            for d in decisions if d.raw_label is not None or d.scores
            for named in [d.raw_label if d.raw_label is not None else d.scores[0][0]]]


def _per_gesture_f1(dev, gated, indices, thresholds, config) -> float:
    runs = []
    for k in indices:
        smoother, out = HysteresisSmoother(enter=config.enter, exit=config.exit), []
        for d, named, confidence, passes in gated[k]:
            raw = named if passes and confidence >= thresholds.get(named, thresholds[None]) else None
            smoothed = smoother.update(raw, confidence, d.t)
            out.append(replace(d, label=smoothed.label, raw_label=raw, events=smoothed.events))
        runs.append(point_run(dev[k], out, None))
    return point_row(runs, config.tolerance_s)["f1"]


def per_gesture_thresholds(dev, decisions, config) -> None:
    gated = [_gated(d) for d in decisions]
    gestures = sorted({s.clip.label for s in dev})
    persons = sorted({s.person for s in dev})
    for seed in range(2):
        half = set(np.random.default_rng(seed).permutation(persons)[:len(persons) // 2].tolist())
        fit = [k for k, s in enumerate(dev) if s.person in half]
        held = [k for k, s in enumerate(dev) if s.person not in half]
        common = max(THRESHOLDS, key=lambda t: _per_gesture_f1(dev, gated, fit, {None: t}, config))
        chosen = {None: common}
        for _ in range(2):
            for g in gestures:
                chosen[g] = max(THRESHOLDS, key=lambda t: (_per_gesture_f1(dev, gated, fit, {**chosen, g: t}, config),
                                                          -abs(t - common)))
        print(f"halving {seed}: one threshold {common:g} reads {_per_gesture_f1(dev, gated, fit, {None: common}, config):.3f}"
              f" on the choosing half, {_per_gesture_f1(dev, gated, held, {None: common}, config):.3f} on the other; "
              f"per gesture {_per_gesture_f1(dev, gated, fit, chosen, config):.3f} and "
              f"{_per_gesture_f1(dev, gated, held, chosen, config):.3f}", flush=True)


def _poses(featurizer, clip) -> np.ndarray:
    """(T, 3J) bone-normalised joints in the heading frame; NaN rows where there is none."""
    normalised = featurizer.normalised_joints(clip.positions)
    coordinates, degenerate = body_frame(normalised, tuple(body_frame_joints(featurizer.layout_)),
                                         world_up(featurizer.layout_))
    flat = coordinates.reshape(len(coordinates), -1)
    flat[degenerate | ~usable_frames(clip) | ~np.isfinite(flat).all(axis=1)] = np.nan
    return flat


def _templates(featurizer, fit) -> dict[str, np.ndarray]:
    """Each gesture's mean pose at the fitting persons' action points."""
    at_points: dict[str, list[np.ndarray]] = {}
    for s in fit:
        poses = _poses(featurizer, s.clip)
        for p in s.action_points:
            i = int(np.searchsorted(s.times, p.time_s))
            if i < len(poses) and np.isfinite(poses[i]).all():
                at_points.setdefault(s.clip.label, []).append(poses[i])
    return {g: np.mean(v, axis=0) for g, v in at_points.items()}


def _pose_events(times, held, distances, radius, delta):
    """An event at the frame the distance to the held gesture's template rises ``delta`` above its minimum
    inside ``radius`` (one per visit inside 1.3 × radius)."""
    det_t, det_l = [], []
    current, inside, low, fired = None, False, np.inf, False
    for i, g in enumerate(held):
        if g != current:
            current, inside, low, fired = g, False, np.inf, False
        if g is None:
            continue
        d = distances[g][i]
        if not inside:
            inside, low, fired = d < radius, d, False
            continue
        low = min(low, d)
        if not fired and d > low + delta:
            det_t.append(times[i])
            det_l.append(g)
            fired = True
        inside = d <= 1.3 * radius
    return np.asarray(det_t), np.asarray(det_l, dtype=str)


def pose_timing(fit, dev, decisions, bundle, config) -> None:
    templates = _templates(bundle.featurizer, fit)
    distances = []
    for s in dev:
        poses = _poses(bundle.featurizer, s.clip)
        n_joints = poses.shape[1] // 3
        distances.append({g: np.where(np.isfinite(poses).all(axis=1),
                                      np.sqrt(np.nansum((poses - t) ** 2, axis=1) / n_joints), np.inf)
                          for g, t in templates.items()})
    held = []
    for s, d in zip(dev, decisions):
        smoothed = smooth_again(d, 0.25, config.engine_options(), True, True, 0.0, (BACKGROUND,))
        labels = np.full(s.clip.n_frames, None, dtype=object)
        for a, b in zip(smoothed, [*smoothed[1:], None]):
            labels[a.seq:s.clip.n_frames if b is None else b.seq] = a.label
        held.append(labels)
    results = []
    for radius, delta in itertools.product((0.1, 0.15, 0.2, 0.25), (0.01, 0.02, 0.04)):
        runs = [PointRun(Path(s.clip.source).name, s.person, np.asarray([p.time_s for p in s.action_points]),
                         np.full(len(s.action_points), s.clip.label), *_pose_events(s.times, h, dist, radius, delta))
                for s, h, dist in zip(dev, held, distances)]
        row = point_row(runs, config.tolerance_s)
        results.append((row["f1"], row["recall"], radius, delta))
    f1, recall, radius, delta = max(results)
    print(f"pose-timed events: best F1 {f1:.3f} (recall {recall:.3f}) at radius {radius:g} m, rise {delta:g} m; "
          f"the engine's events at threshold 0.25: {dev_f1(dev, decisions, config, 0.25, True, True, 0.0):.3f}",
          flush=True)


def main() -> None:
    args = fold_arguments(__doc__.splitlines()[0], taus=False).parse_args()
    config = ensemble_config(args)
    fit, dev = fold_development_split(args.data, args.fold, config)
    _, bundle, members = next(iter(candidate_bundles(fit, config)))
    replays = {rate: replay_ensemble(dev, [bundle, *members], replace(config, decision_rate_hz=rate))
               for rate in (10.0, 30.0)}
    rates_and_hysteresis(dev, replays, config)
    per_gesture_thresholds(dev, replays[10.0], config)
    pose_timing(fit, dev, replays[10.0], bundle, config)


if __name__ == "__main__":
    main()
