"""The truth comparisons of on-board DEMs: co-registration, mosaic error, footprint cover."""

from __future__ import annotations

import numpy as np
import pytest
from rasterio.transform import Affine

from ilp.dem import Dem
from ilp.onboard.mapping.grid import grid_points
from ilp.onboard.mapping.mosaic import DemMosaic
from ilp.scenario import load_scenario
from ilp.sim.evaluate import (
    TruthSurface,
    coregister,
    footprint_completeness,
    mosaic_error,
    tile_error,
    truth_level,
)
from ilp.sim.terrain import make_terrain

CELL = 4.0


def _surface() -> tuple[TruthSurface, Dem]:
    """A smooth two-scale surface on a 4 m grid, 0..4000 m square."""
    n = 1000
    xs = (np.arange(n) + 0.5) * CELL
    ys = (np.arange(n)[::-1] + 0.5) * CELL
    gx, gy = np.meshgrid(xs, ys)
    z = 80.0 * np.sin(gx / 310.0) * np.cos(gy / 270.0) + 15.0 * np.sin(gx / 47.0 + gy / 61.0)
    dem = Dem(z.astype(np.float32), Affine(CELL, 0, 0, 0, -CELL, n * CELL), None, None)
    return TruthSurface(dem), dem


def test_coregistration_recovers_a_known_shift_offset_and_tilt() -> None:
    truth, _ = _surface()
    rng = np.random.default_rng(1)
    x = rng.uniform(1000.0, 3000.0, 60_000)
    y = rng.uniform(1000.0, 3000.0, 60_000)
    dx, dy, dz, a, b = 17.0, -9.0, 4.5, 2e-3, -1e-3
    xm, ym = x.mean(), y.mean()
    h = truth.sample(x + dx, y + dy) + dz + a * (x - xm) + b * (y - ym)
    h += rng.normal(0.0, 0.5, h.size)
    err = coregister(x, y, h, truth)
    assert err.shift_m == pytest.approx((dx, dy, dz), abs=0.15)
    assert err.tilt == pytest.approx((a, b), abs=1e-5)
    assert err.rmse_coregistered_m == pytest.approx(0.5, rel=0.05)
    assert err.rmse_m > 5.0  # the raw difference sees the shift, offset and tilt


def test_gross_errors_stay_in_the_rmse_but_not_in_the_fit() -> None:
    truth, _ = _surface()
    rng = np.random.default_rng(2)
    x = rng.uniform(1000.0, 3000.0, 20_000)
    y = rng.uniform(1000.0, 3000.0, 20_000)
    h = truth.sample(x + 5.0, y) + rng.normal(0.0, 1.0, x.size)
    h[:200] += 300.0  # 1 % blunders
    err = coregister(x, y, h, truth)
    assert err.shift_m[0] == pytest.approx(5.0, abs=0.2)
    # sqrt(0.99 · 1 + 0.01 · 300²) ≈ 30 m: the blunders are reported, not hidden.
    assert err.rmse_coregistered_m == pytest.approx(30.0, rel=0.05)


def test_tile_and_mosaic_error_against_the_synthetic_truth() -> None:
    sc = load_scenario("scenarios/mars-default.yaml")
    terrain = make_terrain(sc.terrain, 1.4, seed=3)
    cell = 5.6
    win = terrain.window(0.0, 0.0, 1400.0, 1400.0, truth_level(terrain, cell))
    truth = TruthSurface(win.heights)
    rng = np.random.default_rng(4)
    n = 200_000
    pts = np.column_stack([rng.uniform(0.0, 1400.0, n), rng.uniform(0.0, 1400.0, n)])
    # Points measured 6 m east of where they are, 2 m too high, 1 m noise.
    z = truth.sample(pts[:, 0] + 6.0, pts[:, 1]) + 2.0 + rng.normal(0.0, 1.0, n)
    points = np.column_stack([pts, z])
    ok = np.isfinite(z)
    tile = grid_points(points[ok], np.ones(ok.sum()), (0.0, 0.0, 1400.0, 1400.0), cell)
    err = tile_error(tile.dem, tile.valid & ~tile.filled, terrain)
    assert err is not None
    assert err.shift_m[0] == pytest.approx(6.0, abs=0.5)
    assert err.shift_m[2] == pytest.approx(2.0, abs=0.3)
    assert err.rmse_coregistered_m < 1.5
    mosaic = DemMosaic(cell, chunk_cells=64)
    mosaic.add(tile)
    written = []
    record = mosaic_error(mosaic.chunks(), terrain, lambda d, e: written.append(e))
    assert record["cells"] == int(np.count_nonzero(tile.valid))
    assert record["rmse_m"] == pytest.approx(err.rmse_m, rel=0.1)
    assert sum(int(np.isfinite(e).sum()) for e in written) == record["cells"]


def test_footprint_completeness_of_a_half_covered_square() -> None:
    valid = np.zeros((100, 100), np.uint8)
    valid[:, :50] = 1  # west half measured
    valid[:10, 50:] = 2  # a filled strip
    transform = Affine(10.0, 0, 0, 0, -10.0, 1000.0)
    square = np.array([[0.0, 0.0], [1000.0, 0.0], [1000.0, 1000.0], [0.0, 1000.0]])
    measured, anyvalid = footprint_completeness(square, valid, transform)
    assert measured == pytest.approx(0.5, abs=0.02)
    assert anyvalid == pytest.approx(0.55, abs=0.02)
    outside = square + 5000.0
    assert footprint_completeness(outside, valid, transform) == (0.0, 0.0)


def test_coregistration_takes_out_a_large_vertical_offset() -> None:
    truth, _ = _surface()
    rng = np.random.default_rng(5)
    x = rng.uniform(1000.0, 3000.0, 20_000)
    y = rng.uniform(1000.0, 3000.0, 20_000)
    h = truth.sample(x - 30.0, y + 12.0) + 450.0 + rng.normal(0.0, 2.0, x.size)
    err = coregister(x, y, h, truth)
    assert err.shift_m == pytest.approx((-30.0, 12.0, 450.0), abs=0.5)
    assert err.rmse_coregistered_m == pytest.approx(2.0, rel=0.05)


def test_truth_sampling_agrees_with_scipy_map_coordinates() -> None:
    from scipy.ndimage import map_coordinates

    from ilp.sim.evaluate import _bilinear

    rng = np.random.default_rng(3)
    arr = rng.normal(size=(70, 90))
    row = np.concatenate([rng.uniform(-2.0, 72.0, 20_000), [0.0, 69.0, 69.0, 0.0, 68.999999]])
    col = np.concatenate([rng.uniform(-2.0, 92.0, 20_000), [0.0, 89.0, 0.0, 89.0, 88.999999]])
    ref = map_coordinates(arr, np.vstack([row, col]), order=1, mode="constant", cval=np.nan)
    got = _bilinear(arr, row, col)
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    assert np.nanmax(np.abs(got - ref)) < 1e-12
