"""The ``tabow`` command line, run as a user runs it."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tabow.models.bundle import ModelBundle
from tabow.models.serving import ServingSettings
from tabow.streamer.clip import load_clip, save_clip
from tabow.streamer.errors import FormatError
from tabow.streamer.generated import MotionGenerator
from tabow.tools.cli import build_parser, codebook_blocks, eval_config, frame_options, main, train_config
from tabow.tools.stream_metrics import segments as segments_of


def _run(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "tabow.tools.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=env)


def test_every_refusal_of_what_a_command_was_given_exits_with_status_2(tmp_path):
    (tmp_path / "model.npz").write_bytes(b"not a bundle")
    refused = {"--data": _run("eval", "hdm05", "--data", str(tmp_path / "missing")),  # a SystemExit refusal
               "argparse": _run("eval", "hdm05", "--no-such-option"),
               "a bad file": _run("inspect", str(tmp_path / "model.npz"))}
    assert {why: run.returncode for why, run in refused.items()} == dict.fromkeys(refused, 2)
    assert refused["--data"].stderr == f"tabow: data folder {tmp_path / 'missing'} does not exist\n"


def test_eval_msr_on_part_of_the_dataset_names_the_set_it_cannot_make(msr_dir, tmp_path):
    # Actions 2 and 5 only (AS1 holds both; AS2 and AS3 neither), with the protocol's list beside them.
    part = tmp_path / "msr"
    part.mkdir()
    (part / "files_used_in_cvpr12_paper.txt").write_text((msr_dir / "files_used_in_cvpr12_paper.txt").read_text())
    for path in [*msr_dir.glob("a02_s0[1-4]_e01_skeleton3D.txt"), *msr_dir.glob("a05_s0[1-4]_e01_skeleton3D.txt")]:
        (part / path.name).write_bytes(path.read_bytes())
    with pytest.raises(SystemExit, match=r"tabow eval msr-action3d: split AS2 \(actions a01, a04, .*\): 0 training "
                                         r"clips of 0 actions \(odd subjects\) and 0 test clips"):
        main(["eval", "msr-action3d", "--data", str(part), "--methods", "bow+1nn-euclidean"])


def test_eval_msr_writes_table_json_and_plots(msr_dir, tmp_path, capsys):
    out = tmp_path / "msr.json"
    main(["eval", "msr-action3d", "--data", str(msr_dir), "--protocol", "as-cross-subject",
          "--methods", "ta-bow+svm-hik", "bow+1nn-euclidean", "--words", "16", "32", "--codebooks", "2",
          "--velocity-span", "0.2",
          "--json", str(out), "--plots", str(tmp_path / "plots")])
    table = capsys.readouterr().out
    assert "| ta-bow+svm-hik |" in table and "AS1 acc %" in table
    report = json.loads(out.read_text())
    assert report["dataset"] == "msr-action3d" and report["protocol"] == "as-cross-subject"
    rows = {(r["method"], r["subset"]): r for r in report["results"]}
    assert set(rows) == {(m, s) for m in ("ta-bow+svm-hik", "bow+1nn-euclidean") for s in ("AS1", "AS2", "AS3")}
    for row in rows.values():
        assert 1 / 8 < row["accuracy"]["mean"] <= 1.0  # better than chance over 8 actions
        assert 0.0 < row["map"] <= 1.0 and 0.0 <= row["precision_at_10"] <= 1.0
        assert row["fit_s"] > 0 and row["predict_s"] >= 0
        assert row["params"][0]["n_words"] in (16, 32)  # chosen by cross-validation on training data
        assert row["params"][0]["heading_components"] == 8 and row["params"][0]["acceleration"]  # MSR defaults
        assert row["params"][0]["codebook_blocks"] in ("off", "feature", "derivative")
        assert row["params"][0]["codebooks"] == 2 and row["params"][0]["velocity_span_s"] == 0.2
    pngs = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert any("confusion" in p for p in pngs) and any("precision-recall" in p for p in pngs)


@pytest.mark.parametrize("argv, want", [
    (["msr-action3d"], {"heading_components": 8, "acceleration": True}),
    (["msr-action3d", "--heading-components", "0", "--no-acceleration"], {}),
    (["msr-action3d", "--heading-components", "4", "--position-weight", "2"],
     {"heading_components": 4, "acceleration": True, "position_weight": 2.0}),
    (["hdm05"], {}),
    (["hdm05", "--acceleration", "--position-weight", "1"], {"acceleration": True}),
])
def test_eval_frame_options_default_per_dataset_and_can_be_turned_off(argv, want):
    assert frame_options(build_parser().parse_args(["eval", *argv])) == want


def _library_folder(folder, n_per_class: int, n_subjects: int, layout: str = "kinect-v1"):
    """A folder of generated clips, ``<label>_<k>.npz``."""
    folder.mkdir()
    for k, clip in enumerate(MotionGenerator(layout, seed=4).library(n_per_class=n_per_class, n_subjects=n_subjects)):
        save_clip(folder / f"{clip.label}_{k}.npz", clip)
    return folder


def test_convert_train_and_eval_clip_folder(tmp_path, capsys):
    folder = _library_folder(tmp_path / "clips", 3, 3)
    converted = tmp_path / "converted"
    main(["convert", "clips", "--data", str(folder), "--out", str(converted)])
    assert len(list(converted.glob("*.npz"))) == 21 and capsys.readouterr().out == f"wrote 21 clips to {converted}\n"
    main(["convert", "clips", "--data", str(folder), "--out", str(converted)])
    assert capsys.readouterr().out == f"wrote 21 clips to {converted}, replacing 21 files of the same names\n"
    assert load_clip(next(converted.glob("*.npz"))).layout == "kinect-v1"
    model = tmp_path / "model.npz"
    main(["train", "clips", "--data", str(converted), "--out", str(model), "--words", "16", "--windows", "1.0",
          "--body-components", "4", "--velocity-span", "0.2"])
    trained = ModelBundle.load(model)
    params = trained.featurizer.get_params()
    assert params["body_components"] == 4 and params["velocity_span_s"] == 0.2
    assert f"null threshold {trained.null_threshold:.3g}, stillness threshold {trained.still_threshold:.3g} m" \
        in capsys.readouterr().out
    main(["eval", "clips", "--data", str(folder), "--train-subjects", "s1", "s2",
          "--methods", "ta-bow+1nn-euclidean", "dtw-1nn", "--words", "16"])
    table = capsys.readouterr().out
    assert "| dtw-1nn |" in table


def test_eval_clips_on_one_training_subject_warns_and_records_its_folds_ungrouped(tmp_path, caplog):
    folder = _library_folder(tmp_path / "clips", 3, 3)
    out = tmp_path / "one.json"
    args = ["eval", "clips", "--data", str(folder), "--methods", "bow+1nn-euclidean", "--words", "8",
            "--codebooks", "1", "--json", str(out)]
    main([*args, "--train-subjects", "s1"])
    assert json.loads(out.read_text())["config"]["cv_by_subject"] is False
    assert "split cross-subject trains on one subject: its validation folds mix that subject's clips" in caplog.text
    caplog.clear()
    main([*args, "--train-subjects", "s1", "s2"])
    assert json.loads(out.read_text())["config"]["cv_by_subject"] is True and "trains on one subject" not in caplog.text


def test_eval_and_train_take_the_clips_in_the_cameras_layout(tmp_path, capsys):
    folder = _library_folder(tmp_path / "clips", 2, 2)
    out = tmp_path / "coco.json"
    main(["eval", "clips", "--data", str(folder), "--train-subjects", "s1", "--layout", "coco-17",
          "--methods", "ta-bow+1nn-euclidean", "--words", "16", "--json", str(out)])
    assert json.loads(out.read_text())["config"]["layout"] == "coco-17"
    with pytest.raises(SystemExit, match="--layout is for the clip protocols"):
        main(["eval", "msrc12", "--data", str(tmp_path), "--layout", "coco-17"])
    other = _library_folder(tmp_path / "hdm05-23", 1, 2, "hdm05-23")
    with pytest.raises(SystemExit, match="tabow train: no mapping from layout 'hdm05-23' to 'coco-17'"):
        main(["train", "clips", "--data", str(other), "--layout", "coco-17", "--out", str(tmp_path / "m.npz")])


def test_a_folder_mixing_layouts_is_refused_naming_the_layouts_they_all_reach_and_trains_in_one(tmp_path):
    folder = _library_folder(tmp_path / "clips", 1, 2)
    for k, clip in enumerate(MotionGenerator("hdm05", seed=4).library(n_per_class=1, n_subjects=2)):
        save_clip(folder / f"hdm05_{k}.npz", clip)
    model = tmp_path / "model.npz"
    with pytest.raises(SystemExit, match=r"tabow train: the clips are in several layouts \(7 hdm05, 7 kinect-v1\); "
                                         "--layout L re-expresses them in one: coco-17$"):
        main(["train", "clips", "--data", str(folder), "--out", str(model)])
    main(["train", "clips", "--data", str(folder), "--layout", "coco-17", "--out", str(model), "--words", "16"])
    assert ModelBundle.load(model).input_layout == "coco-17" and len(ModelBundle.load(model).library.clip_ids) == 14
    kinect = _library_folder(tmp_path / "kinect", 1, 2)
    main(["train", "clips", "--data", str(kinect), "--layout", "msr-action3d", "--out", str(model), "--words", "16"])
    assert ModelBundle.load(model).input_layout == "msr-action3d"


def test_convert_keeps_every_clip_of_a_folder_whose_subfolders_repeat_a_name(tmp_path, capsys):
    folder = tmp_path / "clips"
    library = MotionGenerator(seed=4).library(n_per_class=1, n_subjects=2)[:3]
    for k, clip in enumerate(library):
        (folder / f"day{k}").mkdir(parents=True)
        save_clip(folder / f"day{k}" / "take.npz", clip)
    converted = tmp_path / "converted"
    main(["convert", "clips", "--data", str(folder), "--out", str(converted)])
    written = sorted(converted.rglob("*.npz"))
    assert [p.relative_to(converted).as_posix() for p in written] == [f"day{k}/take.npz" for k in range(3)]
    for path, clip in zip(written, library):
        np.testing.assert_array_equal(load_clip(path).positions, clip.positions)


def test_convert_of_a_folder_of_links_keeps_the_files_names(tmp_path):
    # A folder of links to a dataset's files, as one makes to convert part of it.
    source, links = tmp_path / "store", tmp_path / "links"
    source.mkdir(), links.mkdir()
    for k, clip in enumerate(MotionGenerator(seed=4).library(n_per_class=1, n_subjects=1)[:2]):
        save_clip(source / f"take{k}.npz", clip)
        (links / f"take{k}.npz").symlink_to(source / f"take{k}.npz")
    main(["convert", "clips", "--data", str(links), "--out", str(tmp_path / "converted")])
    assert sorted(p.name for p in (tmp_path / "converted").glob("*.npz")) == ["take0.npz", "take1.npz"]


def test_converted_names_of_clips_from_nowhere_are_distinct(tmp_path):
    from tabow.tools.cli import converted_names

    clips = MotionGenerator(seed=4).library(n_per_class=2, n_subjects=1)[:2]
    clips = [dataclasses.replace(c, source="", label="wave", subject="s1") for c in clips]
    outside = dataclasses.replace(clips[0], source=str(tmp_path / "elsewhere" / "x.csv.xz"), label="", subject="")
    names = converted_names([*clips, outside], tmp_path / "data")
    assert [n.as_posix() for n in names] == ["wave_s1.npz", "wave_s1_2.npz", "clip_unknown.npz"]


@pytest.mark.parametrize("name, stem", [("P1_1_1_p01.csv.xz", "P1_1_1_p01"), ("take.v2.c3d", "take.v2"),
                                        ("a01_s01_e01_skeleton3D.txt", "a01_s01_e01_skeleton3D"),
                                        ("13_29.AMC", "13_29"), ("clip.npz.gz", "clip")])
def test_converted_clips_are_named_for_their_file_without_its_format_and_compression(name, stem, tmp_path):
    from tabow.tools.cli import converted_names

    clip = dataclasses.replace(MotionGenerator(seed=4).library(n_per_class=1, n_subjects=1)[0],
                               source=str(tmp_path / "data" / "day1" / name))
    assert converted_names([clip], tmp_path / "data") == [Path("day1") / f"{stem}.npz"]


def test_eval_clips_warns_of_test_classes_no_training_clip_has(tmp_path, caplog):
    from tabow.tools.cli import clip_splits

    library = MotionGenerator(seed=4).library(n_per_class=2, n_subjects=2)
    clips = [c for c in library if not (c.label == "squat" and c.subject == "s1")]
    args = build_parser().parse_args(["eval", "clips", "--data", str(tmp_path), "--train-subjects", "s1"])
    (split,) = clip_splits(args, clips)
    assert {clips[i].subject for i in split.train} == {"s1"}
    assert "no training clip is of class squat: its test clips count as wrong" in caplog.text


def test_eval_clips_leaves_out_a_clip_of_no_frame_naming_it(tmp_path, caplog, capsys):
    library = MotionGenerator(seed=4).library(n_per_class=2, n_subjects=2)
    two = [c for c in library if c.label in {library[0].label, library[-1].label}]
    for k, clip in enumerate(two):
        save_clip(tmp_path / f"c{k}.npz", clip)
    save_clip(tmp_path / "empty.npz", dataclasses.replace(two[0], positions=two[0].positions[:0], valid=None))
    assert main(["eval", "clips", "--data", str(tmp_path), "--methods", "bow+1nn-euclidean", "bow+1nn-euclidean",
                 "--words", "8", "--codebooks", "1", "--train-subjects", two[0].subject,
                 "--plots", str(tmp_path / "plots")]) == 0
    assert ("1 clip(s) of fewer than two usable frames (marked valid, at most a quarter of their joints lost) left out"
            in caplog.text)
    assert "empty.npz" in caplog.text
    assert capsys.readouterr().out.count("| bow+1nn-euclidean |") == 1  # a method named twice runs once
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        "clips-cross-subject-bow+1nn-euclidean-confusion.png", "clips-cross-subject-precision-recall.png"]


def test_clip_folders_gathered_by_hand_are_warned_of_or_refused(tmp_path, caplog):
    library = MotionGenerator(seed=4).library(n_per_class=2, n_subjects=2)
    two = [c for c in library if c.label in {library[0].label, library[-1].label}]
    for k, clip in enumerate(two):
        save_clip(tmp_path / f"c{k}.npz", clip if k else dataclasses.replace(clip, label=clip.label.upper() + " "))
    save_clip(tmp_path / "copy.npz", dataclasses.replace(two[1], label="renamed"))
    assert main(["eval", "clips", "--data", str(tmp_path), "--methods", "bow+1nn-euclidean", "--words", "8",
                 "--codebooks", "1", "--train-subjects", two[0].subject]) == 0
    assert "labels that differ only in case or spacing are classes of their own" in caplog.text
    assert "1 clip(s) repeat another's frames exactly, 1 of them under another label" in caplog.text
    assert "copy.npz = " in caplog.text and "c1.npz ('renamed' and " in caplog.text
    # Clips converted into the folder they come from would be read again, doubling every clip.
    with pytest.raises(SystemExit, match="is inside --data"):
        main(["convert", "clips", "--data", str(tmp_path), "--out", str(tmp_path / "again")])
    # A model trained into it would be read as one of its clips by the next run.
    (tmp_path / "models").mkdir()
    with pytest.raises(SystemExit) as refused:
        main(["train", "clips", "--data", str(tmp_path), "--out", str(tmp_path / "models" / "m.npz")])
    assert str(refused.value) == (f"tabow train clips: --out {tmp_path / 'models' / 'm.npz'} is inside --data "
                                  f"{tmp_path}, so the model written there would be read as one of its clips by "
                                  "every later run; write it elsewhere")
    assert not (tmp_path / "models" / "m.npz").exists()


def test_eval_and_train_on_clips_say_what_keeps_the_clips_from_a_classification(tmp_path):
    folder = tmp_path / "clips"
    folder.mkdir()
    library = MotionGenerator(seed=4).library(n_per_class=2, n_subjects=2)
    one_class = [c for c in library if c.label == library[0].label]  # one clip of each subject
    for k, clip in enumerate(one_class):
        save_clip(folder / f"c{k}.npz", clip)
    subject = one_class[0].subject

    def refusal(*argv: str) -> str:
        with pytest.raises(SystemExit) as stop:
            main(["eval", "clips", "--data", str(folder), "--methods", "bow+1nn-euclidean", *argv])
        return str(stop.value)

    assert f"training clips are all of class '{library[0].label}'" in refusal("--train-subjects", subject)
    nobody = refusal("--train-subjects", "nobody")
    assert "no clip is of subject nobody" in nobody and "the clips' subjects: s1, s2" in nobody
    # A subject mistyped among others is refused too: its clips would have tested without a word.
    assert "no clip is of subject s9" in refusal("--train-subjects", subject, "s9")
    save_clip(folder / "recording.npz", dataclasses.replace(library[2], label=""))
    assert "1 of the 3 clips have no label" in refusal("--train-subjects", subject)
    with pytest.raises(SystemExit, match="tabow train: training needs labelled clips of at least two classes"):
        main(["train", "clips", "--data", str(folder), "--out", str(tmp_path / "model.npz")])


@pytest.mark.parametrize("windows, says", [
    (["1e9"], r"--windows 1e\+09: no training clip fills even the shortest window, 1e\+09 s \(the longest clip is "
              r"[\d.]+ s\)$"),
    (["1000", "2000"], r"--windows 1000 2000: no training clip fills even the shortest window, 1000 s \(the longest "
                       r"clip is [\d.]+ s\); seconds, not milliseconds\?$"),
    (["1", "20000"], r"--windows 1 20000: the model's windows would take [\d.]+ MiB a stream, over tabow serve's "
                     r"default --max-window-mib 8, and its longest is longer than every training clip \([\d.]+ s\)$"),
])
def test_train_refuses_windows_no_clip_fills_before_training(windows, says, tmp_path, capsys):
    folder = _library_folder(tmp_path / "clips", 3, 3)
    with pytest.raises(SystemExit, match=says):
        main(["train", "clips", "--data", str(folder), "--out", str(tmp_path / "m.npz"), "--windows", *windows])
    assert "features:" not in capsys.readouterr().err


def test_train_warns_of_windows_over_serves_default_memory_that_its_clips_fill(tmp_path, caplog):
    from tabow.tools.cli import check_windows
    from tabow.tools.training import TrainConfig

    clips = MotionGenerator(seed=4).library(n_per_class=1, n_subjects=1)
    args = build_parser().parse_args(["train", "clips", "--data", ".", "--out", "m.npz", "--words", "800"])
    check_windows(args, TrainConfig(n_words=800, window_lengths_s=(1.0, 2.0)), clips)
    assert "(--windows 1 2, 800 words) take 9.8 MiB a stream, over tabow serve's default --max-window-mib 8: " \
           "serve it with --max-window-mib 10 or more" in caplog.text


def test_train_on_recordings_takes_their_label_segments_and_the_windows_across_each_change(tmp_path, capsys):
    folder = tmp_path / "takes"
    folder.mkdir()
    generator = MotionGenerator(seed=5)
    takes = [generator.stream(n_segments=5, idle_s=(0.0, 0.0)) for _ in range(3)]
    for k, take in enumerate(takes):
        save_clip(folder / f"take{k}.npz", take)
    model = tmp_path / "model.npz"
    main(["train", "clips", "--data", str(folder), "--out", str(model), "--words", "16", "--windows", "1.0",
          "--decision-rate", "30", "--enter", "1", "--exit", "12"])
    trained = ModelBundle.load(model)
    # Served as it was meant to be, from the serving flags.
    assert trained.serving == ServingSettings(decision_rate_hz=30.0, enter=1, exit=12)
    segments = [(label, stop - start) for take in takes for label, start, stop in segments_of(take.frame_labels)]
    assert set(trained.classes) == {label for label, _ in segments}
    assert len(trained.library) == len(segments)
    # Back-to-back segments: every change gives windows that end after it, at every 1/30 s.
    assert trained.metadata["training_data"]["extra_windows"] >= 3 * 4 * 10
    assert "windows across their changes" in capsys.readouterr().err


def test_train_hdm05_serves_its_models_preferring_the_longer_windows(hdm05_dir, tmp_path):
    from tabow.tools.cli import training_data
    from tabow.tools.protocols import HDM05_SERVING

    clips, base = training_data("hdm05", hdm05_dir, ["bd"])
    assert {c.subject for c in clips} == {"bd"} and base.serving == HDM05_SERVING
    args = build_parser().parse_args(["train", "hdm05", "--data", str(hdm05_dir), "--out", str(tmp_path / "m.npz"),
                                      "--window-length-power", "0"])
    assert train_config(args, base).serving == ServingSettings(window_length_power=0.0)


def test_train_cmu_mocap6_trains_the_evaluations_model(cmu_dir, tmp_path):
    from tabow.streamer.datasets import load_cmu_mocap6
    from tabow.tools import cmu_eval
    from tabow.tools.stream_eval import StreamEvalConfig

    model = tmp_path / "cmu.npz"
    main(["train", "cmu-mocap6", "--data", str(cmu_dir), "--subjects", "14", "--words", "32", "--out", str(model)])
    # A serving flag replaces its own setting of the protocol's, and only that one.
    args = build_parser().parse_args(["train", "cmu-mocap6", "--data", str(cmu_dir), "--out", str(model),
                                      "--exit", "15", "--no-neighbor-veto"])
    assert train_config(args, cmu_eval.default_train_config()).serving == \
        ServingSettings(decision_rate_hz=30.0, enter=1, exit=15, neighbor_veto=False)
    trained = ModelBundle.load(model)
    assert trained.window_lengths_s == (0.5, 1.0) and trained.n_words == 32
    params = trained.featurizer.get_params()
    assert params["body_components"] == 8 and params["velocity_span_s"] == 0.2
    assert trained.classifier.input_power == cmu_eval.TakeProtocol().input_power
    # What the evaluation trains on the same takes with the same candidate.
    takes = [t for t in load_cmu_mocap6(cmu_dir, cache=True) if t.subject == "14"]
    protocol = cmu_eval.TakeProtocol(word_grid=(32,))
    fold = cmu_eval.train_on(takes, range(len(takes)), protocol.train_candidates()[0],
                             StreamEvalConfig(decision_rate_hz=cmu_eval.DECISION_RATE_HZ), protocol)
    np.testing.assert_array_equal(trained.classifier.dictionary, fold.classifier.dictionary)
    assert trained.metadata["training_data"] == fold.metadata["training_data"]
    # Measured on a take it never saw.
    out = tmp_path / "cmu.json"
    main(["eval", "cmu-mocap6", "--data", str(cmu_dir), "--model", str(model), "--takes", "13_30",
          "--max-frames", "1200", "--json", str(out)])
    row = json.loads(out.read_text())["results"][0]
    assert [s["stream"] for s in row["streams"]] == ["13_30.amc"] and 0.0 <= row["frame_accuracy"] <= 1.0
    # Served as the protocol measured it, from the bundle's serving settings.
    assert trained.serving == cmu_eval.SERVING
    assert {key: row["served"][key] for key in ("decision_rate_hz", "enter", "exit")} == \
        {"decision_rate_hz": 30.0, "enter": 1, "exit": 12}
    with pytest.raises(SystemExit, match="no take 99_99; the takes are 13_29, 13_30"):
        main(["eval", "cmu-mocap6", "--data", str(cmu_dir), "--model", str(model), "--takes", "99_99"])
    with pytest.raises(SystemExit, match="needs at least 3 takes, --takes gave 2"):
        main(["eval", "cmu-mocap6", "--data", str(cmu_dir), "--takes", "13_29", "13_30"])


def test_a_cache_inside_the_repository_is_one_line_not_a_traceback(hdm05_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("TABOW_CACHE", str(Path(__file__).resolve().parents[1] / ".cache"))
    assert main(["convert", "hdm05", "--data", str(hdm05_dir), "--subjects", "tr", "--out", str(tmp_path)]) == 2
    assert re.fullmatch(r"tabow convert: cache folder .*\.cache/clips is inside .*; set TABOW_CACHE elsewhere\n",
                        capsys.readouterr().err)


def test_a_cache_inside_the_root_of_datasets_given_as_data_is_refused(hdm05_dir, tmp_path, monkeypatch, capsys):
    (tmp_path / "data" / "hdm05").mkdir(parents=True)
    for path in hdm05_dir.glob("HDM_tr*"):  # linked, not copied: the root of a user's datasets
        (tmp_path / "data" / "hdm05" / path.name).symlink_to(path)
    monkeypatch.setenv("TABOW_CACHE", str(tmp_path / "data" / "cache"))
    assert main(["convert", "hdm05", "--data", str(tmp_path / "data"), "--subjects", "tr",
                 "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err == (f"tabow convert: cache folder {tmp_path / 'data' / 'cache' / 'clips'} is "
                                       f"inside {tmp_path / 'data'}; set TABOW_CACHE elsewhere\n")
    assert not (tmp_path / "data" / "cache").exists()
    # A dataset's folder given itself, in a home whose own cache is beside it, is read and cached there.
    monkeypatch.setenv("TABOW_CACHE", str(tmp_path / ".cache" / "tabow"))
    assert main(["convert", "hdm05", "--data", str(tmp_path / "data" / "hdm05"), "--subjects", "tr",
                 "--out", str(tmp_path / "out")]) == 0
    assert any((tmp_path / ".cache" / "tabow" / "clips").iterdir())


def test_convert_msr_action3d_writes_every_tracked_sequence_not_only_the_protocols_list(msr_dir, tmp_path, capsys):
    from tabow.streamer.datasets import load_msr_action3d

    assert main(["convert", "msr-action3d", "--data", str(msr_dir), "--subjects", "s03", "--out", str(tmp_path)]) == 0
    listed = load_msr_action3d(msr_dir, subjects=[3])
    every = load_msr_action3d(msr_dir, subjects=[3], cvpr12_list=False)
    assert len(every) > len(listed)  # a02_s03_e02 and a04_s03_e01 are whole but not in the list
    assert capsys.readouterr().out.startswith(f"wrote {len(every)} clips")
    assert (tmp_path / "a02_s03_e02_skeleton3D.npz").is_file()


def test_convert_msrc12_keeps_each_streams_action_points_as_frame_labels(msrc12_dir, tmp_path, capsys):
    from tabow.streamer.clip import load_clip
    from tabow.streamer.datasets import load_msrc12

    assert main(["convert", "msrc12", "--data", str(msrc12_dir), "--subjects", "p02", "--out", str(tmp_path)]) == 0
    streams = load_msrc12(msrc12_dir, persons=[2])
    assert capsys.readouterr().out.startswith(f"wrote {len(streams)} clips")
    stream = streams[0]
    clip = load_clip(next(tmp_path.rglob(f"{Path(stream.clip.source).name.split('.')[0]}.npz")))
    assert clip.is_recording and clip.subject == "p02"
    # Each action point's frame, and only the frames of the instances around them, name the gesture.
    labelled = clip.frame_labels == stream.clip.label
    assert set(clip.frame_labels) == {"", stream.clip.label}
    for point in stream.action_points:
        assert labelled[np.searchsorted(stream.times, point.time_s)]
    assert labelled.sum() <= len(stream.action_points) * 1.5 * stream.clip.fps + len(stream.action_points)
    with pytest.raises(SystemExit, match="no MSRC-12 streams in .* of persons p99; its persons are p01, p02"):
        main(["convert", "msrc12", "--data", str(msrc12_dir), "--subjects", "p99", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="subjects are its persons p01 … p30, not 2"):
        main(["convert", "msrc12", "--data", str(msrc12_dir), "--subjects", "2", "--out", str(tmp_path)])


def test_train_msrc12_trains_the_evaluations_model_and_serves_background_as_no_action(msrc12_dir, tmp_path,
                                                                                       capsys):
    from tabow.streamer.datasets import load_msrc12
    from tabow.tools import msrc12_eval
    from tabow.tools.msrc12_config import Msrc12Config
    from tabow.tools.msrc12_eval import BACKGROUND
    from tabow.tools.stream_eval import replay
    from tabow.tools.training import train_bundle

    model = tmp_path / "msrc12.npz"
    main(["train", "msrc12", "--data", str(msrc12_dir), "--subjects", "p01", "--out", str(model),
          "--dnpdl-atoms", "10"])
    trained = ModelBundle.load(model)
    assert BACKGROUND in trained.classes and len(trained.classes) == 13
    assert trained.null_classes == (BACKGROUND,) and trained.window_lengths_s == (1.0,) and trained.n_words == 64
    assert trained.featurizer.get_params()["velocity_span_s"] == 0.2
    assert trained.classifier.dictionary.shape[1] <= 13 * 10
    # What a fold of the evaluation trains on the same persons, its threshold left to the fold's choice.
    config = Msrc12Config()
    clips = msrc12_eval.msrc12_training_clips(load_msrc12(msrc12_dir, persons=[1]), config, 300)
    fold = train_bundle(clips, msrc12_eval.msrc12_train_config(config, calibrate_null=False, n_atoms=10,
                                                               features=config.feature_candidates()[0]))
    np.testing.assert_array_equal(trained.classifier.dictionary, fold.classifier.dictionary)
    assert trained.still_threshold == msrc12_eval.gesture_still_threshold(fold, clips, config.still_quantile)
    printed = capsys.readouterr().out
    assert "no action also when it names background" in printed
    # The threshold said is the one the server applies, the serving settings', and none is calibrated in
    # its place: no server would apply it.
    assert "no action below: null threshold 0.25 (the serving settings'), stillness" in printed
    assert trained.null_threshold is None
    assert trained.serving == msrc12_eval.MSRC12_SERVING and "served with 30 FISTA steps, neighbour veto on" in printed
    stream = load_msrc12(msrc12_dir, persons=[2])[0]
    decisions = replay(trained, stream.clip, stream="p2")
    assert any(d.scores[0][0] == BACKGROUND for d in decisions)
    assert not any(BACKGROUND in (d.label, d.raw_label) for d in decisions)
    assert any(d.label == stream.clip.label for d in decisions)


def test_demo_runs_end_to_end_without_data():
    result = _run("demo", "--segments", "3", "--speed", "4")
    assert result.returncode == 0, result.stderr
    assert "decisions" in result.stdout and "name the true action" in result.stdout
    # The server's share of the latency, not a frame's trip from the source: it says which.
    assert re.search(r"median latency in the server \d+\.\d ms \(its latency_ms: frame read → result sent\)",
                     result.stdout)
    correct, total = (int(x) for x in result.stdout.split("during actions ")[1].split(" ")[0].split("/"))
    assert total > 0 and correct / total > 0.5
    # The demo scores the decisions the server made: the end at the stream's end is none of them.
    scored = re.search(r"(\d+) decisions, \d+ segments", result.stdout)
    assert scored and f"decisions {scored.group(1)}" in re.search(r"health: .*", result.stdout).group(0)


def test_demo_serves_a_codebook_whose_windows_exceed_the_default_window_memory_limit():
    from tabow.engine.limits import ServerLimits, window_bytes
    from tabow.tools.demo import demo_train_config

    words = 800
    assert window_bytes(words, demo_train_config(words).window_lengths_s, 30.0) > ServerLimits.max_window_bytes
    result = _run("demo", "--words", str(words), "--segments", "2", "--speed", "8")
    assert result.returncode == 0, result.stderr
    assert "health: frames" in result.stdout and ", invalid 0," in result.stdout
    assert int(result.stdout.split(", decisions ")[1].split()[0]) > 0


def test_demo_with_more_words_than_its_frames_is_one_line_and_status_2():
    result = _run("demo", "--words", "100000", "--segments", "2", "--speed", "0")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert re.fullmatch(r"tabow demo: n_words must be in \[1, \d+\] \(n_samples = \d+\), got 100000\n", result.stderr)


def test_ctrl_c_while_the_demo_streams_ends_the_stream_and_still_summarises_it():
    demo = subprocess.Popen([sys.executable, "-m", "tabow.tools.cli", "demo", "--speed", "1"], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        for line in demo.stdout:
            if "t=" in line:  # the first result printed: streaming through the server
                break
        os.killpg(demo.pid, signal.SIGINT)  # as a terminal's Ctrl-C reaches the whole process group
        out, err = demo.communicate(timeout=30)
    finally:
        demo.kill()
    assert demo.returncode == 130, err  # as every command stopped by Ctrl-C
    assert "stopped: the stream ends here" in out and "decisions name the true action" in out
    assert "Traceback" not in err
    # The end sent as the stream stopped early is no decision either.
    scored = re.search(r"(\d+) decisions, \d+ segments", out)
    assert scored and f"decisions {scored.group(1)}" in re.search(r"health: .*", out).group(0)


def test_the_demo_stops_quietly_when_the_reader_of_its_output_goes_away():
    demo = subprocess.Popen([sys.executable, "-m", "tabow.tools.cli", "demo", "--speed", "1"], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        for line in demo.stdout:
            if "t=" in line:  # a result printed by the listener thread: `tabow demo | head` stops here
                break
        demo.stdout.close()
        err = demo.stderr.read()
        assert demo.wait(60) == 141  # as `tabow listen | head`: it stopped, and said nothing
    finally:
        demo.kill()
    assert "Traceback" not in err and "BrokenPipeError" not in err


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="finds the server child by /proc")
@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGKILL, -signal.SIGKILL)])
def test_bench_stopped_by_sigterm_or_killed_leaves_no_server_running(tmp_path, sig, status):
    import time

    from engine_support import small_bundle
    from test_workers import _alive as _running

    model = small_bundle().save(tmp_path / "model.npz")
    bench = subprocess.Popen([sys.executable, "-m", "tabow.tools.cli", "bench", "soak", "--minutes", "5", "--streams",
                              "1", "--hz", "30", "--model", str(model)], stderr=subprocess.PIPE, text=True)
    server = None
    try:
        children = Path(f"/proc/{bench.pid}/task/{bench.pid}/children")
        deadline = time.monotonic() + 60
        while server is None or not _catches_sighup(Path(f"/proc/{server}/status").read_text()):  # serving
            assert time.monotonic() < deadline and bench.poll() is None, bench.stderr.read()
            server = next(iter(children.read_text().split()), None)
            time.sleep(0.05)
        # SIGTERM, as timeout, CI and docker stop send it, runs Ctrl-C's clean-up; SIGKILL leaves Linux's
        # death signal, the child's backstop.
        bench.send_signal(sig)
        assert bench.wait(60) == status
        deadline = time.monotonic() + 30
        while _running(int(server)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _running(int(server))
    finally:
        bench.kill()
        if server is not None and _running(int(server)):
            os.kill(int(server), signal.SIGKILL)
    if sig == signal.SIGTERM:
        assert bench.stderr.read().endswith("tabow bench: terminated\n")


def test_a_stop_says_in_the_exit_status_whether_a_person_or_a_supervisor_stopped_the_command():
    from tabow.tools.stop_request import StopRequest

    statuses = {}
    for signals in ([], [signal.SIGINT], [signal.SIGHUP], [signal.SIGTERM], [signal.SIGTERM, signal.SIGINT]):
        stop = StopRequest()
        for signum in signals:
            stop.by_signal(signum)
        statuses[tuple(s.name for s in signals)] = (stop.is_set(), stop.status(), stop.status(1))
    # Ctrl-C and a hangup exit as a shell reports a command they ended; SIGTERM, the first signal here, with
    # the status of the command's own end (0 done, 1 when record had nothing to write).
    assert statuses == {(): (False, 0, 1), ("SIGINT",): (True, 130, 130), ("SIGHUP",): (True, 129, 129),
                        ("SIGTERM",): (True, 0, 1), ("SIGTERM", "SIGINT"): (True, 0, 1)}


def _started(process: subprocess.Popen, timeout_s: float = 60.0) -> None:
    """Wait until ``process`` catches SIGHUP: a live command's stop signals are handled from then on."""
    import time

    status, deadline = Path(f"/proc/{process.pid}/status"), time.monotonic() + timeout_s
    while not _catches_sighup(status.read_text()):
        assert time.monotonic() < deadline and process.poll() is None, process.stderr.read()
        time.sleep(0.02)


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="tells a caught signal by /proc")
def test_ctrl_c_while_replay_waits_for_a_subscriber_is_an_interrupt_and_a_hangup_stops_listen():
    import zmq

    with zmq.Context() as context, context.socket(zmq.PUB) as probe:  # a port nothing listens on
        address = f"tcp://127.0.0.1:{probe.bind_to_random_port('tcp://127.0.0.1')}"
    replay = subprocess.Popen([sys.executable, "-m", "tabow.tools.cli", "replay", "generated", "--to", address,
                               "--wait-subscribers", "60"], stderr=subprocess.PIPE, text=True)
    listen = subprocess.Popen([sys.executable, "-m", "tabow.tools.cli", "listen", address], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        for process, sig in ((replay, signal.SIGINT), (listen, signal.SIGHUP)):
            _started(process)
            process.send_signal(sig)
        assert replay.wait(30) == 130 and listen.wait(30) == 0  # a listener's every stop is its normal end
    finally:
        replay.kill()
        listen.kill()
    assert replay.stderr.read() == "tabow replay: stopped before a subscriber came; nothing sent\n"
    assert "Traceback" not in listen.stderr.read()


def test_a_camera_session_stopped_by_a_hangup_ends_its_streams(monkeypatch):
    import itertools
    import time

    from tabow.streamer import depthai_source
    from tabow.streamer.protocol import EndOfStream, FrameMessage, decode
    from zmq_capture import Capture

    class Camera:
        """Stands in for a DepthAI device (none here): one person's frames, until the terminal closes."""

        counters = {"timeouts": 0, "lost": 0, "frames": 0}
        timeout_s = 2.0

        def __init__(self, **_):
            self.sent = -1

        def open(self):
            return self

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return None

        def __iter__(self):
            joints = MotionGenerator(seed=0).stream(n_segments=1).positions[0]
            for seq in itertools.count():
                if len(capture.messages) >= 5:  # heard: the session has begun
                    os.kill(os.getpid(), signal.SIGHUP)
                self.sent = seq
                yield FrameMessage("oak/0", seq, seq / 30, "kinect-v1", joints, 30.0)
                time.sleep(0.01)

        def unended(self):
            return [EndOfStream("oak/0", self.sent + 1)]

    monkeypatch.setattr(depthai_source, "DepthAISource", Camera)
    before = signal.getsignal(signal.SIGHUP)
    with Capture(eos_count=1) as capture:
        assert main(["camera", "--to", capture.endpoint]) == 129
        messages = [decode(m) for m in capture.wait()]
    assert isinstance(messages[-1], EndOfStream) and messages[-1].seq == messages[-2].seq + 1
    assert signal.getsignal(signal.SIGHUP) == before  # put back as it was


@pytest.mark.skipif(not hasattr(signal, "SIGHUP"), reason="no SIGHUP on this platform")
def test_sighup_makes_serve_read_its_model_file_again_and_a_broken_one_leaves_the_running_model(tmp_path):
    import time

    import zmq
    from engine_support import small_bundle
    from tabow.streamer.protocol import HEALTH_TOPIC
    from tabow.streamer.subscriber import ResultSubscriber

    model = small_bundle().save(tmp_path / "model.npz")
    with zmq.Context() as context, context.socket(zmq.PUB) as probe:  # two free ports, released for the server
        ports = [probe.bind_to_random_port("tcp://127.0.0.1") for _ in range(2)]
    frames, results = (f"tcp://127.0.0.1:{port}" for port in ports)
    serve = subprocess.Popen([sys.executable, "-m", "tabow.tools.cli", "serve", "--model", str(model), "--frames",
                              frames, "--results", results], text=True, stderr=subprocess.PIPE)

    def health_until(done, timeout_s=60.0):
        with ResultSubscriber(results, (HEALTH_TOPIC,)) as health:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                delivery = health.receive(timeout_ms=500)
                if delivery is not None and done(delivery.message.counters):
                    return delivery.message.counters
        raise AssertionError("no such health from the server")

    try:
        health_until(lambda counters: counters["reloads"] == 0)  # serving
        small_bundle(body_components=8, velocity_span_s=0.2).save(model)
        serve.send_signal(signal.SIGHUP)
        health_until(lambda counters: counters["reloads"] == 1)
        model.write_bytes(b"not a model")
        serve.send_signal(signal.SIGHUP)
        counters = health_until(lambda counters: counters["reloads_refused"] == 1)  # read on a thread of its own
        serve.send_signal(signal.SIGINT)
        err = serve.communicate(timeout=30)[1]
    finally:
        serve.kill()
    assert serve.returncode == 0 and "Traceback" not in err
    assert counters["reloads"] == 1 and counters["reloads_refused"] == 1
    assert "SIGHUP reloads the model" in err and f"tabow serve: {model} read again and served (" in err
    assert f"tabow serve: {model} not reloaded, the running model stays:" in err


def test_hangups_in_a_burst_serve_the_file_there_at_the_last(tmp_path, monkeypatch):
    import time

    from engine_support import small_bundle
    from tabow.engine.server import RecognitionServer
    from tabow.tools import live

    reads = []

    def slow_first_read(args):  # the first hangup's read outlasts the later ones', as a cold disk's can
        parts = serving_parts(args)
        reads.append(parts[0].null_threshold)
        time.sleep(0.5 if len(reads) == 1 else 0.0)
        return parts

    serving_parts = live.serving_parts
    monkeypatch.setattr(live, "serving_parts", slow_first_read)
    first = small_bundle()
    last = dataclasses.replace(first, null_threshold=0.123)
    path = first.save(tmp_path / "model.npz")
    args = build_parser().parse_args(["serve", "--model", str(path)])
    server = RecognitionServer(first, "tcp://127.0.0.1:*", "tcp://127.0.0.1:*", poll_ms=20)
    with server.serve_in_thread():
        reloads = live.ModelReloads(server, args)
        for k in range(8):  # a retraining script's saves, each followed by its SIGHUP
            (last if k % 2 else first).save(path)
            reloads.request()
            time.sleep(0.05)
        deadline = time.monotonic() + 30
        while server.engine.bundle.null_threshold != 0.123 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # no read still on, or queued, may put an earlier file back
        served, health = server.engine.bundle.null_threshold, server.health()
    # Reads follow one another: the first (of the first file) is served before the last, never after it.
    assert served == 0.123 and health["reloads"] == len(reads) >= 2 and health["reloads_refused"] == 0


@pytest.mark.skipif(not hasattr(signal, "SIGHUP"), reason="no SIGHUP on this platform")
def test_a_hangup_as_the_console_script_starts_a_server_is_a_reload(tmp_path):
    import time

    from engine_support import small_bundle

    model = small_bundle().save(tmp_path / "model.npz")
    # The command line's imports made to take 3 s, so a hangup is sure to come inside them.
    slow_imports = ("import importlib.abc, sys, time\n"
                    "class Slow(importlib.abc.MetaPathFinder):\n"
                    "    def find_spec(self, name, path, target=None):\n"
                    "        if name == 'tabow.tools.cli':\n"
                    "            time.sleep(3)\n"
                    "sys.meta_path.insert(0, Slow())\n"
                    "from tabow.tools.console import entry\n"
                    "sys.exit(entry())\n")
    serve = subprocess.Popen([sys.executable, "-c", slow_imports, "serve", "--model", str(model), "--frames",
                              "tcp://127.0.0.1:*", "--results", "tcp://127.0.0.1:*"], text=True,
                             stderr=subprocess.PIPE)
    try:
        # As soon as the process catches SIGHUP, or at 2 s: inside the imports, where only the console
        # script's hold can have caught it.
        status = Path(f"/proc/{serve.pid}/status")
        deadline = time.monotonic() + 2.0
        while status.exists() and time.monotonic() < deadline and not _catches_sighup(status.read_text()):
            time.sleep(0.005)
        serve.send_signal(signal.SIGHUP)
        line = _stderr_line_with(serve, "read again")
        serve.send_signal(signal.SIGINT)
        assert serve.wait(30) == 0
    finally:
        serve.kill()
    assert line.startswith(f"tabow serve: {model} read again and served (")


@pytest.mark.parametrize("command", ["replay", "serve"])
def test_ctrl_c_while_the_console_script_imports_the_command_line_is_one_line_and_status_130(command):
    # The Ctrl-C comes inside the command line's imports (numba's, llvmlite's: a second or two at every start).
    interrupted_import = ("import importlib.abc, os, signal, sys, time\n"
                          "class Interrupted(importlib.abc.MetaPathFinder):\n"
                          "    def find_spec(self, name, path, target=None):\n"
                          "        if name == 'tabow.tools.cli':\n"
                          "            os.kill(os.getpid(), signal.SIGINT)\n"
                          "            time.sleep(5)\n"
                          "sys.meta_path.insert(0, Interrupted())\n"
                          "from tabow.tools.console import entry\n"
                          "sys.exit(entry())\n")
    result = subprocess.run([sys.executable, "-c", interrupted_import, command, "generated"], capture_output=True,
                            text=True, timeout=60)
    assert (result.returncode, result.stderr) == (130, f"tabow {command}: interrupted\n")


def _catches_sighup(status: str) -> bool:
    """Whether a /proc/PID/status text says the process has a handler for SIGHUP (signal 1, the lowest bit)."""
    caught = next((line.split()[1] for line in status.splitlines() if line.startswith("SigCgt:")), "0")
    return bool(int(caught, 16) & 1)


def test_serve_on_wildcard_ports_says_which_it_bound_and_serves_there(tmp_path):
    from engine_support import small_bundle
    from tabow.streamer.protocol import HEALTH_TOPIC
    from tabow.streamer.subscriber import ResultSubscriber

    model = small_bundle().save(tmp_path / "model.npz")
    serve = subprocess.Popen([sys.executable, "-m", "tabow.tools.cli", "serve", "--model", str(model), "--frames",
                              "tcp://127.0.0.1:*", "--results", "tcp://127.0.0.1:0"], text=True, stderr=subprocess.PIPE)
    try:
        lines = iter(serve.stderr.readline, "")
        bound = next(line for line in lines if line.startswith("bound:"))
        frames, results = re.fullmatch(r"bound: frames on (tcp://127.0.0.1:\d+), results on (tcp://127.0.0.1:\d+)\n",
                                       bound).groups()
        with ResultSubscriber(results, (HEALTH_TOPIC,)) as health:
            delivery = health.receive(timeout_ms=10_000)  # a server sends health every second
        assert delivery is not None and delivery.message.counters["frames"] == 0 and frames != results
        serve.send_signal(signal.SIGINT)
        serve.communicate(timeout=30)
    finally:
        serve.kill()
    assert serve.returncode == 0


def test_demo_on_cmu_mocap6_streams_a_held_out_take(cmu_dir):
    result = _run("demo", "--data", str(cmu_dir), "--dataset", "cmu-mocap6", "--speed", "4")
    assert result.returncode == 0, result.stderr
    assert "train the other four takes" in result.stdout and "stream take 13_30" in result.stdout
    correct, total = (int(x) for x in result.stdout.split("during actions ")[1].split(" ")[0].split("/"))
    # Every frame of the take is an exercise, each of them seen in training.
    assert total > 0 and correct / total > 0.7
    assert "say no action" not in result.stdout


def test_camera_without_device_says_so():
    result = _run("camera", timeout=60)
    assert result.returncode != 0
    assert "no DepthAI device" in result.stderr


def test_camera_refuses_a_rate_the_protocol_cannot_carry_before_looking_for_a_device(capsys):
    assert main(["camera", "--fps", "5000"]) == 2
    assert "--fps 5000 is over the protocol's 1000" in capsys.readouterr().err


def test_camera_in_a_layout_without_a_default_network_asks_for_one(capsys):
    assert main(["camera", "--layout", "blazepose-33"]) == 2
    assert "tabow camera: --layout blazepose-33 needs --model-id" in capsys.readouterr().err


def test_unknown_model_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "model.npz"
    np.savez(bad, x=np.zeros(3))
    result = _run("serve", "--model", str(bad), timeout=60)
    assert result.returncode == 2
    assert "model.npz" in result.stderr and "not a tabow model bundle" in result.stderr
    assert "Traceback" not in result.stderr


def test_a_socket_error_is_one_line_naming_the_endpoint(tmp_path, capsys):
    import zmq
    from engine_support import small_bundle

    model = small_bundle().save(tmp_path / "model.npz")
    with zmq.Context() as context, context.socket(zmq.PUB) as taken:
        taken.linger = 0
        port = taken.bind_to_random_port("tcp://127.0.0.1")
        held = _run("serve", "--model", str(model), "--frames", f"tcp://127.0.0.1:{port}",
                    "--results", "tcp://127.0.0.1:*", timeout=60)
    assert held.returncode == 2 and "Traceback" not in held.stderr
    assert held.stderr.count(f"Address already in use (addr='tcp://127.0.0.1:{port}')") == 1
    assert "(another process holds it: stop that process, or give another endpoint)" in held.stderr
    assert "serving " not in held.stderr  # nothing is served: the line comes once both sockets are bound
    # A bind's host that is no interface here and does not resolve, or another machine's address.
    nowhere = _run("serve", "--model", str(model), "--frames", "tcp://nosuchhost.invalid:47555", timeout=60)
    assert nowhere.returncode == 2 and "Traceback" not in nowhere.stderr
    assert "No such device (addr='tcp://nosuchhost.invalid:47555') (its host is no interface here and resolves " \
           "to no address of this machine, if at all: a bind takes 127.0.0.1, 0.0.0.0 for" in nowhere.stderr
    assert main(["record", "tcp://192.0.2.1:47555", str(tmp_path / "r.npz")]) == 2  # TEST-NET-1: nobody's
    assert "(addr='tcp://192.0.2.1:47555') (not an address of this machine: a bind takes 127.0.0.1" \
           in capsys.readouterr().err
    malformed = _run("listen", "notanendpoint", timeout=60)
    assert malformed.returncode == 2 and "Traceback" not in malformed.stderr
    assert "'notanendpoint'" in malformed.stderr and "looks like tcp://127.0.0.1:5555" in malformed.stderr


def test_an_ipc_endpoint_a_process_is_bound_to_is_refused_as_a_port_in_use_is(tmp_path, capsys):
    import tempfile

    import zmq

    with tempfile.TemporaryDirectory(prefix="tabow-ipc-") as folder, zmq.Context() as context, \
            context.socket(zmq.SUB) as held:
        held.linger = 0
        endpoint = f"ipc://{folder}/frames"
        held.bind(endpoint)
        assert main(["record", endpoint, str(tmp_path / "r.npz")]) == 2
        assert Path(folder, "frames").exists()  # ZeroMQ had removed the first one's socket file and bound anew
    assert capsys.readouterr().err == f"tabow record: Address already in use (addr='{endpoint}'): another process " \
                                      f"is bound to {folder}/frames (another process holds it: stop that process, " \
                                      "or give another endpoint)\n"


def test_listen_skips_what_is_not_wire_protocol_v1_and_prints_the_rest():
    import time

    import msgpack
    import zmq
    from tabow.streamer.protocol import ResultMessage, encode

    good = encode(ResultMessage("cam/0", 7, 0.25, "squat", 0.8, [{"label": "squat", "score": 0.7}], (1, 7),
                                [{"clip": "c1", "label": "squat", "chi2": 0.1}], 3.0, "start"))
    still = encode(ResultMessage("cam/1", 9, 0.3, None, 0.1, [], (1, 9), [], 2.0, None, "still"))
    gone = encode(ResultMessage("cam/2", 4, 0.1, "squat", 0.0, [], (4, 4), [], 0.0, "end", ended="idle"))
    bad = [b"result.x \x01", b"result.x \x80", b"result.x " + msgpack.packb({"v": 1, "label": 3}), b"health \x90"]
    with zmq.Context() as context, context.socket(zmq.PUB) as pub:
        pub.linger = 0
        port = pub.bind_to_random_port("tcp://127.0.0.1")
        listen = subprocess.Popen([sys.executable, "-m", "tabow.tools.cli", "listen", f"tcp://127.0.0.1:{port}",
                                   "--timeout", "8"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        while listen.poll() is None:  # until the listener's timeout: it joins late, so send every 0.2 s
            for message in [*bad, good, still, gone]:
                pub.send(message)
            time.sleep(0.2)
        out, err = listen.communicate(timeout=30)
    assert listen.returncode == 0 and "Traceback" not in err
    assert "skipped a message on 'result.x' that is not wire protocol v1 (type: payload is a int" in err
    assert "(missing-field: no 'stream')" in err and "skipped a message on 'health'" in err
    assert "cam/0 seq 7 t=0.25s            squat conf 0.80 [start]" in out
    assert "cam/1 seq 9 t=0.30s        - (still) conf 0.10 latency" in out
    assert "cam/2 seq 4 t=0.10s            squat conf 0.00 [end: stream idle] latency" in out


def test_listen_says_once_when_no_server_sends_health_where_it_listens(monkeypatch, capsys):
    import zmq
    from engine_support import small_bundle
    from tabow.engine.server import RecognitionServer
    from tabow.tools import live

    monkeypatch.setattr(live, "SILENCE_HINT_S", 1.5)  # a server sends health every second
    with zmq.Context() as context, context.socket(zmq.PUB) as silent:
        silent.linger = 0
        port = silent.bind_to_random_port("tcp://127.0.0.1")
        assert main(["listen", f"tcp://127.0.0.1:{port}", "--timeout", "2.5"]) == 1
        assert main(["listen", f"tcp://127.0.0.1:{port}", "--timeout", "2.5", "--topics", "result."]) == 1
        assert main(["listen", f"tcp://127.0.0.1:{port}", "--timeout", "0.5", "--count", "3"]) == 1
    err = capsys.readouterr().err
    assert f"listening to tcp://127.0.0.1:{port} for result., health (Ctrl-C stops)" in err
    # Said once while listening, not again when the timeout comes; at a timeout before the hint, then.
    assert err.count(f"is `tabow serve --results tcp://127.0.0.1:{port}` running?") == 2
    assert err.count(f"tabow listen: nothing from tcp://127.0.0.1:{port} in 2.5 s\n") == 2
    assert f"tabow listen: 0 of 3 messages from tcp://127.0.0.1:{port} in 0.5 s; is `tabow serve" in err
    server = RecognitionServer(small_bundle(), "tcp://127.0.0.1:*", "tcp://127.0.0.1:*")
    with server.serve_in_thread():
        assert main(["listen", server.results_address, "--timeout", "2.5"]) == 0
        assert main(["listen", server.results_address, "--timeout", "5", "--count", "2"]) == 0
        assert main(["listen", server.results_address, "--timeout", "1.5", "--count", "100"]) == 1
    heard = capsys.readouterr()
    assert "health frames=0" in heard.out and "nothing from" not in heard.err
    assert re.search(r"tabow listen: \d of 100 messages from tcp://127.0.0.1:\d+ in 1.5 s\n", heard.err)


def test_eval_refuses_a_model_that_names_none_of_the_datas_classes(hdm05_dir, tmp_path):
    from engine_support import small_bundle

    model = small_bundle().save(tmp_path / "generated.npz")  # generated motion's classes, not HDM05's
    with pytest.raises(SystemExit) as refused:
        main(["eval", "hdm05", "--data", str(hdm05_dir), "--protocol", "replay", "--model", str(model)])
    assert f"the model {model} names none of the data's classes" in str(refused.value)
    assert "squat1Reps" in str(refused.value)


def test_replay_of_a_file_named_npz_that_is_not_one_is_a_clear_error(tmp_path, capsys):
    fake = tmp_path / "take.npz"
    fake.write_text("frame,x,y,z\n")
    assert main(["replay", str(fake), "--speed", "0"]) == 2
    assert f"{fake}: not an .npz archive" in capsys.readouterr().err


def test_replay_of_an_empty_source_is_refused_not_the_current_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _library_folder(tmp_path / "clips", 1, 1)
    with pytest.raises(SystemExit, match="tabow replay: the source is empty; give a file, a folder of clips or"):
        main(["replay", "", "--to", "tcp://127.0.0.1:47830", "--wait-subscribers", "0"])


def test_replay_up_of_a_source_that_is_no_c3d_is_warned_as_ignored(caplog):
    # No subscriber comes (port 47831 unbound): the warning is said before the source is played.
    assert main(["replay", "generated", "--up", "+Y", "--to", "tcp://127.0.0.1:47831", "--wait-subscribers",
                 "0.1"]) == 1
    assert "--up is a .c3d file's up axis; generated says its own: ignored" in caplog.text


def test_a_file_a_command_cannot_write_is_one_line_naming_it(tmp_path, capsys):
    not_a_folder = tmp_path / "afile"
    not_a_folder.write_text("")
    assert main(["keys", str(not_a_folder / "keys")]) == 2
    assert f"Not a directory: '{not_a_folder / 'keys'}" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["replay", "demo"])
@pytest.mark.parametrize("speed", ["-1", "nan", "fast", "1e-300"])
def test_a_replay_speed_not_0_or_a_finite_number_a_frame_can_wait_for_is_refused(command, speed, capsys):
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args([command, *(["generated"] if command == "replay" else []), "--speed", speed])
    assert refused.value.code == 2 and "replay speed must be" in capsys.readouterr().err


@pytest.mark.parametrize("argv, says", [
    (["msr-action3d", "--data", "/nonexistent", "--protocol", "cross-actor"],
     "unknown protocol 'cross-actor'; it takes one of as-cross-subject, cross-subject"),
    (["msrc12", "--data", "/nonexistent", "--protocol", "random"], "unknown protocol 'random'; it takes no --protocol"),
    (["cmu-mocap6"], "give --data DIR"),
])
def test_eval_refuses_a_protocol_the_dataset_lacks_or_no_data_before_reading_anything(argv, says):
    with pytest.raises(SystemExit) as refused:
        main(["eval", *argv])
    assert says in str(refused.value)


def test_dnpdl_atoms_that_would_overfill_a_dictionary_are_refused_before_any_training(tmp_path, capsys):
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args(["train", "clips", "--data", ".", "--out", "m.npz", "--dnpdl-atoms", "100000"])
    assert refused.value.code == 2 and "100000 atoms per class is over the 2,048" in capsys.readouterr().err
    folder = _library_folder(tmp_path / "clips", 3, 3)  # 7 classes
    with pytest.raises(SystemExit) as refused:
        main(["train", "clips", "--data", str(folder), "--out", str(tmp_path / "m.npz"), "--dnpdl-atoms", "1000"])
    assert str(refused.value) == ("tabow train clips: --dnpdl-atoms 1000 x 7 classes = 7,000 atoms, over the 4,096 "
                                  "a DNP-DL dictionary may hold (its memory grows with their square); give at most 585")
    assert "features:" not in capsys.readouterr().err and not (tmp_path / "m.npz").exists()
    # Continuous recordings too, whose own label is '': their classes are their label segments'.
    takes = tmp_path / "takes"
    takes.mkdir()
    for seed in (1, 2):
        save_clip(takes / f"take{seed}.npz",
                  MotionGenerator("kinect-v1", fps=30.0, seed=seed).stream(["squat", "punch", "wave-right"]))
    with pytest.raises(SystemExit, match=r"tabow train clips: --dnpdl-atoms 2048 x 3 classes = 6,144 atoms"):
        main(["train", "clips", "--data", str(takes), "--out", str(tmp_path / "m.npz"), "--dnpdl-atoms", "2048"])
    assert "features:" not in capsys.readouterr().err
    with pytest.raises(SystemExit, match="--dnpdl-atoms 400 x 13 classes = 5,200 atoms"):
        main(["eval", "msrc12", "--data", str(tmp_path / "nowhere"), "--dnpdl-atoms", "400"])


@pytest.mark.parametrize("argv, says", [
    (["train", "msr-action3d", "--velocity-span", "1.5", "--out", "m.npz"],
     "tabow train msr-action3d: --velocity-span 1.5 s is longer than the shortest window, 1 s (--windows 1 2 3, the "
     "default here): the velocity would difference frames no window holds together; give --velocity-span at most 1 "
     "or longer --windows"),
    (["train", "cmu-mocap6", "--windows", "0.1", "--out", "m.npz"],
     "--velocity-span 0.2 s (the default here) is longer than the shortest window, 0.1 s (--windows 0.1)"),
    (["eval", "msrc12", "--velocity-span", "5"], "tabow eval msrc12: --velocity-span 5 s is longer"),
    (["eval", "cmu-mocap6", "--velocity-span", "0", "0.6"], "--velocity-span 0.6 s is longer than the shortest "
                                                            "window, 0.5 s (--windows 0.5 1, the default here)"),
    (["eval", "hdm05", "--protocol", "replay", "--windows", "0.1", "1"],
     "the 0.2 s velocity span of its member model is longer than the shortest window, 0.1 s"),
])
def test_a_velocity_span_longer_than_the_shortest_window_is_refused_before_any_data_is_read(argv, says, tmp_path):
    with pytest.raises(SystemExit) as refused:
        main([*argv[:2], "--data", str(tmp_path / "missing"), *argv[2:]])
    assert says in str(refused.value)


@pytest.mark.parametrize("flags, says", [(["--data", "/nonexistent"], "--data shapes"),
                                         (["--random-state", "5"], "--random-state shapes"),
                                         (["--data", "d", "--random-state", "5"], "--data and --random-state shape")])
def test_eval_stream_with_a_model_refuses_the_flags_it_would_not_read(flags, says, tmp_path):
    with pytest.raises(SystemExit) as refused:
        main(["eval", "stream", "--model", "m.npz", "--streams", str(tmp_path), *flags])
    assert says in str(refused.value) and "--model m.npz is trained already" in str(refused.value)


@pytest.mark.parametrize("preset, sleeps", [(None, True), ("ACTIVE", False)])
def test_openmp_threads_sleep_when_idle_unless_the_caller_says_otherwise(preset, sleeps):
    # libgomp reports the spin count it took from the environment when scikit-learn loads it (0: idle
    # threads sleep at once): the tools package must set the policy before any tool imports scikit-learn.
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env["OMP_DISPLAY_ENV"] = "VERBOSE"
    if preset:
        env["OMP_WAIT_POLICY"] = preset
    result = subprocess.run([sys.executable, "-c", "import tabow.tools.cli, sklearn.cluster"], capture_output=True,
                            text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr
    assert ("GOMP_SPINCOUNT = '0'" in result.stderr) == sleeps, result.stderr


def test_eval_codebook_blocks_flag_names_the_evaluation_values():
    from tabow.tools import cli, evaluation

    assert cli.CODEBOOK_BLOCKS == evaluation.CODEBOOK_BLOCKS
    parse = build_parser().parse_args
    assert codebook_blocks(parse(["eval", "msr-action3d"])) == ("off", "feature", "derivative")  # per set
    assert codebook_blocks(parse(["eval", "hdm05"])) == ("off",)
    assert codebook_blocks(parse(["eval", "msr-action3d", "--codebook-blocks", "derivative"])) == ("derivative",)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["eval", "msr-action3d", "--codebook-blocks", "joint"])


def test_eval_config_holds_each_datasets_defaults_and_the_flags_over_them():
    parse = build_parser().parse_args
    msr = eval_config(parse(["eval", "msr-action3d"]))
    assert (msr.codebooks_grid, msr.pyramid_grid) == ((8,), (False, True))
    assert msr.codebook_blocks_grid == ("off", "feature", "derivative")
    assert msr.frame_options == {"heading_components": 8, "acceleration": True}
    hdm = eval_config(parse(["eval", "hdm05", "--dnpdl-taus", "0.01", "--words", "16", "32"]))
    assert (hdm.codebooks_grid, hdm.pyramid_grid, hdm.frame_options) == ((1, 8), (False,), {})
    assert (hdm.dnpdl_tau_grid, hdm.word_grid) == ((0.01,), (16, 32))
    assert (msr.speed_factors, msr.mirror_train) == ((), False)
    augmented = eval_config(parse(["eval", "msr-action3d", "--speed-train", "0.8", "1.25", "--mirror-train"]))
    assert (augmented.speed_factors, augmented.mirror_train) == ((0.8, 1.25), True)
    for bad in ("0", "-1", "nan"):
        with pytest.raises(SystemExit):
            parse(["eval", "msr-action3d", "--speed-train", bad])
    assert not msr.cv_refit and not hdm.cv_refit
    assert eval_config(parse(["eval", "hdm05", "--cv-refit", "--cv-folds", "5"])).cv_refit
    assert (msr.cv_repeats, eval_config(parse(["eval", "msr-action3d", "--cv-repeats", "2"])).cv_repeats) == (1, 2)
    reseeded = eval_config(parse(["eval", "msr-action3d", "--random-state", "1"]))
    assert (msr.random_state, reseeded.random_state) == (0, 1)
    assert eval_config(parse(["eval", "hdm05", "--codebooks", "4"])).codebooks_grid == (4,)
    with pytest.raises(SystemExit):
        parse(["eval", "hdm05", "--codebooks", "0"])


@pytest.mark.parametrize("flags, veto, power, steps, floor, lengths", [
    ((), False, 1.0, 8, 0.0, 0.0), (("--neighbor-veto",), True, 1.0, 8, 0.0, 0.0),
    (("--concentration-power", "0"), False, 0.0, 8, 0.0, 0.0), (("--code-iter", "30"), False, 1.0, 30, 0.0, 0.0),
    (("--min-joint-confidence", "0.4"), False, 1.0, 8, 0.4, 0.0),
    (("--window-length-power", "2"), False, 1.0, 8, 0.0, 2.0)])
def test_serve_hands_the_veto_concentration_power_fista_steps_and_confidence_floor_to_every_stream(
        tmp_path, flags, veto, power, steps, floor, lengths):
    from engine_support import small_bundle
    from tabow.streamer.protocol import FrameMessage
    from tabow.tools.live import make_server

    model = small_bundle().save(tmp_path / "model.npz")
    server = make_server(build_parser().parse_args(["serve", "--model", str(model), *flags]))
    clip = MotionGenerator("kinect-v1", seed=5).clip("squat")
    server.engine.process(FrameMessage("cam/0", 0, 0.0, clip.layout, clip.positions[0], clip.fps), now=0.0)
    assert server.engine.streams["cam/0"].neighbor_veto is veto
    assert server.engine.streams["cam/0"].concentration_power == power
    assert server.engine.streams["cam/0"].code_iter == steps
    assert server.engine.streams["cam/0"].min_joint_confidence == floor
    assert server.engine.streams["cam/0"].window_length_power == lengths


def test_serve_null_threshold_replaces_the_models_own(tmp_path):
    from engine_support import small_bundle
    from tabow.streamer.protocol import FrameMessage
    from tabow.tools.live import make_server

    model = small_bundle().save(tmp_path / "model.npz")
    clip = MotionGenerator("kinect-v1", seed=5).clip("squat")
    raw = {}
    for flags in ((), ("--null-threshold", "0"), ("--null-threshold", "1")):  # no confidence is over 1
        server = make_server(build_parser().parse_args(["serve", "--model", str(model), *flags]))
        raw[flags] = [d.raw_label for d in (server.engine.process(
            FrameMessage("cam/0", k, k / clip.fps, clip.layout, p, clip.fps), now=0.0)
            for k, p in enumerate(clip.positions)) if d is not None]
    calibrated, never, always = raw.values()
    assert None not in never and set(always) == {None}
    assert len(calibrated) == len(never) > 1


def test_serving_at_another_concentration_power_with_the_calibrated_threshold_is_warned_of(tmp_path, capsys):
    from engine_support import small_bundle
    from tabow.tools.live import serving_parts

    model = small_bundle(null_threshold=0.05).save(tmp_path / "model.npz")
    said = {}
    for flags in (("--concentration-power", "0"), ("--concentration-power", "0", "--null-threshold", "0.2"),
                  ("--concentration-power", "1"), ()):
        serving_parts(build_parser().parse_args(["serve", "--model", str(model), *flags]))
        said[flags] = capsys.readouterr().err
    zero, own, one, default = said.values()
    assert zero == (f"tabow serve: {model}: the null threshold 0.05 was calibrated at concentration power 1; at "
                    "power 0 confidences are larger, so it rejects fewer decisions than calibrated (give it a "
                    "threshold of its own with --null-threshold, as tabow eval msrc12 chooses one)\n")
    assert own == one == default == ""


def test_serve_still_threshold_replaces_the_models_own(tmp_path):
    from dataclasses import replace

    from engine_support import small_bundle
    from tabow.streamer.protocol import FrameMessage
    from tabow.tools.live import make_server

    model = replace(small_bundle(null_threshold=0.0), still_threshold=1e-9).save(tmp_path / "model.npz")
    clip = MotionGenerator("kinect-v1", seed=5).clip("squat")
    raw = {}
    for flags in ((), ("--still-threshold", "0"), ("--still-threshold", "1e9")):
        server = make_server(build_parser().parse_args(["serve", "--model", str(model), *flags]))
        raw[flags] = [d for d in (server.engine.process(
            FrameMessage("cam/0", k, k / clip.fps, clip.layout, p, clip.fps), now=0.0)
            for k, p in enumerate(clip.positions)) if d is not None]
    own, never, always = raw.values()
    assert server.engine.bundle.still_threshold == 1e9
    assert not any(d.still for d in own + never) and None not in [d.raw_label for d in own + never]
    # Once the shortest window is full, every decision of the huge threshold is still.
    full = [d for d in always if d.seq >= round(clip.fps)]
    assert full and all(d.still and d.raw_label is None for d in full)


@pytest.mark.parametrize("flag, what", [("--null-threshold", "null threshold"),
                                        ("--still-threshold", "stillness threshold"),
                                        ("--concentration-power", "concentration power"),
                                        ("--window-length-power", "window length power")])
@pytest.mark.parametrize("value", ["-0.1", "nan", "inf", "high"])
def test_serve_refuses_a_threshold_or_power_that_is_not_a_finite_number_from_zero(flag, what, value, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["serve", "--model", "m.npz", flag, value])
    assert f"{what} must be" in capsys.readouterr().err


def test_serve_refuses_a_null_threshold_over_one_which_no_confidence_reaches(capsys):
    assert build_parser().parse_args(["serve", "--model", "m.npz", "--null-threshold", "1"]).null_threshold == 1.0
    with pytest.raises(SystemExit):
        build_parser().parse_args(["serve", "--model", "m.npz", "--null-threshold", "1.5"])
    assert "null threshold must be a finite number >= 0 and <= 1, got '1.5'" in capsys.readouterr().err


@pytest.mark.parametrize("command", [["serve", "--model", "m.npz", "--min-joint-confidence"],
                                     ["camera", "--min-confidence"]])
@pytest.mark.parametrize("value", ["-0.1", "1.5", "nan", "sure"])
def test_serve_and_camera_refuse_a_joint_confidence_floor_outside_zero_to_one(command, value, capsys):
    assert getattr(build_parser().parse_args([*command, "0.5"]), command[-1][2:].replace("-", "_")) == 0.5
    with pytest.raises(SystemExit):
        build_parser().parse_args([*command, value])
    assert "joint confidence must be" in capsys.readouterr().err


def test_serve_decision_rate_sets_every_streams_hop(tmp_path):
    from engine_support import small_bundle
    from tabow.streamer.protocol import FrameMessage
    from tabow.tools.live import make_server

    model = small_bundle().save(tmp_path / "model.npz")
    clip = MotionGenerator("kinect-v1", seed=5).clip("squat")
    for flags, hop in (((), 3), (("--decision-rate", "30"), 1), (("--decision-rate", "7.5"), 4)):
        server = make_server(build_parser().parse_args(["serve", "--model", str(model), *flags]))
        server.engine.process(FrameMessage("cam/0", 0, 0.0, clip.layout, clip.positions[0], clip.fps), now=0.0)
        assert clip.fps == 30.0 and server.engine.streams["cam/0"].hop_ == hop


def test_serve_hysteresis_flags_set_how_many_decisions_adopt_and_drop_a_label(tmp_path):
    from engine_support import small_bundle
    from tabow.streamer.protocol import FrameMessage
    from tabow.tools.live import make_server

    model = small_bundle(null_threshold=0.0).save(tmp_path / "model.npz")
    clip = MotionGenerator("kinect-v1", seed=5).clip("squat")
    first_label = {}
    for flags in ((), ("--enter", "6", "--exit", "9")):
        server = make_server(build_parser().parse_args(["serve", "--model", str(model), *flags]))
        decided = [d for d in (server.engine.process(FrameMessage("cam/0", k, k / clip.fps, clip.layout, p,
                                                                  clip.fps), now=0.0)
                               for k, p in enumerate(clip.positions)) if d is not None]
        first_label[flags] = next(k for k, d in enumerate(decided) if d.label is not None)
    # A label is adopted on the enter-th consecutive decision naming it.
    assert first_label[()] >= 1 and first_label[("--enter", "6", "--exit", "9")] >= first_label[()] + 4


def test_serve_exit_flag_sets_how_many_dissenting_decisions_drop_a_label(tmp_path):
    from engine_support import ACTIONS, FPS, small_bundle
    from tabow.streamer.protocol import FrameMessage
    from tabow.tools.live import make_server

    model = small_bundle(null_threshold=0.1).save(tmp_path / "model.npz")
    stream = MotionGenerator("kinect-v1", fps=FPS, seed=8).stream(list(ACTIONS) * 2, idle_s=(0.5, 1.0))
    decided = {}
    for exit in ("1", "9"):
        server = make_server(build_parser().parse_args(["serve", "--model", str(model), "--exit", exit]))
        decided[exit] = [d for d in (server.engine.process(FrameMessage("cam/0", k, k / stream.fps, stream.layout, p,
                                                                        stream.fps), now=0.0)
                                     for k, p in enumerate(stream.positions)) if d is not None]
    raw_none = {exit: sum(d.raw_label is None for d in ds) for exit, ds in decided.items()}
    held_none = {exit: sum(d.label is None for d in ds) for exit, ds in decided.items()}
    # The same decisions are rejected either way; only a run of 9 rejections drops the held label.
    assert raw_none["1"] == raw_none["9"] > 0
    assert held_none["1"] > held_none["9"]


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "fast"])
def test_serve_refuses_a_decision_rate_that_is_not_a_positive_finite_number(value, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["serve", "--model", "m.npz", "--decision-rate", value])
    assert "decision rate (Hz) must be" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["0", "-3", "2.5", "many", "10001"])
def test_serve_refuses_fista_steps_that_are_not_a_whole_number_from_one_to_ten_thousand(value, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["serve", "--model", "m.npz", "--code-iter", value])
    assert "--code-iter: expected a whole number" in capsys.readouterr().err


def test_serve_end_actions_reach_every_stream_and_a_class_the_model_lacks_is_refused(tmp_path, capsys):
    from engine_support import small_bundle
    from tabow.streamer.protocol import FrameMessage
    from tabow.tools.live import make_server

    model = small_bundle().save(tmp_path / "model.npz")
    clip = MotionGenerator("kinect-v1", seed=5).clip("squat")
    for flags, classes in (((), frozenset()), (("--end-actions", "squat"), frozenset({"squat"}))):
        server = make_server(build_parser().parse_args(["serve", "--model", str(model), *flags]))
        server.engine.process(FrameMessage("cam/0", 0, 0.0, clip.layout, clip.positions[0], clip.fps), now=0.0)
        assert server.engine.streams["cam/0"].end_actions == classes
    assert main(["serve", "--model", str(model), "--end-actions", "Bow"]) == 2
    assert "end_actions ['Bow'] are not classes of the model" in capsys.readouterr().err


def test_serve_leans_each_stream_on_its_context(tmp_path):
    from engine_support import small_bundle
    from tabow.streamer.protocol import FrameMessage
    from tabow.tools.live import make_server

    model = small_bundle().save(tmp_path / "model.npz")
    clip = MotionGenerator("kinect-v1", seed=5).clip("squat")
    decided = {}
    for flags in ((), ("--context", "10", "0.5")):
        server = make_server(build_parser().parse_args(["serve", "--model", str(model), *flags]))
        decided[flags] = [d for d in (server.engine.process(FrameMessage("cam/0", k, k / clip.fps, clip.layout, p,
                                                                         clip.fps), now=0.0)
                                      for k, p in enumerate(clip.positions)) if d is not None]
    plain, leaning = decided.values()
    assert len(plain) == len(leaning) > 1
    assert [d.evidence for d in plain] == [d.evidence for d in leaning]
    # The first decision has no past; later ones mix it in.
    assert plain[0].scores == leaning[0].scores and [d.scores for d in plain[1:]] != [d.scores for d in leaning[1:]]


def test_serve_decides_with_its_ensemble_members(tmp_path):
    from engine_support import small_bundle
    from tabow.streamer.protocol import FrameMessage
    from tabow.tools.live import make_server

    model = small_bundle().save(tmp_path / "model.npz")
    member = small_bundle(body_components=4, velocity_span_s=0.2).save(tmp_path / "member.npz")
    clip = MotionGenerator("kinect-v1", seed=5).clip("squat")
    confidences = []
    for flags in ((), ("--member", str(member))):
        server = make_server(build_parser().parse_args(["serve", "--model", str(model), *flags]))
        decided = [server.engine.process(FrameMessage("cam/0", k, k / clip.fps, clip.layout, p, clip.fps), now=0.0)
                   for k, p in enumerate(clip.positions)]
        confidences.append([d.confidence for d in decided if d is not None])
    assert len(confidences[0]) == len(confidences[1]) > 0 and confidences[0] != confidences[1]


def test_serve_says_a_member_whose_serving_settings_are_not_the_models_is_served_with_the_models(tmp_path,
                                                                                                capsys):
    from engine_support import small_bundle
    from tabow.tools.live import serving_parts

    model = small_bundle().save(tmp_path / "model.npz")
    member = dataclasses.replace(small_bundle(), serving=ServingSettings(decision_rate_hz=30.0))
    member.save(tmp_path / "member.npz")
    serving_parts(build_parser().parse_args(["serve", "--model", str(model), "--member", str(tmp_path / "member.npz")]))
    assert capsys.readouterr().err == (f"tabow serve: {tmp_path / 'member.npz'}: its serving settings (30 decisions/s) "
                                       f"are not {model}'s (none); an ensemble is served with the main model's\n")


def test_serve_names_the_member_whose_classes_are_not_the_models_at_start_up_and_in_a_reload(tmp_path, capsys,
                                                                                            caplog):
    import time

    from engine_support import small_bundle
    from tabow.engine.server import RecognitionServer
    from tabow.tools import live

    model = small_bundle()
    path = model.save(tmp_path / "model.npz")
    classes = model.classifier.classes[::-1].copy()
    member = dataclasses.replace(model, classifier=dataclasses.replace(model.classifier, classes=classes))
    member_path = member.save(tmp_path / "member.npz")
    mismatch = (f"--member {member_path} has classes {[str(c) for c in classes]} and layout 'kinect-v1'; {path} has "
                f"{[str(c) for c in model.classes]} and 'kinect-v1'")
    # The engine alone can only count: "ensemble member 0 has classes ...", naming no file.
    assert main(["serve", "--model", str(path), "--member", str(member_path)]) == 2
    assert capsys.readouterr().err == f"tabow serve: {mismatch}\n"
    args = build_parser().parse_args(["serve", "--model", str(path), "--member", str(member_path)])
    server = RecognitionServer(model, "tcp://127.0.0.1:*", "tcp://127.0.0.1:*", poll_ms=20)
    with server.serve_in_thread(), caplog.at_level("INFO", logger="tabow.engine.server"):
        live.ModelReloads(server, args).request()
        deadline = time.monotonic() + 30
        while server.health()["reloads_refused"] == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
    assert server.health()["reloads_refused"] == 1 and server.engine.bundle is model
    assert f"tabow serve: {path} not reloaded, the running model stays: {mismatch}" in capsys.readouterr().err
    assert f"reload refused, the running model stays: {mismatch}" in caplog.text


def test_serve_says_a_clip_or_a_recording_given_for_its_model_is_one(tmp_path, capsys):
    save_clip(tmp_path / "take.npz", MotionGenerator("kinect-v1", seed=2).clip("squat"))
    assert main(["serve", "--model", str(tmp_path / "take.npz")]) == 2
    assert capsys.readouterr().err == (f"tabow serve: {tmp_path / 'take.npz'}: a clip file, not a model bundle "
                                       "(tabow replay plays it; tabow train makes a model of clips)\n")


def test_inspect_shows_a_malformed_training_summary_as_such_and_its_json_stays_json(tmp_path, capsys):
    from engine_support import small_bundle

    plain = small_bundle().save(tmp_path / "plain.npz")
    cases = {"data.npz": {"training_data": "x"}, "subjects.npz": {"training_data": {"clips": 4, "subjects": 5}},
             "seconds.npz": {"timings": {"total_s": "1s"}}, "timings.npz": {"timings": 5},
             "nan.npz": {"training_data": {"clips": float("inf")}, "timings": {"total_s": float("nan")}}}
    for name, extra in cases.items():
        dataclasses.replace(small_bundle(), metadata=extra).save(tmp_path / name)
    files = [str(tmp_path / name) for name in cases]
    # Each had been a traceback ending the batch, or NaN in --json output, which JSON readers refuse.
    assert main(["inspect", *files, str(plain)]) == 0
    text = capsys.readouterr().out
    for line in ("training summary malformed: training_data is 'x', not an object",
                 "trained on 4 clips of subjects (unnamed)\n  training summary malformed: training_data.subjects is 5, "
                 "not a list of names", "training summary malformed: timings.total_s is '1s', not seconds",
                 "training summary malformed: timings is 5, not an object", f"{plain}: tabow-model 1"):
        assert line in text
    assert main(["inspect", "--json", *files]) == 0

    def no_constant(name):
        raise AssertionError(f"{name} in JSON output")

    infos = [json.loads(line, parse_constant=no_constant) for line in capsys.readouterr().out.splitlines()]
    assert infos[-1]["training"] == {"clips": None, "windows": None, "subjects": None, "total_s": None,
                                     "malformed": ["training_data.clips is inf, not a count",
                                                   "timings.total_s is nan, not seconds"]}


def test_serve_takes_the_models_serving_settings_unless_its_flags_say_otherwise(tmp_path):
    from dataclasses import replace

    from engine_support import ACTIONS, FPS, small_bundle
    from tabow.streamer.protocol import FrameMessage
    from tabow.tools.live import make_server

    plain = small_bundle(null_threshold=0.1)
    settings = ServingSettings(decision_rate_hz=15.0, enter=1, exit=6, code_iter=30, neighbor_veto=True,
                               concentration_power=0.0, null_threshold=0.05)
    served = replace(plain, serving=settings).save(tmp_path / "served.npz")
    plain = plain.save(tmp_path / "plain.npz")
    stream = MotionGenerator("kinect-v1", fps=FPS, seed=8).stream(list(ACTIONS), idle_s=(0.5, 1.0))

    def decisions(model, *flags):
        server = make_server(build_parser().parse_args(["serve", "--model", str(model), *flags]))
        return [(d.seq, d.label, d.raw_label, d.confidence) for d in (
            server.engine.process(FrameMessage("cam/0", k, k / stream.fps, stream.layout, p, stream.fps), now=0.0)
            for k, p in enumerate(stream.positions)) if d is not None]

    as_flags = ["--decision-rate", "15", "--enter", "1", "--exit", "6", "--code-iter", "30", "--neighbor-veto",
                "--concentration-power", "0", "--null-threshold", "0.05"]
    adopted = decisions(served)
    assert adopted == decisions(plain, *as_flags) != decisions(plain)
    # 15 decisions a second of a 30 fps stream: one every other frame.
    assert {b[0] - a[0] for a, b in zip(adopted, adopted[1:])} == {2}
    overridden = ["--decision-rate", "10", "--exit", "3", "--no-neighbor-veto", "--null-threshold", "0"]
    assert decisions(served, *overridden) == decisions(plain, *as_flags, *overridden) != adopted


def test_inspect_says_what_a_bundle_holds_and_how_it_will_be_served(tmp_path, capsys):
    from dataclasses import replace

    from engine_support import small_bundle

    bundle = small_bundle(null_threshold=0.1)
    served = replace(bundle, serving=ServingSettings(decision_rate_hz=30.0, enter=1)).save(tmp_path / "served.npz")
    plain = bundle.save(tmp_path / "plain.npz")
    assert main(["inspect", str(served), str(plain)]) == 0
    text = capsys.readouterr().out
    assert f"{served}: tabow-model 1, input layout kinect-v1" in text
    assert f"{len(bundle.classes)} classes: {', '.join(bundle.classes)}" in text
    assert "serving settings: 30 decisions/s, enter 1\n" in text
    assert "serving settings: none (the engine's defaults)" in text and "null threshold 0.1," in text
    # What the loader's memory limit counts, so a reader can see how far below it a bundle is.
    assert re.search(r"\n  0\.\d+ MiB of arrays and atom matrices once loaded \(a bundle may take 512 MiB\)\n", text)
    assert main(["inspect", "--json", str(served)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "model" and info["serving"] == {"decision_rate_hz": 30.0, "enter": 1}
    assert 0 < info["memory_bytes"] < 2**20
    assert info["null_threshold"] == 0.1
    assert info["n_words"] == bundle.n_words and info["window_lengths_s"] == list(bundle.window_lengths_s)
    # A broken file is named, and the others are still described.
    broken = tmp_path / "broken.npz"
    broken.write_bytes(served.read_bytes()[:200])
    assert main(["inspect", str(broken), str(plain)]) == 2
    out, err = capsys.readouterr()
    assert f"tabow inspect: {broken}" in err and f"{plain}: tabow-model 1" in out


def test_inspect_says_what_a_clip_file_and_a_recording_hold(tmp_path, capsys):
    from tabow.streamer.recording import RecordedStream, Recording, save_recording

    clip = MotionGenerator("kinect-v1", fps=30.0, seed=2).stream(["squat", "punch"], idle_s=(1.0, 1.0))
    clip.valid = np.ones(clip.n_frames, bool)
    clip.valid[:3] = False
    clip.positions[10, 4] = np.nan
    clip.positions[11, 2] = 0.0  # Kinect's lost joint
    clip.positions[12] = np.nan  # every joint lost in a frame the mask keeps: lost tracking too
    save_clip(tmp_path / "take.npz", clip)
    n = 8
    stream = RecordedStream("cam/0", "coco-17", np.array([0, 1, 2, 5, 6, 7, 8, 9]), np.arange(n) / 30.0,
                            np.full(n, 30.0), np.ones((n, 17, 3), np.float32), np.ones((n, 17), np.float32),
                            np.zeros(n, bool), eos_seq=10)
    stream.joints[4] = np.nan
    order = np.stack([np.zeros(n + 1, np.int64), np.arange(n + 1)], axis=1)
    save_recording(tmp_path / "session.npz", Recording([stream], order))
    assert main(["inspect", str(tmp_path / "take.npz"), str(tmp_path / "session.npz")]) == 0
    text = capsys.readouterr().out
    assert f"take.npz: clip, layout kinect-v1, {clip.n_frames} frames at 30 fps ({clip.duration:.1f} s); no label, " \
           f"subject {clip.subject!r}\n  lost tracking in 4 frames, some joints lost in 2\n" in text
    seconds = {name: (clip.frame_labels == name).sum() / 30.0 for name in ("", "punch", "squat")}
    assert f"frame labels: (no action) {seconds['']:.1f} s, punch {seconds['punch']:.1f} s" in text
    assert "session.npz: recording of 1 stream(s)\n  cam/0: layout coco-17, 8 frames at 30 fps (0.2 s), 2 dropped, " \
           "lost tracking in 1, ended" in text
    assert main(["inspect", "--json", str(tmp_path / "take.npz")]) == 0
    assert json.loads(capsys.readouterr().out)["usable_frames"] == clip.n_frames - 4  # a few lost joints are filled
    assert main(["inspect", "--json", str(tmp_path / "session.npz")]) == 0
    assert json.loads(capsys.readouterr().out)["streams"][0]["dropped"] == 2
    # A source that started over (seq back to 0) dropped nothing: its two runs are told apart.
    restarted = dataclasses.replace(stream, seq=np.array([100, 101, 102, 103, 0, 1, 2, 3]))
    save_recording(tmp_path / "restarted.npz", Recording([restarted], order))
    assert main(["inspect", "--json", str(tmp_path / "restarted.npz")]) == 0
    summary = json.loads(capsys.readouterr().out)["streams"][0]
    assert summary["dropped"] == 0 and summary["restarts"] == 1
    save_clip(tmp_path / "empty.npz", dataclasses.replace(clip, positions=clip.positions[:0], valid=None,
                                                          frame_labels=None))
    assert main(["inspect", str(tmp_path / "empty.npz")]) == 0
    assert "0 frames at 30 fps (0.0 s)" in (text := capsys.readouterr().out)
    assert "  no frames: nothing to replay or train on" in text
    np.savez(tmp_path / "weights.npz", w=np.ones(3))
    assert main(["inspect", str(tmp_path / "weights.npz")]) == 2
    assert "weights.npz: an .npz archive that is no tabow clip, model bundle or recording" in capsys.readouterr().err


def test_replay_with_no_server_says_what_to_check(capsys):
    import zmq

    with zmq.Context() as context, context.socket(zmq.PUB) as probe:  # a port nothing listens on
        address = f"tcp://127.0.0.1:{probe.bind_to_random_port('tcp://127.0.0.1')}"
    assert main(["replay", "generated", "--to", address, "--wait-subscribers", "0.3"]) == 1
    assert f"no subscriber on {address} after 0.3 s: is `tabow serve --frames {address}` running (its frames " \
           "endpoint, not its results)? And a server with --curve-keys ignores a source without keys" \
           in capsys.readouterr().err
    # A host that does not resolve looks like no server at all to ZeroMQ, which retries in the background.
    nowhere = "tcp://nosuchhost.invalid:47555"
    assert main(["replay", "generated", "--to", nowhere, "--wait-subscribers", "0.3"]) == 1
    assert main(["listen", nowhere, "--timeout", "0.5"]) == 1
    err = capsys.readouterr().err
    assert f"tabow replay: no subscriber on {nowhere} after 0.3 s: its host nosuchhost.invalid does not resolve " \
           "here (mistyped?)\n" in err
    assert f"tabow listen: nothing from {nowhere} in 0.5 s; its host nosuchhost.invalid does not resolve here" in err


def test_replay_names_what_it_cannot_stream(tmp_path):
    from tabow.tools.live import read_dataset_file

    skeleton, unknown = tmp_path / "HDM_bd.asf", tmp_path / "take.bvh"
    for path in (skeleton, unknown):
        path.write_text("x")
    with pytest.raises(SystemExit, match="HDM_bd.asf is an Acclaim skeleton, which holds no motion"):
        read_dataset_file(skeleton)
    with pytest.raises(SystemExit, match="cannot tell the format of .*take.bvh"):
        read_dataset_file(unknown)


def test_subjects_of_clips_that_name_none_say_so(tmp_path):
    from tabow.tools.cli import load_clips

    folder = tmp_path / "clips"
    folder.mkdir()
    for k, clip in enumerate(MotionGenerator(seed=4).library(n_per_class=1, n_subjects=1)[:2]):
        save_clip(folder / f"take{k}.npz", dataclasses.replace(clip, subject=""))
    with pytest.raises(SystemExit, match=f"no clips of subjects s1 in {folder}: none of its 2 clips names a subject"):
        load_clips("clips", folder, ["s1"])


def test_a_folder_without_a_datasets_files_names_what_it_looked_for(tmp_path):
    from tabow.tools.cli import load_clips

    (tmp_path / "take.txt").write_text("not a clip")
    with pytest.raises(SystemExit, match=f"no clips found in {tmp_path}: clips reads \\*.npz clips"):
        load_clips("clips", tmp_path)
    with pytest.raises(SystemExit, match="hdm05 reads HDM_\\*.amc takes beside their HDM_<actor>.asf"):
        load_clips("hdm05", tmp_path)


def test_an_up_axis_for_files_that_say_their_own_is_reported_ignored(tmp_path, caplog):
    from tabow.tools.cli import load_clips

    folder = _library_folder(tmp_path / "clips", 1, 1)
    assert len(load_clips("clips", folder, up="+Y")) == len(load_clips("clips", folder))
    assert caplog.text.count("--up is a C3D folder's up axis; clips's files say their own: ignored") == 1


def test_demo_of_a_dataset_without_data_and_eval_stream_without_its_inputs_say_what_is_missing(tmp_path):
    with pytest.raises(SystemExit, match="tabow demo: --dataset cmu-mocap6 needs --data"):
        main(["demo", "--dataset", "cmu-mocap6"])
    with pytest.raises(SystemExit, match=r"tabow eval stream: give --streams and --train \(or --model\): "):
        main(["eval", "stream"])
    with pytest.raises(SystemExit, match="tabow eval stream: give --streams: the recordings"):
        main(["eval", "stream", "--model", str(tmp_path / "m.npz")])


def test_demo_on_a_folder_without_the_datasets_clips_says_what_it_looked_for(tmp_path):
    with pytest.raises(SystemExit, match=f"no HDM05 clips of bd, bk, dg in {tmp_path}"):
        main(["demo", "--data", str(tmp_path)])
    with pytest.raises(SystemExit, match=f"data folder {tmp_path}/absent does not exist"):
        main(["train", "clips", "--data", str(tmp_path / "absent"), "--out", str(tmp_path / "m.npz")])
    (tmp_path / "take.npz").write_bytes(b"")
    with pytest.raises(SystemExit, match=f"data folder {tmp_path}/take.npz is a file; --data takes the folder"):
        main(["train", "clips", "--data", str(tmp_path / "take.npz"), "--out", str(tmp_path / "m.npz")])


def test_the_demo_on_some_of_hdm05s_actors_names_those_it_trains_and_streams(hdm05_dir, tmp_path):
    from tabow.tools.demo import hdm05_plan

    picked = [hdm05_dir / "HDM_bd.asf", hdm05_dir / "HDM_mm.asf", *(next(hdm05_dir.glob(f"HDM_{actor}_*_120.amc"))
                                                                    for actor in ("bd", "mm"))]
    for path in picked:
        (tmp_path / path.name).symlink_to(path)
    plan = hdm05_plan(str(tmp_path), seed=0, words=None)
    assert plan.description == "HDM05: train bd (1 clips); stream 1 clips of mm"


def test_replay_plays_a_folder_of_clips_back_to_back_as_one_stream(tmp_path):
    from engine_support import small_bundle
    from tabow.streamer.protocol import EndOfStream, FrameMessage, decode
    from tabow.tools.live import replay_source
    from zmq_capture import Capture

    folder = _library_folder(tmp_path / "clips", 1, 1)
    clips = [load_clip(p) for p in sorted(folder.glob("*.npz"))]
    clips[1].valid[3] = False
    save_clip(sorted(folder.glob("*.npz"))[1], clips[1])
    with Capture(eos_count=1) as capture:
        assert main(["replay", str(folder), "--to", capture.endpoint, "--speed", "0", "--stream", "lib"]) == 0
        capture.wait()
    messages = [decode(m) for m in capture.messages]
    frames = [m for m in messages if isinstance(m, FrameMessage)]
    assert [f.seq for f in frames] == list(range(sum(c.n_frames for c in clips)))
    assert isinstance(messages[-1], EndOfStream) and {f.stream for f in frames} == {"lib"}
    np.testing.assert_array_equal(np.stack([f.joints for f in frames])[:clips[0].n_frames], clips[0].positions)
    assert np.isnan(frames[clips[0].n_frames + 3].joints).all()  # an invalid frame is sent as lost tracking
    assert [c.label for c in replay_source(str(folder), 0.0, False, "lib").clips] == [c.label for c in clips]
    model = small_bundle().save(tmp_path / "model.npz")
    with pytest.raises(SystemExit, match="model.npz is a model bundle, not a clip or recording"):
        replay_source(str(model), 0.0, False, "lib")
    save_clip(tmp_path / "empty.npz", dataclasses.replace(clips[0], positions=clips[0].positions[:0], valid=None))
    with pytest.raises(SystemExit, match="tabow replay: clip .*empty.npz has no frames"):
        replay_source(str(tmp_path / "empty.npz"), 0.0, False, "lib")
    save_clip(tmp_path / "mm.npz", dataclasses.replace(clips[0], positions=clips[0].positions * 1000))
    with pytest.raises(SystemExit, match="tabow replay: clip .*mm.npz: coordinates reach .* millimetres"):
        replay_source(str(tmp_path / "mm.npz"), 0.0, False, "lib")
    model.rename(folder / "model.npz")
    with pytest.raises(FormatError, match="model.npz: a model bundle, not a clip or recording; a clip folder holds"):
        replay_source(str(folder), 0.0, False, "lib")
    (folder / "model.npz").unlink()
    # A clip at another rate plays at its own, the stream's seq and time running on.
    save_clip(folder / "zz_fast.npz", dataclasses.replace(clips[0], fps=60.0))
    played = [m for m in replay_source(str(folder), 0.0, False, "lib") if isinstance(m, FrameMessage)]
    n = sum(c.n_frames for c in clips)
    assert [f.seq for f in played] == list(range(n + clips[0].n_frames))
    assert {f.fps for f in played[:n]} == {30.0} and {f.fps for f in played[n:]} == {60.0}
    assert played[n].t == pytest.approx(played[n - 1].t + 1 / 30) and np.all(np.diff([f.t for f in played]) > 0)
    save_clip(folder / "zz_other.npz", clips[0].in_layout("coco-17"))
    with pytest.raises(SystemExit, match=r"clips: the clips are in several layouts \(coco-17, kinect-v1\); one "
                                         "stream holds one"):
        replay_source(str(folder), 0.0, False, "lib")


def test_verbosity_is_taken_before_or_after_the_commands_name():
    from tabow.tools.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["serve", "--model", "m.npz", "-vv"]).verbose == 2
    assert parser.parse_args(["-v", "serve", "--model", "m.npz"]).verbose == 1
    assert parser.parse_args(["inspect", "m.npz"]).verbose == 0


def test_a_hangup_while_the_server_starts_is_held_for_a_reload_not_fatal():
    import time

    from tabow.tools.hangups import HeldHangups

    before = signal.getsignal(signal.SIGHUP)
    held = HeldHangups()
    os.kill(os.getpid(), signal.SIGHUP)  # the default action would end this process
    time.sleep(0.1)
    held.release()
    assert held.came and signal.getsignal(signal.SIGHUP) == before


def _stderr_line_with(process: subprocess.Popen, text: str, timeout_s: float = 60.0) -> str:
    """The first line of ``process``'s stderr that holds ``text``."""
    import time

    deadline = time.monotonic() + timeout_s
    while text not in (line := process.stderr.readline()):
        assert line, f"the command ended before it said {text!r}"
        assert time.monotonic() < deadline, f"the command did not say {text!r}"
    return line


def test_listen_stops_on_sigterm_as_on_ctrl_c():
    from test_curve import free_endpoint

    listen = subprocess.Popen([sys.executable, "-m", "tabow.tools.cli", "listen", free_endpoint()],
                              stderr=subprocess.PIPE, text=True)
    try:
        _stderr_line_with(listen, "listening to")
        listen.send_signal(signal.SIGTERM)
        assert listen.wait(10) == 0
    finally:
        listen.kill()


def _documented_eval_commands() -> list[str]:
    """Every ``tabow eval …`` the README and the docs show, in code blocks or inline code."""
    import re

    repo = Path(__file__).resolve().parents[1]
    found = []
    for path in [repo / "README.md", *sorted((repo / "docs").glob("*.md")), repo / "experiments" / "README.md"]:
        text = path.read_text()
        found += [" ".join(m.split()) for m in re.findall(r"`(tabow eval [^`]*)`", text)]
        found += [line.strip().split(" #")[0] for line in text.splitlines() if line.strip().startswith("tabow eval ")]
    return sorted(set(found))


def test_no_documented_eval_command_is_refused_for_an_option_its_protocol_does_not_read(capsys):
    import shlex

    from tabow.tools.cli import build_parser, check_eval_flags

    parser, checked = build_parser(), 0
    for command in _documented_eval_commands():
        try:
            args = parser.parse_args(shlex.split(command)[1:])
        except (SystemExit, ValueError):  # prose with placeholders (M, …, [--member M2 …]) parses as no command
            continue
        check_eval_flags(args)
        checked += 1
    capsys.readouterr()
    assert checked > 30


@pytest.mark.parametrize("argv, says", [
    (["hdm05", "--windows", "1"], "--windows is not read by this protocol"),
    (["hdm05", "--seeds", "3"], "only by hdm05 --protocol random"),
    (["msr-action3d", "--train-subjects", "s01"], "only by c3d, clips"),
    (["cmu-mocap6", "--max-streams", "1"], "only by msrc12, stream"),
    (["cmu-mocap6", "--taus", "0.1"], "only by msrc12"),
    (["stream", "--streams", "s", "--model", "m.npz", "--body-components", "8"], "is trained already"),
    (["msrc12", "--model", "m.npz", "--feature-ensemble", "1"], "is trained already"),
    (["hdm05", "--protocol", "replay", "--methods", "ta-bow+dnp-dl"], "only by c3d, clips, hdm05 (cross-actor)"),
])
def test_an_eval_option_its_protocol_does_not_read_is_refused(argv, says):
    from tabow.tools.cli import build_parser, check_eval_flags

    with pytest.raises(SystemExit, match=re.escape(says)):
        check_eval_flags(build_parser().parse_args(["eval", *argv, "--data", "d"]))


@pytest.mark.parametrize("argv", [
    ["hdm05", "--protocol", "random", "--seeds", "3", "--train-fraction", "1/2"],
    ["clips", "--train-subjects", "a", "--body-components", "8"],
    ["msrc12", "--model", "m.npz", "--null-thresholds", "0.3", "--max-streams", "4"],
    ["cmu-mocap6", "--model", "m.npz", "--code-iters", "30", "--takes", "14_14"],
    ["stream", "--train", "t", "--streams", "s", "--body-components", "8", "--null-thresholds", "0"],
    ["hdm05", "--protocol", "replay", "--windows", "1", "--words", "64"],
])
def test_an_eval_option_its_protocol_reads_is_taken(argv):
    from tabow.tools.cli import build_parser, check_eval_flags

    check_eval_flags(build_parser().parse_args(["eval", *argv, "--data", "d"]))


def test_one_performer_under_two_spellings_split_between_training_and_test_is_warned_of(tmp_path, caplog):
    from tabow.tools.cli import clip_splits

    clips = MotionGenerator(seed=4).library(n_per_class=2, n_subjects=2)
    spelt = [dataclasses.replace(c, subject="S1 ") if c.subject == "s1" and k % 4 == 2 else c
             for k, c in enumerate(clips)]
    args = build_parser().parse_args(["eval", "clips", "--data", str(tmp_path), "--train-subjects", "s1"])
    clip_splits(args, spelt)
    assert "split between training and test: 'S1 ', 's1' (one performer under two names" in caplog.text
    caplog.clear()
    clip_splits(build_parser().parse_args(["eval", "clips", "--data", str(tmp_path), "--train-subjects", "s1",
                                           "S1 "]), spelt)
    assert "split between" not in caplog.text


def test_eval_of_clips_too_short_for_its_codebook_says_so_in_a_line(tmp_path, capsys):
    folder = tmp_path / "tiny"
    folder.mkdir()
    for k, clip in enumerate(MotionGenerator(seed=4).library(n_per_class=2, n_subjects=2)):
        save_clip(folder / f"take{k}.npz", dataclasses.replace(clip, positions=clip.positions[:4], valid=None))
    with pytest.raises(SystemExit, match=r"tabow eval clips: FrameFeaturizer.fit: \d+ usable frames, need more than"):
        main(["eval", "clips", "--data", str(folder), "--train-subjects", "s1", "--methods", "bow+1nn-euclidean",
              "--words", "64", "--codebooks", "1"])


def test_plots_of_a_fraction_subset_are_files_not_folders():
    from tabow.tools.reports import _plot_stem

    assert _plot_stem("hdm05-random", "2/5") == "hdm05-random-2_5"


def test_eval_msrc12_on_two_persons_is_refused_before_any_fold_runs(msrc12_dir):
    # Each fold trains on one person, and choosing its null threshold takes a second: a fold's worker died.
    with pytest.raises(SystemExit, match=r"^tabow eval msrc12: a fold trains on 1 person\(s\) of 2 in 2 folds .*"
                                         r"give at least three --persons$"):
        main(["eval", "msrc12", "--data", str(msrc12_dir), "--persons", "1", "2", "--gestures", "1"])


def test_eval_cmu_on_takes_too_short_to_calibrate_on_says_what_to_give(cmu_dir):
    # Three 1,500-frame takes leave too few clips per class to hold some out: a traceback naming an option
    # (calibrate_null=False) no command line has.
    run = _run("eval", "cmu-mocap6", "--data", str(cmu_dir), "--takes", "13_29", "13_30", "13_31",
               "--max-frames", "1500")
    assert run.returncode == 2 and "Traceback" not in run.stderr and "calibrate_null" not in run.stderr
    assert run.stderr.splitlines()[-1] == (
        "tabow eval cmu-mocap6: a fold's null calibration: the probes named no held-out window's class right (too "
        "few clips per class?); give more takes (--takes) or longer ones (a larger --max-frames, or none)")


def test_train_help_states_the_defaults_cmu_mocap6_trains_with(capsys):
    from tabow.tools import cmu_eval

    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    cmu = cmu_eval.default_train_config()
    assert f"cmu-mocap6: {' '.join(f'{w:g}' for w in cmu.window_lengths_s)})" in text
    assert f"(default 0: off; cmu-mocap6: {cmu.body_components})" in text
    assert f"msrc12 and cmu-mocap6: {cmu.velocity_span_s:g})" in text
