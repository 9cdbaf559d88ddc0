"""The channel level of the science assessment: channels traced along their axis.

Valley cells (the mirror of the ridges' crest detector, at a channel's scale:
:mod:`ilp.onboard.science.lines`) of elongated connected shape, thinned and traced along
their axis, joined across short gaps (:func:`_join`); each channel is measured along its axis
(length) and across it (width at half depth and depth, from its median cross-profile:
:func:`_cross_section`). The cells inside the crater rims found on the same grid
(:data:`~ilp.onboard.science.craters.CRATER_FIT_DTYPE` records) are left out: crater floors
are bowls, not channels.

:func:`_channels` runs it for :func:`ilp.onboard.science.segment.segment`, which reports the
:class:`Channels` and their features.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ilp.dem import Dem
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

__all__ = ["Channels"]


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


def _channels(
    grid: Dem,
    z: NDArray[np.float64],
    noise: float,
    sigma_cells: float,
    snr: float,
    min_length_cells: float,
    min_elongation: float,
    craters: NDArray[np.void],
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
        for r, c, rad in zip(craters["row"], craters["col"], craters["radius_cells"], strict=True):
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
