"""Flight dynamics of a spherical superpressure balloon, and the laboratory rig's thrusters.

The balloon is a point mass with the envelope's constant volume ``V``. Its state is
``[x, y, z, vx, vy, vz]`` (world axes, metres and m/s), followed by three integrator states of
the thruster controller when thrusters are fitted.

Sizing
    ``V = m / rho(z_f)``: buoyancy equals the weight of the whole system at the float
    altitude ``z_f``. The system mass ``m = spec.system_mass_kg`` *includes the lift gas*
    (envelope, gondola, payload and gas), so no separate gas term appears below. The envelope
    is a sphere: radius ``r = (3V / 4 pi)^(1/3)``, frontal area ``A = pi r^2``.

Equation of motion (``rho``, the air velocity ``u`` and its material acceleration ``Du/Dt`` all
taken at the balloon's centre)::

    (m + C_a rho V) dv/dt = (rho V - m) g_vec                 buoyancy and weight
                          + (1 + C_a) rho V Du/Dt             Froude–Krylov + added mass
                          + 1/2 rho C_d A |u - v| (u - v)     quadratic drag, relative wind
                          + F_thrust                          lab thrusters (PI, saturated)

    ``g_vec = (0, 0, -g)``. The Froude–Krylov term is the pressure-gradient force of the
    accelerating air on the displaced volume, and the added-mass force ``C_a rho V (Du/Dt -
    dv/dt)`` is written with the relative acceleration, so its ``dv/dt`` part sits on the left.
    Because a floating balloon has ``rho V ≈ m`` these terms make it follow the air's
    accelerations almost exactly; drag then only damps what is left. History (Basset) forces,
    rotation and the envelope's finite size against the smallest eddies are not modelled.

Small vertical oscillations
    About ``z_f``, ``rho V - m ≈ -m dz / H_rho`` with the local density scale height ``H_rho``,
    and the inertia is ``m (1 + C_a)``, so ``omega^2 = g / (H_rho (1 + C_a))``: on Mars about
    430 s (H_rho = 11.6 km, C_a = 0.5). See :meth:`BalloonDynamics.vertical_period_s`.

Thrusters (laboratory rig)
    A PI loop on each velocity axis: ``a_cmd = k_p e_v + k_i ∫ e_v``, thrust
    ``F = F_max tanh(m_eff a_cmd / F_max)`` per axis (a smooth saturation, so the right-hand side
    stays differentiable for the adaptive integrator), with ``m_eff = m + C_a rho V``. The
    horizontal velocity error is against ``ThrusterSpec.velocity_mps`` (or, flying a route, the
    guidance's command: :meth:`BalloonDynamics.command_velocity`); the vertical velocity
    command is ``k_p (z_f - z)``, an outer height loop around the same PI velocity loop (a PI on
    height alone would be unstable: nothing would damp it), or the guidance's height hold. The
    closed height loop's characteristic polynomial ``s^3 + k_p s^2 + (k_p^2 + k_i) s + k_i k_p``
    is stable for any positive gains. The integrators use back-calculation anti-windup:
    ``d/dt ∫e = e + (a - a_cmd) / k_p``, so they stop growing once the thrust saturates.

Integration
    :func:`scipy.integrate.solve_ivp` with DOP853 (8th order: the right-hand side is smooth, so
    a high order pays) and dense output. Positions are integrated as offsets from the start of
    each propagation, so the absolute tolerance on position means the same 1 km or 1000 km from
    the origin. Default tolerances: rtol 1e-10, atol 1e-7 m on positions, 1e-9 m/s on
    velocities (the velocity atol only matters near rest, as in the lab; at Mars wind speeds
    rtol dominates). How they were chosen: against a DOP853 reference at rtol 1e-13, chained
    42 s frame cycles of Mars flight in winds from 5 m/s with 10 % turbulence to 30 m/s with
    30 %, the worst position error inside one frame cycle was 4e-7 m (rtol 1e-8: 1.5e-4 m;
    rtol 1e-6: 4e-3 m, the loosest setting that still met the 1 cm budget everywhere). The
    default costs 2–3 times the right-hand-side evaluations of rtol 1e-6 (about 50 ms for
    420 s of flight) and leaves four orders of magnitude of margin. Over 10 minutes in the
    default wind the error stays near 1e-6 m (the tests check it against a fixed-step RK4);
    in strong turbulence the trajectory is chaotic (a 1 mm change of the start grows to metres
    or more in 10 minutes), so no tolerance bounds the long-horizon error: what is controlled
    is the error per frame cycle.

Examples
--------
>>> import numpy as np
>>> from ilp.scenario import BalloonSpec
>>> from ilp.sim.atmosphere import MarsAtmosphere
>>> from ilp.sim.wind import NoWind
>>> dyn = BalloonDynamics(BalloonSpec(), MarsAtmosphere(), NoWind(), 500.0)
>>> round(dyn.volume_m3)
695
>>> traj = dyn.propagate(0.0, dyn.initial_state(0.0, 0.0), 42.0)
>>> traj.state_at(21.0).shape
(6,)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

from ilp import _validate as check
from ilp.errors import InputError
from ilp.scenario import BalloonSpec, ThrusterSpec
from ilp.sim.atmosphere import Atmosphere
from ilp.sim.wind import WindField

__all__ = [
    "DEFAULT_ATOL_M",
    "DEFAULT_ATOL_MPS",
    "DEFAULT_RTOL",
    "BalloonDynamics",
    "BalloonTrajectory",
]

_FloatArray = NDArray[np.float64]

#: Default relative tolerance of the adaptive integrator.
DEFAULT_RTOL = 1e-10
#: Default absolute tolerance on position offsets, metres.
DEFAULT_ATOL_M = 1e-7
#: Default absolute tolerance on velocities (and the controller's integrators), m/s (m).
DEFAULT_ATOL_MPS = 1e-9


@dataclass(frozen=True)
class BalloonTrajectory:
    """One propagation of the balloon: the state at any time between its two ends.

    Attributes
    ----------
    t0_s, t1_s : float
        Start and end times, seconds.
    initial_state, final_state : ndarray of shape (n_state,)
        The full state at ``t0_s`` and ``t1_s`` (``final_state`` continues the next
        propagation).
    n_rhs_evaluations : int
        Right-hand-side evaluations the integrator used.
    n_steps : int
        Accepted integration steps.
    """

    t0_s: float
    t1_s: float
    initial_state: _FloatArray
    final_state: _FloatArray
    n_rhs_evaluations: int
    n_steps: int
    _dense: Callable[[ArrayLike], ArrayLike] | None = field(repr=False)
    _origin: _FloatArray = field(repr=False)

    def state_at(self, t_s: ArrayLike) -> _FloatArray:
        """The full state at time(s) inside ``[t0_s, t1_s]``.

        Parameters
        ----------
        t_s : float or array_like of shape (n,)
            Times, seconds (1 ns of slack at either end).

        Returns
        -------
        ndarray of shape (n_state,) or (n, n_state)
            ``[x, y, z, vx, vy, vz, (controller integrators)]`` in m and m/s; the ends are the
            exact initial and final states.
        """
        t = np.asarray(t_s, dtype=np.float64)
        lo, hi = self.t0_s - 1e-9, self.t1_s + 1e-9
        if t.size and (not np.all(np.isfinite(t)) or t.min() < lo or t.max() > hi):
            raise InputError(
                f"state_at: time(s) from {t.min()!r} to {t.max()!r} s are outside this "
                f"trajectory's [{self.t0_s}, {self.t1_s}] s"
            )
        if t.ndim == 0:
            tf = float(t)
            if tf >= self.t1_s:
                return self.final_state.copy()
            if tf <= self.t0_s or self._dense is None:
                return self.initial_state.copy()
            return np.asarray(self._dense(tf), dtype=np.float64) + self._origin
        if self._dense is None:
            return np.repeat(self.initial_state[None, :], t.size, axis=0).reshape(*t.shape, -1)
        tc = np.clip(t.ravel(), self.t0_s, self.t1_s)
        out = np.asarray(self._dense(tc), dtype=np.float64).T + self._origin
        out[tc >= self.t1_s] = self.final_state
        out[tc <= self.t0_s] = self.initial_state
        return out.reshape(*t.shape, -1)


class BalloonDynamics:
    """Equations of motion of a constant-volume balloon, and their integration.

    Parameters
    ----------
    spec : BalloonSpec
        Mass (lift gas included), drag and added-mass coefficients, initial height offset.
    atmosphere : Atmosphere
        The gas the balloon floats in (:class:`~ilp.sim.atmosphere.MarsAtmosphere` or
        :class:`~ilp.sim.atmosphere.EarthLabAtmosphere`).
    wind : WindField
        The air's velocity and material acceleration.
    float_altitude_m : float
        World z (m) where the balloon is neutrally buoyant; the volume is sized for it.
    thrusters : ThrusterSpec or None, optional
        The laboratory rig's propulsion; ``None`` or ``enabled=False`` for none.
    rtol : float, optional
        Relative tolerance of the integrator.
    atol_m, atol_mps : float, optional
        Absolute tolerances on position offsets (m) and on velocities (m/s).

    Raises
    ------
    InputError
        If the float altitude (or the start altitude with ``spec.initial_offset_m``) is outside
        the atmosphere model's range, the density there is not a usable positive number, or a
        tolerance is not positive.
    """

    def __init__(
        self,
        spec: BalloonSpec,
        atmosphere: Atmosphere,
        wind: WindField,
        float_altitude_m: float,
        thrusters: ThrusterSpec | None = None,
        *,
        rtol: float = DEFAULT_RTOL,
        atol_m: float = DEFAULT_ATOL_M,
        atol_mps: float = DEFAULT_ATOL_MPS,
    ) -> None:
        name = type(atmosphere).__name__
        z_lo, z_hi = atmosphere.valid_altitude_range_m
        zf = float(float_altitude_m)
        if not (math.isfinite(zf) and z_lo <= zf <= z_hi):
            raise InputError(
                f"BalloonDynamics: float_altitude_m = {float_altitude_m!r} m is outside the "
                f"{name} model's range [{z_lo:g}, {z_hi:g}] m"
            )
        z_start = zf + spec.initial_offset_m
        if not (math.isfinite(z_start) and z_lo <= z_start <= z_hi):
            raise InputError(
                f"BalloonDynamics: start altitude float_altitude_m + initial_offset_m = "
                f"{z_start!r} m is outside the {name} model's range [{z_lo:g}, {z_hi:g}] m"
            )
        rho_f = float(atmosphere.density_kg_m3(zf))
        # Anything below a thousandth of the Mars surface density, or above water, means a
        # broken atmosphere model, not a balloon we can size.
        if not (math.isfinite(rho_f) and 1e-5 <= rho_f <= 1e3):
            raise InputError(
                f"BalloonDynamics: {name} density at float_altitude_m = {zf:g} m is "
                f"{rho_f!r} kg/m³; need a finite value in [1e-5, 1e3] kg/m³ to size the envelope"
            )
        g = check.positive(f"BalloonDynamics: {name} gravity", atmosphere.gravity_mps2)
        for tol_name, tol in (("rtol", rtol), ("atol_m", atol_m), ("atol_mps", atol_mps)):
            check.in_range(f"BalloonDynamics: {tol_name}", tol, 0, 1, low_open=True, high_open=True)
        for needed in ("velocity_and_acceleration", "velocity_mps"):
            if not callable(getattr(wind, needed, None)):
                raise InputError(
                    f"BalloonDynamics: wind {type(wind).__name__} has no {needed}() method"
                )

        self.spec = spec
        self.atmosphere = atmosphere
        self.wind = wind
        self.float_altitude_m = zf
        self.gravity_mps2 = g
        self.mass_kg = float(spec.system_mass_kg)
        self.volume_m3 = self.mass_kg / rho_f
        self.radius_m = (3.0 * self.volume_m3 / (4.0 * math.pi)) ** (1.0 / 3.0)
        self.diameter_m = 2.0 * self.radius_m
        self.area_m2 = math.pi * self.radius_m**2
        self.drag_coefficient = float(spec.drag_coefficient)
        self.added_mass_coefficient = float(spec.added_mass_coefficient)
        self._half_cda = 0.5 * self.drag_coefficient * self.area_m2
        self.rtol = float(rtol)

        self.thrusters = thrusters if thrusters is not None and thrusters.enabled else None
        if self.thrusters is not None:
            vx, vy = self.thrusters.velocity_mps
            if not (math.isfinite(vx) and math.isfinite(vy)):
                raise InputError(
                    f"BalloonDynamics: thruster velocity_mps must be finite, got {(vx, vy)!r}"
                )
            self._v_cmd = (float(vx), float(vy))
            #: The vertical velocity command of a route's guidance (None: hold z_f on truth).
            self._vz_cmd: float | None = None
            self._kp = float(self.thrusters.gain_p)
            self._ki = float(self.thrusters.gain_i)
            self._f_max = float(self.thrusters.max_thrust_n)
        self.n_state = 6 if self.thrusters is None else 9
        self._atol = np.array([atol_m] * 3 + [atol_mps] * (self.n_state - 3))

    def __repr__(self) -> str:
        return (
            f"BalloonDynamics(mass_kg={self.mass_kg}, volume_m3={self.volume_m3:.6g}, "
            f"float_altitude_m={self.float_altitude_m}, thrusters={self.thrusters is not None})"
        )

    # ------------------------------------------------------------------ analytic figures

    def added_mass_kg(self, z_m: float | None = None) -> float:
        """Added mass ``C_a rho V`` (kg) at altitude ``z_m`` (default: the float altitude)."""
        z = self.float_altitude_m if z_m is None else float(z_m)
        return (
            self.added_mass_coefficient * float(self.atmosphere.density_kg_m3(z)) * self.volume_m3
        )

    def vertical_period_s(self) -> float:
        """Period (s) of small vertical oscillations about the float altitude in still air.

        ``omega^2 = g / (H_rho (1 + C_a))`` (the module notes derive it); ``inf`` in a uniform
        atmosphere (no restoring force).
        """
        h_rho = float(self.atmosphere.density_scale_height_m(self.float_altitude_m))
        if not math.isfinite(h_rho) or h_rho <= 0.0:
            return math.inf
        omega2 = self.gravity_mps2 / (h_rho * (1.0 + self.added_mass_coefficient))
        return 2.0 * math.pi / math.sqrt(omega2)

    def drag_time_constant_s(self, relative_speed_mps: float) -> float:
        """Time (s) for quadratic drag to halve an initial relative speed at the float level.

        For ``(m + C_a rho V) dw/dt = -1/2 rho C_d A w^2`` (steady wind, no other force on the
        horizontal), ``w(t) = w0 / (1 + t / tau)`` with ``tau = (m + C_a rho V) /
        (1/2 rho C_d A w0)``: the relative speed halves after ``tau``.
        """
        w0 = abs(float(relative_speed_mps))
        if w0 == 0.0:
            return math.inf
        rho = float(self.atmosphere.density_kg_m3(self.float_altitude_m))
        m_eff = self.mass_kg + self.added_mass_kg()
        return m_eff / (rho * self._half_cda * w0)

    def reynolds_number(self, t_s: float, state: ArrayLike) -> float:
        """Reynolds number ``rho |u - v| D / mu`` of the envelope at a state.

        The drag coefficient is taken constant (spec); it holds for a sphere between
        Re ≈ 1e3 and the drag crisis near 2e5, the range of a floating balloon's relative
        speeds of a few cm/s to a few m/s.
        """
        s = np.asarray(state, dtype=np.float64)
        z = float(s[2])
        u = self.wind.velocity_mps(float(t_s), s[:3])
        rel = float(np.linalg.norm(u - s[3:6]))
        rho = float(self.atmosphere.density_kg_m3(z))
        mu = float(self.atmosphere.viscosity_pa_s(z))
        return rho * rel * self.diameter_m / mu

    # ------------------------------------------------------------------ dynamics

    def initial_state(self, x_m: float, y_m: float, t_s: float = 0.0) -> _FloatArray:
        """The balloon at rest in the air at ``(x, y, z_f + spec.initial_offset_m)``.

        Parameters
        ----------
        x_m, y_m : float
            World position, metres.
        t_s : float, optional
            Time of the state (the wind is evaluated then), seconds.

        Returns
        -------
        ndarray of shape (n_state,)
            Position, the local air velocity, and zeroed controller integrators.
        """
        p = np.array([x_m, y_m, self.float_altitude_m + self.spec.initial_offset_m], float)
        if not np.all(np.isfinite(p)):
            raise InputError(f"initial_state: position must be finite, got {p.tolist()}")
        u = np.asarray(self.wind.velocity_mps(float(t_s), p), dtype=np.float64)
        return np.concatenate([p, u, np.zeros(self.n_state - 6)])

    def rhs(self, t_s: float, state: _FloatArray) -> _FloatArray:
        """Time derivative of the full state.

        Parameters
        ----------
        t_s : float
            Time, seconds.
        state : ndarray of shape (n_state,)
            ``[x, y, z, vx, vy, vz, (integrators of the velocity errors, m)]``.

        Returns
        -------
        ndarray of shape (n_state,)
            ``[v, dv/dt, (d/dt of the integrators)]`` in m/s and m/s².
        """
        p = state[:3]
        v = state[3:6]
        z = float(p[2])
        rho = float(self.atmosphere.density_kg_m3(z))
        u, du_dt = self.wind.velocity_and_acceleration(t_s, p)
        rel = u - v
        rho_v = rho * self.volume_m3
        m_eff = self.mass_kg + self.added_mass_coefficient * rho_v
        speed = math.sqrt(float(rel @ rel))
        force = (rho * self._half_cda * speed) * rel + (
            (1.0 + self.added_mass_coefficient) * rho_v
        ) * du_dt
        force[2] += (rho_v - self.mass_kg) * self.gravity_mps2
        out = np.empty(self.n_state)
        out[:3] = v
        if self.thrusters is None:
            out[3:6] = force / m_eff
            return out
        thrust, e, a_cmd = self._controller(state, m_eff)
        out[3:6] = (force + thrust) / m_eff
        out[6:9] = e + (thrust / m_eff - a_cmd) / self._kp
        return out

    def _controller(
        self, state: _FloatArray, m_eff: float
    ) -> tuple[_FloatArray, _FloatArray, _FloatArray]:
        """Thrust (N), velocity error (m/s) and commanded acceleration (m/s²) at a state."""
        v = state[3:6]
        e = np.array(
            [
                self._v_cmd[0] - v[0],
                self._v_cmd[1] - v[1],
                (
                    self._kp * (self.float_altitude_m - float(state[2]))
                    if self._vz_cmd is None
                    else self._vz_cmd
                )
                - v[2],
            ]
        )
        a_cmd = self._kp * e + self._ki * state[6:9]
        thrust = self._f_max * np.tanh(m_eff * a_cmd / self._f_max)
        return thrust, e, a_cmd

    def command_velocity(self, v_mps: tuple[float, float, float] | None) -> None:
        """Track a commanded velocity from now on (a route's guidance), or go back to the
        scenario's fixed one and the height hold on ``z_f`` (``None``).

        Parameters
        ----------
        v_mps : (float, float, float) or None
            ``(vx, vy, vz)``, world axes, m/s: the horizontal command replaces
            ``ThrusterSpec.velocity_mps`` and the vertical one the outer height loop.

        Raises
        ------
        InputError
            Without thrusters, or for a command that is not three finite numbers.
        """
        if self.thrusters is None:
            raise InputError("command_velocity: this balloon has no thrusters")
        if v_mps is None:
            vx, vy = self.thrusters.velocity_mps
            self._v_cmd, self._vz_cmd = (float(vx), float(vy)), None
            return
        if len(v_mps) != 3 or not all(math.isfinite(float(c)) for c in v_mps):
            raise InputError(f"command_velocity: expected 3 finite numbers, got {v_mps!r}")
        self._v_cmd = (float(v_mps[0]), float(v_mps[1]))
        self._vz_cmd = float(v_mps[2])

    def thrust_n(self, state: ArrayLike) -> _FloatArray:
        """Thrust (N, world axes) the controller applies at a full state; zeros without thrusters.

        Parameters
        ----------
        state : array_like of shape (n_state,)

        Returns
        -------
        ndarray of shape (3,)
            Each component within ``±max_thrust_n``.
        """
        s = np.asarray(state, dtype=np.float64)
        if self.thrusters is None:
            return np.zeros(3)
        m_eff = self.mass_kg + self.added_mass_kg(float(s[2]))
        return self._controller(s, m_eff)[0]

    def propagate(self, t0_s: float, state0: ArrayLike, t1_s: float) -> BalloonTrajectory:
        """Integrate from ``(t0_s, state0)`` to ``t1_s``.

        Parameters
        ----------
        t0_s : float
            Start time, seconds.
        state0 : array_like of shape (n_state,)
            Full state at ``t0_s`` (from :meth:`initial_state` or a previous
            :attr:`BalloonTrajectory.final_state`).
        t1_s : float
            End time, seconds (``>= t0_s``).

        Returns
        -------
        BalloonTrajectory
            Dense output: :meth:`BalloonTrajectory.state_at` at any time in between.

        Raises
        ------
        InputError
            For a bad state or times, or if the balloon leaves the atmosphere model's range.
        """
        y0 = np.array(state0, dtype=np.float64)
        if y0.shape != (self.n_state,) or not np.all(np.isfinite(y0)):
            raise InputError(
                f"propagate: state0 must be {self.n_state} finite numbers "
                f"(x, y, z, vx, vy, vz{', 3 integrators' if self.n_state == 9 else ''}), "
                f"got shape {y0.shape}"
            )
        t0, t1 = float(t0_s), float(t1_s)
        if not (math.isfinite(t0) and math.isfinite(t1) and t1 >= t0):
            raise InputError(f"propagate: need finite t1_s >= t0_s, got {t0_s!r} -> {t1_s!r}")
        if t1 == t0:
            return BalloonTrajectory(t0, t1, y0, y0.copy(), 0, 0, None, np.zeros(self.n_state))
        origin = np.zeros(self.n_state)
        origin[:3] = y0[:3]

        def fun(t: float, y: _FloatArray) -> _FloatArray:
            return self.rhs(t, y + origin)

        sol = solve_ivp(
            fun,
            (t0, t1),
            y0 - origin,
            method="DOP853",
            rtol=self.rtol,
            atol=self._atol,
            dense_output=True,
        )
        if sol.status != 0:
            raise InputError(f"propagate: integration failed at t = {sol.t[-1]} s: {sol.message}")
        z_lo, z_hi = self.atmosphere.valid_altitude_range_m
        z_path = sol.y[2] + origin[2]
        if z_path.min() < z_lo or z_path.max() > z_hi:
            raise InputError(
                f"propagate: the balloon left the {type(self.atmosphere).__name__} range "
                f"[{z_lo:g}, {z_hi:g}] m (z from {z_path.min():.1f} to {z_path.max():.1f} m)"
            )
        final = sol.y[:, -1] + origin
        return BalloonTrajectory(t0, t1, y0, final, int(sol.nfev), len(sol.t) - 1, sol.sol, origin)
