"""The voxel grid at 2 bits a voxel: packed in the worker, expanded in torch, equal to the int8 grid."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from occdata.dataset import OccDataset
from occdata.labels.packing import pack_voxel_occupancy, packed_size, unpack_voxel_occupancy
from occdata.labels.voxel_grid import mirrored_occupancy
from occdata.transforms import Compose, RandomCropScale, RandomFlip


@pytest.mark.parametrize("shape", [(1, 1, 1), (3, 5, 7), (4, 4, 4), (2, 3, 1), (3, 6, 5), (5, 3, 2), (2, 1, 3)])
def test_round_trip_of_every_state_at_every_position(shape):
    rng = np.random.default_rng(sum(shape))
    grid = rng.integers(-1, 2, size=shape).astype(np.int8)
    packed = pack_voxel_occupancy(grid)
    assert packed.dtype == np.uint8 and packed.shape == (packed_size(shape),) == (-(-grid.size // 4),)
    np.testing.assert_array_equal(unpack_voxel_occupancy(torch.from_numpy(packed), shape).numpy(), grid)
    # the layout written in the module docstring: voxel k at bits 2 (k mod 4) of byte k // 4, UNKNOWN as 3
    # mirror_y packs the grid reversed along Y, in the same pass
    mirrored = unpack_voxel_occupancy(torch.from_numpy(pack_voxel_occupancy(grid, mirror_y=True)), shape).numpy()
    np.testing.assert_array_equal(mirrored, grid[:, ::-1, :])
    codes = {-1: 3, 0: 0, 1: 1}
    flat = grid.reshape(-1)
    for k in range(flat.size):
        assert (int(packed[k // 4]) >> (2 * (k % 4))) & 3 == codes[int(flat[k])]


@pytest.mark.parametrize("shape", [(1, 1, 1), (3, 5, 7), (2, 1, 3), (1, 6, 1), (4, 9, 25), (0, 3, 2), (3, 0, 2)])
def test_the_mirrored_grid_is_numpys_reversed_copy(shape):
    rng = np.random.default_rng(len(shape) + sum(shape))
    grid = rng.integers(-1, 2, size=shape).astype(np.int8)
    expected = np.ascontiguousarray(grid[:, ::-1, :])
    got = mirrored_occupancy(grid)
    assert got.dtype == np.int8 and got.flags.c_contiguous and not np.shares_memory(got, grid)
    np.testing.assert_array_equal(got, expected)
    out = np.full(shape, 7, dtype=np.int8)
    assert mirrored_occupancy(grid, out=out) is out
    np.testing.assert_array_equal(out, expected)
    # a view of a larger array (not C-contiguous) is read as its values
    wide = np.zeros((shape[0], shape[1], shape[2] + 2), np.int8)
    wide[:, :, 1:-1] = grid
    np.testing.assert_array_equal(mirrored_occupancy(wide[:, :, 1:-1]), expected)


def test_the_mirror_refuses_what_it_cannot_write():
    with pytest.raises(ValueError, match="grid of bytes"):
        mirrored_occupancy(np.zeros((2, 2, 2), np.int16))
    with pytest.raises(ValueError, match="out must be"):
        mirrored_occupancy(np.zeros((2, 2, 2), np.int8), out=np.zeros((2, 2, 3), np.int8))
    with pytest.raises(ValueError, match="out must be"):
        mirrored_occupancy(np.zeros((2, 2, 2), np.int8), out=np.zeros((2, 2, 4), np.int8)[:, :, ::2])


def test_refuses_what_it_cannot_pack_or_unpack():
    with pytest.raises(ValueError, match="int8"):
        pack_voxel_occupancy(np.zeros((2, 2, 2), np.int16))
    with pytest.raises(ValueError, match=r"\(X, Y, Z\)"):
        pack_voxel_occupancy(np.zeros((2, 2), np.int8))
    with pytest.raises(ValueError, match="bytes"):
        unpack_voxel_occupancy(torch.zeros(3, dtype=torch.uint8), (2, 2, 2))
    with pytest.raises(TypeError, match="uint8"):
        unpack_voxel_occupancy(torch.zeros(2, dtype=torch.int8), (2, 2, 2))


def test_the_packed_field_of_a_batch_is_the_voxel_grid(kitti_sample_store):
    transforms = Compose([RandomFlip(p=0.5), RandomCropScale(p=0.5)])
    fields = ("voxel_occupancy", "voxel_occupancy_packed")
    ds = OccDataset(kitti_sample_store, split="trainval", transforms=transforms, fields=fields)
    batch = ds.collate([ds[(e, i)] for e in range(2) for i in range(len(ds))])
    grid = ds.label_config.grid.shape
    unpacked = unpack_voxel_occupancy(batch["voxel_occupancy_packed"], grid)
    assert unpacked.shape == batch["voxel_occupancy"].shape == (2 * len(ds), *grid)
    assert torch.equal(unpacked, batch["voxel_occupancy"])
    assert (batch["voxel_occupancy"] == 0).sum() > 10_000 and (batch["voxel_occupancy"] == 1).sum() > 1_000
    # a quarter of the bytes
    assert batch["voxel_occupancy_packed"][0].numel() * 4 >= batch["voxel_occupancy"][0].numel()
    assert batch["voxel_occupancy_packed"][0].numel() < batch["voxel_occupancy"][0].numel() / 3.99
