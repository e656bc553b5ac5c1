"""The official nuScenes scene splits, shipped as ``splits/<split>.txt`` (see ``splits/README.md``).

A version's scenes fall in the splits of that version only: ``v1.0-trainval`` in train / val, ``v1.0-test``
in test, ``v1.0-mini`` in mini_train / mini_val (a scene of v1.0-mini is looked up in the mini lists even
though it is also in train or val).
"""

from __future__ import annotations

from functools import cache
from importlib import resources

from occdata.errors import OccDataError

__all__ = ["SPLITS", "VERSION_SPLITS", "mini_scenes_interleaved", "scene_split", "split_scenes"]

SPLITS = ("train", "val", "test", "mini_train", "mini_val")
"""Every split with a list here."""

VERSION_SPLITS = {
    "v1.0-trainval": ("train", "val"),
    "v1.0-test": ("test",),
    "v1.0-mini": ("mini_train", "mini_val"),
}
"""Version -> the splits its scenes belong to."""


@cache
def split_scenes(split: str) -> tuple[str, ...]:
    """The scene names of an official split, in the devkit's order (train 700, val 150, test 150,
    mini_train 8, mini_val 2)."""
    if split not in SPLITS:
        raise OccDataError(f"unknown nuScenes split {split!r} (known: {', '.join(SPLITS)})")
    text = resources.files("occdata.converters.nuscenes").joinpath("splits", f"{split}.txt").read_text("ascii")
    return tuple(line for line in text.splitlines() if line)


@cache
def _version_index(version: str) -> dict[str, str]:
    if version not in VERSION_SPLITS:
        raise OccDataError(f"unknown nuScenes version {version!r} (known: {', '.join(VERSION_SPLITS)})")
    return {name: split for split in VERSION_SPLITS[version] for name in split_scenes(split)}


def scene_split(version: str, scene_name: str) -> str | None:
    """The split of scene ``scene_name`` (``"scene-0061"``) in ``version``, or None if no list of that version
    names it (a scene of one's own, or one of another version)."""
    return _version_index(version).get(scene_name)


def mini_scenes_interleaved() -> list[str]:
    """v1.0-mini's 10 scenes, mini_train and mini_val alternating while both last (scene-0061, scene-0103,
    scene-0553, scene-0916, then the other mini_train scenes): the first n of them cover both splits for n >= 2."""
    train, val = list(split_scenes("mini_train")), list(split_scenes("mini_val"))
    out: list[str] = []
    while train or val:
        out.extend(s.pop(0) for s in (train, val) if s)
    return out
