"""Points where a moving rolling-shutter camera sees them: each displaced by the camera's motion to its capture.

A rolling-shutter camera reads its image out line by line while it moves: a static point is seen from where
the camera was at the point's own capture time ``t``, not from the reference pose the sample's ``K`` and
``cam_to_frame`` describe. To first order in ``t`` (the camera model of the Waymo Open Dataset,
``camera_model.cc``) the camera has moved by ``t u`` and turned by ``t [w]x``; the point, relative to it, is

    q = (I - t [w]x) (p - c - t u) + c  =  p - t u - t w x (p - c - t u)

in the sample frame, with ``p`` the point, ``c`` the camera centre at the reference time, ``u`` the camera's
velocity and ``w`` its angular velocity, all in the sample frame. The pinhole projection of ``q`` with the
sample's ``K`` and ``cam_to_frame`` is where the image shows ``p``, and its depth is the depth at capture.
A flip mirrors ``q`` like any point, a crop or resize changes only ``K``: the image labels made from ``q``
commute with the augmentations as those made from ``p`` do.
"""

from __future__ import annotations

import numba
import numpy as np

from occdata.geometry.fixed_order import matmul


def points_at_capture(
    points: np.ndarray,
    capture_time: np.ndarray,
    camera_centre: np.ndarray,
    velocity: np.ndarray,
    angular_velocity: np.ndarray,
) -> np.ndarray:
    """Each point as the camera sees it at its capture time, in the reference frame.

    Parameters
    ----------
    points : (N, 3) float64
        Static points ``p``, sample frame, metres.
    capture_time : (N,) float
        Seconds after the reference time at which the camera captured each point; NaN for points it does not
        see (their rows of the result are NaN).
    camera_centre : (3,) float64
        The camera's centre at the reference time, sample frame (``cam_to_frame[:3, 3]``).
    velocity, angular_velocity : (3,) float64
        The camera's velocity (m/s) and angular velocity (rad/s), sample frame.

    Returns
    -------
    (N, 3) float64, sample frame, metres: ``p - t u - t w x (p - c - t u)``, written so that ``t = 0`` or a
    camera at rest gives ``p`` bit for bit.
    """
    p = np.asarray(points).reshape(-1, 3)
    if p.dtype not in (np.float32, np.float64):
        p = p.astype(np.float64)
    t = np.asarray(capture_time).reshape(-1)
    if len(t) != len(p):
        raise ValueError(f"capture_time must have one time per point ({len(p)}), got {len(t)}")
    out = np.empty((len(p), 3), dtype=np.float64)
    _points_at_capture_kernel(
        p,
        t,
        np.asarray(camera_centre, dtype=np.float64).reshape(3),
        np.asarray(velocity, dtype=np.float64).reshape(3),
        np.asarray(angular_velocity, dtype=np.float64).reshape(3),
        out,
    )
    return out


@numba.njit(cache=True, nogil=True)
def _points_at_capture_kernel(p, t, c, u, w, out):  # pragma: no cover - compiled
    # One pass instead of numpy's (N, 3) temporaries (it runs on every seen point of a sample, for each of five
    # cameras); the operations and their order are numpy's ``p - tu - t * np.cross(w, p - c - tu)``, which
    # the tests keep as the reference, bit for bit (no fused multiply-add without fastmath).
    for k in range(p.shape[0]):
        tk = np.float64(t[k])
        p0, p1, p2 = np.float64(p[k, 0]), np.float64(p[k, 1]), np.float64(p[k, 2])
        tu0, tu1, tu2 = tk * u[0], tk * u[1], tk * u[2]
        b0, b1, b2 = p0 - c[0] - tu0, p1 - c[1] - tu1, p2 - c[2] - tu2
        out[k, 0] = p0 - tu0 - tk * (w[1] * b2 - w[2] * b1)
        out[k, 1] = p1 - tu1 - tk * (w[2] * b0 - w[0] * b2)
        out[k, 2] = p2 - tu2 - tk * (w[0] * b1 - w[1] * b0)


def camera_motion_in_frame(
    cam_to_frame_rotation: np.ndarray, velocity_cam: np.ndarray, angular_velocity_cam: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A camera's velocity and angular velocity, given in its own axes, in the sample frame's axes.

    Parameters
    ----------
    cam_to_frame_rotation : (3, 3) float64
        Rotation from the camera's axes (as the velocities are given) to the sample frame's.
    velocity_cam, angular_velocity_cam : (3,) float64
        m/s and rad/s in the camera's axes.

    Returns
    -------
    (velocity, angular_velocity), each (3,) float64 in the sample frame (a proper rotation maps ``[w]x`` to
    ``[R w]x``, so the motion's form is kept).
    """
    R = np.asarray(cam_to_frame_rotation, dtype=np.float64)
    return matmul(R, velocity_cam), matmul(R, angular_velocity_cam)
