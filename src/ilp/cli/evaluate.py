"""``ilp evaluate ...``: a flown run judged against the simulator's truth, after the flight."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from ilp.cli.options import allow_quick_exit, console, escape, print_rich

__all__ = ["evaluate_app", "evaluate_richness"]

evaluate_app = typer.Typer(
    help="A flown run judged against the simulator's truth.", no_args_is_help=True
)


@evaluate_app.command("richness")
def evaluate_richness(
    run_dir: Annotated[
        Path, typer.Argument(metavar="RUN_DIR", help="A run folder of ilp fly (science.json).")
    ],
    scenario_root: Annotated[
        Path | None,
        typer.Option(
            "--scenario-root",
            help="Folder a relative scenario path of summary.json is resolved from "
            "(default: here; then the run folder).",
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set", help="An override the run was flown with: key.sub=value (repeatable)."
        ),
    ] = None,
) -> None:
    """Rank the on-board richness of each frame against the truth science score.

    Rebuilds the terrain from the scenario the run flew (its file with the flight's --set
    overrides, checked against summary.json's SHA-256), scores each frame's true footprint,
    and writes RUN_DIR/truth/richness_ranking.json: the pairs, Spearman rho and Kendall tau.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ilp.sim.ranking import richness_ranking, write_ranking

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    err = console(True)
    # On a terminal only: into a pipe (the shell's) it would add lines to the one error line.
    with Progress(*columns, console=err, transient=True, disable=not err.is_terminal) as bar:
        task = bar.add_task("rebuilding the terrain", total=None)

        def progress(done: int, total: int | None) -> None:
            bar.update(task, description="truth score per frame", completed=done, total=total)

        doc = richness_ranking(
            run_dir, scenario_root=scenario_root, progress=progress, overrides=list(set_ or [])
        )
        path = write_ranking(run_dir, doc)
    allow_quick_exit()
    print_rich(_line(doc, path), soft_wrap=True)


def _figure(value: Any) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def _line(doc: dict[str, Any], path: Path) -> str:
    skipped = sum(doc["skipped"].values())
    more = f", {skipped} skipped" if skipped else ""
    return (
        f"{escape(doc['run'])}: Spearman ρ [bold]{_figure(doc['spearman_rho'])}[/], "
        f"Kendall τ [bold]{_figure(doc['kendall_tau'])}[/] over {doc['frames']} frames "
        f"of {doc['frames_rated']} rated{more} ({doc['elapsed_s']:.1f} s) → {escape(str(path))}"
    )
