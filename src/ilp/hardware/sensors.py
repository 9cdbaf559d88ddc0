"""The gondola's devices as the flight software's :class:`~ilp.onboard.sensors.Sensors`.

:class:`DeviceSensors` makes one :class:`~ilp.onboard.sensors.Frame` at each trigger from the
camera's newest frame (:class:`~ilp.hardware.camera.VideoCamera`) and the altimeter's reading
triggered right after it (:class:`~ilp.hardware.altimeter.TFminiS`), on the platform's
monotonic clock since the flight began. An altimeter fault is a frame without a range, which
the pipeline already flies through; a camera that gives no usable frame within the trigger's
time-out is a :class:`~ilp.errors.SensorError` naming the fault (the gondola's loop logs it as
a fault and triggers again next cycle). Every device fault is kept in :attr:`faults` for the
telemetry.

The image and the range are not simultaneous: the range is triggered when the grab returns,
a few milliseconds after the frame's exposure (the camera's newest frame is at most one
period old). At the lab rig's 2 cm/s that is well under a millimetre of travel.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from ilp.camera import CameraModel
from ilp.errors import SensorError
from ilp.hardware.altimeter import TFminiS
from ilp.hardware.camera import VideoCamera
from ilp.onboard.sensors import Frame, check_frame

__all__ = ["DeviceFault", "DeviceSensors"]


@dataclass(frozen=True)
class DeviceFault:
    """A device's fault at a trigger: when (flight time), which device, what, and its detail."""

    t_s: float
    device: str
    fault: str
    detail: str


class DeviceSensors:
    """A camera and a laser altimeter as the flight software's sensors.

    Parameters
    ----------
    camera : VideoCamera
        The camera (opened; its frames checked against ``model``).
    altimeter : TFminiS
        The altimeter (opened).
    model : CameraModel
        The camera's calibration, which every frame carries.
    frame_timeout_s : float
        How long a trigger waits for a usable camera frame before it is a sensor error.
    clock : callable
        The platform's clock, seconds (``time.monotonic``); flight time is from its value when
        these sensors are made.
    """

    def __init__(
        self,
        camera: VideoCamera,
        altimeter: TFminiS,
        model: CameraModel,
        *,
        frame_timeout_s: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.camera = camera
        self.altimeter = altimeter
        self.model = model
        self.frame_timeout_s = frame_timeout_s
        self._clock = clock
        self._t0 = clock()
        self._index = 0
        #: Every device fault met, in order.
        self.faults: list[DeviceFault] = []

    def now_s(self) -> float:
        """Platform time, seconds since these sensors were made."""
        return self._clock() - self._t0

    def wait_until(self, t_s: float) -> None:
        """Sleep until platform time ``t_s`` (real time: nothing to advance)."""
        delay = t_s - self.now_s()
        if delay > 0:
            time.sleep(delay)

    def read(self) -> Frame:
        """Trigger: the camera's newest usable frame and the altimeter's reading after it.

        Raises
        ------
        SensorError
            If the camera gives no usable frame within ``frame_timeout_s`` (its last fault
            named), or the frame does not match the calibration.
        """
        deadline = self._clock() + self.frame_timeout_s
        while True:
            shot = self.camera.grab()
            t_s = self.now_s()
            if shot.fault is None and shot.image is not None:
                break
            fault = shot.fault.value if shot.fault is not None else "no_frame"
            self.faults.append(DeviceFault(t_s, "camera", fault, shot.detail))
            if self._clock() >= deadline:
                raise SensorError(
                    f"camera: no usable frame within {self.frame_timeout_s:g} s "
                    f"(last fault: {fault}{': ' + shot.detail if shot.detail else ''})"
                )
        reading = self.altimeter.read()
        if reading.fault is not None:
            self.faults.append(
                DeviceFault(self.now_s(), "altimeter", reading.fault.value, reading.detail)
            )
        frame = Frame(
            index=self._index,
            t_s=t_s,
            image=shot.image,
            bits=shot.bits,
            camera=self.model,
            altimeter_range_m=reading.range_m if reading.fault is None else None,
        )
        check_frame(frame)
        self._index += 1
        return frame
