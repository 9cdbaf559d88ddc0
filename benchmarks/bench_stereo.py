"""Benchmark: DEM from one pair of 1024 × 1024 frames (rectify + SGBM + triangulate + grid).

The project target is <= 500 ms on ONE core. Run::

    .venv/bin/python benchmarks/bench_stereo.py [--runs 5]

The script simulates two consecutive frames of the default Mars scenario (84 s apart, 70 %
overlap) and uses their TRUE poses. It prints the median time of the whole chain and of its
steps, the RMSE of the 2×GSD DEM against the true terrain and the completeness over the
overlap; then the same for peers on the same pair: cv2.StereoBM on the same rectified images,
and SGBM in full-DP (8-path) mode, with the time ratios. The disparity search spans the heights
the flight's DEM builder gives it (the pair's tracked interest points, triangulated); one more
case searches the altimeter's default range instead.
"""

from __future__ import annotations

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402 - the thread pins must precede the numeric imports
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from scipy.interpolate import RegularGridInterpolator  # noqa: E402

from ilp.onboard.mapping.builder import sparse_height_range  # noqa: E402
from ilp.onboard.mapping.grid import DemTile, grid_points, snap_bounds  # noqa: E402
from ilp.onboard.nav.pose import Pose  # noqa: E402
from ilp.onboard.nav.pose import triangulate as triangulate_tracks  # noqa: E402
from ilp.onboard.vision.stereo import (  # noqa: E402
    StereoConfig,
    StereoPoints,
    compute_disparity,
    disparity_envelope,
    rectify_pair,
    triangulate,
)
from ilp.onboard.vision.track import Tracker  # noqa: E402
from ilp.scenario import load_scenario  # noqa: E402
from ilp.sim.sensors import Acquisition, SimSensors  # noqa: E402
from ilp.sim.world import World  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def make_pair(size: int) -> tuple[Acquisition, Acquisition]:
    """Two consecutive simulated frames of the default scenario."""
    scenario = load_scenario(
        ROOT / "scenarios" / "mars-default.yaml", [f"camera.width={size}", f"camera.height={size}"]
    )
    world = World(scenario)
    sensors = SimSensors(world)
    first = sensors.acquire()
    world.advance_to(84.0)
    return first, sensors.acquire()


def chain(
    a1: Acquisition,
    a2: Acquisition,
    cfg: StereoConfig,
    matcher: Callable[[], object] | None,
    heights: tuple[float, float] | None = None,
    sparse: np.ndarray | None = None,
) -> tuple[DemTile, StereoPoints, dict[str, float]]:
    """Rectify, match, triangulate and grid at 2 × GSD; returns the tile and step times.

    ``sparse`` (the pair's triangulated tracks) sets the edge test's disparity envelope, as
    in flight; its time is part of the match step."""
    t0 = time.perf_counter()
    rect = rectify_pair(
        a1.frame,
        a2.frame,
        (a1.truth.R_world_from_cam, a1.truth.p_cam_in_world),
        (a2.truth.R_world_from_cam, a2.truth.p_cam_in_world),
        heights,
        config=cfg,
    )
    t1 = time.perf_counter()
    m = matcher() if matcher is not None else None
    env = None if sparse is None else disparity_envelope(rect, sparse, cfg.disparity_margin_px)
    disp = compute_disparity(rect, cfg, m, env)  # type: ignore[arg-type]
    t2 = time.perf_counter()
    pts = triangulate(rect, disp, cfg.sigma_disparity_px, cfg.block_size)
    t3 = time.perf_counter()
    cell = 2.0 * pts.gsd_m
    xy = pts.points[:, :2]
    bounds = snap_bounds((*xy.min(axis=0), *xy.max(axis=0)), cell)
    tile = grid_points(pts.points, pts.sigma_z, bounds, cell, correlation_m=pts.correlation_m)
    t4 = time.perf_counter()
    times = {"rectify": t1 - t0, "match": t2 - t1, "triangulate": t3 - t2, "grid": t4 - t3}
    times["total"] = t4 - t0
    return tile, pts, times


def score(tile: DemTile, a1: Acquisition, a2: Acquisition) -> tuple[float, float]:
    """RMSE against the truth where valid, and the valid fraction of the overlap."""
    truth = a1.window.heights
    txs, tys = truth.cell_centers()
    interp = RegularGridInterpolator(
        (tys[::-1], txs), truth.as_float()[::-1], bounds_error=False, fill_value=np.nan
    )
    xs, ys = tile.dem.cell_centers()
    gx, gy = np.meshgrid(xs, ys)
    zt = interp(np.column_stack([gy.ravel(), gx.ravel()])).reshape(gx.shape)
    ground = np.column_stack([gx.ravel(), gy.ravel(), zt.ravel()])
    overlap = np.isfinite(zt.ravel())
    cam = a1.frame.camera
    for acq in (a1, a2):
        uv = cam.project((ground - acq.truth.p_cam_in_world) @ acq.truth.R_world_from_cam)
        overlap &= (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width - 1)
        overlap &= (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height - 1)
    overlap = overlap.reshape(gx.shape)
    valid = tile.valid & overlap
    err = (tile.dem.array - zt)[valid]
    return float(np.sqrt(np.mean(err**2))), float(valid.sum() / overlap.sum())


def main() -> None:
    """Run the benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--size", type=int, default=1024)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    t = time.perf_counter()
    a1, a2 = make_pair(args.size)
    print(f"simulated the pair in {time.perf_counter() - t:.1f} s")

    def bm() -> object:
        matcher = cv2.StereoBM.create(numDisparities=16, blockSize=15)
        matcher.setUniquenessRatio(10)
        matcher.setSpeckleWindowSize(100)
        matcher.setSpeckleRange(2)
        matcher.setDisp12MaxDiff(1)
        matcher.setTextureThreshold(10)
        return matcher

    # The search range the flight uses: the pair's tracked interest points, triangulated.
    tracker = Tracker(a1.frame.camera)
    tracker.step(a1.frame)
    ts = tracker.step(a2.frame)
    k = ts.stats.tracked
    pose1 = Pose(a1.truth.R_world_from_cam, a1.truth.p_cam_in_world)
    pose2 = Pose(a2.truth.R_world_from_cam, a2.truth.p_cam_in_world)
    tri = triangulate_tracks(pose1, pose2, ts.prev_points[:k], ts.points[:k], a1.frame.camera)
    sparse = tri.points_world[(tri.flags == 0) & (tri.reprojection_error_px < 2.0)]
    flight = sparse_height_range(sparse[:, 2], pose1.p_cam_in_world[2])
    print(f"search heights: altimeter ± margin by default, {flight} from {k} tracked points")
    # The flight's chain: the tracks' heights bound the search and set the edge envelope.
    cases: list[tuple[str, StereoConfig, Callable[[], object] | None, Any, Any]] = [
        ("SGBM, altimeter range", StereoConfig(), None, None, None),
        ("SGBM (5-path, ours)", StereoConfig(), None, flight, sparse),
        ("StereoBM 15x15", StereoConfig(block_size=15), bm, flight, sparse),
        ("SGBM full DP (HH)", StereoConfig(mode="hh"), None, flight, sparse),
    ]
    # Warm every case up first: the first chain run in a process pays fresh memory pages,
    # which would be charged to whichever case came first.
    for _, cfg, matcher, heights, known in cases:
        chain(a1, a2, cfg, matcher, heights, known)
    results = []
    for name, cfg, matcher, heights, known in cases:
        # Only the last run's products are kept: holding every run's points would charge
        # fresh memory pages to the first case measured.
        times = []
        for _ in range(args.runs):
            tile, pts, t = chain(a1, a2, cfg, matcher, heights, known)
            times.append(t)
        med = {k: float(np.median([t[k] for t in times])) for k in times[0]}
        rmse, complete = score(tile, a1, a2)
        results.append((name, med, rmse, complete, pts.gsd_m))
        steps = " ".join(f"{k} {v * 1e3:.0f}" for k, v in med.items() if k != "total")
        print(
            f"{name:22s} total {med['total'] * 1e3:6.0f} ms ({steps} ms)  RMSE {rmse:5.2f} m "
            f"({rmse / pts.gsd_m:.2f} GSD, GSD {pts.gsd_m:.2f} m)  complete {complete:.1%}"
        )
    ours = next(r[1]["total"] for r in results if r[0].endswith("(5-path, ours)"))
    print(f"target <= 500 ms: {'met' if ours <= 0.5 else 'NOT met'} ({ours * 1e3:.0f} ms)")
    for name, med, *_ in (r for r in results if not r[0].endswith("(5-path, ours)")):
        print(f"time ratio {name} / ours: {med['total'] / ours:.2f}")


if __name__ == "__main__":
    main()
