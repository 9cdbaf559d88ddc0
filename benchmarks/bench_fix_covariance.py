"""Are the on-board fixes' covariances honest? Normalised errors of the fixes of flown runs.

For each accepted fix of each run folder (``ilp fly``'s ``trajectory.csv``), the error of the
fixed position and altitude against the truth of the frame it fixes, normalised by the
covariance the fusion was given:

- horizontal: ``eᵀ C⁻¹ e / 2`` (mean 1 for an honest 2-D covariance), with ``C`` the match's
  covariance alone and with the in-window drift term ``(k · window)²`` per axis for several
  ``k`` (``PipelineConfig.fix_drift_frac``), and the ``k`` that makes the mean 1;
- vertical: ``(e_z / σz)²`` (mean 1 when honest), σz the offset's σ and the reference's
  vertical σ in quadrature.

It also fits the random walk of the relative chain's altitude over one fix window:
``sqrt(mean(Δe_z²) / n) / step`` over spans of ``n`` frames, the basis of
``FusionConfig.vertical_drift_frac`` (and the same per horizontal axis, against
``FusionConfig.drift_frac``).

Run::

    .venv/bin/python benchmarks/bench_fix_covariance.py RUN [RUN ...] [--used-frac 0.002]
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import numpy as np
from scipy.optimize import brentq


def _f(value: str) -> float:
    return float(value) if value else math.nan


def read_fixes(run: Path, used_frac: float) -> list[dict[str, float]]:
    """The accepted fixes of a run: error (x, y, z), the match's covariance, the window."""
    with (run / "trajectory.csv").open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    by_frame = {r["frame"]: r for r in rows}
    out = []
    for r in rows:
        if not r.get("fix_frame") or r.get("fix_found") != "1":
            continue
        truth = by_frame[r["fix_frame"]]
        window = _f(r["fix_window_m"])
        drift = (used_frac * window) ** 2
        out.append(
            {
                "ex": _f(r["fix_x_m"]) - _f(truth["true_x_m"]),
                "ey": _f(r["fix_y_m"]) - _f(truth["true_y_m"]),
                "ez": _f(r["fix_alt_m"]) - _f(truth["true_alt_m"]),
                # The offset at the window's centre, without the tilt that carries it.
                "ez_centre": _f(truth["est_alt_m"]) + _f(r["fix_dz_m"]) - _f(truth["true_alt_m"]),
                "sz": _f(r["fix_sigma_z_m"]),
                "chain_ez": _f(truth["est_alt_m"]) - _f(truth["true_alt_m"]),
                "xx": _f(r["fix_cov_xx_m2"]) - drift,
                "xy": _f(r["fix_cov_xy_m2"]),
                "yy": _f(r["fix_cov_yy_m2"]) - drift,
                "window": window,
            }
        )
    return out


def nees_xy(fixes: list[dict[str, float]], frac: float) -> float:
    """Mean ``eᵀ C⁻¹ e / 2`` with the drift term of ``frac`` of the window per axis."""
    values = []
    for f in fixes:
        d = (frac * f["window"]) ** 2
        cov = np.array([[f["xx"] + d, f["xy"]], [f["xy"], f["yy"] + d]])
        e = np.array([f["ex"], f["ey"]])
        values.append(float(e @ np.linalg.solve(cov, e)) / 2.0)
    return float(np.mean(values))


def chain_walk(run: Path, span: int) -> tuple[float, float]:
    """The chain's random walk per step over ``span`` frames, as a fraction of a step: its
    altitude, and its horizontal position per axis."""
    with (run / "trajectory.csv").open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    err = np.array(
        [[_f(r[f"est_{a}"]) - _f(r[f"true_{a}"]) for a in ("x_m", "y_m", "alt_m")] for r in rows]
    )
    xy = np.array([[_f(r["true_x_m"]), _f(r["true_y_m"])] for r in rows])
    step = float(np.median(np.hypot(*np.diff(xy, axis=0).T)))
    d = err[span:] - err[:-span]
    vertical = math.sqrt(float(np.nanmean(d[:, 2] ** 2)) / span) / step
    horizontal = math.sqrt(float(np.nanmean(d[:, :2] ** 2)) / span) / step
    return vertical, horizontal


def main() -> None:
    """Print the normalised errors of the runs' fixes."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument(
        "--used-frac",
        type=float,
        default=0.002,
        help="fix_drift_frac the runs flew with (taken out to get the match's covariance)",
    )
    args = parser.parse_args()
    every: list[dict[str, float]] = []
    for run in args.runs:
        fixes = read_fixes(run, args.used_frac)
        every += fixes
        ez = np.array([f["ez"] for f in fixes])
        sz = np.array([f["sz"] for f in fixes])
        walk = {n: chain_walk(run, n) for n in (5, 10, 15)}
        walks = ", ".join(
            f"n={n}: {100 * v:.2f} % (horizontal {100 * h:.2f} %)" for n, (v, h) in walk.items()
        )
        print(
            f"{run}: {len(fixes)} fixes; horizontal NEES/2: match only "
            f"{nees_xy(fixes, 0.0):.2f}, with {args.used_frac:.2%} "
            f"{nees_xy(fixes, args.used_frac):.2f}"
            f"; vertical (e/σ)² {np.nanmean((ez / sz) ** 2):.2f}, |e_z| median "
            f"{np.nanmedian(np.abs(ez)):.1f} m max {np.nanmax(np.abs(ez)):.1f} m; chain altitude "
            f"walk per step {walks}"
        )
    print(f"all {len(every)} fixes: horizontal NEES/2 against k (fraction of the window):")
    for k in (0.0, 0.001, 0.0015, 0.002, 0.0025, 0.003):
        print(f"  k = {k:.2%}: {nees_xy(every, k):.2f}")
    if nees_xy(every, 0.0) > 1.0 > nees_xy(every, 0.05):
        k1 = brentq(lambda k: nees_xy(every, k) - 1.0, 0.0, 0.05)
        print(f"  mean 1 at k = {k1:.3%}")
    ez = np.array([f["ez"] for f in every])
    sz = np.array([f["sz"] for f in every])
    chain = np.array([f["chain_ez"] for f in every])
    centre = np.array([f["ez_centre"] for f in every])
    rms, chain_rms = math.sqrt(np.nanmean(ez**2)), math.sqrt(np.nanmean(chain**2))
    print(
        f"vertical: (e/σ)² mean {np.nanmean((ez / sz) ** 2):.2f}; fix |e_z| RMS {rms:.1f} m "
        f"(the offset at the window's centre, without the tilt: "
        f"{math.sqrt(np.nanmean(centre**2)):.1f} m) against the chain's {chain_rms:.1f} m at "
        "the same frames"
    )


if __name__ == "__main__":
    main()
