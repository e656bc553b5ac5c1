"""Arithmetic whose result does not depend on the machine's BLAS kernel, numpy's SIMD dispatch or numba's target.

Every value a conversion stores is computed with these (or with elementwise ``+ - * /`` and ``np.sqrt``,
which IEEE 754 rounds correctly on every path), so that a store is byte-identical whatever
``OPENBLAS_CORETYPE``, ``NPY_DISABLE_CPU_FEATURES`` or ``NUMBA_CPU_NAME`` say (schemas/README.md,
"Byte-identical on any machine settings"):

- ``A @ B``, ``np.dot``, ``np.linalg.inv`` / ``solve`` / ``norm`` go to OpenBLAS (LAPACK), whose kernels
  (chosen per processor, or by ``OPENBLAS_CORETYPE``) sum in different orders and with or without fused
  multiply-add: the last bit of a 4x4 product changes. :func:`matmul`, :func:`inv3`, :func:`solve3` and
  :func:`norm` are compiled loops in one written-out order (numba without ``fastmath``: no reassociation,
  no contraction to FMA, so the same on every ``NUMBA_CPU_NAME``).
- ``np.sin``, ``np.cos``, ``np.tan``, ``np.arctan2``, ``np.arcsin``, ``np.hypot``, ``np.log1p``, ``np.expm1``,
  ``np.power`` (``x ** y``) have
  SIMD implementations that numpy picks at run time (AVX-512 builds use their own approximations, which
  differ from the C library's in the last bit). The functions here are numba ufuncs calling the C
  library's ``sin``, ``cos``, ... for each element: the same function on every dispatch.

All functions take and return float64 (other floats are converted exactly).
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _matmul_kernel(a, b, out):  # pragma: no cover - compiled
    # out[s, i, j] = ((a[s,i,0] b[s,0,j] + a[s,i,1] b[s,1,j]) + ...): left to right, one rounding per operation
    for s in range(a.shape[0]):
        for i in range(a.shape[1]):
            for j in range(b.shape[2]):
                acc = 0.0
                for k in range(a.shape[2]):
                    acc += a[s, i, k] * b[s, k, j]
                out[s, i, j] = acc


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` with numpy's shapes (1-D operands, broadcast leading dimensions), in a fixed order.

    Parameters
    ----------
    a : (..., n, k) or (k,) float
    b : (..., k, m) or (k,) float

    Returns
    -------
    float64, the shape ``np.matmul`` gives: each entry the sum over k of ``a[..., i, k] * b[..., k, j]``
    accumulated from k = 0 upward (``0.0 + a0 b0 + a1 b1 + ...``).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    vec_a, vec_b = a.ndim == 1, b.ndim == 1
    if vec_a:
        a = a[None, :]
    if vec_b:
        b = b[:, None]
    if a.ndim < 2 or b.ndim < 2 or a.shape[-1] != b.shape[-2]:
        raise ValueError(f"matmul: shapes {a.shape} and {b.shape} do not match")
    if a.ndim == 2 and b.ndim == 2 and not (vec_a or vec_b):  # the common case, without broadcasting's overhead
        out = np.empty((a.shape[0], b.shape[1]), dtype=np.float64)
        _matmul_kernel(np.ascontiguousarray(a)[None], np.ascontiguousarray(b)[None], out[None])
        return out
    batch = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    n, k, m = a.shape[-2], a.shape[-1], b.shape[-1]
    size = math.prod(batch)
    a3 = np.ascontiguousarray(np.broadcast_to(a, batch + (n, k))).reshape(size, n, k)
    b3 = np.ascontiguousarray(np.broadcast_to(b, batch + (k, m))).reshape(size, k, m)
    out = np.empty((size, n, m), dtype=np.float64)
    _matmul_kernel(a3, b3, out)
    out = out.reshape(batch + (n, m))
    if vec_b:
        out = out[..., 0]
    if vec_a:
        out = out[..., 0, :] if not vec_b else out[..., 0]
    return out


@numba.njit(cache=True, nogil=True)
def _inv3_kernel(m, out):  # pragma: no cover - compiled
    for s in range(m.shape[0]):
        a, b, c = m[s, 0, 0], m[s, 0, 1], m[s, 0, 2]
        d, e, f = m[s, 1, 0], m[s, 1, 1], m[s, 1, 2]
        g, h, i = m[s, 2, 0], m[s, 2, 1], m[s, 2, 2]
        c00, c01, c02 = e * i - f * h, f * g - d * i, d * h - e * g  # cofactors of the first row
        det = a * c00 + b * c01 + c * c02
        out[s, 0, 0] = c00 / det
        out[s, 0, 1] = (c * h - b * i) / det
        out[s, 0, 2] = (b * f - c * e) / det
        out[s, 1, 0] = c01 / det
        out[s, 1, 1] = (a * i - c * g) / det
        out[s, 1, 2] = (c * d - a * f) / det
        out[s, 2, 0] = c02 / det
        out[s, 2, 1] = (b * g - a * h) / det
        out[s, 2, 2] = (a * e - b * d) / det


def inv3(m: np.ndarray) -> np.ndarray:
    """Inverse of (..., 3, 3) matrices by the adjugate over the determinant (first-row expansion), in a fixed
    order. A singular matrix gives inf / NaN entries (no error), as a division by its zero determinant."""
    m = np.asarray(m, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"inv3: expected (..., 3, 3) matrices, got shape {m.shape}")
    flat = np.ascontiguousarray(m).reshape(math.prod(m.shape[:-2]), 3, 3)
    out = np.empty_like(flat)
    with np.errstate(divide="ignore", invalid="ignore"):
        _inv3_kernel(flat, out)
    return out.reshape(m.shape)


def solve3(m: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``inv3(m) @ b`` for a (3, 3) matrix and a (3,) or (3, n) right-hand side: the solution of ``m x = b``."""
    return matmul(inv3(m), b)


def norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis, ``sqrt(v0^2 + v1^2 + ...)`` summed left to right: shape ``v.shape[:-1]``."""
    v = np.asarray(v, dtype=np.float64)
    acc = np.zeros(v.shape[:-1])
    for k in range(v.shape[-1]):
        acc = acc + v[..., k] * v[..., k]
    return np.sqrt(acc)


# --- elementwise functions of the C library, whatever numpy's dispatch ---------------------------------------
# numba ufuncs: each element is one call of libm's function (math.* compiles to it), no SIMD approximation. Each
# is made on its first call (compiled, or read from numba's cache), not at import, which every process that
# imports the geometry would pay for all nine (benchmarks/README.md, "loader.py").


def _libm_ufunc(element):
    """``element`` (a function of float64s calling ``math.*``) as a float64 numba ufunc made on the first call;
    the function returned takes the ufunc's arguments (arrays or scalars, ``out=``...)."""
    signature = f"float64({', '.join(['float64'] * element.__code__.co_argcount)})"
    made = []

    @functools.wraps(element)
    def call(*args, **kwargs):
        if not made:
            made.append(numba.vectorize([signature], cache=True)(element))
        return made[0](*args, **kwargs)

    return call


@_libm_ufunc
def sin(x):  # pragma: no cover - compiled
    """``sin(x)``, the C library's, element by element (float64)."""
    return math.sin(x)


@_libm_ufunc
def cos(x):  # pragma: no cover - compiled
    """``cos(x)``, the C library's, element by element (float64)."""
    return math.cos(x)


@_libm_ufunc
def arctan2(y, x):  # pragma: no cover - compiled
    """``atan2(y, x)``, the C library's, element by element (float64, radians in [-pi, pi])."""
    return math.atan2(y, x)


@_libm_ufunc
def arcsin(x):  # pragma: no cover - compiled
    """``asin(x)``, the C library's, element by element (float64)."""
    return math.asin(x)


@_libm_ufunc
def tan(x):  # pragma: no cover - compiled
    """``tan(x)``, the C library's, element by element (float64)."""
    return math.tan(x)


@_libm_ufunc
def power(x, y):  # pragma: no cover - compiled
    """``pow(x, y)``, the C library's, element by element (float64; what ``x ** y`` is for a non-integer y)."""
    return math.pow(x, y)


@_libm_ufunc
def hypot(x, y):  # pragma: no cover - compiled
    """``hypot(x, y)``, the C library's, element by element (float64)."""
    return math.hypot(x, y)


@_libm_ufunc
def log1p(x):  # pragma: no cover - compiled
    """``log1p(x)``, the C library's, element by element (float64)."""
    return math.log1p(x)


@_libm_ufunc
def expm1(x):  # pragma: no cover - compiled
    """``expm1(x)``, the C library's, element by element (float64)."""
    return math.expm1(x)
