"""Where a KITTI 3D object root keeps its frames, and which frames each split lists.

The layout (as the benchmark ships it)::

    root/
      training/{image_2, velodyne, calib, label_2}/NNNNNN.{png, bin, txt, txt}
      testing/{image_2, velodyne, calib}/NNNNNN.{png, bin, txt}
      ImageSets/{train, val, trainval, test}.txt      (optional)

train, val and trainval ids refer to ``training/``, test ids to ``testing/``.

Split lists
-----------
A split's list is ``root/ImageSets/<split>.txt`` when that file exists, else the standard list shipped with
this package (``splits/<split>.txt``: train 3712, val 3769, trainval 7481, test 7518 ids), file by file: a
root whose ImageSets lacks ``test.txt`` uses the standard test list. A folder of lists given by the caller
(``occdata convert kitti --split-lists DIR``) replaces both: the splits are then those it has a list for.

Frames a list names that are not on disk
----------------------------------------
The standard lists name the whole benchmark, and a folder may hold any part of it (a subset, a partial
download): :func:`plan_splits` takes the frames that are there and counts the absent ones. A list of the
dataset's own (ImageSets/, or the given folder) says which frames *are* the split, so one that names absent
frames is refused (naming the list and how many it misses), unless its ids are exactly the standard
list's (ImageSets/ as KITTI distributes it): then it is the standard list and follows its rule. With
``skip_bad`` the absent frames of an own list are left out and recorded as skipped
(:attr:`SplitPlan.skipped`). A frame with some of its files but not all is incomplete, whatever its list: an error
naming the missing file (with ``skip_bad``: skipped when read). Frames on disk that no list names are
reported, not converted (they belong to no split).

:func:`find_frames` and :meth:`KittiLayout.frames` are the strict listing, for callers that want a split
whole: every id the list names must have all its files, else :class:`InputError`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from occdata.errors import InputError, OccDataError

__all__ = [
    "SPLITS",
    "STANDARD_LISTS",
    "KittiEntry",
    "KittiLayout",
    "SplitList",
    "SplitPlan",
    "available_splits",
    "find_frames",
    "plan_splits",
    "standard_split_ids",
]

SPLITS = ("train", "val", "trainval", "test")
"""The KITTI split names, in the order they are reported."""

STANDARD_LISTS = "the standard lists (converters/kitti/splits)"
"""How the shipped standard split lists are named to a user."""

_SPLIT_FOLDER = {"train": "training", "val": "training", "trainval": "training", "test": "testing"}
# folder -> file suffix; label_2 only for training
_FILES = (("image_2", ".png"), ("velodyne", ".bin"), ("calib", ".txt"), ("label_2", ".txt"))
_ID = re.compile(r"^\d{6}$")
_SHOWN = 5  # ids shown in a message before "..."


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


@dataclass(frozen=True)
class SplitList:
    """One split's id list and where it came from.

    Attributes
    ----------
    split : the split.
    ids : its frame ids, in list order.
    path : the file read (``<occdata.converters.kitti>/splits/<split>.txt`` for a standard list).
    source : "given" (a folder of lists the caller gave), "dataset" (``root/ImageSets``) or "standard".
    standard : the ids are exactly those of the standard list (a folder may hold any subset of them).
    """

    split: str
    ids: tuple[str, ...]
    path: str
    source: str
    standard: bool

    @property
    def where(self) -> str:
        """The list as a message names it."""
        return f"the standard KITTI list {self.path}" if self.source == "standard" else self.path

    @property
    def rule(self) -> str:
        """The split rule in words, as the one line of a conversion says it."""
        if self.source == "standard":
            return STANDARD_LISTS
        if self.source == "given":
            return f"the lists in {Path(self.path).parent}/" + (" (the standard lists)" if self.standard else "")
        return "ImageSets/ of the dataset" + (" (the standard lists)" if self.standard else "")


def standard_split_ids(split: str) -> list[str]:
    """The ids of a standard KITTI split list shipped with the package (train 3712, val 3769, ...)."""
    _check_split(split)
    text = resources.files("occdata.converters.kitti").joinpath("splits", f"{split}.txt").read_text("ascii")
    return _parse_ids(text, _standard_path(split))


@dataclass(frozen=True)
class KittiLayout:
    """A KITTI root on disk.

    Parameters
    ----------
    root
        The folder holding ``training/`` and/or ``testing/`` (and optionally ``ImageSets/``).
    lists
        A folder of split lists (``train.txt``, ``val.txt``, ``trainval.txt``, ``test.txt``) that replaces
        ``root/ImageSets`` and the standard lists; None: those.
    """

    root: Path
    lists: Path | None = None

    def __post_init__(self):
        object.__setattr__(self, "root", Path(self.root))
        if not self.root.is_dir():
            raise InputError(self.root, "is not a folder: expected a KITTI root with training/ and/or testing/")
        if self.lists is not None:
            lists = Path(self.lists)
            object.__setattr__(self, "lists", lists)
            if not lists.is_dir():
                raise InputError(lists, "is not a folder of split lists (train.txt, val.txt, trainval.txt, test.txt)")
            if not any((lists / f"{s}.txt").is_file() for s in SPLITS):
                raise InputError(lists, f"holds no split list: expected one or more of {_list_names()}")

    def folder(self, split: str) -> Path:
        """``root/training`` for train, val and trainval; ``root/testing`` for test."""
        _check_split(split)
        return self.root / _SPLIT_FOLDER[split]

    def has_list(self, split: str) -> bool:
        """Whether the split has a list: always, but with a given folder of lists only if it holds one."""
        _check_split(split)
        return self.lists is None or (self.lists / f"{split}.txt").is_file()

    def available_splits(self) -> tuple[str, ...]:
        """The splits whose folder exists (and, with a given folder of lists, that it lists), in SPLITS order."""
        return tuple(s for s in SPLITS if self.folder(s).is_dir() and self.has_list(s))

    def split_list(self, split: str) -> SplitList:
        """The split's list: from the given folder, else ``root/ImageSets/<split>.txt``, else the standard one.

        Raises
        ------
        InputError
            The given folder of lists has no list of this split; a list has a line that is not a six-digit id,
            or lists an id twice (naming the list and line); it cannot be read.
        """
        _check_split(split)
        if self.lists is not None:
            own, source = self.lists / f"{split}.txt", "given"
            if not own.is_file():
                raise InputError(
                    own,
                    f"is missing: the {split} split was asked for, and the split lists given ({self.lists}) "
                    "replace ImageSets/ and the standard lists",
                )
        else:
            own, source = self.root / "ImageSets" / f"{split}.txt", "dataset"
        standard = standard_split_ids(split)
        if not own.is_file():
            return SplitList(split, tuple(standard), _standard_path(split), "standard", True)
        try:
            text = own.read_text("ascii")
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(own, f"cannot be read as a list of frame ids: {e}") from None
        ids = _parse_ids(text, own)
        return SplitList(split, tuple(ids), str(own), source, set(ids) == set(standard))

    def split_ids(self, split: str) -> list[str]:
        """The ids the split lists, in list order (see :meth:`split_list`)."""
        return list(self.split_list(split).ids)

    def entry(self, split: str, frame_id: str) -> KittiEntry:
        """The entry of one frame of a split (its files, whether or not they exist)."""
        folder = self.folder(split)
        return KittiEntry(
            split=split,
            frame_id=frame_id,
            image=folder / "image_2" / f"{frame_id}.png",
            velodyne=folder / "velodyne" / f"{frame_id}.bin",
            calib=folder / "calib" / f"{frame_id}.txt",
            label=folder / "label_2" / f"{frame_id}.txt" if split != "test" else None,
        )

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
        self._check_folder(split)
        lst = self.split_list(split)
        if check_files:
            files = _FolderFiles(self.folder(split), split != "test")
            for frame_id in lst.ids:
                missing = files.missing(frame_id)
                if missing:
                    raise InputError(
                        missing[0], f"is missing: frame {frame_id} is listed in the {split} split by {lst.where}"
                    )
        return [self.entry(split, frame_id) for frame_id in lst.ids]

    def _check_folder(self, split: str) -> None:
        _check_split(split)
        folder = self.folder(split)
        if not folder.is_dir():
            raise InputError(folder, f"is missing: the {split} split needs it (available: {self.available_splits()})")


@dataclass(frozen=True)
class SplitPlan:
    """The frames a conversion takes from each split of a KITTI root, and how the split rule applied.

    Attributes
    ----------
    frames : split -> its entries to convert, in list order (a frame may be in several splits).
    lists : split -> its :class:`SplitList`.
    listed : folder ("training", "testing") -> frames the requested splits' lists name there.
    present : folder -> of those, the ones on disk (at least one of their files).
    absent : listed frames not on disk and left out (the standard lists' rule: a subset).
    skipped : the frames an own list names that are not on disk, left out with ``skip_bad`` and to be recorded
        as skipped: ``{"split", "frame_id", "reason"}`` each, under the first split (SPLITS order) naming it.
    unlisted : folder -> ids on disk that no list of the folder names (not converted).
    """

    frames: dict[str, list[KittiEntry]]
    lists: dict[str, SplitList]
    listed: dict[str, int]
    present: dict[str, int]
    absent: int
    skipped: list[dict]
    unlisted: dict[str, list[str]]

    def entries(self) -> list[KittiEntry]:
        """Every frame to convert, each once.

        A training frame listed in train (or val) is stored under that split; trainval is their union, so a
        frame that only trainval lists is stored as "trainval". The test split comes from testing/.
        """
        out: list[KittiEntry] = []
        seen: set[tuple[str, str]] = set()
        for split in (s for s in SPLITS if s in self.frames):
            for e in self.frames[split]:
                where = (_SPLIT_FOLDER[split], e.frame_id)
                if where not in seen:
                    seen.add(where)
                    out.append(e)
        return out

    def rule(self) -> str:
        """The split rule used and what it found, in one line (without a leading "splits: ")."""
        if not self.lists:
            return "none (no training/ or testing/ folder)"
        groups: dict[str, list[str]] = {}
        for split, lst in self.lists.items():
            groups.setdefault(lst.rule, []).append(split)
        if len(groups) == 1:
            text = next(iter(groups)) + ", "
        else:  # which splits from where, then what they found
            text = "".join(f"{', '.join(splits)} from {rule}; " for rule, splits in groups.items())
        text += " and ".join(f"{self.present[f]} of {self.listed[f]} {f} frames" for f in self.listed) + " present"
        if self.absent:
            text += f"; {self.absent} listed frames absent (a subset?)"
        if self.skipped:
            text += f"; {len(self.skipped)} listed frames absent, recorded as skipped (--skip-bad)"
        return text

    def unlisted_note(self) -> str | None:
        """A line naming the frames on disk that no list names, or None if there are none."""
        ids = [f"{folder}/{i}" for folder, found in self.unlisted.items() for i in found]
        if not ids:
            return None
        many = len(ids) != 1
        return (
            f"{len(ids)} frame{'s' if many else ''} on disk {'are' if many else 'is'} in no split list and "
            f"{'are' if many else 'is'} not converted: {_first(ids)}"
        )


def plan_splits(
    root: str | Path,
    splits: str | list[str] | tuple[str, ...] | None = None,
    lists: str | Path | None = None,
    skip_bad: bool = False,
) -> SplitPlan:
    """Which frames of a KITTI root to convert, split by split, by the rules of the module docstring.

    Parameters
    ----------
    root
        The KITTI root.
    splits
        A split name or names among :data:`SPLITS`; None means every available split.
    lists
        A folder of split lists replacing ``root/ImageSets`` and the standard lists (see :class:`KittiLayout`).
    skip_bad
        Instead of refusing them, keep incomplete frames in the plan (they are skipped when read) and leave
        the absent frames of own lists out, as :attr:`SplitPlan.skipped`.

    Raises
    ------
    InputError
        A requested split's folder or list is missing, a list is malformed, a list of the dataset's own names
        frames that are not on disk, or a listed frame lacks some of its files (naming the file and the list).
    OccDataError
        An unknown split name.
    """
    layout = KittiLayout(Path(root), None if lists is None else Path(lists))
    wanted = _wanted_splits(layout, splits)
    for s in wanted:
        if s not in SPLITS:
            raise OccDataError(f"unknown KITTI split {s!r}; known: {', '.join(SPLITS)}")
        if not layout.folder(s).is_dir():
            raise InputError(layout.folder(s), f"split {s!r} was asked for, but this folder is missing")
    files = {f: _FolderFiles(layout.root / f, f == "training") for f in dict.fromkeys(_SPLIT_FOLDER[s] for s in wanted)}
    chosen = {s: layout.split_list(s) for s in wanted}
    frames: dict[str, list[KittiEntry]] = {}
    listed: dict[str, set[str]] = {f: set() for f in files}
    present: dict[str, set[str]] = {f: set() for f in files}
    absent: set[tuple[str, str]] = set()  # left out: the standard rule
    absent_own: dict[str, list[str]] = {}  # split -> ids its own list names that are not on disk
    incomplete: dict[tuple[str, str], tuple[SplitList, Path]] = {}  # (folder, id) -> first list, a missing file
    for split, lst in chosen.items():
        folder = _SPLIT_FOLDER[split]
        have, out = files[folder], []
        for frame_id in lst.ids:
            listed[folder].add(frame_id)
            missing = have.missing(frame_id)
            if len(missing) == len(have.kinds):  # not on disk at all: a subset, or a list naming too much
                if lst.standard:
                    absent.add((folder, frame_id))
                else:
                    absent_own.setdefault(split, []).append(frame_id)
                continue
            present[folder].add(frame_id)
            if missing:
                incomplete.setdefault((folder, frame_id), (lst, missing[0]))
            out.append(layout.entry(split, frame_id))
        frames[split] = out
    if not skip_bad:
        _refuse_absent(layout, chosen, absent_own)
        _refuse_incomplete(incomplete)
    return SplitPlan(
        frames=frames,
        lists=chosen,
        listed={f: len(v) for f, v in listed.items()},
        present={f: len(v) for f, v in present.items()},
        absent=len(absent),
        skipped=_absent_skipped(layout, chosen, absent_own),
        unlisted={f: _unlisted(layout, chosen, f, have) for f, have in files.items()},
    )


def _unlisted(layout: KittiLayout, chosen: dict[str, SplitList], folder: str, have: _FolderFiles) -> list[str]:
    """The ids on disk in ``folder`` that none of its split lists names (requested or not)."""
    named: set[str] = set()
    for s in SPLITS:
        if _SPLIT_FOLDER[s] != folder or not layout.has_list(s):
            continue
        try:
            named.update(chosen[s].ids if s in chosen else layout.split_list(s).ids)
        except InputError:
            return []  # a list not asked for that cannot be read: no note, rather than failing this conversion
    return sorted(have.ids - named)


def available_splits(root: str | Path) -> tuple[str, ...]:
    """The splits of a KITTI root whose folder exists (training/: train, val, trainval; testing/: test)."""
    return KittiLayout(Path(root)).available_splits()


def find_frames(
    root: str | Path, splits: str | list[str] | tuple[str, ...] | None = None, check_files: bool = True
) -> dict[str, list[KittiEntry]]:
    """List the frames of the requested splits of a KITTI root, each split whole (the strict listing).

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
    return {s: layout.frames(s, check_files) for s in _wanted_splits(layout, splits)}


def _wanted_splits(layout: KittiLayout, splits: str | list[str] | tuple[str, ...] | None) -> tuple[str, ...]:
    """The split names asked for, as a tuple; None: every split whose folder exists."""
    if splits is None:
        return layout.available_splits()
    return (splits,) if isinstance(splits, str) else tuple(splits)


class _FolderFiles:
    """The frame files of ``training/`` or ``testing/``: one listing per sub-folder instead of a stat per file
    (7481 frames x 4 files)."""

    def __init__(self, folder: Path, with_labels: bool):
        self.folder = folder
        self.kinds = _FILES if with_labels else _FILES[:3]
        self.names: dict[str, set[str]] = {}
        for sub, _ in self.kinds:
            d = folder / sub
            self.names[sub] = {p.name for p in d.iterdir()} if d.is_dir() else set()

    def missing(self, frame_id: str) -> list[Path]:
        """The frame's files that are not there, in :data:`_FILES` order."""
        return [self.folder / sub / (frame_id + x) for sub, x in self.kinds if frame_id + x not in self.names[sub]]

    @property
    def ids(self) -> set[str]:
        """The six-digit ids that have at least one file."""
        stems = (n[: -len(sfx)] for sub, sfx in self.kinds for n in self.names[sub] if n.endswith(sfx))
        return {stem for stem in stems if _ID.match(stem)}


def _absent_skipped(layout: KittiLayout, chosen: dict[str, SplitList], absent_own: dict[str, list[str]]) -> list[dict]:
    """The absent frames of own lists as skipped frames, each once (train, val, trainval, test order)."""
    out, seen = [], set()
    for split in (s for s in SPLITS if s in absent_own):
        folder = layout.folder(split)
        for frame_id in absent_own[split]:
            if (folder, frame_id) in seen:
                continue
            seen.add((folder, frame_id))
            reason = (
                f"is missing: frame {frame_id} is listed in the {split} split by {chosen[split].where}, and none "
                f"of its files is in {folder}"
            )
            error = InputError(_image(folder, frame_id), reason)
            out.append({"split": split, "frame_id": frame_id, "reason": str(error)})
    return out


def _image(folder: Path, frame_id: str) -> Path:
    return folder / "image_2" / f"{frame_id}.png"


def _refuse_absent(layout: KittiLayout, chosen: dict[str, SplitList], absent_own: dict[str, list[str]]) -> None:
    """Refuse lists of the dataset's own that name frames not on disk: which frames are a split is theirs to
    say, and converting fewer would change what a model is trained or evaluated on without a word."""
    if not absent_own:
        return
    split, missed = next(iter(absent_own.items()))
    lst = chosen[split]
    others = sum(len(ids) for s, ids in absent_own.items() if s != split)
    more = f"; other lists name {others} more absent frames" if others else ""
    raise InputError(
        _image(layout.folder(split), missed[0]),
        f"is missing: frame {missed[0]} is listed in the {split} split by {lst.where}, which names "
        f"{len(missed)} of its {len(lst.ids)} frames that are not in {layout.folder(split)} ({_first(missed)})"
        f"{more}; give lists of the frames you have with --split-lists DIR, remove the list to use the standard "
        "lists on the frames present, or use --skip-bad to convert the rest and record the absent frames as "
        "skipped",
    )


def _refuse_incomplete(incomplete: dict[tuple[str, str], tuple[SplitList, Path]]) -> None:
    """Refuse frames that have some of their files but not all (an interrupted copy or unzip)."""
    if not incomplete:
        return
    (_, frame_id), (lst, path) = next(iter(incomplete.items()))
    more = f" ({len(incomplete) - 1} more listed frames lack some of their files)" if len(incomplete) > 1 else ""
    raise InputError(
        path,
        f"is missing: frame {frame_id} is listed in the {lst.split} split by {lst.where}{more}; --skip-bad "
        "converts the rest and records these frames as skipped",
    )


def _first(items: list[str]) -> str:
    shown = ", ".join(items[:_SHOWN])
    return shown + (f", ... ({len(items) - _SHOWN} more)" if len(items) > _SHOWN else "")


def _list_names() -> str:
    return ", ".join(f"{s}.txt" for s in SPLITS)


def _standard_path(split: str) -> str:
    return f"<occdata.converters.kitti>/splits/{split}.txt"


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
            raise InputError(where, f"frame {frame_id} is listed twice (first on line {seen[frame_id]})", line=lineno)
        seen[frame_id] = lineno
        ids.append(frame_id)
    return ids
