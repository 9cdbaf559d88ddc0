"""The simulator's thread: calls run in order, on one thread, with their errors handed on."""

from __future__ import annotations

import threading

import pytest

from ilp.sim.concurrent import SimulatorThread


@pytest.mark.parametrize("concurrent", [True, False])
def test_calls_run_one_after_another_in_order(concurrent: bool) -> None:
    seen: list[tuple[int, str]] = []
    with SimulatorThread(concurrent) as sim:
        jobs = [
            sim.submit(lambda i: seen.append((i, threading.current_thread().name)) or i, i)
            for i in range(50)
        ]
        assert [j.result() for j in jobs] == list(range(50))
    assert [i for i, _ in seen] == list(range(50))
    threads = {name for _, name in seen}
    assert len(threads) == 1
    on_caller = threads == {threading.current_thread().name}
    assert on_caller is not concurrent


@pytest.mark.parametrize("concurrent", [True, False])
def test_an_error_reaches_whoever_asks_for_the_result(concurrent: bool) -> None:
    def fail() -> None:
        raise ValueError("the world broke")

    with SimulatorThread(concurrent) as sim:
        job = sim.submit(fail)
        with pytest.raises(ValueError, match="the world broke"):
            job.result()
        assert sim.submit(int, "7").result() == 7
