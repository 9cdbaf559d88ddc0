"""``ilp camera ...``: the camera's calibration from images of a board."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilp.cli.options import console, escape, print_rich, table

__all__ = ["camera_app", "camera_calibrate"]

camera_app = typer.Typer(help="The camera's calibration.", no_args_is_help=True)


@camera_app.command("calibrate")
def camera_calibrate(
    images: Annotated[
        list[Path], typer.Argument(metavar="IMAGES...", help="Images of the board, one size.")
    ],
    board: Annotated[
        str,
        typer.Option(
            "--board",
            help="chessboard:COLSxROWS:SQUARE_M (inner corners) or "
            "charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT (squares); lengths in metres.",
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="The camera YAML to write.")],
    fmt: Annotated[
        str | None,
        typer.Option("--format", help="ros or opencv (default: opencv for .yml, ros otherwise)."),
    ] = None,
    min_views: Annotated[
        int, typer.Option("--min-views", min=1, help="The fewest images with the board.")
    ] = 8,
    name: Annotated[str, typer.Option("--name", help="The camera's name in the file.")] = "camera",
) -> None:
    """Calibrate the camera from board images and write its YAML (ROS or OpenCV).

    Prints each image's reprojection RMS, the images without the board, the overall RMS and
    the intrinsics with OpenCV's standard deviations.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ilp.calibration import calibrate_files, parse_board, write_calibration
    from ilp.errors import InputError

    spec = parse_board(board)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise InputError(f"--out {out}: use a .yaml or .yml name")
    chosen = fmt if fmt is not None else ("opencv" if out.suffix.lower() == ".yml" else "ros")
    if chosen not in ("ros", "opencv"):
        raise InputError(f"--format must be ros or opencv, got {chosen!r}")
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    err = console(True)
    with Progress(*columns, console=err, transient=True, disable=not err.is_terminal) as bar:
        task = bar.add_task("finding the board", total=len(images))

        def progress(done: int, total: int, image: str) -> None:
            bar.update(task, completed=done, total=total)

        result = calibrate_files(images, spec, min_views=min_views, name=name, progress=progress)
    path = write_calibration(out, result, "ros" if chosen == "ros" else "opencv")

    t = table(title=f"Reprojection error per image ({escape(spec.text)})")
    t.add_column("image", overflow="fold")
    t.add_column("corners", justify="right")
    t.add_column("RMS px", justify="right")
    errors = {v.image: v for v in result.views}
    for image in (str(p) for p in images):
        v = errors.get(image)
        if v is None:
            t.add_row(escape(image), "-", "[yellow]no board[/]")
        else:
            t.add_row(escape(image), str(v.points), f"{v.rms_px:.3f}")
    print_rich(t)
    cam = result.camera
    std = result.std_intrinsics
    s = table(title="Calibration", show_header=False)
    s.add_column("what")
    s.add_column("value", overflow="fold")
    s.add_row("views used", f"{len(result.views)} of {len(images)}")
    if result.without_board:
        s.add_row("no board in", escape(", ".join(result.without_board)))
    s.add_row("overall RMS", f"{result.rms_px:.3f} px")
    s.add_row("image size", f"{cam.width} x {cam.height}")
    for label, value, sigma in (
        ("fx", cam.fx, std[0]),
        ("fy", cam.fy, std[1]),
        ("cx", cam.cx, std[2]),
        ("cy", cam.cy, std[3]),
    ):
        s.add_row(label, f"{value:.3f} ± {sigma:.3f} px")
    for label, value, sigma in zip(
        ("k1", "k2", "p1", "p2", "k3"), cam.distortion, std[4:9], strict=True
    ):
        s.add_row(label, f"{value:.6f} ± {sigma:.6f}")
    s.add_row("written", f"{escape(str(path))} ({chosen})")
    print_rich(s)
