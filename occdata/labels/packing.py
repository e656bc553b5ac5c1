"""Voxel occupancy at 2 bits a voxel: what a loader worker sends, expanded in torch where training runs.

A voxel grid holds three states (UNKNOWN -1, FREE 0, OCCUPIED 1) in int8: 2.6 MB for the paper's KITTI grid,
most of what a sample sends from a worker. Packed four voxels to a byte it is a quarter of that, and
:func:`unpack_voxel_occupancy` gives the int8 grid back exactly, on any device, after the batch has crossed
(as :func:`occdata.labels.frustum_torch.frustum_occupancy_batch` does for the frustum).

The code of a voxel is its state's two low bits (FREE 0, OCCUPIED 1, UNKNOWN 3); voxel k of the grid in C
order is bits 2 (k mod 4) .. 2 (k mod 4) + 1 of byte k // 4; the last byte's unused voxels are 0.
"""

from __future__ import annotations

import numba
import numpy as np

from occdata.labels.voxel_grid import mirrored_occupancy


def packed_size(grid_shape: tuple[int, ...]) -> int:
    """Bytes of a packed grid of ``grid_shape``: ceil(X Y Z / 4)."""
    return -(-int(np.prod(grid_shape)) // 4)


def pack_voxel_occupancy(occupancy: np.ndarray, mirror_y: bool = False) -> np.ndarray:
    """(X, Y, Z) int8 in {-1, 0, 1} -> (ceil(X Y Z / 4),) uint8, four voxels a byte (module docstring).

    ``mirror_y``: the packed grid of ``occupancy[:, ::-1, :]`` (a flipped sample's,
    :func:`~occdata.labels.voxel_grid.mirrored_occupancy`).
    """
    occupancy = np.asarray(occupancy)
    if occupancy.dtype != np.int8 or occupancy.ndim != 3:
        raise ValueError(f"voxel occupancy must be an (X, Y, Z) int8 grid, got {occupancy.dtype} {occupancy.shape}")
    out = np.empty(packed_size(occupancy.shape), dtype=np.uint8)
    n = occupancy.size
    if not mirror_y and n % 4 == 0:
        ordered = np.ascontiguousarray(occupancy).reshape(-1).view(np.uint8)  # in packed order already: no copy
    else:
        ordered = np.empty(out.size * 4, dtype=np.uint8)
        ordered[n:] = 0  # the last byte's unused voxels
        grid = ordered[:n].view(np.int8).reshape(occupancy.shape)
        if mirror_y:
            mirrored_occupancy(occupancy, out=grid)
        else:
            grid[...] = occupancy
    _pack_words(ordered.view(np.uint32), out)
    return out


@numba.njit(cache=True, nogil=True)
def _pack_words(words, out):  # pragma: no cover - compiled
    # four voxels a byte from each little-endian 32-bit word by word-wide bit operations: a bit buffer filled
    # voxel by voxel is 2x slower
    for j in range(out.size):
        w = words[j] & np.uint32(0x03030303)  # each voxel's code: -1 (0xff) -> 3, 0 -> 0, 1 -> 1
        out[j] = np.uint8((w | (w >> np.uint32(6)) | (w >> np.uint32(12)) | (w >> np.uint32(18))) & np.uint32(0xFF))


def unpack_voxel_occupancy(packed, grid_shape: tuple[int, int, int]):
    """Packed grids -> int8 occupancy, in torch, on the packed tensor's device.

    Parameters
    ----------
    packed : (..., ceil(X Y Z / 4)) uint8 torch tensor (a batch (B, n) from ``OccDataset.collate``, or one).
    grid_shape : (X, Y, Z), the label set's grid (``dataset.label_config.grid.shape``).

    Returns
    -------
    (..., X, Y, Z) int8 tensor: -1 unknown, 0 free, 1 occupied; equal to the ``voxel_occupancy`` field.
    """
    import torch

    if not isinstance(packed, torch.Tensor) or packed.dtype != torch.uint8:
        raise TypeError(f"packed must be a uint8 torch tensor, got {getattr(packed, 'dtype', type(packed).__name__)}")
    n = packed_size(grid_shape)
    if packed.dim() < 1 or packed.shape[-1] != n:
        raise ValueError(f"a packed grid of {tuple(grid_shape)} has {n} bytes, got shape {tuple(packed.shape)}")
    # each byte's four states from a (256, 4) table: one gather, faster than shifting and masking (benchmarks/README.md)
    states = torch.index_select(_byte_states(packed.device), 0, packed.reshape(-1).to(torch.int32))
    voxels = int(np.prod(grid_shape))
    return states.reshape(*packed.shape[:-1], n * 4)[..., :voxels].reshape(*packed.shape[:-1], *grid_shape)


_TABLES: dict = {}


def _byte_states(device):
    """(256, 4) int8 on ``device``: the states of a packed byte's four voxels (code 2 is never written)."""
    table = _TABLES.get(device)
    if table is None:
        import torch

        codes = torch.tensor([0, 1, -1, -1], dtype=torch.int8)
        byte = torch.arange(256)
        table = _TABLES[device] = torch.stack([codes[(byte >> s) & 3] for s in (0, 2, 4, 6)], dim=1).to(device)
    return table
