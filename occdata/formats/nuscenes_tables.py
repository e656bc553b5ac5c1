"""The official nuScenes JSON tables of a version folder (``ROOT/v1.0-mini/*.json``), read without the devkit.

Two objects, for the two sides of a conversion:

- :class:`NuScenesTables` (the planner's): every table of the version loaded once, each record checked (its
  fields, the tokens it names, the prev/next chains), indexed by token, and grouped (the samples of a scene,
  the sample_data and the annotations of a sample). v1.0-trainval's tables hold ~6.5 M records: each is a
  :class:`Record`, a read-only mapping whose field names are shared by its table and whose token strings are
  shared with the records they name: about half the memory of :func:`json.load`'s dicts (benchmarks/README.md,
  ``nuscenes_tables_memory.py``); held once, by the planner only. The groupings are lists of row numbers.
- :class:`SceneRecords` (a worker's): one scene's worth of records, made by :meth:`NuScenesTables.scene`: its
  samples in time order, the sample_data of every channel (key frames and sweeps), the ego poses and
  calibrated sensors these name, the annotations, their instances, and the small tables whole (category,
  attribute, visibility, sensor). Picklable, a few MB for a real 20 s scene: a worker never holds the
  database.

The links resolved are the devkit's (``nuscenes/nuscenes.py``, ``__make_reverse_index__``): sample -> its key
frame sample_data per channel; sample_data -> calibrated_sensor -> sensor (channel, modality), ego_pose,
prev/next, is_key_frame; annotation -> instance -> category, attribute_tokens, visibility_token; scene -> log
-> map. Bad input is refused with :class:`occdata.errors.InputError` naming the file, the record (its row and
token) and what is wrong: a missing table, malformed JSON, a missing or mistyped field, a duplicate token, a
token that names no record, a broken prev/next chain.
"""

from __future__ import annotations

import json
import sys
from array import array
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from occdata.errors import InputError

__all__ = ["CAMERAS", "TABLES", "NuScenesTables", "Record", "SceneRecords"]

CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")
"""nuScenes' six camera channels, clockwise from the front, as the devkit lists them."""

TABLES = (
    "category",
    "attribute",
    "visibility",
    "instance",
    "sensor",
    "calibrated_sensor",
    "ego_pose",
    "log",
    "scene",
    "sample",
    "sample_data",
    "sample_annotation",
    "map",
)
"""The 13 tables of a version folder, in the devkit's loading order."""

# table -> the fields every record has (besides "token"), with their JSON kind
_FIELDS: dict[str, dict[str, str]] = {
    "category": {"name": "str", "description": "str"},
    "attribute": {"name": "str", "description": "str"},
    "visibility": {"level": "str", "description": "str"},
    "instance": {
        "category_token": "str",
        "nbr_annotations": "int",
        "first_annotation_token": "str",
        "last_annotation_token": "str",
    },
    "sensor": {"channel": "str", "modality": "str"},
    "calibrated_sensor": {"sensor_token": "str", "translation": "vec3", "rotation": "vec4", "camera_intrinsic": "K"},
    "ego_pose": {"timestamp": "int", "translation": "vec3", "rotation": "vec4"},
    "log": {"logfile": "str", "vehicle": "str", "date_captured": "str", "location": "str"},
    "scene": {
        "log_token": "str",
        "nbr_samples": "int",
        "first_sample_token": "str",
        "last_sample_token": "str",
        "name": "str",
        "description": "str",
    },
    "sample": {"timestamp": "int", "prev": "str", "next": "str", "scene_token": "str"},
    "sample_data": {
        "sample_token": "str",
        "ego_pose_token": "str",
        "calibrated_sensor_token": "str",
        "timestamp": "int",
        "fileformat": "str",
        "is_key_frame": "bool",
        "height": "int",
        "width": "int",
        "filename": "str",
        "prev": "str",
        "next": "str",
    },
    "sample_annotation": {
        "sample_token": "str",
        "instance_token": "str",
        "visibility_token": "str",
        "attribute_tokens": "tokens",
        "translation": "vec3",
        "size": "vec3",
        "rotation": "vec4",
        "prev": "str",
        "next": "str",
        "num_lidar_pts": "int",
        "num_radar_pts": "int",
    },
    "map": {"log_tokens": "tokens", "category": "str", "filename": "str"},
}

# table -> (field, table it names, may be ""): the links every token must resolve
_LINKS: dict[str, tuple[tuple[str, str, bool], ...]] = {
    "instance": (
        ("category_token", "category", False),
        ("first_annotation_token", "sample_annotation", False),
        ("last_annotation_token", "sample_annotation", False),
    ),
    "calibrated_sensor": (("sensor_token", "sensor", False),),
    "scene": (
        ("log_token", "log", False),
        ("first_sample_token", "sample", False),
        ("last_sample_token", "sample", False),
    ),
    "sample": (("scene_token", "scene", False), ("prev", "sample", True), ("next", "sample", True)),
    "sample_data": (
        ("sample_token", "sample", False),
        ("ego_pose_token", "ego_pose", False),
        ("calibrated_sensor_token", "calibrated_sensor", False),
        ("prev", "sample_data", True),
        ("next", "sample_data", True),
    ),
    "sample_annotation": (
        ("sample_token", "sample", False),
        ("instance_token", "instance", False),
        ("visibility_token", "visibility", True),  # v1.0-test has no annotations; older tables leave it ""
        ("attribute_tokens", "attribute", False),
        ("prev", "sample_annotation", True),
        ("next", "sample_annotation", True),
    ),
    "map": (("log_tokens", "log", False),),
}


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _kind_ok(kind: str, value) -> bool:
    if kind == "str":
        return isinstance(value, str)
    if kind == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "bool":
        return isinstance(value, bool)
    if kind in ("vec3", "vec4"):
        n = 3 if kind == "vec3" else 4
        return isinstance(value, list) and len(value) == n and all(_is_number(x) for x in value)
    if kind == "K":  # [] for a sensor that is no camera, else 3 x 3
        return value == [] or (
            isinstance(value, list)
            and len(value) == 3
            and all(isinstance(r, list) and len(r) == 3 and all(_is_number(x) for x in r) for r in value)
        )
    if kind == "tokens":
        return isinstance(value, list) and all(isinstance(x, str) for x in value)
    raise AssertionError(kind)


_KIND_TEXT = {
    "str": "a string",
    "int": "an integer",
    "bool": "true or false",
    "vec3": "a list of 3 numbers",
    "vec4": "a list of 4 numbers",
    "K": "[] or a 3 x 3 list of numbers",
    "tokens": "a list of token strings",
}


class Record(Mapping):
    """One record of a table: the JSON object's fields as a read-only mapping, ``rec["token"]``.

    The values are held in a tuple beside a field-name index shared by every record of the same fields;
    strings of up to 64 characters (tokens, channels, formats) are interned, so that a token named by many
    records is one string; a list of floats (a translation, a rotation) is packed, and read back as a new list.
    Compares equal to the dict of the same fields; pickles small.
    """

    __slots__ = ("_layout", "_values")

    def __init__(self, layout: _Layout, values: tuple):
        self._layout = layout
        self._values = values

    def __getitem__(self, key: str) -> Any:
        value = self._values[self._layout.index[key]]
        return value.tolist() if type(value) is array else value  # a list of numbers, as JSON gave it

    def __iter__(self) -> Iterator[str]:
        return iter(self._layout.keys)

    def __len__(self) -> int:
        return len(self._values)

    def __repr__(self) -> str:
        return repr(dict(self))

    def __reduce__(self):
        return (_record, (self._layout.keys, self._values))


class _Layout:
    __slots__ = ("index", "keys")

    def __init__(self, keys: tuple[str, ...]):
        self.keys = keys
        self.index = {k: i for i, k in enumerate(keys)}


_LAYOUTS: dict[tuple[str, ...], _Layout] = {}


def _record(keys: tuple[str, ...], values: tuple) -> Record:
    layout = _LAYOUTS.get(keys)
    if layout is None:
        layout = _LAYOUTS.setdefault(keys, _Layout(keys))
    return Record(layout, values)


def _shared(value: Any) -> Any:
    # a record's value as held: short strings interned, a list of floats packed (8 bytes a number, not 32)
    kind = type(value)
    if kind is str:
        return sys.intern(value) if len(value) <= 64 else value
    if kind is list and value:
        first = type(value[0])
        if first is float and all(type(v) is float for v in value):
            return array("d", value)
        if first is str:
            return [_shared(v) for v in value]
    return value


def _compact(obj: dict) -> Record:
    # json.load's object_hook: each JSON object becomes a Record as it is parsed (no dict of it outlives this)
    return _record(tuple(obj), tuple([_shared(v) for v in obj.values()]))


@dataclass
class SceneRecords:
    """One scene's records, as a worker needs them (picklable; made by :meth:`NuScenesTables.scene`).

    Every mapping is token -> the record as in the JSON table (a :class:`Record`). ``samples`` are in time order (the
    scene's next chain from its first sample); ``key_frames[sample_token]`` is that sample's key frame
    sample_data token per channel (the devkit's ``sample['data']``); ``annotations_of[sample_token]`` its
    annotation tokens in table order (``sample['anns']``).
    """

    version: str
    scene: Record
    log: Record
    map: Record
    samples: list[Record]
    sample_data: dict[str, Record]
    ego_pose: dict[str, Record]
    calibrated_sensor: dict[str, Record]
    sensor: dict[str, Record]
    sample_annotation: dict[str, Record]
    instance: dict[str, Record]
    category: dict[str, Record]
    attribute: dict[str, Record]
    visibility: dict[str, Record]
    key_frames: dict[str, dict[str, str]] = field(default_factory=dict)
    annotations_of: dict[str, list[str]] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """The scene's name (``scene-0061``)."""
        return self.scene["name"]

    def sensor_of(self, sample_data_token: str) -> Record:
        """The sensor record (channel, modality) of a sample_data."""
        cs = self.calibrated_sensor[self.sample_data[sample_data_token]["calibrated_sensor_token"]]
        return self.sensor[cs["sensor_token"]]

    def channel(self, sample_data_token: str) -> str:
        """The channel of a sample_data (``CAM_FRONT``, ``LIDAR_TOP``)."""
        return self.sensor_of(sample_data_token)["channel"]

    def channels(self) -> list[str]:
        """The channels with data in this scene, sorted."""
        return sorted({self.channel(t) for t in self.sample_data})

    def channel_sequence(self, channel: str) -> list[str]:
        """Every sample_data token of ``channel`` in the scene (key frames and sweeps), in time order (its
        prev/next chain, which :meth:`NuScenesTables.load` checked)."""
        tokens = [t for t in self.sample_data if self.channel(t) == channel]
        return sorted(tokens, key=lambda t: (self.sample_data[t]["timestamp"], t))

    def category_name(self, annotation_token: str) -> str:
        """The category name of an annotation (through its instance), the devkit's ``category_name``."""
        instance = self.instance[self.sample_annotation[annotation_token]["instance_token"]]
        return self.category[instance["category_token"]]["name"]

    def attribute_names(self, annotation_token: str) -> list[str]:
        """The attribute names of an annotation, in its ``attribute_tokens`` order."""
        return [self.attribute[t]["name"] for t in self.sample_annotation[annotation_token]["attribute_tokens"]]

    def visibility_level(self, annotation_token: str) -> str | None:
        """The visibility level of an annotation (``v80-100``), None where its token is ""."""
        token = self.sample_annotation[annotation_token]["visibility_token"]
        return self.visibility[token]["level"] if token else None


def _version_folder(root: Path, version: str) -> Path:
    folder = root / version
    if not folder.is_dir():
        raise InputError(folder, f"is not a folder: no nuScenes version {version!r} under {root}")
    return folder


class NuScenesTables:
    """Every table of one nuScenes version folder, checked and indexed (see the module docstring).

    Parameters
    ----------
    root
        The dataroot (holding ``samples/``, ``sweeps/``, ``maps/`` and the version folder).
    version
        The version folder's name (``v1.0-mini``, ``v1.0-trainval``, ``v1.0-test``).
    progress
        Called with the bytes of each table once it is read (e.g. a tqdm bar's ``update``; the total is
        :meth:`table_bytes`); trainval's ~2 GB of tables take minutes.
    """

    def __init__(self, root: str | Path, version: str, progress: Callable[[int], object] | None = None):
        self.root = Path(root)
        self.version = version
        self.folder = _version_folder(self.root, version)
        self.records: dict[str, list[Record]] = {}
        for t in TABLES:
            self.records[t] = self._read(t)
            if progress is not None:
                progress(self.path(t).stat().st_size)
        self.index: dict[str, dict[str, int]] = {t: self._index(t) for t in TABLES}
        for table in TABLES:
            self._check_links(table)
        self._samples_of_scene = self._check_scene_chains()
        self._check_chains("sample_data")
        self._check_chains("sample_annotation")
        self._data_of_sample = self._group("sample_data", "sample_token")
        self._anns_of_sample = self._group("sample_annotation", "sample_token")
        self._check_key_frames()
        self._map_of_log = self._check_maps()

    # ---------------------------------------------------------------------------------------------- reading

    @staticmethod
    def table_bytes(root: str | Path, version: str) -> int:
        """The bytes of a version folder's tables (those present); InputError if there is no such folder."""
        folder = _version_folder(Path(root), version)
        return sum((folder / f"{t}.json").stat().st_size for t in TABLES if (folder / f"{t}.json").is_file())

    def path(self, table: str) -> Path:
        """The file of a table (``ROOT/VERSION/<table>.json``)."""
        return self.folder / f"{table}.json"

    def _read(self, table: str) -> list[Record]:
        path = self.path(table)
        if not path.is_file():
            raise InputError(path, f"is missing: a nuScenes version folder has the tables {', '.join(TABLES)}")
        try:
            with open(path, encoding="utf-8") as f:
                rows = json.load(f, object_hook=_compact)
        except json.JSONDecodeError as e:
            raise InputError(path, f"is not valid JSON: {e.msg} (column {e.colno})", line=e.lineno) from None
        except UnicodeDecodeError as e:
            raise InputError(path, f"is not UTF-8 text (byte {e.start})") from None
        if not isinstance(rows, list):
            raise InputError(path, f"holds a JSON {type(rows).__name__}, not the list of records a table is")
        fields = _FIELDS[table]
        for i, rec in enumerate(rows):
            if not isinstance(rec, Record):
                raise InputError(path, f"is a JSON {type(rec).__name__}, not an object", line=i + 1, unit="record")
            token = rec.get("token")
            if not isinstance(token, str) or not token:
                raise InputError(path, "has no token (a non-empty string)", line=i + 1, unit="record")
            for name, kind in fields.items():
                if name not in rec:
                    raise InputError(path, f"token {token}: has no field {name!r}", line=i + 1, unit="record")
                if not _kind_ok(kind, rec[name]):
                    raise InputError(
                        path,
                        f"token {token}: field {name!r} is {rec[name]!r}, not {_KIND_TEXT[kind]}",
                        line=i + 1,
                        unit="record",
                    )
        return rows

    def _index(self, table: str) -> dict[str, int]:
        index: dict[str, int] = {}
        for i, rec in enumerate(self.records[table]):
            token = rec["token"]
            if token in index:
                raise InputError(
                    self.path(table),
                    f"token {token}: also the token of record {index[token] + 1}",
                    line=i + 1,
                    unit="record",
                )
            index[token] = i
        return index

    def _fail(self, table: str, row: int, message: str) -> InputError:
        token = self.records[table][row]["token"]
        return InputError(self.path(table), f"token {token}: {message}", line=row + 1, unit="record")

    def _check_links(self, table: str) -> None:
        for name, target, may_be_empty in _LINKS.get(table, ()):
            known = self.index[target]
            for i, rec in enumerate(self.records[table]):
                value = rec[name]
                for token in value if isinstance(value, list) else (value,):
                    if token == "" and may_be_empty:
                        continue
                    if token not in known:
                        raise self._fail(table, i, f"{name} {token!r} is not a token of {target}.json")

    def _check_chains(self, table: str) -> None:
        """prev/next agree both ways (a.next = b exactly when b.prev = a)."""
        rows, index = self.records[table], self.index[table]
        for i, rec in enumerate(rows):
            if rec["next"] and rows[index[rec["next"]]]["prev"] != rec["token"]:
                raise self._fail(table, i, f"next is {rec['next']}, whose prev is not this record")
            if rec["prev"] and rows[index[rec["prev"]]]["next"] != rec["token"]:
                raise self._fail(table, i, f"prev is {rec['prev']}, whose next is not this record")

    def _check_scene_chains(self) -> dict[str, list[int]]:
        """Each scene's samples: its next chain from first_sample_token to last_sample_token, nbr_samples
        long, each naming the scene."""
        self._check_chains("sample")
        samples, index = self.records["sample"], self.index["sample"]
        out: dict[str, list[int]] = {}
        for i, scene in enumerate(self.records["scene"]):
            rows: list[int] = []
            token = scene["first_sample_token"]
            if samples[index[token]]["prev"]:
                raise self._fail("scene", i, f"first_sample_token {token} has a prev sample")
            while token:
                row = index[token]
                if samples[row]["scene_token"] != scene["token"]:
                    raise self._fail("sample", row, f"scene_token is not {scene['token']}, whose chain it is in")
                rows.append(row)
                if len(rows) > len(samples):
                    raise self._fail("scene", i, "its samples' next chain loops")
                token = samples[row]["next"]
            if samples[rows[-1]]["token"] != scene["last_sample_token"]:
                raise self._fail("scene", i, f"its samples' next chain does not end at {scene['last_sample_token']}")
            if len(rows) != scene["nbr_samples"]:
                raise self._fail("scene", i, f"nbr_samples is {scene['nbr_samples']}, its chain has {len(rows)}")
            out[scene["token"]] = rows
        return out

    def _group(self, table: str, key: str) -> dict[str, list[int]]:
        groups: dict[str, list[int]] = {}
        for i, rec in enumerate(self.records[table]):
            groups.setdefault(rec[key], []).append(i)
        return groups

    def _check_key_frames(self) -> None:
        """At most one key frame sample_data per channel and sample (the devkit keeps the last otherwise)."""
        sd = self.records["sample_data"]
        for sample_token, rows in self._data_of_sample.items():
            seen: dict[str, int] = {}
            for row in rows:
                if not sd[row]["is_key_frame"]:
                    continue
                channel = self._channel(sd[row])
                if channel in seen:
                    raise self._fail(
                        "sample_data",
                        row,
                        f"a second {channel} key frame of sample {sample_token} (first: record {seen[channel] + 1})",
                    )
                seen[channel] = row

    def _check_maps(self) -> dict[str, str]:
        """Every log is in exactly one map's log_tokens (the devkit needs log -> map)."""
        out: dict[str, str] = {}
        for i, rec in enumerate(self.records["map"]):
            for log_token in rec["log_tokens"]:
                if log_token in out:
                    raise self._fail("map", i, f"log {log_token} is also in map {out[log_token]}")
                out[log_token] = rec["token"]
        for i, rec in enumerate(self.records["log"]):
            if rec["token"] not in out:
                raise self._fail("log", i, "is in no map's log_tokens")
        return out

    def _channel(self, sample_data: Record) -> str:
        cs = self.get("calibrated_sensor", sample_data["calibrated_sensor_token"])
        return self.get("sensor", cs["sensor_token"])["channel"]

    # ------------------------------------------------------------------------------------------------ access

    def get(self, table: str, token: str) -> Record:
        """The record of ``table`` with ``token`` (KeyError if none)."""
        return self.records[table][self.index[table][token]]

    def scene_names(self) -> list[str]:
        """The scenes' names, in table order."""
        return [s["name"] for s in self.records["scene"]]

    def scene(self, name: str) -> SceneRecords:
        """One scene's records (see :class:`SceneRecords`), by name (``scene-0061``) or token."""
        found = [s for s in self.records["scene"] if s["name"] == name or s["token"] == name]
        if not found:
            raise KeyError(f"no scene {name!r} in {self.path('scene')}")
        scene = found[0]
        samples = [self.records["sample"][r] for r in self._samples_of_scene[scene["token"]]]
        sample_tokens = [s["token"] for s in samples]
        sd = self.records["sample_data"]
        data = {sd[r]["token"]: sd[r] for t in sample_tokens for r in self._data_of_sample.get(t, ())}
        anns_table = self.records["sample_annotation"]
        annotations_of = {t: [anns_table[r]["token"] for r in self._anns_of_sample.get(t, ())] for t in sample_tokens}
        anns = {a: self.get("sample_annotation", a) for tokens in annotations_of.values() for a in tokens}
        calibrated = {
            r["calibrated_sensor_token"]: self.get("calibrated_sensor", r["calibrated_sensor_token"])
            for r in data.values()
        }
        key_frames: dict[str, dict[str, str]] = {t: {} for t in sample_tokens}
        for rec in data.values():
            if rec["is_key_frame"]:
                key_frames[rec["sample_token"]][self._channel(rec)] = rec["token"]
        log = self.get("log", scene["log_token"])

        def whole(table: str) -> dict[str, Record]:
            return {r["token"]: r for r in self.records[table]}

        return SceneRecords(
            version=self.version,
            scene=scene,
            log=log,
            map=self.get("map", self._map_of_log[log["token"]]),
            samples=samples,
            sample_data=data,
            ego_pose={r["ego_pose_token"]: self.get("ego_pose", r["ego_pose_token"]) for r in data.values()},
            calibrated_sensor=calibrated,
            sensor=whole("sensor"),
            sample_annotation=anns,
            instance={a["instance_token"]: self.get("instance", a["instance_token"]) for a in anns.values()},
            category=whole("category"),
            attribute=whole("attribute"),
            visibility=whole("visibility"),
            key_frames=key_frames,
            annotations_of=annotations_of,
        )
