"""The science assessment: rule-base choice, the stage's queue and time budget, footprints, ROI."""

from __future__ import annotations

import math

import numpy as np
import pytest
from affine import Affine

from ilp.camera import CameraModel
from ilp.dem import Dem
from ilp.errors import InputError
from ilp.onboard.nav.pose import Pose
from ilp.onboard.science.assess import (
    LEVELS,
    PRIORS_S,
    RichnessModel,
    ScienceStage,
    assess,
    frame_footprint,
    inside_footprint,
    level_block,
    nominal_footprint_cells,
)
from ilp.onboard.science.budget import TimeModel
from ilp.onboard.science.fuzzy import load_system

CELL = 5.0
CAM = CameraModel.from_fov(512, 512, 70.0)
HEIGHT = 2000.0
#: Nadir looking down: camera x east, y south, z down.
NADIR = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])

RELIEF = load_system(
    """
inputs:
  relief_m: {low: [trapezoid, 0, 0, 10, 100], high: [trapezoid, 10, 100, 1000, 1000]}
rules:
  - IF relief_m IS low THEN 0.1
  - IF relief_m IS high THEN 0.9
"""
)
SLOPE = load_system(
    """
inputs:
  relief_m: {any: [trapezoid, 0, 0, 1e6, 1e6]}
  slope_mean_deg: {low: [trapezoid, 0, 0, 1, 20], high: [trapezoid, 1, 20, 90, 90]}
rules:
  - IF slope_mean_deg IS low AND relief_m IS any THEN 0.0
  - IF slope_mean_deg IS high AND relief_m IS any THEN 1.0
"""
)


def _crater_dem(n: int = 400, x0: float = -1000.0, y0: float = 1000.0) -> Dem:
    """A plain with one bowl crater of 600 m in its north-east quarter."""
    rows, cols = np.mgrid[0:n, 0:n].astype(float)
    x, y = x0 + (cols + 0.5) * CELL, y0 - (rows + 0.5) * CELL
    r = np.hypot(x - 500.0, y - 500.0) / 300.0
    z = np.where(r < 1, 120.0 * (r**2 - 1.0), 20.0 * np.exp(-6.0 * (r - 1.0)))
    return Dem(z.astype(np.float32), Affine(CELL, 0, x0, 0, -CELL, y0), None, None)


def test_the_rule_base_with_the_most_known_inputs_rates() -> None:
    model = RichnessModel({"relief": RELIEF, "slope": SLOPE})
    assert model.richness({"relief_m": 500.0, "slope_mean_deg": 30.0}) == (1.0, "slope")
    assert model.richness({"relief_m": 500.0, "slope_mean_deg": math.nan}) == (
        pytest.approx(0.9),
        "relief",
    )
    assert model.richness({"slope_mean_deg": 3.0}) == (pytest.approx(math.nan, nan_ok=True), None)
    with pytest.raises(InputError, match="at least one"):
        RichnessModel({})


def test_assess_runs_the_coarse_level_and_rates_the_tile() -> None:
    a = assess(7, _crater_dem(), None, 12, RichnessModel({"relief": RELIEF}))
    # Without an image, every level but the texture.
    assert a.frame == 7 and a.levels == ("coarse", "ridges", "segments")
    assert a.system == "relief"
    assert a.features["relief_m"] > 80 and 0.8 < a.richness < 0.9
    assert set(a.timings_s) == set(a.levels) and all(t > 0 for t in a.timings_s.values())
    rec = a.record()
    assert rec["richness"] == pytest.approx(a.richness) and rec["levels"] == list(a.levels)
    (crater,) = rec["geometry"]["segments"]["craters"]  # the 600 m bowl, 120 m deep
    assert crater["diameter_m"] == pytest.approx(600.0, rel=0.1)
    assert crater["depth_m"] == pytest.approx(140.0, rel=0.25)
    assert (crater["x_m"], crater["y_m"]) == pytest.approx((500.0, 500.0), abs=30.0)
    assert rec["geometry"]["ridges"]["ridges"]
    with pytest.raises(InputError, match="unknown science levels"):
        assess(7, _crater_dem(), None, 12, RichnessModel({"relief": RELIEF}), ("deep",))


def test_the_footprint_matches_the_camera_at_nadir() -> None:
    pose = Pose(NADIR, np.array([100.0, -50.0, HEIGHT]))
    fp = frame_footprint(CAM, pose, 0.0)
    (x0, y0), (x1, y1) = fp.min(axis=0), fp.max(axis=0)
    wide, tall = CAM.footprint_m(HEIGHT)
    assert x1 - x0 == pytest.approx(wide, rel=1e-3) and y1 - y0 == pytest.approx(tall, rel=1e-3)
    assert (x0 + x1) / 2 == pytest.approx(100.0, abs=1.0)
    assert (y0 + y1) / 2 == pytest.approx(-50.0, abs=1.0)
    with pytest.raises(InputError, match="does not reach the ground"):
        frame_footprint(CAM, pose, HEIGHT + 10.0)


def _stage(slowdown: float = 1.0, max_waiting: int = 8, settle_max: int = 6) -> ScienceStage:
    model = RichnessModel({"slope": SLOPE})
    time_model = TimeModel(LEVELS, PRIORS_S, slowdown=slowdown)
    return ScienceStage(CAM, model, time_model, 12, max_waiting, settle_max)


def test_frames_wait_for_their_tile_then_for_time() -> None:
    """Frames 1 km apart, footprints 2.8 km wide: frame 0's tile is complete once the pair
    ending at frame 3, the first whose footprint misses it, is in the mosaic."""
    dem = _crater_dem()
    stage = _stage(slowdown=20.0)
    image = np.zeros((512, 512), np.uint16)
    for k in range(5):
        pose = Pose(NADIR, np.array([1000.0 * k, 0.0, HEIGHT]))
        assert stage.add(k, image, pose, 0.0) is None
    plenty = lambda: 60.0  # noqa: E731
    stage.pair_in(0, 1)
    stage.pair_in(1, 2)
    assert stage.run(lambda b: dem, plenty) == []  # later pairs still cover frame 0
    stage.pair_in(2, 3)
    assert stage.run(lambda b: dem, lambda: 0.1) == []  # not even the coarse level fits
    assert stage.waiting == [0, 1, 2, 3, 4]
    done = stage.run(lambda b: dem, plenty)
    assert [a.frame for a in done] == [0] and stage.waiting == [1, 2, 3, 4]
    assert all(a.levels == LEVELS and 0.0 <= a.richness <= 1.0 for a in done)
    stage.pair_in(3, 4)
    assert [a.frame for a in stage.run(lambda b: dem, plenty)] == [1]
    rest = stage.flush(lambda b: dem)
    assert [a.frame for a in rest] == [2, 3, 4] and stage.waiting == []


def test_a_hovering_balloon_s_frames_are_ready_after_settle_max_pairs() -> None:
    stage = _stage(settle_max=2)
    image = np.zeros((512, 512), np.uint16)
    pose = Pose(NADIR, np.array([0.0, 0.0, HEIGHT]))  # every footprint the same
    for k in range(4):
        stage.add(k, image, pose, 0.0)
    stage.pair_in(1, 2)
    assert stage.run(lambda b: _crater_dem(), lambda: 60.0) == []
    stage.pair_in(2, 3)
    assert [a.frame for a in stage.run(lambda b: _crater_dem(), lambda: 60.0)] == [0]


def test_the_flight_scale_sets_one_grid_per_level_for_every_tile() -> None:
    cells = nominal_footprint_cells(CAM, HEIGHT, CELL)
    assert cells == pytest.approx(max(CAM.footprint_m(HEIGHT)) / CELL)
    # A footprint of that size, turned 45°, still fits each level's grid.
    assert level_block("coarse", cells) == math.ceil(math.sqrt(2) * cells / 256)
    assert level_block("ridges", cells) == level_block("segments", cells)
    assert level_block("texture", cells) is None and level_block("coarse", None) is None
    with pytest.raises(InputError, match="must be positive"):
        nominal_footprint_cells(CAM, -1.0, CELL)
    with pytest.raises(InputError, match="footprint_cells"):
        level_block("coarse", math.nan)
    # A frame taken higher has a bigger tile, analysed on the same cell.
    low, high = _crater_dem(400), _crater_dem(700, -1750.0, 1750.0)
    for tile in (low, high):
        a = assess(0, tile, None, 12, RichnessModel({"relief": RELIEF}), ("coarse",), cells)
        assert a.products["coarse"].dem.transform.a == level_block("coarse", cells) * CELL


def test_a_full_queue_pushes_its_oldest_frame_out_unassessed() -> None:
    stage = _stage(max_waiting=2)
    image = np.zeros((512, 512), np.uint16)
    pose = Pose(NADIR, np.array([0.0, 0.0, HEIGHT]))
    assert stage.add(0, image, pose, 0.0) is None
    assert stage.add(1, image, pose, 0.0) is None
    out = stage.add(2, image, pose, 0.0)
    assert out is not None and out.frame == 0 and out.levels == () and math.isnan(out.richness)
    assert "no time" in out.reason and stage.waiting == [1, 2]


def test_a_pose_that_does_not_see_the_ground_is_not_queued() -> None:
    stage = _stage()
    up = Pose(np.eye(3), np.array([0.0, 0.0, HEIGHT]))  # looking at the sky
    out = stage.add(0, np.zeros((512, 512), np.uint16), up, 0.0)
    assert out is not None and out.levels == () and "does not reach the ground" in out.reason
    assert stage.waiting == []


def test_a_tile_with_too_few_measured_cells_is_not_rated() -> None:
    stage = _stage()
    pose = Pose(NADIR, np.array([0.0, 0.0, HEIGHT]))
    stage.add(0, np.zeros((512, 512), np.uint16), pose, 0.0)
    empty = Dem(np.full((300, 300), np.nan, np.float32), Affine(CELL, 0, -750, 0, -CELL, 750))
    (a,) = stage.flush(lambda b: empty)
    assert a.levels == () and "0% of its DEM tile" in a.reason


def test_roi_weights_are_highest_over_the_crater() -> None:
    """The crater lies north-east of the nadir point: the image's top-right tiles (camera x
    east, image rows running south) carry the most weight."""
    stage = _stage()
    pose = Pose(NADIR, np.array([0.0, 0.0, HEIGHT]))
    stage.add(0, np.zeros((512, 512), np.uint16), pose, 0.0)
    (a,) = stage.flush(lambda b: _crater_dem())
    assert a.roi is not None and a.roi.shape == (2, 2)
    assert np.unravel_index(np.argmax(a.roi), a.roi.shape) == (0, 1)
    assert a.roi[0, 1] > 2 * a.roi[1, 0]


def test_only_the_cells_inside_a_turned_footprint_are_kept() -> None:
    """A 30°-heading camera: the footprint is a turned square of the camera's size."""
    t = math.radians(30.0)
    turn = np.array([[math.cos(t), -math.sin(t), 0.0], [math.sin(t), math.cos(t), 0.0], [0, 0, 1]])
    pose = Pose(turn @ NADIR, np.array([0.0, 0.0, HEIGHT]))
    fp = frame_footprint(CAM, pose, 0.0)
    side = CAM.footprint_m(HEIGHT)[0]
    n = 1200
    dem = Dem(np.zeros((n, n), np.float32), Affine(CELL, 0, -3000, 0, -CELL, 3000), None, None)
    kept = np.isfinite(inside_footprint(dem, fp).array)
    assert kept.sum() * CELL**2 == pytest.approx(side**2, rel=0.01)
    centre = (3000 // 5, 3000 // 5)  # (0, 0)
    assert kept[centre]
    corner_dir = turn[:2, :2] @ np.array([1.0, 1.0]) / math.sqrt(2)  # along a diagonal
    far = 0.75 * side * corner_dir  # past the corner at 0.707 side
    near = 0.65 * side * corner_dir
    at = lambda p: (int((3000 - p[1]) / CELL), int((p[0] + 3000) / CELL))  # noqa: E731
    assert not kept[at(far)] and kept[at(near)]
