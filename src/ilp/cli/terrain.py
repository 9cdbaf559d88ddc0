"""``ilp terrain ...``: terrain features, morphometry and absolute localisation of a DEM.

``ilp terrain features`` is a drop-in for GRASS's ``r.param.scale``, and its whole run, start
to exit, is what a user compares; so it does more for its start-up than the other commands. It
prints plain text, not rich (:func:`~ilp.cli.options.echo_table`); a plain command line of it
is parsed here, not by typer (:func:`simple_call`), so no pydantic loads; and it lets the
process end as soon as its files are closed (:func:`~ilp.cli.options.allow_quick_exit`).
"""

from __future__ import annotations

import functools
import inspect
import json
import re
import types
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Union, get_args, get_origin

import typer

from ilp.cli.options import allow_quick_exit, echo_table, print_rich, table

__all__ = [
    "simple_call",
    "terrain_app",
    "terrain_features",
    "terrain_locate",
    "terrain_morphometry",
]

terrain_app = typer.Typer(
    help="Terrain: features, morphometry and absolute localisation.", no_args_is_help=True
)

_SIZE = typer.Option("--size", help="Window side in cells (odd, >= 3).")
_EXPONENT = typer.Option("--exponent", help="Distance-weighting exponent, 0 to 4.")
_ZSCALE = typer.Option("--zscale", help="Factor on the heights (not on elev).")


@terrain_app.command("features")
def terrain_features(
    dem_path: Annotated[Path, typer.Argument(metavar="DEM", help="Input DEM (any GDAL raster).")],
    out_path: Annotated[Path, typer.Argument(metavar="OUT.tif", help="Class GeoTIFF to write.")],
    size: Annotated[int, _SIZE] = 3,
    slope_tolerance: Annotated[
        float, typer.Option("--slope-tolerance", help="Slope (deg) up to which a cell is level.")
    ] = 1.0,
    curvature_tolerance: Annotated[
        float,
        typer.Option(
            "--curvature-tolerance", help="Curvature (1/map unit) within +- of which planar."
        ),
    ] = 0.0001,
    exponent: Annotated[float, _EXPONENT] = 0.0,
    zscale: Annotated[float, _ZSCALE] = 1.0,
    constrained: Annotated[
        bool, typer.Option("--constrained", help="Fit through the centre cell (GRASS -c).")
    ] = False,
    auto_fraction: Annotated[
        float | None,
        typer.Option(
            "--auto-fraction", help="Pick the curvature tolerance leaving this share of features."
        ),
    ] = None,
    noise_sigma: Annotated[
        float | None,
        typer.Option(
            "--noise-sigma",
            help="Height noise sigma: derive both tolerances from it (replaces the two above).",
        ),
    ] = None,
    false_alarm: Annotated[
        float,
        typer.Option("--false-alarm", help="Chance that noise alone exceeds a derived tolerance."),
    ] = 0.01,
    png: Annotated[
        Path | None, typer.Option("--png", help="Also write the map in the paper's colours.")
    ] = None,
) -> None:
    """Classify every cell as planar, pit, channel, pass, ridge or peak (GRASS's codes 1-6).

    Writes a uint8 GeoTIFF on the DEM's grid and CRS, nodata 0 (edges, windows with no data).
    """
    import numpy as np

    from ilp import morphometry as mo
    from ilp.dem import Dem, read_dem, write_dem

    dem = read_dem(dem_path)
    if noise_sigma is not None:
        nt = mo.noise_thresholds(
            noise_sigma, size, mo.cell_size(dem), exponent, zscale, false_alarm, constrained
        )
        slope_tolerance, curvature_tolerance = nt.slope_tolerance, nt.curvature_tolerance
    fm = mo.features(
        dem,
        size=size,
        slope_tolerance=slope_tolerance,
        curvature_tolerance=curvature_tolerance,
        exponent=exponent,
        zscale=zscale,
        constrained=constrained,
        auto_fraction=auto_fraction,
    )
    # PackBits (run lengths, baseline TIFF: every reader has it): on a 2048² class map 22 ms
    # and 1.4 MB, against LZW's 55 ms and 0.5 MB and deflate's 200 ms and 0.6 MB.
    classes = Dem(fm.classes, dem.transform, dem.crs, float(mo.FEATURE_NODATA))
    write_dem(out_path, classes, compress="packbits")
    typer.echo(f"wrote {out_path}")
    if png is not None:
        from ilp.ground.terrain import write_feature_png

        write_feature_png(png, fm.classes)
        typer.echo(f"wrote {png}")
    counts = [int(np.count_nonzero(fm.classes == code)) for code in mo.FEATURE_NAMES]
    valid = max(sum(counts), 1)
    rows = [
        ("slope tolerance", f"{fm.slope_tolerance:.4g} deg"),
        ("curvature tolerance", f"{fm.curvature_tolerance:.4g}"),
    ]
    rows += [
        (name, f"{100.0 * n / valid:.1f} %")
        for name, n in zip(mo.FEATURE_NAMES.values(), counts, strict=True)
    ]
    echo_table("Terrain features", rows)
    allow_quick_exit()


@terrain_app.command("morphometry")
def terrain_morphometry(
    dem_path: Annotated[Path, typer.Argument(metavar="DEM", help="Input DEM (any GDAL raster).")],
    out_path: Annotated[Path, typer.Argument(metavar="OUT.tif", help="GeoTIFF to write.")],
    variable: Annotated[
        str,
        typer.Option(
            "--variable", help="elev, slope, aspect, profc, planc, longc, crosc, maxic or minic."
        ),
    ],
    size: Annotated[int, _SIZE] = 3,
    exponent: Annotated[float, _EXPONENT] = 0.0,
    zscale: Annotated[float, _ZSCALE] = 1.0,
    constrained: Annotated[
        bool, typer.Option("--constrained", help="Fit through the centre cell (GRASS -c).")
    ] = False,
) -> None:
    """One morphometric variable of a DEM as a float32 GeoTIFF (nodata NaN).

    Degrees for slope and aspect (downslope: 0 west, 90 north, +-180 east).

    Curvatures in 1/map unit, convex positive.
    """
    import numpy as np

    from ilp import morphometry as mo
    from ilp.dem import Dem, read_dem, write_dem

    dem = read_dem(dem_path)
    values = mo.morphometry(dem, variable, size, exponent, zscale, constrained)
    write_dem(out_path, Dem(values, dem.transform, dem.crs, float("nan")), dtype="float32")
    finite = values[np.isfinite(values)]
    span = f"{finite.min():.4g} to {finite.max():.4g}" if finite.size else "no valid cell"
    print_rich(f"wrote {out_path} ({variable}: {span})")


@terrain_app.command("locate")
def terrain_locate(
    local: Annotated[Path, typer.Argument(help="The balloon's DEM (e.g. a run's dem.tif).")],
    reference: Annotated[Path, typer.Argument(help="Orbital reference DEM (MOLA, HRSC...).")],
    search_radius: Annotated[
        float, typer.Option("--search-radius", help="Search radius about LOCAL's prior (m).")
    ] = 50_000.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Locate LOCAL on REFERENCE: the shift to add to LOCAL's georeference, or a refusal."""
    import math

    from ilp.dem import read_dem
    from ilp.errors import InputError
    from ilp.onboard.nav.absolute import LocateConfig, locate

    if not (math.isfinite(search_radius) and search_radius > 0):
        raise InputError(
            f"--search-radius must be a positive number of metres, got {search_radius}"
        )
    local_dem = read_dem(local)
    ref_dem = read_dem(reference)
    try:
        result = locate(local_dem, ref_dem, LocateConfig(search_radius_m=search_radius))
    except InputError as exc:
        raise InputError(f"{local} on {reference}: {exc}") from exc
    doc = result.to_document(local_dem, ref_dem)
    if as_json:
        typer.echo(json.dumps(doc))
        return
    t = table(title=f"Absolute fix of {local.name} on {reference.name}", show_header=False)
    t.add_row("found", "yes" if doc["found"] else f"no: {doc['reason']}")
    if doc["found"]:
        dx, dy = doc["shift_m"]
        t.add_row("shift to add", f"dx {dx:.1f}, dy {dy:.1f} (LOCAL's CRS units)")
        t.add_row("sigma", f"{doc['sigma_m']:.1f}")
        cx, cy = doc["center"]
        t.add_row("corrected centre", f"{cx:.6f}, {cy:.6f} (REFERENCE's CRS units)")
        if doc.get("lat_deg") is not None:
            t.add_row("lat, lon", f"{doc['lat_deg']:.6f}°, {doc['lon_deg']:.6f}°")

    def fmt(v: float | None, spec: str) -> str:
        return "–" if v is None else format(v, spec)

    t.add_row("confidence", f"{doc['confidence']:.2f}")
    t.add_row("peak / secondary", f"{fmt(doc['peak'], '.3f')} / {fmt(doc['secondary'], '.3f')}")
    t.add_row("reference cell", fmt(doc["cell_m"], ".1f"))
    print_rich(t)


# ------------------------------------------------------------------------------------------
# The fast path of a plain ``ilp terrain features`` line
# ------------------------------------------------------------------------------------------

#: The commands whose plain command lines :func:`simple_call` parses, by their words after ilp.
_SIMPLE: dict[tuple[str, str], Callable[..., None]] = {("terrain", "features"): terrain_features}
#: The values simple_call takes as numbers; any other spelling is left to typer's coercion.
_INTEGER = re.compile(r"[+-]?[0-9]+")
_FLOAT = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
#: Parameter settings a plain option has at their defaults (else typer parses the line).
_PLAIN_INFO = {
    "callback": None,
    "envvar": None,
    "prompt": False,
    "is_eager": False,
    "parser": None,
    "click_type": None,
    "min": None,
    "max": None,
    "exists": False,
    "resolve_path": False,
    "count": False,
}


def simple_call(args: list[str]) -> Callable[[], None] | None:
    """The call a plain command line of a ``_SIMPLE`` command stands for; None: leave it to typer.

    Why this parser exists: typer coerces every option's value through pydantic, and importing
    pydantic takes 0.15-0.2 s, each option's adapter 5 ms more: a fifth of ``ilp terrain
    features`` on a 2048² DEM, a command whose whole run, start to exit, is what a user
    compares with GRASS's ``r.param.scale``. So a plain line is parsed here, from the
    command's own signature, into the same values typer would give (tests/test_cli.py checks
    both on the same lines):

    * the command's arguments, as paths;
    * ``--option value`` or ``--option=value`` for its int, float and path options, each at
      most once, numbers written plainly (``_INTEGER``, ``_FLOAT``);
    * ``--flag`` for its flags.

    Anything else (``--help``, an unknown or repeated option, a number written otherwise, a
    missing or extra argument, a command whose options have a callback, a range or another
    setting of ``_PLAIN_INFO``) is left to typer, which also reports every usage error: this
    parser never changes what a line means, only how soon a plain one starts.

    Parameters
    ----------
    args : list of str
        The command line after ``ilp`` (``sys.argv[1:]``).

    Returns
    -------
    callable or None
        The command with the line's values bound (a :func:`functools.partial`, called with no
        arguments); None for any other line.
    """
    command = _SIMPLE.get((args[0], args[1])) if len(args) >= 2 else None
    if command is None:
        return None
    positional: list[tuple[str, Any]] = []
    options: dict[str, tuple[str, Any]] = {}
    for pname, param in inspect.signature(command, eval_str=True).parameters.items():
        kind, info = get_args(param.annotation)
        if any(getattr(info, k, v) != v for k, v in _PLAIN_INFO.items()):
            return None
        if get_origin(kind) in (Union, types.UnionType):
            kind = next(a for a in get_args(kind) if a is not type(None))
        if kind not in (int, float, bool, Path):
            return None
        if isinstance(info, typer.models.ArgumentInfo):
            positional.append((pname, kind))
            continue
        # typer.Option("--name", ...) in an annotation holds the name as its default until
        # typer moves it into param_decls (in place, the first time it builds the command).
        for decl in (info.default, *(info.param_decls or ())):
            if isinstance(decl, str) and decl.startswith("--"):
                options[decl] = (pname, kind)
    values: dict[str, Any] = {}
    rest = args[2:]
    while rest:
        token, rest = rest[0], rest[1:]
        if not token.startswith("-"):
            if not positional or not token:
                return None
            pname, kind = positional.pop(0)
            values[pname] = Path(token)
            continue
        key, eq, value = token.partition("=")
        if key not in options or options[key][0] in values:
            return None
        pname, kind = options[key]
        if kind is bool:
            if eq:
                return None
            values[pname] = True
            continue
        if not eq:
            if not rest:
                return None
            value, rest = rest[0], rest[1:]
        if kind is Path and value:
            values[pname] = Path(value)
        elif kind is int and _INTEGER.fullmatch(value):
            values[pname] = int(value)
        elif kind is float and _FLOAT.fullmatch(value):
            values[pname] = float(value)
        else:
            return None
    if positional:
        return None
    return functools.partial(command, **values)
