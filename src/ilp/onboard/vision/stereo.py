"""Dense stereo from two frames of the nadir camera and their poses.

Two consecutive frames overlap by ~70 % along track: their baseline is horizontal and
about 30 % of the footprint (B/H ≈ 0.4). The pair is

1. **rectified** (:func:`rectify_pair`): :func:`cv2.stereoRectify` from the relative pose and
   the lens distortion, then a quarter turn about the common optical axis so that frame 2 lies
   on the +x side of frame 1 whatever the flight direction; both frames are resampled into
   that common image plane with the focal length of the camera.
2. **matched** (:func:`compute_disparity`): :class:`cv2.StereoSGBM` on 8-bit versions of the
   12-bit frames (a 0.5–99.5 % stretch of each frame), over the disparity range the expected
   ground heights give, with the uniqueness test, speckle filtering and OpenCV's left–right
   consistency check (``disp12MaxDiff``). The images are cropped and padded so that the whole
   overlap is matched, not only the part beyond ``minDisparity + numDisparities``. Along the
   overlap's edge a match is kept only where the segment its true match can lie on stays
   inside frame 2: the whole search range, or the per-pixel envelope sparse 3-D points of the
   pair give (:func:`disparity_envelope`; on pairs of the default flight 5 to 15
   points more of the overlap matched).
3. **triangulated** (:func:`triangulate`) back to the world frame, each point with a height
   uncertainty ``σz = (Z² / (f B)) σd`` (= (H/B) · GSD · σd for a nadir pair) along the ray of
   frame 1, projected on the vertical.

:func:`dense_points` runs the three steps. Poses are ``(R_world_from_cam, p_cam_in_world)``
(world = flight plane, x east, y north, z up, metres; camera frame OpenCV).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ilp import _validate as check
from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.sensors import Frame
from ilp.onboard.vision.track import to_8bit

__all__ = [
    "DisparityEnvelope",
    "RectifiedPair",
    "StereoConfig",
    "StereoPoints",
    "compute_disparity",
    "dense_points",
    "disparity_envelope",
    "make_matcher",
    "rectify_pair",
    "triangulate",
]

_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}


@dataclass(frozen=True)
class StereoConfig:
    """Parameters of the dense matcher.

    Parameters
    ----------
    block_size : int
        SGBM matching window, odd, pixels. 7 rather than 5: on the default flight's pairs
        (true poses) it matches 1–4 % more of the overlap and cuts the blunders; 9 rather
        than 7, measured on eight pairs of the default flight, seed 2 (adjusted poses): more
        of the overlap matched on seven (up to +4.5 points; 11 adds more, but one of the
        pairs' RMSE rises by 7 %) and a lower co-registered RMSE on seven (4.87 → 4.57 m,
        5.04 → 4.59 m on the hardest; the eighth 1.90 → 1.97 m).
    p1_factor, p2_factor : float
        Smoothness penalties ``P1 = p1_factor · block_size²`` and ``P2 = p2_factor ·
        block_size²`` (OpenCV's recommended 8 and 32 for one channel).
    uniqueness_ratio : int
        Percent by which the best cost must beat the second best.
    speckle_window_px : int
        Largest connected region of consistent disparity that is removed as a speckle, pixels;
        0 disables the filter. Mismatches on steep crater walls come as coherent patches of a
        few hundred to a thousand pixels: 1500 removes them (on the worst pairs of the default
        scenario's seeds, true poses: RMSE 19.2 → 3.6 m, 13.3 → 3.0 m, 14.0 → 2.5 m) for under
        1 % of the matches.
    speckle_range_px : int
        Largest disparity step inside one connected region, pixels.
    disp12_max_diff_px : int
        Left–right consistency tolerance, pixels; <= 0 disables the check.
    pre_filter_cap : int
        Clip of the x-derivative prefilter (1..63).
    mode : {"sgbm", "3way", "hh", "hh4"}
        SGBM variant: 5-path single pass, its 3-way parallel form, full 8-path DP, 4-path DP.
    stretch_percentiles : tuple of float
        Low and high percentiles of each frame mapped to 0 and 255 for the matcher.
    sigma_disparity_px : float
        Disparity uncertainty σd given to every match, pixels.
    relief_margin_frac : float
        Half width of the expected ground height range around the altimeter's ground, as a
        fraction of the altimeter range, when :func:`rectify_pair` is not given a height range
        (0.15: ±336 m at the default 2.24 km, ±0.38 m on the 2.5 m lab rig).
    disparity_margin_px : float
        Extra disparity searched beyond the range the heights give, pixels, on each side.
    min_base_to_height : float
        Pairs with a smaller B/H are refused (the heights would be meaningless).
    """

    block_size: int = 9
    p1_factor: float = 8.0
    p2_factor: float = 32.0
    uniqueness_ratio: int = 10
    speckle_window_px: int = 1500
    speckle_range_px: int = 2
    disp12_max_diff_px: int = 1
    pre_filter_cap: int = 31
    mode: Literal["sgbm", "3way", "hh", "hh4"] = "sgbm"
    stretch_percentiles: tuple[float, float] = (0.5, 99.5)
    sigma_disparity_px: float = 0.3
    relief_margin_frac: float = 0.15
    disparity_margin_px: float = 4.0
    min_base_to_height: float = 0.05

    def __post_init__(self) -> None:
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise InputError(f"block_size must be odd and >= 1, got {self.block_size}")
        if not 0.0 < self.p1_factor < self.p2_factor:
            raise InputError(
                f"need 0 < p1_factor < p2_factor, got {self.p1_factor}, {self.p2_factor}"
            )
        if self.mode not in _MODES:
            raise InputError(f"mode must be one of {sorted(_MODES)}, got {self.mode!r}")
        lo, hi = self.stretch_percentiles
        if not 0.0 <= lo < hi <= 100.0:
            raise InputError(f"stretch_percentiles must satisfy 0 <= lo < hi <= 100, got {lo, hi}")
        check.positive("sigma_disparity_px", self.sigma_disparity_px)
        check.in_range(
            "relief_margin_frac", self.relief_margin_frac, 0, 1, low_open=True, high_open=True
        )
        if not 1 <= self.pre_filter_cap <= 63:
            raise InputError(f"pre_filter_cap must be in 1..63, got {self.pre_filter_cap}")
        if self.disparity_margin_px < 0.0:
            raise InputError(f"disparity_margin_px must be >= 0, got {self.disparity_margin_px}")


@dataclass(frozen=True)
class RectifiedPair:
    """A pair resampled into a common image plane, frame 2 on the +x side of frame 1.

    Rectified pixel ``(x, y)`` of frame 1 sees the point ``[(x - cx)/f, (y - cy)/f, 1] · Z`` of
    the rectified frame; its match in frame 2 is at ``(x - d, y)`` with ``d = f B / Z``.

    Attributes
    ----------
    left, right : ndarray of shape (rows, cols), uint8
        Rectified frames 1 and 2 as the matcher sees them.
    left_valid, right_valid : ndarray of shape (rows, cols), bool
        Where the rectified pixel comes from inside the original frame.
    left_intensity : ndarray of shape (rows, cols), float32
        Rectified frame 1 in the unit of full scale (DN / (2**bits - 1)).
    map_u, map_v : ndarray of shape (rows, cols), float32
        Pixel ``(u, v)`` of the original frame 1 each rectified pixel samples.
    f_px, cx, cy : float
        Focal length and principal point of both rectified cameras, pixels.
    baseline_m : float
        Distance between the two projection centres, metres.
    R_world_from_rect : ndarray of shape (3, 3)
        Orientation of the rectified frame 1 in the world.
    p_cam1_in_world : ndarray of shape (3,)
        Projection centre of frame 1, world metres.
    min_disparity, num_disparities : int
        The disparity search range ``[min, min + num)``, pixels (``num`` a multiple of 16).
    """

    left: NDArray[np.uint8]
    right: NDArray[np.uint8]
    left_valid: NDArray[np.bool_]
    right_valid: NDArray[np.bool_]
    left_intensity: NDArray[np.float32]
    map_u: NDArray[np.float32]
    map_v: NDArray[np.float32]
    f_px: float
    cx: float
    cy: float
    baseline_m: float
    R_world_from_rect: NDArray[np.float64]
    p_cam1_in_world: NDArray[np.float64]
    min_disparity: int
    num_disparities: int

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the rectified images."""
        rows, cols = self.left.shape
        return int(rows), int(cols)


@dataclass(frozen=True)
class StereoPoints:
    """Dense 3-D points from one pair.

    Attributes
    ----------
    points : ndarray of shape (N, 3), float64
        World coordinates (flight plane x, y; height z), metres.
    sigma_z : ndarray of shape (N,), float64
        One-sigma height uncertainty of each point, metres.
    uv1 : ndarray of shape (N, 2), float32
        Pixel ``(u, v)`` of each point in frame 1 (distorted, as in the raw image).
    intensity : ndarray of shape (N,), float32
        Frame 1's intensity at each point, in the unit of full scale.
    baseline_m, height_m, gsd_m : float
        Baseline, mean depth of the points and the rectified GSD at that depth (metres).
    correlation_m : float
        Ground size of the matching window (``block_size · gsd_m``): points closer than this
        share their disparity error (pass it to :func:`ilp.onboard.mapping.grid.grid_points`).
    info : dict of str to float
        Diagnostics: disparity range, fraction of the overlap matched, timings in seconds.
    """

    points: NDArray[np.float64]
    sigma_z: NDArray[np.float64]
    uv1: NDArray[np.float32]
    intensity: NDArray[np.float32]
    baseline_m: float
    height_m: float
    gsd_m: float
    correlation_m: float = 0.0
    info: dict[str, float] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.points.shape[0])


# ------------------------------------------------------------------------------ inputs


def _check_pose(name: str, pose: tuple[ArrayLike, ArrayLike]) -> tuple[NDArray, NDArray]:
    try:
        r_raw, p_raw = pose
        R = np.asarray(r_raw, dtype=np.float64)
        p = np.asarray(p_raw, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"{name} must be (R_world_from_cam, p_cam_in_world), got {pose!r}"
        ) from exc
    if R.shape != (3, 3) or p.shape != (3,):
        raise InputError(f"{name}: R must be 3×3 and p of length 3, got {R.shape} and {p.shape}")
    return (
        check.rotation(f"{name}: R_world_from_cam", R),
        check.finite_array(f"{name}: p_cam_in_world", p),
    )


def _check_frame(name: str, frame: Frame) -> None:
    if not isinstance(frame, Frame):
        raise InputError(f"{name} must be a Frame, got {type(frame).__name__}")
    img = frame.image
    cam = frame.camera
    if not isinstance(img, np.ndarray) or img.dtype != np.uint16 or img.ndim != 2:
        raise InputError(f"{name}: image must be a 2-D uint16 array")
    if img.shape != cam.shape:
        raise InputError(f"{name}: image shape {img.shape}, the camera is {cam.shape}")
    if not 1 <= frame.bits <= 16:
        raise InputError(f"{name}: bits={frame.bits}, expected 1..16")


# ------------------------------------------------------------------------------ rectification


def _quarter_turn(c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation about z by a multiple of 90° that takes the horizontal direction c to +x."""
    k = round(math.atan2(float(c[1]), float(c[0])) / (math.pi / 2.0))
    a = -k * math.pi / 2.0
    ca, sa = round(math.cos(a)), round(math.sin(a))
    return np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])


def _rect_points(cam: CameraModel, R_rect: NDArray, P: NDArray, uv: NDArray) -> NDArray:
    out = cv2.undistortPoints(
        uv.reshape(-1, 1, 2).astype(np.float64),
        cam.K,
        np.asarray(cam.distortion),
        R=R_rect,
        P=P,
    )
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


def _border(cam: CameraModel, n: int = 17) -> NDArray[np.float64]:
    u = np.linspace(-0.5, cam.width - 0.5, n)
    v = np.linspace(-0.5, cam.height - 0.5, n)
    return np.concatenate(
        [
            np.column_stack([u, np.full(n, -0.5)]),
            np.column_stack([u, np.full(n, cam.height - 0.5)]),
            np.column_stack([np.full(n, -0.5), v]),
            np.column_stack([np.full(n, cam.width - 0.5), v]),
        ]
    )


def rectify_pair(
    frame1: Frame,
    frame2: Frame,
    pose1: tuple[ArrayLike, ArrayLike],
    pose2: tuple[ArrayLike, ArrayLike],
    height_range_m: tuple[float, float] | None = None,
    config: StereoConfig | None = None,
) -> RectifiedPair:
    """Rectify two frames and choose the disparity search range.

    Parameters
    ----------
    frame1, frame2 : Frame
        The reference frame (its pixels are the points' pixels) and the matching frame.
    pose1, pose2 : tuple of (ndarray (3, 3), ndarray (3,))
        ``(R_world_from_cam, p_cam_in_world)`` of each frame.
    height_range_m : tuple of float, optional
        Lowest and highest ground height (world z, metres) expected in the overlap; by default
        the ground under frame 1's altimeter reading ± ``config.relief_margin_frac`` of the
        range.
    config : StereoConfig, optional
        Matcher parameters.

    Returns
    -------
    RectifiedPair

    Raises
    ------
    InputError
        Bad frames or poses, no height range (no altimeter reading and none given), a
        baseline too short for the height, or ground not below both cameras.
    """
    cfg = config or StereoConfig()
    _check_frame("frame1", frame1)
    _check_frame("frame2", frame2)
    Rw1, p1 = _check_pose("pose1", pose1)
    Rw2, p2 = _check_pose("pose2", pose2)
    cam1, cam2 = frame1.camera, frame2.camera
    if height_range_m is None:
        r = frame1.altimeter_range_m
        if r is None or not (math.isfinite(r) and r > 0.0):
            raise InputError("no height_range_m given and frame1 has no altimeter range")
        ground = float(p1[2]) - float(r)
        margin = cfg.relief_margin_frac * float(r)
        height_range_m = (ground - margin, ground + margin)
    z_lo, z_hi = (float(v) for v in height_range_m)
    if not (math.isfinite(z_lo) and math.isfinite(z_hi) and z_lo <= z_hi):
        raise InputError(f"height_range_m must be finite (low, high), got {height_range_m}")
    if z_hi >= min(p1[2], p2[2]):
        raise InputError(
            f"height_range_m {height_range_m} reaches the cameras (z {p1[2]:.1f}, {p2[2]:.1f})"
        )
    baseline = float(np.linalg.norm(p2 - p1))
    height = float(p1[2]) - 0.5 * (z_lo + z_hi)
    if baseline < cfg.min_base_to_height * height:
        raise InputError(
            f"baseline {baseline:.1f} m is below {cfg.min_base_to_height} × height {height:.1f} m"
        )

    # OpenCV's pair convention: X2 = R X1 + T.
    R_21 = Rw2.T @ Rw1
    T_21 = Rw2.T @ (p1 - p2)
    d1 = np.asarray(cam1.distortion)
    d2 = np.asarray(cam2.distortion)
    R1, R2, _, _, _, _, _ = cv2.stereoRectify(
        cam1.K, d1, cam2.K, d2, (cam1.width, cam1.height), R_21, T_21.reshape(3, 1), alpha=-1
    )
    # Turn both rectified frames about their common optical axis: frame 2 on +x of frame 1.
    c2_in_rect1 = R1 @ (Rw1.T @ (p2 - p1))
    turn = _quarter_turn(c2_in_rect1)
    R1 = turn @ R1
    R2 = turn @ R2
    R_world_from_rect = Rw1 @ R1.T

    f = float(math.sqrt(cam1.fx * cam1.fy))
    # Principal point and size: the rectified image covers the whole of frame 1.
    probe = np.array([[f, 0.0, 0.0], [0.0, f, 0.0], [0.0, 0.0, 1.0]])
    border = _rect_points(cam1, R1, probe, _border(cam1))
    if not np.all(np.isfinite(border)):
        raise InputError("frame 1's border does not rectify (pose or distortion too extreme)")
    lo = np.floor(border.min(axis=0))
    hi = np.ceil(border.max(axis=0))
    cols = int(hi[0] - lo[0]) + 1
    rows = int(hi[1] - lo[1]) + 1
    if cols > 2 * cam1.width or rows > 2 * cam1.height:
        raise InputError("frames are too oblique to rectify")
    cx, cy = float(-lo[0]), float(-lo[1])
    K_r = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    # Disparity range from the height range, over a coarse grid of rectified pixels.
    gx, gy = np.meshgrid(np.linspace(0, cols - 1, 9), np.linspace(0, rows - 1, 9))
    rays = np.stack([(gx.ravel() - cx) / f, (gy.ravel() - cy) / f, np.ones(gx.size)], axis=1)
    ray_z = (rays @ R_world_from_rect.T)[:, 2]
    if np.any(ray_z >= -1e-3):
        raise InputError("frame 1 looks above the horizon: not a nadir pair")
    depths = np.concatenate([(z - p1[2]) / ray_z for z in (z_lo, z_hi)])
    disp = f * baseline / depths
    d_min = math.floor(disp.min() - cfg.disparity_margin_px)
    d_max = math.ceil(disp.max() + cfg.disparity_margin_px)
    num = max(16, math.ceil((d_max - d_min) / 16.0) * 16)

    map1x, map1y = cv2.initUndistortRectifyMap(cam1.K, d1, R1, K_r, (cols, rows), cv2.CV_32FC1)
    map2x, map2y = cv2.initUndistortRectifyMap(cam2.K, d2, R2, K_r, (cols, rows), cv2.CV_32FC1)
    img1 = to_8bit(frame1.image, frame1.bits, cfg.stretch_percentiles)
    img2 = to_8bit(frame2.image, frame2.bits, cfg.stretch_percentiles)
    left = cv2.remap(img1, map1x, map1y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    right = cv2.remap(img2, map2x, map2y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    raw1 = frame1.image.astype(np.float32) * np.float32(1.0 / ((1 << frame1.bits) - 1))
    intensity = cv2.remap(raw1, map1x, map1y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def inside(mx: NDArray, my: NDArray, cam: CameraModel) -> NDArray[np.bool_]:
        return (mx >= -0.5) & (mx <= cam.width - 0.5) & (my >= -0.5) & (my <= cam.height - 0.5)

    return RectifiedPair(
        left=np.asarray(left, dtype=np.uint8),
        right=np.asarray(right, dtype=np.uint8),
        left_valid=inside(map1x, map1y, cam1),
        right_valid=inside(map2x, map2y, cam2),
        left_intensity=np.asarray(intensity, dtype=np.float32),
        map_u=np.asarray(map1x, dtype=np.float32),
        map_v=np.asarray(map1y, dtype=np.float32),
        f_px=f,
        cx=cx,
        cy=cy,
        baseline_m=baseline,
        R_world_from_rect=R_world_from_rect,
        p_cam1_in_world=p1.copy(),
        min_disparity=d_min,
        num_disparities=num,
    )


# ------------------------------------------------------------------------------ matching


def make_matcher(rect: RectifiedPair, config: StereoConfig | None = None) -> cv2.StereoSGBM:
    """The SGBM matcher for a rectified pair (search range still to be set by the caller)."""
    cfg = config or StereoConfig()
    bs = cfg.block_size
    return cv2.StereoSGBM.create(
        minDisparity=0,
        numDisparities=rect.num_disparities,
        blockSize=bs,
        P1=round(cfg.p1_factor * bs * bs),
        P2=round(cfg.p2_factor * bs * bs),
        disp12MaxDiff=cfg.disp12_max_diff_px,
        preFilterCap=cfg.pre_filter_cap,
        uniquenessRatio=cfg.uniqueness_ratio,
        speckleWindowSize=cfg.speckle_window_px,
        speckleRange=cfg.speckle_range_px,
        mode=_MODES[cfg.mode],
    )


@dataclass(frozen=True)
class DisparityEnvelope:
    """Per-cell bounds of the true disparity over the rectified frame 1 (see
    :func:`disparity_envelope`): ``low`` and ``high`` on a grid of ``cell_px`` pixels."""

    low: NDArray[np.float32]
    high: NDArray[np.float32]
    cell_px: int

    def at(
        self, rows: NDArray[np.integer], cols: NDArray[np.integer]
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """The bounds at rectified pixels (row, col), pixels of disparity."""
        r, c = rows // self.cell_px, cols // self.cell_px
        return self.low[r, c], self.high[r, c]


def disparity_envelope(
    rect: RectifiedPair,
    points_world: ArrayLike,
    margin_px: float = 4.0,
    cell_px: int = 32,
    radius_cells: int = 2,
    margin_frac: float = 0.5,
) -> DisparityEnvelope | None:
    """Where each pixel's true disparity can lie, from sparse 3-D points of the pair.

    The points (the tracked interest points, triangulated) are projected into the rectified
    frame 1 with their disparities; on a grid of ``cell_px`` cells the lowest and highest
    disparity within ``radius_cells`` cells, widened by ``margin_frac`` of that spread and
    ``margin_px``, bound the pixel's disparity. Cells with no point near keep the
    whole search range, and the envelope never leaves it.

    The envelope serves the edge test of :func:`compute_disparity`: near the edge of the
    overlap the search segment of the whole range leaves frame 2 over a band as wide as the
    range (a third of the overlap when the range spans a crater), but the local segment does
    so only where the ground's own match does.

    Returns ``None`` with no point inside the rectified frame.
    """
    x = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    q = (x - rect.p_cam1_in_world) @ rect.R_world_from_rect
    q = q[np.isfinite(q).all(axis=1) & (q[:, 2] > 0.0)]
    rows, cols = rect.shape
    u = rect.f_px * q[:, 0] / q[:, 2] + rect.cx
    v = rect.f_px * q[:, 1] / q[:, 2] + rect.cy
    d = rect.f_px * rect.baseline_m / q[:, 2]
    on = (u >= 0) & (u < cols) & (v >= 0) & (v < rows)
    if not on.any():
        return None
    d_lo = float(rect.min_disparity)
    d_hi = float(rect.min_disparity + rect.num_disparities - 1)
    gr, gc = -(-rows // cell_px), -(-cols // cell_px)
    cell_hi = np.full((gr, gc), -np.inf, np.float32)
    cell_lo = np.full((gr, gc), np.inf, np.float32)
    r = (v[on] // cell_px).astype(np.int64)
    c = (u[on] // cell_px).astype(np.int64)
    np.maximum.at(cell_hi, (r, c), d[on].astype(np.float32))
    np.minimum.at(cell_lo, (r, c), d[on].astype(np.float32))
    k = np.ones((2 * radius_cells + 1, 2 * radius_cells + 1), np.uint8)
    hi = np.asarray(
        cv2.dilate(cell_hi, k, borderType=cv2.BORDER_CONSTANT, borderValue=-np.inf), np.float32
    )
    lo = np.asarray(
        cv2.erode(cell_lo, k, borderType=cv2.BORDER_CONSTANT, borderValue=np.inf), np.float32
    )
    known = np.isfinite(hi)
    margin = np.zeros_like(hi)
    margin[known] = margin_frac * (hi[known] - lo[known])
    margin += np.float32(margin_px)
    hi = np.where(known, np.minimum(hi + margin, d_hi), d_hi).astype(np.float32)
    lo = np.where(known, np.maximum(lo - margin, d_lo), d_lo).astype(np.float32)
    return DisparityEnvelope(lo, hi, int(cell_px))


def compute_disparity(
    rect: RectifiedPair,
    config: StereoConfig | None = None,
    matcher: cv2.StereoMatcher | None = None,
    envelope: DisparityEnvelope | None = None,
) -> NDArray[np.float32]:
    """Dense disparity of frame 1's rectified pixels.

    The left image is cropped at the smallest disparity and both images are padded by the
    search width, so that OpenCV's matchers (which leave ``minDisparity + numDisparities``
    columns unmatched) cover the whole overlap.

    Parameters
    ----------
    rect : RectifiedPair
        The rectified pair.
    config : StereoConfig, optional
        Parameters of the default SGBM matcher.
    matcher : cv2.StereoMatcher, optional
        Another matcher (e.g. :class:`cv2.StereoBM`); its disparity range is set here.
    envelope : DisparityEnvelope, optional
        Per-pixel bounds of the true disparity (:func:`disparity_envelope`) for the edge
        test; by default the whole search range.

    Returns
    -------
    ndarray of shape (rows, cols), float32
        Disparity ``d`` (frame 1 x minus frame 2 x), pixels; NaN where unmatched.
    """
    m = matcher if matcher is not None else make_matcher(rect, config)
    rows, cols = rect.shape
    num = rect.num_disparities
    a = min(max(rect.min_disparity, 0), cols - 1)
    width = cols - a + num
    left = np.zeros((rows, width), np.uint8)
    right = np.zeros((rows, width), np.uint8)
    left[:, : cols - a] = rect.left[:, a:]
    right[:, num : num + cols - a] = rect.right[:, : cols - a]
    min_d = rect.min_disparity - a - num
    m.setMinDisparity(min_d)
    m.setNumDisparities(num)
    raw = m.compute(left, right)
    out = np.full((rows, cols), np.nan, np.float32)
    d16 = raw[:, : cols - a]
    good = d16 >= (min_d * 16)
    d = d16.astype(np.float32) * np.float32(1.0 / 16.0) + np.float32(a + num)
    d[~good] = np.nan
    out[:, a:] = d
    # Both pixels of a match must come from inside their frames, and so must the whole
    # segment where the true match can be (the search range, or the envelope the sparse
    # points give): where part of it falls outside frame 2 the true match may lie there,
    # and the matcher then finds a false one inside (the gross errors along the edge of the
    # overlap). Masks are shrunk by half the matching window for the same reason.
    half = max((config or StereoConfig()).block_size // 2, 1)
    kernel = np.ones((2 * half + 1, 2 * half + 1), np.uint8)
    left_ok = cv2.erode(rect.left_valid.astype(np.uint8), kernel).astype(bool)
    right_ok = cv2.erode(rect.right_valid.astype(np.uint8), kernel).astype(bool)
    out[~left_ok] = np.nan
    ys, xs = np.nonzero(np.isfinite(out))
    d = out[ys, xs]

    def seen(y: NDArray[np.intp], x: NDArray[np.intp], *shifts: Any) -> NDArray[np.bool_]:
        """Pixels (y, x) whose matches at these disparities all fall inside frame 2's mask."""
        ok = np.ones(x.size, bool)
        for shift in shifts:
            x2 = np.rint(x - shift).astype(np.int64)
            inside = (x2 >= 0) & (x2 < cols)
            ok &= inside
            ok[inside] &= right_ok[y[inside], x2[inside]]
        return ok

    found = seen(ys, xs, d)
    ok = found & seen(ys, xs, rect.min_disparity, rect.min_disparity + num - 1)
    if envelope is not None:
        # Matches the whole range does not clear (the band along the edge): their envelope.
        band = np.flatnonzero(found & ~ok)
        yb, xb, db = ys[band], xs[band], d[band]
        lo, hi = envelope.at(yb, xb)
        ok[band] = seen(yb, xb, lo, hi) & (db >= lo) & (db <= hi)
    out[ys[~ok], xs[~ok]] = np.nan
    return out


# ------------------------------------------------------------------------------ triangulation


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _triangulate_kernel(
    disparity: NDArray[np.float32],
    f: float,
    b: float,
    cx: float,
    cy: float,
    r_wr: NDArray[np.float64],
    p1: NDArray[np.float64],
    sd_map: NDArray[np.float32],
    map_u: NDArray[np.float32],
    map_v: NDArray[np.float32],
    left_intensity: NDArray[np.float32],
) -> tuple[
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float32],
    NDArray[np.float32],
    NDArray[np.float64],
]:
    """Points, σz, frame-1 pixels, intensities and rectified depths of the matched pixels,
    in row-major order (one pass; numpy's version made six 1-M-point temporaries)."""
    rows, cols = disparity.shape
    n = 0
    for y in range(rows):
        for x in range(cols):
            dv = disparity[y, x]
            if dv > 0.0 and np.isfinite(dv):
                n += 1
    points = np.empty((n, 3))
    sigma_z = np.empty(n)
    uv1 = np.empty((n, 2), np.float32)
    intensity = np.empty(n, np.float32)
    z_rect = np.empty(n)
    per_pixel = sd_map.shape[0] > 1
    k = 0
    for y in range(rows):
        ry = (y - cy) / f
        for x in range(cols):
            dv = disparity[y, x]
            if not (dv > 0.0 and np.isfinite(dv)):
                continue
            z = f * b / dv
            rx = (x - cx) / f
            wx = r_wr[0, 0] * rx + r_wr[0, 1] * ry + r_wr[0, 2]
            wy = r_wr[1, 0] * rx + r_wr[1, 1] * ry + r_wr[1, 2]
            wz = r_wr[2, 0] * rx + r_wr[2, 1] * ry + r_wr[2, 2]
            points[k, 0] = p1[0] + z * wx
            points[k, 1] = p1[1] + z * wy
            points[k, 2] = p1[2] + z * wz
            sd = sd_map[y, x] if per_pixel else sd_map[0, 0]
            # dZ/dd = -Z²/(f B); the point slides along frame 1's ray.
            sigma_z[k] = abs(wz) * z * z / (f * b) * sd
            uv1[k, 0] = map_u[y, x]
            uv1[k, 1] = map_v[y, x]
            intensity[k] = left_intensity[y, x]
            z_rect[k] = z
            k += 1
    return points, sigma_z, uv1, intensity, z_rect


def triangulate(
    rect: RectifiedPair,
    disparity: NDArray[np.float32],
    sigma_disparity_px: float | NDArray[np.floating] = 0.3,
    block_size: int = 1,
) -> StereoPoints:
    """World points and height uncertainties from a disparity map.

    Parameters
    ----------
    rect : RectifiedPair
        The pair the disparities belong to.
    disparity : ndarray of shape (rows, cols), float32
        Output of :func:`compute_disparity` (NaN where unmatched).
    sigma_disparity_px : float or ndarray of shape (rows, cols)
        Disparity uncertainty, pixels.
    block_size : int
        Matching window, pixels (sets :attr:`StereoPoints.correlation_m`).

    Returns
    -------
    StereoPoints
    """
    if disparity.shape != rect.shape:
        raise InputError(f"disparity shape {disparity.shape}, the pair is {rect.shape}")
    sd = np.asarray(sigma_disparity_px, dtype=np.float32)
    if sd.ndim == 2 and sd.shape != rect.shape:
        raise InputError(f"sigma_disparity_px shape {sd.shape}, the pair is {rect.shape}")
    if sd.ndim not in (0, 2):
        raise InputError("sigma_disparity_px must be a number or a (rows, cols) array")
    sd_map = sd if sd.ndim == 2 else np.full((1, 1), float(sd), np.float32)
    points, sigma_z, uv1, intensity, z_rect = _triangulate_kernel(
        np.ascontiguousarray(disparity, dtype=np.float32),
        float(rect.f_px),
        float(rect.baseline_m),
        float(rect.cx),
        float(rect.cy),
        np.ascontiguousarray(rect.R_world_from_rect, dtype=np.float64),
        np.ascontiguousarray(rect.p_cam1_in_world, dtype=np.float64),
        np.ascontiguousarray(sd_map, dtype=np.float32),
        rect.map_u,
        rect.map_v,
        rect.left_intensity,
    )
    f, b = rect.f_px, rect.baseline_m
    depth = float(np.mean(z_rect)) if z_rect.size else float("nan")
    return StereoPoints(
        points=points,
        sigma_z=sigma_z,
        uv1=uv1,
        intensity=intensity,
        baseline_m=b,
        height_m=depth,
        gsd_m=depth / f,
        correlation_m=block_size * depth / f,
    )


def dense_points(
    frame1: Frame,
    frame2: Frame,
    pose1: tuple[ArrayLike, ArrayLike],
    pose2: tuple[ArrayLike, ArrayLike],
    height_range_m: tuple[float, float] | None = None,
    config: StereoConfig | None = None,
    sparse_points_world: ArrayLike | None = None,
) -> StereoPoints:
    """Dense DEM points from two overlapping frames and their poses.

    Parameters
    ----------
    frame1, frame2 : Frame
        Reference frame and matching frame (uint16 images, ``bits`` significant bits).
    pose1, pose2 : tuple of (ndarray (3, 3), ndarray (3,))
        ``(R_world_from_cam, p_cam_in_world)`` of each frame, estimated or true.
    height_range_m : tuple of float, optional
        Expected ground heights (world z, metres); see :func:`rectify_pair`.
    config : StereoConfig, optional
        Matcher parameters.
    sparse_points_world : array_like of shape (N, 3), optional
        3-D points of the pair already known (the tracks, triangulated): they set the
        disparity envelope of the edge test (:func:`disparity_envelope`).

    Returns
    -------
    StereoPoints
        Points (N, 3) in the world, ``sigma_z`` (N,), pixel ``uv1`` (N, 2) in frame 1 and the
        ortho intensity (N,) of each. ``info`` holds the disparity range, ``matched_fraction``
        (matched share of frame 1's rectified pixels that frame 2 can see at the mean
        disparity) and step timings.

    Raises
    ------
    InputError
        See :func:`rectify_pair`.
    """
    import time

    cfg = config or StereoConfig()
    t0 = time.perf_counter()
    rect = rectify_pair(frame1, frame2, pose1, pose2, height_range_m, cfg)
    t1 = time.perf_counter()
    envelope = None
    if sparse_points_world is not None:
        envelope = disparity_envelope(rect, sparse_points_world, cfg.disparity_margin_px)
    disp = compute_disparity(rect, cfg, envelope=envelope)
    t2 = time.perf_counter()
    pts = triangulate(rect, disp, cfg.sigma_disparity_px, cfg.block_size)
    t3 = time.perf_counter()
    finite = np.isfinite(disp)
    d_mid = float(np.nanmedian(disp)) if finite.any() else float("nan")
    seen = rect.left_valid.copy()
    if math.isfinite(d_mid):
        seen[:, : max(math.ceil(d_mid), 0)] = False
    frac = float(np.count_nonzero(finite & seen)) / max(int(np.count_nonzero(seen)), 1)
    pts.info.update(
        min_disparity=float(rect.min_disparity),
        num_disparities=float(rect.num_disparities),
        median_disparity=d_mid,
        matched_fraction=frac,
        rectify_s=t1 - t0,
        match_s=t2 - t1,
        triangulate_s=t3 - t2,
    )
    return pts
