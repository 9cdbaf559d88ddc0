"""Pure helpers of the COLMAP benchmark (``bench_colmap.py``), kept apart so they can be tested
without COLMAP installed.

- :func:`colmap_camera` turns an ILP :class:`~ilp.camera.CameraModel` into COLMAP's camera
  model name and parameter list (COLMAP puts the centre of the top-left pixel at (0.5, 0.5),
  OpenCV and ILP at (0, 0)).
- :func:`read_cameras_txt`, :func:`read_images_txt` and :func:`read_text_model` parse the text
  export of a sparse model (``colmap model_converter --output_type TXT``).
- :func:`umeyama` is the least-squares similarity between two point sets (Umeyama 1991), and
  :func:`similarity_from_start` the similarity that puts one camera on its known pose and fixes
  the scale from the first baseline, as ILP's navigator starts.
- :func:`number_images_by_name` renumbers the images of a COLMAP database in name order:
  COLMAP's parallel feature extractor numbers them in the order its threads finish, and the
  mapper's result depends on that numbering, a needless source of run-to-run spread.
- :func:`quaternion_to_matrix`, :func:`horizontal_travelled` and :func:`summarise` are small
  numeric pieces of the error figures.
"""

from __future__ import annotations

import math
import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ilp.camera import CameraModel

__all__ = [
    "ColmapCamera",
    "ColmapImage",
    "ModelError",
    "Similarity",
    "SparseModel",
    "colmap_camera",
    "horizontal_travelled",
    "number_images_by_name",
    "quaternion_to_matrix",
    "read_cameras_txt",
    "read_images_txt",
    "read_text_model",
    "similarity_from_start",
    "summarise",
    "umeyama",
]

_Float = NDArray[np.float64]

#: Parameters of the COLMAP camera models this module reads (``cameras.txt``).
_MODEL_PARAMS = {
    "SIMPLE_PINHOLE": 3,
    "PINHOLE": 4,
    "SIMPLE_RADIAL": 4,
    "RADIAL": 5,
    "OPENCV": 8,
    "FULL_OPENCV": 12,
}


class ModelError(ValueError):
    """A COLMAP text model that cannot be read (the message names the file and line)."""


# ---------------------------------------------------------------------- rotations


def quaternion_to_matrix(q: ArrayLike) -> _Float:
    """Rotation matrix of a scalar-first quaternion ``(w, x, y, z)`` (normalised first).

    Parameters
    ----------
    q : array_like of shape (4,)
        The quaternion; any non-zero length.

    Returns
    -------
    ndarray of shape (3, 3)
        The rotation (for COLMAP's ``QW QX QY QZ`` it is ``R_cam_from_world``).

    Raises
    ------
    ValueError
        For a zero or non-finite quaternion.
    """
    v = np.asarray(q, dtype=np.float64).reshape(4)
    n = float(np.linalg.norm(v))
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f"a quaternion must be finite and non-zero, got {v.tolist()}")
    w, x, y, z = v / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


# ---------------------------------------------------------------------- camera


def colmap_camera(cam: CameraModel) -> tuple[str, list[float]]:
    """COLMAP camera model and parameters for an ILP calibration.

    ``PINHOLE`` (fx, fy, cx, cy) when there is no distortion, ``OPENCV`` (… k1, k2, p1, p2)
    when ``k3`` is zero, otherwise ``FULL_OPENCV`` with ``k3`` and zero rational terms (the
    same Brown–Conrady model). The principal point moves by +0.5 px: COLMAP's pixel (0, 0) is
    the corner of the image, OpenCV's the centre of the first pixel.

    Parameters
    ----------
    cam : CameraModel
        The calibration (e.g. read from a run's ``frames/camera.yaml``).

    Returns
    -------
    (str, list of float)
        The model name and its parameters, in COLMAP's order.
    """
    k1, k2, p1, p2, k3 = cam.distortion
    base = [cam.fx, cam.fy, cam.cx + 0.5, cam.cy + 0.5]
    if not any((k1, k2, p1, p2, k3)):
        return "PINHOLE", base
    if k3 == 0.0:
        return "OPENCV", [*base, k1, k2, p1, p2]
    return "FULL_OPENCV", [*base, k1, k2, p1, p2, k3, 0.0, 0.0, 0.0]


# ---------------------------------------------------------------------- text model


@dataclass(frozen=True)
class ColmapCamera:
    """One line of ``cameras.txt``."""

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]


@dataclass(frozen=True)
class ColmapImage:
    """One registered image of ``images.txt``.

    ``qvec`` (w, x, y, z) and ``tvec`` are COLMAP's world-to-camera transform: a world point
    ``X`` is at ``R(qvec) @ X + tvec`` in the camera frame (x right, y down, z forward, as in
    OpenCV and ILP).
    """

    image_id: int
    qvec: tuple[float, float, float, float]
    tvec: tuple[float, float, float]
    camera_id: int
    name: str
    n_points2d: int
    n_points3d: int

    @property
    def R_world_from_cam(self) -> _Float:
        """Rotation taking camera vectors into the model's world frame, (3, 3)."""
        return quaternion_to_matrix(self.qvec).T

    @property
    def centre(self) -> _Float:
        """Projection centre in the model's world frame, ``-R^T t``, (3,)."""
        return -(quaternion_to_matrix(self.qvec).T @ np.asarray(self.tvec, dtype=np.float64))


@dataclass(frozen=True)
class SparseModel:
    """Cameras and registered images of a sparse model, images by name."""

    cameras: dict[int, ColmapCamera]
    images: dict[str, ColmapImage]


def _data_lines(path: Path) -> list[tuple[int, str]]:
    """Numbered lines of a COLMAP text file, comments kept out (blank lines kept: images.txt
    gives an image with no observation an empty second line)."""
    if not path.is_file():
        raise ModelError(f"{path}: no such file")
    lines = path.read_text(encoding="utf-8").splitlines()
    return [(i + 1, s.strip()) for i, s in enumerate(lines) if not s.lstrip().startswith("#")]


def read_cameras_txt(path: str | Path) -> dict[int, ColmapCamera]:
    """Parse ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]`` per line.

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    dict of int to ColmapCamera

    Raises
    ------
    ModelError
        On a missing file, a malformed line, or a known model with the wrong parameter count.
    """
    path = Path(path)
    out: dict[int, ColmapCamera] = {}
    for lineno, line in _data_lines(path):
        if not line:
            continue
        parts = line.split()
        try:
            cam = ColmapCamera(
                int(parts[0]), parts[1], int(parts[2]), int(parts[3]), tuple(map(float, parts[4:]))
            )
        except (IndexError, ValueError) as exc:
            raise ModelError(f"{path}:{lineno}: not a camera line ({exc}): {line!r}") from exc
        want = _MODEL_PARAMS.get(cam.model)
        if want is not None and len(cam.params) != want:
            raise ModelError(
                f"{path}:{lineno}: {cam.model} has {want} parameters, got {len(cam.params)}"
            )
        out[cam.camera_id] = cam
    return out


def read_images_txt(path: str | Path) -> dict[str, ColmapImage]:
    """Parse ``images.txt``: two lines per image, the pose line
    ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` and the observations ``(X Y POINT3D_ID)*``.

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    dict of str to ColmapImage
        By image name.

    Raises
    ------
    ModelError
        On a missing file, a malformed line, a pose line without its observation line, or a
        name given twice.
    """
    path = Path(path)
    lines = _data_lines(path)
    # A file ending on a pose line whose (empty) observation line was stripped still reads.
    while lines and not lines[-1][1]:
        lines.pop()
    out: dict[str, ColmapImage] = {}
    i = 0
    while i < len(lines):
        lineno, line = lines[i]
        if not line:
            i += 1
            continue
        parts = line.split(maxsplit=9)
        obs = lines[i + 1][1].split() if i + 1 < len(lines) else []
        try:
            if len(parts) != 10:
                raise ValueError(f"{len(parts)} fields, want 10")
            if len(obs) % 3:
                raise ValueError(f"line {lineno + 1}: observations are not (X, Y, POINT3D_ID)")
            point_ids = [int(v) for v in obs[2::3]]
            image = ColmapImage(
                image_id=int(parts[0]),
                qvec=(float(parts[1]), float(parts[2]), float(parts[3]), float(parts[4])),
                tvec=(float(parts[5]), float(parts[6]), float(parts[7])),
                camera_id=int(parts[8]),
                name=parts[9],
                n_points2d=len(point_ids),
                n_points3d=sum(1 for p in point_ids if p != -1),
            )
        except ValueError as exc:
            raise ModelError(f"{path}:{lineno}: not an image entry ({exc}): {line!r}") from exc
        if image.name in out:
            raise ModelError(f"{path}:{lineno}: image {image.name!r} given twice")
        out[image.name] = image
        i += 2
    return out


def read_text_model(folder: str | Path) -> SparseModel:
    """Read ``cameras.txt`` and ``images.txt`` of a text model folder.

    Parameters
    ----------
    folder : str or Path
        The folder ``model_converter --output_type TXT`` wrote.

    Returns
    -------
    SparseModel

    Raises
    ------
    ModelError
        As the two readers, or when an image refers to a camera that is not there.
    """
    folder = Path(folder)
    cameras = read_cameras_txt(folder / "cameras.txt")
    images = read_images_txt(folder / "images.txt")
    for image in images.values():
        if image.camera_id not in cameras:
            raise ModelError(
                f"{folder / 'images.txt'}: image {image.name!r} uses camera {image.camera_id},"
                " which cameras.txt does not have"
            )
    return SparseModel(cameras, images)


# ---------------------------------------------------------------------- database


#: Tables of a COLMAP database keyed by image id (the pair tables are keyed by a pair id).
_IMAGE_TABLES = ("images", "keypoints", "descriptors")


def number_images_by_name(database: str | Path) -> bool:
    """Give the images of a COLMAP database the ids 1..n in the order of their names.

    Meant for the database right after feature extraction (before matching: the pair tables
    must be empty, as their keys encode image ids). Keypoints and descriptors follow their
    image.

    Parameters
    ----------
    database : str or Path
        The SQLite file ``colmap feature_extractor`` wrote.

    Returns
    -------
    bool
        Whether anything had to change.

    Raises
    ------
    ModelError
        When the file is missing, or matches are already in it.
    """
    path = Path(database)
    if not path.is_file():
        raise ModelError(f"{path}: no such file")
    con = sqlite3.connect(path)
    try:
        for table in ("matches", "two_view_geometries"):
            if con.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0]:
                raise ModelError(f"{path}: {table} is not empty; renumber before matching")
        rows = con.execute("SELECT image_id, name FROM images").fetchall()
        wanted = {old: new for new, (old, _) in enumerate(sorted(rows, key=lambda r: r[1]), 1)}
        if all(old == new for old, new in wanted.items()):
            return False
        # Two steps through ids no image has (above every old and new one), so no key collides.
        shift = max([*wanted, len(wanted)]) + 1
        with con:
            for table in _IMAGE_TABLES:
                con.execute(f"UPDATE {table} SET image_id = image_id + ?", (shift,))
                con.executemany(
                    f"UPDATE {table} SET image_id = ? WHERE image_id = ?",
                    [(new, old + shift) for old, new in wanted.items()],
                )
        return True
    finally:
        con.close()


# ---------------------------------------------------------------------- similarity


@dataclass(frozen=True)
class Similarity:
    """A 7-DoF similarity ``x -> scale * R @ x + t``."""

    scale: float
    R: _Float
    t: _Float

    def points(self, x: ArrayLike) -> _Float:
        """Map points of shape (..., 3)."""
        p = np.asarray(x, dtype=np.float64)
        return self.scale * p @ self.R.T + self.t

    def rotation(self, R_world_from_cam: ArrayLike) -> _Float:
        """Map a camera's world-from-camera rotation into the target frame."""
        return self.R @ np.asarray(R_world_from_cam, dtype=np.float64)


def umeyama(src: ArrayLike, dst: ArrayLike, with_scale: bool = True) -> Similarity:
    """Least-squares similarity taking ``src`` onto ``dst`` (Umeyama 1991).

    Minimises ``sum |dst_i - (s R src_i + t)|^2`` over rotations ``R`` (det +1), scales ``s``
    and translations ``t``.

    Parameters
    ----------
    src, dst : array_like of shape (n, 3)
        Corresponding points, n >= 3 and not all on one line.
    with_scale : bool
        Estimate the scale (otherwise ``s = 1``, a rigid fit).

    Returns
    -------
    Similarity

    Raises
    ------
    ValueError
        On mismatched shapes, fewer than three points, non-finite values or a degenerate
        (collinear or coincident) ``src``.
    """
    a = np.asarray(src, dtype=np.float64)
    b = np.asarray(dst, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
        raise ValueError(f"src and dst must both be (n, 3), got {a.shape} and {b.shape}")
    if a.shape[0] < 3:
        raise ValueError(f"a similarity needs at least 3 points, got {a.shape[0]}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("points must be finite")
    mu_a, mu_b = a.mean(axis=0), b.mean(axis=0)
    da, db = a - mu_a, b - mu_b
    var_a = float(np.mean(np.sum(da * da, axis=1)))
    cov = db.T @ da / a.shape[0]
    u, d, vt = np.linalg.svd(cov)
    if var_a == 0.0 or d[1] <= 1e-12 * d[0]:
        raise ValueError("coincident or collinear points: no unique rotation")
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    r = u @ np.diag(sign) @ vt
    s = float(np.sum(d * sign) / var_a) if with_scale else 1.0
    return Similarity(s, r, mu_b - s * r @ mu_a)


def similarity_from_start(
    centre0: ArrayLike,
    R_world_from_cam0: ArrayLike,
    centre1: ArrayLike,
    true_centre0: ArrayLike,
    true_R_world_from_cam0: ArrayLike,
    true_centre1: ArrayLike,
) -> Similarity:
    """The similarity that puts camera 0 of a reconstruction on its true pose and gives the
    first baseline (camera 0 to camera 1) its true length.

    This is what ILP's navigator is given: the release pose, and a scale for the first pair
    (from the altimeter). Nothing later in the flight enters the fit.

    Parameters
    ----------
    centre0, R_world_from_cam0 : array_like
        Camera 0 in the reconstruction: centre (3,) and world-from-camera rotation (3, 3).
    centre1 : array_like of shape (3,)
        Camera 1's centre in the reconstruction.
    true_centre0, true_R_world_from_cam0, true_centre1 : array_like
        The same in the true world.

    Returns
    -------
    Similarity

    Raises
    ------
    ValueError
        When either baseline has zero length.
    """
    c0, c1 = np.asarray(centre0, np.float64), np.asarray(centre1, np.float64)
    t0, t1 = np.asarray(true_centre0, np.float64), np.asarray(true_centre1, np.float64)
    base, true_base = float(np.linalg.norm(c1 - c0)), float(np.linalg.norm(t1 - t0))
    if base == 0.0 or true_base == 0.0:
        raise ValueError("the first baseline has zero length: no scale")
    r = np.asarray(true_R_world_from_cam0, np.float64) @ np.asarray(R_world_from_cam0).T
    s = true_base / base
    return Similarity(s, r, t0 - s * r @ c0)


# ---------------------------------------------------------------------- error figures


def horizontal_travelled(xy: ArrayLike) -> _Float:
    """Horizontal distance travelled up to each frame (0 at the first), metres.

    Parameters
    ----------
    xy : array_like of shape (n, 2)
        True horizontal positions, in frame order.

    Returns
    -------
    ndarray of shape (n,)
    """
    p = np.asarray(xy, dtype=np.float64)
    steps = np.hypot(*np.diff(p, axis=0).T) if len(p) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(steps)])


def summarise(values: ArrayLike) -> dict[str, float | None]:
    """``max``, ``final`` (the last value) and ``rms`` of a series; ``None`` when empty.

    Parameters
    ----------
    values : array_like of shape (n,)
        Finite values, in frame order.

    Returns
    -------
    dict
    """
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return {"max": None, "final": None, "rms": None}
    return {
        "max": float(np.max(v)),
        "final": float(v[-1]),
        "rms": float(np.sqrt(np.mean(v * v))),
    }
