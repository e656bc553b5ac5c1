"""A content hash of a committed store: what a reader can see, independent of how it was written.

``store_hash(root)`` digests, through :class:`occdata.store.Store` (so only what the committed manifest names):

- the stable part of the manifest (dataset, frame count, splits, counts, array descriptions, label sets and
  their configurations, default label set, part names with their frame ranges, skipped frames, extra);
  not ``created`` / ``committed`` (who and when), ``commit``, ``generation``, ``revision`` (how many
  attempts it took), ``manifest_sha256`` (the file's checksum, times included) nor the per-part file
  digests (part.json records its writer's pid and time);
- every row of every table (frames, calibration, objects), column by column, schema included; volatile
  columns (:data:`VOLATILE_COLUMNS`) are left out;
- every array of every frame, in frame order, array names sorted: name, dtype, true shape and bytes
  (``crop=True``) and the padded shape (``crop=False``).

Two stores with the same hash serve exactly the same bytes to every reader. ``store_digests`` returns the
per-component digests, so a failing comparison can say what differs.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pyarrow as pa

from occdata.store import Store

VOLATILE_MANIFEST_KEYS = ("created", "committed", "commit", "generation", "revision", "manifest_sha256")
"""Manifest entries that record how and when, not what (``manifest_sha256``: the checksum of the file, which
holds the times)."""

VOLATILE_COLUMNS: dict[str, tuple[str, ...]] = {"frames": (), "calibration": (), "objects": ()}
"""Table columns left out of the hash (creation times and the like): none in schema version 1."""


def _json_digest(obj) -> str:
    text = json.dumps(obj, sort_keys=True, default=repr, allow_nan=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _stable_manifest(m: dict, portable: bool = False) -> dict:
    out = {k: v for k, v in m.items() if k not in VOLATILE_MANIFEST_KEYS and k != "parts"}
    if portable:  # the source's absolute path differs from one temporary folder to the next
        out["extra"] = {k: v for k, v in out.get("extra", {}).items() if k != "source"}
    out["parts"] = [{"name": p["name"], "frame_start": p["frame_start"], "n_frames": p["n_frames"]} for p in m["parts"]]
    out.pop("tables", None)  # paths and file sha256 of the commit; the rows are hashed below
    return out


def _table_digest(table: pa.Table, skip: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    for name in table.column_names:
        if name in skip:
            continue
        col = table.column(name)
        h.update(f"{name}:{col.type}:{len(col)}\n".encode())
        for value in col.to_pylist():
            h.update(repr(value).encode())
            h.update(b"\x00")
    return h.hexdigest()


def _array_update(h, name: str, a: np.ndarray, padded_shape: tuple[int, ...]) -> None:
    a = np.ascontiguousarray(a)
    h.update(f"{name}|{a.dtype.str}|{a.shape}|{tuple(padded_shape)}\n".encode())
    h.update(a.tobytes())


def store_digests(root: str | Path, portable: bool = False) -> dict[str, str]:
    """Per-component sha256: ``manifest``, ``table/<name>``, ``array/<name>`` (over all frames, in order).

    ``portable`` leaves the source folder's path (``extra.source``) out, so that stores converted from copies
    of one source in different folders compare equal.
    """
    s = Store(root)
    out = {"manifest": _json_digest(_stable_manifest(s.manifest, portable))}
    for tname, table in (("frames", s.frames), ("calibration", s.calibration), ("objects", s.objects)):
        out[f"table/{tname}"] = _table_digest(table, VOLATILE_COLUMNS.get(tname, ()))
    hashes = {name: hashlib.sha256() for name in s.arrays}
    for i in range(len(s)):
        for name in s.arrays:
            a = s.read(i, name)
            padded = s.read(i, name, crop=False).shape
            _array_update(hashes[name], f"{i}/{name}", a, padded)
    for name, h in hashes.items():
        out[f"array/{name}"] = h.hexdigest()
    if portable:  # the encoded bytes too: the same codecs wrote the same chunk files
        chunks = sorted(
            (p["name"], rel, d["sha256"])
            for p in s.manifest["parts"]
            for rel, d in p["files"].items()
            if rel.startswith("zarr/") and not rel.endswith(".json")
        )
        out["chunk_files"] = _json_digest(chunks)
    out["frames"] = str(len(s))
    return out


def store_hash(root: str | Path) -> str:
    """One sha256 over :func:`store_digests`."""
    return _json_digest(store_digests(root))


def diff_digests(a: dict[str, str], b: dict[str, str]) -> list[str]:
    """The components whose digests differ (or exist in one only)."""
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
