"""``occdata verify STORE`` on a store converted from the shipped real KITTI sample, damaged on purpose.

- Intact: exits 0. (The CLI's ``main`` runs in this process, its return value being the exit status; one
  damaged store is checked through a real subprocess too.)
- One byte flipped (XOR 0xff) in each file of the store, of every kind (each array's shard of every part, and
  the arrays' zarr.json; the part tables and the committed tables; part.json; manifest.json), at the middle
  and at a seeded random offset: exits 1 and names the file.
- Every shard file (each array of each part) truncated to half, emptied, deleted: exits 1 and names it. The
  same for one file of each other kind (tables, part.json, zarr.json, manifest.json; a deleted part.json is
  named by its part's folder).
- Strict xfails for what it misses: manifest.json carries no checksum of its own, so a single-bit flip that
  keeps it valid JSON either passes unnoticed (the label configuration, the dataset, the default label set,
  a part's name, a fill value) or crashes verify with a traceback instead of a report.
"""

from __future__ import annotations

import contextlib
import io
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from occdata.cli.main import main
from occdata.store import Store


@pytest.fixture(scope="module")
def store(kitti_root, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("verify") / "real"
    assert main(["convert", "kitti", str(kitti_root), str(root), "--no-progress"]) == 0
    s = Store(root)
    assert len(s) == 5 and len(s.parts) == 3
    return root


def _verify(root: Path) -> tuple[int, str]:
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = main(["verify", str(root), "--no-progress"])
    return rc, err.getvalue()


def _files(root: Path) -> list[Path]:
    """Every regular file of the store but the lock (the top-level table names are symbolic links)."""
    return sorted(
        p.relative_to(root) for p in root.rglob("*") if p.is_file() and not p.is_symlink() and p.name != ".lock"
    )


def _kind(rel: Path) -> str:
    s = rel.as_posix()
    if s == "manifest.json":
        return "manifest"
    if rel.name == "part.json":
        return "part.json"
    if "/tables/" in s:
        return f"committed table {rel.name}"
    if rel.suffix == ".parquet":
        return f"part table {rel.name}"
    if rel.name == "zarr.json":
        return "zarr metadata"
    array = s.split("/zarr/", 1)[1].split("/c/", 1)[0]
    return f"shard of {array}"


@contextlib.contextmanager
def _damaged(path: Path, how: str, offset: int | None = None):
    """Damage one file, restore it afterwards."""
    data = path.read_bytes()
    try:
        if how == "flip":
            b = bytearray(data)
            b[offset] ^= 0xFF
            path.write_bytes(bytes(b))
        elif how == "truncate":
            path.write_bytes(data[: len(data) // 2])
        elif how == "empty":
            path.write_bytes(b"")
        elif how == "delete":
            path.unlink()
        yield
    finally:
        path.write_bytes(data)


def _names(err: str, root: Path, rel: Path) -> bool:
    return str(root / rel) in err or rel.as_posix() in err


def test_an_intact_store_verifies(store):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["verify", str(store), "--no-progress"]) == 0  # the exit status of `occdata verify`
    assert "verified, no problem found" in out.getvalue()


def test_every_kind_of_file_is_covered(store):
    kinds = {_kind(rel) for rel in _files(store)}
    arrays = set(Store(store).arrays) - {"points"} | {"points/values", "points/offsets"}
    assert {f"shard of {a}" for a in arrays} <= kinds
    assert {"manifest", "part.json", "zarr metadata"} <= kinds
    for t in ("frames", "calibration", "objects"):
        assert {f"committed table {t}.parquet", f"part table {t}.parquet"} <= kinds


def test_a_flipped_byte_in_any_file_is_found_and_named(store):
    rng = random.Random(2024)
    missed, cases = [], 0
    for rel in _files(store):
        path = store / rel
        size = path.stat().st_size
        for offset in sorted({size // 2, rng.randrange(size)}):
            with _damaged(path, "flip", offset):
                rc, err = _verify(store)
            cases += 1
            if rc != 1 or not _names(err, store, rel):
                missed.append((_kind(rel), rel.as_posix(), offset, rc, err[-300:]))
    assert _verify(store) == (0, "")  # restored
    assert not missed, missed
    print(f"verify: {cases} single-byte flips in {len(_files(store))} files, all found and named")


def _representatives(root: Path) -> list[Path]:
    """Every shard file (all arrays, all parts), and the first file of each other kind."""
    shards = [rel for rel in _files(root) if _kind(rel).startswith("shard of ")]
    others: dict[str, Path] = {}
    for rel in _files(root):
        others.setdefault(_kind(rel), rel)
    return shards + [rel for kind, rel in sorted(others.items()) if not kind.startswith("shard of ")]


@pytest.mark.parametrize("how", ["truncate", "empty", "delete"])
def test_a_truncated_emptied_or_deleted_file_is_found_and_named(store, how):
    missed = []
    for rel in _representatives(store):
        path = store / rel
        with _damaged(path, how):
            rc, err = _verify(store)
        ok = _names(err, store, rel) or (how == "delete" and rel.name == "part.json" and _names(err, store, rel.parent))
        if rc != 1 or not ok:
            missed.append((_kind(rel), rel.as_posix(), rc, err[-300:]))
    assert _verify(store) == (0, "")
    assert not missed, missed


def test_a_damaged_shard_fails_the_real_command(store, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(store, copy, symlinks=True)
    shard = next(p for p in sorted(copy.glob("gen-*/parts/*/zarr/image/c/**/*")) if p.is_file())
    b = bytearray(shard.read_bytes())
    b[len(b) // 3] ^= 0xFF
    shard.write_bytes(bytes(b))
    r = subprocess.run(
        [sys.executable, "-m", "occdata", "verify", str(copy), "--no-progress"], capture_output=True, text=True
    )
    assert r.returncode == 1
    assert str(shard) in r.stderr and "sha256 differs" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


# ----------------------------------------------------------------------------------------------------------
# manifest.json: single-bit flips that keep it valid JSON


def _bit_flip_at(store: Path, needle: str, index_in_needle: int, occurrence: int = 0) -> tuple[bytes, bytes]:
    """The manifest with bit 0 of one character flipped: character ``index_in_needle`` of the
    ``occurrence``-th occurrence of ``needle``. Returns (original, damaged)."""
    data = (store / "manifest.json").read_bytes()
    pos = -1
    for _ in range(occurrence + 1):
        pos = data.index(needle.encode(), pos + 1)
    b = bytearray(data)
    b[pos + index_in_needle] ^= 0x01
    return data, bytes(b)


SILENT_FLIPS = {
    # what the flip changes: (needle, index of the flipped character)
    "the label set's depth_max 46.8 -> 56.8": ('"depth_max": 46.8', 13),
    "the dataset 'kitti' -> 'kitth'": ('"dataset": "kitti"', 16),
    "the default label set 'default' -> 'eefault'": ('"default_label_set": "default"', 22),
    "the first part's name 'test-0000' -> 'test-0010'": ('"name": "test-0000"', 16),
    "the image's fill_value key 'fill_value' -> 'fill_v`lue'": ('"fill_value": 0', 7),
}


@pytest.mark.xfail(
    strict=True,
    reason="BUG: manifest.json carries no checksum of its own and verify_store does not cross-check these "
    "entries, so a single-bit flip that keeps it valid JSON passes `occdata verify` with exit 0 (about 16 % of "
    "single-bit flips of the real sample's manifest: 277 of 1740 sampled), here one that changes what readers "
    "use (label configuration, dataset, default label set, part name, fill value).",
)
@pytest.mark.parametrize("what", sorted(SILENT_FLIPS))
def test_verify_finds_a_bit_flip_in_the_manifest(store, what):
    needle, k = SILENT_FLIPS[what]
    original, damaged = _bit_flip_at(store, needle, k)
    assert damaged.decode() != original.decode()
    try:
        (store / "manifest.json").write_bytes(damaged)
        rc, err = _verify(store)
    finally:
        (store / "manifest.json").write_bytes(original)
    assert rc == 1 and "manifest.json" in err, f"{what}: verify exit {rc}, {err!r}"


CRASHING_FLIPS = {
    "a part file's 'sha256' key -> 'rha256'": ('"sha256"', 1, KeyError),
    "the image's dtype 'u1' -> 'u0'": ('"dtype": "u1"', 11, TypeError),
    "the label set's bins key 'num_bins' -> 'ntm_bins'": ('"num_bins"', 2, ValueError),
    "a part's 'frame_start' key -> 'frame_suart'": ('"frame_start"', 8, KeyError),
}


@pytest.mark.parametrize("what", sorted(CRASHING_FLIPS))
def test_verify_reports_a_malformed_manifest_instead_of_crashing(store, what):
    needle, k, _exc = CRASHING_FLIPS[what]
    original, damaged = _bit_flip_at(store, needle, k)
    try:
        (store / "manifest.json").write_bytes(damaged)
        rc, err = _verify(store)
    finally:
        (store / "manifest.json").write_bytes(original)
    assert rc == 1 and "manifest.json" in err, f"{what}: verify exit {rc}, {err!r}"
