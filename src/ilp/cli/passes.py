"""``ilp passes``: relay passes over a site and the bytes each can carry (a root command)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from ilp.cli.options import print_rich, table

__all__ = ["passes"]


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
    t = table(title=f"Passes over {lat:g}, {lon:g}, {alt:g} m from {t0.isoformat()}")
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
    print_rich(t)
    total = sum(d["bytes"] for d in docs)
    print_rich(f"{len(docs)} passes, {total * 8e-9:.2f} Gbit in total")
