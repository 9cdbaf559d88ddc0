"""Benchmark: one windowed bundle adjustment (the navigator's, per frame) on ONE core.

The navigation budget is <= 100 ms per frame for the adjustment. Run::

    .venv/bin/python benchmarks/bench_bundle.py [--runs 20] [--frames 6] [--points 300]
        [--scale-error 0.01] [--dense-runs 2]

Scene: ``--frames`` nadir frames 2 km above terrain-like ground, 700 m apart (70 % forward
overlap at 70° FOV), 1024 x 1024 with mild Brown–Conrady distortion, about ``--points``
tracks per frame with 0.3 px noise and 3 % outliers (3–20 px), an altimeter range per frame
(0.2 m noise). The window starts as the navigator's does: the older frames and points near
their optimum (0.5 m, 0.01°, 0.5 m), the newest frame and its new points farther (3 m, 0.05°,
3 m); a second set starts with the whole window scaled by ``--scale-error`` about its
first camera (the images are the same: only the altimeter sees it). Printed: median time per
call and the median largest position / attitude error of the window against the truth, for

- ``ilp.onboard.nav.bundle.bundle_adjust`` (variable projection: points per point given the
  poses and plane offsets, ``least_squares(method="lm", x_scale="jac")`` on those);
- the same cost as one sparse problem (poses, planes and points all unknowns) solved by
  ``scipy.optimize.least_squares`` with the analytic sparse Jacobian (``method="trf"``,
  ``x_scale="jac"``, LSMR, the same robust weights), at the same evaluation budget and at
  five times it;
- the same with a dense Jacobian and exact trust-region steps (SVD) on a few runs only.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402 - the thread pins must precede the numeric imports
import math  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from numpy.typing import NDArray  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from ilp.camera import CameraModel  # noqa: E402
from ilp.onboard.nav.bundle import BundleConfig, _Problem, bundle_adjust  # noqa: E402
from ilp.onboard.nav.pose import Pose  # noqa: E402

CAM = CameraModel.from_fov(1024, 1024, 70.0, distortion=(-0.045, 0.012, 0.0002, -0.0001, 0.0))
H = 2000.0
STEP = 700.0
CFG = BundleConfig()

Window = dict[str, Any]


def terrain_z(x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
    return 25.0 * np.sin(x / 700.0 + 0.3) * np.cos(y / 900.0) + 10.0 * np.sin(x / 260.0 + y / 310.0)


def make_window(rng: np.random.Generator, frames: int, per_frame: int) -> Window:
    poses = [
        Pose.nadir([STEP * k, 0.0, H + 10.0 * math.sin(k)], 90.0).perturbed(
            np.r_[0.0, 0.0, 0.0, np.radians(rng.normal(0.0, 0.2, 3))]
        )
        for k in range(frames)
    ]
    density = per_frame / (1.4 * H) ** 2  # points per m² for ~per_frame in a footprint
    area = (STEP * (frames - 1) + 2.0 * 1.45 * H) * 2.0 * 1.45 * H
    n = int(density * area)
    xy = rng.uniform([-1.45 * H, -1.45 * H], [STEP * (frames - 1) + 1.45 * H, 1.45 * H], (n, 2))
    x = np.column_stack([xy, terrain_z(xy[:, 0], xy[:, 1])])
    of, oj, uv = [], [], []
    for k, pose in enumerate(poses):
        c = pose.to_cam(x)
        q = CAM.project(c)
        seen = np.flatnonzero((c[:, 2] > 0) & np.all((q > 10) & (q < 1013), axis=1))
        qk = q[seen] + rng.normal(0.0, 0.3, (seen.size, 2))
        bad = rng.random(seen.size) < 0.03
        qk[bad] += rng.choice([-1.0, 1.0], (int(bad.sum()), 2)) * rng.uniform(3, 20, (bad.sum(), 2))
        of.append(np.full(seen.size, k))
        oj.append(seen)
        uv.append(qk)
    ranges = []
    for pose in poses:
        a = pose.R_world_from_cam[:, 2]
        r = H
        for _ in range(30):
            p = pose.p_cam_in_world + r * a
            r += (p[2] - float(terrain_z(p[0:1], p[1:2])[0])) / -a[2]
        ranges.append(r + float(rng.normal(0.0, 0.2)))
    ofa, oja = np.concatenate(of), np.concatenate(oj)
    used = np.bincount(oja, minlength=n) >= 2
    keep = used[oja]
    remap = np.cumsum(used) - 1
    return {
        "truth": poses,
        "points": x[used],
        "of": ofa[keep],
        "oj": remap[oja[keep]],
        "uv": np.concatenate(uv)[keep],
        "ranges": ranges,
    }


def start_of(
    w: Window, rng: np.random.Generator, scale: float = 1.0
) -> tuple[list[Pose], NDArray[np.float64]]:
    """The navigator's start: older frames near their optimum, the newest one farther; the
    whole window scaled by ``scale`` about the first camera (the images stay the same)."""
    truth: list[Pose] = w["truth"]
    poses = [truth[0]]
    for k in range(1, len(truth)):
        dp, dth = (3.0, 0.05) if k == len(truth) - 1 else (0.5, 0.01)
        poses.append(
            truth[k].perturbed(np.r_[rng.normal(0, dp, 3), np.radians(rng.normal(0, dth, 3))])
        )
    newest = np.zeros(w["points"].shape[0], dtype=bool)
    newest[w["oj"][w["of"] == len(truth) - 1]] = True
    older = np.zeros_like(newest)
    older[w["oj"][w["of"] < len(truth) - 1]] = True
    sigma = np.where(newest & ~older, 3.0, 0.5)
    pts = w["points"] + rng.normal(0.0, 1.0, w["points"].shape) * sigma[:, None]
    c = truth[0].p_cam_in_world
    poses = [poses[0]] + [
        Pose(p.R_world_from_cam, c + scale * (p.p_cam_in_world - c)) for p in poses[1:]
    ]
    return poses, c + scale * (pts - c)


def ilp(w: Window, poses: list[Pose], pts: NDArray[np.float64]) -> list[Pose]:
    res = bundle_adjust(poses, pts, w["of"], w["oj"], w["uv"], CAM, ranges_m=w["ranges"])
    return list(res.poses)


def full_problem(max_nfev: int, dense: bool) -> Callable[[Window, list[Pose], Any], list[Pose]]:
    """The same cost with every point an unknown: one sparse (or dense) least_squares."""

    def solve(w: Window, poses: list[Pose], pts: NDArray[np.float64]) -> list[Pose]:
        fixed = np.zeros(len(poses), dtype=bool)
        fixed[0] = True
        prob = _Problem(poses, pts, w["of"], w["oj"], w["uv"], CAM, fixed, w["ranges"], CFG)
        n_c = prob.n_c
        free = np.flatnonzero(prob.free_pt)
        slot = np.full(pts.shape[0], -1)
        slot[free] = np.arange(free.size)
        rows = np.flatnonzero(prob.row_pt >= 0)
        prob.reweight(prob.linearise(np.zeros(n_c), pts, want_jc=False))

        def split(z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
            x = pts.copy()
            x[free] += z[n_c:].reshape(-1, 3)
            return z[:n_c], x

        def fun(z: NDArray[np.float64]) -> NDArray[np.float64]:
            c, x = split(z)
            out: NDArray[np.float64] = prob.linearise(c, x, want_jc=False)["r"] * prob.weights
            return out

        def jac(z: NDArray[np.float64]) -> Any:
            c, x = split(z)
            lin = prob.linearise(c, x)
            wgt = prob.weights[:, None]
            jc = sp.csr_matrix(lin["jc"] * wgt)
            jp = lin["jp"] * wgt
            cols = n_c + 3 * slot[prob.row_pt[rows]][:, None] + np.arange(3)
            jpm = sp.csr_matrix(
                (jp[rows].ravel(), (np.repeat(rows, 3), cols.ravel())),
                shape=(prob.n_rows, n_c + 3 * free.size),
            )
            j = sp.hstack([jc, sp.csr_matrix((prob.n_rows, 3 * free.size))]) + jpm
            return j.toarray() if dense else j.tocsr()

        z0 = np.zeros(n_c + 3 * free.size)
        sol = least_squares(
            fun,
            z0,
            jac=jac,
            method="trf",
            x_scale="jac",
            tr_solver="exact" if dense else "lsmr",
            max_nfev=max_nfev,
            ftol=CFG.ftol,
        )
        c, _ = split(np.asarray(sol.x))
        rs, ps = prob.poses_for(c)
        return [Pose(_orthonormal(r), p) for r, p in zip(rs, ps, strict=True)]

    return solve


def _orthonormal(r: NDArray[np.float64]) -> NDArray[np.float64]:
    u, _, vt = np.linalg.svd(r)
    out: NDArray[np.float64] = u @ vt
    return out


def worst_position(a: list[Pose], b: list[Pose]) -> float:
    """Largest position difference over the frames, metres."""
    pairs = zip(a, b, strict=True)
    return max(float(np.linalg.norm(p.p_cam_in_world - q.p_cam_in_world)) for p, q in pairs)


def run(name: str, solver: Callable[..., list[Pose]], cases: list[Any]) -> float:
    solver(*cases[0])  # warm-up
    times, pos, att = [], [], []
    for w, poses, pts in cases:
        t0 = time.perf_counter()
        out = solver(w, poses, pts)
        times.append(time.perf_counter() - t0)
        pos.append(worst_position(out, w["truth"]))
        att.append(max(a.angle_to_deg(b) for a, b in zip(out, w["truth"], strict=True)))
    ms = 1e3 * float(np.median(times))
    print(
        f"{name:44s} median {ms:8.1f} ms  largest position err median {np.median(pos):6.2f} m  "
        f"attitude err median {np.median(att):7.4f}°"
    )
    return ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--points", type=int, default=300)
    parser.add_argument("--dense-runs", type=int, default=2)
    parser.add_argument("--scale-error", type=float, default=0.01)
    args = parser.parse_args()
    rng = np.random.default_rng(7)
    windows = [make_window(rng, args.frames, args.points) for _ in range(args.runs)]
    w0 = windows[0]
    print(
        f"{args.frames} frames, {w0['points'].shape[0]} points, {w0['of'].size} observations "
        f"(first window), {args.runs} runs, one thread"
    )
    n = CFG.max_nfev
    ours = math.nan
    for label, scale in (
        ("warm start", 1.0),
        (f"scale {args.scale_error:+.1%}", 1.0 + args.scale_error),
    ):
        cases = [(w, *start_of(w, np.random.default_rng(k), scale)) for k, w in enumerate(windows)]
        start = [worst_position(c[1], c[0]["truth"]) for c in cases]
        print(f"--- {label}: largest position error at the start, median {np.median(start):.2f} m")
        t_ilp = run("ilp bundle_adjust (variable projection)", ilp, cases)
        ours = t_ilp if scale == 1.0 else ours
        sparse = run(f"full sparse least_squares, LSMR, {n} evals", full_problem(n, False), cases)
        sparse5 = run(
            f"full sparse least_squares, LSMR, {5 * n} evals", full_problem(5 * n, False), cases
        )
        print(f"ratio full sparse ({n} evals) / ilp = {sparse / t_ilp:.2f}")
        print(f"ratio full sparse ({5 * n} evals) / ilp = {sparse5 / t_ilp:.2f}")
        if args.dense_runs > 0 and scale == 1.0:
            dense = run(
                f"full dense least_squares, exact, {n} evals",
                full_problem(n, True),
                cases[: args.dense_runs],
            )
            print(f"ratio full dense / ilp = {dense / t_ilp:.2f}")
    target = 100.0
    print(f"target <= {target:.0f} ms: {'met' if ours <= target else 'NOT met'} ({ours:.1f} ms)")


if __name__ == "__main__":
    main()
