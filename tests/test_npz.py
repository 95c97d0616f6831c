"""Every reader of the project's .npz files refuses a file that is not an .npz archive, naming it."""

from __future__ import annotations

import numpy as np
import pytest

from tabow.engine.live_model import LiveModel
from tabow.models.bundle import BundleError, ModelBundle
from tabow.streamer.clip import load_clip
from tabow.streamer.errors import FormatError
from tabow.streamer.npz import open_npz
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
