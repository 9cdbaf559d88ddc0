"""Stage timings: a stopwatch adds a block's wall time to its stages, errors included."""

from __future__ import annotations

import time

import pytest

from ilp.timing import Stopwatch, timed


def test_a_block_adds_its_time_to_each_of_its_stages() -> None:
    timings = {"io_s": 1.0}
    with Stopwatch(timings, "io_s", "post_flight_s") as clock:
        time.sleep(0.01)
    assert list(timings) == ["io_s", "post_flight_s"]  # a new stage starts from 0
    assert clock.elapsed_s >= 0.01
    assert timings == {"io_s": 1.0 + clock.elapsed_s, "post_flight_s": clock.elapsed_s}
    with Stopwatch(timings, "post_flight_s") as again:
        pass
    assert timings["post_flight_s"] == clock.elapsed_s + again.elapsed_s


def test_the_time_counts_when_the_block_raises() -> None:
    timings: dict[str, float] = {}
    with pytest.raises(KeyError), Stopwatch(timings, "fix_s"):
        raise KeyError("x")
    assert timings["fix_s"] >= 0.0


def test_a_started_stopwatch_reads_as_it_runs_and_holds_once_stopped() -> None:
    clock = Stopwatch().start()
    first = clock.elapsed_s
    time.sleep(0.002)
    assert clock.elapsed_s > first >= 0.0
    total = clock.stop()
    assert clock.elapsed_s == total


def test_misuse_is_refused() -> None:
    with pytest.raises(RuntimeError, match="before it was started"):
        _ = Stopwatch().elapsed_s
    with pytest.raises(TypeError, match=r"keys \('io_s',\) given without a timings record"):
        Stopwatch(None, "io_s")


def test_timed_returns_the_result_and_its_time() -> None:
    value, seconds = timed(sorted, [3, 1, 2], reverse=True)
    assert value == [3, 2, 1]
    assert seconds >= 0.0
