"""The run folders the shell serves: listing them and reading their files, without HTTP.

A run is a subfolder of the runs folder that holds a ``summary.json`` (what ``ilp fly --out``
writes, docs/run-folder.md); its id is the folder's name. A client names a run only by that
id, and :func:`find_run` looks it up among the folders :func:`run_folders` lists now: no path
from a client is ever joined to the file system.

The flight record (``flight.mcap``) is read whole into a :class:`RecordIndex`, each message
kept as the JSON :func:`ilp.messages.encode` writes, and :class:`RecordCache` keeps the last
few indexes for as long as their files do not change; :func:`message_page` pages an index by
flight time and kind and :func:`thumbnail` finds a frame's thumbnail in it.

Errors: :class:`NotFoundError` for a run, file or frame that is not there, and
:class:`RunDataError` for a listed run's file that cannot be read.
"""

from __future__ import annotations

import csv
import io
import json
import math
import threading
from collections import OrderedDict
from collections.abc import Collection
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from ilp import messages
from ilp.errors import IlpError, InputError
from ilp.messages import FrameAcquired
from ilp.record import FlightRecord

__all__ = [
    "FOOTPRINTS_FILE",
    "MESSAGE_LIMIT_DEFAULT",
    "MESSAGE_LIMIT_MAX",
    "RECORD_FILE",
    "SUMMARY_FILE",
    "TRAJECTORY_FILE",
    "FileStamp",
    "MessagePage",
    "NotFoundError",
    "RecordCache",
    "RecordEntry",
    "RecordIndex",
    "RunDataError",
    "file_stamp",
    "find_run",
    "list_runs",
    "message_page",
    "read_footprints",
    "read_record_index",
    "read_summary",
    "read_trajectory",
    "run_folders",
    "run_listing",
    "thumbnail",
]

SUMMARY_FILE = "summary.json"
"""The file that makes a folder a run (docs/run-folder.md)."""
TRAJECTORY_FILE = "trajectory.csv"
"""One row per frame: truth, sensor readings and the on-board estimate."""
FOOTPRINTS_FILE = "footprints.json"
"""Each frame's ground footprint."""
RECORD_FILE = "flight.mcap"
"""The flight record: every message of the flight."""

MESSAGE_LIMIT_DEFAULT = 500
"""Messages in a page unless the client asks for fewer or more."""
MESSAGE_LIMIT_MAX = 5000
"""The most messages a page holds (but see :func:`message_page` on one instant's)."""

#: Longest client text quoted back in a message.
_QUOTE_CHARS = 80
#: Thumbnail formats and their media types.
_MEDIA_TYPES = {"jpeg": "image/jpeg", "png": "image/png"}


class NotFoundError(InputError):
    """A run, a run's file or a frame that is not there (HTTP 404)."""


class RunDataError(IlpError):
    """A listed run's file that cannot be read: not JSON, not CSV, not a record (HTTP 500)."""


def _quoted(text: str) -> str:
    """Client text as it may appear in a message: repr, cut to a readable length."""
    shown = repr(text)
    return shown if len(shown) <= _QUOTE_CHARS else shown[: _QUOTE_CHARS - 4] + "...'"


def _refuse_constant(name: str) -> Any:
    """``json.loads``'s ``parse_constant``: JSON has no NaN or Infinity, and no browser reads
    them."""
    raise ValueError(f"{name} is not JSON")


def _json_document(path: Path, what: str) -> tuple[bytes, Any]:
    """A JSON file's bytes and its parsed value.

    Raises
    ------
    NotFoundError
        If the file is missing.
    RunDataError
        If it cannot be read or is not JSON.
    """
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise NotFoundError(f"run {path.parent.name!r} has no {what}") from None
    except OSError as exc:
        raise RunDataError(f"run {path.parent.name!r}: {what}: {exc.strerror}") from None
    try:
        value = json.loads(data, parse_constant=_refuse_constant)
    except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise RunDataError(f"run {path.parent.name!r}: {what} is not JSON ({exc})") from None
    return data, value


# ---------------------------------------------------------------------- the runs folder


def run_folders(runs_dir: Path) -> dict[str, Path]:
    """The runs in a runs folder now: each subfolder holding a ``summary.json``, by name.

    Parameters
    ----------
    runs_dir : Path
        The runs folder.

    Returns
    -------
    dict of str to Path
        Each run's id (its folder's name) and folder.

    Raises
    ------
    RunDataError
        If the folder cannot be listed (it was removed, or is not readable).
    """
    try:
        children = list(runs_dir.iterdir())
    except OSError as exc:
        raise RunDataError(f"cannot list the runs folder {runs_dir}: {exc.strerror}") from None
    return {p.name: p for p in children if _holds_summary(p)}


def _holds_summary(path: Path) -> bool:
    """Whether ``path`` is a folder with a summary (a folder this user cannot enter: no)."""
    try:
        return path.is_dir() and (path / SUMMARY_FILE).is_file()
    except OSError:
        return False


def find_run(runs_dir: Path, run_id: str) -> Path:
    """The folder of the run ``run_id`` among those :func:`run_folders` lists now.

    The id is only ever compared with the names of the listed folders, never joined to a
    path, so no id (``..``, ``/etc/passwd``, a folder without a summary) reaches anything
    else.

    Raises
    ------
    NotFoundError
        If no listed run has that id.
    """
    path = run_folders(runs_dir).get(run_id)
    if path is None:
        raise NotFoundError(f"no run {_quoted(run_id)} in the runs folder")
    return path


def _field(document: Any, *keys: str) -> Any:
    """``document[k0][k1]...``, or None where a level is missing or not an object."""
    value = document
    for key in keys:
        if not isinstance(value, dict):
            return None
        value = value.get(key)
    return value


def run_listing(run_id: str, path: Path) -> dict[str, Any]:
    """What the run list shows of one run, from its ``summary.json``.

    Parameters
    ----------
    run_id : str
        The run's id (its folder's name).
    path : Path
        Its folder.

    Returns
    -------
    dict
        ``id``, ``name`` (the scenario's), ``environment``, ``frames``, ``created_utc``,
        ``start_utc``, ``duration_s``, ``distance_m`` (the true horizontal distance),
        ``has_record`` (a ``flight.mcap`` is there), ``products_level``, and ``problem``:
        None, or why the summary could not be read (the other summary fields are then
        None). A field an older summary lacks is None.
    """
    problem = None
    summary: Any = None
    try:
        _, summary = _json_document(path / SUMMARY_FILE, SUMMARY_FILE)
        if not isinstance(summary, dict):
            problem = f"run {run_id!r}: {SUMMARY_FILE} is not a JSON object"
            summary = None
    except (NotFoundError, RunDataError) as exc:  # removed or rewritten since it was listed
        problem = str(exc)
    return {
        "id": run_id,
        "name": _field(summary, "scenario", "name"),
        "environment": _field(summary, "scenario", "environment"),
        "frames": _field(summary, "frames"),
        "created_utc": _field(summary, "created_utc"),
        "start_utc": _field(summary, "start_utc"),
        "duration_s": _field(summary, "duration_s"),
        "distance_m": _field(summary, "truth", "distance_m"),
        "has_record": (path / RECORD_FILE).is_file(),
        "products_level": _field(summary, "products_level"),
        "problem": problem,
    }


def _created_key(entry: dict[str, Any]) -> tuple[int, float, str]:
    """Sort key: newest ``created_utc`` first, then those without a readable one; by id."""
    text = entry["created_utc"]
    try:
        when = datetime.fromisoformat(text) if isinstance(text, str) else None
    except ValueError:
        when = None
    if when is None or when.tzinfo is None:
        return (1, 0.0, entry["id"])
    return (0, -when.timestamp(), entry["id"])


def list_runs(runs_dir: Path) -> list[dict[str, Any]]:
    """Every run of the runs folder as :func:`run_listing` shows it, newest first.

    Runs are sorted by their summary's ``created_utc``, newest first; a run whose summary
    has none (or cannot be read) comes after the others; ties go by id.

    Raises
    ------
    RunDataError
        If the folder cannot be listed.
    """
    entries = [run_listing(run_id, path) for run_id, path in run_folders(runs_dir).items()]
    return sorted(entries, key=_created_key)


# ---------------------------------------------------------------------- a run's files


def read_summary(run_dir: Path) -> bytes:
    """A run's ``summary.json`` as it is (checked to be a JSON object).

    Raises
    ------
    NotFoundError
        If it is gone.
    RunDataError
        If it is not a JSON object.
    """
    data, value = _json_document(run_dir / SUMMARY_FILE, SUMMARY_FILE)
    if not isinstance(value, dict):
        raise RunDataError(f"run {run_dir.name!r}: {SUMMARY_FILE} is not a JSON object")
    return data


def read_footprints(run_dir: Path) -> bytes:
    """A run's ``footprints.json`` as it is (checked to be JSON).

    Raises
    ------
    NotFoundError
        If the run has none (a ``minimal`` run folder).
    RunDataError
        If it is not JSON.
    """
    data, _ = _json_document(run_dir / FOOTPRINTS_FILE, FOOTPRINTS_FILE)
    return data


def _cell(text: str) -> int | float | None:
    """A CSV cell as a number: None when empty or not finite (JSON has no NaN).

    Raises
    ------
    ValueError
        If it is not a number.
    """
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        value = float(text)
    return value if math.isfinite(value) else None


def read_trajectory(run_dir: Path) -> dict[str, Any]:
    """A run's ``trajectory.csv`` as columns and rows.

    A column whose every non-empty cell is a number holds numbers (integers as integers); the
    others (``utc``, ``nav_method``, ``fault``, ``fix_reason``, ...) hold their text. Empty
    cells are None.

    Returns
    -------
    dict
        ``columns``, the header's names, and ``rows``, one list per frame in the file's order.

    Raises
    ------
    NotFoundError
        If the run has no trajectory.
    RunDataError
        If it cannot be read, or a row's length differs from the header's.
    """
    path = run_dir / TRAJECTORY_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise NotFoundError(f"run {run_dir.name!r} has no {TRAJECTORY_FILE}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RunDataError(f"run {run_dir.name!r}: {TRAJECTORY_FILE}: {exc}") from None
    try:
        table = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as exc:
        raise RunDataError(f"run {run_dir.name!r}: {TRAJECTORY_FILE}: {exc}") from None
    if not table:
        raise RunDataError(f"run {run_dir.name!r}: {TRAJECTORY_FILE} is empty")
    columns, body = table[0], table[1:]
    for line, row in enumerate(body, start=2):
        if len(row) != len(columns):
            raise RunDataError(
                f"run {run_dir.name!r}: {TRAJECTORY_FILE} line {line}: {len(row)} cells, "
                f"the header has {len(columns)}"
            )
    cells: list[list[Any]] = [list(row) for row in body]
    for col in range(len(columns)):
        try:
            numbers = [_cell(row[col]) for row in body]
        except ValueError:
            # A text column: its empty cells are None, the others stay text.
            for out in cells:
                out[col] = out[col] or None
            continue
        for out, number in zip(cells, numbers, strict=True):
            out[col] = number
    return {"columns": columns, "rows": cells}


# ---------------------------------------------------------------------- the flight record


@dataclass(frozen=True)
class RecordEntry:
    """One message of a flight record.

    Attributes
    ----------
    t_s : float
        Its flight time, seconds.
    kind : str
        Its kind.
    frame : int or None
        The frame of a ``frame_acquired`` message (where its thumbnail is); None for the
        other kinds.
    json : str
        The message as :func:`ilp.messages.encode` writes it.
    """

    t_s: float
    kind: str
    frame: int | None
    json: str


@dataclass(frozen=True)
class RecordIndex:
    """A flight record's messages in the order they were published.

    Attributes
    ----------
    entries : tuple of RecordEntry
        The messages.
    complete : bool
        The recorder closed the file; ``False``: the record of a flight that stopped early
        (or is still being written), read up to its last whole chunk.
    """

    entries: tuple[RecordEntry, ...]
    complete: bool


def read_record_index(path: Path) -> RecordIndex:
    """Read a flight record's ILP messages into an index.

    Parameters
    ----------
    path : Path
        The run's ``flight.mcap``.

    Raises
    ------
    NotFoundError
        If the run has no record.
    RunDataError
        If it is not a readable flight record or a message in it does not decode.
    """
    run = path.parent.name
    if not path.is_file():
        raise NotFoundError(f"run {run!r} has no flight record ({RECORD_FILE})")
    entries = []
    try:
        with FlightRecord(path) as record:
            for message in record.messages():
                frame = message.frame if isinstance(message, FrameAcquired) else None
                text = messages.encode(message).decode("utf-8")
                entries.append(RecordEntry(message.t_s, message.kind, frame, text))
            complete = record.complete
    except InputError as exc:  # RecordError, MessageError
        raise RunDataError(f"run {run!r}: {RECORD_FILE}: {exc}") from None
    except OSError as exc:
        raise RunDataError(f"run {run!r}: {RECORD_FILE}: cannot be read ({exc})") from None
    except Exception as exc:  # e.g. zstandard's error on a damaged chunk the reader passes on
        raise RunDataError(
            f"run {run!r}: {RECORD_FILE}: damaged ({type(exc).__name__}: {exc})"
        ) from None
    return RecordIndex(tuple(entries), complete)


@dataclass(frozen=True)
class FileStamp:
    """A file's identity now: it is taken as unchanged while its size, modification time and
    inode are (a file still being written, or replaced, is another stamp)."""

    size: int
    mtime_ns: int
    ino: int


def file_stamp(path: Path, missing: str | None = None) -> FileStamp:
    """A run's file's :class:`FileStamp`.

    Raises
    ------
    NotFoundError
        If it is not there (``missing`` says so, or "run R has no NAME").
    RunDataError
        If it cannot be looked at.
    """
    try:
        st = path.stat()
    except FileNotFoundError:
        raise NotFoundError(missing or f"run {path.parent.name!r} has no {path.name}") from None
    except OSError as exc:
        raise RunDataError(f"run {path.parent.name!r}: {path.name}: {exc.strerror}") from None
    return FileStamp(st.st_size, st.st_mtime_ns, st.st_ino)


class RecordCache:
    """The indexes of the records read last, each kept while its file is unchanged.

    A file is taken as unchanged while its size, modification time and inode are; a record
    still being written is read again on the next request after it grows. Safe to use from
    several threads.

    Parameters
    ----------
    max_records : int
        How many indexes to keep (the least recently used goes first).
    """

    def __init__(self, max_records: int = 4) -> None:
        if max_records < 1:
            raise InputError(f"max_records must be >= 1, got {max_records}")
        self.max_records = max_records
        self._indexes: OrderedDict[Path, tuple[FileStamp, RecordIndex]] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, path: Path) -> RecordIndex:
        """The index of the record at ``path`` (read unless cached and unchanged).

        Raises
        ------
        NotFoundError, RunDataError
            As :func:`read_record_index`.
        """
        stamp = file_stamp(path, f"run {path.parent.name!r} has no flight record")
        with self._lock:
            cached = self._indexes.get(path)
            if cached is not None and cached[0] == stamp:
                self._indexes.move_to_end(path)
                return cached[1]
            # Read under the lock: two requests for one new record read it once.
            index = read_record_index(path)
            self._indexes[path] = (stamp, index)
            self._indexes.move_to_end(path)
            while len(self._indexes) > self.max_records:
                self._indexes.popitem(last=False)
            return index


@dataclass(frozen=True)
class MessagePage:
    """A page of a record's messages.

    Attributes
    ----------
    entries : list of RecordEntry
        The page's messages, in record order.
    next_from_s : float or None
        The ``from_s`` of the next page; None when this page holds the last of the window.
    """

    entries: list[RecordEntry]
    next_from_s: float | None


def message_page(
    index: RecordIndex,
    *,
    from_s: float | None = None,
    to_s: float | None = None,
    kinds: Collection[str] | None = None,
    limit: int = MESSAGE_LIMIT_DEFAULT,
) -> MessagePage:
    """The messages with ``from_s <= t_s < to_s`` of the given kinds, one page of them.

    A page holds whole instants: the messages of the earliest flight times of the window,
    as many times as keep the page within ``limit`` messages, so the next page, from
    ``next_from_s`` (the next time), repeats and misses none. A record is in publishing
    order, which is not strictly the order of ``t_s`` (a pass is recorded after the frame it
    preceded; the last assessments carry rounded times), so a page takes its messages from
    the whole window and lists them in record order. When more than ``limit`` messages share
    the first time of the window, the page holds all of them and exceeds ``limit``.

    Parameters
    ----------
    index : RecordIndex
        The record.
    from_s, to_s : float, optional
        The window of flight time, seconds (``to_s`` excluded); no bound when None.
    kinds : collection of str, optional
        Only these kinds; all when None.
    limit : int
        The most messages in the page (>= 1).

    Returns
    -------
    MessagePage

    Examples
    --------
    >>> e = [RecordEntry(t, "fault", None, "{}") for t in (0.0, 0.0, 1.0, 2.0)]
    >>> page = message_page(RecordIndex(tuple(e), True), limit=3)
    >>> [x.t_s for x in page.entries], page.next_from_s
    ([0.0, 0.0, 1.0], 2.0)
    """
    if limit < 1:
        raise InputError(f"limit must be >= 1, got {limit}")
    wanted = None if kinds is None else frozenset(kinds)
    window = [
        e
        for e in index.entries
        if (from_s is None or e.t_s >= from_s)
        and (to_s is None or e.t_s < to_s)
        and (wanted is None or e.kind in wanted)
    ]
    if len(window) <= limit:
        return MessagePage(window, None)
    per_time: dict[float, int] = {}
    for e in window:
        per_time[e.t_s] = per_time.get(e.t_s, 0) + 1
    times = sorted(per_time)
    taken = per_time[times[0]]  # the first instant, whole, however many it holds
    cut = 1
    while cut < len(times) and taken + per_time[times[cut]] <= limit:
        taken += per_time[times[cut]]
        cut += 1
    if cut == len(times):  # one instant holds the whole window
        return MessagePage(window, None)
    next_from_s = times[cut]
    return MessagePage([e for e in window if e.t_s < next_from_s], next_from_s)


def thumbnail(index: RecordIndex, frame: int) -> tuple[bytes, str]:
    """A frame's thumbnail, from its ``frame_acquired`` message.

    Returns
    -------
    data : bytes
        The compressed image.
    media_type : str
        ``image/jpeg`` or ``image/png``.

    Raises
    ------
    NotFoundError
        If the record holds no ``frame_acquired`` message of that frame.
    RunDataError
        If the message no longer decodes.
    """
    for entry in index.entries:
        if entry.frame == frame:
            try:
                message = messages.decode(entry.json)
            except InputError as exc:
                raise RunDataError(f"frame {frame}: {exc}") from None
            if not isinstance(message, FrameAcquired):  # only frame_acquired has a frame
                raise RunDataError(f"frame {frame}: a {message.kind} message, no thumbnail")
            thumb = message.thumbnail
            return thumb.data, _MEDIA_TYPES[thumb.format]
    raise NotFoundError(f"the flight record holds no frame {frame}")
