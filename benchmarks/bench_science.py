"""Benchmark: the science levels of one 1024 × 1024 frame on one core, against GRASS GIS.

The frame's DEM tile is what the on-board mosaic holds under a 1024 × 1024 frame at twice
the ground sample distance: 512 × 512 cells of 5.5 m, simulated Mars terrain
(``ilp.sim.terrain.SyntheticTerrain`` of the default terrain spec: fractal, craters, channels,
ridges, dunes) plus 1 m white noise and NaN gaps (three discs, ~4 % of the tile), float32.
The frame's image is a textured synthetic 1024 × 1024 uint16 of 12 significant bits: the
same terrain at 2.75 m, Lambert-shaded under a 35° sun with its albedo, plus shot noise.

Timed, each the median of ``--runs`` after a warm-up, numba, OpenCV and BLAS on ONE thread:

- coarse: :func:`ilp.onboard.science.features.coarse_features` (target ≤ 20 ms);
- each deeper level: ``extract_ridges``, ``segment``, ``image_texture``;
- full: coarse + the three deeper levels (target ≤ 300 ms).

The peer, in the same run when ``grass`` is on PATH (``scripts/setup-peers``), on the same
tile in a temporary XY location with ``OMP_NUM_THREADS=1``, each module call timed:
coarse = ``r.param.scale method=feature size=3`` + ``r.param.scale method=slope`` +
``r.univar`` of the slope (the GIS route to class shares and slope statistics); full = coarse
+ the closest GIS equivalent of the ridge and channel levels: ``r.mapcalc`` of the ridge/peak
and the channel classes, ``r.thin`` of each and ``r.to.vect type=line`` of each. GRASS has
no crater circle fit nor image texture statistics, so its "full" does less than ours.

Run::

    .venv/bin/python benchmarks/bench_science.py [--runs 7] [--grass-runs 3]
"""

from __future__ import annotations

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402 - the thread pins must precede the numeric imports
import math  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from _grass import run_grass  # noqa: E402
from ilp.dem import Dem, write_dem  # noqa: E402
from ilp.onboard.science.features import coarse_features  # noqa: E402
from ilp.onboard.science.ridges import extract_ridges  # noqa: E402
from ilp.onboard.science.segment import Segmentation, segment  # noqa: E402
from ilp.onboard.science.texture import image_texture  # noqa: E402
from ilp.scenario import TerrainSpec  # noqa: E402
from ilp.sim.craters import Craters  # noqa: E402
from ilp.sim.terrain import SyntheticTerrain  # noqa: E402

CELLS = 512
CELL_M = 5.5
PIXELS = 1024
BITS = 12
NOISE_M = 1.0

GRASS_SCRIPT = """\
set -euo pipefail
now() { date +%s.%N; }
r.in.gdal -o input="$1" output=dem --quiet
g.region raster=dem
step() { local name=$1; shift; local t0; t0=$(now); "$@" --quiet --overwrite > /dev/null;
         echo "$name $(echo "$(now) - $t0" | bc)"; }
for k in $(seq "$2"); do
  step feature r.param.scale input=dem output=feat method=feature size=3
  step slope r.param.scale input=dem output=slope method=slope size=3
  t0=$(now); r.univar -e map=slope percentile=90 > /dev/null
  echo "univar $(echo "$(now) - $t0" | bc)"
  step mapcalc r.mapcalc \
    "expression=ridge = if(feat == 5 || feat == 6, 1, null()); chan = if(feat == 3, 1, null())"
  step thin_r r.thin input=ridge output=ridge_t
  step thin_c r.thin input=chan output=chan_t
  step vect_r r.to.vect input=ridge_t output=ridge_v type=line
  step vect_c r.to.vect input=chan_t output=chan_v type=line
done
g.version
"""
COARSE_STEPS = ("feature", "slope", "univar")
FULL_STEPS = (*COARSE_STEPS, "mapcalc", "thin_r", "thin_c", "vect_r", "vect_c")


X0 = Y0 = 20000.0


def make_tile(seed: int = 11) -> tuple[Dem, NDArray[np.uint16], Craters]:
    """The DEM tile (512² at 5.5 m, noise, gaps), the frame image (1024², 12 bits) and the
    truth catalogue of the craters with their centres in the tile."""
    side = CELLS * CELL_M
    x0, y0 = X0, Y0
    spec = TerrainSpec()
    terrain = SyntheticTerrain(spec, CELL_M, seed)
    dem_w = terrain.synthesize(x0, y0, x0 + side, y0 + side)
    truth = terrain.crater_catalog((x0, y0, x0 + side, y0 + side))
    rng = np.random.default_rng(seed)
    z = dem_w.heights.array[:CELLS, :CELLS].astype(np.float64)
    z += rng.normal(0.0, NOISE_M, z.shape)
    rows, cols = np.mgrid[:CELLS, :CELLS]
    for _ in range(3):
        r, c, rad = rng.uniform(0, CELLS), rng.uniform(0, CELLS), rng.uniform(15, 35)
        z[(rows - r) ** 2 + (cols - c) ** 2 < rad**2] = np.nan
    dem = Dem(z.astype(np.float32), dem_w.heights.transform, None, None)

    img_w = SyntheticTerrain(spec, CELL_M / 2, seed).synthesize(x0, y0, x0 + side, y0 + side)
    h = img_w.heights.array[:PIXELS, :PIXELS].astype(np.float64)
    alb = img_w.albedo[:PIXELS, :PIXELS].astype(np.float64)
    gy, gx = np.gradient(h, CELL_M / 2)
    sun = math.radians(35.0)
    # Sun from the west, 35° above the horizon; rows run south, so -gy is the northward slope.
    nz = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
    shade = np.clip((math.sin(sun) - math.cos(sun) * gx) * nz, 0.0, None)
    radiance = alb * shade
    dn = radiance / np.percentile(radiance, 99.5) * 0.8 * (2**BITS - 1)
    dn = rng.poisson(np.clip(dn, 0, None)).astype(np.float64)
    img = np.clip(dn, 0, 2**BITS - 1).astype(np.uint16)
    return dem, img, truth


def crater_scores(seg: Segmentation, truth: Craters, dem: Dem) -> str:
    """Recall, false fits and diameter error of the craters on the simulated tile.

    Recall counts the true craters of 12 cells and more whose rim lies whole in the tile and
    off the gaps; a fit is false when no true crater (of any size the terrain holds, from 4
    cells) is within a quarter of its diameter with a diameter within 30 %.
    """
    fits = seg.craters
    x0, _, _, y1 = dem.bounds
    valid = np.isfinite(dem.array)
    rows = (y1 - truth.y_m) / CELL_M
    cols = (truth.x_m - x0) / CELL_M
    r_cells = truth.diameter_m / 2 / CELL_M
    inside = (rows > r_cells) & (cols > r_cells) & (rows < CELLS - r_cells)
    inside &= cols < CELLS - r_cells
    whole = np.zeros(len(truth), bool)
    for i in np.flatnonzero(inside & (truth.diameter_m >= 12 * CELL_M)):
        r0, c0, rad = rows[i], cols[i], 1.2 * r_cells[i]
        sl = valid[int(r0 - rad) : int(r0 + rad) + 1, int(c0 - rad) : int(c0 + rad) + 1]
        whole[i] = bool(sl.all())

    def match(i: int) -> int:
        if len(fits) == 0:
            return -1
        dist = np.hypot(fits.x_m - truth.x_m[i], fits.y_m - truth.y_m[i])
        good = (dist < 0.25 * truth.diameter_m[i]) & (
            np.abs(fits.diameter_m / truth.diameter_m[i] - 1.0) < 0.3
        )
        return int(np.argmin(np.where(good, dist, np.inf))) if good.any() else -1

    matched = {i: match(i) for i in range(len(truth))}
    # A fit is true when some true crater matches it (its best fit or not).
    true_fit = np.zeros(len(fits), bool)
    for k in range(len(fits)):
        dist = np.hypot(truth.x_m - fits.x_m[k], truth.y_m - fits.y_m[k])
        rel = np.abs(truth.diameter_m / fits.diameter_m[k] - 1.0)
        true_fit[k] = bool(np.any((dist < 0.25 * truth.diameter_m) & (rel < 0.3)))
    target = np.flatnonzero(whole)
    hits = [i for i in target if matched[i] >= 0]
    errs = [abs(fits.diameter_m[matched[i]] / truth.diameter_m[i] - 1.0) for i in hits]
    fresh = [i for i in target if truth.fresh[i]]
    fresh_hits = [i for i in fresh if matched[i] >= 0]
    med = f"{100 * float(np.median(errs)):.1f} %" if errs else "n/a"
    return (
        f"recall {len(hits)}/{len(target)} of the true craters >= 12 cells whole in the tile "
        f"(fresh {len(fresh_hits)}/{len(fresh)}), {int((~true_fit).sum())} of {len(fits)} fits "
        f"match no true crater, median |dD|/D of the found {med}"
    )


def _median_ms(fn: Callable[[], object], runs: int) -> tuple[float, float]:
    fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times), 1e3 * min(times)


def run_grass_peer(dem_path: Path, runs: int) -> dict[str, object] | None:
    """Time the GIS route in a temporary XY location; None when GRASS is not installed."""
    return run_grass(GRASS_SCRIPT, [str(dem_path), str(runs)], FULL_STEPS)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--grass-runs", type=int, default=3)
    args = parser.parse_args()
    cv2.setNumThreads(1)

    t0 = time.perf_counter()
    dem, img, truth = make_tile()
    t_make = time.perf_counter() - t0
    ridges = extract_ridges(dem)
    seg = segment(dem, ridges)

    def full() -> None:
        coarse_features(dem)
        r = extract_ridges(dem)
        segment(dem, r)
        image_texture(img, BITS)

    rows = {
        "coarse (coarse_features)": _median_ms(lambda: coarse_features(dem), args.runs),
        "ridges (extract_ridges)": _median_ms(lambda: extract_ridges(dem), args.runs),
        "segments (segment)": _median_ms(lambda: segment(dem, ridges), args.runs),
        "texture (image_texture)": _median_ms(lambda: image_texture(img, BITS), args.runs),
        "full = coarse + ridges + segments + texture": _median_ms(full, args.runs),
    }
    valid = float(np.isfinite(dem.array).mean())
    print(
        f"science benchmark: DEM tile {CELLS} x {CELLS} cells of {CELL_M} m (default terrain "
        f"spec, {NOISE_M} m noise, {100 * valid:.1f} % valid; made in {t_make:.1f} s), "
        f"image {PIXELS} x {PIXELS} uint16 of {BITS} bits; one core"
    )
    for name, (med, best) in rows.items():
        print(f"  {name:45s} {med:8.1f} ms median of {args.runs} (min {best:.1f})")
    print(f"  found: {len(ridges.lines_xy_m)} crest lines, {len(seg.craters)} craters "
          f"(largest {seg.features['crater_largest_d_m']:.0f} m), {len(seg.channels)} "
          "channels")  # fmt: skip
    print(f"  craters against the terrain's truth: {crater_scores(seg, truth, dem)}")
    coarse_ms, full_ms = (
        rows["coarse (coarse_features)"][0],
        rows["full = coarse + ridges + segments + texture"][0],
    )
    print(f"  targets: coarse <= 20 ms {'meets' if coarse_ms <= 20 else 'misses'}, "
          f"full <= 300 ms {'meets' if full_ms <= 300 else 'misses'}")  # fmt: skip
    if args.grass_runs < 1:
        print("  --grass-runs 0: peer skipped in this run")
        return
    with tempfile.TemporaryDirectory() as tmp:
        dem_path = write_dem(Path(tmp) / "tile.tif", dem)
        grass = run_grass_peer(dem_path, args.grass_runs)
    if grass is None:
        print("  GRASS not installed (scripts/setup-peers): peer skipped in this run")
        return
    times = grass["times"]
    assert isinstance(times, dict)
    med = {k: 1e3 * statistics.median(v) for k, v in times.items() if v}
    g_coarse = sum(med[k] for k in COARSE_STEPS)
    g_full = sum(med[k] for k in FULL_STEPS)
    steps = ", ".join(f"{k} {v:.0f}" for k, v in med.items())
    print(f"  peer {grass['version']}, median of {args.grass_runs} per module (ms): {steps}")
    print(f"  peer coarse (r.param.scale feature + slope, r.univar): {g_coarse:.1f} ms; "
          f"ratio GRASS / ILP {g_coarse / coarse_ms:.1f}x")  # fmt: skip
    print(f"  peer full (+ r.mapcalc, r.thin x2, r.to.vect x2): {g_full:.1f} ms; "
          f"ratio GRASS / ILP {g_full / full_ms:.1f}x")  # fmt: skip


if __name__ == "__main__":
    main()
