"""summary.json: what a run was and what it measured (schema ``ilp.run-summary``, its fields
in docs/run-folder.md).

:func:`run_summary` builds the record from the flight's trajectory rows; the DEM, downlink
and science sections come from their own parts of the flight (:func:`science_summary` here).
"""

from __future__ import annotations

import hashlib
import json
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from ilp import __version__
from ilp.onboard.science.assess import Assessment
from ilp.scenario import Scenario
from ilp.sim.trajectory import TrajectoryRow
from ilp.sim.world import World

__all__ = [
    "SUMMARY_SCHEMA",
    "SUMMARY_SCHEMA_VERSION",
    "estimate_summary",
    "run_summary",
    "scenario_digest",
    "science_summary",
    "stats",
    "write_summary",
]

_T = TypeVar("_T")


#: The schema summary.json declares, and its version (a field renamed, removed or changed in
#: meaning increments it; a new field does not).
SUMMARY_SCHEMA = "ilp.run-summary"
SUMMARY_SCHEMA_VERSION = 1


def run_summary(
    scenario: Scenario,
    scenario_file: str | None,
    world: World,
    rows: list[TrajectoryRow],
    coverage: tuple[float, list[float]],
    products: dict[str, str],
    timings: dict[str, float],
) -> dict[str, Any]:
    """summary.json's fields from the flight's scenario, world and trajectory rows, the
    footprints' ``coverage`` (area in m², forward overlaps), the ``products`` written and the
    ``timings`` (the sections ``dem``, ``downlink``, ``science`` and ``products_level`` are
    the caller's to add)."""
    xy = np.array([[r.true_x_m, r.true_y_m] for r in rows])
    steps = np.hypot(*np.diff(xy, axis=0).T) if len(rows) > 1 else np.zeros(0)
    distance = float(steps.sum())
    dt = rows[-1].t_s - rows[0].t_s
    area, overlaps = coverage
    ranges = [r.altimeter_range_m for r in rows]
    errors = [r.altimeter_range_m - r.true_range_m for r in rows if r.altimeter_range_m is not None]
    gsd = [world.camera.gsd_m(r.true_height_agl_m) for r in rows]
    n = len(rows)
    return {
        "schema": SUMMARY_SCHEMA,
        "schema_version": SUMMARY_SCHEMA_VERSION,
        "ilp_version": __version__,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z"),
        "scenario": {
            "name": scenario.name,
            "file": scenario_file,
            "sha256": scenario_digest(scenario),
            "environment": scenario.environment,
        },
        "seed": scenario.seed,
        "origin": {"lat_deg": scenario.location.lat_deg, "lon_deg": scenario.location.lon_deg},
        "crs": {"flight_plane_wkt": world.frame.crs.to_wkt(), "geographic": "IAU_2015:49900"},
        "frames": n,
        "start_utc": rows[0].utc,
        "end_utc": rows[-1].utc,
        "duration_s": dt,
        "camera": {
            "width": world.camera.width,
            "height": world.camera.height,
            "fov_deg": list(world.camera.fov_deg),
            "gsd_m": stats(gsd),
        },
        "terrain": {
            "source": scenario.terrain.source,
            "resolution_m": world.resolution_m,
            "float_altitude_m": world.float_altitude_m,
        },
        "truth": {
            "distance_m": distance,
            "mean_ground_speed_mps": distance / dt if dt > 0 else 0.0,
            "height_agl_m": stats([r.true_height_agl_m for r in rows]),
            "altitude_m": stats([r.true_alt_m for r in rows]),
            "final": {"lat_deg": rows[-1].true_lat_deg, "lon_deg": rows[-1].true_lon_deg},
            "sun_elevation_deg": stats([r.sun_elevation_deg for r in rows]),
        },
        "cycle_s": stats([r.cycle_s for r in rows]),
        "coverage": {
            "area_km2": area / 1e6,
            "forward_overlap": stats(overlaps),
            "wanted_overlap": scenario.camera.overlap,
        },
        "altimeter": {
            "readings": sum(r is not None for r in ranges),
            "dropouts": sum(r is None for r in ranges),
            "error_m": stats(errors),
        },
        "estimate": estimate_summary(rows),
        "products": {"frames": "frames/", "trajectory": "trajectory.csv", **products},
        "timings_s": {**timings, "per_frame_s": timings["total_s"] / n},
    }


def estimate_summary(rows: list[TrajectoryRow]) -> dict[str, Any]:
    """Errors of the on-board estimate against the truth, per frame and overall."""
    located = [r for r in rows if r.est_x_m is not None]
    methods = [r.nav_method for r in rows]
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
        xy = np.array([r.true_x_m, r.true_y_m])
        if prev is not None:
            travelled += float(np.hypot(*(xy - prev)))
        prev = xy
        if r.est_x_m is None:
            continue
        err = math.hypot(r.est_x_m - r.true_x_m, _known(r.est_y_m) - r.true_y_m)
        horizontal_m.append(err)
        travelled_at_last = travelled
        if r.frame < 10 or travelled <= 0:
            continue
        drift_pct.append(100.0 * err / travelled)
        alt_err = abs(_known(r.est_alt_m) - r.true_alt_m)
        alt_pct.append(100.0 * alt_err / r.true_height_agl_m)
        alt_drift_pct.append(100.0 * alt_err / travelled)
        if r.nav_height_agl_m is not None:
            agl_pct.append(
                100.0 * abs(r.nav_height_agl_m - r.true_height_agl_m) / r.true_height_agl_m
            )
        d = (_known(r.est_heading_deg) - r.true_heading_deg + 180.0) % 360.0 - 180.0
        heading_err.append(abs(d))
    last = located[-1]
    altitude_m = [abs(_known(r.est_alt_m) - r.true_alt_m) for r in located]
    out |= {
        "horizontal_error_m": _errors(horizontal_m),
        "altitude_error_m": _errors(altitude_m),
        "drift_pct_of_distance_final": (
            100.0 * horizontal_m[-1] / travelled_at_last if travelled_at_last > 0 else None
        ),
        "final_frame": last.frame,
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


def _known(value: _T | None) -> _T:
    """A cell the row's kind guarantees (the estimate of a localised frame, the position of
    an accepted fix), typed as present."""
    assert value is not None
    return value


def _errors(values: list[float]) -> dict[str, float]:
    return {"max": max(values), "final": values[-1]}


def _fused_summary(rows: list[TrajectoryRow]) -> dict[str, Any]:
    """The fused estimate and the absolute fixes against the truth (``available`` False when
    the flight had no reference DEM on board), beside the relative chain's errors on the same
    frames."""
    fused = [r for r in rows if r.fused_x_m is not None]
    if not fused:
        return {"available": False}

    def err(r: TrajectoryRow, x: float | None, y: float | None) -> float:
        return math.hypot(_known(x) - r.true_x_m, _known(y) - r.true_y_m)

    by_frame = {r.frame: r for r in rows}
    attempts = [r for r in rows if r.fix_frame is not None]
    accepted = [r for r in attempts if r.fix_found]
    fix_err: list[float] = []
    nees_xy: list[float] = []
    for r in accepted:
        truth = by_frame[_known(r.fix_frame)]
        e = np.array([_known(r.fix_x_m) - truth.true_x_m, _known(r.fix_y_m) - truth.true_y_m])
        fix_err.append(float(np.hypot(*e)))
        cov = np.array([[r.fix_cov_xx_m2, r.fix_cov_xy_m2], [r.fix_cov_xy_m2, r.fix_cov_yy_m2]])
        nees_xy.append(float(e @ np.linalg.solve(cov, e)) / 2.0)
    heights = [r for r in accepted if r.fix_alt_m is not None]
    fix_dz = [_known(r.fix_alt_m) - by_frame[_known(r.fix_frame)].true_alt_m for r in heights]
    nees_z = [(d / _known(r.fix_sigma_z_m)) ** 2 for d, r in zip(fix_dz, heights, strict=True)]
    return {
        "available": True,
        "horizontal_error_m": _errors([err(r, r.fused_x_m, r.fused_y_m) for r in fused]),
        "altitude_error_m": _errors([abs(_known(r.fused_alt_m) - r.true_alt_m) for r in fused]),
        "relative_only": {
            "horizontal_error_m": _errors([err(r, r.est_x_m, r.est_y_m) for r in fused]),
            "altitude_error_m": _errors([abs(_known(r.est_alt_m) - r.true_alt_m) for r in fused]),
        },
        "fixes_attempted": len(attempts),
        "fixes_accepted": len(accepted),
        "fixes_with_height": len(heights),
        "fix_error_m": stats(fix_err),
        "fix_height_error_m": stats([abs(d) for d in fix_dz]),
        "fix_normalised_error": {
            "horizontal": float(np.mean(nees_xy)) if nees_xy else None,
            "vertical": float(np.mean(nees_z)) if nees_z else None,
        },
        "refusals": sorted({str(r.fix_reason) for r in attempts if not r.fix_found}),
    }


def science_summary(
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
        "richness": stats([a.richness for a in rated]),
        "steps_overran": sum(1 for st in steps if st["overran"]),
        "onboard_fraction_of_cycle_max": max(fractions) if fractions else None,
    }


def stats(values: list[float]) -> dict[str, float] | None:
    """``{mean, min, max, std}`` of the finite values (``None`` ones skipped), or ``None``
    when there is none."""
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return None
    return {
        "mean": float(arr.mean()),
        "min": float(arr.min()),
        "max": float(arr.max()),
        "std": float(arr.std()),
    }


def scenario_digest(scenario: Scenario) -> str:
    """SHA-256 (hex) of the validated scenario's JSON, overrides applied."""
    text = scenario.model_dump_json()
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    """Write summary.json (indented JSON, a newline at the end)."""
    path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
