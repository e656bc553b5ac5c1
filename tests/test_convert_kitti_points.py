"""``occdata convert kitti --points {front,all}`` and the stored ``Tr_imu_to_velo``, on the real KITTI frames of
../shared/data.

``all`` stores every row of each velodyne file, bit for bit and in file order; ``front`` (the default) the rows
whose segment from the sensor reaches x > 0, as before the option (its stores are the golden record's,
tests/test_store_golden.py). Both make the labels from the points they store, and on the paper's grid those
are the same labels to the bit: checked here frame by frame. A conversion continued with another ``--points``
is refused, whether it resumes unpublished parts or continues a committed store. The calibration table keeps
the calib file's ``Tr_imu_to_velo`` (NaN where the file has none).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import occdata.converters.kitti.convert as convert_mod
from occdata.cli.labels import uncovered_reason
from occdata.cli.main import main
from occdata.converters.kitti.convert import convert_kitti
from occdata.errors import OccDataError
from occdata.labels import LabelConfig
from occdata.sample_reader import read_points
from occdata.store import Store
from occdata.store.tables import numpy_column


def velodyne_file(kitti: Path, store: Store, i: int) -> Path:
    folder = "testing" if store.column("split")[i] == "test" else "training"
    return kitti / folder / "velodyne" / str(store.column("source_velodyne")[i])


def raw_velodyne(path: Path) -> np.ndarray:
    return np.fromfile(path, "<f4").reshape(-1, 4)


def cli(capsys, *args: str) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = main(["convert", "kitti", *args, "--no-progress"])
    out, err = capsys.readouterr()
    return rc, out, err


def published_parts(root: Path) -> list[str]:
    return sorted(p.name for p in (root / "gen-0001" / "parts").iterdir())


def crash_after(monkeypatch, n: int) -> None:
    """Make the converter's frame reader fail after ``n`` frames (a crash mid-conversion)."""
    real, calls = convert_mod.frame_record, []

    def crashing(*args, **kwargs):
        calls.append(1)
        if len(calls) > n:
            raise RuntimeError("simulated crash")
        return real(*args, **kwargs)

    monkeypatch.setattr(convert_mod, "frame_record", crashing)


@pytest.fixture(scope="module")
def kitti(shared_data) -> Path:
    return shared_data / "kitti"


@pytest.fixture(scope="module")
def front_store(tmp_path_factory, kitti) -> Path:
    root = tmp_path_factory.mktemp("front") / "store"
    convert_kitti(kitti, root, progress=False)
    return root


@pytest.fixture(scope="module")
def all_store(tmp_path_factory, kitti) -> Path:
    root = tmp_path_factory.mktemp("all") / "store"
    convert_kitti(kitti, root, points="all", progress=False)
    return root


# ---------------------------------------------------------------------------------------------------------
# what the two selections store


def test_all_stores_every_velodyne_row_bit_identical_in_order(all_store, kitti):
    s = Store(all_store)
    assert len(s) == 11  # training 000000-000007, testing 000000-000002
    for i in range(len(s)):
        raw = raw_velodyne(velodyne_file(kitti, s, i))
        got = s.read(i, "points")
        assert got.dtype == np.float32 and got.shape == raw.shape
        assert got.tobytes() == raw.astype(np.float32).tobytes(), f"frame {i}"
        assert s.column("num_points")[i] == s.column("num_points_raw")[i] == len(raw)
    assert set(s.column("point_selection").tolist()) == {"all"}
    assert s.manifest["extra"]["points"] == "all"


def test_front_keeps_the_rows_ahead_of_the_sensor_and_records_nothing_new(front_store, kitti):
    s = Store(front_store)
    assert "point_selection" not in s.frames.column_names and "points" not in s.manifest["extra"]
    for i in range(len(s)):
        raw = raw_velodyne(velodyne_file(kitti, s, i))
        lidar_to_frame = s.matrix("lidar_to_frame", i)
        # the sample-frame x of each row, written out (no converter code): its segment from the sensor at
        # lidar_to_frame[:3, 3] reaches x > 0 iff the point or the sensor lies there
        r = raw.astype(np.float64)
        x = r[:, 0] * lidar_to_frame[0, 0] + r[:, 1] * lidar_to_frame[0, 1] + r[:, 2] * lidar_to_frame[0, 2]
        x = x + lidar_to_frame[0, 3]
        assert not np.any(np.abs(x) < 1e-9 * (1 + np.abs(r[:, :3]).max(axis=1)))  # no row on the edge
        keep = (x > 0) | (lidar_to_frame[0, 3] > 0)
        assert 0.4 * len(raw) < keep.sum() < 0.6 * len(raw)  # about half a scan is ahead
        assert s.read(i, "points").tobytes() == raw[keep].astype(np.float32).tobytes(), f"frame {i}"
        assert s.column("num_points")[i] == keep.sum() and s.column("num_points_raw")[i] == len(raw)


def test_labels_and_objects_of_all_equal_those_of_front(front_store, all_store):
    # The decision: labels are made from the stored points. The rows `all` adds have segments that never reach
    # x > 0, so on the paper's grid (x from 2 m) they change no voxel, no depth cell and no box's point count.
    f, a = Store(front_store), Store(all_store)
    names = sorted(n for n in f.arrays if n.startswith("labels/"))
    assert names == sorted(n for n in a.arrays if n.startswith("labels/")) and len(names) == 2
    for i in range(len(f)):
        assert len(a.read(i, "points")) > len(f.read(i, "points"))
        for name in names:
            x, y = f.read(i, name), a.read(i, name)
            assert x.dtype == y.dtype and np.array_equal(x, y), f"frame {i}: {name}"
    for name in f.objects.column_names:
        x, y = numpy_column(f.objects, name), numpy_column(a.objects, name)
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name
    assert int(numpy_column(f.objects, "num_lidar_points").sum()) > 0
    for name in f.frames.column_names:
        if name != "num_points":
            x, y = numpy_column(f.frames, name), numpy_column(a.frames, name)
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name


def test_both_stores_are_complete_for_the_reader_and_for_new_label_sets(front_store, all_store):
    for root in (front_store, all_store):
        s = Store(root)
        assert read_points(s, 0, s.matrix("cam_to_frame", 0)).complete
        assert uncovered_reason(LabelConfig.paper_default("kitti"), s) is None


# ---------------------------------------------------------------------------------------------------------
# Tr_imu_to_velo


def calib_numbers(path: Path, key: str) -> np.ndarray:
    """One calib entry's values, parsed here (not by the converter's reader)."""
    for line in path.read_text().splitlines():
        if line.startswith(key + ":"):
            return np.array([float(v) for v in line.split(":", 1)[1].split()])
    raise AssertionError(f"{key} not in {path}")


def test_calibration_keeps_tr_imu_to_velo_as_the_file_gives_it(front_store, kitti):
    s = Store(front_store)
    assert s.calibration.schema.field("Tr_imu_to_velo").type.list_size == 12
    for i in range(len(s)):
        folder = "testing" if s.column("split")[i] == "test" else "training"
        path = kitti / folder / "calib" / str(s.column("source_calib")[i])
        got = s.matrix("Tr_imu_to_velo", i, "calibration")
        assert got.shape == (3, 4) and got.dtype == np.float64
        assert np.array_equal(got.reshape(-1), calib_numbers(path, "Tr_imu_to_velo")), f"frame {i}"
        assert np.array_equal(s.calibration_of(i)["Tr_velo_to_cam"].reshape(-1), calib_numbers(path, "Tr_velo_to_cam"))


def test_a_calib_file_without_tr_imu_to_velo_stores_nan(kitti_root, tmp_path):
    root = tmp_path / "kitti"
    shutil.copytree(kitti_root, root)
    calib = root / "training" / "calib" / "000003.txt"
    lines = calib.read_text().split("\n")
    calib.write_text("\n".join(ln for ln in lines if not ln.startswith("Tr_imu_to_velo:")))
    convert_kitti(root, tmp_path / "store", splits=["train"], progress=False)
    s = Store(tmp_path / "store")
    by_id = {f: i for i, f in enumerate(s.column("frame_id"))}
    assert np.all(np.isnan(s.matrix("Tr_imu_to_velo", by_id["000003"], "calibration")))
    kept = s.matrix("Tr_imu_to_velo", by_id["000000"], "calibration")
    assert np.array_equal(kept.reshape(-1), calib_numbers(root / "training" / "calib" / "000000.txt", "Tr_imu_to_velo"))


# ---------------------------------------------------------------------------------------------------------
# another --points than the store's: refused


@pytest.mark.parametrize(("first", "then"), [("front", "all"), ("all", "front")])
def test_resume_with_other_points_is_refused(first, then, kitti_root, tmp_path, monkeypatch):
    root = tmp_path / "store"
    crash_after(monkeypatch, 3)
    with pytest.raises(RuntimeError, match="simulated crash"):
        convert_kitti(kitti_root, root, points=first, frames_per_part=1, progress=False)
    monkeypatch.undo()
    before = published_parts(root)
    assert len(before) == 3
    with pytest.raises(OccDataError) as e:
        convert_kitti(kitti_root, root, points=then, frames_per_part=1, progress=False)
    message = str(e.value)
    assert f"holds the velodyne points of --points {first}, this run asks --points {then}" in message
    assert f"{before[0]}/frames.parquet" in message and "--overwrite" in message
    assert published_parts(root) == before  # nothing more published
    # the same --points finishes it
    report = convert_kitti(kitti_root, root, points=first, frames_per_part=1, progress=False)
    assert (report.parts_reused, report.parts_written) == (3, 2)
    assert len(Store(root)) == 5


def test_resume_with_other_points_through_the_cli(kitti_root, tmp_path, capsys, monkeypatch):
    root = tmp_path / "store"
    crash_after(monkeypatch, 2)  # the first part (test-0000, one frame) is published, then the crash
    with pytest.raises(RuntimeError, match="simulated crash"):
        convert_kitti(kitti_root, root, progress=False)
    monkeypatch.undo()
    before = published_parts(root)
    assert before
    rc, out, err = cli(capsys, str(kitti_root), str(root), "--points", "all")
    assert rc == 1 and "Traceback" not in err
    assert err.count("\n") == 1 and "--points front, this run asks --points all" in err
    assert published_parts(root) == before


@pytest.mark.parametrize(("first", "then"), [("front", "all"), ("all", "front")])
def test_continuing_a_committed_store_with_other_points_is_refused(first, then, kitti_root, tmp_path, capsys):
    # committed with val only, then every split: refused before the train and test parts are published
    root = tmp_path / "store"
    assert cli(capsys, str(kitti_root), str(root), "--splits", "val", "--points", first)[0] == 0
    manifest = (root / "manifest.json").read_bytes()
    rc, out, err = cli(capsys, str(kitti_root), str(root), "--points", then)
    assert rc == 1 and "Traceback" not in err
    assert f"manifest.json: the store holds the velodyne points of --points {first}, not --points {then}" in err
    assert published_parts(root) == ["val-0000"] and (root / "manifest.json").read_bytes() == manifest
    # a finished store re-run with its own selection: nothing to do
    rc, out, err = cli(capsys, str(kitti_root), str(root), "--splits", "val", "--points", first)
    assert rc == 0 and "1 parts already done" in out


def test_overwrite_changes_the_selection(kitti_root, tmp_path, capsys):
    root = tmp_path / "store"
    assert cli(capsys, str(kitti_root), str(root), "--splits", "val")[0] == 0
    rc, out, err = cli(capsys, str(kitti_root), str(root), "--splits", "val", "--points", "all", "--overwrite")
    assert rc == 0, err
    assert set(Store(root).column("point_selection").tolist()) == {"all"}


def test_an_unknown_selection_is_refused_before_any_work(kitti_root, tmp_path):
    with pytest.raises(ValueError, match="points must be one of front, all, got 'camera'"):
        convert_kitti(kitti_root, tmp_path / "store", points="camera", progress=False)
    assert not (tmp_path / "store").exists()


def test_help_documents_points(capsys):
    with pytest.raises(SystemExit) as e:
        main(["convert", "kitti", "--help"])
    assert e.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--points {front,all}" in out
    assert "every row of each velodyne file" in out and "x > 0" in out
