"""The messages over a network connection: the gondola link's framing and its greeting.

A gondola (the simulator's, or a real one) listens on a TCP address; the ground connects.
On the connection each message is one line: the JSON :func:`~ilp.messages.encode` writes
(it holds no newline), then ``\\n``. The ground speaks first, with its greeting
(:class:`Hello`, ``role="ground"``, holding the link's access token); the gondola answers
with its own (``role="gondola"``, no token) or, for a wrong token or another protocol
version, with a :class:`Refusal` line, and closes. After the greetings the gondola sends its
telemetry (everything since the flight began, then each message as it is published) and the
ground sends commands, which the gondola answers with ``ack`` telemetry.

The token is compared in constant time (:func:`token_matches`). The link carries no
encryption: it is for a laboratory network or a tunnel (docs/messages.md).
"""

from __future__ import annotations

import hmac
import json
import re
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ilp.errors import InputError
from ilp.messages.base import MESSAGES_VERSION, MessageError
from ilp.messages.wire import MAX_MESSAGE_BYTES, Message, encode

__all__ = [
    "LINE_LIMIT_BYTES",
    "Hello",
    "LineBuffer",
    "Refusal",
    "frame_line",
    "parse_address",
    "read_greeting",
    "token_matches",
]

LINE_LIMIT_BYTES = MAX_MESSAGE_BYTES + 1
"""The longest line either end reads (a message and its newline)."""

#: A link token: what ``secrets.token_urlsafe`` makes, 16 to 128 characters.
_TOKEN = r"^[A-Za-z0-9_-]{16,128}$"


class Hello(BaseModel):
    """A greeting: who speaks, the protocol version, and (from the ground) the token."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    hello: Literal["ilp"] = "ilp"
    role: Literal["ground", "gondola"]
    version: int = MESSAGES_VERSION
    token: Annotated[str, Field(pattern=_TOKEN)] | None = None


class Refusal(BaseModel):
    """The gondola's answer to a greeting it refuses: why, in one line."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    refused: Annotated[str, Field(min_length=1, max_length=500)]


def frame_line(message: Message | Hello | Refusal) -> bytes:
    """A message, a greeting or a refusal as its line on the connection."""
    if isinstance(message, Hello | Refusal):
        return message.model_dump_json(exclude_none=True).encode("utf-8") + b"\n"
    return encode(message) + b"\n"


def read_greeting(line: bytes, expect: Literal["ground", "gondola"]) -> Hello:
    """The greeting a line holds.

    Raises
    ------
    MessageError
        If the line is a refusal (its reason), is no greeting, is another role's or another
        protocol version's.
    """
    text = line.rstrip(b"\n")
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise MessageError("the link's greeting is not JSON") from None
    if isinstance(data, dict) and "refused" in data:
        try:
            reason = Refusal.model_validate(data).refused
        except ValidationError:
            reason = "(no reason it could read)"
        raise MessageError(f"the gondola refused the connection: {reason}")
    try:
        hello = Hello.model_validate(data)
    except ValidationError as exc:
        fields = ", ".join(".".join(str(p) for p in e["loc"]) or "(top)" for e in exc.errors())
        raise MessageError(f"the link's greeting is malformed ({fields})") from None
    if hello.version != MESSAGES_VERSION:
        raise MessageError(
            f"the other end speaks messages version {hello.version}, this one {MESSAGES_VERSION}"
        )
    if hello.role != expect:
        raise MessageError(f"the greeting is a {hello.role}'s, expected the {expect}'s")
    return hello


def token_matches(given: str | None, expected: str) -> bool:
    """Whether a greeting's token is the link's, compared in constant time."""
    if given is None:
        return False
    return hmac.compare_digest(given.encode("utf-8"), expected.encode("utf-8"))


class LineBuffer:
    """Lines out of a byte stream read in pieces (a socket's ``recv``).

    Raises
    ------
    MessageError
        From :meth:`feed`, when a line grows past :data:`LINE_LIMIT_BYTES` before its newline.
    """

    def __init__(self) -> None:
        self._pending = bytearray()

    def feed(self, data: bytes) -> list[bytes]:
        """The whole lines ``data`` completes (without their newline)."""
        self._pending += data
        lines = []
        while (end := self._pending.find(b"\n")) >= 0:
            lines.append(bytes(self._pending[:end]))
            del self._pending[: end + 1]
        if len(self._pending) > LINE_LIMIT_BYTES:
            raise MessageError(f"a line of the link is longer than {LINE_LIMIT_BYTES} bytes")
        return lines


_ADDRESS = re.compile(
    r"^(?:\[(?P<v6>[0-9A-Fa-f:.]+)\]|(?P<host>[A-Za-z0-9.-]{1,253})):(?P<port>[0-9]{1,5})$"
)


def parse_address(text: str) -> tuple[str, int]:
    """``host:port`` (or ``[v6]:port``) as a host and a port number.

    Raises
    ------
    InputError
        If it is not one, or the port is not in [0, 65535].

    Examples
    --------
    >>> parse_address("127.0.0.1:8766")
    ('127.0.0.1', 8766)
    """
    m = _ADDRESS.match(text.strip())
    if m is None:
        shown = text if len(text) <= 80 else text[:77] + "..."
        raise InputError(f"address {shown!r}: expected host:port, e.g. 127.0.0.1:8766")
    port = int(m["port"])
    if port > 65535:
        raise InputError(f"address {text!r}: port {port} is not in [0, 65535]")
    return (m["v6"] or m["host"]), port
