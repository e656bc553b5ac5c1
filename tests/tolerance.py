"""Floating-point comparisons whose tolerance is a number of ULPs of the compared values' magnitude.

A result computed through a chain of products and sums (a 4x4 transform, a projection, an inverse) differs
from the same result computed in another order, with fused multiply-adds or another BLAS kernel, by a few
units in the last place (ULPs) of the largest values the chain handled, amplified by the chain (a pixel
projected from world coordinates 1.3 km from the origin is off by ULPs of 1.3 km times focal length / depth).
An absolute 1e-9 is millions of ULPs of a ratio in [0, 1] but a mere ~9000 of a pixel coordinate of 860, which
such a chain can exceed. So the tests state how many ULPs of which magnitude they allow:

    tolerance = ulps * np.spacing(max(max(|desired|), scale))

one tolerance per compared array (an element's rounding error scales with the largest values of the products
it comes from, not with its own size: a rotation entry of a 4x4 matrix whose translation is 1000 m is exact
to ~ULP(1000), not ~ULP(1)). ``scale`` is the magnitude of the values the result was computed from when it is
larger than the result: a difference that cancels, a residual expected to be 0, a point near the origin
computed from coordinates far from it. The spacing is that of the coarser floating dtype of ``actual`` and
``desired`` (float64 unless one is float32).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def _coarser_float(*values: np.ndarray) -> np.dtype:
    """The floating dtype of ``values`` with the larger machine epsilon (float64 if none is floating)."""
    floats = [v.dtype for v in values if np.issubdtype(v.dtype, np.floating)]
    return max(floats, key=lambda d: np.finfo(d).eps, default=np.dtype(np.float64))


def tolerance(desired: ArrayLike, ulps: float, scale: float = 0.0, actual: ArrayLike | None = None) -> float:
    """The absolute tolerance ``ulps * np.spacing(max(max(|desired|), scale))``.

    Parameters
    ----------
    desired : array_like
        The expected values (any shape); only their largest finite magnitude matters.
    ulps : float
        How many units in the last place of that magnitude are allowed.
    scale : float, optional
        A magnitude the result was computed from, used when larger than ``max(|desired|)`` (same unit as
        ``desired``).
    actual : array_like, optional
        The computed values: if they are float32, the spacing is float32's.

    Returns
    -------
    float
        The tolerance, in the unit of ``desired``.
    """
    want = np.asarray(desired)
    dtype = _coarser_float(want, np.asarray(actual if actual is not None else want))
    magnitude = max(float(np.max(np.abs(want[np.isfinite(want)]), initial=0.0)), float(scale))  # NaN, inf: none
    return float(ulps * np.spacing(dtype.type(magnitude)))


def close(actual: ArrayLike, desired: ArrayLike, ulps: float, scale: float = 0.0) -> bool:
    """True if every ``|actual - desired| <= tolerance(desired, ulps, scale)`` (broadcast; a NaN is never close)."""
    tol = tolerance(desired, ulps, scale, actual)
    return bool(np.all(np.abs(np.asarray(actual, dtype=float) - np.asarray(desired, dtype=float)) <= tol))


def assert_close(actual: ArrayLike, desired: ArrayLike, ulps: float, scale: float = 0.0, err_msg: str = "") -> None:
    """Assert ``|actual - desired| <= tolerance(desired, ulps, scale)`` elementwise (numpy's report if not).

    Parameters
    ----------
    actual, desired : array_like
        The computed and the expected values (broadcastable shapes; NaNs must match).
    ulps : float
        Allowed error in ULPs of ``max(max(|desired|), scale)``.
    scale : float, optional
        The magnitude of the values the result was computed from, when larger than the result.
    err_msg : str, optional
        Printed with numpy's report on failure.
    """
    tol = tolerance(desired, ulps, scale, actual)
    np.testing.assert_allclose(
        actual, desired, rtol=0, atol=tol, err_msg=f"{err_msg} (tolerance {ulps} ULPs: {tol:.3g})"
    )
