"""Fusion of relative localisation and absolute fixes in a factor graph (paper §4).

Relative localisation drifts; an absolute fix (the balloon's DEM matched against an orbital
DEM, :mod:`ilp.onboard.nav.absolute`) does not, but comes rarely and with metres to hundreds of
metres of error. The fusion keeps one pose unknown per localised frame (``Pose3``: camera to
flight plane, x east, y north, z up, metres) and three kinds of factor:

- a **prior** on the first pose: the mission's knowledge of the release point and of the
  camera's attitude;
- a **between** factor from each localised frame to the next: the motion the relative
  navigator measured (the difference of its two real-time poses), with a drift model for its
  noise: a translation σ of ``drift_frac`` of the step's length (plus a floor) across the
  optical axis, ``vertical_drift_frac`` along it (the nadir camera's axis is the vertical),
  and a rotation σ of ``rotation_sigma_deg`` per axis; a step that crosses a motion-model
  prediction (``predicted``, after lost frames) is weighted by at least ``prediction_frac``
  of its length instead;
- a **vertical prior** on each frame: the camera hangs under the balloon, its optical axis
  within ``tilt_prior_deg`` of the nadir (the same prior the windowed adjustment uses); it
  keeps the chain's tilt, and with it the height, from walking away between fixes;
- an **absolute fix**: a measured position of one frame's camera (x, y, and z when the fix
  gives a height), with the fix's covariance. A fix without a height leaves z to the chain
  (σ 10 km on z: no information, and no ill-conditioning);
- an **altimeter range** on each frame with a reading, when the reference DEM's heights are
  given (``ground``, e.g. :func:`ilp.onboard.nav.absolute.reference_ground`): the beam from the
  camera, ``range_m`` long along its axis, ends on the reference's ground: ``(p + range R a)_z
  = h(x, y)`` of that end point, σ ``range_sigma_m`` (the ground under the beam against the
  reference's bilinear cell means, far more than the laser's noise), Huber-weighted. Its
  Jacobian holds the pose's height and tilt only: the slope's pull on x, y from 463 m cells is
  weak and many-valued, and the fixes carry the horizontal.

Incremental smoothing (GTSAM's iSAM2, Kaess et al. 2012) updates the whole trajectory after each
frame at the cost of the part of the Bayes tree a new factor touches, so a fix also corrects
the frames before it; the newest pose and its marginal covariance are the on-board estimate.

Between two fixes the fused position is the navigator's chain pulled towards the last fix, and
its σ grows with the distance flown at the drift model's rate; a fix pulls the chain by its
own weight against the accumulated σ.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from ilp import _validate as check
from ilp.errors import InputError
from ilp.onboard.nav.pose import Pose

__all__ = ["FusedPose", "FusionConfig", "GroundFn", "PoseFusion", "PositionFix"]

_Float = NDArray[np.float64]


#: σ on z of a fix without a height, metres: no information, and no ill-conditioning.
_LOOSE_Z_M = 1e4
_DOWN = gtsam.Unit3(np.array([0.0, 0.0, -1.0]))
_AXIS = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))


GroundFn = Callable[[float, float], float]
"""Height (m) of the reference DEM at flight-plane ``(x, y)`` metres; NaN where it has none."""


def _key(index: int) -> int:
    return int(gtsam.symbol("x", index))


@dataclass(frozen=True)
class FusionConfig:
    """Noise models of the fusion.

    Parameters
    ----------
    prior_sigma_position_m : float
        σ per axis of the first pose's position (the release point as the mission knows it).
    prior_sigma_attitude_deg : float
        σ per axis of the first pose's attitude.
    drift_frac : float
        σ per axis of a relative step's translation, as a fraction of the step's length.
        The navigator's drift on the default flight is 0.13–0.24 % of the distance after
        100 frames (BENCHMARKS.md), a random walk of about 0.2 % per step's length.
    vertical_drift_frac : float
        σ of a relative step's translation along the camera's optical axis (the vertical for
        the nadir camera), as a fraction of the step's length. The navigator's altitude
        drifts in runs (it follows the scale of the altimeter's planes), not as a fine random
        walk: over a fix window (15 frames) the default flight's altitude error changed by
        0.97 % (seed 2, 120 frames) and 1.49 % (seed 1, 310 frames) of a step's length times
        the square root of the steps (``benchmarks/bench_fix_covariance.py``; BENCHMARKS.md,
        issue 4). 1.5 % states that, so that a height fix every window outweighs the chain's
        altitude.
    drift_floor_m : float
        Smallest translation σ of a step, metres.
    rotation_sigma_deg : float
        σ per axis of a step's rotation (frame-to-frame relative rotation error on the
        default flight: 0.025° median).
    prediction_frac : float
        Translation σ, as a fraction of the step's length, of a step across a motion-model
        prediction (lost frames).
    tilt_prior_deg : float
        σ of the vertical prior (the optical axis against the nadir), per axis.
    range_sigma_m : float
        σ of an altimeter range against the reference DEM's heights: the true ground under
        the beam minus the MOLA-like product's bilinear height there was 14.8 m RMS on the
        default flight (seed 1, 310 frames; 54 m at most), 10.7 m on the cratered plain and
        5.6 m on the smooth plain: 15 m.
    """

    prior_sigma_position_m: float = 10.0
    prior_sigma_attitude_deg: float = 0.5
    drift_frac: float = 0.002
    vertical_drift_frac: float = 0.015
    drift_floor_m: float = 0.05
    rotation_sigma_deg: float = 0.03
    prediction_frac: float = 0.05
    tilt_prior_deg: float = 0.25
    range_sigma_m: float = 15.0

    def __post_init__(self) -> None:
        for name in (
            "prior_sigma_position_m",
            "prior_sigma_attitude_deg",
            "drift_frac",
            "vertical_drift_frac",
            "drift_floor_m",
            "rotation_sigma_deg",
            "prediction_frac",
            "tilt_prior_deg",
            "range_sigma_m",
        ):
            check.positive(name, getattr(self, name))


@dataclass(frozen=True)
class PositionFix:
    """An absolute measurement of one frame's camera position.

    Parameters
    ----------
    xy_m : array_like of shape (2,)
        Measured x, y in the flight plane, metres.
    covariance_xy_m2 : array_like of shape (2, 2)
        Its covariance, m².
    z_m : float, optional
        Measured height (world z), metres, when the fix gives one.
    sigma_z_m : float, optional
        Its σ, metres (required with ``z_m``).
    """

    xy_m: tuple[float, float]
    covariance_xy_m2: tuple[tuple[float, float], tuple[float, float]]
    z_m: float | None = None
    sigma_z_m: float | None = None

    def __post_init__(self) -> None:
        check.finite_array("xy_m", self.xy_m, (2,))
        cov = np.asarray(self.covariance_xy_m2, dtype=np.float64)
        if cov.shape != (2, 2) or not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T):
            raise InputError(f"covariance_xy_m2 must be a symmetric 2x2, got {cov.tolist()}")
        if np.min(np.linalg.eigvalsh(cov)) <= 0.0:
            raise InputError(f"covariance_xy_m2 must be positive definite, got {cov.tolist()}")
        if (self.z_m is None) != (self.sigma_z_m is None):
            raise InputError("z_m and sigma_z_m come together")
        if self.z_m is not None and not (
            math.isfinite(self.z_m)
            and self.sigma_z_m is not None
            and math.isfinite(self.sigma_z_m)
            and self.sigma_z_m > 0.0
        ):
            raise InputError(
                f"z_m must be finite and sigma_z_m > 0, got {self.z_m}, {self.sigma_z_m}"
            )


@dataclass(frozen=True, eq=False)
class FusedPose:
    """The fused estimate of one frame.

    Attributes
    ----------
    index : int
        The frame.
    pose : Pose
        The fused pose (camera in the flight plane).
    covariance : ndarray of shape (6, 6)
        Marginal covariance in GTSAM's ``Pose3`` tangent space: rotation (rad) then
        translation (m), both in the camera frame.
    sigma_position_m : ndarray of shape (3,)
        σ of the position along the world axes x, y, z, metres.
    fixes : int
        Absolute fixes in the graph so far.
    """

    index: int
    pose: Pose
    covariance: _Float
    sigma_position_m: _Float
    fixes: int


def _to_gtsam(pose: Pose) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(pose.R_world_from_cam), np.asarray(pose.p_cam_in_world))


def _from_gtsam(pose: gtsam.Pose3) -> Pose:
    return Pose(np.asarray(pose.rotation().matrix()), np.asarray(pose.translation()))


class PoseFusion:
    """Fused localisation over a flight, frame by frame (iSAM2).

    Parameters
    ----------
    initial_pose : Pose
        The first frame's pose as the mission knows it (the release point and heading).
    config : FusionConfig, optional
        The noise models.
    ground : callable, optional
        The reference DEM's height (m) at flight-plane ``(x, y)``, NaN where it has none:
        with it, altimeter ranges join the graph.
    beam_cam : array_like of 3 float
        The altimeter's beam direction in the camera frame.
    """

    def __init__(
        self,
        initial_pose: Pose,
        config: FusionConfig | None = None,
        ground: GroundFn | None = None,
        beam_cam: tuple[float, float, float] = (0.0, 0.0, 1.0),
    ) -> None:
        self.config = config or FusionConfig()
        self._ground = ground
        beam = np.asarray(beam_cam, dtype=np.float64)
        if beam.shape != (3,) or not np.linalg.norm(beam) > 0:
            raise InputError(f"beam_cam must be a non-zero 3-vector, got {beam_cam}")
        self._beam = beam / np.linalg.norm(beam)
        self._ranges = 0
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(0.01)
        params.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(params)
        self._initial = initial_pose
        #: Last frame in the graph: its index and the navigator's pose of it.
        self._last: tuple[int, Pose] | None = None
        self._fixes = 0
        self._indices: list[int] = []
        self._members: set[int] = set()

    @property
    def frames(self) -> list[int]:
        """The frames in the graph, in order."""
        return list(self._indices)

    def add_frame(
        self,
        index: int,
        nav_pose: Pose | None,
        predicted: bool = False,
        fix: PositionFix | None = None,
        range_m: float | None = None,
    ) -> FusedPose | None:
        """Add a frame: its relative-navigation pose, and an absolute fix of it if one came.

        Parameters
        ----------
        index : int
            The frame (increasing).
        nav_pose : Pose or None
            The relative navigator's real-time pose of the frame; ``None`` for a lost frame
            (it gets no node; the next frame is tied to the last localised one).
        predicted : bool
            The navigator's pose is a motion-model prediction (weaker step).
        fix : PositionFix, optional
            An absolute fix of this frame's camera position.
        range_m : float, optional
            The altimeter's range of this frame (used with ``ground``; skipped where the
            reference has no height).

        Returns
        -------
        FusedPose or None
            The frame's fused estimate (``None`` for a lost frame).

        Raises
        ------
        InputError
            If frames do not increase, or a fix comes with a lost frame.
        """
        if self._indices and index <= self._indices[-1]:
            raise InputError(f"frames must increase: {index} after {self._indices[-1]}")
        if nav_pose is None:
            if fix is not None:
                raise InputError(f"frame {index} has a fix but no pose")
            return None
        cfg = self.config
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        key = _key(index)
        if self._last is None:
            sa = math.radians(cfg.prior_sigma_attitude_deg)
            sp = cfg.prior_sigma_position_m
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sa, sa, sa, sp, sp, sp]))
            graph.add(gtsam.PriorFactorPose3(key, _to_gtsam(self._initial), noise))
            # The navigator starts from the same pose: its chain and the graph share a frame.
            guess = _to_gtsam(self._initial)
        else:
            last_index, last_nav = self._last
            step = nav_pose.relative_to(last_nav)
            length = float(np.linalg.norm(step.p_cam_in_world))
            frac = cfg.prediction_frac if predicted else cfg.drift_frac
            frac_z = max(frac, cfg.vertical_drift_frac) if predicted else cfg.vertical_drift_frac
            st = max(frac * length, cfg.drift_floor_m)
            sz = max(frac_z * length, cfg.drift_floor_m)
            sr = math.radians(cfg.rotation_sigma_deg)
            # Pose3's tangent: rotation, then translation in the first camera's frame (z: the
            # optical axis, the vertical under the balloon).
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sr, sr, sr, st, st, sz]))
            between = _to_gtsam(step)
            graph.add(gtsam.BetweenFactorPose3(_key(last_index), key, between, noise))
            guess = self._isam.calculateEstimatePose3(_key(last_index)).compose(between)
        # The optical axis (camera +z) points down (world -z).
        tilt = gtsam.noiseModel.Isotropic.Sigma(2, math.radians(cfg.tilt_prior_deg))
        graph.add(gtsam.AttitudeFactorPose3(key, _DOWN, tilt, _AXIS))
        if fix is not None:
            graph.add(self._fix_factor(key, fix, float(guess.translation()[2])))
            self._fixes += 1
        if range_m is not None and self._ground is not None:
            factor = self._range_factor(key, float(range_m), guess)
            if factor is not None:
                graph.add(factor)
                self._ranges += 1
        values.insert(key, guess)
        self._isam.update(graph, values)
        if fix is not None:
            # A fix moves the chain far from its linearisation point: relinearise once more.
            self._isam.update()
        self._last = (index, nav_pose)
        self._indices.append(index)
        self._members.add(index)
        return self.estimate(index)

    def add_fix(self, index: int, fix: PositionFix) -> FusedPose:
        """Add an absolute fix of a frame already in the graph (a fix of a mosaic window comes
        after the frames it covers); the newest frame's estimate moves with it.

        Returns
        -------
        FusedPose
            The newest frame's fused estimate after the fix.

        Raises
        ------
        InputError
            If the frame is not in the graph.
        """
        key = self._member_key(index)
        z = float(self._isam.calculateEstimatePose3(key).translation()[2])
        graph = gtsam.NonlinearFactorGraph()
        graph.add(self._fix_factor(key, fix, z))
        self._isam.update(graph, gtsam.Values())
        self._isam.update()
        self._fixes += 1
        return self.estimate(self._indices[-1])

    def _fix_factor(self, key: int, fix: PositionFix, z_guess: float) -> gtsam.NonlinearFactor:
        cov = np.zeros((3, 3))
        cov[:2, :2] = np.asarray(fix.covariance_xy_m2, dtype=np.float64)
        if fix.z_m is None or fix.sigma_z_m is None:
            # No height: the chain's own z, with a σ far beyond any height error.
            z, cov[2, 2] = z_guess, _LOOSE_Z_M**2
        else:
            z, cov[2, 2] = float(fix.z_m), float(fix.sigma_z_m) ** 2
        point = np.array([fix.xy_m[0], fix.xy_m[1], z], dtype=np.float64)
        return gtsam.GPSFactor(key, point, gtsam.noiseModel.Gaussian.Covariance(cov))

    @property
    def ranges(self) -> int:
        """Altimeter ranges in the graph."""
        return self._ranges

    def _range_factor(
        self, key: int, range_m: float, guess: gtsam.Pose3
    ) -> gtsam.NonlinearFactor | None:
        """The beam's end on the reference's ground (None where the reference has none)."""
        ground = self._ground
        beam = self._beam
        if ground is None or not (math.isfinite(range_m) and range_m > 0):
            return None
        end = np.asarray(guess.translation()) + range_m * (guess.rotation().matrix() @ beam)
        if not math.isfinite(ground(float(end[0]), float(end[1]))):
            return None
        skew = np.array(
            [[0.0, -beam[2], beam[1]], [beam[2], 0.0, -beam[0]], [-beam[1], beam[0], 0.0]]
        )

        def error(this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> _Float:
            pose = values.atPose3(this.keys()[0])
            r = np.asarray(pose.rotation().matrix())
            g = np.asarray(pose.translation()) + range_m * (r @ beam)
            h = ground(float(g[0]), float(g[1]))
            if not math.isfinite(h):
                h = float(g[2])  # off the reference since: no pull
            if jac is not None:
                # Pose3 tangent (rotation, translation), both in the camera frame.
                d_rot = -range_m * (r @ skew)[2]
                jac[0] = np.concatenate([d_rot, r[2]]).reshape(1, 6)
            return np.array([g[2] - h])

        base = gtsam.noiseModel.Isotropic.Sigma(1, self.config.range_sigma_m)
        robust = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(1.345), base
        )
        return gtsam.CustomFactor(robust, [key], error)

    def _member_key(self, index: int) -> int:
        if index not in self._members:
            raise InputError(f"frame {index} is not in the fusion graph")
        return _key(index)

    def estimate(self, index: int) -> FusedPose:
        """The current fused estimate of a frame in the graph (smoothed by later frames).

        Raises
        ------
        InputError
            If the frame is not in the graph.
        """
        key = self._member_key(index)
        pose = self._isam.calculateEstimatePose3(key)
        cov = np.asarray(self._isam.marginalCovariance(key), dtype=np.float64)
        r = np.asarray(pose.rotation().matrix())
        cov_world = r @ cov[3:, 3:] @ r.T
        sigma = np.sqrt(np.clip(np.diag(cov_world), 0.0, None))
        return FusedPose(index, _from_gtsam(pose), cov, sigma, self._fixes)

    def graph(self) -> gtsam.NonlinearFactorGraph:
        """Every factor added so far (for an independent batch solve)."""
        return self._isam.getFactorsUnsafe()

    def trajectory(self) -> list[Pose]:
        """The smoothed pose of every frame in the graph, in order."""
        est = self._isam.calculateEstimate()
        return [_from_gtsam(est.atPose3(_key(i))) for i in self._indices]
