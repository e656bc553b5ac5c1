"""Waymo's rolling-shutter camera model in numpy: where a world point lands in the RAW image, and when.

A re-implementation of the official ``CameraModel`` (waymo-open-dataset,
``src/waymo_open_dataset/wdl_limited/camera/camera_model.cc``; the TensorFlow op
``wdl_limited/camera/ops/py_camera_model_ops.world_to_image`` / ``image_to_world`` runs it), same formulation,
same iterations, same distortion, vectorised over points. No TensorFlow. ``benchmarks/camera_model_reference.py``
checks it against the op: 1e-8 px at most (``benchmarks/README.md``).

Frames and units. World: the segment's global frame (``CameraImage.pose`` maps the vehicle frame at
``pose_timestamp`` into it). Waymo camera frame: x forward (optical axis), y left, z up, metres; the extrinsic
maps it to the vehicle frame. Pixels: Waymo's image coordinates (0 at the LEFT EDGE of the first pixel; the
project's convention is these minus 0.5, see ``frame.py``). Times: seconds; capture times are returned relative
to ``pose_timestamp`` (a Unix time in float64 only resolves 0.24 us).

The model (``camera_model.cc``, the function named in brackets):

- Pixel time [``GetPixelTimestamp``]: ``t = trigger + shutter / 2 + r * s``, the readout ``r = readout_done -
  trigger - shutter`` and ``s`` = ``x / W`` (LEFT_TO_RIGHT), ``(W - x) / W`` (RIGHT_TO_LEFT), ``y / H``
  (TOP_TO_BOTTOM), ``(H - y) / H`` (BOTTOM_TO_TOP). It is used at the principal point only:
  ``t_pp = t(c_u, c_v)`` and ``t_pose_offset = pose_timestamp - t_pp`` [``PrepareProjection``].
- WorldToImage does NOT use the pixel's column: the capture time is linear in the UNDISTORTED normalised
  coordinate, ``t_h = k * u_n - t_pose_offset`` (``t_h`` = capture time - pose_timestamp; ``u_n = -y_c / x_c``
  for a horizontal readout, ``v_n = -z_c / x_c`` for a vertical one), with ``k = +-r / (u_n(W, H/2) - u_n(0,
  H/2))`` (or ``v_n(W/2, H) - v_n(W/2, 0)``), minus for RIGHT_TO_LEFT / BOTTOM_TO_TOP, the two ends undistorted
  by ``IterateUndistortion`` [``PrepareProjection``; ``ComputeDepthResidualAndJacobian``]. So the time of a
  point is the time of its pixel only up to the lens distortion (:func:`pixel_times` gives the pixel's time,
  which ``ImageToWorld`` uses; they differ by up to 0.4 ms in the real FRONT camera's image).
- Camera pose at ``t_h``, to first order [``PrepareProjection``, ``ComputeDepthResidualAndJacobian``]: with
  ``R0, c0`` the camera -> world rotation and position at ``pose_timestamp`` (``pose @ extrinsic``),
  ``w_c = R_e^T w`` (the angular velocity ``w`` is taken in the VEHICLE frame), ``v_c = v + (R_p w) x (R_p
  t_e)`` (``v`` in the WORLD frame, plus the lever arm of the camera's mounting): the point in the camera frame
  is ``q(t_h) = (I - t_h [w_c]x) R0^T (p - c0 - t_h v_c)`` (the rotation is linearised, not orthonormal).
- Newton on ``f(t_h) = t_h - k * u_n(q(t_h)) + t_pose_offset``, from ``t_h = 0``, at most 4 steps, stopping
  when ``|f| <= 1e-5`` s (tested before the step, so the last step is still taken); a point with ``x_c <= 0``
  at any step is invalid (-1, -1); ``|f| > 0.1`` s after the loop: invalid (0, 0)
  [``WorldToImageMovingPointWithDepth``]. The derivative is the .cc's "reduced form", which has the sign of
  the ``u_n x_c'`` term flipped (true: ``d u_n / d t = -(u_n x_c' + y_c') / x_c``), so the steps converge
  linearly (a factor ~0.1-0.2 per step at the image's sides at 15 m/s) instead of quadratically: the op's
  answer is the fixed point to < 1e-3 px beyond 10 m, 0.02 px at 5-10 m, a few px at 2-5 m, anything closer.
  ``exact=True`` solves the same equation with the true derivative.
- Distortion [``DirectionToImage``]: OpenCV's (k1, k2, p1, p2, k3); a radial factor outside [0.8, 1.2] is
  invalid, placed at ``hypot(W, H)`` from the principal point along the ray.
- GLOBAL_SHUTTER: the camera at ``pose_timestamp`` (``R0^T p - R0^T c0``), then ``CameraToImage``.

The op stores the linear velocity in ``Velocity.v_x`` (a float field), so it rounds it to float32; so does this
module (the dataset's values are float32 already). UNKNOWN (0) directions are refused (the op aborts).

For the store (:func:`camera_points_at_capture`): the REFERENCE pose is the camera at ``pose_timestamp``
(``front_camera(..., at_exposure=True)`` puts the camera there). ``q(t_h)`` is the point where it is relative
to the camera at its own capture time, read as coordinates in the reference camera's frame: the static point
displaced by the inverse of the camera's motion from ``pose_timestamp`` to its capture time. Projecting ``q``
with the one-pose model (:func:`camera_to_image`, or, after undistortion, the pinhole ``K``) gives the official
projection; in a sample frame ``cam_to_frame @ WAYMO_CAM_TO_OPENCV @ q``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from occdata.geometry.fixed_order import hypot, matmul

__all__ = [
    "BOTTOM_TO_TOP",
    "GLOBAL_SHUTTER",
    "LEFT_TO_RIGHT",
    "RIGHT_TO_LEFT",
    "TOP_TO_BOTTOM",
    "CameraModel",
    "camera_model_inputs",
    "camera_points_at_capture",
    "camera_to_image",
    "capture_times",
    "direction_to_image",
    "image_to_direction",
    "image_to_world",
    "pixel_times",
    "prepare_projection",
    "world_to_image",
]

# CameraCalibration.RollingShutterReadOutDirection
TOP_TO_BOTTOM, LEFT_TO_RIGHT, BOTTOM_TO_TOP, RIGHT_TO_LEFT, GLOBAL_SHUTTER = 1, 2, 3, 4, 5

_MIN_RADIAL, _MAX_RADIAL = 0.8, 1.2  # kMinRadialDistortion, kMaxRadialDistortion
_UNDISTORT_ITERATIONS = 20  # IterateUndistortion's kMaxNumIterations
_NEWTON_THRESHOLD = 1e-5  # s, kThreshold
_NEWTON_ITERATIONS = 4  # kMaxIterNum
_MAX_FINAL_RESIDUAL = 0.1  # s, kMaxFinalResidualError
_EXACT_THRESHOLD = 1e-12  # s, exact=True
_EXACT_ITERATIONS = 20  # exact=True
_EXACT_MAX_FINAL_RESIDUAL = 1e-9  # s, exact=True: not converged -> invalid


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass(frozen=True)
class CameraModel:
    """The state ``CameraModel::PrepareProjection`` computes for one image (make it with :func:`prepare_projection`).

    Attributes
    ----------
    intrinsic : (9,) float64
        f_u, f_v, c_u, c_v (pixels, Waymo coordinates), k1, k2, p1, p2, k3.
    width, height : int
        Pixels.
    direction : int
        1 TOP_TO_BOTTOM, 2 LEFT_TO_RIGHT, 3 BOTTOM_TO_TOP, 4 RIGHT_TO_LEFT, 5 GLOBAL_SHUTTER.
    pose_timestamp : float
        Seconds; the reference time (``t_h = 0``).
    R0 : (3, 3) float64
        Camera -> world rotation at ``pose_timestamp`` (linear part of ``pose @ extrinsic``).
    c0 : (3,) float64
        Camera position in the world at ``pose_timestamp``, metres.
    vehicle_R_cam, vehicle_t_cam : (3, 3), (3,) float64
        The extrinsic (camera -> vehicle).
    horizontal : bool
        Readout along the image's x (LEFT_TO_RIGHT, RIGHT_TO_LEFT).
    t_pose_offset : float
        ``pose_timestamp - t_pp`` (seconds), t_pp the capture time of the principal point.
    readout_time_factor : float
        ``k``: capture time - t_pp per unit of the undistorted normalised coordinate, seconds (signed).
    readout_time_factor_pixel : float
        The same per pixel of the image (``ImageToWorld`` uses it), seconds.
    vel_cam : (3,) float64
        Camera velocity in the world frame (m/s), the lever arm included.
    omega_cam : (3,) float64
        Angular velocity in the camera frame, rad/s.
    """

    intrinsic: np.ndarray
    width: int
    height: int
    direction: int
    pose_timestamp: float
    R0: np.ndarray
    c0: np.ndarray
    vehicle_R_cam: np.ndarray
    vehicle_t_cam: np.ndarray
    horizontal: bool = True
    t_pose_offset: float = 0.0
    readout_time_factor: float = 0.0
    readout_time_factor_pixel: float = 0.0
    vel_cam: np.ndarray = field(default_factory=lambda: np.zeros(3))
    omega_cam: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def rolling(self) -> bool:
        return self.direction != GLOBAL_SHUTTER

    @property
    def skew_omega_dcm(self) -> np.ndarray:
        """(3, 3) ``-[w_c]x R0^T``: the world -> camera rotation's rate of change."""
        return -matmul(_skew(self.omega_cam), self.R0.T)

    def cam_R_world(self, t_h: np.ndarray) -> np.ndarray:
        """(N, 3, 3) world -> camera 'rotation' at ``t_h`` (seconds after pose_timestamp), to first order:
        ``cam0_dcm_n + t_h * skew_omega_dcm`` = ``(I - t_h [w_c]x) R0^T``."""
        return self.R0.T[None] + np.asarray(t_h, dtype=np.float64)[:, None, None] * self.skew_omega_dcm[None]

    def cam_position(self, t_h: np.ndarray) -> np.ndarray:
        """(N, 3) camera position in the world at ``t_h``: ``c0 + t_h v_c``."""
        return self.c0[None] + np.asarray(t_h, dtype=np.float64)[:, None] * self.vel_cam[None]


def pixel_times(
    x: np.ndarray,
    y: np.ndarray,
    rolling_shutter_direction: int,
    width: int,
    height: int,
    shutter: float,
    trigger_time: float,
    readout_done_time: float,
) -> np.ndarray:
    """Capture time of image positions, ``GetPixelTimestamp``: ``trigger + shutter / 2 + readout * s``.

    Parameters
    ----------
    x, y : (N,) float64
        Waymo pixel coordinates (0 at the left / top edge of the image).
    rolling_shutter_direction : int
        1-4 (GLOBAL_SHUTTER: ``trigger + shutter / 2`` everywhere, a convention of this module: the official
        model never asks).
    width, height : int
    shutter, trigger_time, readout_done_time : float
        Seconds; ``readout = readout_done - trigger - shutter``.

    Returns
    -------
    (N,) float64, seconds (same origin as ``trigger_time``).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    readout = readout_done_time - trigger_time - shutter
    base = trigger_time + 0.5 * shutter
    d = int(rolling_shutter_direction)
    if d == TOP_TO_BOTTOM:
        return base + readout / height * y
    if d == BOTTOM_TO_TOP:
        return base + readout / height * (height - y)
    if d == LEFT_TO_RIGHT:
        return base + readout / width * x
    if d == RIGHT_TO_LEFT:
        return base + readout / width * (width - x)
    if d == GLOBAL_SHUTTER:
        return np.full(np.broadcast(x, y).shape, base)
    raise ValueError(f"unknown rolling shutter direction {rolling_shutter_direction}")


def _undistort(intrinsic: np.ndarray, u_nd: np.ndarray, v_nd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``IterateUndistortion``: 20 fixed-point steps at most, each point stopping once its step is below
    ``1e-12 / (f_u^2 + f_v^2)`` (squared, normalised units)."""
    f_u, f_v, _, _, k1, k2, p1, p2, k3 = (float(v) for v in intrinsic)
    if not (f_u > 0 and f_v > 0):
        raise ValueError("the focal lengths must be positive")
    u_nd = np.asarray(u_nd, dtype=np.float64)
    v_nd = np.asarray(v_nd, dtype=np.float64)
    u, v = u_nd.copy(), v_nd.copy()
    min_delta2 = 1e-12 / (f_u * f_u + f_v * f_v)
    active = np.ones(u.shape, dtype=bool)
    for _ in range(_UNDISTORT_ITERATIONS):
        if not active.any():
            break
        ua, va = u[active], v[active]
        r2 = ua * ua + va * va
        r4 = r2 * r2
        r6 = r4 * r2
        rd = 1.0 + r2 * k1 + r4 * k2 + r6 * k3
        u_tan = 2.0 * p1 * ua * va + p2 * (r2 + 2.0 * ua * ua)
        v_tan = 2.0 * p2 * ua * va + p1 * (r2 + 2.0 * va * va)
        un = (u_nd[active] - u_tan) / rd
        vn = (v_nd[active] - v_tan) / rd
        du, dv = un - ua, vn - va
        u[active], v[active] = un, vn
        idx = np.flatnonzero(active)
        active[idx[du * du + dv * dv < min_delta2]] = False
    return u, v


def image_to_direction(intrinsic: np.ndarray, u_d: np.ndarray, v_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RAW-image pixels -> undistorted normalised coordinates, ``ImageToDirection``.

    Parameters
    ----------
    intrinsic : (9,) float64
    u_d, v_d : (N,) float64
        Waymo pixel coordinates.

    Returns
    -------
    u_n, v_n : (N,) float64
        ``-y_c / x_c`` and ``-z_c / x_c`` of the ray (Waymo camera frame).
    """
    f_u, f_v, c_u, c_v = (float(v) for v in intrinsic[:4])
    u_d = np.asarray(u_d, dtype=np.float64)
    v_d = np.asarray(v_d, dtype=np.float64)
    return _undistort(intrinsic, (u_d - c_u) / f_u, (v_d - c_v) / f_v)


def direction_to_image(
    intrinsic: np.ndarray, width: int, height: int, u_n: np.ndarray, v_n: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undistorted normalised coordinates -> RAW-image pixels, ``DirectionToImage``.

    Parameters
    ----------
    intrinsic : (9,) float64
    width, height : int
    u_n, v_n : (N,) float64

    Returns
    -------
    u_d, v_d : (N,) float64
        Waymo pixel coordinates. Where the radial factor ``1 + k1 r^2 + k2 r^4 + k3 r^6`` is outside
        [0.8, 1.2]: the ray's direction at ``hypot(W, H)`` pixels from the principal point.
    ok : (N,) bool
        The radial factor is within [0.8, 1.2].
    """
    f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3 = (float(v) for v in intrinsic)
    u_n = np.asarray(u_n, dtype=np.float64)
    v_n = np.asarray(v_n, dtype=np.float64)
    r2 = u_n * u_n + v_n * v_n
    r4 = r2 * r2
    r6 = r4 * r2
    r_d = 1.0 + k1 * r2 + k2 * r4 + k3 * r6
    ok = (r_d >= _MIN_RADIAL) & (r_d <= _MAX_RADIAL)
    u_nd = u_n * r_d + 2.0 * p1 * u_n * v_n + p2 * (r2 + 2.0 * u_n * u_n)
    v_nd = v_n * r_d + p1 * (r2 + 2.0 * v_n * v_n) + 2.0 * p2 * u_n * v_n
    u_d = u_nd * f_u + c_u
    v_d = v_nd * f_v + c_v
    if not ok.all():
        bad = ~ok
        clip = float(hypot(width, height))
        with np.errstate(divide="ignore", invalid="ignore"):
            rcp = 1.0 / np.sqrt(r2[bad])
        u_d[bad] = u_n[bad] * rcp * clip + c_u
        v_d[bad] = v_n[bad] * rcp * clip + c_v
    return u_d, v_d, ok


def _in_image(u: np.ndarray, v: np.ndarray, width: int, height: int) -> np.ndarray:
    return (u >= 0.0) & (u < float(width)) & (v >= 0.0) & (v < float(height))


def camera_to_image(
    points_cam: np.ndarray, intrinsic: np.ndarray, width: int, height: int, check_visible: bool = True
) -> np.ndarray:
    """The one-pose projection of camera-frame points, ``CameraToImageWithDepth``.

    Parameters
    ----------
    points_cam : (N, 3) float64
        Waymo camera frame (x forward, y left, z up), metres.
    intrinsic : (9,) float64
    width, height : int
    check_visible : bool
        Also require the pixel inside the image (``0 <= u < W``, ``0 <= v < H``).

    Returns
    -------
    (N, 3) float64
        u, v (Waymo pixel coordinates; -1, -1 behind the camera) and ok (1.0 / 0.0): in front (x > 0), the
        radial distortion within bounds, and with ``check_visible`` inside the image.
    """
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    out = np.full((len(p), 3), -1.0)
    out[:, 2] = 0.0
    front = p[:, 0] > 0.0
    if front.any():
        pf = p[front]
        u_d, v_d, ok = direction_to_image(intrinsic, width, height, -pf[:, 1] / pf[:, 0], -pf[:, 2] / pf[:, 0])
        if check_visible:
            ok &= _in_image(u_d, v_d, width, height)
        out[front, 0], out[front, 1], out[front, 2] = u_d, v_d, ok
    return out


def prepare_projection(
    intrinsic: np.ndarray,
    extrinsic: np.ndarray,
    width: int,
    height: int,
    rolling_shutter_direction: int,
    pose: np.ndarray,
    velocity: np.ndarray,
    pose_timestamp: float,
    shutter: float,
    trigger_time: float,
    readout_done_time: float,
) -> CameraModel:
    """``CameraModel::PrepareProjection``: the per-image state of the model.

    Parameters
    ----------
    intrinsic : (9,) float64
        ``CameraCalibration.intrinsic``: f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3.
    extrinsic : (4, 4) float64
        Camera -> vehicle (``CameraCalibration.extrinsic``); only the top 3 rows are read.
    width, height : int
        Pixels.
    rolling_shutter_direction : int
        1 TOP_TO_BOTTOM, 2 LEFT_TO_RIGHT, 3 BOTTOM_TO_TOP, 4 RIGHT_TO_LEFT, 5 GLOBAL_SHUTTER.
    pose : (4, 4) float64
        Vehicle -> world at ``pose_timestamp`` (``CameraImage.pose``).
    velocity : (6,) float64
        v_x, v_y, v_z (m/s, world frame; rounded to float32 as the op does), w_x, w_y, w_z (rad/s, vehicle
        frame, as ``camera_model.cc`` reads them).
    pose_timestamp, shutter, trigger_time, readout_done_time : float
        Seconds (``CameraImage``).

    Returns
    -------
    CameraModel
    """
    d = int(rolling_shutter_direction)
    if d not in (TOP_TO_BOTTOM, LEFT_TO_RIGHT, BOTTOM_TO_TOP, RIGHT_TO_LEFT, GLOBAL_SHUTTER):
        raise ValueError(f"unknown rolling shutter direction {rolling_shutter_direction} (the official op aborts)")
    intrinsic = np.asarray(intrinsic, dtype=np.float64).reshape(9)
    E = np.asarray(extrinsic, dtype=np.float64).reshape(4, 4)
    P = np.asarray(pose, dtype=np.float64).reshape(4, 4)
    vel = np.asarray(velocity, dtype=np.float64).reshape(6)
    R_e, t_e = E[:3, :3], E[:3, 3]
    R_p, t_p = P[:3, :3], P[:3, 3]
    R0 = matmul(R_p, R_e)
    c0 = matmul(R_p, t_e) + t_p
    common = dict(
        intrinsic=intrinsic,
        width=int(width),
        height=int(height),
        direction=d,
        pose_timestamp=float(pose_timestamp),
        R0=R0,
        c0=c0,
        vehicle_R_cam=R_e.copy(),
        vehicle_t_cam=t_e.copy(),
    )
    if d == GLOBAL_SHUTTER:
        return CameraModel(**common)
    if not np.isfinite(vel).all():
        raise ValueError("the velocity is not finite (a v2 frame without one?): the rolling shutter needs it")
    readout = readout_done_time - trigger_time - shutter
    c_u, c_v = float(intrinsic[2]), float(intrinsic[3])
    t_pp = float(pixel_times(c_u, c_v, d, width, height, shutter, trigger_time, readout_done_time))
    horizontal = d in (LEFT_TO_RIGHT, RIGHT_TO_LEFT)
    if horizontal:
        (u0, u1), _ = image_to_direction(intrinsic, np.array([0.0, float(width)]), np.full(2, 0.5 * height))
        normalized_range, pixel_range = u1 - u0, float(width)
    else:
        _, (v0, v1) = image_to_direction(intrinsic, np.full(2, 0.5 * width), np.array([0.0, float(height)]))
        normalized_range, pixel_range = v1 - v0, float(height)
    sign = -1.0 if d in (RIGHT_TO_LEFT, BOTTOM_TO_TOP) else 1.0
    v_world = vel[:3].astype(np.float32).astype(np.float64)  # Velocity.v_x is a float field
    w_vehicle = vel[3:]
    omega_world = matmul(R_p, w_vehicle)
    lever = matmul(R_p, t_e)
    return CameraModel(
        **common,
        horizontal=horizontal,
        t_pose_offset=float(pose_timestamp) - t_pp,
        readout_time_factor=sign * readout / normalized_range,
        readout_time_factor_pixel=sign * readout / pixel_range,
        vel_cam=v_world + matmul(_skew(omega_world), lever),
        omega_cam=matmul(R_e.T, w_vehicle),
    )


def _residual(model: CameraModel, p: np.ndarray, t_h: np.ndarray, jacobian: bool, exact: bool = False):
    """``ComputeDepthResidualAndJacobian`` for static points: camera-frame points, behind (``x_c <= 0``), the
    residual and (optionally) its derivative: the .cc's reduced form, or with ``exact`` the true one."""
    # (cam0_dcm_n + t_h skew_omega_dcm) (p - c0 - t_h v_c), without the (N, 3, 3) matrices
    d = p - model.cam_position(t_h)
    q = matmul(d, model.R0) + t_h[:, None] * matmul(d, model.skew_omega_dcm.T)
    behind = ~(q[:, 0] > 0.0)
    x = np.where(behind, 1.0, q[:, 0])
    s = -(q[:, 1] if model.horizontal else q[:, 2]) / x
    res = t_h - s * model.readout_time_factor + model.t_pose_offset
    if not jacobian:
        return q, behind, res, None
    # d q / d t_h = skew_omega_dcm d - A v_cam; the .cc replaces the first term by -[w_c]x q (equal to first
    # order) and, in d s / d t_h = -(s x' + y') / x (horizontal; z' vertical), flips the sign of s x': its
    # Newton steps converge linearly (by ~0.1-0.2 a step at the image's sides), not quadratically.
    jl = -matmul(model.R0.T, model.vel_cam)[None] - t_h[:, None] * matmul(model.skew_omega_dcm, model.vel_cam)[None]
    if exact:
        jl += matmul(d, model.skew_omega_dcm.T)
    else:
        jl -= matmul(q, _skew(model.omega_cam).T)
    comp = jl[:, 1] if model.horizontal else jl[:, 2]
    if exact:
        jac = 1.0 + model.readout_time_factor / x * (s * jl[:, 0] + comp)
    else:
        jac = 1.0 - model.readout_time_factor / x * (s * jl[:, 0] - comp)
    return q, behind, res, jac


@numba.njit(cache=True, nogil=True)
def _newton_kernel(
    p, R0, c0, vel, S, W, horizontal, k, offset, threshold, iterations, max_final, t_h, behind, valid
):  # pragma: no cover
    """The op's Newton solve (:func:`_residual`'s reduced form), point by point: what :func:`_solve` does with
    arrays, in one pass without temporaries. Fills ``t_h``, ``behind`` (at a Newton step) and ``valid`` (not
    behind, converged to ``max_final``, and in front of the camera at the solution: what :func:`capture_times`
    needs, without a second pass in numpy); returns the residuals."""
    n = p.shape[0]
    residual = np.empty(n)
    a0 = -(R0[0, 0] * vel[0] + R0[1, 0] * vel[1] + R0[2, 0] * vel[2])  # -(R0^T v)
    a1 = -(R0[0, 1] * vel[0] + R0[1, 1] * vel[1] + R0[2, 1] * vel[2])
    a2 = -(R0[0, 2] * vel[0] + R0[1, 2] * vel[1] + R0[2, 2] * vel[2])
    b0 = -(S[0, 0] * vel[0] + S[0, 1] * vel[1] + S[0, 2] * vel[2])  # -(S v)
    b1 = -(S[1, 0] * vel[0] + S[1, 1] * vel[1] + S[1, 2] * vel[2])
    b2 = -(S[2, 0] * vel[0] + S[2, 1] * vel[1] + S[2, 2] * vel[2])
    for i in range(n):
        t = 0.0
        r = 2.0 * threshold
        behind[i] = False
        for _ in range(iterations):
            if abs(r) <= threshold:
                break
            d0 = p[i, 0] - (c0[0] + t * vel[0])
            d1 = p[i, 1] - (c0[1] + t * vel[1])
            d2 = p[i, 2] - (c0[2] + t * vel[2])
            q0 = d0 * R0[0, 0] + d1 * R0[1, 0] + d2 * R0[2, 0] + t * (d0 * S[0, 0] + d1 * S[0, 1] + d2 * S[0, 2])
            q1 = d0 * R0[0, 1] + d1 * R0[1, 1] + d2 * R0[2, 1] + t * (d0 * S[1, 0] + d1 * S[1, 1] + d2 * S[1, 2])
            q2 = d0 * R0[0, 2] + d1 * R0[1, 2] + d2 * R0[2, 2] + t * (d0 * S[2, 0] + d1 * S[2, 1] + d2 * S[2, 2])
            if not q0 > 0.0:
                behind[i] = True
                break
            sn = -(q1 if horizontal else q2) / q0
            r = t - sn * k + offset
            j0 = a0 + t * b0 - (q0 * W[0, 0] + q1 * W[0, 1] + q2 * W[0, 2])
            j1 = a1 + t * b1 - (q0 * W[1, 0] + q1 * W[1, 1] + q2 * W[1, 2])
            j2 = a2 + t * b2 - (q0 * W[2, 0] + q1 * W[2, 1] + q2 * W[2, 2])
            comp = j1 if horizontal else j2
            jac = 1.0 - k / q0 * (sn * j0 - comp)
            t = t - r / jac
        t_h[i] = t
        residual[i] = r
        valid[i] = False
        if not behind[i] and abs(r) <= max_final:
            d0 = p[i, 0] - (c0[0] + t * vel[0])
            d1 = p[i, 1] - (c0[1] + t * vel[1])
            d2 = p[i, 2] - (c0[2] + t * vel[2])
            q0 = d0 * R0[0, 0] + d1 * R0[1, 0] + d2 * R0[2, 0] + t * (d0 * S[0, 0] + d1 * S[0, 1] + d2 * S[0, 2])
            valid[i] = q0 > 0.0
    return residual


@dataclass(frozen=True)
class _Solution:
    t_h: np.ndarray  # (N,) seconds after pose_timestamp, NaN where invalid before the projection
    q: np.ndarray  # (N, 3) camera-frame point at t_h (NaN where t_h is)
    uv: np.ndarray  # (N, 3) the op's output with check_image_bounds = check_visible


def _compiled_newton(model: CameraModel, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_newton_kernel` on (N, 3) float64 world points: (t_h, behind, residual, valid), each (N,)."""
    n = len(p)
    t_h, behind, valid = np.zeros(n), np.zeros(n, dtype=np.bool_), np.empty(n, dtype=np.bool_)
    residual = _newton_kernel(
        np.ascontiguousarray(p), model.R0, model.c0, np.asarray(model.vel_cam, dtype=np.float64),
        np.ascontiguousarray(model.skew_omega_dcm), np.ascontiguousarray(_skew(model.omega_cam)),
        bool(model.horizontal), float(model.readout_time_factor), float(model.t_pose_offset),
        _NEWTON_THRESHOLD, _NEWTON_ITERATIONS, _MAX_FINAL_RESIDUAL, t_h, behind, valid,
    )  # fmt: skip
    return t_h, behind, residual, valid


def _solve(
    model: CameraModel, points_world: np.ndarray, check_visible: bool, exact: bool = False, project: bool = True
) -> _Solution:
    p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    n = len(p)
    t_h = np.zeros(n)
    q = np.full((n, 3), np.nan)
    out = np.zeros((n, 3))
    if not model.rolling:
        q = matmul(p, model.R0) + (-matmul(model.R0.T, model.c0))[None]  # Eigen's Isometry inverse: R^T p - R^T c
        uv = camera_to_image(q, model.intrinsic, model.width, model.height, check_visible)
        behind = ~(q[:, 0] > 0.0)
        q[behind] = np.nan
        return _Solution(np.where(behind, np.nan, t_h), q, uv)
    threshold, iterations = (_EXACT_THRESHOLD, _EXACT_ITERATIONS) if exact else (_NEWTON_THRESHOLD, _NEWTON_ITERATIONS)
    residual = np.full(n, 2.0 * threshold)
    alive = np.ones(n, dtype=bool)
    behind_any = np.zeros(n, dtype=bool)
    if not exact:  # the op's solve, compiled (the same operations; the array version below for exact=True)
        t_h, behind_any, residual, _ = _compiled_newton(model, p)
        alive &= ~behind_any
        iterations = 0
    for _ in range(iterations):
        idx = np.flatnonzero(alive & (np.abs(residual) > threshold))
        if len(idx) == 0:
            break
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            _, behind, res, jac = _residual(model, p[idx], t_h[idx], jacobian=True, exact=exact)
            behind_any[idx[behind]] = True
            alive[idx[behind]] = False
            keep = idx[~behind]
            residual[keep] = res[~behind]
            t_h[keep] = t_h[keep] - res[~behind] / jac[~behind]
    diverged = alive & (np.abs(residual) > (_EXACT_MAX_FINAL_RESIDUAL if exact else _MAX_FINAL_RESIDUAL))
    alive &= ~diverged  # the op leaves u_d = v_d = 0 there
    idx = np.flatnonzero(alive)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        qa, behind, _, _ = _residual(model, p[idx], t_h[idx], jacobian=False)
    behind_any[idx[behind]] = True
    idx, qa = idx[~behind], qa[~behind]
    q[idx] = qa
    out[behind_any, :2] = -1.0
    if len(idx) and project:  # capture_times needs no pixel
        u_d, v_d, ok = direction_to_image(
            model.intrinsic, model.width, model.height, -qa[:, 1] / qa[:, 0], -qa[:, 2] / qa[:, 0]
        )
        if check_visible:
            ok &= _in_image(u_d, v_d, model.width, model.height)
        out[idx, 0], out[idx, 1], out[idx, 2] = u_d, v_d, ok
    t_h = np.where(np.isnan(q[:, 0]), np.nan, t_h)
    return _Solution(t_h, q, out)


def _model(args: tuple, kwargs: dict) -> CameraModel:
    if len(args) == 1 and not kwargs and isinstance(args[0], CameraModel):
        return args[0]
    return prepare_projection(*args, **kwargs)


def world_to_image(
    points_world: np.ndarray, *camera, check_visible: bool = True, exact: bool = False, **camera_kw
) -> np.ndarray:
    """Project world points into the RAW image with the rolling-shutter model, as the official op does.

    Parameters
    ----------
    points_world : (N, 3) float64
        World frame, metres (static points).
    *camera, **camera_kw
        Either a :class:`CameraModel`, or the arguments of :func:`prepare_projection`: ``intrinsic, extrinsic,
        width, height, rolling_shutter_direction, pose, velocity, pose_timestamp, shutter, trigger_time,
        readout_done_time`` (``camera_model_inputs(calib, image)`` makes them from the project's dataclasses).
    check_visible : bool
        Also require the pixel inside the image. The op calls the model with ``check_image_bounds=false``: pass
        False to get its output exactly.
    exact : bool
        False (default): the op's solve (4 Newton steps at most with its approximate derivative, stopping at
        ``|f| <= 1e-5`` s), so the result is the op's. True: Newton with the true derivative to ``|f| <= 1e-12``
        s (20 steps at most; invalid, as diverged, if ``|f| > 1e-9`` s then), the model's exact fixed point:
        differs from the op for points within a few metres of a moving camera (module docstring).

    Returns
    -------
    (N, 3) float64
        u, v (Waymo pixel coordinates of the RAW image) and ok (1.0 / 0.0): -1, -1, 0 behind the camera at any
        Newton step, 0, 0, 0 if the capture-time solve diverged (residual > 0.1 s), 0 where the radial
        distortion is out of bounds (or, with ``check_visible``, outside the image).
    """
    return _solve(_model(camera, camera_kw), points_world, check_visible, exact).uv


def capture_times(points_world: np.ndarray, *camera, exact: bool = False, **camera_kw) -> np.ndarray:
    """When the rolling shutter captures each world point (the Newton solution of the official model).

    Parameters
    ----------
    points_world : (N, 3) float64
        World frame, metres.
    *camera, **camera_kw
        As :func:`world_to_image`.
    exact : bool
        As :func:`world_to_image`.

    Returns
    -------
    (N,) float64
        Seconds after ``pose_timestamp`` (``t_h``); 0 for GLOBAL_SHUTTER; NaN where the op gives no projection
        (behind the camera, diverged). Absolute time: ``pose_timestamp + t_h``.
    """
    model = _model(camera, camera_kw)
    if model.rolling and not exact:  # the kernel decides validity itself: no camera-frame point is made
        t_h, _, _, valid = _compiled_newton(model, np.asarray(points_world, dtype=np.float64).reshape(-1, 3))
        return np.where(valid, t_h, np.nan)
    return _solve(model, points_world, False, exact, project=False).t_h


def camera_points_at_capture(
    points_world: np.ndarray, *camera, check_visible: bool = True, exact: bool = False, **camera_kw
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each point where it is relative to the camera at its own capture time, in the REFERENCE camera frame.

    The reference pose is the camera at ``pose_timestamp`` (``pose @ extrinsic``). The point is static in the
    world; the camera moves between ``pose_timestamp`` and the point's capture time ``t_h``; so in the
    reference frame the point is displaced by the inverse of that motion: ``q = (I - t_h [w_c]x) R0^T (p - c0 -
    t_h v_c)`` (the model's first-order pose). The one-pose projection of ``q`` (:func:`camera_to_image`) is
    the official rolling-shutter projection (the same floating-point operations: equal bit for bit but for
    the matrix product's rounding); after undistortion, the pinhole ``K`` of the undistorted image gives it.

    Parameters
    ----------
    points_world : (N, 3) float64
        World frame, metres.
    *camera, **camera_kw
        As :func:`world_to_image`.
    check_visible : bool
        As :func:`world_to_image`, for ``ok``.
    exact : bool
        As :func:`world_to_image`.

    Returns
    -------
    points_cam : (N, 3) float64
        Waymo camera frame of the reference pose (x forward, y left, z up), metres; NaN where the op gives no
        projection (behind the camera at a Newton step, diverged). OpenCV camera frame:
        ``frame.WAYMO_CAM_TO_OPENCV[:3, :3] @ q``.
    t_h : (N,) float64
        Capture time, seconds after ``pose_timestamp`` (NaN as above).
    ok : (N,) bool
        The op's validity (with ``check_visible``: and inside the image).
    """
    sol = _solve(_model(camera, camera_kw), points_world, check_visible, exact)
    return sol.q, sol.t_h, sol.uv[:, 2] > 0


def image_to_world(uvd: np.ndarray, *camera, **camera_kw) -> np.ndarray:
    """RAW-image pixels and depths -> world points, ``CameraModel::ImageToWorld`` (the op ``image_to_world``).

    The pixel's capture time is its column's (row's) time, ``k_pixel (u_d - c_u) - t_pose_offset`` after
    ``pose_timestamp`` (:func:`pixel_times`), not the normalised-coordinate time WorldToImage solves for: the
    two models are inverse to each other only up to the lens distortion's effect on the time.

    Parameters
    ----------
    uvd : (N, 3) float64
        u_d, v_d (Waymo pixel coordinates), depth (camera-frame x, metres).
    *camera, **camera_kw
        As :func:`world_to_image`.

    Returns
    -------
    (N, 3) float64, world frame, metres.
    """
    model = _model(camera, camera_kw)
    uvd = np.asarray(uvd, dtype=np.float64).reshape(-1, 3)
    u_n, v_n = image_to_direction(model.intrinsic, uvd[:, 0], uvd[:, 1])
    depth = uvd[:, 2]
    q = np.stack([depth, -u_n * depth, -v_n * depth], axis=1)
    if not model.rolling:
        return matmul(q, model.R0.T) + model.c0[None]
    c_u, c_v = model.intrinsic[2], model.intrinsic[3]
    spacing = uvd[:, 0] - c_u if model.horizontal else uvd[:, 1] - c_v
    t_h = model.readout_time_factor_pixel * spacing - model.t_pose_offset
    A = model.cam_R_world(t_h)
    return matmul(q[:, None, :], A)[:, 0, :] + model.cam_position(t_h)


def camera_model_inputs(calib, image) -> dict:
    """The arguments of :func:`prepare_projection` from a ``model.CameraCalibration`` and a ``model.CameraImage``.

    Returns
    -------
    dict
        ``intrinsic, extrinsic, width, height, rolling_shutter_direction, pose, velocity, pose_timestamp,
        shutter, trigger_time, readout_done_time``.
    """
    return dict(
        intrinsic=np.asarray(calib.intrinsic, dtype=np.float64),
        extrinsic=np.asarray(calib.extrinsic, dtype=np.float64),
        width=int(calib.width),
        height=int(calib.height),
        rolling_shutter_direction=int(calib.rolling_shutter_direction),
        pose=np.asarray(image.pose, dtype=np.float64),
        velocity=np.asarray(image.velocity, dtype=np.float64),
        pose_timestamp=float(image.pose_timestamp),
        shutter=float(image.shutter),
        trigger_time=float(image.camera_trigger_time),
        readout_done_time=float(image.camera_readout_done_time),
    )
