"""The evaluator on a store of the shipped real KITTI frames: prediction files, frame matching, merging, the CLI."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from gloo_ranks import run_ranks
from simulated_stores import simulated_waymo_store
from tolerance import assert_close

from occdata.cli.main import main
from occdata.converters.kitti.convert import convert_kitti
from occdata.errors import InputError, OccDataError
from occdata.eval.evaluator import Evaluator
from occdata.eval.kitti import highest_ap
from occdata.eval.kitti_files import format_kitti_predictions, parse_kitti_predictions, read_kitti_folder

# label_2 lines of the real frame 000006 (shipped in occdata/demo_data/kitti), with a score appended
REAL_LINES = """\
Car 0.00 0 -1.55 548.00 171.33 572.40 194.42 1.48 1.56 3.62 -2.72 0.82 48.22 -1.62 0.93
Car 0.00 0 -1.21 505.25 168.37 575.44 209.18 1.67 1.64 4.32 -2.61 1.13 31.73 -1.30 0.5
Cyclist 0.00 3 -1.95 0.00 164.31 38.45 261.96 1.71 0.49 1.74 -16.53 2.39 20.32 -2.61 7
"""


@pytest.fixture(scope="module")
def store_root(kitti_root, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("eval") / "store"
    convert_kitti(kitti_root, root, workers=1, progress=False)
    return root


def _noisy_predictions(ev: Evaluator, seed: int = 0) -> dict:
    """Ground-truth boxes of the default classes, moved a little, with random scores, and a false positive."""
    rng = np.random.default_rng(seed)
    out = {}
    for frame_id, gt in zip(ev.frame_ids, ev.ground_truth(), strict=True):
        keep = np.isin(gt["names"], ev.classes)
        boxes = gt["boxes_3d"][keep].copy()
        boxes[:, :3] += rng.normal(0, 0.2, (len(boxes), 3))
        boxes = np.concatenate([boxes, [[20.0, 3.0, -0.8, 4.0, 1.7, 1.5, 0.3]]])
        names = np.concatenate([gt["names"][keep], ["Car"]])
        out[frame_id] = (boxes, rng.random(len(boxes)), names)
    return out


def test_prediction_lines_round_trip_exactly():
    parsed = parse_kitti_predictions(REAL_LINES, "000006.txt")
    assert parsed["names"].tolist() == ["Car", "Car", "Cyclist"]
    np.testing.assert_array_equal(parsed["scores"], [0.93, 0.5, 7.0])
    np.testing.assert_array_equal(parsed["location"][0], [-2.72, 0.82, 48.22])
    np.testing.assert_array_equal(parsed["dimensions_hwl"][2], [1.71, 0.49, 1.74])
    again = parse_kitti_predictions(format_kitti_predictions(parsed))
    for key, value in parsed.items():
        np.testing.assert_array_equal(again[key], value, err_msg=key)
    awkward = {**parsed, "scores": np.array([0.1 + 0.2, 1e-17, 123456789.123456789])}
    back = parse_kitti_predictions(format_kitti_predictions(awkward))
    assert back["scores"].tolist() == awkward["scores"].tolist()  # bit for bit


def test_malformed_prediction_files_name_file_and_line(tmp_path):
    label_only = REAL_LINES.splitlines()[0].rsplit(" ", 1)[0]
    with pytest.raises(InputError, match=r"000006.txt, line 2: has 15 columns.*adds the score"):
        parse_kitti_predictions("\n" + label_only + "\n", "000006.txt")
    # the field by name and position, and the value, as the converter's label_2 parser says it
    lines = REAL_LINES.splitlines()
    high = "\n".join([lines[0], lines[1].rsplit(" ", 1)[0] + " high", lines[2]])
    with pytest.raises(InputError, match=r"^x.txt, line 2: score \(field 16\) is not a number: 'high'$"):
        parse_kitti_predictions(high, "x.txt")
    with pytest.raises(InputError, match=r"^x.txt, line 1: alpha \(field 4\) is not a number: 'banana'$"):
        parse_kitti_predictions(REAL_LINES.replace("-1.55", "banana", 1), "x.txt")
    with pytest.raises(InputError, match=r"^x.txt, line 1: score \(field 16\) is not finite: 'nan'$"):
        parse_kitti_predictions(REAL_LINES.replace("0.93", "nan", 1), "x.txt")
    with pytest.raises(InputError, match="holds no <frame_id>.txt"):
        read_kitti_folder(tmp_path)
    # a byte that is not ASCII (the converter's parser refuses it in the same words): named with its line
    (tmp_path / "000006.txt").write_bytes(REAL_LINES.encode().replace(b"Cyclist", b"Cycl\xefst"))
    with pytest.raises(InputError, match=r"000006.txt, line 3: holds a non-ASCII byte"):
        read_kitti_folder(tmp_path)


def test_unknown_classes_are_refused_or_dropped_and_counted(store_root, tmp_path, capsys):
    text = REAL_LINES.replace("Car", "Vehicle", 1).replace("Cyclist", "car")
    with pytest.raises(InputError, match=r"^000006.txt, line 1: class 'Vehicle' is not a KITTI class \(known: Car, "
                       r"Van, Truck, Pedestrian, Person_sitting, Cyclist, Tram, Misc, DontCare\); "
                       r"--drop-unknown-classes"):  # fmt: skip
        parse_kitti_predictions(text, "000006.txt")
    (tmp_path / "pred").mkdir()
    (tmp_path / "pred" / "000006.txt").write_text(text)
    (tmp_path / "pred" / "000001.txt").write_text("Vehicle" + REAL_LINES.splitlines()[0][3:] + "\n")
    ev = Evaluator(store_root, split="val")
    with pytest.raises(InputError, match="000001.txt, line 1: class 'Vehicle'"):
        ev.add_kitti_folder(tmp_path / "pred")
    assert ev.predictions == {} and not ev.dropped  # nothing half-added
    ev.add_kitti_folder(tmp_path / "pred", drop_unknown_classes=True)
    assert ev.predictions["000006"]["names"].tolist() == ["Car"]  # the second line, scored as it is
    assert len(ev.predictions["000001"]["names"]) == 0
    assert ev.dropped == {"Vehicle": 2, "car": 1}
    assert "3 prediction lines of unknown classes dropped (Vehicle: 2, car: 1)" in ev.report()
    # the CLI: refused with one line naming the file and line, no traceback; the flag drops and reports
    pred = tmp_path / "pred"
    assert main(["eval", str(store_root), str(pred)]) == 1
    assert capsys.readouterr().err.startswith(f"occdata eval: error: {pred / '000001.txt'}, line 1: class 'Vehicle'")
    assert main(["eval", str(store_root), str(pred), "--drop-unknown-classes"]) == 0
    printed = capsys.readouterr().out
    assert "3 prediction lines of unknown classes dropped (Vehicle: 2, car: 1)" in printed
    assert "Car AP_R40@0.70, 0.70, 0.70:" in printed


def test_written_folder_scores_like_the_predictions_added(store_root, tmp_path):
    ev = Evaluator(store_root, split="trainval")
    for frame_id, (boxes, scores, names) in _noisy_predictions(ev).items():
        ev.add(frame_id, torch.from_numpy(boxes), scores, names)  # tensors and names accepted
    direct = ev.compute()
    ev.write_kitti_folder(tmp_path / "pred")
    assert sorted(p.stem for p in (tmp_path / "pred").iterdir()) == sorted(ev.frame_ids)
    read = Evaluator(store_root, split="trainval")
    read.add_kitti_folder(tmp_path / "pred")
    assert read.compute() == direct
    for f in ev.frame_ids:
        # metres up to ~50 and angles: through label_2 text and the camera frame and back
        assert_close(read.predictions[f]["boxes_3d"], ev.predictions[f]["boxes_3d"], ulps=256)
    car = direct["Car"]["strict"]["3d"]["AP_R40"]
    assert 0 < car[1] < 100  # moved boxes and a false positive: neither nothing nor everything


def test_ground_truth_as_predictions_beats_noisy_ones(store_root):
    exact = Evaluator(store_root, split="trainval")
    for frame_id, gt in zip(exact.frame_ids, exact.ground_truth(), strict=True):
        keep = np.isin(gt["names"], exact.classes)
        exact.add(frame_id, gt["boxes_3d"][keep], np.full(keep.sum(), 100.0), gt["names"][keep], gt["boxes_2d"][keep])
    noisy = Evaluator(store_root, split="trainval")
    for frame_id, (boxes, scores, names) in _noisy_predictions(noisy).items():
        noisy.add(frame_id, boxes, scores, names)
    a, b = exact.compute(), noisy.compute()
    for metric in ("bbox", "bev", "3d"):
        assert a["Car"]["strict"][metric]["AP_R40"][1] >= b["Car"]["strict"][metric]["AP_R40"][1]
    assert a["Car"]["strict"]["3d"]["AP_R40"][1] > b["Car"]["strict"]["3d"]["AP_R40"][1]


def test_unknown_frames_are_reported_not_scored(store_root):
    ev = Evaluator(store_root, split="val")
    assert ev.frame_ids == ["000001", "000006"]
    ev.add("000003", np.zeros((0, 7)), [], [])  # a train frame: not in val
    ev.add("007480", np.zeros((0, 7)), [], [])
    ev.add("000006", np.zeros((1, 7)) + [10, 0, -1, 4, 1.7, 1.5, 0], [0.5], [0])
    report = ev.report()
    assert "1 of 2 val frames have predictions" in report
    assert "2 predicted frame ids are not in the split (e.g. 000003, 007480): not scored" in report
    assert "1 frames without predictions (e.g. 000001)" in report
    with pytest.raises(OccDataError, match="labels must index the classes"):
        ev.add("000006", np.zeros((1, 7)), [0.5], [7])
    with pytest.raises(OccDataError, match="1 boxes, 2 scores"):
        ev.add("000006", np.zeros((1, 7)), [0.5, 0.2], [0])


def test_merged_halves_equal_one_evaluator(store_root):
    whole = Evaluator(store_root, split="trainval")
    halves = [Evaluator(store_root, split="trainval") for _ in range(2)]
    for k, (frame_id, (boxes, scores, names)) in enumerate(_noisy_predictions(whole, seed=3).items()):
        whole.add(frame_id, boxes, scores, names)
        halves[k % 2].add(frame_id, boxes, scores, names)
        if k == 0:
            halves[1].add(frame_id, boxes, scores, names)  # DDP padding: a frame on two ranks
    assert halves[0].merge(halves[1]).compute() == whole.compute()


def _gather_rank(rank: int, world: int, store: str, out: str) -> None:
    ev = Evaluator(store, split="trainval")
    for k, (frame_id, (boxes, scores, names)) in enumerate(_noisy_predictions(ev, seed=3).items()):
        if k % world == rank:
            ev.add(frame_id, boxes, scores, names)
    ev.gather()
    if rank == 0:  # scored in the parent: the ranks need not compile the metric's kernels
        Path(out).write_bytes(pickle.dumps((ev.predictions, ev.unmatched)))


def test_gathered_ranks_equal_one_process(store_root, tmp_path):
    out = tmp_path / "gathered.pickle"
    run_ranks(_gather_rank, 2, str(store_root), str(out))
    gathered = Evaluator(store_root, split="trainval")
    gathered.predictions, gathered.unmatched = pickle.loads(out.read_bytes())
    one = Evaluator(store_root, split="trainval")
    for frame_id, (boxes, scores, names) in _noisy_predictions(one, seed=3).items():
        one.add(frame_id, boxes, scores, names)
    assert sorted(gathered.predictions) == sorted(one.predictions) == sorted(one.frame_ids)
    assert gathered.compute() == one.compute()


def test_cli_prints_the_devkit_table_and_writes_json_and_plots(store_root, tmp_path, capsys):
    ev = Evaluator(store_root, split="trainval")
    for frame_id, (boxes, scores, names) in _noisy_predictions(ev).items():
        ev.add(frame_id, boxes, scores, names)
    ev.write_kitti_folder(tmp_path / "pred")
    (tmp_path / "pred" / "123456.txt").write_text("")
    code = main(["eval", str(store_root), str(tmp_path / "pred"), "--split", "trainval",
                 "--json", str(tmp_path / "r.json"), "--plots", str(tmp_path / "plots")])  # fmt: skip
    printed = capsys.readouterr().out
    assert code == 0
    assert "4 of 4 trainval frames have predictions; 1 predicted frame ids are not in the split" in printed
    assert "Car AP_R40@0.70, 0.70, 0.70:" in printed and "Pedestrian AP_R11@0.50, 0.25, 0.25:" in printed
    result = json.loads((tmp_path / "r.json").read_text())
    assert result == json.loads(json.dumps(ev.compute()))
    assert set(result) == {"Car", "Pedestrian", "Cyclist"}
    assert set(result["Car"]) == {"num_gt", "strict", "loose"}
    assert set(result["Car"]["strict"]) == {"bbox", "bev", "3d", "aos"}
    assert set(result["Car"]["strict"]["3d"]) == {"AP_R40", "AP_R11"}
    assert len(result["Car"]["strict"]["3d"]["AP_R40"]) == 3
    plots = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert len(plots) == 3 * 2 * 4 and "Car_strict_3d.png" in plots
    assert main(["eval", str(store_root), str(tmp_path / "nothing")]) == 1
    assert "nothing: is not a folder of KITTI prediction files" in capsys.readouterr().err


# --- ground truth given back on the 8 real frames of ../shared/data: the AP each class can reach ---------------

# the devkit's clean_data rules, written out here for an independent count of the valid boxes from label_2
_MIN_HEIGHT, _MAX_OCCLUSION, _MAX_TRUNCATION = (40, 25, 25), (0, 1, 2), (0.15, 0.3, 0.5)


@pytest.fixture(scope="module")
def shared_store(shared_data, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("eval_shared") / "store"
    convert_kitti(shared_data / "kitti", root, workers=1, progress=False)
    return root


def _valid_boxes_in_label_2(label_dir: Path, frame_ids: list[str], cls: str) -> list[int]:
    counts = [0, 0, 0]
    for frame_id in frame_ids:
        for line in (label_dir / f"{frame_id}.txt").read_text().splitlines():
            f = line.split()
            if not f or f[0] != cls:
                continue
            truncated, occluded, height = float(f[1]), int(f[2]), float(f[7]) - float(f[5])
            for d in range(3):
                counts[d] += (
                    truncated <= _MAX_TRUNCATION[d] and occluded <= _MAX_OCCLUSION[d] and height > _MIN_HEIGHT[d]
                )
    return counts


def test_ground_truth_as_predictions_reaches_exactly_the_noted_highest_ap(shared_store, shared_data, tmp_path, capsys):
    ev = Evaluator(shared_store, split="trainval")
    assert len(ev.frame_ids) == 8
    for frame_id, gt in zip(ev.frame_ids, ev.ground_truth(), strict=True):
        keep = gt["names"] != "DontCare"
        ev.add(frame_id, gt["boxes_3d"][keep], np.ones(keep.sum()), gt["names"][keep], gt["boxes_2d"][keep])
    ev.write_kitti_folder(tmp_path / "pred")
    args = [
        "eval",
        str(shared_store),
        str(tmp_path / "pred"),
        "--split",
        "trainval",
        "--json",
        str(tmp_path / "r.json"),
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out.splitlines()
    result = json.loads((tmp_path / "r.json").read_text())
    label_dir = shared_data / "kitti" / "training" / "label_2"
    reached = 0
    for cls in ("Car", "Pedestrian", "Cyclist"):
        num_gt = result[cls]["num_gt"]
        assert num_gt == _valid_boxes_in_label_2(label_dir, ev.frame_ids, cls), cls
        for d, n in enumerate(num_gt):
            r40, r11 = highest_ap(n)
            for s in ("strict", "loose"):
                for metric in ("bbox", "bev", "3d"):
                    got = result[cls][s][metric]
                    assert got["AP_R40"][d] == pytest.approx(r40, rel=1e-9, abs=1e-9), (cls, d, s, metric)
                    assert got["AP_R11"][d] == pytest.approx(r11, rel=1e-9, abs=1e-9), (cls, d, s, metric)
                # AOS: Evaluator.add derives alpha from the box, label_2's has 2 decimals (cos of ~1e-3 rad apart)
                for ap, top in (("AP_R40", r40), ("AP_R11", r11)):
                    assert top * (1 - 1e-4) <= result[cls][s]["aos"][ap][d] <= top * (1 + 1e-12), (cls, d, s, ap)
            reached += r40 > 0
            # every difficulty here has fewer than 41 boxes: each is noted with what it can reach
            difficulty = ("easy", "moderate", "hard")[d]
            line = f"  {difficulty}: no box, AP 0 whatever the predictions" if n == 0 else (
                f"  {difficulty}: {n} box{'es' if n > 1 else ''}, AP_R40 at most {r40:.2f}, AP_R11 at most {r11:.2f}"
            )  # fmt: skip
            note = printed.index(next(t for t in printed if t.startswith(f"note: {cls} has fewer than 41")))
            assert line in printed[note + 1 : note + 4], (cls, line)
    assert reached >= 3  # Car 4 / 7 / 7 and Pedestrian 2: a real check, not zeros everywhere


# --- Waymo: a simulated store (no real range image exists here), the official submission format -------------


@pytest.fixture(scope="module")
def waymo_store(tmp_path_factory) -> Path:
    return simulated_waymo_store(tmp_path_factory.mktemp("waymo_eval"), frames=3)


def test_waymo_predictions_from_samples_score_one_and_round_trip(waymo_store, tmp_path):
    from occdata import OccDataset

    ds = OccDataset(waymo_store, "val")
    ev = Evaluator(ds)
    assert ev.metric == "waymo" and len(ev.frame_ids) == 3
    for i in range(len(ds)):
        s = ds[(0, i)]
        ev.add(s["frame_id"], s["boxes_3d"], torch.ones(len(s["labels"])), s["labels"])
    result = ev.compute()
    gt_types = {int(t) for g in ev.ground_truth() for t in g["types"]}
    assert gt_types  # the simulated scene has vehicles in the camera's view
    for level in ("LEVEL_1", "LEVEL_2"):
        assert result[level]["VEHICLE"]["AP"] == pytest.approx(1.0)
        assert result[level]["VEHICLE"]["APH"] == pytest.approx(1.0, abs=1e-4)  # yaw back to the vehicle frame
    assert set(result) == {"LEVEL_1", "LEVEL_2", "iou"} and result["iou"]["VEHICLE"] == 0.7
    ev.write_waymo_objects(tmp_path / "pred.bin")
    read = Evaluator(waymo_store, split="val")
    read.add_waymo_objects(tmp_path / "pred.bin")
    for f in ev.frame_ids:
        np.testing.assert_array_equal(read.predictions[f]["boxes"], ev.predictions[f]["boxes"])
        np.testing.assert_array_equal(read.predictions[f]["types"], ev.predictions[f]["types"])
    assert read.compute() == result
    # boxes moved a quarter of their length along their heading (IoU 0.75 / 1.25 = 0.6) are missed at Vehicle
    # IoU 0.7 and found at 0.5 (the papers' second column)
    shifted = Evaluator(waymo_store, split="val", iou={"VEHICLE": 0.5})
    strict = Evaluator(waymo_store, split="val")
    for f, p in ev.predictions.items():
        b = p["boxes"].copy()
        b[:, 0] += 0.25 * b[:, 3] * np.cos(b[:, 6])
        b[:, 1] += 0.25 * b[:, 3] * np.sin(b[:, 6])
        shifted.predictions[f] = strict.predictions[f] = {**p, "boxes": b}
    assert shifted.compute()["LEVEL_2"]["VEHICLE"]["AP"] == pytest.approx(1.0)
    assert strict.compute()["LEVEL_2"]["VEHICLE"]["AP"] == 0.0


def test_waymo_objects_of_other_frames_and_cameras_are_reported(waymo_store, tmp_path):
    from occdata.formats.waymo_protos import Objects

    ev = Evaluator(waymo_store, split="val")
    context, stamp = ev.frame_ids[0].split("/")
    message = Objects()
    for ctx, ts, camera in ((context, int(stamp), 1), (context, int(stamp), 2), ("other_segment", 5, 1)):
        o = message.objects.add()
        o.context_name, o.frame_timestamp_micros, o.camera_name, o.score = ctx, ts, camera, 0.9
        o.object.type = 1
        b = o.object.box
        b.center_x, b.length, b.width, b.height = 20.0, 4.5, 2.0, 1.6
    (tmp_path / "p.bin").write_bytes(message.SerializeToString())
    ev.add_waymo_objects(tmp_path / "p.bin")
    report = ev.report()
    assert "1 of 3 val frames have predictions" in report
    assert "1 predictions of cameras the store does not hold left out" in report
    assert "1 predicted frame ids are not in the split (e.g. other_segment/5)" in report
    (tmp_path / "bad.bin").write_bytes(b"\x0a\xff\xff")
    with pytest.raises(InputError, match=r"bad.bin: is not a serialized metrics_pb2.Objects"):
        ev.add_waymo_objects(tmp_path / "bad.bin")
    del message.objects[1:]
    message.objects[0].ClearField("context_name")
    (tmp_path / "nocontext.bin").write_bytes(message.SerializeToString())
    with pytest.raises(InputError, match="object 0 has no context_name"):
        ev.add_waymo_objects(tmp_path / "nocontext.bin")


def _varint_field(number: int, value: int) -> bytes:
    """The protobuf wire bytes of varint field ``number`` holding ``value`` (negative: as int32 writes it)."""
    v, out = value % (1 << 64), bytearray([number << 3])
    while True:
        out.append((v & 0x7F) | (0x80 if v >> 7 else 0))
        v >>= 7
        if not v:
            return bytes(out)


def test_waymo_objects_of_unknown_types_are_refused_or_dropped(waymo_store, tmp_path, capsys):
    from occdata.formats.waymo_protos import Objects

    ev = Evaluator(waymo_store, split="val")
    context, stamp = ev.frame_ids[0].split("/")
    message = Objects()
    for kind in (1, 0, 9, 1, -3):
        o = message.objects.add()
        o.context_name, o.frame_timestamp_micros, o.camera_name, o.score = context, int(stamp), 1, 0.9
        if kind in (0, 1):
            o.object.type = kind
        else:  # proto2 cannot set a number outside the enum: merged in as the bytes of Label.type
            o.object.MergeFromString(_varint_field(3, kind))
        b = o.object.box
        b.center_x, b.length, b.width, b.height = 20.0, 4.5, 2.0, 1.6
    path = tmp_path / "types.bin"
    path.write_bytes(message.SerializeToString())
    assert main(["eval", str(waymo_store), str(path)]) == 1
    err = capsys.readouterr().err
    assert err.strip() == (
        f"occdata eval: error: {path}: object 1 is of TYPE_UNKNOWN (0): not a type the metric knows (known: "
        "TYPE_VEHICLE (1), TYPE_PEDESTRIAN (2), TYPE_SIGN (3), TYPE_CYCLIST (4)); --drop-unknown-classes leaves "
        "such objects out"
    )
    del message.objects[1]
    path.write_bytes(message.SerializeToString())
    with pytest.raises(InputError, match=r"object 1 is of type number 9, outside Label.Type"):
        ev.add_waymo_objects(path)
    del message.objects[1]
    path.write_bytes(message.SerializeToString())
    with pytest.raises(InputError, match=r"object 2 is of type number -3, outside Label.Type"):
        ev.add_waymo_objects(path)
    assert ev.predictions == {} and not ev.dropped
    assert main(["eval", str(waymo_store), str(path), "--drop-unknown-classes"]) == 0
    assert "1 prediction objects of unknown types dropped (type -3: 1)" in capsys.readouterr().out
    # a box value the float32 metric would turn into an infinity (a flipped exponent bit), a NaN score
    del message.objects[2]
    message.objects[1].object.box.center_y = 1e300
    path.write_bytes(message.SerializeToString())
    with pytest.raises(InputError, match=r"types.bin: object 1 has object.box.center_y = 1e\+300: not a finite"):
        ev.add_waymo_objects(path)
    message.objects[1].object.box.center_y = 0.0
    message.objects[0].score = float("nan")
    path.write_bytes(message.SerializeToString())
    with pytest.raises(InputError, match=r"object 0 has score = nan"):
        ev.add_waymo_objects(path)


def test_cli_scores_a_waymo_submission(waymo_store, tmp_path, capsys):
    from occdata import OccDataset

    ds = OccDataset(waymo_store, "val")
    ev = Evaluator(ds)
    for i in range(len(ds)):
        s = ds[(0, i)]
        ev.add(s["frame_id"], s["boxes_3d"], torch.full((len(s["labels"]),), 0.8), s["labels"])
    ev.write_waymo_objects(tmp_path / "pred.bin")
    args = ["eval", str(waymo_store), str(tmp_path / "pred.bin"), "--json", str(tmp_path / "w.json"), "--iou", "0.5"]
    assert main([*args, "--plots", str(tmp_path / "plots")]) == 0
    printed = capsys.readouterr().out
    assert "3 of 3 val frames have predictions" in printed and "LEVEL_2" in printed
    result = json.loads((tmp_path / "w.json").read_text())
    assert set(result["LEVEL_1"]["VEHICLE"]) == {"AP", "APH", "range"}
    assert set(result["LEVEL_1"]["VEHICLE"]["range"]) == {"0-30", "30-50", "50+"}
    assert result["iou"] == {"VEHICLE": 0.5, "PEDESTRIAN": 0.5, "CYCLIST": 0.5}
    assert len(list((tmp_path / "plots").iterdir())) == 6
    assert main(["eval", str(waymo_store), str(tmp_path / "pred.bin"), "--iou", "CAR=0.5"]) == 1
    assert "unknown type 'CAR'" in capsys.readouterr().err


def test_let_metric_tolerates_depth_errors_that_3d_iou_does_not(waymo_store, tmp_path, capsys):
    from occdata import OccDataset

    ds = OccDataset(waymo_store, "val")
    exact = Evaluator(ds, metric="waymo-let")
    for i in range(len(ds)):
        s = ds[(0, i)]
        exact.add(s["frame_id"], s["boxes_3d"], torch.ones(len(s["labels"])), s["labels"])
    assert exact.iou["VEHICLE"] == 0.5 and exact.iou["PEDESTRIAN"] == 0.3
    assert exact.compute()["LEVEL_2"]["VEHICLE"] == pytest.approx({"LET-AP": 1.0, "LET-APL": 1.0, "LET-APH": 1.0})
    # each box pushed 5 % of its range further along the camera's line of sight (within the 10 % tolerance)
    camera = np.array([1.43, 0.0, 2.18])
    let, plain = Evaluator(waymo_store, "val", metric="waymo-let"), Evaluator(waymo_store, "val")
    for f, p in exact.predictions.items():
        b = p["boxes"].copy()
        ray = b[:, :3] - camera
        b[:, :3] += 0.05 * ray
        let.predictions[f] = plain.predictions[f] = {**p, "boxes": b}
    r = let.compute()["LEVEL_2"]["VEHICLE"]
    assert r["LET-AP"] == pytest.approx(1.0) and 0.0 < r["LET-APL"] < 1.0
    assert plain.compute()["LEVEL_2"]["VEHICLE"]["AP"] < 1.0
    let.write_waymo_objects(tmp_path / "p.bin")
    assert main(["eval", str(waymo_store), str(tmp_path / "p.bin"), "--metric", "waymo-let",
                 "--json", str(tmp_path / "let.json")]) == 0  # fmt: skip
    assert "LET-APL" in capsys.readouterr().out
    assert json.loads((tmp_path / "let.json").read_text())["LEVEL_2"]["VEHICLE"] == pytest.approx(r)
