"""Small numpy-generated skeleton clips for the models' tests (independent of streamer.generated).

A clip is forward kinematics over a layout's tree: every bone swings around a
rest direction with a class-specific frequency and phase, so classes differ in
their pose sequences while a performer's bone lengths stay constant.
"""

from __future__ import annotations

import numpy as np

from tabow.streamer.clip import Clip
from tabow.streamer.layouts import get_layout


# Where a clip's root is by default (metres).
PLACEMENT = np.array([0.1, 0.9, 2.0])


def rest_lengths(layout: str, scale: float = 1.0, seed: int = 0) -> np.ndarray:
    """Bone length per child joint (root 0)."""
    lengths = np.random.default_rng(seed).uniform(0.08, 0.35, get_layout(layout).n_joints) * scale
    lengths[get_layout(layout).root] = 0
    return lengths


def motion_clip(
    layout: str,
    label: int,
    n_frames: int = 60,
    fps: float = 30.0,
    scale: float = 1.0,
    seed: int = 0,
    rotation: np.ndarray | None = None,
    offset: np.ndarray | None = None,
) -> Clip:
    """One clip of class ``label``; ``seed`` varies the performer's timing noise, not the class pattern."""
    lay = get_layout(layout)
    pattern = np.random.default_rng(1000 + label)
    rest = pattern.normal(size=(lay.n_joints, 3))
    swing = pattern.normal(size=(lay.n_joints, 3)) * 0.8
    freq = pattern.uniform(0.3, 1.5, size=(lay.n_joints, 1))
    phase = pattern.uniform(0, 2 * np.pi, size=(lay.n_joints, 1))
    jitter = np.random.default_rng(seed).normal(scale=0.05, size=(n_frames, lay.n_joints, 3))
    t = np.linspace(0, 2 * np.pi, n_frames)
    wave = np.sin(freq[None] * t[:, None, None] + phase[None])  # (T, J, 1)
    direction = rest[None] + swing[None] * wave + jitter
    direction /= np.linalg.norm(direction, axis=2, keepdims=True)
    lengths = rest_lengths(layout, scale)
    positions = np.zeros((n_frames, lay.n_joints, 3))
    for parent, child in lay.bones():
        positions[:, child] = positions[:, parent] + direction[:, child] * lengths[child]
    if rotation is not None:
        positions = positions @ rotation.T
    # Placed before a camera: a joint exactly at (0, 0, 0) is Kinect's mark of a lost joint, live and offline.
    positions = positions + (PLACEMENT if offset is None else offset)
    return Clip(positions, fps, layout, label=f"c{label}", subject=f"s{seed}", source=f"synthetic-{label}-{seed}")


def labelled_clips(layout: str, n_classes: int, per_class: int, n_frames: int = 60, seed: int = 0) -> list[Clip]:
    """``per_class`` clips of each of ``n_classes`` classes, different performers' noise each."""
    return [
        motion_clip(layout, c, n_frames=n_frames, seed=seed + 100 * c + k)
        for c in range(n_classes)
        for k in range(per_class)
    ]
