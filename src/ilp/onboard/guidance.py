"""Guidance of the laboratory rig: routes, the lawnmower survey, the geofence and the law.

The gondola flies a :class:`Route` (waypoints in the flight plane, x east and y north, metres)
closed loop on the navigator's estimate. The navigator gives a position once per frame (about
once a minute in the lab); between frames :class:`Guidance` dead-reckons on its own commands,
runs its law every ``period_s`` and re-anchors on the next estimate (:meth:`Guidance.fix`).

The law (:meth:`Guidance.command`)
    A pursuit of a point on the current leg (from the previous waypoint, or the release point,
    to the current one): the estimate is projected on the leg and the target is ``lookahead_m``
    further along it, clamped at the waypoint. The velocity command is proportional to the
    offset, ``v = k (target - p)``, saturated at the speed limit (2 cm/s in the lab). On the
    line and far from the waypoint it flies at the limit; off the line it steers back; near the
    waypoint it slows exponentially (rate ``k``). A waypoint is reached within
    ``waypoint_radius_m``; the last one only on a navigator's estimate, not on dead reckoning,
    and the route is then :attr:`Guidance.done`. The height is held: ``v_z = k_z (z_0 - z)``,
    saturated, about the release altitude ``z_0``.

The geofence (:class:`Geofence`)
    A box the balloon's nadir stays in (the mock terrain less a margin). A command whose next
    dead-reckoned position would leave it loses its outward component on each axis it would
    cross (or, already outside, gets one back inward at the speed limit), and a fault is queued
    for the telemetry (:meth:`Guidance.drain_faults`).

:func:`lawnmower` plans a boustrophedon survey of a box: lines parallel to its longer side,
inset by a margin, evenly spaced at no more than the given spacing (the camera footprint less
the wanted side overlap, :func:`line_spacing`), flown from the corner nearest the start.

This module is pure (no device, no simulator): the simulator and the gondola drive it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ilp.errors import InputError

__all__ = [
    "Bounds",
    "Geofence",
    "Guidance",
    "GuidanceConfig",
    "Route",
    "VelocityCommand",
    "lawnmower",
    "line_spacing",
]

Bounds = tuple[float, float, float, float]
"""A box in the flight plane: ``(x_min, y_min, x_max, y_max)``, metres."""

XY = tuple[float, float]


def _finite_xy(name: str, xy: tuple[float, float]) -> XY:
    if len(xy) != 2:
        raise InputError(f"{name}: expected (x, y), got {xy!r}")
    x, y = float(xy[0]), float(xy[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InputError(f"{name}: expected finite (x, y), got {xy!r}")
    return x, y


def _check_bounds(name: str, bounds: Bounds) -> Bounds:
    if len(bounds) != 4:
        raise InputError(f"{name}: expected (x_min, y_min, x_max, y_max), got {bounds!r}")
    x0, y0, x1, y1 = (float(b) for b in bounds)
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)) or x1 <= x0 or y1 <= y0:
        raise InputError(f"{name}: need finite x_min < x_max and y_min < y_max, got {bounds!r}")
    return x0, y0, x1, y1


@dataclass(frozen=True)
class Route:
    """Waypoints to fly, in order.

    Parameters
    ----------
    waypoints : tuple of (float, float)
        Flight-plane points (x east, y north), metres; at least one.

    Raises
    ------
    InputError
        Without a waypoint, or for a point that is not two finite numbers.
    """

    waypoints: tuple[XY, ...]

    def __post_init__(self) -> None:
        if len(self.waypoints) == 0:
            raise InputError("Route: needs at least one waypoint")
        points = tuple(_finite_xy(f"Route: waypoint {k}", p) for k, p in enumerate(self.waypoints))
        object.__setattr__(self, "waypoints", points)

    @property
    def last(self) -> XY:
        """The last waypoint."""
        return self.waypoints[-1]

    def polyline(self, start_xy: XY | None = None) -> np.ndarray:
        """The route as an (n, 2) array of vertices, from ``start_xy`` if given."""
        pts = ([start_xy] if start_xy is not None else []) + list(self.waypoints)
        return np.asarray(pts, dtype=np.float64)

    def length_m(self, start_xy: XY | None = None) -> float:
        """Length (m) of the polyline through the waypoints, from ``start_xy`` if given."""
        p = self.polyline(start_xy)
        return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


def line_spacing(footprint_m: float, side_overlap: float) -> float:
    """Spacing (m) of survey lines for a footprint ``footprint_m`` across the track and a
    wanted side overlap in ``[0, 1)``: ``footprint_m * (1 - side_overlap)``.

    Raises
    ------
    InputError
        For a footprint that is not positive or an overlap outside ``[0, 1)``.
    """
    if not (math.isfinite(footprint_m) and footprint_m > 0.0):
        raise InputError(f"line_spacing: footprint_m must be positive, got {footprint_m!r}")
    if not (math.isfinite(side_overlap) and 0.0 <= side_overlap < 1.0):
        raise InputError(f"line_spacing: side_overlap must be in [0, 1), got {side_overlap!r}")
    return footprint_m * (1.0 - side_overlap)


def lawnmower(bounds: Bounds, spacing_m: float, margin_m: float, start: XY | None = None) -> Route:
    """A boustrophedon survey of a box.

    Parameters
    ----------
    bounds : Bounds
        The box to survey, ``(x_min, y_min, x_max, y_max)``, metres.
    spacing_m : float
        Largest distance between neighbouring lines, metres (see :func:`line_spacing`).
    margin_m : float
        How far inside the box the track stays, metres (the footprint's half-width less the
        wanted edge overlap: the images still reach the edge).
    start : (float, float), optional
        Where the balloon is; the survey begins at the corner nearest it.

    Returns
    -------
    Route
        Two waypoints per line, lines parallel to the box's longer side, evenly spaced
        (``ceil(span / spacing_m) + 1`` lines over the inset box's short side ``span``; one
        line through the middle when the inset box is a line).

    Raises
    ------
    InputError
        For bad bounds, a spacing that is not positive, a negative margin or one that leaves
        nothing of the box.
    """
    x0, y0, x1, y1 = _check_bounds("lawnmower: bounds", bounds)
    if not (math.isfinite(spacing_m) and spacing_m > 0.0):
        raise InputError(f"lawnmower: spacing_m must be positive, got {spacing_m!r}")
    if not (math.isfinite(margin_m) and margin_m >= 0.0):
        raise InputError(f"lawnmower: margin_m must be >= 0, got {margin_m!r}")
    ax0, ay0, ax1, ay1 = x0 + margin_m, y0 + margin_m, x1 - margin_m, y1 - margin_m
    if ax1 < ax0 or ay1 < ay0:
        raise InputError(
            f"lawnmower: margin_m = {margin_m} m leaves nothing of the {x1 - x0:g} m × "
            f"{y1 - y0:g} m box"
        )
    along_x = (ax1 - ax0) >= (ay1 - ay0)
    # Work in (u along the lines, w across them).
    u0, u1, w0, w1 = (ax0, ax1, ay0, ay1) if along_x else (ay0, ay1, ax0, ax1)
    span = w1 - w0
    n = 1 if span <= 1e-9 else math.ceil(span / spacing_m - 1e-9) + 1
    ws = [0.5 * (w0 + w1)] if n == 1 else list(np.linspace(w0, w1, n))
    if start is None:
        su, sw = u0, w0
    else:
        sx, sy = _finite_xy("lawnmower: start", start)
        su, sw = (sx, sy) if along_x else (sy, sx)
    if abs(sw - w1) < abs(sw - w0):
        ws.reverse()
    forward = abs(su - u0) <= abs(su - u1)
    points: list[XY] = []
    for w in ws:
        a, b = (u0, u1) if forward else (u1, u0)
        points += [(a, float(w)), (b, float(w))]
        forward = not forward
    if not along_x:
        points = [(w, u) for u, w in points]
    return Route(tuple((float(x), float(y)) for x, y in points))


@dataclass(frozen=True)
class Geofence:
    """A box the balloon's nadir must stay in.

    Parameters
    ----------
    bounds : Bounds
        ``(x_min, y_min, x_max, y_max)``, metres.
    """

    bounds: Bounds

    def __post_init__(self) -> None:
        object.__setattr__(self, "bounds", _check_bounds("Geofence: bounds", self.bounds))

    @classmethod
    def inset(cls, bounds: Bounds, margin_m: float) -> Geofence:
        """The box ``bounds`` shrunk by ``margin_m`` on every side.

        Raises
        ------
        InputError
            If the margin is negative or leaves nothing of the box.
        """
        x0, y0, x1, y1 = _check_bounds("Geofence: bounds", bounds)
        if not (math.isfinite(margin_m) and margin_m >= 0.0):
            raise InputError(f"Geofence: margin_m must be >= 0, got {margin_m!r}")
        if x1 - x0 <= 2 * margin_m or y1 - y0 <= 2 * margin_m:
            raise InputError(f"Geofence: margin_m = {margin_m} m leaves nothing of {bounds!r}")
        return cls((x0 + margin_m, y0 + margin_m, x1 - margin_m, y1 - margin_m))

    def contains(self, xy: XY) -> bool:
        """Whether a point is inside the fence (its edge included)."""
        x0, y0, x1, y1 = self.bounds
        return x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1

    def turn_back(self, xy: XY, v: XY, dt_s: float, speed_mps: float) -> tuple[XY, bool]:
        """A velocity that keeps ``xy + v dt`` inside the fence, and whether ``v`` had to change.

        On each axis the move would cross, the outward component is dropped; if the point is
        already outside on that axis, the component points back inward at ``speed_mps``.
        """
        out = [float(v[0]), float(v[1])]
        lo, hi = self.bounds[:2], self.bounds[2:]
        changed = False
        for k in range(2):
            nxt = xy[k] + out[k] * dt_s
            if xy[k] > hi[k]:
                out[k], changed = -speed_mps, True
            elif xy[k] < lo[k]:
                out[k], changed = speed_mps, True
            elif nxt > hi[k] or nxt < lo[k]:
                out[k], changed = 0.0, True
        return (out[0], out[1]), changed


@dataclass(frozen=True)
class GuidanceConfig:
    """Gains and limits of the guidance law (the lab rig's defaults).

    Attributes
    ----------
    speed_mps : float
        Ground-speed limit (the lab's micro-propulsion: under 2 cm/s).
    gain_per_s : float
        Proportional gain ``k`` of the horizontal law, 1/s.
    lookahead_m : float or None
        How far along the leg the pursuit target sits; ``None``: ``speed_mps / gain_per_s``
        (so the balloon flies at the limit when on the line).
    waypoint_radius_m : float
        A waypoint is reached within this distance.
    height_gain_per_s : float
        Gain of the height hold, 1/s.
    vertical_speed_mps : float
        Limit of the vertical velocity command.
    period_s : float
        Period of the law between two estimates (dead reckoning), seconds.
    """

    speed_mps: float = 0.02
    gain_per_s: float = 0.05
    lookahead_m: float | None = None
    waypoint_radius_m: float = 0.02
    height_gain_per_s: float = 0.05
    vertical_speed_mps: float = 0.02
    period_s: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "speed_mps",
            "gain_per_s",
            "waypoint_radius_m",
            "height_gain_per_s",
            "vertical_speed_mps",
            "period_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InputError(f"GuidanceConfig: {name} must be positive, got {value!r}")
        if self.lookahead_m is not None and not (
            math.isfinite(self.lookahead_m) and self.lookahead_m > 0.0
        ):
            raise InputError(
                f"GuidanceConfig: lookahead_m must be positive, got {self.lookahead_m!r}"
            )

    @property
    def lookahead(self) -> float:
        """The pursuit lookahead in use, metres."""
        return (
            self.lookahead_m if self.lookahead_m is not None else (self.speed_mps / self.gain_per_s)
        )


@dataclass(frozen=True)
class VelocityCommand:
    """What the law asks of the thrusters until its next call.

    Attributes
    ----------
    t_s : float
        When it was given, flight seconds.
    vx_mps, vy_mps, vz_mps : float
        Velocity command, world axes, m/s (``hypot(vx, vy) <= speed_mps``).
    waypoint : int
        Index of the waypoint flown to.
    done : bool
        The route is complete (the command holds the last waypoint).
    fenced : bool
        The geofence changed the command.
    """

    t_s: float
    vx_mps: float
    vy_mps: float
    vz_mps: float
    waypoint: int
    done: bool
    fenced: bool

    @property
    def speed_mps(self) -> float:
        """Horizontal speed commanded, m/s."""
        return math.hypot(self.vx_mps, self.vy_mps)


@dataclass
class Guidance:
    """The guidance law flying a route on the navigator's estimate (see the module notes).

    Parameters
    ----------
    route : Route
        The waypoints.
    start_xyz : (float, float, float)
        The release position (x, y, altitude), metres: the first leg starts there and the
        height held is its altitude.
    fence : Geofence or None, optional
        The geofence (none: no fence).
    config : GuidanceConfig, optional
        Gains and limits.

    Raises
    ------
    InputError
        If the start is not finite, or the start or a waypoint lies outside the fence.
    """

    route: Route
    start_xyz: tuple[float, float, float]
    fence: Geofence | None = None
    config: GuidanceConfig = field(default_factory=GuidanceConfig)
    _p: list[float] = field(init=False, repr=False)
    _t_s: float = field(init=False, repr=False, default=0.0)
    _v: tuple[float, float, float] = field(init=False, repr=False, default=(0.0, 0.0, 0.0))
    _index: int = field(init=False, repr=False, default=0)
    _done: bool = field(init=False, repr=False, default=False)
    _faults: list[str] = field(init=False, repr=False, default_factory=list)
    _origin: XY = field(init=False, repr=False, default=(0.0, 0.0))

    def __post_init__(self) -> None:
        x, y, z = (float(v) for v in self.start_xyz)
        if not all(math.isfinite(v) for v in (x, y, z)):
            raise InputError(f"Guidance: start_xyz must be finite, got {self.start_xyz!r}")
        self._p = [x, y, z]
        self._origin = (x, y)
        self._check_fence(self.route)

    def _check_fence(self, route: Route) -> None:
        if self.fence is not None:
            for k, wp in enumerate(route.waypoints):
                if not self.fence.contains(wp):
                    raise InputError(
                        f"Guidance: waypoint {k} {wp} is outside the geofence {self.fence.bounds}"
                    )

    @property
    def origin(self) -> XY:
        """Where the route's first leg starts: the release point, or where a new route was
        taken (:meth:`reroute`)."""
        return self._origin

    def reroute(self, route: Route, t_s: float) -> None:
        """Fly a new route from where the balloon is (dead-reckoned) at ``t_s``.

        Raises
        ------
        InputError
            If a waypoint lies outside the geofence (the route in flight is kept), or for a
            time before the last call.
        """
        self._check_fence(route)
        self._advance(t_s)
        self.route = route
        self._origin = (self._p[0], self._p[1])
        self._index, self._done = 0, False

    @property
    def waypoint(self) -> int:
        """Index of the waypoint flown to."""
        return self._index

    @property
    def done(self) -> bool:
        """Whether the last waypoint was reached (on an estimate)."""
        return self._done

    @property
    def position(self) -> tuple[float, float, float]:
        """The dead-reckoned position at the last call, metres."""
        return self._p[0], self._p[1], self._p[2]

    def drain_faults(self) -> list[str]:
        """The geofence's messages since the last call, oldest first."""
        out, self._faults = self._faults, []
        return out

    def _advance(self, t_s: float) -> None:
        """Dead-reckon from the last call to ``t_s`` on the last command."""
        dt = t_s - self._t_s
        if dt < -1e-9:
            raise InputError(f"Guidance: time went back from {self._t_s} s to {t_s} s")
        if dt > 0:
            for k in range(3):
                self._p[k] += self._v[k] * dt
            self._t_s = t_s

    def _leg_start(self) -> XY:
        if self._index == 0:
            return self._origin
        return self.route.waypoints[self._index - 1]

    def _reached(self, on_estimate: bool) -> None:
        """Move to the next waypoint(s) while the current one is within the radius."""
        wps = self.route.waypoints
        while not self._done:
            wx, wy = wps[self._index]
            if math.hypot(wx - self._p[0], wy - self._p[1]) > self.config.waypoint_radius_m:
                return
            if self._index == len(wps) - 1:
                self._done = self._done or on_estimate
                return
            self._index += 1

    def fix(self, t_s: float, x_m: float, y_m: float, alt_m: float | None = None) -> None:
        """Re-anchor on the navigator's estimate of time ``t_s`` (its altitude if it has one).

        Raises
        ------
        InputError
            For a time before the last call, or a position that is not finite.
        """
        self._advance(t_s)
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise InputError(f"Guidance.fix: position must be finite, got {(x_m, y_m)!r}")
        self._p[0], self._p[1] = float(x_m), float(y_m)
        if alt_m is not None and math.isfinite(alt_m):
            self._p[2] = float(alt_m)
        self._reached(on_estimate=True)

    def command(self, t_s: float) -> VelocityCommand:
        """The velocity command at ``t_s``, from the position dead-reckoned to then.

        Raises
        ------
        InputError
            For a time before the last call.
        """
        cfg = self.config
        self._advance(t_s)
        self._reached(on_estimate=False)
        px, py, pz = self._p
        wx, wy = self.route.waypoints[self._index]
        ax, ay = self._leg_start()
        dx, dy = wx - ax, wy - ay
        length = math.hypot(dx, dy)
        if self._done or length < 1e-9:
            tx, ty = wx, wy
        else:
            ux, uy = dx / length, dy / length
            s = min(max((px - ax) * ux + (py - ay) * uy, 0.0), length)
            s = min(s + cfg.lookahead, length)
            tx, ty = ax + s * ux, ay + s * uy
        vx, vy = cfg.gain_per_s * (tx - px), cfg.gain_per_s * (ty - py)
        speed = math.hypot(vx, vy)
        if speed > cfg.speed_mps:
            vx, vy = vx * cfg.speed_mps / speed, vy * cfg.speed_mps / speed
        fenced = False
        if self.fence is not None:
            (vx, vy), fenced = self.fence.turn_back((px, py), (vx, vy), cfg.period_s, cfg.speed_mps)
            if fenced:
                self._faults.append(
                    f"geofence: the command at ({px:.3f}, {py:.3f}) m would leave "
                    f"{self.fence.bounds}; turned back to ({vx:.4f}, {vy:.4f}) m/s"
                )
        vz = cfg.height_gain_per_s * (self.start_xyz[2] - pz)
        vz = min(max(vz, -cfg.vertical_speed_mps), cfg.vertical_speed_mps)
        self._v = (vx, vy, vz)
        return VelocityCommand(t_s, vx, vy, vz, self._index, self._done, fenced)

    def schedule(self, t0_s: float, t1_s: float) -> list[VelocityCommand]:
        """The commands at ``t0_s, t0_s + period_s, ...`` before ``t1_s`` (at least one).

        Raises
        ------
        InputError
            For ``t1_s < t0_s`` or a time before the last call.
        """
        if not t1_s >= t0_s:
            raise InputError(f"Guidance.schedule: need t1_s >= t0_s, got {t0_s} -> {t1_s}")
        n = max(1, math.ceil((t1_s - t0_s) / self.config.period_s - 1e-9))
        return [self.command(t0_s + k * self.config.period_s) for k in range(n)]
