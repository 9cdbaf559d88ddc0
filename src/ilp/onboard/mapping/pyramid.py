"""Image pyramids of raw frames: full, 1/2, 1/4, 1/8 resolution.

Each level is :func:`cv2.pyrDown` of the one above (5×5 Gaussian low-pass, then every second
row and column), so the downsampling is anti-aliased; ``uint16`` stays ``uint16``. Level ``k``
has ``ceil(rows / 2**k)`` × ``ceil(cols / 2**k)`` pixels, and pixel ``(u, v)`` of level ``k``
is centred on ``(2**k (u + 0.5) - 0.5, 2**k (v + 0.5) - 0.5)`` of the full frame.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp import _validate as check
from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.onboard.sensors import Frame

__all__ = ["image_pyramid", "level_camera"]


def image_pyramid(image: NDArray[np.uint16] | Frame, levels: int = 4) -> list[NDArray[np.uint16]]:
    """Build the pyramid of a frame.

    Parameters
    ----------
    image : ndarray of shape (rows, cols), uint16, or Frame
        The raw image (a frame's ``image`` is used).
    levels : int
        Number of levels including the full-resolution one (4 gives 1, 1/2, 1/4, 1/8).

    Returns
    -------
    list of ndarray, uint16
        ``levels`` images; element 0 is the input itself (not copied).

    Raises
    ------
    InputError
        If the image is not a 2-D uint16 array, or too small for the levels asked.
    """
    img = image.image if isinstance(image, Frame) else image
    if not isinstance(img, np.ndarray) or img.ndim != 2 or img.dtype != np.uint16:
        raise InputError("image must be a 2-D uint16 array")
    check.positive_int("levels", levels)
    rows, cols = img.shape
    if min(rows, cols) < 2 ** (levels - 1):
        raise InputError(f"a {rows}×{cols} image is too small for {levels} pyramid levels")
    out = [img]
    for _ in range(levels - 1):
        out.append(np.asarray(cv2.pyrDown(out[-1]), dtype=np.uint16))
    return out


def level_camera(camera: CameraModel, level: int) -> CameraModel:
    """The camera model of pyramid level ``level`` (same distortion, scaled intrinsics)."""
    check.count("level", level)
    s = 2.0**level
    return CameraModel(
        width=-(-camera.width // 2**level),
        height=-(-camera.height // 2**level),
        fx=camera.fx / s,
        fy=camera.fy / s,
        cx=(camera.cx + 0.5) / s - 0.5,
        cy=(camera.cy + 0.5) / s - 0.5,
        distortion=camera.distortion,
        name=f"{camera.name}@{level}",
    )
