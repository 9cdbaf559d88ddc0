"""Synthetic images of calibration boards rendered with a known camera (the truth of
tests/test_calibration.py and benchmarks/bench_calibration.py).

Each output pixel is inverse-mapped: its ``s × s`` sub-pixel samples are undistorted through the
true camera (:meth:`ilp.camera.CameraModel.rays`, Newton on the Brown–Conrady polynomial, once
per camera), their rays intersected with the board plane at the view's pose, and the board's
pattern sampled there (a chessboard exactly, a ChArUco board from OpenCV's own image of it,
bilinearly); the samples' mean is the pixel (box anti-aliasing). Then a Gaussian blur (the
optics) and Gaussian noise in DN. The board's corners projected forward through the same
camera are the truth the detections are checked against.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp.calibration import BoardSpec
from ilp.camera import CameraModel

__all__ = [
    "TRUE_CAMERA",
    "BoardView",
    "random_poses",
    "render_board",
    "render_views",
]

# A 640 × 480 camera with realistic barrel distortion and a decentred principal point.
TRUE_CAMERA = CameraModel(
    width=640,
    height=480,
    fx=530.0,
    fy=527.5,
    cx=324.6,
    cy=236.3,
    distortion=(-0.21, 0.07, 6e-4, -4e-4, -0.012),
    name="synthetic",
)

_BLACK = 30.0
_WHITE = 225.0
_BACKGROUND = 110.0
_MARGIN_SQUARES = 1.0  # white border around the pattern, in squares


@dataclass(frozen=True)
class BoardView:
    """One rendered view: the image and its truth.

    Parameters
    ----------
    image : ndarray of uint8, shape (height, width)
    rotation : ndarray of shape (3, 3)
        Board frame to camera frame.
    translation : ndarray of shape (3,)
        The board's origin in the camera frame, metres.
    corners : ndarray of shape (N, 2)
        The board's corners (``BoardSpec.object_points`` order) projected through the camera.
    """

    image: NDArray[np.uint8]
    rotation: NDArray[np.float64]
    translation: NDArray[np.float64]
    corners: NDArray[np.float64]


def _extent(board: BoardSpec) -> tuple[float, float, float, float]:
    """The board's printed area (pattern plus white border) in its frame: x0, y0, x1, y1."""
    s = board.square_m
    m = _MARGIN_SQUARES * s
    if board.kind == "chessboard":
        # Inner corners at 0..cols-1 squares; the squares run one further on each side.
        return -s - m, -s - m, board.cols * s + m, board.rows * s + m
    return -m, -m, board.cols * s + m, board.rows * s + m


def _rotation(axis: NDArray[np.float64], angle: float) -> NDArray[np.float64]:
    rot, _ = cv2.Rodrigues((axis / np.linalg.norm(axis) * angle).reshape(3, 1))
    return np.asarray(rot, dtype=np.float64)


def random_poses(
    board: BoardSpec,
    count: int,
    seed: int,
    camera: CameraModel = TRUE_CAMERA,
    max_tilt_deg: float = 40.0,
    fill: tuple[float, float] = (0.3, 0.8),
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Board poses that keep the whole printed board in the frame.

    Each pose tilts the board up to ``max_tilt_deg`` about a random in-plane axis, turns it
    up to ±30° about the optical axis, and sets its distance so that its printed width spans a
    fraction in ``fill`` of the image width, its centre anywhere the board still fits (5 px
    from the edges). A pose is kept when the printed board's image, foreshortened, still spans
    a fraction in ``fill`` of the image's width or height.

    Returns
    -------
    list of (R, t)
        Board-to-camera rotations and translations (metres).
    """
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = _extent(board)
    outline = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=np.float64)
    # Densify the outline: distortion bends its edges.
    edges = np.concatenate(
        [
            outline[i] + np.linspace(0, 1, 20)[:, None] * (outline[(i + 1) % 4] - outline[i])
            for i in range(4)
        ]
    )
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    width_m = x1 - x0
    poses: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
    while len(poses) < count:
        tilt = math.radians(rng.uniform(0.3, 1.0) * max_tilt_deg)
        phi = rng.uniform(0.0, 2.0 * math.pi)
        spin = math.radians(rng.uniform(-30.0, 30.0))
        rot = _rotation(np.array([math.cos(phi), math.sin(phi), 0.0]), tilt) @ _rotation(
            np.array([0.0, 0.0, 1.0]), spin
        )
        frac = rng.uniform(*fill)
        dist = camera.fx * width_m / (frac * camera.width)
        target = np.array(
            [rng.uniform(-0.35, 0.35) * camera.width, rng.uniform(-0.35, 0.35) * camera.height]
        )
        direction = np.array([target[0] / camera.fx, target[1] / camera.fy, 1.0])
        t = direction / np.linalg.norm(direction) * dist - rot @ centre
        pts = edges @ rot.T + t
        if np.any(pts[:, 2] <= 0.05):
            continue
        uv = camera.project(pts)
        inside = (uv[:, 0] >= 5) & (uv[:, 0] <= camera.width - 6)
        inside &= (uv[:, 1] >= 5) & (uv[:, 1] <= camera.height - 6)
        if not np.all(np.isfinite(uv)) or not inside.all():
            continue
        span = max(np.ptp(uv[:, 0]) / camera.width, np.ptp(uv[:, 1]) / camera.height)
        if not fill[0] <= span <= fill[1]:
            continue  # foreshortened below, or grown above, the wanted fill
        poses.append((rot, t))
    return poses


@functools.lru_cache(maxsize=2)
def _sample_rays(camera: CameraModel, s: int) -> NDArray[np.float64]:
    """Rays of an s × s grid of samples in every pixel, shape (height * s, width * s, 3)."""
    offsets = (np.arange(s) + 0.5) / s - 0.5
    us = (np.arange(camera.width)[:, None] + offsets[None, :]).ravel()
    vs = (np.arange(camera.height)[:, None] + offsets[None, :]).ravel()
    vv, uu = np.meshgrid(vs, us, indexing="ij")
    rays = camera.rays(np.stack([uu.ravel(), vv.ravel()], axis=-1))
    out = rays.reshape(vs.size, us.size, 3)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=2)
def _charuco_texture(board: BoardSpec, px_per_square: int) -> NDArray[np.float32]:
    """OpenCV's image of a ChArUco board at ``px_per_square``, in the renderer's DN."""
    size = (board.cols * px_per_square, board.rows * px_per_square)
    img = board.charuco_board().generateImage(size, marginSize=0, borderBits=1)
    tex = np.asarray(img, dtype=np.float32) / 255.0
    return (_BLACK + (_WHITE - _BLACK) * tex).astype(np.float32)


def _pattern(
    board: BoardSpec, xb: NDArray[np.float64], yb: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The board's radiance (DN) at board-frame points, background off the board."""
    x0, y0, x1, y1 = _extent(board)
    s = board.square_m
    out = np.full(xb.shape, _BACKGROUND)
    on_print = (xb >= x0) & (xb <= x1) & (yb >= y0) & (yb <= y1)
    out[on_print] = _WHITE
    if board.kind == "chessboard":
        i = np.floor(xb / s)
        j = np.floor(yb / s)
        in_pattern = (i >= -1) & (i <= board.cols - 1) & (j >= -1) & (j <= board.rows - 1)
        black = in_pattern & ((i + j) % 2 == 0)
        out[black] = _BLACK
        return out
    px = 64
    tex = _charuco_texture(board, px)
    in_pattern = (xb >= 0) & (xb <= board.cols * s) & (yb >= 0) & (yb <= board.rows * s)
    # Texture pixel (c, r) covers board [c, c+1) × [r, r+1) / px squares: its centre is c + 0.5.
    mx = (xb / s * px - 0.5).astype(np.float32)
    my = (yb / s * px - 0.5).astype(np.float32)
    sampled = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    out[in_pattern] = sampled[in_pattern]
    return out


def render_board(
    board: BoardSpec,
    rotation: NDArray[np.float64],
    translation: NDArray[np.float64],
    camera: CameraModel = TRUE_CAMERA,
    *,
    supersample: int = 3,
    blur_sigma_px: float = 0.7,
    noise_dn: float = 2.0,
    seed: int = 0,
) -> BoardView:
    """Render one view of a board through ``camera`` (see the module's description).

    Parameters
    ----------
    board : BoardSpec
        Chessboard or ChArUco.
    rotation, translation : ndarray
        Board-to-camera pose (``X_cam = R X_board + t``), metres.
    camera : CameraModel
        The true camera, distortion included.
    supersample : int
        Samples per pixel along each axis.
    blur_sigma_px : float
        Gaussian blur σ, pixels (0: none).
    noise_dn : float
        Gaussian noise σ, DN of 8 bits.
    seed : int
        Noise seed.

    Returns
    -------
    BoardView
    """
    rays = _sample_rays(camera, supersample)
    normal = rotation[:, 2]
    along = rays @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = float(normal @ translation) / along
    hit = rays * depth[..., None] - translation
    board_xyz = hit @ rotation  # R^T (p - t), row-wise
    radiance = _pattern(board, board_xyz[..., 0], board_xyz[..., 1])
    radiance[~(depth > 0)] = _BACKGROUND
    h, w = camera.height, camera.width
    s = supersample
    image = radiance.reshape(h, s, w, s).mean(axis=(1, 3))
    if blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_sigma_px)
    rng = np.random.default_rng(seed)
    image = image + rng.normal(0.0, noise_dn, image.shape)
    out = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    corners_cam = board.object_points().astype(np.float64) @ rotation.T + translation
    return BoardView(out, rotation, translation, camera.project(corners_cam))


def render_views(
    board: BoardSpec, count: int, seed: int, camera: CameraModel = TRUE_CAMERA
) -> list[BoardView]:
    """``count`` views of the board from :func:`random_poses`, each with its own noise."""
    poses = random_poses(board, count, seed, camera)
    return [
        render_board(board, r, t, camera, seed=seed * 1000 + i) for i, (r, t) in enumerate(poses)
    ]
