"""nuScenes detection results files: the JSON the nuScenes server and every nuScenes codebase write.

The format (https://www.nuscenes.org/object-detection, "Results format")::

    {"meta": {"use_camera": true, "use_lidar": false, "use_radar": false, "use_map": false,
              "use_external": false},
     "results": {SAMPLE_TOKEN: [{"sample_token": SAMPLE_TOKEN, "translation": [x, y, z], "size": [w, l, h],
                                 "rotation": [w, x, y, z], "velocity": [vx, vy], "detection_name": "car",
                                 "detection_score": 0.9, "attribute_name": "vehicle.moving"}, ...], ...}}

with boxes in the global frame, metres, m/s. Read as the devkit's ``load_prediction`` and ``DetectionBox`` read
it, and refused where they refuse (or would fail later): ``results`` and ``meta`` objects, every sample of the
split and no other, at most ``max_boxes_per_sample`` boxes a sample, ``translation`` / ``size`` 3 numbers,
``rotation`` 4, ``velocity`` 2 (NaN allowed: unknown), no NaN in the others, a ``detection_name`` of the ten
classes, an ``attribute_name`` of the eight or ``""``, a score that is a number, not NaN (absent: -1, as the
devkit). Stricter than the devkit, because it would fail or give meaningless numbers later: infinite
translation, size or rotation, sizes <= 0 (its ``scale_iou`` asserts), a box whose ``sample_token`` is not the
key it is listed under (the devkit would match it against the other sample's ground truth), and ``meta`` without
the five ``use_*`` booleans of the format. An optional ``num_pts`` is read as the devkit does (a prediction with
0 is dropped by the filter). Pure text <-> arrays.
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import mmap
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from occdata.errors import InputError
from occdata.eval.nuscenes import (
    ATTRIBUTE_NAMES,
    ATTRIBUTE_OF,
    DETECTION_CVPR_2019,
    DETECTION_NAMES,
    LABEL_OF,
    NuscenesBoxes,
    NuscenesConfig,
    quaternion_yaw,
)
from occdata.eval.nuscenes_results_scan import scan_results
from occdata.store.atomic import atomic_write_bytes

META_KEYS = ("use_camera", "use_lidar", "use_radar", "use_map", "use_external")
"""The ``meta`` entries of the format, each true or false."""

_VECTORS = {"translation": 3, "size": 3, "rotation": 4, "velocity": 2}
_REQUIRED = ("sample_token", "translation", "size", "rotation", "velocity", "detection_name", "attribute_name")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float))  # bool included: the devkit's float() reads it


def _box_problem(box: Any, token: str) -> str | None:
    # The first thing wrong with one box, in words (None: nothing). The slow path that names a bad box.
    if not isinstance(box, dict):
        return f"is a {type(box).__name__}, a box is an object"
    for key in _REQUIRED:
        if key not in box:
            return f"has no field {key!r}"
    if box["sample_token"] != token:
        return f"field 'sample_token' is {box['sample_token']!r}, but the box is listed under {token!r}"
    for key, n in _VECTORS.items():
        v = box[key]
        if not isinstance(v, list) or len(v) != n or not all(_is_number(x) for x in v):
            return f"field {key!r} is {_excerpt(v)}, expected a list of {n} numbers"
        if key != "velocity" and not all(math.isfinite(x) for x in v):
            return f"field {key!r} is {_excerpt(v)}: NaN or infinite"
    if not all(x > 0 for x in box["size"]):
        return f"field 'size' is {box['size']}: every size must be > 0 m"
    if not isinstance(box["detection_name"], str) or box["detection_name"] not in LABEL_OF:
        return f"field 'detection_name' is {_excerpt(box['detection_name'])}, not one of {', '.join(DETECTION_NAMES)}"
    if not isinstance(box["attribute_name"], str) or box["attribute_name"] not in ATTRIBUTE_OF:
        names = ", ".join(ATTRIBUTE_NAMES)
        return f"field 'attribute_name' is {_excerpt(box['attribute_name'])}, not '' or one of {names}"
    score = box.get("detection_score", -1.0)
    if not _is_number(score) or math.isnan(score):
        return f"field 'detection_score' is {_excerpt(score)}, expected a number (not NaN)"
    pts = box.get("num_pts", -1)
    if not _is_number(pts) or not math.isfinite(pts):
        return f"field 'num_pts' is {_excerpt(pts)}, expected a whole number"
    return None


def _excerpt(v: Any) -> str:
    text = json.dumps(v) if not isinstance(v, float) or math.isfinite(v) else repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _name_bad_box(path, boxes, owners, tokens) -> None:
    for k, box in enumerate(boxes):
        problem = _box_problem(box, tokens[owners[k]])
        if problem is not None:
            first = int(np.searchsorted(owners, owners[k]))
            raise InputError(path, f"sample {tokens[owners[k]]!r}, box {k - first}: {problem}")


def read_nuscenes_results(
    path: str | Path,
    sample_tokens: Sequence[str],
    config: NuscenesConfig = DETECTION_CVPR_2019,
) -> tuple[NuscenesBoxes, dict[str, Any]]:
    """The predictions of a nuScenes results JSON, checked, as arrays.

    Parameters
    ----------
    path : the results file.
    sample_tokens : the split's sample tokens; a box's ``sample`` indexes this sequence.
    config : gives ``max_boxes_per_sample``.

    Returns
    -------
    boxes : :class:`NuscenesBoxes` in the file's order (samples as listed, boxes as listed): the order that
        breaks ties of score. ``yaw`` is the devkit's ``quaternion_yaw`` of ``rotation``.
    meta : the file's ``meta`` object.

    Raises
    ------
    InputError
        naming the file and, for a box, its sample token, position and field: not JSON, no ``results`` or
        ``meta`` object, a sample of the split missing or a token not of it, too many boxes in a sample, or a
        box field the format refuses (module docstring).

    Notes
    -----
    A file in the shape codebases write is read by the compiled scanner
    (:mod:`occdata.eval.nuscenes_results_scan`); any other, and any file with a value to refuse, by the json
    module, which gives the same arrays or the error.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = _mapped(f)  # mapped, not copied: the file may be GBs
            try:
                scanned = scan_results(data, LABEL_OF, ATTRIBUTE_OF, config.max_boxes_per_sample)
            finally:
                _unmap(data)
    except OSError as e:
        raise InputError(path, f"cannot be read ({e.strerror})") from None
    if scanned is not None:
        _check_top(path, {**scanned.members, "results": dict.fromkeys(scanned.tokens)}, sample_tokens)
        arrays = _checked_arrays({**scanned.fields, "label": scanned.label, "attribute": scanned.attribute})
        if arrays is not None:
            owners = np.repeat(np.arange(len(scanned.tokens)), scanned.counts)
            return _boxes(arrays, owners, scanned.tokens, sample_tokens), scanned.members["meta"]
    return _read_json(path, sample_tokens, config)


def _mapped(f) -> bytes | mmap.mmap:
    # the open file's bytes as a read-only memory map (an empty file: empty bytes, which mmap refuses)
    if os.fstat(f.fileno()).st_size == 0:
        return b""
    return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)


def _unmap(data: bytes | mmap.mmap) -> None:
    # closed now if nothing still views it; else (an array of it not yet collected) when the last view goes
    if isinstance(data, mmap.mmap):
        try:
            data.close()
        except BufferError:
            gc.collect()
            with contextlib.suppress(BufferError):
                data.close()


def _check_top(path: Path, data: Any, sample_tokens: Sequence[str]) -> None:
    # the file's top level: results and meta objects, meta's entries, the split's sample tokens and no other
    if not isinstance(data, dict):
        raise InputError(path, "is not a JSON object with 'results' and 'meta'")
    for key in ("results", "meta"):
        if not isinstance(data.get(key), dict):
            what = "has no" if key not in data else "has a non-object"
            raise InputError(path, f"{what} field {key!r} (a nuScenes results file has 'results' and 'meta' objects)")
    meta = data["meta"]
    for key in META_KEYS:
        if not isinstance(meta.get(key), bool):
            raise InputError(path, f"meta field {key!r} is {_excerpt(meta.get(key))}, expected true or false")
    results = data["results"]
    index = set(sample_tokens)
    missing = [t for t in sample_tokens if t not in results]
    if missing:
        raise InputError(path, f"has no entry for {len(missing)} sample(s) of the split, the first {missing[0]!r}")
    extra = [t for t in results if t not in index]
    if extra:
        raise InputError(path, f"has {len(extra)} sample token(s) not of the split, the first {extra[0]!r}")


def _boxes(arrays: dict, owners: np.ndarray, tokens: Sequence[str], sample_tokens: Sequence[str]) -> NuscenesBoxes:
    index = {t: i for i, t in enumerate(sample_tokens)}
    sample = np.array([index[t] for t in tokens], dtype=np.int64)[owners]
    return NuscenesBoxes(sample=sample, **arrays)


def _read_json(path: Path, sample_tokens: Sequence[str], config: NuscenesConfig):
    # the json module's reading: any text the scanner does not take, and the naming of what is wrong
    try:
        data = json.loads(path.read_bytes())
    except OSError as e:
        raise InputError(path, f"cannot be read ({e.strerror})") from None
    except UnicodeDecodeError:
        raise InputError(path, "is not UTF-8 text") from None
    except json.JSONDecodeError as e:
        raise InputError(path, f"is not JSON ({e.msg})", e.lineno) from None
    _check_top(path, data, sample_tokens)
    results = data["results"]
    tokens = list(results)
    owners_list: list[int] = []
    boxes: list[Any] = []
    for s, token in enumerate(tokens):
        sample_boxes = results[token]
        if not isinstance(sample_boxes, list):
            raise InputError(path, f"sample {token!r}: is a {type(sample_boxes).__name__}, expected a list of boxes")
        if len(sample_boxes) > config.max_boxes_per_sample:
            raise InputError(
                path, f"sample {token!r}: {len(sample_boxes)} boxes, at most {config.max_boxes_per_sample} are allowed"
            )
        owners_list.extend([s] * len(sample_boxes))
        boxes.extend(sample_boxes)
    owners = np.asarray(owners_list, dtype=np.int64)
    arrays = _box_arrays(boxes, owners, tokens)
    if arrays is None:
        _name_bad_box(path, boxes, owners, tokens)
        raise InputError(path, "holds a box that cannot be read")  # not reached: the slow path names it
    return _boxes(arrays, owners, tokens, sample_tokens), data["meta"]


def _box_arrays(boxes: list, owners: np.ndarray, tokens: list[str]) -> dict[str, np.ndarray] | None:
    # The fields of parsed boxes as arrays, None at the first sign of a bad box (the slow path then names it).
    n = len(boxes)
    try:
        if any(b["sample_token"] != tokens[o] for b, o in zip(boxes, owners.tolist(), strict=True)):
            return None
        columns = {}
        for key, k in _VECTORS.items():
            a = np.array([b[key] for b in boxes], dtype=None).reshape(n, -1) if n else np.zeros((0, k))
            if a.dtype.kind not in "biuf" or a.shape != (n, k):
                return None
            columns[key] = a.astype(np.float64)
        label = np.array([LABEL_OF[b["detection_name"]] for b in boxes], dtype=np.int64)
        attribute = np.array([ATTRIBUTE_OF[b["attribute_name"]] for b in boxes], dtype=np.int64)
        raw_score = [b.get("detection_score", -1.0) for b in boxes]
        raw_pts = [b.get("num_pts", -1) for b in boxes]
    except (KeyError, TypeError, ValueError):
        return None
    if not all(_is_number(v) for v in raw_score) or not all(_is_number(v) for v in raw_pts):
        return None
    columns["detection_score"] = np.array(raw_score, dtype=np.float64)
    columns["num_pts"] = np.array(raw_pts, dtype=np.float64)
    return _checked_arrays({**columns, "label": label, "attribute": attribute})


def _checked_arrays(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
    # NuscenesBoxes' fields from the file's float64 columns and indices; None if a value is refused
    score, pts = columns["detection_score"], columns["num_pts"]
    finite = [np.isfinite(columns[k]).all() for k in ("translation", "size", "rotation")]
    if not all(finite) or np.isnan(score).any() or not np.isfinite(pts).all() or not (columns["size"] > 0).all():
        return None
    return {
        "translation": columns["translation"],
        "size": columns["size"],
        "yaw": quaternion_yaw(columns["rotation"]),
        "velocity": columns["velocity"],
        "label": columns["label"],
        "attribute": columns["attribute"],
        "score": score,
        "num_pts": pts.astype(np.int64),  # int(), as DetectionBox.deserialize
    }


def yaw_quaternion(yaw: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (w, x, y, z) of rotations by ``yaw`` (N,) radians about z."""
    half = np.asarray(yaw, dtype=np.float64) / 2
    return np.stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], axis=-1)


def write_nuscenes_results(
    path: str | Path,
    sample_tokens: Sequence[str],
    boxes: NuscenesBoxes,
    meta: Mapping[str, bool] | None = None,
) -> None:
    """Write predictions as a nuScenes results JSON (every sample of ``sample_tokens``, in its order).

    Rotations are written as the quaternion of ``yaw`` about z; floats in their shortest exact form, so that the
    file reads back to the same translations, sizes, velocities and scores (yaw to float64 rounding). ``meta``
    defaults to a camera-only method (``use_camera`` true, the others false). Written atomically.
    """
    meta = dict(meta) if meta is not None else {k: k == "use_camera" for k in META_KEYS}
    rotation = yaw_quaternion(boxes.yaw)
    results: dict[str, list] = {t: [] for t in sample_tokens}
    for i in range(len(boxes)):
        token = sample_tokens[boxes.sample[i]]
        attribute = int(boxes.attribute[i])
        results[token].append(
            {
                "sample_token": token,
                "translation": boxes.translation[i].tolist(),
                "size": boxes.size[i].tolist(),
                "rotation": rotation[i].tolist(),
                "velocity": boxes.velocity[i].tolist(),
                "detection_name": DETECTION_NAMES[boxes.label[i]],
                "detection_score": float(boxes.score[i]),
                "attribute_name": ATTRIBUTE_NAMES[attribute] if attribute >= 0 else "",
            }
        )
    atomic_write_bytes(Path(path), json.dumps({"meta": meta, "results": results}).encode())
