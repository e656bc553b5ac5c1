"""Helpers shared by benchmarks/convert.py and benchmarks/loader.py: where the real KITTI frames are, a KITTI
root that repeats them (symbolic links), sizes, and plain-text tables.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import occdata
from occdata.cli.info import size_on_disk

REPO = Path(__file__).resolve().parents[1]
SHARED_KITTI = REPO.parent / "shared" / "data" / "kitti"
SAMPLE_KITTI = Path(occdata.__file__).resolve().parent / "demo_data" / "kitti"

FULL_KITTI_FRAMES = {"training": 7481, "testing": 7518}
"""The KITTI 3D object benchmark: 7,481 training (train + val) and 7,518 testing frames."""

_FILES = {
    "training": (("image_2", ".png"), ("velodyne", ".bin"), ("calib", ".txt"), ("label_2", ".txt")),
    "testing": (("image_2", ".png"), ("velodyne", ".bin"), ("calib", ".txt")),
}


def default_kitti_root() -> Path:
    """``../shared/data/kitti`` beside the checkout (8 training + 3 testing real frames), else the sample
    shipped in ``occdata/demo_data/kitti`` (4 + 1)."""
    return SHARED_KITTI if (SHARED_KITTI / "training").is_dir() else SAMPLE_KITTI


def source_ids(root: Path, folder: str) -> list[str]:
    """Ids of the frames of ``root/<folder>`` that have every file (sorted)."""
    base = Path(root) / folder
    if not (base / "image_2").is_dir():
        return []
    ids = sorted(p.stem for p in (base / "image_2").glob("*.png"))
    return [i for i in ids if all((base / sub / f"{i}{ext}").is_file() for sub, ext in _FILES[folder])]


def repeated_root(src: Path, dst: Path, training: int, testing: int) -> dict[str, int]:
    """Write a KITTI root at ``dst`` whose frames are symbolic links repeating the real frames of ``src``.

    Frame k of ``training/`` links to the (k mod n)-th real training frame, and likewise for ``testing/``.
    ImageSets: even training ids are train, odd ones val (KITTI's halves), trainval all, test all of testing.

    Returns
    -------
    Split -> number of frames.
    """
    dst = Path(dst)
    lists = {"train": [], "val": [], "trainval": [], "test": []}
    for folder, count in (("training", training), ("testing", testing)):
        real = source_ids(src, folder)
        if count and not real:
            raise SystemExit(f"{src}/{folder} has no complete frame to repeat")
        for sub, _ in _FILES[folder]:
            if count:
                (dst / folder / sub).mkdir(parents=True, exist_ok=True)
        for k in range(count):
            fid = f"{k:06d}"
            for sub, ext in _FILES[folder]:
                os.symlink(
                    Path(src).resolve() / folder / sub / f"{real[k % len(real)]}{ext}",
                    dst / folder / sub / f"{fid}{ext}",
                )
            if folder == "testing":
                lists["test"].append(fid)
            else:
                lists["trainval"].append(fid)
                lists["train" if k % 2 == 0 else "val"].append(fid)
    (dst / "ImageSets").mkdir(parents=True, exist_ok=True)
    for split, ids in lists.items():
        (dst / "ImageSets" / f"{split}.txt").write_text("\n".join(ids) + ("\n" if ids else ""))
    return {k: len(v) for k, v in lists.items()}


def raw_bytes(root: Path, subs: Sequence[str] = ("image_2", "velodyne")) -> tuple[int, int]:
    """Bytes of the files (links followed) under ``training|testing/<sub>`` of a KITTI root, and their count
    of frames (image_2 files)."""
    total, frames = 0, 0
    for folder in ("training", "testing"):
        for sub in subs:
            d = Path(root) / folder / sub
            if d.is_dir():
                files = list(d.iterdir())
                total += sum(f.stat().st_size for f in files)
                if sub == "image_2":
                    frames += len(files)
    return total, frames


def tree_bytes(root: Path) -> int:
    """Bytes of the regular files under ``root`` (links not followed): what ``occdata info`` reports."""
    return size_on_disk(root)


def table(headers: Sequence[str], rows: Sequence[Sequence], title: str = "") -> str:
    """A markdown table (numbers right-aligned)."""
    cells = [[str(h) for h in headers]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    numeric = [all(_is_number(r[i]) for r in cells[1:]) for i in range(len(headers))]

    def line(r):
        return (
            "| "
            + " | ".join(c.rjust(w) if n else c.ljust(w) for c, w, n in zip(r, widths, numeric, strict=True))
            + " |"
        )

    sep = (
        "|"
        + "|".join(("-" * (w + 1) + ":") if n else ("-" * (w + 2)) for w, n in zip(widths, numeric, strict=True))
        + "|"
    )
    out = [line(cells[0]), sep, *(line(r) for r in cells[1:])]
    return (f"**{title}**\n\n" if title else "") + "\n".join(out)


def _is_number(s: str) -> bool:
    try:
        float(s.replace(",", "").rstrip("x%"))
        return True
    except ValueError:
        return False


def kib(n: float) -> str:
    return f"{n / 1024:,.1f}"
