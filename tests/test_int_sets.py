"""Sorted integer sets (wolf_planner.int_sets) against numpy's unique and union1d."""

import numpy as np
import pytest

from wolf_planner.int_sets import union_ints, unique_ints


@pytest.mark.parametrize("dtype", [np.int64, np.int32, np.uint8])
@pytest.mark.parametrize("n", [0, 1, 2, 7, 5000])
def test_same_arrays_as_numpy(dtype, n):
    rng = np.random.default_rng(n)
    hi = min(np.iinfo(dtype).max, 300)
    lo = max(np.iinfo(dtype).min, -300)
    a = rng.integers(lo, hi, n).astype(dtype)  # many duplicates
    b = rng.integers(lo, hi, n // 2 + 1).astype(dtype)
    for got, want in ((unique_ints(a), np.unique(a)), (union_ints(a, b), np.union1d(a, b))):
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)


def test_flattens_and_leaves_its_input_alone():
    a = np.array([[5, 1, 5], [3, 1, 9]], dtype=np.int64)
    before = a.copy()
    np.testing.assert_array_equal(unique_ints(a), [1, 3, 5, 9])
    np.testing.assert_array_equal(a, before)
    np.testing.assert_array_equal(union_ints(a, np.array([9, 0])), [0, 1, 3, 5, 9])
