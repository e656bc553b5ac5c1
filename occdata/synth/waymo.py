"""Simulated Waymo frames with a known scene, written in the real formats (v1 Frame protos, v2 Parquet).

No real Waymo range image is available here, so the LiDAR code is tested on frames built from a scene whose
truth is known: a ground plane and a few boxes, in the vehicle frame at the frame's timestamp. Each LiDAR's
beams are cast into it from where the sensor is (for the TOP LiDAR: where it is at the instant of each column,
the vehicle moving and turning during the 0.1 s spin), the hit distances are stored as range images exactly as
the format stores them, and the tests check that the conversion recovers the hit points. The benchmarks
simulate their Waymo frames here too (at real sizes).

The defaults give that scene as the tests know it (noise-free ranges, every side-LiDAR pixel that meets a
surface returns). :data:`PRESETS` names two settings of the knobs that change this (``simulate_frame``'s
``side_return_fraction``, ``range_noise`` and ``seed``, and the scene's unlabelled ``backdrop``): ``"dense"``,
the defaults, and ``"realistic"``, a frame whose returns look like a real one's to a compressor and a point
counter (see :class:`ScenePreset`).

The beam directions are written here from the formulas of the official ``range_image_utils`` (azimuth of a
column, inclination of a row, the roll-pitch-yaw pose convention) independently of
``occdata.converters.waymo.range_image``: the rotation matrices and directions below are built from explicit
elementary rotations, not from that module's helpers.

Calibrations are those of the real FRONT camera and the 5 real LiDARs of the segment
1024360143612057520_3580_000_3600_000 (shared/data/waymo/v1/pvps_data_one_frame.tfrecord), rounded.

Needs protobuf (the ``waymo`` extra): this module imports the project's v1 Frame schema
(:mod:`occdata.formats.waymo_protos`) when it is imported; ``import occdata.synth`` alone does not.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from occdata.formats import waymo_protos
from occdata.geometry.fixed_order import arcsin, arctan2, cos, inv3, matmul, power, sin, tan
from occdata.geometry.rigid import invert

# ----------------------------------------------------------------------------------------------------
# Calibrations (real values of one segment, rounded)

FRONT_INTRINSIC = [2044.508, 2044.508, 949.575, 633.242, 0.0403584, -0.330017, 0.00104027, -0.0015669, 0.0]
FRONT_EXTRINSIC = [
    [0.9999943, -0.0027626, 0.0019330, 1.5386347],
    [0.0027455, 0.9999576, 0.0087871, -0.0243943],
    [-0.0019572, -0.0087818, 0.9999595, 2.1150941],
    [0.0, 0.0, 0.0, 1.0],
]
FRONT_LEFT_INTRINSIC = [
    2056.390,
    2056.390,
    954.420,
    645.993,
    0.0330869,
    -0.330093,
    0.00324025,
    0.00131516,
    0.0,
]
FRONT_LEFT_EXTRINSIC = [
    [0.7163397, -0.6976509, 0.0118608, 1.4932419],
    [0.6974830, 0.7164321, 0.0155728, 0.0913950],
    [-0.0193618, -0.0028827, 0.9998084, 2.1147951],
    [0.0, 0.0, 0.0, 1.0],
]
CAMERA_SIZE = (1920, 1280)


def _orthonormalise(T: list[list[float]]) -> np.ndarray:
    """Rounded rotations are not exactly orthonormal; project them back so tests can demand 1e-4 m.

    The nearest rotation (the polar factor ``U V^T`` of the SVD) by a fixed number of Newton steps
    ``X <- (X + X^-T) / 2`` (quadratic convergence from 1e-5 off: exact to rounding after 3), in fixed-order
    arithmetic: the simulated files are the same bytes whatever the BLAS kernel (LAPACK's SVD is not)."""
    T = np.asarray(T, dtype=np.float64).copy()
    X = T[:3, :3].copy()
    for _ in range(6):
        X = 0.5 * (X + inv3(X).T)
    T[:3, :3] = X
    return T


LASER_EXTRINSICS = {
    1: [
        [-0.84742, -0.53091, 0.00472, 1.43],
        [0.53092, -0.84741, 0.00443, 0.0],
        [0.00165, 0.00626, 0.99998, 2.184],
    ],
    2: [
        [0.99975, 0.00485, 0.02172, 4.07],
        [-0.00493, 0.99998, 0.00364, 0.0],
        [-0.02170, -0.00375, 0.99976, 0.689],
    ],
    3: [
        [0.02149, -0.99975, 0.00585, 3.245],
        [0.99951, 0.02162, 0.02286, 1.025],
        [-0.02298, 0.00536, 0.99972, 0.979],
    ],
    4: [
        [-0.03862, 0.99925, -0.00387, 3.245],
        [-0.99897, -0.0387, -0.02389, -1.025],
        [-0.02402, 0.00294, 0.99971, 0.979],
    ],
    5: [
        [-0.99923, -0.02869, -0.0268, -1.155],
        [0.02846, -0.99955, 0.00896, 0.0],
        [-0.02704, 0.00819, 0.9996, 0.464],
    ],
}
TOP_INCLINATION_RANGE = (-0.31179, 0.045266)
SIDE_INCLINATION_RANGE = (-np.pi / 2, np.pi / 6)


def top_inclinations(height: int = 64) -> np.ndarray:
    """A non-uniform ascending list like the real TOP LiDAR's (denser near the horizon)."""
    lo, hi = TOP_INCLINATION_RANGE
    s = np.linspace(0.0, 1.0, height)
    return lo + (hi - lo) * (1.0 - power(1.0 - s, 1.6))


# ----------------------------------------------------------------------------------------------------
# Rotations written out from elementary matrices (independent of range_image.rotation_from_rpy)


def _rx(a: float) -> np.ndarray:
    c, s = float(cos(a)), float(sin(a))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = float(cos(a)), float(sin(a))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = float(cos(a)), float(sin(a))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def pose_matrix(roll: float, pitch: float, yaw: float, xyz) -> np.ndarray:
    """4x4 with rotation Rz(yaw) Ry(pitch) Rx(roll) (the range-image pose convention) and translation xyz."""
    T = np.eye(4)
    T[:3, :3] = matmul(matmul(_rz(yaw), _ry(pitch)), _rx(roll))
    T[:3, 3] = xyz
    return T


# ----------------------------------------------------------------------------------------------------
# Scene


@dataclass
class SimBox:
    """An upright box in the vehicle frame at the frame's timestamp (Waymo's label layout)."""

    center: tuple[float, float, float]
    size: tuple[float, float, float]  # length, width, height
    heading: float
    type: int = 1
    id: str = ""
    difficulty: int = 0
    synced_offset: tuple[float, float, float] | None = None


@dataclass
class SimScene:
    """The ground plane ``z = ground_z``, the labelled ``boxes`` and an unlabelled ``backdrop`` (boxes too:
    buildings far away, which get no laser label and no second return; empty in the default scene)."""

    ground_z: float = 0.0
    boxes: list[SimBox] = field(default_factory=list)
    backdrop: list[SimBox] = field(default_factory=list)


def default_scene() -> SimScene:
    """Ground at z = 0 and four boxes: ahead, ahead-left (partly out of the FRONT image), right, behind."""
    return SimScene(
        ground_z=0.0,
        boxes=[
            SimBox((15.0, 0.5, 0.9), (4.5, 2.0, 1.8), 0.3, 1, "car_ahead_000000000000", 0, (0.2, 0.0, 0.0)),
            SimBox((12.0, 9.0, 0.9), (1.0, 0.8, 1.8), -0.5, 2, "ped_left_0000000000000", 2),
            SimBox((5.0, -6.0, 0.8), (1.8, 0.6, 1.6), 1.2, 4, "cyc_right_000000000000", 0),
            SimBox((-9.0, 1.0, 1.0), (5.0, 2.2, 2.0), 0.1, 1, "car_behind_00000000000", 0),
        ],
    )


@dataclass(frozen=True)
class ScenePreset:
    """A named setting of the simulator's realism knobs: the scene and ``simulate_frame``'s keywords.

    ``side_return_fraction``
        Fraction of the returning pixels of the four short-range LiDARs (FRONT, SIDE_LEFT, SIDE_RIGHT, REAR)
        that are kept (seeded subsampling; the others store no return, range -1 or 0, nor a second one). On real frames
        these range images are almost empty: waymo-research/waymo-open-dataset issue #353 ("Most points in
        SIDE_LEFT ... are invalid") reports more than 95 % of their pixels at range -1, against ~10 % for
        the TOP LiDAR, and a maintainer answered "This is expected". The default scene hits a surface on
        ~74 % of their pixels, so 0.04 leaves ~3 % returning (~3,500 points a side LiDAR at 200 x 600).
    ``range_noise``
        Gaussian noise (sigma, metres) on every returning pixel's range, before it is stored; real LiDAR
        ranges are noisy at ~2 cm (1 sigma) where the simulation's are exact, which flatters compression.
    ``backdrop``
        Add :func:`city_backdrop` (unlabelled far buildings) to the default scene, so that the TOP LiDAR
        returns on ~89 % of its pixels as on real frames (~63 % without).

    Real frames have about 150-180k first-return points, nearly all from TOP (64 x 2650); the realistic
    preset gives 165k at real sizes (151k from TOP, 89 % of its pixels; ~3 % of each side LiDAR's).
    """

    name: str
    side_return_fraction: float = 1.0
    range_noise: float = 0.0
    backdrop: bool = False
    seed: int = 0

    def scene(self) -> SimScene:
        scene = default_scene()
        if self.backdrop:
            scene.backdrop = city_backdrop()
        return scene

    def frame_kwargs(self) -> dict:
        """Keywords of :func:`simulate_frame` for this preset (the scene included)."""
        return {
            "scene": self.scene(),
            "side_return_fraction": self.side_return_fraction,
            "range_noise": self.range_noise,
            "seed": self.seed,
        }


PRESETS = {
    # the defaults: what every test compares against
    "dense": ScenePreset("dense"),
    # returns like a real frame's (issue #353; ~2 cm range noise; far buildings for the TOP LiDAR)
    "realistic": ScenePreset("realistic", side_return_fraction=0.04, range_noise=0.02, backdrop=True),
}


def city_backdrop(seed: int = 353, n: int = 20) -> list[SimBox]:
    """A ring of ``n`` buildings around the vehicle, their facades 40-65 m away, 6-25 m high, each filling
    55-90 % of its 360/n degree sector (the rest: streets, open sky), from a fixed seed.

    What the TOP LiDAR's upward beams hit in a real street: without it, the rows above about -1.7 degrees
    (where the ground is beyond 75 m) return nothing and the TOP image is only ~63 % full; with it ~89 %, as
    on real frames (waymo-research/waymo-open-dataset issue #353: ~10 % of the TOP pixels have range -1).
    """
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        phi = 2 * np.pi * k / n + rng.uniform(-0.05, 0.05)
        span = 2 * np.pi / n * rng.uniform(0.55, 0.9)
        r = rng.uniform(40.0, 65.0)
        depth = rng.uniform(8.0, 15.0)
        height = rng.uniform(6.0, 25.0)
        width = 2 * r * tan(span / 2)
        c = r + depth / 2
        out.append(
            SimBox(
                (float(c * cos(phi)), float(c * sin(phi)), height / 2),
                (depth, float(width), height),
                float(phi),
                0,
                f"backdrop_{k:02d}",
            )
        )
    return out


def cast_rays(scene: SimScene, origins: np.ndarray, dirs: np.ndarray, max_range: float):
    """First and second hits of rays (origins (N, 3), unit dirs (N, 3)) in the scene.

    Returns
    -------
    t1, t2 : (N,) float64, distance to the first / second surface, NaN if none within ``max_range``;
    s1, s2 : (N,) int, surface id (0 ground, k + 1 box k, len(boxes) + 1 + j backdrop box j), -1 if none.
    The second return is the ground behind a labelled box (as if the box edge let part of the beam through);
    a backdrop box has none.
    """
    n = len(dirs)
    t_ground = np.full(n, np.inf)
    down = dirs[:, 2] < -1e-9
    t_ground[down] = (scene.ground_z - origins[down, 2]) / dirs[down, 2]
    t_ground[t_ground <= 0] = np.inf
    t_box = np.full(n, np.inf)
    s_box = np.full(n, -1)
    for k, b in enumerate(list(scene.boxes) + list(scene.backdrop)):
        R = _rz(b.heading)
        o = matmul(origins - np.asarray(b.center), R)  # box-local (rows times R = R^T applied)
        d = matmul(dirs, R)
        half = np.asarray(b.size) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = (-half - o) / d
            tb = (half - o) / d
        tmin = np.nanmax(np.minimum(ta, tb), axis=1)
        tmax = np.nanmin(np.maximum(ta, tb), axis=1)
        hit = (tmin <= tmax) & (tmin > 0)
        closer = hit & (tmin < t_box)
        t_box[closer] = tmin[closer]
        s_box[closer] = k + 1
    first_is_box = t_box < t_ground
    t1 = np.where(first_is_box, t_box, t_ground)
    s1 = np.where(first_is_box, s_box, 0)
    behind = first_is_box & (s_box <= len(scene.boxes))  # a labelled box, not the backdrop
    t2 = np.where(behind & np.isfinite(t_ground), t_ground, np.inf)
    s2 = np.where(np.isfinite(t2), 0, -1)
    for t, s in ((t1, s1), (t2, s2)):
        far = ~(t <= max_range)
        t[far] = np.nan
        s[far] = -1
    return t1, t2, s1, s2


# ----------------------------------------------------------------------------------------------------
# Frames


@dataclass
class SimLaser:
    """Truth for one LiDAR: per pixel the hit points of both returns in the vehicle frame at frame time."""

    name: int
    range_images: list[np.ndarray]  # 2 x (H, W, 4) float32, as stored
    points: list[np.ndarray]  # 2 x (H, W, 3) float64, NaN where no return
    surface: list[np.ndarray]  # 2 x (H, W) int, -1 where no return
    origins: np.ndarray  # (H, W, 3) float64 sensor position per pixel
    pixel_pose: np.ndarray | None  # (H, W, 6) float32 as stored
    camera_projections: list[np.ndarray]  # 2 x (H, W, 6) int32
    inclinations: np.ndarray  # (H,) descending, row order
    extrinsic: np.ndarray


@dataclass
class SimFrame:
    frame: object  # waymo_protos.Frame
    lasers: dict[int, SimLaser]
    scene: SimScene
    frame_pose: np.ndarray
    cameras: dict[int, tuple[list[float], np.ndarray]]
    front_jpeg: bytes


def project_to_camera(points: np.ndarray, intrinsic, extrinsic: np.ndarray, size=CAMERA_SIZE) -> np.ndarray:
    """Vehicle points (N, 3) -> continuous RAW-image coordinates (N, 2), Waymo's convention (0 = left edge of
    pixel 0), with OpenCV's distortion model; NaN behind the camera or outside the image."""
    f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3 = intrinsic
    V2C = invert(extrinsic)
    pc = matmul(points, V2C[:3, :3].T) + V2C[:3, 3]
    out = np.full((len(points), 2), np.nan)
    front = pc[:, 0] > 0.1
    x = -pc[front, 1] / pc[front, 0]
    y = -pc[front, 2] / pc[front, 0]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * (r2 * r2) + k3 * (r2 * r2 * r2)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    u = f_u * xd + c_u
    v = f_v * yd + c_v
    # The polynomial model folds back beyond the image (k2 < 0): only rays within the radius of the image
    # corners (r ~ 0.57 here) are projected, as a real camera's field of view limits them.
    ok = (r2 < 0.5) & (u >= 0) & (u < size[0]) & (v >= 0) & (v < size[1])
    idx = np.flatnonzero(front)[ok]
    out[idx, 0] = u[ok]
    out[idx, 1] = v[ok]
    return out


def _camera_projection(points: np.ndarray, cameras) -> np.ndarray:
    """(H, W, 3) points -> (H, W, 6) int32 camera projection channels (first two cameras that see a point).

    ``cameras``: name -> (intrinsic, extrinsic) of a one-pose camera, or name -> a function of (N, 3) vehicle
    points giving their (N, 2) RAW-image coordinates (NaN where the camera does not see them)."""
    H, W = points.shape[:2]
    flat = points.reshape(-1, 3)
    cp = np.zeros((H * W, 6), np.int32)
    filled = np.zeros(H * W, np.int32)
    valid = np.isfinite(flat[:, 0])
    for name in sorted(cameras):
        camera = cameras[name]
        uv = np.full((H * W, 2), np.nan)
        uv[valid] = camera(flat[valid]) if callable(camera) else project_to_camera(flat[valid], *camera)
        seen = np.isfinite(uv[:, 0]) & (filled < 2)
        for slot in (0, 1):
            sel = seen & (filled == slot)
            cp[sel, 3 * slot] = name
            cp[sel, 3 * slot + 1 : 3 * slot + 3] = np.floor(uv[sel]).astype(np.int32)
        filled[seen] += 1
    return cp.reshape(H, W, 6)


def _simulate_laser(
    name: int,
    scene: SimScene,
    extrinsic: np.ndarray,
    inclinations_row_order: np.ndarray,
    width: int,
    max_range: float,
    frame_pose: np.ndarray,
    motion: tuple[float, float, float] | None,
    cameras,
    return_fraction: float = 1.0,
    range_noise: float = 0.0,
    seed: int = 0,
) -> SimLaser:
    H, W = len(inclinations_row_order), width
    yaw_corr = float(arctan2(extrinsic[1, 0], extrinsic[0, 0]))
    # Column azimuth in the LiDAR frame, from range_image_utils.compute_range_image_polar:
    # ratios = (W - c - 0.5) / W; azimuth = (2 ratios - 1) pi - az_correction.
    ratios = (W - np.arange(W) - 0.5) / W
    az = (ratios * 2.0 - 1.0) * np.pi - yaw_corr
    incl = inclinations_row_order
    d_sensor = np.stack(
        [
            cos(az)[None, :] * cos(incl)[:, None],
            sin(az)[None, :] * cos(incl)[:, None],
            np.broadcast_to(sin(incl)[:, None], (H, W)),
        ],
        axis=-1,
    )  # (H, W, 3)
    pixel_pose = None
    if motion is None:
        rel = np.broadcast_to(np.eye(4), (H, W, 4, 4))
    else:
        # Vehicle moving at v m/s along x and turning at w rad/s, rolling at rr rad/s; column c is measured at
        # t_c = ((c + 0.5) / W - 0.5) * 0.1 s from the frame timestamp (one 10 Hz spin centred on it).
        v, w, rr = motion
        t = ((np.arange(W) + 0.5) / W - 0.5) * 0.1
        rpyxyz = np.zeros((W, 6))
        for c in range(W):
            M = pose_matrix(rr * t[c], 0.0, w * t[c], (v * t[c], 0.3 * v * t[c] * w, 0.0))
            T = matmul(frame_pose, M)  # vehicle(t_c) -> world
            R = T[:3, :3]
            rpyxyz[c] = [
                float(arctan2(R[2, 1], R[2, 2])),
                float(arcsin(-R[2, 0])),
                float(arctan2(R[1, 0], R[0, 0])),
                *T[:3, 3],
            ]
        pixel_pose = np.broadcast_to(rpyxyz.astype(np.float32)[None], (H, W, 6)).copy()
        # Cast from the pose AS STORED (float32), so the truth is what a reader of the file must recover.
        F_inv = invert(frame_pose)
        rel = np.empty((W, 4, 4))
        for c in range(W):
            r, p, y, *xyz = pixel_pose[0, c].astype(np.float64)
            rel[c] = matmul(F_inv, pose_matrix(r, p, y, xyz))
        rel = np.broadcast_to(rel[None], (H, W, 4, 4))
    sensor_to_frame = matmul(rel, extrinsic)  # (H, W, 4, 4)
    origins = sensor_to_frame[..., :3, 3]
    dirs = matmul(sensor_to_frame[..., :3, :3], d_sensor[..., None])[..., 0]
    t1, t2, s1, s2 = cast_rays(scene, origins.reshape(-1, 3), dirs.reshape(-1, 3), max_range)
    if return_fraction < 1.0 or range_noise > 0.0:
        # One stream per (seed, laser): the same frame whatever the other lasers' settings.
        rng = np.random.default_rng([seed, name])
        if return_fraction < 1.0:
            drop = ~(rng.random(H * W) < return_fraction)
            for t, s in ((t1, s1), (t2, s2)):
                t[drop] = np.nan
                s[drop] = -1
        if range_noise > 0.0:
            noise = rng.normal(0.0, range_noise, (2, H * W))
            for t, e in ((t1, noise[0]), (t2, noise[1])):
                hit = np.isfinite(t)
                # the noisy range is what is stored AND what the truth points are built from (below)
                t[hit] = np.maximum(t[hit] + e[hit], 0.01)
    range_images, points, surfaces, cps = [], [], [], []
    rows = np.arange(H)[:, None] * np.ones((1, W))
    cols = np.ones((H, 1)) * np.arange(W)[None, :]
    for t, s in ((t1, s1), (t2, s2)):
        t = t.reshape(H, W).astype(np.float32)  # ranges are stored as float32: the truth uses that value
        s = s.reshape(H, W)
        rng = np.where(np.isfinite(t), t, np.where((rows + cols) % 2 == 0, -1.0, 0.0)).astype(np.float32)
        ri = np.zeros((H, W, 4), np.float32)
        ri[..., 0] = rng
        ri[..., 1] = np.where(s >= 0, 0.1 * (s + 1), 0.0)  # intensity encodes the surface
        ri[..., 2] = np.where(s >= 0, 0.01 * (rows % 5), 0.0)  # elongation encodes the row
        ri[..., 3] = np.where((s >= 0) & (cols < W // 8), 1.0, 0.0)  # a no-label zone on the first columns
        pts = origins + dirs * t.astype(np.float64)[..., None]
        pts[~np.isfinite(t)] = np.nan
        range_images.append(ri)
        points.append(pts)
        surfaces.append(s)
        cps.append(_camera_projection(pts, cameras))
    return SimLaser(name, range_images, points, surfaces, origins, pixel_pose, cps, incl, extrinsic)


def _rounded_jpeg(width: int, height: int) -> bytes:
    img = np.zeros((height, width, 3), np.uint8)
    img[..., 0] = (np.arange(width)[None, :] * 255 // width).astype(np.uint8)
    img[..., 1] = (np.arange(height)[:, None] * 255 // height).astype(np.uint8)
    cv2.rectangle(img, (800, 500), (1100, 800), (255, 255, 255), -1)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    return buf.tobytes()


_JPEG_CACHE: dict[tuple[int, int], bytes] = {}


def _set_transform(msg, T: np.ndarray) -> None:
    msg.transform[:] = [float(x) for x in np.asarray(T, dtype=np.float64).ravel()]


def _set_box(msg, center, size, heading) -> None:
    msg.center_x, msg.center_y, msg.center_z = (float(c) for c in center)
    msg.length, msg.width, msg.height = (float(s) for s in size)
    msg.heading = float(heading)


def simulate_frame(
    scene: SimScene | None = None,
    top_width: int = 400,
    side_shape: tuple[int, int] = (20, 60),
    top_uniform: bool = False,
    motion: tuple[float, float, float] | None = (10.0, 0.3, 0.05),
    timestamp_micros: int = 1_553_735_853_462_203,
    segment: str = "sim_0000000000000000000_000_000_000",
    with_front_camera: bool = True,
    top_height: int = 64,
    side_return_fraction: float = 1.0,
    range_noise: float = 0.0,
    seed: int = 0,
    camera_delay: float = 0.0,
) -> SimFrame:
    """Build one v1 Frame (project schema) of ``scene`` with 5 LiDARs, 2 cameras and laser labels.

    Parameters
    ----------
    top_width, side_shape
        Range image sizes (real: 64 x 2650 and 200 x 600; smaller here for speed).
    top_uniform
        Give the TOP LiDAR uniform min/max inclinations instead of an explicit list.
    motion
        (speed m/s, yaw rate rad/s, roll rate rad/s) of the vehicle during the TOP spin; None: no pixel pose.
    side_return_fraction
        Keep this fraction of the returning pixels of the four side LiDARs (deterministic subsampling seeded
        by ``seed`` and the laser); the others store range -1 or 0 and no second return, as pixels that meet
        no surface. 1.0 (default): all. Real frames: ~0.04 (:class:`ScenePreset`, issue #353).
    range_noise
        Sigma (metres) of the Gaussian noise added to every returning pixel's range (both returns, every
        LiDAR) before it is stored, seeded by ``seed`` and the laser; 0.0 (default): exact ranges. The
        truth (``SimLaser.points``, :func:`truth_points`) is built from the noisy stored range, so a
        conversion still recovers it exactly; only :func:`distance_to_surface` sees the noise.
    seed
        Seed of the subsampling and the noise (unused at the defaults, which draw nothing).
    camera_delay
        Seconds from the frame timestamp to the cameras' exposure (0.0, default: at the frame timestamp). With
        ``motion``, the vehicle has moved by then (the pixel poses' motion model at that time): the images'
        ``pose`` and ``pose_timestamp`` say so, and the camera projections are those of the cameras at the
        exposure (a global shutter; :func:`with_readout` makes them rolling shutters of a moving vehicle).

    At the defaults the output is that of the version without these knobs, bit for bit. ``PRESETS[name]
    .frame_kwargs()`` gives the scene and these keywords of a named setting.
    """
    scene = scene or default_scene()
    frame_pose = pose_matrix(0.01, -0.02, 0.75, (1234.5, -567.25, 12.0))
    cameras = {
        1: (FRONT_INTRINSIC, _orthonormalise(FRONT_EXTRINSIC)),
        2: (FRONT_LEFT_INTRINSIC, _orthonormalise(FRONT_LEFT_EXTRINSIC)),
    }
    if not with_front_camera:
        cameras.pop(1)
    exposure_motion = np.eye(4)  # vehicle at the exposure -> vehicle at the frame timestamp
    if camera_delay and motion is not None:
        v, w, rr = motion
        t = float(camera_delay)
        exposure_motion = pose_matrix(rr * t, 0.0, w * t, (v * t, 0.3 * v * t * w, 0.0))
    # the cameras as the projections see them: at the exposure (the calibration written is the static one)
    seen_by = cameras
    if camera_delay:
        seen_by = {n: (intr, matmul(exposure_motion, ext)) for n, (intr, ext) in cameras.items()}
    f = waymo_protos.Frame()
    f.context.name = segment
    f.timestamp_micros = timestamp_micros
    _set_transform(f.pose, frame_pose)
    for name, (intr, ext) in cameras.items():
        c = f.context.camera_calibrations.add()
        c.name = name
        c.intrinsic[:] = intr
        _set_transform(c.extrinsic, ext)
        c.width, c.height = CAMERA_SIZE
        c.rolling_shutter_direction = 2
    lasers = {
        name: _laser_of_frame(
            f, name, scene, frame_pose, motion, seen_by, top_height, top_width, top_uniform, side_shape,
            side_return_fraction, range_noise, seed,
        )
        for name in (1, 2, 3, 4, 5)
    }  # fmt: skip
    for name in (1, 2, 3, 4, 5):
        sim = lasers[name]
        laser = f.lasers.add()
        laser.name = name
        for k, ri_msg in enumerate((laser.ri_return1, laser.ri_return2)):
            ri_msg.range_image_compressed = _compressed_matrix(sim.range_images[k])
            ri_msg.camera_projection_compressed = _compressed_matrix(sim.camera_projections[k])
        if sim.pixel_pose is not None:
            laser.ri_return1.range_image_pose_compressed = _compressed_matrix(sim.pixel_pose)
    jpeg = _JPEG_CACHE.setdefault(CAMERA_SIZE, _rounded_jpeg(*CAMERA_SIZE))
    for name in cameras:
        im = f.images.add()
        im.name = name
        im.image = jpeg
        _set_transform(im.pose, matmul(frame_pose, exposure_motion) if camera_delay else frame_pose)
        im.pose_timestamp = timestamp_micros * 1e-6 + float(camera_delay)
        im.velocity.v_x = float(motion[0]) if motion else 0.0
    _add_laser_labels(f, scene, _points_in_boxes(scene, lasers))
    return SimFrame(f, lasers, scene, frame_pose, cameras, jpeg)


def _laser_of_frame(
    f, name, scene, frame_pose, motion, seen_by, top_height, top_width, top_uniform, side_shape,
    side_return_fraction, range_noise, seed,
) -> SimLaser:  # fmt: skip
    """LiDAR ``name``'s calibration, added to ``f``'s context, and its simulated scan (:func:`_simulate_laser`):
    the TOP one ``top_height`` x ``top_width`` to 75 m (moving with ``motion``), the others ``side_shape`` to
    20 m."""
    ext = _orthonormalise(LASER_EXTRINSICS[name] + [[0, 0, 0, 1]])
    c = f.context.laser_calibrations.add()
    c.name = name
    _set_transform(c.extrinsic, ext)
    if name == 1:
        H, W, max_range = top_height, top_width, 75.0
        lo, hi = TOP_INCLINATION_RANGE
        c.beam_inclination_min, c.beam_inclination_max = lo, hi
        if top_uniform:
            incl = lo + (np.arange(H) + 0.5) * (hi - lo) / H
        else:
            incl = top_inclinations(H)
            c.beam_inclinations[:] = incl.tolist()
    else:
        (H, W), max_range = side_shape, 20.0
        lo, hi = SIDE_INCLINATION_RANGE
        c.beam_inclination_min, c.beam_inclination_max = lo, hi
        incl = lo + (np.arange(H) + 0.5) * (hi - lo) / H
    return _simulate_laser(
        name,
        scene,
        ext,
        incl[::-1].copy(),
        W,
        max_range,
        frame_pose,
        motion if name == 1 else None,
        seen_by,
        1.0 if name == 1 else side_return_fraction,
        range_noise,
        seed,
    )


def _add_laser_labels(f, scene: SimScene, counts) -> None:
    """The scene's boxes as ``f``'s laser labels, with their point counts (all LiDARs, TOP) of ``counts``."""
    for k, b in enumerate(scene.boxes):
        lab = f.laser_labels.add()
        _set_box(lab.box, b.center, b.size, b.heading)
        lab.type = b.type
        lab.id = b.id or f"box{k:019d}"
        lab.num_lidar_points_in_box = int(counts[k][0])
        lab.num_top_lidar_points_in_box = int(counts[k][1])
        if b.difficulty:
            lab.detection_difficulty_level = b.difficulty
            lab.tracking_difficulty_level = b.difficulty
        if b.synced_offset is not None:
            _set_box(lab.camera_synced_box, np.add(b.center, b.synced_offset), b.size, b.heading)
            lab.most_visible_camera_name = "FRONT"


def with_readout(
    sim: SimFrame,
    speed: float,
    yaw_rate: float = 0.0,
    shutter: float = 0.0026,
    trigger_before: float = 0.0245,
    readout_done_after: float = 0.022,
) -> SimFrame:
    """The frame's cameras as rolling shutters of a vehicle moving at ``speed`` m/s along its heading, turning
    at ``yaw_rate`` rad/s (the images' velocity: world frame, and vehicle frame for the angular part, as Waymo
    stores them), with the real FRONT camera's timing (s around each image's ``pose_timestamp``: trigger
    24.5 ms before, readout done 22 ms after, exposure 2.6 ms). Every LiDAR's camera-projection channels are
    made again with the official rolling-shutter model (``occdata/geometry/waymo_camera.py``, the op's
    ``world_to_image``), as the dataset's own were. Modifies ``sim`` (its proto and its lasers) and returns it.
    """
    from occdata.geometry import transform_points
    from occdata.geometry import waymo_camera as cm

    calibs = {c.name: c for c in sim.frame.context.camera_calibrations}
    projectors = {}
    for im in sim.frame.images:
        v = sim.frame_pose[:3, 0] * float(speed)  # forward, in the world frame
        im.velocity.v_x, im.velocity.v_y, im.velocity.v_z = (float(x) for x in v)
        im.velocity.w_x, im.velocity.w_y, im.velocity.w_z = 0.0, 0.0, float(yaw_rate)
        im.shutter = float(shutter)
        im.camera_trigger_time = im.pose_timestamp - float(trigger_before)
        im.camera_readout_done_time = im.pose_timestamp + float(readout_done_after)
        c = calibs[im.name]
        model = cm.prepare_projection(
            np.asarray(c.intrinsic), np.asarray(c.extrinsic.transform).reshape(4, 4), c.width, c.height,
            c.rolling_shutter_direction, np.asarray(im.pose.transform).reshape(4, 4),
            np.array([im.velocity.v_x, im.velocity.v_y, im.velocity.v_z, 0.0, 0.0, float(yaw_rate)]),
            im.pose_timestamp, im.shutter, im.camera_trigger_time, im.camera_readout_done_time,
        )  # fmt: skip

        def project(points: np.ndarray, model=model) -> np.ndarray:
            uvok = cm.world_to_image(transform_points(sim.frame_pose, points), model)
            return np.where(uvok[:, 2:] > 0, uvok[:, :2], np.nan)

        projectors[im.name] = project
    for laser in sim.frame.lasers:
        truth = sim.lasers[laser.name]
        truth.camera_projections = [_camera_projection(pts, projectors) for pts in truth.points]
        for k, ri_msg in enumerate((laser.ri_return1, laser.ri_return2)):
            ri_msg.camera_projection_compressed = _compressed_matrix(truth.camera_projections[k])
    return sim


def _compressed_matrix(a: np.ndarray) -> bytes:
    """zlib(serialised MatrixFloat / MatrixInt32 with shape dims [H, W, C]), the v1 storage, built here with
    the message classes directly (not with range_image.encode_matrix, which the tests check against this)."""
    msg = waymo_protos.MatrixInt32() if np.issubdtype(a.dtype, np.integer) else waymo_protos.MatrixFloat()
    msg.shape.dims[:] = list(a.shape)
    msg.data[:] = a.ravel().tolist()
    return zlib.compress(msg.SerializeToString())


def _points_in_boxes(scene: SimScene, lasers: dict[int, SimLaser]) -> list[tuple[int, int]]:
    out = []
    for k in range(len(scene.boxes)):
        total = sum(int(np.sum(sim.surface[0] == k + 1)) for sim in lasers.values())
        top = int(np.sum(lasers[1].surface[0] == k + 1))
        out.append((total, top))
    return out


def truth_points(sim: SimFrame, returns=(0, 1)) -> dict[tuple[int, int], tuple[np.ndarray, ...]]:
    """(laser, return) -> (points (N, 3), origins (N, 3), surface (N,), rows, cols), row-major pixel order."""
    out = {}
    for name, las in sim.lasers.items():
        for k in returns:
            rows, cols = np.nonzero(las.surface[k] >= 0)
            out[(name, k)] = (
                las.points[k][rows, cols],
                las.origins[rows, cols],
                las.surface[k][rows, cols],
                rows,
                cols,
            )
    return out


def distance_to_surface(scene: SimScene, points: np.ndarray, surface: np.ndarray) -> np.ndarray:
    """Distance of each point to the surface it should lie on (ground plane, box k or backdrop box j), metres
    (0 up to float32 rounding, or of the order of ``range_noise`` if the frame has some)."""
    d = np.full(len(points), np.nan)
    g = surface == 0
    d[g] = np.abs(points[g, 2] - scene.ground_z)
    for k, b in enumerate(list(scene.boxes) + list(scene.backdrop)):
        sel = surface == k + 1
        local = matmul(points[sel] - np.asarray(b.center), _rz(b.heading))
        half = np.asarray(b.size) / 2
        # on the boundary of the box: max over axes of (|x| - half) is 0
        d[sel] = np.abs(np.max(np.abs(local) - half, axis=1))
    return d


def write_v1(path: str | Path, frames: list[SimFrame]) -> Path:
    from occdata.formats.tfrecord import write_tfrecord

    write_tfrecord(path, (s.frame.SerializeToString() for s in frames))
    return Path(path)


# ----------------------------------------------------------------------------------------------------
# v2 Parquet (column names and Arrow types of the official v2 components)

_KEY_FRAME = [("key.segment_context_name", pa.string()), ("key.frame_timestamp_micros", pa.int64())]
_T16 = pa.list_(pa.float64(), 16)
_SHAPE3 = pa.list_(pa.int32(), 3)


def _write(root: Path, component: str, segment: str, columns: dict, types: dict) -> Path:
    path = root / component / f"{segment}.parquet"
    path.parent.mkdir(parents=True, exist_ok=True)
    schema_ = pa.schema([(k, types[k]) for k in columns])
    pq.write_table(pa.table({k: pa.array(v, type=types[k]) for k, v in columns.items()}, schema=schema_), path)
    return path


def write_v2(root: str | Path, frames: list[SimFrame], camera_name_as_string: bool = False) -> Path:
    """Write the components a converter reads, for the frames of one simulated segment, under ``root``.

    ``camera_name_as_string`` mimics the real camera_hkp file here (its ``key.camera_name`` is the enum name).
    """
    root = Path(root)
    seg = frames[0].frame.context.name
    ctx = frames[0].frame.context
    _write_camera_calibration(root, seg, ctx, camera_name_as_string)
    _write_lidar_calibration(root, seg, ctx)
    _write_lidar_scans(root, seg, frames)
    _write_vehicle_pose(root, seg, frames)
    _write_camera_images(root, seg, frames, camera_name_as_string)
    _write_lidar_boxes(root, seg, frames)
    _write_synced_boxes(root, seg, frames)
    return root


_BOX_FIELDS = ("center.x", "center.y", "center.z", "size.x", "size.y", "size.z", "heading")
"""A v2 box's columns, in the order of :func:`_box_values`."""


def _box_values(b) -> tuple[float, ...]:
    """A ``Label.Box``'s values in the order of :data:`_BOX_FIELDS`."""
    return (b.center_x, b.center_y, b.center_z, b.length, b.width, b.height, b.heading)


def _camera_column(camera_name_as_string: bool):
    """The ``key.camera_name`` type and the value of a camera number (the enum name, or the number)."""
    if camera_name_as_string:
        return pa.string(), lambda n: waymo_protos.CAMERA_NAME_OF[n]
    return pa.int8(), lambda n: n


def _keyed(extra: dict) -> dict:
    """Empty columns of a frame-keyed component: the frame key's, then ``extra``'s."""
    return {k: [] for k, _ in _KEY_FRAME} | extra


def _write_camera_calibration(root: Path, seg: str, ctx, camera_name_as_string: bool) -> None:
    cam_key, cam_name = _camera_column(camera_name_as_string)
    P = "[CameraCalibrationComponent]."
    cols = {"key.segment_context_name": [], "key.camera_name": []}
    for k in ("f_u", "f_v", "c_u", "c_v", "k1", "k2", "p1", "p2", "k3"):
        cols[f"{P}intrinsic.{k}"] = []
    cols.update(
        {
            f"{P}extrinsic.transform": [],
            f"{P}width": [],
            f"{P}height": [],
            f"{P}rolling_shutter_direction": [],
        }
    )
    for c in ctx.camera_calibrations:
        cols["key.segment_context_name"].append(seg)
        cols["key.camera_name"].append(cam_name(c.name))
        for k, v in zip(("f_u", "f_v", "c_u", "c_v", "k1", "k2", "p1", "p2", "k3"), c.intrinsic, strict=True):
            cols[f"{P}intrinsic.{k}"].append(v)
        cols[f"{P}extrinsic.transform"].append(list(c.extrinsic.transform))
        cols[f"{P}width"].append(c.width)
        cols[f"{P}height"].append(c.height)
        cols[f"{P}rolling_shutter_direction"].append(c.rolling_shutter_direction)
    types = {k: pa.float64() for k in cols}
    types.update(
        {
            "key.segment_context_name": pa.string(),
            "key.camera_name": cam_key,
            f"{P}extrinsic.transform": _T16,
            f"{P}width": pa.int32(),
            f"{P}height": pa.int32(),
            f"{P}rolling_shutter_direction": pa.int8(),
        }
    )
    _write(root, "camera_calibration", seg, cols, types)


def _write_lidar_calibration(root: Path, seg: str, ctx) -> None:
    P = "[LiDARCalibrationComponent]."
    cols = {
        "key.segment_context_name": [],
        "key.laser_name": [],
        f"{P}extrinsic.transform": [],
        f"{P}beam_inclination.min": [],
        f"{P}beam_inclination.max": [],
        f"{P}beam_inclination.values": [],
    }
    for c in ctx.laser_calibrations:
        cols["key.segment_context_name"].append(seg)
        cols["key.laser_name"].append(c.name)
        cols[f"{P}extrinsic.transform"].append(list(c.extrinsic.transform))
        cols[f"{P}beam_inclination.min"].append(c.beam_inclination_min)
        cols[f"{P}beam_inclination.max"].append(c.beam_inclination_max)
        cols[f"{P}beam_inclination.values"].append(list(c.beam_inclinations) or None)
    types = {
        "key.segment_context_name": pa.string(),
        "key.laser_name": pa.int8(),
        f"{P}extrinsic.transform": _T16,
        f"{P}beam_inclination.min": pa.float64(),
        f"{P}beam_inclination.max": pa.float64(),
        f"{P}beam_inclination.values": pa.list_(pa.float64()),
    }
    _write(root, "lidar_calibration", seg, cols, types)


def _write_lidar_scans(root: Path, seg: str, frames: list[SimFrame]) -> None:
    """The lidar, lidar_camera_projection and lidar_pose components: every LiDAR's range images."""
    laser_types = dict(_KEY_FRAME) | {"key.laser_name": pa.int8()}
    lidar = _keyed({"key.laser_name": []})
    pose = _keyed({"key.laser_name": []})
    proj = _keyed({"key.laser_name": []})
    for r in (1, 2):
        for c in ("values", "shape"):
            lidar[f"[LiDARComponent].range_image_return{r}.{c}"] = []
            proj[f"[LiDARCameraProjectionComponent].range_image_return{r}.{c}"] = []
    pose["[LiDARPoseComponent].range_image_return1.values"] = []
    pose["[LiDARPoseComponent].range_image_return1.shape"] = []
    for s in frames:
        ts = s.frame.timestamp_micros
        for name, las in s.lasers.items():
            for tab in (lidar, proj):
                tab["key.segment_context_name"].append(seg)
                tab["key.frame_timestamp_micros"].append(ts)
                tab["key.laser_name"].append(name)
            for r in (1, 2):
                ri = las.range_images[r - 1]
                lidar[f"[LiDARComponent].range_image_return{r}.values"].append(ri.ravel())
                lidar[f"[LiDARComponent].range_image_return{r}.shape"].append(list(ri.shape))
                cp = las.camera_projections[r - 1].astype(np.float32)
                proj[f"[LiDARCameraProjectionComponent].range_image_return{r}.values"].append(cp.ravel())
                proj[f"[LiDARCameraProjectionComponent].range_image_return{r}.shape"].append(list(cp.shape))
            if las.pixel_pose is not None:
                pose["key.segment_context_name"].append(seg)
                pose["key.frame_timestamp_micros"].append(ts)
                pose["key.laser_name"].append(name)
                pose["[LiDARPoseComponent].range_image_return1.values"].append(las.pixel_pose.ravel())
                pose["[LiDARPoseComponent].range_image_return1.shape"].append(list(las.pixel_pose.shape))
    for component, cols in (("lidar", lidar), ("lidar_camera_projection", proj), ("lidar_pose", pose)):
        types = {k: (pa.list_(pa.float32()) if k.endswith("values") else _SHAPE3) for k in cols if k.startswith("[")}
        _write(root, component, seg, cols, laser_types | types)


def _write_vehicle_pose(root: Path, seg: str, frames: list[SimFrame]) -> None:
    vpose = _keyed({"[VehiclePoseComponent].world_from_vehicle.transform": []})
    for s in frames:
        vpose["key.segment_context_name"].append(seg)
        vpose["key.frame_timestamp_micros"].append(s.frame.timestamp_micros)
        vpose["[VehiclePoseComponent].world_from_vehicle.transform"].append(s.frame_pose.ravel().tolist())
    types = dict(_KEY_FRAME) | {"[VehiclePoseComponent].world_from_vehicle.transform": _T16}
    _write(root, "vehicle_pose", seg, vpose, types)


def _write_camera_images(root: Path, seg: str, frames: list[SimFrame], camera_name_as_string: bool) -> None:
    cam_key, cam_name = _camera_column(camera_name_as_string)
    image = _keyed(
        {
            "key.camera_name": [],
            "[CameraImageComponent].image": [],
            "[CameraImageComponent].pose.transform": [],
        }
    )
    for s in frames:
        for im in s.frame.images:
            image["key.segment_context_name"].append(seg)
            image["key.frame_timestamp_micros"].append(s.frame.timestamp_micros)
            image["key.camera_name"].append(cam_name(im.name))
            image["[CameraImageComponent].image"].append(im.image)
            image["[CameraImageComponent].pose.transform"].append(list(im.pose.transform))
    im_types = dict(_KEY_FRAME) | {
        "key.camera_name": cam_key,
        "[CameraImageComponent].image": pa.binary(),
        "[CameraImageComponent].pose.transform": _T16,
    }
    _write(root, "camera_image", seg, image, im_types)


def _write_lidar_boxes(root: Path, seg: str, frames: list[SimFrame]) -> None:
    box = _keyed({"key.laser_object_id": []})
    B = "[LiDARBoxComponent]."
    for k in _BOX_FIELDS:
        box[f"{B}box.{k}"] = []
    for k in ("type", "num_lidar_points_in_box", "num_top_lidar_points_in_box"):
        box[f"{B}{k}"] = []
    box[f"{B}difficulty_level.detection"] = []
    box[f"{B}difficulty_level.tracking"] = []
    for s in frames:
        for lab in s.frame.laser_labels:
            box["key.segment_context_name"].append(seg)
            box["key.frame_timestamp_micros"].append(s.frame.timestamp_micros)
            box["key.laser_object_id"].append(lab.id)
            for k, v in zip(_BOX_FIELDS, _box_values(lab.box), strict=True):
                box[f"{B}box.{k}"].append(v)
            box[f"{B}type"].append(lab.type)
            box[f"{B}num_lidar_points_in_box"].append(lab.num_lidar_points_in_box)
            box[f"{B}num_top_lidar_points_in_box"].append(lab.num_top_lidar_points_in_box)
            box[f"{B}difficulty_level.detection"].append(lab.detection_difficulty_level)
            box[f"{B}difficulty_level.tracking"].append(lab.tracking_difficulty_level)
    bx_types = dict(_KEY_FRAME) | {"key.laser_object_id": pa.string()}
    for k in box:
        if k.startswith(B):
            bx_types[k] = pa.int8() if k.endswith(("type", "detection", "tracking")) else pa.float64()
    bx_types[f"{B}num_lidar_points_in_box"] = pa.int64()
    bx_types[f"{B}num_top_lidar_points_in_box"] = pa.int64()
    _write(root, "lidar_box", seg, box, bx_types)


def _write_synced_boxes(root: Path, seg: str, frames: list[SimFrame]) -> None:
    S = "[LiDARCameraSyncedBoxComponent]."
    synced = _keyed({"key.laser_object_id": [], f"{S}most_visible_camera_name": []})
    for k in _BOX_FIELDS:
        synced[f"{S}camera_synced_box.{k}"] = []
    for s in frames:
        for lab in s.frame.laser_labels:
            if not lab.HasField("camera_synced_box"):
                continue
            synced["key.segment_context_name"].append(seg)
            synced["key.frame_timestamp_micros"].append(s.frame.timestamp_micros)
            synced["key.laser_object_id"].append(lab.id)
            synced[f"{S}most_visible_camera_name"].append(waymo_protos.CameraName[lab.most_visible_camera_name])
            for k, v in zip(_BOX_FIELDS, _box_values(lab.camera_synced_box), strict=True):
                synced[f"{S}camera_synced_box.{k}"].append(v)
    sy_types = dict(_KEY_FRAME) | {
        "key.laser_object_id": pa.string(),
        f"{S}most_visible_camera_name": pa.int8(),
    }
    sy_types |= {k: pa.float64() for k in synced if k.startswith(f"{S}camera_synced_box")}
    _write(root, "lidar_camera_synced_box", seg, synced, sy_types)
