"""Frustum occupancy made from a batch of depth-index maps on any torch device.

The dataset ships the depth-index map (Hf x Wf int16); the frustum it implies is D times larger (80 x for
the paper's bins) and a pure function of it, so it is best made where training runs, after the batch has
crossed from the loader's workers (and to the GPU). Same semantics as
:func:`occdata.labels.depth_index.frustum_occupancy` (CONVENTIONS, 'Depth-index map and frustum occupancy').
Not imported by :mod:`occdata.labels`, whose functions need no torch.
"""

from __future__ import annotations

import torch


def frustum_occupancy_batch(depth_index: torch.Tensor, num_bins: int) -> torch.Tensor:
    """Frustum occupancy of depth-index maps, on their device.

    Parameters
    ----------
    depth_index : (..., Hf, Wf) integer tensor
        Depth-index maps (a batch (B, Hf, Wf) from ``OccDataset.collate``, or one map); -1: no point.
    num_bins : int
        D, the label set's number of depth bins (``dataset.label_config.bins.num_bins``).

    Returns
    -------
    (..., D, Hf, Wf) int8 tensor on depth_index's device: 1 at the cell's bin, 0 in the bins in front of it,
    -1 behind it and in cells without a point.
    """
    if not isinstance(depth_index, torch.Tensor):
        raise TypeError(f"depth_index must be a torch tensor, got {type(depth_index).__name__}")
    if depth_index.dim() < 2 or depth_index.dtype.is_floating_point or depth_index.dtype == torch.bool:
        raise ValueError(
            f"depth_index must be an integer tensor (..., Hf, Wf), got {depth_index.dtype} {tuple(depth_index.shape)}"
        )
    if isinstance(num_bins, bool) or int(num_bins) != num_bins or num_bins < 1:
        raise ValueError(f"num_bins must be a positive integer, got {num_bins!r}")
    if depth_index.numel():
        lo, hi = torch.stack(torch.aminmax(depth_index)).tolist()  # one device -> host copy, not two
        if lo < -1 or hi >= num_bins:
            raise ValueError(f"depth_index values must lie in [-1, {num_bins}), got {lo} .. {hi}")
    di = depth_index.unsqueeze(-3)
    bins = torch.arange(int(num_bins), device=depth_index.device, dtype=depth_index.dtype).view(-1, 1, 1)
    occupied = (bins == di).to(torch.int8)
    free = (bins < di).to(torch.int8)
    return occupied * 2 + free - 1  # 1 occupied, 0 free, -1 unknown
