"""The streaming evaluations end to end: generated streams through the CLI, small real MSRC-12 and CMU runs,
and the recognition server driven over real ZeroMQ sockets by an HDM05 clip of a test actor."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import re
import time

import msgpack
import numpy as np
import pytest
import zmq

from tabow.engine.server import RecognitionServer
from tabow.models.bundle import ModelBundle
from tabow.streamer import datasets
from tabow.streamer.clip import Clip, load_clip, save_clip
from tabow.streamer.generated import MotionGenerator
from tabow.streamer.publishers import FramePublisher
from tabow.streamer.sources import ClipSource
from tabow.tools import cli, stream_commands, stream_eval
from tabow.tools.augmentation import resample_speed
from tabow.tools.training import TrainConfig, train_bundle

FAST_TRAIN = ["--words", "24", "--windows", "1.0", "2.0"]


def _load(path):
    payload = json.loads(path.read_text())
    assert set(payload) == {"dataset", "protocol", "config", "results"}
    (row,) = payload["results"]
    assert row["method"] == "ta-bow+dnp-dl"
    return payload, row


def _fraction(x):
    return x is not None and 0.0 <= x <= 1.0


def test_clip_replay_row_scores_decisions_after_the_first_second():
    from engine_support import ACTIONS, FPS, small_bundle

    bundle = small_bundle()
    generator = MotionGenerator("kinect-v1", fps=FPS, seed=21)
    clips = [generator.clip(a, duration_s=4.0, subject="s9") for a in ACTIONS]
    short = generator.clip(ACTIONS[0], duration_s=0.9, subject="s9")  # over before its first second is
    row = stream_eval.clip_replay_row(bundle, [*clips, short], stream_eval.StreamEvalConfig())
    assert (row["clips"], row["clips_too_short"]) == (len(clips), 1)
    assert set(row["per_class"]) == set(ACTIONS)
    assert 0.0 <= row["null_share"] <= 1.0 and 0.0 <= row["clips_at_90"] <= 1.0
    assert row["decision_accuracy"] > 1 / len(ACTIONS)  # better than chance on an unseen performer
    # Every decision after the first second counts, those starting or ending a segment too; the end sent as
    # the stream ends is none.
    options = stream_eval.StreamEvalConfig().engine_options()
    judged = [[d.label == clip.label for d in stream_eval.replay(bundle, clip, f"clip{k}", **options)
               if d.seq >= clip.fps and d.ended is None] for k, clip in enumerate(clips)]
    assert row["decision_accuracy"] == pytest.approx(np.mean([np.mean(j) for j in judged]))
    assert row["decision_accuracy_pooled"] == pytest.approx(np.mean(np.concatenate(judged)))
    assert row["decisions"] == sum(map(len, judged)) == sum(c["decisions"] for c in row["per_class"].values())


def test_a_replayed_decision_labels_the_frames_from_its_own_newest_one():
    from engine_support import FPS, small_bundle

    clip = MotionGenerator("kinect-v1", fps=FPS, seed=21).clip("squat", duration_s=3.0, subject="s9")
    decisions = stream_eval.replay(small_bundle(), clip)
    pred = stream_eval.frame_predictions(decisions, clip.n_frames)
    # A decision's window ends at the frame it was made on, and that frame already carries its label:
    # per-frame accuracy has no hop of lag of its own.
    made = [d for d in decisions if d.seq < clip.n_frames]  # the last one is the stream's end
    assert len(made) == len(decisions) - 1 and any(d.label for d in made)
    for d in made:
        assert d.window[1] == d.seq and pred[d.seq] == (d.label or "")
    assert (pred[:decisions[0].seq] == "").all()
    earlier = stream_eval.replay(small_bundle(), clip, min_fill=0.1)
    assert earlier[0].seq < decisions[0].seq


def test_frame_predictions_take_the_latest_decision():
    from tabow.engine.recognizer import Decision

    decisions = [Decision("s", 2, 0.0, "a", "a", 1.0), Decision("s", 5, 0.0, None, None, 0.0),
                 Decision("s", 6, 0.0, "b", "b", 1.0)]
    assert stream_eval.frame_predictions(decisions, 9).tolist() == ["", "", "a", "a", "a", "", "b", "b", "b"]
    assert stream_eval.frame_predictions([], 3).tolist() == ["", "", ""]


def test_stream_protocol_on_generated_motion_through_the_cli(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(stream_eval, "PROGRESS_EVERY_S", 0.0)
    generator = MotionGenerator("kinect-v1", fps=30.0, seed=5)
    actions = ("wave-right", "squat", "jumping-jack")
    (tmp_path / "train").mkdir()
    (tmp_path / "streams").mkdir()
    for k, clip in enumerate(c for c in generator.library(n_per_class=4, n_subjects=3) if c.label in actions):
        save_clip(tmp_path / "train" / f"{clip.label}-{k}.npz", clip)
    held_out = MotionGenerator("kinect-v1", fps=30.0, seed=99)
    for k in range(2):
        save_clip(tmp_path / "streams" / f"stream{k}.npz",
                  held_out.stream([actions[(k + i) % 3] for i in range(4)], idle_s=(0.5, 1.0)))
    out = tmp_path / "stream.json"
    assert cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "streams"),
                     "--json", str(out), "--plots", str(tmp_path / "plots"), *FAST_TRAIN]) == 0
    payload, row = _load(out)
    assert payload["dataset"] == "stream"
    # In the actions, chance over three is 1/3; over all frames the idle ones count too.
    assert row["action_frame_accuracy"] > 0.6 and _fraction(row["frame_accuracy"])
    assert _fraction(row["segment_f1"])
    assert set(row["per_class"]) == {*actions, stream_eval.NO_ACTION}
    assert math.isfinite(row["time_to_label_median_s"])
    assert any(figures["time_to_label_median_s"] is not None for figures in row["per_class"].values())
    assert len(list((tmp_path / "plots").glob("*.png"))) == 2
    out_err = capsys.readouterr()
    assert "| **all**" in out_err.out
    assert "replayed 1 of 2 streams" in out_err.err  # a long replay says how far it is
    # The model trained as tabow train trains it, the JSON saying so and not the protocol's own training fields.
    assert (row["trained"]["n_words"], row["trained"]["window_lengths_s"]) == (24, [1.0, 2.0])
    assert "n_words" not in payload["config"]
    # Serve's decision flags decide its replays: a threshold no decision reaches names no action anywhere.
    assert cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "streams"),
                     "--json", str(out), "--null-thresholds", "1", *FAST_TRAIN]) == 0
    silent = _load(out)[1]
    assert silent["action_frame_accuracy"] == 0.0 and silent["decided_with"]["null_threshold"] == 1.0
    # Saying "no action" throughout is right on exactly the idle frames.
    idle = np.concatenate([load_clip(p).frame_labels == "" for p in sorted((tmp_path / "streams").glob("*.npz"))])
    assert silent["frame_accuracy"] == pytest.approx(idle.mean()) and 0 < idle.mean() < 1
    assert silent["per_class"][stream_eval.NO_ACTION]["frame_accuracy"] == 1.0
    # A flag only another protocol reads is refused, not ignored.
    with pytest.raises(SystemExit, match="--taus is not read by this protocol, only by msrc12"):
        cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "streams"),
                  "--taus", "0.1"])


def test_stream_protocol_leaves_out_empty_recordings_and_refuses_what_the_model_cannot_take(tmp_path, caplog):
    generator = MotionGenerator("kinect-v1", fps=30.0, seed=5)
    for folder in ("train", "streams", "mixed", "hdm"):
        (tmp_path / folder).mkdir()
    library = [c for c in generator.library(n_per_class=2, n_subjects=2) if c.label in ("squat", "wave-right")]
    for k, clip in enumerate(library):
        save_clip(tmp_path / "train" / f"c{k}.npz", clip)
        save_clip(tmp_path / "mixed" / f"c{k}.npz", clip)
    stream = generator.stream(["squat", "wave-right"])
    save_clip(tmp_path / "streams" / "stream.npz", stream)
    save_clip(tmp_path / "streams" / "empty.npz", dataclasses.replace(stream, positions=stream.positions[:0],
                                                                       frame_labels=stream.frame_labels[:0],
                                                                       valid=None))
    assert cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "streams"),
                     *FAST_TRAIN]) == 0
    assert "1 recording(s) of fewer than two usable frames left out" in caplog.text and "empty.npz" in caplog.text
    # An unlabelled clip (a recording's, converted) beside labelled ones is named as left out; alone, the
    # refusal says why recordings have no labels.
    (tmp_path / "unlabelled").mkdir()
    save_clip(tmp_path / "unlabelled" / "session-cam0.npz", dataclasses.replace(stream, frame_labels=None, label=""))
    save_clip(tmp_path / "streams" / "session-cam0.npz", dataclasses.replace(stream, frame_labels=None, label=""))
    assert cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "streams"),
                     *FAST_TRAIN]) == 0
    assert "1 clip(s) without frame_labels left out" in caplog.text and "session-cam0.npz" in caplog.text
    with pytest.raises(SystemExit, match="tabow record's recordings and tabow convert clips of them have none"):
        cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "unlabelled")])
    (tmp_path / "blank").mkdir()
    save_clip(tmp_path / "blank" / "idle.npz", dataclasses.replace(stream, frame_labels=np.full(stream.n_frames, "")))
    with pytest.raises(SystemExit, match="--train .*nowhere is not a folder"):
        cli.main(["eval", "stream", "--train", str(tmp_path / "nowhere"), "--streams", str(tmp_path / "streams")])
    with pytest.raises(SystemExit, match="labels no frame with an action"):
        cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "blank")])
    hdm = MotionGenerator("hdm05", fps=30.0, seed=5)
    save_clip(tmp_path / "mixed" / "hdm.npz", hdm.library(n_per_class=1, n_subjects=1)[0])
    with pytest.raises(SystemExit, match="the clips are in several layouts"):
        cli.main(["eval", "stream", "--train", str(tmp_path / "mixed"), "--streams", str(tmp_path / "streams")])
    save_clip(tmp_path / "hdm" / "stream.npz", hdm.stream(["squat", "wave-right"]))
    with pytest.raises(SystemExit, match="takes kinect-v1 skeletons, to which the data's hdm05 do not map"):
        cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "hdm"),
                  *FAST_TRAIN])



def test_stream_protocol_trains_on_recordings_their_segments_and_boundary_windows(tmp_path, capsys):
    actions = ("wave-right", "squat", "jumping-jack")
    (tmp_path / "train").mkdir()
    (tmp_path / "streams").mkdir()
    generator = MotionGenerator("kinect-v1", fps=30.0, seed=6)
    for k in range(3):
        save_clip(tmp_path / "train" / f"take{k}.npz",
                  generator.stream([actions[(k + i) % 3] for i in range(6)], idle_s=(0.0, 0.0)))
    held_out = MotionGenerator("kinect-v1", fps=30.0, seed=98)
    save_clip(tmp_path / "streams" / "stream.npz", held_out.stream(list(actions), idle_s=(0.0, 0.0)))
    out = tmp_path / "stream.json"
    assert cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "streams"),
                     "--json", str(out), *FAST_TRAIN]) == 0
    _, row = _load(out)
    assert row["frame_accuracy"] > 0.5
    trained = re.search(r"training on (\d+) clips and (\d+) boundary windows", capsys.readouterr().err)
    assert int(trained[1]) == 3 * 6 and int(trained[2]) > 0
    # The boundary windows tabow train clips cuts from the same folder (every 1/30 s), not one every decision.
    from tabow.streamer.datasets import load_clip_folder
    from tabow.tools.cmu_eval import recording_training_set

    _, extra = recording_training_set(load_clip_folder(tmp_path / "train"), tuple(row["trained"]["window_lengths_s"]))
    assert int(trained[2]) == len(extra)


def test_stream_protocol_refuses_scoring_the_recordings_it_trains_on_and_warns_of_shared_subjects(tmp_path, caplog):
    actions = ("wave-right", "squat", "jumping-jack")
    for folder in ("train", "copy", "other"):
        (tmp_path / folder).mkdir()
    generator = MotionGenerator("kinect-v1", fps=30.0, seed=6)
    for k in range(2):
        take = dataclasses.replace(generator.stream([actions[(k + i) % 3] for i in range(6)], idle_s=(0.0, 0.0)),
                                   subject="s1")
        save_clip(tmp_path / "train" / f"take{k}.npz", take)
    # The same folder, and a copy of one of its takes elsewhere, are the training recordings: refused.
    save_clip(tmp_path / "copy" / "copied.npz", load_clip(tmp_path / "train" / "take1.npz"))
    for streams in ("train", "copy"):
        with pytest.raises(SystemExit, match=rf"--train .*train holds {2 if streams == 'train' else 1} of the "
                                             r"--streams .* recordings \(.*\.npz\): .*not be held out; give other "
                                             "recordings, or --allow-shared-recordings"):
            cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / streams),
                      *FAST_TRAIN])
    out = tmp_path / "stream.json"
    assert cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "copy"),
                     "--allow-shared-recordings", "--json", str(out), *FAST_TRAIN]) == 0
    payload, row = _load(out)
    assert payload["protocol"] == "streams-seen-in-training"
    assert row["tested_on_training_recordings"] == [str(tmp_path / "copy" / "copied.npz")]
    assert row["tested_on_training_subjects"] == ["s1"]
    assert "its figures are not held out" in caplog.text
    # Other recordings of a training subject: measured, warned of and recorded.
    caplog.clear()
    held_out = MotionGenerator("kinect-v1", fps=30.0, seed=98).stream(list(actions), idle_s=(0.0, 0.0))
    save_clip(tmp_path / "other" / "stream.npz", dataclasses.replace(held_out, subject="s1"))
    assert cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "other"),
                     "--json", str(out), *FAST_TRAIN]) == 0
    payload, row = _load(out)
    assert payload["protocol"] == "held-out-streams"
    assert (row["tested_on_training_recordings"], row["tested_on_training_subjects"]) == ([], ["s1"])
    assert "holds subjects s1, which --streams" in caplog.text
    save_clip(tmp_path / "other" / "stream.npz", dataclasses.replace(held_out, subject="s2"))
    caplog.clear()
    assert cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "other"),
                     "--json", str(out), *FAST_TRAIN]) == 0
    assert (_load(out)[1]["tested_on_training_subjects"], caplog.text.count("not held out")) == ([], 0)


def test_stream_protocol_refuses_training_clips_of_none_of_the_streams_actions_before_training(tmp_path):
    generator = MotionGenerator("kinect-v1", fps=30.0, seed=5)
    (tmp_path / "train").mkdir()
    (tmp_path / "streams").mkdir()
    library = generator.library(n_per_class=2, n_subjects=1)
    for k, clip in enumerate(c for c in library if c.label in ("punch", "squat")):
        save_clip(tmp_path / "train" / f"{clip.label}-{k}.npz", clip)
    save_clip(tmp_path / "streams" / "stream.npz", generator.stream(["wave-right", "jumping-jack"]))
    with pytest.raises(SystemExit, match=r"trained on .*train names none of the data's classes \(the model's: punch, "
                                         r"squat; the data's: jumping-jack, wave-right\)"):
        cli.main(["eval", "stream", "--train", str(tmp_path / "train"), "--streams", str(tmp_path / "streams"),
                  *FAST_TRAIN])


def test_small_real_msrc12_run(msrc12_dir, tmp_path):
    out = tmp_path / "msrc12.json"
    assert cli.main(["eval", "msrc12", "--data", str(msrc12_dir), "--persons", "1", "2", "3",
                     "--gestures", "2", "8", "12", "--folds", "3", "--dev-streams", "1",
                     "--null-thresholds", "0.1", "0.3", "--code-iters", "4", "8",
                     "--max-streams", "3", "--max-per-class", "20", "--body-components", "0", "3",
                     "--workers", "1", "--json", str(out), "--plots", str(tmp_path / "plots"), *FAST_TRAIN[:2],
                     "--windows", "1.0"]) == 0
    payload, row = _load(out)
    assert payload["config"]["tolerance_s"] == row["tolerance_s"] == 1.0
    assert row["streams"] == 3 and row["n_action_points"] > 0
    assert len(list((tmp_path / "plots").glob("msrc12-*-timeline.png"))) == 3
    for key in ("f1", "precision", "recall"):
        assert _fraction(row[key]), key
    assert row["recall"] > 0
    assert math.isfinite(row["latency_median_s"]) and math.isfinite(row["latency_p90_s"])
    assert abs(row["latency_median_s"]) <= row["tolerance_s"]
    assert all(_fraction(c["f1"]) for c in row["per_class"].values())
    # Each fold chose its threshold among the candidates on its own training persons.
    assert set(row["null_thresholds"]) <= set(payload["config"]["null_thresholds"])
    assert row["code_iters"] and set(row["code_iters"]) <= {4, 8} == set(payload["config"]["code_iters"])
    # ... and its frame features among the candidates, recorded per fold.
    assert payload["config"]["body_components"] == [0, 3] and payload["config"]["velocity_spans"] == [0.2]
    assert [fold["test_persons"] for fold in row["folds"]] == [[1], [2], [3]]
    for fold in row["folds"]:
        assert fold["chosen"]["features"]["body_components"] in (0, 3)
        # No --velocity-span given: the default span, the same for every candidate.
        assert fold["chosen"]["features"]["velocity_span_s"] == 0.2
        assert fold["chosen"]["null_threshold"] in row["null_thresholds"]
        # ... on the last of its two training persons, as the fold's JSON row records.
        assert fold["chosen"]["dev_persons"] == [max(set([1, 2, 3]) - set(fold["test_persons"]))]
        assert _fraction(fold["chosen"]["dev_f1"])


def test_cmu_on_cut_down_takes(cmu_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("TABOW_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "cmu.json"
    assert cli.main(["eval", "cmu-mocap6", "--data", str(cmu_dir), "--fps", "15", "--max-frames", "240",
                     "--workers", "1", "--json", str(out), *FAST_TRAIN]) == 0
    _, row = _load(out)
    assert row["frames"] == 5 * 240
    assert row["decision_rate_hz"] == 30.0  # the protocol's own rate, not the engine's 10 Hz
    assert _fraction(row["frame_accuracy"]) and _fraction(row["segment_f1"])
    assert len(row["streams"]) == 5
    # Each take's settings were chosen on its inner folds among the candidates the row records.
    assert [fold["stream"] for fold in row["folds"]] == [s["stream"] for s in row["streams"]]
    for fold in row["folds"]:
        assert fold["train"] == {"n_words": 24, "window_lengths_s": [1.0, 2.0],
                                 "features": {"body_components": 8, "velocity_span_s": 0.2,
                                              "heading_components": 0, "acceleration": False}}
        assert fold["enter"] in row["protocol"]["enter_grid"] and fold["exit"] in row["protocol"]["exit_grid"]
        assert fold["null_threshold"] in ["calibrated", *row["protocol"]["null_thresholds"]]
        assert fold["min_fill"] in row["protocol"]["min_fills"]
        assert _fraction(fold["validation_accuracy"])


def _hdm05_four_classes(hdm05_dir):
    """bd, bk, dg clips of four classes at 30 fps, the mm/tr clips of those classes, and a small training
    config served as HDM05's models are."""
    from tabow.tools.protocols import HDM05_SERVING

    classes = ["jogLeftCircle4StepsRstart", "squat1Reps", "rotateArmsBothBackward1Reps", "hopBothLegs1hops"]
    clips = [stream_eval.downsample(c, 30.0) for c in datasets.load_hdm05(hdm05_dir, classes=classes, cache=True)]
    train = [c for c in clips if c.subject in ("bd", "bk", "dg")]
    test = [c for c in clips if c.subject in ("mm", "tr")]
    config = TrainConfig(n_words=64, window_lengths_s=(1.0, 2.0), dnpdl={"max_iter": 8, "code_iter": 100},
                         serving=HDM05_SERVING)
    return train, test, config


@pytest.fixture
def hdm05_cross_actor(hdm05_dir, tmp_path_factory, monkeypatch):
    """A bundle trained on bd, bk, dg clips of four classes, and the mm/tr clips of those classes."""
    monkeypatch.setenv("TABOW_CACHE", str(tmp_path_factory.mktemp("cache")))
    train, test, config = _hdm05_four_classes(hdm05_dir)
    # Cross-actor, the threshold calibrated on the training actors rejects about three decisions in four
    # (measured on all 35 mm/tr clips of these classes); this test is about the labels that reach the wire.
    return dataclasses.replace(train_bundle(train, config), null_threshold=None), test


@pytest.fixture
def hdm05_replay_pair(hdm05_dir, tmp_path_factory, monkeypatch):
    """The model and the engine options (its member among them) the HDM05 replay protocol trains and serves,
    trained on the four classes' clips, and the test clips."""
    from tabow.tools.stream_commands import hdm05_replay_models

    monkeypatch.setenv("TABOW_CACHE", str(tmp_path_factory.mktemp("cache")))
    train, test, config = _hdm05_four_classes(hdm05_dir)
    bundle, options = hdm05_replay_models(train, config)
    return dataclasses.replace(bundle, null_threshold=None), options, test


def _subscriber(context, address):
    sock = context.socket(zmq.SUB)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVTIMEO, 100)
    sock.setsockopt(zmq.SUBSCRIBE, b"")
    sock.connect(address)
    return sock


def _results_of(sock, stream, quiet_s=1.0, timeout_s=20.0):
    """Plain pyzmq + msgpack: the stream's result payloads until the end sent as it ends, or ``quiet_s``
    without one."""
    results = []
    deadline = time.monotonic() + timeout_s
    last = time.monotonic()
    while time.monotonic() < min(deadline, last + quiet_s):
        try:
            topic, _, body = sock.recv().partition(b" ")
        except zmq.Again:
            continue
        payload = msgpack.unpackb(body, raw=False)
        if topic.startswith(b"result.") and payload.get("stream") == stream:
            results.append(payload)
            last = time.monotonic()
            if payload.get("ended") is not None:
                break
    return results


def test_hdm05_test_actor_clips_over_real_sockets_are_decided_as_the_replay_protocol_decides(hdm05_replay_pair):
    # Served as the protocol serves its models: preferring longer windows, the member beside the model.
    bundle, served, test = hdm05_replay_pair
    assert served["window_length_power"] == 2.0 and len(served["members"]) == 1
    rng = np.random.default_rng(0)
    long_enough = [c for c in test if c.duration >= 2.0]
    picks = [long_enough[i] for i in rng.choice(len(long_enough), size=4, replace=False)]
    # And two whose decisions end one segment and start the next at once: two results of one decision.
    two_event = [c for c in long_enough
                 if any(len(d.events) > 1 for d in stream_eval.replay(bundle, c, "probe", **served))]
    assert len(two_event) >= 2
    picks += two_event[:2]
    shares = []
    server = RecognitionServer(bundle, "tcp://127.0.0.1:*", "tcp://127.0.0.1:*", health_interval_s=0.2, poll_ms=20,
                               **served)
    with server.serve_in_thread(), zmq.Context() as context:
        results = _subscriber(context, server.results_address)
        with FramePublisher(server.frames_address, linger_ms=0, sndhwm=100000) as publisher:
            publisher.wait_for_subscribers(timeout_s=5.0)
            time.sleep(0.3)
            for k, clip in enumerate(picks):
                stream = f"clip{k}"
                publisher.replay(ClipSource(clip, stream=stream, speed=0), speed=4.0)
                payloads = _results_of(results, stream)
                assert payloads and payloads[-1]["ended"] == "eos"
                # Every result the server published is one the in-process replay of the protocol makes.
                decisions = stream_eval.replay(bundle, clip, stream, **served)
                published = [(p["seq"], p["label"], p.get("event")) for p in payloads]
                replayed = [(m.seq, m.label, m.event) for d in decisions for m in d.to_messages()]
                assert published == replayed, clip.source
                later = [d.label for d in decisions if d.seq >= clip.fps and d.ended is None]
                shares.append(np.mean([label == clip.label for label in later]))
        results.close()
    assert np.mean(shares) >= 0.75, shares


def test_smoothing_again_at_a_threshold_gives_the_engines_decisions_at_that_threshold():
    from engine_support import ACTIONS, FPS, small_bundle

    stream = MotionGenerator("kinect-v1", fps=FPS, seed=8).stream(list(ACTIONS) * 2, idle_s=(0.5, 1.0))
    options = stream_eval.StreamEvalConfig().engine_options()
    unthresholded = stream_eval.replay(small_bundle(), stream, stream="p1-0", **options)
    confidences = sorted(d.confidence for d in unthresholded if d.raw_label is not None)
    for threshold in (0.0, confidences[len(confidences) // 3], confidences[2 * len(confidences) // 3]):
        # The decision ending the stream (a one-frame window) too, with the action of a performance still rising.
        engine = stream_eval.replay(small_bundle(threshold), stream, stream="p1-0", **options)
        again = stream_eval.smooth_again(unthresholded, threshold, options)
        assert [(d.seq, d.label, d.raw_label, d.events) for d in again] == \
            [(d.seq, d.label, d.raw_label, d.events) for d in engine]
        assert any(e.kind == "action" for d in again for e in d.events)


def test_the_searches_resmoothed_frames_and_detections_are_those_of_the_smoothed_decisions():
    from engine_support import ACTIONS, FPS, small_bundle

    stream = MotionGenerator("kinect-v1", fps=FPS, seed=8).stream(list(ACTIONS) * 2, idle_s=(0.5, 1.0))
    options = stream_eval.StreamEvalConfig().engine_options()
    plain = stream_eval.replay(small_bundle(), stream, stream="p1-0", top_k=len(ACTIONS), **options)
    times = np.arange(stream.n_frames) / stream.fps
    confidences = sorted(d.confidence for d in plain if d.raw_label is not None)
    counts = set()
    for threshold, veto, still, power, null in itertools.product(
            (0.0, confidences[len(confidences) // 2]), (False, True), (False, True), (1.0, 0.0), ((), (ACTIONS[0],))):
        again = stream_eval.smooth_again(plain, threshold, options, veto, still, power, null)
        found = stream_eval.resmoothed_detections(plain, times, threshold, options, veto, still, power, null)
        expected = stream_eval.detections(again, times)
        assert np.array_equal(found[0], expected[0]) and np.array_equal(found[1], expected[1])
        counts.add(len(found[0]))
        if not veto and power == 1.0 and not null:
            np.testing.assert_array_equal(
                stream_eval.resmoothed_frames(plain, stream.n_frames, threshold, options, still),
                stream_eval.frame_predictions(again, stream.n_frames))
    assert len(counts) > 1 and max(counts) > 0  # the settings matter to what is detected
    # The searches differ by threshold: the highest one rejected labels the lowest kept.
    low, high = (stream_eval.resmoothed_frames(plain, stream.n_frames, t, options) for t in (0.0, confidences[-2]))
    assert (low != "").sum() > (high != "").sum()


def test_a_null_class_is_never_a_label_and_smoothing_again_rederives_it():
    from engine_support import ACTIONS, FPS, small_bundle

    stream = MotionGenerator("kinect-v1", fps=FPS, seed=8).stream(list(ACTIONS) * 2, idle_s=(0.5, 1.0))
    options = stream_eval.StreamEvalConfig().engine_options()
    plain = stream_eval.replay(small_bundle(), stream, stream="p1-0", **options)
    null = ACTIONS[0]
    assert any(d.raw_label == null for d in plain)
    threshold = sorted(d.confidence for d in plain if d.raw_label is not None)[len(plain) // 4]
    engine = stream_eval.replay(dataclasses.replace(small_bundle(threshold), null_classes=(null,)), stream,
                                stream="p1-0", **options)
    assert engine and not any(null in (d.label, d.raw_label) for d in engine)
    assert any(d.raw_label is not None for d in engine)
    again = stream_eval.smooth_again(plain, threshold, options, null_classes=(null,))
    assert [(d.seq, d.label, d.raw_label, d.events) for d in again] == \
        [(d.seq, d.label, d.raw_label, d.events) for d in engine]


def test_detections_are_the_action_events():
    from tabow.engine.decisions import SegmentEvent
    from tabow.engine.recognizer import Decision

    decisions = [Decision("s", 3, 0.0, "a", "a", 0.5, events=(SegmentEvent("start", "a"),)),
                 Decision("s", 5, 0.0, "a", "a", 0.4, events=(SegmentEvent("action", "a"),)),
                 Decision("s", 9, 0.0, "a", "a", 0.4, events=(SegmentEvent("action", "a"),)),
                 Decision("s", 11, 0.0, "b", "b", 0.6, events=(SegmentEvent("end", "a"), SegmentEvent("start", "b")))]
    times, labels = stream_eval.detections(decisions, np.arange(20) / 10)
    np.testing.assert_allclose(times, [0.5, 0.9])
    assert labels.tolist() == ["a", "a"]


def test_speed_resampling_interpolates_in_time_at_the_same_frame_rate():
    n = 11
    positions = np.tile(np.arange(n, dtype=np.float32)[:, None, None], (1, 20, 3))
    valid = np.ones(n, dtype=bool)
    valid[4] = False
    clip = Clip(positions=positions, fps=30.0, layout="kinect-v1", label="a", source="s", valid=valid)
    slow = resample_speed(clip, 0.8)
    fast = resample_speed(clip, 1.25)
    assert slow.fps == fast.fps == 30.0 and slow.label == "a"
    assert (slow.n_frames, fast.n_frames) == (13, 9)
    # Frame k lies at source frame k * factor; the ramp makes the interpolated value that time.
    np.testing.assert_allclose(slow.positions[:, 0, 0], np.arange(13) * 0.8, atol=1e-5)
    np.testing.assert_allclose(fast.positions[:, 1, 2], np.arange(9) * 1.25, atol=1e-5)
    # Invalid where an interpolated source frame is (source frame 4 feeds slow frames 4-6 and fast frame 3).
    assert np.flatnonzero(~slow.valid).tolist() == [4, 5, 6]
    assert np.flatnonzero(~fast.valid).tolist() == [3]
    assert resample_speed(clip, 1.0).positions.tolist() == positions.tolist()


def test_smoothing_again_with_the_neighbor_veto_gives_the_engines_decisions_with_it():
    from engine_support import ACTIONS, FPS, small_bundle

    from tabow.models.retrieval import Library

    def relabelled(bundle):
        # On generated motion the nearest clip always agrees with the classifier: with every other library
        # clip's label moved to the next class, it often does not.
        library = bundle.library
        labels = np.asarray(library.labels).copy()
        labels[::2] = np.roll(labels, 1)[::2]
        return dataclasses.replace(bundle, library=Library(library.vectors, library.clip_ids, labels))

    stream = MotionGenerator("kinect-v1", fps=FPS, seed=8).stream(list(ACTIONS) * 2, idle_s=(0.5, 1.0))
    options = stream_eval.StreamEvalConfig().engine_options()
    unthresholded = stream_eval.replay(relabelled(small_bundle()), stream, stream="p1-0", **options)
    confidences = sorted(d.confidence for d in unthresholded if d.raw_label is not None)
    threshold = confidences[len(confidences) // 3]
    engine = stream_eval.replay(relabelled(small_bundle(threshold)), stream, stream="p1-0", neighbor_veto=True,
                                **options)
    again = stream_eval.smooth_again(unthresholded, threshold, options, neighbor_veto=True)
    assert [(d.seq, d.label, d.raw_label, d.events) for d in again] == \
        [(d.seq, d.label, d.raw_label, d.events) for d in engine]
    # The veto rejected decisions the threshold kept: exactly those whose nearest clip is of another class.
    kept = [d for d in unthresholded if d.raw_label is not None and d.confidence >= threshold]
    vetoed = {d.seq for d in kept if d.neighbors[0].label != d.raw_label}
    assert vetoed and vetoed == {d.seq for d in engine if d.raw_label is None and d.confidence >= threshold}


def test_random_state_seeds_the_stream_protocols_training():
    from tabow.tools.cli import build_parser

    for protocol in ("msrc12", "cmu-mocap6"):
        config = stream_commands.config_from_args(build_parser().parse_args(["eval", protocol, "--random-state", "3"]))
        assert config.seed == 3 and config.train_config((1.0,)).random_state == 3
    assert stream_commands.config_from_args(build_parser().parse_args(["eval", "msrc12"])).seed == 0


def _served_pair(tmp_path):
    from engine_support import small_bundle

    model = small_bundle().save(tmp_path / "model.npz")
    member = small_bundle(body_components=4, velocity_span_s=0.2).save(tmp_path / "member.npz")
    return model, member


SERVE_SETTINGS = {"eval": ["--null-thresholds", "0.05", "--neighbor-veto", "1", "--concentration-powers", "0",
                           "--code-iters", "30", "--decision-rate", "15", "--enter", "3", "--exit", "4"],
                  "serve": ["--null-threshold", "0.05", "--neighbor-veto", "--concentration-power", "0",
                            "--code-iter", "30", "--decision-rate", "15", "--enter", "3", "--exit", "4"]}


def test_eval_of_a_pretrained_model_decides_as_tabow_serve_with_the_same_settings(tmp_path):
    from tabow.streamer.sources import ClipSource
    from tabow.tools.live import make_server

    model, member = _served_pair(tmp_path)
    members = ["--member", str(member)]
    args = cli.build_parser().parse_args(["eval", "stream", "--model", str(model), *members, *SERVE_SETTINGS["eval"]])
    config = stream_commands.config_from_args(args)
    served = stream_commands.served_model(args, config)
    bundle, options = served.bundle, served.options
    assert bundle.null_threshold == 0.05 and len(options["members"]) == 1
    assert {k: v for k, v in options.items() if k != "members"} == {"neighbor_veto": True, "concentration_power": 0.0,
                                                                   "code_iter": 30}
    server = make_server(cli.build_parser().parse_args(["serve", "--model", str(model), *members,
                                                        *SERVE_SETTINGS["serve"]]))
    clip = MotionGenerator("kinect-v1", fps=30.0, seed=99).stream(["squat", "wave-right"], idle_s=(0.5, 1.0))
    served = [d for d in (server.engine.process(m, now=0.0) for m in ClipSource(clip, stream="s0", speed=0))
              if d is not None]
    evaluated = stream_eval.replay(bundle, clip, "s0", **config.engine_options(), **options)
    unserved = stream_eval.replay(ModelBundle.load(model), clip, "s0")

    def seen(decisions):
        return [(d.seq, d.label, d.raw_label, d.confidence, d.events) for d in decisions]

    assert seen(evaluated) == seen(served) != seen(unserved)
    # 15 decisions a second of a 30 fps stream: one every other frame.
    assert {b.seq - a.seq for a, b in zip(evaluated, evaluated[1:-1])} == {2}


def test_eval_stream_of_a_pretrained_model_records_what_it_served(tmp_path):
    model, member = _served_pair(tmp_path)
    (tmp_path / "streams").mkdir()
    held_out = MotionGenerator("kinect-v1", fps=30.0, seed=99)
    save_clip(tmp_path / "streams" / "stream0.npz", held_out.stream(["squat", "wave-right"], idle_s=(0.5, 1.0)))
    out = tmp_path / "served.json"
    assert cli.main(["eval", "stream", "--streams", str(tmp_path / "streams"), "--model", str(model),
                     "--member", str(member), *SERVE_SETTINGS["eval"], "--json", str(out)]) == 0
    _, row = _load(out)
    assert row["served"] == {"model": str(model), "members": [str(member)], "null_threshold": 0.05,
                             "enter": 3, "exit": 4, "decision_rate_hz": 15.0, "neighbor_veto": True,
                             "concentration_power": 0.0, "code_iter": 30, "tested_on_training_subjects": []}
    assert _fraction(row["frame_accuracy"])


def test_eval_of_a_pretrained_model_on_subjects_it_trained_on_says_its_figures_are_not_held_out(tmp_path, caplog):
    from engine_support import small_bundle

    trained = dataclasses.replace(small_bundle(), metadata={"training_data": {"subjects": ["p1", "p2"]}})
    model = trained.save(tmp_path / "model.npz")
    (tmp_path / "streams").mkdir()
    stream = MotionGenerator("kinect-v1", fps=30.0, seed=99).stream(["squat", "wave-right"], idle_s=(0.5, 1.0))
    for subject in ("p2", "p3"):
        save_clip(tmp_path / "streams" / f"{subject}.npz", dataclasses.replace(stream, subject=subject))
    out = tmp_path / "served.json"
    assert cli.main(["eval", "stream", "--streams", str(tmp_path / "streams"), "--model", str(model),
                     "--json", str(out)]) == 0
    _, row = _load(out)
    assert row["served"]["tested_on_training_subjects"] == ["p2"]
    assert f"the model {model} was trained on p2, which this evaluation tests" in caplog.text


def test_eval_of_a_pretrained_model_takes_its_serving_settings_as_tabow_serve_does(tmp_path):
    from tabow.models.serving import ServingSettings
    from tabow.streamer.sources import ClipSource
    from tabow.tools.live import make_server

    model, _ = _served_pair(tmp_path)
    settings = ServingSettings(decision_rate_hz=15.0, enter=3, exit=4, code_iter=30, neighbor_veto=True,
                               concentration_power=0.0, null_threshold=0.05)
    carrying = dataclasses.replace(ModelBundle.load(model), serving=settings).save(tmp_path / "carrying.npz")
    clip = MotionGenerator("kinect-v1", fps=30.0, seed=99).stream(["squat", "wave-right"], idle_s=(0.5, 1.0))

    def evaluated(path, *flags):
        args = cli.build_parser().parse_args(["eval", "stream", "--model", str(path), *flags])
        served = stream_commands.served_model(args, stream_commands.config_from_args(args))
        decisions = stream_eval.replay(served.bundle, clip, "s0", **served.config.engine_options(), **served.options)
        return [(d.seq, d.label, d.raw_label, d.confidence, d.events) for d in decisions], served.record

    adopted, record = evaluated(carrying)
    flagged, flagged_record = evaluated(model, *[f for f in SERVE_SETTINGS["eval"] if f not in ("--member",)])
    assert adopted == flagged and {**record, "model": None} == {**flagged_record, "model": None}
    server = make_server(cli.build_parser().parse_args(["serve", "--model", str(carrying)]))
    served = [(d.seq, d.label, d.raw_label, d.confidence, d.events) for d in
              (server.engine.process(m, now=0.0) for m in ClipSource(clip, stream="s0", speed=0)) if d is not None]
    assert served == adopted
    # A flag goes over the model's setting, here as in serve.
    overridden, record = evaluated(carrying, "--decision-rate", "10", "--neighbor-veto", "0")
    assert overridden != adopted and record["decision_rate_hz"] == 10.0 and record["neighbor_veto"] is False


@pytest.mark.parametrize("flags, message", [
    (["--code-iters", "8", "30"], "--code-iters takes one value"),
    (["--neighbor-veto", "0", "1"], "--neighbor-veto takes one value"),
    (["--null-thresholds", "0.1", "0.2"], "--null-thresholds takes one value"),
    # What shapes training: the model would run unchanged and the report say otherwise.
    (["--words", "64", "--windows", "3"], "--words, --windows shape what is trained, and --model .* is trained"),
    (["--train", "elsewhere"], "--train shapes what is trained"),
])
def test_eval_of_a_pretrained_model_refuses_candidates_it_cannot_choose_between(tmp_path, flags, message):
    model, _ = _served_pair(tmp_path)
    (tmp_path / "streams").mkdir()
    save_clip(tmp_path / "streams" / "stream0.npz",
              MotionGenerator("kinect-v1", fps=30.0, seed=99).stream(["squat"], idle_s=(0.5, 1.0)))
    with pytest.raises(SystemExit, match=message):
        cli.main(["eval", "stream", "--streams", str(tmp_path / "streams"), "--model", str(model), *flags])


def test_eval_refuses_a_model_the_datas_layout_does_not_map_to(tmp_path):
    model, _ = _served_pair(tmp_path)
    (tmp_path / "streams").mkdir()
    save_clip(tmp_path / "streams" / "stream0.npz",
              MotionGenerator("coco-17", fps=30.0, seed=99).stream(["squat"], idle_s=(0.5, 1.0)))
    with pytest.raises(SystemExit, match=f"the model {model} takes kinect-v1 skeletons, to which the data's "
                                         "coco-17 do not map"):
        cli.main(["eval", "stream", "--streams", str(tmp_path / "streams"), "--model", str(model)])


def test_eval_names_the_member_whose_classes_are_not_the_models(tmp_path):
    model, _ = _served_pair(tmp_path)
    bundle = ModelBundle.load(model)
    classes = bundle.classifier.classes[::-1].copy()
    member = dataclasses.replace(bundle, classifier=dataclasses.replace(bundle.classifier, classes=classes))
    member = member.save(tmp_path / "reversed.npz")
    args = cli.build_parser().parse_args(["eval", "stream", "--model", str(model), "--member", str(member)])
    with pytest.raises(SystemExit, match=f"^tabow eval stream: --member {member} has classes "):
        stream_commands.served_model(args, stream_commands.config_from_args(args))


def test_eval_of_a_model_whose_training_summary_is_malformed_serves_it(tmp_path):
    # The summary only says which subjects are not held out; a string there had stopped eval with a traceback.
    from engine_support import small_bundle

    model = dataclasses.replace(small_bundle(), metadata={"training_data": "x"}).save(tmp_path / "model.npz")
    args = cli.build_parser().parse_args(["eval", "stream", "--model", str(model)])
    served = stream_commands.served_model(args, stream_commands.config_from_args(args), subjects={"s1"})
    assert served.record["tested_on_training_subjects"] == []


def test_eval_refuses_members_without_a_model(tmp_path):
    with pytest.raises(SystemExit, match="--member joins a --model"):
        cli.main(["eval", "cmu-mocap6", "--data", str(tmp_path), "--member", str(tmp_path / "m.npz")])


@pytest.mark.parametrize("flags, power", [((), 2.0), (("--window-length-power", "0"), 0.0)])
def test_hdm05_replay_of_a_pretrained_model_serves_it_with_the_given_settings(hdm05_cross_actor, hdm05_dir,
                                                                             tmp_path, flags, power):
    bundle = hdm05_cross_actor[0]
    model = bundle.save(tmp_path / "hdm05.npz")
    out = tmp_path / "replay.json"
    assert cli.main(["eval", "hdm05", "--protocol", "replay", "--data", str(hdm05_dir), "--model", str(model),
                     "--null-thresholds", "0", "--decision-rate", "5", "--json", str(out), *flags,
                     "--plots", str(tmp_path / "plots")]) == 0  # it has no timelines: said, not a traceback
    _, row = _load(out)
    # The bundle's window length power (HDM05's), unless the command line gives its own.
    assert row["served"] == {"model": str(model), "members": [], "null_threshold": None, "enter": 2, "exit": 3,
                             "decision_rate_hz": 5.0, "window_length_power": power, "tested_on_training_subjects": []}
    assert 0 < row["clips"] <= 99 and _fraction(row["decision_accuracy"])  # clips longer than the settling


def test_hdm05_replay_trains_and_serves_the_model_and_its_member_and_says_so(hdm05_dir, tmp_path, monkeypatch):
    from tabow.tools.protocols import HDM05_MEMBER_FEATURES

    monkeypatch.setenv("TABOW_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "replay.json"
    assert cli.main(["eval", "hdm05", "--protocol", "replay", "--data", str(hdm05_dir), "--words", "32",
                     "--windows", "1", "2", "--window-length-power", "1", "--json", str(out)]) == 0
    payload, row = _load(out)
    trained = row["trained"]
    assert (trained["n_words"], trained["window_lengths_s"], trained["serving"]["window_length_power"]) == \
        (32, [1.0, 2.0], 1.0)
    assert row["decided_with"]["window_length_power"] == 1.0
    assert row["decided_with"]["member_features"] == HDM05_MEMBER_FEATURES
    # The protocol's own training fields are not what was trained, so the config leaves them out.
    assert "train" not in payload["config"] and "n_words" not in payload["config"]
    assert row["clips"] + row["clips_too_short"] == 99 and _fraction(row["decision_accuracy_pooled"])


def test_msrc12_evaluation_of_a_folder_without_two_persons_says_what_it_found(tmp_path):
    with pytest.raises(SystemExit, match=f"needs at least two persons; {tmp_path} has no person"):
        cli.main(["eval", "msrc12", "--data", str(tmp_path)])


@pytest.mark.parametrize("given, refusal", [
    (["--persons", "1", "2", "99"], r"--persons 99: no stream in {root}; the persons with one are 1, 2, 3$"),
    (["--persons", "1", "2", "3", "--gestures", "6"],
     r"--persons 2: no stream of gesture\(s\) 6 in {root}; the persons with one are 1, 3$"),
    (["--persons", "2", "--gestures", "6", "--model", "m.npz"], r"--persons 2: no stream of gesture\(s\) 6"),
])
def test_msrc12_evaluation_refuses_persons_without_a_stream_before_training(tmp_path, given, refusal):
    # Only the file names are read before the refusal: empty files stand for the recordings.
    for gesture, person in ((1, 1), (6, 1), (1, 2), (1, 3), (6, 3)):
        for suffix in (".tagstream", ".csv"):
            (tmp_path / f"P1_1_{gesture}_p{person:02d}{suffix}").touch()
    with pytest.raises(SystemExit, match=r"tabow eval msrc12: " + refusal.format(root=re.escape(str(tmp_path)))):
        cli.main(["eval", "msrc12", "--data", str(tmp_path), *given])


def test_timelines_give_every_label_a_colour_of_its_own():
    for n in (3, 20, 24):
        colours = stream_eval.label_colours(n)
        assert colours.N == n and len({tuple(np.round(colours(i), 4)) for i in range(n)}) == n
