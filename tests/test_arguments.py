"""The command line's argument types refuse what their command could not use, before it starts."""

from __future__ import annotations

import argparse

import pytest

from tabow.tools.arguments import output_file, output_folder
from tabow.tools.cli import build_parser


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
])
def test_a_command_whose_output_cannot_be_written_is_a_usage_error(tmp_path, afile, argv, capsys):
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args([a.format(tmp=tmp_path) for a in argv])
    assert refused.value.code == 2 and str(tmp_path) in capsys.readouterr().err
