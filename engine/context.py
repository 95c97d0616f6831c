"""A stream's recent past as a prior over classes.

People repeat what they were doing: a player performs one gesture several times, an exercise fills
minutes.  :class:`ClassContext` keeps a stream's class scores decayed with a half-life and mixes
their share into each new decision's scores, so an ambiguous window leans towards what the stream
has lately been.  The window's own evidence is kept beside the mixed scores (``Decision.evidence``),
so the same decisions can be re-derived at any other half-life and weight
(:func:`with_context`) without replaying the stream.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from .decisions import margin_confidence


class ClassContext:
    """Decayed sum of one stream's class scores, mixed into each decision's scores.

    Parameters
    ----------
    n_classes : int
    half_life_s : float
        Seconds after which a past decision's scores count half.
    weight : float
        Share in [0, 1) of the context in the mixed scores ``(1 - weight) * p + weight * c / sum(c)``;
        0 leaves every decision's scores as they are.
    """

    def __init__(self, n_classes: int, half_life_s: float, weight: float) -> None:
        if not half_life_s > 0:
            raise ValueError(f"context half-life must be positive seconds, got {half_life_s}")
        if not 0 <= weight < 1:
            raise ValueError(f"context weight must be in [0, 1), got {weight}")
        self.half_life_s = float(half_life_s)
        self.weight = float(weight)
        self._sum = np.zeros(n_classes)
        self._mixed = np.zeros(n_classes)
        self._t: float | None = None

    def reset(self) -> None:
        """Forget the stream's past."""
        self._sum[:] = 0.0
        self._t = None

    def update(self, scores: np.ndarray, t: float) -> np.ndarray:
        """Mix the context before this decision into ``scores`` (n_classes,), then add them to it.

        Returns the mixed scores (a buffer reused by the next call), summing to 1 when ``scores`` do.
        """
        if self._t is not None:
            self._sum *= 0.5 ** (max(0.0, t - self._t) / self.half_life_s)
        self._t = t
        total = self._sum.sum()
        if total > 0 and self.weight > 0:
            np.multiply(self._sum, self.weight / total, out=self._mixed)
            self._mixed += (1.0 - self.weight) * scores
        else:
            self._mixed[:] = scores
        self._sum += scores
        return self._mixed


def with_context(decisions: Sequence[Any], class_names: Sequence[str], half_life_s: float,
                 weight: float) -> list[Any]:
    """One stream's decisions as an engine with this context would have made them, before null rejection.

    Parameters
    ----------
    decisions : sequence of Decision
        One stream's decisions, in order, from an engine without a context (or with any: the window's
        own ``evidence`` is what is mixed).  Decisions without evidence (ends of stream) pass unchanged.
    class_names : sequence of str
        The model's classes, in the order of ``evidence``.

    Returns
    -------
    list of Decision
        Raw label, confidence and scores from the mixed scores; ``label`` and ``events`` are those of the
        input, so smooth them again (``smooth_again``) to apply a threshold and hysteresis.
    """
    context = ClassContext(len(class_names), half_life_s, weight)
    names = list(class_names)
    out = []
    for d in decisions:
        if not d.evidence:
            out.append(d)
            continue
        mixed = context.update(np.asarray(d.evidence, dtype=float), d.t)
        order = np.argsort(-mixed, kind="stable")
        top = len(d.scores)
        out.append(replace(d, raw_label=names[order[0]], confidence=margin_confidence(mixed, d.concentration),
                           scores=tuple((names[k], float(mixed[k])) for k in order[:top].tolist())))
    return out
