"""The on-board loop: frame checks and the trigger rule."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from ilp.camera import CameraModel
from ilp.errors import InputError, SensorError
from ilp.onboard import Frame, Pipeline, PipelineConfig, Sensors, check_frame
from ilp.onboard.pipeline import _FixWindow

CAM = CameraModel.from_fov(64, 48, 70.0)


def _frame(**kw: object) -> Frame:
    base: dict[str, object] = {
        "index": 0,
        "t_s": 0.0,
        "image": np.zeros((48, 64), np.uint16),
        "bits": 12,
        "camera": CAM,
        "altimeter_range_m": 1000.0,
    }
    base.update(kw)
    return Frame(**base)  # type: ignore[arg-type]


def test_trigger_follows_the_overlap_rule() -> None:
    p = Pipeline(CAM, PipelineConfig(overlap=0.7, nominal_speed_mps=10.0, initial_height_m=2000))
    r = p.step(_frame(altimeter_range_m=1000.0))
    fov_along = math.radians(CAM.fov_deg[1])
    assert r.cycle_s == pytest.approx(0.3 * 2 * 1000.0 * math.tan(fov_along / 2) / 10.0)
    assert r.next_trigger_s == pytest.approx(r.cycle_s)
    assert r.estimate is None


def test_dropout_keeps_the_last_height() -> None:
    p = Pipeline(CAM, PipelineConfig(overlap=0.7, nominal_speed_mps=10.0, initial_height_m=2000))
    first = p.step(_frame(altimeter_range_m=None))
    assert first.height_m == 2000.0
    p.step(_frame(index=1, t_s=50.0, altimeter_range_m=1500.0))
    third = p.step(_frame(index=2, t_s=100.0, altimeter_range_m=None))
    assert third.height_m == 1500.0


def test_cycle_bounds() -> None:
    cfg = PipelineConfig(0.7, 10.0, 2000.0, min_cycle_s=5.0, max_cycle_s=20.0)
    p = Pipeline(CAM, cfg)
    assert p.step(_frame(altimeter_range_m=1.0)).cycle_s == 5.0
    assert p.step(_frame(altimeter_range_m=4000.0)).cycle_s == 20.0


@pytest.mark.parametrize(
    ("kw", "words"),
    [
        ({"image": np.zeros((48, 64), np.uint8)}, "dtype uint8"),
        ({"image": np.zeros((10, 10), np.uint16)}, "shape (10, 10)"),
        ({"image": np.full((48, 64), 5000, np.uint16)}, "exceeds 12 bits"),
        ({"altimeter_range_m": -3.0}, "not positive finite"),
        ({"altimeter_range_m": float("nan")}, "not positive finite"),
        ({"t_s": float("inf")}, "not finite"),
        ({"bits": 0}, "bits=0"),
    ],
)
def test_bad_frames_are_rejected(kw: dict[str, object], words: str) -> None:
    with pytest.raises(SensorError, match="frame 0") as info:
        check_frame(_frame(**kw))
    assert words in str(info.value)


def test_bad_config() -> None:
    with pytest.raises(InputError, match="overlap"):
        PipelineConfig(1.0, 10.0, 2000.0)
    with pytest.raises(InputError, match="nominal_speed_mps"):
        PipelineConfig(0.7, 0.0, 2000.0)
    with pytest.raises(InputError, match="fix_drift_frac"):
        PipelineConfig(0.7, 10.0, 2000.0, fix_drift_frac=-0.001)
    with pytest.raises(InputError, match="reference_sigma_z_m"):
        PipelineConfig(0.7, 10.0, 2000.0, reference_sigma_z_m=float("nan"))


@pytest.mark.parametrize("lag", [0, 2, 3])
def test_fix_windows_abut(lag: int) -> None:
    # 100 m steps, a window each 1 km: the frames whose pairs were not yet in the mosaic (the
    # last ``lag``) open the next window with the window's last frame; none is skipped.
    track = _FixWindow(1000.0, lag)
    windows = []
    for k in range(60):
        got = track.add(k, np.array([100.0 * k, 0.0, 2000.0]))
        if got is not None:
            windows.append(got)
            assert [i for i, _, _ in track.entries] == list(range(k - lag, k + 1))
            assert track.length_m == pytest.approx(100.0 * lag)
    assert len(windows) >= 5
    for a, b in itertools.pairwise(windows):
        assert b[0][0] == a[-1][0]
    frames = {i for w in windows for i, _, _ in w}
    assert frames == set(range(windows[-1][-1][0] + 1))
    for w in windows:
        # The track since the window's first frame, as the navigation flew it.
        assert w[0][2] == 0.0
        assert w[-1][2] == pytest.approx(100.0 * (w[-1][0] - w[0][0]))
        # Each attempt comes once fix_track_m is flown; the window holds all of it but the
        # last lag steps.
        assert w[-1][2] == pytest.approx(1000.0 - 100.0 * lag)


def test_simulated_sensors_are_sensors() -> None:
    from pathlib import Path

    from ilp.scenario import load_scenario
    from ilp.sim.sensors import SimSensors
    from ilp.sim.world import World

    root = Path(__file__).resolve().parents[2]
    sc = load_scenario(root / "scenarios" / "lab-ptb.yaml", ["camera.width=64", "camera.height=48"])
    assert isinstance(SimSensors(World(sc)), Sensors)
