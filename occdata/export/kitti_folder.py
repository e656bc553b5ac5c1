"""A store written out as a KITTI 3D object folder, so that codebases that read only KITTI train on any store.

The folder (``occdata export kitti STORE OUT``)::

    OUT/
      training/  image_2/NNNNNN.png  calib/NNNNNN.txt  velodyne/NNNNNN.bin  label_2/NNNNNN.txt
                 label_2_extra/NNNNNN.txt  [depth_2/NNNNNN.png]
      testing/   image_2/  calib/  velodyne/  [depth_2/]        (the frames of split test)
      ImageSets/ train.txt  val.txt  trainval.txt  test.txt    (and one list for any other split)
      frame_ids.txt   README.txt

One KITTI frame per store row (a Waymo store of several cameras: one per camera sample). What each file holds:

- **KITTI store**: the KITTI files back. ``image_2`` the stored PNG bytes when the store kept them
  (``--image-format png``), else the stored pixels as PNG (the same pixels); ``velodyne`` the stored rows, byte
  for byte (every row of the file for a store converted with ``--points all``, the x > 0 half-space by
  default); ``calib`` the stored calibration with Tr_imu_to_velo (identity where the file had none), written as
  KITTI writes it (``%.12e``: the file's own text); ``label_2`` the stored label_2 columns, DontCare included,
  with KITTI's 2 decimals (the file's own text). The ids are the store's frame ids.
- **Waymo store** (the CaDDN / DID-M3D protocol): ``image_2`` the stored (undistorted, scaled) image; ``calib`` P2 =
  [K | 0] with the stored K (P0, P1, P3 the same), R0_rect = I, Tr_velo_to_cam = the stored vehicle -> OpenCV
  camera transform ``inverse(cam_to_frame) @ lidar_to_frame`` (KITTI's camera axes), Tr_imu_to_velo = I (the
  vehicle frame stands for the IMU); numbers in their shortest exact form; ``velodyne`` the stored points
  (vehicle frame, x, y, z and the first return's intensity as Waymo gives it, not KITTI's 0-1 reflectance);
  ``label_2`` Vehicle as ``Car``, Pedestrian, Cyclist (Sign left out): the bottom centre, (h, w, l) and
  rotation_y of :func:`occdata.geometry.boxes_to_kitti` in the image camera, alpha and truncation as stored (the
  2D box's share outside the image), occlusion 0 (Waymo labels have none); numbers exact. A KITTI box of the
  folder goes back to the store's sample frame with ``kitti_to_boxes(location, hwl, ry, cam_to_frame)``.
  Ids are 000000, 000001, ... in store order, one numbering for ``training`` and ``testing`` together.
- ``label_2_extra``: one line per label_2 line, in its order, what label_2 cannot say: ``difficulty`` (KITTI
  0 easy, 1 moderate, 2 hard, -1 none; Waymo 1 LEVEL_1, 2 LEVEL_2), ``num_lidar_points``, the Waymo
  ``object_id`` and ``speed`` (x, y, z m/s, vehicle frame); ``-`` where the store has none.
- ``velodyne`` with ``--camera-points`` (a rolling-shutter store): each point where the camera saw it, its
  position at its capture time (the solve the store's labels use), the points the camera did not see left out:
  a KITTI pipeline's one-pose projection then gives the store's rolling-shutter depth labels. The points are no
  longer one instant's cloud (each is where it was when its image row was read): for the camera's labels, not
  for a LiDAR method.
- ``depth_2`` (``--depth sparse|dense``): the depth map of the stored frame (``depth_map`` or ``depth_dense`` of
  :mod:`occdata.labels.stage`, a rolling-shutter image's points where the camera saw them) as KITTI's
  depth-completion PNG: uint16 of metres x 256, 0 where none.
- ``frame_ids.txt``: ``NNNNNN <store frame id>`` a line, every exported frame, training then testing (a KITTI
  store's ids are its frame ids, the same in both folders: one line each).

The folder is written beside ``OUT`` under a hidden name and renamed to ``OUT`` when every file is written: a run
that fails or is stopped leaves no ``OUT``. Frames are written by ``workers`` processes
(:func:`occdata.pipeline.tasks.run_tasks`).
"""

from __future__ import annotations

import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from occdata.classes import KITTI_NAME_OF_WAYMO_CLASS
from occdata.errors import OccDataError
from occdata.formats.kitti_files import (
    CALIB_KEYS,
    KittiObjects,
    write_calib,
    write_depth_png,
    write_image_png,
    write_image_set,
    write_labels,
    write_velodyne,
)
from occdata.geometry.boxes import boxes_to_kitti
from occdata.geometry.fixed_order import matmul
from occdata.geometry.frame import KittiCalibration
from occdata.geometry.rigid import invert, transform_points
from occdata.labels.stage import make_labels
from occdata.progress import progress_bar
from occdata.sample_reader import read_points, read_sample
from occdata.store import Store
from occdata.store.atomic import publish_dir, remove_tree, staging_name

DEPTH_LABELS = {"sparse": "depth_map", "dense": "depth_dense"}
"""``--depth`` -> the label of :mod:`occdata.labels.stage` written as ``depth_2``."""

FRAMES_PER_JOB = 32
"""Frames a task writes at most; fewer when that leaves a worker without four tasks (the tasks then even out)."""

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_KITTI_ID = re.compile(r"\d{6}")


@dataclass(frozen=True)
class ExportFrame:
    """One frame of the folder: the store row, its KITTI id and folder (training or testing)."""

    row: int
    kitti_id: str
    folder: str
    split: str
    frame_id: str


@dataclass(frozen=True)
class ExportJob:
    """What a task writes: some frames of the store into the staging folder."""

    store: str
    staging: str
    frames: tuple[ExportFrame, ...]
    depth: str | None
    camera_points: bool = False


@dataclass(frozen=True)
class ExportReport:
    """What an export wrote."""

    out: Path
    frames: int
    seconds: float
    bytes: int


def plan_export(store: Store, splits: Sequence[str] | None = None, cameras: Sequence[str] | None = None) -> list:
    """The frames of the folder (:class:`ExportFrame`), in store order.

    Raises OccDataError for a split or camera the store does not have, or a selection without frames.
    """
    keep = np.zeros(len(store), dtype=bool)
    if splits:
        for split in splits:
            keep[store.frame_indices(split)] = True
    else:
        keep[:] = True
    if cameras:
        keep &= store.camera_rows(cameras)
    rows = np.flatnonzero(keep)
    if rows.size == 0:
        raise OccDataError(f"{store.root}: no frame to export (splits {splits or 'all'}, cameras {cameras or 'all'})")
    split_of = np.asarray(store.column("split")).astype(str)
    ids = [store.frame_id(int(i)) for i in rows]
    folders = ["testing" if split_of[i] == "test" else "training" for i in rows]
    if store.dataset == "kitti" and _ids_kept(ids, folders):
        kitti_ids = ids
    else:
        kitti_ids = [f"{k:06d}" for k in range(len(rows))]
        if len(rows) > 1_000_000:
            raise OccDataError(f"{store.root}: {len(rows)} frames do not fit KITTI's six-digit ids")
    return [
        ExportFrame(int(i), kid, folder, str(split_of[i]), fid)
        for i, kid, folder, fid in zip(rows, kitti_ids, folders, ids, strict=True)
    ]


def _ids_kept(ids: list[str], folders: list[str]) -> bool:
    """Whether a KITTI store's frame ids can name the folder's files: six digits, unique within each folder."""
    seen = set(zip(folders, ids, strict=True))
    return len(seen) == len(ids) and all(_KITTI_ID.fullmatch(i) for i in ids)


def kitti_calibration(store: Store, i: int) -> tuple[KittiCalibration, dict[str, np.ndarray], bool]:
    """Frame i's calib file: (the six entries, Tr_imu_to_velo, whether to write the numbers exactly)."""
    if store.dataset == "kitti":
        calib = KittiCalibration(**{k: store.matrix(k, i, "calibration") for k in CALIB_KEYS})
        # NaN: the file had no such line; a store converted before the column: unknown. Identity then, as for
        # Waymo (mmdetection3d reads the line; the monocular codebases do not use it)
        held = "Tr_imu_to_velo" in store.calibration.column_names
        imu = store.matrix("Tr_imu_to_velo", i, "calibration") if held else np.full((3, 4), np.nan)
        return calib, {"Tr_imu_to_velo": imu if np.isfinite(imu).all() else np.eye(3, 4)}, False
    P = np.zeros((3, 4))
    P[:, :3] = store.matrix("K", i)
    velo_to_cam = matmul(invert(store.matrix("cam_to_frame", i)), store.matrix("lidar_to_frame", i))[:3]
    calib = KittiCalibration(P0=P, P1=P, P2=P, P3=P, R0_rect=np.eye(3), Tr_velo_to_cam=velo_to_cam)
    return calib, {"Tr_imu_to_velo": np.eye(3, 4)}, True


def kitti_objects(store: Store, i: int) -> tuple[KittiObjects, list[str], int | None]:
    """Frame i's label_2 rows, their label_2_extra lines, and the decimals to write (None: exact)."""
    cols = store.objects_of(i)
    names = np.asarray(cols["class_name"]).astype(str)
    m = len(names)
    if store.dataset == "kitti":
        objects = KittiObjects.from_columns(
            names, cols["truncation"], cols["occlusion"], cols["alpha"], cols["box_2d"], cols["dimensions_hwl"],
            cols["location"], cols["rotation_y"],
        )  # fmt: skip
        rows, digits = np.arange(m), 2
    else:
        rows = np.flatnonzero(np.isin(names, list(KITTI_NAME_OF_WAYMO_CLASS)))
        location, hwl, ry = boxes_to_kitti(np.asarray(cols["box_3d"])[rows], store.matrix("cam_to_frame", i))
        kitti_names = [KITTI_NAME_OF_WAYMO_CLASS[n] for n in names[rows]]
        objects = KittiObjects.from_columns(
            kitti_names, np.asarray(cols["truncation"])[rows], np.zeros(len(rows)), np.asarray(cols["alpha"])[rows],
            np.asarray(cols["box_2d"])[rows], hwl, location, ry,
        )  # fmt: skip
        digits = None
    extra = [_extra_line(cols, int(r)) for r in rows]
    return objects, extra, digits


def _extra_line(cols: dict, r: int) -> str:
    def value(name: str) -> str:
        return str(cols[name][r]) if name in cols else "-"

    speed = " ".join(repr(float(v)) for v in cols["speed"][r]) if "speed" in cols else "- - -"
    return f"{value('difficulty')} {value('num_lidar_points')} {value('object_id')} {speed}"


def velodyne_points(store: Store, i: int, camera_points: bool = False) -> np.ndarray:
    """(N, 4) float32 x, y, z (the raw LiDAR frame: KITTI velodyne, Waymo vehicle), intensity: the stored points;
    with ``camera_points``, a rolling-shutter image's points where the camera saw them (each at its capture,
    :func:`occdata.sample_reader.read_points`), those it did not see left out."""
    raw = store.read(i, "points")
    if raw.shape[1] < 4:
        raise OccDataError(f"{store.root}: frame {store.frame_id(i)}'s points have no intensity column")
    if not camera_points or "capture_time" not in store.arrays:
        return np.ascontiguousarray(raw[:, :4])
    seen = read_points(store, i, store.matrix("cam_to_frame", i)).seen
    xyz = transform_points(invert(store.matrix("lidar_to_frame", i)), seen)
    intensity = raw[np.isfinite(store.read(i, "capture_time")), 3]
    return np.column_stack([xyz, intensity]).astype(np.float32)


def write_frame(store: Store, frame: ExportFrame, out: Path, depth: str | None, camera_points: bool = False) -> None:
    """Write one frame's files into the folder ``out`` (module docstring)."""
    i, name, base = frame.row, frame.kitti_id, out / frame.folder
    if "image_bytes" in store.arrays and (data := store.read(i, "image_bytes").tobytes()).startswith(_PNG_SIGNATURE):
        (base / "image_2").mkdir(parents=True, exist_ok=True)
        (base / "image_2" / f"{name}.png").write_bytes(data)
    else:
        write_image_png(base / "image_2" / f"{name}.png", store.image(i))
    calib, extra, exact = kitti_calibration(store, i)
    write_calib(base / "calib" / f"{name}.txt", calib, extra, exact=exact)
    write_velodyne(base / "velodyne" / f"{name}.bin", velodyne_points(store, i, camera_points))
    if frame.folder == "training":
        objects, lines, digits = kitti_objects(store, i)
        write_labels(base / "label_2" / f"{name}.txt", objects, digits=digits)
        (base / "label_2_extra").mkdir(parents=True, exist_ok=True)
        (base / "label_2_extra" / f"{name}.txt").write_text("".join(f"{line}\n" for line in lines), encoding="ascii")
    if depth is not None:
        sample = read_sample(store, i, points=True)
        label = DEPTH_LABELS[depth]
        config = store.label_sets[store.default_label_set]
        made = make_labels([label], config, sample["camera"], sample["points"], sample["lidar_pose"])
        write_depth_png(base / "depth_2" / f"{name}.png", made[label])


def export_frames(job: ExportJob, progress=None) -> int:
    """A task: write the job's frames (:func:`write_frame`); returns how many."""
    store = Store(job.store)
    for frame in job.frames:
        write_frame(store, frame, Path(job.staging), job.depth, job.camera_points)
        if progress is not None:
            progress(1)
    return len(job.frames)


def export_kitti(
    store_root: str | Path,
    out: str | Path,
    splits: Sequence[str] | None = None,
    cameras: Sequence[str] | None = None,
    depth: str | None = None,
    camera_points: bool = False,
    workers: int = 1,
    overwrite: bool = False,
    progress: bool = True,
) -> ExportReport:
    """Write the store as a KITTI object folder ``out`` (module docstring).

    Parameters
    ----------
    splits : the splits to export (default: all); "trainval" is train and val.
    cameras : the cameras to export (a Waymo store of several; default: all).
    depth : "sparse" or "dense" to write ``depth_2`` maps; None for none.
    camera_points : write a rolling-shutter image's points where the camera saw them (:func:`velodyne_points`).
    workers : processes writing frames.
    overwrite : replace an existing ``out`` (the old folder stays until the new one is complete).

    Raises
    ------
    OccDataError
        ``out`` exists (without ``overwrite``), the store cannot be read, the selection is empty, a frame
        cannot be written; nothing is left at ``out`` then.
    """
    from occdata.pipeline.tasks import run_tasks

    if depth is not None and depth not in DEPTH_LABELS:
        raise OccDataError(f"--depth must be one of {', '.join(DEPTH_LABELS)}, got {depth!r}")
    out = Path(out)
    if out.exists() and not overwrite:
        raise OccDataError(f"{out} exists; pass --overwrite to replace it")
    store = Store(store_root)
    frames = plan_export(store, splits, cameras)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = out.parent / staging_name(f"export-{out.name}")
    staging.mkdir()
    start = time.perf_counter()
    try:
        size = max(1, min(FRAMES_PER_JOB, -(-len(frames) // (4 * max(workers, 1)))))
        jobs = [
            ExportJob(str(store.root), str(staging), tuple(frames[k : k + size]), depth, camera_points)
            for k in range(0, len(frames), size)
        ]
        with progress_bar(len(frames), "frame", f"export {out.name}", progress) as bar:
            tasks = run_tasks(export_frames, jobs, workers=workers, bar=bar)
            try:
                for _ in tasks:
                    pass
            finally:
                tasks.close()
        _write_lists(staging, frames)
        _write_readme(staging, store)
        written = sum(p.stat().st_size for p in staging.rglob("*") if p.is_file())
        if overwrite and out.exists():
            remove_tree(out)
        publish_dir(staging, out)
    except BaseException:
        remove_tree(staging)
        raise
    return ExportReport(out, len(frames), time.perf_counter() - start, written)


def _write_lists(root: Path, frames: list[ExportFrame]) -> None:
    """``ImageSets/*.txt`` (train, val, trainval, test, and any other split) and ``frame_ids.txt``."""
    by_split: dict[str, list[str]] = {}
    for f in frames:
        by_split.setdefault(f.split, []).append(f.kitti_id)
    lists = {split: sorted(ids) for split, ids in by_split.items()}
    lists.setdefault("train", [])
    lists.setdefault("val", [])
    lists.setdefault("test", [])
    lists["trainval"] = sorted(set(lists["train"]) | set(lists["val"]) | set(lists.get("trainval", [])))
    for split, ids in lists.items():
        write_image_set(root / "ImageSets" / f"{split}.txt", ids)
    ordered = [f for f in frames if f.folder == "training"] + [f for f in frames if f.folder == "testing"]
    # a KITTI store's training and testing frames share ids (000000 in both), each mapped to itself: one line
    lines = dict.fromkeys(f"{f.kitti_id} {f.frame_id}\n" for f in ordered)
    text = "".join(lines)
    (root / "frame_ids.txt").write_text(text, encoding="utf-8")


def _write_readme(root: Path, store: Store) -> None:
    """The folder's README.txt: where it came from and what its files mean."""
    doc = __doc__.split("\n\n", 1)[1].split("\nThe folder is written beside")[0]
    head = (
        f"A KITTI 3D object folder written by `occdata export kitti` from the {store.dataset} store {store.root}.\n\n"
    )
    (root / "README.txt").write_text(head + doc.strip() + "\n", encoding="utf-8")
