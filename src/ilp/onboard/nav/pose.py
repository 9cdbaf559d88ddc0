"""Camera pose from tracked points: resection, relative orientation, scale, triangulation.

The on-board navigation of paper §3. The pose of frame N+1 comes from a resection on the 3-D
points that frame N triangulated; at the start (no DEM, no points yet) the relative orientation
of two frames comes from their tracks alone, and the altimeter range fixes its scale; the
points seen in both frames are then triangulated for the next resection.

Conventions (``docs/architecture.md``): the world is the flight plane (x east, y north, z up,
metres); the camera frame is OpenCV's (x right, y down, z along the optical axis); a pose is
``R_world_from_cam`` and ``p_cam_in_world``; pixels are ``(u, v) = (column, row)``. Lens
distortion is handled through :class:`ilp.camera.CameraModel`: the robust estimators work on
undistorted ("ideal pinhole") pixels, the refinements on the measured, distorted pixels.

Pose perturbations and covariances use a world-frame rotation vector: a pose error
``(dp, dtheta)`` means ``p_true = p + dp`` and ``R_true = Exp(dtheta) @ R``. Covariances are
6×6 over ``(dp_x, dp_y, dp_z, dtheta_x, dtheta_y, dtheta_z)`` in metres and radians.

Failures of the geometry (too few points, too few inliers, no parallax) are reported in the
results (``ok`` and ``reason``), never raised; arguments of the wrong shape raise
:class:`ilp.errors.InputError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ilp import _validate as check
from ilp.camera import CameraModel
from ilp.errors import InputError

__all__ = [
    "FLAG_BEHIND_CAMERA",
    "FLAG_LOW_PARALLAX",
    "FLAG_NOT_FINITE",
    "MetricRelative",
    "Pose",
    "RelativeResult",
    "ResectionResult",
    "Triangulation",
    "metric_relative_pose",
    "relative_orientation",
    "resect",
    "scale_from_altimeter",
    "triangulate",
]

FLAG_LOW_PARALLAX = 1
"""Triangulation flag: the rays meet at less than the minimum parallax angle."""
FLAG_BEHIND_CAMERA = 2
"""Triangulation flag: the point lies behind (or on the image plane of) a camera."""
FLAG_NOT_FINITE = 4
"""Triangulation flag: a ray could not be formed (NaN pixel or undistortion failure)."""

_ORTHO_TOL = 1e-6
_PNP_MAX_SAMPLES = 1000
_Float = NDArray[np.float64]


# ---------------------------------------------------------------------- small helpers


def _skew(v: _Float) -> _Float:
    """Cross-product matrices of vectors: (..., 3) -> (..., 3, 3)."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def _exp_so3(w: _Float) -> _Float:
    """Rotation matrix of a rotation vector (radians), Rodrigues' formula."""
    theta = float(np.linalg.norm(w))
    k = _skew(w)
    if theta < 1e-12:
        return np.eye(3) + k
    return (
        np.eye(3) + (math.sin(theta) / theta) * k + ((1.0 - math.cos(theta)) / theta**2) * (k @ k)
    )


def _log_so3(r: _Float) -> _Float:
    """Rotation vector (radians) of a rotation matrix, accurate for small angles."""
    w = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = float(np.linalg.norm(w))
    c = 0.5 * (float(np.trace(r)) - 1.0)
    theta = math.atan2(s, c)
    if theta > 3.0:
        # Near a half turn the skew part vanishes: take the axis from the symmetric part,
        # (R + Rᵀ)/2 = c I + (1 - c) a aᵀ, and its sign from the skew part.
        sym = 0.5 * (r + r.T) - c * np.eye(3)
        col = sym[:, int(np.argmax(np.diag(sym)))]
        axis = col / np.linalg.norm(col)
        if float(axis @ w) < 0.0:
            axis = -axis
        return theta * axis
    if s < 1e-15:
        return w
    return (theta / s) * w


def _angle_deg(r: _Float) -> float:
    """Rotation angle of a rotation matrix, degrees."""
    w = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return math.degrees(math.atan2(float(np.linalg.norm(w)), 0.5 * (float(np.trace(r)) - 1.0)))


def _project_with_jacobian(
    r_cam_from_world: _Float, p: _Float, x_world: _Float, camera: CameraModel
) -> tuple[_Float, _Float, _Float]:
    """Distorted pixels of world points and their Jacobian w.r.t. a pose perturbation.

    Returns
    -------
    uv : (N, 2) pixels; depth : (N,) camera-frame Z; jac : (N, 2, 6) d(uv)/d(dp, dtheta).
    """
    v = x_world - p
    xc = v @ r_cam_from_world.T
    z = xc[:, 2]
    zs = np.where(np.abs(z) > 1e-12, z, 1e-12)
    x = xc[:, 0] / zs
    y = xc[:, 1] / zs
    k1, k2, p1, p2, k3 = camera.distortion
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    uv = np.stack([camera.fx * xd + camera.cx, camera.fy * yd + camera.cy], axis=-1)
    dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    d11 = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x
    d12 = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y
    d22 = radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x
    # d(uv)/d(xc): K_f * D * d(xy)/d(xc).
    inv_z = 1.0 / zs
    a = np.zeros((x.size, 2, 3))
    a[:, 0, 0] = camera.fx * d11 * inv_z
    a[:, 0, 1] = camera.fx * d12 * inv_z
    a[:, 0, 2] = -camera.fx * (d11 * x + d12 * y) * inv_z
    a[:, 1, 0] = camera.fy * d12 * inv_z
    a[:, 1, 1] = camera.fy * d22 * inv_z
    a[:, 1, 2] = -camera.fy * (d12 * x + d22 * y) * inv_z
    jac = np.empty((x.size, 2, 6))
    # dxc/d(dp) = -R_cw; dxc/d(dtheta) = R_cw [v]x.
    jac[:, :, :3] = -a @ r_cam_from_world
    jac[:, :, 3:] = a @ (r_cam_from_world @ _skew(v))
    return uv, z, jac


def _ideal_pixels(camera: CameraModel, uv: _Float) -> _Float:
    """Undistorted pixels: the pinhole image of the same rays (NaN where undistortion fails)."""
    xy_d = np.empty_like(uv)
    xy_d[:, 0] = (uv[:, 0] - camera.cx) / camera.fx
    xy_d[:, 1] = (uv[:, 1] - camera.cy) / camera.fy
    xy = camera.undistort_normalised(xy_d)
    return np.stack([camera.fx * xy[:, 0] + camera.cx, camera.fy * xy[:, 1] + camera.cy], axis=-1)


def _unit_rays(camera: CameraModel, uv: _Float) -> _Float:
    """Unit rays in the camera frame (NaN where undistortion fails)."""
    return np.asarray(camera.rays(uv), dtype=np.float64).reshape(-1, 3)


#: Share of the epipolar inliers a homography must explain for the scene to count as flat.
_PLANAR_SHARE = 0.9


def _usac_params(rng: np.random.Generator, threshold: float, confidence: float) -> Any:
    params = cv2.UsacParams()
    params.threshold = float(threshold)
    params.confidence = float(confidence)
    params.maxIterations = 10000
    params.randomGeneratorState = int(rng.integers(0, 2**31 - 1))
    params.sampler = cv2.SAMPLING_UNIFORM
    params.score = cv2.SCORE_METHOD_MSAC
    params.loMethod = cv2.LOCAL_OPTIM_INNER_LO
    params.loIterations = 5
    params.loSampleSize = 14
    params.final_polisher = cv2.LSQ_POLISHER
    params.final_polisher_iterations = 3
    params.isParallel = False
    return params


# ---------------------------------------------------------------------- Pose


@dataclass(frozen=True, eq=False)
class Pose:
    """Pose of a camera in the world.

    Parameters
    ----------
    R_world_from_cam : array_like of shape (3, 3)
        Rotation taking camera-frame vectors into the world frame (its columns are the camera
        axes in world coordinates). Must be orthonormal with determinant +1 (to 1e-6).
    p_cam_in_world : array_like of shape (3,)
        Position of the camera's projection centre in the world, metres.

    Notes
    -----
    A world point ``X`` has camera coordinates ``R_cam_from_world @ X + t_cam_from_world``;
    ``(R_cam_from_world, t_cam_from_world)`` is OpenCV's ``(Rodrigues(rvec), tvec)``.
    """

    R_world_from_cam: _Float
    p_cam_in_world: _Float

    def __post_init__(self) -> None:
        r = check.rotation("R_world_from_cam", self.R_world_from_cam, tol=_ORTHO_TOL).copy()
        p = check.finite_array("p_cam_in_world", self.p_cam_in_world, (3,)).copy()
        r.setflags(write=False)
        p.setflags(write=False)
        object.__setattr__(self, "R_world_from_cam", r)
        object.__setattr__(self, "p_cam_in_world", p)

    # ------------------------------------------------------------------ constructors

    @classmethod
    def from_rvec_tvec(cls, rvec: ArrayLike, tvec: ArrayLike) -> Pose:
        """The pose from OpenCV's extrinsics (``x_cam = Rodrigues(rvec) @ x_world + tvec``).

        Parameters
        ----------
        rvec : array_like of 3 float
            Rotation vector of ``R_cam_from_world``, radians.
        tvec : array_like of 3 float
            ``t_cam_from_world``, metres.
        """
        rv: _Float = check.array("rvec", np.ravel(np.asarray(rvec, dtype=np.float64)), (3,))
        tv: _Float = check.array("tvec", np.ravel(np.asarray(tvec, dtype=np.float64)), (3,))
        r_cw = _exp_so3(rv)
        return cls(r_cw.T, -(r_cw.T @ tv))

    @classmethod
    def nadir(cls, p_cam_in_world: ArrayLike, heading_deg: float = 0.0) -> Pose:
        """A camera looking straight down with the image "up" at ``heading_deg`` from north.

        Parameters
        ----------
        p_cam_in_world : array_like of shape (3,)
            Camera position, metres.
        heading_deg : float
            Direction of the image "up" (towards row 0), clockwise from north, degrees.
        """
        h = math.radians(float(heading_deg))
        s, c = math.sin(h), math.cos(h)
        r = np.array([[c, -s, 0.0], [-s, -c, 0.0], [0.0, 0.0, -1.0]])
        return cls(r, np.asarray(p_cam_in_world, dtype=np.float64))

    # ------------------------------------------------------------------ views

    @property
    def R_cam_from_world(self) -> _Float:
        """Rotation taking world vectors into the camera frame, (3, 3)."""
        return self.R_world_from_cam.T

    @property
    def t_cam_from_world(self) -> _Float:
        """The world origin in the camera frame, ``-R_cam_from_world @ p``, metres, (3,)."""
        return -(self.R_world_from_cam.T @ self.p_cam_in_world)

    def rvec_tvec(self) -> tuple[_Float, _Float]:
        """OpenCV extrinsics ``(rvec, tvec)`` of shape (3,) each (the inverse of
        :meth:`from_rvec_tvec`)."""
        return _log_so3(self.R_cam_from_world), self.t_cam_from_world

    @property
    def heading_deg(self) -> float:
        """Direction of the image "up" (towards row 0), clockwise from north, in [0, 360).

        The camera's ``-y`` axis projected onto the horizontal plane; NaN when that axis is
        vertical (a camera looking at the horizon upright has no image-up heading).
        """
        up = self.R_world_from_cam @ np.array([0.0, -1.0, 0.0])
        if math.hypot(up[0], up[1]) < 1e-9:
            return math.nan
        return math.degrees(math.atan2(up[0], up[1])) % 360.0

    @property
    def off_nadir_deg(self) -> float:
        """Angle between the optical axis and straight down, degrees."""
        z = self.R_world_from_cam[:, 2]
        return math.degrees(math.acos(min(1.0, max(-1.0, -float(z[2])))))

    # ------------------------------------------------------------------ algebra

    def compose(self, other: Pose) -> Pose:
        """Chain poses: ``other`` given in this camera's frame, the result in the world.

        Parameters
        ----------
        other : Pose
            Pose of a camera B relative to this camera A (``R_a_from_b``, ``p_b_in_a``).

        Returns
        -------
        Pose
            Pose of B in the world.
        """
        r = self.R_world_from_cam @ other.R_world_from_cam
        p = self.R_world_from_cam @ other.p_cam_in_world + self.p_cam_in_world
        return Pose(_orthonormalise(r), p)

    def inverse(self) -> Pose:
        """The world frame's pose in the camera frame (``R_cam_from_world``,
        ``t_cam_from_world``)."""
        return Pose(self.R_cam_from_world, self.t_cam_from_world)

    def relative_to(self, other: Pose) -> Pose:
        """This pose expressed in ``other``'s camera frame: ``other.inverse().compose(self)``."""
        return other.inverse().compose(self)

    def to_cam(self, points_world: ArrayLike) -> _Float:
        """World points (N, 3) or (3,) into the camera frame, same shape."""
        x = np.asarray(points_world, dtype=np.float64)
        if x.shape[-1:] != (3,):
            raise InputError(f"points_world must have shape (N, 3), got {x.shape}")
        return (x - self.p_cam_in_world) @ self.R_world_from_cam

    def to_world(self, points_cam: ArrayLike) -> _Float:
        """Camera-frame points (N, 3) or (3,) into the world, same shape."""
        x = np.asarray(points_cam, dtype=np.float64)
        if x.shape[-1:] != (3,):
            raise InputError(f"points_cam must have shape (N, 3), got {x.shape}")
        return x @ self.R_world_from_cam.T + self.p_cam_in_world

    def perturbed(self, delta: ArrayLike) -> Pose:
        """The pose moved by ``delta = (dp (m), dtheta (rad, world frame))``, shape (6,)."""
        d = check.array("delta", delta, (6,))
        return Pose(_exp_so3(d[3:]) @ self.R_world_from_cam, self.p_cam_in_world + d[:3])

    def error_to(self, reference: Pose) -> _Float:
        """``delta`` with ``self.perturbed(delta) == reference``: (dp, dtheta), shape (6,)."""
        dtheta = _log_so3(reference.R_world_from_cam @ self.R_world_from_cam.T)
        return np.concatenate([reference.p_cam_in_world - self.p_cam_in_world, dtheta])

    def angle_to_deg(self, other: Pose) -> float:
        """Angle of the rotation between the two attitudes, degrees."""
        return _angle_deg(other.R_world_from_cam @ self.R_world_from_cam.T)

    def __repr__(self) -> str:
        p = ", ".join(f"{v:.3f}" for v in self.p_cam_in_world)
        return (
            f"Pose(p=({p}) m, heading={self.heading_deg:.4f}°, off_nadir={self.off_nadir_deg:.4f}°)"
        )


def _orthonormalise(r: _Float) -> _Float:
    u, _, vt = np.linalg.svd(r)
    out = u @ vt
    if np.linalg.det(out) < 0.0:
        u[:, -1] *= -1.0
        out = u @ vt
    return out


# ---------------------------------------------------------------------- resection


@dataclass(frozen=True, eq=False)
class ResectionResult:
    """Outcome of :func:`resect`.

    Attributes
    ----------
    ok : bool
        True when a pose was found with enough inliers.
    reason : str
        Why not, when ``ok`` is False; ``""`` otherwise.
    pose : Pose or None
        The refined pose (None when not ``ok``).
    inliers : ndarray of shape (N,), bool
        Correspondences within the threshold of the final pose.
    rms_px : float
        RMS reprojection error over the inliers, pixels (NaN when not ``ok``).
    covariance : ndarray of shape (6, 6) or None
        Covariance of ``(dp (m), dtheta (rad))`` (world-frame rotation vector, see the module
        notes): ``s² (Jᵀ W J)⁻¹`` from the refinement's Jacobian, ``s²`` the weighted residual
        variance per pixel coordinate.
    iterations : int
        Refinement iterations used.
    """

    ok: bool
    reason: str
    pose: Pose | None
    inliers: NDArray[np.bool_]
    rms_px: float
    covariance: _Float | None
    iterations: int = 0

    @property
    def n_inliers(self) -> int:
        """Number of inliers."""
        return int(np.count_nonzero(self.inliers))

    @property
    def sigma_position_m(self) -> _Float:
        """1-σ of the position (x, y, z), metres, (3,); NaN when not ``ok``."""
        if self.covariance is None:
            return np.full(3, np.nan)
        return np.sqrt(np.diag(self.covariance)[:3])

    @property
    def sigma_attitude_deg(self) -> _Float:
        """1-σ of the world-frame rotation vector, degrees, (3,); NaN when not ``ok``."""
        if self.covariance is None:
            return np.full(3, np.nan)
        return np.degrees(np.sqrt(np.diag(self.covariance)[3:]))


def _refine_pose(
    pose: Pose,
    x_world: _Float,
    uv: _Float,
    camera: CameraModel,
    huber_px: float,
    max_iterations: int,
    tilt_sigma_rad: float | None = None,
) -> tuple[Pose, _Float, _Float, int]:
    """Levenberg–Marquardt on the pixel reprojection error with a Huber loss (IRLS).

    With ``tilt_sigma_rad``, a prior pulls the optical axis toward the vertical (a camera
    hanging under a balloon): two residuals, the axis's horizontal components over the
    sigma, in units of ``huber_px``.

    Returns the pose, the residual norms (N,), the 6×6 normal matrix ``Jᵀ W J`` at the
    solution (prior included), and the iterations used.
    """

    def tilt(r_wc: _Float) -> tuple[_Float, _Float]:
        # Residual and its Jacobian for a world-frame rotation step d: axis' = axis + d × axis.
        if tilt_sigma_rad is None:
            return np.zeros(0), np.zeros((0, 6))
        axis = r_wc[:, 2]
        k = huber_px / tilt_sigma_rad
        jac = np.zeros((2, 6))
        jac[:, 3:] = -k * _skew(axis)[:2, :]
        return k * axis[:2], jac

    def evaluate(r_wc: _Float, p: _Float) -> tuple[_Float, _Float, _Float, _Float, float]:
        proj, z, jac = _project_with_jacobian(r_wc.T, p, x_world, camera)
        res = proj - uv
        res[z <= 0.0] = 1e6  # behind the camera: a huge residual keeps the step away
        norm = np.sqrt(np.einsum("ij,ij->i", res, res))
        w = np.where(norm <= huber_px, 1.0, huber_px / np.maximum(norm, 1e-300))
        # Huber cost: r²/2 inside, k(|r| - k/2) outside.
        cost = float(
            np.sum(np.where(norm <= huber_px, 0.5 * norm**2, huber_px * (norm - 0.5 * huber_px)))
        )
        rt, _ = tilt(r_wc)
        return res, jac, w, norm, cost + 0.5 * float(rt @ rt)

    def normal(jac: _Float, w: _Float, res: _Float) -> tuple[_Float, _Float]:
        j2 = jac.reshape(-1, 6)
        jw = j2 * np.repeat(w, 2)[:, None]
        rt, jt = tilt(r_wc)
        return jw.T @ j2 + jt.T @ jt, jw.T @ res.ravel() + jt.T @ rt

    r_wc = np.array(pose.R_world_from_cam)
    p = np.array(pose.p_cam_in_world)
    res, jac, w, norm, cost = evaluate(r_wc, p)
    lam = 1e-3
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 - the count is returned
        h, g = normal(jac, w, res)
        improved = False
        for _ in range(8):
            a = h + lam * np.diag(np.diag(h))
            try:
                step: _Float = -np.linalg.solve(a, g).astype(np.float64)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            r_new = _exp_so3(step[3:]) @ r_wc
            p_new = p + step[:3]
            res_n, jac_n, w_n, norm_n, cost_n = evaluate(r_new, p_new)
            if cost_n <= cost:
                r_wc, p = r_new, p_new
                res, jac, w, norm = res_n, jac_n, w_n, norm_n
                converged = cost - cost_n <= 1e-10 * max(cost, 1e-12)
                cost = cost_n
                lam = max(lam / 10.0, 1e-9)
                improved = True
                break
            lam *= 10.0
        small_step = (
            improved
            and float(np.max(np.abs(step[:3]))) < 1e-6
            and float(np.max(np.abs(step[3:]))) < 1e-10
        )
        if not improved or small_step or (improved and converged):
            break
    h, _ = normal(jac, w, res)
    return Pose(_orthonormalise(r_wc), p), norm, h, it


def resect(
    points_world: ArrayLike,
    uv: ArrayLike,
    camera: CameraModel,
    prior: Pose | None = None,
    rng: np.random.Generator | None = None,
    *,
    threshold_px: float = 2.0,
    confidence: float = 0.999,
    huber_px: float = 1.0,
    min_inliers: int = 10,
    min_inlier_fraction: float = 0.2,
    max_iterations: int = 20,
    tilt_prior_deg: float | None = None,
) -> ResectionResult:
    """Camera pose from 3-D points and their pixels (PnP + RANSAC + Levenberg–Marquardt).

        The robust step runs ``cv2.solvePnPRansac`` with AP3P minimal samples on undistorted
        pixels, the points in an order drawn from ``rng``. When a ``prior`` pose explains at
    least half of the correspondences within the threshold, the sampling is skipped and the
        prior seeds the refinement. The refinement minimises the distorted-pixel reprojection
        error over the inliers with a Huber loss; the inliers are then re-selected on the refined
        pose and the refinement repeated once if they changed.

        Parameters
        ----------
        points_world : array_like of shape (N, 3)
            3-D points in the world, metres.
        uv : array_like of shape (N, 2)
            Their measured (distorted) pixels ``(u, v)``.
        camera : CameraModel
            Intrinsics and distortion.
        prior : Pose, optional
            A predicted pose (e.g. from the previous frame and the motion model).
        rng : numpy.random.Generator, optional
            Seeds the sampling; a fixed generator state gives the same result. Default: seed 0.
        threshold_px : float
            Inlier threshold on the reprojection error (vector norm), pixels.
        confidence : float
            RANSAC confidence in (0, 1).
        huber_px : float
            Huber loss scale of the refinement, pixels.
        min_inliers : int
            Fewest inliers for an accepted pose (at least 4).
        min_inlier_fraction : float
            Smallest accepted inlier fraction of N.
        max_iterations : int
            Refinement iterations per round.

        Returns
        -------
        ResectionResult

        Raises
        ------
        InputError
            If the arrays have the wrong shape or the parameters are out of range.

    Notes
    -----
    ``tilt_prior_deg`` (keyword) adds a prior of that sigma pulling the optical axis toward
    the vertical, for a camera that hangs under a balloon; ``None`` (default) adds none.
    """
    x = check.array("points_world", points_world, (None, 3))
    q = check.array("uv", uv, (None, 2))
    n = x.shape[0]
    if q.shape[0] != n:
        raise InputError(f"points_world and uv must have the same N, got {n} and {q.shape[0]}")
    if not (threshold_px > 0.0 and huber_px > 0.0 and 0.0 < confidence < 1.0):
        raise InputError("threshold_px and huber_px must be > 0 and confidence in (0, 1)")
    if min_inliers < 4 or max_iterations < 1:
        raise InputError("min_inliers must be >= 4 and max_iterations >= 1")
    if tilt_prior_deg is not None and not tilt_prior_deg > 0.0:
        raise InputError(f"tilt_prior_deg must be > 0, got {tilt_prior_deg}")
    tilt_sigma = None if tilt_prior_deg is None else math.radians(tilt_prior_deg)
    rng = np.random.default_rng(0) if rng is None else rng
    none = np.zeros(n, dtype=bool)

    def refuse(reason: str, inliers: NDArray[np.bool_] = none) -> ResectionResult:
        return ResectionResult(False, reason, None, inliers, math.nan, None)

    finite = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(q), axis=1)
    need = max(min_inliers, 4)
    if int(np.count_nonzero(finite)) < need:
        return refuse(f"too few points: {int(np.count_nonzero(finite))} finite, need {need}")
    ideal = _ideal_pixels(camera, np.where(finite[:, None], q, camera.cx))
    finite &= np.all(np.isfinite(ideal), axis=1)
    idx = np.flatnonzero(finite)

    start: Pose | None = None
    inl = none.copy()
    if prior is not None:
        proj, z, _ = _project_with_jacobian(prior.R_cam_from_world, prior.p_cam_in_world, x, camera)
        err = np.linalg.norm(proj - q, axis=1)
        inl = finite & (z > 0.0) & (err < threshold_px)
        if np.count_nonzero(inl) >= max(need, 0.5 * idx.size):
            start = prior
    if start is None:
        # The sample order follows ``rng``: OpenCV's RANSAC draws from its own fixed-seed
        # generator, so a permutation is what makes the result depend on ``rng`` only.
        order = idx[rng.permutation(idx.size)]
        try:
            ok, rvec, tvec, found = cv2.solvePnPRansac(
                np.ascontiguousarray(x[order]),
                np.ascontiguousarray(ideal[order]),
                camera.K,
                None,
                iterationsCount=_PNP_MAX_SAMPLES,
                reprojectionError=float(threshold_px),
                confidence=float(confidence),
                flags=cv2.SOLVEPNP_AP3P,
            )
        except cv2.error as exc:
            return refuse(f"PnP RANSAC failed: {exc}")
        if not ok or found is None or len(found) < need:
            count = 0 if found is None else len(found)
            return refuse(f"too few inliers: {count}, need {need}")
        found_idx = order[np.asarray(found).ravel()]
        start = Pose.from_rvec_tvec(rvec, tvec)
        inl = none.copy()
        inl[found_idx] = True

    pose = start
    norm = np.zeros(0)
    h = np.zeros((6, 6))
    total_it = 0
    for _round in range(3):
        sel = np.flatnonzero(inl)
        if sel.size < need:
            break
        pose, norm, h, it = _refine_pose(
            pose, x[sel], q[sel], camera, huber_px, max_iterations, tilt_sigma
        )
        total_it += it
        proj, z, _ = _project_with_jacobian(pose.R_cam_from_world, pose.p_cam_in_world, x, camera)
        err = np.linalg.norm(proj - q, axis=1)
        new_inl = finite & (z > 0.0) & (err < threshold_px)
        if np.array_equal(new_inl, inl):
            break
        inl = new_inl
    else:
        sel = np.flatnonzero(inl)

    k = int(np.count_nonzero(inl))
    if k < need or k < min_inlier_fraction * n:
        return refuse(
            f"too few inliers: {k} of {n} (need {need} and {min_inlier_fraction:.0%})", inl
        )
    sel = np.flatnonzero(inl)
    if norm.size != sel.size:
        pose, norm, h, it = _refine_pose(
            pose, x[sel], q[sel], camera, huber_px, max_iterations, tilt_sigma
        )
        total_it += it
    w = np.where(norm <= huber_px, 1.0, huber_px / np.maximum(norm, 1e-300))
    dof = 2 * sel.size - 6
    s2 = float(np.sum(w * norm**2)) / dof
    try:
        cov = s2 * np.linalg.inv(h)
    except np.linalg.LinAlgError:
        return refuse("degenerate geometry: singular normal matrix", inl)
    if not np.all(np.isfinite(cov)) or np.min(np.linalg.eigvalsh(0.5 * (cov + cov.T))) <= 0.0:
        return refuse("degenerate geometry: covariance not positive definite", inl)
    rms = float(np.sqrt(np.mean(norm**2)))
    return ResectionResult(True, "", pose, inl, rms, 0.5 * (cov + cov.T), total_it)


# ---------------------------------------------------------------------- relative orientation


@dataclass(frozen=True, eq=False)
class RelativeResult:
    """Outcome of :func:`relative_orientation`.

    Camera 2 coordinates follow ``x2 = R_2_from_1 @ x1 + s * t_2_from_1`` with the unknown
    metric scale ``s`` (the baseline length in metres).

    Attributes
    ----------
    ok : bool
        True when the relative orientation is determined (enough inliers and parallax).
    reason : str
        Why not, when ``ok`` is False; ``""`` otherwise.
    R_2_from_1 : ndarray of shape (3, 3)
        Rotation from camera 1 into camera 2. Also filled for a pure rotation (``ok`` False,
        reason "too little parallax"), from the rotation-only fit; NaN when unknown.
    t_2_from_1 : ndarray of shape (3,)
        Unit translation, camera 2 frame (NaN when not ``ok``).
    baseline_dir_cam1 : ndarray of shape (3,)
        Unit direction from camera 1's centre to camera 2's, in camera 1's frame
        (``-R_2_from_1ᵀ t_2_from_1``; NaN when not ``ok``).
    inliers : ndarray of shape (N,), bool
        Correspondences consistent with the epipolar geometry and in front of both cameras.
    median_parallax_deg : float
        Median angle between the two rays of the inliers, degrees.
    rotation_only_residual_deg : float
        Median residual angle of the best rotation-only fit to the inliers, degrees: near the
        noise level for a pure rotation.
    rms_sampson_px : float
        RMS Sampson distance over the inliers, pixels.
    """

    ok: bool
    reason: str
    R_2_from_1: _Float
    t_2_from_1: _Float
    baseline_dir_cam1: _Float
    inliers: NDArray[np.bool_]
    median_parallax_deg: float
    rotation_only_residual_deg: float
    rms_sampson_px: float

    @property
    def n_inliers(self) -> int:
        """Number of inliers."""
        return int(np.count_nonzero(self.inliers))

    def pose2_in_cam1(self, baseline_m: float = 1.0) -> Pose:
        """Camera 2's pose in camera 1's frame for a baseline length, metres."""
        if not self.ok:
            raise InputError(f"no relative orientation: {self.reason}")
        return Pose(self.R_2_from_1.T, float(baseline_m) * self.baseline_dir_cam1)


def _kabsch(d1: _Float, d2: _Float) -> _Float:
    """Rotation R minimising sum |R d1 - d2|² over unit rays (N, 3)."""
    m = d2.T @ d1
    u, _, vt = np.linalg.svd(m)
    s = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    return u @ s @ vt


def _ray_angles_deg(a: _Float, b: _Float) -> _Float:
    """Angles between unit vectors row by row, degrees (robust for small angles)."""
    cross = np.linalg.norm(np.cross(a, b), axis=1)
    dot = np.einsum("ij,ij->i", a, b)
    return np.degrees(np.arctan2(cross, dot))


def _sampson_px(e: _Float, x1: _Float, x2: _Float, f: float) -> _Float:
    """Sampson distances (pixels, via the focal length) of normalised homogeneous points."""
    ex1 = x1 @ e.T
    etx2 = x2 @ e
    num = np.einsum("ij,ij->i", x2, ex1)
    den = ex1[:, 0] ** 2 + ex1[:, 1] ** 2 + etx2[:, 0] ** 2 + etx2[:, 1] ** 2
    return f * np.abs(num) / np.sqrt(np.maximum(den, 1e-300))


def _refine_relative(
    r: _Float, t: _Float, x1: _Float, x2: _Float, f: float, iterations: int = 10
) -> tuple[_Float, _Float]:
    """Gauss–Newton on the Sampson error over (rotation, unit translation), 5 DoF.

    Numerical Jacobian over the 5 tangent parameters; cheap for a few hundred points.
    """

    def residual(rr: _Float, tt: _Float) -> _Float:
        e = _skew(tt) @ rr
        ex1 = x1 @ e.T
        etx2 = x2 @ e
        num = np.einsum("ij,ij->i", x2, ex1)
        den = ex1[:, 0] ** 2 + ex1[:, 1] ** 2 + etx2[:, 0] ** 2 + etx2[:, 1] ** 2
        return f * num / np.sqrt(np.maximum(den, 1e-300))

    def basis(tt: _Float) -> _Float:
        a = np.array([1.0, 0.0, 0.0]) if abs(tt[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        b1 = np.cross(tt, a)
        b1 /= np.linalg.norm(b1)
        return np.stack([b1, np.cross(tt, b1)], axis=1)

    def apply(rr: _Float, tt: _Float, d: _Float) -> tuple[_Float, _Float]:
        t_new = tt + basis(tt) @ d[3:]
        return _exp_so3(d[:3]) @ rr, t_new / np.linalg.norm(t_new)

    res = residual(r, t)
    cost = float(res @ res)
    eps = 1e-7
    for _ in range(iterations):
        jac = np.empty((res.size, 5))
        for k in range(5):
            d = np.zeros(5)
            d[k] = eps
            rr, tt = apply(r, t, d)
            jac[:, k] = (residual(rr, tt) - res) / eps
        h = jac.T @ jac
        g = jac.T @ res
        try:
            step = -np.linalg.solve(h + 1e-9 * np.trace(h) * np.eye(5), g)
        except np.linalg.LinAlgError:
            break
        rr, tt = apply(r, t, step)
        res_n = residual(rr, tt)
        cost_n = float(res_n @ res_n)
        if cost_n >= cost:
            break
        r, t, res = rr, tt, res_n
        done = cost - cost_n < 1e-12 * cost
        cost = cost_n
        if done:
            break
    return r, t


def relative_orientation(
    uv1: ArrayLike,
    uv2: ArrayLike,
    camera: CameraModel,
    rng: np.random.Generator | None = None,
    *,
    threshold_px: float = 1.0,
    confidence: float = 0.999,
    min_inliers: int = 15,
    min_parallax_deg: float = 0.5,
) -> RelativeResult:
    """Relative orientation of two frames of one camera from tracked points.

    The essential matrix comes from OpenCV's USAC five-point estimator (seeded from ``rng``) on
    undistorted pixels; ``cv2.recoverPose`` picks the decomposition with the points in front
    of both cameras; a Gauss–Newton on the Sampson error over the inliers polishes it.

    A pure rotation (or a baseline too short for the depth) is recognised before the essential
    matrix is trusted: a rotation-only fit to the inliers leaves a residual near the noise
    level. It is reported with ``ok`` False and the rotation of that fit.

    Parameters
    ----------
    uv1, uv2 : array_like of shape (N, 2)
        Pixels of the same points in frame 1 and frame 2, distorted (as measured).
    camera : CameraModel
        The camera of both frames.
    rng : numpy.random.Generator, optional
        Seeds the sampling. Default: seed 0.
    threshold_px : float
        Inlier threshold on the epipolar (Sampson) distance, pixels.
    confidence : float
        RANSAC confidence in (0, 1).
    min_inliers : int
        Fewest inliers for an accepted result (at least 5).
    min_parallax_deg : float
        Smallest accepted rotation-only residual (median), degrees.

    Returns
    -------
    RelativeResult

    Raises
    ------
    InputError
        If the arrays have the wrong shape or the parameters are out of range.
    """
    q1 = check.array("uv1", uv1, (None, 2))
    q2 = check.array("uv2", uv2, (None, 2))
    n = q1.shape[0]
    if q2.shape[0] != n:
        raise InputError(f"uv1 and uv2 must have the same N, got {n} and {q2.shape[0]}")
    if not (threshold_px > 0.0 and 0.0 < confidence < 1.0 and min_parallax_deg >= 0.0):
        raise InputError("threshold_px must be > 0, confidence in (0, 1), min_parallax_deg >= 0")
    if min_inliers < 5:
        raise InputError(f"min_inliers must be >= 5, got {min_inliers}")
    rng = np.random.default_rng(0) if rng is None else rng
    nan3 = np.full(3, np.nan)
    nan33 = np.full((3, 3), np.nan)
    none = np.zeros(n, dtype=bool)

    def refuse(
        reason: str,
        inliers: NDArray[np.bool_] = none,
        rot: _Float = nan33,
        parallax: float = math.nan,
        rot_res: float = math.nan,
    ) -> RelativeResult:
        return RelativeResult(False, reason, rot, nan3, nan3, inliers, parallax, rot_res, math.nan)

    finite = np.all(np.isfinite(q1), axis=1) & np.all(np.isfinite(q2), axis=1)
    safe1 = np.where(finite[:, None], q1, camera.cx)
    safe2 = np.where(finite[:, None], q2, camera.cx)
    d1 = _unit_rays(camera, safe1)
    d2 = _unit_rays(camera, safe2)
    finite &= np.all(np.isfinite(d1), axis=1) & np.all(np.isfinite(d2), axis=1)
    idx = np.flatnonzero(finite)
    if idx.size < min_inliers:
        return refuse(f"too few points: {idx.size} usable, need {min_inliers}")
    k = camera.K
    p1 = (d1[idx, :2] / d1[idx, 2:3]) * [camera.fx, camera.fy] + [camera.cx, camera.cy]
    p2 = (d2[idx, :2] / d2[idx, 2:3]) * [camera.fx, camera.fy] + [camera.cx, camera.cy]
    params = _usac_params(rng, threshold_px, confidence)
    try:
        e_mat, mask = cv2.findEssentialMat(
            np.ascontiguousarray(p1), np.ascontiguousarray(p2), k, k, None, None, params
        )
    except cv2.error as exc:
        return refuse(f"essential matrix failed: {exc}")
    if e_mat is None or mask is None or e_mat.shape != (3, 3):
        return refuse("essential matrix failed: no model found")
    m = mask.ravel().astype(bool)
    if int(np.count_nonzero(m)) < min_inliers:
        return refuse(f"too few inliers: {int(np.count_nonzero(m))}, need {min_inliers}")

    # Pure rotation test on the epipolar inliers: fit, trim at 3x the median, refit.
    a1, a2 = d1[idx[m]], d2[idx[m]]
    r_rot = _kabsch(a1, a2)
    ang = _ray_angles_deg(a1 @ r_rot.T, a2)
    keep = ang <= 3.0 * float(np.median(ang)) + 1e-12
    if np.count_nonzero(keep) >= 3:
        r_rot = _kabsch(a1[keep], a2[keep])
        ang = _ray_angles_deg(a1 @ r_rot.T, a2)
    rot_res = float(np.median(ang))
    inl_all = none.copy()
    inl_all[idx[m]] = True
    if rot_res < min_parallax_deg:
        return refuse(
            f"too little parallax: rotation-only residual {rot_res:.3f}° < {min_parallax_deg}° "
            "(pure rotation or too short a baseline)",
            inl_all,
            r_rot,
            rot_res,
            rot_res,
        )

    _, r_cv, t_cv, pose_mask = cv2.recoverPose(
        e_mat, np.ascontiguousarray(p1), np.ascontiguousarray(p2), k, mask=mask.copy()
    )
    good = pose_mask.ravel().astype(bool) & m
    planar = _planar_motion(p1[m], p2[m], k, threshold_px)
    if planar is not None:
        r_cv, t_cv = planar
        good = m
    if int(np.count_nonzero(good)) < min_inliers:
        return refuse(
            f"too few inliers in front of both cameras: {int(np.count_nonzero(good))}",
            inl_all,
            parallax=rot_res,
            rot_res=rot_res,
        )
    r = np.asarray(r_cv, dtype=np.float64)
    t = np.asarray(t_cv, dtype=np.float64).ravel()
    t /= np.linalg.norm(t)
    f = math.sqrt(camera.fx * camera.fy)
    h1 = d1[idx[good]] / d1[idx[good], 2:3]
    h2 = d2[idx[good]] / d2[idx[good], 2:3]
    r, t = _refine_relative(r, t, h1, h2, f)
    # Re-select the inliers on the refined model (epipolar distance and cheirality).
    e_ref = _skew(t) @ r
    hh1 = d1[idx] / d1[idx, 2:3]
    hh2 = d2[idx] / d2[idx, 2:3]
    samp = _sampson_px(e_ref, hh1, hh2, f)
    ray1_in_2 = d1[idx] @ r.T
    # Depths by the midpoint of the two rays: x2 = l1 (R d1) + t = l2 d2.
    a_mat = np.stack([ray1_in_2, -d2[idx]], axis=2)  # (n, 3, 2)
    ata = np.einsum("nki,nkj->nij", a_mat, a_mat)
    atb = np.einsum("nki,k->ni", a_mat, -t)
    det = ata[:, 0, 0] * ata[:, 1, 1] - ata[:, 0, 1] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = (ata[:, 1, 1] * atb[:, 0] - ata[:, 0, 1] * atb[:, 1]) / det
        l2 = (ata[:, 0, 0] * atb[:, 1] - ata[:, 0, 1] * atb[:, 0]) / det
    front = (l1 > 0.0) & (l2 > 0.0)
    good_all = (samp < threshold_px) & front
    inliers = none.copy()
    inliers[idx[good_all]] = True
    if int(np.count_nonzero(inliers)) < min_inliers:
        return refuse(f"too few inliers after refinement: {int(np.count_nonzero(inliers))}")
    parallax = float(np.median(_ray_angles_deg(ray1_in_2[good_all], d2[idx[good_all]])))
    rms = float(np.sqrt(np.mean(samp[good_all] ** 2)))
    return RelativeResult(True, "", r, t, -(r.T @ t), inliers, parallax, rot_res, rms)


def _planar_motion(
    p1: _Float, p2: _Float, k: _Float, threshold_px: float
) -> tuple[_Float, _Float] | None:
    """The motion of a downward camera over (nearly) flat ground, or None when it is not flat.

    Points on one plane make the essential matrix twofold ambiguous: two motions, both with
    the points in front of the cameras, explain them exactly (Longuet-Higgins 1986, Proc. R.
    Soc. B 227; Faugeras & Lustman 1988), and the five-point estimator returns either one. The
    wrong one swaps the roles of the plane's normal and the baseline (here a baseline along
    the optical axis and a rotation of tens of degrees). When a homography explains nearly
    all the epipolar inliers (ORB-SLAM's model test, Mur-Artal et al. 2015, in its simplest
    form), the homography is decomposed (``cv2.decomposeHomographyMat``, Malis & Vargas
    2007) and, of the decompositions that keep the points in front, the one whose ground
    normal lies nearest the optical axis is taken: the camera looks down at the ground.
    """
    if p1.shape[0] < 8:
        return None
    h_mat, h_mask = cv2.findHomography(
        np.ascontiguousarray(p1), np.ascontiguousarray(p2), cv2.RANSAC, 2.0 * threshold_px
    )
    if h_mat is None or h_mask is None:
        return None
    if float(np.mean(h_mask.ravel() > 0)) < _PLANAR_SHARE:
        return None
    n_sol, rots, trans, normals = cv2.decomposeHomographyMat(h_mat, k)
    inl = h_mask.ravel() > 0
    rays = np.column_stack([p1[inl], np.ones(int(inl.sum()))]) @ np.linalg.inv(k).T

    def in_front(i: int) -> bool:
        # Plane n.X1 = 1 (the decomposition's t is the baseline over the plane's distance).
        n = np.ravel(normals[i])
        with np.errstate(divide="ignore", invalid="ignore"):
            x1 = rays / (rays @ n)[:, None]
        x2 = x1 @ np.asarray(rots[i]).T + np.ravel(trans[i])
        return bool(np.mean((x1[:, 2] > 0) & (x2[:, 2] > 0)) > 0.9)

    candidates = [i for i in range(n_sol) if in_front(i)]
    best = max(candidates, key=lambda i: abs(float(np.ravel(normals[i])[2])), default=None)
    if best is None:
        return None
    t = np.asarray(trans[best], dtype=np.float64).ravel()
    if not np.linalg.norm(t) > 0:
        return None
    return np.asarray(rots[best], dtype=np.float64), t / np.linalg.norm(t)


# ---------------------------------------------------------------------- altimeter scale


def scale_from_altimeter(
    points_cam1_unit_scale: ArrayLike,
    uv: ArrayLike,
    range_m: float,
    altimeter_axis_cam: ArrayLike = (0.0, 0.0, 1.0),
    *,
    camera: CameraModel | None = None,
    altimeter_origin_cam_m: ArrayLike = (0.0, 0.0, 0.0),
    n_neighbours: int = 20,
) -> float:
    """Metric scale of a unit-baseline reconstruction from one altimeter range.

    The surface along the beam is a plane fitted robustly (least median of squares over
    triplets, then a least-squares refit of the points within 2.5 robust σ) to the
    ``n_neighbours`` points nearest the beam; the scale ``s`` is the one for which the beam,
    ``o + range_m * a``, ends on the scaled plane: ``s = n·(o + range_m a) / d`` with the
    unit-scale plane ``n·x = d``.

    Parameters
    ----------
    points_cam1_unit_scale : array_like of shape (N, 3)
        Triangulated points in camera 1's frame, in units of the baseline length.
    uv : array_like of shape (N, 2)
        Their pixels in image 1. With ``camera`` given, "nearest the beam" is measured in the
        image from the beam's pixel; otherwise as the angle between the point's direction and
        the beam (the same neighbourhood up to the lens distortion).
    range_m : float
        Measured range along the beam, metres.
    altimeter_axis_cam : array_like of 3 float
        Beam direction in camera 1's frame (normalised here). Default: the optical axis.
    camera : CameraModel, optional
        For the image-space neighbourhood.
    altimeter_origin_cam_m : array_like of 3 float
        Beam origin in camera 1's frame, metres (the lever arm). Default: the camera centre.
    n_neighbours : int
        Points used for the plane (at least 3; fewer are used when fewer are finite).

    Returns
    -------
    float
        Metres per unit of the reconstruction (the baseline length, for a unit baseline); NaN
        when it cannot be determined (fewer than 3 usable points, the beam parallel to the
        plane, or the surface behind the beam origin).

    Raises
    ------
    InputError
        If the arrays have the wrong shape or ``range_m`` is not positive.
    """
    pts = check.array("points_cam1_unit_scale", points_cam1_unit_scale, (None, 3))
    q = check.array("uv", uv, (None, 2))
    if q.shape[0] != pts.shape[0]:
        raise InputError(
            f"points_cam1_unit_scale and uv must have the same N, got {pts.shape[0]}, {q.shape[0]}"
        )
    rng_m = check.positive("range_m", range_m)
    axis = check.array("altimeter_axis_cam", altimeter_axis_cam, (3,))
    origin = check.array("altimeter_origin_cam_m", altimeter_origin_cam_m, (3,))
    norm_axis = float(np.linalg.norm(axis))
    if not (math.isfinite(norm_axis) and norm_axis > 0.0) or not np.all(np.isfinite(origin)):
        raise InputError("altimeter_axis_cam must be a finite non-zero vector")
    if n_neighbours < 3:
        raise InputError(f"n_neighbours must be >= 3, got {n_neighbours}")
    axis = axis / norm_axis
    good = np.all(np.isfinite(pts), axis=1) & (pts[:, 2] > 0.0)
    if camera is not None:
        good &= np.all(np.isfinite(q), axis=1)
    idx = np.flatnonzero(good)
    if idx.size < 3:
        return math.nan
    if camera is not None:
        beam_px = camera.project(axis)
        dist = np.linalg.norm(q[idx] - beam_px, axis=1)
    else:
        dirs = pts[idx] / np.linalg.norm(pts[idx], axis=1, keepdims=True)
        dist = _ray_angles_deg(dirs, np.broadcast_to(axis, dirs.shape))
    near = idx[np.argsort(dist, kind="stable")[:n_neighbours]]
    sel = pts[near]
    m = sel.shape[0]

    def plane(points: _Float) -> tuple[_Float, float]:
        c = points.mean(axis=0)
        _, _, vt = np.linalg.svd(points - c)
        nrm = vt[-1]
        return nrm, float(nrm @ c)

    # Least median of squares over all triplets (deterministic; n_neighbours is small).
    best: tuple[float, _Float, float] | None = None
    if m > 3:
        ii, jj, kk = np.array(
            [(i, j, k) for i in range(m) for j in range(i + 1, m) for k in range(j + 1, m)]
        ).T
        nrm = np.cross(sel[jj] - sel[ii], sel[kk] - sel[ii])
        length = np.linalg.norm(nrm, axis=1)
        ok = length > 1e-12 * np.max(np.linalg.norm(sel, axis=1)) ** 2
        if np.any(ok):
            nrm = nrm[ok] / length[ok, None]
            dd = np.einsum("ij,ij->i", nrm, sel[ii[ok]])
            res = np.abs(sel @ nrm.T - dd)  # (m, triplets)
            med = np.median(res, axis=0)
            b = int(np.argmin(med))
            best = (float(med[b]), nrm[b], float(dd[b]))
    if best is None:
        nrm_f, d_f = plane(sel)
    else:
        # Refit by least squares on the points within 3 robust σ (the MAD of the residuals to
        # the current plane), twice: the least-median plane of a noisy triplet is only a start.
        _, nrm_f, d_f = best
        floor = 1e-9 * float(np.linalg.norm(sel, axis=1).max())
        for _ in range(3):
            resid = np.abs(sel @ nrm_f - d_f)
            sigma = max(1.4826 * float(np.median(resid)), floor)
            inl = resid <= 3.0 * sigma
            if np.count_nonzero(inl) < 3:
                break
            nrm_f, d_f = plane(sel[inl])
    if abs(d_f) < 1e-15:
        return math.nan
    num = float(nrm_f @ (origin + rng_m * axis))
    scale = num / d_f
    # The beam must hit the plane ahead of it: n·a and n·x have the same sign along it.
    if not math.isfinite(scale) or scale <= 0.0 or abs(float(nrm_f @ axis)) < 1e-6:
        return math.nan
    return scale


# ---------------------------------------------------------------------- triangulation


class Triangulation(NamedTuple):
    """Outcome of :func:`triangulate`; unpacks as ``points, error, parallax, flags``.

    Attributes
    ----------
    points_world : ndarray of shape (N, 3)
        Points in the world, metres (NaN where a ray could not be formed).
    reprojection_error_px : ndarray of shape (N,)
        RMS over the two images of the reprojection error vector norm, pixels.
    parallax_deg : ndarray of shape (N,)
        Angle between the two rays at the point, degrees.
    flags : ndarray of shape (N,), uint8
        Bit set of :data:`FLAG_LOW_PARALLAX`, :data:`FLAG_BEHIND_CAMERA`,
        :data:`FLAG_NOT_FINITE`; 0 for a good point.
    """

    points_world: _Float
    reprojection_error_px: _Float
    parallax_deg: _Float
    flags: NDArray[np.uint8]

    @property
    def valid(self) -> NDArray[np.bool_]:
        """Points with no flag, (N,) bool."""
        return np.asarray(self.flags == 0)


def triangulate(
    pose1: Pose,
    pose2: Pose,
    uv1: ArrayLike,
    uv2: ArrayLike,
    camera: CameraModel,
    *,
    min_parallax_deg: float = 1.0,
    iterations: int = 3,
) -> Triangulation:
    """Triangulate points seen in two frames of known pose.

    Linear (DLT, homogeneous SVD per point on undistorted normalised coordinates), then
    ``iterations`` Gauss–Newton steps per point on the distorted-pixel reprojection error of
    both images. Points are flagged, not dropped.

    Parameters
    ----------
    pose1, pose2 : Pose
        Poses of the two frames.
    uv1, uv2 : array_like of shape (N, 2)
        Measured pixels of the same points in frame 1 and frame 2.
    camera : CameraModel
        The camera of both frames.
    min_parallax_deg : float
        Points whose rays meet at a smaller angle get :data:`FLAG_LOW_PARALLAX`.
    iterations : int
        Gauss–Newton steps per point (0 keeps the linear solution).

    Returns
    -------
    Triangulation

    Raises
    ------
    InputError
        If the arrays have the wrong shape.
    """
    q1 = check.array("uv1", uv1, (None, 2))
    q2 = check.array("uv2", uv2, (None, 2))
    n = q1.shape[0]
    if q2.shape[0] != n:
        raise InputError(f"uv1 and uv2 must have the same N, got {n} and {q2.shape[0]}")
    if iterations < 0 or not min_parallax_deg >= 0.0:
        raise InputError("iterations and min_parallax_deg must be >= 0")
    flags = np.zeros(n, dtype=np.uint8)
    finite = np.all(np.isfinite(q1), axis=1) & np.all(np.isfinite(q2), axis=1)
    d1 = _unit_rays(camera, np.where(finite[:, None], q1, camera.cx))
    d2 = _unit_rays(camera, np.where(finite[:, None], q2, camera.cx))
    finite &= np.all(np.isfinite(d1), axis=1) & np.all(np.isfinite(d2), axis=1)
    flags[~finite] |= FLAG_NOT_FINITE
    pts = np.full((n, 3), np.nan)
    err = np.full(n, np.nan)
    par = np.full(n, np.nan)
    idx = np.flatnonzero(finite)
    if idx.size == 0:
        return Triangulation(pts, err, par, flags)

    # DLT in normalised coordinates: rows x P3 - P1, y P3 - P2 for each view.
    def proj_matrix(pose: Pose) -> _Float:
        return np.hstack([pose.R_cam_from_world, pose.t_cam_from_world[:, None]])

    rows = []
    for pose, d in ((pose1, d1[idx]), (pose2, d2[idx])):
        pm = proj_matrix(pose)
        x = d[:, 0:1] / d[:, 2:3]
        y = d[:, 1:2] / d[:, 2:3]
        rows.append(x * pm[2] - pm[0])
        rows.append(y * pm[2] - pm[1])
    a = np.stack(rows, axis=1)  # (n, 4, 4)
    # Condition the columns: translate to the midpoint of the camera centres, scale by the
    # camera distance, so the SVD is well posed for metres-sized coordinates.
    centre = 0.5 * (pose1.p_cam_in_world + pose2.p_cam_in_world)
    scale = max(float(np.linalg.norm(pose1.p_cam_in_world - pose2.p_cam_in_world)), 1.0)
    t_mat = np.eye(4)
    t_mat[:3, :3] *= scale
    t_mat[:3, 3] = centre
    _, _, vt = np.linalg.svd(a @ t_mat)
    hom = vt[:, -1, :] @ t_mat.T
    with np.errstate(divide="ignore", invalid="ignore"):
        x_w = hom[:, :3] / hom[:, 3:4]
    # Fall back to the ray midpoint where the DLT has the point at infinity.
    bad = ~np.all(np.isfinite(x_w), axis=1) | (np.abs(hom[:, 3]) < 1e-12)
    if np.any(bad):
        far = 1e6 * max(scale, float(np.linalg.norm(pose1.p_cam_in_world - centre)), 1.0)
        x_w[bad] = pose1.p_cam_in_world + far * (d1[idx[bad]] @ pose1.R_cam_from_world)

    q1i, q2i = q1[idx], q2[idx]
    for _ in range(iterations):
        h = np.zeros((idx.size, 3, 3))
        g = np.zeros((idx.size, 3))
        for pose, q in ((pose1, q1i), (pose2, q2i)):
            uvp, _, jac = _project_with_jacobian(
                pose.R_cam_from_world, pose.p_cam_in_world, x_w, camera
            )
            # d(uv)/dX = -d(uv)/d(dp).
            jx = -jac[:, :, :3]
            r = uvp - q
            h += np.einsum("nki,nkj->nij", jx, jx)
            g += np.einsum("nki,nk->ni", jx, r)
        det = np.linalg.det(h)
        ok = np.isfinite(det) & (np.abs(det) > 1e-30) & np.all(np.isfinite(g), axis=1)
        if not np.any(ok):
            break
        step = np.zeros_like(x_w)
        step[ok] = -np.linalg.solve(h[ok], g[ok][:, :, None])[:, :, 0]
        x_w = x_w + step

    e2 = np.zeros(idx.size)
    behind = np.zeros(idx.size, dtype=bool)
    for pose, q in ((pose1, q1i), (pose2, q2i)):
        uvp, z, _ = _project_with_jacobian(pose.R_cam_from_world, pose.p_cam_in_world, x_w, camera)
        e2 += np.sum((uvp - q) ** 2, axis=1)
        behind |= ~(z > 0.0)
    # Parallax from the measured rays (independent of the triangulated depth).
    w1 = d1[idx] @ pose1.R_cam_from_world
    w2 = d2[idx] @ pose2.R_cam_from_world
    par_i = _ray_angles_deg(w1, w2)
    pts[idx] = x_w
    err[idx] = np.sqrt(0.5 * e2)
    par[idx] = par_i
    f_i = np.zeros(idx.size, dtype=np.uint8)
    f_i[par_i < min_parallax_deg] |= FLAG_LOW_PARALLAX
    f_i[behind] |= FLAG_BEHIND_CAMERA
    f_i[~(np.all(np.isfinite(x_w), axis=1) & np.isfinite(err[idx]))] |= FLAG_NOT_FINITE
    flags[idx] |= f_i
    return Triangulation(pts, err, par, flags)


class MetricRelative(NamedTuple):
    """Outcome of :func:`metric_relative_pose`.

    ``pose_2_in_1`` is camera 2's pose in camera 1's frame with the metric baseline (``None``
    when it could not be found; ``reason`` says why); ``relative`` the relative orientation
    it came from; ``baseline_m`` the scale the altimeter gave; ``points_cam1`` the inliers
    triangulated at that scale, in camera 1's frame (metres; empty without a pose).
    """

    pose_2_in_1: Pose | None
    relative: RelativeResult
    baseline_m: float
    reason: str
    points_cam1: _Float = np.zeros((0, 3))


def metric_relative_pose(
    uv1: ArrayLike,
    uv2: ArrayLike,
    camera: CameraModel,
    range1_m: float | None,
    rng: np.random.Generator | None = None,
    range2_m: float | None = None,
    altimeter_axis_cam: ArrayLike = (0.0, 0.0, 1.0),
) -> MetricRelative:
    """Camera 2 relative to camera 1 from image matches, scaled by an altimeter range.

    The relative orientation of the matches (:func:`relative_orientation`) fixes the rotation
    and the baseline direction; its inliers are triangulated at unit baseline and the range
    camera 1's altimeter measured along its beam sets the metric baseline
    (:func:`scale_from_altimeter`); when camera 1's range dropped out, camera 2's does, on
    the same points seen from camera 2.

    Parameters
    ----------
    uv1, uv2 : array_like of shape (N, 2)
        Matched pixels in image 1 and image 2.
    camera : CameraModel
        The camera of both images.
    range1_m, range2_m : float or None
        The altimeter ranges of camera 1 and camera 2, metres (``None``: a drop-out).
    rng : numpy.random.Generator, optional
        Stream for the RANSAC stage.
    altimeter_axis_cam : array_like of 3 float
        The beam direction in the camera frame (default: the optical axis).
    """
    p1 = check.array("uv1", uv1, (None, 2))
    p2 = check.array("uv2", uv2, (None, 2))
    rel = relative_orientation(p1, p2, camera, rng=rng)
    if not rel.ok:
        return MetricRelative(None, rel, math.nan, rel.reason)
    if range1_m is None and range2_m is None:
        return MetricRelative(None, rel, math.nan, "no altimeter range in either frame")
    inl = np.asarray(rel.inliers, dtype=bool)
    unit = rel.pose2_in_cam1(1.0)
    tri = triangulate(Pose(np.eye(3), np.zeros(3)), unit, p1[inl], p2[inl], camera)
    good = (tri.flags & (FLAG_BEHIND_CAMERA | FLAG_NOT_FINITE)) == 0
    if range1_m is not None:
        pts, uv_beam, range_m = tri.points_world[good], p1[inl][good], float(range1_m)
    else:
        pts, uv_beam = unit.to_cam(tri.points_world[good]), p2[inl][good]
        range_m = float(range2_m) if range2_m is not None else math.nan
    scale = scale_from_altimeter(pts, uv_beam, range_m, altimeter_axis_cam, camera=camera)
    if not (math.isfinite(scale) and scale > 0):
        return MetricRelative(None, rel, math.nan, "no altimeter scale from the matches")
    points = tri.points_world[good] * float(scale)
    return MetricRelative(rel.pose2_in_cam1(float(scale)), rel, float(scale), "", points)
