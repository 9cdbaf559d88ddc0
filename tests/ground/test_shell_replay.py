"""The replay's state without a socket (ilp.ground.shell.replay): its clock, pacing, seek,
pause and speed, and the commands a client may send."""

from __future__ import annotations

import doctest

import pytest

import ilp.ground.shell.replay as replay_module
from ilp.errors import InputError
from ilp.ground.shell.replay import Replay, ReplayCommand, parse_command
from ilp.ground.shell.runs import RecordEntry


def _entries(*times: float) -> list[RecordEntry]:
    return [RecordEntry(t, "fault", None, f'{{"i": {i}}}') for i, t in enumerate(times)]


def test_doctest_examples_run() -> None:
    result = doctest.testmod(replay_module)
    assert result.attempted > 0 and result.failed == 0


def test_messages_are_due_at_their_time_over_the_speed() -> None:
    r = Replay(_entries(0, 100, 100, 250), from_s=0, speed=10, now_s=1000.0)
    assert r.wait_s(1000.0) == 0.0
    assert r.pop().t_s == 0
    assert r.wait_s(1000.0) == pytest.approx(10.0)
    assert r.wait_s(1004.0) == pytest.approx(6.0)
    assert r.clock_s(1004.0) == pytest.approx(40.0)
    assert r.wait_s(1011.0) == pytest.approx(-1.0)  # overdue: send now
    r.pop()
    assert r.wait_s(1011.0) == pytest.approx(-1.0)  # the same instant
    r.pop()
    assert r.wait_s(1011.0) == pytest.approx(14.0)
    r.pop()
    assert r.next_entry() is None and r.wait_s(1011.0) is None
    with pytest.raises(IndexError):
        r.pop()


def test_from_s_starts_the_clock_and_skips_what_came_before() -> None:
    r = Replay(_entries(0, 50, 100), from_s=50, speed=1, now_s=0.0)
    assert r.pop().t_s == 50 and r.clock_s(0.0) == 50
    r = Replay(_entries(0, 50, 100), from_s=20, speed=10, now_s=0.0)
    assert r.wait_s(0.0) == pytest.approx(3.0)  # flight time from 20 to 50 at x10


def test_pause_holds_the_clock_and_resume_goes_on_from_it() -> None:
    r = Replay(_entries(0, 100), from_s=0, speed=10, now_s=0.0)
    r.pop()
    r.apply(ReplayCommand(pause=True), 2.0)
    assert r.paused and r.wait_s(50.0) is None
    assert r.clock_s(50.0) == pytest.approx(20.0)
    r.apply(ReplayCommand(pause=False), 50.0)
    assert r.wait_s(50.0) == pytest.approx(8.0)
    assert r.state(50.0) == {"kind": "replay_state", "t_s": 20.0, "speed": 10.0, "paused": False}


def test_speed_changes_from_the_clock_it_has_reached() -> None:
    r = Replay(_entries(0, 100), from_s=0, speed=10, now_s=0.0)
    r.pop()
    r.apply(ReplayCommand(speed=100), 5.0)  # the clock is at 50
    assert r.clock_s(5.0) == pytest.approx(50.0)
    assert r.wait_s(5.0) == pytest.approx(0.5)


def test_seek_goes_on_with_every_message_from_its_time() -> None:
    r = Replay(_entries(0, 10, 30, 20, 40), from_s=0, speed=1, now_s=0.0)
    while r.next_entry() is not None:
        r.pop()
    r.mark_ended()
    r.apply(ReplayCommand(seek_s=20), 100.0)
    assert not r.ended and r.clock_s(100.0) == 20
    # Record order, the times from 20 on (30 was recorded before 20).
    assert [r.pop().t_s for _ in range(3)] == [30, 20, 40]
    r.apply(ReplayCommand(seek_s=-5.0, speed=2, pause=True), 0.0)
    assert r.paused and r.speed == 2 and r.clock_s(7.0) == -5.0
    assert r.next_entry() is not None and r.next_entry().t_s == 0  # type: ignore[union-attr]


def test_the_speed_and_start_are_checked() -> None:
    for bad in (0.5, 101, float("nan"), True):
        with pytest.raises(InputError, match="speed"):
            Replay(_entries(0), from_s=0, speed=bad, now_s=0.0)
    with pytest.raises(InputError, match="from_s"):
        Replay(_entries(0), from_s=float("inf"), speed=1, now_s=0.0)


def test_good_commands() -> None:
    assert parse_command('{"speed": 1}') == ReplayCommand(speed=1.0)
    assert parse_command('{"speed": 100.0}') == ReplayCommand(speed=100.0)
    assert parse_command('{"seek_s": -3}') == ReplayCommand(seek_s=-3.0)
    assert parse_command('{"pause": false}') == ReplayCommand(pause=False)
    assert parse_command('{"pause": true, "seek_s": 5, "speed": 7}') == ReplayCommand(
        speed=7.0, seek_s=5.0, pause=True
    )


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("", "JSON object"),
        ("speed=10", "JSON object"),
        ("null", "JSON object"),
        ('"speed"', "JSON object"),
        ('{"speed": Infinity}', "JSON object"),
        ("{}", "empty command"),
        ('{"speed": 10, "jump": 1}', "unknown command 'jump'"),
        ('{"speed": null}', "speed must be a number"),
        ('{"speed": [10]}', "speed must be a scalar"),
        ('{"speed": 0.99}', "speed must be in [1.0, 100.0]"),
        ('{"seek_s": false}', "seek_s must be a number"),
        ('{"pause": "yes"}', 'pause must be true or false, got "yes"'),
        ('{"pause": null}', "pause must be true or false, got null"),
    ],
)
def test_bad_commands_say_what_is_wrong(text: str, says: str) -> None:
    with pytest.raises(InputError) as caught:
        parse_command(text)
    assert says in str(caught.value)


def test_a_long_bad_command_is_cut_in_the_message() -> None:
    with pytest.raises(InputError) as caught:
        parse_command("x" * 10000)
    assert len(str(caught.value)) < 200
