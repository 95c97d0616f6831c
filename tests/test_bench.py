"""`tabow bench --quick --json`: every section runs and the JSON holds the figures the README quotes."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
import threadpoolctl
import zmq

from engine_support import FPS, WINDOW_S, small_bundle
from tabow.engine.recognizer import StreamRecognizer
from tabow.engine.server import RecognitionServer
from tabow.streamer.protocol import encode_frame
from tabow.tools import bench
from tabow.tools.cli import main
from tabow.tools.stress import LOOPBACK, _connect, check_clip, clip_frames, frame_publisher, wait_until


def test_quick_bench_writes_the_documented_json(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "tabow.tools.cli", "bench", "--quick", "--json", str(out),
                           "--hz", "120", "--streams", "2"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "generated motion" in proc.stdout
    result = json.loads(out.read_text())
    for section, key in [("per_frame", "median_us"), ("per_frame", "p99_us"), ("per_frame", "recompute_ratio"),
                         ("per_frame", "compiled_ratio"), ("decision", "p99_us"), ("replay", "frames_per_s"),
                         ("replay", "encode_us_per_frame"), ("train", "total_s"), ("memory", "per_stream_kb")]:
        value = result[section][key]
        assert isinstance(value, float) and value > 0, (section, key, value)
    per_frame = result["per_frame"]
    assert per_frame["median_us"] <= per_frame["p99_us"]
    assert set(per_frame["stages"]) >= {"codeword", "standardise + velocity"}
    # The incremental window against a from-scratch TA-BoW of its own speed class, per frame and per decision.
    assert per_frame["recompute_compiled"]["n"] == per_frame["recompute"]["n"] > 0
    decision = per_frame["per_decision"]
    assert decision["hop"] == 12 and decision["windows"] == [120, 240, 360]
    assert decision["incremental"]["n"] == decision["from_scratch"]["n"] > 0 < decision["incremental_over_scratch"]
    # The engine's frames with decisions at the live rate, and with the per-joint confidence check on.
    assert per_frame["deciding"]["hop"] == 12 and per_frame["deciding"]["n"] == per_frame["n"]
    assert per_frame["conf_check"]["min_joint_confidence"] > 0 and per_frame["conf_check"]["n"] == per_frame["n"]
    for row in ("| per frame per stream (engine, no decisions) |", "| compiled recompute ÷ incremental push |",
                "| per decision: incremental ÷ from scratch |", "--min-joint-confidence 0.3 (no decisions) |"):
        assert row in proc.stdout
    [run] = result["e2e"]
    assert {"hz", "streams", "p50_ms", "p99_ms", "drops", "lost"} <= set(run)
    assert (run["hz"], run["streams"]) == (120.0, 2)
    assert isinstance(run["drops"], int) and run["results"] > 0
    assert run["drops"] == sum(run["lost"].values())
    assert result["conditions"]["cpus"] >= 1 and result["conditions"]["w"] == 32
    assert [row["atoms"] for row in result["decision"]["sizes"]] == [50, 200]
    assert result["decision"]["ensemble_of_two"]["n"] == result["decision"]["n"] > 0
    assert "| decision, two-model ensemble (the model twice), live (warm) |" in proc.stdout
    # The default run takes the peers only when their extra is installed, and says so when it is not.
    if bench.peers_installed():
        assert result["peers"]["aeon_minirocket"]["ratio"] > 0
    else:
        assert "pip install 'tabow[peers]'" in result["peers"]["skipped"]
        assert "| peers: skipped (" in proc.stdout


def test_bench_refuses_an_unknown_section():
    proc = subprocess.run([sys.executable, "-m", "tabow.tools.cli", "bench", "--only", "nothing"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and "invalid choice" in proc.stderr


@pytest.mark.parametrize("mode", ["fuzz", "soak", "faults"])
def test_bench_modes_refuse_the_options_of_bench_itself_instead_of_ignoring_them(mode, capsys, tmp_path):
    from tabow.tools.cli import main

    with pytest.raises(SystemExit) as refused:
        main(["bench", "--json", str(tmp_path / "r.json"), "--seconds", "4", mode])
    assert str(refused.value) == (f"tabow bench {mode}: --json, --seconds are options of `tabow bench` itself, "
                                  f"which {mode} does not take; see `tabow bench {mode} -h`")
    assert not (tmp_path / "r.json").exists()


def test_bench_modes_refuse_a_model_serve_would_refuse(tmp_path):
    from tabow.tools.cli import main

    with pytest.raises(SystemExit, match=r"tabow bench soak: .*missing.npz: cannot open it"):
        main(["bench", "soak", "--model", str(tmp_path / "missing.npz")])


def test_peer_training_windows_resample_whole_clips_and_cut_windows_at_the_hop():
    short = np.arange(6, dtype=float).reshape(3, 2)  # 3 frames, shorter than the window
    long = np.arange(20, dtype=float).reshape(10, 2)
    X, y = bench.peer_training_windows([short, long], ["a", "b"], length=4, hop=3)
    # short: itself resampled; long: itself resampled + windows at 0, 3, 6.
    assert X.shape == (5, 4, 2) and list(y) == ["a", "b", "b", "b", "b"]
    np.testing.assert_allclose(X[0, :, 0], [0.0, 4.0 / 3, 8.0 / 3, 4.0])
    np.testing.assert_allclose(X[1, [0, -1]], long[[0, -1]])
    np.testing.assert_array_equal(X[2:], [long[0:4], long[3:7], long[6:10]])


def test_only_peers_without_the_extra_says_how_to_install_it():
    if bench.peers_installed():
        pytest.skip("tslearn and aeon are installed")
    proc = subprocess.run([sys.executable, "-m", "tabow.tools.cli", "bench", "--only", "peers"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and "pip install 'tabow[peers]'" in proc.stderr


@pytest.mark.slow
def test_peers_section_times_and_scores_both_peers_on_a_tiny_setup():
    pytest.importorskip("tslearn")
    pytest.importorskip("aeon")
    from tabow.streamer.generated import MotionGenerator
    from tabow.tools.training import TrainConfig, train_bundle

    # 30 fps and half-second windows keep DTW cheap; the engine's code path is the same.
    library = MotionGenerator(fps=30.0, seed=0).library(n_per_class=2, n_subjects=2)
    config = TrainConfig(n_words=16, window_lengths_s=(0.5, 1.0), n_jobs=1, dnpdl={"max_iter": 2})
    bundle = train_bundle(library, config)
    stream = MotionGenerator(fps=30.0, seed=1).stream(n_segments=3)
    setup = bench.BenchSetup(bundle, stream, "tiny", bundle.metadata["timings"], train_clips=library)
    with threadpoolctl.threadpool_limits(limits=1, user_api="blas"):
        result = bench.bench_peers(setup, n_points=6)
    assert result["window_frames"] == [15, 30]
    assert 0 < result["points"] <= 6 <= result["usable_decisions"] <= result["decisions"]
    assert result["threads"] == {"blas": 1, "numba": 1}
    assert 0.0 <= result["tabow"]["accuracy"] <= 1.0 and result["tabow"]["median_us"] > 0
    for name in ("tslearn_dtw_1nn", "aeon_minirocket"):
        peer = result[name]
        assert peer["n"] == result["points"] and 0 < peer["median_us"] <= peer["p99_us"]
        assert peer["ratio"] == pytest.approx(peer["median_us"] / result["tabow"]["median_us"]) and peer["ratio"] > 0
        assert 0.0 <= peer["accuracy"] <= 1.0
        assert set(peer["accuracy_by_window"]) == set(peer["by_window"]) == {"0.5 s", "1 s"}
        assert all(0.0 <= a <= 1.0 for a in peer["accuracy_by_window"].values())
        # Each clip gives at least its resampled self per length.
        assert all(n >= len(library) for n in peer["training_windows"].values()) and peer["fit_s"] > 0
    args = argparse.Namespace(quick=True, e2e_streams=[1], e2e_hz=[120.0])
    table = bench.markdown({"conditions": bench.conditions(setup, args), "peers": result})
    assert "| peers: aeon MiniRocket, all 2 windows |" in table and "numba thread" in table
    assert "windows (after an untimed warm-up fit) |" in table


def test_a_frame_the_full_queue_drops_is_lost_once_not_again_as_its_sequence_gap():
    # A one-frame queue under a burst overflows for certain; each frame it drops is also a gap in the stream.
    bundle = small_bundle()
    frames = clip_frames(check_clip(bundle), "burst/0")[:400]
    server = RecognitionServer(bundle, LOOPBACK, LOOPBACK, queue_size=1, poll_ms=20)
    with zmq.Context() as context, server.serve_in_thread():
        pub = frame_publisher(context, server.frames_address)
        try:
            _connect(pub, server)
            before = server.health()
            for frame in frames:
                pub.send(encode_frame(frame))
            wait_until(lambda: server.health()["received"] - before["received"] >= len(frames)
                       and server.health()["queue_depth"] == 0, 10.0)
            time.sleep(0.2)
            after = server.health()
        finally:
            pub.close()
    overflow, gaps = after["overflow"] - before["overflow"], after["dropped"] - before["dropped"]
    assert overflow > 0 and gaps > 0
    lost = bench.frame_losses(len(frames), before, after)
    assert lost["queue"] == overflow
    # What the engine recognised and what was lost make up what was sent, each frame once.
    assert lost["total"] == len(frames) - (after["frames"] - before["frames"])
    run = {"drops": lost.pop("total"), "lost": lost, "frames": len(frames), "results": 1, "hz": 30.0, "streams": 1,
           "p50_ms": 1.0, "p90_ms": 1.0, "p99_ms": 1.0, "server_p50_ms": 0.5, "server_p99_ms": 0.5}
    assert f"{run['drops']:,} of 400 frames lost: {overflow:,} in the server's full queue" in bench._e2e_rows(run)[0]


def test_an_e2e_run_without_results_reads_not_measured():
    run = {"hz": 120.0, "streams": 2, "frames": 2, "results": 0, "drops": 0, "lost": {}, "p50_ms": float("nan")}
    [row] = bench._e2e_rows(run)
    assert "not measured, no result in the run" in row and "nan" not in row


def _hdm05_folder(root, actors):
    """A folder of empty HDM05-named files of ``actors``: the bench must refuse before it reads any."""
    folder = root / "hdm05"
    folder.mkdir()
    for actor in actors:
        (folder / f"HDM_{actor}.asf").write_text("")
        (folder / f"HDM_{actor}_walk_001_120.amc").write_text("")
    return root


@pytest.mark.parametrize("actors, says", [
    ((), "no HDM05 clips in {root}"),
    (("bd", "bk", "dg"), "{root}/hdm05 holds no HDM05 clips of the test actors mm, tr (its actors: bd, bk, dg)"),
    (("bd", "mm", "tr"), "{root}/hdm05 holds no HDM05 clips of the training actors bk, dg"),
])
def test_bench_data_without_the_protocol_s_actors_is_refused_before_any_work(tmp_path, actors, says):
    root = _hdm05_folder(tmp_path, actors)
    with pytest.raises(SystemExit) as refused:
        main(["bench", "--data", str(root), "--quick", "--only", "train"])
    message = str(refused.value)
    assert message.startswith(f"tabow bench: --data {root}: ") and says.format(root=root) in message
    assert "\n" not in message


@pytest.mark.parametrize("command", [["bench"], ["bench", "soak"], ["bench", "faults"]])
def test_a_rate_over_the_protocol_s_is_refused_at_parse_time(command, capsys):
    with pytest.raises(SystemExit) as refused:
        main([*command, "--hz", "5000"])
    assert refused.value.code == 2
    expected = "argument --hz: frame rate (Hz) must be a finite number > 0 and <= 1000, got '5000'"
    assert expected in capsys.readouterr().err


def test_seconds_shorter_than_a_first_decision_are_refused_for_e2e_only():
    with pytest.raises(SystemExit, match=r"--seconds 0.01 is shorter than a stream's first decision \(0.85 s"):
        main(["bench", "--quick", "--only", "e2e", "--seconds", "0.01"])
    assert bench.first_decision_s() == pytest.approx(0.85)


def test_every_e2e_stream_decides_within_the_first_decision_bound():
    # The bound --seconds is held to: streams named as the e2e run names them, each with its own decision slot.
    bundle = small_bundle()
    clip = check_clip(bundle)
    for k in range(16):
        recognizer = StreamRecognizer(bundle, stream=f"bench/{k}")
        first = next(f.seq for f in clip_frames(clip, f"bench/{k}") if recognizer.process(f))
        assert first / FPS <= bench.first_decision_s(WINDOW_S)


WARM_CHECK = """
import sys
from dataclasses import replace

import numba.core.event as ev
import numpy as np
from tabow.engine.recognizer import StreamRecognizer
from tabow.models.bundle import ModelBundle
from tabow.tools import bench
from tabow.tools.stress import check_clip, clip_frames

bundle = ModelBundle.load(sys.argv[1])
frames = clip_frames(check_clip(bundle), "warm")
conf = [replace(f, conf=np.full(len(f.joints), 0.9, dtype=np.float32)) for f in frames]
for options, stream in (({}, frames), ({"code_iter": None, "code_tol": None, "warm_start": False}, frames),
                        ({"members": [bundle]}, frames), ({"min_joint_confidence": 0.3}, conf)):
    bench._warm_up(bundle, stream, **options)
    with ev.install_recorder("numba:compiler_lock") as loads:
        recognizer = StreamRecognizer(bundle, **options)
        decided = sum(recognizer.process(f) is not None for f in stream)
    print(sorted(options), decided, len(loads.buffer))
"""


def test_the_warm_up_leaves_no_kernel_to_load_or_compile_in_the_timed_runs(tmp_path):
    # A fresh interpreter has loaded no kernel yet: without the warm-up, the first decision loads (or, with a
    # cold cache, compiles) its kernels inside the timed call.
    model = small_bundle().save(tmp_path / "model.npz")
    proc = subprocess.run([sys.executable, "-c", WARM_CHECK, str(model)], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 4
    for line in lines:
        *_, decided, loads = line.split()
        assert int(decided) > 0 and int(loads) == 0, line
