"""Point-cloud preprocessing: the voxel grid and the radius outlier test against their plain definitions."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from s4g_drake.world.cloud_ops import dense_points, packed_keys, voxel_indices


def test_voxel_indices_keep_the_first_point_of_every_occupied_voxel():
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.3, 0.4, (20000, 3))
    keys = np.floor(points / 0.005).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    np.testing.assert_array_equal(voxel_indices(points, 0.005), np.sort(first))
    assert len(voxel_indices(np.zeros((0, 3)), 0.005)) == 0
    with pytest.raises(ValueError, match="voxel size"):
        voxel_indices(points, 0.0)


def test_dense_points_are_those_with_more_than_k_others_in_the_ball():
    rng = np.random.default_rng(1)
    points = np.concatenate([rng.normal(0.0, 0.01, (3000, 3)), rng.uniform(-0.5, 0.5, (300, 3))])
    counts = cKDTree(points).query_ball_point(points, 0.01, return_length=True)
    mask = dense_points(points, 0.01, 3)
    np.testing.assert_array_equal(mask, counts > 3)
    assert 0 < (~mask).sum() < 400 and mask[:3000].mean() > 0.9
    assert not dense_points(points[:3], 0.01, 3).any()


def test_packed_keys_group_and_order_rows_as_the_row_wise_unique_does():
    rng = np.random.default_rng(2)
    rows = np.column_stack([rng.integers(-40, 40, 5000), rng.integers(-3, 90, 5000), rng.integers(0, 6, 5000)])
    _, first, inverse, count = np.unique(rows, axis=0, return_index=True, return_inverse=True, return_counts=True)
    _, first_1d, inverse_1d, count_1d = np.unique(packed_keys(rows), return_index=True, return_inverse=True, return_counts=True)
    np.testing.assert_array_equal(first_1d, first)
    np.testing.assert_array_equal(inverse_1d, inverse.reshape(-1))
    np.testing.assert_array_equal(count_1d, count)
    assert len(packed_keys(np.zeros((0, 3), int))) == 0


def test_packed_keys_of_rows_too_spread_out_to_pack_still_follow_their_order():
    """A cloud with one point thrown far away (a simulation blow-up in a trial's scene): the rows' span
    overflows int64, and the keys are their ranks, still grouping and ordering as the row-wise unique."""
    rows = np.array([[3, 1, 0], [2**40, 2**40, 1], [3, 1, 0], [-5, 7, 2], [3, 0, 9]])
    _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    _, first_1d, inverse_1d = np.unique(packed_keys(rows), return_index=True, return_inverse=True)
    np.testing.assert_array_equal(first_1d, first)
    np.testing.assert_array_equal(inverse_1d, inverse.reshape(-1))
    with pytest.raises(ValueError, match="integer array"):
        packed_keys(np.zeros((4, 3)))
