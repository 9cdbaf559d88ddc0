"""The guidance of the lab rig: the lawnmower planner, the geofence and the law, flown on an
ideal kinematic balloon with the estimate given once per frame cycle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ilp.errors import InputError
from ilp.onboard.guidance import (
    Geofence,
    Guidance,
    GuidanceConfig,
    Route,
    lawnmower,
    line_spacing,
)

TERRAIN = (-4.5, -3.0, 4.5, 3.0)


def _fly(
    guidance: Guidance,
    start: tuple[float, float],
    cycle_s: float = 52.0,
    estimate_error: tuple[float, float] = (0.0, 0.0),
    t_max_s: float = 5000.0,
) -> tuple[list[tuple[float, float]], float]:
    """Fly on ideal kinematics: the balloon moves at the commanded velocity; the estimate is
    the truth plus a fixed error, once per cycle. Returns the true track and the end time."""
    p = [start[0], start[1]]
    track = [(p[0], p[1])]
    t = 0.0
    while t < t_max_s:
        guidance.fix(t, p[0] + estimate_error[0], p[1] + estimate_error[1])
        if guidance.done:
            break
        for c in guidance.schedule(t, t + cycle_s):
            assert c.speed_mps <= guidance.config.speed_mps * (1 + 1e-12)
            p[0] += c.vx_mps * guidance.config.period_s
            p[1] += c.vy_mps * guidance.config.period_s
            track.append((p[0], p[1]))
        t += cycle_s
    return track, t


def test_line_spacing_is_the_footprint_less_the_side_overlap() -> None:
    assert line_spacing(3.5, 0.2) == pytest.approx(2.8)
    assert line_spacing(3.5, 0.0) == 3.5
    for bad in ((0.0, 0.2), (3.5, 1.0), (3.5, -0.1), (math.nan, 0.1)):
        with pytest.raises(InputError):
            line_spacing(*bad)


def test_lawnmower_over_the_mock_terrain() -> None:
    route = lawnmower(TERRAIN, 3.0, 1.5, start=(-3.0, -1.5))
    assert route.waypoints == ((-3.0, -1.5), (3.0, -1.5), (3.0, 1.5), (-3.0, 1.5))
    assert route.length_m() == pytest.approx(15.0)
    # From the corner nearest the start, whichever it is.
    route = lawnmower(TERRAIN, 3.0, 1.5, start=(4.0, 2.9))
    assert route.waypoints[0] == (3.0, 1.5)
    assert route.waypoints[-1] == (3.0, -1.5)


def test_lawnmower_lines_are_evenly_spaced_within_the_spacing() -> None:
    route = lawnmower(TERRAIN, 1.0, 0.5, start=(-4.0, -2.5))
    pts = np.array(route.waypoints)
    ys = np.unique(pts[:, 1])
    assert len(ys) == math.ceil(5.0 / 1.0) + 1
    assert np.allclose(np.diff(ys), 1.0)
    assert pts[:, 0].min() == -4.0 and pts[:, 0].max() == 4.0
    # Boustrophedon: every line reverses the last one's direction.
    dx = pts[1::2, 0] - pts[0::2, 0]
    assert np.all(np.sign(dx[1:]) == -np.sign(dx[:-1]))
    # A spacing that does not divide the span: lines closer than asked, never farther.
    ys = np.unique(np.array(lawnmower(TERRAIN, 2.2, 0.5).waypoints)[:, 1])
    assert np.diff(ys).max() <= 2.2 and len(ys) == 4


def test_lawnmower_of_a_tall_box_flies_north_and_a_thin_one_flies_one_line() -> None:
    route = lawnmower((0.0, 0.0, 2.0, 10.0), 1.0, 0.5)
    pts = np.array(route.waypoints)
    assert np.all(pts[0::2, 0] == pts[1::2, 0])  # lines along y
    assert len(np.unique(pts[:, 0])) == 2
    one = lawnmower((0.0, 0.0, 8.0, 3.0), 1.0, 1.5)
    assert one.waypoints == ((1.5, 1.5), (6.5, 1.5))


def test_lawnmower_refuses_what_does_not_fit() -> None:
    with pytest.raises(InputError, match="leaves nothing"):
        lawnmower(TERRAIN, 3.0, 3.5)
    with pytest.raises(InputError, match="spacing_m"):
        lawnmower(TERRAIN, 0.0, 1.0)
    with pytest.raises(InputError, match="bounds"):
        lawnmower((1.0, 0.0, 0.0, 1.0), 1.0, 0.0)
    with pytest.raises(InputError, match="at least one"):
        Route(())


def test_geofence_turns_back_what_would_leave_it() -> None:
    fence = Geofence.inset(TERRAIN, 0.5)
    assert fence.bounds == (-4.0, -2.5, 4.0, 2.5)
    assert fence.contains((0.0, 0.0)) and not fence.contains((4.1, 0.0))
    # Inside and staying inside: unchanged.
    assert fence.turn_back((0.0, 0.0), (0.02, 0.01), 1.0, 0.02) == ((0.02, 0.01), False)
    # At the edge and heading out: the outward component is dropped, the other kept.
    assert fence.turn_back((3.99, 0.0), (0.02, 0.01), 1.0, 0.02) == ((0.0, 0.01), True)
    # Outside: back in at the speed limit.
    assert fence.turn_back((0.0, -2.6), (0.0, -0.01), 1.0, 0.02) == ((0.0, 0.02), True)
    with pytest.raises(InputError):
        Geofence.inset(TERRAIN, 3.0)


def test_the_survey_is_flown_to_its_last_waypoint_on_the_line() -> None:
    route = lawnmower(TERRAIN, 3.0, 1.5, start=(-2.5, 0.0))
    g = Guidance(route, (-2.5, 0.0, 3.1), Geofence.inset(TERRAIN, 0.5))
    track, t_end = _fly(g, (-2.5, 0.0))
    assert g.done and g.waypoint == len(route.waypoints) - 1
    end = track[-1]
    assert math.hypot(end[0] - route.last[0], end[1] - route.last[1]) <= g.config.waypoint_radius_m
    # At the speed limit most of the way: the 16.6 m route in well under twice its flat time.
    assert t_end < 1.5 * route.length_m((-2.5, 0.0)) / g.config.speed_mps
    assert g.drain_faults() == []
    # The track keeps to the planned lines once on them (the corners are cut by < lookahead).
    pts = np.array(track)
    on_first_line = pts[(pts[:, 0] > -2.0) & (pts[:, 0] < 2.0) & (pts[:, 1] < 0)]
    assert len(on_first_line) > 100
    assert np.abs(on_first_line[:, 1] + 1.5).max() < 2e-3


def test_the_law_steers_back_to_the_line_and_saturates() -> None:
    g = Guidance(Route(((5.0, 0.0),)), (0.0, 0.0, 3.0), config=GuidanceConfig(period_s=1.0))
    g.fix(0.0, 1.0, 0.3)  # 30 cm off the line
    c = g.command(0.0)
    assert c.speed_mps == pytest.approx(0.02)
    assert c.vy_mps < 0 < c.vx_mps
    # Near the waypoint: proportional, under the limit.
    g.fix(10.0, 4.9, 0.0)
    c = g.command(10.0)
    assert c.vx_mps == pytest.approx(0.05 * 0.1)


def test_the_last_waypoint_is_reached_only_on_an_estimate() -> None:
    g = Guidance(Route(((0.1, 0.0),)), (0.0, 0.0, 3.0))
    for c in g.schedule(0.0, 120.0):
        assert not c.done
    # Dead reckoning got there; only a fix confirms it.
    assert not g.done
    g.fix(120.0, 0.03, 0.0)  # the estimate says it is 7 cm short
    assert not g.done
    c = g.command(120.0)
    assert c.vx_mps > 0
    g.fix(200.0, 0.095, 0.001)
    assert g.done and g.command(200.0).done


def test_flown_on_a_biased_estimate_it_ends_off_by_the_bias() -> None:
    # Closed loop on the estimate: the truth ends where the estimate's error puts it.
    route = Route(((1.0, 0.0), (1.0, 1.0)))
    g = Guidance(route, (0.0, 0.0, 3.0))
    track, _ = _fly(g, (0.0, 0.0), estimate_error=(0.05, 0.0))
    assert g.done
    assert track[-1][0] == pytest.approx(0.95, abs=0.021)


def test_height_is_held_about_the_release_altitude() -> None:
    g = Guidance(Route(((1.0, 0.0),)), (0.0, 0.0, 3.0))
    g.fix(0.0, 0.0, 0.0, 2.9)
    assert g.command(0.0).vz_mps == pytest.approx(0.05 * 0.1)
    g.fix(1.0, 0.0, 0.0, 1.0)
    assert g.command(1.0).vz_mps == pytest.approx(0.02)  # saturated
    g.fix(2.0, 0.0, 0.0, 3.0)
    assert g.command(2.0).vz_mps == 0.0


def test_the_geofence_turns_a_stray_balloon_back_and_says_so() -> None:
    fence = Geofence.inset(TERRAIN, 0.5)
    g = Guidance(Route(((3.9, 0.0),)), (3.0, 0.0, 3.0), fence)
    g.fix(0.0, 4.2, 0.0)  # the estimate puts it outside (a gust, a bad start)
    c = g.command(0.0)
    assert c.fenced and c.vx_mps == pytest.approx(-0.02)
    faults = g.drain_faults()
    assert len(faults) == 1 and "geofence" in faults[0]
    assert g.drain_faults() == []
    with pytest.raises(InputError, match="outside the geofence"):
        Guidance(Route(((4.2, 0.0),)), (0.0, 0.0, 3.0), fence)


def test_a_new_route_is_flown_from_where_the_balloon_is() -> None:
    g = Guidance(Route(((1.0, 0.0),)), (0.0, 0.0, 3.0), Geofence.inset(TERRAIN, 0.5))
    g.fix(0.0, 0.5, 0.0)
    g.reroute(Route(((0.5, 1.0),)), 0.0)
    assert g.origin == (0.5, 0.0) and g.waypoint == 0 and not g.done
    c = g.command(0.0)
    assert c.vy_mps == pytest.approx(0.02) and abs(c.vx_mps) < 1e-12
    with pytest.raises(InputError, match="outside the geofence"):
        g.reroute(Route(((9.0, 0.0),)), 1.0)
    with pytest.raises(InputError, match="time went back"):
        g.command(-1.0)
