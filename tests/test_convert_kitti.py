"""``occdata convert kitti`` end to end, on the shipped real KITTI sample and on small synthetic sets.

Every expectation is checked against the raw files with code independent of the converter (calibration
parsed by hand, boxes from label_2 through the calibration chain, point counts from the raw velodyne scan).
The bad inputs are copies of the real sample with one file damaged; each goes through the CLI.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from tolerance import assert_close

import occdata.converters.kitti.convert as convert_mod
from occdata.cli.main import main
from occdata.converters.kitti.convert import convert_kitti, plan_frames, plan_parts
from occdata.converters.kitti.records import kitti_difficulty
from occdata.errors import InputError, OccDataError, StoreError
from occdata.labels import DepthBins, LabelConfig
from occdata.store import Store
from occdata.synth.kitti import write_synthetic_kitti

FRAMES_BY_SPLIT = {"train": ["000000", "000003"], "val": ["000001", "000006"], "test": ["000000"]}
CALIB_SHAPES = {
    "P0": (3, 4),
    "P1": (3, 4),
    "P2": (3, 4),
    "P3": (3, 4),
    "R0_rect": (3, 3),
    "Tr_velo_to_cam": (3, 4),
    "Tr_imu_to_velo": (3, 4),
}
PAPER = LabelConfig.paper_default("kitti")
OTHER_BINS = LabelConfig(grid=PAPER.grid, bins=DepthBins("UD", 80, 2.0, 46.8))  # same grid, other bins


# ---------------------------------------------------------------------------------------------------------
# helpers


def folder_of(split: str) -> str:
    return "testing" if split == "test" else "training"


def raw_calib(path: Path) -> dict[str, np.ndarray]:
    """The matrices of a KITTI calib file (the six and Tr_imu_to_velo), parsed here without the converter's reader."""
    out = {}
    for line in path.read_text().splitlines():
        key, _, rest = line.partition(":")
        if key in CALIB_SHAPES:
            out[key] = np.array([float(v) for v in rest.split()]).reshape(CALIB_SHAPES[key])
    return out


def homogeneous(m: np.ndarray) -> np.ndarray:
    h = np.eye(4)
    h[: m.shape[0], : m.shape[1]] = m
    return h


def raw_velodyne(path: Path) -> np.ndarray:
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


def count_in_box(points: np.ndarray, box: np.ndarray) -> int:
    """Points (N, 3) inside a closed box (x, y, z, l, w, h, yaw): an independent count."""
    x, y, z, l, w, h, yaw = box
    d = points - (x, y, z)
    c, s = np.cos(yaw), np.sin(yaw)
    along = c * d[:, 0] + s * d[:, 1]
    across = -s * d[:, 0] + c * d[:, 1]
    inside = (np.abs(along) <= l / 2) & (np.abs(across) <= w / 2) & (np.abs(d[:, 2]) <= h / 2)
    return int(np.count_nonzero(inside))


def _values(column) -> np.ndarray:
    c = column.combine_chunks()
    while pa.types.is_fixed_size_list(c.type) or pa.types.is_list(c.type):
        c = c.flatten()
    return c.to_numpy(zero_copy_only=False)


def tables_equal(a: pa.Table, b: pa.Table) -> bool:
    """Same schema (metadata included) and values, NaN equal to NaN (DontCare boxes are NaN)."""
    if not a.schema.equals(b.schema, check_metadata=True) or a.num_rows != b.num_rows:
        return False
    for name in a.column_names:
        x, y = _values(a.column(name)), _values(b.column(name))
        if a.column(name).null_count != b.column(name).null_count:
            return False
        if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            return False
    return True


def store_files(root: Path) -> list[Path]:
    """Every regular file of a store (symbolic links not followed, not counted)."""
    out = []
    for base, _, files in os.walk(root):
        out += [Path(base) / f for f in files if not (Path(base) / f).is_symlink()]
    return out


def content(root: Path) -> dict:
    """What must not depend on how a store was made: its three tables, every frame's arrays, and the
    bytes of every file of every part (part.json aside: it records the creation time)."""
    s = Store(root)
    tables = {name: getattr(s, name) for name in ("frames", "calibration", "objects")}
    arrays = {(i, a): s.read(i, a, crop=False).tobytes() for i in range(len(s)) for a in s.arrays}
    files = {
        (p["name"], rel): d["sha256"]
        for p in s.manifest["parts"]
        for rel, d in p["files"].items()
        if rel != "part.json"
    }
    return {"tables": tables, "arrays": arrays, "files": files, "skipped": s.skipped}


def assert_same_content(a: Path, b: Path) -> None:
    ca, cb = content(a), content(b)
    for name in ca["tables"]:
        assert tables_equal(ca["tables"][name], cb["tables"][name]), f"the {name} tables differ"
    assert ca["arrays"].keys() == cb["arrays"].keys()
    differ = [k for k in ca["arrays"] if ca["arrays"][k] != cb["arrays"][k]]
    assert not differ, f"arrays differ: {differ[:5]}"
    assert ca["files"] == cb["files"]
    assert ca["skipped"] == cb["skipped"]


def part_mtimes(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in store_files(root / "gen-0001" / "parts")}


def copy_store(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, symlinks=True)
    return dst


def cli(capsys, *args: str) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = main(["convert", "kitti", *args, "--no-progress"])
    out, err = capsys.readouterr()
    return rc, out, err


# ---------------------------------------------------------------------------------------------------------
# fixtures: one conversion of the real sample shared by the read-only tests


@pytest.fixture(scope="module")
def base_store(tmp_path_factory, kitti_root) -> Path:
    root = tmp_path_factory.mktemp("base") / "store"
    report = convert_kitti(kitti_root, root, progress=False)
    assert (report.frames_written, report.parts_written, report.parts_reused) == (5, 3, 0)
    assert report.skipped == []
    return root


@pytest.fixture(scope="module")
def one_per_part(tmp_path_factory, kitti_root) -> Path:
    """The sample converted uninterrupted with one frame per part: the reference of the resume tests."""
    root = tmp_path_factory.mktemp("one_per_part") / "store"
    report = convert_kitti(kitti_root, root, frames_per_part=1, progress=False)
    assert (report.frames_written, report.parts_written) == (5, 5)
    return root


# ---------------------------------------------------------------------------------------------------------
# planning


def test_plan_covers_every_split_once_in_parts(kitti_root):
    entries = plan_frames(kitti_root)
    assert [(e.split, e.frame_id) for e in entries] == [
        (s, f) for s in ("train", "val", "test") for f in FRAMES_BY_SPLIT[s]
    ]  # trainval lists the same training frames: they are stored once, under train or val
    assert all(e.label is None for e in entries if e.split == "test")
    parts = plan_parts(entries, 1)
    assert [n for n, _ in parts] == ["train-0000", "train-0001", "val-0000", "val-0001", "test-0000"]
    assert [n for n, _ in plan_parts(entries, 128)] == ["train-0000", "val-0000", "test-0000"]


# ---------------------------------------------------------------------------------------------------------
# what a conversion writes, against the raw files


def test_every_split_written_and_tables_readable_through_the_links(base_store):
    s = Store(base_store)
    assert s.manifest["splits"] == {"test": 1, "train": 2, "val": 2}
    assert len(s) == 5 and s.parts == ["test-0000", "train-0000", "val-0000"]
    for name, rows in (("frames", 5), ("calibration", 5), ("objects", len(s.objects))):
        link = base_store / f"{name}.parquet"
        assert link.is_symlink()
        t = pq.read_table(link)  # as other tools read it, no occdata involved
        assert t.num_rows == rows and tables_equal(t, getattr(s, name))
    frames = pq.read_table(base_store / "frames.parquet").to_pydict()
    got = sorted(zip(frames["split"], frames["frame_id"], strict=True))
    assert got == sorted((sp, f) for sp, ids in FRAMES_BY_SPLIT.items() for f in ids)
    for col in (
        "frame_id", "split", "image_height", "image_width", "K", "lidar_to_frame", "cam_to_frame",
        "lidar_origins", "source_image", "source_velodyne", "source_calib", "source_label", "num_objects",
    ):  # fmt: skip
        assert col in frames, col
    objects = pq.read_table(base_store / "objects.parquet").column_names
    for col in (
        "class_name", "box_3d", "box_2d", "truncation", "occlusion", "alpha", "rotation_y", "difficulty",
        "num_lidar_points", "ignore",
    ):  # fmt: skip
        assert col in objects, col


def test_frames_and_calibration_equal_the_raw_files(base_store, kitti_root):
    s = Store(base_store)
    for i in range(len(s)):
        split, fid = str(s.column("split")[i]), s.frame_id(i)
        base = kitti_root / folder_of(split)
        calib = raw_calib(base / "calib" / f"{fid}.txt")
        stored = s.calibration_of(i)
        for key in CALIB_SHAPES:
            np.testing.assert_array_equal(s.matrix(key, i, "calibration"), calib[key], err_msg=f"{fid} {key}")
        assert str(stored["frame_id"]) == fid
        png = cv2.imread(str(base / "image_2" / f"{fid}.png"))
        assert s.image_size(i) == png.shape[:2]
        np.testing.assert_array_equal(s.image(i), png[:, :, ::-1])  # the exact pixels, RGB
        f = s.frame(i)
        assert (str(f["source_image"]), str(f["source_velodyne"]), str(f["source_calib"])) == (
            f"{fid}.png", f"{fid}.bin", f"{fid}.txt",
        )  # fmt: skip
        assert str(f["source_label"]) == ("" if split == "test" else f"{fid}.txt")
        P2 = calib["P2"]
        K = s.matrix("K", i)
        np.testing.assert_array_equal(K, P2[:, :3])
        # lidar_to_frame and cam_to_frame agree with KITTI's chain: velo -> ref cam -> rect -> image camera
        velo = raw_velodyne(base / "velodyne" / f"{fid}.bin")
        rect = (
            homogeneous(calib["R0_rect"])
            @ homogeneous(calib["Tr_velo_to_cam"])
            @ np.c_[velo[:, :3], np.ones(len(velo))].T
        ).T
        cam2 = rect[:, :3] + np.linalg.solve(K, P2[:, 3])  # the image camera's optical centre is offset
        via_cam = cam2 @ s.matrix("cam_to_frame", i)[:3, :3].T + s.matrix("cam_to_frame", i)[:3, 3]
        via_lidar = (
            velo[:, :3].astype(np.float64) @ s.matrix("lidar_to_frame", i)[:3, :3].T
            + s.matrix("lidar_to_frame", i)[:3, 3]
        )
        assert_close(via_lidar, via_cam, ulps=1024)  # metres, up to ~80: two 4x4 chains (BLAS products, a solve)
        np.testing.assert_allclose(s.matrix("lidar_origins", i).reshape(3), s.matrix("lidar_to_frame", i)[:3, 3])
        # the stored points are the raw rows, unchanged, of those in front of the sensor
        points = s.read(i, "points")
        assert int(f["num_points_raw"]) == len(velo) and int(f["num_points"]) == len(points)
        front = via_lidar[:, 0] > 0
        np.testing.assert_array_equal(points, velo[front])


def test_objects_equal_independent_boxes_counts_and_difficulty(base_store, kitti_root):
    s = Store(base_store)
    seen_dontcare = 0
    for i in range(len(s)):
        split, fid = str(s.column("split")[i]), s.frame_id(i)
        base = kitti_root / folder_of(split)
        obj = s.objects_of(i)
        if split == "test":
            assert len(obj["class_name"]) == 0 and int(s.frame(i)["num_objects"]) == 0
            continue
        rows = [line.split() for line in (base / "label_2" / f"{fid}.txt").read_text().splitlines() if line]
        assert int(s.frame(i)["num_objects"]) == len(rows) == len(obj["class_name"])
        calib = raw_calib(base / "calib" / f"{fid}.txt")
        rect_to_velo = np.linalg.inv(homogeneous(calib["R0_rect"]) @ homogeneous(calib["Tr_velo_to_cam"]))
        L = s.matrix("lidar_to_frame", i)
        velo = raw_velodyne(base / "velodyne" / f"{fid}.bin")[:, :3].astype(np.float64)
        points = velo @ L[:3, :3].T + L[:3, 3]
        v = np.array([[float(x) for x in r[1:]] for r in rows])  # trunc occ alpha bbox(4) hwl xyz ry
        assert list(obj["class_name"]) == [r[0] for r in rows]
        np.testing.assert_array_equal(obj["box_2d"], v[:, 3:7])
        np.testing.assert_array_equal(obj["truncation"], v[:, 0].astype(np.float32))
        np.testing.assert_array_equal(obj["occlusion"], v[:, 1].astype(np.int8))
        np.testing.assert_array_equal(obj["alpha"], v[:, 2])
        np.testing.assert_array_equal(obj["rotation_y"], v[:, 13])
        dontcare = np.array([r[0] == "DontCare" for r in rows])
        np.testing.assert_array_equal(obj["ignore"], dontcare)
        seen_dontcare += int(dontcare.sum())
        # difficulty by KITTI's rules, written out here: height >= 40/25/25, occlusion <= 0/1/2, trunc <= .15/.3/.5
        h2d = v[:, 6] - v[:, 4]
        want = np.full(len(rows), -1)
        for level, (mh, mo, mt) in reversed(list(enumerate(((40, 0, 0.15), (25, 1, 0.30), (25, 2, 0.50))))):
            want[(h2d >= mh) & (v[:, 1] <= mo) & (v[:, 0] <= mt)] = level
        want[dontcare] = -1
        np.testing.assert_array_equal(obj["difficulty"], want)
        for m in range(len(rows)):
            box = obj["box_3d"][m]
            if dontcare[m]:
                assert np.all(np.isnan(box)) and obj["num_lidar_points"][m] == 0
                continue
            h, w, l = v[m, 7:10]
            centre_rect = v[m, 10:13] - (0.0, h / 2, 0.0)  # KITTI's location is the bottom centre
            centre = (L @ rect_to_velo @ np.r_[centre_rect, 1.0])[:3]
            heading = (L @ rect_to_velo)[:3, :3] @ np.array([np.cos(v[m, 13]), 0.0, -np.sin(v[m, 13])])
            assert_close(box[:3], centre, ulps=1024)  # metres: a 4x4 chain with an inverse
            np.testing.assert_allclose(box[3:6], (l, w, h), atol=1e-12)
            dyaw = np.angle(np.exp(1j * (box[6] - np.arctan2(heading[1], heading[0]))))
            assert abs(dyaw) < 1e-6, (fid, m, box[6])
            assert obj["num_lidar_points"][m] == count_in_box(points, box), (fid, m)
    assert seen_dontcare > 0  # the sample has DontCare rows: the ignore path is exercised


def test_kitti_difficulty_boundaries():
    bbox = np.array([[0, 0, 10, 40], [0, 0, 10, 39.99], [0, 0, 10, 25], [0, 0, 10, 24.99], [0, 0, 10, 100]])
    occ = np.array([0, 0, 2, 0, 3])
    trunc = np.array([0.15, 0.15, 0.5, 0.0, 0.0])
    np.testing.assert_array_equal(kitti_difficulty(bbox, occ, trunc), [0, 1, 2, -1, -1])


def test_store_no_larger_than_raw_and_voxels_under_100kb(base_store, kitti_root):
    raw = sum(
        (kitti_root / folder_of(sp) / sub / f"{fid}{ext}").stat().st_size
        for sp, ids in FRAMES_BY_SPLIT.items()
        for fid in ids
        for sub, ext in (("image_2", ".png"), ("velodyne", ".bin"))
    )
    stored = sum(p.stat().st_size for p in store_files(base_store))
    assert stored <= raw, f"store {stored} B > raw image_2 + velodyne {raw} B"
    s = Store(base_store)
    for part in s.manifest["parts"]:
        info = json.loads((base_store / part["path"] / "part.json").read_bytes())
        vox = info["arrays"]["labels/default/voxel_occupancy"]
        assert vox["max_shape"] == list(PAPER.grid.shape)
        assert vox["stored_bytes"] / info["n_frames"] < 100_000
        shard_dir = base_store / part["path"] / "zarr" / "labels" / "default" / "voxel_occupancy"
        shard_bytes = sum(p.stat().st_size for p in store_files(shard_dir) if p.name != "zarr.json")
        assert 0 < shard_bytes / info["n_frames"] < 100_000, (part["name"], shard_bytes)


# ---------------------------------------------------------------------------------------------------------
# re-running, resuming


def test_rerun_on_a_finished_store_changes_nothing(base_store, tmp_path):
    root = copy_store(base_store, tmp_path / "store")
    before, manifest = part_mtimes(root), (root / "manifest.json").read_bytes()
    report = convert_kitti(Store(root).manifest["extra"]["source"], root, progress=False)
    assert (report.parts_reused, report.parts_written, report.frames_written) == (3, 0, 0)
    assert part_mtimes(root) == before
    assert (root / "manifest.json").read_bytes() == manifest  # not even a new commit


def test_resume_after_a_deleted_part_and_manifest(one_per_part, tmp_path, kitti_root):
    root = copy_store(one_per_part, tmp_path / "store")
    shutil.rmtree(root / "gen-0001" / "parts" / "val-0001")
    (root / "manifest.json").unlink()
    with pytest.raises(StoreError, match="never committed"):
        Store(root)
    before = part_mtimes(root)
    report = convert_kitti(kitti_root, root, frames_per_part=1, progress=False)
    assert (report.parts_reused, report.parts_written, report.frames_written) == (4, 1, 1)
    after = part_mtimes(root)
    assert all(after[k] == t for k, t in before.items())  # the published parts were not rewritten
    assert_same_content(root, one_per_part)


def test_resume_after_a_crash_mid_conversion(one_per_part, tmp_path, kitti_root, monkeypatch):
    root = tmp_path / "store"
    real, calls = convert_mod.frame_record, []

    def crash_after_three(*args, **kwargs):
        calls.append(1)
        if len(calls) > 3:
            raise RuntimeError("simulated crash")
        return real(*args, **kwargs)

    # the converter calls the name it imported, so that is the one to patch
    monkeypatch.setattr(convert_mod, "frame_record", crash_after_three)
    with pytest.raises(RuntimeError, match="simulated crash"):
        convert_kitti(kitti_root, root, frames_per_part=1, progress=False)
    monkeypatch.setattr(convert_mod, "frame_record", real)
    with pytest.raises(StoreError, match="never committed"):
        Store(root)
    assert sorted(p.name for p in (root / "gen-0001" / "parts").iterdir()) == ["train-0000", "train-0001", "val-0000"]
    report = convert_kitti(kitti_root, root, frames_per_part=1, progress=False)
    assert (report.parts_reused, report.parts_written, report.frames_written) == (3, 2, 2)
    assert_same_content(root, one_per_part)


def test_resume_with_other_frames_per_part_is_refused(one_per_part, tmp_path, kitti_root):
    # A part is reused by name: train-0000 of 128 frames per part is not train-0000 of one frame per part.
    root = copy_store(one_per_part, tmp_path / "store")
    (root / "manifest.json").unlink()
    with pytest.raises(OccDataError, match="train-0000.*frames per part"):
        convert_kitti(kitti_root, root, progress=False)


# ---------------------------------------------------------------------------------------------------------
# overwrite, another label configuration


def test_overwrite_replaces_the_store(base_store, tmp_path, kitti_root, capsys):
    root = copy_store(base_store, tmp_path / "store")
    old_key = Store(root).manifest["label_sets"]["default"]["key"]
    rc, out, err = cli(capsys, str(kitti_root), str(root), "--overwrite", "--depth-mode", "UD", "--splits", "val")
    assert rc == 0, err
    s = Store(root)
    assert s.manifest["generation"] == "gen-0002" and not (root / "gen-0001").exists()
    assert s.manifest["label_sets"]["default"]["key"] != old_key
    assert s.label_sets["default"].bins.mode == "UD"
    assert s.manifest["splits"] == {"val": 2}


def test_other_label_config_without_overwrite_fails_before_writing(base_store, tmp_path, kitti_root, capsys):
    root = copy_store(base_store, tmp_path / "store")
    manifest, before = (root / "manifest.json").read_bytes(), part_mtimes(root)
    rc, out, err = cli(capsys, str(kitti_root), str(root), "--depth-mode", "UD")
    assert rc == 1
    assert "label set 'default'" in err and "--overwrite" in err and "manifest.json" in err
    assert (root / "manifest.json").read_bytes() == manifest and part_mtimes(root) == before


def test_other_label_config_on_a_partly_committed_store_publishes_nothing(tmp_path, kitti_root):
    # Committed with val only, then all splits with other bins: refused before train/test parts are
    # published. (Those parts used to be published, commit() refused, and the next run with the original
    # configuration reused them: one label set made with two configurations.)
    root = tmp_path / "store"
    convert_kitti(kitti_root, root, splits=["val"], progress=False)
    with pytest.raises(OccDataError, match="label set 'default' was made with another configuration"):
        convert_kitti(kitti_root, root, label_config=OTHER_BINS, progress=False)
    assert sorted(p.name for p in (root / "gen-0001" / "parts").iterdir()) == ["val-0000"]


def test_resume_with_other_label_config_is_refused(tmp_path, kitti_root):
    root = tmp_path / "store"
    calls = []
    real = convert_mod.frame_record

    def crash_after_two(*args, **kwargs):
        calls.append(1)
        if len(calls) > 2:
            raise RuntimeError("simulated crash")
        return real(*args, **kwargs)

    convert_mod.frame_record = crash_after_two
    try:
        with pytest.raises(RuntimeError):
            convert_kitti(kitti_root, root, frames_per_part=1, progress=False)
    finally:
        convert_mod.frame_record = real
    with pytest.raises(OccDataError):
        convert_kitti(kitti_root, root, frames_per_part=1, label_config=OTHER_BINS, progress=False)


# ---------------------------------------------------------------------------------------------------------
# bad input: through the CLI, nothing half-written, --skip-bad


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def _truncate_png(root: Path) -> Path:
    p = root / "training" / "image_2" / "000006.png"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    return p


def _corrupt_png(root: Path) -> Path:
    p = root / "training" / "image_2" / "000006.png"
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0xFF  # one flipped byte inside an IDAT chunk: its CRC fails
    p.write_bytes(bytes(b))
    return p


def _velodyne_not_16(root: Path) -> Path:
    p = root / "training" / "velodyne" / "000006.bin"
    p.write_bytes(p.read_bytes()[:-4])
    return p


def _velodyne_nan(root: Path) -> Path:
    p = root / "training" / "velodyne" / "000006.bin"
    a = raw_velodyne(p).copy()
    a[100, 0] = np.nan
    a.tofile(p)
    return p


def _calib_without_p2(root: Path) -> Path:
    p = root / "training" / "calib" / "000006.txt"
    p.write_text("\n".join(line for line in _lines(p) if not line.startswith("P2:")) + "\n")
    return p


def _calib_11_values(root: Path) -> Path:
    p = root / "training" / "calib" / "000006.txt"
    lines = _lines(p)
    assert lines[2].startswith("P2:")
    lines[2] = " ".join(lines[2].split()[:-1])
    p.write_text("\n".join(lines) + "\n")
    return p


def _label_14_fields(root: Path) -> Path:
    p = root / "training" / "label_2" / "000006.txt"
    lines = _lines(p)
    lines[1] = " ".join(lines[1].split()[:-1])
    p.write_text("\n".join(lines) + "\n")
    return p


def _label_bus(root: Path) -> Path:
    p = root / "training" / "label_2" / "000006.txt"
    lines = _lines(p)
    lines[2] = "Bus" + lines[2][len("Car") :]
    p.write_text("\n".join(lines) + "\n")
    return p


# name -> (damage, line the error must name or None, words the message must hold)
BAD = {
    "png_truncated": (_truncate_png, None, "truncated PNG"),
    "png_corrupt": (_corrupt_png, None, "CRC"),
    "velodyne_not_16": (_velodyne_not_16, None, "multiple of 16"),
    "velodyne_nan": (_velodyne_nan, None, "NaN"),
    "calib_without_p2": (_calib_without_p2, None, "no P2"),
    "calib_11_values": (_calib_11_values, 3, "P2 must have 12 values, found 11"),
    "label_14_fields": (_label_14_fields, 2, "has 14"),
    "label_bus": (_label_bus, 3, "unknown object type 'Bus'"),
}


def damaged_copy(kitti_root: Path, where: Path, damage) -> tuple[Path, Path]:
    root = where / "kitti"
    shutil.copytree(kitti_root, root)
    return root, damage(root)


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_fails_clearly_leaves_nothing_and_skip_bad_skips(case, base_store, kitti_root, tmp_path, capsys):
    damage, line, words = BAD[case]
    root, bad_file = damaged_copy(kitti_root, tmp_path, damage)
    where = f"{bad_file}, line {line}:" if line else f"{bad_file}:"

    # a new store: the CLI fails naming the file (and line); the train part published before the failure
    # is never committed, so a reader refuses the folder instead of seeing 2 frames
    fresh = tmp_path / "fresh"
    rc, out, err = cli(capsys, str(root), str(fresh))
    assert rc == 1
    assert where in err and words in err, err
    assert err.rstrip().endswith("; --skip-bad converts the rest and records what it skipped"), err
    assert "Traceback" not in err
    assert not (fresh / "manifest.json").exists() and not (fresh / "frames.parquet").exists()
    with pytest.raises(StoreError, match="never committed"):
        Store(fresh)

    # replacing an existing store: it stays as it was
    old = copy_store(base_store, tmp_path / "old")
    manifest = (old / "manifest.json").read_bytes()
    rc, out, err = cli(capsys, str(root), str(old), "--overwrite")
    assert rc == 1 and where in err
    assert (old / "manifest.json").read_bytes() == manifest
    s = Store(old)
    assert len(s) == 5 and s.verify_files() == []

    # --skip-bad: the four good frames, and the bad one recorded with its reason
    skip = tmp_path / "skip"
    rc, out, err = cli(capsys, str(root), str(skip), "--skip-bad")
    assert rc == 0, err
    s = Store(skip)
    assert len(s) == 4 and ("val", "000006") not in set(zip(s.column("split"), s.column("frame_id"), strict=True))
    assert len(s.skipped) == 1
    skipped = s.skipped[0]
    assert (skipped["split"], skipped["frame_id"]) == ("val", "000006")
    assert where in skipped["reason"] and words in skipped["reason"]
    assert s.manifest["counts"]["skipped"] == 1
    assert "skipped 1 frame, for 1 reason:" in out and "(val/000006)" in out  # counted by reason


def test_listed_id_with_a_missing_file(kitti_root, tmp_path, capsys, base_store):
    root = tmp_path / "kitti"
    shutil.copytree(kitti_root, root)
    (root / "ImageSets" / "val.txt").write_text("000001\n000006\n000002\n")
    rc, out, err = cli(capsys, str(root), str(tmp_path / "fresh"))
    assert rc == 1
    assert f"{root / 'training' / 'image_2' / '000002.png'}: is missing" in err
    assert str(root / "ImageSets" / "val.txt") in err
    with pytest.raises(StoreError):
        Store(tmp_path / "fresh")
    old = copy_store(base_store, tmp_path / "old")
    manifest = (old / "manifest.json").read_bytes()
    assert cli(capsys, str(root), str(old), "--overwrite")[0] == 1
    assert (old / "manifest.json").read_bytes() == manifest and len(Store(old)) == 5


def test_skip_bad_skips_a_listed_id_with_a_missing_file(kitti_root, tmp_path, capsys):
    root = tmp_path / "kitti"
    shutil.copytree(kitti_root, root)
    (root / "training" / "velodyne" / "000006.bin").unlink()
    rc, out, err = cli(capsys, str(root), str(tmp_path / "skip"), "--skip-bad")
    assert rc == 0, err
    assert [(s["split"], s["frame_id"]) for s in Store(tmp_path / "skip").skipped] == [("val", "000006")]


def test_input_error_survives_pickling():
    e = pickle.loads(pickle.dumps(InputError("/x/calib.txt", "P2 must have 12 values", line=3)))
    assert (e.path, e.reason, e.line) == ("/x/calib.txt", "P2 must have 12 values", 3)


# ---------------------------------------------------------------------------------------------------------
# workers, splits


def test_two_workers_give_the_same_store(base_store, tmp_path, kitti_root, capsys):
    rc, out, err = cli(capsys, str(kitti_root), str(tmp_path / "w2"), "--workers", "2")
    assert rc == 0, err
    assert_same_content(tmp_path / "w2", base_store)


def test_two_workers_report_a_bad_file_cleanly(kitti_root, tmp_path, capsys):
    # A worker's InputError used to come back as BrokenProcessPool with a traceback (it does not unpickle).
    root, bad = damaged_copy(kitti_root, tmp_path, _calib_11_values)
    rc, out, err = cli(capsys, str(root), str(tmp_path / "w2"), "--workers", "2")
    assert rc == 1 and f"{bad}, line 3: P2 must have 12 values, found 11" in err
    assert "Traceback" not in err and "BrokenProcessPool" not in err


def test_splits_val_converts_only_val(tmp_path, kitti_root, capsys):
    rc, out, err = cli(capsys, str(kitti_root), str(tmp_path / "val"), "--splits", "val")
    assert rc == 0, err
    s = Store(tmp_path / "val")
    assert s.manifest["splits"] == {"val": 2} and s.parts == ["val-0000"]
    assert sorted(s.column("frame_id")) == FRAMES_BY_SPLIT["val"]


# ---------------------------------------------------------------------------------------------------------
# synthetic sets: the converter against the generator's truth


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "kitti"
    write_synthetic_kitti(root, frames=6, test_frames=2, seed=7)
    return root


def test_synthetic_boxes_and_counts_equal_the_truth(synth_root, tmp_path):
    store = tmp_path / "store"
    report = convert_kitti(synth_root, store, frames_per_part=2, progress=False)
    assert (report.frames_written, report.parts_written) == (6, 3)
    s = Store(store)
    assert s.manifest["splits"] == {"test": 2, "train": 2, "val": 2}
    for i in range(len(s)):
        split, fid = str(s.column("split")[i]), s.frame_id(i)
        truth = np.load(synth_root / "truth" / folder_of(split) / f"{fid}.npz")
        np.testing.assert_allclose(s.matrix("lidar_to_frame", i), truth["lidar_to_frame"], atol=1e-12)
        np.testing.assert_allclose(s.matrix("cam_to_frame", i), truth["cam_to_frame"], atol=1e-12)
        obj = s.objects_of(i)
        if split == "test":
            assert len(obj["class_name"]) == 0
            continue
        labelled = truth["label_index"] >= 0
        rows = truth["label_index"][labelled]
        real = ~obj["ignore"][rows]
        np.testing.assert_allclose(obj["box_3d"][rows[real]], truth["boxes"][labelled][real], atol=1e-6)
        assert list(obj["class_name"][rows[real]]) == list(truth["classes"][labelled][real])
        velo = raw_velodyne(synth_root / folder_of(split) / "velodyne" / f"{fid}.bin")[:, :3].astype(np.float64)
        L = s.matrix("lidar_to_frame", i)
        points = velo @ L[:3, :3].T + L[:3, 3]
        for m in np.flatnonzero(~obj["ignore"]):
            assert obj["num_lidar_points"][m] == count_in_box(points, obj["box_3d"][m])


def test_synthetic_resume_and_workers(synth_root, tmp_path, monkeypatch):
    ref = tmp_path / "ref"
    convert_kitti(synth_root, ref, frames_per_part=2, progress=False)
    root = tmp_path / "store"
    real, calls = convert_mod.frame_record, []

    def crash_after_three(*args, **kwargs):
        calls.append(1)
        if len(calls) > 3:
            raise KeyboardInterrupt  # what Ctrl-C does
        return real(*args, **kwargs)

    monkeypatch.setattr(convert_mod, "frame_record", crash_after_three)
    with pytest.raises(KeyboardInterrupt):
        convert_kitti(synth_root, root, frames_per_part=2, progress=False)
    monkeypatch.setattr(convert_mod, "frame_record", real)
    report = convert_kitti(synth_root, root, frames_per_part=2, workers=2, progress=False)
    assert (report.parts_reused, report.parts_written) == (1, 2)
    assert_same_content(root, ref)
