"""DEM and ortho-mosaic generation from consecutive localised frames (paper §3).

Each new frame that has a pose is paired with the last frame before it that has one: the pair
is rectified from the two estimated poses, matched densely and triangulated
(:func:`ilp.onboard.vision.stereo.dense_points`), the points are gridded into a DEM tile with
per-cell sigma and validity on the mosaic's lattice (:func:`ilp.onboard.mapping.grid.
grid_points`), and tile and ortho tile are fused into the growing :class:`DemMosaic`.

The disparity search is bounded by the ground under frame 1's altimeter reading ± the relief
margin; when that reading dropped out, by the last ground height an altimeter gave. A pair the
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

from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.mapping.grid import DemTile, OrthoTile, grid_ortho, grid_points, snap_bounds
from ilp.onboard.mapping.mosaic import DemMosaic
from ilp.onboard.nav.pose import Pose
from ilp.onboard.sensors import Frame
from ilp.onboard.vision.stereo import StereoConfig, dense_points

__all__ = ["DemBuilder", "PairDem"]

#: Fewest stereo points for a pair to be gridded (a handful of cells is no DEM).
_MIN_POINTS = 1000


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
    """

    def __init__(
        self,
        camera: CameraModel,
        cell_m: float,
        crs: Any = None,
        spill_dir: str | Path | None = None,
        max_chunks: int = 64,
        stereo: StereoConfig | None = None,
    ) -> None:
        self.camera = camera
        self.cell_m = float(cell_m)
        self.mosaic = DemMosaic(self.cell_m, crs, max_chunks=max_chunks, spill_dir=spill_dir)
        self.stereo = stereo or StereoConfig()
        self.pairs = 0
        self.skipped: list[tuple[int, str]] = []
        self._last: tuple[Frame, Pose] | None = None
        #: Last ground height under an altimeter reading (world z, metres).
        self._ground_m: float | None = None

    def step(self, frame: Frame, pose: Pose | None, restart: bool = False) -> PairDem | None:
        """Pair a frame with the last localised one and fuse their DEM.

        Returns ``None`` when there is no pair: the first localised frame, a frame with no pose
        (left out of the DEM), or ``restart`` (the pose is not tied to the last frame's by
        image measurements, e.g. a motion-model prediction after lost frames: the next pair
        starts from this frame).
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
        return self.add_pair(last[0], last[1], frame, pose)

    def add_pair(self, frame1: Frame, pose1: Pose, frame2: Frame, pose2: Pose) -> PairDem:
        """Dense DEM of one pair (frame 1 the reference), fused into the mosaic."""
        t0 = time.perf_counter()
        heights = None
        if frame1.altimeter_range_m is None and self._ground_m is not None:
            margin = self.stereo.relief_margin_m
            heights = (self._ground_m - margin, self._ground_m + margin)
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
            return self._skip(frame1, frame2, str(exc), {"stereo_s": time.perf_counter() - t0})
        t1 = time.perf_counter()
        timings = {"stereo_s": t1 - t0}
        if len(pts) < _MIN_POINTS:
            reason = f"{len(pts)} stereo points (fewer than {_MIN_POINTS})"
            return self._skip(frame1, frame2, reason, timings)
        xy = pts.points[:, :2]
        bounds = snap_bounds((*xy.min(axis=0), *xy.max(axis=0)), self.cell_m)
        crs = self.mosaic.crs
        tile = grid_points(
            pts.points, pts.sigma_z, bounds, self.cell_m, crs, correlation_m=pts.correlation_m
        )
        ortho = grid_ortho(pts.points, pts.intensity, bounds, self.cell_m, crs)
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
        )

    def _skip(
        self, frame1: Frame, frame2: Frame, reason: str, timings: dict[str, float]
    ) -> PairDem:
        self.skipped.append((frame2.index, reason))
        return PairDem(frame1.index, frame2.index, None, None, 0, 0.0, reason, timings)
