"""``ilp shell``: the demonstrator shell's server, the runs of a folder in the browser (a root
command)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

__all__ = ["shell"]


def shell(
    host: Annotated[
        str, typer.Option("--host", help="Address to listen on (127.0.0.1: this machine only).")
    ] = "127.0.0.1",
    port: Annotated[
        int, typer.Option("--port", min=0, max=65535, help="Port to listen on (0: a free one).")
    ] = 8765,
    runs: Annotated[
        Path, typer.Option("--runs", help="The folder of run folders to serve (ilp fly --out).")
    ] = Path("runs"),
    token: Annotated[
        str | None,
        typer.Option("--token", help="The access token (default: a new random one)."),
    ] = None,
) -> None:
    """Serve the shell: browse and replay the runs of a folder in the browser.

    Prints the URL to open, with its access token (as Jupyter does); every request needs
    the token. Ctrl-C stops the server.
    """
    from ilp.errors import InputError
    from ilp.ground.shell import (
        Server,
        create_app,
        default_static_dir,
        listen,
        new_token,
        shell_url,
    )
    from ilp.ground.shell.auth import check_token
    from ilp.ground.shell.server import is_loopback

    if not runs.is_dir():
        what = "is not a folder" if runs.exists() else "does not exist"
        raise InputError(
            f"--runs: the runs folder {runs} {what} (the folder whose subfolders 'ilp fly "
            "--out' wrote)"
        )
    static_dir = default_static_dir()
    key = new_token() if token is None else check_token(token)
    app = create_app(runs, key, static_dir)
    sock = listen(host, port)
    server = Server(app)
    try:
        with server.stop_on_signals():
            typer.echo(f"ILP shell: the runs in {runs.resolve()}")
            if not (static_dir / "index.html").is_file():
                typer.echo("The front end is not built (run scripts/setup); the API works.")
            if not is_loopback(host):
                typer.echo(
                    f"warning: listening on {host}: other machines can reach the shell (its "
                    "token is all that guards it)",
                    err=True,
                )
            typer.echo("Open this URL (it holds the access token); ctrl-C stops the shell:")
            typer.echo(f"    {shell_url(sock, host, key)}")
            server.run(sockets=[sock])
    finally:
        sock.close()
    typer.echo("ILP shell stopped.")
