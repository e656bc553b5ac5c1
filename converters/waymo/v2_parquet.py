"""Waymo v2: Parquet components ``{split}/{component}/{segment}.parquet`` -> :class:`~.model.WaymoFrame`.

Every component is one Parquet file per segment (where they lie: :mod:`.layout`), one row per key. Keys are
``key.segment_context_name``, ``key.frame_timestamp_micros`` and, by component, ``key.camera_name`` /
``key.laser_name`` / ``key.laser_object_id`` / ``key.camera_object_id``. Value columns are named
``[<ComponentClass>].<field path>`` as the official ``v2/perception/*.py`` dataclasses flatten (e.g.
``[LiDARComponent].range_image_return1.values``, ``[CameraCalibrationComponent].intrinsic.f_u``); the names
used here are collected in :data:`COLUMNS`.

Real files differ from the declared Arrow types in places (the real ``camera_hkp`` file here stores
``key.camera_name`` as the enum NAME string, the real ``vehicle_pose`` stores its transform as float32), so
every reader here accepts a name or a number for sensor keys and casts numbers to float64 / int.

Memory: calibrations, boxes and poses of a segment are small and read whole; the large components
(``camera_image``, ``lidar``, ``lidar_pose``, ``lidar_camera_projection``) are streamed in row batches and
buffered per frame, so a segment is never loaded at once when its rows are grouped by frame (as the official
files are); rows in any other order are still handled, at the cost of buffering.
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Callable, Container, Iterator
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from occdata.errors import InputError

from .layout import COMPONENTS, component_path, list_segments, split_dirs
from .model import (
    Boxes2D,
    Boxes3D,
    CameraCalibration,
    CameraImage,
    LaserCalibration,
    LaserScan,
    RangeImageReturn,
    Source,
    WaymoFrame,
    camera_number,
    laser_number,
)
from .range_image import check_scans, shape_values

__all__ = [
    "COLUMNS",
    "V2Segment",
    "read_component",
    "read_v2_frames",
    "read_vehicle_poses",
]

KEY_SEGMENT = "key.segment_context_name"
KEY_TIMESTAMP = "key.frame_timestamp_micros"
KEY_CAMERA = "key.camera_name"
KEY_LASER = "key.laser_name"
KEY_LASER_OBJECT = "key.laser_object_id"
KEY_CAMERA_OBJECT = "key.camera_object_id"


def _c(component: str, path: str) -> str:
    return f"[{COMPONENTS[component]}].{path}"


_BOX3D = ("center.x", "center.y", "center.z", "size.x", "size.y", "size.z", "heading")
_INTRINSIC = ("f_u", "f_v", "c_u", "c_v", "k1", "k2", "p1", "p2", "k3")

COLUMNS = MappingProxyType(
    {
        "vehicle_pose": {"world_from_vehicle": _c("vehicle_pose", "world_from_vehicle.transform")},
        "camera_calibration": {
            **{k: _c("camera_calibration", f"intrinsic.{k}") for k in _INTRINSIC},
            "extrinsic": _c("camera_calibration", "extrinsic.transform"),
            "width": _c("camera_calibration", "width"),
            "height": _c("camera_calibration", "height"),
            "rolling_shutter_direction": _c("camera_calibration", "rolling_shutter_direction"),
        },
        "lidar_calibration": {
            "extrinsic": _c("lidar_calibration", "extrinsic.transform"),
            "min": _c("lidar_calibration", "beam_inclination.min"),
            "max": _c("lidar_calibration", "beam_inclination.max"),
            "values": _c("lidar_calibration", "beam_inclination.values"),
        },
        "camera_image": {
            "image": _c("camera_image", "image"),
            "pose": _c("camera_image", "pose.transform"),
            **{f"v_{a}": _c("camera_image", f"velocity.linear_velocity.{a}") for a in "xyz"},
            **{f"w_{a}": _c("camera_image", f"velocity.angular_velocity.{a}") for a in "xyz"},
            "pose_timestamp": _c("camera_image", "pose_timestamp"),
            "shutter": _c("camera_image", "rolling_shutter_params.shutter"),
            "camera_trigger_time": _c("camera_image", "rolling_shutter_params.camera_trigger_time"),
            "camera_readout_done_time": _c("camera_image", "rolling_shutter_params.camera_readout_done_time"),
        },
        "lidar": {
            f"return{r}.{p}": _c("lidar", f"range_image_return{r}.{p}") for r in (1, 2) for p in ("values", "shape")
        },
        "lidar_camera_projection": {
            f"return{r}.{p}": _c("lidar_camera_projection", f"range_image_return{r}.{p}")
            for r in (1, 2)
            for p in ("values", "shape")
        },
        "lidar_pose": {f"return1.{p}": _c("lidar_pose", f"range_image_return1.{p}") for p in ("values", "shape")},
        "lidar_box": {
            **{f"box.{k}": _c("lidar_box", f"box.{k}") for k in _BOX3D},
            "type": _c("lidar_box", "type"),
            "num_lidar_points_in_box": _c("lidar_box", "num_lidar_points_in_box"),
            "num_top_lidar_points_in_box": _c("lidar_box", "num_top_lidar_points_in_box"),
            **{f"speed.{a}": _c("lidar_box", f"speed.{a}") for a in "xyz"},
            **{f"acceleration.{a}": _c("lidar_box", f"acceleration.{a}") for a in "xyz"},
            "detection": _c("lidar_box", "difficulty_level.detection"),
            "tracking": _c("lidar_box", "difficulty_level.tracking"),
        },
        "lidar_camera_synced_box": {
            "most_visible_camera_name": _c("lidar_camera_synced_box", "most_visible_camera_name"),
            **{f"box.{k}": _c("lidar_camera_synced_box", f"camera_synced_box.{k}") for k in _BOX3D},
        },
        "projected_lidar_box": {
            **{f"box.{k}": _c("projected_lidar_box", f"box.{k}") for k in ("center.x", "center.y", "size.x", "size.y")},
            "type": _c("projected_lidar_box", "type"),
        },
        "camera_box": {
            **{f"box.{k}": _c("camera_box", f"box.{k}") for k in ("center.x", "center.y", "size.x", "size.y")},
            "type": _c("camera_box", "type"),
        },
        "stats": {k: _c("stats", k) for k in ("time_of_day", "location", "weather")},
    }
)
"""Per component: short name -> exact v2 column name (as flattened by the official v2 dataclasses)."""

_KEYS = MappingProxyType(
    {
        "vehicle_pose": (KEY_SEGMENT, KEY_TIMESTAMP),
        "camera_calibration": (KEY_SEGMENT, KEY_CAMERA),
        "lidar_calibration": (KEY_SEGMENT, KEY_LASER),
        "camera_image": (KEY_SEGMENT, KEY_TIMESTAMP, KEY_CAMERA),
        "lidar": (KEY_SEGMENT, KEY_TIMESTAMP, KEY_LASER),
        "lidar_camera_projection": (KEY_SEGMENT, KEY_TIMESTAMP, KEY_LASER),
        "lidar_pose": (KEY_SEGMENT, KEY_TIMESTAMP, KEY_LASER),
        "lidar_box": (KEY_SEGMENT, KEY_TIMESTAMP, KEY_LASER_OBJECT),
        "lidar_camera_synced_box": (KEY_SEGMENT, KEY_TIMESTAMP, KEY_LASER_OBJECT),
        "projected_lidar_box": (KEY_SEGMENT, KEY_TIMESTAMP, KEY_CAMERA, KEY_LASER_OBJECT),
        "camera_box": (KEY_SEGMENT, KEY_TIMESTAMP, KEY_CAMERA, KEY_CAMERA_OBJECT),
        "camera_hkp": (KEY_SEGMENT, KEY_TIMESTAMP, KEY_CAMERA, KEY_CAMERA_OBJECT),
        "stats": (KEY_SEGMENT, KEY_TIMESTAMP),
    }
)
"""Key columns each component must have."""

# Columns that a component may lack (optional fields of the official dataclasses, or fields older files lack).
_OPTIONAL = frozenset(
    [COLUMNS["lidar_calibration"]["values"]]
    + list(COLUMNS["camera_image"].values())[2:]
    + [COLUMNS["lidar"]["return2.values"], COLUMNS["lidar"]["return2.shape"]]
    + [COLUMNS["lidar_camera_projection"][k] for k in ("return2.values", "return2.shape")]
    + [COLUMNS["lidar_box"][k] for k in COLUMNS["lidar_box"] if not k.startswith(("box.", "type"))]
)

_LARGE = ("camera_image", "lidar", "lidar_pose", "lidar_camera_projection")


# ----------------------------------------------------------------------------------------------------
# Reading


def _open(path: Path) -> pq.ParquetFile:
    if not path.is_file():
        raise InputError(path, "missing v2 component file")
    try:
        return pq.ParquetFile(path)
    except (pa.ArrowInvalid, OSError) as e:
        raise InputError(path, f"not a readable Parquet file ({e})") from None


def _check_columns(path: Path, names: list[str], component: str, wanted: list[str] | None) -> list[str]:
    """The columns to read: keys + wanted (default: all of COLUMNS[component]); InputError if a required one
    is missing."""
    present = set(names)
    keys = list(_KEYS.get(component, (KEY_SEGMENT,)))
    missing = [k for k in keys if k not in present]
    values = list(COLUMNS.get(component, {}).values()) if wanted is None else list(wanted)
    missing += [c for c in values if c not in present and c not in _OPTIONAL]
    if missing:
        raise InputError(path, f"v2 component {component!r} lacks the column(s) {missing}")
    return [c for c in keys + values if c in present]


def read_component(
    split_dir: str | os.PathLike, component: str, segment: str, columns: list[str] | None = None
) -> pa.Table:
    """Read one component of one segment whole (keys + ``columns``, default all the columns used here).

    Raises
    ------
    InputError
        Missing file, unreadable Parquet, or missing key / required column.
    """
    path = component_path(split_dir, component, segment)
    pf = _open(path)
    cols = _check_columns(path, pf.schema_arrow.names, component, columns)
    return pf.read(columns=cols)


def _sensor_numbers(array, kind: str) -> np.ndarray:
    """A key column of sensor names -> (N,) int64 numbers; accepts int8 numbers or enum-name strings."""
    arr = array.combine_chunks() if isinstance(array, pa.ChunkedArray) else array
    if pa.types.is_string(arr.type) or pa.types.is_large_string(arr.type) or pa.types.is_dictionary(arr.type):
        conv = camera_number if kind == "camera" else laser_number
        return np.array([conv(v) for v in arr.to_pylist()], dtype=np.int64)
    return arr.to_numpy(zero_copy_only=False).astype(np.int64)


def _rows_of_list(array) -> list[np.ndarray | None]:
    """A (fixed-size or variable) list column -> one numpy array per row (None for a null), without
    materialising Python floats (a TOP range image is 678k values)."""
    chunks = array.chunks if isinstance(array, pa.ChunkedArray) else [array]
    out: list[np.ndarray | None] = []
    for ch in chunks:
        valid = ~np.asarray(ch.is_null().to_numpy(zero_copy_only=False), dtype=bool)
        if pa.types.is_fixed_size_list(ch.type):
            size = ch.type.list_size
            vals = ch.values.to_numpy(zero_copy_only=False)
            for i in range(len(ch)):
                j = ch.offset + i
                out.append(vals[j * size : (j + 1) * size] if valid[i] else None)
        else:
            vals = ch.values.to_numpy(zero_copy_only=False)
            offs = ch.offsets.to_numpy()
            for i in range(len(ch)):
                out.append(vals[offs[i] : offs[i + 1]] if valid[i] else None)
    return out


def _scalars(array, dtype=np.float64) -> np.ndarray:
    """A scalar column -> (N,) numpy of ``dtype``; nulls become NaN (float) or 0 (int)."""
    arr = array.combine_chunks() if isinstance(array, pa.ChunkedArray) else array
    if arr.null_count:
        if np.issubdtype(dtype, np.floating):
            arr = pc.fill_null(arr.cast(pa.float64()), float("nan"))
        else:
            arr = pc.fill_null(arr, 0)
    return arr.to_numpy(zero_copy_only=False).astype(dtype)


def _transforms(array, path: Path, what: str) -> list[np.ndarray]:
    out = []
    for i, v in enumerate(_rows_of_list(array)):
        if v is None or v.size != 16:
            raise InputError(path, f"{what}: not a 16-value transform", line=i + 1, unit="row")
        out.append(np.asarray(v, dtype=np.float64).reshape(4, 4))
    return out


def read_vehicle_poses(split_dir: str | os.PathLike, segment: str) -> tuple[np.ndarray, np.ndarray]:
    """The vehicle poses of a segment, sorted by timestamp.

    Returns
    -------
    timestamps : (F,) int64, microseconds.
    poses : (F, 4, 4) float64, vehicle -> world.
    """
    path = component_path(split_dir, "vehicle_pose", segment)
    t = read_component(split_dir, "vehicle_pose", segment)
    ts = _scalars(t[KEY_TIMESTAMP], np.int64)
    poses = np.stack(_transforms(t[COLUMNS["vehicle_pose"]["world_from_vehicle"]], path, "vehicle_pose"))
    order = np.argsort(ts, kind="stable")
    return ts[order], poses[order]


# ----------------------------------------------------------------------------------------------------
# Frames


def _group(ts: np.ndarray) -> dict[int, np.ndarray]:
    order = np.argsort(ts, kind="stable")
    uniq, starts = np.unique(ts[order], return_index=True)
    bounds = list(starts) + [len(ts)]
    return {int(u): order[bounds[i] : bounds[i + 1]] for i, u in enumerate(uniq)}


class _Stream:
    """Row batches of one large component, buffered per frame timestamp (see the module docstring)."""

    def __init__(self, path: Path, component: str, columns: list[str], batch_rows: int):
        self.path = path
        self.component = component
        pf = _open(path)
        self.columns = _check_columns(path, pf.schema_arrow.names, component, columns)
        key_ts = pf.read(columns=[KEY_TIMESTAMP]).column(0)
        self.expected = defaultdict(int)
        for t in _scalars(key_ts, np.int64):
            self.expected[int(t)] += 1
        self._batches = pf.iter_batches(batch_size=batch_rows, columns=self.columns)
        self._buffer: dict[int, list[dict]] = defaultdict(list)
        self._row = 0

    def _pull(self) -> bool:
        batch = next(self._batches, None)
        if batch is None:
            return False
        names = batch.schema.names
        cols = {}
        for name in names:
            col = batch.column(names.index(name))
            if pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type) or pa.types.is_large_list(col.type):
                cols[name] = _rows_of_list(col)
            elif name in (KEY_CAMERA, KEY_LASER):
                cols[name] = _sensor_numbers(col, "camera" if name == KEY_CAMERA else "laser")
            else:
                cols[name] = col.to_pylist()
        for i in range(batch.num_rows):
            self._row += 1
            row = {name: cols[name][i] for name in names}
            row["_row"] = self._row
            self._buffer[int(row[KEY_TIMESTAMP])].append(row)
        return True

    def take(self, ts: int) -> list[dict]:
        need = self.expected.get(ts, 0)
        while len(self._buffer.get(ts, ())) < need:
            if not self._pull():
                break
        return self._buffer.pop(ts, [])


class V2Segment:
    """One segment of a v2 split folder: its calibrations, labels and poses (read whole; small), and its
    frames (streamed).

    Parameters
    ----------
    split_dir
        A folder holding component folders (``vehicle_pose/``, ``lidar/``, ...).
    segment
        Segment name (``key.segment_context_name`` and file stem).
    """

    def __init__(self, split_dir: str | os.PathLike, segment: str):
        self.split_dir = Path(split_dir)
        self.segment = segment
        self.timestamps, self.poses = read_vehicle_poses(self.split_dir, segment)
        self.camera_calibrations = self._camera_calibrations()
        self.laser_calibrations = self._laser_calibrations()

    def path(self, component: str) -> Path:
        return component_path(self.split_dir, component, self.segment)

    def has(self, component: str) -> bool:
        return self.path(component).is_file()

    def _camera_calibrations(self) -> dict[int, CameraCalibration]:
        if not self.has("camera_calibration"):
            return {}
        t = read_component(self.split_dir, "camera_calibration", self.segment)
        C = COLUMNS["camera_calibration"]
        names = _sensor_numbers(t[KEY_CAMERA], "camera")
        intr = np.stack([_scalars(t[C[k]]) for k in _INTRINSIC], axis=1)
        ext = _transforms(t[C["extrinsic"]], self.path("camera_calibration"), "camera extrinsic")
        w, h = _scalars(t[C["width"]], np.int64), _scalars(t[C["height"]], np.int64)
        rs = _scalars(t[C["rolling_shutter_direction"]], np.int64)
        return {
            int(n): CameraCalibration(int(n), intr[i], ext[i], int(w[i]), int(h[i]), int(rs[i]))
            for i, n in enumerate(names)
        }

    def _laser_calibrations(self) -> dict[int, LaserCalibration]:
        if not self.has("lidar_calibration"):
            return {}
        t = read_component(self.split_dir, "lidar_calibration", self.segment)
        C = COLUMNS["lidar_calibration"]
        names = _sensor_numbers(t[KEY_LASER], "laser")
        ext = _transforms(t[C["extrinsic"]], self.path("lidar_calibration"), "LiDAR extrinsic")
        lo, hi = _scalars(t[C["min"]]), _scalars(t[C["max"]])
        values = _rows_of_list(t[C["values"]]) if C["values"] in t.column_names else [None] * len(names)
        return {
            int(n): LaserCalibration(
                int(n),
                ext[i],
                None if values[i] is None or len(values[i]) == 0 else np.asarray(values[i], dtype=np.float64),
                float(lo[i]),
                float(hi[i]),
            )
            for i, n in enumerate(names)
        }

    def _boxes3d(self) -> dict[int, Boxes3D]:
        if not self.has("lidar_box"):
            return {}
        t = read_component(self.split_dir, "lidar_box", self.segment)
        C = COLUMNS["lidar_box"]
        ids = t[KEY_LASER_OBJECT].to_pylist()
        boxes = np.stack([_scalars(t[C[f"box.{k}"]]) for k in _BOX3D], axis=1)

        def opt(name: str, dtype) -> np.ndarray:  # optional columns: NaN / 0 where absent or null
            if C[name] not in t.column_names:
                return np.full(len(ids), np.nan if np.issubdtype(dtype, np.floating) else 0, dtype)
            return _scalars(t[C[name]], dtype)

        types = _scalars(t[C["type"]], np.int64).astype(np.int8)
        n_pts, n_top = opt("num_lidar_points_in_box", np.int64), opt("num_top_lidar_points_in_box", np.int64)
        det, trk = opt("detection", np.int8), opt("tracking", np.int8)
        speed = np.stack([opt(f"speed.{a}", np.float64) for a in "xyz"], axis=1)
        accel = np.stack([opt(f"acceleration.{a}", np.float64) for a in "xyz"], axis=1)
        synced: dict[tuple[int, str], tuple[np.ndarray, int]] = {}
        if self.has("lidar_camera_synced_box"):
            s = read_component(self.split_dir, "lidar_camera_synced_box", self.segment)
            S = COLUMNS["lidar_camera_synced_box"]
            sb = np.stack([_scalars(s[S[f"box.{k}"]]) for k in _BOX3D], axis=1)
            cams = _sensor_numbers(s[S["most_visible_camera_name"]], "camera")
            for i, (ts, oid) in enumerate(
                zip(_scalars(s[KEY_TIMESTAMP], np.int64), s[KEY_LASER_OBJECT].to_pylist(), strict=True)
            ):
                synced[(int(ts), oid)] = (sb[i], int(cams[i]))
        out = {}
        tss = _scalars(t[KEY_TIMESTAMP], np.int64)
        for ts, idx in _group(tss).items():
            sbox = np.full((len(idx), 7), np.nan)
            mvc = np.zeros(len(idx), np.int8)
            for j, i in enumerate(idx):
                hit = synced.get((ts, ids[i]))
                if hit is not None:
                    sbox[j], mvc[j] = hit
            out[ts] = Boxes3D(
                ids=tuple(ids[i] for i in idx),
                boxes=boxes[idx],
                synced_boxes=sbox,
                types=types[idx],
                detection_difficulty=det[idx],
                tracking_difficulty=trk[idx],
                num_lidar_points=n_pts[idx],
                num_top_lidar_points=n_top[idx],
                most_visible_camera=mvc,
                speed=speed[idx],
                accel=accel[idx],
            )
        return out

    def _boxes2d(self, component: str, id_key: str) -> dict[int, dict[int, Boxes2D]]:
        if not self.has(component):
            return {}
        t = read_component(self.split_dir, component, self.segment)
        C = COLUMNS[component]
        cx, cy, sx, sy = (_scalars(t[C[f"box.{k}"]]) for k in ("center.x", "center.y", "size.x", "size.y"))
        xyxy = np.stack([cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2], axis=1)
        types = _scalars(t[C["type"]], np.int64).astype(np.int8)
        cams = _sensor_numbers(t[KEY_CAMERA], "camera")
        ids = t[id_key].to_pylist()
        out: dict[int, dict[int, Boxes2D]] = defaultdict(dict)
        for ts, idx in _group(_scalars(t[KEY_TIMESTAMP], np.int64)).items():
            for cam in np.unique(cams[idx]):
                sel = idx[cams[idx] == cam]
                out[ts][int(cam)] = Boxes2D(tuple(ids[i] for i in sel), xyxy[sel], types[sel])
        return out

    def _stats(self) -> dict[int, dict[str, str]]:
        if not self.has("stats"):
            return {}
        t = read_component(self.split_dir, "stats", self.segment)
        rows = {}
        for i, ts in enumerate(_scalars(t[KEY_TIMESTAMP], np.int64)):
            rows[int(ts)] = {k: t[c][i].as_py() for k, c in COLUMNS["stats"].items() if t[c][i].as_py() is not None}
        return rows

    def frames(
        self, decode_lidar: bool = True, batch_rows: int = 5, camera_projections: bool = True
    ) -> Iterator[WaymoFrame]:
        """Iterate over the frames, in timestamp order (those of ``vehicle_pose``).

        Parameters
        ----------
        decode_lidar
            Read the LiDAR components (the bulk of a segment); False leaves ``lasers`` empty.
        camera_projections
            Also read ``lidar_camera_projection``.
        batch_rows
            Rows per Parquet batch of the large components (5 = one frame of LiDAR).
        """
        for _k, _ts, build in self.frame_builders(decode_lidar, batch_rows, camera_projections):
            yield build()

    def frame_builders(
        self,
        decode_lidar: bool = True,
        batch_rows: int = 5,
        camera_projections: bool = True,
        indices: Container[int] | None = None,
        returns: tuple[int, ...] = (0, 1),
    ) -> Iterator[tuple[int, int, Callable[[], WaymoFrame]]]:
        """Like :meth:`frames`, but yield ``(index, timestamp, build)``: ``build()`` decodes the frame.

        A converter uses this to skip frames cheaply (``indices``: the 0-based frame indices wanted; the rows
        of the others are read and dropped, never decoded) and to catch a bad frame's ``InputError`` from
        ``build()`` without losing the rest of the segment. ``build`` must be called before the next item
        is drawn (it holds the frame's rows only until then). ``returns``: the LiDAR returns read (0 first,
        1 second); the other's columns are not even read from the files (the others stay None).

        Raises
        ------
        InputError
            While iterating: an unreadable component file or missing columns (the whole segment is bad).
            From ``build()``: range images inconsistent with their calibration (that frame is bad).
        """
        boxes = self._boxes3d()
        projected = self._boxes2d("projected_lidar_box", KEY_LASER_OBJECT)
        cam_boxes = self._boxes2d("camera_box", KEY_CAMERA_OBJECT)
        stats = self._stats()
        streams: dict[str, _Stream] = {}
        wanted = ("camera_image",) + (
            (("lidar", "lidar_pose") + (("lidar_camera_projection",) if camera_projections else ()))
            if decode_lidar
            else ()
        )
        for comp in wanted:
            if self.has(comp):
                columns = [
                    c
                    for k, c in COLUMNS[comp].items()
                    if comp not in ("lidar", "lidar_camera_projection") or int(k[len("return")]) - 1 in returns
                ]
                streams[comp] = _Stream(self.path(comp), comp, columns, batch_rows)
        for k, (ts, pose) in enumerate(zip(self.timestamps, self.poses, strict=True)):
            ts = int(ts)
            rows = {comp: s.take(ts) for comp, s in streams.items()}
            if indices is not None and k not in indices:
                continue

            def build(k=k, ts=ts, pose=pose, rows=rows) -> WaymoFrame:
                source = Source(str(self.split_dir / "*" / f"{self.segment}.parquet"), k + 1)
                scans = _scans(rows, streams) if decode_lidar else {}
                check_scans(scans, self.laser_calibrations, Source(str(self.path("lidar")), k + 1))
                return WaymoFrame(
                    source=source,
                    segment=self.segment,
                    timestamp_micros=ts,
                    pose=pose,
                    camera_calibrations=MappingProxyType(self.camera_calibrations),
                    laser_calibrations=MappingProxyType(self.laser_calibrations),
                    images=MappingProxyType(_images(rows.get("camera_image", []))),
                    lasers=MappingProxyType(scans),
                    laser_labels=boxes.get(ts, Boxes3D()),
                    projected_lidar_labels=MappingProxyType(projected.get(ts, {})),
                    camera_labels=MappingProxyType(cam_boxes.get(ts, {})),
                    stats=MappingProxyType(stats.get(ts, {})),
                )

            yield k, ts, build


def _images(rows: list[dict]) -> dict[int, CameraImage]:
    C = COLUMNS["camera_image"]
    out = {}
    for r in rows:
        pose = r.get(C["pose"])
        vel = [r.get(C[k]) for k in ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")]
        out[int(r[KEY_CAMERA])] = CameraImage(
            name=int(r[KEY_CAMERA]),
            jpeg=r[C["image"]],
            pose=np.eye(4) if pose is None else np.asarray(pose, dtype=np.float64).reshape(4, 4),
            velocity=np.array([np.nan if v is None else v for v in vel], dtype=np.float64),
            pose_timestamp=float(r.get(C["pose_timestamp"]) or 0.0),
            shutter=float(r.get(C["shutter"]) or 0.0),
            camera_trigger_time=float(r.get(C["camera_trigger_time"]) or 0.0),
            camera_readout_done_time=float(r.get(C["camera_readout_done_time"]) or 0.0),
        )
    return out


def _matrix(row: dict, component: str, ret: int, channels: int, streams) -> np.ndarray | None:
    C = COLUMNS[component]
    values = row.get(C.get(f"return{ret}.values", ""))
    shape = row.get(C.get(f"return{ret}.shape", ""))
    if values is None or shape is None:
        return None
    src = Source(str(streams[component].path), row["_row"])
    what = f"{component} return {ret} (laser {row[KEY_LASER]})"
    dtype = np.int32 if component == "lidar_camera_projection" else np.float32
    # v2 stores camera projections as float32 of integral values: back to int32 like v1.
    return shape_values(np.asarray(values).astype(dtype), tuple(int(d) for d in shape), channels, src, what)


def _scans(rows: dict[str, list[dict]], streams) -> dict[int, LaserScan]:
    by_laser: dict[int, dict[str, dict]] = defaultdict(dict)
    for comp in ("lidar", "lidar_pose", "lidar_camera_projection"):
        for r in rows.get(comp, []):
            by_laser[int(r[KEY_LASER])][comp] = r
    out = {}
    for name, comps in sorted(by_laser.items()):
        if "lidar" not in comps:
            continue
        returns = []
        for ret in (1, 2):
            ri = _matrix(comps["lidar"], "lidar", ret, 4, streams)
            cp = None
            if "lidar_camera_projection" in comps:
                cp = _matrix(comps["lidar_camera_projection"], "lidar_camera_projection", ret, 6, streams)
            if ri is not None and cp is not None and cp.shape[:2] != ri.shape[:2]:
                src = Source(str(streams["lidar_camera_projection"].path), comps["lidar_camera_projection"]["_row"])
                raise src.error(f"laser {name}: camera projection shape {list(cp.shape)} != range image's")
            returns.append(None if ri is None else RangeImageReturn(ri, cp))
        pose = _matrix(comps["lidar_pose"], "lidar_pose", 1, 6, streams) if "lidar_pose" in comps else None
        out[name] = LaserScan(name, (returns[0], returns[1]), pose)
    return out


def read_v2_frames(
    root: str | os.PathLike, segments: list[str] | None = None, decode_lidar: bool = True
) -> Iterator[WaymoFrame]:
    """Iterate over the frames of the v2 segments under ``root`` (a split folder, or a folder of splits).

    ``segments`` restricts to those names (default: every segment that has a ``vehicle_pose`` file).
    """
    for split in split_dirs(root):
        for seg in segments if segments is not None else list_segments(split):
            if component_path(split, "vehicle_pose", seg).is_file():
                yield from V2Segment(split, seg).frames(decode_lidar=decode_lidar)
