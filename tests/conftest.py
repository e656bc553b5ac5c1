"""Shared fixtures: where the real sample data lives."""

from __future__ import annotations

import multiprocessing
from pathlib import Path

import pytest

import occdata

DEMO_KITTI = Path(occdata.__file__).parent / "demo_data" / "kitti"
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

# Worker processes (occdata.pipeline.tasks: --workers N) are forked by this session's one forkserver: let it
# import the task functions' modules once, so that each pool's workers start with them imported instead of
# importing them again (~2.5 s a worker on 2 cores). Only the start-up changes: the workers are still fresh
# forkserver children, and a module that fails to import there fails in the worker, as without this.
if "forkserver" in multiprocessing.get_all_start_methods():
    multiprocessing.set_forkserver_preload(
        [
            "__main__",  # the default preload, kept
            "occdata.converters.kitti.convert",
            "occdata.converters.waymo.convert",
            "occdata.pipeline.label_sets",
        ]
    )


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    """The shipped real KITTI sample: training 000000, 000001, 000003, 000006 and testing 000000."""
    return DEMO_KITTI


@pytest.fixture(scope="session")
def kitti_sample_store(kitti_root, tmp_path_factory) -> Path:
    """The shipped real KITTI sample converted with the defaults (``occdata convert kitti``), once a session:
    5 frames in 3 parts. Shared: a test that damages it restores it; one that changes it works on a copy."""
    from occdata.cli.main import main

    root = tmp_path_factory.mktemp("kitti-sample") / "store"
    assert main(["convert", "kitti", str(kitti_root), str(root), "--no-progress"]) == 0
    return root


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data beside the checkout (real KITTI frames 000000-000007 and the real Waymo files)."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"needs the real sample data of ../shared/data beside the checkout (not at {SHARED_DATA})")
    return SHARED_DATA


@pytest.fixture()
def store_root(tmp_path) -> Path:
    """A committed 8-frame KITTI-shaped store (tests/store_records.py): train-0000 of frames 0-4, val-0000 of
    frames 5-7, label set "default"."""
    from store_records import build_store

    return build_store(tmp_path)
