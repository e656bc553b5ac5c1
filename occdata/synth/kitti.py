"""A synthetic KITTI 3D object dataset, in KITTI's exact file formats, with the truth it was made from.

Each frame is a simulated scene, cast analytically (ray-plane and ray-box intersections, nearest hit):

- **Calibration**: a realistic, slightly randomised KITTI calibration (P2 with f ~ 721.5 px, cx ~ 609.6,
  cy ~ 172.9, P2[:, 3] = K t with t ~ (0.06, 0, 0.003) m; R0_rect a rotation of ~0.5 deg; Tr_velo_to_cam
  the axes permutation x_velo = z_cam, y_velo = -x_cam, z_velo = -y_cam, tilted by ~0.5 deg, with the
  velodyne ~0.27 m behind and ~0.08 m above the camera). Every value is rounded to 7 significant digits, as
  KITTI's are, and the scene is built from the rounded values, so the written file is the exact truth.
- **Scene** (in the sample frame of ../shared/CONVENTIONS.md, which :func:`occdata.geometry.kitti_frame`
  derives from the calibration): a horizontal ground plane ~1.73 m below the velodyne; one or two walls
  (vertical rectangles standing on the ground: a side wall along the road, and either a second side wall or
  a wall across the road far ahead); 3 to 8 boxes (Car 60 %, Pedestrian 25 %, Cyclist 15 %, sizes drawn
  around KITTI's class means) standing on the ground in front of the camera, not overlapping each other nor
  the walls. Boxes are drawn in KITTI label space (location, dimensions, rotation_y rounded to 2 decimals,
  exactly what label_2 can hold), so the labels are exact, not rounded approximations of the truth.
- **LiDAR**: an HDL-64E-like pattern, 64 beams from +2.0 to -24.8 deg (32 upper beams to -8.33 deg at
  ~1/3 deg, 32 lower ones from -8.83 deg at ~1/2 deg) x 2000 azimuth steps over 360 deg, from the velodyne's
  origin; the nearest hit of each ray within 120 m is a point (misses are dropped). No range noise: a point
  lies on the surface it hit (to float32 precision). Reflectance depends on the surface and incidence.
- **Image**: image_2 (375 x 1242 RGB), each pixel centre's ray cast into the same scene from the camera's
  optical centre: sky gradient, textured ground and walls, boxes coloured by class and shaded per face.
- **Labels** (label_2): bbox = the projected box corners' 2D extent clipped to [0, W-1] x [0, H-1] and
  rounded outward to 0.01 px (so it contains the clipped corners exactly); truncated = 1 - (clipped bbox
  area) / (unclipped bbox area); occluded from the rendered object-id image: with f the fraction of the
  box's own silhouette (inside the image) that other surfaces hide, 0 if f <= 0.1, 1 if f <= 0.5, else 2;
  alpha = rotation_y - atan2(x, z) of the location. A box with fewer than 20 visible pixels gets no label
  line (it is still in the scene and in the LiDAR); one whose clipped bbox is under 15 px tall is a
  DontCare line (its bbox only), as KITTI marks objects too small to annotate.

Split (``test_frames`` T of ``frames`` N; T defaults to N // 3): global frame indices 0 .. N-T-1 are
``training/`` 000000, 000001, ... and N-T .. N-1 are ``testing/`` 000000, 000001, ... (KITTI numbers the two
folders separately). Training frames alternate train (even training index) / val (odd); trainval is all
of training; test is all of testing. ``frames=14999, test_frames=7518`` gives KITTI's 3741/3740/7481/7518.

Frame with global index i is drawn from ``numpy.random.default_rng(seed + i)`` alone, so any frame can be
regenerated on its own (:func:`generate_frame`) and the output does not depend on ``workers``.

Output (``out_dir``)::

    training/{image_2, velodyne, calib, label_2}/NNNNNN.*    testing/{image_2, velodyne, calib}/NNNNNN.*
    ImageSets/{train, val, trainval, test}.txt             (written last: a run that was cut short has none)
    truth/{training, testing}/NNNNNN.npz                    the scene, see :func:`truth_arrays`
    synth.json                                              generator parameters and split sizes

Frames are generated and written one at a time (bounded memory), in worker processes if ``workers > 1``.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numba
import numpy as np

from occdata.errors import OccDataError
from occdata.formats.kitti_files import (
    KittiObjects,
    write_calib,
    write_image_png,
    write_image_set,
    write_labels,
    write_velodyne,
)
from occdata.geometry import KittiCalibration, KittiFrame, box_corners, kitti_frame, wrap_angle
from occdata.geometry.rigid import invert

__all__ = [
    "BOX0",
    "GROUND",
    "IMAGE_SIZE",
    "SKY",
    "WALL0",
    "SynthFrame",
    "SynthSummary",
    "cast_rays",
    "generate_frame",
    "lidar_directions",
    "synthetic_calibration",
    "truth_arrays",
    "write_synthetic_kitti",
]

GENERATOR_VERSION = 1

IMAGE_SIZE = (375, 1242)
"""(H, W) of the rendered image_2, KITTI's most common size."""

# Surface ids of the object-id image and of the truth's per-point ``point_surface``.
SKY = -1
"""Nothing hit (sky, or beyond the LiDAR's range)."""
GROUND = 0
"""The ground plane."""
WALL0 = 1
"""Wall k has id WALL0 + k (k = 0, 1)."""
BOX0 = 8
"""Box m has id BOX0 + m."""

MAX_RANGE = 120.0
AZIMUTH_STEPS = 2000
MIN_VISIBLE_PIXELS = 20
DONTCARE_HEIGHT_PX = 15.0

# class -> (probability, mean h, w, l, std h, w, l): KITTI's training-set statistics, rounded
_CLASSES = {
    "Car": (0.60, (1.53, 1.63, 3.88), (0.14, 0.10, 0.43)),
    "Pedestrian": (0.25, (1.76, 0.66, 0.84), (0.11, 0.14, 0.23)),
    "Cyclist": (0.15, (1.74, 0.60, 1.76), (0.09, 0.12, 0.18)),
}
# per class: base RGB of the rendered box and base LiDAR reflectance
_CLASS_COLOUR = {"Car": (40, 90, 200), "Pedestrian": (220, 60, 60), "Cyclist": (230, 180, 40)}
_CLASS_REFLECTANCE = {"Car": 0.45, "Pedestrian": 0.3, "Cyclist": 0.35}


def lidar_directions(azimuth_offset: float = 0.0, azimuth_steps: int = AZIMUTH_STEPS) -> np.ndarray:
    """Unit ray directions of one HDL-64E-like sweep, in the velodyne frame (x forward, y left, z up).

    Returns
    -------
    (64 * azimuth_steps, 3) float64, beam-major (all azimuths of the top beam first). Inclinations: 32
    upper beams evenly from +2.0 to -8.33 deg, 32 lower beams evenly from -8.83 to -24.8 deg.
    """
    incl = np.deg2rad(np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.8, 32)]))
    az = azimuth_offset + np.arange(azimuth_steps) * (2 * np.pi / azimuth_steps)
    ce, se = np.cos(incl)[:, None], np.sin(incl)[:, None]
    d = np.stack([ce * np.cos(az)[None], ce * np.sin(az)[None], np.broadcast_to(se, (len(incl), len(az)))], axis=-1)
    return d.reshape(-1, 3)


# --------------------------------------------------------------------------------------------------------
# calibration


def _round_sig(a: np.ndarray, digits: int = 7) -> np.ndarray:
    """Round to ``digits`` significant digits through the decimal text, as KITTI's files hold them."""
    a = np.asarray(a, dtype=np.float64)
    return np.array([float(f"{v:.{digits - 1}e}") for v in a.reshape(-1)]).reshape(a.shape)


def _small_rotation(rng: np.random.Generator, sigma_deg: float) -> np.ndarray:
    axis_angle = rng.normal(0.0, np.deg2rad(sigma_deg), 3)
    R, _ = cv2.Rodrigues(axis_angle)
    return R


def synthetic_calibration(rng: np.random.Generator) -> KittiCalibration:
    """A realistic, randomised KITTI calibration, every value rounded to 7 significant digits.

    P_i = K [I | t_i] with K ~ [[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1]] (pixels);
    t_2 ~ (0.06, 0, 0.003) m (image_2), t_0 = 0, t_1 ~ (-0.54, 0, 0), t_3 ~ (-0.47, 0, 0.003).
    Tr_velo_to_cam: rotation = the axes permutation (x_velo forward = z_cam) times ~0.5 deg, translation
    (the velodyne origin in the reference camera) ~ (0, -0.08, -0.27) m.
    """
    f = 721.5377 + rng.normal(0, 1.0)
    K = np.array([[f, 0.0, 609.5593 + rng.normal(0, 1.0)], [0.0, f, 172.854 + rng.normal(0, 1.0)], [0, 0, 1]])
    t2 = np.array([0.06 + rng.normal(0, 0.002), rng.normal(0, 3e-4), 0.0027 + rng.normal(0, 1e-4)])
    t1 = np.array([-0.5372 + rng.normal(0, 0.002), 0.0, 0.0])
    t3 = np.array([-0.4706 + rng.normal(0, 0.002), rng.normal(0, 3e-4), 0.0033 + rng.normal(0, 1e-4)])

    def P(t):
        return np.hstack([K, (K @ t)[:, None]])

    R0 = _small_rotation(rng, 0.3)
    permutation = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # velo -> camera axes
    R_velo = _small_rotation(rng, 0.3) @ permutation
    t_velo = np.array([rng.normal(0, 0.01), -0.08 + rng.normal(0, 0.01), -0.27 + rng.normal(0, 0.01)])
    P0 = np.hstack([K, np.zeros((3, 1))])
    return KittiCalibration(
        P0=_round_sig(P0),
        P1=_round_sig(P(t1)),
        P2=_round_sig(P(t2)),
        P3=_round_sig(P(t3)),
        R0_rect=_round_sig(R0),
        Tr_velo_to_cam=_round_sig(np.hstack([R_velo, t_velo[:, None]])),
    )


# --------------------------------------------------------------------------------------------------------
# scene


@dataclass
class _Scene:
    ground_z: float  # the ground plane z = ground_z, sample frame
    ground_y_rect: float  # the same plane in the rectified camera: y = ground_y_rect
    wall_centre: np.ndarray  # (K, 2) x, y of the wall's base centre, sample frame
    wall_yaw: np.ndarray  # (K,) direction along the wall
    wall_length: np.ndarray  # (K,)
    wall_height: np.ndarray  # (K,)
    wall_colour: np.ndarray  # (K, 3) uint8-valued
    boxes: np.ndarray  # (M, 7) sample frame
    classes: list[str]
    location: np.ndarray  # (M, 3) label location (bottom centre), rectified camera
    hwl: np.ndarray  # (M, 3)
    rotation_y: np.ndarray  # (M,)
    box_colour: np.ndarray  # (M, 3)
    box_reflectance: np.ndarray  # (M,)

    @property
    def wall_normal(self) -> np.ndarray:
        """(K, 3) unit normals of the walls (horizontal), sample frame."""
        return np.stack([-np.sin(self.wall_yaw), np.cos(self.wall_yaw), np.zeros_like(self.wall_yaw)], axis=1)


def _make_walls(rng: np.random.Generator):
    """One or two walls: (centres (K, 2), yaws (K,), lengths (K,), heights (K,), colours (K, 3))."""
    side = rng.choice([-1.0, 1.0])
    centres, yaws, lengths = [], [], []
    # a side wall along the road (y = side * D), slightly skewed
    centres.append((rng.uniform(10, 50), side * rng.uniform(7, 20)))
    yaws.append(rng.normal(0, 0.04))
    lengths.append(rng.uniform(40, 120))
    if rng.random() < 0.6:
        if rng.random() < 0.5:  # the other side of the road
            centres.append((rng.uniform(10, 50), -side * rng.uniform(7, 20)))
            yaws.append(rng.normal(0, 0.04))
            lengths.append(rng.uniform(40, 120))
        else:  # across the road, far ahead
            centres.append((rng.uniform(50, 90), rng.uniform(-8, 8)))
            yaws.append(np.pi / 2 + rng.normal(0, 0.15))
            lengths.append(rng.uniform(20, 60))
    k = len(centres)
    colours = rng.uniform([120, 80, 60], [200, 160, 140], size=(k, 3))
    return (
        np.array(centres, dtype=np.float64),
        np.array(yaws, dtype=np.float64),
        np.array(lengths, dtype=np.float64),
        rng.uniform(1.5, 6.0, k),
        colours,
    )


def _make_scene(rng: np.random.Generator, geom: KittiFrame) -> _Scene:
    rect_to_frame = geom.rect_to_frame
    # the ground ~1.73 m below the velodyne (whose height is the frame's z = 0), given in the rectified
    # camera with 2 decimals so that label locations (bottom centres, y = ground) are exact
    t_z = rect_to_frame[2, 3]  # frame z of rect y = 0; frame z = -y_rect + t_z exactly
    ground_y_rect = round(t_z + 1.73 + rng.normal(0, 0.03), 2)
    ground_z = -ground_y_rect + t_z
    wall_centre, wall_yaw, wall_length, wall_height, wall_colour = _make_walls(rng)
    wall_n = np.stack([-np.sin(wall_yaw), np.cos(wall_yaw)], axis=1)
    # which side of each wall the sensor is on: boxes must be on that side
    sensor_side = np.sign(np.einsum("kj,kj->k", wall_n, geom.lidar_origin[None, :2] - wall_centre))
    frame_to_cam = invert(geom.cam_to_frame)

    names = list(_CLASSES)
    probs = np.array([_CLASSES[c][0] for c in names])
    n_boxes = int(rng.integers(3, 9))
    boxes, classes, locs, hwls, rys = [], [], [], [], []
    attempts = 0
    while len(boxes) < n_boxes and attempts < 200:
        attempts += 1
        cls = names[int(rng.choice(len(names), p=probs))]
        _, mean, std = _CLASSES[cls]
        hwl = np.round(np.clip(rng.normal(mean, std), np.array(mean) * 0.6, np.array(mean) * 1.5), 2)
        depth = 4.0 + 71.0 * rng.random() ** 1.3  # more near objects than far ones
        x = rng.uniform(-1.0, 1.0) * depth * math.tan(math.radians(48))  # a little wider than the image
        if cls == "Car" and rng.random() < 0.7:  # cars mostly along the road
            ry = rng.choice([-np.pi / 2, np.pi / 2]) + rng.normal(0, 0.15)
        else:
            ry = rng.uniform(-np.pi, np.pi)
        ry = float(np.clip(round(float(wrap_angle(ry)), 2), -3.14, 3.14))
        loc = np.array([round(x, 2), ground_y_rect, round(depth, 2)])
        h, w, l = hwl
        centre = rect_to_frame[:3, :3] @ (loc - (0.0, h / 2, 0.0)) + rect_to_frame[:3, 3]
        # the frame is the rectified camera's axes permuted (x = z_rect, y = -x_rect, z = -y_rect): the
        # heading (cos ry, 0, -sin ry) of the camera is (-sin ry, -cos ry, 0), so yaw = -ry - pi/2
        box = np.array([*centre, l, w, h, float(wrap_angle(-ry - np.pi / 2))])
        corners = box_corners(box[None])[0]
        # every corner well in front of the camera: the projected 2D box is then a plain extent
        corners_cam = corners @ frame_to_cam[:3, :3].T + frame_to_cam[:3, 3]
        if corners_cam[:, 2].min() < 1.0:
            continue
        r = math.hypot(l, w) / 2
        if any(math.hypot(*(box[:2] - b[:2])) < r + math.hypot(b[3], b[4]) / 2 + 0.3 for b in boxes):
            continue
        # (4, K) signed distances of the bottom corners to each wall's line
        dist = np.einsum("ckj,kj->ck", corners[:4, None, :2] - wall_centre[None], wall_n)
        if np.any(dist * sensor_side[None] < 0.3):
            continue
        boxes.append(box)
        classes.append(cls)
        locs.append(loc)
        hwls.append(hwl)
        rys.append(ry)
    m = len(boxes)
    colours = np.array([_CLASS_COLOUR[c] for c in classes], dtype=np.float64).reshape(m, 3)
    colours = np.clip(colours * rng.uniform(0.7, 1.2, (m, 1)), 0, 255)
    refl = np.array([_CLASS_REFLECTANCE[c] for c in classes]).reshape(m) * rng.uniform(0.6, 1.6, m)
    return _Scene(
        ground_z=float(ground_z),
        ground_y_rect=float(ground_y_rect),
        wall_centre=wall_centre,
        wall_yaw=wall_yaw,
        wall_length=wall_length,
        wall_height=wall_height,
        wall_colour=wall_colour,
        boxes=np.array(boxes, dtype=np.float64).reshape(m, 7),
        classes=classes,
        location=np.array(locs, dtype=np.float64).reshape(m, 3),
        hwl=np.array(hwls, dtype=np.float64).reshape(m, 3),
        rotation_y=np.array(rys, dtype=np.float64).reshape(m),
        box_colour=colours,
        box_reflectance=np.clip(refl, 0.02, 0.95),
    )


# --------------------------------------------------------------------------------------------------------
# ray casting (sample frame), compiled: one ray at a time against the ground, the walls and every box, the
# nearest hit wins. Directions need not be unit vectors: t is in units of each ray's own direction.


def _pack_walls(scene: _Scene) -> np.ndarray:
    """(K, 6) float64: base centre x, y; unit normal x, y; half length; height."""
    n = scene.wall_normal
    return np.stack(
        [scene.wall_centre[:, 0], scene.wall_centre[:, 1], n[:, 0], n[:, 1], scene.wall_length / 2,
         scene.wall_height],
        axis=1,
    ).reshape(-1, 6)  # fmt: skip


def _pack_boxes(scene: _Scene) -> np.ndarray:
    """(M, 8) float64: centre x, y, z; cos yaw, sin yaw; half l, w, h."""
    return _packed(scene.boxes)


def _packed(b: np.ndarray) -> np.ndarray:
    """(M, 7) boxes as the kernels take them: (M, 8) float64 centre x, y, z; cos yaw, sin yaw; half l, w, h."""
    return np.stack(
        [b[:, 0], b[:, 1], b[:, 2], np.cos(b[:, 6]), np.sin(b[:, 6]), b[:, 3] / 2, b[:, 4] / 2, b[:, 5] / 2],
        axis=1,
    ).reshape(-1, 8)


@numba.njit(cache=True, nogil=True, inline="always")
def _cast_one(o0, o1, o2, dx, dy, dz, ground_z, walls, boxes, candidates):
    """Nearest hit of one ray: (t, surface id, normal x, y, z facing the ray, bit mask of the boxes hit).

    Only the boxes whose bit is set in ``candidates`` are tested (a culling the caller may do).
    """
    best = np.inf
    sid = SKY
    nx = 0.0
    ny = 0.0
    nz = 0.0
    if dz < 0.0:
        t = (ground_z - o2) / dz
        if t > 0.0:
            best = t
            sid = GROUND
            nz = 1.0
    for k in range(walls.shape[0]):
        cx, cy, wx, wy, half_len, height = (
            walls[k, 0],
            walls[k, 1],
            walls[k, 2],
            walls[k, 3],
            walls[k, 4],
            walls[k, 5],
        )
        denom = dx * wx + dy * wy
        if denom == 0.0:
            continue
        t = ((cx - o0) * wx + (cy - o1) * wy) / denom
        if t <= 0.0 or t >= best:
            continue
        px = o0 + t * dx - cx
        py = o1 + t * dy - cy
        along = px * wy - py * wx  # along the wall: u = (wy, -wx)
        z = o2 + t * dz - ground_z
        if abs(along) <= half_len and z >= 0.0 and z <= height:
            best = t
            sid = WALL0 + k
            sgn = -1.0 if denom > 0.0 else 1.0
            nx = wx * sgn
            ny = wy * sgn
            nz = 0.0
    mask = 0
    for m in range(boxes.shape[0]):
        if not (candidates >> m) & 1:
            continue
        c, s = boxes[m, 3], boxes[m, 4]
        qx, qy, qz = o0 - boxes[m, 0], o1 - boxes[m, 1], o2 - boxes[m, 2]
        ol = (c * qx + s * qy, -s * qx + c * qy, qz)  # frame -> box axes
        dl = (c * dx + s * dy, -s * dx + c * dy, dz)
        half = (boxes[m, 5], boxes[m, 6], boxes[m, 7])
        tnear = -np.inf
        tfar = np.inf
        axis = -1
        miss = False
        for a in range(3):
            if dl[a] == 0.0:
                if abs(ol[a]) > half[a]:
                    miss = True
                continue
            t1 = (-half[a] - ol[a]) / dl[a]
            t2 = (half[a] - ol[a]) / dl[a]
            lo = min(t1, t2)
            hi = max(t1, t2)
            if lo > tnear:
                tnear = lo
                axis = a
            if hi < tfar:
                tfar = hi
        if miss or axis < 0 or tnear > tfar or tnear <= 0.0:
            continue
        mask |= 1 << m
        if tnear < best:
            best = tnear
            sid = BOX0 + m
            sgn = -1.0 if dl[axis] > 0.0 else 1.0  # the entered face faces the ray
            if axis == 0:
                nx, ny, nz = c * sgn, s * sgn, 0.0
            elif axis == 1:
                nx, ny, nz = -s * sgn, c * sgn, 0.0
            else:
                nx, ny, nz = 0.0, 0.0, sgn
    return best, sid, nx, ny, nz, mask


@numba.njit(cache=True, nogil=True)
def _cast_rays(o, d, ground_z, walls, boxes):
    """Nearest hits of rays from o (3,) along d (N, 3).

    Returns range (N,) (distance to the hit, inf for none), surface (N,) int16 and the cosine of the
    incidence angle (N,).
    """
    n = d.shape[0]
    everything = (1 << boxes.shape[0]) - 1
    dist = np.empty(n)
    surface = np.empty(n, dtype=np.int16)
    cos_inc = np.empty(n)
    for i in range(n):
        dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
        ti, si, nx, ny, nz, _ = _cast_one(o[0], o[1], o[2], dx, dy, dz, ground_z, walls, boxes, everything)
        norm = np.sqrt(dx * dx + dy * dy + dz * dz)
        dist[i] = ti * norm
        surface[i] = si
        cos_inc[i] = abs(nx * dx + ny * dy + nz * dz) / norm
    return dist, surface, cos_inc


def cast_rays(
    origin: np.ndarray, directions: np.ndarray, ground_z: float, boxes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hits of rays from one origin on the ground plane z = ``ground_z`` and upright boxes (no walls).

    Parameters
    ----------
    origin : (3,) float64 ray origin (m).
    directions : (N, 3) float64 unit directions.
    ground_z : height of the ground plane (m).
    boxes : (M, 7) boxes (x, y, z, l, w, h, yaw), M <= 62 (the kernel's bit mask of boxes).

    Returns
    -------
    range : (N,) float64 distance to the hit (m), inf for none;
    surface : (N,) int16 GROUND, BOX0 + m or SKY;
    cos_incidence : (N,) float64 cosine of the angle between the ray and the surface normal.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    if len(b) > 62:
        raise ValueError(f"cast_rays takes at most 62 boxes, got {len(b)}")
    o = np.ascontiguousarray(origin, dtype=np.float64)
    d = np.ascontiguousarray(directions, dtype=np.float64)
    return _cast_rays(o, d, float(ground_z), np.zeros((0, 6)), np.ascontiguousarray(_packed(b)))


@numba.njit(cache=True, nogil=True)
def _render(o, M, H, W, ground_z, walls, boxes, box_bbox, wall_colour, box_colour):
    """Cast and shade the ray of every pixel centre; M (3, 3) maps (u, v, 1) to a frame direction.

    ``box_bbox`` (M, 4) holds each box's projected 2D extent (x1, y1, x2, y2): a box is only tested for the
    pixel centres inside it, which its silhouette cannot leave.

    Returns rgb (H, W, 3) uint8, the surface id of each pixel (H, W) int16, and the number of pixels whose
    ray meets each box, hidden or not (M,) int64.
    """
    rgb = np.empty((H, W, 3), dtype=np.uint8)
    ids = np.empty((H, W), dtype=np.int16)
    own = np.zeros(boxes.shape[0], dtype=np.int64)
    lx, ly, lz = 0.3 / 1.0365, 0.4 / 1.0365, 0.87 / 1.0365  # unit light direction, from above
    col = np.empty(3)
    for r in range(H):
        for cidx in range(W):
            u = float(cidx)
            v = float(r)
            dx = M[0, 0] * u + M[0, 1] * v + M[0, 2]
            dy = M[1, 0] * u + M[1, 1] * v + M[1, 2]
            dz = M[2, 0] * u + M[2, 1] * v + M[2, 2]
            candidates = 0
            for m in range(boxes.shape[0]):
                if box_bbox[m, 0] <= u <= box_bbox[m, 2] and box_bbox[m, 1] <= v <= box_bbox[m, 3]:
                    candidates |= 1 << m
            t, sid, nx, ny, nz, mask = _cast_one(o[0], o[1], o[2], dx, dy, dz, ground_z, walls, boxes, candidates)
            ids[r, cidx] = sid
            for m in range(boxes.shape[0]):
                if (mask >> m) & 1:
                    own[m] += 1
            if sid == SKY:
                g = r / H
                rgb[r, cidx, 0] = np.uint8((1 - g) * 120.0 + g * 200.0)
                rgb[r, cidx, 1] = np.uint8((1 - g) * 160.0 + g * 215.0)
                rgb[r, cidx, 2] = np.uint8((1 - g) * 220.0 + g * 235.0)
                continue
            px, py, pz = o[0] + t * dx, o[1] + t * dy, o[2] + t * dz
            if sid == GROUND:
                if abs(abs(py) - 1.8) < 0.08:  # lane markings at +-1.8 m
                    col[0] = col[1] = col[2] = 230.0
                else:
                    checker = (np.floor(px / 2.0) + np.floor(py / 2.0)) % 2  # 2 m tiles
                    col[0] = col[1] = col[2] = 95.0 + 18.0 * checker
            elif sid < BOX0:
                brick = 0.85 + 0.15 * (((pz - ground_z) // 0.5) % 2)  # 0.5 m courses
                for j in range(3):
                    col[j] = wall_colour[sid - WALL0, j] * brick
            else:
                for j in range(3):
                    col[j] = box_colour[sid - BOX0, j]
            shade = 0.45 + 0.55 * max(0.0, nx * lx + ny * ly + nz * lz)
            fog = min(t * np.sqrt(dx * dx + dy * dy + dz * dz) / 150.0, 0.6)  # fade toward the horizon
            for j, haze in enumerate((190.0, 205.0, 225.0)):
                rgb[r, cidx, j] = np.uint8(min(255.0, max(0.0, col[j] * shade * (1 - fog) + fog * haze)))
    return rgb, ids, own


# --------------------------------------------------------------------------------------------------------
# one frame


@dataclass
class SynthFrame:
    """Everything one synthetic frame writes, in memory.

    Attributes
    ----------
    index : global frame index (its random generator is ``default_rng(seed + index)``).
    calib : the calibration (values exactly as written).
    geometry : ``kitti_frame(calib)``.
    image : (H, W, 3) uint8 RGB.
    points : (N, 4) float32 velodyne points (x, y, z in the velodyne frame, metres; reflectance 0..1).
    point_surface : (N,) int16 surface each point hit (GROUND, WALL0 + k, BOX0 + m).
    object_id : (H, W) int16 surface seen by each pixel (SKY, GROUND, WALL0 + k, BOX0 + m).
    labels : the label_2 rows (:class:`occdata.formats.kitti_files.KittiObjects`).
    label_index : (M,) int64 row of each scene box in ``labels``, -1 for a box without a label line.
    visible_fraction : (M,) float64 fraction of each box's in-image silhouette that no other surface hides.
    truncation : (M,) float64 unrounded truncation, 1 - clipped / unclipped 2D box area.
    scene : the scene itself (private structure; :func:`truth_arrays` gives it as plain arrays).
    """

    index: int
    calib: KittiCalibration
    geometry: KittiFrame
    image: np.ndarray
    points: np.ndarray
    point_surface: np.ndarray
    object_id: np.ndarray
    labels: KittiObjects
    label_index: np.ndarray
    visible_fraction: np.ndarray
    truncation: np.ndarray
    scene: _Scene = field(repr=False)


def generate_frame(index: int, seed: int = 0, image_size: tuple[int, int] = IMAGE_SIZE) -> SynthFrame:
    """Generate the synthetic frame of global index ``index`` (reproducible alone: rng = seed + index).

    Parameters
    ----------
    index
        Global frame index (0 .. frames - 1 of :func:`write_synthetic_kitti`).
    seed
        Base seed.
    image_size
        (H, W) of the image.
    """
    rng = np.random.default_rng(seed + index)
    calib = synthetic_calibration(rng)
    geom = kitti_frame(calib)
    scene = _make_scene(rng, geom)
    H, W = int(image_size[0]), int(image_size[1])
    walls = _pack_walls(scene)
    boxes = _pack_boxes(scene)
    points, surf = _lidar_scan(rng, geom, scene, walls, boxes)
    image, object_id, silhouette, raw_bbox = _camera_image(geom, scene, walls, boxes, H, W)
    labels, label_index, visible_fraction, truncation = _label_rows(scene, object_id, silhouette, raw_bbox, H, W)
    return SynthFrame(
        index=index,
        calib=calib,
        geometry=geom,
        image=image,
        points=points,
        point_surface=surf.astype(np.int16),
        object_id=object_id,
        labels=labels,
        label_index=label_index,
        visible_fraction=visible_fraction,
        truncation=truncation,
        scene=scene,
    )


def _lidar_scan(rng, geom: KittiFrame, scene: _Scene, walls, boxes) -> tuple[np.ndarray, np.ndarray]:
    """The velodyne scan of the scene: (N, 4) float32 points (x, y, z in the velodyne frame, metres;
    reflectance) and (N,) the surface each hit."""
    # rays from the velodyne origin; a point is t * d in the velodyne frame exactly, because the frame ray is
    # the image of the velodyne ray under lidar_to_frame (whatever its rounding)
    d_velo = lidar_directions(rng.uniform(0, 2 * np.pi / AZIMUTH_STEPS))
    L = geom.lidar_to_frame
    d_frame = d_velo @ L[:3, :3].T
    dist, surface, cos_inc = _cast_rays(np.ascontiguousarray(L[:3, 3]), d_frame, scene.ground_z, walls, boxes)
    keep = dist <= MAX_RANGE  # misses have an infinite range
    # the point is t * d_velo with t = range / |d_frame|, which is what the velodyne itself measures
    scale = dist[keep] / np.linalg.norm(d_frame[keep], axis=1)
    pts = d_velo[keep] * scale[:, None]
    surf = surface[keep]
    cos_inc = cos_inc[keep]
    base = np.full(len(surf), 0.25)
    base[(surf >= WALL0) & (surf < BOX0)] = 0.4
    boxed = surf >= BOX0
    base[boxed] = scene.box_reflectance[surf[boxed] - BOX0]
    refl = np.clip(base * (0.4 + 0.6 * cos_inc) + rng.normal(0, 0.02, len(surf)), 0.0, 1.0)
    return np.concatenate([pts, refl[:, None]], axis=1).astype(np.float32), surf


def _camera_image(geom: KittiFrame, scene: _Scene, walls, boxes, H: int, W: int):
    """The camera's view of the scene: image (H, W, 3) uint8, object id per pixel (H, W), each box's silhouette
    in pixels (M,), and each box's projected corners' extent (M, 4) x1, y1, x2, y2 in pixels, unclipped."""
    # a ray through each pixel centre (u, v) = (col, row) from the camera's optical centre
    Kinv = np.linalg.inv(geom.K)
    C = geom.cam_to_frame
    cam_origin = C[:3, 3]
    frame_to_cam = invert(C)
    corners = box_corners(scene.boxes)  # (M, 8, 3)
    corners_cam = corners @ frame_to_cam[:3, :3].T + frame_to_cam[:3, 3]
    uvw = corners_cam @ geom.K.T
    uv = uvw[..., :2] / uvw[..., 2:3]  # every corner has depth >= 1 m (placement)
    raw_bbox = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1).reshape(-1, 4)

    image, object_id, silhouette = _render(
        np.ascontiguousarray(cam_origin), C[:3, :3] @ Kinv, H, W, scene.ground_z, walls, boxes,
        raw_bbox + (-1.0, -1.0, 1.0, 1.0), scene.wall_colour, scene.box_colour,
    )  # fmt: skip
    return image, object_id, silhouette, raw_bbox


def _label_rows(scene: _Scene, object_id, silhouette, raw_bbox, H: int, W: int):
    """label_2's rows of the boxes seen (at least MIN_VISIBLE_PIXELS pixels; DontCare below DONTCARE_HEIGHT_PX),
    each box's row (M,) int64 (-1: not labelled), visible fraction (M,) and truncation (M,)."""
    m_boxes = len(scene.boxes)
    ids = object_id[object_id >= BOX0].astype(np.int64) - BOX0
    visible = np.bincount(ids, minlength=m_boxes)
    with np.errstate(divide="ignore", invalid="ignore"):
        visible_fraction = np.where(silhouette > 0, visible / np.maximum(silhouette, 1), 0.0)
    clipped = raw_bbox.copy()
    clipped[:, [0, 2]] = np.clip(raw_bbox[:, [0, 2]], 0, W - 1)
    clipped[:, [1, 3]] = np.clip(raw_bbox[:, [1, 3]], 0, H - 1)
    raw_area = (raw_bbox[:, 2] - raw_bbox[:, 0]) * (raw_bbox[:, 3] - raw_bbox[:, 1])
    clip_area = np.clip(clipped[:, 2] - clipped[:, 0], 0, None) * np.clip(clipped[:, 3] - clipped[:, 1], 0, None)
    truncation = np.clip(1.0 - clip_area / np.maximum(raw_area, 1e-9), 0.0, 1.0)
    # outward rounding to KITTI's 2 decimals: the written box contains the clipped corners exactly
    bbox = np.concatenate([np.floor(clipped[:, :2] * 100) / 100, np.ceil(clipped[:, 2:] * 100) / 100], axis=1)

    rows = []
    label_index = np.full(m_boxes, -1, dtype=np.int64)
    for m in range(m_boxes):
        if visible[m] < MIN_VISIBLE_PIXELS:
            continue
        label_index[m] = len(rows)
        if bbox[m, 3] - bbox[m, 1] < DONTCARE_HEIGHT_PX:
            rows.append(("DontCare", -1.0, -1, -10.0, bbox[m], (-1.0, -1.0, -1.0), (-1000.0,) * 3, -10.0))
            continue
        occluded_frac = 1.0 - visible_fraction[m]
        occ = 0 if occluded_frac <= 0.1 else 1 if occluded_frac <= 0.5 else 2
        loc = scene.location[m]
        ry = scene.rotation_y[m]
        alpha = float(np.clip(round(float(wrap_angle(ry - math.atan2(loc[0], loc[2]))), 2), -3.14, 3.14))
        rows.append((scene.classes[m], round(float(truncation[m]), 2), occ, alpha, bbox[m], scene.hwl[m], loc, ry))
    labels = KittiObjects.from_columns(*zip(*rows, strict=True)) if rows else KittiObjects.empty()
    return labels, label_index, visible_fraction, truncation


def truth_arrays(frame: SynthFrame) -> dict[str, np.ndarray]:
    """The truth of a frame, as stored in ``truth/<folder>/<id>.npz``.

    Keys (sample frame of CONVENTIONS.md unless said otherwise; metres, radians)
    -------------------------------------------------------------------------
    boxes : (M, 7) float64, every scene box (x, y, z, l, w, h, yaw), labelled or not.
    classes : (M,) str.
    label_index : (M,) int64, the box's row in label_2, -1 if it has no label line.
    visible_fraction : (M,) float64, fraction of the box's in-image silhouette that is visible.
    truncation : (M,) float64, unrounded bbox-area truncation.
    ground_plane : (4,) float64 (a, b, c, d): points with a x + b y + c z + d = 0, unit upward normal.
    wall_planes : (K, 4) float64, the same for each wall (normal toward the sensor).
    wall_corners : (K, 4, 3) float64, the corners of each wall rectangle.
    point_surface : (N,) int16, what each velodyne point hit: GROUND (0), WALL0 + k (1 + k), BOX0 + m (8 + m).
    object_id : (H, W) int16, what each image pixel's centre ray hit (the same ids, SKY (-1) for nothing).
    lidar_to_frame, cam_to_frame, rect_to_frame : (4, 4) float64, as ``kitti_frame(calib)`` gives them.
    """
    s = frame.scene
    k = len(s.wall_yaw)
    n = s.wall_normal
    c3 = np.concatenate([s.wall_centre, np.full((k, 1), s.ground_z)], axis=1)
    toward = np.sign(np.einsum("kj,kj->k", frame.geometry.lidar_origin[None] - c3, n))
    n = n * np.where(toward == 0, 1.0, toward)[:, None]
    u = np.stack([np.cos(s.wall_yaw), np.sin(s.wall_yaw), np.zeros(k)], axis=1) * (s.wall_length / 2)[:, None]
    up = np.zeros((k, 3))
    up[:, 2] = s.wall_height
    corners = np.stack([c3 - u, c3 + u, c3 + u + up, c3 - u + up], axis=1)
    return {
        "boxes": s.boxes,
        "classes": np.asarray(s.classes, dtype=str) if s.classes else np.zeros(0, dtype="<U1"),
        "label_index": frame.label_index,
        "visible_fraction": frame.visible_fraction,
        "truncation": frame.truncation,
        "ground_plane": np.array([0.0, 0.0, 1.0, -s.ground_z]),
        "wall_planes": np.concatenate([n, -np.einsum("kj,kj->k", n, c3)[:, None]], axis=1),
        "wall_corners": corners,
        "point_surface": frame.point_surface,
        "object_id": frame.object_id,
        "lidar_to_frame": frame.geometry.lidar_to_frame,
        "cam_to_frame": frame.geometry.cam_to_frame,
        "rect_to_frame": frame.geometry.rect_to_frame,
    }


# --------------------------------------------------------------------------------------------------------
# the dataset


@dataclass(frozen=True)
class SynthSummary:
    """What :func:`write_synthetic_kitti` wrote."""

    root: Path
    splits: dict[str, int]
    points: int
    seconds: float

    @property
    def frames_per_second(self) -> float:
        n = self.splits.get("trainval", 0) + self.splits.get("test", 0)
        return n / self.seconds if self.seconds > 0 else float("inf")


def _frame_place(index: int, frames: int, test_frames: int) -> tuple[str, str]:
    """(folder, frame id) of a global index: training first, then testing, each numbered from 0."""
    n_train = frames - test_frames
    if index < n_train:
        return "training", f"{index:06d}"
    return "testing", f"{index - n_train:06d}"


def _write_frame(job: tuple[str, int, int, int, int]) -> tuple[int, int]:
    """Generate and write one frame (a worker's unit of work). Returns (index, number of points)."""
    out, index, seed, frames, test_frames = job
    root = Path(out)
    folder, frame_id = _frame_place(index, frames, test_frames)
    frame = generate_frame(index, seed)
    base = root / folder
    write_image_png(base / "image_2" / f"{frame_id}.png", frame.image)
    write_velodyne(base / "velodyne" / f"{frame_id}.bin", frame.points.astype(np.float32))
    write_calib(base / "calib" / f"{frame_id}.txt", frame.calib)
    if folder == "training":
        write_labels(base / "label_2" / f"{frame_id}.txt", frame.labels)
    np.savez_compressed(root / "truth" / folder / f"{frame_id}.npz", **truth_arrays(frame))
    return index, len(frame.points)


def write_synthetic_kitti(
    out_dir: str | Path,
    frames: int,
    seed: int = 0,
    test_frames: int | None = None,
    workers: int = 1,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> SynthSummary:
    """Write a complete synthetic KITTI 3D object dataset (see the module docstring for the scene).

    Parameters
    ----------
    out_dir
        The KITTI root to create.
    frames
        Total number of frames N (training + testing).
    seed
        Base seed; frame i uses ``default_rng(seed + i)``.
    test_frames
        Frames T that go to ``testing/`` (the last T global indices); default N // 3. KITTI's sizes:
        ``frames=14999, test_frames=7518``.
    workers
        Processes generating frames in parallel (1: in this process). The output is the same for any value.
    overwrite
        Allow writing into a folder that already holds a ``training/`` or ``testing/`` (files are replaced,
        none are deleted).
    progress
        Called with 1 after each frame is written (e.g. ``tqdm.update``).

    Returns
    -------
    SynthSummary
        Root, split sizes, total LiDAR points, wall-clock seconds.

    Raises
    ------
    OccDataError
        Bad counts, or ``out_dir`` already holds a KITTI layout and ``overwrite`` is False.
    """
    frames = int(frames)
    if frames < 1:
        raise OccDataError(f"frames must be at least 1, got {frames}")
    test_frames = frames // 3 if test_frames is None else int(test_frames)
    if not 0 <= test_frames <= frames:
        raise OccDataError(f"test_frames must be in [0, {frames}], got {test_frames}")
    if int(workers) < 1:
        raise OccDataError(f"workers must be at least 1, got {workers}")
    root = Path(out_dir)
    if not overwrite and ((root / "training").exists() or (root / "testing").exists()):
        raise OccDataError(f"{root} already holds a KITTI layout; pass overwrite=True (--overwrite) to replace it")
    n_train = frames - test_frames
    _make_folders(root, n_train, test_frames)

    start = time.perf_counter()
    jobs = [(str(root), i, int(seed), frames, test_frames) for i in range(frames)]
    total_points = _write_frames(jobs, int(workers), progress)
    lists = _write_split_lists(root, n_train, test_frames)
    seconds = time.perf_counter() - start
    manifest = {
        "generator": "occdata.synth.kitti",
        "version": GENERATOR_VERSION,
        "seed": int(seed),
        "frames": frames,
        "test_frames": test_frames,
        "splits": {k: len(v) for k, v in lists.items()},
        "image_size": list(IMAGE_SIZE),
        "azimuth_steps": AZIMUTH_STEPS,
        "max_range": MAX_RANGE,
        "frame_rng": "numpy.random.default_rng(seed + global_index); training indices first, then testing",
    }
    (root / "synth.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="ascii")
    return SynthSummary(root=root, splits=manifest["splits"], points=total_points, seconds=seconds)


def _make_folders(root: Path, n_train: int, test_frames: int) -> None:
    """KITTI's folders of each split that has frames, and the truth folders beside them."""
    for folder, subs, count in (
        ("training", ("image_2", "velodyne", "calib", "label_2"), n_train),
        ("testing", ("image_2", "velodyne", "calib"), test_frames),
    ):
        if count == 0:
            continue
        for sub in subs:
            (root / folder / sub).mkdir(parents=True, exist_ok=True)
        (root / "truth" / folder).mkdir(parents=True, exist_ok=True)


def _write_frames(jobs: list[tuple], workers: int, progress: Callable[[int], None] | None) -> int:
    """Write every frame of ``jobs`` (:func:`_write_frame`), here or in ``workers`` processes; the points written."""
    total_points = 0
    if workers == 1:
        for job in jobs:
            total_points += _write_frame(job)[1]
            if progress is not None:
                progress(1)
        return total_points
    # spawn: no fork of a parent that may hold threads (OpenCV, BLAS, a progress bar)
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers) as pool:
        for _, n in pool.imap_unordered(_write_frame, jobs, chunksize=4):
            total_points += n
            if progress is not None:
                progress(1)
    return total_points


def _write_split_lists(root: Path, n_train: int, test_frames: int) -> dict[str, list[str]]:
    """``ImageSets/{train,val,trainval,test}.txt`` (train: even training indices, val: odd); the lists."""
    lists = {
        "train": [f"{i:06d}" for i in range(0, n_train, 2)],
        "val": [f"{i:06d}" for i in range(1, n_train, 2)],
        "trainval": [f"{i:06d}" for i in range(n_train)],
        "test": [f"{i:06d}" for i in range(test_frames)],
    }
    for split, ids in lists.items():
        write_image_set(root / "ImageSets" / f"{split}.txt", ids)
    return lists
