"""nuScenes' pose chain and a camera sample's frame (occdata.geometry.nuscenes_frame), against the chain applied
step by step from nuScenes' records, and against rotations whose action is known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from occdata.geometry import box_corners, transform_points
from occdata.geometry.nuscenes_frame import annotation_boxes, camera_sample_geometry
from occdata.geometry.quaternion import pose_from_quaternion as pose_matrix
from occdata.geometry.quaternion import quaternion_to_matrix as quaternion_rotation


def about(axis: str, angle: float) -> np.ndarray:
    """The quaternion (w, x, y, z) of a rotation by ``angle`` about a coordinate axis."""
    q = np.zeros(4)
    q[0] = math.cos(angle / 2)
    q[1 + "xyz".index(axis)] = math.sin(angle / 2)
    return q


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (w, x, y, z) quaternions (the rotation b, then a)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v rotated by q as q v q* (the quaternion sandwich, independent of the matrix form)."""
    conj = q * np.array([1, -1, -1, -1]) / np.dot(q, q)
    return multiply(multiply(q, np.concatenate([[0.0], v])), conj)[1:]


def test_quaternion_rotations_act_as_the_quaternion_sandwich():
    np.testing.assert_array_equal(quaternion_rotation([1, 0, 0, 0]), np.eye(3))
    np.testing.assert_allclose(quaternion_rotation(about("z", math.pi / 2)) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.normal(size=4)
        R = quaternion_rotation(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-13)
        v = rng.normal(size=3)
        np.testing.assert_allclose(R @ v, rotate(q, v), atol=1e-13)
        np.testing.assert_array_equal(quaternion_rotation(-q), R)  # q and -q are one rotation
        np.testing.assert_allclose(quaternion_rotation(3 * q), R, atol=1e-15)  # normalised
    with pytest.raises(ValueError, match="quaternion"):
        quaternion_rotation([0, 0, 0, 0])
    with pytest.raises(ValueError, match="translation"):
        pose_matrix([0, np.nan, 0], [1, 0, 0, 0])


def _records(rng: np.random.Generator):
    """A CAM_FRONT-like and a LIDAR_TOP-like calibration, and the ego 1,200 m from the map's origin, moving 0.5 m
    and turning 0.02 rad between the LiDAR's and the camera's timestamps, pitched and rolled a little."""
    cam_q = multiply(about("z", -math.pi / 2), about("x", -math.pi / 2))  # camera axes: x right, y down, z forward
    cam_q = multiply(about("x", 0.01), cam_q)  # a small pitch of the mount
    camera_to_ego = pose_matrix([1.70, 0.01, 1.51], cam_q)
    lidar_to_ego = pose_matrix([0.94, 0.0, 1.84], about("z", -math.pi / 2 + 0.003))
    yaw = rng.uniform(-math.pi, math.pi)
    tilt = multiply(about("y", 0.015), about("x", -0.01))
    lidar_ego = pose_matrix([1200.3, 845.7, 0.2], multiply(about("z", yaw), tilt))
    camera_ego = pose_matrix(
        [1200.3 + 0.5 * math.cos(yaw), 845.7 + 0.5 * math.sin(yaw), 0.21], multiply(about("z", yaw + 0.02), tilt)
    )
    return camera_to_ego, camera_ego, lidar_to_ego, lidar_ego


@pytest.mark.parametrize("seed", range(4))
def test_lidar_points_reach_the_frame_through_the_global_frame(seed):
    rng = np.random.default_rng(seed)
    camera_to_ego, camera_ego, lidar_to_ego, lidar_ego = _records(rng)
    g = camera_sample_geometry(camera_to_ego, camera_ego, lidar_to_ego, lidar_ego)
    # points around the vehicle, given in the global frame, then read as each sensor would have them
    world = transform_points(lidar_ego, rng.uniform([-40, -40, -2], [40, 40, 3], size=(500, 3)))
    in_lidar = transform_points(np.linalg.inv(lidar_to_ego), transform_points(np.linalg.inv(lidar_ego), world))
    in_camera = transform_points(np.linalg.inv(camera_to_ego), transform_points(np.linalg.inv(camera_ego), world))
    via_lidar = transform_points(g.lidar_to_frame, in_lidar)
    via_camera = transform_points(g.cam_to_frame, in_camera)
    np.testing.assert_allclose(via_lidar, via_camera, rtol=0, atol=1e-9)
    np.testing.assert_allclose(transform_points(g.global_to_frame, world), via_camera, rtol=0, atol=1e-9)
    # skipping the global step (the ego poses taken equal) moves the points by the motion: it is not a rounding
    skipped = transform_points(g.cam_to_frame @ np.linalg.inv(camera_to_ego) @ lidar_to_ego, in_lidar)
    assert np.abs(skipped - via_camera).max() > 0.4


def test_the_frame_is_the_ego_at_the_camera_time_levelled_onto_the_cameras_vertical_plane():
    camera_to_ego, camera_ego, lidar_to_ego, lidar_ego = _records(np.random.default_rng(7))
    g = camera_sample_geometry(camera_to_ego, camera_ego, lidar_to_ego, lidar_ego)
    R = g.cam_to_frame[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    # the camera's vertical plane x_cam = 0 is the frame's y = 0 plane, and the frame's y is the camera's -x
    np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-15)
    # up: the ego's z (at the camera's time) made orthogonal to the camera's x axis (the mount's 0.01 rad roll
    # about the ego's x is what that removes)
    up_cam = np.linalg.inv(camera_to_ego)[:3, :3] @ [0, 0, 1]
    levelled = up_cam - up_cam[0] * np.array([1.0, 0, 0])
    np.testing.assert_allclose(R @ (levelled / np.linalg.norm(levelled)), [0, 0, 1], atol=1e-14)
    assert abs(up_cam[0]) == pytest.approx(math.sin(0.01), rel=1e-6)
    # the frame's origin is the ego origin moved along the camera's x onto its vertical plane: the ego origin
    # is then at the frame's x = 0, z = 0 (its own height), and y = minus its camera x (the mount's offset)
    ego_in_camera = np.linalg.inv(camera_to_ego)[:3, 3]
    origin = transform_points(g.cam_to_frame, ego_in_camera[None])[0]
    np.testing.assert_allclose(origin, [0.0, -ego_in_camera[0], 0.0], atol=1e-12)


def test_annotation_boxes_keep_centre_and_size_and_take_the_projected_heading():
    rng = np.random.default_rng(3)
    camera_to_ego, camera_ego, lidar_to_ego, lidar_ego = _records(rng)
    g = camera_sample_geometry(camera_to_ego, camera_ego, lidar_to_ego, lidar_ego)
    centres = transform_points(camera_ego, np.array([[12.0, 3.0, 0.8], [25.0, -6.0, 1.0]]))
    sizes = np.array([[1.9, 4.6, 1.7], [0.7, 0.8, 1.8]])  # w, l, h
    rotations = np.array([about("z", 0.4), about("z", -2.5)])
    boxes = annotation_boxes(centres, sizes, rotations, g.global_to_frame)
    np.testing.assert_allclose(boxes[:, :3], transform_points(g.global_to_frame, centres), atol=1e-12)
    np.testing.assert_array_equal(boxes[:, 3:6], sizes[:, [1, 0, 2]])
    for box, c, s, q in zip(boxes, centres, sizes, rotations, strict=True):
        local = np.array(
            [[sx * s[1] / 2, sy * s[0] / 2, sz * s[2] / 2] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)]
        )
        truth = transform_points(g.global_to_frame, local @ quaternion_rotation(q).T + c)
        ours = box_corners(box[None])[0]
        nearest = np.linalg.norm(ours[:, None] - truth[None], axis=2).min(axis=1)
        # the annotation stands along the global z, the frame along the ego's: the ego's tilt (under 0.02 rad)
        assert nearest.max() < 0.5 * np.linalg.norm(s) * 0.02
