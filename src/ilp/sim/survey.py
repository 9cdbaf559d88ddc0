"""A route flown in the simulator: its guidance, the thrusters on its commands, its figures.

When the scenario has a ``route`` (docs/scenarios.md), :func:`route_guidance` builds the
on-board :class:`~ilp.onboard.guidance.Guidance` for it (a lawnmower over the mock terrain or
the scenario's waypoints, the geofence of the terrain less its margin), the flight hands it the
navigator's estimate after each frame (:func:`estimate_xyz`), and :func:`fly_commands` (on the
simulator's thread) moves the world to the next frame with the simulated thrusters tracking
each command in turn, sampling the true track at each. :func:`route_report` gives the
``route`` part of summary.json: the coverage of the surveyed box by the frames' footprints,
the true track's cross-track distance from the planned route (RMS, max) and the final true
distance to the last waypoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.guidance import (
    Bounds,
    Geofence,
    Guidance,
    GuidanceConfig,
    Route,
    VelocityCommand,
    lawnmower,
    line_spacing,
)
from ilp.onboard.pipeline import FrameResult
from ilp.scenario import Scenario
from ilp.sim.sensors import SimSensors
from ilp.sim.world import World

__all__ = [
    "RouteFlight",
    "cross_track_m",
    "estimate_xyz",
    "fly_commands",
    "footprint_coverage",
    "route_guidance",
    "route_report",
    "terrain_bounds",
]


def terrain_bounds(scenario: Scenario) -> Bounds | None:
    """The mock terrain's box ``(x_min, y_min, x_max, y_max)`` (m), or ``None`` if unbounded."""
    half = scenario.terrain.half_extent_m
    if half is None:
        return None
    return (-float(half[0]), -float(half[1]), float(half[0]), float(half[1]))


def _survey_bounds(scenario: Scenario) -> Bounds:
    survey = scenario.route.survey
    assert survey is not None
    if survey.bounds == "terrain":
        bounds = terrain_bounds(scenario)
        assert bounds is not None  # the scenario's validation requires it
        return bounds
    x0, y0, x1, y1 = survey.bounds
    return (float(x0), float(y0), float(x1), float(y1))


def _fence(scenario: Scenario) -> Geofence | None:
    margin = scenario.route.geofence_margin_m
    bounds = terrain_bounds(scenario)
    if margin is None or bounds is None:
        return None
    return Geofence.inset(bounds, margin)


def _config(scenario: Scenario) -> GuidanceConfig:
    spec = scenario.route
    return GuidanceConfig(
        speed_mps=spec.speed_mps,
        gain_per_s=spec.gain_per_s,
        waypoint_radius_m=spec.waypoint_radius_m,
    )


def route_guidance(
    scenario: Scenario, camera: CameraModel, start_xyz: tuple[float, float, float]
) -> Guidance | None:
    """The guidance of the scenario's route, or ``None`` without one.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario (its ``route``, ``terrain.half_extent_m`` and float height).
    camera : CameraModel
        The calibrated camera (its footprint sets a survey's line spacing).
    start_xyz : (float, float, float)
        The release position, metres (the first leg starts there; its altitude is held).

    Raises
    ------
    InputError
        If the route does not fit (see :func:`~ilp.onboard.guidance.lawnmower`), or a waypoint
        lies outside the geofence.
    """
    spec = scenario.route
    if not spec.enabled:
        return None
    start_xy = (start_xyz[0], start_xyz[1])
    if spec.survey is not None:
        survey = spec.survey
        width = min(camera.footprint_m(scenario.balloon.float_height_m))
        spacing = survey.spacing_m or line_spacing(width, survey.side_overlap)
        route = lawnmower(_survey_bounds(scenario), spacing, survey.margin_m, start_xy)
    else:
        assert spec.waypoints_xy_m is not None
        route = Route(tuple((float(x), float(y)) for x, y in spec.waypoints_xy_m))
    return Guidance(route, start_xyz, _fence(scenario), _config(scenario))


@dataclass
class RouteFlight:
    """The route side of a simulated flight: its guidance (if any), a route uplinked and not
    yet taken, and the true track sampled at each command.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario.
    guidance : Guidance or None
        The scenario's route's guidance (:func:`route_guidance`), or ``None``: the thrusters
        hold ``thrusters.velocity_mps`` until a route is uplinked.
    release_xyz : (float, float, float)
        The release position (the height held by an uplinked route), metres.
    """

    scenario: Scenario
    guidance: Guidance | None
    release_xyz: tuple[float, float, float]
    track: list[tuple[float, float, float]] = field(default_factory=list)
    _pending: Route | None = field(default=None, repr=False)
    _last: tuple[float, float, float] | None = field(default=None, repr=False)

    @property
    def guided(self) -> bool:
        """Whether the next frame is flown on guidance (a route, or one uplinked)."""
        return self.guidance is not None or self._pending is not None

    def uplink(self, waypoints_xy: list[tuple[float, float]]) -> str | None:
        """Take an uplinked route at the next frame; returns why it is refused, or ``None``."""
        if not self.scenario.thrusters.enabled:
            return "the simulated gondola has no thrusters (thrusters.enabled is false)"
        try:
            route = Route(tuple(waypoints_xy))
            fence = _fence(self.scenario)
            if fence is not None:
                for k, wp in enumerate(route.waypoints):
                    if not fence.contains(wp):
                        raise InputError(
                            f"waypoint {k} ({wp[0]:.3f}, {wp[1]:.3f}) m is outside the geofence "
                            f"{tuple(round(b, 3) for b in fence.bounds)}"
                        )
        except InputError as exc:
            return str(exc)
        self._pending = route
        return None

    def after_frame(self, t_s: float, estimate: tuple[float, float, float] | None) -> None:
        """Hand guidance a frame's estimate (``None`` when lost: it dead-reckons on), taking an
        uplinked route first."""
        if estimate is not None:
            self._last = estimate
        if self._pending is not None:
            where = self._last or self.release_xyz
            if self.guidance is None:
                self.guidance = Guidance(
                    self._pending,
                    (where[0], where[1], self.release_xyz[2]),
                    _fence(self.scenario),
                    _config(self.scenario),
                )
                self.guidance.fix(t_s, where[0], where[1], where[2])
            else:
                self.guidance.fix(t_s, where[0], where[1], where[2])
                self.guidance.reroute(self._pending, t_s)
            self._pending = None
            return
        if self.guidance is not None and estimate is not None:
            self.guidance.fix(t_s, *estimate)


def estimate_xyz(result: FrameResult) -> tuple[float, float, float] | None:
    """The navigator's position estimate of a frame: fused if there is one, else relative."""
    pose = result.fused.pose if result.fused is not None else result.estimate
    if pose is None:
        return None
    p = pose.p_cam_in_world
    return float(p[0]), float(p[1]), float(p[2])


def fly_commands(
    world: World, sensors: SimSensors, commands: list[VelocityCommand]
) -> list[tuple[float, float, float]]:
    """Fly each command from its time to the next one's (on the simulator's thread).

    The world must be at (or before) the first command's time; it is left at the last one's,
    with the thrusters tracking it. Returns the true ``(t, x, y)`` at each command.
    """
    track = []
    for c in commands:
        sensors.wait_until(c.t_s)
        world.balloon.command_velocity((c.vx_mps, c.vy_mps, c.vz_mps))
        d = world.drift()
        track.append((d.t_s, d.x_m, d.y_m))
    return track


def cross_track_m(
    polyline: NDArray[np.float64], points: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Distance (m) of each point (n, 2) from a polyline (k, 2) (its nearest segment)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    line = np.asarray(polyline, dtype=np.float64).reshape(-1, 2)
    if len(line) == 1:
        return np.asarray(np.hypot(*(pts - line[0]).T))
    a, b = line[:-1], line[1:]
    ab = b - a
    ab2 = np.maximum((ab * ab).sum(axis=1), 1e-18)
    t = np.clip(((pts[:, None, :] - a[None]) * ab[None]).sum(axis=2) / ab2[None], 0.0, 1.0)
    near = a[None] + t[..., None] * ab[None]
    return np.asarray(np.hypot(*(pts[:, None, :] - near).transpose(2, 0, 1)).min(axis=1))


def footprint_coverage(polygons: list[NDArray[np.float64]], bounds: Bounds, cell_m: float) -> float:
    """Fraction of a box covered by the union of ground footprints, on a ``cell_m`` grid."""
    x0, y0, x1, y1 = bounds
    nx, ny = max(1, math.ceil((x1 - x0) / cell_m)), max(1, math.ceil((y1 - y0) / cell_m))
    union = np.zeros((ny, nx), np.uint8)
    origin = np.array([x0, y0])
    for poly in polygons:
        # Cell (i, j) covers [x0 + i c, x0 + (i + 1) c): its centre is at pixel i.
        px = np.round(((poly - origin) / cell_m - 0.5) * 16).astype(np.int32)
        cv2.fillPoly(union, [px], 1, lineType=cv2.LINE_8, shift=4)
    return float(np.count_nonzero(union)) / float(union.size)


def route_report(
    guidance: Guidance,
    track: list[tuple[float, float, float]],
    rows_truth: list[tuple[float, float]],
    polygons: list[NDArray[np.float64]],
    bounds: Bounds | None,
    cell_m: float,
) -> dict[str, Any]:
    """The ``route`` part of summary.json.

    Parameters
    ----------
    guidance : Guidance
        The flight's guidance (its route, start and state at the end).
    track : list of (t, x, y)
        The true position at each command (from :func:`fly_commands`) and at each frame.
    rows_truth : list of (x, y)
        The true position at each frame; the last one is where the flight ended.
    polygons : list of ndarray
        Each frame's ground footprint.
    bounds : Bounds or None
        The box whose coverage is measured (the mock terrain), if any.
    cell_m : float
        Grid cell of the coverage, metres.
    """
    route = guidance.route
    start = guidance.origin
    planned = route.polyline(start)
    by_time = {t: (x, y) for t, x, y in track}
    pts = np.array([by_time[t] for t in sorted(by_time)], dtype=np.float64).reshape(-1, 2)
    xt = cross_track_m(planned, pts) if len(pts) else np.zeros(0)
    flown = float(np.hypot(*np.diff(pts, axis=0).T).sum()) if len(pts) > 1 else 0.0
    end = rows_truth[-1]
    last = route.last
    out: dict[str, Any] = {
        "waypoints": [list(p) for p in route.waypoints],
        "planned_length_m": route.length_m(start),
        "flown_length_m": flown,
        "completed": guidance.done,
        "waypoint_reached": guidance.waypoint + int(guidance.done),
        "waypoints_total": len(route.waypoints),
        "geofence": None if guidance.fence is None else list(guidance.fence.bounds),
        "speed_limit_mps": guidance.config.speed_mps,
        "cross_track_m": {
            "rms": float(np.sqrt(np.mean(xt**2))) if len(xt) else None,
            "max": float(xt.max()) if len(xt) else None,
            "samples": len(xt),
        },
        "final_truth_to_last_waypoint_m": math.hypot(end[0] - last[0], end[1] - last[1]),
        "coverage_of_terrain": (
            footprint_coverage(polygons, bounds, cell_m) if bounds is not None else None
        ),
    }
    return out
