"""Exact first intersections of rays with the bilinear heightfield of a :class:`~ilp.dem.Dem`.

The true surface is the bilinear interpolant of the cell-centre heights: between the four
centres of cells ``(i, j)``, ``(i, j+1)``, ``(i+1, j)``, ``(i+1, j+1)`` lies one *patch*
``h(a, b) = h00 + (h01 - h00) a + (h10 - h00) b + (h00 - h01 - h10 + h11) a b`` with ``a`` the
fraction along the columns (east) and ``b`` along the rows (south). The surface is defined
between the outermost cell centres; rays that leave that area, or that never come down to the
surface inside it, miss (NaN). Patches with an invalid (NaN / nodata) corner are holes.

Method
------
Along a ray, the height gap ``z_ray - h`` can only close where the terrain is high enough. A
pyramid of per-block maximum heights (level 0: the max of each patch's four corners, an exact
bound for a bilinear patch; level ``k``: blocks of ``2^k x 2^k`` patches) bounds the terrain
under any stretch of the ray: where the ray stays above a block's maximum over the whole
stretch it crosses the block, it cannot hit anything inside and skips it whole; elsewhere it
first drops to the block-maximum height (safe for the same reason) and descends to the
children. At the leaves, ``z_ray - h`` along the ray through one patch is a quadratic in the
distance, whose first root is bracketed (sign change at the patch exit, or at the vertex for a
grazing ray) and solved in closed form. Nothing nearer is ever skipped, and the distance is
exact to floating-point rounding (micrometres at kilometre ranges).

A whole image from one camera centre (:func:`cast_ray_grid`) is cheaper per ray: the rays of
each 8 x 8 pixel tile share a *cap*, a height above which none of them can meet the terrain
(bands of height are marched down while the region all the tile's rays sweep in the band stays
above the pyramid's bound for it). Each ray starts at its tile's cap, typically a few metres
above its hit, and walks patch by patch testing each exactly; a long walk hands over to the
pyramid traversal. Both paths are exact.

All kernels are single-threaded numba functions compiled with ``cache=True``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ilp import _validate as check
from ilp.dem import Dem
from ilp.errors import InputError

__all__ = [
    "Heightfield",
    "altimeter_range_m",
    "cast_ray_grid",
    "cast_rays",
    "prepare_heightfield",
    "tile_boxes",
    "tile_caps",
]

_T = TypeVar("_T")


@dataclass(frozen=True, eq=False)
class Heightfield:
    """A DEM prepared for ray casting: float64 heights plus the block-maximum pyramid.

    Build it with :func:`prepare_heightfield` (or :meth:`from_dem`) once and pass it instead
    of the :class:`~ilp.dem.Dem` to every call that casts rays over the same terrain; it holds
    its own copy of the heights, so later changes to the DEM array do not reach it.

    Attributes
    ----------
    heights : ndarray of shape (rows, cols), float64
        Cell-centre heights, metres; NaN where invalid.
    x0, y0 : float
        World x, y of the centre of cell (row 0, col 0), metres (row 0 is the northernmost).
    dx, dy : float
        Cell size along x and y, metres, both positive.
    zmin, zmax : float
        Lowest and highest valid height, metres.
    pyramid : ndarray of shape (n,), float32
        All pyramid levels packed one after the other, each row-major; values are rounded up
        to float32 so they stay upper bounds.
    level_offsets : ndarray of shape (levels,), int64
        Start of each level in ``pyramid``.
    level_shapes : ndarray of shape (levels, 2), int64
        (rows, cols) of each level; level 0 has one entry per patch, ``(rows - 1, cols - 1)``.
    """

    heights: NDArray[np.float64]
    x0: float
    y0: float
    dx: float
    dy: float
    zmin: float
    zmax: float
    pyramid: NDArray[np.float32]
    level_offsets: NDArray[np.int64]
    level_shapes: NDArray[np.int64]
    _cache: dict[Any, Any] = field(default_factory=dict, init=False, repr=False)

    @classmethod
    def from_dem(cls, dem: Dem) -> Heightfield:
        """Prepare ``dem`` for ray casting (see :func:`prepare_heightfield`)."""
        return prepare_heightfield(dem)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the height grid."""
        r, c = self.heights.shape
        return int(r), int(c)

    def cached(self, key: Any, factory: Callable[[], _T]) -> _T:
        """Return ``factory()`` computed once per ``key`` for this terrain.

        Derived products that only depend on the terrain and a few parameters (a shadow map
        for one sun direction) are kept here so consecutive frames reuse them.
        """
        if key not in self._cache:
            if len(self._cache) >= 8:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = factory()
        value: _T = self._cache[key]
        return value

    def bilinear(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.float64]:
        """Height of the bilinear surface at world (x, y), NaN outside the defined area.

        Parameters
        ----------
        x, y : array_like
            World coordinates, metres (broadcast together).

        Returns
        -------
        ndarray
            Heights, metres.
        """
        xa, ya = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        gx = (xa - self.x0) / self.dx
        gy = (self.y0 - ya) / self.dy
        rows, cols = self.shape
        inside = (gx >= 0) & (gx <= cols - 1) & (gy >= 0) & (gy <= rows - 1)
        j = np.clip(np.floor(np.where(inside, gx, 0.0)), 0, cols - 2).astype(np.intp)
        i = np.clip(np.floor(np.where(inside, gy, 0.0)), 0, rows - 2).astype(np.intp)
        a = gx - j
        b = gy - i
        h = self.heights
        out = (
            h[i, j] * (1 - a) * (1 - b)
            + h[i, j + 1] * a * (1 - b)
            + h[i + 1, j] * (1 - a) * b
            + h[i + 1, j + 1] * a * b
        )
        return np.where(inside, out, np.nan)


# Source dtypes the fused preparation kernel reads directly (others go through as_float).
_DIRECT_KINDS = frozenset("fiub")


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _round_up_f32(v: float) -> np.float32:
    """``v`` rounded to float32, upwards if it is not representable (an upper bound)."""
    r = np.float32(v)
    if np.float64(r) < v:
        r = np.nextafter(r, np.float32(np.inf))
    return r


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _load_row(
    src: NDArray[Any],
    mask: NDArray[np.bool_],
    use_mask: bool,
    r: int,
    hgt: NDArray[np.float64],
    pair: NDArray[np.float64],
    q: NDArray[np.float64],
    zr: NDArray[np.float64],
) -> None:
    """Row ``r`` of the heights (NaN where invalid) and the max of each horizontal pair.

    ``q`` stands in +inf for invalid cells so that the pair (and corner) maxima flag a patch
    with an invalid corner by being infinite; ``zr`` accumulates the valid range.
    """
    nc = hgt.shape[1]
    lo = zr[0]
    hi = zr[1]
    for j in range(nc):
        v = np.float64(src[r, j])
        ok = math.isfinite(v)
        if use_mask:
            ok = ok and mask[r, j]
        # Branch-free selects: the loop vectorises.
        hgt[r, j] = v if ok else np.nan
        q[j] = v if ok else np.inf
        vl = v if ok else np.inf
        vh = v if ok else -np.inf
        lo = vl if vl < lo else lo
        hi = vh if vh > hi else hi
    zr[0] = lo
    zr[1] = hi
    for j in range(nc - 1):
        a = q[j]
        b = q[j + 1]
        pair[j] = a if a > b else b


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _prepare(
    src: NDArray[Any],
    mask: NDArray[np.bool_],
    hgt: NDArray[np.float64],
    pyramid: NDArray[np.float32],
    offsets: NDArray[np.int64],
    shapes: NDArray[np.int64],
    zr: NDArray[np.float64],
) -> None:
    """Heights, valid range and the whole block-maximum pyramid in one pass over the rows.

    Level 0 (the rounded-up corner maximum of each patch, -inf for a patch with an invalid
    corner) is produced row by row; as soon as both child rows of a coarser row exist it is
    reduced too, while they are still in cache. ``mask`` is used only if it has the grid's
    shape; ``zr`` receives (zmin, zmax) of the valid heights (inf, -inf if there is none).
    """
    nr, nc = hgt.shape
    use_mask = mask.shape[0] == nr and mask.shape[1] == nc
    top = offsets.shape[0] - 1
    c0 = nc - 1
    q = np.empty(nc)
    pa = np.empty(c0)
    pb = np.empty(c0)
    zr[0] = np.inf
    zr[1] = -np.inf
    _load_row(src, mask, use_mask, 0, hgt, pa, q, zr)
    for i in range(nr - 1):
        _load_row(src, mask, use_mask, i + 1, hgt, pb, q, zr)
        base = offsets[0] + i * c0
        for j in range(c0):
            a = pa[j]
            b = pb[j]
            m = a if a > b else b
            pyramid[base + j] = _round_up_f32(m) if m < np.inf else np.float32(-np.inf)
        pa, pb = pb, pa
        # Reduce each coarser row whose children are complete (an odd row, or the last one).
        r = i
        lev = 0
        while lev < top and ((r & 1) == 1 or r == shapes[lev, 0] - 1):
            cw = shapes[lev, 1]
            pw = shapes[lev + 1, 1]
            r0 = r - (r & 1)
            s0 = offsets[lev] + r0 * cw
            dst = offsets[lev + 1] + (r >> 1) * pw
            full = cw >> 1  # parents with two child columns
            if r0 + 1 <= r:
                s1 = s0 + cw
                for bj in range(full):
                    m0 = max(pyramid[s0 + 2 * bj], pyramid[s0 + 2 * bj + 1])
                    m1 = max(pyramid[s1 + 2 * bj], pyramid[s1 + 2 * bj + 1])
                    pyramid[dst + bj] = max(m0, m1)
                if full < pw:
                    pyramid[dst + full] = max(pyramid[s0 + cw - 1], pyramid[s1 + cw - 1])
            else:
                for bj in range(full):
                    pyramid[dst + bj] = max(pyramid[s0 + 2 * bj], pyramid[s0 + 2 * bj + 1])
                if full < pw:
                    pyramid[dst + full] = pyramid[s0 + cw - 1]
            r >>= 1
            lev += 1


def _pyramid_layout(rows: int, cols: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Offsets and (rows, cols) of the pyramid levels over ``rows x cols`` patches."""
    shapes = [(rows, cols)]
    while shapes[-1] != (1, 1):
        r, c = shapes[-1]
        shapes.append(((r + 1) // 2, (c + 1) // 2))
    sizes = [r * c for r, c in shapes]
    offsets = np.zeros(len(shapes), dtype=np.int64)
    offsets[1:] = np.cumsum(sizes)[:-1]
    return offsets, np.array(shapes, dtype=np.int64)


def prepare_heightfield(dem: Dem | Heightfield) -> Heightfield:
    """Copy the heights of ``dem`` and build the block-maximum pyramid.

    Parameters
    ----------
    dem : Dem or Heightfield
        The terrain; a :class:`Heightfield` is returned unchanged.

    Returns
    -------
    Heightfield

    Raises
    ------
    InputError
        If the grid is smaller than 2 x 2 cells or holds no valid height.
    """
    if isinstance(dem, Heightfield):
        return dem
    if not isinstance(dem, Dem):
        raise InputError(f"dem must be a Dem or a Heightfield, got {type(dem).__name__}")
    rows, cols = dem.shape
    if rows < 2 or cols < 2:
        raise InputError(f"dem must have at least 2 x 2 cells to ray cast, got {dem.shape}")
    src = dem.array
    mask = np.ones((1, 1), dtype=np.bool_)  # (1, 1): no mask, NaN / inf are the only holes
    if src.dtype.kind not in _DIRECT_KINDS or not src.dtype.isnative:
        src = dem.as_float()
    elif dem.nodata is not None and not np.isnan(dem.nodata):
        # numpy's own comparison with the nodata value (its dtype promotion rules).
        mask = dem.valid_mask()
    # A bilinear patch never exceeds its highest corner, so the corner max bounds it exactly;
    # coarser levels hold the max of their 2 x 2 children (holes are transparent: -inf).
    offsets, shapes = _pyramid_layout(rows - 1, cols - 1)
    heights = np.empty((rows, cols), dtype=np.float64)
    pyramid = np.empty(int((shapes[:, 0] * shapes[:, 1]).sum()), dtype=np.float32)
    zr = np.empty(2, dtype=np.float64)
    _prepare(src, mask, heights, pyramid, offsets, shapes, zr)
    if not zr[1] >= zr[0]:
        raise InputError("dem holds no valid height")
    t = dem.transform
    return Heightfield(
        heights=heights,
        x0=float(t.c + 0.5 * t.a),
        y0=float(t.f + 0.5 * t.e),
        dx=float(t.a),
        dy=float(-t.e),
        zmin=float(zr[0]),
        zmax=float(zr[1]),
        pyramid=pyramid,
        level_offsets=offsets,
        level_shapes=shapes,
    )


# ---------------------------------------------------------------------- numba kernels

# Image tiles whose rays share one safe starting height: 2**_TILE_SHIFT pixels on a side.
_TILE_SHIFT = 3
# Patches the per-pixel fast path walks before handing over to the pyramid traversal.
_FAST_STEPS = 16


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _patch_hit(
    hgt: NDArray[np.float64],
    i: int,
    j: int,
    gxo: float,
    gyo: float,
    ux: float,
    uy: float,
    oz: float,
    wz: float,
    t0: float,
    t1: float,
) -> float:
    """First t in [t0, t1] where the ray meets patch (i, j); NaN if it does not.

    The ray is ``(gxo + t ux, gyo + t uy, oz + t wz)`` in grid units (x, y) and metres (z).
    """
    h00 = hgt[i, j]
    h01 = hgt[i, j + 1]
    h10 = hgt[i + 1, j]
    h11 = hgt[i + 1, j + 1]
    c1 = h01 - h00
    c2 = h10 - h00
    c3 = h00 - h01 - h10 + h11
    # Local parameter s = t - t0 keeps the coefficients small (no cancellation at long range).
    a0 = gxo + t0 * ux - j
    b0 = gyo + t0 * uy - i
    cc = oz + t0 * wz - (h00 + c1 * a0 + c2 * b0 + c3 * a0 * b0)
    if cc <= 0.0:
        # At or below the surface on entry: the crossing is on the shared patch edge (the
        # previous patch's root was lost to rounding) or the ray starts underground.
        return t0
    # gap(s) = cc + bb s + aa s²
    bb = wz - (c1 * ux + c2 * uy + c3 * (a0 * uy + b0 * ux))
    aa = -c3 * ux * uy
    span = t1 - t0
    if cc + span * (bb + span * aa) > 0.0:
        # No sign change at the exit; only a convex gap can dip below zero and come back.
        if not aa > 0.0:
            return np.nan
        sv = -bb / (2.0 * aa)
        if not (0.0 < sv < span) or cc + sv * (bb + sv * aa) > 0.0:
            return np.nan
    # The bracket holds exactly one root: the smaller positive one, in the form that adds
    # non-negative terms only (no cancellation).
    sq = math.sqrt(max(bb * bb - 4.0 * aa * cc, 0.0))
    s = 2.0 * cc / (sq - bb) if bb < 0.0 else (bb + sq) / (-2.0 * aa)
    return t0 + min(max(s, 0.0), span)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cast_one(
    ox: float,
    oy: float,
    oz: float,
    wx: float,
    wy: float,
    wz: float,
    t_max: float,
    hgt: NDArray[np.float64],
    pyramid: NDArray[np.float32],
    offsets: NDArray[np.int64],
    shapes: NDArray[np.int64],
    geo: NDArray[np.float64],
    zcap: float,
) -> float:
    """Distance along a unit ray to its first hit, NaN if none before ``t_max``.

    ``zcap`` is a height above which the ray is known not to hit (``geo[5]`` if nothing
    better is known).
    """
    nr, nc = hgt.shape
    x0, y0, dx, dy, zmin = geo[0], geo[1], geo[2], geo[3], geo[4]
    gxo = (ox - x0) / dx
    gyo = (y0 - oy) / dy
    ux = wx / dx
    uy = -wy / dy
    iux = 1.0 / ux
    iuy = 1.0 / uy
    iwz = 1.0 / wz
    t_lo = 0.0
    t_hi = t_max
    # Clip to the box [0, nc-1] x [0, nr-1] x [zmin, zcap] in grid units: outside it nothing
    # can be hit.
    if ux != 0.0:
        ta = -gxo * iux
        tb = (nc - 1 - gxo) * iux
        t_lo = max(t_lo, min(ta, tb))
        t_hi = min(t_hi, max(ta, tb))
    elif gxo < 0.0 or gxo > nc - 1:
        return np.nan
    if uy != 0.0:
        ta = -gyo * iuy
        tb = (nr - 1 - gyo) * iuy
        t_lo = max(t_lo, min(ta, tb))
        t_hi = min(t_hi, max(ta, tb))
    elif gyo < 0.0 or gyo > nr - 1:
        return np.nan
    if wz != 0.0:
        ta = (zcap - oz) * iwz
        tb = (zmin - oz) * iwz
        t_lo = max(t_lo, min(ta, tb))
        t_hi = min(t_hi, max(ta, tb))
    elif oz > zcap or oz < zmin:
        return np.nan
    if not t_lo <= t_hi:
        return np.nan
    # A hair of slack so a hit exactly on the box boundary (at zmin, on the last centre line)
    # survives the rounding of the clip distances.
    t_hi += 1e-9 * (1.0 + t_hi)

    top = offsets.shape[0] - 1
    t = t_lo
    pj = min(max(math.floor(gxo + t * ux), 0), nc - 2)
    pi = min(max(math.floor(gyo + t * uy), 0), nr - 2)
    # Start at the level whose blocks match the ray's horizontal travel through the height
    # slab: coarser levels would only be descended again.
    travel = (t_hi - t_lo) * max(abs(ux), abs(uy))
    lev = 0
    while lev < top and (1 << lev) < travel:
        lev += 1
    # Every iteration either descends a level or moves to a new block, so this is generous.
    for _ in range(64 * (nr + nc) + 64):
        size = 1 << lev
        bi = pi >> lev
        bj = pj >> lev
        c_lo = bj * size
        c_hi = min(c_lo + size, nc - 1)
        r_lo = bi * size
        r_hi = min(r_lo + size, nr - 1)
        tx = np.inf
        ty = np.inf
        if ux > 0.0:
            tx = (c_hi - gxo) * iux
        elif ux < 0.0:
            tx = (c_lo - gxo) * iux
        if uy > 0.0:
            ty = (r_hi - gyo) * iuy
        elif uy < 0.0:
            ty = (r_lo - gyo) * iuy
        t_exit = min(tx, ty)
        last = t_exit >= t_hi
        if last:
            t_exit = t_hi
        t_exit = max(t_exit, t)
        z_block = pyramid[offsets[lev] + bi * shapes[lev, 1] + bj]
        # Lowest point of the ray over [t, t_exit].
        z_low = oz + wz * (t_exit if wz < 0.0 else t)
        if z_low <= z_block:
            if lev == 0:
                th = _patch_hit(hgt, pi, pj, gxo, gyo, ux, uy, oz, wz, t, t_exit)
                if th == th:
                    return th
            else:
                if wz < 0.0:
                    # Above the block maximum nothing can be hit: drop to it first.
                    tz = (z_block - oz) * iwz
                    if tz > t:
                        t = min(tz, t_exit)
                        pj = min(max(math.floor(gxo + t * ux), c_lo), c_hi - 1)
                        pi = min(max(math.floor(gyo + t * uy), r_lo), r_hi - 1)
                lev -= 1
                continue
        # Nothing in this block: step into the neighbour the ray exits to.
        if last:
            return np.nan
        t = t_exit
        if tx <= ty:
            pj = c_hi if ux > 0.0 else c_lo - 1
            if tx == ty:
                pi = r_hi if uy > 0.0 else r_lo - 1
            else:
                pi = min(max(math.floor(gyo + t * uy), r_lo), r_hi - 1)
        else:
            pi = r_hi if uy > 0.0 else r_lo - 1
            pj = min(max(math.floor(gxo + t * ux), c_lo), c_hi - 1)
        if pj < 0 or pj > nc - 2 or pi < 0 or pi > nr - 2:
            return np.nan
        # Climb back up when the step left the parent block, so that big empty blocks are
        # skipped in one go again.
        if lev < top and ((pi >> (lev + 1)) != (bi >> 1) or (pj >> (lev + 1)) != (bj >> 1)):
            lev += 1
    return np.nan


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cast_many(
    origins: NDArray[np.float64],
    directions: NDArray[np.float64],
    t_max: float,
    hgt: NDArray[np.float64],
    pyramid: NDArray[np.float32],
    offsets: NDArray[np.int64],
    shapes: NDArray[np.int64],
    geo: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    for k in range(origins.shape[0]):
        out[k] = _cast_one(
            origins[k, 0],
            origins[k, 1],
            origins[k, 2],
            directions[k, 0],
            directions[k, 1],
            directions[k, 2],
            t_max,
            hgt,
            pyramid,
            offsets,
            shapes,
            geo,
            geo[5],
        )


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _region_max(
    pyramid: NDArray[np.float32],
    offsets: NDArray[np.int64],
    shapes: NDArray[np.int64],
    nr: int,
    nc: int,
    gx0: float,
    gx1: float,
    gy0: float,
    gy1: float,
) -> float:
    """Upper bound of the surface over the grid-unit rectangle [gx0, gx1] x [gy0, gy1]."""
    j0 = max(math.floor(gx0), 0)
    j1 = min(math.floor(gx1), nc - 2)
    i0 = max(math.floor(gy0), 0)
    i1 = min(math.floor(gy1), nr - 2)
    if j0 > j1 or i0 > i1:
        return -np.inf
    # The level whose blocks are at least half the rectangle: at most 3 x 3 blocks cover it.
    extent = max(j1 - j0, i1 - i0) + 1
    lev = 0
    top = offsets.shape[0] - 1
    while lev < top and (2 << lev) < extent:
        lev += 1
    width = shapes[lev, 1]
    base = offsets[lev]
    m = -np.inf
    for bi in range(i0 >> lev, (i1 >> lev) + 1):
        for bj in range(j0 >> lev, (j1 >> lev) + 1):
            m = max(m, np.float64(pyramid[base + bi * width + bj]))
    return m


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _world_ray(
    rays_cam: NDArray[np.float32], v: int, u: int, rot: NDArray[np.float64]
) -> tuple[float, float, float]:
    """Unit world direction of pixel (v, u)."""
    rx = np.float64(rays_cam[v, u, 0])
    ry = np.float64(rays_cam[v, u, 1])
    rz = np.float64(rays_cam[v, u, 2])
    wx = rot[0, 0] * rx + rot[0, 1] * ry + rot[0, 2] * rz
    wy = rot[1, 0] * rx + rot[1, 1] * ry + rot[1, 2] * rz
    wz = rot[2, 0] * rx + rot[2, 1] * ry + rot[2, 2] * rz
    # float32 rays are unit only to ~1e-7; renormalise so distances are metres.
    n = 1.0 / math.sqrt(wx * wx + wy * wy + wz * wz)
    return wx * n, wy * n, wz * n


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _tile_boxes(rays_cam: NDArray[np.float32], boxes: NDArray[np.float64]) -> None:
    """Per image tile, the box (x0, x1, y0, y1) of its rays' ideal coordinates X/Z, Y/Z.

    NaN when a ray of the tile does not point forward (Z <= 0).
    """
    rows, cols = rays_cam.shape[0], rays_cam.shape[1]
    tile = 1 << _TILE_SHIFT
    for ti in range(boxes.shape[0]):
        for tj in range(boxes.shape[1]):
            x0 = np.inf
            x1 = -np.inf
            y0 = np.inf
            y1 = -np.inf
            forward = True
            for v in range(ti * tile, min((ti + 1) * tile, rows)):
                for u in range(tj * tile, min((tj + 1) * tile, cols)):
                    rz = float(rays_cam[v, u, 2])
                    if not rz > 0.0:
                        forward = False
                    iz = 1.0 / rz
                    xn = np.float64(rays_cam[v, u, 0]) * iz
                    yn = np.float64(rays_cam[v, u, 1]) * iz
                    x0 = min(x0, xn)
                    x1 = max(x1, xn)
                    y0 = min(y0, yn)
                    y1 = max(y1, yn)
            if not forward:
                x0 = x1 = y0 = y1 = np.nan
            boxes[ti, tj, 0] = x0
            boxes[ti, tj, 1] = x1
            boxes[ti, tj, 2] = y0
            boxes[ti, tj, 3] = y1


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _band_cap(
    box_x0: float,
    box_x1: float,
    box_y0: float,
    box_y1: float,
    start: float,
    first_step: float,
    rot: NDArray[np.float64],
    origin: NDArray[np.float64],
    pyramid: NDArray[np.float32],
    offsets: NDArray[np.int64],
    shapes: NDArray[np.int64],
    nr: int,
    nc: int,
    geo: NDArray[np.float64],
) -> float:
    """A height at or below ``start`` above which no ray of the box hits the surface.

    The rays descend from the camera; per metre of descent each moves horizontally by
    ``(wx, wy) / -wz``, a linear-fractional function of (X/Z, Y/Z) that takes its extremes over
    the box at its corners (its denominator keeps one sign there). So between heights
    ``lo < hi`` all the rays stay inside a rectangle found by interval arithmetic; if the
    surface under it (bounded through the pyramid) is not above ``lo``, none of them meets
    it in that band. Bands are marched down from ``start``, each safe on its own.
    ``start`` must itself be safe (the top of the terrain, or a cap of an enclosing box).
    """
    x0, y0, dx, dy, zmin, zmax = geo[0], geo[1], geo[2], geo[3], geo[4], geo[5]
    oz = origin[2]
    if not box_x0 == box_x0 or oz <= zmin:
        return start
    ax0 = np.inf
    ax1 = -np.inf
    ay0 = np.inf
    ay1 = -np.inf
    for corner in range(4):
        xn = box_x0 if corner & 1 else box_x1
        yn = box_y0 if corner & 2 else box_y1
        wx = rot[0, 0] * xn + rot[0, 1] * yn + rot[0, 2]
        wy = rot[1, 0] * xn + rot[1, 1] * yn + rot[1, 2]
        wz = rot[2, 0] * xn + rot[2, 1] * yn + rot[2, 2]
        if not wz < -1e-9:
            return start  # some ray may not descend: no shortcut
        ax = (wx / dx) / -wz
        ay = (-wy / dy) / -wz
        ax0 = min(ax0, ax)
        ax1 = max(ax1, ax)
        ay0 = min(ay0, ay)
        ay1 = max(ay1, ay)
    # Slack for the float rounding of the per-ray directions.
    ax0 -= 1e-9 * (1.0 + abs(ax0))
    ax1 += 1e-9 * (1.0 + abs(ax1))
    ay0 -= 1e-9 * (1.0 + abs(ay0))
    ay1 += 1e-9 * (1.0 + abs(ay1))
    gxo = (origin[0] - x0) / dx
    gyo = (y0 - origin[1]) / dy
    relief = max(zmax - zmin, 1e-3)
    h = min(start, oz)
    step = first_step
    fails = 0
    # A few failures in a row mean the rays' own footprint, not their drift, holds the
    # maximum: thinner bands would not get lower, so stop there.
    for _ in range(64):
        if fails >= 3:
            break
        lo = max(h - step, zmin)
        s0 = oz - h
        s1 = oz - lo
        m = _region_max(
            pyramid,
            offsets,
            shapes,
            nr,
            nc,
            gxo + min(s0 * ax0, s1 * ax0) - 1e-6,
            gxo + max(s0 * ax1, s1 * ax1) + 1e-6,
            gyo + min(s0 * ay0, s1 * ay0) - 1e-6,
            gyo + max(s0 * ay1, s1 * ay1) + 1e-6,
        )
        if m <= lo:
            h = lo
            if h <= zmin:
                break
            step *= 2.0
            fails = 0
        elif m < h:
            # The band down to m is free (its rectangle is inside the one tested).
            h = m
            fails = 0
        else:
            step = max(0.25 * step, 1e-3 * relief)
            fails += 1
    return h


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _tile_caps(
    boxes: NDArray[np.float64],
    rot: NDArray[np.float64],
    origin: NDArray[np.float64],
    pyramid: NDArray[np.float32],
    offsets: NDArray[np.int64],
    shapes: NDArray[np.int64],
    nr: int,
    nc: int,
    geo: NDArray[np.float64],
    caps: NDArray[np.float64],
) -> None:
    """For each image tile, a height above which none of its rays can hit the surface.

    Groups of 4 x 4 tiles are capped first from the top of the terrain; each tile then
    continues from its group's cap, which saves most of the march.
    """
    ntr, ntc = caps.shape
    zmax = geo[5]
    relief = max(zmax - geo[4], 1e-3)
    for gi in range(0, ntr, 4):
        for gj in range(0, ntc, 4):
            bx0 = np.inf
            bx1 = -np.inf
            by0 = np.inf
            by1 = -np.inf
            for ti in range(gi, min(gi + 4, ntr)):
                for tj in range(gj, min(gj + 4, ntc)):
                    # min/max skip NaN, so test the boxes that are NaN (a backward ray).
                    if not boxes[ti, tj, 0] == boxes[ti, tj, 0]:
                        bx0 = np.nan
                    bx0 = min(bx0, boxes[ti, tj, 0])
                    bx1 = max(bx1, boxes[ti, tj, 1])
                    by0 = min(by0, boxes[ti, tj, 2])
                    by1 = max(by1, boxes[ti, tj, 3])
            if not bx0 == bx0:
                group = zmax
            else:
                group = _band_cap(
                    bx0,
                    bx1,
                    by0,
                    by1,
                    zmax,
                    0.25 * relief,
                    rot,
                    origin,
                    pyramid,
                    offsets,
                    shapes,
                    nr,
                    nc,
                    geo,
                )
            for ti in range(gi, min(gi + 4, ntr)):
                for tj in range(gj, min(gj + 4, ntc)):
                    caps[ti, tj] = _band_cap(
                        boxes[ti, tj, 0],
                        boxes[ti, tj, 1],
                        boxes[ti, tj, 2],
                        boxes[ti, tj, 3],
                        group,
                        # Below the group's cap the tile's own terrain is near: small bands.
                        relief / 64.0,
                        rot,
                        origin,
                        pyramid,
                        offsets,
                        shapes,
                        nr,
                        nc,
                        geo,
                    )


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cast_grid(
    rays_cam: NDArray[np.float32],
    rot: NDArray[np.float64],
    origin: NDArray[np.float64],
    t_max: float,
    caps: NDArray[np.float64],
    hgt: NDArray[np.float64],
    pyramid: NDArray[np.float32],
    offsets: NDArray[np.int64],
    shapes: NDArray[np.int64],
    geo: NDArray[np.float64],
    out: NDArray[np.float64],
    hits: NDArray[np.float32],
) -> None:
    """First-hit distances of an image of rays; also the hit points if ``hits`` is full-size.

    Each ray starts at its tile's cap height, close above the surface, and walks patch by
    patch (Amanatides–Woo) testing each exactly; a long walk (grazing or oblique ray) is
    handed to the pyramid traversal, which skips empty stretches. The walk is written out
    here rather than in a helper: passing the arrays to an inlined helper costs reference
    counting on every pixel.
    """
    rows, cols = out.shape
    nr, nc = hgt.shape
    zmin = geo[4]
    zmax = geo[5]
    ox, oy, oz = origin[0], origin[1], origin[2]
    # Grid units: x along the columns, y along the rows (southwards).
    gxo = (ox - geo[0]) * geo[6]
    gyo = (geo[1] - oy) * geo[7]
    want_hits = hits.shape[0] == rows and hits.shape[1] == cols
    w0 = shapes[0, 1]
    for v in range(rows):
        for u in range(cols):
            wx, wy, wz = _world_ray(rays_cam, v, u, rot)
            zcap = min(zmax, caps[v >> _TILE_SHIFT, u >> _TILE_SHIFT])
            ux = wx * geo[6]
            uy = -wy * geo[7]
            res = np.nan
            if not (wz < 0.0 and ux != 0.0 and uy != 0.0):
                # Rays along a grid axis or not descending: the general traversal.
                res = _cast_one(
                    ox, oy, oz, wx, wy, wz, t_max, hgt, pyramid, offsets, shapes, geo, zcap
                )
            else:
                iux = 1.0 / ux
                iuy = 1.0 / uy
                iwz = 1.0 / wz
                ta = -gxo * iux
                tb = (nc - 1 - gxo) * iux
                t_lo = max(max((zcap - oz) * iwz, 0.0), min(ta, tb))
                t_hi = min(min((zmin - oz) * iwz, t_max), max(ta, tb))
                ta = -gyo * iuy
                tb = (nr - 1 - gyo) * iuy
                t_lo = max(t_lo, min(ta, tb))
                t_hi = min(t_hi, max(ta, tb))
                if t_lo <= t_hi:
                    t_hi += 1e-9 * (1.0 + t_hi)
                    t = t_lo
                    pj = min(max(math.floor(gxo + t * ux), 0), nc - 2)
                    pi = min(max(math.floor(gyo + t * uy), 0), nr - 2)
                    sx = 1 if ux > 0.0 else -1
                    sy = 1 if uy > 0.0 else -1
                    tnx = (pj + (1 if ux > 0.0 else 0) - gxo) * iux
                    tny = (pi + (1 if uy > 0.0 else 0) - gyo) * iuy
                    dtx = abs(iux)
                    dty = abs(iuy)
                    done = False
                    for _ in range(_FAST_STEPS):
                        t1 = max(min(min(tnx, tny), t_hi), t)
                        # The ray's lowest point in this patch (at its exit) against the patch
                        # maximum: most patches above the surface are passed on this alone.
                        if oz + wz * t1 <= pyramid[pi * w0 + pj]:
                            th = _patch_hit(hgt, pi, pj, gxo, gyo, ux, uy, oz, wz, t, t1)
                            if th == th:
                                res = th
                                done = True
                                break
                        if t1 >= t_hi:
                            done = True
                            break
                        t = t1
                        if tnx <= tny:
                            pj += sx
                            tnx += dtx
                        else:
                            pi += sy
                            tny += dty
                        if pj < 0 or pj > nc - 2 or pi < 0 or pi > nr - 2:
                            done = True
                            break
                    if not done:
                        res = t + _cast_one(
                            ox + t * wx,
                            oy + t * wy,
                            oz + t * wz,
                            wx,
                            wy,
                            wz,
                            t_hi - t,
                            hgt,
                            pyramid,
                            offsets,
                            shapes,
                            geo,
                            zcap,
                        )
            out[v, u] = res
            if want_hits:
                # Hit point in grid units (x, y) and metres (z), for the shading pass.
                hits[v, u, 0] = gxo + res * ux
                hits[v, u, 1] = gyo + res * uy
                hits[v, u, 2] = oz + res * wz


def tile_boxes(rays_cam: NDArray[np.float32]) -> NDArray[np.float64]:
    """Per image tile (``2**3`` pixels square), the box of its rays' ideal coordinates.

    Parameters
    ----------
    rays_cam : ndarray of shape (rows, cols, 3), float32
        Rays in the camera frame.

    Returns
    -------
    ndarray of shape (ceil(rows / 8), ceil(cols / 8), 4), float64
        (min X/Z, max X/Z, min Y/Z, max Y/Z); NaN for tiles with a ray that does not point
        forward. Depends on the rays only, so a renderer computes it once per camera.
    """
    rays = np.asarray(rays_cam)
    if rays.ndim != 3 or rays.shape[2] != 3:
        raise InputError(f"rays_cam must have shape (rows, cols, 3), got {rays.shape}")
    rows, cols = rays.shape[:2]
    tile = 1 << _TILE_SHIFT
    boxes = np.empty(((rows + tile - 1) // tile, (cols + tile - 1) // tile, 4))
    _tile_boxes(np.ascontiguousarray(rays, dtype=np.float32), boxes)
    return boxes


def tile_caps(
    hf: Heightfield,
    boxes: NDArray[np.float64],
    rot: NDArray[np.float64],
    origin: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Per image tile, a height above which none of its rays can hit the terrain.

    Parameters
    ----------
    hf : Heightfield
        The terrain.
    boxes : ndarray of shape (tiles_r, tiles_c, 4)
        From :func:`tile_boxes`.
    rot : ndarray of shape (3, 3)
        R_world_from_cam.
    origin : ndarray of shape (3,)
        Camera centre, world frame.

    Returns
    -------
    ndarray of shape (tiles_r, tiles_c), float64
        Cap heights, metres (at most the terrain's maximum).
    """
    caps = np.empty(boxes.shape[:2])
    rows, cols = hf.shape
    _tile_caps(
        np.ascontiguousarray(boxes, dtype=np.float64),
        np.ascontiguousarray(rot, dtype=np.float64),
        np.ascontiguousarray(origin, dtype=np.float64),
        hf.pyramid,
        hf.level_offsets,
        hf.level_shapes,
        rows,
        cols,
        _geo(hf),
        caps,
    )
    return caps


# ---------------------------------------------------------------------- public API


def _geo(hf: Heightfield) -> NDArray[np.float64]:
    """The grid geometry the kernels take: x0, y0, dx, dy, zmin, zmax, 1/dx, 1/dy."""
    return np.array(
        [hf.x0, hf.y0, hf.dx, hf.dy, hf.zmin, hf.zmax, 1.0 / hf.dx, 1.0 / hf.dy],
        dtype=np.float64,
    )


def cast_rays(
    dem: Dem | Heightfield,
    origins: ArrayLike,
    directions: ArrayLike,
    max_distance_m: float = math.inf,
) -> NDArray[np.float64]:
    """Distance along each ray to its first intersection with the bilinear surface.

    Parameters
    ----------
    dem : Dem or Heightfield
        The terrain; pass a :class:`Heightfield` to reuse the prepared pyramid.
    origins : array_like of shape (N, 3) or (3,)
        Ray origins in the world frame, metres.
    directions : array_like of shape (N, 3) or (3,)
        Ray directions in the world frame (normalised here; need not be unit).
    max_distance_m : float
        Hits farther than this are reported as misses.

    Returns
    -------
    ndarray of shape (N,), float64
        Distance from the origin to the first hit along the unit direction, metres; NaN where
        the ray misses the defined area of the grid. An origin under the surface returns 0.

    Raises
    ------
    InputError
        On bad shapes, non-finite values or zero directions.
    """
    hf = prepare_heightfield(dem)
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    o2 = np.atleast_2d(o)
    d2 = np.atleast_2d(d)
    if o2.ndim != 2 or o2.shape[1] != 3:
        raise InputError(f"origins must have shape (N, 3), got {o.shape}")
    if d2.ndim != 2 or d2.shape[1] != 3:
        raise InputError(f"directions must have shape (N, 3), got {d.shape}")
    # One origin (or one direction) is shared by all rays.
    if o2.shape[0] == 1 and d2.shape[0] > 1:
        o2 = np.broadcast_to(o2, d2.shape)
    elif d2.shape[0] == 1 and o2.shape[0] > 1:
        d2 = np.broadcast_to(d2, o2.shape)
    if o2.shape != d2.shape:
        raise InputError(
            f"origins and directions must have matching shapes, got {o.shape} and {d.shape}"
        )
    check.finite_array("origins", o2)
    check.finite_array("directions", d2)
    norm = np.linalg.norm(d2, axis=1)
    if np.any(norm == 0.0):
        raise InputError(
            f"directions must be non-zero, got zero rows at {np.flatnonzero(norm == 0)}"
        )
    unit = np.ascontiguousarray(d2 / norm[:, None])
    out = np.empty(o2.shape[0], dtype=np.float64)
    _cast_many(
        np.ascontiguousarray(o2),
        unit,
        check.positive("max_distance_m", max_distance_m, allow_inf=True),
        hf.heights,
        hf.pyramid,
        hf.level_offsets,
        hf.level_shapes,
        _geo(hf),
        out,
    )
    return out


def cast_ray_grid(
    dem: Dem | Heightfield,
    rays_cam: NDArray[np.float32],
    R_world_from_cam: ArrayLike,
    p_cam_in_world: ArrayLike,
    max_distance_m: float = math.inf,
    *,
    boxes: NDArray[np.float64] | None = None,
    hits_out: NDArray[np.float32] | None = None,
    out: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """First-hit distances for a whole image of rays from one camera centre.

    Parameters
    ----------
    dem : Dem or Heightfield
        The terrain.
    rays_cam : ndarray of shape (rows, cols, 3), float32
        Unit rays in the camera frame, e.g. :meth:`ilp.camera.CameraModel.ray_grid`.
    R_world_from_cam : array_like of shape (3, 3)
        Camera orientation.
    p_cam_in_world : array_like of shape (3,)
        Camera centre in the world frame, metres.
    max_distance_m : float
        Hits farther than this are reported as misses.
    boxes : ndarray, optional
        :func:`tile_boxes` of ``rays_cam`` if already known (it only depends on the rays).
    hits_out : ndarray of shape (rows, cols, 3), float32, optional
        If given, filled with the hit points as (fractional column, fractional row, height in
        metres), where column/row ``k`` is the centre of cell ``k``; NaN for misses.
    out : ndarray of shape (rows, cols), float64, optional
        Array to write the distances into (and return), to spare an allocation per frame.

    Returns
    -------
    ndarray of shape (rows, cols), float64
        Distance from the camera centre to the first hit along each (renormalised) world ray,
        metres; NaN where the ray misses.
    """
    hf = prepare_heightfield(dem)
    rays = np.asarray(rays_cam)
    if rays.ndim != 3 or rays.shape[2] != 3:
        raise InputError(f"rays_cam must have shape (rows, cols, 3), got {rays.shape}")
    rays = np.ascontiguousarray(rays, dtype=np.float32)
    rot = np.ascontiguousarray(check.rotation("R_world_from_cam", R_world_from_cam))
    p = check.finite_array("p_cam_in_world", p_cam_in_world, (3,))
    rows, cols = rays.shape[:2]
    if boxes is None:
        boxes = tile_boxes(rays)
    tile = 1 << _TILE_SHIFT
    expected = ((rows + tile - 1) // tile, (cols + tile - 1) // tile, 4)
    if boxes.shape != expected:
        raise InputError(f"boxes must have shape {expected}, got {boxes.shape}")
    if hits_out is None:
        hits = np.empty((1, 1, 3), dtype=np.float32)
    else:
        if (
            hits_out.shape != (rows, cols, 3)
            or hits_out.dtype != np.float32
            or not hits_out.flags.c_contiguous
        ):
            raise InputError(
                f"hits_out must be a float32 array of shape {(rows, cols, 3)}, "
                f"got {hits_out.dtype} {hits_out.shape}"
            )
        hits = hits_out
    if out is None:
        out = np.empty((rows, cols), dtype=np.float64)
    elif out.shape != (rows, cols) or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise InputError(
            f"out must be a C-contiguous float64 array of shape {(rows, cols)}, "
            f"got {out.dtype} {out.shape}"
        )
    caps = tile_caps(hf, boxes, rot, p)
    _cast_grid(
        rays,
        rot,
        p,
        check.positive("max_distance_m", max_distance_m, allow_inf=True),
        caps,
        hf.heights,
        hf.pyramid,
        hf.level_offsets,
        hf.level_shapes,
        _geo(hf),
        out,
        hits,
    )
    return out


def altimeter_range_m(
    dem: Dem | Heightfield, p_in_world: ArrayLike, direction_world: ArrayLike
) -> float:
    """Range a laser altimeter measures: distance to the first surface hit along its beam.

    Parameters
    ----------
    dem : Dem or Heightfield
        The terrain (the bilinear surface of the cell-centre heights).
    p_in_world : array_like of shape (3,)
        Position of the altimeter in the world frame, metres.
    direction_world : array_like of shape (3,)
        Beam direction in the world frame (normalised here).

    Returns
    -------
    float
        Range in metres, NaN when the beam misses the grid.
    """
    p = check.array("p_in_world", p_in_world, (3,))
    d = check.array("direction_world", direction_world, (3,))
    return float(cast_rays(dem, p[None, :], d[None, :])[0])
