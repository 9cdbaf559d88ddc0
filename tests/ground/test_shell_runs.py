"""The shell's run folders without HTTP (ilp.ground.shell.runs): the listing, the lookup of
an id, the files, the record's index and cache, the pages of messages and the thumbnails."""

from __future__ import annotations

import doctest
import json
import os
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

import ilp.ground.shell.runs as runs_module
from ilp.errors import InputError
from ilp.ground.shell.runs import (
    NotFoundError,
    RecordCache,
    RecordEntry,
    RecordIndex,
    RunDataError,
    find_run,
    list_runs,
    message_page,
    read_record_index,
    read_trajectory,
    run_folders,
    thumbnail,
)
from ilp.messages import encode
from ilp.record import read_record


def test_doctest_examples_run() -> None:
    result = doctest.testmod(runs_module)
    assert result.attempted > 0 and result.failed == 0


def test_run_folders_are_the_subfolders_with_a_summary(runs_dir: Path) -> None:
    assert sorted(run_folders(runs_dir)) == ["a", "b"]
    assert run_folders(runs_dir)["a"] == runs_dir / "a"
    with pytest.raises(RunDataError, match="cannot list"):
        run_folders(runs_dir / "none")


@pytest.mark.parametrize(
    "run_id",
    ["..", ".", "", "../a", "a/..", "a/../a", "/etc/passwd", "nosummary", "notes.txt", "a\x00"],
)
def test_find_run_knows_only_the_listed_ids(runs_dir: Path, run_id: str) -> None:
    with pytest.raises(NotFoundError, match="no run"):
        find_run(runs_dir, run_id)


def test_find_run_finds_a_listed_one(runs_dir: Path) -> None:
    assert find_run(runs_dir, "a") == runs_dir / "a"


def test_a_long_id_is_cut_in_the_message(runs_dir: Path) -> None:
    with pytest.raises(NotFoundError) as caught:
        find_run(runs_dir, "x" * 5000)
    assert len(str(caught.value)) < 200


def test_list_runs_sorts_newest_first_and_unreadable_last(tmp_path: Path) -> None:
    for name, created in (("old", "2026-01-01T00:00:00Z"), ("new", "2026-06-01T00:00:00+00:00")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps({"created_utc": created}))
    (tmp_path / "naive").mkdir()
    (tmp_path / "naive" / "summary.json").write_text('{"created_utc": "2027-01-01T00:00:00"}')
    (tmp_path / "list").mkdir()
    (tmp_path / "list" / "summary.json").write_text("[1, 2]")
    listed = list_runs(tmp_path)
    assert [r["id"] for r in listed] == ["new", "old", "list", "naive"]
    assert listed[2]["problem"] == "run 'list': summary.json is not a JSON object"
    assert listed[0]["problem"] is None and listed[0]["name"] is None  # an older summary


def test_trajectory_columns_are_numbers_or_text(tmp_path: Path) -> None:
    (tmp_path / "trajectory.csv").write_text(
        "frame,t_s,utc,fault,odd\n0,0,2027-01-01T00:00:00Z,,nan\n1,1.5,2027-01-01T00:00:01Z,blur,\n"
    )
    table = read_trajectory(tmp_path)
    assert table == {
        "columns": ["frame", "t_s", "utc", "fault", "odd"],
        "rows": [
            [0, 0, "2027-01-01T00:00:00Z", None, None],
            [1, 1.5, "2027-01-01T00:00:01Z", "blur", None],
        ],
    }
    assert isinstance(table["rows"][1][1], float) and isinstance(table["rows"][1][0], int)


def test_trajectory_problems(tmp_path: Path) -> None:
    with pytest.raises(NotFoundError, match=r"trajectory\.csv"):
        read_trajectory(tmp_path)
    (tmp_path / "trajectory.csv").write_text("")
    with pytest.raises(RunDataError, match="empty"):
        read_trajectory(tmp_path)
    (tmp_path / "trajectory.csv").write_bytes(b"frame\n\xff\n")
    with pytest.raises(RunDataError, match=r"trajectory\.csv"):
        read_trajectory(tmp_path)


def test_the_index_is_the_record(runs_dir: Path) -> None:
    path = runs_dir / "a" / "flight.mcap"
    index = read_record_index(path)
    assert index.complete
    want = [encode(m).decode() for m in read_record(path)]
    assert [e.json for e in index.entries] == want
    frames = [e.frame for e in index.entries if e.kind == "frame_acquired"]
    assert frames == [0, 1, 2, 3]
    assert all(e.frame is None for e in index.entries if e.kind != "frame_acquired")


def test_the_cache_reads_again_when_the_file_changes(runs_dir: Path, tmp_path: Path) -> None:
    run = tmp_path / "r"
    run.mkdir()
    path = run / "flight.mcap"
    data = (runs_dir / "a" / "flight.mcap").read_bytes()
    path.write_bytes(data)
    cache = RecordCache(max_records=1)
    first = cache.get(path)
    assert cache.get(path) is first
    # A record cut short (a flight still being written, or a crash): read again, partly.
    path.write_bytes(data[: len(data) // 4])
    os.utime(path, ns=(1, 1))
    cut = cache.get(path)
    assert cut is not first and not cut.complete
    assert 0 < len(cut.entries) < len(first.entries)
    assert [e.json for e in cut.entries] == [e.json for e in first.entries[: len(cut.entries)]]
    with pytest.raises(NotFoundError):
        cache.get(run / "none.mcap")
    with pytest.raises(InputError):
        RecordCache(max_records=0)


def test_a_file_that_is_not_a_record(tmp_path: Path) -> None:
    (tmp_path / "flight.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    with pytest.raises(RunDataError, match=r"flight\.mcap"):
        read_record_index(tmp_path / "flight.mcap")
    with pytest.raises(NotFoundError, match="no flight record"):
        read_record_index(tmp_path / "none" / "flight.mcap")


def test_thumbnails_by_frame(runs_dir: Path) -> None:
    index = read_record_index(runs_dir / "a" / "flight.mcap")
    data, media_type = thumbnail(index, 0)
    assert media_type == "image/jpeg" and data.startswith(b"\xff\xd8\xff")
    with pytest.raises(NotFoundError, match="frame 9"):
        thumbnail(index, 9)


# ---------------------------------------------------------------------- pages


def _index(times: list[float], kinds: list[str] | None = None) -> RecordIndex:
    kinds = kinds or ["fault"] * len(times)
    return RecordIndex(
        tuple(
            RecordEntry(t, k, None, json.dumps({"i": i}))
            for i, (t, k) in enumerate(zip(times, kinds, strict=True))
        ),
        True,
    )


def test_a_page_never_splits_an_instant() -> None:
    index = _index([0, 0, 0, 1, 1, 2])
    page = message_page(index, limit=4)
    assert [e.t_s for e in page.entries] == [0, 0, 0] and page.next_from_s == 1
    # More than the limit at one instant: all of them, once.
    page = message_page(index, limit=2)
    assert [e.t_s for e in page.entries] == [0, 0, 0] and page.next_from_s == 1
    page = message_page(_index([5, 5, 5]), limit=1)
    assert len(page.entries) == 3 and page.next_from_s is None


def test_a_page_takes_late_recorded_earlier_times() -> None:
    # Recorded out of time order, as a flight's last assessments are.
    index = _index([0, 10, 10, 9.5, 20])
    page = message_page(index, limit=2)
    assert [e.t_s for e in page.entries] == [0, 9.5] and page.next_from_s == 10
    page = message_page(index, from_s=10, limit=2)
    assert [e.t_s for e in page.entries] == [10, 10] and page.next_from_s == 20


def test_a_page_by_kind_and_window() -> None:
    index = _index([0, 1, 2, 3], ["fault", "ack", "fault", "fault"])
    page = message_page(index, from_s=1, to_s=3, kinds=["fault"])
    assert [e.t_s for e in page.entries] == [2] and page.next_from_s is None
    with pytest.raises(InputError, match="limit"):
        message_page(index, limit=0)


@given(
    st.lists(st.integers(0, 30).map(float), max_size=60),
    st.integers(1, 12),
)
def test_pages_hold_every_message_once(times: list[float], limit: int) -> None:
    index = _index(times)
    seen: list[str] = []
    from_s = None
    for _ in range(len(times) + 1):
        page = message_page(index, from_s=from_s, limit=limit)
        positions = [index.entries.index(e) for e in page.entries]
        assert positions == sorted(positions)  # record order within a page
        assert len(page.entries) <= limit or len({e.t_s for e in page.entries}) == 1
        seen += [e.json for e in page.entries]
        if page.next_from_s is None:
            break
        assert all(e.t_s < page.next_from_s for e in page.entries)
        from_s = page.next_from_s
    assert sorted(seen) == sorted(e.json for e in index.entries)


def test_a_folder_this_user_cannot_enter_is_not_a_run_and_breaks_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in ("a", "locked"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text("{}")
    is_file = Path.is_file

    def refused(path: Path) -> bool:
        # What Path.is_file does in a folder without the search permission (EACCES): the
        # tests run as root, for whom no permission is ever refused.
        if path.parent.name == "locked":
            raise PermissionError(13, "Permission denied", str(path))
        return is_file(path)

    monkeypatch.setattr(Path, "is_file", refused)
    assert sorted(run_folders(tmp_path)) == ["a"]
