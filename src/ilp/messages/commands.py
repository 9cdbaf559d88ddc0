"""Commands and uplinks: what the ground tells the gondola.

Every command carries ``command_id`` (an unsigned 32-bit number the ground chooses, unique
over the flight: the link protocol's command id), and the gondola answers each with an
:class:`ilp.messages.telemetry.Ack`, accepted or refused with its reason. The structure of a
command is checked here; whether the gondola can use its content (a camera model that
parses, a terrain file it holds with that checksum) is the gondola's to check, and its
answer is the acknowledgement.

=======================  ===================================================================
kind                     does
=======================  ===================================================================
``start``                start (or resume) the frame loop
``pause``                hold the frame loop (the store and the passes go on)
``stop``                 end the flight's frame loop
``camera_model``         a new camera calibration, as ROS ``camera_info`` or OpenCV YAML text
``terrain_reference``    an orbital DEM uploaded as a file: its generated name and checksum
``comms_windows``        the comms window function: fixed windows, a periodic rule, or passes
                         predicted from named orbiters
``route``                waypoints to fly, in the flight plane or as latitude and longitude
``trajectory_forecast``  the nominal ground speed the frame trigger uses (and the drift's
                         direction the pass predictions use)
=======================  ===================================================================
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal, Self

from pydantic import Field, field_validator, model_validator

from ilp.messages.base import Envelope, MessageModel, UtcDatetime

if TYPE_CHECKING:
    from ilp.orbit import CommsConfig

__all__ = [
    "CameraModelUplink",
    "CommandBase",
    "CommandKind",
    "CommsWindow",
    "CommsWindowsUplink",
    "FixedWindowsRule",
    "PauseCommand",
    "PeriodicWindowsRule",
    "PredictedPassesRule",
    "RouteUplink",
    "StartCommand",
    "StopCommand",
    "TerrainReferenceUplink",
    "TrajectoryForecastUplink",
]

CommandKind = Literal[
    "start",
    "pause",
    "stop",
    "camera_model",
    "terrain_reference",
    "comms_windows",
    "route",
    "trajectory_forecast",
]
"""The kinds of command (what an acknowledgement may answer)."""

#: Largest camera model text, characters.
_MAX_YAML_CHARS = 65536
#: Largest route, waypoints.
_MAX_WAYPOINTS = 10000

RateKbps = Annotated[float, Field(gt=0.0, le=2048.0)]


class CommandBase(Envelope):
    """The fields of every command: the envelope and the command's id.

    Attributes
    ----------
    command_id : int
        Chosen by the ground, unique over the flight, in [0, 2**32).
    """

    command_id: Annotated[int, Field(ge=0, lt=2**32)]


class StartCommand(CommandBase):
    """Start the frame loop, or resume it after a pause."""

    kind: Literal["start"] = "start"


class PauseCommand(CommandBase):
    """Hold the frame loop: no frame is taken until a start (the store and the relay passes
    go on)."""

    kind: Literal["pause"] = "pause"


class StopCommand(CommandBase):
    """End the frame loop for the rest of the flight (what is stored still goes down)."""

    kind: Literal["stop"] = "stop"


class CameraModelUplink(CommandBase):
    """A camera calibration, as the text of its YAML file (``ilp.camera.read_camera_yaml``).

    Attributes
    ----------
    format : {"ros_camera_info", "opencv"}
        ROS ``camera_info`` YAML, or OpenCV FileStorage YAML (``%YAML:1.0`` or
        ``!!opencv-matrix`` nodes); it must be the one the text reads as.
    yaml_text : str
        The file's text, at most 65 536 characters.
    """

    kind: Literal["camera_model"] = "camera_model"
    format: Literal["ros_camera_info", "opencv"]
    yaml_text: Annotated[str, Field(min_length=1, max_length=_MAX_YAML_CHARS)]

    @model_validator(mode="after")
    def _format_matches(self) -> Self:
        # The rule read_camera_yaml detects the format by.
        text = self.yaml_text
        opencv = "!!opencv-matrix" in text or text.lstrip().startswith("%YAML:")
        if opencv != (self.format == "opencv"):
            reads = "opencv" if opencv else "ros_camera_info"
            raise ValueError(f"format: {self.format!r}, but the text reads as {reads!r}")
        return self


class TerrainReferenceUplink(CommandBase):
    """An orbital reference DEM for the absolute fixes, uploaded as a file beforehand.

    The file goes up apart from the message (the link's product transfer); the message names
    it and says what it must hold.

    Attributes
    ----------
    file_name : str
        The name the upload generated (letters, digits, ``.``, ``_``, ``-``; no path).
    sha256 : str
        The file's SHA-256, lower-case hex.
    size_bytes : int
        Its size.
    product : {"mola", "hrsc", "other"}
        What it is (MOLA-like gridded altimetry, an HRSC-like stereo DEM, another).
    sigma_z_m : float or None
        Its vertical σ over a fix window, metres (``PipelineConfig.reference_sigma_z_m``);
        ``None`` keeps the gondola's.
    """

    kind: Literal["terrain_reference"] = "terrain_reference"
    file_name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")]
    sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]
    size_bytes: Annotated[int, Field(gt=0)]
    product: Literal["mola", "hrsc", "other"] = "other"
    sigma_z_m: Annotated[float, Field(gt=0.0)] | None = None


class CommsWindow(MessageModel):
    """One comms window: AOS, LOS and a constant rate (kbit/s, at most 2048)."""

    aos_utc: UtcDatetime
    los_utc: UtcDatetime
    rate_kbps: RateKbps

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if not self.los_utc > self.aos_utc:
            raise ValueError("los_utc: must be after aos_utc")
        return self


class FixedWindowsRule(MessageModel):
    """A fixed list of comms windows."""

    rule: Literal["fixed"] = "fixed"
    windows: Annotated[tuple[CommsWindow, ...], Field(min_length=1, max_length=10000)]


class PeriodicWindowsRule(MessageModel):
    """Windows repeating every ``period_s`` from ``first_aos_utc``, each ``duration_s``
    long (at most the period), at ``rate_kbps``."""

    rule: Literal["periodic"] = "periodic"
    first_aos_utc: UtcDatetime
    period_s: Annotated[float, Field(gt=0.0)]
    duration_s: Annotated[float, Field(gt=0.0)]
    rate_kbps: RateKbps

    @model_validator(mode="after")
    def _fits(self) -> Self:
        if self.duration_s > self.period_s:
            raise ValueError("duration_s: must not exceed period_s")
        return self


class PredictedPassesRule(MessageModel):
    """Passes the gondola predicts over its track from named orbiters (the shipped ones,
    ``ilp.orbit.SHIPPED_ORBITERS``: no file reaches the gondola this way), above an
    elevation mask in degrees."""

    rule: Literal["predicted"] = "predicted"
    orbiters: Annotated[
        tuple[Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9 _-]{0,31}$")], ...],
        Field(min_length=1, max_length=16),
    ]
    min_elevation_deg: Annotated[float, Field(ge=-5.0, lt=90.0)] = 10.0


class CommsWindowsUplink(CommandBase):
    """The comms window function the gondola plans its passes with.

    Attributes
    ----------
    function : FixedWindowsRule, PeriodicWindowsRule or PredictedPassesRule
        The rule (its ``rule`` field says which).
    """

    kind: Literal["comms_windows"] = "comms_windows"
    function: Annotated[
        FixedWindowsRule | PeriodicWindowsRule | PredictedPassesRule,
        Field(discriminator="rule"),
    ]

    def comms_config(self) -> CommsConfig:
        """The function as the scenario's comms section (:class:`ilp.orbit.CommsConfig`),
        which ``ilp.orbit.comms_passes`` turns into passes (predicted ones with the default
        link budget)."""
        # Imported here: ilp.orbit takes 2 s to import, and only the gondola needs it.
        from ilp.orbit import CommsConfig, FixedWindow, PeriodicWindows

        f = self.function
        if isinstance(f, FixedWindowsRule):
            return CommsConfig(
                windows=[
                    FixedWindow(aos=w.aos_utc, los=w.los_utc, rate_kbps=w.rate_kbps)
                    for w in f.windows
                ]
            )
        if isinstance(f, PeriodicWindowsRule):
            return CommsConfig(
                periodic=PeriodicWindows(
                    first_aos=f.first_aos_utc,
                    period_s=f.period_s,
                    duration_s=f.duration_s,
                    rate_kbps=f.rate_kbps,
                )
            )
        return CommsConfig(orbiters=list(f.orbiters), min_elevation_deg=f.min_elevation_deg)


class RouteUplink(CommandBase):
    """Waypoints to fly, in order: exactly one of the two lists.

    Attributes
    ----------
    waypoints_xy_m : tuple of (float, float) or None
        Flight-plane points (x east, y north), metres.
    waypoints_lat_lon_deg : tuple of (float, float) or None
        Areocentric latitude in [-90, 90] and east longitude in [-180, 360), degrees.
    """

    kind: Literal["route"] = "route"
    waypoints_xy_m: (
        Annotated[tuple[tuple[float, float], ...], Field(min_length=1, max_length=_MAX_WAYPOINTS)]
        | None
    ) = None
    waypoints_lat_lon_deg: (
        Annotated[tuple[tuple[float, float], ...], Field(min_length=1, max_length=_MAX_WAYPOINTS)]
        | None
    ) = None

    @field_validator("waypoints_lat_lon_deg")
    @classmethod
    def _on_the_sphere(
        cls, value: tuple[tuple[float, float], ...] | None
    ) -> tuple[tuple[float, float], ...] | None:
        for k, (lat, lon) in enumerate(value or ()):
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon < 360.0):
                raise ValueError(
                    f"waypoint {k}: latitude {lat} must be in [-90, 90] and longitude {lon} "
                    "in [-180, 360)"
                )
        return value

    @model_validator(mode="after")
    def _one_list(self) -> Self:
        if (self.waypoints_xy_m is None) == (self.waypoints_lat_lon_deg is None):
            raise ValueError("waypoints_xy_m: give exactly one of it and waypoints_lat_lon_deg")
        return self


class TrajectoryForecastUplink(CommandBase):
    """The drift the mission forecasts (from the wind forecast).

    Attributes
    ----------
    nominal_speed_mps : float
        Ground speed, m/s: the frame trigger's ``v`` (``PipelineConfig.nominal_speed_mps``).
    toward_deg : float or None
        Direction of the drift, degrees clockwise from north in [0, 360) (the pass
        predictions' forecast track); ``None`` keeps the gondola's.
    """

    kind: Literal["trajectory_forecast"] = "trajectory_forecast"
    nominal_speed_mps: Annotated[float, Field(gt=0.0, le=500.0)]
    toward_deg: Annotated[float, Field(ge=0.0, lt=360.0)] | None = None
