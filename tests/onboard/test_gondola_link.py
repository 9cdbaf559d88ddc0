"""The gondola's commands (FlightControl) and its network link (GondolaLink) over real sockets
on 127.0.0.1."""

from __future__ import annotations

import json
import socket
import threading
import time
from typing import Any

import pytest

from ilp.errors import InputError
from ilp.messages import (
    Ack,
    Fault,
    Feed,
    Message,
    PauseCommand,
    StartCommand,
    StopCommand,
    TrajectoryForecastUplink,
    decode,
    encode,
)
from ilp.messages.stream import LINE_LIMIT_BYTES, LineBuffer, parse_address
from ilp.onboard.control import FlightControl
from ilp.onboard.gondola_link import GondolaLink

TOKEN = "link-token_0123456789"


class Collect:
    def __init__(self) -> None:
        self.messages: list[Message] = []

    def publish(self, message: Message) -> None:
        self.messages.append(message)


def acks(c: Collect) -> list[Ack]:
    return [m for m in c.messages if isinstance(m, Ack)]


def test_checkpoint_acks_in_order_and_a_used_id_is_refused() -> None:
    control = FlightControl()
    out = Collect()
    feed = Feed(out)
    control.submit(PauseCommand(seq=0, t_s=0.0, command_id=1))
    control.submit(StartCommand(seq=1, t_s=0.0, command_id=2))
    control.submit(StartCommand(seq=2, t_s=0.0, command_id=2))
    assert control.checkpoint(feed, 5.0) is True
    got = acks(out)
    assert [(a.command_id, a.command_kind, a.accepted) for a in got] == [
        (1, "pause", True),
        (2, "start", True),
        (2, "start", False),
    ]
    assert got[2].reason == "command id 2 was used already"
    assert [a.seq for a in got] == [0, 1, 2] and all(a.t_s == 5.0 for a in got)
    assert control.state == "running"


def test_pause_holds_until_start_and_stop_ends() -> None:
    control = FlightControl(hold=True)
    out = Collect()
    feed = Feed(out)
    returned: list[bool] = []
    loop = threading.Thread(target=lambda: returned.append(control.checkpoint(feed, 0.0)))
    loop.start()
    time.sleep(0.3)
    assert loop.is_alive() and control.state == "holding"  # held for its first start
    control.submit(StartCommand(seq=0, t_s=0.0, command_id=7))
    loop.join(5.0)
    assert returned == [True]
    control.submit(StopCommand(seq=1, t_s=0.0, command_id=8))
    assert control.checkpoint(feed, 1.0) is False
    assert control.state == "stopped"
    control.end(feed, 1.0)
    control.submit(StartCommand(seq=2, t_s=0.0, command_id=9))
    control.flush(feed, 2.0)
    last = acks(out)[-1]
    assert (last.command_id, last.accepted, last.reason) == (9, False, "the frame loop has ended")


def test_uplinks_go_to_apply_and_its_refusal_is_the_acks_reason() -> None:
    control = FlightControl()
    out = Collect()
    seen: list[Any] = []

    def apply(command: Any) -> str | None:
        seen.append(command)
        return None if command.nominal_speed_mps < 50 else "too fast for this gondola"

    control.submit(TrajectoryForecastUplink(seq=0, t_s=0.0, command_id=1, nominal_speed_mps=5.0))
    control.submit(TrajectoryForecastUplink(seq=0, t_s=0.0, command_id=2, nominal_speed_mps=90))
    control.checkpoint(Feed(out), 0.0, apply)
    assert [c.command_id for c in seen] == [1, 2]
    assert [(a.accepted, a.reason) for a in acks(out)] == [
        (True, None),
        (False, "too fast for this gondola"),
    ]
    # Without an apply, an uplink is refused, naming it.
    control.submit(TrajectoryForecastUplink(seq=0, t_s=0.0, command_id=3, nominal_speed_mps=5))
    control.checkpoint(Feed(out := Collect()), 0.0)
    assert acks(out)[0].reason == "this gondola takes no trajectory_forecast uplink"


# ---- the link over sockets ----------------------------------------------------------------


class Ground:
    """A ground's end written with plain sockets (not the shell's client)."""

    def __init__(self, address: tuple[str, int], token: str | None = TOKEN) -> None:
        self.sock = socket.create_connection(address, timeout=10)
        self.lines = LineBuffer()
        self.pending: list[bytes] = []
        hello: dict[str, Any] = {"hello": "ilp", "role": "ground", "version": 1}
        if token is not None:
            hello["token"] = token
        self.sock.sendall(json.dumps(hello).encode() + b"\n")

    def line(self) -> bytes:
        while not self.pending:
            data = self.sock.recv(65536)
            if not data:
                raise EOFError
            self.pending += self.lines.feed(data)
        return self.pending.pop(0)

    def send(self, message: Message) -> None:
        self.sock.sendall(encode(message) + b"\n")

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def link() -> Any:
    """A link, its control, and a maker of grounds connected to it (closed at the end)."""
    control = FlightControl()
    grounds: list[Ground] = []

    def connect(token: str | None = TOKEN) -> Ground:
        grounds.append(Ground(gl.address, token))
        return grounds[-1]

    with GondolaLink("127.0.0.1", 0, TOKEN, control) as gl:
        yield gl, control, connect
    for g in grounds:
        g.close()


def fault(seq: int) -> Fault:
    return Fault(seq=seq, t_s=float(seq), code="test", severity="info", message=f"m{seq}")


def test_a_ground_gets_the_backlog_then_live_messages_and_its_commands_reach_the_control(
    link: Any,
) -> None:
    gl, control, connect = link
    gl.publish(fault(0))
    gl.publish(fault(1))
    ground = connect()
    assert json.loads(ground.line()) == {"hello": "ilp", "role": "gondola", "version": 1}
    assert [decode(ground.line()).seq for _ in range(2)] == [0, 1]
    gl.publish(fault(2))
    assert decode(ground.line()).seq == 2
    ground.send(PauseCommand(seq=0, t_s=0.0, command_id=41))
    ground.send(StartCommand(seq=1, t_s=0.0, command_id=42))
    deadline = time.monotonic() + 5
    while control.waiting < 2 and time.monotonic() < deadline:  # they cross threads
        time.sleep(0.02)
    out = Collect()
    assert control.checkpoint(Feed(out), 0.0) is True  # paused, then started again
    assert [(a.command_id, a.accepted) for a in acks(out)] == [(41, True), (42, True)]


def test_wrong_or_missing_token_is_refused_and_gets_nothing(link: Any) -> None:
    gl, _, connect = link
    gl.publish(fault(0))
    for token in ("wrong-token_0123456789", None):
        ground = connect(token)
        answer = json.loads(ground.line())
        assert answer == {"refused": "wrong token"}
        with pytest.raises(EOFError):
            ground.line()


def test_a_line_that_is_no_command_is_refused_on_that_connection_only(link: Any) -> None:
    _, control, connect = link
    ground = connect()
    ground.line()  # the greeting
    ground.sock.sendall(b'{"kind": "start", "version": 1}\n')
    refused = json.loads(ground.line())["refused"]
    assert "seq" in refused and "command_id" in refused
    ground.send(fault(0))
    assert json.loads(ground.line()) == {"refused": "a fault message is no command: dropped"}
    assert control.state == "running"


def test_a_line_longer_than_the_limit_is_an_error() -> None:
    buffer = LineBuffer()
    assert buffer.feed(b"a\nb") == [b"a"]
    with pytest.raises(InputError, match="longer than"):
        buffer.feed(b"x" * LINE_LIMIT_BYTES)


def test_bad_token_and_address_are_named() -> None:
    with pytest.raises(InputError, match="token must be 16 to 128"):
        GondolaLink("127.0.0.1", 0, "short", FlightControl())
    assert parse_address("[::1]:80") == ("::1", 80)
    for bad in ("localhost", "h:99999", "a b:1", ""):
        with pytest.raises(InputError, match="address"):
            parse_address(bad)
