"""The ridge level of the science assessment: crest lines of a DEM tile.

Crest lines (crater rims, scarps, wrinkle ridges) from the Hessian of the Gaussian-smoothed
heights: a cell is a crest where the most negative principal curvature exceeds a threshold
set from the DEM's own noise (:func:`estimate_noise`), and the height has its maximum across
the crest inside the cell (Steger's line criterion). The crest cells are thinned to one-cell
lines and traced into polylines in map coordinates, each with its length and prominence
(crest height above the mean of its two flanks). The line operations are those of
:mod:`ilp.onboard.science.lines`, which the channels share.

:func:`extract_ridges` returns :class:`Ridges`: the features :data:`RIDGE_FEATURES` (NaN
where a figure cannot be computed) and the lines. Its grid (the DEM averaged down,
:func:`_grid`) and its crest cells are what the segments level
(:func:`ilp.onboard.science.segment.segment`) works on. Everything works on the grid's cells
(rows, cols) and reports in map units through the DEM's transform (x east, y north, metres
for the on-board mosaic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from affine import Affine
from numpy.typing import NDArray

from ilp import _validate as check
from ilp.dem import Dem
from ilp.errors import InputError
from ilp.onboard.science.features import decimate
from ilp.onboard.science.lines import (
    _curvature_noise,
    _filled,
    _line_cells,
    _sample,
    _smooth_chains,
    _thin,
    _to_xy,
    _trace,
)

__all__ = ["RIDGE_FEATURES", "Ridges", "estimate_noise", "extract_ridges"]

#: Ridge-level features (see :func:`extract_ridges`).
RIDGE_FEATURES = (
    "ridge_count",
    "ridge_length_km",
    "ridge_density_km_per_km2",
    "ridge_prominence_m",
    "ridge_prominence_p90_m",
    "scarp_share",
    "ridge_orientation_coherence",
    "dem_noise_m",
)


@dataclass(frozen=True, kw_only=True)
class Ridges:
    """Crest lines of a DEM tile.

    Parameters
    ----------
    features : dict of str to float
        :data:`RIDGE_FEATURES`.
    lines_xy_m : tuple of ndarray of shape (n, 2)
        Each crest polyline's vertices (x, y) in map units: the traced cells averaged over ±2
        vertices, so a line runs its own course, not the cell staircase.
    length_m : ndarray of shape (n_lines,)
        Each line's length, map units.
    prominence_m : ndarray of shape (n_lines,)
        Each line's mean crest height above the mean of its two flanks, height units: the
        largest over flank distances of 1, 2, 4 and 8 × ``flank_sigmas`` × the detecting
        scale (at most 40 cells).
    scarp : ndarray of shape (n_lines,), bool
        True where the line is a scarp: at the prominence's flank distance, the flanks differ
        by more than twice the prominence.
    crest : ndarray of shape (rows, cols), bool
        The thinned crest cells of the analysed grid (all of them, before the length filter).
    crest_any_scale : ndarray of shape (rows, cols), bool
        The crest cells of every scale, before the finer scales' precedence and the thinning:
        the rim candidates of :func:`~ilp.onboard.science.segment.segment` (a faint rim seen
        only at a coarse scale counts even next to a noise crest of a fine one).
    transform : Affine
        The analysed grid's transform (the DEM's, or its decimation's).
    noise_m : float
        The height noise the thresholds were set from (given, or :func:`estimate_noise`).
    """

    features: dict[str, float]
    lines_xy_m: tuple[NDArray[np.float64], ...]
    length_m: NDArray[np.float64]
    prominence_m: NDArray[np.float64]
    scarp: NDArray[np.bool_]
    crest: NDArray[np.bool_]
    crest_any_scale: NDArray[np.bool_]
    transform: Affine
    noise_m: float


def _check_dem(dem: object, name: str = "dem") -> Dem:
    if not isinstance(dem, Dem):
        raise InputError(f"{name} must be an ilp.dem.Dem, got {type(dem).__name__}")
    if not (
        np.issubdtype(dem.array.dtype, np.floating) or np.issubdtype(dem.array.dtype, np.integer)
    ):
        raise InputError(f"{name} heights must be numeric, got dtype {dem.array.dtype}")
    return dem


def estimate_noise(dem: Dem) -> float:
    """Robust estimate of a DEM's white height noise σ, height units.

    The residual of each cell about the mean of its four neighbours has σ √1.25 for white
    noise; its median absolute deviation (× 1.4826) is robust to relief and to outliers. Relief
    finer than two cells adds to it, so the figure is an upper bound on rough terrain.

    Parameters
    ----------
    dem : Dem

    Returns
    -------
    float
        σ, or NaN when fewer than 16 cells have four valid neighbours.
    """
    z = _check_dem(dem).as_float()
    if z.shape[0] < 3 or z.shape[1] < 3:
        return math.nan
    # Every other row and column: a quarter of the cells are plenty for a median.
    c = z[1:-1:2, 1:-1:2]
    r = c - 0.25 * (z[:-2:2, 1:-1:2] + z[2::2, 1:-1:2] + z[1:-1:2, :-2:2] + z[1:-1:2, 2::2])
    r = r[np.isfinite(r)]
    if r.size < 16:
        return math.nan
    mad = float(np.median(np.abs(r - np.median(r))))
    return 1.4826 * mad / math.sqrt(1.25)


def _grid(dem: Dem, max_cells: int, block: int | None = None) -> Dem:
    if isinstance(max_cells, bool) or not isinstance(max_cells, int) or max_cells < 8:
        raise InputError(f"max_cells must be an integer >= 8, got {max_cells!r}")
    return decimate(dem, max_cells, block)


def extract_ridges(
    dem: Dem,
    *,
    max_cells: int = 512,
    block: int | None = None,
    sigma_cells: tuple[float, ...] = (1.5, 3.0),
    noise_m: float | None = None,
    snr: float = 4.0,
    min_length_cells: float = 5.0,
    flank_sigmas: float = 2.0,
) -> Ridges:
    """Crest lines of a DEM tile: crater rims, scarps, wrinkle ridges.

    Parameters
    ----------
    dem : Dem
        The DEM under the frame; NaN (or nodata) where nothing was measured.
    max_cells : int
        The tile is averaged down to at most this many cells on a side first...
    block : int, optional
        ... or over blocks of this many cells (:func:`ilp.onboard.science.features.decimate`).
    sigma_cells : tuple of float
        The scales: Gaussian smoothing before the Hessian, cells of the analysed grid. The
        crests of all scales are united (the fine scale finds small rims, the coarse one the
        low, broad rims of degraded craters that noise hides at the fine scale).
    noise_m : float, optional
        White height noise σ of the DEM; estimated by :func:`estimate_noise` when not given.
    snr : float
        A crest's curvature must exceed ``snr`` times the curvature noise σ leaves after the
        smoothing (and 0.02 height units per cell² at least).
    min_length_cells : float
        Lines shorter than this (cells) are not reported.
    flank_sigmas : float
        Distance across the crest, in the detecting scale's σ, at which the flanks are
        sampled for the prominence.

    Returns
    -------
    Ridges
        The features :data:`RIDGE_FEATURES`:

        ``ridge_count``
            Number of crest lines kept.
        ``ridge_length_km``
            Their total length, km.
        ``ridge_density_km_per_km2``
            Length per valid area (km / km²).
        ``ridge_prominence_m``, ``ridge_prominence_p90_m``
            Length-weighted mean and 90th percentile of the lines' prominences, m.
        ``scarp_share``
            Share of the length on scarps (flanks differing by over twice the prominence).
        ``ridge_orientation_coherence``
            Length-weighted resultant of the doubled segment azimuths, in [0, 1]: 0 for no
            preferred strike (crater rims), 1 for parallel lines (wrinkle ridges).
        ``dem_noise_m``
            The noise σ the thresholds used.
    """
    dem = _check_dem(dem)
    scales = tuple(sigma_cells)
    if not scales:
        raise InputError("sigma_cells must hold at least one scale")
    scales = tuple(sorted(check.positive("sigma_cells", v) for v in scales))
    snr = check.positive("snr", snr)
    flank_sigmas = check.positive("flank_sigmas", flank_sigmas)
    grid = _grid(dem, max_cells, block)
    z = grid.as_float()
    res = grid.resolution[0]
    feats = dict.fromkeys(RIDGE_FEATURES, math.nan)
    sigma = estimate_noise(grid) if noise_m is None else check.positive("noise_m", noise_m)
    feats["dem_noise_m"] = sigma
    empty = Ridges(
        features=feats,
        lines_xy_m=(),
        length_m=np.zeros(0),
        prominence_m=np.zeros(0),
        scarp=np.zeros(0, bool),
        crest=np.zeros(z.shape, bool),
        crest_any_scale=np.zeros(z.shape, bool),
        transform=grid.transform,
        noise_m=sigma,
    )
    valid = np.isfinite(z)
    if valid.sum() < 16 or min(z.shape) < 5:
        return empty
    noise = sigma if math.isfinite(sigma) else 0.0
    mask = np.zeros(z.shape, bool)
    every = np.zeros(z.shape, bool)
    nx = np.zeros(z.shape, np.float32)
    ny = np.zeros(z.shape, np.float32)
    flank = np.zeros(z.shape, np.float32)
    zs = np.zeros(z.shape, np.float32)
    for k, sig in enumerate(scales):
        zk, ok = _filled(z, sig)
        if k == 0:
            zs = zk
        threshold = max(snr * noise * _curvature_noise(sig), 0.02 / sig**2)
        mk, nxk, nyk = _line_cells(zk, ok & valid, 1.0, threshold, 0.0)
        every |= mk
        if k > 0:
            # A coarser scale adds only crests the finer ones missed: where both see one, the
            # finer lies closer to the true crest (smoothing moves an asymmetric crest
            # toward its gentler flank), and a union would thin to a line between them.
            reach = 2 * math.ceil(2.0 * sig) + 1
            near = cv2.dilate(mask.astype(np.uint8), np.ones((reach, reach), np.uint8))
            mk &= near == 0
        new = mk & ~mask
        nx[new], ny[new], flank[new] = nxk[new], nyk[new], flank_sigmas * sig
        mask |= mk
    skel = mask.astype(np.uint8)
    _thin(skel)
    pts, offs = _trace(skel)
    area_km2 = float(valid.sum()) * res * res / 1e6
    sm, seg_len, chain_len = _smooth_chains(pts, offs, 2)
    keep = chain_len >= min_length_cells
    # Per-point quantities of all chains at once; chains are summed with reduceat.
    r, c = pts[:, 0], pts[:, 1]
    ux, uy = nx[r, c].astype(np.float64), ny[r, c].astype(np.float64)
    d = flank[r, c].astype(np.float64)
    crest = zs[r, c].astype(np.float64)
    counts = np.diff(offs)
    starts = offs[:-1]
    nonempty = counts > 0
    keep &= nonempty
    idx = starts[nonempty]
    # Prominence at four flank distances (the detecting scale's, doubled thrice, at most 40
    # cells): a sharp rim stands out at the first, a broad wrinkle ridge only at the last.
    prom_all = np.full(counts.size, -np.inf)
    asym_all = np.zeros(counts.size)
    for f in (1.0, 2.0, 4.0, 8.0):
        if not pts.shape[0]:
            break
        dd = np.minimum(d * f, 40.0)
        side_a = _sample(zs, r + dd * uy, c + dd * ux)
        side_b = _sample(zs, r - dd * uy, c - dd * ux)
        p_k = np.zeros(counts.size)
        a_k = np.zeros(counts.size)
        p_k[nonempty] = np.add.reduceat(crest - 0.5 * (side_a + side_b), idx)
        a_k[nonempty] = np.add.reduceat(np.abs(side_a - side_b), idx)
        better = p_k > prom_all
        prom_all = np.where(better, p_k, prom_all)
        asym_all = np.where(better, a_k, asym_all)
    prom_all = np.where(np.isfinite(prom_all), prom_all, 0.0) / np.maximum(counts, 1)
    asym_all /= np.maximum(counts, 1)
    kept = np.flatnonzero(keep)
    xy_all = _to_xy(grid.transform, sm)
    lines = [xy_all[offs[k] : offs[k + 1]] for k in kept]
    length = chain_len[kept] * res
    prom_a = prom_all[kept]
    scarp_a = asym_all[kept] > 2.0 * prom_a
    # Segment azimuths of the kept chains (segment i joins points i and i + 1 of a chain).
    point_chain = np.repeat(np.arange(counts.size), counts)
    seg_ok = keep[point_chain] & (seg_len > 0)
    dsm = np.diff(sm, axis=0, append=sm[-1:]) if sm.shape[0] else np.zeros((0, 2))
    angles = np.arctan2(dsm[seg_ok, 0], dsm[seg_ok, 1])
    weights = seg_len[seg_ok]
    feats["ridge_count"] = float(len(lines))
    feats["ridge_length_km"] = float(length.sum() / 1000.0)
    feats["ridge_density_km_per_km2"] = feats["ridge_length_km"] / area_km2
    if lines:
        feats["ridge_prominence_m"] = float(np.sum(prom_a * length) / length.sum())
        order = np.argsort(prom_a)
        cum = np.cumsum(length[order]) / length.sum()
        feats["ridge_prominence_p90_m"] = float(prom_a[order][np.searchsorted(cum, 0.9)])
        feats["scarp_share"] = float(length[scarp_a].sum() / length.sum())
        a2 = 2.0 * angles
        w = weights
        feats["ridge_orientation_coherence"] = float(
            math.hypot(np.sum(w * np.cos(a2)), np.sum(w * np.sin(a2))) / w.sum()
        )
    return Ridges(
        features=feats,
        lines_xy_m=tuple(lines),
        length_m=length,
        prominence_m=prom_a,
        scarp=scarp_a,
        crest=skel.astype(bool),
        crest_any_scale=every,
        transform=grid.transform,
        noise_m=sigma,
    )
