"""The run folder's files: how a flight's records and products are written, and what a
products level keeps (layout and formats in docs/run-folder.md).

:func:`ilp.sim.flight.fly` calls these as the flight goes: the frames and their pyramids, the
stereo pairs' tiles (``--products full``), ``trajectory.csv``, ``footprints.json``,
``dem_pairs.csv``, ``science.json``, the truth overview and the orbital references;
:func:`prune_run_folder` applies a ``minimal`` level after the report.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp.dem import Dem, write_dem
from ilp.errors import InputError
from ilp.mars import FlightFrame
from ilp.onboard.mapping.builder import PairDem
from ilp.onboard.science.assess import Assessment
from ilp.scenario import Scenario
from ilp.sim.reference import make_reference
from ilp.sim.summary import write_summary
from ilp.sim.terrain import Terrain
from ilp.sim.trajectory import TRAJECTORY_COLUMNS, TrajectoryRow
from ilp.sim.world import World
from ilp.streams import stream

__all__ = [
    "DEM_PAIR_COLUMNS",
    "MINIMAL_PRODUCTS",
    "PRODUCT_LEVELS",
    "ProductLevel",
    "check_products_level",
    "prune_run_folder",
    "track_bounds",
    "write_dem_pairs",
    "write_footprints",
    "write_overview",
    "write_pair_tiles",
    "write_pyramid",
    "write_references",
    "write_science",
    "write_trajectory",
]


#: What a run folder keeps: ``ilp fly --products`` (docs/run-folder.md).
ProductLevel = Literal["minimal", "standard", "full"]
PRODUCT_LEVELS: tuple[ProductLevel, ...] = ("minimal", "standard", "full")


#: The files a ``minimal`` run folder keeps (for campaigns): the summary, the trajectory,
#: the on-board DEM and the report.
MINIMAL_PRODUCTS = (
    "summary.json",
    "trajectory.csv",
    "dem.tif",
    "dem_sigma.tif",
    "dem_valid.tif",
    "report.html",
)


def check_products_level(level: str) -> None:
    """Raise :class:`~ilp.errors.InputError` unless ``level`` is one of :data:`PRODUCT_LEVELS`."""
    if level not in PRODUCT_LEVELS:
        raise InputError(f"products must be one of {', '.join(PRODUCT_LEVELS)}, got {level!r}")


def prune_run_folder(out_dir: str | Path, level: ProductLevel) -> None:
    """Keep only what ``level`` keeps of a flown run folder (after its report is written).

    ``minimal`` removes everything but :data:`MINIMAL_PRODUCTS` (the frames, the store and
    what the ground received go, so a rerun cannot resume it) and lists what is left in
    ``summary.json``; the other levels keep the folder as :func:`ilp.sim.flight.fly` wrote it.
    """
    check_products_level(level)
    if level != "minimal":
        return
    out = Path(out_dir)
    for entry in out.iterdir():
        if entry.name in MINIMAL_PRODUCTS:
            continue
        if entry.is_dir():
            shutil.rmtree(entry)
        else:
            entry.unlink()
    path = out / "summary.json"
    summary = json.loads(path.read_text(encoding="utf-8"))
    summary["products"] = {k: v for k, v in summary["products"].items() if (out / v).exists()}
    summary["products_level"] = level
    write_summary(path, summary)


#: Columns of dem_pairs.csv.
DEM_PAIR_COLUMNS = [
    "reference_frame",
    "frame",
    "points",
    "matched_fraction",
    "geometry",
    "cells",
    "rmse_m",
    "bias_m",
    "rmse_coregistered_m",
    "shift_x_m",
    "shift_y_m",
    "shift_z_m",
    "skipped",
]


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if not math.isfinite(value) else f"{value:.9g}"
    return str(value)


def _write_csv(path: Path, columns: list[str], rows: Iterable[Sequence[Any]]) -> None:
    """A CSV table: the header, then each row's cells in the columns' order."""
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_fmt(v) for v in row])


def write_trajectory(path: Path, rows: Iterable[TrajectoryRow]) -> None:
    """trajectory.csv: one line per frame, the columns of
    :data:`~ilp.sim.trajectory.TRAJECTORY_COLUMNS` (floats with 9 significant digits, an
    empty cell for ``None``)."""
    _write_csv(path, TRAJECTORY_COLUMNS, (row.cells() for row in rows))


def write_dem_pairs(path: Path, pairs: Iterable[Mapping[str, Any]]) -> None:
    """dem_pairs.csv: one line per stereo pair, :data:`DEM_PAIR_COLUMNS` (a pair's record
    without a column's key leaves its cell empty)."""
    _write_csv(path, DEM_PAIR_COLUMNS, ([p.get(c) for c in DEM_PAIR_COLUMNS] for p in pairs))


def write_footprints(
    path: Path,
    frames: Sequence[int],
    polygons: Sequence[NDArray[np.float64]],
    overlaps: Sequence[float],
) -> None:
    """footprints.json: each frame's ground footprint (polygon, flight-plane metres, rounded
    to the millimetre) and its forward overlap with the previous frame's (``None`` for the
    first)."""
    footprints = [
        {
            "frame": frame,
            "polygon_xy_m": np.round(p, 3).tolist(),
            "forward_overlap": overlaps[i - 1] if i > 0 else None,
        }
        for i, (frame, p) in enumerate(zip(frames, polygons, strict=True))
    ]
    path.write_text(json.dumps({"footprints": footprints}), encoding="utf-8")


def _write_frame(path: Path, image: NDArray[np.uint16]) -> None:
    if not cv2.imwrite(str(path), image, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise InputError(f"{path}: could not write the frame")


def write_pyramid(frames_dir: Path, index: int, pyramid: tuple[NDArray[np.uint16], ...]) -> None:
    """A frame and its pyramid levels: ``frame_NNNNN.png`` and ``lK/frame_NNNNN.png``
    (16-bit PNG), full resolution first."""
    _write_frame(frames_dir / f"frame_{index:05d}.png", pyramid[0])
    for level, image in enumerate(pyramid[1:], start=1):
        folder = frames_dir / f"l{level}"
        folder.mkdir(exist_ok=True)
        _write_frame(folder / f"frame_{index:05d}.png", image)


def write_pair_tiles(folder: Path, pair: PairDem) -> None:
    """A stereo pair's DEM and ortho tiles (``products: full``): ``pair_RRRRR_NNNNN_dem.tif``
    (heights, NaN where the pair measured nothing) and ``..._ortho.tif``."""
    if pair.tile is None or pair.ortho is None:
        return
    folder.mkdir(parents=True, exist_ok=True)
    stem = folder / f"pair_{pair.reference_index:05d}_{pair.index:05d}"
    tile = pair.tile.dem
    heights = np.where(pair.tile.valid, tile.array, np.nan).astype(np.float32)
    write_dem(f"{stem}_dem.tif", Dem(heights, tile.transform, tile.crs, float("nan")))
    write_dem(f"{stem}_ortho.tif", pair.ortho.image, dtype="float32")


def write_science(
    path: Path,
    assessments: list[tuple[Assessment, int]],
    steps: list[dict[str, Any]],
    slowdown: float,
) -> None:
    """science.json: every frame's assessment and the step that made it (-1: after the flight),
    each step's time on the flight computer (docs/run-folder.md)."""
    frames = [{**a.record(), "step": step} for a, step in assessments]
    frames.sort(key=lambda r: r["frame"])
    doc = {
        "schema": "ilp.science",
        "processor_slowdown": slowdown,
        "frames": frames,
        "steps": steps,
    }
    path.write_text(json.dumps(doc, allow_nan=False) + "\n", encoding="utf-8")


#: Spacing of the truth overview DEM written for the report, in camera footprints.
_OVERVIEW_CELLS_PER_FOOTPRINT = 200


def _overview_level(world: World, span_m: float) -> int:
    footprint = max(world.camera.footprint_m(world.scenario.balloon.float_height_m))
    target = max(footprint / _OVERVIEW_CELLS_PER_FOOTPRINT, span_m / 4000.0)
    return max(0, round(math.log2(max(target / world.resolution_m, 1.0))))


def track_bounds(
    rows: list[TrajectoryRow], polygons: list[NDArray[np.float64]], margin: float
) -> tuple[float, float, float, float]:
    """(x_min, y_min, x_max, y_max), flight-plane metres, of the true track and the
    footprints, ``margin`` metres wider on each side."""
    pts = np.concatenate([np.array([[r.true_x_m, r.true_y_m] for r in rows]), *polygons])
    lo = pts.min(axis=0) - margin
    hi = pts.max(axis=0) + margin
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def write_overview(
    world: World, out: Path, rows: list[TrajectoryRow], polygons: list[NDArray[np.float64]]
) -> dict[str, str]:
    """The truth under the track (``truth/overview_dem.tif``), on the simulator's thread."""
    footprint = max(world.camera.footprint_m(world.scenario.balloon.float_height_m))
    bounds = track_bounds(rows, polygons, 0.5 * footprint)
    span = max(bounds[2] - bounds[0], bounds[3] - bounds[1])
    level = _overview_level(world, span)
    window = world.terrain.window(*bounds, level=level)
    crs = world.frame.crs
    overview = Dem(window.heights.array.astype(np.float32), window.heights.transform, crs, None)
    write_dem(out / "truth" / "overview_dem.tif", overview)
    return {"truth_overview_dem": "truth/overview_dem.tif"}


def write_references(
    scenario: Scenario,
    terrain: Terrain,
    frame: FlightFrame,
    out: Path,
    rows: list[TrajectoryRow],
    polygons: list[NDArray[np.float64]],
    onboard_mola: Dem | None = None,
) -> dict[str, str]:
    """The orbital reference DEMs over the track (``reference/``) from ``terrain`` and
    ``frame`` (the calling thread's own: the truth is a function of the seed, so a second
    instance of it gives the same heights)."""
    products: dict[str, str] = {}
    for name, spec in (("mola", scenario.reference.mola), ("hrsc", scenario.reference.hrsc)):
        if not spec.enabled:
            continue
        if name == "mola" and onboard_mola is not None:
            dem = onboard_mola  # the product the flight used on board, as uploaded
        else:
            ref_bounds = track_bounds(rows, polygons, spec.margin_m)
            dem = make_reference(terrain, frame, spec, ref_bounds, stream(scenario.seed, name))
        write_dem(out / "reference" / f"{name}.tif", dem)
        products[f"reference_{name}"] = f"reference/{name}.tif"
    return products
