"""Manufacturing tolerances: the devices as built drawn around their calibration, the
simulator rendering and ranging with them, the on-board side seeing only the calibration."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ilp.camera import CameraModel
from ilp.errors import ScenarioError
from ilp.scenario import ToleranceSpec, load_scenario
from ilp.sim.sensors import SimSensors
from ilp.sim.tolerances import draw_devices
from ilp.sim.world import World

ROOT = Path(__file__).resolve().parents[2]
CAL = CameraModel(width=640, height=480, fx=500.0, fy=502.0, cx=319.5, cy=239.5)
SPEC = ToleranceSpec(
    focal_frac=0.004,
    principal_point_px=1.5,
    distortion=(0.01, 0.005, 0.0005, 0.0005, 0.001),
    altimeter_bias_m=0.05,
    altimeter_scale_frac=0.002,
    mounting_deg=0.3,
)


def test_no_tolerance_is_the_calibration_itself() -> None:
    devices = draw_devices(ToleranceSpec(), CAL, seed=3)
    assert devices.camera is CAL
    assert (devices.altimeter_bias_m, devices.altimeter_scale) == (0.0, 1.0)
    np.testing.assert_array_equal(devices.mount_R, np.eye(3))
    assert not ToleranceSpec().enabled and SPEC.enabled


def test_draws_are_the_seeds_and_spread_as_their_sigma() -> None:
    a, b = draw_devices(SPEC, CAL, seed=7), draw_devices(SPEC, CAL, seed=7)
    assert a.camera == b.camera and a.altimeter_bias_m == b.altimeter_bias_m
    draws = [draw_devices(SPEC, CAL, seed=s) for s in range(600)]
    focal = np.array([d.camera.fx / CAL.fx - 1.0 for d in draws])
    pp = np.array([d.camera.cx - CAL.cx for d in draws])
    k1 = np.array([d.camera.distortion[0] for d in draws])
    bias = np.array([d.altimeter_bias_m for d in draws])
    tilt = np.array([d.mounting_deg[0] for d in draws])
    # 600 draws: a sample σ within 12 % of the true one (its own σ is about 3 %).
    for got, want in ((focal, 0.004), (pp, 1.5), (k1, 0.01), (bias, 0.05), (tilt, 0.3)):
        assert abs(np.std(got) / want - 1.0) < 0.12
        assert abs(np.mean(got)) < 4 * want / math.sqrt(600)
    # The misalignment is a rotation by the drawn angles (about x, then y).
    d = draws[0]
    axis = d.mount_R @ np.array([0.0, 0.0, 1.0])
    assert math.degrees(math.acos(axis[2])) == pytest.approx(math.hypot(*d.mounting_deg), rel=1e-3)


def test_a_flight_renders_with_the_true_camera_and_frames_carry_the_calibration() -> None:
    overrides = ["camera.width=160", "camera.height=160", "frames=2"]
    overrides += ["tolerances.focal_frac=0.01", "tolerances.altimeter_bias_m=0.02"]
    overrides += ["tolerances.altimeter_scale_frac=0.005", "tolerances.mounting_deg=0.5"]
    overrides += ["altimeter.dropout_probability=0"]
    scenario = load_scenario(ROOT / "scenarios" / "lab-ptb.yaml", overrides)
    world = World(scenario)
    devices = world.devices
    assert world.true_camera == devices.camera != world.camera
    sensors = SimSensors(world)
    acq = sensors.acquire()
    assert acq is not None
    frame = acq.frame
    assert frame.camera == world.camera  # the on-board side has the calibration only
    noise = math.hypot(
        scenario.altimeter.range_noise_m, scenario.altimeter.range_noise_frac * acq.true_range_m
    )
    assert frame.altimeter_range_m is not None
    assert abs(frame.altimeter_range_m - devices.measure(acq.true_range_m)) < 6 * noise
    # The same frame from the calibrated devices: another image (the true camera differs).
    plain = World(load_scenario(ROOT / "scenarios" / "lab-ptb.yaml", overrides[:3]))
    other = SimSensors(plain).acquire()
    assert other is not None
    assert not np.array_equal(other.frame.image, frame.image)


def test_a_bad_tolerance_is_named() -> None:
    with pytest.raises(ScenarioError, match=r"tolerances\.focal_frac"):
        load_scenario(ROOT / "scenarios" / "lab-ptb.yaml", ["tolerances.focal_frac=-0.1"])
