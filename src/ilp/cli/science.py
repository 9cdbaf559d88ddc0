"""``ilp science ...``: the science assessment of a frame."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from ilp.cli.options import print_rich, table

__all__ = ["science_app", "science_richness"]

science_app = typer.Typer(help="The science assessment of a frame.", no_args_is_help=True)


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
    t = table(title=f"Science of {dem_path.name}", show_header=False)
    t.add_row("richness", "n/a" if doc["richness"] is None else f"{doc['richness']:.3f}")
    t.add_row("levels run", " + ".join(a.levels))
    t.add_row("rule base", a.system or "none had its inputs")
    for name, value in doc["features"].items():
        t.add_row(name, "n/a" if value is None else f"{value:.4g}")
    print_rich(t)
