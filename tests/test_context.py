"""The stream context: a decayed prior over classes mixed into each decision (engine/context.py)."""

from __future__ import annotations

import numpy as np
import pytest

from tabow.engine.context import ClassContext


def test_the_first_decision_is_its_own_evidence_and_later_ones_lean_to_the_past():
    context = ClassContext(3, half_life_s=10.0, weight=0.5)
    first = np.array([0.6, 0.3, 0.1])
    np.testing.assert_allclose(context.update(first, t=0.0), first)
    ambiguous = np.array([0.4, 0.5, 0.1])
    # The context is the first decision's scores (decayed, then renormalised: the decay cancels).
    np.testing.assert_allclose(context.update(ambiguous, t=5.0), 0.5 * ambiguous + 0.5 * first)


def test_past_scores_count_half_after_one_half_life():
    context = ClassContext(2, half_life_s=2.0, weight=0.5)
    context.update(np.array([1.0, 0.0]), t=0.0)
    context.update(np.array([0.0, 1.0]), t=2.0)
    # Context at t=4: class 0 decayed twice (0.25), class 1 once (0.5).
    mixed = context.update(np.array([0.5, 0.5]), t=4.0)
    np.testing.assert_allclose(mixed, 0.5 * np.array([0.5, 0.5]) + 0.5 * np.array([0.25, 0.5]) / 0.75)


def test_reset_forgets_the_past():
    context = ClassContext(2, half_life_s=5.0, weight=0.9)
    context.update(np.array([1.0, 0.0]), t=0.0)
    context.reset()
    np.testing.assert_allclose(context.update(np.array([0.2, 0.8]), t=1.0), [0.2, 0.8])


@pytest.mark.parametrize("half_life, weight, match", [(0.0, 0.5, "half-life"), (1.0, 1.0, "weight"),
                                                      (1.0, -0.1, "weight")])
def test_bad_parameters_are_refused(half_life, weight, match):
    with pytest.raises(ValueError, match=match):
        ClassContext(2, half_life, weight)


def test_with_context_relabels_decisions_and_passes_event_only_ones():
    from tabow.engine.context import with_context
    from tabow.engine.decisions import SegmentEvent
    from tabow.engine.recognizer import Decision

    def decided(t, evidence):
        order = sorted(range(2), key=lambda k: -evidence[k])
        return Decision("s", int(t * 10), t, None, "ab"[order[0]], 0.0, scores=(("ab"[order[0]], evidence[order[0]]),),
                        evidence=evidence, concentration=0.5)

    end = Decision("s", 30, 3.0, None, None, 0.0, events=(SegmentEvent("end", "a"),))
    decisions = [decided(0.0, (0.9, 0.1)), decided(1.0, (0.9, 0.1)), decided(2.0, (0.4, 0.6)), end]
    out = with_context(decisions, ["a", "b"], half_life_s=100.0, weight=0.5)
    # The third window alone says b; half of it is the past's a: (0.65, 0.35), margin 1 - 0.35/0.65.
    assert [d.raw_label for d in out] == ["a", "a", "a", None]
    assert out[2].confidence == pytest.approx((1 - 0.35 / 0.65) * 0.5, rel=1e-3)
    assert out[2].scores == (("a", pytest.approx(0.65, rel=1e-3)),)  # as many scores as the decision had
    assert out[3] is end
