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

import numpy as np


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
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(capture_time, dtype=np.float64).reshape(-1, 1)
    c = np.asarray(camera_centre, dtype=np.float64).reshape(1, 3)
    u = np.asarray(velocity, dtype=np.float64).reshape(1, 3)
    w = np.asarray(angular_velocity, dtype=np.float64).reshape(3)
    tu = t * u
    return p - tu - t * np.cross(w[None, :], p - c - tu)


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
    return R @ np.asarray(velocity_cam, dtype=np.float64), R @ np.asarray(angular_velocity_cam, dtype=np.float64)
