"""The manifest of a store, its schema version, and the folder layout it describes.

``STORE/manifest.json`` is the only thing a reader consults: it names the generation folder, the parts, the
table files and every checksum. It is replaced atomically on each commit, so a reader sees the old store or
the new one. It carries a checksum of its own bytes (``manifest_sha256``, see :func:`render_manifest`), since
it holds every other checksum. A store is refused (:class:`~occdata.errors.StoreError`) when its manifest is
missing, of another format, of a newer or unknown schema version, does not match its own checksum, or when
the folders it names are not there.

Layout (schemas/README.md has the full description)::

    STORE/
      .lock                       writer lock (fcntl.flock)
      manifest.json               the committed state
      frames.parquet  ...         symbolic links to the current tables, for people and other tools
      gen-0001/                   a generation: one conversion (a new one per overwrite)
        parts/<part>/             one published part
          part.json               frame ids, counts, arrays, sha256 of every file of the part
          frames.parquet  calibration.parquet  objects.parquet
          zarr/                   zarr v3 group: image, points/{values,offsets}, ..., labels/<set>/...
        tables/000003/            the tables of commit 3: frames, calibration, objects (.parquet)

Version policy: ``SCHEMA_VERSION`` counts layout changes an older reader would misread (a renamed or
re-typed column or array, another folder layout). Adding an optional column or array does not change it.
A reader refuses a newer version (upgrade occdata) and any version it does not know; there is one version.
"""

from __future__ import annotations

import copy
import getpass
import hashlib
import json
import os
import platform
import re
import socket
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from occdata.errors import StoreError
from occdata.store.atomic import atomic_write_bytes, file_digest

SCHEMA_VERSION = 1
SUPPORTED_VERSIONS = (1,)
FORMAT = "occdata-store"
MANIFEST_NAME = "manifest.json"
PART_JSON = "part.json"
LABEL_JSON = "label.json"
ZARR_DIR = "zarr"
TABLE_FILES = {"frames": "frames.parquet", "calibration": "calibration.parquet", "objects": "objects.parquet"}
_GEN_RE = re.compile(r"^gen-(\d{4,})$")
PART_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,199}$")
LABEL_SET_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,99}$")
CHECKSUM_KEY = "manifest_sha256"
_CHECKSUM_PLACEHOLDER = "0" * 64
# the checksum's entry as the writer renders it: a top-level key (one space of indentation; JSON strings hold
# no raw newline, so nothing else of the file can look like this)
_CHECKSUM_RE = re.compile(rb'\n "manifest_sha256": "([0-9a-f]{64})"')
REQUIRED_KEYS = (
    "dataset",
    "generation",
    "commit",
    "n_frames",
    "parts",
    "tables",
    "arrays",
    "label_sets",
    "default_label_set",
)


def generation_name(number: int) -> str:
    """``gen-0001`` for 1."""
    return f"gen-{number:04d}"


def generation_number(name: str) -> int | None:
    """1 for ``gen-0001``; None for other names."""
    m = _GEN_RE.match(name)
    return int(m.group(1)) if m else None


def generations(root: Path) -> list[int]:
    """Numbers of the generation folders present in a store, ascending."""
    if not root.is_dir():
        return []
    return sorted(n for p in root.iterdir() if p.is_dir() and (n := generation_number(p.name)) is not None)


def check_part_name(name: str) -> str:
    """Check a part name (letters, digits, ``_ . -``; not starting with . or -; at most 200 characters).

    Raises
    ------
    StoreError
        The name cannot be a part folder's name.
    """
    if not isinstance(name, str) or not PART_NAME_RE.match(name):
        raise StoreError(
            f"{name!r} is not a valid part name: use 1-200 letters, digits, '_', '.', '-', not starting with '.' or '-'"
        )
    return name


def check_label_set_name(name: str) -> str:
    """Check a label set name (letters, digits, ``_ . -``; 1-100 characters; not starting with . or -)."""
    if not isinstance(name, str) or not LABEL_SET_NAME_RE.match(name):
        raise StoreError(f"{name!r} is not a valid label set name: use 1-100 letters, digits, '_', '.', '-'")
    return name


def looks_like_store(root: Path) -> bool:
    """Empty, holding only hidden entries (a lock, leftovers), a manifest, or a generation folder."""
    entries = [p.name for p in root.iterdir()]
    if all(n.startswith(".") for n in entries):
        return True
    return MANIFEST_NAME in entries or any(generation_number(n) is not None for n in entries)


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("occdata")
    except Exception:
        return "unknown"


def creation_info() -> dict:
    """Who wrote a part or a commit, when, with what (recorded in part.json and the manifest)."""
    try:
        user = getpass.getuser()
    except Exception:
        user = ""
    return {
        "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "occdata": _version(),
        "python": platform.python_version(),
        "host": socket.gethostname(),
        "user": user,
        "pid": os.getpid(),
        "argv": list(sys.argv),
    }


def merge_skipped(items: Iterable[Mapping]) -> list[dict]:
    """Skipped-frame records in their first order, each once."""
    seen, out = set(), []
    for s in items:
        key = json.dumps(s, sort_keys=True, default=str)
        if key not in seen:
            seen.add(key)
            out.append(dict(s))
    return out


# ----------------------------------------------------------------------------------------------------------
# New manifests: values made from the previous one, which is never modified


def comparable_array(desc: Mapping) -> dict:
    """What must agree between the parts for an array: kind, dtype, shape (as in the spec) and fill."""
    return {k: desc[k] for k in ("kind", "dtype", "inner_shape", "fill_value")}


def same_in_every_part(what: str, by_part: Mapping[str, dict]) -> dict:
    """The description every part gives of ``what`` (arrays of the store, or of a label set), checked equal.

    Raises
    ------
    StoreError
        Two parts differ (naming both and what each holds).
    """
    first = None
    for name, desc in by_part.items():
        if first is None:
            first = name
        elif desc != by_part[first]:
            raise StoreError(f"{what} has arrays {desc} in part {name!r} but {by_part[first]} in part {first!r}")
    return {} if first is None else by_part[first]


def label_set_files(label_dir: Path, label_json: Mapping, rel: str) -> dict:
    """The manifest's file entries of one part's label set: every file ``label.json`` lists, and itself."""
    files = {rel + k: v for k, v in label_json["files"].items()}
    files[rel + LABEL_JSON] = file_digest(label_dir / LABEL_JSON)
    return files


def label_set_entry(config: Mapping, key: str, arrays: Mapping) -> dict:
    """A label set's entry in the manifest."""
    return {"config": dict(config), "key": key, "arrays": dict(arrays)}


def with_parts(
    previous: Mapping | None,
    *,
    dataset: str,
    generation: str,
    commit: int,
    parts: Sequence[dict],
    tables: Mapping[str, dict],
    splits: Mapping[str, int],
    arrays: Mapping[str, dict],
    label_sets: Mapping[str, dict],
    default_label_set: str,
    skipped: Sequence[dict],
    extra: Mapping | None,
    empty_views: Sequence[dict] = (),
) -> dict:
    """The manifest of commit number ``commit``: the store made of ``parts`` and ``tables``; ``previous`` (the
    committed manifest, or None) gives the creation record when it is of the same generation.

    ``empty_views``: the frames written with no LiDAR point in view (:mod:`occdata.pipeline.empty_views`),
    recorded as ``empty_views`` when there is one (a store without any has no such entry)."""
    same = previous is not None and previous["generation"] == generation
    n_frames = sum(int(p["n_frames"]) for p in parts)
    manifest = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "dataset": dataset,
        "created": (previous.get("created") if same else None) or creation_info(),
        "committed": creation_info(),
        "commit": int(commit),
        "generation": generation,
        "n_frames": n_frames,
        "splits": dict(splits),
        "counts": {
            "frames": n_frames,
            "objects": tables["objects"]["rows"],
            "parts": len(parts),
            "skipped": len(skipped),
        },
        "tables": dict(tables),
        "arrays": dict(arrays),
        "label_sets": dict(sorted(label_sets.items())),
        "default_label_set": default_label_set,
        "parts": copy.deepcopy(list(parts)),
        "skipped": list(skipped),
        "extra": dict(extra or {}),
        "revision": 0,
    }
    if empty_views:
        manifest["empty_views"] = [dict(v) for v in empty_views]
    return manifest


def with_label_set(manifest: Mapping, root: Path, name: str, config: Mapping, key: str) -> dict:
    """``manifest`` with label set ``name`` added from what every non-empty part holds at
    ``zarr/labels/<name>/`` (its ``label.json``: key, arrays, files), a new revision of the same commit.

    Raises
    ------
    StoreError
        A part's set made with another key, or with other arrays than another part's.
    """
    new = copy.deepcopy(dict(manifest))
    by_part: dict[str, dict] = {}
    rel = f"{ZARR_DIR}/labels/{name}/"
    for part in new["parts"]:
        if not part["n_frames"]:
            continue
        label_dir = root / part["path"] / ZARR_DIR / "labels" / name
        lj = read_json(label_dir / LABEL_JSON, "label set description")
        if lj.get("key") != key:
            raise StoreError(f"{label_dir}: made with configuration {lj.get('key')}, not {key}")
        by_part[part["name"]] = {a: comparable_array(d) for a, d in lj["arrays"].items()}
        part["files"].update(label_set_files(label_dir, lj, rel))
    arrays = same_in_every_part(f"label set {name!r}", by_part)
    new["label_sets"][name] = label_set_entry(config, key, arrays)
    new["label_sets"] = dict(sorted(new["label_sets"].items()))
    new["revision"] = int(manifest.get("revision", 0)) + 1
    return new


def read_manifest(root: str | Path) -> dict:
    """Read and check a store's manifest.

    Raises
    ------
    StoreError
        No such folder, no manifest (never committed, or not a store), unreadable JSON, another format, a
        newer or unknown schema version, bytes that do not match the manifest's own checksum, or missing
        entries — in a sentence naming the path and versions.
    """
    root = Path(root)
    path = root / MANIFEST_NAME
    if not root.exists():
        raise StoreError(f"no store at {root}: the folder does not exist")
    if not root.is_dir():
        raise StoreError(f"no store at {root}: it is a file, not a store folder")
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        if generations(root):
            raise StoreError(
                f"{root} has no {MANIFEST_NAME}: a conversion started writing it but never committed; "
                "run the conversion again to resume it"
            ) from None
        raise StoreError(f"{root} is not a store: it has no {MANIFEST_NAME}") from None
    return parse_manifest(text, path)


def parse_manifest(text: bytes, path: str | Path) -> dict:
    """Parse and check the bytes of a manifest (what :func:`read_manifest` does once it has read them).

    Raises
    ------
    StoreError
        Not valid JSON, another format, a newer or unknown schema version, bytes that do not match the
        manifest's own checksum, or missing entries — in a sentence naming ``path``.
    """
    try:
        manifest = json.loads(text)
    except ValueError as e:
        raise StoreError(f"{path} is corrupt: not valid JSON ({e})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        got = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise StoreError(f"{path} is not an occdata store manifest (format {got!r}, expected {FORMAT!r})")
    check_version(manifest.get("schema_version"), path)
    check_checksum(text, manifest, path)
    missing = [k for k in REQUIRED_KEYS if k not in manifest]
    if missing:
        raise StoreError(f"{path} is incomplete: it lacks {', '.join(missing)} (schema version 1 requires them)")
    return manifest


def check_version(version, where: str | Path) -> int:
    """Refuse any schema version but the ones this occdata reads.

    Raises
    ------
    StoreError
        A missing, non-integer, newer or unknown version.
    """
    supported = ", ".join(str(v) for v in SUPPORTED_VERSIONS)
    if isinstance(version, bool) or not isinstance(version, int):
        raise StoreError(
            f"{where}: unknown store schema version {version!r}; this occdata reads schema version {supported}"
        )
    if version > SCHEMA_VERSION:
        raise StoreError(
            f"{where} was written with store schema version {version}, newer than this occdata reads "
            f"(version {SCHEMA_VERSION}): upgrade occdata to read it"
        )
    if version not in SUPPORTED_VERSIONS:
        raise StoreError(
            f"{where}: store schema version {version} is not supported (this occdata reads version "
            f"{supported}); "
            "convert the dataset again"
        )
    return version


def check_layout(root: str | Path, manifest: dict) -> None:
    """Check that the folders and table files a manifest names exist.

    Raises
    ------
    StoreError
        Naming the first missing path: the store was moved in pieces, or damaged.
    """
    root = Path(root)
    gen = root / manifest["generation"]
    if not gen.is_dir():
        raise StoreError(f"{root}: wrong layout: the generation folder {gen.name} named by the manifest is missing")
    for part in manifest["parts"]:
        p = root / part["path"]
        if not (p / PART_JSON).is_file() or not (p / ZARR_DIR).is_dir():
            raise StoreError(f"{root}: wrong layout: part {part['name']!r} is missing or incomplete at {p}")
    for name in TABLE_FILES:
        info = manifest["tables"].get(name)
        if info is None:
            raise StoreError(f"{root}: wrong layout: the manifest names no {name} table")
        if not (root / info["path"]).is_file():
            raise StoreError(f"{root}: wrong layout: the {name} table {info['path']} is missing")


def render_manifest(manifest: dict) -> bytes:
    """The bytes of ``manifest.json`` for ``manifest``, sealed with its own checksum.

    Indented, key-sorted JSON (UTF-8, ASCII-escaped, final newline) whose top-level ``manifest_sha256`` is
    the sha256 of these very bytes with that value written as 64 zeros. The checksum covers the file byte
    for byte, not a re-rendering of what it parses to, so a change that parses to the same values (``1e-05``
    written ``1E-05``, other whitespace) is found too. Sets ``manifest["manifest_sha256"]``, so that the dict
    is what a reader of the file gets.
    """
    manifest[CHECKSUM_KEY] = _CHECKSUM_PLACEHOLDER
    text = (json.dumps(manifest, indent=1, sort_keys=True, allow_nan=False) + "\n").encode("ascii")
    placeholder = f'\n "{CHECKSUM_KEY}": "{_CHECKSUM_PLACEHOLDER}"'.encode()
    if text.count(placeholder) != 1:  # pragma: no cover - sort_keys and indent=1 place it so
        raise StoreError(f"cannot seal the manifest: its {CHECKSUM_KEY} entry is not a top-level key")
    digest = hashlib.sha256(text).hexdigest()
    manifest[CHECKSUM_KEY] = digest
    return text.replace(placeholder, f'\n "{CHECKSUM_KEY}": "{digest}"'.encode())


def check_checksum(text: bytes, manifest: dict, path: str | Path) -> None:
    """Check that the bytes of a manifest are the ones its writer sealed (see :func:`render_manifest`).

    Raises
    ------
    StoreError
        No checksum entry (damaged, or written by hand or by an occdata before manifests carried one), more
        than one, or a checksum that does not match: naming the file.
    """
    found = _CHECKSUM_RE.findall(text)
    if len(found) != 1 or manifest.get(CHECKSUM_KEY) != found[0].decode():
        what = "no" if not found else "more than one" if len(found) > 1 else "an unreadable"
        raise StoreError(
            f"{path} is corrupt: it has {what} {CHECKSUM_KEY} entry of its own checksum (a damaged file, or "
            "one written by hand or by an older occdata: convert the dataset again)"
        )
    sealed = _CHECKSUM_RE.sub(f'\n "{CHECKSUM_KEY}": "{_CHECKSUM_PLACEHOLDER}"'.encode(), text)
    digest = hashlib.sha256(sealed).hexdigest()
    if digest != found[0].decode():
        raise StoreError(
            f"{path} is corrupt: its content does not match its own checksum ({CHECKSUM_KEY} "
            f"{found[0].decode()[:12]}..., content {digest[:12]}...): it was changed after it was written"
        )


def write_manifest(root: str | Path, manifest: dict, durable: bool = True) -> None:
    """Replace ``STORE/manifest.json`` atomically (temporary file, fsync, ``os.replace``, fsync), sealed with
    its own checksum (:func:`render_manifest`; ``manifest`` gets its ``manifest_sha256``)."""
    atomic_write_bytes(Path(root) / MANIFEST_NAME, render_manifest(manifest), durable=durable)


def read_json(path: Path, what: str) -> dict:
    """Read a JSON file of the store (part.json, label.json).

    Raises
    ------
    StoreError
        Missing or unreadable.
    """
    try:
        return json.loads(path.read_bytes())
    except FileNotFoundError:
        raise StoreError(f"{path}: the {what} is missing") from None
    except ValueError as e:
        raise StoreError(f"{path}: the {what} is corrupt ({e})") from None
