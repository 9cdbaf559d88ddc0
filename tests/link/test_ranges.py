"""Byte-range sets of the link protocol, against a set of integers."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from ilp.link import RangeSet


@given(st.lists(st.tuples(st.integers(0, 200), st.integers(0, 60)), max_size=30))
def test_rangeset_matches_a_set_of_integers(spans: list[tuple[int, int]]) -> None:
    r = RangeSet()
    ref: set[int] = set()
    for start, length in spans:
        new = set(range(start, start + length)) - ref
        assert r.add(start, start + length) == len(new)
        ref |= new
    assert r.total == len(ref)
    got = {i for s, e in r for i in range(s, e)}
    assert got == ref
    ends = [e for _, e in r]
    starts = [s for s, _ in r]
    assert all(e < s for e, s in zip(ends, starts[1:], strict=False))  # disjoint, not touching
    gaps = {i for s, e in r.gaps(10, 150) for i in range(s, e)}
    assert gaps == set(range(10, 150)) - ref
    assert r.covered(10, 150) == len(ref & set(range(10, 150)))
    r.remove(40, 90)
    assert {i for s, e in r for i in range(s, e)} == ref - set(range(40, 90))
    left = ref - set(range(40, 90))
    first = r.first()
    assert (first is None) == (not left)
    if first is not None:
        assert first[0] == min(left) and first[1] - 1 in left and first[1] not in left
