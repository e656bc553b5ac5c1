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
    "exp", "exp2", "expm1", "log", "log2", "log10", "log1p", "power", "cbrt",
)  # fmt: skip
"""The ufuncs numpy dispatches to SIMD implementations that are not correctly rounded (sqrt and the
arithmetic operators are, on every path, so they stay)."""


def _one_ulp_up(fn):
    @functools.wraps(fn)
    def perturbed(*args, **kwargs):
        out = fn(*args, **kwargs)
        if isinstance(out, (np.ndarray, np.floating)) and np.issubdtype(out.dtype, np.floating):
            return np.where(np.isfinite(out), np.nextafter(out, np.inf), out).astype(out.dtype)[()]
        return out

    return perturbed


def install() -> None:
    """Replace ``np.<name>`` for every name of :data:`PERTURBED` (this process only).

    numba's compiled code is left alone (it calls the C library, which is the point): numba reads numpy's
    ufuncs once, when its targets are first refreshed, so that is done here before they are replaced.
    """
    from numba.core.registry import cpu_target

    cpu_target.typing_context.refresh()
    cpu_target.target_context.refresh()
    for name in PERTURBED:
        setattr(np, name, _one_ulp_up(getattr(np, name)))


if __name__ == "__main__":
    install()
    from occdata.cli.main import main

    sys.exit(main(sys.argv[1:]))
