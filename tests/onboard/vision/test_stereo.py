"""Dense stereo on two consecutive simulated frames with their true poses."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from ilp.errors import InputError
from ilp.onboard.mapping.grid import grid_ortho, grid_points, snap_bounds
from ilp.onboard.vision.stereo import StereoConfig, dense_points, rectify_pair
from ilp.scenario import load_scenario
from ilp.sim.sensors import Acquisition, SimSensors
from ilp.sim.world import World

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def pair() -> tuple[Acquisition, Acquisition]:
    scenario = load_scenario(
        ROOT / "scenarios" / "mars-default.yaml", ["camera.width=512", "camera.height=512"]
    )
    world = World(scenario)
    sensors = SimSensors(world)
    first = sensors.acquire()
    world.advance_to(84.0)
    return first, sensors.acquire()


def _truth_at(acq: Acquisition, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    truth = acq.window.heights
    txs, tys = truth.cell_centers()
    interp = RegularGridInterpolator(
        (tys[::-1], txs), truth.as_float()[::-1], bounds_error=False, fill_value=np.nan
    )
    return np.asarray(interp(np.column_stack([y, x])))


def _pose(acq: Acquisition) -> tuple[np.ndarray, np.ndarray]:
    return acq.truth.R_world_from_cam, acq.truth.p_cam_in_world


def test_dem_from_true_poses_meets_accuracy_and_completeness(
    pair: tuple[Acquisition, Acquisition],
) -> None:
    a1, a2 = pair
    # The search spans the relief as the DEM builder bounds it from the pair's interest
    # points: here the true heights where the two frames overlap (found from a first pass on
    # the altimeter's default range), widened as the builder widens them.
    first = dense_points(a1.frame, a2.frame, _pose(a1), _pose(a2))
    tz = _truth_at(a1, first.points[:, 0], first.points[:, 1])
    lo, hi = (float(v) for v in np.nanpercentile(tz, [1.0, 99.0]))
    margin = 0.25 * (hi - lo) + 0.02 * (a1.truth.p_cam_in_world[2] - lo)
    pts = dense_points(a1.frame, a2.frame, _pose(a1), _pose(a2), (lo - margin, hi + margin))
    assert len(pts) >= len(first)
    assert pts.baseline_m / pts.height_m == pytest.approx(0.32, abs=0.1)
    assert pts.points.shape == (len(pts), 3) and pts.uv1.shape == (len(pts), 2)
    assert pts.sigma_z.shape == pts.intensity.shape == (len(pts),)
    # σz = (H/B) · GSD · σd for a nadir pair.
    expected = pts.height_m / pts.baseline_m * pts.gsd_m * 0.3
    assert np.median(pts.sigma_z) == pytest.approx(expected, rel=0.1)
    assert np.all((pts.uv1 >= -0.5) & (pts.uv1 <= 511.5))
    assert 0.0 < np.median(pts.intensity) < 1.0

    cell = 2.0 * pts.gsd_m
    xy = pts.points[:, :2]
    bounds = snap_bounds((*xy.min(axis=0), *xy.max(axis=0)), cell)
    tile = grid_points(pts.points, pts.sigma_z, bounds, cell, correlation_m=pts.correlation_m)
    ortho = grid_ortho(pts.points, pts.intensity, bounds, cell)
    assert ortho.image.shape == tile.shape

    xs, ys = tile.dem.cell_centers()
    gx, gy = np.meshgrid(xs, ys)
    zt = _truth_at(a1, gx.ravel(), gy.ravel()).reshape(gx.shape)
    # The overlap: cells whose true ground point lies inside both frames.
    ground = np.column_stack([gx.ravel(), gy.ravel(), zt.ravel()])
    overlap = np.isfinite(zt.ravel())
    cam = a1.frame.camera
    for acq in (a1, a2):
        R, p = _pose(acq)
        uv = cam.project((ground - p) @ R)
        overlap &= np.all((uv >= 0.0) & (uv <= 511.0), axis=1)
    overlap = overlap.reshape(gx.shape)
    valid = tile.valid & overlap
    assert valid.sum() / overlap.sum() >= 0.9
    err = (tile.dem.array - zt)[valid]
    rmse = float(np.sqrt(np.mean(err**2)))
    assert rmse <= 2.0 * pts.gsd_m
    z = err / tile.sigma[valid]
    assert 0.5 < np.std(z) < 1.5


def test_sparse_points_recover_the_edge_of_the_overlap(
    pair: tuple[Acquisition, Acquisition],
) -> None:
    a1, a2 = pair
    # The altimeter's default search (± 15 % of the range) is far wider than the relief: its
    # segment leaves frame 2 over a wide band along the overlap's edge, where matches are
    # dropped. 300 points of known height (the truth here, the triangulated tracks in flight)
    # bound each pixel's disparity and give that band back, with no loss of accuracy.
    wide = dense_points(a1.frame, a2.frame, _pose(a1), _pose(a2))
    pick = np.random.default_rng(0).choice(len(wide), 300, replace=False)
    xy = wide.points[pick, :2]
    sparse = np.column_stack([xy, _truth_at(a1, xy[:, 0], xy[:, 1])])
    sparse = sparse[np.isfinite(sparse[:, 2])]
    env = dense_points(a1.frame, a2.frame, _pose(a1), _pose(a2), sparse_points_world=sparse)
    assert env.info["num_disparities"] == wide.info["num_disparities"]  # the same search
    assert env.info["matched_fraction"] >= wide.info["matched_fraction"] + 0.05
    for pts in (wide, env):
        err = pts.points[:, 2] - _truth_at(a1, pts.points[:, 0], pts.points[:, 1])
        assert float(np.sqrt(np.nanmean(err**2))) <= 2.0 * pts.gsd_m


def test_bad_input_raises(pair: tuple[Acquisition, Acquisition]) -> None:
    a1, a2 = pair
    with pytest.raises(InputError, match="baseline"):
        dense_points(a1.frame, a1.frame, _pose(a1), _pose(a1))
    with pytest.raises(InputError, match="rotation"):
        dense_points(a1.frame, a2.frame, (np.eye(3) * 2.0, a1.truth.p_cam_in_world), _pose(a2))
    with pytest.raises(InputError, match="3×3"):
        dense_points(a1.frame, a2.frame, (np.eye(2), np.zeros(3)), _pose(a2))
    with pytest.raises(InputError, match="altimeter"):
        no_range = dataclasses.replace(a1.frame, altimeter_range_m=None)
        rectify_pair(no_range, a2.frame, _pose(a1), _pose(a2))
    with pytest.raises(InputError, match="uint16"):
        bad = dataclasses.replace(a1.frame, image=a1.frame.image.astype(np.float32))
        dense_points(bad, a2.frame, _pose(a1), _pose(a2))
    with pytest.raises(InputError, match="reaches the cameras"):
        dense_points(a1.frame, a2.frame, _pose(a1), _pose(a2), height_range_m=(-100.0, 1e4))
    with pytest.raises(InputError, match="block_size"):
        StereoConfig(block_size=4)
