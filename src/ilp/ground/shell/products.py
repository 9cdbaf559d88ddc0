"""A run's products in the shell: its map layers as tiles, what the ground received, and the
evaluation figures the server computes from the flight record.

Map layers (:class:`LayerCache`, :func:`tile_values`): the run's ``dem.tif`` (the on-board DEM
mosaic) and ``ortho.tif`` (the ortho-mosaic on its grid), and the terrain feature classes of
:func:`ilp.morphometry.features` computed from ``dem.tif``, cut into 256-px tiles in the map's
flight-plane CRS (x east, y north, metres; zoom ``z`` is ``2**z`` tile pixels per metre, tile
``(x, y)`` covers x from ``256 x / 2**z`` to ``256 (x + 1) / 2**z`` and y from
``-256 (y + 1) / 2**z`` to ``-256 y / 2**z``: Leaflet's ``L.CRS.Simple`` with y up). The
rasters are read anew whenever their file changes (size, modification time or inode), so a
mosaic rewritten during a flight is served as it grows; a file that cannot be read, or that
changes while a tile is read from it, is a :class:`ProductBusyError` (HTTP 503).

Received products (:func:`received_products`): the ground folder as :class:`Receiver`
keeps it (``ground/``, docs/downlink.md), each product's quality layers counted from its
codestream's markers (:func:`codestream_layers`), its times from the record's
``product_received`` messages; a frame's preview is its codestream cut after its first N
layers and decoded by :mod:`ilp.codec` (OpenJPEG through Pillow).

Evaluation (:func:`evaluation`): the downlink latency per product kind from the record
(acquisition to the first verified bytes and to complete receipt), and the on-board richness
ranked against the truth score (:func:`richness_ranking`) when ``truth/richness_ranking.json``
is there, else why not and whether it can be computed. The truth needs the simulator's terrain,
which the shell never imports: ``POST /evaluation/ranking`` runs ``python -m ilp.cli evaluate
richness RUN`` in a process of its own (:func:`compute_ranking`), one at a time per run.

:func:`products_routes` gives the routes (docs/shell.md): ``/api/runs/{id}/layers``,
``/layers/{layer}/{z}/{x}/{y}.png``, ``/received``, ``/received/{key}/preview.png``,
``/received/{key}/download``, ``/evaluation`` and ``/evaluation/ranking``.
"""

from __future__ import annotations

import asyncio
import hashlib
import io
import json
import math
import os
import re
import struct
import sys
import threading
import time
import warnings
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from numpy.typing import NDArray
from PIL import Image
from rasterio.errors import NotGeoreferencedWarning, RasterioError
from rasterio.transform import Affine
from rasterio.windows import Window
from starlette.concurrency import run_in_threadpool

from ilp import codec, morphometry
from ilp.dem import Dem
from ilp.errors import IlpError, InputError
from ilp.ground.receiver import ProductRecord, Receiver, ReceiverConfig
from ilp.ground.shell.params import strict_query as _query
from ilp.ground.shell.runs import (
    RECORD_FILE,
    SUMMARY_FILE,
    FileStamp,
    NotFoundError,
    RecordCache,
    RecordIndex,
    RunDataError,
    file_stamp,
    find_run,
)

__all__ = [
    "DEM_RAMP",
    "EVALUATE_MODULE",
    "FEATURE_PARAMETERS",
    "GROUND_DIR",
    "LAYER_FILES",
    "RANKING_FILE",
    "RANKING_MISSING",
    "RANKING_TIMEOUT_S",
    "TILE_PX",
    "ZOOM_MAX",
    "ZOOM_MIN",
    "CodestreamLayers",
    "GroundReader",
    "LayerCache",
    "LayerRaster",
    "ProductBusyError",
    "RankingError",
    "codestream_layers",
    "compute_ranking",
    "dem_rgba",
    "downlink_latency",
    "download",
    "evaluation",
    "feature_block",
    "feature_tile",
    "layer_list",
    "preview",
    "product_key",
    "products_routes",
    "rankable",
    "received_products",
    "render_tile",
    "richness_ranking",
    "tile_centres_m",
    "tile_values",
]

TILE_PX = 256
"""A tile's side, pixels."""
ZOOM_MIN = -16
"""The lowest zoom served (2**-16 px per metre: a tile 16 800 km wide); the map's is -14."""
ZOOM_MAX = 8
"""The highest zoom served (256 px per metre); the map's is 6."""
LAYER_FILES = {"dem": "dem.tif", "ortho": "ortho.tif", "features": "dem.tif"}
"""Each layer and the run file it is made from."""
GROUND_DIR = "ground"
"""The ground's received products in a run folder (docs/downlink.md)."""

DEM_RAMP: tuple[tuple[float, tuple[int, int, int]], ...] = (
    (0.0, (38, 70, 140)),
    (0.25, (42, 140, 150)),
    (0.5, (120, 180, 90)),
    (0.75, (215, 190, 95)),
    (1.0, (250, 245, 235)),
)
"""The DEM's colour ramp: (fraction of the legend's range, RGB), linear between the stops;
low heights blue, high ones near white."""

FEATURE_PARAMETERS: dict[str, float] = {
    "size": 3,
    "slope_tolerance": 1.0,
    "curvature_tolerance": 1e-4,
}
"""The terrain classes' parameters: the flight's coarse science level (3 × 3 cells, 1° slope,
1e-4 1/m curvature; also ``r.param.scale``'s defaults)."""

#: The cells a side of the coarse science level's grid holds (ilp.onboard.science.assess).
_COARSE_MAX_CELLS = 256
#: Rows read at once when a raster is scanned whole.
_STRIP_ROWS = 512
#: The largest pyramid level read from the file for a tile (levels above are kept in memory).
_FILE_LEVELS = 1
#: A tile's coordinates in its path: an integer (the zoom's sign is checked by its range).
_TILE_INT = re.compile(r"-?[0-9]{1,10}")
_TILE_INDEX_MAX = 2**31
#: Names a download's file name is made of.
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")
_EOC = b"\xff\xd9"
_SOT, _SIZ, _COD = 0xFF90, 0xFF51, 0xFF52
_LAYERED = ("image", "dem_tile")
_LATENCY_KINDS = ("image", "pose", "metadata", "dem_tile")


class ProductBusyError(IlpError):
    """A run's raster that cannot be read now: being written, or changed while read (503)."""


class RankingError(IlpError):
    """The ranking against the truth could not be computed: ``status`` is the HTTP answer
    (422: the run cannot be ranked, as ``ilp evaluate richness`` said; 500: it failed or ran
    out of time)."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


# ---------------------------------------------------------------------- query parameters


def _tile_int(name: str, text: str) -> int:
    """A tile coordinate from a path.

    Raises
    ------
    InputError
        If it is not an integer of at most 10 digits.
    """
    if _TILE_INT.fullmatch(text) is None:
        raise InputError(f"{name} must be an integer, got {text[:60]!r}")
    value = int(text)
    if abs(value) >= _TILE_INDEX_MAX:
        raise InputError(f"{name} must be within ±{_TILE_INDEX_MAX - 1}, got {value}")
    return value


# ---------------------------------------------------------------------- the rasters


def _busy(path: Path, why: str) -> ProductBusyError:
    return ProductBusyError(
        f"run {path.parent.name!r}: {path.name} cannot be read now ({why}): it is being "
        "written; try again in a moment"
    )


def _sums(z: NDArray[np.float32], k: int) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The sum and count of the valid cells of each ``k × k`` block, blocks from row and
    column 0 (the last ones cut by the raster's edge)."""
    rows, cols = -(-z.shape[0] // k) * k, -(-z.shape[1] // k) * k
    valid = np.zeros((rows, cols), np.bool_)
    valid[: z.shape[0], : z.shape[1]] = np.isfinite(z)
    padded = np.zeros((rows, cols), np.float32)
    padded[: z.shape[0], : z.shape[1]] = z
    np.copyto(padded, np.float32(0.0), where=~valid)
    shape = (rows // k, k, cols // k, k)
    total = padded.reshape(shape).sum(axis=(1, 3), dtype=np.float64)
    return total, valid.reshape(shape).sum(axis=(1, 3), dtype=np.int64)


def _mean(total: NDArray[np.float64], count: NDArray[np.int64]) -> NDArray[np.float32]:
    """``total / count`` as float32, NaN where the count is 0."""
    out = np.full(total.shape, np.nan, np.float32)
    np.divide(total, count, out=out, where=count > 0, casting="unsafe")
    return out


def _block_mean(z: NDArray[np.float32], k: int) -> NDArray[np.float32]:
    """The mean of the valid cells of each ``k × k`` block (NaN: none)."""
    return _mean(*_sums(z, k))


def _coarser(
    total: NDArray[np.float64], count: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Block sums and counts one level up (2 × 2 blocks of them, padded with zeros)."""
    rows, cols = -(-total.shape[0] // 2) * 2, -(-total.shape[1] // 2) * 2
    t = np.zeros((rows, cols), np.float64)
    c = np.zeros((rows, cols), np.int64)
    t[: total.shape[0], : total.shape[1]] = total
    c[: count.shape[0], : count.shape[1]] = count
    shape = (rows // 2, 2, cols // 2, 2)
    return t.reshape(shape).sum(axis=(1, 3)), c.reshape(shape).sum(axis=(1, 3))


@dataclass
class LayerRaster:
    """One run raster as the tiles need it: its file's identity, grid, value range (the DEM's
    legend), display range (the ortho-mosaic's grey stretch) and pyramid.

    ``levels[L]`` (L >= 2) holds the mean of the valid cells of each ``2**L`` block; levels 0
    and 1 are read from the file for each tile.
    """

    path: Path
    stamp: FileStamp
    transform: Affine
    shape: tuple[int, int]
    value_range: tuple[float, float] | None
    display_range: tuple[float, float] | None
    levels: dict[int, NDArray[np.float32]]
    top_level: int
    features: tuple[NDArray[np.uint8], int] | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def cell_m(self) -> float:
        return float(self.transform.a)

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the raster's outer edges, metres."""
        t, (rows, cols) = self.transform, self.shape
        return (t.c, t.f + rows * t.e, t.c + cols * t.a, t.f)


@dataclass(frozen=True)
class _Scan:
    """What one pass over a raster's rows gives: its grid, the sum and count of the valid
    cells of each ``k × k`` block, the range of its values and every fourth row and column's
    valid values (for percentiles)."""

    transform: Affine
    shape: tuple[int, int]
    total: NDArray[np.float64]
    count: NDArray[np.int64]
    value_range: tuple[float, float] | None
    sample: NDArray[np.float32]


def _scan(path: Path, k: int) -> _Scan:
    """Read a raster's first band in strips of rows (NaN for nodata), never whole: a long
    flight's mosaic is hundreds of megabytes.

    Raises
    ------
    ProductBusyError
        If rasterio cannot read it, or it has no georeference yet (being written).
    RunDataError
        If it is not a north-up grid of square cells.
    """
    totals, counts, samples = [], [], []
    low, high = math.inf, -math.inf
    try:
        with warnings.catch_warnings():
            # A file cut short may open without its georeference: told below, not warned.
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(path) as src:
                transform, nodata = src.transform, src.nodatavals[0]
                rows, cols = src.height, src.width
                if transform.is_identity:
                    raise _busy(path, "it has no georeference yet")
                if not (
                    transform.b == 0
                    and transform.d == 0
                    and transform.a > 0
                    and math.isclose(transform.a, -transform.e, rel_tol=1e-9)
                ):
                    raise RunDataError(
                        f"run {path.parent.name!r}: {path.name} is not a north-up grid of "
                        f"square cells (transform {tuple(transform)[:6]})"
                    )
                # Strips of a multiple of 4 k rows: whole blocks, and the sample's rows.
                step = 4 * k * max(1, _STRIP_ROWS // (4 * k))
                for r0 in range(0, rows, step):
                    band = src.read(1, window=Window(0, r0, cols, min(step, rows - r0)))
                    z = band.astype(np.float32, copy=False)
                    if nodata is not None and not math.isnan(nodata):
                        z = np.where(band == nodata, np.float32(np.nan), z)
                    finite = z[np.isfinite(z)]
                    if finite.size:
                        low, high = min(low, float(finite.min())), max(high, float(finite.max()))
                    sample = z[::4, ::4]
                    samples.append(sample[np.isfinite(sample)])
                    total, count = _sums(z, k)
                    totals.append(total)
                    counts.append(count)
    except RasterioError as exc:
        raise _busy(path, str(exc)) from None
    return _Scan(
        transform,
        (int(rows), int(cols)),
        np.concatenate(totals) if totals else np.zeros((0, 0)),
        np.concatenate(counts) if counts else np.zeros((0, 0), np.int64),
        (low, high) if low <= high else None,
        np.concatenate(samples) if samples else np.zeros(0, np.float32),
    )


def _load(path: Path, stamp: FileStamp) -> LayerRaster:
    """Read a raster once: its range, display range and pyramid levels >= 2."""
    scan = _scan(path, 2 ** (_FILE_LEVELS + 1))
    display = None
    if scan.sample.size:
        lo, hi = np.percentile(scan.sample, [0.5, 99.5])
        display = (float(lo), float(hi))
    top = max(0, math.ceil(math.log2(max(max(scan.shape), 1))))
    levels: dict[int, NDArray[np.float32]] = {}
    total, count = scan.total, scan.count
    for level in range(_FILE_LEVELS + 1, top + 1):
        if level > _FILE_LEVELS + 1:
            total, count = _coarser(total, count)
        levels[level] = _mean(total, count)
    return LayerRaster(
        path, stamp, scan.transform, scan.shape, scan.value_range, display, levels, top
    )


class LayerCache:
    """The rasters of the runs' layers read last, each kept while its file is unchanged.

    Safe to use from several threads.

    Parameters
    ----------
    max_rasters : int
        How many rasters to keep (the least recently used goes first).
    """

    def __init__(self, max_rasters: int = 4) -> None:
        if max_rasters < 1:
            raise InputError(f"max_rasters must be >= 1, got {max_rasters}")
        self.max_rasters = max_rasters
        self._rasters: OrderedDict[Path, LayerRaster] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, path: Path) -> LayerRaster:
        """The raster at ``path`` as it is now (read again when the file changed).

        Raises
        ------
        NotFoundError
            If the file is not there.
        ProductBusyError
            If it cannot be read now, or changed while it was read.
        RunDataError
            If it is not a north-up grid of square cells.
        """
        stamp = file_stamp(path)
        with self._lock:
            cached = self._rasters.get(path)
            if cached is not None and cached.stamp == stamp:
                self._rasters.move_to_end(path)
                return cached
            raster = _load(path, stamp)
            if file_stamp(path) != stamp:
                raise _busy(path, "it changed while it was read")
            self._rasters[path] = raster
            self._rasters.move_to_end(path)
            while len(self._rasters) > self.max_rasters:
                self._rasters.popitem(last=False)
            return raster


def feature_block(summary: dict[str, Any], cell_m: float) -> int:
    """The cells of the DEM averaged into one cell of the feature-class grid: the flight's
    coarse science level's block, ``ceil(√2 F / 256)`` for a footprint ``F`` cells on a side
    (the mean GSD times the frame's longer side, ``summary.json``'s ``camera``), so the
    classes are those of the grid the flight rated its frames on; 1 when the summary does not
    say.

    Examples
    --------
    >>> feature_block({"camera": {"width": 1024, "height": 1024, "gsd_m": {"mean": 2.58}}}, 5.47)
    3
    """
    camera: Any = summary.get("camera")
    try:
        side_m = float(camera["gsd_m"]["mean"]) * max(int(camera["width"]), int(camera["height"]))
    except (KeyError, TypeError, ValueError):
        return 1
    if not (math.isfinite(side_m) and side_m > 0 and cell_m > 0):
        return 1
    return max(1, math.ceil(math.sqrt(2.0) * side_m / cell_m / _COARSE_MAX_CELLS))


def _features(raster: LayerRaster, block: int) -> tuple[NDArray[np.uint8], int]:
    """The raster's feature classes on its grid averaged over ``block`` cells (cached)."""
    with raster.lock:
        if raster.features is not None and raster.features[1] == block:
            return raster.features
        scan = _scan(raster.path, block)
        if file_stamp(raster.path) != raster.stamp:
            raise _busy(raster.path, "it changed while it was read")
        small = _mean(scan.total, scan.count)
        dem = Dem(small.astype(np.float64), scan.transform @ Affine.scale(block))
        classes = morphometry.features(
            dem,
            size=int(FEATURE_PARAMETERS["size"]),
            slope_tolerance=FEATURE_PARAMETERS["slope_tolerance"],
            curvature_tolerance=FEATURE_PARAMETERS["curvature_tolerance"],
        ).classes
        raster.features = (classes, block)
        return raster.features


def tile_centres_m(z: int, x: int, y: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The flight-plane x of a tile's pixel columns' centres and y of its rows' centres.

    Returns
    -------
    xs : ndarray of shape (256,)
        East, metres, left to right.
    ys : ndarray of shape (256,)
        North, metres, top to bottom (decreasing).

    Examples
    --------
    >>> xs, ys = tile_centres_m(0, 0, -1)
    >>> float(xs[0]), float(ys[0]), float(ys[-1])
    (0.5, 255.5, 0.5)
    """
    m = 2.0**-z
    i = np.arange(TILE_PX, dtype=np.float64) + 0.5
    return (TILE_PX * x + i) * m, -(TILE_PX * y + i) * m


def _level(raster: LayerRaster, z: int) -> int:
    """The pyramid level a tile at zoom ``z`` is sampled from: the coarsest whose cell is no
    wider than a tile pixel."""
    ratio = 2.0**-z / raster.cell_m
    if ratio < 2.0:
        return 0
    return min(math.floor(math.log2(ratio)), raster.top_level)


def _indices(
    raster: LayerRaster, z: int, x: int, y: int, cell_m: float, shape: tuple[int, int]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_]]:
    """Row and column of each tile pixel's centre on a grid of ``cell_m`` cells from the
    raster's corner, and which fall inside ``shape``."""
    xs, ys = tile_centres_m(z, x, y)
    t = raster.transform
    cols = np.floor((xs - t.c) / cell_m).astype(np.int64)
    rows = np.floor((t.f - ys) / cell_m).astype(np.int64)
    return rows, cols, (rows >= 0) & (rows < shape[0]), (cols >= 0) & (cols < shape[1])


def _sample(
    grid: NDArray[Any],
    rows: NDArray[np.int64],
    cols: NDArray[np.int64],
    in_r: NDArray[np.bool_],
    in_c: NDArray[np.bool_],
    fill: Any,
    offset: tuple[int, int] = (0, 0),
) -> NDArray[Any]:
    """``grid[rows, cols]`` over the tile (``fill`` outside), ``offset`` the grid's origin."""
    out = np.full((TILE_PX, TILE_PX), fill, grid.dtype)
    if in_r.any() and in_c.any():
        r = rows[in_r] - offset[0]
        c = cols[in_c] - offset[1]
        out[np.ix_(in_r, in_c)] = grid[np.ix_(r, c)]
    return out


def tile_values(raster: LayerRaster, z: int, x: int, y: int) -> NDArray[np.float32]:
    """A tile's values: at each pixel's centre, the mean of the valid cells of the pyramid
    level's block holding it (level 0: the cell itself); NaN outside the raster or where no
    cell is valid.

    Raises
    ------
    ProductBusyError
        If the file cannot be read now, or changed since the raster was cached.
    """
    level = _level(raster, z)
    k = 2**level
    shape_l = (-(-raster.shape[0] // k), -(-raster.shape[1] // k))
    rows, cols, in_r, in_c = _indices(raster, z, x, y, raster.cell_m * k, shape_l)
    if level in raster.levels:
        return _sample(raster.levels[level], rows, cols, in_r, in_c, np.nan)
    if not (in_r.any() and in_c.any()):
        return np.full((TILE_PX, TILE_PX), np.nan, np.float32)
    r0, r1 = int(rows[in_r].min()), int(rows[in_r].max()) + 1
    c0, c1 = int(cols[in_c].min()), int(cols[in_c].max()) + 1
    width = min(c1 * k, raster.shape[1]) - c0 * k
    height = min(r1 * k, raster.shape[0]) - r0 * k
    window = Window(c0 * k, r0 * k, width, height)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(raster.path) as src:
                band = src.read(1, window=window)
                nodata = src.nodatavals[0]
    except RasterioError as exc:
        raise _busy(raster.path, str(exc)) from None
    if file_stamp(raster.path) != raster.stamp:
        raise _busy(raster.path, "it changed since it was read")
    block = band.astype(np.float32, copy=False)
    if nodata is not None and not math.isnan(nodata):
        block = np.where(band == nodata, np.float32(np.nan), block)
    if k > 1:
        block = _block_mean(block, k)
    return _sample(block, rows, cols, in_r, in_c, np.nan, (r0, c0))


def feature_tile(
    classes: NDArray[np.uint8], raster: LayerRaster, block: int, z: int, x: int, y: int
) -> NDArray[np.uint8]:
    """A tile of class codes: the class of the cell holding each pixel's centre (0 outside)."""
    rows, cols, in_r, in_c = _indices(raster, z, x, y, raster.cell_m * block, classes.shape)
    return _sample(classes, rows, cols, in_r, in_c, morphometry.FEATURE_NODATA)


def dem_rgba(values: NDArray[np.floating[Any]], low: float, high: float) -> NDArray[np.uint8]:
    """Heights in the DEM's colour ramp (:data:`DEM_RAMP`) over ``[low, high]``, transparent
    where NaN.

    Returns
    -------
    ndarray of shape values.shape + (4,), uint8
    """
    v = np.asarray(values, np.float64)
    span = high - low
    frac = np.clip((v - low) / span, 0.0, 1.0) if span > 0 else np.zeros_like(v)
    stops = np.array([s for s, _ in DEM_RAMP])
    out = np.zeros((*v.shape, 4), np.uint8)
    for channel in range(3):
        ramp = np.array([rgb[channel] for _, rgb in DEM_RAMP], np.float64)
        out[..., channel] = np.round(np.interp(np.nan_to_num(frac), stops, ramp))
    out[..., 3] = np.where(np.isfinite(v), 255, 0)
    return out


def _grey_rgba(values: NDArray[np.float32], low: float, high: float) -> NDArray[np.uint8]:
    v = np.asarray(values, np.float64)
    span = high - low
    frac = np.clip((v - low) / span, 0.0, 1.0) if span > 0 else np.zeros_like(v)
    grey = np.round(255.0 * np.nan_to_num(frac)).astype(np.uint8)
    out = np.repeat(grey[..., None], 4, axis=-1)
    out[..., 3] = np.where(np.isfinite(v), 255, 0)
    return out


def _feature_rgba(classes: NDArray[np.uint8]) -> NDArray[np.uint8]:
    out = np.zeros((*classes.shape, 4), np.uint8)
    out[..., :3] = morphometry.feature_rgb(classes)
    out[..., 3] = np.where(classes == morphometry.FEATURE_NODATA, 0, 255)
    return out


def _png(image: NDArray[np.uint8]) -> bytes:
    buf = io.BytesIO()
    mode = {2: "L", 3: "RGBA"}[image.ndim]
    Image.fromarray(image, mode=mode).save(buf, format="PNG", compress_level=3)
    return buf.getvalue()


def _npy(values: NDArray[Any]) -> bytes:
    buf = io.BytesIO()
    np.save(buf, values, allow_pickle=False)
    return buf.getvalue()


def _hex(rgb: Sequence[int]) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb)


def _summary(run_dir: Path) -> dict[str, Any]:
    """The run's summary as a dict (empty when it cannot be read: the layers do without)."""
    try:
        value = json.loads((run_dir / SUMMARY_FILE).read_bytes())
    except (OSError, ValueError):
        return {}
    return value if isinstance(value, dict) else {}


def _version(stamp: FileStamp) -> str:
    return f"{stamp.mtime_ns:x}-{stamp.size:x}"


def layer_list(cache: LayerCache, run_id: str, run_dir: Path) -> dict[str, Any]:
    """The map layers a run has, and those it lacks with why (``GET /layers``)."""
    layers: list[dict[str, Any]] = []
    missing: list[dict[str, str]] = []
    summary = _summary(run_dir)
    for name, filename in LAYER_FILES.items():
        try:
            raster = cache.get(run_dir / filename)
        except NotFoundError as exc:
            missing.append({"name": name, "reason": str(exc)})
            continue
        entry: dict[str, Any] = {
            "name": name,
            "file": filename,
            "version": _version(raster.stamp),
            "bounds_m": list(raster.bounds_m),
            "shape": list(raster.shape),
            "cell_m": raster.cell_m,
            "zoom": [ZOOM_MIN, ZOOM_MAX],
            "tile_px": TILE_PX,
        }
        if name == "dem":
            entry |= {
                "title": "DEM mosaic",
                "unit": "m above the datum",
                "range": None if raster.value_range is None else list(raster.value_range),
                "ramp": [[s, _hex(rgb)] for s, rgb in DEM_RAMP],
            }
        elif name == "ortho":
            entry |= {
                "title": "ortho-mosaic",
                "unit": "fraction of full scale",
                "range": None if raster.display_range is None else list(raster.display_range),
                "value_range": None if raster.value_range is None else list(raster.value_range),
            }
        else:
            block = feature_block(summary, raster.cell_m)
            entry |= {
                "title": "terrain feature classes",
                "cell_m": raster.cell_m * block,
                "block_cells": block,
                "parameters": dict(FEATURE_PARAMETERS),
                "classes": [
                    {"code": code, "name": cname, "colour": _hex(morphometry.FEATURE_COLOURS[code])}
                    for code, cname in morphometry.FEATURE_NAMES.items()
                ],
            }
        layers.append(entry)
    return {"run": run_id, "layers": layers, "missing": missing}


def render_tile(
    cache: LayerCache, run_dir: Path, layer: str, z: int, x: int, y: int, values: bool
) -> tuple[bytes, str]:
    """A tile of a layer: a PNG, or with ``values`` the tile's numbers as ``.npy`` (float32
    for the DEM and the ortho-mosaic, uint8 class codes for the features).

    Raises
    ------
    NotFoundError
        An unknown layer, a zoom out of range, or a run without the layer's file.
    ProductBusyError
        The file cannot be read now.
    """
    if layer not in LAYER_FILES:
        raise NotFoundError(f"no layer {layer[:60]!r} (layers: {', '.join(LAYER_FILES)})")
    if not ZOOM_MIN <= z <= ZOOM_MAX:
        raise NotFoundError(f"no zoom {z}: tiles are served from zoom {ZOOM_MIN} to {ZOOM_MAX}")
    raster = cache.get(run_dir / LAYER_FILES[layer])
    if layer == "features":
        block = feature_block(_summary(run_dir), raster.cell_m)
        classes, block = _features(raster, block)
        codes = feature_tile(classes, raster, block, z, x, y)
        if values:
            return _npy(codes), "application/octet-stream"
        return _png(_feature_rgba(codes)), "image/png"
    tile = tile_values(raster, z, x, y)
    if values:
        return _npy(tile), "application/octet-stream"
    if layer == "dem":
        low, high = raster.value_range or (0.0, 1.0)
        return _png(dem_rgba(tile, low, high)), "image/png"
    low, high = raster.display_range or (0.0, 1.0)
    return _png(_grey_rgba(tile, low, high)), "image/png"


# ---------------------------------------------------------------------- received products


@dataclass(frozen=True)
class CodestreamLayers:
    """The quality layers of a (possibly cut) ILP JPEG 2000 codestream.

    Attributes
    ----------
    total : int
        Layers the codestream has (its COD marker's count).
    ends : tuple of int
        ``ends[k]``: the byte offset where layer ``k`` ends, for each layer whose tile-parts
        (one per tile and layer, docs/codec.md) are all within the bytes read; their number is
        the layers received.
    """

    total: int
    ends: tuple[int, ...]

    @property
    def received(self) -> int:
        """Whole layers held."""
        return len(self.ends)


def codestream_layers(data: bytes) -> CodestreamLayers:
    """Count the whole quality layers of a codestream's first bytes.

    The codec writes one tile-part per tile and quality layer (its TPsot is the layer), the
    layers one after the other (docs/codec.md); a layer is whole when every tile's part of it
    ends within the bytes given. Only the markers are read: the main header, then each SOT.

    Parameters
    ----------
    data : bytes
        The codestream's bytes held (a prefix of it, or all of it).

    Raises
    ------
    InputError
        If the bytes are not a JPEG 2000 codestream with SIZ and COD markers.
    """
    if data[:2] != b"\xff\x4f":
        raise InputError("not a JPEG 2000 codestream (no SOC marker)")
    pos, n_tiles, n_layers = 2, None, None
    while pos + 4 <= len(data):
        marker, seg_len = struct.unpack_from(">HH", data, pos)
        if marker == _SOT:
            break
        if marker >> 8 != 0xFF:
            raise InputError(f"corrupt JPEG 2000 main header at byte {pos}")
        seg = data[pos : pos + 2 + seg_len]
        if marker == _SIZ and len(seg) >= 38:
            xs, ys, _, _, xt, yt, xto, yto = struct.unpack_from(">8I", seg, 6)
            if xt == 0 or yt == 0:
                raise InputError("corrupt JPEG 2000 SIZ marker: tiles of no size")
            n_tiles = -(-(xs - xto) // xt) * -(-(ys - yto) // yt)
        elif marker == _COD and len(seg) >= 8:
            n_layers = struct.unpack_from(">H", seg, 6)[0]
        pos += 2 + seg_len
    if n_tiles is None or n_layers is None:
        raise InputError("JPEG 2000 main header without SIZ and COD markers")
    whole = [0] * n_layers
    ends = [0] * n_layers
    while pos + 12 <= len(data):
        marker, _, _, psot, part, _ = struct.unpack_from(">HHHIBB", data, pos)
        if marker != _SOT or psot < 14:  # EOC, or a last tile-part to the end (not ILP's)
            break
        end = pos + psot
        if end > len(data):
            break
        if part < n_layers:
            whole[part] += 1
            ends[part] = max(ends[part], end)
        pos = end
    received = 0
    while received < n_layers and whole[received] == n_tiles:
        received += 1
    return CodestreamLayers(n_layers, tuple(ends[:received]))


_FRAME_ID = re.compile(r"frame-([0-9]{1,9})/(image|pose|meta)")
_DEM_ID = re.compile(r"dem/r([0-9]{1,6})c([0-9]{1,6})")
_KINDS = {"image": "image", "pose": "pose", "meta": "metadata"}


def _kind(product_id: str) -> tuple[str, int | None]:
    """A product's kind (``image``, ``pose``, ``metadata``, ``dem_tile``, ``other``) and its
    frame."""
    m = _FRAME_ID.fullmatch(product_id)
    if m:
        return _KINDS[m.group(2)], int(m.group(1))
    if _DEM_ID.fullmatch(product_id):
        return "dem_tile", None
    return "other", None


def product_key(product_id: str) -> str:
    """The name of a product in a URL: its id with ``/`` as ``.`` (``frame-00003.image``)."""
    return product_id.replace("/", ".")


class GroundReader:
    """A ground folder read for the shell: its receiver and the layers of its products.

    The layers of a product's verified bytes are counted once per verified prefix (its
    digest), since a list of a long flight's ground reads every codestream.
    """

    def __init__(self) -> None:
        self._layers: OrderedDict[tuple[Path, str, str], CodestreamLayers | None] = OrderedDict()
        self._lock = threading.Lock()

    def open(self, run_dir: Path) -> tuple[Receiver, dict[str, ProductRecord]]:
        """The run's receiver (only read from) and its products by key.

        Raises
        ------
        NotFoundError
            If the run has no ground folder.
        RunDataError
            If an index of it cannot be read.
        """
        ground = run_dir / GROUND_DIR
        if not ground.is_dir():  # checked first: a receiver creates its folder
            raise NotFoundError(
                f"run {run_dir.name!r} has no {GROUND_DIR}/ folder: nothing received"
            )
        try:
            receiver = Receiver(ground, ReceiverConfig(durable=False))
        except InputError as exc:
            raise RunDataError(f"run {run_dir.name!r}: {GROUND_DIR}/: {exc}") from None
        return receiver, {product_key(pid): r for pid, r in receiver.products().items()}

    def layers(self, receiver: Receiver, record: ProductRecord) -> CodestreamLayers | None:
        """The quality layers of a product's verified bytes (None: none, or no codestream)."""
        if record.verified_bytes == 0:
            return None
        key = (receiver.root, record.product_id, record.verified_sha256)
        with self._lock:
            if key in self._layers:
                self._layers.move_to_end(key)
                return self._layers[key]
        try:
            found: CodestreamLayers | None = codestream_layers(receiver.read(record.product_id))
        except (OSError, InputError):
            found = None
        with self._lock:
            self._layers[key] = found
            while len(self._layers) > 20_000:
                self._layers.popitem(last=False)
        return found


def _receipts(index: RecordIndex | None) -> tuple[dict[str, dict[str, float]], dict[int, float]]:
    """From the record: per product the flight time of its first verified bytes
    (``first_s``), of its complete receipt (``complete_s``) and of its last report
    (``last_s``); and each frame's acquisition time."""
    times: dict[str, dict[str, float]] = {}
    frames: dict[int, float] = {}
    if index is None:
        return times, frames
    for entry in index.entries:
        if entry.kind == "frame_acquired" and entry.frame is not None:
            frames.setdefault(entry.frame, entry.t_s)
        elif entry.kind == "product_received":
            doc = json.loads(entry.json)
            t = times.setdefault(str(doc["product_id"]), {})
            verified, total = int(doc["verified_bytes"]), int(doc["total_bytes"])
            if verified > 0:
                t.setdefault("first_s", entry.t_s)
            if verified == total:
                t.setdefault("complete_s", entry.t_s)
            t["last_s"] = entry.t_s
    return times, frames


def _record_or_none(records: RecordCache, run_dir: Path) -> RecordIndex | None:
    if not (run_dir / RECORD_FILE).is_file():
        return None
    return records.get(run_dir / RECORD_FILE)


def received_products(
    ground: GroundReader, run_dir: Path, index: RecordIndex | None
) -> list[dict[str, Any]]:
    """What the ground holds of each product (``GET /received``), by kind, frame and id.

    Each: ``key`` (its name in URLs), ``product_id``, ``kind``, ``frame`` (None for a DEM
    tile), ``layers_received``, ``layers_total`` (a pose or metadata is one layer; None for a
    codestream of which nothing is verified), ``layer_bytes`` (a codestream's: the size of
    the decodable codestream of its first k layers, EOC marker included, for each whole layer
    held; empty for the others), ``total_bytes`` (as offered),
    ``received_bytes``, ``verified_bytes``, ``complete``, and from the record (None without
    one): ``first_s`` (flight time of its first verified bytes), ``complete_s`` and
    ``last_s`` (its last report).

    Raises
    ------
    NotFoundError
        If the run has no ground folder.
    """
    receiver, held = ground.open(run_dir)
    times, _ = _receipts(index)
    order = {"image": 0, "pose": 1, "metadata": 2, "dem_tile": 3, "other": 4}
    out: list[dict[str, Any]] = []
    for key, r in held.items():
        kind, frame = _kind(r.product_id)
        complete = r.verified_bytes == r.total_size
        ends: list[int] = []
        if kind in _LAYERED:
            layers = ground.layers(receiver, r)
            got, total = (0, None) if layers is None else (layers.received, layers.total)
            ends = [] if layers is None else [end + len(_EOC) for end in layers.ends]
        else:
            got, total = int(complete), 1
        t = times.get(r.product_id, {})
        out.append({
            "key": key,
            "product_id": r.product_id,
            "kind": kind,
            "frame": frame,
            "layers_received": got,
            "layers_total": total,
            "layer_bytes": ends,
            "total_bytes": r.total_size,
            "received_bytes": sum(b - a for a, b in r.held),
            "verified_bytes": r.verified_bytes,
            "complete": complete,
            "first_s": t.get("first_s"),
            "complete_s": t.get("complete_s"),
            "last_s": t.get("last_s"),
        })  # fmt: skip
    out.sort(key=lambda p: (order[p["kind"]], p["frame"] or 0, p["product_id"]))
    return out


def _held(ground: GroundReader, run_dir: Path, key: str) -> tuple[Receiver, ProductRecord]:
    receiver, held = ground.open(run_dir)
    record = held.get(key)
    if record is None:
        shown = repr(key) if len(key) <= 60 else repr(key[:57] + "...")
        raise NotFoundError(f"the ground of run {run_dir.name!r} holds no product {shown}")
    return receiver, record


def _layers_param(params: dict[str, str], received: int) -> int:
    text = params.get("layers")
    if text is None:
        return received
    if re.fullmatch(r"[0-9]{1,3}", text) is None:
        raise InputError(f"layers must be a whole number of layers, got {text[:60]!r}")
    n = int(text)
    if not 1 <= n <= received:
        raise InputError(
            f"layers must be from 1 to {received} (the whole layers the ground holds), got {n}"
        )
    return n


def preview(ground: GroundReader, run_dir: Path, key: str, params: dict[str, str]) -> bytes:
    """A received frame or DEM tile decoded at its first N quality layers, as a PNG.

    The verified bytes are cut after layer N and closed with an EOC marker (a valid
    codestream, docs/codec.md), then decoded by :mod:`ilp.codec`. A frame is its 8-bit samples
    as decoded (the square-root companded codes the flight encodes; a 16-bit codestream is
    scaled to 8 bits); a DEM tile its heights in :data:`DEM_RAMP` over the tile's own range,
    transparent where it has no data.

    Raises
    ------
    NotFoundError
        An unknown product, one that is not an image or DEM tile, or one with no whole layer.
    InputError
        ``layers`` not from 1 to the layers held.
    """
    receiver, record = _held(ground, run_dir, key)
    kind, _ = _kind(record.product_id)
    if kind not in _LAYERED:
        raise NotFoundError(f"product {record.product_id!r} is a {kind}: it has no picture")
    layers = ground.layers(receiver, record)
    if layers is None or layers.received == 0:
        raise NotFoundError(f"the ground holds no whole quality layer of {record.product_id!r}")
    n = _layers_param(params, layers.received)
    data = receiver.read(record.product_id)[: layers.ends[n - 1]] + _EOC
    try:
        if kind == "dem_tile":
            heights = codec.decode_dem(data)
            finite = heights[np.isfinite(heights)]
            low, high = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
            return _png(dem_rgba(heights, low, high))
        samples = codec.decode(data)
    except InputError as exc:
        raise RunDataError(f"product {record.product_id!r} does not decode: {exc}") from None
    if samples.dtype == np.uint16:
        bits = int(codec.read_metadata(data).get("bits", 16))
        samples = np.clip(np.round(samples / (2**bits - 1) * 255.0), 0, 255).astype(np.uint8)
    return _png(samples.astype(np.uint8))


def download(ground: GroundReader, run_id: str, run_dir: Path, key: str) -> tuple[bytes, str, str]:
    """A received product's verified bytes as the ground holds them, its media type and the
    file name the server gives it (``<run>_<product>.j2k`` or ``.json``).

    Raises
    ------
    NotFoundError
        An unknown product, or one of which nothing is verified.
    """
    receiver, record = _held(ground, run_dir, key)
    if record.verified_bytes == 0:
        raise NotFoundError(f"the ground holds no verified bytes of {record.product_id!r}")
    kind, _ = _kind(record.product_id)
    suffix, media = {
        "image": (".j2k", "application/octet-stream"),
        "dem_tile": (".j2k", "application/octet-stream"),
        "pose": (".json", "application/json"),
        "metadata": (".json", "application/json"),
    }.get(kind, (".bin", "application/octet-stream"))
    name = _SAFE.sub("_", f"{run_id}_{record.product_id.replace('/', '_')}")[:120] + suffix
    return receiver.read(record.product_id), media, name


# ---------------------------------------------------------------------- evaluation


def _stats(values: Sequence[float]) -> dict[str, float | int | None]:
    if not values:
        return {"count": 0, "median": None, "p90": None, "max": None}
    v = np.asarray(values, np.float64)
    return {
        "count": int(v.size),
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "max": float(v.max()),
    }


def downlink_latency(index: RecordIndex, summary: dict[str, Any]) -> dict[str, Any]:
    """Per product kind, the flight seconds from acquisition to the ground's first verified
    bytes (``first_s``: for an image its base layer, the summary's ``latency_s``) and to its
    complete receipt (``complete_s``), from the record's ``frame_acquired`` and
    ``product_received`` messages.

    A frame's products (image, pose, metadata) are acquired with the frame; the DEM tiles are
    cut when the frames are over, so theirs count from the last frame. ``products`` is how
    many there are: three per frame of the record; for the DEM tiles the record names only
    those the ground received, so their number is ``summary.json``'s ``downlink.products``
    less the frames' (None without it).
    """
    times, frames = _receipts(index)
    last_frame_s = max(frames.values()) if frames else None
    kinds: dict[str, dict[str, Any]] = {}
    for kind in _LATENCY_KINDS:
        first: list[float] = []
        complete: list[float] = []
        received = whole = 0
        for pid, t in times.items():
            k, frame = _kind(pid)
            if k != kind:
                continue
            acquired = frames.get(frame) if frame is not None else last_frame_s
            if "first_s" in t:
                received += 1
                if acquired is not None:
                    first.append(t["first_s"] - acquired)
            if "complete_s" in t:
                whole += 1
                if acquired is not None:
                    complete.append(t["complete_s"] - acquired)
        products: int | None = len(frames) if kind != "dem_tile" else None
        if kind == "dem_tile":
            total = (summary.get("downlink") or {}).get("products")
            if isinstance(total, int) and total >= 3 * len(frames):
                products = total - 3 * len(frames)
        kinds[kind] = {
            "products": products,
            "received": received,
            "complete": whole,
            "never_received": None if products is None else max(products - received, 0),
            "never_complete": None if products is None else max(products - whole, 0),
            "first_s": _stats(first),
            "complete_s": _stats(complete),
        }
    return {
        "available": True,
        "source": f"{RECORD_FILE}: frame_acquired and product_received",
        "frames": len(frames),
        "dem_tiles_from_s": last_frame_s,
        "kinds": kinds,
    }


RANKING_FILE = "truth/richness_ranking.json"
"""The ranking of a run's richness against the truth, in its folder (``ilp.sim.ranking``'s
``RANKING_FILE``; not imported: the shell does not load the simulator)."""
_RANKING_SCHEMA = "ilp.richness_ranking"
_SCIENCE_FILE = "science.json"
RANKING_MISSING = (
    f"not in the run record: the run folder holds no {RANKING_FILE} (the truth science score "
    "per frame needs the terrain rebuilt from the run's scenario, which `ilp fly` does not "
    "spend; `ilp evaluate richness RUN` computes it after the flight)"
)
"""Why the evaluation has no ranking of richness against the truth (what follows it says
whether it can be computed)."""
EVALUATE_MODULE = "ilp.cli"
"""The module ``python -m`` runs ``evaluate richness RUN`` with (the CLI; not imported)."""
RANKING_TIMEOUT_S = 600.0
"""Longest a ranking may take, seconds (12–36 s on a default 120-frame flight)."""
#: Lines of a failed ranking's stderr its error gives.
_STDERR_TAIL = 4


def _sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def rankable(run_dir: Path) -> tuple[int, str] | None:
    """Why a run's richness cannot be ranked against the truth, as (HTTP status, reason), or
    None when ``ilp evaluate richness`` may try: 404 without ``science.json`` (nothing was
    rated on board), 422 for a run whose summary names no scenario file (no simulated terrain
    to rebuild: a hardware gondola's run, or a flight flown from Python without one)."""
    if not (run_dir / _SCIENCE_FILE).is_file():
        return 404, (
            f"run {run_dir.name!r} has no {_SCIENCE_FILE}: no frame was rated on board, "
            "so there is no richness to rank"
        )
    scenario = _summary(run_dir).get("scenario")
    file = scenario.get("file") if isinstance(scenario, dict) else None
    if not isinstance(file, str) or not file:
        return 422, (
            f"run {run_dir.name!r} was not flown from a scenario file (summary.json's "
            "scenario.file is null): there is no simulated terrain to rebuild the truth from "
            "(a hardware flight has none)"
        )
    return None


def _finite_or_none(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


def richness_ranking(run_dir: Path) -> dict[str, Any]:
    """The evaluation's ``richness_ranking``: ``truth/richness_ranking.json``'s figures
    (``available: true``, ``spearman_rho``, ``kendall_tau``, ``frames``, ``pairs`` of
    ``{frame, richness, truth}``, the scenario it was rebuilt from, when and in how long),
    or ``available: false`` with the ``reason`` and whether it can be computed
    (``computable``; ``compute`` the request that does). A ranking made before
    ``science.json`` last changed is not given (stale)."""
    why = rankable(run_dir)
    missing: dict[str, Any] = {
        "available": False,
        "computable": why is None,
        "compute": None if why is not None else "POST /api/runs/{id}/evaluation/ranking",
    }
    path = run_dir / RANKING_FILE
    if not path.is_file():
        reason = RANKING_MISSING
        reason += ", and it cannot be: " + why[1] if why else "; it can be computed"
        return {**missing, "reason": reason}
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(doc, dict) or doc.get("schema") != _RANKING_SCHEMA:
            raise ValueError(f"not an {_RANKING_SCHEMA} document")
        pairs = [
            {"frame": int(p["frame"]), "richness": float(p["richness"]), "truth": float(p["truth"])}
            for p in doc["pairs"]
        ]
        science = run_dir / _SCIENCE_FILE
        stale = science.is_file() and doc.get("science_sha256") != _sha256_file(science)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return {**missing, "reason": f"{RANKING_FILE} cannot be read ({exc}); compute it again"}
    if stale:
        return {
            **missing,
            "reason": f"{RANKING_FILE} ranks an older {_SCIENCE_FILE} than the run's (its "
            "SHA-256 differs): compute it again",
        }
    return {
        "available": True,
        "source": RANKING_FILE,
        "spearman_rho": _finite_or_none(doc.get("spearman_rho")),
        "kendall_tau": _finite_or_none(doc.get("kendall_tau")),
        "frames": len(pairs),
        "frames_rated": doc.get("frames_rated"),
        "skipped": doc.get("skipped") or {},
        "pairs": pairs,
        "note": doc.get("note"),
        "scenario": doc.get("scenario"),
        "created_utc": doc.get("created_utc"),
        "elapsed_s": doc.get("elapsed_s"),
    }


def _stderr_tail(data: bytes) -> str:
    """What a failed ``ilp evaluate`` said: its stderr's last lines, never a traceback (only
    its last line, the exception, if the interpreter printed one)."""
    text = data.decode("utf-8", "replace")
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    if "Traceback (most recent call last):" in text:
        lines = lines[-1:]
    tail = lines[-_STDERR_TAIL:]
    return " | ".join(line.removeprefix("error: ") for line in tail) or "it said nothing"


async def compute_ranking(
    run_dir: Path, *, python: str = sys.executable, timeout_s: float = RANKING_TIMEOUT_S
) -> None:
    """Run ``python -m ilp.cli evaluate richness RUN_DIR`` to its end (it writes
    ``truth/richness_ranking.json``), in a process of its own: the shell never imports the
    simulator. Only ``run_dir``, a path the server found, is on its command line (absolute, so
    never taken for an option); relative scenario paths resolve from the server's folder.

    Raises
    ------
    RankingError
        422 with its error when the command refuses the run (exit status 2: the scenario
        missing or not the one flown), 500 when it fails otherwise or takes longer than
        ``timeout_s`` (it is killed).
    """
    argv = [python, "-m", EVALUATE_MODULE, "evaluate", "richness", str(run_dir.resolve())]
    proc = await asyncio.create_subprocess_exec(
        *argv,
        stdin=asyncio.subprocess.DEVNULL,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    try:
        _, err = await asyncio.wait_for(proc.communicate(), timeout_s)
    except TimeoutError:
        raise RankingError(
            500, f"ilp evaluate richness took longer than {timeout_s:g} s and was stopped"
        ) from None
    finally:
        if proc.returncode is None:  # timed out, or the request was cancelled
            proc.kill()
            await proc.wait()
    if proc.returncode == 2:
        raise RankingError(422, f"the run cannot be ranked: {_stderr_tail(err)}")
    if proc.returncode != 0:
        raise RankingError(
            500,
            f"ilp evaluate richness ended with exit status {proc.returncode}: " + _stderr_tail(err),
        )


def evaluation(run_dir: Path, index: RecordIndex | None) -> dict[str, Any]:
    """The evaluation figures the server computes (``GET /evaluation``): ``latency``
    (:func:`downlink_latency`, or ``available: false`` and the reason) and
    ``richness_ranking`` (:func:`richness_ranking`)."""
    latency: dict[str, Any]
    if index is None:
        latency = {
            "available": False,
            "reason": f"not in the run record: the run has no flight record ({RECORD_FILE})",
        }
    else:
        latency = downlink_latency(index, _summary(run_dir))
        if not any(k["received"] for k in latency["kinds"].values()):
            latency = {
                "available": False,
                "reason": "not in the run record: it holds no product_received message "
                "(no downlink, or nothing reached the ground)",
            }
    return {
        "run": run_dir.name,
        "latency": latency,
        "richness_ranking": richness_ranking(run_dir),
    }


# ---------------------------------------------------------------------- the routes


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


def products_routes(
    runs_dir: Path,
    *,
    records: RecordCache | None = None,
    python: str = sys.executable,
    ranking_timeout_s: float = RANKING_TIMEOUT_S,
) -> APIRouter:
    """The routes of a run's products (docs/shell.md), on the runs folder ``runs_dir``.

    Errors: 400 for a bad parameter, 404 for a run, layer, zoom or product that is not there
    (raised as :class:`NotFoundError` and :class:`InputError`, answered by the application's
    handlers), 503 for a raster being written. ``POST /evaluation/ranking`` runs ``python``
    (this interpreter by default) for at most ``ranking_timeout_s``; 409 while the run's
    ranking is already being computed, 404/422 for a run that cannot be ranked
    (:func:`rankable`, :func:`compute_ranking`), 500 when it fails. ``records`` is the
    application's cache of the flight records, so each is indexed once for every route (a
    cache of its own when not given).
    """
    router = APIRouter()
    layers = LayerCache()
    records = records if records is not None else RecordCache()
    ground = GroundReader()
    ranking_since: dict[Path, float] = {}  # the runs whose ranking runs now: since when

    @router.get("/api/runs/{run_id}/layers")
    def get_layers(request: Request, run_id: str) -> Response:
        _query(request, ())
        try:
            return JSONResponse(layer_list(layers, run_id, find_run(runs_dir, run_id)))
        except ProductBusyError as exc:
            return _error(503, str(exc))

    @router.get("/api/runs/{run_id}/layers/{layer}/{z}/{x}/{y}.png")
    def get_tile(request: Request, run_id: str, layer: str, z: str, x: str, y: str) -> Response:
        params = _query(request, ("format", "v"))
        form = params.get("format", "png")
        if form not in ("png", "values"):
            raise InputError(f"format must be png or values, got {form[:60]!r}")
        zi, xi, yi = _tile_int("z", z), _tile_int("x", x), _tile_int("y", y)
        run_dir = find_run(runs_dir, run_id)
        try:
            data, media = render_tile(layers, run_dir, layer, zi, xi, yi, form == "values")
        except ProductBusyError as exc:
            return _error(503, str(exc))
        return Response(data, media_type=media)

    @router.get("/api/runs/{run_id}/received")
    def get_received(request: Request, run_id: str) -> JSONResponse:
        _query(request, ())
        run_dir = find_run(runs_dir, run_id)
        if not (run_dir / GROUND_DIR).is_dir():
            # Nothing received is a state of the run, not an error: said, with an empty list.
            reason = f"run {run_id!r} has no {GROUND_DIR}/ folder: nothing received"
            return JSONResponse({"run": run_id, "products": [], "reason": reason})
        products = received_products(ground, run_dir, _record_or_none(records, run_dir))
        return JSONResponse({"run": run_id, "products": products, "reason": None})

    @router.get("/api/runs/{run_id}/received/{key}/preview.png")
    def get_preview(request: Request, run_id: str, key: str) -> Response:
        params = _query(request, ("layers",))
        data = preview(ground, find_run(runs_dir, run_id), key, params)
        return Response(data, media_type="image/png")

    @router.get("/api/runs/{run_id}/received/{key}/download")
    def get_download(request: Request, run_id: str, key: str) -> Response:
        _query(request, ())
        data, media, name = download(ground, run_id, find_run(runs_dir, run_id), key)
        return Response(
            data,
            media_type=media,
            headers={"Content-Disposition": f'attachment; filename="{name}"'},
        )

    @router.get("/api/runs/{run_id}/evaluation")
    def get_evaluation(request: Request, run_id: str) -> JSONResponse:
        _query(request, ())
        run_dir = find_run(runs_dir, run_id)
        return JSONResponse(evaluation(run_dir, _record_or_none(records, run_dir)))

    @router.post("/api/runs/{run_id}/evaluation/ranking")
    async def post_ranking(request: Request, run_id: str) -> JSONResponse:
        _query(request, ())
        run_dir = find_run(runs_dir, run_id)
        since = ranking_since.get(run_dir)
        if since is not None:
            return _error(
                409,
                f"run {run_id!r}: its ranking against the truth is being computed "
                f"(for {time.monotonic() - since:.0f} s); wait for it",
            )
        refused = await run_in_threadpool(rankable, run_dir)
        if refused is not None:
            return _error(*refused)
        if run_dir in ranking_since:  # another request started while this one checked
            return _error(409, f"run {run_id!r}: its ranking is being computed; wait for it")
        ranking_since[run_dir] = time.monotonic()
        try:
            await compute_ranking(run_dir, python=python, timeout_s=ranking_timeout_s)
        except RankingError as exc:
            return _error(exc.status, str(exc))
        finally:
            del ranking_since[run_dir]
        body = await run_in_threadpool(evaluation, run_dir, _record_or_none(records, run_dir))
        return JSONResponse(body)

    return router
