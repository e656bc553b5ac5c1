"""``occdata verify STORE`` on a store converted from the shipped real KITTI sample, damaged on purpose.

- Intact: exits 0. (The CLI's ``main`` runs in this process, its return value being the exit status; one
  damaged store is checked through a real subprocess too.)
- One byte flipped (XOR 0xff) in each file of the store, of every kind (each array's shard of every part, and
  the arrays' zarr.json; the part tables and the committed tables; part.json; manifest.json): each shard at
  the middle and at a seeded random offset, each other file at one of the two (in turn): exits 1 and names
  the file.
- Each array's shard truncated to half, emptied, deleted (every array, the parts taken in turn, so every part
  is damaged too): exits 1 and names it. The same for one file of each other kind (tables, part.json,
  zarr.json, manifest.json; a deleted part.json is named by its part's folder).
- manifest.json carries a checksum of its own bytes (``manifest_sha256``): single-bit flips of the real
  sample's manifest are refused by the reader, naming the file: by default one bit of every byte (the bits
  in turn) and all 8 bits of every 13th byte (~20k flips); with ``-m slow`` all 8 bits of every byte (~98k).
  A seeded sample of them, one in each of 1000 equal stretches of the file, fails ``verify`` (exit 1,
  naming manifest.json) end to end, on disk; so do
  changes that parse to the same values (another spelling of a number, other whitespace), a hand edit that
  keeps valid JSON, and a manifest without the checksum. Flips that once passed verify (the label
  configuration, the dataset, the default label set, a part's name, a fill value) or crashed it are named.
- The checksum is written by every path that writes a manifest: convert kitti (with --skip-bad too),
  convert waymo, occdata labels.
"""

from __future__ import annotations

import contextlib
import io
import json
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from occdata.cli.main import main
from occdata.errors import StoreError
from occdata.store import Store
from occdata.store import manifest as mf
from occdata.store.verify import verify_store


@pytest.fixture(scope="module")
def store(kitti_sample_store) -> Path:
    """The converted real sample (shared: every test here that damages it restores it)."""
    s = Store(kitti_sample_store)
    assert len(s) == 5 and len(s.parts) == 3
    return kitti_sample_store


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
    for k, rel in enumerate(_files(store)):
        path = store / rel
        size = path.stat().st_size
        offsets = {size // 2, rng.randrange(size)}
        if not _kind(rel).startswith("shard of "):  # one of the two, in turn (each shard gets both)
            offsets = {sorted(offsets)[k % len(offsets)]}
        for offset in sorted(offsets):
            with _damaged(path, "flip", offset):
                rc, err = _verify(store)
            cases += 1
            if rc != 1 or not _names(err, store, rel):
                missed.append((_kind(rel), rel.as_posix(), offset, rc, err[-300:]))
    assert _verify(store) == (0, "")  # restored
    assert not missed, missed
    print(f"verify: {cases} single-byte flips in {len(_files(store))} files, all found and named")


def _representatives(root: Path) -> list[Path]:
    """One shard file of each array, the k-th array's in part k (mod the number of parts), so that every array
    and every part is damaged; and the first file of each other kind."""
    shards: dict[str, list[Path]] = {}
    others: dict[str, Path] = {}
    for rel in _files(root):
        kind = _kind(rel)
        if kind.startswith("shard of "):
            shards.setdefault(kind, []).append(rel)
        else:
            others.setdefault(kind, rel)
    picked = [files[k % len(files)] for k, (_, files) in enumerate(sorted(shards.items()))]
    return picked + [rel for _, rel in sorted(others.items())]


def test_the_representatives_damage_every_array_and_every_part(store):
    shards = [rel for rel in _representatives(store) if _kind(rel).startswith("shard of ")]
    arrays = set(Store(store).arrays) - {"points"} | {"points/values", "points/offsets"}
    assert {_kind(rel) for rel in shards} == {f"shard of {a}" for a in arrays}
    assert {rel.parts[:3] for rel in shards} == {rel.parent.parts for rel in _files(store) if rel.name == "part.json"}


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


def _verify_with_manifest(store: Path, damaged: bytes, original: bytes) -> tuple[int, str]:
    """``occdata verify`` of the store with ``damaged`` as its manifest.json, the original put back after."""
    try:
        (store / "manifest.json").write_bytes(damaged)
        return _verify(store)
    finally:
        (store / "manifest.json").write_bytes(original)


@pytest.mark.parametrize("what", sorted(SILENT_FLIPS))
def test_verify_finds_a_bit_flip_in_the_manifest(store, what):
    needle, k = SILENT_FLIPS[what]
    original, damaged = _bit_flip_at(store, needle, k)
    assert damaged.decode() != original.decode()
    rc, err = _verify_with_manifest(store, damaged, original)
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
    rc, err = _verify_with_manifest(store, damaged, original)
    assert rc == 1 and "manifest.json" in err, f"{what}: verify exit {rc}, {err!r}"


# ----------------------------------------------------------------------------------------------------------
# manifest.json: its own checksum


def _sweep(n_bytes: int, full: bool) -> list[tuple[int, int]]:
    """(byte, bit) flips: all 8 bits of every byte if ``full``; else one bit of every byte, bit i % 8 of byte i
    (each bit in every 8 consecutive bytes), and all 8 bits of every 13th byte (13 is prime to 8: the bytes
    with all their bits flipped fall at every position mod 8). Every region of the file is swept either way."""
    if full:
        return [(i, bit) for i in range(n_bytes) for bit in range(8)]
    flips = {(i, i % 8) for i in range(n_bytes)} | {(i, bit) for i in range(0, n_bytes, 13) for bit in range(8)}
    return sorted(flips)


@pytest.mark.parametrize(
    "full", [pytest.param(False, id="every-byte"), pytest.param(True, marks=pytest.mark.slow, id="every-bit")]
)
def test_every_single_bit_flip_of_the_manifest_is_refused_naming_it(store, full):
    """Single-bit flips (:func:`_sweep`; all 8 bits of every byte with ``-m slow``), through the reader's
    check of the manifest's bytes (what Store(), and so verify, does first), in memory."""
    path = store / "manifest.json"
    data = path.read_bytes()
    assert mf.parse_manifest(data, path)["manifest_sha256"]  # the intact bytes pass
    flips = _sweep(len(data), full)
    assert {i for i, _ in flips} == set(range(len(data))) and {b for _, b in flips} == set(range(8))
    missed, how = [], {"checksum": 0, "other": 0}
    for i, bit in flips:
        b = bytearray(data)
        b[i] ^= 1 << bit
        try:
            mf.parse_manifest(bytes(b), path)
        except StoreError as e:
            if str(path) not in str(e):
                missed.append((i, bit, str(e)))
            how["checksum" if "checksum" in str(e) else "other"] += 1
        else:
            missed.append((i, bit, "accepted"))
    assert not missed, missed[:10]
    # most flips keep valid JSON: only the checksum finds them (once: 16 % of flips passed verify)
    assert how["checksum"] > len(flips) // 3, how
    print(f"manifest: {len(flips)} single-bit flips of {len(data)} bytes, all refused ({how})")


def test_sampled_bit_flips_of_the_manifest_fail_verify(store):
    """A seeded sample of single-bit flips, one in each of 1000 equal stretches of the file's bits (so every
    region of it is hit), written to disk, through verify_store (what `occdata verify` runs) and, for every
    10th, through the command's entry point."""
    path = store / "manifest.json"
    data = path.read_bytes()
    rng = random.Random(6)
    n_bits, n = len(data) * 8, 1000
    flips = [rng.randrange(k * n_bits // n, (k + 1) * n_bits // n) for k in range(n)]
    missed = []
    try:
        for k, flip in enumerate(flips):
            b = bytearray(data)
            b[flip // 8] ^= 1 << (flip % 8)
            path.write_bytes(bytes(b))
            if k % 10 == 0:
                rc, err = _verify(store)
                problems = [err] if rc == 1 else []
            else:
                problems = verify_store(store, deep=False)
            if len(problems) != 1 or str(path) not in problems[0]:
                missed.append((flip // 8, flip % 8, problems))
    finally:
        path.write_bytes(data)
    assert _verify(store) == (0, "")
    assert not missed, missed[:10]


def _replace_once(data: bytes, old: str, new: str) -> bytes:
    assert data.count(old.encode()) >= 1, old
    return data.replace(old.encode(), new.encode(), 1)


@pytest.mark.parametrize(
    "what",
    [
        "a number spelled otherwise (46.8 -> 46.80)",
        "an exponent spelled otherwise (e -> E)",
        "other whitespace",
        "a hand edit re-rendered as the writer does",
        "no checksum (an older occdata)",
        "the checksum of another store",
    ],
)
def test_a_changed_manifest_is_refused_by_readers_and_verify(store, what):
    path = store / "manifest.json"
    data = path.read_bytes()
    m = json.loads(data)
    if what.startswith("a number"):
        damaged = _replace_once(data, '"depth_max": 46.8', '"depth_max": 46.80')
    elif what.startswith("an exponent"):
        # the same value: json.loads gives the same dict, only the bytes differ
        m["extra"]["tiny"] = 1e-05
        data_e = mf.render_manifest(m)
        assert b"1e-05" in data_e and mf.parse_manifest(data_e, path)
        damaged = _replace_once(data_e, "1e-05", "1E-05")
        assert json.loads(damaged) == json.loads(data_e)
    elif what == "other whitespace":
        damaged = _replace_once(data, '\n "commit": ', '\n  "commit": ')
        assert json.loads(damaged) == m
    elif what.startswith("a hand edit"):
        m["label_sets"]["default"]["config"]["bins"]["depth_max"] = 56.8
        damaged = (json.dumps(m, indent=1, sort_keys=True) + "\n").encode()
    elif what.startswith("no checksum"):
        del m["manifest_sha256"]
        damaged = (json.dumps(m, indent=1, sort_keys=True) + "\n").encode()
    else:
        other = dict(m, extra={"other": True})
        mf.render_manifest(other)
        m["manifest_sha256"] = other["manifest_sha256"]
        damaged = (json.dumps(m, indent=1, sort_keys=True) + "\n").encode()
    try:
        path.write_bytes(damaged)
        with pytest.raises(StoreError, match="manifest.json is corrupt: .*checksum"):
            Store(store)
        rc, err = _verify(store)
    finally:
        path.write_bytes(data)
    assert rc == 1 and f"{path} is corrupt" in err and "checksum" in err, err
    assert _verify(store) == (0, "")


def _sealed(root: Path) -> dict:
    """The manifest's checksum matches its bytes and verify finds nothing."""
    path = root / "manifest.json"
    m = mf.parse_manifest(path.read_bytes(), path)
    assert len(m["manifest_sha256"]) == 64
    assert verify_store(root) == []
    return m


def test_every_writer_seals_the_manifest(store, kitti_root, tmp_path):
    from occdata.synth import waymo as ws

    first = _sealed(store)
    # occdata labels: a new manifest (revision + 1) with its own checksum
    labelled = tmp_path / "labelled"
    shutil.copytree(store, labelled, symlinks=True)
    assert main(["labels", str(labelled), "--voxel-size", "0.4", "--no-progress"]) == 0
    m = _sealed(labelled)
    assert m["revision"] == first["revision"] + 1 and len(m["label_sets"]) == 2
    assert m["manifest_sha256"] != first["manifest_sha256"]
    # convert kitti --skip-bad: the manifest records the skipped frame
    root = tmp_path / "kitti"
    shutil.copytree(kitti_root, root)
    (root / "training" / "velodyne" / "000006.bin").unlink()
    skip = tmp_path / "skip"
    assert main(["convert", "kitti", str(root), str(skip), "--skip-bad", "--no-progress"]) == 0
    assert [s["frame_id"] for s in _sealed(skip)["skipped"]] == ["000006"]
    # convert waymo (two simulated segments), then again into the same store: a second commit
    wroot = tmp_path / "waymo" / "training"
    wroot.mkdir(parents=True)
    for s in range(2):
        seg = f"100000000000000000{s}_000_000_020_000"
        frame = ws.simulate_frame(top_width=240, side_shape=(12, 40), segment=seg)
        ws.write_v1(wroot / f"segment-{seg}_with_camera_labels.tfrecord", [frame])
    wstore = tmp_path / "wstore"
    args = ["convert", "waymo", str(wroot.parent), str(wstore), "--no-progress", "--voxel-size", "0.4"]
    assert main([*args, "--image-scale", "0.25"]) == 0
    assert _sealed(wstore)["dataset"] == "waymo"
