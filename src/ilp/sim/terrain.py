"""The true terrain of a simulated flight: lazily synthesised Mars-like relief and albedo.

The truth is a grid of cell-centre heights (and normal albedos) at ``resolution_m`` in the
flight plane (x east, y north, heights in metres above the Mars sphere); the true surface is
its bilinear interpolant. Global cell (i, j) is centred at ((i + ½) res, (j + ½) res). The
grid is never held whole: it is generated in tiles of ``spec.tile_cells`` cells on demand and
kept in an LRU cache of ``spec.cache_mib``.

Synthesis, cheapest first, all of it a function of the seed and of *global* lattice indices
only (so any window, in any order or split, gets the same bytes):

1. **Fractal relief** by successive random additions on a dyadic pyramid (Fournier, Fussell &
   Carpenter 1982; Saupe 1988, *The Science of Fractal Images*, ch. 2): level k has spacing
   ``res 2^k``; from a white top level at about ``max_wavelength_m``, each level is refined by
   the Chaikin corner-cutting scheme (the dual quadratic B-spline subdivision: children get
   3/4 of their parent and 1/4 of the nearer neighbour, in x then y), and white noise of
   standard deviation ``σ_k = C (res 2^k)^H`` is added, each value hashed from (seed, level,
   i, j). The spectrum then falls as f^-(2H+2) (2-D) between the top spacing and the cell
   size. The four finest levels get variance gains (:func:`fine_level_gains`) that keep the
   spectrum a power law up to the cell size instead of flattening there, a known artefact of
   random additions. ``C`` is solved exactly at construction so that the RMS bidirectional
   slope ``atan(rms(z(x+L) - z(x)) / L)`` at ``L = slope_baseline_m`` is ``rms_slope_deg``:
   the generator is linear, so the increment variance is a sum over levels of the squared
   response of one level's noise, computed from the subdivision kernel (no sampling).
   Mars topography is self-affine with H ≈ 0.7-0.9 from 0.1 to 10 km (Orosei et al. 2003,
   JGR 108; Kreslavsky & Head 2000, JGR 105, for the bidirectional slope).
2. **Craters**, **channels**, **wrinkle ridges** and **dune fields**: see
   :mod:`ilp.sim.craters` and :mod:`ilp.sim.features`.
3. **Albedo**: a large-scale fractal (H = 0.6) from 100 m up, with RMS ``albedo_rms``
   about ``albedo_mean``; bright fresh ejecta, darker degraded floors and channel beds, dark
   dune sand; per-cell texture of 6 % RMS.

Level L of :meth:`SyntheticTerrain.window` is the truth at spacing ``res 2^L`` as cell area
means: exactly the block mean of the truth cells for L ≤ 2, and for larger L the block mean of
4 x 4 point samples of the level L-2 surface (the pyramid stopped at L-2 with the craters
that level resolves), which differs from the exact mean only by the sub-cell relief, a small
fraction of the relief at that scale (see the tests).

``length_scale`` shrinks every length of the synthetic relief (wavelengths, craters,
features, heights) so the same Mars-like landscape becomes a laboratory model; the grid,
``half_extent_m``, ``mean_height_m`` and ``floor_height_m`` are world values. A bounded
terrain (``half_extent_m``) is shifted so that its fractal relief averages to
``mean_height_m`` over the extent, as a built model would; outside, a smooth step a few
cells wide leads down to the flat floor.

Everything is single-threaded numba; the per-thread scratch buffers make a terrain (or
several, one after another) cheap to use from one thread, not from several at once.
"""

from __future__ import annotations

import functools
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from numba import njit
from numpy.typing import NDArray
from rasterio.transform import Affine

from ilp import _validate as check
from ilp.dem import Dem, read_dem
from ilp.errors import InputError
from ilp.scenario import TerrainSpec
from ilp.sim import craters as _cr
from ilp.sim.craters import (
    Craters,
    hash_gauss,
    lattice_hash,
    lattice_key,
    mix64,
)
from ilp.sim.features import FeatureField, Features

__all__ = [
    "SUPERSAMPLE_LEVELS",
    "FileTerrain",
    "SyntheticTerrain",
    "Terrain",
    "TerrainWindow",
    "fine_level_gains",
    "fractal_increment_variance",
    "make_terrain",
]

#: Levels below a coarse window's level that are point-sampled for its area means.
SUPERSAMPLE_LEVELS = 2
#: Deepest pyramid: 2^22 cells per top spacing (longer wavelengths are clipped).
_MAX_LEVELS = 22
_STREAM_HEIGHT, _STREAM_ALBEDO, _STREAM_TEXTURE, _STREAM_CRATERS = 1, 2, 3, 4
_ALBEDO_HURST = 0.6
_ALBEDO_MIN_WAVELENGTH_M = 100.0
_TEXTURE_RMS = 0.06
#: Range of the normal albedo.
_ALBEDO_MIN, _ALBEDO_MAX = 0.01, 0.95
# The lattice hash, unrolled per row (must equal craters.lattice_hash).
_GOLDEN_HASH = np.uint64(0x9E3779B97F4A7C15)
_KJ_HASH = np.uint64(0xD6E8FEB86659FD93)
#: Largest point-sampled block generated at once when averaging (cells per side).
_CHUNK_CELLS = 1024


# --------------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def _fractal_ranges(
    top: int, stop: int, i0: int, j0: int, ni: int, nj: int
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Global index ranges [lo, hi) of every level a window of level ``stop`` needs."""
    nlev = top - stop + 1
    lo_i = np.empty(nlev, np.int64)
    hi_i = np.empty(nlev, np.int64)
    lo_j = np.empty(nlev, np.int64)
    hi_j = np.empty(nlev, np.int64)
    lo_i[0], hi_i[0], lo_j[0], hi_j[0] = i0, i0 + ni, j0, j0 + nj
    for t in range(1, nlev):
        # Children c need parents c >> 1 and its nearer neighbour.
        lo_i[t] = (lo_i[t - 1] >> 1) - 1
        hi_i[t] = ((hi_i[t - 1] - 1) >> 1) + 2
        lo_j[t] = (lo_j[t - 1] >> 1) - 1
        hi_j[t] = ((hi_j[t - 1] - 1) >> 1) + 2
    return lo_i, hi_i, lo_j, hi_j


@njit(cache=True, nogil=True)
def _fractal_scratch_parts(
    top: int, stop: int, i0: int, j0: int, ni: int, nj: int
) -> tuple[int, int]:
    """Sizes of the ping-pong level buffers and of the x-refined buffer of a window."""
    lo_i, hi_i, lo_j, hi_j = _fractal_ranges(top, stop, i0, j0, ni, nj)
    half = 1
    tmp = 1
    for t in range(lo_i.size):
        nx, ny = hi_i[t] - lo_i[t], hi_j[t] - lo_j[t]
        if t >= 1:
            half = max(half, nx * ny)
        if t + 1 < lo_i.size:
            tmp = max(tmp, nx * (hi_j[t + 1] - lo_j[t + 1]))
    return half, tmp


def _fractal_scratch_size(top: int, stop: int, i0: int, j0: int, ni: int, nj: int) -> int:
    """Scratch (float64 count) that :func:`_fractal_window` needs for this window."""
    half, tmp = _fractal_scratch_parts(top, stop, i0, j0, ni, nj)
    return int(2 * half + tmp)


@njit(cache=True, nogil=True)
def _fractal_window(
    seed: int,
    stream: int,
    sigma: NDArray[np.float64],
    top: int,
    stop: int,
    i0: int,
    j0: int,
    offset: float,
    out: NDArray[np.float64],
    scratch: NDArray[np.float64],
) -> None:
    """Random-addition fractal on the level-``stop`` cells [i0, i0+ni) x [j0, j0+nj).

    Writes ``offset`` + the fractal into ``out`` (nj, ni), row 0 the southernmost. Each
    level is evaluated only on the window plus the one parent cell per side that Chaikin
    refinement needs. ``scratch`` is a flat buffer of :func:`_fractal_scratch_size` values,
    reused across calls so the large intermediate levels never cost fresh pages (a smaller
    one is replaced by a fresh allocation).
    """
    nj, ni = out.shape
    nlev = top - stop + 1
    lo_i, hi_i, lo_j, hi_j = _fractal_ranges(top, stop, i0, j0, ni, nj)
    half, tsize = _fractal_scratch_parts(top, stop, i0, j0, ni, nj)
    if scratch.size < 2 * half + tsize:
        scratch = np.empty(2 * half + tsize)
    buf_a = scratch[:half]
    buf_b = scratch[half : 2 * half]
    buf_t = scratch[2 * half :]
    t = nlev - 1
    nx, ny = hi_i[t] - lo_i[t], hi_j[t] - lo_j[t]
    a = out if t == 0 else buf_a[: ny * nx].reshape((ny, nx))
    key = lattice_key(seed, stream, top)
    sg = sigma[top]
    base = offset if t == 0 else 0.0
    for r in range(ny):
        for c in range(nx):
            a[r, c] = base + sg * hash_gauss(lattice_hash(key, lo_i[t] + c, lo_j[t] + r))
    use_b = True
    for t in range(nlev - 2, -1, -1):
        level = stop + t
        pi0, pj0 = lo_i[t + 1], lo_j[t + 1]
        nx, ny = hi_i[t] - lo_i[t], hi_j[t] - lo_j[t]
        pny = a.shape[0]
        # x: children 2P and 2P+1 of parent P take 3/4 of it and 1/4 of P-1 and P+1.
        tmp = buf_t[: pny * nx].reshape((pny, nx))
        c_first = lo_i[t]
        odd_first = c_first & 1
        k_first = ((c_first + odd_first) >> 1) - pi0
        npairs = (nx - odd_first) // 2
        tail = nx - odd_first - 2 * npairs
        for r in range(pny):
            ar = a[r]
            tr = tmp[r]
            if odd_first:
                k = (c_first >> 1) - pi0
                tr[0] = 0.75 * ar[k] + 0.25 * ar[k + 1]
            for m in range(npairs):
                k = k_first + m
                v = 0.75 * ar[k]
                tr[odd_first + 2 * m] = v + 0.25 * ar[k - 1]
                tr[odd_first + 2 * m + 1] = v + 0.25 * ar[k + 1]
            if tail:
                k = k_first + npairs
                tr[nx - 1] = 0.75 * ar[k] + 0.25 * ar[k - 1]
        if t == 0:
            child = out
        elif use_b:
            child = buf_b[: ny * nx].reshape((ny, nx))
        else:
            child = buf_a[: ny * nx].reshape((ny, nx))
        use_b = not use_b
        key = lattice_key(seed, stream, level)
        sg = sigma[level]
        base = offset if t == 0 else 0.0
        for r in range(ny):
            g = lo_j[t] + r
            p = (g >> 1) - pj0
            q = p - 1 if (g & 1) == 0 else p + 1
            cr = child[r]
            tp = tmp[p]
            tq = tmp[q]
            if sg != 0.0:
                for c in range(nx):
                    cr[c] = (base + (0.75 * tp[c] + 0.25 * tq[c])) + sg * hash_gauss(
                        lattice_hash(key, c_first + c, g)
                    )
            else:
                for c in range(nx):
                    cr[c] = base + (0.75 * tp[c] + 0.25 * tq[c])
        a = child


@njit(cache=True, nogil=True)
def _albedo_compose(
    coarse: NDArray[np.float64],
    ci0: int,
    cj0: int,
    factor: int,
    mean: float,
    texture: float,
    seed: int,
    level: int,
    i0: int,
    j0: int,
    out: NDArray[np.float64],
) -> None:
    """Albedo = (mean + large-scale field) x (1 + texture x per-cell noise), into ``out``.

    The large-scale field is a cell-centred grid ``factor`` times coarser (origin ci0, cj0),
    interpolated bilinearly; ``factor`` 1 uses it as it is.
    """
    nj, ni = out.shape
    key = lattice_key(seed, _STREAM_TEXTURE, level)
    inv = 1.0 / factor
    ic = np.empty(ni, np.int64)
    fx = np.empty(ni)
    for c in range(ni):
        u = (i0 + c + 0.5) * inv - 0.5
        f = math.floor(u)
        ic[c] = int(f) - ci0
        fx[c] = u - f
    ncol = coarse.shape[1]
    row = np.empty(ncol)
    for r in range(nj):
        v = (j0 + r + 0.5) * inv - 0.5
        f = math.floor(v)
        jr = int(f) - cj0
        fy = v - f
        jr1 = min(jr + 1, coarse.shape[0] - 1)
        for k in range(ncol):
            row[k] = mean + coarse[jr, k] + fy * (coarse[jr1, k] - coarse[jr, k])
        base = key + np.uint64(j0 + r) * _KJ_HASH
        for c in range(ni):
            k = ic[c]
            k1 = min(k + 1, ncol - 1)
            g = hash_gauss(mix64(base + np.uint64(i0 + c) * _GOLDEN_HASH))
            out[r, c] = (row[k] + fx[c] * (row[k1] - row[k])) * (1.0 + texture * g)


@njit(cache=True, nogil=True)
def _finish(
    h: NDArray[np.float64],
    a: NDArray[np.float64],
    out_h: NDArray[np.float32],
    out_a: NDArray[np.float32],
    row: int,
    col: int,
    a_lo: float,
    a_hi: float,
) -> None:
    """Copy south-up float64 grids into north-up float32 ones at (row, col), clipping albedo.

    The first (southernmost) input row lands on output row ``row``, the next one above it.
    """
    nj, ni = h.shape
    for r in range(nj):
        oh = out_h[row - r]
        oa = out_a[row - r]
        hr = h[r]
        ar = a[r]
        for c in range(ni):
            oh[col + c] = hr[c]
            oa[col + c] = min(max(ar[c], a_lo), a_hi)


@njit(cache=True, nogil=True)
def _block_mean_into(
    h: NDArray[np.float64],
    a: NDArray[np.float64],
    f: int,
    out_h: NDArray[np.float32],
    out_a: NDArray[np.float32],
    row: int,
    col: int,
    a_lo: float,
    a_hi: float,
) -> None:
    """Means of f x f blocks of south-up grids into north-up float32 ones (see _finish).

    Sums run in a fixed order, so the result is bit-identical for any chunking; albedo is
    clipped before averaging, like the truth cells it averages.
    """
    nj, ni = h.shape[0] // f, h.shape[1] // f
    inv = 1.0 / (f * f)
    sh = np.zeros(ni)
    sa = np.zeros(ni)
    for r in range(nj):
        sh[:] = 0.0
        sa[:] = 0.0
        for u in range(f):
            hr = h[r * f + u]
            ar = a[r * f + u]
            for c in range(ni):
                th = 0.0
                ta = 0.0
                for v in range(f):
                    th += hr[c * f + v]
                    ta += min(max(ar[c * f + v], a_lo), a_hi)
                sh[c] += th
                sa[c] += ta
        oh = out_h[row - r]
        oa = out_a[row - r]
        for c in range(ni):
            oh[col + c] = sh[c] * inv
            oa[col + c] = sa[c] * inv


@njit(cache=True, nogil=True)
def _cubic_weights(t: float) -> tuple[float, float, float, float]:
    """Catmull–Rom (Keys a = -1/2) weights of the four samples around fraction t."""
    t2 = t * t
    t3 = t2 * t
    return (
        0.5 * (-t3 + 2.0 * t2 - t),
        0.5 * (3.0 * t3 - 5.0 * t2 + 2.0),
        0.5 * (-3.0 * t3 + 4.0 * t2 + t),
        0.5 * (t3 - t2),
    )


@njit(cache=True, nogil=True)
def _cubic_sample(
    base: NDArray[np.float64],
    x_left: float,
    y_top: float,
    base_spacing: float,
    i0: int,
    j0: int,
    spacing: float,
    out: NDArray[np.float64],
) -> None:
    """Bicubic samples of a north-up ``base`` grid at the cell centres of a window, into out.

    ``base`` (rows, cols) has its outer top-left corner at (x_left, y_top) and square cells
    of ``base_spacing``; ``out`` (nj, ni) holds global cells i0.., j0.. (south row first) of
    ``spacing``. Edges are replicated. Separable: the base rows are interpolated across
    first, then combined per output row; positions come from global indices.
    """
    rows, cols = base.shape
    nj, ni = out.shape
    iu = np.empty(ni, np.int64)
    wu = np.empty((ni, 4))
    for c in range(ni):
        u = ((i0 + c + 0.5) * spacing - x_left) / base_spacing - 0.5
        f = math.floor(u)
        iu[c] = int(f)
        w = _cubic_weights(u - f)
        for k in range(4):
            wu[c, k] = w[k]
    v_south = (y_top - (j0 + 0.5) * spacing) / base_spacing - 0.5
    v_north = (y_top - (j0 + nj - 0.5) * spacing) / base_spacing - 0.5
    r_lo = math.floor(v_north) - 1
    r_hi = math.floor(v_south) + 3
    tmp = np.empty((r_hi - r_lo, ni))
    for rr in range(r_hi - r_lo):
        src = min(max(r_lo + rr, 0), rows - 1)
        for c in range(ni):
            s = 0.0
            for k in range(4):
                col = min(max(iu[c] + k - 1, 0), cols - 1)
                s += wu[c, k] * base[src, col]
            tmp[rr, c] = s
    for r in range(nj):
        v = (y_top - (j0 + r + 0.5) * spacing) / base_spacing - 0.5
        f = math.floor(v)
        w = _cubic_weights(v - f)
        b = int(f) - 1 - r_lo
        for c in range(ni):
            out[r, c] = (
                w[0] * tmp[b, c]
                + w[1] * tmp[b + 1, c]
                + w[2] * tmp[b + 2, c]
                + w[3] * tmp[b + 3, c]
            )


# --------------------------------------------------------------------------------------------
# Exact statistics of the pyramid (calibration)
# --------------------------------------------------------------------------------------------


def _level_terms(
    sigma: NDArray[np.float64], top: int, stop: int, lags: NDArray[np.float64]
) -> tuple[NDArray[np.float64], float]:
    """Increment variance along x at ``lags`` (level-``stop`` cells) and the value variance.

    For white noise of variance σ² at level k, the response φ at level ``stop`` and the
    nodes 2^(k-stop) cells apart, averaged over positions: Var(z) = σ² (R(0)/2^d)² and
    Var(z(x+n) - z(x)) = σ² 2 (R(0) - R(n)) R(0) / 4^d, with R the autocorrelation of φ
    (the x and y factors of the separable 2-D response).
    """
    var_inc = np.zeros(lags.size)
    var_val = 0.0
    phi = np.ones(1)
    kernel = np.array([0.25, 0.75, 0.75, 0.25])
    for k in range(stop, top + 1):
        d = k - stop
        if d > 0:
            # One more level of refinement of the response (Chaikin's mask).
            up = np.zeros(2 * phi.size - 1)
            up[::2] = phi
            phi = np.convolve(up, kernel)
        s = float(sigma[k])
        if s == 0.0:
            continue
        # Products summed without BLAS: its thread start-up dwarfs these short sums.
        r0 = float((phi * phi).sum())
        period = float(2**d)
        var_val += s * s * (r0 / period) ** 2
        for m, lag in enumerate(lags):
            n = int(lag)
            rn = float((phi[:-n] * phi[n:]).sum()) if 0 < n < phi.size else (r0 if n == 0 else 0.0)
            var_inc[m] += s * s * 2.0 * (r0 - rn) * r0 / period**2
    return var_inc, var_val


@functools.lru_cache(maxsize=64)
def fine_level_gains(hurst: float) -> tuple[float, ...]:
    """Variance gains of the finest pyramid levels that keep the spectrum a power law.

    Random additions put white noise at every level, smoothed only by the refinements below
    it: the finest levels are barely smoothed, and the profile spectrum flattens over the
    last 2-3 octaves before the cell size (f^-1.2 instead of f^-2.6 for H = 0.8), which the
    camera sees as grain. The generator is linear, so the (cyclostationary-averaged) profile
    spectrum is exactly Σ_k σ_k² |Φ_k(f)|² B_k / 2^k, Φ_k the spectrum of one level-k node
    refined to the truth and B_k its cross-track variance factor; the gains g_0..g_3 on the
    variances of levels 0-3 are fitted by least squares (relative error, log-spaced
    frequencies from 1/128 to 1/2 cycle per cell) to the f^-(2H+1) law set by the coarser
    levels. About (0.16, 0.94, 0.90, 1.02) for H = 0.8.

    Returns
    -------
    tuple of float
        Gains for levels 0, 1, 2, 3 (levels above keep 1).
    """
    n_levels, n_fft, n_fit = 11, 16384, 4
    f = np.fft.rfftfreq(n_fft)[1:]
    spectra = np.empty((n_levels + 1, f.size))
    phi = np.ones(1)
    kernel = np.array([0.25, 0.75, 0.75, 0.25])
    for k in range(n_levels + 1):
        if k > 0:
            up = np.zeros(2 * phi.size - 1)
            up[::2] = phi
            phi = np.convolve(up, kernel)
        period = 2.0**k
        b = float((phi * phi).sum()) / period
        spectra[k] = (period**hurst) ** 2 * np.abs(np.fft.rfft(phi, n_fft)[1:]) ** 2 / period * b
    total = spectra.sum(axis=0)
    # The law: its level fitted where the pyramid is already self-similar (64-512 cells).
    ref = (f > 1.0 / 512.0) & (f < 1.0 / 64.0)
    log_a = float(np.mean(np.log(total[ref]) + (2.0 * hurst + 1.0) * np.log(f[ref])))
    idx = np.searchsorted(f, np.geomspace(1.0 / 128.0, 0.5, 60))
    target = np.exp(log_a) * f[idx] ** -(2.0 * hurst + 1.0)
    rest = spectra[n_fit:, idx].sum(axis=0)
    design = (spectra[:n_fit, idx] / target).T
    gains, *_ = np.linalg.lstsq(design, 1.0 - rest / target, rcond=None)
    return tuple(float(g) for g in np.clip(gains, 0.02, 4.0))


def fractal_increment_variance(
    hurst: float,
    top: int,
    lag_cells: float,
    resolution_m: float = 1.0,
    bottom: int = 0,
    gains: tuple[float, ...] = (),
) -> float:
    """Variance of height differences at a lag for the pyramid with ``σ_k = (res 2^k)^H``.

    Parameters
    ----------
    hurst : float
        Hurst exponent H.
    top : int
        Coarsest level (white).
    lag_cells : float
        Lag in truth cells (interpolated linearly between whole cells).
    resolution_m : float
        Truth cell size, metres.
    bottom : int
        Finest level that receives noise (levels below only refine).
    gains : tuple of float
        Variance gains of levels 0, 1, ... (see :func:`fine_level_gains`).

    Returns
    -------
    float
        Var(z(x + lag) - z(x)) in m² for unit amplitude C = 1.
    """
    sigma = _level_sigma(hurst, top, resolution_m, bottom, gains)
    lo = max(math.floor(lag_cells), 0)
    var, _ = _level_terms(sigma, top, 0, np.array([lo, lo + 1], dtype=np.float64))
    frac = lag_cells - lo
    return float(var[0] + frac * (var[1] - var[0]))


def _level_sigma(
    hurst: float, top: int, resolution_m: float, bottom: int, gains: tuple[float, ...]
) -> NDArray[np.float64]:
    """σ_k / C per level: (res 2^k)^H, with the fine-level gains, zero below ``bottom``."""
    levels = np.arange(top + 1)
    sigma = (resolution_m * 2.0**levels) ** hurst
    for k, g in enumerate(gains[: max(top, 0)]):  # the top level stays white as it is
        sigma[k] *= math.sqrt(g)
    return np.where(levels >= bottom, sigma, 0.0)


# --------------------------------------------------------------------------------------------
# Public types
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TerrainWindow:
    """A window of the truth on the global lattice of one level.

    Attributes
    ----------
    heights : Dem
        Cell-centre heights, float32, shape (rows, cols), north-up (row 0 at the top), metres
        above the Mars sphere; transform in flight-plane metres, ``crs`` None.
    albedo : ndarray of shape (rows, cols), float32
        Normal albedo of the same cells.
    level : int
        Pyramid level: cell size ``resolution_m * 2**level``.
    """

    heights: Dem
    albedo: NDArray[np.float32]
    level: int

    @property
    def spacing_m(self) -> float:
        """Cell size, metres."""
        return float(self.heights.transform.a)


class Terrain(Protocol):
    """What the simulator needs from a terrain (synthetic or from a file)."""

    resolution_m: float

    def window(
        self, x_min: float, y_min: float, x_max: float, y_max: float, level: int = 0
    ) -> TerrainWindow: ...

    def height_at(self, x: npt.ArrayLike, y: npt.ArrayLike) -> NDArray[np.float64]: ...

    def mean_height(self, x: Any, y: Any, radius_m: float) -> Any: ...

    def crater_catalog(
        self, bounds: tuple[float, float, float, float], min_diameter_m: float | None = None
    ) -> Craters: ...

    def feature_catalog(self, bounds: tuple[float, float, float, float]) -> Features: ...


class _Workspace:
    """Reused flat float64 buffers: large grids are written into warm pages, not fresh ones.

    Fresh pages cost more than the synthesis in places (first-touch faults of ~100 MB for a
    2000 x 2000 window), so the buffers are kept per thread and shared by every terrain of
    that thread. Views handed out are valid until the next request of the same name; the
    terrain copies what it keeps.
    """

    def __init__(self) -> None:
        self._bufs: dict[str, NDArray[np.float64]] = {}

    def flat(self, name: str, n: int) -> NDArray[np.float64]:
        buf = self._bufs.get(name)
        if buf is None or buf.size < n:
            buf = np.empty(max(n, 1))
            self._bufs[name] = buf
        return buf[:n]

    def grid(self, name: str, rows: int, cols: int) -> NDArray[np.float64]:
        return self.flat(name, rows * cols).reshape(rows, cols)


_THREAD = threading.local()


def _workspace() -> _Workspace:
    ws = getattr(_THREAD, "workspace", None)
    if ws is None:
        ws = _THREAD.workspace = _Workspace()
    return ws


def _smoothstep(t: NDArray[np.float64]) -> NDArray[np.float64]:
    t = np.clip(t, 0.0, 1.0)
    return np.asarray(t * t * (3.0 - 2.0 * t))


class SyntheticTerrain:
    """Mars-like truth terrain, synthesised lazily in cached tiles.

    Parameters
    ----------
    spec : TerrainSpec
        What to synthesise.
    resolution_m : float
        Truth cell size, metres (world).
    seed : int
        The scenario seed (≥ 0); every random choice derives from it.

    Raises
    ------
    InputError
        If the resolution is not positive and finite or the seed is outside [0, 2**63).
    """

    def __init__(self, spec: TerrainSpec, resolution_m: float, seed: int) -> None:
        check.positive("terrain resolution_m", resolution_m)
        if not 0 <= int(seed) < 2**63:
            raise InputError(f"terrain seed must be in [0, 2**63), got {seed!r}")
        self.spec = spec
        self.resolution_m = float(resolution_m)
        self.seed = int(seed)
        self.tile_cells = int(spec.tile_cells)
        self.cache_budget_bytes = int(spec.cache_mib * 2**20)
        self._tiles: OrderedDict[tuple[int, int, int], tuple[NDArray[np.float32], ...]] = (
            OrderedDict()
        )
        self._cache_bytes = 0
        ls = spec.length_scale
        self.top_level = int(
            min(max(round(math.log2(max(spec.max_wavelength_m * ls / resolution_m, 1.0))), 0),
                _MAX_LEVELS)
        )  # fmt: skip
        self.sigma_m = self._calibrate(bottom=0)
        self.base_height_m = spec.mean_height_m - self._extent_relief_mean()
        self._setup_albedo()
        self._setup_craters(d_max_m=spec.craters.max_diameter_m * ls)
        self.features = FeatureField(
            spec.channels, spec.ridges, spec.dunes, self.seed, ls, self._dunes_only_below()
        )

    # Set-up -----------------------------------------------------------------------------------

    def _dunes_only_below(self) -> float | None:
        return None

    def _extent_relief_mean(self) -> float:
        """Mean of the fractal over a bounded terrain's extent (0 when unbounded).

        Wavelengths longer than a laboratory bed would otherwise lift or sink the whole bed
        at random; a built model has the mean height it was built to. Computed once, from
        the seed, on a coarse level with at least 64 cells across the smaller side.
        """
        ext = self.spec.half_extent_m
        if ext is None:
            return 0.0
        level = max(
            0, min(self.top_level, math.floor(math.log2(2 * min(ext) / 64 / self.resolution_m)))
        )
        s = self.resolution_m * 2**level
        i0, i1 = math.floor(-ext[0] / s), math.ceil(ext[0] / s)
        j0, j1 = math.floor(-ext[1] / s), math.ceil(ext[1] / s)
        z = np.empty((j1 - j0, i1 - i0))
        scratch = np.empty(_fractal_scratch_size(self.top_level, level, i0, j0, i1 - i0, j1 - j0))
        _fractal_window(
            self.seed, _STREAM_HEIGHT, self.sigma_m, self.top_level, level, i0, j0, 0.0, z, scratch
        )
        return float(z.mean())

    def _calibrate(self, bottom: int) -> NDArray[np.float64]:
        """Per-level noise σ_k (m) meeting the RMS slope at the baseline (exact, see module)."""
        spec = self.spec
        baseline = spec.slope_baseline_m * spec.length_scale
        lag = max(baseline / self.resolution_m, 1.0)
        gains = fine_level_gains(round(spec.hurst, 4))
        var1 = fractal_increment_variance(
            spec.hurst, self.top_level, lag, self.resolution_m, bottom, gains
        )
        target = (lag * self.resolution_m * math.tan(math.radians(spec.rms_slope_deg))) ** 2
        self.fractal_amplitude = math.sqrt(target / var1) if var1 > 0 else 0.0
        unit = _level_sigma(spec.hurst, self.top_level, self.resolution_m, bottom, gains)
        return np.asarray(self.fractal_amplitude * unit)

    def _setup_albedo(self) -> None:
        spec = self.spec
        levels = np.arange(self.top_level + 1)
        cut = _ALBEDO_MIN_WAVELENGTH_M * spec.length_scale / self.resolution_m
        self.albedo_level = int(min(max(round(math.log2(max(cut, 1.0))), 0), self.top_level))
        raw = np.asarray((2.0**levels) ** _ALBEDO_HURST, dtype=np.float64)
        _, var = _level_terms(raw, self.top_level, self.albedo_level, np.zeros(0))
        scale = spec.albedo_rms / math.sqrt(var) if var > 0 else 0.0
        self.albedo_sigma = np.where(levels >= self.albedo_level, raw * scale, 0.0)

    def _setup_craters(self, d_max_m: float) -> None:
        spec = self.spec.craters
        self.crater_d_ref_m = spec.min_diameter_cells * self.resolution_m
        self.crater_bins = _cr.crater_bins(
            spec.law,
            spec.age_gyr,
            self.crater_d_ref_m,
            d_max_m if spec.enabled else 0.0,
            spec.saturation_fraction,
            self.spec.length_scale,
        )

    # Synthesis ---------------------------------------------------------------------------------

    def _relief(self, level: int, i0: int, j0: int, ni: int, nj: int) -> NDArray[np.float64]:
        """Large-scale relief plus the fractal, (nj, ni), south row first (a workspace view)."""
        z = _workspace().grid("h", nj, ni)
        scratch = _workspace().flat(
            "fractal", _fractal_scratch_size(self.top_level, level, i0, j0, ni, nj)
        )
        _fractal_window(
            self.seed, _STREAM_HEIGHT, self.sigma_m, self.top_level, level, i0, j0,
            self.base_height_m, z, scratch,
        )  # fmt: skip
        return z

    def _albedo(self, level: int, i0: int, j0: int, ni: int, nj: int) -> NDArray[np.float64]:
        ka = max(self.albedo_level, level)
        f = 2 ** (ka - level)
        ci0 = math.floor((i0 + 0.5) / f - 0.5)
        cj0 = math.floor((j0 + 0.5) / f - 0.5)
        ci1 = math.floor((i0 + ni - 0.5) / f - 0.5) + 2
        cj1 = math.floor((j0 + nj - 0.5) / f - 0.5) + 2
        coarse = np.zeros((cj1 - cj0, ci1 - ci0))
        if self.spec.albedo_rms > 0:
            scratch = _workspace().flat(
                "fractal", _fractal_scratch_size(self.top_level, ka, ci0, cj0, ci1 - ci0, cj1 - cj0)
            )
            _fractal_window(
                self.seed, _STREAM_ALBEDO, self.albedo_sigma, self.top_level, ka, ci0, cj0, 0.0,
                coarse, scratch,
            )  # fmt: skip
        # White texture averages down as 1/2^level over coarser cells.
        texture = _TEXTURE_RMS / 2.0**level
        out = _workspace().grid("a", nj, ni)
        _albedo_compose(
            coarse, ci0, cj0, f, self.spec.albedo_mean, texture, self.seed, level, i0, j0, out
        )
        return out

    def _crater_table(
        self, level: int, bounds: tuple[float, float, float, float]
    ) -> NDArray[np.float64]:
        bins = self.crater_bins
        if bins.n_bins == 0:
            return np.zeros((0, 9))
        raw = _cr.enumerate_craters(
            bins, self.seed, _STREAM_CRATERS, bounds, min_bin=2 * level, reach=_cr.FRESH_REACH
        )
        sc = self.spec.craters
        return _cr.render_table(
            raw, sc.fresh_fraction, self.spec.length_scale, self.spec.albedo_mean
        )

    def _outside(self, level: int, i0: int, j0: int, ni: int, nj: int) -> bool:
        ext = self.spec.half_extent_m
        if ext is None:
            return False
        s = self.resolution_m * 2**level
        x0, x1 = i0 * s, (i0 + ni) * s
        y0, y1 = j0 * s, (j0 + nj) * s
        return x0 >= ext[0] or x1 <= -ext[0] or y0 >= ext[1] or y1 <= -ext[1]

    def _bounded(
        self, h: NDArray[np.float64], a: NDArray[np.float64], level: int, i0: int, j0: int
    ) -> None:
        ext = self.spec.half_extent_m
        if ext is None:
            return
        nj, ni = h.shape
        s = self.resolution_m * 2**level
        x = (i0 + np.arange(ni) + 0.5) * s
        y = (j0 + np.arange(nj) + 0.5) * s
        # A smooth step a few truth cells (or 1 % of the bed) wide down to the floor.
        band = max(4.0 * self.resolution_m, 0.01 * min(ext))
        w = (
            _smoothstep((ext[1] - np.abs(y)) / band)[:, None]
            * _smoothstep((ext[0] - np.abs(x)) / band)[None, :]
        )
        floor = self.spec.floor_height_m
        h *= w
        h += floor * (1.0 - w)
        a *= w
        a += self.spec.albedo_mean * (1.0 - w)

    def _generate_point(
        self, level: int, i0: int, j0: int, ni: int, nj: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Point samples of the level-``level`` surface at its cell centres (south row first).

        Albedo is not yet clipped to its range (see :meth:`_generate`).
        """
        if self._outside(level, i0, j0, ni, nj):
            return (
                np.full((nj, ni), self.spec.floor_height_m),
                np.full((nj, ni), self.spec.albedo_mean),
            )
        s = self.resolution_m * 2**level
        h = self._relief(level, i0, j0, ni, nj)
        a = self._albedo(level, i0, j0, ni, nj)
        bounds = (i0 * s, j0 * s, (i0 + ni) * s, (j0 + nj) * s)
        table = self._crater_table(level, bounds)
        if table.shape[0]:
            _cr.render_craters(h, a, i0, j0, s, table)
        if self.features.enabled:
            self.features.render(h, a, i0, j0, s, self.spec.albedo_mean)
        self._bounded(h, a, level, i0, j0)
        return h, a

    def _generate(
        self, level: int, i0: int, j0: int, ni: int, nj: int
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Cell area means at ``level`` (see the module notes): north-up float32 grids."""
        out_h = np.empty((nj, ni), np.float32)
        out_a = np.empty((nj, ni), np.float32)
        sub = min(level, SUPERSAMPLE_LEVELS)
        if sub == 0:
            h, a = self._generate_point(level, i0, j0, ni, nj)
            _finish(h, a, out_h, out_a, nj - 1, 0, _ALBEDO_MIN, _ALBEDO_MAX)
            return out_h, out_a
        f = 2**sub
        fine = level - sub
        step = max(_CHUNK_CELLS // f, 1)
        for r0 in range(0, nj, step):
            r1 = min(r0 + step, nj)
            for c0 in range(0, ni, step):
                c1 = min(c0 + step, ni)
                hf, af = self._generate_point(
                    fine, (i0 + c0) * f, (j0 + r0) * f, (c1 - c0) * f, (r1 - r0) * f
                )
                _block_mean_into(hf, af, f, out_h, out_a, nj - 1 - r0, c0, _ALBEDO_MIN, _ALBEDO_MAX)
        return out_h, out_a

    # Cache ---------------------------------------------------------------------------------------

    @property
    def cache_bytes(self) -> int:
        """Bytes of tile arrays held in the cache."""
        return self._cache_bytes

    def clear_cache(self) -> None:
        """Drop every cached tile."""
        self._tiles.clear()
        self._cache_bytes = 0

    def _tile(self, level: int, ti: int, tj: int) -> tuple[NDArray[np.float32], ...]:
        key = (level, ti, tj)
        hit = self._tiles.get(key)
        if hit is not None:
            self._tiles.move_to_end(key)
            return hit
        t = self.tile_cells
        tile = self._generate(level, ti * t, tj * t, t, t)
        size = tile[0].nbytes + tile[1].nbytes
        while self._tiles and self._cache_bytes + size > self.cache_budget_bytes:
            _, old = self._tiles.popitem(last=False)
            self._cache_bytes -= old[0].nbytes + old[1].nbytes
        if size <= self.cache_budget_bytes:
            self._tiles[key] = tile
            self._cache_bytes += size
        return tile

    # Public API ----------------------------------------------------------------------------------

    def _index_range(
        self, x_min: float, y_min: float, x_max: float, y_max: float, level: int
    ) -> tuple[int, int, int, int, float]:
        vals = (x_min, y_min, x_max, y_max)
        if not all(math.isfinite(float(v)) for v in vals):
            raise InputError(f"window bounds must be finite, got {vals}")
        if not (x_max > x_min and y_max > y_min):
            raise InputError(f"window needs x_min < x_max and y_min < y_max, got {vals}")
        if int(level) != level or level < 0 or level > 30:
            raise InputError(f"window level must be an integer in [0, 30], got {level!r}")
        s = self.resolution_m * 2 ** int(level)
        # A hair of tolerance: bounds on the lattice (2800 m at 1.4 m) must not grow a cell.
        eps = 1e-9
        i0, j0 = math.floor(x_min / s + eps), math.floor(y_min / s + eps)
        i1 = max(math.ceil(x_max / s - eps), i0 + 1)
        j1 = max(math.ceil(y_max / s - eps), j0 + 1)
        return i0, j0, i1, j1, s

    @staticmethod
    def _make_window(
        h: NDArray[np.float32], a: NDArray[np.float32], i0: int, j1: int, s: float, level: int
    ) -> TerrainWindow:
        """Wrap north-up float32 arrays of cells from column i0, top edge at row j1."""
        transform = Affine(s, 0.0, i0 * s, 0.0, -s, j1 * s)
        return TerrainWindow(Dem(h, transform, None, None), a, int(level))

    def window(
        self, x_min: float, y_min: float, x_max: float, y_max: float, level: int = 0
    ) -> TerrainWindow:
        """The truth over a rectangle of the flight plane, through the tile cache.

        Parameters
        ----------
        x_min, y_min, x_max, y_max : float
            The rectangle, metres; the window is the smallest block of level cells covering it.
        level : int
            Cell size ``resolution_m * 2**level``; level > 0 gives cell area means.

        Returns
        -------
        TerrainWindow
            Heights (float32 :class:`~ilp.dem.Dem`, north-up) and albedo of the cells.
        """
        i0, j0, i1, j1, s = self._index_range(x_min, y_min, x_max, y_max, level)
        t = self.tile_cells
        h = np.empty((j1 - j0, i1 - i0), np.float32)
        a = np.empty((j1 - j0, i1 - i0), np.float32)
        for tj in range(j0 // t, (j1 - 1) // t + 1):
            for ti in range(i0 // t, (i1 - 1) // t + 1):
                th, ta = self._tile(int(level), ti, tj)
                ja, jb = max(j0, tj * t), min(j1, (tj + 1) * t)
                ia, ib = max(i0, ti * t), min(i1, (ti + 1) * t)
                # Tiles and windows are north-up: global row j is tile row (tj+1) t - 1 - j.
                top = (tj + 1) * t
                src = (slice(top - jb, top - ja), slice(ia - ti * t, ib - ti * t))
                dst = (slice(j1 - jb, j1 - ja), slice(ia - i0, ib - i0))
                h[dst] = th[src]
                a[dst] = ta[src]
        return self._make_window(h, a, i0, j1, s, int(level))

    def synthesize(
        self, x_min: float, y_min: float, x_max: float, y_max: float, level: int = 0
    ) -> TerrainWindow:
        """The same as :meth:`window`, generated directly for exactly this block (no cache).

        For one-off large products (and for timing the synthesis itself).
        """
        i0, j0, i1, j1, s = self._index_range(x_min, y_min, x_max, y_max, level)
        h, a = self._generate(int(level), i0, j0, i1 - i0, j1 - j0)
        return self._make_window(h, a, i0, j1, s, int(level))

    def height_at(self, x: npt.ArrayLike, y: npt.ArrayLike) -> NDArray[np.float64]:
        """Height of the true surface (bilinear in the truth cells) at points, metres.

        Parameters
        ----------
        x, y : array_like
            Flight-plane coordinates, metres (broadcast together).

        Returns
        -------
        ndarray
            Heights, the broadcast shape of ``x`` and ``y``.
        """
        xa, ya = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        if not (np.all(np.isfinite(xa)) and np.all(np.isfinite(ya))):
            raise InputError("height_at needs finite coordinates")
        fx = xa.ravel() / self.resolution_m - 0.5
        fy = ya.ravel() / self.resolution_m - 0.5
        i = np.floor(fx).astype(np.int64)
        j = np.floor(fy).astype(np.int64)
        tx, ty = fx - i, fy - j
        n = i.size
        ii = np.concatenate([i, i + 1, i, i + 1])
        jj = np.concatenate([j, j, j + 1, j + 1])
        z = self._gather(ii, jj)
        z00, z10, z01, z11 = z[:n], z[n : 2 * n], z[2 * n : 3 * n], z[3 * n :]
        lo = z00 + tx * (z10 - z00)
        hi = z01 + tx * (z11 - z01)
        return np.asarray((lo + ty * (hi - lo)).reshape(xa.shape))

    def _gather(self, i: NDArray[np.int64], j: NDArray[np.int64]) -> NDArray[np.float64]:
        t = self.tile_cells
        ti, tj = i // t, j // t
        out = np.empty(i.size)
        keys, inverse = np.unique(np.stack([ti, tj]), axis=1, return_inverse=True)
        inverse = inverse.ravel()
        for k in range(keys.shape[1]):
            sel = np.nonzero(inverse == k)[0]
            kti, ktj = int(keys[0, k]), int(keys[1, k])
            th, _ = self._tile(0, kti, ktj)
            out[sel] = th[(ktj + 1) * t - 1 - j[sel], i[sel] - kti * t]
        return out

    def mean_height(self, x: Any, y: Any, radius_m: float) -> Any:
        """Mean height of the truth over discs (used for the balloon's float level).

        Parameters
        ----------
        x, y : float or array_like
            Disc centres, flight-plane metres.
        radius_m : float
            Disc radius, metres (≥ 0).

        Returns
        -------
        float or ndarray
            Mean heights, metres: a float for scalar input, else an array of the input shape.
        """
        check.non_negative("mean_height radius_m", radius_m)
        xa, ya = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        if radius_m <= self.resolution_m:
            out = self.height_at(xa, ya)
            return float(out) if out.ndim == 0 else out
        level = max(0, math.floor(math.log2(radius_m / (8.0 * self.resolution_m))))
        res = np.empty(xa.size)
        for k, (cx, cy) in enumerate(zip(xa.ravel(), ya.ravel(), strict=True)):
            w = self.window(cx - radius_m, cy - radius_m, cx + radius_m, cy + radius_m, level)
            xs, ys = w.heights.cell_centers()
            inside = (xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2 <= radius_m**2
            z = np.asarray(w.heights.array, dtype=np.float64)
            res[k] = float(np.mean(z[inside] if inside.any() else z))
        return float(res[0]) if xa.ndim == 0 else res.reshape(xa.shape)

    def crater_catalog(
        self, bounds: tuple[float, float, float, float], min_diameter_m: float | None = None
    ) -> Craters:
        """The craters whose centres lie in a rectangle: the truth for science scoring.

        Parameters
        ----------
        bounds : (x_min, y_min, x_max, y_max)
            Flight-plane rectangle, metres.
        min_diameter_m : float, optional
            Smallest diameter to list (default: every crater of the truth grid; over large
            areas the smallest bins hold millions).

        Returns
        -------
        Craters
            In the global order (by size bin, then placement cell).
        """
        bins = self.crater_bins
        if bins.n_bins == 0:
            raw = np.zeros((0, 7))
        else:
            b0 = 0
            if min_diameter_m is not None and min_diameter_m > bins.d_lo_m[0]:
                b0 = math.floor(2.0 * math.log2(min_diameter_m / bins.d_lo_m[0]) + 1e-9)
            raw = _cr.enumerate_craters(bins, self.seed, _STREAM_CRATERS, bounds, min_bin=b0)
            if min_diameter_m is not None:
                raw = raw[raw[:, 2] >= min_diameter_m]
        ext = self.spec.half_extent_m
        if ext is not None:
            raw = raw[(np.abs(raw[:, 0]) < ext[0]) & (np.abs(raw[:, 1]) < ext[1])]
        return _cr.catalog(raw, self.spec.craters.fresh_fraction, self.spec.length_scale)

    def feature_catalog(self, bounds: tuple[float, float, float, float]) -> Features:
        """Channels (centrelines), ridges (crest lines) and dune fields (outlines) in bounds."""
        return self.features.catalog(bounds)


class FileTerrain(SyntheticTerrain):
    """Truth terrain from a real DEM, with synthetic detail below the DEM's resolution.

    The DEM (any raster :func:`ilp.dem.read_dem` opens, in any CRS) is reprojected into the
    flight plane at about its own resolution and interpolated bicubically; added to it are the
    pyramid levels finer than the DEM cells (with the same amplitude law as the synthetic
    terrain), craters smaller than three DEM cells, dune fields below two DEM cells and the
    synthetic albedo. Outside the DEM's coverage the nearest DEM height is continued.
    Heights are taken as the file gives them: for MOLA/HRSC products that is above the
    areoid, not the sphere (the difference is up to a few km over Mars, smooth at the
    flight's scale). Channels and ridges are not added: the DEM holds the real ones.

    Parameters
    ----------
    spec : TerrainSpec
        ``source`` "file" and ``path``.
    resolution_m : float
        Truth cell size, metres.
    seed : int
        The scenario seed.
    frame : ilp.mars.FlightFrame
        The flight plane the DEM is reprojected into (its ``crs``).
    max_cells : int
        Cap on the reprojected grid's side; the grid is cropped around the flight origin.
    """

    def __init__(
        self, spec: TerrainSpec, resolution_m: float, seed: int, frame: Any, max_cells: int = 4096
    ) -> None:
        if spec.path is None:
            raise InputError("a file terrain needs terrain.path")
        self.path = spec.path
        self._base, self._base_transform = _reproject_to_plane(
            read_dem(spec.path), frame, max_cells, str(spec.path)
        )
        self.base_resolution_m = float(self._base_transform.a)
        self._file_level = max(0, math.floor(math.log2(self.base_resolution_m / resolution_m)))
        super().__init__(spec, resolution_m, seed)

    def _dunes_only_below(self) -> float | None:
        return 2.0 * self.base_resolution_m

    def _calibrate(self, bottom: int) -> NDArray[np.float64]:
        sigma = super()._calibrate(bottom)
        # Only the levels finer than the DEM's cells are synthetic.
        levels = np.arange(sigma.size)
        return np.where(levels < self._file_level, sigma, 0.0)

    def _setup_craters(self, d_max_m: float) -> None:
        super()._setup_craters(min(d_max_m, 3.0 * self.base_resolution_m))

    def _relief(self, level: int, i0: int, j0: int, ni: int, nj: int) -> NDArray[np.float64]:
        s = self.resolution_m * 2**level
        tr = self._base_transform
        z = _workspace().grid("h", nj, ni)
        _cubic_sample(self._base, tr.c, tr.f, tr.a, i0, j0, s, z)
        top = min(self._file_level - 1, self.top_level)
        if top >= level:
            detail = _workspace().grid("detail", nj, ni)
            scratch = _workspace().flat(
                "fractal", _fractal_scratch_size(top, level, i0, j0, ni, nj)
            )
            _fractal_window(
                self.seed, _STREAM_HEIGHT, self.sigma_m, top, level, i0, j0, 0.0, detail, scratch
            )
            z += detail
        return z


def _reproject_to_plane(
    dem: Dem, frame: Any, max_cells: int, name: str
) -> tuple[NDArray[np.float64], Affine]:
    """A DEM resampled into the flight plane (north-up, metres) with holes filled."""
    from rasterio.crs import CRS
    from rasterio.warp import Resampling, reproject, transform_bounds
    from scipy import ndimage

    from ilp.mars import MARS_RADIUS_M

    src = dem.as_float()
    if dem.crs is None:
        base, transform = src, dem.transform
    else:
        dst_crs = CRS.from_wkt(frame.crs.to_wkt())
        rx, ry = dem.resolution
        if dem.crs.is_geographic:
            res = math.radians(min(rx, ry)) * MARS_RADIUS_M
        else:
            res = min(rx, ry) * float(dem.crs.linear_units_factor[1])
        try:
            bx0, by0, bx1, by1 = transform_bounds(dem.crs, dst_crs, *dem.bounds, densify_pts=51)
        except Exception as exc:  # pyproj/GDAL errors for an unrelated CRS
            raise InputError(
                f"{name}: cannot project the DEM into the flight plane ({exc})"
            ) from exc
        half = 0.5 * max_cells * res
        bx0, bx1 = max(bx0, -half), min(bx1, half)
        by0, by1 = max(by0, -half), min(by1, half)
        if not (bx1 > bx0 and by1 > by0):
            raise InputError(f"{name}: the DEM does not cover the flight area")
        c0, c1 = math.floor(bx0 / res), math.ceil(bx1 / res)
        r0, r1 = math.floor(by0 / res), math.ceil(by1 / res)
        transform = Affine(res, 0.0, c0 * res, 0.0, -res, r1 * res)
        base = np.full((r1 - r0, c1 - c0), np.nan)
        reproject(
            source=src,
            destination=base,
            src_transform=dem.transform,
            src_crs=dem.crs,
            dst_transform=transform,
            dst_crs=dst_crs,
            resampling=Resampling.bilinear,
            src_nodata=np.nan,
            dst_nodata=np.nan,
        )
    valid = np.isfinite(base)
    if not valid.any():
        raise InputError(f"{name}: the DEM has no valid heights over the flight area")
    if not valid.all():
        idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
        base = base[tuple(idx)]
    return np.ascontiguousarray(base, dtype=np.float64), transform


def make_terrain(
    spec: TerrainSpec, resolution_m: float, seed: int, frame: Any = None
) -> SyntheticTerrain:
    """The truth terrain of a scenario.

    Parameters
    ----------
    spec : TerrainSpec
        The scenario's terrain section.
    resolution_m : float
        Truth cell size, metres.
    seed : int
        The scenario seed.
    frame : ilp.mars.FlightFrame, optional
        The flight frame; needed when ``spec.source`` is "file".

    Returns
    -------
    SyntheticTerrain or FileTerrain
    """
    if spec.source == "file":
        if frame is None:
            raise InputError("a file terrain needs the flight frame to reproject the DEM")
        return FileTerrain(spec, resolution_m, seed, frame)
    return SyntheticTerrain(spec, resolution_m, seed)
