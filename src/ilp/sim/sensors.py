"""The simulated gondola: camera and laser altimeter seeing the truth through their noise.

:class:`SimSensors` implements :class:`ilp.onboard.sensors.Sensors`, the same interface the
hardware drivers implement, so the on-board pipeline cannot tell (and must not care) whether
it flies in the simulator.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp.onboard.sensors import Frame
from ilp.scenario import AltimeterSpec, CameraSpec, FaultSpec
from ilp.sim.raycast import Heightfield, altimeter_range_m, prepare_heightfield
from ilp.sim.render import ImagerModel, expose, render_radiance
from ilp.sim.terrain import TerrainWindow
from ilp.sim.tolerances import Devices
from ilp.sim.world import TruthState, World
from ilp.streams import stream

__all__ = ["Acquisition", "SimSensors", "altimeter_axis_cam", "imager_model"]


def imager_model(spec: CameraSpec) -> ImagerModel:
    """The detector and optics of a scenario's camera."""
    return ImagerModel(
        full_well_e=spec.full_well_e,
        read_noise_e=spec.read_noise_e,
        prnu_frac=spec.prnu_frac,
        dsnu_e=spec.dsnu_e,
        bits=spec.bits,
        psf_sigma_px=spec.psf_sigma_px,
        target_mean_frac=spec.target_mean_frac,
    )


@dataclass(frozen=True)
class Acquisition:
    """A frame together with the truth it was made from (for the run record, never onboard)."""

    frame: Frame
    truth: TruthState
    sun_dir_world: NDArray[np.float64]
    true_range_m: float
    exposure: float
    window: TerrainWindow
    surface: Heightfield
    timings_s: dict[str, float]
    #: The fault injected into this frame (``"blank"``, ``"blur"``), or ``""``.
    fault: str = ""


def _inject(
    image: NDArray[np.uint16], fault: FaultSpec, read_noise_dn: float, rng: np.random.Generator
) -> NDArray[np.uint16]:
    """The frame as the fault leaves it."""
    if fault.kind == "blur":
        blurred = cv2.GaussianBlur(image.astype(np.float32), (0, 0), fault.blur_px)
        return np.clip(np.rint(blurred), 0, np.iinfo(np.uint16).max).astype(np.uint16)
    level = float(image.mean())
    flat = level + max(read_noise_dn, 1.0) * rng.standard_normal(image.shape)
    return np.clip(np.rint(flat), 0, np.iinfo(np.uint16).max).astype(np.uint16)


def altimeter_axis_cam(spec: AltimeterSpec) -> NDArray[np.float64]:
    """Unit beam direction of the altimeter in the camera frame, from its boresight angles."""
    ax, ay = (math.radians(a) for a in spec.boresight_deg)
    d = np.array([math.tan(ay), -math.tan(ax), 1.0])
    return d / np.linalg.norm(d)


class SimSensors:
    """Camera and altimeter of the simulated gondola.

    Parameters
    ----------
    world : World
        The world to observe.
    end_s : float or None
        Time after which :meth:`read` reports the end of the flight.
    """

    def __init__(self, world: World, end_s: float | None = None) -> None:
        self.world = world
        self.end_s = end_s
        spec = world.scenario
        self.imager = imager_model(spec.camera)
        self.patterns = self.imager.fixed_patterns(
            (world.camera.height, world.camera.width), stream(world.seed, "imager-patterns")
        )
        self._alt_spec = spec.altimeter
        self._alt_axis_cam = altimeter_axis_cam(spec.altimeter)
        self._faults = {f.frame: f for f in spec.faults}
        self._index = 0
        self.last: Acquisition | None = None

    def now_s(self) -> float:
        """Simulation time, seconds since the start."""
        return self.world.t_s

    def wait_until(self, t_s: float) -> None:
        """Advance the world to ``t_s``."""
        self.world.advance_to(t_s)

    def read(self) -> Frame | None:
        """Take a frame now; ``None`` once the flight's duration is over."""
        if self.end_s is not None and self.world.t_s > self.end_s:
            return None
        self.last = self.acquire()
        return self.last.frame

    def acquire(self) -> Acquisition:
        """Render the camera image and fire the altimeter at the current instant."""
        world = self.world
        seed = world.seed
        index = self._index
        self._index += 1
        truth = world.truth()
        sun = world.sun_direction(truth)
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        window = world.footprint_window(truth, sun)
        timings["terrain_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        # Prepared once, shared by the renderer, the altimeter and the footprint casts.
        surface = prepare_heightfield(window.heights)
        timings["prepare_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        radiance = render_radiance(
            surface,
            window.albedo,
            world.true_camera,
            truth.R_world_from_cam,
            truth.p_cam_in_world,
            sun,
            photometry=world.scenario.camera.photometry,
        )
        image, exposure = expose(
            radiance, self.imager, self.patterns, stream(seed, "frame-noise", index)
        )
        fault = self._faults.get(index)
        if fault is not None:
            im = self.imager
            read_noise_dn = im.read_noise_e * (2**im.bits - 1) / im.full_well_e
            image = _inject(image, fault, read_noise_dn, stream(seed, "fault", index))
        timings["render_s"] = time.perf_counter() - t0
        # The beam as mounted (its misalignment from the calibrated boresight), the range as
        # the device measures it (its bias and scale), then its noise.
        axis_world = truth.R_world_from_cam @ (world.devices.mount_R @ self._alt_axis_cam)
        true_range = float(altimeter_range_m(surface, truth.p_cam_in_world, axis_world))
        measured = self._altimeter(true_range, stream(seed, "altimeter", index), world.devices)
        frame = Frame(
            index=index,
            t_s=truth.t_s,
            image=image,
            bits=self.imager.bits,
            camera=world.camera,
            altimeter_range_m=measured,
        )
        return Acquisition(
            frame,
            truth,
            sun,
            true_range,
            float(exposure),
            window,
            surface,
            timings,
            fault.kind if fault is not None else "",
        )

    def _altimeter(
        self, true_range_m: float, rng: np.random.Generator, devices: Devices
    ) -> float | None:
        spec = self._alt_spec
        if not math.isfinite(true_range_m) or true_range_m > spec.max_range_m:
            return None
        if rng.random() < spec.dropout_probability:
            return None
        sigma = math.hypot(spec.range_noise_m, spec.range_noise_frac * true_range_m)
        return max(float(devices.measure(true_range_m) + sigma * rng.standard_normal()), 1e-3)
