"""Image texture: local contrast per block, the part of a frame's interest that needs no DEM.

The texture level of the science assessment, :func:`image_texture`: statistics of the
frame's image normalised by its significant bits (robust contrast, histogram entropy,
gradient energy and the heterogeneity of the per-block local contrast of :func:`texture_map`),
the features :data:`TEXTURE_FEATURES` of a :class:`Texture`.

Local contrast is the RMS of a band-pass (difference of Gaussians of ``sigma_px`` and four
times it: finer than most relief, coarser than the pixel noise) over each block, divided by
the block's mean brightness, so it does not depend on exposure or albedo level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp.errors import InputError

__all__ = ["TEXTURE_FEATURES", "Texture", "image_texture", "texture_map", "texture_score"]

#: Texture-level features (see :func:`image_texture`).
TEXTURE_FEATURES = (
    "tex_contrast",
    "tex_entropy_bits",
    "tex_gradient_rms",
    "tex_local_contrast",
    "tex_heterogeneity",
    "tex_busy_share",
    "tex_saturated_share",
)


@dataclass(frozen=True)
class Texture:
    """Texture statistics of a frame's image.

    Parameters
    ----------
    features : dict of str to float
        :data:`TEXTURE_FEATURES`.
    block_map : ndarray of shape (rows // block_px, cols // block_px)
        Local contrast score of each block in [0, 1) (empty for an image smaller than a block).
    block_px : int
        The blocks' side, pixels.
    """

    features: dict[str, float]
    block_map: NDArray[np.float64] = field(repr=False)
    block_px: int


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


def image_texture(
    image: NDArray[np.integer] | NDArray[np.floating],
    bits: int,
    *,
    block_px: int = 64,
    busy_level: float = 0.5,
) -> Texture:
    """Texture statistics of a frame's image, normalised by its significant bits.

    Parameters
    ----------
    image : ndarray of shape (rows, cols)
        Grey image, integer (or float) data numbers in [0, 2**bits − 1].
    bits : int
        Significant bits of the data numbers (1…16): values are divided by 2**bits − 1, so
        the same scene at any bit depth gives the same features.
    block_px : int
        Block side of the local-contrast map, pixels.
    busy_level : float
        A block with a local-contrast score above this counts as busy.

    Returns
    -------
    Texture
        The block map and the features :data:`TEXTURE_FEATURES`:

        ``tex_contrast``
            Robust contrast: 98th minus 2nd percentile of the normalised values over their
            median (exposure-free), 0 for a flat image.
        ``tex_entropy_bits``
            Shannon entropy of the 256-bin histogram over [0, 1], bits (0…8).
        ``tex_gradient_rms``
            RMS of the Sobel gradient (per pixel) over the mean level.
        ``tex_local_contrast``
            Mean block score of :func:`ilp.onboard.science.texture.texture_map`, [0, 1).
        ``tex_heterogeneity``
            Coefficient of variation (std / mean) of the block scores.
        ``tex_busy_share``
            Share of blocks scoring above ``busy_level``.
        ``tex_saturated_share``
            Share of pixels at 0 or at full scale.
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise InputError(f"image must be 2-D (rows, cols), got shape {img.shape}")
    if img.dtype == np.bool_ or not (
        np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)
    ):
        raise InputError(f"image must hold integer or float data numbers, got dtype {img.dtype}")
    if isinstance(bits, bool) or not isinstance(bits, int | np.integer) or not 1 <= bits <= 16:
        raise InputError(f"bits must be an integer in [1, 16], got {bits!r}")
    if isinstance(block_px, bool) or not isinstance(block_px, int) or block_px < 8:
        raise InputError(f"block_px must be an integer >= 8, got {block_px!r}")
    feats = dict.fromkeys(TEXTURE_FEATURES, math.nan)
    full = float(2**bits - 1)
    if img.size == 0:
        return Texture(feats, np.zeros((0, 0)), block_px)
    if np.issubdtype(img.dtype, np.floating) and not np.all(np.isfinite(img)):
        raise InputError("image holds non-finite values (NaN or inf)")
    # Histogram on the full data-number scale: exact percentiles without a sort.
    if np.issubdtype(img.dtype, np.integer):
        dn = np.clip(img, 0, int(full)).astype(np.int64, copy=False).ravel()
    else:
        dn = np.clip(np.rint(img), 0, full).astype(np.int64).ravel()
    hist = np.bincount(dn, minlength=int(full) + 1).astype(np.float64)
    n = float(dn.size)
    cdf = np.cumsum(hist) / n
    p2, p50, p98 = (float(np.searchsorted(cdf, q)) / full for q in (0.02, 0.5, 0.98))
    feats["tex_contrast"] = (p98 - p2) / p50 if p50 > 0 else (0.0 if p98 == p2 else math.nan)
    bins = np.minimum((np.arange(hist.size) / full * 256).astype(np.int64), 255)
    h256 = np.bincount(bins, weights=hist, minlength=256) / n
    nz = h256[h256 > 0]
    feats["tex_entropy_bits"] = float(-np.sum(nz * np.log2(nz)))
    feats["tex_saturated_share"] = float((hist[0] + hist[-1]) / n)
    f = img.astype(np.float32) * np.float32(1.0 / full)
    mean = float(np.sum(hist * np.arange(hist.size)) / n / full)
    if min(img.shape) >= 3:
        gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
        gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
        g2 = float(np.mean(gx.astype(np.float64) ** 2 + gy.astype(np.float64) ** 2))
        feats["tex_gradient_rms"] = math.sqrt(g2) / mean if mean > 0 else math.nan
    if min(img.shape) >= block_px:
        # texture_map divides by max(level, 1) (data numbers): feed it a fixed 16-bit scale.
        blocks = texture_map(f * np.float32(65535.0), block_px=block_px)
        feats["tex_local_contrast"] = float(blocks.mean())
        bm = float(blocks.mean())
        feats["tex_heterogeneity"] = float(blocks.std() / bm) if bm > 0 else 0.0
        feats["tex_busy_share"] = float(np.mean(blocks > busy_level))
    else:
        blocks = np.zeros((0, 0))
    return Texture(feats, blocks, block_px)
