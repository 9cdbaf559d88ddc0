"""The ``ilp`` command: a thin layer over the library, one module per command or group.

The root app, its ``--debug`` and ``--version`` and ``ilp version`` are here, with
:func:`main`, the entry point, and its error handling: usage errors (a missing argument, an
unknown option or command, a value out of range) get click's usage message and exit code 2;
so does every user error (a bad scenario, a missing file), as one clear message. Only a bug is
an internal error: one line (``--debug`` shows the traceback) and exit code 1.

The commands: :mod:`~ilp.cli.fly` (``fly``, ``report``), :mod:`~ilp.cli.compress`,
:mod:`~ilp.cli.passes`, :mod:`~ilp.cli.shell`, and the groups :mod:`~ilp.cli.scenario`,
:mod:`~ilp.cli.terrain`, :mod:`~ilp.cli.store`, :mod:`~ilp.cli.science`,
:mod:`~ilp.cli.evaluate` and :mod:`~ilp.cli.camera`; what several of them use is in
:mod:`~ilp.cli.options`.

Start-up stays short: the package imports only typer; each command imports what it uses, so
``ilp --help`` and ``ilp --version`` load no numerical library, and ``ilp version`` is answered
before the parser. ``ilp terrain features``, a drop-in for GRASS's ``r.param.scale`` whose whole
run counts, goes further: a plain command line is parsed by
:func:`ilp.cli.terrain.simple_call` (typer's coercion would import pydantic), and the process
ends as soon as its files are closed (see :func:`main`).
"""

from __future__ import annotations

import os
import sys
from typing import Annotated

import typer

from ilp import __version__
from ilp.cli import (
    camera,
    compress,
    evaluate,
    fly,
    passes,
    scenario,
    science,
    shell,
    store,
    terrain,
)
from ilp.cli.options import quick_exit_allowed
from ilp.cli.terrain import simple_call
from ilp.errors import IlpError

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

_debug = False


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


# The order of ``ilp --help``: the root commands, then the groups.
app.command()(fly.fly)
app.command()(fly.report)
app.command()(compress.compress)
app.command()(passes.passes)
app.command()(shell.shell)
app.add_typer(scenario.scenario_app, name="scenario")
app.add_typer(terrain.terrain_app, name="terrain")
app.add_typer(store.store_app, name="store")
app.add_typer(science.science_app, name="science")
app.add_typer(evaluate.evaluate_app, name="evaluate")
app.add_typer(camera.camera_app, name="camera")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ilp`` command; returns the exit code.

    Click itself reports usage errors (its usage text, exit code 2) and ``--help`` (exit 0);
    a user error (:class:`~ilp.errors.IlpError`, or the file system saying no) is one line
    with exit code 2; anything else is a bug.

    As the process's own entry (``argv`` None: the console script, ``python -m ilp.cli``),
    after a command that has closed everything it wrote and asked for it
    (:func:`~ilp.cli.options.allow_quick_exit`), the process ends at once with the exit code:
    the interpreter's teardown would only collect and free the heap numpy, GDAL and pydantic
    built (about 0.1 s; no atexit work is pending on those paths).
    """
    code = _run(argv)
    if argv is None and quick_exit_allowed():
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed or broken pipe: nothing more to say
                pass
        os._exit(code)
    return code


def _run(argv: list[str] | None) -> int:
    """Run one command line; the exit code (see :func:`main`)."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args == ["version"]:
        # Answered before the parser: typer builds a pydantic adapter for every option it
        # processes, and importing pydantic alone takes 0.15 s ("ilp --version" is eager).
        typer.echo(__version__)
        return 0
    try:
        simple = simple_call(args)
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
