"""``ilp fly`` and ``ilp report``: a scenario flown in the simulator, and its run folder's report.

Both are root commands (registered by :mod:`ilp.cli`); the simulator and the report load only
when one runs.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import typer

from ilp.cli.options import console, escape, print_rich, table

if TYPE_CHECKING:
    from ilp.onboard.control import FlightControl
    from ilp.onboard.gondola_link import GondolaLink
    from ilp.scenario import Scenario

__all__ = ["LISTENING", "TOKEN_ENV", "fly", "report"]

TOKEN_ENV = "ILP_GONDOLA_TOKEN"
"""The environment variable ``ilp fly --serve`` takes the gondola link's token from."""
LISTENING = "gondola link: listening on"
"""What ``ilp fly --serve`` prints before the address it listens on (a ground reads it)."""

_STAGES = {
    "setup": "setting up the world",
    "frames": "frames",
    "mosaic": "writing the DEM mosaic",
    "passes": "relay passes after the flight",
    "products": "truth products",
    "report": "writing the report",
}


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
    serve: Annotated[
        str | None,
        typer.Option(
            "--serve",
            metavar="HOST:PORT",
            help="Serve the gondola link there (port 0: a free one) for a ground to watch "
            "and command the flight; its token is $ILP_GONDOLA_TOKEN, or a new one printed.",
        ),
    ] = None,
    hold: Annotated[
        bool,
        typer.Option("--hold", help="With --serve: wait for the ground's start command."),
    ] = False,
) -> None:
    """Fly a scenario in the simulator and write the run folder with its report."""
    from ilp.errors import InputError
    from ilp.scenario import load_scenario

    overrides = list(set_ or [])
    if seed is not None:
        overrides.append(f"seed={seed}")
    sc = load_scenario(scenario, overrides)
    if frames is not None:
        sc = sc.with_frames(frames)
    if hold and serve is None:
        raise InputError("--hold: only with --serve (a ground must be able to send the start)")
    with ExitStack() as stack:
        link = None if serve is None else stack.enter_context(_serve_link(serve, hold))
        _fly(sc, scenario, out_dir, products, report, link)


@contextmanager
def _serve_link(address: str, hold: bool) -> Iterator[tuple[GondolaLink, FlightControl]]:
    """The gondola link, listening at ``address``, and the flight's control; the address and
    (unless it came from $ILP_GONDOLA_TOKEN) the token printed."""
    import os
    import secrets

    from ilp.messages.stream import parse_address
    from ilp.onboard.control import FlightControl
    from ilp.onboard.gondola_link import GondolaLink

    host, port = parse_address(address)
    token = os.environ.get(TOKEN_ENV) or secrets.token_urlsafe(24)
    control = FlightControl(hold=hold)
    with GondolaLink(host, port, token, control) as link:
        bound_host, bound_port = link.address
        typer.echo(f"{LISTENING} {bound_host}:{bound_port}")
        if not os.environ.get(TOKEN_ENV):
            typer.echo(f"gondola link token: {token}")
        if hold:
            typer.echo("holding for the ground's start command")
        sys.stdout.flush()
        yield link, control


def _fly(
    sc: Scenario,
    scenario: Path,
    out_dir: Path,
    products: Literal["minimal", "standard", "full"],
    report: bool,
    link: tuple[GondolaLink, FlightControl] | None,
) -> None:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    from ilp.sim.flight import fly as run_flight
    from ilp.sim.flight import prune_run_folder

    # One bar: the stage, its progress and the time left in it (rich's estimate from the
    # stage's own pace; a stage of unknown length shows none).
    columns = (
        TextColumn(f"[bold]{escape(sc.name)}[/]"),
        TextColumn("{task.description:<30}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
    )
    with Progress(*columns, console=console(True), transient=False) as bar:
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
            publish=None if link is None else link[0],
            control=None if link is None else link[1],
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

    t = table(title=f"Flight {s['scenario']['name']}", show_header=False)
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
    print_rich(t)


def report(
    run_dir: Annotated[Path, typer.Argument(help="A run folder written by ilp fly.")],
) -> None:
    """(Re)write report.html of a run folder."""
    from ilp.ground.report import write_report

    path = write_report(run_dir)
    print_rich(f"wrote {path}")
