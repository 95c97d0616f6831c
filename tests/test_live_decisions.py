"""The live decision budget (warm-started, few FISTA iterations) against the exact solver, on real HDM05."""

from __future__ import annotations

import numpy as np

from tabow.engine.recognizer import StreamRecognizer
from tabow.streamer import datasets
from tabow.streamer.protocol import FrameMessage
from tabow.tools.training import TrainConfig, train_bundle


def _top_classes(bundle, frames, **options) -> list[str]:
    recognizer = StreamRecognizer(bundle, **options)
    return [d.scores[0][0] for d in map(recognizer.process, frames) if d is not None]


def test_live_budget_matches_exact_solver_on_hdm05(hdm05_dir):
    train = datasets.load_hdm05(hdm05_dir, actors=["bd", "dg"], cache=True)[::3]
    test = datasets.load_hdm05(hdm05_dir, actors=["mm"], cache=True)[::12]
    config = TrainConfig(n_words=48, window_lengths_s=(1.0, 2.0))
    bundle = train_bundle(train, config)
    positions = np.concatenate([c.positions for c in test])
    frames = [FrameMessage("mm", i, i / 120, "hdm05", positions[i], 120.0) for i in range(len(positions))]
    live = _top_classes(bundle, frames)
    exact = _top_classes(bundle, frames, code_iter=None, code_tol=None, warm_start=False)
    assert len(live) == len(exact) > 50
    agreement = np.mean(np.asarray(live) == np.asarray(exact))
    # Measured: 0.85 on this small model (whose 500-iteration "exact" solve itself differs from a
    # 3000-iteration one on 2 % of decisions), 0.99 on the default HDM05 model (`tabow bench --data`).
    assert agreement >= 0.75, agreement
