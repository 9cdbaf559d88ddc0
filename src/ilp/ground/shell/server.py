"""Running the shell: its listening socket and the uvicorn server on it.

:func:`listen` opens the socket first, so a port in use is a clear error before anything
starts (and port 0 takes a free one, whose number :func:`shell_url` then shows).
:func:`serve` runs uvicorn on it, one worker, until SIGINT (ctrl-C) or SIGTERM, then closes
the connections and returns: a stop is a clean end, not an error.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import signal
import socket
import threading
from collections.abc import Generator

import uvicorn
from starlette.types import ASGIApp

from ilp.errors import InputError

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "Server", "is_loopback", "listen", "serve", "shell_url"]

DEFAULT_HOST = "127.0.0.1"
"""The shell listens on this machine only unless told otherwise."""
DEFAULT_PORT = 8765
"""The shell's port unless told otherwise."""

#: Seconds open connections (a replay) get to end when the server stops.
_GRACEFUL_S = 5
#: Largest WebSocket message a client may send: a command is a few bytes.
_WS_MAX_BYTES = 64 * 1024


def is_loopback(host: str) -> bool:
    """Whether ``host`` is this machine only (127.0.0.0/8, ::1, ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def listen(host: str, port: int) -> socket.socket:
    """A TCP socket bound to ``host:port`` and listening.

    Parameters
    ----------
    host : str
        An address (``127.0.0.1``, ``::1``, ``0.0.0.0``) or a name that resolves to one.
    port : int
        The port, 0 to 65535 (0: a free one).

    Raises
    ------
    InputError
        If the port is out of range, the address unknown, the port in use or not allowed.
    """
    if not 0 <= port <= 65535:
        raise InputError(f"--port must be from 0 to 65535, got {port}")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise InputError(f"--host {host!r}: {exc.strerror}") from None
    family, kind, proto, _, address = infos[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
        sock.listen(128)
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise InputError(
                f"cannot listen on {host}:{port}: the port is in use (is another shell "
                "running? choose another with --port)"
            ) from None
        raise InputError(f"cannot listen on {host}:{port}: {exc.strerror}") from None
    sock.set_inheritable(True)
    return sock


def shell_url(sock: socket.socket, host: str, token: str) -> str:
    """The URL that opens the shell with its token, as Jupyter prints it.

    A server on every address (``0.0.0.0``, ``::``) is shown at ``127.0.0.1`` (``::1``).
    """
    port = sock.getsockname()[1]
    shown = host
    if host in ("0.0.0.0", ""):
        shown = "127.0.0.1"
    elif host == "::":
        shown = "::1"
    if ":" in shown:
        shown = f"[{shown}]"
    return f"http://{shown}:{port}/?token={token}"


class Server(uvicorn.Server):
    """uvicorn's server of the shell: one worker, h11 and the websockets protocol, warnings
    only in the log (no access log: a page's URL holds the token), no ``Server`` header,
    forwarded headers not trusted.

    Run it with ``run(sockets=[listen(host, port)])``; it returns after SIGINT (ctrl-C),
    SIGTERM, or ``should_exit = True`` from another thread. uvicorn itself raises the
    signal again once it has shut down, so a ctrl-C would end the process as interrupted;
    the shell's stop is its normal end, so this server does not.

    Parameters
    ----------
    app : ASGI app
        The shell (:func:`ilp.ground.shell.create_app`).
    """

    def __init__(self, app: ASGIApp) -> None:
        super().__init__(
            uvicorn.Config(
                app,
                workers=1,
                http="h11",
                ws="websockets-sansio",
                ws_max_size=_WS_MAX_BYTES,
                lifespan="off",
                log_level="warning",
                access_log=False,
                server_header=False,
                proxy_headers=False,
                timeout_graceful_shutdown=_GRACEFUL_S,
            )
        )

    @contextlib.contextmanager
    def stop_on_signals(self) -> Generator[None, None, None]:
        """While in the block, SIGINT and SIGTERM stop the server (on the main thread; on
        another, signals do not arrive and the block does nothing).

        Enter it before telling the user the server is there, so a ctrl-C that comes before
        uvicorn has started stops it as cleanly as one that comes after.
        """
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        stops = (signal.SIGINT, signal.SIGTERM)
        previous = {sig: signal.signal(sig, self.handle_exit) for sig in stops}
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    @contextlib.contextmanager
    def capture_signals(self) -> Generator[None, None, None]:
        """uvicorn's hook around a run: :meth:`stop_on_signals`, and no signal raised again
        after the stop."""
        with self.stop_on_signals():
            yield


def serve(app: ASGIApp, sock: socket.socket) -> None:
    """Serve ``app`` on the listening socket ``sock`` until SIGINT or SIGTERM."""
    server = Server(app)
    with server.stop_on_signals():
        server.run(sockets=[sock])
