"""KITTI parsers and layout, on the real shipped frames (occdata/demo_data/kitti) and on broken copies."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from occdata.classes import KITTI_CLASSES
from occdata.converters.kitti.layout import (
    KittiLayout,
    available_splits,
    find_frames,
    standard_split_ids,
)
from occdata.errors import InputError
from occdata.formats.kitti_files import (
    KittiObjects,
    count_nonfinite,
    read_calib,
    read_image,
    read_image_size,
    read_labels,
    read_velodyne,
    write_calib,
    write_labels,
)
from occdata.geometry import KittiCalibration

TRAIN_IDS = ("000000", "000001", "000003", "000006")


def _numbers(path: Path, key: str) -> list[float]:
    """The values of one calib entry, parsed here independently of read_calib."""
    for line in path.read_text().splitlines():
        if line.startswith(key + ":"):
            return [float(v) for v in line.split(":", 1)[1].split()]
    raise AssertionError(f"{key} not in {path}")


# --- calib ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("frame_id", TRAIN_IDS)
def test_calib_values_equal_the_file(kitti_root, frame_id):
    path = kitti_root / "training" / "calib" / f"{frame_id}.txt"
    calib = read_calib(path)
    for key, shape in (("P0", (3, 4)), ("P1", (3, 4)), ("P2", (3, 4)), ("P3", (3, 4)), ("R0_rect", (3, 3)),
                       ("Tr_velo_to_cam", (3, 4)), ("Tr_imu_to_velo", (3, 4))):  # fmt: skip
        value = getattr(calib, key)
        assert value.shape == shape and value.dtype == np.float64
        np.testing.assert_array_equal(value.reshape(-1), _numbers(path, key))


def test_calib_known_values(kitti_root):
    c = read_calib(kitti_root / "training" / "calib" / "000000.txt")
    assert c.P2[0, 0] == 707.0493 and c.P2[0, 3] == 45.75831 and c.Tr_velo_to_cam[2, 3] == -0.3321029
    assert read_calib(kitti_root / "training" / "calib" / "000001.txt").P2[0, 0] == 721.5377
    assert read_calib(kitti_root / "training" / "calib" / "000006.txt").P2[0, 0] == 718.3351


def test_calib_round_trip_is_byte_exact(kitti_root, tmp_path):
    src = kitti_root / "training" / "calib" / "000000.txt"
    calib = read_calib(src)
    out = tmp_path / "calib.txt"
    extra = {"Tr_imu_to_velo": np.array(_numbers(src, "Tr_imu_to_velo")).reshape(3, 4)}
    write_calib(out, calib, extra=extra)
    assert out.read_bytes() == src.read_bytes()
    again = read_calib(out)
    for key in ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"):
        np.testing.assert_array_equal(getattr(again, key), getattr(calib, key))


def test_calib_round_trip_of_arbitrary_values(tmp_path):
    rng = np.random.default_rng(0)
    P2 = np.array([[700.0, 0, 600, 45.1], [0, 700.0, 180, 0.2], [0, 0, 1, 0.003]])
    calib = KittiCalibration(P0=P2, P1=P2, P2=P2, P3=P2, R0_rect=rng.normal(size=(3, 3)),
                             Tr_velo_to_cam=rng.normal(size=(3, 4)))  # fmt: skip
    write_calib(tmp_path / "c.txt", calib)
    again = read_calib(tmp_path / "c.txt")
    # %.12e keeps 13 significant digits
    np.testing.assert_allclose(again.R0_rect, calib.R0_rect, rtol=1e-12)
    np.testing.assert_allclose(again.Tr_velo_to_cam, calib.Tr_velo_to_cam, rtol=1e-12)


def test_calib_accepts_other_spellings(kitti_root, tmp_path):
    text = (kitti_root / "training" / "calib" / "000001.txt").read_text()
    text = text.replace("R0_rect:", "R_rect:").replace("Tr_velo_to_cam:", "Tr_velo_cam:")
    (tmp_path / "c.txt").write_text(text)
    ref = read_calib(kitti_root / "training" / "calib" / "000001.txt")
    got = read_calib(tmp_path / "c.txt")
    np.testing.assert_array_equal(got.R0_rect, ref.R0_rect)
    np.testing.assert_array_equal(got.Tr_velo_to_cam, ref.Tr_velo_to_cam)


def _calib_lines(kitti_root) -> list[str]:
    return (kitti_root / "training" / "calib" / "000001.txt").read_text().splitlines()


def test_calib_missing_p2(kitti_root, tmp_path):
    bad = tmp_path / "calib.txt"
    bad.write_text("\n".join(ln for ln in _calib_lines(kitti_root) if not ln.startswith("P2:")) + "\n")
    with pytest.raises(InputError) as e:
        read_calib(bad)
    assert e.value.path == str(bad) and "P2" in str(e.value)


@pytest.mark.parametrize("key", ["P2", "Tr_imu_to_velo"])
def test_calib_entry_with_11_values(kitti_root, tmp_path, key):
    lines = _calib_lines(kitti_root)
    lineno = next(i for i, ln in enumerate(lines) if ln.startswith(f"{key}:"))
    lines[lineno] = " ".join(lines[lineno].split()[:-1])
    bad = tmp_path / "calib.txt"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        read_calib(bad)
    assert e.value.path == str(bad) and e.value.line == lineno + 1
    assert f"{key} must have 12 values, found 11" in e.value.reason


@pytest.mark.parametrize("value", ["abc", "nan", "inf"])
def test_calib_non_numeric_or_non_finite(kitti_root, tmp_path, value):
    lines = _calib_lines(kitti_root)
    fields = lines[5].split()
    assert fields[0] == "Tr_velo_to_cam:"
    fields[3] = value
    lines[5] = " ".join(fields)
    bad = tmp_path / "calib.txt"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        read_calib(bad)
    assert e.value.path == str(bad) and e.value.line == 6 and "Tr_velo_to_cam" in e.value.reason


def test_calib_without_tr_imu_to_velo_reads_none(kitti_root, tmp_path):
    # some KITTI-style exports write the six matrices only
    lines = [ln for ln in _calib_lines(kitti_root) if not ln.startswith("Tr_imu_to_velo:")]
    assert len(lines) < len(_calib_lines(kitti_root))
    (tmp_path / "c.txt").write_text("\n".join(lines) + "\n")
    got, ref = read_calib(tmp_path / "c.txt"), read_calib(kitti_root / "training" / "calib" / "000001.txt")
    assert got.Tr_imu_to_velo is None and ref.Tr_imu_to_velo is not None
    np.testing.assert_array_equal(got.Tr_velo_to_cam, ref.Tr_velo_to_cam)


def test_calib_missing_file(tmp_path):
    with pytest.raises(InputError) as e:
        read_calib(tmp_path / "nope.txt")
    assert "nope.txt" in str(e.value)


# --- labels --------------------------------------------------------------------------------------------


def test_labels_of_000001(kitti_root):
    obj = read_labels(kitti_root / "training" / "label_2" / "000001.txt")
    assert len(obj) == 7
    assert list(obj.type) == ["Truck", "Car", "Cyclist", "DontCare", "DontCare", "DontCare", "DontCare"]
    assert obj.bbox.shape == (7, 4) and obj.dimensions_hwl.shape == (7, 3) and obj.location.shape == (7, 3)
    assert obj.occluded.dtype == np.int64 and obj.truncated.dtype == np.float64
    # Truck 0.00 0 -1.57 599.41 156.40 629.75 189.25 2.85 2.63 12.34 0.47 1.49 69.44 -1.56
    np.testing.assert_array_equal(obj.bbox[0], [599.41, 156.40, 629.75, 189.25])
    np.testing.assert_array_equal(obj.dimensions_hwl[0], [2.85, 2.63, 12.34])
    np.testing.assert_array_equal(obj.location[0], [0.47, 1.49, 69.44])
    assert obj.rotation_y[0] == -1.56 and obj.alpha[0] == -1.57 and obj.occluded[2] == 3
    assert obj.occluded[3] == -1 and obj.alpha[3] == -10 and obj.location[3, 0] == -1000
    assert np.all(np.isnan(obj.score))


@pytest.mark.parametrize("frame_id", TRAIN_IDS)
def test_labels_round_trip_is_byte_exact(kitti_root, tmp_path, frame_id):
    src = kitti_root / "training" / "label_2" / f"{frame_id}.txt"
    obj = read_labels(src)
    assert set(obj.type) <= set(KITTI_CLASSES)
    write_labels(tmp_path / "l.txt", obj)
    assert (tmp_path / "l.txt").read_bytes() == src.read_bytes()


def test_labels_with_scores_round_trip(kitti_root, tmp_path):
    obj = read_labels(kitti_root / "training" / "label_2" / "000006.txt")
    scored = KittiObjects(**{**obj.__dict__, "score": np.linspace(0.1, 0.9, len(obj))})
    write_labels(tmp_path / "r.txt", scored)
    assert all(len(line.split()) == 16 for line in (tmp_path / "r.txt").read_text().splitlines())
    again = read_labels(tmp_path / "r.txt")
    np.testing.assert_allclose(again.score, np.round(scored.score, 2))
    np.testing.assert_array_equal(again.location, obj.location)


def test_empty_label_file(tmp_path):
    (tmp_path / "e.txt").write_text("")
    obj = read_labels(tmp_path / "e.txt")
    assert len(obj) == 0 and obj.bbox.shape == (0, 4) and obj.location.shape == (0, 3)
    write_labels(tmp_path / "e2.txt", obj)
    assert (tmp_path / "e2.txt").read_bytes() == b""


def _label_lines(kitti_root) -> list[str]:
    return (kitti_root / "training" / "label_2" / "000001.txt").read_text().splitlines()


def test_label_line_with_14_fields(kitti_root, tmp_path):
    lines = _label_lines(kitti_root)
    lines[2] = " ".join(lines[2].split()[:14])
    bad = tmp_path / "l.txt"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        read_labels(bad)
    assert e.value.path == str(bad) and e.value.line == 3 and "14" in e.value.reason


def test_label_unknown_class(kitti_root, tmp_path):
    lines = _label_lines(kitti_root)
    lines[1] = lines[1].replace("Car", "Bus", 1)
    bad = tmp_path / "l.txt"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        read_labels(bad)
    assert e.value.path == str(bad) and e.value.line == 2 and "Bus" in e.value.reason


@pytest.mark.parametrize(("field", "value"), [(5, "x12"), (13, "nan"), (2, "1.5")])
def test_label_non_number(kitti_root, tmp_path, field, value):
    lines = _label_lines(kitti_root)
    fields = lines[0].split()
    fields[field] = value
    lines[0] = " ".join(fields)
    bad = tmp_path / "l.txt"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        read_labels(bad)
    assert e.value.path == str(bad) and e.value.line == 1


# --- velodyne ------------------------------------------------------------------------------------------


def test_velodyne_shape(kitti_root):
    path = kitti_root / "training" / "velodyne" / "000001.bin"
    pts = read_velodyne(path)
    assert pts.dtype == np.float32 and pts.ndim == 2 and pts.shape[1] == 4
    assert pts.shape[0] * 16 == path.stat().st_size
    assert count_nonfinite(pts) == 0
    assert 0.0 <= pts[:, 3].min() and pts[:, 3].max() <= 1.0


def test_velodyne_17_bytes(tmp_path):
    bad = tmp_path / "v.bin"
    bad.write_bytes(bytes(17))
    with pytest.raises(InputError) as e:
        read_velodyne(bad)
    assert e.value.path == str(bad) and "17" in e.value.reason


def test_velodyne_nonfinite_points_are_returned(tmp_path):
    pts = np.array([[1, 2, 3, 0.5], [np.nan, 0, 0, 0], [0, np.inf, 0, 0]], dtype=np.float32)
    pts.tofile(tmp_path / "v.bin")
    got = read_velodyne(tmp_path / "v.bin")
    assert got.shape == (3, 4) and count_nonfinite(got) == 2


# --- images --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("folder", "frame_id", "size_wh"),
    [("training", "000000", (1224, 370)), ("training", "000001", (1242, 375)),
     ("training", "000003", (1242, 375)), ("training", "000006", (1238, 374)),
     ("testing", "000000", (1242, 375))],
)  # fmt: skip
def test_image_sizes(kitti_root, folder, frame_id, size_wh):
    path = kitti_root / folder / "image_2" / f"{frame_id}.png"
    w, h = size_wh
    assert read_image_size(path) == (h, w)
    img = read_image(path)
    assert img.shape == (h, w, 3) and img.dtype == np.uint8


def test_image_is_rgb(kitti_root, tmp_path):
    import cv2

    rgb = np.zeros((4, 5, 3), dtype=np.uint8)
    rgb[..., 0] = 200  # red
    cv2.imwrite(str(tmp_path / "r.png"), rgb[:, :, ::-1])
    assert np.all(read_image(tmp_path / "r.png")[..., 0] == 200)
    assert np.all(read_image(tmp_path / "r.png")[..., 2] == 0)


@pytest.mark.parametrize("keep", [0.5, 0.999])
def test_truncated_png(kitti_root, tmp_path, keep):
    data = (kitti_root / "training" / "image_2" / "000001.png").read_bytes()
    bad = tmp_path / "000001.png"
    bad.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(InputError) as e:
        read_image(bad)
    assert e.value.path == str(bad) and "truncated" in e.value.reason
    assert read_image_size(bad) == (375, 1242)  # the header alone is still there


def test_corrupt_png(kitti_root, tmp_path):
    data = bytearray((kitti_root / "training" / "image_2" / "000001.png").read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad = tmp_path / "c.png"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError) as e:
        read_image(bad)
    assert e.value.path == str(bad)


def test_not_an_image(tmp_path):
    bad = tmp_path / "x.png"
    bad.write_bytes(b"hello, this is not an image")
    with pytest.raises(InputError):
        read_image(bad)
    with pytest.raises(InputError):
        read_image_size(bad)


# --- layout --------------------------------------------------------------------------------------------


def test_find_frames_on_the_demo_root(kitti_root):
    assert available_splits(kitti_root) == ("train", "val", "trainval", "test")
    frames = find_frames(kitti_root)
    assert [e.frame_id for e in frames["trainval"]] == list(TRAIN_IDS)
    assert sorted(e.frame_id for e in frames["train"] + frames["val"]) == list(TRAIN_IDS)
    assert [e.frame_id for e in frames["test"]] == ["000000"]
    t = frames["test"][0]
    assert t.label is None and t.image == kitti_root / "testing" / "image_2" / "000000.png"
    for e in frames["trainval"]:
        assert e.split == "trainval" and e.label == kitti_root / "training" / "label_2" / f"{e.frame_id}.txt"
        assert e.image.is_file() and e.velodyne.is_file() and e.calib.is_file() and e.label.is_file()
    only = find_frames(kitti_root, "val")
    assert list(only) == ["val"]


def test_standard_lists():
    sizes = {s: len(standard_split_ids(s)) for s in ("train", "val", "trainval", "test")}
    assert sizes == {"train": 3712, "val": 3769, "trainval": 7481, "test": 7518}
    assert sorted(standard_split_ids("train") + standard_split_ids("val")) == standard_split_ids("trainval")


def _copy_frame(kitti_root: Path, root: Path, frame_id: str) -> None:
    for sub, suffix in (("image_2", ".png"), ("velodyne", ".bin"), ("calib", ".txt"), ("label_2", ".txt")):
        (root / "training" / sub).mkdir(parents=True, exist_ok=True)
        shutil.copy(kitti_root / "training" / sub / f"{frame_id}{suffix}", root / "training" / sub)


def test_fallback_to_standard_lists_names_the_missing_file(kitti_root, tmp_path):
    root = tmp_path / "kitti"
    _copy_frame(kitti_root, root, "000000")
    _copy_frame(kitti_root, root, "000003")
    layout = KittiLayout(root)
    assert layout.available_splits() == ("train", "val", "trainval")  # no testing/ folder: no test split
    assert layout.split_ids("train") == standard_split_ids("train")
    with pytest.raises(InputError) as e:
        find_frames(root, ["train"])
    # 000000 and 000003 are there; the standard train list's next id is 000007
    assert e.value.path == str(root / "training" / "image_2" / "000007.png")
    assert "train" in e.value.reason and "standard" in e.value.reason


def test_imagesets_listing_an_id_without_files(kitti_root, tmp_path):
    root = tmp_path / "kitti"
    _copy_frame(kitti_root, root, "000001")
    (root / "ImageSets").mkdir()
    (root / "ImageSets" / "val.txt").write_text("000001\n000006")
    with pytest.raises(InputError) as e:
        find_frames(root, "val")
    assert e.value.path == str(root / "training" / "image_2" / "000006.png")
    assert str(root / "ImageSets" / "val.txt") in e.value.reason
    # a missing label alone is named too
    shutil.copy(kitti_root / "training" / "image_2" / "000006.png", root / "training" / "image_2")
    shutil.copy(kitti_root / "training" / "velodyne" / "000006.bin", root / "training" / "velodyne")
    shutil.copy(kitti_root / "training" / "calib" / "000006.txt", root / "training" / "calib")
    with pytest.raises(InputError) as e:
        find_frames(root, "val")
    assert e.value.path == str(root / "training" / "label_2" / "000006.txt")
    shutil.copy(kitti_root / "training" / "label_2" / "000006.txt", root / "training" / "label_2")
    assert [f.frame_id for f in find_frames(root, "val")["val"]] == ["000001", "000006"]


def test_malformed_split_list(kitti_root, tmp_path):
    root = tmp_path / "kitti"
    _copy_frame(kitti_root, root, "000001")
    (root / "ImageSets").mkdir()
    (root / "ImageSets" / "train.txt").write_text("000001\n12ab\n")
    with pytest.raises(InputError) as e:
        find_frames(root, "train")
    assert e.value.path == str(root / "ImageSets" / "train.txt") and e.value.line == 2


def test_missing_split_folder(tmp_path):
    (tmp_path / "training").mkdir()
    assert available_splits(tmp_path) == ("train", "val", "trainval")
    with pytest.raises(InputError) as e:
        find_frames(tmp_path, "test")
    assert "testing" in str(e.value)
