"""Where the shipped real sample data lives (see occdata/demo_data/kitti/README.md for its provenance)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def demo_kitti_root() -> Path:
    """The shipped KITTI sample: training 000000, 000001, 000003, 000006 and testing 000000."""
    return Path(str(resources.files("occdata") / "demo_data" / "kitti"))
