"""What a converter needs from one Waymo frame for the FRONT camera: pure functions on a :class:`WaymoFrame`.

Conventions (../shared/CONVENTIONS.md):

- Pixels. The project puts pixel centres on integers. Waymo's image coordinates put 0 at the LEFT EDGE of the
  first pixel (stated for camera projections in ``v2/perception/lidar.py``; the intrinsics and 2D labels are
  in the same coordinates, since the projections are ``f x + c`` with them). So every Waymo pixel coordinate
  is shifted by -0.5 here: ``K_raw = [[f_u, 0, c_u - 0.5], [0, f_v, c_v - 0.5], [0, 0, 1]]`` and 2D label
  boxes -0.5. (Integral camera-projection values are pixel indices and need no shift: see
  :func:`.range_image.point_camera_projection`.)
- Undistortion. The stored image is undistorted with OpenCV's model (k1, k2, p1, p2, k3) so that K is an exact
  pinhole model. Default ``mode='keep'``: the undistorted image keeps the size and the pinhole parameters of
  the raw one (K = K_raw). Waymo's lenses have barrel distortion, so the undistorted view of the same K needs
  source pixels slightly inside the raw frame almost everywhere; the few border pixels whose source falls
  outside (a sub-pixel band, see README) replicate the edge. Keeping f and c means every segment keeps the
  focal length it was calibrated with (monocular depth is learnt from f), and labels and projections in the
  two images stay comparable. ``mode='alpha0'`` uses ``cv2.getOptimalNewCameraMatrix(alpha=0)`` instead (only
  valid source pixels, a slightly longer focal length).
- Camera frame. The calibration's camera frame is x forward, y left, z up; OpenCV's axes are
  (x_cv, y_cv, z_cv) = (-y, -z, x).
- Sample frame. ``cam_to_frame = cam_to_frame_from_up(up_cam, origin_cam)`` with up = the vehicle's z axis
  and origin = the vehicle origin, both in the OpenCV camera frame; ``lidar_to_frame`` maps the VEHICLE frame
  (where Waymo's points and labels live) to the sample frame.
- Boxes. A box keeps its centre and size exactly; its yaw is its heading direction mapped to the sample
  frame and projected onto the frame's x-y plane. 2D boxes are computed from the RAW vehicle-frame label
  corners (the dataset's truth), projected with the exact pinhole K into the undistorted image.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from occdata.formats.waymo_protos import CAMERA_NAME_OF, CameraName
from occdata.geometry import box_corners, cam_to_frame_from_up, invert, transform_points
from occdata.geometry.boxes import transform_boxes
from occdata.geometry.fixed_order import matmul, norm, solve3

from .model import Boxes3D, CameraCalibration, WaymoFrame
from .range_image import PointCloud, frame_point_cloud

__all__ = [
    "CLASS_NAMES",
    "FrontCamera",
    "FrontLabels",
    "LEVEL_1",
    "LEVEL_2",
    "WAYMO_CAM_TO_OPENCV",
    "boxes_2d_from_corners",
    "boxes_to_frame",
    "decode_jpeg",
    "difficulty_levels",
    "distort_points",
    "front_camera",
    "front_labels",
    "lidar_points",
    "project_points",
    "projected_extent",
    "raw_intrinsics",
    "undistort_image",
    "undistort_points",
    "undistorted_intrinsics",
]

WAYMO_CAM_TO_OPENCV = np.array(
    [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
"""(4, 4) Waymo camera frame (x forward, y left, z up) -> OpenCV camera frame (x right, y down, z forward)."""

CLASS_NAMES = {0: "unknown", 1: "vehicle", 2: "pedestrian", 3: "sign", 4: "cyclist"}
"""``Label.Type`` number -> class name."""

LEVEL_1, LEVEL_2 = 1, 2

Z_NEAR = 0.1
"""Metres: box edges are clipped at z_cv = Z_NEAR before projection (the part of a box behind this plane is
not drawn; any small positive value gives the same clamped 2D box, since the clipped points project far
outside the image)."""


def raw_intrinsics(calib: CameraCalibration) -> np.ndarray:
    """(3, 3) K of the RAW image in the project's pixel convention (Waymo's c_u, c_v minus 0.5)."""
    f_u, f_v, c_u, c_v = (float(x) for x in calib.intrinsic[:4])
    return np.array([[f_u, 0.0, c_u - 0.5], [0.0, f_v, c_v - 0.5], [0.0, 0.0, 1.0]])


def undistorted_intrinsics(calib: CameraCalibration, mode: str = "keep") -> np.ndarray:
    """(3, 3) K of the undistorted image (same width and height as the raw one); see the module docstring."""
    K = raw_intrinsics(calib)
    if mode == "keep":
        return K
    if mode == "alpha0":
        size = (int(calib.width), int(calib.height))
        K_new, _ = cv2.getOptimalNewCameraMatrix(K, calib.distortion, size, 0.0, size, centerPrincipalPoint=False)
        return np.asarray(K_new, dtype=np.float64)
    raise ValueError(f"mode must be 'keep' or 'alpha0', got {mode!r}")


@dataclass(frozen=True)
class FrontCamera:
    """The FRONT (or another) camera of one frame, ready for a converter.

    Attributes
    ----------
    name : int
        ``CameraName`` number.
    jpeg : bytes
        The raw (distorted) image as stored.
    width, height : int
        Pixels (raw and undistorted images have the same size).
    intrinsic : (9,) float64
        As given: f_u, f_v, c_u, c_v (Waymo pixel coordinates), k1, k2, p1, p2, k3.
    extrinsic : (4, 4) float64
        Waymo camera frame -> vehicle frame.
    K_raw : (3, 3) float64
        Raw image's K, project pixel convention.
    distortion : (5,) float64
        k1, k2, p1, p2, k3.
    K : (3, 3) float64
        Exact pinhole K of the undistorted image.
    vehicle_to_cam : (4, 4) float64
        Vehicle frame -> OpenCV camera frame.
    cam_to_frame : (4, 4) float64
        OpenCV camera frame -> sample frame.
    lidar_to_frame : (4, 4) float64
        Vehicle frame (Waymo's LiDAR points and labels) -> sample frame.
    image_pose : (4, 4) float64
        Vehicle -> world at the image's pose timestamp.
    vehicle_to_image_time : (4, 4) float64
        Vehicle frame at the frame's timestamp -> vehicle frame at the image's pose timestamp
        (``inv(image_pose) @ frame_pose``): the ego motion between the LiDAR sweep and the picture.
    """

    name: int
    jpeg: bytes
    width: int
    height: int
    intrinsic: np.ndarray
    extrinsic: np.ndarray
    K_raw: np.ndarray
    distortion: np.ndarray
    K: np.ndarray
    vehicle_to_cam: np.ndarray
    cam_to_frame: np.ndarray
    lidar_to_frame: np.ndarray
    image_pose: np.ndarray
    vehicle_to_image_time: np.ndarray

    def undistortion_maps(self, m1type: int = cv2.CV_32FC1) -> tuple[np.ndarray, np.ndarray]:
        """``cv2.initUndistortRectifyMap`` maps (raw -> undistorted with K), for ``cv2.remap``.

        Depends only on the calibration: compute once per segment and camera. ``cv2.CV_16SC2`` gives
        fixed-point maps (1/32 px), faster to apply.
        """
        return cv2.initUndistortRectifyMap(self.K_raw, self.distortion, None, self.K, (self.width, self.height), m1type)


def front_camera(
    frame: WaymoFrame, camera: int | str = "FRONT", mode: str = "keep", at_exposure: bool = False
) -> FrontCamera:
    """Collect the FRONT camera's image, calibration and frames of one frame.

    ``at_exposure``: place the camera where it was when the picture was taken, in the vehicle frame of the
    frame's timestamp (that of the LiDAR points and labels): ``vehicle_to_cam`` is then the extrinsic's
    inverse after ``vehicle_to_image_time``, the ego motion between the two timestamps (tens of ms: ~0.5 m at
    10-15 m/s), so that a static surface's points project where the image shows it. The sample frame follows
    the camera (``cam_to_frame`` is made from it as always); Waymo's ``camera_synced_box`` (the box moved by
    its own velocity to the capture time, still in the frame-time vehicle frame) then projects with the same
    matrices. False: the calibration's extrinsic as it is (the camera at the frame's timestamp). The rolling
    shutter within the exposure is :mod:`.rolling_shutter`'s (the camera placed here is its reference pose).

    Raises
    ------
    InputError
        The frame has no calibration or no image for the camera, or a calibration without a size (naming the
        frame's file and record).
    """
    cam = CameraName[camera] if isinstance(camera, str) else int(camera)
    label = CAMERA_NAME_OF.get(cam, str(cam))
    calib = frame.camera_calibrations.get(cam)
    if calib is None:
        raise frame.source.error(f"the frame has no calibration of the {label} camera")
    image = frame.images.get(cam)
    if image is None or not image.jpeg:
        raise frame.source.error(f"the frame has no {label} camera image")
    if calib.width <= 0 or calib.height <= 0:
        raise frame.source.error(f"the {label} camera calibration has no image size")
    vehicle_to_image_time = matmul(invert(image.pose), np.asarray(frame.pose, dtype=np.float64))
    vehicle_to_cam = matmul(WAYMO_CAM_TO_OPENCV, invert(calib.extrinsic))
    if at_exposure:
        vehicle_to_cam = matmul(vehicle_to_cam, vehicle_to_image_time)
    up_cam = vehicle_to_cam[:3, 2].copy()  # the vehicle's z axis in the camera: R @ (0, 0, 1)
    cam_to_frame = cam_to_frame_from_up(up_cam, vehicle_to_cam[:3, 3])
    return FrontCamera(
        name=cam,
        jpeg=image.jpeg,
        width=int(calib.width),
        height=int(calib.height),
        intrinsic=np.asarray(calib.intrinsic, dtype=np.float64),
        extrinsic=np.asarray(calib.extrinsic, dtype=np.float64),
        K_raw=raw_intrinsics(calib),
        distortion=calib.distortion,
        K=undistorted_intrinsics(calib, mode),
        vehicle_to_cam=vehicle_to_cam,
        cam_to_frame=cam_to_frame,
        lidar_to_frame=matmul(cam_to_frame, vehicle_to_cam),
        image_pose=np.asarray(image.pose, dtype=np.float64),
        vehicle_to_image_time=vehicle_to_image_time,
    )


def decode_jpeg(jpeg: bytes, source=None, rgb: bool = True) -> np.ndarray:
    """JPEG bytes -> (H, W, 3) uint8 RGB (OpenCV's BGR with ``rgb=False``: a converter that re-encodes the
    image saves two colour conversions). InputError (naming ``source``) if it does not decode."""
    img = cv2.imdecode(np.frombuffer(jpeg, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        if source is not None:
            raise source.error("the camera image is not a decodable JPEG")
        raise ValueError("the camera image is not a decodable JPEG")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if rgb else img


def undistort_image(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Apply undistortion maps (:meth:`FrontCamera.undistortion_maps`): bilinear, border pixels replicated."""
    return cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def undistort_points(uv_raw: np.ndarray, cam: FrontCamera, iterations: int = 50) -> np.ndarray:
    """RAW-image points (N, 2) (project convention) -> the undistorted image's (N, 2), by iterating the model.

    OpenCV's default 5 iterations leave ~0.1 px at Waymo's image corners; 50 converge to < 1e-6 px.
    """
    uv = np.asarray(uv_raw, dtype=np.float64).reshape(-1, 1, 2)
    if len(uv) == 0:
        return np.zeros((0, 2))
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, iterations, 1e-12)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
        out = cv2.undistortPointsIter(uv, cam.K_raw, cam.distortion, None, cam.K, crit)
    else:  # OpenCV 5 folded the criteria into undistortPoints
        out = cv2.undistortPoints(uv, cam.K_raw, cam.distortion, R=None, P=cam.K, criteria=crit)
    return out.reshape(-1, 2)


def distort_points(uv: np.ndarray, cam: FrontCamera) -> np.ndarray:
    """Undistorted-image points (N, 2) -> RAW-image points (N, 2) (project convention), the forward model."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if len(uv) == 0:
        return np.zeros((0, 2))
    rays = solve3(cam.K, np.concatenate([uv, np.ones((len(uv), 1))], axis=1).T).T
    out, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K_raw, cam.distortion)
    return out.reshape(-1, 2)


def project_points(points_vehicle: np.ndarray, cam: FrontCamera) -> tuple[np.ndarray, np.ndarray]:
    """Project vehicle-frame points into the undistorted image.

    Returns
    -------
    uv : (N, 2) float64, pixels (project convention; meaningful where depth > 0).
    depth : (N,) float64, camera-frame z, metres.
    """
    pc = transform_points(cam.vehicle_to_cam, np.asarray(points_vehicle, dtype=np.float64).reshape(-1, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = matmul(pc, cam.K.T)
        uv = uvw[:, :2] / uvw[:, 2:3]
    return uv, pc[:, 2]


def boxes_to_frame(boxes_vehicle: np.ndarray, lidar_to_frame: np.ndarray) -> np.ndarray:
    """Vehicle-frame boxes (M, 7) -> sample-frame boxes (M, 7): :func:`occdata.geometry.boxes.transform_boxes`."""
    return transform_boxes(np.asarray(boxes_vehicle, dtype=np.float64).reshape(-1, 7), lidar_to_frame)


_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
)  # box_corners order: top face 0-3, bottom face 4-7, same order


def _segments_hit_rect(p0: np.ndarray, p1: np.ndarray, rect: tuple[float, float, float, float]) -> np.ndarray:
    """Liang-Barsky: does each 2D segment p0 -> p1 ((..., 2)) meet the rectangle (x1, y1, x2, y2)?"""
    d = p1 - p0
    t0 = np.zeros(p0.shape[:-1])
    t1 = np.ones(p0.shape[:-1])
    ok = np.all(np.isfinite(p0) & np.isfinite(p1), axis=-1)
    for axis, lo, hi in ((0, rect[0], rect[2]), (1, rect[1], rect[3])):
        for p, q in ((-d[..., axis], p0[..., axis] - lo), (d[..., axis], hi - p0[..., axis])):
            parallel = p == 0
            ok &= ~(parallel & (q < 0))
            with np.errstate(divide="ignore", invalid="ignore"):
                r = q / p
            t0 = np.where(~parallel & (p < 0), np.maximum(t0, r), t0)
            t1 = np.where(~parallel & (p > 0), np.minimum(t1, r), t1)
    return ok & (t0 <= t1)


def _ray_hits_box(corners_cam: np.ndarray, ray: np.ndarray) -> np.ndarray:
    """Does the camera ray ``ray`` (3,) from the origin meet each box (corners (M, 8, 3)) beyond Z_NEAR?"""
    c = corners_cam
    centre = c.mean(axis=1)
    axes = np.stack([c[:, 0] - c[:, 3], c[:, 0] - c[:, 1], c[:, 0] - c[:, 4]], axis=1)  # l, w, h edge vectors
    half = norm(axes) / 2
    u = axes / np.maximum(2 * half[..., None], 1e-12)
    o = matmul(u, -centre[..., None])[..., 0]
    d = matmul(u, ray)
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (-half - o) / d, (half - o) / d
    tmin = np.nanmax(np.minimum(ta, tb), axis=1)
    tmax = np.nanmin(np.maximum(ta, tb), axis=1)
    return (tmin <= tmax) & (tmax * ray[2] > Z_NEAR)


def _clipped_projected_edges(c: np.ndarray, K: np.ndarray, z_near: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 12 edges of each box (corners (M, 8, 3), OpenCV camera) clipped to z >= z_near and projected.

    Returns ``ua, ub`` (M, 12, 2) the projected end points (NaN for an edge wholly behind the plane) and
    ``keep`` (M, 12) whether the edge has a part in front of it.
    """
    a, b = c[:, _EDGES[:, 0]], c[:, _EDGES[:, 1]]  # (M, 12, 3)
    za, zb = a[..., 2], b[..., 2]
    keep = (za >= z_near) | (zb >= z_near)
    cut = ((za - z_near) * (zb - z_near)) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(cut, (z_near - za) / (zb - za), 0.0)  # only edges crossing the plane are cut
    hit = a + t[..., None] * (b - a)
    a2 = np.where((cut & (za < z_near))[..., None], hit, a)
    b2 = np.where((cut & (zb < z_near))[..., None], hit, b)
    a2[~keep] = np.nan
    b2[~keep] = np.nan

    def proj(p):
        uvw = matmul(p, np.asarray(K, dtype=np.float64).T)
        with np.errstate(divide="ignore", invalid="ignore"):
            return uvw[..., :2] / uvw[..., 2:3]

    return proj(a2), proj(b2), keep


def projected_extent(corners_cam: np.ndarray, K: np.ndarray, z_near: float = Z_NEAR) -> np.ndarray:
    """The bounding rectangle (x1, y1, x2, y2) of the clipped, projected edges of each box, not clamped.

    Same clipping as :func:`boxes_2d_from_corners` (whose boxes are these, clamped); NaN for a box entirely
    behind ``z_near``. The ratio of the clamped to this box's area is the visible fraction of a box.
    """
    c = np.asarray(corners_cam, dtype=np.float64).reshape(-1, 8, 3)
    ua, ub, keep = _clipped_projected_edges(c, K, z_near)
    pts = np.concatenate([ua, ub], axis=1)  # (M, 24, 2)
    boxes = np.full((len(c), 4), np.nan)
    any_kept = keep.any(axis=1)
    if np.any(any_kept):
        with np.errstate(invalid="ignore"):
            lo = np.nanmin(pts[any_kept], axis=1)
            hi = np.nanmax(pts[any_kept], axis=1)
        boxes[any_kept] = np.concatenate([lo, hi], axis=1)
    return boxes


def boxes_2d_from_corners(
    corners_cam: np.ndarray, K: np.ndarray, width: int, height: int, z_near: float = Z_NEAR
) -> tuple[np.ndarray, np.ndarray]:
    """2D boxes of 3D boxes in a pinhole image, and whether each box reaches into the image.

    Parameters
    ----------
    corners_cam : (M, 8, 3) float
        Box corners in the OpenCV camera frame (order of :func:`occdata.geometry.box_corners`).
    K : (3, 3)
        Pinhole intrinsics.
    width, height : int
        Image size; the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5] (pixel centres on integers).
    z_near : float
        The 12 edges are clipped to z >= z_near before projection, so a box straddling the camera plane
        gets the extent of its visible part.

    Returns
    -------
    boxes : (M, 4) float64
        (x1, y1, x2, y2): the bounding rectangle of the projected clipped edges, clamped to the image; NaN
        for a box entirely behind z_near.
    in_image : (M,) bool
        The box's projection meets the image: a projected edge crosses the image rectangle, or (a box
        covering the whole view) the ray through the image centre meets the box.
    """
    c = np.asarray(corners_cam, dtype=np.float64).reshape(-1, 8, 3)
    M = len(c)
    ua, ub, keep = _clipped_projected_edges(c, K, z_near)
    any_kept = keep.any(axis=1)
    rect = (-0.5, -0.5, width - 0.5, height - 0.5)
    boxes = projected_extent(c, K, z_near)
    boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], rect[0], rect[2])
    boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], rect[1], rect[3])
    crosses = _segments_hit_rect(ua, ub, rect).any(axis=1)
    centre_ray = solve3(K, np.array([(width - 1) / 2, (height - 1) / 2, 1.0]))
    covers = _ray_hits_box(c, centre_ray) if M else np.zeros(0, bool)
    in_image = any_kept & (crosses | covers) & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
    return boxes, in_image


def difficulty_levels(detection_difficulty: np.ndarray, num_lidar_points: np.ndarray) -> np.ndarray:
    """Waymo's detection LEVEL per box: LEVEL_2 if labelled 2 or with <= 5 LiDAR points, else LEVEL_1.

    Returns (M,) int8 of 1 / 2. Boxes with 0 points are LEVEL_2 here; Waymo's evaluation ignores them
    (see ``FrontLabels.zero_points``).
    """
    det = np.asarray(detection_difficulty)
    n = np.asarray(num_lidar_points)
    return np.where((det == LEVEL_2) | (n <= 5), LEVEL_2, LEVEL_1).astype(np.int8)


@dataclass(frozen=True)
class FrontLabels:
    """The laser labels of one frame seen from one camera (all of them, with masks).

    Attributes
    ----------
    ids : tuple of str, length M
    types : (M,) int8
        ``Label.Type`` number; ``class_names`` the names (vehicle, pedestrian, sign, cyclist, unknown).
    boxes_vehicle : (M, 7) float64
        The vehicle-frame boxes used: ``camera_synced_box`` where present, else the label's box.
    synced : (M,) bool
        Whether ``camera_synced_box`` was used.
    boxes_3d : (M, 7) float64
        Sample-frame boxes (x, y, z, l, w, h, yaw).
    boxes_2d : (M, 4) float64
        (x1, y1, x2, y2) in the undistorted image, clamped to it; NaN if behind the camera.
    in_fov : (M,) bool
        The box reaches into the image.
    level : (M,) int8
        LEVEL_1 / LEVEL_2 (:func:`difficulty_levels`).
    num_lidar_points : (M,) int64
    zero_points : (M,) bool
        Boxes without any LiDAR point (Waymo's evaluation ignores them).
    """

    ids: tuple[str, ...]
    types: np.ndarray
    class_names: tuple[str, ...]
    boxes_vehicle: np.ndarray
    synced: np.ndarray
    boxes_3d: np.ndarray
    boxes_2d: np.ndarray
    in_fov: np.ndarray
    level: np.ndarray
    num_lidar_points: np.ndarray
    zero_points: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)

    def select(self, mask: np.ndarray) -> FrontLabels:
        """The labels where ``mask`` (M,) bool is True."""
        m = np.asarray(mask, dtype=bool)
        idx = np.flatnonzero(m)
        return FrontLabels(
            ids=tuple(self.ids[i] for i in idx),
            class_names=tuple(self.class_names[i] for i in idx),
            **{
                k: getattr(self, k)[m]
                for k in (
                    "types",
                    "boxes_vehicle",
                    "synced",
                    "boxes_3d",
                    "boxes_2d",
                    "in_fov",
                    "level",
                    "num_lidar_points",
                    "zero_points",
                )
            },
        )


def front_labels(
    labels: Boxes3D,
    cam: FrontCamera,
    use_synced: bool = True,
    as_seen: Callable[[np.ndarray], np.ndarray] | None = None,
    image_time: float = 0.0,
) -> FrontLabels:
    """Convert a frame's laser labels for one camera: sample-frame boxes, 2D boxes, FOV, LEVELs, classes.

    Parameters
    ----------
    labels
        The frame's laser labels (vehicle frame).
    cam
        From :func:`front_camera`.
    use_synced
        Use ``camera_synced_box`` where present (the box moved to when the camera saw the object; Waymo's
        ground truth for camera-only detection).
    as_seen
        (M, 7) vehicle-frame boxes -> the same boxes where the image shows them (a rolling-shutter camera:
        :func:`.rolling_shutter.boxes_as_seen`): what ``boxes_3d`` and the 2D boxes are made from;
        ``boxes_vehicle`` stays the label as given. None: as they are.
    image_time
        Seconds from the frame's timestamp to this camera's ``pose_timestamp``.

    Waymo syncs a box to its most visible camera only (``camera_synced_box``: the box moved by its own velocity
    to when that camera saw it). For this camera a box is that synced box when this camera is its most
    visible one (or none is named); a box synced to another camera is the laser box moved by its speed over
    ``image_time`` instead (the box's own motion until this camera's exposure); a box Waymo did not sync is
    the laser box.
    """
    boxes = np.asarray(labels.boxes, dtype=np.float64).reshape(-1, 7)
    has = labels.has_synced if use_synced else np.zeros(len(boxes), dtype=bool)
    most = np.asarray(labels.most_visible_camera, dtype=np.int64).reshape(-1)
    here = has & ((most == cam.name) | (most == 0)) if len(most) == len(boxes) else has
    speed = np.asarray(labels.speed, dtype=np.float64).reshape(-1, 3)
    moving = has & ~here
    if len(speed) == len(boxes):
        moving &= np.all(np.isfinite(speed), axis=1)
    else:
        moving[:] = False
    synced = here | moving
    boxes = np.where(here[:, None], labels.synced_boxes, boxes)
    if moving.any():
        boxes = boxes.copy()
        boxes[moving, :3] += speed[moving] * float(image_time)
    seen = as_seen(boxes) if as_seen is not None and len(boxes) else boxes
    corners = box_corners(seen)  # same layout in the vehicle frame: centre + Rz(heading) (+-l/2, +-w/2, +-h/2)
    corners_cam = transform_points(cam.vehicle_to_cam, corners.reshape(-1, 3)).reshape(-1, 8, 3)
    b2d, in_fov = boxes_2d_from_corners(corners_cam, cam.K, cam.width, cam.height)
    n = np.asarray(labels.num_lidar_points, dtype=np.int64)
    types = np.asarray(labels.types, dtype=np.int8)
    return FrontLabels(
        ids=tuple(labels.ids),
        types=types,
        class_names=tuple(CLASS_NAMES.get(int(t), "unknown") for t in types),
        boxes_vehicle=boxes,
        synced=synced,
        boxes_3d=boxes_to_frame(seen, cam.lidar_to_frame),
        boxes_2d=b2d,
        in_fov=in_fov,
        level=difficulty_levels(labels.detection_difficulty, n),
        num_lidar_points=n,
        zero_points=n == 0,
    )


def lidar_points(frame: WaymoFrame, returns: tuple[int, ...] = (0, 1)) -> PointCloud:
    """All LiDAR points of a frame in the vehicle frame at its timestamp (see :func:`.frame_point_cloud`).

    Map them to the sample frame with ``FrontCamera.lidar_to_frame`` (points and per-point origins alike).

    Raises
    ------
    InputError
        Range images inconsistent with their calibration (beam count, pose or projection shape), naming the
        frame's file and record.
    """
    return frame_point_cloud(frame.lasers, frame.laser_calibrations, frame.pose, returns, source=frame.source)
