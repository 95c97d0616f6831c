"""A small C3D writer for the reader's tests: files in every number format, built here, never copied."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from tabow.streamer.c3d import BLOCK, DEC, INTEL, MIPS, PARAMETER_KEY


class _Encoder:
    def __init__(self, processor: int):
        self.processor = processor
        self.order = ">" if processor == MIPS else "<"

    def ints(self, values) -> bytes:
        return np.asarray(values, dtype=f"{self.order}i2").tobytes()

    def floats(self, values) -> bytes:
        values = np.asarray(values, dtype=np.float64).ravel()
        if self.processor != DEC:
            return values.astype(f"{self.order}f4").tobytes()
        ieee = (values * 4.0).astype("<f4").view(np.uint8).reshape(-1, 2, 2)
        return np.ascontiguousarray(ieee[:, ::-1]).tobytes()


def _entry(name: str, group: int, body: bytes) -> bytes:
    # The offset word counts from itself to the next entry.
    return struct.pack("bb", len(name), group) + name.encode() + struct.pack("<h", 2 + len(body)) + body


def _parameter(enc: _Encoder, group: int, name: str, kind: int, dims: tuple[int, ...], data: bytes) -> bytes:
    body = struct.pack("bB", kind, len(dims)) + bytes(dims) + data + b"\x00"
    entry = _entry(name, group, body)
    if enc.order == ">":  # the offset word in the file's byte order
        at = 2 + len(name)
        entry = entry[:at] + entry[at:at + 2][::-1] + entry[at + 2:]
    return entry


def _text(values: list[str], width: int) -> tuple[tuple[int, ...], bytes]:
    return (width, len(values)), "".join(v.ljust(width) for v in values).encode("latin-1")


def write_c3d(path: Path, points: np.ndarray, residuals: np.ndarray, labels: list[str], rate: float = 120.0, *,
              processor: int = INTEL, scale: float = -0.1, first_frame: int = 1, analog: int = 0,
              units: str = "mm", y_screen: str | None = None) -> Path:
    """Write ``points`` (T, M, 3, in ``units``) with ``residuals`` (T, M; negative: not seen) as a C3D file.

    ``scale`` < 0 stores floats, > 0 16-bit integers times ``scale``; ``analog`` samples of 0 follow each
    frame.
    """
    enc = _Encoder(processor)
    n_frames, n_points = points.shape[:2]
    params = [struct.pack("bb", 5, -1) + b"POINT" + struct.pack("<h" if enc.order == "<" else ">h", 3) + b"\x00"]
    data_start = 2 + 2  # header, two parameter blocks
    point_params = [("USED", 2, (), enc.ints([n_points])), ("SCALE", 4, (), enc.floats([scale])),
                    ("RATE", 4, (), enc.floats([rate])), ("DATA_START", 2, (), enc.ints([data_start])),
                    ("FRAMES", 2, (), enc.ints([n_frames])), ("UNITS", -1, *_text([units], len(units))),
                    ("LABELS", -1, *_text(labels, 16))]
    if y_screen is not None:
        point_params.append(("Y_SCREEN", -1, *_text([y_screen], 2)))
    params += [_parameter(enc, 1, name, kind, dims, data) for name, kind, dims, data in point_params]
    section = bytes([1, PARAMETER_KEY, 2, processor]) + b"".join(params)
    assert len(section) < 2 * BLOCK
    header = (bytes([2, PARAMETER_KEY]) + enc.ints([n_points, analog, first_frame, first_frame + n_frames - 1, 0])
              + enc.floats([scale]) + enc.ints([data_start, analog]) + enc.floats([rate]))
    values = np.concatenate([points, residuals[..., None]], axis=2).reshape(n_frames, -1)
    if scale < 0:
        frames = [enc.floats(np.concatenate([row, np.zeros(analog)])) for row in values]
    else:
        coded = np.round(values / scale) if scale else 0 * values
        coded = np.concatenate([coded, np.zeros((n_frames, analog))], axis=1)
        frames = [enc.ints(row) for row in coded]
    path.write_bytes(header.ljust(BLOCK, b"\x00") + section.ljust(2 * BLOCK, b"\x00") + b"".join(frames))
    return path


__all__ = ["write_c3d", "INTEL", "DEC", "MIPS"]
