"""Localisation and DEM accuracy of whole simulated flights over several seeds.

Each seed is another world (terrain, wind, gondola, noise), so the spread over seeds is the
honest uncertainty of the figures one flight gives. For each flight: the horizontal drift as
a percentage of the distance travelled (maximum after frame 10, and final), the heading and
altitude errors, the height-above-ground error when the navigator reports it, the DEM's
per-pair co-registered RMSE in ground sample distances, the mosaic's absolute and
co-registered RMSE, and the smallest share of an inner footprint the DEM measured; with the
absolute fixes on board, the fused horizontal and altitude errors beside the relative chain's,
the fixes accepted and their normalised errors (``estimate.fused``).

Run::

    .venv/bin/python benchmarks/bench_accuracy.py [--frames 120] [--seeds 0 1 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from ilp.scenario import load_scenario
from ilp.sim.flight import fly

ROOT = Path(__file__).resolve().parents[1]


def figures(summary: dict[str, Any]) -> dict[str, Any]:
    """The accuracy figures of one run's summary."""
    est = summary["estimate"]
    dem = summary.get("dem") or {}
    drift = est.get("drift_pct_of_distance_after_frame_10") or {}
    head = est.get("heading_error_deg") or {}
    pair = dem.get("pair_rmse_coregistered_m") or {}
    mosaic = dem.get("mosaic") or {}
    gsd = dem.get("gsd_m") or float("nan")
    return {
        "seed": summary["seed"],
        "km": summary["truth"]["distance_m"] / 1e3,
        "lost": est.get("frames_lost"),
        "drift_max_pct": drift.get("max"),
        "drift_final_pct": drift.get("final"),
        "heading_max_deg": head.get("max"),
        "heading_final_deg": head.get("final"),
        "altitude_max_pct_of_height": est.get("altitude_error_pct_of_height_max"),
        "altitude_drift_max_pct": est.get("altitude_drift_pct_of_distance_max"),
        "height_agl_max_pct": est.get("height_agl_error_pct_max"),
        "pair_rmse_mean_gsd": (pair.get("mean") or float("nan")) / gsd,
        "pair_rmse_max_gsd": (pair.get("max") or float("nan")) / gsd,
        "mosaic_rmse_m": mosaic.get("rmse_m"),
        "mosaic_coreg_gsd": (mosaic.get("rmse_coregistered_m") or float("nan")) / gsd,
        "footprint_min_pct": 100.0
        * ((dem.get("footprint_measured_fraction") or {}).get("min_inner") or float("nan")),
        **_fused_figures(est.get("fused") or {}),
        "run_s": summary["timings_s"]["total_s"],
    }


def _fused_figures(fused: dict[str, Any]) -> dict[str, Any]:
    """The fused estimate's figures (none when the run fused no fixes)."""
    if not fused.get("available") or "relative_only" not in fused:
        return {}
    rel = fused["relative_only"]
    nees = fused.get("fix_normalised_error") or {}
    return {
        "fixes_accepted": f"{fused['fixes_accepted']}/{fused['fixes_attempted']}",
        "fused_horizontal_max_m": fused["horizontal_error_m"]["max"],
        "relative_horizontal_max_m": rel["horizontal_error_m"]["max"],
        "fused_altitude_max_m": fused["altitude_error_m"]["max"],
        "relative_altitude_max_m": rel["altitude_error_m"]["max"],
        "fix_nees_horizontal": nees.get("horizontal"),
        "fix_nees_vertical": nees.get("vertical"),
    }


def main() -> None:
    """Fly the seeds and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "mars-default.yaml"))
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    console = Console()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            scenario = load_scenario(args.scenario, [f"seed={seed}"]).with_frames(args.frames)
            with console.status(f"flying seed {seed}, {args.frames} frames"):
                result = fly(scenario, Path(tmp) / f"seed{seed}")
            rows.append(figures(result.summary))
            console.print(f"seed {seed}: done in {rows[-1]['run_s']:.0f} s")
    table = Table(title=f"{Path(args.scenario).stem}, {args.frames} frames")
    table.add_column("figure")
    for row in rows:
        table.add_column(f"seed {row['seed']}", justify="right")
    for key in rows[0]:
        if key != "seed":
            values = (row[key] for row in rows)
            table.add_row(key, *(f"{v:.3g}" if isinstance(v, float) else str(v) for v in values))
    console.print(table)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
