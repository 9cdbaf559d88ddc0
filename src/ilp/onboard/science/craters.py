"""The crater level of the science assessment: crater rims fitted as circles.

Candidates (centre and radius) are the peaks of the DEM's correlation with a crater's
template over a pyramid of radii, the local plane taken out (so a crater on a slope scores as
one on the flat; :func:`_candidates`); from each, rays are cast to the first crest cell beyond
0.6 of its radius (so the small craters on a large one's floor do not stop them; :func:`_cast`);
a circle is fitted to the hits (algebraic Kåsa fit, trimmed, refined by Gauss–Newton on the
geometric distance; :func:`_fit_circle`), re-cast from the fitted circle and refitted; a fit
is a crater when its rim is closed enough, round enough, holds the seed and stands high enough
above its floor (:func:`_craters`). Of fits that describe the same crater the best-scoring is
kept (:func:`_suppress`).

The crest cells are those of every scale of the ridge level
(:attr:`ilp.onboard.science.ridges.Ridges.crest_any_scale`); :func:`_find_craters` runs the
search on the analysed grid and gives one :data:`CRATER_FIT_DTYPE` record a crater, in cells;
:func:`ilp.onboard.science.segment.segment` turns them into :class:`CraterFits` in map units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np
from affine import Affine
from numpy.typing import NDArray

from ilp.dem import Dem
from ilp.onboard.science.features import decimate
from ilp.onboard.science.lines import _filled

__all__ = ["CRATER_FIT_DTYPE", "CraterFits"]

_N_RAYS = 48
#: A ray looks for the rim between these multiples of the expected radius (:func:`_cast`):
#: the template's radius first, then the fitted circle's.
_RIM_SEARCH = ((0.6, 1.5), (0.8, 1.25))
#: Crater templates per octave of radius, and the least share of a template's disc that must
#: be measured (:func:`_candidates`).
_TEMPLATES_PER_OCTAVE = 2
_TEMPLATE_COVER = 0.7

#: One crater fit on the analysed grid (:func:`_craters`), the record the crater search hands
#: on: the centre (``row``, ``col``) and the rim's ``radius_cells``, in cells; ``depth_m``
#: (rim crest minus floor) and ``rim_height_m`` (rim crest above the ring at 2 R, NaN off the
#: tile), height units; ``rms_cells``, the RMS distance of the kept rim points from the circle;
#: ``completeness``, the share of the rim's sectors holding a kept rim point; ``score``, what
#: ranks fits of the same crater (completeness − rms / radius). All float64.
CRATER_FIT_DTYPE = np.dtype(
    [
        ("row", np.float64),
        ("col", np.float64),
        ("radius_cells", np.float64),
        ("depth_m", np.float64),
        ("rim_height_m", np.float64),
        ("rms_cells", np.float64),
        ("completeness", np.float64),
        ("score", np.float64),
    ]
)


@dataclass(frozen=True, kw_only=True)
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
) -> NDArray[np.void]:
    """Crater fits from seeds (row, col, expected radius), cells.

    One :data:`CRATER_FIT_DTYPE` record a crater, cells and heights.
    """
    out = np.empty(seeds.shape[0], CRATER_FIT_DTYPE)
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
        out[m].row = r0
        out[m].col = c0
        out[m].radius_cells = rad
        out[m].depth_m = depth
        out[m].rim_height_m = rim_h
        out[m].rms_cells = rms
        out[m].completeness = comp
        out[m].score = comp - rms / rad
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


def _suppress(fits: NDArray[np.void]) -> NDArray[np.void]:
    """Keep the best-scoring of fits that describe the same crater (close centres, radii)."""
    best = fits[np.argsort(-fits["score"], kind="stable")]
    return best[_distinct(np.column_stack((best["row"], best["col"], best["radius_cells"])))]


def _disc_share(fits: NDArray[np.void], valid: NDArray[np.bool_]) -> float:
    """Share of the valid cells inside at least one crater's rim circle."""
    mask = np.zeros(valid.shape, np.uint8)
    for r, c, rad in zip(fits["row"], fits["col"], fits["radius_cells"], strict=True):
        cv2.circle(mask, (round(c * 16), round(r * 16)), round(rad * 16), 1, -1, cv2.LINE_8, 4)
    n = int(valid.sum())
    return float((mask.astype(bool) & valid).sum() / n) if n else math.nan


def _find_craters(
    z: NDArray[np.float64],
    valid: NDArray[np.bool_],
    crest_any_scale: NDArray[np.bool_],
    r_min: float,
    r_max: float,
    min_completeness: float,
    max_rms: float,
    min_depth: float,
    min_depth_ratio: float,
    min_template_score: float,
) -> NDArray[np.void]:
    """The craters of the analysed grid: :data:`CRATER_FIT_DTYPE` records, best first.

    Candidates of radius ``r_min`` to ``r_max`` cells from the template
    (:func:`_candidates`, at least ``min_template_score``), their rays cast to the crest cells
    of every scale (``crest_any_scale``, one cell wider) and fitted (:func:`_craters`, with the
    tests of ``min_completeness``, ``max_rms``, ``min_depth`` and ``min_depth_ratio`` that
    :func:`ilp.onboard.science.segment.segment` describes), of each crater the best fit
    (:func:`_suppress`).
    """
    zs, ok = _filled(z, 1.0)
    ok &= valid
    zd, _ = _filled(z, 0.7)
    seeds = _candidates(z, valid, r_min, r_max, min_template_score)[:, :3]
    hit = np.asarray(
        cv2.dilate(crest_any_scale.astype(np.uint8), np.ones((3, 3), np.uint8)),
        dtype=np.uint8,
    )
    fits = _craters(
        zs, zd, ok, hit, np.ascontiguousarray(seeds), r_min, r_max, min_completeness,
        max_rms, min_depth, min_depth_ratio,
    )  # fmt: skip
    if fits.size:
        fits = _suppress(fits)
    return fits
