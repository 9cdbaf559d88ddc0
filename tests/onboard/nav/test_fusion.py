"""Fusion of a drifting relative chain with absolute fixes: synthetic flights, known truth."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from _synthetic_flight import STEP_M, chain, fix, horizontal_m, truth
from ilp.errors import InputError
from ilp.onboard.nav.fusion import FusionConfig, PoseFusion, PositionFix
from ilp.onboard.nav.pose import Pose

FIX_SIGMA_M = 100.0  # a fix to a fifth of a MOLA cell


def _fly(
    n: int = 251, every: int = 12, seed: int = 1
) -> tuple[list[Pose], list[Pose], PoseFusion, list[float], list[float], list[float]]:
    rng = np.random.default_rng(seed)
    true = truth(n)
    nav = chain(true, rng, FusionConfig())
    fusion = PoseFusion(true[0])
    fused_err, sigma, nav_err = [], [], []
    for k in range(n):
        measured = fix(true[k], rng, FIX_SIGMA_M) if k > 0 and k % every == 0 else None
        est = fusion.add_frame(k, nav[k], fix=measured)
        assert est is not None
        fused_err.append(horizontal_m(est.pose, true[k]))
        sigma.append(float(np.hypot(*est.sigma_position_m[:2])))
        nav_err.append(horizontal_m(nav[k], true[k]))
    return true, nav, fusion, fused_err, sigma, nav_err


@pytest.fixture(scope="module")
def flight() -> tuple[list[Pose], list[Pose], PoseFusion, list[float], list[float], list[float]]:
    return _fly()


def test_fixes_bound_the_error_while_the_chain_drifts(
    flight: tuple[list[Pose], list[Pose], PoseFusion, list[float], list[float], list[float]],
) -> None:
    true, _, _, fused_err, _, nav_err = flight
    travelled = STEP_M * (len(true) - 1)
    assert travelled >= 200e3
    # The bound: one MOLA cell (463 m) everywhere, online (no later frame used).
    assert max(fused_err) <= 463.0, max(fused_err)
    # The chain alone drifts past it, and keeps drifting.
    assert nav_err[-1] > 463.0 and nav_err[-1] > 2.0 * max(fused_err[-50:])
    assert np.mean(nav_err[-50:]) > 3.0 * np.mean(nav_err[:50])


def test_the_fused_sigma_is_honest(
    flight: tuple[list[Pose], list[Pose], PoseFusion, list[float], list[float], list[float]],
) -> None:
    # Over several flights the squared horizontal error averages to the variance the fusion
    # states (σx² + σy²): within a factor of two either way (the frames of one flight are
    # strongly correlated, so a single flight says little).
    ratios = []
    for seed in range(2, 8):
        _, _, _, err, sig, _ = _fly(seed=seed)
        ratios.append(np.mean((np.array(err[1:]) / np.array(sig[1:])) ** 2))
    assert 0.5 <= float(np.mean(ratios)) <= 2.0, ratios
    assert flight[2].estimate(100).fixes == 250 // 12  # every fix of the flight so far


def test_isam2_agrees_with_a_batch_solve_from_the_chain(
    flight: tuple[list[Pose], list[Pose], PoseFusion, list[float], list[float], list[float]],
) -> None:
    # An independent optimiser (batch Levenberg–Marquardt over the same factors, started from
    # the drifting chain, not from iSAM2's answer) reaches the same smoothed trajectory.
    _, nav, fusion, *_ = flight
    graph = fusion.graph()
    start = gtsam.Values()
    for k, pose in zip(fusion.frames, nav, strict=True):
        start.insert(
            gtsam.symbol("x", k),
            gtsam.Pose3(gtsam.Rot3(pose.R_world_from_cam), pose.p_cam_in_world),
        )
    batch = gtsam.LevenbergMarquardtOptimizer(graph, start).optimize()
    ours = gtsam.Values()
    for k, p in zip(fusion.frames, fusion.trajectory(), strict=True):
        ours.insert(
            gtsam.symbol("x", k), gtsam.Pose3(gtsam.Rot3(p.R_world_from_cam), p.p_cam_in_world)
        )
    # The same cost at both (the optimum is flat along directions a fix of σ 100 m leaves
    # loose), and the same track to a tenth of each frame's σ.
    assert graph.error(ours) == pytest.approx(graph.error(batch), rel=1e-6)
    for k in fusion.frames[::10]:
        gap = np.linalg.norm(
            ours.atPose3(gtsam.symbol("x", k)).translation()
            - batch.atPose3(gtsam.symbol("x", k)).translation()
        )
        assert gap <= 0.1 * float(np.hypot(*fusion.estimate(k).sigma_position_m[:2]))


def test_a_late_fix_of_an_earlier_frame_equals_one_given_on_time() -> None:
    # A fix of a mosaic window arrives frames after the window's centre frame: added then, it
    # gives the same smoothed track as the same fix given with its frame.
    rng = np.random.default_rng(4)
    true = truth(60)
    nav = chain(true, rng, FusionConfig())
    fixes = {k: fix(true[k], rng, FIX_SIGMA_M) for k in (12, 24, 36, 48)}
    on_time, late = PoseFusion(true[0]), PoseFusion(true[0])
    for k in range(60):
        on_time.add_frame(k, nav[k], fix=fixes.get(k))
        late.add_frame(k, nav[k])
        if k - 6 in fixes:
            newest = late.add_fix(k - 6, fixes[k - 6])
            assert newest.index == k and newest.fixes == len([j for j in fixes if j <= k - 6])
    for a, b in zip(on_time.trajectory(), late.trajectory(), strict=True):
        assert horizontal_m(a, b) < 0.5
    assert horizontal_m(late.estimate(59).pose, true[59]) < 463.0
    with pytest.raises(InputError, match="not in the fusion graph"):
        late.add_fix(99, fixes[12])


def test_a_lost_frame_gets_no_node_and_the_chain_goes_on() -> None:
    true = truth(6)
    fusion = PoseFusion(true[0])
    for k in (0, 1):
        fusion.add_frame(k, true[k])
    assert fusion.add_frame(2, None) is None
    est = fusion.add_frame(3, true[3], predicted=True)
    assert est is not None and fusion.frames == [0, 1, 3]
    assert horizontal_m(est.pose, true[3]) < 1e-6  # exact steps stay exact
    # A motion-model step (σ 5 % of its 1.6 km) is weighted far more loosely than a measured
    # one (0.2 % of 800 m on top of the 10 m prior).
    assert est.sigma_position_m[0] > 5.0 * fusion.estimate(1).sigma_position_m[0]


def test_bad_input_is_refused() -> None:
    true = truth(3)
    fusion = PoseFusion(true[0])
    fusion.add_frame(0, true[0])
    with pytest.raises(InputError, match="increase"):
        fusion.add_frame(0, true[0])
    with pytest.raises(InputError, match="no pose"):
        fusion.add_frame(1, None, fix=fix(true[1], np.random.default_rng(0), FIX_SIGMA_M))
    with pytest.raises(InputError, match="not in the fusion graph"):
        fusion.estimate(7)
    with pytest.raises(InputError, match="positive definite"):
        PositionFix((0.0, 0.0), ((1.0, 2.0), (2.0, 1.0)))
    with pytest.raises(InputError, match="come together"):
        PositionFix((0.0, 0.0), ((1.0, 0.0), (0.0, 1.0)), z_m=3.0)
    with pytest.raises(InputError, match="drift_frac"):
        FusionConfig(drift_frac=0.0)
    with pytest.raises(InputError, match="vertical_drift_frac"):
        FusionConfig(vertical_drift_frac=-0.01)


def _altitude_flight(config: FusionConfig, n: int = 251, seed: int = 5) -> tuple[float, ...]:
    """|Altitude error| of the fused estimate (max, mean) and of the chain (max) over a
    synthetic flight whose chain climbs away at 0.3 % of the distance (the default flight's
    measured run), with a fix of x, y (σ 30 m) and z (σ 12 m) every 15 frames."""
    rng = np.random.default_rng(seed)
    true = truth(n)
    base = chain(true, rng, config)
    nav = [
        Pose(p.R_world_from_cam, p.p_cam_in_world + np.array([0.0, 0.0, 0.003 * STEP_M * k]))
        for k, p in enumerate(base)
    ]
    fusion = PoseFusion(true[0], config)
    fused_dz, nav_dz = [], []
    for k in range(n):
        measured = None
        if k > 0 and k % 15 == 0:
            xy = fix(true[k], rng, 30.0)
            z = float(true[k].p_cam_in_world[2] + rng.normal(0.0, 12.0))
            measured = PositionFix(xy.xy_m, xy.covariance_xy_m2, z_m=z, sigma_z_m=12.0)
        est = fusion.add_frame(k, nav[k], fix=measured)
        assert est is not None
        fused_dz.append(abs(est.pose.p_cam_in_world[2] - true[k].p_cam_in_world[2]))
        nav_dz.append(abs(nav[k].p_cam_in_world[2] - true[k].p_cam_in_world[2]))
    return max(fused_dz), float(np.mean(fused_dz)), max(nav_dz)


def test_height_fixes_bound_the_altitude() -> None:
    # The chain's altitude runs away (0.3 % of 200 km: 600 m); a height fix each 12 km keeps
    # the fused altitude, online, within a fifth of that at every frame (the chain climbs
    # 36 m between two fixes).
    fused_max, fused_mean, chain_max = _altitude_flight(FusionConfig())
    assert chain_max >= 500.0
    assert fused_max <= 0.2 * chain_max, (fused_max, chain_max)
    assert fused_mean <= 40.0, fused_mean
    # With the horizontal drift model on the vertical too (0.2 % a step, a fine random walk),
    # the chain weighs more than it is worth against the fixes and the altitude lags more.
    _, lagging_mean, _ = _altitude_flight(FusionConfig(vertical_drift_frac=0.002))
    assert fused_mean < 0.8 * lagging_mean, (fused_mean, lagging_mean)


def test_a_fix_without_a_height_leaves_the_altitude_to_the_chain() -> None:
    true = truth(13)
    nav = [
        Pose(p.R_world_from_cam, p.p_cam_in_world + np.array([0.0, 0.0, 100.0 * (k > 0)]))
        for k, p in enumerate(true)
    ]
    flat, fixed = PoseFusion(true[0]), PoseFusion(true[0])
    for k in range(13):
        flat.add_frame(k, nav[k])
        fixed.add_frame(k, nav[k])
    xy = fix(true[6], np.random.default_rng(0), 10.0)
    z_flat = flat.add_fix(6, xy).pose.p_cam_in_world[2]
    with_z = PositionFix(xy.xy_m, xy.covariance_xy_m2, z_m=2000.0, sigma_z_m=5.0)
    z_fixed = fixed.add_fix(6, with_z).pose.p_cam_in_world[2]
    # The chain's jump of 100 m at the first step is what a height fix removes.
    assert z_flat == pytest.approx(2100.0, abs=5.0)
    assert z_fixed == pytest.approx(2000.0, abs=10.0)


def _ground(x: float, y: float) -> float:
    return -1500.0 + 50.0 * np.sin(x / 3000.0) + 30.0 * np.cos(y / 2500.0)


def _range_along_axis(pose: Pose) -> float:
    """Range from the camera along its optical axis to the ground above (fixed point)."""
    d = pose.R_world_from_cam @ np.array([0.0, 0.0, 1.0])
    p = pose.p_cam_in_world
    r = (p[2] - _ground(p[0], p[1])) / -d[2]
    for _ in range(20):
        end = p + r * d
        r = (p[2] - _ground(end[0], end[1])) / -d[2]
    return float(r)


def test_altimeter_ranges_on_the_reference_bound_the_altitude() -> None:
    # No fixes at all: the chain climbs away at 0.3 % of the distance, and the ranges to
    # the reference's ground (10 m of sub-cell relief as noise) hold the fused altitude.
    rng = np.random.default_rng(8)
    n = 100
    true = truth(n)
    base = chain(true, rng, FusionConfig())
    nav = [
        Pose(p.R_world_from_cam, p.p_cam_in_world + np.array([0.0, 0.0, 0.003 * STEP_M * k]))
        for k, p in enumerate(base)
    ]
    fusion = PoseFusion(true[0], FusionConfig(range_sigma_m=10.0), ground=_ground)
    fused_dz, nav_dz = [], []
    for k in range(n):
        measured = _range_along_axis(true[k]) + float(rng.normal(0.0, 10.0))
        est = fusion.add_frame(k, nav[k], range_m=measured)
        assert est is not None
        fused_dz.append(abs(est.pose.p_cam_in_world[2] - true[k].p_cam_in_world[2]))
        nav_dz.append(abs(nav[k].p_cam_in_world[2] - true[k].p_cam_in_world[2]))
    assert fusion.ranges == n
    assert max(nav_dz) >= 150.0
    assert max(fused_dz) <= 30.0, max(fused_dz)
    assert np.mean(fused_dz[20:]) <= 10.0
    # Without the reference's heights the ranges are not used and the altitude follows the
    # chain.
    blind = PoseFusion(true[0])
    for k in range(n):
        last = blind.add_frame(k, nav[k], range_m=100.0)
    assert blind.ranges == 0 and last is not None
    assert abs(last.pose.p_cam_in_world[2] - true[-1].p_cam_in_world[2]) > 100.0


def test_the_range_factor_jacobian_matches_finite_differences() -> None:
    # Over level ground (the Jacobian leaves the slope out on purpose) and at the measured
    # range (zero error: the Huber weight is 1), for a tilted camera and a squinting beam.
    pose = Pose.nadir([300.0, -200.0, 500.0], 30.0).perturbed(
        np.r_[0.0, 0.0, 0.0, np.radians([2.0, -1.5, 0.0])]
    )
    beam = np.array([0.05, 0.0, 1.0]) / np.linalg.norm([0.05, 0.0, 1.0])
    drop = -(pose.R_world_from_cam @ beam)[2]
    level = -1500.0
    fusion = PoseFusion(pose, ground=lambda x, y: level, beam_cam=tuple(beam))
    g0 = gtsam.Pose3(gtsam.Rot3(pose.R_world_from_cam), np.asarray(pose.p_cam_in_world))
    factor = fusion._range_factor(0, float((500.0 - level) / drop), g0)
    assert factor is not None
    values = gtsam.Values()
    values.insert(0, g0)
    assert abs(factor.unwhitenedError(values)[0]) < 1e-6
    jac = factor.linearize(values).jacobian()[0]  # whitened: divided by the 15 m sigma
    num = np.zeros(6)
    for i in range(6):
        delta = np.zeros(6)
        delta[i] = 1e-6
        v = gtsam.Values()
        v.insert(0, g0.retract(delta))
        num[i] = factor.unwhitenedError(v)[0] / 1e-6
    np.testing.assert_allclose(jac.ravel() * 15.0, num, rtol=1e-4, atol=1e-4)
