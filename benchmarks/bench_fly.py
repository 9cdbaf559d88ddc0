"""Time ``ilp fly scenarios/mars-default.yaml`` (set-up included) stage by stage, and its size.

The targets (issue 16, on a 2-core machine): the default flight of 120 frames in 4 min and
50 frames in 60 s. There is no external peer for a whole simulated flight; the peer in the
same run is the same flight with the simulator and the flight software taking turns on one
thread (``--serial``: what ``ilp fly`` did before they ran side by side), and the same seed
must give the same bytes both ways (checked here on the trajectory, the DEM and the frames).

A warm-up flight of one frame first loads numba's cache, so compilation is not counted
(``scripts/setup`` compiles it once, ``python -m ilp.warmup``). The flight is written with
``--products full``, and the size of the run folder is reported for each ``--products``
level: ``full``; ``standard`` (all but ``pairs/``); ``minimal`` (the files
:data:`ilp.sim.flight.MINIMAL_PRODUCTS`). Peak memory (max RSS) is reported too.

Run::

    .venv/bin/python benchmarks/bench_fly.py [--frames 120] [--serial]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

from ilp.ground.report import write_report
from ilp.scenario import load_scenario
from ilp.sim.flight import MINIMAL_PRODUCTS, fly

ROOT = Path(__file__).resolve().parents[1]
#: Stages shown, in order (summary.json timings_s; wait_s is the flight software waiting for
#: the simulator's next frame or its checks).
STAGES = (
    "setup_s", "dynamics_s", "terrain_s", "prepare_s", "render_s", "onboard_s", "navigation_s",
    "stereo_s", "grid_s", "fix_s", "science_s", "dem_truth_s", "io_s", "downlink_s",
    "tail_s", "products_s", "dem_error_s", "overview_s", "references_s", "post_flight_s",
    "wait_s", "report_s", "total_s",
)  # fmt: skip
#: Files compared between the two schedules.
SAME_BYTES = ("trajectory.csv", "dem.tif", "ortho.tif", "frames/frame_00001.png")


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def _flight(frames: int, out: Path, concurrent: bool) -> dict[str, Any]:
    scenario = load_scenario(ROOT / "scenarios" / "mars-default.yaml").with_frames(frames)
    t0 = time.perf_counter()
    result = fly(scenario, out, concurrent=concurrent, products="full")
    t1 = time.perf_counter()
    write_report(out)
    t2 = time.perf_counter()
    timings = dict(result.summary["timings_s"])
    timings["report_s"] = t2 - t1
    timings["total_s"] = t2 - t0
    return timings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--serial", action="store_true", help="Also fly the one-thread peer.")
    args = parser.parse_args()
    budget_s = 60.0 if args.frames <= 50 else 240.0
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        fly(load_scenario(ROOT / "scenarios" / "mars-default.yaml").with_frames(1), root / "warm")
        runs = {"concurrent": _flight(args.frames, root / "concurrent", True)}
        run = root / "concurrent"
        full = _size(run)
        standard = full - _size(run / "pairs")
        minimal = sum((run / name).stat().st_size for name in MINIMAL_PRODUCTS)
        if args.serial:
            runs["serial"] = _flight(args.frames, root / "serial", False)
            same = all(
                (run / n).read_bytes() == (root / "serial" / n).read_bytes() for n in SAME_BYTES
            )
    rss_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(f"ilp fly mars-default --frames {args.frames} (report included), stage by stage [s]:")
    print(f"  {'stage':14s}" + "".join(f"{name:>12s}" for name in runs))
    for key in STAGES:
        print(f"  {key:14s}" + "".join(f"{t.get(key, 0.0):12.1f}" for t in runs.values()))
    total = runs["concurrent"]["total_s"]
    print(f"  ratio to the {budget_s:.0f} s budget: {total / budget_s:.2f}")
    if args.serial:
        print(f"  concurrent / serial: {total / runs['serial']['total_s']:.2f}")
        print(f"  same bytes both ways ({', '.join(SAME_BYTES)}): {same}")
    print(f"  peak RSS {rss_gib:.2f} GiB")
    mb = 1e6
    print(
        f"  run folder: full {full / mb:.0f} MB, standard {standard / mb:.0f} MB, "
        f"minimal {minimal / mb:.1f} MB"
    )


if __name__ == "__main__":
    main()
