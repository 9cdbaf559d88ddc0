"""The gondola's devices as the flight software's Sensors: a camera on the MJPEG emulator
(real HTTP) and a TFmini-S on its pty emulator, triggered together."""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from ilp.camera import CameraModel
from ilp.errors import SensorError
from ilp.hardware.altimeter import TFminiS
from ilp.hardware.camera import VideoCamera
from ilp.hardware.emulate.altimeter import TFminiEmulator
from ilp.hardware.emulate.camera import MjpegEmulator
from ilp.hardware.sensors import DeviceSensors
from ilp.onboard.sensors import Sensors

ROWS, COLS = 96, 128
MODEL = CameraModel(width=COLS, height=ROWS, fx=100.0, fy=100.0, cx=63.5, cy=47.5)


def scene(t_s: float) -> NDArray[np.uint8]:
    """A ramp with a band that moves with time (no two frames alike)."""
    img = np.repeat(np.linspace(16, 240, COLS)[None, :], ROWS, axis=0).round().astype(np.uint8)
    img[:16] = 40 + int(t_s * 200.0) % 160
    return img


def height(t_s: float) -> float:
    """The range the altimeter emulator sees: 2.50 m rising 1 cm a second."""
    return 2.5 + 0.01 * t_s


@pytest.fixture
def devices() -> Iterator[dict[str, Any]]:
    with (
        MjpegEmulator(scene, rate_hz=25.0) as video,
        TFminiEmulator(height, rate_hz=100.0) as laser,
        VideoCamera(
            video.url, MODEL, open_timeout_s=1.0, read_timeout_s=0.5, grab_timeout_s=0.3
        ) as camera,
        TFminiS(laser.port, timeout_s=0.2) as altimeter,
    ):
        yield {
            "video": video,
            "laser": laser,
            "sensors": DeviceSensors(camera, altimeter, MODEL, frame_timeout_s=1.0),
        }


def test_a_trigger_gives_a_frame_with_its_range(devices: dict[str, Any]) -> None:
    sensors: DeviceSensors = devices["sensors"]
    assert isinstance(sensors, Sensors)
    frames = [sensors.read() for _ in range(3)]
    assert [f.index for f in frames] == [0, 1, 2]
    assert all(a.t_s < b.t_s for a, b in itertools.pairwise(frames))
    for f in frames:
        assert f.camera is MODEL and f.image.shape == (ROWS, COLS) and f.bits == 8
        assert f.image.dtype == np.uint16
        # The ramp, within JPEG's error.
        ramp = np.linspace(16, 240, COLS)
        assert np.abs(f.image[40:].mean(axis=0) - ramp).mean() < 3.0
        # The emulator's range at about that time, to the device's centimetre.
        assert f.altimeter_range_m is not None
        assert 2.49 <= f.altimeter_range_m <= 2.5 + 0.01 * (sensors.now_s() + 5.0)
    assert sensors.faults == []


def test_an_altimeter_fault_is_a_frame_without_a_range_and_is_kept(
    devices: dict[str, Any],
) -> None:
    sensors: DeviceSensors = devices["sensors"]
    devices["laser"].set_mode("weak_signal")
    frame = sensors.read()
    assert frame.altimeter_range_m is None
    assert [(f.device, f.fault) for f in sensors.faults] == [("altimeter", "weak_signal")]
    devices["laser"].set_mode("normal")
    assert sensors.read().altimeter_range_m is not None


def test_a_camera_with_no_usable_frame_is_a_named_sensor_error(
    devices: dict[str, Any],
) -> None:
    sensors: DeviceSensors = devices["sensors"]
    sensors.read()
    devices["video"].set_mode("corrupt")
    with pytest.raises(SensorError, match="camera: no usable frame within 1 s"):
        sensors.read()
    assert sensors.faults and all(f.device == "camera" for f in sensors.faults)
    assert "corrupt" in {f.fault for f in sensors.faults}
    devices["video"].set_mode("normal")
    deadline = time.monotonic() + 10.0
    while True:  # the camera recovers: triggers give frames again
        try:
            sensors.read()
            break
        except SensorError:
            assert time.monotonic() < deadline, "the camera did not recover"
