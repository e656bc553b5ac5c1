"""Run the ``occdata`` command with numpy's transcendental functions one ULP off: another SIMD dispatch, simulated.

numpy picks SIMD implementations of ``sin``, ``cos``, ``arctan2``, ``exp``, ``log``, ... at run time (AVX-512
builds use their own approximations); they differ from the C library's in the last bit. On a machine without
those instruction sets ``NPY_DISABLE_CPU_FEATURES`` cannot show the difference, so this moves every result of
the functions below (called as ``np.<name>``) up by one unit in the last place: a conversion that stores
nothing computed with them writes the same bytes. ``python tests/numpy_ulp_off.py convert kitti SRC OUT``.
"""

from __future__ import annotations

import functools
import sys

import numpy as np

PERTURBED = (
    "sin", "cos", "tan", "arcsin", "arccos", "arctan", "arctan2", "hypot", "sinh", "cosh", "tanh",
    "exp", "exp2", "expm1", "log", "log2", "log10", "log1p", "cbrt",
)  # fmt: skip
"""The ufuncs numpy dispatches to SIMD implementations that are not correctly rounded (sqrt and the
arithmetic operators are, on every path, so they stay). ``power`` stays too: numba types an array's ``**`` as
``np.power`` found by name, and ``**`` in Python calls the ufunc itself, not ``np.power``."""


def _one_ulp_up(fn):
    @functools.wraps(fn)
    def perturbed(*args, **kwargs):
        out = fn(*args, **kwargs)
        if isinstance(out, (np.ndarray, np.floating)) and np.issubdtype(out.dtype, np.floating):
            return np.where(np.isfinite(out), np.nextafter(out, np.inf), out).astype(out.dtype)[()]
        return out

    return perturbed


def _compiled_as_the_original(perturbed, original) -> None:
    """In numba's compiled code, ``perturbed`` (now ``np.<name>``) is the original ufunc: numba resolves
    ``np.<name>`` when it compiles a kernel, which may happen after :func:`install` (a cold cache), and compiled
    code calls the C library anyway, which is what is tested."""
    from numba.extending import overload

    if original.nin == 1:

        @overload(perturbed)
        def _one(x):
            return lambda x: original(x)

    else:

        @overload(perturbed)
        def _two(x, y):
            return lambda x, y: original(x, y)


def install() -> None:
    """Replace ``np.<name>`` for every name of :data:`PERTURBED` (this process only); numba's compiled code
    keeps the originals (:func:`_compiled_as_the_original`). numba reads numpy's ufuncs into its tables once,
    when its targets are first refreshed: that is done here, before they are replaced."""
    from numba.core.registry import cpu_target

    cpu_target.typing_context.refresh()
    cpu_target.target_context.refresh()
    for name in PERTURBED:
        original = getattr(np, name)
        perturbed = _one_ulp_up(original)
        _compiled_as_the_original(perturbed, original)
        setattr(np, name, perturbed)


if __name__ == "__main__":
    install()
    from occdata.cli.main import main

    sys.exit(main(sys.argv[1:]))
