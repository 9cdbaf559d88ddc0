"""Camera calibration from images of a planar board: a chessboard or a ChArUco board.

A board is given as text (the ``--board`` of ``ilp camera calibrate``)::

    chessboard:COLSxROWS:SQUARE_M
    charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT

For a chessboard ``COLSxROWS`` counts the *inner corners* (OpenCV's ``patternSize``, ROS's
``--size``: a board of 10 × 7 squares is ``9x6``); for a ChArUco board it counts the *squares*
(OpenCV's ``CharucoBoard`` size). ``SQUARE_M`` and ``MARKER_M`` are the side of a square and of
a marker in metres, ``DICT`` an OpenCV ArUco dictionary (``DICT_4X4_50``, ``5X5_100``, ...).
ChArUco boards use OpenCV's current pattern (4.6 and later; ``setLegacyPattern`` is not set).

Each image is searched for the board: a chessboard by ``cv2.findChessboardCorners`` refined
by ``cv2.cornerSubPix``, a ChArUco board by ``cv2.aruco.CharucoDetector`` (at least
:data:`MIN_CHARUCO_CORNERS` corners, not on one line). The views where it is found are fed to
``cv2.calibrateCameraExtended`` with OpenCV's default model, the five coefficients
``(k1, k2, p1, p2, k3)`` of :class:`ilp.camera.CameraModel`; every view's RMS reprojection
error is recomputed from its pose with ``cv2.projectPoints``. The result is a
:class:`Calibration`: the :class:`~ilp.camera.CameraModel`, the overall and per-image RMS and
the images in which no board was found, written by :func:`write_calibration` as a ROS
``camera_info`` or an OpenCV YAML file that :func:`ilp.camera.read_camera_yaml` reads.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from ilp.camera import CameraModel, write_opencv_yaml, write_ros_camera_info
from ilp.errors import InputError

__all__ = [
    "MIN_CHARUCO_CORNERS",
    "BoardSpec",
    "Calibration",
    "CalibrationError",
    "Detection",
    "ViewError",
    "calibrate",
    "calibrate_files",
    "detect_board",
    "parse_board",
    "read_board_image",
    "write_calibration",
]

MIN_CHARUCO_CORNERS = 6
"""The fewest ChArUco corners a view must show to be used."""

_SIZE = re.compile(r"^\s*(\d+)\s*[xX×]\s*(\d+)\s*$")
_CHESS_SYNTAX = "chessboard:COLSxROWS:SQUARE_M"
_CHARUCO_SYNTAX = "charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT"
# calibrateCamera's Levenberg–Marquardt: far more iterations and a smaller step than OpenCV's
# default (30, DBL_EPSILON), so a calibration is converged, not stopped.
_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-4)


class CalibrationError(InputError):
    """A calibration that cannot be made: too few views with a board, images of two sizes."""


@dataclass(frozen=True)
class BoardSpec:
    """A planar calibration board.

    Parameters
    ----------
    kind : {"chessboard", "charuco"}
        The pattern.
    cols, rows : int
        Inner corners across and down (chessboard) or squares across and down (ChArUco).
    square_m : float
        Side of a square, metres.
    marker_m : float or None
        Side of an ArUco marker, metres (ChArUco only).
    dictionary : str or None
        The OpenCV ArUco dictionary, e.g. ``"DICT_4X4_50"`` (ChArUco only).
    """

    kind: Literal["chessboard", "charuco"]
    cols: int
    rows: int
    square_m: float
    marker_m: float | None = None
    dictionary: str | None = None

    def object_points(self) -> NDArray[np.float32]:
        """Every corner of the board in its own frame (z = 0), metres, shape (N, 3).

        Row-major order: the chessboard's as ``findChessboardCorners`` returns them, the
        ChArUco board's by corner id.
        """
        if self.kind == "charuco":
            return np.asarray(self.charuco_board().getChessboardCorners(), dtype=np.float32)
        grid = np.mgrid[0 : self.cols, 0 : self.rows].T.reshape(-1, 2)
        pts = np.zeros((grid.shape[0], 3), dtype=np.float32)
        pts[:, :2] = grid * self.square_m
        return pts

    def charuco_board(self) -> Any:
        """The ``cv2.aruco.CharucoBoard`` of a ChArUco spec.

        Raises
        ------
        InputError
            If the spec is a chessboard.
        """
        if self.kind != "charuco" or self.marker_m is None or self.dictionary is None:
            raise InputError(f"a {self.kind} board has no ChArUco board")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.cols, self.rows), self.square_m, self.marker_m, dictionary
        )

    @property
    def text(self) -> str:
        """The spec as ``--board`` text."""
        base = f"{self.kind}:{self.cols}x{self.rows}:{self.square_m:g}"
        if self.kind == "charuco":
            return f"{base}:{self.marker_m:g}:{self.dictionary}"
        return base


def _length(spec: str, field: str, value: str) -> float:
    try:
        out = float(value)
    except ValueError:
        out = float("nan")
    if not (np.isfinite(out) and out > 0.0):
        raise InputError(
            f"board {spec!r}: field {field} must be a positive length in metres, got {value!r}"
        )
    return out


def parse_board(spec: str) -> BoardSpec:
    """Parse ``chessboard:COLSxROWS:SQUARE_M`` or ``charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT``.

    Parameters
    ----------
    spec : str
        The board text (see the module's description for what each field means).

    Returns
    -------
    BoardSpec

    Raises
    ------
    InputError
        If the spec is malformed; the message names the field (``KIND``, ``COLSxROWS``,
        ``SQUARE_M``, ``MARKER_M`` or ``DICT``) and shows the value.
    """
    parts = spec.strip().split(":")
    kind = parts[0].strip().lower()
    if kind not in ("chessboard", "charuco"):
        raise InputError(
            f"board {spec!r}: field KIND must be 'chessboard' or 'charuco', got {parts[0]!r} "
            f"(use {_CHESS_SYNTAX} or {_CHARUCO_SYNTAX})"
        )
    syntax = _CHESS_SYNTAX if kind == "chessboard" else _CHARUCO_SYNTAX
    expected = 3 if kind == "chessboard" else 5
    if len(parts) != expected:
        raise InputError(
            f"board {spec!r}: a {kind} has {expected} fields ({syntax}), got {len(parts)}"
        )
    size = _SIZE.match(parts[1])
    # Chessboard: inner corners, at least 2 × 2 (then no orientation). ChArUco: squares; one
    # inner corner needs 2 × 2 squares, a calibration needs more (MIN_CHARUCO_CORNERS).
    least = 2 if kind == "chessboard" else 3
    if size is None or min(int(size.group(1)), int(size.group(2))) < least:
        what = "inner corners" if kind == "chessboard" else "squares"
        raise InputError(
            f"board {spec!r}: field COLSxROWS must be two whole numbers of {what}, each at "
            f"least {least}, like 9x6, got {parts[1]!r}"
        )
    cols, rows = int(size.group(1)), int(size.group(2))
    square = _length(spec, "SQUARE_M", parts[2])
    if kind == "chessboard":
        return BoardSpec("chessboard", cols, rows, square)
    marker = _length(spec, "MARKER_M", parts[3])
    if marker >= square:
        raise InputError(
            f"board {spec!r}: field MARKER_M ({marker:g} m) must be smaller than SQUARE_M "
            f"({square:g} m)"
        )
    name = parts[4].strip().upper()
    if not name.startswith("DICT_"):
        name = "DICT_" + name
    if not isinstance(getattr(cv2.aruco, name, None), int):
        known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and n.upper() == n)
        raise InputError(
            f"board {spec!r}: field DICT must be an OpenCV ArUco dictionary "
            f"({', '.join(known)}), got {parts[4]!r}"
        )
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    markers = (cols * rows) // 2
    available = int(dictionary.bytesList.shape[0])
    if available < markers:
        raise InputError(
            f"board {spec!r}: field DICT {name} has {available} markers, the board needs {markers}"
        )
    return BoardSpec("charuco", cols, rows, square, marker, name)


def read_board_image(path: str | Path) -> NDArray[np.uint8]:
    """Read a calibration image as 8-bit grey (a colour image is converted).

    Parameters
    ----------
    path : str or Path
        Any image file OpenCV reads (PNG, JPEG, TIFF, ...).

    Returns
    -------
    ndarray of uint8, shape (rows, cols)

    Raises
    ------
    InputError
        If the file does not exist or is not an image OpenCV can read; the message names it.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"image {path}: no such file")
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None or image.size == 0:
        raise InputError(f"image {path}: cannot be read as an image")
    return np.asarray(image, dtype=np.uint8)


@dataclass(frozen=True)
class Detection:
    """The board found in one image.

    Parameters
    ----------
    image_points : ndarray of float32, shape (N, 2)
        The corners in the image, pixels (OpenCV's convention: ``(0, 0)`` is the centre of the
        top-left pixel).
    object_points : ndarray of float32, shape (N, 3)
        The same corners on the board, metres (z = 0).
    """

    image_points: NDArray[np.float32]
    object_points: NDArray[np.float32]


def _subpix_window(corners: NDArray[np.float32], cols: int) -> int:
    """Half-size of cornerSubPix's window: under half the smallest corner spacing, 2..11 px."""
    grid = corners.reshape(-1, cols, 2)
    along = np.linalg.norm(np.diff(grid, axis=1), axis=-1)
    down = np.linalg.norm(np.diff(grid, axis=0), axis=-1)
    spacing = min(float(along.min()), float(down.min()))
    return int(np.clip(np.floor(0.4 * spacing), 2, 11))


def _refine_charuco(
    grey: NDArray[np.uint8], corners: NDArray[np.float32], board: BoardSpec
) -> NDArray[np.float32]:
    """ChArUco corners refined by cornerSubPix in a window inside the markers' white margin.

    A window reaching a marker's black border pulls the corner towards it (biases of up to a
    pixel on 20-30 px squares with OpenCV's own refinement); the margin around each marker is
    ``(SQUARE_M - MARKER_M) / 2``, a fraction of the smallest corner spacing in the image.
    """
    pts = corners.reshape(-1, 2).astype(np.float64)
    gaps = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    np.fill_diagonal(gaps, np.inf)
    spacing = float(np.min(gaps))
    margin = 0.5 * (board.square_m - (board.marker_m or 0.0)) / board.square_m * spacing
    half = int(np.clip(np.floor(0.9 * margin), 2, 11))
    refined = cv2.cornerSubPix(
        grey, corners.reshape(-1, 1, 2).copy(), (half, half), (-1, -1), _SUBPIX_CRITERIA
    )
    return np.asarray(refined, dtype=np.float32).reshape(-1, 2)


def detect_board(image: NDArray[Any], board: BoardSpec) -> Detection | None:
    """Find the board in an image.

    Parameters
    ----------
    image : ndarray of uint8, shape (rows, cols)
        A grey image.
    board : BoardSpec
        The board to look for.

    Returns
    -------
    Detection or None
        The corners found, or None when the board is not in the image (for a ChArUco board:
        fewer than :data:`MIN_CHARUCO_CORNERS` corners, or all on one line).
    """
    grey = np.ascontiguousarray(image, dtype=np.uint8)
    if board.kind == "chessboard":
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
        found, corners = cv2.findChessboardCorners(grey, (board.cols, board.rows), flags=flags)
        if not found or corners is None:
            return None
        corners = np.asarray(corners, dtype=np.float32).reshape(-1, 1, 2)
        half = _subpix_window(corners, board.cols)
        refined = cv2.cornerSubPix(grey, corners, (half, half), (-1, -1), _SUBPIX_CRITERIA)
        return Detection(
            np.asarray(refined, dtype=np.float32).reshape(-1, 2), board.object_points()
        )
    detector = cv2.aruco.CharucoDetector(board.charuco_board())
    corners, ids, _, _ = detector.detectBoard(grey)
    if corners is None or ids is None or len(ids) < MIN_CHARUCO_CORNERS:
        return None
    index = np.asarray(ids, dtype=np.int64).ravel()
    obj = board.object_points()[index]
    corners = _refine_charuco(grey, np.asarray(corners, dtype=np.float32), board)
    centred = obj[:, :2] - obj[:, :2].mean(axis=0)
    if np.linalg.matrix_rank(centred.astype(np.float64), tol=1e-9) < 2:
        return None
    return Detection(corners.reshape(-1, 2), obj)


@dataclass(frozen=True)
class ViewError:
    """One image's reprojection error after the calibration.

    Parameters
    ----------
    image : str
        The image's name (its path as given).
    points : int
        Corners used.
    rms_px : float
        RMS distance between the detected corners and the corners reprojected through the
        calibrated camera at the view's estimated pose, pixels.
    """

    image: str
    points: int
    rms_px: float


@dataclass(frozen=True)
class Calibration:
    """A camera calibrated from board images.

    Parameters
    ----------
    camera : CameraModel
        The calibrated intrinsics and distortion ``(k1, k2, p1, p2, k3)``.
    rms_px : float
        RMS reprojection error over every corner of every used view, pixels.
    views : tuple of ViewError
        Each used image's error, in the order given.
    without_board : tuple of str
        The images in which no board was found (not used).
    std_intrinsics : tuple of float
        OpenCV's standard deviations of ``(fx, fy, cx, cy, k1, k2, p1, p2, k3)``.
    board : BoardSpec
        The board.
    """

    camera: CameraModel
    rms_px: float
    views: tuple[ViewError, ...]
    without_board: tuple[str, ...]
    std_intrinsics: tuple[float, ...]
    board: BoardSpec


def calibrate(
    detections: Sequence[tuple[str, Detection | None]],
    image_size: tuple[int, int],
    board: BoardSpec,
    *,
    min_views: int = 8,
    name: str = "camera",
) -> Calibration:
    """Calibrate a camera from the boards found in its images.

    Parameters
    ----------
    detections : sequence of (name, Detection or None)
        Each image's name and what :func:`detect_board` found in it (None: no board).
    image_size : (width, height)
        The images' size in pixels.
    board : BoardSpec
        The board the detections are of.
    min_views : int
        The fewest views with a board to calibrate from.
    name : str
        The camera's name in the result.

    Returns
    -------
    Calibration

    Raises
    ------
    CalibrationError
        If fewer than ``min_views`` images show the board (the message names those without).
    """
    if isinstance(min_views, bool) or not isinstance(min_views, int) or min_views < 1:
        raise InputError(f"min_views must be a positive integer, got {min_views!r}")
    used = [(n, d) for n, d in detections if d is not None]
    missing = tuple(n for n, d in detections if d is None)
    if len(used) < min_views:
        none = f"; no board in {', '.join(missing)}" if missing else ""
        raise CalibrationError(
            f"the board ({board.text}) was found in {len(used)} of {len(detections)} images, "
            f"at least {min_views} views are needed{none}"
        )
    width, height = image_size
    obj = [d.object_points.reshape(-1, 1, 3) for _, d in used]
    img = [d.image_points.reshape(-1, 1, 2) for _, d in used]
    _, k, dist, rvecs, tvecs, std_in, _, _ = cv2.calibrateCameraExtended(
        obj, img, (width, height), np.eye(3), np.zeros(5), flags=0, criteria=_CRITERIA
    )
    k = np.asarray(k, dtype=np.float64)
    d5 = np.asarray(dist, dtype=np.float64).ravel()[:5]
    dist = d5
    # The overall RMS OpenCV returns is recomputed here with each view's: sqrt of the mean
    # squared corner distance over every corner.
    views = []
    total = 0.0
    count = 0
    for (image, d), rvec, tvec in zip(used, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(d.object_points, rvec, tvec, k, dist)
        sq = np.sum((proj.reshape(-1, 2) - d.image_points.astype(np.float64)) ** 2, axis=1)
        total += float(sq.sum())
        count += int(sq.size)
        views.append(ViewError(image, int(sq.size), float(np.sqrt(sq.mean()))))
    camera = CameraModel(
        width=width,
        height=height,
        fx=float(k[0, 0]),
        fy=float(k[1, 1]),
        cx=float(k[0, 2]),
        cy=float(k[1, 2]),
        distortion=(float(d5[0]), float(d5[1]), float(d5[2]), float(d5[3]), float(d5[4])),
        name=name,
    )
    return Calibration(
        camera=camera,
        rms_px=float(np.sqrt(total / count)),
        views=tuple(views),
        without_board=missing,
        std_intrinsics=tuple(float(s) for s in np.asarray(std_in).ravel()[:9]),
        board=board,
    )


def calibrate_files(
    paths: Sequence[str | Path],
    board: BoardSpec,
    *,
    min_views: int = 8,
    name: str = "camera",
    progress: Callable[[int, int, str], None] | None = None,
) -> Calibration:
    """Read each image, find the board in it and calibrate.

    Parameters
    ----------
    paths : sequence of str or Path
        The images, all of one size.
    board : BoardSpec
        The board they show.
    min_views : int
        The fewest views with a board to calibrate from.
    name : str
        The camera's name.
    progress : callable, optional
        Called as ``progress(done, total, image)`` after each image.

    Returns
    -------
    Calibration

    Raises
    ------
    InputError
        If an image is missing or unreadable (named), or not of the first image's size.
    CalibrationError
        If too few images show the board.
    """
    if not paths:
        raise InputError("no images given")
    detections: list[tuple[str, Detection | None]] = []
    size: tuple[int, int] | None = None
    first = ""
    for i, p in enumerate(paths):
        image = read_board_image(p)
        here = (int(image.shape[1]), int(image.shape[0]))
        if size is None:
            size, first = here, str(p)
        elif here != size:
            raise CalibrationError(
                f"image {p}: {here[0]}x{here[1]} pixels, but {first} is {size[0]}x{size[1]}; "
                "calibrate one camera mode at a time"
            )
        detections.append((str(p), detect_board(image, board)))
        if progress is not None:
            progress(i + 1, len(paths), str(p))
    assert size is not None
    return calibrate(detections, size, board, min_views=min_views, name=name)


def write_calibration(
    path: str | Path, result: Calibration, fmt: Literal["ros", "opencv"] = "ros"
) -> Path:
    """Write the calibrated camera, with each image's reprojection error, as YAML.

    The camera fields are those of :func:`ilp.camera.write_ros_camera_info` (``fmt="ros"``) or
    :func:`ilp.camera.write_opencv_yaml` (``fmt="opencv"``), so
    :func:`ilp.camera.read_camera_yaml` reads the file back. Added to them:
    ``avg_reprojection_error`` (px), ``per_view_reprojection_errors`` (px, in the images'
    order), ``calibration_images``, ``images_without_board`` and ``board``. The OpenCV file
    holds them in a second YAML document (OpenCV's append mode), a matrix of errors as
    OpenCV's ``calibration.cpp`` sample writes; the ROS file as plain YAML keys.

    Parameters
    ----------
    path : str or Path
        Output file; parent folders are created.
    result : Calibration
        The calibration.
    fmt : {"ros", "opencv"}
        The file format.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    images = [v.image for v in result.views]
    errors = [v.rms_px for v in result.views]
    if fmt == "ros":
        write_ros_camera_info(path, result.camera)
        extra = {
            "avg_reprojection_error": result.rms_px,
            "per_view_reprojection_errors": errors,
            "calibration_images": images,
            "images_without_board": list(result.without_board),
            "board": result.board.text,
        }
        with path.open("a", encoding="utf-8") as fh:
            fh.write(yaml.safe_dump(extra, sort_keys=False, allow_unicode=True))
        return path
    if fmt != "opencv":
        raise InputError(f"format must be 'ros' or 'opencv', got {fmt!r}")
    write_opencv_yaml(path, result.camera)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_APPEND | cv2.FILE_STORAGE_FORMAT_YAML)
    if not fs.isOpened():
        raise InputError(f"{path}: cannot open it to append the reprojection errors")
    try:
        fs.write("avg_reprojection_error", result.rms_px)
        fs.write("per_view_reprojection_errors", np.asarray(errors, dtype=np.float64)[:, None])
        for key, names in (
            ("calibration_images", images),
            ("images_without_board", list(result.without_board)),
        ):
            fs.startWriteStruct(key, cv2.FileNode_SEQ)
            for n in names:
                fs.write("", n)
            fs.endWriteStruct()
        fs.write("board", result.board.text)
    finally:
        fs.release()
    return path
