"""Wind fields the balloon drifts in: a sheared mean profile plus synthetic turbulence.

A :class:`WindField` gives the air velocity at a time and place, and the air's material
(Lagrangian) acceleration ``Du/Dt = du/dt + (u . grad) u`` there, which the balloon needs for the
Froude–Krylov and added-mass forces. Both are smooth in time and position so that an adaptive
ODE integrator can take long steps through them.

:class:`ProfileWind`
    *Mean wind.* Horizontal, toward ``spec.toward_deg`` (clockwise from north), with
    ``spec.speed_mps`` at ``float_height_m`` above the ground and a power law
    ``U(h) = U_f (h / h_f)^alpha`` in the height ``h`` above the ground. The power law is kept
    above the float height too (Mars winds keep strengthening through the lowest kilometres),
    because capping it there would put a kink in the shear exactly where the balloon floats.
    Near the ground ``h`` is replaced by a smooth maximum with 1 % of the float height, so the
    profile stays finite and smooth down to (and below) the surface.

    *The ground it follows* is the caller's terrain smoothed at half the float height: the mean
    flow at height h responds to relief at horizontal scales of about h, not to single craters,
    and an unsmoothed DEM (bilinear, C0) would make the wind non-differentiable. Node values on a
    grid of that spacing are the mean of 3 × 3 terrain samples around each node, computed lazily
    and cached; between nodes a cubic B-spline (C², an approximating spline, which also smooths)
    gives the ground height and its slope.

    *Turbulence* is a sum of random Fourier modes (kinematic simulation): ``n_modes``
    wavenumbers log-spaced (and jittered within their band) from 0.1/L to ``2 pi /
    min_wavelength_m``, each with a random direction, a random polarisation perpendicular to its
    wavevector (so the isotropic field is divergence-free) and a random phase, with amplitudes
    from the von Kármán energy spectrum::

        E(k) ∝ (k L)^4 / (1 + (k L)^2)^(17/6),   L = spec.turbulence_length_m

    (with this convention the longitudinal integral scale is 0.747 L). The isotropic field is
    then scaled per component so that the RMS of each horizontal component is exactly
    ``turbulence_intensity × speed_mps`` and the vertical RMS exactly ``vertical_rms_mps``, as
    space averages of this realisation (the scaling makes the anisotropic field slightly
    compressible, which a point balloon cannot notice). The field is advected frozen with the
    mean wind at the float height (Taylor's hypothesis) and each mode also drifts in phase at
    its eddy-turnover rate ``omega(k) = sqrt(k^3 E(k))``: slow for large eddies, which live for
    L / u' (minutes to an hour), faster for small ones. The turbulence is homogeneous: its
    intensity does not change with height.

    Everything random is drawn from ``rng`` in the constructor; afterwards the field is a
    deterministic function of (t, p), and the same seed gives the same bytes.

:class:`NoWind`
    Still air (the laboratory).

Examples
--------
>>> import numpy as np
>>> from ilp.scenario import WindSpec
>>> wind = ProfileWind(WindSpec(), 0.0, 2000.0, np.random.default_rng(1))
>>> u = wind.velocity_mps(0.0, np.array([0.0, 0.0, 2000.0]))
>>> u.shape
(3,)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ilp import _validate as check
from ilp.errors import InputError
from ilp.scenario import WindSpec

__all__ = [
    "NoWind",
    "ProfileWind",
    "WindField",
    "von_karman_energy_spectrum",
]

_FloatArray = NDArray[np.float64]

#: Ground callable: heights (m) at world (x, y). Called with 1-D float arrays (and expected to
#: return an array of their shape) when it accepts them, else with floats, one point at a time.
GroundHeight = Callable[[Any, Any], ArrayLike]


class WindField(Protocol):
    """An air velocity field in world axes (x east, y north, z up), m/s."""

    def velocity_mps(self, t_s: ArrayLike, p_m: ArrayLike) -> _FloatArray:
        """Air velocity.

        Parameters
        ----------
        t_s : float or ndarray broadcastable to ``p_m.shape[:-1]``
            Time, seconds.
        p_m : array_like of shape (3,) or (..., 3)
            World position, metres.

        Returns
        -------
        ndarray of shape ``p_m.shape``
            Air velocity, m/s.
        """
        ...

    def velocity_and_acceleration(
        self, t_s: float, p_m: _FloatArray
    ) -> tuple[_FloatArray, _FloatArray]:
        """Air velocity (m/s) and its material derivative ``Du/Dt`` (m/s²) at one point.

        Parameters
        ----------
        t_s : float
            Time, seconds.
        p_m : ndarray of shape (3,)
            World position, metres.

        Returns
        -------
        u_mps, du_dt_mps2 : ndarray of shape (3,)
        """
        ...


class NoWind:
    """Still air: zero velocity and acceleration everywhere, at all times."""

    def __repr__(self) -> str:
        return "NoWind()"

    def velocity_mps(self, t_s: ArrayLike, p_m: ArrayLike) -> _FloatArray:
        """Zeros of the shape of ``p_m`` ((3,) or (..., 3)), m/s."""
        p = np.asarray(p_m, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise InputError(f"NoWind: p_m must have shape (3,) or (..., 3), got {p.shape}")
        return np.zeros(p.shape)

    def velocity_and_acceleration(
        self, t_s: float, p_m: _FloatArray
    ) -> tuple[_FloatArray, _FloatArray]:
        """Zero velocity (m/s) and zero acceleration (m/s²), each of shape (3,)."""
        return np.zeros(3), np.zeros(3)


def von_karman_energy_spectrum(k_rad_m: ArrayLike, length_m: float) -> _FloatArray:
    """The von Kármán energy spectrum normalised to unit turbulent kinetic energy.

    Parameters
    ----------
    k_rad_m : array_like of any shape
        Wavenumber magnitude, rad/m.
    length_m : float
        Length scale L of ``E ∝ (kL)^4 / (1 + (kL)^2)^(17/6)``; the longitudinal integral
        scale is 0.747 L.

    Returns
    -------
    ndarray of the shape of ``k_rad_m``
        ``E(k)`` in m/rad with ``∫ E dk = 1``; multiply by ``(3/2) u'^2`` for a field whose
        components each have RMS ``u'``.
    """
    x = np.asarray(k_rad_m, dtype=np.float64) * length_m
    # ∫_0^∞ x^4 / (1 + x^2)^(17/6) dx = B(5/2, 1/3) / 2.
    norm = 0.5 * math.gamma(2.5) * math.gamma(1.0 / 3.0) / math.gamma(17.0 / 6.0)
    return length_m * x**4 / (1.0 + x * x) ** (17.0 / 6.0) / norm


def _bspline_weights(u: float) -> tuple[tuple[float, float, float, float], tuple[float, ...]]:
    """Cubic B-spline weights of nodes i-1..i+2 at fraction ``u`` of cell i, and d/du."""
    v = 1.0 - u
    u2 = u * u
    w = (
        v * v * v / 6.0,
        (3.0 * u2 * u - 6.0 * u2 + 4.0) / 6.0,
        (-3.0 * u2 * u + 3.0 * u2 + 3.0 * u + 1.0) / 6.0,
        u2 * u / 6.0,
    )
    dw = (-0.5 * v * v, 0.5 * (3.0 * u2 - 4.0 * u), 0.5 * (-3.0 * u2 + 2.0 * u + 1.0), 0.5 * u2)
    return w, dw


def _bspline_weights_array(u: _FloatArray) -> tuple[_FloatArray, _FloatArray]:
    """Vectorised :func:`_bspline_weights`: arrays of shape (4, n)."""
    v = 1.0 - u
    u2 = u * u
    w = np.stack(
        [
            v**3 / 6.0,
            (3.0 * u2 * u - 6.0 * u2 + 4.0) / 6.0,
            (-3.0 * u2 * u + 3.0 * u2 + 3.0 * u + 1.0) / 6.0,
            u2 * u / 6.0,
        ]
    )
    dw = np.stack(
        [-0.5 * v * v, 0.5 * (3.0 * u2 - 4.0 * u), 0.5 * (-3.0 * u2 + 2.0 * u + 1.0), 0.5 * u2]
    )
    return w, dw


class _SmoothGround:
    """The terrain as the mean wind sees it: block means on a grid, cubic-B-spline smoothed.

    Parameters
    ----------
    ground : callable or float
        Terrain height (m) at world (x, y); arrays in, array out is used when it works, else
        one call per point. A float is a flat ground at that height.
    spacing_m : float
        Node spacing, metres.
    """

    #: Terrain samples per node along each axis (their mean is the node value).
    _SUB = 3

    def __init__(self, ground: GroundHeight | float, spacing_m: float) -> None:
        self._flat: float | None = None
        self._fn: GroundHeight | None = None
        if isinstance(ground, int | float):
            self._flat = check.finite("ProfileWind: flat ground height", ground)
        elif callable(ground):
            self._fn = ground
        else:
            raise InputError(
                "ProfileWind: ground_height_m must be a callable (x, y) -> height or a float, "
                f"got {type(ground).__name__}"
            )
        self._dx = float(spacing_m)
        self._nodes: dict[tuple[int, int], float] = {}
        self._vectorised: bool | None = None
        self._block_key: tuple[int, int] | None = None
        self._block = np.zeros((4, 4))
        off = (np.arange(self._SUB) - (self._SUB - 1) / 2.0) * (self._dx / self._SUB)
        ox, oy = np.meshgrid(off, off, indexing="ij")
        self._ox = ox.ravel()
        self._oy = oy.ravel()

    def _sample(self, xs: _FloatArray, ys: _FloatArray) -> _FloatArray:
        assert self._fn is not None
        out: _FloatArray | None = None
        if self._vectorised is not False:
            try:
                res = np.asarray(self._fn(xs, ys), dtype=np.float64)
                if res.shape == xs.shape:
                    out = res
                    self._vectorised = True
            except (TypeError, ValueError):
                out = None
            if out is None:
                self._vectorised = False
        if out is None:
            out = np.array(
                [
                    float(np.asarray(self._fn(float(a), float(b))))
                    for a, b in zip(xs, ys, strict=True)
                ]
            )
        if not np.all(np.isfinite(out)):
            bad = int(np.argmax(~np.isfinite(out)))
            raise InputError(
                f"ProfileWind: ground_height_m({xs[bad]:.1f}, {ys[bad]:.1f}) is not finite "
                f"({out[bad]}); the wind needs the terrain under and around the balloon"
            )
        return out

    def _ensure(self, keys: list[tuple[int, int]]) -> None:
        missing = [k for k in dict.fromkeys(keys) if k not in self._nodes]
        if not missing:
            return
        idx = np.array(missing, dtype=np.float64)
        xs = (idx[:, :1] * self._dx + self._ox[None, :]).ravel()
        ys = (idx[:, 1:] * self._dx + self._oy[None, :]).ravel()
        vals = self._sample(xs, ys).reshape(len(missing), -1).mean(axis=1)
        for key, val in zip(missing, vals, strict=True):
            self._nodes[key] = float(val)

    def at(self, x: float, y: float) -> tuple[float, float, float]:
        """Smoothed ground height (m) and its slopes d/dx, d/dy at one point."""
        if self._flat is not None:
            return self._flat, 0.0, 0.0
        fx, fy = x / self._dx, y / self._dx
        ix, iy = math.floor(fx), math.floor(fy)
        if self._block_key != (ix, iy):
            keys = [(ix + a, iy + b) for a in range(-1, 3) for b in range(-1, 3)]
            self._ensure(keys)
            self._block = np.array([self._nodes[k] for k in keys]).reshape(4, 4)
            self._block_key = (ix, iy)
        wx, dwx = _bspline_weights(fx - ix)
        wy, dwy = _bspline_weights(fy - iy)
        b = self._block
        bwy = b @ np.array(wy)
        g = float(np.dot(wx, bwy))
        gx = float(np.dot(dwx, bwy)) / self._dx
        gy = float(np.dot(wx, b @ np.array(dwy))) / self._dx
        return g, gx, gy

    def many(self, x: _FloatArray, y: _FloatArray) -> tuple[_FloatArray, _FloatArray, _FloatArray]:
        """Vectorised :meth:`at` for 1-D arrays ``x``, ``y`` of one length."""
        if self._flat is not None:
            return np.full(x.shape, self._flat), np.zeros(x.shape), np.zeros(x.shape)
        fx, fy = x / self._dx, y / self._dx
        ix, iy = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
        cells = np.unique(np.stack([ix, iy], axis=1), axis=0)
        keys = [
            (int(cx) + a, int(cy) + b)
            for cx, cy in cells
            for a in range(-1, 3)
            for b in range(-1, 3)
        ]
        self._ensure(keys)
        wx, dwx = _bspline_weights_array(fx - ix)
        wy, dwy = _bspline_weights_array(fy - iy)
        nodes = np.empty((4, 4, x.size))
        for a in range(4):
            for b in range(4):
                nodes[a, b] = [
                    self._nodes[(int(i) + a - 1, int(j) + b - 1)]
                    for i, j in zip(ix, iy, strict=True)
                ]
        g = np.einsum("an,bn,abn->n", wx, wy, nodes)
        gx = np.einsum("an,bn,abn->n", dwx, wy, nodes) / self._dx
        gy = np.einsum("an,bn,abn->n", wx, dwy, nodes) / self._dx
        return g, gx, gy


class ProfileWind:
    """Sheared mean wind plus frozen, slowly evolving von Kármán turbulence.

    Parameters
    ----------
    spec : WindSpec
        The scenario's wind section (``model`` must be ``"profile"``).
    ground_height_m : callable (x, y) -> height, or float
        Terrain height (m) at world (x, y); arrays in and out are used when the callable
        accepts them. A float is a flat ground (the lab floor). See the module notes on how the
        ground is smoothed.
    float_height_m : float
        Height above the ground (m) where the mean speed is ``spec.speed_mps``.
    rng : numpy.random.Generator
        Source of every random draw (made here, once).
    n_modes : int, optional
        Number of Fourier modes of the turbulence.
    min_wavelength_m : float, optional
        Shortest turbulent wavelength, metres. Defaults to L/10 (50 m for L = 500 m, about
        five diameters of a 10 kg Mars balloon). Shorter eddies approach the envelope's own size,
        where a point model of the balloon stops holding (the envelope average of a mode,
        ``sin(kr)/(kr)``, is 0.7 at 25 m and 0 at 11 m), and they make the flight chaotic on
        the time scale of a few frames: with L/50, a 1 mm change of the start position grows to
        hundreds of metres in 10 minutes; with L/10, to millimetres or decimetres (default
        wind: 10 m/s, 10 % turbulence). They hold 9 % of the
        von Kármán energy, which the RMS normalisation returns to the longer modes.

    Attributes
    ----------
    mean_direction : ndarray of shape (3,)
        Unit vector the mean wind blows toward.
    advection_velocity_mps : ndarray of shape (3,)
        Velocity the turbulence is carried with (the mean wind at the float height).
    """

    def __init__(
        self,
        spec: WindSpec,
        ground_height_m: GroundHeight | float,
        float_height_m: float,
        rng: np.random.Generator,
        *,
        n_modes: int = 96,
        min_wavelength_m: float | None = None,
    ) -> None:
        if spec.model != "profile":
            raise InputError(
                f"ProfileWind needs wind.model 'profile', got {spec.model!r} (use NoWind for none)"
            )
        check.positive("ProfileWind: float_height_m", float_height_m)
        if not isinstance(rng, np.random.Generator):
            raise InputError(
                f"ProfileWind: rng must be a numpy.random.Generator, got {type(rng).__name__}"
            )
        if n_modes < 1:
            raise InputError(f"ProfileWind: n_modes must be >= 1, got {n_modes}")
        length = spec.turbulence_length_m
        lam_min = length / 10.0 if min_wavelength_m is None else float(min_wavelength_m)
        k_min = 0.1 / length
        k_max = 2.0 * math.pi / lam_min if lam_min > 0.0 else -1.0
        if not (math.isfinite(lam_min) and k_max > 2.0 * k_min):
            raise InputError(
                f"ProfileWind: min_wavelength_m = {lam_min!r} must be positive and shorter than "
                f"~30 turbulence lengths ({30 * length:.0f} m)"
            )
        self.spec = spec
        self.float_height_m = float(float_height_m)
        self.speed_mps = float(spec.speed_mps)
        self.shear_exponent = float(spec.shear_exponent)
        th = math.radians(spec.toward_deg)
        self.mean_direction = np.array([math.sin(th), math.cos(th), 0.0])
        self.advection_velocity_mps = self.speed_mps * self.mean_direction
        self._ground = _SmoothGround(ground_height_m, 0.5 * self.float_height_m)
        # Smooth floor of the height above ground: 1 % of the float height.
        self._h0 = 0.01 * self.float_height_m
        self._h_eff_f = float(self._h_eff(self.float_height_m)[0])

        sigma_h = spec.turbulence_intensity * self.speed_mps
        sigma_v = float(spec.vertical_rms_mps)
        self.rms_mps = np.array([sigma_h, sigma_h, sigma_v])
        if sigma_h == 0.0 and sigma_v == 0.0:
            n_modes = 0
        self._k = np.zeros((n_modes, 3))
        self._amp = np.zeros((n_modes, 3))
        self._phase_rate = np.zeros(n_modes)
        self._phase0 = np.zeros(n_modes)
        if n_modes:
            self._draw_modes(rng, n_modes, length, k_min, k_max, sigma_h, sigma_v)

    def _draw_modes(
        self,
        rng: np.random.Generator,
        n: int,
        length: float,
        k_min: float,
        k_max: float,
        sigma_h: float,
        sigma_v: float,
    ) -> None:
        edges = np.geomspace(k_min, k_max, n + 1)
        # One wavenumber per logarithmic band, placed at random inside it: a fixed ladder of
        # wavenumbers would make the field nearly periodic along some directions.
        k_mag = edges[:-1] * (edges[1:] / edges[:-1]) ** rng.random(n)
        dk = np.diff(edges)
        cos_t = rng.uniform(-1.0, 1.0, n)
        az = rng.uniform(0.0, 2.0 * math.pi, n)
        sin_t = np.sqrt(1.0 - cos_t**2)
        khat = np.stack([sin_t * np.cos(az), sin_t * np.sin(az), cos_t], axis=1)
        # Two unit vectors perpendicular to khat, and a random polarisation angle between them.
        ref = np.where(np.abs(khat[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        e1 = np.cross(khat, ref)
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(khat, e1)
        psi = rng.uniform(0.0, 2.0 * math.pi, n)
        pol = np.cos(psi)[:, None] * e1 + np.sin(psi)[:, None] * e2
        phase0 = rng.uniform(0.0, 2.0 * math.pi, n)

        spectrum = von_karman_energy_spectrum(k_mag, length)
        amp = np.sqrt(2.0 * spectrum * dk)[:, None] * pol
        # Exact component RMS for this realisation: the space mean of cos² is 1/2 per mode and
        # distinct wavevectors do not correlate.
        var = 0.5 * np.sum(amp**2, axis=0)
        target = np.array([sigma_h, sigma_h, sigma_v])
        amp *= np.where(var > 0.0, target / np.sqrt(np.where(var > 0.0, var, 1.0)), 0.0)

        # Eddy-turnover rate from the physical spectrum, with the kinetic energy per component.
        sigma_ref2 = (2.0 * sigma_h**2 + sigma_v**2) / 3.0
        omega = np.sqrt(k_mag**3 * 1.5 * sigma_ref2 * spectrum)
        self._k = khat * k_mag[:, None]
        self._amp = amp
        # theta = k . (p - c t) + omega t + phi0 = k . p + (omega - k . c) t + phi0.
        self._phase_rate = omega - self._k @ self.advection_velocity_mps
        self._phase0 = phase0
        self._omega = omega

    def __repr__(self) -> str:
        return (
            f"ProfileWind(speed_mps={self.speed_mps}, toward_deg={self.spec.toward_deg}, "
            f"float_height_m={self.float_height_m}, n_modes={len(self._phase0)})"
        )

    @property
    def n_modes(self) -> int:
        """Number of turbulent Fourier modes (0 when the turbulence is off)."""
        return len(self._phase0)

    def _h_eff(self, h: ArrayLike) -> tuple[_FloatArray, _FloatArray]:
        """Smooth max(h, h0) and its derivative d h_eff / d h."""
        h = np.asarray(h, dtype=np.float64)
        root = np.sqrt(h * h + 4.0 * self._h0 * self._h0)
        return 0.5 * (h + root), 0.5 * (1.0 + h / root)

    def ground_m(self, x_m: float, y_m: float) -> float:
        """The smoothed ground height (m) the mean wind's height above ground refers to."""
        return self._ground.at(float(x_m), float(y_m))[0]

    def mean_speed_mps(self, height_above_ground_m: ArrayLike) -> _FloatArray:
        """Mean wind speed (m/s) at a height above the (smoothed) ground, metres."""
        h_eff, _ = self._h_eff(height_above_ground_m)
        return self.speed_mps * (h_eff / self._h_eff_f) ** self.shear_exponent

    def velocity_mps(self, t_s: ArrayLike, p_m: ArrayLike) -> _FloatArray:
        """Air velocity at one or many points.

        Parameters
        ----------
        t_s : float or ndarray broadcastable to ``p_m.shape[:-1]``
            Time, seconds.
        p_m : array_like of shape (3,) or (..., 3)
            World position, metres.

        Returns
        -------
        ndarray of shape ``p_m.shape``
            Air velocity, m/s.
        """
        p = np.asarray(p_m, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise InputError(f"ProfileWind: p_m must have shape (3,) or (..., 3), got {p.shape}")
        lead = p.shape[:-1]
        t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), lead).ravel()
        q = p.reshape(-1, 3)
        g, _, _ = self._ground.many(q[:, 0], q[:, 1])
        speed = self.mean_speed_mps(q[:, 2] - g)
        u = speed[:, None] * self.mean_direction[None, :]
        if self.n_modes:
            # Chunked so that the (points, modes) phase matrix stays small.
            for s in range(0, len(q), 4096):
                theta = q[s : s + 4096] @ self._k.T
                theta += t[s : s + 4096, None] * self._phase_rate[None, :] + self._phase0
                u[s : s + 4096] += np.cos(theta) @ self._amp
        return u.reshape(p.shape)

    def velocity_and_acceleration(
        self, t_s: float, p_m: _FloatArray
    ) -> tuple[_FloatArray, _FloatArray]:
        """Air velocity and its material derivative at one point.

        Parameters
        ----------
        t_s : float
            Time, seconds.
        p_m : ndarray of shape (3,)
            World position, metres.

        Returns
        -------
        u_mps : ndarray of shape (3,)
            Air velocity, m/s.
        du_dt_mps2 : ndarray of shape (3,)
            ``Du/Dt = du/dt + (u . grad) u``, m/s², analytic for every term.
        """
        x, y, z = float(p_m[0]), float(p_m[1]), float(p_m[2])
        g, gx, gy = self._ground.at(x, y)
        h = z - g
        root = math.sqrt(h * h + 4.0 * self._h0 * self._h0)
        h_eff = 0.5 * (h + root)
        speed = self.speed_mps * (h_eff / self._h_eff_f) ** self.shear_exponent
        # dU/dh of the power law through the smooth floor.
        dspeed_dh = self.shear_exponent * speed / h_eff * 0.5 * (1.0 + h / root)
        u = speed * self.mean_direction
        if self.n_modes:
            theta = self._k @ p_m + (self._phase_rate * t_s + self._phase0)
            u = u + np.cos(theta) @ self._amp
            # Mode n: d/dt + u . grad of cos(theta_n) = -sin(theta_n) (rate_n + k_n . u).
            rate = self._phase_rate + self._k @ u
            du_dt = -(np.sin(theta) * rate) @ self._amp
        else:
            du_dt = np.zeros(3)
        # (u . grad) of the mean profile U(z - g(x, y)) e.
        du_dt = du_dt + (dspeed_dh * (u[2] - u[0] * gx - u[1] * gy)) * self.mean_direction
        return u, du_dt
