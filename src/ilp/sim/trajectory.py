"""trajectory.csv's rows: one record per frame, its truth, its sensor readings and the on-board
estimate (columns, units and meanings in docs/run-folder.md).

:class:`TrajectoryRow` is the record; its fields, in order, are the file's columns
(:data:`TRAJECTORY_COLUMNS`), but for the two headings kept for the summary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from datetime import UTC
from typing import Any

import numpy as np

from ilp.mars import FlightFrame
from ilp.messages import quaternion_from_matrix
from ilp.onboard.nav.pose import Pose
from ilp.onboard.pipeline import FrameResult
from ilp.onboard.science.assess import Assessment
from ilp.sim.sensors import Acquisition

__all__ = ["TRAJECTORY_COLUMNS", "TrajectoryRow"]

#: A field's metadata saying it is not a column of trajectory.csv.
_NOT_A_COLUMN = {"column": False}


@dataclass(kw_only=True)
class TrajectoryRow:
    """One frame of a flight: a row of trajectory.csv (docs/run-folder.md says what each
    column means, in which unit).

    Each field but ``true_heading_deg`` and ``est_heading_deg`` is a column, in the file's
    order; ``None`` is an empty cell (no value: an altimeter drop-out, a frame not localised,
    no fix tried, not rated). The science fields are filled when the frame's assessment is
    made, some frames later (:meth:`record_assessment`).
    """

    # The truth and the sensors.
    frame: int
    t_s: float
    utc: str
    true_x_m: float
    true_y_m: float
    true_alt_m: float
    true_lat_deg: float
    true_lon_deg: float
    true_ground_m: float
    true_height_agl_m: float
    true_vx_mps: float
    true_vy_mps: float
    true_vz_mps: float
    true_qw: float
    true_qx: float
    true_qy: float
    true_qz: float
    true_range_m: float
    altimeter_range_m: float | None
    sun_elevation_deg: float
    sun_azimuth_deg: float
    exposure: float
    cycle_s: float
    nav_method: str
    fault: str
    # The on-board estimate (empty when the frame was not localised).
    est_x_m: float | None = None
    est_y_m: float | None = None
    est_alt_m: float | None = None
    est_lat_deg: float | None = None
    est_lon_deg: float | None = None
    est_qw: float | None = None
    est_qx: float | None = None
    est_qy: float | None = None
    est_qz: float | None = None
    nav_height_agl_m: float | None = None
    # The fused estimate (with a reference DEM on board).
    fused_x_m: float | None = None
    fused_y_m: float | None = None
    fused_alt_m: float | None = None
    fused_sigma_xy_m: float | None = None
    # The absolute fix tried on this frame, if any.
    fix_frame: int | None = None
    fix_found: int | None = None
    fix_x_m: float | None = None
    fix_y_m: float | None = None
    fix_sigma_m: float | None = None
    fix_reason: str | None = None
    fix_first_frame: int | None = None
    fix_last_frame: int | None = None
    fix_window_m: float | None = None
    fix_cov_xx_m2: float | None = None
    fix_cov_xy_m2: float | None = None
    fix_cov_yy_m2: float | None = None
    fix_dz_m: float | None = None
    fix_alt_m: float | None = None
    fix_sigma_z_m: float | None = None
    fix_search_dx_m: float | None = None
    fix_search_dy_m: float | None = None
    fix_search_radius_m: float | None = None
    # The science assessment of the frame.
    richness: float | None = None
    science_levels: str | None = None
    science_system: str | None = None
    science_step: int | None = None
    # Kept for the summary, not written (the quaternions carry them): image-up headings,
    # degrees clockwise from grid north.
    true_heading_deg: float = field(metadata=_NOT_A_COLUMN)
    est_heading_deg: float | None = field(default=None, metadata=_NOT_A_COLUMN)

    @classmethod
    def of(cls, acq: Acquisition, result: FrameResult, plane: FlightFrame) -> TrajectoryRow:
        """A frame's row: its truth and sensor readings (``acq``), what the on-board loop made
        of it (``result``), the estimate's geographic position in ``plane`` (this thread's
        own)."""
        tr = acq.truth
        q = quaternion_from_matrix(tr.R_world_from_cam)
        sun = acq.sun_dir_world
        elev = math.degrees(math.asin(max(-1.0, min(1.0, float(sun[2])))))
        az = math.degrees(math.atan2(float(sun[0]), float(sun[1]))) % 360.0
        row = cls(
            frame=acq.frame.index,
            t_s=round(tr.t_s, 6),
            utc=tr.utc.astimezone(UTC).isoformat().replace("+00:00", "Z"),
            true_x_m=tr.p_cam_in_world[0],
            true_y_m=tr.p_cam_in_world[1],
            true_alt_m=tr.p_cam_in_world[2],
            true_lat_deg=tr.lat_deg,
            true_lon_deg=tr.lon_deg,
            true_ground_m=tr.ground_height_m,
            true_height_agl_m=tr.height_above_ground_m,
            true_vx_mps=tr.v_in_world_mps[0],
            true_vy_mps=tr.v_in_world_mps[1],
            true_vz_mps=tr.v_in_world_mps[2],
            true_qw=q[0],
            true_qx=q[1],
            true_qy=q[2],
            true_qz=q[3],
            true_range_m=acq.true_range_m,
            altimeter_range_m=acq.frame.altimeter_range_m,
            sun_elevation_deg=elev,
            sun_azimuth_deg=az,
            exposure=acq.exposure,
            cycle_s=result.cycle_s,
            true_heading_deg=Pose(tr.R_world_from_cam, tr.p_cam_in_world).heading_deg,
            nav_method=result.nav.method if result.nav is not None else "",
            fault=acq.fault,
        )
        est = result.estimate
        if est is not None:
            p = est.p_cam_in_world
            lat, lon = plane.geographic_from_plane(p[0], p[1])
            qe = quaternion_from_matrix(est.R_world_from_cam)
            row.est_x_m, row.est_y_m, row.est_alt_m = p[0], p[1], p[2]
            row.est_lat_deg, row.est_lon_deg = float(lat), float(lon)
            row.est_qw, row.est_qx, row.est_qy, row.est_qz = qe[0], qe[1], qe[2], qe[3]
            row.est_heading_deg = est.heading_deg
            agl = result.nav.height_agl_m if result.nav is not None else None
            if agl is not None:
                row.nav_height_agl_m = agl
        if result.fused is not None:
            pf = result.fused.pose.p_cam_in_world
            row.fused_x_m, row.fused_y_m, row.fused_alt_m = pf[0], pf[1], pf[2]
            row.fused_sigma_xy_m = float(np.hypot(*result.fused.sigma_position_m[:2]))
        if result.fix is not None:
            fix = result.fix
            row.fix_frame = fix.frame
            row.fix_found = int(fix.result.found)
            row.fix_x_m = fix.xy_m[0] if fix.xy_m is not None else None
            row.fix_y_m = fix.xy_m[1] if fix.xy_m is not None else None
            row.fix_sigma_m = fix.result.sigma_m if fix.result.found else None
            row.fix_reason = fix.result.reason or ""
            row.fix_first_frame, row.fix_last_frame = fix.frames[0], fix.frames[1]
            row.fix_window_m = fix.window_m
            row.fix_search_dx_m, row.fix_search_dy_m = fix.predicted_m[0], fix.predicted_m[1]
            row.fix_search_radius_m = fix.search_radius_m
            if fix.covariance_xy_m2 is not None:
                c = fix.covariance_xy_m2
                row.fix_cov_xx_m2, row.fix_cov_xy_m2, row.fix_cov_yy_m2 = c[0, 0], c[0, 1], c[1, 1]
            if fix.alt_m is not None:
                row.fix_dz_m = fix.result.height_offset_m
                row.fix_alt_m = fix.alt_m
                row.fix_sigma_z_m = fix.sigma_z_m
        return row

    def record_assessment(self, a: Assessment, step: int | None) -> None:
        """The frame's science assessment, made in the cycle of frame ``step`` (``None``:
        after the flight)."""
        self.richness = a.richness if math.isfinite(a.richness) else None
        self.science_levels = "+".join(a.levels)
        self.science_system = a.system or ""
        self.science_step = step

    def nav_error_xy_m(self) -> tuple[float, float] | None:
        """True minus estimated horizontal position (x, y), metres; ``None`` when the frame
        was not localised."""
        if self.est_x_m is None or self.est_y_m is None:
            return None
        return (self.true_x_m - self.est_x_m, self.true_y_m - self.est_y_m)

    def cells(self) -> list[Any]:
        """The values of the columns, in :data:`TRAJECTORY_COLUMNS`' order."""
        return [getattr(self, name) for name in TRAJECTORY_COLUMNS]

    def as_dict(self) -> dict[str, Any]:
        """Every field by name, the headings too: for the callers that read a row as a
        mapping (the relay's store, :meth:`ilp.sim.evaluate.Placement.of`, the progress
        callback of :func:`ilp.sim.flight.fly`)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


#: Columns of trajectory.csv, in order: :class:`TrajectoryRow`'s fields but the headings.
TRAJECTORY_COLUMNS = [f.name for f in fields(TrajectoryRow) if f.metadata.get("column", True)]
