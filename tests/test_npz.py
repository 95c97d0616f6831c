"""Every reader of the project's .npz files refuses a file that is not an .npz archive, naming it."""

from __future__ import annotations

import numpy as np
import pytest

from tabow.engine.live_model import LiveModel
from tabow.models.bundle import BundleError, ModelBundle
from tabow.streamer.clip import load_clip
from tabow.streamer.errors import FormatError
from tabow.streamer.npz import open_npz, write_npz
from tabow.streamer.recording import read_recording

READERS = pytest.mark.parametrize("read, error", [
    (load_clip, FormatError), (read_recording, FormatError), (ModelBundle.load, BundleError),
    (LiveModel.load, BundleError)], ids=["clip", "recording", "bundle", "live-model"])


def _text(path):
    path.write_text("root:x:0:0:root:/root:/bin/bash\n")


def _npy(path):
    # np.save appends .npy; the array goes under the .npz name a user might give it.
    np.save(path.with_suffix(".npy"), np.zeros((4, 3)))
    path.with_suffix(".npy").rename(path)


def _empty(path):
    path.write_bytes(b"")


@READERS
@pytest.mark.parametrize("make, begins", [(_text, "b'root:x:0'"), (_npy, "NUMPY"), (_empty, "b''")],
                         ids=["text", "npy-array", "empty"])
def test_a_file_that_is_not_an_npz_archive_is_refused_naming_it(tmp_path, read, error, make, begins):
    path = tmp_path / "thing.npz"
    make(path)
    with pytest.raises(error, match="not an .npz archive") as refused:
        read(path)
    assert str(path) in str(refused.value) and begins in str(refused.value)
    assert "pickle" not in str(refused.value)


@READERS
def test_a_missing_file_is_refused_naming_it(tmp_path, read, error):
    path = tmp_path / "absent.npz"
    with pytest.raises(error, match="cannot open it") as refused:
        read(path)
    assert str(path) in str(refused.value)


def test_an_archive_opens_as_numpy_opens_it(tmp_path):
    path = tmp_path / "a.npz"
    np.savez(path, x=np.arange(3))
    with open_npz(path) as data:
        assert data.files == ["x"] and data["x"].tolist() == [0, 1, 2]


CLIP = {"positions": np.zeros((5, 20, 3), np.float32), "fps": np.float64(30.0), "layout": np.str_("kinect-v1"),
        "label": np.str_("squat"), "subject": np.str_("s1")}


@pytest.mark.parametrize("key, value, problem", [
    ("fps", np.bool_(True), "fps is a 0-d bool array; expected a number"),
    ("fps", np.array([30.0, 60.0]), "fps is a 1-d float64 array; expected a number"),
    ("label", np.array(["squat", "kick"]), "label is a 1-d <U5 array; expected a string"),
    ("layout", np.float64(3.0), "layout is a 0-d float64 array; expected a string"),
    ("layout", np.str_("kinect-v9"), "unknown layout 'kinect-v9'; known: .*kinect-v1.*"),
    ("valid", np.arange(5), "valid is a 1-d int64 array; expected a 1-d array of booleans"),
    ("frame_labels", np.arange(5), "frame_labels is a 1-d int64 array; expected a 1-d array of strings"),
    ("positions", np.full((5, 20, 3), np.inf, np.float32), r"positions hold inf \(a lost joint is NaN; .*\)"),
    ("positions", np.full((5, 20, 3), 1e39), r"positions hold inf \(.* beyond float32's range becomes inf\)"),
    ("positions", np.array(["a"]), "positions is a 1-d <U1 array; expected an array of floats"),
])
def test_a_clip_file_field_of_the_wrong_kind_is_refused_naming_the_file_and_field(tmp_path, key, value, problem):
    np.savez(tmp_path / "clip.npz", **{**CLIP, key: value})
    with pytest.raises(FormatError, match=f"clip.npz: {problem}$"):
        load_clip(tmp_path / "clip.npz")
    np.savez(tmp_path / "good.npz", **CLIP)
    assert load_clip(tmp_path / "good.npz").label == "squat"


def test_a_clip_written_by_hand_needs_no_label_or_subject(tmp_path):
    bare = {k: CLIP[k] for k in ("positions", "fps", "layout")}
    np.savez(tmp_path / "bare.npz", **bare)
    clip = load_clip(tmp_path / "bare.npz")
    assert (clip.label, clip.subject, clip.n_frames) == ("", "", 5)
    np.savez(tmp_path / "lacking.npz", **{k: CLIP[k] for k in ("positions", "layout")})
    with pytest.raises(FormatError, match=r"lacking.npz: clip file lacks keys \['fps'\]"):
        load_clip(tmp_path / "lacking.npz")


class _Unwritable:
    """An array-like whose conversion fails, as a write that breaks half-way does."""

    def __array__(self, dtype=None, copy=None):
        raise MemoryError("out of memory")


def test_a_file_is_replaced_whole_so_a_reader_of_the_old_one_keeps_reading_it(tmp_path):
    path = tmp_path / "model.npz"
    assert write_npz(path, {"x": np.arange(3)}) == path
    with open_npz(path) as old:
        # An archive rewritten in place under an open reader breaks it (or hands it the new bytes).
        write_npz(path, {"x": np.arange(1000) * 2.0, "y": np.ones(5)})
        assert old["x"].tolist() == [0, 1, 2]
    with open_npz(path) as new:
        assert sorted(new.files) == ["x", "y"] and new["x"][-1] == 1998.0


def test_a_failed_write_leaves_the_earlier_file_and_nothing_beside_it(tmp_path):
    path = tmp_path / "clip.npz"
    write_npz(path, {"x": np.arange(3)})
    with pytest.raises(MemoryError):
        write_npz(path, {"x": np.arange(5), "broken": _Unwritable()})
    with open_npz(path) as data:
        assert data["x"].tolist() == [0, 1, 2]
    assert [p.name for p in tmp_path.iterdir()] == ["clip.npz"]


def test_a_name_without_the_suffix_gets_it_as_numpy_gives_it(tmp_path):
    assert write_npz(tmp_path / "take", {"x": np.arange(2)}) == tmp_path / "take.npz"
    assert [p.name for p in tmp_path.iterdir()] == ["take.npz"]


def test_a_rewrite_keeps_the_files_permissions_and_a_link_to_it(tmp_path):
    real = tmp_path / "sessions" / "real.npz"
    real.parent.mkdir()
    write_npz(real, {"x": np.arange(3)})
    real.chmod(0o600)
    link = tmp_path / "current.npz"
    link.symlink_to(real)
    write_npz(link, {"x": np.arange(4)})
    assert link.is_symlink() and (real.stat().st_mode & 0o777) == 0o600
    with open_npz(real) as data:
        assert data["x"].tolist() == [0, 1, 2, 3]
    assert sorted(p.name for p in real.parent.iterdir()) == ["real.npz"]


@pytest.mark.parametrize("name", ["x" * 250 + ".npz", "動" * 80 + ".npz"])  # 254 and 244 bytes
def test_a_name_near_the_file_systems_limit_is_written(tmp_path, name):
    assert write_npz(tmp_path / name, {"x": np.arange(2)}) == tmp_path / name
    assert [p.name for p in tmp_path.iterdir()] == [name]


def test_a_failed_write_names_the_file_it_was_asked_for(tmp_path):
    (tmp_path / "taken.npz").mkdir()
    with pytest.raises(OSError, match="cannot write .*taken.npz: Is a directory"):
        write_npz(tmp_path / "taken.npz", {"x": np.arange(2)})
    (tmp_path / "afile").write_text("")
    with pytest.raises(NotADirectoryError, match="cannot write .*afile/take.npz: Not a directory"):
        write_npz(tmp_path / "afile" / "take.npz", {"x": np.arange(2)})
    (tmp_path / "a.npz").symlink_to(tmp_path / "b.npz")
    (tmp_path / "b.npz").symlink_to(tmp_path / "a.npz")
    with pytest.raises(OSError, match="cannot write .*a.npz: a loop of symbolic links"):
        write_npz(tmp_path / "a.npz", {"x": np.arange(2)})
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]


def test_a_file_system_that_cannot_sync_still_gets_the_file(tmp_path, monkeypatch):
    import errno
    import os

    def unsupported(fd):
        raise OSError(errno.EINVAL, "Invalid argument")

    monkeypatch.setattr(os, "fsync", unsupported)
    write_npz(tmp_path / "clip.npz", {"x": np.arange(3)})
    with open_npz(tmp_path / "clip.npz") as data:
        assert data["x"].tolist() == [0, 1, 2]


def test_a_report_replaced_half_way_leaves_the_one_before(tmp_path):
    from tabow.streamer.file_writes import replace_file, replace_text

    report = replace_text(tmp_path / "eval.json", '{"f1": 0.839}')

    def dies_half_way(file):
        file.write(b'{"f1": 0.8')
        raise KeyboardInterrupt  # the evaluation stopped while its report was being written

    with pytest.raises(KeyboardInterrupt):
        replace_file(report, dies_half_way)
    assert report.read_text() == '{"f1": 0.839}' and [p.name for p in tmp_path.iterdir()] == ["eval.json"]


@pytest.mark.parametrize("name", ["SIGHUP", "SIGTERM", "SIGINT"])
def test_a_stop_signal_in_the_middle_of_a_write_acts_once_the_file_is_whole(tmp_path, name):
    import signal
    import subprocess
    import sys

    if not hasattr(signal, name):
        pytest.skip(f"no {name} on this platform")
    # The signal comes half way through the file, with its default action: a terminal closing (SIGHUP), a
    # supervisor stopping the process (SIGTERM), Ctrl-C (a KeyboardInterrupt, which Python exits on by SIGINT).
    script = ("import os, signal, sys\n"
              "from tabow.streamer.file_writes import replace_file\n"
              "def write(file):\n"
              "    file.write(b'first half, ')\n"
              f"    os.kill(os.getpid(), signal.{name})\n"
              "    file.write(b'second half')\n"
              "replace_file(sys.argv[1], write)\n"
              "print('after the write')\n")
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "model.npz")], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == -getattr(signal, name) and "after the write" not in done.stdout
    assert [p.name for p in tmp_path.iterdir()] == ["model.npz"]
    assert (tmp_path / "model.npz").read_bytes() == b"first half, second half"
