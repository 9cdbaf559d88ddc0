"""Relative localisation from frame to frame (paper §3).

Each frame's tracked interest points are resected on the 3-D points triangulated from the
frames before (PnP), and the new pose triangulates the tracks again for the next frame. With
no 3-D points yet (the first pair, or after a tracking loss that broke every track), the pose
comes from the relative orientation of the tracks (essential matrix) with its scale from the
altimeter range. The start pose is the mission's knowledge of the release point.

Tracking loss (a blanked or dust-blurred frame, featureless ground): the lost frame gets no
pose and the next one is tracked from the last localised frame, seeded by the motion model
(the displacement across a missed frame is too large for phase correlation). If that fails too,
the frame takes the motion model's pose (``"predicted"``) and the chain starts again from it:
the next frame's pose comes from the relative orientation to it, scaled by the altimeter.

After each localised frame a windowed bundle adjustment (:mod:`ilp.onboard.nav.bundle`) over
the last ``window`` localised frames refines their poses and the points they see, with the
altimeter ranges tied to the reconstructed ground and the vertical prior of the hanging
camera; the oldest frame of the window holds the gauge. New tracks are triangulated from
their first localised sighting; the adjustment refines them from then on.

The 3-D points the resection uses are the DEM's sparse points: the tracks triangulated and
then adjusted, not heights read back from the dense mosaic. By design: the dense tile under a
frame waits for the adjustment (:class:`ilp.onboard.mapping.builder.DemBuilder` builds a pair a
few frames later), and a point the adjustment holds is tied to every frame that saw it, where
a mosaic cell carries the matching noise of one pair.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.nav.bundle import BundleConfig, bundle_adjust
from ilp.onboard.nav.pose import (
    Pose,
    metric_relative_pose,
    resect,
    triangulate,
)
from ilp.onboard.sensors import Frame
from ilp.onboard.vision.track import Tracker, TrackerConfig, TrackStep

__all__ = ["NavMethod", "NavStep", "RelativeNavigator"]

#: Fewest 3-D points seen in a frame for resection; below it the pair is bootstrapped.
_MIN_RESECTION_POINTS = 20
#: The camera hangs under the balloon: its axis stays near the vertical (gondola swing
#: of a few tenths of a degree), a prior that keeps the map from tilting over a long flight.
_TILT_PRIOR_DEG = 0.5
#: Fewest points a window frame must share with the newer frames to stay in the window.
_MIN_SHARED_POINTS = 15


#: How a frame's pose was found (:attr:`NavStep.method`).
NavMethod = Literal["start", "resection", "relative", "predicted", "lost"]


@dataclass(frozen=True, kw_only=True)
class NavStep:
    """The navigator's answer for one frame.

    ``pose`` is ``None`` when the frame could not be localised (tracking lost); ``method`` says
    how it was found: ``"start"``, ``"resection"``, ``"relative"``, ``"predicted"`` (the
    constant-velocity motion model, for the second frame in a row that no track ties to a
    localised one) or ``"lost"``.
    ``pose`` is the adjusted one; ``inliers``, ``rms_px`` and ``covariance`` are those of the
    resection (or relative orientation) before the adjustment.
    ``height_agl_m`` is the navigator's height of the camera above its own reconstructed
    ground (the altimeter plane of the bundle adjustment, straight below the camera; a frame
    whose range dropped out still has one); ``None`` when there is none (too few points near
    the beam, or no adjustment). ``bundle_frames`` is the size of the window
    adjusted with this frame (0: none), ``bundle_rms_px`` its final RMS reprojection error.
    ``reference_index`` is the frame the pose was tracked from and ``matches`` the tracked
    pixels in it and in this frame (for the DEM's pair geometry); ``None`` when the frame was
    not tracked to one.
    """

    index: int
    pose: Pose | None
    method: NavMethod
    tracks: int
    inliers: int
    points_3d: int
    rms_px: float
    covariance: NDArray[np.float64] | None = field(default=None)
    height_agl_m: float | None = None
    bundle_frames: int = 0
    bundle_rms_px: float = float("nan")
    reference_index: int | None = None
    matches: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    @classmethod
    def lost(cls, index: int, tracks: int, points_3d: int = 0) -> NavStep:
        """A frame that could not be localised."""
        return cls(
            index=index, pose=None, method="lost", tracks=tracks, inliers=0, points_3d=points_3d,
            rms_px=0.0,
        )  # fmt: skip


class RelativeNavigator:
    """Frame-to-frame visual odometry with altimeter scale.

    Parameters
    ----------
    camera : CameraModel
        The calibrated camera.
    initial_pose : Pose
        Pose of the first frame (the release point and heading the mission knows).
    rng : numpy.random.Generator
        Stream for the RANSAC stages.
    tracker_config : TrackerConfig, optional
        Settings of the interest-point tracker.
    bundle : BundleConfig or None, optional
        Settings of the windowed bundle adjustment (its altimeter model should be the
        gondola's: beam axis and noise); ``None`` turns the adjustment off.
    window : int
        Localised frames in the adjustment window (at least 2).
    """

    def __init__(
        self,
        camera: CameraModel,
        initial_pose: Pose,
        rng: np.random.Generator,
        tracker_config: TrackerConfig | None = None,
        bundle: BundleConfig | None = BundleConfig(),  # noqa: B008 - frozen, immutable
        window: int = 6,
    ) -> None:
        if window < 2:
            raise InputError(f"window must be >= 2 frames, got {window}")
        self.camera = camera
        self.tracker = Tracker(camera, tracker_config)
        self._rng = rng
        self._initial = initial_pose
        self._poses: dict[int, Pose] = {}
        self._ranges: dict[int, float | None] = {}
        self._points: dict[int, NDArray[np.float64]] = {}
        #: First localised sighting of each live track: (frame index, pixel).
        self._first: dict[int, tuple[int, NDArray[np.float64]]] = {}
        self._last: tuple[int, Pose] | None = None
        #: The last two localised (time, pose): the constant-velocity motion model.
        self._motion: list[tuple[float, Pose]] = []
        #: Frames since the last localised one (0 while tracking frame to frame).
        self._missed = 0
        self._bundle = bundle
        self._window_size = int(window)
        #: Localised frames of the adjustment window, oldest first.
        self._window: list[int] = []
        #: Pixels of the tracks seen in each window frame: frame -> {track id: (u, v)}.
        self._obs: dict[int, dict[int, NDArray[np.float64]]] = {}

    @property
    def poses(self) -> Mapping[int, Pose]:
        """The current pose of each frame still held (by index), read-only: the window's
        frames as the last adjustment left them, and the frames live tracks refer to."""
        return MappingProxyType(self._poses)

    def step(self, frame: Frame) -> NavStep:
        """Track the frame's interest points and estimate its pose."""
        before = self.tracker.snapshot()
        ts = self.tracker.step(frame, self._prediction(frame))
        self._ranges[frame.index] = frame.altimeter_range_m
        if not self._poses:
            self._poses[frame.index] = self._initial
            self._last = (frame.index, self._initial)
            self._motion.append((frame.t_s, self._initial))
            self._window = [frame.index]
            self._obs[frame.index] = _pixels(ts.ids, ts.points)
            return NavStep(
                index=frame.index,
                pose=self._initial,
                method="start",
                tracks=len(ts.ids),
                inliers=0,
                points_3d=0,
                rms_px=0.0,
            )
        if ts.lost or ts.reference_index is None or ts.reference_index not in self._poses:
            predicted = self._predicted_pose(frame) if self._missed > 0 else None
            if predicted is not None and ts.restarted and len(ts.ids) > 0:
                # Two frames in a row without a track to a localised one: carry on from the
                # motion model's pose of this frame, whose fresh interest points the next
                # frame is tracked against (the pose is then found relative to this one).
                return self._dead_reckon(frame, ts, predicted)
            # Track the next frame from the last one that has a pose, not from this one.
            self.tracker.restore(before)
            self._missed += 1
            return NavStep.lost(frame.index, len(ts.ids), len(self._points))
        k = ts.stats.tracked
        ids = ts.ids[:k]
        uv_ref = ts.prev_points[:k].astype(np.float64)
        uv_cur = ts.points[:k].astype(np.float64)
        ref_pose = self._poses[ts.reference_index]
        known = np.array([int(i) in self._points for i in ids], dtype=bool)
        if ts.restarted:
            self._points.clear()
            self._first.clear()
            known[:] = False
            # The new tracks link only the reference frame and this one: a new window.
            self._window = [ts.reference_index]
        nav = NavStep.lost(frame.index, len(ts.ids))
        if known.sum() >= _MIN_RESECTION_POINTS:
            nav = self._resect(frame, ts, ids[known], uv_cur[known])
        if nav.pose is None:
            # No (usable) 3-D points: relative orientation from the reference frame instead.
            nav = self._bootstrap(frame, ts.reference_index, ref_pose, uv_ref, uv_cur)
        if nav.pose is None:
            # Track the next frame from the last one that has a pose.
            self.tracker.restore(before)
            self._missed += 1
            return nav
        self._poses[frame.index] = nav.pose
        self._missed = 0
        ref_obs = self._obs.setdefault(ts.reference_index, {})
        ref_obs.update(_pixels(ids, uv_ref))
        self._obs[frame.index] = _pixels(ts.ids, ts.points)
        if ts.reference_index not in self._window:
            self._window = [ts.reference_index]
        self._window.append(frame.index)
        self._triangulate(ts.reference_index, nav.pose, ids, uv_ref, uv_cur)
        agl, n_ba, rms_ba = None, 0, float("nan")
        if self._bundle is not None:
            agl, n_ba, rms_ba = self._adjust()
        pose = self._poses[frame.index]
        self._forget(ts)
        self._last = (frame.index, pose)
        self._motion = [*self._motion[-1:], (frame.t_s, pose)]
        return replace(
            nav,
            pose=pose,
            points_3d=len(self._points),
            height_agl_m=agl,
            bundle_frames=n_ba,
            bundle_rms_px=rms_ba,
            reference_index=ts.reference_index,
            matches=(uv_ref, uv_cur),
        )

    def _predicted_pose(self, frame: Frame) -> Pose | None:
        """The last pose moved on at the last velocity to the frame's time."""
        if len(self._motion) < 2:
            return None
        (t0, p0), (t1, p1) = self._motion
        if t1 <= t0:
            return None
        v = (p1.p_cam_in_world - p0.p_cam_in_world) / (t1 - t0)
        return Pose(p1.R_world_from_cam, p1.p_cam_in_world + v * (frame.t_s - t1))

    def _dead_reckon(self, frame: Frame, ts: TrackStep, pose: Pose) -> NavStep:
        self._points.clear()
        self._first.clear()
        self._poses = {frame.index: pose}
        self._last = (frame.index, pose)
        self._motion = [*self._motion[-1:], (frame.t_s, pose)]
        self._missed = 0
        # A new chain: the adjustment window starts again from this frame.
        self._window = [frame.index]
        self._obs = {frame.index: _pixels(ts.ids, ts.points)}
        return NavStep(
            index=frame.index,
            pose=pose,
            method="predicted",
            tracks=len(ts.ids),
            inliers=0,
            points_3d=0,
            rms_px=0.0,
        )

    def _prediction(self, frame: Frame) -> NDArray[np.float64] | None:
        """Homography seeding the tracker after lost frames: constant velocity over the ground.

        Frame to frame, the tracker's phase correlation finds the shift by itself; across a lost
        frame the shift doubles (60 % of the image at 70 % overlap) and wraps around, so the
        motion model predicts it instead: the last pose moved on at the last velocity, and the
        ground plane under the last altimeter reading mapped from one view to the other.
        """
        if self._missed == 0 or self._last is None:
            return None
        pred = self._predicted_pose(frame)
        range_m = self._ranges.get(self._last[0])
        if pred is None or range_m is None:
            return None
        p1 = self._last[1]
        ground = float(p1.p_cam_in_world[2]) - range_m * abs(float(p1.R_world_from_cam[2, 2]))
        # The ground as the plane through the frame's 3-D points (the regional slope moves the
        # far edge of the view by tens of pixels), else level under the altimeter reading.
        plane = np.array([ground, 0.0, 0.0])
        if len(self._points) >= 10:
            xyz = np.array(list(self._points.values()))
            a = np.column_stack([np.ones(len(xyz)), xyz[:, 0], xyz[:, 1]])
            plane = np.linalg.lstsq(a, xyz[:, 2], rcond=None)[0]
        normal = np.array([-plane[1], -plane[2], 1.0])
        cam = self.camera
        uv = np.array(
            [
                [u, v_]
                for u in np.linspace(0, cam.width - 1, 5)
                for v_ in np.linspace(0, cam.height - 1, 5)
            ]
        )
        rays = cam.rays(uv) @ p1.R_world_from_cam.T
        depth = (plane[0] - normal @ p1.p_cam_in_world) / (rays @ normal)
        ground_pts = p1.p_cam_in_world + depth[:, None] * rays
        uv2 = cam.project(pred.to_cam(ground_pts))
        h, _ = cv2.findHomography(uv.astype(np.float32), uv2.astype(np.float32), 0)
        return None if h is None else np.asarray(h, np.float64)

    def _adjust(self) -> tuple[float | None, int, float]:
        """Bundle-adjust the window ending at the newest frame; update its poses and points."""
        config = self._bundle
        if config is None:
            return None, 0, float("nan")
        frames = self._window[-self._window_size :]
        # Walk back from the newest frame while each older frame still shares enough points
        # with the newer ones (after a restart or a weak link the window starts there).
        chosen = [frames[-1]]
        seen = {i for i in self._obs.get(frames[-1], {}) if i in self._points}
        for f in reversed(frames[:-1]):
            mine = {i for i in self._obs.get(f, {}) if i in self._points}
            if len(mine & seen) < _MIN_SHARED_POINTS:
                break
            chosen.append(f)
            seen |= mine
        chosen.reverse()
        self._window = chosen
        if len(chosen) < 2:
            return None, 0, float("nan")
        counts: dict[int, int] = {}
        for f in chosen:
            for i in self._obs[f]:
                if i in self._points:
                    counts[i] = counts.get(i, 0) + 1
        pids = sorted(i for i, c in counts.items() if c >= 2)
        if len(pids) < _MIN_RESECTION_POINTS:
            return None, 0, float("nan")
        col = {i: n for n, i in enumerate(pids)}
        of, oj, uv = [], [], []
        for k, f in enumerate(chosen):
            for i, q in self._obs[f].items():
                n = col.get(i)
                if n is not None:
                    of.append(k)
                    oj.append(n)
                    uv.append(q)
        fixed = np.zeros(len(chosen), dtype=bool)
        fixed[0] = True
        res = bundle_adjust(
            [self._poses[f] for f in chosen],
            np.array([self._points[i] for i in pids]),
            np.array(of, dtype=np.int64),
            np.array(oj, dtype=np.int64),
            np.array(uv),
            self.camera,
            fixed=fixed,
            ranges_m=[self._ranges.get(f) for f in chosen],
            config=config,
        )
        if not res.ok:
            return None, 0, float("nan")
        for f, pose in zip(chosen, res.poses, strict=True):
            self._poses[f] = pose
        for i, p in zip(pids, res.points, strict=True):
            self._points[i] = np.asarray(p, dtype=np.float64)
        # Observations the adjustment found wrong are not used again.
        for m in np.flatnonzero(~res.inliers & res.free_points[np.array(oj)]):
            self._obs[chosen[of[m]]].pop(pids[oj[m]], None)
        agl = float(res.height_agl_m[-1])
        return (agl if np.isfinite(agl) else None), len(chosen), float(res.rms_px_after)

    def _resect(
        self, frame: Frame, ts: TrackStep, ids: NDArray[np.int64], uv: NDArray[np.float64]
    ) -> NavStep:
        xyz = np.array([self._points[int(i)] for i in ids])
        prior = self._last[1] if self._last is not None else None
        res = resect(
            xyz, uv, self.camera, prior=prior, rng=self._rng, tilt_prior_deg=_TILT_PRIOR_DEG
        )
        if not res.ok or res.pose is None:
            return NavStep.lost(frame.index, len(ts.ids), len(xyz))
        return NavStep(
            index=frame.index,
            pose=res.pose,
            method="resection",
            tracks=len(ts.ids),
            inliers=int(np.count_nonzero(res.inliers)),
            points_3d=len(xyz),
            rms_px=float(res.rms_px),
            covariance=res.covariance,
        )

    def _bootstrap(
        self,
        frame: Frame,
        ref_index: int,
        ref_pose: Pose,
        uv_ref: NDArray[np.float64],
        uv_cur: NDArray[np.float64],
    ) -> NavStep:
        # Unit-baseline geometry in the reference camera, then the altimeter's metric scale:
        # the reference frame's range, or this frame's when the reference's dropped out.
        out = metric_relative_pose(
            uv_ref,
            uv_cur,
            self.camera,
            self._ranges.get(ref_index),
            self._rng,
            frame.altimeter_range_m,
            self._altimeter_axis(),
        )
        if out.pose_2_in_1 is None:
            return NavStep.lost(frame.index, len(uv_cur))
        rel = out.relative
        inl = np.asarray(rel.inliers, dtype=bool)
        cur_in_ref = out.pose_2_in_1
        pose = ref_pose.compose(cur_in_ref)
        return NavStep(
            index=frame.index,
            pose=pose,
            method="relative",
            tracks=len(uv_cur),
            inliers=int(np.count_nonzero(inl)),
            points_3d=0,
            rms_px=float(rel.rms_sampson_px),
        )

    def _altimeter_axis(self) -> tuple[float, float, float]:
        """The altimeter's beam in the camera frame, as the adjustment is configured."""
        model = None if self._bundle is None else self._bundle.altimeter
        return (0.0, 0.0, 1.0) if model is None else model.axis_cam

    def _triangulate(
        self,
        ref_index: int,
        pose_cur: Pose,
        ids: NDArray[np.int64],
        uv_ref: NDArray[np.float64],
        uv_cur: NDArray[np.float64],
    ) -> None:
        if len(ids) == 0:
            return
        # Each track is triangulated from its first localised sighting: the longest baseline
        # it has (B/H ≈ 0.7 two frames on at 70 % overlap, against 0.35 frame to frame).
        firsts = np.empty(len(ids), dtype=np.int64)
        uv_first = uv_ref.copy()
        for n, i in enumerate(ids):
            seen = self._first.setdefault(int(i), (ref_index, uv_ref[n].copy()))
            firsts[n] = seen[0]
            uv_first[n] = seen[1]
        fresh = np.array(
            [self._bundle is None or int(i) not in self._points for i in ids], dtype=bool
        )
        for first in np.unique(firsts):
            sel = (firsts == first) & fresh
            pose_first = self._poses[int(first)]
            tri = triangulate(pose_first, pose_cur, uv_first[sel], uv_cur[sel], self.camera)
            ok = (tri.flags == 0) & (tri.reprojection_error_px < 2.0)
            for i, p in zip(ids[sel][ok], tri.points_world[ok], strict=True):
                self._points[int(i)] = np.asarray(p, dtype=np.float64)

    def _forget(self, ts: TrackStep) -> None:
        self._window = self._window[-self._window_size :]
        for f in list(self._obs):
            if f not in self._window:
                del self._obs[f]
        # A point stays while its track lives or a window frame still sees it (the
        # adjustment uses it to tie the older frames of the window to the newer ones).
        alive = {int(i) for i in ts.ids}
        if self._bundle is not None:
            for f in self._window:
                alive.update(self._obs.get(f, {}))
        for i in list(self._points):
            if i not in alive:
                del self._points[i]
        live = {int(i) for i in ts.ids}
        for i in list(self._first):
            if i not in live:
                del self._first[i]
        # Keep only the poses a live track, the window or the next step can still refer to.
        needed = {f for f, _ in self._first.values()} | {ts.index} | set(self._window)
        if ts.reference_index is not None:
            needed.add(ts.reference_index)
        for f in list(self._poses):
            if f not in needed:
                del self._poses[f]
        for f in list(self._ranges):
            if f not in needed:
                del self._ranges[f]


def _pixels(ids: NDArray[np.int64], points: NDArray[np.floating]) -> dict[int, NDArray[np.float64]]:
    """Track id -> pixel (float64) of one frame."""
    pts = np.asarray(points, dtype=np.float64)
    return {int(i): pts[n].copy() for n, i in enumerate(ids[: len(pts)])}
