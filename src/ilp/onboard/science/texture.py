"""Image texture: local contrast per block, the part of a frame's interest that needs no DEM.

The texture level of the science assessment (:func:`ilp.onboard.science.segment.image_texture`)
builds its block statistics on this map.

Local contrast is the RMS of a band-pass (difference of Gaussians of ``sigma_px`` and four
times it: finer than most relief, coarser than the pixel noise) over each block, divided by
the block's mean brightness, so it does not depend on exposure or albedo level.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp.errors import InputError

__all__ = ["texture_map", "texture_score"]


def texture_map(
    image: NDArray[np.integer] | NDArray[np.floating],
    *,
    block_px: int = 64,
    sigma_px: float = 2.0,
    contrast_scale: float = 0.06,
) -> NDArray[np.float64]:
    """Texture of each block of an image, in [0, 1).

    Parameters
    ----------
    image : ndarray of shape (rows, cols)
        Grey image (any numeric type); rows and cols need not be multiples of ``block_px``
        (the last partial blocks are left out).
    block_px : int
        Block side, pixels.
    sigma_px : float
        Inner scale of the band-pass, pixels.
    contrast_scale : float
        Local contrast that maps to 1 - 1/e.

    Returns
    -------
    ndarray of shape (rows // block_px, cols // block_px)
        ``1 - exp(-(contrast / contrast_scale)**2)`` per block.
    """
    img = np.asarray(image)
    if img.ndim != 2 or img.shape[0] < block_px or img.shape[1] < block_px:
        raise InputError(
            f"image must be 2-D and at least {block_px} px on a side, got shape {img.shape}"
        )
    f = img.astype(np.float32)
    band = cv2.GaussianBlur(f, (0, 0), sigma_px) - cv2.GaussianBlur(f, (0, 0), 4.0 * sigma_px)
    rows, cols = (img.shape[0] // block_px) * block_px, (img.shape[1] // block_px) * block_px
    shape = (rows // block_px, block_px, cols // block_px, block_px)
    power = (band[:rows, :cols].astype(np.float64) ** 2).reshape(shape).mean(axis=(1, 3))
    level = f[:rows, :cols].astype(np.float64).reshape(shape).mean(axis=(1, 3))
    contrast = np.sqrt(power) / np.maximum(level, 1.0)
    out: NDArray[np.float64] = 1.0 - np.exp(-((contrast / contrast_scale) ** 2))
    return out


def texture_score(image: NDArray[np.integer] | NDArray[np.floating], **kwargs: float) -> float:
    """Mean of :func:`texture_map`: one number in [0, 1) per image."""
    return float(texture_map(image, **kwargs).mean())  # type: ignore[arg-type]
