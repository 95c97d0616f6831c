"""Reading line-oriented text files with errors that name the file and the 1-based line."""

from __future__ import annotations

import lzma
from pathlib import Path

import numpy as np

from .errors import FormatError


def read_lines(path: str | Path) -> list[bytes]:
    """The lines of a text file (``.xz`` decompressed), without line terminators.

    Kept as bytes: the datasets mix CRLF and LF and carry Latin-1 comments, and
    ``float`` parses bytes directly. Splitting on ``\\n`` only (not
    ``str.splitlines``) keeps line numbers equal to what an editor shows.

    Raises
    ------
    FormatError
        The file is missing, unreadable, not valid xz, or holds no non-blank line.
    """
    path = Path(path)
    try:
        data = lzma.open(path).read() if path.suffix == ".xz" else path.read_bytes()
    except (OSError, lzma.LZMAError, EOFError) as exc:
        raise FormatError(f"cannot read file ({exc})", path) from exc
    lines = [line.rstrip(b"\r") for line in data.split(b"\n")]
    if lines[-1] == b"":
        lines.pop()
    if not any(line.strip() for line in lines):
        raise FormatError("empty file", path)
    return lines


def parse_float(token: bytes | str, path: str | Path, line: int, what: str = "value") -> float:
    """``float(token)``, or a :class:`FormatError` naming ``what`` and where."""
    try:
        return float(token)
    except ValueError:
        text = token.decode("latin-1") if isinstance(token, bytes) else token
        raise FormatError(f"{what} {text!r} is not a number", path, line) from None


def tokens_to_floats(
    tokens: list[bytes], token_lines: np.ndarray, path: str | Path
) -> np.ndarray:
    """Convert tokens to float64 in one pass; on a bad token name its line.

    Parameters
    ----------
    tokens : list of bytes, length N
    token_lines : ndarray, shape (N,), int
        1-based line number of each token, read only when a token is bad.
    path : str or Path
        File named in the error.
    """
    try:
        return np.array(tokens, dtype=np.bytes_).astype(np.float64)
    except ValueError:
        for token, line in zip(tokens, token_lines):
            parse_float(token, path, int(line))
        raise


def numeric_table(path: str | Path, n_columns: int, lines: list[bytes] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A whitespace- (or comma-) separated numeric table with a fixed column count.

    Parameters
    ----------
    path : str or Path
        The file (also used in error messages).
    n_columns : int
        Tokens every non-blank line must hold.
    lines : list of bytes, optional
        The file's lines when already read.

    Returns
    -------
    values : ndarray, shape (N, n_columns), float64
        One row per non-blank line.
    line_numbers : ndarray, shape (N,), int
        1-based line number of each row.
    """
    lines = read_lines(path) if lines is None else lines
    rows, numbers = [], []
    for number, line in enumerate(lines, start=1):
        parts = line.replace(b",", b" ").split()
        if not parts:
            continue
        if len(parts) != n_columns:
            raise FormatError(f"expected {n_columns} values, found {len(parts)}", path, number)
        rows.append(parts)
        numbers.append(number)
    line_numbers = np.asarray(numbers, dtype=np.int64)
    flat = [token for row in rows for token in row]
    values = tokens_to_floats(flat, np.repeat(line_numbers, n_columns), path)
    return values.reshape(len(rows), n_columns), line_numbers
