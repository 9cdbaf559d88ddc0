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
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import shutil
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import rasterio
from numpy.typing import NDArray
from rasterio.windows import Window

from ilp import __version__
from ilp.camera import write_ros_camera_info
from ilp.dem import Dem, write_dem
from ilp.errors import InputError
from ilp.mars import FlightFrame
from ilp.onboard.mapping.builder import PairDem
from ilp.onboard.nav.bundle import AltimeterModel
from ilp.onboard.nav.fusion import FusionConfig
from ilp.onboard.nav.pose import Pose
from ilp.onboard.pipeline import FrameResult, Pipeline, PipelineConfig
from ilp.onboard.science.assess import Assessment, RichnessModel
from ilp.scenario import Scenario
from ilp.sim.concurrent import SimulatorThread
from ilp.sim.evaluate import Placement, footprint_completeness, mosaic_error, tile_error
from ilp.sim.raycast import cast_rays
from ilp.sim.reference import make_reference
from ilp.sim.relay import FlightDownlink
from ilp.sim.sensors import Acquisition, SimSensors, altimeter_axis_cam
from ilp.sim.terrain import Terrain, make_terrain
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

SUMMARY_SCHEMA = "ilp.run-summary"
SUMMARY_SCHEMA_VERSION = 1

#: Columns of trajectory.csv, in order. ``est_*`` columns stay empty until localisation exists.
TRAJECTORY_COLUMNS = [
    "frame",
    "t_s",
    "utc",
    "true_x_m",
    "true_y_m",
    "true_alt_m",
    "true_lat_deg",
    "true_lon_deg",
    "true_ground_m",
    "true_height_agl_m",
    "true_vx_mps",
    "true_vy_mps",
    "true_vz_mps",
    "true_qw",
    "true_qx",
    "true_qy",
    "true_qz",
    "true_range_m",
    "altimeter_range_m",
    "sun_elevation_deg",
    "sun_azimuth_deg",
    "exposure",
    "cycle_s",
    "nav_method",
    "fault",
    "est_x_m",
    "est_y_m",
    "est_alt_m",
    "est_lat_deg",
    "est_lon_deg",
    "est_qw",
    "est_qx",
    "est_qy",
    "est_qz",
    "nav_height_agl_m",
    "fused_x_m",
    "fused_y_m",
    "fused_alt_m",
    "fused_sigma_xy_m",
    "fix_frame",
    "fix_found",
    "fix_x_m",
    "fix_y_m",
    "fix_sigma_m",
    "fix_reason",
    "fix_first_frame",
    "fix_last_frame",
    "fix_window_m",
    "fix_cov_xx_m2",
    "fix_cov_xy_m2",
    "fix_cov_yy_m2",
    "fix_dz_m",
    "fix_alt_m",
    "fix_sigma_z_m",
    "fix_search_dx_m",
    "fix_search_dy_m",
    "fix_search_radius_m",
    "richness",
    "science_levels",
    "science_system",
    "science_step",
]

#: Spacing of the truth overview DEM written for the report, in camera footprints.
_OVERVIEW_CELLS_PER_FOOTPRINT = 200


@dataclass
class FlightResult:
    """What :func:`fly` returns: the run folder and its summary."""

    out_dir: Path
    summary: dict[str, Any]
    rows: list[dict[str, Any]] = field(default_factory=list)


def _quaternion_from_matrix(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Scalar-first unit quaternion (w, x, y, z) of a rotation matrix, with w >= 0."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    out = np.asarray(q) / np.linalg.norm(q)
    return out if out[0] >= 0 else -out


def _footprint(acq: Acquisition, world: World, n_side: int = 8) -> NDArray[np.float64]:
    """Ground polygon (N, 2) of a frame: the image border's rays cast onto the truth terrain."""
    cam = world.camera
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


def _write_frame(path: Path, image: NDArray[np.uint16]) -> None:
    if not cv2.imwrite(str(path), image, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise InputError(f"{path}: could not write the frame")


def _write_pyramid(frames_dir: Path, index: int, pyramid: tuple[NDArray[np.uint16], ...]) -> None:
    _write_frame(frames_dir / f"frame_{index:05d}.png", pyramid[0])
    for level, image in enumerate(pyramid[1:], start=1):
        folder = frames_dir / f"l{level}"
        folder.mkdir(exist_ok=True)
        _write_frame(folder / f"frame_{index:05d}.png", image)


#: Columns of dem_pairs.csv.
DEM_PAIR_COLUMNS = [
    "reference_frame",
    "frame",
    "points",
    "matched_fraction",
    "geometry",
    "cells",
    "rmse_m",
    "bias_m",
    "rmse_coregistered_m",
    "shift_x_m",
    "shift_y_m",
    "shift_z_m",
    "skipped",
]


def _pair_guess(pair: PairDem, rows: list[dict[str, Any]]) -> tuple[float, float]:
    """Where the truth is expected relative to a pair's tile: true minus estimated position
    of its reference frame."""
    ref = next(r for r in reversed(rows) if r["frame"] == pair.reference_index)
    return (ref["true_x_m"] - ref["est_x_m"], ref["true_y_m"] - ref["est_y_m"])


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


def _row(acq: Acquisition, result: FrameResult, plane: FlightFrame) -> dict[str, Any]:
    tr = acq.truth
    q = _quaternion_from_matrix(tr.R_world_from_cam)
    sun = acq.sun_dir_world
    elev = math.degrees(math.asin(max(-1.0, min(1.0, float(sun[2])))))
    az = math.degrees(math.atan2(float(sun[0]), float(sun[1]))) % 360.0
    row: dict[str, Any] = {
        "frame": acq.frame.index,
        "t_s": round(tr.t_s, 6),
        "utc": tr.utc.astimezone(UTC).isoformat().replace("+00:00", "Z"),
        "true_x_m": tr.p_cam_in_world[0],
        "true_y_m": tr.p_cam_in_world[1],
        "true_alt_m": tr.p_cam_in_world[2],
        "true_lat_deg": tr.lat_deg,
        "true_lon_deg": tr.lon_deg,
        "true_ground_m": tr.ground_height_m,
        "true_height_agl_m": tr.height_above_ground_m,
        "true_vx_mps": tr.v_in_world_mps[0],
        "true_vy_mps": tr.v_in_world_mps[1],
        "true_vz_mps": tr.v_in_world_mps[2],
        "true_qw": q[0],
        "true_qx": q[1],
        "true_qy": q[2],
        "true_qz": q[3],
        "true_range_m": acq.true_range_m,
        "altimeter_range_m": acq.frame.altimeter_range_m,
        "sun_elevation_deg": elev,
        "sun_azimuth_deg": az,
        "exposure": acq.exposure,
        "cycle_s": result.cycle_s,
        # Kept for the summary, not written to trajectory.csv (the quaternion carries it).
        "true_heading_deg": Pose(tr.R_world_from_cam, tr.p_cam_in_world).heading_deg,
        "nav_method": result.nav.method if result.nav is not None else "",
        "fault": acq.fault,
    }
    est = result.estimate
    if est is not None:
        p = est.p_cam_in_world
        lat, lon = plane.geographic_from_plane(p[0], p[1])
        qe = _quaternion_from_matrix(est.R_world_from_cam)
        row |= {
            "est_x_m": p[0],
            "est_y_m": p[1],
            "est_alt_m": p[2],
            "est_lat_deg": float(lat),
            "est_lon_deg": float(lon),
            "est_qw": qe[0],
            "est_qx": qe[1],
            "est_qy": qe[2],
            "est_qz": qe[3],
            "est_heading_deg": est.heading_deg,
        }
        agl = result.nav.height_agl_m if result.nav is not None else None
        if agl is not None:
            row["nav_height_agl_m"] = agl
    if result.fused is not None:
        pf = result.fused.pose.p_cam_in_world
        row |= {
            "fused_x_m": pf[0],
            "fused_y_m": pf[1],
            "fused_alt_m": pf[2],
            "fused_sigma_xy_m": float(np.hypot(*result.fused.sigma_position_m[:2])),
        }
    if result.fix is not None:
        fix = result.fix
        row |= {
            "fix_frame": fix.frame,
            "fix_found": int(fix.result.found),
            "fix_x_m": fix.xy_m[0] if fix.xy_m is not None else None,
            "fix_y_m": fix.xy_m[1] if fix.xy_m is not None else None,
            "fix_sigma_m": fix.result.sigma_m if fix.result.found else None,
            "fix_reason": fix.result.reason or "",
            "fix_first_frame": fix.frames[0],
            "fix_last_frame": fix.frames[1],
            "fix_window_m": fix.window_m,
            "fix_search_dx_m": fix.predicted_m[0],
            "fix_search_dy_m": fix.predicted_m[1],
            "fix_search_radius_m": fix.search_radius_m,
        }
        if fix.covariance_xy_m2 is not None:
            c = fix.covariance_xy_m2
            row |= {"fix_cov_xx_m2": c[0, 0], "fix_cov_xy_m2": c[0, 1], "fix_cov_yy_m2": c[1, 1]}
        if fix.alt_m is not None:
            row |= {
                "fix_dz_m": fix.result.height_offset_m,
                "fix_alt_m": fix.alt_m,
                "fix_sigma_z_m": fix.sigma_z_m,
            }
    return row


def _science_row(by_frame: dict[int, dict[str, Any]], a: Assessment, step: int | None) -> None:
    """A frame's assessment into its trajectory row (``science_step`` empty: after the flight)."""
    row = by_frame.get(a.frame)
    if row is None:
        return
    row |= {
        "richness": a.richness if math.isfinite(a.richness) else None,
        "science_levels": "+".join(a.levels),
        "science_system": a.system or "",
        "science_step": step,
    }


def _science_summary(
    assessments: list[tuple[Assessment, int]], steps: list[dict[str, Any]], slowdown: float
) -> dict[str, Any]:
    """The ``science`` section of summary.json (docs/run-folder.md)."""
    rated = [a for a, _ in assessments if math.isfinite(a.richness)]
    unrated: dict[str, int] = {}
    for a, _ in assessments:
        if not math.isfinite(a.richness):
            why = a.reason or "no rule base had its inputs"
            unrated[why] = unrated.get(why, 0) + 1
    levels: dict[str, int] = {}
    for a, step in assessments:
        if a.levels and step >= 0:
            key = "+".join(a.levels)
            levels[key] = levels.get(key, 0) + 1
    fractions = [st["onboard_s"] / st["cycle_s"] for st in steps if st["cycle_s"] > 0]
    return {
        "processor_slowdown": slowdown,
        "frames_rated": len(rated),
        "frames_unrated": unrated,
        "rated_after_flight": sum(1 for a, step in assessments if step < 0 and a.levels),
        "levels_in_flight": levels,
        "richness": _stats([a.richness for a in rated]),
        "steps_overran": sum(1 for st in steps if st["overran"]),
        "onboard_fraction_of_cycle_max": max(fractions) if fractions else None,
    }


def _write_science(
    path: Path,
    assessments: list[tuple[Assessment, int]],
    steps: list[dict[str, Any]],
    slowdown: float,
) -> None:
    """science.json: every frame's assessment and the step that made it (-1: after the flight),
    each step's time on the flight computer (docs/run-folder.md)."""
    frames = [{**a.record(), "step": step} for a, step in assessments]
    frames.sort(key=lambda r: r["frame"])
    doc = {
        "schema": "ilp.science",
        "processor_slowdown": slowdown,
        "frames": frames,
        "steps": steps,
    }
    path.write_text(json.dumps(doc, allow_nan=False) + "\n", encoding="utf-8")


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if not math.isfinite(value) else f"{value:.9g}"
    return str(value)


def _write_csv(path: Path, columns: list[str], rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_fmt(row.get(c)) for c in columns])


def _truth_products(
    pipeline: Pipeline,
    mosaic: dict[str, Path] | None,
    world: World,
    out: Path,
    rows: list[dict[str, Any]],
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
        products = _write_overview(world, out, rows, polygons) | dem.pop("products")
    return products, dem, seconds


def _dem_record(
    pipeline: Pipeline,
    paths: dict[str, Path] | None,
    world: World,
    out: Path,
    rows: list[dict[str, Any]],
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

        located = [r for r in rows if r.get("est_x_m") is not None]
        est_xy = np.array([[r["est_x_m"], r["est_y_m"]] for r in located])
        nav_err = np.array(
            [[r["true_x_m"] - r["est_x_m"], r["true_y_m"] - r["est_y_m"]] for r in located]
        )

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
        if r["frame"] in localised and r.get("est_x_m") is not None:
            m, a = footprint_completeness(Placement.of(r)(poly), valid, profile["transform"])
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
        "pair_rmse_coregistered_m": _stats(pair_rmse),
        "pair_rmse_coregistered_gsd_max": (max(pair_rmse) / gsd) if pair_rmse else None,
        "pair_rmse_absolute_m": _stats(pair_abs),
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


def _overview_level(world: World, span_m: float) -> int:
    footprint = max(world.camera.footprint_m(world.scenario.balloon.float_height_m))
    target = max(footprint / _OVERVIEW_CELLS_PER_FOOTPRINT, span_m / 4000.0)
    return max(0, round(math.log2(max(target / world.resolution_m, 1.0))))


def _bounds(
    rows: list[dict[str, Any]], polygons: list[NDArray[np.float64]], margin: float
) -> tuple[float, float, float, float]:
    pts = np.concatenate([np.array([[r["true_x_m"], r["true_y_m"]] for r in rows]), *polygons])
    lo = pts.min(axis=0) - margin
    hi = pts.max(axis=0) + margin
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _scenario_digest(scenario: Scenario) -> str:
    text = scenario.model_dump_json()
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class _Shot:
    """What the simulator made at one trigger: the frame with its truth (``acq`` is ``None``
    once the flight's duration is over), the frame's ground footprint and the balloon's
    drift then, and how long moving the world there took."""

    acq: Acquisition | None
    polygon: NDArray[np.float64] | None
    drift: Drift
    dynamics_s: float


def _shoot(world: World, sensors: SimSensors, t_s: float) -> _Shot:
    """Move the world to ``t_s`` and take a frame (on the simulator's thread)."""
    with Stopwatch() as dynamics:
        sensors.wait_until(t_s)
    frame = sensors.read()
    acq = sensors.last if frame is not None else None
    polygon = _footprint(acq, world) if acq is not None else None
    return _Shot(acq, polygon, world.drift(), dynamics.elapsed_s)


#: What a run folder keeps: ``ilp fly --products`` (docs/run-folder.md).
ProductLevel = Literal["minimal", "standard", "full"]
PRODUCT_LEVELS: tuple[ProductLevel, ...] = ("minimal", "standard", "full")
#: The files a ``minimal`` run folder keeps (for campaigns): the summary, the trajectory,
#: the on-board DEM and the report.
MINIMAL_PRODUCTS = (
    "summary.json",
    "trajectory.csv",
    "dem.tif",
    "dem_sigma.tif",
    "dem_valid.tif",
    "report.html",
)


def _check_level(level: str) -> None:
    if level not in PRODUCT_LEVELS:
        raise InputError(f"products must be one of {', '.join(PRODUCT_LEVELS)}, got {level!r}")


def prune_run_folder(out_dir: str | Path, level: ProductLevel) -> None:
    """Keep only what ``level`` keeps of a flown run folder (after its report is written).

    ``minimal`` removes everything but :data:`MINIMAL_PRODUCTS` (the frames, the store and
    what the ground received go, so a rerun cannot resume it) and lists what is left in
    ``summary.json``; the other levels keep the folder as :func:`fly` wrote it.
    """
    _check_level(level)
    if level != "minimal":
        return
    out = Path(out_dir)
    for entry in out.iterdir():
        if entry.name in MINIMAL_PRODUCTS:
            continue
        if entry.is_dir():
            shutil.rmtree(entry)
        else:
            entry.unlink()
    path = out / "summary.json"
    summary = json.loads(path.read_text(encoding="utf-8"))
    summary["products"] = {k: v for k, v in summary["products"].items() if (out / v).exists()}
    summary["products_level"] = level
    path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")


def _write_pair_tiles(folder: Path, pair: PairDem) -> None:
    """A stereo pair's DEM and ortho tiles (``products: full``): ``pair_RRRRR_NNNNN_dem.tif``
    (heights, NaN where the pair measured nothing) and ``..._ortho.tif``."""
    if pair.tile is None or pair.ortho is None:
        return
    folder.mkdir(parents=True, exist_ok=True)
    stem = folder / f"pair_{pair.reference_index:05d}_{pair.index:05d}"
    tile = pair.tile.dem
    heights = np.where(pair.tile.valid, tile.array, np.nan).astype(np.float32)
    write_dem(f"{stem}_dem.tif", Dem(heights, tile.transform, tile.crs, float("nan")))
    write_dem(f"{stem}_ortho.tif", pair.ortho.image, dtype="float32")


def fly(
    scenario: Scenario,
    out_dir: str | Path,
    scenario_file: str | None = None,
    progress: Callable[[int, int | None, dict[str, Any]], None] | None = None,
    status: Callable[[str], None] | None = None,
    concurrent: bool = True,
    products: ProductLevel = "standard",
    stage: Callable[[str, int, int | None], None] | None = None,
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
        Called after each frame with (frames done, frames planned or None, the frame's row).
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

    Returns
    -------
    FlightResult
        The run folder and its summary (also written as ``summary.json``).
    """
    with SimulatorThread(concurrent) as sim:
        if products not in PRODUCT_LEVELS:
            raise InputError(
                f"products must be one of {', '.join(PRODUCT_LEVELS)}, got {products!r}"
            )
        news = _News(progress, status, stage)
        return _fly(scenario, Path(out_dir), scenario_file, news, sim, products)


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

    world = World(scenario)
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
    rows: list[dict[str, Any]] = []
    by_frame: dict[int, dict[str, Any]] = {}
    assessments: list[tuple[Assessment, int]] = []
    #: Each step's time on the flight computer (measured, so not part of trajectory.csv).
    steps: list[dict[str, Any]] = []
    #: Each stereo pair's record, compared with the truth on the simulator's thread (and the
    #: time that took, for dem_truth_s).
    pair_jobs: list[Future[tuple[dict[str, Any], float]]] = []
    #: The frames' pyramids written by the simulator's thread (their times, for io_s).
    write_jobs: list[Future[tuple[None, float]]] = []
    polygons: list[NDArray[np.float64]] = []
    while pending is not None:
        with Stopwatch(timings, "wait_s"):
            shot = pending.result()
        pending = None
        timings["dynamics_s"] += shot.dynamics_s
        drift = shot.drift
        acq = shot.acq
        if acq is None or shot.polygon is None:
            break
        frame = acq.frame
        # The trigger needs only the altimeter: the simulator takes the next frame meanwhile.
        if planned is None or len(rows) + 1 < planned:
            t_next = frame.t_s + pipeline.cycle_s(frame)
            pending = sim.submit(_shoot, world, sensors, t_next)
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
        write_jobs.append(
            sim.submit(timed, _write_pyramid, frames_dir, frame.index, result.pyramid)
        )
        polygons.append(shot.polygon)
        row = _row(acq, result, plane)
        rows.append(row)
        by_frame[row["frame"]] = row
        if result.dem is not None and products_level == "full":
            write_jobs.append(sim.submit(timed, _write_pair_tiles, out / "pairs", result.dem))
        if result.dem is not None:
            guess = _pair_guess(result.dem, rows)
            pair_jobs.append(sim.submit(timed, _pair_record, result.dem, guess, world))
        if downlink is not None:
            with Stopwatch(timings, "downlink_s"):
                downlink.add_frame(row, frame.image, scenario.camera.bits, footprint_half_m)
                for a in result.science:
                    downlink.set_richness(a, frame.t_s)
        for a in result.science:
            _science_row(by_frame, a, frame.index)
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
        if news.progress is not None:
            news.progress(len(rows), planned, row)

    if not rows:
        raise InputError("the flight produced no frame: check frames/duration_s")
    with Stopwatch(timings, "onboard_s"):
        for pair in pipeline.finish():
            for key, value in pair.timings_s.items():
                timings[key] += value
            if products_level == "full":
                write_jobs.append(sim.submit(timed, _write_pair_tiles, out / "pairs", pair))
            pair_jobs.append(sim.submit(timed, _pair_record, pair, _pair_guess(pair, rows), world))
    with Stopwatch(timings, "science_s"):
        last = rows[-1]
        for a in pipeline.finish_science():
            if downlink is not None:
                downlink.set_richness(a, last["t_s"])
            _science_row(by_frame, a, None)
            assessments.append((a, -1))
    _write_science(out / "science.json", assessments, steps, scenario.processor.slowdown)
    with Stopwatch(timings, "wait_s"):
        pairs = []
        for job in pair_jobs:
            pair_row, seconds = job.result()
            pairs.append(pair_row)
            timings["dem_truth_s"] += seconds
        timings["io_s"] += sum(job.result()[1] for job in write_jobs)
    io = Stopwatch(timings, "io_s").start()
    _write_csv(out / "trajectory.csv", TRAJECTORY_COLUMNS, rows)
    footprint_cell = max(world.camera.footprint_m(scenario.balloon.float_height_m)) / 200.0
    area_m2, overlaps = _coverage(polygons, footprint_cell)
    footprints = [
        {
            "frame": r["frame"],
            "polygon_xy_m": np.round(p, 3).tolist(),
            "forward_overlap": overlaps[i - 1] if i > 0 else None,
        }
        for i, (r, p) in enumerate(zip(rows, polygons, strict=True))
    ]
    (out / "footprints.json").write_text(json.dumps({"footprints": footprints}), encoding="utf-8")
    _write_csv(out / "dem_pairs.csv", DEM_PAIR_COLUMNS, pairs)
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
            end_utc = world.utc(rows[-1]["t_s"])
            downlink.finish(
                end_utc, out / "dem.tif", rows[-1]["frame"], lambda k, n: news.at("passes", k, n)
            )
            downlink_summary = downlink.summary()
            downlink.close()
    news.at("products")
    with Stopwatch(timings, "references_s"):
        terrain = make_terrain(scenario.terrain, world.resolution_m, scenario.seed, plane)
        products = _write_references(scenario, terrain, plane, out, rows, polygons, onboard_mola)
    truth, dem, truth_s = truth_job.result()
    products |= truth | {"science": "science.json"}
    shutil.rmtree(out / "work", ignore_errors=True)
    timings |= truth_s
    timings["products_s"] = truth_s["dem_error_s"] + truth_s["overview_s"] + timings["references_s"]
    timings["post_flight_s"] = post_flight.elapsed_s
    timings["total_s"] = clock.elapsed_s
    summary = _summary(scenario, scenario_file, world, rows, (area_m2, overlaps), products, timings)
    summary["dem"] = dem
    summary["products_level"] = products_level
    if products_level == "full":
        summary["products"]["pairs"] = "pairs/"
    summary["science"] = _science_summary(assessments, steps, scenario.processor.slowdown)
    if downlink_summary is not None:
        summary["downlink"] = downlink_summary
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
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


def _write_overview(
    world: World, out: Path, rows: list[dict[str, Any]], polygons: list[NDArray[np.float64]]
) -> dict[str, str]:
    """The truth under the track (``truth/overview_dem.tif``), on the simulator's thread."""
    footprint = max(world.camera.footprint_m(world.scenario.balloon.float_height_m))
    bounds = _bounds(rows, polygons, 0.5 * footprint)
    span = max(bounds[2] - bounds[0], bounds[3] - bounds[1])
    level = _overview_level(world, span)
    window = world.terrain.window(*bounds, level=level)
    crs = world.frame.crs
    overview = Dem(window.heights.array.astype(np.float32), window.heights.transform, crs, None)
    write_dem(out / "truth" / "overview_dem.tif", overview)
    return {"truth_overview_dem": "truth/overview_dem.tif"}


def _write_references(
    scenario: Scenario,
    terrain: Terrain,
    frame: FlightFrame,
    out: Path,
    rows: list[dict[str, Any]],
    polygons: list[NDArray[np.float64]],
    onboard_mola: Dem | None = None,
) -> dict[str, str]:
    """The orbital reference DEMs over the track (``reference/``) from ``terrain`` and
    ``frame`` (the calling thread's own: the truth is a function of the seed, so a second
    instance of it gives the same heights)."""
    products: dict[str, str] = {}
    for name, spec in (("mola", scenario.reference.mola), ("hrsc", scenario.reference.hrsc)):
        if not spec.enabled:
            continue
        if name == "mola" and onboard_mola is not None:
            dem = onboard_mola  # the product the flight used on board, as uploaded
        else:
            ref_bounds = _bounds(rows, polygons, spec.margin_m)
            dem = make_reference(terrain, frame, spec, ref_bounds, stream(scenario.seed, name))
        write_dem(out / "reference" / f"{name}.tif", dem)
        products[f"reference_{name}"] = f"reference/{name}.tif"
    return products


def _stats(values: list[float]) -> dict[str, float] | None:
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return None
    return {
        "mean": float(arr.mean()),
        "min": float(arr.min()),
        "max": float(arr.max()),
        "std": float(arr.std()),
    }


def _estimate_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Errors of the on-board estimate against the truth, per frame and overall."""
    located = [r for r in rows if r.get("est_x_m") is not None]
    methods = [r.get("nav_method", "") for r in rows]
    out: dict[str, Any] = {
        "available": bool(located),
        "method": "relative localisation (tracking, resection, essential-matrix start)",
        "frames_localised": len(located),
        "frames_lost": methods.count("lost"),
        "methods": {m: methods.count(m) for m in sorted(set(methods)) if m},
    }
    if not located:
        out["reason"] = "no frame could be localised"
        return out
    travelled = travelled_at_last = 0.0
    horizontal_m: list[float] = []
    drift_pct: list[float] = []
    alt_pct: list[float] = []
    alt_drift_pct: list[float] = []
    agl_pct: list[float] = []
    heading_err: list[float] = []
    prev = None
    for r in rows:
        xy = np.array([r["true_x_m"], r["true_y_m"]])
        if prev is not None:
            travelled += float(np.hypot(*(xy - prev)))
        prev = xy
        if r.get("est_x_m") is None:
            continue
        err = math.hypot(r["est_x_m"] - r["true_x_m"], r["est_y_m"] - r["true_y_m"])
        horizontal_m.append(err)
        travelled_at_last = travelled
        if r["frame"] < 10 or travelled <= 0:
            continue
        drift_pct.append(100.0 * err / travelled)
        alt_err = abs(r["est_alt_m"] - r["true_alt_m"])
        alt_pct.append(100.0 * alt_err / r["true_height_agl_m"])
        alt_drift_pct.append(100.0 * alt_err / travelled)
        if r.get("nav_height_agl_m") is not None:
            agl_pct.append(
                100.0 * abs(r["nav_height_agl_m"] - r["true_height_agl_m"]) / r["true_height_agl_m"]
            )
        d = (r["est_heading_deg"] - r["true_heading_deg"] + 180.0) % 360.0 - 180.0
        heading_err.append(abs(d))
    last = located[-1]
    altitude_m = [abs(r["est_alt_m"] - r["true_alt_m"]) for r in located]
    out |= {
        "horizontal_error_m": _errors(horizontal_m),
        "altitude_error_m": _errors(altitude_m),
        "drift_pct_of_distance_final": (
            100.0 * horizontal_m[-1] / travelled_at_last if travelled_at_last > 0 else None
        ),
        "final_frame": last["frame"],
        "drift_pct_of_distance_after_frame_10": {
            "max": max(drift_pct) if drift_pct else None,
            "final": drift_pct[-1] if drift_pct else None,
        },
        "altitude_error_pct_of_height_max": max(alt_pct) if alt_pct else None,
        "altitude_drift_pct_of_distance_max": max(alt_drift_pct) if alt_drift_pct else None,
        "height_agl_error_pct_max": max(agl_pct) if agl_pct else None,
        "height_agl_frames": len(agl_pct),
        "heading_error_deg": {
            "max": max(heading_err) if heading_err else None,
            "final": heading_err[-1] if heading_err else None,
        },
    }
    out["fused"] = _fused_summary(rows)
    return out


def _errors(values: list[float]) -> dict[str, float]:
    return {"max": max(values), "final": values[-1]}


def _fused_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The fused estimate and the absolute fixes against the truth (``available`` False when
    the flight had no reference DEM on board), beside the relative chain's errors on the same
    frames."""
    fused = [r for r in rows if r.get("fused_x_m") is not None]
    if not fused:
        return {"available": False}

    def err(r: dict[str, Any], x: str, y: str) -> float:
        return math.hypot(r[x] - r["true_x_m"], r[y] - r["true_y_m"])

    by_frame = {r["frame"]: r for r in rows}
    attempts = [r for r in rows if r.get("fix_frame") is not None]
    accepted = [r for r in attempts if r.get("fix_found")]
    fix_err: list[float] = []
    nees_xy: list[float] = []
    for r in accepted:
        truth = by_frame[r["fix_frame"]]
        e = np.array([r["fix_x_m"] - truth["true_x_m"], r["fix_y_m"] - truth["true_y_m"]])
        fix_err.append(float(np.hypot(*e)))
        cov = np.array(
            [[r["fix_cov_xx_m2"], r["fix_cov_xy_m2"]], [r["fix_cov_xy_m2"], r["fix_cov_yy_m2"]]]
        )
        nees_xy.append(float(e @ np.linalg.solve(cov, e)) / 2.0)
    heights = [r for r in accepted if r.get("fix_alt_m") is not None]
    fix_dz = [r["fix_alt_m"] - by_frame[r["fix_frame"]]["true_alt_m"] for r in heights]
    nees_z = [(d / r["fix_sigma_z_m"]) ** 2 for d, r in zip(fix_dz, heights, strict=True)]
    return {
        "available": True,
        "horizontal_error_m": _errors([err(r, "fused_x_m", "fused_y_m") for r in fused]),
        "altitude_error_m": _errors([abs(r["fused_alt_m"] - r["true_alt_m"]) for r in fused]),
        "relative_only": {
            "horizontal_error_m": _errors([err(r, "est_x_m", "est_y_m") for r in fused]),
            "altitude_error_m": _errors([abs(r["est_alt_m"] - r["true_alt_m"]) for r in fused]),
        },
        "fixes_attempted": len(attempts),
        "fixes_accepted": len(accepted),
        "fixes_with_height": len(heights),
        "fix_error_m": _stats(fix_err),
        "fix_height_error_m": _stats([abs(d) for d in fix_dz]),
        "fix_normalised_error": {
            "horizontal": float(np.mean(nees_xy)) if nees_xy else None,
            "vertical": float(np.mean(nees_z)) if nees_z else None,
        },
        "refusals": sorted({str(r.get("fix_reason")) for r in attempts if not r.get("fix_found")}),
    }


def _summary(
    scenario: Scenario,
    scenario_file: str | None,
    world: World,
    rows: list[dict[str, Any]],
    coverage: tuple[float, list[float]],
    products: dict[str, str],
    timings: dict[str, float],
) -> dict[str, Any]:
    xy = np.array([[r["true_x_m"], r["true_y_m"]] for r in rows])
    steps = np.hypot(*np.diff(xy, axis=0).T) if len(rows) > 1 else np.zeros(0)
    distance = float(steps.sum())
    dt = rows[-1]["t_s"] - rows[0]["t_s"]
    area, overlaps = coverage
    ranges = [r["altimeter_range_m"] for r in rows]
    errors = [
        r["altimeter_range_m"] - r["true_range_m"]
        for r in rows
        if r["altimeter_range_m"] is not None
    ]
    gsd = [world.camera.gsd_m(r["true_height_agl_m"]) for r in rows]
    n = len(rows)
    return {
        "schema": SUMMARY_SCHEMA,
        "schema_version": SUMMARY_SCHEMA_VERSION,
        "ilp_version": __version__,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z"),
        "scenario": {
            "name": scenario.name,
            "file": scenario_file,
            "sha256": _scenario_digest(scenario),
            "environment": scenario.environment,
        },
        "seed": scenario.seed,
        "origin": {"lat_deg": scenario.location.lat_deg, "lon_deg": scenario.location.lon_deg},
        "crs": {"flight_plane_wkt": world.frame.crs.to_wkt(), "geographic": "IAU_2015:49900"},
        "frames": n,
        "start_utc": rows[0]["utc"],
        "end_utc": rows[-1]["utc"],
        "duration_s": dt,
        "camera": {
            "width": world.camera.width,
            "height": world.camera.height,
            "fov_deg": list(world.camera.fov_deg),
            "gsd_m": _stats(gsd),
        },
        "terrain": {
            "source": scenario.terrain.source,
            "resolution_m": world.resolution_m,
            "float_altitude_m": world.float_altitude_m,
        },
        "truth": {
            "distance_m": distance,
            "mean_ground_speed_mps": distance / dt if dt > 0 else 0.0,
            "height_agl_m": _stats([r["true_height_agl_m"] for r in rows]),
            "altitude_m": _stats([r["true_alt_m"] for r in rows]),
            "final": {"lat_deg": rows[-1]["true_lat_deg"], "lon_deg": rows[-1]["true_lon_deg"]},
            "sun_elevation_deg": _stats([r["sun_elevation_deg"] for r in rows]),
        },
        "cycle_s": _stats([r["cycle_s"] for r in rows]),
        "coverage": {
            "area_km2": area / 1e6,
            "forward_overlap": _stats(overlaps),
            "wanted_overlap": scenario.camera.overlap,
        },
        "altimeter": {
            "readings": sum(r is not None for r in ranges),
            "dropouts": sum(r is None for r in ranges),
            "error_m": _stats(errors),
        },
        "estimate": _estimate_summary(rows),
        "products": {"frames": "frames/", "trajectory": "trajectory.csv", **products},
        "timings_s": {**timings, "per_frame_s": timings["total_s"] / n},
    }
