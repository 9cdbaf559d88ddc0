"""Tests of ilp.onboard.nav.pose on synthetic correspondences with known answers.

The scene: terrain-like points (two superposed waves, ±35 m) around z = 0, a nadir camera
(1024 × 1024, 70° FOV, mild Brown–Conrady distortion) 2 km above it with a 1° tilt, and a
second pose 800 m along-track with small rotations.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.nav.pose import (
    FLAG_BEHIND_CAMERA,
    FLAG_LOW_PARALLAX,
    Pose,
    relative_orientation,
    resect,
    scale_from_altimeter,
    triangulate,
)

CAM = CameraModel.from_fov(1024, 1024, 70.0, distortion=(-0.045, 0.012, 0.0002, -0.0001, 0.0))
H = 2000.0
BASELINE = 800.0
HEADING = 12.0
NOISE_PX = 0.3


def terrain_z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 25.0 * np.sin(x / 700.0 + 0.3) * np.cos(y / 900.0) + 10.0 * np.sin(x / 260.0 + y / 310.0)


def poses() -> tuple[Pose, Pose]:
    h = math.radians(HEADING)
    p1 = Pose.nadir([100.0, -50.0, H], HEADING).perturbed(
        np.r_[0, 0, 0, np.radians([0.8, -0.5, 0])]
    )
    c2 = p1.p_cam_in_world + np.array([BASELINE * math.sin(h), BASELINE * math.cos(h), 6.0])
    p2 = Pose.nadir(c2, HEADING + 0.7).perturbed(np.r_[0, 0, 0, np.radians([-0.6, 1.1, 0])])
    return p1, p2


def scene(
    rng: np.random.Generator, n: int
) -> tuple[Pose, Pose, np.ndarray, np.ndarray, np.ndarray]:
    """Poses, n terrain points seen in both images, and their exact pixels in both."""
    p1, p2 = poses()
    chunks = []
    count = 0
    while count < n:
        xy = rng.uniform(-1800.0, 1800.0, size=(4 * n, 2)) + p1.p_cam_in_world[:2]
        x = np.column_stack([xy, terrain_z(xy[:, 0], xy[:, 1])])
        u1 = CAM.project(p1.to_cam(x))
        u2 = CAM.project(p2.to_cam(x))
        inside = np.all((u1 > 5) & (u1 < 1018) & (u2 > 5) & (u2 < 1018), axis=1)
        chunks.append(x[inside])
        count += int(inside.sum())
    x = np.concatenate(chunks)[:n]
    return p1, p2, x, CAM.project(p1.to_cam(x)), CAM.project(p2.to_cam(x))


def contaminate(
    rng: np.random.Generator, uv: np.ndarray, fraction: float
) -> tuple[np.ndarray, np.ndarray]:
    """Add 0.3 px noise and replace ``fraction`` of the pixels by uniform random ones."""
    out = rng.normal(0.0, NOISE_PX, uv.shape) + uv
    bad = rng.random((uv.shape[0],)) < fraction
    out[bad] = rng.uniform(0.0, 1023.0, (int(bad.sum()), 2))
    return out, bad


def true_range(pose: Pose, axis_cam: np.ndarray) -> float:
    """Range along a camera-frame direction to the terrain, by bisection."""
    lo, hi = 0.5 * H, 1.5 * H
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        p = pose.to_world(axis_cam * mid)
        if p[2] > terrain_z(p[0], p[1]):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


# ---------------------------------------------------------------------- Pose


def test_nadir_heading_zero_matches_the_architecture_convention() -> None:
    pose = Pose.nadir([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(pose.R_world_from_cam, [[1, 0, 0], [0, -1, 0], [0, 0, -1]])
    assert pose.heading_deg == pytest.approx(0.0)
    assert pose.off_nadir_deg == pytest.approx(0.0)
    # A point straight below projects to the principal point.
    assert np.allclose(CAM.project(pose.to_cam([1.0, 2.0, -100.0])), [CAM.cx, CAM.cy])
    # A point to the north is towards row 0 (image up), to the east towards the right.
    uv_n = CAM.project(pose.to_cam([1.0, 102.0, -100.0]))
    uv_e = CAM.project(pose.to_cam([101.0, 2.0, -100.0]))
    assert uv_n[1] < CAM.cy and uv_e[0] > CAM.cx


@given(
    heading=st.floats(0.0, 359.9),
    tilt=st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)),
    p=st.tuples(*[st.floats(-1e4, 1e4)] * 3),
)
@settings(max_examples=40, deadline=None)
def test_pose_algebra_round_trips(
    heading: float, tilt: tuple[float, float], p: tuple[float, float, float]
) -> None:
    pose = Pose.nadir(p, heading)
    assert pose.heading_deg == pytest.approx(heading, abs=1e-9) or (
        abs(pose.heading_deg - heading) == pytest.approx(360.0, abs=1e-9)
    )
    tilted = pose.perturbed(np.r_[0.0, 0.0, 0.0, np.radians([tilt[0], tilt[1], 0.0])])
    rvec, tvec = tilted.rvec_tvec()
    back = Pose.from_rvec_tvec(rvec, tvec)
    # A nadir attitude is a half turn, where the rotation vector is least well conditioned.
    assert np.allclose(back.R_world_from_cam, tilted.R_world_from_cam, atol=1e-9)
    assert np.allclose(back.p_cam_in_world, tilted.p_cam_in_world, atol=1e-9 * 2e4)
    ident = tilted.compose(tilted.inverse())
    assert np.allclose(ident.R_world_from_cam, np.eye(3), atol=1e-12)
    assert np.allclose(ident.p_cam_in_world, 0.0, atol=1e-7)
    other = Pose.nadir([5.0, 6.0, 7.0], 33.0)
    rel = tilted.relative_to(other)
    again = other.compose(rel)
    assert np.allclose(again.R_world_from_cam, tilted.R_world_from_cam, atol=1e-12)
    assert np.allclose(again.p_cam_in_world, tilted.p_cam_in_world, atol=1e-7)
    x = np.array([[1.0, 2.0, 3.0], [-4.0, 5.0, -6.0]])
    assert np.allclose(tilted.to_world(tilted.to_cam(x)), x, atol=1e-7)
    assert np.allclose(tilted.to_cam(x), x @ tilted.R_cam_from_world.T + tilted.t_cam_from_world)
    delta = np.r_[0.5, -0.2, 0.1, 1e-3, -2e-3, 5e-4]
    assert np.allclose(pose.error_to(pose.perturbed(delta)), delta, atol=1e-9)


def test_pose_rejects_bad_input() -> None:
    with pytest.raises(InputError):
        Pose(np.eye(3) * 2.0, np.zeros(3))
    with pytest.raises(InputError):
        Pose(np.diag([1.0, 1.0, -1.0]), np.zeros(3))  # a reflection
    with pytest.raises(InputError):
        Pose(np.eye(3), np.zeros(2))
    with pytest.raises(InputError):
        Pose(np.eye(3), np.array([0.0, np.nan, 0.0]))


# ---------------------------------------------------------------------- resect


def test_resect_recovers_the_pose_through_noise_and_outliers() -> None:
    # 3000 correspondences: at 300 the Cramér–Rao σ of the attitude is itself ~0.01° (the
    # tilt–position coupling of a nadir view of nearly flat ground); see the next test.
    rng = np.random.default_rng(11)
    _, p2, x, _, u2 = scene(rng, 3000)
    uv, bad = contaminate(rng, u2, 0.3)
    res = resect(x, uv, CAM, None, np.random.default_rng(1))
    assert res.ok, res.reason
    assert res.pose is not None and res.covariance is not None
    err = res.pose.error_to(p2)
    assert np.linalg.norm(err[:3]) < 1.0
    assert np.max(np.degrees(np.abs(err[3:]))) < 0.01
    assert res.pose.angle_to_deg(p2) < 0.01
    # Inliers are the clean correspondences (an outlier may fall within 2 px by chance).
    assert np.count_nonzero(res.inliers & bad) <= 2
    assert np.count_nonzero(~res.inliers & ~bad) <= 0.005 * np.count_nonzero(~bad)
    assert res.rms_px == pytest.approx(NOISE_PX * math.sqrt(2.0), rel=0.1)


def test_resect_covariance_is_consistent_over_trials() -> None:
    rng = np.random.default_rng(5)
    _, p2, x, _, u2 = scene(rng, 300)
    nees = []
    pos_err = []
    for _ in range(50):
        uv, _ = contaminate(rng, u2, 0.3)
        res = resect(x, uv, CAM, None, rng)
        assert res.ok and res.pose is not None and res.covariance is not None
        e = res.pose.error_to(p2)
        pos_err.append(float(np.linalg.norm(e[:3])))
        nees.append(float(e @ np.linalg.solve(res.covariance, e)))
    nees_arr = np.array(nees)
    # ~210 inliers: σ ≈ 0.35 m per horizontal axis, so 1 m is ~2.5σ of the norm.
    assert np.mean(np.array(pos_err) < 1.0) >= 0.9
    # chi-square with 6 degrees of freedom: mean 6, the mean of 50 has σ = sqrt(12/50) ≈ 0.49.
    assert 6.0 - 3 * 0.49 < nees_arr.mean() < 6.0 + 3 * 0.49
    assert np.mean(nees_arr < 16.81) >= 0.9  # the 99 % quantile of chi2(6)
    assert nees_arr.std() == pytest.approx(math.sqrt(12.0), rel=0.5)


def test_resect_with_a_prior_skips_sampling_and_agrees() -> None:
    rng = np.random.default_rng(3)
    p1, p2, x, _, u2 = scene(rng, 400)
    uv, _ = contaminate(rng, u2, 0.2)
    free = resect(x, uv, CAM, None, np.random.default_rng(0))
    prior = p2.perturbed(np.r_[0.3, -0.3, 0.2, 2e-4, -2e-4, 1e-4])
    guided = resect(x, uv, CAM, prior, np.random.default_rng(0))
    assert free.ok and guided.ok and free.pose is not None and guided.pose is not None
    assert np.allclose(free.pose.p_cam_in_world, guided.pose.p_cam_in_world, atol=1e-4)
    assert free.pose.angle_to_deg(guided.pose) < 1e-6
    # A useless prior (the previous frame's pose, 800 m away) falls back to sampling.
    far = resect(x, uv, CAM, p1, np.random.default_rng(0))
    assert far.ok and far.pose is not None
    assert np.linalg.norm(far.pose.p_cam_in_world - p2.p_cam_in_world) < 1.0


def test_resect_refuses_degenerate_input() -> None:
    rng = np.random.default_rng(2)
    _, _, x, _, u2 = scene(rng, 300)
    three = resect(x[:3], u2[:3], CAM)
    assert not three.ok and "too few points" in three.reason
    assert three.pose is None and three.covariance is None and math.isnan(three.rms_px)
    junk = rng.uniform(0.0, 1023.0, u2.shape)
    none = resect(x, junk, CAM, None, rng)
    assert not none.ok and "too few inliers" in none.reason
    nan_uv = u2.copy()
    nan_uv[10:] = np.nan
    assert not resect(x, nan_uv, CAM).ok


def test_resect_is_deterministic_for_a_seed() -> None:
    rng = np.random.default_rng(4)
    _, _, x, _, u2 = scene(rng, 300)
    uv, _ = contaminate(rng, u2, 0.3)
    a = resect(x, uv, CAM, None, np.random.default_rng(42))
    b = resect(x, uv, CAM, None, np.random.default_rng(42))
    assert a.pose is not None and b.pose is not None and a.covariance is not None
    np.testing.assert_array_equal(a.pose.R_world_from_cam, b.pose.R_world_from_cam)
    np.testing.assert_array_equal(a.pose.p_cam_in_world, b.pose.p_cam_in_world)
    np.testing.assert_array_equal(a.inliers, b.inliers)
    np.testing.assert_array_equal(a.covariance, b.covariance)


def test_resect_rejects_bad_shapes() -> None:
    x = np.zeros((10, 3))
    with pytest.raises(InputError):
        resect(np.zeros((10, 2)), np.zeros((10, 2)), CAM)
    with pytest.raises(InputError):
        resect(x, np.zeros((9, 2)), CAM)
    with pytest.raises(InputError):
        resect(x, np.zeros((10, 3)), CAM)
    with pytest.raises(InputError):
        resect(x, np.zeros((10, 2)), CAM, threshold_px=0.0)


@given(
    heading=st.floats(0.0, 359.0),
    tilt=st.tuples(st.floats(-8.0, 8.0), st.floats(-8.0, 8.0)),
    height=st.floats(500.0, 5000.0),
    seed=st.integers(0, 2**16),
)
@settings(max_examples=20, deadline=None)
def test_resect_noise_free_round_trip(
    heading: float, tilt: tuple[float, float], height: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    pose = Pose.nadir([10.0, -20.0, height], heading).perturbed(
        np.r_[0.0, 0.0, 0.0, np.radians([tilt[0], tilt[1], 0.0])]
    )
    uv = rng.uniform(20.0, 1000.0, (60, 2))
    depth = height * rng.uniform(0.9, 1.1, 60)
    x = pose.to_world(CAM.rays(uv) * (depth / CAM.rays(uv)[:, 2])[:, None])
    res = resect(x, uv, CAM, None, rng)
    assert res.ok, res.reason
    assert res.pose is not None
    assert np.linalg.norm(res.pose.p_cam_in_world - pose.p_cam_in_world) < 1e-5 * height
    assert res.pose.angle_to_deg(pose) < 1e-6
    assert res.rms_px < 1e-5


# ---------------------------------------------------------------------- relative orientation


def test_relative_orientation_recovers_rotation_and_baseline_direction() -> None:
    rng = np.random.default_rng(7)
    p1, p2, _, u1, u2 = scene(rng, 400)
    v1, _ = contaminate(rng, u1, 0.0)
    v2, bad = contaminate(rng, u2, 0.3)
    res = relative_orientation(v1, v2, CAM, np.random.default_rng(0))
    assert res.ok, res.reason
    rel = p2.relative_to(p1)
    r_true = rel.R_world_from_cam.T  # R_2_from_1 = R_1_from_2ᵀ
    b_true = rel.p_cam_in_world / np.linalg.norm(rel.p_cam_in_world)
    dr = res.R_2_from_1 @ r_true.T
    assert math.degrees(math.acos(min(1.0, (np.trace(dr) - 1) / 2))) < 0.05
    assert math.degrees(math.acos(min(1.0, float(res.baseline_dir_cam1 @ b_true)))) < 0.2
    assert np.allclose(res.t_2_from_1, -res.R_2_from_1 @ res.baseline_dir_cam1)
    assert np.count_nonzero(res.inliers & bad) <= 3
    assert np.count_nonzero(res.inliers & ~bad) >= 0.97 * np.count_nonzero(~bad)
    assert res.median_parallax_deg > 10.0
    cam2 = res.pose2_in_cam1(float(np.linalg.norm(rel.p_cam_in_world)))
    assert np.linalg.norm(cam2.p_cam_in_world - rel.p_cam_in_world) < 3.0


@pytest.mark.parametrize("seed", range(8))
def test_relative_orientation_over_flat_ground_picks_the_downward_motion(seed: int) -> None:
    # Points on a plane: two motions explain them exactly, and the five-point estimator alone
    # returns the wrong one (a baseline along the optical axis, a large rotation) for about
    # half the seeds. Ground with 0.5 m of relief seen from 2 km (a smooth plain).
    rng = np.random.default_rng(100 + seed)
    p1, p2 = poses()
    xy = rng.uniform(-1800.0, 1800.0, size=(3000, 2)) + p1.p_cam_in_world[:2]
    x = np.column_stack([xy, 0.5 * np.sin(xy[:, 0] / 300.0) * np.cos(xy[:, 1] / 400.0)])
    u1, u2 = CAM.project(p1.to_cam(x)), CAM.project(p2.to_cam(x))
    inside = np.all((u1 > 5) & (u1 < 1018) & (u2 > 5) & (u2 < 1018), axis=1)
    v1, _ = contaminate(rng, u1[inside][:300], 0.0)
    v2, _ = contaminate(rng, u2[inside][:300], 0.1)
    res = relative_orientation(v1, v2, CAM, np.random.default_rng(seed))
    assert res.ok, res.reason
    rel = p2.relative_to(p1)
    dr = res.R_2_from_1 @ rel.R_world_from_cam
    assert math.degrees(math.acos(min(1.0, (np.trace(dr) - 1) / 2))) < 0.1
    b_true = rel.p_cam_in_world / np.linalg.norm(rel.p_cam_in_world)
    assert math.degrees(math.acos(min(1.0, float(res.baseline_dir_cam1 @ b_true)))) < 1.0


def test_relative_orientation_flags_pure_rotation() -> None:
    rng = np.random.default_rng(8)
    p1, _, x, u1, _ = scene(rng, 300)
    turned = Pose(
        p1.perturbed(np.r_[0, 0, 0, np.radians([0.7, -0.4, 2.0])]).R_world_from_cam,
        p1.p_cam_in_world,
    )
    u2 = CAM.project(turned.to_cam(x))
    keep = np.all((u2 > 0) & (u2 < 1023), axis=1)
    v1, _ = contaminate(rng, u1[keep], 0.0)
    v2, _ = contaminate(rng, u2[keep], 0.2)
    res = relative_orientation(v1, v2, CAM, np.random.default_rng(0))
    assert not res.ok and "parallax" in res.reason
    r_true = turned.R_cam_from_world @ p1.R_world_from_cam
    dr = res.R_2_from_1 @ r_true.T
    assert math.degrees(math.acos(min(1.0, (np.trace(dr) - 1) / 2))) < 0.02
    assert np.all(np.isnan(res.baseline_dir_cam1))


def test_relative_orientation_degenerate_and_bad_input() -> None:
    rng = np.random.default_rng(9)
    _, _, _, u1, u2 = scene(rng, 300)
    few = relative_orientation(u1[:6], u2[:6], CAM)
    assert not few.ok and "too few" in few.reason
    junk = relative_orientation(u1, rng.uniform(0.0, 1023.0, u1.shape), CAM, rng)
    assert not junk.ok
    a = relative_orientation(u1, u2, CAM, np.random.default_rng(3))
    b = relative_orientation(u1, u2, CAM, np.random.default_rng(3))
    np.testing.assert_array_equal(a.R_2_from_1, b.R_2_from_1)
    np.testing.assert_array_equal(a.inliers, b.inliers)
    with pytest.raises(InputError):
        relative_orientation(u1, u2[:-1], CAM)
    with pytest.raises(InputError):
        relative_orientation(u1[:, :1], u2[:, :1], CAM)


# ---------------------------------------------------------------------- altimeter scale


def test_scale_from_altimeter_exact_points_with_outliers() -> None:
    rng = np.random.default_rng(12)
    p1, p2, x, u1, _ = scene(rng, 1000)
    baseline = float(np.linalg.norm(p2.p_cam_in_world - p1.p_cam_in_world))
    pts = p1.to_cam(x) / baseline
    bad = rng.random((pts.shape[0],)) < 0.2
    pts[bad] *= rng.uniform(0.8, 1.2, (int(bad.sum()), 1))  # gross depth blunders
    for axis in ([0.0, 0.0, 1.0], [0.05, -0.03, 1.0]):
        a = np.array(axis) / np.linalg.norm(axis)
        rng_m = true_range(p1, a)
        s = scale_from_altimeter(pts, u1, rng_m, a)
        assert s == pytest.approx(baseline, rel=1e-3)
        s_img = scale_from_altimeter(pts, u1, rng_m, a, camera=CAM)
        assert s_img == pytest.approx(baseline, rel=1e-3)


def test_scale_from_altimeter_on_triangulated_points() -> None:
    rng = np.random.default_rng(13)
    p1, p2, _, u1, u2 = scene(rng, 2000)
    v1, _ = contaminate(rng, u1, 0.0)
    v2, _ = contaminate(rng, u2, 0.0)
    tri = triangulate(p1, p2, v1, v2, CAM)
    baseline = float(np.linalg.norm(p2.p_cam_in_world - p1.p_cam_in_world))
    pts = p1.to_cam(tri.points_world) / baseline
    s = scale_from_altimeter(pts, v1, true_range(p1, np.array([0.0, 0.0, 1.0])), n_neighbours=40)
    assert s == pytest.approx(baseline, rel=1e-3)


def test_scale_from_altimeter_degenerate_and_bad_input() -> None:
    pts = np.array([[0.0, 0.0, 2.5], [0.1, 0.0, 2.5]])
    assert math.isnan(scale_from_altimeter(pts, np.zeros((2, 2)), 2000.0))
    flat = np.array([[x, y, 2.5] for x in (-0.1, 0.0, 0.1) for y in (-0.1, 0.0, 0.1)])
    assert scale_from_altimeter(flat, np.zeros((9, 2)), 2000.0) == pytest.approx(800.0)
    with pytest.raises(InputError):
        scale_from_altimeter(flat, np.zeros((9, 2)), -1.0)
    with pytest.raises(InputError):
        scale_from_altimeter(flat, np.zeros((8, 2)), 2000.0)
    with pytest.raises(InputError):
        scale_from_altimeter(flat[:, :2], np.zeros((9, 2)), 2000.0)


# ---------------------------------------------------------------------- triangulation


def test_triangulation_precision_matches_the_stereo_formula() -> None:
    rng = np.random.default_rng(14)
    p1, p2, x, u1, u2 = scene(rng, 2000)
    v1, _ = contaminate(rng, u1, 0.0)
    v2, _ = contaminate(rng, u2, 0.0)
    tri = triangulate(p1, p2, v1, v2, CAM)
    pts, err, par, flags = tri
    assert np.all(flags == 0) and np.all(tri.valid)
    dz = pts[:, 2] - x[:, 2]
    # σz ≈ (H/B) · GSD · σd with the disparity noise σd = √2 · 0.3 px.
    expected = (H / BASELINE) * CAM.gsd_m(H) * math.sqrt(2.0) * NOISE_PX
    assert float(np.std(dz)) == pytest.approx(expected, rel=0.2)
    assert abs(float(np.mean(dz))) < 4 * expected / math.sqrt(dz.size)
    assert float(np.median(err)) < NOISE_PX
    assert 15.0 < float(np.median(par)) < 30.0
    exact = triangulate(p1, p2, u1, u2, CAM)
    assert np.max(np.abs(exact.points_world - x)) < 1e-6
    assert np.max(exact.reprojection_error_px) < 1e-6


def test_triangulation_flags_zero_baseline_and_points_behind() -> None:
    rng = np.random.default_rng(15)
    p1, p2, _, u1, u2 = scene(rng, 200)
    same = triangulate(p1, p1, u1, u1, CAM)
    assert np.all(same.flags & FLAG_LOW_PARALLAX)
    # Mirror the disparity: the rays then meet behind the cameras.
    mirrored = triangulate(p1, p2, u1, 2 * u1 - u2, CAM)
    assert np.mean((mirrored.flags & FLAG_BEHIND_CAMERA) > 0) > 0.9
    nan_uv = u1.copy()
    nan_uv[0] = np.nan
    with_nan = triangulate(p1, p2, nan_uv, u2, CAM)
    assert with_nan.flags[0] != 0 and np.all(np.isnan(with_nan.points_world[0]))
    assert np.all(with_nan.flags[1:] == 0)
    with pytest.raises(InputError):
        triangulate(p1, p2, u1, u2[:-1], CAM)
    with pytest.raises(InputError):
        triangulate(p1, p2, u1[:, 0], u2[:, 0], CAM)


@given(seed=st.integers(0, 2**16), baseline=st.floats(100.0, 1500.0))
@settings(max_examples=20, deadline=None)
def test_triangulation_noise_free_round_trip(seed: int, baseline: float) -> None:
    rng = np.random.default_rng(seed)
    p1 = Pose.nadir([0.0, 0.0, H], float(rng.uniform(0, 360)))
    p2 = Pose(
        p1.perturbed(np.r_[0.0, 0.0, 0.0, rng.normal(0.0, 0.02, 3)]).R_world_from_cam,
        p1.p_cam_in_world + np.array([baseline, 0.0, 20.0]),
    )
    uv1 = rng.uniform(100.0, 900.0, (50, 2))
    depth = rng.uniform(1800.0, 2100.0, 50)
    x = p1.to_world(CAM.rays(uv1) * (depth / CAM.rays(uv1)[:, 2])[:, None])
    uv2 = CAM.project(p2.to_cam(x))
    tri = triangulate(p1, p2, uv1, uv2, CAM)
    ok = np.all(np.isfinite(uv2), axis=1)
    assert np.allclose(tri.points_world[ok], x[ok], atol=1e-6 * H)


def test_tilt_prior_steadies_a_hanging_camera_on_a_noisy_map() -> None:
    """A nadir camera resected on few, noisy map points: the vertical prior steadies the tilt."""
    truth = Pose.nadir([0.0, 0.0, H], HEADING)
    tilt_free, tilt_prior = [], []
    for k in range(20):
        rng = np.random.default_rng(100 + k)
        xy = rng.uniform(-1200.0, 1200.0, size=(60, 2))
        x = np.column_stack([xy, terrain_z(xy[:, 0], xy[:, 1])])
        uv = CAM.project(truth.to_cam(x)) + rng.normal(0.0, NOISE_PX, (60, 2))
        noisy = x + rng.normal(0.0, 3.0, x.shape)  # a triangulated map, σ ≈ 3 m
        for prior_deg, out in ((None, tilt_free), (0.3, tilt_prior)):
            res = resect(noisy, uv, CAM, None, np.random.default_rng(1), tilt_prior_deg=prior_deg)
            assert res.ok and res.pose is not None
            out.append(res.pose.off_nadir_deg)
    free = float(np.sqrt(np.mean(np.square(tilt_free))))
    fused = float(np.sqrt(np.mean(np.square(tilt_prior))))
    # Information adds: the prior and the data combine as 1/σ² = 1/σ_data² + 1/σ_prior².
    expected = (free**-2 + 0.3**-2) ** -0.5
    assert fused < free
    assert fused == pytest.approx(expected, rel=0.25)


def test_tilt_prior_with_a_wide_sigma_changes_nothing_and_bad_values_raise() -> None:
    rng = np.random.default_rng(5)
    _, _, x, _, u2 = scene(rng, 300)
    uv, _ = contaminate(rng, u2, 0.1)
    a = resect(x, uv, CAM, None, np.random.default_rng(1))
    b = resect(x, uv, CAM, None, np.random.default_rng(1), tilt_prior_deg=1e4)
    assert a.pose is not None and b.pose is not None
    assert b.pose.angle_to_deg(a.pose) < 1e-4
    with pytest.raises(InputError, match="tilt_prior_deg"):
        resect(x, uv, CAM, None, tilt_prior_deg=0.0)
