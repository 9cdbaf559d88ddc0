"""The growing DEM mosaic and ortho-mosaic of a flight.

Tiles from :mod:`ilp.onboard.mapping.grid` are fused on one global lattice of the flight plane
(cells ``[i·cell, (i+1)·cell)`` in x and y, so every tile made on :func:`snap_bounds` bounds
falls on it). Storage is a dictionary of square chunks (``chunk_cells`` × ``chunk_cells``
cells) created as the flight reaches new ground, so the extent grows with the flight and no
memory is spent on ground never seen. At most ``max_chunks`` chunks stay in memory; beyond that
the least recently updated ones are written to ``spill_dir`` (and read back when touched or
exported) or, without a spill folder, dropped (counted in :attr:`DemMosaic.dropped_chunks`).

Heights fuse by inverse variance: ``h = Σ wᵢ hᵢ / Σ wᵢ``, ``σ = 1 / sqrt(Σ wᵢ)``,
``wᵢ = 1 / σᵢ²``. Where tiles disagree beyond their sigmas (pose errors between pairs do
that), σ is raised by the Birge ratio ``sqrt(χ² / (n - 1))`` when that exceeds 1
(``inflate_on_disagreement``). Ortho intensities fuse as the point-count weighted mean.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from numpy.typing import NDArray
from rasterio.crs import CRS
from rasterio.transform import Affine
from rasterio.windows import Window

from ilp import _validate as check
from ilp.dem import Dem
from ilp.errors import InputError
from ilp.onboard.mapping.grid import DemTile, OrthoTile, as_rasterio_crs

__all__ = ["DemMosaic", "MosaicProducts"]

_FIELDS = ("sw", "swh", "swh2", "n", "measured", "so", "si")


@dataclass(frozen=True)
class MosaicProducts:
    """The mosaic exported as rasters on one grid.

    Attributes
    ----------
    dem : DemTile
        Fused heights, sigma, validity (``filled`` = only hole-filled contributions) and the
        number of tiles per cell in ``count``; ``scatter`` holds the RMS disagreement between
        tiles (NaN with fewer than two).
    ortho : Dem
        Fused ortho intensity, float32, NaN where none.
    """

    dem: DemTile
    ortho: Dem


class _Chunk:
    __slots__ = _FIELDS

    def __init__(self, c: int) -> None:
        self.sw = np.zeros((c, c))
        self.swh = np.zeros((c, c))
        self.swh2 = np.zeros((c, c))
        self.n = np.zeros((c, c), np.uint16)
        self.measured = np.zeros((c, c), np.uint16)
        self.so = np.zeros((c, c))
        self.si = np.zeros((c, c))


def _heights(chunk: _Chunk) -> NDArray[np.float64]:
    """A chunk's fused heights (inverse-variance means; NaN where nothing was added)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(chunk.sw > 0.0, chunk.swh / chunk.sw, np.nan)


class DemMosaic:
    """A DEM and ortho mosaic that grows as tiles are added.

    Parameters
    ----------
    cell_m : float
        Cell size, metres; every tile added must have it.
    crs : rasterio or pyproj CRS, optional
        The flight-plane CRS (:func:`ilp.mars.flight_plane_crs`); tiles must match it.
    chunk_cells : int
        Side of a storage chunk, cells.
    max_chunks : int
        Chunks kept in memory (each holds 7 arrays of ``chunk_cells²``, ~3.7 MB at 256).
    spill_dir : str or Path, optional
        Folder for chunks evicted from memory; without it evicted chunks are dropped.
    inflate_on_disagreement : bool
        Raise σ by the Birge ratio where tiles disagree beyond their sigmas.
    """

    def __init__(
        self,
        cell_m: float,
        crs: Any = None,
        chunk_cells: int = 256,
        max_chunks: int = 256,
        spill_dir: str | Path | None = None,
        inflate_on_disagreement: bool = True,
    ) -> None:
        cell = check.positive("cell_m", cell_m)
        if chunk_cells < 8 or max_chunks < 1:
            raise InputError(
                f"need chunk_cells >= 8 and max_chunks >= 1, got {chunk_cells}, {max_chunks}"
            )
        self.cell_m = cell
        self.crs: CRS | None = as_rasterio_crs(crs)
        self.chunk_cells = int(chunk_cells)
        self.max_chunks = int(max_chunks)
        self.spill_dir = None if spill_dir is None else Path(spill_dir)
        self.inflate_on_disagreement = inflate_on_disagreement
        self._chunks: OrderedDict[tuple[int, int], _Chunk] = OrderedDict()
        self._spilled: set[tuple[int, int]] = set()
        self.dropped_chunks = 0
        self.tiles_added = 0

    # ------------------------------------------------------------------ storage

    def _spill_path(self, key: tuple[int, int]) -> Path:
        assert self.spill_dir is not None
        return self.spill_dir / f"chunk_{key[0]}_{key[1]}.npz"

    def _load(self, key: tuple[int, int]) -> _Chunk:
        chunk = _Chunk(self.chunk_cells)
        with np.load(self._spill_path(key)) as data:
            for name in _FIELDS:
                setattr(chunk, name, data[name])
        return chunk

    def _get(self, key: tuple[int, int], create: bool) -> _Chunk | None:
        chunk = self._chunks.get(key)
        if chunk is not None:
            self._chunks.move_to_end(key)
            return chunk
        if key in self._spilled:
            chunk = self._load(key)
            self._spilled.discard(key)
        elif create:
            chunk = _Chunk(self.chunk_cells)
        else:
            return None
        self._chunks[key] = chunk
        self._evict()
        return chunk

    def _evict(self) -> None:
        while len(self._chunks) > self.max_chunks:
            key, chunk = self._chunks.popitem(last=False)
            if self.spill_dir is None:
                self.dropped_chunks += 1
                continue
            self.spill_dir.mkdir(parents=True, exist_ok=True)
            np.savez(self._spill_path(key), **{n: getattr(chunk, n) for n in _FIELDS})
            self._spilled.add(key)

    @property
    def chunk_keys(self) -> list[tuple[int, int]]:
        """Keys ``(chunk_x, chunk_y)`` of every chunk held (in memory or spilled)."""
        return sorted(set(self._chunks) | self._spilled)

    @property
    def bounds(self) -> tuple[float, float, float, float] | None:
        """(x_min, y_min, x_max, y_max) of the chunks held; None while empty."""
        keys = self.chunk_keys
        if not keys:
            return None
        span = self.chunk_cells * self.cell_m
        kx = [k[0] for k in keys]
        ky = [k[1] for k in keys]
        return (min(kx) * span, min(ky) * span, (max(kx) + 1) * span, (max(ky) + 1) * span)

    # ------------------------------------------------------------------ adding

    def _origin(self, transform: Affine, crs: CRS | None) -> tuple[int, int]:
        """Global (x index of column 0, y index of row 0) of a tile on the lattice."""
        if not math.isclose(transform.a, self.cell_m, rel_tol=1e-9) or not math.isclose(
            -transform.e, self.cell_m, rel_tol=1e-9
        ):
            raise InputError(
                f"tile cell {transform.a} × {-transform.e} m, the mosaic's is {self.cell_m} m"
            )
        if self.crs is not None and crs is not None and crs != self.crs:
            raise InputError("tile CRS differs from the mosaic's")
        gx = transform.c / self.cell_m
        gy = transform.f / self.cell_m
        if abs(gx - round(gx)) > 1e-6 or abs(gy - round(gy)) > 1e-6:
            raise InputError(
                f"tile origin ({transform.c}, {transform.f}) is off the mosaic lattice; "
                "grid tiles on snap_bounds(...) bounds"
            )
        return round(gx), round(gy) - 1

    def _blocks(
        self, gx0: int, gy_top: int, rows: int, cols: int
    ) -> list[tuple[tuple[int, int], slice, slice, slice, slice]]:
        """(chunk key, tile rows, tile cols, chunk rows, chunk cols) of the chunks a tile covers."""
        c = self.chunk_cells
        out = []
        gy_bottom = gy_top - rows + 1
        for ky in range(gy_bottom // c, gy_top // c + 1):
            # Chunk ky holds y indices [ky c, ky c + c); its row 0 is the top (ky c + c - 1).
            y_hi = min(gy_top, ky * c + c - 1)
            y_lo = max(gy_bottom, ky * c)
            t_rows = slice(gy_top - y_hi, gy_top - y_lo + 1)
            c_rows = slice(ky * c + c - 1 - y_hi, ky * c + c - 1 - y_lo + 1)
            for kx in range(gx0 // c, (gx0 + cols - 1) // c + 1):
                x_lo = max(gx0, kx * c)
                x_hi = min(gx0 + cols - 1, kx * c + c - 1)
                t_cols = slice(x_lo - gx0, x_hi - gx0 + 1)
                c_cols = slice(x_lo - kx * c, x_hi - kx * c + 1)
                out.append(((kx, ky), t_rows, t_cols, c_rows, c_cols))
        return out

    def add(self, tile: DemTile, ortho: OrthoTile | None = None) -> None:
        """Fuse a DEM tile (and optionally its ortho tile) into the mosaic.

        Raises
        ------
        InputError
            If the tile's cell size, CRS or lattice differ from the mosaic's.
        """
        if not isinstance(tile, DemTile):
            raise InputError(f"tile must be a DemTile, got {type(tile).__name__}")
        gx0, gy_top = self._origin(tile.transform, tile.crs)
        rows, cols = tile.shape
        h = tile.dem.array.astype(np.float64)
        s = tile.sigma.astype(np.float64)
        ok = tile.valid & np.isfinite(h) & np.isfinite(s) & (s > 0.0)
        with np.errstate(divide="ignore"):
            w = np.where(ok, 1.0 / np.where(ok, s * s, 1.0), 0.0)
        hz = np.where(ok, h, 0.0)
        meas = (ok & ~tile.filled).astype(np.uint16)
        for key, tr, tc, cr, cc in self._blocks(gx0, gy_top, rows, cols):
            ww = w[tr, tc]
            if not ww.any():
                continue
            chunk = self._get(key, create=True)
            assert chunk is not None
            hh = hz[tr, tc]
            chunk.sw[cr, cc] += ww
            chunk.swh[cr, cc] += ww * hh
            chunk.swh2[cr, cc] += ww * hh * hh
            chunk.n[cr, cc] += ok[tr, tc]
            chunk.measured[cr, cc] += meas[tr, tc]
        self.tiles_added += 1
        if ortho is not None:
            self.add_ortho(ortho)

    def add_ortho(self, ortho: OrthoTile) -> None:
        """Fuse an ortho tile into the ortho-mosaic (point-count weighted mean)."""
        if not isinstance(ortho, OrthoTile):
            raise InputError(f"ortho must be an OrthoTile, got {type(ortho).__name__}")
        gx0, gy_top = self._origin(ortho.image.transform, ortho.image.crs)
        rows, cols = ortho.image.shape
        v = ortho.image.array.astype(np.float64)
        ok = (ortho.count > 0) & np.isfinite(v)
        wt = np.where(ok, ortho.count, 0).astype(np.float64)
        vz = np.where(ok, v, 0.0)
        for key, tr, tc, cr, cc in self._blocks(gx0, gy_top, rows, cols):
            ww = wt[tr, tc]
            if not ww.any():
                continue
            chunk = self._get(key, create=True)
            assert chunk is not None
            chunk.so[cr, cc] += ww
            chunk.si[cr, cc] += ww * vz[tr, tc]

    # ------------------------------------------------------------------ export

    def _grid(self) -> tuple[int, int, int, int, Affine]:
        """(x chunk min, y chunk max, rows, cols, transform) of the grid over every chunk."""
        keys = self.chunk_keys
        if not keys:
            raise InputError("the mosaic is empty")
        c = self.chunk_cells
        kx0 = min(k[0] for k in keys)
        kx1 = max(k[0] for k in keys)
        ky0 = min(k[1] for k in keys)
        ky1 = max(k[1] for k in keys)
        span = c * self.cell_m
        transform = Affine(self.cell_m, 0.0, kx0 * span, 0.0, -self.cell_m, (ky1 + 1) * span)
        return kx0, ky1, (ky1 - ky0 + 1) * c, (kx1 - kx0 + 1) * c, transform

    def _fused(self, chunk: _Chunk) -> dict[str, np.ndarray]:
        """The fused rasters of one chunk (the cell formulas are local to each cell)."""
        sw, swh, n = chunk.sw, chunk.swh, chunk.n.astype(np.int32)
        valid = sw > 0.0
        h = _heights(chunk)
        with np.errstate(invalid="ignore", divide="ignore"):
            sigma = np.where(valid, 1.0 / np.sqrt(sw), np.nan)
            chi2 = np.maximum(chunk.swh2 - swh * swh / sw, 0.0)
            multi = valid & (n >= 2)
            birge = np.where(multi, chi2 / np.maximum(n - 1, 1), np.nan)
            scatter = np.where(multi, np.sqrt(chi2 / sw), np.nan)
            ortho = np.where(chunk.so > 0.0, chunk.si / chunk.so, np.nan)
        if self.inflate_on_disagreement:
            sigma = np.where(multi, sigma * np.sqrt(np.maximum(birge, 1.0)), sigma)
        return {
            "dem": h.astype(np.float32),
            "sigma": sigma.astype(np.float32),
            "valid": valid,
            "filled": valid & (chunk.measured == 0),
            "count": n,
            "scatter": scatter.astype(np.float32),
            "ortho": ortho.astype(np.float32),
        }

    def chunks(self) -> Iterator[tuple[Dem, dict[str, np.ndarray]]]:
        """Each chunk held, fused, one at a time (spilled chunks are read back one by one).

        Yields
        ------
        tuple of (Dem, dict of str to ndarray)
            The chunk's fused heights as a georeferenced :class:`Dem`, and all its rasters:
            ``dem``, ``sigma``, ``valid``, ``filled``, ``count``, ``scatter``, ``ortho``.
        """
        c = self.chunk_cells
        span = c * self.cell_m
        for key in self.chunk_keys:
            chunk = self._chunks.get(key) or self._load(key)
            fused = self._fused(chunk)
            transform = Affine(
                self.cell_m, 0.0, key[0] * span, 0.0, -self.cell_m, (key[1] + 1) * span
            )
            yield Dem(fused["dem"], transform, self.crs, float("nan")), fused

    def window(self, bounds: tuple[float, float, float, float]) -> Dem:
        """The fused heights over a rectangle (e.g. the last kilometres of track, for an
        absolute fix), without assembling the whole mosaic.

        Parameters
        ----------
        bounds : (x_min, y_min, x_max, y_max)
            The rectangle, CRS units; the window is the smallest block of mosaic cells that
            covers it. Cells no pair measured (and chunks never made) are NaN.

        Raises
        ------
        InputError
            If the rectangle is empty or not finite.
        """
        x0, y0, x1, y1 = check.bounds("bounds", bounds)
        cell, c = self.cell_m, self.chunk_cells
        col0, col1 = math.floor(x0 / cell), math.ceil(x1 / cell)
        row0, row1 = math.floor(y0 / cell), math.ceil(y1 / cell)  # cell rows counted up in y
        out = np.full((row1 - row0, col1 - col0), np.nan, np.float32)
        for kx in range(col0 // c, (col1 - 1) // c + 1):
            for ky in range(row0 // c, (row1 - 1) // c + 1):
                # Read-only: a spilled chunk is read back without entering the memory set.
                chunk = self._chunks.get((kx, ky))
                if chunk is None and (kx, ky) in self._spilled:
                    chunk = self._load((kx, ky))
                if chunk is None:
                    continue
                heights = _heights(chunk)  # north-up: row 0 is the chunk's top
                a, b = max(col0, kx * c), min(col1, (kx + 1) * c)
                lo, hi = max(row0, ky * c), min(row1, (ky + 1) * c)
                out[row1 - hi : row1 - lo, a - col0 : b - col0] = heights[
                    (ky + 1) * c - hi : (ky + 1) * c - lo, a - kx * c : b - kx * c
                ]
        transform = Affine(cell, 0.0, col0 * cell, 0.0, -cell, row1 * cell)
        return Dem(out, transform, self.crs, float("nan"))

    def _offset(self, dem: Dem, kx0: int, ky1: int) -> tuple[int, int]:
        """Row and column of a chunk's first cell in the grid over every chunk."""
        c = self.chunk_cells
        span = c * self.cell_m
        kx = round(dem.transform.c / span)
        ky = round(dem.transform.f / span) - 1
        return (ky1 - ky) * c, (kx - kx0) * c

    def to_products(self) -> MosaicProducts:
        """Assemble the whole mosaic (every chunk held) into rasters in memory.

        A long flight's mosaic can be large; :meth:`write` streams it chunk by chunk instead.

        Raises
        ------
        InputError
            If nothing was added.
        """
        kx0, ky1, rows, cols, transform = self._grid()
        out = {
            "dem": np.full((rows, cols), np.nan, np.float32),
            "sigma": np.full((rows, cols), np.nan, np.float32),
            "valid": np.zeros((rows, cols), bool),
            "filled": np.zeros((rows, cols), bool),
            "count": np.zeros((rows, cols), np.int32),
            "scatter": np.full((rows, cols), np.nan, np.float32),
            "ortho": np.full((rows, cols), np.nan, np.float32),
        }
        c = self.chunk_cells
        for dem, fused in self.chunks():
            r0, c0 = self._offset(dem, kx0, ky1)
            for name, arr in out.items():
                arr[r0 : r0 + c, c0 : c0 + c] = fused[name]
        tile = DemTile(
            dem=Dem(out["dem"], transform, self.crs, float("nan")),
            sigma=out["sigma"],
            valid=out["valid"],
            filled=out["filled"],
            count=out["count"],
            scatter=out["scatter"],
        )
        return MosaicProducts(dem=tile, ortho=Dem(out["ortho"], transform, self.crs, float("nan")))

    def to_dem(self) -> DemTile:
        """The fused DEM (heights, sigma, validity) over every chunk held."""
        return self.to_products().dem

    def write(self, folder: str | Path, names: dict[str, str] | None = None) -> dict[str, Path]:
        """Write the mosaic as tiled GeoTIFFs in ``folder``, one chunk at a time.

        Parameters
        ----------
        folder : str or Path
            Output folder; created if needed.
        names : dict of str to str, optional
            File names of the products (keys as returned); by default ``dem.tif``,
            ``dem_sigma.tif``, ``dem_valid.tif`` and ``ortho.tif``.

        Returns
        -------
        dict of str to Path
            ``dem`` (heights, float32, NaN nodata), ``sigma`` (float32), ``valid`` (uint8:
            0 empty, 1 measured, 2 filled only) and ``ortho`` (float32).
        """
        folder = Path(folder)
        if folder.exists() and not folder.is_dir():
            raise InputError(f"{folder}: exists and is not a folder")
        files = {
            "dem": "dem.tif",
            "sigma": "dem_sigma.tif",
            "valid": "dem_valid.tif",
            "ortho": "ortho.tif",
        } | (names or {})
        kx0, ky1, rows, cols, transform = self._grid()
        folder.mkdir(parents=True, exist_ok=True)
        c = self.chunk_cells
        paths = {key: folder / files[key] for key in ("dem", "sigma", "valid", "ortho")}
        with ExitStack() as stack:
            out = {}
            for key, path in paths.items():
                dtype, nodata = ("uint8", 0) if key == "valid" else ("float32", float("nan"))
                out[key] = stack.enter_context(
                    rasterio.open(
                        path,
                        "w",
                        driver="GTiff",
                        height=rows,
                        width=cols,
                        count=1,
                        dtype=dtype,
                        crs=self.crs,
                        transform=transform,
                        nodata=nodata,
                        compress="deflate",
                        tiled=True,
                        blockxsize=min(256, c) // 16 * 16,
                        blockysize=min(256, c) // 16 * 16,
                    )
                )
            for dem, fused in self.chunks():
                r0, c0 = self._offset(dem, kx0, ky1)
                window = Window(c0, r0, c, c)
                valid = np.where(fused["valid"], np.where(fused["filled"], 2, 1), 0)
                out["dem"].write(fused["dem"], 1, window=window)
                out["sigma"].write(fused["sigma"], 1, window=window)
                out["valid"].write(valid.astype(np.uint8), 1, window=window)
                out["ortho"].write(fused["ortho"], 1, window=window)
        return paths
