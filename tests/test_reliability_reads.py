"""A reader never serves damaged or missing data as fill values (issue 19, 3): a file the manifest lists that
is absent or of another size is refused by name on the first read of its part, every chunk carries a crc32c
(zarr's codec, so plain zarr checks it too) checked on every read, and a store written before the checksums
still reads. On the real KITTI frames of ../shared/data."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr

from occdata import OccDataset
from occdata.cli.info import describe
from occdata.converters.kitti.convert import convert_kitti
from occdata.errors import StoreError
from occdata.store import Store

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def pristine(kitti_root, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("reads") / "store"
    convert_kitti(kitti_root, root, workers=1, progress=False)
    return root


@pytest.fixture()
def store(pristine, tmp_path) -> Path:
    root = tmp_path / "store"
    shutil.copytree(pristine, root, symlinks=True)
    return root


def _part_file(root: Path, part: str, rel: str) -> Path:
    s = Store(root)
    return root / s.manifest["parts"][s.parts.index(part)]["path"] / rel


SHARDS = {  # the three: the train part's image shard, a points shard, the voxel-grid shard
    "image": "zarr/image/c/0/0/0/0",
    "points": "zarr/points/values/c/0/0",
    "voxel_occupancy": "zarr/labels/default/voxel_occupancy/c/0/0/0/0",
}
FIELDS = {"image": "image", "points": "points", "voxel_occupancy": "voxel_occupancy"}


@pytest.mark.parametrize("array", sorted(SHARDS))
@pytest.mark.parametrize("how", ["deleted", "truncated"])
def test_a_missing_or_cut_file_is_refused_by_name(store, array, how):
    path = _part_file(store, "train-0000", SHARDS[array])
    if how == "deleted":
        path.unlink()
    else:
        path.write_bytes(path.read_bytes()[:-100])
    ds = OccDataset(store, split="train", fields=(FIELDS[array],))
    with pytest.raises(StoreError) as e:
        ds[0]
    message = str(e.value)
    assert str(path) in message and "occdata verify" in message
    assert ("missing" in message) if how == "deleted" else ("the manifest says" in message)
    # other parts still read: the check is of the part that lost the file
    OccDataset(store, split="val", fields=(FIELDS[array],))[0]


def test_any_file_of_a_part_is_checked_before_its_first_read(store):
    """A file that no requested field reads (here the depth index) still makes the part refuse: the store is
    incomplete, and training on the rest would hide it."""
    path = _part_file(store, "train-0000", "zarr/labels/default/depth_index/c/0/0/0")
    path.unlink()
    with pytest.raises(StoreError, match="missing"):
        OccDataset(store, split="train", fields=("image",))[0]


def test_a_missing_or_cut_table_is_refused_at_opening(store):
    path = store / Store(store).manifest["tables"]["frames"]["path"]
    path.write_bytes(path.read_bytes()[:-1])
    with pytest.raises(StoreError, match="frames.parquet: .* bytes, the manifest says .*occdata verify"):
        Store(store)
    path.unlink()
    with pytest.raises(StoreError, match="frames.parquet is missing"):
        Store(store)


def _chunk_spans(path: Path, n_chunks: int) -> list[tuple[int, int]]:
    """(offset, nbytes) of each chunk of a shard file (its index at the end: n (offset, nbytes) + crc32c)."""
    raw = path.read_bytes()
    index = np.frombuffer(raw[-(16 * n_chunks + 4) : -4], dtype="<u8").reshape(n_chunks, 2)
    return [(int(o), int(n)) for o, n in index]


@pytest.mark.parametrize("array", sorted(SHARDS))
def test_every_flipped_byte_of_a_chunk_is_refused_naming_file_array_and_frame(store, array):
    """Seeded flips over every chunk of the shard (the chunks' bytes, their checksums, the index): each read
    of the damaged frame is refused; before, a flip in the image gave another image without a word."""
    s = Store(store)
    rows = np.flatnonzero(s.column("part") == "train-0000")
    path = _part_file(store, "train-0000", SHARDS[array])
    name = array if array != "voxel_occupancy" else "labels/default/voxel_occupancy"
    original = path.read_bytes()
    rng = np.random.default_rng(19)
    positions = rng.integers(0, len(original), 40)
    for pos in positions:
        damaged = bytearray(original)
        damaged[pos] ^= 1 << int(rng.integers(0, 8))
        path.write_bytes(bytes(damaged))
        fresh = Store(store)  # a new reader: the shard index is not cached
        errors = []
        for row in rows:
            try:
                fresh.read(int(row), name)
            except StoreError as e:
                errors.append(str(e))
        assert errors, f"flip at byte {pos} of {path} read without an error"
        for message in errors:
            assert str(path) in message and repr(name) in message and "frame '" in message
    path.write_bytes(original)


def test_plain_zarr_checks_the_chunks_too(store):
    """The checksum is zarr's own crc32c codec at the end of the chunk chain: zarr-python refuses the flip."""
    path = _part_file(store, "train-0000", SHARDS["image"])
    array_dir = path.parents[4]
    a = zarr.open_array(zarr.storage.LocalStore(array_dir, read_only=True), mode="r")
    inner = [c.to_dict()["name"] for c in a.metadata.codecs[0].codecs]
    assert inner[-1] == "crc32c"
    first = a[0]
    offset, nbytes = _chunk_spans(path, a.shape[0])[0]
    damaged = bytearray(path.read_bytes())
    damaged[offset + nbytes // 2] ^= 0x10
    path.write_bytes(bytes(damaged))
    a = zarr.open_array(zarr.storage.LocalStore(array_dir, read_only=True), mode="r")
    with pytest.raises(ValueError, match="checksum"):
        a[0]
    assert first.any()


def test_a_store_written_before_the_checksums_still_reads(tmp_path):
    """tests/data/store_before_chunk_checksums (written by commit 6c796c7) reads without a check, its arrays
    equal to today's conversion of the same frame (tests/data/kitti_tiny)."""
    old = tmp_path / "old"
    shutil.copytree(DATA / "store_before_chunk_checksums", old, symlinks=True)
    new = tmp_path / "new"
    convert_kitti(DATA / "kitti_tiny", new, workers=1, progress=False)
    a, b = Store(old), Store(new)
    old_chain = (old / a.manifest["parts"][0]["path"] / "zarr" / "image" / "zarr.json").read_text()
    assert "crc32c" in old_chain  # the shard index had it already ...
    assert old_chain.count("crc32c") == 1  # ... the chunks did not
    assert a.arrays == b.arrays and len(a) == len(b) == 1
    for name in a.arrays:
        np.testing.assert_array_equal(a.read(0, name), b.read(0, name), err_msg=name)
    sample = OccDataset(old, split="train")[0]
    assert sample["image"].shape == (3, 96, 256)
    # and info says so, where a new store says nothing
    assert not a.chunk_checksums and b.chunk_checksums
    assert "checksums  none in the chunks" in describe(a) and "checksums" not in describe(b)
