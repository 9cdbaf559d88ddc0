"""The per-frame on-board loop and the camera trigger rule.

The loop checks each frame, builds its image pyramid (full, 1/2, 1/4, 1/8) for storage,
localises it relative to the frames before (:class:`ilp.onboard.nav.relative.RelativeNavigator`,
when the mission gives a start pose), fuses the stereo DEM of it and the last localised frame
into the mosaic (:class:`ilp.onboard.mapping.builder.DemBuilder`, when a DEM cell is set; a
pair is built ``dem_lag`` frames later, with the poses the navigator's adjustment refined; call
:meth:`Pipeline.finish` at the end of the flight for the last ones), keeps
the last valid altimeter height and schedules the next trigger from the overlap rule (brief §3):
``T = (1 − overlap) · 2h · tan(FOV_along / 2) / v``, with ``v`` the nominal speed the mission
uplinks (the wind forecast). With an orbital DEM uploaded (``reference_dem``) it also fuses the
relative chain with absolute fixes of the mosaic, one each ``fix_track_m`` of track
(:mod:`ilp.onboard.nav.absolute`, :mod:`ilp.onboard.nav.fusion`): consecutive windows abut
(the last ``dem_lag`` frames of one, whose pairs were not yet in the mosaic, open the next), and
each fix gives the position (x, y) and the altitude of the window's middle frame, its
covariance widened for the drift within the window (``fix_drift_frac``) and the reference's
own vertical error (``reference_sigma_z_m``). With a richness model (``science_model``) it
assesses each frame's science on the mosaic under it
(:class:`ilp.onboard.science.assess.ScienceStage`), in the time the cycle leaves on the flight
computer after the other stages: each step's wall time times ``processor_slowdown`` is what
the step would take on board, and the science levels chosen must fit in what is left of the
cycle. Every step reports that on-board time and whether it overran its cycle.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from pyproj import CRS
from rasterio.transform import Affine

from ilp import _validate as check
from ilp.camera import CameraModel
from ilp.dem import Dem
from ilp.errors import InputError
from ilp.onboard.mapping.builder import DemBuilder, PairDem
from ilp.onboard.mapping.pyramid import image_pyramid
from ilp.onboard.nav.absolute import LocateConfig, LocateResult, locate, reference_ground
from ilp.onboard.nav.bundle import AltimeterModel, BundleConfig
from ilp.onboard.nav.fusion import FusedPose, FusionConfig, PoseFusion, PositionFix
from ilp.onboard.nav.pose import Pose
from ilp.onboard.nav.relative import NavStep, RelativeNavigator
from ilp.onboard.science.assess import (
    LEVELS,
    PRIORS_S,
    Assessment,
    RichnessModel,
    ScienceStage,
    nominal_footprint_cells,
)
from ilp.onboard.science.budget import TimeModel
from ilp.onboard.sensors import Frame, check_frame
from ilp.timing import Stopwatch

__all__ = ["AbsoluteFix", "FrameResult", "Pipeline", "PipelineConfig"]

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
    map_crs : pyproj.CRS, optional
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
    reference_dem : Dem, optional
        The orbital DEM the mission uploaded (MOLA-like): with it and a DEM cell, the loop
        tries an absolute fix of the mosaic each ``fix_track_m`` of track and fuses the fixes
        with the relative chain (:class:`ilp.onboard.nav.fusion.PoseFusion`).
    fix_track_m : float
        Track length between fix attempts, and the length of mosaic each one matches.
    fix_drift_frac : float
        σ per horizontal axis, as a fraction of the window's track length, added in quadrature
        to the match's covariance of a fix: the mosaic inside a window is distorted by the
        navigation's drift within it, which the match cannot see. Over the 28 fixes of two
        default flights (seed 2, 120 frames; seed 1, 310 frames) the fixes' mean
        ``eᵀC⁻¹e / 2`` was 2.65 with the match's covariance alone and 1 with 0.19 % of the
        window (0.14 % and 0.22 % on each; the navigator drifted 0.14 % and 0.29 % of the
        distance at most): 0.2 %, 22 m on an 11 km window (BENCHMARKS.md, issue 4).
    reference_sigma_z_m : float
        Vertical σ of the reference DEM over a window, metres (its track offsets and datum,
        which the match's own height σ, about 1 m, does not hold); added in quadrature to the
        height σ of a fix. MOLA's gridded heights are good to about 1 m absolute over flat
        ground and worse between its tracks over relief; the simulator's MOLA-like product
        has 3 m cell noise and 5 m RMS offsets per 3 km track band, and a window may lie
        mostly in one band: 5 m. On those flights the fixes' heights erred by 5.2 m RMS and
        their mean ``(e/σ)²`` was 0.96 (10 m gives about 0.3).
    fix_search_sigmas, fix_search_min_m : float
        The search of a fix is centred on the shift the fusion predicts (the fused minus the
        real-time position of the window's middle frame) with a radius of
        ``fix_search_sigmas`` times the fused horizontal σ there, at least
        ``fix_search_min_m`` and at most ``locate.search_radius_m``. 3 km is some 14 times
        the largest fused error measured on the default and cratered-plain flights (208 m;
        the fusion's σ leaves out part of the chain's walk, hence the floor). A smaller
        region has fewer chance peaks: of 200 cratered-plain strips of 10 km, 95.5 % are
        fixed within half a cell over 3 km, 90 % over 5 km, 68 % over 50 km (BENCHMARKS.md).
    locate : LocateConfig, optional
        Largest search radius and refusal rule of the fixes.
    fusion : FusionConfig, optional
        Noise models of the fusion; its prior on the first pose should say how well the
        mission knows ``initial_pose``.
    science_model : RichnessModel, optional
        The richness rule bases; with them (and a DEM) each frame's science is assessed.
    processor_slowdown : float
        The flight computer's slowness against the machine the loop runs on (``≥ 1``): the
        time model scales measured costs by it.
    bits : int
        Significant bits of the frames' samples (the image texture level normalises by it).
    """

    overlap: float
    nominal_speed_mps: float
    initial_height_m: float
    min_cycle_s: float = 1.0
    max_cycle_s: float = 600.0
    initial_pose: Pose | None = None
    seed: int = 0
    dem_cell_m: float | None = None
    map_crs: CRS | None = None
    map_spill_dir: Path | None = None
    pyramid_levels: int = 4
    altimeter: AltimeterModel = field(default_factory=AltimeterModel)
    dem_lag: int = 2
    reference_dem: Dem | None = None
    fix_track_m: float = 12_000.0
    fix_drift_frac: float = 0.002
    reference_sigma_z_m: float = 5.0
    fix_search_sigmas: float = 5.0
    fix_search_min_m: float = 3_000.0
    locate: LocateConfig | None = None
    fusion: FusionConfig | None = None
    science_model: RichnessModel | None = None
    processor_slowdown: float = 1.0
    bits: int = 12

    def __post_init__(self) -> None:
        check.in_range("overlap", self.overlap, 0, 1, high_open=True)
        check.positive("nominal_speed_mps", self.nominal_speed_mps, allow_inf=True)
        check.positive("initial_height_m", self.initial_height_m, allow_inf=True)
        if not 0 < self.min_cycle_s <= self.max_cycle_s:
            raise InputError(
                f"need 0 < min_cycle_s <= max_cycle_s, got {self.min_cycle_s}, {self.max_cycle_s}"
            )
        if self.dem_cell_m is not None:
            check.positive("dem_cell_m", self.dem_cell_m, allow_inf=True)
            if self.initial_pose is None:
                raise InputError("a DEM (dem_cell_m) needs localisation: give initial_pose")
        if not 0 <= self.dem_lag < _NAV_WINDOW:
            raise InputError(f"dem_lag must be in 0..{_NAV_WINDOW - 1}, got {self.dem_lag}")
        if self.reference_dem is not None and self.dem_cell_m is None:
            raise InputError("absolute fixes (reference_dem) need the DEM mosaic: give dem_cell_m")
        check.positive("fix_track_m", self.fix_track_m, allow_inf=True)
        if not (self.fix_search_sigmas > 0 and self.fix_search_min_m > 0):
            raise InputError(
                "fix_search_sigmas and fix_search_min_m must be positive, got "
                f"{self.fix_search_sigmas} and {self.fix_search_min_m}"
            )
        for name in ("fix_drift_frac", "reference_sigma_z_m"):
            check.non_negative(name, getattr(self, name))
        if not 1 <= self.pyramid_levels <= 8:
            raise InputError(f"pyramid_levels must be in 1..8, got {self.pyramid_levels}")
        if not (math.isfinite(self.processor_slowdown) and self.processor_slowdown >= 1.0):
            raise InputError(f"processor_slowdown must be >= 1, got {self.processor_slowdown}")
        if not 1 <= self.bits <= 16:
            raise InputError(f"bits must be in 1..16, got {self.bits}")
        if self.science_model is not None and self.dem_cell_m is None:
            raise InputError("the science assessment (science_model) needs the DEM: dem_cell_m")


@dataclass(frozen=True, eq=False, kw_only=True)
class AbsoluteFix:
    """One absolute-fix attempt: the mosaic over the last ``fix_track_m`` of track matched on
    the reference DEM.

    Attributes
    ----------
    frame : int
        The frame the fix is given to (the middle of the window's frames).
    result : LocateResult
        The match (``found``, or refused with its ``reason``).
    xy_m : tuple of float or None
        The fixed position of ``frame``: its real-time navigation position plus
        ``predicted_m`` plus the match's ``result.shift_m``; ``None`` when refused.
    bounds : tuple of float
        The mosaic window matched (x0, y0, x1, y1), metres.
    frames : tuple of int
        First and last frame of the window (the first is the last of the window before).
    window_m : float
        The window's track length (the real-time navigation's), metres.
    covariance_xy_m2 : ndarray of shape (2, 2) or None
        Covariance of ``xy_m`` as given to the fusion: the match's plus, per axis,
        ``(fix_drift_frac * window_m)²``.
    alt_m : float or None
        The fixed altitude of ``frame``: its real-time navigation altitude plus the match's
        height offset (reference minus mosaic, carried from the window's centre to the frame
        by the fitted tilt); the mosaic's heights come from the estimated poses, so the
        offset is the correction of their altitude. ``None`` when refused or without a height.
    sigma_z_m : float or None
        σ of ``alt_m`` given to the fusion: the offset's σ and ``reference_sigma_z_m`` in
        quadrature.
    predicted_m : tuple of float
        The shift the fusion predicted, on which the search was centred (``result.shift_m``
        is the correction beyond it).
    search_radius_m : float
        The search's radius about the predicted shift.
    """

    frame: int
    result: LocateResult
    xy_m: tuple[float, float] | None
    bounds: tuple[float, float, float, float]
    frames: tuple[int, int]
    window_m: float
    covariance_xy_m2: NDArray[np.float64] | None = None
    alt_m: float | None = None
    sigma_z_m: float | None = None
    predicted_m: tuple[float, float] = (0.0, 0.0)
    search_radius_m: float = math.nan

    def position_fix(self) -> PositionFix | None:
        """The fix as the fusion takes it (``None`` when refused)."""
        if self.xy_m is None or self.covariance_xy_m2 is None:
            return None
        c = self.covariance_xy_m2
        cov = ((float(c[0, 0]), float(c[0, 1])), (float(c[1, 0]), float(c[1, 1])))
        return PositionFix(self.xy_m, cov, self.alt_m, self.sigma_z_m)


class _FixWindow:
    """The real-time track since the last fix attempt, cut into abutting windows.

    Each localised frame adds its position; once the track spans ``track_m``, :meth:`add`
    returns the window's frames whose stereo pairs are in the mosaic (all but the last
    ``lag``). Those ``lag`` frames and the last frame of the window stay, with the track
    they span, to open the next window: no frame falls between two windows.
    """

    def __init__(self, track_m: float, lag: int) -> None:
        self.track_m = track_m
        self.lag = lag
        #: (frame, real-time camera position (3,), track length from the window's start).
        self.entries: list[tuple[int, NDArray[np.float64], float]] = []

    @property
    def length_m(self) -> float:
        """Track length of the entries held, metres."""
        return self.entries[-1][2] if self.entries else 0.0

    def add(
        self, index: int, p_m: NDArray[np.float64]
    ) -> list[tuple[int, NDArray[np.float64], float]] | None:
        """Add a frame; the window's frames in the mosaic once it spans ``track_m``."""
        s = 0.0
        if self.entries:
            s = self.length_m + float(np.hypot(*(p_m[:2] - self.entries[-1][1][:2])))
        self.entries.append((index, p_m, s))
        if s < self.track_m:
            return None
        window = self.entries[: max(len(self.entries) - self.lag, 1)]
        kept = self.entries[len(window) - 1 :]
        s0 = kept[0][2]
        self.entries = [(i, p, d - s0) for i, p, d in kept]
        return window


@dataclass(frozen=True)
class FrameResult:
    """What the loop made of one frame.

    ``height_m`` is the altimeter height the trigger used (the last valid one when this
    frame's reading dropped out); ``nav`` is the navigator's answer (``None`` when the loop
    runs without localisation); ``dem`` what the stereo pair built in this step gave the
    mosaic (``None`` without one; the pair ends ``dem_lag`` localised frames before this
    one); ``pyramid`` the frame's image pyramid, full resolution first, handed on for
    storage; ``timings_s`` the time of each stage (``pyramid_s``, ``navigation_s``,
    ``stereo_s``, ``grid_s``, ``mosaic_s``, ``fix_s``, ``science_s``); ``fused`` the fused
    estimate (with a reference DEM) and ``fix`` the absolute-fix attempt made in this step,
    if any.
    ``science`` holds the science assessments made in this step (of earlier frames, whose
    DEM tiles are complete; a frame pushed out of the queue unassessed too), ``onboard_s`` the
    step's time on the flight computer (wall time × the processor's slowdown) and ``overran``
    whether that exceeded ``cycle_s``.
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
    fused: FusedPose | None = None
    fix: AbsoluteFix | None = None
    science: tuple[Assessment, ...] = ()
    onboard_s: float = 0.0
    overran: bool = False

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
        self.fusion = None
        if config.reference_dem is not None and config.initial_pose is not None:
            # The altimeter's ranges against the reference's heights join the graph too.
            ground = (
                None
                if config.map_crs is None
                else reference_ground(config.reference_dem, config.map_crs)
            )
            self.fusion = PoseFusion(
                config.initial_pose, config.fusion, ground, config.altimeter.axis_cam
            )
        #: Real-time navigation track since the last fix attempt.
        self._window = _FixWindow(config.fix_track_m, config.dem_lag)
        #: The fixes' match settings; each search sets its own radius (at most this one's).
        self._locate = config.locate or LocateConfig()
        self.science = None
        if config.science_model is not None and self.dem is not None:
            self.science = ScienceStage(
                camera,
                config.science_model,
                TimeModel(LEVELS, PRIORS_S, slowdown=config.processor_slowdown),
                config.bits,
                footprint_cells=nominal_footprint_cells(
                    camera, config.initial_height_m, self.dem.cell_m
                ),
            )

    def cycle_s(self, frame: Frame) -> float:
        """The time from ``frame`` to the next trigger, from its altimeter reading alone.

        The trigger rule needs nothing of the frame's processing, so the camera can be
        triggered (and the next frame taken) while :meth:`step` still works on this one.
        A drop-out keeps the last valid height.

        Raises
        ------
        SensorError
            If the frame is malformed (see :func:`ilp.onboard.sensors.check_frame`).
        """
        check_frame(frame)
        height = self._height_m if frame.altimeter_range_m is None else frame.altimeter_range_m
        cfg = self.config
        cycle = self.camera.cycle_time_s(height, cfg.nominal_speed_mps, cfg.overlap)
        return min(max(cycle, cfg.min_cycle_s), cfg.max_cycle_s)

    def step(self, frame: Frame) -> FrameResult:
        """Process one frame and say when to take the next.

        Raises
        ------
        SensorError
            If the frame is malformed (see :func:`ilp.onboard.sensors.check_frame`).
        """
        check_frame(frame)
        clock = Stopwatch().start()
        timings: dict[str, float] = {}
        with Stopwatch(timings, "pyramid_s"):
            pyramid = self._pyramid(frame)
        nav: NavStep | None = None
        if self.navigator is not None:
            with Stopwatch(timings, "navigation_s"):
                nav = self.navigator.step(frame)
        pair = None if nav is None else self._dem(frame, nav)
        if pair is not None:
            timings |= pair.timings_s
        fused: FusedPose | None = None
        fix: AbsoluteFix | None = None
        if self.fusion is not None and nav is not None:
            with Stopwatch(timings, "fix_s"):
                fused, fix = self._fix(frame, nav)
        cycle = self.cycle_s(frame)
        if frame.altimeter_range_m is not None:
            self._height_m = frame.altimeter_range_m
        slowdown = self.config.processor_slowdown
        science: list[Assessment] = []
        if (
            self.science is not None
            and self.dem is not None
            and nav is not None
            and nav.pose is not None
        ):
            with Stopwatch(timings, "science_s"):
                science = self._science(
                    frame, nav.pose, pair, lambda: cycle - slowdown * clock.elapsed_s
                )
        onboard = slowdown * clock.elapsed_s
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
            fused=fused,
            fix=fix,
            science=tuple(science),
            onboard_s=onboard,
            overran=onboard > cycle,
        )

    # The stages of :meth:`step`, each named as its time in ``FrameResult.timings_s``.

    def _pyramid(self, frame: Frame) -> tuple[NDArray[np.uint16], ...]:
        """``pyramid_s``: the frame's image pyramid."""
        return tuple(image_pyramid(frame.image, self.config.pyramid_levels))

    def _dem(self, frame: Frame, nav: NavStep) -> PairDem | None:
        """``stereo_s``, ``grid_s``, ``mosaic_s`` (the builder's own times): the stereo pair
        this frame completes, gridded into the mosaic; ``None`` without a DEM or a pair."""
        if self.dem is None:
            return None
        return self.dem.step(
            frame,
            nav.pose,
            restart=nav.method == "predicted",
            matches=nav.matches,
            matches_from=nav.reference_index,
            adjusted=self.navigator.poses if self.navigator is not None else None,
        )

    def _fix(self, frame: Frame, nav: NavStep) -> tuple[FusedPose | None, AbsoluteFix | None]:
        """``fix_s``: the frame into the fusion, and an absolute fix when one is due."""
        assert self.fusion is not None
        fused = self.fusion.add_frame(
            frame.index, nav.pose, nav.method == "predicted", range_m=frame.altimeter_range_m
        )
        fix = self._try_fix(nav)
        measured = None if fix is None else fix.position_fix()
        if fix is not None and measured is not None:
            fused = self.fusion.add_fix(fix.frame, measured)
        return fused, fix

    def _science(
        self, frame: Frame, pose: Pose, pair: PairDem | None, time_left: Callable[[], float]
    ) -> list[Assessment]:
        """``science_s``: the frame into the assessment queue, and the assessments the time
        left in the cycle allows."""
        if self.science is None or self.dem is None:
            return []
        science: list[Assessment] = []
        ground_z = float(pose.p_cam_in_world[2]) - self._height_m
        pushed = self.science.add(frame.index, frame.image, pose, ground_z)
        if pushed is not None:
            science.append(pushed)
        if pair is not None:
            self.science.pair_in(pair.reference_index, pair.index)
        science += self.science.run(self.dem.mosaic.window, time_left)
        return science

    def _try_fix(self, nav: NavStep) -> AbsoluteFix | None:
        """Match the mosaic over the last ``fix_track_m`` of track, once that much is flown."""
        cfg, reference = self.config, self.config.reference_dem
        if nav.pose is None or self.dem is None or reference is None:
            return None
        p = np.asarray(nav.pose.p_cam_in_world, dtype=np.float64)
        frames = self._window.add(nav.index, p)
        if frames is None:
            return None
        pts = np.array([q for _, q, _ in frames])
        half = 0.5 * max(self.camera.footprint_m(self._height_m))
        bounds = (
            float(pts[:, 0].min() - half),
            float(pts[:, 1].min() - half),
            float(pts[:, 0].max() + half),
            float(pts[:, 1].max() + half),
        )
        middle, p_mid, _ = frames[len(frames) // 2]
        span = (frames[0][0], frames[-1][0])
        window_m = frames[-1][2]
        predicted, radius = self._search_region(middle, p_mid)
        search = replace(self._locate, search_radius_m=radius)
        try:
            mosaic = self.dem.mosaic.window(bounds)
            moved = Dem(
                mosaic.array,
                Affine.translation(*predicted) @ mosaic.transform,
                mosaic.crs,
                mosaic.nodata,
            )
            result = locate(moved, reference, search)
        except InputError as exc:
            result = LocateResult.refused(str(exc))
        if not result.found:
            return AbsoluteFix(
                frame=middle,
                result=result,
                xy_m=None,
                bounds=bounds,
                frames=span,
                window_m=window_m,
                predicted_m=predicted,
                search_radius_m=radius,
            )
        fixed = (
            float(p_mid[0] + predicted[0] + result.shift_m[0]),
            float(p_mid[1] + predicted[1] + result.shift_m[1]),
        )
        drift_var = (cfg.fix_drift_frac * window_m) ** 2
        cov = np.asarray(result.covariance_m2, dtype=np.float64) + drift_var * np.eye(2)
        alt = sigma_z = None
        if math.isfinite(result.height_offset_m) and math.isfinite(result.height_sigma_m):
            # The offset is at the centre of the match's grid (the mosaic's cells in the
            # bounds: the bounds' centre to within a cell); the fitted tilt (mosaic minus
            # reference slopes) carries it to the frame.
            centre = np.array([bounds[0] + bounds[2], bounds[1] + bounds[3]]) / 2.0
            offset = result.height_offset_m - float(np.dot(result.tilt, p_mid[:2] - centre))
            alt = float(p_mid[2] + offset)
            sigma_z = math.hypot(result.height_sigma_m, cfg.reference_sigma_z_m)
            if not sigma_z > 0.0:
                alt = sigma_z = None
        return AbsoluteFix(
            frame=middle,
            result=result,
            xy_m=fixed,
            bounds=bounds,
            frames=span,
            window_m=window_m,
            covariance_xy_m2=cov,
            alt_m=alt,
            sigma_z_m=sigma_z,
            predicted_m=predicted,
            search_radius_m=radius,
        )

    def _search_region(
        self, frame: int, p_rt: NDArray[np.float64]
    ) -> tuple[tuple[float, float], float]:
        """The shift the fusion predicts for a frame (fused minus real-time position) and
        the search radius about it."""
        cfg = self.config
        largest = self._locate.search_radius_m
        if self.fusion is None:
            return (0.0, 0.0), largest
        try:
            est = self.fusion.estimate(frame)
        except InputError:
            return (0.0, 0.0), largest
        d = est.pose.p_cam_in_world[:2] - p_rt[:2]
        sigma = float(np.hypot(*est.sigma_position_m[:2]))
        radius = min(max(cfg.fix_search_sigmas * sigma, cfg.fix_search_min_m), largest)
        return (float(d[0]), float(d[1])), radius

    def finish(self) -> list[PairDem]:
        """Build the stereo pairs still waiting for their adjustment (the flight's last
        ``dem_lag`` frames), with the navigator's last poses."""
        if self.dem is None:
            return []
        return self.dem.finish(self.navigator.poses if self.navigator is not None else None)

    def finish_science(self) -> list[Assessment]:
        """Assess every frame still waiting, at every level (after :meth:`finish`: the flight
        is over, so there is no cycle to fit)."""
        if self.science is None or self.dem is None:
            return []
        return self.science.flush(self.dem.mosaic.window)
