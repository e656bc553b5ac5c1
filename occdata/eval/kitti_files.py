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
from collections.abc import Mapping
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
    text: str, path: str | Path = "<text>", drop_unknown_classes: bool = False, dropped: Counter | None = None
) -> dict[str, np.ndarray]:
    """The predictions of one ``<frame_id>.txt``.

    Parameters
    ----------
    text : the file's content. path : its name, for errors.
    drop_unknown_classes : leave out lines whose class is not one of :data:`KNOWN_CLASSES` (refused otherwise).
    dropped : if given, counts the lines left out, by class name.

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
        if fields[0] not in KNOWN_CLASSES:
            if not drop_unknown_classes:
                raise InputError(
                    path,
                    f"class {excerpt(fields[0])} is not a KITTI class (known: {', '.join(KNOWN_CLASSES)}); "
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
    folder: str | Path, drop_unknown_classes: bool = False, dropped: Counter | None = None
) -> dict[str, dict[str, np.ndarray]]:
    """Every ``<frame_id>.txt`` of a folder: frame id -> :func:`parse_kitti_predictions` (its
    ``drop_unknown_classes`` and ``dropped`` passed on).

    Raises InputError if the folder is missing or holds no ``.txt`` file, a file cannot be read or holds a
    non-ASCII byte (named with its line), or as the parser does.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "is not a folder of KITTI prediction files (<frame_id>.txt)")
    files = sorted(p for p in folder.iterdir() if p.suffix == ".txt" and p.is_file())
    if not files:
        raise InputError(folder, "holds no <frame_id>.txt prediction file")
    return {p.stem: parse_kitti_predictions(read_text(p), p, drop_unknown_classes, dropped) for p in files}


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
