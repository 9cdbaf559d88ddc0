"""Benchmark: terrain features of a 2048 × 2048 DEM, size 9, against GRASS r.param.scale.

The DEM is simulated Mars terrain (``ilp.sim.terrain``, default terrain spec: fractal, craters,
channels, ridges, dunes) at 10 m cells, 20.5 km square, float32. ILP's
``ilp.morphometry.features`` runs on ONE core (numba, OpenCV and BLAS pinned to one thread);
the figure is the median over ``--runs`` after a warm-up, for the computation from the array in
memory, and once more with the GeoTIFF read and the class GeoTIFF written (what ``ilp terrain
features`` does).

The peer, in the same run when ``grass`` is on PATH (``scripts/setup-peers``): GRASS GIS
``r.param.scale method=feature size=9`` with its default tolerances, in a temporary XY
location, ``OMP_NUM_THREADS=1`` (GRASS 8.2.1's LU pivot search races on more threads, see
tests/data/grass/README.md; the module's own loop is serial). Timed: the ``r.param.scale``
call alone (its reading of the imported raster and writing of its output in GRASS's format
included), median of ``--grass-runs``; the ``r.in.gdal`` import and the ``r.out.gdal`` export
are timed apart and not counted. Then the two class maps are compared cell by cell.

Run::

    .venv/bin/python benchmarks/bench_morphometry.py [--runs 7] [--grass-runs 3]
"""

from __future__ import annotations

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402 - the thread pins must precede the numeric imports
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import rasterio  # noqa: E402

from _grass import run_grass  # noqa: E402
from ilp.dem import Dem, read_dem, write_dem  # noqa: E402
from ilp.morphometry import FEATURE_NAMES, features  # noqa: E402
from ilp.scenario import TerrainSpec  # noqa: E402
from ilp.sim.terrain import SyntheticTerrain  # noqa: E402

N = 2048
CELL_M = 10.0
SIZE = 9

GRASS_SCRIPT = """\
set -euo pipefail
now() { date +%s.%N; }
t0=$(now); r.in.gdal -o input="$1" output=dem --quiet; t1=$(now)
g.region raster=dem
echo "import $(echo "$t1 - $t0" | bc)"
for k in $(seq "$3"); do
  t0=$(now)
  r.param.scale input=dem output=feat method=feature size=@SIZE@ --quiet --overwrite
  t1=$(now)
  echo "run $(echo "$t1 - $t0" | bc)"
done
t0=$(now)
r.out.gdal -c input=feat output="$2" type=Byte nodata=0 --quiet --overwrite
t1=$(now)
echo "export $(echo "$t1 - $t0" | bc)"
g.version
"""


def make_dem() -> Dem:
    """2048 × 2048 cells of simulated terrain at 10 m."""
    side = N * CELL_M
    window = SyntheticTerrain(TerrainSpec(), CELL_M, 7).synthesize(0.0, 0.0, side, side)
    h = window.heights
    return Dem(np.ascontiguousarray(h.array[:N, :N], dtype=np.float32), h.transform, None, None)


def run_grass_peer(dem_path: Path, out_path: Path, runs: int) -> dict[str, object] | None:
    """Time r.param.scale in a temporary XY location; None when GRASS is not installed."""
    script = GRASS_SCRIPT.replace("@SIZE@", str(SIZE))
    return run_grass(script, [str(dem_path), str(out_path), str(runs)], ("import", "run", "export"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--grass-runs", type=int, default=3)
    args = parser.parse_args()
    cv2.setNumThreads(1)

    t0 = time.perf_counter()
    dem = make_dem()
    t_make = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        dem_path = write_dem(Path(tmp) / "dem.tif", dem)
        t0 = time.perf_counter()
        ours = features(dem, size=SIZE)  # warm-up: numba's cache load, OpenCV's first call
        warm = time.perf_counter() - t0
        compute = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            ours = features(dem, size=SIZE)
            compute.append(time.perf_counter() - t0)
        weighted = []  # exponent != 0 takes the 2-D correlation path
        features(dem, size=SIZE, exponent=1.0)
        for _ in range(max(1, args.runs // 2)):
            t0 = time.perf_counter()
            features(dem, size=SIZE, exponent=1.0)
            weighted.append(time.perf_counter() - t0)
        with_io = []
        for _ in range(max(1, args.runs // 2)):
            t0 = time.perf_counter()
            fm = features(read_dem(dem_path), size=SIZE)
            write_dem(Path(tmp) / "ours.tif", Dem(fm.classes, dem.transform, None, 0.0))
            with_io.append(time.perf_counter() - t0)
        grass_path = Path(tmp) / "grass.tif"
        grass = run_grass_peer(dem_path, grass_path, args.grass_runs)
        theirs = None
        if grass is not None:
            with rasterio.open(grass_path) as src:
                theirs = src.read(1)

    ms = 1e3 * statistics.median(compute)
    print(
        f"morphometry benchmark: {N} x {N} cells of {CELL_M:.0f} m simulated terrain (made in "
        f"{t_make:.1f} s), method=feature size={SIZE}, default tolerances (slope 1 deg, "
        "curvature 1e-4)"
    )
    print(f"  ILP features, one core, in memory: {ms:8.1f} ms median of {args.runs} "
          f"(min {1e3 * min(compute):.1f}; warm-up {1e3 * warm:.0f} ms)")  # fmt: skip
    print(f"  ILP features with GeoTIFF read + write: {1e3 * statistics.median(with_io):.1f} ms")
    print(f"  ILP features, distance weighting exponent=1 (2-D correlations), in memory: "
          f"{1e3 * statistics.median(weighted):.1f} ms")  # fmt: skip
    valid = ours.classes > 0
    shares = ", ".join(
        f"{name} {100.0 * np.mean(ours.classes[valid] == code):.1f} %"
        for code, name in FEATURE_NAMES.items()
    )
    print(f"  classes (ILP): {shares}")
    if grass is None or theirs is None:
        print("  GRASS not installed (scripts/setup-peers): no peer in this run")
        return
    times = grass["times"]
    assert isinstance(times, dict)
    g_run = statistics.median(times["run"])
    print(f"  peer {grass['version']}: r.param.scale {1e3 * g_run:.1f} ms median of "
          f"{len(times['run'])} (runs {', '.join(f'{1e3 * t:.0f}' for t in times['run'])} ms; "
          f"not counted: import {1e3 * times['import'][0]:.0f} ms, "
          f"export {1e3 * times['export'][0]:.0f} ms)")  # fmt: skip
    both = valid | (theirs > 0)
    same = float(np.mean(ours.classes[both] == theirs[both]))
    mask_same = bool(np.array_equal(valid, theirs > 0))
    print(f"  same class: {100.0 * same:.3f} % of {int(both.sum())} cells "
          f"(no-data cells identical: {mask_same})")  # fmt: skip
    ratio = g_run / statistics.median(compute)
    print(f"  speed ratio GRASS / ILP: {ratio:.1f}x (with ILP's file I/O: "
          f"{g_run / statistics.median(with_io):.1f}x)")  # fmt: skip
    ok = ratio >= 3.0 and same >= 0.995
    print(f"  acceptance (>= 3x faster, >= 99.5 % same class): {'meets' if ok else 'misses'}")


if __name__ == "__main__":
    main()
