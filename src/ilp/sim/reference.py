"""Orbital reference DEMs derived from the truth terrain, as an orbiter would have made them.

Two kinds of synthetic product (or a real file, read as it is):

* **MOLA-like**: a geographic grid on the IAU 2015 Mars sphere (``IAU_2015:49900``) at
  ``pixels_per_degree`` (128 px/deg ≈ 463 m, the MEGDR's finest global grid, Smith et al.
  2003, PDS MGS-M-MOLA-5-MEGDR-L3-V1.0), cells aligned on whole multiples of the cell size
  like the MEGDR tiles, int16 metres with -32768 for no data. Each cell is the area mean of
  the truth plus white noise (``noise_m``) and along-track striping: one offset
  (``track_offset_m`` RMS) per north-south ground-track band ``track_spacing_m`` wide, the
  signature of the orbit-to-orbit errors that crossover adjustment leaves in the gridded
  MOLA data (Neumann et al. 2001, JGR 106, 23753).
* **HRSC-like**: a float32 grid of ``resolution_m`` (HRSC level-4 DTMs are 50-200 m, Gwinner
  et al. 2010, EPSL 294, 506) in the flight-plane CRS (stereographic on the IAU 2015 sphere),
  aligned on whole multiples of the cell size, with white noise ``noise_m``.

Area means: the truth is taken at the pyramid level with cells at most a quarter (MOLA-like)
or half (HRSC-like) of the product's (already area means, see :mod:`ilp.sim.terrain`), and
each product cell averages 8 x 8 bilinear samples of it placed uniformly in the cell (its
corners mapped through the projection). Write the result with :func:`ilp.dem.write_dem`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rasterio.crs import CRS
from rasterio.transform import Affine
from scipy import ndimage

from ilp import _validate as check
from ilp.dem import Dem, read_dem
from ilp.errors import InputError
from ilp.mars import GEOGRAPHIC_CRS, MARS_RADIUS_M
from ilp.scenario import ReferenceProductSpec

__all__ = ["NODATA", "make_reference", "reference_level"]

#: No-data value of every synthetic product.
NODATA = -32768.0
#: Bilinear samples per product cell side for the area means.
_SUBSAMPLES = 8


def reference_level(terrain: Any, cell_m: float, per_cell: float) -> int:
    """The terrain level with at least ``per_cell`` cells across a product cell of ``cell_m``."""
    return max(0, math.floor(math.log2(max(cell_m / (per_cell * terrain.resolution_m), 1.0))))


def _truth_grid(terrain: Any, bounds: tuple[float, float, float, float], level: int) -> Dem:
    """Area-mean truth heights over a rectangle, generated once (not kept in the cache)."""
    make = getattr(terrain, "synthesize", None) or terrain.window
    return make(*bounds, level=level).heights


def _sample(dem: Dem, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
    """Bilinear interpolation of cell-centre heights at plane points (edges replicated)."""
    t = dem.transform
    col = (x - t.c) / t.a - 0.5
    row = (y - t.f) / t.e - 0.5
    z = dem.array.astype(np.float64)
    return np.asarray(ndimage.map_coordinates(z, [row, col], order=1, mode="nearest"))


def _cell_means(
    dem: Dem, x_corner: NDArray[np.float64], y_corner: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Mean of the truth over each product cell given its corners in the plane.

    ``x_corner, y_corner`` are (rows + 1, cols + 1) plane coordinates of the cell corners;
    inside a cell the projection is taken as bilinear in the corners (cells are tiny against
    the sphere), and ``_SUBSAMPLES²`` points on a uniform sub-grid are averaged.
    """
    rows, cols = x_corner.shape[0] - 1, x_corner.shape[1] - 1
    u = (np.arange(_SUBSAMPLES) + 0.5) / _SUBSAMPLES
    total = np.zeros((rows, cols))
    for fv in u:
        for fu in u:
            w00, w01 = (1 - fv) * (1 - fu), (1 - fv) * fu
            w10, w11 = fv * (1 - fu), fv * fu
            xs = (
                w00 * x_corner[:-1, :-1] + w01 * x_corner[:-1, 1:]
                + w10 * x_corner[1:, :-1] + w11 * x_corner[1:, 1:]
            )  # fmt: skip
            ys = (
                w00 * y_corner[:-1, :-1] + w01 * y_corner[:-1, 1:]
                + w10 * y_corner[1:, :-1] + w11 * y_corner[1:, 1:]
            )  # fmt: skip
            total += _sample(dem, xs.ravel(), ys.ravel()).reshape(rows, cols)
    return total / _SUBSAMPLES**2


def _geographic_product(
    terrain: Any,
    frame: Any,
    spec: ReferenceProductSpec,
    bounds: tuple[float, float, float, float],
    rng: np.random.Generator,
) -> Dem:
    assert spec.pixels_per_degree is not None
    ppd = float(spec.pixels_per_degree)
    x0, y0, x1, y1 = bounds
    # The geographic box of the plane rectangle: sample its border densely.
    t = np.linspace(0.0, 1.0, 65)
    bx = np.concatenate([x0 + (x1 - x0) * t, np.full(65, x1), x1 - (x1 - x0) * t, np.full(65, x0)])
    by = np.concatenate([np.full(65, y0), y0 + (y1 - y0) * t, np.full(65, y1), y1 - (y1 - y0) * t])
    lat, lon = frame.geographic_from_plane(bx, by)
    lon0 = float(frame.lon0_deg)
    lon = lon0 + (np.asarray(lon) - lon0 + 180.0) % 360.0 - 180.0  # no wrap inside the box
    r_top = math.ceil(float(np.max(lat)) * ppd)
    r_bottom = math.floor(float(np.min(lat)) * ppd)
    c_left = math.floor(float(np.min(lon)) * ppd)
    c_right = math.ceil(float(np.max(lon)) * ppd)
    rows, cols = r_top - r_bottom, c_right - c_left
    if rows * cols > 40_000_000:
        raise InputError(f"reference product of {rows} x {cols} cells is too large")
    lat_edges = (r_top - np.arange(rows + 1)) / ppd
    lon_edges = (c_left + np.arange(cols + 1)) / ppd
    lat_c = np.clip(lat_edges, -90.0, 90.0)
    xc, yc = frame.plane_from_geographic(
        np.repeat(lat_c[:, None], cols + 1, axis=1), np.repeat(lon_edges[None, :], rows + 1, axis=0)
    )
    xc, yc = np.asarray(xc, np.float64), np.asarray(yc, np.float64)
    cell_m = (
        math.radians(1.0 / ppd)
        * MARS_RADIUS_M
        * max(math.cos(math.radians(min(abs(float(np.max(lat))), 89.0))), 0.05)
    )
    # Truth cells of a quarter product cell: 0.4 m RMS from the exact means (tests), of
    # which 0.3 m is the int16 rounding.
    level = reference_level(terrain, cell_m, 4.0)
    pad = 2.0 * terrain.resolution_m * 2**level
    truth = _truth_grid(
        terrain, (xc.min() - pad, yc.min() - pad, xc.max() + pad, yc.max() + pad), level
    )
    mean = _cell_means(truth, xc, yc)
    values = mean + rng.normal(0.0, spec.noise_m, mean.shape) if spec.noise_m > 0 else mean
    if spec.track_offset_m > 0:
        # One offset per north-south ground-track band, by the band of the cell centre.
        x_mid = 0.25 * (xc[:-1, :-1] + xc[:-1, 1:] + xc[1:, :-1] + xc[1:, 1:])
        band = np.floor(x_mid / spec.track_spacing_m).astype(np.int64)
        lo = int(band.min())
        offsets = rng.normal(0.0, spec.track_offset_m, int(band.max()) - lo + 1)
        values = values + offsets[band - lo]
    out = np.full(values.shape, NODATA)
    ok = np.isfinite(values)
    out[ok] = np.clip(np.rint(values[ok]), -32767, 32767)
    transform = Affine(1.0 / ppd, 0.0, c_left / ppd, 0.0, -1.0 / ppd, r_top / ppd)
    crs = CRS.from_user_input(GEOGRAPHIC_CRS)
    return Dem(out.astype(np.int16), transform, crs, NODATA)


def _plane_product(
    terrain: Any,
    frame: Any,
    spec: ReferenceProductSpec,
    bounds: tuple[float, float, float, float],
    rng: np.random.Generator,
) -> Dem:
    assert spec.resolution_m is not None
    r = float(spec.resolution_m)
    x0, y0, x1, y1 = bounds
    c_left, c_right = math.floor(x0 / r), math.ceil(x1 / r)
    r_bottom, r_top = math.floor(y0 / r), math.ceil(y1 / r)
    rows, cols = r_top - r_bottom, c_right - c_left
    if rows * cols > 40_000_000:
        raise InputError(f"reference product of {rows} x {cols} cells is too large")
    xe = (c_left + np.arange(cols + 1)) * r
    ye = (r_top - np.arange(rows + 1)) * r
    xc = np.repeat(xe[None, :], rows + 1, axis=0)
    yc = np.repeat(ye[:, None], cols + 1, axis=1)
    # Half a product cell: ~1 m RMS from the exact means, well under an HRSC DTM's noise,
    # at a quarter of the cost of finer cells over a long strip.
    level = reference_level(terrain, r, 2.0)
    pad = 2.0 * terrain.resolution_m * 2**level
    truth = _truth_grid(terrain, (xe[0] - pad, ye[-1] - pad, xe[-1] + pad, ye[0] + pad), level)
    values = _cell_means(truth, xc, yc)
    if spec.noise_m > 0:
        values = values + rng.normal(0.0, spec.noise_m, values.shape)
    out = np.where(np.isfinite(values), values, NODATA).astype(np.float32)
    transform = Affine(r, 0.0, c_left * r, 0.0, -r, r_top * r)
    crs = CRS.from_wkt(frame.crs.to_wkt())
    return Dem(out, transform, crs, NODATA)


def make_reference(
    terrain: Any,
    frame: Any,
    spec: ReferenceProductSpec,
    bounds_plane: tuple[float, float, float, float],
    rng: np.random.Generator,
) -> Dem:
    """One orbital reference DEM over a flight-plane rectangle.

    Parameters
    ----------
    terrain : SyntheticTerrain or FileTerrain
        The truth.
    frame : ilp.mars.FlightFrame
        The flight frame (plane <-> geographic, and the plane's CRS).
    spec : ReferenceProductSpec
        The product: ``pixels_per_degree`` for a MOLA-like geographic grid, ``resolution_m``
        for an HRSC-like grid in the flight-plane CRS, or ``source`` "file".
    bounds_plane : (x_min, y_min, x_max, y_max)
        Area to cover, flight-plane metres (the caller includes ``spec.margin_m``); the
        product's cells cover it.
    rng : numpy.random.Generator
        The product's noise stream.

    Returns
    -------
    Dem
        int16 (MOLA-like) or float32 (HRSC-like) heights in metres above the Mars sphere,
        nodata -32768, or the file's DEM as read.

    Raises
    ------
    InputError
        For bad bounds, a product too large (over 4e7 cells) or an unreadable file.
    """
    if spec.source == "file":
        if spec.path is None:
            raise InputError("a file reference product needs a path")
        return read_dem(spec.path)
    bounds = check.bounds("bounds_plane", bounds_plane)
    if spec.pixels_per_degree is not None:
        return _geographic_product(terrain, frame, spec, bounds, rng)
    return _plane_product(terrain, frame, spec, bounds, rng)
