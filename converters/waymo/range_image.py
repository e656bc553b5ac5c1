"""Waymo range images -> points, in pure numpy (the conventions of the official ``range_image_utils``).

Layout of a range image (H rows = beams, W columns = azimuth bins, C channels):

- channels: 0 range (m; a pixel without a return has range <= 0 and is dropped), 1 intensity, 2 elongation,
  3 is-in-no-label-zone.
- row r has inclination ``incl[r]``, where ``incl`` is the calibration's ``beam_inclinations`` REVERSED (they
  are stored ascending, row 0 is the highest beam), or, without an explicit list, the uniform cell centres
  ``min + (i + 0.5) (max - min) / H``, i = 0..H-1, also reversed.
- column c has, in the LiDAR frame, azimuth ``az[c] = pi - (2c + 1) pi / W - atan2(E[1, 0], E[0, 0])``, E the
  LiDAR -> vehicle extrinsic: column 0 starts at the vehicle's -x direction (azimuth +pi in the vehicle frame)
  and the columns go clockwise seen from above (decreasing azimuth). The yaw correction makes the columns
  uniform in the VEHICLE frame's azimuth even for the side LiDARs, which are yawed by +-90 degrees.
- the point in the LiDAR frame is ``r (cos az cos incl, sin az cos incl, sin incl)``, then mapped by E.
- TOP LiDAR only: ``range_image_pose`` gives per pixel (roll, pitch, yaw, x, y, z) of vehicle -> world at the
  instant the pixel was measured, rotation ``Rz(yaw) Ry(pitch) Rx(roll)``. A point is mapped by that pose to
  the world, then by the inverse frame pose to the vehicle frame AT THE FRAME'S TIMESTAMP (this removes the
  ego-motion smear of the 0.1 s spin). The second return shares the first return's pixel poses.

Storage: v1 ``RangeImage.range_image_compressed`` (and ``range_image_pose_compressed``,
``camera_projection_compressed``) is a zlib-compressed serialised ``MatrixFloat`` (``MatrixInt32``), whose
``shape.dims`` are [H, W, C] and ``data`` the row-major values; v2 stores the same values as a flat ``values``
list and a ``shape`` column.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from google.protobuf.message import DecodeError

from occdata.errors import InputError
from occdata.formats import waymo_protos
from occdata.geometry.fixed_order import arcsin, arctan2, cos, matmul, sin

from .model import LaserCalibration, LaserScan, RangeImageReturn, Source

__all__ = [
    "PointCloud",
    "beam_inclinations",
    "check_scans",
    "column_azimuths",
    "decode_matrix",
    "encode_matrix",
    "frame_point_cloud",
    "pixel_pose_transforms",
    "point_camera_projection",
    "range_image_to_points",
    "rotation_from_rpy",
    "rpy_from_rotation",
    "shape_values",
]

_NO_SOURCE = Source("<range image>")

try:  # ISA-L's inflate, if installed (``pip install isal``): the same bytes, faster (benchmarks/README.md)
    from isal import isal_zlib as _zlib  # zlib's errors map to isal_zlib.error
except ImportError:  # pragma: no cover - depends on the environment
    _zlib = zlib


def _fail(source: Source | None, message: str) -> InputError:
    return (source or _NO_SOURCE).error(message)


def decode_matrix(
    blob: bytes,
    kind: str = "float",
    compressed: bool = True,
    channels: int | None = None,
    source: Source | None = None,
    what: str = "range image",
) -> np.ndarray:
    """Decode a (zlib-compressed) serialised ``MatrixFloat`` / ``MatrixInt32`` into its shaped array.

    Parameters
    ----------
    blob
        The bytes of e.g. ``RangeImage.range_image_compressed``.
    kind
        'float' (MatrixFloat -> float32) or 'int32' (MatrixInt32 -> int32).
    compressed
        Whether ``blob`` is zlib-compressed (v1 ``*_compressed`` fields are).
    channels
        If given, the required size of the last dimension (4 for range images, 6 for poses and projections).
    source, what
        For error messages.

    Returns
    -------
    ndarray, shape ``shape.dims`` (usually (H, W, C)), float32 or int32, C-contiguous; READ-ONLY when it is a
    view of the decompressed bytes (the usual case, see :func:`_parse_matrix`): copy it to modify it.
    """
    try:
        raw = _zlib.decompress(blob) if compressed else blob
    except (zlib.error, _zlib.error) as e:
        raise _fail(source, f"{what}: not zlib data ({e})") from None
    # packed floats are fixed 4-byte values (a view is possible); packed int32 are varints (protobuf parses)
    fast = _parse_matrix(raw) if kind == "float" else None
    if fast is not None:
        return shape_values(fast[0], fast[1], channels, source, what)
    cls = waymo_protos.MatrixFloat if kind == "float" else waymo_protos.MatrixInt32
    msg = cls()
    try:
        msg.ParseFromString(raw)
    except DecodeError as e:
        raise _fail(source, f"{what}: not a serialised {cls.DESCRIPTOR.name} ({e})") from None
    dims = tuple(int(d) for d in msg.shape.dims)
    data = np.asarray(msg.data, dtype=np.float32 if kind == "float" else np.int32)
    return shape_values(data, dims, channels, source, what)


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    """(value, next position) of the base-128 varint at ``pos``; (-1, pos) if it runs past the end."""
    value, shift = 0, 0
    while pos < len(buf) and shift < 64:
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, pos
        shift += 7
    return -1, pos


def _parse_matrix(raw: bytes) -> tuple[np.ndarray, tuple[int, ...]] | None:
    """Zero-copy parse of the usual serialisation of a ``MatrixFloat``, or None.

    The usual form is exactly one packed ``data`` field (1) and one ``shape`` field (2) holding only ``dims``
    (1, packed or not), in either order. Then the values are a view of ``raw`` (``np.frombuffer``): protobuf's
    own parse followed by ``np.asarray`` of the repeated field copies them twice (benchmarks/README.md).
    Anything else (a field repeated, an unknown field, a malformed length) returns None, and the caller parses
    with protobuf, which also produces the error message for bad input.
    """
    dtype = np.dtype("<f4")
    pos, n = 0, len(raw)
    data = dims = None
    while pos < n:
        tag, pos = _varint(raw, pos)
        size, pos = _varint(raw, pos) if tag in (0x0A, 0x12) else (-1, pos)
        if size < 0 or pos + size > n:
            return None
        if tag == 0x0A and data is None and size % dtype.itemsize == 0:
            data = np.frombuffer(raw, dtype=dtype, count=size // dtype.itemsize, offset=pos)
        elif tag == 0x12 and dims is None:
            dims = []
            end, p = pos + size, pos
            while p < end:
                t, p = _varint(raw, p)
                if t == 0x08:  # one dim (proto2 default: not packed)
                    d, p = _varint(raw, p)
                    dims.append(d)
                elif t == 0x0A:  # packed dims
                    size_dims, p = _varint(raw, p)
                    stop = p + size_dims
                    if size_dims < 0 or stop > end:
                        return None
                    while p < stop:
                        d, p = _varint(raw, p)
                        dims.append(d)
                    if p != stop:
                        return None
                else:
                    return None
                if p > end or (dims and dims[-1] < 0):
                    return None
            if p != end:
                return None
        else:
            return None
        pos += size
    if data is None or dims is None or any(d >= 2**31 for d in dims):
        return None
    return data, tuple(dims)


def shape_values(
    data: np.ndarray,
    dims: tuple[int, ...],
    channels: int | None = None,
    source: Source | None = None,
    what: str = "range image",
) -> np.ndarray:
    """Reshape flat values to their [H, W, C] shape (v2's ``values`` + ``shape`` layout), checking both.

    Raises
    ------
    InputError
        The shape is not 3 positive sizes, the values do not fill it, or C is not ``channels``.
    """
    if len(dims) != 3 or any(d <= 0 for d in dims):
        raise _fail(source, f"{what}: shape {list(dims)} is not [H, W, C] with positive sizes")
    if data.size != int(np.prod(dims)):
        raise _fail(source, f"{what}: {data.size} values do not fill its shape {list(dims)}")
    if channels is not None and dims[2] != channels:
        raise _fail(source, f"{what}: {dims[2]} channels, expected {channels}")
    return data.reshape(dims)


def encode_matrix(array: np.ndarray, compress: bool = True, level: int = 6) -> bytes:
    """Inverse of :func:`decode_matrix`: a float32 array -> MatrixFloat, an integer array -> MatrixInt32.

    Used by tests and simulations to write range images exactly as v1 stores them.
    """
    a = np.asarray(array)
    msg = waymo_protos.MatrixInt32() if np.issubdtype(a.dtype, np.integer) else waymo_protos.MatrixFloat()
    msg.shape.dims.extend(int(d) for d in a.shape)
    msg.data.extend(a.ravel().tolist())
    raw = msg.SerializeToString()
    return zlib.compress(raw, level) if compress else raw


def beam_inclinations(calibration: LaserCalibration, height: int, source: Source | None = None) -> np.ndarray:
    """Inclination of each range-image row, row 0 the highest beam.

    Parameters
    ----------
    calibration
        The LiDAR's calibration.
    height
        H, the range image's number of rows.

    Returns
    -------
    (H,) float64, radians, descending.

    Raises
    ------
    InputError
        If the calibration lists explicit inclinations whose count is not H.
    """
    if calibration.beam_inclinations is not None and len(calibration.beam_inclinations) > 0:
        incl = np.asarray(calibration.beam_inclinations, dtype=np.float64)
        if len(incl) != height:
            raise _fail(
                source,
                f"LiDAR {calibration.laser_name}: the range image has {height} rows but the calibration "
                f"lists {len(incl)} beam inclinations",
            )
    else:
        lo, hi = float(calibration.beam_inclination_min), float(calibration.beam_inclination_max)
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise _fail(source, f"LiDAR {calibration.laser_name}: beam inclination range [{lo}, {hi}] is empty")
        incl = lo + (np.arange(height, dtype=np.float64) + 0.5) * ((hi - lo) / height)
    return incl[::-1].copy()


def column_azimuths(extrinsic: np.ndarray, width: int) -> np.ndarray:
    """Azimuth of each range-image column in the LiDAR frame.

    Returns
    -------
    (W,) float64, radians: ``pi - (2c + 1) pi / W - atan2(E[1, 0], E[0, 0])``.
    """
    E = np.asarray(extrinsic, dtype=np.float64)
    yaw = float(arctan2(E[1, 0], E[0, 0]))
    c = np.arange(width, dtype=np.float64)
    return np.pi - (2.0 * c + 1.0) * (np.pi / width) - yaw


def rotation_from_rpy(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Rotation matrices ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (intrinsic z-y'-x''; the range-image pose).

    Parameters
    ----------
    roll, pitch, yaw : (...,) float, radians

    Returns
    -------
    (..., 3, 3) float64
    """
    r, p, y = (np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = cos(r), sin(r), cos(p), sin(p), cos(y), sin(y)
    R = np.empty(np.broadcast(r, p, y).shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def rpy_from_rotation(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotation_from_rpy` for |pitch| < 90 deg: (..., 3, 3) -> (..., 3) roll, pitch, yaw."""
    R = np.asarray(R, dtype=np.float64)
    roll = arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    yaw = arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def pixel_pose_transforms(pixel_pose: np.ndarray) -> np.ndarray:
    """Per-pixel (roll, pitch, yaw, x, y, z) -> (..., 4, 4) float64, vehicle (pixel time) -> world."""
    pp = np.asarray(pixel_pose, dtype=np.float64)
    T = np.zeros(pp.shape[:-1] + (4, 4))
    T[..., :3, :3] = rotation_from_rpy(pp[..., 0], pp[..., 1], pp[..., 2])
    T[..., :3, 3] = pp[..., 3:6]
    T[..., 3, 3] = 1.0
    return T


def sensor_to_frame_time(E: np.ndarray, poses: np.ndarray, frame_pose: np.ndarray) -> np.ndarray:
    """(K, 3, 4) LiDAR -> vehicle (frame time) transforms from K pixel poses (K, 6) (roll, pitch, yaw, xyz).

    vehicle(t_pixel) -> world -> vehicle(t_frame) composed with the extrinsic E (3, 4). The world translation
    is subtracted first (Rf^T (R x + t - tf)) so that float64 keeps its precision: poses are kilometres
    from the world origin, the motion within a spin centimetres.
    """
    F = np.asarray(frame_pose, dtype=np.float64)
    Rf_T = F[:3, :3].T
    R_rel = matmul(Rf_T, rotation_from_rpy(poses[:, 0], poses[:, 1], poses[:, 2]))  # (K, 3, 3)
    t_rel = matmul(poses[:, 3:6] - F[:3, 3], Rf_T.T)  # (K, 3)
    A = np.empty((len(poses), 3, 4))
    A[:, :, :3] = matmul(R_rel, E[:, :3])
    A[:, :, 3] = matmul(R_rel, E[:, 3]) + t_rel
    return A


def range_image_to_points(
    range_image: np.ndarray,
    calibration: LaserCalibration,
    pixel_pose: np.ndarray | None = None,
    frame_pose: np.ndarray | None = None,
    source: Source | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Convert one return of one LiDAR to points in the vehicle frame.

    Parameters
    ----------
    range_image : (H, W, C) float, C >= 1
        Channel 0 is the range, metres.
    calibration
        The LiDAR's calibration (extrinsic, beam inclinations).
    pixel_pose : (H, W, 6) float or None
        Per-pixel vehicle -> world poses (TOP LiDAR). When given, ``frame_pose`` is required and points are
        expressed in the vehicle frame at the frame's timestamp.
    frame_pose : (4, 4) float or None
        Vehicle -> world at the frame's timestamp.

    Returns
    -------
    points : (N, 3) float64
        Vehicle frame, metres; only pixels with range > 0, in row-major pixel order.
    origins : (N, 3) float64
        Position of the LiDAR when it measured each point, in the same vehicle frame (the extrinsic's
        translation, moved by the pixel pose when there is one).
    rows, cols : (N,) int64
        The pixel of each point.
    """
    ri = np.asarray(range_image)
    if ri.ndim == 2:
        ri = ri[..., None]
    if ri.ndim != 3:
        raise _fail(source, f"LiDAR {calibration.laser_name}: range image of shape {ri.shape} is not (H, W, C)")
    H, W = ri.shape[:2]
    incl = beam_inclinations(calibration, H, source)
    az = column_azimuths(calibration.extrinsic, W)
    rng = ri[..., 0]
    rows, cols = np.nonzero(rng > 0)
    r = rng[rows, cols].astype(np.float64)
    E = np.asarray(calibration.extrinsic, dtype=np.float64)[:3, :4]
    # A = [M | o]: LiDAR -> vehicle (at the frame's timestamp) of each column, or of each point when the
    # pixel poses vary within columns.
    per_point = False
    if pixel_pose is None:
        A = np.broadcast_to(E, (W, 3, 4))
    else:
        pp = np.asarray(pixel_pose)
        if pp.shape[:2] != (H, W) or pp.ndim != 3 or pp.shape[2] != 6:
            raise _fail(
                source,
                f"LiDAR {calibration.laser_name}: pixel pose of shape {list(pp.shape)} does not match the "
                f"range image's [{H}, {W}, 6]",
            )
        if frame_pose is None:
            raise ValueError("frame_pose is required with pixel_pose")
        if np.array_equal(pp, np.broadcast_to(pp[:1], pp.shape)):
            # The usual case: all beams of a column are measured at one instant, hence share one pose.
            A = sensor_to_frame_time(E, pp[0].astype(np.float64), frame_pose)
        else:
            A = sensor_to_frame_time(E, pp[rows, cols].astype(np.float64), frame_pose)
            per_point = True
    # With d = (cos az cos incl, sin az cos incl, sin incl) the beam direction,
    # p = r (cos incl (M[:, 0] cos az + M[:, 1] sin az) + sin incl M[:, 2]) + o: the bracketed terms depend on
    # the column only, so they are tabulated per column and gathered; per point a few products remain
    # (faster than a (3, 3) product per point).
    cos_az, sin_az = cos(az), sin(az)
    if per_point:
        a = A[:, :, 0] * cos_az[cols, None] + A[:, :, 1] * sin_az[cols, None]
        b, o = A[:, :, 2], A[:, :, 3]
    else:
        a = (A[:, :, 0] * cos_az[:, None] + A[:, :, 1] * sin_az[:, None])[cols]
        b, o = A[:, :, 2][cols], A[:, :, 3][cols]
    ci = (cos(incl)[rows] * r)[:, None]
    si = (sin(incl)[rows] * r)[:, None]
    points = ci * a + si * b + o
    origins = np.ascontiguousarray(o)
    return points, origins, rows.astype(np.int64), cols.astype(np.int64)


def point_camera_projection(camera_projection: np.ndarray, camera: int) -> np.ndarray:
    """The pixel each point of a camera-projection range image falls in, in one camera.

    Parameters
    ----------
    camera_projection : (..., 6) int or float
        As stored (see :class:`RangeImageReturn`), for the pixels of interest.
    camera
        ``CameraName`` number.

    Returns
    -------
    (..., 2) float64 (x, y): column and row of the RAW (distorted) image pixel; NaN where the point does not
    project into ``camera``. The first projection wins when both name the camera.

    Notes
    -----
    Waymo's projection coordinates put 0 at the left edge of the first pixel and are stored as integers (v1
    ``MatrixInt32``; v2 keeps the same integral values as float32), i.e. ``floor`` of the continuous
    coordinate: that integer is exactly the index of the pixel the point falls in, which in the project's
    convention (pixel centres on integers) is also the pixel's centre. So no half-pixel shift is applied here;
    as a continuous estimate it is off by at most 0.5 px per axis.
    """
    cp = np.asarray(camera_projection)
    out = np.full(cp.shape[:-1] + (2,), np.nan)
    second = cp[..., 3] == camera
    out[second] = cp[second][..., 4:6]
    first = cp[..., 0] == camera
    out[first] = cp[first][..., 1:3]
    return out


def check_scans(
    scans: Mapping[int, LaserScan], calibrations: Mapping[int, LaserCalibration], source: Source | None = None
) -> None:
    """Check decoded scans against their calibrations, cheaply, before any conversion.

    Raises
    ------
    InputError
        A scan without calibration; returns of different sizes; explicit beam inclinations whose count is not
        the range image's height; a pixel pose or camera projection whose size is not the range image's.
    """
    for name, scan in scans.items():
        calib = calibrations.get(name)
        label = f"LiDAR {scan.name}"
        if calib is None:
            raise _fail(source, f"{label} has range images but no calibration")
        label = f"LiDAR {calib.laser_name}"
        shapes = {ret.range_image.shape[:2] for ret in scan.returns if ret is not None}
        if len(shapes) > 1:
            raise _fail(source, f"{label}: its two returns have different sizes {sorted(shapes)}")
        for H, W in shapes:
            beam_inclinations(calib, H, source)
            if scan.pixel_pose is not None and scan.pixel_pose.shape != (H, W, 6):
                raise _fail(
                    source,
                    f"{label}: pixel pose of shape {list(scan.pixel_pose.shape)}, expected [{H}, {W}, 6]",
                )
            for k, ret in enumerate(scan.returns):
                cp = None if ret is None else ret.camera_projection
                if cp is not None and cp.shape != (H, W, 6):
                    raise _fail(
                        source,
                        f"{label} return {k + 1}: camera projection of shape {list(cp.shape)}, expected [{H}, {W}, 6]",
                    )


@dataclass(frozen=True)
class PointCloud:
    """The points of one frame, all LiDARs and returns, in the vehicle frame at the frame's timestamp.

    Attributes
    ----------
    xyz : (N, 3) float32
        Metres.
    origin : (N, 3) float32
        Where the LiDAR was when it measured the point (per point: the TOP LiDAR moves during its spin).
    intensity, elongation : (N,) float32
        Channels 1 and 2.
    in_no_label_zone : (N,) bool
        Channel 3 > 0.
    laser : (N,) uint8
        ``LaserName`` number.
    return_index : (N,) uint8
        0 first return, 1 second.
    row, col : (N,) int16
        Range-image pixel.
    camera_projection : (N, 6) int32 or None
        The dataset's own camera projection of each point, when every return carried one.
    """

    xyz: np.ndarray
    origin: np.ndarray
    intensity: np.ndarray
    elongation: np.ndarray
    in_no_label_zone: np.ndarray
    laser: np.ndarray
    return_index: np.ndarray
    row: np.ndarray
    col: np.ndarray
    camera_projection: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.xyz)


def frame_point_cloud(
    lasers: Mapping[int, LaserScan] | Iterable[LaserScan],
    calibrations: Mapping[int, LaserCalibration],
    frame_pose: np.ndarray,
    returns: tuple[int, ...] = (0, 1),
    source: Source | None = None,
) -> PointCloud:
    """Convert every LiDAR of a frame to one :class:`PointCloud`, lasers in name order, then returns.

    Parameters
    ----------
    lasers
        Decoded scans (see :mod:`.v1` / :mod:`.v2_parquet`).
    calibrations
        ``LaserName`` number -> calibration.
    frame_pose : (4, 4)
        Vehicle -> world at the frame's timestamp (needed for the TOP LiDAR's pixel poses).
    returns
        Which returns to convert (0 first, 1 second).

    Raises
    ------
    InputError
        A scan without calibration, or whose shape disagrees with its calibration or pixel pose.
    """
    scans = sorted(lasers.values() if isinstance(lasers, Mapping) else lasers, key=lambda s: s.name)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("xyz", "origin", "ri", "laser", "ret", "row", "col", "cp")}
    have_cp = True
    for scan in scans:
        if scan.name not in calibrations:
            raise _fail(source, f"LiDAR {scan.name} has data but no calibration")
        calib = calibrations[scan.name]
        for k in returns:
            ret: RangeImageReturn | None = scan.returns[k]
            if ret is None:
                continue
            xyz, origin, rows, cols = range_image_to_points(
                ret.range_image,
                calib,
                scan.pixel_pose,
                frame_pose if scan.pixel_pose is not None else None,
                source,
            )
            parts["xyz"].append(xyz)
            parts["origin"].append(origin)
            ri = np.asarray(ret.range_image)
            flat = rows * ri.shape[1] + cols  # row gathers of a flat view beat 2-D fancy indexing
            vals = ri.reshape(ri.shape[0] * ri.shape[1], -1)[flat, :4]
            # Tolerate range images without the optional channels (intensity, elongation, NLZ): zeros.
            parts["ri"].append(np.pad(vals, ((0, 0), (0, 4 - vals.shape[1]))))
            parts["laser"].append(np.full(len(rows), scan.name, np.uint8))
            parts["ret"].append(np.full(len(rows), k, np.uint8))
            parts["row"].append(rows)
            parts["col"].append(cols)
            if ret.camera_projection is None:
                have_cp = False
            else:
                cp = np.asarray(ret.camera_projection)
                if cp.shape[:2] != ret.range_image.shape[:2] or cp.shape[-1] != 6:
                    raise _fail(
                        source,
                        f"LiDAR {calib.laser_name}: camera projection of shape {list(cp.shape)} does not "
                        f"match the range image's {list(ret.range_image.shape[:2])}",
                    )
                parts["cp"].append(cp.reshape(-1, 6)[flat].astype(np.int32, copy=False))

    def cat(key: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        return np.concatenate(parts[key]).astype(dtype, copy=False) if parts[key] else np.zeros(shape, dtype)

    ri = cat("ri", (0, 4), np.float32)
    return PointCloud(
        xyz=cat("xyz", (0, 3), np.float32),
        origin=cat("origin", (0, 3), np.float32),
        intensity=ri[:, 1].copy(),
        elongation=ri[:, 2].copy(),
        in_no_label_zone=ri[:, 3] > 0,
        laser=cat("laser", (0,), np.uint8),
        return_index=cat("ret", (0,), np.uint8),
        row=cat("row", (0,), np.int16),
        col=cat("col", (0,), np.int16),
        camera_projection=cat("cp", (0, 6), np.int32) if have_cp and parts["cp"] else None,
    )
