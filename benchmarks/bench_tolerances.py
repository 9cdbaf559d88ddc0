"""What manufacturing tolerances cost: drift and DEM error with the devices as built against
the devices as calibrated (issue 18, part 5; the paper's §7).

Each seed is flown twice, in the same run: once with the calibration exact (the peer) and once
with the scenario's ``tolerances`` set to realistic values for a calibrated small gondola
(below), so the penalty is a ratio against the same flight. The figures come from each run's
``summary.json``: the relative navigation's drift (final, % of the distance), the fused
horizontal error at the end, and the mosaic's co-registered and absolute RMSE against the truth.

Realistic tolerances (1 σ, after a laboratory calibration): focal lengths 0.2 %, principal
point 1 px, distortion k1 0.003 and k2 0.001 (residuals of the fit), altimeter bias 0.1 m and
scale 0.1 %, the altimeter's beam 0.1° off its calibrated boresight.

Run::

    .venv/bin/python benchmarks/bench_tolerances.py [--frames 30] [--seeds 0 1 2] [--size 512]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from ilp.scenario import load_scenario
from ilp.sim.flight import fly

ROOT = Path(__file__).resolve().parents[1]
REALISTIC = [
    "tolerances.focal_frac=0.002",
    "tolerances.principal_point_px=1.0",
    "tolerances.distortion=[0.003, 0.001, 0.0, 0.0, 0.0]",
    "tolerances.altimeter_bias_m=0.1",
    "tolerances.altimeter_scale_frac=0.001",
    "tolerances.mounting_deg=0.1",
]


def _figures(summary: dict[str, Any]) -> dict[str, float]:
    est = summary["estimate"]
    mosaic = summary["dem"]["mosaic"]
    return {
        "drift_pct": float(est["drift_pct_of_distance_final"]),
        "fused_final_m": float(est["fused"]["horizontal_error_m"]["final"]),
        "dem_coreg_rmse_m": float(mosaic["rmse_coregistered_m"]),
        "dem_abs_rmse_m": float(mosaic["rmse_m"]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--size", type=int, default=512, help="camera width and height, pixels")
    args = ap.parse_args()
    base = [f"camera.width={args.size}", f"camera.height={args.size}", "downlink.enabled=false"]
    rows: dict[str, list[dict[str, float]]] = {"calibrated": [], "as built": []}
    out = Path(tempfile.mkdtemp(prefix="bench-tolerances-"))
    with Progress(console=Console(stderr=True)) as bar:
        task = bar.add_task("flights", total=2 * len(args.seeds))
        for seed in args.seeds:
            for name, extra in (("calibrated", []), ("as built", REALISTIC)):
                sc = load_scenario(
                    ROOT / "scenarios" / "mars-default.yaml", [*base, f"seed={seed}", *extra]
                ).with_frames(args.frames)
                result = fly(sc, out / f"{name.replace(' ', '-')}-{seed}", products="minimal")
                rows[name].append(_figures(result.summary))
                bar.advance(task)
    table = Table(title=f"mars-default, {args.frames} frames at {args.size}², seeds {args.seeds}")
    table.add_column("figure")
    for name in rows:
        table.add_column(f"{name} (median)")
    table.add_column("as built / calibrated")
    for key in rows["calibrated"][0]:
        cal = statistics.median(r[key] for r in rows["calibrated"])
        built = statistics.median(r[key] for r in rows["as built"])
        table.add_row(key, f"{cal:.3f}", f"{built:.3f}", f"{built / cal:.2f}" if cal else "–")
    Console().print(table)
    for name, rs in rows.items():
        for seed, r in zip(args.seeds, rs, strict=True):
            print(name, seed, {k: round(v, 3) for k, v in r.items()})


if __name__ == "__main__":
    main()
