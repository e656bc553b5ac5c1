"""``occdata convert nuscenes``: a nuScenes dataroot -> a store of camera samples.

The tables of the version folder are read once, here (:class:`occdata.formats.nuscenes_tables.NuScenesTables`,
checked: every link resolves); a part is one scene, ``<split>-<scene name>``, and its task receives only that
scene's records (:class:`~occdata.formats.nuscenes_tables.SceneRecords`): a worker never holds the database. A
scene's samples are its key frames in time order; each gives one store row per camera asked for
(:mod:`.records`). The splits are the devkit's scene lists (:mod:`.scene_splits`): train and val of
v1.0-trainval, test of v1.0-test, mini_train and mini_val of v1.0-mini; a scene no list of the version names is
refused by name. The conversion is the one conversion (:func:`occdata.pipeline.convert.convert`): published part
by part, resumable, parallel, bad input refused by file and record.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq

from occdata.converters.nuscenes.records import LIDAR, POINT_SELECTIONS, camera_sample_record
from occdata.converters.nuscenes.scene_splits import scene_split
from occdata.errors import InputError, OccDataError
from occdata.formats.nuscenes_tables import CAMERAS, NuScenesTables, SceneRecords
from occdata.labels.config import LabelConfig
from occdata.pipeline.convert import Part, convert
from occdata.pipeline.loop import BadFrame, ConvertReport
from occdata.progress import progress_bar
from occdata.store import StoreWriter

VERSIONS = ("v1.0-trainval", "v1.0-test", "v1.0-mini")


@dataclass(frozen=True)
class NuScenesSample:
    """One camera image of a key frame: what :func:`occdata.pipeline.loop.fill_part` turns into a record."""

    scene: SceneRecords
    root: str
    sample: dict
    channel: str
    split: str
    label_sets: Mapping[str, LabelConfig]
    sweeps: int
    points: str

    def record(self) -> dict:
        return camera_sample_record(
            self.scene, Path(self.root), self.sample, self.channel, self.split, self.label_sets, self.sweeps,
            self.points,
        )  # fmt: skip

    def bad(self, error: InputError) -> BadFrame:
        frame_id = f"{self.sample['token']}/{self.channel}"
        return BadFrame(error.args_tuple, {"split": self.split, "frame_id": frame_id, "reason": str(error)})


@dataclass(frozen=True)
class NuScenesSource:
    """A nuScenes dataroot as :func:`occdata.pipeline.convert.convert` converts it: a part is a scene.

    Attributes
    ----------
    root : the dataroot, resolved.
    version : the version folder (``v1.0-mini``).
    cameras : the channels converted, each key frame's image of each a sample.
    sweeps : previous LiDAR sweeps added to each key frame's.
    points : the points a sample stores, "camera" (its camera window's) or "all" (:mod:`.records`).
    """

    root: str
    version: str
    cameras: tuple[str, ...]
    sweeps: int
    points: str = "camera"
    dataset: str = "nuscenes"
    kind: str = "nuscenes"
    unit: str = "sample"
    ordered: bool = True

    def committed_options(self) -> dict:
        return {
            "version": (self.version, "the store holds {held}, not {asked} as asked now"),
            "cameras": (list(self.cameras), "the store holds the cameras {held}, not {asked} as asked now"),
            "sweeps": (self.sweeps, "the store holds {held} sweeps a sample, not {asked} as asked now"),
            "points": (self.points, "the store holds the points of --points {held}, not --points {asked} as asked now"),
        }

    def check_reused(self, writer: StoreWriter, part: Part) -> None:
        info = writer.part_info(part.name)
        if not info.get("n_frames"):
            return
        path = writer.part_path(part.name) / "frames.parquet"
        table = pq.read_table(path, columns=["camera", "sweeps_asked", "point_selection"])
        cameras = sorted(set(table.column("camera").to_pylist()))
        sweeps = sorted(set(table.column("sweeps_asked").to_pylist()))
        points = sorted(set(table.column("point_selection").to_pylist()))
        if cameras != sorted(self.cameras) or sweeps != [self.sweeps] or points != [self.points]:
            raise OccDataError(
                f"{path}: the published part {part.name!r} holds the cameras {', '.join(cameras)} with --sweeps "
                f"{', '.join(map(str, sweeps))} and --points {', '.join(points)}, not what this run asks; use "
                "--overwrite to start again"
            )

    def builder_options(self) -> dict:
        return {}

    def samples(self, part: Part, label_sets: Mapping[str, LabelConfig]) -> Iterator[NuScenesSample]:
        scene, split = part.items
        for sample in scene.samples:
            for channel in self.cameras:
                yield NuScenesSample(scene, self.root, sample, channel, split, label_sets, self.sweeps, self.points)

    def bad_part(self, part: Part, error: InputError) -> BadFrame:  # pragma: no cover - a scene's records are read
        scene, split = part.items
        return BadFrame(error.args_tuple, {"split": split, "frame_id": "", "scene": scene.name, "reason": str(error)})

    def check_written(self, writer: StoreWriter, report: ConvertReport) -> None:
        pass

    def commit_extra(self) -> dict:
        return {
            "source": self.root,
            "version": self.version,
            "cameras": list(self.cameras),
            "sweeps": self.sweeps,
            "points": self.points,
        }


def plan_scenes(tables: NuScenesTables, splits: Iterable[str] | None) -> list[Part]:
    """One part per scene of the asked splits (default: every split of the version), in table order."""
    wanted = None if splits is None else set(splits)
    parts = []
    for name in tables.scene_names():
        split = scene_split(tables.version, name)
        if split is None:
            raise InputError(
                tables.path("scene"), f"scene {name!r} is in no split list of {tables.version} (the devkit's lists)"
            )
        if wanted is not None and split not in wanted:
            continue
        scene = tables.scene(name)
        parts.append(Part(f"{split}-{name}", (scene, split), len(scene.samples)))
    return parts


def convert_nuscenes(
    root: str | os.PathLike,
    store_root: str | os.PathLike,
    *,
    version: str = "v1.0-trainval",
    cameras: Sequence[str] = CAMERAS,
    sweeps: int = 0,
    points: str = "camera",
    splits: Iterable[str] | None = None,
    label_config: LabelConfig | None = None,
    label_set: str = "default",
    workers: int = 1,
    overwrite: bool = False,
    skip_bad: bool = False,
    progress: bool = True,
) -> ConvertReport:
    """Convert a nuScenes dataroot into a store (module docstring).

    Parameters
    ----------
    root : the dataroot (``v1.0-*/``, ``samples/``, ``sweeps/``, ``maps/``).
    version : the version folder to read.
    cameras : the channels to convert (default: the six).
    sweeps : previous LiDAR sweeps added to each key frame's (each moved through its own ego pose).
    points : "camera" (each sample stores its camera window's points; the labels are made from all) or "all".
    splits : the splits to convert (default: every split of the version).
    label_config : the label set to make (default: ``LabelConfig.paper_default("nuscenes")``).
    """
    if version not in VERSIONS:
        raise OccDataError(f"--version must be one of {', '.join(VERSIONS)}, got {version!r}")
    unknown = [c for c in cameras if c not in CAMERAS]
    if unknown or not cameras:
        raise OccDataError(f"unknown cameras {unknown or '(none given)'}; nuScenes has {', '.join(CAMERAS)}")
    if sweeps < 0:
        raise OccDataError(f"--sweeps must be 0 or more, got {sweeps}")
    if points not in POINT_SELECTIONS:
        raise OccDataError(f"--points must be one of {', '.join(POINT_SELECTIONS)}, got {points!r}")
    config = label_config or LabelConfig.paper_default("nuscenes")
    total = NuScenesTables.table_bytes(root, version)
    with progress_bar(total, "B", f"reading {version} tables", enabled=progress, unit_scale=True) as bar:
        tables = NuScenesTables(root, version, progress=bar.update)
    parts = plan_scenes(tables, splits)
    if not parts:
        raise InputError(tables.path("scene"), f"no scene of the splits {sorted(splits or [])} in {version}")
    resolved = os.fspath(Path(root).resolve())
    source = NuScenesSource(resolved, version, tuple(cameras), int(sweeps), points)
    report = ConvertReport(splits=json.dumps(sorted({p.name.split("-", 1)[0] for p in parts})))
    return convert(
        source,
        parts,
        store_root,
        label_set=label_set,
        config=config,
        report=report,
        workers=workers,
        overwrite=overwrite,
        skip_bad=skip_bad,
        progress=progress,
    )


__all__ = ["CAMERAS", "LIDAR", "NuScenesSource", "convert_nuscenes", "plan_scenes"]
