"""Flights the shell runs and watches: simulated ones it queues, and gondolas it connects to.

**Simulation.** A flight request names a shipped scenario (``scenarios/*.yaml``), a seed,
a number of frames and overrides (``key.sub=value``, the CLI's ``--set``). It is validated
here by the scenario model itself (:func:`ilp.scenario.load_scenario`), so a bad field is a
400 that names it, before anything runs. The validated scenario is written to the shell's
state folder and flown by ``ilp fly --serve 127.0.0.1:0 --hold`` in a process of its own
(the shell never imports the simulator): no text from the client reaches its command line,
only the paths the shell made. The shell connects to the flight's gondola link
(:mod:`.gondola_client`), sends the start, and passes every message it receives to the page.
Flights queue: one flies at a time (the machine's cores are the flight's).

**Hardware.** ``connect`` opens the link to a gondola at an address with its token: until
issue 18 lands, that gondola is the *gondola stand-in*, ``ilp fly --serve`` on a simulated
flight, which speaks the same messages over the network.

Either way pause, resume and stop are the link's commands (pause, start, stop), and an
uplink is a command the gondola answers with an ``ack``; the flight's state follows the
acks. Each viewer of a flight (``WS /api/flights/{id}/live``) gets every message since the
flight began, then each as it comes.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import os
import re
import secrets
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import yaml
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from starlette.websockets import WebSocketDisconnect

from ilp.errors import InputError, ScenarioError
from ilp.ground.shell.auth import send_error
from ilp.ground.shell.gondola_client import GondolaConnection, connect
from ilp.ground.shell.library import Library, scenario_overrides
from ilp.ground.shell.params import strict_query
from ilp.ground.shell.runs import NotFoundError
from ilp.messages import (
    COMMAND_KINDS,
    Ack,
    Command,
    FrameAcquired,
    MessageError,
    PauseCommand,
    StartCommand,
    StopCommand,
    Thumbnail,
    decode,
)
from ilp.messages.stream import parse_address
from ilp.scenario import load_scenario

__all__ = [
    "END_OF_FLIGHT",
    "FLY_MODULE",
    "Flight",
    "FlightManager",
    "FlightRequest",
    "HardwareRequest",
    "ModelChoice",
    "default_scenarios_dir",
    "flight_routes",
]

_log = logging.getLogger(__name__)

FlightState = Literal[
    "queued",
    "starting",
    "running",
    "paused",
    "finishing",
    "done",
    "failed",
    "cancelled",
    "disconnected",
]
_OVER = ("done", "failed", "cancelled", "disconnected")
#: A flight's state after the gondola accepts each of the frame loop's commands.
_AFTER_ACK: dict[str, FlightState] = {"start": "running", "pause": "paused", "stop": "finishing"}

FLY_MODULE = "ilp.cli"
"""The module ``python -m`` runs a simulated flight with (``ilp fly``)."""
#: What ``ilp fly --serve`` prints before its address (ilp.cli.fly.LISTENING; not imported:
#: the shell does not load the CLI).
_LISTENING = "gondola link: listening on"
_TOKEN_ENV = "ILP_GONDOLA_TOKEN"
END_OF_FLIGHT = "end_of_flight"
"""The kind of a live feed's last message: ``{"kind": "end_of_flight", "state", "error"}``."""
#: Longest wait for a flight's process to listen, seconds (its imports, the world's set-up).
_START_TIMEOUT_S = 300.0
#: Lines a viewer may fall behind before it is dropped.
_VIEWER_QUEUE = 20000
#: Lines of a flight's log shown when it fails.
_LOG_TAIL = 12
#: Flights kept in the list, at most (the oldest that are over go first).
_FLIGHTS_MAX = 200
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
_OVERRIDE_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")


def default_scenarios_dir() -> Path:
    """The shipped scenarios in the repository: ``scenarios/`` beside ``src/``."""
    return Path(__file__).resolve().parents[4] / "scenarios"


class ModelChoice(BaseModel):
    """A model of the library to fly with: its id, and for terrain or an antenna its role
    (:func:`ilp.ground.shell.library.scenario_overrides`)."""

    model_config = ConfigDict(extra="forbid")

    id: str = Field(min_length=1, max_length=100)
    role: str | None = Field(default=None, max_length=20)


class FlightRequest(BaseModel):
    """A simulated flight to queue (the body of ``POST /api/flights``)."""

    model_config = ConfigDict(extra="forbid")

    scenario: str = Field(pattern=_NAME.pattern)
    seed: int | None = Field(default=None, ge=0, lt=2**63)
    frames: int | None = Field(default=None, ge=1, le=100000)
    #: ``key.sub -> value``; a value is given as JSON (a number, a string, a list).
    overrides: dict[str, Any] = Field(default_factory=dict, max_length=64)
    #: Models of the library to fly with (their overrides come after ``overrides``).
    models: list[ModelChoice] = Field(default_factory=list, max_length=8)


class HardwareRequest(BaseModel):
    """A gondola to connect to (the body of ``POST /api/flights/connect``)."""

    model_config = ConfigDict(extra="forbid")

    address: str = Field(min_length=3, max_length=300)
    token: str = Field(min_length=1, max_length=200)
    label: str | None = Field(default=None, max_length=80)


@dataclass
class Flight:
    """One flight the shell runs or watches."""

    id: str
    mode: Literal["simulation", "hardware"]
    label: str
    created_utc: str
    state: FlightState = "queued"
    #: The run folder's name under the runs folder (simulation), once it is made.
    run_id: str | None = None
    scenario_path: Path | None = None
    frames_planned: int | None = None
    request: dict[str, Any] = field(default_factory=dict)
    address: tuple[str, int] | None = None
    error: str | None = None
    #: Every telemetry message received, as its JSON line.
    lines: list[str] = field(default_factory=list)
    frames: int = 0
    #: Each frame's thumbnail, by frame number.
    thumbnails: dict[int, Thumbnail] = field(default_factory=dict)
    last_t_s: float = 0.0
    #: Each command sent: its kind, and once acked whether it was accepted and why not.
    commands: dict[int, dict[str, Any]] = field(default_factory=dict)
    viewers: set[asyncio.Queue[str | None]] = field(default_factory=set)
    connection: GondolaConnection | None = None
    process: asyncio.subprocess.Process | None = None
    task: asyncio.Task[None] | None = None
    started_s: float | None = None
    ended_s: float | None = None
    _ids: itertools.count[int] = field(default_factory=lambda: itertools.count(1))

    def info(self) -> dict[str, Any]:
        """What the API says of it."""
        return {
            "id": self.id,
            "mode": self.mode,
            "label": self.label,
            "state": self.state,
            "created_utc": self.created_utc,
            "run_id": self.run_id,
            "request": self.request,
            "address": None if self.address is None else f"{self.address[0]}:{self.address[1]}",
            "frames": self.frames,
            "frames_planned": self.frames_planned,
            "t_s": self.last_t_s,
            "messages": len(self.lines),
            "viewers": len(self.viewers),
            "error": self.error,
            "commands": [{"command_id": k, **v} for k, v in self.commands.items()],
        }

    def receive(self, message: Any, line: bytes) -> None:
        """A telemetry message from the gondola: kept, shown to the viewers, and the state
        it moves."""
        text = line.decode("utf-8")
        self.lines.append(text)
        self.last_t_s = max(self.last_t_s, float(message.t_s))
        if isinstance(message, FrameAcquired):
            self.frames += 1
            self.thumbnails[message.frame] = message.thumbnail
            if self.frames_planned is not None and self.frames >= self.frames_planned:
                if self.state in ("running", "paused"):
                    self.state = "finishing"
        elif isinstance(message, Ack):
            sent = self.commands.setdefault(message.command_id, {"kind": message.command_kind})
            sent |= {"accepted": message.accepted, "reason": message.reason}
            after = _AFTER_ACK.get(message.command_kind)
            if message.accepted and after and self.state in ("starting", "running", "paused"):
                self.state = after
        for q in list(self.viewers):
            if q.qsize() >= _VIEWER_QUEUE:
                self.viewers.discard(q)
                q.put_nowait(None)
            else:
                q.put_nowait(text)

    def end(self, state: FlightState, error: str | None = None) -> None:
        """The flight is over: its viewers told."""
        self.state = state
        self.error = error
        self.ended_s = time.monotonic()
        last = json.dumps({"kind": END_OF_FLIGHT, "state": state, "error": error})
        for q in list(self.viewers):
            q.put_nowait(last)
            q.put_nowait(None)
        self.viewers.clear()

    def next_command_id(self) -> int:
        return next(self._ids)


def _utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _scenario_overrides(overrides: dict[str, Any]) -> list[str]:
    """A request's overrides as ``key=value`` items (values as YAML, like ``--set``).

    Raises
    ------
    ScenarioError
        If a key is not a dotted field name.
    """
    out = []
    for key, value in overrides.items():
        if _OVERRIDE_KEY.fullmatch(key) is None:
            raise ScenarioError("overrides", [(key[:60], "not a field name (e.g. wind.speed_mps)")])
        out.append(f"{key}={json.dumps(value)}")
    return out


class FlightManager:
    """The shell's flights: the queue of simulated ones, the gondolas connected.

    Parameters
    ----------
    runs_dir : Path
        Where a simulated flight's run folder is written (``<runs_dir>/<flight id>``).
    state_dir : Path
        The shell's own files (each flight's scenario and log, under ``flights/``).
    scenarios_dir : Path
        The scenarios a request may name (their files' stems).
    library : Library
        The model library a request's ``models`` and an uplink's ``library_id`` name.
    python : str
        The interpreter that flies (this one by default).
    """

    def __init__(
        self,
        runs_dir: Path,
        state_dir: Path,
        scenarios_dir: Path,
        library: Library,
        python: str = sys.executable,
    ) -> None:
        self.library = library
        self.runs_dir = runs_dir
        self.flights_dir = state_dir / "flights"
        self.scenarios_dir = scenarios_dir
        self.python = python
        self.flights: dict[str, Flight] = {}
        self._queue: deque[str] = deque()
        self._wake: asyncio.Event | None = None
        self._worker: asyncio.Task[None] | None = None

    # ---- scenarios ------------------------------------------------------------------------

    def scenarios(self) -> list[dict[str, Any]]:
        """The shipped scenarios: name, description, environment, frames or duration."""
        out: list[dict[str, Any]] = []
        for path in sorted(self.scenarios_dir.glob("*.yaml")):
            try:
                sc = load_scenario(path)
            except InputError as exc:
                out.append({"name": path.stem, "problem": str(exc)})
                continue
            out.append(
                {
                    "name": path.stem,
                    "title": sc.name,
                    "description": sc.description.strip(),
                    "environment": sc.environment,
                    "frames": sc.frames,
                    "duration_s": sc.duration_s,
                    "seed": sc.seed,
                    "camera": {"width": sc.camera.width, "height": sc.camera.height},
                }
            )
        return out

    def _scenario_file(self, name: str) -> Path:
        for path in self.scenarios_dir.glob("*.yaml"):
            if path.stem == name:
                return path
        known = ", ".join(sorted(p.stem for p in self.scenarios_dir.glob("*.yaml")))
        raise NotFoundError(f"scenario: no scenario {name!r} (known: {known})")

    def validate(self, request: FlightRequest) -> dict[str, Any]:
        """The scenario a request gives, validated by the scenario model, as the YAML data
        to fly.

        Raises
        ------
        ScenarioError
            With each bad field (``problems``).
        NotFoundError
            If the scenario is not one of :meth:`scenarios`.
        """
        path = self._scenario_file(request.scenario)
        overrides = _scenario_overrides(request.overrides)
        if request.seed is not None:
            overrides.append(f"seed={request.seed}")
        for choice in request.models:
            overrides += scenario_overrides(self.library.get(choice.id), choice.role)
        sc = load_scenario(path, overrides)
        if request.frames is not None:
            sc = sc.with_frames(request.frames)
        data: dict[str, Any] = sc.model_dump(mode="json", exclude_none=True)
        return data

    # ---- the queue ------------------------------------------------------------------------

    def _new_id(self, label: str) -> str:
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        slug = re.sub(r"[^A-Za-z0-9-]+", "-", label).strip("-")[:40] or "flight"
        for n in itertools.count(1):
            fid = f"{stamp}-{slug}" if n == 1 else f"{stamp}-{slug}-{n}"
            if fid not in self.flights and not (self.runs_dir / fid).exists():
                return fid
        raise AssertionError("unreachable")

    def submit(self, request: FlightRequest) -> Flight:
        """Validate a simulated flight and queue it."""
        data = self.validate(request)
        fid = self._new_id(request.scenario)
        folder = self.flights_dir / fid
        folder.mkdir(parents=True, exist_ok=True)
        scenario_path = folder / "scenario.yaml"
        scenario_path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        flight = Flight(
            id=fid,
            mode="simulation",
            label=str(data["name"]),
            created_utc=_utc_now(),
            scenario_path=scenario_path,
            frames_planned=data.get("frames"),
            request=request.model_dump(),
        )
        self._add(flight)
        self._queue.append(fid)
        self._kick()
        return flight

    def _add(self, flight: Flight) -> None:
        self.flights[flight.id] = flight
        over = [f for f in self.flights.values() if f.state in _OVER]
        while len(self.flights) > _FLIGHTS_MAX and over:
            del self.flights[over.pop(0).id]

    def _kick(self) -> None:
        if self._wake is None:
            self._wake = asyncio.Event()
        if self._worker is None or self._worker.done():
            self._worker = asyncio.create_task(self._work(), name="flight queue")
        self._wake.set()

    async def _work(self) -> None:
        assert self._wake is not None
        while True:
            while self._queue:
                flight = self.flights.get(self._queue.popleft())
                if flight is None or flight.state != "queued":
                    continue
                try:
                    await self._fly(flight)
                except Exception as exc:  # a bug: the flight fails, the queue goes on
                    _log.exception("flight %s", flight.id)
                    flight.end("failed", f"the shell could not run it: {exc}")
            self._wake.clear()
            await self._wake.wait()

    async def _fly(self, flight: Flight) -> None:
        """Fly a simulated flight to its end."""
        assert flight.scenario_path is not None
        flight.state = "starting"
        flight.started_s = time.monotonic()
        flight.run_id = flight.id
        token = secrets.token_urlsafe(24)
        log_path = flight.scenario_path.parent / "fly.log"
        argv = [
            self.python,
            "-m",
            FLY_MODULE,
            "fly",
            str(flight.scenario_path),
            "--out",
            str(self.runs_dir / flight.id),
            "--serve",
            "127.0.0.1:0",
            "--hold",
        ]
        env = dict(os.environ, **{_TOKEN_ENV: token, "PYTHONUNBUFFERED": "1"})
        with open(log_path, "wb") as log:
            flight.process = await asyncio.create_subprocess_exec(
                *argv, stdout=asyncio.subprocess.PIPE, stderr=log, env=env
            )
            proc = flight.process
            assert proc.stdout is not None
            try:
                address = await asyncio.wait_for(self._listening(proc.stdout), _START_TIMEOUT_S)
            except TimeoutError:
                address = None
            if address is None:
                proc.kill()
                await proc.wait()
                flight.end("failed", _log_tail(log_path, "it did not start its gondola link"))
                return
            flight.address = address
            drain = asyncio.create_task(_drain(proc.stdout))
            try:
                await self._watch(flight, address, token, start=True)
            except BaseException:
                proc.kill()  # a held flight no ground can start would wait for ever
                raise
            finally:
                code = await proc.wait()
                await drain
        if flight.state == "cancelled":
            return
        if code == 0:
            flight.end("done")
        else:
            flight.end("failed", _log_tail(log_path, f"ilp fly ended with exit status {code}"))

    @staticmethod
    async def _listening(stdout: asyncio.StreamReader) -> tuple[str, int] | None:
        """The address ``ilp fly --serve`` prints, or None if it ends first."""
        while line := await stdout.readline():
            text = line.decode("utf-8", "replace").strip()
            if text.startswith(_LISTENING):
                return parse_address(text[len(_LISTENING) :].strip())
        return None

    async def _watch(
        self, flight: Flight, address: tuple[str, int], token: str, start: bool
    ) -> None:
        """Connect to a flight's gondola and take its messages until the link closes."""
        conn = await connect(address[0], address[1], token)
        flight.connection = conn
        if start:
            await self.command(flight, "start")
        elif flight.state == "starting":
            flight.state = "running"
        try:
            async for message, line in conn.messages():
                flight.receive(message, line)
        except MessageError as exc:
            flight.error = f"the link was damaged: {exc}"
        finally:
            flight.connection = None
            await conn.close()

    async def connect_gondola(self, request: HardwareRequest) -> Flight:
        """Connect to a gondola (the hardware mode) and watch it until it closes the link.

        Raises
        ------
        InputError
            If the address is not ``host:port``, or the gondola cannot be reached or refuses.
        """
        address = parse_address(request.address)
        label = request.label or f"gondola at {address[0]}:{address[1]}"
        flight = Flight(
            id=self._new_id("gondola"),
            mode="hardware",
            label=label,
            created_utc=_utc_now(),
            state="starting",
            address=address,
            request={"address": request.address, "label": request.label},
        )
        conn = await connect(address[0], address[1], request.token)
        flight.started_s = time.monotonic()
        flight.connection = conn
        flight.state = "running"  # the link is open (a gondola may still hold for its start)
        self._add(flight)

        async def watch() -> None:
            try:
                async for message, line in conn.messages():
                    flight.receive(message, line)
                flight.end("disconnected", "the gondola closed the link")
            except MessageError as exc:
                flight.end("disconnected", f"the link was damaged: {exc}")
            finally:
                flight.connection = None
                await conn.close()

        flight.task = asyncio.create_task(watch(), name=f"gondola {flight.id}")
        return flight

    # ---- commands -------------------------------------------------------------------------

    def get(self, flight_id: str) -> Flight:
        """A flight by its id.

        Raises
        ------
        NotFoundError
            If there is none.
        """
        flight = self.flights.get(flight_id)
        if flight is None:
            raise NotFoundError(f"no flight {flight_id[:80]!r}")
        return flight

    async def command(self, flight: Flight, kind: Literal["start", "pause", "stop"]) -> int:
        """Send start, pause or stop; the command's id (its ack comes in the feed).

        Raises
        ------
        InputError
            If the flight has no link open now.
        """
        model = {"start": StartCommand, "pause": PauseCommand, "stop": StopCommand}[kind]
        return await self._send(flight, lambda cid: model(seq=0, t_s=0.0, command_id=cid))

    async def uplink(self, flight: Flight, body: dict[str, Any]) -> int:
        """Send an uplink (the command's fields, without the envelope); its command id.

        Raises
        ------
        InputError
            If it is no uplink kind, or a field is wrong (named), or no link is open.
        """
        kind = body.get("kind")
        if kind not in COMMAND_KINDS or kind in ("start", "pause", "stop"):
            uplinks = sorted(set(COMMAND_KINDS) - {"start", "pause", "stop"})
            raise InputError(f"kind: {str(kind)[:40]!r} is no uplink (uplinks: {uplinks})")

        body = self._from_library(body)

        def build(cid: int) -> Command:
            data = {**body, "version": 1, "seq": 0, "t_s": 0.0, "command_id": cid}
            message = decode(json.dumps(data))
            return message  # type: ignore[return-value]

        build(0)  # its fields checked before an id is spent
        return await self._send(flight, build)

    def _from_library(self, body: dict[str, Any]) -> dict[str, Any]:
        """An uplink naming a library item (``library_id``) with the item's fields: a camera
        model's text, a terrain reference's file name, digest and size."""
        if "library_id" not in body:
            return body
        rest = {k: v for k, v in body.items() if k != "library_id"}
        item_id = str(body["library_id"])
        if body.get("kind") == "camera_model":
            item = self.library.get(item_id)
            if item.kind != "camera":
                raise InputError(f"library_id: {item_id!r} is a {item.kind}, not a camera model")
            fmt = item.summary.get("format")
            return rest | {"format": fmt, "yaml_text": self.library.text_of(item_id)}
        if body.get("kind") == "terrain_reference":
            item = self.library.get(item_id)
            if item.kind != "terrain":
                raise InputError(f"library_id: {item_id!r} is a {item.kind}, not terrain")
            fields = {"file_name": item.file_name, "sha256": item.sha256}
            return rest | fields | {"size_bytes": item.size_bytes}
        raise InputError("library_id: only a camera_model or terrain_reference uplink takes one")

    async def _send(self, flight: Flight, build: Any) -> int:
        conn = flight.connection
        if conn is None or flight.state in _OVER:
            raise InputError(f"flight {flight.id}: no link to its gondola is open ({flight.state})")
        cid = flight.next_command_id()
        command = build(cid)
        # The ground's commands are numbered in the order sent, and stamped with the
        # flight time last heard.
        command = command.model_copy(update={"seq": len(flight.commands), "t_s": flight.last_t_s})
        flight.commands[cid] = {"kind": command.kind, "accepted": None, "reason": None}
        try:
            await conn.send(command)
        except (OSError, ConnectionError) as exc:
            del flight.commands[cid]
            raise InputError(f"flight {flight.id}: the link to its gondola failed: {exc}") from None
        return cid

    async def stop(self, flight: Flight) -> int | None:
        """Stop a flight: a queued one is cancelled (None), a running one is sent a stop."""
        if flight.state == "queued":
            flight.end("cancelled")
            return None
        return await self.command(flight, "stop")

    async def close(self) -> None:
        """End everything: the queue emptied, each flight's process killed, links closed."""
        self._queue.clear()
        if self._worker is not None:
            self._worker.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._worker
        for flight in self.flights.values():
            if flight.task is not None:
                flight.task.cancel()
            if flight.connection is not None:
                await flight.connection.close()
            proc = flight.process
            if proc is not None and proc.returncode is None:
                proc.kill()
                with contextlib.suppress(Exception):
                    await proc.wait()
            if flight.state not in _OVER:
                flight.end("cancelled", "the shell stopped")


async def _drain(stream: asyncio.StreamReader) -> None:
    """Read a process's output to its end (so it never blocks writing it)."""
    while await stream.read(65536):
        pass


def _log_tail(path: Path, what: str) -> str:
    """Why a flight failed: ``what``, and the last lines of its log."""
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        lines = []
    tail = [line.strip() for line in lines if line.strip()][-_LOG_TAIL:]
    return what + (": " + " | ".join(tail) if tail else "")


async def _json_body(request: Request, model: type[BaseModel]) -> Any:
    """A request's JSON body as ``model``.

    Raises
    ------
    InputError
        If it is not JSON or a field is wrong (each named).
    """
    raw = await request.body()
    if len(raw) > 1 << 20:
        raise InputError("the request body is larger than 1 MiB")
    try:
        data = json.loads(raw or b"null")
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise InputError("the request body is not JSON") from None
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        problems = []
        for err in exc.errors():
            loc = ".".join(str(p) for p in err["loc"]) or "(body)"
            problems.append(f"{loc}: {err['msg']}")
        raise InputError("; ".join(problems)) from None


def flight_routes(manager: FlightManager) -> APIRouter:
    """The flights' routes (docs/shell.md):

    ==============================================  =========================================
    ``GET /api/scenarios``                          the scenarios a flight may fly
    ``GET /api/flights``                            the flights, newest first
    ``POST /api/flights``                           queue a simulated flight (FlightRequest)
    ``POST /api/flights/validate``                  check a request, queue nothing
    ``POST /api/flights/connect``                   connect to a gondola (HardwareRequest)
    ``GET /api/flights/{id}``                       one flight
    ``GET /api/flights/{id}/frames/{n}/thumbnail``  a frame's thumbnail, as it came down
    ``POST /api/flights/{id}/pause|resume|stop``    the frame loop's commands
    ``POST /api/flights/{id}/uplink``               an uplink (its fields, ``kind`` first)
    ``WS /api/flights/{id}/live``                   the flight's messages, from its start
    ==============================================  =========================================

    A bad scenario field is a 400 with ``fields``: ``[{"field", "message"}]``.
    """
    router = APIRouter()

    def scenario_error(exc: ScenarioError) -> JSONResponse:
        return JSONResponse(
            {
                "error": "invalid scenario: " + "; ".join(f"{f}: {m}" for f, m in exc.problems),
                "fields": [{"field": f, "message": m} for f, m in exc.problems],
            },
            status_code=400,
        )

    @router.get("/api/scenarios")
    def get_scenarios(request: Request) -> JSONResponse:
        strict_query(request, ())
        return JSONResponse({"scenarios": manager.scenarios()})

    @router.get("/api/flights")
    def get_flights(request: Request) -> JSONResponse:
        strict_query(request, ())
        flights = sorted(manager.flights.values(), key=lambda f: f.created_utc, reverse=True)
        return JSONResponse({"flights": [f.info() for f in flights]})

    @router.post("/api/flights/validate")
    async def validate(request: Request) -> JSONResponse:
        strict_query(request, ())
        body = await _json_body(request, FlightRequest)
        try:
            data = manager.validate(body)
        except ScenarioError as exc:
            return scenario_error(exc)
        return JSONResponse({"scenario": data})

    @router.post("/api/flights")
    async def post_flight(request: Request) -> JSONResponse:
        strict_query(request, ())
        body = await _json_body(request, FlightRequest)
        try:
            flight = manager.submit(body)
        except ScenarioError as exc:
            return scenario_error(exc)
        return JSONResponse(flight.info(), status_code=201)

    @router.post("/api/flights/connect")
    async def post_connect(request: Request) -> JSONResponse:
        strict_query(request, ())
        body = await _json_body(request, HardwareRequest)
        flight = await manager.connect_gondola(body)
        return JSONResponse(flight.info(), status_code=201)

    @router.get("/api/flights/{flight_id}")
    def get_flight(request: Request, flight_id: str) -> JSONResponse:
        strict_query(request, ())
        return JSONResponse(manager.get(flight_id).info())

    @router.get("/api/flights/{flight_id}/frames/{frame}/thumbnail")
    def get_thumbnail(request: Request, flight_id: str, frame: str) -> Response:
        strict_query(request, ())
        flight = manager.get(flight_id)
        number = int(frame) if re.fullmatch(r"[0-9]{1,9}", frame) else None
        if number is None:
            raise InputError(f"frame must be a frame number (0, 1, 2, ...), got {frame[:60]!r}")
        thumb = flight.thumbnails.get(number)
        if thumb is None:
            raise NotFoundError(f"flight {flight.id} has no frame {number} yet")
        return Response(thumb.data, media_type=f"image/{thumb.format}")

    @router.post("/api/flights/{flight_id}/{action}")
    async def post_action(request: Request, flight_id: str, action: str) -> JSONResponse:
        strict_query(request, ())
        flight = manager.get(flight_id)
        if action == "uplink":
            body = await request.body()
            try:
                data = json.loads(body or b"null")
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise InputError("the request body is not JSON") from None
            if not isinstance(data, dict):
                raise InputError("the uplink is a JSON object of its fields, kind first")
            uplink_id = await manager.uplink(flight, data)
            return JSONResponse({"command_id": uplink_id}, status_code=202)
        cid: int | None
        if action == "stop":
            cid = await manager.stop(flight)
        elif action == "pause":
            cid = await manager.command(flight, "pause")
        elif action == "resume":
            cid = await manager.command(flight, "start")
        else:
            raise NotFoundError(f"no action {action[:40]!r} (pause, resume, stop, uplink)")
        return JSONResponse({"command_id": cid, "state": flight.state}, status_code=202)

    @router.websocket("/api/flights/{flight_id}/live")
    async def live(websocket: WebSocket, flight_id: str) -> None:
        try:
            strict_query(websocket, ())
            flight = manager.get(flight_id)
        except NotFoundError as exc:
            await send_error(websocket.scope, websocket.receive, websocket.send, 404, str(exc))
            return
        except InputError as exc:
            await send_error(websocket.scope, websocket.receive, websocket.send, 400, str(exc))
            return
        await websocket.accept()
        q: asyncio.Queue[str | None] = asyncio.Queue()
        for line in flight.lines:
            q.put_nowait(line)
        if flight.state in _OVER:
            q.put_nowait(
                json.dumps({"kind": END_OF_FLIGHT, "state": flight.state, "error": flight.error})
            )
            q.put_nowait(None)
        else:
            flight.viewers.add(q)
        try:
            while (text := await q.get()) is not None:
                await websocket.send_text(text)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            flight.viewers.discard(q)
            with contextlib.suppress(RuntimeError):
                await websocket.close()

    return router
