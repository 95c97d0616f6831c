"""MSR-Action3D reader: axes and units checked on real files, the all-zero clip, bad files."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from tabow.streamer.errors import FormatError
from tabow.streamer.layouts import MSR_ACTION3D
from tabow.streamer.msr_action3d import read_msr_action3d


def test_real_clip_is_y_up_metres_with_steady_bones(msr_dir):
    clip = read_msr_action3d(msr_dir / "a01_s01_e01_skeleton3D.txt")
    assert clip.positions.shape == (54, 20, 3)
    assert clip.layout == "msr-action3d" and clip.fps == 15.0
    assert clip.valid.all()
    first = clip.positions[0]
    assert first[:, 1].argmax() == MSR_ACTION3D.index("head")
    feet = first[[MSR_ACTION3D.index("foot_left"), MSR_ACTION3D.index("foot_right")], 1]
    assert 1.4 < first[MSR_ACTION3D.index("head"), 1] - feet.min() < 2.0
    bones = MSR_ACTION3D.bones()
    lengths = np.linalg.norm(clip.positions[:, bones[:, 1]] - clip.positions[:, bones[:, 0]], axis=-1)
    assert lengths.std(axis=0).max() < 0.02
    assert 0.3 < lengths.mean(axis=0).max() < 0.7


def test_first_joint_line_is_kept_verbatim(msr_dir):
    path = msr_dir / "a01_s01_e01_skeleton3D.txt"
    x, y, z, _ = (float(v) for v in path.read_text().splitlines()[0].split())
    clip = read_msr_action3d(path)
    np.testing.assert_allclose(clip.positions[0, 0], [x, y, z], rtol=1e-6)


def test_all_zero_clip_is_reported_not_fatal(msr_dir, caplog):
    with caplog.at_level(logging.WARNING, logger="tabow.streamer.msr_action3d"):
        clip = read_msr_action3d(msr_dir / "a13_s09_e02_skeleton3D.txt")
    assert clip.n_frames > 0
    assert not clip.valid.any()
    assert "all" in caplog.text and "a13_s09_e02" in caplog.text


def test_partly_untracked_clip_marks_zero_frames(msr_dir):
    clip = read_msr_action3d(msr_dir / "a20_s02_e03_skeleton3D.txt")
    assert clip.n_frames == 53
    assert (~clip.valid).sum() == 33
    assert np.all(clip.positions[~clip.valid] == 0)


def _frame(value: float = 0.5) -> str:
    return "".join(f"{value} {value} 2.5 1\n" for _ in range(20))


@pytest.mark.parametrize(
    ("text", "line", "reason"),
    [
        (_frame() + "0.1 0.2 2.5\n", 21, "expected 4 values"),
        (_frame() + "0.1 0.2 2.5 1\n", 21, "multiple of 20"),
        (_frame() + _frame().replace("0.5 0.5", "0.5 oops", 1), 21, "not a number"),
        ("", None, "empty file"),
    ],
)
def test_malformed_files(tmp_path, text, line, reason):
    path = tmp_path / "a01_s01_e01_skeleton3D.txt"
    path.write_text(text)
    with pytest.raises(FormatError, match=reason) as info:
        read_msr_action3d(path)
    assert info.value.line == line
