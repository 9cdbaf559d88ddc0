"""``ilp store ...``: the on-board product store, inspected and checked read-only."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from ilp.cli.options import console, escape, print_rich, table

__all__ = ["store_app", "store_check", "store_inspect"]

store_app = typer.Typer(
    help="The on-board product store (RUN_DIR/store.sqlite).", no_args_is_help=True
)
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
        console(False).print_json(json.dumps(rep.as_dict()))
        return
    pct = 100.0 * rep.usage_bytes / rep.capacity_bytes if rep.capacity_bytes else 0.0
    head = table(title=f"Store {escape(str(store))}", show_header=False)
    head.add_row("products", str(rep.products))
    head.add_row("events", str(rep.events))
    head.add_row("usage", f"{rep.usage_bytes:,} of {rep.capacity_bytes:,} bytes ({pct:.1f} %)")
    head.add_row("quality dropped", f"{rep.layers_dropped} layers, {rep.bytes_dropped:,} bytes")
    head.add_row("created", f"{rep.oldest_utc or '-'} .. {rep.newest_utc or '-'}")
    head.add_row("schema version", str(rep.schema_version))
    print_rich(head)
    states = list(rep.by_state)
    t = table(title="Products by state")
    t.add_column("kind")
    for s in states:
        t.add_column(s, justify="right")
    for kind, counts in sorted(rep.by_kind.items()):
        t.add_row(escape(kind), *(str(counts.get(s, 0)) for s in states))
    t.add_row("[b]all[/]", *(str(rep.by_state[s]["count"]) for s in states))
    t.add_row("[b]bytes[/]", *(f"{rep.by_state[s]['bytes']:,}" for s in states))
    print_rich(t)
    if rep.queue_top:
        q = table(title="Top of the queue")
        for col in ("product", "kind", "priority", "to send", "confirmed", "size"):
            q.add_column(col, justify="left" if col in ("product", "kind") else "right")
        for item in rep.queue_top:
            q.add_row(
                escape(item["product_id"]),
                escape(item["kind"]),
                f"{item['priority']:.4g}",
                f"{item['queued_bytes']:,}",
                f"{item['confirmed_bytes']:,}",
                f"{item['size']:,}",
            )
        print_rich(q)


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
        print_rich("ok")
        return
    for p in problems:
        print_rich(escape(str(p)), highlight=False)
    console(True).print(f"{len(problems)} problem(s) in {escape(str(store))}", highlight=False)
    raise SystemExit(1)  # main() returns it as the exit code (typer.Exit would be lost there)
