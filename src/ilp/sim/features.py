"""Channels, wrinkle ridges and dune fields of the synthetic Mars terrain.

Each kind of feature is placed by a Poisson process on its own square grid (cell size about
the feature's length), seeded per grid cell from the scenario seed, so a feature is the same
whatever window asks for it. Geometry is generated in numpy per cell (a few features per
100 km), rendered into height and albedo grids by numba kernels.

Shapes and the figures behind them:

* **Channels** follow a *sine-generated curve*, the direction of the centreline varying as
  ``θ(s) = ω sin(2π s / M)`` along the path (Langbein & Leopold 1966, USGS Prof. Paper 422-H),
  with meander wavelength M ≈ 11 channel widths (Leopold & Wolman 1960, GSA Bull. 71: M ≈
  10-14 w) plus a slow random wander of the valley axis. Cross-sections are U (parabolic,
  outflow-channel like) or V (fluvial valley); the depth tapers over the first and last 10 %.
  Floors are a little darker (sand).
* **Wrinkle ridges** are a broad low arch with a narrower, asymmetric crest on it, one flank
  steeper than the other (after the profiles of Watters 1988, JGR 93, 10236), gently sinuous,
  their height tapering toward the ends and modulated along strike.
* **Dune fields** are patchy lobate outlines filled with transverse dunes: crests normal to the
  wind, a gentle stoss slope and a slip face at the angle of repose (~30°, Bagnold 1941) on the
  lee side, crest lines wavy at ~4 wavelengths; the sand is dark basaltic sand, so the field
  darkens the albedo (e.g. dark intracrater dune fields, Hayward et al. 2007, JGR 112).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numpy.typing import NDArray

from ilp.scenario import ChannelSpec, DuneSpec, RidgeSpec

__all__ = [
    "Channel",
    "DuneField",
    "FeatureField",
    "Features",
    "Ridge",
    "render_dune_field",
    "render_polyline",
]

#: Offset that keeps grid indices non-negative inside a SeedSequence.
_INDEX_OFFSET = 1 << 40
_STREAM_CHANNEL, _STREAM_RIDGE, _STREAM_DUNE = 101, 102, 103
_KIND_CHANNEL_U, _KIND_CHANNEL_V, _KIND_RIDGE = 0, 1, 2
_TAN_REPOSE = math.tan(math.radians(30.0))


@dataclass(frozen=True)
class Channel:
    """A sinuous channel: centreline vertices (n, 2) in world metres and its cross-section."""

    xy_m: NDArray[np.float64]
    width_m: float
    depth_m: float
    profile: str  # "U" or "V"


@dataclass(frozen=True)
class Ridge:
    """A wrinkle ridge: crest-line vertices (n, 2), width, height, side of the steep flank."""

    xy_m: NDArray[np.float64]
    width_m: float
    height_m: float
    steep_side: int  # +1: the steep flank is to the left of the direction of the vertices


@dataclass(frozen=True)
class DuneField:
    """A dune field: its outline (n, 2) in world metres and the dunes' parameters."""

    outline_xy_m: NDArray[np.float64]
    center_m: tuple[float, float]
    radius_m: float
    harmonics: NDArray[np.float64]  # (3, 2): amplitude and phase of the 2nd, 3rd, 5th
    wavelength_m: float
    height_m: float
    toward_deg: float
    patch: NDArray[np.float64]  # (8, 8) patchiness lattice over the field's bounding square
    crest_phase: float


@dataclass(frozen=True)
class Features:
    """Feature catalogue of an area: the truth for science scoring."""

    channels: list[Channel] = field(default_factory=list)
    ridges: list[Ridge] = field(default_factory=list)
    dune_fields: list[DuneField] = field(default_factory=list)


def _rng(seed: int, stream: int, gi: int, gj: int) -> np.random.Generator:
    ss = np.random.SeedSequence([seed, stream, gi + _INDEX_OFFSET, gj + _INDEX_OFFSET])
    return np.random.default_rng(ss)


def _sine_generated_path(
    rng: np.random.Generator,
    start: NDArray[np.float64],
    length: float,
    step: float,
    omega: float,
    meander: float,
    wander_rad: float,
) -> NDArray[np.float64]:
    """Vertices of a path whose direction is a sine-generated curve plus a slow wander."""
    n = max(math.ceil(length / step), 2)
    s = np.linspace(0.0, length, n + 1)
    theta = rng.uniform(0.0, 2.0 * math.pi) + omega * np.sin(
        2.0 * math.pi * s / meander + rng.uniform(0.0, 2.0 * math.pi)
    )
    for _ in range(3):
        wavelength = length / rng.uniform(0.7, 3.0)
        theta = theta + wander_rad * rng.uniform(0.3, 1.0) * np.sin(
            2.0 * math.pi * s / wavelength + rng.uniform(0.0, 2.0 * math.pi)
        )
    ds = np.diff(s)
    mid = 0.5 * (theta[1:] + theta[:-1])
    xy = np.empty((n + 1, 2))
    xy[0] = start
    xy[1:, 0] = start[0] + np.cumsum(ds * np.cos(mid))
    xy[1:, 1] = start[1] + np.cumsum(ds * np.sin(mid))
    return xy


class FeatureField:
    """The channels, ridges and dune fields of one terrain, generated lazily per grid cell.

    Parameters
    ----------
    channels, ridges, dunes : ChannelSpec, RidgeSpec, DuneSpec
        What to draw (densities per 10⁴ km² of Mars, sizes in Mars metres).
    seed : int
        The terrain seed.
    length_scale : float
        World length per Mars length.
    dunes_only_below_m : float, optional
        Draw only dune fields (no channels or ridges), and only if their wavelength is below
        this (used over a real DEM, which already holds the larger relief).
    """

    def __init__(
        self,
        channels: ChannelSpec,
        ridges: RidgeSpec,
        dunes: DuneSpec,
        seed: int,
        length_scale: float,
        dunes_only_below_m: float | None = None,
    ) -> None:
        self.seed = int(seed)
        self.scale = float(length_scale)
        self.spec_c, self.spec_r, self.spec_d = channels, ridges, dunes
        ls = self.scale
        area_1e4km2 = 1.0e10 * ls * ls
        self.on_c = channels.enabled and channels.density_per_1e4_km2 > 0
        self.on_r = ridges.enabled and ridges.density_per_1e4_km2 > 0
        self.on_d = dunes.enabled and dunes.density_per_1e4_km2 > 0
        if dunes_only_below_m is not None:
            self.on_c = self.on_r = False
            self.on_d = self.on_d and dunes.wavelength_m * ls < dunes_only_below_m
        # Grid cells about one feature length across; reach: how far a feature can extend
        # from its start (channels, ridges) or centre (dune fields).
        self.cell_c = 1.5 * channels.length_m * ls
        self.cell_r = 1.5 * ridges.length_m * ls
        self.cell_d = 3.0 * dunes.field_size_m * ls
        self.lam_c = channels.density_per_1e4_km2 * self.cell_c**2 / area_1e4km2
        self.lam_r = ridges.density_per_1e4_km2 * self.cell_r**2 / area_1e4km2
        self.lam_d = dunes.density_per_1e4_km2 * self.cell_d**2 / area_1e4km2
        self.reach_c = 1.5 * channels.length_m * ls + channels.width_m * ls
        self.reach_r = 1.5 * ridges.length_m * ls + ridges.width_m * ls
        # Outline radius: half the size, x1.3 at most, x(1 + 0.3 + 0.2 + 0.1) lobes.
        self.reach_d = 0.5 * 1.3 * 1.6 * dunes.field_size_m * ls
        self._cache: OrderedDict[tuple[int, int, int], list[object]] = OrderedDict()

    @property
    def enabled(self) -> bool:
        """True if any kind of feature is drawn."""
        return self.on_c or self.on_r or self.on_d

    # Generation ----------------------------------------------------------------------------

    def _cell(self, stream: int, gi: int, gj: int) -> list[object]:
        key = (stream, gi, gj)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        rng = _rng(self.seed, stream, gi, gj)
        if stream == _STREAM_CHANNEL:
            out: list[object] = [self._channel(rng, gi, gj) for _ in range(rng.poisson(self.lam_c))]
        elif stream == _STREAM_RIDGE:
            out = [self._ridge(rng, gi, gj) for _ in range(rng.poisson(self.lam_r))]
        else:
            out = [self._dune_field(rng, gi, gj) for _ in range(rng.poisson(self.lam_d))]
        self._cache[key] = out
        if len(self._cache) > 4096:
            self._cache.popitem(last=False)
        return out

    def _channel(self, rng: np.random.Generator, gi: int, gj: int) -> Channel:
        ls, spec = self.scale, self.spec_c
        start = (np.array([gi, gj]) + rng.uniform(0.0, 1.0, 2)) * self.cell_c
        width = spec.width_m * ls * rng.uniform(0.7, 1.3)
        depth = spec.depth_m * ls * rng.uniform(0.7, 1.3)
        length = spec.length_m * ls * rng.uniform(0.6, 1.4)
        meander = 11.0 * width * rng.uniform(0.8, 1.25)
        step = min(0.5 * width, meander / 12.0)
        xy = _sine_generated_path(rng, start, length, step, rng.uniform(0.3, 1.1), meander, 0.35)
        profile = "U" if rng.uniform() < 0.5 else "V"
        return Channel(xy, float(width), float(depth), profile)

    def _ridge(self, rng: np.random.Generator, gi: int, gj: int) -> Ridge:
        ls, spec = self.scale, self.spec_r
        start = (np.array([gi, gj]) + rng.uniform(0.0, 1.0, 2)) * self.cell_r
        width = spec.width_m * ls * rng.uniform(0.7, 1.3)
        height = spec.height_m * ls * rng.uniform(0.6, 1.4)
        length = spec.length_m * ls * rng.uniform(0.6, 1.4)
        meander = width * rng.uniform(6.0, 12.0)
        xy = _sine_generated_path(
            rng, start, length, width / 3.0, rng.uniform(0.05, 0.25), meander, 0.15
        )
        side = 1 if rng.uniform() < 0.5 else -1
        return Ridge(xy, float(width), float(height), side)

    def _dune_field(self, rng: np.random.Generator, gi: int, gj: int) -> DuneField:
        ls, spec = self.scale, self.spec_d
        center = (np.array([gi, gj]) + rng.uniform(0.0, 1.0, 2)) * self.cell_d
        radius = 0.5 * spec.field_size_m * ls * rng.uniform(0.7, 1.3)
        harmonics = np.column_stack(
            [rng.uniform(0.0, [0.3, 0.2, 0.1]), rng.uniform(0.0, 2.0 * math.pi, 3)]
        )
        toward = spec.toward_deg + rng.normal(0.0, 10.0)
        theta = np.linspace(0.0, 2.0 * math.pi, 97)
        rr = radius * _outline_factor(np.cos(theta), np.sin(theta), harmonics)
        outline = np.column_stack([center[0] + rr * np.cos(theta), center[1] + rr * np.sin(theta)])
        return DuneField(
            outline_xy_m=outline,
            center_m=(float(center[0]), float(center[1])),
            radius_m=float(radius),
            harmonics=harmonics,
            wavelength_m=float(spec.wavelength_m * ls * rng.uniform(0.85, 1.15)),
            height_m=float(spec.height_m * ls * rng.uniform(0.7, 1.3)),
            toward_deg=float(toward),
            patch=rng.uniform(0.0, 1.0, (8, 8)),
            crest_phase=float(rng.uniform(0.0, 1.0)),
        )

    def _near(
        self, stream: int, cell: float, reach: float, bounds: tuple[float, float, float, float]
    ) -> list[object]:
        x0, y0, x1, y1 = bounds
        gi0, gi1 = math.floor((x0 - reach) / cell), math.floor((x1 + reach) / cell)
        gj0, gj1 = math.floor((y0 - reach) / cell), math.floor((y1 + reach) / cell)
        out: list[object] = []
        for gj in range(gj0, gj1 + 1):
            for gi in range(gi0, gi1 + 1):
                out.extend(self._cell(stream, gi, gj))
        return out

    def catalog(self, bounds: tuple[float, float, float, float]) -> Features:
        """Features whose extent meets a rectangle (world metres), in the global order."""

        def meets(xy: NDArray[np.float64], pad: float) -> bool:
            lo, hi = xy.min(axis=0) - pad, xy.max(axis=0) + pad
            return not (
                hi[0] < bounds[0] or lo[0] > bounds[2] or hi[1] < bounds[1] or lo[1] > bounds[3]
            )

        channels: list[Channel] = []
        ridges: list[Ridge] = []
        dunes: list[DuneField] = []
        if self.on_c:
            for f in self._near(_STREAM_CHANNEL, self.cell_c, self.reach_c, bounds):
                assert isinstance(f, Channel)
                if meets(f.xy_m, f.width_m):
                    channels.append(f)
        if self.on_r:
            for f in self._near(_STREAM_RIDGE, self.cell_r, self.reach_r, bounds):
                assert isinstance(f, Ridge)
                if meets(f.xy_m, f.width_m):
                    ridges.append(f)
        if self.on_d:
            for f in self._near(_STREAM_DUNE, self.cell_d, self.reach_d, bounds):
                assert isinstance(f, DuneField)
                if meets(f.outline_xy_m, 0.0):
                    dunes.append(f)
        return Features(channels, ridges, dunes)

    # Rendering -----------------------------------------------------------------------------

    def render(
        self,
        heights: NDArray[np.float64],
        albedo: NDArray[np.float64],
        i0: int,
        j0: int,
        spacing: float,
        albedo_mean: float,
    ) -> None:
        """Add the features meeting a grid (see :func:`render_polyline` for the layout)."""
        nj, ni = heights.shape
        bounds = (i0 * spacing, j0 * spacing, (i0 + ni) * spacing, (j0 + nj) * spacing)
        feats = self.catalog(bounds)
        for c in feats.channels:
            kind = _KIND_CHANNEL_U if c.profile == "U" else _KIND_CHANNEL_V
            render_polyline(
                heights, albedo, i0, j0, spacing, c.xy_m, 0.5 * c.width_m, c.depth_m, kind, 1,
                -0.15 * albedo_mean,
            )  # fmt: skip
        for r in feats.ridges:
            render_polyline(
                heights, albedo, i0, j0, spacing, r.xy_m, 0.5 * r.width_m, r.height_m,
                _KIND_RIDGE, r.steep_side, 0.0,
            )  # fmt: skip
        for d in feats.dune_fields:
            a = math.radians(d.toward_deg)
            render_dune_field(
                heights, albedo, i0, j0, spacing, d.center_m[0], d.center_m[1], d.radius_m,
                d.harmonics, d.patch, math.sin(a), math.cos(a), d.wavelength_m, d.height_m,
                d.crest_phase, 0.55 * albedo_mean,
            )  # fmt: skip


def _outline_factor(
    c: NDArray[np.float64], s: NDArray[np.float64], harmonics: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Lobate outline radius factor 1 + Σ a_n cos(n θ - φ_n) for n = 2, 3, 5."""
    out = np.ones_like(c)
    theta = np.arctan2(s, c)
    for (amp, phase), n in zip(harmonics, (2, 3, 5), strict=True):
        out = out + amp * np.cos(n * theta - phase)
    return out


@njit(cache=True, nogil=True)
def render_polyline(
    heights: NDArray[np.float64],
    albedo: NDArray[np.float64],
    i0: int,
    j0: int,
    spacing: float,
    xy: NDArray[np.float64],
    half_width: float,
    amplitude: float,
    kind: int,
    side: int,
    albedo_delta: float,
) -> None:
    """Add a channel (kind 0 U, 1 V: carved) or a wrinkle ridge (kind 2: raised) in place.

    Parameters
    ----------
    heights, albedo : ndarray of shape (nj, ni)
        Grids of global cells i0.. (east), j0.. (north; row 0 is the south), centred at
        ((i + 0.5) spacing, (j + 0.5) spacing).
    xy : ndarray of shape (n, 2)
        Centreline vertices, metres.
    half_width, amplitude : float
        Half the width and the depth (channels) or height (ridges), metres.
    side : int
        Ridges: +1 puts the steep flank to the left of the vertex direction, -1 to the right.
    albedo_delta : float
        Albedo change at the centreline (channels), falling off across the section.
    """
    nj, ni = heights.shape
    n = xy.shape[0]
    # Bounding box of the feature on this grid.
    xmin = xy[:, 0].min() - half_width
    xmax = xy[:, 0].max() + half_width
    ymin = xy[:, 1].min() - half_width
    ymax = xy[:, 1].max() + half_width
    ia = max(math.floor(xmin / spacing - 0.5) + 1 - i0, 0)
    ib = min(math.floor(xmax / spacing - 0.5) + 1 - i0, ni)
    ja = max(math.floor(ymin / spacing - 0.5) + 1 - j0, 0)
    jb = min(math.floor(ymax / spacing - 0.5) + 1 - j0, nj)
    if ia >= ib or ja >= jb:
        return
    w, h = ib - ia, jb - ja
    best = np.full((h, w), np.inf)
    along = np.zeros((h, w))
    signed = np.zeros((h, w))
    s0 = 0.0
    total = 0.0
    for k in range(n - 1):
        total += math.hypot(xy[k + 1, 0] - xy[k, 0], xy[k + 1, 1] - xy[k, 1])
    for k in range(n - 1):
        ax, ay = xy[k, 0], xy[k, 1]
        ex, ey = xy[k + 1, 0] - ax, xy[k + 1, 1] - ay
        seg = math.hypot(ex, ey)
        if seg <= 0.0:
            continue
        ux, uy = ex / seg, ey / seg
        sxa = max(math.floor((min(ax, ax + ex) - half_width) / spacing - 0.5) + 1 - i0, ia)
        sxb = min(math.floor((max(ax, ax + ex) + half_width) / spacing - 0.5) + 1 - i0, ib)
        sya = max(math.floor((min(ay, ay + ey) - half_width) / spacing - 0.5) + 1 - j0, ja)
        syb = min(math.floor((max(ay, ay + ey) + half_width) / spacing - 0.5) + 1 - j0, jb)
        for jj in range(sya, syb):
            py = (j0 + jj + 0.5) * spacing - ay
            for ii in range(sxa, sxb):
                px = (i0 + ii + 0.5) * spacing - ax
                t = px * ux + py * uy
                tc = min(max(t, 0.0), seg)
                dx = px - tc * ux
                dy = py - tc * uy
                d = math.sqrt(dx * dx + dy * dy)
                if d < best[jj - ja, ii - ia]:
                    best[jj - ja, ii - ia] = d
                    along[jj - ja, ii - ia] = s0 + tc
                    # Left of the direction of travel is positive.
                    signed[jj - ja, ii - ia] = d if (ux * py - uy * px) >= 0.0 else -d
        s0 += seg
    end = 0.1 * total
    for jj in range(h):
        for ii in range(w):
            d = best[jj, ii]
            if d >= half_width:
                continue
            u = d / half_width
            s = along[jj, ii]
            taper = min(1.0, s / end, (total - s) / end)
            if taper <= 0.0:
                continue
            taper = math.sqrt(taper)
            if kind == 0:  # U: parabolic section
                z = -amplitude * (1.0 - u * u)
            elif kind == 1:  # V: straight walls, slightly rounded thalweg
                z = -amplitude * (1.0 - math.sqrt(u * u + 0.0025)) / (1.0 - 0.05)
                z = min(z, 0.0)
            else:  # wrinkle ridge: broad arch + asymmetric crest
                v = signed[jj, ii] / half_width * side
                z = 0.45 * amplitude * 0.5 * (1.0 + math.cos(math.pi * v))
                q = v - 0.2
                q = q / 0.15 if q > 0.0 else q / 0.45  # steep flank on the positive side
                if abs(q) < 1.0:
                    c = 1.0 - q * q
                    z += 0.55 * amplitude * c * c
                # Along strike: a slow modulation of the height.
                z *= 0.8 + 0.2 * math.cos(2.0 * math.pi * s / (20.0 * half_width))
            heights[ja + jj, ia + ii] += z * taper
            if albedo_delta != 0.0:
                albedo[ja + jj, ia + ii] += albedo_delta * (1.0 - u * u) * taper


@njit(cache=True, nogil=True)
def _smooth01(t: float) -> float:
    if t <= 0.0:
        return 0.0
    if t >= 1.0:
        return 1.0
    return t * t * (3.0 - 2.0 * t)


@njit(cache=True, nogil=True)
def render_dune_field(
    heights: NDArray[np.float64],
    albedo: NDArray[np.float64],
    i0: int,
    j0: int,
    spacing: float,
    cx: float,
    cy: float,
    radius: float,
    harmonics: NDArray[np.float64],
    patch: NDArray[np.float64],
    wind_e: float,
    wind_n: float,
    wavelength: float,
    height: float,
    crest_phase: float,
    sand_albedo: float,
) -> None:
    """Add a transverse dune field in place (grid layout as in :func:`render_polyline`).

    ``wind_e, wind_n`` is the unit vector the wind blows toward: crests are normal to it, the
    slip face on its downwind side.
    """
    nj, ni = heights.shape
    amp_sum = harmonics[0, 0] + harmonics[1, 0] + harmonics[2, 0]
    r_max = radius * (1.0 + amp_sum)
    ia = max(math.floor((cx - r_max) / spacing - 0.5) + 1 - i0, 0)
    ib = min(math.floor((cx + r_max) / spacing - 0.5) + 1 - i0, ni)
    ja = max(math.floor((cy - r_max) / spacing - 0.5) + 1 - j0, 0)
    jb = min(math.floor((cy + r_max) / spacing - 0.5) + 1 - j0, nj)
    # Stoss share of a wavelength: the lee drops the dune height at the angle of repose.
    lee = min(max(height / _TAN_REPOSE / wavelength, 0.05), 0.5)
    stoss = 1.0 - lee
    a2, p2 = harmonics[0, 0], harmonics[0, 1]
    a3, p3 = harmonics[1, 0], harmonics[1, 1]
    a5, p5 = harmonics[2, 0], harmonics[2, 1]
    c2, s2 = math.cos(p2), math.sin(p2)
    c3, s3 = math.cos(p3), math.sin(p3)
    c5, s5 = math.cos(p5), math.sin(p5)
    npatch = patch.shape[0]
    for jj in range(ja, jb):
        dy = (j0 + jj + 0.5) * spacing - cy
        for ii in range(ia, ib):
            dx = (i0 + ii + 0.5) * spacing - cx
            r = math.sqrt(dx * dx + dy * dy)
            if r >= r_max:
                continue
            if r > 0.0:
                ct, st = dx / r, dy / r
            else:
                ct, st = 1.0, 0.0
            # cos(nθ), sin(nθ) by the multiple-angle recurrences (no atan2 per cell).
            cos2, sin2 = ct * ct - st * st, 2.0 * st * ct
            cos3, sin3 = cos2 * ct - sin2 * st, sin2 * ct + cos2 * st
            cos5, sin5 = cos3 * cos2 - sin3 * sin2, sin3 * cos2 + cos3 * sin2
            edge = radius * (
                1.0
                + a2 * (cos2 * c2 + sin2 * s2)
                + a3 * (cos3 * c3 + sin3 * s3)
                + a5 * (cos5 * c5 + sin5 * s5)
            )
            m = _smooth01((edge - r) / (0.25 * radius))
            if m <= 0.0:
                continue
            # Patchiness: bilinear lattice over the field's bounding square.
            pu = (dx / r_max * 0.5 + 0.5) * (npatch - 1)
            pv = (dy / r_max * 0.5 + 0.5) * (npatch - 1)
            iu = min(max(int(pu), 0), npatch - 2)
            iv = min(max(int(pv), 0), npatch - 2)
            fu, fv = pu - iu, pv - iv
            p = (
                patch[iv, iu] * (1 - fu) * (1 - fv)
                + patch[iv, iu + 1] * fu * (1 - fv)
                + patch[iv + 1, iu] * (1 - fu) * fv
                + patch[iv + 1, iu + 1] * fu * fv
            )
            cover = m * _smooth01((p - 0.3) / 0.3)
            if cover <= 0.0:
                continue
            a = dx * wind_e + dy * wind_n
            c = -dx * wind_n + dy * wind_e
            # Wavy crest lines, ~4 wavelengths between bends.
            wave = math.sin(2.0 * math.pi * (c / (4.0 * wavelength) + crest_phase))
            phase = a / wavelength + 0.15 * wave
            f = phase - math.floor(phase)
            if f < stoss:
                z = _smooth01(f / stoss)
            else:
                z = 1.0 - (f - stoss) / lee
            # Dunes shrink toward the patchy edges; a thin sand sheet lies under them.
            heights[jj, ii] += height * (math.sqrt(cover) * z + 0.1 * cover)
            albedo[jj, ii] += (sand_albedo - albedo[jj, ii]) * cover
