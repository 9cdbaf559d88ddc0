"""The truth science score of a frame: what a science team would want downlinked first.

The simulator knows every landform it drew. :func:`truth_science` turns that knowledge, over
one frame's true ground footprint, into a score in [0, 1]: the reference the on-board richness
(:mod:`ilp.onboard.science`) is calibrated and judged against. It reads the truth only (the
crater catalogue, the channel, ridge and dune-field catalogue and the true heights) and knows
nothing of the on-board features.

The formula, and why
--------------------
The seed paper's science team ranks *primary* landforms first (impact craters, channels,
volcanoes, dunes) and treats altitude as having a "fractal effect": what matters is a
landform's structure relative to the frame, not its absolute size. So every term below is a
share or a count per frame width, dimensionless and independent of the flight height, and
only landforms the on-board DEM could resolve at all are counted (craters at least
``min_crater_cells`` DEM cells across, channels and ridges at least ``min_linear_cells``
cells wide).

Each term saturates, ``s = 1 - exp(-q / q0)``: the first large fresh crater in a frame is
worth much more to the team than the twentieth, and no single kind of landform can buy an
unbounded score. The scales ``q0`` are set from what a frame of that kind looks like to a
geologist, not fitted to anything.

*Craters*, ``q_c``: the area of the resolvable craters whose centres lie in the footprint as a
share of the footprint (``Σ w_i π D_i² / 4 / A``), each weighted by its state. Area (D²)
weighting because a crater's science return (wall stratigraphy, floor deposits, ejecta facies)
grows with the number of resolution cells it covers, and because the size-frequency
distribution gives each √2 diameter bin of a saturated surface about the same area: the
background of small craters present on every frame does not swamp the rare large one. Fresh
craters weigh 1 (unweathered walls, ejecta blankets, the target's layering), degraded ones
0.3 (they date the surface but show little of it), and a central peak doubles a crater's
weight (it uplifts material from depth, the one direct sample of the deep crust). A share is
clipped to the frame (a crater larger than the frame counts as covering it). ``q0`` = 0.15:
a frame whose fresh craters cover 15 % of it scores 0.63 in this term.

*Linear landforms*, ``q_l``: the length of channel and wrinkle-ridge centrelines inside the
footprint divided by the frame's width (√A), i.e. how many times such a landform crosses the
frame. Channels weigh 1 (the record of liquid water, the top priority of Mars science), ridges
0.5 (tectonic context). ``q0`` = 1: one channel crossing the frame scores 0.63.

*Dunes*, ``q_d``: the share of the footprint inside dune-field outlines (active sediment
transport, the present-day climate), weight 0.8; ``q0`` = 0.25.

These combine as a probabilistic OR, ``L = 1 - (1 - s_c)(1 - s_l)(1 - 0.8 s_d)``: each kind of
landform is on its own a reason to downlink the frame, and a frame with several kinds is worth
more than one with a single kind, but less than the sum.

*Relief diversity*: the relief ``r`` (2nd to 98th percentile of the true heights over the
footprint, sampled at about the DEM cell) with ``q0`` = 100 m (over a frame of a few km, a
hundred metres of relief exposes a section of the stratigraphy and separates geomorphic
units), and the spread of slopes ``σ_slope`` (standard deviation of the slope in degrees at the
same cells) with ``q0`` = 5° (a mix of flats and steep walls, rather than one uniform grade).
``T = 0.6 s_r + 0.4 s_σ``.

The score is ``0.65 L + 0.35 T``: landforms first, as the science team asked, the topography
as the context that tells the second-level questions (layering, channel origin) apart.
Everything is deterministic in the terrain (its seed) and the polygon.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path as PolygonPath
from numpy.typing import ArrayLike, NDArray

from ilp import _validate as check
from ilp.errors import InputError
from ilp.sim.craters import Craters
from ilp.sim.terrain import Terrain

__all__ = [
    "SCIENCE_SCALES",
    "TruthScience",
    "compose_score",
    "crater_area_share",
    "crater_term",
    "polygon_area_m2",
    "resolvable_craters",
    "truth_science",
]

#: The saturation scales q0 of the terms (see the module docstring).
SCIENCE_SCALES = {
    "crater_area_share": 0.15,
    "linear_crossings": 1.0,
    "dune_share": 0.25,
    "relief_m": 100.0,
    "slope_std_deg": 5.0,
}

_FRESH_WEIGHT, _DEGRADED_WEIGHT, _PEAK_FACTOR = 1.0, 0.3, 2.0
_CHANNEL_WEIGHT, _RIDGE_WEIGHT, _DUNE_WEIGHT = 1.0, 0.5, 0.8
_W_LANDFORMS, _W_RELIEF, _W_SLOPE_IN_T = 0.65, 0.35, 0.4


@dataclass(frozen=True)
class TruthScience:
    """The truth science score of one footprint and its parts.

    Attributes
    ----------
    score : float
        The science score in [0, 1].
    landforms, topography : float
        ``L`` and ``T`` of the module docstring, each in [0, 1].
    craters, linear, dunes, relief, slope_spread : float
        The saturated terms ``s_c``, ``s_l``, ``s_d``, ``s_r``, ``s_σ`` in [0, 1].
    n_craters : int
        Resolvable craters with their centre in the footprint.
    crater_area_share : float
        ``q_c``: their weighted area as a share of the footprint.
    channel_length_m, ridge_length_m : float
        Centreline lengths inside the footprint.
    dune_share : float
        Share of the footprint inside dune fields.
    relief_m : float
        2nd to 98th percentile of the true heights over the footprint.
    slope_std_deg : float
        Standard deviation of the true slope over the footprint.
    area_m2 : float
        Footprint area.
    """

    score: float
    landforms: float
    topography: float
    craters: float
    linear: float
    dunes: float
    relief: float
    slope_spread: float
    n_craters: int
    crater_area_share: float
    channel_length_m: float
    ridge_length_m: float
    dune_share: float
    relief_m: float
    slope_std_deg: float
    area_m2: float


def _saturate(q: float, q0: float) -> float:
    return float(1.0 - math.exp(-max(q, 0.0) / q0))


def compose_score(craters: float, linear: float, dunes: float, topography: float) -> float:
    """The score from its saturated terms ``s_c``, ``s_l``, ``s_d`` and ``T`` (module docstring):
    ``0.65 (1 - (1 - s_c)(1 - s_l)(1 - 0.8 s_d)) + 0.35 T``, clipped to [0, 1]."""
    landforms = 1.0 - (1.0 - craters) * (1.0 - linear) * (1.0 - _DUNE_WEIGHT * dunes)
    score = _W_LANDFORMS * landforms + _W_RELIEF * topography
    return float(min(max(score, 0.0), 1.0))


def resolvable_craters(
    terrain: Terrain, polygon_xy_m: ArrayLike, resolution_m: float, min_crater_cells: float = 4.0
) -> Craters:
    """The craters :func:`truth_science` counts: centres in the polygon, at least
    ``min_crater_cells`` DEM cells of ``resolution_m`` across."""
    poly = _check_polygon(polygon_xy_m)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    cr = terrain.crater_catalog(bounds, min_diameter_m=min_crater_cells * resolution_m)
    if len(cr) == 0:
        return cr
    return cr.subset(PolygonPath(poly).contains_points(np.column_stack([cr.x_m, cr.y_m])))


def crater_term(
    diameter_m: ArrayLike, fresh: ArrayLike, central_peak: ArrayLike, area_m2: float
) -> float:
    """The saturated crater term ``s_c`` of the craters centred in a footprint (the
    arguments of :func:`crater_area_share`)."""
    return _saturate_crater_share(crater_area_share(diameter_m, fresh, central_peak, area_m2))


def _saturate_crater_share(q: float) -> float:
    return _saturate(q, SCIENCE_SCALES["crater_area_share"])


def crater_area_share(
    diameter_m: ArrayLike, fresh: ArrayLike, central_peak: ArrayLike, area_m2: float
) -> float:
    """``q_c`` of the module docstring: the state-weighted disc area of craters over a footprint.

    Parameters
    ----------
    diameter_m, fresh, central_peak : array_like
        The craters whose centres lie in the footprint: rim diameters, whether each is fresh,
        whether it has a central peak.
    area_m2 : float
        The footprint's area; each disc is clipped to it.

    Returns
    -------
    float
        ``Σ w_i min(π D_i² / 4, A) / A``; ``1 - exp(-q_c / SCIENCE_SCALES["crater_area_share"])``
        is the crater term ``s_c``.
    """
    d = np.asarray(diameter_m, dtype=np.float64)
    w = np.where(np.asarray(fresh, dtype=bool), _FRESH_WEIGHT, _DEGRADED_WEIGHT)
    w = w * np.where(np.asarray(central_peak, dtype=bool), _PEAK_FACTOR, 1.0)
    disc = np.minimum(0.25 * math.pi * d**2, area_m2)
    return float(np.sum(w * disc) / area_m2)


def polygon_area_m2(polygon_xy_m: NDArray[np.float64]) -> float:
    """Area of a simple polygon (N, 2) in metres, by the shoelace formula."""
    x, y = polygon_xy_m[:, 0], polygon_xy_m[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _length_inside(path: PolygonPath, xy: NDArray[np.float64], step_m: float) -> float:
    """Length of a polyline inside a polygon: sub-segments of at most ``step_m`` by midpoint."""
    if xy.shape[0] < 2:
        return 0.0
    seg = np.diff(xy, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    n = np.maximum(np.ceil(seg_len / step_m).astype(np.int64), 1)
    idx = np.repeat(np.arange(seg.shape[0]), n)
    # Fraction of each sub-segment's midpoint along its segment.
    first = np.cumsum(n) - n
    k = np.arange(idx.size) - np.repeat(first, n)
    frac = (k + 0.5) / n[idx]
    mid = xy[idx] + frac[:, None] * seg[idx]
    inside = path.contains_points(mid)
    return float(np.sum((seg_len[idx] / n[idx])[inside]))


def _check_polygon(polygon_xy_m: ArrayLike) -> NDArray[np.float64]:
    """A footprint polygon: at least 3 finite (x, y) vertices."""
    p = check.points("polygon_xy_m", polygon_xy_m, 2)
    if p.shape[0] < 3:
        raise InputError(f"a footprint polygon must have shape (N >= 3, 2), got {p.shape}")
    return p


def truth_science(
    terrain: Terrain,
    polygon_xy_m: ArrayLike,
    *,
    resolution_m: float,
    min_crater_cells: float = 4.0,
    min_linear_cells: float = 2.0,
) -> TruthScience:
    """The truth science score of the ground inside a footprint (module docstring).

    Parameters
    ----------
    terrain : Terrain
        The truth terrain of the flight (as :class:`ilp.sim.world.World` builds it).
    polygon_xy_m : array_like of shape (N, 2)
        The frame's true ground footprint, flight-plane metres (east, north), as in the run
        folder's ``footprints.json``.
    resolution_m : float
        About the on-board DEM cell, metres: sets what is resolvable and the height sampling.
    min_crater_cells : float
        Smallest crater counted, in DEM cells across its rim.
    min_linear_cells : float
        Narrowest channel or ridge counted, in DEM cells.

    Returns
    -------
    TruthScience

    Raises
    ------
    InputError
        If the polygon or the resolution is malformed.

    Examples
    --------
    >>> from ilp.scenario import load_scenario
    >>> from ilp.sim.world import World
    >>> world = World(load_scenario("scenarios/mars-default.yaml"))  # doctest: +SKIP
    >>> square = [(-1000, -1000), (1000, -1000), (1000, 1000), (-1000, 1000)]
    >>> truth_science(world.terrain, square, resolution_m=5.5).score  # doctest: +SKIP
    """
    check.positive("resolution_m", resolution_m)
    poly = _check_polygon(polygon_xy_m)
    area = polygon_area_m2(poly)
    if area <= 0:
        raise InputError("a footprint polygon must enclose an area")
    path = PolygonPath(poly)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    # Craters: centres inside, resolvable, area-weighted by state.
    cr = resolvable_craters(terrain, poly, resolution_m, min_crater_cells)
    n_craters = len(cr)
    crater_share = crater_area_share(cr.diameter_m, cr.fresh, cr.central_peak_m > 0, area)

    # Channels, ridges (length inside) and dune fields (area share).
    feats = terrain.feature_catalog(bounds)
    step = max(resolution_m, 1e-3)
    min_width = min_linear_cells * resolution_m
    channel_len = sum(
        _length_inside(path, c.xy_m, step) for c in feats.channels if c.width_m >= min_width
    )
    ridge_len = sum(
        _length_inside(path, r.xy_m, step) for r in feats.ridges if r.width_m >= min_width
    )

    # Heights at about the DEM cell: the level whose cell is nearest to it.
    level = max(0, round(math.log2(max(resolution_m / terrain.resolution_m, 1.0))))
    win = terrain.window(*bounds, level=level).heights
    xs, ys = win.cell_centers()
    gx, gy = np.meshgrid(xs, ys)
    centres = np.column_stack([gx.ravel(), gy.ravel()])
    mask = path.contains_points(centres).reshape(gx.shape)
    z = win.as_float()
    dune_share = 0.0
    if feats.dune_fields and mask.any():
        in_dunes = np.zeros(int(mask.sum()), dtype=bool)
        for f in feats.dune_fields:
            in_dunes |= PolygonPath(f.outline_xy_m).contains_points(centres[mask.ravel()])
        dune_share = float(in_dunes.mean())
    spacing = float(win.transform.a)
    relief = slope_std = 0.0
    if mask.sum() >= 4:
        vals = z[mask]
        p2, p98 = np.percentile(vals, [2, 98])
        relief = float(p98 - p2)
        gy_, gx_ = np.gradient(z, spacing)
        slope = np.degrees(np.arctan(np.hypot(gx_, gy_)))
        slope_std = float(np.std(slope[mask]))

    s_c = _saturate_crater_share(crater_share)
    crossings = (_CHANNEL_WEIGHT * channel_len + _RIDGE_WEIGHT * ridge_len) / math.sqrt(area)
    s_l = _saturate(crossings, SCIENCE_SCALES["linear_crossings"])
    s_d = _saturate(dune_share, SCIENCE_SCALES["dune_share"])
    s_r = _saturate(relief, SCIENCE_SCALES["relief_m"])
    s_s = _saturate(slope_std, SCIENCE_SCALES["slope_std_deg"])
    landforms = 1.0 - (1.0 - s_c) * (1.0 - s_l) * (1.0 - _DUNE_WEIGHT * s_d)
    topography = (1.0 - _W_SLOPE_IN_T) * s_r + _W_SLOPE_IN_T * s_s
    return TruthScience(
        score=compose_score(s_c, s_l, s_d, topography),
        landforms=float(landforms),
        topography=float(topography),
        craters=s_c,
        linear=s_l,
        dunes=s_d,
        relief=s_r,
        slope_spread=s_s,
        n_craters=n_craters,
        crater_area_share=crater_share,
        channel_length_m=float(channel_len),
        ridge_length_m=float(ridge_len),
        dune_share=dune_share,
        relief_m=relief,
        slope_std_deg=slope_std,
        area_m2=area,
    )
