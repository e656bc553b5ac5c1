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
        1-based line number (text formats) or record number (TFRecord), if known.
    """

    def __init__(self, path: str | Path, message: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        self.reason = message
        where = f"{self.path}, line {line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")

    def __reduce__(self):
        # so that the error crosses process boundaries (worker pools, dask) intact
        return (type(self), (self.path, self.reason, self.line))


class StoreError(OccDataError):
    """A store that is missing, of an unknown version, corrupt, or locked by another writer."""
