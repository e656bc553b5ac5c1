"""Where a KITTI 3D object root keeps its frames, and which frames each split lists.

The layout (as the benchmark ships it)::

    root/
      training/{image_2, velodyne, calib, label_2}/NNNNNN.{png, bin, txt, txt}
      testing/{image_2, velodyne, calib}/NNNNNN.{png, bin, txt}
      ImageSets/{train, val, trainval, test}.txt      (optional)

train, val and trainval ids refer to ``training/``, test ids to ``testing/``. A split's list is
``root/ImageSets/<split>.txt`` when that file exists, else the standard list shipped with this package
(``splits/<split>.txt``: train 3712, val 3769, trainval 7481, test 7518 ids), file by file: a root whose
ImageSets lacks ``test.txt`` uses the standard test list.

A split is *available* when its folder (``training/`` or ``testing/``) exists; a split that is available
must then be complete: every id its list names must have all its files, else :class:`InputError`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from occdata.errors import InputError

__all__ = ["SPLITS", "KittiEntry", "KittiLayout", "available_splits", "find_frames", "standard_split_ids"]

SPLITS = ("train", "val", "trainval", "test")
"""The KITTI split names, in the order they are reported."""

_SPLIT_FOLDER = {"train": "training", "val": "training", "trainval": "training", "test": "testing"}
# folder -> file suffix; label_2 only for training
_FILES = (("image_2", ".png"), ("velodyne", ".bin"), ("calib", ".txt"), ("label_2", ".txt"))
_ID = re.compile(r"^\d{6}$")


@dataclass(frozen=True)
class KittiEntry:
    """The files of one KITTI frame.

    Attributes
    ----------
    split : "train", "val", "trainval" or "test".
    frame_id : six digits, e.g. "000123" (unique within training/ or testing/, not across them).
    image, velodyne, calib : paths of ``image_2/<id>.png``, ``velodyne/<id>.bin``, ``calib/<id>.txt``.
    label : path of ``label_2/<id>.txt``; None for the test split, which has no labels.
    """

    split: str
    frame_id: str
    image: Path
    velodyne: Path
    calib: Path
    label: Path | None


def standard_split_ids(split: str) -> list[str]:
    """The ids of a standard KITTI split list shipped with the package (train 3712, val 3769, ...)."""
    _check_split(split)
    text = resources.files("occdata.converters.kitti").joinpath("splits", f"{split}.txt").read_text("ascii")
    return _parse_ids(text, f"<occdata.converters.kitti>/splits/{split}.txt")


@dataclass(frozen=True)
class KittiLayout:
    """A KITTI root on disk.

    Parameters
    ----------
    root
        The folder holding ``training/`` and/or ``testing/`` (and optionally ``ImageSets/``).
    """

    root: Path

    def __post_init__(self):
        object.__setattr__(self, "root", Path(self.root))
        if not self.root.is_dir():
            raise InputError(
                self.root, "is not a folder: expected a KITTI root with training/ and/or testing/"
            )

    def folder(self, split: str) -> Path:
        """``root/training`` for train, val and trainval; ``root/testing`` for test."""
        _check_split(split)
        return self.root / _SPLIT_FOLDER[split]

    def available_splits(self) -> tuple[str, ...]:
        """The splits whose folder exists, in :data:`SPLITS` order."""
        return tuple(s for s in SPLITS if self.folder(s).is_dir())

    def split_list(self, split: str) -> str:
        """Where the split's id list comes from: ``root/ImageSets/<split>.txt``, or the standard list."""
        _check_split(split)
        own = self.root / "ImageSets" / f"{split}.txt"
        return (
            str(own)
            if own.is_file()
            else f"the standard KITTI list <occdata.converters.kitti>/splits/{split}.txt"
        )

    def split_ids(self, split: str) -> list[str]:
        """The ids the split lists, in list order (``root/ImageSets/<split>.txt`` if present, else standard).

        Raises
        ------
        InputError
            The list has a line that is not a six-digit id, or lists an id twice (naming the list and line).
        """
        _check_split(split)
        own = self.root / "ImageSets" / f"{split}.txt"
        if not own.is_file():
            return standard_split_ids(split)
        try:
            text = own.read_text("ascii")
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(own, f"cannot be read as a list of frame ids: {e}") from None
        return _parse_ids(text, own)

    def frames(self, split: str, check_files: bool = True) -> list[KittiEntry]:
        """The entries of one split, in list order, after checking that every listed file exists.

        With ``check_files=False`` a missing file is not checked here but met when the frame is read (so
        that a conversion with --skip-bad skips that frame alone).

        Raises
        ------
        InputError
            The split's folder is missing, or an id it lists lacks one of its files: the error names the
            missing file and the list that lists the id.
        """
        _check_split(split)
        folder = self.folder(split)
        if not folder.is_dir():
            raise InputError(
                folder, f"is missing: the {split} split needs it (available: {self.available_splits()})"
            )
        ids = self.split_ids(split)
        with_labels = split != "test"
        kinds = _FILES if with_labels else _FILES[:3]
        # one listing per folder instead of a stat per file: 7481 frames x 4 files
        present = {}
        for sub, _ in kinds if check_files else ():
            d = folder / sub
            present[sub] = {p.name for p in d.iterdir()} if d.is_dir() else set()
        out = []
        for frame_id in ids:
            for sub, suffix in kinds:
                name = frame_id + suffix
                if check_files and name not in present[sub]:
                    raise InputError(
                        folder / sub / name,
                        f"is missing: frame {frame_id} is listed in the {split} split by "
                        + self.split_list(split),
                    )
            out.append(
                KittiEntry(
                    split=split,
                    frame_id=frame_id,
                    image=folder / "image_2" / f"{frame_id}.png",
                    velodyne=folder / "velodyne" / f"{frame_id}.bin",
                    calib=folder / "calib" / f"{frame_id}.txt",
                    label=folder / "label_2" / f"{frame_id}.txt" if with_labels else None,
                )
            )
        return out


def available_splits(root: str | Path) -> tuple[str, ...]:
    """The splits of a KITTI root whose folder exists (training/: train, val, trainval; testing/: test)."""
    return KittiLayout(Path(root)).available_splits()


def find_frames(
    root: str | Path, splits: str | list[str] | tuple[str, ...] | None = None, check_files: bool = True
) -> dict[str, list[KittiEntry]]:
    """List the frames of the requested splits of a KITTI root.

    Parameters
    ----------
    root
        The KITTI root.
    splits
        A split name or names among :data:`SPLITS`; None means every available split.
    check_files
        Check that every listed frame has all its files (default); see :meth:`KittiLayout.frames`.

    Returns
    -------
    dict
        split -> list of :class:`KittiEntry`, in list order, for each requested split.

    Raises
    ------
    InputError
        A requested split's folder is missing, a list is malformed, or a listed id lacks a file (the error
        names the missing file and the list).
    """
    layout = KittiLayout(Path(root))
    if splits is None:
        wanted = layout.available_splits()
    elif isinstance(splits, str):
        wanted = (splits,)
    else:
        wanted = tuple(splits)
    return {s: layout.frames(s, check_files) for s in wanted}


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"unknown KITTI split {split!r}; known: {', '.join(SPLITS)}")


def _parse_ids(text: str, where: str | Path) -> list[str]:
    ids: list[str] = []
    seen: dict[str, int] = {}
    for lineno, raw in enumerate(text.splitlines(), start=1):
        frame_id = raw.strip()
        if not frame_id:
            continue
        if not _ID.match(frame_id):
            raise InputError(where, f"expected a six-digit frame id, got {frame_id[:40]!r}", line=lineno)
        if frame_id in seen:
            raise InputError(
                where, f"frame {frame_id} is listed twice (first on line {seen[frame_id]})", line=lineno
            )
        seen[frame_id] = lineno
        ids.append(frame_id)
    return ids
