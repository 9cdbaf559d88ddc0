"""Benchmark: terrain features of a 2048 × 2048 DEM, size 9, against GRASS r.param.scale.

The DEM is simulated Mars terrain (``ilp.sim.terrain``, default terrain spec: fractal, craters,
channels, ridges, dunes) at 10 m cells, 20.5 km square, float32. ILP's
``ilp.morphometry.features`` runs on ONE core (numba, OpenCV and BLAS pinned to one thread);
the figure is the median over ``--runs`` after a warm-up, for the computation from the array in
memory (numba's kernels: this process has numba loaded; the same kernels compiled ahead of
time, which a process without numba runs; and their NumPy twins, run when those are not built),
and once more with the GeoTIFF read and the class GeoTIFF written.

Whole commands, process start to exit, in the same run: ``ilp terrain features DEM.tif OUT.tif
--size 9`` (the venv's console script, as a subprocess, the thread pins inherited, Python's
bytecode cache on), one warm-up then the median of ``--cmd-runs``; its output is checked to be
the in-memory classes.

The peer, in the same run when ``grass`` is on PATH (``scripts/setup-peers``): GRASS GIS
``r.param.scale method=feature size=9`` with its default tolerances, in a temporary XY
location, ``OMP_NUM_THREADS=1`` (GRASS 8.2.1's LU pivot search races on more threads, see
tests/data/grass/README.md; the module's own loop is serial). Each of ``--grass-runs`` (after
a warm-up) is one whole ``grass --tmp-location XY --exec`` process doing what ``ilp terrain
features`` does, GeoTIFF in and GeoTIFF out: ``r.in.gdal``, ``g.region``, ``r.param.scale``,
``r.out.gdal``. Reported: the ``r.param.scale`` call alone (its process start to exit, its
reading of the imported raster and writing of its output in GRASS's format included: the
peer figure the target is set against), the import and the export, the whole ``grass``
process, and the session's own start and clean-up (``grass --tmp-location XY --exec true``).
ILP and GRASS runs alternate, so both see the same load. Then the two class maps are compared
cell by cell.

Run::

    .venv/bin/python benchmarks/bench_morphometry.py [--runs 7] [--cmd-runs 5] [--grass-runs 3]
"""

from __future__ import annotations

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402 - the thread pins must precede the numeric imports
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import rasterio  # noqa: E402

from _grass import run_grass  # noqa: E402
from ilp import morphometry  # noqa: E402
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
echo "import $(echo "$t1 - $t0" | bc)"
g.region raster=dem
t0=$(now)
r.param.scale input=dem output=feat method=feature size=@SIZE@ --quiet --overwrite
t1=$(now)
echo "run $(echo "$t1 - $t0" | bc)"
t0=$(now)
r.out.gdal -c input=feat output="$2" type=Byte nodata=0 --quiet --overwrite
t1=$(now)
echo "export $(echo "$t1 - $t0" | bc)"
if [ "$3" = version ]; then g.version; fi
"""
ILP = Path(sys.executable).with_name("ilp")  # the venv's console script


def make_dem() -> Dem:
    """2048 × 2048 cells of simulated terrain at 10 m."""
    side = N * CELL_M
    window = SyntheticTerrain(TerrainSpec(), CELL_M, 7).synthesize(0.0, 0.0, side, side)
    h = window.heights
    return Dem(np.ascontiguousarray(h.array[:N, :N], dtype=np.float32), h.transform, None, None)


def run_grass_peer(dem_path: Path, out_path: Path, version: bool) -> dict[str, object] | None:
    """One whole GRASS process, GeoTIFF to GeoTIFF; None when GRASS is not installed."""
    script = GRASS_SCRIPT.replace("@SIZE@", str(SIZE))
    args = [str(dem_path), str(out_path), "version" if version else "-"]
    return run_grass(script, args, ("import", "run", "export"))


def grass_session() -> float:
    """Seconds of a GRASS session that runs nothing: its start and clean-up."""
    t0 = time.perf_counter()
    subprocess.run(
        ["grass", "--tmp-location", "XY", "--exec", "true"],
        check=True, capture_output=True, env=dict(os.environ, OMP_NUM_THREADS="1"),
    )  # fmt: skip
    return time.perf_counter() - t0


def ilp_command(dem_path: Path, out_path: Path) -> float:
    """Seconds of ``ilp terrain features DEM OUT --size 9``, process start to exit.

    With Python's default bytecode cache (a ``PYTHONDONTWRITEBYTECODE`` of the calling shell
    is dropped): the warm-up run writes ILP's ``.pyc`` files, as a user's first run does.
    """
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    t0 = time.perf_counter()
    subprocess.run(
        [str(ILP), "terrain", "features", str(dem_path), str(out_path), "--size", str(SIZE)],
        check=True, capture_output=True, env=env,
    )  # fmt: skip
    return time.perf_counter() - t0


def whole_commands(
    dem_path: Path, tmp: Path, cmd_runs: int, grass_runs: int
) -> tuple[list[float], dict[str, object] | None]:
    """ILP's whole command and GRASS's whole process, alternating; one warm-up of each.

    Returns ILP's times and, with GRASS installed, GRASS's step times (lists over its runs),
    the whole processes' ``"wall"`` times, the empty sessions' ``"session"`` times and the
    version.
    """
    ilp_out, grass_out = tmp / "cmd.tif", tmp / "grass.tif"
    ilp_command(dem_path, ilp_out)
    warm = run_grass_peer(dem_path, grass_out, version=True)
    grass: dict[str, object] | None = None
    if warm is not None:
        grass_session()
        grass = {"times": {"import": [], "run": [], "export": []}, "wall": [], "session": []}
        grass["version"] = warm["version"]
    ilp_times: list[float] = []
    for k in range(max(cmd_runs, grass_runs)):
        if k < cmd_runs:
            ilp_times.append(ilp_command(dem_path, ilp_out))
        if grass is not None and k < grass_runs:
            one = run_grass_peer(dem_path, grass_out, version=False)
            assert one is not None
            steps, got = grass["times"], one["times"]
            assert isinstance(steps, dict) and isinstance(got, dict)
            for key, values in got.items():
                steps[key].extend(values)
            walls, sessions = grass["wall"], grass["session"]
            assert isinstance(walls, list) and isinstance(sessions, list)
            walls.append(one["wall"])
            sessions.append(grass_session())
    return ilp_times, grass


def median_ms(values: list[float]) -> str:
    return f"{1e3 * statistics.median(values):.1f} ms"


def runs_ms(values: list[float]) -> str:
    return ", ".join(f"{1e3 * v:.0f}" for v in values)


def timed(runs: int, call: Callable[[], object]) -> list[float]:
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        call()
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--cmd-runs", type=int, default=5)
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
        compute = timed(args.runs, lambda: features(dem, size=SIZE))
        # The kernels a process without numba runs (the same bits): compiled ahead of time
        # (python -m ilp.warmup builds them), else the NumPy twins.
        use_numba, aot = morphometry._use_numba, morphometry._aot_kernels
        aot_kernels: list[float] = []
        try:
            morphometry._use_numba = lambda: False
            if aot() is not None:
                same_aot = bool(np.array_equal(features(dem, size=SIZE).classes, ours.classes))
                aot_kernels = timed(args.runs, lambda: features(dem, size=SIZE))
            morphometry._aot_kernels = lambda: None
            same_numpy = bool(np.array_equal(features(dem, size=SIZE).classes, ours.classes))
            numpy_kernels = timed(args.runs, lambda: features(dem, size=SIZE))
        finally:
            morphometry._use_numba, morphometry._aot_kernels = use_numba, aot
        features(dem, size=SIZE, exponent=1.0)  # exponent != 0: the 2-D correlation path
        weighted = timed(max(1, args.runs // 2), lambda: features(dem, size=SIZE, exponent=1.0))

        def with_file_io() -> None:
            fm = features(read_dem(dem_path), size=SIZE)
            classes = Dem(fm.classes, dem.transform, None, 0.0)
            write_dem(Path(tmp) / "ours.tif", classes, compress="lzw")  # as the command

        with_io = timed(max(1, args.runs // 2), with_file_io)
        commands, grass = whole_commands(dem_path, Path(tmp), args.cmd_runs, args.grass_runs)
        with rasterio.open(Path(tmp) / "cmd.tif") as src:
            command_same = bool(np.array_equal(src.read(1), ours.classes))
        theirs = None
        if grass is not None:
            with rasterio.open(Path(tmp) / "grass.tif") as src:
                theirs = src.read(1)

    print(
        f"morphometry benchmark: {N} x {N} cells of {CELL_M:.0f} m simulated terrain (made in "
        f"{t_make:.1f} s), method=feature size={SIZE}, default tolerances (slope 1 deg, "
        "curvature 1e-4)"
    )
    print(f"  ILP features, one core, in memory: {median_ms(compute)} median of {args.runs} "
          f"(min {1e3 * min(compute):.1f}; warm-up {1e3 * warm:.0f} ms)")  # fmt: skip
    if aot_kernels:
        print(f"  ILP features, kernels compiled ahead of time (what a process without numba "
              f"runs), in memory: {median_ms(aot_kernels)} (min {1e3 * min(aot_kernels):.1f}; "
              f"classes identical to numba's: {same_aot})")  # fmt: skip
    else:
        print("  (no ahead-of-time kernels: python -m ilp.warmup builds them)")
    print(f"  ILP features, NumPy kernels (without the ahead-of-time ones), in memory: "
          f"{median_ms(numpy_kernels)} (min {1e3 * min(numpy_kernels):.1f}; "
          f"classes identical to numba's: {same_numpy})")  # fmt: skip
    print(f"  ILP features with GeoTIFF read + write: {median_ms(with_io)}")
    print(f"  ILP features, distance weighting exponent=1 (2-D correlations), in memory: "
          f"{median_ms(weighted)}")  # fmt: skip
    valid = ours.classes > 0
    shares = ", ".join(
        f"{name} {100.0 * np.mean(ours.classes[valid] == code):.1f} %"
        for code, name in FEATURE_NAMES.items()
    )
    print(f"  classes (ILP): {shares}")
    print(f"  ILP whole command, process start to exit (`ilp terrain features DEM.tif OUT.tif "
          f"--size {SIZE}`): {median_ms(commands)} median of {len(commands)} "
          f"(runs {runs_ms(commands)} ms; output identical to the in-memory classes: "
          f"{command_same})")  # fmt: skip
    if grass is None or theirs is None:
        print("  GRASS not installed (scripts/setup-peers): no peer in this run")
        return
    times, walls, sessions = grass["times"], grass["wall"], grass["session"]
    assert isinstance(times, dict) and isinstance(walls, list) and isinstance(sessions, list)
    g_run = statistics.median(times["run"])
    print(f"  peer {grass['version']}, OMP_NUM_THREADS=1:")
    print(f"    r.param.scale call (the peer figure): {median_ms(times['run'])} median of "
          f"{len(times['run'])} (runs {runs_ms(times['run'])} ms)")  # fmt: skip
    print(f"    r.in.gdal import {median_ms(times['import'])}, r.out.gdal export "
          f"{median_ms(times['export'])}; an empty session's start and clean-up "
          f"{median_ms(sessions)}")  # fmt: skip
    print(f"    whole `grass --tmp-location XY --exec` process, GeoTIFF to GeoTIFF (session, "
          f"import, g.region, r.param.scale, export): {median_ms(walls)} (runs "
          f"{runs_ms(walls)} ms)")  # fmt: skip
    both = valid | (theirs > 0)
    same = float(np.mean(ours.classes[both] == theirs[both]))
    mask_same = bool(np.array_equal(valid, theirs > 0))
    print(f"  same class: {100.0 * same:.3f} % of {int(both.sum())} cells "
          f"(no-data cells identical: {mask_same})")  # fmt: skip
    ratio = g_run / statistics.median(compute)
    print(f"  speed ratio GRASS / ILP, computation: {ratio:.1f}x (with ILP's file I/O: "
          f"{g_run / statistics.median(with_io):.1f}x)")  # fmt: skip
    ok = ratio >= 3.0 and same >= 0.995
    print(f"  acceptance (>= 3x faster, >= 99.5 % same class): {'meets' if ok else 'misses'}")
    whole = g_run / statistics.median(commands)
    print(f"  whole command: r.param.scale call / ILP whole command = {whole:.2f}x "
          f"(whole grass process / ILP whole command = "
          f"{statistics.median(walls) / statistics.median(commands):.2f}x)")  # fmt: skip
    ok = whole >= 3.0 and command_same
    print(f"  acceptance (ILP whole command >= 3x faster than the r.param.scale call): "
          f"{'meets' if ok else 'misses'}")  # fmt: skip


if __name__ == "__main__":
    main()
