"""The :class:`Dem` raster type and its file IO through rasterio.

A DEM is a north-up grid of heights: ``array[row, col]`` with row 0 at the top (largest y),
an affine ``transform`` from (col, row) of pixel corners to (x, y) in the CRS units, a CRS
(``None`` for a bare grid in metres) and an optional ``nodata`` value. Cell centres are at
``transform * (col + 0.5, row + 0.5)``.

Every raster that comes in is read through rasterio (GeoTIFF, PDS3 ``.lbl``/``.img``, PDS4,
ISIS3 cubes: whatever GDAL's drivers open); every raster that leaves is a GeoTIFF.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from numpy.typing import NDArray
from rasterio.crs import CRS
from rasterio.errors import NotGeoreferencedWarning, RasterioIOError
from rasterio.transform import Affine
from rasterio.windows import Window

from ilp.errors import InputError

__all__ = ["Dem", "read_dem", "read_window", "write_dem"]


@dataclass(frozen=True)
class Dem:
    """A north-up height grid.

    Parameters
    ----------
    array : ndarray of shape (rows, cols)
        Heights in metres (float32 or float64; int16 for MOLA-like products). Cells equal to
        ``nodata`` (or NaN for float arrays) are invalid.
    transform : Affine
        Maps (col, row) of pixel corners to (x, y). Must be north-up (no rotation terms).
    crs : CRS or None
        Coordinate reference system of x, y; ``None`` for a local grid in metres.
    nodata : float or None
        The value marking invalid cells, if any.
    """

    array: NDArray[np.generic]
    transform: Affine
    crs: CRS | None = None
    nodata: float | None = None

    def __post_init__(self) -> None:
        if self.array.ndim != 2:
            raise InputError(f"Dem array must be 2-D (rows, cols), got shape {self.array.shape}")
        if self.transform.b != 0 or self.transform.d != 0:
            raise InputError(f"Dem transform must be north-up (no rotation), got {self.transform}")
        if self.transform.a <= 0 or self.transform.e >= 0:
            raise InputError(
                "Dem transform must have positive x and negative y pixel sizes, "
                f"got {self.transform.a}, {self.transform.e}"
            )

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the grid."""
        rows, cols = self.array.shape
        return int(rows), int(cols)

    @property
    def resolution(self) -> tuple[float, float]:
        """Pixel size (x, y) in CRS units, both positive."""
        return float(self.transform.a), float(-self.transform.e)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the outer pixel edges."""
        rows, cols = self.shape
        x0, y0 = self.transform.c, self.transform.f
        return (x0, y0 + rows * self.transform.e, x0 + cols * self.transform.a, y0)

    def valid_mask(self) -> NDArray[np.bool_]:
        """True where the cell holds a height."""
        valid = np.ones(self.shape, dtype=bool)
        if np.issubdtype(self.array.dtype, np.floating):
            valid &= np.isfinite(self.array)
        if self.nodata is not None and not np.isnan(self.nodata):
            valid &= self.array != self.nodata
        return valid

    def as_float(self) -> NDArray[np.float64]:
        """Heights as float64 with invalid cells set to NaN."""
        out = self.array.astype(np.float64)
        out[~self.valid_mask()] = np.nan
        return out

    def cell_centers(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """x of the column centres (cols,) and y of the row centres (rows,)."""
        rows, cols = self.shape
        xs = self.transform.c + (np.arange(cols) + 0.5) * self.transform.a
        ys = self.transform.f + (np.arange(rows) + 0.5) * self.transform.e
        return xs, ys


def read_dem(path: str | Path, band: int = 1) -> Dem:
    """Read one band of a raster file as a :class:`Dem`.

    Parameters
    ----------
    path : str or Path
        Any raster GDAL opens: GeoTIFF, PDS3 label (``.lbl``), PDS4 label (``.xml``), ISIS3 cube.
    band : int
        1-based band index.

    Raises
    ------
    InputError
        If the file is missing, unreadable, has no such band or is not north-up.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    try:
        # A raster without georeference is reported below as an InputError; rasterio's
        # warning about it would only precede (or, with warnings as errors, replace) it.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(path) as src:
                if band < 1 or band > src.count:
                    raise InputError(f"{path}: band {band} requested, the file has {src.count}")
                array = src.read(band)
                transform = src.transform
                crs = src.crs
                nodata = src.nodatavals[band - 1]
    except RasterioIOError as exc:
        raise InputError(f"{path}: not a raster GDAL can read ({exc})") from exc
    if transform.is_identity:
        raise InputError(f"{path}: the raster has no georeference (identity transform)")
    try:
        return Dem(array=array, transform=transform, crs=crs, nodata=nodata)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from exc


def read_window(src: Any, bounds: tuple[float, float, float, float], band: int = 1) -> Dem:
    """The cells of an open north-up raster covering a rectangle, as float64 heights.

    ``src`` is an open rasterio dataset, ``bounds`` (x_min, y_min, x_max, y_max) in its CRS.
    The window is the smallest block of whole cells holding the rectangle; cells outside the
    raster and no-data cells are NaN. (Read without rasterio's boundless reads and window
    transforms, which use Affine's deprecated ``*``.)

    Raises
    ------
    InputError
        If the raster is rotated or the rectangle is empty.
    """
    t = src.transform
    x0, y0, x1, y1 = (float(v) for v in bounds)
    if t.b != 0.0 or t.d != 0.0:
        raise InputError(f"{src.name}: the raster is rotated; only north-up grids are read")
    if not (x1 > x0 and y1 > y0):
        raise InputError(f"{src.name}: empty window {bounds}")
    c0, c1 = math.floor((x0 - t.c) / t.a), math.ceil((x1 - t.c) / t.a)
    r0, r1 = math.floor((y1 - t.f) / t.e), math.ceil((y0 - t.f) / t.e)
    z = np.full((r1 - r0, c1 - c0), np.nan)
    a0, b0 = max(c0, 0), max(r0, 0)
    a1, b1 = min(c1, src.width), min(r1, src.height)
    if a1 > a0 and b1 > b0:
        part = src.read(band, window=Window(a0, b0, a1 - a0, b1 - b0)).astype(np.float64)
        nodata = src.nodatavals[band - 1]
        if nodata is not None and not math.isnan(nodata):
            part[part == nodata] = np.nan
        z[b0 - r0 : b1 - r0, a0 - c0 : a1 - c0] = part
    origin = Affine(t.a, 0.0, t.c + c0 * t.a, 0.0, t.e, t.f + r0 * t.e)
    return Dem(z, origin, src.crs, math.nan)


def write_dem(
    path: str | Path, dem: Dem, dtype: str | None = None, compress: str = "deflate"
) -> Path:
    """Write a :class:`Dem` as a tiled GeoTIFF.

    Parameters
    ----------
    path : str or Path
        Output file; parent folders are created.
    dem : Dem
        The raster to write.
    dtype : str, optional
        Output data type (``"int16"``, ``"float32"``…); defaults to the array's.
    compress : str
        GeoTIFF compression.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    array = dem.array if dtype is None else dem.array.astype(dtype)
    rows, cols = dem.shape
    profile = {
        "driver": "GTiff",
        "height": rows,
        "width": cols,
        "count": 1,
        "dtype": array.dtype.name,
        "crs": dem.crs,
        "transform": dem.transform,
        "nodata": dem.nodata,
        "compress": compress,
    }
    if rows >= 256 and cols >= 256:
        profile.update(tiled=True, blockxsize=256, blockysize=256)
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(array, 1)
    return path
