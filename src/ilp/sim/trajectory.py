"""trajectory.csv's rows: one per frame, its truth, its sensor readings and the on-board
estimate (columns, units and meanings in docs/run-folder.md).
"""

from __future__ import annotations

import math
from datetime import UTC
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ilp.mars import FlightFrame
from ilp.onboard.nav.pose import Pose
from ilp.onboard.pipeline import FrameResult
from ilp.onboard.science.assess import Assessment
from ilp.sim.sensors import Acquisition

__all__ = ["TRAJECTORY_COLUMNS", "add_assessment", "trajectory_row"]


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


def trajectory_row(acq: Acquisition, result: FrameResult, plane: FlightFrame) -> dict[str, Any]:
    """A frame's row: its truth and sensor readings (``acq``), what the on-board loop made of
    it (``result``), the estimate's geographic position in ``plane`` (this thread's own)."""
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


def add_assessment(by_frame: dict[int, dict[str, Any]], a: Assessment, step: int | None) -> None:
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
