"""Waymo prediction files: a serialized ``metrics_pb2.Objects``, the official submission format.

Each ``Object`` holds a ``Label`` (its 3D box in the vehicle frame at the frame's timestamp: centre, length,
width, height, heading; its type), a score in [0, 1], ``context_name`` (the segment),
``frame_timestamp_micros`` and, for camera predictions, ``camera_name``. Read and written with the project's
own protobuf schema (:mod:`occdata.formats.waymo_protos`), no TensorFlow. A frame is keyed as the store keys
it: ``"<context_name>/<frame_timestamp_micros>"``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from occdata.classes import WAYMO_CLASS_OF_TYPE
from occdata.errors import InputError, OccDataError
from occdata.store.atomic import atomic_write_bytes

TYPE_OF_CLASS = {name: number for number, name in WAYMO_CLASS_OF_TYPE.items()}
"""Class name -> Waymo ``Label.Type`` number."""

KNOWN_TYPES = tuple(sorted(WAYMO_CLASS_OF_TYPE))
"""The ``Label.Type`` numbers a prediction may hold: VEHICLE, PEDESTRIAN, SIGN, CYCLIST (not TYPE_UNKNOWN)."""


def _schema():
    try:
        from occdata.formats import waymo_protos as schema
    except ImportError as e:  # protobuf is the waymo extra's
        raise OccDataError(f"Waymo prediction files need protobuf: pip install 'occdata[waymo]' ({e})") from None
    return schema


CAMERA_NUMBERS = {"FRONT": 1, "FRONT_LEFT": 2, "FRONT_RIGHT": 3, "SIDE_LEFT": 4, "SIDE_RIGHT": 5}
"""``CameraName`` numbers of the five cameras (the last part of a multi-camera store's frame ids)."""


def frame_key(context_name: str, timestamp_micros: int) -> str:
    """The store's frame id of a Waymo frame (of its FRONT sample in a FRONT-only store)."""
    return f"{context_name}/{int(timestamp_micros)}"


def split_frame_id(frame_id: str) -> tuple[str, int, int]:
    """``(context_name, frame_timestamp_micros, camera_name)`` of a store's frame id: ``<context>/<timestamp>``
    (camera 0: not named) or ``<context>/<timestamp>/<CAMERA>`` (a store of several cameras).

    Raises
    ------
    OccDataError
        Not of either form.
    """
    parts = str(frame_id).split("/")
    camera = CAMERA_NUMBERS.get(parts[-1], -1) if len(parts) == 3 else 0
    if len(parts) not in (2, 3) or not parts[0] or not parts[1].isdigit() or camera < 0:
        raise OccDataError(f"frame id {frame_id!r} is not <context_name>/<frame_timestamp_micros>[/<CAMERA>]")
    return parts[0], int(parts[1]), camera


def read_waymo_objects(
    path: str | Path, drop_unknown_types: bool = False, dropped: Counter | None = None
) -> dict[str, dict[str, np.ndarray]]:
    """The predictions of an ``Objects`` file, by frame.

    Parameters
    ----------
    path : the file.
    drop_unknown_types : leave out objects whose type is not one of :data:`KNOWN_TYPES` (TYPE_UNKNOWN, or a
        number outside ``Label.Type``); refused otherwise.
    dropped : if given, counts the objects left out, by type (its enum name, or ``"type N"``).

    Returns
    -------
    frame id -> ``boxes`` (D, 7) float64 (x, y, z, length, width, height, heading), vehicle frame, metres /
    radians; ``types`` (D,) int64 ``Label.Type``; ``scores`` (D,) float64; ``camera_name`` (D,) int64 (0 if
    unset).

    Raises
    ------
    InputError
        naming the file: not an ``Objects`` message, or object N without a box, a type, a context name or a
        timestamp, of an unknown type (without ``drop_unknown_types``), or with a box value or score that is not
        a finite number within float32's range (the metric's precision).
    """
    schema = _schema()
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "is not a file of Waymo predictions (a serialized metrics_pb2.Objects)")
    try:
        message = schema.Objects.FromString(path.read_bytes())
    except Exception as e:  # protobuf's DecodeError, and what a truncated varint raises
        raise InputError(path, f"is not a serialized metrics_pb2.Objects ({type(e).__name__}: {e})") from None
    frames: dict[str, dict[str, list]] = {}
    for n, o in enumerate(message.objects):
        kind = _label_type(o.object)
        missing = [
            what
            for what, ok in (
                ("object.box", o.object.HasField("box")),
                ("object.type", kind is not None),
                ("context_name", o.HasField("context_name")),
                ("frame_timestamp_micros", o.HasField("frame_timestamp_micros")),
            )
            if not ok
        ]
        if missing:
            raise InputError(path, f"object {n} has no {', '.join(missing)}", line=None)
        if kind not in KNOWN_TYPES:
            name = schema.LABEL_TYPE_OF.get(kind)
            if not drop_unknown_types:
                known = ", ".join(f"{schema.LABEL_TYPE_OF[t]} ({t})" for t in KNOWN_TYPES)
                what = f"{name} ({kind})" if name else f"type number {kind}, outside Label.Type"
                raise InputError(
                    path,
                    f"object {n} is of {what}: not a type the metric knows (known: {known}); "
                    "--drop-unknown-classes leaves such objects out",
                )
            if dropped is not None:
                dropped[name or f"type {kind}"] += 1
            continue
        b = o.object.box
        box = (b.center_x, b.center_y, b.center_z, b.length, b.width, b.height, b.heading)
        for field, v in zip(_BOX_FIELDS, (*box, o.score), strict=True):
            # the metric computes in float32, as the official op: a larger value would become an infinity
            if not (math.isfinite(v) and abs(v) <= _FLOAT32_MAX):
                raise InputError(path, f"object {n} has {field} = {v!r}: not a finite number within float32's range")
        f = frames.setdefault(frame_key(o.context_name, o.frame_timestamp_micros), _empty())
        f["boxes"].append(box)
        f["types"].append(kind)
        f["scores"].append(float(o.score))
        f["camera_name"].append(int(o.camera_name))
    return {
        key: {
            "boxes": np.asarray(f["boxes"], dtype=np.float64).reshape(-1, 7),
            "types": np.asarray(f["types"], dtype=np.int64),
            "scores": np.asarray(f["scores"], dtype=np.float64),
            "camera_name": np.asarray(f["camera_name"], dtype=np.int64),
        }
        for key, f in frames.items()
    }


_BOX_FIELDS = tuple(f"object.box.{k}" for k in ("center_x", "center_y", "center_z", "length", "width", "height",
                                                  "heading")) + ("score",)  # fmt: skip
_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _label_type(label) -> int | None:
    """A ``Label``'s type number, None if it has none. proto2 keeps a number outside the enum as an unknown
    field (``HasField`` is then False): it is read from there, so that it can be named."""
    if label.HasField("type"):
        return int(label.type)
    number = label.DESCRIPTOR.fields_by_name["type"].number
    from google.protobuf import unknown_fields  # protobuf is there: the message was parsed

    values = [f.data for f in unknown_fields.UnknownFieldSet(label) if f.field_number == number and f.wire_type == 0]
    # an enum is an int32: a negative number is written as a 64-bit two's complement varint
    return (values[-1] - (1 << 64) if values[-1] >= 1 << 63 else values[-1]) if values else None


def write_waymo_objects(path: str | Path, frames: Mapping[str, Mapping[str, np.ndarray]], camera_name: int = 1) -> None:
    """Write predictions by frame id (``"<context>/<timestamp>[/<CAMERA>]"``: ``boxes`` (D, 7) vehicle frame,
    ``types`` (D,) ``Label.Type``, ``scores`` (D,)) as one ``Objects`` file, whole or not at all.

    ``camera_name`` is set on every object: the frame id's camera, else ``camera_name`` (1, FRONT, by
    default; 0 leaves it unset). Scores are stored as float32, as the format holds them.
    """
    schema = _schema()
    message = schema.Objects()
    for key, f in frames.items():
        context, stamp, named = split_frame_id(key)
        camera = named or camera_name
        boxes = np.asarray(f["boxes"], dtype=np.float64).reshape(-1, 7)
        for box, kind, score in zip(boxes, np.asarray(f["types"]).reshape(-1), np.asarray(f["scores"]).reshape(-1),
                                    strict=True):  # fmt: skip
            o = message.objects.add()
            o.context_name, o.frame_timestamp_micros, o.score = context, int(stamp), float(score)
            if camera:
                o.camera_name = int(camera)
            o.object.type = int(kind)
            b = o.object.box
            b.center_x, b.center_y, b.center_z, b.length, b.width, b.height, b.heading = (float(v) for v in box)
    atomic_write_bytes(path, message.SerializeToString())


def _empty() -> dict[str, list]:
    return {"boxes": [], "types": [], "scores": [], "camera_name": []}
