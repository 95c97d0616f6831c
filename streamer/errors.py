"""Error types raised by readers and decoders: each names what is wrong and where."""

from __future__ import annotations

from pathlib import Path


class FormatError(ValueError):
    """A file or message that does not follow its format.

    Parameters
    ----------
    message : str
        What is wrong.
    path : str or Path, optional
        The file (or message source) the problem is in.
    line : int, optional
        1-based line number, for text formats.
    """

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        self.reason = message
        self.path = None if path is None else str(path)
        self.line = line
        where = ""
        if self.path is not None:
            where = self.path if line is None else f"{self.path}:{line}"
            where += ": "
        super().__init__(where + message)


class SettingError(ValueError):
    """A setting that cannot work, such as an environment variable naming a forbidden folder; the message says
    which setting and what to do instead."""
