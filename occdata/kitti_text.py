"""KITTI's text files read as the benchmark writes them, and label_2's fields parsed by name.

Shared by the converter's readers (``occdata.converters.kitti.parse``: calib, label_2) and the evaluation's
prediction reader (:mod:`occdata.eval.kitti_files`), so that a bad byte or a bad number is refused in the same
words wherever it is met: the file, the 1-based line, the field's name and position, and the value.
"""

from __future__ import annotations

import math
from pathlib import Path

from occdata.errors import InputError

LABEL_FIELD_NAMES = (
    "type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2", "h", "w", "l", "x", "y", "z",
    "rotation_y", "score",
)  # fmt: skip
"""label_2's 15 field names in file order, and the 16th of result (prediction) files."""


def read_file_bytes(path: Path) -> bytes:
    """The bytes of a file, or InputError naming it (missing, a directory, unreadable)."""
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "the file does not exist") from None
    except IsADirectoryError:
        raise InputError(path, "is a directory, not a file") from None
    except OSError as e:
        raise InputError(path, f"cannot be read: {e.strerror or e}") from None


def read_text(path: Path) -> str:
    """The content of a KITTI text file (ASCII, as every file of the benchmark is).

    Raises
    ------
    InputError
        The file cannot be read, or holds a non-ASCII byte (named with its line).
    """
    data = read_file_bytes(path)
    try:
        return data.decode("ascii")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise InputError(path, "holds a non-ASCII byte: it is not a KITTI text file", line=line) from None


def read_text_lines(path: Path) -> list[str]:
    """The lines of a KITTI text file (:func:`read_text`)."""
    return read_text(path).split("\n")  # "\n" only: the line numbers of every message count these


def parse_float(s: str) -> float | None:
    """``float(s)``, or None if ``s`` is not a number."""
    try:
        return float(s)
    except ValueError:
        return None


def excerpt(s: str, n: int = 40) -> str:
    """``repr`` of ``s``, cut after ``n`` characters (for messages)."""
    return repr(s if len(s) <= n else s[:n] + "...")


def parse_label_field(fields: list[str], index: int, path: str | Path, line: int) -> float:
    """Field ``index`` (0-based) of a split label_2 line as a finite float.

    Raises
    ------
    InputError
        naming the file, the line, the field's name and 1-based position and its value, e.g.
        ``alpha (field 4) is not a number: 'banana'``.
    """
    text = fields[index]
    v = parse_float(text)
    if v is None:
        raise InputError(path, f"{LABEL_FIELD_NAMES[index]} (field {index + 1}) is not a number: {excerpt(text)}", line)
    if not math.isfinite(v):
        raise InputError(path, f"{LABEL_FIELD_NAMES[index]} (field {index + 1}) is not finite: {excerpt(text)}", line)
    return v
