"""The lab rig's survey in the simulator: flown closed loop on the navigator's estimate by the
simulated thrusters, inside the geofence, and its figures (coverage, drift, route following,
the end); route uplinks; scenarios' route sections."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from ilp.errors import ScenarioError
from ilp.messages import RouteUplink
from ilp.record import read_record
from ilp.scenario import load_scenario
from ilp.sim.flight import fly
from ilp.sim.survey import RouteFlight, cross_track_m, footprint_coverage

ROOT = Path(__file__).resolve().parents[2]
LAB = ROOT / "scenarios" / "lab-ptb.yaml"
# 384² frames: a quarter of the lab camera's pixels, the same footprint; about 15 s of flight.
SMALL = ["camera.width=384", "camera.height=384"]


@pytest.fixture(scope="module")
def survey(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("survey")
    fly(load_scenario(LAB, SMALL), out, products="minimal")
    return out


def test_lab_ptb_flies_its_survey_to_the_targets(survey: Path) -> None:
    s = json.loads((survey / "summary.json").read_text())
    route = s["route"]
    assert route["completed"] and route["waypoint_reached"] == route["waypoints_total"] == 4
    assert route["coverage_of_terrain"] >= 0.90
    assert s["estimate"]["drift_pct_of_distance_final"] <= 1.0
    assert route["final_truth_to_last_waypoint_m"] <= 0.05
    # Flown along the plan: the true track within a few cm of the lines, at the speed limit.
    assert route["cross_track_m"]["rms"] <= 0.03 and route["cross_track_m"]["max"] <= 0.08
    assert route["flown_length_m"] == pytest.approx(route["planned_length_m"], rel=0.05)
    # The flight ended on reaching the last waypoint, well before the scenario's cap.
    assert s["frames"] < load_scenario(LAB).frames


def test_the_survey_stays_over_the_terrain_under_the_speed_limit(survey: Path) -> None:
    with (survey / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    xy = np.array([[float(r["true_x_m"]), float(r["true_y_m"])] for r in rows])
    t = np.array([float(r["t_s"]) for r in rows])
    fence = json.loads((survey / "summary.json").read_text())["route"]["geofence"]
    assert np.all((xy[:, 0] >= fence[0]) & (xy[:, 0] <= fence[2]))
    assert np.all((xy[:, 1] >= fence[1]) & (xy[:, 1] <= fence[3]))
    speed = np.hypot(*np.diff(xy, axis=0).T) / np.diff(t)
    assert speed.max() <= 0.02 * 1.02
    # Both survey lines were flown end to end (not just the first leg).
    assert xy[:, 1].min() < -1.4 and xy[:, 1].max() > 1.4
    assert xy[:, 0].min() < -2.8 and xy[:, 0].max() > 2.8
    # Every frame was localised: the loop was closed on the estimate all the way.
    assert all(r["est_x_m"] for r in rows)


def test_the_coverage_is_of_the_terrain_box_and_recomputed_from_the_footprints(
    survey: Path,
) -> None:
    fp = json.loads((survey / "footprints.json").read_text())
    polys = [np.asarray(f["polygon_xy_m"]) for f in fp["footprints"]]
    box = (-4.5, -3.0, 4.5, 3.0)
    cov = footprint_coverage(polys, box, 0.02)
    want = json.loads((survey / "summary.json").read_text())["route"]["coverage_of_terrain"]
    assert cov == pytest.approx(want, abs=0.01)
    # Only the first line's frames: about half the terrain, not more.
    south = [p for p in polys if p[:, 1].mean() < 0]
    assert 0.4 < footprint_coverage(south, box, 0.02) < 0.7


def test_a_scenario_without_a_route_flies_its_fixed_velocity(tmp_path: Path) -> None:
    sc = load_scenario(LAB, [*SMALL, "route.survey=null", "frames=3"])
    assert not sc.route.enabled
    result = fly(sc, tmp_path, products="minimal")
    assert "route" not in result.summary
    vx = [r.true_vx_mps for r in result.rows[1:]]
    assert vx == pytest.approx([0.02] * len(vx), rel=0.02)
    assert "route" not in sc.model_dump()  # its digest is the one before routes existed


def test_route_sections_are_validated() -> None:
    with pytest.raises(ScenarioError, match="thrusters"):
        load_scenario(LAB, ["thrusters.enabled=false"])
    with pytest.raises(ScenarioError, match="not both"):
        load_scenario(LAB, ["route.waypoints_xy_m=[[0, 0]]"])
    with pytest.raises(ScenarioError, match="half_extent_m"):
        load_scenario(LAB, ["terrain.half_extent_m=null"])
    sc = load_scenario(LAB, ["route.survey=null", "route.waypoints_xy_m=[[0, 0], [1, 1]]"])
    assert sc.route.enabled and sc.model_dump()["route"]["waypoints_xy_m"] == [(0, 0), (1, 1)]


def test_waypoints_are_flown_and_a_route_uplink_is_taken(tmp_path: Path) -> None:
    sc = load_scenario(
        LAB, [*SMALL, "route.survey=null", "route.waypoints_xy_m=[[-2.0, -1.5]]", "frames=6"]
    )
    result = fly(sc, tmp_path, products="minimal")
    route = result.summary["route"]
    assert route["completed"] and route["final_truth_to_last_waypoint_m"] <= 0.05
    assert len(result.rows) < 6
    # An uplinked route is taken at the next frame, from where the balloon is; one outside
    # the geofence is refused by name.
    flight = RouteFlight(sc, None, (-3.0, -1.5, 3.1))
    assert not flight.guided
    assert "outside the geofence" in (flight.uplink([(0.0, 9.0)]) or "")
    assert flight.uplink([(0.0, 0.0)]) is None and flight.guided
    flight.after_frame(50.0, (-2.0, -1.5, 3.1))
    assert flight.guidance is not None and flight.guidance.origin == (-2.0, -1.5)
    c = flight.guidance.command(50.0)
    assert c.vx_mps > 0 and c.vy_mps > 0 and c.speed_mps == pytest.approx(0.02)
    no_thrusters = load_scenario(LAB, ["thrusters.enabled=false", "route.survey=null"])
    assert "no thrusters" in (RouteFlight(no_thrusters, None, (0, 0, 0)).uplink([(0, 0)]) or "")
    assert RouteUplink(seq=0, t_s=0.0, command_id=1, waypoints_xy_m=((0.0, 0.0),))


def test_no_geofence_fault_on_the_planned_survey(survey: Path) -> None:
    faults = [m for m in read_record(survey / "flight.mcap") if m.kind == "fault"]
    assert not [f for f in faults if getattr(f, "code", "") == "geofence"]


def test_cross_track_of_points_from_a_polyline() -> None:
    line = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    pts = np.array([[1.0, 0.5], [3.0, 1.0], [-1.0, 0.0], [2.0, 3.0]])
    assert cross_track_m(line, pts) == pytest.approx([0.5, 1.0, 1.0, 1.0])
    assert cross_track_m(line[:1], pts[:1]) == pytest.approx([math.hypot(1.0, 0.5)])


def test_a_balloon_released_outside_the_geofence_is_turned_back_and_says_so(
    tmp_path: Path,
) -> None:
    sc = load_scenario(LAB, [*SMALL, "balloon.start_xy_m=[-4.3, -1.5]", "frames=2"])
    fly(sc, tmp_path, products="minimal")
    faults = [m for m in read_record(tmp_path / "flight.mcap") if m.kind == "fault"]
    fenced = [f for f in faults if getattr(f, "code", "") == "geofence"]
    assert fenced and all(f.severity == "warning" for f in fenced)
    with (tmp_path / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    # Turned back east, into the fence, at the speed limit.
    assert float(rows[1]["true_x_m"]) - float(rows[0]["true_x_m"]) > 0.8
