"""The z-buffer preview's memory bound (chunks of candidates, bands of rows) changes no pixel."""

import numpy as np

from rigjax import preview


def test_rasterize_is_the_same_in_any_chunks_and_bands():
    rng = np.random.default_rng(7)
    W, H, n = 90, 70, 120
    P = np.c_[rng.uniform(-5, W + 5, n), rng.uniform(-5, H + 5, n), rng.uniform(0, 1, n)]
    F = rng.integers(0, n, (150, 3))
    F = np.concatenate([F, F[:20]])  # the same faces again: exact depth ties everywhere they cover
    cols, shade = rng.uniform(size=(n, 3)), rng.uniform(0.3, 1.0, len(F))
    img, face = preview.rasterize(P, F, (W, H), cols, shade, chunk=10**8)  # one chunk, one band
    for chunk in (37, 500, 4000):  # bands of 2 * chunk // W rows: 1, 11 and 70
        i2, f2 = preview.rasterize(P, F, (W, H), cols, shade, chunk=chunk)
        np.testing.assert_array_equal(f2, face)
        np.testing.assert_array_equal(i2, img)
    # A tie goes to the later face: the copies win wherever the originals would show.
    orig = np.isin(face, np.arange(20))
    assert not orig.any() and np.isin(face, np.arange(150, 170)).any()
