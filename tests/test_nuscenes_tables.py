"""The nuScenes tables reader (occdata.formats.nuscenes_tables) and the official split lists.

The tables are those of a small synthetic set (occdata.synth.nuscenes); the bad inputs are that set's tables
with one thing broken each.
"""

from __future__ import annotations

import json
import pickle
import shutil

import pytest

from occdata.converters.nuscenes.scene_splits import (
    SPLITS,
    mini_scenes_interleaved,
    scene_split,
    split_scenes,
)
from occdata.errors import InputError, OccDataError
from occdata.formats.nuscenes_tables import TABLES, NuScenesTables
from occdata.synth.nuscenes import (
    ATTRIBUTES,
    CAMERA_PER_KEY,
    CAMERAS,
    CATEGORIES,
    LIDAR_PER_KEY,
    write_synthetic_nuscenes,
)

SAMPLES = 2


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("nusc") / "root"
    write_synthetic_nuscenes(root, mini_scenes_interleaved()[:2], samples=SAMPLES, seed=3)
    return root


def test_split_lists_have_the_official_counts():
    counts = {s: len(split_scenes(s)) for s in SPLITS}
    assert counts == {"train": 700, "val": 150, "test": 150, "mini_train": 8, "mini_val": 2}
    for s in SPLITS:
        assert len(set(split_scenes(s))) == len(split_scenes(s))
        assert all(n.startswith("scene-") and len(n) == 10 for n in split_scenes(s))
    assert not set(split_scenes("train")) & set(split_scenes("val"))
    assert not (set(split_scenes("train")) | set(split_scenes("val"))) & set(split_scenes("test"))


def test_scene_split_by_version():
    assert scene_split("v1.0-trainval", "scene-0001") == "train"
    assert scene_split("v1.0-trainval", "scene-0003") == "val"
    assert scene_split("v1.0-test", "scene-0077") == "test"
    assert scene_split("v1.0-trainval", "scene-0077") is None  # a test scene is in no trainval list
    # scene-0553 is in mini_train and in val: the version decides
    assert scene_split("v1.0-mini", "scene-0553") == "mini_train"
    assert scene_split("v1.0-trainval", "scene-0553") == "val"
    assert scene_split("v1.0-mini", "scene-0103") == "mini_val"
    assert scene_split("v1.0-mini", "scene-9999") is None
    with pytest.raises(OccDataError, match="unknown nuScenes version"):
        scene_split("v2.0", "scene-0001")
    names = mini_scenes_interleaved()
    assert sorted(names) == sorted(split_scenes("mini_train") + split_scenes("mini_val"))
    assert [scene_split("v1.0-mini", n) for n in names[:4]] == ["mini_train", "mini_val"] * 2


def test_every_link_resolves(synth_root):
    tables = NuScenesTables(synth_root, "v1.0-mini")
    assert tables.scene_names() == mini_scenes_interleaved()[:2]
    channels = sorted(["LIDAR_TOP", *CAMERAS])
    for name in tables.scene_names():
        scene = pickle.loads(pickle.dumps(tables.scene(name)))  # what a worker receives
        assert scene.name == name and len(scene.samples) == SAMPLES
        stamps = [s["timestamp"] for s in scene.samples]
        assert stamps == sorted(stamps) and stamps[1] - stamps[0] == 500_000
        assert scene.channels() == channels
        for sample in scene.samples:
            frames = scene.key_frames[sample["token"]]
            assert sorted(frames) == channels
            assert scene.sample_data[frames["LIDAR_TOP"]]["timestamp"] == sample["timestamp"]
            for ch, token in frames.items():
                sd = scene.sample_data[token]
                assert sd["is_key_frame"] and sd["sample_token"] == sample["token"] and scene.channel(token) == ch
                assert scene.ego_pose[sd["ego_pose_token"]]["timestamp"] == sd["timestamp"]
                cs = scene.calibrated_sensor[sd["calibrated_sensor_token"]]
                assert (cs["camera_intrinsic"] == []) == (ch == "LIDAR_TOP")
            for ann in scene.annotations_of[sample["token"]]:
                assert scene.sample_annotation[ann]["sample_token"] == sample["token"]
                assert scene.category_name(ann) in CATEGORIES
                assert scene.visibility_level(ann) in ("v0-40", "v40-60", "v60-80", "v80-100")
                assert set(scene.attribute_names(ann)) <= set(ATTRIBUTES)
        # each channel: one prev/next chain through its key frames and sweeps
        for ch in channels:
            seq = scene.channel_sequence(ch)
            per_key = LIDAR_PER_KEY if ch == "LIDAR_TOP" else CAMERA_PER_KEY
            assert len(seq) == (SAMPLES - 1) * per_key + 1
            assert scene.sample_data[seq[0]]["prev"] == "" and scene.sample_data[seq[-1]]["next"] == ""
            assert all(scene.sample_data[a]["next"] == b for a, b in zip(seq, seq[1:], strict=False))
            assert sum(scene.sample_data[t]["is_key_frame"] for t in seq) == SAMPLES
        for inst in scene.instance.values():
            chain = [inst["first_annotation_token"]]
            while scene.sample_annotation[chain[-1]]["next"]:
                chain.append(scene.sample_annotation[chain[-1]]["next"])
            assert chain[-1] == inst["last_annotation_token"] and len(chain) == inst["nbr_annotations"]
    with pytest.raises(KeyError, match="no scene"):
        tables.scene("scene-0000")


def _broken(synth_root, tmp_path, table: str, edit):
    """A copy of the version folder with ``edit(rows)`` applied to one table (edit may return new text)."""
    folder = tmp_path / "v1.0-mini"
    shutil.copytree(synth_root / "v1.0-mini", folder)
    path = folder / f"{table}.json"
    rows = json.loads(path.read_text())
    text = edit(rows)
    path.write_text(text if isinstance(text, str) else json.dumps(rows, indent=0))
    return path


@pytest.mark.parametrize(
    "table, edit, expected",
    [
        ("sample_data", lambda r: r[0].update(ego_pose_token="feed" * 8), "ego_pose_token 'feedfeed"),
        ("sample_annotation", lambda r: r[0].update(instance_token="0" * 32), "is not a token of instance.json"),
        ("sample_annotation", lambda r: r[0]["attribute_tokens"].append("x1"), "attribute_tokens 'x1'"),
        ("instance", lambda r: r[0].update(category_token="c" * 32), "is not a token of category.json"),
        ("calibrated_sensor", lambda r: r[0].pop("rotation"), "has no field 'rotation'"),
        ("ego_pose", lambda r: r[0].update(translation=[1.0, 2.0]), "not a list of 3 numbers"),
        ("sample_data", lambda r: r[0].update(is_key_frame=1), "not true or false"),
        ("sample_data", lambda r: r[1].update(token=r[0]["token"]), "also the token of record 1"),
        ("sample_data", lambda r: r[0].update(next=r[2]["token"]), "whose prev is not this record"),
        ("scene", lambda r: r[0].update(nbr_samples=5), "nbr_samples is 5"),
        ("map", lambda r: r[0].update(log_tokens=r[0]["log_tokens"][:1]), "is in no map's log_tokens"),
    ],
)
def test_bad_tables_are_refused_by_file_and_token(synth_root, tmp_path, table, edit, expected):
    path = _broken(synth_root, tmp_path, table, edit)
    rows = json.loads(path.read_text())
    with pytest.raises(InputError) as info:
        NuScenesTables(tmp_path, "v1.0-mini")
    message = str(info.value)
    assert message.startswith(str(tmp_path / "v1.0-mini")), message
    assert expected in message, message
    if table != "map":  # the log named is the one at fault there
        assert f"{path}, record " in message and " token " in message, message
        assert any(f"token {r['token']}" in message for r in rows[:3]), message


def test_missing_table_and_bad_json_are_refused(synth_root, tmp_path):
    shutil.copytree(synth_root / "v1.0-mini", tmp_path / "v1.0-mini")
    (tmp_path / "v1.0-mini" / "visibility.json").unlink()
    with pytest.raises(InputError, match=r"visibility\.json: is missing"):
        NuScenesTables(tmp_path, "v1.0-mini")
    with pytest.raises(InputError, match="is not a folder"):
        NuScenesTables(tmp_path, "v1.0-trainval")
    bad = tmp_path / "bad"
    path = _broken(synth_root, bad, "sample", lambda r: json.dumps(r, indent=0)[:-30])
    with pytest.raises(InputError) as info:
        NuScenesTables(bad, "v1.0-mini")
    assert str(info.value).startswith(f"{path}, line ") and "is not valid JSON" in str(info.value)
    assert set(TABLES) == {p.stem for p in (synth_root / "v1.0-mini").glob("*.json")}


def test_records_are_the_json_objects_compactly(synth_root):
    """Each record equals the JSON object it was read from, pickles back equal, and shares its token strings
    with the records it names (one string a token, not one per mention)."""
    tables = NuScenesTables(synth_root, "v1.0-mini")
    for table in TABLES:
        raw = json.loads((synth_root / "v1.0-mini" / f"{table}.json").read_text())
        assert tables.records[table] == raw  # Mapping equality with the dicts, field by field, in order
        assert [list(r) for r in tables.records[table]] == [list(r) for r in raw]
    sd = tables.records["sample_data"]
    assert pickle.loads(pickle.dumps(sd)) == sd
    for rec in sd[:50]:
        assert rec["sample_token"] is tables.get("sample", rec["sample_token"])["token"]
        if rec["next"]:
            assert rec["next"] is tables.get("sample_data", rec["next"])["token"]
    with pytest.raises(TypeError):
        sd[0]["token"] = "x"  # read-only
    scene = tables.scene(tables.scene_names()[0])
    assert pickle.loads(pickle.dumps(scene)) == scene
