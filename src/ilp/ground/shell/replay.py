"""Replay of a flight record over a WebSocket, paced by flight time.

:class:`Replay` is the replay's state and nothing else (no I/O, the time is the caller's): a
clock of flight time that runs at ``speed`` times the wall clock unless paused, and the
messages still to send, each due when the clock reaches its ``t_s``. :func:`parse_command`
reads a client's command; :func:`serve_replay` runs a replay on an accepted WebSocket.

On the socket the server sends each message of the record, as the JSON object
:func:`ilp.messages.encode` writes, when it is due, then ``{"kind": "end_of_record"}``. The
client may send at any time a JSON object with any of:

- ``{"speed": x}``, x from 1 to 100 (flight seconds per wall second);
- ``{"seek_s": t}``: the replay goes on from flight time ``t``, with every message of the
  record whose ``t_s >= t`` in record order (a seek back sends messages again);
- ``{"pause": true}`` or ``{"pause": false}``.

Each command is answered with ``{"kind": "replay_state", "t_s", "speed", "paused"}`` (the
clock when it took effect), so the client knows which messages came after it; a bad one with
``{"kind": "error", "error": "..."}``, and the replay goes on. After ``end_of_record`` the
socket stays open: a seek replays again. The replay ends when the client closes the socket.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from starlette.types import Message
from starlette.websockets import WebSocket, WebSocketDisconnect

from ilp import _validate
from ilp.errors import InputError
from ilp.ground.shell.runs import RecordEntry, RecordIndex

__all__ = [
    "COMMAND_KEYS",
    "END_OF_RECORD",
    "SPEED_DEFAULT",
    "SPEED_MAX",
    "SPEED_MIN",
    "Replay",
    "ReplayCommand",
    "check_speed",
    "parse_command",
    "serve_replay",
]

SPEED_MIN = 1.0
"""Slowest replay: flight time as it passed."""
SPEED_MAX = 100.0
"""Fastest replay: a real flight's minute between frames in 0.6 s."""
SPEED_DEFAULT = 10.0
"""The speed of a replay unless the client asks for another."""

COMMAND_KEYS = ("pause", "seek_s", "speed")
"""What a client's command may hold."""

END_OF_RECORD = json.dumps({"kind": "end_of_record"})
"""Sent after the record's last message."""

#: Longest command text quoted back in an error.
_QUOTE_CHARS = 60
#: Commands received and not yet answered, at most.
_INBOX_COMMANDS = 64


def check_speed(name: str, value: Any) -> float:
    """A replay speed: a number from :data:`SPEED_MIN` to :data:`SPEED_MAX`.

    Raises
    ------
    InputError
        If it is not a number in that range (a bool is no number).
    """
    return _validate.in_range(name, value, SPEED_MIN, SPEED_MAX)


@dataclass(frozen=True)
class ReplayCommand:
    """A client's command: each field None unless the command set it.

    Attributes
    ----------
    speed : float or None
        The new speed.
    seek_s : float or None
        The flight time to go on from, seconds.
    pause : bool or None
        Hold (True) or resume (False).
    """

    speed: float | None = None
    seek_s: float | None = None
    pause: bool | None = None


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


def parse_command(text: str) -> ReplayCommand:
    """Read a client's command (a JSON object of :data:`COMMAND_KEYS`).

    Raises
    ------
    InputError
        If it is not a JSON object, has another key or none, or a value is wrong: ``speed``
        not a number from 1 to 100, ``seek_s`` not a finite number, ``pause`` not a bool.

    Examples
    --------
    >>> parse_command('{"speed": 50}').speed
    50.0
    >>> parse_command('{"speed": 500}')
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: speed must be in [1.0, 100.0], got 500
    """
    shown = text if len(text) <= _QUOTE_CHARS else text[: _QUOTE_CHARS - 3] + "..."
    try:
        value = json.loads(text, parse_constant=_refuse_constant)
    except ValueError:
        raise InputError(
            f'a command is a JSON object such as {{"speed": 10}}, got {shown!r}'
        ) from None
    if not isinstance(value, dict):
        raise InputError(f'a command is a JSON object such as {{"speed": 10}}, got {shown!r}')
    known = ", ".join(COMMAND_KEYS)
    unknown = sorted(set(value) - set(COMMAND_KEYS))
    if unknown:
        raise InputError(f"unknown command {unknown[0]!r} (known: {known})")
    if not value:
        raise InputError(f"an empty command: give one of {known}")
    pause = value.get("pause")
    if "pause" in value and not isinstance(pause, bool):
        raise InputError(f"pause must be true or false, got {json.dumps(pause)}")
    return ReplayCommand(
        speed=check_speed("speed", value["speed"]) if "speed" in value else None,
        seek_s=_validate.finite("seek_s", value["seek_s"]) if "seek_s" in value else None,
        pause=pause,
    )


class Replay:
    """The state of a replay: its clock of flight time and the messages still to send.

    Parameters
    ----------
    entries : sequence of RecordEntry
        The record's messages in record order.
    from_s : float
        The flight time to start from: the messages with ``t_s >= from_s`` are sent.
    speed : float
        Flight seconds per wall second, 1 to 100.
    now_s : float
        The wall clock now (any monotonic clock, seconds): the clock reads ``from_s`` then.

    Attributes
    ----------
    speed : float
        The speed.
    paused : bool
        The clock is held.
    ended : bool
        The end of the record has been reported since the start or the last seek
        (:meth:`mark_ended`).

    Examples
    --------
    >>> e = [RecordEntry(t, "fault", None, "{}") for t in (0.0, 50.0)]
    >>> r = Replay(e, from_s=0.0, speed=10.0, now_s=0.0)
    >>> r.pop().t_s, r.wait_s(now_s=0.0)
    (0.0, 5.0)
    """

    def __init__(
        self, entries: Sequence[RecordEntry], *, from_s: float, speed: float, now_s: float
    ) -> None:
        self._entries = entries
        self.speed = check_speed("speed", speed)
        self.paused = False
        self.ended = False
        self._anchor_flight_s = 0.0
        self._anchor_wall_s = now_s
        self._pending: list[RecordEntry] = []
        self._next = 0
        self._seek(_validate.finite("from_s", from_s), now_s)

    def clock_s(self, now_s: float) -> float:
        """The flight time the replay is at, seconds."""
        if self.paused:
            return self._anchor_flight_s
        return self._anchor_flight_s + (now_s - self._anchor_wall_s) * self.speed

    def _reanchor(self, now_s: float) -> None:
        self._anchor_flight_s = self.clock_s(now_s)
        self._anchor_wall_s = now_s

    def _seek(self, t_s: float, now_s: float) -> None:
        self._anchor_flight_s = t_s
        self._anchor_wall_s = now_s
        self._pending = [e for e in self._entries if e.t_s >= t_s]
        self._next = 0
        self.ended = False

    def next_entry(self) -> RecordEntry | None:
        """The next message to send; None at the end of the record."""
        return self._pending[self._next] if self._next < len(self._pending) else None

    def wait_s(self, now_s: float) -> float | None:
        """Wall seconds until the next message is due (0 or less: now); None while nothing
        will be due without a command (paused, or at the end)."""
        entry = self.next_entry()
        if entry is None or self.paused:
            return None
        return (entry.t_s - self.clock_s(now_s)) / self.speed

    def pop(self) -> RecordEntry:
        """The next message, taken off the replay.

        Raises
        ------
        IndexError
            At the end of the record.
        """
        entry = self.next_entry()
        if entry is None:
            raise IndexError("the replay is at the end of the record")
        self._next += 1
        return entry

    def mark_ended(self) -> None:
        """Note that the end of the record was reported (until the next seek)."""
        self.ended = True

    def apply(self, command: ReplayCommand, now_s: float) -> None:
        """Carry out a command at wall time ``now_s``: seek, then speed, then pause."""
        if command.seek_s is not None:
            self._seek(command.seek_s, now_s)
        if command.speed is not None:
            self._reanchor(now_s)
            self.speed = command.speed
        if command.pause is not None and command.pause != self.paused:
            self._reanchor(now_s)
            self.paused = command.pause

    def state(self, now_s: float) -> dict[str, Any]:
        """The ``replay_state`` message: the clock, the speed, whether paused."""
        return {
            "kind": "replay_state",
            "t_s": self.clock_s(now_s),
            "speed": self.speed,
            "paused": self.paused,
        }


async def _answer(websocket: WebSocket, replay: Replay, message: Message) -> None:
    """Carry out one message the client sent, and answer it."""
    text = message.get("text")
    if text is None:
        reply: dict[str, Any] = {
            "kind": "error",
            "error": "commands are JSON text messages, not binary ones",
        }
    else:
        try:
            command = parse_command(text)
        except InputError as exc:
            reply = {"kind": "error", "error": str(exc)}
        else:
            now = time.monotonic()
            replay.apply(command, now)
            reply = replay.state(now)
    await websocket.send_text(json.dumps(reply))


async def serve_replay(
    websocket: WebSocket, index: RecordIndex, *, from_s: float, speed: float
) -> None:
    """Replay a record on an accepted WebSocket until the client closes it.

    Parameters
    ----------
    websocket : WebSocket
        The accepted socket.
    index : RecordIndex
        The record.
    from_s : float
        Where to start, flight seconds.
    speed : float
        Flight seconds per wall second, 1 to 100.
    """
    replay = Replay(index.entries, from_s=from_s, speed=speed, now_s=time.monotonic())
    # Bounded: a client that floods commands is read no faster than they are answered.
    inbox: asyncio.Queue[Message | None] = asyncio.Queue(maxsize=_INBOX_COMMANDS)

    async def receive() -> None:
        try:
            while True:
                message = await websocket.receive()
                if message["type"] == "websocket.disconnect":
                    return
                await inbox.put(message)
        finally:
            # The client has gone (or the replay ended); a full inbox is drained by the
            # replay, whose next answer then meets the closed socket.
            with contextlib.suppress(asyncio.QueueFull):
                inbox.put_nowait(None)

    receiver = asyncio.create_task(receive())
    try:
        while True:
            while not inbox.empty():  # commands first, however fast the messages go
                item = inbox.get_nowait()
                if item is None:
                    return
                await _answer(websocket, replay, item)
            if replay.next_entry() is None and not replay.ended:
                await websocket.send_text(END_OF_RECORD)
                replay.mark_ended()
                continue
            wait = replay.wait_s(time.monotonic())
            if wait is not None and wait <= 0.0:
                await websocket.send_text(replay.pop().json)
                continue
            try:
                item = await asyncio.wait_for(inbox.get(), timeout=wait)
            except TimeoutError:
                continue  # the next message is due
            if item is None:
                return
            await _answer(websocket, replay, item)
    except WebSocketDisconnect:
        return
    finally:
        receiver.cancel()
        await asyncio.gather(receiver, return_exceptions=True)
