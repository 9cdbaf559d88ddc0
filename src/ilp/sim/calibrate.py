"""Calibrate the richness rule base against the truth science score of simulated flights.

For every frame of one or more run folders (written by ``ilp fly``) this pairs

- the feature vector of the on-board DEM under the frame: the cells of ``dem.tif`` inside the
  frame's footprint *where the navigator put the frame* (the true footprint of
  ``footprints.json`` moved by the navigation error, as the mosaic itself is in the estimated
  frame), given to a pluggable extractor ``(dem, image, footprint_cells) -> {name: value}``
  with the flight's scale, so the tile is analysed on the grids the flight used;
- the truth science score (:func:`ilp.sim.science.truth_science`) over the true footprint, on
  the terrain rebuilt from the run's scenario and seed.

A Takagi–Sugeno system (:mod:`ilp.onboard.science.fuzzy`) is then started from a hand-written
rule base and trained on some flights (:meth:`~ilp.onboard.science.fuzzy.TSSystem.fit`), and
both are judged by the Spearman rank correlation with the truth on the other flights::

    python -m ilp.sim.calibrate --train RUN [RUN ...] --test RUN [RUN ...] --out FILE.yaml

(``scripts/calibrate-richness`` wraps this). Frames whose footprint holds too few measured
DEM cells, or that the navigator lost, are skipped and counted. A flown flight's own
on-board richness (``science.json``) is judged the same way, flight by flight::

    python -m ilp.sim.calibrate rank RUN [RUN ...]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
import yaml
from matplotlib.path import Path as PolygonPath
from numpy.typing import NDArray
from PIL import Image
from rasterio.errors import RasterioIOError
from scipy.spatial.transform import Rotation
from scipy.stats import spearmanr

from ilp.dem import Dem, read_window
from ilp.errors import InputError
from ilp.onboard.science.assess import LEVELS, nominal_footprint_cells, science_features
from ilp.onboard.science.features import COARSE_FEATURES
from ilp.onboard.science.fuzzy import Membership, TSSystem, load_system
from ilp.scenario import load_scenario
from ilp.sim.evaluate import Placement
from ilp.sim.science import polygon_area_m2, truth_science
from ilp.sim.world import World

__all__ = [
    "FULL_INPUTS",
    "CalibrationResult",
    "FeatureExtractor",
    "FlightRanking",
    "FrameTile",
    "Samples",
    "calibrate",
    "coarse_extractor",
    "flight_tiles",
    "frame_samples",
    "full_extractor",
    "initial_rule_base",
    "main",
    "rank_flight",
    "richness",
    "rounded",
    "scenario_path",
    "shipped_richness",
    "spearman",
    "write_system",
]

#: A feature extractor: the DEM under a frame (NaN outside its footprint or where nothing was
#: measured), the frame's image if asked for, and the flight's scale (the nominal footprint in
#: DEM cells, :func:`ilp.onboard.science.assess.nominal_footprint_cells`) -> named features.
FeatureExtractor = Callable[[Dem, NDArray[Any] | None, float | None], dict[str, float]]

#: The package resources of the richness systems.
_DATA = "ilp"
#: The features of every level a full rule base may read: those defined on any tile with
#: terrain (crater and channel sizes and ratios are undefined on a tile without any).
FULL_INPUTS: tuple[str, ...] = (
    *COARSE_FEATURES,
    "ridge_density_km_per_km2",
    "ridge_prominence_m",
    "scarp_share",
    "crater_density_per_km2",
    "crater_area_share",
    "channel_density_km_per_km2",
    "tex_gradient_rms",
    "tex_local_contrast",
    "tex_heterogeneity",
)
#: The hand rule base each extractor's calibration starts from.
_RULES = {
    "coarse": "data/science/rules/coarse.yaml",
    "full": "data/science/rules/full.yaml",
}
_SHIPPED = {
    "richness-coarse": "data/science/richness-coarse.yaml",
    "richness-full": "data/science/richness-full.yaml",
}


def coarse_extractor(
    dem: Dem, image: NDArray[Any] | None = None, footprint_cells: float | None = None
) -> dict[str, float]:
    """The coarse level's features (:func:`ilp.onboard.science.features.coarse_features`), on
    the grid the flight's scale gives."""
    return science_features(dem, None, 12, ("coarse",), footprint_cells)


def full_extractor(
    dem: Dem, image: NDArray[Any] | None = None, footprint_cells: float | None = None
) -> dict[str, float]:
    """Every level of the on-board assessment (the texture one with an image): the features
    the full rule base may read, those that are defined on every tile (:data:`FULL_INPUTS`).
    The image is taken as 12-bit samples, as every shipped scenario's camera gives."""
    features = science_features(dem, image, 12, LEVELS, footprint_cells)
    return {k: features[k] for k in FULL_INPUTS if k in features}


@dataclass
class Samples:
    """Frames of one or more flights: features, truth scores and where they came from.

    Attributes
    ----------
    features : dict of str to ndarray of shape (N,)
        Each feature over the frames kept.
    truth : ndarray of shape (N,)
        The truth science score of each frame.
    run : list of str
        The run folder of each frame.
    frame : ndarray of shape (N,), int
        The frame index within its run.
    skipped : dict of str to int
        Frames left out, by reason.
    """

    features: dict[str, NDArray[np.float64]]
    truth: NDArray[np.float64]
    run: list[str]
    frame: NDArray[np.int64]
    skipped: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.truth.size)

    @staticmethod
    def concat(parts: Sequence[Samples]) -> Samples:
        """All frames of several sample sets (features common to all of them)."""
        if not parts:
            raise InputError("no samples to combine")
        names = [n for n in parts[0].features if all(n in p.features for p in parts)]
        skipped: dict[str, int] = {}
        for p in parts:
            for k, v in p.skipped.items():
                skipped[k] = skipped.get(k, 0) + v
        return Samples(
            {n: np.concatenate([p.features[n] for p in parts]) for n in names},
            np.concatenate([p.truth for p in parts]),
            [r for p in parts for r in p.run],
            np.concatenate([p.frame for p in parts]),
            skipped,
        )


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not JSON ({exc})") from None


def _number(row: Mapping[str, str], key: str, where: str) -> float | None:
    text = row.get(key)
    if text is None:
        raise InputError(f"{where}: no column {key!r}")
    if text == "":
        return None
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{where}: {key} is not a number: {text!r}") from None


def _heading_deg(q_wxyz: Sequence[float]) -> float:
    """Image-up heading (clockwise from grid north) of a world-from-camera quaternion."""
    r = Rotation.from_quat(np.asarray(q_wxyz, dtype=np.float64), scalar_first=True)
    up = r.apply(np.array([0.0, -1.0, 0.0]))
    return math.degrees(math.atan2(float(up[0]), float(up[1])))


def _trajectory(path: Path) -> dict[int, dict[str, float | None]]:
    """Per frame: true and estimated position and heading (None where not localised)."""
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise InputError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    out: dict[int, dict[str, float | None]] = {}
    for k, row in enumerate(rows, start=2):
        where = f"{path}, line {k}"
        frame = _number(row, "frame", where)
        if frame is None:
            raise InputError(f"{where}: the frame number is empty")
        rec: dict[str, float | None] = {}
        for key in ("true_x_m", "true_y_m", "est_x_m", "est_y_m"):
            rec[key] = _number(row, key, where)
        tq = [_number(row, f"true_q{c}", where) for c in "wxyz"]
        eq = [_number(row, f"est_q{c}", where) for c in "wxyz"]
        if rec["true_x_m"] is None or rec["true_y_m"] is None or any(v is None for v in tq):
            raise InputError(f"{where}: the true pose is incomplete")
        rec["true_heading_deg"] = _heading_deg([float(v) for v in tq if v is not None])
        ok = rec["est_x_m"] is not None and rec["est_y_m"] is not None
        ok = ok and all(v is not None for v in eq)
        rec["est_heading_deg"] = (
            _heading_deg([float(v) for v in eq if v is not None]) if ok else None
        )
        out[int(frame)] = rec
    return out


def _footprints(path: Path) -> dict[int, NDArray[np.float64]]:
    data = _read_json(path)
    items = data.get("footprints") if isinstance(data, dict) else None
    if not isinstance(items, list):
        raise InputError(f"{path}: expected an object with a 'footprints' list")
    out: dict[int, NDArray[np.float64]] = {}
    for k, item in enumerate(items):
        try:
            poly = np.asarray(item["polygon_xy_m"], dtype=np.float64)
            frame = int(item["frame"])
        except (KeyError, TypeError, ValueError):
            raise InputError(
                f"{path}: footprint {k} needs 'frame' and 'polygon_xy_m' [[x, y], ...]"
            ) from None
        if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3:
            raise InputError(f"{path}: footprint {k} polygon has shape {poly.shape}, not (N, 2)")
        out[frame] = poly
    return out


def scenario_path(
    run_dir: str | Path, summary: Mapping[str, Any], scenario_root: str | Path | None = None
) -> Path:
    """The scenario file a run was flown from, as its ``summary.json`` names it.

    Parameters
    ----------
    run_dir : str or Path
        The run folder.
    summary : mapping
        Its ``summary.json``.
    scenario_root : str or Path, optional
        Where a relative ``scenario.file`` is looked for first (default: the current folder,
        as ``ilp fly`` was run); then the run folder. An absolute one is taken as it is.

    Raises
    ------
    InputError
        If the summary names no scenario file (a flight flown from Python without one), or
        the file is in none of those places.
    """
    run = Path(run_dir)
    where = run / "summary.json"
    scenario = summary.get("scenario")
    file = scenario.get("file") if isinstance(scenario, Mapping) else None
    if not isinstance(file, str) or not file:
        raise InputError(f"{where}: names no scenario file (scenario.file): no terrain to rebuild")
    path = Path(file)
    base = Path(scenario_root) if scenario_root is not None else Path.cwd()
    candidates = [path] if path.is_absolute() else [base / path, run / path]
    found = next((c for c in candidates if c.is_file()), None)
    if found is None:
        raise InputError(f"{where}: the scenario file {file!r} is not found (from {base})")
    return found


def _scenario_of(
    run: Path,
    summary: Mapping[str, Any],
    root: Path | None = None,
    overrides: Sequence[str] = (),
) -> World:
    """The run's world rebuilt from its scenario file, the overrides it was flown with and its
    seed (checked against the summary)."""
    where = run / "summary.json"
    try:
        seed = int(summary["seed"])
        resolution = float(summary["terrain"]["resolution_m"])
        origin = summary["origin"]
    except (KeyError, TypeError, ValueError):
        raise InputError(
            f"{where}: needs scenario.file, seed, terrain.resolution_m and origin"
        ) from None
    found = scenario_path(run, summary, root)
    world = World(load_scenario(found, [*overrides, f"seed={seed}"]))
    if (
        not math.isclose(world.resolution_m, resolution, rel_tol=1e-9)
        or not math.isclose(world.scenario.location.lat_deg, float(origin["lat_deg"]))
        or not math.isclose(world.scenario.location.lon_deg, float(origin["lon_deg"]))
    ):
        raise InputError(
            f"{where}: {found} no longer describes this flight (truth resolution or origin differ)"
        )
    return world


def _dem_under(src: Any, poly: NDArray[np.float64]) -> tuple[Dem, float] | None:
    """The mosaic cells inside a polygon (NaN outside it) and the measured share inside."""
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    left, bottom, right, top = src.bounds  # the window stops at the raster's edge
    x0, y0 = max(float(lo[0]), left), max(float(lo[1]), bottom)
    x1, y1 = min(float(hi[0]), right), min(float(hi[1]), top)
    t = src.transform
    if x1 - x0 < 3 * abs(t.a) or y1 - y0 < 3 * abs(t.e):
        return None
    tile = read_window(src, (x0, y0, x1, y1))
    z, wt = tile.array.astype(np.float64), tile.transform
    xs, ys = tile.cell_centers()
    gx, gy = np.meshgrid(xs, ys)
    inside = PolygonPath(poly).contains_points(np.column_stack([gx.ravel(), gy.ravel()]))
    inside = inside.reshape(z.shape)
    # Cells of the footprint the raster does not reach count as unmeasured.
    expected = max(polygon_area_m2(poly) / abs(t.a * t.e), 1.0)
    measured = float(np.isfinite(z[inside]).sum()) / expected
    z[~inside] = np.nan
    return Dem(z, wt, src.crs, None), measured


@dataclass(frozen=True)
class FrameTile:
    """The on-board DEM under one frame of a flight, and what the truth needs to judge it.

    Attributes
    ----------
    frame : int
        The frame index.
    footprint_xy_m : ndarray of shape (n, 2)
        The frame's true ground footprint (``footprints.json``).
    placement : Placement
        How the navigator moved the true ground into its map (identity ``at_true_pose``).
    dem : Dem
        The mosaic's cells inside the placed footprint (NaN elsewhere and where unmeasured).
    world : World
        The simulated world of the flight (its terrain is the truth).
    cell_m : float
        The mosaic's cell.
    footprint_cells : float
        The flight's nominal footprint in DEM cells (the scale of the on-board grids).
    """

    frame: int
    footprint_xy_m: NDArray[np.float64]
    placement: Placement
    dem: Dem
    world: World
    cell_m: float
    footprint_cells: float


def flight_tiles(
    run_dir: str | Path,
    *,
    min_measured: float = 0.5,
    frames: Sequence[int] | None = None,
    scenario_root: str | Path | None = None,
    at_true_pose: bool = False,
    skipped: dict[str, int] | None = None,
    overrides: Sequence[str] = (),
) -> Iterator[FrameTile]:
    """The tile of the on-board DEM under each frame of a run, cut where the navigator put it.

    Parameters are those of :func:`frame_samples`; frames left out are counted in
    ``skipped`` (``not_localised``, ``dem_sparse``) when it is given.

    Raises
    ------
    InputError
        Naming the file of the run folder that is missing or malformed.
    """
    run = Path(run_dir)
    if not run.is_dir():
        raise InputError(f"{run}: not a run folder (no such folder)")
    summary = _read_json(run / "summary.json")
    if not isinstance(summary, dict):
        raise InputError(f"{run / 'summary.json'}: expected a JSON object")
    traj = _trajectory(run / "trajectory.csv")
    polys = _footprints(run / "footprints.json")
    root = None if scenario_root is None else Path(scenario_root)
    world = _scenario_of(run, summary, root, overrides)
    cell = float((summary.get("dem") or {}).get("cell_m") or 0.0)
    dem_path = run / "dem.tif"
    if not dem_path.is_file():
        raise InputError(f"{dem_path}: no such file (the flight built no DEM)")
    count = skipped if skipped is not None else {}
    for reason in ("not_localised", "dem_sparse"):
        count.setdefault(reason, 0)
    try:
        src = rasterio.open(dem_path)
    except RasterioIOError as exc:
        raise InputError(f"{dem_path}: not a raster GDAL can read ({exc})") from None
    with src:
        if cell <= 0:
            cell = float(src.transform.a)
        footprint_cells = nominal_footprint_cells(
            world.camera, world.scenario.balloon.float_height_m, cell
        )
        wanted = sorted(polys) if frames is None else [int(f) for f in frames]
        for f in wanted:
            if f not in polys or f not in traj:
                raise InputError(f"{run}: frame {f} is not in footprints.json and trajectory.csv")
            rec = traj[f]
            if rec["est_heading_deg"] is None:
                count["not_localised"] += 1
                continue
            place = Placement.identity() if at_true_pose else Placement.of(rec)
            under = _dem_under(src, place(polys[f]))
            if under is None or under[1] < min_measured:
                count["dem_sparse"] += 1
                continue
            yield FrameTile(f, polys[f], place, under[0], world, cell, footprint_cells)


def frame_samples(
    run_dir: str | Path,
    extractor: FeatureExtractor = coarse_extractor,
    *,
    min_measured: float = 0.5,
    with_images: bool = False,
    frames: Sequence[int] | None = None,
    scenario_root: str | Path | None = None,
    at_true_pose: bool = False,
    progress: Callable[[int, int | None], None] | None = None,
    overrides: Sequence[str] = (),
) -> Samples:
    """Features of the on-board DEM under each frame of a run, and its truth science score.

    Parameters
    ----------
    run_dir : str or Path
        A run folder of ``ilp fly`` (``summary.json``, ``trajectory.csv``, ``footprints.json``,
        ``dem.tif``; ``frames/`` with ``with_images``).
    extractor : FeatureExtractor
        ``(dem, image, footprint_cells) -> {name: value}``; ``dem`` holds the mosaic's cells
        in the frame's estimated footprint (NaN elsewhere), ``image`` the frame's samples as
        stored (uint16) with ``with_images``, else None, ``footprint_cells`` the flight's
        nominal footprint in DEM cells (from the scenario's camera and float height).
    min_measured : float
        Frames whose footprint holds a smaller share of measured cells are skipped.
    with_images : bool
        Read each frame's image for the extractor.
    frames : sequence of int, optional
        Only these frames.
    scenario_root : str or Path, optional
        Where the relative scenario path of ``summary.json`` is resolved (default: the
        current folder, as ``ilp fly`` was run; then the run folder).
    at_true_pose : bool
        Take the tile under the true footprint instead of the estimated one (a diagnostic:
        how much the navigation error moves the features).
    progress : callable, optional
        Called as ``progress(done, total)`` once the world is rebuilt (``done`` 0) and after
        each frame kept, with the frames done so far, skipped ones included; ``total`` is
        ``len(frames)``, or None when ``frames`` is not given.
    overrides : sequence of str
        The ``--set`` overrides (``key.sub=value``) the run was flown with, applied to the
        scenario file before the run's seed, so the terrain is the one flown.

    Returns
    -------
    Samples
        Frames skipped are counted by reason: ``not_localised``, ``dem_sparse``,
        ``features_nan``.

    Raises
    ------
    InputError
        Naming the file of the run folder that is missing or malformed.
    """
    run = Path(run_dir)
    skipped = {"not_localised": 0, "dem_sparse": 0, "features_nan": 0}
    rows: list[dict[str, float]] = []
    truth: list[float] = []
    kept: list[int] = []
    tiles = flight_tiles(
        run, min_measured=min_measured, frames=frames, scenario_root=scenario_root,
        at_true_pose=at_true_pose, skipped=skipped, overrides=overrides,
    )  # fmt: skip
    total = None if frames is None else len(frames)

    def report() -> None:
        if progress is not None:
            progress(len(kept) + sum(skipped.values()), total)

    started = False
    for tile in tiles:
        if not started:  # the world is built when the first tile comes
            started = True
            report()
        image = None
        if with_images:
            png = run / "frames" / f"frame_{tile.frame:05d}.png"
            try:
                with Image.open(png) as im:
                    image = np.asarray(im).astype(np.uint16)
            except OSError as exc:
                raise InputError(f"{png}: cannot read the frame ({exc})") from None
        feats = extractor(tile.dem, image, tile.footprint_cells)
        if not all(math.isfinite(v) for v in feats.values()):
            skipped["features_nan"] += 1
            continue
        rows.append(feats)
        terrain = tile.world.terrain
        truth.append(truth_science(terrain, tile.footprint_xy_m, resolution_m=tile.cell_m).score)
        kept.append(tile.frame)
        report()
    report()
    names = list(rows[0]) if rows else []
    return Samples(
        {n: np.array([r[n] for r in rows], dtype=np.float64) for n in names},
        np.array(truth, dtype=np.float64),
        [str(run)] * len(kept),
        np.array(kept, dtype=np.int64),
        skipped,
    )


def spearman(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Spearman's rank correlation (scipy); NaN for fewer than three pairs or a constant."""
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return math.nan
    return float(spearmanr(a, b).statistic)


@dataclass(frozen=True)
class FlightRanking:
    """How a flight's on-board richness ranked its frames against the truth score.

    ``frames`` are the frames rated on board whose footprint held enough measured DEM;
    ``richness`` and ``truth`` are theirs; ``rho`` their Spearman correlation; ``rated`` the
    frames ``science.json`` rates; ``skipped`` the rated frames left out, by reason
    (:func:`frame_samples`).
    """

    run: str
    frames: NDArray[np.int64]
    richness: NDArray[np.float64]
    truth: NDArray[np.float64]
    rho: float
    rated: int = 0
    skipped: dict[str, int] = field(default_factory=dict)


def rank_flight(
    run_dir: str | Path,
    *,
    scenario_root: str | Path | None = None,
    progress: Callable[[int, int | None], None] | None = None,
    overrides: Sequence[str] = (),
) -> FlightRanking:
    """The on-board richness of a flight (``science.json``) against the truth score of each
    frame (:func:`truth_science` over its true footprint).

    ``scenario_root``, ``progress`` (over the rated frames) and ``overrides`` are
    :func:`frame_samples`'s.

    Raises
    ------
    InputError
        The run folder or its ``science.json`` is missing or malformed.
    """
    run = Path(run_dir)
    path = run / "science.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        rated = {
            int(r["frame"]): float(r["richness"])
            for r in doc["frames"]
            if r.get("richness") is not None
        }
    except OSError as exc:
        raise InputError(f"{path}: cannot read the on-board science ({exc})") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: not an ILP science record ({exc!r})") from None
    frames = sorted(rated)
    truth = frame_samples(
        run, _no_features, frames=frames, scenario_root=scenario_root, progress=progress,
        overrides=overrides,
    )  # fmt: skip
    keep = [int(f) for f in truth.frame]
    rich = np.array([rated[f] for f in keep], dtype=np.float64)
    return FlightRanking(run.name, np.asarray(keep, np.int64), rich, truth.truth,
                         spearman(rich, truth.truth), len(frames), truth.skipped)  # fmt: skip


def _no_features(
    dem: Dem, image: NDArray[Any] | None, footprint_cells: float | None
) -> dict[str, float]:
    return {}


def initial_rule_base(source: str | Path | None = None, extractor: str = "coarse") -> TSSystem:
    """The hand-written rule base the calibration starts from.

    Parameters
    ----------
    source : str or Path, optional
        A YAML rule base; by default the one shipped for ``extractor``.
    extractor : {"coarse", "full"}
        Whose shipped rule base (``ilp/data/science/richness-coarse[-plus]-rules.yaml``).
    """
    if source is not None:
        return load_system(source)
    if extractor not in _RULES:
        raise InputError(f"no shipped rule base for the extractor {extractor!r}: {list(_RULES)}")
    text = resources.files(_DATA).joinpath(_RULES[extractor]).read_text(encoding="utf-8")
    return load_system(yaml.safe_load(text))


def shipped_richness(name: str = "richness-coarse") -> TSSystem:
    """A calibrated richness system shipped with ILP (``ilp/data/science/NAME.yaml``).

    ``richness-coarse`` reads :data:`~ilp.onboard.science.features.COARSE_FEATURES` only;
    ``richness-full`` also the deeper levels' features (:data:`FULL_INPUTS`).
    """
    if name not in _SHIPPED:
        raise InputError(f"no shipped richness system {name!r}; there are {list(_SHIPPED)}")
    text = resources.files(_DATA).joinpath(_SHIPPED[name]).read_text(encoding="utf-8")
    return load_system(yaml.safe_load(text))


@dataclass(frozen=True)
class CalibrationResult:
    """A fitted system and how well it and its starting point rank held-out frames.

    Attributes
    ----------
    system : TSSystem
        The trained system, rounded as :func:`write_system` writes it (the figures are its).
    rho_initial_test, rho_fitted_test : float
        Spearman ρ with the truth on the test frames, of the hand rule base and the trained.
    rho_initial_train, rho_fitted_train : float
        The same on the training frames.
    rms_train : float
        RMS residual of the trained system on its training frames.
    rho_test_per_run : dict of str to float
        The trained system's ρ within each test flight alone.
    n_train, n_test : int
        Frames used.
    """

    system: TSSystem
    rho_initial_test: float
    rho_fitted_test: float
    rho_initial_train: float
    rho_fitted_train: float
    rms_train: float
    rho_test_per_run: dict[str, float]
    n_train: int
    n_test: int


def richness(system: TSSystem, features: Mapping[str, NDArray[np.float64]]) -> NDArray[np.float64]:
    """A system's output clipped to [0, 1]: first-order consequents can overshoot a little."""
    out: NDArray[np.float64] = np.clip(system(features), 0.0, 1.0)
    return out


def _inputs(system: TSSystem, s: Samples, where: str) -> dict[str, NDArray[np.float64]]:
    missing = [n for n in system.names if n not in s.features]
    if missing:
        raise InputError(f"{where}: the rule base reads {missing}, the extractor gives none")
    return {n: s.features[n] for n in system.names}


def calibrate(
    train: Samples,
    test: Samples,
    initial: TSSystem,
    *,
    tune_memberships: bool = True,
    max_evaluations: int = 200,
    within: float = 0.0,
) -> CalibrationResult:
    """Train a copy of ``initial`` on ``train``; judge both on ``test`` (Spearman ρ).

    ``within`` > 0 weighs the ordering of the frames inside each training flight that many
    times more besides the pooled residual (:meth:`TSSystem.fit_consequents`).

    Raises
    ------
    InputError
        If the rule base reads a feature the samples lack, or a set has no frames.
    """
    if len(train) < 3 or len(test) < 3:
        raise InputError(f"too few frames to calibrate: {len(train)} train, {len(test)} test")
    x_tr, x_te = _inputs(initial, train, "train"), _inputs(initial, test, "test")
    start = load_system(initial.to_dict())
    rho0_te = spearman(richness(start, x_te), test.truth)
    rho0_tr = spearman(richness(start, x_tr), train.truth)
    fitted = load_system(initial.to_dict())
    fitted.fit(
        x_tr, train.truth, tune_memberships=tune_memberships, max_evaluations=max_evaluations,
        groups=np.asarray(train.run), within=within,
    )  # fmt: skip
    # Judged as it ships: rounded as write_system writes it.
    fitted = rounded(fitted)
    rms = float(np.sqrt(np.mean((fitted(x_tr) - train.truth) ** 2)))
    y_te = richness(fitted, x_te)
    per_run: dict[str, float] = {}
    runs = np.array(test.run)
    for r in dict.fromkeys(test.run):
        sel = runs == r
        per_run[r] = spearman(y_te[sel], test.truth[sel])
    return CalibrationResult(
        system=fitted,
        rho_initial_test=rho0_te,
        rho_fitted_test=spearman(y_te, test.truth),
        rho_initial_train=rho0_tr,
        rho_fitted_train=spearman(richness(fitted, x_tr), train.truth),
        rms_train=rms,
        rho_test_per_run=per_run,
        n_train=len(train),
        n_test=len(test),
    )


def _sig(x: float, digits: int) -> float:
    return float(f"{x:.{digits}g}")


def rounded(system: TSSystem, digits: int = 6) -> TSSystem:
    """The system with every parameter and coefficient rounded to ``digits`` significant digits.

    What :func:`write_system` writes, so that what is measured is what ships.
    """
    inputs = {
        v: {t: Membership(m.shape, tuple(_sig(q, digits) for q in m.params)) for t, m in ts.items()}
        for v, ts in system.inputs.items()
    }
    rules = [
        replace(
            r,
            constant=_sig(r.constant, digits),
            coefficients=tuple((v, _sig(c, digits)) for v, c in r.coefficients),
        )
        for r in system.rules
    ]
    return TSSystem(inputs, rules, system.tnorm, system.default)


def write_system(path: str | Path, system: TSSystem, header: str = "") -> Path:
    """Write a system as YAML that :func:`~ilp.onboard.science.fuzzy.load_system` reads back.

    One line per membership and per rule; ``header`` lines come first as ``#`` comments.
    """
    path = Path(path)
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    lines += [f"tnorm: {system.tnorm}", f"default: {float(system.default)!r}", "inputs:"]
    for v, terms in system.inputs.items():
        lines.append(f"  {v}:")
        for t, m in terms.items():
            lines.append(f"    {t}: [{', '.join([m.shape, *(repr(float(q)) for q in m.params)])}]")
    lines.append("rules:")
    # JSON strings are YAML double-quoted scalars: a rule is one line whatever its length.
    lines += [f"  - {json.dumps(r.text())}" for r in system.rules]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


_EXTRACTORS: dict[str, FeatureExtractor] = {
    "coarse": coarse_extractor,
    "full": full_extractor,
}


def _rank_main(argv: Sequence[str]) -> int:
    ap = argparse.ArgumentParser(
        prog="calibrate-richness rank",
        description="Spearman rho of each flight's on-board richness against the truth.",
    )
    ap.add_argument("runs", nargs="+", type=Path, help="Run folders (ilp fly).")
    ap.add_argument("--scenario-root", type=Path, default=None)
    args = ap.parse_args(argv)
    try:
        for run in args.runs:
            r = rank_flight(run, scenario_root=args.scenario_root)
            print(f"{r.run}: rho {r.rho:.3f} over {r.frames.size} frames "
                  f"(truth {r.truth.min():.3f}-{r.truth.max():.3f}, "
                  f"richness {r.richness.min():.3f}-{r.richness.max():.3f})")  # fmt: skip
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: samples from run folders, fit, report ρ, write the system; with
    ``rank RUN...`` first, each flight's on-board richness against the truth instead."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["rank"]:
        return _rank_main(argv[1:])
    ap = argparse.ArgumentParser(prog="calibrate-richness", description=__doc__.splitlines()[0])
    ap.add_argument("--train", nargs="+", type=Path, required=True, help="Training run folders.")
    ap.add_argument("--test", nargs="+", type=Path, required=True, help="Held-out run folders.")
    ap.add_argument("--out", type=Path, required=True, help="The YAML system to write.")
    ap.add_argument("--rules", type=Path, default=None, help="Starting rule base (YAML).")
    ap.add_argument("--extractor", choices=sorted(_EXTRACTORS), default="coarse")
    ap.add_argument("--no-tuning", action="store_true", help="Fit the consequents only.")
    ap.add_argument("--max-evaluations", type=int, default=200)
    ap.add_argument(
        "--within", type=float, default=0.0,
        help="Weight of the ordering inside each training flight (0: the pooled fit only).",
    )  # fmt: skip
    ap.add_argument(
        "--scenario-root", type=Path, default=None,
        help="Folder the runs' relative scenario paths are resolved from (default: here).",
    )  # fmt: skip
    ap.add_argument(
        "--held-out-json", type=Path, default=None,
        help="Also write the held-out frames' features, truth and the rho measured.",
    )  # fmt: skip
    args = ap.parse_args(argv)
    try:
        ex = _EXTRACTORS[args.extractor]
        root = args.scenario_root
        images = args.extractor == "full"
        train = Samples.concat(
            [frame_samples(r, ex, scenario_root=root, with_images=images) for r in args.train]
        )
        test = Samples.concat(
            [frame_samples(r, ex, scenario_root=root, with_images=images) for r in args.test]
        )
        initial = initial_rule_base(args.rules, args.extractor)
        res = calibrate(
            train, test, initial, tune_memberships=not args.no_tuning,
            max_evaluations=args.max_evaluations, within=args.within,
        )  # fmt: skip
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.held_out_json is not None:
        dump = {
            "run": [Path(r).name for r in test.run],
            "frame": test.frame.tolist(),
            "truth": test.truth.tolist(),
            "features": {k: test.features[k].tolist() for k in res.system.names},
            "rho_fitted": res.rho_fitted_test,
            "rho_initial": res.rho_initial_test,
        }
        args.held_out_json.parent.mkdir(parents=True, exist_ok=True)
        args.held_out_json.write_text(json.dumps(dump), encoding="utf-8")
    flown = []
    for r in [*args.train, *args.test]:
        sm = json.loads((r / "summary.json").read_text(encoding="utf-8"))
        flown.append(
            f"{r.name} = {sm['scenario']['file']} seed {sm['seed']}, {sm['frames']} frames"
        )
    per_run = ", ".join(f"{Path(k).name} {v:.3f}" for k, v in res.rho_test_per_run.items())
    header = "\n".join(
        [
            "Richness: a Takagi–Sugeno system on the "
            + ("coarse DEM features" if args.extractor == "coarse" else "features of every level"),
            "(ilp.onboard.science.features.coarse_features)"
            if args.extractor == "coarse"
            else "(ilp.onboard.science.assess.science_features, the image's too)",
            "calibrated against the truth science score (ilp.sim.science.truth_science;",
            "docs/science-truth.md).",
            f"Made {datetime.now(UTC):%Y-%m-%d %H:%M} UTC by:",
            "  python -m ilp.sim.calibrate --extractor " + args.extractor
            + (f" --within {args.within:g}" if args.within > 0 else "")
            + " --train " + " ".join(p.name for p in args.train)
            + " --test " + " ".join(p.name for p in args.test) + " --out " + args.out.name,
            "starting from the hand rule base "
            + (str(args.rules) if args.rules else "ilp/" + _RULES[args.extractor])
            + (" (consequents only)" if args.no_tuning else " (consequents, then memberships)"),
            "Flights (ilp fly SCENARIO --seed N --frames N --out RUN):",
            *(f"  {line}" for line in flown),
            f"Training: {res.n_train} frames of {len(args.train)} flights; "
            f"skipped {train.skipped}.",
            f"Held out: {res.n_test} frames of {len(args.test)} flights; "
            f"skipped {test.skipped}.",
            f"Spearman rho on the held-out frames: fitted {res.rho_fitted_test:.3f}, "
            f"hand rule base {res.rho_initial_test:.3f};",
            f"  per held-out flight (fitted): {per_run}.",
            f"Training: rho fitted {res.rho_fitted_train:.3f}, hand {res.rho_initial_train:.3f}; "
            f"RMS residual {res.rms_train:.4f}.",
            "The output is clipped to [0, 1] by its user (first-order consequents can overshoot).",
        ]
    )  # fmt: skip
    write_system(args.out, res.system, header)
    print(header)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
