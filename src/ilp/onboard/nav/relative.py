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

Not built yet (issue 3 goes on): the windowed bundle adjustment with altimeter constraints and
the use of the DEM mosaic's heights for resection.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp.camera import CameraModel
from ilp.onboard.nav.pose import (
    FLAG_BEHIND_CAMERA,
    FLAG_NOT_FINITE,
    Pose,
    relative_orientation,
    resect,
    scale_from_altimeter,
    triangulate,
)
from ilp.onboard.sensors import Frame
from ilp.onboard.vision.track import Tracker, TrackerConfig, TrackStep

__all__ = ["NavStep", "RelativeNavigator"]

#: Fewest 3-D points seen in a frame for resection; below it the pair is bootstrapped.
_MIN_RESECTION_POINTS = 20
#: The camera hangs under the balloon: its axis stays near the vertical (gondola swing
#: of a few tenths of a degree), a prior that keeps the map from tilting over a long flight.
_TILT_PRIOR_DEG = 0.5


@dataclass(frozen=True)
class NavStep:
    """The navigator's answer for one frame.

    ``pose`` is ``None`` when the frame could not be localised (tracking lost); ``method`` says
    how it was found: ``"start"``, ``"resection"``, ``"relative"``, ``"predicted"`` (the
    constant-velocity motion model, for the second frame in a row that no track ties to a
    localised one) or ``"lost"``.
    """

    index: int
    pose: Pose | None
    method: str
    tracks: int
    inliers: int
    points_3d: int
    rms_px: float
    covariance: NDArray[np.float64] | None = field(default=None)
    #: Frame the pose was tracked from, and the tracked pixels in it and in this frame
    #: (for the DEM's pair geometry); ``None`` when the frame was not tracked to one.
    reference_index: int | None = None
    matches: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None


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
    """

    def __init__(
        self,
        camera: CameraModel,
        initial_pose: Pose,
        rng: np.random.Generator,
        tracker_config: TrackerConfig | None = None,
    ) -> None:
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
        #: Ground height under the last localised altimeter reading (world z, metres).
        self._ground_m: float | None = None

    def step(self, frame: Frame) -> NavStep:
        """Track the frame's interest points and estimate its pose."""
        before = self.tracker.snapshot()
        ts = self.tracker.step(frame, self._prediction(frame))
        self._ranges[frame.index] = frame.altimeter_range_m
        if not self._poses:
            self._poses[frame.index] = self._initial
            self._last = (frame.index, self._initial)
            self._motion.append((frame.t_s, self._initial))
            return NavStep(frame.index, self._initial, "start", len(ts.ids), 0, 0, 0.0)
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
            return NavStep(frame.index, None, "lost", len(ts.ids), 0, len(self._points), 0.0)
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
        nav = NavStep(frame.index, None, "lost", len(ts.ids), 0, 0, 0.0)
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
        if frame.altimeter_range_m is not None:
            down = abs(float(nav.pose.R_world_from_cam[2, 2]))
            self._ground_m = float(nav.pose.p_cam_in_world[2]) - frame.altimeter_range_m * down
        self._triangulate(ts.reference_index, nav.pose, ids, uv_ref, uv_cur)
        self._forget(ts)
        self._last = (frame.index, nav.pose)
        self._motion = [*self._motion[-1:], (frame.t_s, nav.pose)]
        return NavStep(
            nav.index,
            nav.pose,
            nav.method,
            nav.tracks,
            nav.inliers,
            len(self._points),
            nav.rms_px,
            nav.covariance,
            ts.reference_index,
            (uv_ref, uv_cur),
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
        return NavStep(frame.index, pose, "predicted", len(ts.ids), 0, 0, 0.0)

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

    def _resect(
        self, frame: Frame, ts: TrackStep, ids: NDArray[np.int64], uv: NDArray[np.float64]
    ) -> NavStep:
        xyz = np.array([self._points[int(i)] for i in ids])
        prior = self._last[1] if self._last is not None else None
        res = resect(
            xyz, uv, self.camera, prior=prior, rng=self._rng, tilt_prior_deg=_TILT_PRIOR_DEG
        )
        if not res.ok or res.pose is None:
            return NavStep(frame.index, None, "lost", len(ts.ids), 0, len(xyz), 0.0)
        return NavStep(
            frame.index,
            res.pose,
            "resection",
            len(ts.ids),
            int(np.count_nonzero(res.inliers)),
            len(xyz),
            float(res.rms_px),
            res.covariance,
        )

    def _bootstrap(
        self,
        frame: Frame,
        ref_index: int,
        ref_pose: Pose,
        uv_ref: NDArray[np.float64],
        uv_cur: NDArray[np.float64],
    ) -> NavStep:
        rel = relative_orientation(uv_ref, uv_cur, self.camera, rng=self._rng)
        range_m = self._ranges.get(ref_index)
        if range_m is None and self._ground_m is not None:
            # The reference frame's altimeter dropped out: its height over the last ground an
            # altimeter reading gave.
            down = abs(float(ref_pose.R_world_from_cam[2, 2]))
            height = float(ref_pose.p_cam_in_world[2]) - self._ground_m
            range_m = height / max(down, 1e-3) if height > 0 else None
        if not rel.ok or range_m is None:
            return NavStep(frame.index, None, "lost", len(uv_cur), 0, 0, 0.0)
        inl = np.asarray(rel.inliers, dtype=bool)
        # Unit-baseline geometry in the reference camera, then the altimeter's metric scale.
        cam_ref = Pose(np.eye(3), np.zeros(3))
        cam_cur_unit = rel.pose2_in_cam1(1.0)
        tri = triangulate(cam_ref, cam_cur_unit, uv_ref[inl], uv_cur[inl], self.camera)
        good = (tri.flags & (FLAG_BEHIND_CAMERA | FLAG_NOT_FINITE)) == 0
        scale = scale_from_altimeter(
            tri.points_world[good], uv_ref[inl][good], range_m, camera=self.camera
        )
        if not np.isfinite(scale) or scale <= 0:
            return NavStep(frame.index, None, "lost", len(uv_cur), 0, 0, 0.0)
        cur_in_ref = rel.pose2_in_cam1(float(scale))
        pose = ref_pose.compose(cur_in_ref)
        return NavStep(
            frame.index,
            pose,
            "relative",
            len(uv_cur),
            int(np.count_nonzero(inl)),
            0,
            float(rel.rms_sampson_px),
        )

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
        for first in np.unique(firsts):
            sel = firsts == first
            pose_first = self._poses[int(first)]
            tri = triangulate(pose_first, pose_cur, uv_first[sel], uv_cur[sel], self.camera)
            ok = (tri.flags == 0) & (tri.reprojection_error_px < 2.0)
            for i, p in zip(ids[sel][ok], tri.points_world[ok], strict=True):
                self._points[int(i)] = np.asarray(p, dtype=np.float64)

    def _forget(self, ts: TrackStep) -> None:
        alive = {int(i) for i in ts.ids}
        for i in list(self._points):
            if i not in alive:
                del self._points[i]
        for i in list(self._first):
            if i not in alive:
                del self._first[i]
        # Keep only the poses a live track or the next step can still refer to.
        needed = {f for f, _ in self._first.values()} | {ts.index}
        if ts.reference_index is not None:
            needed.add(ts.reference_index)
        for f in list(self._poses):
            if f not in needed:
                del self._poses[f]
        for f in list(self._ranges):
            if f not in needed:
                del self._ranges[f]
