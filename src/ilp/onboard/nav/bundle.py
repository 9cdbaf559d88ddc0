"""Windowed bundle adjustment with altimeter ranges and a vertical prior (paper §3).

Over a sliding window of the last localised frames and the 3-D points they see, the poses and
the points are adjusted together to minimise

- the **reprojection error** of every observation (distorted pixels, σ ``sigma_px``), under a
  robust loss (Huber or Cauchy) so that a wrong track is down-weighted instead of bending
  the window;
- the **altimeter ranges**: the laser range measured along the beam must equal the distance
  from the beam's origin to the reconstructed ground, a plane ``n·X = d`` under the beam's
  footprint in that frame. The plane is tied to the window's 3-D points seen nearest the
  footprint (weighted by their image distance from the beam): each of them lies on it within
  the plane's fit scatter (the ground between the points is not a plane). The normal is
  fitted once per call and held; the offset ``d`` is an unknown. The range's σ is the
  altimeter's noise. This is what holds the scale and the height above the reconstructed
  ground, which reprojection alone leaves free (a window scaled about its fixed camera
  reprojects the same). A frame without a range still gets its plane (its ground height);
- the **vertical prior**: the camera hangs under the balloon, its optical axis within a few
  tenths of a degree of the nadir; a soft prior of σ ``tilt_prior_deg`` per axis keeps the
  window from tilting (over near-flat ground a tilt trades almost exactly for a horizontal
  shift).

The gauge (the window's position and heading, which nothing in the window observes) is fixed
by holding the oldest frame(s) at their values (``fixed``). Those frames were adjusted in
earlier windows; holding them is the simple form of marginalising them, without carrying
their covariance forward as a prior.

Solution (variable projection): given the poses and the plane offsets, every point's
residuals are its own (its reprojections and plane memberships), so the points are solved
per point by vectorised 3×3 Gauss–Newton steps, and ``scipy.optimize.least_squares`` runs on
the camera-side unknowns alone (a few tens) with the reduced Jacobian
``J_c − J_p (J_pᵀ J_p)⁻¹ J_pᵀ J_c``, by MINPACK's Levenberg–Marquardt (``method="lm"``,
``x_scale="jac"``). This is the Schur complement of a sparse bundle adjustment written as a
least-squares problem: the steps are exact along the weak directions (the window's scale,
which only the ranges see; tilt against shift), which an iterative sparse solver on the full
problem resolves last (``benchmarks/bench_bundle.py`` compares both). The robust loss is
applied by iteratively re-weighted least squares (weights per observation, from its vector
norm). Unknowns are corrections to the input: per free pose ``(dp, dtheta)`` in the world
frame (``R = Exp(dtheta) R0``, see :mod:`ilp.onboard.nav.pose`), per plane its offset, per
free point ``dX``. A point observed fewer than twice is held (its depth would be free) and
its observation left out of the cost.

Why written here: GTSAM, Ceres and g2o are not dependencies of ILP (nor available for the
flight computer's Python); the problem is small (≈ 6 poses, several hundred points) and
scipy, which ILP already uses, has the solver; the cost model stays in one readable place.

Failures of the geometry are reported in the result; bad arguments raise
:class:`ilp.errors.InputError`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from ilp import _validate as check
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
        check.in_range("max_offset_frac", self.max_offset_frac, 0, 1, low_open=True)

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
        vector norm).
    robust_scale : float
        Where the loss starts to down-weight, in σ.
    robust_rounds : int
        Re-weighting rounds at most. One suits the navigator: it adjusts the window again
        with every new frame, from weights of the last solution (on the default flight a
        second round changed nothing and cost a third more time); a cold start with
        outliers wants two or three.
    tilt_prior_deg : float or None
        σ of the vertical prior per axis, degrees; ``None`` for none. The default is the
        gondola's swing (0.2° RMS per axis in the default scenario) with a margin: a looser
        prior lets the window pitch slowly and the absolute altitude drift with it (default
        flight, 40 frames: 100 m at 0.5°, 45 m at 0.25°).
    altimeter : AltimeterModel or None
        The altimeter; ``None`` ignores the ranges.
    max_nfev : int
        Cap on the cost evaluations of the solver (over all rounds). The default suits a
        window that starts near its optimum (the navigator's, adjusted the frame before);
        a window metres or per cent of scale away needs a few tens.
    ftol : float
        Relative decrease of the cost below which a round stops.
    outlier_px : float
        Observations whose reprojection error (vector norm) ends above this are reported as
        outliers.
    """

    sigma_px: float = 0.5
    loss: str = "huber"
    robust_scale: float = 2.0
    robust_rounds: int = 1
    tilt_prior_deg: float | None = 0.25
    altimeter: AltimeterModel | None = field(default_factory=AltimeterModel)
    max_nfev: int = 6
    ftol: float = 1e-5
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
        check.positive("ftol", self.ftol, allow_inf=True)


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
        ``residual_px <= outlier_px`` (and in front of the camera). Observations of held
        points (seen once) are reported too, though they are not in the cost.
    rms_px_before, rms_px_after : float
        RMS reprojection error over the final inliers of the adjusted points, before and
        after, pixels.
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
    """Ground plane of one frame: neighbour points and weights (sum 1), held normal, the
    plane's scatter σ, the range (NaN for none) and its σ, and the input offset."""

    frame: int
    range_m: float
    points: NDArray[np.int64]
    weights: _Float
    normal: _Float
    sigma_s: float
    sigma_r: float
    d0: float


def _fit_plane(x: _Float, w: _Float) -> tuple[_Float, NDArray[np.bool_]]:
    """Unit normal (z up) of a weighted least-squares plane, refitted without 3σ outliers."""
    keep = np.ones(x.shape[0], dtype=bool)
    nrm = np.array([0.0, 0.0, 1.0])
    for _ in range(2):
        wk = w[keep] / w[keep].sum()
        c = wk @ x[keep]
        _, _, vt = np.linalg.svd((x[keep] - c) * np.sqrt(wk)[:, None])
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
    x = check.points("points", points, 3)
    f = np.asarray(obs_frame)
    j = np.asarray(obs_point)
    q = check.array("obs_uv", obs_uv)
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
    return x, f, j, check.finite_array("obs_uv", q)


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
    n_f = len(poses)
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
    prob = _Problem(list(poses), x0, of, oj, uv, camera, fix, ranges_m, cfg)
    return prob.solve()


class _Problem:
    """The window's cost, split into camera-side unknowns and points (variable projection).

    Camera-side unknowns ``c``: ``(dp, dtheta)`` of each free frame, then the offset ``d`` of
    each frame's ground plane ``n·X = d``. Given ``c`` the points are independent (each one's
    residuals are its reprojections and its plane memberships), so :meth:`points_for` solves
    them by vectorised 3×3 Gauss–Newton steps (warm-started from the best evaluation so
    far), and ``least_squares`` runs on ``c`` alone with the reduced Jacobian.
    """

    def __init__(
        self,
        poses: list[Pose],
        x0: _Float,
        of: NDArray[np.int64],
        oj: NDArray[np.int64],
        uv: _Float,
        camera: CameraModel,
        fix: NDArray[np.bool_],
        ranges_m: Sequence[float | None] | None,
        cfg: BundleConfig,
    ) -> None:
        self.poses, self.x0, self.of, self.oj, self.uv = poses, x0, of, oj, uv
        self.camera, self.fix, self.cfg = camera, fix, cfg
        n_f, n_p, n_o = len(poses), x0.shape[0], of.shape[0]
        self.n_o = n_o
        self.free_pt = np.bincount(oj, minlength=n_p) >= 2
        self.pose_col = np.full(n_f, -1, dtype=np.int64)
        self.pose_col[~fix] = 6 * np.arange(int(np.count_nonzero(~fix)))
        self.n_pose = 6 * int(np.count_nonzero(~fix))
        self.by_frame = [np.flatnonzero(of == k) for k in range(n_f)]
        self.planes = self._planes(ranges_m)
        self.n_c = self.n_pose + len(self.planes)
        tilt = cfg.tilt_prior_deg
        self.tilt_sigma = math.radians(tilt) if tilt is not None else math.nan
        self.tilt_frames = np.flatnonzero(~fix).tolist() if tilt is not None else []
        # Row layout: reprojections (2 per observation), plane memberships, ranges, tilts.
        self.n_member = sum(pl.points.size for pl in self.planes)
        self.n_range = sum(1 for pl in self.planes if math.isfinite(pl.range_m))
        self.n_rows = 2 * n_o + self.n_member + self.n_range + 2 * len(self.tilt_frames)
        pt = np.full(self.n_rows, -1, dtype=np.int64)
        pt[: 2 * n_o] = np.repeat(np.where(self.free_pt[oj], oj, -1), 2)
        row = 2 * n_o
        for pl in self.planes:
            pt[row : row + pl.points.size] = np.where(self.free_pt[pl.points], pl.points, -1)
            row += pl.points.size
        self.row_pt = pt
        # Rows of free points, sorted by point, for segment sums (np.add.reduceat).
        sel = np.flatnonzero(pt >= 0)
        order = sel[np.argsort(pt[sel], kind="stable")]
        self.seg_rows = order
        pts_sorted = pt[order]
        starts = np.flatnonzero(np.r_[True, pts_sorted[1:] != pts_sorted[:-1]])
        self.seg_starts = starts
        self.seg_point = pts_sorted[starts] if order.size else np.zeros(0, np.int64)
        self.weights = np.ones(self.n_rows)

    # ------------------------------------------------------------------ set-up

    def _planes(self, ranges_m: Sequence[float | None] | None) -> list[_Plane]:
        alt = self.cfg.altimeter
        planes: list[_Plane] = []
        if alt is None or ranges_m is None:
            return planes
        cam = self.camera
        beam_px = np.asarray(cam.project(alt.unit_axis_cam), dtype=np.float64).reshape(2)
        limit = alt.max_offset_frac * math.hypot(cam.width, cam.height)
        for k in range(len(self.poses)):
            rk = ranges_m[k]
            rng_m = float(rk) if rk is not None and math.isfinite(rk) and rk > 0.0 else math.nan
            sel = self.by_frame[k]
            sel = sel[self.free_pt[self.oj[sel]]]
            if sel.size < alt.neighbours:
                continue
            dist = np.linalg.norm(self.uv[sel] - beam_px, axis=1)
            near = np.argsort(dist, kind="stable")[: alt.neighbours]
            if dist[near[-1]] > limit:
                continue
            pts_idx = self.oj[sel[near]]
            # Gaussian weights in the image, σ the 4th neighbour distance: the nearest points
            # carry the ground under the beam, the farther ones its slope.
            d_near = dist[near]
            s_px = max(float(d_near[min(3, d_near.size - 1)]), 1.0)
            w = np.exp(-0.5 * (d_near / s_px) ** 2)
            nrm, keep = _fit_plane(self.x0[pts_idx], w)
            pts_idx, w = pts_idx[keep], w[keep] / w[keep].sum()
            if pts_idx.size < 3:
                continue
            c = w @ self.x0[pts_idx]
            scatter = float(np.sqrt(w @ (((self.x0[pts_idx] - c) @ nrm) ** 2)))
            sigma_s = max(scatter, 0.1)
            sigma_r = alt.sigma_at(rng_m) if math.isfinite(rng_m) else math.nan
            d0 = float(nrm @ c)
            planes.append(_Plane(k, rng_m, pts_idx, w, nrm, sigma_s, sigma_r, d0))
        return planes

    # ------------------------------------------------------------------ model

    def poses_for(self, c: _Float) -> tuple[list[_Float], list[_Float]]:
        rs, ps = [], []
        for k, pose in enumerate(self.poses):
            c0 = int(self.pose_col[k])
            if c0 < 0:
                rs.append(pose.R_world_from_cam)
                ps.append(pose.p_cam_in_world)
            else:
                rs.append(_exp_so3(c[c0 + 3 : c0 + 6]) @ pose.R_world_from_cam)
                ps.append(pose.p_cam_in_world + c[c0 : c0 + 3])
        return rs, ps

    def linearise(self, c: _Float, x: _Float, want_jc: bool = True) -> dict[str, Any]:
        """Whitened residuals and their derivatives w.r.t. ``c`` (dense) and the points."""
        cfg, n_o = self.cfg, self.n_o
        rs, ps = self.poses_for(c)
        r = np.zeros(self.n_rows)
        jc = np.zeros((self.n_rows, self.n_c)) if want_jc else np.zeros((0, 0))
        jp = np.zeros((self.n_rows, 3))
        depth = np.zeros(n_o)
        for k, sel in enumerate(self.by_frame):
            if sel.size == 0:
                continue
            proj, z, jac = _project_with_jacobian(rs[k].T, ps[k], x[self.oj[sel]], self.camera)
            jac /= cfg.sigma_px
            rows = 2 * sel
            r[rows] = (proj[:, 0] - self.uv[sel, 0]) / cfg.sigma_px
            r[rows + 1] = (proj[:, 1] - self.uv[sel, 1]) / cfg.sigma_px
            depth[sel] = z
            jp[rows] = -jac[:, 0, :3]
            jp[rows + 1] = -jac[:, 1, :3]
            c0 = int(self.pose_col[k])
            if want_jc and c0 >= 0:
                jc[rows, c0 : c0 + 6] = jac[:, 0]
                jc[rows + 1, c0 : c0 + 6] = jac[:, 1]
        row = 2 * n_o
        ground = np.full(len(self.poses), np.nan)
        rres = np.full(len(self.poses), np.nan)
        for q, pl in enumerate(self.planes):
            col = self.n_pose + q
            d = pl.d0 + c[col]
            sw = np.sqrt(pl.weights) / pl.sigma_s
            m = pl.points.size
            r[row : row + m] = sw * (x[pl.points] @ pl.normal - d)
            jp[row : row + m] = sw[:, None] * pl.normal
            if want_jc:
                jc[row : row + m, col] = -sw
            row += m
            p = ps[pl.frame]
            n = pl.normal
            ground[pl.frame] = (d - n[0] * p[0] - n[1] * p[1]) / n[2]
        alt = cfg.altimeter
        for q, pl in enumerate(self.planes):
            if not math.isfinite(pl.range_m) or alt is None:
                continue
            k, n = pl.frame, pl.normal
            a = rs[k] @ alt.unit_axis_cam
            na = float(n @ a)
            d = pl.d0 + c[self.n_pose + q]
            rp = (d - float(n @ ps[k])) / na
            r[row] = (rp - pl.range_m) / pl.sigma_r
            rres[k] = rp - pl.range_m
            if want_jc:
                c0 = int(self.pose_col[k])
                if c0 >= 0:
                    jc[row, c0 : c0 + 3] = -n / (na * pl.sigma_r)
                    jc[row, c0 + 3 : c0 + 6] = -(rp / na) * np.cross(a, n) / pl.sigma_r
                jc[row, self.n_pose + q] = 1.0 / (na * pl.sigma_r)
            row += 1
        for k in self.tilt_frames:
            zax = rs[k][:, 2]
            r[row : row + 2] = zax[:2] / self.tilt_sigma
            if want_jc:
                c0 = int(self.pose_col[k])
                jc[row : row + 2, c0 + 3 : c0 + 6] = -_skew(zax)[:2] / self.tilt_sigma
            row += 2
        return {"r": r, "jc": jc, "jp": jp, "depth": depth, "ground": ground, "rres": rres}

    def _point_blocks(self, jp_w: _Float, other: _Float) -> tuple[_Float, _Float]:
        """Per free point: ``Σ Jpᵀ Jp`` (Q, 3, 3) and ``Σ Jpᵀ other`` (Q, 3, ...)."""
        rows = self.seg_rows
        a = jp_w[rows]
        h = np.add.reduceat(a[:, :, None] * a[:, None, :], self.seg_starts, axis=0)
        o = other[rows]
        if o.ndim == 1:
            g = np.add.reduceat(a * o[:, None], self.seg_starts, axis=0)
        else:
            g = np.add.reduceat(a[:, :, None] * o[:, None, :], self.seg_starts, axis=0)
        # A whisper of damping keeps a point whose rows were all weighted out in place.
        h += 1e-9 * np.eye(3)
        return h, g

    def points_for(
        self, c: _Float, x: _Float, steps: int = 2, want_jc: bool = False
    ) -> tuple[_Float, dict[str, Any]]:
        """The free points' optimum given ``c`` (Gauss–Newton from ``x``) and the model there."""
        x = x.copy()
        for _ in range(steps if self.seg_point.size else 0):
            lin = self.linearise(c, x, want_jc=False)
            w = self.weights
            h, g = self._point_blocks(lin["jp"] * w[:, None], lin["r"] * w)
            x[self.seg_point] -= np.linalg.solve(h, g[:, :, None])[:, :, 0]
        return x, self.linearise(c, x, want_jc=want_jc)

    # ------------------------------------------------------------------ solve

    def reweight(self, lin: dict[str, Any]) -> None:
        """IRLS weights (square roots) per observation."""
        cfg, n_o, r = self.cfg, self.n_o, lin["r"]
        norm = np.hypot(r[0 : 2 * n_o : 2], r[1 : 2 * n_o : 2])
        w = _robust_sqrt_weight(norm, cfg.loss, cfg.robust_scale)
        w[~(lin["depth"] > 0.0)] = 0.0
        # A point seen once is held, and its single ray says nothing about the poses.
        w[~self.free_pt[self.oj]] = 0.0
        self.weights[: 2 * n_o] = np.repeat(w, 2)
        # Plane memberships and ranges stay quadratic: the plane's outliers were trimmed when
        # it was fitted, and a down-weighted membership would let the plane leave its points
        # (the range then holds the plane, not the window's scale).

    def solve(self) -> BundleResult:
        cfg, n_o = self.cfg, self.n_o
        c = np.zeros(self.n_c)
        x = self.x0.copy()
        start = self.linearise(c, x, want_jc=False)

        def reproj(lin: dict[str, Any]) -> tuple[_Float, NDArray[np.bool_]]:
            rr = lin["r"][: 2 * n_o].reshape(-1, 2) * cfg.sigma_px
            norm = np.linalg.norm(rr, axis=1)
            return norm, (norm <= cfg.outlier_px) & (lin["depth"] > 0.0)

        norm0, _ = reproj(start)
        if self.n_c == 0 and self.seg_point.size == 0:
            return self._result(True, "", c, x, start, norm0, 0)
        # Points of the best (lowest-cost) evaluation so far start each inner solve: the
        # trust region only accepts steps that lower the cost, so that is the iterate's.
        cache: dict[str, Any] = {"c": None, "x": x, "best": (math.inf, x)}

        def evaluate(cv: _Float) -> dict[str, Any]:
            if cache["c"] is not None and np.array_equal(cache["c"], cv):
                return cache
            xs, lin = self.points_for(cv, cache["best"][1], steps=1, want_jc=True)
            cost = float(np.sum((lin["r"] * self.weights) ** 2))
            if cost < cache["best"][0]:
                cache["best"] = (cost, xs)
            cache.update(c=cv.copy(), x=xs, lin=lin)
            return cache

        def fun(cv: _Float) -> _Float:
            out: _Float = evaluate(cv)["lin"]["r"] * self.weights
            return out

        def jac(cv: _Float) -> _Float:
            lin = evaluate(cv)["lin"]
            w = self.weights
            jc_w = lin["jc"] * w[:, None]
            jp_w = lin["jp"] * w[:, None]
            if self.seg_point.size:
                h, b = self._point_blocks(jp_w, jc_w)
                m = np.linalg.solve(h, b)  # (Q, 3, n_c)
                slot = np.full(self.x0.shape[0], -1, dtype=np.int64)
                slot[self.seg_point] = np.arange(self.seg_point.size)
                rows = np.flatnonzero(self.row_pt >= 0)
                jc_w[rows] -= np.einsum("ri,rin->rn", jp_w[rows], m[slot[self.row_pt[rows]]])
            return jc_w

        nfev = 0
        try:
            # Iteratively re-weighted least squares: each round a weighted Gauss–Newton
            # problem with the weights of the round's start. MINPACK's Levenberg–Marquardt
            # suits the small dense reduced problem: exact steps by QR (no threaded BLAS),
            # and its first step is not held to one unit of x_scale as the trf trust region
            # is (a window a per cent of scale off took ten doublings of that region).
            for _round in range(cfg.robust_rounds):
                xs, lin = self.points_for(c, cache["best"][1])
                self.reweight(lin)
                cache.update(c=None, x=xs, best=(math.inf, xs))
                if self.n_c == 0:
                    xs, lin = self.points_for(c, xs, steps=4)
                    cache.update(x=xs, best=(0.0, xs))
                    nfev += 1
                    continue
                sol = least_squares(
                    fun,
                    c,
                    jac=jac,
                    method="lm",
                    x_scale="jac",
                    max_nfev=max(1, cfg.max_nfev - nfev),
                    xtol=1e-10,
                    ftol=cfg.ftol,
                    gtol=1e-10,
                )
                step = np.asarray(sol.x, dtype=np.float64) - c
                c = np.asarray(sol.x, dtype=np.float64)
                nfev += int(sol.nfev)
                if nfev >= cfg.max_nfev or float(np.max(np.abs(step), initial=0.0)) < 1e-7:
                    break
        except (ValueError, np.linalg.LinAlgError) as exc:
            return self._result(False, f"solver failed: {exc}", None, self.x0, start, norm0, nfev)
        e = evaluate(c)
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(e["x"]))):
            return self._result(False, "non-finite solution", None, self.x0, start, norm0, nfev)
        return self._result(True, "", c, e["x"], e["lin"], norm0, nfev)

    def _result(
        self,
        ok: bool,
        reason: str,
        c: _Float | None,
        x: _Float,
        lin: dict[str, Any],
        norm0: _Float,
        nfev: int,
    ) -> BundleResult:
        cfg, n_o = self.cfg, self.n_o
        rr = lin["r"][: 2 * n_o].reshape(-1, 2) * cfg.sigma_px
        norm = np.linalg.norm(rr, axis=1)
        inl = (norm <= cfg.outlier_px) & (lin["depth"] > 0.0)
        if c is None:
            poses = tuple(self.poses)
        else:
            rs, ps = self.poses_for(c)
            poses = tuple(
                self.poses[k] if self.fix[k] else Pose(_orthonormalised(rs[k]), ps[k])
                for k in range(len(self.poses))
            )

        used = inl & self.free_pt[self.oj]

        def rms(v: _Float) -> float:
            return float(np.sqrt(np.mean(v[used] ** 2))) if used.any() else math.nan

        return BundleResult(
            ok,
            reason,
            poses,
            np.asarray(x, dtype=np.float64),
            norm,
            inl,
            rms(norm0),
            rms(norm),
            lin["ground"],
            lin["rres"],
            self.free_pt,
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
