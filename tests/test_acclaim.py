"""Acclaim ASF/AMC: parsing, unit conventions, forward kinematics on real HDM05 data, and bad files."""

from __future__ import annotations

import numpy as np
import pytest

from tabow.streamer.acclaim import euler_rotations, forward_kinematics, parse_amc, parse_asf, read_asf_amc
from tabow.streamer.errors import FormatError
from tabow.streamer.layouts import HDM05

SAMPLE_AMC = "HDM_dg_06-03_03_120.amc"
INCH_PER_UNIT = 0.0254 / 0.45


def bone_lengths(positions: np.ndarray) -> np.ndarray:
    bones = HDM05.bones()
    return np.linalg.norm(positions[:, bones[:, 1]] - positions[:, bones[:, 0]], axis=-1)


def first_root_line(amc_path) -> list[float]:
    for line in amc_path.read_bytes().decode("latin-1").splitlines():
        if line.startswith("root "):
            return [float(v) for v in line.split()[1:]]
    raise AssertionError("no root line")


@pytest.fixture(scope="module")
def sample_clip(hdm05_sample_dir):
    return read_asf_amc(hdm05_sample_dir / "HDM_dg.asf", hdm05_sample_dir / SAMPLE_AMC, subject="dg")


def test_asf_units_and_bones(hdm05_sample_dir):
    skeleton = parse_asf(hdm05_sample_dir / "HDM_dg.asf")
    assert skeleton.length_scale == pytest.approx(INCH_PER_UNIT)
    assert skeleton.angle_scale == pytest.approx(np.pi / 180)
    assert skeleton.root_order == ("tx", "ty", "tz", "rx", "ry", "rz")
    assert set(HDM05.joints[1:]) <= set(skeleton.bones)
    femur = skeleton.bones["lfemur"]
    assert femur.dof == ("rx", "ry", "rz")
    assert femur.axis_order == "XYZ"
    assert np.rad2deg(femur.axis) == pytest.approx([0, 0, 20])
    assert skeleton.parents["lthumb"] == "lwrist"
    assert skeleton.bones["lclavicle"].dof == ("ry", "rz")


def test_sample_reads_to_202_frames(sample_clip):
    assert sample_clip.positions.shape == (202, 31, 3)
    assert sample_clip.layout == "hdm05"
    assert sample_clip.fps == 120.0


def test_bone_lengths_constant_and_equal_to_the_asf(sample_clip, hdm05_sample_dir):
    lengths = bone_lengths(sample_clip.positions)
    assert np.abs(lengths - lengths[0]).max() < 1e-5
    skeleton = parse_asf(hdm05_sample_dir / "HDM_dg.asf")
    child_names = [HDM05.joints[c] for c in HDM05.bones()[:, 1]]
    expected = [skeleton.bones[name].length for name in child_names]
    assert lengths[0] == pytest.approx(expected, abs=1e-5)


def test_root_of_frame_one_is_the_amc_translation_in_metres(sample_clip, hdm05_sample_dir):
    root = first_root_line(hdm05_sample_dir / SAMPLE_AMC)
    np.testing.assert_allclose(sample_clip.positions[0, 0], np.array(root[:3]) * INCH_PER_UNIT, atol=1e-6)


def test_standing_actor_is_upright_and_human_sized(hdm05_dir):
    clip = read_asf_amc(hdm05_dir / "HDM_bd.asf", hdm05_dir / "HDM_bd_squat1Reps_001_120.amc")
    first = clip.positions[0]
    head, feet = first[HDM05.index("head"), 1], first[[HDM05.index("lfoot"), HDM05.index("rfoot")], 1]
    assert 1.5 < head - feet.min() < 1.9
    assert first[:, 1].argmax() == HDM05.index("head")


def test_feet_stay_on_the_floor_over_a_walk(hdm05_dir):
    # The rotation order matters here: composing the Euler angles the other way
    # round sinks the feet several centimetres below the floor.
    clip = read_asf_amc(hdm05_dir / "HDM_bd.asf", hdm05_dir / "HDM_bd_sneak2StepsLStart_001_120.amc")
    feet = [HDM05.index(n) for n in ("lfoot", "ltoes", "rfoot", "rtoes")]
    lowest = clip.positions[:, feet, 1].min(axis=1)
    assert lowest.min() > -0.005
    assert np.percentile(lowest, 90) < 0.08


def test_euler_order_applies_first_axis_first():
    angles = np.deg2rad([90.0, 90.0])
    rotation = euler_rotations(angles, "XZ")
    # x-axis stays under Rx, then Rz(90) turns it to y.
    np.testing.assert_allclose(rotation @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_bones_without_dof_and_absent_bones_keep_identity(hdm05_sample_dir, tmp_path):
    skeleton = parse_asf(hdm05_sample_dir / "HDM_dg.asf")
    amc = tmp_path / "rest.amc"
    amc.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\n2\nroot 0 0 0 0 0 0\n")
    motion = parse_amc(amc, skeleton)
    positions = forward_kinematics(skeleton, motion)
    femur = skeleton.bones["lfemur"]
    start = positions[0, HDM05.index("lhipjoint")]
    np.testing.assert_allclose(positions[0, HDM05.index("lfemur")], start + femur.direction * femur.length)


# ---------------------------------------------------------------- malformed files


@pytest.fixture(scope="module")
def skeleton(hdm05_sample_dir):
    return parse_asf(hdm05_sample_dir / "HDM_dg.asf")


@pytest.mark.parametrize(
    ("text", "line", "reason"),
    [
        (":DEGREES\n1\nroot 0 0 0 0 0 0\nlfemur 1 2\n", 4, "needs 3 values"),
        (":DEGREES\n1\nroot 0 0 0 0 0 0\nltibia x\n", 4, "not a number"),
        (":DEGREES\n1\nroot 0 0 0 0 0 0\nlwing 1 2 3\n", 4, "not in the skeleton"),
        (":DEGREES\nroot 0 0 0 0 0 0\n", 2, "before the first frame"),
        (":DEGREES\n1\nroot 0 0 0 0 0 0\n3\nroot 0 0 0 0 0 0\n", 4, "follows frame 1"),
        (":DEGREES\n1\nroot 0 0 0 0 0 0\nltibia 1\n2\nroot 0 0 0 0 0 0\n", 6, "truncated"),
        (":DEGREES\n1\nroot 0 0 0 0 0 0\nroot 0 0 0 0 0 0\n", 4, "twice"),
        (":DEGREES\n", 1, "no frames"),
        (":DEGREES\n1\nroot 0 0 0 0 0 0\n2\nroot 0 0 nan 0 0 0\n", 5, "'nan' is not finite"),
        (":DEGREES\n1\nroot 0 0 0 0 0 0\nltibia 1e999\n", 4, "'1e999' is not finite"),
    ],
)
def test_malformed_amc_names_the_line(skeleton, tmp_path, text, line, reason):
    path = tmp_path / "bad.amc"
    path.write_text(text)
    with pytest.raises(FormatError, match=reason) as info:
        parse_amc(path, skeleton)
    assert info.value.line == line
    assert info.value.path == str(path)


def test_truncated_real_amc(hdm05_sample_dir, skeleton, tmp_path):
    data = (hdm05_sample_dir / SAMPLE_AMC).read_bytes()
    path = tmp_path / "cut.amc"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError) as info:
        parse_amc(path, skeleton)
    assert info.value.line == data[: len(data) // 2].count(b"\n") + 1


def test_empty_files(tmp_path, skeleton):
    path = tmp_path / "empty.amc"
    path.write_text("\n  \n")
    with pytest.raises(FormatError, match="empty file"):
        parse_amc(path, skeleton)
    with pytest.raises(FormatError, match="empty file"):
        parse_asf(path)


def _sample_asf_lines(hdm05_sample_dir) -> list[str]:
    return (hdm05_sample_dir / "HDM_dg.asf").read_text(encoding="latin-1").splitlines()


@pytest.mark.parametrize(
    ("old", "new", "reason"),
    [
        ("length ", "     length two", "not a number"),
        ("axis 0 0 20", "     axis 0 0 20  XYQ", "permutation"),
        ("dof rx ry rz", "    dof rx ry l", "unsupported"),
        ("lhipjoint lfemur", "    lhipjoint lfemur wing", "does not define"),
        ("direction ", "     direction 1 0", "needs 3 values"),
        ("direction ", "     direction nan 0 0", "not finite"),
        ("length ", "     length 1e999", "not finite"),
        ("axis 0 0 20", "     axis 0 inf 20  XYZ", "not finite"),
    ],
)
def test_malformed_asf_names_the_line(hdm05_sample_dir, tmp_path, old, new, reason):
    lines = _sample_asf_lines(hdm05_sample_dir)
    index = next(i for i, line in enumerate(lines) if line.strip().startswith(old))
    lines[index] = new
    path = tmp_path / "bad.asf"
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    with pytest.raises(FormatError, match=reason) as info:
        parse_asf(path)
    assert info.value.line == index + 1


@pytest.mark.parametrize("section", [":units", ":root", ":hierarchy"])
def test_a_repeated_section_names_both_lines(hdm05_sample_dir, tmp_path, section):
    lines = _sample_asf_lines(hdm05_sample_dir)
    first = next(i for i, line in enumerate(lines) if line.strip().startswith(section))
    lines.insert(first + 1, section)  # found by fuzzing: the second header crashed the reader
    path = tmp_path / "twice.asf"
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    with pytest.raises(FormatError, match=f"second {section} section .*line {first + 1}") as info:
        parse_asf(path)
    assert info.value.line == first + 2


def test_truncated_asf(hdm05_sample_dir, tmp_path):
    lines = _sample_asf_lines(hdm05_sample_dir)
    path = tmp_path / "cut.asf"
    path.write_text("\n".join(lines[: len(lines) // 2]) + "\n", encoding="latin-1")
    with pytest.raises(FormatError, match="hierarchy|not closed"):
        parse_asf(path)
