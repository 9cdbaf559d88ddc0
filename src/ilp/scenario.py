"""Scenario files: the pydantic model of a simulated (or hardware) flight and its loader.

A scenario is a YAML file. Every field is validated at load; a bad file or field raises
:class:`ilp.errors.ScenarioError` naming the file, the dotted field path and what is allowed.
Overrides (``--set key=value`` on the command line) are applied to the parsed YAML before
validation, with the value parsed as YAML (``--set wind.speed_mps=12``,
``--set terrain.craters.enabled=false``).

Examples
--------
>>> from ilp.scenario import load_scenario
>>> sc = load_scenario("scenarios/mars-default.yaml", overrides=["frames=5"])  # doctest: +SKIP
"""

from __future__ import annotations

import itertools
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    ValidationError,
    field_validator,
    model_serializer,
    model_validator,
)

from ilp.errors import ScenarioError
from ilp.link.auth import LinkKey
from ilp.orbit import CommsConfig

__all__ = [
    "SIMULATOR_TEST_KEY_HEX",
    "AltimeterSpec",
    "BalloonSpec",
    "CameraSpec",
    "ChannelSpec",
    "CraterSpec",
    "DownlinkSpec",
    "DuneSpec",
    "LightSpec",
    "LinkSpec",
    "LocationSpec",
    "ProcessorSpec",
    "ReferenceProductSpec",
    "ReferenceSpec",
    "RidgeSpec",
    "RouteSpec",
    "Scenario",
    "StoreSpec",
    "SurveySpec",
    "TerrainSpec",
    "ThrusterSpec",
    "ToleranceSpec",
    "WindSpec",
    "apply_overrides",
    "load_scenario",
    "parse_scenario",
]

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Fraction = Annotated[float, Field(ge=0, le=1)]


class _Spec(BaseModel):
    """Base of every scenario section: unknown fields are errors, values are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class LocationSpec(_Spec):
    """Where the flight starts: areocentric latitude and east longitude (IAU 2015 sphere)."""

    lat_deg: Annotated[float, Field(ge=-89.0, le=89.0)]
    lon_deg: Annotated[float, Field(ge=-180.0, le=360.0)]


class BalloonSpec(_Spec):
    """A spherical superpressure balloon and its gondola.

    The envelope volume is sized so that the system floats neutrally at
    ``float_height_m`` above the mean ground under the start point.
    """

    system_mass_kg: Positive = 10.0
    float_height_m: Positive = 2000.0
    drag_coefficient: Positive = 0.47
    added_mass_coefficient: NonNegative = 0.5
    #: Initial height offset from the float level (the balloon settles from there), metres.
    initial_offset_m: float = 0.0
    #: Start point in the flight plane (x east, y north), metres from the scenario's location.
    start_xy_m: tuple[float, float] = (0.0, 0.0)
    #: Radius of the disc around the start whose mean ground ``float_height_m`` is above;
    #: ``None``: half the first footprint. A regional radius (tens of km) suits rugged terrain.
    ground_reference_radius_m: Positive | None = None


class CameraSpec(_Spec):
    """The nadir camera: geometry (or a calibration file) and the imager's noise."""

    width: Annotated[int, Field(ge=16, le=8192)] = 1024
    height: Annotated[int, Field(ge=16, le=8192)] = 1024
    fov_deg: Annotated[float, Field(gt=1.0, lt=170.0)] = 70.0
    #: Brown–Conrady (OpenCV plumb_bob) coefficients k1, k2, p1, p2, k3.
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    #: ROS camera_info or OpenCV calibration YAML; overrides width/height/fov/distortion.
    calibration_file: Path | None = None
    #: Forward overlap between consecutive frames, which sets the frame cycle time.
    overlap: Annotated[float, Field(ge=0.0, lt=0.95)] = 0.7
    full_well_e: Positive = 20000.0
    read_noise_e: NonNegative = 8.0
    prnu_frac: Annotated[float, Field(ge=0, le=0.2)] = 0.005
    dsnu_e: NonNegative = 2.0
    bits: Annotated[int, Field(ge=8, le=16)] = 12
    psf_sigma_px: Annotated[float, Field(ge=0, le=10)] = 0.6
    target_mean_frac: Annotated[float, Field(gt=0, lt=1)] = 0.35
    photometry: Literal["lambert", "lunar_lambert"] = "lunar_lambert"
    #: RMS gondola pointing jitter about each axis, degrees, and its correlation time.
    jitter_deg: Annotated[float, Field(ge=0, le=20)] = 0.2
    jitter_time_s: Positive = 5.0


class AltimeterSpec(_Spec):
    """The laser altimeter along (or near) the camera's optical axis."""

    range_noise_m: NonNegative = 0.1
    #: Noise growing with range (fraction of the range), added in quadrature.
    range_noise_frac: Annotated[float, Field(ge=0, le=0.1)] = 1e-4
    dropout_probability: Fraction = 0.02
    max_range_m: Positive = 5000.0
    #: Boresight misalignment from the optical axis: angles about camera x and y, degrees.
    boresight_deg: tuple[float, float] = (0.0, 0.0)


class WindSpec(_Spec):
    """The wind: a vertical profile with turbulence (a terrain wind solver comes later)."""

    model: Literal["profile", "none"] = "profile"
    #: Mean horizontal wind speed at the float height, m/s.
    speed_mps: NonNegative = 10.0
    #: Direction the wind blows toward, degrees clockwise from north.
    toward_deg: float = 90.0
    #: Power-law shear exponent: speed ∝ (height above ground)^alpha below the float height.
    shear_exponent: Annotated[float, Field(ge=0, le=1)] = 0.15
    #: RMS of each horizontal turbulent component as a fraction of the mean speed.
    turbulence_intensity: Annotated[float, Field(ge=0, le=1)] = 0.1
    #: Outer length scale of the turbulence, metres.
    turbulence_length_m: Positive = 500.0
    #: RMS vertical wind, m/s.
    vertical_rms_mps: NonNegative = 0.3


class CraterSpec(_Spec):
    """Impact craters drawn from a size–frequency distribution."""

    enabled: bool = True
    law: Literal["hartmann2005", "neukum_ivanov"] = "hartmann2005"
    #: Model age of the surface, Gyr (Hartmann isochrons / Neukum chronology).
    age_gyr: Annotated[float, Field(gt=0, le=4.5)] = 3.5
    #: Smallest crater drawn, in terrain cells (smaller ones are invisible at that scale).
    min_diameter_cells: Annotated[float, Field(ge=2)] = 4.0
    max_diameter_m: Positive = 20000.0
    #: Share of craters that are fresh (deep, sharp rims, ejecta); the rest are degraded.
    fresh_fraction: Fraction = 0.3
    #: Cap on the crater density as a fraction of geometric saturation.
    saturation_fraction: Annotated[float, Field(gt=0, le=1)] = 0.05


class ChannelSpec(_Spec):
    """Sinuous channels (valles, rilles) cut into the terrain."""

    enabled: bool = True
    #: Expected number of channels per 100 km × 100 km.
    density_per_1e4_km2: NonNegative = 3.0
    width_m: Positive = 800.0
    depth_m: Positive = 120.0
    length_m: Positive = 40000.0


class RidgeSpec(_Spec):
    """Wrinkle ridges and scarps."""

    enabled: bool = True
    density_per_1e4_km2: NonNegative = 4.0
    width_m: Positive = 1500.0
    height_m: Positive = 80.0
    length_m: Positive = 30000.0


class DuneSpec(_Spec):
    """Transverse dune fields of dark basaltic sand."""

    enabled: bool = True
    density_per_1e4_km2: NonNegative = 2.0
    field_size_m: Positive = 6000.0
    wavelength_m: Positive = 150.0
    height_m: Positive = 8.0
    #: Direction the dune-forming wind blows toward, degrees clockwise from north.
    toward_deg: float = 45.0


class TerrainSpec(_Spec):
    """The true terrain: synthetic Mars-like relief, or a real DEM file."""

    source: Literal["synthetic", "file"] = "synthetic"
    #: The DEM file when ``source`` is ``file`` (GeoTIFF, PDS3 .lbl/.img, PDS4, ISIS3).
    path: Path | None = None
    #: Truth grid spacing, metres; ``None`` picks half the camera's ground sample distance.
    resolution_m: Positive | None = None
    #: Mean height of the ground above the datum, metres.
    mean_height_m: float = -1500.0
    #: Hurst exponent of the fractal relief (Mars: 0.7–0.9 at 0.1–10 km).
    hurst: Annotated[float, Field(gt=0, lt=1)] = 0.8
    #: RMS bidirectional slope of the fractal relief at ``slope_baseline_m``, degrees.
    rms_slope_deg: Annotated[float, Field(ge=0, le=45)] = 4.0
    slope_baseline_m: Positive = 600.0
    #: Longest wavelength of the fractal relief, metres.
    max_wavelength_m: Positive = 40000.0
    #: Extent of the terrain around the origin (x, y half-sizes, metres); ``None``: unbounded.
    #: Beyond it lies a flat floor (the laboratory bed's edge).
    half_extent_m: tuple[Positive, Positive] | None = None
    floor_height_m: float = 0.0
    #: Lengths of the synthetic relief scaled by this factor (a 1:1000 mock terrain is 0.001).
    length_scale: Positive = 1.0
    craters: CraterSpec = CraterSpec()
    channels: ChannelSpec = ChannelSpec()
    ridges: RidgeSpec = RidgeSpec()
    dunes: DuneSpec = DuneSpec()
    #: Mean normal albedo and the RMS of its large-scale variation.
    albedo_mean: Annotated[float, Field(gt=0, lt=1)] = 0.22
    albedo_rms: Annotated[float, Field(ge=0, lt=0.5)] = 0.04
    #: Tile size of the lazily generated truth, in cells; tiles kept in memory, in MiB.
    tile_cells: Annotated[int, Field(ge=64, le=8192)] = 512
    cache_mib: Annotated[float, Field(ge=16, le=16384)] = 384.0

    @model_validator(mode="after")
    def _file_needs_path(self) -> TerrainSpec:
        if self.source == "file" and self.path is None:
            raise ValueError("source 'file' needs a path to a DEM file")
        return self


class ReferenceProductSpec(_Spec):
    """One orbital reference DEM: derived from the truth as an orbiter sees it, or a file."""

    enabled: bool = True
    source: Literal["synthetic", "file"] = "synthetic"
    path: Path | None = None
    #: Grid spacing of a synthetic product: pixels per degree (geographic) or metres.
    pixels_per_degree: Positive | None = None
    resolution_m: Positive | None = None
    #: Random height noise per cell and per ground track (MOLA-like striping), metres.
    noise_m: NonNegative = 1.0
    track_offset_m: NonNegative = 0.0
    track_spacing_m: Positive = 3000.0
    #: Margin around the flight's track that the product covers, metres.
    margin_m: NonNegative = 20000.0

    @model_validator(mode="after")
    def _check(self) -> ReferenceProductSpec:
        if self.source == "file" and self.path is None:
            raise ValueError("source 'file' needs a path to a DEM file")
        if (
            self.enabled
            and self.source == "synthetic"
            and (self.pixels_per_degree is None) == (self.resolution_m is None)
        ):
            raise ValueError(
                "a synthetic product needs exactly one of pixels_per_degree or resolution_m"
            )
        return self


#: Defaults of the two synthetic products; a scenario's fields are laid over these.
_REFERENCE_DEFAULTS: dict[str, dict[str, Any]] = {
    "mola": {
        "pixels_per_degree": 128.0,
        "noise_m": 3.0,
        "track_offset_m": 5.0,
        "margin_m": 50000.0,
    },
    "hrsc": {"resolution_m": 50.0, "noise_m": 5.0, "margin_m": 10000.0},
}


class ReferenceSpec(_Spec):
    """The orbital DEMs the balloon's own DEM is matched against.

    ``mola`` defaults to a MOLA MEGDR-like grid (128 pixels per degree, int16) and ``hrsc``
    to an HRSC-like 50 m grid; fields given in the scenario are laid over those defaults.
    """

    mola: ReferenceProductSpec = ReferenceProductSpec(**_REFERENCE_DEFAULTS["mola"])
    hrsc: ReferenceProductSpec = ReferenceProductSpec(**_REFERENCE_DEFAULTS["hrsc"])

    @model_validator(mode="before")
    @classmethod
    def _over_defaults(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        merged = dict(data)
        for name, defaults in _REFERENCE_DEFAULTS.items():
            given = data.get(name)
            if isinstance(given, dict):
                base = dict(defaults)
                if "pixels_per_degree" in given or "resolution_m" in given:
                    base.pop("pixels_per_degree", None)
                    base.pop("resolution_m", None)
                merged[name] = {**base, **given}
        return merged


class LightSpec(_Spec):
    """What lights the terrain: the Sun of the place and time, or a fixed lamp (the lab)."""

    model: Literal["sun", "fixed"] = "sun"
    #: Direction toward the lamp for ``fixed``: elevation above the horizon and azimuth
    #: clockwise from north, degrees.
    elevation_deg: Annotated[float, Field(gt=0, le=90)] = 45.0
    azimuth_deg: float = 135.0


class ToleranceSpec(_Spec):
    """Manufacturing tolerances (paper §7): the true camera and altimeter drawn around their
    calibration, once per flight, with these σ. The simulator renders and ranges with the
    drawn ones; the on-board side has only the calibration. All zero (the default): the
    devices are as calibrated."""

    #: σ of each focal length, as a fraction of it.
    focal_frac: Annotated[float, Field(ge=0, le=0.1)] = 0.0
    #: σ of each coordinate of the principal point, pixels.
    principal_point_px: Annotated[float, Field(ge=0, le=100)] = 0.0
    #: σ of each distortion coefficient (k1, k2, p1, p2, k3), added to the calibrated ones.
    distortion: tuple[NonNegative, NonNegative, NonNegative, NonNegative, NonNegative] = (
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )
    #: σ of the altimeter's range bias, metres.
    altimeter_bias_m: NonNegative = 0.0
    #: σ of the altimeter's scale error, as a fraction of the range.
    altimeter_scale_frac: Annotated[float, Field(ge=0, le=0.1)] = 0.0
    #: σ of the altimeter's beam misalignment from its calibrated boresight, degrees, about
    #: each of the camera's x and y axes.
    mounting_deg: Annotated[float, Field(ge=0, le=10)] = 0.0

    @property
    def enabled(self) -> bool:
        """Whether any tolerance is drawn."""
        return any(
            v > 0
            for v in (
                self.focal_frac,
                self.principal_point_px,
                *self.distortion,
                self.altimeter_bias_m,
                self.altimeter_scale_frac,
                self.mounting_deg,
            )
        )


class ProcessorSpec(_Spec):
    """The flight computer, as a slowdown factor against this machine."""

    slowdown: Annotated[float, Field(ge=1.0, le=1000.0)] = 1.0


class ThrusterSpec(_Spec):
    """The laboratory rig's micro-propulsion units (paper §2) and the path they fly."""

    enabled: bool = False
    max_thrust_n: Positive = 0.05
    #: Commanded ground velocity (east, north), m/s, held by a PI controller.
    velocity_mps: tuple[float, float] = (0.02, 0.0)
    #: Proportional and integral gains of the velocity and height loops.
    gain_p: Positive = 2.0
    gain_i: NonNegative = 0.2


class SurveySpec(_Spec):
    """A lawnmower survey of a box (:func:`ilp.onboard.guidance.lawnmower`)."""

    #: The box surveyed: ``terrain`` (the mock terrain's ``half_extent_m``) or
    #: ``[x_min, y_min, x_max, y_max]`` in the flight plane, metres.
    bounds: Literal["terrain"] | tuple[float, float, float, float] = "terrain"
    #: Line spacing, metres; ``None``: the camera footprint less ``side_overlap``.
    spacing_m: Positive | None = None
    side_overlap: Annotated[float, Field(ge=0, lt=1)] = 0.15
    #: How far inside the box the track stays, metres.
    margin_m: NonNegative = 1.5

    @field_validator("bounds")
    @classmethod
    def _box(
        cls, value: Literal["terrain"] | tuple[float, float, float, float]
    ) -> Literal["terrain"] | tuple[float, float, float, float]:
        if value != "terrain" and not (value[0] < value[2] and value[1] < value[3]):
            raise ValueError("bounds: need x_min < x_max and y_min < y_max")
        return value


class RouteSpec(_Spec):
    """A route the thrusters fly closed loop on the navigator's estimate (docs/scenarios.md).

    Exactly one of ``waypoints_xy_m`` and ``survey``; none of either: no route (the thrusters
    hold ``thrusters.velocity_mps``).
    """

    waypoints_xy_m: list[tuple[float, float]] | None = None
    survey: SurveySpec | None = None
    #: The geofence: the mock terrain (``terrain.half_extent_m``) less this margin, metres;
    #: ``None``: no geofence.
    geofence_margin_m: NonNegative | None = 0.5
    #: Ground-speed limit and gain of the guidance law, waypoint radius.
    speed_mps: Annotated[float, Field(gt=0, le=0.02)] = 0.02
    gain_per_s: Positive = 0.05
    waypoint_radius_m: Positive = 0.02

    @model_validator(mode="after")
    def _one(self) -> RouteSpec:
        if self.waypoints_xy_m is not None and self.survey is not None:
            raise ValueError("give waypoints_xy_m or survey, not both")
        if self.waypoints_xy_m is not None and len(self.waypoints_xy_m) == 0:
            raise ValueError("waypoints_xy_m: needs at least one waypoint")
        return self

    @property
    def enabled(self) -> bool:
        """Whether there is a route to fly."""
        return self.waypoints_xy_m is not None or self.survey is not None


class StoreSpec(_Spec):
    """The on-board product store: its capacity and when memory pressure starts."""

    capacity_mb: Positive = 256.0
    #: Above this fraction of the capacity, raw products are compressed before their pass
    #: and then quality layers are dropped (never whole frames).
    high_water: Annotated[float, Field(gt=0, lt=1)] = 0.85


SIMULATOR_TEST_KEY_HEX = "e640d4168cae5cca0dbcaf934b63f9e3abe133ff9fce329e6a89047f59bd9dcb"
"""The simulator's default link key: a TEST key, published here, never for a real link (the
SHA-256 of ``b"ILP simulator link test key: public, never for flight"``)."""


class LinkSpec(_Spec):
    """The simulated relay channel and the link protocol's framing and key."""

    #: Independent bit errors on every frame, in both directions.
    bit_error_rate: Annotated[float, Field(ge=0, le=1e-2)] = 1e-6
    #: Drop-outs (total loss): mean rate of their start and their mean length.
    dropouts_per_hour: NonNegative = 6.0
    dropout_mean_s: Positive = 5.0
    #: Probability that a pass ends early, at a uniformly random time within it.
    cut_probability: Fraction = 0.2
    #: Payload bytes per data frame.
    frame_payload_bytes: Annotated[int, Field(ge=64, le=65536)] = 1024
    #: The link's pre-shared key (hex, at least 16 bytes) that tags every frame, both ways
    #: (HMAC-SHA256, docs/link.md). The default is a published TEST key, so simulated flights
    #: authenticate as the gondola does; it protects nothing, and a real link needs its own.
    auth_key_hex: str = Field(default=SIMULATOR_TEST_KEY_HEX, repr=False)

    @field_validator("auth_key_hex")
    @classmethod
    def _key(cls, value: str) -> str:
        LinkKey.from_hex(value, where="auth_key_hex")  # InputError is a ValueError
        return value

    @property
    def auth_key(self) -> LinkKey:
        """The pre-shared key of :attr:`auth_key_hex`."""
        return LinkKey.from_hex(self.auth_key_hex, where="downlink.link.auth_key_hex")


class DownlinkSpec(_Spec):
    """Store, compression and downlink of the flight's products (docs/downlink.md)."""

    enabled: bool = True
    store: StoreSpec = StoreSpec()
    link: LinkSpec = LinkSpec()
    #: Quality layers of every image codestream: their cumulative rates, bits per pixel.
    #: The planner sends a prefix of them; the first is the base layer every frame gets.
    layers_bpp: tuple[Positive, ...] = (0.02, 0.05, 0.12, 0.3, 0.7, 1.5, 3.0)
    #: Height error bound of the DEM tiles, metres.
    dem_error_bound_m: Positive = 0.5
    #: DEM tile size, cells.
    dem_tile_cells: Annotated[int, Field(ge=16, le=4096)] = 256
    #: Fraction of each pass's predicted bytes held back for retransmission and a cut pass.
    margin: Annotated[float, Field(ge=0, lt=1)] = 0.15
    #: Keep running relay passes this long after the last frame (the balloon keeps drifting
    #: with its store) or until everything stored is on the ground.
    tail_s: NonNegative = 43200.0

    @field_validator("layers_bpp")
    @classmethod
    def _increasing(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not v or any(b <= a for a, b in itertools.pairwise(v)):
            raise ValueError("must be a non-empty increasing list of bits per pixel")
        return v


class FaultSpec(_Spec):
    """A fault injected into one frame, to test how the on-board loop recovers."""

    #: Index of the frame, from 0.
    frame: Annotated[int, Field(ge=0)]
    #: ``blank``: a featureless frame (readout failure: every pixel at the frame's mean
    #: level, with read noise); ``blur``: dust on the window (Gaussian blur of ``blur_px``).
    kind: Literal["blank", "blur"]
    blur_px: Annotated[float, Field(gt=0, le=200)] = 15.0


class Scenario(_Spec):
    """A flight: where, when, what flies, the world it flies in, and for how long."""

    name: str
    description: str = ""
    #: ``mars``: Mars gravity and atmosphere; ``lab``: the Earth laboratory rig (paper §7).
    environment: Literal["mars", "lab"] = "mars"
    location: LocationSpec
    #: Start of the flight, UTC (ISO 8601 with a zone).
    start_time: datetime
    #: Number of frames, or a duration in seconds (exactly one is given).
    frames: Annotated[int, Field(ge=1, le=100000)] | None = None
    duration_s: Positive | None = None
    seed: Annotated[int, Field(ge=0)] = 0
    balloon: BalloonSpec = BalloonSpec()
    camera: CameraSpec = CameraSpec()
    altimeter: AltimeterSpec = AltimeterSpec()
    wind: WindSpec = WindSpec()
    terrain: TerrainSpec = TerrainSpec()
    reference: ReferenceSpec = ReferenceSpec()
    light: LightSpec = LightSpec()
    processor: ProcessorSpec = ProcessorSpec()
    tolerances: ToleranceSpec = ToleranceSpec()
    thrusters: ThrusterSpec = ThrusterSpec()
    route: RouteSpec = RouteSpec()
    faults: list[FaultSpec] = []
    downlink: DownlinkSpec = DownlinkSpec()
    #: The relay passes: orbiters predicted over the track (MRO, Odyssey and TGO by default),
    #: or windows the scenario fixes (ilp.orbit.CommsConfig, docs/orbits.md).
    comms: CommsConfig = Field(default_factory=lambda: CommsConfig(orbiters=["MRO", "ODY", "TGO"]))

    @field_validator("start_time")
    @classmethod
    def _zoned(cls, value: datetime) -> datetime:
        if value.tzinfo is None:
            raise ValueError("start_time needs a time zone, e.g. 2026-12-13T10:00:00Z")
        return value

    @model_validator(mode="after")
    def _length(self) -> Scenario:
        if (self.frames is None) == (self.duration_s is None):
            raise ValueError("give exactly one of 'frames' or 'duration_s'")
        if self.route.enabled and not self.thrusters.enabled:
            raise ValueError("route: a route is flown by the thrusters (thrusters.enabled)")
        needs_terrain = self.route.geofence_margin_m is not None or (
            self.route.survey is not None and self.route.survey.bounds == "terrain"
        )
        if self.route.enabled and needs_terrain and self.terrain.half_extent_m is None:
            raise ValueError(
                "route: the geofence and a survey of the terrain need terrain.half_extent_m"
            )
        return self

    @model_serializer(mode="wrap")
    def _without_empty_route(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # A scenario without a route dumps (and digests) as it did before routes existed.
        data: dict[str, Any] = handler(self)
        if not self.route.enabled:
            data.pop("route", None)
        return data

    def with_frames(self, frames: int) -> Scenario:
        """The same scenario flown for ``frames`` frames."""
        return self.model_copy(update={"frames": frames, "duration_s": None})


def _error_list(exc: ValidationError) -> list[tuple[str, str]]:
    problems = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        msg = err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        if err["type"] == "extra_forbidden":
            msg = "unknown field"
        elif err["type"] == "missing":
            msg = "required field is missing"
        if (
            "input" in err
            and err["type"] not in ("missing",)
            and not isinstance(err["input"], dict)
        ):
            msg = f"{msg} (got {err['input']!r})"
        problems.append((loc, msg))
    return problems


def apply_overrides(data: dict[str, Any], overrides: list[str], source: str) -> dict[str, Any]:
    """Apply ``key.sub=value`` overrides (values parsed as YAML) to parsed scenario data.

    Raises
    ------
    ScenarioError
        For an override without ``=`` or one that descends into a non-mapping field.
    """
    out: dict[str, Any] = _deep_copy(data)
    for item in overrides:
        if "=" not in item:
            raise ScenarioError("--set", [(item, "expected key=value, e.g. wind.speed_mps=12")])
        key, raw = item.split("=", 1)
        path = [p for p in key.strip().split(".") if p]
        if not path:
            raise ScenarioError("--set", [(item, "empty key")])
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError as exc:
            raise ScenarioError("--set", [(key, f"value is not valid YAML: {exc}")]) from exc
        node = out
        for i, part in enumerate(path[:-1]):
            child = node.get(part)
            if child is None:
                child = {}
                node[part] = child
            if not isinstance(child, dict):
                where = ".".join(path[: i + 1])
                raise ScenarioError("--set", [(key, f"{where} is a value, not a section")])
            node = child
        node[path[-1]] = value
    del source
    return out


def _deep_copy(data: dict[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in data.items()}


def parse_scenario(
    data: Any, source: str = "<scenario>", overrides: list[str] | None = None
) -> Scenario:
    """Validate parsed YAML (a mapping) as a :class:`Scenario`.

    Relative paths inside the scenario (calibration and DEM files) are resolved against the
    folder of ``source`` when it is a file.
    """
    if not isinstance(data, dict):
        raise ScenarioError(source, [("(top level)", "expected a mapping of scenario fields")])
    data = apply_overrides(data, overrides or [], source)
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(source, _error_list(exc)) from None
    return _resolve_paths(scenario, Path(source).parent if Path(source).is_file() else None)


def _resolve_paths(scenario: Scenario, base: Path | None) -> Scenario:
    if base is None:
        return scenario

    def fix(p: Path | None) -> Path | None:
        return p if p is None or p.is_absolute() else (base / p)

    camera = scenario.camera.model_copy(
        update={"calibration_file": fix(scenario.camera.calibration_file)}
    )
    terrain = scenario.terrain.model_copy(update={"path": fix(scenario.terrain.path)})
    reference = scenario.reference.model_copy(
        update={
            "mola": scenario.reference.mola.model_copy(
                update={"path": fix(scenario.reference.mola.path)}
            ),
            "hrsc": scenario.reference.hrsc.model_copy(
                update={"path": fix(scenario.reference.hrsc.path)}
            ),
        }
    )
    # Orbiter and antenna files of the comms section are relative to the scenario too.
    comms = scenario.comms.model_copy(
        update={
            "link": scenario.comms.link.model_copy(
                update={"base_dir": scenario.comms.link.base_dir or base}
            ),
            "orbiters": None
            if scenario.comms.orbiters is None
            else [
                str(fix(Path(o))) if o.lower().endswith((".yaml", ".yml")) else o
                for o in scenario.comms.orbiters
            ],
        }
    )
    return scenario.model_copy(
        update={"camera": camera, "terrain": terrain, "reference": reference, "comms": comms}
    )


def load_scenario(path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Read, override and validate a scenario YAML file.

    Parameters
    ----------
    path : str or Path
        The scenario file.
    overrides : list of str, optional
        ``key=value`` items (dotted keys; values parsed as YAML), applied before validation.

    Raises
    ------
    ScenarioError
        If the file is missing, is not YAML, or any field is invalid; the message names the
        file, each bad field and what is allowed.
    """
    path = Path(path)
    source = str(path)
    if not path.is_file():
        raise ScenarioError(source, [("(file)", "no such file")])
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ScenarioError(source, [("(file)", f"not valid YAML: {exc}")]) from None
    return parse_scenario(data, source, overrides)
