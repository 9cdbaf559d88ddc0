"""DEM and ortho-mosaic generation from consecutive localised frames (paper §3).

Each new frame that has a pose is paired with the last frame before it that has one. The
pair's relative pose comes from the interest points tracked between the two frames: relative
orientation (essential matrix, refined) for the rotation and the baseline direction, and frame
1's altimeter range for the baseline length (:func:`ilp.onboard.nav.pose.metric_relative_pose`).
Frame-to-frame, that is far more accurate than the difference of the two navigation poses,
which carry the drift of the whole chain (measured on the default flight after 100 frames: a
relative rotation error of 0.03° against 2.4°, baseline 0.3 % against 10 %); stereo needs the
epipolar lines to a fraction of a pixel. Frame 1's navigation pose then places the pair in the
world. Without matches, or when they give no geometry, the two navigation poses are used.
The pair is rectified, matched densely and triangulated
(:func:`ilp.onboard.vision.stereo.dense_points`), the points are gridded into a DEM tile with
per-cell sigma and validity on the mosaic's lattice (:func:`ilp.onboard.mapping.grid.
grid_points`), and tile and ortho tile are fused into the growing :class:`DemMosaic`.

The disparity search is bounded by the ground under frame 1's altimeter reading ± the relief
margin (a fraction of the range); when that reading dropped out, by the last ground height an
altimeter gave. A pair the
geometry refuses (a baseline too short for the height when the balloon stalls, no ground height
known yet, ground not below both cameras) is skipped and the reason recorded; the mosaic
already built is never touched by a refused pair.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.mapping.grid import DemTile, OrthoTile, grid_ortho, grid_points, snap_bounds
from ilp.onboard.mapping.mosaic import DemMosaic
from ilp.onboard.nav.pose import Pose, metric_relative_pose
from ilp.onboard.sensors import Frame
from ilp.onboard.vision.stereo import StereoConfig, dense_points

__all__ = ["DemBuilder", "PairDem", "sparse_height_range"]

#: Fewest stereo points for a pair to be gridded (a handful of cells is no DEM).
_MIN_POINTS = 1000
#: Fewest triangulated interest points to bound the disparity search with.
_MIN_SPARSE = 50


def sparse_height_range(heights: NDArray[np.float64], z_cam: float) -> tuple[float, float] | None:
    """Ground heights for the disparity search from a pair's triangulated interest points.

    They sample the whole overlap on the tracker's grid: their 1–99 % heights, widened by a
    quarter of that spread and 2 % of the height, are far tighter than a fixed relief margin,
    so fewer false matches and a narrower band at the overlap's edge where the search segment
    leaves frame 2. ``None`` with fewer than 50 heights or ground not below the camera.
    """
    z = np.asarray(heights, dtype=np.float64)
    z = z[np.isfinite(z)]
    if z.size < _MIN_SPARSE:
        return None
    lo, hi = (float(v) for v in np.percentile(z, [1.0, 99.0]))
    if not hi < z_cam:
        return None
    margin = 0.25 * (hi - lo) + 0.02 * (z_cam - lo)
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
    #: ``"tracks"`` (relative pose from the matches and the altimeter) or ``"navigation"``.
    geometry: str = ""


class DemBuilder:
    """Builds the flight's DEM and ortho mosaics pair by pair.

    Parameters
    ----------
    camera : CameraModel
        The calibrated camera.
    cell_m : float
        Cell size of the DEM and ortho mosaics, metres (twice the GSD suits the stereo
        matcher's 5-pixel window).
    crs : rasterio or pyproj CRS, optional
        The flight-plane CRS the poses are expressed in.
    spill_dir : str or Path, optional
        Where the mosaic writes chunks it cannot keep in memory (see :class:`DemMosaic`).
    max_chunks : int
        Chunks kept in memory.
    stereo : StereoConfig, optional
        Dense matcher settings.
    rng : numpy.random.Generator, optional
        Stream for the relative orientation's RANSAC.
    altimeter_axis_cam : tuple of 3 float
        The altimeter's beam in the camera frame (the pairs' scale).
    """

    def __init__(
        self,
        camera: CameraModel,
        cell_m: float,
        crs: Any = None,
        spill_dir: str | Path | None = None,
        max_chunks: int = 64,
        stereo: StereoConfig | None = None,
        rng: np.random.Generator | None = None,
        altimeter_axis_cam: tuple[float, float, float] = (0.0, 0.0, 1.0),
    ) -> None:
        self.camera = camera
        self.cell_m = float(cell_m)
        self.mosaic = DemMosaic(self.cell_m, crs, max_chunks=max_chunks, spill_dir=spill_dir)
        self.stereo = stereo or StereoConfig()
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._axis = altimeter_axis_cam
        self.pairs = 0
        self.skipped: list[tuple[int, str]] = []
        self._last: tuple[Frame, Pose] | None = None
        #: Last ground height under an altimeter reading (world z, metres).
        self._ground_m: float | None = None

    def step(
        self,
        frame: Frame,
        pose: Pose | None,
        restart: bool = False,
        matches: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
        matches_from: int | None = None,
    ) -> PairDem | None:
        """Pair a frame with the last localised one and fuse their DEM.

        Returns ``None`` when there is no pair: the first localised frame, a frame with no pose
        (left out of the DEM), or ``restart`` (the pose is not tied to the last frame's by
        image measurements, e.g. a motion-model prediction after lost frames: the next pair
        starts from this frame). ``matches`` are pixels tracked from frame ``matches_from``
        (first) into this frame (second); they set the pair geometry when ``matches_from`` is
        the frame this one pairs with.
        """
        if pose is None:
            return None
        if restart:
            self._last = None
        if frame.altimeter_range_m is not None:
            # The range runs along the camera axis, near the vertical.
            down = abs(float(pose.R_world_from_cam[2, 2]))
            self._ground_m = float(pose.p_cam_in_world[2]) - frame.altimeter_range_m * down
        last, self._last = self._last, (frame, pose)
        if last is None:
            return None
        if matches_from != last[0].index:
            matches = None
        return self.add_pair(last[0], last[1], frame, pose, matches)

    def add_pair(
        self,
        frame1: Frame,
        pose1: Pose,
        frame2: Frame,
        pose2: Pose,
        matches: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    ) -> PairDem:
        """Dense DEM of one pair (frame 1 the reference), fused into the mosaic.

        ``matches`` (pixels in frame 1, pixels in frame 2) give the pair's relative pose, scaled
        by frame 1's altimeter range (frame 2's when frame 1's dropped out); ``pose2`` is used
        otherwise.
        """
        t0 = time.perf_counter()
        geometry = "navigation"
        sparse = np.zeros((0, 3))
        if matches is not None:
            rel = metric_relative_pose(
                matches[0],
                matches[1],
                self.camera,
                frame1.altimeter_range_m,
                self._rng,
                frame2.altimeter_range_m,
                self._axis,
            )
            if rel.pose_2_in_1 is not None:
                pose2 = pose1.compose(rel.pose_2_in_1)
                sparse = pose1.to_world(rel.points_cam1)
                geometry = "tracks"
        heights = self._height_range(pose1, frame1, sparse)
        try:
            pts = dense_points(
                frame1,
                frame2,
                (pose1.R_world_from_cam, pose1.p_cam_in_world),
                (pose2.R_world_from_cam, pose2.p_cam_in_world),
                height_range_m=heights,
                config=self.stereo,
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
