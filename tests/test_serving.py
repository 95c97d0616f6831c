"""The serving settings a bundle carries: validation, precedence, and what they hand the engine."""

from __future__ import annotations

import math

import pytest

from tabow.models.serving import ServingSettings


def test_the_command_lines_settings_go_over_the_models_and_leave_the_rest():
    model = ServingSettings(decision_rate_hz=30.0, enter=1, exit=12, neighbor_veto=True)
    given = ServingSettings(exit=4, neighbor_veto=False, code_iter=30)
    assert given.over(model) == ServingSettings(decision_rate_hz=30.0, enter=1, exit=4, code_iter=30,
                                                neighbor_veto=False)
    assert ServingSettings().over(model) == model and model.over(ServingSettings()) == model


def test_json_round_trip_holds_only_what_is_set():
    settings = ServingSettings(decision_rate_hz=15.0, concentration_power=0.0, null_threshold=0.25)
    assert settings.to_json() == {"decision_rate_hz": 15.0, "concentration_power": 0.0, "null_threshold": 0.25}
    assert ServingSettings.from_json(settings.to_json()) == settings
    assert ServingSettings.from_json(None) == ServingSettings.from_json({}) == ServingSettings()


def test_end_actions_round_trip_through_json_as_a_tuple_and_reach_the_engine():
    settings = ServingSettings(end_actions=("Bow",))
    stored = settings.to_json()
    assert stored == {"end_actions": ("Bow",)}
    assert ServingSettings.from_json({"end_actions": ["Bow"]}) == settings  # JSON gives a list
    assert settings.engine_options() == {"end_actions": ("Bow",)}
    assert ServingSettings(end_actions=()).over(settings).end_actions == ()  # `--end-actions` alone: none
    assert settings.describe() == "action events at the segments' ends of Bow"


def test_the_engine_gets_every_set_option_but_the_null_threshold_which_the_model_takes():
    settings = ServingSettings(enter=1, code_iter=30, neighbor_veto=False, null_threshold=0.25)
    assert settings.engine_options() == {"enter": 1, "code_iter": 30, "neighbor_veto": False}

    from engine_support import small_bundle

    bundle = small_bundle(null_threshold=0.05)
    assert settings.apply(bundle).null_threshold == 0.25
    assert ServingSettings(enter=1).apply(bundle) is bundle
    assert ServingSettings(null_threshold=0.0).apply(bundle).null_threshold is None


@pytest.mark.parametrize("field, value", [("decision_rate_hz", 0.0), ("decision_rate_hz", math.inf),
                                          ("enter", 0), ("exit", True), ("code_iter", 8.0), ("code_iter", 10001),
                                          ("null_threshold", 1.5),
                                          ("neighbor_veto", "yes"), ("concentration_power", -1.0),
                                          ("null_threshold", math.nan), ("end_actions", "Bow"),
                                          ("end_actions", ("Bow", "")), ("window_length_power", -1.0),
                                          ("window_length_power", math.nan)])
def test_out_of_range_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=f"serving setting {field} is"):
        ServingSettings(**{field: value})


def test_describe_names_what_is_set():
    assert ServingSettings().describe() == "none"
    assert ServingSettings(decision_rate_hz=30.0, enter=1, neighbor_veto=True).describe() == \
        "30 decisions/s, enter 1, neighbour veto on"


def test_a_model_is_served_with_its_own_settings_under_the_ones_given():
    import dataclasses

    from engine_support import generated_stream, small_bundle
    from tabow.engine.recognizer import Engine
    from tabow.models.serving import served
    from tabow.streamer.protocol import FrameMessage

    bundle = dataclasses.replace(small_bundle(null_threshold=0.05),
                                 serving=ServingSettings(decision_rate_hz=30.0, null_threshold=0.25))
    model, options = served(bundle)
    assert model.null_threshold == 0.25 and options == {"decision_rate_hz": 30.0}
    assert served(bundle, ServingSettings(decision_rate_hz=5.0, enter=1))[1] == {"decision_rate_hz": 5.0, "enter": 1}
    # An engine built from them decides as the bundle says; one given the bundle alone takes the defaults.
    clip = generated_stream()
    messages = [FrameMessage("cam", k, k / clip.fps, clip.layout, p, clip.fps) for k, p in enumerate(clip.positions)]
    counts = [sum(engine.process(m, now=0.0) is not None for m in messages[:120])
              for engine in (Engine(model, **options), Engine(bundle))]
    assert counts[0] > 2 * counts[1]
