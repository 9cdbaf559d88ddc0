"""A simulated flight end to end: the world, its sensors, the on-board loop and the run record.

:func:`fly` is what ``ilp fly`` runs. It writes the run folder (layout and ``summary.json``
schema in docs/run-folder.md):

- ``summary.json``: what the run was and what it measured;
- ``trajectory.csv``: truth and estimate per frame (estimate columns empty until
  localisation exists);
- ``frames/frame_NNNNN.png``: the raw 16-bit frames, ``frames/lK/frame_NNNNN.png`` their
  pyramid levels (1/2, 1/4, 1/8), and ``frames/camera.yaml`` (ROS camera_info) with the
  calibration they were taken with;
- ``footprints.json``: each frame's ground footprint;
- ``dem.tif``, ``dem_sigma.tif``, ``dem_valid.tif``, ``ortho.tif``: the on-board DEM and
  ortho mosaics; ``dem_pairs.csv``: each stereo pair's contribution and its error;
- ``truth/overview_dem.tif``: the true terrain under the track (for the report and evaluation);
  ``truth/dem_error.tif``: the on-board DEM minus the truth;
- ``reference/mola.tif``, ``reference/hrsc.tif``: the orbital reference DEMs.

The rows of ``trajectory.csv`` are made by :mod:`ilp.sim.trajectory`, the files written by
:mod:`ilp.sim.run_folder` and ``summary.json`` by :mod:`ilp.sim.summary`; the names those
export that callers of the flight use (the products levels, :func:`prune_run_folder`, the
schemas) are importable from here too.
"""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable
from concurrent.futures import Future
from contextlib import ExitStack
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import rasterio
from numpy.typing import NDArray
from rasterio.windows import Window

from ilp.camera import write_ros_camera_info
from ilp.dem import Dem
from ilp.errors import InputError
from ilp.mars import FlightFrame
from ilp.messages import Broadcast, CameraPose, Fault, Feed, Publisher, TruthPose
from ilp.onboard.control import FlightControl
from ilp.onboard.guidance import VelocityCommand
from ilp.onboard.mapping.builder import PairDem
from ilp.onboard.nav.bundle import AltimeterModel
from ilp.onboard.nav.fusion import FusionConfig
from ilp.onboard.nav.pose import Pose
from ilp.onboard.pipeline import Pipeline, PipelineConfig
from ilp.onboard.science.assess import Assessment, RichnessModel
from ilp.onboard.telemetry import finish_telemetry, frame_telemetry
from ilp.record import FlightRecorder
from ilp.scenario import Scenario
from ilp.sim.concurrent import SimulatorThread
from ilp.sim.evaluate import Placement, footprint_completeness, mosaic_error, tile_error
from ilp.sim.raycast import cast_rays
from ilp.sim.reference import make_reference
from ilp.sim.relay import FlightDownlink
from ilp.sim.run_folder import (
    MINIMAL_PRODUCTS,
    PRODUCT_LEVELS,
    ProductLevel,
    check_products_level,
    prune_run_folder,
    write_dem_pairs,
    write_footprints,
    write_overview,
    write_pair_tiles,
    write_pyramid,
    write_references,
    write_science,
    write_trajectory,
)
from ilp.sim.sensors import Acquisition, SimSensors, altimeter_axis_cam
from ilp.sim.summary import (
    SUMMARY_SCHEMA,
    SUMMARY_SCHEMA_VERSION,
    run_summary,
    science_summary,
    stats,
    write_summary,
)
from ilp.sim.survey import (
    RouteFlight,
    estimate_xyz,
    fly_commands,
    route_guidance,
    route_report,
    terrain_bounds,
)
from ilp.sim.terrain import make_terrain
from ilp.sim.trajectory import TRAJECTORY_COLUMNS, TrajectoryRow
from ilp.sim.uplinks import apply_uplink
from ilp.sim.world import Drift, World
from ilp.streams import stream
from ilp.timing import Stopwatch, timed

__all__ = [
    "MINIMAL_PRODUCTS",
    "PRODUCT_LEVELS",
    "SUMMARY_SCHEMA",
    "SUMMARY_SCHEMA_VERSION",
    "TRAJECTORY_COLUMNS",
    "FlightResult",
    "ProductLevel",
    "fly",
    "prune_run_folder",
]

#: Per-stage timings of the on-board loop (FrameResult.timings_s), summed over the flight.
_ONBOARD_STAGES = (
    "pyramid_s", "navigation_s", "stereo_s", "grid_s", "mosaic_s", "fix_s", "science_s",
)  # fmt: skip


@dataclass
class FlightResult:
    """What :func:`fly` returns: the run folder, its summary and its trajectory rows."""

    out_dir: Path
    summary: dict[str, Any]
    rows: list[TrajectoryRow] = field(default_factory=list)


def _footprint(acq: Acquisition, world: World, n_side: int = 8) -> NDArray[np.float64]:
    """Ground polygon (N, 2) of a frame: the image border's rays cast onto the truth terrain."""
    cam = world.true_camera
    s = np.linspace(0.0, 1.0, n_side, endpoint=False)
    w, h = cam.width - 0.5, cam.height - 0.5
    border = np.concatenate(
        [
            np.column_stack([-0.5 + s * (w + 0.5), np.full(n_side, -0.5)]),
            np.column_stack([np.full(n_side, w), -0.5 + s * (h + 0.5)]),
            np.column_stack([w - s * (w + 0.5), np.full(n_side, h)]),
            np.column_stack([np.full(n_side, -0.5), h - s * (h + 0.5)]),
        ]
    )
    d = cam.rays(border) @ acq.truth.R_world_from_cam.T
    origins = np.repeat(acq.truth.p_cam_in_world[None, :], len(d), axis=0)
    dist = cast_rays(acq.surface, origins, d)
    # A border ray that leaves the window (it should not) falls back to the flat-ground cut.
    flat = (acq.truth.ground_height_m - origins[:, 2]) / d[:, 2]
    dist = np.where(np.isfinite(dist), dist, flat)
    return np.asarray(origins[:, :2] + dist[:, None] * d[:, :2])


def _coverage(polygons: list[NDArray[np.float64]], cell_m: float) -> tuple[float, list[float]]:
    """Area covered by the union of footprints (m²) and each frame's forward overlap."""
    if not polygons:
        return 0.0, []
    pts = np.concatenate(polygons)
    lo = pts.min(axis=0) - cell_m
    shape = np.ceil((pts.max(axis=0) + cell_m - lo) / cell_m).astype(int)[::-1]
    union = np.zeros(shape, np.uint8)
    overlaps: list[float] = []
    prev: NDArray[np.uint8] | None = None
    for poly in polygons:
        mask = np.zeros(shape, np.uint8)
        px = np.round((poly - lo) / cell_m * 16).astype(np.int32)
        cv2.fillPoly(mask, [px], 1, lineType=cv2.LINE_8, shift=4)
        if prev is not None:
            inter = float(np.count_nonzero(mask & prev))
            overlaps.append(inter / max(float(np.count_nonzero(mask)), 1.0))
        union |= mask
        prev = mask
    return float(np.count_nonzero(union)) * cell_m * cell_m, overlaps


def _pair_guess(pair: PairDem, rows: list[TrajectoryRow]) -> tuple[float, float]:
    """Where the truth is expected relative to a pair's tile: true minus estimated position
    of its reference frame."""
    ref = next(r for r in reversed(rows) if r.frame == pair.reference_index)
    guess = ref.nav_error_xy_m()
    assert guess is not None  # a pair is made of localised frames
    return guess


def _pair_record(pair: PairDem, guess: tuple[float, float], world: World) -> dict[str, Any]:
    """One stereo pair's record (a row of dem_pairs.csv), with its error against the truth."""
    row: dict[str, Any] = {
        "reference_frame": pair.reference_index,
        "frame": pair.index,
        "points": pair.points,
        "matched_fraction": pair.matched_fraction,
        "geometry": pair.geometry,
        "skipped": pair.reason,
    }
    if pair.tile is None:
        return row
    err = tile_error(pair.tile.dem, pair.tile.valid & ~pair.tile.filled, world.terrain, guess)
    if err is not None:
        row |= {
            "cells": err.cells,
            "rmse_m": err.rmse_m,
            "bias_m": err.bias_m,
            "rmse_coregistered_m": err.rmse_coregistered_m,
            "shift_x_m": err.shift_m[0],
            "shift_y_m": err.shift_m[1],
            "shift_z_m": err.shift_m[2],
        }
    return row


def _truth_products(
    pipeline: Pipeline,
    mosaic: dict[str, Path] | None,
    world: World,
    out: Path,
    rows: list[TrajectoryRow],
    polygons: list[NDArray[np.float64]],
    pairs: list[dict[str, Any]],
) -> tuple[dict[str, str], dict[str, Any], dict[str, float]]:
    """The truth's products after the frames on the simulator's thread: the DEM mosaic's
    error and the DEM part of the summary, and the truth overview. Returns the products
    written, the DEM record and the time each took (``dem_error_s``, ``overview_s``)."""
    seconds: dict[str, float] = {}
    with Stopwatch(seconds, "dem_error_s"):
        # The frames are done: free the tile cache before the products synthesise large areas.
        world.terrain.clear_cache()
        dem = _dem_record(pipeline, mosaic, world, out, rows, polygons, pairs)
        world.terrain.clear_cache()
    with Stopwatch(seconds, "overview_s"):
        products = write_overview(world, out, rows, polygons) | dem.pop("products")
    return products, dem, seconds


def _dem_record(
    pipeline: Pipeline,
    paths: dict[str, Path] | None,
    world: World,
    out: Path,
    rows: list[TrajectoryRow],
    polygons: list[NDArray[np.float64]],
    pairs: list[dict[str, Any]],
) -> dict[str, Any]:
    """The error raster of the on-board mosaics (``paths``: the files the mosaic wrote, or
    ``None`` without a pair), and the DEM part of the summary."""
    builder = pipeline.dem
    gsd = world.camera.gsd_m(world.scenario.balloon.float_height_m)
    record: dict[str, Any] = {"available": False, "products": {}, "gsd_m": gsd}
    if builder is None or paths is None:
        record["reason"] = "no stereo pair was localised"
        return record
    record["products"] = {
        "dem": "dem.tif",
        "dem_sigma": "dem_sigma.tif",
        "dem_valid": "dem_valid.tif",
        "ortho": "ortho.tif",
        "dem_pairs": "dem_pairs.csv",
    }
    with rasterio.open(paths["dem"]) as src:
        profile = src.profile
        valid = rasterio.open(paths["valid"]).read(1)
    error_path = out / "truth" / "dem_error.tif"
    error_path.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.open(error_path, "w", **profile) as dst:

        def write(chunk: Dem, err: NDArray[np.float32]) -> None:
            col = round((chunk.transform.c - profile["transform"].c) / builder.cell_m)
            row = round((profile["transform"].f - chunk.transform.f) / builder.cell_m)
            dst.write(err, 1, window=Window(col, row, err.shape[1], err.shape[0]))

        located = [r for r in rows if r.est_x_m is not None]
        est_xy = np.array([[r.est_x_m, r.est_y_m] for r in located])
        nav_err = np.array([r.nav_error_xy_m() for r in located])

        def guess(x: float, y: float) -> tuple[float, float]:
            i = int(np.argmin(np.hypot(est_xy[:, 0] - x, est_xy[:, 1] - y)))
            return float(nav_err[i, 0]), float(nav_err[i, 1])

        mosaic = mosaic_error(builder.mosaic.chunks(), world.terrain, write, guess)
    record["products"]["dem_error"] = "truth/dem_error.tif"
    # Each footprint where the navigator put the frame: the DEM is in the estimated frame.
    measured, anyvalid = [], []
    localised = {r["frame"] for r in pairs if r.get("cells")} | {
        r["reference_frame"] for r in pairs if r.get("cells")
    }
    for r, poly in zip(rows, polygons, strict=True):
        if r.frame in localised and r.est_x_m is not None:
            place = Placement.of(r.as_dict())
            m, a = footprint_completeness(place(poly), valid, profile["transform"])
            measured.append(m)
            anyvalid.append(a)
    # The first and last frames of a run are covered by one pair only.
    inner = measured[1:-1] if len(measured) > 2 else measured
    pair_rmse = [p["rmse_coregistered_m"] for p in pairs if p.get("rmse_coregistered_m")]
    pair_abs = [p["rmse_m"] for p in pairs if p.get("rmse_m")]
    record |= {
        "available": True,
        "cell_m": builder.cell_m,
        "pairs": builder.pairs,
        "pairs_skipped": len(builder.skipped),
        "area_km2": float(np.count_nonzero(valid)) * builder.cell_m**2 / 1e6,
        "mosaic": mosaic,
        "pair_rmse_coregistered_m": stats(pair_rmse),
        "pair_rmse_coregistered_gsd_max": (max(pair_rmse) / gsd) if pair_rmse else None,
        "pair_rmse_absolute_m": stats(pair_abs),
        "footprint_measured_fraction": {
            "min_inner": min(inner) if inner else None,
            "median": float(np.median(measured)) if measured else None,
            "frames": len(measured),
        },
        "footprint_valid_fraction_median": float(np.median(anyvalid)) if anyvalid else None,
        "truth_comparison": (
            "absolute: on-board DEM minus truth at the same coordinates (includes the "
            "navigation drift); co-registered: after the best shift and tilt per pair "
            "(Nuth & Kääb 2011)"
        ),
    }
    return record


@dataclass(frozen=True)
class _Shot:
    """What the simulator made at one trigger: the frame with its truth (``acq`` is ``None``
    once the flight's duration is over), the frame's ground footprint and the balloon's
    drift then, and how long moving the world there took."""

    acq: Acquisition | None
    polygon: NDArray[np.float64] | None
    drift: Drift
    dynamics_s: float
    #: Flying a route: the true (t, x, y) at each guidance command before the frame.
    track: tuple[tuple[float, float, float], ...] = ()


def _shoot(world: World, sensors: SimSensors, t_s: float) -> _Shot:
    """Move the world to ``t_s`` and take a frame (on the simulator's thread)."""
    with Stopwatch() as dynamics:
        sensors.wait_until(t_s)
    frame = sensors.read()
    acq = sensors.last if frame is not None else None
    polygon = _footprint(acq, world) if acq is not None else None
    return _Shot(acq, polygon, world.drift(), dynamics.elapsed_s)


def _shoot_on_route(
    world: World, sensors: SimSensors, commands: list[VelocityCommand], t_s: float
) -> _Shot:
    """Fly the guidance's commands up to ``t_s``, then take a frame (simulator's thread)."""
    with Stopwatch() as dynamics:
        track = fly_commands(world, sensors, commands)
    shot = _shoot(world, sensors, t_s)
    return dataclasses.replace(
        shot, dynamics_s=shot.dynamics_s + dynamics.elapsed_s, track=tuple(track)
    )


def fly(
    scenario: Scenario,
    out_dir: str | Path,
    scenario_file: str | None = None,
    progress: Callable[[int, int | None, dict[str, Any]], None] | None = None,
    status: Callable[[str], None] | None = None,
    concurrent: bool = True,
    products: ProductLevel = "standard",
    stage: Callable[[str, int, int | None], None] | None = None,
    publish: Publisher | None = None,
    control: FlightControl | None = None,
) -> FlightResult:
    """Fly a scenario in the simulator and write its run folder.

    The simulator (world, camera, truth comparisons, the truth products) runs on its own
    thread beside the flight software (:class:`~ilp.sim.concurrent.SimulatorThread`): the
    next frame is taken while the flight software works on this one, and the products of the
    truth are written while the relay passes after the flight are flown. The same seed gives
    the same run folder either way.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario (``frames`` or ``duration_s`` sets the length).
    out_dir : str or Path
        The run folder; created if needed. A run already in it is replaced (its frames are
        removed first).
    scenario_file : str, optional
        Where the scenario came from, for the record.
    progress : callable, optional
        Called after each frame with (frames done, frames planned or None, the frame's row
        as a mapping, :meth:`~ilp.sim.trajectory.TrajectoryRow.as_dict`).
    status : callable, optional
        Called with a line of news now and then (a relay pass flown, memory pressure).
    concurrent : bool
        Run the simulator beside the flight software (the default), or both on this thread
        one after the other.
    products : {"minimal", "standard", "full"}
        What the run folder keeps (docs/run-folder.md): ``full`` adds each stereo pair's DEM
        and ortho tiles (``pairs/``); ``minimal`` is :func:`prune_run_folder`'s to apply
        after the report.
    stage : callable, optional
        Called with (stage, done, total or None) as the stages after the frames go:
        ``"mosaic"``, ``"passes"`` (the relay passes after the last frame, counted),
        ``"products"`` (the truth's products still being written).
    publish : Publisher, optional
        Also takes every message of the flight as it is published (a live feed); the run
        folder's ``flight.mcap`` records them all the same (docs/messages.md).
    control : FlightControl, optional
        The commands from the ground (start, pause, stop, the uplinks), taken between two
        frames (:func:`apply_uplink` applies the uplinks). In the simulator a pause holds
        the simulation itself: its flight time does not move while held.

    Returns
    -------
    FlightResult
        The run folder and its summary (also written as ``summary.json``).
    """
    with SimulatorThread(concurrent) as sim, ExitStack() as stack:
        check_products_level(products)
        news = _News(progress, status, stage)
        outlet = (stack, publish, control)
        return _fly(scenario, Path(out_dir), scenario_file, news, sim, products, outlet)


@dataclass(frozen=True)
class _News:
    """The callbacks a flight reports its progress to (any may be ``None``)."""

    progress: Callable[[int, int | None, dict[str, Any]], None] | None
    status: Callable[[str], None] | None
    stage: Callable[[str, int, int | None], None] | None

    def at(self, name: str, done: int = 0, total: int | None = None) -> None:
        if self.stage is not None:
            self.stage(name, done, total)


def _fly(
    scenario: Scenario,
    out: Path,
    scenario_file: str | None,
    news: _News,
    sim: SimulatorThread,
    products_level: ProductLevel,
    outlet: tuple[ExitStack, Publisher | None, FlightControl | None],
) -> FlightResult:
    clock = Stopwatch().start()
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: the run folder is a file, not a folder")
    frames_dir = out / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)
    # A rerun replaces the run: frames of an earlier, longer run must not linger.
    for stale in frames_dir.glob("**/frame_*.png"):
        stale.unlink()
    spill = out / "work" / "mosaic"
    shutil.rmtree(spill, ignore_errors=True)
    shutil.rmtree(out / "pairs", ignore_errors=True)
    timings = {"setup_s": 0.0, "dynamics_s": 0.0, "terrain_s": 0.0, "prepare_s": 0.0}
    timings["render_s"] = 0.0
    timings |= {"onboard_s": 0.0, **dict.fromkeys(_ONBOARD_STAGES, 0.0)}
    timings |= {"dem_truth_s": 0.0, "io_s": 0.0, "products_s": 0.0, "wait_s": 0.0}
    timings["telemetry_s"] = 0.0

    world = World(scenario)
    # The flight's messages: the gondola's, the ground receiver's and the simulator's (truth),
    # each sender numbering its own, all into the flight record (and the live feed, if any).
    stack, live, control = outlet
    recorder = stack.enter_context(
        FlightRecorder(
            out / "flight.mcap",
            world.utc(0.0),
            metadata={"scenario": scenario.name, "seed": str(scenario.seed)},
        )
    )
    to = recorder if live is None else Broadcast(recorder, live)
    gondola, ground, simulator = Feed(to), Feed(to), Feed(to)
    # This thread's own flight frame: the world's belongs to the simulator's thread.
    plane = FlightFrame(scenario.location.lat_deg, scenario.location.lon_deg)
    write_ros_camera_info(frames_dir / "camera.yaml", world.camera)
    sensors = SimSensors(world, end_s=scenario.duration_s)
    if scenario.thrusters.enabled:
        nominal_speed = float(np.hypot(*scenario.thrusters.velocity_mps))
    else:
        nominal_speed = scenario.wind.speed_mps
    # The mission knows where and how the gondola was released (the start pose) and how its
    # altimeter is calibrated (beam axis, noise).
    start = world.truth()
    release = tuple(float(v) for v in start.p_cam_in_world)
    release_xyz = (release[0], release[1], release[2])
    # A route is flown closed loop on the navigator's estimate: the trigger's nominal speed is
    # the guidance's speed limit, the speed it flies its lines at.
    route = RouteFlight(scenario, route_guidance(scenario, world.camera, release_xyz), release_xyz)
    if route.guidance is not None:
        nominal_speed = route.guidance.config.speed_mps
    drift = world.drift()
    # From here on the world is the simulator thread's: the uploaded reference and the first
    # frame are made there while this thread sets up the store and predicts the passes.
    reference_job = sim.submit(_uploaded_reference, world, start.p_cam_in_world, nominal_speed)
    pending: Future[_Shot] | None = sim.submit(_shoot, world, sensors, 0.0)
    axis = altimeter_axis_cam(scenario.altimeter)
    richness_model = RichnessModel.shipped()
    downlink = None
    if scenario.downlink.enabled:
        downlink = FlightDownlink(
            scenario,
            out,
            world.utc(0.0),
            (start.lat_deg, start.lon_deg, float(start.p_cam_in_world[2])),
            nominal_speed,
            lambda t_s: drift.position_at(t_s, plane),
            news.status,
            richness_model,
            (gondola, ground),
        )
        # The passes due at release (the first frame's are the same: it is taken at t = 0).
        downlink.passes_until(world.utc(0.0))
    onboard_mola = reference_job.result()
    config = PipelineConfig(
        overlap=scenario.camera.overlap,
        nominal_speed_mps=max(nominal_speed, 1e-3),
        initial_height_m=scenario.balloon.float_height_m,
        initial_pose=Pose(start.R_world_from_cam, start.p_cam_in_world),
        seed=int(stream(scenario.seed, "onboard").integers(2**62)),
        # Twice the nominal GSD: the matcher's 9-pixel window smooths over several GSD anyway.
        dem_cell_m=2.0 * world.camera.gsd_m(scenario.balloon.float_height_m),
        map_crs=world.frame.crs,
        map_spill_dir=spill,
        altimeter=AltimeterModel(
            axis_cam=(float(axis[0]), float(axis[1]), float(axis[2])),
            sigma_m=scenario.altimeter.range_noise_m,
            sigma_frac=scenario.altimeter.range_noise_frac,
        ),
        reference_dem=onboard_mola,
        # The simulated mission knows its release pose (the navigator starts from it).
        fusion=FusionConfig(prior_sigma_position_m=1.0, prior_sigma_attitude_deg=0.05),
        science_model=richness_model,
        processor_slowdown=scenario.processor.slowdown,
        bits=scenario.camera.bits,
    )
    pipeline = Pipeline(world.camera, config)
    footprint_half_m = 0.5 * max(world.camera.footprint_m(scenario.balloon.float_height_m))
    timings["setup_s"] = clock.elapsed_s
    timings["downlink_s"] = 0.0

    planned = scenario.frames
    rows: list[TrajectoryRow] = []
    by_frame: dict[int, TrajectoryRow] = {}
    assessments: list[tuple[Assessment, int]] = []
    #: Each step's time on the flight computer (measured, so not part of trajectory.csv).
    steps: list[dict[str, Any]] = []
    #: Each stereo pair's record, compared with the truth on the simulator's thread (and the
    #: time that took, for dem_truth_s).
    pair_jobs: list[Future[tuple[dict[str, Any], float]]] = []
    #: The frames' pyramids written by the simulator's thread (their times, for io_s).
    write_jobs: list[Future[tuple[None, float]]] = []
    polygons: list[NDArray[np.float64]] = []
    stopped = False
    while pending is not None:
        if control is not None:
            t_now = rows[-1].t_s if rows else 0.0
            apply = partial(
                apply_uplink,
                t_s=t_now,
                pipeline=pipeline,
                downlink=downlink,
                world=world,
                route=route if scenario.thrusters.enabled else None,
            )
            if not control.checkpoint(gondola, t_now, apply):
                stopped = True
                pending.result()  # the next frame, taken already: not flown
                break
        with Stopwatch(timings, "wait_s"):
            shot = pending.result()
        pending = None
        timings["dynamics_s"] += shot.dynamics_s
        drift = shot.drift
        acq = shot.acq
        if acq is None or shot.polygon is None:
            break
        frame = acq.frame
        # The trigger needs only the altimeter: the simulator takes the next frame meanwhile
        # (flying a route, once guidance has this frame's estimate).
        t_next = None
        if planned is None or len(rows) + 1 < planned:
            t_next = frame.t_s + pipeline.cycle_s(frame)
            if not route.guided:
                pending = sim.submit(_shoot, world, sensors, t_next)
        route.track.extend(shot.track)
        route.track.append((shot.drift.t_s, shot.drift.x_m, shot.drift.y_m))
        if downlink is not None:
            with Stopwatch(timings, "downlink_s"):
                downlink.passes_until(world.utc(frame.t_s))
        timings["terrain_s"] += acq.timings_s["terrain_s"]
        timings["prepare_s"] += acq.timings_s["prepare_s"]
        timings["render_s"] += acq.timings_s["render_s"]
        with Stopwatch(timings, "onboard_s"):
            result = pipeline.step(frame)
        for key, value in result.timings_s.items():
            timings[key] += value
        with Stopwatch(timings, "telemetry_s"):
            gondola.publish(frame_telemetry(result, seq=gondola.seq))
            true_pose = CameraPose.from_rotation(
                acq.truth.R_world_from_cam, acq.truth.p_cam_in_world
            )
            simulator.publish(
                TruthPose(seq=simulator.seq, t_s=frame.t_s, frame=frame.index, pose=true_pose)
            )
        write_jobs.append(sim.submit(timed, write_pyramid, frames_dir, frame.index, result.pyramid))
        polygons.append(shot.polygon)
        row = TrajectoryRow.of(acq, result, plane)
        rows.append(row)
        by_frame[row.frame] = row
        if result.dem is not None and products_level == "full":
            write_jobs.append(sim.submit(timed, write_pair_tiles, out / "pairs", result.dem))
        if result.dem is not None:
            guess = _pair_guess(result.dem, rows)
            pair_jobs.append(sim.submit(timed, _pair_record, result.dem, guess, world))
        if downlink is not None:
            with Stopwatch(timings, "downlink_s"):
                bits = scenario.camera.bits
                downlink.add_frame(row.as_dict(), frame.image, bits, footprint_half_m)
                for a in result.science:
                    downlink.set_richness(a, frame.t_s)
        for a in result.science:
            if (assessed := by_frame.get(a.frame)) is not None:
                assessed.record_assessment(a, frame.index)
            assessments.append((a, frame.index))
        steps.append(
            {
                "frame": frame.index,
                "cycle_s": result.cycle_s,
                "onboard_s": result.onboard_s,
                "science_s": result.timings_s.get("science_s", 0.0),
                "overran": result.overran,
            }
        )
        if route.guided:
            route.after_frame(frame.t_s, estimate_xyz(result))
            guidance = route.guidance
            assert guidance is not None
            if t_next is not None and not guidance.done:
                commands = guidance.schedule(frame.t_s, t_next)
                pending = sim.submit(_shoot_on_route, world, sensors, commands, t_next)
            for message in guidance.drain_faults():
                gondola.publish(
                    Fault(
                        seq=gondola.seq,
                        t_s=frame.t_s,
                        code="geofence",
                        severity="warning",
                        message=message,
                        frame=frame.index,
                    )
                )
        if news.progress is not None:
            news.progress(len(rows), planned, row.as_dict())

    if control is not None:
        control.end(gondola, rows[-1].t_s if rows else 0.0)
    if not rows:
        raise InputError(
            "the flight produced no frame: "
            + ("it was stopped before its first" if stopped else "check frames/duration_s")
        )
    last_pairs: list[PairDem] = []
    last_assessments: list[Assessment] = []
    with Stopwatch(timings, "onboard_s"):
        for pair in pipeline.finish():
            last_pairs.append(pair)
            for key, value in pair.timings_s.items():
                timings[key] += value
            if products_level == "full":
                write_jobs.append(sim.submit(timed, write_pair_tiles, out / "pairs", pair))
            pair_jobs.append(sim.submit(timed, _pair_record, pair, _pair_guess(pair, rows), world))
    with Stopwatch(timings, "science_s"):
        last = rows[-1]
        for a in pipeline.finish_science():
            last_assessments.append(a)
            if downlink is not None:
                downlink.set_richness(a, last.t_s)
            if (assessed := by_frame.get(a.frame)) is not None:
                assessed.record_assessment(a, None)
            assessments.append((a, -1))
    with Stopwatch(timings, "telemetry_s"):
        gondola.publish(
            finish_telemetry(last_pairs, last_assessments, t_s=last.t_s, seq=gondola.seq)
        )
    write_science(out / "science.json", assessments, steps, scenario.processor.slowdown)
    with Stopwatch(timings, "wait_s"):
        pairs = []
        for job in pair_jobs:
            pair_row, seconds = job.result()
            pairs.append(pair_row)
            timings["dem_truth_s"] += seconds
        timings["io_s"] += sum(job.result()[1] for job in write_jobs)
    io = Stopwatch(timings, "io_s").start()
    write_trajectory(out / "trajectory.csv", rows)
    footprint_cell = max(world.camera.footprint_m(scenario.balloon.float_height_m)) / 200.0
    area_m2, overlaps = _coverage(polygons, footprint_cell)
    write_footprints(out / "footprints.json", [r.frame for r in rows], polygons, overlaps)
    write_dem_pairs(out / "dem_pairs.csv", pairs)
    io.stop()

    news.at("mosaic")
    post_flight = Stopwatch().start()
    mosaic = None
    if pipeline.dem is not None and pipeline.dem.pairs > 0:
        mosaic = pipeline.dem.mosaic.write(out)
    # The truth's products on the simulator's thread, the relay passes after the flight here.
    truth_job = sim.submit(_truth_products, pipeline, mosaic, world, out, rows, polygons, pairs)
    downlink_summary = None
    if downlink is not None:
        news.at("passes")
        with Stopwatch(timings, "tail_s", "downlink_s"):
            end_utc = world.utc(rows[-1].t_s)
            downlink.finish(
                end_utc, out / "dem.tif", rows[-1].frame, lambda k, n: news.at("passes", k, n)
            )
            downlink_summary = downlink.summary()
            downlink.close()
    with Stopwatch(timings, "telemetry_s"):
        if control is not None:
            control.flush(gondola, rows[-1].t_s)
        recorder.close()
    news.at("products")
    with Stopwatch(timings, "references_s"):
        terrain = make_terrain(scenario.terrain, world.resolution_m, scenario.seed, plane)
        products = write_references(scenario, terrain, plane, out, rows, polygons, onboard_mola)
    truth, dem, truth_s = truth_job.result()
    products |= truth | {"science": "science.json", "record": "flight.mcap"}
    shutil.rmtree(out / "work", ignore_errors=True)
    timings |= truth_s
    timings["products_s"] = truth_s["dem_error_s"] + truth_s["overview_s"] + timings["references_s"]
    timings["post_flight_s"] = post_flight.elapsed_s
    timings["total_s"] = clock.elapsed_s
    summary = run_summary(
        scenario, scenario_file, world, rows, (area_m2, overlaps), products, timings
    )
    summary["dem"] = dem
    summary["products_level"] = products_level
    if scenario.tolerances.enabled:
        summary["tolerances"] = world.devices.as_dict(world.camera)
    if stopped:
        summary["stopped_by_command"] = {"frames": len(rows), "planned": planned}
    if products_level == "full":
        summary["products"]["pairs"] = "pairs/"
    summary["science"] = science_summary(assessments, steps, scenario.processor.slowdown)
    if downlink_summary is not None:
        summary["downlink"] = downlink_summary
    if route.guidance is not None:
        summary["route"] = route_report(
            route.guidance,
            route.track,
            [(r.true_x_m, r.true_y_m) for r in rows],
            polygons,
            terrain_bounds(scenario),
            footprint_cell,
        )
    write_summary(out / "summary.json", summary)
    return FlightResult(out, summary, rows)


def _uploaded_reference(
    world: World, start_xy: NDArray[np.float64], speed_mps: float
) -> Dem | None:
    """The MOLA-like product the mission uploads before the flight, for the on-board fixes.

    It covers a square about the release point reaching the planned flight's length (its
    frames at the nominal cycle, or its duration, at the nominal speed, plus a quarter) in
    any direction, and the product's margin. ``None`` without a MOLA-like product or a
    planned length.
    """
    sc = world.scenario
    spec = sc.reference.mola
    if not spec.enabled:
        return None
    if sc.duration_s is not None:
        duration = sc.duration_s
    elif sc.frames is not None:
        duration = sc.frames * world.camera.cycle_time_s(
            sc.balloon.float_height_m, speed_mps, sc.camera.overlap
        )
    else:
        return None
    reach = 1.25 * speed_mps * duration + spec.margin_m
    x, y = float(start_xy[0]), float(start_xy[1])
    bounds = (x - reach, y - reach, x + reach, y + reach)
    return make_reference(world.terrain, world.frame, spec, bounds, stream(world.seed, "mola"))
