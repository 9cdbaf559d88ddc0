"""The ground's end of the gondola link (the protocol: :mod:`ilp.messages.stream`), in asyncio.

:func:`connect` opens a connection to a gondola and greets it with the link's token;
:class:`GondolaConnection` then yields each telemetry message as its JSON line and sends
commands. The shell uses it for every flight it watches: the simulator's ``ilp fly
--serve``, a gondola stand-in, or (issue 18) the real gondola.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator

from ilp.errors import InputError
from ilp.messages import Command, Message, MessageError, decode, encode
from ilp.messages.stream import LINE_LIMIT_BYTES, Hello, frame_line, read_greeting

__all__ = ["CONNECT_TIMEOUT_S", "GondolaConnection", "connect"]

CONNECT_TIMEOUT_S = 10.0
"""The longest wait for a gondola to accept the connection and greet back."""


class GondolaConnection:
    """An open connection to a gondola, after the greetings."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._reader = reader
        self._writer = writer
        self._send_lock = asyncio.Lock()
        #: The refusals the gondola sent on this connection, newest last.
        self.refusals: list[str] = []

    async def messages(self) -> AsyncIterator[tuple[Message, bytes]]:
        """Each telemetry message and its line (the JSON as the gondola encoded it), until
        the gondola closes the connection.

        Raises
        ------
        MessageError
            If a line is no message (a damaged link: the connection is closed).
        """
        while True:
            try:
                line = await self._reader.readuntil(b"\n")
            except asyncio.IncompleteReadError:
                return
            except asyncio.LimitOverrunError:
                raise MessageError(
                    f"the gondola sent a line longer than {LINE_LIMIT_BYTES} bytes"
                ) from None
            except ConnectionError:
                return
            text = line.rstrip(b"\n")
            if text.startswith(b'{"refused"'):
                with contextlib.suppress(ValueError, TypeError, KeyError):
                    self.refusals.append(str(json.loads(text)["refused"]))
                continue
            yield decode(text), text

    async def send(self, command: Command) -> None:
        """Send a command (its ack comes among the messages).

        Raises
        ------
        ConnectionError
            If the connection is closed.
        """
        async with self._send_lock:
            self._writer.write(encode(command) + b"\n")
            await self._writer.drain()

    async def close(self) -> None:
        """Close the connection."""
        self._writer.close()
        with contextlib.suppress(OSError, ConnectionError):
            await self._writer.wait_closed()


async def connect(host: str, port: int, token: str) -> GondolaConnection:
    """Connect to a gondola and greet it.

    Raises
    ------
    InputError
        If it cannot be reached within :data:`CONNECT_TIMEOUT_S`, refuses the greeting (a
        wrong token, another protocol version: its reason), or answers with no greeting.
    """
    try:
        hello = Hello(role="ground", token=token)
    except ValueError:
        raise InputError(
            "token: the gondola link's token is 16 to 128 characters of A-Z, a-z, 0-9, '_' and '-'"
        ) from None
    where = f"{host}:{port}"
    try:
        reader, writer = await asyncio.wait_for(
            asyncio.open_connection(host, port, limit=LINE_LIMIT_BYTES), CONNECT_TIMEOUT_S
        )
    except (OSError, TimeoutError) as exc:
        reason = "no answer" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
        raise InputError(f"cannot connect to the gondola at {where}: {reason}") from None
    try:
        writer.write(frame_line(hello))
        await writer.drain()
        line = await asyncio.wait_for(reader.readuntil(b"\n"), CONNECT_TIMEOUT_S)
        read_greeting(line, expect="gondola")
    except MessageError as exc:
        writer.close()
        raise InputError(f"the gondola at {where}: {exc}") from None
    except (OSError, TimeoutError, asyncio.IncompleteReadError, asyncio.LimitOverrunError):
        writer.close()
        raise InputError(f"the gondola at {where} did not greet back") from None
    return GondolaConnection(reader, writer)
