"""The command line refuses, before it starts, what its command could not use: argument types and checks."""

from __future__ import annotations

import argparse
from fractions import Fraction

import numpy as np
import pytest

from tabow.tools.arguments import endpoint, msrc12_gesture, output_file, output_folder, train_fraction
from tabow.tools.cli import build_parser, main


@pytest.fixture
def afile(tmp_path):
    path = tmp_path / "afile"
    path.write_text("")
    return path


def test_an_output_file_may_be_new_or_replace_one(tmp_path, afile):
    old = tmp_path / "old.npz"
    old.write_bytes(b"")
    for path in (tmp_path / "model.npz", old):
        assert output_file(".npz")(str(path)) == str(path)


@pytest.mark.parametrize("suffix, name, says", [
    (".npz", "model", "must end in .npz: it would be written as"),
    (".npz", "missing/model.npz", "no folder to write it in"),
    (".npz", "afile/model.npz", "not a folder to write in"),
    (None, ".", "a folder, not a file to write"),
])
def test_an_output_file_needs_its_suffix_and_a_folder_it_can_be_written_in(tmp_path, afile, suffix, name, says):
    with pytest.raises(argparse.ArgumentTypeError, match=says):
        output_file(suffix)(str(tmp_path / name))


def test_an_output_replaces_a_file_of_its_own_kind_but_no_other(tmp_path):
    # What a command writes over must be what it writes: a retrained model over the served one, not a
    # model over a training clip or a recording over a model.
    clip, model, recording, other = (tmp_path / f"{name}.npz" for name in ("clip", "model", "recording", "other"))
    np.savez(clip, positions=np.zeros((2, 20, 3), np.float32))
    np.savez(model, metadata=np.str_("{}"))
    np.savez(recording, format=np.str_("tabow-recording-1"))
    np.savez(other, weights=np.ones(3))
    assert output_file(".npz", kind="model")(str(model)) == str(model)
    assert output_file(".npz", kind="recording")(str(recording)) == str(recording)
    (tmp_path / "old.json").write_text("{}")
    assert output_file(kind="report")(str(tmp_path / "old.json")) == str(tmp_path / "old.json")
    for path, kind, says in [(clip, "model", "a clip file, which this would replace with a model bundle"),
                             (model, "recording", "a model bundle, which this would replace with a recording"),
                             (other, "model", "no tabow clip, model bundle or recording, which this would"),
                             (clip, "report", "a clip file, which this would replace with a report")]:
        with pytest.raises(argparse.ArgumentTypeError, match=says) as refused:
            output_file(".npz", kind=kind)(str(path))
        assert str(path) in str(refused.value)


def test_an_output_folder_may_not_exist_yet_but_must_be_makeable(tmp_path, afile):
    assert output_folder(str(tmp_path / "plots" / "run1")) == str(tmp_path / "plots" / "run1")
    with pytest.raises(argparse.ArgumentTypeError, match="not a folder to write in"):
        output_folder(str(afile / "plots"))


@pytest.mark.parametrize("argv", [
    ["train", "hdm05", "--data", "/nonexistent", "--out", "{tmp}/missing/model.npz"],
    ["train", "hdm05", "--data", "/nonexistent", "--out", "{tmp}/model"],
    ["eval", "msrc12", "--data", "/nonexistent", "--json", "{tmp}/missing/msrc12.json"],
    ["eval", "hdm05", "--data", "/nonexistent", "--plots", "{tmp}/afile/plots"],
    ["convert", "hdm05", "--data", "/nonexistent", "--out", "{tmp}/afile/clips"],
    ["bench", "--json", "{tmp}/missing/bench.json"],
    ["record", "tcp://127.0.0.1:5555", "{tmp}/missing/take.npz"],
    ["train", "clips", "--data", "/nonexistent", "--out", "{tmp}/clip.npz"],
    ["record", "tcp://127.0.0.1:5555", "{tmp}/model.npz"],
])
def test_a_command_whose_output_cannot_be_written_is_a_usage_error(tmp_path, afile, argv, capsys):
    np.savez(tmp_path / "clip.npz", positions=np.zeros((2, 20, 3), np.float32))
    np.savez(tmp_path / "model.npz", metadata=np.str_("{}"))
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args([a.format(tmp=tmp_path) for a in argv])
    assert refused.value.code == 2 and str(tmp_path) in capsys.readouterr().err


@pytest.mark.parametrize("text, says", [("2/0", "divides by zero"), ("1", r"must be in \(0, 1\)"),
                                        ("half", r"must be in \(0, 1\), as 2/3 or 0.5, got half"),
                                        ("nan", r"must be in \(0, 1\)"), ("1/-3", r"must be in \(0, 1\)")])
def test_a_train_fraction_is_a_share_between_nothing_and_everything(text, says):
    assert train_fraction("2/3") == Fraction(2, 3) and train_fraction("0.5") == Fraction(1, 2)
    with pytest.raises(argparse.ArgumentTypeError, match=says):
        train_fraction(text)


def test_an_msrc12_gesture_is_one_of_its_twelve_numbers():
    assert [msrc12_gesture(str(g)) for g in (1, 12)] == [1, 12]
    for text in ("0", "13", "Bow"):
        with pytest.raises(argparse.ArgumentTypeError):
            msrc12_gesture(text)


@pytest.mark.parametrize("argv, says", [
    (["train", "msr-action3d", "--subjects", "1"], "no clips of subjects 1 in {data}; its subjects are s01, s02,"),
    (["train", "hdm05", "--subjects", "BD"], "no clips of actors BD in {data}; its actors are bd, bk, dg, mm, tr"),
])
def test_training_on_subjects_the_data_lacks_names_those_it_has(argv, says, msr_dir, hdm05_dir, tmp_path):
    data = {"msr-action3d": msr_dir, "hdm05": hdm05_dir}[argv[1]]
    with pytest.raises(SystemExit) as refused:
        main([*argv[:2], "--data", str(data), *argv[2:], "--out", str(tmp_path / "model.npz")])
    assert says.format(data=data) in str(refused.value)


def test_eval_refuses_an_unknown_method_before_reading_any_data():
    with pytest.raises(SystemExit, match=r"unknown methods \['bogus'\]; known: bow\+1nn-euclidean"):
        main(["eval", "hdm05", "--data", "/nonexistent", "--methods", "ta-bow+dnp-dl", "bogus"])


@pytest.mark.parametrize("argv", [
    ["train", "hdm05", "--data", "x", "--out", "{tmp}/m.npz", "--windows", "-1"],
    ["train", "hdm05", "--data", "x", "--out", "{tmp}/m.npz", "--words", "0"],
    ["train", "hdm05", "--data", "x", "--out", "{tmp}/m.npz", "--components", "0"],
    ["eval", "hdm05", "--cv-folds", "1"],
    ["eval", "msrc12", "--tolerance", "-0.5"],
    ["eval", "hdm05", "--random-state", "-1"],
    ["serve", "--model", "m.npz", "--top-k", "-1"],
    ["serve", "--model", "m.npz", "--idle", "-1"],
    ["replay", "generated", "--wait-subscribers", "-3"],
    ["record", "tcp://127.0.0.1:5555", "{tmp}/take.npz", "--duration", "0"],
    ["bench", "fuzz", "--messages", "-5"],
    ["bench", "soak", "--minutes", "-1"],
    ["bench", "--seconds", "nan"],
])
def test_a_count_duration_or_rate_out_of_range_is_a_usage_error(tmp_path, argv, capsys):
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args([a.format(tmp=tmp_path) for a in argv])
    assert refused.value.code == 2 and f"argument {argv[-2]}" in capsys.readouterr().err


@pytest.mark.parametrize("flags, says", [
    (["--context", "1", "2"], "argument --context: the weight must be in [0, 1), got 2"),
    (["--context", "0", "0.5"], "argument --context: the half-life must be > 0 seconds, got 0"),
    (["--max-window-mib", "1e-9"], "argument --max-window-mib: window memory (MiB) must be at least a byte"),
])
def test_serve_names_the_option_of_a_context_or_window_memory_the_engine_cannot_take(flags, says, capsys):
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args(["serve", "--model", "m.npz", *flags])
    assert refused.value.code == 2 and says in capsys.readouterr().err
    assert build_parser().parse_args(["serve", "--model", "m.npz", "--context", "2", "0"]).context == [2.0, 0.0]


@pytest.mark.parametrize("text", ["tcp://127.0.0.1:5555", "tcp://[::1]:5556", "tcp://127.0.0.1:*", "tcp://eth0:0",
                                  "ipc:///tmp/tabow-frames"])
def test_an_endpoint_with_its_transport_and_a_port_is_taken_as_given(text):
    assert endpoint(text) == text


@pytest.mark.parametrize("argv", [["serve", "--model", "m.npz", "--frames", "inproc://x"],
                                  ["serve", "--model", "m.npz", "--results", "inproc://x"],
                                  ["replay", "generated", "--to", "inproc://x"], ["listen", "inproc://x"],
                                  ["record", "inproc://x", "take.npz"], ["camera", "--to", "inproc://x"]])
def test_an_inproc_endpoint_no_other_process_can_reach_is_a_usage_error(argv, capsys):
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args(argv)
    assert refused.value.code == 2 and "inproc:// reaches only this process's own threads" in capsys.readouterr().err
    from tabow.streamer.endpoints import check_endpoint

    assert check_endpoint("inproc://x") == "inproc://x"  # the library's threads may share one


@pytest.mark.parametrize("argv, says", [
    (["replay", "generated", "--to", "tcp://127.0.0.1:0"], "port 0 is only for binding"),
    (["camera", "--to", "tcp://127.0.0.1:*"], "port * is only for binding"),
    (["listen", "tcp://*:5556"], "host * is only for binding"),
])
def test_a_connecting_command_refuses_a_binds_any_port_or_host(argv, says, capsys):
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args(argv)
    assert refused.value.code == 2 and says in capsys.readouterr().err


def test_record_connecting_refuses_a_binds_any_port_and_binding_takes_it(tmp_path):
    with pytest.raises(SystemExit, match=r"tcp://127.0.0.1:0: port 0 is only for binding .* with --connect"):
        main(["record", "--connect", "tcp://127.0.0.1:0", str(tmp_path / "take.npz")])
    assert build_parser().parse_args(["record", "tcp://127.0.0.1:0", str(tmp_path / "t.npz")]).endpoint.endswith(":0")


def test_a_seed_whose_codebook_seeds_numpy_cannot_take_is_a_usage_error(capsys):
    assert build_parser().parse_args(["eval", "msr-action3d", "--random-state", "2147483647"]).random_state == 2**31 - 1
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args(["eval", "msr-action3d", "--random-state", "4294967295"])
    assert refused.value.code == 2 and "argument --random-state: expected a whole number from 0 to 2,147,483,647" \
        in capsys.readouterr().err


@pytest.mark.parametrize("text, says", [
    ("127.0.0.1:5555", "names no transport: an endpoint looks like tcp://127.0.0.1:5555"),
    ("tcp://127.0.0.1", "needs a host and a port"), ("tcp://:5555", "needs a host and a port"),
    # ZeroMQ binds 99999 as 34463 (modulo 65536): a server nobody finds.
    ("tcp://127.0.0.1:99999", "the port must be 0-65535 or \\*, got '99999'"),
    ("tcp://127.0.0.1:http", "the port must be 0-65535"),
])
def test_an_endpoint_without_its_transport_or_port_is_a_usage_error(text, says):
    with pytest.raises(argparse.ArgumentTypeError, match=says):
        endpoint(text)
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args(["serve", "--model", "m.npz", "--frames", text])
    assert refused.value.code == 2
    # The library's sockets refuse it as the command line does, before any socket is made.
    from tabow.streamer.publishers import FramePublisher
    from tabow.streamer.sources import ZmqFrameSource
    from tabow.streamer.subscriber import ResultSubscriber

    for make in (lambda: FramePublisher(text, bind=True), lambda: ZmqFrameSource(text, bind=True),
                 lambda: ResultSubscriber(text)):
        with pytest.raises(ValueError, match=says):
            make()


@pytest.mark.parametrize("argv", [["replay", "generated", "--stream", "my cam"], ["camera", "--name", "front door"],
                                  ["camera", "--name", ""], ["replay", "generated", "--stream", "caméra"]])
def test_a_stream_name_topics_cannot_carry_is_a_usage_error_before_any_device_or_socket(argv, capsys):
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args(argv)
    assert refused.value.code == 2 and "stream name" in capsys.readouterr().err
