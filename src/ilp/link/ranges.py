"""Sets of byte ranges: what the receiver holds of a product and what the sender still owes.

:class:`RangeSet` keeps disjoint half-open ranges with union, removal and gaps; the receiver's
``STATUS`` frames carry such sets, and :func:`_parse_ranges` reads one back with the checks a
hostile frame needs.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Iterator

from ilp.link.frames import _RANGE

__all__ = ["RangeSet"]


class RangeSet:
    """Disjoint, sorted, non-touching half-open integer ranges ``[start, end)``.

    Hand-written: the interval libraries (portion, intervaltree) are general and slow for the
    one job here, a sorted list of byte spans with union and gaps.

    Parameters
    ----------
    ranges : iterable of (int, int), optional
        Ranges to start from; they may overlap or touch and are merged.

    Examples
    --------
    >>> r = RangeSet([(0, 10), (20, 30)])
    >>> r.add(10, 15)
    5
    >>> list(r)
    [(0, 15), (20, 30)]
    >>> r.gaps(0, 40)
    [(15, 20), (30, 40)]
    """

    __slots__ = ("_ends", "_starts")

    def __init__(self, ranges: Iterable[tuple[int, int]] = ()) -> None:
        self._starts: list[int] = []
        self._ends: list[int] = []
        for start, end in ranges:
            self.add(start, end)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        return iter(zip(self._starts, self._ends, strict=True))

    def __len__(self) -> int:
        return len(self._starts)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RangeSet):
            return NotImplemented
        return self._starts == other._starts and self._ends == other._ends

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"RangeSet({list(self)!r})"

    def copy(self) -> RangeSet:
        """An independent copy."""
        out = RangeSet()
        out._starts = self._starts.copy()
        out._ends = self._ends.copy()
        return out

    @property
    def total(self) -> int:
        """How many integers are covered."""
        return sum(e - s for s, e in zip(self._starts, self._ends, strict=True))

    def add(self, start: int, end: int) -> int:
        """Add ``[start, end)``; return how many of its integers were not covered before."""
        if end <= start:
            return 0
        new = (end - start) - self.covered(start, end)
        # Every range that overlaps or touches [start, end) merges with it.
        i = bisect.bisect_left(self._ends, start)
        j = bisect.bisect_right(self._starts, end)
        if i < j:
            start = min(start, self._starts[i])
            end = max(end, self._ends[j - 1])
        self._starts[i:j] = [start]
        self._ends[i:j] = [end]
        return new

    def remove(self, start: int, end: int) -> None:
        """Remove ``[start, end)``."""
        if end <= start:
            return
        i = bisect.bisect_right(self._ends, start)
        j = bisect.bisect_left(self._starts, end)
        if i >= j:
            return
        keep_s: list[int] = []
        keep_e: list[int] = []
        if self._starts[i] < start:
            keep_s.append(self._starts[i])
            keep_e.append(start)
        if self._ends[j - 1] > end:
            keep_s.append(end)
            keep_e.append(self._ends[j - 1])
        self._starts[i:j] = keep_s
        self._ends[i:j] = keep_e

    def first(self) -> tuple[int, int] | None:
        """The lowest range, or None if empty."""
        return (self._starts[0], self._ends[0]) if self._starts else None

    def covered(self, start: int, end: int) -> int:
        """How many integers of ``[start, end)`` are covered."""
        n = 0
        i = bisect.bisect_right(self._ends, start)
        while i < len(self._starts) and self._starts[i] < end:
            n += min(self._ends[i], end) - max(self._starts[i], start)
            i += 1
        return n

    def contains(self, start: int, end: int) -> bool:
        """Whether all of ``[start, end)`` is covered (an empty span always is)."""
        return self.covered(start, end) == max(0, end - start)

    def gaps(self, start: int, end: int) -> list[tuple[int, int]]:
        """The uncovered ranges of ``[start, end)``, in order."""
        out: list[tuple[int, int]] = []
        pos = start
        i = bisect.bisect_right(self._ends, start)
        while i < len(self._starts) and self._starts[i] < end:
            if self._starts[i] > pos:
                out.append((pos, self._starts[i]))
            pos = max(pos, self._ends[i])
            i += 1
        if pos < end:
            out.append((pos, end))
        return out

    def clip(self, end: int) -> RangeSet:
        """The ranges cut to ``[0, end)``."""
        return RangeSet((s, min(e, end)) for s, e in self if s < end)


def _parse_ranges(payload: bytes, start: int, count: int, lo: int, hi: int) -> RangeSet | None:
    """Ranges packed from byte ``start``; None unless sorted, disjoint, non-empty, in [lo, hi]."""
    if len(payload) != start + count * _RANGE.size:
        return None
    out = RangeSet()
    prev_end = lo - 1
    for k in range(count):
        s, e = _RANGE.unpack_from(payload, start + k * _RANGE.size)
        if not prev_end < s < e <= hi:
            return None
        out.add(s, e)
        prev_end = e
    return out
