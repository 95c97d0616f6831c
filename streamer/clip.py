"""The ``Clip`` record and the project's own clip file (``.npz``, never pickled)."""

from __future__ import annotations

import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FormatError
from .layouts import convert, get_layout
from .npz import open_npz, write_npz

CLIP_KEYS = ("positions", "fps", "layout", "label", "subject")
OPTIONAL_CLIP_KEYS = ("valid", "frame_labels")
# Written always, read as '' when absent: a clip written by hand needs no empty label or subject.
_UNNAMED_KEYS = ("label", "subject")


@dataclass
class Clip:
    """A skeleton sequence.

    Attributes
    ----------
    positions : ndarray, shape (T, J, 3), float32
        Joint positions in metres.
    fps : float
        Frame rate.
    layout : str
        Layout registry name (see :mod:`tabow.streamer.layouts`).
    label : str
        Action class of the whole clip, '' when unknown or continuous.
    subject : str
        Performer id, '' when unknown.
    source : str
        Where the clip came from (a path, a stream name).
    valid : ndarray, shape (T,), bool, optional
        False for frames with no usable skeleton (lost tracking).
    frame_labels : ndarray, shape (T,), str, optional
        Per-frame action labels of a continuous recording ('' = no action).
    """

    positions: np.ndarray
    fps: float
    layout: str
    label: str = ""
    subject: str = ""
    source: str = ""
    valid: np.ndarray | None = None
    frame_labels: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.positions = np.ascontiguousarray(self.positions, dtype=np.float32)
        layout = get_layout(self.layout)
        if self.positions.ndim != 3 or self.positions.shape[1:] != (layout.n_joints, 3):
            raise ValueError(
                f"clip {self.source or '?'}: positions shape {self.positions.shape} does not match "
                f"layout {self.layout} ({layout.n_joints} joints): expected (T, {layout.n_joints}, 3)"
            )
        self.fps = float(self.fps)
        if not np.isfinite(self.fps) or self.fps <= 0:
            raise ValueError(f"clip {self.source or '?'}: fps must be positive, got {self.fps}")
        n = len(self.positions)
        if self.valid is not None:
            self.valid = np.asarray(self.valid, dtype=bool)
            if self.valid.shape != (n,):
                raise ValueError(f"clip {self.source or '?'}: valid has shape {self.valid.shape}, expected ({n},)")
        if self.frame_labels is not None:
            self.frame_labels = np.asarray(self.frame_labels, dtype=str)
            if self.frame_labels.shape != (n,):
                raise ValueError(
                    f"clip {self.source or '?'}: frame_labels has shape {self.frame_labels.shape}, expected ({n},)"
                )

    @property
    def n_frames(self) -> int:
        return len(self.positions)

    @property
    def duration(self) -> float:
        """Length in seconds."""
        return self.n_frames / self.fps

    def in_layout(self, layout: str) -> "Clip":
        """The clip with its joints re-expressed in ``layout`` (:func:`~tabow.streamer.layouts.convert`);
        KeyError when no mapping leads there."""
        if layout == self.layout:
            return self
        return replace(self, positions=convert(self.positions, self.layout, layout), layout=layout)

    @property
    def is_recording(self) -> bool:
        """A continuous recording: per-frame labels and no clip label."""
        return self.frame_labels is not None and not self.label

    def valid_mask(self) -> np.ndarray:
        """The ``valid`` mask, or all-True when the clip has none."""
        return np.ones(self.n_frames, dtype=bool) if self.valid is None else self.valid


def back_to_back(clips: Sequence[Clip], source: str = "") -> Clip:
    """One continuous recording of ``clips`` played one after another, each frame labelled with its clip's
    label (or its own frame label, for a recording among them).

    Raises
    ------
    ValueError
        No clips, or clips of different layouts or frame rates (named), which one clip cannot hold
        (:class:`~tabow.streamer.sources.PlaylistSource` replays clips of several rates as one stream).
    """
    if not clips:
        raise ValueError("no clips to play back to back")
    for what, values in (("layouts", [c.layout for c in clips]), ("frame rates", [c.fps for c in clips])):
        if len(set(values)) > 1:
            found = ", ".join(f"{value:g}" if isinstance(value, float) else value for value in sorted(set(values)))
            raise ValueError(f"the clips are in several {what} ({found}); one stream holds one")
    labels = [c.frame_labels if c.frame_labels is not None else np.full(c.n_frames, c.label) for c in clips]
    return Clip(np.concatenate([c.positions for c in clips]), clips[0].fps, clips[0].layout, source=source,
                valid=np.concatenate([c.valid_mask() for c in clips]), frame_labels=np.concatenate(labels))


def save_clip(path: str | Path, clip: Clip) -> None:
    """Write ``clip`` as the project's ``.npz`` clip file."""
    arrays = {
        "positions": clip.positions,
        "fps": np.float64(clip.fps),
        "layout": np.str_(clip.layout),
        "label": np.str_(clip.label),
        "subject": np.str_(clip.subject),
    }
    if clip.valid is not None:
        arrays["valid"] = clip.valid
    if clip.frame_labels is not None:
        arrays["frame_labels"] = clip.frame_labels
    write_npz(path, arrays)


def load_clip(path: str | Path) -> Clip:
    """Read a ``.npz`` clip file; raises :class:`FormatError` naming the file and what is wrong."""
    path = Path(path)
    try:
        with open_npz(path) as data:
            missing = [k for k in CLIP_KEYS if k not in data.files and k not in _UNNAMED_KEYS]
            if missing:
                raise FormatError(f"clip file lacks keys {missing}", path)
            extra = [k for k in data.files if k not in CLIP_KEYS + OPTIONAL_CLIP_KEYS]
            if extra:
                raise FormatError(f"clip file has unknown keys {extra}", path)
            fields = {k: data[k] for k in data.files}
    except FormatError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, zlib.error, EOFError) as exc:
        raise FormatError(f"not a readable clip file ({exc})", path) from exc
    try:
        with np.errstate(over="ignore"):  # refused below: a float64 beyond float32's range
            positions = _field(fields, "positions", "f", None, "an array of floats").astype(np.float32)
        fps = float(_field(fields, "fps", "fiu", 0, "a number"))
        if np.isinf(positions).any():
            raise ValueError("positions hold inf (a lost joint is NaN; a float64 value beyond float32's range "
                             "becomes inf)")
        return Clip(
            positions=positions,
            fps=fps,
            layout=str(_field(fields, "layout", "U", 0, "a string")),
            label=str(_field(fields, "label", "U", 0, "a string", "")),
            subject=str(_field(fields, "subject", "U", 0, "a string", "")),
            source=str(path),
            valid=_field(fields, "valid", "b", 1, "a 1-d array of booleans"),
            frame_labels=_field(fields, "frame_labels", "U", 1, "a 1-d array of strings"),
        )
    except KeyError as exc:  # an unknown layout; str(KeyError) would quote the message
        raise FormatError(str(exc.args[0]), path) from exc
    except (ValueError, TypeError) as exc:
        raise FormatError(str(exc), path) from exc


def _field(fields: dict[str, np.ndarray], key: str, kinds: str, ndim: int | None, expected: str,
           absent: Any = None) -> Any:
    """A clip file's array ``key`` (``absent`` when an optional one is absent), refused unless its dtype is of
    ``kinds`` and it has ``ndim`` dimensions: a bool is not a frame rate, nor a number a label."""
    value = fields.get(key)
    if value is None:
        return absent
    if value.dtype.kind not in kinds or (ndim is not None and value.ndim != ndim):
        raise ValueError(f"{key} is a {value.ndim}-d {value.dtype} array; expected {expected}")
    return value
