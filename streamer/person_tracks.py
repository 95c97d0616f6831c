"""Person tracks: one stream id per person across the frames of a multi-person pose network.

A pose network (DepthAI's keypoint models) reports the people of each camera frame in no fixed order, so
"the first detection" is not one person from frame to frame.  Each person is followed by the centre of
their torso (the median of the shoulders and hips, else of whatever joints are seen) in 3-D: each frame's
detections are matched one to one to the tracks seen lately, nearest to where each track's own motion puts
it first (so two people who pass each other keep their tracks), within a distance that grows with the time
since the track was last seen.  A detection lying on another of its frame (the network reporting one person
twice) is dropped first, a detection left over starts a new track, and a track not seen for ``max_gap_s``
ends.
A camera clock that steps back moves every track's last sighting with it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from .layouts import get_layout

_TORSO = ("left_shoulder", "right_shoulder", "left_hip", "right_hip")


@dataclass
class Track:
    """One followed person: its id, where its torso was last seen, when, and how fast it moved (m/s, (3,))."""

    id: int
    centre: np.ndarray
    last_t: float
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))


def torso_joints(layout: str) -> np.ndarray:
    """Indices of the shoulders and hips in ``layout``'s joints."""
    names = get_layout(layout).joints
    return np.asarray([names.index(n) for n in _TORSO if n in names], np.int64)


def person_centre(joints: np.ndarray, torso: np.ndarray) -> np.ndarray:
    """The median of the seen torso joints, else of every seen joint; NaN when none is seen.  Shape (3,).

    The median, not the mean: one joint's depth from the wall behind a person (stereo at a silhouette's edge)
    moved the mean of four by half a metre, out of the person's track's reach, onto a new stream.
    """
    seen = ~np.isnan(joints).any(axis=1)
    use = torso[seen[torso]] if seen[torso].any() else np.flatnonzero(seen)
    return np.median(joints[use], axis=0) if len(use) else np.full(3, np.nan, joints.dtype)


class PersonTracker:
    """Assigns each frame's detections to persistent track ids.

    Parameters
    ----------
    max_jump_m : float
        How far a torso may move between two consecutive frames and stay one person.
    max_speed_m_s : float
        How fast a person may move while unseen: a track last seen ``dt`` seconds ago takes detections
        within ``max_jump_m + max_speed_m_s * dt`` of where its motion puts it.
    max_gap_s : float
        A track not seen for longer ends (:meth:`expire`); the person, if they come back, is a new track.
    duplicate_m : float
        A detection within this of one before it in the same frame is that person reported twice (two
        people's torsos are rarely closer: two hugging lose one's frames), dropped before any matching.
    """

    def __init__(self, max_jump_m: float = 0.5, max_speed_m_s: float = 2.0, max_gap_s: float = 1.0,
                 duplicate_m: float = 0.25):
        self.max_jump_m = float(max_jump_m)
        self.max_speed_m_s = float(max_speed_m_s)
        self.max_gap_s = float(max_gap_s)
        self.duplicate_m = float(duplicate_m)
        self.tracks: list[Track] = []
        self._next_id = 0
        self._last_t: float | None = None

    def assign(self, centres: np.ndarray, t: float) -> list[int | None]:
        """Track ids of one frame's detections, centres (P, 3) at time ``t``; None for a detection with no
        centre, or one that duplicates another of the frame.  The tracks matched (or started) were last seen
        there and then."""
        self._follow_clock(t)
        ids: list[int | None] = [None] * len(centres)
        found = self._distinct(centres)
        if self.tracks and len(found):
            ages = np.maximum(t - np.asarray([k.last_t for k in self.tracks]), 0.0)
            predicted = np.stack([k.centre + k.velocity * min(age, self.max_gap_s)
                                  for k, age in zip(self.tracks, ages)])
            distance = np.linalg.norm(centres[found, None, :] - predicted[None, :, :], axis=2)
            reach = self.max_jump_m + self.max_speed_m_s * ages
            rows, cols = linear_sum_assignment(np.where(distance <= reach, distance, 1e9))
            for r, c in zip(rows, cols):
                if distance[r, c] <= reach[c]:
                    ids[found[r]] = self.tracks[c].id
                    self._seen(self.tracks[c], centres[found[r]], t, ages[c])
        for k in found:
            if ids[k] is None:
                ids[k] = self._next_id
                self.tracks.append(Track(self._next_id, centres[k], t))
                self._next_id += 1
        return ids

    def _distinct(self, centres: np.ndarray) -> np.ndarray:
        """Indices of the detections with a centre, but for those within ``duplicate_m`` of one before them:
        one person reported twice, whose second report must not take another track's person."""
        kept: list[int] = []
        for k in np.flatnonzero(~np.isnan(centres).any(axis=1)):
            if all(np.linalg.norm(centres[k] - centres[j]) >= self.duplicate_m for j in kept):
                kept.append(int(k))
        return np.asarray(kept, np.intp)

    def _seen(self, track: Track, centre: np.ndarray, t: float, age: float) -> None:
        if age > 0:
            # Smoothed, and no faster than a person: one jittered torso must not fling the prediction.
            moved = 0.5 * track.velocity + 0.5 * (centre - track.centre) / age
            speed = np.linalg.norm(moved)
            track.velocity = moved if speed <= self.max_speed_m_s else moved * (self.max_speed_m_s / speed)
        track.centre, track.last_t = centre, t

    def _follow_clock(self, t: float) -> None:
        """A clock stepped back (a camera re-synchronising) moves every sighting back with it, so tracks keep
        their ages instead of reaching nowhere (a negative age) and never expiring."""
        if self._last_t is not None and t < self._last_t:
            for track in self.tracks:
                track.last_t += t - self._last_t
        self._last_t = t

    def expire(self, t: float) -> list[Track]:
        """The tracks not seen for over ``max_gap_s`` at time ``t``, which are forgotten."""
        self._follow_clock(t)
        gone = [track for track in self.tracks if t - track.last_t > self.max_gap_s]
        self.tracks = [track for track in self.tracks if t - track.last_t <= self.max_gap_s]
        return gone
