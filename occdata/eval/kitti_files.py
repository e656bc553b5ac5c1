"""KITTI prediction files: a folder of ``<frame_id>.txt``, label_2's 15 columns plus the score as the 16th.

The format the KITTI server and every monocular 3D codebase write::

    type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y score

with (x, y, z) the box's bottom centre in the rectified reference camera, metres, (h, w, l) metres, angles in
radians, the 2D box in pixels. Written here with the shortest decimal form that reads back to the same float64
(``repr``), so that writing and reading a prediction is exact; truncated and occluded are written -1 (unknown),
as OpenPCDet does. Pure text <-> arrays; converting to the sample frame needs the frame's calibration
(:mod:`occdata.eval.evaluator`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Collection, Mapping
from pathlib import Path

import numpy as np

from occdata.classes import KITTI_CLASSES
from occdata.errors import InputError, OccDataError
from occdata.formats.kitti_files import excerpt, parse_label_field, read_text
from occdata.store.atomic import atomic_write_bytes

COLUMNS = 16
"""label_2's 15 columns and the score."""

KNOWN_CLASSES = KITTI_CLASSES
"""The class names a prediction line may hold: what the devkit scores (Car, Pedestrian, Cyclist) and what it
reads and leaves out (Van, Truck, Person_sitting, Tram, Misc, DontCare). Spelled exactly so: the devkit compares
case-insensitively, but a ``car`` or a ``Vehicle`` is a sign of the wrong class map, not a KITTI file."""

FIELDS = ("names", "boxes_2d", "alpha", "dimensions_hwl", "location", "rotation_y", "scores")
"""The arrays of one frame's predictions (see :func:`parse_kitti_predictions`)."""


def parse_kitti_predictions(
    text: str,
    path: str | Path = "<text>",
    drop_unknown_classes: bool = False,
    dropped: Counter | None = None,
    known_classes: Collection[str] = KNOWN_CLASSES,
) -> dict[str, np.ndarray]:
    """The predictions of one ``<frame_id>.txt``.

    Parameters
    ----------
    text : the file's content. path : its name, for errors.
    drop_unknown_classes : leave out lines whose class is not one of ``known_classes`` (refused otherwise).
    dropped : if given, counts the lines left out, by class name.
    known_classes : the class names a line may hold (default :data:`KNOWN_CLASSES`; a Waymo store's export:
        the keys of :data:`occdata.classes.WAYMO_CLASS_OF_KITTI_NAME`).

    Returns
    -------
    dict with ``names`` (D,) str, ``boxes_2d`` (D, 4) float64 pixels, ``alpha`` (D,) radians,
    ``dimensions_hwl`` (D, 3) metres, ``location`` (D, 3) bottom centre in the rectified reference camera,
    metres, ``rotation_y`` (D,) radians, ``scores`` (D,) float64. Blank lines are skipped.

    Raises
    ------
    InputError
        naming the file and line: a line without 16 columns, a class the devkit does not know (without
        ``drop_unknown_classes``), a field that is not a finite number (named with its position and value).
    """
    rows: list[list[float]] = []
    names: list[str] = []
    for number, line in enumerate(text.split("\n"), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != COLUMNS:
            hint = " (label_2 has 15: a prediction file adds the score)" if len(fields) == 15 else ""
            raise InputError(path, f"has {len(fields)} columns, a prediction line has {COLUMNS}{hint}", number)
        if fields[0] not in known_classes:
            if not drop_unknown_classes:
                what = "a KITTI class" if known_classes is KNOWN_CLASSES else "a class scored on this store"
                raise InputError(
                    path,
                    f"class {excerpt(fields[0])} is not {what} (known: {', '.join(known_classes)}); "
                    "--drop-unknown-classes leaves such lines out",
                    number,
                )
            if dropped is not None:
                dropped[fields[0]] += 1
            continue
        rows.append([parse_label_field(fields, i, path, number) for i in range(1, COLUMNS)])
        names.append(fields[0])
    a = np.asarray(rows, dtype=np.float64).reshape(-1, COLUMNS - 1)
    return {
        "names": np.asarray(names, dtype=str).reshape(-1),
        "boxes_2d": a[:, 3:7].copy(),
        "alpha": a[:, 2].copy(),
        "dimensions_hwl": a[:, 7:10].copy(),
        "location": a[:, 10:13].copy(),
        "rotation_y": a[:, 13].copy(),
        "scores": a[:, 14].copy(),
    }


def format_kitti_predictions(predictions: Mapping[str, np.ndarray]) -> str:
    """The text of one ``<frame_id>.txt`` from the arrays :func:`parse_kitti_predictions` returns (exact)."""
    n = len(predictions["names"])
    for key in FIELDS:
        if len(predictions[key]) != n:
            raise OccDataError(f"predictions: {key} has {len(predictions[key])} rows, names {n}")
    lines = []
    for k in range(n):
        name = str(predictions["names"][k])
        if not name or any(c.isspace() for c in name):
            raise OccDataError(f"predictions: class name {name!r} cannot be written in a label_2 column")
        values = [
            float(predictions["alpha"][k]),
            *(float(v) for v in predictions["boxes_2d"][k]),
            *(float(v) for v in predictions["dimensions_hwl"][k]),
            *(float(v) for v in predictions["location"][k]),
            float(predictions["rotation_y"][k]),
            float(predictions["scores"][k]),
        ]
        if not all(math.isfinite(v) for v in values):
            raise OccDataError(f"predictions: row {k} ({name}) holds a non-finite value")
        lines.append(" ".join([name, "-1", "-1", *(repr(v) for v in values)]))
    return "".join(line + "\n" for line in lines)


def read_kitti_folder(
    folder: str | Path,
    drop_unknown_classes: bool = False,
    dropped: Counter | None = None,
    known_classes: Collection[str] = KNOWN_CLASSES,
) -> dict[str, dict[str, np.ndarray]]:
    """Every ``<frame_id>.txt`` of a folder: file stem -> :func:`parse_kitti_predictions` (its
    ``drop_unknown_classes``, ``dropped`` and ``known_classes`` passed on).

    Raises InputError if the folder is missing or holds no ``.txt`` file, a file cannot be read or holds a
    non-ASCII byte (named with its line), or as the parser does.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "is not a folder of KITTI prediction files (<frame_id>.txt)")
    files = sorted(p for p in folder.iterdir() if p.suffix == ".txt" and p.is_file())
    if not files:
        raise InputError(folder, "holds no <frame_id>.txt prediction file")
    return {
        p.stem: parse_kitti_predictions(read_text(p), p, drop_unknown_classes, dropped, known_classes) for p in files
    }


def write_kitti_folder(folder: str | Path, predictions: Mapping[str, Mapping[str, np.ndarray]]) -> None:
    """Write ``<frame_id>.txt`` for each frame (an empty file for a frame without predictions).

    Each file is written whole under a temporary name and renamed, so a reader never sees half a file.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for frame_id, frame in predictions.items():
        if not frame_id or "/" in frame_id or frame_id.startswith("."):
            raise OccDataError(f"frame id {frame_id!r} cannot name a KITTI prediction file")
        atomic_write_bytes(folder / f"{frame_id}.txt", format_kitti_predictions(frame).encode())


_KITTI_ID_DIGITS = 6


def read_frame_ids(path: str | Path, store_frame_ids: Collection[str] | None = None) -> dict[str, str]:
    """The mapping of an exported KITTI folder: six-digit KITTI id (a file's stem, ``NNNNNN``) -> store frame id.

    The file (``OUT/frame_ids.txt`` of ``occdata export kitti``) holds one line per exported frame,
    ``NNNNNN <store frame id>``: six digits, one space, the store's ``frame_id`` (``000003 000003`` for KITTI,
    ``000000 <segment>/<timestamp>/FRONT`` for Waymo). Blank lines are skipped, CRLF line ends read as LF. A line
    repeated word for word is the same mapping said twice (a KITTI store's training and testing frames may share
    an id, and an export of both lists it once per frame): it is kept once.

    Parameters
    ----------
    path : the file.
    store_frame_ids : if given, the frame ids the store holds: a line naming another is refused.

    Returns
    -------
    dict, KITTI id -> store frame id, in file order.

    Raises
    ------
    InputError
        naming the file and line: a line not of the form ``NNNNNN <frame id>``, a KITTI id given two store
        frames or a store frame given two KITTI ids (naming the earlier line), a store frame id outside
        ``store_frame_ids``, a file without a line; or one that cannot be read (:func:`read_text`).
    """
    path = Path(path)
    out: dict[str, str] = {}
    line_of_kitti: dict[str, int] = {}
    kitti_of_store: dict[str, str] = {}
    known = None if store_frame_ids is None else set(store_frame_ids)
    for number, line in enumerate(read_text(path).split("\n"), start=1):
        line = line.removesuffix("\r")  # a file written with CRLF line ends
        if not line.strip():
            continue
        kitti_id, space, frame_id = line.partition(" ")
        if not (space and len(kitti_id) == _KITTI_ID_DIGITS and kitti_id.isdigit() and frame_id):
            raise InputError(
                path,
                f"{excerpt(line, 100)} is not a line '<six-digit KITTI id> <store frame id>' (e.g. '000003 000003')",
                number,
            )
        if any(c.isspace() for c in frame_id):
            raise InputError(
                path,
                f"{excerpt(line, 100)}: a store frame id holds no space or control character (one space after the "
                "KITTI id)",
                number,
            )
        if kitti_id in out:
            if out[kitti_id] == frame_id:
                continue
            raise InputError(
                path,
                f"KITTI id {kitti_id} is given frame {excerpt(frame_id, 100)} here and "
                f"{excerpt(out[kitti_id], 100)} on line {line_of_kitti[kitti_id]}: a duplicate id",
                number,
            )
        if frame_id in kitti_of_store:
            other = kitti_of_store[frame_id]
            raise InputError(
                path,
                f"store frame {excerpt(frame_id, 100)} is given KITTI id {kitti_id} here and {other} on line "
                f"{line_of_kitti[other]}: a duplicate frame",
                number,
            )
        if known is not None and frame_id not in known:
            raise InputError(path, f"store frame id {excerpt(frame_id, 100)} is not a frame of the store", number)
        out[kitti_id] = frame_id
        line_of_kitti[kitti_id] = number
        kitti_of_store[frame_id] = kitti_id
    if not out:
        raise InputError(path, "holds no line '<six-digit KITTI id> <store frame id>'")
    return out
