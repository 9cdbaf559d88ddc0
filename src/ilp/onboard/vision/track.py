"""Interest points tracked from frame N to frame N+1 (paper §3).

The chain per frame is::

    raw uint16 frame ──to_8bit──> uint8 image
        ├─ global shift from phase correlation of a downsampled pair (the flow seed)
        ├─ pyramidal Lucas–Kanade from the reference frame, seeded with that shift
        ├─ forward–backward check (track back, compare with the start point)
        ├─ RANSAC (USAC MAGSAC) fundamental matrix in undistorted normalised coordinates
        └─ top-up: Shi–Tomasi corners in grid buckets the surviving tracks leave empty

Pixels follow :mod:`ilp.camera`: ``(u, v) = (column, row)``, ``(0, 0)`` the centre of the
top-left pixel. Every array of points is ``(N, 2)`` float32 in that order.

:class:`Tracker` keeps persistent int64 track ids. When too few tracks survive a frame (a
dust-blurred, blanked or featureless frame, or a jump the seed could not explain) the step is
flagged ``lost``; a featureless frame is skipped so the next frame is tracked against the last
good one, and otherwise the tracker restarts with fresh ids on the first frame that has
corners, without restarting the run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ilp import _validate as check
from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.sensors import Frame

__all__ = [
    "FlowResult",
    "TrackStats",
    "TrackStep",
    "Tracker",
    "TrackerConfig",
    "detect",
    "to_8bit",
]

# The contrast stretch looks at every 4th pixel in each direction: 1/16 of a frame pins the
# percentiles to within one digital number on natural scenes and costs a tenth of a full pass.
_STRETCH_STRIDE = 4
# Detection and phase correlation run on an image of about this size (pyramid level / area
# downsampling): enough for corners at the scale the tracker's windows see, and 4× cheaper
# than full resolution at 1024 px.
_DETECT_SIZE_PX = 512
_PHASE_SIZE_PX = 256
# Shi–Tomasi structure tensor: 5×5 block with 3×3 Sobel derivatives.
_EIG_BLOCK = 5
_EIG_APERTURE = 3


# ---------------------------------------------------------------------- input checks


def _check_image(name: str, image: object, dtype: type[np.generic]) -> None:
    if not isinstance(image, np.ndarray):
        raise InputError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.dtype != dtype:
        raise InputError(f"{name} must be {np.dtype(dtype).name}, got dtype {image.dtype}")
    if image.ndim != 2 or min(image.shape) < 16:
        raise InputError(f"{name} must be a 2-D image of at least 16×16 px, got {image.shape}")


def _as_u8(name: str, image: object) -> NDArray[np.uint8]:
    _check_image(name, image, np.uint8)
    return np.asarray(image, np.uint8)


def _as_u16(name: str, image: object) -> NDArray[np.uint16]:
    _check_image(name, image, np.uint16)
    return np.asarray(image, np.uint16)


def _check_points(name: str, pts: ArrayLike | None) -> NDArray[np.float32]:
    """Pixel points (N, 2) as OpenCV takes them (float32); None or empty for none."""
    if pts is None:
        return np.zeros((0, 2), np.float32)
    arr = np.asarray(pts, dtype=np.float32)
    if arr.size == 0:
        return np.zeros((0, 2), np.float32)
    check.points(name, arr, 2)  # in float32: a value beyond its range is not finite
    return np.ascontiguousarray(arr)


# ---------------------------------------------------------------------- contrast stretch


def to_8bit(
    image: NDArray[np.uint16], bits: int, percentiles: tuple[float, float] = (0.5, 99.5)
) -> NDArray[np.uint8]:
    """Robust linear contrast stretch of a raw frame to 8 bits.

    The ``percentiles`` of a regular subsample (every 4th row and column) map to 0 and 255;
    values outside saturate. Percentiles are read from an exact integer histogram, so the
    result is deterministic and independent of thread count.

    Parameters
    ----------
    image : ndarray of shape (rows, cols), uint16
        Raw frame in digital numbers.
    bits : int
        Significant bits of the frame (1..16).
    percentiles : (float, float)
        Low and high percentiles, in percent, ``0 <= low < high <= 100``.

    Returns
    -------
    ndarray of shape (rows, cols), uint8
        The stretched image; all zeros for a flat (e.g. blanked) frame.

    Raises
    ------
    InputError
        On a non-uint16 or non-2-D image, bad ``bits`` or bad percentiles.
    """
    img = _as_u16("image", image)
    if isinstance(bits, bool) or not isinstance(bits, (int, np.integer)) or not 1 <= bits <= 16:
        raise InputError(f"bits must be an integer in 1..16, got {bits!r}")
    lo_pct, hi_pct = (float(p) for p in percentiles)
    if not 0.0 <= lo_pct < hi_pct <= 100.0:
        raise InputError(f"percentiles must satisfy 0 <= low < high <= 100, got {percentiles}")
    sub = img[::_STRETCH_STRIDE, ::_STRETCH_STRIDE]
    # Values above the stated depth would be a sensor fault; clip them into the histogram so
    # the stretch still works rather than failing on one hot pixel.
    top = (1 << int(bits)) - 1
    hist = np.bincount(np.minimum(sub.ravel(), top), minlength=top + 1)
    cdf = np.cumsum(hist)
    n = int(cdf[-1])
    lo = int(np.searchsorted(cdf, lo_pct / 100.0 * n, side="left"))
    hi = int(np.searchsorted(cdf, hi_pct / 100.0 * n, side="left"))
    if hi <= lo:
        return np.zeros(img.shape, np.uint8)
    # Saturating subtract, then scale with saturation: two passes at memory speed, where a
    # float conversion would cost four times as much.
    shifted = cv2.subtract(img, np.full_like(img, lo))
    out = cv2.convertScaleAbs(shifted, alpha=255.0 / (hi - lo))
    return np.asarray(out, dtype=np.uint8)


# ---------------------------------------------------------------------- detection


def _detect_level(shape: tuple[int, int]) -> int:
    """Pyramid level at which corners are detected: the image there is about 512 px."""
    return max(0, round(math.log2(max(shape) / _DETECT_SIZE_PX)))


def _downsample(image8: NDArray[np.uint8], level: int) -> NDArray[np.uint8]:
    out = image8
    for _ in range(level):
        out = np.asarray(cv2.pyrDown(out), np.uint8)
    return out


def detect(
    image8: NDArray[np.uint8],
    n_target: int,
    grid: tuple[int, int] = (8, 8),
    min_distance_px: float = 10.0,
    quality: float = 0.01,
    mask: NDArray[np.generic] | None = None,
    existing: ArrayLike | None = None,
    *,
    min_response: float = 0.0,
    border_px: int = 8,
    level: int | None = None,
) -> NDArray[np.float32]:
    """Shi–Tomasi corners spread over the image by grid buckets.

    Each of the ``rows × cols`` buckets gets a quota of ``ceil(n_target / buckets)`` points,
    minus the ``existing`` points it already holds; buckets already served are skipped. Within
    a bucket the strongest local maxima of the minimum eigenvalue of the structure tensor win,
    at least about ``min_distance_px`` apart from each other and from existing points.

    Parameters
    ----------
    image8 : ndarray of shape (rows, cols), uint8
        Image (e.g. from :func:`to_8bit`).
    n_target : int
        Wanted number of points over the whole image, existing ones included.
    grid : (int, int)
        Bucket grid (rows, cols).
    min_distance_px : float
        Minimum spacing of points, pixels (enforced as a square neighbourhood: points are
        local maxima in a ``(2 d + 1)``-px square).
    quality : float
        Relative threshold: a corner's response must reach ``quality`` times the strongest in
        the image (OpenCV's ``qualityLevel``).
    mask : ndarray of shape (rows, cols) or None
        Non-zero where corners may be placed.
    existing : array_like of shape (M, 2) or None
        Points already tracked, ``(u, v)`` px.
    min_response : float
        Absolute threshold on the minimum eigenvalue (OpenCV ``cornerMinEigenVal`` units for a
        5×5 block: squared intensity gradient with intensity in [0, 1]); rejects the
        weak corners of blurred or featureless frames that the relative threshold keeps.
    border_px : int
        Margin kept free of points at the image edge, pixels.
    level : int or None
        Pyramid level the corners are found at (0: full resolution); ``None`` picks the level
        at which the image is about 512 px. Positions are returned in full-resolution pixels.

    Returns
    -------
    ndarray of shape (N, 2), float32
        New points ``(u, v)`` px, ``N <= n_target``, ordered by bucket (row-major) and then by
        decreasing response.

    Raises
    ------
    InputError
        On a bad image, mask, grid or points.
    """
    img = _as_u8("image8", image8)
    g_rows, g_cols = (int(g) for g in grid)
    if g_rows < 1 or g_cols < 1:
        raise InputError(f"grid must be two positive integers, got {grid}")
    if int(n_target) < 0:
        raise InputError(f"n_target must be >= 0, got {n_target}")
    if not (math.isfinite(min_distance_px) and min_distance_px >= 1.0):
        raise InputError(f"min_distance_px must be >= 1, got {min_distance_px}")
    check.in_range("quality", quality, 0, 1, high_open=True)
    if mask is not None and (not isinstance(mask, np.ndarray) or mask.shape != img.shape):
        got = getattr(mask, "shape", type(mask).__name__)
        raise InputError(f"mask must be an array of the image's shape {img.shape}, got {got}")
    old = _check_points("existing", existing)
    rows, cols = img.shape
    n_buckets = g_rows * g_cols
    quota = math.ceil(int(n_target) / n_buckets) if n_target else 0
    if quota == 0:
        return np.zeros((0, 2), np.float32)

    # Existing points per bucket decide which buckets need any work at all.
    bucket_h = rows / g_rows
    bucket_w = cols / g_cols

    def bucket_of(u: NDArray[np.floating], v: NDArray[np.floating]) -> NDArray[np.int64]:
        br = np.clip((v / bucket_h).astype(np.int64), 0, g_rows - 1)
        bc = np.clip((u / bucket_w).astype(np.int64), 0, g_cols - 1)
        return br * g_cols + bc

    have = np.bincount(bucket_of(old[:, 0], old[:, 1]), minlength=n_buckets)
    want = np.maximum(quota - have, 0)
    if not want.any():
        return np.zeros((0, 2), np.float32)

    lvl = _detect_level(img.shape) if level is None else int(level)
    small = _downsample(img, lvl)
    scale = float(1 << lvl)
    s_rows, s_cols = small.shape
    resp = cv2.cornerMinEigenVal(small, _EIG_BLOCK, ksize=_EIG_APERTURE)
    radius = max(1, round(min_distance_px / scale))
    # Local maxima in a (2r+1)² square: two survivors are then more than r apart (Chebyshev),
    # without a greedy loop over candidates.
    peak = resp >= cv2.dilate(resp, np.ones((2 * radius + 1, 2 * radius + 1), np.uint8))
    rmax = float(resp.max())
    threshold = max(quality * rmax, float(min_response), float(np.finfo(np.float32).tiny))
    keep = peak & (resp >= threshold)
    b = max(0, math.ceil(border_px / scale))
    if b:
        keep[:b] = False
        keep[-b:] = False
        keep[:, :b] = False
        keep[:, -b:] = False
    forbidden = np.zeros((s_rows, s_cols), np.uint8)
    if old.shape[0]:
        # Rasterise the existing points and grow them by the spacing radius.
        iu = np.clip(np.rint((old[:, 0] - (scale - 1) / 2) / scale).astype(np.int64), 0, s_cols - 1)
        iv = np.clip(np.rint((old[:, 1] - (scale - 1) / 2) / scale).astype(np.int64), 0, s_rows - 1)
        forbidden[iv, iu] = 1
        grown = cv2.dilate(forbidden, np.ones((2 * radius + 1, 2 * radius + 1), np.uint8))
        forbidden = np.asarray(grown, np.uint8)
    if mask is not None:
        m = np.asarray(mask != 0, np.uint8)
        if lvl:
            m = np.asarray(cv2.resize(m, (s_cols, s_rows), interpolation=cv2.INTER_NEAREST))
        forbidden |= m == 0
    keep &= forbidden == 0
    vv, uu = np.nonzero(keep)
    # Full-resolution position of the centre of a level-L pixel.
    u = uu.astype(np.float64) * scale + (scale - 1) / 2
    v = vv.astype(np.float64) * scale + (scale - 1) / 2
    r = resp[vv, uu]
    bucket = bucket_of(u, v)
    # Sort by bucket, then by decreasing response, ties by raster order: deterministic.
    order = np.lexsort((np.arange(r.size), -r, bucket))
    bucket = bucket[order]
    starts = np.searchsorted(bucket, np.arange(n_buckets), side="left")
    rank = np.arange(bucket.size) - starts[bucket]
    chosen = order[rank < want[bucket]]
    return np.stack([u[chosen], v[chosen]], axis=-1).astype(np.float32)


# ---------------------------------------------------------------------- results


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of :class:`Tracker` (defaults for 512–1024 px frames, 70 % overlap).

    Parameters
    ----------
    n_target : int
        Tracks wanted per frame; new detections top up to this.
    grid : (int, int)
        Detection bucket grid (rows, cols).
    min_distance_px : float
        Minimum spacing of points, pixels.
    quality : float
        Relative Shi–Tomasi threshold (fraction of the strongest corner).
    min_response : float
        Absolute Shi–Tomasi threshold (see :func:`detect`); frames without corners above it
        are featureless.
    border_px : int
        Margin kept free of points (new and tracked), pixels.
    window_px : int
        Lucas–Kanade window side, pixels (odd).
    levels : int
        Lucas–Kanade pyramid levels above full resolution. The seed removes the global shift,
        so the pyramid only has to absorb parallax and rotation: ``window / 2 · 2^levels``
        (28 px with the defaults).
    lk_iterations : int
        Lucas–Kanade iterations per level.
    lk_epsilon_px : float
        Lucas–Kanade convergence step, pixels.
    min_eigenvalue : float
        OpenCV's ``minEigThreshold`` for both passes (eigenvalue of the window's gradient
        matrix divided by its area); in the backward pass it is evaluated on the new frame and
        rejects points whose neighbourhood there has lost its texture (blur, blanking).
    fb_threshold_px : float
        Forward–backward round-trip error above which a track is rejected, pixels.
    ransac_threshold_px : float
        Epipolar distance for RANSAC inliers, pixels (divided by the focal length to work in
        normalised coordinates).
    ransac_confidence : float
        RANSAC confidence.
    ransac_iterations : int
        RANSAC iteration cap.
    min_tracks : int
        Fewer surviving tracks than this make the step ``lost``; a frame with fewer corners
        than this is featureless and no restart happens on it.
    max_gap_frames : int
        Featureless frames in a row across which the tracker keeps the last good frame as its
        reference and tries to bridge to the next frame.
    min_phase_response : float
        Phase correlation peaks weaker than this are not trusted; the seed is then zero.
    stretch_percentiles : (float, float)
        Percentiles of :func:`to_8bit`.
    """

    n_target: int = 400
    grid: tuple[int, int] = (8, 8)
    min_distance_px: float = 10.0
    quality: float = 0.01
    min_response: float = 2e-3
    border_px: int = 10
    window_px: int = 15
    levels: int = 2
    lk_iterations: int = 20
    lk_epsilon_px: float = 0.01
    min_eigenvalue: float = 1e-3
    fb_threshold_px: float = 0.5
    ransac_threshold_px: float = 1.0
    ransac_confidence: float = 0.999
    ransac_iterations: int = 1000
    min_tracks: int = 30
    max_gap_frames: int = 1
    min_phase_response: float = 0.02
    stretch_percentiles: tuple[float, float] = (0.5, 99.5)

    def __post_init__(self) -> None:
        if self.n_target < 1 or self.min_tracks < 8:
            raise InputError(
                f"n_target must be >= 1 and min_tracks >= 8 (a fundamental matrix needs 8), "
                f"got {self.n_target} and {self.min_tracks}"
            )
        if self.window_px < 5 or self.window_px % 2 == 0:
            raise InputError(f"window_px must be odd and >= 5, got {self.window_px}")
        if not 0 <= self.levels <= 6:
            raise InputError(f"levels must be in 0..6, got {self.levels}")
        for name in ("fb_threshold_px", "ransac_threshold_px", "lk_epsilon_px"):
            check.positive(name, getattr(self, name))
        if self.max_gap_frames < 0:
            raise InputError(f"max_gap_frames must be >= 0, got {self.max_gap_frames}")


@dataclass(frozen=True)
class FlowResult:
    """Points of one frame followed into the next by :meth:`Tracker.track`.

    Attributes
    ----------
    points : ndarray of shape (N, 2), float32
        Positions in the next frame, ``(u, v)`` px (meaningless where ``flow_ok`` is False).
    flow_ok : ndarray of shape (N,), bool
        Lucas–Kanade converged both ways and the point stayed inside the image border.
    fb_ok : ndarray of shape (N,), bool
        ``flow_ok`` and the forward–backward error is within the threshold.
    inlier : ndarray of shape (N,), bool
        ``fb_ok`` and a RANSAC inlier: the final "tracked" mask.
    fb_error_px : ndarray of shape (N,), float32
        Forward–backward round-trip error, pixels (inf where the flow failed).
    fundamental : ndarray of shape (3, 3), float64, or None
        Fundamental matrix between undistorted normalised coordinates (``x1ᵀ F x0 = 0``), i.e.
        an essential matrix up to noise; ``None`` when RANSAC could not run.
    shift_px : ndarray of shape (2,), float64
        Global shift ``(du, dv)`` the flow was seeded with, pixels.
    phase_response : float
        Phase correlation peak strength (0..1); NaN when a prediction was given.
    """

    points: NDArray[np.float32]
    flow_ok: NDArray[np.bool_]
    fb_ok: NDArray[np.bool_]
    inlier: NDArray[np.bool_]
    fb_error_px: NDArray[np.float32]
    fundamental: NDArray[np.float64] | None
    shift_px: NDArray[np.float64]
    phase_response: float


@dataclass(frozen=True)
class TrackStats:
    """Counts of one :meth:`Tracker.step`.

    Attributes
    ----------
    candidates : int
        Tracks of the reference frame that were followed.
    tracked : int
        Tracks that survived into this frame.
    rejected_flow : int
        Lost by Lucas–Kanade (no convergence, no texture, or left the image).
    rejected_fb : int
        Rejected by the forward–backward check.
    rejected_ransac : int
        Rejected as RANSAC outliers.
    new : int
        New tracks detected on this frame.
    """

    candidates: int = 0
    tracked: int = 0
    rejected_flow: int = 0
    rejected_fb: int = 0
    rejected_ransac: int = 0
    new: int = 0


def _empty_pts() -> NDArray[np.float32]:
    return np.zeros((0, 2), np.float32)


def _empty_ids() -> NDArray[np.int64]:
    return np.zeros(0, np.int64)


@dataclass(frozen=True)
class TrackStep:
    """What :meth:`Tracker.step` reports for one frame.

    The first ``stats.tracked`` entries of ``ids`` / ``points`` are the tracks continued from
    the reference frame (their positions there are ``prev_points``); the rest are new.

    Attributes
    ----------
    index : int
        Frame index.
    t_s : float
        Frame time, seconds.
    ids : ndarray of shape (M,), int64
        Persistent ids of the tracks alive in this frame (unique, never reused).
    points : ndarray of shape (M, 2), float32
        Their positions in this frame, ``(u, v)`` px.
    ages : ndarray of shape (M,), int64
        Frames each track has been followed (0 for a new track).
    prev_points : ndarray of shape (K, 2), float32
        Positions of the ``K = stats.tracked`` continued tracks in the reference frame.
    reference_index : int or None
        Index of the frame the continued tracks come from (the previous frame, or an earlier
        one when featureless frames were bridged); ``None`` when nothing was continued.
    stats : TrackStats
        Counts.
    lost : bool
        Fewer than ``min_tracks`` tracks survived from the reference frame (or this frame is
        featureless): the caller must recover the pose by other means for this frame.
    restarted : bool
        The tracks start afresh on this frame (the first frame, or after a loss).
    fundamental : ndarray of shape (3, 3), float64, or None
        RANSAC model between the reference and this frame (see :class:`FlowResult`).
    shift_px : ndarray of shape (2,), float64
        Seed shift used, pixels.
    """

    index: int
    t_s: float
    ids: NDArray[np.int64] = field(default_factory=_empty_ids)
    points: NDArray[np.float32] = field(default_factory=_empty_pts)
    ages: NDArray[np.int64] = field(default_factory=_empty_ids)
    prev_points: NDArray[np.float32] = field(default_factory=_empty_pts)
    reference_index: int | None = None
    stats: TrackStats = field(default_factory=TrackStats)
    lost: bool = False
    restarted: bool = False
    fundamental: NDArray[np.float64] | None = None
    shift_px: NDArray[np.float64] = field(default_factory=lambda: np.zeros(2))


@dataclass
class _Reference:
    """The frame tracks are followed from."""

    index: int
    image8: NDArray[np.uint8]
    phase: NDArray[np.float32]
    ids: NDArray[np.int64]
    points: NDArray[np.float32]
    ages: NDArray[np.int64]


# ---------------------------------------------------------------------- tracker


class Tracker:
    """Frame-to-frame tracker of interest points with persistent ids.

    Parameters
    ----------
    camera : CameraModel
        The camera of every frame (used to undistort points for RANSAC).
    config : TrackerConfig or None
        Settings; defaults when ``None``.
    """

    def __init__(self, camera: CameraModel, config: TrackerConfig | None = None) -> None:
        if not isinstance(camera, CameraModel):
            raise InputError(f"camera must be a CameraModel, got {type(camera).__name__}")
        self.camera = camera
        self.config = config or TrackerConfig()
        self._ref: _Reference | None = None
        self._gap = 0
        self._next_id = 0
        cam = camera
        self._phase_factor = max(1, round(max(cam.width, cam.height) / _PHASE_SIZE_PX))
        p_rows = cam.height // self._phase_factor
        p_cols = cam.width // self._phase_factor
        self._phase_shape = (p_rows, p_cols)
        self._hann = np.asarray(cv2.createHanningWindow((p_cols, p_rows), cv2.CV_32F))
        c = self.config
        self._lk_criteria = (
            cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS,
            c.lk_iterations,
            c.lk_epsilon_px,
        )

    @property
    def reference_index(self) -> int | None:
        """Index of the frame the next :meth:`step` tracks from; ``None`` before a restart."""
        return None if self._ref is None else self._ref.index

    def reset(self) -> None:
        """Forget all tracks (ids keep counting up, so they are never reused)."""
        self._ref = None
        self._gap = 0

    def snapshot(self) -> tuple[object, int]:
        """The tracker's reference state, to :meth:`restore` after a step the caller rejects.

        A navigator that cannot localise a frame restores the state from before that frame,
        so the next frame is tracked from the last frame it could localise.
        """
        return (self._ref, self._gap)

    def restore(self, state: tuple[object, int]) -> None:
        """Go back to a state from :meth:`snapshot` (ids keep counting up)."""
        ref, gap = state
        if ref is not None and not isinstance(ref, _Reference):
            raise InputError(f"not a tracker snapshot: {type(ref).__name__}")
        self._ref = ref
        self._gap = int(gap)

    # ------------------------------------------------------------------ building blocks

    def _phase_image(self, image8: NDArray[np.uint8]) -> NDArray[np.float32]:
        p_rows, p_cols = self._phase_shape
        small = cv2.resize(image8, (p_cols, p_rows), interpolation=cv2.INTER_AREA)
        return np.asarray(small, np.float32)

    def _seed(
        self,
        phase_prev: NDArray[np.float32],
        phase_next: NDArray[np.float32],
        pts: NDArray[np.float32],
        prediction: NDArray[np.float64] | None,
    ) -> tuple[NDArray[np.float32], NDArray[np.float64], float]:
        """Predicted positions in the next frame, the global shift and the phase response."""
        if prediction is not None:
            h = prediction
            guess = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), h).reshape(-1, 2)
            centre = np.array([[[self.camera.cx, self.camera.cy]]])
            shift = cv2.perspectiveTransform(centre, h).reshape(2) - centre.reshape(2)
            return np.asarray(guess, np.float32), shift, math.nan
        (du, dv), response = cv2.phaseCorrelate(phase_prev, phase_next, self._hann)
        if not (response >= self.config.min_phase_response):
            du, dv = 0.0, 0.0
        shift = np.array([du, dv]) * self._phase_factor
        return pts + shift.astype(np.float32), shift, float(response)

    def _normalised(self, pts: NDArray[np.float32]) -> NDArray[np.float64]:
        cam = self.camera
        xy = np.empty((pts.shape[0], 2))
        xy[:, 0] = (pts[:, 0] - cam.cx) / cam.fx
        xy[:, 1] = (pts[:, 1] - cam.cy) / cam.fy
        return cam.undistort_normalised(xy)

    def _flow(
        self,
        prev8: NDArray[np.uint8],
        next8: NDArray[np.uint8],
        phase_prev: NDArray[np.float32],
        phase_next: NDArray[np.float32],
        pts_prev: NDArray[np.float32],
        prediction: NDArray[np.float64] | None,
    ) -> FlowResult:
        c = self.config
        n = pts_prev.shape[0]
        guess, shift, response = self._seed(phase_prev, phase_next, pts_prev, prediction)
        if n == 0:
            none = np.zeros(0, bool)
            return FlowResult(
                _empty_pts(), none, none, none, np.zeros(0, np.float32), None, shift, response
            )
        win = (c.window_px, c.window_px)
        fwd, st_f, _ = cv2.calcOpticalFlowPyrLK(
            prev8,
            next8,
            pts_prev.reshape(-1, 1, 2),
            guess.reshape(-1, 1, 2).copy(),
            winSize=win,
            maxLevel=c.levels,
            criteria=self._lk_criteria,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            minEigThreshold=c.min_eigenvalue,
        )
        fwd = np.asarray(fwd, np.float32).reshape(-1, 2)
        # The backward pass starts from the forward result moved back by the seed shift, not
        # from the start point itself, so a wrong forward match cannot pass by being pulled
        # back to where it began.
        back_guess = fwd - (guess - pts_prev)
        bwd, st_b, _ = cv2.calcOpticalFlowPyrLK(
            next8,
            prev8,
            fwd.reshape(-1, 1, 2),
            back_guess.reshape(-1, 1, 2).astype(np.float32),
            winSize=win,
            maxLevel=c.levels,
            criteria=self._lk_criteria,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            minEigThreshold=c.min_eigenvalue,
        )
        bwd = bwd.reshape(-1, 2)
        rows, cols = next8.shape
        b = c.border_px
        inside = (
            (fwd[:, 0] >= b)
            & (fwd[:, 0] <= cols - 1 - b)
            & (fwd[:, 1] >= b)
            & (fwd[:, 1] <= rows - 1 - b)
        )
        flow_ok = (st_f.ravel() == 1) & (st_b.ravel() == 1) & inside & np.all(np.isfinite(fwd), 1)
        fb_err = np.full(n, np.inf, np.float32)
        fb_err[flow_ok] = np.hypot(*(bwd[flow_ok] - pts_prev[flow_ok]).T)
        fb_ok = flow_ok & (fb_err <= c.fb_threshold_px)
        inlier = np.zeros(n, bool)
        fundamental = None
        idx = np.flatnonzero(fb_ok)
        if idx.size >= 8:
            x0 = self._normalised(pts_prev[idx])
            x1 = self._normalised(fwd[idx])
            good = np.all(np.isfinite(x0), 1) & np.all(np.isfinite(x1), 1)
            idx, x0, x1 = idx[good], x0[good], x1[good]
            if idx.size >= 8:
                f_px = math.sqrt(self.camera.fx * self.camera.fy)
                fmat, mask = cv2.findFundamentalMat(
                    x0,
                    x1,
                    cv2.USAC_MAGSAC,
                    c.ransac_threshold_px / f_px,
                    c.ransac_confidence,
                    c.ransac_iterations,
                )
                if fmat is not None and fmat.shape == (3, 3) and mask is not None:
                    fundamental = np.asarray(fmat, np.float64)
                    inlier[idx[mask.ravel() != 0]] = True
        return FlowResult(
            np.ascontiguousarray(fwd, np.float32),
            flow_ok,
            fb_ok,
            inlier,
            fb_err,
            fundamental,
            shift,
            response,
        )

    def _detect(
        self, image8: NDArray[np.uint8], existing: NDArray[np.float32] | None
    ) -> NDArray[np.float32]:
        c = self.config
        return detect(
            image8,
            c.n_target,
            c.grid,
            c.min_distance_px,
            c.quality,
            existing=existing,
            min_response=c.min_response,
            border_px=c.border_px,
        )

    # ------------------------------------------------------------------ public API

    def track(
        self,
        prev8: NDArray[np.uint8],
        next8: NDArray[np.uint8],
        pts_prev: ArrayLike,
        prediction: ArrayLike | None = None,
    ) -> FlowResult:
        """Follow points from one 8-bit image into the next (stateless).

        Parameters
        ----------
        prev8, next8 : ndarray of shape (rows, cols), uint8
            The two images, of the camera's shape.
        pts_prev : array_like of shape (N, 2)
            Points in ``prev8``, ``(u, v)`` px.
        prediction : array_like of shape (3, 3) or None
            Homography taking ``prev8`` pixels to predicted ``next8`` pixels (e.g. from a pose
            prediction); ``None`` seeds the flow with a phase-correlation shift.

        Returns
        -------
        FlowResult
        """
        a = _as_u8("prev8", prev8)
        b = _as_u8("next8", next8)
        if a.shape != self.camera.shape or b.shape != self.camera.shape:
            raise InputError(
                f"images must have the camera's shape {self.camera.shape}, got {a.shape} "
                f"and {b.shape}"
            )
        pts = _check_points("pts_prev", pts_prev)
        pred = None if prediction is None else check.finite_array("prediction", prediction, (3, 3))
        return self._flow(
            a,
            b,
            self._phase_image(a),
            self._phase_image(b),
            pts,
            pred,
        )

    def step(self, frame: Frame, prediction: ArrayLike | None = None) -> TrackStep:
        """Track the current tracks into ``frame``, manage ids and top up new points.

        Parameters
        ----------
        frame : Frame
            The new frame (uint16 image of the tracker's camera shape).
        prediction : array_like of shape (3, 3) or None
            Homography from the reference frame (:attr:`reference_index`) to this frame's
            pixels; ``None`` uses phase correlation.

        Returns
        -------
        TrackStep
        """
        if not isinstance(frame, Frame):
            raise InputError(f"frame must be a Frame, got {type(frame).__name__}")
        img = _as_u16("frame.image", frame.image)
        if img.shape != self.camera.shape:
            raise InputError(
                f"frame {frame.index}: image shape {img.shape}, the camera is {self.camera.shape}"
            )
        c = self.config
        image8 = to_8bit(img, frame.bits, c.stretch_percentiles)
        phase = self._phase_image(image8)
        pred = None if prediction is None else check.finite_array("prediction", prediction, (3, 3))
        ref = self._ref
        if ref is None:
            return self._restart(frame, image8, phase, lost=False)
        flow = self._flow(ref.image8, image8, ref.phase, phase, ref.points, pred)
        keep = flow.inlier
        n_kept = int(keep.sum())
        stats = TrackStats(
            candidates=int(ref.points.shape[0]),
            tracked=n_kept,
            rejected_flow=int((~flow.flow_ok).sum()),
            rejected_fb=int((flow.flow_ok & ~flow.fb_ok).sum()),
            rejected_ransac=int((flow.fb_ok & ~flow.inlier).sum()),
        )
        if n_kept < c.min_tracks:
            return self._on_loss(frame, image8, phase, stats, flow)
        ids = ref.ids[keep]
        pts = flow.points[keep]
        ages = ref.ages[keep] + 1
        new = self._detect(image8, pts)
        new_ids = self._new_ids(new.shape[0])
        all_ids = np.concatenate([ids, new_ids])
        all_pts = np.concatenate([pts, new])
        all_ages = np.concatenate([ages, np.zeros(new.shape[0], np.int64)])
        self._ref = _Reference(frame.index, image8, phase, all_ids, all_pts, all_ages)
        self._gap = 0
        return TrackStep(
            index=frame.index,
            t_s=frame.t_s,
            ids=all_ids,
            points=all_pts,
            ages=all_ages,
            prev_points=ref.points[keep],
            reference_index=ref.index,
            stats=TrackStats(**{**stats.__dict__, "new": int(new.shape[0])}),
            lost=False,
            restarted=False,
            fundamental=flow.fundamental,
            shift_px=flow.shift_px,
        )

    # ------------------------------------------------------------------ internals

    def _new_ids(self, n: int) -> NDArray[np.int64]:
        ids = np.arange(self._next_id, self._next_id + n, dtype=np.int64)
        self._next_id += n
        return ids

    def _restart(
        self,
        frame: Frame,
        image8: NDArray[np.uint8],
        phase: NDArray[np.float32],
        lost: bool,
        stats: TrackStats | None = None,
        flow: FlowResult | None = None,
        pts: NDArray[np.float32] | None = None,
    ) -> TrackStep:
        """Start fresh tracks on this frame if it has corners enough (``pts``: its corners)."""
        base = stats or TrackStats()
        shift = np.zeros(2) if flow is None else flow.shift_px
        fundamental = None if flow is None else flow.fundamental
        if pts is None:
            pts = self._detect(image8, None)
        if pts.shape[0] < self.config.min_tracks:
            # Featureless: nothing to start from; the reference (if any) is kept by the caller.
            self._ref = None
            return TrackStep(
                frame.index,
                frame.t_s,
                stats=base,
                lost=True,
                fundamental=fundamental,
                shift_px=shift,
            )
        ids = self._new_ids(pts.shape[0])
        ages = np.zeros(pts.shape[0], np.int64)
        self._ref = _Reference(frame.index, image8, phase, ids, pts, ages)
        self._gap = 0
        return TrackStep(
            index=frame.index,
            t_s=frame.t_s,
            ids=ids,
            points=pts,
            ages=ages,
            stats=TrackStats(**{**base.__dict__, "tracked": 0, "new": int(pts.shape[0])}),
            lost=lost,
            restarted=True,
            fundamental=fundamental,
            shift_px=shift,
        )

    def _on_loss(
        self,
        frame: Frame,
        image8: NDArray[np.uint8],
        phase: NDArray[np.float32],
        stats: TrackStats,
        flow: FlowResult,
    ) -> TrackStep:
        ref = self._ref
        stats = TrackStats(**{**stats.__dict__, "tracked": 0})
        candidates = self._detect(image8, None)
        if candidates.shape[0] >= self.config.min_tracks:
            # A textured frame that could not be tied to the reference: start over on it.
            return self._restart(frame, image8, phase, True, stats, flow, candidates)
        if ref is not None and self._gap < self.config.max_gap_frames:
            # A featureless frame (blank, dust-blurred): keep the last good frame so the next
            # frame can be tracked across the gap.
            self._gap += 1
        else:
            self._ref = None
            self._gap = 0
        return TrackStep(
            frame.index,
            frame.t_s,
            stats=stats,
            lost=True,
            fundamental=flow.fundamental,
            shift_px=flow.shift_px,
        )
