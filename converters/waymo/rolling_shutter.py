"""The FRONT camera's rolling shutter in a Waymo record: when the camera captured each point, and how it moved.

Waymo's cameras read out column by column (the real FRONT camera LEFT_TO_RIGHT in ~44 ms), so the left edge of
the image is captured ~22 ms before its centre and the right edge ~22 ms after; at 15 m/s a point 10 m ahead
near a side lands ~30 px away from where a one-pose projection puts it. The record stores, beside the
physical points (the LiDAR's own time, for the voxel grid):

* ``capture_time`` (N,) float32: for each stored point seen by the camera, its capture time in seconds after
  the image's ``pose_timestamp`` (the reference pose: the sample's ``K`` and ``cam_to_frame`` are the
  camera's there), solved as the official camera model does (:mod:`.camera_model`) and rounded to
  :data:`CAPTURE_TIME_QUANTUM`; NaN for points the camera does not see;
* ``camera_velocity``, ``camera_angular_velocity`` (frames table, sample frame): the camera's motion, so
  that :func:`occdata.geometry.rolling_shutter.points_at_capture` places each point where the image shows it
  (what the depth-index map and the frustum are made from, at conversion, by ``occdata labels`` and after
  an augmentation alike).

A static vehicle, an image without shutter timing (``camera_trigger_time`` 0, as simulated frames without a
readout) or ``RecordOptions(rolling_shutter=False)`` give capture times of 0: the points as they are, exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from occdata.geometry.boxes import wrap_angle
from occdata.geometry.fixed_order import matmul
from occdata.geometry.rigid import invert, transform_points
from occdata.geometry.rolling_shutter import camera_motion_in_frame, points_at_capture
from occdata.geometry.waymo_camera import (
    GLOBAL_SHUTTER,
    CameraModel,
    camera_model_inputs,
    capture_times,
    prepare_projection,
)

from .frame import WAYMO_CAM_TO_OPENCV, FrontCamera
from .model import WaymoFrame

CANDIDATE_MARGIN = 0.25
"""Capture times are solved for the points in front of the camera whose one-pose projection falls within the
camera window grown by this fraction of the image's width and height on each side: a point further out
would need a rolling-shutter shift of more than a quarter image (less than ~1.3 m from the camera at
15 m/s) to reach the window."""


CAPTURE_TIME_QUANTUM = 2.0**-22
"""Seconds (0.24 us) to which stored capture times are rounded, before the labels are made from them (so a
reader makes the same labels from the stored values). The official op's own Newton solve stops at 1e-5 s;
0.12 us at most moves a point 2 um at 15 m/s: no depth-index cell of a real-size frame's five cameras changes
(~50,000 labelled), while the float32 bits below the quantum, noise to a compressor, cost ~1 byte a point
(benchmarks/README.md, rolling_shutter.py)."""


@numba.njit(cache=True, nogil=True)
def _candidate_kernel(p, T, K, width, height, grow, out):  # pragma: no cover - compiled
    """``out[k]``: point k (vehicle frame; float32 or float64) is in front of the camera (depth > 0.1 m) and
    its one-pose projection within the window grown by ``grow`` of the image's size on each side. One pass,
    no (N, 3) temporaries: it runs on every point of a frame for each camera."""
    cu, cv, hu, hv = (width - 1.0) / 2.0, (height - 1.0) / 2.0, width * (0.5 + grow), height * (0.5 + grow)
    for k in range(p.shape[0]):
        x, y, z = np.float64(p[k, 0]), np.float64(p[k, 1]), np.float64(p[k, 2])
        zc = T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3]
        if not zc > 0.1:
            out[k] = False
            continue
        u = K[0, 0] * (T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3]) / zc + K[0, 2]
        v = K[1, 1] * (T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3]) / zc + K[1, 2]
        out[k] = abs(u - cu) <= hu and abs(v - cv) <= hv


@dataclass(frozen=True)
class ShutterMotion:
    """What a record's rolling shutter needs: ``capture_time`` (N,) float32 (s after ``pose_timestamp``; NaN:
    not seen) and the camera's velocity (m/s) and angular velocity (rad/s), (3,) float64 each, sample frame."""

    capture_time: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    model: CameraModel | None = None  # the camera model of the image; None: a global shutter


def has_readout(frame: WaymoFrame, camera: int) -> bool:
    """Whether the image of ``camera`` has the timing of a rolling-shutter readout (trigger and readout-done
    times, a readout after the exposure) and a finite velocity; else the camera is treated as global."""
    calib, image = frame.camera_calibrations[camera], frame.images[camera]
    readout = image.camera_readout_done_time - image.camera_trigger_time - image.shutter
    return (
        int(calib.rolling_shutter_direction) not in (0, GLOBAL_SHUTTER)
        and image.camera_trigger_time > 0
        and readout > 0
        and bool(np.all(np.isfinite(image.velocity)))
    )


def shutter_motion(
    frame: WaymoFrame,
    cam: FrontCamera,
    points_vehicle: np.ndarray,
    image_size: tuple[int, int],
    K: np.ndarray,
    window_margin: float,
    rolling: bool = True,
) -> ShutterMotion:
    """Capture times of ``points_vehicle`` and the camera's motion, for :func:`points_at_capture`.

    Parameters
    ----------
    frame : the decoded frame (its pose, the camera's calibration and image metadata).
    cam : the camera at its exposure (``front_camera(..., at_exposure=True)``: the reference pose).
    points_vehicle : (N, >=3) float32 or float64, vehicle frame at the frame's timestamp (the stored values).
    image_size, K : (H, W) and intrinsics of the stored (undistorted, scaled) image.
    window_margin : the camera window's margin (fraction of W and H, ``RecordOptions.camera_margin``).
    rolling : False: the camera as a global shutter (capture times 0).

    Returns
    -------
    :class:`ShutterMotion`; capture times are 0 for every candidate point when the camera is taken as global
    (``rolling`` False, or :func:`has_readout` False), and the motion zero.
    """
    xyz = np.asarray(points_vehicle)[:, :3]
    n = len(xyz)
    H, W = image_size
    candidate = np.empty(n, dtype=np.bool_)
    _candidate_kernel(
        xyz, np.ascontiguousarray(cam.vehicle_to_cam, dtype=np.float64), np.asarray(K, dtype=np.float64),
        float(W), float(H), float(window_margin + CANDIDATE_MARGIN), candidate,
    )  # fmt: skip
    t = np.full(n, np.nan, dtype=np.float32)
    zero = np.zeros(3)
    if not (rolling and has_readout(frame, cam.name)):
        t[candidate] = 0.0
        return ShutterMotion(t, zero, zero.copy())
    model = prepare_projection(**camera_model_inputs(frame.camera_calibrations[cam.name], frame.images[cam.name]))
    world = transform_points(np.asarray(frame.pose, dtype=np.float64), np.compress(candidate, xyz, axis=0))
    q = CAPTURE_TIME_QUANTUM
    t[candidate] = (np.round(capture_times(world, model) / q) * q).astype(np.float32)  # exact in float32
    # the model's velocity is in the world frame, its angular velocity in the camera's axes (Waymo camera)
    waymo_cam_to_frame = matmul(cam.cam_to_frame, WAYMO_CAM_TO_OPENCV)
    R = waymo_cam_to_frame[:3, :3]
    velocity, angular = camera_motion_in_frame(R, matmul(model.R0.T, model.vel_cam), model.omega_cam)
    return ShutterMotion(t, velocity, angular, model)


def boxes_as_seen(boxes_vehicle: np.ndarray, frame: WaymoFrame, cam: FrontCamera, motion: ShutterMotion) -> np.ndarray:
    """Boxes where the rolling-shutter image shows them, vehicle frame (M, 7): each box's centre displaced as a
    point captured when the camera captured the centre (:func:`points_at_capture`), its heading turned by the
    camera's yaw over that time; boxes the camera does not capture, and every box of a global shutter, stay.

    Waymo's ``camera_synced_box`` already moved each box by its own velocity to the time its most visible
    camera captured its centre; this adds the camera's own motion between the reference pose and that time.
    """
    boxes = np.array(boxes_vehicle, dtype=np.float64).reshape(-1, 7)
    if motion.model is None or not len(boxes):
        return boxes
    world = transform_points(np.asarray(frame.pose, dtype=np.float64), boxes[:, :3])
    t = capture_times(world, motion.model)
    seen = np.isfinite(t)
    centres = transform_points(cam.lidar_to_frame, boxes[seen, :3])
    moved = points_at_capture(centres, t[seen], cam.cam_to_frame[:3, 3], motion.velocity, motion.angular_velocity)
    boxes[seen, :3] = transform_points(invert(cam.lidar_to_frame), moved)
    yaw_rate = matmul(cam.lidar_to_frame[:3, :3].T, motion.angular_velocity)[2]  # about the vehicle's up axis
    boxes[seen, 6] = wrap_angle(boxes[seen, 6] - t[seen] * yaw_rate)
    return boxes
