"""One Waymo frame, normalised: the small set of numpy-backed dataclasses that v1 and v2 readers both produce.

Frames and units follow the Waymo Open Dataset: the vehicle frame is x forward, y left, z up (metres), at the
frame's timestamp; a Waymo camera frame is x forward (optical axis), y left, z up; a LiDAR frame has the same
handedness. Extrinsics map sensor -> vehicle. Poses map vehicle -> world (the global frame of the segment).
Angles are radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from occdata.errors import InputError
from occdata.formats.waymo_protos import CAMERA_NAME_OF, LASER_NAME_OF, CameraName, LaserName

__all__ = [
    "Boxes2D",
    "Boxes3D",
    "CameraCalibration",
    "CameraImage",
    "LaserCalibration",
    "LaserScan",
    "RangeImageReturn",
    "Source",
    "WaymoFrame",
    "camera_number",
    "laser_number",
]


@dataclass(frozen=True)
class Source:
    """Where a frame came from, for error messages: a file and, in a TFRecord, the 1-based record number."""

    path: str
    record: int | None = None

    def error(self, message: str) -> InputError:
        """An :class:`InputError` naming this file and record."""
        return InputError(self.path, message, line=self.record, unit="record")


def camera_number(name: int | str) -> int:
    """Camera number from a number or an enum name ('FRONT' -> 1); v2 files store either."""
    if isinstance(name, str):
        if name not in CameraName:
            raise ValueError(f"unknown camera name {name!r}")
        return CameraName[name]
    return int(name)


def laser_number(name: int | str) -> int:
    """LiDAR number from a number or an enum name ('TOP' -> 1)."""
    if isinstance(name, str):
        if name not in LaserName:
            raise ValueError(f"unknown laser name {name!r}")
        return LaserName[name]
    return int(name)


@dataclass(frozen=True)
class CameraCalibration:
    """Calibration of one camera.

    Attributes
    ----------
    name : int
        ``CameraName`` number (FRONT = 1).
    intrinsic : (9,) float64
        f_u, f_v, c_u, c_v (pixels), k1, k2, p1, p2, k3 (OpenCV's distortion model and meaning).
    extrinsic : (4, 4) float64
        Waymo camera frame (x forward, y left, z up) -> vehicle frame.
    width, height : int
        Image size, pixels.
    rolling_shutter_direction : int
        ``RollingShutterReadOutDirection`` number (0 unknown, 1 top->bottom, 2 left->right, ...).
    """

    name: int
    intrinsic: np.ndarray
    extrinsic: np.ndarray
    width: int
    height: int
    rolling_shutter_direction: int = 0

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 [[f_u, 0, c_u], [0, f_v, c_v], [0, 0, 1]] as given (RAW image)."""
        f_u, f_v, c_u, c_v = self.intrinsic[:4]
        return np.array([[f_u, 0.0, c_u], [0.0, f_v, c_v], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        """(5,) float64 OpenCV distortion vector (k1, k2, p1, p2, k3)."""
        return np.asarray(self.intrinsic[4:9], dtype=np.float64).copy()

    @property
    def camera_name(self) -> str:
        return CAMERA_NAME_OF.get(self.name, str(self.name))


@dataclass(frozen=True)
class CameraImage:
    """One camera image and the ego state when it was taken.

    Attributes
    ----------
    name : int
        ``CameraName`` number.
    jpeg : bytes
        The encoded image, as stored (distorted, rolling shutter).
    pose : (4, 4) float64
        Vehicle -> world at ``pose_timestamp``.
    velocity : (6,) float64
        v_x, v_y, v_z (m/s, world frame), w_x, w_y, w_z (rad/s, vehicle frame: as the official camera model
        reads them, ``camera_model.cc``) of the vehicle.
    pose_timestamp, camera_trigger_time, camera_readout_done_time : float
        Seconds (Unix time).
    shutter : float
        Exposure duration, seconds.
    """

    name: int
    jpeg: bytes
    pose: np.ndarray
    velocity: np.ndarray
    pose_timestamp: float = 0.0
    shutter: float = 0.0
    camera_trigger_time: float = 0.0
    camera_readout_done_time: float = 0.0


@dataclass(frozen=True)
class LaserCalibration:
    """Calibration of one LiDAR.

    Attributes
    ----------
    name : int
        ``LaserName`` number (TOP = 1).
    extrinsic : (4, 4) float64
        LiDAR frame -> vehicle frame.
    beam_inclinations : (H,) float64 or None
        Explicit per-beam inclinations (radians) as stored, i.e. ascending: the LAST entry is the highest
        beam, which is row 0 of the range image. None when the beams are uniform between min and max.
    beam_inclination_min, beam_inclination_max : float
        Radians.
    """

    name: int
    extrinsic: np.ndarray
    beam_inclinations: np.ndarray | None
    beam_inclination_min: float
    beam_inclination_max: float

    @property
    def laser_name(self) -> str:
        return LASER_NAME_OF.get(self.name, str(self.name))


@dataclass(frozen=True)
class RangeImageReturn:
    """One return of one LiDAR, decoded.

    Attributes
    ----------
    range_image : (H, W, 4) float32
        Channels: range (m; <= 0 means no return), intensity, elongation, is-in-no-label-zone (1/0 or -1).
    camera_projection : (H, W, 6) int32 or None
        Channels: camera name, x, y of the first projection, camera name, x, y of the second; x, y in the RAW
        image, with pixel 0 the LEFT EDGE of the first pixel (so pixel centres are at .5 in that convention).
    """

    range_image: np.ndarray
    camera_projection: np.ndarray | None = None


@dataclass(frozen=True)
class LaserScan:
    """The decoded data of one LiDAR in one frame.

    Attributes
    ----------
    name : int
        ``LaserName`` number.
    returns : tuple of (RangeImageReturn or None), length 2
        First and second return.
    pixel_pose : (H, W, 6) float32 or None
        TOP LiDAR only: per pixel (roll, pitch, yaw, x, y, z) of the vehicle -> world transform at the time
        the pixel was measured (rolling shutter of the spinning LiDAR). Shared by both returns.
    """

    name: int
    returns: tuple[RangeImageReturn | None, RangeImageReturn | None]
    pixel_pose: np.ndarray | None = None


def _empty(shape: tuple[int, ...], dtype) -> np.ndarray:
    return np.zeros(shape, dtype=dtype)


@dataclass(frozen=True)
class Boxes3D:
    """The 3D (laser) labels of one frame, M boxes, in the vehicle frame at the frame's timestamp.

    Attributes
    ----------
    ids : tuple of str, length M
        Object ids (stable across the frames of a segment).
    boxes : (M, 7) float64
        center_x, center_y, center_z, length, width, height (m), heading (rad; about z, from +x toward +y).
    synced_boxes : (M, 7) float64
        ``camera_synced_box`` (same layout), NaN where absent.
    types : (M,) int8
        ``Label.Type`` number (1 vehicle, 2 pedestrian, 3 sign, 4 cyclist).
    detection_difficulty, tracking_difficulty : (M,) int8
        ``DifficultyLevel`` number as labelled (0 unset, 1, 2).
    num_lidar_points, num_top_lidar_points : (M,) int64
        LiDAR points in the box (all lasers / TOP only).
    most_visible_camera : (M,) int8
        ``CameraName`` number, 0 if absent.
    speed, accel : (M, 3) float64
        m/s and m/s^2 in the vehicle frame; NaN where absent.
    """

    ids: tuple[str, ...] = ()
    boxes: np.ndarray = field(default_factory=lambda: _empty((0, 7), np.float64))
    synced_boxes: np.ndarray = field(default_factory=lambda: _empty((0, 7), np.float64))
    types: np.ndarray = field(default_factory=lambda: _empty((0,), np.int8))
    detection_difficulty: np.ndarray = field(default_factory=lambda: _empty((0,), np.int8))
    tracking_difficulty: np.ndarray = field(default_factory=lambda: _empty((0,), np.int8))
    num_lidar_points: np.ndarray = field(default_factory=lambda: _empty((0,), np.int64))
    num_top_lidar_points: np.ndarray = field(default_factory=lambda: _empty((0,), np.int64))
    most_visible_camera: np.ndarray = field(default_factory=lambda: _empty((0,), np.int8))
    speed: np.ndarray = field(default_factory=lambda: _empty((0, 3), np.float64))
    accel: np.ndarray = field(default_factory=lambda: _empty((0, 3), np.float64))

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def has_synced(self) -> np.ndarray:
        """(M,) bool, the label carries a camera_synced_box."""
        return np.isfinite(self.synced_boxes[:, 0])


@dataclass(frozen=True)
class Boxes2D:
    """2D labels of one camera, M boxes, in the RAW (distorted) image as the dataset gives them.

    Attributes
    ----------
    ids : tuple of str
        Object ids; for projected LiDAR labels the laser object id (the ``_FRONT``-style suffix removed).
    boxes : (M, 4) float64
        x1, y1, x2, y2 = centre -+ size / 2, in the dataset's pixel coordinates (Waymo's ``length`` is the
        extent along x, ``width`` along y).
    types : (M,) int8
        ``Label.Type`` number.
    """

    ids: tuple[str, ...] = ()
    boxes: np.ndarray = field(default_factory=lambda: _empty((0, 4), np.float64))
    types: np.ndarray = field(default_factory=lambda: _empty((0,), np.int8))

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class WaymoFrame:
    """One frame of one segment, from either dataset version.

    Attributes
    ----------
    source : Source
        File and record, for error messages.
    segment : str
        ``context.name`` (v1) / ``key.segment_context_name`` (v2).
    timestamp_micros : int
    pose : (4, 4) float64
        Vehicle -> world at the frame's timestamp.
    camera_calibrations, laser_calibrations, images, lasers : mapping of sensor number -> dataclass
    laser_labels : Boxes3D
    projected_lidar_labels, camera_labels : mapping of camera number -> Boxes2D
    stats : mapping str -> str
        time_of_day, location, weather (when present).
    """

    source: Source
    segment: str
    timestamp_micros: int
    pose: np.ndarray
    camera_calibrations: MappingProxyType
    laser_calibrations: MappingProxyType
    images: MappingProxyType
    lasers: MappingProxyType
    laser_labels: Boxes3D
    projected_lidar_labels: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    camera_labels: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    stats: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
