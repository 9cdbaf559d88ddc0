"""Relay orbiters: J2 propagation, passes over a (drifting) site and the UHF link budget.

Frames, times and units used here:

* **MCI** (Mars-centred inertial): z along the IAU Mars north pole, x along the ascending node
  of Mars's equator on the ICRF equator (the frame :func:`ilp.mars.R_bodyfixed_from_icrf`
  rotates by ``W`` about z). The pole drifts by about 0.1° per century; over a propagation it is
  taken as fixed, so MCI is the equator-and-node frame of date and the body-fixed frame is
  ``Rz(W(t))`` applied to it (:func:`mars_fixed_from_inertial`). Positions in metres.
* **Time**: vectorised functions take ``t_tt_s``, seconds of Terrestrial Time since J2000.0
  (2000-01-01T12:00 TT), as floats; TDB is taken equal to TT. :func:`tt_seconds` and
  :func:`utc_datetime` convert to and from timezone-aware UTC datetimes.
* **Site**: planetocentric latitude and east longitude (deg) of the site's foot on the IAU 2015
  *ellipsoid* (equatorial 3396.19 km, polar 3376.20 km), and its altitude (m) along the
  ellipsoid normal; elevation is measured from the plane normal to that normal. (Elsewhere ILP
  heights are above the sphere; the orbit contract asks for the ellipsoid.)

Propagation integrates the full J2 equations of motion (no analytic theory) by a
modified Chebyshev–Picard iteration (Bai & Junkins 2011, *J. Astronaut. Sci.* 58, 583): the
orbit is cut into fixed segments of :data:`SEGMENT_S` seconds, on each segment the position and
velocity at ``N + 1`` Chebyshev–Gauss–Lobatto nodes are refined by Picard iteration
(``v = v0 + ∫a(x)``, ``x = x0 + ∫v``) with one precomputed Chebyshev integration matrix, and the
converged node values give a Chebyshev series: a dense ephemeris that can be evaluated at any
time. Why this method: each iteration is a handful of numpy operations on all nodes of all
orbiters at once, so 30 days of three orbiters take ~ 10⁴ small array operations instead of the
~ 10⁶ Python-level right-hand-side calls of a step-by-step integrator, at the same (mm-level)
accuracy; an analytic secular J2 theory would need an osculating-to-mean conversion to reach
the pass-time targets. It is written by hand because neither numpy nor scipy offers a
vectorised Picard–Chebyshev solver.

Passes are found by sampling the elevation every ``step_s`` seconds, refining each crossing of
the mask with Chandrupatla's bracketing root finder and each maximum with Chandrupatla's
bracketing minimiser (:mod:`scipy.optimize.elementwise`, vectorised over all passes). The link
budget of each pass (balloon → orbiter return link at UHF) gives the data rate from an adaptive
ladder at each instant; see :class:`LinkBudget`.

Examples
--------
>>> from datetime import UTC, datetime, timedelta
>>> from ilp.orbit import find_passes, load_orbiter
>>> start = datetime(2026, 12, 1, tzinfo=UTC)
>>> passes = find_passes([load_orbiter("MRO")], (40.0, 10.0, 3000.0), start,
...                      start + timedelta(days=1))  # doctest: +SKIP
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Self, TypeVar

import numpy as np
import numpy.typing as npt
import yaml
from numpy.polynomial import chebyshev as cheb
from numpy.typing import NDArray
from pydantic import (
    AwareDatetime,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)
from scipy.optimize import elementwise

from ilp import _validate as check
from ilp.errors import InputError
from ilp.mars import (
    GM_M3_S2,
    J2,
    MARS_EQUATORIAL_RADIUS_M,
    MARS_POLAR_RADIUS_M,
    MARS_RADIUS_M,
    W0_DEG,
    W_RATE_DEG_PER_DAY,
    seconds_since_j2000_tt,
    tt_minus_utc_s,
)

__all__ = [
    "DEFAULT_RATES_KBPS",
    "SEGMENT_S",
    "SHIPPED_ANTENNAS",
    "SHIPPED_ORBITERS",
    "AntennaPattern",
    "CommsConfig",
    "Ephemeris",
    "FixedWindow",
    "LinkBudget",
    "Orbiter",
    "Pass",
    "PeriodicWindows",
    "Site",
    "SiteTrack",
    "comms_passes",
    "drift_track",
    "elements_from_state",
    "elevation_deg",
    "ellipsoid_height_m",
    "ephemeris",
    "find_passes",
    "load_antenna",
    "load_link_budget",
    "load_orbiter",
    "mars_fixed_from_inertial",
    "parse_site",
    "propagate",
    "rotation_angle_rad",
    "shipped_orbiter_name",
    "site_ecef",
    "state_from_elements",
    "tt_seconds",
    "utc_datetime",
]

SEGMENT_S = 6000.0
"""Length of one Chebyshev–Picard segment (s): just under one low Mars orbit."""

_N_NODES = 40  # Chebyshev degree per segment: truncation error < 1 mm for a 6000 s segment
_PICARD_TOL_M = 1e-4  # iteration stops when no node moves by more than this
_PICARD_MAX_ITER = 60

DEFAULT_RATES_KBPS: tuple[int, ...] = (8, 16, 32, 64, 128, 256, 512, 1024, 2048)
"""The Electra-like adaptive rate ladder (kbit/s)."""

_BOLTZMANN_DBW = 10.0 * math.log10(1.380649e-23)
_C_M_S = 299_792_458.0
_J2000_UTC_NOON = datetime(2000, 1, 1, 12, tzinfo=UTC)

# --------------------------------------------------------------------------------------------
# Time and Mars rotation
# --------------------------------------------------------------------------------------------


#: Seconds of TT since J2000.0 of a UTC instant (``ilp.mars``'s clock, named for this module).
tt_seconds = seconds_since_j2000_tt


def utc_datetime(t_tt_s: float) -> datetime:
    """Inverse of :func:`tt_seconds`: the UTC datetime of a TT time (µs resolution).

    Parameters
    ----------
    t_tt_s : float
        Seconds of TT since J2000.0.

    Returns
    -------
    datetime
        Timezone-aware UTC instant.
    """
    guess = _J2000_UTC_NOON + timedelta(seconds=float(t_tt_s) - 69.184)
    for _ in range(2):  # the leap-second offset is piecewise constant: two passes settle it
        guess = _J2000_UTC_NOON + timedelta(seconds=float(t_tt_s) - tt_minus_utc_s(guess))
    return guess


def rotation_angle_rad(t_tt_s: npt.ArrayLike) -> NDArray[np.float64]:
    """IAU prime-meridian angle ``W = W0 + W_rate d`` (rad, in [W0, W0 + 2π)) at TT times.

    Uses :data:`ilp.mars.W0_DEG` and :data:`ilp.mars.W_RATE_DEG_PER_DAY`, so it agrees with
    :func:`ilp.mars.rotation_angle_deg`.

    Parameters
    ----------
    t_tt_s : array_like
        Seconds of TT since J2000.0.

    Returns
    -------
    ndarray
        W (rad), the shape of ``t_tt_s``.
    """
    t = np.asarray(t_tt_s, dtype=np.float64)
    # Reduce the rate term modulo a full turn before adding W0 to keep the angle accurate.
    turns = np.mod(W_RATE_DEG_PER_DAY * (t / 86400.0), 360.0)
    return np.asarray(np.radians(W0_DEG + turns))


def mars_fixed_from_inertial(t_tt_s: npt.ArrayLike, r_mci: npt.ArrayLike) -> NDArray[np.float64]:
    """Body-fixed (ECEF) coordinates of MCI vectors: ``Rz(W(t))`` applied to each.

    Parameters
    ----------
    t_tt_s : array_like of shape (...)
        Seconds of TT since J2000.0.
    r_mci : array_like of shape (..., 3)
        Vectors in the MCI frame (any unit; positions in m).

    Returns
    -------
    ndarray of shape (..., 3)
        The same vectors in Mars body-fixed axes.
    """
    r = np.asarray(r_mci, dtype=np.float64)
    if r.shape[-1:] != (3,):
        raise InputError(f"r_mci must have shape (..., 3), got {r.shape}")
    w = rotation_angle_rad(t_tt_s)
    c, s = np.cos(w), np.sin(w)
    out = np.empty(np.broadcast_shapes(r.shape, (*np.shape(w), 3)))
    out[..., 0] = c * r[..., 0] + s * r[..., 1]
    out[..., 1] = -s * r[..., 0] + c * r[..., 1]
    out[..., 2] = r[..., 2]
    return out


# --------------------------------------------------------------------------------------------
# Orbital elements
# --------------------------------------------------------------------------------------------


def _solve_kepler(mean_anomaly: NDArray[np.float64], e: float) -> NDArray[np.float64]:
    """Eccentric anomaly from the mean anomaly (Newton, vectorised; e < 1)."""
    m = np.mod(mean_anomaly, 2.0 * np.pi)
    big_e = m + e * np.sin(m) if e < 0.8 else np.full_like(m, np.pi)
    for _ in range(30):
        step = (big_e - e * np.sin(big_e) - m) / (1.0 - e * np.cos(big_e))
        big_e = big_e - step
        if np.max(np.abs(step)) < 1e-14:
            break
    return big_e


def state_from_elements(
    semi_major_axis_m: float,
    eccentricity: float,
    inclination_deg: float,
    raan_deg: float,
    arg_periapsis_deg: float,
    mean_anomaly_deg: float,
    gm_m3_s2: float = GM_M3_S2,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position and velocity (MCI) of osculating Keplerian elements.

    Parameters
    ----------
    semi_major_axis_m : float
        Semi-major axis (m), positive.
    eccentricity : float
        In [0, 1).
    inclination_deg, raan_deg, arg_periapsis_deg, mean_anomaly_deg : float
        Angles (deg) about the MCI axes.
    gm_m3_s2 : float, optional
        Gravitational parameter (m³/s²); Mars by default.

    Returns
    -------
    r_mci_m : ndarray of shape (3,)
        Position (m).
    v_mci_m_s : ndarray of shape (3,)
        Velocity (m/s).
    """
    a, e = float(semi_major_axis_m), float(eccentricity)
    if not (a > 0 and 0 <= e < 1):
        raise InputError(f"need a > 0 and 0 <= e < 1, got a={a!r} m, e={e!r}")
    big_e = float(_solve_kepler(np.array([math.radians(mean_anomaly_deg)]), e)[0])
    cos_e, sin_e = math.cos(big_e), math.sin(big_e)
    root = math.sqrt(1.0 - e * e)
    # Perifocal position and velocity.
    p = np.array([a * (cos_e - e), a * root * sin_e, 0.0])
    rate = math.sqrt(gm_m3_s2 / a**3) / (1.0 - e * cos_e)
    v = np.array([-a * sin_e * rate, a * root * cos_e * rate, 0.0])
    R = _R_mci_from_perifocal(raan_deg, inclination_deg, arg_periapsis_deg)
    return R @ p, R @ v


def _R_mci_from_perifocal(raan_deg: float, inc_deg: float, argp_deg: float) -> NDArray[np.float64]:
    o, i, w = (math.radians(x) for x in (raan_deg, inc_deg, argp_deg))
    co, so, ci, si, cw, sw = (
        math.cos(o),
        math.sin(o),
        math.cos(i),
        math.sin(i),
        math.cos(w),
        math.sin(w),
    )
    return np.array(
        [
            [co * cw - so * sw * ci, -co * sw - so * cw * ci, so * si],
            [so * cw + co * sw * ci, -so * sw + co * cw * ci, -co * si],
            [sw * si, cw * si, ci],
        ]
    )


def elements_from_state(
    r_mci_m: npt.ArrayLike, v_mci_m_s: npt.ArrayLike, gm_m3_s2: float = GM_M3_S2
) -> dict[str, float]:
    """Osculating Keplerian elements of an MCI state (inverse of :func:`state_from_elements`).

    Parameters
    ----------
    r_mci_m : array_like of shape (3,)
        Position (m).
    v_mci_m_s : array_like of shape (3,)
        Velocity (m/s).
    gm_m3_s2 : float, optional
        Gravitational parameter (m³/s²).

    Returns
    -------
    dict
        ``semi_major_axis_m``, ``eccentricity``, ``inclination_deg``, ``raan_deg``,
        ``arg_periapsis_deg``, ``mean_anomaly_deg`` (angles in [0, 360)). Undefined angles of
        circular or equatorial orbits are set to 0 and the others measured accordingly.

    Raises
    ------
    InputError
        If the state is not a bound orbit.
    """
    r = np.asarray(r_mci_m, dtype=np.float64).reshape(3)
    v = np.asarray(v_mci_m_s, dtype=np.float64).reshape(3)
    rn, vn = float(np.linalg.norm(r)), float(np.linalg.norm(v))
    energy = 0.5 * vn * vn - gm_m3_s2 / rn
    if not energy < 0:
        raise InputError(f"state is not a bound orbit (specific energy {energy:.6g} J/kg)")
    a = -gm_m3_s2 / (2.0 * energy)
    h = np.cross(r, v)
    hn = float(np.linalg.norm(h))
    e_vec = np.cross(v, h) / gm_m3_s2 - r / rn
    e = float(np.linalg.norm(e_vec))
    inc = math.acos(max(-1.0, min(1.0, h[2] / hn)))
    node = np.array([-h[1], h[0], 0.0])
    nn = float(np.linalg.norm(node))
    raan = math.atan2(node[1], node[0]) if nn > 1e-12 * hn else 0.0
    n_hat = np.array([math.cos(raan), math.sin(raan), 0.0])
    m_hat = np.cross(h / hn, n_hat)  # in-plane, 90° ahead of the node
    if e > 1e-12:
        argp = math.atan2(float(e_vec @ m_hat), float(e_vec @ n_hat))
        p_hat = e_vec / e
        q_hat = np.cross(h / hn, p_hat)
        nu = math.atan2(float(r @ q_hat), float(r @ p_hat))
    else:
        argp = 0.0
        nu = math.atan2(float(r @ m_hat), float(r @ n_hat))
    big_e = 2.0 * math.atan2(
        math.sqrt(1.0 - e) * math.sin(nu / 2), math.sqrt(1.0 + e) * math.cos(nu / 2)
    )
    mean = big_e - e * math.sin(big_e)
    return {
        "semi_major_axis_m": a,
        "eccentricity": e,
        "inclination_deg": math.degrees(inc),
        "raan_deg": math.degrees(raan) % 360.0,
        "arg_periapsis_deg": math.degrees(argp) % 360.0,
        "mean_anomaly_deg": math.degrees(mean) % 360.0,
    }


def _yaml_errors(source: str, exc: ValidationError) -> InputError:
    problems = []
    for item in exc.errors():
        where = ".".join(str(p) for p in item["loc"]) or "(top level)"
        problems.append(f"{where}: {item['msg']}")
    return InputError(f"{source}: " + "; ".join(problems))


def _read_yaml_mapping(path: Path, what: str) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} file: {exc.strerror or exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise InputError(f"{path}: a {what} file must be a YAML mapping of fields")
    return data


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


_M = TypeVar("_M", bound=BaseModel)


class Orbiter(_Model):
    """A relay orbiter: osculating Keplerian elements in MCI at an epoch.

    Attributes
    ----------
    name : str
        Display name (e.g. ``MRO``).
    epoch : datetime
        Epoch of the elements (timezone-aware; YAML: ISO 8601 UTC).
    semi_major_axis_km : float
        Semi-major axis (km); the periapsis must clear the equatorial radius.
    eccentricity : float
        In [0, 1).
    inclination_deg : float
        In [0, 180].
    raan_deg, arg_periapsis_deg, mean_anomaly_deg : float
        Right ascension of the ascending node (from the MCI x axis), argument of periapsis and
        mean anomaly (deg).
    """

    name: Annotated[str, Field(min_length=1)]
    epoch: AwareDatetime
    semi_major_axis_km: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    eccentricity: Annotated[float, Field(ge=0, lt=1)]
    inclination_deg: Annotated[float, Field(ge=0, le=180)]
    raan_deg: Annotated[float, Field(allow_inf_nan=False)]
    arg_periapsis_deg: Annotated[float, Field(allow_inf_nan=False)]
    mean_anomaly_deg: Annotated[float, Field(allow_inf_nan=False)]

    @field_validator("epoch")
    @classmethod
    def _not_before_utc(cls, value: datetime) -> datetime:
        if value.astimezone(UTC).year < 1972:
            raise ValueError("must be on or after 1972-01-01 UTC")
        return value.astimezone(UTC)

    @model_validator(mode="after")
    def _periapsis_above_surface(self) -> Self:
        periapsis_km = self.semi_major_axis_km * (1.0 - self.eccentricity)
        if periapsis_km * 1000.0 <= MARS_EQUATORIAL_RADIUS_M:
            raise ValueError(
                f"periapsis radius {periapsis_km:.1f} km is inside Mars "
                f"(equatorial radius {MARS_EQUATORIAL_RADIUS_M / 1000:.2f} km): check "
                "semi_major_axis_km (a radius, not an altitude) and eccentricity"
            )
        return self

    @property
    def epoch_tt_s(self) -> float:
        """Epoch as seconds of TT since J2000.0."""
        return tt_seconds(self.epoch)

    def state_at_epoch(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """MCI position (m) and velocity (m/s) at the epoch."""
        return state_from_elements(
            self.semi_major_axis_km * 1000.0,
            self.eccentricity,
            self.inclination_deg,
            self.raan_deg,
            self.arg_periapsis_deg,
            self.mean_anomaly_deg,
        )

    @property
    def period_s(self) -> float:
        """Keplerian period at the epoch (s)."""
        return 2.0 * math.pi * math.sqrt((self.semi_major_axis_km * 1000.0) ** 3 / GM_M3_S2)


_SHIPPED_ORBITER_FILES = {"MRO": "mro.yaml", "ODY": "odyssey.yaml", "TGO": "tgo.yaml"}
_ORBITER_ALIASES = {
    "MRO": "MRO",
    "ODY": "ODY",
    "ODYSSEY": "ODY",
    "MARS ODYSSEY": "ODY",
    "TGO": "TGO",
}
SHIPPED_ORBITERS: tuple[str, ...] = tuple(_SHIPPED_ORBITER_FILES)
"""Names of the orbiters shipped as package data (``ODYSSEY`` also names ODY)."""


def shipped_orbiter_name(name: str) -> str | None:
    """The shipped orbiter a name stands for (:data:`SHIPPED_ORBITERS`), or None.

    The names :func:`load_orbiter` takes for the shipped orbiters, case-insensitive
    (``Odyssey`` and ``Mars Odyssey`` name ``ODY``); anything else is not one of them.

    Examples
    --------
    >>> shipped_orbiter_name("odyssey"), shipped_orbiter_name("Viking 1")
    ('ODY', None)
    """
    return _ORBITER_ALIASES.get(str(name).strip().upper())


def _data_path(*parts: str) -> Path:
    return Path(str(resources.files("ilp").joinpath("data", *parts)))


def _load_model(path: Path, model: type[_M], what: str) -> _M:
    """A pydantic model from a YAML file, errors naming the file and the field."""
    data = _read_yaml_mapping(path, what)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise _yaml_errors(str(path), exc) from None


def _load_orbiter_file(path: Path) -> Orbiter:
    return _load_model(path, Orbiter, "orbiter")


@cache
def _shipped_orbiter(key: str) -> Orbiter:
    return _load_orbiter_file(_data_path("orbiters", _SHIPPED_ORBITER_FILES[key]))


def load_orbiter(name_or_path: str | Path | Orbiter, base_dir: Path | None = None) -> Orbiter:
    """A shipped orbiter by name (``MRO``, ``ODY``/``Odyssey``, ``TGO``) or one from a YAML file.

    Parameters
    ----------
    name_or_path : str, Path or Orbiter
        A shipped name (case-insensitive), a path to an orbiter YAML file, or an orbiter
        (returned as is).
    base_dir : Path, optional
        Folder relative paths are taken from (default: the working directory).

    Returns
    -------
    Orbiter

    Raises
    ------
    InputError
        If the name is unknown and no such file exists, or the file is bad (the message names
        the file and the field).
    """
    if isinstance(name_or_path, Orbiter):
        return name_or_path
    key = _ORBITER_ALIASES.get(str(name_or_path).strip().upper())
    if key is not None and not isinstance(name_or_path, Path):
        return _shipped_orbiter(key)
    path = Path(name_or_path)
    if base_dir is not None and not path.is_absolute():
        path = base_dir / path
    if not path.is_file():
        raise InputError(
            f"unknown orbiter {str(name_or_path)!r}: not one of {', '.join(SHIPPED_ORBITERS)} "
            "(or Odyssey) and not an orbiter YAML file"
        )
    return _load_orbiter_file(path)


# --------------------------------------------------------------------------------------------
# Propagation: modified Chebyshev–Picard iteration with Mars J2
# --------------------------------------------------------------------------------------------


def _acceleration(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """Point-mass + J2 gravity (m/s²) at MCI positions of shape (..., 3)."""
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    r2 = x * x + y * y + z * z
    k = -GM_M3_S2 / (r2 * np.sqrt(r2))
    f = 1.5 * J2 * MARS_EQUATORIAL_RADIUS_M**2 / r2
    z2 = 5.0 * z * z / r2
    a = np.empty_like(r)
    horizontal = k * (1.0 + f * (1.0 - z2))
    a[..., 0] = horizontal * x
    a[..., 1] = horizontal * y
    a[..., 2] = k * z * (1.0 + f * (3.0 - z2))
    return a


@cache
def _picard_matrices(n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """CGL nodes on [-1, 1] and the matrix taking node values of f to those of ∫_{-1}^τ f."""
    tau = -np.cos(np.pi * np.arange(n + 1) / n)
    fit = np.linalg.inv(cheb.chebvander(tau, n))
    integrate = np.zeros((n + 2, n + 1))
    for k in range(n + 1):
        unit = np.zeros(n + 1)
        unit[k] = 1.0
        integrate[:, k] = cheb.chebint(unit, lbnd=-1.0)
    return tau, cheb.chebvander(tau, n + 1) @ integrate @ fit


def _kepler_guess(
    r0: NDArray[np.float64], v0: NDArray[np.float64], dt: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Two-body positions at offsets dt (shape (m, k)) from states r0, v0 (shape (m, 3))."""
    # Lagrange f and g in terms of the eccentric anomaly change, vectorised over orbiters.
    rn = np.linalg.norm(r0, axis=-1, keepdims=True)
    vn2 = np.sum(v0 * v0, axis=-1, keepdims=True)
    a = 1.0 / (2.0 / rn - vn2 / GM_M3_S2)
    n = np.sqrt(GM_M3_S2 / a**3)
    sigma = np.sum(r0 * v0, axis=-1, keepdims=True) / np.sqrt(GM_M3_S2 * a)  # e sin E0
    ecos = 1.0 - rn / a  # e cos E0
    dm = n * dt
    de = dm.copy()
    for _ in range(20):  # Kepler's equation in dE: dM = dE - ecos sin dE + sigma (1 - cos dE)
        sin_de, cos_de = np.sin(de), np.cos(de)
        step = (de - ecos * sin_de + sigma * (1.0 - cos_de) - dm) / (
            1.0 - ecos * cos_de + sigma * sin_de
        )
        de = de - step
        if float(np.max(np.abs(step))) < 1e-12:
            break
    f = 1.0 - a / rn * (1.0 - np.cos(de))
    g = dt + (np.sin(de) - de) / n
    return np.asarray(f[..., None] * r0[:, None, :] + g[..., None] * v0[:, None, :])


def _picard_segments(
    r0: NDArray[np.float64], v0: NDArray[np.float64], lengths_s: NDArray[np.float64], count: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Propagate m states over ``count`` consecutive segments of (signed) ``lengths_s`` each.

    Returns node positions and velocities, shape (m, count, N + 1, 3).
    """
    tau, integ = _picard_matrices(_N_NODES)
    m = r0.shape[0]
    xs = np.empty((m, count, _N_NODES + 1, 3))
    vs = np.empty_like(xs)
    half = (0.5 * lengths_s)[:, None, None]
    offsets = (tau[None, :] + 1.0) * (0.5 * lengths_s)[:, None]
    r, v = r0.copy(), v0.copy()
    for k in range(count):
        x = _kepler_guess(r, v, offsets)
        for _ in range(_PICARD_MAX_ITER):
            vel = v[:, None, :] + half * (integ @ _acceleration(x))
            x_new = r[:, None, :] + half * (integ @ vel)
            moved = float(np.max(np.abs(x_new - x)))
            x = x_new
            if moved < _PICARD_TOL_M:
                break
        else:  # pragma: no cover - only for orbits far outside the supported range
            raise InputError(
                f"orbit propagation did not converge in {_PICARD_MAX_ITER} iterations "
                "(is the orbit far from a low Mars orbit?)"
            )
        vel = v[:, None, :] + half * (integ @ _acceleration(x))
        xs[:, k], vs[:, k] = x, vel
        r, v = x[:, -1].copy(), vel[:, -1].copy()
    return xs, vs


@dataclass(frozen=True)
class Ephemeris:
    """A dense J2 ephemeris of one orbiter: Chebyshev series on consecutive segments.

    Build it with :func:`ephemeris`. Attributes are read-only arrays.

    Attributes
    ----------
    name : str
        Orbiter name.
    t0_tt_s : float
        Start of the first segment (TT s since J2000.0).
    segment_s : float
        Length of each segment (s).
    position_coef : ndarray of shape (K, N + 1, 3)
        Chebyshev coefficients of the MCI position (m) on each segment.
    velocity_coef : ndarray of shape (K, N + 1, 3)
        Same for the velocity (m/s).
    """

    name: str
    t0_tt_s: float
    segment_s: float
    position_coef: NDArray[np.float64] = field(repr=False)
    velocity_coef: NDArray[np.float64] = field(repr=False)

    @property
    def t1_tt_s(self) -> float:
        """End of the last segment (TT s since J2000.0)."""
        return self.t0_tt_s + self.segment_s * self.position_coef.shape[0]

    def _locate(self, t_tt_s: npt.ArrayLike) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        t = np.asarray(t_tt_s, dtype=np.float64)
        u = (t - self.t0_tt_s) / self.segment_s
        n_seg = self.position_coef.shape[0]
        if np.any(~np.isfinite(u)) or np.any(u < -1e-9) or np.any(u > n_seg + 1e-9):
            raise InputError(
                f"times outside the ephemeris of {self.name} "
                f"[{utc_datetime(self.t0_tt_s).isoformat()}, "
                f"{utc_datetime(self.t1_tt_s).isoformat()}]"
            )
        seg = np.clip(np.floor(u).astype(np.intp), 0, n_seg - 1)
        return seg, 2.0 * (u - seg) - 1.0

    def _evaluate(self, coef: NDArray[np.float64], t_tt_s: npt.ArrayLike) -> NDArray[np.float64]:
        seg, tau = self._locate(t_tt_s)
        # Clenshaw recurrence, gathering each segment's coefficient per order.
        two_tau = (2.0 * tau)[..., None]
        b1 = np.zeros((*tau.shape, 3))
        b2 = np.zeros_like(b1)
        for k in range(coef.shape[1] - 1, 0, -1):
            b1, b2 = two_tau * b1 - b2 + coef[seg, k], b1
        return np.asarray(tau[..., None] * b1 - b2 + coef[seg, 0])

    def position(self, t_tt_s: npt.ArrayLike) -> NDArray[np.float64]:
        """MCI position (m), shape (..., 3), at TT times of shape (...)."""
        return self._evaluate(self.position_coef, t_tt_s)

    def velocity(self, t_tt_s: npt.ArrayLike) -> NDArray[np.float64]:
        """MCI velocity (m/s), shape (..., 3), at TT times of shape (...)."""
        return self._evaluate(self.velocity_coef, t_tt_s)

    def position_on_grid(self, step_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Positions at ``t0 + j step_s`` over the whole ephemeris, by one matrix product.

        ``segment_s`` must be a whole multiple of ``step_s``.

        Returns
        -------
        t_tt_s : ndarray of shape (M,)
        r_mci_m : ndarray of shape (M, 3)
        """
        per = round(self.segment_s / step_s)
        if per < 1 or abs(per * step_s - self.segment_s) > 1e-9 * self.segment_s:
            raise InputError(f"step_s={step_s} must divide the segment ({self.segment_s} s)")
        tau = -1.0 + 2.0 * np.arange(per) / per
        vander = cheb.chebvander(tau, self.position_coef.shape[1] - 1)
        r = np.matmul(vander, self.position_coef).reshape(-1, 3)
        t = self.t0_tt_s + step_s * np.arange(r.shape[0])
        return t, r


#: Spacing of the cached states each orbiter is propagated through from its epoch (s).
_CHECKPOINT_S = 86400.0
#: Cached states on each orbiter's checkpoint grid: key -> {k: (r, v) at epoch + k day}.
_CHECKPOINTS: dict[str, dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]] = {}


def _checkpoint(orbiter: Orbiter, k: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """State at ``epoch + k * _CHECKPOINT_S``, propagated day by day from the epoch and kept.

    Every call reaches a given checkpoint along the same chain of days, so a pass prediction
    does not depend on which predictions were made before it; a flight asking for passes
    again and again only propagates the days it has not reached yet.
    """
    key = orbiter.model_dump_json()
    known = _CHECKPOINTS.setdefault(key, {0: orbiter.state_at_epoch()})
    step = 1 if k >= 0 else -1
    j = k
    while j not in known:
        j -= step
    r, v = known[j]
    n_seg = math.ceil(_CHECKPOINT_S / SEGMENT_S)
    while j != k:
        xs, vs = _picard_segments(
            r[None, :], v[None, :], np.array([step * _CHECKPOINT_S / n_seg]), n_seg
        )
        r, v = xs[0, -1, -1].copy(), vs[0, -1, -1].copy()
        j += step
        known[j] = (r, v)
    return r, v


def _ephemerides(orbiters: Sequence[Orbiter], t0_tt_s: float, t1_tt_s: float) -> list[Ephemeris]:
    """Ephemerides of several orbiters on the common segment grid starting at t0."""
    if not t1_tt_s > t0_tt_s:
        raise InputError("the propagation span must have end > start")
    # Leg 1: each orbiter from its last checkpoint before t0 to t0, all in the same number of
    # (unequal) segments.
    ks = [math.trunc((t0_tt_s - o.epoch_tt_s) / _CHECKPOINT_S) for o in orbiters]
    states = [_checkpoint(o, k) for o, k in zip(orbiters, ks, strict=True)]
    r0 = np.array([s[0] for s in states])
    v0 = np.array([s[1] for s in states])
    gaps = np.array(
        [t0_tt_s - (o.epoch_tt_s + k * _CHECKPOINT_S) for o, k in zip(orbiters, ks, strict=True)]
    )
    n_leg = math.ceil(float(np.max(np.abs(gaps))) / SEGMENT_S)
    if n_leg > 0:
        lengths = gaps / n_leg
        moving = lengths != 0.0
        # An orbiter already at t0 is stepped too (the rows go together); its result is unused.
        lengths = np.where(moving, lengths, SEGMENT_S)
        xs, vs = _picard_segments(r0, v0, lengths, n_leg)
        r0 = np.where(moving[:, None], xs[:, -1, -1], r0)
        v0 = np.where(moving[:, None], vs[:, -1, -1], v0)
    # Leg 2: the common grid over the span, kept as Chebyshev series.
    count = max(1, math.ceil((t1_tt_s - t0_tt_s) / SEGMENT_S - 1e-9))
    xs, vs = _picard_segments(r0, v0, np.full(len(orbiters), SEGMENT_S), count)
    tau, _ = _picard_matrices(_N_NODES)
    fit = np.linalg.inv(cheb.chebvander(tau, _N_NODES))
    return [
        Ephemeris(
            name=o.name,
            t0_tt_s=t0_tt_s,
            segment_s=SEGMENT_S,
            position_coef=np.matmul(fit, xs[i]),
            velocity_coef=np.matmul(fit, vs[i]),
        )
        for i, o in enumerate(orbiters)
    ]


def ephemeris(orbiter: Orbiter | str | Path, start: datetime, end: datetime) -> Ephemeris:
    """A dense J2 ephemeris of an orbiter covering [start, end].

    The orbit is integrated from the elements' epoch (before or after the span) to ``start``,
    then over the span.

    Parameters
    ----------
    orbiter : Orbiter, str or Path
        An orbiter or what :func:`load_orbiter` accepts.
    start, end : datetime
        Timezone-aware UTC instants, ``end > start``.

    Returns
    -------
    Ephemeris
    """
    (eph,) = _ephemerides([load_orbiter(orbiter)], tt_seconds(start), tt_seconds(end))
    return eph


def propagate(orbiter: Orbiter | str | Path, t_tt_s: npt.ArrayLike) -> NDArray[np.float64]:
    """MCI positions (m) of an orbiter at TT times, integrating Mars point mass + J2.

    Parameters
    ----------
    orbiter : Orbiter, str or Path
        An orbiter or what :func:`load_orbiter` accepts.
    t_tt_s : array_like of shape (...)
        Seconds of TT since J2000.0; any order, before or after the epoch.

    Returns
    -------
    ndarray of shape (..., 3)
        Positions in the MCI frame (m).
    """
    orb = load_orbiter(orbiter)
    t = check.finite_array("t_tt_s", t_tt_s)
    if t.size == 0:
        return np.empty((*t.shape, 3))
    t0, t1 = float(t.min()), float(t.max())
    (eph,) = _ephemerides([orb], t0, max(t1, t0 + 1.0))
    return eph.position(t)


# --------------------------------------------------------------------------------------------
# Sites and elevation
# --------------------------------------------------------------------------------------------

SiteTrack = Callable[
    [NDArray[np.float64]],
    tuple[npt.ArrayLike, npt.ArrayLike, npt.ArrayLike],
]
"""A moving site: ``track(t_tt_s) -> (lat_deg, lon_deg, alt_m)``, vectorised over times."""

Site = tuple[float, float, float] | SiteTrack
"""A fixed site ``(lat_deg, lon_deg, alt_m)`` or a :data:`SiteTrack`."""


def ellipsoid_height_m(lat_deg: float, alt_above_sphere_m: float) -> float:
    """Height above the IAU 2015 ellipsoid of a point given above the IAU 2015 sphere.

    The flight's altitudes are above the sphere (the datum of its DEMs); the pass geometry
    wants them above the ellipsoid (this module). Along the radius, which is within 0.3° of
    the ellipsoid's normal on Mars: a metre-level approximation, far below what a pass needs.
    """
    a, b = MARS_EQUATORIAL_RADIUS_M, MARS_POLAR_RADIUS_M
    phi = math.radians(lat_deg)
    r_ellipsoid = a * b / math.hypot(b * math.cos(phi), a * math.sin(phi))
    return MARS_RADIUS_M + alt_above_sphere_m - r_ellipsoid


def drift_track(
    lat_deg: float, lon_deg: float, alt_m: float, t0: datetime, speed_mps: float, toward_deg: float
) -> SiteTrack:
    """A track drifting at constant speed on a sphere: the mission's forecast of its path.

    The track a flight predicts its passes over (from its start, and again from each
    position estimate), and the shell's comms timeline over a planned track.

    Parameters
    ----------
    lat_deg, lon_deg, alt_m : float
        Where the balloon is at ``t0`` (areocentric latitude, east longitude, height above
        the IAU 2015 sphere); the track gives heights above the ellipsoid, as passes want.
    t0 : datetime
        The time of that position.
    speed_mps, toward_deg : float
        Drift speed and the direction it goes toward, degrees clockwise from north.
    """
    t0_tt = tt_seconds(t0)
    north = speed_mps * math.cos(math.radians(toward_deg))
    east = speed_mps * math.sin(math.radians(toward_deg))
    coslat = max(math.cos(math.radians(lat_deg)), 1e-3)
    height = ellipsoid_height_m(lat_deg, alt_m)

    def track(t_tt_s: Any) -> tuple[Any, Any, Any]:
        dt = np.asarray(t_tt_s, float) - t0_tt
        lat = lat_deg + np.degrees(north * dt / MARS_RADIUS_M)
        lon = lon_deg + np.degrees(east * dt / (MARS_RADIUS_M * coslat))
        return np.clip(lat, -89.9, 89.9), (lon + 180.0) % 360.0 - 180.0, np.full_like(dt, height)

    return track


def parse_site(text: str, what: str = "site") -> tuple[float, float, float]:
    """A fixed site written ``LAT,LON,ALT_M``: the form a command line or a config gives.

    Parameters
    ----------
    text : str
        Planetocentric latitude and east longitude (deg) and altitude (m), comma-separated,
        e.g. ``"40,10,3000"``.
    what : str, optional
        Its name in the messages (``"--site"`` for the command's option).

    Returns
    -------
    (lat_deg, lon_deg, alt_m) : tuple of float
        A fixed :data:`Site`.

    Raises
    ------
    InputError
        Not three numbers, a latitude outside [-90, 90] or a value that is not finite.

    Examples
    --------
    >>> parse_site("40,10,3000")
    (40.0, 10.0, 3000.0)
    """
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"{what} must be LAT,LON,ALT_M (three numbers), got {text!r}") from None
    if not all(math.isfinite(v) for v in (lat, lon, alt)) or abs(lat) > 90:
        raise InputError(f"{what} latitude must be in [-90, 90] and all finite, got {text!r}")
    return lat, lon, alt


def site_ecef(
    lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, alt_m: npt.ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Body-fixed position and up (ellipsoid normal) of sites above the IAU 2015 ellipsoid.

    Parameters
    ----------
    lat_deg : array_like
        Planetocentric latitude of the site's foot on the ellipsoid (deg), in [-90, 90].
    lon_deg : array_like
        East longitude (deg).
    alt_m : array_like
        Altitude along the ellipsoid normal (m).

    Returns
    -------
    p_ecef_m : ndarray of shape (..., 3)
        Position (m).
    up_ecef : ndarray of shape (..., 3)
        Unit normal of the ellipsoid at the foot.
    """
    lat = check.finite_array("site lat_deg", lat_deg)
    lon = check.finite_array("site lon_deg", lon_deg)
    alt = check.finite_array("site alt_m", alt_m)
    bad_lat = np.abs(lat) > 90.0
    if np.any(bad_lat):
        raise InputError(f"site lat_deg must be in [-90, 90], got {float(lat[bad_lat].flat[0])!r}")
    a, b = MARS_EQUATORIAL_RADIUS_M, MARS_POLAR_RADIUS_M
    lat_c, lon_r = np.radians(lat), np.radians(lon)
    # Planetographic latitude of the foot: tan(graphic) = (a/b)² tan(centric).
    lat_g = np.arctan2((a / b) ** 2 * np.sin(lat_c), np.cos(lat_c))
    cg, sg = np.cos(lat_g), np.sin(lat_g)
    e2 = 1.0 - (b / a) ** 2
    nu = a / np.sqrt(1.0 - e2 * sg * sg)
    cl, sl = np.cos(lon_r), np.sin(lon_r)
    p = np.stack(
        [(nu + alt) * cg * cl, (nu + alt) * cg * sl, (nu * (1.0 - e2) + alt) * sg], axis=-1
    )
    up = np.stack([cg * cl, cg * sl, sg * np.ones_like(cl)], axis=-1)
    return p, up


def _site_arrays(
    site: Site, t_tt_s: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    if callable(site):
        try:
            lat, lon, alt = site(t_tt_s)
            lat, lon, alt = np.broadcast_arrays(
                np.asarray(lat, dtype=np.float64),
                np.asarray(lon, dtype=np.float64),
                np.asarray(alt, dtype=np.float64),
                t_tt_s,
            )[:3]
        except (TypeError, ValueError) as exc:
            raise InputError(
                f"the site track must return (lat_deg, lon_deg, alt_m) arrays shaped like its "
                f"{t_tt_s.shape} times: {exc}"
            ) from exc
        return site_ecef(lat, lon, alt)
    try:
        lat0, lon0, alt0 = (float(v) for v in site)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"site must be (lat_deg, lon_deg, alt_m) or a callable track, got {site!r}"
        ) from exc
    p, up = site_ecef(lat0, lon0, alt0)
    return p, up


def _look(
    r_mci: NDArray[np.float64], t_tt_s: NDArray[np.float64], site: Site
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Elevation (deg), range (m), and the ECEF line of sight and orbiter position."""
    r_bf = mars_fixed_from_inertial(t_tt_s, r_mci)
    p, up = _site_arrays(site, t_tt_s)
    los = r_bf - p
    rng = np.linalg.norm(los, axis=-1)
    sin_el = np.sum(los * up, axis=-1) / rng
    return np.degrees(np.arcsin(np.clip(sin_el, -1.0, 1.0))), rng, los, r_bf


def elevation_deg(
    orbiter: Orbiter | str | Path | Ephemeris, site: Site, t_tt_s: npt.ArrayLike
) -> NDArray[np.float64]:
    """Elevation (deg) of an orbiter above a site's horizon at TT times.

    Parameters
    ----------
    orbiter : Orbiter, str, Path or Ephemeris
        The orbiter (propagated over the times), or an ephemeris covering them.
    site : (lat_deg, lon_deg, alt_m) or SiteTrack
        A fixed site or a moving one (see :data:`SiteTrack`).
    t_tt_s : array_like of shape (...)
        Seconds of TT since J2000.0.

    Returns
    -------
    ndarray of shape (...)
        Elevation above the plane normal to the ellipsoid normal (deg), in [-90, 90].
    """
    t = np.asarray(t_tt_s, dtype=np.float64)
    r = orbiter.position(t) if isinstance(orbiter, Ephemeris) else propagate(orbiter, t)
    return _look(r, t, site)[0]


# --------------------------------------------------------------------------------------------
# Antennas and the link budget
# --------------------------------------------------------------------------------------------


class AntennaPattern(_Model):
    """An axisymmetric gain pattern: gain (dBi) against the angle off boresight.

    Gains between table angles are interpolated linearly in dB; beyond the last angle the last
    gain holds.

    Attributes
    ----------
    name : str
    off_boresight_deg : list of float
        Strictly increasing angles (deg) from 0 to at most 180, the first being 0.
    gain_dbi : list of float
        Gain (dBi) at each angle.
    """

    name: Annotated[str, Field(min_length=1)]
    off_boresight_deg: Annotated[
        list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=2)
    ]
    gain_dbi: Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=2)]

    @model_validator(mode="after")
    def _table(self) -> Self:
        angles = self.off_boresight_deg
        if len(self.gain_dbi) != len(angles):
            raise ValueError(
                f"gain_dbi has {len(self.gain_dbi)} values but off_boresight_deg has {len(angles)}"
            )
        if angles[0] != 0.0 or angles[-1] > 180.0 or np.any(np.diff(angles) <= 0):
            raise ValueError("off_boresight_deg must increase strictly from 0 to at most 180")
        return self

    def gain(self, off_boresight_deg: npt.ArrayLike) -> NDArray[np.float64]:
        """Gain (dBi) at angles off boresight (deg)."""
        return np.interp(
            np.asarray(off_boresight_deg, dtype=np.float64), self.off_boresight_deg, self.gain_dbi
        )


SHIPPED_ANTENNAS: tuple[str, ...] = ("balloon-uhf-helix", "electra-uhf-helix")
"""Antenna patterns shipped as package data."""


def load_antenna(
    name_or_path: str | Path | AntennaPattern, base_dir: Path | None = None
) -> AntennaPattern:
    """A shipped antenna pattern by name or one from a YAML file.

    Parameters
    ----------
    name_or_path : str, Path or AntennaPattern
        One of :data:`SHIPPED_ANTENNAS`, a YAML file with ``name``, ``off_boresight_deg`` and
        ``gain_dbi``, or a pattern (returned as is).
    base_dir : Path, optional
        Folder relative paths are taken from.

    Raises
    ------
    InputError
        Unknown name, missing file or a bad field (naming the file and the field).
    """
    if isinstance(name_or_path, AntennaPattern):
        return name_or_path
    if not isinstance(name_or_path, Path) and str(name_or_path) in SHIPPED_ANTENNAS:
        return _shipped_antenna(str(name_or_path))
    path = Path(name_or_path)
    if base_dir is not None and not path.is_absolute():
        path = base_dir / path
    if not path.is_file():
        raise InputError(
            f"unknown antenna {str(name_or_path)!r}: not one of {', '.join(SHIPPED_ANTENNAS)} "
            "and not an antenna YAML file"
        )
    return _load_antenna_file(path)


def _load_antenna_file(path: Path) -> AntennaPattern:
    return _load_model(path, AntennaPattern, "antenna")


@cache
def _shipped_antenna(name: str) -> AntennaPattern:
    return _load_antenna_file(_data_path("antennas", f"{name}.yaml"))


class LinkBudget(_Model):
    """UHF return link (balloon → orbiter) and its adaptive data rate.

    At each instant ``Eb/N0 = P_t + G_site + G_orbiter - L_fs - L - 10 log10(k T_sys R)`` (dB),
    with ``L_fs = 20 log10(4π d f / c)`` the free-space loss over the range d. The rate is the
    highest of ``rates_kbps`` whose Eb/N0 reaches ``required_ebn0_db + margin_db``, or 0 when
    none does. The site antenna's boresight is the local zenith (ellipsoid normal); the
    orbiter's is nadir (toward the centre of Mars).

    Attributes
    ----------
    frequency_hz : float
        Carrier (Hz); 401.585625 MHz, the Proximity-1 UHF return channel, by default.
    tx_power_w : float
        Balloon transmitter RF power (W).
    losses_db : float
        Cable, polarisation, pointing and implementation losses together (dB).
    system_noise_temperature_k : float
        Orbiter receiver system noise temperature, Mars in view (K).
    required_ebn0_db : float
        Eb/N0 the coding needs for the target error rate (dB); 4.8 dB: rate-1/2, K=7
        convolutional code at BER 1e-6 with implementation loss.
    margin_db : float
        Margin kept above the requirement (dB).
    rates_kbps : list of float
        The ladder of data rates (kbit/s), each in [8, 2048].
    site_antenna, orbiter_antenna : str
        Pattern names (:data:`SHIPPED_ANTENNAS`) or YAML files.
    """

    frequency_hz: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 401.585625e6
    tx_power_w: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 5.0
    losses_db: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 3.0
    system_noise_temperature_k: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 600.0
    required_ebn0_db: Annotated[float, Field(allow_inf_nan=False)] = 4.8
    margin_db: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 3.0
    rates_kbps: Annotated[list[Annotated[float, Field(ge=8, le=2048)]], Field(min_length=1)] = (
        Field(default_factory=lambda: [float(r) for r in DEFAULT_RATES_KBPS])
    )
    site_antenna: str = "balloon-uhf-helix"
    orbiter_antenna: str = "electra-uhf-helix"
    base_dir: Path | None = Field(default=None, exclude=True)

    @field_validator("rates_kbps")
    @classmethod
    def _sorted(cls, value: list[float]) -> list[float]:
        return sorted(set(value))

    def patterns(self) -> tuple[AntennaPattern, AntennaPattern]:
        """The (site, orbiter) antenna patterns, loaded from their names or files."""
        return (
            load_antenna(self.site_antenna, self.base_dir),
            load_antenna(self.orbiter_antenna, self.base_dir),
        )

    def ebn0_db(
        self,
        range_m: npt.ArrayLike,
        site_off_boresight_deg: npt.ArrayLike,
        orbiter_off_boresight_deg: npt.ArrayLike,
        rate_bps: npt.ArrayLike,
    ) -> NDArray[np.float64]:
        """Eb/N0 (dB) at a range, two off-boresight angles and a data rate (broadcast)."""
        site, orb = self.patterns()
        d = np.asarray(range_m, dtype=np.float64)
        fsl = 20.0 * np.log10(4.0 * np.pi * d * self.frequency_hz / _C_M_S)
        eirp_db = 10.0 * math.log10(self.tx_power_w) + site.gain(site_off_boresight_deg)
        c_db = eirp_db + orb.gain(orbiter_off_boresight_deg) - fsl - self.losses_db
        n0_db = _BOLTZMANN_DBW + 10.0 * math.log10(self.system_noise_temperature_k)
        return np.asarray(c_db - n0_db - 10.0 * np.log10(np.asarray(rate_bps, dtype=float)))

    def rate_bps(
        self,
        range_m: npt.ArrayLike,
        site_off_boresight_deg: npt.ArrayLike,
        orbiter_off_boresight_deg: npt.ArrayLike,
    ) -> NDArray[np.float64]:
        """The highest ladder rate (bit/s) whose margin is met, 0 where none is."""
        d = np.asarray(range_m, dtype=np.float64)
        ladder = np.asarray(self.rates_kbps) * 1000.0
        ebn0_top = self.ebn0_db(d, site_off_boresight_deg, orbiter_off_boresight_deg, 1.0)
        # Eb/N0 at rate R is ebn0_top - 10 log10 R: compare against every rung at once.
        ok = ebn0_top[..., None] - 10.0 * np.log10(ladder) >= self.required_ebn0_db + self.margin_db
        best = np.where(ok, ladder, 0.0)
        return np.asarray(best.max(axis=-1))


def load_link_budget(path: str | Path) -> LinkBudget:
    """A :class:`LinkBudget` from a YAML mapping of its fields (antenna files relative to it).

    Raises
    ------
    InputError
        If the file cannot be read or a field is bad (naming the file and field).
    """
    p = Path(path)
    data = _read_yaml_mapping(p, "link budget")
    try:
        return LinkBudget.model_validate({**data, "base_dir": p.parent})
    except ValidationError as exc:
        raise _yaml_errors(str(p), exc) from None


# --------------------------------------------------------------------------------------------
# Passes
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Pass:
    """One contact window with an orbiter and the data rate through it.

    Attributes
    ----------
    orbiter : str
        Orbiter name (or ``window`` / ``periodic`` for scenario-defined windows).
    aos, los : datetime
        Acquisition and loss of signal (UTC).
    max_elevation_deg : float or None
        Highest elevation in the pass (None for scenario-defined windows).
    t_max : datetime or None
        When it is reached.
    duration_s : float
        ``los - aos`` (s).
    profile_t_s : ndarray of shape (K + 1,)
        Profile breakpoints, seconds after ``aos``; from 0 to ``duration_s``.
    profile_rate_bps : ndarray of shape (K,)
        Data rate (bit/s) held between consecutive breakpoints.
    """

    orbiter: str
    aos: datetime
    los: datetime
    max_elevation_deg: float | None
    t_max: datetime | None
    duration_s: float
    profile_t_s: NDArray[np.float64] = field(repr=False)
    profile_rate_bps: NDArray[np.float64] = field(repr=False)

    def _seconds(self, t: datetime, name: str = "t") -> float:
        return (check.aware_datetime(name, t) - self.aos).total_seconds()

    def bytes_between(self, t0: datetime, t1: datetime) -> float:
        """Bytes the link carries between two instants (clipped to the pass).

        Parameters
        ----------
        t0, t1 : datetime
            Timezone-aware instants; 0 if ``t1 <= t0`` or they miss the pass.

        Returns
        -------
        float
            The integral of the rate profile over [t0, t1], divided by 8.
        """
        a = min(max(self._seconds(t0, "t0"), 0.0), self.duration_s)
        b = min(max(self._seconds(t1, "t1"), 0.0), self.duration_s)
        if b <= a:
            return 0.0
        edges = self.profile_t_s
        lo, hi = np.clip(edges[:-1], a, b), np.clip(edges[1:], a, b)
        return float(np.sum(self.profile_rate_bps * (hi - lo)) / 8.0)

    @property
    def bytes(self) -> int:
        """Whole bytes over the pass (the floor of :meth:`bytes_between` from AOS to LOS)."""
        return math.floor(self.bytes_between(self.aos, self.los) + 1e-6)

    def rate_at(self, t: datetime) -> float:
        """Data rate (bit/s) at an instant (0 outside the pass)."""
        s = self._seconds(t)
        if s < 0 or s >= self.duration_s:
            return 0.0
        k = int(np.searchsorted(self.profile_t_s, s, side="right")) - 1
        return float(self.profile_rate_bps[min(k, self.profile_rate_bps.size - 1)])

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready summary used by ``ilp passes --json``."""
        return {
            "orbiter": self.orbiter,
            "aos": _iso(self.aos),
            "los": _iso(self.los),
            "max_elevation_deg": self.max_elevation_deg,
            "t_max": None if self.t_max is None else _iso(self.t_max),
            "duration_s": self.duration_s,
            "bytes": self.bytes,
        }


def _iso(t: datetime) -> str:
    return t.astimezone(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _as_orbiters(orbiters: Orbiter | str | Path | Iterable[Orbiter | str | Path]) -> list[Orbiter]:
    if isinstance(orbiters, (Orbiter, str, Path)):
        return [load_orbiter(orbiters)]
    out = [load_orbiter(o) for o in orbiters]
    if not out:
        raise InputError("give at least one orbiter")
    return out


def _check_span(start: datetime, end: datetime) -> tuple[float, float]:
    t0, t1 = tt_seconds(start), tt_seconds(end)
    if not t1 > t0:
        raise InputError(f"end {end.isoformat()} must be after start {start.isoformat()}")
    return t0, t1


def find_passes(
    orbiters: Orbiter | str | Path | Iterable[Orbiter | str | Path],
    site: Site,
    start: datetime,
    end: datetime,
    min_elevation_deg: float = 10.0,
    link: LinkBudget | None = None,
    *,
    step_s: float = 30.0,
    rate_step_s: float = 5.0,
) -> list[Pass]:
    """Passes of relay orbiters above an elevation mask over a fixed or moving site.

    Parameters
    ----------
    orbiters : Orbiter, name, path, or an iterable of them
        The relay orbiters.
    site : (lat_deg, lon_deg, alt_m) or SiteTrack
        The balloon: a fixed site or its predicted track (planetocentric latitude on the IAU
        2015 ellipsoid, east longitude, altitude along the normal).
    start, end : datetime
        The span (timezone-aware). A pass already in progress at ``start`` (or still at
        ``end``) is clipped there.
    min_elevation_deg : float, optional
        Elevation mask (deg), in [-5, 90). Default 10.
    link : LinkBudget, optional
        The link; the default :class:`LinkBudget` if None.
    step_s : float, optional
        Coarse elevation sampling (s); it must divide :data:`SEGMENT_S`. A pass longer than
        ``step_s`` is never missed; shorter ones are caught when a sampled local maximum comes
        within 2° of the mask.
    rate_step_s : float, optional
        Spacing of the rate profile (s). Each interval gets the lower of the rates at its ends.

    Returns
    -------
    list of Pass
        Sorted by AOS.

    Raises
    ------
    InputError
        Bad orbiter, site, span or parameters.
    """
    check.in_range("min_elevation_deg", min_elevation_deg, -5, 90, high_open=True)
    check.positive("rate_step_s", rate_step_s)
    if not callable(site):
        site_ecef(*_site_tuple(site))  # validate a fixed site before any work
    orbs = _as_orbiters(orbiters)
    link = link or LinkBudget()
    t0, t1 = _check_span(start, end)
    ephs = _ephemerides(orbs, t0, t1)
    passes: list[Pass] = []
    for eph in ephs:
        passes.extend(_passes_of(eph, site, t0, t1, min_elevation_deg, link, step_s, rate_step_s))
    passes.sort(key=lambda p: (p.aos, p.orbiter))
    return passes


def _site_tuple(site: Any) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in site)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"site must be (lat_deg, lon_deg, alt_m) or a callable track, got {site!r}"
        ) from exc
    return lat, lon, alt


# Absolute time tolerances (s); the relative ones are off because t_tt_s is ~1e9.
_ROOT_TOL = {"xatol": 1e-3, "xrtol": 0.0}
_MAX_TOL = {"xatol": 1e-2, "xrtol": 0.0, "fatol": 1e-9, "frtol": 0.0}


def _passes_of(
    eph: Ephemeris,
    site: Site,
    t0: float,
    t1: float,
    mask: float,
    link: LinkBudget,
    step_s: float,
    rate_step_s: float,
) -> list[Pass]:
    t_grid, r_grid = eph.position_on_grid(step_s)
    keep = t_grid < t1
    # The grid starts at t0; close it with the end of the span.
    t = np.concatenate([t_grid[keep], [t1]])
    r = np.concatenate([r_grid[keep], eph.position(np.array([t1]))])
    el = _look(r, t, site)[0] - mask

    def f(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(_look(eph.position(x), x, site)[0] - mask)

    # Grazing passes shorter than a step: a sampled local maximum just below the mask.
    interior = (
        np.flatnonzero(
            (el[1:-1] > el[:-2]) & (el[1:-1] >= el[2:]) & (el[1:-1] <= 0) & (el[1:-1] > -2.0)
        )
        + 1
    )
    extra_t: list[float] = []
    if interior.size:
        res = elementwise.find_minimum(
            lambda x: -f(x),
            (t[interior - 1], t[interior], t[interior + 1]),
            tolerances={"xatol": 1e-3, "xrtol": 0.0},
        )
        up = res.success & (-res.f_x > 0)
        extra_t = list(res.x[up])
    if extra_t:
        t_all = np.concatenate([t, extra_t])
        el_all = np.concatenate([el, f(np.asarray(extra_t))])
        order = np.argsort(t_all, kind="stable")
        t, el = t_all[order], el_all[order]
    above = el > 0
    rises = np.flatnonzero(~above[:-1] & above[1:])
    sets = np.flatnonzero(above[:-1] & ~above[1:])
    aos = np.empty(0)
    los = np.empty(0)
    if rises.size:
        aos = elementwise.find_root(f, (t[rises], t[rises + 1]), tolerances=_ROOT_TOL).x
    if sets.size:
        los = elementwise.find_root(f, (t[sets], t[sets + 1]), tolerances=_ROOT_TOL).x
    if above[0]:
        aos = np.concatenate([[t[0]], aos])
    if above[-1]:
        los = np.concatenate([los, [t[-1]]])
    if aos.size != los.size:  # pragma: no cover - guarded by the construction above
        raise RuntimeError("unpaired rise and set")
    if aos.size == 0:
        return []
    # Maximum elevation: bracket with the best sample inside each pass.
    x0 = np.empty_like(aos)
    for i, (a, b) in enumerate(zip(aos, los, strict=True)):
        inside = (t > a) & (t < b)
        x0[i] = t[inside][np.argmax(el[inside])] if inside.any() else 0.5 * (a + b)
    lo = np.array([max(a, x - step_s) for a, x in zip(aos, x0, strict=True)])
    hi = np.array([min(b, x + step_s) for b, x in zip(los, x0, strict=True)])
    x0 = np.clip(x0, lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))
    res = elementwise.find_minimum(lambda x: -f(x), (lo, x0, hi), tolerances=_MAX_TOL)
    # A pass clipped at the span's ends may peak at the clip: keep the best of the three.
    candidates = np.stack([np.where(res.success, res.x, x0), aos, los])
    values = f(candidates.ravel()).reshape(candidates.shape)
    best = np.argmax(values, axis=0)
    columns = np.arange(aos.size)
    t_max = candidates[best, columns]
    el_max = values[best, columns] + mask
    return _with_profiles(eph, site, aos, los, t_max, el_max, link, rate_step_s)


def _with_profiles(
    eph: Ephemeris,
    site: Site,
    aos: NDArray[np.float64],
    los: NDArray[np.float64],
    t_max: NDArray[np.float64],
    el_max: NDArray[np.float64],
    link: LinkBudget,
    rate_step_s: float,
) -> list[Pass]:
    """Passes with their rate profiles, all evaluated in one vectorised call."""
    # Round AOS and LOS to the datetimes' microseconds first so duration_s is los - aos exactly.
    aos_dts = [utc_datetime(float(a)) for a in aos]
    los_dts = [utc_datetime(float(b)) for b in los]
    aos = np.array([tt_seconds(a) for a in aos_dts])
    durations = np.array([(b - a).total_seconds() for a, b in zip(aos_dts, los_dts, strict=True)])
    counts = np.maximum(1, np.ceil(durations / rate_step_s - 1e-9).astype(np.intp))
    edges = [
        np.minimum(np.arange(n + 1) * rate_step_s, d)
        for n, d in zip(counts, durations, strict=True)
    ]
    t = np.concatenate([a + e for a, e in zip(aos, edges, strict=True)])
    el, rng, los_vec, r_bf = _look(eph.position(t), t, site)
    # Orbiter boresight is nadir, -r_bf; the site lies along -los_vec from the orbiter.
    cos_nadir = np.sum(los_vec * r_bf, axis=-1) / (rng * np.linalg.norm(r_bf, axis=-1))
    orbiter_off = np.degrees(np.arccos(np.clip(cos_nadir, -1.0, 1.0)))
    rate_all = link.rate_bps(rng, 90.0 - el, orbiter_off)
    out = []
    start = 0
    for i, e in enumerate(edges):
        rate = rate_all[start : start + e.size]
        start += e.size
        out.append(
            Pass(
                orbiter=eph.name,
                aos=aos_dts[i],
                los=los_dts[i],
                max_elevation_deg=float(el_max[i]),
                t_max=utc_datetime(float(t_max[i])),
                duration_s=float(durations[i]),
                profile_t_s=e,
                profile_rate_bps=np.minimum(rate[:-1], rate[1:]),
            )
        )
    return out


# --------------------------------------------------------------------------------------------
# Scenario comms section
# --------------------------------------------------------------------------------------------


class FixedWindow(_Model):
    """A comms window given by the scenario: AOS, LOS and a constant rate."""

    aos: AwareDatetime
    los: AwareDatetime
    rate_kbps: Annotated[float, Field(gt=0, le=2048)]

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if not self.los > self.aos:
            raise ValueError("los must be after aos")
        return self


class PeriodicWindows(_Model):
    """Windows repeating every ``period_s`` from ``first_aos``, each ``duration_s`` long."""

    first_aos: AwareDatetime
    period_s: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    duration_s: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    rate_kbps: Annotated[float, Field(gt=0, le=2048)]

    @model_validator(mode="after")
    def _fits(self) -> Self:
        if self.duration_s > self.period_s:
            raise ValueError("duration_s must not exceed period_s")
        return self


class CommsConfig(_Model):
    """The comms section of a scenario: exactly one of ``orbiters``, ``windows``, ``periodic``.

    Attributes
    ----------
    orbiters : list of str, optional
        Orbiter names or YAML files: passes are predicted over the balloon's track.
    min_elevation_deg : float
        Elevation mask (deg) for predicted passes.
    link : LinkBudget
        Link parameters and antenna tables for predicted passes.
    windows : list of FixedWindow, optional
        A fixed list of windows.
    periodic : PeriodicWindows, optional
        A periodic rule.
    """

    orbiters: Annotated[list[Annotated[str, Field(min_length=1)]], Field(min_length=1)] | None = (
        None
    )
    min_elevation_deg: Annotated[float, Field(ge=-5, lt=90)] = 10.0
    link: LinkBudget = Field(default_factory=LinkBudget)
    windows: list[FixedWindow] | None = None
    periodic: PeriodicWindows | None = None

    @model_validator(mode="after")
    def _one_source(self) -> Self:
        given = [k for k in ("orbiters", "windows", "periodic") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of orbiters, windows or periodic, got "
                + (", ".join(given) if given else "none")
            )
        return self


def _constant_pass(name: str, aos: datetime, los: datetime, rate_kbps: float) -> Pass:
    duration = (los - aos).total_seconds()
    return Pass(
        orbiter=name,
        aos=aos,
        los=los,
        max_elevation_deg=None,
        t_max=None,
        duration_s=duration,
        profile_t_s=np.array([0.0, duration]),
        profile_rate_bps=np.array([rate_kbps * 1000.0]),
    )


def comms_passes(
    config: CommsConfig,
    site: Site,
    start: datetime,
    end: datetime,
    base_dir: Path | None = None,
) -> list[Pass]:
    """The passes a scenario's comms section gives over [start, end].

    Parameters
    ----------
    config : CommsConfig
        The comms section.
    site : (lat_deg, lon_deg, alt_m) or SiteTrack
        The balloon (used for predicted passes only).
    start, end : datetime
        The span (timezone-aware). Windows overlapping it are clipped to it.
    base_dir : Path, optional
        Folder relative orbiter and antenna files are taken from (the scenario's folder).

    Returns
    -------
    list of Pass
        Sorted by AOS.
    """
    _check_span(start, end)
    if config.orbiters is not None:
        orbs = [load_orbiter(o, base_dir) for o in config.orbiters]
        link = (
            config.link
            if base_dir is None
            else config.link.model_copy(update={"base_dir": config.link.base_dir or base_dir})
        )
        return find_passes(orbs, site, start, end, config.min_elevation_deg, link)
    spans: list[tuple[str, datetime, datetime, float]] = []
    if config.windows is not None:
        spans = [("window", w.aos, w.los, w.rate_kbps) for w in config.windows]
    elif config.periodic is not None:
        rule = config.periodic
        k0 = max(0, math.floor((start - rule.first_aos).total_seconds() / rule.period_s))
        k = k0
        while True:
            aos = rule.first_aos + timedelta(seconds=k * rule.period_s)
            if aos >= end:
                break
            spans.append(
                ("periodic", aos, aos + timedelta(seconds=rule.duration_s), rule.rate_kbps)
            )
            k += 1
    out = [
        _constant_pass(name, max(aos, start), min(los, end), rate)
        for name, aos, los, rate in spans
        if los > start and aos < end
    ]
    out.sort(key=lambda p: p.aos)
    return out
