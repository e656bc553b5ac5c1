"""The machine-readable schema of a store's tables and arrays, and the checks against it.

:data:`SCHEMA` is the source of truth; ``schemas/store.schema.json`` is its copy for other tools, written by
``python -m occdata.store.schema --json > schemas/store.schema.json`` (a test keeps the two equal), and
``--markdown`` prints the column tables of ``schemas/README.md``.

Column types are spelled compactly: ``int32``, ``float64``, ``string``, ``bool``...; ``float64[4,4]`` is a
4 x 4 matrix stored flattened, row-major, as an Arrow ``fixed_size_list<double>[16]`` (its shape is kept in
the field's metadata, so ``Store.matrix`` gives (F, 4, 4) back without a Python loop); ``float64[*,3]`` is a
list of 3-vectors whose count is fixed within a store (``fixed_size_list`` of 3n) or may vary (``list``).

Validation is deliberately loose where datasets differ: a table may hold any extra column (Waymo-specific
ones, for instance); a column the schema names must have the schema's type (the writer casts numeric columns
to it when the cast is exact, e.g. a Python int to int32), and a required column must be present.
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Mapping

import numpy as np
import pyarrow as pa

from occdata.errors import StoreError

SHAPE_KEY = b"occdata.shape"

_PRIMITIVES: dict[str, pa.DataType] = {
    "bool": pa.bool_(),
    "int8": pa.int8(),
    "int16": pa.int16(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "uint8": pa.uint8(),
    "uint16": pa.uint16(),
    "uint32": pa.uint32(),
    "uint64": pa.uint64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "string": pa.string(),
}
_TYPE_RE = re.compile(r"^(?P<prim>[a-z0-9]+)(?:\[(?P<dims>[0-9*,]+)\])?$")


def _col(type_: str, doc: str, required: bool = False, unit: str = "") -> dict:
    out = {"type": type_, "required": required, "doc": doc}
    if unit:
        out["unit"] = unit
    return out


_BOOKKEEPING = {
    "frame_index": _col("int64", "global frame index, 0 .. F-1 in store order (added by the store at commit)", True),
    "part": _col("string", "name of the part holding the frame (added by the store)", True),
    "index_in_part": _col("int32", "the frame's index within its part (added by the store)", True),
}

SCHEMA: dict = {
    "$comment": "Generated from occdata/store/schema.py (python -m occdata.store.schema); do not edit.",
    "schema_version": 1,
    "types": {
        "primitive": sorted(_PRIMITIVES),
        "matrix": "<primitive>[d1,d2,...]: fixed_size_list<primitive>[d1*d2*...], row-major; field metadata "
        "'occdata.shape' holds the shape as JSON",
        "vectors": "<primitive>[*,d]: fixed_size_list<primitive>[n*d], one n per store, or list<primitive>",
    },
    "tables": {
        "frames": {
            "doc": "one row per frame, in frame_index order",
            "columns": {
                **_BOOKKEEPING,
                "frame_id": _col("string", "the source's frame id (KITTI: '000123'; unique within a split)", True),
                "split": _col(
                    "string", "train, val, trainval, test, ... (the split the frame was converted for)", True
                ),
                "sequence": _col("string", "sequence or segment name ('' for KITTI's object benchmark)", True),
                "timestamp": _col("int64", "capture time, -1 if unknown", True, "microseconds since the epoch"),
                "image_height": _col("int32", "true image height H (arrays are stored padded per part)", True, "px"),
                "image_width": _col("int32", "true image width W", True, "px"),
                "K": _col("float64[3,3]", "intrinsics of the image camera (exact pinhole)", True, "px"),
                "lidar_to_frame": _col(
                    "float64[4,4]", "raw LiDAR (KITTI velodyne, Waymo vehicle) -> sample frame", True, "m"
                ),
                "cam_to_frame": _col("float64[4,4]", "OpenCV image camera -> sample frame", True, "m"),
                "lidar_origins": _col("float64[*,3]", "origin of each LiDAR, in the sample frame", True, "m"),
                "num_points": _col("int64", "points stored for the frame (rows of 'points')"),
                "num_objects": _col("int32", "rows of the frame in the objects table"),
            },
        },
        "calibration": {
            "doc": "one row per frame: the source calibration as given (dataset-specific columns)",
            "columns": {
                **_BOOKKEEPING,
                "frame_id": _col("string", "as in frames", True),
            },
        },
        "objects": {
            "doc": "one row per labelled object, grouped by frame in frame_index order (0 rows for a frame "
            "without objects)",
            "columns": {
                "frame_index": _col("int64", "the object's frame (added by the store at commit)", True),
                "part": _BOOKKEEPING["part"],
                "index_in_part": _col("int32", "the object's frame's index within its part (added by the store)", True),
                "frame_id": _col("string", "as in frames", True),
                "class_name": _col("string", "the source's class (KITTI type, e.g. Car, Pedestrian, DontCare)", True),
                "box_3d": _col(
                    "float64[7]",
                    "x, y, z (geometric centre), l, w, h, yaw in the sample frame; NaN for "
                    "boxes without 3D extent (KITTI DontCare)",
                    True,
                    "m, rad",
                ),
                "box_2d": _col("float64[4]", "x1, y1, x2, y2 in image coordinates", False, "px"),
                "ignore": _col("bool", "true for regions to ignore (KITTI DontCare)", True),
                "difficulty": _col("int8", "KITTI: 0 easy, 1 moderate, 2 hard, -1 none; Waymo: 1 LEVEL_1, 2 LEVEL_2"),
                "num_lidar_points": _col("int32", "stored LiDAR points inside the 3D box"),
            },
        },
    },
    "datasets": {
        "kitti": {
            "doc": "KITTI 3D object benchmark",
            "tables": {
                "frames": {
                    "columns": {
                        "num_points_raw": _col("int64", "points in the velodyne file (num_points: those kept)"),
                        "source_image": _col("string", "image_2 file name", True),
                        "source_velodyne": _col("string", "velodyne file name", True),
                        "source_calib": _col("string", "calib file name", True),
                        "source_label": _col("string", "label_2 file name ('' for the test split)", True),
                        "point_selection": _col(
                            "string",
                            "'all': every velodyne row, in file order; no column: the x > 0 rows (--points front)",
                        ),
                    }
                },
                "calibration": {
                    "columns": {
                        "P0": _col("float64[3,4]", "projection matrix of rectified camera 0", True, "px"),
                        "P1": _col("float64[3,4]", "projection matrix of rectified camera 1", True, "px"),
                        "P2": _col("float64[3,4]", "projection matrix of rectified camera 2 (image_2)", True, "px"),
                        "P3": _col("float64[3,4]", "projection matrix of rectified camera 3", True, "px"),
                        "R0_rect": _col("float64[3,3]", "rectifying rotation of the reference camera", True),
                        "Tr_velo_to_cam": _col("float64[3,4]", "velodyne -> reference camera", True, "m"),
                        "Tr_imu_to_velo": _col(
                            "float64[3,4]", "IMU (OXTS) -> velodyne; NaN where the calib file has none", False, "m"
                        ),
                    }
                },
                "objects": {
                    "columns": {
                        "truncation": _col("float32", "label_2 truncated, 0 .. 1", True),
                        "occlusion": _col("int8", "label_2 occluded: 0 visible .. 3 unknown", True),
                        "alpha": _col("float64", "label_2 observation angle", True, "rad"),
                        "rotation_y": _col("float64", "label_2 rotation_y about the camera y axis", True, "rad"),
                        "dimensions_hwl": _col("float64[3]", "label_2 height, width, length", True, "m"),
                        "location": _col("float64[3]", "label_2 bottom centre, rectified reference camera", True, "m"),
                    }
                },
            },
        },
        "waymo": {
            "doc": "Waymo Open Dataset, one sample per camera image (FRONT by default; v1 TFRecords or v2 Parquet)",
            "tables": {
                "frames": {
                    "columns": {
                        "camera": _col("string", "the camera whose image the sample is: FRONT, FRONT_LEFT, ..."),
                        "num_points_raw": _col("int64", "points of the five LiDARs before RecordOptions.points picks"),
                        "frame_in_segment": _col("int32", "the frame's index in its segment (before sampling)"),
                        "source_file": _col("string", "TFRecord or Parquet file name"),
                        "source_record": _col("int32", "record (v1) or row (v2) of the frame in its file"),
                        "pose": _col("float64[4,4]", "vehicle -> world at the frame time", False, "m"),
                        "vehicle_to_image_time": _col(
                            "float64[4,4]", "vehicle at LiDAR time -> vehicle at the FRONT exposure", False, "m"
                        ),
                        "camera_velocity": _col(
                            "float64[3]", "camera velocity at the image's reference time, sample frame", False, "m/s"
                        ),
                        "camera_angular_velocity": _col(
                            "float64[3]", "camera angular velocity, sample frame (rolling shutter)", False, "rad/s"
                        ),
                        "image_scale": _col("float64", "scale of the stored image against the camera's"),
                        "point_quantum": _col("float64", "rounding step of stored points, 0 = none", False, "m"),
                        "point_selection": _col(
                            "string", "points kept: grid / camera (those the label sets need) or all", False
                        ),
                        "camera_margin": _col("float64", "camera window: the image grown by this on each side", False),
                        "lidar_names": _col("string", "comma-separated LiDAR names, in lidar_origins order"),
                        "time_of_day": _col("string", "context stats: Day, Night, Dawn/Dusk"),
                        "location": _col("string", "context stats: location"),
                        "weather": _col("string", "context stats: weather"),
                        "conversion": _col("string", "converter options, JSON"),
                    }
                },
                "calibration": {
                    "columns": {
                        "camera_intrinsic": _col("float64[9]", "f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3 as given"),
                        "camera_extrinsic": _col("float64[4,4]", "FRONT camera -> vehicle as given", False, "m"),
                        "camera_width": _col("int32", "width of the camera's raw image", False, "px"),
                        "camera_height": _col("int32", "height of the camera's raw image", False, "px"),
                        "K_raw": _col("float64[3,3]", "raw intrinsics, pixel centres on integers", False, "px"),
                        "vehicle_to_cam": _col("float64[4,4]", "vehicle -> OpenCV FRONT camera", False, "m"),
                        "lidar_extrinsics": _col("float64[*,4,4]", "each LiDAR -> vehicle as given", False, "m"),
                    }
                },
                "objects": {
                    "columns": {
                        "no_points": _col("bool", "the box holds no LiDAR point (kept, flagged)"),
                        "num_stored_points": _col("int32", "stored points inside the box"),
                        "num_top_lidar_points": _col("int32", "the label's num_top_lidar_points_in_box"),
                        "detection_difficulty": _col("int8", "the label's detection_difficulty_level"),
                        "truncation": _col("float32", "1 - clipped / unclipped 2D box area"),
                        "occlusion": _col("int8", "unknown (3): Waymo labels carry no occlusion"),
                        "alpha": _col("float64", "KITTI-style observation angle", False, "rad"),
                        "rotation_y": _col("float64", "KITTI-style yaw about the camera y axis", False, "rad"),
                        "object_id": _col("string", "the label's tracking id"),
                        "waymo_type": _col("int8", "label type: 1 vehicle, 2 pedestrian, 3 sign, 4 cyclist"),
                        "camera_synced": _col("bool", "box_3d is the camera-synced box"),
                        "box_3d_vehicle": _col(
                            "float64[7]",
                            "the label's box (camera-synced where given) in the vehicle frame, as Waymo gives it; "
                            "box_3d is where the rolling-shutter image shows it",
                            False,
                            "m, rad",
                        ),
                        "speed": _col("float64[3]", "the label's velocity", False, "m/s"),
                        "accel": _col("float64[3]", "the label's acceleration", False, "m/s^2"),
                    }
                },
            },
        },
        "nuscenes": {
            "doc": "nuScenes, one sample per camera image of a key frame (id <sample_token>/<CHANNEL>)",
            "tables": {
                "frames": {
                    "columns": {
                        "camera": _col("string", "the camera channel: CAM_FRONT, CAM_FRONT_RIGHT, ..."),
                        "global_to_frame": _col(
                            "float64[4,4]", "global -> sample frame (the annotations' frame)", True, "m"
                        ),
                        "sample_token": _col("string", "the key frame's sample token", True),
                        "camera_token": _col("string", "the camera image's sample_data token", True),
                        "lidar_token": _col("string", "the key frame's LIDAR_TOP sample_data token", True),
                        "lidar_timestamp": _col("int64", "the LiDAR key frame's time", False, "us"),
                        "lidar_ego_translation": _col(
                            "float64[3]", "the ego's global position at the LiDAR key frame (class ranges)", False, "m"
                        ),
                        "sweeps": _col("int32", "previous LiDAR sweeps added to the key frame's (laser 1..sweeps)"),
                        "sweeps_asked": _col("int32", "--sweeps (a scene's first key frames have fewer before them)"),
                        "num_points_raw": _col("int64", "points of the sweeps before --points picks"),
                        "point_selection": _col("string", "points kept: camera (the camera window's) or all"),
                        "camera_margin": _col("float64", "camera window: the image grown by this on each side"),
                        "location": _col("string", "the log's location"),
                    }
                },
                "calibration": {
                    "columns": {
                        "camera_to_ego": _col("float64[4,4]", "the camera's calibrated_sensor", False, "m"),
                        "camera_ego_to_global": _col("float64[4,4]", "the ego_pose at the camera's time", False, "m"),
                        "lidar_to_ego": _col("float64[4,4]", "LIDAR_TOP's calibrated_sensor", False, "m"),
                        "lidar_ego_to_global": _col("float64[4,4]", "the ego_pose at the LiDAR's time", False, "m"),
                    }
                },
                "objects": {
                    "columns": {
                        "in_image": _col(
                            "bool",
                            "the devkit's BoxVisibility.ANY keeps it for this camera (the dataset's objects)",
                            True,
                        ),
                        "category": _col("string", "the nuScenes category (class_name: its detection class)"),
                        "attribute": _col("string", "the annotation's first attribute name, '' if none"),
                        "visibility": _col("string", "the annotation's visibility level (v0-40 ... v80-100)"),
                        "velocity": _col(
                            "float64[3]", "the devkit's box_velocity in the sample frame, NaN where none", False, "m/s"
                        ),
                        "num_lidar_pts": _col("int32", "the annotation's LiDAR points (all sweeps of the dataset)"),
                        "num_radar_pts": _col("int32", "the annotation's radar points"),
                        "translation_global": _col("float64[3]", "the annotation's centre, global frame", False, "m"),
                        "size_wlh": _col("float64[3]", "the annotation's width, length, height", False, "m"),
                        "rotation_global": _col("float64[4]", "the annotation's quaternion w, x, y, z, box -> global"),
                        "velocity_global": _col(
                            "float64[3]", "the devkit's box_velocity, global frame, NaN where none", False, "m/s"
                        ),
                        "annotation_token": _col("string", "the sample_annotation token"),
                        "instance_token": _col("string", "the instance token (one object across samples)"),
                    }
                },
            },
        },
    },
    "arrays": {
        "image": {
            "kind": "fixed",
            "dtype": "uint8",
            "rank": 3,
            "frame": "image",
            "unit": "RGB",
            "doc": "decoded image pixels (H, W, 3), padded per part; read() crops to the true size",
        },
        "image_bytes": {
            "kind": "ragged",
            "dtype": "uint8",
            "rank": 1,
            "frame": "image",
            "doc": "encoded image bytes (KITTI: the original PNG; Waymo: the undistorted FRONT image as JPEG)",
        },
        "points": {
            "kind": "ragged",
            "dtype": "float32",
            "rank": 2,
            "frame": "raw LiDAR",
            "unit": "m",
            "doc": "(N, C) LiDAR points x, y, z, intensity[, ...] in the raw LiDAR frame "
            "(lidar_to_frame maps them to the sample frame)",
        },
        "laser": {
            "kind": "ragged",
            "dtype": "uint8",
            "rank": 1,
            "doc": "(N,) index of the LiDAR that measured each point (lidar_origins row)",
        },
        "capture_time": {
            "kind": "ragged",
            "dtype": "float32",
            "rank": 1,
            "unit": "s",
            "doc": "(N,) when the rolling-shutter camera captured each point, after the image's reference time, "
            "in multiples of 2^-22 s; NaN: not seen (occdata.geometry.rolling_shutter)",
        },
        "labels/*/depth_index": {
            "kind": "fixed",
            "dtype": "int16",
            "rank": 2,
            "frame": "feature map",
            "doc": "(ceil(H/s), ceil(W/s)) smallest valid depth bin per cell, -1 none (CONVENTIONS.md)",
        },
        "labels/*/voxel_occupancy": {
            "kind": "fixed",
            "dtype": "int8",
            "rank": 3,
            "frame": "sample",
            "doc": "(X, Y, Z) 1 occupied, 0 free, -1 unknown (CONVENTIONS.md)",
        },
        "labels/*/depth_dense": {
            "kind": "fixed",
            "dtype": "float32",
            "rank": 2,
            "unit": "m",
            "frame": "image",
            "doc": "(H, W) the frame's dense depth map, 0 none: IP-Basic's fast completion of its sparse LiDAR "
            "depth map; only in a label set made with depth_dense (occdata.labels.depth_completion)",
        },
    },
}

TABLES = tuple(SCHEMA["tables"])


def parse_type(spelling: str) -> tuple[str, tuple | None]:
    """``"float64[4,4]"`` -> ``("float64", (4, 4))``; ``"int32"`` -> ``("int32", None)``; ``*`` -> -1."""
    m = _TYPE_RE.match(spelling)
    if not m or m.group("prim") not in _PRIMITIVES:
        raise ValueError(f"not a column type: {spelling!r}")
    dims = m.group("dims")
    if dims is None:
        return m.group("prim"), None
    shape = tuple(-1 if d == "*" else int(d) for d in dims.split(","))
    if any(d == -1 for d in shape[1:]) or any(d == 0 for d in shape):
        raise ValueError(f"not a column type: {spelling!r} (only the first dimension may be '*')")
    return m.group("prim"), shape


def arrow_type(spelling: str, count: int | None = None) -> pa.DataType:
    """The Arrow type of a spelled column type (``count`` resolves a leading ``*``)."""
    prim, shape = parse_type(spelling)
    if shape is None:
        return _PRIMITIVES[prim]
    if shape[0] == -1:
        if count is None:
            return pa.list_(_PRIMITIVES[prim])
        shape = (count, *shape[1:])
    return pa.list_(_PRIMITIVES[prim], int(np.prod(shape)))


def field_shape(field: pa.Field) -> tuple[int, ...] | None:
    """The per-row shape recorded in a list field's metadata (None if there is none)."""
    meta = field.metadata or {}
    if SHAPE_KEY in meta:
        return tuple(json.loads(meta[SHAPE_KEY]))
    if pa.types.is_fixed_size_list(field.type):
        return (field.type.list_size,)
    return None


def spell(field: pa.Field) -> str:
    """The compact spelling of a table field's type (the inverse of :func:`arrow_type`)."""
    t = field.type
    names = {v: k for k, v in _PRIMITIVES.items()}
    if pa.types.is_large_string(t):
        return "string"
    if pa.types.is_fixed_size_list(t) or pa.types.is_list(t) or pa.types.is_large_list(t):
        prim = names.get(t.value_type, str(t.value_type))
        shape = field_shape(field)
        if pa.types.is_fixed_size_list(t):
            return f"{prim}[{','.join(str(d) for d in shape)}]"
        return f"{prim}[*{''.join(',' + str(d) for d in (shape or ())[1:])}]"
    return names.get(t, str(t))


def columns_of(table_name: str, dataset: str) -> dict[str, dict]:
    """The schema's columns of a table, common ones then the dataset's."""
    cols = dict(SCHEMA["tables"][table_name]["columns"])
    ds = SCHEMA["datasets"].get(dataset, {}).get("tables", {}).get(table_name, {})
    cols.update(ds.get("columns", {}))
    return cols


def _type_ok(field: pa.Field, spelling: str) -> bool:
    prim, shape = parse_type(spelling)
    t = field.type
    if shape is None:
        return t == _PRIMITIVES[prim] or (prim == "string" and pa.types.is_large_string(t))
    if not (pa.types.is_fixed_size_list(t) or pa.types.is_list(t)) or t.value_type != _PRIMITIVES[prim]:
        return False
    tail = int(np.prod(shape[1:])) if len(shape) > 1 else 1
    if shape[0] == -1:
        if pa.types.is_list(t):
            return True
        got = field_shape(field) or (t.list_size,)
        return t.list_size % tail == 0 and (len(got) == 1 or tuple(got[1:]) == tuple(shape[1:]))
    if not pa.types.is_fixed_size_list(t) or t.list_size != int(np.prod(shape)):
        return False
    got = field_shape(field)
    return got is None or len(got) == 1 or tuple(got) == tuple(shape)


def conform_table(table: pa.Table, table_name: str, dataset: str, where: str) -> pa.Table:
    """Cast the columns the schema names to the schema's types where the cast is exact.

    Null-typed columns (from frames without objects) and numeric columns of another width are cast; the
    shape metadata of matrix columns is set. Anything else that does not match is left for
    :func:`check_table` to report.

    Raises
    ------
    StoreError
        A cast that would lose information (an int64 value beyond int32, a float to an int, ...).
    """
    cols = columns_of(table_name, dataset)
    if table.num_rows == 0:  # an empty table (no objects at all) still gets the required columns
        for name, spec in cols.items():
            if spec.get("required") and name not in table.column_names:
                target, meta = _empty_type(spec["type"])
                table = table.append_column(pa.field(name, target, metadata=meta), pa.array([], type=target))
    for i, field in enumerate(table.schema):
        spec = cols.get(field.name)
        if spec is None or _type_ok(field, spec["type"]):
            continue
        prim, shape = parse_type(spec["type"])
        t = field.type
        if table.num_rows == 0:  # no values: the type of an empty column means nothing (np.array([]))
            target, meta = _empty_type(spec["type"])
            table = table.set_column(i, pa.field(field.name, target, metadata=meta), pa.array([], type=target))
            continue
        count = None
        if shape is not None and shape[0] == -1 and pa.types.is_fixed_size_list(t):
            tail = int(np.prod(shape[1:]))
            count = t.list_size // tail if t.list_size % tail == 0 else None
        target = arrow_type(spec["type"], count)
        castable = (
            pa.types.is_null(t)
            or (
                shape is None
                and (pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_boolean(t))
                and (pa.types.is_integer(target) or pa.types.is_floating(target))
            )
            or (
                shape is not None
                and (pa.types.is_fixed_size_list(t) or pa.types.is_list(t))
                and (pa.types.is_fixed_size_list(target) and _list_size_ok(t, target) or pa.types.is_list(target))
                and (pa.types.is_integer(t.value_type) or pa.types.is_floating(t.value_type))
            )
        )
        if not castable:
            continue
        if pa.types.is_floating(t) and pa.types.is_integer(target):
            continue  # never round floats to integers: reported by check_table
        try:
            column = table.column(i).cast(target, safe=True)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as e:
            raise StoreError(
                f"{where}: column {table_name}.{field.name} of type {t} cannot be stored as {spec['type']}: {e}"
            ) from None
        meta = dict(field.metadata or {})
        if shape is not None and pa.types.is_fixed_size_list(target):
            full = shape if shape[0] != -1 else (target.list_size // int(np.prod(shape[1:])), *shape[1:])
            meta[SHAPE_KEY] = json.dumps(list(full)).encode()
        table = table.set_column(i, pa.field(field.name, target, metadata=meta or None), column)
    return table


def _empty_type(spelling: str) -> tuple[pa.DataType, dict | None]:
    """The Arrow type (leading ``*`` as a variable list) and field metadata of a spelled type."""
    _, shape = parse_type(spelling)
    meta = {SHAPE_KEY: json.dumps(list(shape)).encode()} if shape is not None else None
    return arrow_type(spelling), meta


def _list_size_ok(t: pa.DataType, target: pa.DataType) -> bool:
    return not pa.types.is_fixed_size_list(t) or t.list_size == target.list_size


def check_table(
    table: pa.Table | pa.Schema, table_name: str, dataset: str, where: str, skip: tuple[str, ...] = ()
) -> None:
    """Check a table against the schema: required columns present, named columns of the right type.

    Parameters
    ----------
    table : the table (or its schema).
    table_name : "frames", "calibration" or "objects".
    dataset : the store's dataset (its own columns are checked too; unknown datasets: the common ones).
    where : the file or part, for the message.
    skip : columns not to require (a part's tables have no ``frame_index`` yet).

    Raises
    ------
    StoreError
        Listing every missing column and every wrong type.
    """
    schema = table.schema if isinstance(table, pa.Table) else table
    problems = []
    for name, spec in columns_of(table_name, dataset).items():
        idx = schema.get_field_index(name)
        if idx < 0:
            if spec.get("required") and name not in skip:
                problems.append(f"column {name!r} ({spec['type']}) is missing")
            continue
        field = schema.field(idx)
        if not _type_ok(field, spec["type"]):
            problems.append(f"column {name!r} is {spell(field)} ({field.type}), the schema says {spec['type']}")
    if problems:
        raise StoreError(f"{where}: the {table_name} table does not match the store schema: " + "; ".join(problems))


def check_arrays(arrays: Mapping[str, Mapping], where: str) -> None:
    """Check array descriptions (``name -> {"kind", "dtype", "inner_shape"}``) against the schema's arrays.

    Raises
    ------
    StoreError
        An array the schema names has another kind, dtype or rank.
    """
    known = SCHEMA["arrays"]
    problems = []
    for name, desc in arrays.items():
        parts = name.split("/")
        key = f"labels/*/{parts[2]}" if len(parts) == 3 and parts[0] == "labels" else name
        spec = known.get(key)
        if spec is None:
            continue
        rank = len(desc["inner_shape"]) + (1 if desc["kind"] == "ragged" else 0)
        got = (desc["kind"], np.dtype(desc["dtype"]).name, rank)
        want = (spec["kind"], spec["dtype"], spec["rank"])
        if got != want:
            problems.append(
                f"array {name!r} is {got[0]} {got[1]} rank {got[2]}, the schema says {want[0]} {want[1]} rank {want[2]}"
            )
    if problems:
        raise StoreError(f"{where}: " + "; ".join(problems))


def schema_json() -> str:
    """:data:`SCHEMA` as the text of ``schemas/store.schema.json``."""
    return json.dumps(SCHEMA, indent=2, sort_keys=False) + "\n"


def markdown_tables() -> str:
    """The column and array tables of ``schemas/README.md``."""
    out = []
    datasets = ["(all)"] + list(SCHEMA["datasets"])
    for table_name, t in SCHEMA["tables"].items():
        out.append(f"### `{table_name}` — {t['doc']}\n")
        out.append("| column | type | required | unit | dataset | meaning |")
        out.append("|---|---|---|---|---|---|")
        for ds in datasets:
            if ds == "(all)":
                cols = t["columns"]
            else:
                cols = SCHEMA["datasets"][ds]["tables"].get(table_name, {}).get("columns", {})
            for name, c in cols.items():
                out.append(
                    f"| `{name}` | `{c['type']}` | {'yes' if c['required'] else ''} | {c.get('unit', '')} "
                    f"| {ds} | {c['doc']} |"
                )
        out.append("")
    out.append("### Arrays\n")
    out.append("| array | kind | dtype | rank | frame | unit | meaning |")
    out.append("|---|---|---|---|---|---|---|")
    for name, a in SCHEMA["arrays"].items():
        out.append(
            f"| `{name}` | {a['kind']} | {a['dtype']} | {a['rank']} | {a.get('frame', '')} "
            f"| {a.get('unit', '')} | {a['doc']} |"
        )
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    if "--markdown" in sys.argv[1:]:
        sys.stdout.write(markdown_tables())
    else:
        sys.stdout.write(schema_json())
