"""Windowed bundle adjustment on synthetic windows with a known answer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray

from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.nav.bundle import AltimeterModel, BundleConfig, bundle_adjust
from ilp.onboard.nav.pose import Pose

CAM = CameraModel.from_fov(1024, 1024, 70.0, distortion=(-0.045, 0.012, 0.0002, -0.0001, 0.0))
H = 2000.0
STEP = 700.0
#: These windows start far from their optimum (metres, per cent of scale): a larger budget
#: than the navigator's default, which starts from the window adjusted the frame before.
CFG = BundleConfig(max_nfev=30, robust_rounds=2)


def terrain(x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
    return 30.0 * np.sin(x / 700.0 + 0.3) * np.cos(y / 900.0) + 10.0 * np.sin(x / 260.0 + y / 310.0)


@dataclass
class Scene:
    poses: list[Pose]
    points: NDArray[np.float64]
    of: NDArray[np.int64]
    oj: NDArray[np.int64]
    uv: NDArray[np.float64]
    ranges: list[float | None]


def make_scene(seed: int = 0, frames: int = 5, n_points: int = 900, noise_px: float = 0.3) -> Scene:
    """Nadir frames along x over a smooth terrain, every point seen where it is in view."""
    rng = np.random.default_rng(seed)
    poses = [
        Pose.nadir([STEP * k, 0.0, H + 8.0 * np.sin(k)], 90.0).perturbed(
            np.r_[0.0, 0.0, 0.0, np.radians(rng.normal(0.0, 0.2, 3))]
        )
        for k in range(frames)
    ]
    xy = rng.uniform([-1200.0, -1200.0], [STEP * (frames - 1) + 1200.0, 1200.0], (n_points, 2))
    pts = np.column_stack([xy, terrain(xy[:, 0], xy[:, 1])])
    of, oj, uv = [], [], []
    for k, pose in enumerate(poses):
        cam = pose.to_cam(pts)
        q = CAM.project(cam)
        seen = np.flatnonzero((cam[:, 2] > 0) & np.all((q > 5) & (q < 1018), axis=1))
        of.append(np.full(seen.size, k))
        oj.append(seen)
        uv.append(q[seen] + rng.normal(0.0, noise_px, (seen.size, 2)))
    ranges: list[float | None] = []
    for pose in poses:
        a = pose.R_world_from_cam[:, 2]
        r = H
        for _ in range(30):  # the beam's first hit on the terrain, by fixed-point iteration
            x = pose.p_cam_in_world + r * a
            r += (x[2] - float(terrain(x[0:1], x[1:2])[0])) / -a[2]
        ranges.append(r + float(rng.normal(0.0, 0.2)))
    return Scene(poses, pts, np.concatenate(of), np.concatenate(oj), np.concatenate(uv), ranges)


def perturbed(scene: Scene, seed: int, dp_m: float, dtheta_deg: float, dx_m: float) -> Scene:
    rng = np.random.default_rng(seed)
    poses = [scene.poses[0]] + [
        p.perturbed(np.r_[rng.normal(0.0, dp_m, 3), np.radians(rng.normal(0.0, dtheta_deg, 3))])
        for p in scene.poses[1:]
    ]
    pts = scene.points + rng.normal(0.0, dx_m, scene.points.shape)
    return Scene(poses, pts, scene.of, scene.oj, scene.uv, scene.ranges)


def pose_errors(a: tuple[Pose, ...] | list[Pose], b: list[Pose]) -> tuple[float, float]:
    """Largest position error (m) and attitude error (deg) over the frames."""
    dp = max(
        float(np.linalg.norm(p.p_cam_in_world - q.p_cam_in_world))
        for p, q in zip(a, b, strict=True)
    )
    dth = max(p.angle_to_deg(q) for p, q in zip(a, b, strict=True))
    return dp, dth


def test_noisy_window_converges_to_the_truth() -> None:
    truth = make_scene()
    start = perturbed(truth, 1, dp_m=6.0, dtheta_deg=0.15, dx_m=4.0)
    dp0, dth0 = pose_errors(start.poses, truth.poses)
    res = bundle_adjust(
        start.poses,
        start.points,
        start.of,
        start.oj,
        start.uv,
        CAM,
        ranges_m=truth.ranges,
        config=CFG,
    )
    assert res.ok, res.reason
    dp, dth = pose_errors(res.poses, truth.poses)
    # From metres and a tenth of a degree to the noise floor of 0.3 px tracks.
    assert dp0 > 4.0 and dth0 > 0.15
    assert dp < 2.0, dp
    assert dth < 0.05, dth
    assert res.rms_px_before > 3.0
    assert 0.25 < res.rms_px_after < 0.4
    err = np.linalg.norm(res.points[res.free_points] - truth.points[res.free_points], axis=1)
    assert float(np.median(err)) < 2.5
    assert res.inliers[res.free_points[start.oj]].all()
    # The height above the reconstructed ground agrees with the true height over the terrain.
    for pose, agl in zip(truth.poses, res.height_agl_m, strict=True):
        x, y, z = pose.p_cam_in_world
        true_agl = z - float(terrain(np.array([x]), np.array([y]))[0])
        assert abs(agl - true_agl) < 0.005 * true_agl


def test_gauge_frame_is_held_exactly() -> None:
    truth = make_scene(frames=4)
    start = perturbed(truth, 2, dp_m=3.0, dtheta_deg=0.1, dx_m=2.0)
    fixed = np.array([True, True, False, False])
    args = (start.poses, start.points, start.of, start.oj, start.uv, CAM)
    res = bundle_adjust(*args, fixed=fixed, ranges_m=truth.ranges, config=CFG)
    for k in (0, 1):
        assert res.poses[k] is start.poses[k]
    assert not np.allclose(res.poses[2].p_cam_in_world, start.poses[2].p_cam_in_world)
    with pytest.raises(InputError, match="fixed"):
        bundle_adjust(
            start.poses, start.points, start.of, start.oj, start.uv, CAM, fixed=np.zeros(4, bool)
        )


def scaled_about_first(scene: Scene, s: float) -> Scene:
    """The whole window scaled by ``s`` about the first camera: the same images exactly."""
    c = scene.poses[0].p_cam_in_world
    poses = [scene.poses[0]] + [
        Pose(p.R_world_from_cam, c + s * (p.p_cam_in_world - c)) for p in scene.poses[1:]
    ]
    return Scene(poses, c + s * (scene.points - c), scene.of, scene.oj, scene.uv, scene.ranges)


def test_altimeter_removes_a_scale_error_reprojection_cannot_see() -> None:
    truth = make_scene(seed=3)
    big = scaled_about_first(truth, 1.03)
    args = (big.poses, big.points, big.of, big.oj, big.uv, CAM)
    blind_cfg = BundleConfig(max_nfev=30, robust_rounds=2, altimeter=None)
    blind = bundle_adjust(*args, ranges_m=truth.ranges, config=blind_cfg)
    seeing = bundle_adjust(*args, ranges_m=truth.ranges, config=CFG)
    baseline = np.linalg.norm(truth.poses[-1].p_cam_in_world - truth.poses[0].p_cam_in_world)

    def scale(res_poses: tuple[Pose, ...]) -> float:
        d = res_poses[-1].p_cam_in_world - res_poses[0].p_cam_in_world
        return float(np.linalg.norm(d) / baseline)

    # Reprojection alone: the scaled window is an optimum too, the 3 % stays.
    assert scale(blind.poses) == pytest.approx(1.03, abs=0.003)
    # With the ranges the scale comes back within 0.1 %, the heights within a metre or two.
    assert scale(seeing.poses) == pytest.approx(1.0, abs=1e-3)
    pairs = zip(seeing.poses, truth.poses, strict=True)
    dz = [abs(p.p_cam_in_world[2] - q.p_cam_in_world[2]) for p, q in pairs]
    assert max(dz) < 2.0
    assert np.nanmax(np.abs(seeing.range_residual_m)) < 3.0


def test_outliers_are_down_weighted_and_flagged() -> None:
    truth = make_scene(seed=4)
    start = perturbed(truth, 5, dp_m=3.0, dtheta_deg=0.05, dx_m=2.0)
    rng = np.random.default_rng(6)
    bad = rng.random(start.of.size) < 0.1
    uv = start.uv.copy()
    uv[bad] += rng.choice([-1.0, 1.0], (int(bad.sum()), 2)) * rng.uniform(8.0, 30.0, (bad.sum(), 2))
    args = (start.poses, start.points, start.of, start.oj, uv, CAM)
    robust = bundle_adjust(
        *args,
        ranges_m=truth.ranges,
        config=BundleConfig(max_nfev=30, robust_rounds=3, loss="cauchy"),
    )
    plain = bundle_adjust(
        *args, ranges_m=truth.ranges, config=BundleConfig(max_nfev=30, loss="linear")
    )
    dp_r, dth_r = pose_errors(robust.poses, truth.poses)
    dp_l, _ = pose_errors(plain.poses, truth.poses)
    assert dp_r < 2.5 and dth_r < 0.06, (dp_r, dth_r)
    assert dp_r < 0.5 * dp_l
    # The corrupted observations are the ones reported as outliers.
    used = robust.free_points[start.oj]  # points seen once are held and left out
    assert np.mean(~robust.inliers[bad & used]) > 0.95
    # (A point seen twice with one bad observation cannot tell which: both go.)
    assert np.mean(robust.inliers[~bad & used]) > 0.95


def test_bad_inputs_are_refused() -> None:
    s = make_scene(frames=2, n_points=200)
    with pytest.raises(InputError, match="points must have shape"):
        bundle_adjust(s.poses, s.points[:, :2], s.of, s.oj, s.uv, CAM)
    with pytest.raises(InputError, match="index outside"):
        bundle_adjust(s.poses, s.points, s.of + 5, s.oj, s.uv, CAM)
    with pytest.raises(InputError, match="obs_uv"):
        bundle_adjust(s.poses, s.points, s.of, s.oj, s.uv[:-1], CAM)
    with pytest.raises(InputError, match="ranges_m"):
        bundle_adjust(s.poses, s.points, s.of, s.oj, s.uv, CAM, ranges_m=[1.0])
    with pytest.raises(InputError, match="loss"):
        BundleConfig(loss="tukey")
    with pytest.raises(InputError, match="axis_cam"):
        AltimeterModel(axis_cam=(0.0, 0.0, -1.0))
