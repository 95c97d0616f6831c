"""Person tracks: one stream id per person across the frames of a multi-person pose network.

A pose network (DepthAI's keypoint models) reports the people of each camera frame in no fixed order, so
"the first detection" is not one person from frame to frame.  Each person is followed by the centre of
their torso (shoulders and hips, else whatever joints are seen) in 3-D: each frame's detections are
matched one to one to the tracks seen lately, nearest first, within a distance that grows with the time
since the track was last seen; a detection left over starts a new track, and a track not seen for
``max_gap_s`` ends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from .layouts import get_layout

_TORSO = ("left_shoulder", "right_shoulder", "left_hip", "right_hip")


@dataclass
class Track:
    """One followed person: its id, where its torso was last seen, and when."""

    id: int
    centre: np.ndarray
    last_t: float


def torso_joints(layout: str) -> np.ndarray:
    """Indices of the shoulders and hips in ``layout``'s joints."""
    names = get_layout(layout).joints
    return np.asarray([names.index(n) for n in _TORSO if n in names], np.int64)


def person_centre(joints: np.ndarray, torso: np.ndarray) -> np.ndarray:
    """The mean of the seen torso joints, else of every seen joint; NaN when none is seen.  Shape (3,)."""
    seen = ~np.isnan(joints).any(axis=1)
    use = torso[seen[torso]] if seen[torso].any() else np.flatnonzero(seen)
    return joints[use].mean(axis=0) if len(use) else np.full(3, np.nan, joints.dtype)


class PersonTracker:
    """Assigns each frame's detections to persistent track ids.

    Parameters
    ----------
    max_jump_m : float
        How far a torso may move between two consecutive frames and stay one person.
    max_speed_m_s : float
        How fast a person may move while unseen: a track last seen ``dt`` seconds ago takes detections
        within ``max_jump_m + max_speed_m_s * dt``.
    max_gap_s : float
        A track not seen for longer ends (:meth:`expire`); the person, if they come back, is a new track.
    """

    def __init__(self, max_jump_m: float = 0.5, max_speed_m_s: float = 2.0, max_gap_s: float = 1.0):
        self.max_jump_m = float(max_jump_m)
        self.max_speed_m_s = float(max_speed_m_s)
        self.max_gap_s = float(max_gap_s)
        self.tracks: list[Track] = []
        self._next_id = 0

    def assign(self, centres: np.ndarray, t: float) -> list[int | None]:
        """Track ids of one frame's detections, centres (P, 3) at time ``t``; None for a detection with no
        centre.  The tracks matched (or started) were last seen there and then."""
        ids: list[int | None] = [None] * len(centres)
        found = np.flatnonzero(~np.isnan(centres).any(axis=1))
        if self.tracks and len(found):
            known = np.stack([track.centre for track in self.tracks])
            distance = np.linalg.norm(centres[found, None, :] - known[None, :, :], axis=2)
            reach = self.max_jump_m + self.max_speed_m_s * (t - np.asarray([k.last_t for k in self.tracks]))
            rows, cols = linear_sum_assignment(np.where(distance <= reach, distance, 1e9))
            for r, c in zip(rows, cols):
                if distance[r, c] <= reach[c]:
                    ids[found[r]] = self.tracks[c].id
                    self.tracks[c].centre, self.tracks[c].last_t = centres[found[r]], t
        for k in found:
            if ids[k] is None:
                ids[k] = self._next_id
                self.tracks.append(Track(self._next_id, centres[k], t))
                self._next_id += 1
        return ids

    def expire(self, t: float) -> list[Track]:
        """The tracks not seen for over ``max_gap_s`` at time ``t``, which are forgotten."""
        gone = [track for track in self.tracks if t - track.last_t > self.max_gap_s]
        self.tracks = [track for track in self.tracks if t - track.last_t <= self.max_gap_s]
        return gone
