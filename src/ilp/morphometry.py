"""Morphometry of a DEM: local quadratic fits, slope, aspect, curvatures and terrain features.

A drop-in for GRASS GIS ``r.param.scale`` (Wood 1996): over an N×N window (N odd, ≥ 3) about
each cell, the quadratic

    z = a x² + b y² + c xy + d x + e y + f

is fitted by weighted least squares, x growing east and y growing *south* (down the rows, as in
``r.param.scale``), both in CRS units from the cell centre. The weight of a cell i columns and
j rows away is ``1 / (sqrt(i² + j²) + 1) ** exponent`` (distances in cells). The fit is linear
in the heights, so each coefficient is one fixed correlation kernel (:func:`fit_kernels`), not
a per-cell solve. Unweighted (exponent 0, the default) the kernels are combinations of six
separable box moments and the map is one row-by-row scan of 1-D sums; weighted, the kernels
are applied as 2-D correlations (OpenCV, float64). ``zscale`` multiplies a…e (not f) before
any variable is formed.

The scan and the classification of coefficient maps are numba kernels
(:mod:`ilp._morphometry_numba`), run jitted when the process has loaded numba already (a
flight, the science levels: many small grids). A process without numba (``ilp terrain
features``: numba's import and cache load alone take about 0.5 s, more than the scan of a
2048² DEM) runs the same kernels compiled ahead of time at set-up into an extension module
that needs no numba, or, if that module is missing, NumPy twins here, vectorised over strips
of rows with each cell's operations in numba's order (about 1.4 times slower on one core). All
give the same bits. This module imports neither numba nor SciPy (:func:`noise_thresholds`
imports SciPy when called) nor OpenCV (the weighted fit does).

Variables (names as ``r.param.scale``'s ``method``): ``elev`` (f, the fitted height),
``slope`` (degrees), ``aspect`` (degrees, the downslope direction counted from west: 0 west,
+90 north, ±180 east, −90 south), ``profc``, ``planc``, ``longc``, ``crosc``, ``maxic`` and
``minic`` (curvatures in 1/CRS unit, convex positive; see docs/morphometry.md for the
formulas). Feature classes use ``r.param.scale``'s codes: 1 planar, 2 pit, 3 channel, 4 pass,
5 ridge, 6 peak; 0 marks no data.

Edges and no data as ``r.param.scale`` (GRASS 8.2): the outer ``(N - 1) / 2`` rows and columns
and every cell whose window holds an invalid height are no data (NaN, class 0).

Beyond GRASS: :func:`noise_thresholds` gives the slope and curvature tolerances that height
noise of a given σ alone exceeds with a given probability (the coefficients' covariance is
exactly ``σ² K Kᵀ`` for the kernel matrix K), and ``auto_fraction`` in :func:`features` picks
the curvature tolerance that leaves a wanted share of non-planar cells.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
from numpy.typing import NDArray

from ilp import _validate as check
from ilp.dem import Dem
from ilp.errors import InputError

__all__ = [
    "CHANNEL",
    "FEATURE_COLOURS",
    "FEATURE_NAMES",
    "FEATURE_NODATA",
    "PASS",
    "PEAK",
    "PIT",
    "PLANAR",
    "RIDGE",
    "VARIABLES",
    "FeatureMap",
    "NoiseThresholds",
    "Quadratic",
    "Variable",
    "cell_size",
    "feature_rgb",
    "features",
    "fit_kernels",
    "fit_quadratic",
    "morphometry",
    "noise_thresholds",
    "variable",
]

FEATURE_NODATA = 0
PLANAR = 1
PIT = 2
CHANNEL = 3
PASS = 4
RIDGE = 5
PEAK = 6
FEATURE_NAMES = {
    PLANAR: "planar",
    PIT: "pit",
    CHANNEL: "channel",
    PASS: "pass",
    RIDGE: "ridge",
    PEAK: "peak",
}
# The paper's colours: peak red, ridge magenta, pass green, plane yellow, channel blue, pit
# black; no data white.
FEATURE_COLOURS = {
    FEATURE_NODATA: (255, 255, 255),
    PLANAR: (255, 255, 0),
    PIT: (0, 0, 0),
    CHANNEL: (0, 0, 255),
    PASS: (0, 255, 0),
    RIDGE: (255, 0, 255),
    PEAK: (255, 0, 0),
}

Variable = Literal["elev", "slope", "aspect", "profc", "planc", "longc", "crosc", "maxic", "minic"]
VARIABLES: tuple[str, ...] = get_args(Variable)

_MAX_SIZE = 499  # r.param.scale's limit


@dataclass(frozen=True)
class Quadratic:
    """The six coefficient maps of the local quadratic fit.

    Parameters
    ----------
    coeffs : ndarray of shape (6, rows, cols)
        a, b, c (height unit per CRS unit²), d, e (height per CRS unit, e along +rows, i.e.
        south) and f (height unit), zscale applied to a…e. NaN where the window is not whole.
    zscale : float
        The vertical factor a…e were multiplied by.
    """

    coeffs: NDArray[np.float64]
    zscale: float

    @property
    def valid(self) -> NDArray[np.bool_]:
        """(rows, cols) True where the fit exists."""
        return np.isfinite(self.coeffs[0])


@dataclass(frozen=True)
class FeatureMap:
    """Terrain feature classes and the tolerances that made them.

    Parameters
    ----------
    classes : ndarray of shape (rows, cols), uint8
        1 planar, 2 pit, 3 channel, 4 pass, 5 ridge, 6 peak; 0 no data.
    slope_tolerance : float
        Slope (degrees) at or below which a cell counts as level.
    curvature_tolerance : float
        Curvature (1/CRS unit) within ± of which a cell counts as planar.
    feature_fraction : float
        Share of the valid cells that are not planar (NaN when no cell is valid).
    """

    classes: NDArray[np.uint8]
    slope_tolerance: float
    curvature_tolerance: float
    feature_fraction: float


@dataclass(frozen=True)
class NoiseThresholds:
    """Tolerances that white height noise alone exceeds with a given probability.

    Parameters
    ----------
    slope_tolerance : float
        Degrees; a level noisy surface has a larger fitted slope with probability
        ``false_alarm``.
    curvature_tolerance : float
        1/CRS unit; the larger of the level and the sloping cases below.
    curvature_level : float
        Tolerance that a level planar cell exceeds (max |maxic|, |minic|) with probability
        ``false_alarm``.
    curvature_sloping : float
        Tolerance that |crosc| of a sloping planar cell exceeds with probability
        ``false_alarm``, for the worst gradient direction.
    sigma_gradient : float
        Standard deviation of d (and of e), height unit per CRS unit.
    false_alarm : float
        The probability the tolerances are set for.
    """

    slope_tolerance: float
    curvature_tolerance: float
    curvature_level: float
    curvature_sloping: float
    sigma_gradient: float
    false_alarm: float


# ------------------------------------------------------------------------------------------
# Checks
# ------------------------------------------------------------------------------------------


# r.param.scale silently takes 0 for an exponent outside [0, 4] and 1 for a zscale of 0; a wrong
# value is an error here.


def _check_size(size: int) -> int:
    """A window size: an odd integer in [3, _MAX_SIZE]."""
    n = check.integer("size", size)
    if n < 3 or n % 2 == 0 or n > _MAX_SIZE:
        raise InputError(f"size must be an odd integer in [3, {_MAX_SIZE}], got {n}")
    return n


def _check_zscale(zscale: float) -> float:
    """A height scale: finite and not zero."""
    z = check.finite("zscale", zscale)
    if z == 0.0:
        raise InputError(f"zscale must be finite and non-zero, got {zscale}")
    return z


# ------------------------------------------------------------------------------------------
# The fit
# ------------------------------------------------------------------------------------------


def cell_size(dem: Dem) -> float:
    """The cell size the fit uses, as ``r.param.scale``: the N–S size, or the mean of both.

    When the E–W and N–S sizes differ by 1 % or more, GRASS takes their mean (and warns);
    otherwise the N–S size.
    """
    ew, ns = dem.resolution
    if ew / ns >= 1.01 or ns / ew >= 1.01:
        return (ew + ns) / 2.0
    return ns


def fit_kernels(
    size: int, cell: float, exponent: float = 0.0, constrained: bool = False
) -> NDArray[np.float64]:
    """The least-squares correlation kernels of the six quadratic coefficients.

    Parameters
    ----------
    size : int
        Window side N (odd, ≥ 3).
    cell : float
        Cell size in CRS units.
    exponent : float
        Distance-weighting exponent in [0, 4].
    constrained : bool
        Fit through the centre cell's height (``r.param.scale -c``): f is that height and
        a…e fit the heights relative to it.

    Returns
    -------
    ndarray of shape (6, size, size)
        ``coeff_k = Σ kernel[k] * window`` for a, b, c, d, e, f; window rows run south.
    """
    size = _check_size(size)
    exponent = check.in_range("exponent", exponent, 0, 4)
    check.positive("cell size", cell)
    h = (size - 1) // 2
    rows, cols = np.mgrid[-h : h + 1, -h : h + 1].astype(np.float64)
    weight = 1.0 / (np.hypot(rows, cols) + 1.0) ** exponent
    x = (cols * cell).ravel()
    y = (rows * cell).ravel()
    design = np.stack([x * x, y * y, x * y, x, y, np.ones_like(x)], axis=1)
    w = weight.ravel()
    m = 5 if constrained else 6
    xd = design[:, :m]
    normal = xd.T @ (w[:, None] * xd)
    k = np.linalg.solve(normal, xd.T * w[None, :])  # (m, N²)
    out = np.zeros((6, size * size))
    out[:m] = k
    centre = (size * size) // 2
    if constrained:
        # The fit was to z - z_centre: fold the centre's subtraction into each kernel.
        out[:5, centre] -= k.sum(axis=1)
        out[5, centre] = 1.0
    return out.reshape(6, size, size)


def fit_quadratic(
    dem: Dem,
    size: int = 3,
    exponent: float = 0.0,
    zscale: float = 1.0,
    constrained: bool = False,
    coefficients: str = "abcdef",
) -> Quadratic:
    """Fit the local quadratic about every cell of a DEM.

    Parameters
    ----------
    dem : Dem
        Heights; cells that are nodata or NaN are invalid.
    size, exponent, constrained
        As :func:`fit_kernels`; the cell size comes from :func:`cell_size`.
    zscale : float
        Multiplies a…e (``r.param.scale``'s zscale); f stays in the DEM's height units.
    coefficients : str
        Which of ``"abcdef"`` are needed; the others may be left NaN (f serves only ``elev``).

    Returns
    -------
    Quadratic
        Coefficient maps of shape (6, rows, cols); NaN in the outer ``(size - 1) / 2`` cells
        and wherever the window holds an invalid height.
    """
    size = _check_size(size)
    zscale = _check_zscale(zscale)
    exponent = check.in_range("exponent", exponent, 0, 4)
    kernels = fit_kernels(size, cell_size(dem), exponent, constrained)
    rows, cols = dem.shape
    h = (size - 1) // 2
    out = np.full((6, rows, cols), np.nan)
    if rows < size or cols < size:
        return Quadratic(out, zscale)
    z, bad, ref = _prepare(dem, size)
    if exponent == 0.0:
        # Unweighted: every kernel is a combination of the six separable box moments
        # Σ jᵖ iᵠ z (and, constrained, the centre height), so one fused pass of 1-D sums
        # replaces six 2-D correlations.
        op, bias = _box_operator(kernels)
        box_scan, _ = _kernels()
        box_scan(z, bad, h, op, bias, zscale, ref, _COEFFS, 0.0, 0.0, out, _NO_U8, _NO_F8)
        return Quadratic(out, zscale)
    import cv2

    mask = bad.astype(bool)
    for k, name in enumerate("abcdef"):
        if name not in coefficients:
            continue
        m = np.asarray(
            cv2.filter2D(z, cv2.CV_64F, kernels[k], borderType=cv2.BORDER_CONSTANT),
            dtype=np.float64,
        )
        if k < 5:
            m *= zscale
        else:
            m += ref
        m[mask] = np.nan
        out[k] = m
    return Quadratic(out, zscale)


def _prepare(dem: Dem, size: int) -> tuple[NDArray[np.float64], NDArray[np.uint8], float]:
    """Heights for the fit: (z - ref, zero where invalid), the no-fit mask and ref.

    Heights relative to a reference keep the zero-sum kernels of a…e free of cancellation;
    invalid cells are zero-filled (a NaN would spread over the whole window, and over the
    whole map through cv2's DFT path for large kernels) and the cells whose window touches
    one, like the edge band, are marked in the mask.
    """
    h = (size - 1) // 2
    valid = dem.valid_mask()
    z = dem.array.astype(np.float64)
    ref = float(np.mean(z, where=valid)) if valid.any() else 0.0
    z -= ref
    if valid.all():
        bad = np.zeros(z.shape, np.uint8)
    else:
        z[~valid] = 0.0
        bad = _grown(~valid, size).view(np.uint8)
    bad[:h, :] = 1
    bad[-h:, :] = 1
    bad[:, :h] = 1
    bad[:, -h:] = 1
    return z, bad, ref


def _widen(a: NDArray[np.bool_], k: int, axis: int) -> None:
    """``a[i] |= a[i + k]`` along ``axis``: each window [i, i + w) becomes [i, i + w + k)."""
    n = a.shape[axis]
    dst = [slice(None), slice(None)]
    src = [slice(None), slice(None)]
    dst[axis], src[axis] = slice(0, n - k), slice(k, n)
    a[tuple(dst)] |= a[tuple(src)]


def _grown(mask: NDArray[np.bool_], size: int) -> NDArray[np.bool_]:
    """True wherever the size × size window about the cell holds a True (cells outside: False).

    A box dilation (as OpenCV's ``dilate`` with a constant border) in O(log size) shifted ORs
    per axis (a window of w cells ORed with itself w further on covers 2w), on a copy padded
    by the half-window so that the edges need no case.
    """
    h = size // 2
    grown = np.pad(mask, h)
    for axis in (0, 1):
        width = 1
        while 2 * width <= size:
            _widen(grown, width, axis)
            width *= 2
        if width < size:
            _widen(grown, size - width, axis)
    # The window [i, i + size) of the padded grid is [i - h, i + h] of the mask.
    return np.ascontiguousarray(grown[: mask.shape[0], : mask.shape[1]])


def _box_operator(kernels: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unweighted kernels as ``op @ moments + bias * z_centre``.

    The moments are Σ j² z, Σ i² z, Σ ij z, Σ j z, Σ i z, Σ z over the window (j columns east,
    i rows south, in cells). Solved by least squares on the kernels themselves, so the two
    paths share one definition of the fit; the residual is checked to be rounding only.
    """
    size = kernels.shape[1]
    h = (size - 1) // 2
    i, j = np.mgrid[-h : h + 1, -h : h + 1].astype(np.float64)
    centre = np.zeros((size, size))
    centre[h, h] = 1.0
    basis = np.stack([j * j, i * i, i * j, j, i, np.ones_like(i), centre]).reshape(7, -1)
    sol, *_ = np.linalg.lstsq(basis.T, kernels.reshape(6, -1).T, rcond=None)
    resid = basis.T @ sol - kernels.reshape(6, -1).T
    scale = np.abs(kernels).max()
    if np.abs(resid).max() > 1e-9 * scale:  # pragma: no cover - a broken derivation
        raise AssertionError("unweighted kernels are not box-moment combinations")
    return np.ascontiguousarray(sol[:6].T), np.ascontiguousarray(sol[6])


_COEFFS, _CLASSES, _CRITICAL = 0, 1, 2  # what a box scan writes


#: Cells in a row strip of the NumPy kernels: each working array stays near 256 kB, in cache.
_STRIP_CELLS = 32768


def _use_numba() -> bool:
    """Whether the jitted numba kernels run: only in a process that has loaded numba already.

    A process that imported numba for other work (a flight, the science levels: many small
    grids) runs them; one that did not (``ilp terrain features``) runs the same kernels
    compiled ahead of time, or their NumPy twins (see :func:`_kernels`), and pays no numba
    start-up (its import and the cache load take about 0.5 s, longer than the scan of a 2048²
    DEM).
    """
    return "numba" in sys.modules


#: The argument types of the kernels compiled ahead of time (numba.pycc's notation): the
#: arrays are C-contiguous, the integers int64, the scalars float64, as this module passes them.
_AOT_SIGNATURES = {
    "box_scan": "void(f8[:,::1], u1[:,::1], i8, f8[:,::1], f8[::1], f8, f8, i8, f8, f8, "
    "f8[:,:,::1], u1[:,::1], f8[:,::1])",
    "map_cells": "void(f8[:,:,::1], i8, f8, f8, u1[:,::1], f8[:,::1])",
}


def _aot_module() -> str:
    """The name of the ahead-of-time module of the numba kernels as their source is now.

    A hash of ``_morphometry_numba.py`` (read, not imported: that would import numba), so a
    module built from an earlier version of the kernels is never loaded.
    """
    source = Path(__file__).with_name("_morphometry_numba.py").read_bytes()
    return "_morphometry_aot_" + hashlib.sha256(source).hexdigest()[:16]


@functools.cache
def _aot_kernels() -> tuple[Callable[..., None], Callable[..., None]] | None:
    """The (box scan, cell map) compiled ahead of time, or None if not built for this source."""
    try:
        module = importlib.import_module(f"ilp.{_aot_module()}")
    except (ImportError, OSError):
        return None
    return module.box_scan, module.map_cells


def _kernels() -> tuple[Callable[..., None], Callable[..., None]]:
    """The (box scan, cell map) kernels to run.

    numba's jitted ones when numba is loaded (:func:`_use_numba`); otherwise the same kernels
    compiled ahead of time at set-up (``python -m ilp.warmup``: no numba to import, 0.4 ms to
    load); without that module, the NumPy twins (about 1.4 times slower on one core). All give
    the same bits.
    """
    if _use_numba():
        from ilp import _morphometry_numba as jit

        return jit.box_scan, jit.map_cells
    aot = _aot_kernels()
    if aot is not None:
        return aot
    return _box_scan, _map_cells


def _add_scaled(
    acc: NDArray[np.float64],
    x: NDArray[np.float64],
    f: float,
    tmp: NDArray[np.float64],
    first: bool,
    exact_zeros: bool,
) -> None:
    """``acc += f * x`` with ``f * x`` rounded first, as the numba kernels do.

    ``first``: ``acc`` is not set yet and the kernels' ``0.0 + f * x`` is meant. Exact for
    f = ±1 without the product. A term ±0 (and 0.0 + y for y = -0) changes a sum only
    where it is a zero, and then only the zero's sign: such terms are skipped unless
    ``exact_zeros`` (coefficient maps, where a zero's sign reaches the aspect's atan2).
    """
    if first:
        if f == 1.0:
            np.copyto(acc, x)
        elif f == -1.0:
            np.negative(x, out=acc)
        else:
            np.multiply(x, f, out=acc)
        if exact_zeros:
            acc += 0.0
    elif f == 1.0:
        acc += x
    elif f == -1.0:
        acc -= x  # a - x is a + (-x) in IEEE arithmetic
    elif f != 0.0 or exact_zeros:
        np.multiply(x, f, out=tmp)
        acc += tmp


def _box_scan(
    z: NDArray[np.float64],
    bad: NDArray[np.uint8],
    h: int,
    op: NDArray[np.float64],
    bias: NDArray[np.float64],
    zscale: float,
    ref: float,
    mode: int,
    slope_tol: float,
    curv_tol: float,
    coeffs: NDArray[np.float64],
    classes: NDArray[np.uint8],
    critical: NDArray[np.float64],
) -> None:
    """One pass of the unweighted fit over the grid where ``bad`` is 0 (NumPy).

    The twin of ``ilp._morphometry_numba.box_scan`` (same arguments and outputs: the
    coefficients into ``coeffs`` (6, rows, cols), the classes into ``classes`` or the
    critical curvatures into ``critical``, per ``mode``), with each cell's operations in the
    same order, so the same bits. Vectorised over strips of whole rows taken as one run of
    cells (contiguous, so every operation streams): a cell's neighbour j columns away is j
    cells along the run, and the cells of the edge band, which wrap into the next row, are
    computed but never written. The row sums of each input row are formed once (a strip's
    first 2h rows are the previous strip's last); memory is O(strip × cols).
    """
    rows, cols = z.shape
    if rows <= 2 * h or cols <= 2 * h:
        return
    exact = mode == _COEFFS
    zf = np.ascontiguousarray(z).reshape(-1)
    strip = max(1, min(rows - 2 * h, _STRIP_CELLS // cols))
    run = strip * cols
    halo = 2 * h * cols
    tan2 = _tan2(slope_tol)
    # Row sums Σ z, Σ j z, Σ j² z of the strip's input rows; zeros where never written (the
    # first and last h cells: edge cells), so every value stays finite.
    sums = np.zeros((3, run + halo))
    tmp = np.empty(run + halo)
    moments = np.empty((6, run))
    q = np.empty((6, run))
    for r0 in range(h, rows - h, strip):
        n = min(strip, rows - h - r0)
        first = 0
        if r0 > h:  # the previous (whole) strip's last 2h rows of sums are this one's first
            sums[:, :halo] = sums[:, run:]
            first = halo
        # The new input rows' sums, for the cells whose window row lies inside z.
        lo, hi = first + h, n * cols + halo - h
        base = (r0 - h) * cols
        s0, s1, s2 = sums[:, lo:hi]
        t = tmp[lo:hi]
        for j in range(-h, h + 1):
            v = zf[base + lo + j : base + hi + j]
            fj = float(j)
            _add_scaled(s0, v, 1.0, t, j == -h, exact)
            _add_scaled(s1, v, fj, t, j == -h, exact)
            _add_scaled(s2, v, fj * fj, t, j == -h, exact)
        # The six moments of each output cell from the row sums of its window's rows.
        cells = n * cols
        m = moments[:, :cells]
        t = tmp[:cells]
        for i in range(-h, h + 1):
            s0, s1, s2 = sums[:, (h + i) * cols : (h + i) * cols + cells]
            fi = float(i)
            top = i == -h
            _add_scaled(m[0], s2, 1.0, t, top, exact)
            _add_scaled(m[1], s0, fi * fi, t, top, exact)
            _add_scaled(m[2], s1, fi, t, top, exact)
            _add_scaled(m[3], s1, 1.0, t, top, exact)
            _add_scaled(m[4], s0, fi, t, top, exact)
            _add_scaled(m[5], s0, 1.0, t, top, exact)
        # Coefficient k: bias_k z_centre + Σ op_kj m_j, left to right; a…e times zscale.
        zc = zf[r0 * cols : r0 * cols + cells]
        for k in range(6 if exact else 5):
            qk = q[k, :cells]
            np.multiply(zc, bias[k], out=qk)
            for j in range(6):
                if op[k, j] != 0.0 or exact:  # a term ±0: see _add_scaled
                    np.multiply(m[j], op[k, j], out=t)
                    qk += t
            if k == 5:
                qk += ref
            elif zscale != 1.0:  # x * 1 is x
                qk *= zscale
        ok = bad[r0 : r0 + n] == 0
        if mode == _COEFFS:
            np.copyto(coeffs[:, r0 : r0 + n], q[:, :cells].reshape(6, n, cols), where=ok)
        else:
            values = _cells(q[:5, :cells], slope_tol, tan2, curv_tol, mode)
            target = classes if mode == _CLASSES else critical
            np.copyto(target[r0 : r0 + n], values.reshape(n, cols), where=ok)


# ------------------------------------------------------------------------------------------
# Variables
# ------------------------------------------------------------------------------------------


def variable(q: Quadratic, name: str) -> NDArray[np.float64]:
    """One morphometric variable from the coefficient maps.

    Parameters
    ----------
    q : Quadratic
        The fit.
    name : str
        One of :data:`VARIABLES`.

    Returns
    -------
    ndarray of shape (rows, cols)
        ``elev`` in height units; ``slope`` and ``aspect`` in degrees; curvatures in 1/CRS
        unit (height and CRS units alike, or scaled by zscale). NaN where there is no fit.
        Where the gradient is exactly zero, profc, planc, longc and crosc are 0 (as GRASS).
    """
    if name not in VARIABLES:
        raise InputError(f"variable must be one of {', '.join(VARIABLES)}, got {name!r}")
    a, b, c, d, e, f = q.coeffs
    if name == "elev":
        return f.copy()
    if name == "slope":
        return np.degrees(np.arctan(np.hypot(d, e)))
    if name == "aspect":
        return np.degrees(np.arctan2(e, d))
    if name in ("maxic", "minic"):
        root = np.sqrt((a - b) ** 2 + c * c)
        return -a - b + root if name == "maxic" else -a - b - root
    g2 = d * d + e * e
    level = g2 == 0.0
    g2s = np.where(level, 1.0, g2)
    along = a * d * d + b * e * e + c * d * e  # curvature term along the gradient
    across = b * d * d + a * e * e - c * d * e  # ... and along the contour
    if name == "profc":
        out = -2.0 * along / (g2s * (1.0 + g2s) ** 1.5)
    elif name == "planc":
        out = 2.0 * across / g2s**1.5
    elif name == "longc":
        out = -2.0 * along / g2s
    else:  # crosc
        out = -2.0 * across / g2s
    out[level] = 0.0
    return out


def morphometry(
    dem: Dem,
    name: str,
    size: int = 3,
    exponent: float = 0.0,
    zscale: float = 1.0,
    constrained: bool = False,
) -> NDArray[np.float64]:
    """``r.param.scale method=name``: one variable of a DEM (see :func:`variable`).

    Returns
    -------
    ndarray of shape (rows, cols)
        The variable, NaN at the edges and around invalid cells.
    """
    if name not in VARIABLES:
        raise InputError(f"variable must be one of {', '.join(VARIABLES)}, got {name!r}")
    need = {"elev": "f", "slope": "de", "aspect": "de", "maxic": "abc", "minic": "abc"}
    q = fit_quadratic(dem, size, exponent, zscale, constrained, need.get(name, "abcde"))
    return variable(q, name)


# ------------------------------------------------------------------------------------------
# Features
# ------------------------------------------------------------------------------------------


#: 1 x 1 arrays passed for the output a scan's mode does not write (numba wants an array).
_NO_U8 = np.zeros((1, 1), dtype=np.uint8)
_NO_F8 = np.zeros((1, 1))
_NO_C8 = np.zeros((1, 1, 1))
_DEG = 180.0 / math.pi


#: A cell's class from its index: 3 cat(maxic) + cat(minic) when level, 9 + cat(crosc) when
#: sloping, where cat(x) is 0 below -tol, 2 above +tol and 1 otherwise (NaN too).
_CLASS_OF_INDEX = np.array(
    [PIT, PIT, PIT, CHANNEL, PLANAR, PLANAR, PASS, RIDGE, PEAK, CHANNEL, PLANAR, RIDGE],
    dtype=np.uint8,
)


def _tan2(slope_tol: float) -> float:
    """tan² of the slope tolerance (inf from 90°: no slope exceeds it)."""
    if slope_tol >= 90.0:
        return math.inf
    t = math.tan(slope_tol / _DEG)
    return t * t


def _cells(
    coeffs: NDArray[np.float64], slope_tol: float, tan2: float, tol: float, mode: int
) -> NDArray[Any]:
    """Classes (mode 1, uint8) or critical curvatures (mode 2) of coefficient arrays (NumPy).

    ``coeffs`` is (5, ...): a…e, zscaled. Per cell the numba kernels' rule and operations in
    their order (``_class_of``, ``_critical_of`` in ``ilp._morphometry_numba``): sloping iff
    d² + e² exceeds tan² of the tolerance (the atan only within 1e-9 of it), then crosc
    against ±tol; level, maxic and minic against ±tol. The critical curvature is |crosc|
    (sloping) or |a + b| + sqrt((a - b)² + c²) (level).
    """
    a, b, c, d, e = coeffs
    with np.errstate(all="ignore"):  # level cells divide by d² + e² = 0; the result is unused
        g2 = d * d
        t = e * e
        g2 += t
        sloping = g2 > tan2 * (1.0 + 1e-9)
        for k in np.flatnonzero(~sloping & ~(g2 < tan2 * (1.0 - 1e-9))).tolist():
            sloping.flat[k] = math.atan(math.sqrt(float(g2.flat[k]))) * _DEG > slope_tol
        s = b * d  # crosc = -2 (b d d + a e e - c d e) / g2
        s *= d
        np.multiply(a, e, out=t)
        t *= e
        s += t
        np.multiply(c, d, out=t)
        t *= e
        s -= t
        s *= -2.0
        s /= g2
        root = np.subtract(a, b, out=g2)  # sqrt((a - b)² + c²)
        root *= root
        np.multiply(c, c, out=t)
        root += t
        np.sqrt(root, out=root)
        nab = np.negative(a, out=t)  # -a - b = -(a + b) exactly
        nab -= b
        # The two branches are merged arithmetically: a masked copy branches on each cell
        # and costs ten times more where level and sloping cells mix.
        if mode == _CRITICAL:
            np.abs(s, out=s)
            np.abs(nab, out=nab)
            nab += root
            bits, other = nab.view(np.int64), s.view(np.int64)  # exact: a select on the bits
            other ^= bits
            other &= -sloping.view(np.int8).astype(np.int64)
            bits ^= other
            return nab

        def cat(x: NDArray[np.float64]) -> NDArray[np.int8]:
            out = (x > tol).view(np.int8) - (x < -tol).view(np.int8)
            out += 1
            return out

        index = cat(s)
        index += 9
        level = cat(np.add(nab, root, out=s))  # maxic
        level *= 3
        level += cat(np.subtract(nab, root, out=nab))  # minic
        index -= level
        index *= sloping.view(np.int8)
        index += level
        return np.take(_CLASS_OF_INDEX, index)


def _map_cells(
    coeffs: NDArray[np.float64],
    mode: int,
    slope_tol: float,
    curv_tol: float,
    classes: NDArray[np.uint8],
    critical: NDArray[np.float64],
) -> None:
    """Classes (mode 1) or critical curvatures (mode 2) from coefficient maps; NaN: skipped.

    The NumPy twin of ``ilp._morphometry_numba.map_cells``, by strips of rows.
    """
    _, rows, cols = coeffs.shape
    tan2 = _tan2(slope_tol)
    strip = max(1, _STRIP_CELLS // max(cols, 1))
    target = classes if mode == _CLASSES else critical
    for r0 in range(0, rows, strip):
        q = coeffs[:, r0 : r0 + strip]
        ok = ~np.isnan(q).any(axis=0)
        if ok.any():
            np.copyto(target[r0 : r0 + strip], _cells(q, slope_tol, tan2, curv_tol, mode), where=ok)


def _fraction(classes: NDArray[np.uint8]) -> float:
    valid = int(np.count_nonzero(classes))
    if valid == 0:
        return float("nan")
    return float(np.count_nonzero(classes > PLANAR)) / valid


def features(
    dem: Dem,
    size: int = 3,
    slope_tolerance: float = 1.0,
    curvature_tolerance: float = 0.0001,
    exponent: float = 0.0,
    zscale: float = 1.0,
    constrained: bool = False,
    auto_fraction: float | None = None,
) -> FeatureMap:
    """``r.param.scale method=feature``: six terrain classes per cell.

    Parameters
    ----------
    dem : Dem
        Heights.
    size, exponent, zscale, constrained
        As :func:`fit_quadratic`.
    slope_tolerance : float
        Degrees. A cell whose slope exceeds it is sloping: ridge if crosc > tol, channel if
        crosc < −tol, else planar. A level cell is classed by maxic and minic against ±tol:
        peak (both > tol), pass (maxic > tol > −tol > minic), ridge (maxic > tol, |minic| ≤
        tol), pit (both < −tol), channel (|maxic| ≤ tol, minic < −tol), else planar.
    curvature_tolerance : float
        1/CRS unit (the ``tol`` above); ignored when ``auto_fraction`` is given.
    auto_fraction : float, optional
        In (0, 1): choose the curvature tolerance so that this share of the valid cells is
        not planar (the slope tolerance stays as given). The share is met to within the ties
        of the cells' critical curvatures (one cell in practice).

    Returns
    -------
    FeatureMap
        The classes (0 at the edges and around invalid cells) and the tolerances used.
    """
    slope_tolerance = check.non_negative("slope_tolerance", slope_tolerance)
    curvature_tolerance = check.non_negative("curvature_tolerance", curvature_tolerance)
    if auto_fraction is not None:
        check.in_range("auto_fraction", auto_fraction, 0, 1, low_open=True, high_open=True)
    size = _check_size(size)
    zscale = _check_zscale(zscale)
    exponent = check.in_range("exponent", exponent, 0, 4)
    rows, cols = dem.shape
    classes = np.zeros((rows, cols), dtype=np.uint8)
    if rows < size or cols < size:
        return FeatureMap(classes, slope_tolerance, curvature_tolerance, float("nan"))
    box_scan, map_cells = _kernels()
    if exponent == 0.0:
        # The unweighted fit classifies in one row-by-row scan, no coefficient maps.
        z, bad, ref = _prepare(dem, size)
        op, bias = _box_operator(fit_kernels(size, cell_size(dem), 0.0, constrained))
        h = (size - 1) // 2

        def scan(mode: int, tol: float, cls: NDArray[np.uint8], crit: NDArray[np.float64]) -> None:
            box_scan(
                z, bad, h, op, bias, zscale, ref, mode, slope_tolerance, tol, _NO_C8, cls, crit
            )

    else:
        coeffs = fit_quadratic(dem, size, exponent, zscale, constrained, "abcde").coeffs[:5]

        def scan(mode: int, tol: float, cls: NDArray[np.uint8], crit: NDArray[np.float64]) -> None:
            map_cells(coeffs, mode, slope_tolerance, tol, cls, crit)

    if auto_fraction is not None:
        crit = np.full((rows, cols), np.nan)
        scan(_CRITICAL, 0.0, _NO_U8, crit)
        values = crit[np.isfinite(crit)]
        if values.size:
            # A cell is a feature iff its critical curvature exceeds the tolerance, so the
            # tolerance is the k-th smallest of them: exactly n - k - 1 = floor(fraction n)
            # cells lie above it (fewer only where several cells share that value).
            k = math.ceil((1.0 - auto_fraction) * values.size) - 1
            curvature_tolerance = 0.0 if k < 0 else float(np.partition(values, k)[k])
    scan(_CLASSES, curvature_tolerance, classes, _NO_F8)
    return FeatureMap(classes, slope_tolerance, curvature_tolerance, _fraction(classes))


def feature_rgb(classes: NDArray[np.integer]) -> NDArray[np.uint8]:
    """The paper's colour rendering of a class map.

    Parameters
    ----------
    classes : ndarray of shape (rows, cols)
        Class codes 0…6.

    Returns
    -------
    ndarray of shape (rows, cols, 3), uint8
        Peak red, ridge magenta, pass green, planar yellow, channel blue, pit black, no data
        white.
    """
    lut = np.full((256, 3), 255, dtype=np.uint8)
    for code, rgb in FEATURE_COLOURS.items():
        lut[code] = rgb
    return lut[np.asarray(classes).astype(np.uint8)]


# ------------------------------------------------------------------------------------------
# Thresholds from the DEM's noise
# ------------------------------------------------------------------------------------------


def _level_exceedance(t: float, su: float, r: NDArray[np.float64], w: NDArray[np.float64]) -> float:
    """P(|u| + r > t) for u ~ N(0, su²) and r given by quadrature nodes and weights."""
    from scipy import special

    inside = r < t
    p_ok = np.sum(w[inside] * special.erf((t - r[inside]) / (su * math.sqrt(2.0))))
    return 1.0 - float(p_ok)


def noise_thresholds(
    sigma: float,
    size: int = 3,
    cell: float = 1.0,
    exponent: float = 0.0,
    zscale: float = 1.0,
    false_alarm: float = 0.01,
    constrained: bool = False,
) -> NoiseThresholds:
    """Tolerances that white Gaussian height noise of σ alone exceeds with ``false_alarm``.

    The fit is linear, so for independent height errors of σ the coefficients (a…e) have the
    exact covariance ``(zscale σ)² K Kᵀ`` (K the kernels of :func:`fit_kernels`). By the
    window's symmetry d and e are independent with one σ_g, so a level surface's fitted
    tan(slope) is Rayleigh: P(tan slope > s) = exp(−s² / 2σ_g²). For the curvature, a level
    planar cell is a feature iff |a + b| + sqrt((a − b)² + c²) > tol, with a + b, a − b and c
    independent normals (integrated numerically); a sloping one iff |crosc| > tol, crosc
    normal for a given gradient direction (the worst direction is taken).

    Parameters
    ----------
    sigma : float
        Height noise standard deviation, DEM height units (> 0).
    size, cell, exponent, constrained
        The fit, as :func:`fit_kernels` (cell from :func:`cell_size` of the DEM).
    zscale : float
        As in the fit.
    false_alarm : float
        Wanted probability in (0, 1) that noise alone exceeds each tolerance.

    Returns
    -------
    NoiseThresholds
    """
    check.positive("sigma", sigma)
    check.in_range("false_alarm", false_alarm, 0, 1, low_open=True, high_open=True)
    # scipy.optimize alone takes ~0.4 s to import: only the commands that need it pay.
    from scipy import optimize, special

    zscale = _check_zscale(zscale)
    k = fit_kernels(size, cell, exponent, constrained).reshape(6, -1)
    cov = (zscale * sigma) ** 2 * (k[:5] @ k[:5].T)
    sg = math.sqrt(cov[3, 3])
    slope_tol = math.degrees(math.atan(sg * math.sqrt(-2.0 * math.log(false_alarm))))

    var_u = cov[0, 0] + cov[1, 1] + 2.0 * cov[0, 1]
    var_v = cov[0, 0] + cov[1, 1] - 2.0 * cov[0, 1]
    var_c = cov[2, 2]
    su, sv, sc = math.sqrt(var_u), math.sqrt(var_v), math.sqrt(var_c)
    # r = sqrt(v² + c²) on a product Gauss–Hermite grid (v, c standardised).
    nodes, weights = np.polynomial.hermite_e.hermegauss(96)
    weights = weights / weights.sum()
    vv, cc = np.meshgrid(nodes * sv, nodes * sc)
    r = np.hypot(vv, cc).ravel()
    w = np.outer(weights, weights).ravel()
    hi = 10.0 * (su + math.hypot(sv, sc))
    level = optimize.brentq(lambda t: _level_exceedance(t, su, r, w) - false_alarm, 0.0, hi)

    theta = np.linspace(0.0, math.pi, 721)
    s, co = np.sin(theta), np.cos(theta)
    q = np.stack([s * s, co * co, -s * co])  # crosc = -2 (a s² + b c² - c s c)
    var_cros = 4.0 * np.einsum("it,ij,jt->t", q, cov[:3, :3], q)
    sloping = math.sqrt(float(var_cros.max())) * float(special.ndtri(1.0 - false_alarm / 2.0))
    return NoiseThresholds(
        slope_tolerance=slope_tol,
        curvature_tolerance=max(level, sloping),
        curvature_level=float(level),
        curvature_sloping=sloping,
        sigma_gradient=sg,
        false_alarm=false_alarm,
    )
