"""One Waymo frame -> one store record: the pure part of the Waymo converter (reading is in :mod:`.convert`).

The record is built for the FRONT camera (CONVENTIONS.md, converters/waymo/README.md):

- ``image`` (decoded, undistorted pixels) or ``image_bytes`` (the undistorted image re-encoded as JPEG), at
  ``image_scale`` of the raw size. Undistortion and scaling are ONE remap whose target camera is
  ``K' = A K`` with ``A = crop_resize_affine(0, 0, s)`` (u' = s (u + 0.5) - 0.5), so ``K'`` is exact by
  construction; below s = 0.5 the raw image is first halved by 2 x 2 averaging (exact for even sizes; the
  distortion model is unchanged by it, only ``K_raw`` is scaled) so that the bilinear remap never skips
  source pixels.
- ``points`` (N, 4) float32 x, y, z, intensity in the VEHICLE frame at the frame's timestamp (the dataset's
  own intensity values, not normalised), every laser, the first return (and the second on request), the TOP
  LiDAR's per-pixel poses applied; ``laser`` (N,) uint8, the row of ``lidar_origins`` (LaserName - 1 order:
  TOP, FRONT, SIDE_LEFT, SIDE_RIGHT, REAR) of each point. x, y, z are rounded to ``point_quantum`` (if not
  0). Kept (``points``, default "grid"): the points that can change a label set of the conversion
  (their segment from their ray origin meets the set's grid, or they project into the camera window within
  the set's depth range; :mod:`.points`), so that the stored labels are those of all the points.
- the label sets, equal to :func:`occdata.labels.make_labels` on the stored points mapped by
  ``lidar_to_frame``, each ray starting at ``lidar_origins[laser]``: exactly what the store holds, so that a
  label set made again from the store (``occdata labels``, augmentations) equals the converted one
  (:func:`record_labels` gives each kernel only the points that can change its result).
- objects: the laser labels of vehicles, pedestrians, cyclists and signs that reach into the stored image.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass

import cv2
import numpy as np
from zarr.codecs import BloscCodec, BytesCodec, TransposeCodec

from occdata.classes import WAYMO_CLASS_OF_TYPE as CLASS_OF_TYPE
from occdata.formats.waymo_protos import LASER_NAME_OF
from occdata.geometry import box_corners, boxes_to_kitti, points_in_boxes, transform_points, wrap_angle
from occdata.geometry.camera import affine_intrinsics, crop_resize_affine
from occdata.geometry.fixed_order import arctan2
from occdata.geometry.rolling_shutter import points_at_capture
from occdata.labels.config import LabelConfig
from occdata.labels.stage import make_labels, stored_labels
from occdata.sample import Camera, Points
from occdata.store import ArraySpec
from occdata.store.point_codec import QuantizedDeltaCodec

from .frame import (
    FrontCamera,
    FrontLabels,
    decode_jpeg,
    front_camera,
    front_labels,
    projected_extent,
    undistort_image,
)
from .model import WaymoFrame
from .points import (
    CAMERA_WINDOW_MARGIN,
    SELECTIONS,
    SelectionGeometry,
    camera_bit,
    frame_points,
    grid_bit,
    point_flags,
    round_mantissa,
    select_points,
    selection_mask,
)
from .rolling_shutter import CAPTURE_TIME_QUANTUM, ShutterMotion, boxes_as_seen, shutter_motion

__all__ = [
    "CLASS_OF_TYPE",
    "IMAGE_FORMATS",
    "STORE_SPECS",
    "points_codec",
    "store_specs",
    "RecordOptions",
    "SegmentContext",
    "frame_id_of",
    "frame_points",
    "frame_record",
    "record_labels",
    "objects_columns",
    "scaled_camera",
]


IMAGE_FORMATS = ("jpeg", "raw")

UNKNOWN_OCCLUSION = -1
"""Waymo labels carry no occlusion level: the ``occlusion`` column is -1 for every object."""


CAMERAS = ("FRONT", "FRONT_LEFT", "FRONT_RIGHT", "SIDE_LEFT", "SIDE_RIGHT")
"""The five cameras, in Waymo's ``CameraName`` order."""


@dataclass(frozen=True)
class RecordOptions:
    """How a frame is turned into a record.

    Parameters
    ----------
    image_scale : the stored image's size relative to the raw FRONT image, in (0, 1] (0.5: 960 x 640).
    image_format : "jpeg" (the undistorted image re-encoded, ``image_bytes``) or "raw" (decoded pixels,
        ``image``, compressed by the store).
    jpeg_quality : JPEG quality of "jpeg" (OpenCV's 4:2:0 encoder).
    returns : the LiDAR returns stored: (0,) first only, (0, 1) both.
    use_synced : use ``camera_synced_box`` where present (Waymo's box for camera-only detection).
    point_quantum : 0.004 (default, as the CLI's). 0: points stored exactly as converted (float32). Else the
        x, y, z are rounded to multiples of the largest power of two <= this many metres (0.004 -> 2^-8 m = 3.9 mm,
        error <= 1.95 mm, 1/80 of a 0.16 m voxel; 0.001 -> 1/1024 m); any value > 0 is accepted and this power
        of two is what the field holds after construction. The store then keeps x, y, z as integer numbers of
        quanta, differenced along the scan (:func:`store_specs`: the lossless ``occdata.quantized_delta``
        codec, a fraction of the float32 points' bytes: benchmarks/README.md, schemas/README.md "Quantized
        points"); quanta below 2^-14 m keep the float32 codec. The labels are made from the rounded points, so
        they stay exactly reproducible from the store.
    intensity_bits : intensities rounded to this many mantissa bits (1..22), for the store's compressor; 0:
        exact. Default 7: relative error <= 2^-8 (0.4 %, an 8-bit colour's step), far below a LiDAR intensity's
        own calibration. No label uses intensities, and continuous ones cost more bytes a point exact than x, y,
        z do (benchmarks/README.md; benchmarks/convert_waymo.py --noise: i.i.d. log-normal intensities, the worst
        case for a compressor).
    camera_margin : the camera window of ``points`` is the stored image grown by this fraction of its width
        and height on every side (default 0.5, :data:`.points.CAMERA_WINDOW_MARGIN`: what the default
        ``RandomCropScale`` can warp into a training image); 0: the image itself (the smallest "camera"
        store; an augmentation that shows more than the image then finds no points in its zero-filled border).
    points : which points are stored (:func:`.points.selection_mask`); the labels are made from every point
        that can change them in all three cases, so they are the same. "camera" (default): the points that
        project into the camera window (the stored image grown by ``camera_margin`` on every side) within a
        set's depth range, all that the dataset needs to make the depth index again after an augmentation
        (the voxel grid it flips, never recomputes: the sets' grids must be y-symmetric); ~36k points a
        realistic frame. "grid": these and every point whose segment from its ray origin meets a set's grid,
        so that ``occdata labels`` can make sets inside the conversion's grids from the store (~74k).
        "all": every point, for label sets on any grid later (~165k).
    camera_at_exposure : True (default): the FRONT camera is placed where it was at the picture's pose
        timestamp, in the vehicle frame of the frame's timestamp (:func:`.frame.front_camera`, ``at_exposure``):
        the ego motion between the LiDAR timestamp and the exposure (~0.5 m at 10-15 m/s) is in
        ``cam_to_frame`` and ``lidar_to_frame``, so the depth labels land where the image shows the surface.
        False: the calibration's extrinsic as it is.
    cameras : the cameras whose images become samples, in Waymo's order (default FRONT only, the paper's):
        any of :data:`CAMERAS`. Each camera's image is a sample of its own (:func:`sample_id`), with its own
        undistortion, rolling shutter, sample frame, labels and the boxes that reach into it.
    rolling_shutter : True (default): the image labels are made from each point where the rolling-shutter
        camera saw it, at its own capture time (:mod:`.rolling_shutter`; stored as ``capture_time`` and the
        camera's motion); False: the camera as a global shutter at its pose timestamp (the points as they
        are). Needs ``camera_at_exposure`` (the reference pose of the readout).
    """

    image_scale: float = 0.5
    image_format: str = "jpeg"
    jpeg_quality: int = 95
    returns: tuple[int, ...] = (0,)
    use_synced: bool = True
    point_quantum: float = 0.004
    intensity_bits: int = 7
    camera_margin: float = CAMERA_WINDOW_MARGIN
    points: str = "camera"
    camera_at_exposure: bool = True
    rolling_shutter: bool = True
    cameras: tuple[str, ...] = ("FRONT",)

    def __post_init__(self):
        s = float(self.image_scale)
        if not (0.0 < s <= 1.0):
            raise ValueError(f"image_scale must be in (0, 1], got {self.image_scale!r}")
        object.__setattr__(self, "image_scale", s)
        if self.image_format not in IMAGE_FORMATS:
            raise ValueError(f"image_format must be one of {', '.join(IMAGE_FORMATS)}, got {self.image_format!r}")
        q = int(self.jpeg_quality)
        if not (1 <= q <= 100):
            raise ValueError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality!r}")
        object.__setattr__(self, "jpeg_quality", q)
        rets = tuple(sorted({int(r) for r in self.returns}))
        if not rets or any(r not in (0, 1) for r in rets):
            raise ValueError(f"returns must be a non-empty subset of (0, 1), got {self.returns!r}")
        object.__setattr__(self, "returns", rets)
        q = float(self.point_quantum)
        if not (q >= 0.0 and math.isfinite(q)):
            raise ValueError(f"point_quantum must be >= 0 metres, got {self.point_quantum!r}")
        object.__setattr__(self, "point_quantum", 2.0 ** math.floor(math.log2(q)) if q > 0 else 0.0)
        b = int(self.intensity_bits)
        if b != self.intensity_bits or not (0 <= b <= 22):
            raise ValueError(f"intensity_bits must be an integer in 0..22 (0: exact), got {self.intensity_bits!r}")
        object.__setattr__(self, "intensity_bits", b)
        m = float(self.camera_margin)
        if not (m >= 0.0 and math.isfinite(m)):
            raise ValueError(f"camera_margin must be a finite fraction >= 0, got {self.camera_margin!r}")
        object.__setattr__(self, "camera_margin", m)
        if self.points not in SELECTIONS:
            raise ValueError(f"points must be one of {', '.join(SELECTIONS)}, got {self.points!r}")
        object.__setattr__(self, "camera_at_exposure", bool(self.camera_at_exposure))
        object.__setattr__(self, "rolling_shutter", bool(self.rolling_shutter))
        names = (self.cameras,) if isinstance(self.cameras, str) else tuple(self.cameras)
        unknown = [c for c in names if c not in CAMERAS]
        if not names or unknown:
            raise ValueError(f"cameras must be a non-empty list of {', '.join(CAMERAS)}, got {list(names)!r}")
        object.__setattr__(self, "cameras", tuple(c for c in CAMERAS if c in names))  # Waymo's order
        if self.rolling_shutter and not self.camera_at_exposure:
            raise ValueError(
                "rolling_shutter needs camera_at_exposure (the readout is timed from the picture's pose); "
                "use rolling_shutter=False with camera_at_exposure=False"
            )

    def to_dict(self) -> dict:
        return dataclasses.asdict(self) | {"returns": list(self.returns), "cameras": list(self.cameras)}


POINTS_CODEC_EXACT = (
    BytesCodec(),
    BloscCodec(cname="zstd", clevel=2, shuffle="bitshuffle", typesize=16, blocksize=1 << 18),
)
"""The points' codec of ``point_quantum=0`` (float32 as converted): zstd-2, bit-shuffled by 16-byte rows
(``typesize=16``: each column's bits together), in 256 KiB Blosc blocks. On real-size simulated frames
(benchmarks/convert_waymo.py) smaller than by 4-byte elements and than the default zstd-5 byte shuffle, which
is far slower to encode; in 256 KiB blocks as small as zstd-3 in Blosc's own, and faster to encode (the
figures: benchmarks/README.md)."""

MIN_FILTERED_QUANTUM = 2.0**-14
"""The smallest ``point_quantum`` stored with the ``occdata.quantized_delta`` filter: the filter holds
coordinates up to 2^24 quanta (1024 m at 2^-14 m, 65 km at 2^-8 m) and refuses others, so finer quanta keep
:data:`POINTS_CODEC_EXACT` (which gains little from such fine rounding anyway)."""

VOXELS_CODEC = (
    TransposeCodec(order=(0, 3, 1, 2)),
    BytesCodec(),
    BloscCodec(cname="zstd", clevel=1, shuffle="bitshuffle", blocksize=1 << 20),
)
"""The voxel grid stored as (Z, X, Y) (zarr's ``transpose`` codec), bit-shuffled, zstd-1 in 1 MiB blocks: on
realistic simulated frames (benchmarks/convert_waymo.py) smaller than (X, Y, Z) without shuffle at zstd-3 (the
previous setting). With the bit shuffle the three values (-1, 0, 1 as int8) become bit planes of "known" and
"occupied", and along Z (25 voxels) a column's planes are runs.
The price is at reading: transposing back is a strided copy, so a grid reads slower and OccDataset on a Waymo
store serves fewer samples/s (benchmarks/loader_waymo.py). zstd-1, not 5: a five-camera conversion encodes
five grids a frame, and zstd-5 took 24 ms a grid against 10 for 8 % more bytes (~2.5 KiB, under 1 % of a
sample; benchmarks/README.md, cameras.py)."""


CAPTURE_TIME_CODEC = (
    QuantizedDeltaCodec(quantum=CAPTURE_TIME_QUANTUM, columns=1, nan=True),
    BytesCodec(),
    BloscCodec(cname="zstd", clevel=2, shuffle="shuffle"),
)
"""``capture_time``: float32 seconds in multiples of 2^-22 s, smooth along the scan, NaN where the camera does
not see a point: stored as zigzag differences of quanta along the scan (``occdata.quantized_delta`` with its
NaN code), byte-shuffled zstd-2: 1.15 B a point against 1.66 as float32 (zstd-5 as float32: 1.62, and 6 ms a
sample against 1; benchmarks/README.md, rolling_shutter.py)."""


def points_codec(point_quantum: float) -> tuple:
    """The codec of ``points`` for points rounded to ``point_quantum`` metres (a power of two, or 0: exact).

    Quantized points (2^-14 m <= quantum): the x, y, z as int32 differences of quanta along the scan
    (:mod:`occdata.store.point_codec`), the intensity as its float32 bits, then Blosc zstd-2 bit-shuffled by
    16-byte rows in 1 MiB blocks (one block per 2^16-row chunk). On the first returns of real-size
    ``realistic`` simulated frames (``benchmarks/store_codecs.py --waymo-points``): smaller than
    :data:`POINTS_CODEC_EXACT` on the same points in about the same encode time; zstd-3 and zstd-5 are barely
    smaller and slower to encode, Blosc by 4-byte items larger (the figures: benchmarks/README.md;
    schemas/README.md, "Quantized points").
    """
    q = float(point_quantum)
    if q == 0.0 or q < MIN_FILTERED_QUANTUM:
        return POINTS_CODEC_EXACT
    return (
        QuantizedDeltaCodec(quantum=q, columns=3),
        BytesCodec(),
        BloscCodec(cname="zstd", clevel=2, shuffle="bitshuffle", typesize=16, blocksize=1 << 20),
    )


def store_specs(options: RecordOptions | None = None) -> tuple[ArraySpec, ...]:
    """The array specs of a Waymo store written with ``options`` (default: ``RecordOptions()``), where they
    differ from the store's defaults (codecs only; kind, dtype and shape are the defaults'): ``points``
    (:func:`points_codec` of ``options.point_quantum``) and the voxel grids (:data:`VOXELS_CODEC`).

    Raises
    ------
    ValueError
        ``options.point_quantum`` is not a power of two that float32 holds (RecordOptions derives one).
    """
    options = RecordOptions() if options is None else options
    return (
        ArraySpec("points", "ragged", np.float32, (None,), codecs=points_codec(options.point_quantum)),
        ArraySpec("labels/*/voxel_occupancy", "fixed", np.int8, (None, None, None), fill_value=-1, codecs=VOXELS_CODEC),
        ArraySpec("capture_time", "ragged", np.float32, (), codecs=CAPTURE_TIME_CODEC),
    )


STORE_SPECS = store_specs(RecordOptions())
"""The specs of the default options (2^-8 m quanta). They refuse points off that grid (finer quanta; coarser
powers of two are multiples of it): a conversion passes ``store_specs(options)``."""


def conversion_key(options: RecordOptions, label_sets: dict[str, LabelConfig], sample_interval: int) -> str:
    """A short hash of everything that decides a part's content besides its input (options, label sets,
    frame sampling): a reused part must have been written with the same key."""
    blob = json.dumps(
        {
            "options": options.to_dict(),
            "label_sets": {k: v.key for k, v in sorted(label_sets.items())},
            "sample_interval": int(sample_interval),
        },
        sort_keys=True,
    ).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


def frame_id_of(frame: WaymoFrame) -> str:
    """The dataset's own id of a frame: ``<segment>/<timestamp_micros>``."""
    return f"{frame.segment}/{int(frame.timestamp_micros)}"


def sample_id(frame: WaymoFrame, camera: str, cameras: tuple[str, ...]) -> str:
    """A sample's ``frame_id``: the frame's id for a FRONT-only store (as stores always had), else
    ``<segment>/<timestamp_micros>/<CAMERA>``."""
    fid = frame_id_of(frame)
    return fid if cameras == ("FRONT",) else f"{fid}/{camera}"


def scaled_camera(cam: FrontCamera, scale: float) -> tuple[FrontCamera, int]:
    """The FRONT camera of the stored image: ``K' = A K``, size ``round(s W) x round(s H)``.

    Returns
    -------
    camera : a :class:`FrontCamera` whose ``K``, ``width``, ``height`` are those of the stored image and whose
        ``K_raw`` is that of the raw image after ``halvings`` 2 x 2 reductions; its
        :meth:`~FrontCamera.undistortion_maps` undistort and scale in one remap.
    halvings : how many times the raw image is halved (2 x 2 mean) before the remap (0 for s >= 0.5).
    """
    A = crop_resize_affine(0.0, 0.0, scale)
    K = affine_intrinsics(cam.K, A)
    width, height = int(round(cam.width * scale)), int(round(cam.height * scale))
    pre, halvings, w, h = 1.0, 0, cam.width, cam.height
    while pre > 2.0 * scale and w % 2 == 0 and h % 2 == 0:
        pre, halvings, w, h = pre / 2.0, halvings + 1, w // 2, h // 2
    K_raw = affine_intrinsics(cam.K_raw, crop_resize_affine(0.0, 0.0, pre)) if halvings else cam.K_raw
    return dataclasses.replace(cam, K=K, width=width, height=height, K_raw=K_raw), halvings


class SegmentContext:
    """What the frames of one segment share: the undistortion maps of each camera, by calibration, and the
    last frame's LiDAR points (every camera's sample of a frame has the same).

    The maps are costly to make (benchmarks/README.md); a segment has one calibration, so they are made once.
    """

    def __init__(self, options: RecordOptions):
        self.options = options
        self._maps: dict[bytes, tuple[tuple[np.ndarray, np.ndarray], int]] = {}
        self._points: tuple[object, tuple, tuple[np.ndarray, np.ndarray]] | None = None

    def points(self, frame: WaymoFrame, row_of: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """:func:`.points.frame_points` of ``frame`` (vehicle frame, the stored values), made once per frame for
        all its cameras. The arrays are shared: do not modify them."""
        key = (tuple(sorted(row_of.items())), self.options.returns, self.options.point_quantum)
        if self._points is None or self._points[0] is not frame or self._points[1] != key:
            self._points = (frame, key, frame_points(frame, self.options.returns, row_of, self.options.point_quantum))
        return self._points[2]

    def camera(self, cam: FrontCamera) -> tuple[FrontCamera, tuple[np.ndarray, np.ndarray], int]:
        """The stored image's camera, its undistortion maps (fixed point, ``cv2.CV_16SC2``) and halvings."""
        scaled, halvings = scaled_camera(cam, self.options.image_scale)
        key = b"".join(
            np.ascontiguousarray(a, dtype=np.float64).tobytes()
            for a in (scaled.K_raw, scaled.distortion, scaled.K, np.array([scaled.width, scaled.height]))
        )
        hit = self._maps.get(key)
        if hit is None:
            hit = (scaled.undistortion_maps(cv2.CV_16SC2), halvings)
            self._maps[key] = hit
        return scaled, hit[0], hit[1]

    def image(self, frame: WaymoFrame, cam: FrontCamera, rgb: bool = True) -> tuple[np.ndarray, FrontCamera]:
        """The stored (undistorted, scaled) RGB image of the frame (BGR with ``rgb=False``) and its camera.

        The remap and the 2 x 2 means treat the channels alike, so BGR here is the RGB image's channels
        reversed, exactly."""
        scaled, maps, halvings = self.camera(cam)
        img = decode_jpeg(cam.jpeg, frame.source, rgb=rgb)
        if img.shape[:2] != (cam.height, cam.width):
            raise frame.source.error(
                f"the FRONT image is {img.shape[1]} x {img.shape[0]} pixels but its calibration says "
                f"{cam.width} x {cam.height}"
            )
        for _ in range(halvings):
            img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)
        return undistort_image(img, maps), scaled


def lidar_origins(frame: WaymoFrame, lidar_to_frame: np.ndarray) -> tuple[np.ndarray, dict[int, int]]:
    """The calibrated LiDARs' positions in the sample frame, (L, 3), and LaserName -> row."""
    names = sorted(frame.laser_calibrations)
    if not names:
        raise frame.source.error("the frame has no LiDAR calibration")
    pos = np.stack([frame.laser_calibrations[n].extrinsic[:3, 3] for n in names])
    return transform_points(lidar_to_frame, pos), {n: k for k, n in enumerate(names)}


def record_labels(
    points_frame: np.ndarray,
    point_origins: np.ndarray,
    flags: np.ndarray,
    s: int,
    cam: FrontCamera,
    image_size: tuple[int, int],
    config: LabelConfig,
    image_points: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The label stage (:func:`occdata.labels.stage.make_labels`) on the stored points, given each label only
    the points that can change it.

    Parameters
    ----------
    points_frame : (N, 3) float64, the stored points in the sample frame.
    point_origins : (N, 3) float64 each point's LiDAR position, sample frame.
    flags : (N,) uint32 :func:`.points.point_flags` of the stored points; ``s`` the label set's bit index.
    cam, image_size : the stored image's camera and (H, W).
    image_points : (N, 3) float64, each point where the image shows it (rolling shutter,
        :func:`occdata.geometry.rolling_shutter.points_at_capture`; NaN rows: not seen): the depth index is
        made from these; None: from ``points_frame``.

    Returns
    -------
    {"depth_index", "voxel_occupancy"}, equal to the label stage on all N points (which is
    what ``occdata labels`` recomputes from the store): the depth index ignores points outside the image or
    the depth range, and the voxel kernel clips every segment to the grid, so the points left out add
    nothing; they only cost the kernels time (the voxel traversal's clipping of ~200k segments that miss).
    """

    def subset(a: np.ndarray, sel: np.ndarray) -> np.ndarray:
        # "grid" stores nearly only grid points: no 8 MB copy then; np.compress: ~7x a[sel] on (N, 3) rows
        return a if sel.all() else np.compress(sel, a, axis=0)

    in_grid = (flags & np.uint32(grid_bit(s))) != 0  # one mask for the points and their origins
    seen = points_frame if image_points is None else image_points
    in_camera = subset(seen, (flags & np.uint32(camera_bit(s))) != 0)
    if image_points is not None:
        in_camera = in_camera[np.isfinite(in_camera[:, 0])]
    # the label stage, with the points each label can use: the grid's for the voxels, the camera's seen ones
    points = Points(subset(points_frame, in_grid), subset(point_origins, in_grid), seen=in_camera)
    return make_labels(stored_labels(config), config, Camera(cam.K, cam.cam_to_frame, image_size), points)


def objects_columns(
    labels: FrontLabels, cam: FrontCamera, points_frame: np.ndarray, frame_id: str, frame: WaymoFrame
) -> dict[str, np.ndarray]:
    """The objects-table columns of one frame: the stored classes that reach into the stored image.

    ``difficulty`` is Waymo's LEVEL (1 / 2); ``num_lidar_points`` the dataset's own count (all lasers and
    returns, what the LEVEL uses), ``num_stored_points`` the stored points inside the sample-frame box;
    ``no_points`` flags boxes without any LiDAR point (Waymo's evaluation ignores them; ``ignore`` stays False
    so that the dataset returns them); ``truncation`` is 1 - the visible fraction of the projected box's area;
    ``alpha`` and ``rotation_y`` are KITTI's angles in the OpenCV camera of the image.
    """
    keep = labels.in_fov & np.isin(labels.types, list(CLASS_OF_TYPE))
    sel = labels.select(keep)
    n = len(sel)
    idx = np.flatnonzero(keep)
    boxes = sel.boxes_3d
    corners_cam = transform_points(cam.vehicle_to_cam, box_corners(sel.boxes_vehicle).reshape(-1, 3))
    full = projected_extent(corners_cam.reshape(-1, 8, 3), cam.K)
    b2d = sel.boxes_2d
    with np.errstate(invalid="ignore", divide="ignore"):
        area = (b2d[:, 2] - b2d[:, 0]) * (b2d[:, 3] - b2d[:, 1])
        full_area = (full[:, 2] - full[:, 0]) * (full[:, 3] - full[:, 1])
        visible = np.where(full_area > 0, area / full_area, 0.0)
    truncation = np.clip(1.0 - visible, 0.0, 1.0)
    location, _, rotation_y = boxes_to_kitti(boxes, cam.cam_to_frame) if n else (np.zeros((0, 3)),) * 2 + (np.zeros(0),)
    alpha = wrap_angle(rotation_y - arctan2(location[:, 0], location[:, 2])) if n else np.zeros(0)
    stored = points_in_boxes(points_frame, boxes).astype(np.int32) if n else np.zeros(0, np.int32)
    ll = frame.laser_labels
    return {
        "frame_id": np.full(n, frame_id, dtype=object),
        "class_name": np.asarray([CLASS_OF_TYPE[int(t)] for t in sel.types], dtype=object),
        "box_3d": boxes,
        "box_2d": b2d,
        "ignore": np.zeros(n, dtype=bool),
        "difficulty": sel.level.astype(np.int8),
        "num_lidar_points": sel.num_lidar_points.astype(np.int32),
        "no_points": sel.zero_points.astype(bool),
        "num_stored_points": stored,
        "num_top_lidar_points": np.asarray(ll.num_top_lidar_points, dtype=np.int32)[idx],
        "detection_difficulty": np.asarray(ll.detection_difficulty, dtype=np.int8)[idx],
        "truncation": truncation.astype(np.float32),
        "occlusion": np.full(n, UNKNOWN_OCCLUSION, dtype=np.int8),
        "alpha": np.asarray(alpha, dtype=np.float64),
        "rotation_y": wrap_angle(np.asarray(rotation_y, dtype=np.float64)),
        "object_id": np.asarray(sel.ids, dtype=object),
        "waymo_type": sel.types.astype(np.int8),
        "camera_synced": sel.synced.astype(bool),
        "box_3d_vehicle": sel.boxes_vehicle,
        "speed": np.asarray(ll.speed, dtype=np.float64).reshape(-1, 3)[idx],
        "accel": np.asarray(ll.accel, dtype=np.float64).reshape(-1, 3)[idx],
    }


def _encode_jpeg(image: np.ndarray, quality: int, frame: WaymoFrame, bgr: bool = False) -> np.ndarray:
    """JPEG bytes of an RGB image (OpenCV's BGR order with ``bgr=True``), (n,) uint8."""
    bgr_image = image if bgr else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", bgr_image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 RGB image
        raise frame.source.error("the undistorted FRONT image could not be encoded as JPEG")
    return np.asarray(buf, dtype=np.uint8).reshape(-1)


def frame_record(
    frame: WaymoFrame,
    split: str,
    index_in_segment: int,
    label_sets: dict[str, LabelConfig],
    context: SegmentContext,
    source_file: str = "",
    conversion: str = "",
    camera: str = "FRONT",
) -> dict:
    """Convert one camera's image of one decoded frame (LiDAR decoded, camera projections not needed) into a
    store FrameRecord (a sample).

    Parameters
    ----------
    frame : the frame (:func:`.read_v1_frames`, :meth:`.V2Segment.frames`).
    split : "train", "val" or "test".
    index_in_segment : the frame's 0-based index in its segment (record order for v1, timestamp order for v2).
    label_sets : name -> configuration of every label set to make.
    context : the segment's shared state (undistortion maps) and the :class:`RecordOptions`.
    source_file : the file name recorded in the frames table.
    conversion : the :func:`conversion_key`, recorded so that a resumed run can check a reused part.
    camera : which camera's image (one of :data:`CAMERAS`).

    Returns
    -------
    {"frame": row, "calibration": row, "objects": columns, "arrays": name -> array}.

    Raises
    ------
    InputError
        Naming the frame's file and record: no FRONT camera or calibration, an undecodable image or one of
        another size than its calibration, range images inconsistent with their calibration.
    """
    options = context.options
    cam = front_camera(frame, camera, at_exposure=options.camera_at_exposure)
    jpeg = options.image_format == "jpeg"
    image, scaled = context.image(frame, cam, rgb=not jpeg)  # JPEG: decoded, remapped, encoded in BGR
    height, width = image.shape[:2]
    origins, row_of = lidar_origins(frame, cam.lidar_to_frame)
    stored = _stored_points(frame, cam, scaled, row_of, origins, (height, width), label_sets, context)
    sel, points = stored.selection, stored.points

    arrays: dict[str, np.ndarray] = {"points": points, "laser": stored.laser, "capture_time": stored.capture}
    if jpeg:
        arrays["image_bytes"] = _encode_jpeg(image, options.jpeg_quality, frame, bgr=True)
    else:
        arrays["image"] = np.ascontiguousarray(image)
    for s, (name, config) in enumerate(label_sets.items()):
        labels = record_labels(
            sel.points_frame, sel.origins, sel.flags, s, scaled, (height, width), config, stored.image_points
        )
        for key, value in labels.items():
            arrays[f"labels/{name}/{key}"] = value

    fid = sample_id(frame, camera, options.cameras)
    fl = front_labels(
        frame.laser_labels,
        scaled,
        use_synced=options.use_synced,
        as_seen=lambda boxes: boxes_as_seen(boxes, frame, cam, stored.motion),
        image_time=frame.images[cam.name].pose_timestamp - frame.timestamp_micros * 1e-6,
    )
    objects = objects_columns(fl, scaled, stored.points_frame, fid, frame)
    sample = {"frame_id": fid, "camera": camera, "split": split, "frame_in_segment": np.int32(index_in_segment)}
    sample.update(height=height, width=width, num_objects=len(objects["class_name"]))
    row = _frame_row(frame, cam, scaled, origins, stored, sample, options, source_file, conversion)
    return {"frame": row, "calibration": _calibration_row(frame, cam, fid), "objects": objects, "arrays": arrays}


@dataclass(frozen=True)
class _StoredPoints:
    """The points a sample stores, and what the labels and the tables are made from.

    Attributes
    ----------
    points, laser, capture, points_frame : the stored points (N, 4) float32, their LiDAR (N,), capture times
        (N,) and coordinates in the sample frame (N, 3): every point that can change a label (``grid``, also for
        ``camera``, which stores the camera window's only), or every point (``all``).
    selection : the selection the labels are made from (:func:`.points.select_points`).
    image_points : (N, 3) where the image shows the selection's points (NaN rows: not seen).
    motion : the camera's rolling-shutter motion.
    n_raw : the frame's points before any selection.
    """

    points: np.ndarray
    laser: np.ndarray
    capture: np.ndarray
    points_frame: np.ndarray
    selection: object
    image_points: np.ndarray
    motion: ShutterMotion
    n_raw: int


def _stored_points(frame, cam, scaled, row_of, origins, image_shape, label_sets, context) -> _StoredPoints:
    """The frame's points selected as ``context.options.points`` asks, flagged per label set (camera window,
    grid), with their capture times and where the rolling-shutter image shows them."""
    options = context.options
    xyzi, laser = context.points(frame, row_of)
    n_raw = len(xyzi)
    geometry = SelectionGeometry.of(
        label_sets, cam.lidar_to_frame, origins, scaled.cam_to_frame, scaled.K, image_shape, options.camera_margin
    )
    flags = point_flags(xyzi, laser, geometry)
    motion = shutter_motion(frame, cam, xyzi, image_shape, scaled.K, options.camera_margin, options.rolling_shutter)
    # the labels see exactly the stored coordinates (what `occdata labels` and the dataset will read back):
    # points_frame is transform_points(lidar_to_frame, points[:, :3]), bit for bit, and so are the points where
    # the image shows them, made once here for the flags and the labels. "camera" stores only the camera
    # window's points but makes the labels from every point that can change them, as "grid" does.
    seen = _seen_points(xyzi, cam, motion)
    flags = _with_seen_camera_bits(flags, laser, seen, motion, geometry, len(label_sets))
    selection = "grid" if options.points == "camera" else options.points
    sel = select_points(xyzi, laser, flags, selection, geometry)
    kept = selection_mask(flags, selection, len(label_sets))
    capture, image_points = motion.capture_time[kept], np.compress(kept, seen, axis=0)
    points, laser, points_frame = sel.points, sel.laser, sel.points_frame
    if options.points == "camera":
        window = selection_mask(sel.flags, "camera", len(label_sets))
        points, points_frame = np.compress(window, points, axis=0), np.compress(window, points_frame, axis=0)
        laser, capture = laser[window], capture[window]
    if options.intensity_bits:
        round_mantissa(points[:, 3], options.intensity_bits)
    return _StoredPoints(points, laser, capture, points_frame, sel, image_points, motion, n_raw)


def _frame_row(frame, cam, scaled, origins, stored, sample, options, source_file, conversion) -> dict:
    """The sample's row of the frames table (``sample``: its id, camera, split, index, image size, objects)."""
    stats = frame.stats
    names = sorted(frame.laser_calibrations)
    return {
        "frame_id": sample["frame_id"],
        "camera": sample["camera"],
        "split": sample["split"],
        "sequence": frame.segment,
        "timestamp": np.int64(frame.timestamp_micros),
        "image_height": np.int32(sample["height"]),
        "image_width": np.int32(sample["width"]),
        "K": scaled.K,
        "lidar_to_frame": cam.lidar_to_frame,
        "cam_to_frame": cam.cam_to_frame,
        "lidar_origins": origins,
        "num_points": np.int64(len(stored.points)),
        "num_points_raw": np.int64(stored.n_raw),
        "num_objects": np.int32(sample["num_objects"]),
        "frame_in_segment": sample["frame_in_segment"],
        "source_file": source_file,
        "source_record": np.int32(frame.source.record or 0),
        "pose": np.asarray(frame.pose, dtype=np.float64),
        "vehicle_to_image_time": cam.vehicle_to_image_time,
        "camera_velocity": stored.motion.velocity,
        "camera_angular_velocity": stored.motion.angular_velocity,
        "image_scale": np.float64(options.image_scale),
        "point_quantum": np.float64(options.point_quantum),
        "point_selection": options.points,
        "camera_margin": np.float64(options.camera_margin),
        "lidar_names": ",".join(LASER_NAME_OF.get(n, str(n)) for n in names),
        "time_of_day": str(stats.get("time_of_day", "")),
        "location": str(stats.get("location", "")),
        "weather": str(stats.get("weather", "")),
        "conversion": conversion,
    }


def _calibration_row(frame: WaymoFrame, cam: FrontCamera, fid: str) -> dict:
    """The sample's row of the calibration table: the raw camera and every LiDAR's extrinsic."""
    names = sorted(frame.laser_calibrations)
    return {
        "frame_id": fid,
        "camera_intrinsic": cam.intrinsic,
        "camera_extrinsic": cam.extrinsic,
        "camera_width": np.int32(cam.width),
        "camera_height": np.int32(cam.height),
        "K_raw": cam.K_raw,
        "vehicle_to_cam": cam.vehicle_to_cam,
        "lidar_extrinsics": np.stack([frame.laser_calibrations[n].extrinsic for n in names]),
    }


def _seen_points(xyzi: np.ndarray, cam: FrontCamera, motion: ShutterMotion) -> np.ndarray:
    """(N, 3) each point where the image shows it, sample frame (NaN rows: not seen), exactly as a reader makes
    them from the stored ``points``, ``capture_time`` and camera motion (:func:`occdata.sample_reader.read_points`)."""
    # every row at once: a NaN capture time makes its row NaN, and the finite rows are the same floats
    return points_at_capture(
        transform_points(cam.lidar_to_frame, xyzi[:, :3]),
        motion.capture_time,
        cam.cam_to_frame[:3, 3],
        motion.velocity,
        motion.angular_velocity,
    )


def _with_seen_camera_bits(
    flags: np.ndarray,
    laser: np.ndarray,
    seen: np.ndarray,
    motion: ShutterMotion,
    geometry: SelectionGeometry,
    n_sets: int,
) -> np.ndarray:
    """``flags`` with the camera bits also of the points whose rolling-shutter position ``seen`` is in the camera
    window (a point the readout moves into the window must be kept and labelled like one that is there)."""
    moving = np.flatnonzero(np.isfinite(motion.capture_time) & (motion.capture_time != 0))
    if not len(moving):
        return flags
    # the seen points are in the sample frame already: tested there (the identity for lidar_to_frame)
    in_frame = dataclasses.replace(geometry, lidar_to_frame=np.eye(4))
    camera_bits = np.uint32(sum(camera_bit(s) for s in range(n_sets)))
    out = flags.copy()
    out[moving] |= point_flags(seen.take(moving, axis=0), laser[moving], in_frame, camera_only=True) & camera_bits
    return out
