"""The gondola's end of the network link to the ground (the protocol: :mod:`ilp.messages.stream`).

:class:`GondolaLink` listens on a TCP address and is a :class:`~ilp.messages.Publisher`:
each message the gondola publishes goes to every ground connected, and a ground that
connects later first gets every message since the flight began. Commands from a ground go
to the flight's :class:`~ilp.onboard.control.FlightControl`, which the frame loop answers
with ``ack`` telemetry. A line from a ground that is no command (malformed, another kind) is
answered on that connection alone with a ``{"refused": ...}`` line naming it, and dropped.

Each ground has a thread that reads and one that writes, so a slow ground never holds the
frame loop: its outgoing lines queue, and one that falls more than
:data:`SEND_QUEUE_MAX_BYTES` behind is disconnected (it may connect again and get it all).
Threads and blocking sockets, not asyncio: the frame loop that publishes is synchronous.
"""

from __future__ import annotations

import logging
import queue
import socket
import threading

from ilp.errors import InputError
from ilp.messages import COMMAND_KINDS, Message, MessageError, decode
from ilp.messages.stream import (
    Hello,
    LineBuffer,
    Refusal,
    frame_line,
    read_greeting,
    token_matches,
)
from ilp.onboard.control import FlightControl

__all__ = ["GREETING_TIMEOUT_S", "SEND_QUEUE_MAX_BYTES", "GondolaLink"]

_log = logging.getLogger(__name__)

GREETING_TIMEOUT_S = 10.0
"""A ground that has not greeted within this is disconnected."""
SEND_QUEUE_MAX_BYTES = 256 << 20
"""A ground further behind than this is disconnected."""
#: Grounds connected at once, at most.
_CLIENTS_MAX = 32


class _Ground:
    """One connected ground: its socket, its outgoing queue and the thread that sends it."""

    def __init__(self, sock: socket.socket, peer: str) -> None:
        self.sock = sock
        self.peer = peer
        self._out: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self._queued = 0
        self._lock = threading.Lock()
        self.closed = threading.Event()
        self._sender = threading.Thread(target=self._send_loop, name=f"link-send {peer}")
        self._sender.daemon = True

    def start_sending(self) -> None:
        self._sender.start()

    def send(self, line: bytes) -> bool:
        """Queue a line; False (and the connection closed) when too far behind."""
        with self._lock:
            if self.closed.is_set():
                return False
            if self._queued + len(line) > SEND_QUEUE_MAX_BYTES:
                _log.warning("ground %s is too far behind: disconnected", self.peer)
                self.close()
                return False
            self._queued += len(line)
        self._out.put(line)
        return True

    def _send_loop(self) -> None:
        try:
            while (line := self._out.get()) is not None:
                with self._lock:
                    self._queued -= len(line)
                self.sock.sendall(line)
        except OSError:
            pass
        finally:
            self.close()

    def close(self) -> None:
        if self.closed.is_set():
            return
        self.closed.set()
        self._out.put(None)
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()


class GondolaLink:
    """A TCP server speaking the messages to grounds.

    Parameters
    ----------
    host : str
        Address to listen on (``127.0.0.1``: this machine only).
    port : int
        Port (0: a free one; :attr:`address` says which).
    token : str
        The access token a ground's greeting must hold (16 to 128 URL-safe characters).
    control : FlightControl
        Where the grounds' commands go.

    Raises
    ------
    InputError
        If the token is not a valid one, or the address cannot be listened on.
    """

    def __init__(self, host: str, port: int, token: str, control: FlightControl) -> None:
        try:
            Hello(role="ground", token=token)
        except ValueError:
            raise InputError(
                "the gondola link's token must be 16 to 128 characters of A-Z, a-z, 0-9, '_' "
                "and '-'"
            ) from None
        self._token = token
        self._control = control
        try:
            self._server = socket.create_server((host, port), backlog=_CLIENTS_MAX)
        except OSError as exc:
            raise InputError(f"the gondola link cannot listen on {host}:{port}: {exc}") from None
        self._lock = threading.Lock()
        self._backlog: list[bytes] = []
        self._grounds: list[_Ground] = []
        self._closing = False
        self._acceptor = threading.Thread(target=self._accept_loop, name="link-accept")
        self._acceptor.daemon = True
        self._acceptor.start()

    @property
    def address(self) -> tuple[str, int]:
        """The host and port it listens on."""
        host, port = self._server.getsockname()[:2]
        return str(host), int(port)

    @property
    def grounds(self) -> int:
        """Grounds connected now."""
        with self._lock:
            return sum(not g.closed.is_set() for g in self._grounds)

    def publish(self, message: Message) -> None:
        """Send a message to every ground (and keep it for those that connect later)."""
        line = frame_line(message)
        with self._lock:
            self._backlog.append(line)
            self._grounds = [g for g in self._grounds if g.send(line)]

    def close(self) -> None:
        """Stop listening and close every connection (what was queued is dropped)."""
        with self._lock:
            self._closing = True
            grounds, self._grounds = self._grounds, []
        try:
            self._server.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._server.close()
        for g in grounds:
            g.close()
        self._acceptor.join(timeout=5.0)

    def __enter__(self) -> GondolaLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _accept_loop(self) -> None:
        while True:
            try:
                sock, addr = self._server.accept()
            except OSError:
                return  # closed
            peer = f"{addr[0]}:{addr[1]}"
            with self._lock:
                full = self._closing or self.grounds_locked() >= _CLIENTS_MAX
            if full:
                sock.close()
                continue
            reader = threading.Thread(
                target=self._serve, args=(sock, peer), name=f"link-read {peer}"
            )
            reader.daemon = True
            reader.start()

    def grounds_locked(self) -> int:
        return sum(not g.closed.is_set() for g in self._grounds)

    def _serve(self, sock: socket.socket, peer: str) -> None:
        """One ground's connection: its greeting, then its commands."""
        buffer = LineBuffer()
        ground = _Ground(sock, peer)
        try:
            sock.settimeout(GREETING_TIMEOUT_S)
            lines: list[bytes] = []
            while not lines:
                data = sock.recv(65536)
                if not data:
                    ground.close()
                    return
                lines = buffer.feed(data)
            try:
                hello = read_greeting(lines[0], expect="ground")
            except MessageError as exc:
                sock.sendall(frame_line(Refusal(refused=str(exc))))
                ground.close()
                return
            if not token_matches(hello.token, self._token):
                _log.warning("ground %s: wrong token: refused", peer)
                sock.sendall(frame_line(Refusal(refused="wrong token")))
                ground.close()
                return
            sock.settimeout(None)
            sock.sendall(frame_line(Hello(role="gondola")))
            with self._lock:
                for line in self._backlog:
                    ground.send(line)
                self._grounds.append(ground)
            ground.start_sending()
            _log.info("ground %s connected", peer)
            for line in lines[1:]:
                self._command(ground, line)
            while True:
                data = sock.recv(65536)
                if not data:
                    break
                for line in buffer.feed(data):
                    self._command(ground, line)
        except (OSError, MessageError) as exc:
            _log.info("ground %s: connection ended: %s", peer, exc)
        finally:
            ground.close()

    def _command(self, ground: _Ground, line: bytes) -> None:
        """A line from a ground after its greeting: a command to queue, or refused."""
        try:
            message = decode(line)
        except MessageError as exc:
            ground.send(frame_line(Refusal(refused=str(exc)[:500])))
            return
        if message.kind not in COMMAND_KINDS:
            ground.send(
                frame_line(Refusal(refused=f"a {message.kind} message is no command: dropped"))
            )
            return
        self._control.submit(message)  # type: ignore[arg-type]
