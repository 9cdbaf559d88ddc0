"""Accuracy of the crater level against the simulator's truth, on the tests' scenes in bulk.

Three kinds of 512 × 512 tiles of 5.5 m (``benchmarks/_crater_scenes.py``): separate craters
(14 a tile, 12-80 cells, half fresh, on a 3 m fractal with 1 m noise and NaN gaps), crater-free
rough ground (6 m fractal, H 0.7, 2 m noise) and a saturated field (400 overlapping craters of
6-90 cells, a power law in diameter). A true crater is found when a fit's centre lies within a
quarter of its diameter and the diameters agree within 30 %.

Run::

    .venv/bin/python benchmarks/accuracy_craters.py [--tiles 8]
"""

from __future__ import annotations

import argparse

import numpy as np
from rich.progress import track

from _crater_scenes import (
    CELL,
    SIDE,
    N,
    crater_scene,
    dense_scene,
    fractal,
    match_fits,
    south_up_dem,
)
from ilp.onboard.science.ridges import extract_ridges
from ilp.onboard.science.segment import segment


def _pct(values: list[float]) -> str:
    v = 100.0 * np.asarray(values)
    return (
        f"median {np.median(v):.1f} %, 90th pct {np.percentile(v, 90):.1f} %, max {v.max():.1f} %"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiles", type=int, default=8, help="Tiles of each kind (seeds 1..n).")
    args = ap.parse_args()
    found = total = fresh_found = n_fresh = false = 0
    d_err: dict[bool, list[float]] = {True: [], False: []}
    h_err: dict[bool, list[float]] = {True: [], False: []}
    c_err: list[float] = []
    for seed in track(range(1, args.tiles + 1), description="separate craters"):
        dem, truth = crater_scene(seed)
        fits = segment(dem, extract_ridges(dem)).craters
        m = match_fits(fits, truth)
        total += len(truth)
        n_fresh += int(truth.fresh.sum())
        false += len(fits) - len({j for j in m if j >= 0})
        for i, j in enumerate(m):
            if j < 0:
                continue
            found += 1
            fresh = bool(truth.fresh[i])
            fresh_found += fresh
            d_err[fresh].append(abs(fits.diameter_m[j] / truth.diameter_m[i] - 1.0))
            h_err[fresh].append(abs(fits.depth_m[j] / truth.depth_m[i] - 1.0))
            off = np.hypot(fits.x_m[j] - truth.x_m[i], fits.y_m[j] - truth.y_m[i])
            c_err.append(off / truth.diameter_m[i])
    print(f"separate craters, {args.tiles} tiles x 14:")
    print(f"  found {found} of {total} ({found / total:.0%}), fresh {fresh_found} of {n_fresh}")
    print(f"  fits matching no true crater: {false}")
    print(f"  diameter error, fresh: {_pct(d_err[True])}")
    print(f"  diameter error, degraded: {_pct(d_err[False])}")
    print(f"  depth error, fresh: {_pct(h_err[True])}; degraded: {_pct(h_err[False])}")
    print(f"  centre error / D: {_pct(c_err)}")
    rough = 0
    for seed in track(range(1, args.tiles + 3), description="crater-free ground"):
        rng = np.random.default_rng(100 + seed)
        h = fractal(N, rng, 6.0, hurst=0.7) + rng.normal(0.0, 2.0, (N, N))
        rough += len(segment(south_up_dem(h), extract_ridges(south_up_dem(h))).craters)
    print(f"crater-free rough ground, {args.tiles + 2} tiles: {rough} false craters in all")
    rec = {True: [0, 0], False: [0, 0]}
    fits_n = dense_false = 0
    for seed in track(range(1, args.tiles // 2 + 1), description="saturated field"):
        dem, truth = dense_scene(seed)
        fits = segment(dem, extract_ridges(dem)).craters
        m = np.array(match_fits(fits, truth))
        away = (np.minimum(truth.x_m, truth.y_m) > 0.1 * SIDE) & (
            np.maximum(truth.x_m, truth.y_m) < 0.9 * SIDE
        )
        for fresh in (True, False):
            sel = away & (truth.diameter_m >= 20 * CELL) & (truth.fresh == fresh)
            rec[fresh][0] += int((m[sel] >= 0).sum())
            rec[fresh][1] += int(sel.sum())
        fits_n += len(fits)
        dense_false += len(fits) - len(set(m[m >= 0].tolist()))
    print(f"saturated field, {args.tiles // 2} tiles x 400, craters >= 20 cells off the edges:")
    for fresh, (k, n) in rec.items():
        print(f"  {'fresh' if fresh else 'degraded'}: {k} of {n} found ({k / max(n, 1):.0%})")
    print(f"  fits matching no true crater: {dense_false} of {fits_n}")


if __name__ == "__main__":
    main()
