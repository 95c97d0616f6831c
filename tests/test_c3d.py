"""C3D marker files: the reader in every number format, the marker skeleton, and HDM05's own C3D take."""

from __future__ import annotations

import json

import numpy as np
import pytest

from c3d_writer import DEC, INTEL, MIPS, write_c3d
from tabow.models.bundle import ModelBundle
from tabow.streamer.acclaim import read_asf_amc
from tabow.streamer.c3d import read_c3d
from tabow.streamer.clip import load_clip
from tabow.streamer.errors import FormatError
from tabow.streamer.generated import ACTIONS, MotionGenerator
from tabow.streamer.layouts import HDM05, KINECT_V1
from tabow.streamer.marker_skeleton import BELL_HIP, read_c3d_clip
from tabow.tools.cli import main
from tabow.tools.live import read_dataset_file

SAMPLE = "HDM_dg_06-03_03_120"


def random_take(n_frames=5, n_markers=3, seed=0):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-2000, 2000, size=(n_frames, n_markers, 3))
    residuals = np.where(rng.random((n_frames, n_markers)) < 0.2, -1.0, 0.0)
    return points, residuals


@pytest.mark.parametrize("processor", [INTEL, DEC, MIPS])
@pytest.mark.parametrize("scale", [-0.1, 0.1])
def test_markers_read_back_in_every_number_format(tmp_path, processor, scale):
    points, residuals = random_take()
    path = write_c3d(tmp_path / "take.c3d", points, residuals, ["Anna:LELB", "Anna:RELB", "T10"], rate=100.0,
                     processor=processor, scale=scale, first_frame=41, analog=3)
    markers = read_c3d(path)
    assert markers.labels == ("LELB", "RELB", "T10")
    assert (markers.rate, markers.first_frame, markers.n_frames, markers.up) == (100.0, 41, 5, "+Z")
    np.testing.assert_array_equal(markers.seen, residuals >= 0)
    # Integers hold the coordinates to half the scale; DEC and IEEE floats to float32's precision.
    tolerance = abs(scale) / 2 + 1e-3 if scale > 0 else 2e-4
    np.testing.assert_allclose(markers.points, points / 1000, atol=tolerance / 1000 + 1e-6)


def test_units_scale_to_metres(tmp_path):
    points, residuals = random_take()
    markers = read_c3d(write_c3d(tmp_path / "m.c3d", points / 1000, residuals, ["A", "B", "C"], units="m"))
    np.testing.assert_allclose(markers.points, points / 1000, rtol=1e-6)


def _labels_dims(data: bytes, size: int) -> bytes:
    dims = data.index(b"LABELS") + len("LABELS") + 4  # the offset word, the type and the count of dimensions
    return data[:dims] + bytes([size, size]) + data[dims + 2:]


def _patch_after(data: bytes, name: bytes, skip: int, value: bytes) -> bytes:
    at = data.index(name) + len(name) + skip
    return data[:at] + value + data[at + len(value):]


MALFORMED = {
    "truncated": (lambda b: b[:-40], "the header says 5 frames from 1, the data holds 4"),
    "not c3d": (lambda b: b[:1] + b"\x00" + b[2:], "not a C3D file"),
    "processor": (lambda b: b[:515] + bytes([99]) + b[516:], "unknown processor type 99"),
    "short": (lambda b: b[:100], "100 bytes is shorter than a C3D header block"),
    # LABELS claims a 255 × 255 array, more bytes than the parameter section holds.
    "runs past": (lambda b: _labels_dims(b, 255), "parameter LABELS at byte .* runs past the parameter section"),
    "backwards": (lambda b: _patch_after(b, b"USED", 0, b"\xf0\xff"), "parameter entry USED at byte .* points back"),
    "data start": (lambda b: _patch_after(b, b"DATA_START", 4, b"\x01\x00"), "the frames start at block 1"),
}


@pytest.mark.parametrize("case", MALFORMED)
def test_malformed_files_name_the_file_and_what_is_wrong(tmp_path, case):
    points, residuals = random_take()
    path = write_c3d(tmp_path / "take.c3d", points, residuals, ["A", "B", "C"])
    mutate, message = MALFORMED[case]
    path.write_bytes(mutate(path.read_bytes()))
    with pytest.raises(FormatError, match=message) as error:
        read_c3d(path)
    assert error.value.path == str(path)


def test_a_seen_marker_with_a_non_finite_coordinate_is_refused_an_unseen_one_is_not(tmp_path):
    points, residuals = random_take()
    residuals[:] = 0.0
    points[2, 1, 0] = np.nan
    with pytest.raises(FormatError, match="frame 3: marker B has a non-finite value"):
        read_c3d(write_c3d(tmp_path / "nan.c3d", points, residuals, ["A", "B", "C"]))
    residuals[2, 1] = -1.0
    assert not read_c3d(write_c3d(tmp_path / "unseen.c3d", points, residuals, ["A", "B", "C"])).seen[2, 1]


def test_unknown_units_a_zero_scale_and_missing_labels_are_refused(tmp_path):
    points, residuals = random_take()
    with pytest.raises(FormatError, match="POINT:UNITS 'ft'"):
        read_c3d(write_c3d(tmp_path / "ft.c3d", points, residuals, ["A", "B", "C"], units="ft"))
    with pytest.raises(FormatError, match="POINT:SCALE 0.0 gives no coordinates"):
        read_c3d(write_c3d(tmp_path / "scale.c3d", points, residuals, ["A", "B", "C"], scale=0.0))
    with pytest.raises(FormatError, match="POINT:LABELS names 2 of the 3 markers"):
        read_c3d(write_c3d(tmp_path / "labels.c3d", points, residuals, ["A", "B"]))


# A full-body marker set around an upright body facing +z (y up), left at +x, in millimetres.
BODY_MM = {
    "LFHD": (60, 1700, 80), "RFHD": (-60, 1700, 80), "LBHD": (60, 1680, -60), "RBHD": (-60, 1680, -60),
    "C7": (0, 1450, -80), "CLAV": (0, 1420, 60), "T10": (0, 1200, -110), "STRN": (0, 1250, 90),
    "LSHO": (180, 1430, 0), "LELB": (200, 1150, -20), "LWRA": (230, 900, 30), "LWRB": (190, 900, -30),
    "LFIN": (210, 800, 0), "RSHO": (-180, 1430, 0), "RELB": (-200, 1150, -20), "RWRA": (-230, 900, 30),
    "RWRB": (-190, 900, -30), "RFIN": (-210, 800, 0), "LASI": (120, 1000, 100), "RASI": (-120, 1000, 100),
    "LPSI": (80, 1000, -80), "RPSI": (-80, 1000, -80), "LKNE": (100, 500, 20), "LANK": (100, 80, -20),
    "LTOE": (100, 20, 120), "RKNE": (-100, 500, 20), "RANK": (-100, 80, -20), "RTOE": (-100, 20, 120),
}


def body_take(tmp_path, name="body.c3d", up="+Y", unseen=(), n_frames=4, labels=None):
    points = np.repeat(np.asarray(list(BODY_MM.values()), dtype=float)[None], n_frames, axis=0)
    if up == "+Z":  # the same body in a z-up lab: y-up (x, y, z) is z-up (x, -z, y)
        points = np.stack([points[..., 0], -points[..., 2], points[..., 1]], axis=-1)
    residuals = np.zeros(points.shape[:2])
    for frame, marker in unseen:
        residuals[frame, list(BODY_MM).index(marker)] = -1.0
    return write_c3d(tmp_path / name, points, residuals, labels or [f"Subject:{m}" for m in BODY_MM],
                     y_screen=None if up == "+Z" else up)


def joint(clip, name, frame=0):
    return clip.positions[frame, KINECT_V1.index(name)]


def test_joints_are_their_markers_means_and_the_hips_bells_regression(tmp_path):
    clip = read_c3d_clip(body_take(tmp_path))
    assert clip.layout == "kinect-v1" and clip.fps == 120.0 and clip.valid.all()
    np.testing.assert_allclose(joint(clip, "wrist_left"), [0.21, 0.9, 0.0], atol=1e-6)
    np.testing.assert_allclose(joint(clip, "head"), [0.0, 1.69, 0.01], atol=1e-6)
    np.testing.assert_allclose(joint(clip, "elbow_right"), [-0.2, 1.15, -0.02], atol=1e-6)
    # Front markers 0.24 m apart at height 1 m, 0.1 m forward: the hip 36 % of that to the side, 19 % behind,
    # 30 % below their midpoint.
    side, behind, below = BELL_HIP
    np.testing.assert_allclose(joint(clip, "hip_left"), [side * 0.24, 1 - below * 0.24, 0.1 - behind * 0.24],
                               atol=1e-6)
    np.testing.assert_allclose(joint(clip, "hip_right"), [-side * 0.24, 1 - below * 0.24, 0.1 - behind * 0.24],
                               atol=1e-6)
    np.testing.assert_allclose(joint(clip, "hip_center"), [0, 1 - below * 0.24, 0.1 - behind * 0.24], atol=1e-6)


def test_a_z_up_lab_turns_onto_y_up(tmp_path):
    upright = read_c3d_clip(body_take(tmp_path))
    lab = body_take(tmp_path, "lab.c3d", up="+Z")
    assert read_c3d(lab).up == "+Z"
    np.testing.assert_allclose(read_c3d_clip(lab).positions, upright.positions, atol=1e-6)
    # Told the wrong axis, the body lies on its back.
    lying = read_c3d_clip(lab, up="+Y")
    assert abs(joint(lying, "head")[1] - joint(lying, "foot_left")[1]) < 0.2


def test_a_joint_is_the_mean_of_its_seen_markers(tmp_path):
    clip = read_c3d_clip(body_take(tmp_path, unseen=[(1, "LWRB"), (2, "RPSI")]))
    full = read_c3d_clip(body_take(tmp_path, "full.c3d"))
    assert clip.valid.all() and np.isfinite(clip.positions).all()
    np.testing.assert_allclose(joint(clip, "wrist_left", 1), np.array(BODY_MM["LWRA"]) / 1000, atol=1e-6)
    np.testing.assert_allclose(joint(clip, "wrist_left", 2), joint(full, "wrist_left", 2), atol=1e-6)
    # One back marker still gives the pelvis's forward direction once the sideways part is projected out.
    np.testing.assert_allclose(clip.positions[2], full.positions[2], atol=1e-6)


@pytest.mark.parametrize("marker, lost", [("LFIN", {"hand_left"}), ("LASI", {"hip_left", "hip_right", "hip_center"}),
                                          ("C7", set())])
def test_a_joint_none_of_whose_markers_was_seen_is_lost_and_the_others_stay(tmp_path, marker, lost):
    clip = read_c3d_clip(body_take(tmp_path, unseen=[(1, marker)]))
    full = read_c3d_clip(body_take(tmp_path, "full.c3d"))
    assert clip.valid.all()
    lost_joints = {name for k, name in enumerate(KINECT_V1.joints) if np.isnan(clip.positions[1, k]).any()}
    assert lost_joints == lost
    kept = [k for k, name in enumerate(KINECT_V1.joints) if name not in lost and name != "shoulder_center"]
    np.testing.assert_allclose(clip.positions[1, kept], full.positions[1, kept], atol=1e-6)
    np.testing.assert_array_equal(clip.positions[[0, 2, 3]], full.positions[[0, 2, 3]])


def test_a_frame_with_no_marker_seen_is_not_valid(tmp_path):
    clip = read_c3d_clip(body_take(tmp_path, unseen=[(2, marker) for marker in BODY_MM]))
    assert clip.valid.tolist() == [True, True, False, True]
    assert not clip.positions[2].any()


def test_a_marker_set_without_a_skeletons_markers_names_them(tmp_path):
    labels = [m.replace("LWRB", "LWRX").replace("RASI", "RFWX") for m in BODY_MM]
    with pytest.raises(FormatError, match="no marker RASI/RFWT, LWRB of the full-body marker set"):
        read_c3d_clip(body_take(tmp_path, labels=labels))
    with pytest.raises(FormatError, match="up axis 'UP'"):
        read_c3d_clip(body_take(tmp_path), up="up")


def test_hdm05s_c3d_take_reads_as_its_markers(hdm05_sample_dir):
    markers = read_c3d(hdm05_sample_dir / f"{SAMPLE}.c3d")
    assert markers.points.shape == (202, 44, 3) and markers.seen.all()
    assert (markers.rate, markers.first_frame, markers.up) == (120.0, 2925, "+Z")
    assert {"LFHD", "C7", "LFWT", "RBWT", "LTOE"} <= set(markers.labels)


def test_hdm05s_c3d_skeleton_lies_on_its_asf_amc_skeleton_up_to_a_turn_about_the_vertical(hdm05_sample_dir):
    """The same 202 frames as markers and as skeleton angles: the marker skeleton, rigidly aligned with the
    ASF/AMC one (a joint is a bone's end), lies within marker-on-skin distances of it, and the alignment keeps
    the vertical (the two captures' axes differ by a turn about it)."""
    clip = read_dataset_file(hdm05_sample_dir / f"{SAMPLE}.c3d")
    amc = read_asf_amc(hdm05_sample_dir / "HDM_dg.asf", hdm05_sample_dir / f"{SAMPLE}.amc")
    pairs = {"head": "head", "shoulder_center": "lowerneck", "spine": "upperback",
             "shoulder_left": "lclavicle", "elbow_left": "lhumerus", "wrist_left": "lwrist", "hand_left": "lhand",
             "shoulder_right": "rclavicle", "elbow_right": "rhumerus", "wrist_right": "rwrist",
             "hand_right": "rhand", "hip_left": "lhipjoint", "knee_left": "lfemur", "ankle_left": "ltibia",
             "foot_left": "ltoes", "hip_right": "rhipjoint", "knee_right": "rfemur", "ankle_right": "rtibia",
             "foot_right": "rtoes"}
    ours = np.concatenate([clip.positions[:, KINECT_V1.index(k)] for k in pairs]).astype(float)
    theirs = np.concatenate([amc.positions[:, HDM05.index(v)] for v in pairs.values()]).astype(float)
    u, _, vt = np.linalg.svd((ours - ours.mean(0)).T @ (theirs - theirs.mean(0)))
    rotation = (u @ np.diag([1, 1, np.sign(np.linalg.det(u @ vt))]) @ vt).T
    distance = np.linalg.norm((ours - ours.mean(0)) @ rotation.T + theirs.mean(0) - theirs, axis=1)
    assert rotation[1, 1] > 0.999
    assert np.sqrt(np.mean(distance ** 2)) < 0.07
    assert distance.reshape(len(pairs), -1).mean(axis=1).max() < 0.1
    # Bell's regression puts the hip joints, which no marker touches, within 3 cm of the skeleton's.
    hips = [list(pairs).index(h) for h in ("hip_left", "hip_right")]
    assert distance.reshape(len(pairs), -1)[hips].mean() < 0.03


def test_tabow_convert_c3d_writes_each_take_as_a_clip_of_its_actor(hdm05_sample_dir, tmp_path, capsys):
    assert main(["convert", "c3d", "--data", str(hdm05_sample_dir), "--out", str(tmp_path)]) == 0
    assert "wrote 1 clips" in capsys.readouterr().out
    clip = load_clip(tmp_path / f"{SAMPLE}.npz")
    # An uncut take is named by its scene (06-03), which is no class: it has no label.
    assert (clip.layout, clip.label, clip.subject, clip.n_frames, clip.fps) == ("kinect-v1", "", "dg", 202, 120)
    np.testing.assert_array_equal(clip.positions, read_c3d_clip(hdm05_sample_dir / f"{SAMPLE}.c3d").positions)


def test_a_folder_of_c3d_takes_is_read_whatever_the_case_of_their_suffix(tmp_path, capsys):
    (tmp_path / "upper").mkdir()
    body_take(tmp_path / "upper", "TAKE.C3D")
    assert main(["convert", "c3d", "--data", str(tmp_path / "upper"), "--out", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "TAKE.npz").exists()


def test_tabow_replay_and_convert_take_the_up_axis_a_file_does_not_say(tmp_path, capsys):
    lab = body_take(tmp_path, "lab.c3d", up="+Z")
    upright = read_c3d_clip(lab)
    assert main(["convert", "c3d", "--data", str(tmp_path), "--out", str(tmp_path / "y"), "--up", "+y"]) == 0
    lying = load_clip(tmp_path / "y" / "lab.npz")
    np.testing.assert_allclose(lying.positions, read_c3d_clip(lab, up="+Y").positions)
    assert not np.allclose(lying.positions, upright.positions, atol=0.01)
    np.testing.assert_allclose(read_dataset_file(lab, "+Y").positions, lying.positions)
    with pytest.raises(SystemExit):
        main(["replay", str(lab), "--up", "sideways"])
    assert "invalid choice: 'SIDEWAYS'" in capsys.readouterr().err


# Each marker of BODY_MM sits on one joint of the marker skeleton (the pelvis markers on their side's hip).
MARKER_JOINTS = {
    "LFHD": "head", "RFHD": "head", "LBHD": "head", "RBHD": "head", "C7": "shoulder_center",
    "CLAV": "shoulder_center", "T10": "spine", "STRN": "spine", "LASI": "hip_left", "RASI": "hip_right",
    "LPSI": "hip_left", "RPSI": "hip_right",
    **{f"{s}{m}": f"{joint}_{side}" for s, side in (("L", "left"), ("R", "right"))
       for m, joint in (("SHO", "shoulder"), ("ELB", "elbow"), ("WRA", "wrist"), ("WRB", "wrist"), ("FIN", "hand"),
                        ("KNE", "knee"), ("ANK", "ankle"), ("TOE", "foot"))},
}


def generated_c3d_takes(folder, static_dir):
    """The generator's library as HDM05-named C3D takes: each marker follows its joint at its BODY_MM offset."""
    static = read_c3d_clip(body_take(static_dir)).positions[0]
    joints = [KINECT_V1.index(MARKER_JOINTS[m]) for m in BODY_MM]
    offsets = np.asarray(list(BODY_MM.values())) / 1000.0 - static[joints]
    actors = {"s1": "aa", "s2": "bb", "s3": "cc"}
    folder.mkdir()
    for k, clip in enumerate(MotionGenerator(seed=4).library(n_per_class=3, n_subjects=3)):
        points = clip.positions[:, joints] + offsets
        write_c3d(folder / f"HDM_{actors[clip.subject]}_{clip.label}_{k:02d}_30.c3d", points * 1000.0,
                  np.zeros(points.shape[:2]), [f"Subject:{m}" for m in BODY_MM], rate=clip.fps, y_screen="+Y")


def test_tabow_train_and_eval_take_a_folder_of_c3d_takes(tmp_path, capsys):
    folder = tmp_path / "takes"
    generated_c3d_takes(folder, tmp_path)
    model = tmp_path / "model.npz"
    assert main(["train", "c3d", "--data", str(folder), "--out", str(model), "--words", "16",
                 "--windows", "1.0"]) == 0
    trained = ModelBundle.load(model)
    assert set(trained.classes) == set(ACTIONS) and trained.input_layout == "kinect-v1"
    assert len(trained.library) == 3 * len(ACTIONS)
    assert main(["train", "c3d", "--data", str(folder), "--subjects", "aa", "--out", str(model)]) == 0
    assert len(ModelBundle.load(model).library) == len(ACTIONS)
    capsys.readouterr()
    report = tmp_path / "eval.json"
    assert main(["eval", "c3d", "--data", str(folder), "--train-subjects", "aa", "bb", "--methods",
                 "ta-bow+1nn-euclidean", "--words", "16", "--json", str(report)]) == 0
    assert "| ta-bow+1nn-euclidean |" in capsys.readouterr().out
    result = json.loads(report.read_text())
    assert (result["dataset"], result["protocol"]) == ("c3d", "cross-subject")
    # Seven generated actions, one clip each of the held-out actor: far above chance (1/7) when the markers make
    # a skeleton the features can tell apart.
    assert result["results"][0]["accuracy"]["mean"] >= 0.7
    with pytest.raises(SystemExit, match="tabow eval c3d: give --train-subjects"):
        main(["eval", "c3d", "--data", str(folder)])
