"""``ilp compress``: a grey image to progressive JPEG 2000 within a byte budget (a root command)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilp.cli.options import print_rich

__all__ = ["compress"]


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
    print_rich(
        f"{dst}: {len(data)} bytes of {budget} ({100 * len(data) / budget:.2f} %), "
        f"{cs.n_layers} layers ending at {', '.join(str(s) for s in cs.layer_sizes)} bytes"
    )
