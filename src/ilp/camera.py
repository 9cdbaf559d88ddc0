"""Pinhole camera with Brown–Conrady (OpenCV ``plumb_bob``) lens distortion.

Frames and pixels follow OpenCV: the camera frame has x right, y down and z along the optical
axis; pixel ``(u, v)`` is (column, row) with ``(0, 0)`` the centre of the top-left pixel.

Distortion acts on normalised coordinates ``x = X/Z, y = Y/Z`` with ``r² = x² + y²``::

    x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)
    y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y
    u = fx x_d + cx,   v = fy y_d + cy

Calibrations are read from ROS ``camera_info`` YAML files or OpenCV ``FileStorage`` YAML files
and written in either format.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from ilp import _validate as check
from ilp.errors import InputError

__all__ = [
    "CameraModel",
    "read_camera_yaml",
    "write_opencv_yaml",
    "write_ros_camera_info",
]

_NO_DISTORTION = (0.0, 0.0, 0.0, 0.0, 0.0)
# Newton on the distortion converges quadratically; 1e-13 in normalised coordinates is far below
# 1e-4 px for any focal length a real camera has.
_UNDISTORT_TOL = 1e-13
_UNDISTORT_MAX_ITER = 30


def _normalise_distortion(values: Any) -> tuple[float, float, float, float, float]:
    """Return (k1, k2, p1, p2, k3) from 0, 4, 5 or more OpenCV coefficients."""
    try:
        arr = np.asarray(values, dtype=np.float64).ravel()
    except (TypeError, ValueError) as exc:
        raise InputError(f"distortion must be a sequence of numbers, got {values!r}") from exc
    if arr.size == 0:
        return _NO_DISTORTION
    if arr.size not in (4, 5) and not (arr.size > 5 and not np.any(arr[5:])):
        # OpenCV's 8/12/14-coefficient models (rational, thin prism, tilt) are not plumb_bob.
        raise InputError(
            "distortion must hold (k1, k2, p1, p2[, k3]) of the plumb_bob model, "
            f"got {arr.size} coefficients {arr.tolist()}"
        )
    if not np.all(np.isfinite(arr)):
        raise InputError(f"distortion coefficients must be finite, got {arr.tolist()}")
    k = np.zeros(5)
    k[: min(arr.size, 5)] = arr[:5]
    return (float(k[0]), float(k[1]), float(k[2]), float(k[3]), float(k[4]))


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics of a frame camera: pinhole plus Brown–Conrady distortion.

    Parameters
    ----------
    width, height : int
        Image size in pixels (columns, rows).
    fx, fy : float
        Focal lengths in pixels.
    cx, cy : float
        Principal point in pixels, OpenCV convention (``(0, 0)`` is the centre of the top-left
        pixel, so a centred principal point is ``((width - 1) / 2, (height - 1) / 2)``).
    distortion : tuple of 5 float
        ``(k1, k2, p1, p2, k3)``. Four values are accepted (``k3 = 0``), and OpenCV's longer
        vectors when their extra (rational, prism, tilt) terms are zero.
    name : str
        Camera name, kept through the YAML files.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float] = field(default=_NO_DISTORTION)
    name: str = "camera"

    def __post_init__(self) -> None:
        object.__setattr__(self, "width", check.positive_int("width", self.width))
        object.__setattr__(self, "height", check.positive_int("height", self.height))
        object.__setattr__(self, "fx", check.positive("fx", self.fx))
        object.__setattr__(self, "fy", check.positive("fy", self.fy))
        object.__setattr__(self, "cx", check.finite("cx", self.cx))
        object.__setattr__(self, "cy", check.finite("cy", self.cy))
        object.__setattr__(self, "distortion", _normalise_distortion(self.distortion))
        object.__setattr__(self, "name", str(self.name))

    # ------------------------------------------------------------------ constructors

    @classmethod
    def from_fov(
        cls,
        width: int,
        height: int,
        fov_deg: float,
        distortion: Sequence[float] = _NO_DISTORTION,
        name: str = "camera",
    ) -> CameraModel:
        """A camera with square pixels and a centred principal point from its horizontal FOV.

        Parameters
        ----------
        width, height : int
            Image size in pixels.
        fov_deg : float
            Full horizontal field of view (across the columns) of the pinhole part, in degrees,
            measured between the outer edges of the outermost pixels. Distortion, if any, is
            applied on top, so :attr:`fov_deg` of the result differs from it when distortion
            is non-zero.
        distortion : sequence of float
            ``(k1, k2, p1, p2, k3)``.
        name : str
            Camera name.
        """
        fov = check.in_range("fov_deg", fov_deg, 0, 180, low_open=True, high_open=True)
        w = check.positive_int("width", width)
        h = check.positive_int("height", height)
        f = 0.5 * w / math.tan(math.radians(fov) / 2.0)
        return cls(
            width=w,
            height=h,
            fx=f,
            fy=f,
            cx=(w - 1) / 2.0,
            cy=(h - 1) / 2.0,
            distortion=_normalise_distortion(distortion),
            name=name,
        )

    # ------------------------------------------------------------------ matrices

    @property
    def K(self) -> NDArray[np.float64]:
        """The 3×3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape (rows, cols)."""
        return self.height, self.width

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is non-zero."""
        return any(c != 0.0 for c in self.distortion)

    # ------------------------------------------------------------------ geometry

    def distort_normalised(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Apply the lens distortion to normalised coordinates.

        Parameters
        ----------
        xy : ndarray of shape (N, 2)
            Ideal normalised coordinates ``(X/Z, Y/Z)``.

        Returns
        -------
        ndarray of shape (N, 2)
            Distorted normalised coordinates.
        """
        k1, k2, p1, p2, k3 = self.distortion
        x = xy[:, 0]
        y = xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort_normalised(self, xy_d: NDArray[np.float64]) -> NDArray[np.float64]:
        """Invert the lens distortion by Newton's method.

        Parameters
        ----------
        xy_d : ndarray of shape (N, 2)
            Distorted normalised coordinates ``((u - cx)/fx, (v - cy)/fy)``.

        Returns
        -------
        ndarray of shape (N, 2)
            Ideal normalised coordinates; NaN where Newton does not converge (beyond the fold
            of a strongly distorting polynomial, where no inverse exists).
        """
        if not self.has_distortion:
            return xy_d.astype(np.float64, copy=True)
        k1, k2, p1, p2, k3 = self.distortion
        xd = xy_d[:, 0]
        yd = xy_d[:, 1]
        x = xd.copy()
        y = yd.copy()
        converged = np.zeros(x.shape, dtype=bool)
        for _ in range(_UNDISTORT_MAX_ITER):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            fx_ = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
            fy_ = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
            converged = np.maximum(np.abs(fx_), np.abs(fy_)) < _UNDISTORT_TOL
            if converged.all():
                break
            # d(radial)/dx = 2x * dR/dr2 where dR/dr2 = k1 + 2 k2 r2 + 3 k3 r2².
            dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
            j11 = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x
            j12 = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y
            j21 = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y
            j22 = radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x
            det = j11 * j22 - j12 * j21
            with np.errstate(divide="ignore", invalid="ignore"):
                step_x = (j22 * fx_ - j12 * fy_) / det
                step_y = (j11 * fy_ - j21 * fx_) / det
            x = x - step_x
            y = y - step_y
        out = np.stack([x, y], axis=-1)
        out[~converged] = np.nan
        return out

    def project(self, p_in_cam: ArrayLike) -> NDArray[np.float64]:
        """Project points given in the camera frame to pixels, with distortion.

        Parameters
        ----------
        p_in_cam : array_like of shape (N, 3) or (3,)
            Points in the camera frame, metres (any unit works).

        Returns
        -------
        ndarray of shape (N, 2) or (2,)
            Pixel coordinates ``(u, v)``; NaN for points with ``Z <= 0`` (behind the camera).
        """
        p = np.asarray(p_in_cam, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise InputError(f"p_in_cam must have shape (N, 3), got {p.shape}")
        flat = p.reshape(-1, 3)
        z = flat[:, 2]
        front = z > 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = flat[:, :2] / np.where(front, z, np.nan)[:, None]
        xy_d = self.distort_normalised(xy)
        uv = np.empty_like(xy_d)
        uv[:, 0] = self.fx * xy_d[:, 0] + self.cx
        uv[:, 1] = self.fy * xy_d[:, 1] + self.cy
        uv[~front] = np.nan
        return uv.reshape((*p.shape[:-1], 2))

    def rays(self, uv: ArrayLike) -> NDArray[np.float64]:
        """Unit viewing directions through pixels, in the camera frame.

        Parameters
        ----------
        uv : array_like of shape (N, 2) or (2,)
            Pixel coordinates ``(u, v)`` (column, row).

        Returns
        -------
        ndarray of shape (N, 3) or (3,)
            Unit vectors with ``z > 0``; NaN where the distortion cannot be inverted.
        """
        q = np.asarray(uv, dtype=np.float64)
        if q.shape[-1:] != (2,):
            raise InputError(f"uv must have shape (N, 2), got {q.shape}")
        flat = q.reshape(-1, 2)
        xy_d = np.empty_like(flat)
        xy_d[:, 0] = (flat[:, 0] - self.cx) / self.fx
        xy_d[:, 1] = (flat[:, 1] - self.cy) / self.fy
        xy = self.undistort_normalised(xy_d)
        d = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d.reshape((*q.shape[:-1], 3))

    def ray_grid(self) -> NDArray[np.float32]:
        """Unit rays of every pixel centre, in the camera frame.

        Returns
        -------
        ndarray of shape (height, width, 3), float32, read-only
            ``ray_grid()[v, u]`` is ``rays([u, v])``. Computed once per camera and cached.
        """
        return _ray_grid_cached(self)

    # ------------------------------------------------------------------ coverage

    def _edge_tangents(self) -> tuple[float, float, float, float]:
        """tan of the half angles to the left, right, top and bottom image edges.

        The edges are the outer pixel borders (u = -0.5, width - 0.5; v = -0.5, height - 0.5)
        on the lines through the principal point, distortion included.
        """
        uv = np.array(
            [
                [-0.5, self.cy],
                [self.width - 0.5, self.cy],
                [self.cx, -0.5],
                [self.cx, self.height - 0.5],
            ]
        )
        d = self.rays(uv)
        if not np.all(np.isfinite(d)):
            raise InputError(
                f"camera {self.name!r}: the distortion {self.distortion} cannot be inverted at "
                "the image edges"
            )
        t = np.abs(d[:, :2] / d[:, 2:3])
        return float(t[0, 0]), float(t[1, 0]), float(t[2, 1]), float(t[3, 1])

    @property
    def fov_deg(self) -> tuple[float, float]:
        """Full field of view (horizontal = across columns, vertical = across rows), degrees.

        Measured between the outer edges of the outermost pixels through the principal point,
        distortion included.
        """
        left, right, top, bottom = self._edge_tangents()
        h = math.degrees(math.atan(left) + math.atan(right))
        v = math.degrees(math.atan(top) + math.atan(bottom))
        return h, v

    def gsd_m(self, height_m: float) -> float:
        """Ground sample distance at the image centre, nadir view over flat ground.

        Parameters
        ----------
        height_m : float
            Height of the camera above the ground, metres.

        Returns
        -------
        float
            Geometric mean of the along-row and along-column ground size of the centre pixel,
            metres per pixel (``height_m / f`` for a distortion-free camera with square pixels).
        """
        h = check.positive("height_m", height_m)
        uc = (self.width - 1) / 2.0
        vc = (self.height - 1) / 2.0
        uv = np.array([[uc - 0.5, vc], [uc + 0.5, vc], [uc, vc - 0.5], [uc, vc + 0.5]])
        d = self.rays(uv)
        g = d[:, :2] / d[:, 2:3]
        across = float(np.hypot(*(g[1] - g[0])))
        along = float(np.hypot(*(g[3] - g[2])))
        return h * math.sqrt(across * along)

    def footprint_m(self, height_m: float) -> tuple[float, float]:
        """Ground footprint of a nadir image over flat ground.

        Parameters
        ----------
        height_m : float
            Height of the camera above the ground, metres.

        Returns
        -------
        (along, across) : tuple of float
            Extent along the image rows direction (the along-track direction, spanning the
            ``height`` pixels) and across it (spanning the ``width`` pixels), metres, measured
            through the principal point. For a symmetric camera ``2 h tan(FOV / 2)``.
        """
        h = check.positive("height_m", height_m)
        left, right, top, bottom = self._edge_tangents()
        return h * (top + bottom), h * (left + right)

    def cycle_time_s(self, height_m: float, speed_mps: float, overlap: float) -> float:
        """Time between frames for a given forward overlap, nadir over flat ground.

        ``(1 - overlap) * along_track_footprint / speed``, i.e.
        ``(1 - overlap) 2 h tan(FOV_along / 2) / v`` for a symmetric camera, with the along-track
        direction along the image rows (the vertical FOV).

        Parameters
        ----------
        height_m : float
            Height above the ground, metres.
        speed_mps : float
            Ground speed, metres per second.
        overlap : float
            Forward overlap fraction between consecutive frames, in [0, 1).

        Returns
        -------
        float
            Seconds between frames.
        """
        v = check.positive("speed_mps", speed_mps)
        ov = check.in_range("overlap", overlap, 0, 1, high_open=True)
        along, _ = self.footprint_m(height_m)
        return (1.0 - ov) * along / v


@functools.lru_cache(maxsize=8)
def _ray_grid_cached(cam: CameraModel) -> NDArray[np.float32]:
    # Row by row keeps the Newton temporaries small for large sensors.
    out = np.empty((cam.height, cam.width, 3), dtype=np.float32)
    us = np.arange(cam.width, dtype=np.float64)
    chunk = max(1, 262144 // cam.width)
    for v0 in range(0, cam.height, chunk):
        v1 = min(cam.height, v0 + chunk)
        vv, uu = np.meshgrid(np.arange(v0, v1, dtype=np.float64), us, indexing="ij")
        uv = np.stack([uu.ravel(), vv.ravel()], axis=-1)
        out[v0:v1] = cam.rays(uv).reshape(v1 - v0, cam.width, 3).astype(np.float32)
    out.setflags(write=False)
    return out


# ---------------------------------------------------------------------- YAML IO


def _ros_matrix(doc: dict[str, Any], key: str, shape: tuple[int, int], path: Path) -> NDArray[Any]:
    node = doc.get(key)
    if not isinstance(node, dict) or "data" not in node:
        raise InputError(f"{path}: field {key!r} is missing or has no 'data'")
    try:
        data = np.asarray(node["data"], dtype=np.float64).ravel()
    except (TypeError, ValueError) as exc:
        raise InputError(f"{path}: field {key}.data is not a list of numbers ({exc})") from exc
    rows = node.get("rows", shape[0])
    cols = node.get("cols", shape[1])
    expected = shape[0] * shape[1]
    if key == "distortion_coefficients":
        # The count of distortion coefficients depends on the model; only rows*cols must match.
        if not (isinstance(rows, int) and isinstance(cols, int)) or rows * cols != data.size:
            raise InputError(
                f"{path}: field {key}: rows*cols = {rows}*{cols} does not match "
                f"{data.size} data values"
            )
        return data
    if (rows, cols) != shape or data.size != expected:
        raise InputError(
            f"{path}: field {key} must be {shape[0]}x{shape[1]}, got rows={rows}, cols={cols} "
            f"with {data.size} values"
        )
    return data.reshape(shape)


def _int_field(value: Any, key: str, path: Path) -> int:
    if value is None:
        raise InputError(f"{path}: field {key!r} is missing")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
        raise InputError(f"{path}: field {key!r} must be an integer, got {value!r}")
    if int(value) <= 0:
        raise InputError(f"{path}: field {key!r} must be positive, got {value!r}")
    return int(value)


def _camera_from_k(
    k: NDArray[Any], dist: NDArray[Any], width: int, height: int, name: str, path: Path
) -> CameraModel:
    if not np.all(np.isfinite(k)):
        raise InputError(f"{path}: field 'camera_matrix' has non-finite values {k.tolist()}")
    if k[0, 1] != 0.0 or k[1, 0] != 0.0 or np.any(k[2] != (0.0, 0.0, 1.0)):
        raise InputError(
            f"{path}: field 'camera_matrix' must be [[fx,0,cx],[0,fy,cy],[0,0,1]] (no skew), "
            f"got {k.tolist()}"
        )
    try:
        coeffs = _normalise_distortion(dist)
    except InputError as exc:
        raise InputError(f"{path}: field 'distortion_coefficients': {exc}") from exc
    try:
        return CameraModel(
            width=width,
            height=height,
            fx=float(k[0, 0]),
            fy=float(k[1, 1]),
            cx=float(k[0, 2]),
            cy=float(k[1, 2]),
            distortion=coeffs,
            name=name,
        )
    except InputError as exc:
        raise InputError(f"{path}: field 'camera_matrix': {exc}") from exc


def _read_ros(path: Path, text: str) -> CameraModel:
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected a YAML mapping of camera_info fields")
    width = _int_field(doc.get("image_width"), "image_width", path)
    height = _int_field(doc.get("image_height"), "image_height", path)
    model = doc.get("distortion_model", "plumb_bob")
    if model not in ("plumb_bob", "radtan"):
        raise InputError(
            f"{path}: field 'distortion_model' must be 'plumb_bob', got {model!r} "
            "(only the Brown–Conrady model is supported)"
        )
    k = _ros_matrix(doc, "camera_matrix", (3, 3), path)
    if "distortion_coefficients" in doc:
        dist = _ros_matrix(doc, "distortion_coefficients", (1, 5), path)
    else:
        raise InputError(f"{path}: field 'distortion_coefficients' is missing")
    # R and P only matter for stereo rectification; check them when present so a mangled file is
    # still caught, and otherwise ignore them.
    if "rectification_matrix" in doc:
        _ros_matrix(doc, "rectification_matrix", (3, 3), path)
    if "projection_matrix" in doc:
        _ros_matrix(doc, "projection_matrix", (3, 4), path)
    name = doc.get("camera_name")
    name = path.stem if name is None else str(name)
    return _camera_from_k(k, dist, width, height, name, path)


def _read_opencv(path: Path) -> CameraModel:
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise InputError(f"{path}: OpenCV FileStorage cannot parse it ({exc})") from exc
    try:
        if not fs.isOpened():
            raise InputError(f"{path}: OpenCV FileStorage cannot open it")

        def number(key: str) -> int:
            node = fs.getNode(key)
            if node.isNone():
                raise InputError(f"{path}: field {key!r} is missing")
            if not (node.isInt() or node.isReal()):
                raise InputError(f"{path}: field {key!r} must be a number")
            return _int_field(node.real(), key, path)

        def matrix(key: str) -> NDArray[Any]:
            node = fs.getNode(key)
            if node.isNone():
                raise InputError(f"{path}: field {key!r} is missing")
            mat = node.mat()
            if mat is None:
                raise InputError(f"{path}: field {key!r} is not an !!opencv-matrix")
            return np.asarray(mat, dtype=np.float64)

        width = number("image_width")
        height = number("image_height")
        k = matrix("camera_matrix")
        if k.shape != (3, 3):
            raise InputError(f"{path}: field 'camera_matrix' must be 3x3, got shape {k.shape}")
        dist = matrix("distortion_coefficients").ravel()
        name_node = fs.getNode("camera_name")
        name = name_node.string() if name_node.isString() else path.stem
    finally:
        fs.release()
    return _camera_from_k(k, dist, width, height, name, path)


def read_camera_yaml(path: str | Path) -> CameraModel:
    """Read a camera calibration from a ROS ``camera_info`` or an OpenCV FileStorage YAML file.

    The format is detected from the content: a file holding ``!!opencv-matrix`` nodes or
    starting with OpenCV's ``%YAML:1.0`` header is read with ``cv2.FileStorage``; anything else
    is parsed as a ROS ``camera_info`` file (``image_width``, ``image_height``, ``camera_name``,
    ``camera_matrix``, ``distortion_model: plumb_bob``, ``distortion_coefficients``, and the
    optional ``rectification_matrix`` and ``projection_matrix``, which are checked for shape
    and otherwise ignored).

    Parameters
    ----------
    path : str or Path
        The YAML file.

    Returns
    -------
    CameraModel

    Raises
    ------
    InputError
        If the file is missing or unreadable, or a field is missing or bad; the message names
        the file and the field.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read it as UTF-8 text ({exc})") from exc
    # OpenCV writes "%YAML:1.0" (older) or "%YAML 1.2" plus !!opencv-matrix tags (5.x); a ROS
    # file has neither the colon form nor the tags.
    is_opencv = "!!opencv-matrix" in text or text.lstrip().startswith("%YAML:")
    if is_opencv:
        return _read_opencv(path)
    return _read_ros(path, text)


def _fmt(values: ArrayLike) -> str:
    # repr() is the shortest text that parses back to the same double.
    flat = np.asarray(values, dtype=np.float64).ravel()
    return "[" + ", ".join(repr(float(v)) for v in flat) + "]"


def write_ros_camera_info(path: str | Path, cam: CameraModel) -> Path:
    """Write a ROS ``camera_info`` YAML file (the layout of ``camera_calibration_parsers``).

    The rectification matrix is the identity and the projection matrix ``[K | 0]``, as for a
    monocular camera.

    Parameters
    ----------
    path : str or Path
        Output file; parent folders are created.
    cam : CameraModel
        The camera to write.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    k = cam.K
    p = np.hstack([k, np.zeros((3, 1))])
    lines = [
        f"image_width: {cam.width}",
        f"image_height: {cam.height}",
        f"camera_name: {yaml.safe_dump(cam.name, default_style=chr(34)).strip()}",
        "camera_matrix:",
        "  rows: 3",
        "  cols: 3",
        f"  data: {_fmt(k.ravel())}",
        "distortion_model: plumb_bob",
        "distortion_coefficients:",
        "  rows: 1",
        "  cols: 5",
        f"  data: {_fmt(cam.distortion)}",
        "rectification_matrix:",
        "  rows: 3",
        "  cols: 3",
        f"  data: {_fmt(np.eye(3).ravel())}",
        "projection_matrix:",
        "  rows: 3",
        "  cols: 4",
        f"  data: {_fmt(p.ravel())}",
    ]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_opencv_yaml(path: str | Path, cam: CameraModel) -> Path:
    """Write an OpenCV FileStorage calibration YAML file through ``cv2.FileStorage``.

    Fields: ``image_width``, ``image_height``, ``camera_name``, ``camera_matrix`` and
    ``distortion_coefficients`` (1×5) as ``!!opencv-matrix``.

    Parameters
    ----------
    path : str or Path
        Output file (``.yaml`` or ``.yml``); parent folders are created.
    cam : CameraModel
        The camera to write.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
    if not fs.isOpened():
        raise InputError(f"{path}: cannot open it for writing")
    try:
        fs.write("image_width", cam.width)
        fs.write("image_height", cam.height)
        fs.write("camera_name", cam.name)
        fs.write("camera_matrix", cam.K)
        fs.write("distortion_coefficients", np.asarray(cam.distortion, dtype=np.float64)[None, :])
    finally:
        fs.release()
    return path
