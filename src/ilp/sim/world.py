"""The simulated world of one flight: terrain, atmosphere, wind, balloon, gondola and sun.

:class:`World` owns the truth. It advances the balloon, answers "where is the camera and how
is it pointing at time t", and gives the terrain window a camera footprint needs. The sensors
(:mod:`ilp.sim.sensors`) turn that truth into what the on-board software receives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np
from numpy.typing import NDArray

from ilp import mars
from ilp.camera import CameraModel, read_camera_yaml
from ilp.scenario import Scenario
from ilp.sim.atmosphere import EarthLabAtmosphere, MarsAtmosphere
from ilp.sim.balloon import BalloonDynamics, BalloonTrajectory
from ilp.sim.gondola import GondolaPointing
from ilp.sim.terrain import TerrainWindow, make_terrain
from ilp.sim.tolerances import draw_devices
from ilp.sim.wind import NoWind, ProfileWind
from ilp.streams import stream

__all__ = ["Drift", "TruthState", "World", "camera_model"]

#: Levels of the terrain pyramid used to bound the relief under a footprint (coarse, cheap).
_COARSE_LEVEL = 5


def camera_model(scenario: Scenario) -> CameraModel:
    """The camera of a scenario: its calibration file, or the pinhole from its fields."""
    spec = scenario.camera
    if spec.calibration_file is not None:
        return read_camera_yaml(spec.calibration_file)
    return CameraModel.from_fov(
        spec.width, spec.height, spec.fov_deg, distortion=tuple(spec.distortion), name="nadir"
    )


@dataclass(frozen=True)
class TruthState:
    """The true state of the camera at one instant (flight-plane coordinates)."""

    t_s: float
    utc: datetime
    p_cam_in_world: NDArray[np.float64]
    v_in_world_mps: NDArray[np.float64]
    R_world_from_cam: NDArray[np.float64]
    lat_deg: float
    lon_deg: float
    ground_height_m: float

    @property
    def height_above_ground_m(self) -> float:
        """Height of the camera above the terrain straight below it, metres."""
        return float(self.p_cam_in_world[2] - self.ground_height_m)


@dataclass(frozen=True)
class Drift:
    """The balloon at one instant, moved on at its velocity to later times.

    For times past the flight (the relay passes after the last frame), where integrating
    hours of turbulent drift would cost more than the pass geometry needs. A value, so the
    flight's thread can use it while the simulator's thread moves the world on.
    """

    t_s: float
    x_m: float
    y_m: float
    alt_m: float
    vx_mps: float
    vy_mps: float

    def position_at(self, t_s: float, frame: mars.FlightFrame) -> tuple[float, float, float]:
        """Latitude, longitude (deg) and altitude (m) at ``t_s``, through ``frame`` (the
        caller's: a flight frame is used from one thread)."""
        dt = t_s - self.t_s
        lat, lon = frame.geographic_from_plane(
            self.x_m + dt * self.vx_mps, self.y_m + dt * self.vy_mps
        )
        return float(lat), float(lon), self.alt_m


class World:
    """Everything the simulator knows about one flight.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.seed = scenario.seed
        loc = scenario.location
        self.frame = mars.FlightFrame(loc.lat_deg, loc.lon_deg)
        #: The camera as calibrated (what the on-board side has) and as built (what renders).
        self.camera = camera_model(scenario)
        self.devices = draw_devices(scenario.tolerances, self.camera, self.seed)
        self.true_camera = self.devices.camera
        float_height = scenario.balloon.float_height_m
        self.resolution_m = scenario.terrain.resolution_m or self.camera.gsd_m(float_height) / 2.0
        self.terrain = make_terrain(scenario.terrain, self.resolution_m, self.seed, self.frame)
        x0, y0 = scenario.balloon.start_xy_m
        # "Float height" is above the mean ground around the start (first footprint by default).
        radius = scenario.balloon.ground_reference_radius_m or (
            max(self.camera.footprint_m(float_height)) / 2.0
        )
        ground0 = float(self.terrain.mean_height(x0, y0, radius))
        self.float_altitude_m = ground0 + float_height
        lab = scenario.environment == "lab"
        self.atmosphere = EarthLabAtmosphere() if lab else MarsAtmosphere()
        if scenario.wind.model == "none" or scenario.wind.speed_mps == 0.0:
            self.wind: NoWind | ProfileWind = NoWind()
        else:
            self.wind = ProfileWind(
                scenario.wind, self.terrain.height_at, float_height, stream(self.seed, "wind")
            )
        thrusters = scenario.thrusters if scenario.thrusters.enabled else None
        self.balloon = BalloonDynamics(
            scenario.balloon, self.atmosphere, self.wind, self.float_altitude_m, thrusters
        )
        if thrusters is not None:
            vx, vy = thrusters.velocity_mps
            heading = math.degrees(math.atan2(vx, vy)) if (vx or vy) else 0.0
        else:
            heading = scenario.wind.toward_deg
        self.pointing = GondolaPointing(
            heading,
            scenario.camera.jitter_deg,
            scenario.camera.jitter_time_s,
            stream(self.seed, "gondola"),
        )
        self._t_s = 0.0
        self._state = self.balloon.initial_state(*scenario.balloon.start_xy_m)
        self._solution: BalloonTrajectory | None = None

    @property
    def t_s(self) -> float:
        """Simulation time, seconds since the start."""
        return self._t_s

    def utc(self, t_s: float) -> datetime:
        """UTC of simulation time ``t_s``."""
        return self.scenario.start_time + timedelta(seconds=t_s)

    def advance_to(self, t_s: float) -> None:
        """Integrate the balloon up to ``t_s`` (which must not be in the past)."""
        if t_s < self._t_s:
            raise ValueError(f"cannot go back in time from {self._t_s} s to {t_s} s")
        if t_s > self._t_s:
            self._solution = self.balloon.propagate(self._t_s, self._state, t_s)
            self._state = np.asarray(self._solution.state_at(t_s), dtype=np.float64)
            self._t_s = t_s

    def drift(self) -> Drift:
        """The balloon's state now, to be moved on at its velocity (see :class:`Drift`)."""
        return Drift(self._t_s, *(float(v) for v in self._state[:5]))

    def truth(self) -> TruthState:
        """The true camera state now."""
        t = self._t_s
        p = self._state[:3].copy()
        v = self._state[3:6].copy()
        lat, lon = self.frame.geographic_from_plane(p[0], p[1])
        ground = float(self.terrain.height_at(np.array([p[0]]), np.array([p[1]]))[0])
        return TruthState(
            t_s=t,
            utc=self.utc(t),
            p_cam_in_world=p,
            v_in_world_mps=v,
            R_world_from_cam=self.pointing.R_world_from_cam(t),
            lat_deg=float(lat),
            lon_deg=float(lon),
            ground_height_m=ground,
        )

    def sun_direction(self, state: TruthState) -> NDArray[np.float64]:
        """Unit vector toward the light in flight-plane axes at the camera's place and time.

        The Sun of that place and time (``light.model: sun``), or the fixed lamp of the lab.
        """
        light = self.scenario.light
        if light.model == "fixed":
            el, az = math.radians(light.elevation_deg), math.radians(light.azimuth_deg)
            return np.array(
                [math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)]
            )
        d_enu = np.asarray(mars.sun_direction_enu(state.utc, state.lat_deg, state.lon_deg))
        gamma = self.grid_convergence_rad(state.lat_deg, state.lon_deg)
        # Local north is rotated by gamma (clockwise) from grid north at this place.
        c, s = math.cos(gamma), math.sin(gamma)
        east, north = d_enu[0], d_enu[1]
        return np.array([c * east + s * north, -s * east + c * north, d_enu[2]])

    def grid_convergence_rad(self, lat_deg: float, lon_deg: float) -> float:
        """Angle from grid north to true north at a place, radians clockwise."""
        dlat = 1e-4
        x0, y0 = self.frame.plane_from_geographic(lat_deg, lon_deg)
        x1, y1 = self.frame.plane_from_geographic(lat_deg + dlat, lon_deg)
        return float(math.atan2(float(x1 - x0), float(y1 - y0)))

    def footprint_window(self, state: TruthState, sun_dir: NDArray[np.float64]) -> TerrainWindow:
        """The truth terrain the camera can see from ``state``, plus the shadow-casting margin."""
        cam = self.true_camera
        h_flat = max(state.height_above_ground_m, 1e-3)
        half = 1.5 * max(cam.footprint_m(h_flat)) / 2.0 + 4.0 * self.resolution_m
        x, y = state.p_cam_in_world[:2]
        coarse = self.terrain.window(x - half, y - half, x + half, y + half, level=_COARSE_LEVEL)
        z = coarse.heights.array
        xs, ys = coarse.heights.cell_centers()
        # Area means hide the finer relief inside a coarse cell: allow for 45° slopes there.
        pad = 0.5 * self.resolution_m * 2**_COARSE_LEVEL
        # Rays through the image border, cut at the lowest and highest ground nearby.
        n = 16
        u = np.linspace(-0.5, cam.width - 0.5, n)
        v = np.linspace(-0.5, cam.height - 0.5, n)
        border = np.concatenate(
            [
                np.column_stack([u, np.full(n, -0.5)]),
                np.column_stack([u, np.full(n, cam.height - 0.5)]),
                np.column_stack([np.full(n, -0.5), v]),
                np.column_stack([np.full(n, cam.width - 0.5), v]),
            ]
        )
        d_world = cam.rays(border) @ state.R_world_from_cam.T
        p = state.p_cam_in_world
        sun_elev = math.asin(max(min(float(sun_dir[2]), 1.0), -1.0))
        sun_h = sun_dir[:2] / max(float(np.hypot(*sun_dir[:2])), 1e-12)
        inside = np.ones(z.shape, dtype=bool)
        # Twice: the relief of the whole coarse square first, then of the box it gave.
        for _ in range(2):
            z_min = float(np.nanmin(z[inside])) - pad
            z_max = float(np.nanmax(z[inside])) + pad
            pts = [p[None, :2]]
            for z_cut in (z_min, z_max):
                t = (z_cut - p[2]) / d_world[:, 2]
                pts.append(p[:2] + t[:, None] * d_world[:, :2])
            xy = np.concatenate(pts)
            lo, hi = xy.min(axis=0), xy.max(axis=0)
            # Shadows are cast from toward the Sun: extend the window that way.
            if sun_elev > math.radians(1.0):
                reach = min((z_max - z_min) / math.tan(sun_elev), 2.0 * half)
                lo = np.minimum(lo, lo + reach * sun_h)
                hi = np.maximum(hi, hi + reach * sun_h)
            inside = ((xs >= lo[0] - pad) & (xs <= hi[0] + pad))[None, :] & (
                (ys >= lo[1] - pad) & (ys <= hi[1] + pad)
            )[:, None]
            if not inside.any():
                break
        margin = 2.0 * self.resolution_m
        return self.terrain.window(lo[0] - margin, lo[1] - margin, hi[0] + margin, hi[1] + margin)
