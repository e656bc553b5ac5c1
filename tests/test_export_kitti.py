"""``occdata export kitti``: a store written out as KITTI's object folder.

A KITTI store gives back its real KITTI files (../shared/data), and converting the export again gives the same
store; a Waymo store's folder, read back by the plain KITTI reader below (not occdata's parser), projects its
velodyne to the store's depth index and its boxes to where the store's boxes project.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from reference_labels import affine_terms
from simulated_stores import simulated_waymo_store

import occdata.export.kitti_folder as kitti_folder
from occdata.cli.main import main
from occdata.converters.kitti.records import keep_points
from occdata.geometry import box_corners, invert, transform_points
from occdata.labels import depth_index_map
from occdata.labels.stage import make_labels
from occdata.sample_reader import read_sample
from occdata.store import Store

# --- a plain KITTI reader, as a KITTI codebase has it (MonoDLE / OpenPCDet style) -----------------------------


def read_calib_plain(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        if ":" in line:
            key, values = line.split(":", 1)
            out[key] = np.array([float(v) for v in values.split()])
    return out


def read_label_plain(path: Path) -> list[dict]:
    rows = []
    for line in path.read_text().splitlines():
        f = line.split()
        rows.append(
            {
                "type": f[0], "truncated": float(f[1]), "occluded": int(f[2]), "alpha": float(f[3]),
                "bbox": np.array(f[4:8], float), "hwl": np.array(f[8:11], float), "xyz": np.array(f[11:14], float),
                "ry": float(f[14]),
            }
        )  # fmt: skip
    return rows


def corners_kitti_plain(h: float, w: float, l: float, xyz: np.ndarray, ry: float) -> np.ndarray:
    """(8, 3): KITTI's devkit construction (bottom centre, y down, yaw about y)."""
    x = np.array([l, l, -l, -l, l, l, -l, -l]) / 2
    y = np.array([0, 0, 0, 0, -h, -h, -h, -h])
    z = np.array([w, -w, -w, w, w, -w, -w, w]) / 2
    R = np.array([[math.cos(ry), 0, math.sin(ry)], [0, 1, 0], [-math.sin(ry), 0, math.cos(ry)]])
    return (R @ np.stack([x, y, z])).T + xyz


# --- KITTI ----------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module", params=["front", "all"])
def real_kitti(request, shared_data, tmp_path_factory):
    """The real KITTI frames of ../shared converted with the default ``--points`` and with ``all``, and their
    exports."""
    tmp = tmp_path_factory.mktemp(f"export-kitti-{request.param}")
    src = shared_data / "kitti"
    assert main(["convert", "kitti", str(src), str(tmp / "store"), "--points", request.param, "--no-progress"]) == 0
    assert main(["export", "kitti", str(tmp / "store"), str(tmp / "out"), "--no-progress", "--workers", "2"]) == 0
    return src, tmp / "store", tmp / "out", request.param


def test_a_kitti_store_gives_back_its_kitti_files(real_kitti):
    src, store_root, out, points = real_kitti
    store = Store(store_root)
    assert len(store) == 11
    for i in range(len(store)):
        fid, split = store.frame_id(i), store.column("split")[i]
        folder = "testing" if split == "test" else "training"
        a, b = src / folder, out / folder
        original = cv2.imread(str(a / "image_2" / f"{fid}.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(cv2.imread(str(b / "image_2" / f"{fid}.png"), cv2.IMREAD_UNCHANGED), original)
        # velodyne: the rows the store kept, byte for byte, in file order
        raw = np.fromfile(a / "velodyne" / f"{fid}.bin", dtype="<f4").reshape(-1, 4)
        assert (b / "velodyne" / f"{fid}.bin").read_bytes() == store.read(i, "points").tobytes()
        kept = (
            np.ones(len(raw), dtype=bool)
            if points == "all"
            else keep_points(
                transform_points(store.matrix("lidar_to_frame", i), raw[:, :3].astype(np.float64)),
                store.matrix("lidar_origins", i).reshape(-1, 3)[0],
            )
        )
        np.testing.assert_array_equal(np.fromfile(b / "velodyne" / f"{fid}.bin", "<f4").reshape(-1, 4), raw[kept])
        if points == "all":  # every row back: the file itself
            assert (b / "velodyne" / f"{fid}.bin").read_bytes() == (a / "velodyne" / f"{fid}.bin").read_bytes()
        # calib and label_2: the files themselves (DontCare included)
        assert (b / "calib" / f"{fid}.txt").read_bytes() == (a / "calib" / f"{fid}.txt").read_bytes()
        if folder == "training":
            assert (b / "label_2" / f"{fid}.txt").read_bytes() == (a / "label_2" / f"{fid}.txt").read_bytes()
            n = len((a / "label_2" / f"{fid}.txt").read_text().splitlines())
            assert len((b / "label_2_extra" / f"{fid}.txt").read_text().splitlines()) == n


def test_the_split_lists_and_frame_ids_are_the_stores(real_kitti):
    _, store_root, out, _ = real_kitti
    store = Store(store_root)
    splits = np.asarray(store.column("split")).astype(str)
    for split in ("train", "val", "test"):
        want = sorted(store.frame_id(int(i)) for i in np.flatnonzero(splits == split))
        got = (out / "ImageSets" / f"{split}.txt").read_text()
        assert got == "\n".join(want)  # no final newline, as KITTI's lists
    trainval = (out / "ImageSets" / "trainval.txt").read_text().split("\n")
    assert trainval == sorted(store.frame_id(int(i)) for i in np.flatnonzero(splits != "test"))
    lines = (out / "frame_ids.txt").read_text().splitlines()
    assert lines == list(dict.fromkeys(f"{store.frame_id(i)} {store.frame_id(i)}" for i in _training_first(store)))
    assert "kitti store" in (out / "README.txt").read_text()


def _training_first(store: Store) -> list[int]:
    test = np.asarray(store.column("split")).astype(str) == "test"
    return [*np.flatnonzero(~test).tolist(), *np.flatnonzero(test).tolist()]


def test_converting_the_export_again_gives_the_same_store(real_kitti, tmp_path):
    _, store_root, out, points = real_kitti
    assert main(["convert", "kitti", str(out), str(tmp_path / "again"), "--points", points, "--no-progress"]) == 0
    a, b = Store(store_root), Store(tmp_path / "again")
    assert len(a) == len(b)
    for table in ("frames", "calibration", "objects"):
        ta, tb = getattr(a, table), getattr(b, table)
        assert ta.column_names == tb.column_names
        for name in ta.column_names:
            if table == "frames" and name == "num_points_raw" and points == "front":
                # the exported velodyne holds the rows the store kept: that is now the file's count
                assert b.column(name).tolist() == a.column("num_points").tolist()
                continue
            # repr: NaN (a DontCare's box_3d) equals itself
            assert repr(ta.column(name).to_pylist()) == repr(tb.column(name).to_pylist()), f"{table}.{name}"
    assert a.arrays == b.arrays
    for i in range(len(a)):
        for name in a.arrays:
            np.testing.assert_array_equal(a.read(i, name), b.read(i, name), err_msg=f"frame {i} {name}")
    assert a.label_sets == b.label_sets and a.manifest["splits"] == b.manifest["splits"]


def test_depth_2_is_the_depth_map_in_kittis_png_format(kitti_sample_store, tmp_path):
    assert (
        main(["export", "kitti", str(kitti_sample_store), str(tmp_path / "o"), "--depth", "sparse", "--no-progress"])
        == 0
    )
    store = Store(kitti_sample_store)
    for i in range(len(store)):
        sample = read_sample(store, i, points=True)
        config = store.label_sets[store.default_label_set]
        depth = make_labels(["depth_map"], config, sample["camera"], sample["points"], sample["lidar_pose"])[
            "depth_map"
        ]
        folder = "testing" if store.column("split")[i] == "test" else "training"
        png = cv2.imread(str(tmp_path / "o" / folder / "depth_2" / f"{store.frame_id(i)}.png"), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and png.shape == depth.shape
        assert ((png > 0) == (depth > 0)).all() and (depth > 0).sum() > 10_000
        np.testing.assert_allclose(png[depth > 0] / 256.0, depth[depth > 0], rtol=0, atol=1 / 512 + 1e-6)


# --- Waymo ----------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def waymo_export(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("export-waymo")
    store_root = simulated_waymo_store(tmp, frames=2)
    assert main(["export", "kitti", str(store_root), str(tmp / "out"), "--no-progress"]) == 0
    return store_root, tmp / "out"


def test_a_waymo_export_read_by_a_plain_kitti_reader_gives_the_stores_depth_index(waymo_export):
    store_root, out = waymo_export
    store = Store(store_root)
    assert not np.any(store.column("camera_velocity")), "a global-shutter store: one pose for the image"
    config = store.label_sets[store.default_label_set]
    ids = dict(line.split(" ", 1) for line in (out / "frame_ids.txt").read_text().splitlines())
    assert sorted(ids.values()) == sorted(store.frame_id(i) for i in range(len(store)))
    for kid, fid in ids.items():
        i = [store.frame_id(k) for k in range(len(store))].index(fid)
        calib = read_calib_plain(out / "training" / "calib" / f"{kid}.txt")
        P2, R0 = calib["P2"].reshape(3, 4), calib["R0_rect"].reshape(3, 3)
        Tr = np.vstack([calib["Tr_velo_to_cam"].reshape(3, 4), [0, 0, 0, 1]])
        assert np.array_equal(P2[:, 3], np.zeros(3)) and np.array_equal(R0, np.eye(3))
        velo = np.fromfile(out / "training" / "velodyne" / f"{kid}.bin", dtype="<f4").reshape(-1, 4)
        assert velo.tobytes() == store.read(i, "points")[:, :4].tobytes()
        # term by term (no BLAS): the cell-for-cell comparison then holds or fails alike on every machine
        cam = affine_terms(np.hstack([R0, np.zeros((3, 1))]), affine_terms(Tr, velo[:, :3]))
        got = depth_index_map(cam, P2[:, :3], store.image_size(i), config.stride, config.bins)
        np.testing.assert_array_equal(got, store.label(i, "depth_index"))
        assert (got >= 0).sum() > 500


def test_a_waymo_exports_boxes_are_the_stores_boxes_stood_upright_in_the_camera(waymo_export):
    store_root, out = waymo_export
    store = Store(store_root)
    ids = dict(line.split(" ", 1) for line in (out / "frame_ids.txt").read_text().splitlines())
    checked = 0
    for kid, fid in ids.items():
        i = [store.frame_id(k) for k in range(len(store))].index(fid)
        rows = read_label_plain(out / "training" / "label_2" / f"{kid}.txt")
        extra = (out / "training" / "label_2_extra" / f"{kid}.txt").read_text().splitlines()
        cols = store.objects_of(i)
        names = np.asarray(cols["class_name"]).astype(str)
        kept = np.isin(names, ["Vehicle", "Pedestrian", "Cyclist"])
        assert len(rows) == len(extra) == kept.sum() and kept.sum() < len(names) + 1
        assert [r["type"] for r in rows] == [{"Vehicle": "Car"}.get(n, n) for n in names[kept]]
        to_cam = invert(store.matrix("cam_to_frame", i))
        # KITTI's boxes stand upright in the camera, the store's in the sample frame: the two differ by the
        # camera's pitch and roll against the sample frame's up (a fraction of a degree), which moves a corner
        # by at most its distance from the centre times that angle; the centre itself is exact
        up = to_cam[:3, :3] @ np.array([0.0, 0.0, 1.0])
        tilt = math.acos(min(1.0, -up[1]))
        for r, box, b2d, trunc in zip(
            rows,
            np.asarray(cols["box_3d"])[kept],
            np.asarray(cols["box_2d"])[kept],
            np.asarray(cols["truncation"])[kept],
            strict=True,
        ):
            h, w, l = r["hwl"]
            ours = corners_kitti_plain(h, w, l, r["xyz"], r["ry"])
            theirs = transform_points(to_cam, box_corners(box[None])[0])
            np.testing.assert_allclose(ours.mean(axis=0), theirs.mean(axis=0), rtol=0, atol=1e-9)
            nearest = np.linalg.norm(ours[:, None] - theirs[None], axis=2).min(axis=1)
            assert nearest.max() <= 0.5 * math.sqrt(h * h + w * w + l * l) * tilt * 1.001 + 1e-9
            assert (h, w, l) == (box[5], box[4], box[3])
            np.testing.assert_array_equal(r["bbox"], b2d)
            assert r["occluded"] == 0 and r["truncated"] == float(trunc)
            checked += 1
    assert checked >= 2


def test_the_export_appears_only_when_complete(kitti_sample_store, tmp_path, monkeypatch, capsys):
    real = kitti_folder.write_frame
    calls = []

    def failing(store, frame, out, depth, camera_points=False):
        calls.append(frame.kitti_id)
        if len(calls) == 3:
            raise OSError("disk full (simulated)")
        real(store, frame, out, depth, camera_points)

    monkeypatch.setattr(kitti_folder, "write_frame", failing)
    with pytest.raises(OSError):
        kitti_folder.export_kitti(kitti_sample_store, tmp_path / "out", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no OUT, no staging folder left


def test_bad_input_is_refused_by_name(kitti_sample_store, tmp_path, capsys):
    (tmp_path / "taken").mkdir()
    assert main(["export", "kitti", str(kitti_sample_store), str(tmp_path / "taken"), "--no-progress"]) == 1
    assert "taken exists; pass --overwrite" in capsys.readouterr().err
    assert main(["export", "kitti", str(tmp_path / "nowhere"), str(tmp_path / "o"), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "nowhere" in err and "Traceback" not in err
    assert main(["export", "kitti", str(kitti_sample_store), str(tmp_path / "o"), "--split", "nosuch"]) == 1
    assert "no split 'nosuch'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    # --overwrite replaces, --split selects
    assert main(["export", "kitti", str(kitti_sample_store), str(tmp_path / "taken"), "--overwrite", "--split", "test",
                 "--no-progress"]) == 0  # fmt: skip
    assert sorted(p.name for p in (tmp_path / "taken").iterdir()) == [
        "ImageSets",
        "README.txt",
        "frame_ids.txt",
        "testing",
    ]
