"""C3D motion-capture files: the 3-D marker trajectories of an optical capture.

A C3D file is a sequence of 512-byte blocks: a header block, a parameter
section (groups such as ``POINT`` holding named, typed parameters: ``USED``,
``LABELS``, ``SCALE``, ``RATE``, ``UNITS``, ``DATA_START`` …) and the frames.
Each frame holds, per marker, ``x y z`` and a residual word (negative: the
marker was not seen), as 16-bit integers times ``POINT:SCALE`` or, when the
scale is negative, as 32-bit floats; then the frame's analog samples, skipped
here.  Numbers follow the processor type in the parameter section's header:
Intel (little-endian IEEE), DEC (little-endian integers, VAX floats) or
MIPS/SGI (big-endian IEEE).

This module reads the markers only; :mod:`tabow.streamer.marker_skeleton`
turns a marker set into a skeleton clip.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import FormatError

log = logging.getLogger(__name__)

BLOCK = 512
PARAMETER_KEY = 0x50
INTEL, DEC, MIPS = 84, 85, 86
UNIT_METRES = {"mm": 0.001, "cm": 0.01, "m": 1.0}


@dataclass
class C3DMarkers:
    """The marker trajectories of one C3D file.

    Attributes
    ----------
    points : ndarray, shape (T, M, 3), float32
        Marker positions in metres, in the file's axes.
    seen : ndarray, shape (T, M), bool
        False where the residual word says the marker was not reconstructed.
    labels : tuple of str, length M
        Marker names, a subject prefix (``"Daniel:LFHD"``) removed.
    rate : float
        Frames per second.
    first_frame : int
        The capture's number of the first frame (1-based).
    up : str
        The axis that is up, from ``POINT:Y_SCREEN`` (``"+Z"`` when the file does not say).
    source : str
        The file.
    """

    points: np.ndarray
    seen: np.ndarray
    labels: tuple[str, ...]
    rate: float
    first_frame: int
    up: str
    source: str

    @property
    def n_frames(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class _Numbers:
    """How a file's processor type writes integers and floats."""

    int16: np.dtype
    float32: np.dtype
    dec: bool

    @classmethod
    def of(cls, processor: int, path: Path) -> _Numbers:
        if processor not in (INTEL, DEC, MIPS):
            raise FormatError(f"unknown processor type {processor} (84 Intel, 85 DEC, 86 MIPS/SGI)", path)
        order = ">" if processor == MIPS else "<"
        return cls(np.dtype(f"{order}i2"), np.dtype(f"{order}f4"), processor == DEC)

    def floats(self, raw: bytes | np.ndarray) -> np.ndarray:
        """32-bit floats from their bytes; a VAX float is an IEEE one with its 16-bit halves swapped, times 4."""
        data = np.frombuffer(raw, dtype=np.uint8) if isinstance(raw, bytes) else raw
        if not self.dec:
            values = data.view(self.float32)
        else:
            values = np.ascontiguousarray(data.reshape(-1, 2, 2)[:, ::-1]).reshape(-1).view("<f4")
        with np.errstate(invalid="ignore"):  # a signalling NaN, refused by whoever reads the value
            return values.astype(np.float64) / (4.0 if self.dec else 1.0)

    def ints(self, raw: bytes) -> np.ndarray:
        return np.frombuffer(raw, dtype=self.int16).astype(np.int64)


def _signed(byte: int) -> int:
    return byte - 256 if byte > 127 else byte


def _parameters(data: bytes, path: Path) -> tuple[dict[tuple[str, str], tuple[int, tuple[int, ...], bytes]], _Numbers]:
    """Every parameter, keyed (GROUP, NAME) in upper case: (type, dimensions, raw bytes)."""
    start = (data[0] - 1) * BLOCK
    if data[1] != PARAMETER_KEY or start < BLOCK or start + 4 > len(data):
        raise FormatError(f"not a C3D file (header byte 2 is {data[1]}, parameter block {data[0]})", path)
    numbers = _Numbers.of(data[start + 3], path)
    end = min(len(data), start + max(1, data[start + 2]) * BLOCK)
    groups: dict[int, str] = {}
    entries: list[tuple[int, str, int, tuple[int, ...], bytes]] = []
    at = start + 4
    while at + 2 <= end:
        n_chars, group = _signed(data[at]), _signed(data[at + 1])
        if n_chars == 0:
            break
        name_end = at + 2 + abs(n_chars)
        if name_end + 2 > end:
            raise FormatError(f"parameter entry at byte {at} runs past the parameter section", path)
        name = data[at + 2:name_end].decode("latin-1").upper()
        step = int(numbers.ints(data[name_end:name_end + 2])[0])
        if group < 0:
            groups[-group] = name
        else:
            entries.append((group, name, *_parameter_value(data, name_end + 2, end, path, name)))
        if step == 0:
            break
        if step < 0:
            raise FormatError(f"parameter entry {name} at byte {at} points back to byte {name_end + step}", path)
        at = name_end + step
    return {(groups.get(g, str(g)), name): value for g, name, *value in entries}, numbers


def _parameter_value(data: bytes, at: int, end: int, path: Path, name: str) -> tuple[int, tuple[int, ...], bytes]:
    if at + 2 > end:
        raise FormatError(f"parameter {name} at byte {at} runs past the parameter section", path)
    kind, n_dims = _signed(data[at]), data[at + 1]
    if kind not in (-1, 1, 2, 4):
        raise FormatError(f"parameter {name} has unknown type {kind}", path)
    dims = tuple(data[at + 2:at + 2 + n_dims])
    size = abs(kind) * int(np.prod(dims, dtype=np.int64))
    first = at + 2 + n_dims
    if len(dims) != n_dims or first + size > end:
        raise FormatError(f"parameter {name} at byte {at} runs past the parameter section", path)
    return kind, dims, data[first:first + size]


def _text(value: tuple[int, tuple[int, ...], bytes]) -> list[str]:
    """A character parameter's strings: one per column of its (length, count) array."""
    _, dims, raw = value
    width = dims[0] if dims else len(raw)
    text = raw.decode("latin-1")
    return [text[k:k + width].strip() for k in range(0, len(text), width)] if width else []


def _number(params: dict, key: tuple[str, str], numbers: _Numbers, default: float, path: Path) -> float:
    """The first value of a numeric parameter (``default`` when absent); FormatError when it holds none."""
    if key not in params:
        return default
    kind, _, raw = params[key]
    if kind == -1 or len(raw) < kind:
        raise FormatError(f"parameter {':'.join(key)} holds no number", path)
    if kind == 4:
        return float(numbers.floats(raw[:4])[0])
    return float(numbers.ints(raw[:2])[0]) if kind == 2 else float(raw[0])


def _count(params: dict, key: tuple[str, str], numbers: _Numbers, default: float, path: Path) -> int:
    value = _number(params, key, numbers, default, path)
    if not np.isfinite(value) or value != int(value):
        raise FormatError(f"{':'.join(key)} {value} is not a whole number", path)
    return int(value)


def _frame_range(header: np.ndarray, params: dict, numbers: _Numbers) -> tuple[int, int]:
    """(first frame, number of frames): TRIAL's 32-bit fields where present (the header's words stop at 65535)."""
    first, last = int(header[3]) & 0xFFFF, int(header[4]) & 0xFFFF
    trial = [params.get(("TRIAL", f"ACTUAL_{which}_FIELD")) for which in ("START", "END")]
    if all(value is not None and value[0] == 2 and len(value[2]) >= 4 for value in trial):
        first, last = (int(w[0] & 0xFFFF) | int(w[1] & 0xFFFF) << 16 for w in (numbers.ints(v[2][:4]) for v in trial))
    return first, last - first + 1


def _labels(params: dict, n_points: int, path: Path) -> tuple[str, ...]:
    labels = [*_text(params[("POINT", "LABELS")]), *_text(params.get(("POINT", "LABELS2"), (-1, (), b"")))] \
        if ("POINT", "LABELS") in params else []
    if len(labels) < n_points:
        raise FormatError(f"POINT:LABELS names {len(labels)} of the {n_points} markers", path)
    return tuple(label.rsplit(":", 1)[-1] for label in labels[:n_points])


def read_c3d(path: str | Path) -> C3DMarkers:
    """Read the marker trajectories of a C3D file.

    Raises
    ------
    FormatError
        Not a C3D file, an unknown processor type, a parameter running past its section, no markers or
        too few labels, a zero scale or frame rate, unknown units, frames cut short, or a non-finite
        coordinate (naming the frame and the marker).
    """
    path = Path(path)
    data = path.read_bytes()
    if len(data) < BLOCK:
        raise FormatError(f"{len(data)} bytes is shorter than a C3D header block ({BLOCK})", path)
    params, numbers = _parameters(data, path)
    header = numbers.ints(data[:24])
    n_points = _count(params, ("POINT", "USED"), numbers, float(header[1]), path)
    if n_points <= 0:
        raise FormatError("no markers (POINT:USED is 0)", path)
    labels = _labels(params, n_points, path)
    scale = _number(params, ("POINT", "SCALE"), numbers, float(numbers.floats(data[12:16])[0]), path)
    if not scale or not np.isfinite(scale):
        raise FormatError(f"POINT:SCALE {scale} gives no coordinates", path)
    rate = _number(params, ("POINT", "RATE"), numbers, float(numbers.floats(data[20:24])[0]), path)
    if not rate or not np.isfinite(rate) or rate <= 0:
        raise FormatError(f"frame rate {rate} is not positive", path)
    units = (_text(params[("POINT", "UNITS")]) or ["mm"])[0].lower() if ("POINT", "UNITS") in params else "mm"
    if units not in UNIT_METRES:
        raise FormatError(f"POINT:UNITS {units!r} is not one of {', '.join(UNIT_METRES)}", path)
    first, n_frames = _frame_range(header, params, numbers)
    start = (_count(params, ("POINT", "DATA_START"), numbers, float(header[8]), path) - 1) * BLOCK
    if start < BLOCK:
        raise FormatError(f"the frames start at block {start // BLOCK + 1}, in the header", path)
    width = 4 if scale < 0 else 2
    analog = int(header[2]) & 0xFFFF
    stride = (4 * n_points + analog) * width
    available = max(0, len(data) - start) // stride
    if n_frames <= 0 or available < n_frames:
        raise FormatError(f"the header says {n_frames} frames from {first}, the data holds {available} "
                          f"({n_points} markers, {analog} analog samples a frame)", path)
    frames = np.frombuffer(data, dtype=np.uint8, count=n_frames * stride, offset=start).reshape(n_frames, stride)
    raw = frames[:, :4 * n_points * width].reshape(-1)
    values = (numbers.floats(raw) if scale < 0 else numbers.ints(raw.tobytes()) * scale).reshape(n_frames, n_points, 4)
    seen = values[:, :, 3] >= 0
    _check_finite(values, seen, first, labels, path)
    up = (_text(params[("POINT", "Y_SCREEN")]) or ["+Z"])[0].upper() if ("POINT", "Y_SCREEN") in params else "+Z"
    log.debug("read %s: %d markers, %d frames at %g Hz", path, n_points, n_frames, rate)
    points = (values[:, :, :3] * UNIT_METRES[units]).astype(np.float32)
    return C3DMarkers(points, seen, labels, float(rate), first, up, str(path))


def _check_finite(values: np.ndarray, seen: np.ndarray, first: int, labels: tuple[str, ...], path: Path) -> None:
    """A marker's residual, and a seen marker's coordinates, must be finite (an unseen one's may be anything)."""
    bad = ~np.isfinite(values[:, :, 3]) | (seen & ~np.isfinite(values[:, :, :3]).all(axis=2))
    if bad.any():
        frame, marker = np.argwhere(bad)[0]
        raise FormatError(f"frame {first + frame}: marker {labels[marker]} has a non-finite value "
                          f"{values[frame, marker].tolist()}", path)
