"""The numba kernels of :mod:`ilp.morphometry`, and their ahead-of-time build.

:mod:`ilp.morphometry` runs these jitted when numba is already imported (a flight, the science
levels: many small grids, no start-up to pay); otherwise (a one-shot command, where numba's
import and cache load alone take about 0.5 s) the same kernels compiled ahead of time into an
extension module that needs no numba (:func:`build_ahead_of_time`, run at set-up by
``python -m ilp.warmup``), or, without that module, its NumPy twins. All do the same
floating-point operations in the same order, so they give the same bits
(``tests/test_morphometry.py`` checks it); numba compiles without fast-math, so nothing is
reassociated or fused.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numba
import numpy as np
from numpy.typing import NDArray

from ilp.morphometry import _AOT_SIGNATURES, CHANNEL, PASS, PEAK, PIT, PLANAR, RIDGE, _aot_module

__all__ = ["box_scan", "build_ahead_of_time", "map_cells"]

_DEG = 180.0 / math.pi


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _combine(
    op: NDArray[np.float64],
    bias: NDArray[np.float64],
    n: int,
    zc: float,
    m0: float,
    m1: float,
    m2: float,
    m3: float,
    m4: float,
    m5: float,
) -> float:
    """Coefficient n from the six box moments and the centre height."""
    return (
        bias[n] * zc
        + op[n, 0] * m0
        + op[n, 1] * m1
        + op[n, 2] * m2
        + op[n, 3] * m3
        + op[n, 4] * m4
        + op[n, 5] * m5
    )


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _row_sums(
    z: NDArray[np.float64],
    r: int,
    h: int,
    s0: NDArray[np.float64],
    s1: NDArray[np.float64],
    s2: NDArray[np.float64],
) -> None:
    """Σ z, Σ j z, Σ j² z over the window row (j = -h…h columns) of every cell of row r."""
    cols = z.shape[1]
    # Cell by cell with the sums in registers: fewer memory operations than sweeping the
    # three arrays once per window column.
    for c in range(h, cols - h):
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for j in range(-h, h + 1):
            v = z[r, c + j]
            fj = float(j)
            a0 += v
            a1 += fj * v
            a2 += fj * fj * v
        s0[c] = a0
        s1[c] = a1
        s2[c] = a2


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _tan2(slope_tol: float) -> float:
    """tan² of the slope tolerance (inf from 90°: no slope exceeds it)."""
    if slope_tol >= 90.0:
        return math.inf
    t = math.tan(slope_tol / _DEG)
    return t * t


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _sloping(g2: float, slope_tol: float, tan2: float) -> bool:
    """GRASS's ``atan(sqrt(d² + e²)) in degrees > slope_tol``, the atan only near the edge."""
    if g2 > tan2 * (1.0 + 1e-9):
        return True
    if g2 < tan2 * (1.0 - 1e-9):
        return False
    return math.atan(math.sqrt(g2)) * _DEG > slope_tol


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _class_of(
    a: float, b: float, c: float, d: float, e: float, slope_tol: float, tan2: float, tol: float
) -> int:
    """The six-class rule of one cell (coefficients zscaled)."""
    g2 = d * d + e * e
    if _sloping(g2, slope_tol, tan2):
        # Sloping: only the curvature across the slope tells ridge from channel.
        crosc = -2.0 * (b * d * d + a * e * e - c * d * e) / g2
        if crosc > tol:
            return RIDGE
        if crosc < -tol:
            return CHANNEL
        return PLANAR
    root = math.sqrt((a - b) * (a - b) + c * c)
    maxic = -a - b + root
    minic = -a - b - root
    if maxic > tol:
        if minic > tol:
            return PEAK
        if minic < -tol:
            return PASS
        return RIDGE
    if maxic < -tol:
        return PIT  # minic <= maxic < -tol
    if minic < -tol:
        return CHANNEL
    return PLANAR


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _critical_of(
    a: float, b: float, c: float, d: float, e: float, slope_tol: float, tan2: float
) -> float:
    """The curvature tolerance below which the cell stops being planar.

    A sloping cell is not planar iff |crosc| > tol; a level one iff |a + b| + sqrt((a - b)² +
    c²) > tol (maxic > tol or minic < -tol).
    """
    g2 = d * d + e * e
    if _sloping(g2, slope_tol, tan2):
        return abs(2.0 * (b * d * d + a * e * e - c * d * e) / g2)
    return abs(a + b) + math.sqrt((a - b) * (a - b) + c * c)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def box_scan(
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
    """One pass of the unweighted fit over the grid, row by row, where ``bad`` is 0.

    Writes, per ``mode``, the coefficients into ``coeffs`` (6, rows, cols), the classes into
    ``classes`` or the critical curvatures into ``critical`` (rows, cols); the other outputs
    are not touched. Row sums live in a ring of ``2h + 1`` rows: memory stays O(cols).
    """
    rows, cols = z.shape
    size = 2 * h + 1
    ring0 = np.zeros((size, cols))
    ring1 = np.zeros((size, cols))
    ring2 = np.zeros((size, cols))
    m0 = np.zeros(cols)
    m1 = np.zeros(cols)
    m2 = np.zeros(cols)
    m3 = np.zeros(cols)
    m4 = np.zeros(cols)
    m5 = np.zeros(cols)
    slot = np.zeros(size, dtype=np.int64)
    tan2 = _tan2(slope_tol)
    for r in range(size - 1):
        _row_sums(z, r, h, ring0[r], ring1[r], ring2[r])
    for r in range(h, rows - h):
        k = (r + h) % size
        _row_sums(z, r + h, h, ring0[k], ring1[k], ring2[k])
        for i in range(size):
            slot[i] = (r - h + i) % size
        for c in range(h, cols - h):
            # The six moments of this cell from the ring's row sums, in registers.
            b0 = 0.0
            b1 = 0.0
            b2 = 0.0
            b3 = 0.0
            b4 = 0.0
            b5 = 0.0
            for i in range(-h, h + 1):
                k = slot[i + h]
                t0 = ring0[k, c]
                t1 = ring1[k, c]
                fi = float(i)
                b0 += ring2[k, c]
                b1 += fi * fi * t0
                b2 += fi * t1
                b3 += t1
                b4 += fi * t0
                b5 += t0
            m0[c] = b0
            m1[c] = b1
            m2[c] = b2
            m3[c] = b3
            m4[c] = b4
            m5[c] = b5
        for c in range(h, cols - h):
            if bad[r, c]:
                continue
            zc = z[r, c]
            q0 = _combine(op, bias, 0, zc, m0[c], m1[c], m2[c], m3[c], m4[c], m5[c]) * zscale
            q1 = _combine(op, bias, 1, zc, m0[c], m1[c], m2[c], m3[c], m4[c], m5[c]) * zscale
            q2 = _combine(op, bias, 2, zc, m0[c], m1[c], m2[c], m3[c], m4[c], m5[c]) * zscale
            q3 = _combine(op, bias, 3, zc, m0[c], m1[c], m2[c], m3[c], m4[c], m5[c]) * zscale
            q4 = _combine(op, bias, 4, zc, m0[c], m1[c], m2[c], m3[c], m4[c], m5[c]) * zscale
            if mode == 0:
                coeffs[0, r, c] = q0
                coeffs[1, r, c] = q1
                coeffs[2, r, c] = q2
                coeffs[3, r, c] = q3
                coeffs[4, r, c] = q4
                f = _combine(op, bias, 5, zc, m0[c], m1[c], m2[c], m3[c], m4[c], m5[c])
                coeffs[5, r, c] = f + ref
            elif mode == 1:
                classes[r, c] = _class_of(q0, q1, q2, q3, q4, slope_tol, tan2, curv_tol)
            else:
                critical[r, c] = _critical_of(q0, q1, q2, q3, q4, slope_tol, tan2)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def map_cells(
    coeffs: NDArray[np.float64],
    mode: int,
    slope_tol: float,
    curv_tol: float,
    classes: NDArray[np.uint8],
    critical: NDArray[np.float64],
) -> None:
    """Classes (mode 1) or critical curvatures (mode 2) from coefficient maps; NaN: skipped."""
    _, rows, cols = coeffs.shape
    tan2 = _tan2(slope_tol)
    for i in range(rows):
        for j in range(cols):
            a = coeffs[0, i, j]
            b = coeffs[1, i, j]
            c = coeffs[2, i, j]
            d = coeffs[3, i, j]
            e = coeffs[4, i, j]
            if not (a == a and b == b and c == c and d == d and e == e):
                continue  # no fit: no data
            if mode == 1:
                classes[i, j] = _class_of(a, b, c, d, e, slope_tol, tan2, curv_tol)
            else:
                critical[i, j] = _critical_of(a, b, c, d, e, slope_tol, tan2)


def build_ahead_of_time() -> Path:
    """Compile :func:`box_scan` and :func:`map_cells` into an extension module next to this file.

    numba's ahead-of-time compiler (``numba.pycc``, for the generic x86-64 CPU, so the module
    runs on any machine this Python runs on) writes ``ilp/<name>.<ext>``, where the name
    (``ilp.morphometry._aot_module``) carries a hash of this file: an edit of the kernels
    makes :mod:`ilp.morphometry` ignore the old module until the next build. Earlier builds
    are removed. Needs a C compiler; takes about 10 s.

    Returns
    -------
    Path
        The module file.
    """
    from importlib.machinery import EXTENSION_SUFFIXES

    here = Path(__file__).resolve().parent
    name = _aot_module()
    for old in here.glob("_morphometry_aot_*"):
        old.unlink()
    with warnings.catch_warnings():
        # numba.pycc is "pending deprecation" with no replacement yet; it is numba 0.68's AOT.
        warnings.simplefilter("ignore")
        from numba.pycc import CC

        cc = CC(name)
        cc.output_dir = str(here)
        cc.verbose = False
        for export, kernel in (("box_scan", box_scan), ("map_cells", map_cells)):
            cc.export(export, _AOT_SIGNATURES[export])(kernel.py_func)
        cc.compile()
    built = [here / f"{name}{suffix}" for suffix in EXTENSION_SUFFIXES]
    return next(p for p in built if p.exists())
