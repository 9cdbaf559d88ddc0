"""The DEM builder on simulated frames: pairs fused into the mosaic, refused pairs skipped."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from ilp.onboard.mapping.builder import DemBuilder
from ilp.onboard.nav.pose import Pose
from ilp.scenario import load_scenario
from ilp.sim.evaluate import tile_error
from ilp.sim.sensors import Acquisition, SimSensors
from ilp.sim.world import World

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def flight() -> tuple[World, list[Acquisition]]:
    scenario = load_scenario(
        ROOT / "scenarios" / "mars-default.yaml", ["camera.width=512", "camera.height=512"]
    )
    world = World(scenario)
    sensors = SimSensors(world)
    acqs = []
    for t in (0.0, 84.0, 168.0):
        world.advance_to(t)
        acqs.append(sensors.acquire())
    return world, acqs


def _pose(acq: Acquisition) -> Pose:
    return Pose(acq.truth.R_world_from_cam, acq.truth.p_cam_in_world)


def _builder(world: World, lag: int = 0) -> DemBuilder:
    gsd = world.camera.gsd_m(world.scenario.balloon.float_height_m)
    return DemBuilder(world.camera, 2.0 * gsd, world.frame.crs, lag=lag)


def test_pairs_fuse_into_the_mosaic_within_two_gsd(flight: tuple[World, list[Acquisition]]) -> None:
    world, acqs = flight
    builder = _builder(world)
    assert builder.step(acqs[0].frame, _pose(acqs[0])) is None  # no pair yet
    gsd = world.camera.gsd_m(acqs[0].truth.height_above_ground_m)
    for acq in acqs[1:]:
        pair = builder.step(acq.frame, _pose(acq))
        assert pair is not None and pair.tile is not None and pair.reason == ""
        assert pair.points > 10_000 and pair.matched_fraction > 0.8
        assert set(pair.timings_s) == {"stereo_s", "grid_s", "mosaic_s"}
        err = tile_error(pair.tile.dem, pair.tile.valid & ~pair.tile.filled, world.terrain)
        assert err is not None and err.rmse_m <= 2.0 * gsd
    assert builder.pairs == 2 and builder.mosaic.tiles_added == 2
    products = builder.mosaic.to_products()
    assert products.dem.valid.any() and (products.dem.count[products.dem.valid] >= 1).all()


def test_no_pose_and_restart_break_the_chain(flight: tuple[World, list[Acquisition]]) -> None:
    world, acqs = flight
    builder = _builder(world)
    builder.step(acqs[0].frame, _pose(acqs[0]))
    assert builder.step(acqs[1].frame, None) is None  # a lost frame is left out
    assert builder.step(acqs[1].frame, _pose(acqs[1]), restart=True) is None
    pair = builder.step(acqs[2].frame, _pose(acqs[2]))
    assert pair is not None and (pair.reference_index, pair.index) == (1, 2)


def test_refused_pair_is_recorded_and_leaves_the_mosaic_alone(
    flight: tuple[World, list[Acquisition]],
) -> None:
    world, acqs = flight
    builder = _builder(world)
    pair = builder.add_pair(acqs[0].frame, _pose(acqs[0]), acqs[0].frame, _pose(acqs[0]))
    assert pair.tile is None and "baseline" in pair.reason
    assert builder.skipped == [(0, pair.reason)]
    assert builder.mosaic.tiles_added == 0 and builder.mosaic.chunk_keys == []


def test_altimeter_dropout_uses_the_last_ground_height(
    flight: tuple[World, list[Acquisition]],
) -> None:
    world, acqs = flight
    builder = _builder(world)
    builder.step(acqs[0].frame, _pose(acqs[0]))
    dropped = dataclasses.replace(acqs[1].frame, altimeter_range_m=None)
    builder.step(dropped, _pose(acqs[1]))
    pair = builder.step(acqs[2].frame, _pose(acqs[2]))  # frame 1, the reference, has no range
    assert pair is not None and pair.tile is not None, pair and pair.reason


def test_a_pair_waits_for_the_adjusted_poses(flight: tuple[World, list[Acquisition]]) -> None:
    world, acqs = flight
    builder = _builder(world, lag=1)
    true = {a.frame.index: _pose(a) for a in acqs}
    # Real-time poses 20 m and 0.5° off; the adjustment "refines" them to the truth.
    off = {i: p.perturbed([20.0, 0.0, 0.0, 0.0, 0.0087, 0.0]) for i, p in true.items()}
    assert builder.step(acqs[0].frame, off[0], adjusted=true) is None
    assert builder.step(acqs[1].frame, off[1], adjusted=true) is None  # pair (0, 1) waits
    pair = builder.step(acqs[2].frame, off[2], adjusted=true)
    assert pair is not None and (pair.reference_index, pair.index) == (0, 1)
    assert pair.geometry == "adjusted" and pair.tile is not None
    gsd = world.camera.gsd_m(acqs[0].truth.height_above_ground_m)
    err = tile_error(pair.tile.dem, pair.tile.valid & ~pair.tile.filled, world.terrain)
    assert err is not None and err.rmse_m <= 2.0 * gsd  # built at the adjusted (true) poses
    # The flight ends: the last pair is built with the poses the navigator still holds;
    # without them, with the real-time ones.
    (last,) = builder.finish(adjusted={0: true[0]})
    assert (last.reference_index, last.index) == (1, 2) and last.geometry == "real-time"
    assert builder.finish() == [] and builder.pairs == 2
