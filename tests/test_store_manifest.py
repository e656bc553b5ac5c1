"""The manifest (occdata.store.manifest): missing, corrupt, other-format and other-version manifests refused; a
wrong layout refused; the checksums recorded of every file, and checked."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from occdata.errors import StoreError
from occdata.store import SCHEMA_VERSION, Store, StoreWriter


def _edit_manifest(root: Path, **changes) -> None:
    m = json.loads((root / "manifest.json").read_text())
    m.update(changes)
    (root / "manifest.json").write_text(json.dumps(m))


def test_manifest_refused(tmp_path, store_root):
    with pytest.raises(StoreError, match="does not exist"):
        Store(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(StoreError, match=r"empty is not a store: it has no manifest\.json"):
        Store(tmp_path / "empty")
    assert SCHEMA_VERSION == 1
    _edit_manifest(store_root, schema_version=2)
    with pytest.raises(StoreError, match=r"manifest\.json was written with store schema version 2, newer .*version 1"):
        Store(store_root)
    _edit_manifest(store_root, schema_version="1.0")
    with pytest.raises(StoreError, match=r"unknown store schema version '1\.0'.*version 1"):
        Store(store_root)
    _edit_manifest(store_root, schema_version=0)
    with pytest.raises(StoreError, match="version 0 is not supported"):
        Store(store_root)
    with pytest.raises(StoreError, match="version 0 is not supported"):
        StoreWriter(store_root, "kitti")  # a writer refuses it too
    _edit_manifest(store_root, schema_version=1, format="something-else")
    with pytest.raises(StoreError, match="not an occdata store manifest"):
        Store(store_root)
    (store_root / "manifest.json").write_text("{not json")
    with pytest.raises(StoreError, match="corrupt"):
        Store(store_root)


def test_wrong_layout_refused(store_root):

    shutil.rmtree(store_root / "gen-0001" / "parts" / "val-0000")
    with pytest.raises(StoreError, match="wrong layout: part 'val-0000' is missing"):
        Store(store_root)


def test_checksums_recorded(store_root):
    s = Store(store_root)
    assert s.verify_files() == []
    for part in s.manifest["parts"]:
        base = store_root / part["path"]
        on_disk = {p.relative_to(base).as_posix() for p in base.rglob("*") if p.is_file()}
        assert set(part["files"]) == on_disk  # every file of the part, part.json included
        info = json.loads((base / "part.json").read_text())
        assert info["frame_ids"] == [
            f"{k:06d}" for k in range(part["frame_start"], part["frame_start"] + part["n_frames"])
        ]
        assert info["counts"]["frames"] == part["n_frames"]
    for name, t in s.manifest["tables"].items():
        assert len(t["sha256"]) == 64 and t["rows"] == getattr(s, name).num_rows
    shard = next((store_root / s.manifest["parts"][0]["path"] / "zarr" / "image" / "c").rglob("0"))
    while shard.is_dir():
        shard = next(shard.iterdir())
    data = bytearray(shard.read_bytes())
    data[10] ^= 0xFF
    shard.write_bytes(bytes(data))
    assert any("sha256 differs" in p for p in s.verify_files())
