"""DEM and ortho-mosaic generation from consecutive localised frames (paper §3).

Each new frame that has a pose is paired with the last frame before it that has one. The pair
waits ``lag`` localised frames before it is built, so that its two poses are the ones the
navigator's windowed bundle adjustment left after the next frames joined the window (a
fixed-lag smoother): the stereo geometry comes from those adjusted poses. Measured on the
default flight, seed 2, over 12 pairs spread along 120 frames: co-registered RMSE 2.89 m mean
and 4.82 m worst with the poses adjusted 2 frames on, 3.05 and 4.87 m with the real-time
poses, 3.59 and 8.49 m with the pair's own relative orientation from the tracks scaled by one
altimeter range (the former way), 2.85 and 4.87 m with the true poses.
The matches tracked between the two frames, triangulated with those poses, bound the
disparity search (:func:`sparse_height_range`).
The pair is rectified, matched densely and triangulated
(:func:`ilp.onboard.vision.stereo.dense_points`), the points are gridded into a DEM tile with
per-cell sigma and validity on the mosaic's lattice (:func:`ilp.onboard.mapping.grid.
grid_points`), and tile and ortho tile are fused into the growing :class:`DemMosaic`.
:meth:`DemBuilder.finish` builds the pairs still waiting when the flight ends.

Without matches the disparity search is bounded by the ground under frame 1's altimeter
reading ± the relief margin (a fraction of the range); when that reading dropped out, by the
last ground height an altimeter gave. A pair the geometry refuses (a baseline too short for the
height when the balloon stalls, no ground height known yet, ground not below both cameras) is
skipped and the reason recorded; the mosaic already built is never touched by a refused pair.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.mapping.grid import DemTile, OrthoTile, grid_ortho, grid_points, snap_bounds
from ilp.onboard.mapping.mosaic import DemMosaic
from ilp.onboard.nav.pose import Pose, triangulate
from ilp.onboard.sensors import Frame
from ilp.onboard.vision.stereo import StereoConfig, dense_points

__all__ = ["DemBuilder", "PairDem", "sparse_height_range"]

#: Fewest stereo points for a pair to be gridded (a handful of cells is no DEM).
_MIN_POINTS = 1000
#: Fewest triangulated interest points to bound the disparity search with.
_MIN_SPARSE = 50


def sparse_height_range(heights: NDArray[np.float64], z_cam: float) -> tuple[float, float] | None:
    """Ground heights for the disparity search from a pair's triangulated interest points.

    They sample the whole overlap on the tracker's grid: their second lowest and second
    highest, widened by half that spread and 5 % of the height, are far tighter than a fixed
    relief margin (fewer false matches). The margin is generous because the grid misses the
    extremes of the relief between its points. Measured on the default flight, seed 2, with
    the real-time poses, against the former rule (the points' 1–99 % heights widened by a
    quarter of the spread and 2 %): co-registered RMSE equal (within 0.01 m) or lower on each
    of 14 pairs spread along the flight, and on frames 55–56 it removes a coherent false match
    200 m across and 250 m too low (co-registered RMSE 17 m → 2.9 m). Such a patch depends on
    the exact range (it came back at 14 m with the second-extremes rule and the former
    margins, not with a narrower one): the range is not a cure for it, only the rule that
    measured best. The edge test no longer pays for a wide range
    (:func:`ilp.onboard.vision.stereo.disparity_envelope`); SGBM's time does. ``None`` with
    fewer than 50 heights or ground not below the camera.
    """
    z = np.asarray(heights, dtype=np.float64)
    z = z[np.isfinite(z)]
    if z.size < _MIN_SPARSE:
        return None
    # The second lowest and highest: a lone blunder (an ill-conditioned triangulation) must
    # not open the search by kilometres; a crater floor has more than one point.
    z.sort()
    lo, hi = float(z[1]), float(z[-2])
    if not hi < z_cam:
        return None
    margin = 0.5 * (hi - lo) + 0.05 * (z_cam - lo)
    return lo - margin, min(hi + margin, 0.5 * (hi + z_cam))


@dataclass(frozen=True)
class PairDem:
    """What one stereo pair gave the mosaic.

    ``tile`` and ``ortho`` are ``None`` when the pair was skipped; ``reason`` says why.
    ``timings_s`` holds ``stereo_s`` (rectify, match, triangulate), ``grid_s`` and
    ``mosaic_s``.
    """

    reference_index: int
    index: int
    tile: DemTile | None
    ortho: OrthoTile | None
    points: int
    matched_fraction: float
    reason: str = ""
    timings_s: dict[str, float] = field(default_factory=dict)
    #: ``"adjusted"`` (both poses as the navigator's adjustment left them ``lag`` frames
    #: later), ``"real-time"`` (a pose as the navigator gave it when its frame was taken: the
    #: adjustment no longer held the frame) or ``"given"`` (:meth:`DemBuilder.add_pair`).
    geometry: str = ""


@dataclass(frozen=True)
class _Pending:
    """A pair waiting for the adjustment: frames, real-time poses, matches, and the count of
    localised frames when it was queued."""

    frame1: Frame
    pose1: Pose
    frame2: Frame
    pose2: Pose
    matches: tuple[NDArray[np.float64], NDArray[np.float64]] | None
    queued_at: int


class DemBuilder:
    """Builds the flight's DEM and ortho mosaics pair by pair.

    Parameters
    ----------
    camera : CameraModel
        The calibrated camera.
    cell_m : float
        Cell size of the DEM and ortho mosaics, metres (twice the GSD: the stereo matcher's
        9-pixel window smooths the heights over several GSD anyway).
    crs : rasterio or pyproj CRS, optional
        The flight-plane CRS the poses are expressed in.
    spill_dir : str or Path, optional
        Where the mosaic writes chunks it cannot keep in memory (see :class:`DemMosaic`).
    max_chunks : int
        Chunks kept in memory.
    stereo : StereoConfig, optional
        Dense matcher settings.
    lag : int
        Localised frames a pair waits before it is built (0: at once, with the real-time
        poses).
    """

    def __init__(
        self,
        camera: CameraModel,
        cell_m: float,
        crs: Any = None,
        spill_dir: str | Path | None = None,
        max_chunks: int = 64,
        stereo: StereoConfig | None = None,
        lag: int = 2,
    ) -> None:
        if lag < 0:
            raise InputError(f"lag must be >= 0 frames, got {lag}")
        self.camera = camera
        self.cell_m = float(cell_m)
        self.mosaic = DemMosaic(self.cell_m, crs, max_chunks=max_chunks, spill_dir=spill_dir)
        self.stereo = stereo or StereoConfig()
        self.lag = int(lag)
        self.pairs = 0
        self.skipped: list[tuple[int, str]] = []
        self._last: tuple[Frame, Pose] | None = None
        self._pending: deque[_Pending] = deque()
        #: Localised frames seen.
        self._localised = 0
        #: Last ground height under an altimeter reading (world z, metres).
        self._ground_m: float | None = None

    def step(
        self,
        frame: Frame,
        pose: Pose | None,
        restart: bool = False,
        matches: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
        matches_from: int | None = None,
        adjusted: Mapping[int, Pose] | None = None,
    ) -> PairDem | None:
        """Queue the pair of a frame and the last localised one; build the pair due now.

        A frame with no pose is left out of the DEM. ``restart`` says the pose is not tied to
        the last frame's by image measurements (e.g. a motion-model prediction after lost
        frames): no pair ends at this frame, the next one starts from it. ``matches`` are
        pixels tracked from frame ``matches_from`` (first) into this frame (second); they bound
        the pair's disparity search when ``matches_from`` is the frame this one pairs with.
        ``adjusted`` holds the navigator's current poses of earlier frames (by index).

        Returns the pair queued ``lag`` localised frames ago (``None`` when there is none),
        built with the poses in ``adjusted`` where it has both frames.
        """
        if pose is None:
            return None
        self._localised += 1
        if restart:
            self._last = None
        if frame.altimeter_range_m is not None:
            # The range runs along the camera axis, near the vertical.
            down = abs(float(pose.R_world_from_cam[2, 2]))
            self._ground_m = float(pose.p_cam_in_world[2]) - frame.altimeter_range_m * down
        last, self._last = self._last, (frame, pose)
        if last is not None:
            if matches_from != last[0].index:
                matches = None
            self._pending.append(_Pending(last[0], last[1], frame, pose, matches, self._localised))
        if self._pending and self._localised - self._pending[0].queued_at >= self.lag:
            return self._build(self._pending.popleft(), adjusted)
        return None

    def finish(self, adjusted: Mapping[int, Pose] | None = None) -> list[PairDem]:
        """Build the pairs still waiting (the flight's last ``lag`` frames)."""
        out = [self._build(p, adjusted) for p in self._pending]
        self._pending.clear()
        return out

    def _build(self, p: _Pending, adjusted: Mapping[int, Pose] | None) -> PairDem:
        a = adjusted or {}
        pose1, pose2 = a.get(p.frame1.index), a.get(p.frame2.index)
        if pose1 is not None and pose2 is not None:
            return self.add_pair(p.frame1, pose1, p.frame2, pose2, p.matches, "adjusted")
        return self.add_pair(p.frame1, p.pose1, p.frame2, p.pose2, p.matches, "real-time")

    def add_pair(
        self,
        frame1: Frame,
        pose1: Pose,
        frame2: Frame,
        pose2: Pose,
        matches: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
        geometry: str = "given",
    ) -> PairDem:
        """Dense DEM of one pair (frame 1 the reference) at these poses, fused into the mosaic.

        ``matches`` (pixels in frame 1, pixels in frame 2), triangulated with the poses, bound
        the disparity search; ``geometry`` is recorded with the pair.
        """
        t0 = time.perf_counter()
        sparse = np.zeros((0, 3))
        if matches is not None and len(matches[0]) > 0:
            tri = triangulate(pose1, pose2, matches[0], matches[1], self.camera)
            # Off its epipolar line a match is a wrong track, not a height.
            sparse = tri.points_world[(tri.flags == 0) & (tri.reprojection_error_px < 2.0)]
        heights = self._height_range(pose1, frame1, sparse)
        try:
            pts = dense_points(
                frame1,
                frame2,
                (pose1.R_world_from_cam, pose1.p_cam_in_world),
                (pose2.R_world_from_cam, pose2.p_cam_in_world),
                height_range_m=heights,
                config=self.stereo,
                sparse_points_world=sparse if len(sparse) else None,
            )
        except InputError as exc:
            timings = {"stereo_s": time.perf_counter() - t0}
            return self._skip(frame1, frame2, str(exc), timings, geometry)
        t1 = time.perf_counter()
        timings = {"stereo_s": t1 - t0}
        if len(pts) < _MIN_POINTS:
            reason = f"{len(pts)} stereo points (fewer than {_MIN_POINTS})"
            return self._skip(frame1, frame2, reason, timings, geometry)
        # The tile spans the ground frame 1 sees: a stray point (a grazing ray, a blunder
        # far off) must not stretch it to kilometres of empty cells.
        cam = self.camera
        corners = np.array([[0.0, 0.0], [cam.width - 1.0, cam.height - 1.0]])
        rays = cam.rays(corners)
        span = np.ptp(rays[:, :2] / rays[:, 2:], axis=0)
        reach = 0.75 * float(np.max(span)) * pts.height_m
        centre = np.median(pts.points[:, :2], axis=0)
        keep = np.all(np.abs(pts.points[:, :2] - centre) <= reach, axis=1)
        points, sigma = pts.points[keep], pts.sigma_z[keep]
        xy = points[:, :2]
        bounds = snap_bounds((*xy.min(axis=0), *xy.max(axis=0)), self.cell_m)
        crs = self.mosaic.crs
        tile = grid_points(points, sigma, bounds, self.cell_m, crs, correlation_m=pts.correlation_m)
        ortho = grid_ortho(points, pts.intensity[keep], bounds, self.cell_m, crs)
        t2 = time.perf_counter()
        self.mosaic.add(tile, ortho)
        self.pairs += 1
        timings |= {"grid_s": t2 - t1, "mosaic_s": time.perf_counter() - t2}
        return PairDem(
            frame1.index,
            frame2.index,
            tile,
            ortho,
            len(pts),
            float(pts.info.get("matched_fraction", np.nan)),
            timings_s=timings,
            geometry=geometry,
        )

    def _height_range(
        self, pose1: Pose, frame1: Frame, sparse: NDArray[np.float64]
    ) -> tuple[float, float] | None:
        """Ground heights the disparity search spans (``None``: the altimeter's default).

        From the pair's own triangulated interest points (:func:`sparse_height_range`); else
        the ground under the last altimeter reading ± the relief margin.
        """
        z_cam = float(pose1.p_cam_in_world[2])
        bounded = sparse_height_range(sparse[:, 2], z_cam)
        if bounded is not None:
            return bounded
        if frame1.altimeter_range_m is None and self._ground_m is not None:
            height = z_cam - self._ground_m
            margin = self.stereo.relief_margin_frac * max(height, 0.0)
            return self._ground_m - margin, self._ground_m + margin
        return None

    def _skip(
        self,
        frame1: Frame,
        frame2: Frame,
        reason: str,
        timings: dict[str, float],
        geometry: str,
    ) -> PairDem:
        self.skipped.append((frame2.index, reason))
        return PairDem(frame1.index, frame2.index, None, None, 0, 0.0, reason, timings, geometry)
