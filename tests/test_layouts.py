"""Layout mappings into COCO-17, the camera's layout: which joint each COCO point is, on names and on real data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tabow.streamer.datasets import load_hdm05
from tabow.streamer.generated import MotionGenerator
from tabow.streamer.layouts import LAYOUTS, convert, get_layout, mapping, reaches

COCO = get_layout("coco-17").joints
# A body-tracking layout's name for each COCO limb joint (HDM05: the bone that ends at the joint).
KINECT_NAMES = {f"{side}_{part}": f"{part}_{side}" for side in ("left", "right")
                for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")}
HDM05_NAMES = {f"{side}_{part}": f"{side[0]}{bone}" for side in ("left", "right")
               for part, bone in (("shoulder", "clavicle"), ("elbow", "humerus"), ("wrist", "wrist"),
                                  ("hip", "hipjoint"), ("knee", "femur"), ("ankle", "tibia"))}


@pytest.mark.parametrize("source, names", [("kinect-v1", KINECT_NAMES), ("kinect-v2", KINECT_NAMES),
                                           ("msr-action3d", KINECT_NAMES), ("hdm05", HDM05_NAMES)])
def test_each_coco_point_is_the_same_joint_of_the_source_and_the_face_its_head(source, names):
    joints = get_layout(source).joints
    mapped = [joints[i] for i in mapping(source, "coco-17")]
    assert mapped[:5] == ["head"] * 5
    assert mapped[5:] == [names[coco] for coco in COCO[5:]]


def test_msr_action3d_into_coco_goes_through_kinect_v1():
    positions = np.random.default_rng(0).normal(size=(4, 20, 3))
    np.testing.assert_array_equal(convert(positions, "msr-action3d", "coco-17"),
                                  convert(convert(positions, "msr-action3d", "kinect-v1"), "kinect-v1", "coco-17"))


def test_a_clip_in_another_layout_keeps_its_frames_and_labels():
    clip = MotionGenerator(seed=0).stream(n_segments=2)
    coco = clip.in_layout("coco-17")
    assert coco.layout == "coco-17" and coco.positions.shape == (clip.n_frames, 17, 3)
    np.testing.assert_array_equal(coco.positions[:, 9], clip.positions[:, get_layout("kinect-v1").joints.index(
        "wrist_left")])
    np.testing.assert_array_equal(coco.frame_labels, clip.frame_labels)
    assert clip.in_layout("kinect-v1") is clip
    with pytest.raises(KeyError, match="no mapping from layout 'coco-17' to 'kinect-v1'"):
        coco.in_layout("kinect-v1")


def test_hdm05_in_coco_17_has_a_persons_limb_lengths(hdm05_dir):
    clip = load_hdm05(hdm05_dir, actors=["bd"])[0].in_layout("coco-17")
    positions = clip.positions

    def length(a: str, b: str) -> float:
        return float(np.median(np.linalg.norm(positions[:, COCO.index(a)] - positions[:, COCO.index(b)], axis=1)))

    for side in ("left", "right"):
        assert 0.2 < length(f"{side}_shoulder", f"{side}_elbow") < 0.4
        assert 0.22 < length(f"{side}_elbow", f"{side}_wrist") < 0.35  # the whole forearm, not the radius's 0.17
        assert 0.3 < length(f"{side}_hip", f"{side}_knee") < 0.55
        assert 0.3 < length(f"{side}_knee", f"{side}_ankle") < 0.55
    assert 0.25 < length("left_shoulder", "right_shoulder") < 0.5
    assert 0.1 < length("left_hip", "right_hip") < 0.35


def test_the_shared_mappings_cannot_be_changed_by_a_caller():
    index = mapping("kinect-v2", "kinect-v1")
    with pytest.raises(ValueError, match="read-only"):
        index[0] = 24
    assert mapping("kinect-v2", "kinect-v1")[0] == 0


def test_convert_refuses_positions_that_are_not_the_source_layouts_joints():
    with pytest.raises(ValueError, match=r"shape \(31, 3\); layout 'kinect-v2' takes \(\.\.\., 25, 3\)"):
        convert(np.zeros((31, 3)), "kinect-v2", "kinect-v1")
    with pytest.raises(ValueError, match="takes"):
        convert(np.zeros((25, 2)), "kinect-v2", "kinect-v1")
    assert convert(np.zeros((25, 3)).tolist(), "kinect-v2", "kinect-v1").shape == (20, 3)  # a list is taken
    assert not reaches("bogus", "bogus") and reaches("kinect-v1", "kinect-v1")


def layout_rows() -> str:
    """The rows of docs/protocol.md's table of layouts, from the registry: each layout's joints in wire order."""
    rows = []
    for layout in LAYOUTS.values():
        names = ", ".join(f"{i} {name}" + (" (root)" if i == layout.root else "")
                          for i, name in enumerate(layout.joints))
        rows.append(f"| `{layout.name}` | {layout.n_joints} | {names} |")
    return "\n".join(rows) + "\n"


def test_the_protocols_table_of_layouts_is_the_registrys():
    """A producer takes the joint order from the docs alone: they must not drift from the code's."""
    text = Path(__file__).resolve().parents[1].joinpath("docs", "protocol.md").read_text()
    header = "| layout | J | joints in wire order (index, name) |\n|---|---|---|\n"
    assert header + layout_rows() in text, f"docs/protocol.md's table of layouts should read:\n{header}{layout_rows()}"
