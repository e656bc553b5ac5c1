"""``occdata info STORE``: what a store holds.

Also the words every command uses for what a store records: :func:`describe_config` (a label set's
configuration), :func:`summarize_skipped` (frames a conversion skipped, counted by reason) and
:func:`summarize_empty_views` (samples converted with no LiDAR point in view), so that ``occdata convert``,
``occdata labels`` and ``occdata info`` say the same thing the same way.
"""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path, PurePath

import numpy as np

from occdata.errors import OccDataError
from occdata.labels import LabelConfig
from occdata.pipeline.empty_views import EMPTY_LABELS
from occdata.store import Store

SHOWN_IDS = 5
"""Frames named per reason in a summary of skipped frames."""

# an InputError as text: "PATH: REASON" or "PATH, line N: REASON" (or record N, row N: occdata.errors.InputError)
_INPUT_ERROR = re.compile(r"^(?P<path>.+?)(?:, (?:line|record|row) \d+)?: (?P<message>.*)$", re.DOTALL)
_NUMBER = re.compile(r"\d+(?:\.\d+)?")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "info",
        help="print what a store holds (--ids: its sample ids, one a line)",
        description="Print a store's dataset, source, splits, frames, objects per class, label sets with their "
        "configuration, arrays, size on disk, the frames its conversion skipped (counted by reason) and the "
        "samples with no LiDAR point in view. With --ids, print only the sample ids, one a line, in store order "
        "(what 'occdata show' takes; KITTI 000123, Waymo <segment>/<timestamp>, or "
        "<segment>/<timestamp>/<CAMERA> in a store of several cameras), so that they pipe: "
        "occdata info STORE --ids --split val | head",
    )
    p.add_argument("store", metavar="STORE")
    p.add_argument("--ids", action="store_true", help="print the sample ids, one a line, and nothing else")
    p.add_argument(
        "--split",
        default=None,
        metavar="S",
        help="with --ids: only the samples of split S (train, val, test; trainval is train and val)",
    )
    p.add_argument(
        "--camera",
        default=None,
        metavar="C",
        help="with --ids: only the samples of camera C (Waymo FRONT, FRONT_LEFT, ...; KITTI image_2)",
    )


def size_on_disk(root: Path) -> int:
    """Bytes of the regular files under ``root`` (symbolic links are not followed, nor counted)."""
    total = 0
    for dirpath, _, files in os.walk(root):
        for f in files:
            p = Path(dirpath) / f
            if not p.is_symlink():
                total += p.stat().st_size
    return total


def describe_config(config: LabelConfig) -> str:
    """A label set's configuration in words: grid (shape, voxel size, ranges), depth bins, stride, ray origin,
    and whether it stores dense depth maps."""
    g, b = config.grid, config.bins
    vs = g.voxel_size
    size = _num(vs[0]) if len(set(vs)) == 1 else "x".join(map(_num, vs))
    ranges = ", ".join(
        f"{axis} {_num(lo)}..{_num(hi)}" for axis, lo, hi in zip("xyz", g.range_min, g.range_max, strict=True)
    )
    return (
        f"grid {'x'.join(map(str, g.shape))} of {size} m over {ranges} m; depth {b.mode} {b.num_bins} bins "
        f"{_num(b.depth_min)}..{_num(b.depth_max)} m; stride {config.stride}; rays from {config.ray_origin}"
        + ("; dense depth maps stored" if config.depth_dense else "")
    )


def skipped_name(s: Mapping) -> str:
    """A skipped frame as a user finds it: ``split/frame_id`` (KITTI 000123; Waymo ``<segment>/<timestamp>``,
    with ``/<CAMERA>`` in a store of several cameras), ``split/segment frame index N`` (a Waymo frame that
    could not be decoded, ``/CAMERA`` added), ``split/segment segment`` (a segment left out as a whole)."""
    if s.get("segment") and not s.get("frame_id"):
        if "frame_index" not in s:
            return f"{s.get('split', '?')}/{s['segment']} segment"
        camera = f"/{s['camera']}" if s.get("camera") else ""
        return f"{s.get('split', '?')}/{s['segment']} frame index {s['frame_index']}{camera}"
    return "/".join(str(v) for v in (s.get("split"), s.get("frame_id")) if v) or "?"


def _frame_of(s: Mapping) -> tuple:
    """What identifies the frame of a skip record, whichever camera's sample it was."""
    if s.get("segment") and "frame_index" in s:
        return (s.get("split"), s["segment"], s["frame_index"])
    return (s.get("split"), s.get("segment"), s.get("frame_id"))


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'s' if n != 1 else ''}"


def summarize_skipped(skipped: Sequence[Mapping], shown: int = SHOWN_IDS) -> list[str]:
    """Skipped frames counted by reason, with the first few of each: a heading, then one line per reason.

    A reason is the kind of file (its folder and suffix, e.g. ``calib/*.txt``) and the message without the
    numbers that vary from frame to frame (a byte count, a line number), so that 3 truncated scans are one
    reason and 7,000 absent frames one line. Reasons are ordered by count, most frequent first.

    A store of several cameras records each camera's sample of a bad frame (``camera``): the heading counts
    the samples and the frames apart, ``"5 camera samples of 1 frame, for 1 reason:"``.

    Returns
    -------
    ``["3 frames, for 2 reasons:", "  2  calib/*.txt: ...  (train/000000, val/000001)", ...]``; [] for none.
    """
    if not skipped:
        return []
    groups: dict[tuple[str, str], list[tuple[str, str]]] = {}
    for s in skipped:
        kind, message = _reason_parts(str(s.get("reason", "")))
        groups.setdefault((kind, _NUMBER.sub("#", message)), []).append((message, skipped_name(s)))
    frames = _plural(len({_frame_of(s) for s in skipped}), "frame")
    cameras = {s["camera"] for s in skipped if s.get("camera")}
    if cameras - {"FRONT"}:  # the samples of a store of several cameras
        frames = f"{_plural(len(skipped), 'camera sample')} of {frames}"
    lines = [f"{frames}, for {_plural(len(groups), 'reason')}:"]
    width = len(str(max(len(v) for v in groups.values())))
    for (kind, _), items in sorted(groups.items(), key=lambda kv: -len(kv[1])):  # stable: first met first
        names = [name for _, name in items]
        more = f", ... ({len(names) - shown} more)" if len(names) > shown else ""
        reason = f"{kind}: " if kind else ""
        reason += _common_message([m for m, _ in items])
        lines.append(f"  {len(items):>{width}}  {reason}  ({', '.join(names[:shown])}{more})")
    return lines


def summarize_empty_views(views: Sequence[Mapping], shown: int = SHOWN_IDS) -> list[str]:
    """Samples with no LiDAR point in view (:mod:`occdata.pipeline.empty_views`), as :func:`summarize_skipped`
    words skipped frames: a heading, then one line per label set and what is empty, with the first few ids.

    Returns
    -------
    ``["1 sample with no LiDAR point in view:", "  1  label set default: depth index all -1, voxel grid all
    unknown  (train/000003)"]``; [] for none.
    """
    if not views:
        return []
    groups: dict[tuple[str, tuple[str, ...]], list[str]] = {}
    for v in views:
        groups.setdefault((str(v.get("label_set", "")), tuple(v.get("empty", ()))), []).append(skipped_name(v))
    lines = [f"{_plural(len(views), 'sample')} with no LiDAR point in view:"]
    width = len(str(max(len(names) for names in groups.values())))
    for (label_set, empty), names in sorted(groups.items(), key=lambda kv: -len(kv[1])):
        what = ", ".join(EMPTY_LABELS.get(e, e) for e in empty)
        more = f", ... ({len(names) - shown} more)" if len(names) > shown else ""
        lines.append(f"  {len(names):>{width}}  label set {label_set}: {what}  ({', '.join(names[:shown])}{more})")
    return lines


def describe(store: Store) -> str:
    """A human-readable summary of a store."""
    m = store.manifest
    extra = m.get("extra", {})
    lines = [
        f"store      {store.root}",
        f"dataset    {store.dataset} (schema version {m['schema_version']}, {len(store.parts)} parts, "
        f"committed {m.get('committed', {}).get('utc', '?')})",
    ]
    if extra.get("source"):
        lines.append(f"source     {extra['source']}")
    splits = ", ".join(f"{k} {v}" for k, v in sorted(m.get("splits", {}).items()))
    lines.append(f"frames     {len(store)}: {splits}")
    if "camera" in store.frames.column_names and len(store):
        names, counts = np.unique(np.asarray(store.column("camera")).astype(str), return_counts=True)
        lines.append("cameras    " + ", ".join(f"{n} {c}" for n, c in zip(names, counts, strict=True)))
    if extra.get("splits"):  # the split rule a KITTI conversion used
        lines.append(f"splits     {extra['splits']}")
    if store.objects.num_rows:
        names = np.asarray(store.column("class_name", table="objects")).astype(str)
        uniq, counts = np.unique(names, return_counts=True)
        order = np.argsort(-counts)
        lines.append("objects    " + ", ".join(f"{uniq[k]} {counts[k]}" for k in order))
    for name, config in store.label_sets.items():
        default = " (default)" if name == store.default_label_set else ""
        lines.append(f"labels     {name}{default}: {describe_config(config)}")
    options = extra.get("options")
    if options:  # how the converter made the records (Waymo: which points, their rounding, the camera pose)
        lines.append("options    " + ", ".join(f"{k} {_shown(v)}" for k, v in sorted(options.items())))
    lines.append(f"arrays     {', '.join(store.arrays)}")
    if not store.chunk_checksums:
        lines.append(
            "checksums  none in the chunks (written before they were added): reads are not checked chunk by "
            f"chunk; `occdata verify {store.root}` checks every file, converting again adds them"
        )
    size = size_on_disk(store.root)
    lines.append(f"size       {size / 1e6:.1f} MB ({size / max(1, len(store)) / 1e3:.0f} kB per frame)")
    summary = summarize_skipped(store.skipped)
    if summary:
        lines.append(f"skipped    {summary[0]}")
        lines.extend(summary[1:])
    empty = summarize_empty_views(store.empty_views)
    if empty:
        lines.append(f"empty view {empty[0]}")
        lines.extend(empty[1:])
    return "\n".join(lines)


def _reason_parts(reason: str) -> tuple[str, str]:
    """(the kind of file, the message) of a recorded reason; ("", reason) if it names no file."""
    match = _INPUT_ERROR.match(reason)
    if match is None or "/" not in match["path"] and "\\" not in match["path"]:
        return "", reason
    path = PurePath(match["path"])
    kind = f"{path.parent.name}/*{path.suffix}" if path.suffix else f"{path.parent.name}/{path.name}"
    return kind, match["message"]


def _common_message(messages: list[str]) -> str:
    """The messages of one reason (equal but for their numbers) as one: a number that differs becomes N."""
    texts = _NUMBER.split(messages[0])
    numbers = [_NUMBER.findall(m) for m in messages]
    out = texts[0]
    for k, text in enumerate(texts[1:]):
        values = {nums[k] for nums in numbers}
        out += (values.pop() if len(values) == 1 else "N") + text
    return out


def _num(value: float) -> str:
    return f"{value:g}"


def _shown(value) -> str:
    if isinstance(value, list):
        return ",".join(map(str, value))
    return f"{value:g}" if isinstance(value, float) else str(value)


def sample_ids(store: Store, split: str | None = None, camera: str | None = None) -> list[str]:
    """The ids of the store's samples, in store order, of ``split`` and ``camera`` if given.

    Raises
    ------
    OccDataError
        A split or camera the store does not hold, naming those it holds.
    """
    rows = np.ones(len(store), dtype=bool)
    if split is not None:
        rows[:] = False
        rows[store.frame_indices(split)] = True
    if camera is not None:
        rows &= store.camera_rows((camera,))
    return np.asarray(store.column("frame_id")).astype(str)[rows].tolist() if len(store) else []


def run(args: argparse.Namespace) -> int:
    store = Store(args.store)
    if args.ids:
        ids = sample_ids(store, args.split, args.camera)
        if ids:
            print("\n".join(ids))
        return 0
    if args.split is not None or args.camera is not None:
        raise OccDataError("--split and --camera select the ids that --ids prints: give --ids with them")
    print(describe(store))
    return 0
