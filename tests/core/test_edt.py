"""Exact squared EDT: equal to scipy's distance_transform_edt, bounded variant exact in reach."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from coaa_offboard.core.edt import squared_edt, squared_edt_bounded


@settings(max_examples=200, deadline=None)
@given(
    st.integers(1, 70),
    st.integers(1, 70),
    st.sampled_from([0.002, 0.02, 0.1, 0.4, 0.9]),
    st.integers(0, 2**31 - 1),
)
def test_equal_to_scipy(rows: int, cols: int, density: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    occupied = rng.random((rows, cols)) < density
    occupied[rng.integers(rows), rng.integers(cols)] = True  # scipy needs one obstacle
    reference = ndimage.distance_transform_edt(~occupied)
    full = squared_edt(occupied)
    assert full.shape == occupied.shape
    # Same float64 bit for bit, not just close: the planner's costs must not change.
    np.testing.assert_array_equal(np.sqrt(full.astype(np.float64)), reference)
    for max_cells in (0, 1, 2, 5, 8):
        bounded = squared_edt_bounded(occupied, max_cells)
        inside = full <= max_cells * max_cells
        np.testing.assert_array_equal(bounded[inside], full[inside])
        assert np.all(bounded[~inside] > max_cells * max_cells)
        assert np.all(bounded <= (max_cells + 1) ** 2)


def test_large_grid_equal_to_scipy() -> None:
    rng = np.random.default_rng(7)
    occupied = rng.random((300, 420)) < 0.001  # sparse: long distances, long envelopes
    full = squared_edt(occupied)
    np.testing.assert_array_equal(
        np.sqrt(full.astype(np.float64)), ndimage.distance_transform_edt(~occupied)
    )
    bounded = squared_edt_bounded(occupied, 20)
    inside = full <= 400
    np.testing.assert_array_equal(bounded[inside], full[inside])


def test_known_values_and_empty_grid() -> None:
    occupied = np.zeros((3, 5), dtype=bool)
    occupied[0, 0] = True
    expected = np.array([[0, 1, 4, 9, 16], [1, 2, 5, 10, 17], [4, 5, 8, 13, 20]])
    np.testing.assert_array_equal(squared_edt(occupied), expected)
    np.testing.assert_array_equal(squared_edt_bounded(occupied, 3), np.minimum(expected, 16))
    # No occupied cell: everything is "far" (scipy would measure to a phantom cell instead).
    empty = np.zeros((4, 6), dtype=bool)
    assert np.all(squared_edt(empty) > 4**2 + 6**2)
    np.testing.assert_array_equal(squared_edt_bounded(empty, 2), 9)
    np.testing.assert_array_equal(squared_edt(np.ones((2, 2), bool)), 0)


def test_bad_input() -> None:
    with pytest.raises(ValueError):
        squared_edt(np.zeros(5, dtype=bool))
    with pytest.raises(ValueError):
        squared_edt_bounded(np.zeros((2, 2), dtype=bool), -1)
