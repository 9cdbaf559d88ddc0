"""What the simulated gondola does with an uplink from the ground.

:func:`apply_uplink` is the ``apply`` of :meth:`ilp.onboard.control.FlightControl.checkpoint`
in a simulated flight: it applies an uplink between two frames and returns ``None``, or
returns why it refuses it (the reason goes down in the ``ack``).

=======================  ===================================================================
uplink                   in the simulated flight
=======================  ===================================================================
``comms_windows``        applied: the passes not yet begun are predicted again with it
``trajectory_forecast``  applied: the frame trigger's nominal speed, and the forecast track
                         the passes are predicted over
``camera_model``         refused: the on-board loop's tracker, DEM and navigator are built
                         on the camera it started with; choose the model for the next flight
``terrain_reference``    refused: the reference file's own transfer to the gondola is not
                         built; choose the DEM for the next flight
``route``                applied when the scenario has thrusters: flown from the next frame
                         on, closed loop on the navigator's estimate (a waypoint outside the
                         geofence refuses it); refused without thrusters
=======================  ===================================================================
"""

from __future__ import annotations

import dataclasses

from ilp.mars import FlightFrame
from ilp.messages import Command, CommsWindowsUplink, RouteUplink, TrajectoryForecastUplink
from ilp.onboard.pipeline import Pipeline
from ilp.sim.relay import FlightDownlink
from ilp.sim.survey import RouteFlight
from ilp.sim.world import World

__all__ = ["REFUSALS", "apply_uplink"]

REFUSALS = {
    "camera_model": (
        "the on-board loop cannot change its camera model during a flight (its tracker, DEM "
        "and navigator are built on the one it started with): choose it for the next flight"
    ),
    "terrain_reference": (
        "the simulated gondola cannot receive a reference DEM's file during a flight: choose "
        "it for the next flight"
    ),
    "route": "the simulated gondola has no thrusters (thrusters.enabled is false)",
}
"""Why each uplink the simulated gondola does not take is refused."""


def apply_uplink(
    command: Command,
    *,
    t_s: float,
    pipeline: Pipeline,
    downlink: FlightDownlink | None,
    world: World,
    route: RouteFlight | None = None,
) -> str | None:
    """Apply an uplink between two frames.

    Parameters
    ----------
    command : Command
        The uplink (start, pause and stop are the control's own and never come here).
    t_s : float
        Flight time now (the last frame's), seconds.
    pipeline : Pipeline
        The on-board loop.
    downlink : FlightDownlink or None
        The flight's downlink (None when the scenario has none).
    world : World
        The simulated world (for its clock: flight time to UTC).
    route : RouteFlight or None, optional
        The flight's route side, when the scenario has thrusters (a route uplink needs it).

    Returns
    -------
    str or None
        Why it is refused, or None once applied.
    """
    now = world.utc(t_s)
    if isinstance(command, CommsWindowsUplink):
        if downlink is None:
            return "this flight has no downlink (downlink.enabled is false)"
        downlink.replan(now, comms=command.comms_config())
        return None
    if isinstance(command, TrajectoryForecastUplink):
        pipeline.config = dataclasses.replace(
            pipeline.config, nominal_speed_mps=command.nominal_speed_mps
        )
        if downlink is not None:
            downlink.replan(now, speed_mps=command.nominal_speed_mps, toward_deg=command.toward_deg)
        return None
    if isinstance(command, RouteUplink) and route is not None:
        if command.waypoints_xy_m is not None:
            points = [(float(x), float(y)) for x, y in command.waypoints_xy_m]
        else:
            assert command.waypoints_lat_lon_deg is not None
            plane = FlightFrame(world.scenario.location.lat_deg, world.scenario.location.lon_deg)
            points = []
            for lat, lon in command.waypoints_lat_lon_deg:
                x, y = plane.plane_from_geographic(lat, lon)
                points.append((float(x), float(y)))
        return route.uplink(points)
    return REFUSALS.get(command.kind, f"the simulated gondola takes no {command.kind} uplink")
