"""Line cells, thinning and tracing on a DEM grid: what the ridge and channel levels share.

The crest lines of :mod:`ilp.onboard.science.ridges` and the channel axes of
:mod:`ilp.onboard.science.channels` are found the same way: the heights smoothed with their
gaps filled (:func:`_filled`), the cells on a line by Steger's criterion on the Hessian
(:func:`_line_cells`, its threshold scaled by :func:`_curvature_noise`), thinned to one cell
(:func:`_thin`), traced into chains (:func:`_trace`) and averaged along them
(:func:`_smooth_chains`, :func:`_smooth_line`). :func:`_sample` reads a grid at fractional
cells and :func:`_to_xy` puts cells in map coordinates; the crater level
(:mod:`ilp.onboard.science.craters`) uses the gap filling and the map coordinates too.

The helpers are the levels' own, not an API: they trust their inputs, which the levels'
public functions check. Grids are (rows, cols); x runs along the columns, y along the rows.
"""

from __future__ import annotations

import math

import cv2
import numba
import numpy as np
from affine import Affine
from numpy.typing import NDArray

__all__: list[str] = []


def _filled(z: NDArray[np.float64], sigma: float) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Heights smoothed by a Gaussian of ``sigma`` cells, gaps filled by normalised convolution.

    Returns the smoothed heights and the cells whose kernel saw at least half valid weight
    (elsewhere a result means nothing).
    """
    valid = np.isfinite(z)
    ref = float(np.mean(z[valid])) if valid.any() else 0.0
    f = np.where(valid, z - ref, 0.0).astype(np.float32)
    w = valid.astype(np.float32)
    num = cv2.GaussianBlur(f, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    den = cv2.GaussianBlur(w, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    ok = den >= 0.5
    out = np.where(ok, num / np.maximum(den, 1e-6), 0.0).astype(np.float32) + np.float32(ref)
    return out, ok


def _curvature_noise(sigma: float) -> float:
    """Standard deviation of the smoothed second difference for unit white height noise.

    The operator (Gaussian, then the central second difference) is linear: its response to
    white noise has the standard deviation of the norm of its kernel, found from a delta.
    """
    n = 2 * math.ceil(4 * sigma) + 9
    delta = np.zeros((n, n), np.float32)
    delta[n // 2, n // 2] = 1.0
    k = cv2.GaussianBlur(delta, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
    d2 = k[:, 2:] - 2.0 * k[:, 1:-1] + k[:, :-2]
    return float(np.sqrt(np.sum(d2.astype(np.float64) ** 2)))


def _line_cells(
    zs: NDArray[np.float32],
    ok: NDArray[np.bool_],
    sign: float,
    threshold: float,
    anisotropy: float,
) -> tuple[NDArray[np.bool_], NDArray[np.float32], NDArray[np.float32]]:
    """Crest (sign +1) or valley (sign −1) cells by Steger's criterion.

    A cell is on the line where the principal curvature across it (of ``sign`` × heights,
    crest negative) is below −``threshold`` (height units per cell²), exceeds ``anisotropy``
    × |the one along| in size when ``anisotropy`` > 0, and the height's extremum across the
    line lies inside the cell: the Newton step t = −(g·n) / (nᵀ H n) has |t nx|, |t ny| ≤ ½.
    Returns the mask and the unit normal (nx along columns, ny along rows).
    """
    mask = np.zeros(zs.shape, np.bool_)
    nx = np.zeros(zs.shape, np.float32)
    ny = np.zeros(zs.shape, np.float32)
    _line_scan(zs, ok, sign, threshold, anisotropy, mask, nx, ny)
    return mask, nx, ny


@numba.njit(cache=True, nogil=True)
def _line_scan(
    zs: NDArray[np.float32],
    ok: NDArray[np.bool_],
    sign: float,
    threshold: float,
    anisotropy: float,
    mask: NDArray[np.bool_],
    nx: NDArray[np.float32],
    ny: NDArray[np.float32],
) -> None:
    """The cell loop of :func:`_line_cells`: central differences, eigen-pair, Newton step."""
    rows, cols = zs.shape
    for r in range(1, rows - 1):
        for c in range(1, cols - 1):
            z0 = sign * zs[r, c]
            ze = sign * zs[r, c + 1]
            zw = sign * zs[r, c - 1]
            zn = sign * zs[r - 1, c]
            zsu = sign * zs[r + 1, c]
            gx = 0.5 * (ze - zw)
            gy = 0.5 * (zsu - zn)
            hxx = ze - 2.0 * z0 + zw
            hyy = zsu - 2.0 * z0 + zn
            hxy = 0.25 * sign * (zs[r + 1, c + 1] - zs[r + 1, c - 1] - zs[r - 1, c + 1]
                                 + zs[r - 1, c - 1])  # fmt: skip
            half = 0.5 * (hxx + hyy)
            disc = math.sqrt(0.25 * (hxx - hyy) ** 2 + hxy * hxy)
            lam = half - disc
            # λ_max's eigenvector is at ½ atan2(2 hxy, hxx − hyy); λ_min's is normal to it.
            th = 0.5 * math.atan2(2.0 * hxy, hxx - hyy)
            ux = -math.sin(th)
            uy = math.cos(th)
            nx[r, c] = ux
            ny[r, c] = uy
            if not ok[r, c] or -lam <= threshold:
                continue
            if anisotropy > 0.0 and -lam <= anisotropy * abs(half + disc):
                continue
            t = -(gx * ux + gy * uy) / lam
            if abs(t * ux) <= 0.5 and abs(t * uy) <= 0.5:
                mask[r, c] = True


@numba.njit(cache=True, nogil=True)
def _thin(img: NDArray[np.uint8]) -> None:
    """Zhang–Suen thinning in place (by hand: OpenCV's is in contrib, absent from headless)."""
    rows, cols = img.shape
    changed = True
    marks = np.empty((rows * cols, 2), np.int64)
    while changed:
        changed = False
        for step in range(2):
            n = 0
            for r in range(1, rows - 1):
                for c in range(1, cols - 1):
                    if img[r, c] == 0:
                        continue
                    p2 = img[r - 1, c]
                    p3 = img[r - 1, c + 1]
                    p4 = img[r, c + 1]
                    p5 = img[r + 1, c + 1]
                    p6 = img[r + 1, c]
                    p7 = img[r + 1, c - 1]
                    p8 = img[r, c - 1]
                    p9 = img[r - 1, c - 1]
                    b = p2 + p3 + p4 + p5 + p6 + p7 + p8 + p9
                    if b < 2 or b > 6:
                        continue
                    a = (
                        (p2 == 0 and p3 == 1)
                        + (p3 == 0 and p4 == 1)
                        + (p4 == 0 and p5 == 1)
                        + (p5 == 0 and p6 == 1)
                        + (p6 == 0 and p7 == 1)
                        + (p7 == 0 and p8 == 1)
                        + (p8 == 0 and p9 == 1)
                        + (p9 == 0 and p2 == 1)
                    )
                    if a != 1:
                        continue
                    if step == 0:
                        if p2 * p4 * p6 != 0 or p4 * p6 * p8 != 0:
                            continue
                    elif p2 * p4 * p8 != 0 or p2 * p6 * p8 != 0:
                        continue
                    marks[n, 0] = r
                    marks[n, 1] = c
                    n += 1
            for k in range(n):
                img[marks[k, 0], marks[k, 1]] = 0
            if n > 0:
                changed = True


_DR = np.array([-1, 0, 1, 0, -1, -1, 1, 1], np.int64)  # 4-neighbours first
_DC = np.array([0, 1, 0, -1, -1, 1, 1, -1], np.int64)


@numba.njit(cache=True, nogil=True)
def _trace(img: NDArray[np.uint8]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Polylines of a one-cell skeleton: flat (row, col) points and start offsets.

    Chains run between end points (one branch) and junctions (three or more); junction
    cells end every chain that meets them and are shared; closed loops are traced from any
    cell left over. Along a chain the 4-neighbours are taken before the diagonal ones, so a
    staircase is walked cell by cell.
    """
    rows, cols = img.shape
    img = img.copy()
    img[0, :] = 0  # the walk looks at the eight neighbours: the border takes no part
    img[-1, :] = 0
    img[:, 0] = 0
    img[:, -1] = 0
    # Branches of a cell: the 0 -> 1 transitions around its eight neighbours (the crossing
    # number), not their count: a staircase corner of a thinned line has three neighbours
    # but two branches.
    nb = np.zeros((rows, cols), np.int64)
    ring_r = np.array([-1, -1, 0, 1, 1, 1, 0, -1], np.int64)
    ring_c = np.array([0, 1, 1, 1, 0, -1, -1, -1], np.int64)
    total = 0
    for r in range(1, rows - 1):
        for c in range(1, cols - 1):
            if img[r, c]:
                total += 1
                for k in range(8):
                    a = img[r + ring_r[k], c + ring_c[k]]
                    b = img[r + ring_r[(k + 1) % 8], c + ring_c[(k + 1) % 8]]
                    if a == 0 and b != 0:
                        nb[r, c] += 1
    # Every chain but junction-to-junction steps (not traced) sees a new cell: at most
    # ``total`` chains of at most ``total + 1`` points in all, plus their shared starts.
    pts = np.empty((3 * total + 16, 2), np.int64)
    offs = np.empty(total + 2, np.int64)
    seen = np.zeros((rows, cols), np.uint8)
    n_pts = 0
    n_lines = 0
    for sweep in range(2):
        for r0 in range(1, rows - 1):
            for c0 in range(1, cols - 1):
                if img[r0, c0] == 0:
                    continue
                if sweep == 0 and (nb[r0, c0] == 2 or nb[r0, c0] == 0):
                    continue  # first chains from ends and junctions only
                if sweep == 1 and seen[r0, c0]:
                    continue
                # Start as many chains here as there are unseen non-junction neighbours.
                for k0 in range(8):
                    r1 = r0 + _DR[k0]
                    c1 = c0 + _DC[k0]
                    if img[r1, c1] == 0 or seen[r1, c1]:
                        continue
                    if nb[r1, c1] >= 3 and nb[r0, c0] >= 3:
                        continue
                    offs[n_lines] = n_pts
                    pts[n_pts, 0] = r0
                    pts[n_pts, 1] = c0
                    n_pts += 1
                    if nb[r0, c0] < 3:
                        seen[r0, c0] = 1
                    r, c = r1, c1
                    while True:
                        pts[n_pts, 0] = r
                        pts[n_pts, 1] = c
                        n_pts += 1
                        if nb[r, c] >= 3:
                            break
                        seen[r, c] = 1
                        nxt = -1
                        for k in range(8):
                            rr = r + _DR[k]
                            cc = c + _DC[k]
                            if img[rr, cc] and not seen[rr, cc]:
                                if nb[rr, cc] >= 3 and not (rr == r0 and cc == c0):
                                    nxt = k
                                    break
                                if nxt < 0:
                                    nxt = k
                        if nxt < 0:
                            break
                        r += _DR[nxt]
                        c += _DC[nxt]
                        if r == r0 and c == c0:
                            pts[n_pts, 0] = r
                            pts[n_pts, 1] = c
                            n_pts += 1
                            break
                    n_lines += 1
                if sweep == 1:
                    seen[r0, c0] = 1
    offs[n_lines] = n_pts
    return pts[:n_pts].copy(), offs[: n_lines + 1].copy()


@numba.njit(cache=True, nogil=True)
def _smooth_chains(
    pts: NDArray[np.int64], offs: NDArray[np.int64], half: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`_smooth_line` of every chain of a trace, with segment and chain lengths.

    Returns the smoothed points (the trace's layout), the length of the segment from each
    point to the next of its chain (0 at a chain's last point) and each chain's length.
    """
    n = pts.shape[0]
    out = np.empty((n, 2))
    seg = np.zeros(n)
    length = np.zeros(offs.size - 1)
    for k in range(offs.size - 1):
        a, b = offs[k], offs[k + 1]
        m = b - a
        for i in range(a, b):
            if m < 2 * half + 1 or i == a or i == b - 1:
                out[i, 0] = pts[i, 0]
                out[i, 1] = pts[i, 1]
                continue
            sr = 0.0
            sc = 0.0
            for j in range(i - half, i + half + 1):
                jj = min(max(j, a), b - 1)
                sr += pts[jj, 0]
                sc += pts[jj, 1]
            out[i, 0] = sr / (2 * half + 1)
            out[i, 1] = sc / (2 * half + 1)
        for i in range(a, b - 1):
            seg[i] = math.hypot(out[i + 1, 0] - out[i, 0], out[i + 1, 1] - out[i, 1])
            length[k] += seg[i]
    return out, seg, length


def _smooth_line(rc: NDArray[np.float64], half: int = 2) -> NDArray[np.float64]:
    """A traced chain's vertices averaged over ±``half`` vertices, the ends kept.

    The chain steps cell to cell (4-neighbours first), so its raw length overstates a
    diagonal or curved line by up to √2; the running mean restores the line's own course.
    """
    n = len(rc)
    if n < 2 * half + 1:
        return rc
    pad = np.concatenate([np.repeat(rc[:1], half, 0), rc, np.repeat(rc[-1:], half, 0)])
    k = np.ones(2 * half + 1) / (2 * half + 1)
    out = np.stack([np.convolve(pad[:, i], k, mode="valid") for i in range(2)], axis=1)
    out[0], out[-1] = rc[0], rc[-1]
    return out


def _sample(
    img: NDArray[np.float32], rows: NDArray[np.float64], cols: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Bilinear samples of a grid at fractional (row, col), clamped to the grid."""
    n = int(np.size(rows))
    if n == 0:
        return np.zeros(0)
    width = 1024  # cv2.remap's maps must stay well under 32767 columns
    m = -(-n // width) * width
    mx = np.zeros(m, np.float32)
    my = np.zeros(m, np.float32)
    mx[:n] = np.ravel(cols)
    my[:n] = np.ravel(rows)
    out = cv2.remap(
        img, mx.reshape(-1, width), my.reshape(-1, width), cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )  # fmt: skip
    return np.asarray(out, np.float64).ravel()[:n]


def _to_xy(transform: Affine, rc: NDArray[np.float64]) -> NDArray[np.float64]:
    """(row, col) cell indices to (x, y) of the cell centres."""
    x = transform.c + (rc[:, 1] + 0.5) * transform.a
    y = transform.f + (rc[:, 0] + 0.5) * transform.e
    return np.stack([x, y], axis=1)
