"""tests/tolerance.py: tolerances in ULPs of the compared values' magnitude still catch real errors."""

from __future__ import annotations

import numpy as np
import pytest
from tolerance import assert_close, close, tolerance


def test_tolerance_is_ulps_of_the_largest_magnitude_or_of_the_scale():
    assert tolerance([860.0, -1.0], ulps=64) == 64 * np.spacing(860.0)
    assert tolerance([0.0, 0.0], ulps=16, scale=1300.0) == 16 * np.spacing(1300.0)
    assert tolerance([2000.0], ulps=16, scale=1300.0) == 16 * np.spacing(2000.0)  # the larger of the two
    assert tolerance(np.float32([860.0]), ulps=4) == 4 * float(np.spacing(np.float32(860.0)))
    assert tolerance([860.0], ulps=4, actual=np.float32([860.0])) == 4 * float(np.spacing(np.float32(860.0)))


def test_rounding_passes_and_real_errors_fail():
    pixels = np.array([860.25, -12.5, 1919.5])
    assert_close(np.nextafter(pixels, np.inf), pixels, ulps=1)  # one ULP of each
    assert close(pixels + 100 * np.spacing(1919.5), pixels, ulps=1024)
    with pytest.raises(AssertionError, match="tolerance 1024 ULPs"):
        assert_close(pixels + [0.0, 1e-3, 0.0], pixels, ulps=1024)  # a 1e-3 px mistake
    metres = np.array([1300.0, -2.5])
    assert not close(metres + [1e-6, 0.0], metres, ulps=1024)  # a 1e-6 m mistake, 1.3 km from the origin
    assert not close([1e-9], [0.0], ulps=1024, scale=1.0)  # a residual of 1e-9 against ULPs of 1
    assert not close([np.nan], [0.0], ulps=1024, scale=1.0)


def test_nan_must_match():
    assert_close([np.nan, 1.0], [np.nan, 1.0], ulps=1)
    with pytest.raises(AssertionError):
        assert_close([np.nan, 1.0], [0.0, 1.0], ulps=1, scale=1.0)
