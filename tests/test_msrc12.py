"""MSRC-12: skeleton csv (xz and plain), tagstream action points on the csv clock, bad files."""

from __future__ import annotations

import lzma

import numpy as np
import pytest

from tabow.streamer.errors import FormatError
from tabow.streamer.layouts import KINECT_V1
from tabow.streamer.msrc12 import read_msrc12_csv, read_msrc12_stream, read_tagstream, tick_to_us

STEM = "P1_1_10_p06"


@pytest.fixture(scope="module")
def stream(msrc12_dir):
    return read_msrc12_stream(
        msrc12_dir / f"{STEM}.csv.xz", msrc12_dir / f"{STEM}.tagstream", gesture=10, person=6, modality="1_1"
    )


def test_csv_clip_and_times(stream, msrc12_dir):
    clip, times = stream.clip, stream.times
    assert clip.layout == "kinect-v1" and clip.positions.shape[1:] == (20, 3)
    assert clip.fps == pytest.approx(30.6, abs=0.1)
    assert times[0] == 0 and times[-1] == pytest.approx(117.96, abs=0.01)
    assert np.all(np.diff(times) > 0)
    assert 0 < clip.valid.sum() < clip.n_frames
    assert np.all(clip.positions[~clip.valid] == 0)
    tracked = clip.positions[clip.valid]
    head_above_feet = tracked[:, KINECT_V1.index("head"), 1] - tracked[:, KINECT_V1.index("foot_left"), 1]
    assert 1.2 < np.median(head_above_feet) < 2.0
    assert clip.label == "Change weapon" and clip.subject == "p06"


def test_tags_fall_inside_the_stream(stream):
    times = [p.time_s for p in stream.action_points]
    assert len(times) == 10
    assert 10 < min(times) < max(times) < 44
    assert all(p.gesture == 10 and p.name == "Change weapon" for p in stream.action_points)


def test_tick_conversion_matches_the_dataset_formula():
    assert tick_to_us(139167732109) == pytest.approx((139167732109 * 1000 + 49875 / 2) / 49875)


def test_plain_csv_reads_like_the_xz(msrc12_dir, tmp_path):
    text = lzma.open(msrc12_dir / f"{STEM}.csv.xz").read()
    plain = tmp_path / f"{STEM}.csv"
    plain.write_bytes(text[: text.index(b"\n", 200_000) + 1])
    clip, times = read_msrc12_csv(plain)
    full, _ = read_msrc12_csv(msrc12_dir / f"{STEM}.csv.xz")
    np.testing.assert_array_equal(clip.positions, full.positions[: clip.n_frames])


def test_tags_without_start_are_absolute(msrc12_dir):
    points = read_tagstream(msrc12_dir / f"{STEM}.tagstream")
    assert points[0].time_s == pytest.approx(tick_to_us(139167732109) / 1e6)


def _line(stamp: int) -> str:
    return f"{stamp} " + " ".join(["0.1 0.2 2.0 1"] * 20) + "\n"


@pytest.mark.parametrize(
    ("text", "line", "reason"),
    [
        (_line(0) + _line(33000)[:-40] + "\n", 2, "expected 81 values"),
        (_line(0) + _line(33000).replace("0.2", "zz", 1), 2, "not a number"),
        (_line(0) + _line(33000) + _line(33000), 3, "does not increase"),
        (_line(0).replace("0 ", "-inf ", 1) + _line(33000), 1, "not a finite number"),
        (_line(0) + _line(33000).replace("33000 ", "nan ", 1), 2, "not a finite number"),
        (_line(0).replace("0 ", "-1e308 ", 1) + _line(0).replace("0 ", "1e308 ", 1), 2, "out of range"),
        ("\n", None, "empty file"),
    ],
)
def test_malformed_csv(tmp_path, text, line, reason):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(FormatError, match=reason) as info:
        read_msrc12_csv(path)
    assert info.value.line == line


def test_truncated_xz(msrc12_dir, tmp_path):
    data = (msrc12_dir / f"{STEM}.csv.xz").read_bytes()
    path = tmp_path / "cut.csv.xz"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="cannot read"):
        read_msrc12_csv(path)


@pytest.mark.parametrize(
    ("text", "line", "reason"),
    [
        ("Tick;Tag\n1;G1 Duck\n", 1, "header"),
        ("XQPCTick;Tag\n1;G1 Duck\n2 G1 Duck\n", 3, "tick;G"),
        ("XQPCTick;Tag\n1;G1 Duck\n-5;G1 Duck\n", 3, "non-negative integer"),
        ("XQPCTick;Tag\n1;G1 Duck\n1\u00b32;G1 Duck\n", 3, "non-negative integer"),  # a digit int() refuses
        ("XQPCTick;Tag\n1;G\u00b2 Duck\n", 2, "tick;G"),
    ],
)
def test_malformed_tagstream(tmp_path, text, line, reason):
    path = tmp_path / "bad.tagstream"
    path.write_text(text)
    with pytest.raises(FormatError, match=reason) as info:
        read_tagstream(path)
    assert info.value.line == line


def test_replay_streams_a_tagstreams_csv_labelled_by_its_name(stream, msrc12_dir):
    from tabow.tools.live import read_dataset_file

    for name in (f"{STEM}.tagstream", f"{STEM}.csv.xz"):
        replayed = read_dataset_file(msrc12_dir / name)
        np.testing.assert_array_equal(replayed.positions, stream.clip.positions)
        assert (replayed.label, replayed.subject) == ("Change weapon", "p06")


def test_replay_of_a_tagstream_without_its_csv_names_the_files_it_looked_for(msrc12_dir, tmp_path):
    from tabow.tools.live import read_dataset_file

    lone = tmp_path / f"{STEM}.tagstream"
    lone.write_bytes((msrc12_dir / f"{STEM}.tagstream").read_bytes())
    with pytest.raises(SystemExit, match=f"neither {STEM}.csv nor {STEM}.csv.xz is beside it"):
        read_dataset_file(lone)
    badly_named = tmp_path / "take.tagstream"
    badly_named.write_bytes(lone.read_bytes())
    with pytest.raises(FormatError, match="take.tagstream"):
        read_dataset_file(badly_named)


def test_replay_of_a_csv_named_otherwise_has_no_label(msrc12_dir, tmp_path):
    from tabow.tools.live import read_dataset_file

    plain = tmp_path / "session.csv"
    plain.write_bytes(lzma.open(msrc12_dir / f"{STEM}.csv.xz").read())
    replayed = read_dataset_file(plain)
    assert (replayed.label, replayed.subject) == ("", "") and replayed.n_frames > 0
