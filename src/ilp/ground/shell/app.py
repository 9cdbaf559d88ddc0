"""The shell's web application: the API over the run folders, the replay, the front end.

:func:`create_app` builds it (FastAPI). The API (docs/shell.md):

======================================================  =======================================
``GET /api/runs``                                       the runs, newest first
``GET /api/runs/{id}``                                  the run's ``summary.json`` as it is
``GET /api/runs/{id}/trajectory``                       ``trajectory.csv`` as columns and rows
``GET /api/runs/{id}/footprints``                       ``footprints.json`` as it is
``GET /api/runs/{id}/messages``                         a page of the flight record's messages
``GET /api/runs/{id}/frames/{n}/thumbnail``             a frame's thumbnail image
``WS /api/runs/{id}/replay``                            the record replayed (:mod:`.replay`)
``GET /api/library?kind=``                              the model library's items (:mod:`.library`)
``POST /api/library/{kind}?name=``                      an upload (the raw file as the body)
``GET /api/library/{id}``                               one item
``GET /api/library/{id}/file``, ``.../preview.png``     its file, a terrain's hillshade
``DELETE /api/library/{id}``                            remove it
``POST /api/comms/timeline``                            a rule's windows, bytes (:mod:`.comms`)
``GET /api/comms/orbiters``                             the shipped orbiters
``GET /api/comms/defaults``                             the default scenario's start, drift
``GET /api/runs/{id}/layers``                           the map layers (:mod:`.products`)
``GET /api/runs/{id}/layers/{layer}/{z}/{x}/{y}.png``   a layer's tile (``?format=values``)
``GET /api/runs/{id}/received``                         the products the ground received
``GET /api/runs/{id}/received/{key}/preview.png``       one decoded at ``?layers=N``
``GET /api/runs/{id}/received/{key}/download``          its verified bytes, as a file
``GET /api/runs/{id}/evaluation``                       latency, ranking against the truth
``GET /api/scenarios``                                  the scenarios a flight may fly
``GET|POST /api/flights``, ``POST .../validate``        the flights; queue one (:mod:`.flights`)
``POST /api/flights/connect``                           connect to a gondola (hardware mode)
``GET /api/flights/{id}``                               one flight, its commands and acks
``POST /api/flights/{id}/pause|resume|stop|uplink``     the gondola's commands
``GET /api/flights/{id}/frames/{n}/thumbnail``          a live frame's thumbnail
``WS /api/flights/{id}/live``                           the flight's messages, from its start
``GET /``, ``GET /assets/...``                          the front end, when it is built
======================================================  =======================================

Errors are ``{"error": "<message>"}``: 400 for a bad parameter (named), 401 without the
token, 404 for a run, file or frame that is not there, 500 for a run's file that cannot be
read or a bug (the message, never a traceback; the server's log has it). Query parameters are
checked strictly: an unknown or repeated one is a 400 too.

Security (:mod:`.auth`): the token on every request and WebSocket, no CORS, no caching, a
strict Content-Security-Policy. A run is found by its id among the folders the server lists
(:func:`~ilp.ground.shell.runs.find_run`), and an asset by its name among the files of the
build: no path from a client is joined to the file system.
"""

from __future__ import annotations

import contextlib
import json
import logging
import mimetypes
import re
from collections.abc import AsyncIterator
from pathlib import Path

from fastapi import FastAPI, Request, WebSocket
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ilp import __version__, _validate
from ilp.errors import InputError
from ilp.ground.shell.auth import SecurityHeaders, TokenAuth, check_token, send_error
from ilp.ground.shell.comms import comms_routes
from ilp.ground.shell.flights import FlightManager, default_scenarios_dir, flight_routes
from ilp.ground.shell.library import Library, library_routes
from ilp.ground.shell.params import strict_query as _query
from ilp.ground.shell.products import products_routes
from ilp.ground.shell.replay import SPEED_DEFAULT, check_speed, serve_replay
from ilp.ground.shell.runs import (
    MESSAGE_LIMIT_DEFAULT,
    MESSAGE_LIMIT_MAX,
    RECORD_FILE,
    NotFoundError,
    RecordCache,
    RunDataError,
    find_run,
    list_runs,
    message_page,
    read_footprints,
    read_summary,
    read_trajectory,
    thumbnail,
)
from ilp.messages import MESSAGE_TYPES

__all__ = ["create_app", "default_static_dir", "parse_kinds"]

_log = logging.getLogger(__name__)

#: The front end's entry page in its build folder, and the folder of the rest.
_INDEX = "index.html"
_ASSETS = "assets"
#: Media types the build's files may have, by suffix (the system's table may lack some).
_MEDIA_TYPES = {
    ".css": "text/css; charset=utf-8",
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".json": "application/json",
    ".map": "application/json",
    ".mjs": "text/javascript; charset=utf-8",
    ".png": "image/png",
    ".svg": "image/svg+xml",
    ".wasm": "application/wasm",
    ".woff": "font/woff",
    ".woff2": "font/woff2",
}
#: A frame number in a path: digits only (no sign, no space, no other script's digits).
_FRAME = re.compile(r"[0-9]{1,9}")

_NOT_BUILT = (
    "The shell's front end is not built: run scripts/setup, which builds web/ into "
    "web/dist/, then reload this page. The API is up (GET /api/runs)."
)


def default_static_dir() -> Path:
    """The front end's build output in the repository: ``web/dist/`` beside ``src/``."""
    return Path(__file__).resolve().parents[4] / "web" / "dist"


def parse_kinds(text: str) -> list[str]:
    """The kinds of a ``kinds=k1,k2`` parameter, each a known message kind.

    Raises
    ------
    InputError
        If an entry is empty or not a message kind.

    Examples
    --------
    >>> parse_kinds("frame_acquired,pose_fused")
    ['frame_acquired', 'pose_fused']
    """
    kinds = text.split(",")
    for kind in kinds:
        if kind not in MESSAGE_TYPES:
            known = ", ".join(sorted(MESSAGE_TYPES))
            shown = repr(kind) if len(kind) <= 60 else repr(kind[:57] + "...")
            raise InputError(f"kinds: unknown message kind {shown} (known: {known})")
    return kinds


def _float_param(params: dict[str, str], name: str) -> float | None:
    """A finite number parameter, or None when absent.

    Raises
    ------
    InputError
        If it is not a finite number.
    """
    text = params.get(name)
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{name} must be a number, got {text[:60]!r}") from None
    return _validate.finite(name, value)


def _limit_param(params: dict[str, str]) -> int:
    """The ``limit`` parameter: an integer from 1 to :data:`MESSAGE_LIMIT_MAX`.

    Raises
    ------
    InputError
        If it is not.
    """
    text = params.get("limit")
    if text is None:
        return MESSAGE_LIMIT_DEFAULT
    try:
        value = int(text)
    except ValueError:
        raise InputError(f"limit must be an integer, got {text[:60]!r}") from None
    if not 1 <= value <= MESSAGE_LIMIT_MAX:
        raise InputError(f"limit must be from 1 to {MESSAGE_LIMIT_MAX}, got {value}")
    return value


def _frame_param(text: str) -> int:
    """A frame number from a path.

    Raises
    ------
    InputError
        If it is not a non-negative integer.
    """
    if _FRAME.fullmatch(text) is None:
        raise InputError(f"frame must be a frame number (0, 1, 2, ...), got {text[:60]!r}")
    return int(text)


def _build_files(static_dir: Path | None) -> dict[str, Path]:
    """The front end's asset files now, by their path under ``assets/`` (``index-x.js``)."""
    if static_dir is None:
        return {}
    assets = static_dir / _ASSETS
    if not assets.is_dir():
        return {}
    return {p.relative_to(assets).as_posix(): p for p in assets.rglob("*") if p.is_file()}


def _media_type(path: Path) -> str:
    """A build file's media type."""
    known = _MEDIA_TYPES.get(path.suffix.lower())
    if known is not None:
        return known
    guessed, _ = mimetypes.guess_type(path.name)
    return guessed or "application/octet-stream"


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


class _InternalErrors:
    """ASGI middleware: a bug in a request is a 500 with a JSON error, not a traceback (the
    traceback goes to the server's log)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        except Exception:
            _log.exception("internal error: %s %s", scope.get("method"), scope.get("path"))
            if started:
                raise
            await send_error(
                scope, receive, send, 500, "internal error in the shell: its log has the details"
            )


def create_app(
    runs_dir: Path, token: str, static_dir: Path | None, scenarios_dir: Path | None = None
) -> FastAPI:
    """The shell's web application.

    Parameters
    ----------
    runs_dir : Path
        The folder whose subfolders are the runs to serve (those holding a
        ``summary.json``); read anew at each request, so new runs appear as they are written.
    token : str
        The access token every request needs (:func:`ilp.ground.shell.auth.check_token`).
    static_dir : Path or None
        The front end's build output (``index.html`` and ``assets/``; normally
        :func:`default_static_dir`); while it holds no ``index.html`` (or with None), ``/``
        answers 503 saying the front end is not built.
    scenarios_dir : Path, optional
        The scenarios a flight may fly (:func:`~ilp.ground.shell.flights.default_scenarios_dir`
        by default: the repository's ``scenarios/``).

    Returns
    -------
    FastAPI

    Raises
    ------
    InputError
        If ``runs_dir`` is not a folder or the token is not a valid one.
    """
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        what = "is not a folder" if runs_dir.exists() else "does not exist"
        raise InputError(f"the runs folder {runs_dir} {what}")
    check_token(token)
    records = RecordCache()

    library = Library(runs_dir / ".shell" / "library")
    flights = FlightManager(
        runs_dir, runs_dir / ".shell", scenarios_dir or default_scenarios_dir(), library
    )

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        yield
        await flights.close()  # the shell stops: its flights' processes and links too

    app = FastAPI(
        lifespan=lifespan,
        title="ILP shell",
        version=__version__,
        docs_url=None,  # the documentation pages load their scripts from a CDN
        redoc_url=None,
        openapi_url=None,
    )

    @app.exception_handler(NotFoundError)
    async def _not_found(request: Request, exc: NotFoundError) -> JSONResponse:
        return _error(404, str(exc))

    @app.exception_handler(InputError)
    async def _bad_input(request: Request, exc: InputError) -> JSONResponse:
        return _error(400, str(exc))

    @app.exception_handler(RunDataError)
    async def _bad_data(request: Request, exc: RunDataError) -> JSONResponse:
        return _error(500, str(exc))

    @app.exception_handler(HTTPException)
    async def _http_error(request: Request, exc: HTTPException) -> JSONResponse:
        # Starlette's own: no such path (404), a method a path does not take (405).
        message = {404: "no such path", 405: "method not allowed"}.get(
            exc.status_code, str(exc.detail)
        )
        return JSONResponse({"error": message}, status_code=exc.status_code, headers=exc.headers)

    @app.get("/api/runs")
    def get_runs(request: Request) -> JSONResponse:
        _query(request, ())
        return JSONResponse({"runs": list_runs(runs_dir)})

    @app.get("/api/runs/{run_id}")
    def get_run(request: Request, run_id: str) -> Response:
        _query(request, ())
        return Response(read_summary(find_run(runs_dir, run_id)), media_type="application/json")

    @app.get("/api/runs/{run_id}/trajectory")
    def get_trajectory(request: Request, run_id: str) -> JSONResponse:
        _query(request, ())
        return JSONResponse(read_trajectory(find_run(runs_dir, run_id)))

    @app.get("/api/runs/{run_id}/footprints")
    def get_footprints(request: Request, run_id: str) -> Response:
        _query(request, ())
        data = read_footprints(find_run(runs_dir, run_id))
        return Response(data, media_type="application/json")

    @app.get("/api/runs/{run_id}/messages")
    def get_messages(request: Request, run_id: str) -> Response:
        params = _query(request, ("from_s", "to_s", "kinds", "limit"))
        from_s = _float_param(params, "from_s")
        to_s = _float_param(params, "to_s")
        if from_s is not None and to_s is not None and not to_s > from_s:
            raise InputError(f"to_s must be greater than from_s, got from_s={from_s} to_s={to_s}")
        kinds = parse_kinds(params["kinds"]) if "kinds" in params else None
        limit = _limit_param(params)
        index = records.get(find_run(runs_dir, run_id) / RECORD_FILE)
        page = message_page(index, from_s=from_s, to_s=to_s, kinds=kinds, limit=limit)
        # The messages as encode wrote them, joined: the JSON objects as they are.
        body = (
            '{"messages":['
            + ",".join(e.json for e in page.entries)
            + '],"next_from_s":'
            + json.dumps(page.next_from_s)
            + "}"
        )
        return Response(body.encode("utf-8"), media_type="application/json")

    @app.get("/api/runs/{run_id}/frames/{frame}/thumbnail")
    def get_thumbnail(request: Request, run_id: str, frame: str) -> Response:
        _query(request, ())
        number = _frame_param(frame)
        index = records.get(find_run(runs_dir, run_id) / RECORD_FILE)
        data, media_type = thumbnail(index, number)
        return Response(data, media_type=media_type)

    @app.websocket("/api/runs/{run_id}/replay")
    async def replay(websocket: WebSocket, run_id: str) -> None:
        try:
            params = _query(websocket, ("from_s", "speed"))
            from_s = _float_param(params, "from_s")
            speed = _float_param(params, "speed")
            speed = SPEED_DEFAULT if speed is None else check_speed("speed", speed)
            run_dir = await run_in_threadpool(find_run, runs_dir, run_id)
            index = await run_in_threadpool(records.get, run_dir / RECORD_FILE)
        except NotFoundError as exc:
            await send_error(websocket.scope, websocket.receive, websocket.send, 404, str(exc))
            return
        except InputError as exc:
            await send_error(websocket.scope, websocket.receive, websocket.send, 400, str(exc))
            return
        except RunDataError as exc:
            await send_error(websocket.scope, websocket.receive, websocket.send, 500, str(exc))
            return
        except Exception as exc:  # a bug, or a record damaged in a way the reader does not name
            _log.error("replay of run %r could not start", run_id, exc_info=exc)
            message = f"the replay of run {run_id!r} could not start (see the shell's log)"
            await send_error(websocket.scope, websocket.receive, websocket.send, 500, message)
            return
        await websocket.accept()
        await serve_replay(websocket, index, from_s=0.0 if from_s is None else from_s, speed=speed)

    app.include_router(library_routes(library))
    app.include_router(flight_routes(flights))
    app.include_router(comms_routes())
    app.include_router(products_routes(runs_dir, records=records))
    app.state.flights = flights

    @app.get("/", response_model=None)
    def index_page() -> Response:
        index = None if static_dir is None else static_dir / _INDEX
        if index is None or not index.is_file():
            page = (
                '<!doctype html><html lang="en"><head><meta charset="utf-8">'
                "<title>ILP shell: not built</title></head><body><h1>ILP shell</h1>"
                f"<p>{_NOT_BUILT}</p></body></html>"
            )
            return HTMLResponse(page, status_code=503)
        return Response(index.read_bytes(), media_type=_MEDIA_TYPES[".html"])

    @app.get("/assets/{name:path}", response_model=None)
    def asset(name: str) -> Response:
        path = _build_files(static_dir).get(name)
        if path is None:
            raise NotFoundError(f"no asset {name[:80]!r} in the front end's build")
        return FileResponse(path, media_type=_media_type(path))

    # Outermost last: the headers on every response, then the token, then the bug catcher.
    app.add_middleware(_InternalErrors)
    app.add_middleware(TokenAuth, token=token)
    app.add_middleware(SecurityHeaders)
    return app
