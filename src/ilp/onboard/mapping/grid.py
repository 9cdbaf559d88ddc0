"""Gridding scattered 3-D points into DEM tiles and ortho tiles.

A tile is a north-up lattice of square cells (``cell_m``) over given bounds in the flight-plane
CRS. For each cell, from the points that fall in it (each with its height sigma σᵢ):

1. **Outliers out.** A first inverse-variance mean per cell is median-filtered over 3×3 cells;
   every point is compared with that robust surface (its local slope included) and dropped
   when its residual exceeds ``reject_k · sqrt(σᵢ² + ρ²)``, where ρ is the 3×3 median of the
   cells' RMS residuals (noise plus local roughness, robust to a bad cell).
2. **Height.** The inverse-variance weighted mean of the kept points, moved from their
   weighted centroid to the cell centre along the local slope (central differences of the
   cell means), so a tilted surface is not biased by where in the cell the points lie.
3. **Sigma.** ``max(σ_prop, s / sqrt(n_eff - 1))``: the propagated ``1 / sqrt(Σ wᵢ)`` or the
   weighted scatter s of the kept points about the local plane, whichever is larger
   (``n_eff = (Σw)² / Σw²``); one-point cells keep σ_prop. ``scatter`` holds s itself.
4. **Holes.** An empty cell with at least ``fill_min_neighbours`` of its 8 neighbours valid gets
   their inverse-variance mean and the sigma ``sqrt(mean σₙ² + spread²)``; it is flagged in
   ``filled`` (and counted in ``valid``). Larger holes stay empty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from rasterio.crs import CRS
from rasterio.transform import Affine

from ilp import _validate as check
from ilp.dem import Dem
from ilp.errors import InputError

__all__ = [
    "DemTile",
    "OrthoTile",
    "as_rasterio_crs",
    "grid_ortho",
    "grid_points",
    "lattice",
    "nan_median3x3",
    "snap_bounds",
]


@dataclass(frozen=True)
class DemTile:
    """A gridded DEM tile with per-cell uncertainty and flags.

    Attributes
    ----------
    dem : Dem
        Heights, float32 (rows, cols), metres; NaN (``nodata``) where not valid.
    sigma : ndarray of shape (rows, cols), float32
        One-sigma height uncertainty, metres; NaN where not valid.
    valid : ndarray of shape (rows, cols), bool
        Cells holding a height (measured or filled).
    filled : ndarray of shape (rows, cols), bool
        Cells filled from their neighbours (no point of their own).
    count : ndarray of shape (rows, cols), int32
        Points kept in each cell.
    scatter : ndarray of shape (rows, cols), float32
        Weighted RMS of the kept points about the local plane, metres; NaN where < 2 points.
    """

    dem: Dem
    sigma: NDArray[np.float32]
    valid: NDArray[np.bool_]
    filled: NDArray[np.bool_]
    count: NDArray[np.int32]
    scatter: NDArray[np.float32]

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return self.dem.shape

    @property
    def transform(self) -> Affine:
        """Affine transform of the pixel corners."""
        return self.dem.transform

    @property
    def crs(self) -> CRS | None:
        """CRS of the tile."""
        return self.dem.crs

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the outer cell edges."""
        return self.dem.bounds

    def sigma_dem(self) -> Dem:
        """The sigma grid as a :class:`Dem` (float32, NaN nodata)."""
        return Dem(self.sigma, self.dem.transform, self.dem.crs, float("nan"))

    def valid_dem(self) -> Dem:
        """The validity mask as a :class:`Dem` (uint8: 0 empty, 1 measured, 2 filled)."""
        flags = self.valid.astype(np.uint8) + self.filled.astype(np.uint8)
        return Dem(flags, self.dem.transform, self.dem.crs, None)


@dataclass(frozen=True)
class OrthoTile:
    """A gridded ortho-image tile.

    Attributes
    ----------
    image : Dem
        Mean intensity per cell, float32 (unit of the input); NaN where no point fell.
    count : ndarray of shape (rows, cols), int32
        Points per cell.
    """

    image: Dem
    count: NDArray[np.int32]

    @property
    def valid(self) -> NDArray[np.bool_]:
        """Cells with at least one point."""
        return self.count > 0


# ------------------------------------------------------------------------------ lattice


def as_rasterio_crs(crs: Any) -> CRS | None:
    """A rasterio CRS from ``None``, a rasterio CRS, a pyproj CRS, WKT or an authority string."""
    if crs is None or isinstance(crs, CRS):
        return crs
    try:
        if hasattr(crs, "to_wkt"):
            return CRS.from_wkt(crs.to_wkt())
        return CRS.from_user_input(crs)
    except Exception as exc:  # rasterio raises its own CRSError; report it as bad input
        raise InputError(f"cannot use {crs!r} as a CRS: {exc}") from exc


def snap_bounds(bounds: ArrayLike, cell_m: float) -> tuple[float, float, float, float]:
    """Grow bounds outward to whole multiples of ``cell_m`` (the mosaics' common lattice)."""
    x0, y0, x1, y1 = check.bounds("bounds", bounds)
    cell = check.positive("cell_m", cell_m)
    return (
        math.floor(x0 / cell) * cell,
        math.floor(y0 / cell) * cell,
        math.ceil(x1 / cell) * cell,
        math.ceil(y1 / cell) * cell,
    )


def lattice(bounds: ArrayLike, cell_m: float) -> tuple[Affine, tuple[int, int]]:
    """Transform and (rows, cols) of the cells covering ``bounds`` from its top-left corner.

    The grid starts at ``(x_min, y_max)``; the last column/row reaches ``x_max``/``y_min``
    or just beyond when the extent is not a whole number of cells.
    """
    x0, y0, x1, y1 = check.bounds("bounds", bounds)
    cell = check.positive("cell_m", cell_m)
    cols = max(1, math.ceil((x1 - x0) / cell - 1e-9))
    rows = max(1, math.ceil((y1 - y0) / cell - 1e-9))
    return Affine(cell, 0.0, x0, 0.0, -cell, y1), (rows, cols)


def _cells(
    xy: NDArray[np.float64], transform: Affine, shape: tuple[int, int]
) -> tuple[NDArray[np.intp], NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]:
    """Flat cell index of the points inside, the inside mask, offsets from the cell centres."""
    cell = transform.a
    cf = (xy[:, 0] - transform.c) / cell
    rf = (transform.f - xy[:, 1]) / cell
    col = np.floor(cf)
    row = np.floor(rf)
    inside = (col >= 0) & (col < shape[1]) & (row >= 0) & (row < shape[0])
    if not inside.all():
        cf, rf, col, row = cf[inside], rf[inside], col[inside], row[inside]
    idx = (row * shape[1] + col).astype(np.intp)
    dx = (cf - col - 0.5) * cell
    dy = (row + 0.5 - rf) * cell
    return idx, inside, dx, dy


# ------------------------------------------------------------------------------ kernels
#
# Single-threaded numba kernels for the per-point passes, the 3×3 cell filters and the
# per-cell arithmetic. Every sum runs over the points (or the neighbours) in the same order,
# with the same float64 operations, as the plain numpy formulation (np.bincount, shifted-array
# sums, element-wise ufuncs), so the results are bit-identical to it.


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _np_max(a: float, b: float) -> float:
    """``np.maximum`` of two floats (NaN propagates)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _np_min(a: float, b: float) -> float:
    """``np.minimum`` of two floats (NaN propagates)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a <= b else b


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _any_nonpositive(s: NDArray[np.float64]) -> bool:
    """Whether a finite value of ``s`` is <= 0."""
    for v in s:
        if v <= 0.0 and v > -math.inf:
            return True
    return False


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _prepare_kernel(
    p: NDArray[np.float64],
    s: NDArray[np.float64],
    c: float,
    f: float,
    cell: float,
    rows: int,
    cols: int,
) -> tuple[
    NDArray[np.int32],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.int64],
]:
    """The finite points inside the grid, in input order, and their per-cell sums.

    Returns the points' flat cells, (z, w, dx, dy) as the rows of one (4, m) array
    (w = 1/σ², dx, dy the offsets from the cell centre), their σ², the per-cell
    (Σw, Σwz, Σwdx, Σwdy, Σw²) as the columns of an (ncell, 5) array and the point counts.
    """
    ncell = rows * cols
    npt = p.shape[0]
    idx = np.empty(npt, dtype=np.int32)
    pts = np.empty((4, npt))
    s2 = np.empty(npt)
    sums = np.zeros((ncell, 5))
    n = np.zeros(ncell, dtype=np.int64)
    m = 0
    for k in range(npt):
        x = p[k, 0]
        y = p[k, 1]
        z = p[k, 2]
        sk = s[k]
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z) and math.isfinite(sk)):
            continue
        cf = (x - c) / cell
        rf = (f - y) / cell
        col = np.floor(cf)
        row = np.floor(rf)
        if not (col >= 0.0 and col < cols and row >= 0.0 and row < rows):
            continue
        i = int(row * cols + col)
        dx = (cf - col - 0.5) * cell
        dy = (row + 0.5 - rf) * cell
        ss = sk * sk
        w = 1.0 / ss
        idx[m] = i
        pts[0, m] = z
        pts[1, m] = w
        pts[2, m] = dx
        pts[3, m] = dy
        s2[m] = ss
        m += 1
        sums[i, 0] += w
        sums[i, 1] += w * z
        sums[i, 2] += w * dx
        sums[i, 3] += w * dy
        sums[i, 4] += w * w
        n[i] += 1
    return idx[:m], pts[:, :m], s2[:m], sums, n


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _rms_kernel(
    idx: NDArray[np.int32],
    pts: NDArray[np.float64],
    zm: NDArray[np.float64],
    gx: NDArray[np.float64],
    gy: NDArray[np.float64],
    n: NDArray[np.int64],
) -> NDArray[np.float64]:
    """RMS per cell of the points' finite residuals about the robust surface."""
    acc = np.zeros(n.size)
    for k in range(idx.size):
        i = idx[k]
        r = pts[0, k] - (zm[i] + gx[i] * pts[2, k] + gy[i] * pts[3, k])
        if math.isfinite(r):
            acc[i] += r * r
    for i in range(acc.size):
        acc[i] = np.sqrt(acc[i] / n[i])
    return acc


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _reject_kernel(
    idx: NDArray[np.int32],
    pts: NDArray[np.float64],
    s2: NDArray[np.float64],
    zm: NDArray[np.float64],
    gx: NDArray[np.float64],
    gy: NDArray[np.float64],
    rho: NDArray[np.float64],
    reject_k: float,
    sums: NDArray[np.float64],
    n: NDArray[np.int64],
) -> None:
    """Take the outliers out of ``sums`` and ``n`` and zero their weight in ``pts`` (in place).

    As numpy's ``sums -= bincount(cells of the outliers, their terms)``: each cell's outlier
    terms are summed in point order, then subtracted.
    """
    bad = np.empty(idx.size, dtype=np.int64)
    nbad = 0
    for k in range(idx.size):
        i = idx[k]
        r = pts[0, k] - (zm[i] + gx[i] * pts[2, k] + gy[i] * pts[3, k])
        if not math.isfinite(r):
            r = math.inf
        if abs(r) > reject_k * np.sqrt(s2[k] + rho[i] * rho[i]):
            bad[nbad] = k
            nbad += 1
    if nbad == 0:
        return
    bad = bad[:nbad]
    order = np.argsort(idx[bad], kind="mergesort")  # stable: point order within a cell
    j = 0
    while j < nbad:
        i = idx[bad[order[j]]]
        acc = np.zeros(5)
        cnt = 0
        while j < nbad and idx[bad[order[j]]] == i:
            k = bad[order[j]]
            w = pts[1, k]
            acc[0] += w
            acc[1] += w * pts[0, k]
            acc[2] += w * pts[2, k]
            acc[3] += w * pts[3, k]
            acc[4] += w * w
            pts[1, k] = 0.0
            cnt += 1
            j += 1
        for c in range(5):
            sums[i, c] -= acc[c]
        n[i] -= cnt
        if n[i] == 0:
            sums[i, 0] = 0.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _means_kernel(
    sums: NDArray[np.float64], n: NDArray[np.int64], min_points: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Weighted mean height (NaN where < min_points) and mean offsets (dx, dy) per cell."""
    ncell = n.size
    zbar = np.empty(ncell)
    dxbar = np.empty(ncell)
    dybar = np.empty(ncell)
    for i in range(ncell):
        sw = sums[i, 0]
        zbar[i] = sums[i, 1] / sw if n[i] >= min_points else math.nan
        dxbar[i] = sums[i, 2] / sw
        dybar[i] = sums[i, 3] / sw
    return zbar, dxbar, dybar


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _scatter_kernel(
    idx: NDArray[np.int32],
    pts: NDArray[np.float64],
    zbar: NDArray[np.float64],
    gx: NDArray[np.float64],
    gy: NDArray[np.float64],
    dxbar: NDArray[np.float64],
    dybar: NDArray[np.float64],
    acc: NDArray[np.float64],
) -> None:
    """Add Σ w·res² per cell of the kept points about the local plane to ``acc``."""
    for k in range(idx.size):
        i = idx[k]
        w = pts[1, k]
        res = pts[0, k] - zbar[i] - gx[i] * (pts[2, k] - dxbar[i]) - gy[i] * (pts[3, k] - dybar[i])
        if not w > 0.0:
            res = 0.0
        acc[i] += w * res * res


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _finish_kernel(
    sums: NDArray[np.float64],
    n: NDArray[np.int64],
    swrr: NDArray[np.float64],
    zbar: NDArray[np.float64],
    dxbar: NDArray[np.float64],
    dybar: NDArray[np.float64],
    gx: NDArray[np.float64],
    gy: NDArray[np.float64],
    min_points: int,
    patch: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Height at the cell centre, sigma, scatter and validity per cell (module docstring)."""
    ncell = n.size
    height = np.empty(ncell)
    sigma = np.empty(ncell)
    scatter = np.empty(ncell)
    valid = np.empty(ncell, dtype=np.bool_)
    for i in range(ncell):
        v = n[i] >= min_points
        valid[i] = v
        if not v:
            height[i] = math.nan
            sigma[i] = math.nan
            scatter[i] = math.nan
            continue
        sw = sums[i, 0]
        height[i] = zbar[i] - gx[i] * dxbar[i] - gy[i] * dybar[i]
        s2 = swrr[i] / sw
        sig = 1.0 / np.sqrt(sw)
        n_eff = sw * sw / sums[i, 4]
        if n[i] >= 2:
            sig = _np_max(sig, np.sqrt(s2 / _np_max(n_eff - 1.0, 1e-12)))
            scatter[i] = np.sqrt(s2)
        else:
            scatter[i] = math.nan
        if patch > 0.0:
            per = _np_min(_np_max(n_eff * patch, 1.0), _np_max(n_eff, 1.0))
            sig = sig * np.sqrt(per)
        sigma[i] = sig
    return height, sigma, scatter, valid


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _sort2(a: float, b: float) -> tuple[float, float]:
    """The pair in ascending order."""
    if a > b:
        return b, a
    return a, b


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _median3x3_kernel(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`nan_median3x3` (NaN sorts last; the rank counts the finite values only)."""
    rows, cols = a.shape
    out = np.empty((rows, cols))
    buf = np.empty(9)
    for r in range(rows):
        for q in range(cols):
            if 0 < r < rows - 1 and 0 < q < cols - 1:
                v0, v1, v2 = a[r - 1, q - 1], a[r - 1, q], a[r - 1, q + 1]
                v3, v4, v5 = a[r, q - 1], a[r, q], a[r, q + 1]
                v6, v7, v8 = a[r + 1, q - 1], a[r + 1, q], a[r + 1, q + 1]
                if math.isfinite(v0 + v1 + v2 + v3 + v4 + v5 + v6 + v7 + v8):
                    # All nine finite: the median-of-9 exchange network (Paeth); 0.5 (x + x)
                    # as numpy's 0.5 (lo + hi).
                    v1, v2 = _sort2(v1, v2)
                    v4, v5 = _sort2(v4, v5)
                    v7, v8 = _sort2(v7, v8)
                    v0, v1 = _sort2(v0, v1)
                    v3, v4 = _sort2(v3, v4)
                    v6, v7 = _sort2(v6, v7)
                    v1, v2 = _sort2(v1, v2)
                    v4, v5 = _sort2(v4, v5)
                    v7, v8 = _sort2(v7, v8)
                    v0, v3 = _sort2(v0, v3)
                    v5, v8 = _sort2(v5, v8)
                    v4, v7 = _sort2(v4, v7)
                    v3, v6 = _sort2(v3, v6)
                    v1, v4 = _sort2(v1, v4)
                    v2, v5 = _sort2(v2, v5)
                    v4, v7 = _sort2(v4, v7)
                    v4, v2 = _sort2(v4, v2)
                    v6, v4 = _sort2(v6, v4)
                    v4, v2 = _sort2(v4, v2)
                    out[r, q] = 0.5 * (v4 + v4)
                    continue
            m = 0
            nfin = 0
            for i in range(max(r - 1, 0), min(r + 2, rows)):
                for j in range(max(q - 1, 0), min(q + 2, cols)):
                    v = a[i, j]
                    if math.isnan(v):
                        continue
                    if math.isfinite(v):
                        nfin += 1
                    t = m  # insertion sort of the non-NaN values
                    while t > 0 and buf[t - 1] > v:
                        buf[t] = buf[t - 1]
                        t -= 1
                    buf[t] = v
                    m += 1
            if nfin == 0:
                out[r, q] = math.nan
            else:
                out[r, q] = 0.5 * (buf[(nfin - 1) // 2] + buf[nfin // 2])
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _gradient_kernel(
    z: NDArray[np.float64], cell: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(dz/dx east, dz/dy north) by central differences where possible, 0 where not."""
    rows, cols = z.shape
    gx = np.zeros((rows, cols))
    gy = np.full((rows, cols), -0.0)  # as -(zeros): the sign of zero matches numpy's
    two = 2.0 * cell
    for r in range(rows):
        for q in range(cols):
            zc = z[r, q]
            fc = math.isfinite(zc)
            left = z[r, q - 1] if q > 0 else math.nan
            right = z[r, q + 1] if q < cols - 1 else math.nan
            fl = math.isfinite(left)
            fr = math.isfinite(right)
            if fl and fr:
                gx[r, q] = (right - left) / two
            elif fr and fc:
                gx[r, q] = (right - zc) / cell
            elif fl and fc:
                gx[r, q] = (zc - left) / cell
            up = z[r - 1, q] if r > 0 else math.nan
            down = z[r + 1, q] if r < rows - 1 else math.nan
            fu = math.isfinite(up)
            fd = math.isfinite(down)
            if fu and fd:
                gy[r, q] = -((down - up) / two)
            elif fd and fc:
                gy[r, q] = -((down - zc) / cell)
            elif fu and fc:
                gy[r, q] = -((zc - up) / cell)
    return gx, gy


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _fill_kernel(
    h: NDArray[np.float64], sigma: NDArray[np.float64], valid: NDArray[np.bool_], min_nb: int
) -> NDArray[np.bool_]:
    """Fill, in place, empty cells with >= min_nb valid 8-neighbours; the filled mask."""
    rows, cols = h.shape
    fill = np.zeros((rows, cols), dtype=np.bool_)
    for r in range(rows):
        for q in range(cols):
            if valid[r, q]:
                continue
            nv = 0.0
            for i in range(r - 1, r + 2):
                for j in range(q - 1, q + 2):
                    if 0 <= i < rows and 0 <= j < cols and not (i == r and j == q):
                        if valid[i, j]:
                            nv += 1.0
            if nv < min_nb:
                continue
            fill[r, q] = True
            sw = 0.0
            swh = 0.0
            swh2 = 0.0
            ss2 = 0.0
            for i in range(r - 1, r + 2):
                for j in range(q - 1, q + 2):
                    if i == r and j == q:
                        continue
                    if 0 <= i < rows and 0 <= j < cols and valid[i, j]:
                        s2 = sigma[i, j] * sigma[i, j]
                        ww = 1.0 / s2
                        hh = h[i, j]
                        sw += ww
                        swh += ww * hh
                        swh2 += ww * hh * hh
                        ss2 += s2
            mean = swh / sw
            d = swh2 / sw - mean * mean
            spread2 = d if (d > 0.0 or math.isnan(d)) else 0.0
            h[r, q] = mean
            sigma[r, q] = math.sqrt(ss2 / nv + spread2)
    return fill


# ------------------------------------------------------------------------------ filters


def nan_median3x3(a: NDArray[np.floating]) -> NDArray[np.float64]:
    """Median of the finite values in each 3×3 neighbourhood (NaN where there are none)."""
    return _median3x3_kernel(np.ascontiguousarray(a, dtype=np.float64))


# ------------------------------------------------------------------------------ gridding


def grid_points(
    points: ArrayLike,
    sigma_z: ArrayLike,
    bounds: ArrayLike,
    cell_m: float,
    crs: Any = None,
    *,
    min_points: int = 1,
    reject_k: float = 3.0,
    fill_min_neighbours: int = 6,
    correlation_m: float = 0.0,
) -> DemTile:
    """Grid scattered height points into a DEM tile.

    Parameters
    ----------
    points : array_like of shape (N, 3)
        x, y in the CRS (metres) and height z (metres). Rows with a non-finite value are
        ignored, as are points outside ``bounds``.
    sigma_z : array_like of shape (N,)
        One-sigma height uncertainty of each point, metres, > 0.
    bounds : array_like of 4 float
        ``(x_min, y_min, x_max, y_max)``; the grid starts at ``(x_min, y_max)``
        (see :func:`lattice`).
    cell_m : float
        Cell size, metres.
    crs : rasterio or pyproj CRS, optional
        CRS of x, y; kept in the tile.
    min_points : int
        Fewest kept points for a cell to be valid.
    reject_k : float
        Outlier threshold in combined sigmas (module docstring); ``inf`` keeps all points.
    fill_min_neighbours : int
        Valid 8-neighbours an empty cell needs to be filled; 9 disables filling.
    correlation_m : float
        Length over which the points' errors are correlated (e.g. the stereo matching window
        on the ground, :attr:`StereoPoints.correlation_m`), metres. The cell sigma is raised
        by ``sqrt(m)``, m the points per correlation patch (1 ≤ m ≤ n_eff); 0 treats every
        point as independent.

    Returns
    -------
    DemTile

    Raises
    ------
    InputError
        Bad shapes, bounds, cell size or non-positive sigmas.
    """
    p = check.array("points", points, (None, 3))  # NaN points are skipped, not refused
    s = check.array("sigma_z", sigma_z).reshape(-1)
    if s.shape != (p.shape[0],):
        raise InputError(f"sigma_z must have shape ({p.shape[0]},), got {s.shape}")
    if _any_nonpositive(s):
        raise InputError("sigma_z must be positive")
    if min_points < 1:
        raise InputError(f"min_points must be >= 1, got {min_points}")
    check.non_negative("correlation_m", correlation_m)
    check.positive("reject_k", reject_k, allow_inf=True)  # inf: no outlier rejection
    transform, shape = lattice(bounds, cell_m)
    rcrs = as_rasterio_crs(crs)
    cell = transform.a
    rows, cols = shape

    idx, pts, s2, sums, n = _prepare_kernel(
        p, s, float(transform.c), float(transform.f), cell, rows, cols
    )

    # Pass 1: a robust reference surface; points too far from it are taken out of the sums.
    if math.isfinite(reject_k) and idx.size:
        with np.errstate(invalid="ignore", divide="ignore"):
            zbar1 = sums[:, 1] / sums[:, 0]
        zm = _median3x3_kernel(zbar1.reshape(shape))
        gx, gy = _gradient_kernel(zm, cell)
        zm_f, gx_f, gy_f = zm.ravel(), gx.ravel(), gy.ravel()
        rms = _rms_kernel(idx, pts, zm_f, gx_f, gy_f, n)
        rho = np.nan_to_num(_median3x3_kernel(rms.reshape(shape)).ravel(), nan=0.0)
        _reject_kernel(idx, pts, s2, zm_f, gx_f, gy_f, rho, float(reject_k), sums, n)

    # Pass 2: weighted mean of the kept points, moved to the cell centre along the slope.
    zbar, dxbar, dybar = _means_kernel(sums, n, min_points)
    gx, gy = _gradient_kernel(zbar.reshape(shape), cell)
    gx_f, gy_f = gx.ravel(), gy.ravel()
    swrr = np.zeros(rows * cols)
    _scatter_kernel(idx, pts, zbar, gx_f, gy_f, dxbar, dybar, swrr)
    # Points closer than the correlation length share their error: count them once.
    patch = (correlation_m / cell) ** 2 if correlation_m > 0.0 else 0.0
    height, sigma, scatter, valid = _finish_kernel(
        sums, n, swrr, zbar, dxbar, dybar, gx_f, gy_f, int(min_points), patch
    )

    h2 = height.reshape(shape)
    sg2 = sigma.reshape(shape)
    v2 = valid.reshape(shape)
    filled = _fill_holes(h2, sg2, v2, fill_min_neighbours)
    v2 = v2 | filled
    return DemTile(
        dem=Dem(h2.astype(np.float32), transform, rcrs, float("nan")),
        sigma=sg2.astype(np.float32),
        valid=v2,
        filled=filled,
        count=n.reshape(shape).astype(np.int32),
        scatter=scatter.reshape(shape).astype(np.float32),
    )


def _fill_holes(
    h: NDArray[np.float64], sigma: NDArray[np.float64], valid: NDArray[np.bool_], min_nb: int
) -> NDArray[np.bool_]:
    """Fill, in place, empty cells with >= min_nb valid 8-neighbours; returns the filled mask."""
    if min_nb > 8 or not valid.any():
        return np.zeros(h.shape, dtype=bool)
    return _fill_kernel(h, sigma, valid, min_nb)


def grid_ortho(
    points: ArrayLike,
    intensity: ArrayLike,
    bounds: ArrayLike,
    cell_m: float,
    crs: Any = None,
) -> OrthoTile:
    """Grid per-point intensities into an ortho tile (mean per cell) on the DEM's lattice.

    Parameters
    ----------
    points : array_like of shape (N, 3) or (N, 2)
        x, y (and z, unused) of each point in the CRS, metres.
    intensity : array_like of shape (N,)
        Intensity of each point (any unit, e.g. fraction of full scale).
    bounds, cell_m, crs
        As for :func:`grid_points`.

    Returns
    -------
    OrthoTile
    """
    try:
        p = np.asarray(points, dtype=np.float64)
        v = np.asarray(intensity, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError("points and intensity must be numeric arrays") from exc
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise InputError(f"points must have shape (N, 2) or (N, 3), got {p.shape}")
    if v.shape != (p.shape[0],):
        raise InputError(f"intensity must have shape ({p.shape[0]},), got {v.shape}")
    transform, shape = lattice(bounds, cell_m)
    rcrs = as_rasterio_crs(crs)
    ok = np.all(np.isfinite(p[:, :2]), axis=1) & np.isfinite(v)
    idx, inside, _, _ = _cells(p[ok, :2], transform, shape)
    ncell = shape[0] * shape[1]
    n = np.bincount(idx, minlength=ncell)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(idx, v[ok][inside], ncell) / n
    return OrthoTile(
        image=Dem(mean.reshape(shape).astype(np.float32), transform, rcrs, float("nan")),
        count=n.reshape(shape).astype(np.int32),
    )
