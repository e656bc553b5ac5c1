"""Work arrays kept per thread and reused by the label kernels.

A kernel's intermediate of a few MB, allocated fresh at each sample, is new zeroed memory each time: its page
faults cost as much as the work done in it (benchmarks/README.md, ``depth.py`` and ``loader.py``). A work array
is allocated once per thread, name and shape, and overwritten by the next call: it never leaves the function
that asked for it.
"""

from __future__ import annotations

import threading

import numpy as np

_LOCAL = threading.local()


def work_array(name: str, shape: tuple[int, ...], dtype: np.dtype | type) -> np.ndarray:
    """This thread's array ``name`` of ``shape`` and ``dtype``, C order, with the last call's contents (made anew
    when the shape or dtype differs from the last call's)."""
    arrays = _LOCAL.__dict__.setdefault("arrays", {})
    a = arrays.get(name)
    if a is None or a.shape != tuple(shape) or a.dtype != np.dtype(dtype):
        a = arrays[name] = np.empty(shape, dtype=dtype)
    return a
