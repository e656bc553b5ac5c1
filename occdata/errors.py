"""The project's error types: every refusal a user can meet is one of these, in plain words.

All derive from ``OccDataError`` (itself a ``ValueError``, so callers that validate arguments with
``except ValueError`` keep working).
"""

from __future__ import annotations

from pathlib import Path


class OccDataError(ValueError):
    """Base class of every error occdata raises on purpose."""


class InputError(OccDataError):
    """A source file (KITTI, Waymo) that cannot be read as what it claims to be.

    Parameters
    ----------
    path
        The offending file.
    message
        What is wrong, as a sentence.
    line
        1-based number of the line (text formats), record (TFRecord) or row (Parquet), if known.
    unit
        What ``line`` counts: "line", "record" or "row"; the message says "PATH, record 3: ...".
    """

    def __init__(self, path: str | Path, message: str, line: int | None = None, unit: str = "line"):
        self.path = str(path)
        self.line = line
        self.unit = unit
        self.reason = message
        where = f"{self.path}, {unit} {line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")

    @property
    def args_tuple(self) -> tuple:
        """``(path, reason, line, unit)``: the error as plain values, ``InputError(*t)`` makes it again."""
        return (self.path, self.reason, self.line, self.unit)

    def __reduce__(self):
        # so that the error crosses process boundaries (worker pools, dask) intact
        return (type(self), self.args_tuple)


class StoreError(OccDataError):
    """A store that is missing, of an unknown version, corrupt, or locked by another writer."""
