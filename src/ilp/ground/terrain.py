"""Pictures of terrain products: the feature map in the paper's colours."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from ilp.morphometry import feature_rgb

__all__ = ["write_feature_png"]


def write_feature_png(path: str | Path, classes: NDArray[np.integer]) -> Path:
    """Write a feature class map as an RGB PNG, one pixel per cell.

    Parameters
    ----------
    path : str or Path
        Output file; parent folders are created.
    classes : ndarray of shape (rows, cols)
        Codes of :mod:`ilp.morphometry` (0 no data … 6 peak), coloured by
        :func:`ilp.morphometry.feature_rgb` (peak red, ridge magenta, pass green, planar
        yellow, channel blue, pit black, no data white).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(feature_rgb(classes), mode="RGB").save(path)
    return path
