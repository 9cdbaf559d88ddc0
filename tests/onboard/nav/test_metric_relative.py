"""Camera 2 relative to camera 1 from matches, scaled by one altimeter range."""

from __future__ import annotations

import numpy as np
import pytest

from ilp.camera import CameraModel
from ilp.onboard.nav.pose import Pose, metric_relative_pose


def _scene(seed: int) -> tuple[CameraModel, Pose, Pose, np.ndarray, np.ndarray, float]:
    cam = CameraModel.from_fov(1024, 1024, 70.0)
    rng = np.random.default_rng(seed)
    c1 = Pose.nadir([0.0, 0.0, 2000.0], heading_deg=10.0)
    c2 = Pose.nadir([120.0, 610.0, 2004.0], heading_deg=10.4).perturbed([0.002, -0.001, 0, 0, 0, 0])
    # Rough ground: a gentle slope plus relief, seen by both cameras.
    xy = rng.uniform([-900.0, -400.0], [900.0, 1200.0], (3000, 2))
    z = 0.02 * xy[:, 0] + 25.0 * np.sin(xy[:, 0] / 90.0) * np.cos(xy[:, 1] / 70.0)
    pts = np.column_stack([xy, z])
    uv1 = cam.project(c1.to_cam(pts))
    uv2 = cam.project(c2.to_cam(pts))
    seen = np.all((uv1 >= 0) & (uv1 < 1023) & (uv2 >= 0) & (uv2 < 1023), axis=1)
    uv1 = uv1[seen] + rng.normal(0.0, 0.3, (seen.sum(), 2))
    uv2 = uv2[seen] + rng.normal(0.0, 0.3, (seen.sum(), 2))
    # The altimeter along camera 1's optical axis hits the ground at (0, 0, z(0, 0)) = 0.
    return cam, c1, c2, uv1, uv2, 2000.0


def test_rotation_direction_and_altimeter_scale_recovered() -> None:
    cam, c1, c2, uv1, uv2, range_m = _scene(1)
    out = metric_relative_pose(uv1, uv2, cam, range_m, np.random.default_rng(0))
    assert out.pose_2_in_1 is not None and out.reason == ""
    truth = c2.relative_to(c1)
    # 0.3 px noise over a near-flat scene: rotation and baseline direction trade a little
    # (the bas-relief ambiguity); stereo needs well under 0.05° (0.6 px at the image edge).
    assert out.pose_2_in_1.angle_to_deg(truth) < 0.02
    baseline = float(np.linalg.norm(truth.p_cam_in_world))
    assert out.baseline_m == pytest.approx(baseline, rel=0.01)
    err = np.linalg.norm(out.pose_2_in_1.p_cam_in_world - truth.p_cam_in_world)
    assert err < 0.01 * baseline


def test_too_few_matches_give_a_reason() -> None:
    cam, _, _, uv1, uv2, range_m = _scene(2)
    out = metric_relative_pose(uv1[:4], uv2[:4], cam, range_m, np.random.default_rng(0))
    assert out.pose_2_in_1 is None and out.reason
