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
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ilp.dem import Dem
from ilp.errors import InputError
from ilp.onboard.science.craters import CraterFits, _disc_share, _find_craters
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


# ------------------------------------------------------------------------------------------
# Results
# ------------------------------------------------------------------------------------------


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
    r_min = 0.5 * min_diameter_cells
    r_max = 0.5 * max_diameter_share * min(z.shape)
    fits = _find_craters(
        z, valid, ridges.crest_any_scale, r_min, r_max, min_completeness, max_rms,
        snr * noise * 0.5, min_depth_ratio, min_template_score,
    )  # fmt: skip
    xy = (
        _to_xy(grid.transform, np.column_stack((fits["row"], fits["col"])))
        if fits.size
        else np.zeros((0, 2))
    )
    craters = CraterFits(
        x_m=xy[:, 0].copy(),
        y_m=xy[:, 1].copy(),
        diameter_m=2.0 * fits["radius_cells"] * res,
        depth_m=fits["depth_m"].copy(),
        rim_height_m=fits["rim_height_m"].copy(),
        rms_m=fits["rms_cells"] * res,
        completeness=fits["completeness"].copy(),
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
