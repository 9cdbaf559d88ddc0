"""The per-frame on-board loop and the camera trigger rule.

The loop checks each frame, builds its image pyramid (full, 1/2, 1/4, 1/8) for storage,
localises it relative to the frames before (:class:`ilp.onboard.nav.relative.RelativeNavigator`,
when the mission gives a start pose), fuses the stereo DEM of it and the last localised frame
into the mosaic (:class:`ilp.onboard.mapping.builder.DemBuilder`, when a DEM cell is set; a
pair is built ``dem_lag`` frames later, with the poses the navigator's adjustment refined; call
:meth:`Pipeline.finish` at the end of the flight for the last ones), keeps
the last valid altimeter height and schedules the next trigger from the overlap rule (brief §3):
``T = (1 − overlap) · 2h · tan(FOV_along / 2) / v``, with ``v`` the nominal speed the mission
uplinks (the wind forecast). Absolute localisation, richness and the downlink plug in here as
they are built.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.mapping.builder import DemBuilder, PairDem
from ilp.onboard.mapping.pyramid import image_pyramid
from ilp.onboard.nav.bundle import AltimeterModel, BundleConfig
from ilp.onboard.nav.pose import Pose
from ilp.onboard.nav.relative import NavStep, RelativeNavigator
from ilp.onboard.sensors import Frame, check_frame

__all__ = ["FrameResult", "Pipeline", "PipelineConfig"]

#: Frames in the navigator's adjustment window.
_NAV_WINDOW = 6


@dataclass(frozen=True)
class PipelineConfig:
    """Mission parameters of the on-board loop.

    Parameters
    ----------
    overlap : float
        Wanted forward overlap between consecutive frames, in [0, 1).
    nominal_speed_mps : float
        Ground speed the trigger rule assumes (the wind forecast the mission uplinks), m/s.
    initial_height_m : float
        Height above ground assumed before the first valid altimeter reading, metres.
    min_cycle_s, max_cycle_s : float
        Bounds on the cycle time (camera readout; the longest wait between frames).
    initial_pose : Pose or None
        Pose of the first frame as the mission knows it (the release point and heading);
        ``None`` runs the loop without localisation.
    seed : int
        Seed of the on-board random stream (RANSAC).
    dem_cell_m : float or None
        Cell of the DEM and ortho mosaics, metres; ``None`` builds no DEM. Needs a start pose.
    map_crs : CRS, optional
        CRS of the flight plane the poses are in, recorded in the mosaics.
    map_spill_dir : Path, optional
        Where the mosaic keeps the chunks it cannot hold in memory.
    pyramid_levels : int
        Levels of each frame's image pyramid (4: full, 1/2, 1/4, 1/8).
    altimeter : AltimeterModel
        The laser altimeter as calibrated: beam axis in the camera frame and range noise
        (the bundle adjustment weighs the ranges with it).
    dem_lag : int
        Localised frames a stereo pair waits for the navigator's adjustment to refine its two
        poses (0: built at once with the real-time poses). It must be less than the
        navigator's window (6 frames), which holds the poses.
    """

    overlap: float
    nominal_speed_mps: float
    initial_height_m: float
    min_cycle_s: float = 1.0
    max_cycle_s: float = 600.0
    initial_pose: Pose | None = None
    seed: int = 0
    dem_cell_m: float | None = None
    map_crs: object = None
    map_spill_dir: Path | None = None
    pyramid_levels: int = 4
    altimeter: AltimeterModel = field(default_factory=AltimeterModel)
    dem_lag: int = 2

    def __post_init__(self) -> None:
        if not 0.0 <= self.overlap < 1.0:
            raise InputError(f"overlap must be in [0, 1), got {self.overlap}")
        if not self.nominal_speed_mps > 0:
            raise InputError(f"nominal_speed_mps must be positive, got {self.nominal_speed_mps}")
        if not self.initial_height_m > 0:
            raise InputError(f"initial_height_m must be positive, got {self.initial_height_m}")
        if not 0 < self.min_cycle_s <= self.max_cycle_s:
            raise InputError(
                f"need 0 < min_cycle_s <= max_cycle_s, got {self.min_cycle_s}, {self.max_cycle_s}"
            )
        if self.dem_cell_m is not None:
            if not self.dem_cell_m > 0:
                raise InputError(f"dem_cell_m must be positive, got {self.dem_cell_m}")
            if self.initial_pose is None:
                raise InputError("a DEM (dem_cell_m) needs localisation: give initial_pose")
        if not 0 <= self.dem_lag < _NAV_WINDOW:
            raise InputError(f"dem_lag must be in 0..{_NAV_WINDOW - 1}, got {self.dem_lag}")
        if not 1 <= self.pyramid_levels <= 8:
            raise InputError(f"pyramid_levels must be in 1..8, got {self.pyramid_levels}")


@dataclass(frozen=True)
class FrameResult:
    """What the loop made of one frame.

    ``height_m`` is the altimeter height the trigger used (the last valid one when this
    frame's reading dropped out); ``nav`` is the navigator's answer (``None`` when the loop
    runs without localisation); ``dem`` what the stereo pair built in this step gave the
    mosaic (``None`` without one; the pair ends ``dem_lag`` localised frames before this
    one); ``pyramid`` the frame's image pyramid, full resolution first, handed on for
    storage; ``timings_s`` the time of each stage (``pyramid_s``, ``navigation_s``,
    ``stereo_s``, ``grid_s``, ``mosaic_s``).
    """

    index: int
    t_s: float
    altimeter_range_m: float | None
    height_m: float
    cycle_s: float
    next_trigger_s: float
    nav: NavStep | None = None
    dem: PairDem | None = None
    pyramid: tuple[NDArray[np.uint16], ...] = ()
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def estimate(self) -> Pose | None:
        """The estimated pose of the frame, when it was localised."""
        return None if self.nav is None else self.nav.pose


class Pipeline:
    """The on-board frame loop: pyramid, localisation, DEM, trigger."""

    def __init__(self, camera: CameraModel, config: PipelineConfig) -> None:
        self.camera = camera
        self.config = config
        self._height_m = config.initial_height_m
        self.navigator = (
            None
            if config.initial_pose is None
            else RelativeNavigator(
                camera,
                config.initial_pose,
                np.random.default_rng(config.seed),
                bundle=BundleConfig(altimeter=config.altimeter),
                window=_NAV_WINDOW,
            )
        )
        self.dem = (
            None
            if config.dem_cell_m is None
            else DemBuilder(
                camera,
                config.dem_cell_m,
                config.map_crs,
                config.map_spill_dir,
                lag=config.dem_lag,
            )
        )

    def step(self, frame: Frame) -> FrameResult:
        """Process one frame and say when to take the next.

        Raises
        ------
        SensorError
            If the frame is malformed (see :func:`ilp.onboard.sensors.check_frame`).
        """
        check_frame(frame)
        t0 = time.perf_counter()
        pyramid = tuple(image_pyramid(frame.image, self.config.pyramid_levels))
        timings = {"pyramid_s": time.perf_counter() - t0}
        nav: NavStep | None = None
        pair: PairDem | None = None
        if self.navigator is not None:
            t0 = time.perf_counter()
            nav = self.navigator.step(frame)
            timings["navigation_s"] = time.perf_counter() - t0
        if self.dem is not None and nav is not None:
            pair = self.dem.step(
                frame,
                nav.pose,
                restart=nav.method == "predicted",
                matches=nav.matches,
                matches_from=nav.reference_index,
                adjusted=self.navigator.poses if self.navigator is not None else None,
            )
            if pair is not None:
                timings |= pair.timings_s
        if frame.altimeter_range_m is not None:
            self._height_m = frame.altimeter_range_m
        cycle = self.camera.cycle_time_s(
            self._height_m, self.config.nominal_speed_mps, self.config.overlap
        )
        cycle = min(max(cycle, self.config.min_cycle_s), self.config.max_cycle_s)
        return FrameResult(
            index=frame.index,
            t_s=frame.t_s,
            altimeter_range_m=frame.altimeter_range_m,
            height_m=self._height_m,
            cycle_s=cycle,
            next_trigger_s=frame.t_s + cycle,
            nav=nav,
            dem=pair,
            pyramid=pyramid,
            timings_s=timings,
        )

    def finish(self) -> list[PairDem]:
        """Build the stereo pairs still waiting for their adjustment (the flight's last
        ``dem_lag`` frames), with the navigator's last poses."""
        if self.dem is None:
            return []
        return self.dem.finish(self.navigator.poses if self.navigator is not None else None)
