"""Atmospheres the balloon flies in: the lower Mars atmosphere and the still air of the lab.

Both follow :class:`Atmosphere`: density, temperature, pressure, dynamic viscosity and the
density scale height as functions of the altitude ``z_m`` (world z, metres), plus a constant
gravity. Every profile function takes a float (and returns a float: the fast path the balloon's
equations of motion use) or an array of altitudes (and returns an array of the same shape).

Mars
    :class:`MarsAtmosphere` is the NASA Glenn Research Center curve fit to Mars Global Surveyor
    soundings (April 1996)::

        T = -31 - 0.000998 h  °C   (h < 7000 m)
        T = -23.4 - 0.00222 h °C   (h ≥ 7000 m)
        p = 0.699 exp(-0.00009 h) kPa
        rho = p / (0.1921 (T + 273.1))   (p in kPa, R = 192.1 J/(kg K) for the CO2 mix)

    with ``h`` the altitude above the Mars datum, which is our world ``z``. Reference figures
    (NASA Mars fact sheet): surface pressure 6.36 hPa at the mean radius, pressure scale height
    11.1 km, surface density "about 0.020 kg/m³", g = 3.711 m/s². The fit gives 699 Pa and a
    pressure scale height of exactly 1/0.00009 = 11.1 km; its density is 0.0150 kg/m³ at the datum
    and 0.0171 kg/m³ at -1.5 km, the mean ground of the default scenario (the fact sheet's own
    6.36 hPa at ~210 K gives 0.016 kg/m³, so its rounded 0.020 is an upper figure). The density
    scale height is 11.6–11.7 km in the lowest kilometres because the temperature falls with
    height.

    Two changes from the published fit, both far below its accuracy: the two temperature
    branches (which differ by 0.95 K at 7 km) are blended with a tanh weight 200 m wide so
    that density is smooth (C∞) for the adaptive ODE integrator, and 273.15 (not 273.1) converts
    °C to K everywhere so that ``rho == p / (R T)`` holds exactly (a 2e-4 relative change).
    The pressure of the fit is not hydrostatic with g (its 11.1 km scale height is not
    ``R T / g`` = 12.5 km); the balloon only uses density, which is what matters for buoyancy.
    The dynamic viscosity is Sutherland's law for CO2 (White, *Viscous Fluid Flow*:
    mu0 = 1.370e-5 Pa s at 273.15 K, S = 222 K; 1.01e-5 Pa s at 200 K, within 1 % of the
    NIST reference correlation between 200 and 300 K).

Laboratory
    :class:`EarthLabAtmosphere` is still indoor air of uniform density (1.2 kg/m³ by default),
    g = 9.81 m/s², air viscosity from Sutherland's law (mu0 = 1.716e-5 Pa s at 273.15 K,
    S = 110.4 K). Its density scale height is infinite: a constant-volume balloon in the lab has
    no buoyant restoring force and needs its thrusters to hold height.

Examples
--------
>>> atm = MarsAtmosphere()
>>> round(atm.density_kg_m3(0.0), 4)
0.015
>>> round(atm.gravity_mps2, 3)
3.711
"""

from __future__ import annotations

import math
from typing import Protocol, overload

import numpy as np
from numpy.typing import NDArray

from ilp import _validate as check
from ilp.errors import InputError

__all__ = [
    "MARS_GRAVITY_MPS2",
    "Atmosphere",
    "EarthLabAtmosphere",
    "MarsAtmosphere",
    "sutherland_viscosity_pa_s",
]

#: Mean surface gravity of Mars, m/s² (the brief's and NASA's fact-sheet figure).
MARS_GRAVITY_MPS2 = 3.711

_FloatArray = NDArray[np.float64]

# NASA Glenn Mars fit (SI after unit conversion).
_T0_LOW_C = -31.0
_LAPSE_LOW_C_PER_M = -0.000998
_T0_HIGH_C = -23.4
_LAPSE_HIGH_C_PER_M = -0.00222
_SWITCH_M = 7000.0
_P0_PA = 699.0
_INV_H_P_PER_M = 0.00009
_R_MARS_J_KG_K = 192.1
# Half-width of the tanh blend between the two temperature branches. 200 m keeps the blend
# within 0.02 K of the published branches outside 6.6–7.4 km while bounding the extra dT/dz
# (and so the density gradient the balloon feels) to 2.4e-3 K/m, about the lapse rate itself.
_BLEND_M = 200.0
_C_TO_K = 273.15

# Sutherland constants (White, Viscous Fluid Flow, table 1-2).
_CO2_MU0_PA_S, _CO2_T0_K, _CO2_S_K = 1.370e-5, 273.15, 222.0
_AIR_MU0_PA_S, _AIR_T0_K, _AIR_S_K = 1.716e-5, 273.15, 110.4


@overload
def sutherland_viscosity_pa_s(t_k: float, mu0_pa_s: float, t0_k: float, s_k: float) -> float: ...
@overload
def sutherland_viscosity_pa_s(
    t_k: _FloatArray, mu0_pa_s: float, t0_k: float, s_k: float
) -> _FloatArray: ...
def sutherland_viscosity_pa_s(
    t_k: float | _FloatArray, mu0_pa_s: float, t0_k: float, s_k: float
) -> float | _FloatArray:
    """Sutherland's law ``mu = mu0 (T/T0)^1.5 (T0 + S) / (T + S)``.

    Parameters
    ----------
    t_k : float or ndarray of any shape
        Gas temperature, K.
    mu0_pa_s, t0_k, s_k : float
        Reference viscosity (Pa s) at reference temperature ``t0_k`` (K), Sutherland
        temperature (K).

    Returns
    -------
    float or ndarray of the shape of ``t_k``
        Dynamic viscosity, Pa s.
    """
    if isinstance(t_k, np.ndarray):
        return mu0_pa_s * (t_k / t0_k) ** 1.5 * (t0_k + s_k) / (t_k + s_k)
    t = float(t_k)
    return mu0_pa_s * (t / t0_k) ** 1.5 * (t0_k + s_k) / (t + s_k)


class Atmosphere(Protocol):
    """What the balloon needs of an atmosphere: profiles against altitude, and gravity.

    Every profile takes ``z_m`` (world z: altitude above the Mars datum, or height above the lab
    floor, metres) as a float or an ndarray of any shape, and returns the same kind.
    """

    @property
    def gravity_mps2(self) -> float:
        """Gravitational acceleration, m/s² (constant over the flight's height range)."""
        ...

    @property
    def valid_altitude_range_m(self) -> tuple[float, float]:
        """The altitudes (lowest, highest), metres, where the model may be used."""
        ...

    @overload
    def density_kg_m3(self, z_m: float) -> float: ...
    @overload
    def density_kg_m3(self, z_m: _FloatArray) -> _FloatArray: ...
    def density_kg_m3(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Gas density, kg/m³."""
        ...

    @overload
    def temperature_k(self, z_m: float) -> float: ...
    @overload
    def temperature_k(self, z_m: _FloatArray) -> _FloatArray: ...
    def temperature_k(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Gas temperature, K."""
        ...

    @overload
    def pressure_pa(self, z_m: float) -> float: ...
    @overload
    def pressure_pa(self, z_m: _FloatArray) -> _FloatArray: ...
    def pressure_pa(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Pressure, Pa."""
        ...

    @overload
    def viscosity_pa_s(self, z_m: float) -> float: ...
    @overload
    def viscosity_pa_s(self, z_m: _FloatArray) -> _FloatArray: ...
    def viscosity_pa_s(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Dynamic viscosity, Pa s."""
        ...

    @overload
    def density_scale_height_m(self, z_m: float) -> float: ...
    @overload
    def density_scale_height_m(self, z_m: _FloatArray) -> _FloatArray: ...
    def density_scale_height_m(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Local density scale height ``-rho / (d rho / dz)``, metres (``inf`` if uniform)."""
        ...


class MarsAtmosphere:
    """The lower atmosphere of Mars: the NASA Glenn curve fit, smoothed at its 7 km seam.

    Parameters
    ----------
    gravity_mps2 : float, optional
        Gravity, m/s². Its 0.1 % change over a few kilometres of height is ignored: buoyancy and
        weight scale with it alike, so it does not move the float level.

    Notes
    -----
    Valid from -10 km (below the floor of Hellas) to 50 km, where the fit's temperature
    (139 K) is still physical; beyond that the fit drifts toward 0 K and is refused.
    """

    _Z_MIN_M = -10_000.0
    _Z_MAX_M = 50_000.0

    def __init__(self, gravity_mps2: float = MARS_GRAVITY_MPS2) -> None:
        self._g = check.positive("MarsAtmosphere: gravity_mps2", gravity_mps2)

    def __repr__(self) -> str:
        return f"MarsAtmosphere(gravity_mps2={self._g})"

    @property
    def gravity_mps2(self) -> float:
        """Gravitational acceleration, m/s²."""
        return self._g

    @property
    def valid_altitude_range_m(self) -> tuple[float, float]:
        """(-10 km, 50 km): the altitudes above the datum where the fit is used."""
        return (self._Z_MIN_M, self._Z_MAX_M)

    # The blend weight w (1 on the low branch, 0 on the high one) and its derivative.
    @staticmethod
    def _temperature_and_lapse_scalar(z: float) -> tuple[float, float]:
        s = math.tanh((z - _SWITCH_M) / _BLEND_M)
        w = 0.5 * (1.0 - s)
        dw = -0.5 * (1.0 - s * s) / _BLEND_M
        t_low = _T0_LOW_C + _LAPSE_LOW_C_PER_M * z
        t_high = _T0_HIGH_C + _LAPSE_HIGH_C_PER_M * z
        t_c = w * t_low + (1.0 - w) * t_high
        lapse = w * _LAPSE_LOW_C_PER_M + (1.0 - w) * _LAPSE_HIGH_C_PER_M + dw * (t_low - t_high)
        return t_c + _C_TO_K, lapse

    @staticmethod
    def _temperature_and_lapse_array(z: _FloatArray) -> tuple[_FloatArray, _FloatArray]:
        s = np.tanh((z - _SWITCH_M) / _BLEND_M)
        w = 0.5 * (1.0 - s)
        dw = -0.5 * (1.0 - s * s) / _BLEND_M
        t_low = _T0_LOW_C + _LAPSE_LOW_C_PER_M * z
        t_high = _T0_HIGH_C + _LAPSE_HIGH_C_PER_M * z
        t_c = w * t_low + (1.0 - w) * t_high
        lapse = w * _LAPSE_LOW_C_PER_M + (1.0 - w) * _LAPSE_HIGH_C_PER_M + dw * (t_low - t_high)
        return t_c + _C_TO_K, lapse

    @overload
    def temperature_k(self, z_m: float) -> float: ...
    @overload
    def temperature_k(self, z_m: _FloatArray) -> _FloatArray: ...
    def temperature_k(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Temperature, K.

        Parameters
        ----------
        z_m : float or ndarray of any shape
            Altitude above the Mars datum, metres.

        Returns
        -------
        float or ndarray of the shape of ``z_m``
        """
        if isinstance(z_m, np.ndarray):
            return self._temperature_and_lapse_array(z_m.astype(np.float64, copy=False))[0]
        return self._temperature_and_lapse_scalar(float(z_m))[0]

    @overload
    def pressure_pa(self, z_m: float) -> float: ...
    @overload
    def pressure_pa(self, z_m: _FloatArray) -> _FloatArray: ...
    def pressure_pa(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Pressure, Pa (see :meth:`temperature_k` for shapes)."""
        if isinstance(z_m, np.ndarray):
            return _P0_PA * np.exp(-_INV_H_P_PER_M * z_m.astype(np.float64, copy=False))
        return _P0_PA * math.exp(-_INV_H_P_PER_M * float(z_m))

    @overload
    def density_kg_m3(self, z_m: float) -> float: ...
    @overload
    def density_kg_m3(self, z_m: _FloatArray) -> _FloatArray: ...
    def density_kg_m3(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Density ``p / (R T)``, kg/m³ (see :meth:`temperature_k` for shapes)."""
        if isinstance(z_m, np.ndarray):
            z = z_m.astype(np.float64, copy=False)
            t_k = self._temperature_and_lapse_array(z)[0]
            return _P0_PA * np.exp(-_INV_H_P_PER_M * z) / (_R_MARS_J_KG_K * t_k)
        z_f = float(z_m)
        t = self._temperature_and_lapse_scalar(z_f)[0]
        return _P0_PA * math.exp(-_INV_H_P_PER_M * z_f) / (_R_MARS_J_KG_K * t)

    @overload
    def density_scale_height_m(self, z_m: float) -> float: ...
    @overload
    def density_scale_height_m(self, z_m: _FloatArray) -> _FloatArray: ...
    def density_scale_height_m(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Local density scale height ``-rho / (d rho/dz) = 1 / (1/H_p + (dT/dz) / T)``, m."""
        # d ln(rho)/dz = d ln(p)/dz - d ln(T)/dz, both analytic in the fit.
        if isinstance(z_m, np.ndarray):
            t_k, lapse = self._temperature_and_lapse_array(z_m.astype(np.float64, copy=False))
            return 1.0 / (_INV_H_P_PER_M + lapse / t_k)
        t, lapse_s = self._temperature_and_lapse_scalar(float(z_m))
        return 1.0 / (_INV_H_P_PER_M + lapse_s / t)

    @overload
    def viscosity_pa_s(self, z_m: float) -> float: ...
    @overload
    def viscosity_pa_s(self, z_m: _FloatArray) -> _FloatArray: ...
    def viscosity_pa_s(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Dynamic viscosity of CO2 at the local temperature (Sutherland), Pa s."""
        if isinstance(z_m, np.ndarray):
            return sutherland_viscosity_pa_s(
                self.temperature_k(z_m), _CO2_MU0_PA_S, _CO2_T0_K, _CO2_S_K
            )
        return sutherland_viscosity_pa_s(
            self.temperature_k(float(z_m)), _CO2_MU0_PA_S, _CO2_T0_K, _CO2_S_K
        )


class EarthLabAtmosphere:
    """Still, uniform indoor air for the laboratory rig.

    Parameters
    ----------
    density_kg_m3 : float, optional
        Air density, kg/m³ (1.2: about 20 °C at sea level).
    temperature_k : float, optional
        Air temperature, K.
    gravity_mps2 : float, optional
        Gravity, m/s².

    Notes
    -----
    The pressure reported is ``rho R T`` with R = 287.05 J/(kg K), so the three stay consistent
    whatever density is chosen. Valid from the floor (z = 0) to 1 km: a hall, or a high bay.
    """

    _R_AIR_J_KG_K = 287.05
    _Z_MIN_M = 0.0
    _Z_MAX_M = 1000.0

    def __init__(
        self,
        density_kg_m3: float = 1.2,
        temperature_k: float = 293.15,
        gravity_mps2: float = 9.81,
    ) -> None:
        for name, value, lo, hi in (
            ("density_kg_m3", density_kg_m3, 0.5, 1.5),
            ("temperature_k", temperature_k, 250.0, 330.0),
            ("gravity_mps2", gravity_mps2, 9.7, 9.9),
        ):
            if not (math.isfinite(value) and lo <= value <= hi):
                raise InputError(
                    f"EarthLabAtmosphere: {name} must be in [{lo}, {hi}] for indoor air on "
                    f"Earth, got {value!r}"
                )
        self._rho = float(density_kg_m3)
        self._t = float(temperature_k)
        self._g = float(gravity_mps2)
        self._mu = sutherland_viscosity_pa_s(self._t, _AIR_MU0_PA_S, _AIR_T0_K, _AIR_S_K)

    def __repr__(self) -> str:
        return (
            f"EarthLabAtmosphere(density_kg_m3={self._rho}, temperature_k={self._t}, "
            f"gravity_mps2={self._g})"
        )

    @property
    def gravity_mps2(self) -> float:
        """Gravitational acceleration, m/s²."""
        return self._g

    @property
    def valid_altitude_range_m(self) -> tuple[float, float]:
        """(0, 1000) m above the lab floor."""
        return (self._Z_MIN_M, self._Z_MAX_M)

    def _const(self, z_m: float | _FloatArray, value: float) -> float | _FloatArray:
        if isinstance(z_m, np.ndarray):
            return np.full(z_m.shape, value)
        return value

    @overload
    def density_kg_m3(self, z_m: float) -> float: ...
    @overload
    def density_kg_m3(self, z_m: _FloatArray) -> _FloatArray: ...
    def density_kg_m3(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Density, kg/m³ (uniform); a float for a float, an array of ``z_m``'s shape else."""
        return self._const(z_m, self._rho)

    @overload
    def temperature_k(self, z_m: float) -> float: ...
    @overload
    def temperature_k(self, z_m: _FloatArray) -> _FloatArray: ...
    def temperature_k(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Temperature, K (uniform)."""
        return self._const(z_m, self._t)

    @overload
    def pressure_pa(self, z_m: float) -> float: ...
    @overload
    def pressure_pa(self, z_m: _FloatArray) -> _FloatArray: ...
    def pressure_pa(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Pressure ``rho R T``, Pa (uniform: the hydrostatic 0.01 %/m change is ignored)."""
        return self._const(z_m, self._rho * self._R_AIR_J_KG_K * self._t)

    @overload
    def viscosity_pa_s(self, z_m: float) -> float: ...
    @overload
    def viscosity_pa_s(self, z_m: _FloatArray) -> _FloatArray: ...
    def viscosity_pa_s(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Dynamic viscosity of air (Sutherland), Pa s."""
        return self._const(z_m, self._mu)

    @overload
    def density_scale_height_m(self, z_m: float) -> float: ...
    @overload
    def density_scale_height_m(self, z_m: _FloatArray) -> _FloatArray: ...
    def density_scale_height_m(self, z_m: float | _FloatArray) -> float | _FloatArray:
        """Infinite: the lab air is uniform."""
        return self._const(z_m, math.inf)
