"""The deeper levels of the science assessment, and the segments level that joins the cells.

Three levels, each scheduled on its own by the time model (:data:`FULL_LEVELS`), each in its
module and returning a frozen result with a ``features`` dict (NaN where a figure cannot be
computed) and its geometry:

``ridges`` (:func:`ilp.onboard.science.ridges.extract_ridges`)
    Crest lines (crater rims, scarps, wrinkle ridges) by Steger's line criterion on the Hessian
    of the smoothed heights, thinned and traced into polylines, each with its length and
    prominence (:data:`~ilp.onboard.science.ridges.RIDGE_FEATURES`).
``segments`` (:func:`segment`, here)
    Joins the cells by their spatial relations: crater rims fitted as circles to the ridges'
    crest cells (:mod:`ilp.onboard.science.craters`) and channels, valley cells of elongated
    connected shape traced along their axis (:mod:`ilp.onboard.science.channels`), with the
    features :data:`SEGMENT_FEATURES`.
``texture`` (:func:`ilp.onboard.science.texture.image_texture`)
    Statistics of the frame's image normalised by its significant bits
    (:data:`~ilp.onboard.science.texture.TEXTURE_FEATURES`).

The ridges and the channels share their line operations (:mod:`ilp.onboard.science.lines`:
line cells, thinning, tracing, chain smoothing). :func:`segment` checks its inputs, finds the
craters, then the channels outside their rims, and measures both. Everything works on the
grid's cells (rows, cols) and reports in map units through the DEM's transform (x east,
y north, metres for the on-board mosaic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ilp import _validate as check
from ilp.dem import Dem
from ilp.errors import InputError
from ilp.onboard.science.channels import Channels, _channels
from ilp.onboard.science.craters import CraterFits, _disc_share, _find_craters
from ilp.onboard.science.lines import _to_xy
from ilp.onboard.science.ridges import Ridges, _check_dem, _grid

__all__ = ["FULL_LEVELS", "SEGMENT_FEATURES", "Segmentation", "segment"]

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
    check.in_range("min_completeness", min_completeness, 0, 1, low_open=True)
    check.in_range("min_template_score", min_template_score, 0, 1, low_open=True)
    min_diameter_cells = check.positive("min_diameter_cells", min_diameter_cells)
    max_diameter_share = check.positive("max_diameter_share", max_diameter_share)
    channel_sigma_cells = check.positive("channel_sigma_cells", channel_sigma_cells)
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
    no_craters = CraterFits(
        x_m=np.zeros(0),
        y_m=np.zeros(0),
        diameter_m=np.zeros(0),
        depth_m=np.zeros(0),
        rim_height_m=np.zeros(0),
        rms_m=np.zeros(0),
        completeness=np.zeros(0),
    )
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
