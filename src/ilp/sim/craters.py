"""Impact craters of the synthetic Mars terrain: production laws, placement, morphometry.

Everything here is deterministic in the scenario seed and in *global* coordinates, so that any
window of the terrain sees the same craters whatever the order and size of the requests:

* Diameters are binned in the standard √2 bins of crater counting (Hartmann's incremental
  plots): bin ``b`` spans ``[D_ref 2^(b/2), D_ref 2^((b+1)/2))`` with ``D_ref`` the smallest
  crater of the truth grid. A terrain level ``k`` (grid spacing ``res 2^k``) keeps bins
  ``b >= 2k``, so coarser levels see exactly the larger craters of the truth.
* Each bin has its own square placement grid (cell size ``G_b``); the number of craters in a
  cell is Poisson with mean ``n_b G_b²`` (``n_b``: the bin's areal density), drawn, like every
  crater's position, size and state, from an integer hash of (seed, bin, cell, index).

Laws and figures (D in km, densities per km², on Mars; a scaled terrain uses ``D / scale``):

* **Hartmann (2005)** isochrons: the 1 Gyr isochron in √2 bins from 3.9 m to 724 km
  (Hartmann W.K., *Martian cratering 8: Isochron refinement and the chronology of Mars*,
  Icarus 174, 294-320, 2005; tabulated values as distributed with G. Michael's Craterstats,
  file ``config/functions.txt``), scaled in time with the chronology fit of Michael (2013,
  Icarus 226, 885-890): ``N(1 km) = 3.79e-14 (exp(6.93 T) - 1) + 5.84e-4 T``.
* **Neukum–Ivanov**: Ivanov (2001, *Mars/Moon cratering rate ratio estimates*, Space Sci. Rev.
  96, 87-104) production polynomial ``log10 N(>D) = Σ a_n (log10 D)^n`` (n = 0..11, valid
  0.015-362 km, power-law extrapolated beyond), with Ivanov's chronology
  ``N(1 km) = 2.68e-14 (exp(6.93 T) - 1) + 4.13e-4 T`` (Hartmann & Neukum 2001 form).
* **Saturation**: densities are capped at ``saturation_fraction`` of geometric saturation,
  ``N(>D) = 1.54 D^-2`` (Gault 1970, as quoted in Melosh 1989, *Impact Cratering*, ch. 10).
  For scale: Hartmann's (1984) empirical saturation equilibrium, ``log N_inc = -1.14 - 1.83
  log D`` per √2 bin, is ~9 % of it at 1 km.
* **Morphometry** of fresh craters: simple craters ``d = min(0.2 D, 0.21 D^0.81)`` (Pike 1974,
  GRL 1, 291: d ≈ 0.2 D for small fresh craters; Garvin, Sakimoto & Frawley 2003, 6th Int.
  Conf. on Mars, #3277, MOLA fit for Mars), rim height ``h = min(0.036 D^1.014, 0.04 D^0.31)``
  (Pike 1977 for small craters; Garvin et al. 2003 for km-scale Mars craters); complex craters
  beyond the simple-to-complex transition at 7 km (Garvin et al. 2003; Garvin & Frawley 1998,
  GRL 25, 4405, found 8 ± 0.5 km) have ``d = 0.36 D^0.49`` and ``h = 0.02 D^0.84`` (Garvin et
  al. 2003), a flat floor of 0.4 D and a central peak of base 0.22 D (Pike 1977) and height
  ~0.4 d (a model choice). The Garvin coefficients were taken from memory of the abstract and
  should be checked against it; the 1998 fit gives d = 0.14 D^0.90 (simple), 0.25 D^0.49
  (complex).
* **Ejecta**: thickness ``t(r) = 0.14 R^0.74 (r/R)^-3`` metres with R in metres (McGetchin,
  Settle & Head 1973, EPSL 20, 226), tapered to zero at 2.5 R; the rest of the rim height
  is structural uplift, decaying as ``(r/R)^-6``.
* Degraded craters keep 25-65 % of the fresh depth and 15-55 % of the rim, with rounded
  (zero-slope) rims and infilled floors (``2ρ² - ρ⁴``) and no ejecta (model choice, after the
  morphologic degradation sequences of e.g. Craddock & Maxwell 1993).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np
from numba import njit
from numpy.typing import NDArray

from ilp.errors import InputError

__all__ = [
    "COMPLEX_TRANSITION_KM",
    "CraterBins",
    "Craters",
    "catalog",
    "chronology_n1_km2",
    "crater_bins",
    "cumulative_density_km2",
    "enumerate_craters",
    "geometric_saturation_km2",
    "hash_gauss",
    "hash_uniform",
    "lattice_hash",
    "lattice_key",
    "mix64",
    "morphometry",
    "profile",
    "render_craters",
    "render_table",
]

Law = Literal["hartmann2005", "neukum_ivanov"]
ArrayLikeF = float | NDArray[np.float64]

# --------------------------------------------------------------------------------------------
# Integer hashing of global lattice coordinates (shared by the whole terrain synthesis)
# --------------------------------------------------------------------------------------------

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_KI = np.uint64(0xD6E8FEB86659FD93)
_KJ = np.uint64(0xCA5A826395121157)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_MASK16 = np.uint64(0xFFFF)
_S16 = np.uint64(16)
_S32 = np.uint64(32)
_S48 = np.uint64(48)
# sqrt(3) / 65536: four 16-bit uniforms summed have variance 4/12 in units of 65536.
_GAUSS_SCALE = math.sqrt(3.0) / 65536.0
_GAUSS_MEAN = 2.0 * 65535.0


@njit(cache=True, nogil=True)
def mix64(z: np.uint64) -> np.uint64:
    """The splitmix64 finaliser: a bijective, well-avalanched 64-bit mix."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True, nogil=True)
def lattice_key(seed: int, stream: int, level: int) -> np.uint64:
    """The hash key of one (seed, stream, level) lattice."""
    k = mix64(np.uint64(seed) + _GOLDEN)
    k = mix64(k ^ (np.uint64(stream) * _KI))
    return mix64(k ^ (np.uint64(level) * _KJ + _GOLDEN))


@njit(cache=True, nogil=True)
def lattice_hash(key: np.uint64, i: int, j: int) -> np.uint64:
    """64 random bits of global lattice node (i, j) under ``key`` (any signed indices)."""
    return mix64(key + np.uint64(i) * _GOLDEN + np.uint64(j) * _KI)


@njit(cache=True, nogil=True)
def hash_gauss(h: np.uint64) -> float:
    """An approximately standard-normal number from 64 random bits.

    The sum of four 16-bit uniforms (Irwin–Hall, excess kurtosis -0.3, tails cut at ±3.46):
    one hash per value instead of Box–Muller's logarithm and cosine.
    """
    s = (h & _MASK16) + ((h >> _S16) & _MASK16) + ((h >> _S32) & _MASK16) + (h >> _S48)
    return (float(s) - _GAUSS_MEAN) * _GAUSS_SCALE


@njit(cache=True, nogil=True)
def hash_uniform(h: np.uint64) -> float:
    """A uniform number in [0, 1) from the top 53 of 64 random bits."""
    return float(h >> _S11) * (1.0 / 9007199254740992.0)


# --------------------------------------------------------------------------------------------
# Production laws
# --------------------------------------------------------------------------------------------

#: Hartmann (2005) 1 Gyr isochron, craters per km² per √2 bin; bin i starts at 2^((i-16)/2) km.
_HARTMANN2005_H = np.array(
    [
        4.04e3, 2.33e3, 1.14e3, 4.58e2, 1.91e2, 6.66e1, 2.40e1, 9.44e0, 3.30e0, 1.22e0,
        4.37e-1, 1.47e-1, 4.70e-2, 1.38e-2, 4.02e-3, 1.15e-3, 3.08e-4, 1.28e-4, 6.85e-5,
        3.67e-5, 1.98e-5, 1.06e-5, 5.68e-6, 3.04e-6, 1.62e-6, 8.71e-7, 4.67e-7, 2.40e-7,
        1.12e-7, 5.21e-8, 2.43e-8, 1.13e-8, 5.28e-9, 2.47e-9, 1.15e-9, 5.37e-10,
    ]
)  # fmt: skip
_HARTMANN2005_INDEX_1KM = 16
#: Cumulative N(>D_i) of the 1 Gyr isochron at the bin edges (the last bin closes at √2 D).
_HARTMANN2005_CUM = np.cumsum(_HARTMANN2005_H[::-1])[::-1]
_HARTMANN2005_LOGD = (np.arange(_HARTMANN2005_H.size) - _HARTMANN2005_INDEX_1KM) * (
    0.5 * math.log10(2.0)
)

#: Ivanov (2001) Mars production polynomial a0..a11 (N per km², D in km, for 1 Gyr).
_IVANOV2001_A = np.array(
    [
        -3.383677, -3.197453, 1.256814, 7.915374e-1, -4.860814e-1, -3.630098e-1,
        1.015683e-1, 6.755923e-2, -1.180639e-2, -4.753462e-3, 6.232845e-4, 5.805492e-5,
    ]
)  # fmt: skip
_IVANOV2001_RANGE_KM = (0.015, 362.0)

#: Chronology N(1 km, T) = a (exp(b T) - 1) + c T for each law.
_CHRONOLOGY = {
    "hartmann2005": (3.79e-14, 6.93, 5.84e-4),  # Michael (2013) fit to Hartmann (2005)
    "neukum_ivanov": (2.68e-14, 6.93, 4.13e-4),  # Ivanov (2001)
}

#: Geometric saturation, cumulative N(>D) = 1.54 D^-2 per km² (Gault 1970).
_GEOMETRIC_SATURATION_COEFF = 1.54

#: Simple-to-complex transition diameter on Mars (Garvin et al. 2003), km.
COMPLEX_TRANSITION_KM = 7.0


def chronology_n1_km2(law: Law, age_gyr: float) -> float:
    """Cumulative density of craters larger than 1 km on a surface of a given age.

    Parameters
    ----------
    law : {"hartmann2005", "neukum_ivanov"}
        The chronology system.
    age_gyr : float
        Model age, Gyr.

    Returns
    -------
    float
        N(D > 1 km), craters per km².
    """
    try:
        a, b, c = _CHRONOLOGY[law]
    except KeyError:
        raise InputError(
            f"unknown crater law {law!r}; use 'hartmann2005' or 'neukum_ivanov'"
        ) from None
    return a * math.expm1(b * age_gyr) + c * age_gyr


def _ivanov_log_cum(logd: NDArray[np.float64]) -> NDArray[np.float64]:
    """log10 N(>D) of the Ivanov polynomial, extended as power laws beyond its range."""
    lo, hi = (math.log10(v) for v in _IVANOV2001_RANGE_KM)
    poly = np.polynomial.Polynomial(_IVANOV2001_A)
    dpoly = poly.deriv()
    x = np.clip(logd, lo, hi)
    out = poly(x)
    # Outside the fitted range the 11th-degree polynomial diverges: continue each end with
    # its local slope.
    out = np.where(logd < lo, poly(lo) + dpoly(lo) * (logd - lo), out)
    out = np.where(logd > hi, poly(hi) + dpoly(hi) * (logd - hi), out)
    return np.asarray(out, dtype=np.float64)


def _hartmann_log_cum(logd: NDArray[np.float64]) -> NDArray[np.float64]:
    """log10 N(>D) of the Hartmann 2005 1 Gyr isochron, log-log interpolated at bin edges."""
    xs = _HARTMANN2005_LOGD
    ys = np.log10(_HARTMANN2005_CUM)
    out = np.interp(logd, xs, ys)
    # Below 3.9 m continue with the slope of the first bin; above the table, the last one.
    s0 = (ys[1] - ys[0]) / (xs[1] - xs[0])
    s1 = (ys[-1] - ys[-2]) / (xs[-1] - xs[-2])
    out = np.where(logd < xs[0], ys[0] + s0 * (logd - xs[0]), out)
    out = np.where(logd > xs[-1], ys[-1] + s1 * (logd - xs[-1]), out)
    return np.asarray(out, dtype=np.float64)


def cumulative_density_km2(
    law: Law, diameter_km: ArrayLikeF, age_gyr: float
) -> NDArray[np.float64]:
    """Production-function density of craters larger than D on a surface of a given age.

    Parameters
    ----------
    law : {"hartmann2005", "neukum_ivanov"}
        The production function and its chronology.
    diameter_km : array_like
        Crater diameters on Mars, km (> 0).
    age_gyr : float
        Model age, Gyr.

    Returns
    -------
    ndarray
        N(>D), craters per km², same shape as ``diameter_km``; not capped by saturation.
    """
    d = np.asarray(diameter_km, dtype=np.float64)
    if np.any(~(d > 0)):
        raise InputError("crater diameters must be positive")
    logd = np.log10(d)
    if law == "hartmann2005":
        log_cum = _hartmann_log_cum(logd)
        log_cum1 = float(np.log10(_HARTMANN2005_CUM[_HARTMANN2005_INDEX_1KM]))
    elif law == "neukum_ivanov":
        log_cum = _ivanov_log_cum(logd)
        log_cum1 = float(_IVANOV2001_A[0])
    else:
        raise InputError(f"unknown crater law {law!r}; use 'hartmann2005' or 'neukum_ivanov'")
    # The production function gives the shape; the chronology sets N(1 km) for the age.
    return np.asarray(10.0 ** (log_cum - log_cum1) * chronology_n1_km2(law, age_gyr))


def geometric_saturation_km2(diameter_km: ArrayLikeF) -> NDArray[np.float64]:
    """Cumulative geometric-saturation density N(>D) = 1.54 D^-2 per km² (Gault 1970)."""
    d = np.asarray(diameter_km, dtype=np.float64)
    return np.asarray(_GEOMETRIC_SATURATION_COEFF / d**2)


# --------------------------------------------------------------------------------------------
# Size bins and placement
# --------------------------------------------------------------------------------------------

#: Ejecta reach of fresh craters (rim radii) and of degraded rims.
FRESH_REACH = 2.5
DEGRADED_REACH = 1.7
#: Mean number of craters per placement cell (small: the Poisson inversion is a short loop).
_CELL_MEAN = 3.0


@dataclass(frozen=True)
class CraterBins:
    """The √2 diameter bins of one terrain and their placement grids.

    Attributes
    ----------
    d_lo_m : ndarray of shape (n_bins,)
        Lower edge of each bin (world metres); bin b covers [d_lo, √2 d_lo).
    density_per_m2 : ndarray of shape (n_bins,)
        Expected craters per world m² in each bin (law, capped at the saturation fraction).
    slope : ndarray of shape (n_bins,)
        Cumulative power-law slope inside each bin, for drawing diameters.
    cell_m : ndarray of shape (n_bins,)
        Placement grid spacing of each bin, world metres.
    capped : ndarray of shape (n_bins,), bool
        True where the saturation cap binds.
    d_max_m : float
        Largest crater diameter drawn (world metres).
    """

    d_lo_m: NDArray[np.float64]
    density_per_m2: NDArray[np.float64]
    slope: NDArray[np.float64]
    cell_m: NDArray[np.float64]
    capped: NDArray[np.bool_]
    d_max_m: float

    @property
    def n_bins(self) -> int:
        """Number of bins."""
        return int(self.d_lo_m.size)


def crater_bins(
    law: Law,
    age_gyr: float,
    d_ref_m: float,
    d_max_m: float,
    saturation_fraction: float,
    length_scale: float = 1.0,
) -> CraterBins:
    """The √2 bins from ``d_ref_m`` to ``d_max_m`` with their densities and grids.

    Parameters
    ----------
    law : {"hartmann2005", "neukum_ivanov"}
        Production function and chronology.
    age_gyr : float
        Model age of the surface, Gyr.
    d_ref_m : float
        Lower edge of bin 0 (world metres): the smallest crater of the truth grid.
    d_max_m : float
        Largest crater (world metres); bins end at the one containing it.
    saturation_fraction : float
        Cap on each bin's density as a fraction of geometric saturation.
    length_scale : float
        World length per Mars length (a 1:1000 model is 0.001): laws see ``D / length_scale``.

    Returns
    -------
    CraterBins
    """
    if not (d_ref_m > 0 and d_max_m >= 0 and length_scale > 0):
        raise InputError(
            f"crater bins need positive sizes, got d_ref_m={d_ref_m}, d_max_m={d_max_m}, "
            f"length_scale={length_scale}"
        )
    if d_max_m <= d_ref_m:
        empty = np.zeros(0)
        return CraterBins(empty, empty, empty, empty, np.zeros(0, dtype=bool), d_max_m)
    n_bins = math.ceil(2.0 * math.log2(d_max_m / d_ref_m) - 1e-12)
    edges_m = d_ref_m * 2.0 ** (np.arange(n_bins + 1) / 2.0)
    edges_km = edges_m / length_scale / 1000.0
    cum = cumulative_density_km2(law, edges_km, age_gyr)
    inc_law = cum[:-1] - cum[1:]
    sat = saturation_fraction * geometric_saturation_km2(edges_km)
    inc_sat = sat[:-1] - sat[1:]
    capped = inc_sat < inc_law
    inc = np.minimum(inc_law, inc_sat)
    slope_law = np.log(cum[:-1] / cum[1:]) / math.log(math.sqrt(2.0))
    slope = np.where(capped, 2.0, slope_law)
    # Mars km⁻² -> world m⁻²: a world area A is A / scale² of Mars.
    density = inc / (length_scale**2 * 1.0e6)
    cell = np.sqrt(_CELL_MEAN / np.maximum(density, 1e-300))
    # A placement cell never smaller than its craters: keeps the enumeration short.
    cell = np.maximum(cell, edges_m[1:])
    return CraterBins(edges_m[:-1].copy(), density, slope, cell, capped, float(d_max_m))


@njit(cache=True, nogil=True)
def _poisson(u: float, lam: float) -> int:
    """Inverse-CDF Poisson draw for a small mean."""
    p = math.exp(-lam)
    f = p
    k = 0
    while u > f and k < 1000:
        k += 1
        p *= lam / k
        f += p
    return k


@njit(cache=True, nogil=True)
def _enumerate(
    seed: int,
    stream: int,
    b0: int,
    d_lo: NDArray[np.float64],
    density: NDArray[np.float64],
    slope: NDArray[np.float64],
    cell: NDArray[np.float64],
    d_max: float,
    x0: float,
    y0: float,
    x1: float,
    y1: float,
    reach: float,
    fill: bool,
    out: NDArray[np.float64],
) -> int:
    """Count (``fill`` False) or write (``fill`` True) the craters reaching a rectangle.

    A crater is kept when its disc of radius ``reach * D / 2`` intersects the rectangle
    (``reach = 0``: its centre lies inside). Row layout of ``out``: x, y, D, u_fresh, u_a,
    u_b, bin. Order: bin, then placement row, column, index: a global order, so any window's
    list is a subsequence of any larger window's and sums over craters are bit-identical.
    """
    n = 0
    for b in range(b0, d_lo.size):
        if density[b] <= 0.0:
            continue
        g = cell[b]
        lam = density[b] * g * g
        r_max = 0.5 * reach * d_lo[b] * math.sqrt(2.0)
        gi0 = math.floor((x0 - r_max) / g)
        gi1 = math.floor((x1 + r_max) / g)
        gj0 = math.floor((y0 - r_max) / g)
        gj1 = math.floor((y1 + r_max) / g)
        key = lattice_key(seed, stream, b)
        a = slope[b]
        # Inverse CDF of a truncated power law on [d_lo, √2 d_lo): N(>D) ∝ D^-a.
        q = 1.0 - 2.0 ** (-0.5 * a)
        for gj in range(gj0, gj1 + 1):
            for gi in range(gi0, gi1 + 1):
                h0 = lattice_hash(key, gi, gj)
                m = _poisson(hash_uniform(h0), lam)
                for k in range(m):
                    h1 = mix64(h0 + np.uint64(k + 1) * _GOLDEN)
                    h2 = mix64(h1 ^ _M1)
                    h3 = mix64(h2 ^ _M2)
                    h4 = mix64(h3 ^ _KI)
                    x = (gi + hash_uniform(h1)) * g
                    y = (gj + hash_uniform(h2)) * g
                    d = d_lo[b] * (1.0 - hash_uniform(h3) * q) ** (-1.0 / a)
                    if d > d_max:
                        continue
                    r = 0.5 * reach * d
                    if x + r < x0 or x - r > x1 or y + r < y0 or y - r > y1:
                        continue
                    if reach > 0.0:
                        # Disc-rectangle test: distance from the centre to the rectangle.
                        dx = max(x0 - x, 0.0, x - x1)
                        dy = max(y0 - y, 0.0, y - y1)
                        if dx * dx + dy * dy > r * r:
                            continue
                    elif not (x0 <= x < x1 and y0 <= y < y1):
                        continue
                    if fill:
                        out[n, 0] = x
                        out[n, 1] = y
                        out[n, 2] = d
                        out[n, 3] = hash_uniform(h4)
                        out[n, 4] = float(h4 & np.uint64(0xFFFFFFFF)) / 4294967296.0
                        out[n, 5] = float(h3 & np.uint64(0xFFFFFFFF)) / 4294967296.0
                        out[n, 6] = b
                    n += 1
    return n


def enumerate_craters(
    bins: CraterBins,
    seed: int,
    stream: int,
    bounds: tuple[float, float, float, float],
    min_bin: int = 0,
    reach: float = 0.0,
) -> NDArray[np.float64]:
    """The craters of bins ``>= min_bin`` reaching a rectangle, in the global order.

    Parameters
    ----------
    bins : CraterBins
        The size bins.
    seed, stream : int
        Random seed of the terrain and the stream id of its craters.
    bounds : (x_min, y_min, x_max, y_max)
        Rectangle, world metres.
    min_bin : int
        First bin (a terrain level k uses ``2 k``).
    reach : float
        Influence radius in crater radii (0: the centre must be inside the rectangle).

    Returns
    -------
    ndarray of shape (n, 7)
        Columns x_m, y_m, diameter_m, u_fresh, u_a, u_b, bin.
    """
    x0, y0, x1, y1 = (float(v) for v in bounds)
    args = (
        int(seed),
        int(stream),
        int(min_bin),
        bins.d_lo_m,
        bins.density_per_m2,
        bins.slope,
        bins.cell_m,
        bins.d_max_m,
        x0,
        y0,
        x1,
        y1,
        float(reach),
    )
    scratch = np.zeros((0, 7))
    n = _enumerate(*args, False, scratch)
    out = np.empty((n, 7))
    _enumerate(*args, True, out)
    return out


# --------------------------------------------------------------------------------------------
# Morphometry and rendering
# --------------------------------------------------------------------------------------------

#: Columns of the rendering parameter table.
_P_X, _P_Y, _P_R, _P_DEPTH, _P_RIM, _P_EJ, _P_KIND, _P_PEAK, _P_ALB = range(9)
_N_PARAMS = 9
KIND_SIMPLE, KIND_COMPLEX, KIND_DEGRADED = 0, 1, 2


@dataclass(frozen=True)
class Craters:
    """A crater catalogue: the truth for science scoring.

    All arrays have shape (n,). Lengths are world metres.

    Attributes
    ----------
    x_m, y_m : ndarray
        Centre in the flight plane.
    diameter_m : ndarray
        Rim-crest diameter.
    depth_m : ndarray
        Rim crest to floor.
    rim_height_m : ndarray
        Rim crest above the pre-impact surface.
    fresh : ndarray of bool
        Fresh (deep, sharp, with ejecta) or degraded.
    central_peak_m : ndarray
        Central peak height above the floor (0 without a peak).
    """

    x_m: NDArray[np.float64]
    y_m: NDArray[np.float64]
    diameter_m: NDArray[np.float64]
    depth_m: NDArray[np.float64]
    rim_height_m: NDArray[np.float64]
    fresh: NDArray[np.bool_]
    central_peak_m: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.x_m.size)

    def subset(self, keep: NDArray[np.bool_]) -> Craters:
        """The craters where ``keep`` (a boolean mask of shape (n,)) is true."""
        return Craters(*(np.asarray(getattr(self, f.name))[keep] for f in fields(self)))


def morphometry(
    diameter_m: NDArray[np.float64],
    fresh: NDArray[np.bool_],
    u_a: NDArray[np.float64],
    u_b: NDArray[np.float64],
    length_scale: float = 1.0,
) -> dict[str, NDArray[np.float64]]:
    """Depth, rim height, ejecta thickness and central peak of craters.

    Parameters
    ----------
    diameter_m : ndarray of shape (n,)
        Rim diameters, world metres.
    fresh : ndarray of shape (n,), bool
        Fresh or degraded.
    u_a, u_b : ndarray of shape (n,)
        Uniform [0, 1) numbers of each crater (degradation state, peak variation).
    length_scale : float
        World length per Mars length.

    Returns
    -------
    dict of ndarray (n,)
        ``depth_m``, ``rim_height_m``, ``ejecta_m`` (ejecta thickness at the rim),
        ``central_peak_m`` and ``kind`` (0 simple, 1 complex, 2 degraded), world metres.
    """
    d_km = np.asarray(diameter_m, dtype=np.float64) / length_scale / 1000.0
    simple = d_km < COMPLEX_TRANSITION_KM
    depth_km = np.where(simple, np.minimum(0.2 * d_km, 0.21 * d_km**0.81), 0.36 * d_km**0.49)
    rim_km = np.where(simple, np.minimum(0.036 * d_km**1.014, 0.04 * d_km**0.31), 0.02 * d_km**0.84)
    r_m = 0.5 * d_km * 1000.0  # rim radius, Mars metres
    # McGetchin et al. (1973): ejecta thickness at the rim; at most half the rim height, the
    # rest being structural uplift of the target.
    ejecta_km = np.minimum(0.14 * r_m**0.74 / 1000.0, 0.5 * rim_km)
    peak_km = np.where(simple, 0.0, 0.4 * depth_km * (0.7 + 0.6 * u_b))
    # Degraded: shallower (25-65 % of fresh), lower and rounded rims, no ejecta, buried peaks.
    depth_km = np.where(fresh, depth_km, depth_km * (0.25 + 0.4 * u_a))
    rim_km = np.where(fresh, rim_km, rim_km * (0.15 + 0.4 * u_b))
    ejecta_km = np.where(fresh, ejecta_km, 0.0)
    peak_km = np.where(fresh, peak_km, 0.0)
    kind = np.where(fresh, np.where(simple, KIND_SIMPLE, KIND_COMPLEX), KIND_DEGRADED)
    scale_m = 1000.0 * length_scale
    return {
        "depth_m": depth_km * scale_m,
        "rim_height_m": rim_km * scale_m,
        "ejecta_m": ejecta_km * scale_m,
        "central_peak_m": peak_km * scale_m,
        "kind": kind.astype(np.float64),
    }


def render_table(
    raw: NDArray[np.float64], fresh_fraction: float, length_scale: float, albedo_mean: float
) -> NDArray[np.float64]:
    """The rendering parameter table of enumerated craters (see :func:`enumerate_craters`)."""
    fresh = raw[:, 3] < fresh_fraction
    m = morphometry(raw[:, 2], fresh, raw[:, 4], raw[:, 5], length_scale)
    p = np.empty((raw.shape[0], _N_PARAMS))
    p[:, _P_X] = raw[:, 0]
    p[:, _P_Y] = raw[:, 1]
    p[:, _P_R] = 0.5 * raw[:, 2]
    p[:, _P_DEPTH] = m["depth_m"]
    p[:, _P_RIM] = m["rim_height_m"]
    p[:, _P_EJ] = m["ejecta_m"]
    p[:, _P_KIND] = m["kind"]
    p[:, _P_PEAK] = m["central_peak_m"]
    # Fresh ejecta and walls are brighter (less dust, exposed rock); degraded floors darker
    # (trapped dust and sand).
    p[:, _P_ALB] = np.where(fresh, 0.35, -0.12) * albedo_mean
    return p


def catalog(raw: NDArray[np.float64], fresh_fraction: float, length_scale: float) -> Craters:
    """A :class:`Craters` catalogue of enumerated craters."""
    fresh = raw[:, 3] < fresh_fraction
    m = morphometry(raw[:, 2], fresh, raw[:, 4], raw[:, 5], length_scale)
    return Craters(
        x_m=raw[:, 0].copy(),
        y_m=raw[:, 1].copy(),
        diameter_m=raw[:, 2].copy(),
        depth_m=m["depth_m"],
        rim_height_m=m["rim_height_m"],
        fresh=fresh,
        central_peak_m=m["central_peak_m"],
    )


@njit(cache=True, nogil=True)
def profile(rho: float, kind: int, depth: float, rim: float, ejecta: float, peak: float) -> float:
    """Height of a crater above the pre-impact surface at rho = r / R (reference form).

    The renderer evaluates the same shapes in terms of rho² (and specialised per kind); this
    scalar form documents them and serves the tests.
    """
    r2 = rho * rho
    floor = rim - depth
    if kind == KIND_DEGRADED:
        if rho < 1.0:
            # Infilled floor and rounded rim: zero slope at the centre and at the crest.
            return floor + depth * (2.0 * r2 - r2 * r2)
        q = (r2 - 1.0) / (DEGRADED_REACH * DEGRADED_REACH - 1.0)
        if q >= 1.0:
            return 0.0
        w = 1.0 - q * q
        return rim * w * w
    if rho < 1.0:
        if kind == KIND_SIMPLE:  # paraboloid bowl (Garvin et al.: cavity shape exponent ~2)
            return floor + depth * r2
        z = floor  # complex: flat floor to 0.4 R, walls to the rim, central peak
        if rho > 0.4:
            z += depth * ((rho - 0.4) / 0.6) ** 1.6
        if rho < 0.22:
            t = r2 / (0.22 * 0.22)
            z += peak * (1.0 - t) * (1.0 - t)
        return z
    q = (r2 - 1.0) / (FRESH_REACH * FRESH_REACH - 1.0)
    if q >= 1.0:
        return 0.0
    w = 1.0 - q * q
    inv2 = 1.0 / r2
    # Ejecta falls as (r/R)^-3 (McGetchin et al. 1973); structural uplift as (r/R)^-6.
    return w * w * (ejecta * inv2 / rho + (rim - ejecta) * inv2 * inv2 * inv2)


@njit(cache=True, nogil=True)
def _render_one(
    heights: NDArray[np.float64],
    albedo: NDArray[np.float64],
    i0: int,
    j0: int,
    spacing: float,
    table: NDArray[np.float64],
    c: int,
    ca: int,
    cb: int,
    ra: int,
    rb: int,
) -> None:
    """Add crater ``c`` to the cells [ra, rb) x [ca, cb) of the grids (local indices)."""
    cx = table[c, _P_X]
    cy = table[c, _P_Y]
    radius = table[c, _P_R]
    kind = int(table[c, _P_KIND])
    reach_rho = FRESH_REACH if kind != KIND_DEGRADED else DEGRADED_REACH
    reach = reach_rho * radius
    depth = table[c, _P_DEPTH]
    rim = table[c, _P_RIM]
    ejecta = table[c, _P_EJ]
    peak = table[c, _P_PEAK]
    alb = table[c, _P_ALB]
    floor = rim - depth
    inv_r2 = 1.0 / (radius * radius)
    inv_q = 1.0 / (reach_rho * reach_rho - 1.0)
    reach2 = reach * reach
    radius2 = radius * radius
    inv_s = 1.0 / spacing
    small = reach < 10.0 * spacing
    for jj in range(ra, rb):
        dy = (j0 + jj + 0.5) * spacing - cy
        chord2 = reach2 - dy * dy
        if chord2 <= 0.0:
            continue
        chord = math.sqrt(chord2)
        # Only the chord of the influence disc on this row, split at the rim into branch-free
        # spans: [ia, ic) outside, [ic, id) inside, [id, ib) outside.
        ia = max(math.ceil((cx - chord) * inv_s - 0.5) - i0, ca)
        ib = min(math.floor((cx + chord) * inv_s - 0.5) + 1 - i0, cb)
        if ia >= ib:
            continue
        dy2 = dy * dy * inv_r2
        if small:
            ic = id_ = ib
        inner2 = radius2 - dy * dy
        if not small and inner2 > 0.0:
            inner = math.sqrt(inner2)
            ic = math.ceil((cx - inner) * inv_s - 0.5) - i0
            id_ = math.floor((cx + inner) * inv_s - 0.5) + 1 - i0
        else:
            ic = id_ = ib
        ic = min(max(ic, ia), ib)
        id_ = min(max(id_, ic), ib)
        if small and kind != KIND_COMPLEX:
            # Small craters: a few cells per row, where slicing would cost more than it saves.
            for ii in range(ia, ib):
                # Positions from global indices: the same bits whatever the window.
                dx = (i0 + ii + 0.5) * spacing - cx
                r2 = dx * dx * inv_r2 + dy2
                if kind == KIND_DEGRADED:
                    if r2 < 1.0:
                        heights[jj, ii] += floor + depth * (2.0 * r2 - r2 * r2)
                        albedo[jj, ii] += alb * (1.0 - r2)
                    else:
                        q = (r2 - 1.0) * inv_q
                        w = max(1.0 - q * q, 0.0)
                        heights[jj, ii] += rim * w * w
                elif r2 < 1.0:
                    heights[jj, ii] += floor + depth * r2
                    albedo[jj, ii] += 0.5 * alb
                else:
                    q = (r2 - 1.0) * inv_q
                    w = max(1.0 - q * q, 0.0)
                    w = w * w
                    inv2 = 1.0 / r2
                    ej = inv2 / math.sqrt(r2)
                    heights[jj, ii] += w * (ejecta * ej + (rim - ejecta) * inv2 * inv2 * inv2)
                    albedo[jj, ii] += alb * w * ej
            continue
        # Loops index row slices from 0, which lets LLVM vectorise them (a loop from a runtime
        # offset keeps numba's negative-index wraparound in the way).
        if kind == KIND_DEGRADED:
            hr = heights[jj, ic:id_]
            ar = albedo[jj, ic:id_]
            g0 = i0 + ic
            for k in range(id_ - ic):
                dx = (g0 + k + 0.5) * spacing - cx
                r2 = dx * dx * inv_r2 + dy2
                hr[k] += floor + depth * (2.0 * r2 - r2 * r2)
                ar[k] += alb * (1.0 - r2)
            for span in range(2):
                sa, sb = (ia, ic) if span == 0 else (id_, ib)
                hr = heights[jj, sa:sb]
                g0 = i0 + sa
                for k in range(sb - sa):
                    dx = (g0 + k + 0.5) * spacing - cx
                    q = (dx * dx * inv_r2 + dy2 - 1.0) * inv_q
                    w = max(1.0 - q * q, 0.0)
                    hr[k] += rim * w * w
        elif kind == KIND_SIMPLE:
            hr = heights[jj, ic:id_]
            ar = albedo[jj, ic:id_]
            g0 = i0 + ic
            for k in range(id_ - ic):
                dx = (g0 + k + 0.5) * spacing - cx
                r2 = dx * dx * inv_r2 + dy2
                hr[k] += floor + depth * r2
                ar[k] += 0.5 * alb
            for span in range(2):
                sa, sb = (ia, ic) if span == 0 else (id_, ib)
                hr = heights[jj, sa:sb]
                ar = albedo[jj, sa:sb]
                g0 = i0 + sa
                for k in range(sb - sa):
                    dx = (g0 + k + 0.5) * spacing - cx
                    r2 = max(dx * dx * inv_r2 + dy2, 1.0)
                    q = (r2 - 1.0) * inv_q
                    w = max(1.0 - q * q, 0.0)
                    w = w * w
                    inv2 = 1.0 / r2
                    ej = inv2 / math.sqrt(r2)
                    hr[k] += w * (ejecta * ej + (rim - ejecta) * inv2 * inv2 * inv2)
                    ar[k] += alb * w * ej
        else:
            hr = heights[jj, ia:ib]
            ar = albedo[jj, ia:ib]
            g0 = i0 + ia
            for k in range(ib - ia):
                dx = (g0 + k + 0.5) * spacing - cx
                r2 = dx * dx * inv_r2 + dy2
                rho = math.sqrt(r2)
                hr[k] += profile(rho, kind, depth, rim, ejecta, peak)
                if rho < 1.0:
                    ar[k] += 0.5 * alb
                else:
                    q = (r2 - 1.0) * inv_q
                    if q < 1.0:
                        w = 1.0 - q * q
                        ar[k] += alb * w * w / (r2 * rho)


#: Side of the blocks craters are rendered by (two float64 grids of it stay in L2).
_BLOCK = 128


@njit(cache=True, nogil=True)
def render_craters(
    heights: NDArray[np.float64],
    albedo: NDArray[np.float64],
    i0: int,
    j0: int,
    spacing: float,
    table: NDArray[np.float64],
) -> None:
    """Add craters to a height and an albedo grid in place.

    Parameters
    ----------
    heights, albedo : ndarray of shape (nj, ni)
        Grids of global cells i0..i0+ni-1 (east), j0..j0+nj-1 (north; row 0 is the south).
        Cell (i, j) is centred at ((i + 0.5) spacing, (j + 0.5) spacing).
    i0, j0 : int
        Global index of the first cell.
    spacing : float
        Cell size, metres.
    table : ndarray of shape (n, 9)
        Rendering parameters (:func:`render_table`), in the global crater order.

    Notes
    -----
    Evaluates :func:`profile` with loops specialised per kind, each row limited to the chord
    of the influence disc. The grid is processed in blocks of 128 x 128 cells that stay in
    cache, each taking its craters in the global order, so every cell sums the same craters
    in the same order whatever the window.
    """
    nj, ni = heights.shape
    n = table.shape[0]
    nbi = (ni + _BLOCK - 1) // _BLOCK
    nbj = (nj + _BLOCK - 1) // _BLOCK
    box = np.empty((n, 4), np.int64)
    counts = np.zeros(nbi * nbj + 1, np.int64)
    for c in range(n):
        kind = int(table[c, _P_KIND])
        reach = (FRESH_REACH if kind != KIND_DEGRADED else DEGRADED_REACH) * table[c, _P_R]
        cx, cy = table[c, _P_X], table[c, _P_Y]
        ia = max(math.ceil((cx - reach) / spacing - 0.5) - i0, 0)
        ib = min(math.floor((cx + reach) / spacing - 0.5) + 1 - i0, ni)
        ja = max(math.ceil((cy - reach) / spacing - 0.5) - j0, 0)
        jb = min(math.floor((cy + reach) / spacing - 0.5) + 1 - j0, nj)
        box[c, 0], box[c, 1], box[c, 2], box[c, 3] = ia, ib, ja, jb
        if ia >= ib or ja >= jb:
            continue
        for bj in range(ja // _BLOCK, (jb - 1) // _BLOCK + 1):
            for bi in range(ia // _BLOCK, (ib - 1) // _BLOCK + 1):
                counts[bj * nbi + bi + 1] += 1
    for k in range(1, counts.size):
        counts[k] += counts[k - 1]
    fill = counts[:-1].copy()
    members = np.empty(counts[-1], np.int64)
    for c in range(n):
        ia, ib, ja, jb = box[c, 0], box[c, 1], box[c, 2], box[c, 3]
        if ia >= ib or ja >= jb:
            continue
        for bj in range(ja // _BLOCK, (jb - 1) // _BLOCK + 1):
            for bi in range(ia // _BLOCK, (ib - 1) // _BLOCK + 1):
                b = bj * nbi + bi
                members[fill[b]] = c
                fill[b] += 1
    for bj in range(nbj):
        ra0 = bj * _BLOCK
        rb0 = min(ra0 + _BLOCK, nj)
        for bi in range(nbi):
            ca0 = bi * _BLOCK
            cb0 = min(ca0 + _BLOCK, ni)
            b = bj * nbi + bi
            for m in range(counts[b], counts[b + 1]):
                c = members[m]
                _render_one(
                    heights, albedo, i0, j0, spacing, table, c,
                    max(box[c, 0], ca0), min(box[c, 1], cb0),
                    max(box[c, 2], ra0), min(box[c, 3], rb0),
                )  # fmt: skip
