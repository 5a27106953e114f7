"""The renderer's texture lookup is scipy's order-1 ``map_coordinates`` bit for bit."""

import numpy as np
from scipy.ndimage import map_coordinates

from reefcensus.simulate.world import bilinear_nearest


def test_bilinear_nearest_equals_map_coordinates_bit_for_bit():
    rng = np.random.default_rng(3)
    grid = rng.uniform(0, 255, (40, 50, 3))
    n = 20_000
    row = rng.uniform(-1.5, 40.5, n)  # beyond both edges: scipy's 'nearest'
    col = rng.uniform(-1.5, 50.5, n)
    row[:500], col[:500] = np.round(row[:500]), np.round(col[:500])  # exact grid nodes
    row[500:600] = 1e-17  # a fraction below eps(1): scipy's weight 1 - (1 - frac)
    got = bilinear_nearest(grid, row, col)
    for k in range(3):
        want = map_coordinates(grid[..., k], [row, col], order=1, mode="nearest")
        assert np.array_equal(got[:, k], want)
