"""trajectory.csv's record: its fields are the columns, in order, and the writer's cells."""

from __future__ import annotations

import csv
from dataclasses import MISSING, fields
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ilp.messages import quaternion_from_matrix
from ilp.onboard.science.assess import Assessment
from ilp.sim.gondola import R_world_from_nadir_cam
from ilp.sim.run_folder import write_trajectory
from ilp.sim.trajectory import TRAJECTORY_COLUMNS, TrajectoryRow


def _row(**extra: Any) -> TrajectoryRow:
    """A frame's row with its truth only (not localised, no fix, not rated)."""
    required: dict[str, Any] = {f.name: 1.5 for f in fields(TrajectoryRow) if f.default is MISSING}
    required |= {"frame": 3, "utc": "2030-01-01T00:00:00Z", "nav_method": "lost", "fault": ""}
    return TrajectoryRow(**(required | extra))


def test_the_columns_are_the_fields_in_order_but_the_headings() -> None:
    names = [f.name for f in fields(TrajectoryRow)]
    assert TRAJECTORY_COLUMNS == [n for n in names if not n.endswith("_heading_deg")]
    assert TRAJECTORY_COLUMNS[:3] == ["frame", "t_s", "utc"]
    assert TRAJECTORY_COLUMNS[-1] == "science_step"
    assert len(set(TRAJECTORY_COLUMNS)) == len(TRAJECTORY_COLUMNS) == 61


def test_cells_follow_the_columns_and_the_mapping_holds_the_headings_too() -> None:
    row = _row(est_x_m=np.float64(10.0), est_y_m=-2.0, est_heading_deg=90.0)
    assert row.cells() == [getattr(row, c) for c in TRAJECTORY_COLUMNS]
    mapping = row.as_dict()
    assert list(mapping) == [f.name for f in fields(TrajectoryRow)]
    assert mapping["true_heading_deg"] == 1.5 and mapping["est_heading_deg"] == 90.0
    assert mapping["fix_frame"] is None


def test_nav_error_is_true_minus_estimate_or_none() -> None:
    assert _row().nav_error_xy_m() is None
    assert _row(est_x_m=1.0, est_y_m=2.0).nav_error_xy_m() == (0.5, -0.5)


def test_an_assessment_fills_the_science_cells() -> None:
    row = _row()
    a = Assessment(3, float("nan"), ("coarse",), None, features={}, timings_s={})
    row.record_assessment(a, None)
    assert (row.richness, row.science_levels, row.science_system, row.science_step) == (
        None, "coarse", "", None,
    )  # fmt: skip


def test_the_file_writes_nine_digits_and_empty_cells(tmp_path: Path) -> None:
    path = tmp_path / "trajectory.csv"
    write_trajectory(path, [_row(t_s=0.1 + 0.2, est_x_m=np.float64(1 / 3), fix_found=0)])
    text = path.read_text(encoding="utf-8")
    assert text.endswith("\n") and "\r" not in text
    with path.open() as fh:
        (cells,) = list(csv.DictReader(fh))
    assert list(cells) == TRAJECTORY_COLUMNS
    assert (cells["frame"], cells["t_s"], cells["est_x_m"]) == ("3", "0.3", "0.333333333")
    assert (cells["fix_found"], cells["est_y_m"], cells["richness"]) == ("0", "", "")


def test_the_quaternion_is_scipys_to_the_last_bits_with_w_not_negative() -> None:
    rng = np.random.default_rng(5)
    mats = [*Rotation.random(2000, rng=rng).as_matrix()]
    mats += [R_world_from_nadir_cam(h) for h in (0.0, 40.0, 90.0, 180.0, 271.5)]
    for R in mats:
        q = quaternion_from_matrix(R)
        ref = Rotation.from_matrix(R).as_quat(scalar_first=True)
        ref = ref if ref[0] >= 0 else -ref
        assert q[0] >= 0.0
        assert np.allclose(q, ref, rtol=0.0, atol=1e-15) or np.allclose(q, -ref, atol=1e-15)
