"""Fixtures of the simulator's tests: a flown run folder written from the truth."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest
from affine import Affine

from ilp.dem import Dem, write_dem
from ilp.scenario import load_scenario
from ilp.sim.world import World

REPO = Path(__file__).resolve().parents[2]
SMOOTH = REPO / "scenarios" / "mars-smooth-plain.yaml"
_SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
_NADIR_Q = (0.0, 1.0, 0.0, 0.0)  # world-from-camera, scalar first: image up to grid north

#: ``(root, shift_m=(0, 0), scenario=SMOOTH, centres=..., half_m=700) -> (run folder, world)``
RunWriter = Callable[..., tuple[Path, World]]


def _write_run(
    root: Path,
    shift_m: tuple[float, float] = (0.0, 0.0),
    scenario: Path = SMOOTH,
    centres: Sequence[tuple[float, float]] = ((0.0, 0.0), (800.0, 100.0)),
    half_m: float = 700.0,
) -> tuple[Path, World]:
    """A run folder of square frames (seed 5) whose 'on-board' DEM is the truth at about
    two ground pixels a cell, in a map moved by ``shift_m`` (the navigation error)."""
    sc = load_scenario(scenario, ["seed=5"])
    world = World(sc)
    run = root / "run"
    run.mkdir(parents=True)
    cell = 2.0 * world.camera.gsd_m(sc.balloon.float_height_m)
    summary = {
        "scenario": {"name": sc.name, "file": str(scenario)},
        "seed": 5,
        "origin": {"lat_deg": sc.location.lat_deg, "lon_deg": sc.location.lon_deg},
        "terrain": {"resolution_m": world.resolution_m},
        "dem": {"cell_m": cell},
    }
    (run / "summary.json").write_text(json.dumps(summary), encoding="utf-8")
    fps = [
        {"frame": k, "polygon_xy_m": (_SQUARE * half_m + np.asarray(c)).tolist()}
        for k, c in enumerate(centres)
    ]
    (run / "footprints.json").write_text(json.dumps({"footprints": fps}), encoding="utf-8")
    cols = ["frame", "true_x_m", "true_y_m", "est_x_m", "est_y_m"]
    cols += [f"true_q{c}" for c in "wxyz"] + [f"est_q{c}" for c in "wxyz"]
    with (run / "trajectory.csv").open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for k, (x, y) in enumerate(centres):
            w.writerow([k, x, y, x + shift_m[0], y + shift_m[1], *_NADIR_Q, *_NADIR_Q])
    xy = np.asarray(centres, dtype=np.float64)
    lo, hi = xy.min(axis=0) - half_m - 500.0, xy.max(axis=0) + half_m + 500.0
    level = round(math.log2(cell / world.resolution_m))
    win = world.terrain.window(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]), level=level)
    t = win.heights.transform
    moved = Affine(t.a, 0.0, t.c + shift_m[0], 0.0, t.e, t.f + shift_m[1])
    write_dem(run / "dem.tif", Dem(win.heights.array, moved, world.frame.crs, None))
    return run, world


@pytest.fixture
def write_run() -> RunWriter:
    """Writes a run folder (see :func:`_write_run`)."""
    return _write_run
