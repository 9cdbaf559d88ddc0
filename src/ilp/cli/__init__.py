"""The ``ilp`` command: a thin layer over the library.

Usage errors (a missing argument, an unknown option or command, a value out of range) get
click's usage message and exit code 2; so does every user error (a bad scenario, a missing
file), as one clear message. Only a bug is an internal error: one line (``--debug`` shows the
traceback) and exit code 1.

Start-up stays short: this module imports only typer; each command imports what it uses, so
``ilp --help`` and ``ilp --version`` load no numerical library. ``ilp terrain features``, a
drop-in for GRASS's ``r.param.scale`` whose whole run counts, goes further: a plain command
line is parsed here (typer's coercion would import pydantic), and the process ends as soon as
its files are closed (see :func:`main`).
"""

from __future__ import annotations

import functools
import inspect
import json
import os
import re
import sys
import types
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, Union, get_args, get_origin

import typer

from ilp import __version__
from ilp.errors import IlpError

if TYPE_CHECKING:
    from rich.console import Console

__all__ = ["app", "main"]

app = typer.Typer(
    name="ilp",
    help="ILP: imaging and localisation for planetary aerobots.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Plain click help and usage errors: rich's Markdown rendering alone costs 0.1 s of start-up.
    rich_markup_mode=None,
)
scenario_app = typer.Typer(help="Scenario files.", no_args_is_help=True)
app.add_typer(scenario_app, name="scenario")
terrain_app = typer.Typer(
    help="Terrain: features, morphometry and absolute localisation.", no_args_is_help=True
)
app.add_typer(terrain_app, name="terrain")

_debug = False
_consoles: dict[bool, Console] = {}
_quick_exit = False  # set by _allow_quick_exit


def _allow_quick_exit() -> None:
    """Let :func:`main` end the process at once: this command's files are written and closed."""
    global _quick_exit
    _quick_exit = True


def _console(stderr: bool) -> Console:
    """The rich console on stdout or stderr, made on first use (rich loads only then)."""
    if stderr not in _consoles:
        from rich.console import Console

        _consoles[stderr] = Console(stderr=stderr)
    return _consoles[stderr]


def _print(*objects: Any, **kwargs: Any) -> None:
    _console(False).print(*objects, **kwargs)


def _table(title: str, show_header: bool = True) -> Any:
    from rich.table import Table

    return Table(title=title, show_header=show_header)


def _echo_table(title: str, rows: list[tuple[str, str]]) -> None:
    """A two-column table as plain text, for the commands whose start-up counts.

    rich's import and first render take about 0.1 s, a tenth of ``ilp terrain features`` on a
    2048² DEM.
    """
    width = max(len(name) for name, _ in rows)
    typer.echo(title)
    for name, value in rows:
        typer.echo(f"  {name:<{width}}  {value}")


def _escape(text: str) -> str:
    from rich.markup import escape

    return escape(text)


def _show_version(value: bool) -> None:
    if value:
        typer.echo(__version__)
        raise typer.Exit()


@app.callback()
def _root(
    debug: Annotated[
        bool, typer.Option("--debug", help="Show tracebacks of internal errors.")
    ] = False,
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_show_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    global _debug
    _debug = debug


@app.command()
def version() -> None:
    """Print the ILP version (as ``ilp --version``)."""
    typer.echo(__version__)


_STAGES = {
    "setup": "setting up the world",
    "frames": "frames",
    "mosaic": "writing the DEM mosaic",
    "passes": "relay passes after the flight",
    "products": "truth products",
    "report": "writing the report",
}


@app.command()
def fly(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file.")],
    out_dir: Annotated[Path, typer.Option("--out", help="Run folder to write.")],
    frames: Annotated[int | None, typer.Option("--frames", min=1, help="Number of frames.")] = None,
    seed: Annotated[int | None, typer.Option("--seed", min=0, help="Root random seed.")] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a scenario field: key.sub=value (repeatable)."),
    ] = None,
    products: Annotated[
        Literal["minimal", "standard", "full"],
        typer.Option(
            "--products",
            help="What the run folder keeps: minimal (summary, trajectory, DEMs, report), "
            "standard (everything), full (and each stereo pair's tiles).",
        ),
    ] = "standard",
    report: Annotated[bool, typer.Option(help="Write report.html at the end.")] = True,
) -> None:
    """Fly a scenario in the simulator and write the run folder with its report."""
    from ilp.scenario import load_scenario
    from ilp.sim.flight import fly as run_flight
    from ilp.sim.flight import prune_run_folder

    overrides = list(set_ or [])
    if seed is not None:
        overrides.append(f"seed={seed}")
    sc = load_scenario(scenario, overrides)
    if frames is not None:
        sc = sc.with_frames(frames)
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    # One bar: the stage, its progress and the time left in it (rich's estimate from the
    # stage's own pace; a stage of unknown length shows none).
    columns = (
        TextColumn(f"[bold]{_escape(sc.name)}[/]"),
        TextColumn("{task.description:<30}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
    )
    with Progress(*columns, console=_console(True), transient=False) as bar:
        task = bar.add_task(_STAGES["setup"], total=None, status="")
        current = ["setup"]

        def stage(name: str, done: int, total: int | None) -> None:
            if name != current[0]:
                current[0] = name
                bar.reset(task, description=_STAGES[name], status="")
            # rich reads total=None as "unchanged": a stage of unknown length is set so here.
            next(t for t in bar.tasks if t.id == task).total = total
            bar.update(task, completed=done)

        def progress(done: int, planned: int | None, row: dict[str, Any]) -> None:
            if current[0] != "frames":
                stage("frames", 0, planned)
            status = f"t={row['t_s']:.0f}s  h={row['true_height_agl_m']:.0f}m"
            bar.update(task, completed=done, total=planned, status=status)

        result = run_flight(
            sc,
            out_dir,
            scenario_file=str(scenario),
            progress=progress,
            status=lambda text: bar.update(task, status=text),
            products=products,
            stage=stage,
        )
        if report:
            from ilp.ground.report import write_report

            stage("report", 0, 1)
            write_report(out_dir)
            stage("report", 1, 1)
        prune_run_folder(out_dir, products)
    _print_summary(result.summary, out_dir)


def _print_summary(s: dict[str, Any], out_dir: Path) -> None:
    from ilp.ground.report import format_area, format_length

    t = _table(title=f"Flight {s['scenario']['name']}", show_header=False)
    truth = s["truth"]
    agl = truth["height_agl_m"] or {}
    cov = s["coverage"]
    t.add_row("frames", str(s["frames"]))
    t.add_row("duration", f"{s['duration_s']:.0f} s")
    t.add_row("distance", format_length(truth["distance_m"]))
    t.add_row("height above ground", format_length(agl.get("mean", float("nan"))))
    t.add_row("coverage", format_area(cov["area_km2"] * 1e6))
    fo = cov["forward_overlap"]
    if fo:
        t.add_row(
            "forward overlap",
            f"{fo['mean'] * 100:.1f} % (wanted {cov['wanted_overlap'] * 100:.0f} %)",
        )
    est = s["estimate"]
    t.add_row("frames localised", f"{est['frames_localised']} ({est['frames_lost']} lost)")
    drift = (est.get("drift_pct_of_distance_after_frame_10") or {}).get("max")
    if drift is not None:
        t.add_row("drift after frame 10", f"{drift:.2f} % of distance (max)")
    t.add_row("run time", f"{s['timings_s']['total_s']:.1f} s")
    t.add_row("run folder", str(out_dir))
    _print(t)


@app.command()
def report(
    run_dir: Annotated[Path, typer.Argument(help="A run folder written by ilp fly.")],
) -> None:
    """(Re)write report.html of a run folder."""
    from ilp.ground.report import write_report

    path = write_report(run_dir)
    _print(f"wrote {path}")


@scenario_app.command("check")
def scenario_check(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file.")],
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override: key=value.")] = None,
) -> None:
    """Validate a scenario file and print it with every default filled in."""
    import yaml

    from ilp.scenario import load_scenario

    sc = load_scenario(scenario, list(set_ or []))
    _print(yaml.safe_dump(sc.model_dump(mode="json"), sort_keys=False), end="")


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
    _echo_table("Terrain features", rows)
    _allow_quick_exit()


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
    _print(f"wrote {out_path} ({variable}: {span})")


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
    t = _table(title=f"Absolute fix of {local.name} on {reference.name}", show_header=False)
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
    _print(t)


store_app = typer.Typer(
    help="The on-board product store (RUN_DIR/store.sqlite).", no_args_is_help=True
)
app.add_typer(store_app, name="store")
_STORE_ARG = typer.Argument(metavar="STORE", help="A store file (RUN_DIR/store.sqlite).")


@store_app.command("inspect")
def store_inspect(
    store: Annotated[Path, _STORE_ARG],
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    top: Annotated[int, typer.Option("--top", help="Queued products to list.", min=0)] = 10,
) -> None:
    """Show a store's contents: products by state and kind, bytes, usage, the queue's top.

    Opens the file read-only; never creates or changes it.
    """

    from ilp.onboard.store import inspect_store

    rep = inspect_store(store, top)
    if as_json:
        _console(False).print_json(json.dumps(rep.as_dict()))
        return
    pct = 100.0 * rep.usage_bytes / rep.capacity_bytes if rep.capacity_bytes else 0.0
    head = _table(title=f"Store {_escape(str(store))}", show_header=False)
    head.add_row("products", str(rep.products))
    head.add_row("events", str(rep.events))
    head.add_row("usage", f"{rep.usage_bytes:,} of {rep.capacity_bytes:,} bytes ({pct:.1f} %)")
    head.add_row("quality dropped", f"{rep.layers_dropped} layers, {rep.bytes_dropped:,} bytes")
    head.add_row("created", f"{rep.oldest_utc or '-'} .. {rep.newest_utc or '-'}")
    head.add_row("schema version", str(rep.schema_version))
    _print(head)
    states = list(rep.by_state)
    t = _table(title="Products by state")
    t.add_column("kind")
    for s in states:
        t.add_column(s, justify="right")
    for kind, counts in sorted(rep.by_kind.items()):
        t.add_row(_escape(kind), *(str(counts.get(s, 0)) for s in states))
    t.add_row("[b]all[/]", *(str(rep.by_state[s]["count"]) for s in states))
    t.add_row("[b]bytes[/]", *(f"{rep.by_state[s]['bytes']:,}" for s in states))
    _print(t)
    if rep.queue_top:
        q = _table(title="Top of the queue")
        for col in ("product", "kind", "priority", "to send", "confirmed", "size"):
            q.add_column(col, justify="left" if col in ("product", "kind") else "right")
        for item in rep.queue_top:
            q.add_row(
                _escape(item["product_id"]),
                _escape(item["kind"]),
                f"{item['priority']:.4g}",
                f"{item['queued_bytes']:,}",
                f"{item['confirmed_bytes']:,}",
                f"{item['size']:,}",
            )
        _print(q)


@store_app.command("check")
def store_check(
    store: Annotated[Path, _STORE_ARG],
    no_payloads: Annotated[
        bool, typer.Option("--no-payloads", help="Skip hashing the payloads (faster).")
    ] = False,
) -> None:
    """Check a store's integrity: print "ok", or list the problems and exit 1.

    Opens the file read-only; never creates or changes it.
    """
    from ilp.onboard.store import check_store

    problems = check_store(store, verify_payloads=not no_payloads)
    if not problems:
        _print("ok")
        return
    for p in problems:
        _print(_escape(str(p)), highlight=False)
    _console(True).print(f"{len(problems)} problem(s) in {_escape(str(store))}", highlight=False)
    raise SystemExit(1)  # main() returns it as the exit code (typer.Exit would be lost there)


@app.command()
def compress(
    src: Annotated[Path, typer.Argument(help="Grey image (PNG/TIFF, 8 or 16 bit) or .npy.")],
    dst: Annotated[Path, typer.Argument(help="Output: .jp2 (JP2 file) or .j2k/.j2c (raw).")],
    nbytes: Annotated[
        int | None, typer.Option("--bytes", min=1, help="Byte budget of the output file.")
    ] = None,
    bpp: Annotated[
        float | None, typer.Option("--bpp", min=0.0, help="Budget in bits per pixel.")
    ] = None,
    roi: Annotated[
        Path | None,
        typer.Option("--roi", help="Richness / ROI weights: an image or .npy of the same size."),
    ] = None,
    layers: Annotated[int, typer.Option("--layers", min=1, help="Quality layers.")] = 5,
    levels: Annotated[int, typer.Option("--levels", min=0, help="Resolution levels.")] = 5,
) -> None:
    """Compress an image to progressive JPEG 2000 within a byte budget."""
    import numpy as np

    from ilp import codec
    from ilp.errors import InputError
    from ilp.imageio import read_grey

    if (nbytes is None) == (bpp is None):
        raise InputError("give exactly one of --bytes N and --bpp B")
    image = read_grey(src, "image", uint16=True)
    weights = None if roi is None else np.asarray(read_grey(roi, "ROI"), dtype=np.float64)
    suffix = dst.suffix.lower()
    if suffix not in (".jp2", ".j2k", ".j2c", ".jpc"):
        raise InputError(f"output {dst}: use a .jp2, .j2k, .j2c or .jpc name")
    budget = nbytes if nbytes is not None else int((bpp or 0.0) * np.asarray(image).size / 8)
    wrap = suffix == ".jp2"
    overhead = codec.JP2_OVERHEAD_BYTES if wrap else 0
    if budget - overhead < 1:
        raise InputError(f"budget {budget} bytes is smaller than the codestream headers")
    cs = codec.encode_to_budget(
        image, budget - overhead, n_layers=layers, levels=levels, roi=weights
    )
    data = codec.to_jp2(cs.data) if wrap else cs.data
    dst.write_bytes(data)
    _print(
        f"{dst}: {len(data)} bytes of {budget} ({100 * len(data) / budget:.2f} %), "
        f"{cs.n_layers} layers ending at {', '.join(str(s) for s in cs.layer_sizes)} bytes"
    )


@app.command()
def passes(
    orbiter: Annotated[
        list[str],
        typer.Option("--orbiter", help="Shipped orbiter (MRO, ODY, TGO) or YAML file; repeatable."),
    ],
    site: Annotated[str, typer.Option("--site", help="LAT,LON,ALT_M (planetocentric deg, m).")],
    start: Annotated[str, typer.Option("--start", help="Start, ISO 8601 UTC.")],
    days: Annotated[float, typer.Option("--days", help="Span in days.")] = 1.0,
    min_elevation: Annotated[
        float, typer.Option("--min-elevation", help="Elevation mask (deg).")
    ] = 10.0,
    link_file: Annotated[
        Path | None, typer.Option("--link", help="Link budget YAML (default: built in).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON list.")] = False,
) -> None:
    """Predict relay passes over a site and the bytes each can carry."""
    import math
    from datetime import UTC, datetime, timedelta

    from ilp.errors import InputError
    from ilp.orbit import find_passes, load_link_budget, parse_site

    lat, lon, alt = parse_site(site, "--site")
    try:
        t0 = datetime.fromisoformat(start.replace("Z", "+00:00"))
    except ValueError:
        raise InputError(f"--start must be an ISO 8601 time, got {start!r}") from None
    if t0.tzinfo is None:
        t0 = t0.replace(tzinfo=UTC)
    if not (math.isfinite(days) and 0 < days <= 366):
        raise InputError(f"--days must be in (0, 366], got {days}")
    link = load_link_budget(link_file) if link_file is not None else None
    found = find_passes(
        list(orbiter), (lat, lon, alt), t0, t0 + timedelta(days=days), min_elevation, link
    )
    docs = [p.to_dict() for p in found]
    if as_json:
        typer.echo(json.dumps(docs))
        return
    t = _table(title=f"Passes over {lat:g}, {lon:g}, {alt:g} m from {t0.isoformat()}")
    for col in ("orbiter", "AOS (UTC)", "LOS (UTC)", "max el (°)", "duration (s)", "Mbit"):
        t.add_column(col, justify="left" if col[0] in "oAL" else "right")
    for d in docs:
        t.add_row(
            d["orbiter"],
            d["aos"][:19].replace("T", " "),
            d["los"][:19].replace("T", " "),
            f"{d['max_elevation_deg']:.1f}",
            f"{d['duration_s']:.0f}",
            f"{d['bytes'] * 8e-6:.1f}",
        )
    _print(t)
    total = sum(d["bytes"] for d in docs)
    _print(f"{len(docs)} passes, {total * 8e-9:.2f} Gbit in total")


science_app = typer.Typer(help="The science assessment of a frame.", no_args_is_help=True)
app.add_typer(science_app, name="science")


@science_app.command("richness")
def science_richness(
    dem_path: Annotated[
        Path, typer.Argument(metavar="DEM", help="The frame's DEM tile (any GDAL raster).")
    ],
    image: Annotated[
        Path | None, typer.Option("--image", help="The frame's image (for the texture level).")
    ] = None,
    level: Annotated[str, typer.Option("--level", help="coarse, or full (every level).")] = "full",
    bits: Annotated[
        int, typer.Option("--bits", min=1, max=16, help="Significant bits of the image.")
    ] = 12,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Rate a frame's scientific richness: the levels run, the richness, the feature vector."""
    from ilp.dem import read_dem
    from ilp.errors import InputError
    from ilp.imageio import read_grey
    from ilp.onboard.science.assess import LEVELS, RichnessModel, assess

    if level not in ("coarse", "full"):
        raise InputError(f"--level must be coarse or full, got {level!r}")
    dem = read_dem(dem_path)
    img = None if image is None else read_grey(image, "image", uint16=True)
    if img is not None and img.ndim != 2:
        raise InputError(f"image {image}: a grey image is needed, got shape {img.shape}")
    levels = ("coarse",) if level == "coarse" else LEVELS
    a = assess(0, dem, img, bits, RichnessModel.shipped(), levels)
    record = a.record()
    doc = {k: record[k] for k in ("richness", "levels", "system", "features", "timings_s")}
    doc["geometry"] = record["geometry"]
    if as_json:
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
        return
    t = _table(title=f"Science of {dem_path.name}", show_header=False)
    t.add_row("richness", "n/a" if doc["richness"] is None else f"{doc['richness']:.3f}")
    t.add_row("levels run", " + ".join(a.levels))
    t.add_row("rule base", a.system or "none had its inputs")
    for name, value in doc["features"].items():
        t.add_row(name, "n/a" if value is None else f"{value:.4g}")
    _print(t)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ilp`` command; returns the exit code.

    Click itself reports usage errors (its usage text, exit code 2) and ``--help`` (exit 0);
    a user error (:class:`~ilp.errors.IlpError`, or the file system saying no) is one line
    with exit code 2; anything else is a bug.

    As the process's own entry (``argv`` None: the console script, ``python -m ilp.cli``),
    after a command that has closed everything it wrote and asked for it (``_quick_exit``),
    the process ends at once with the exit code: the interpreter's teardown would only
    collect and free the heap numpy, GDAL and pydantic built (about 0.1 s; no atexit work is
    pending on those paths).
    """
    code = _run(argv)
    if argv is None and _quick_exit:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed or broken pipe: nothing more to say
                pass
        os._exit(code)
    return code


#: Commands whose plain command lines are parsed here, not by typer (see _simple_call).
_SIMPLE = {("terrain", "features"): "terrain_features"}
#: The values _simple_call takes as numbers; any other spelling is left to typer's coercion.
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


def _simple_call(args: list[str]) -> Callable[[], None] | None:
    """A command line of a ``_SIMPLE`` command as a call, parsed here; None: leave it to typer.

    typer coerces every option through pydantic: importing it takes 0.15 s and each option's
    adapter 5 ms more, a fifth of ``ilp terrain features`` on a 2048² DEM. A plain line (the
    command's arguments, and ``--option value`` or ``--option=value`` for its int, float and
    path options and ``--flag`` for its flags, each at most once) is parsed from the command's
    own signature into the same values typer would give; anything else (``--help``, an unknown
    or repeated option, a number not written plainly, a missing argument) goes to typer,
    which also reports every usage error.
    """
    name = _SIMPLE.get((args[0], args[1])) if len(args) >= 2 else None
    if name is None:
        return None
    command = globals()[name]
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


def _run(argv: list[str] | None) -> int:
    """Run one command line; the exit code (see :func:`main`)."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args == ["version"]:
        # Answered before the parser: typer builds a pydantic adapter for every option it
        # processes, and importing pydantic alone takes 0.15 s ("ilp --version" is eager).
        typer.echo(__version__)
        return 0
    try:
        simple = _simple_call(args)
        if simple is not None:
            simple()
        else:
            app(args=args, prog_name="ilp")
    except SystemExit as exc:  # click's own exit: a command's end, --help or a usage error
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except IlpError as exc:
        typer.echo(f"error: {exc}", err=True)
        return 2
    except OSError as exc:  # the file system said no: a full disk, a read-only folder
        typer.echo(f"error: {exc}", err=True)
        return 2
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        return 130
    except Exception as exc:  # a bug: one line, not a traceback, unless asked
        if _debug:
            import traceback

            traceback.print_exc()
        else:
            bug = f"{type(exc).__name__}: {exc}"
            typer.echo(f"internal error: {bug} (rerun with --debug)", err=True)
        return 1
    return 0
