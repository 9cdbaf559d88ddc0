"""The science assessment of a frame: its levels, its richness, and the stage in the frame loop.

:func:`assess` runs the levels asked for on a frame's DEM tile (and image) and maps the
feature vector to a richness in [0, 1] with a Takagi–Sugeno system of :class:`RichnessModel`:
of the shipped rule bases (``ilp/data/science/richness-*.yaml``), the one with the most inputs
that the levels run have all given.

:class:`ScienceStage` is the part of the on-board loop that decides, frame by frame, how deep
the assessment may go. A frame's DEM tile is the mosaic under its footprint, which is complete
only once no stereo pair still to come overlaps it (:meth:`ScienceStage.pair_in`), so frames
wait in a short queue; each cycle, in the time left after the other stages, the stage
assesses the waiting frames oldest first, each at the deepest levels the
:class:`~ilp.onboard.science.budget.TimeModel` predicts will fit (level by level: it stops
when the next level's predicted cost no longer fits what is really left), and records each
level's measured cost. A frame the queue cannot hold any longer leaves it unassessed (its
provisional priority stays); so does one whose tile has too few measured cells.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from typing import Any

import cv2
import numpy as np
from affine import Affine
from numpy.typing import NDArray

from ilp import _validate as check
from ilp.camera import CameraModel
from ilp.dem import Dem
from ilp.errors import InputError
from ilp.onboard.nav.pose import Pose
from ilp.onboard.science.budget import TimeModel
from ilp.onboard.science.features import Coarse, coarse_level
from ilp.onboard.science.fuzzy import TSSystem, load_system
from ilp.onboard.science.ridges import Ridges, extract_ridges
from ilp.onboard.science.segment import FULL_LEVELS, Segmentation, segment
from ilp.onboard.science.texture import image_texture

__all__ = [
    "LEVELS",
    "PRIORS_S",
    "Assessment",
    "RichnessModel",
    "ScienceStage",
    "assess",
    "frame_footprint",
    "inside_footprint",
    "level_block",
    "nominal_footprint_cells",
    "science_features",
]

#: The levels of the assessment, shallowest first (``segments`` joins the ``ridges``' crests;
#: ``texture`` reads the image).
LEVELS: tuple[str, ...] = ("coarse", *FULL_LEVELS)
#: Each level's cost on the development machine before any is measured, seconds: the
#: medians of benchmarks/bench_science.py on a 1024² frame, one core, rounded up.
PRIORS_S: tuple[float, ...] = (0.02, 0.06, 0.11, 0.05)
#: Tiles with fewer measured cells than this share are not assessed.
_MIN_VALID = 0.2
#: The most cells a side of the grid each level works on (the coarse level's, then the
#: ridges' and segments', which must be the same grid).
_MAX_CELLS = {"coarse": 256, "ridges": 512, "segments": 512}
#: Side of the codec's region-of-interest tiles, pixels (ilp.onboard.downlink.manager).
_ROI_TILE_PX = 256
#: Slope at which a cell's interest reaches 1 − 1/e, degrees (the ROI weights).
_ROI_SLOPE_DEG = 10.0


@dataclass(frozen=True)
class Assessment:
    """The science assessment of one frame.

    Attributes
    ----------
    frame : int
        Frame index.
    richness : float
        In [0, 1]; NaN when the frame was not assessed (``levels`` empty) or no rule base had
        its inputs.
    levels : tuple of str
        The levels run, in order.
    system : str or None
        The rule base that gave the richness.
    features : dict of str to float
        The feature vector of the levels run.
    timings_s : dict of str to float
        Measured cost of each level run on this computer, seconds.
    products : dict of str to object
        Each level's result (its geometry and maps).
    roi : ndarray or None
        Region-of-interest weight of each 256-px tile of the image, rows × columns.
    reason : str
        Why the frame was not assessed (empty when it was).
    bounds : tuple of float or None
        The rectangle (x_min, y_min, x_max, y_max) of the DEM tile, map metres.
    """

    frame: int
    richness: float
    levels: tuple[str, ...]
    system: str | None
    features: dict[str, float]
    timings_s: dict[str, float]
    products: dict[str, Any] = field(default_factory=dict)
    roi: NDArray[np.float64] | None = None
    reason: str = ""
    bounds: tuple[float, float, float, float] | None = None

    def record(self) -> dict[str, Any]:
        """A JSON-ready record (NaN as ``None``): the numbers, the geometry of each level
        (``ridges`` and ``channels`` as polylines ``xy_m``, ``craters`` as circles), metres
        to the centimetre."""
        geometry: dict[str, Any] = {}
        ridges = self.products.get("ridges")
        if isinstance(ridges, Ridges):
            geometry["ridges"] = {"ridges": _lines(ridges.lines_xy_m, ridges.prominence_m)}
        seg = self.products.get("segments")
        if isinstance(seg, Segmentation):
            c = seg.craters
            geometry["segments"] = {
                "craters": [
                    {"x_m": round(float(x), 2), "y_m": round(float(y), 2),
                     "diameter_m": round(float(d), 2), "depth_m": round(float(h), 2)}
                    for x, y, d, h in zip(c.x_m, c.y_m, c.diameter_m, c.depth_m, strict=True)
                ],
                "channels": _lines(seg.channels.lines_xy_m, seg.channels.depth_m),
            }  # fmt: skip
        return {
            "frame": self.frame,
            "richness": _finite(self.richness),
            "levels": list(self.levels),
            "system": self.system,
            "reason": self.reason,
            "features": {k: _finite(v) for k, v in self.features.items()},
            "timings_s": dict(self.timings_s),
            "geometry": geometry,
            "roi": None if self.roi is None else np.round(self.roi, 4).tolist(),
            "bounds": None if self.bounds is None else [round(v, 3) for v in self.bounds],
        }


def _lines(
    lines: Sequence[NDArray[np.float64]], values: NDArray[np.float64]
) -> list[dict[str, Any]]:
    return [
        {"xy_m": np.round(xy, 2).tolist(), "value_m": _finite(float(v))}
        for xy, v in zip(lines, values, strict=True)
    ]


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


class RichnessModel:
    """The rule bases that map a feature vector to a richness.

    Parameters
    ----------
    systems : mapping of str to TSSystem
        By name; each is used when every one of its inputs is known.
    """

    def __init__(self, systems: Mapping[str, TSSystem]) -> None:
        if not systems:
            raise InputError("a richness model needs at least one rule base")
        self.systems = dict(systems)

    @classmethod
    def shipped(cls) -> RichnessModel:
        """The rule bases shipped with ILP (``ilp/data/science/richness-*.yaml``)."""
        folder = resources.files("ilp") / "data" / "science"
        systems = {}
        for entry in sorted(folder.iterdir(), key=lambda e: e.name):
            name = entry.name
            if name.startswith("richness-") and name.endswith(".yaml"):
                systems[name[len("richness-") : -len(".yaml")]] = load_system(str(entry))
        return cls(systems)

    def richness(self, features: Mapping[str, float]) -> tuple[float, str | None]:
        """The richness and the name of the rule base that gave it (NaN, None: none could)."""
        known = {k for k, v in features.items() if math.isfinite(v)}
        usable = [
            (len(s.inputs), name) for name, s in self.systems.items() if set(s.inputs) <= known
        ]
        for _, name in sorted(usable, reverse=True):
            value = float(
                self.systems[name]({k: features[k] for k in self.systems[name].inputs})[0]
            )
            if math.isfinite(value):
                return min(max(value, 0.0), 1.0), name
        return math.nan, None


def nominal_footprint_cells(camera: CameraModel, height_m: float, cell_m: float) -> float:
    """The longer side of a nadir frame's footprint from ``height_m``, in DEM cells of
    ``cell_m``: the flight's scale for :func:`level_block`."""
    if not (math.isfinite(height_m) and height_m > 0 and math.isfinite(cell_m) and cell_m > 0):
        raise InputError(f"height and DEM cell must be positive, got {height_m} and {cell_m} m")
    return float(max(camera.footprint_m(height_m)) / cell_m)


def level_block(level: str, footprint_cells: float | None) -> int | None:
    """The averaging block of a level's grid, DEM cells: the smallest that keeps a footprint
    of ``footprint_cells`` within the level's grid at any heading (its bounding square is up
    to √2 times wider). ``None`` (no flight scale) lets each tile's own size decide."""
    if footprint_cells is None or level not in _MAX_CELLS:
        return None
    check.positive("footprint_cells", footprint_cells)
    return max(1, math.ceil(math.sqrt(2.0) * footprint_cells / _MAX_CELLS[level]))


def _run_level(
    name: str,
    dem: Dem,
    image: NDArray[Any] | None,
    bits: int,
    done: Mapping[str, Any],
    footprint_cells: float | None,
) -> tuple[dict[str, float], Any]:
    block = level_block(name, footprint_cells)
    if name == "coarse":
        coarse = coarse_level(dem, max_cells=_MAX_CELLS[name], block=block)
        return coarse.features, coarse
    if name == "ridges":
        ridges = extract_ridges(dem, max_cells=_MAX_CELLS[name], block=block)
        return ridges.features, ridges
    if name == "segments":
        seg = segment(dem, done["ridges"], max_cells=_MAX_CELLS[name], block=block)
        return seg.features, seg
    if name == "texture":
        if image is None:
            raise InputError("the texture level needs the frame's image")
        tex = image_texture(image, bits)
        return tex.features, tex
    raise InputError(f"unknown science level {name!r}; the levels are {list(LEVELS)}")


def assess(
    frame: int,
    dem: Dem,
    image: NDArray[Any] | None,
    bits: int,
    model: RichnessModel,
    levels: Sequence[str] = LEVELS,
    footprint_cells: float | None = None,
) -> Assessment:
    """Run ``levels`` (in the order of :data:`LEVELS`) on a tile and rate it.

    Without an image the texture level is left out; ``segments`` runs ``ridges`` first. A
    flight's tiles give ``footprint_cells`` (:func:`nominal_footprint_cells`), so all are
    analysed on grids of the same cell (:func:`level_block`); without it, each tile's size
    sets its grids.

    Raises
    ------
    InputError
        An unknown level.
    """
    return _run_levels(dem, image, bits, levels, footprint_cells).result(frame, model)


def science_features(
    dem: Dem,
    image: NDArray[Any] | None,
    bits: int,
    levels: Sequence[str] = LEVELS,
    footprint_cells: float | None = None,
) -> dict[str, float]:
    """The feature vector :func:`assess` rates (the same levels run, no richness)."""
    return dict(_run_levels(dem, image, bits, levels, footprint_cells).features)


def _run_levels(
    dem: Dem,
    image: NDArray[Any] | None,
    bits: int,
    levels: Sequence[str],
    footprint_cells: float | None,
) -> _Runner:
    unknown = [name for name in levels if name not in LEVELS]
    if unknown:
        raise InputError(f"unknown science levels {unknown}; the levels are {list(LEVELS)}")
    wanted = set(levels) | ({"ridges"} if "segments" in levels else set())
    if image is None:
        wanted.discard("texture")
    runner = _Runner(dem, image, bits, footprint_cells)
    for name in LEVELS:
        if name in wanted:
            runner.run(name)
    return runner


class _Runner:
    """The levels run so far on one tile."""

    def __init__(
        self, dem: Dem, image: NDArray[Any] | None, bits: int, footprint_cells: float | None
    ) -> None:
        self.dem, self.image, self.bits = dem, image, bits
        self.footprint_cells = footprint_cells
        self.features: dict[str, float] = {}
        self.products: dict[str, Any] = {}
        self.timings: dict[str, float] = {}

    def run(self, name: str) -> float:
        t0 = time.perf_counter()
        feats, product = _run_level(
            name, self.dem, self.image, self.bits, self.products, self.footprint_cells
        )
        cost = time.perf_counter() - t0
        self.features |= feats
        self.products[name] = product
        self.timings[name] = cost
        return cost

    def result(self, frame: int, model: RichnessModel) -> Assessment:
        value, system = model.richness(self.features)
        return Assessment(frame, value, tuple(self.products), system, dict(self.features),
                          dict(self.timings), dict(self.products))  # fmt: skip


def frame_footprint(camera: CameraModel, pose: Pose, ground_z_m: float) -> NDArray[np.float64]:
    """A frame's footprint on the plane ``z = ground_z_m``: the image border's rays (8 per
    side) met with the plane, (32, 2) map metres in order round the border.

    Raises
    ------
    InputError
        If a border ray does not reach the plane below the camera.
    """
    return _ground_points(camera, pose, ground_z_m, _border_pixels(camera))


def inside_footprint(dem: Dem, footprint_xy_m: NDArray[np.float64]) -> Dem:
    """The DEM with every cell whose centre lies outside the footprint polygon set to NaN."""
    z = np.where(_footprint_mask(dem, footprint_xy_m), dem.as_float(), np.nan)
    return Dem(z.astype(np.float32), dem.transform, dem.crs, math.nan)


def _cells(
    transform: Affine, xy: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Fractional (column, row) of map points, the grid's corner at (0, 0)."""
    inv = ~transform
    x, y = xy[:, 0], xy[:, 1]
    return inv.a * x + inv.b * y + inv.c, inv.d * x + inv.e * y + inv.f


def _footprint_mask(dem: Dem, footprint_xy_m: NDArray[np.float64]) -> NDArray[np.bool_]:
    cols, rows = _cells(dem.transform, footprint_xy_m)
    cols, rows = cols - 0.5, rows - 0.5  # cell centres at integer positions
    mask = np.zeros(dem.shape, np.uint8)
    # Sub-cell vertices (8 fractional bits), as OpenCV rasterises polygons.
    pts = np.round(np.stack([cols, rows], axis=1) * 256).astype(np.int32)
    cv2.fillPoly(mask, [pts], 1, lineType=cv2.LINE_8, shift=8)
    return mask > 0


def _border_pixels(camera: CameraModel, n: int = 8) -> NDArray[np.float64]:
    """Points along the image's outer edge (pixel centres are integers: the edge is at −½)."""
    w, h = camera.shape[1], camera.shape[0]
    t = np.linspace(0.0, 1.0, n + 1)[:-1]
    u = np.concatenate([t * w, np.full(n, float(w)), (1 - t) * w, np.zeros(n)]) - 0.5
    v = np.concatenate([np.zeros(n), t * h, np.full(n, float(h)), (1 - t) * h]) - 0.5
    return np.stack([u, v], axis=1)


def _ground_points(
    camera: CameraModel, pose: Pose, ground_z_m: float, uv: NDArray[np.float64]
) -> NDArray[np.float64]:
    rays = camera.rays(uv) @ np.asarray(pose.R_world_from_cam).T
    p = np.asarray(pose.p_cam_in_world, dtype=np.float64)
    down = rays[:, 2]
    if not np.all(down < -1e-6) or not p[2] > ground_z_m:
        raise InputError(
            f"the frame's footprint does not reach the ground at z = {ground_z_m:.1f} m "
            f"(camera at z = {p[2]:.1f} m)"
        )
    s = (ground_z_m - p[2]) / down
    return p[None, :2] + s[:, None] * rays[:, :2]


def _roi_weights(
    coarse: Coarse, camera: CameraModel, pose: Pose, ground_z_m: float
) -> NDArray[np.float64] | None:
    """Each 256-px image tile's interest: the mean of 1 − exp(−slope/10°) over its ground.

    The slope map of the coarse level, blurred over a quarter of a tile's ground size, is
    sampled at the ground points of a 4 × 4 grid of pixels inside each tile.
    """
    if coarse.slope_deg is None:
        return None
    interest = 1.0 - np.exp(-np.nan_to_num(coarse.slope_deg, nan=0.0) / _ROI_SLOPE_DEG)
    rows, cols = camera.shape
    tr, tc = -(-rows // _ROI_TILE_PX), -(-cols // _ROI_TILE_PX)
    k = 4
    uu = (np.arange(tc * k) + 0.5) * (cols / (tc * k))
    vv = (np.arange(tr * k) + 0.5) * (rows / (tr * k))
    u, v = np.meshgrid(uu, vv)
    ground = _ground_points(camera, pose, ground_z_m, np.stack([u.ravel(), v.ravel()], 1))
    col, row = _cells(coarse.dem.transform, ground)
    cell = abs(coarse.dem.transform.a)
    blur = max(1.0, 0.25 * _ROI_TILE_PX * _gsd(camera, pose, ground_z_m) / cell)
    smooth = cv2.GaussianBlur(interest.astype(np.float32), (0, 0), blur)
    r = np.clip(np.asarray(row, int), 0, smooth.shape[0] - 1)
    c = np.clip(np.asarray(col, int), 0, smooth.shape[1] - 1)
    samples = smooth[r, c].reshape(tr, k, tc, k).mean(axis=(1, 3)).astype(np.float64)
    return samples if np.any(samples > 0) else None


def _gsd(camera: CameraModel, pose: Pose, ground_z_m: float) -> float:
    """Ground size of a pixel at the image centre, metres."""
    return camera.gsd_m(float(pose.p_cam_in_world[2]) - ground_z_m)


@dataclass
class _Waiting:
    frame: int
    image: NDArray[Any]
    pose: Pose
    ground_z_m: float
    footprint: NDArray[np.float64]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        lo, hi = self.footprint.min(axis=0), self.footprint.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


class ScienceStage:
    """The assessment in the frame loop, within the time each cycle leaves (module docstring).

    Parameters
    ----------
    camera : CameraModel
    model : RichnessModel
    time_model : TimeModel
        Over :data:`LEVELS`, with the processor's slowdown.
    bits : int
        Significant bits of the frames.
    max_waiting : int
        Frames the queue holds; the oldest leaves unassessed when a new one would exceed it.
    settle_max : int
        A frame is ready at the latest once the pair starting this many frames after it is in
        the mosaic, even if later pairs still overlap it (a balloon that hovers).
    footprint_cells : float, optional
        The flight's scale (:func:`nominal_footprint_cells`): every tile is analysed on grids
        of the same cell (:func:`level_block`).
    """

    def __init__(
        self,
        camera: CameraModel,
        model: RichnessModel,
        time_model: TimeModel,
        bits: int,
        max_waiting: int = 12,
        settle_max: int = 6,
        footprint_cells: float | None = None,
    ) -> None:
        if tuple(time_model.levels) != LEVELS:
            raise InputError(f"the time model's levels must be {list(LEVELS)}")
        if max_waiting < 1:
            raise InputError(f"max_waiting must be >= 1, got {max_waiting}")
        if settle_max < 0:
            raise InputError(f"settle_max must be >= 0, got {settle_max}")
        self.camera, self.model, self.time_model = camera, model, time_model
        self.bits = int(bits)
        self.max_waiting, self.settle_max = int(max_waiting), int(settle_max)
        level_block("coarse", footprint_cells)  # checks it
        self.footprint_cells = footprint_cells
        self._waiting: deque[_Waiting] = deque()
        #: Footprint rectangles of the frames queued lately, by frame.
        self._seen: dict[int, tuple[float, float, float, float]] = {}
        #: Frames up to this index have their whole DEM tile in the mosaic.
        self._ready_through = -1
        _warm_up(self.bits)

    @property
    def waiting(self) -> list[int]:
        """The frames waiting for their assessment."""
        return [w.frame for w in self._waiting]

    def add(
        self, frame: int, image: NDArray[Any], pose: Pose, ground_z_m: float
    ) -> Assessment | None:
        """Queue a localised frame; returns the frame pushed out unassessed, if any (or this
        one, when its pose does not see the ground)."""
        try:
            footprint = frame_footprint(self.camera, pose, ground_z_m)
        except InputError as exc:
            return _skipped(frame, str(exc))
        waiting = _Waiting(frame, image, pose, ground_z_m, footprint)
        self._waiting.append(waiting)
        self._seen[frame] = waiting.bounds
        for old_frame in [f for f in self._seen if f < frame - 4 * self.max_waiting]:
            del self._seen[old_frame]
        if len(self._waiting) > self.max_waiting:
            old = self._waiting.popleft()
            return _skipped(old.frame, "no time in the cycles it waited")
        return None

    def pair_in(self, reference: int, index: int) -> None:
        """The stereo pair of frames ``reference`` and ``index`` is now in the mosaic.

        Pairs come in frame order and each covers only ground its second frame saw, so a
        queued frame whose footprint the second frame's footprint misses has every pair over
        it in the mosaic: its tile is complete (rectangles: a near miss waits one pair more).
        """
        last = self._seen.get(int(index))
        for w in self._waiting:
            if w.frame <= self._ready_through:
                continue
            clear = last is not None and not _overlap(last, w.bounds)
            if w.frame < index and (clear or w.frame <= reference - self.settle_max):
                self._ready_through = w.frame
            else:
                break

    def run(
        self,
        window: Callable[[tuple[float, float, float, float]], Dem],
        time_left_s: Callable[[], float],
    ) -> list[Assessment]:
        """Assess the ready frames, oldest first, while the cycle has time (flight seconds).

        ``window`` reads the mosaic over a rectangle; ``time_left_s`` says how much of the
        cycle is left on the flight computer now.
        """
        out: list[Assessment] = []
        while self._waiting and self._waiting[0].frame <= self._ready_through:
            if not self.time_model.choose(time_left_s()).levels:
                break
            out.append(self._assess(self._waiting.popleft(), window, time_left_s))
        return out

    def flush(self, window: Callable[[tuple[float, float, float, float]], Dem]) -> list[Assessment]:
        """Every waiting frame at every level (the flight is over: no cycle to fit)."""
        out = [self._assess(w, window, None) for w in self._waiting]
        self._waiting.clear()
        return out

    def _assess(
        self,
        w: _Waiting,
        window: Callable[[tuple[float, float, float, float]], Dem],
        time_left_s: Callable[[], float] | None,
    ) -> Assessment:
        tile = window(w.bounds)
        mask = _footprint_mask(tile, w.footprint)
        z = np.where(mask, tile.as_float(), np.nan).astype(np.float32)
        dem = Dem(z, tile.transform, tile.crs, math.nan)
        valid = float(np.isfinite(z).sum() / max(int(mask.sum()), 1))
        if valid < _MIN_VALID:
            return _skipped(w.frame, f"only {valid:.0%} of its DEM tile is measured")
        runner = _Runner(dem, w.image, self.bits, self.footprint_cells)
        for name in LEVELS:
            if time_left_s is not None:
                if self.time_model.predict_s(name) > time_left_s():
                    break
            self.time_model.record(name, runner.run(name))
        result = runner.result(w.frame, self.model)
        coarse = result.products.get("coarse")
        roi = None
        if isinstance(coarse, Coarse):
            roi = _roi_weights(coarse, self.camera, w.pose, w.ground_z_m)
        return replace(result, roi=roi, bounds=w.bounds)


def _overlap(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _warm_up(bits: int) -> None:
    """Run every level once on a small made-up tile, unrecorded: the compiled kernels load
    (or compile) now, before the flight, not into the first frame's measured cost."""
    rows, cols = np.mgrid[0:96, 0:96].astype(np.float64)
    r = np.hypot(rows - 48.0, cols - 48.0) / 20.0
    z = np.where(r < 1.0, 8.0 * (r**2 - 1.0), 1.5 * np.exp(-4.0 * (r - 1.0)))
    dem = Dem(z.astype(np.float32), Affine(5.0, 0.0, 0.0, 0.0, -5.0, 480.0), None, math.nan)
    image = ((1.0 + 0.5 * np.sin(cols / 3.0)) * 2 ** (bits - 2)).astype(np.uint16)
    runner = _Runner(dem, image, bits, None)
    for name in LEVELS:
        runner.run(name)


def _skipped(frame: int, reason: str) -> Assessment:
    return Assessment(frame, math.nan, (), None, {}, {}, {}, None, reason)
