"""Windowed bundle adjustment with altimeter ranges and a vertical prior (paper §3).

Over a sliding window of the last localised frames and the 3-D points they see, the poses and
the points are adjusted together to minimise

- the **reprojection error** of every observation (distorted pixels, σ ``sigma_px``), under a
  robust loss (Huber or Cauchy) so that a wrong track is down-weighted instead of bending
  the window;
- the **altimeter ranges**: the laser range measured along the beam must equal the distance
  from the beam's origin to the reconstructed ground, the plane through the window's 3-D
  points seen nearest the beam's footprint in that frame. The plane's normal is fitted once
  per call and held; its offset follows the points (the mean of ``n·X`` over the neighbours),
  so the residual ties the camera's height to the heights of the points. σ is the
  altimeter's noise in quadrature with the plane's fit scatter (the ground between the points
  is not a plane). This is what holds the scale and the height above the reconstructed
  ground, which reprojection alone leaves free (a scaled window reprojects the same);
- the **vertical prior**: the camera hangs under the balloon, its optical axis within a few
  tenths of a degree of the nadir; a soft prior of σ ``tilt_prior_deg`` per axis keeps the
  window from tilting (over near-flat ground a tilt trades almost exactly for a horizontal
  shift).

The gauge (the window's position and heading, which nothing in the window observes) is fixed
by holding the oldest frame(s) at their values (``fixed``). Those frames were adjusted in
earlier windows; holding them is the simple form of marginalising them, without carrying
their covariance forward as a prior.

Why written here: GTSAM, Ceres and g2o are not dependencies of ILP (and do not build for the
flight computer's Python as a wheel); the problem is small (≈ 10 poses, a few hundred
points) and has the structure ``scipy.optimize.least_squares`` handles well with an analytic
sparse Jacobian (``method="trf"``, ``x_scale="jac"``, the LSMR trust-region solver), so the
cost model stays in one readable place. Parameters are corrections to the input: per free
pose ``(dp, dtheta)`` in the world frame (``R = Exp(dtheta) R0``, see
:mod:`ilp.onboard.nav.pose`), per free point ``dX``. A point observed fewer than twice is held
(its depth would be free).

Failures of the geometry are reported in the result; bad arguments raise
:class:`ilp.errors.InputError`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.nav.pose import Pose, _exp_so3, _project_with_jacobian, _skew

__all__ = ["AltimeterModel", "BundleConfig", "BundleResult", "bundle_adjust"]

_Float = NDArray[np.float64]
_LOSSES = ("linear", "huber", "soft_l1", "cauchy")


@dataclass(frozen=True)
class AltimeterModel:
    """The laser altimeter as the bundle adjustment sees it.

    Parameters
    ----------
    axis_cam : tuple of 3 float
        Beam direction in the camera frame (normalised here); the optical axis by default.
    sigma_m : float
        Range noise independent of the range, metres.
    sigma_frac : float
        Range noise proportional to the range (fraction), added in quadrature.
    neighbours : int
        Points nearest the beam's footprint (in the image) that define the ground plane.
    max_offset_frac : float
        The farthest of them may lie this fraction of the image diagonal from the beam's
        pixel; a frame with fewer points that close gets no range constraint.
    """

    axis_cam: tuple[float, float, float] = (0.0, 0.0, 1.0)
    sigma_m: float = 0.1
    sigma_frac: float = 1e-4
    neighbours: int = 12
    max_offset_frac: float = 0.3

    def __post_init__(self) -> None:
        a = np.asarray(self.axis_cam, dtype=np.float64)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or float(np.linalg.norm(a)) == 0.0:
            raise InputError(f"axis_cam must be a finite non-zero 3-vector, got {self.axis_cam}")
        if not a[2] > 0.0:
            raise InputError(f"axis_cam must point forward (z > 0), got {self.axis_cam}")
        if not (self.sigma_m >= 0.0 and self.sigma_frac >= 0.0) or (
            self.sigma_m == 0.0 and self.sigma_frac == 0.0
        ):
            raise InputError("the altimeter needs a positive noise (sigma_m or sigma_frac)")
        if self.neighbours < 3:
            raise InputError(f"neighbours must be >= 3, got {self.neighbours}")
        if not 0.0 < self.max_offset_frac <= 1.0:
            raise InputError(f"max_offset_frac must be in (0, 1], got {self.max_offset_frac}")

    @property
    def unit_axis_cam(self) -> _Float:
        """The beam direction, unit vector in the camera frame."""
        a = np.asarray(self.axis_cam, dtype=np.float64)
        return a / np.linalg.norm(a)

    def sigma_at(self, range_m: float) -> float:
        """Range noise at a range, metres."""
        return math.hypot(self.sigma_m, self.sigma_frac * range_m)


@dataclass(frozen=True)
class BundleConfig:
    """Weights and robustness of :func:`bundle_adjust`.

    Parameters
    ----------
    sigma_px : float
        Noise of a tracked pixel coordinate, pixels.
    loss : {"huber", "cauchy", "soft_l1", "linear"}
        Robust loss (the names of ``scipy.optimize.least_squares``), applied by iteratively
        re-weighted least squares to each observation's whitened reprojection error (the
        vector norm) and to each range residual.
    robust_scale : float
        Where the loss starts to down-weight, in σ.
    robust_rounds : int
        Re-weighting rounds at most.
    tilt_prior_deg : float or None
        σ of the vertical prior per axis, degrees; ``None`` for none.
    altimeter : AltimeterModel or None
        The altimeter; ``None`` ignores the ranges.
    max_nfev : int
        Cap on the cost evaluations of the solver.
    outlier_px : float
        Observations whose reprojection error (vector norm) ends above this are reported as
        outliers.
    """

    sigma_px: float = 0.5
    loss: str = "huber"
    robust_scale: float = 2.0
    robust_rounds: int = 3
    tilt_prior_deg: float | None = 0.5
    altimeter: AltimeterModel | None = field(default_factory=AltimeterModel)
    max_nfev: int = 20
    outlier_px: float = 3.0

    def __post_init__(self) -> None:
        if not (self.sigma_px > 0.0 and self.robust_scale > 0.0 and self.outlier_px > 0.0):
            raise InputError("sigma_px, robust_scale and outlier_px must be > 0")
        if self.loss not in _LOSSES:
            raise InputError(f"loss must be one of {_LOSSES}, got {self.loss!r}")
        if self.tilt_prior_deg is not None and not self.tilt_prior_deg > 0.0:
            raise InputError(f"tilt_prior_deg must be > 0 or None, got {self.tilt_prior_deg}")
        if self.max_nfev < 1 or self.robust_rounds < 1:
            raise InputError("max_nfev and robust_rounds must be >= 1")


@dataclass(frozen=True, eq=False)
class BundleResult:
    """Outcome of :func:`bundle_adjust`.

    Attributes
    ----------
    ok : bool
        True when the solver ran and the cost did not increase.
    reason : str
        Why not, when ``ok`` is False.
    poses : tuple of Pose
        Adjusted poses, one per input frame (fixed frames unchanged).
    points : ndarray of shape (P, 3)
        Adjusted points (held points unchanged).
    residual_px : ndarray of shape (M,)
        Reprojection error (vector norm) of each observation after the adjustment, pixels.
    inliers : ndarray of shape (M,), bool
        ``residual_px <= outlier_px`` (and in front of the camera).
    rms_px_before, rms_px_after : float
        RMS reprojection error over the final inliers, before and after, pixels.
    ground_height_m : ndarray of shape (F,)
        Height of the reconstructed ground (the altimeter plane) straight below each camera
        after the adjustment, metres; NaN for a frame without a range constraint.
    range_residual_m : ndarray of shape (F,)
        Predicted minus measured range after the adjustment, metres (NaN without one).
    free_points : ndarray of shape (P,), bool
        Points that were adjusted.
    nfev : int
        Cost evaluations used.
    """

    ok: bool
    reason: str
    poses: tuple[Pose, ...]
    points: _Float
    residual_px: _Float
    inliers: NDArray[np.bool_]
    rms_px_before: float
    rms_px_after: float
    ground_height_m: _Float
    range_residual_m: _Float
    free_points: NDArray[np.bool_]
    nfev: int = 0

    @property
    def height_agl_m(self) -> _Float:
        """Height of each camera above its reconstructed ground, metres (NaN when unknown)."""
        z = np.array([p.p_cam_in_world[2] for p in self.poses])
        return np.asarray(z - self.ground_height_m, dtype=np.float64)


@dataclass(frozen=True)
class _Plane:
    """Altimeter constraint of one frame: neighbour points, fixed normal, σ."""

    frame: int
    range_m: float
    points: NDArray[np.int64]
    normal: _Float
    sigma_m: float


def _fit_plane(x: _Float) -> tuple[_Float, NDArray[np.bool_]]:
    """Unit normal (z up) of a least-squares plane, refitted once without 3σ outliers."""
    keep = np.ones(x.shape[0], dtype=bool)
    nrm = np.array([0.0, 0.0, 1.0])
    for _ in range(2):
        c = x[keep].mean(axis=0)
        _, _, vt = np.linalg.svd(x[keep] - c)
        nrm = vt[-1] if vt[-1][2] >= 0.0 else -vt[-1]
        res = np.abs((x - c) @ nrm)
        sigma = 1.4826 * float(np.median(res[keep])) + 1e-9
        new = res <= 3.0 * sigma
        if np.count_nonzero(new) < 3 or np.array_equal(new, keep):
            break
        keep = new
    return nrm, keep


def _check_inputs(
    poses: Sequence[Pose],
    points: ArrayLike,
    obs_frame: ArrayLike,
    obs_point: ArrayLike,
    obs_uv: ArrayLike,
) -> tuple[_Float, NDArray[np.int64], NDArray[np.int64], _Float]:
    if len(poses) == 0 or not all(isinstance(p, Pose) for p in poses):
        raise InputError("poses must be a non-empty sequence of Pose")
    x = np.asarray(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise InputError(f"points must have shape (P, 3), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise InputError("points must be finite")
    f = np.asarray(obs_frame)
    j = np.asarray(obs_point)
    q = np.asarray(obs_uv, dtype=np.float64)
    m = f.shape[0] if f.ndim == 1 else -1
    if f.ndim != 1 or j.shape != (m,) or q.shape != (m, 2):
        raise InputError(
            "obs_frame, obs_point must have shape (M,) and obs_uv (M, 2), got "
            f"{f.shape}, {j.shape}, {q.shape}"
        )
    if m and not (np.issubdtype(f.dtype, np.integer) and np.issubdtype(j.dtype, np.integer)):
        raise InputError("obs_frame and obs_point must be integer indices")
    f = f.astype(np.int64)
    j = j.astype(np.int64)
    if m and (f.min() < 0 or f.max() >= len(poses) or j.min() < 0 or j.max() >= x.shape[0]):
        raise InputError("obs_frame / obs_point index outside the poses / points")
    if not np.all(np.isfinite(q)):
        raise InputError("obs_uv must be finite")
    return x, f, j, q


def bundle_adjust(
    poses: Sequence[Pose],
    points: ArrayLike,
    obs_frame: ArrayLike,
    obs_point: ArrayLike,
    obs_uv: ArrayLike,
    camera: CameraModel,
    *,
    fixed: ArrayLike | None = None,
    ranges_m: Sequence[float | None] | None = None,
    config: BundleConfig | None = None,
) -> BundleResult:
    """Adjust a window of poses and points (see the module notes for the cost).

    Parameters
    ----------
    poses : sequence of Pose
        The window's frames, oldest first (F of them).
    points : array_like of shape (P, 3)
        The 3-D points, world frame, metres.
    obs_frame, obs_point : array_like of shape (M,), int
        Frame and point index of each observation.
    obs_uv : array_like of shape (M, 2)
        Measured (distorted) pixel of each observation.
    camera : CameraModel
        The camera of every frame.
    fixed : array_like of shape (F,), bool, optional
        Frames held at their input pose (the gauge). Default: the first frame only.
    ranges_m : sequence of float or None, optional
        Altimeter range of each frame (``None`` for a drop-out). Default: none.
    config : BundleConfig, optional
        Weights and robustness.

    Returns
    -------
    BundleResult

    Raises
    ------
    InputError
        On inconsistent shapes, bad indices, no fixed frame or non-finite values.
    """
    cfg = config or BundleConfig()
    x0, of, oj, uv = _check_inputs(poses, points, obs_frame, obs_point, obs_uv)
    n_f, n_p, n_o = len(poses), x0.shape[0], of.shape[0]
    fix = np.zeros(n_f, dtype=bool)
    if fixed is None:
        fix[0] = True
    else:
        fix = np.asarray(fixed, dtype=bool)
        if fix.shape != (n_f,):
            raise InputError(f"fixed must have shape ({n_f},), got {fix.shape}")
    if not fix.any():
        raise InputError("at least one frame must be fixed (the gauge)")
    if ranges_m is not None and len(ranges_m) != n_f:
        raise InputError(f"ranges_m must have one entry per pose ({n_f}), got {len(ranges_m)}")

    counts = np.bincount(oj, minlength=n_p)
    free_pt = counts >= 2
    pose_col = np.full(n_f, -1, dtype=np.int64)
    pose_col[~fix] = 6 * np.arange(int(np.count_nonzero(~fix)))
    n_pose_par = 6 * int(np.count_nonzero(~fix))
    pt_col = np.full(n_p, -1, dtype=np.int64)
    pt_col[free_pt] = n_pose_par + 3 * np.arange(int(np.count_nonzero(free_pt)))
    n_par = n_pose_par + 3 * int(np.count_nonzero(free_pt))

    r0 = [p.R_world_from_cam for p in poses]
    p0 = [p.p_cam_in_world for p in poses]
    by_frame = [np.flatnonzero(of == k) for k in range(n_f)]

    # ---- altimeter planes (neighbours and normals from the input geometry)
    planes: list[_Plane] = []
    alt = cfg.altimeter
    if alt is not None and ranges_m is not None:
        axis_c = alt.unit_axis_cam
        beam_px = np.asarray(camera.project(axis_c), dtype=np.float64).reshape(2)
        limit = alt.max_offset_frac * math.hypot(camera.width, camera.height)
        for k in range(n_f):
            rk = ranges_m[k]
            if rk is None or not (math.isfinite(rk) and rk > 0.0):
                continue
            sel = by_frame[k]
            if sel.size < alt.neighbours:
                continue
            dist = np.linalg.norm(uv[sel] - beam_px, axis=1)
            near = np.argsort(dist, kind="stable")[: alt.neighbours]
            if dist[near[-1]] > limit:
                continue
            pts_idx = oj[sel[near]]
            nrm, keep = _fit_plane(x0[pts_idx])
            pts_idx = pts_idx[keep]
            if pts_idx.size < 3:
                continue
            c = x0[pts_idx].mean(axis=0)
            scatter = float(np.sqrt(np.mean(((x0[pts_idx] - c) @ nrm) ** 2)))
            sigma = math.hypot(alt.sigma_at(float(rk)), scatter)
            planes.append(_Plane(k, float(rk), pts_idx, nrm, sigma))
    tilt_sigma = None if cfg.tilt_prior_deg is None else math.radians(cfg.tilt_prior_deg)
    tilt_frames = np.flatnonzero(~fix) if tilt_sigma is not None else np.zeros(0, np.int64)
    tilt_s = 1.0 if tilt_sigma is None else tilt_sigma

    n_res = 2 * n_o + len(planes) + 2 * tilt_frames.size

    # ---- sparsity structure (row, col) in a fixed order; jac() fills the values in it
    rows_l: list[NDArray[np.int64]] = []
    cols_l: list[NDArray[np.int64]] = []
    ob_rows = np.repeat(2 * np.arange(n_o), 2).reshape(-1, 2) + np.array([0, 1])
    for k in range(n_f):
        sel = by_frame[k]
        if pose_col[k] >= 0 and sel.size:
            rows_l.append(np.repeat(ob_rows[sel].ravel(), 6))
            cols_l.append(np.tile(pose_col[k] + np.arange(6), 2 * sel.size))
    obs_free = np.flatnonzero(free_pt[oj])
    if obs_free.size:
        rows_l.append(np.repeat(ob_rows[obs_free].ravel(), 3))
        cols_l.append(
            np.repeat(pt_col[oj[obs_free]], 6).reshape(-1, 6) + np.array([0, 1, 2, 0, 1, 2])
        )
    row = 2 * n_o
    for pl in planes:
        if pose_col[pl.frame] >= 0:
            rows_l.append(np.full(6, row))
            cols_l.append(pose_col[pl.frame] + np.arange(6))
        fp = pl.points[free_pt[pl.points]]
        if fp.size:
            rows_l.append(np.full(3 * fp.size, row))
            cols_l.append((pt_col[fp][:, None] + np.arange(3)).ravel())
        row += 1
    for k in tilt_frames.tolist():
        rows_l.append(np.repeat(np.array([row, row + 1]), 3))
        cols_l.append(np.tile(pose_col[k] + 3 + np.arange(3), 2))
        row += 2
    jr = np.concatenate([a.ravel() for a in rows_l]) if rows_l else np.zeros(0, np.int64)
    jc = np.concatenate([a.ravel() for a in cols_l]) if cols_l else np.zeros(0, np.int64)

    def state(xv: _Float) -> tuple[list[_Float], list[_Float], _Float]:
        rs, ps = [], []
        for k in range(n_f):
            c0 = pose_col[k]
            if c0 < 0:
                rs.append(r0[k])
                ps.append(p0[k])
            else:
                rs.append(_exp_so3(xv[c0 + 3 : c0 + 6]) @ r0[k])
                ps.append(p0[k] + xv[c0 : c0 + 3])
        xs = x0.copy()
        if n_par > n_pose_par:
            xs[free_pt] += xv[n_pose_par:].reshape(-1, 3)
        return rs, ps, xs

    cache: dict[str, Any] = {}

    def evaluate(xv: _Float) -> dict[str, Any]:
        if cache.get("x") is not None and np.array_equal(cache["x"], xv):
            return cache
        rs, ps, xs = state(xv)
        res = np.empty(n_res)
        vals: list[_Float] = []
        pose_vals: list[_Float] = []
        d_point = np.empty((n_o, 2, 3))
        depth = np.empty(n_o)
        for k in range(n_f):
            sel = by_frame[k]
            if sel.size == 0:
                continue
            proj, z, jac = _project_with_jacobian(rs[k].T, ps[k], xs[oj[sel]], camera)
            res[2 * sel] = (proj[:, 0] - uv[sel, 0]) / cfg.sigma_px
            res[2 * sel + 1] = (proj[:, 1] - uv[sel, 1]) / cfg.sigma_px
            depth[sel] = z
            d_point[sel] = -jac[:, :, :3] / cfg.sigma_px
            if pose_col[k] >= 0:
                pose_vals.append((jac / cfg.sigma_px).ravel())
        vals.extend(pose_vals)
        if obs_free.size:
            vals.append(d_point[obs_free].ravel())
        row_i = 2 * n_o
        ground = np.full(n_f, np.nan)
        rres = np.full(n_f, np.nan)
        for pl in planes:
            k = pl.frame
            a = rs[k] @ alt.unit_axis_cam if alt is not None else np.zeros(3)
            n = pl.normal
            na = float(n @ a)
            off = float(np.mean(xs[pl.points] @ n))
            rp = (off - float(n @ ps[k])) / na if abs(na) > 1e-9 else math.nan
            res[row_i] = (rp - pl.range_m) / pl.sigma_m
            rres[k] = rp - pl.range_m
            ground[k] = (off - n[0] * ps[k][0] - n[1] * ps[k][1]) / n[2]
            if pose_col[k] >= 0:
                dp = -n / na
                dth = -(rp / na) * np.cross(a, n)
                vals.append(np.concatenate([dp, dth]) / pl.sigma_m)
            fp = pl.points[free_pt[pl.points]]
            if fp.size:
                vals.append(np.tile(n / (pl.points.size * na * pl.sigma_m), fp.size))
            row_i += 1
        for k in tilt_frames.tolist():
            zax = rs[k][:, 2]
            res[row_i : row_i + 2] = zax[:2] / tilt_s
            vals.append((-_skew(zax)[:2] / tilt_s).ravel())
            row_i += 2
        data = np.concatenate(vals) if vals else np.zeros(0)
        cache.clear()
        cache.update(
            x=xv.copy(),
            res=res,
            data=data,
            depth=depth,
            ground=ground,
            rres=rres,
            state=(rs, ps, xs),
        )
        return cache

    weights = np.ones(n_res)
    n_alt = len(planes)

    def fun(xv: _Float) -> _Float:
        out: _Float = evaluate(xv)["res"] * weights
        return out

    def jac(xv: _Float) -> sp.csr_matrix:
        data = evaluate(xv)["data"] * weights[jr]
        return sp.csr_matrix((data, (jr, jc)), shape=(n_res, n_par))

    def reproj(e: dict[str, Any]) -> tuple[_Float, NDArray[np.bool_]]:
        r = e["res"][: 2 * n_o].reshape(-1, 2) * cfg.sigma_px
        norm = np.linalg.norm(r, axis=1)
        inl = (norm <= cfg.outlier_px) & (e["depth"] > 0.0)
        return norm, inl

    def reweight(e: dict[str, Any]) -> None:
        # Robust weights (square roots) per observation from its whitened vector norm, and
        # per range residual; the vertical prior stays quadratic.
        res = e["res"]
        norm = np.hypot(res[0 : 2 * n_o : 2], res[1 : 2 * n_o : 2])
        w = _robust_sqrt_weight(norm, cfg.loss, cfg.robust_scale)
        w[~(e["depth"] > 0.0)] = 0.0
        weights[: 2 * n_o] = np.repeat(w, 2)
        alt_res = np.abs(res[2 * n_o : 2 * n_o + n_alt])
        weights[2 * n_o : 2 * n_o + n_alt] = _robust_sqrt_weight(
            alt_res, cfg.loss, cfg.robust_scale
        )

    start = evaluate(np.zeros(n_par))
    norm0, _ = reproj(start)
    ground0, rres0 = start["ground"].copy(), start["rres"].copy()
    if n_par == 0 or n_res < n_par:
        inl0 = (norm0 <= cfg.outlier_px) & (start["depth"] > 0.0)
        rms = float(np.sqrt(np.mean(norm0[inl0] ** 2))) if inl0.any() else math.nan
        return BundleResult(
            n_par == 0,
            "" if n_par == 0 else f"underdetermined: {n_res} residuals for {n_par} unknowns",
            tuple(poses),
            x0.copy(),
            norm0,
            inl0,
            rms,
            rms,
            ground0,
            rres0,
            free_pt,
        )
    xv = np.zeros(n_par)
    nfev = 0
    try:
        # Iteratively re-weighted least squares: each round is a weighted Gauss-Newton
        # problem (trust region, sparse LSMR steps) with the weights of the round's start.
        for _round in range(cfg.robust_rounds):
            reweight(evaluate(xv))
            sol = least_squares(
                fun,
                xv,
                jac=jac,
                method="trf",
                x_scale="jac",
                tr_solver="lsmr",
                max_nfev=max(1, cfg.max_nfev - nfev),
                xtol=1e-10,
                ftol=1e-6,
                gtol=1e-10,
            )
            step = np.asarray(sol.x, dtype=np.float64) - xv
            xv = np.asarray(sol.x, dtype=np.float64)
            nfev += int(sol.nfev)
            if nfev >= cfg.max_nfev or float(np.max(np.abs(step), initial=0.0)) < 1e-6:
                break
    except (ValueError, np.linalg.LinAlgError) as exc:
        inl0 = (norm0 <= cfg.outlier_px) & (start["depth"] > 0.0)
        rms = float(np.sqrt(np.mean(norm0[inl0] ** 2))) if inl0.any() else math.nan
        return BundleResult(
            False,
            f"solver failed: {exc}",
            tuple(poses),
            x0.copy(),
            norm0,
            inl0,
            rms,
            rms,
            ground0,
            rres0,
            free_pt,
        )
    end = evaluate(xv)
    norm1, inl1 = reproj(end)
    rs, ps, xs = end["state"]
    out_poses = tuple(
        poses[k] if fix[k] else Pose(_orthonormalised(rs[k]), ps[k]) for k in range(n_f)
    )

    def rms_of(norm: _Float) -> float:
        return float(np.sqrt(np.mean(norm[inl1] ** 2))) if inl1.any() else math.nan

    ok = bool(np.all(np.isfinite(xv)))
    return BundleResult(
        ok,
        "" if ok else "solver returned non-finite corrections",
        out_poses if ok else tuple(poses),
        xs if ok else x0.copy(),
        norm1,
        inl1,
        rms_of(norm0),
        rms_of(norm1),
        end["ground"],
        end["rres"],
        free_pt,
        nfev,
    )


def _robust_sqrt_weight(norm: _Float, loss: str, scale: float) -> _Float:
    """Square roots of the IRLS weights ``rho'(s²)`` of whitened residual norms."""
    z = (np.asarray(norm, dtype=np.float64) / scale) ** 2
    if loss == "huber":
        w = np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1e-300)))
    elif loss == "cauchy":
        w = 1.0 / (1.0 + z)
    elif loss == "soft_l1":
        w = 1.0 / np.sqrt(1.0 + z)
    else:
        w = np.ones_like(z)
    out: _Float = np.sqrt(w)
    return out


def _orthonormalised(r: _Float) -> _Float:
    u, _, vt = np.linalg.svd(r)
    out: _Float = u @ vt
    return out
