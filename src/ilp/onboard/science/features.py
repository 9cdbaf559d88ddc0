"""The coarse level of the science assessment: global statistics of a frame's DEM tile.

From the DEM under a frame (the on-board mosaic's cells in its footprint), the coarse level
computes the feature vector the richness rules read:

- the shares of the six terrain classes of :func:`ilp.morphometry.features` (planar, pit,
  channel, pass, ridge, peak) among the valid cells;
- slope statistics from the local quadratic fit of :func:`ilp.morphometry.fit_quadratic`:
  mean, 90th percentile and spread (standard deviation), degrees, and the contrast, the 90th
  percentile over the median: steep walls on a gentle background (craters and channels cut
  into a plain) give a high contrast, rolling uplands steep everywhere a low one;
- the spread of the slopes on a grid four times coarser (at most 64 cells a side when the
  tile's size sets the grid): where the DEM's noise dominates the slopes of the fine grid (a
  smooth plain), the relief's own slopes still show there;
- the relief (2nd to 98th percentile of the heights, metres) and its ``log10(1 + relief)``
  (relief spans three decades between plains and uplands, the memberships are linear);
- the roughness: the RMS of the heights about the local quadratic (metres), the relief finer
  than the fitting window.

The tile is first averaged down to at most ``max_cells`` on a side (cells of whole multiples
of the DEM's), so the coarse level's cost does not grow with the camera's resolution; in
flight, over blocks the flight's scale sets once (``block``), so every frame's statistics are
of the same ground cell whatever its height and heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from affine import Affine
from numpy.typing import NDArray

from ilp import _validate as check
from ilp import morphometry
from ilp.dem import Dem
from ilp.errors import InputError

__all__ = ["COARSE_FEATURES", "Coarse", "coarse_features", "coarse_level", "decimate"]

#: The names of the coarse feature vector, in order.
COARSE_FEATURES = (
    "share_planar",
    "share_pit",
    "share_channel",
    "share_pass",
    "share_ridge",
    "share_peak",
    "slope_mean_deg",
    "slope_p90_deg",
    "slope_std_deg",
    "slope_contrast",
    "slope_std_wide_deg",
    "relief_m",
    "relief_log",
    "roughness_m",
    "valid_fraction",
)

_CLASS_NAMES = ("planar", "pit", "channel", "pass", "ridge", "peak")  # codes 1..6


def decimate(dem: Dem, max_cells: int, block: int | None = None) -> Dem:
    """The DEM averaged over blocks of k × k cells: ``block`` cells if given, else the fewest
    so that neither side exceeds ``max_cells``.

    A block's height is the mean of its valid cells (NaN if it has none). A flight gives every
    tile the same ``block`` (:func:`ilp.onboard.science.assess.level_block`): a block set by
    each tile's own size would change with the frame's height and heading, and the slopes and
    noise of the averaged grid with it.
    """
    if max_cells < 8:
        raise InputError(f"max_cells must be at least 8, got {max_cells}")
    if block is not None:
        check.positive_int("block", block)
    z = dem.as_float()
    k = max(1, math.ceil(max(z.shape) / max_cells)) if block is None else block
    if k == 1:
        return Dem(z.astype(np.float64), dem.transform, dem.crs, None)
    rows, cols = (z.shape[0] // k) * k, (z.shape[1] // k) * k
    blocks = z[:rows, :cols].reshape(rows // k, k, cols // k, k)
    valid = np.isfinite(blocks)
    total = np.where(valid, blocks, 0.0).sum(axis=(1, 3))
    count = valid.sum(axis=(1, 3))
    mean = np.divide(total, count, out=np.full(total.shape, np.nan), where=count > 0)
    return Dem(mean, dem.transform @ Affine.scale(k), dem.crs, None)


@dataclass(frozen=True)
class Coarse:
    """The coarse level of a tile: its feature vector and the maps it came from.

    ``dem`` is the decimated tile; ``classes`` its terrain classes (codes of
    :class:`ilp.morphometry.FeatureMap`, 0 no data) and ``slope_deg`` its slope (NaN where no
    fit), both on the decimated grid; ``None`` when the tile has no valid window.
    """

    features: dict[str, float]
    dem: Dem
    classes: NDArray[np.uint8] | None
    slope_deg: NDArray[np.float64] | None


def coarse_features(dem: Dem, **kwargs: Any) -> dict[str, float]:
    """The coarse feature vector of a DEM tile: :func:`coarse_level`'s ``features``."""
    return coarse_level(dem, **kwargs).features


def coarse_level(
    dem: Dem,
    *,
    max_cells: int = 256,
    block: int | None = None,
    size: int = 3,
    slope_tolerance_deg: float = 1.0,
    curvature_tolerance: float = 1e-4,
) -> Coarse:
    """The coarse level of a DEM tile (see the module docstring).

    Parameters
    ----------
    dem : Dem
        The DEM under the frame; NaN (or nodata) where nothing was measured.
    max_cells : int
        The tile is averaged down to at most this many cells on a side first...
    block : int, optional
        ... or over blocks of this many cells (:func:`decimate`).
    size : int
        The morphometric window, cells (odd, ≥ 3).
    slope_tolerance_deg, curvature_tolerance : float
        The terrain classes' tolerances (:func:`ilp.morphometry.features`).

    Returns
    -------
    Coarse
        ``features`` holds :data:`COARSE_FEATURES`, NaN for statistics of a tile with no
        valid window.
    """
    small = decimate(dem, max_cells, block)
    z = small.as_float()
    valid = np.isfinite(z)
    out = dict.fromkeys(COARSE_FEATURES, math.nan)
    out["valid_fraction"] = float(valid.mean()) if z.size else 0.0
    if valid.sum() < size * size:
        return Coarse(out, small, None, None)
    fmap = morphometry.features(
        small, size=size, slope_tolerance=slope_tolerance_deg,
        curvature_tolerance=curvature_tolerance,
    )  # fmt: skip
    classes = fmap.classes
    n = int((classes > 0).sum())
    if n:
        for code, name in enumerate(_CLASS_NAMES, start=1):
            out[f"share_{name}"] = float((classes == code).sum() / n)
    quad = morphometry.fit_quadratic(small, size)
    slope = morphometry.variable(quad, "slope")
    ok = np.isfinite(slope)
    if ok.any():
        p50, p90 = np.percentile(slope[ok], [50, 90])
        out["slope_mean_deg"] = float(slope[ok].mean())
        out["slope_p90_deg"] = float(p90)
        out["slope_std_deg"] = float(slope[ok].std())
        out["slope_contrast"] = float(p90 / p50) if p50 > 0 else math.nan
        residual: NDArray[np.float64] = (z - quad.coeffs[5])[ok & valid]
        out["roughness_m"] = float(np.sqrt(np.mean(residual**2))) if residual.size else math.nan
    wide = decimate(small, max(8, max_cells // 4), None if block is None else 4)
    if np.isfinite(wide.as_float()).sum() >= size * size:
        wide_slope = morphometry.variable(morphometry.fit_quadratic(wide, size), "slope")
        if np.isfinite(wide_slope).any():
            out["slope_std_wide_deg"] = float(np.nanstd(wide_slope))
    lo, hi = np.percentile(z[valid], [2, 98])
    out["relief_m"] = float(hi - lo)
    out["relief_log"] = math.log10(1.0 + out["relief_m"])
    return Coarse(out, small, classes, slope)
