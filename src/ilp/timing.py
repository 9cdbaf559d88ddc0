"""Wall-clock timing of the stages of a computation, summed into a record of timings.

The on-board loop (``FrameResult.timings_s``) and the simulated flight (``timings_s`` in
``summary.json``, docs/run-folder.md) time their stages with :class:`Stopwatch`. The times
are measured: they differ from run to run. A pure module (the standard library only).
"""

from __future__ import annotations

import time
from collections.abc import Callable, MutableMapping
from types import TracebackType
from typing import ParamSpec, TypeVar

__all__ = ["Stopwatch", "timed"]

_P = ParamSpec("_P")
_R = TypeVar("_R")


class Stopwatch:
    """The wall time of a block of code, added to stages of a timings record when it ends.

    Used as a context manager it runs from entering the ``with`` block to leaving it (an
    exception included) and then adds its seconds to each of ``keys`` in ``timings``; started
    with :meth:`start`, it runs until :meth:`stop`. Either way :attr:`elapsed_s` reads it.

    Parameters
    ----------
    timings : mutable mapping of str to float, optional
        The record the time is added to (a key not yet in it starts from 0).
    *keys : str
        The stages the time counts toward, e.g. ``"io_s"``: one block may count toward a stage
        and the stage that contains it.

    Examples
    --------
    >>> timings = {"io_s": 0.0}
    >>> with Stopwatch(timings, "io_s", "post_flight_s"):
    ...     pass
    >>> sorted(timings), timings["io_s"] == timings["post_flight_s"] >= 0.0
    (['io_s', 'post_flight_s'], True)
    >>> clock = Stopwatch().start()
    >>> clock.elapsed_s >= 0.0
    True
    """

    def __init__(self, timings: MutableMapping[str, float] | None = None, *keys: str) -> None:
        if keys and timings is None:
            raise TypeError(f"Stopwatch: keys {keys} given without a timings record")
        self._timings = timings
        self._keys = keys
        self._t0: float | None = None
        self._seconds: float | None = None

    def start(self) -> Stopwatch:
        """Start (or restart) the stopwatch; returns it."""
        self._t0 = time.perf_counter()
        self._seconds = None
        return self

    def stop(self) -> float:
        """Stop the stopwatch, add its time to the record's stages and return it (seconds)."""
        seconds = self.elapsed_s
        self._seconds = seconds
        if self._timings is not None:
            for key in self._keys:
                self._timings[key] = self._timings.get(key, 0.0) + seconds
        return seconds

    @property
    def elapsed_s(self) -> float:
        """Seconds since the start: so far while running, the whole time once stopped."""
        if self._seconds is not None:
            return self._seconds
        if self._t0 is None:
            raise RuntimeError("Stopwatch: read before it was started")
        return time.perf_counter() - self._t0

    def __enter__(self) -> Stopwatch:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def timed(fn: Callable[_P, _R], *args: _P.args, **kwargs: _P.kwargs) -> tuple[_R, float]:
    """Call ``fn(*args, **kwargs)``; its result and its wall time in seconds.

    For work handed to another thread whose time the caller adds to its own record.

    Examples
    --------
    >>> value, seconds = timed(sum, [1, 2, 3])
    >>> value, seconds >= 0.0
    (6, True)
    """
    with Stopwatch() as clock:
        value = fn(*args, **kwargs)
    return value, clock.elapsed_s
