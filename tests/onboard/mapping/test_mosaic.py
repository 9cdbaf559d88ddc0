"""Fusion of DEM tiles into the growing mosaic."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ilp.dem import read_dem
from ilp.errors import InputError
from ilp.mars import flight_plane_crs
from ilp.onboard.mapping.grid import grid_ortho, grid_points
from ilp.onboard.mapping.mosaic import DemMosaic

CELL = 10.0


def _tile(bounds, seed: int, sigma: float = 3.0, crs=None):
    rng = np.random.default_rng(seed)
    n = 30_000
    x = rng.uniform(bounds[0], bounds[2], n)
    y = rng.uniform(bounds[1], bounds[3], n)
    z = -2500.0 + 0.1 * x + rng.normal(0.0, sigma, n)
    pts = np.column_stack([x, y, z])
    return grid_points(pts, np.full(n, sigma), bounds, CELL, crs), grid_ortho(
        pts, np.full(n, 0.25), bounds, CELL, crs
    )


def test_overlap_sigma_drops_by_sqrt2_and_extent_grows(tmp_path: Path) -> None:
    crs = flight_plane_crs(32.0, 20.0)
    a, oa = _tile((0.0, 0.0, 600.0, 400.0), 1, crs=crs)
    b, ob = _tile((300.0, -200.0, 900.0, 200.0), 2, crs=crs)
    mosaic = DemMosaic(CELL, crs, chunk_cells=32, max_chunks=4, spill_dir=tmp_path / "spill")
    mosaic.add(a, oa)
    mosaic.add(b, ob)
    out = mosaic.to_dem()
    x0, y0, x1, y1 = out.bounds
    assert x0 <= 0.0 and y0 <= -200.0 and x1 >= 900.0 and y1 >= 400.0
    xs, ys = out.dem.cell_centers()
    gx, gy = np.meshgrid(xs, ys)
    both = (gx > 300) & (gx < 600) & (gy > 0) & (gy < 200)
    only_a = (gx < 300) & (gy > 200) & (gy < 400)
    ratio = np.median(out.sigma[only_a]) / np.median(out.sigma[both])
    assert ratio == pytest.approx(np.sqrt(2.0), rel=0.1)
    err = out.dem.as_float() - (-2500.0 + 0.1 * gx)
    assert np.std(err[both]) < 1.2 * np.median(out.sigma[both])
    assert np.all(out.count[both] == 2)
    assert out.valid[both | only_a].all()
    assert mosaic.dropped_chunks == 0
    paths = mosaic.write(tmp_path / "out")
    dem = read_dem(paths["dem"])
    assert dem.shape == out.shape and dem.crs is not None
    assert np.allclose(read_dem(paths["sigma"]).as_float(), out.sigma, equal_nan=True)
    assert set(np.unique(read_dem(paths["valid"]).array)) <= {0, 1, 2}
    ortho = read_dem(paths["ortho"]).as_float()
    assert np.nanmax(np.abs(ortho - 0.25)) < 1e-6


def test_off_lattice_and_wrong_cell_rejected() -> None:
    tile, _ = _tile((5.0, 0.0, 305.0, 300.0), 3)
    with pytest.raises(InputError, match="lattice"):
        DemMosaic(CELL).add(tile)
    with pytest.raises(InputError, match="cell"):
        DemMosaic(5.0).add(_tile((0.0, 0.0, 300.0, 300.0), 3)[0])
    with pytest.raises(InputError, match="empty"):
        DemMosaic(CELL).to_dem()


def test_a_window_is_the_mosaic_cut_to_it(tmp_path: Path) -> None:
    crs = flight_plane_crs(32.0, 20.0)
    mosaic = DemMosaic(CELL, crs, chunk_cells=16, max_chunks=2, spill_dir=tmp_path / "spill")
    for k, bounds in enumerate([(0.0, 0.0, 600.0, 400.0), (300.0, -200.0, 900.0, 200.0)]):
        mosaic.add(*_tile(bounds, k))
    whole = mosaic.to_dem().dem
    # Spanning several chunks (some spilled), off the lattice, reaching past the data.
    win = mosaic.window((155.0, -95.0, 1234.0, 333.0))
    assert win.crs is not None and win.resolution == (CELL, CELL)
    x0, y0, x1, y1 = win.bounds
    assert (x0, y0, x1, y1) == (150.0, -100.0, 1240.0, 340.0)
    col = round((x0 - whole.bounds[0]) / CELL)
    row = round((whole.bounds[3] - y1) / CELL)
    inside = whole.as_float()[row : row + win.shape[0], col : col + win.shape[1]]
    part = win.as_float()[: inside.shape[0], : inside.shape[1]]
    assert np.array_equal(part, inside, equal_nan=True) and np.isfinite(part).any()
    assert np.isnan(win.as_float()[:, inside.shape[1] :]).all()  # east of every chunk
    with pytest.raises(InputError, match="bounds"):
        mosaic.window((5.0, 0.0, 5.0, 10.0))
