"""Evaluation reports: what their plots say they show."""

from __future__ import annotations

import numpy as np

from tabow.tools.evaluation import MethodRun
from tabow.tools.reports import write_plots


def _run(seed: int, accuracy: float) -> MethodRun:
    right = int(round(4 * accuracy))
    return MethodRun("bow+1nn-euclidean", "random", seed, accuracy, 0.5, 0.5, 1.0, 0.1, {},
                     ["a", "a", "b", "b"], ["a", "b", "b", "a"][:right] + ["b", "a", "a", "b"][right:],
                     (np.linspace(0, 1, 5), np.linspace(1, 0.5, 5)))


def test_a_confusion_matrix_of_several_seeds_names_the_seed_it_draws(tmp_path):
    # hdm05 --protocol random runs one split per seed and draws the first: its file and title say which.
    written = write_plots(tmp_path, [_run(7, 0.5), _run(8, 1.0)], "hdm05-random")
    assert sorted(p.name for p in written) == ["hdm05-random-bow+1nn-euclidean-seed7-confusion.png",
                                               "hdm05-random-precision-recall.png"]
    one = write_plots(tmp_path / "one", [_run(7, 0.5)], "hdm05-random")
    assert sorted(p.name for p in one) == ["hdm05-random-bow+1nn-euclidean-confusion.png",
                                           "hdm05-random-precision-recall.png"]
