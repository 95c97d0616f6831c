"""MSRC-12's protocol (tabow.tools.msrc12_eval): its training instances, the candidates a fold's development
persons choose among, and the fold bundles that decide with the choice."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tabow.engine.recognizer import StreamRecognizer
from tabow.streamer.generated import MotionGenerator
from tabow.tools import msrc12_eval, stream_commands, stream_eval
from tabow.tools.msrc12_config import Msrc12Config
from tabow.tools.training import train_bundle


def test_msrc12_feature_candidates_reach_the_trained_bundles():
    config = Msrc12Config(body_components=(0, 8, 0), velocity_spans=(0.0, 0.2))
    candidates = config.feature_candidates()
    # Every combination once, in the order that breaks ties (the simpler first).
    assert [(f.body_components, f.velocity_span_s) for f in candidates] == [(0, 0.0), (0, 0.2), (8, 0.0), (8, 0.2)]
    train = config.train_config((1.0,), features=candidates[-1])
    assert (train.body_components, train.velocity_span_s) == (8, 0.2)
    assert (config.train_config((1.0,)).body_components, config.train_config((1.0,)).velocity_span_s) == (0, 0.0)


def test_msrc12_atom_candidates_reach_the_trained_bundles():
    config = Msrc12Config(
        n_words=16, window_lengths_s=(1.0,), max_per_class=(30,), body_components=(0,), velocity_spans=(0.0,),
        taus=(0.01,), dnpdl_atoms=(None, 3), train={"dnpdl": {"max_iter": 2, "code_iter": 50}})
    train = config.train_config((1.0,), tau=0.01, n_atoms=3)
    assert train.dnpdl == {"max_iter": 2, "code_iter": 50, "tau": 0.01, "n_atoms": 3}
    assert "n_atoms" not in config.train_config((1.0,), tau=0.01).dnpdl
    fit = _gesture_streams([1, 2])
    (default, first, none), (small, second, _) = list(msrc12_eval.candidate_bundles(fit, config))
    assert none == []  # one frame-feature variant: no ensemble candidate
    assert (default.n_atoms, small.n_atoms) == (None, 3)
    atoms = [np.bincount(b.classifier.atom_classes) for b in (first, second)]
    assert set(atoms[1]) == {3} and atoms[0].min() > 3


def test_msrc12_default_candidates_are_the_measured_ones():
    # The README's MSRC-12 figures come from these defaults: both frame features with a 0.2 s span,
    # chosen per fold, with the cap and FISTA budget every fold chose before.
    config = Msrc12Config()
    assert [(f.body_components, f.velocity_span_s) for f in config.feature_candidates()] == [(0, 0.2), (8, 0.2)]
    assert (config.max_per_class, config.code_iters) == ((300,), (30,))
    assert config.dnpdl_atoms == (None, 40) and config.feature_ensembles == (False, True)
    assert config.still_quantile == 0.05


def _gesture_streams(persons, repeats=3):
    """MSRC-12-like streams of generated motion: one action repeated per stream, an action point near each
    performance's end."""
    from engine_support import ACTIONS, FPS

    from tabow.streamer.msrc12 import ActionPoint, MSRC12Stream
    from tabow.tools import stream_metrics

    streams = []
    for person in persons:
        for g, action in enumerate(ACTIONS):
            clip = MotionGenerator("kinect-v1", fps=FPS, seed=100 * person + g).stream([action] * repeats,
                                                                                         idle_s=(0.8, 1.2))
            clip = dataclasses.replace(clip, label=action, subject=f"p{person}", source=f"g{g}_p{person}")
            times = np.arange(clip.n_frames) / clip.fps
            points = [ActionPoint(float(times[e - 1]) - 0.2, g + 1, action)
                      for name, _, e in stream_metrics.segments(clip.frame_labels) if name]
            streams.append(MSRC12Stream(clip, times, points, g + 1, person, "1_1"))
    return streams


def test_msrc12_chooses_tau_on_development_persons_and_the_fold_bundle_decides_with_it(tmp_path):
    from tabow.engine.live_model import LiveModel

    streams = _gesture_streams([1, 2, 3])
    # τ = 1 codes every window as zero (no class stands out: rejection score 0, nothing detected); it is the
    # first candidate, so choosing 0.01 is the development persons' F1, not the tie-break.
    config = Msrc12Config(
        n_words=16, window_lengths_s=(1.0,), max_per_class=(30,), body_components=(0,), velocity_spans=(0.0,),
        code_iters=(8,), taus=(1.0, 0.01), null_thresholds=(0.05,), tau_null_thresholds={0.01: (0.0, 0.05, 0.1)},
        concentration_powers=(1.0,), dnpdl_atoms=(None,), workers=1, train={"dnpdl": {"max_iter": 3, "code_iter": 50}})
    assert config.thresholds_at(1.0) == (0.05,) and config.thresholds_at(0.01) == (0.0, 0.05, 0.1)
    bundle, code_iter, chosen, members = msrc12_eval.msrc12_fold_bundle(streams, config)
    assert members == [] and not chosen.ensemble
    assert chosen.tau == 0.01 and chosen.null_threshold in (0.0, 0.05, 0.1) and code_iter == 8
    assert bundle.classifier.tau == 0.01 and bundle.null_threshold == chosen.null_threshold
    assert bundle.metadata["config"]["dnpdl"]["tau"] == 0.01
    # A bundle trained at the first candidate differs only in τ: the fold's bundle decides with the chosen one.
    first = train_bundle(msrc12_eval.msrc12_training_clips(streams, config, 30),
                         config.train_config((1.0,), calibrate_null=False, features=chosen.features, tau=1.0,
                                             n_atoms=chosen.n_atoms))
    np.testing.assert_allclose(first.classifier.dictionary, bundle.classifier.dictionary, atol=1e-12)
    runs = msrc12_eval.msrc12_replay(bundle, streams[-3:], config, code_iter)
    assert {r.tau for r in runs} == {0.01}
    assert msrc12_eval.point_row(runs, config.tolerance_s)["f1"] > 0
    options = {**config.engine_options(), "code_iter": code_iter}
    clip = streams[-1].clip
    decided = [(d.seq, d.raw_label, d.confidence) for d in stream_eval.replay(bundle, clip, "p3-0", **options)]
    assert [c for _, _, c in decided] != [d.confidence for d in stream_eval.replay(first, clip, "p3-0", **options)]
    # The live engine's model file carries τ: a server loading it decides as the fold did.
    live = LiveModel.load(bundle.save(tmp_path / "fold.npz"))
    assert live.classifier.tau == 0.01
    assert [(d.seq, d.raw_label, d.confidence) for d in stream_eval.replay(live, clip, "p3-0", **options)] == decided



def test_folds_choose_on_four_of_the_next_folds_test_persons_spread_over_them():
    folds = msrc12_eval.person_folds(range(1, 31), 5)
    rotated = [msrc12_eval.rotated_dev_persons(folds, k) for k in range(5)]
    assert rotated == [(2, 12, 17, 27), (3, 13, 18, 28), (4, 14, 19, 29), (5, 15, 20, 30), (1, 11, 16, 26)]
    # Never a test person of the fold itself, and no person chooses for two folds.
    assert all(not set(r) & set(f) for r, f in zip(rotated, folds))
    assert len({p for r in rotated for p in r}) == 20
    assert msrc12_eval.rotated_dev_persons(msrc12_eval.person_folds(range(1, 5), 2), 1) == (1,)


def test_fold_config_rotates_development_persons_when_told():
    folds = msrc12_eval.person_folds(range(1, 31), 5)
    assert msrc12_eval.fold_config(Msrc12Config(dev_rotation=True), folds, 4).dev_persons == (1, 11, 16, 26)
    for kept in (Msrc12Config(), Msrc12Config(dev_rotation=True, dev_persons=(7,))):
        assert msrc12_eval.fold_config(kept, folds, 4) is kept
    streams = _gesture_streams([1, 2, 3, 4, 5, 6], repeats=1)
    fit, dev, persons = msrc12_eval.development_split(streams, Msrc12Config(dev_persons=(2, 9)))
    assert persons == {2} and {s.person for s in dev} == {2} and {s.person for s in fit} == {1, 3, 4, 5, 6}
    # Without persons given: the last fifth, the protocol's split.
    assert msrc12_eval.development_split(streams, Msrc12Config())[2] == {6}
    from tabow.tools.cli import build_parser

    parse = build_parser().parse_args
    assert not stream_commands.config_from_args(parse(["eval", "msrc12"])).dev_rotation
    assert stream_commands.config_from_args(parse(["eval", "msrc12", "--dev-rotation"])).dev_rotation
    margin = Msrc12Config().end_action_margin
    assert stream_commands.config_from_args(parse(["eval", "msrc12"])).end_action_margin == margin
    for given, value in (("0.02", 0.02), ("none", None)):
        config = stream_commands.config_from_args(parse(["eval", "msrc12", "--end-action-margin", given]))
        assert config.end_action_margin == value
    with pytest.raises(SystemExit):
        parse(["eval", "msrc12", "--end-action-margin", "-0.1"])


def test_action_delays_bring_each_gestures_median_detection_to_the_target():
    from types import SimpleNamespace

    from tabow.streamer.msrc12 import ActionPoint

    def stream(label, points):
        return SimpleNamespace(clip=SimpleNamespace(label=label),
                               action_points=[ActionPoint(t, 1, label) for t in points])

    streams = [stream("Bow", [5.0, 10.0, 15.0]), stream("Bow", [4.0, 8.0]), stream("Kick", [3.0, 6.0])]
    found = [
        # Bow 0.6, 0.2 and 0.4 s early, a wrong gesture, and a bow 2.5 s from any action point (ignored).
        (np.array([4.4, 9.8, 14.6, 12.0, 17.5]), np.array(["Bow", "Bow", "Bow", "Kick", "Bow"])),
        (np.array([3.5, 7.7]), np.array(["Bow", "Bow"])),
        # Kick late: no delay.
        (np.array([3.5, 6.3]), np.array(["Kick", "Kick"])),
    ]
    # Bow's offsets -0.6, -0.2, -0.4, -0.5, -0.3: median -0.4.
    assert msrc12_eval.action_delays_for(streams, found, 0.2, min_count=2) == {"Bow": 0.6}
    assert msrc12_eval.action_delays_for(streams, found, -0.4, min_count=2) == {}
    assert msrc12_eval.action_delays_for(streams, found, 0.2, min_count=6) == {}
    assert msrc12_eval.action_delays_for(streams, found, 0.4, min_count=2) == {"Bow": 0.8}  # Kick's median is 0.4


def test_msrc12_fold_reports_actions_later_by_the_delays_its_development_persons_give(monkeypatch):
    # One development person with three performances per gesture: too few for the protocol's guard.
    monkeypatch.setattr(msrc12_eval, "ACTION_DELAY_MIN_DETECTIONS", 1)
    streams = _gesture_streams([1, 2, 3])
    config = Msrc12Config(
        n_words=16, window_lengths_s=(1.0,), max_per_class=(30,), body_components=(0,), velocity_spans=(0.0,),
        code_iters=(8,), taus=(0.01,), null_thresholds=(0.0, 0.05), tau_null_thresholds={},
        concentration_powers=(1.0,), dnpdl_atoms=(None,), workers=1, action_delay_target_s=3.0,
        train={"dnpdl": {"max_iter": 3, "code_iter": 50}})
    bundle, code_iter, chosen, members = msrc12_eval.msrc12_fold_bundle(streams, config)
    # A target of 3 s lies after every detection within 2 s of an action point: every detected gesture is delayed.
    delays = dict(chosen.action_delays)
    assert delays and all(1.0 <= d <= 5.0 for d in delays.values())
    options = msrc12_eval.fold_options(chosen)
    assert options["action_delays"] == delays
    test = streams[-4:]
    later = msrc12_eval.msrc12_replay(bundle, test, config, code_iter, **options)
    plain = msrc12_eval.msrc12_replay(bundle, test, config, code_iter, **{**options, "action_delays": {}})
    for s, a, b in zip(test, later, plain):
        assert a.det_labels.tolist() == b.det_labels.tolist()
        wait = np.array([delays.get(label, 0.0) for label in b.det_labels])
        # The first decision that late, or the stream's end when it comes first.
        assert np.all(a.det_times >= np.minimum(b.det_times + wait - 1e-9, s.times[-1]))
        assert np.all(a.det_times <= b.det_times + wait + 0.1 + 1e-9)


def test_msrc12_fold_takes_a_gestures_actions_at_its_segments_ends_when_its_development_f1_says_so():
    streams = _gesture_streams([1, 2, 3])
    config = Msrc12Config(
        n_words=16, window_lengths_s=(1.0,), max_per_class=(30,), body_components=(0,), velocity_spans=(0.0,),
        code_iters=(8,), taus=(0.01,), null_thresholds=(0.0, 0.05), tau_null_thresholds={},
        concentration_powers=(1.0,), dnpdl_atoms=(None,), neighbor_vetoes=(False,), feature_ensembles=(False,),
        workers=1, train={"dnpdl": {"max_iter": 3, "code_iter": 50}})
    gestures = sorted({s.clip.label for s in streams})

    def chosen_at(margin):
        return msrc12_eval.msrc12_fold_bundle(streams, dataclasses.replace(config, end_action_margin=margin))[2]

    # F1 lies in [0, 1]: every gesture's at the ends beats its at the peaks less 1.5, and none beats it plus 1.
    everything = chosen_at(-1.5)
    assert list(everything.end_actions) == gestures
    assert msrc12_eval.fold_options(everything)["end_actions"] == everything.end_actions
    assert chosen_at(1.0).end_actions == () and chosen_at(None).end_actions == ()


def test_msrc12_stillness_is_calibrated_on_gestures_and_kept_only_when_chosen():
    from engine_support import small_bundle
    from tabow.engine.stillness import window_spreads

    streams = _gesture_streams([1, 2, 3])
    config = Msrc12Config(
        n_words=16, window_lengths_s=(1.0,), max_per_class=(30,), body_components=(0,), velocity_spans=(0.0,),
        code_iters=(8,), taus=(0.01,), tau_null_thresholds={0.01: (0.0, 0.1)}, dnpdl_atoms=(None,),
        neighbor_vetoes=(False,), feature_ensembles=(False,), workers=1, still_quantile=0.3,
        train={"dnpdl": {"max_iter": 3, "code_iter": 50}})
    clips = msrc12_eval.msrc12_training_clips(streams, config, 30)
    assert {c.label for c in clips} > {msrc12_eval.BACKGROUND}
    model = dataclasses.replace(small_bundle(), null_classes=(msrc12_eval.BACKGROUND,))
    spreads = [window_spreads(model.featurizer.normalised_joints(c.positions), round(c.fps)) for c in clips]
    gestures = np.concatenate([x for x, c in zip(spreads, clips) if c.label != msrc12_eval.BACKGROUND])
    assert msrc12_eval.gesture_still_threshold(model, clips, 0.3) == pytest.approx(np.quantile(gestures, 0.3))
    # What is a gesture is the bundle's: with no null classes the background spans count too.
    everything = dataclasses.replace(model, null_classes=())
    assert msrc12_eval.gesture_still_threshold(everything, clips, 0.3) == pytest.approx(
        np.quantile(np.concatenate(spreads), 0.3))
    assert msrc12_eval.gesture_still_threshold(model, clips, None) is None
    bundle, _, chosen, _ = msrc12_eval.msrc12_fold_bundle(streams, config)
    kept = msrc12_eval.gesture_still_threshold(bundle, msrc12_eval.msrc12_training_clips(streams, config, 30), 0.3)
    assert bundle.still_threshold == (kept if chosen.still else None)
    bundle, _, chosen, _ = msrc12_eval.msrc12_fold_bundle(streams, dataclasses.replace(config, still_quantile=None))
    assert not chosen.still and bundle.still_threshold is None


def test_msrc12_ensemble_candidate_decides_with_a_bundle_per_feature_variant():
    streams = _gesture_streams([1, 2, 3])
    config = Msrc12Config(
        n_words=16, window_lengths_s=(1.0,), max_per_class=(30,), body_components=(0, 4), velocity_spans=(0.2,),
        code_iters=(8,), taus=(0.01,), null_thresholds=(0.05,), tau_null_thresholds={}, dnpdl_atoms=(None,),
        neighbor_vetoes=(False,), feature_ensembles=(True,), workers=1,
        train={"dnpdl": {"max_iter": 3, "code_iter": 50}})
    bundle, code_iter, chosen, members = msrc12_eval.msrc12_fold_bundle(streams, config)
    assert chosen.ensemble and chosen.features.body_components == 0
    assert "/ensemble" in msrc12_eval.describe_settings(chosen)
    assert bundle.featurizer.body_components == 0 and bundle.null_threshold == chosen.null_threshold
    assert [m.featurizer.body_components for m in members] == [4]
    clip = streams[-1].clip
    options = {**config.engine_options(), "code_iter": code_iter}
    alone = stream_eval.replay(bundle, clip, "p3-0", **options)
    together = stream_eval.replay(bundle, clip, "p3-0", members=members, **options)
    assert [d.seq for d in together] == [d.seq for d in alone]
    assert [d.confidence for d in together] != [d.confidence for d in alone]
    runs = msrc12_eval.msrc12_replay(bundle, streams[-3:], config, code_iter, members=members)
    assert msrc12_eval.point_row(runs, config.tolerance_s)["f1"] > 0


def test_msrc12_ensemble_members_at_further_window_lengths_code_windows_of_their_own():
    streams = _gesture_streams([1, 2, 3])
    config = Msrc12Config(
        n_words=16, window_lengths_s=(1.0,), max_per_class=(30,), body_components=(0, 4), velocity_spans=(0.2,),
        code_iters=(8,), taus=(0.01,), null_thresholds=(0.05,), tau_null_thresholds={}, dnpdl_atoms=(None,),
        neighbor_vetoes=(False,), feature_ensembles=(True,), member_window_lengths_s=(1.25,), workers=1,
        train={"dnpdl": {"max_iter": 3, "code_iter": 50}})
    bundle, code_iter, chosen, members = msrc12_eval.msrc12_fold_bundle(streams, config)
    assert chosen.ensemble and bundle.window_lengths_s == (1.0,)
    assert [(m.featurizer.body_components, m.window_lengths_s) for m in members] == [
        (4, (1.0,)), (0, (1.25,)), (4, (1.25,))]
    (settings, first, candidates), = msrc12_eval.candidate_bundles(streams, config)
    assert settings.ensemble and [m.window_lengths_s for m in candidates] == [(1.0,), (1.25,), (1.25,)]
    engine = StreamRecognizer(bundle, members=members, code_iter=code_iter)
    assert [m.window_lengths_s for m in engine._members] == [(1.0,), (1.25,), (1.25,)]


def test_msrc12_shifted_and_resampled_instances_copy_the_capped_ones():
    streams = _gesture_streams([1])
    plain = Msrc12Config()
    base = msrc12_eval.msrc12_training_clips(streams, plain, 2)
    augmented = msrc12_eval.msrc12_training_clips(
        streams, dataclasses.replace(plain, instance_shifts_s=(-0.2, 0.2), speed_factors=(0.8, 1.25)), 2)
    # Each kept instance gives two shifted ones; each of those three (and each background span) two resampled.
    labels = [c.label for c in base]
    n_background = labels.count(msrc12_eval.BACKGROUND)
    assert len(augmented) == 3 * (3 * (len(base) - n_background) + n_background)
    assert augmented[0].source == base[0].source
    assert augmented[3].source.endswith("-0.2s") and augmented[6].source.endswith("+0.2s")
    # The cap draws among the unshifted instances: the same ones are kept, in the same order.
    sources = {c.source for c in base}
    assert [c.source for c in augmented if c.source in sources] == [c.source for c in base]
    shifted = augmented[3]
    assert abs(shifted.n_frames - base[0].n_frames) <= 1
    fps = base[0].fps
    start = int(base[0].source.split("[")[1].split(":")[0])
    assert int(shifted.source.split("[")[1].split(":")[0]) - start == pytest.approx(-0.2 * fps, abs=1)
    slow = augmented[1]
    assert slow.n_frames == pytest.approx(base[0].n_frames / 0.8, abs=1)


def test_msrc12_default_taus_have_thresholds_in_their_scores_range():
    # At τ = 0.01 the development rejection scores are about 4 times those at 0.001 (medians 0.12-0.22
    # against 0.03-0.07), so each τ has its own candidates; the current τ comes first and wins ties.
    config = Msrc12Config()
    assert config.taus == (0.001, 0.01)
    assert config.thresholds_at(0.001) == config.null_thresholds and max(config.thresholds_at(0.001)) == 0.1
    assert (min(config.thresholds_at(0.01)), max(config.thresholds_at(0.01))) == (0.1, 0.5)
    # The neighbour veto is a candidate; off first, so it wins ties.
    assert config.neighbor_vetoes == (False, True)
    # So is the margin alone as the confidence, with thresholds of its own; the rejection score wins ties.
    assert config.concentration_powers == (1.0, 0.0)
    assert (min(config.thresholds_at(0.001, 0.0)), max(config.thresholds_at(0.01, 0.0))) == (0.15, 0.6)


def test_msrc12_concentration_power_flags_set_the_candidates_and_given_thresholds_serve_every_power():
    from tabow.tools.cli import build_parser

    parse = build_parser().parse_args
    config = stream_commands.config_from_args(parse(["eval", "msrc12", "--concentration-powers", "1", "0.5"]))
    assert config.concentration_powers == (1.0, 0.5)
    assert config.thresholds_at(0.01, 0.0) != config.thresholds_at(0.01)
    given = stream_commands.config_from_args(parse(["eval", "msrc12", "--null-thresholds", "0.1", "0.3"]))
    assert given.thresholds_at(0.001) == given.thresholds_at(0.01, 0.0) == (0.1, 0.3)


def test_msrc12_dnpdl_atoms_flag_leaves_one_candidate():
    from tabow.tools.cli import build_parser

    args = build_parser().parse_args(["eval", "msrc12", "--dnpdl-atoms", "30"])
    assert stream_commands.config_from_args(args).dnpdl_atoms == (30,)
    assert stream_commands.config_from_args(build_parser().parse_args(["eval", "msrc12"])).dnpdl_atoms == (None, 40)


def test_only_msrc12_configs_carry_the_msrc12_candidates():
    from tabow.tools.cli import build_parser

    flags = ["--taus", "0.01", "--tolerance", "0.5", "--folds", "3", "--words", "32", "--enter", "4"]
    msrc12 = stream_commands.config_from_args(build_parser().parse_args(["eval", "msrc12", *flags]))
    assert isinstance(msrc12, Msrc12Config)
    assert (msrc12.taus, msrc12.tolerance_s, msrc12.folds, msrc12.n_words, msrc12.enter) == ((0.01,), 0.5, 3, 32, 4)
    for protocol in ("cmu-mocap6", "stream", "hdm05"):
        config = stream_commands.config_from_args(build_parser().parse_args(["eval", protocol, *flags]))
        # What a run writes as its JSON's config: the shared fields, which the flags set, and no MSRC-12 field.
        written = dataclasses.asdict(config)
        assert not isinstance(config, Msrc12Config) and "taus" not in written and "tolerance_s" not in written
        assert (written["n_words"], written["enter"]) == (32, 4)
