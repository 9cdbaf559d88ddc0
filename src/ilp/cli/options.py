"""What several ``ilp`` commands share: the consoles, their print and table helpers, quick exit.

rich is imported on first use only, so a command that prints through :func:`echo_table` (or
typer's ``echo``) never loads it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import typer

if TYPE_CHECKING:
    from rich.console import Console

__all__ = [
    "allow_quick_exit",
    "console",
    "echo_table",
    "escape",
    "print_rich",
    "quick_exit_allowed",
    "table",
]

_consoles: dict[bool, Console] = {}
_quick_exit = False  # set by allow_quick_exit


def allow_quick_exit() -> None:
    """Let :func:`ilp.cli.main` end the process at once: this command's files are written
    and closed."""
    global _quick_exit
    _quick_exit = True


def quick_exit_allowed() -> bool:
    """Whether the command that ran called :func:`allow_quick_exit`."""
    return _quick_exit


def console(stderr: bool) -> Console:
    """The rich console on stdout or stderr, made on first use (rich loads only then)."""
    if stderr not in _consoles:
        from rich.console import Console

        _consoles[stderr] = Console(stderr=stderr)
    return _consoles[stderr]


def print_rich(*objects: Any, **kwargs: Any) -> None:
    """``Console.print`` on stdout: rich markup, tables, highlighting."""
    console(False).print(*objects, **kwargs)


def table(title: str, show_header: bool = True) -> Any:
    """An empty rich table, its columns and rows the caller's; print it with :func:`print_rich`."""
    from rich.table import Table

    return Table(title=title, show_header=show_header)


def echo_table(title: str, rows: list[tuple[str, str]]) -> None:
    """A two-column table as plain text, for the commands whose start-up counts.

    rich's import and first render take about 0.1 s, a tenth of ``ilp terrain features`` on a
    2048² DEM.
    """
    width = max(len(name) for name, _ in rows)
    typer.echo(title)
    for name, value in rows:
        typer.echo(f"  {name:<{width}}  {value}")


def escape(text: str) -> str:
    """Text with rich's markup escaped: a file name or message printed as it is."""
    from rich.markup import escape

    return escape(text)
