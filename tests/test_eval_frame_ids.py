"""``occdata eval STORE PREDICTIONS --frame-ids OUT/frame_ids.txt``: KITTI-format predictions of an exported store.

The export of the ground truth is made here from the export contract (``occdata export kitti`` is written
beside this): per store sample a ``NNNNNN.txt`` of its label_2 lines plus a score column, and ``frame_ids.txt``
of lines ``NNNNNN <store frame id>``. A KITTI store's label_2 is the stored label_2 columns, written by
:func:`occdata.formats.kitti_files.write_labels` (KITTI's 2 decimals, which its stored values have); a Waymo
store's is ``boxes_to_kitti(box_3d, cam_to_frame)`` of each Vehicle (``Car``), Pedestrian and Cyclist,
written with the shortest exact digits (:func:`occdata.eval.kitti_files.write_kitti_folder`, ``repr``): 2
decimals would move a box by up to 5 mm and its yaw by 5 mrad, so that APH could not be 1 exactly.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from simulated_stores import simulated_waymo_store
from tolerance import assert_close

from occdata.cli.main import main
from occdata.errors import InputError, OccDataError
from occdata.eval.evaluator import Evaluator
from occdata.eval.kitti import highest_ap
from occdata.eval.kitti_files import read_frame_ids, write_kitti_folder
from occdata.eval.waymo import TYPE_IDS
from occdata.formats.kitti_files import KittiObjects, write_labels
from occdata.geometry.boxes import boxes_to_kitti, kitti_to_boxes, wrap_angle
from occdata.store import Store

KITTI_NAME_OF_WAYMO_CLASS = {"Vehicle": "Car", "Pedestrian": "Pedestrian", "Cyclist": "Cyclist"}
"""The contract's label_2 names of a Waymo store's classes (Sign is not exported)."""


def _write_frame_ids(out: Path, lines: list[str]) -> Path:
    (out / "frame_ids.txt").write_text("".join(f"{line}\n" for line in lines))
    return out / "frame_ids.txt"


def _export_waymo_ground_truth(store_root: Path, out: Path) -> tuple[Path, Path]:
    """The contract's export of a Waymo store's ground truth as predictions (score 0.9), KITTI ids in store
    order: (the folder of NNNNNN.txt, frame_ids.txt)."""
    store = Store(store_root)
    frames, lines = {}, []
    for row in range(len(store)):
        o = store.objects_of(row)
        names = np.asarray(o["class_name"]).astype(str)
        keep = np.isin(names, list(KITTI_NAME_OF_WAYMO_CLASS))
        boxes = np.asarray(o["box_3d"], dtype=np.float64).reshape(-1, 7)[keep]
        location, hwl, ry = boxes_to_kitti(boxes, store.matrix("cam_to_frame", row))
        kitti_id = f"{row:06d}"
        frames[kitti_id] = {
            "names": np.asarray([KITTI_NAME_OF_WAYMO_CLASS[n] for n in names[keep]], dtype=str),
            "boxes_2d": np.asarray(o["box_2d"], dtype=np.float64).reshape(-1, 4)[keep],
            "alpha": np.asarray(o["alpha"], dtype=np.float64)[keep],
            "dimensions_hwl": hwl,
            "location": location,
            "rotation_y": ry,
            "scores": np.full(int(keep.sum()), 0.9),
        }
        lines.append(f"{kitti_id} {store.frame_id(row)}")
    out.mkdir(parents=True, exist_ok=True)
    write_kitti_folder(out / "pred", frames)
    return out / "pred", _write_frame_ids(out, lines)


_FLOAT32_HEADING = 1e-6
"""The Waymo metrics compute in float32, as the official one does: a heading equal in float64 to ~1e-15 may
round a float32 ULP (~2.4e-7 rad at 2 rad) apart, an APH weight 1 - 2.4e-7 / pi below 1; a few such ULPs."""

_NAMES = {"waymo": ("AP", "APH"), "waymo-let": ("LET-AP", "LET-APL", "LET-APH")}


def export_yaw_change(store_root: Path) -> float:
    """The largest yaw change of the export itself over the store's boxes: ``kitti_to_boxes(boxes_to_kitti(b, C),
    C)`` against ``b``, radians. KITTI's one angle is about the image camera's y axis; a Waymo camera is pitched
    by some theta against the sample frame's z, so a yaw about z comes back as atan(tan yaw / cos^2 theta), up to
    sin^2 theta / 2 apart (~1e-4 rad at the 1.1 degrees of the simulated FRONT_LEFT, 1e-6 at FRONT's 0.1): the
    contract's loss, not the way back's. Centres and sizes come back to the last bits."""
    store = Store(store_root)
    worst = 0.0
    for row in range(len(store)):
        boxes = np.asarray(store.objects_of(row)["box_3d"], dtype=np.float64).reshape(-1, 7)
        C = store.matrix("cam_to_frame", row)
        back = kitti_to_boxes(*boxes_to_kitti(boxes, C), C)
        assert_close(back[:, :6], boxes[:, :6], ulps=256)
        worst = max(worst, float(np.abs(wrap_angle(back[:, 6] - boxes[:, 6])).max(initial=0.0)))
    return worst


def assert_scores_one(ev: Evaluator, store_root: Path) -> None:
    """Every level and type with ground truth at 1 (AP, LET-AP, LET-APL: the centres come back exactly), the
    heading-weighted ones within the export's own yaw change (:func:`export_yaw_change`) and float32."""
    result = ev.compute()
    heading = export_yaw_change(store_root) / np.pi + _FLOAT32_HEADING
    present = set()
    for gt in ev.ground_truth():
        for kind, level in zip(gt["types"].tolist(), gt["difficulty"].tolist(), strict=True):
            name = next(n for n, t in TYPE_IDS.items() if t == kind)
            present |= {("LEVEL_2", name)} | ({("LEVEL_1", name)} if level == 1 else set())
    assert ("LEVEL_2", "VEHICLE") in present  # a real check: the scene has vehicles in view
    for level, kind in present:
        r = result[level][kind]
        for name in _NAMES[ev.metric]:
            want = pytest.approx(1.0, abs=heading if name.endswith("H") else 1e-12)
            assert r[name] == want, (ev.metric, level, kind, name, r[name])


# --- the parser ---------------------------------------------------------------------------------------------


def test_read_frame_ids_gives_the_mapping_and_refuses_bad_lines_by_name(tmp_path):
    path = _write_frame_ids(tmp_path, ["000000 000000", "", "000001 seg_1/155/FRONT", "000000 000000"])
    assert read_frame_ids(path) == {"000000": "000000", "000001": "seg_1/155/FRONT"}
    assert read_frame_ids(path, store_frame_ids=["000000", "seg_1/155/FRONT", "other"]) == read_frame_ids(path)
    with pytest.raises(InputError, match=r"frame_ids.txt, line 3: store frame id 'seg_1/155/FRONT' is not a frame"):
        read_frame_ids(path, store_frame_ids=["000000"])
    bad = {
        "00001 000001": "'00001 000001' is not a line '<six-digit KITTI id> <store frame id>'",
        "0000a1 000001": "'0000a1 000001' is not a line",
        "000001\t000001": r"'000001\\t000001' is not a line",
        "000001": "'000001' is not a line",
        "000001 ": "'000001 ' is not a line",
        "000001  000001": "'000001  000001': a store frame id holds no space",
        "000001 000001 x": "'000001 000001 x': a store frame id holds no space",
        "000001 0000\x0b01": r"'000001 0000\\x0b01': a store frame id holds no space or control character",
        "000000 000003": "KITTI id 000000 is given frame '000003' here and '000000' on line 1: a duplicate id",
        "000004 000000": "store frame '000000' is given KITTI id 000004 here and 000000 on line 1: a duplicate frame",
    }
    for line, message in bad.items():
        path = _write_frame_ids(tmp_path, ["000000 000000", "000002 000002", line])
        with pytest.raises(InputError, match=rf"^{path}, line 3: {message}"):
            read_frame_ids(path)
    path.write_bytes(b"000000 000000\r\n000001 seg_1/155/FRONT\r\n")  # CRLF line ends
    assert read_frame_ids(path) == {"000000": "000000", "000001": "seg_1/155/FRONT"}
    path.write_text("\n\n")
    with pytest.raises(InputError, match=r"frame_ids.txt: holds no line"):
        read_frame_ids(path)
    path.write_bytes(b"000000 caf\xc3\xa9\n")
    with pytest.raises(InputError, match=r"frame_ids.txt, line 1: holds a non-ASCII byte"):
        read_frame_ids(path)
    with pytest.raises(InputError, match="absent.txt: the file does not exist"):
        read_frame_ids(tmp_path / "absent.txt")


# --- a Waymo store ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def waymo_store(tmp_path_factory) -> Path:
    return simulated_waymo_store(tmp_path_factory.mktemp("frame_ids_waymo"), frames=3)


def test_waymo_ground_truth_given_back_scores_one_on_both_metrics(waymo_store, tmp_path, capsys):
    pred, frame_ids = _export_waymo_ground_truth(waymo_store, tmp_path)
    for metric in _NAMES:
        out = tmp_path / f"{metric}.json"
        args = ["eval", str(waymo_store), str(pred), "--frame-ids", str(frame_ids), "--metric", metric]
        assert main([*args, "--json", str(out)]) == 0
        assert "3 of 3 val frames have predictions" in capsys.readouterr().out
        ev = Evaluator(waymo_store, split="val", metric=metric)
        ev.add_kitti_folder(pred, frame_ids=frame_ids)
        assert json.loads(out.read_text()) == json.loads(json.dumps(ev.compute()))  # the CLI's is the API's
        assert_scores_one(ev, waymo_store)
    # the boxes are those that Evaluator.add moves to the vehicle frame from the stored boxes made KITTI and back
    read = Evaluator(waymo_store, split="val")
    read.add_kitti_folder(pred, frame_ids=frame_ids)
    store = Store(waymo_store)
    for row, frame_id in enumerate(read.frame_ids):
        o = store.objects_of(row)
        keep = np.isin(np.asarray(o["class_name"]).astype(str), list(KITTI_NAME_OF_WAYMO_CLASS))
        C = store.matrix("cam_to_frame", row)
        exported = kitti_to_boxes(*boxes_to_kitti(o["box_3d"][keep], C), C)
        direct = Evaluator(waymo_store, split="val")
        direct.add(frame_id, exported, np.full(keep.sum(), 0.9), o["class_name"][keep].astype(str))
        want = direct.predictions[frame_id]
        np.testing.assert_array_equal(read.predictions[frame_id]["types"], want["types"])
        np.testing.assert_array_equal(read.predictions[frame_id]["scores"], want["scores"])
        # metres up to ~50 and angles, through the label text (repr: exact) and the camera frame
        assert_close(read.predictions[frame_id]["boxes"], want["boxes"], ulps=256)


def test_a_perturbed_waymo_box_scores_less(waymo_store, tmp_path):
    pred, frame_ids = _export_waymo_ground_truth(waymo_store, tmp_path)
    lines = (pred / "000001.txt").read_text().splitlines()
    car = next(k for k, line in enumerate(lines) if line.startswith("Car "))
    fields = lines[car].split()
    fields[13] = repr(float(fields[13]) + 1.0)  # 1 m further along the camera's z (IoU < 0.7, inside LET's)
    lines[car] = " ".join(fields)
    (pred / "000001.txt").write_text("\n".join(lines) + "\n")
    plain = Evaluator(waymo_store, split="val")
    plain.add_kitti_folder(pred, frame_ids=frame_ids)
    assert plain.compute()["LEVEL_2"]["VEHICLE"]["AP"] < 1.0
    let = Evaluator(waymo_store, split="val", metric="waymo-let")
    let.add_kitti_folder(pred, frame_ids=frame_ids)
    r = let.compute()["LEVEL_2"]["VEHICLE"]
    assert r["LET-AP"] == pytest.approx(1.0, rel=1e-12) and r["LET-APL"] < 1.0


def test_waymo_unknown_ids_and_classes_are_named(waymo_store, tmp_path, capsys):
    pred, frame_ids = _export_waymo_ground_truth(waymo_store, tmp_path)
    whole = Evaluator(waymo_store, split="val")
    whole.add_kitti_folder(pred, frame_ids=frame_ids)
    # a file the mapping does not name: counted and named, not scored
    (pred / "000099.txt").write_text((pred / "000000.txt").read_text())
    args = ["eval", str(waymo_store), str(pred), "--frame-ids", str(frame_ids)]
    assert main([*args, "--json", str(tmp_path / "r.json")]) == 0
    printed = capsys.readouterr().out
    assert "1 prediction files are not in frame_ids.txt (e.g. 000099.txt): not scored" in printed
    assert json.loads((tmp_path / "r.json").read_text()) == json.loads(json.dumps(whole.compute()))
    (pred / "000099.txt").unlink()
    # a mapping line naming a frame the store does not hold: refused, naming the file and line
    good = frame_ids.read_text()
    frame_ids.write_text(good + "000003 2000000000000000001_000_000_020_000/1553735853762203\n")
    assert main(args) == 1
    assert capsys.readouterr().err.strip() == (
        f"occdata eval: error: {frame_ids}, line 4: store frame id "
        "'2000000000000000001_000_000_020_000/1553735853762203' is not a frame of the store"
    )
    frame_ids.write_text(good)
    # a KITTI class without a Waymo type: refused naming file and line, or dropped and counted
    text = (pred / "000002.txt").read_text()
    (pred / "000002.txt").write_text(text + text.splitlines()[0].replace("Car", "Van", 1) + "\n")
    assert main(args) == 1
    err = capsys.readouterr().err.strip()
    line = len(text.splitlines()) + 1
    assert err.startswith(f"occdata eval: error: {pred / '000002.txt'}, line {line}: class 'Van' is not a class")
    assert "(known: Car, Pedestrian, Cyclist); --drop-unknown-classes leaves such lines out" in err
    assert main([*args, "--drop-unknown-classes"]) == 0
    assert "1 prediction objects of unknown types dropped (Van: 1)" in capsys.readouterr().out
    # a Waymo store's folder without its mapping, and the KITTI metric on a Waymo store: refused, saying why
    assert main(args[:3]) == 1
    assert "need the export's mapping (--frame-ids OUT/frame_ids.txt)" in capsys.readouterr().err
    assert main([*args, "--metric", "kitti"]) == 1
    assert "the kitti metric needs KITTI's difficulty" in capsys.readouterr().err
    with pytest.raises(OccDataError, match="need the export's mapping"):
        Evaluator(waymo_store, split="val").add_kitti_folder(pred)


@pytest.fixture(scope="module")
def five_camera_store(tmp_path_factory, shared_data) -> Path:
    """The simulated segment seen by all five cameras (the cameras the simulator lacks take the real frame's
    calibrations), ``--cameras all``."""
    from occdata.formats import waymo_protos as wp
    from occdata.formats.tfrecord import iter_records_with_spans

    ((_, data),) = list(iter_records_with_spans(shared_data / "waymo" / "v1" / "pvps_data_one_frame.tfrecord"))
    real = wp.Frame()
    real.ParseFromString(data)
    root = tmp_path_factory.mktemp("frame_ids_five")
    return simulated_waymo_store(root, frames=2, cameras="all", calibrations=real.context.camera_calibrations)


def test_five_camera_ground_truth_given_back_scores_one(five_camera_store, tmp_path):
    pred, frame_ids = _export_waymo_ground_truth(five_camera_store, tmp_path)
    mapping = read_frame_ids(frame_ids)
    assert len(mapping) == 10 and {f.rsplit("/", 1)[1] for f in mapping.values()} == {
        "FRONT", "FRONT_LEFT", "FRONT_RIGHT", "SIDE_LEFT", "SIDE_RIGHT"
    }  # fmt: skip
    for metric in _NAMES:
        ev = Evaluator(five_camera_store, split="val", metric=metric)
        ev.add_kitti_folder(pred, frame_ids=frame_ids)
        assert not ev.missing() and not ev.unmatched and not ev.unmapped
        assert_scores_one(ev, five_camera_store)
    # the same files under another camera's sample are boxes in the wrong camera: they score less
    swapped = {kitti_id: mapping[f"{(int(kitti_id) + 1) % 10:06d}"] for kitti_id in mapping}
    _write_frame_ids(tmp_path, [f"{k} {f}" for k, f in swapped.items()])
    ev = Evaluator(five_camera_store, split="val")
    ev.add_kitti_folder(pred, frame_ids=frame_ids)
    assert ev.compute()["LEVEL_2"]["VEHICLE"]["AP"] < 0.5


# --- the real KITTI store -----------------------------------------------------------------------------------


def _export_kitti_ground_truth(store_root: Path, out: Path, kitti_id_of=None) -> tuple[Path, Path]:
    """The contract's export of a KITTI store's training label_2 plus a score column (write_labels), KITTI id =
    store frame id unless ``kitti_id_of`` (store frame id -> KITTI id) says otherwise: (the training label
    folder, frame_ids.txt, one line per exported frame, testing's too)."""
    store = Store(store_root)
    splits = store.column("split").astype(str)
    lines = []
    for row in range(len(store)):
        frame_id = store.frame_id(row)
        kitti_id = (kitti_id_of or {}).get(frame_id, frame_id)
        lines.append(f"{kitti_id} {frame_id}")
        if splits[row] == "test":
            continue
        o = store.objects_of(row)
        m = len(o["class_name"])
        objects = KittiObjects.from_columns(
            o["class_name"].astype(str), o["truncation"], o["occlusion"], o["alpha"], o["box_2d"],
            o["dimensions_hwl"], o["location"], o["rotation_y"], np.linspace(0.9, 0.5, m),
        )  # fmt: skip
        write_labels(out / "label_2" / f"{kitti_id}.txt", objects)
    return out / "label_2", _write_frame_ids(out, lines)


def _assert_highest(result: dict, metrics=("bbox", "bev", "3d", "aos")) -> int:
    """Every class, difficulty and metric at the highest AP its number of boxes allows (100 from 41 on); returns
    how many are above 0."""
    reached = 0
    for cls in ("Car", "Pedestrian", "Cyclist"):
        for d, n in enumerate(result[cls]["num_gt"]):
            r40, r11 = highest_ap(n)
            for s in ("strict", "loose"):
                for metric in metrics:
                    got = result[cls][s][metric]
                    assert got["AP_R40"][d] == pytest.approx(r40, rel=1e-9, abs=1e-9), (cls, d, s, metric)
                    assert got["AP_R11"][d] == pytest.approx(r11, rel=1e-9, abs=1e-9), (cls, d, s, metric)
            reached += r40 > 0
    return reached


def test_kitti_ground_truth_given_back_scores_the_highest_ap(kitti_sample_store, tmp_path, capsys):
    # testing 000000 and training 000000 are both exported: the same line twice
    pred, frame_ids = _export_kitti_ground_truth(kitti_sample_store, tmp_path)
    assert frame_ids.read_text().splitlines().count("000000 000000") == 2
    args = ["eval", str(kitti_sample_store), str(pred), "--frame-ids", str(frame_ids), "--split", "trainval"]
    assert main([*args, "--json", str(tmp_path / "r.json")]) == 0
    assert "4 of 4 trainval frames have predictions" in capsys.readouterr().out
    assert _assert_highest(json.loads((tmp_path / "r.json").read_text())) >= 3
    # the mapping is used: KITTI ids that are not the store's (000001 <-> 000003 swapped) score the same
    swapped, swapped_ids = _export_kitti_ground_truth(
        kitti_sample_store, tmp_path / "swapped", {"000001": "000003", "000003": "000001"}
    )
    assert "000001 000003" in swapped_ids.read_text().splitlines()
    ev = Evaluator(kitti_sample_store, split="trainval")
    ev.add_kitti_folder(swapped, frame_ids=swapped_ids)
    _assert_highest(ev.compute())
    unmapped = Evaluator(kitti_sample_store, split="trainval")
    unmapped.add_kitti_folder(swapped)  # file names taken as store frame ids: the wrong frames' boxes
    assert unmapped.compute()["Car"]["strict"]["3d"]["AP_R40"][0] < ev.compute()["Car"]["strict"]["3d"]["AP_R40"][0]
    # val only: the training frames' files are named, not scored
    val = Evaluator(kitti_sample_store, split="val")
    val.add_kitti_folder(pred, frame_ids=frame_ids)
    assert "2 predicted frame ids are not in the split (e.g. 000000, 000003): not scored" in val.report()


def test_a_perturbed_kitti_box_scores_less_and_bad_mappings_are_refused(kitti_sample_store, tmp_path, capsys):
    pred, frame_ids = _export_kitti_ground_truth(kitti_sample_store, tmp_path)
    exact = Evaluator(kitti_sample_store, split="trainval")
    exact.add_kitti_folder(pred, frame_ids=frame_ids)
    lines = (pred / "000003.txt").read_text().splitlines()
    car = next(k for k, line in enumerate(lines) if line.startswith("Car "))
    fields = lines[car].split()
    fields[13] = f"{float(fields[13]) + 1.0:.2f}"  # 1 m deeper
    lines[car] = " ".join(fields)
    (pred / "000003.txt").write_text("\n".join(lines) + "\n")
    moved = Evaluator(kitti_sample_store, split="trainval")
    moved.add_kitti_folder(pred, frame_ids=frame_ids)
    a, b = exact.compute()["Car"]["strict"], moved.compute()["Car"]["strict"]
    assert b["3d"]["AP_R40"][2] < a["3d"]["AP_R40"][2] and b["bbox"] == a["bbox"]  # the 2D box is unchanged
    args = ["eval", str(kitti_sample_store), str(pred), "--frame-ids", str(frame_ids), "--split", "trainval"]
    good = frame_ids.read_text()
    for extra, message in (
        ("000007 007480", "line 6: store frame id '007480' is not a frame of the store"),
        ("000003 000006", "line 6: KITTI id 000003 is given frame '000006' here and '000003' on line 3"),
        ("3 000003", "line 6: '3 000003' is not a line '<six-digit KITTI id> <store frame id>'"),
    ):
        frame_ids.write_text(good + extra + "\n")
        assert main(args) == 1
        assert capsys.readouterr().err.startswith(f"occdata eval: error: {frame_ids}, {message}"), extra
    frame_ids.write_text("000000 000000\n000003 000003\n")
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "2 prediction files are not in frame_ids.txt (e.g. 000001.txt, 000006.txt): not scored" in printed
    assert "2 of 4 trainval frames have predictions" in printed


def test_help_documents_the_option(capsys):
    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    printed = " ".join(capsys.readouterr().out.split())
    assert "--frame-ids FILE" in printed and "frame_ids.txt of an `occdata export kitti` folder" in printed


def test_fuzzed_frame_ids_evaluate_or_are_refused_by_file(kitti_sample_store, tmp_path, capsys):
    from test_eval_fuzz import MUTATIONS, _fuzz, _judge, mutate

    pred, frame_ids = _export_kitti_ground_truth(kitti_sample_store, tmp_path)
    good = frame_ids.read_bytes()
    args = ["eval", str(kitti_sample_store), str(pred), "--frame-ids", str(frame_ids), "--split", "trainval"]
    assert main(args) == 0  # the unmutated mapping evaluates
    capsys.readouterr()

    def one(kind, rng, outcome):
        frame_ids.write_bytes(mutate(good, kind, rng))
        code = main(args)
        return _judge(code, capsys.readouterr().err, f"occdata eval: error: {frame_ids}", outcome)

    # a mutation of a 5-line mapping of 6-digit ids almost always breaks a line or names a frame the store lacks
    assert _fuzz(4 * len(MUTATIONS), 20250612, one)["refused"] > 0


# --- with the real exporter ---------------------------------------------------------------------------------


def _labels_as_predictions(out: Path, pred: Path) -> Path:
    """The export's label_2 files given back as predictions: each line with a score (DontCare left out)."""
    pred.mkdir(parents=True)
    for f in sorted((out / "training" / "label_2").glob("*.txt")):
        lines = [line for line in f.read_text().splitlines() if not line.startswith("DontCare")]
        (pred / f.name).write_text("".join(f"{line} 0.9\n" for line in lines))
    return pred


def test_the_exported_folders_ground_truth_given_back_scores_one(waymo_store, kitti_sample_store, tmp_path, capsys):
    """``occdata export kitti`` then ``occdata eval --frame-ids``: its label_2 as predictions score 1 (Waymo, both
    metrics) and the highest AP (KITTI)."""
    assert main(["export", "kitti", str(waymo_store), str(tmp_path / "w"), "--no-progress"]) == 0
    pred = _labels_as_predictions(tmp_path / "w", tmp_path / "wp")
    for metric in _NAMES:
        ev = Evaluator(waymo_store, split="val", metric=metric)
        ev.add_kitti_folder(pred, frame_ids=tmp_path / "w" / "frame_ids.txt")
        assert len(ev.predictions) == len(Store(waymo_store).frame_indices("val"))
        assert_scores_one(ev, waymo_store)
    assert main(["export", "kitti", str(kitti_sample_store), str(tmp_path / "k"), "--no-progress"]) == 0
    pred = _labels_as_predictions(tmp_path / "k", tmp_path / "kp")
    args = ["eval", str(kitti_sample_store), str(pred), "--frame-ids", str(tmp_path / "k" / "frame_ids.txt")]
    assert main([*args, "--split", "trainval", "--json", str(tmp_path / "r.json")]) == 0
    assert _assert_highest(json.loads((tmp_path / "r.json").read_text())) >= 3
