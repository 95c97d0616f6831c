"""CMU mocap6 takes: labels aligned to frames, the ASF search, bad label files."""

from __future__ import annotations

import numpy as np
import pytest

from tabow.streamer.cmu_mocap6 import (
    LABEL_NAMES, cmu_take_files, find_cmu_asf, frame_labels, read_cmu_take, read_labels,
)
from tabow.streamer.errors import FormatError


@pytest.fixture(scope="module")
def take(cmu_dir):
    return read_cmu_take(cmu_dir / "amc" / "13_30.amc", cmu_dir / "truelabels" / "13_30.txt", find_cmu_asf(cmu_dir))


def test_take_labels_align_with_frames(take, cmu_dir):
    codes = [int(v) for v in (cmu_dir / "truelabels" / "13_30.txt").read_text().split()]
    assert take.n_frames == 2465 and take.fps == 120.0 and take.subject == "13"
    assert take.frame_labels.shape == (take.n_frames,)
    for i in (0, 17, 18, 100, len(codes) - 1):
        segment = take.frame_labels[12 * i : min(12 * (i + 1), take.n_frames)]
        assert set(segment) == {LABEL_NAMES[codes[i] - 1]}
    first_change = next(i for i, c in enumerate(codes) if c != codes[0])
    assert take.frame_labels[12 * first_change - 1] != take.frame_labels[12 * first_change]


def test_take_positions_are_a_plausible_body(take):
    heights = take.positions[:, 16, 1] - take.positions[:, [4, 9], 1].min(axis=1)
    assert 1.4 < np.median(heights) < 1.9


def test_frames_past_the_labels_get_empty_label():
    labels = np.asarray(["Jog", "Box"])
    per_frame = frame_labels(labels, 30)
    assert list(per_frame[:12]) == ["Jog"] * 12
    assert list(per_frame[12:24]) == ["Box"] * 12
    assert list(per_frame[24:]) == [""] * 6
    assert len(frame_labels(labels, 5)) == 5


def test_asf_search_order(tmp_path):
    take_dir = tmp_path / "cmu-mocap6"
    (take_dir / "amc").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="put one, such as HDM05.s HDM_bd.asf, in "):
        find_cmu_asf(take_dir)
    (tmp_path / "hdm05").mkdir()
    (tmp_path / "hdm05" / "HDM_bd.asf").write_text(":root\n")
    assert find_cmu_asf(take_dir) == tmp_path / "hdm05" / "HDM_bd.asf"
    (take_dir / "amc" / "13.asf").write_text(":root\n")
    assert find_cmu_asf(take_dir) == take_dir / "amc" / "13.asf"


def test_bad_label_names_the_line(tmp_path):
    path = tmp_path / "labels.txt"
    path.write_text("1 1 2\n2 13 2\n")
    with pytest.raises(FormatError, match="'13'") as info:
        read_labels(path)
    assert info.value.line == 2


def test_a_take_file_alone_is_found_with_its_labels_and_skeleton_as_replay_reads_it(take, cmu_dir):
    from tabow.tools.live import read_dataset_file

    replayed = read_dataset_file(cmu_dir / "amc" / "13_30.amc")
    np.testing.assert_array_equal(replayed.positions, take.positions)
    assert list(replayed.frame_labels) == list(take.frame_labels) and replayed.fps == take.fps


def test_a_take_named_file_without_its_labels_says_which_file_is_missing(tmp_path, cmu_dir):
    (tmp_path / "amc").mkdir()
    lone = tmp_path / "amc" / "13_30.amc"
    lone.write_bytes((cmu_dir / "amc" / "13_30.amc").read_bytes())
    with pytest.raises(FileNotFoundError, match="13_30.txt"):
        cmu_take_files(lone)
    assert cmu_take_files(tmp_path / "HDM_bd_walk_001_120.amc") is None
