"""Benchmark: absolute localisation of a local DEM strip against MOLA-like and HRSC-like DEMs.

The issue's targets: one fix <= 1 s over a 50 km search radius on ONE core; against MOLA-like
data success >= 95 % with error <= 0.5 reference cell once the mosaic covers >= 10 km of
track (median <= 0.2 cell); against HRSC-like data error <= 1 cell; false fixes (error > 3
cells accepted) <= 1 %. Run::

    .venv/bin/python benchmarks/bench_locate.py [--trials 20] [--radius 50000]

The truth is the default scenario's terrain (rugged, cratered). Each trial cuts a track-like
strip (``--track-km`` long, 2.8 km wide, heading 70-110 deg, 5.5 m cells) from the truth at a
random place, adds white noise (2.5 m, the mosaic's ~0.8 GSD), a vertical offset
(N(0, 100 m)), a tilt (N(0, 0.1 deg) each axis), holes (3 % of the cells and a few blobs) and
moves its georeference by a random prior error (uniform in a disc of 0.9 x the search radius);
then locates it against both products over ``--radius``. Errors are in reference cells (the
matching grid's cell: the product's finer side in the flight plane, 393 m for the MOLA-like
grid at 32 deg N, 50 m for the HRSC-like one). The same number of strips cut from ground
outside the search region (80-120 km away) measures false fixes there. The peer for the time
is ``cv2.matchTemplate`` (TM_CCOEFF_NORMED, no mask, holes filled with the mean) on the same
coarse grids; its integer peak's error is printed too.

``--scenarios NAME ...`` runs the terrain campaign instead (BENCHMARKS.md, "Absolute fix
across terrains"): for each scenario's terrain and each ``--track-km`` length, ``--trials``
strips cut at truth level ``--level`` with a heading error (``--heading-err-deg`` RMS) and a
scale error (``--scale-err`` RMS) about their centre, and as many from outside the region;
MOLA-like on every strip, HRSC-like on every ``--hrsc-every``-th; one table row per terrain,
length and product. ``--features`` and ``--smoothing-m`` change the match's feature maps.

``--outside N`` runs only N strips from outside the search region (the false-accept rate);
``--run DIR`` first locates consecutive windows of a flight's own mosaic ``DIR/dem.tif`` on
``DIR/reference/``; ``--cache DIR`` keeps the products (the HRSC-like one takes ~75 s).
"""

from __future__ import annotations

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402 - the thread pins must precede the numeric imports
import math  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from rasterio.crs import CRS  # noqa: E402
from rasterio.transform import Affine  # noqa: E402
from rasterio.warp import Resampling, reproject  # noqa: E402
from rich.progress import track  # noqa: E402
from scipy import ndimage  # noqa: E402

from ilp.dem import Dem, read_dem, write_dem  # noqa: E402
from ilp.mars import FlightFrame  # noqa: E402
from ilp.onboard.nav.absolute import (  # noqa: E402
    LocateConfig,
    LocateResult,
    gradient_features,
    locate,
    morphometric_features,
)
from ilp.scenario import load_scenario  # noqa: E402
from ilp.sim.reference import make_reference  # noqa: E402
from ilp.sim.terrain import make_terrain  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
WIDTH_M = 2800.0
LEVEL = 2  # truth level of the strips: 4 x 1.37 m = 5.5 m, the mosaic's cell


def strip(
    terrain: object,
    crs: CRS,
    center: tuple[float, float],
    length_m: float,
    rng: np.random.Generator,
    prior_m: tuple[float, float],
    level: int = LEVEL,
    errors: tuple[float, float] = (0.0, 0.0),
) -> Dem:
    """A track-like strip of the truth with noise, offset, tilt, holes and a prior error.

    ``errors`` = (heading error RMS in degrees, scale error RMS as a fraction): the strip is
    drawn rotated and scaled about its centre by one draw of each, as a mosaic built with
    the relative localisation's heading and scale errors is. The height noise is the
    mosaic's 2.5 m per 5.5 m cell (less at coarser levels, as area means of it) plus 1 m
    RMS correlated over ~100 m (pair-to-pair offsets).
    """
    heading = math.radians(rng.uniform(70.0, 110.0))  # clockwise from north
    ux, uy = math.sin(heading), math.cos(heading)
    hx = 0.5 * (abs(ux) * length_m + abs(uy) * WIDTH_M)
    hy = 0.5 * (abs(uy) * length_m + abs(ux) * WIDTH_M)
    cx, cy = center
    rot = math.radians(rng.normal(0.0, errors[0]))
    scale = 1.0 + rng.normal(0.0, errors[1])
    pad = 200.0 + length_m * (abs(rot) + abs(scale - 1.0))
    make = getattr(terrain, "synthesize", None) or terrain.window  # type: ignore[attr-defined]
    win = make(cx - hx - pad, cy - hy - pad, cx + hx + pad, cy + hy + pad, level=level)
    truth = win.heights.array.astype(np.float64)
    tw = win.heights.transform
    # The strip's own grid: the window's lattice without the pad.
    p_cells = int(pad // tw.a)
    t = tw @ Affine.translation(p_cells, p_cells)
    rows, cols = truth.shape[0] - 2 * p_cells, truth.shape[1] - 2 * p_cells
    xs = t.c + (np.arange(cols) + 0.5) * t.a - cx
    ys = t.f + (np.arange(rows) + 0.5) * t.e - cy
    gx, gy = np.meshgrid(xs, ys)
    # Where each strip cell really is: rotated by the heading error and scaled about the centre.
    qx = scale * (math.cos(rot) * gx + math.sin(rot) * gy) + cx
    qy = scale * (-math.sin(rot) * gx + math.cos(rot) * gy) + cy
    z = ndimage.map_coordinates(
        truth, [(qy - tw.f) / tw.e - 0.5, (qx - tw.c) / tw.a - 0.5], order=1, mode="nearest"
    )
    along = gx * ux + gy * uy
    across = -gx * uy + gy * ux
    inside = (np.abs(along) <= length_m / 2) & (np.abs(across) <= WIDTH_M / 2)
    tilt = np.radians(rng.normal(0.0, 0.1, 2))
    z = z + rng.normal(0.0, 100.0) + np.tan(tilt[0]) * gx + np.tan(tilt[1]) * gy
    z += rng.normal(0.0, 2.5 * 5.5 / t.a, z.shape)
    smooth = ndimage.gaussian_filter(rng.normal(0.0, 1.0, z.shape), 100.0 / t.a)
    z += smooth / max(float(np.std(smooth)), 1e-12)
    holes = rng.random(z.shape) < 0.03
    blobs = np.zeros(z.shape, bool)
    for _ in range(4):
        blobs[rng.integers(rows), rng.integers(cols)] = True
    holes |= ndimage.binary_dilation(blobs, iterations=max(1, int(rng.integers(55, 220) / t.a)))
    z[~inside | holes] = np.nan
    shifted = Affine(t.a, 0.0, t.c - prior_m[0], 0.0, t.e, t.f - prior_m[1])
    return Dem(z.astype(np.float32), shifted, crs, float("nan"))


def peer_time(
    local: Dem, reference: Dem, result: LocateResult, radius: float, prior: tuple[float, float]
) -> tuple[float, float]:
    """cv2.matchTemplate on the search level's grids: (seconds, error in search cells)."""
    cell = result.search_cell_m
    x0, y0, x1, y1 = local.bounds
    rad = math.ceil(radius / cell)
    lt = Affine(cell, 0, math.floor(x0 / cell) * cell, 0, -cell, math.ceil(y1 / cell) * cell)
    lrows = math.ceil((lt.f - y0) / cell)
    lcols = math.ceil((x1 - lt.c) / cell)
    st = Affine(cell, 0, lt.c - rad * cell, 0, -cell, lt.f + rad * cell)
    loc = np.full((lrows, lcols), np.nan, np.float32)
    ref = np.full((lrows + 2 * rad, lcols + 2 * rad), np.nan, np.float32)
    t0 = time.perf_counter()
    reproject(local.array, loc, src_transform=local.transform, src_crs=local.crs,
              dst_transform=lt, dst_crs=local.crs, src_nodata=np.nan, dst_nodata=np.nan,
              resampling=Resampling.average, num_threads=1)  # fmt: skip
    src = reference.as_float().astype(np.float32)
    reproject(src, ref, src_transform=reference.transform, src_crs=reference.crs,
              dst_transform=st, dst_crs=local.crs, src_nodata=np.nan, dst_nodata=np.nan,
              resampling=Resampling.average, num_threads=1)  # fmt: skip
    loc = np.where(np.isfinite(loc), loc, np.nanmean(loc)).astype(np.float32)
    ref = np.where(np.isfinite(ref), ref, np.nanmean(ref)).astype(np.float32)
    score = cv2.matchTemplate(ref, loc, cv2.TM_CCOEFF_NORMED)
    _, _, _, (c, r) = cv2.minMaxLoc(score)
    dt = time.perf_counter() - t0
    return dt, float(math.hypot(c - rad - prior[0] / cell, r - rad + prior[1] / cell))


def run(args: argparse.Namespace) -> None:
    cv2.setNumThreads(1)
    sc = load_scenario(ROOT / "scenarios" / "mars-default.yaml")
    frame = FlightFrame(sc.location.lat_deg, sc.location.lon_deg)
    terrain = make_terrain(sc.terrain, 1.37, sc.seed, frame)
    crs = CRS.from_wkt(frame.crs.to_wkt())
    length = args.track_km[0] * 1000.0
    radius = args.radius
    half = 0.5 * args.area_km * 1000.0
    span = half + radius + length / 2 + 5000.0
    bounds = (-span, -span, span, span)
    refs: dict[str, Dem] = {}
    for name in args.refs:
        t0 = time.perf_counter()
        spec = getattr(sc.reference, name)
        cached = None if args.cache is None else args.cache / f"{name}-{span:.0f}.tif"
        if cached is not None and cached.is_file():
            refs[name] = read_dem(cached)
            print(f"{name}: {refs[name].shape} cells read from {cached}")
            continue
        refs[name] = make_reference(terrain, frame, spec, bounds, np.random.default_rng(7))
        if cached is not None:
            write_dem(cached, refs[name])
        print(f"{name}: {refs[name].shape} cells made in {time.perf_counter() - t0:.1f} s")
    if args.outside > 0:
        outside_only(args, terrain, crs, refs)
        return
    rng = np.random.default_rng(args.seed)
    cfg = LocateConfig(search_radius_m=radius)
    rows: dict[str, list[tuple[float, ...]]] = {n: [] for n in refs}
    outside: dict[str, list[tuple[bool, float, float]]] = {n: [] for n in refs}
    margins: dict[str, list[tuple[float, float]]] = {n: [] for n in refs}
    peers: dict[str, list[tuple[float, float]]] = {n: [] for n in refs}
    for k in range(args.trials):
        center = (float(rng.uniform(-half, half)), float(rng.uniform(-half, half)))
        rho, phi = 0.9 * radius * math.sqrt(rng.random()), rng.uniform(0, 2 * math.pi)
        prior = (rho * math.cos(phi), rho * math.sin(phi))
        local = strip(terrain, crs, center, length, rng, prior)
        # The same kind of strip from ground 80-120 km away, placed where the prior says.
        far_d, far_phi = rng.uniform(80e3, 120e3), rng.uniform(0, 2 * math.pi)
        far_c = (center[0] + far_d * math.cos(far_phi), center[1] + far_d * math.sin(far_phi))
        far = strip(terrain, crs, far_c, length, rng, (far_c[0] - center[0], far_c[1] - center[1]))
        for name, ref in refs.items():
            t0 = time.perf_counter()
            res = locate(local, ref, cfg)
            dt = time.perf_counter() - t0
            err = math.hypot(res.shift_m[0] - prior[0], res.shift_m[1] - prior[1]) / res.cell_m
            rows[name].append((dt, err, float(res.found), res.confidence, res.sigma_m / res.cell_m))
            bad = res.found and err > 3
            res_far = locate(far, ref, cfg)
            outside[name].append((res_far.found, res_far.peak, res_far.secondary / res_far.peak))
            margins[name].append((res.peak, res.secondary / res.peak))
            peers[name].append(peer_time(local, ref, res, radius, prior))
            print(
                f"  {k:3d} {name}: {'fix ' if res.found else 'none'} err {err:6.3f} cells "
                f"sigma {res.sigma_m / res.cell_m:5.3f} conf {res.confidence:.2f} "
                f"{dt * 1000:6.0f} ms{' FALSE FIX' if bad else ''}"
                f"{'' if res.found else ' (' + str(res.reason) + ')'}; outside: "
                f"{'FIX' if res_far.found else 'refused'}"
            )
    print()
    for name in refs:
        a = np.array(rows[name])
        dt, err, found, conf, sig = a.T
        ok = found > 0
        good = ok & (err <= 0.5)
        false = ok & (err > 3)
        pt = np.array(peers[name])
        print(f"{name} (cell {locate_cell(refs[name], frame):.0f} m), {len(a)} strips of "
              f"{args.track_km[0]:g} km, search radius {radius / 1000:g} km:")  # fmt: skip
        print(f"  time per fix: median {np.median(dt) * 1000:.0f} ms, max {dt.max() * 1000:.0f} ms")
        print(
            f"  peer cv2.matchTemplate (same level's grids, resampling included): median "
            f"{np.median(pt[:, 0]) * 1000:.0f} ms, ratio ours/peer "
            f"{np.median(dt) / np.median(pt[:, 0]):.2f}; its integer peak within 1 search "
            f"cell in {np.mean(pt[:, 1] <= 1.0) * 100:.0f} %"
        )
        print(f"  accepted {ok.sum()} / {len(a)}; success (accepted, error <= 0.5 cell) "
              f"{good.mean() * 100:.1f} %")  # fmt: skip
        if ok.any():
            e = err[ok]
            z = err[ok] / np.maximum(sig[ok], 1e-9)
            print(f"  error of accepted fixes: median {np.median(e):.3f} cells, p95 "
                  f"{np.percentile(e, 95):.3f}, max {e.max():.3f}; error / sigma median "
                  f"{np.median(z):.2f} (1.18 expected for a 2-D Gaussian)")  # fmt: skip
            print(f"  confidence of accepted fixes: median {np.median(conf[ok]):.2f}")
        print(f"  false fixes (accepted, error > 3 cells): {false.sum()} / {len(a)}")
        far = np.array(outside[name], dtype=float)
        mg = np.array(margins[name])
        print(
            f"  strips from outside the search region accepted: {int(far[:, 0].sum())} / "
            f"{len(far)}; their best peak {np.nanmax(far[:, 1]):.3f}, least secondary/peak "
            f"{np.nanmin(far[:, 2]):.3f} (refused above {LocateConfig().max_secondary_ratio})"
        )
        print(f"  genuine strips: least peak {np.nanmin(mg[:, 0]):.3f}, largest secondary/peak "
              f"{np.nanmax(mg[:, 1]):.3f}")  # fmt: skip


def campaign(args: argparse.Namespace) -> None:
    """Success, error and false fixes per terrain, track length and product.

    For each scenario's terrain and each track length: ``--trials`` strips from inside the
    search region (with heading and scale errors) and as many from 80-120 km outside it
    (any accepted one is a false fix); MOLA-like on every strip, HRSC-like on every
    ``--hrsc-every``-th.
    """
    cv2.setNumThreads(1)
    feats = {"gradients": gradient_features, "morphometric": morphometric_features}
    cfg = LocateConfig(
        search_radius_m=args.radius, features=feats[args.features], smoothing_m=args.smoothing_m
    )
    errs = (args.heading_err_deg, args.scale_err)
    table: list[str] = []
    for name in args.scenarios:
        sc = load_scenario(ROOT / "scenarios" / f"{name}.yaml")
        frame = FlightFrame(sc.location.lat_deg, sc.location.lon_deg)
        terrain = make_terrain(sc.terrain, 1.37, sc.seed, frame)
        crs = CRS.from_wkt(frame.crs.to_wkt())
        half = 0.5 * args.area_km * 1000.0
        span = half + args.radius + max(args.track_km) * 500.0 + 5000.0
        refs: dict[str, Dem] = {}
        for ref_name in ("mola", "hrsc"):
            t0 = time.perf_counter()
            cached = (
                None if args.cache is None else args.cache / f"{name}-{ref_name}-{span:.0f}.tif"
            )
            if cached is not None and cached.is_file():
                refs[ref_name] = read_dem(cached)
                continue
            spec = getattr(sc.reference, ref_name)
            box = (-span, -span, span, span)
            refs[ref_name] = make_reference(terrain, frame, spec, box, np.random.default_rng(7))
            if cached is not None:
                write_dem(cached, refs[ref_name])
            print(f"{name} {ref_name}: made in {time.perf_counter() - t0:.0f} s", flush=True)
        for length_km in args.track_km:
            rng = np.random.default_rng([args.seed, round(length_km * 10)])
            got: dict[str, list[tuple[float, ...]]] = {"mola": [], "hrsc": []}
            reasons: dict[str, Counter[str]] = {"mola": Counter(), "hrsc": Counter()}
            for k in track(range(args.trials), description=f"{name} {length_km:g} km"):
                center = (float(rng.uniform(-half, half)), float(rng.uniform(-half, half)))
                rho = 0.9 * args.radius * math.sqrt(rng.random())
                phi = rng.uniform(0, 2 * math.pi)
                prior = (rho * math.cos(phi), rho * math.sin(phi))
                length = length_km * 1000.0
                local = strip(terrain, crs, center, length, rng, prior, args.level, errs)
                far_d, far_phi = rng.uniform(80e3, 120e3), rng.uniform(0, 2 * math.pi)
                far_c = (
                    center[0] + far_d * math.cos(far_phi),
                    center[1] + far_d * math.sin(far_phi),
                )
                far_prior = (far_c[0] - center[0], far_c[1] - center[1])
                far = strip(terrain, crs, far_c, length, rng, far_prior, args.level, errs)
                for ref_name, ref in refs.items():
                    if ref_name == "hrsc" and k % args.hrsc_every:
                        continue
                    t0 = time.perf_counter()
                    res = locate(local, ref, cfg)
                    dt = time.perf_counter() - t0
                    err = math.hypot(res.shift_m[0] - prior[0], res.shift_m[1] - prior[1])
                    res_far = locate(far, ref, cfg)
                    if not res.found:
                        reasons[ref_name][str(res.reason).split(":")[0]] += 1
                    got[ref_name].append(
                        (float(res.found), err / res.cell_m, dt, float(res_far.found),
                         res.sigma_m / res.cell_m)
                    )  # fmt: skip
            for ref_name, rows in got.items():
                a = np.array(rows)
                found, err, dt, far_found, sig = a.T
                ok = found > 0
                false_in = int(np.sum(ok & (err > 3)))
                false_out = int(far_found.sum())
                e = err[ok]
                med = f"{np.median(e):.3f}" if e.size else "-"
                p95 = f"{np.percentile(e, 95):.3f}" if e.size else "-"
                zz = f"{np.median(e / np.maximum(sig[ok], 1e-9)):.2f}" if e.size else "-"
                line = (
                    f"| {name} | {length_km:g} | {ref_name} | {len(a)} | {ok.mean() * 100:.1f} % "
                    f"| {np.mean(ok & (err <= 0.5)) * 100:.1f} % "
                    f"| {np.mean(ok & (err <= 1.0)) * 100:.1f} % | {med} | {p95} | {zz} "
                    f"| {false_in} / {len(a)} | {false_out} / {len(a)} "
                    f"| {np.median(dt) * 1000:.0f} ms |"
                )
                table.append(line)
                print(line, dict(reasons[ref_name]), flush=True)
    print()
    print(
        "| terrain | track km | product | strips | accepted | success (<= 0.5 cell) "
        "| within 1 cell | median error (cells) | p95 | median error / sigma "
        "| false fixes, strips inside | accepted from outside | time per fix |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(table))


def outside_only(args: argparse.Namespace, terrain: object, crs: CRS, refs: dict[str, Dem]) -> None:
    """Only strips from ground outside the search region: the false-accept rate."""
    rng = np.random.default_rng(args.seed + 1000)
    cfg = LocateConfig(search_radius_m=args.radius)
    half = 0.5 * args.area_km * 1000.0
    found = {n: 0 for n in refs}
    pairs: dict[str, list[tuple[float, float]]] = {n: [] for n in refs}
    for _ in range(args.outside):
        center = (float(rng.uniform(-half, half)), float(rng.uniform(-half, half)))
        d, phi = rng.uniform(80e3, 120e3), rng.uniform(0, 2 * math.pi)
        far_c = (center[0] + d * math.cos(phi), center[1] + d * math.sin(phi))
        prior = (far_c[0] - center[0], far_c[1] - center[1])
        far = strip(terrain, crs, far_c, args.track_km[0] * 1000.0, rng, prior)
        for name, ref in refs.items():
            res = locate(far, ref, cfg)
            found[name] += int(res.found)
            if math.isfinite(res.peak):
                pairs[name].append((res.peak, res.secondary / res.peak))
    for name in refs:
        p = np.array(pairs[name]).reshape(-1, 2)
        distinct = p[:, 1] <= cfg.max_secondary_ratio
        print(f"{name}: strips from outside the search region accepted {found[name]} / "
              f"{args.outside}; best peak {p[:, 0].max():.3f}, least secondary/peak "
              f"{p[:, 1].min():.3f}; best peak of those distinct enough "
              f"{p[distinct, 0].max() if distinct.any() else float('nan'):.3f} "
              f"(refused below {cfg.min_peak})")  # fmt: skip


def run_folder(run: Path, length_m: float, radius: float) -> None:
    """Locate consecutive windows of a flight's own mosaic (``dem.tif``) on its references.

    The truth of each window's correction is the mean of (true - estimated) horizontal
    position over the frames whose estimated position lies in the window: the mosaic is built
    with the estimated poses, so its ground is off by about the navigation error there (the
    attitude errors add a little that this truth does not hold).
    """
    import csv

    with open(run / "trajectory.csv", newline="") as fh:
        traj = [r for r in csv.DictReader(fh) if r["est_x_m"] not in ("", "nan")]
    est = np.array([[float(r["est_x_m"]), float(r["est_y_m"])] for r in traj])
    true = np.array([[float(r["true_x_m"]), float(r["true_y_m"])] for r in traj])
    dem = read_dem(run / "dem.tif")
    x0, _, x1, _ = dem.bounds
    cfg = LocateConfig(search_radius_m=radius)
    refs = {n: read_dem(run / "reference" / f"{n}.tif") for n in ("mola", "hrsc")}
    print(f"flight mosaic {run / 'dem.tif'}: {dem.shape} cells, windows of {length_m / 1e3:g} km")
    t = dem.transform
    start = x0
    while start + length_m <= x1:
        sel = (est[:, 0] >= start + 0.2 * length_m) & (est[:, 0] < start + 0.8 * length_m)
        c0 = int((start - t.c) / t.a)
        c1 = int((start + length_m - t.c) / t.a)
        win = Dem(dem.array[:, c0:c1], t @ Affine.translation(c0, 0), dem.crs, dem.nodata)
        start += length_m
        if sel.sum() < 2:
            continue
        want = (true[sel] - est[sel]).mean(axis=0)
        line = f"  x {win.bounds[0] / 1e3:6.1f} km, truth ({want[0]:6.1f}, {want[1]:6.1f}) m:"
        for name, ref in refs.items():
            t0 = time.perf_counter()
            res = locate(win, ref, cfg)
            dt = time.perf_counter() - t0
            err = math.hypot(res.shift_m[0] - want[0], res.shift_m[1] - want[1])
            state = "fix " if res.found else "none"
            line += (f"  {name} {state} err {err:6.1f} m = {err / res.cell_m:5.3f} cells "
                     f"sigma {res.sigma_m:5.1f} m {dt * 1e3:4.0f} ms;")  # fmt: skip
        print(line)


def locate_cell(ref: Dem, frame: FlightFrame) -> float:
    """The product's finer cell side in the flight plane near the origin (m)."""
    if ref.crs is not None and ref.crs.is_geographic:
        ppd = 1.0 / ref.resolution[1]
        return math.radians(1 / ppd) * 3396190.0 * math.cos(math.radians(frame.lat0_deg))
    return min(ref.resolution)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20, help="strips per product")
    parser.add_argument("--radius", type=float, default=50_000.0, help="search radius (m)")
    parser.add_argument(
        "--track-km", type=float, nargs="+", default=[12.0], help="strip length(s), km"
    )
    parser.add_argument("--area-km", type=float, default=30.0, help="side of the strips' area")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--cache", type=Path, help="folder to keep the products in")
    parser.add_argument("--refs", nargs="+", default=["mola", "hrsc"], choices=["mola", "hrsc"])
    parser.add_argument(
        "--outside", type=int, default=0, help="only N strips from outside the search region"
    )
    parser.add_argument("--run", type=Path, help="also locate windows of this run's dem.tif")
    parser.add_argument(
        "--scenarios", nargs="+", help="the campaign: these scenarios' terrains (names)"
    )
    parser.add_argument("--level", type=int, default=LEVEL, help="truth level of the strips")
    parser.add_argument("--hrsc-every", type=int, default=4, help="campaign: HRSC on every n-th")
    parser.add_argument("--heading-err-deg", type=float, default=0.15, help="RMS, degrees")
    parser.add_argument("--scale-err", type=float, default=0.002, help="RMS, fraction")
    parser.add_argument(
        "--smoothing-m", type=float, default=LocateConfig().smoothing_m, help="campaign: sigma"
    )
    parser.add_argument(
        "--features", choices=["gradients", "morphometric"], default="gradients",
        help="campaign: the maps correlated",
    )  # fmt: skip
    args = parser.parse_args()
    if args.scenarios:
        campaign(args)
        return
    if args.run is not None:
        run_folder(args.run, args.track_km[0] * 1000.0, args.radius)
    if args.trials > 0:
        run(args)


if __name__ == "__main__":
    main()
