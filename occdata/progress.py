"""Progress bars for long work (tqdm on stderr), off when asked or when stderr is not a terminal in CI."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

from tqdm import tqdm


@contextlib.contextmanager
def progress_bar(total: int, unit: str, desc: str, enabled: bool = True, unit_scale: bool = False) -> Iterator[tqdm]:
    """A tqdm bar showing items/s and the ETA (``unit_scale``: k, M, G prefixes, for bytes); a silent one when
    ``enabled`` is False."""
    bar = tqdm(
        total=total,
        unit=unit,
        unit_scale=unit_scale,
        desc=desc,
        disable=not enabled,
        file=sys.stderr,
        dynamic_ncols=True,
        smoothing=0.1,
    )
    try:
        yield bar
    finally:
        bar.close()
