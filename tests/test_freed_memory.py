"""A process that draws samples keeps the memory it frees (``occdata.dataset.keep_freed_memory``).

Under glibc's thresholds the freed top of the heap can go back to the system after each sample, and the next
one faults its pages in again; counted here as page faults (``ru_minflt``) in a fresh process reading the
shipped real KITTI frames with a flip and a crop-scale, with the setting and against glibc's initial thresholds
held (``MALLOC_MMAP_THRESHOLD_`` and ``MALLOC_TRIM_THRESHOLD_`` at 128 KiB, which occdata then leaves alone).
The control holds them because glibc moves its own thresholds up as the process frees large blocks, so left
dynamic they depend on everything the process did before (one CI run drew 0.1 faults a sample with them,
others 570-1,400). Page faults are counted, not timed: the count does not depend on the load.
"""

from __future__ import annotations

import ctypes
import json
import os
import subprocess
import sys

import pytest

import occdata.dataset as dataset

try:
    ctypes.CDLL(None).gnu_get_libc_version  # noqa: B018
    GLIBC = True
except AttributeError:
    GLIBC = False

pytestmark = pytest.mark.skipif(not GLIBC, reason="glibc's allocator only")

DRAW = """
import json, os, resource, sys
import torch
import occdata.dataset as dataset
from occdata import OccDataset
from occdata.transforms import Compose, RandomCropScale, RandomFlip


def probe(batch):  # in the worker: did the dataset set this process's allocator itself?
    return [dataset._KEPT_IN == os.getpid(), os.getpid() != int(sys.argv[2])]


if __name__ == "__main__":
    ds = OccDataset(sys.argv[1], "trainval", transforms=Compose([RandomFlip(1.0), RandomCropScale(p=1.0)]))
    for _ in range(2):  # the store's handles and caches, and glibc's own adaptation
        for i in range(len(ds)):
            ds[i]
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    rounds = 4
    for _ in range(rounds):
        for i in range(len(ds)):
            ds[i]
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / (rounds * len(ds))
    worker = None
    if dataset.keep_freed_memory().startswith("freed memory kept"):
        ctx = torch.multiprocessing.get_context("spawn")  # nothing inherited from this process
        loader = torch.utils.data.DataLoader(ds, num_workers=1, collate_fn=probe, multiprocessing_context=ctx)
        worker = next(iter(loader))
    print(json.dumps({"said": dataset.keep_freed_memory(), "faults": faults, "worker": worker}))
"""


def _draw(store, tmp_path, **env) -> dict:
    script = tmp_path / "draw.py"
    script.write_text(DRAW)
    environ = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k != "GLIBC_TUNABLES"}
    environ.pop("OCCDATA_KEEP_FREED_MEMORY", None)
    run = subprocess.run(
        [sys.executable, str(script), str(store), str(os.getpid())],
        capture_output=True,
        text=True,
        env={**environ, **env},
        timeout=600,
    )
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_a_process_drawing_samples_keeps_its_freed_memory(kitti_sample_store, tmp_path):
    """Kept: a sample faults (almost) no new page; glibc's initial thresholds held: thousands a sample. A spawned
    DataLoader worker sets its own allocator too."""
    kept = _draw(kitti_sample_store, tmp_path)
    initial = _draw(kitti_sample_store, tmp_path, MALLOC_MMAP_THRESHOLD_="131072", MALLOC_TRIM_THRESHOLD_="131072")
    assert kept["said"].startswith("freed memory kept")
    assert initial["said"].startswith("the allocator as the environment sets it (MALLOC_MMAP_THRESHOLD_")
    assert initial["faults"] > 200, initial
    assert kept["faults"] < initial["faults"] / 5, (kept, initial)
    assert kept["worker"] == [True, True]


@pytest.mark.parametrize(
    "env, said",
    [
        ({}, "freed memory kept"),
        ({"MALLOC_TRIM_THRESHOLD_": "131072"}, "the allocator as the environment sets it (MALLOC_TRIM_THRESHOLD_)"),
        ({"GLIBC_TUNABLES": "glibc.malloc.check=0"}, "the allocator as the environment sets it (GLIBC_TUNABLES)"),
        ({"OCCDATA_KEEP_FREED_MEMORY": "0"}, "the allocator as it was (OCCDATA_KEEP_FREED_MEMORY=0)"),
    ],
)
def test_the_environment_s_own_allocator_settings_are_left_alone(monkeypatch, env, said):
    """glibc's MALLOC_*_ variables, a glibc.malloc tunable, or OCCDATA_KEEP_FREED_MEMORY=0: the user has chosen,
    and occdata sets nothing (in a process that has not set it yet)."""
    for name in [k for k in os.environ if k.startswith("MALLOC_")] + ["GLIBC_TUNABLES", "OCCDATA_KEEP_FREED_MEMORY"]:
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    monkeypatch.setattr(dataset, "_KEPT_IN", None)
    assert dataset.keep_freed_memory().startswith(said)
    assert (dataset._KEPT_IN == os.getpid()) == (said == "freed memory kept")
