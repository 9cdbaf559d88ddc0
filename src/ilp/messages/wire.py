"""The messages on the wire: the unions of every kind, JSON encoding and decoding, and the
publisher interface.

:func:`encode` writes a message as compact UTF-8 JSON (bytes as standard base64, times as ISO
8601 UTC); :func:`decode` reads it back, refusing anything that is not a message of this
version with a :class:`~ilp.messages.base.MessageError` whose one-line text names the kind,
the field and what is wrong::

    pose_fused: covariance: not positive semi-definite: smallest eigenvalue -4
    frame_acquired: t_s: Input should be a valid number (got 'soon')
    kind: unknown message kind 'selfie' (known: absolute_fix, ack, ...)

A :class:`Publisher` is anything with ``publish(message)``: the flight publishes each message
as it goes to one (the flight record, the shell's live feed, or both through
:class:`Broadcast`).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from typing import Annotated, Any, Protocol, runtime_checkable

from pydantic import Field, ValidationError
from pydantic_core import ErrorDetails

from ilp.errors import InputError
from ilp.messages.base import MESSAGES_VERSION, Envelope, MessageError
from ilp.messages.commands import (
    CameraModelUplink,
    CommsWindowsUplink,
    PauseCommand,
    RouteUplink,
    StartCommand,
    StopCommand,
    TerrainReferenceUplink,
    TrajectoryForecastUplink,
)
from ilp.messages.telemetry import (
    AbsoluteFixAttempt,
    Ack,
    DemTileUpdated,
    Fault,
    FrameAcquired,
    PassEnded,
    PassStarted,
    PoseFused,
    PoseRelative,
    ProductReceived,
    RichnessAssessed,
    StoreOccupancy,
    TimeBudget,
)
from ilp.messages.truth import TruthPose

__all__ = [
    "COMMAND_KINDS",
    "MAX_MESSAGE_BYTES",
    "MESSAGE_TYPES",
    "SIMULATOR_KINDS",
    "TELEMETRY_KINDS",
    "Broadcast",
    "Command",
    "Feed",
    "Message",
    "Publisher",
    "Telemetry",
    "decode",
    "encode",
    "message_json_schema",
    "validation_problems",
]

Telemetry = Annotated[
    FrameAcquired
    | PoseRelative
    | PoseFused
    | AbsoluteFixAttempt
    | DemTileUpdated
    | RichnessAssessed
    | TimeBudget
    | StoreOccupancy
    | PassStarted
    | PassEnded
    | ProductReceived
    | Fault
    | Ack,
    Field(discriminator="kind"),
]
"""Every telemetry message (gondola and ground receiver to the ground's displays)."""

Command = Annotated[
    StartCommand
    | PauseCommand
    | StopCommand
    | CameraModelUplink
    | TerrainReferenceUplink
    | CommsWindowsUplink
    | RouteUplink
    | TrajectoryForecastUplink,
    Field(discriminator="kind"),
]
"""Every command and uplink (ground to gondola)."""

Message = Annotated[
    FrameAcquired
    | PoseRelative
    | PoseFused
    | AbsoluteFixAttempt
    | DemTileUpdated
    | RichnessAssessed
    | TimeBudget
    | StoreOccupancy
    | PassStarted
    | PassEnded
    | ProductReceived
    | Fault
    | Ack
    | StartCommand
    | PauseCommand
    | StopCommand
    | CameraModelUplink
    | TerrainReferenceUplink
    | CommsWindowsUplink
    | RouteUplink
    | TrajectoryForecastUplink
    | TruthPose,
    Field(discriminator="kind"),
]
"""Every message: telemetry, commands and the simulator's truth."""


def _kinds(*models: type[Envelope]) -> dict[str, type[Envelope]]:
    return {m.model_fields["kind"].default: m for m in models}


_TELEMETRY = _kinds(
    FrameAcquired,
    PoseRelative,
    PoseFused,
    AbsoluteFixAttempt,
    DemTileUpdated,
    RichnessAssessed,
    TimeBudget,
    StoreOccupancy,
    PassStarted,
    PassEnded,
    ProductReceived,
    Fault,
    Ack,
)
_COMMANDS = _kinds(
    StartCommand,
    PauseCommand,
    StopCommand,
    CameraModelUplink,
    TerrainReferenceUplink,
    CommsWindowsUplink,
    RouteUplink,
    TrajectoryForecastUplink,
)
_SIMULATOR = _kinds(TruthPose)

TELEMETRY_KINDS: frozenset[str] = frozenset(_TELEMETRY)
"""The kinds of telemetry."""
COMMAND_KINDS: frozenset[str] = frozenset(_COMMANDS)
"""The kinds of command."""
SIMULATOR_KINDS: frozenset[str] = frozenset(_SIMULATOR)
"""The simulator's kinds (truth: never from a gondola)."""
MESSAGE_TYPES: Mapping[str, type[Envelope]] = {**_TELEMETRY, **_COMMANDS, **_SIMULATOR}
"""Each kind's model."""

MAX_MESSAGE_BYTES = 16 << 20
"""The largest encoded message :func:`decode` reads."""

#: Longest input quoted in an error.
_QUOTE_CHARS = 40
#: A model check's message that names its field first.
_NAMED = re.compile(r"^([a-z_][a-z0-9_]*): (.+)$", re.DOTALL)


def encode(message: Message) -> bytes:
    """A message as compact UTF-8 JSON.

    Raises
    ------
    MessageError
        If ``message`` is not one of the message models.
    """
    model = MESSAGE_TYPES.get(getattr(message, "kind", None) or "")
    if model is None or type(message) is not model:
        raise MessageError(f"not an ILP message: {type(message).__name__}")
    return message.model_dump_json().encode("utf-8")


def decode(data: bytes | bytearray | memoryview | str) -> Message:
    """Read a message from its JSON encoding (:func:`encode`'s).

    Validation is strict (no coercion of a string to a number, a number to a string, or a
    float to an integer).

    Raises
    ------
    MessageError
        If the data is not JSON, not an object, larger than :data:`MAX_MESSAGE_BYTES`, of
        an unknown kind or another version, or a field is missing, unknown or invalid. The
        text is one line naming the kind, the field and what is wrong.
    """
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    if len(raw) > MAX_MESSAGE_BYTES:
        raise MessageError(f"message of {len(raw)} bytes, more than {MAX_MESSAGE_BYTES}")
    try:
        obj = json.loads(raw)
    except UnicodeDecodeError as exc:
        raise MessageError(f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise MessageError(f"not JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    if not isinstance(obj, dict):
        raise MessageError(f"expected a JSON object, got {type(obj).__name__}")
    kind = obj.get("kind")
    if "kind" not in obj:
        raise MessageError("kind: required field is missing")
    if not isinstance(kind, str):
        raise MessageError(f"kind: expected a string, got {_quote(kind)}")
    model = MESSAGE_TYPES.get(kind)
    if model is None:
        known = ", ".join(sorted(MESSAGE_TYPES))
        raise MessageError(f"kind: unknown message kind {_quote(kind)} (known: {known})")
    if "version" not in obj:
        raise MessageError(f"{kind}: version: required field is missing")
    version = obj["version"]
    if isinstance(version, bool) or version != MESSAGES_VERSION:
        raise MessageError(
            f"{kind}: version: message version {_quote(version)} is not {MESSAGES_VERSION}, "
            "the version this software speaks"
        )
    try:
        message: Message = model.model_validate_json(raw, strict=True)  # type: ignore[assignment]
    except ValidationError as exc:
        raise MessageError(f"{kind}: {_problems(exc)}") from None
    return message


def message_json_schema(kind: str) -> dict[str, Any]:
    """The JSON schema of a kind's encoding (what :func:`encode` writes).

    Raises
    ------
    MessageError
        If the kind is unknown.
    """
    model = MESSAGE_TYPES.get(kind)
    if model is None:
        raise MessageError(f"kind: unknown message kind {_quote(kind)}")
    schema = model.model_json_schema(mode="serialization")
    schema["$comment"] = f"ILP message {kind!r}, version {MESSAGES_VERSION}"
    return schema


def _quote(value: object) -> str:
    text = repr(value)
    return text if len(text) <= _QUOTE_CHARS else text[: _QUOTE_CHARS - 3] + "..."


def validation_problems(exc: ValidationError) -> str:
    """A pydantic validation error as :func:`decode` words it: ``field.path: what is wrong
    (got value)``, the problems joined by ``;`` on one line (for other boundaries that check
    the message models, such as the shell's)."""
    return _problems(exc)


def _problems(exc: ValidationError) -> str:
    """A validation error as ``field.path: what is wrong (got value)``, problems joined by
    ``;`` on one line."""
    errors = exc.errors()
    # A tuple whose item failed also reports itself too short: the item's error says it all.
    failed = [e["loc"] for e in errors if e["type"] != "too_short"]
    kept = [
        e
        for e in errors
        if e["type"] != "too_short"
        or not any(loc[: len(e["loc"])] == e["loc"] and loc != e["loc"] for loc in failed)
    ]
    return "; ".join(_problem(e) for e in kept)


def _problem(err: ErrorDetails) -> str:
    """One pydantic error as ``field.path: what is wrong (got value)``."""
    loc = [str(p) for p in err["loc"]]
    kind = err["type"]
    if kind == "missing":
        what = "required field is missing"
    elif kind == "extra_forbidden":
        what = "unknown field"
    else:
        what = err["msg"].removeprefix("Value error, ")
        # The models' own checks name the field they concern first ("reason: ...").
        named = _NAMED.match(what) if kind == "value_error" else None
        if named is not None:
            loc.append(named[1])
            what = named[2]
        given = err.get("input")
        if not isinstance(given, dict | list):
            what = f"{what} (got {_quote(given)})"
    text = f"{'.'.join(loc)}: {what}" if loc else what
    return " ".join(text.split())  # one line


@runtime_checkable
class Publisher(Protocol):
    """Anything messages are published to (the flight record, a live feed)."""

    def publish(self, message: Message) -> None:
        """Take one message."""


class Broadcast:
    """Publishes each message to several publishers, in the order given.

    Parameters
    ----------
    *publishers : Publisher
        Where each message goes.

    Raises
    ------
    InputError
        If one of them has no ``publish`` method.
    """

    def __init__(self, *publishers: Publisher) -> None:
        for p in publishers:
            if not isinstance(p, Publisher):
                raise InputError(f"not a publisher (no publish method): {type(p).__name__}")
        self.publishers = tuple(publishers)

    def publish(self, message: Message) -> None:
        """Publish ``message`` to each publisher in turn."""
        for p in self.publishers:
            p.publish(message)


class Feed:
    """One sender's messages, numbered in the order they are published.

    The gondola numbers its messages from 0 whatever builds them (the frame loop, the
    downlink's passes); a builder takes :attr:`seq`, the next number, and :meth:`publish`
    moves it on past what was built. The ground's receiver and the simulator are other
    senders, with feeds of their own.

    Parameters
    ----------
    publisher : Publisher
        Where the messages go (the flight record, a live feed, both through
        :class:`Broadcast`).
    """

    def __init__(self, publisher: Publisher) -> None:
        self.publisher = publisher
        #: The number the next message takes.
        self.seq = 0

    def publish(self, messages: Message | Sequence[Message]) -> None:
        """Publish a message, or several in order, numbered from :attr:`seq`.

        Raises
        ------
        InputError
            If a message is not numbered :attr:`seq` on (it was built for another place in
            the feed).
        """
        batch = list(messages) if isinstance(messages, Sequence) else [messages]
        for message in batch:
            if message.seq != self.seq:
                raise InputError(
                    f"{message.kind} numbered {message.seq}, not {self.seq} in its feed"
                )
            self.publisher.publish(message)
            self.seq += 1
