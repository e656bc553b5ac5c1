"""A synthetic nuScenes set in the official layout (version folder ``v1.0-mini``), with the truth it was made from.

Each scene is a simulated drive whose truth is known exactly:

- **Ego**: drives at constant speed (6-9 m/s) on a circular arc (yaw rate 0.05-0.2 rad/s, either way), flat
  on the ground plane z = 0 of the global frame, starting near (411, 1181) m (where scene-0061's log starts).
  Every sample_data has its own ego pose at its own timestamp, so the pose of a camera image differs from
  that of the LiDAR sweep it is matched with (by 0.1-0.4 m and up to 0.5 deg): nuScenes' projection chain
  sensor -> ego(t_lidar) -> global -> ego(t_camera) -> camera is needed to get the points right.
- **Sensors**: LIDAR_TOP and the 6 cameras CAM_FRONT, CAM_FRONT_RIGHT, CAM_BACK_RIGHT, CAM_BACK, CAM_BACK_LEFT,
  CAM_FRONT_LEFT (1600 x 900) with the calibrations of nuScenes' vehicle n015 (translations, rotations as
  quaternions w, x, y, z, intrinsics, as published in its calibrated_sensor table). No radar: the sensor
  table has these 7 sensors only, no radar file is written and every ``num_radar_pts`` is 0.
- **Timing**: key frames (samples) at 2 Hz; LIDAR_TOP at 20 Hz (every 10th sweep a key frame); cameras at
  12 Hz (every 6th image a key frame), each camera's key frame 0.5-44 ms before the LiDAR's as on the real
  rig (a camera fires when the spinning LiDAR crosses its field of view). The data spans the first to the
  last key frame; a sweep's ``sample_token`` is the next key frame (the devkit interpolates boxes between
  a sample and the one before it).
- **Scene**: the ground plane z = 0 and 12-40 static upright boxes beside the road (3.5-12 m from the ego's
  path, not overlapping): vehicle.car (parked), human.pedestrian.adult (standing), vehicle.bicycle (without
  rider), movable_object.barrier, movable_object.trafficcone, sizes around nuScenes' class means.
- **LIDAR_TOP**: an HDL-32E-like pattern, 32 beams from -30.67 to +10.67 deg (ring index 0 the lowest) x
  1080 azimuth steps, cast from the sensor's pose at the sweep's timestamp (an instantaneous sweep); the
  nearest hit within 70 m is a point. Written as nuScenes does, (x, y, z, intensity, ring) as 5 float32 in
  the sensor frame (``.pcd.bin``); intensity an integer 0-255 from the surface and incidence.
- **Cameras**: JPEG images rendered by painting, far to near: sky, the ground (a 300 m square), the boxes'
  faces shaded by orientation (class colours).
- **Annotations**: for each key frame, every box with at least one LIDAR_TOP point of that key frame on it:
  translation (centre), size (w, l, h), rotation (yaw quaternion), ``num_lidar_pts`` = the key frame's points
  that hit the box (counted from the points as cast, which are the points written), ``num_radar_pts`` 0,
  visibility from the 6 key frame images (visible pixels of the box / pixels of its faces drawn alone, summed
  over the cameras; bins v0-40 .. v80-100, as nuScenes' 4 levels), attributes vehicle.parked,
  pedestrian.standing, cycle.without_rider (none for barriers and cones, as in nuScenes); instance and
  annotation prev/next chains.
- **Tables**: all 13 (the 23 official category names, the 8 official attribute names, the 4 visibility
  levels; a log per scene; one map record, ``maps/<token>.png`` a small mask).

Scenes are named by the caller: ``occdata synth nuscenes`` names them as real v1.0-mini scenes, alternately
from mini_train and mini_val (:func:`occdata.converters.nuscenes.scene_splits.mini_scenes_interleaved`:
scene-0061, scene-0103, scene-0553, scene-0916, ...; at most 10), so the devkit's mini splits apply. Scene k
is drawn from ``numpy.random.default_rng([seed, k])`` alone.

Output (``out``)::

    v1.0-mini/*.json                                  the 13 tables (written last)
    samples/{LIDAR_TOP,CAM_*}/<log>__<CHANNEL>__<timestamp>.{pcd.bin,jpg}   key frames
    sweeps/{LIDAR_TOP,CAM_*}/...                                          the others
    maps/<token>.png
    truth/<scene>/boxes.npz                           see :func:`load_truth`
    truth/<scene>/LIDAR_TOP/<sample_data token>.npz
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path

import cv2
import numpy as np

from occdata.errors import OccDataError
from occdata.formats.nuscenes_tables import TABLES
from occdata.geometry import box_corners
from occdata.geometry.quaternion import pose_from_quaternion, yaw_quaternion
from occdata.synth.kitti import BOX0, GROUND, cast_rays

__all__ = [
    "CAMERAS",
    "IMAGE_SIZE",
    "LIDAR",
    "VERSION",
    "SynthSummary",
    "load_truth",
    "write_synthetic_nuscenes",
]

VERSION = "v1.0-mini"
IMAGE_SIZE = (900, 1600)
"""(H, W) of every camera image."""

# channel -> (translation, rotation w x y z, (f, cx, cy)): vehicle n015's calibrated_sensor records
CAMERAS: dict[str, tuple[list[float], list[float], tuple[float, float, float]]] = {
    "CAM_FRONT": (
        [1.70079118954, 0.0159456324149, 1.51095763913],
        [0.4998015430569128, -0.5030316162024876, 0.4997798114386805, -0.49737083824542755],
        (1266.417203046554, 816.2670197447984, 491.50706579294757),
    ),
    "CAM_FRONT_RIGHT": (
        [1.5508477543, -0.493404796419, 1.49574800619],
        [0.2060347966337182, -0.2026940577919598, 0.6824507824531167, -0.6713610884174485],
        (1260.8474446004698, 807.968244525554, 495.3344268742088),
    ),
    "CAM_BACK_RIGHT": (
        [1.0148780988, -0.480568219723, 1.56239545128],
        [0.12280980120078765, -0.132400842670559, -0.7004305821388234, 0.690496031265798],
        (1259.5137405846733, 807.2529053838625, 501.19579884916527),
    ),
    "CAM_BACK": (
        [0.0283260309358, 0.00345136761476, 1.57910346144],
        [0.5037872666382278, -0.49740249788611096, -0.4941850223835201, 0.5045496097725578],
        (809.2209905677063, 829.2196003259838, 481.77842384512485),
    ),
    "CAM_BACK_LEFT": (
        [1.03569100218, 0.484795032713, 1.59097014818],
        [0.6924185592174665, -0.7031619420114925, -0.11648342771943819, 0.11203317912370753],
        (1256.7414812095406, 792.1125740759628, 492.7757465151356),
    ),
    "CAM_FRONT_LEFT": (
        [1.52387798135, 0.494631336551, 1.50932822144],
        [0.6757265034669446, -0.6736266522251881, 0.21214015046209478, -0.21122827103904068],
        (1272.5979470598488, 826.6154927353808, 479.75165386361925),
    ),
}
LIDAR = (
    [0.943713, 0.0, 1.84023],
    [0.7077955119163518, -0.006492242056004365, 0.010646214713995808, -0.7063073142877817],
)
"""LIDAR_TOP's (translation, rotation w x y z) on vehicle n015."""

# each camera's key frame time minus the LiDAR's (microseconds), about as on the real rig
_CAMERA_OFFSET_US = {
    "CAM_FRONT": -35_500,
    "CAM_FRONT_RIGHT": -27_600,
    "CAM_BACK_RIGHT": -20_000,
    "CAM_BACK": -10_400,
    "CAM_BACK_LEFT": -500,
    "CAM_FRONT_LEFT": -43_100,
}
KEY_PERIOD_US = 500_000
LIDAR_PER_KEY = 10  # 20 Hz
CAMERA_PER_KEY = 6  # 12 Hz
START_US = 1532402927647951  # scene-0061's first LiDAR key frame
START_XY = (411.3, 1180.9)

BEAMS = 32
AZIMUTH_STEPS = 1080
MAX_RANGE = 70.0
JPEG_QUALITY = 90

# category -> (probability, mean (w, l, h), std, attribute, RGB colour, reflectance)
_CLASSES = {
    "vehicle.car": (0.40, (1.95, 4.62, 1.73), (0.12, 0.35, 0.12), "vehicle.parked", (40, 90, 200), 0.45),
    "human.pedestrian.adult": (0.25, (0.67, 0.73, 1.77), (0.08, 0.1, 0.1), "pedestrian.standing", (220, 60, 60), 0.3),
    "vehicle.bicycle": (0.10, (0.60, 1.70, 1.29), (0.07, 0.12, 0.1), "cycle.without_rider", (230, 180, 40), 0.35),
    "movable_object.barrier": (0.15, (2.53, 0.50, 0.98), (0.3, 0.08, 0.08), None, (200, 200, 200), 0.6),
    "movable_object.trafficcone": (0.10, (0.41, 0.41, 1.07), (0.04, 0.04, 0.1), None, (255, 120, 0), 0.8),
}
CATEGORIES = (
    "human.pedestrian.adult",
    "human.pedestrian.child",
    "human.pedestrian.wheelchair",
    "human.pedestrian.stroller",
    "human.pedestrian.personal_mobility",
    "human.pedestrian.police_officer",
    "human.pedestrian.construction_worker",
    "animal",
    "vehicle.car",
    "vehicle.motorcycle",
    "vehicle.bicycle",
    "vehicle.bus.bendy",
    "vehicle.bus.rigid",
    "vehicle.truck",
    "vehicle.construction",
    "vehicle.emergency.ambulance",
    "vehicle.emergency.police",
    "vehicle.trailer",
    "movable_object.barrier",
    "movable_object.trafficcone",
    "movable_object.pushable_pullable",
    "movable_object.debris",
    "static_object.bicycle_rack",
)
"""nuScenes' 23 category names."""
ATTRIBUTES = (
    "vehicle.moving",
    "vehicle.stopped",
    "vehicle.parked",
    "cycle.with_rider",
    "cycle.without_rider",
    "pedestrian.sitting_lying_down",
    "pedestrian.standing",
    "pedestrian.moving",
)
"""nuScenes' 8 attribute names."""
VISIBILITY = (("1", "v0-40", 0.4), ("2", "v40-60", 0.6), ("3", "v60-80", 0.8), ("4", "v80-100", 1.0))
"""(token, level, upper bound of the visible fraction) of nuScenes' 4 visibility levels."""

_SKY_TOP, _SKY_BOTTOM = np.array([110, 160, 230]), np.array([200, 220, 245])
_GROUND_COLOUR = (105, 100, 95)
_GROUND_HALF = 150.0  # the ground drawn: a square this far around the ego (m)
_NEAR = 0.1  # camera near plane (m)


def _token(*parts) -> str:
    """A deterministic 32-hex token (nuScenes tokens are 32 hex digits)."""
    return hashlib.md5("/".join(map(str, parts)).encode()).hexdigest()


# ---------------------------------------------------------------------------------------------------- scene


@dataclass
class _Drive:
    """The ego's arc: position and yaw at a time (s since the first key frame)."""

    xy0: tuple[float, float]
    yaw0: float
    speed: float
    yaw_rate: float

    def pose(self, s: float) -> tuple[list[float], list[float]]:
        """(translation, rotation w x y z) of the ego at time ``s``."""
        yaw = self.yaw0 + self.yaw_rate * s
        r = self.speed / self.yaw_rate
        x = self.xy0[0] + r * (math.sin(yaw) - math.sin(self.yaw0))
        y = self.xy0[1] - r * (math.cos(yaw) - math.cos(self.yaw0))
        return [x, y, 0.0], yaw_quaternion(yaw)

    def path(self, s0: float, s1: float, step_m: float = 0.5) -> np.ndarray:
        """(K, 3) points x, y, yaw of the path between times s0 and s1."""
        s = np.linspace(s0, s1, max(2, int(abs(s1 - s0) * self.speed / step_m)))
        out = []
        for si in s:
            t, _ = self.pose(si)
            out.append((t[0], t[1], self.yaw0 + self.yaw_rate * si))
        return np.array(out)


def _make_boxes(rng: np.random.Generator, drive: _Drive, duration_s: float) -> tuple[np.ndarray, list[str]]:
    """(M, 7) boxes (x, y, z, l, w, h, yaw) in the global frame beside the path, and their categories."""
    path = drive.path(-2.0, duration_s + 5.0)
    names = list(_CLASSES)
    prob = np.array([_CLASSES[c][0] for c in names])
    n_target = int(np.clip(round(12 + 2.5 * duration_s * drive.speed / 10), 12, 40))
    boxes: list[np.ndarray] = []
    cats: list[str] = []
    for _ in range(50 * n_target):
        if len(boxes) == n_target:
            break
        cat = names[rng.choice(len(names), p=prob)]
        _, mean, std, *_ = _CLASSES[cat]
        w, l, h = np.maximum(np.array(mean) + rng.normal(0, 1, 3) * np.array(std), 0.2)
        k = rng.integers(len(path))
        px, py, heading = path[k]
        side = rng.choice([-1.0, 1.0])
        lateral = side * rng.uniform(3.5, 12.0)
        along = rng.uniform(-3.0, 3.0)
        x = px + along * math.cos(heading) - lateral * math.sin(heading)
        y = py + along * math.sin(heading) + lateral * math.cos(heading)
        yaw = heading + (rng.normal(0, 0.1) if cat == "vehicle.car" else rng.uniform(-math.pi, math.pi))
        yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
        radius = math.hypot(l, w) / 2
        if np.min(np.hypot(path[:, 0] - x, path[:, 1] - y)) < radius + 2.0:
            continue  # clear of the ego's path
        if any(math.hypot(b[0] - x, b[1] - y) < radius + math.hypot(b[3], b[4]) / 2 + 0.3 for b in boxes):
            continue  # not overlapping another box
        boxes.append(np.array([x, y, h / 2, l, w, h, yaw]))
        cats.append(cat)
    return np.array(boxes).reshape(-1, 7), cats


def _lidar_directions() -> tuple[np.ndarray, np.ndarray]:
    """(B * A, 3) unit directions in the LiDAR frame and (B * A,) their ring index (0 the lowest beam)."""
    elevation = np.deg2rad(np.linspace(-30.67, 10.67, BEAMS))
    azimuth = np.arange(AZIMUTH_STEPS) * (2 * np.pi / AZIMUTH_STEPS)
    e, a = np.meshgrid(elevation, azimuth, indexing="ij")
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
    ring = np.repeat(np.arange(BEAMS), AZIMUTH_STEPS)
    return d, ring


def _lidar_sweep(
    rng: np.random.Generator, T_global_lidar: np.ndarray, boxes: np.ndarray, reflectance: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One sweep: (N, 5) float32 rows as written (x, y, z in the LiDAR frame, intensity, ring), (N, 3)
    float64 global positions of the written points, (N,) int64 box index each point hit (-1: the ground)."""
    d_lidar, ring = _lidar_directions()
    R, o = T_global_lidar[:3, :3], T_global_lidar[:3, 3]
    dist, surface, cos_inc = cast_rays(o, d_lidar @ R.T, 0.0, boxes)
    keep = dist <= MAX_RANGE
    local = (d_lidar[keep] * dist[keep, None]).astype(np.float32)
    surf = surface[keep].astype(np.int64)
    box = np.where(surf >= BOX0, surf - BOX0, -1)
    base = np.where(box >= 0, reflectance[np.maximum(box, 0)], 0.2)
    base[surf == GROUND] = 0.2
    intensity = np.round(np.clip(255 * base * (0.4 + 0.6 * cos_inc[keep]) + rng.normal(0, 3, len(surf)), 0, 255))
    rows = np.concatenate([local, intensity[:, None], ring[keep, None]], axis=1).astype(np.float32)
    points_global = local.astype(np.float64) @ R.T + o
    return rows, points_global, box


# ------------------------------------------------------------------------------------------------- cameras


def _clip_polygon(poly: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the part of the convex (K, 3) polygon where every plane (a, b, c, d) has
    a x + b y + c z + d >= 0."""
    for plane in planes:
        if len(poly) == 0:
            break
        side = poly @ plane[:3] + plane[3]
        out = []
        for i in range(len(poly)):
            j = (i + 1) % len(poly)
            if side[i] >= 0:
                out.append(poly[i])
            if (side[i] >= 0) != (side[j] >= 0):
                t = side[i] / (side[i] - side[j])
                out.append(poly[i] + t * (poly[j] - poly[i]))
        poly = np.array(out).reshape(-1, 3)
    return poly


def _view_planes(f: float, cx: float, cy: float, W: int, H: int, margin: float = 50.0) -> np.ndarray:
    """The camera frustum (widened by ``margin`` px) as planes in the camera frame (x right, y down, z ahead)."""
    return np.array(
        [
            [0, 0, 1, -_NEAR],
            [f, 0, cx + margin, 0],  # u >= -margin
            [-f, 0, W + margin - cx, 0],  # u <= W + margin
            [0, f, cy + margin, 0],
            [0, -f, H + margin - cy, 0],
        ],
        dtype=np.float64,
    )


# the 6 faces of a box as corner indices of occdata.geometry.box_corners (top face first, then the bottom)
_FACES = ((0, 1, 2, 3), (7, 6, 5, 4), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0))


def _camera_polygons(T_cam_global: np.ndarray, K: np.ndarray, corners: np.ndarray, ego_xy: np.ndarray):
    """Polygons to paint, far to near: [(id, (K, 2) pixel polygon, shade)], id -1 the ground, m box m."""
    f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    H, W = IMAGE_SIZE
    planes = _view_planes(f, cx, cy, W, H)
    R, t = T_cam_global[:3, :3], T_cam_global[:3, 3]
    cam_pos = -R.T @ t

    def pixels(poly_global: np.ndarray) -> np.ndarray | None:
        clipped = _clip_polygon(poly_global @ R.T + t, planes)
        if len(clipped) < 3:
            return None
        return np.stack([f * clipped[:, 0] / clipped[:, 2] + cx, f * clipped[:, 1] / clipped[:, 2] + cy], axis=1)

    out = []
    gx, gy = ego_xy
    g = _GROUND_HALF
    ground = np.array([[gx - g, gy - g, 0], [gx + g, gy - g, 0], [gx + g, gy + g, 0], [gx - g, gy + g, 0]], float)
    px = pixels(ground)
    if px is not None:
        out.append((-1, px, 1.0))
    order = np.argsort(-np.linalg.norm(corners.mean(axis=1) - cam_pos, axis=1))
    light = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    for m in order:
        c = corners[m]
        centre = c.mean(axis=0)
        for face in _FACES:
            quad = c[list(face)]
            normal = quad.mean(axis=0) - centre
            normal /= np.linalg.norm(normal)
            if normal @ (cam_pos - quad.mean(axis=0)) <= 0:
                continue  # faces away from the camera
            px = pixels(quad)
            if px is not None:
                out.append((int(m), px, 0.55 + 0.45 * max(0.0, float(normal @ light))))
    return out


def _render(polygons, colours: np.ndarray, with_ids: bool):
    """Paint the polygons: (H, W, 3) uint8 RGB image and, if ``with_ids``, (H, W) int32 ids (-2 sky, -1 ground,
    m box m) and (M,) int64 pixels of each box's faces drawn alone."""
    H, W = IMAGE_SIZE
    ramp = np.linspace(0, 1, H)[:, None]
    image = np.repeat(((1 - ramp) * _SKY_TOP + ramp * _SKY_BOTTOM)[:, None, :], W, axis=1).astype(np.uint8)
    ids = np.full((H, W), -2, np.int32) if with_ids else None
    alone = np.zeros(len(colours), np.int64)
    scratch = np.zeros((H, W), np.uint8) if with_ids else None
    faces_of: dict[int, list[np.ndarray]] = {}
    for m, px, shade in polygons:
        pts = [np.round(px * 16).astype(np.int32)]  # 4 fractional bits
        colour = _GROUND_COLOUR if m < 0 else tuple(int(v) for v in np.asarray(colours[m]) * shade)
        cv2.fillPoly(image, pts, colour, lineType=cv2.LINE_8, shift=4)
        if with_ids:
            cv2.fillPoly(ids, pts, int(m), lineType=cv2.LINE_8, shift=4)
            if m >= 0:
                faces_of.setdefault(m, []).extend(pts)
    if with_ids:
        for m, pts in faces_of.items():
            scratch[:] = 0
            cv2.fillPoly(scratch, pts, 1, lineType=cv2.LINE_8, shift=4)
            alone[m] = int(np.count_nonzero(scratch))
    return image, ids, alone


# ------------------------------------------------------------------------------------------------- writing


@dataclass(frozen=True)
class SynthSummary:
    """What :func:`write_synthetic_nuscenes` wrote."""

    root: Path
    scenes: list[str]
    samples: int
    sample_data: int
    annotations: int
    points: int
    seconds: float


class _Tables:
    """The 13 tables being filled."""

    def __init__(self):
        self.rows: dict[str, list[dict]] = {t: [] for t in TABLES}

    def add(self, table: str, **record) -> dict:
        self.rows[table].append(record)
        return record


def _write_jpeg(path: Path, rgb: np.ndarray) -> None:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise OccDataError(f"could not encode {path} as JPEG")
    path.write_bytes(buf.tobytes())


def _logfile(start_us: int) -> str:
    local = datetime.fromtimestamp(start_us / 1e6, tz=timezone(timedelta(hours=8)))
    return local.strftime("n015-%Y-%m-%d-%H-%M-%S+0800")


def _visibility_token(fraction: float) -> str:
    for token, _, upper in VISIBILITY:
        if fraction <= upper:
            return token
    return VISIBILITY[-1][0]


def write_synthetic_nuscenes(
    out: str | Path, scenes: list[str], samples: int = 4, seed: int = 0, progress=None
) -> SynthSummary:
    """Write one simulated scene of ``samples`` key frames per name in ``scenes``, in the official layout.

    Parameters
    ----------
    out
        The dataroot to create (must not exist, or be an empty folder).
    scenes
        The scenes' names, distinct (``occdata synth nuscenes`` gives v1.0-mini's, see the module docstring).
    samples
        Key frames per scene (>= 1; real scenes have about 40).
    seed
        Base seed; scene k is drawn from ``numpy.random.default_rng([seed, k])``.
    progress
        Called with 1 after each sample_data written, if given.
    """
    started = time.perf_counter()
    root = Path(out)
    if samples < 1:
        raise OccDataError(f"--samples must be at least 1, got {samples}")
    names = list(scenes)
    if not names or len(set(names)) != len(names):
        raise OccDataError(f"the scenes need distinct names, at least one, got {names}")
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise OccDataError(f"{root} exists and is not an empty folder: choose a new output folder")
    tables = _Tables()
    for name in CATEGORIES:
        tables.add("category", token=_token("category", name), name=name, description=f"nuScenes category {name}")
    for name in ATTRIBUTES:
        tables.add("attribute", token=_token("attribute", name), name=name, description=f"nuScenes attribute {name}")
    for token, level, upper in VISIBILITY:
        low = {"1": 0, "2": 40, "3": 60, "4": 80}[token]
        tables.add(
            "visibility",
            token=token,
            level=level,
            description=f"visibility of whole object is between {low} and {round(upper * 100)}%",
        )
    channels = ["LIDAR_TOP", *CAMERAS]
    for ch in channels:
        tables.add(
            "sensor", token=_token("sensor", ch), channel=ch, modality="lidar" if ch == "LIDAR_TOP" else "camera"
        )
    map_token = _token(seed, "map")
    (root / "maps").mkdir(parents=True, exist_ok=True)
    mask = np.zeros((200, 200), np.uint8)
    mask[:, 80:120] = 255  # a road
    cv2.imwrite(str(root / "maps" / f"{map_token}.png"), mask)
    counts = {"points": 0, "sample_data": 0}
    for k, name in enumerate(names):
        _write_scene(root, tables, k, name, samples, seed, counts, progress)
    tables.add(
        "map",
        token=map_token,
        log_tokens=[r["token"] for r in tables.rows["log"]],
        category="semantic_prior",
        filename=f"maps/{map_token}.png",
    )
    folder = root / VERSION
    folder.mkdir(parents=True, exist_ok=True)
    for table, rows in tables.rows.items():  # last: a run cut short has no tables
        (folder / f"{table}.json").write_text(json.dumps(rows, indent=0), encoding="utf-8")
    return SynthSummary(
        root=root,
        scenes=names,
        samples=len(tables.rows["sample"]),
        sample_data=len(tables.rows["sample_data"]),
        annotations=len(tables.rows["sample_annotation"]),
        points=counts["points"],
        seconds=time.perf_counter() - started,
    )


def _write_scene(root: Path, tables: _Tables, k: int, name: str, n_samples: int, seed: int, counts, progress):
    rng = np.random.default_rng([seed, k])
    start_us = START_US + k * 3_600_000_000  # an hour apart
    duration_s = (n_samples - 1) * KEY_PERIOD_US / 1e6
    drive = _Drive(
        xy0=(START_XY[0] + 50.0 * k, START_XY[1] - 30.0 * k),
        yaw0=float(rng.uniform(-math.pi, math.pi)),
        speed=float(rng.uniform(6.0, 9.0)),
        yaw_rate=float(rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 0.2)),
    )
    boxes, cats = _make_boxes(rng, drive, duration_s)
    corners = box_corners(boxes)
    reflectance = np.array([_CLASSES[c][5] for c in cats])
    colours = np.array([_CLASSES[c][4] for c in cats], dtype=np.float64)
    logfile = _logfile(start_us)
    sample_tokens = _write_scene_records(tables, seed, name, n_samples, start_us, logfile, len(boxes))
    calib = _write_calibration(tables, seed, name)
    truth = root / "truth" / name
    (truth / "LIDAR_TOP").mkdir(parents=True, exist_ok=True)
    hits = np.zeros((n_samples, len(boxes)), np.int64)  # key frame LiDAR points on each box
    visible = np.zeros((n_samples, len(boxes)), np.int64)
    alone = np.zeros((n_samples, len(boxes)), np.int64)
    for ch in ["LIDAR_TOP", *CAMERAS]:
        per_key = LIDAR_PER_KEY if ch == "LIDAR_TOP" else CAMERA_PER_KEY
        offset = 0 if ch == "LIDAR_TOP" else _CAMERA_OFFSET_US[ch]
        n = (n_samples - 1) * per_key + 1
        tokens = [_token(seed, name, "sample_data", ch, j) for j in range(n)]
        T_ego_sensor = pose_from_quaternion(calib[ch]["translation"], calib[ch]["rotation"])
        for j in range(n):
            stamp = start_us + offset + round(j * KEY_PERIOD_US / per_key)
            key = j % per_key == 0
            sample = -(-j // per_key)  # the next key frame
            translation, rotation = drive.pose((stamp - start_us) / 1e6)
            pose = tables.add(
                "ego_pose", token=_token(seed, name, "ego_pose", ch, j), timestamp=stamp, translation=translation,
                rotation=rotation,
            )  # fmt: skip
            T_global_sensor = pose_from_quaternion(translation, rotation) @ T_ego_sensor
            folder = "samples" if key else "sweeps"
            ext = "pcd.bin" if ch == "LIDAR_TOP" else "jpg"
            filename = f"{folder}/{ch}/{logfile}__{ch}__{stamp}.{ext}"
            (root / folder / ch).mkdir(parents=True, exist_ok=True)
            if ch == "LIDAR_TOP":
                rows, points_global, box = _lidar_sweep(rng, T_global_sensor, boxes, reflectance)
                rows.tofile(root / filename)
                np.savez_compressed(truth / "LIDAR_TOP" / f"{tokens[j]}.npz", points_global=points_global, box=box)
                counts["points"] += len(rows)
                if key:
                    hits[sample] = np.bincount(box[box >= 0], minlength=len(boxes))
            else:
                K = np.array(calib[ch]["camera_intrinsic"])
                polygons = _camera_polygons(np.linalg.inv(T_global_sensor), K, corners, np.array(translation[:2]))
                image, ids, drawn = _render(polygons, colours, with_ids=key)
                _write_jpeg(root / filename, image)
                if key:
                    visible[sample] += np.bincount(ids[ids >= 0].ravel(), minlength=len(boxes))
                    alone[sample] += drawn
            tables.add(
                "sample_data",
                token=tokens[j],
                sample_token=sample_tokens[sample],
                ego_pose_token=pose["token"],
                calibrated_sensor_token=calib[ch]["token"],
                timestamp=stamp,
                fileformat="pcd" if ch == "LIDAR_TOP" else "jpg",
                is_key_frame=key,
                height=0 if ch == "LIDAR_TOP" else IMAGE_SIZE[0],
                width=0 if ch == "LIDAR_TOP" else IMAGE_SIZE[1],
                filename=filename,
                prev=tokens[j - 1] if j > 0 else "",
                next=tokens[j + 1] if j + 1 < n else "",
            )
            counts["sample_data"] += 1
            if progress is not None:
                progress(1)
    instance_tokens = _write_annotations(tables, seed, name, sample_tokens, boxes, cats, hits, visible, alone)
    np.savez_compressed(
        truth / "boxes.npz",
        boxes=boxes,
        corners_global=corners,
        category=np.array(cats),
        instance_token=np.array(instance_tokens),
        num_lidar_pts=hits,
    )


def _write_scene_records(tables: _Tables, seed, name: str, n_samples: int, start_us: int, logfile: str, n_boxes: int):
    """The scene's log, its key frames (sample, linked in time) and the scene; the samples' tokens in order."""
    log = tables.add(
        "log",
        token=_token(seed, name, "log"),
        logfile=logfile,
        vehicle="n015",
        date_captured=logfile[5:15],
        location="singapore-onenorth",
    )
    scene_token = _token(seed, name, "scene")
    sample_tokens = [_token(seed, name, "sample", i) for i in range(n_samples)]
    for i, tok in enumerate(sample_tokens):
        tables.add(
            "sample",
            token=tok,
            timestamp=start_us + i * KEY_PERIOD_US,
            prev=sample_tokens[i - 1] if i > 0 else "",
            next=sample_tokens[i + 1] if i + 1 < n_samples else "",
            scene_token=scene_token,
        )
    tables.add(
        "scene",
        token=scene_token,
        log_token=log["token"],
        nbr_samples=n_samples,
        first_sample_token=sample_tokens[0],
        last_sample_token=sample_tokens[-1],
        name=name,
        description=f"synthetic (occdata synth nuscenes, seed {seed}): a drive past {n_boxes} static objects",
    )
    return sample_tokens


def _write_calibration(tables: _Tables, seed, name: str) -> dict:
    """The scene's calibrated_sensor records, LIDAR_TOP's and each camera's, by channel."""
    calib = {}
    for ch in ["LIDAR_TOP", *CAMERAS]:
        if ch == "LIDAR_TOP":
            translation, rotation, intrinsic = LIDAR[0], LIDAR[1], []
        else:
            translation, rotation, (f, cx, cy) = CAMERAS[ch]
            intrinsic = [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]
        calib[ch] = tables.add(
            "calibrated_sensor",
            token=_token(seed, name, "calibrated_sensor", ch),
            sensor_token=_token("sensor", ch),
            translation=translation,
            rotation=rotation,
            camera_intrinsic=intrinsic,
        )
    return calib


def _write_annotations(tables: _Tables, seed, name, sample_tokens, boxes, cats, hits, visible, alone) -> list[str]:
    """The sample_annotation and instance records of a scene; returns each box's instance token ("" if the
    box has no annotation)."""
    instance_tokens = []
    for m, cat in enumerate(cats):
        annotated = [i for i in range(len(sample_tokens)) if hits[i, m] > 0]
        if not annotated:
            instance_tokens.append("")
            continue
        inst = _token(seed, name, "instance", m)
        ann = [_token(seed, name, "sample_annotation", m, i) for i in annotated]
        attribute = _CLASSES[cat][3]
        x, y, z, l, w, h, yaw = (float(v) for v in boxes[m])
        for a, i in enumerate(annotated):
            fraction = visible[i, m] / alone[i, m] if alone[i, m] else 0.0
            tables.add(
                "sample_annotation",
                token=ann[a],
                sample_token=sample_tokens[i],
                instance_token=inst,
                visibility_token=_visibility_token(fraction),
                attribute_tokens=[_token("attribute", attribute)] if attribute else [],
                translation=[x, y, z],
                size=[w, l, h],
                rotation=yaw_quaternion(yaw),
                prev=ann[a - 1] if a > 0 else "",
                next=ann[a + 1] if a + 1 < len(ann) else "",
                num_lidar_pts=int(hits[i, m]),
                num_radar_pts=0,
            )
        tables.add(
            "instance",
            token=inst,
            category_token=_token("category", cat),
            nbr_annotations=len(ann),
            first_annotation_token=ann[0],
            last_annotation_token=ann[-1],
        )
        instance_tokens.append(inst)
    return instance_tokens


def load_truth(root: str | Path, scene: str) -> dict:
    """The truth of one written scene.

    Returns
    -------
    dict with ``boxes`` (M, 7) float64 (x, y, z, l, w, h, yaw) global; ``corners_global`` (M, 8, 3) float64 in
    :func:`occdata.geometry.box_corners` order; ``category`` (M,) str; ``instance_token`` (M,) str ("" for a
    box never annotated); ``num_lidar_pts`` (samples, M) int64 key frame points on each box; ``lidar``: LIDAR_TOP
    sample_data token -> {``points_global`` (N, 3) float64 global position of each written point (row order of
    the file), ``box`` (N,) int64 box each point hit, -1 for the ground}.
    """
    folder = Path(root) / "truth" / scene
    with np.load(folder / "boxes.npz") as z:
        out = {k: z[k] for k in z.files}
    out["lidar"] = {}
    for path in sorted((folder / "LIDAR_TOP").glob("*.npz")):
        with np.load(path) as z:
            out["lidar"][path.stem] = {k: z[k] for k in z.files}
    return out
