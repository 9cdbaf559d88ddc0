"""The simulator beside the flight software, on a thread of its own.

In reality the world and the gondola's computer run side by side: the camera takes frame N + 1
while the flight software still works on frame N. :class:`SimulatorThread` runs every call
that touches the world (the truth terrain and its caches, the balloon's state, the renderer,
the comparisons with the truth) on one worker thread, one call after another in the order
they were submitted. Nothing the flight software computes is shared with it but immutable
inputs, so a flight gives the same bytes whether the two run at once or one after the other
(``concurrent=False``, which runs each call at once on the caller's thread).

The numerical kernels of both sides release the GIL (numba ``nogil``, OpenCV, NumPy), so on
two cores the two sides really run at the same time.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from types import TracebackType
from typing import ParamSpec, TypeVar

__all__ = ["SimulatorThread"]

P = ParamSpec("P")
T = TypeVar("T")


class SimulatorThread:
    """One worker thread for everything that touches the simulated world.

    Parameters
    ----------
    concurrent : bool
        Run the calls on the worker thread (``True``), or at once on the caller's thread.

    Examples
    --------
    >>> with SimulatorThread() as sim:
    ...     sim.submit(sum, [1, 2, 3]).result()
    6
    """

    def __init__(self, concurrent: bool = True) -> None:
        self._pool = (
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="ilp-simulator")
            if concurrent
            else None
        )

    def submit(self, fn: Callable[P, T], /, *args: P.args, **kwargs: P.kwargs) -> Future[T]:
        """Queue ``fn(*args, **kwargs)`` after every call submitted before it."""
        if self._pool is not None:
            return self._pool.submit(fn, *args, **kwargs)
        done: Future[T] = Future()
        try:
            done.set_result(fn(*args, **kwargs))
        except Exception as exc:  # handed to whoever asks for the result, as the pool does
            done.set_exception(exc)
        return done

    def close(self) -> None:
        """Drop the calls not started yet and wait for the running one."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> SimulatorThread:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
