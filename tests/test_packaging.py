"""What ``pip install`` ships: every package of the source tree is in pyproject.toml's package list.

The list is written out (``converters/`` ships as ``occdata.converters``, which discovery would not map), so a
new package folder left out of it works in an editable install and is missing from a wheel: ``occdata.export``
was, and ``occdata export`` failed after ``pip install .``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python 3.11+
REPO = Path(__file__).resolve().parents[1]


def _config() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_package_folder_is_shipped():
    """The folders with an ``__init__.py`` under each package-dir are exactly the listed packages."""
    config = _config()
    found = set()
    for package, folder in config["package-dir"].items():
        root = REPO / folder
        for init in root.rglob("__init__.py"):
            if "__pycache__" in init.parts:
                continue
            found.add(".".join((package, *init.parent.relative_to(root).parts)))
    # a package-dir entry inside another's folder is listed under its own name (converters/ is not occdata/...)
    assert found == set(config["packages"]), (
        f"in the tree, not in pyproject.toml: {sorted(found - set(config['packages']))}; "
        f"listed, not in the tree: {sorted(set(config['packages']) - found)}"
    )


def test_package_data_globs_find_files():
    """Each package-data pattern names files that exist (the demo's frames, the split lists)."""
    config = _config()
    for package, patterns in config["package-data"].items():
        folder = REPO / config["package-dir"][package]
        for pattern in patterns:
            hits = [p for p in folder.glob(pattern) if p.is_file()]
            assert hits, f"{package}: {pattern} matches no file under {folder}"
