"""A synthetic flight for the fusion: true poses, a drifting relative chain, absolute fixes.

Shared by ``tests/onboard/nav/test_fusion.py`` and ``benchmarks/bench_fusion.py``.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from ilp.onboard.nav.fusion import FusionConfig, PositionFix
from ilp.onboard.nav.pose import Pose, _exp_so3

__all__ = ["STEP_M", "chain", "fix", "horizontal_m", "truth"]

#: Distance between frames, metres (the default flight: about 800 m).
STEP_M = 800.0


def truth(n: int) -> list[Pose]:
    """A gently turning track at a constant height, nadir camera, ``STEP_M`` between frames."""
    poses, x, y, heading = [], 0.0, 0.0, 80.0
    for k in range(n):
        poses.append(Pose.nadir([x, y, 2000.0], heading))
        heading += 0.15 * math.sin(k / 25.0)
        x += STEP_M * math.sin(math.radians(heading))
        y += STEP_M * math.cos(math.radians(heading))
    return poses


def chain(true: list[Pose], rng: np.random.Generator, config: FusionConfig) -> list[Pose]:
    """The relative navigator's real-time poses of a true track.

    As the real one drifts: its heading walks by ``config.rotation_sigma_deg`` a step and turns
    every later step with it, each step's translation errs by ``config.drift_frac`` of its
    length per axis, and its tilt errs by a slow bounded wander (an AR(1) of σ 0.1° the vertical
    prior of the adjustment keeps it in; 0.02° a step).
    """
    nav = [true[0]]
    heading = 0.0
    tilt = np.zeros(2)
    rho = 0.98
    sigma_step = math.radians(0.1) * math.sqrt(1.0 - rho * rho)
    for a, b in itertools.pairwise(true):
        heading += rng.normal(0.0, math.radians(config.rotation_sigma_deg))
        tilt = rho * tilt + rng.normal(0.0, sigma_step, 2)
        turn = _exp_so3(np.array([0.0, 0.0, heading]))
        step = b.p_cam_in_world - a.p_cam_in_world
        length = float(np.linalg.norm(step))
        p = nav[-1].p_cam_in_world + turn @ step + rng.normal(0.0, config.drift_frac * length, 3)
        r = turn @ _exp_so3(np.array([tilt[0], tilt[1], 0.0])) @ b.R_world_from_cam
        nav.append(Pose(r, p))
    return nav


def fix(pose: Pose, rng: np.random.Generator, sigma_m: float) -> PositionFix:
    """An absolute fix of a true pose's x, y with σ ``sigma_m`` per axis."""
    xy = pose.p_cam_in_world[:2] + rng.normal(0.0, sigma_m, 2)
    var = sigma_m**2
    return PositionFix((float(xy[0]), float(xy[1])), ((var, 0.0), (0.0, var)))


def horizontal_m(a: Pose, b: Pose) -> float:
    """Horizontal distance between two poses' cameras, metres."""
    return float(np.hypot(*(a.p_cam_in_world[:2] - b.p_cam_in_world[:2])))
