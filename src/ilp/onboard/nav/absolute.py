"""Absolute localisation: match the balloon's own DEM against an orbital reference DEM.

The local DEM (the on-board mosaic, or a window of it) carries the navigation's drift in its
georeference and an unknown vertical offset and tilt in its heights. :func:`locate` finds the
horizontal shift that puts it on the reference (MOLA-like, HRSC-like or any DEM GDAL reads):

1. **One grid.** The matching grid has the reference's cell (its finer side, in the local
   CRS's metres) and lies in the local DEM's CRS. The local DEM is brought onto it by area
   means (``rasterio.warp`` ``average``; a matching cell needs half of its area measured); the
   reference by area means when it is finer than the grid, bilinear otherwise. No-data masks
   follow every step. Both DEMs without a CRS are taken to share units.
2. **Structure, not heights.** Matching runs on feature maps that an offset and a tilt do not
   change: by default the two height gradients (a tilt adds a constant that the normalised
   correlation removes); :func:`morphometric_features` adds one map per terrain class of
   :mod:`ilp.morphometry`. Any other ``features`` function can be passed in: it takes heights
   with NaN holes and returns ``(channels, rows, cols)`` maps. Both grids are smoothed
   first (``smoothing_m``) where the reference's cell is fine enough for its noise to
   dominate the gradients.
3. **Search.** The masked normalised cross-correlation of Padfield (2012, IEEE TIP 21,
   2706-2718) over every shift within ``search_radius_m``, all channels in one coefficient,
   computed with real FFTs: a coarse level (cells 2^k times the grid's, so the search spans at
   most ``max_search_cells``) finds the peak over the whole region, the grid's own level
   refines it within two coarse cells.
4. **Refinement.** Gauss-Newton least squares on the heights themselves (Lucas-Kanade): local
   height = reference height at the shifted position (cubic spline) + offset + tilt, with
   Huber weights; the shift's covariance is the inverse normal matrix times the residual
   variance, inflated for the residuals' spatial correlation (lag-one, per axis).
5. **Refusal.** No fix unless every test passes (see :class:`LocateConfig`): enough matched
   cells, enough relief, a high and distinct peak (secondary peak outside the primary's
   lobe below a ratio of it), enough overlap, a refinement that converged near the peak and
   a small sigma. False fixes are worse than none.

Conventions: ``shift_m = (dx, dy)`` in the local CRS's units is the correction to **add** to
the local DEM's georeference (a point the local DEM puts at ``p`` is at ``p + shift`` on the
reference). Rows of every grid run north to south.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import scipy.fft as sfft
from numpy.typing import NDArray
from pyproj import CRS as ProjCRS
from pyproj import Transformer
from rasterio.crs import CRS
from rasterio.transform import Affine
from rasterio.warp import Resampling, reproject, transform_bounds
from scipy import ndimage

from ilp import _validate as check
from ilp.dem import Dem
from ilp.errors import InputError
from ilp.mars import flight_plane_crs
from ilp.morphometry import features as feature_classes

__all__ = [
    "FeatureFn",
    "LocateConfig",
    "LocateResult",
    "gradient_features",
    "locate",
    "masked_ncc",
    "morphometric_features",
    "reference_ground",
]

FeatureFn = Callable[[NDArray[np.float64], float], NDArray[np.float64]]
"""Feature maps of a height grid: ``f(heights (rows, cols) m with NaN, cell m)`` returns
``(channels, rows, cols)`` float maps, NaN where undefined."""


def gradient_features(z: NDArray[np.float64], cell: float) -> NDArray[np.float64]:
    """The two height gradients by central differences: invariant to an offset, and a tilt
    only adds a constant.

    Parameters
    ----------
    z : ndarray of shape (rows, cols)
        Heights (m), NaN for no data.
    cell : float
        Cell size (m).

    Returns
    -------
    ndarray of shape (2, rows, cols)
        East and north slopes (m/m); NaN on the border and next to holes.
    """
    out = np.full((2, *z.shape), np.nan)
    out[0, :, 1:-1] = (z[:, 2:] - z[:, :-2]) / (2.0 * cell)
    out[1, 1:-1, :] = (z[:-2, :] - z[2:, :]) / (2.0 * cell)
    return out


#: The non-planar classes of :mod:`ilp.morphometry` (pit, channel, pass, ridge, peak).
_FEATURE_CODES = (2, 3, 4, 5, 6)


def morphometric_features(z: NDArray[np.float64], cell: float) -> NDArray[np.float64]:
    """The two gradients and one indicator map per terrain class (the paper's feature match).

    The classes are :func:`ilp.morphometry.features` over 3 x 3 cells with a 1 deg slope
    tolerance and the curvature tolerance that makes 30 % of the cells features (the same
    share on both DEMs, whatever their noise). Each indicator (1 where the class is, 0
    elsewhere) is scaled by the gradients' RMS, so that the classes and the gradients weigh
    alike in the one coefficient.

    Parameters
    ----------
    z : ndarray of shape (rows, cols)
        Heights (m), NaN for no data.
    cell : float
        Cell size (m).

    Returns
    -------
    ndarray of shape (7, rows, cols)
        East and north slopes, then pit, channel, pass, ridge and peak; NaN where undefined.
    """
    grads = gradient_features(z, cell)
    dem = Dem(z.astype(np.float32), Affine(cell, 0.0, 0.0, 0.0, -cell, 0.0), None, math.nan)
    if np.isfinite(z).sum() < 9:
        return np.concatenate([grads, np.full((len(_FEATURE_CODES), *z.shape), np.nan)])
    classes = feature_classes(dem, size=3, slope_tolerance=1.0, auto_fraction=0.3).classes
    scale = float(np.sqrt(np.nanmean(grads**2))) if np.isfinite(grads).any() else 1.0
    maps = [np.where(classes == 0, np.nan, (classes == k) * scale) for k in _FEATURE_CODES]
    return np.concatenate([grads, np.stack(maps)])


@dataclass(frozen=True)
class LocateConfig:
    """Settings of :func:`locate`; the refusal rule is the ``min_*``/``max_*`` fields.

    Attributes
    ----------
    search_radius_m : float
        Largest shift searched (local CRS units, m), a disc about the prior.
    max_search_cells : int
        The coarse level has at most this many cells across the search disc.
    min_cells : int
        Fewest local cells (of the level searched) with a feature value.
    min_relief_m : float
        Least RMS of the local heights about their best plane, at the grid's cell.
    min_peak : float
        Least correlation coefficient of the peak (coarse level).
    max_secondary_ratio : float
        Largest ratio of the best correlation outside the peak's lobe to the peak.
    min_overlap : float
        Least fraction of the local cells that the reference covers at the peak; shifts with
        less overlap are not considered.
    max_sigma_cells : float
        Largest 1-sigma (major axis) of the refined shift, in grid cells.
    max_refine_cells : float
        Largest move of the least-squares refinement from the correlation peak, grid cells.
    refine_fraction : float
        Least measured fraction of a grid cell for it to enter the refinement; its mean is
        taken at the centroid of its measured part. The edge cells matter: a 2.8 km wide
        strip is six MOLA cells across, and at 0.9 its partly covered edge cells were left
        out (100 cratered-plain strips of 10 km: success 91 % at 0.9, 93 % at 0.5 with the
        centroids).
    features : FeatureFn
        The feature maps that are correlated (default :func:`gradient_features`).
    smoothing_m : float
        Both height grids are smoothed by a Gaussian of this sigma (m; NaN-aware) before the
        features are taken, at each level; skipped below a third of a cell. Gradients of a
        fine, noisy reference are mostly noise (HRSC-like: 5 m noise per 50 m cell is a
        0.07 slope, four times the slope of a cratered plain); 100 m keeps the structure
        of the MOLA-like grid untouched (a quarter cell) and smooths the HRSC-like one over
        two cells.
    min_explained : float
        Least share of the local relief (variance about its best plane at the grid's cell)
        that the reference explains at the refined shift: ``1 - var(residual) / var(relief)``.
        A strip of other ground that happens to correlate still leaves most of its relief
        unexplained.
    """

    search_radius_m: float = 50_000.0
    max_search_cells: int = 512
    min_cells: int = 40
    min_relief_m: float = 2.0
    min_peak: float = 0.7
    max_secondary_ratio: float = 0.8
    min_overlap: float = 0.8
    max_sigma_cells: float = 0.5
    max_refine_cells: float = 1.5
    refine_fraction: float = 0.5
    features: FeatureFn = field(default=gradient_features)
    smoothing_m: float = 100.0
    min_explained: float = 0.5

    def __post_init__(self) -> None:
        checks = {
            "search_radius_m": self.search_radius_m,
            "max_search_cells": self.max_search_cells,
            "min_cells": self.min_cells,
            "max_sigma_cells": self.max_sigma_cells,
            "max_refine_cells": self.max_refine_cells,
        }
        for name, value in checks.items():
            check.positive(f"LocateConfig.{name}", value)
        for name, value in {
            "min_peak": self.min_peak,
            "max_secondary_ratio": self.max_secondary_ratio,
            "min_overlap": self.min_overlap,
            "refine_fraction": self.refine_fraction,
            "min_explained": self.min_explained,
        }.items():
            check.in_range(f"LocateConfig.{name}", value, 0, 1)
        check.non_negative("LocateConfig.min_relief_m", self.min_relief_m)
        check.non_negative("LocateConfig.smoothing_m", self.smoothing_m)


@dataclass(frozen=True)
class LocateResult:
    """The outcome of one :func:`locate`.

    Attributes
    ----------
    found : bool
        True when the fix passed every test of the refusal rule.
    shift_m : tuple of float
        (dx, dy) to add to the local georeference (local CRS units). Filled in (the best
        estimate) even when refused, for diagnosis; zero when no peak was found.
    covariance_m2 : ndarray of shape (2, 2)
        Covariance of the shift (units²); NaN when no refinement ran.
    sigma_m : float
        Square root of the covariance's largest eigenvalue.
    confidence : float
        Match confidence in [0, 1]: ``peak x min(1, distinctness / 0.5) x overlap``, with
        distinctness ``1 - secondary / peak``.
    reason : str or None
        Why the fix was refused (the first failed test), None when found.
    peak : float
        Correlation coefficient of the peak on the searched level.
    secondary : float
        Best correlation outside the peak's lobe on that level.
    overlap : float
        Fraction of the local cells that the reference covers at the peak.
    height_offset_m : float
        Reference minus local height at the local grid's centre after the refinement.
    explained : float
        Share of the local relief the reference explains at the refined shift (NaN when no
        refinement ran).
    height_sigma_m : float
        1-sigma of ``height_offset_m`` from the refinement's residuals (inflated for their
        spatial correlation like the shift's); the reference's own vertical error (a track's
        offset, its datum) is not in it. NaN when no refinement ran.
    tilt : tuple of float
        Local minus reference slopes (east, north) the refinement found (m/m).
    cell_m : float
        Cell of the matching grid (the reference's finer side, local units).
    search_cell_m : float
        Cell of the level the global search ran on.
    cells : int
        Local cells that entered the refinement.
    """

    found: bool
    shift_m: tuple[float, float]
    covariance_m2: NDArray[np.float64]
    sigma_m: float
    confidence: float
    reason: str | None
    peak: float
    secondary: float
    overlap: float
    height_offset_m: float
    explained: float
    height_sigma_m: float
    tilt: tuple[float, float]
    cell_m: float
    search_cell_m: float
    cells: int

    @classmethod
    def refused(cls, reason: str) -> LocateResult:
        """A refused result that carries only its reason (an input the match cannot take)."""
        return _refused(reason)

    def to_document(self, local: Dem, reference: Dem) -> dict[str, Any]:
        """The fix as a JSON-ready mapping, the object ``ilp terrain locate --json`` prints.

        Parameters
        ----------
        local, reference : Dem
            The two DEMs :func:`locate` matched (their bounds and CRSs place the fix).

        Returns
        -------
        dict
            ``found``, ``sigma_m``, ``confidence``, ``peak``, ``secondary``, ``overlap``,
            ``height_offset_m``, ``height_sigma_m``, ``cell_m`` and ``search_cell_m`` as in
            this result; when found, ``shift_m`` ``[dx, dy]`` and ``covariance_m2`` (2 x 2
            lists, local CRS units), ``center``, the local DEM's centre moved by the shift in
            the reference's CRS units (in the local ones when the DEMs have no CRS), and
            ``lat_deg``, ``lon_deg`` of that centre on the local CRS's geodetic datum;
            ``shift_m``, ``center``, ``lat_deg`` and ``lon_deg`` None otherwise, with the
            refusal's ``reason``. Every NaN is None, so the mapping is strict JSON.
        """

        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        doc: dict[str, Any] = {
            "found": bool(self.found),
            "shift_m": None,
            "center": None,
            "sigma_m": num(self.sigma_m),
            "confidence": float(self.confidence),
            "lat_deg": None,
            "lon_deg": None,
        }
        if self.found:
            x0, y0, x1, y1 = local.bounds
            cx = 0.5 * (x0 + x1) + self.shift_m[0]
            cy = 0.5 * (y0 + y1) + self.shift_m[1]
            doc["shift_m"] = [float(self.shift_m[0]), float(self.shift_m[1])]
            doc["covariance_m2"] = [[float(v) for v in row] for row in self.covariance_m2]
            center = (cx, cy)
            if local.crs is not None and reference.crs is not None:
                lcrs = ProjCRS.from_wkt(local.crs.to_wkt())
                rcrs = ProjCRS.from_wkt(reference.crs.to_wkt())
                center = Transformer.from_crs(lcrs, rcrs, always_xy=True).transform(cx, cy)
                geo = lcrs.geodetic_crs
                if geo is not None:
                    lon, lat = Transformer.from_crs(lcrs, geo, always_xy=True).transform(cx, cy)
                    doc["lat_deg"], doc["lon_deg"] = num(lat), num(lon)
            doc["center"] = [float(center[0]), float(center[1])]
        else:
            doc["reason"] = self.reason
        doc.update(
            peak=num(self.peak),
            secondary=num(self.secondary),
            overlap=num(self.overlap),
            height_offset_m=num(self.height_offset_m),
            height_sigma_m=num(self.height_sigma_m),
            cell_m=num(self.cell_m),
            search_cell_m=num(self.search_cell_m),
        )
        return doc


# --------------------------------------------------------------------------------------------
# Grids
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Grid:
    """A north-up grid in the matching CRS: top-left corner, cell, shape."""

    x0: float
    y0: float
    cell: float
    rows: int
    cols: int

    @property
    def transform(self) -> Affine:
        return Affine(self.cell, 0.0, self.x0, 0.0, -self.cell, self.y0)


def _float_heights(dem: Dem) -> NDArray[np.float32]:
    return dem.as_float().astype(np.float32)


def _window_for(dem: Dem, src_crs: CRS, grid: _Grid, dst_crs: CRS) -> Dem:
    """The part of ``dem`` (plus two cells) that covers ``grid``: a global product is not
    warped whole."""
    t = np.linspace(0.0, 1.0, 17)
    x0, y1 = grid.x0, grid.y0
    x1, y0 = x0 + grid.cols * grid.cell, y1 - grid.rows * grid.cell
    bx = np.concatenate([x0 + (x1 - x0) * t, np.full(17, x1), x0 + (x1 - x0) * t, np.full(17, x0)])
    by = np.concatenate([np.full(17, y0), y0 + (y1 - y0) * t, np.full(17, y1), y0 + (y1 - y0) * t])
    if src_crs != dst_crs:
        bx, by = _transformer(dst_crs.to_wkt(), src_crs.to_wkt()).transform(bx, by)
        ok = np.isfinite(bx) & np.isfinite(by)
        if not ok.all():
            return dem
        bx, by = np.asarray(bx), np.asarray(by)
    tr = dem.transform
    cols = (bx - tr.c) / tr.a
    rows = (by - tr.f) / tr.e
    r0 = max(0, math.floor(rows.min()) - 2)
    r1 = min(dem.shape[0], math.ceil(rows.max()) + 2)
    c0 = max(0, math.floor(cols.min()) - 2)
    c1 = min(dem.shape[1], math.ceil(cols.max()) + 2)
    if r1 <= r0 or c1 <= c0:
        return dem  # no intersection: the warp finds no data and says so
    if (r0, c0, r1, c1) == (0, 0, *dem.shape):
        return dem
    return Dem(dem.array[r0:r1, c0:c1], tr @ Affine.translation(c0, r0), dem.crs, dem.nodata)


def _warp(
    dem: Dem, src_crs: CRS, grid: _Grid, dst_crs: CRS, resampling: Resampling
) -> NDArray[np.float64]:
    """The DEM on ``grid`` (NaN where no data)."""
    dem = _window_for(dem, src_crs, grid, dst_crs)
    dst = np.full((grid.rows, grid.cols), np.nan, np.float32)
    reproject(
        source=_float_heights(dem),
        destination=dst,
        src_transform=dem.transform,
        src_crs=src_crs,
        src_nodata=np.nan,
        dst_transform=grid.transform,
        dst_crs=dst_crs,
        dst_nodata=np.nan,
        resampling=resampling,
        num_threads=1,
    )
    return dst.astype(np.float64)


def _warp_local(
    dem: Dem, crs: CRS, grid: _Grid
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Area means of the local DEM on ``grid`` (NaN where nothing is measured), the measured
    fraction of each cell, and where in the cell the measured part lies.

    Heights times the valid mask and the mask itself are averaged in one warp (no no-data
    value), so their ratio is the mean over the measured part of each cell. The mean of a
    partly measured cell belongs to the centroid of its measured part, not to its centre: the
    valid mask is also averaged on 4 x 4 sub-cells, whose weighted centroid gives that point.

    Returns
    -------
    mean, frac : ndarray of shape (rows, cols)
    offset : ndarray of shape (2, rows, cols)
        (row, col) of each cell's measured centroid from its centre, in cells (0 where
        nothing is measured).
    """
    valid = dem.valid_mask()
    src = np.stack([np.where(valid, dem.array, 0.0), valid]).astype(np.float32)
    dst = np.zeros((2, grid.rows, grid.cols), np.float32)
    common = {"src_transform": dem.transform, "src_crs": crs, "dst_crs": crs}
    reproject(
        source=src,
        destination=dst,
        dst_transform=grid.transform,
        resampling=Resampling.average,
        num_threads=1,
        **common,
    )
    sub = 4
    fine = np.zeros((grid.rows * sub, grid.cols * sub), np.float32)
    reproject(
        source=src[1],
        destination=fine,
        dst_transform=grid.transform @ Affine.scale(1.0 / sub),
        resampling=Resampling.average,
        num_threads=1,
        **common,
    )
    blocks = fine.reshape(grid.rows, sub, grid.cols, sub).astype(np.float64)
    weight = blocks.sum(axis=(1, 3))
    pos = (np.arange(sub) + 0.5) / sub - 0.5
    offset = np.zeros((2, grid.rows, grid.cols))
    some = weight > 0
    offset[0][some] = np.einsum("aick,i->ac", blocks, pos)[some] / weight[some]
    offset[1][some] = np.einsum("aick,k->ac", blocks, pos)[some] / weight[some]
    frac = dst[1].astype(np.float64)
    mean = np.full(frac.shape, np.nan)
    keep = frac > 1e-3
    mean[keep] = dst[0][keep] / frac[keep]
    return mean, frac, offset


@lru_cache(maxsize=16)
def _transformer(src_wkt: str, dst_wkt: str) -> Transformer:
    return Transformer.from_crs(ProjCRS(src_wkt), ProjCRS(dst_wkt), always_xy=True)


def _valid_bounds(dem: Dem) -> tuple[float, float, float, float]:
    valid = dem.valid_mask()
    rows = np.flatnonzero(valid.any(axis=1))
    cols = np.flatnonzero(valid.any(axis=0))
    if rows.size == 0:
        raise InputError("the local DEM has no valid cell")
    t = dem.transform
    x0 = t.c + cols[0] * t.a
    x1 = t.c + (cols[-1] + 1) * t.a
    y1 = t.f + rows[0] * t.e
    y0 = t.f + (rows[-1] + 1) * t.e
    return float(x0), float(y0), float(x1), float(y1)


def _crop(dem: Dem, bounds: tuple[float, float, float, float]) -> Dem:
    """The DEM cut to whole cells covering ``bounds`` (a mosaic is mostly empty)."""
    t = dem.transform
    c0 = max(0, math.floor((bounds[0] - t.c) / t.a + 1e-9))
    c1 = min(dem.shape[1], math.ceil((bounds[2] - t.c) / t.a - 1e-9))
    r0 = max(0, math.floor((bounds[3] - t.f) / t.e + 1e-9))
    r1 = min(dem.shape[0], math.ceil((bounds[1] - t.f) / t.e - 1e-9))
    if (r0, c0, r1, c1) == (0, 0, *dem.shape):
        return dem
    return Dem(dem.array[r0:r1, c0:c1], t @ Affine.translation(c0, r0), dem.crs, dem.nodata)


def _reference_cell(
    reference: Dem, ref_crs: CRS, local_crs: CRS, center: tuple[float, float]
) -> float:
    """The reference's finer cell side in local units, near the local centre."""
    if ref_crs == local_crs:
        return min(reference.resolution)
    to_ref = _transformer(local_crs.to_wkt(), ref_crs.to_wkt())
    to_loc = _transformer(ref_crs.to_wkt(), local_crs.to_wkt())
    u, v = to_ref.transform(*center)
    if not (math.isfinite(u) and math.isfinite(v)):
        raise InputError(f"the local DEM's centre {center} has no position in REFERENCE's CRS")
    du, dv = reference.resolution
    xs, ys = to_loc.transform(
        np.array([u - du / 2, u + du / 2, u, u]), np.array([v, v, v - dv / 2, v + dv / 2])
    )
    sx = math.hypot(xs[1] - xs[0], ys[1] - ys[0])
    sy = math.hypot(xs[3] - xs[2], ys[3] - ys[2])
    return float(min(sx, sy))


def _smooth(z: NDArray[np.float64], sigma_cells: float) -> NDArray[np.float64]:
    """NaN-aware Gaussian smoothing (normalised by the smoothed valid mask); cells with less
    than half the kernel's weight on valid cells become NaN. Identity below 1/3 cell."""
    if sigma_cells < 1.0 / 3.0:
        return z
    ok = np.isfinite(z)
    weight = ndimage.gaussian_filter(ok.astype(np.float64), sigma_cells, mode="constant")
    total = ndimage.gaussian_filter(np.where(ok, z, 0.0), sigma_cells, mode="constant")
    out = np.full(z.shape, np.nan)
    keep = ok & (weight > 0.5)
    out[keep] = total[keep] / weight[keep]
    return out


def _block_mean(z: NDArray[np.float64], f: int) -> NDArray[np.float64]:
    """NaN-aware f x f block means; a block needs half its cells valid."""
    if f == 1:
        return z
    rows, cols = z.shape[0] // f, z.shape[1] // f
    b = z[: rows * f, : cols * f].reshape(rows, f, cols, f)
    ok = np.isfinite(b)
    n = ok.sum(axis=(1, 3))
    s = np.where(ok, b, 0.0).sum(axis=(1, 3))
    out = np.full((rows, cols), np.nan)
    keep = n >= 0.5 * f * f
    out[keep] = s[keep] / n[keep]
    return out


def reference_ground(reference: Dem, crs: CRS | ProjCRS) -> Callable[[float, float], float]:
    """The reference DEM's heights in a flight-plane CRS, as a function of (x, y) metres.

    The reference (any CRS, e.g. the MOLA-like geographic grid) is warped once onto a grid of
    the flight-plane CRS with its own cell size there (bilinear, :func:`_warp`), then read
    bilinearly at each point; NaN off the grid or where the reference has no data.

    Parameters
    ----------
    reference : Dem
        The orbital DEM.
    crs : CRS
        The flight-plane CRS (rasterio, or any object with ``to_wkt``).
    """
    dst_crs = CRS.from_wkt(crs.to_wkt())
    src_crs = reference.crs if reference.crs is not None else dst_crs
    x0, y0, x1, y1 = transform_bounds(src_crs, dst_crs, *reference.bounds, densify_pts=21)
    cell = min((x1 - x0) / reference.shape[1], (y1 - y0) / reference.shape[0])
    grid = _Grid(x0, y1, cell, math.ceil((y1 - y0) / cell), math.ceil((x1 - x0) / cell))
    z = _warp(reference, src_crs, grid, dst_crs, Resampling.bilinear)

    def height(x: float, y: float) -> float:
        c, r = (x - x0) / cell - 0.5, (y1 - y) / cell - 0.5
        c0, r0 = math.floor(c), math.floor(r)
        if not (0 <= r0 < grid.rows - 1 and 0 <= c0 < grid.cols - 1):
            return math.nan
        fc, fr = c - c0, r - r0
        q = z[r0 : r0 + 2, c0 : c0 + 2]
        return float(
            (1 - fr) * ((1 - fc) * q[0, 0] + fc * q[0, 1])
            + fr * ((1 - fc) * q[1, 0] + fc * q[1, 1])
        )

    return height


# --------------------------------------------------------------------------------------------
# Masked normalised cross-correlation
# --------------------------------------------------------------------------------------------


def masked_ncc(
    template: NDArray[np.float64], image: NDArray[np.float64], min_overlap: float = 0.8
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Masked normalised cross-correlation of feature maps over every placement.

    The coefficient at a placement is the Pearson correlation of all channels together over
    the cells valid in both (Padfield 2012), each channel's means taken over that overlap.

    Parameters
    ----------
    template : ndarray of shape (channels, m, n)
        Feature maps of the local DEM, NaN where undefined.
    image : ndarray of shape (channels, M, N)
        Feature maps of the reference, M >= m, N >= n, NaN where undefined.
    min_overlap : float
        Placements where fewer than this fraction of the template's valid cells overlap
        valid image cells get -inf.

    Returns
    -------
    ncc : ndarray of shape (M - m + 1, N - n + 1)
        Coefficient for the template's top-left cell on image cell (k, l); -inf where undefined.
    overlap : ndarray of the same shape
        Fraction of the template's valid cells overlapping valid image cells.
    """
    if template.ndim != 3 or image.ndim != 3 or template.shape[0] != image.shape[0]:
        raise InputError(
            f"template and image must be (channels, rows, cols) with the same channels, got "
            f"{template.shape} and {image.shape}"
        )
    _, m, n = template.shape
    _, big_m, big_n = image.shape
    if big_m < m or big_n < n:
        raise InputError(f"image {image.shape} must not be smaller than template {template.shape}")
    shape = (sfft.next_fast_len(big_m, real=True), sfft.next_fast_len(big_n, real=True))

    def fwd(a: NDArray[np.float64]) -> NDArray[np.complex128]:
        return np.asarray(sfft.rfft2(a, s=shape, workers=1))

    def corr(fa: NDArray[np.complex128], fb: NDArray[np.complex128]) -> NDArray[np.float64]:
        full = np.asarray(sfft.irfft2(np.conj(fa) * fb, s=shape, workers=1))
        return full[: big_m - m + 1, : big_n - n + 1]

    # One mask per side for all channels: a cell counts where every channel is defined.
    mt = np.all(np.isfinite(template), axis=0).astype(np.float64)
    mi = np.all(np.isfinite(image), axis=0).astype(np.float64)
    n_t = float(mt.sum())
    if n_t == 0:
        raise InputError("the template has no valid cell")
    f_mt, f_mi = fwd(mt), fwd(mi)
    count = np.rint(corr(f_mt, f_mi))
    num = np.zeros_like(count)
    var_t = np.zeros_like(count)
    var_i = np.zeros_like(count)
    safe = np.maximum(count, 1.0)
    for t, i in zip(template, image, strict=True):
        t0 = np.where(mt > 0, t, 0.0)
        i0 = np.where(mi > 0, i, 0.0)
        f_t, f_i = fwd(t0), fwd(i0)
        s_t = corr(f_t, f_mi)
        s_i = corr(f_mt, f_i)
        num += corr(f_t, f_i) - s_t * s_i / safe
        var_t += corr(fwd(t0 * t0), f_mi) - s_t * s_t / safe
        var_i += corr(f_mt, fwd(i0 * i0)) - s_i * s_i / safe
    overlap = count / n_t
    denom = var_t * var_i
    good = (overlap >= min_overlap) & (count >= 3) & (denom > 1e-12 * np.max(denom, initial=0.0))
    ncc = np.full(count.shape, -np.inf)
    ncc[good] = num[good] / np.sqrt(denom[good])
    return np.clip(ncc, -1.0, 1.0, out=ncc, where=good), overlap


def _peak(ncc: NDArray[np.float64], allowed: NDArray[np.bool_]) -> tuple[int, int, float, float]:
    """Primary peak (row, col, value) and the best value outside its lobe."""
    surf = np.where(allowed, ncc, -np.inf)
    k = int(np.argmax(surf))
    r, c = divmod(k, surf.shape[1])
    top = float(surf[r, c])
    if not math.isfinite(top):
        return r, c, -math.inf, -math.inf
    # The lobe: the connected region above half the peak, at least 2 cells about it.
    finite = np.isfinite(surf)
    base = float(np.median(surf[finite]))
    labels, _ = ndimage.label(surf >= 0.5 * (top + base), structure=np.ones((3, 3)))
    lobe = labels == labels[r, c]
    lobe = ndimage.binary_dilation(lobe, structure=np.ones((3, 3)), iterations=2)
    rest = np.where(lobe, -np.inf, surf)
    return r, c, top, float(np.max(rest))


def _subcell(ncc: NDArray[np.float64], r: int, c: int) -> tuple[float, float]:
    """Parabolic sub-cell offsets of a peak, each within +-0.5."""

    def vertex(a: float, b: float, d: float) -> float:
        if not (math.isfinite(a) and math.isfinite(d)):
            return 0.0
        den = a - 2.0 * b + d
        return float(np.clip(0.5 * (a - d) / den, -0.5, 0.5)) if den < 0 else 0.0

    rows, cols = ncc.shape
    dr = vertex(ncc[r - 1, c], ncc[r, c], ncc[r + 1, c]) if 0 < r < rows - 1 else 0.0
    dc = vertex(ncc[r, c - 1], ncc[r, c], ncc[r, c + 1]) if 0 < c < cols - 1 else 0.0
    return dr, dc


# --------------------------------------------------------------------------------------------
# Least-squares refinement
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Refined:
    shift: NDArray[np.float64]  # (row, col) cells, total, in the reference window
    cov: NDArray[np.float64]  # (2, 2) cells²
    offset_var: float  # m², of the offset at the fitted cells' centroid
    residual_var: float  # m², Huber-weighted residual variance
    offset: float
    tilt: tuple[float, float]  # (per col, per row) m per cell
    cells: int
    converged: bool


def _refine(
    local: NDArray[np.float64],
    ref: NDArray[np.float64],
    start: NDArray[np.float64],
    offset: NDArray[np.float64] | None = None,
) -> _Refined:
    """Gauss-Newton on heights: local(p) = ref(p + s) + a + b col + c row (Huber weights).

    ``local`` (m, n) and ``ref`` (M, N) are on the same lattice; ``start`` is the (row, col)
    placement of the local's cell (0, 0) in ``ref`` cells; ``offset`` (2, m, n), where each
    local value lies in its cell (row, col from the centre, cells; default the centres).
    """
    # The Jacobian takes the local DEM's gradient, not the reference's: the local heights are
    # area means of many measurements, the reference's cells carry its full noise, and a
    # noisy gradient would bias the shift and shrink its covariance (errors in variables).
    g_row, g_col = _gradient(local)
    rows, cols = np.nonzero(np.isfinite(local) & np.isfinite(g_row) & np.isfinite(g_col))
    h = local[rows, cols]
    g_row, g_col = g_row[rows, cols], g_col[rows, cols]
    at_r = rows + (0.0 if offset is None else offset[0][rows, cols])
    at_c = cols + (0.0 if offset is None else offset[1][rows, cols])
    ref_ok = np.isfinite(ref)
    if rows.size < 10 or not ref_ok.any():
        return _Refined(
            start.astype(np.float64),
            np.full((2, 2), np.nan),
            math.nan,
            math.nan,
            0.0,
            (0.0, 0.0),
            0,
            False,
        )
    coeffs = ndimage.spline_filter(np.where(ref_ok, ref, np.nanmean(ref)), order=3)
    bad = ndimage.binary_dilation(~ref_ok, iterations=2)
    rc = rows - rows.mean()
    cc = cols - cols.mean()
    s = start.astype(np.float64).copy()
    a = b = c = 0.0
    w = np.ones(h.size)
    converged = False
    cov = np.full((2, 2), np.nan)
    offset_var = math.nan
    used = 0
    res_grid = np.full(local.shape, np.nan)
    sigma2 = math.nan
    k = 1.0
    for it in range(30):
        pr = at_r + s[0]
        pc = at_c + s[1]
        inside = (pr >= 1) & (pr <= ref.shape[0] - 2) & (pc >= 1) & (pc <= ref.shape[1] - 2)
        inside[inside] = ~bad[np.rint(pr[inside]).astype(int), np.rint(pc[inside]).astype(int)]
        if inside.sum() < 10:
            break
        pts = np.stack([pr[inside], pc[inside]])
        z = ndimage.map_coordinates(coeffs, pts, order=3, prefilter=False)
        # At the solution ref(p + s) = local(p) - tilt, so its gradient is local's less the tilt.
        gr = g_row[inside] - c
        gc = g_col[inside] - b
        ri, ci = rc[inside], cc[inside]
        r = h[inside] - (z + a + b * ci + c * ri)
        jac = np.stack([gr, gc, np.ones_like(z), ci, ri], axis=1)
        # Huber weights at 1.5 robust sigmas.
        if it < 3:  # the scale settles, then stays fixed (no drift of the weights)
            mad = 1.4826 * float(np.median(np.abs(r - np.median(r))))
            k = 1.5 * max(mad, 1e-6)
        wi = np.minimum(1.0, k / np.maximum(np.abs(r), 1e-12))
        w = wi
        jw = jac * w[:, None]
        normal = jw.T @ jac
        try:
            delta = np.linalg.solve(normal, jw.T @ r)
        except np.linalg.LinAlgError:
            break
        s += delta[:2]
        a += delta[2]
        b += delta[3]
        c += delta[4]
        used = int(inside.sum())
        if np.max(np.abs(delta[:2])) < 2e-3 and it > 2:
            converged = True
            dof = max(used - 5, 1)
            sigma2 = float(np.sum(w * r * r) / dof)
            inv = np.linalg.inv(normal)
            # The residuals are spatially correlated: fewer independent cells than used.
            res_grid[:] = np.nan
            res_grid[rows[inside], cols[inside]] = r
            inflation = _correlation_inflation(res_grid)
            cov = sigma2 * inv[:2, :2] * inflation
            offset_var = sigma2 * float(inv[2, 2]) * inflation
            break
    return _Refined(s, cov, offset_var, sigma2, a, (b, c), used, converged)


def _gradient(z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-cell gradient along rows and columns: central differences, one-sided next to an
    edge or a hole, NaN where a cell has no valid neighbour on the axis."""
    out = []
    for axis in (0, 1):
        fwd = np.full(z.shape, np.nan)
        bwd = np.full(z.shape, np.nan)
        if axis == 0:
            fwd[:-1] = z[1:] - z[:-1]
            bwd[1:] = z[1:] - z[:-1]
        else:
            fwd[:, :-1] = z[:, 1:] - z[:, :-1]
            bwd[:, 1:] = z[:, 1:] - z[:, :-1]
        g = 0.5 * (fwd + bwd)
        g = np.where(np.isfinite(g), g, np.where(np.isfinite(fwd), fwd, bwd))
        out.append(g)
    return out[0], out[1]


def _lag1(res: NDArray[np.float64], axis: int) -> float:
    a = res[:-1, :] if axis == 0 else res[:, :-1]
    b = res[1:, :] if axis == 0 else res[:, 1:]
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 10:
        return 0.0
    x, y = a[ok], b[ok]
    den = math.sqrt(float(np.sum(x * x) * np.sum(y * y)))
    return float(np.sum(x * y) / den) if den > 0 else 0.0


def _correlation_inflation(res: NDArray[np.float64]) -> float:
    """Variance inflation of an AR(1)-like residual field: prod over axes (1+rho)/(1-rho)."""
    f = 1.0
    for axis in (0, 1):
        rho = min(max(_lag1(res, axis), 0.0), 0.9)
        f *= (1.0 + rho) / (1.0 - rho)
    return f


# --------------------------------------------------------------------------------------------
# The fix
# --------------------------------------------------------------------------------------------


def _plane_rms(z: NDArray[np.float64]) -> float:
    rows, cols = np.nonzero(np.isfinite(z))
    if rows.size < 4:
        return 0.0
    a = np.stack([np.ones(rows.size), rows, cols], axis=1).astype(np.float64)
    h = z[rows, cols]
    coef, *_ = np.linalg.lstsq(a, h, rcond=None)
    return float(np.sqrt(np.mean((h - a @ coef) ** 2)))


def _crs_pair(local: Dem, reference: Dem) -> tuple[CRS, CRS]:
    if (local.crs is None) != (reference.crs is None):
        which = "LOCAL" if local.crs is None else "REFERENCE"
        raise InputError(
            f"{which} has no CRS and the other has one: give both a CRS or neither "
            "(then both must be in the same units)"
        )
    if local.crs is None or reference.crs is None:
        stand_in = CRS.from_wkt(flight_plane_crs(0.0, 0.0).to_wkt())
        return stand_in, stand_in
    if local.crs.is_geographic:
        raise InputError(
            f"LOCAL must be in a projected CRS in metres, got a geographic one ({local.crs})"
        )
    return local.crs, reference.crs


def _refused(reason: str, **kw: Any) -> LocateResult:
    nan = math.nan
    base: dict[str, object] = {
        "found": False,
        "shift_m": (0.0, 0.0),
        "covariance_m2": np.full((2, 2), nan),
        "sigma_m": nan,
        "confidence": 0.0,
        "reason": reason,
        "peak": nan,
        "secondary": nan,
        "overlap": 0.0,
        "height_offset_m": nan,
        "explained": nan,
        "height_sigma_m": nan,
        "tilt": (nan, nan),
        "cell_m": nan,
        "search_cell_m": nan,
        "cells": 0,
    }
    base.update(kw)
    return LocateResult(**base)  # type: ignore[arg-type]


def locate(local: Dem, reference: Dem, config: LocateConfig | None = None) -> LocateResult:
    """Find the shift that puts a local DEM on a reference DEM, or refuse with a reason.

    Parameters
    ----------
    local : Dem
        The balloon's DEM (heights in m, any offset and slight tilt) in a projected CRS (or
        none); its georeference is the prior position.
    reference : Dem
        The orbital DEM, any CRS GDAL transforms to the local one (or none, then the same
        units as the local DEM).
    config : LocateConfig, optional
        Search radius and refusal rule.

    Returns
    -------
    LocateResult
        ``found`` with the shift (local CRS units, to add to the local georeference), its
        covariance and a confidence; or not found with ``reason``.

    Raises
    ------
    InputError
        If the CRSs do not fit together, the local DEM is empty or geographic, or the
        reference does not cover any of the search region.
    """
    cfg = config or LocateConfig()
    local_crs, ref_crs = _crs_pair(local, reference)
    lx0, ly0, lx1, ly1 = _valid_bounds(local)
    local = _crop(local, (lx0, ly0, lx1, ly1))
    center = (0.5 * (lx0 + lx1), 0.5 * (ly0 + ly1))
    cell = _reference_cell(reference, ref_crs, local_crs, center)
    if cell < min(local.resolution):
        raise InputError(
            f"REFERENCE's cell ({cell:.3g} local units) is finer than LOCAL's "
            f"({min(local.resolution):.3g}): the local DEM must be the finer one"
        )
    # Grid lattice: the reference's own when both share a CRS, else multiples of the cell.
    if ref_crs == local_crs and abs(reference.resolution[0] - reference.resolution[1]) < 1e-9:
        ox, oy = reference.transform.c % cell, reference.transform.f % cell
    else:
        ox = oy = 0.0
    radius_cells = cfg.search_radius_m / cell
    factor = 1
    while 2.0 * radius_cells / factor > cfg.max_search_cells:
        factor *= 2
    coarse = cell * factor
    big = coarse  # lattice of the coarse level (a multiple of the fine one)

    def grid_over(x0: float, y0: float, x1: float, y1: float, step: float, pad_cells: int) -> _Grid:
        gx0 = ox + math.floor((x0 - ox) / step) * step - pad_cells * step
        gy1 = oy + math.ceil((y1 - oy) / step) * step + pad_cells * step
        cols = math.ceil((x1 - gx0) / step) + pad_cells
        rows = math.ceil((gy1 - y0) / step) + pad_cells
        return _Grid(gx0, gy1, step, rows, cols)

    # ---- coarse level: the whole search region -------------------------------------------
    lgrid = grid_over(lx0, ly0, lx1, ly1, big, 1)
    fgrid = _Grid(lgrid.x0, lgrid.y0, cell, lgrid.rows * factor, lgrid.cols * factor)
    if fgrid.rows * fgrid.cols > 16_000_000:
        raise InputError(f"LOCAL spans {fgrid.rows} x {fgrid.cols} reference cells: too large")
    loc_mean, loc_frac, loc_off = _warp_local(local, local_crs, fgrid)
    # Search on cells at least half measured; refine on nearly whole ones only (the mean of
    # a partly measured cell is not at its centre).
    loc_half = np.where(loc_frac >= 0.5, loc_mean, np.nan)
    loc_c = _block_mean(loc_half, factor)
    loc_f = np.where(loc_frac >= cfg.refine_fraction, loc_mean, np.nan)
    rad = math.ceil(cfg.search_radius_m / coarse)
    sgrid = _Grid(
        lgrid.x0 - rad * coarse, lgrid.y0 + rad * coarse, coarse,
        lgrid.rows + 2 * rad, lgrid.cols + 2 * rad,
    )  # fmt: skip
    ref_res = Resampling.average if coarse > 1.5 * cell else Resampling.bilinear
    ref_c = _warp(reference, ref_crs, sgrid, local_crs, ref_res)
    if not np.isfinite(ref_c).any():
        raise InputError(
            "REFERENCE does not cover the search region around LOCAL (no overlap): "
            f"LOCAL spans x {lx0:.1f}..{lx1:.1f}, y {ly0:.1f}..{ly1:.1f} in its CRS"
        )
    relief = _plane_rms(loc_half)
    ft = cfg.features(_smooth(loc_c, cfg.smoothing_m / coarse), coarse)
    fi = cfg.features(_smooth(ref_c, cfg.smoothing_m / coarse), coarse)
    n_valid = int(np.all(np.isfinite(ft), axis=0).sum())
    common = {"cell_m": cell, "search_cell_m": coarse}
    if n_valid < cfg.min_cells:
        return _refused(
            f"too little overlap: {n_valid} local cells of {coarse:.0f} m with features, "
            f"fewer than {cfg.min_cells}",
            **common,
        )
    if relief < cfg.min_relief_m:
        return _refused(
            f"too little relief: {relief:.2f} m RMS about a plane at {cell:.0f} m cells, "
            f"less than {cfg.min_relief_m} m",
            **common,
        )
    ncc, overlap = masked_ncc(ft, fi, cfg.min_overlap)
    kk, ll = np.mgrid[0 : ncc.shape[0], 0 : ncc.shape[1]]
    allowed = (kk - rad) ** 2 + (ll - rad) ** 2 <= (cfg.search_radius_m / coarse) ** 2
    r, c, top, second = _peak(ncc, allowed)
    if not math.isfinite(top):
        return _refused(
            f"no placement within {cfg.search_radius_m:.0f} m overlaps the reference by "
            f"{cfg.min_overlap:.0%} of the local cells",
            **common,
        )
    dr, dc = _subcell(ncc, r, c)
    ov = float(overlap[r, c])
    distinct = 1.0 - max(second, 0.0) / top if top > 0 else 0.0
    confidence = float(np.clip(top, 0, 1) * min(1.0, distinct / 0.5) * min(ov, 1.0))
    stats: dict[str, Any] = {
        "peak": top,
        "secondary": second,
        "overlap": ov,
        "confidence": confidence,
        **common,
    }
    # Shift in coarse cells (row down, col right) -> metres.
    s_row, s_col = (r + dr - rad) * coarse, (c + dc - rad) * coarse
    est = (s_col, -s_row)
    stats["shift_m"] = est
    if top < cfg.min_peak:
        return _refused(f"correlation too low: peak {top:.3f} < {cfg.min_peak}", **stats)
    if second > cfg.max_secondary_ratio * top:
        return _refused(
            f"ambiguous: secondary peak {second:.3f} is {second / top:.2f} of the peak "
            f"{top:.3f} (max {cfg.max_secondary_ratio})",
            **stats,
        )

    # ---- fine level: the grid's cell, two coarse cells about the coarse estimate ----------
    margin = 2 * factor if factor > 1 else 2
    sr = round(s_row / cell)
    sc = round(s_col / cell)
    rgrid = _Grid(
        fgrid.x0 + (sc - margin) * cell, fgrid.y0 - (sr - margin) * cell, cell,
        fgrid.rows + 2 * margin, fgrid.cols + 2 * margin,
    )  # fmt: skip
    ref_f = _warp(reference, ref_crs, rgrid, local_crs, Resampling.bilinear)
    if factor > 1:
        sig = cfg.smoothing_m / cell
        ncc_f, _ = masked_ncc(
            cfg.features(_smooth(loc_half, sig), cell),
            cfg.features(_smooth(ref_f, sig), cell),
            cfg.min_overlap,
        )
        rf, cf, top_f, _ = _peak(ncc_f, np.ones(ncc_f.shape, bool))
        if not math.isfinite(top_f):
            return _refused("the fine level found no placement with enough overlap", **stats)
        drf, dcf = _subcell(ncc_f, rf, cf)
        start = np.array([rf + drf, cf + dcf])
    else:
        start = np.array([margin + (s_row / cell - sr), margin + (s_col / cell - sc)])
    ref_fit = _refine(loc_f, ref_f, start, loc_off)
    move = float(np.hypot(*(ref_fit.shift - start)))
    shift_rc = ref_fit.shift - margin + np.array([sr, sc])
    shift_m = (float(shift_rc[1] * cell), float(-shift_rc[0] * cell))
    # Covariance in (x, y): x = col, y = -row.
    cov_rc = ref_fit.cov
    jac = np.array([[0.0, 1.0], [-1.0, 0.0]]) * cell
    cov = jac @ cov_rc @ jac.T
    sigma = float(math.sqrt(max(np.linalg.eigvalsh(cov)))) if np.all(np.isfinite(cov)) else math.nan
    cy = (loc_f.shape[0] - 1) / 2.0
    cx = (loc_f.shape[1] - 1) / 2.0
    rows_v, cols_v = np.nonzero(np.isfinite(loc_f))
    off = -(
        ref_fit.offset
        + ref_fit.tilt[0] * (cx - cols_v.mean())
        + ref_fit.tilt[1] * (cy - rows_v.mean())
    )
    relief_var = _plane_rms(loc_f) ** 2
    explained = 1.0 - ref_fit.residual_var / relief_var if relief_var > 0 else math.nan
    stats.update(
        explained=float(explained),
        shift_m=shift_m,
        covariance_m2=cov,
        sigma_m=sigma,
        height_offset_m=float(off),
        height_sigma_m=math.sqrt(ref_fit.offset_var) if ref_fit.offset_var >= 0 else math.nan,
        tilt=(ref_fit.tilt[0] / cell, -ref_fit.tilt[1] / cell),
        cells=ref_fit.cells,
    )
    if not ref_fit.converged:
        return _refused("the least-squares refinement did not converge", **stats)
    if move > cfg.max_refine_cells:
        return _refused(
            f"the refinement moved {move:.2f} cells from the correlation peak "
            f"(max {cfg.max_refine_cells})",
            **stats,
        )
    if not explained >= cfg.min_explained:
        return _refused(
            f"the reference explains too little of the local relief: {explained:.2f} "
            f"(least {cfg.min_explained})",
            **stats,
        )
    if not sigma <= cfg.max_sigma_cells * cell:
        return _refused(
            f"shift too uncertain: sigma {sigma:.1f} > {cfg.max_sigma_cells} cell "
            f"({cfg.max_sigma_cells * cell:.1f})",
            **stats,
        )
    stats.pop("confidence")
    return LocateResult(
        found=True,
        reason=None,
        confidence=confidence,
        **stats,
    )
