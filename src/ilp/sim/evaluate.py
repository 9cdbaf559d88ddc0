"""The on-board DEM against the simulator's truth.

Two views of the error, because a DEM built from estimated poses inherits their drift:

* **absolute**: the DEM minus the true surface at the same flight-plane coordinates, which
  mixes the DEM's own error with the navigation error (a drift of hundreds of metres over
  100 km shifts the map by that much);
* **co-registered**: the error left after the best rigid shift and tilt of the DEM onto the
  truth, the usual way DEMs are compared (Nuth & Kääb 2011, *The Cryosphere* 5, 271:
  iterate the horizontal shift from the height differences and the terrain gradient). That is
  the DEM generation's own accuracy, the figure the ≤ 2 × GSD target concerns.

The truth is sampled bilinearly from terrain windows at about half the DEM cell.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from matplotlib.path import Path as PolygonPath
from numpy.typing import NDArray

from ilp.dem import Dem
from ilp.sim.terrain import Terrain

__all__ = [
    "Placement",
    "TileError",
    "TruthSurface",
    "coregister",
    "footprint_completeness",
    "mosaic_error",
    "tile_error",
    "truth_level",
]

#: Co-registration iterations (the shift converges in 3–4 on rough ground).
_ITERATIONS = 6
#: Cells the shift and tilt are fitted on (an even subsample of larger DEMs).
_FIT_CELLS = 40_000
#: Residuals beyond this many robust sigmas are left out of the fit (never out of the RMSE).
_FIT_CLIP = 4.0


@dataclass(frozen=True)
class Placement:
    """Where the navigator put a frame: true ground points move by the navigation error.

    ``placed = (xy - true_centre) @ rotation.T + estimated_centre``, the rotation being the
    heading error (headings clockwise from +y).
    """

    true_centre: NDArray[np.float64]
    estimated_centre: NDArray[np.float64]
    rotation: NDArray[np.float64]

    @staticmethod
    def identity() -> Placement:
        """No navigation error."""
        zero = np.zeros(2)
        return Placement(zero, zero, np.eye(2))

    def __call__(self, xy_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Points (n, 2) of the true ground in the map the navigator built."""
        out: NDArray[np.float64] = (
            np.asarray(xy_m, np.float64) - self.true_centre
        ) @ self.rotation.T + self.estimated_centre
        return out

    @staticmethod
    def of(row: Mapping[str, Any]) -> Placement:
        """The navigation error of a localised frame's trajectory row (``true_x_m``,
        ``true_y_m``, ``est_x_m``, ``est_y_m``, ``true_heading_deg``, ``est_heading_deg``)."""
        d = math.radians(float(row["est_heading_deg"]) - float(row["true_heading_deg"]))
        # Headings are clockwise from +y: a heading increase turns the footprint clockwise.
        rot = np.array([[math.cos(d), math.sin(d)], [-math.sin(d), math.cos(d)]])
        c_true = np.array([row["true_x_m"], row["true_y_m"]], dtype=np.float64)
        c_est = np.array([row["est_x_m"], row["est_y_m"]], dtype=np.float64)
        return Placement(c_true, c_est, rot)


def truth_level(terrain: Terrain, cell_m: float) -> int:
    """Terrain level whose cells are about half the DEM cell (finer, never coarser)."""
    return max(0, round(math.log2(max(cell_m / terrain.resolution_m, 1.0))) - 1)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _bilinear(
    arr: NDArray[np.float64], row: NDArray[np.float64], col: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Bilinear values of ``arr`` at fractional (row, col) cell-centre indices, NaN outside
    [0, n - 1] (scipy's ``map_coordinates(order=1, mode="constant", cval=nan)``, in one pass
    with no GIL: a fifth of its time, so the truth checks keep up with the flight)."""
    nr, nc = arr.shape
    out = np.empty(row.size)
    for k in range(row.size):
        r, c = row[k], col[k]
        if not (r >= 0.0 and c >= 0.0 and r <= nr - 1 and c <= nc - 1):
            out[k] = np.nan
            continue
        r0 = min(int(r), nr - 2) if nr > 1 else 0
        c0 = min(int(c), nc - 2) if nc > 1 else 0
        fr, fc = r - r0, c - c0
        r1, c1 = min(r0 + 1, nr - 1), min(c0 + 1, nc - 1)
        top = (1.0 - fc) * arr[r0, c0] + fc * arr[r0, c1]
        bottom = (1.0 - fc) * arr[r1, c0] + fc * arr[r1, c1]
        out[k] = (1.0 - fr) * top + fr * bottom
    return out


class TruthSurface:
    """Bilinear truth heights and gradients over one terrain window."""

    def __init__(self, heights: Dem) -> None:
        self.h = heights.as_float()
        self.t = heights.transform
        cell = heights.transform.a
        gy, gx = np.gradient(self.h, cell)
        self.gx, self.gy = gx, -gy  # rows run south

    def sample(
        self, x: NDArray[np.float64], y: NDArray[np.float64], field: str = "h"
    ) -> NDArray[np.float64]:
        """Heights (``"h"``) or gradients (``"gx"``, ``"gy"``) at points; NaN outside."""
        arr = np.ascontiguousarray(getattr(self, field), dtype=np.float64)
        col = (np.asarray(x, np.float64) - self.t.c) / self.t.a - 0.5
        row = (np.asarray(y, np.float64) - self.t.f) / self.t.e - 0.5
        return _bilinear(arr, row.ravel(), col.ravel()).reshape(np.shape(row))


@dataclass(frozen=True)
class TileError:
    """Error of one DEM against the truth.

    ``rmse_m`` is absolute, ``rmse_coregistered_m`` after the fitted ``shift_m`` (dx, dy, dz)
    and ``tilt`` (dz/dx, dz/dy); ``cells`` the valid cells compared.
    """

    cells: int
    rmse_m: float
    bias_m: float
    rmse_coregistered_m: float
    shift_m: tuple[float, float, float]
    tilt: tuple[float, float]


def coregister(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    h: NDArray[np.float64],
    truth: TruthSurface,
    shift_guess_xy: tuple[float, float] = (0.0, 0.0),
) -> TileError:
    """Fit ``h(x, y) ≈ h_true(x + dx, y + dy) + dz + a (x − x̄) + b (y − ȳ)``, Gauss–Newton.

    Parameters
    ----------
    x, y, h : ndarray of shape (N,)
        DEM cell centres and heights (valid cells only), metres.
    truth : TruthSurface
        The true surface around them (wide enough for the shift).
    shift_guess_xy : tuple of float
        Starting horizontal shift (the navigation error where it is known).
    """
    n = int(h.size)
    raw = h - truth.sample(x, y)
    ok_raw = np.isfinite(raw)
    rmse = float(np.sqrt(np.mean(raw[ok_raw] ** 2))) if ok_raw.any() else math.nan
    bias = float(np.mean(raw[ok_raw])) if ok_raw.any() else math.nan
    xm, ym = float(np.mean(x)), float(np.mean(y))
    p = np.array([shift_guess_xy[0], shift_guess_xy[1], 0.0, 0.0, 0.0])
    # Fit on an even subsample (five parameters need far fewer cells); the RMSE uses all.
    stride = max(1, n // _FIT_CELLS)
    fx, fy, fh = x[::stride], y[::stride], h[::stride]
    for _ in range(_ITERATIONS):
        xs, ys = fx + p[0], fy + p[1]
        res = fh - truth.sample(xs, ys) - p[2] - p[3] * (fx - xm) - p[4] * (fy - ym)
        ok = np.isfinite(res)
        if ok.sum() < 10:
            break
        med = float(np.median(res[ok]))
        mad = float(np.median(np.abs(res[ok] - med))) * 1.4826
        fit = ok & (np.abs(res - med) <= _FIT_CLIP * max(mad, 1e-6))
        gx = truth.sample(xs[fit], ys[fit], "gx")
        gy = truth.sample(xs[fit], ys[fit], "gy")
        jac = np.column_stack([gx, gy, np.ones(gx.size), fx[fit] - xm, fy[fit] - ym])
        good = np.all(np.isfinite(jac), axis=1)
        step, *_ = np.linalg.lstsq(jac[good], res[fit][good], rcond=None)
        p = p + step
        if np.hypot(step[0], step[1]) < 1e-3 and abs(step[2]) < 1e-3:
            break
    xs, ys = x + p[0], y + p[1]
    res = h - truth.sample(xs, ys) - p[2] - p[3] * (x - xm) - p[4] * (y - ym)
    ok = np.isfinite(res)
    rmse_c = float(np.sqrt(np.mean(res[ok] ** 2))) if ok.any() else math.nan
    return TileError(
        n,
        rmse,
        bias,
        rmse_c,
        (float(p[0]), float(p[1]), float(p[2])),
        (float(p[3]), float(p[4])),
    )


def _valid_cells(dem: Dem, valid: NDArray[np.bool_]) -> tuple[NDArray, NDArray, NDArray]:
    xs, ys = dem.cell_centers()
    rr, cc = np.nonzero(valid & np.isfinite(dem.array))
    return xs[cc], ys[rr], dem.array[rr, cc].astype(np.float64)


def tile_error(
    dem: Dem,
    valid: NDArray[np.bool_],
    terrain: Terrain,
    shift_guess_xy: tuple[float, float] = (0.0, 0.0),
    margin_frac: float = 0.1,
) -> TileError | None:
    """Absolute and co-registered error of one DEM tile (``None`` with no valid cell).

    ``shift_guess_xy`` is where the truth is expected relative to the tile (true minus
    estimated camera position of the pair's reference frame); the truth is taken over the
    tile grown by that shift and ``margin_frac`` of its size (room for the fitted shift).
    """
    x, y, h = _valid_cells(dem, valid)
    if h.size == 0:
        return None
    truth = _truth_around(dem, terrain, shift_guess_xy, margin_frac)
    return coregister(x, y, h, truth, shift_guess_xy)


def _truth_around(
    dem: Dem, terrain: Terrain, shift_guess_xy: tuple[float, float], margin_frac: float = 0.1
) -> TruthSurface:
    """The truth over a DEM's bounds grown by the expected shift and a margin for the fit."""
    x0, y0, x1, y1 = dem.bounds
    pad = margin_frac * max(x1 - x0, y1 - y0) + math.hypot(*shift_guess_xy)
    level = truth_level(terrain, dem.transform.a)
    return TruthSurface(terrain.window(x0 - pad, y0 - pad, x1 + pad, y1 + pad, level).heights)


def mosaic_error(
    chunks: Iterable[tuple[Dem, dict[str, NDArray[Any]]]],
    terrain: Terrain,
    write: Any = None,
    shift_guess: Any = None,
) -> dict[str, Any]:
    """Error of a mosaic against the truth, chunk by chunk: absolute and co-registered.

    Parameters
    ----------
    chunks : iterable of (Dem, dict)
        :meth:`ilp.onboard.mapping.mosaic.DemMosaic.chunks`.
    terrain : Terrain
        The truth.
    write : callable, optional
        Called with ``(chunk Dem, error array float32)`` for each chunk (to write an error
        raster as it goes).
    shift_guess : callable, optional
        ``(x, y) -> (dx, dy)``: where the truth is expected relative to the mosaic near a
        point (the navigation error there), to start each chunk's co-registration from.

    Returns
    -------
    dict
        ``cells``, ``rmse_m``, ``bias_m``, ``p95_abs_m`` over measured and filled cells,
        ``rmse_measured_m`` over measured cells only, ``rmse_coregistered_m`` (each chunk
        co-registered on its own, RMS over all cells) and the median tile ``scatter_m``.
    """
    sq = sq_meas = sq_coreg = total = 0.0
    n = n_meas = n_coreg = 0
    abs_err: list[NDArray[np.float32]] = []
    scatter: list[NDArray[np.float64]] = []
    for dem, fused in chunks:
        valid = fused["valid"]
        if not valid.any():
            continue
        x0, y0, x1, y1 = dem.bounds
        guess = (0.0, 0.0) if shift_guess is None else shift_guess(0.5 * (x0 + x1), 0.5 * (y0 + y1))
        # One truth window serves the absolute error and the co-registration.
        truth = _truth_around(dem, terrain, guess)
        xs, ys = dem.cell_centers()
        gx, gy = np.meshgrid(xs, ys)
        err = (dem.as_float() - truth.sample(gx.ravel(), gy.ravel()).reshape(gx.shape)).astype(
            np.float32
        )
        err[~valid] = np.nan
        if write is not None:
            write(dem, err)
        ok = np.isfinite(err)
        meas = ok & ~fused["filled"]
        e = err[ok].astype(np.float64)
        sq += float(np.sum(e * e))
        total += float(np.sum(e))
        n += int(e.size)
        em = err[meas].astype(np.float64)
        sq_meas += float(np.sum(em * em))
        n_meas += int(em.size)
        abs_err.append(np.abs(err[ok]))
        cx, cy, ch = _valid_cells(dem, valid)
        coreg = coregister(cx, cy, ch, truth, guess)
        if math.isfinite(coreg.rmse_coregistered_m):
            sq_coreg += coreg.rmse_coregistered_m**2 * coreg.cells
            n_coreg += coreg.cells
        s = fused["scatter"]
        scatter.append(s[np.isfinite(s)].astype(np.float64))
    if n == 0:
        return {"cells": 0}
    p95 = float(np.percentile(np.concatenate(abs_err), 95.0))
    all_scatter = np.concatenate(scatter) if scatter else np.zeros(0)
    return {
        "cells": n,
        "rmse_m": math.sqrt(sq / n),
        "bias_m": total / n,
        "p95_abs_m": p95,
        "rmse_measured_m": math.sqrt(sq_meas / n_meas) if n_meas else None,
        "rmse_coregistered_m": math.sqrt(sq_coreg / n_coreg) if n_coreg else None,
        "scatter_m_median": float(np.median(all_scatter)) if all_scatter.size else None,
    }


def footprint_completeness(
    polygon_xy: NDArray[np.float64], valid: NDArray[np.uint8], dem_transform: Any, n: int = 64
) -> tuple[float, float]:
    """Fractions of a ground polygon covered by measured (and by any valid) DEM cells.

    ``valid`` is the mosaic's validity raster (0 empty, 1 measured, 2 filled) on
    ``dem_transform``; the polygon is sampled on an ``n`` × ``n`` grid over its bounds.
    """
    lo, hi = polygon_xy.min(axis=0), polygon_xy.max(axis=0)
    gx, gy = np.meshgrid(
        np.linspace(lo[0], hi[0], n + 2)[1:-1], np.linspace(lo[1], hi[1], n + 2)[1:-1]
    )
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    inside = PolygonPath(polygon_xy).contains_points(pts)
    pts = pts[inside]
    if pts.size == 0:
        return 0.0, 0.0
    col = np.floor((pts[:, 0] - dem_transform.c) / dem_transform.a).astype(np.int64)
    row = np.floor((pts[:, 1] - dem_transform.f) / dem_transform.e).astype(np.int64)
    rows, cols = valid.shape
    on = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
    v = np.zeros(len(pts), np.uint8)
    v[on] = valid[row[on], col[on]]
    return float(np.mean(v == 1)), float(np.mean(v > 0))
