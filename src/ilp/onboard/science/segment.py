"""The deeper levels of the science assessment: ridges, craters and channels, image texture.

Three levels, each scheduled on its own by the time model (:data:`FULL_LEVELS`), each
returning a frozen result with a ``features`` dict (names in :data:`RIDGE_FEATURES`,
:data:`SEGMENT_FEATURES`, :data:`TEXTURE_FEATURES`; NaN where a figure cannot be computed)
and its geometry:

``ridges`` (:func:`extract_ridges`)
    Crest lines (crater rims, scarps, wrinkle ridges) from the Hessian of the Gaussian-smoothed
    heights: a cell is a crest where the most negative principal curvature exceeds a threshold
    set from the DEM's own noise, and the height has its maximum across the crest inside the
    cell (Steger's line criterion). The crest cells are thinned to one-cell lines and traced
    into polylines in map coordinates, each with its length and prominence (crest height above
    the mean of its two flanks).
``segments`` (:func:`segment`)
    Joins the cells by their spatial relations. Craters: candidates (centre and radius) are the
    peaks of the DEM's correlation with a crater's template over a pyramid of radii, the local
    plane taken out (so a crater on a slope scores as one on the flat); from each, rays are
    cast to the first crest cell beyond 0.6 of its radius (so the small craters on a large one's
    floor do not stop them); a circle is fitted to the hits (algebraic Kåsa fit, trimmed,
    refined by Gauss–Newton on the geometric distance), re-cast from the fitted circle and
    refitted; a fit is a crater when its rim is closed enough, round enough, holds the seed and
    stands high enough above its floor.
    Channels: valley cells (the mirror of the crest detector, at a channel's scale) of
    elongated connected shape, thinned and traced along their axis, joined across short gaps.
``texture`` (:func:`image_texture`)
    Statistics of the frame's image normalised by its significant bits: robust contrast,
    histogram entropy, gradient energy and the heterogeneity of the per-block local contrast
    (:func:`ilp.onboard.science.texture.texture_map`).

Everything works on the grid's cells (rows, cols) and reports in map units through the DEM's
transform (x east, y north, metres for the on-board mosaic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numba
import numpy as np
from affine import Affine
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ilp.dem import Dem
from ilp.errors import InputError
from ilp.onboard.science.features import decimate
from ilp.onboard.science.lines import (
    _curvature_noise,
    _filled,
    _line_cells,
    _sample,
    _smooth_line,
    _thin,
    _to_xy,
    _trace,
)
from ilp.onboard.science.ridges import Ridges, _check_dem, _check_positive, _grid
from ilp.onboard.science.texture import texture_map

__all__ = [
    "FULL_LEVELS",
    "SEGMENT_FEATURES",
    "TEXTURE_FEATURES",
    "Channels",
    "CraterFits",
    "Segmentation",
    "Texture",
    "image_texture",
    "segment",
]

#: The deeper levels, in the order the time model schedules them after the coarse one.
FULL_LEVELS = ("ridges", "segments", "texture")


#: Segment-level features (see :func:`segment`).
SEGMENT_FEATURES = (
    "crater_count",
    "crater_density_per_km2",
    "crater_largest_d_m",
    "crater_median_d_m",
    "crater_depth_ratio",
    "crater_area_share",
    "crater_completeness",
    "channel_count",
    "channel_length_km",
    "channel_density_km_per_km2",
    "channel_width_m",
    "channel_depth_m",
    "channel_sinuosity",
)

#: Texture-level features (see :func:`image_texture`).
TEXTURE_FEATURES = (
    "tex_contrast",
    "tex_entropy_bits",
    "tex_gradient_rms",
    "tex_local_contrast",
    "tex_heterogeneity",
    "tex_busy_share",
    "tex_saturated_share",
)

_N_RAYS = 48
#: A ray looks for the rim between these multiples of the expected radius (:func:`_cast`):
#: the template's radius first, then the fitted circle's.
_RIM_SEARCH = ((0.6, 1.5), (0.8, 1.25))
#: Crater templates per octave of radius, and the least share of a template's disc that must
#: be measured (:func:`_candidates`).
_TEMPLATES_PER_OCTAVE = 2
_TEMPLATE_COVER = 0.7


# ------------------------------------------------------------------------------------------
# Results
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CraterFits:
    """Craters found as circles fitted to rim crests; arrays of shape (n,).

    Parameters
    ----------
    x_m, y_m : ndarray
        Centre, map units.
    diameter_m : ndarray
        Rim-crest diameter, map units.
    depth_m : ndarray
        Rim crest (median over the rim) minus the floor (lowest height inside 0.3 R).
    rim_height_m : ndarray
        Rim crest above the median height of the ring at 2 R (NaN where that ring is off the
        tile).
    rms_m : ndarray
        RMS distance of the kept rim points from the circle, map units.
    completeness : ndarray
        Share of the rim's angular sectors (48) holding a kept rim point, in [0, 1].
    """

    x_m: NDArray[np.float64]
    y_m: NDArray[np.float64]
    diameter_m: NDArray[np.float64]
    depth_m: NDArray[np.float64]
    rim_height_m: NDArray[np.float64]
    rms_m: NDArray[np.float64]
    completeness: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.x_m.size)


@dataclass(frozen=True)
class Channels:
    """Channels traced along their axis.

    Parameters
    ----------
    lines_xy_m : tuple of ndarray of shape (n, 2)
        Each channel's axis (x, y), map units.
    length_m, width_m, depth_m : ndarray of shape (n_channels,)
        Length along the axis, mean width of the valley cells (area / length) and mean depth
        (mean of the two banks minus the axis height), map and height units.
    """

    lines_xy_m: tuple[NDArray[np.float64], ...]
    length_m: NDArray[np.float64]
    width_m: NDArray[np.float64]
    depth_m: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.lines_xy_m)


@dataclass(frozen=True)
class Segmentation:
    """Craters and channels of a DEM tile.

    Parameters
    ----------
    features : dict of str to float
        :data:`SEGMENT_FEATURES`.
    craters : CraterFits
    channels : Channels
    """

    features: dict[str, float]
    craters: CraterFits
    channels: Channels


@dataclass(frozen=True)
class Texture:
    """Texture statistics of a frame's image.

    Parameters
    ----------
    features : dict of str to float
        :data:`TEXTURE_FEATURES`.
    block_map : ndarray of shape (rows // block_px, cols // block_px)
        Local contrast score of each block in [0, 1) (empty for an image smaller than a block).
    block_px : int
        The blocks' side, pixels.
    """

    features: dict[str, float]
    block_map: NDArray[np.float64] = field(repr=False)
    block_px: int


# ------------------------------------------------------------------------------------------
# Shared grid operations
# ------------------------------------------------------------------------------------------


def _hessian(
    zs: NDArray[np.float32],
) -> tuple[NDArray[np.float32], ...]:
    """First and second central differences (per cell) of a smoothed grid: gx, gy, hxx, hyy, hxy.

    x runs along the columns, y along the rows (down).
    """
    gx = np.zeros_like(zs)
    gy = np.zeros_like(zs)
    hxx = np.zeros_like(zs)
    hyy = np.zeros_like(zs)
    hxy = np.zeros_like(zs)
    gx[:, 1:-1] = 0.5 * (zs[:, 2:] - zs[:, :-2])
    gy[1:-1, :] = 0.5 * (zs[2:, :] - zs[:-2, :])
    hxx[:, 1:-1] = zs[:, 2:] - 2.0 * zs[:, 1:-1] + zs[:, :-2]
    hyy[1:-1, :] = zs[2:, :] - 2.0 * zs[1:-1, :] + zs[:-2, :]
    hxy[1:-1, 1:-1] = 0.25 * (zs[2:, 2:] - zs[2:, :-2] - zs[:-2, 2:] + zs[:-2, :-2])
    return gx, gy, hxx, hyy, hxy


def _polyline_length(rc: NDArray[np.float64]) -> float:
    return float(np.sum(np.hypot(*np.diff(rc, axis=0).T))) if len(rc) > 1 else 0.0


# ------------------------------------------------------------------------------------------
# Level 2: craters and channels
# ------------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True, inline="always")
def _bilinear(img: NDArray[np.float32], r: float, c: float) -> float:
    rows, cols = img.shape
    r = min(max(r, 0.0), rows - 1.000001)
    c = min(max(c, 0.0), cols - 1.000001)
    i = int(r)
    j = int(c)
    fr = r - i
    fc = c - j
    return (
        img[i, j] * (1 - fr) * (1 - fc)
        + img[i, j + 1] * (1 - fr) * fc
        + img[i + 1, j] * fr * (1 - fc)
        + img[i + 1, j + 1] * fr * fc
    )


@numba.njit(cache=True, nogil=True)
def _kink(zr: NDArray[np.float32], r0: float, c0: float, dr: float, dc: float, sb: float) -> float:
    """Where the lines fitted to the inner and the outer flank around ``sb`` cross (ray units).

    Each line is the least-squares fit of the samples 0.75 to 2.5 cells from ``sb``; returns
    ``sb`` when the flanks do not form a crest.
    """
    sums = np.zeros((2, 5))  # n, Σt, Σt², Σz, Σtz per side
    t = 0.75
    while t <= 2.5:
        for side in range(2):
            u = sb - t if side == 0 else sb + t
            if u < 0.5:
                continue
            v = _bilinear(zr, r0 + u * dr, c0 + u * dc)
            sums[side, 0] += 1.0
            sums[side, 1] += u
            sums[side, 2] += u * u
            sums[side, 3] += v
            sums[side, 4] += u * v
        t += 0.25
    k = np.zeros(2)
    b = np.zeros(2)
    for side in range(2):
        n, st, stt, sz, stz = sums[side]
        den = n * stt - st * st
        if n < 3 or den <= 1e-12:
            return sb
        k[side] = (n * stz - st * sz) / den
        b[side] = (sz - k[side] * st) / n
    if not (k[0] > 0.0 and k[1] < 0.0):
        return sb
    return (b[1] - b[0]) / (k[0] - k[1])


@numba.njit(cache=True, nogil=True)
def _cast(
    zs: NDArray[np.float32],
    zr: NDArray[np.float32],
    ok: NDArray[np.bool_],
    hit: NDArray[np.uint8],
    r0: float,
    c0: float,
    rad: float,
    search: tuple[float, float],
    ys: NDArray[np.float64],
    xs: NDArray[np.float64],
) -> int:
    """Cast the rays from (r0, c0) and take each one's crest near the radius ``rad``.

    A ray runs out from ``search[0]`` times ``rad`` to the first crest cell (``hit``) within
    ``search[1]`` times ``rad``, over measured cells only; its rim point is the highest
    point of ``zr`` (lightly smoothed heights) within ±1.5 cells of it, if above the centre.
    Starting out at a share of the expected radius keeps the small craters on a large crater's
    floor from stopping its rays. Rim points are written to ys, xs; returns the number of rays
    that found one.
    """
    rows, cols = zs.shape
    n = 0
    z0 = _bilinear(zs, r0, c0)
    lo = max(1.5, search[0] * rad)
    hi = search[1] * rad
    for k in range(_N_RAYS):
        th = 2.0 * math.pi * k / _N_RAYS
        dr = math.sin(th)
        dc = math.cos(th)
        s = lo
        while s <= hi:
            i = int(r0 + s * dr + 0.5)
            j = int(c0 + s * dc + 0.5)
            if i < 0 or j < 0 or i >= rows or j >= cols or not ok[i, j]:
                s = hi + 1.0
                break
            if hit[i, j]:
                break
            s += 0.5
        if s > hi:
            continue
        best = -1e30
        sb = s
        t = s - 1.5
        while t <= s + 1.5:
            v = _bilinear(zr, r0 + t * dr, c0 + t * dc)
            if v > best:
                best = v
                sb = t
            t += 0.25
        if best <= z0:
            continue
        # Sub-cell crest: the crossing of the lines fitted to the two flanks (the highest
        # sample leans to the gentler flank, half a cell on average).
        # Iterated so that the flank windows centre on the crossing: a rounded rim with a
        # low outer flank (degraded craters) has its highest sample well outside the crest.
        sk = sb
        for _ in range(3):
            sn = _kink(zr, r0, c0, dr, dc, sk)
            if abs(sn - sb) > 2.5:
                break
            sk = sn
        sb = sk
        ys[n] = r0 + sb * dr
        xs[n] = c0 + sb * dc
        n += 1
    return n


@numba.njit(cache=True, nogil=True)
def _fit_circle(
    ys: NDArray[np.float64],
    xs: NDArray[np.float64],
    n: int,
    keep: NDArray[np.bool_],
    r0: float,
    c0: float,
) -> tuple[float, float, float, float, int]:
    """Trimmed circle fit: Kåsa, drop far points, Gauss–Newton on the geometric distance.

    The first trim is about the 30 % quantile of the distances from the rays' origin (r0, c0),
    so that rays that ran past a gap in the rim to another crest cannot pull the algebraic fit.
    Returns (row, col, radius, rms, kept); radius −1 when the fit fails.
    """
    dist = np.empty(n)
    for i in range(n):
        dist[i] = math.hypot(ys[i] - r0, xs[i] - c0)
    # Overshoots are one-sided (a ray that misses a faint stretch of rim runs on to a farther
    # crest), so the first guess of the radius is a lower quantile, not the median.
    med = np.quantile(dist, 0.3)
    for i in range(n):
        keep[i] = abs(dist[i] - med) <= max(1.5, 0.2 * med)
    cy = cx = rad = 0.0
    for _ in range(2):
        # Kåsa: x² + y² + D x + E y + F = 0 by linear least squares (normal equations).
        a = np.zeros((3, 3))
        b = np.zeros(3)
        m = 0
        for i in range(n):
            if not keep[i]:
                continue
            v = np.array([xs[i], ys[i], 1.0])
            w = -(xs[i] * xs[i] + ys[i] * ys[i])
            for p in range(3):
                b[p] += v[p] * w
                for q in range(3):
                    a[p, q] += v[p] * v[q]
            m += 1
        if m < 5:
            return 0.0, 0.0, -1.0, 0.0, 0
        if abs(np.linalg.det(a)) < 1e-9:
            return 0.0, 0.0, -1.0, 0.0, 0
        sol = np.linalg.solve(a, b)
        cx = -0.5 * sol[0]
        cy = -0.5 * sol[1]
        r2 = cx * cx + cy * cy - sol[2]
        if r2 <= 0:
            return 0.0, 0.0, -1.0, 0.0, 0
        rad = math.sqrt(r2)
        # Trim: keep points within max(1.5 cells, 0.15 R) of the circle (median-centred).
        res = np.empty(n)
        for i in range(n):
            res[i] = math.hypot(xs[i] - cx, ys[i] - cy) - rad
        tol = max(1.5, 0.15 * rad)
        for i in range(n):
            keep[i] = abs(res[i]) <= tol
    # Geometric refinement: minimise Σ (|p - c| - R)² over (cx, cy, R).
    for _ in range(5):
        jtj = np.zeros((3, 3))
        jtr = np.zeros(3)
        for i in range(n):
            if not keep[i]:
                continue
            dx = xs[i] - cx
            dy = ys[i] - cy
            di = math.hypot(dx, dy)
            if di < 1e-9:
                continue
            g = np.array([-dx / di, -dy / di, -1.0])
            ri = di - rad
            for p in range(3):
                jtr[p] += g[p] * ri
                for q in range(3):
                    jtj[p, q] += g[p] * g[q]
        if abs(np.linalg.det(jtj)) < 1e-12:
            break
        step = np.linalg.solve(jtj, jtr)
        cx -= step[0]
        cy -= step[1]
        rad -= step[2]
        if abs(step[0]) + abs(step[1]) + abs(step[2]) < 1e-4:
            break
    ss = 0.0
    m = 0
    for i in range(n):
        if keep[i]:
            e = math.hypot(xs[i] - cx, ys[i] - cy) - rad
            ss += e * e
            m += 1
    if m == 0 or rad <= 0:
        return 0.0, 0.0, -1.0, 0.0, 0
    return cy, cx, rad, math.sqrt(ss / m), m


@numba.njit(cache=True, nogil=True)
def _craters(
    zs: NDArray[np.float32],
    zd: NDArray[np.float32],
    ok: NDArray[np.bool_],
    hit: NDArray[np.uint8],
    seeds: NDArray[np.float64],
    r_min: float,
    r_max: float,
    min_completeness: float,
    max_rms: float,
    min_depth: float,
    min_depth_ratio: float,
) -> NDArray[np.float64]:
    """Crater fits from seeds (row, col, expected radius), cells.

    Rows of (row, col, R, depth, rim_height, rms, completeness, score), cells and heights.
    """
    out = np.empty((seeds.shape[0], 8))
    ys = np.empty(_N_RAYS)
    xs = np.empty(_N_RAYS)
    keep = np.empty(_N_RAYS, np.bool_)
    sect = np.zeros(_N_RAYS, np.uint8)
    rows, cols = zs.shape
    m = 0
    for s in range(seeds.shape[0]):
        sr = seeds[s, 0]
        sc = seeds[s, 1]
        r0, c0 = sr, sc
        rad = seeds[s, 2]
        rms = 0.0
        kept = 0
        n = 0
        for it in range(3):
            n = _cast(zs, zd, ok, hit, r0, c0, rad, _RIM_SEARCH[min(it, 1)], ys, xs)
            if n < min_completeness * _N_RAYS:
                rad = -1.0
                break
            r0, c0, rad, rms, kept = _fit_circle(ys, xs, n, keep, r0, c0)
            if rad < 0 or r0 < 0 or c0 < 0 or r0 > rows - 1 or c0 > cols - 1:
                rad = -1.0
                break
        if rad < r_min or rad > r_max:
            continue
        if math.hypot(r0 - sr, c0 - sc) > 0.5 * rad or rms > max_rms * rad + 0.5:
            continue
        for k in range(_N_RAYS):
            sect[k] = 0
        for i in range(n):
            if keep[i]:
                a = math.atan2(ys[i] - r0, xs[i] - c0)
                k = int((a + math.pi) / (2 * math.pi) * _N_RAYS) % _N_RAYS
                sect[k] = 1
        comp = 0.0
        for k in range(_N_RAYS):
            comp += sect[k]
        comp /= _N_RAYS
        if comp < min_completeness:
            continue
        # Rim: median over the kept rim points of the highest height within ±1 cell radially.
        rim_v = np.empty(kept)
        q = 0
        for i in range(n):
            if not keep[i]:
                continue
            dy = ys[i] - r0
            dx = xs[i] - c0
            d = math.hypot(dy, dx)
            best = -1e30
            t = -1.0
            while t <= 1.0:
                v = _bilinear(zd, r0 + (rad + t) * dy / d, c0 + (rad + t) * dx / d)
                best = max(best, v)
                t += 0.25
            rim_v[q] = best
            q += 1
        rim = np.median(rim_v[:q])
        floor = 1e30
        rf = max(0.3 * rad, 1.0)
        for i in range(int(r0 - rf), int(r0 + rf) + 2):
            for j in range(int(c0 - rf), int(c0 + rf) + 2):
                if 0 <= i < rows and 0 <= j < cols and ok[i, j]:
                    if (i - r0) ** 2 + (j - c0) ** 2 <= rf * rf:
                        floor = min(floor, zd[i, j])
        if floor > 1e29:
            continue
        depth = rim - floor
        if depth < min_depth or depth < min_depth_ratio * 2.0 * rad:
            continue
        ring = np.empty(_N_RAYS)
        nr = 0
        for k in range(_N_RAYS):
            th = 2.0 * math.pi * k / _N_RAYS
            rr = r0 + 2.0 * rad * math.sin(th)
            cc = c0 + 2.0 * rad * math.cos(th)
            if 0 <= rr <= rows - 1 and 0 <= cc <= cols - 1:
                ring[nr] = _bilinear(zd, rr, cc)
                nr += 1
        rim_h = rim - np.median(ring[:nr]) if nr >= _N_RAYS // 2 else np.nan
        out[m, 0] = r0
        out[m, 1] = c0
        out[m, 2] = rad
        out[m, 3] = depth
        out[m, 4] = rim_h
        out[m, 5] = rms
        out[m, 6] = comp
        out[m, 7] = comp - rms / rad
        m += 1
    return out[:m].copy()


def _template(radius: float) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """A fresh simple crater's profile to twice the radius, zero-mean on the disc, and the
    disc: a paraboloid bowl of unit depth below the rim, the rim 0.18 of the depth above the
    surrounding ground, falling off as (r/R)^-3 (Pike 1977; ejecta after McGetchin et al.
    1973). Degraded craters (infilled floors, low rounded rims) correlate less with it but
    still peak at their centre and radius; a second, degraded template found at most 1 % more
    of them on the shipped terrains (crater census, docs/science-levels.md).
    """
    n = math.ceil(2.0 * radius)
    y, x = np.mgrid[-n : n + 1, -n : n + 1].astype(np.float64)
    rho = np.hypot(x, y) / radius
    disc = rho <= 2.0
    t = np.where(rho <= 1.0, rho**2 - 1.0 + 0.18, 0.18 * np.clip(rho, 1.0, 2.0) ** -3)
    t = np.where(disc, t - t[disc].mean(), 0.0)
    return t.astype(np.float32), disc.astype(np.float32)


def _correlate(f: NDArray[np.float32], kernel: NDArray[np.float32]) -> NDArray[np.float32]:
    """Σ f·kernel over each placement of the kernel wholly inside ``f`` (OpenCV's DFT)."""
    return np.asarray(cv2.matchTemplate(f, kernel, cv2.TM_CCORR), dtype=np.float32)


def _template_score(
    f: NDArray[np.float32], f2: NDArray[np.float32], measured: NDArray[np.float32], radius: float
) -> tuple[NDArray[np.float32], int]:
    """The detrended correlation of heights ``f`` (their squares ``f2``) with the crater
    template of ``radius`` at each placement (-1 where under :data:`_TEMPLATE_COVER` of the
    disc is measured or the bowl is not below its rim), and the template's half-width."""
    t, disc = _template(radius)
    n = np.float32(disc.sum())
    half = disc.shape[0] // 2
    yy, xx = np.mgrid[-half : half + 1, -half : half + 1].astype(np.float32) * disc
    # n² × the variance on the disc, less the local plane's part: a crater on a slope scores
    # as one on the flat.
    s1 = _correlate(f, disc)
    var = n * _correlate(f2, disc) - s1 * s1
    var -= _correlate(f, xx) ** 2 * (n / np.float32((xx**2).sum()))
    var -= _correlate(f, yy) ** 2 * (n / np.float32((yy**2).sum()))
    cov = _correlate(f, t)
    ncc = cov * np.sqrt(n / np.float32((t**2).sum())) / np.sqrt(np.maximum(var, 1e-12))
    cover = _correlate(measured, disc)
    keep = (cover >= _TEMPLATE_COVER * n) & (cov > 0)
    return np.where(keep, ncc, np.float32(-1.0)).astype(np.float32), half


def _candidates(
    z: NDArray[np.float64], valid: NDArray[np.bool_], r_min: float, r_max: float, ncc_min: float
) -> NDArray[np.float64]:
    """Crater candidates (row, col, radius, score), cells, by template matching.

    The DEM (gaps filled by a smooth extension) is correlated with crater templates from
    ``r_min`` to ``r_max`` cells, :data:`_TEMPLATES_PER_OCTAVE` an octave, on a pyramid of
    2 × 2 block means (:func:`~ilp.onboard.science.features.decimate`) so that every template
    stays a few cells wide. The score is the normalised cross-correlation with the local plane
    removed from the DEM's variance (:func:`_template_score`). Candidates are the local maxima
    of the score at each radius, at least ``ncc_min``; of candidates with close centres and
    radii the best-scoring is kept (:func:`_distinct`).
    """
    out: list[NDArray[np.float64]] = [np.zeros((0, 4))]
    grid = np.where(valid, z, np.nan)
    scale = 1
    radii = [r_min * 2.0 ** (i / _TEMPLATES_PER_OCTAVE) for i in range(_TEMPLATES_PER_OCTAVE)]
    while radii[0] * scale <= r_max:
        ok = np.isfinite(grid)
        if min(grid.shape) < 2 * math.ceil(2.0 * radii[-1]) + 3 or ok.sum() < 16:
            break
        filled, _ = _filled(grid, 3.0)
        f = np.where(ok, grid, filled).astype(np.float32)
        f -= np.float32(f[ok].mean())
        f2 = f * f
        okf = ok.astype(np.float32)
        for rad in radii:
            if rad * scale > r_max:
                break
            score, half = _template_score(f, f2, okf, rad)
            peak = score >= cv2.dilate(score, np.ones((3, 3), np.uint8))
            ij = np.argwhere(peak & (score >= ncc_min))
            rc = (ij + half + 0.5) * scale - 0.5
            radius = np.full(len(ij), rad * scale)
            out.append(np.column_stack([rc, radius, score[ij[:, 0], ij[:, 1]]]))
        grid = decimate(Dem(grid, Affine.scale(1.0, -1.0)), 8, 2).as_float()
        scale *= 2
    cand = np.concatenate(out).astype(np.float64)
    cand = cand[np.argsort(-cand[:, 3], kind="stable")]
    return cand[_distinct(cand)]


@numba.njit(cache=True, nogil=True)
def _distinct(circles: NDArray[np.float64]) -> NDArray[np.int64]:
    """Indices of the circles (row, col, radius, ...; best first) that are not a better one's
    duplicate: a centre within half the larger radius and radii within a factor 1/0.7."""
    kept = np.empty(circles.shape[0], np.int64)
    m = 0
    for i in range(circles.shape[0]):
        r, c, rad = circles[i, 0], circles[i, 1], circles[i, 2]
        dup = False
        for q in range(m):
            j = kept[q]
            rj = circles[j, 2]
            if math.hypot(r - circles[j, 0], c - circles[j, 1]) < 0.5 * max(rad, rj) and (
                0.7 < rad / rj < 1.0 / 0.7
            ):
                dup = True
                break
        if not dup:
            kept[m] = i
            m += 1
    return kept[:m].copy()


def _suppress(fits: NDArray[np.float64]) -> NDArray[np.float64]:
    """Keep the best-scoring of fits that describe the same crater (close centres, radii)."""
    best = fits[np.argsort(-fits[:, 7], kind="stable")]
    return best[_distinct(best)]


def _disc_share(fits: NDArray[np.float64], valid: NDArray[np.bool_]) -> float:
    """Share of the valid cells inside at least one crater's rim circle."""
    mask = np.zeros(valid.shape, np.uint8)
    for r, c, rad in fits[:, :3]:
        cv2.circle(mask, (round(c * 16), round(r * 16)), round(rad * 16), 1, -1, cv2.LINE_8, 4)
    n = int(valid.sum())
    return float((mask.astype(bool) & valid).sum() / n) if n else math.nan


def _channels(
    grid: Dem,
    z: NDArray[np.float64],
    noise: float,
    sigma_cells: float,
    snr: float,
    min_length_cells: float,
    min_elongation: float,
    craters: NDArray[np.float64],
) -> Channels:
    """Valley cells of elongated connected shape, traced along their axis and joined."""
    zs, ok = _filled(z, sigma_cells)
    zd, _ = _filled(z, 1.0)
    ok &= np.isfinite(z)
    threshold = max(snr * noise * _curvature_noise(sigma_cells), 0.01)
    hx = _hessian(-zs)
    half_tr = 0.5 * (hx[2] + hx[3])
    disc = np.sqrt(0.25 * (hx[2] - hx[3]) ** 2 + hx[4] ** 2)
    lam_across, lam_along = half_tr - disc, half_tr + disc
    region = (-lam_across > threshold) & (-lam_across > 2.0 * np.abs(lam_along)) & ok
    axis, _, _ = _line_cells(zs, ok, -1.0, threshold, 2.0)
    # Crater floors are bowls, not channels: leave out the cells inside found rims.
    if craters.size:
        inside = np.zeros(z.shape, np.uint8)
        for r, c, rad in craters[:, :3]:
            cv2.circle(inside, (round(c), round(r)), round(1.2 * rad), 1, -1)
        region &= inside == 0
        axis &= inside == 0
    _, labels, stats, _ = cv2.connectedComponentsWithStats(region.astype(np.uint8), connectivity=8)
    skel = (axis & region).astype(np.uint8)
    # Close one-cell breaks in the axis before thinning.
    skel = np.asarray(cv2.dilate(skel, np.ones((3, 3), np.uint8)), np.uint8) & region
    skel = skel.astype(np.uint8)
    _thin(skel)
    pts, offs = _trace(skel)
    chains = [pts[offs[k] : offs[k + 1]].astype(np.float64) for k in range(offs.size - 1)]
    chains = [c for c in chains if len(c) >= 3]
    chains = _join(chains, gap=max(3.0 * sigma_cells, 4.0))
    res = grid.resolution[0]
    lines: list[NDArray[np.float64]] = []
    lengths: list[float] = []
    widths: list[float] = []
    depths: list[float] = []
    for rc in chains:
        length = _polyline_length(rc)
        if length < min_length_cells:
            continue
        r = rc[:, 0].astype(np.int64)
        c = rc[:, 1].astype(np.int64)
        labs = labels[r, c]
        labs = labs[labs > 0]
        if labs.size == 0:
            continue
        area = float(sum(stats[lab, cv2.CC_STAT_AREA] for lab in np.unique(labs)))
        # Width: the region's area over the axis length, but not more than the regions the
        # line crosses can hold (regions are shared by joined pieces).
        width = min(area / max(length, 1.0), float(2 * sigma_cells * 4))
        if length / max(width, 1.0) < min_elongation:
            continue
        sm = _smooth_line(rc)
        length = _polyline_length(sm)
        w_cells, depth = _cross_section(zd, sm, 1.5 * width + 2.0 * sigma_cells)
        lines.append(_to_xy(grid.transform, sm))
        lengths.append(length * res)
        widths.append(w_cells * res)
        depths.append(depth)
    return Channels(tuple(lines), np.asarray(lengths), np.asarray(widths), np.asarray(depths))


def _cross_section(
    zd: NDArray[np.float32], rc: NDArray[np.float64], reach: float
) -> tuple[float, float]:
    """Width at half depth and depth of a valley from its median cross-profile.

    Profiles are sampled across the axis (normal to the smoothed line) out to ±``reach``
    cells at every vertex; their median (robust to side valleys and to the ends) gives the
    bed (lowest value within a quarter of the reach), the banks (the highest value on each
    side) and the width between the points where the profile crosses the mean of bed and
    the lower bank. Returns (width in cells, depth in height units); NaN when unmeasurable.
    """
    if len(rc) < 3:
        return math.nan, math.nan
    tan = np.gradient(rc, axis=0)
    tn = np.hypot(tan[:, 0], tan[:, 1])
    tan /= np.maximum(tn, 1e-9)[:, None]
    normal = np.stack([-tan[:, 1], tan[:, 0]], axis=1)  # (drow, dcol)
    offs = np.arange(-reach, reach + 0.25, 0.5)
    rr = rc[:, None, 0] + offs[None, :] * normal[:, None, 0]
    cc = rc[:, None, 1] + offs[None, :] * normal[:, None, 1]
    prof = _sample(zd, rr.ravel(), cc.ravel()).reshape(rr.shape)
    prof = np.median(prof - prof[:, [len(offs) // 2]], axis=0)
    mid = len(offs) // 2
    q = max(1, len(offs) // 8)
    ib = mid - q + int(np.argmin(prof[mid - q : mid + q + 1]))
    bed = prof[ib]
    left, right = prof[: ib + 1], prof[ib:]
    bank = min(float(left.max()), float(right.max()))
    depth = bank - bed
    if not depth > 0:
        return math.nan, math.nan
    half = bed + 0.5 * depth
    # First crossing of the half level going out from the bed on each side (interpolated).
    il = ib - int(np.argmax(left[::-1] >= half))
    ir = ib + int(np.argmax(right >= half))
    if prof[il] < half or prof[ir] < half:
        return math.nan, float(depth)
    fl = (half - prof[il + 1]) / (prof[il] - prof[il + 1]) if il + 1 <= ib else 0.0
    fr = (half - prof[ir - 1]) / (prof[ir] - prof[ir - 1]) if ir - 1 >= ib else 0.0
    xl = offs[il + 1] - fl * 0.5
    xr = offs[ir - 1] + fr * 0.5
    return float(xr - xl), float(depth)


def _join(chains: list[NDArray[np.float64]], gap: float) -> list[NDArray[np.float64]]:
    """Join polylines end to end across gaps up to ``gap`` cells, when the directions agree.

    Greedy over the candidate pairs of ends (a k-d tree's pairs within ``gap``) by distance:
    two ends join when their outward directions (over four vertices) are opposed within 45°,
    the gap runs along them, neither end is taken and the join closes no loop.
    """
    n = len(chains)
    if n < 2:
        return chains
    pos = np.empty((2 * n, 2))
    out = np.empty((2 * n, 2))
    for i, c in enumerate(chains):
        k = min(4, len(c) - 1)
        pos[2 * i], pos[2 * i + 1] = c[0], c[-1]
        out[2 * i], out[2 * i + 1] = c[0] - c[k], c[-1] - c[-1 - k]
    out /= np.maximum(np.hypot(out[:, 0], out[:, 1]), 1e-9)[:, None]
    pairs = cKDTree(pos).query_pairs(gap, output_type="ndarray")
    if pairs.size:
        pairs = pairs[pairs[:, 0] // 2 != pairs[:, 1] // 2]
    if pairs.size == 0:
        return chains
    ea, eb = pairs[:, 0], pairs[:, 1]
    vec = pos[eb] - pos[ea]
    dist = np.hypot(vec[:, 0], vec[:, 1])
    unit = vec / np.maximum(dist, 1e-9)[:, None]
    opposed = np.sum(out[ea] * -out[eb], axis=1) >= math.cos(math.radians(45.0))
    along = (dist <= 1.5) | (
        (np.sum(out[ea] * unit, axis=1) >= 0.5) & (np.sum(out[eb] * -unit, axis=1) >= 0.5)
    )
    good = np.flatnonzero(opposed & along)
    good = good[np.argsort(dist[good], kind="stable")]
    link = np.full(2 * n, -1, np.int64)
    parent = np.arange(n)

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = int(parent[i])
        return i

    for g in good:
        a, b = int(ea[g]), int(eb[g])
        if link[a] >= 0 or link[b] >= 0:
            continue
        ra, rb = root(a // 2), root(b // 2)
        if ra == rb:
            continue
        parent[ra] = rb
        link[a], link[b] = b, a
    joined: list[NDArray[np.float64]] = []
    done = np.zeros(n, bool)
    for i in range(n):
        if done[i]:
            continue
        # Walk to one free end of this group, then along it.
        e = 2 * i
        seen = 0
        while link[e] >= 0 and seen <= n:
            e = int(link[e]) ^ 1
            seen += 1
        parts = []
        while True:
            ci = e // 2
            done[ci] = True
            parts.append(chains[ci] if e % 2 == 0 else chains[ci][::-1])
            nxt = int(link[e ^ 1])
            if nxt < 0:
                break
            e = nxt
        joined.append(np.concatenate(parts))
    return joined


def segment(
    dem: Dem,
    ridges: Ridges,
    *,
    max_cells: int = 512,
    block: int | None = None,
    min_diameter_cells: float = 6.0,
    max_diameter_share: float = 0.5,
    min_completeness: float = 0.6,
    max_rms: float = 0.12,
    min_depth_ratio: float = 0.03,
    min_template_score: float = 0.65,
    snr: float = 4.0,
    channel_sigma_cells: float = 2.5,
    min_channel_length_cells: float = 20.0,
    min_elongation: float = 4.0,
) -> Segmentation:
    """Craters fitted as circles and channels traced as polylines.

    Parameters
    ----------
    dem : Dem
        The DEM under the frame (the one ``ridges`` came from).
    ridges : Ridges
        :func:`~ilp.onboard.science.ridges.extract_ridges` of the same DEM with the same
        ``max_cells`` and ``block``: its ``crest_any_scale`` cells are the rim candidates.
    max_cells, block : int
        As :func:`~ilp.onboard.science.ridges.extract_ridges`.
    min_diameter_cells, max_diameter_share : float
        Rims searched from this diameter (cells) to this share of the tile's shorter side.
    min_completeness : float
        Least share of rays from the depression that must hit a crest, and of the rim's
        sectors that must hold a kept rim point, in (0, 1].
    max_rms : float
        Largest RMS distance of the rim points from the circle, as a share of the radius
        (half a cell more is allowed for the grid).
    min_depth_ratio : float
        Least depth / diameter; the depth must also exceed ``snr`` times the noise.
    min_template_score : float
        Least correlation (detrended) with the crater template for a candidate, in (0, 1].
    snr : float
        As :func:`~ilp.onboard.science.ridges.extract_ridges`, for the depth test and the
        valley detector.
    channel_sigma_cells : float
        Gaussian smoothing of the valley detector, cells (about half a channel's half-width).
    min_channel_length_cells, min_elongation : float
        A channel is at least this long (cells) and this many times longer than wide.

    Returns
    -------
    Segmentation
        The craters, channels and the features :data:`SEGMENT_FEATURES`:

        ``crater_count``, ``crater_density_per_km2``
            Craters found and their number per valid km².
        ``crater_largest_d_m``, ``crater_median_d_m``
            Largest and median rim diameter, m.
        ``crater_depth_ratio``
            Mean depth / diameter (fresh simple craters ~0.2, degraded less).
        ``crater_area_share``
            Share of the valid cells inside a crater rim.
        ``crater_completeness``
            Mean rim completeness (share of the rim seen as crest).
        ``channel_count``, ``channel_length_km``, ``channel_density_km_per_km2``
            Channels found, their total length and length per valid area.
        ``channel_width_m``, ``channel_depth_m``
            Length-weighted mean width and depth of the channels, m.
        ``channel_sinuosity``
            Length-weighted mean of length / end-to-end distance (1 straight).
    """
    dem = _check_dem(dem)
    if not isinstance(ridges, Ridges):
        raise InputError(
            f"ridges must be the Ridges of extract_ridges, got {type(ridges).__name__}"
        )
    if not (0.0 < min_completeness <= 1.0):
        raise InputError(f"min_completeness must be in (0, 1], got {min_completeness}")
    if not (0.0 < min_template_score <= 1.0):
        raise InputError(f"min_template_score must be in (0, 1], got {min_template_score}")
    min_diameter_cells = _check_positive("min_diameter_cells", min_diameter_cells)
    max_diameter_share = _check_positive("max_diameter_share", max_diameter_share)
    channel_sigma_cells = _check_positive("channel_sigma_cells", channel_sigma_cells)
    grid = _grid(dem, max_cells, block)
    if grid.shape != ridges.crest.shape or grid.transform != ridges.transform:
        raise InputError(
            "ridges were extracted from another grid: shape "
            f"{ridges.crest.shape} and transform {tuple(ridges.transform)[:6]} against "
            f"{grid.shape} and {tuple(grid.transform)[:6]} (same DEM, max_cells and block needed)"
        )
    z = grid.as_float()
    res = grid.resolution[0]
    feats = dict.fromkeys(SEGMENT_FEATURES, math.nan)
    valid = np.isfinite(z)
    no_craters = CraterFits(*(np.zeros(0) for _ in range(7)))
    no_channels = Channels((), np.zeros(0), np.zeros(0), np.zeros(0))
    if valid.sum() < 16 or min(z.shape) < 5:
        return Segmentation(feats, no_craters, no_channels)
    area_km2 = float(valid.sum()) * res * res / 1e6
    noise = ridges.noise_m if math.isfinite(ridges.noise_m) else 0.0

    # Craters.
    zs, ok = _filled(z, 1.0)
    ok &= valid
    zd, _ = _filled(z, 0.7)
    r_min = 0.5 * min_diameter_cells
    r_max = 0.5 * max_diameter_share * min(z.shape)
    seeds = _candidates(z, valid, r_min, r_max, min_template_score)[:, :3]
    hit = np.asarray(
        cv2.dilate(ridges.crest_any_scale.astype(np.uint8), np.ones((3, 3), np.uint8)),
        dtype=np.uint8,
    )
    fits = _craters(
        zs, zd, ok, hit, np.ascontiguousarray(seeds), r_min, r_max, min_completeness,
        max_rms, snr * noise * 0.5, min_depth_ratio,
    )  # fmt: skip
    if fits.size:
        fits = _suppress(fits)
    xy = _to_xy(grid.transform, fits[:, :2]) if fits.size else np.zeros((0, 2))
    craters = CraterFits(
        x_m=xy[:, 0].copy(),
        y_m=xy[:, 1].copy(),
        diameter_m=2.0 * fits[:, 2] * res,
        depth_m=fits[:, 3].copy(),
        rim_height_m=fits[:, 4].copy(),
        rms_m=fits[:, 5] * res,
        completeness=fits[:, 6].copy(),
    )
    feats["crater_count"] = float(len(craters))
    feats["crater_density_per_km2"] = len(craters) / area_km2
    feats["crater_area_share"] = _disc_share(fits, valid) if fits.size else 0.0
    if len(craters):
        feats["crater_largest_d_m"] = float(craters.diameter_m.max())
        feats["crater_median_d_m"] = float(np.median(craters.diameter_m))
        feats["crater_depth_ratio"] = float(np.mean(craters.depth_m / craters.diameter_m))
        feats["crater_completeness"] = float(np.mean(craters.completeness))

    # Channels.
    channels = _channels(
        grid, z, noise, channel_sigma_cells, snr, min_channel_length_cells, min_elongation,
        fits,
    )  # fmt: skip
    feats["channel_count"] = float(len(channels))
    total = float(channels.length_m.sum())
    feats["channel_length_km"] = total / 1000.0
    feats["channel_density_km_per_km2"] = total / 1000.0 / area_km2
    if len(channels):
        w = channels.length_m / total
        feats["channel_width_m"] = float(np.sum(w * channels.width_m))
        feats["channel_depth_m"] = float(np.sum(w * channels.depth_m))
        chords = np.array([float(np.hypot(*(ln[-1] - ln[0]))) for ln in channels.lines_xy_m])
        sinuosity = channels.length_m / np.maximum(chords, res)
        feats["channel_sinuosity"] = float(np.sum(w * sinuosity))
    return Segmentation(feats, craters, channels)


# ------------------------------------------------------------------------------------------
# Level 3: image texture
# ------------------------------------------------------------------------------------------


def image_texture(
    image: NDArray[np.integer] | NDArray[np.floating],
    bits: int,
    *,
    block_px: int = 64,
    busy_level: float = 0.5,
) -> Texture:
    """Texture statistics of a frame's image, normalised by its significant bits.

    Parameters
    ----------
    image : ndarray of shape (rows, cols)
        Grey image, integer (or float) data numbers in [0, 2**bits − 1].
    bits : int
        Significant bits of the data numbers (1…16): values are divided by 2**bits − 1, so
        the same scene at any bit depth gives the same features.
    block_px : int
        Block side of the local-contrast map, pixels.
    busy_level : float
        A block with a local-contrast score above this counts as busy.

    Returns
    -------
    Texture
        The block map and the features :data:`TEXTURE_FEATURES`:

        ``tex_contrast``
            Robust contrast: 98th minus 2nd percentile of the normalised values over their
            median (exposure-free), 0 for a flat image.
        ``tex_entropy_bits``
            Shannon entropy of the 256-bin histogram over [0, 1], bits (0…8).
        ``tex_gradient_rms``
            RMS of the Sobel gradient (per pixel) over the mean level.
        ``tex_local_contrast``
            Mean block score of :func:`ilp.onboard.science.texture.texture_map`, [0, 1).
        ``tex_heterogeneity``
            Coefficient of variation (std / mean) of the block scores.
        ``tex_busy_share``
            Share of blocks scoring above ``busy_level``.
        ``tex_saturated_share``
            Share of pixels at 0 or at full scale.
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise InputError(f"image must be 2-D (rows, cols), got shape {img.shape}")
    if img.dtype == np.bool_ or not (
        np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)
    ):
        raise InputError(f"image must hold integer or float data numbers, got dtype {img.dtype}")
    if isinstance(bits, bool) or not isinstance(bits, int | np.integer) or not 1 <= bits <= 16:
        raise InputError(f"bits must be an integer in [1, 16], got {bits!r}")
    if isinstance(block_px, bool) or not isinstance(block_px, int) or block_px < 8:
        raise InputError(f"block_px must be an integer >= 8, got {block_px!r}")
    feats = dict.fromkeys(TEXTURE_FEATURES, math.nan)
    full = float(2**bits - 1)
    if img.size == 0:
        return Texture(feats, np.zeros((0, 0)), block_px)
    if np.issubdtype(img.dtype, np.floating) and not np.all(np.isfinite(img)):
        raise InputError("image holds non-finite values (NaN or inf)")
    # Histogram on the full data-number scale: exact percentiles without a sort.
    if np.issubdtype(img.dtype, np.integer):
        dn = np.clip(img, 0, int(full)).astype(np.int64, copy=False).ravel()
    else:
        dn = np.clip(np.rint(img), 0, full).astype(np.int64).ravel()
    hist = np.bincount(dn, minlength=int(full) + 1).astype(np.float64)
    n = float(dn.size)
    cdf = np.cumsum(hist) / n
    p2, p50, p98 = (float(np.searchsorted(cdf, q)) / full for q in (0.02, 0.5, 0.98))
    feats["tex_contrast"] = (p98 - p2) / p50 if p50 > 0 else (0.0 if p98 == p2 else math.nan)
    bins = np.minimum((np.arange(hist.size) / full * 256).astype(np.int64), 255)
    h256 = np.bincount(bins, weights=hist, minlength=256) / n
    nz = h256[h256 > 0]
    feats["tex_entropy_bits"] = float(-np.sum(nz * np.log2(nz)))
    feats["tex_saturated_share"] = float((hist[0] + hist[-1]) / n)
    f = img.astype(np.float32) * np.float32(1.0 / full)
    mean = float(np.sum(hist * np.arange(hist.size)) / n / full)
    if min(img.shape) >= 3:
        gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
        gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
        g2 = float(np.mean(gx.astype(np.float64) ** 2 + gy.astype(np.float64) ** 2))
        feats["tex_gradient_rms"] = math.sqrt(g2) / mean if mean > 0 else math.nan
    if min(img.shape) >= block_px:
        # texture_map divides by max(level, 1) (data numbers): feed it a fixed 16-bit scale.
        blocks = texture_map(f * np.float32(65535.0), block_px=block_px)
        feats["tex_local_contrast"] = float(blocks.mean())
        bm = float(blocks.mean())
        feats["tex_heterogeneity"] = float(blocks.std() / bm) if bm > 0 else 0.0
        feats["tex_busy_share"] = float(np.mean(blocks > busy_level))
    else:
        blocks = np.zeros((0, 0))
    return Texture(feats, blocks, block_px)
