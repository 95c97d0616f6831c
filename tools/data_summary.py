"""``tabow inspect CLIP`` and ``tabow inspect RECORDING``: what a clip file or a recording holds.

Someone handed a folder of ``.npz`` files wants to know which are clips, which recordings, and what each
holds before replaying or training on it: layout, frames, rate, labels, how much tracking was lost, and for
a recording its streams and their dropped frames.  Files are read and validated as replay and training
read them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tabow.models.frames import usable_frames
from tabow.streamer.clip import Clip, load_clip
from tabow.streamer.layouts import get_layout
from tabow.streamer.recording import read_recording


def clip_summary(path: str | Path) -> dict[str, Any]:
    """A JSON-serialisable account of the clip file at ``path``; raises ``FormatError`` as loading does."""
    clip = load_clip(path)
    # A frame of no joint at all is lost tracking however the clip's mask has it, as in a recording; a joint
    # is lost as the live engine has it (NaN, inf or exactly zero, a root-relative skeleton's root excepted).
    lost = get_layout(clip.layout).lost(clip.positions)
    valid = clip.valid_mask() & ~lost.all(axis=1)
    complete = valid & ~lost.any(axis=1)
    info = {"path": str(path), "kind": "clip", "layout": clip.layout, "frames": clip.n_frames, "fps": clip.fps,
            "duration_s": clip.duration, "label": clip.label, "subject": clip.subject,
            "lost_tracking_frames": int((~valid).sum()), "lost_joint_frames": int((valid & ~complete).sum()),
            "usable_frames": int(usable_frames(clip).sum())}
    if clip.frame_labels is not None:
        info["frame_label_seconds"] = _label_seconds(clip)
    return info


def _label_seconds(clip: Clip) -> dict[str, float]:
    """Seconds of each frame label of a continuous recording ('' for no action)."""
    names, counts = np.unique(clip.frame_labels, return_counts=True)
    return {str(name): float(count / clip.fps) for name, count in zip(names, counts)}


# A stream whose source "started over" this often is more likely two sources sending under one name, whose
# seqs and clocks alternate: the recording keeps their frames interleaved, as they came.
MANY_RESTARTS = 10
TWO_SOURCES = ("(two sources sending under one name? tabow serve follows one and counts the other's frames as "
               "shared_name_frames; tabow convert splits this stream into a clip per run), ")


def recording_summary(path: str | Path) -> dict[str, Any]:
    """A JSON-serialisable account of the recording at ``path``; raises ``FormatError`` as replay does."""
    streams = []
    for s in read_recording(path).streams:
        restarts, changes = (s.restarts(), s.rate_changes()) if s.n_frames else ([], [])
        runs = s.runs(restarts, changes) if s.n_frames else []
        seqs = [np.unique(s.seq[run]) for run in runs]
        dropped = sum(int(q[-1] - q[0]) + 1 - len(q) for q in seqs)
        # Per run: a source that started over may have started its clock over too.
        times = s.seconds()
        duration = sum(float(times[run].max() - times[run].min()) for run in runs)
        streams.append({"stream": s.stream, "layout": s.layout, "frames": s.n_frames,
                        "restarts": len(restarts), "rate_changes": len(changes), "duration_s": duration,
                        "clock_units_per_s": s.clock_scale(),
                        "fps": float(np.median(s.fps)) if s.n_frames else None, "dropped": dropped,
                        "lost_tracking_frames": int(np.isnan(s.joints).all(axis=(1, 2)).sum()),
                        "ended": s.eos_seq is not None})
    return {"path": str(path), "kind": "recording", "streams": streams}


def describe_clip(info: dict[str, Any]) -> str:
    """The clip summary as a few lines for a person."""
    named = ", ".join(f"{key} {info[key]!r}" if info[key] else f"no {key}" for key in ("label", "subject"))
    lines = [f"{info['path']}: clip, layout {info['layout']}, {info['frames']} frames at {info['fps']:g} fps "
             f"({info['duration_s']:.1f} s); {named}",
             f"  lost tracking in {info['lost_tracking_frames']} frames, some joints lost in "
             f"{info['lost_joint_frames']}"]
    if info["frames"] == 0:
        lines.append("  no frames: nothing to replay or train on")
    elif info["usable_frames"] < 2:
        lines.append(f"  {info['usable_frames']} usable frames (marked valid, at most a quarter of their joints "
                     "lost): training and evaluation, which take only those, leave it out")
    if "frame_label_seconds" in info:
        lines.append("  frame labels: " + ", ".join(f"{name or '(no action)'} {seconds:.1f} s"
                                                  for name, seconds in info["frame_label_seconds"].items()))
    return "\n".join(lines)


def describe_recording(info: dict[str, Any]) -> str:
    """The recording summary as a few lines for a person."""
    lines = [f"{info['path']}: recording of {len(info['streams'])} stream(s)"]
    for s in info["streams"]:
        rate = "" if s["fps"] is None else f" at {s['fps']:g} fps"
        lines.append(f"  {s['stream']}: layout {s['layout']}, {s['frames']} frames{rate} ({s['duration_s']:.1f} s), "
                     f"{s['dropped']} dropped, lost tracking in {s['lost_tracking_frames']}, "
                     + (f"its source started over {s['restarts']} time(s), " if s["restarts"] else "")
                     + (TWO_SOURCES if s["restarts"] >= MANY_RESTARTS else "")
                     + (f"its frame rate changed {s['rate_changes']} time(s), " if s["rate_changes"] else "")
                     + (f"its clock t not in seconds ({s['clock_units_per_s']:.4g} a second), "
                        if s["clock_units_per_s"] != 1.0 else "")
                     + ("ended" if s["ended"] else "no end-of-stream"))
    return "\n".join(lines)
