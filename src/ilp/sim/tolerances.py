"""Manufacturing tolerances (paper §7): the devices as built, drawn around their calibration.

:func:`draw_devices` draws, once per flight, the true camera (focal lengths, principal point,
distortion), the altimeter's range bias and scale error, and the misalignment of its beam from
the calibrated boresight, each with the σ of the scenario's ``tolerances`` section, from the
run's own random stream. The simulator renders with the true camera and ranges along the
true beam; the on-board side keeps the calibration (the scenario's camera and altimeter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ilp.camera import CameraModel
from ilp.scenario import ToleranceSpec
from ilp.sim.gondola import rotation_xyz
from ilp.streams import stream

__all__ = ["Devices", "draw_devices"]


@dataclass(frozen=True)
class Devices:
    """The devices as built.

    Attributes
    ----------
    camera : CameraModel
        The true camera.
    altimeter_bias_m : float
        Added to every true range, metres.
    altimeter_scale : float
        Multiplies every true range (1 + the scale error).
    mount_R : ndarray of shape (3, 3)
        Turns the calibrated beam axis (camera frame) into the true one.
    mounting_deg : (float, float)
        The misalignment about the camera's x and y axes, degrees.
    """

    camera: CameraModel
    altimeter_bias_m: float = 0.0
    altimeter_scale: float = 1.0
    mount_R: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))
    mounting_deg: tuple[float, float] = (0.0, 0.0)

    def measure(self, true_range_m: float) -> float:
        """What the altimeter reads (before its noise) for a true range along its beam."""
        return self.altimeter_scale * true_range_m + self.altimeter_bias_m

    def as_dict(self, calibrated: CameraModel) -> dict[str, Any]:
        """The draws, against the calibration, for the run's summary."""
        c = self.camera
        return {
            "camera": {
                "fx": c.fx,
                "fy": c.fy,
                "cx": c.cx,
                "cy": c.cy,
                "distortion": list(c.distortion),
                "focal_error_frac": [c.fx / calibrated.fx - 1.0, c.fy / calibrated.fy - 1.0],
                "principal_point_error_px": [c.cx - calibrated.cx, c.cy - calibrated.cy],
            },
            "altimeter_bias_m": self.altimeter_bias_m,
            "altimeter_scale_error_frac": self.altimeter_scale - 1.0,
            "altimeter_mounting_deg": list(self.mounting_deg),
        }


def draw_devices(spec: ToleranceSpec, calibrated: CameraModel, seed: int) -> Devices:
    """The devices as built for a flight: the calibration itself when no tolerance is set.

    Parameters
    ----------
    spec : ToleranceSpec
        The σ of each tolerance.
    calibrated : CameraModel
        The camera's calibration (what the on-board side uses).
    seed : int
        The run's root seed (the draws come from its ``"tolerances"`` stream).
    """
    if not spec.enabled:
        return Devices(camera=calibrated)
    rng = stream(seed, "tolerances")
    f = 1.0 + spec.focal_frac * rng.standard_normal(2)
    pp = spec.principal_point_px * rng.standard_normal(2)
    dist = np.asarray(calibrated.distortion) + np.asarray(spec.distortion) * rng.standard_normal(5)
    camera = replace(
        calibrated,
        fx=float(calibrated.fx * f[0]),
        fy=float(calibrated.fy * f[1]),
        cx=float(calibrated.cx + pp[0]),
        cy=float(calibrated.cy + pp[1]),
        distortion=tuple(float(d) for d in dist),  # type: ignore[arg-type]
        name=f"{calibrated.name} (as built)",
    )
    bias = float(spec.altimeter_bias_m * rng.standard_normal())
    scale = float(1.0 + spec.altimeter_scale_frac * rng.standard_normal())
    mount = spec.mounting_deg * rng.standard_normal(2)
    mount_R = rotation_xyz(np.array([math.radians(mount[0]), math.radians(mount[1]), 0.0]))
    return Devices(camera, bias, scale, mount_R, (float(mount[0]), float(mount[1])))
