"""Mars as a body: constants, reference frames, the flight plane and solar time.

Frames and conventions used throughout ILP:

* **Geographic**: planetocentric latitude and east-positive longitude in degrees on the IAU
  2015 Mars sphere (``IAU_2015:49900``, radius :data:`MARS_RADIUS_M`). Every height in ILP is
  metres above that sphere.
* **ECEF** (body-fixed, Mars-centred, Mars-fixed): x toward (lat 0, lon 0), z toward the north
  pole, y completing the right-handed triad; metres.
* **ENU**: local east-north-up about a site on the sphere (up is the sphere normal); metres.
* **Flight plane**: a conformal stereographic projection of the sphere centred on the flight
  origin (x east, y north, metres, scale 1 at the origin), see :func:`flight_plane_crs`.
* **ICRF**: the inertial frame of the IAU rotation model, see :func:`R_bodyfixed_from_icrf`.

Solar time and the Sun's position follow the Mars24 algorithm (Allison & McEwen 2000,
*Planet. Space Sci.* 48, 215-235, as revised on the NASA GISS page "Mars24 Sunclock:
Algorithm and Worked Examples", https://www.giss.nasa.gov/tools/mars24/help/algorithm.html).
Mars24 states longitudes positive west in places; every longitude here is positive east.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import cache

import numpy as np
import numpy.typing as npt
import pyproj
from numpy.typing import NDArray
from pyproj.crs import GeocentricCRS, ProjectedCRS
from pyproj.crs.coordinate_operation import StereographicConversion

from ilp import _validate as check
from ilp.errors import InputError

__all__ = [
    "ALPHA0_DEG",
    "ALPHA0_RATE_DEG_PER_CENTURY",
    "DELTA0_DEG",
    "DELTA0_RATE_DEG_PER_CENTURY",
    "GEOGRAPHIC_CRS",
    "GM_M3_S2",
    "J2",
    "MARS_EQUATORIAL_RADIUS_M",
    "MARS_POLAR_RADIUS_M",
    "MARS_RADIUS_M",
    "ROTATION_RATE_RAD_S",
    "SOL_S",
    "SURFACE_GRAVITY_M_S2",
    "W0_DEG",
    "W_RATE_DEG_PER_DAY",
    "FlightFrame",
    "R_bodyfixed_from_icrf",
    "R_enu_from_ecef_at",
    "areocentric_solar_longitude_deg",
    "coordinated_mars_time_h",
    "ecef_from_geographic",
    "equation_of_time_deg",
    "flight_plane_crs",
    "geocentric_crs",
    "geographic_from_ecef",
    "julian_date_tt",
    "local_mean_solar_time_h",
    "local_true_solar_time_h",
    "mars_sol_date",
    "pole_radec_deg",
    "rotation_angle_deg",
    "seconds_since_j2000_tt",
    "solar_declination_deg",
    "subsolar_point",
    "sun_direction_enu",
    "sun_elevation_azimuth_deg",
    "tt_minus_utc_s",
]

# --------------------------------------------------------------------------------------------
# Constants
# --------------------------------------------------------------------------------------------

MARS_RADIUS_M = 3396190.0
"""Radius of the IAU 2015 Mars sphere (m): the datum of every height in ILP."""

MARS_EQUATORIAL_RADIUS_M = 3396190.0
"""Equatorial radius of the IAU 2015 Mars ellipsoid (m)."""

MARS_POLAR_RADIUS_M = 3376200.0
"""Polar radius of the IAU 2015 Mars ellipsoid (m)."""

GM_M3_S2 = 4.282837e13
"""Gravitational parameter of Mars (m³/s²)."""

J2 = 1.96045e-3
"""Unnormalised second zonal harmonic of the Mars gravity field (dimensionless)."""

SURFACE_GRAVITY_M_S2 = 3.711
"""Mean equatorial surface gravity (m/s²)."""

# Rotation model. These pole and prime-meridian figures go together: they are the IAU 2009
# set (Archinal et al. 2011), although the project's orbit contract names them "IAU 2015".
# The IAU 2015 report (Archinal et al. 2018) changes the constants and adds periodic terms;
# do not mix its W0 with this pole.
W0_DEG = 176.630
"""Prime-meridian angle W at J2000.0 TDB (deg)."""

W_RATE_DEG_PER_DAY = 350.89198226
"""Rate of the prime-meridian angle (deg per day of 86400 s TDB): the sidereal rotation."""

ALPHA0_DEG = 317.68143
"""Right ascension of the north pole in the ICRF at J2000.0 (deg)."""

ALPHA0_RATE_DEG_PER_CENTURY = -0.1061
"""Rate of the pole right ascension (deg per Julian century TDB)."""

DELTA0_DEG = 52.88650
"""Declination of the north pole in the ICRF at J2000.0 (deg)."""

DELTA0_RATE_DEG_PER_CENTURY = -0.0609
"""Rate of the pole declination (deg per Julian century TDB)."""

ROTATION_RATE_RAD_S = math.radians(W_RATE_DEG_PER_DAY) / 86400.0
"""Sidereal rotation rate of Mars (rad/s), about 7.088e-5."""

_DAYS_PER_SOL = 1.0274912517
SOL_S = _DAYS_PER_SOL * 86400.0
"""Length of the mean solar day, the sol (s), as used by Mars24."""

# --------------------------------------------------------------------------------------------
# Coordinate reference systems
# --------------------------------------------------------------------------------------------

GEOGRAPHIC_CRS = "IAU_2015:49900"
"""Mars (2015) sphere, planetocentric latitude, east-positive longitude, degrees."""


@cache
def _geographic_crs() -> pyproj.CRS:
    return pyproj.CRS.from_user_input(GEOGRAPHIC_CRS)


@cache
def geocentric_crs() -> pyproj.CRS:
    """The body-fixed Cartesian (ECEF) CRS on the same sphere as :data:`GEOGRAPHIC_CRS`.

    Returns
    -------
    pyproj.CRS
        A geocentric CRS (x, y, z in metres) whose datum is the IAU 2015 Mars sphere.
    """
    return GeocentricCRS(
        name="Mars (2015) - Sphere / Ocentric / Body-fixed Cartesian",
        datum=_geographic_crs().datum,
    )


def flight_plane_crs(lat0_deg: float, lon0_deg: float) -> pyproj.CRS:
    """The projected CRS of the flight plane: a stereographic tangent plane at the origin.

    The stereographic projection of the IAU 2015 sphere centred on the origin is conformal,
    has scale exactly 1 at the origin and x east, y north in metres. Its WKT can be handed to
    rasterio (``rasterio.crs.CRS.from_wkt(crs.to_wkt())``) to write GeoTIFFs.

    Parameters
    ----------
    lat0_deg : float
        Planetocentric latitude of the origin (deg), in [-90, 90].
    lon0_deg : float
        East longitude of the origin (deg), any finite value (wrapped to [-180, 180)).

    Returns
    -------
    pyproj.CRS
        The projected CRS.

    Raises
    ------
    InputError
        If the latitude is outside [-90, 90] or either value is not finite.
    """
    lat0 = _check_scalar_lat("lat0_deg", lat0_deg)
    lon0 = float(_wrap_lon_deg(check.finite("lon0_deg", lon0_deg)))
    conversion = StereographicConversion(
        latitude_natural_origin=lat0,
        longitude_natural_origin=lon0,
        false_easting=0.0,
        false_northing=0.0,
        scale_factor_natural_origin=1.0,
    )
    return ProjectedCRS(
        conversion=conversion,
        geodetic_crs=_geographic_crs(),
        name=f"ILP flight plane (Mars 2015 sphere, stereographic at {lat0:.9g}, {lon0:.9g})",
    )


# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------


def _check_lat(name: str, value: npt.ArrayLike) -> NDArray[np.float64]:
    """Latitudes (a number or an array), finite and within ±90°."""
    array = check.finite_array(name, value)
    bad = np.abs(array) > 90.0
    if np.any(bad):
        raise InputError(f"{name} must be within [-90, 90] deg, got {float(array[bad].flat[0])!r}")
    return array


def _check_scalar_lat(name: str, value: float) -> float:
    return float(_check_lat(name, check.finite(name, value)))


def _check_points(name: str, value: npt.ArrayLike) -> NDArray[np.float64]:
    """Points of shape (..., 3), finite (any leading shape: one point or an array of them)."""
    array = check.finite_array(name, value)
    if array.ndim == 0 or array.shape[-1] != 3:
        raise InputError(f"{name} must have shape (..., 3), got shape {array.shape}")
    return array


def _wrap_lon_deg(lon_deg: npt.ArrayLike) -> NDArray[np.float64]:
    """Wrap longitudes to [-180, 180) deg."""
    return np.asarray((np.asarray(lon_deg, dtype=np.float64) + 180.0) % 360.0 - 180.0)


# --------------------------------------------------------------------------------------------
# Sphere geometry
# --------------------------------------------------------------------------------------------


def ecef_from_geographic(
    lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, height_m: npt.ArrayLike = 0.0
) -> NDArray[np.float64]:
    """Body-fixed Cartesian position of points given on the sphere.

    Parameters
    ----------
    lat_deg : array_like
        Planetocentric latitude (deg), in [-90, 90].
    lon_deg : array_like
        East longitude (deg).
    height_m : array_like, optional
        Height above the IAU 2015 sphere (m). Default 0.

    Returns
    -------
    p_ecef : ndarray of shape (..., 3)
        ECEF position (m); the leading shape is the broadcast shape of the inputs.

    Raises
    ------
    InputError
        If a latitude is outside [-90, 90] or a value is not finite.
    """
    lat = np.radians(_check_lat("lat_deg", lat_deg))
    lon = np.radians(check.finite_array("lon_deg", lon_deg))
    r = MARS_RADIUS_M + check.finite_array("height_m", height_m)
    lat, lon, r = np.broadcast_arrays(lat, lon, r)
    cos_lat = np.cos(lat)
    return np.stack(
        [r * cos_lat * np.cos(lon), r * cos_lat * np.sin(lon), r * np.sin(lat)], axis=-1
    )


def geographic_from_ecef(
    p_ecef: npt.ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Planetocentric latitude, east longitude and height above the sphere of ECEF points.

    Parameters
    ----------
    p_ecef : array_like of shape (..., 3)
        ECEF position (m). Must not be the centre of Mars.

    Returns
    -------
    lat_deg : ndarray of shape (...)
        Planetocentric latitude (deg).
    lon_deg : ndarray of shape (...)
        East longitude (deg), in [-180, 180].
    height_m : ndarray of shape (...)
        Height above the IAU 2015 sphere (m).

    Raises
    ------
    InputError
        If the shape is not (..., 3), a value is not finite or a point is the centre.
    """
    p = _check_points("p_ecef", p_ecef)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    r_xy = np.hypot(x, y)
    r = np.hypot(r_xy, z)
    if np.any(r == 0.0):
        raise InputError("p_ecef must not be the centre of Mars, got (0, 0, 0)")
    lat_deg = np.degrees(np.arctan2(z, r_xy))
    lon_deg = np.degrees(np.arctan2(y, x))
    return np.asarray(lat_deg), np.asarray(lon_deg), np.asarray(r - MARS_RADIUS_M)


def R_enu_from_ecef_at(lat_deg: float, lon_deg: float) -> NDArray[np.float64]:
    """Rotation from ECEF axes to the local east-north-up axes of a site on the sphere.

    Parameters
    ----------
    lat_deg : float
        Planetocentric latitude of the site (deg), in [-90, 90].
    lon_deg : float
        East longitude of the site (deg).

    Returns
    -------
    R_enu_from_ecef : ndarray of shape (3, 3)
        Rows are the east, north and up unit vectors in ECEF: ``v_enu = R @ v_ecef``. At a
        pole, east is taken toward longitude ``lon_deg + 90``.
    """
    lat = math.radians(_check_scalar_lat("lat_deg", lat_deg))
    lon = math.radians(check.finite("lon_deg", lon_deg))
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    sin_lon, cos_lon = math.sin(lon), math.cos(lon)
    return np.array(
        [
            [-sin_lon, cos_lon, 0.0],
            [-sin_lat * cos_lon, -sin_lat * sin_lon, cos_lat],
            [cos_lat * cos_lon, cos_lat * sin_lon, sin_lat],
        ]
    )


class FlightFrame:
    """The frames of one flight: the stereographic flight plane and the ENU frame at its origin.

    Parameters
    ----------
    lat0_deg : float
        Planetocentric latitude of the origin (deg), in [-90, 90].
    lon0_deg : float
        East longitude of the origin (deg); stored wrapped to [-180, 180).

    Notes
    -----
    The origin of both the plane and the ENU frame is the point of the sphere (height 0)
    below (lat0, lon0). The plane conversions go through pyproj transformers, which are not
    thread-safe: use one ``FlightFrame`` per thread.
    """

    def __init__(self, lat0_deg: float, lon0_deg: float) -> None:
        self.lat0_deg = _check_scalar_lat("lat0_deg", lat0_deg)
        self.lon0_deg = float(_wrap_lon_deg(check.finite("lon0_deg", lon0_deg)))
        self.crs = flight_plane_crs(self.lat0_deg, self.lon0_deg)
        geographic = _geographic_crs()
        self._plane_from_geographic = pyproj.Transformer.from_crs(
            geographic, self.crs, always_xy=True
        )
        self._geographic_from_plane = pyproj.Transformer.from_crs(
            self.crs, geographic, always_xy=True
        )
        self._R_enu_from_ecef = R_enu_from_ecef_at(self.lat0_deg, self.lon0_deg)
        self._R_enu_from_ecef.setflags(write=False)
        self._p_origin_in_ecef = ecef_from_geographic(self.lat0_deg, self.lon0_deg, 0.0)
        self._p_origin_in_ecef.setflags(write=False)

    def __repr__(self) -> str:
        return f"FlightFrame(lat0_deg={self.lat0_deg!r}, lon0_deg={self.lon0_deg!r})"

    @property
    def R_enu_from_ecef(self) -> NDArray[np.float64]:
        """Rotation from ECEF to ENU at the origin, shape (3, 3), read-only."""
        return self._R_enu_from_ecef

    @property
    def p_origin_in_ecef(self) -> NDArray[np.float64]:
        """ECEF position of the origin on the sphere (m), shape (3,), read-only."""
        return self._p_origin_in_ecef

    # 2-D: the flight plane ----------------------------------------------------------------

    def plane_from_geographic(
        self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Project geographic points onto the flight plane.

        Parameters
        ----------
        lat_deg : array_like
            Planetocentric latitude (deg), in [-90, 90].
        lon_deg : array_like
            East longitude (deg), any finite value.

        Returns
        -------
        x_m, y_m : ndarray
            Plane coordinates east and north of the origin (m), broadcast shape of the inputs.
            The antipode of the origin has no image (inf).
        """
        # PROJ refuses longitudes beyond 10 rad: wrap first.
        lat, lon = np.broadcast_arrays(
            _check_lat("lat_deg", lat_deg), _wrap_lon_deg(check.finite_array("lon_deg", lon_deg))
        )
        x_m, y_m = self._plane_from_geographic.transform(lon, lat)
        return np.asarray(x_m, dtype=np.float64), np.asarray(y_m, dtype=np.float64)

    def geographic_from_plane(
        self, x_m: npt.ArrayLike, y_m: npt.ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Inverse of :meth:`plane_from_geographic`.

        Parameters
        ----------
        x_m, y_m : array_like
            Plane coordinates east and north of the origin (m).

        Returns
        -------
        lat_deg, lon_deg : ndarray
            Planetocentric latitude and east longitude in [-180, 180] (deg).
        """
        x, y = np.broadcast_arrays(check.finite_array("x_m", x_m), check.finite_array("y_m", y_m))
        lon_deg, lat_deg = self._geographic_from_plane.transform(x, y)
        return np.asarray(lat_deg, dtype=np.float64), np.asarray(lon_deg, dtype=np.float64)

    def scale_factor(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> NDArray[np.float64]:
        """Point scale of the flight plane: plane length over sphere length at a point.

        For the stereographic projection of a sphere of radius R the scale is the same in
        every direction and equals ``1 + (rho / 2R)**2`` at plane distance ``rho`` from the
        origin.

        Parameters
        ----------
        x_m, y_m : array_like
            Plane coordinates (m).

        Returns
        -------
        ndarray
            Scale factor (dimensionless, >= 1), broadcast shape of the inputs.
        """
        x, y = np.broadcast_arrays(check.finite_array("x_m", x_m), check.finite_array("y_m", y_m))
        rho_over_2r = np.hypot(x, y) / (2.0 * MARS_RADIUS_M)
        return np.asarray(1.0 + rho_over_2r**2)

    # 3-D: sphere, ECEF and ENU ------------------------------------------------------------

    def ecef_from_geographic(
        self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, height_m: npt.ArrayLike = 0.0
    ) -> NDArray[np.float64]:
        """ECEF position (m) of geographic points, shape (..., 3).

        Same as the module function :func:`ecef_from_geographic` (the sphere does not depend on
        the origin).
        """
        return ecef_from_geographic(lat_deg, lon_deg, height_m)

    def geographic_from_ecef(
        self, p_ecef: npt.ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(lat_deg, lon_deg, height_m) of ECEF points.

        Same as the module function :func:`geographic_from_ecef`.
        """
        return geographic_from_ecef(p_ecef)

    def enu_from_ecef(self, p_ecef: npt.ArrayLike) -> NDArray[np.float64]:
        """ENU position about the origin of ECEF points.

        Parameters
        ----------
        p_ecef : array_like of shape (..., 3)
            ECEF position (m).

        Returns
        -------
        p_enu : ndarray of shape (..., 3)
            East, north, up of the point relative to the origin on the sphere (m).
        """
        p = _check_points("p_ecef", p_ecef)
        return np.asarray((p - self._p_origin_in_ecef) @ self._R_enu_from_ecef.T)

    def ecef_from_enu(self, p_enu: npt.ArrayLike) -> NDArray[np.float64]:
        """Inverse of :meth:`enu_from_ecef`.

        Parameters
        ----------
        p_enu : array_like of shape (..., 3)
            East, north, up relative to the origin (m).

        Returns
        -------
        p_ecef : ndarray of shape (..., 3)
            ECEF position (m).
        """
        p = _check_points("p_enu", p_enu)
        return np.asarray(p @ self._R_enu_from_ecef + self._p_origin_in_ecef)

    def enu_from_geographic(
        self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, height_m: npt.ArrayLike = 0.0
    ) -> NDArray[np.float64]:
        """ENU position about the origin of geographic points, shape (..., 3), m."""
        return self.enu_from_ecef(ecef_from_geographic(lat_deg, lon_deg, height_m))

    def geographic_from_enu(
        self, p_enu: npt.ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(lat_deg, lon_deg, height_m) of points given in ENU about the origin."""
        return geographic_from_ecef(self.ecef_from_enu(p_enu))


# --------------------------------------------------------------------------------------------
# Time
# --------------------------------------------------------------------------------------------

# TAI - UTC (s) from each date (00:00 UTC) on: IERS Bulletin C. 37 s holds since 2017-01-01;
# extend this table when the IERS announces the next leap second.
_LEAP_SECONDS: tuple[tuple[datetime, int], ...] = tuple(
    (datetime(year, month, 1, tzinfo=UTC), tai_minus_utc)
    for year, month, tai_minus_utc in (
        (1972, 1, 10),
        (1972, 7, 11),
        (1973, 1, 12),
        (1974, 1, 13),
        (1975, 1, 14),
        (1976, 1, 15),
        (1977, 1, 16),
        (1978, 1, 17),
        (1979, 1, 18),
        (1980, 1, 19),
        (1981, 7, 20),
        (1982, 7, 21),
        (1983, 7, 22),
        (1985, 7, 23),
        (1988, 1, 24),
        (1990, 1, 25),
        (1991, 1, 26),
        (1992, 7, 27),
        (1993, 7, 28),
        (1994, 7, 29),
        (1996, 1, 30),
        (1997, 7, 31),
        (1999, 1, 32),
        (2006, 1, 33),
        (2009, 1, 34),
        (2012, 7, 35),
        (2015, 7, 36),
        (2017, 1, 37),
    )
)
_TT_MINUS_TAI_S = 32.184
_UNIX_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
_J2000_UTC_NOON = datetime(2000, 1, 1, 12, tzinfo=UTC)
_JD_J2000 = 2451545.0
_SECONDS_PER_DAY = 86400.0


def _check_datetime(name: str, t: datetime) -> datetime:
    """``t`` in UTC: timezone-aware and within the leap-second table (1972 on)."""
    t_utc = check.aware_datetime(name, t).astimezone(UTC)
    if t_utc < _LEAP_SECONDS[0][0]:
        raise InputError(
            f"{name} must be on or after 1972-01-01T00:00Z (start of UTC with leap seconds), "
            f"got {t_utc.isoformat()}"
        )
    return t_utc


def tt_minus_utc_s(t: datetime) -> float:
    """TT - UTC at a UTC instant: 32.184 s plus the leap seconds (TAI - UTC).

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.

    Returns
    -------
    float
        TT - UTC (s); 69.184 since 2017-01-01.

    Raises
    ------
    InputError
        If ``t`` is not a timezone-aware datetime or is before 1972.
    """
    t_utc = _check_datetime("t", t)
    tai_minus_utc = 0
    for start, value in _LEAP_SECONDS:
        if t_utc >= start:
            tai_minus_utc = value
        else:
            break
    return _TT_MINUS_TAI_S + tai_minus_utc


def seconds_since_j2000_tt(t: datetime) -> float:
    """Seconds of TT since J2000.0 (2000-01-01 12:00 TT) of a UTC instant.

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.

    Raises
    ------
    InputError
        If ``t`` is naive or before 1972.
    """
    t_utc = _check_datetime("t", t)
    delta = t_utc - _J2000_UTC_NOON
    seconds = delta.days * _SECONDS_PER_DAY + delta.seconds + delta.microseconds * 1e-6
    return seconds + tt_minus_utc_s(t_utc)


def _days_since_j2000_tt(t: datetime) -> float:
    """Days of TT since J2000.0 (2000-01-01 12:00 TT), without the precision loss of a JD."""
    return seconds_since_j2000_tt(t) / _SECONDS_PER_DAY


def julian_date_tt(t: datetime) -> float:
    """Julian date in Terrestrial Time of a UTC instant (Mars24 steps A-1 to A-5).

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.

    Returns
    -------
    float
        JD(TT) (days). Its float resolution is about 40 µs.

    Raises
    ------
    InputError
        If ``t`` is not a timezone-aware datetime or is before 1972.
    """
    return _JD_J2000 + _days_since_j2000_tt(t)


@dataclass(frozen=True)
class _Mars24:
    """Intermediate values of the Mars24 algorithm at one instant (angles in deg)."""

    dt_j2000_d: float  # A-6, days TT since J2000
    mean_anomaly_deg: float  # B-1, M
    alpha_fms_deg: float  # B-2, angle of the fictitious mean sun
    pbs_deg: float  # B-3, planetary perturbations
    nu_minus_m_deg: float  # B-4, equation of centre
    ls_deg: float  # B-5, areocentric solar longitude in [0, 360)
    eot_deg: float  # C-1, equation of time
    msd: float  # C-2, Mars sol date
    mtc_h: float  # C-2, coordinated Mars time in [0, 24)


# Planetary perturbations (AM2000 table 5 / Mars24 B-3): amplitude (deg), period (Julian
# years), phase (deg).
_PBS_TERMS = (
    (0.0071, 2.2353, 49.409),
    (0.0057, 2.7543, 168.173),
    (0.0039, 1.1177, 191.837),
    (0.0037, 15.7866, 21.736),
    (0.0021, 2.1354, 15.704),
    (0.0020, 2.4694, 95.528),
    (0.0018, 32.8493, 49.095),
)


def _mars24(t: datetime) -> _Mars24:
    dt = _days_since_j2000_tt(t)
    m = 19.3871 + 0.52402073 * dt
    alpha_fms = 270.3871 + 0.524038496 * dt
    pbs = sum(a * math.cos(math.radians(0.985626 * dt / tau + phi)) for a, tau, phi in _PBS_TERMS)
    m_rad = math.radians(m)
    nu_minus_m = (
        (10.691 + 3.0e-7 * dt) * math.sin(m_rad)
        + 0.623 * math.sin(2.0 * m_rad)
        + 0.050 * math.sin(3.0 * m_rad)
        + 0.005 * math.sin(4.0 * m_rad)
        + 0.0005 * math.sin(5.0 * m_rad)
        + pbs
    )
    ls = (alpha_fms + nu_minus_m) % 360.0
    ls_rad = math.radians(ls)
    eot = (
        2.861 * math.sin(2.0 * ls_rad)
        - 0.071 * math.sin(4.0 * ls_rad)
        + 0.002 * math.sin(6.0 * ls_rad)
        - nu_minus_m
    )
    # dt - 4.5 is JD_TT - 2451549.5, the Mars24 reference epoch.
    msd = (dt - 4.5) / _DAYS_PER_SOL + 44796.0 - 0.0009626
    mtc = (24.0 * msd) % 24.0
    return _Mars24(dt, m, alpha_fms, pbs, nu_minus_m, ls, eot, msd, mtc)


def mars_sol_date(t: datetime) -> float:
    """Mars Sol Date: mean solar days on the prime meridian since the Mars24 epoch (C-2).

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.

    Returns
    -------
    float
        MSD (sols); 44795.9998 at 2000-01-06T00:00Z.
    """
    return _mars24(t).msd


def coordinated_mars_time_h(t: datetime) -> float:
    """Coordinated Mars Time: mean solar time on the prime meridian (C-2), hours in [0, 24).

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.

    Returns
    -------
    float
        MTC (Mars hours, 1/24 sol).
    """
    return _mars24(t).mtc_h


def areocentric_solar_longitude_deg(t: datetime) -> float:
    """Areocentric solar longitude Ls (B-5): the season; 0 at the northern spring equinox.

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.

    Returns
    -------
    float
        Ls (deg) in [0, 360).
    """
    return _mars24(t).ls_deg


def equation_of_time_deg(t: datetime) -> float:
    """Equation of time (C-1): true minus mean solar time, as an angle of rotation.

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.

    Returns
    -------
    float
        EOT (deg); divide by 15 for Mars hours.
    """
    return _mars24(t).eot_deg


def local_mean_solar_time_h(t: datetime, lon_deg: float) -> float:
    """Local mean solar time (C-3) at an east longitude.

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.
    lon_deg : float
        East longitude (deg). (Mars24 writes ``LMST = MTC - lon_west / 15``.)

    Returns
    -------
    float
        LMST (Mars hours) in [0, 24).
    """
    lon = check.finite("lon_deg", lon_deg)
    return (_mars24(t).mtc_h + lon / 15.0) % 24.0


def local_true_solar_time_h(t: datetime, lon_deg: float) -> float:
    """Local true solar time (C-4) at an east longitude: 12 h when the Sun crosses the meridian.

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.
    lon_deg : float
        East longitude (deg).

    Returns
    -------
    float
        LTST (Mars hours) in [0, 24).
    """
    lon = check.finite("lon_deg", lon_deg)
    terms = _mars24(t)
    return (terms.mtc_h + lon / 15.0 + terms.eot_deg / 15.0) % 24.0


def solar_declination_deg(t: datetime, *, planetographic: bool = False) -> float:
    """Solar declination: latitude of the subsolar point (D-1).

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.
    planetographic : bool, optional
        False (default): planetocentric, the angle of the Sun direction above the equator,
        ``asin(0.42565 sin Ls)`` (0.42565 = sin of the 25.19 deg obliquity); this is the
        subsolar latitude on the IAU sphere.
        True: the Mars24 value, ``asin(0.42565 sin Ls) + 0.25 deg sin Ls``, the planetographic
        latitude (IAU 2015 ellipsoid) of the point below the Sun; up to 0.25 deg larger.

    Returns
    -------
    float
        Declination (deg).
    """
    sin_ls = math.sin(math.radians(_mars24(t).ls_deg))
    declination = math.degrees(math.asin(0.42565 * sin_ls))
    if planetographic:
        declination += 0.25 * sin_ls
    return declination


def subsolar_point(t: datetime) -> tuple[float, float]:
    """The point of the IAU 2015 sphere with the Sun at the zenith.

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.

    Returns
    -------
    lat_deg : float
        Planetocentric latitude (deg), :func:`solar_declination_deg`.
    lon_deg : float
        East longitude (deg) in [-180, 180): where LTST is 12 h (Mars24 C-5 gives it west).
    """
    terms = _mars24(t)
    lon_deg = float(_wrap_lon_deg(180.0 - 15.0 * terms.mtc_h - terms.eot_deg))
    return solar_declination_deg(t), lon_deg


def sun_direction_enu(t: datetime, lat_deg: float, lon_deg: float) -> NDArray[np.float64]:
    """Unit vector from a site toward the Sun, in the site's east-north-up frame.

    The Sun is taken at infinite distance (no parallax); the site is on the sphere.

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.
    lat_deg : float
        Planetocentric latitude of the site (deg), in [-90, 90].
    lon_deg : float
        East longitude of the site (deg).

    Returns
    -------
    ndarray of shape (3,)
        (east, north, up) components, unit norm.
    """
    R_enu_from_ecef = R_enu_from_ecef_at(lat_deg, lon_deg)
    sun_lat_deg, sun_lon_deg = subsolar_point(t)
    sun_in_ecef = ecef_from_geographic(sun_lat_deg, sun_lon_deg, 0.0) / MARS_RADIUS_M
    sun_in_enu = R_enu_from_ecef @ sun_in_ecef
    return np.asarray(sun_in_enu / np.linalg.norm(sun_in_enu))


def sun_elevation_azimuth_deg(t: datetime, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """Elevation above the horizon and azimuth of the Sun seen from a site.

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.
    lat_deg : float
        Planetocentric latitude of the site (deg), in [-90, 90].
    lon_deg : float
        East longitude of the site (deg).

    Returns
    -------
    elevation_deg : float
        Angle above the local horizontal plane (deg), in [-90, 90]; negative at night.
    azimuth_deg : float
        Clockwise from north (deg) in [0, 360): 90 east.
    """
    east, north, up = sun_direction_enu(t, lat_deg, lon_deg)
    elevation_deg = math.degrees(math.asin(max(-1.0, min(1.0, float(up)))))
    azimuth_deg = math.degrees(math.atan2(float(east), float(north))) % 360.0
    return elevation_deg, azimuth_deg


# --------------------------------------------------------------------------------------------
# IAU rotation model
# --------------------------------------------------------------------------------------------


def rotation_angle_deg(t: datetime) -> float:
    """Prime-meridian angle W(d) = W0 + W_rate d, d in days TDB since J2000.0.

    TDB is taken equal to TT (they differ by under 2 ms).

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.

    Returns
    -------
    float
        W (deg) in [0, 360).
    """
    return (W0_DEG + W_RATE_DEG_PER_DAY * _days_since_j2000_tt(t)) % 360.0


def pole_radec_deg(t: datetime) -> tuple[float, float]:
    """ICRF right ascension and declination of the Mars north pole.

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.

    Returns
    -------
    alpha0_deg, delta0_deg : float
        Right ascension and declination (deg).
    """
    centuries = _days_since_j2000_tt(t) / 36525.0
    return (
        ALPHA0_DEG + ALPHA0_RATE_DEG_PER_CENTURY * centuries,
        DELTA0_DEG + DELTA0_RATE_DEG_PER_CENTURY * centuries,
    )


def _R_frame_z(angle_deg: float) -> NDArray[np.float64]:
    """Rotation of the axes by an angle about z (coordinates of a fixed vector in new axes)."""
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _R_frame_x(angle_deg: float) -> NDArray[np.float64]:
    """Rotation of the axes by an angle about x."""
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def R_bodyfixed_from_icrf(t: datetime) -> NDArray[np.float64]:
    """Rotation from ICRF axes to Mars body-fixed (ECEF) axes (IAU convention).

    ``R = Rz(W) Rx(90 - delta0) Rz(90 + alpha0)`` with axis rotations ``Rz``, ``Rx``: the pole
    (alpha0, delta0) maps to +z and the ascending node of the Mars equator on the ICRF equator
    lies W west of the prime meridian.

    Parameters
    ----------
    t : datetime
        A timezone-aware instant on or after 1972-01-01 UTC.

    Returns
    -------
    R_bodyfixed_from_icrf : ndarray of shape (3, 3)
        ``v_bodyfixed = R @ v_icrf``.
    """
    alpha0_deg, delta0_deg = pole_radec_deg(t)
    w_deg = rotation_angle_deg(t)
    return _R_frame_z(w_deg) @ _R_frame_x(90.0 - delta0_deg) @ _R_frame_z(90.0 + alpha0_deg)
