"""A DataLoader worker forked from the process that built the dataset loads no compiled kernel of its own.

numba loads a kernel from its cache on the kernel's first call in each process. ``OccDataset`` makes the first
sample's labels at construction (``OccDataset._load_kernels``), so a forked worker inherits the loaded kernels
instead of loading them on its first samples of every epoch. Checked by the kernels' loaded signatures
(``Dispatcher.signatures``), in a fresh interpreter, on the shipped real KITTI frames with a flip and a
crop-scale: counted, not timed.
"""

from __future__ import annotations

import json
import subprocess
import sys

DRAW = """
import json, sys
import numba
import torch
import occdata.dataset as dataset
from occdata import OccDataset
from occdata.transforms import Compose, RandomCropScale, RandomFlip


def loaded():
    out = {}
    for name, module in list(sys.modules.items()):
        if name.startswith("occdata"):
            for attr, value in vars(module).items():
                if isinstance(value, numba.core.registry.CPUDispatcher):
                    out[f"{name}.{attr}"] = len(value.signatures)
    return out


def in_worker(batch):  # runs in the worker, after it drew the batch
    return loaded()


if __name__ == "__main__":
    if sys.argv[2] == "off":
        dataset.OccDataset._load_kernels = lambda self: None
    before = loaded()
    ds = OccDataset(sys.argv[1], "trainval", transforms=Compose([RandomFlip(1.0), RandomCropScale(p=1.0)]))
    built = loaded()
    ctx = torch.multiprocessing.get_context("fork")
    loader = torch.utils.data.DataLoader(ds, batch_size=2, num_workers=1, collate_fn=in_worker,
                                         multiprocessing_context=ctx)
    worker = next(iter(loader))
    print(json.dumps({"before": before, "built": built, "worker": worker, "stream": ds._stream is None}))
"""


def _draw(store, warm: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", DRAW, str(store), warm], capture_output=True, text=True, timeout=300, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _gained(after: dict, before: dict) -> set[str]:
    return {name for name, n in after.items() if n > before.get(name, 0)}


def test_a_forked_worker_draws_its_first_samples_with_the_kernels_its_parent_loaded(kitti_sample_store):
    got = _draw(kitti_sample_store, "on")
    loaded_at_construction = _gained(got["built"], got["before"])
    for kernel in (
        "occdata.labels.depth_index._cells",  # the depth index of the flipped and warped camera
        "occdata.labels.depth_index._min_reduce",
        "occdata.geometry.rigid._transform",  # the points to the sample frame
        "occdata.geometry.rigid._mirror_y",  # and mirrored
        "occdata.labels.packing._pack_words",  # the voxel grid at 2 bits
    ):
        assert kernel in loaded_at_construction
    assert _gained(got["worker"], got["built"]) == set()
    assert got["stream"]  # no augmentation was drawn: the samples stay those of the seed


def test_without_it_the_worker_loads_them_itself(kitti_sample_store):
    got = _draw(kitti_sample_store, "off")
    assert _gained(got["built"], got["before"]) == set()
    assert "occdata.labels.depth_index._cells" in _gained(got["worker"], got["built"])
