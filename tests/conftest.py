"""Shared fixtures: where the real sample data lives."""

from __future__ import annotations

from pathlib import Path

import pytest

import occdata

DEMO_KITTI = Path(occdata.__file__).parent / "demo_data" / "kitti"
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    """The shipped real KITTI sample: training 000000, 000001, 000003, 000006 and testing 000000."""
    return DEMO_KITTI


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
