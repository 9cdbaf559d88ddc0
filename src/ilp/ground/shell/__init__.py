"""The demonstrator shell's server: a ground station in the browser (docs/shell.md).

:func:`create_app` (:mod:`.app`) is the FastAPI application: the API over the run folders of a
runs folder (:mod:`.runs`), the replay of their flight records over a WebSocket
(:mod:`.replay`), and the front end's build; every request needs the access token
(:mod:`.auth`). :func:`listen` and :class:`Server` (:mod:`.server`) run it on uvicorn, as
``ilp shell`` does.

The shell reads what flights wrote; it never imports the flight software (``ilp.onboard``)
or the simulator (``ilp.sim``): an import contract holds it to that.
"""

from ilp.ground.shell.app import create_app, default_static_dir
from ilp.ground.shell.auth import new_token
from ilp.ground.shell.server import DEFAULT_HOST, DEFAULT_PORT, Server, listen, serve, shell_url

__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "Server",
    "create_app",
    "default_static_dir",
    "listen",
    "new_token",
    "serve",
    "shell_url",
]
