"""The shell's model library: camera models, antenna tables, terrain and orbiter elements
uploaded from the page, checked, and kept for the flights (docs/shell.md, "Model library").

A :class:`Library` is a folder (the shell keeps it at ``<runs>/.shell/library``). Each item is
three files or two, all under names the library generates, never the client's:

- ``<kind>-<32 hex>.<suffix>``: the file as uploaded (``.yaml`` for the YAML kinds whatever
  the client called it, ``.tif`` or ``.img`` for terrain);
- ``<kind>-<32 hex>.json``: its metadata (the client's file name as a label only, size,
  SHA-256, time, what the file holds), written last and atomically, so an item is listed only
  once it is whole;
- ``<kind>-<32 hex>.png``: a terrain's hillshade preview.

An upload is written to a temporary file in the folder (``.upload-<hex>.part``), checked
there with the readers the CLI uses (:func:`ilp.camera.read_camera_yaml`,
:func:`ilp.orbit.load_antenna`, :func:`ilp.orbit.load_orbiter`, rasterio for terrain) and
renamed into place; a refused one leaves nothing behind. The readers' messages name the file
they read: the temporary file's path is replaced by the upload's label, so a message is the
CLI's for a file of that name and never shows the server's folders.

What each kind takes:

==========  =================  ===============  ===================================================
kind        suffixes           at most          content
==========  =================  ===============  ===================================================
camera      .yaml .yml         64 KiB           ROS ``camera_info`` or OpenCV FileStorage YAML
                                                (64 KiB: it then fits a ``CameraModelUplink``)
antenna     .yaml .yml         256 KiB          ``name``, ``off_boresight_deg``, ``gain_dbi``
orbiter     .yaml .yml         256 KiB          ``name``, ``epoch`` and six Keplerian elements
terrain     .tif .tiff .img    256 MiB          a GeoTIFF (TIFF or BigTIFF), or a PDS3 image
                                                with its label attached (``.img``); one band of
                                                heights, north-up, in a Mars CRS
==========  =================  ===============  ===================================================

One upload is one file, so the PDS forms whose label and data are two files (a PDS3 detached
``.lbl``, every PDS4 product: an ``.xml`` label beside its data) are refused with a message
saying so, as is an ISIS3 cube (``.cub``), whose label may point at other files; a PDS3
attached label that points at another file is refused too. GDAL opens a terrain with the one
driver its content was recognised as (GTiff or PDS), and writes nothing beside it.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import re
import time
import uuid
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import FileResponse, JSONResponse, Response
from numpy.typing import NDArray
from starlette.concurrency import run_in_threadpool

from ilp.errors import InputError
from ilp.ground.shell.params import strict_query
from ilp.ground.shell.runs import NotFoundError

__all__ = [
    "KINDS",
    "MAX_BYTES",
    "MAX_TERRAIN_CELLS",
    "PREVIEW_MAX_PX",
    "SUFFIXES",
    "SUN_AZIMUTH_DEG",
    "SUN_ELEVATION_DEG",
    "Library",
    "LibraryItem",
    "UploadRefused",
    "library_routes",
    "scenario_overrides",
]

Kind = Literal["camera", "antenna", "terrain", "orbiter"]

KINDS: tuple[Kind, ...] = ("camera", "antenna", "terrain", "orbiter")
"""The kinds of item the library holds."""

MAX_BYTES: dict[str, int] = {
    "camera": 64 * 1024,
    "antenna": 256 * 1024,
    "orbiter": 256 * 1024,
    "terrain": 256 * 1024 * 1024,
}
"""The largest upload of each kind, bytes. A camera file's 64 KiB is what a
``CameraModelUplink`` carries (65 536 characters)."""

SUFFIXES: dict[str, tuple[str, ...]] = {
    "camera": (".yaml", ".yml"),
    "antenna": (".yaml", ".yml"),
    "orbiter": (".yaml", ".yml"),
    "terrain": (".tif", ".tiff", ".img"),
}
"""The file-name suffixes each kind takes (case-insensitive)."""

MAX_TERRAIN_CELLS = 1 << 28
"""The most cells a terrain may have (16384²): a compressed GeoTIFF within the size limit
could otherwise unpack to more than the server's memory."""

PREVIEW_MAX_PX = 512
"""The hillshade preview's longer side at most, pixels (a smaller terrain keeps its size)."""

SUN_AZIMUTH_DEG = 315.0
"""The preview's sun: from the north-west (clockwise from north), the cartographic
convention, so that hills read as hills."""

SUN_ELEVATION_DEG = 45.0
"""The preview's sun elevation above the horizon."""

#: The suffix an item's file is stored under, by kind and uploaded suffix.
_STORED_SUFFIX = {
    ".yaml": ".yaml",
    ".yml": ".yaml",
    ".tif": ".tif",
    ".tiff": ".tif",
    ".img": ".img",
}
#: Terrain suffixes refused, and why (one upload is one file).
_REFUSED_TERRAIN = {
    ".lbl": "a PDS3 detached label points at a data file beside it",
    ".xml": "a PDS4 product is an .xml label beside its data file",
    ".cub": "an ISIS3 cube's label may point at other files",
}
_ONE_FILE = (
    "one upload is one file: upload a GeoTIFF (.tif), or a PDS3 image with its label "
    "attached (.img)"
)
#: An item's id: its kind and 32 hex digits (a uuid4), the stem of its files.
_ID = re.compile(r"(camera|antenna|terrain|orbiter)-[0-9a-f]{32}")
#: The temporary files of uploads under way.
_PART_PREFIX = ".upload-"
#: Temporary files older than this are a crashed upload's and removed when a library opens.
_STALE_PART_S = 3600.0
#: The longest label kept, characters.
_LABEL_MAX = 120
#: TIFF and BigTIFF, either byte order.
_TIFF_MAGIC = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")
#: A PDS3 label: an optional SFDU line, then PDS_VERSION_ID = PDS3.
_PDS3 = re.compile(rb"\A(?:CCSD[^\r\n]*\r?\n)?\s*PDS_VERSION_ID\s*=\s*PDS3\b")
#: A label's pointer (``^IMAGE = ...``) and the one form an attached label's takes: a record
#: or byte offset into the same file.
_POINTER = re.compile(r"^\s*\^(\w+)\s*=\s*(.*?)\s*$", re.MULTILINE)
_OFFSET = re.compile(r"\d+(\s*<BYTES>)?", re.IGNORECASE)
#: How much of a PDS3 file is searched for the end of its label.
_LABEL_SCAN_BYTES = 1 << 20
#: Mars' semi-major axis (IAU 2015, m) and how far a CRS's may be from it and still be Mars'
#: (MOLA's 3396.0 km sphere, the IAU 2000 and 2015 ellipsoids; the polar radius 3376.2 km).
_MARS_A_TOLERANCE_M = 25_000.0
#: Rows of a terrain read at once when its heights are scanned: at most this many cells.
_SCAN_CELLS = 1 << 22
#: The GDAL settings a terrain is read under: nothing written beside it, no folder listing.
_GDAL_ENV = {"GDAL_PAM_ENABLED": "NO", "GDAL_DISABLE_READDIR_ON_OPEN": "EMPTY_DIR"}


class UploadRefused(InputError):
    """An upload refused before its content was checked: too large (413), of a type the kind
    does not take (415) or empty (400).

    Parameters
    ----------
    status : int
        The HTTP status to answer with.
    message : str
        What is wrong.
    """

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class LibraryItem:
    """One item of the library.

    Attributes
    ----------
    id : str
        ``<kind>-<32 hex>``, the stem of its files.
    kind : str
        One of :data:`KINDS`.
    label : str
        The file name the client gave, as a label (no folders, no control characters, at
        most 120 characters). Never used as a path.
    file_name : str
        The name it is stored under (``<id>.<suffix>``); a ``TerrainReferenceUplink``'s
        ``file_name``.
    size_bytes : int
    sha256 : str
        Lower-case hex.
    uploaded_utc : str
        ISO 8601, UTC.
    summary : dict
        What the file holds, by kind (docs/shell.md).
    path : Path
        The stored file, for a flight's scenario (:func:`scenario_overrides`).
    preview_path : Path or None
        A terrain's hillshade PNG.
    """

    id: str
    kind: str
    label: str
    file_name: str
    size_bytes: int
    sha256: str
    uploaded_utc: str
    summary: dict[str, Any]
    path: Path
    preview_path: Path | None

    def to_json(self) -> dict[str, Any]:
        """What the API shows of the item: everything but the server's paths."""
        return {
            "id": self.id,
            "kind": self.kind,
            "label": self.label,
            "file_name": self.file_name,
            "size_bytes": self.size_bytes,
            "sha256": self.sha256,
            "uploaded_utc": self.uploaded_utc,
            "has_preview": self.preview_path is not None,
            "summary": self.summary,
        }


# ---------------------------------------------------------------------- names and types


def check_kind(kind: str) -> Kind:
    """``kind`` if it is one of :data:`KINDS`.

    Raises
    ------
    InputError
        If it is not.
    """
    for known in KINDS:
        if kind == known:
            return known
    raise InputError(f"unknown kind {kind[:40]!r} (the library holds: {', '.join(KINDS)})")


def upload_label(name: str) -> str:
    """The label of an upload from the file name its client gave: its last part after any
    ``/`` or ``\\``, without control characters, at most 120 characters.

    Only ever shown (and its suffix read): never a path.

    Examples
    --------
    >>> upload_label("../../etc/cam.yaml")
    'cam.yaml'
    >>> upload_label("C:\\\\Users\\\\me\\\\mro.yml")
    'mro.yml'
    """
    last = re.split(r"[/\\]", name)[-1]
    clean = "".join(c for c in last if c.isprintable()).strip()
    if len(clean) > _LABEL_MAX:
        _stem, dot, suffix = clean.rpartition(".")
        keep = f".{suffix}" if dot and len(suffix) <= 10 else ""
        clean = clean[: _LABEL_MAX - len(keep) - 1] + "…" + keep
    return clean


def _a(kind: str) -> str:
    """The kind with its article: "a camera", "an antenna"."""
    return f"an {kind}" if kind[:1] in "aeiou" else f"a {kind}"


def _suffix(kind: str, label: str) -> str:
    """The stored suffix of an upload of ``kind`` called ``label``.

    Raises
    ------
    UploadRefused
        415 if the kind does not take the name's suffix.
    """
    dot = label.rfind(".")
    suffix = label[dot:].lower() if dot > 0 else ""
    if suffix in SUFFIXES[kind]:
        return _STORED_SUFFIX[suffix]
    takes = ", ".join(SUFFIXES[kind])
    shown = repr(label) if label else "a file without a name"
    if kind == "terrain" and suffix in _REFUSED_TERRAIN:
        raise UploadRefused(415, f"{shown}: {_REFUSED_TERRAIN[suffix]}; {_ONE_FILE}")
    got = f"its suffix is {suffix!r}" if suffix else "it has no suffix"
    raise UploadRefused(415, f"{shown}: {_a(kind)} file must end in {takes}; {got}")


def _sniff(kind: str, suffix: str, head: bytes, label: str) -> None:
    """Check that an upload's first bytes are of its type.

    Raises
    ------
    UploadRefused
        415 if they are not.
    """
    if kind != "terrain":
        if b"\x00" in head:
            raise UploadRefused(415, f"{label}: not a text file (it holds NUL bytes)")
        return
    if suffix == ".tif" and not head.startswith(_TIFF_MAGIC):
        raise UploadRefused(415, f"{label}: not a TIFF file (no TIFF header); {_ONE_FILE}")
    if suffix == ".img" and _PDS3.match(head) is None:
        raise UploadRefused(
            415,
            f"{label}: not a PDS3 image with an attached label (it does not start with "
            f"PDS_VERSION_ID = PDS3); {_ONE_FILE}",
        )


def _check_text(path: Path, label: str) -> str:
    """A YAML upload's text.

    Raises
    ------
    UploadRefused
        415 if it is not UTF-8 text.
    """
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UploadRefused(
            415, f"{label}: not UTF-8 text (byte {exc.start} cannot be decoded)"
        ) from None
    if "\x00" in text:
        raise UploadRefused(415, f"{label}: not a text file (it holds NUL bytes)")
    return text


# ---------------------------------------------------------------------- the checks


@contextlib.contextmanager
def _named_as(tmp: Path, label: str) -> Iterator[None]:
    """Re-raise an InputError with the temporary path in its message replaced by the label
    (and any other mention of the library's folder dropped)."""
    try:
        yield
    except UploadRefused:
        raise
    except InputError as exc:
        raise InputError(_scrub(str(exc), tmp, label)) from None


def _scrub(message: str, tmp: Path, label: str) -> str:
    for form in (str(tmp), tmp.as_posix(), tmp.name):
        message = message.replace(form, label)
    return message.replace(str(tmp.parent), "<library>")


def _camera_summary(path: Path, label: str) -> dict[str, Any]:
    from ilp.camera import read_camera_yaml

    text = _check_text(path, label)
    with _named_as(path, label):
        cam = read_camera_yaml(path)
    # The rule read_camera_yaml tells the two formats apart by (CameraModelUplink's too).
    opencv = "!!opencv-matrix" in text or text.lstrip().startswith("%YAML:")
    hfov, vfov = cam.fov_deg
    return {
        "name": Path(label).stem if cam.name == path.stem else cam.name,
        "format": "opencv" if opencv else "ros_camera_info",
        "width": cam.width,
        "height": cam.height,
        "fx": cam.fx,
        "fy": cam.fy,
        "cx": cam.cx,
        "cy": cam.cy,
        "distortion_model": "plumb_bob",
        "distortion": list(cam.distortion),
        "fov_deg": [hfov, vfov],
    }


def _antenna_summary(path: Path, label: str) -> dict[str, Any]:
    from ilp.orbit import load_antenna

    _check_text(path, label)
    with _named_as(path, label):
        pattern = load_antenna(path)
    gains = pattern.gain_dbi
    peak = int(np.argmax(gains))
    return {
        "name": pattern.name,
        "peak_gain_dbi": gains[peak],
        "peak_off_boresight_deg": pattern.off_boresight_deg[peak],
        "min_gain_dbi": min(gains),
        "max_off_boresight_deg": pattern.off_boresight_deg[-1],
        "points": len(gains),
    }


def _orbiter_summary(path: Path, label: str) -> dict[str, Any]:
    from ilp.mars import MARS_RADIUS_M
    from ilp.orbit import load_orbiter

    _check_text(path, label)
    with _named_as(path, label):
        orbiter = load_orbiter(path)
    a_km = orbiter.semi_major_axis_km
    e = orbiter.eccentricity
    return {
        "name": orbiter.name,
        "epoch_utc": orbiter.epoch.isoformat().replace("+00:00", "Z"),
        "elements": {
            "semi_major_axis_km": a_km,
            "eccentricity": e,
            "inclination_deg": orbiter.inclination_deg,
            "raan_deg": orbiter.raan_deg,
            "arg_periapsis_deg": orbiter.arg_periapsis_deg,
            "mean_anomaly_deg": orbiter.mean_anomaly_deg,
        },
        "period_min": orbiter.period_s / 60.0,
        "periapsis_altitude_km": a_km * (1.0 - e) - MARS_RADIUS_M / 1000.0,
        "apoapsis_altitude_km": a_km * (1.0 + e) - MARS_RADIUS_M / 1000.0,
    }


def _check_pds3_label(path: Path, label: str) -> None:
    """A PDS3 attached label's pointers all point into its own file.

    Raises
    ------
    InputError
        If one names another file, or the label has no END.
    """
    with path.open("rb") as fh:
        head = fh.read(_LABEL_SCAN_BYTES).decode("latin-1")
    end = re.search(r"^\s*END\s*$", head, re.MULTILINE)
    if end is None:
        raise InputError(f"{label}: its PDS3 label has no END line in its first MiB")
    for pointer in _POINTER.finditer(head[: end.start()]):
        name, value = pointer.group(1), pointer.group(2)
        if _OFFSET.fullmatch(value) is None:
            raise InputError(
                f"{label}: its label's pointer ^{name} = {value[:60]} names another file; "
                f"{_ONE_FILE} whose pointers are offsets into it"
            )


def _mars_crs_problem(crs: Any) -> str | None:
    """Why a rasterio CRS is not a Mars one, or None when it is."""
    import pyproj

    from ilp.mars import MARS_EQUATORIAL_RADIUS_M

    try:
        ellipsoid = pyproj.CRS.from_wkt(crs.to_wkt()).ellipsoid
    except pyproj.exceptions.CRSError as exc:
        return f"its CRS cannot be read ({exc})"
    if ellipsoid is None:
        return "its CRS has no ellipsoid"
    a_m = float(ellipsoid.semi_major_metre)
    if abs(a_m - MARS_EQUATORIAL_RADIUS_M) > _MARS_A_TOLERANCE_M:
        return (
            f"its CRS is not a Mars one: {crs.to_string()[:80]!r} is on the ellipsoid "
            f"{ellipsoid.name!r} of semi-major axis {a_m / 1000:.3f} km "
            f"(Mars: {MARS_EQUATORIAL_RADIUS_M / 1000:.2f} km)"
        )
    return None


def _metres_per_unit(crs: Any) -> tuple[float, bool]:
    """How many metres a unit of a CRS's x axis is on Mars, and whether it is geographic."""
    import pyproj

    from ilp.mars import MARS_RADIUS_M

    p = pyproj.CRS.from_wkt(crs.to_wkt())
    if p.is_geographic:
        return math.radians(1.0) * MARS_RADIUS_M, True
    factor = p.axis_info[0].unit_conversion_factor if p.axis_info else 1.0
    return float(factor), False


def _where_on_mars(src: Any) -> dict[str, Any]:
    """A raster's extent in planetocentric latitude and east longitude on the IAU 2015
    sphere: its edges and inside sampled on a 21×21 grid, taken to Mars-fixed Cartesian on
    the raster's own datum (pyproj) and from there to latitude and longitude
    (:func:`ilp.mars.geographic_from_ecef`).

    Raises
    ------
    InputError
        If no point of the raster maps to Mars.
    """
    import pyproj
    from pyproj.crs import GeocentricCRS

    from ilp.mars import geographic_from_ecef

    crs = pyproj.CRS.from_wkt(src.crs.to_wkt())
    to_ecef = pyproj.Transformer.from_crs(crs, GeocentricCRS(datum=crs.datum), always_xy=True)
    t = src.transform
    cols, rows = np.meshgrid(np.linspace(0, src.width, 21), np.linspace(0, src.height, 21))
    xs = t.c + cols * t.a
    ys = t.f + rows * t.e
    ex, ey, ez = to_ecef.transform(xs.ravel(), ys.ravel(), np.zeros(xs.size))
    p = np.stack([np.asarray(ex), np.asarray(ey), np.asarray(ez)], axis=-1)
    ok = np.all(np.isfinite(p), axis=1) & (np.linalg.norm(p, axis=1) > 0)
    if not ok.any():
        raise InputError("no point of the raster maps to a place on Mars in its CRS")
    lat, lon, _ = geographic_from_ecef(p[ok])
    # The centre: the grid's middle point (10, 10), or the points' mean direction when the
    # middle lies outside the projection's domain.
    middle = 10 * 21 + 10
    mid_lat, mid_lon, _ = geographic_from_ecef(p[middle] if ok[middle] else p[ok].mean(axis=0))
    c_lat, c_lon = float(mid_lat), float(mid_lon)
    rel = (lon - c_lon + 180.0) % 360.0 - 180.0
    lon_min, lon_max = c_lon + float(rel.min()), c_lon + float(rel.max())
    lat_min, lat_max = float(lat.min()), float(lat.max())
    if lon_max - lon_min >= 359.0:
        lon_min, lon_max = -180.0, 180.0
    elif lon_min < -180.0:
        lon_min, lon_max = lon_min + 360.0, lon_max + 360.0
    return {
        "bounds_lat_lon_deg": {
            "lat_min": lat_min,
            "lat_max": lat_max,
            "lon_min": lon_min,
            "lon_max": lon_max,
        },
        "centre_lat_lon_deg": [c_lat, c_lon],
    }


def _height_range(src: Any) -> tuple[float, float, float]:
    """The lowest and highest valid height of band 1 and the share of cells that are valid,
    read a block of rows at a time."""
    nodata = src.nodatavals[0]
    rows_at_once = max(1, _SCAN_CELLS // max(src.width, 1))
    lo, hi, valid = math.inf, -math.inf, 0
    from rasterio.windows import Window

    for r0 in range(0, src.height, rows_at_once):
        n = min(rows_at_once, src.height - r0)
        z = src.read(1, window=Window(0, r0, src.width, n)).astype(np.float64, copy=False)
        ok = np.isfinite(z)
        if nodata is not None and not math.isnan(nodata):
            ok &= z != nodata
        if ok.any():
            zs = z[ok]
            lo, hi = min(lo, float(zs.min())), max(hi, float(zs.max()))
            valid += int(ok.sum())
    return lo, hi, valid / float(src.width * src.height)


def _preview(src: Any, metres_per_unit: float, geographic: bool, lat_c: float) -> bytes:
    """The hillshade PNG of band 1, downsampled (average) to at most PREVIEW_MAX_PX a side,
    its grey levels stretched from the 1st to the 99th percentile; no-data cells
    transparent."""
    from PIL import Image
    from rasterio.enums import Resampling
    from rasterio.transform import Affine

    from ilp.dem import Dem
    from ilp.ground.report import hillshade

    scale = max(src.width, src.height) / PREVIEW_MAX_PX
    if scale > 1.0:
        shape = (max(1, round(src.height / scale)), max(1, round(src.width / scale)))
    else:
        shape = (src.height, src.width)
    z = src.read(1, out_shape=shape, resampling=Resampling.average, masked=True)
    heights: NDArray[np.float64] = np.ma.filled(z.astype(np.float64), np.nan)
    heights[~np.isfinite(heights)] = np.nan
    t = src.transform
    cell_x_m = t.a * src.width / shape[1] * metres_per_unit
    cell_y_m = -t.e * src.height / shape[0] * metres_per_unit
    if geographic:  # a degree of longitude shrinks toward the poles
        cell_x_m *= max(math.cos(math.radians(lat_c)), 0.01)
    dem = Dem(heights, Affine(cell_x_m, 0.0, 0.0, 0.0, -cell_y_m, 0.0), None, math.nan)
    shade = hillshade(dem, SUN_AZIMUTH_DEG, SUN_ELEVATION_DEG)
    # Stretched from its 1st to its 99th percentile: Mars' relief at a DEM's cell size is
    # gentle, and its shading unstretched is a flat grey.
    lo, hi = np.percentile(shade[np.isfinite(heights)], [1.0, 99.0])
    if hi - lo > 1e-3:
        shade = np.clip((shade - lo) / (hi - lo), 0.0, 1.0)
    grey = np.round(shade * 255.0).astype(np.uint8)
    alpha = np.where(np.isfinite(heights), 255, 0).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(np.dstack([grey, alpha])).save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def _terrain_summary(path: Path, suffix: str, label: str) -> tuple[dict[str, Any], bytes]:
    """A terrain upload's summary and its hillshade preview PNG.

    Raises
    ------
    InputError
        If it is not a north-up single-band raster of heights in a Mars CRS.
    """
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

    driver = "GTiff" if suffix == ".tif" else "PDS"
    if driver == "PDS":
        _check_pds3_label(path, label)
    try:
        with (
            rasterio.Env(**_GDAL_ENV),
            warnings.catch_warnings(),
        ):
            # A raster without georeference is said below; rasterio's warning would only
            # precede it (and with warnings as errors replace it).
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(path, driver=driver) as src:
                return _read_terrain(src, driver, label)
    except RasterioIOError as exc:
        raise InputError(
            _scrub(f"{label}: not a raster GDAL can read ({exc})", path, label)
        ) from None


def _read_terrain(src: Any, driver: str, label: str) -> tuple[dict[str, Any], bytes]:
    """The checks and the summary of an open terrain raster (:func:`_terrain_summary`)."""
    from ilp.dem import Dem

    if src.count != 1:
        raise InputError(
            f"{label}: a terrain must hold one band of heights, the file has {src.count}"
        )
    dtype = np.dtype(src.dtypes[0])
    if not (np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating)):
        raise InputError(f"{label}: heights must be integers or reals, the band is {dtype}")
    cells = src.width * src.height
    if cells > MAX_TERRAIN_CELLS:
        raise InputError(
            f"{label}: {src.width} × {src.height} cells is more than the library takes "
            f"({MAX_TERRAIN_CELLS} cells, 16384²)"
        )
    if src.transform.is_identity:
        raise InputError(f"{label}: the raster has no georeference (identity transform)")
    # The checks of ilp.dem.Dem (north-up, positive x and negative y cell sizes), on a cell.
    try:
        Dem(np.zeros((1, 1), dtype=np.float32), src.transform, None, None)
    except InputError as exc:
        raise InputError(f"{label}: {exc}") from None
    if src.crs is None:
        raise InputError(
            f"{label}: the raster has no CRS, so where it lies on Mars is unknown "
            "(write it with a Mars CRS, e.g. IAU_2015:49900)"
        )
    problem = _mars_crs_problem(src.crs)
    if problem is not None:
        raise InputError(f"{label}: {problem}")
    lo, hi, valid_share = _height_range(src)
    if valid_share == 0.0:
        raise InputError(f"{label}: the raster holds no valid height (every cell is no-data)")
    try:
        where = _where_on_mars(src)
    except InputError as exc:
        raise InputError(f"{label}: {exc}") from None
    metres, geographic = _metres_per_unit(src.crs)
    lat_c = where["centre_lat_lon_deg"][0]
    rx, ry = float(src.transform.a), float(-src.transform.e)
    rx_m = rx * metres * (max(math.cos(math.radians(lat_c)), 0.01) if geographic else 1.0)
    png = _preview(src, metres, geographic, lat_c)
    nodata = src.nodatavals[0]
    summary = {
        "format": "GeoTIFF" if driver == "GTiff" else "PDS3",
        "crs_name": _crs_name(src.crs),
        "crs_geographic": geographic,
        "width": src.width,
        "height": src.height,
        "dtype": str(dtype),
        "nodata": None if nodata is None or math.isnan(nodata) else float(nodata),
        "resolution": [rx, ry],
        "resolution_unit": "deg" if geographic else "m" if metres == 1.0 else f"{metres} m",
        "resolution_m": [rx_m, ry * metres],
        "height_range_m": [lo, hi],
        "valid_fraction": valid_share,
        **where,
        "preview": {
            "sun_azimuth_deg": SUN_AZIMUTH_DEG,
            "sun_elevation_deg": SUN_ELEVATION_DEG,
        },
    }
    return summary, png


def _crs_name(crs: Any) -> str:
    import pyproj

    try:
        return str(pyproj.CRS.from_wkt(crs.to_wkt()).name).strip()
    except pyproj.exceptions.CRSError:
        return str(crs.to_string())[:120]


# ---------------------------------------------------------------------- the library


def _write_atomic(path: Path, data: bytes) -> None:
    """Write a file by a temporary one beside it, renamed into place."""
    part = path.with_name(f"{_PART_PREFIX}{uuid.uuid4().hex}.part")
    try:
        with part.open("wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(part, path)
    finally:
        part.unlink(missing_ok=True)


class Library:
    """The model library in a folder (created on demand).

    Parameters
    ----------
    root : Path
        The folder; created, with its parents, when the first upload comes.
    max_total_bytes : int
        The most the library's files may take together; an upload beyond is refused (413).

    Examples
    --------
    >>> lib = Library(tmp / "library")                                  # doctest: +SKIP
    >>> item = lib.add("camera", Path("cam.yaml").read_bytes(), "cam.yaml")  # doctest: +SKIP
    >>> lib.path_of(item.id, "camera")                                  # doctest: +SKIP
    PosixPath('.../library/camera-3f2c....yaml')
    """

    def __init__(self, root: Path, max_total_bytes: int = 4 * 1024**3) -> None:
        self.root = Path(root)
        self.max_total_bytes = int(max_total_bytes)
        self._remove_stale_parts()

    # -- reading

    def items(self, kind: str | None = None) -> list[LibraryItem]:
        """The items, newest first (of one kind when given).

        A sidecar that cannot be read, or whose file is gone, is skipped (and left alone).
        """
        if kind is not None:
            kind = check_kind(kind)
        if not self.root.is_dir():
            return []
        found = []
        for meta in self.root.glob("*.json"):
            if _ID.fullmatch(meta.stem) is None:
                continue
            item = self._load(meta)
            if item is not None and (kind is None or item.kind == kind):
                found.append(item)
        return sorted(found, key=lambda i: (i.uploaded_utc, i.id), reverse=True)

    def _load(self, meta: Path) -> LibraryItem | None:
        try:
            doc = json.loads(meta.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict):
            return None
        item_id = meta.stem
        file_name = doc.get("file_name")
        suffixes = {_STORED_SUFFIX[s] for s in SUFFIXES[item_id.split("-", 1)[0]]}
        if not isinstance(file_name, str) or file_name not in {item_id + s for s in suffixes}:
            return None
        path = self.root / file_name
        if not path.is_file():
            return None
        preview = self.root / f"{item_id}.png"
        try:
            return LibraryItem(
                id=item_id,
                kind=item_id.split("-", 1)[0],
                label=str(doc["label"]),
                file_name=file_name,
                size_bytes=int(doc["size_bytes"]),
                sha256=str(doc["sha256"]),
                uploaded_utc=str(doc["uploaded_utc"]),
                summary=dict(doc["summary"]),
                path=path,
                preview_path=preview if preview.is_file() else None,
            )
        except (KeyError, TypeError, ValueError):
            return None

    def get(self, item_id: str) -> LibraryItem:
        """The item ``item_id``, looked up among those :meth:`items` lists (the id is never
        joined to a path).

        Raises
        ------
        NotFoundError
            If the library holds no such item.
        """
        for item in self.items():
            if item.id == item_id:
                return item
        shown = repr(item_id) if len(item_id) <= 80 else repr(item_id[:77] + "...")
        raise NotFoundError(f"no item {shown} in the model library")

    def path_of(self, item_id: str, kind: str) -> Path:
        """The stored file of an item of ``kind``, for a flight's scenario.

        Raises
        ------
        NotFoundError
            If there is no such item.
        InputError
            If it is of another kind.
        """
        item = self.get(item_id)
        if item.kind != check_kind(kind):
            raise InputError(f"library item {item_id!r} is {_a(item.kind)}, not {_a(kind)}")
        return item.path

    def text_of(self, item_id: str) -> str:
        """A YAML item's text (a camera's, for a ``CameraModelUplink``'s ``yaml_text``; its
        summary's ``format`` is the uplink's ``format``).

        Raises
        ------
        NotFoundError
            If there is no such item.
        InputError
            If it is a terrain.
        """
        item = self.get(item_id)
        if item.kind == "terrain":
            raise InputError(f"library item {item_id!r} is a terrain, not a text file")
        return item.path.read_text(encoding="utf-8")

    # -- writing

    def new_part(self) -> Path:
        """A fresh temporary file's path in the library (the folder created), for an upload
        to be written to before :meth:`add_file`."""
        self.root.mkdir(parents=True, exist_ok=True)
        return self.root / f"{_PART_PREFIX}{uuid.uuid4().hex}.part"

    def add(self, kind: str, data: bytes, name: str) -> LibraryItem:
        """Check an upload and keep it (:meth:`add_file` on the bytes)."""
        kind = check_kind(kind)
        if len(data) > MAX_BYTES[kind]:
            raise UploadRefused(413, _too_large(kind))
        part = self.new_part()
        part.write_bytes(data)
        return self.add_file(kind, part, name)

    def add_file(self, kind: str, part: Path, name: str) -> LibraryItem:
        """Check an upload written to ``part`` (from :meth:`new_part`) and keep it under a
        generated name; ``part`` is gone afterwards, whatever happens.

        Parameters
        ----------
        kind : str
            One of :data:`KINDS`.
        part : Path
            The upload's bytes.
        name : str
            The file name the client gave: a label, and its suffix the type.

        Returns
        -------
        LibraryItem

        Raises
        ------
        UploadRefused
            413 too large (or the library full), 415 a type the kind does not take, 400 empty.
        InputError
            The reader's message (the CLI's) when the content is bad.
        """
        try:
            kind = check_kind(kind)
            label = upload_label(name)
            suffix = _suffix(kind, label)
            size = part.stat().st_size
            if size == 0:
                raise UploadRefused(400, f"{label}: the upload is empty")
            if size > MAX_BYTES[kind]:
                raise UploadRefused(413, _too_large(kind))
            held = sum(i.size_bytes for i in self.items())
            if held + size > self.max_total_bytes:
                raise UploadRefused(
                    413,
                    f"the model library is full ({held} of {self.max_total_bytes} bytes): "
                    "delete an item first",
                )
            with part.open("rb") as fh:
                head = fh.read(64)
            _sniff(kind, suffix, head, label)
            preview: bytes | None = None
            if kind == "camera":
                summary = _camera_summary(part, label)
            elif kind == "antenna":
                summary = _antenna_summary(part, label)
            elif kind == "orbiter":
                summary = _orbiter_summary(part, label)
            else:
                summary, preview = _terrain_summary(part, suffix, label)
            return self._keep(kind, part, label, suffix, summary, preview)
        finally:
            part.unlink(missing_ok=True)

    def _keep(
        self,
        kind: str,
        part: Path,
        label: str,
        suffix: str,
        summary: dict[str, Any],
        preview: bytes | None,
    ) -> LibraryItem:
        item_id = f"{kind}-{uuid.uuid4().hex}"
        file_name = item_id + suffix
        digest = hashlib.sha256()
        with part.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
        doc = {
            "schema": "ilp.shell-library-item/1",
            "kind": kind,
            "label": label,
            "file_name": file_name,
            "size_bytes": part.stat().st_size,
            "sha256": digest.hexdigest(),
            "uploaded_utc": datetime.now(UTC)
            .isoformat(timespec="microseconds")
            .replace("+00:00", "Z"),
            "summary": summary,
        }
        path = self.root / file_name
        meta = self.root / f"{item_id}.json"
        png = self.root / f"{item_id}.png"
        try:
            if preview is not None:
                _write_atomic(png, preview)
            os.replace(part, path)
            _write_atomic(meta, json.dumps(doc, indent=1, allow_nan=False).encode("utf-8"))
        except BaseException:
            for p in (meta, path, png):
                p.unlink(missing_ok=True)
            raise
        return self.get(item_id)

    def delete(self, item_id: str) -> LibraryItem:
        """Remove an item: its metadata first (it is no longer listed), then its files.

        Raises
        ------
        NotFoundError
            If there is no such item.
        """
        item = self.get(item_id)
        (self.root / f"{item.id}.json").unlink(missing_ok=True)
        item.path.unlink(missing_ok=True)
        if item.preview_path is not None:
            item.preview_path.unlink(missing_ok=True)
        return item

    def _remove_stale_parts(self) -> None:
        if not self.root.is_dir():
            return
        now = time.time()
        for part in self.root.glob(f"{_PART_PREFIX}*.part"):
            with contextlib.suppress(OSError):
                if now - part.stat().st_mtime > _STALE_PART_S:
                    part.unlink()


def _too_large(kind: str) -> str:
    limit = MAX_BYTES[kind]
    shown = f"{limit // 1024**2} MiB" if limit >= 1024**2 else f"{limit // 1024} KiB"
    return f"{_a(kind)} upload may be at most {shown} ({limit} bytes)"


# ---------------------------------------------------------------------- for the flights

TerrainRole = Literal["terrain", "mola", "hrsc"]
AntennaRole = Literal["site", "orbiter"]


def scenario_overrides(item: LibraryItem, role: str | None = None) -> list[str]:
    """The scenario overrides (``ilp fly --set``, :func:`ilp.scenario.load_scenario`'s
    ``overrides``) that fly with a library item.

    ======== ================== =========================================================
    kind     role               overrides
    ======== ================== =========================================================
    camera   (none)             ``camera.calibration_file=<path>``
    terrain  ``terrain`` (def.) ``terrain.source=file``, ``terrain.path=<path>``: the truth
    terrain  ``mola``, ``hrsc`` ``reference.<role>.source=file``, ``reference.<role>.path=...``
                                (and ``enabled=true``): an orbital reference DEM
    antenna  ``site`` (def.)    ``comms.link.site_antenna=<path>``: the balloon's antenna
    antenna  ``orbiter``        ``comms.link.orbiter_antenna=<path>``
    orbiter  (none)             ``comms.orbiters=[<path>]``, ``comms.windows=null``,
                                ``comms.periodic=null``: passes predicted for this orbiter
                                alone (the comms section takes one source of windows)
    ======== ================== =========================================================

    Each path is the stored file's, absolute, written as a JSON string (which YAML reads as
    it is, whatever characters the folder's name holds).

    Raises
    ------
    InputError
        If the role is not one the item's kind takes.

    Examples
    --------
    >>> scenario_overrides(camera_item)                           # doctest: +SKIP
    ['camera.calibration_file="/home/me/runs/.shell/library/camera-3f2c....yaml"']
    """
    path = json.dumps(str(item.path.resolve()))
    roles: dict[str, tuple[str, ...]] = {
        "camera": (),
        "orbiter": (),
        "terrain": ("terrain", "mola", "hrsc"),
        "antenna": ("site", "orbiter"),
    }
    takes = roles[item.kind]
    if role is not None and role not in takes:
        what = ", ".join(repr(r) for r in takes) if takes else "none"
        raise InputError(f"{_a(item.kind)} item takes the roles {what}, got {role!r}")
    if item.kind == "camera":
        return [f"camera.calibration_file={path}"]
    if item.kind == "orbiter":
        return [f"comms.orbiters=[{path}]", "comms.windows=null", "comms.periodic=null"]
    if item.kind == "antenna":
        which = "orbiter_antenna" if role == "orbiter" else "site_antenna"
        return [f"comms.link.{which}={path}"]
    if role in ("mola", "hrsc"):
        return [
            f"reference.{role}.enabled=true",
            f"reference.{role}.source=file",
            f"reference.{role}.path={path}",
        ]
    return ["terrain.source=file", f"terrain.path={path}"]


# ---------------------------------------------------------------------- the routes


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


def library_routes(library: Library) -> APIRouter:
    """The model library's API (docs/shell.md):

    ============================================  =========================================
    ``GET /api/library?kind=``                    the items, newest first
    ``POST /api/library/{kind}?name=<file>``      an upload: the raw file as the body
    ``GET /api/library/{id}``                     one item
    ``GET /api/library/{id}/file``                its file, as uploaded
    ``GET /api/library/{id}/preview.png``         a terrain's hillshade
    ``DELETE /api/library/{id}``                  remove it
    ============================================  =========================================

    An upload answers 201 with the item; 413 when it is larger than its kind takes (said by
    its Content-Length, or as soon as the body passes the limit), 415 for a suffix or content
    its kind does not take, 400 for a bad file (the CLI reader's message), each with a JSON
    error and nothing stored.
    """
    router = APIRouter()

    @router.get("/api/library")
    def list_items(request: Request) -> JSONResponse:
        params = strict_query(request, ("kind",))
        kind = params.get("kind")
        return JSONResponse({"items": [i.to_json() for i in library.items(kind)]})

    @router.post("/api/library/{kind}", response_model=None)
    async def upload(request: Request, kind: str) -> Response:
        params = strict_query(request, ("name",))
        checked = check_kind(kind)
        name = params.get("name")
        if name is None or not upload_label(name):
            raise InputError(
                "name: the upload's file name is needed (?name=cam.yaml): its suffix says "
                "what it is"
            )
        limit = MAX_BYTES[checked]
        try:
            _suffix(checked, upload_label(name))
            declared = request.headers.get("content-length")
            if declared is not None:
                if not declared.isdigit():
                    raise InputError(f"Content-Length must be a number, got {declared[:40]!r}")
                if int(declared) > limit:
                    raise UploadRefused(413, _too_large(checked))
            part = library.new_part()
            try:
                received = 0
                with part.open("wb") as fh:
                    async for chunk in request.stream():
                        received += len(chunk)
                        if received > limit:
                            raise UploadRefused(413, _too_large(checked))
                        fh.write(chunk)
            except BaseException:
                part.unlink(missing_ok=True)
                raise
            item = await run_in_threadpool(library.add_file, checked, part, name)
        except UploadRefused as exc:
            return _error(exc.status, str(exc))
        return JSONResponse(item.to_json(), status_code=201)

    @router.get("/api/library/{item_id}")
    def get_item(request: Request, item_id: str) -> JSONResponse:
        strict_query(request, ())
        return JSONResponse(library.get(item_id).to_json())

    @router.get("/api/library/{item_id}/file", response_model=None)
    def get_file(request: Request, item_id: str) -> Response:
        strict_query(request, ())
        item = library.get(item_id)
        media = "application/yaml" if item.kind != "terrain" else "application/octet-stream"
        if item.file_name.endswith(".tif"):
            media = "image/tiff"
        # The download's name is the stored one (the label is the client's, never a header).
        return FileResponse(item.path, media_type=media, filename=item.file_name)

    @router.get("/api/library/{item_id}/preview.png", response_model=None)
    def get_preview(request: Request, item_id: str) -> Response:
        strict_query(request, ())
        item = library.get(item_id)
        if item.preview_path is None:
            raise NotFoundError(f"library item {item_id!r} has no preview (only terrain has)")
        return FileResponse(item.preview_path, media_type="image/png")

    @router.delete("/api/library/{item_id}")
    def delete_item(request: Request, item_id: str) -> JSONResponse:
        strict_query(request, ())
        return JSONResponse({"deleted": library.delete(item_id).to_json()})

    return router
