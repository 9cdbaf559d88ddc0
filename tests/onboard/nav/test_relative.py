"""Relative localisation on a short simulated flight, against the simulator's truth."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.nav.bundle import BundleConfig
from ilp.onboard.nav.pose import Pose
from ilp.onboard.nav.relative import NavStep, RelativeNavigator
from ilp.onboard.pipeline import Pipeline, PipelineConfig
from ilp.scenario import load_scenario
from ilp.sim.sensors import SimSensors
from ilp.sim.world import TruthState, World

ROOT = Path(__file__).resolve().parents[3]


@dataclass
class Flown:
    steps: list[NavStep]
    truths: list[TruthState]
    travelled: list[float]

    def drift(self) -> np.ndarray:
        """Horizontal position error over the distance travelled, frames 1 on."""
        out = []
        for s, t, d in zip(self.steps[1:], self.truths[1:], self.travelled[1:], strict=True):
            assert s.pose is not None, f"frame {s.index} not localised"
            e = s.pose.p_cam_in_world - t.p_cam_in_world
            out.append(float(np.hypot(e[0], e[1])) / d)
        return np.array(out)


def fly(frames: int, bundle: BundleConfig | None, dropouts: tuple[int, ...] = ()) -> Flown:
    sc = load_scenario(
        ROOT / "scenarios" / "mars-default.yaml", ["camera.width=512", "camera.height=512"]
    )
    world = World(sc)
    sensors = SimSensors(world)
    pipeline = Pipeline(world.camera, PipelineConfig(0.7, 10.0, 2000.0))
    nav: RelativeNavigator | None = None
    t, travelled, prev = 0.0, 0.0, None
    out = Flown([], [], [])
    for _ in range(frames):
        sensors.wait_until(t)
        frame = sensors.read()
        assert frame is not None and sensors.last is not None
        truth = sensors.last.truth
        if frame.index in dropouts:
            frame = dataclasses.replace(frame, altimeter_range_m=None)
        if nav is None:
            start = Pose(truth.R_world_from_cam, truth.p_cam_in_world)
            nav = RelativeNavigator(world.camera, start, np.random.default_rng(0), bundle=bundle)
        out.steps.append(nav.step(frame))
        if prev is not None:
            travelled += float(np.hypot(*(truth.p_cam_in_world[:2] - prev)))
        prev = truth.p_cam_in_world[:2].copy()
        out.truths.append(truth)
        out.travelled.append(travelled)
        t = pipeline.step(frame).next_trigger_s
    return out


@pytest.fixture(scope="module")
def adjusted() -> Flown:
    return fly(10, BundleConfig())


def test_ten_frames_stay_within_half_a_percent_of_distance(adjusted: Flown) -> None:
    methods = [s.method for s in adjusted.steps]
    assert methods[0] == "start"
    assert methods[1] == "relative"  # no 3-D points yet: essential matrix + altimeter scale
    assert set(methods[2:]) == {"resection"}
    assert adjusted.drift().max() <= 0.005
    for s, t in zip(adjusted.steps, adjusted.truths, strict=True):
        assert s.pose is not None
        dz = s.pose.p_cam_in_world[2] - t.p_cam_in_world[2]
        assert abs(dz) <= 0.003 * t.height_above_ground_m, (s.index, dz)
        true_heading = Pose(t.R_world_from_cam, t.p_cam_in_world).heading_deg
        dh = (s.pose.heading_deg - true_heading + 180.0) % 360.0 - 180.0
        assert abs(dh) <= 0.1, (s.index, dh)


def test_window_grows_and_holds_the_height_above_its_ground(adjusted: Flown) -> None:
    frames = [s.bundle_frames for s in adjusted.steps]
    assert frames[:3] == [0, 2, 3]
    assert max(frames) == 6  # the default window
    agl = [
        (s.height_agl_m, t.height_above_ground_m)
        for s, t in zip(adjusted.steps, adjusted.truths, strict=True)
    ]
    known = [(a, h) for a, h in agl[1:] if a is not None]
    assert len(known) >= 8  # a range drop-out still has its ground plane
    for a, h in known:
        assert abs(a - h) <= 0.01 * h
    assert all(s.bundle_rms_px < 0.6 for s in adjusted.steps[1:])


def test_the_adjustment_reduces_the_drift(adjusted: Flown) -> None:
    plain = fly(10, None)
    assert all(s.bundle_frames == 0 and s.height_agl_m is None for s in plain.steps)
    assert plain.drift().max() <= 0.01
    assert adjusted.drift()[1:].mean() < 0.6 * plain.drift()[1:].mean()


def test_start_with_the_reference_range_dropped_out_takes_this_frames() -> None:
    flown = fly(3, BundleConfig(), dropouts=(0,))
    assert [s.method for s in flown.steps] == ["start", "relative", "resection"]
    assert flown.drift().max() <= 0.005


def test_window_must_hold_two_frames() -> None:
    cam = CameraModel.from_fov(64, 64, 70.0)
    with pytest.raises(InputError, match="window"):
        RelativeNavigator(cam, Pose.nadir([0.0, 0.0, 2000.0]), np.random.default_rng(0), window=1)
