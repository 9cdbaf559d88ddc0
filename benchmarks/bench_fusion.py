"""Benchmark: the fusion (iSAM2) over a long synthetic flight, against a batch re-solve.

A synthetic flight (``_synthetic_flight``: 800 m between frames, the fusion's drift model for
the relative chain, a fix of σ 100 m every ``--every`` frames) is fused frame by frame. The
script prints the time of an update (median and worst, fixes included), the fused and the
relative-only horizontal error (max, final), and, as the peer, a batch Levenberg–Marquardt
over the whole graph (what a smoother that is not incremental pays each frame), timed at the
last frame, with the ratio. One core.

Run::

    .venv/bin/python benchmarks/bench_fusion.py [--frames 251] [--every 12] [--seed 1]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402 - the thread pins must precede the numeric imports
import time  # noqa: E402

import gtsam  # noqa: E402
import numpy as np  # noqa: E402

from _synthetic_flight import STEP_M, chain, fix, horizontal_m, truth  # noqa: E402
from ilp.onboard.nav.fusion import FusionConfig, PoseFusion  # noqa: E402


def main() -> None:
    """Run the benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=251)
    parser.add_argument("--every", type=int, default=12)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--fix-sigma-m", type=float, default=100.0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    true = truth(args.frames)
    nav = chain(true, rng, FusionConfig())
    fusion = PoseFusion(true[0])
    times, fused_err, nav_err = [], [], []
    for k in range(args.frames):
        measured = fix(true[k], rng, args.fix_sigma_m) if k > 0 and k % args.every == 0 else None
        t0 = time.perf_counter()
        est = fusion.add_frame(k, nav[k], fix=measured)
        times.append(time.perf_counter() - t0)
        assert est is not None
        fused_err.append(horizontal_m(est.pose, true[k]))
        nav_err.append(horizontal_m(nav[k], true[k]))
    graph = fusion.graph()

    def values(poses: list) -> gtsam.Values:
        out = gtsam.Values()
        for k, pose in zip(fusion.frames, poses, strict=True):
            out.insert(
                gtsam.symbol("x", k),
                gtsam.Pose3(gtsam.Rot3(pose.R_world_from_cam), pose.p_cam_in_world),
            )
        return out

    start = values(nav)
    t0 = time.perf_counter()
    batch = gtsam.LevenbergMarquardtOptimizer(graph, start).optimize()
    t_batch = time.perf_counter() - t0
    km = STEP_M * (args.frames - 1) / 1e3
    med, worst = float(np.median(times)), float(np.max(times))
    print(f"{args.frames} frames, {km:.0f} km, a fix every {args.every} frames")
    print(f"iSAM2 update: median {med * 1e3:.2f} ms, worst {worst * 1e3:.2f} ms")
    print(f"fused horizontal error: max {max(fused_err):.0f} m, final {fused_err[-1]:.0f} m")
    print(f"relative only: max {max(nav_err):.0f} m, final {nav_err[-1]:.0f} m")
    print(
        f"batch LM over the whole graph at the last frame: {t_batch * 1e3:.1f} ms "
        f"(cost {graph.error(batch):.3f} against iSAM2's "
        f"{graph.error(values(fusion.trajectory())):.3f}); "
        f"ratio to iSAM2's median update {t_batch / med:.0f}"
    )


if __name__ == "__main__":
    main()
