"""Dataset loaders: file-name conventions, filters, the clip cache, and the DATASETS registry."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from permissions import permissions_enforced

from tabow.streamer.clip import Clip, save_clip
from tabow.streamer.datasets import (
    DATASETS,
    HDM05Name,
    MSRC12Name,
    MSRName,
    cache_dir,
    load_clip_folder,
    load_cmu_mocap6,
    load_hdm05,
    load_msr_action3d,
    load_msrc12,
    msrc12_files,
    parse_hdm05_name,
    parse_msr_name,
    parse_msrc12_name,
)
from tabow.streamer.errors import FormatError


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("TABOW_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache" / "clips"


def test_name_parsing():
    assert parse_hdm05_name("HDM_bd_depositFloorR_001_120.amc") == HDM05Name("bd", "depositFloorR", 1, 120)
    assert parse_hdm05_name(Path("x/HDM_dg_06-03_03_120.amc")) == HDM05Name("dg", "06-03", 3, 120)
    assert parse_hdm05_name("HDM_dg_06-03_03_120.amc").label == ""  # an uncut take's scene, no class
    assert parse_hdm05_name("HDM_bd_depositFloorR_001_120.amc").label == "depositFloorR"
    assert parse_msr_name("a13_s09_e02_skeleton3D.txt") == MSRName(13, 9, 2)
    assert parse_msr_name("a01_s10_e03") == MSRName(1, 10, 3)
    assert parse_msrc12_name("P1_1_10_p06.csv.xz") == MSRC12Name("1_1", 10, "", 6)
    assert parse_msrc12_name("p2_1_2A_p12.tagstream") == MSRC12Name("2_1", 2, "A", 12)
    assert parse_msrc12_name("P2_1_2A_p12.csv").stem == "P2_1_2A_p12"


@pytest.mark.parametrize(
    ("parse", "name"),
    [
        (parse_hdm05_name, "HDM_bd.asf"),
        (parse_hdm05_name, "13_29.amc"),
        (parse_msr_name, "a1_s01_e01_skeleton3D.txt"),
        (parse_msr_name, "P1_1_10_p06.csv"),
        (parse_msrc12_name, "P1_1_10_p06.txt"),
        (parse_msrc12_name, "a01_s01_e01_skeleton3D.txt"),
    ],
)
def test_foreign_names_are_rejected(parse, name):
    with pytest.raises(FormatError, match="file name") as info:
        parse(name)
    assert info.value.path == name


def test_hdm05_filters_and_labels(hdm05_dir):
    clips = load_hdm05(hdm05_dir, actors=["mm"], classes=["kickLFront1Reps"])
    assert clips and all(c.subject == "mm" and c.label == "kickLFront1Reps" for c in clips)
    assert all(c.layout == "hdm05" and c.fps == 120.0 for c in clips)
    assert [Path(c.source).name for c in clips] == sorted(Path(c.source).name for c in clips)


def test_cache_is_reused_and_a_corrupt_entry_is_reread(hdm05_dir, cache, caplog):
    first = load_hdm05(hdm05_dir, actors=["tr"], classes=["squat1Reps"], cache=True)
    entries = sorted(cache.glob("*.npz"))
    assert len(entries) == len(first) > 0
    entries[0].write_bytes(b"not a zip file")
    with caplog.at_level(logging.WARNING, logger="tabow.streamer.datasets"):
        again = load_hdm05(hdm05_dir, actors=["tr"], classes=["squat1Reps"], cache=True)
    assert "corrupt cache entry" in caplog.text
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a.positions, b.positions)
        assert (a.label, a.subject, a.source) == (b.label, b.subject, b.source)
    assert load_clip_folder(cache)[0].positions.shape[1:] == (31, 3)


def test_a_data_file_changed_in_place_with_its_size_and_mtime_kept_is_read_again(hdm05_sample_dir, tmp_path,
                                                                                  cache):
    data = tmp_path / "hdm05"
    shutil.copytree(hdm05_sample_dir, data)
    (amc,) = data.glob("HDM_*.amc")
    amc.chmod(0o644)
    before = load_hdm05(data, cache=True)[0]
    # The first frame's root moved, byte for byte the same size, and the mtime put back (cp -p, rsync -t, tar x).
    text = amc.read_bytes()
    point = text.index(b".", text.index(b"\nroot "))  # in the first frame's root x ("-1.30653")
    kept = amc.stat()
    amc.write_bytes(text[:point - 1] + (b"3" if text[point - 1:point] == b"7" else b"7") + text[point:])
    os.utime(amc, ns=(kept.st_atime_ns, kept.st_mtime_ns))
    assert amc.stat().st_size == kept.st_size and amc.stat().st_mtime_ns == kept.st_mtime_ns
    cached = load_hdm05(data, cache=True)[0]
    fresh = load_hdm05(data)[0]
    assert not np.array_equal(fresh.positions, before.positions)
    np.testing.assert_array_equal(cached.positions, fresh.positions)


def test_cache_refuses_the_repository(hdm05_dir, monkeypatch):
    monkeypatch.setenv("TABOW_CACHE", str(Path(__file__).resolve().parents[1] / "cache"))
    with pytest.raises(ValueError, match="TABOW_CACHE"):
        load_hdm05(hdm05_dir, actors=["tr"], classes=["squat1Reps"], cache=True)


def test_a_cache_that_cannot_be_written_is_warned_of_once_and_the_clips_still_read(hdm05_dir, tmp_path,
                                                                                     monkeypatch, caplog):
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("TABOW_CACHE", str(tmp_path / "file" / "cache"))  # below a file: no folder can be made
    with caplog.at_level("DEBUG", logger="tabow.streamer.datasets"):
        clips = load_hdm05(hdm05_dir, actors=["tr"], classes=["squat1Reps", "kickLFront1Reps"], cache=True)
    refusals = [r for r in caplog.records if "could not write cache entry" in r.getMessage()]
    assert len(clips) == len(refusals) > 1
    assert [r.levelname for r in refusals].count("WARNING") == 1


# A process that meets the cache's permissions (permissions_enforced) loads tr's squats through the cache.
_LOAD_SQUATS = """
import logging, sys
from tabow.streamer.datasets import load_hdm05
logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
clips = load_hdm05(sys.argv[1], actors=["tr"], classes=["squat1Reps"], cache=True)
print(len(clips), sum(int(c.positions.sum()) for c in clips))
"""


def _load_squats(hdm05_dir: Path, cache: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*permissions_enforced(), sys.executable, "-c", _LOAD_SQUATS, str(hdm05_dir)],
                          env={**os.environ, "TABOW_CACHE": str(cache.parent)}, capture_output=True, text=True,
                          timeout=300)


def _squats(hdm05_dir: Path) -> str:
    clips = load_hdm05(hdm05_dir, actors=["tr"], classes=["squat1Reps"])
    return f"{len(clips)} {sum(int(c.positions.sum()) for c in clips)}"


def test_a_cache_folder_that_cannot_be_searched_is_warned_of_once_and_the_clips_still_read(hdm05_dir, cache):
    cache.mkdir(parents=True)
    cache.chmod(0)
    try:
        run = _load_squats(hdm05_dir, cache)
    finally:
        cache.chmod(0o755)
    assert run.returncode == 0 and run.stdout.strip() == _squats(hdm05_dir), run.stderr
    (warning,) = [line for line in run.stderr.splitlines() if line.startswith("WARNING")]
    assert str(cache) in warning and "TABOW_CACHE" in warning and "Permission denied" in warning


def test_unreadable_cache_entries_are_warned_of_once_and_written_again_readable(hdm05_dir, cache):
    expected = _squats(hdm05_dir)
    load_hdm05(hdm05_dir, actors=["tr"], classes=["squat1Reps"], cache=True)
    entries = sorted(cache.glob("*.npz"))
    assert len(entries) > 1
    for entry in entries:
        entry.chmod(0)
    run = _load_squats(hdm05_dir, cache)
    assert run.returncode == 0 and run.stdout.strip() == expected, run.stderr
    (warning,) = [line for line in run.stderr.splitlines() if line.startswith("WARNING")]
    assert "unreadable" in warning and "corrupt" not in warning and str(cache) in warning
    # Written with a new file's permissions, not the old entry's: the next run reads them without a word.
    assert sorted(cache.glob("*.npz")) == entries and all(entry.stat().st_mode & 0o400 for entry in entries)
    again = _load_squats(hdm05_dir, cache)
    assert again.stdout.strip() == expected and "WARNING" not in again.stderr, again.stderr


def test_default_cache_dir_is_in_the_home(monkeypatch):
    monkeypatch.delenv("TABOW_CACHE", raising=False)
    assert cache_dir() == Path.home() / ".cache" / "tabow"


@pytest.mark.slow
def test_all_hdm05_through_the_cache(hdm05_dir, cache):
    clips = load_hdm05(hdm05_dir, cache=True)
    assert len(clips) == 287
    assert len({c.label for c in clips}) == 11 and {c.subject for c in clips} == {"bd", "bk", "dg", "mm", "tr"}
    assert sum(c.n_frames for c in clips) > 60_000
    cached = load_hdm05(hdm05_dir, actors=["bd"], cache=True)
    assert [c.source for c in cached] == [c.source for c in clips if c.subject == "bd"]


def test_msr_cvpr12_list_and_filters(msr_dir, caplog):
    clips = load_msr_action3d(msr_dir, subjects=[9], actions=[12, 13])
    assert {c.label for c in clips} == {"a12"} and {c.subject for c in clips} == {"s09"}  # the list drops a13_s09
    with caplog.at_level(logging.WARNING, logger="tabow.streamer.datasets"):
        every = load_msr_action3d(msr_dir, subjects=[9], actions=[13], cvpr12_list=False)
    assert "no tracked frame" in caplog.text and "a13_s09_e02" in caplog.text
    assert [Path(c.source).name[:11] for c in every] == ["a13_s09_e01", "a13_s09_e03"]


def test_msr_cvpr12_list_has_557_entries(msr_dir):
    stems = [s for s in (msr_dir / "files_used_in_cvpr12_paper.txt").read_text().split() if s]
    assert len(stems) == 557


def test_msr_listed_sequences_missing_from_a_partial_copy_are_one_warning(msr_dir, tmp_path, caplog):
    (tmp_path / "files_used_in_cvpr12_paper.txt").write_text((msr_dir / "files_used_in_cvpr12_paper.txt").read_text())
    for name in ("a01_s01_e01", "a02_s01_e01"):
        (tmp_path / f"{name}_skeleton3D.txt").write_bytes((msr_dir / f"{name}_skeleton3D.txt").read_bytes())
    with caplog.at_level(logging.WARNING, logger="tabow.streamer.datasets"):
        clips = load_msr_action3d(tmp_path)
    assert [c.label for c in clips] == ["a01", "a02"]
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and warnings[0].startswith(f"MSR-Action3D: 555 listed sequences are missing from "
                                                         f"{tmp_path}; skipped (a01_s01_e02_skeleton3D.txt, ")
    assert warnings[0].endswith(" and 552 more)")


def test_msr_bad_list_names_its_line(tmp_path):
    (tmp_path / "files_used_in_cvpr12_paper.txt").write_text("a01_s01_e01\nhello\n")
    with pytest.raises(FormatError, match="hello") as info:
        load_msr_action3d(tmp_path)
    assert info.value.line == 2


def test_msrc12_streams_and_the_missing_csv(msrc12_dir, caplog):
    with caplog.at_level(logging.WARNING, logger="tabow.streamer.datasets"):
        streams = load_msrc12(msrc12_dir, persons=[4], gestures=[5])
    assert "P1_2_5_p04" in caplog.text
    assert streams and all(s.person == 4 and s.gesture == 5 for s in streams)
    for s in streams:
        assert s.action_points and all(0 <= p.time_s <= s.times[-1] for p in s.action_points)


def test_msrc12_files_pair_each_tagstream_with_its_csv(tmp_path, caplog):
    for name in ["P1_1_10_p06.tagstream", "P1_1_10_p06.csv.xz", "p2_1_2A_p12.tagstream", "P2_1_2A_p12.csv",
                 "P3_2_5_p04.tagstream"]:
        (tmp_path / name).write_text("")
    with caplog.at_level(logging.WARNING, logger="tabow.streamer.datasets"):
        pairs = msrc12_files(tmp_path)
    assert [(t.name, c.name) for t, c in pairs] == [("P1_1_10_p06.tagstream", "P1_1_10_p06.csv.xz"),
                                                    ("p2_1_2A_p12.tagstream", "P2_1_2A_p12.csv")]
    assert "no csv for" in caplog.text and "P3_2_5_p04.tagstream" in caplog.text
    assert [t.name for t, _ in msrc12_files(tmp_path, persons=[12])] == ["p2_1_2A_p12.tagstream"]
    assert [t.name for t, _ in msrc12_files(tmp_path, gestures=[10])] == ["P1_1_10_p06.tagstream"]


def test_cmu_takes(cmu_dir):
    clips = load_cmu_mocap6(cmu_dir)
    assert [Path(c.source).stem for c in clips] == ["13_29", "13_30", "13_31", "14_14", "14_20"]
    assert all(c.frame_labels is not None and c.frame_labels[0] != "" for c in clips)


def test_clip_folder_and_registry(tmp_path):
    positions = np.zeros((4, 20, 3), dtype=np.float32)
    (tmp_path / "a" / "b").mkdir(parents=True)
    save_clip(tmp_path / "a" / "one.npz", Clip(positions, 30.0, "kinect-v1", label="wave"))
    save_clip(tmp_path / "a" / "b" / "two.npz", Clip(positions, 30.0, "kinect-v1", label="kick"))
    clips = DATASETS["clips"](tmp_path)
    assert [c.label for c in clips] == ["kick", "wave"]  # path order: a/b/two before a/one
    # A file copied from a system that spells the suffix in capitals is a clip all the same.
    (tmp_path / "a" / "one.npz").rename(tmp_path / "a" / "ONE.NPZ")
    assert [c.label for c in DATASETS["clips"](tmp_path)] == ["wave", "kick"]
    assert set(DATASETS) == {"hdm05", "msr-action3d", "msrc12", "cmu-mocap6", "clips", "c3d"}


def test_a_dataset_folder_without_its_listing_or_skeleton_says_what_it_needs(tmp_path):
    from tabow.streamer.cmu_mocap6 import find_cmu_asf

    with pytest.raises(FileNotFoundError, match="protocols read the 557 sequences it lists"):
        load_msr_action3d(tmp_path)
    with pytest.raises(FileNotFoundError, match="no ASF comes with the takes, and any of the CMU layout"):
        find_cmu_asf(tmp_path)
    (tmp_path / "13_29.amc").write_text(":FULLY-SPECIFIED\n")
    with pytest.raises(FileNotFoundError, match="has no amc/ folder: .* holds .amc files itself: give the folder"):
        load_cmu_mocap6(tmp_path)
