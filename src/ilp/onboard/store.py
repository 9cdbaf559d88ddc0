"""The on-board product store: every product the gondola makes, from acquisition to deletion.

One SQLite file (``RUN_DIR/store.sqlite``) in WAL mode holds every product (image pyramid
levels, DEM tiles, metadata, poses) with its payload, its SHA-256, a priority, and its state in
the life cycle::

    acquired -> encoded -> queued -> sent -> confirmed -> deleted

with the side roads of a real downlink: confirmed -> queued for more layers while a suffix is
unconfirmed, queued -> encoded|confirmed when a pass ends before sending, sent -> queued after
a lost pass, and truncation in place under memory pressure.

Every change of a product is one SQLite transaction (``BEGIN IMMEDIATE``) that updates the row
and appends one row to the ``events`` table (simulated time, action, from/to state, size and
confirmed bytes after it, reason), so a process killed at any moment leaves either the whole
transition or none of it. The legal transitions are the table :data:`TRANSITIONS` (edges per
action) plus the guards each method documents; :meth:`ProductStore.check` replays the events
against it.

A payload is deleted only after the ground has confirmed receipt of all its stored bytes with
the SHA-256 of that prefix; the row stays, in state ``deleted``, with its digest. Memory
pressure lowers quality instead of dropping products: :meth:`ProductStore.truncate_layers` cuts
an encoded (JPEG 2000) codestream to a prefix of its quality layers and records what was lost.

Durability: commits run with ``synchronous=FULL`` by default, so a committed transition
survives a power loss too (a balloon's power can fail). With WAL, ``synchronous=NORMAL`` is
enough against a *process* crash (``kill -9``): a commit's WAL frames are written to the OS
before ``COMMIT`` returns and the OS keeps them when the process dies; only an OS crash or a
power cut could lose the last commits (never corrupt the file). Pass ``synchronous="NORMAL"``
when that trade is acceptable.

Written on the standard library's ``sqlite3``: SQLite gives the atomic, crash-safe transactions;
the life-cycle rules on top of it are specific to this system, so they are written here.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import sqlite3
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime
from enum import StrEnum
from pathlib import Path
from typing import Any, Literal

from ilp import _validate
from ilp.errors import IlpError, InputError

__all__ = [
    "KINDS",
    "SCHEMA_VERSION",
    "TRANSITIONS",
    "DigestMismatch",
    "IllegalTransition",
    "ProductRecord",
    "ProductState",
    "ProductStore",
    "ProductSummary",
    "PutResult",
    "StoreError",
    "StoreEvent",
    "StoreFileError",
    "StoreFull",
    "StoreInspection",
    "StoreProblem",
    "UnknownProduct",
    "check_store",
    "inspect_store",
]

SCHEMA_VERSION = 1
"""The layout version of the store file, kept in ``PRAGMA user_version``."""

KINDS: tuple[str, ...] = ("image", "dem_tile", "metadata", "pose")
"""The kinds of product the store holds."""


class ProductState(StrEnum):
    """The life-cycle state of a product."""

    ACQUIRED = "acquired"
    ENCODED = "encoded"
    QUEUED = "queued"
    SENT = "sent"
    CONFIRMED = "confirmed"
    DELETED = "deleted"


_S = ProductState
_ALL_STATES = tuple(_S)
_STATE_OF = {s.value: s for s in _S}  # a dict look-up is 5x quicker than ProductState(value)

TRANSITIONS: Mapping[str, frozenset[tuple[ProductState | None, ProductState]]] = {
    # the product enters the store
    "put": frozenset({(None, _S.ACQUIRED)}),
    # its final payload (a JPEG 2000 codestream, or the raw bytes as they are)
    "encode": frozenset({(_S.ACQUIRED, _S.ENCODED)}),
    # memory pressure: drop top quality layers (never below the confirmed prefix; not while sent)
    "truncate": frozenset(
        {
            (_S.ENCODED, _S.ENCODED),
            (_S.QUEUED, _S.QUEUED),
            (_S.QUEUED, _S.CONFIRMED),  # the cut leaves only confirmed bytes to send
            (_S.CONFIRMED, _S.CONFIRMED),
        }
    ),
    # the planner puts it on this pass's list (again after a lost pass, or for more layers)
    "queue": frozenset(
        {
            (_S.ENCODED, _S.QUEUED),
            (_S.QUEUED, _S.QUEUED),
            (_S.SENT, _S.QUEUED),
            (_S.CONFIRMED, _S.QUEUED),  # guard: confirmed_bytes < size
        }
    ),
    # the pass ended before it was sent: back to where it was
    "unqueue": frozenset({(_S.QUEUED, _S.ENCODED), (_S.QUEUED, _S.CONFIRMED)}),
    # the link transmitted a (longer) prefix
    "send": frozenset({(_S.QUEUED, _S.SENT), (_S.SENT, _S.SENT)}),
    # the ground confirmed a prefix with its digest
    "confirm": frozenset({(_S.SENT, _S.CONFIRMED), (_S.CONFIRMED, _S.CONFIRMED)}),
    # payload removed; guard: confirmed_bytes == size
    "delete": frozenset({(_S.CONFIRMED, _S.DELETED)}),
    # the science assessment (or the ground) changed its priority; never once deleted
    "prioritise": frozenset((s, s) for s in _ALL_STATES if s is not _S.DELETED),
    # records that change nothing: a put with other bytes, a refused confirmation
    "put_conflict": frozenset((s, s) for s in _ALL_STATES),
    "confirm_refused": frozenset((s, s) for s in _ALL_STATES),
}
"""Legal transitions: for each action, the (from state, to state) edges it may take."""

_SIZE_ACTIONS = frozenset({"put", "encode", "truncate"})  # the only actions that change size
_TRUNCATABLE = (_S.ENCODED, _S.QUEUED, _S.CONFIRMED)


class StoreError(IlpError):
    """A store operation that the life-cycle rules refuse (the store is left unchanged)."""


class StoreFileError(InputError):
    """A store file that cannot be used: missing, not SQLite, not an ILP store, newer schema."""


class StoreFull(StoreError):
    """The capacity budget cannot hold what was asked; free space first (nothing was dropped)."""


class IllegalTransition(StoreError):
    """A transition that :data:`TRANSITIONS` or its guard does not allow from the current state."""


class DigestMismatch(StoreError):
    """A confirmation whose SHA-256 is not that of the stored prefix (nothing was marked)."""


class UnknownProduct(StoreError, KeyError):
    """No product with this id in the store."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


@dataclass(frozen=True, slots=True)
class ProductSummary:
    """One product's row without its payload and meta (what the downlink planner reads).

    Attributes
    ----------
    product_id, kind : str
        The product's id (deterministic, e.g. ``"frame-00012/l0"``) and kind (:data:`KINDS`).
    frame : int
        Frame index the product comes from.
    created_utc, updated_utc : str
        Simulated UTC (ISO 8601) of the put and of the last transition.
    priority : float
        Science value; higher is sent first and truncated last.
    state : ProductState
        Life-cycle state.
    size : int
        Stored payload bytes (kept after deletion: the size that was confirmed).
    sha256 : str
        Hex SHA-256 of the stored payload.
    layer_ends : tuple of int
        Byte offset where each quality layer ends (empty before encoding).
    encoded_layers : int
        Layers the codestream had when encoded (``len(layer_ends) + layers_dropped``).
    layers_dropped, bytes_dropped : int
        Quality given up to memory pressure.
    queued_bytes, sent_bytes, confirmed_bytes : int
        Prefix to have sent by the end of the current pass, prefix transmitted, prefix the
        ground confirmed.
    """

    product_id: str
    kind: str
    frame: int
    created_utc: str
    priority: float
    state: ProductState
    size: int
    sha256: str
    layer_ends: tuple[int, ...]
    encoded_layers: int
    layers_dropped: int
    bytes_dropped: int
    queued_bytes: int
    sent_bytes: int
    confirmed_bytes: int
    updated_utc: str

    @property
    def n_layers(self) -> int:
        """Quality layers held now."""
        return len(self.layer_ends)


@dataclass(frozen=True, slots=True)
class ProductRecord(ProductSummary):
    """A product's full row (still without its payload: see :meth:`ProductStore.payload`).

    Attributes
    ----------
    meta : dict
        The JSON metadata given at put.
    encoding : str
        ``"raw"`` until encoded, then the encoding named at :meth:`ProductStore.encode`.
    original_size : int
        Bytes put.
    original_sha256 : str
        Hex SHA-256 of the bytes put (what an idempotent re-put is compared with).
    confirmed_sha256 : str or None
        Hex SHA-256 of the confirmed prefix.
    """

    meta: dict[str, Any] = field(default_factory=dict)
    encoding: str = "raw"
    original_size: int = 0
    original_sha256: str = ""
    confirmed_sha256: str | None = None


@dataclass(frozen=True, slots=True)
class PutResult:
    """What :meth:`ProductStore.put` did.

    Attributes
    ----------
    record : ProductRecord
        The product as stored now.
    status : {"stored", "existing", "conflict"}
        ``stored``: new product; ``existing``: the same id with the same bytes was already there
        (a replay; nothing changed); ``conflict``: the id was there with *other* bytes: the
        stored ones were kept and a ``put_conflict`` event records the attempt.
    """

    record: ProductRecord
    status: Literal["stored", "existing", "conflict"]


@dataclass(frozen=True, slots=True)
class StoreEvent:
    """One row of the transitions log."""

    seq: int
    product_id: str
    t_utc: str
    action: str
    from_state: ProductState | None
    to_state: ProductState
    size: int
    confirmed_bytes: int
    reason: str
    detail: dict[str, Any]
    op_key: str | None


@dataclass(frozen=True, slots=True)
class StoreProblem:
    """One integrity problem found by :meth:`ProductStore.check`.

    Attributes
    ----------
    product_id : str or None
        The product concerned, or None for the store as a whole.
    what : str
        What is wrong, with the values found.
    """

    product_id: str | None
    what: str

    def __str__(self) -> str:
        return f"{self.product_id}: {self.what}" if self.product_id is not None else self.what


@dataclass(frozen=True, slots=True)
class StoreInspection:
    """Contents of a store, as :meth:`ProductStore.inspect` reports them.

    Attributes
    ----------
    path : str
        The store file.
    schema_version : int
        ``PRAGMA user_version``.
    capacity_bytes, usage_bytes : int
        The budget and the payload bytes held (products not deleted).
    products, events : int
        Row counts.
    by_state : dict
        State -> ``{"count", "bytes"}`` (every state present, zero when empty).
    by_kind : dict
        Kind -> state -> count.
    layers_dropped, bytes_dropped : int
        Quality given up to memory pressure, over all products.
    oldest_utc, newest_utc : str or None
        Creation time of the oldest and newest product.
    queue_top : list of dict
        The queued products, highest priority first (at most ``top``).
    """

    path: str
    schema_version: int
    capacity_bytes: int
    usage_bytes: int
    products: int
    events: int
    by_state: dict[str, dict[str, int]]
    by_kind: dict[str, dict[str, int]]
    layers_dropped: int
    bytes_dropped: int
    oldest_utc: str | None
    newest_utc: str | None
    queue_top: list[dict[str, Any]]

    def as_dict(self) -> dict[str, Any]:
        """The inspection as plain JSON-ready data (``schema: "ilp.store-inspection"``)."""
        return {"schema": "ilp.store-inspection", **asdict(self)}


_SCHEMA = """
CREATE TABLE budget (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    capacity_bytes INTEGER NOT NULL CHECK (capacity_bytes >= 0),
    usage_bytes INTEGER NOT NULL
);
CREATE TABLE products (
    product_id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    frame INTEGER NOT NULL,
    created_utc TEXT NOT NULL,
    priority REAL NOT NULL,
    state TEXT NOT NULL,
    size INTEGER NOT NULL,
    sha256 TEXT NOT NULL,
    layer_ends TEXT NOT NULL,
    n_layers INTEGER NOT NULL,
    encoded_layers INTEGER NOT NULL,
    layers_dropped INTEGER NOT NULL,
    bytes_dropped INTEGER NOT NULL,
    queued_bytes INTEGER NOT NULL,
    sent_bytes INTEGER NOT NULL,
    confirmed_bytes INTEGER NOT NULL,
    updated_utc TEXT NOT NULL,
    meta TEXT NOT NULL,
    encoding TEXT NOT NULL,
    original_size INTEGER NOT NULL,
    original_sha256 TEXT NOT NULL,
    confirmed_sha256 TEXT
) WITHOUT ROWID;
CREATE INDEX products_state_priority ON products (state, priority);
CREATE TABLE payloads (
    product_id TEXT PRIMARY KEY REFERENCES products (product_id),
    data BLOB NOT NULL
);
CREATE TABLE events (
    seq INTEGER PRIMARY KEY,
    product_id TEXT NOT NULL,
    t_utc TEXT NOT NULL,
    action TEXT NOT NULL,
    from_state TEXT,
    to_state TEXT NOT NULL,
    size INTEGER NOT NULL,
    confirmed_bytes INTEGER NOT NULL,
    reason TEXT NOT NULL,
    detail TEXT NOT NULL,
    op_key TEXT UNIQUE
);
CREATE INDEX events_product ON events (product_id, seq);
"""
_TABLES = frozenset({"budget", "products", "payloads", "events"})

_SUMMARY_COLS = (
    "product_id, kind, frame, created_utc, priority, state, size, sha256, layer_ends, "
    "encoded_layers, layers_dropped, bytes_dropped, queued_bytes, sent_bytes, confirmed_bytes, "
    "updated_utc"
)
_RECORD_COLS = _SUMMARY_COLS + ", meta, encoding, original_size, original_sha256, confirmed_sha256"


def _summary_from_row(r: Sequence[Any]) -> ProductSummary:
    return ProductSummary(
        r[0], r[1], r[2], r[3], r[4], _STATE_OF[r[5]], r[6], r[7], tuple(json.loads(r[8])),
        r[9], r[10], r[11], r[12], r[13], r[14], r[15],
    )  # fmt: skip


def _record_from_row(r: Sequence[Any]) -> ProductRecord:
    return ProductRecord(
        r[0], r[1], r[2], r[3], r[4], _STATE_OF[r[5]], r[6], r[7], tuple(json.loads(r[8])),
        r[9], r[10], r[11], r[12], r[13], r[14], r[15],
        json.loads(r[16]), r[17], r[18], r[19], r[20],
    )  # fmt: skip


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _check_time(t_utc: str, what: str) -> str:
    if not isinstance(t_utc, str):
        raise InputError(f"{what}: expected an ISO 8601 UTC string, got {t_utc!r}")
    try:
        datetime.fromisoformat(t_utc)
    except ValueError:
        raise InputError(f"{what}: not an ISO 8601 time: {t_utc!r}") from None
    return t_utc


def _check_layer_ends(layer_ends: Sequence[int], size: int, pid: str) -> list[int]:
    ends = [int(e) for e in layer_ends]
    if any(e != le for e, le in zip(ends, layer_ends, strict=True)):
        raise InputError(f"{pid}: layer_ends must be integers, got {list(layer_ends)!r}")
    if not ends:
        raise InputError(f"{pid}: layer_ends is empty")
    if ends[0] <= 0 or any(b <= a for a, b in itertools.pairwise(ends)):
        raise InputError(f"{pid}: layer_ends must be positive and increasing, got {ends}")
    if ends[-1] > size:
        raise InputError(f"{pid}: layer_ends {ends} reach beyond the {size}-byte codestream")
    return ends


def _connect(path: Path, *, readonly: bool) -> sqlite3.Connection:
    if readonly:
        if not path.exists():
            raise StoreFileError(f"{path}: no such store file")
        if not path.is_file():
            raise StoreFileError(f"{path}: not a file")
        target, uri = f"{path.resolve().as_uri()}?mode=ro", True
    else:
        target, uri = str(path), False
    try:
        con = sqlite3.connect(target, uri=uri, isolation_level=None)
    except sqlite3.Error as exc:  # a missing folder, no permission
        raise StoreFileError(f"{path}: cannot open the store ({exc})") from None
    try:
        con.execute("PRAGMA busy_timeout = 5000")
        con.execute("PRAGMA user_version").fetchone()
    except sqlite3.DatabaseError as exc:
        con.close()
        raise StoreFileError(f"{path}: not an SQLite store ({exc})") from None
    return con


def _tables(con: sqlite3.Connection) -> set[str]:
    return {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}


class ProductStore:
    """The on-board product store in one SQLite file (see the module docstring).

    Open it with :meth:`open` (read-write, created if missing) or :meth:`open_readonly`; use it
    as a context manager or call :meth:`close`. One connection, one thread.

    Every state-changing method takes the simulated time ``t_utc`` (ISO 8601) and a ``reason``
    that go into the events log, and an optional ``op_key``: a deterministic name of the call
    (e.g. ``"pass-0003/queue/frame-00012/l0"``). A call whose ``op_key`` is already in the log
    does nothing and returns the product as it is, so a flight replayed from the start after a
    crash applies each transition exactly once.

    Examples
    --------
    >>> import tempfile, hashlib, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "store.sqlite"
    >>> with ProductStore.open(path, capacity_bytes=1_000_000) as st:
    ...     _ = st.put("frame-00000/meta", "metadata", b'{"alt_m": 2000}', frame=0,
    ...                created_utc="2030-01-01T00:00:00Z", priority=1.0)
    ...     _ = st.encode("frame-00000/meta", t_utc="2030-01-01T00:00:01Z")
    ...     _ = st.queue("frame-00000/meta", t_utc="2030-01-01T01:00:00Z")
    ...     _ = st.mark_sent("frame-00000/meta", 15, t_utc="2030-01-01T01:00:02Z")
    ...     digest = hashlib.sha256(b'{"alt_m": 2000}').hexdigest()
    ...     _ = st.confirm("frame-00000/meta", 15, digest, t_utc="2030-01-01T01:00:05Z")
    ...     st.delete("frame-00000/meta", t_utc="2030-01-01T01:00:06Z").state.value
    'deleted'
    """

    def __init__(self, con: sqlite3.Connection, path: Path, *, readonly: bool) -> None:
        self._con = con
        self.path = path
        self.readonly = readonly
        # The summaries of every product, in memory: loaded in one query when first asked for,
        # then kept up to date after each commit of this connection; reloaded when another
        # connection committed (PRAGMA data_version moved).
        self._cache: dict[str, ProductSummary] | None = None
        self._cache_version = -1
        self._cache_sorted = True

    # ------------------------------------------------------------------ opening

    @classmethod
    def open(
        cls,
        path: str | Path,
        capacity_bytes: int | None = None,
        *,
        synchronous: Literal["FULL", "NORMAL"] = "FULL",
    ) -> ProductStore:
        """Open a store read-write, creating it when the file does not exist.

        Parameters
        ----------
        path : str or Path
            The store file (``RUN_DIR/store.sqlite``); its folder must exist.
        capacity_bytes : int, optional
            Payload budget in bytes. Required to create a store; on an existing store, a
            different value replaces the recorded one (it may not go below the usage).
        synchronous : {"FULL", "NORMAL"}
            SQLite's sync level (see the module docstring for what each survives).

        Raises
        ------
        StoreFileError
            The file is not SQLite, not an ILP store, or of another schema version.
        InputError
            No capacity to create the store with, or a capacity below the usage.
        """
        path = Path(path)
        if synchronous not in ("FULL", "NORMAL"):
            raise InputError(f"synchronous must be 'FULL' or 'NORMAL', got {synchronous!r}")
        if path.exists() and not path.is_file():
            raise StoreFileError(f"{path}: not a file")
        if capacity_bytes is not None:
            capacity_bytes = _validate.count("capacity_bytes", capacity_bytes)
        con = _connect(path, readonly=False)
        try:
            version = con.execute("PRAGMA user_version").fetchone()[0]
            tables = _tables(con)
            if version == 0 and not tables:
                if capacity_bytes is None:
                    raise InputError(f"{path}: capacity_bytes is needed to create a store")
                cls._create(con, int(capacity_bytes))
            elif version != SCHEMA_VERSION:
                raise StoreFileError(
                    f"{path}: store schema version {version}, this ILP reads {SCHEMA_VERSION}"
                )
            elif not _TABLES <= tables:
                raise StoreFileError(f"{path}: not an ILP store (missing tables)")
            mode = con.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise StoreFileError(f"{path}: cannot use WAL mode (journal_mode {mode})")
            con.execute(f"PRAGMA synchronous = {synchronous}")
            con.execute("PRAGMA foreign_keys = ON")
            store = cls(con, path, readonly=False)
            if capacity_bytes is not None and int(capacity_bytes) != store.capacity_bytes:
                store.set_capacity(int(capacity_bytes))
        except BaseException:
            con.close()
            raise
        return store

    @classmethod
    def open_readonly(cls, path: str | Path) -> ProductStore:
        """Open an existing store read-only (``mode=ro``); never creates or changes a file.

        Raises
        ------
        StoreFileError
            The file is missing, not SQLite, or not an ILP store. An unknown schema version is
            left to :meth:`check` to report.
        """
        path = Path(path)
        con = _connect(path, readonly=True)
        try:
            tables = _tables(con)
        except sqlite3.DatabaseError as exc:
            con.close()
            raise StoreFileError(f"{path}: not an SQLite store ({exc})") from None
        if not _TABLES <= tables:
            con.close()
            raise StoreFileError(f"{path}: not an ILP store (missing tables)")
        return cls(con, path, readonly=True)

    @staticmethod
    def _create(con: sqlite3.Connection, capacity_bytes: int) -> None:
        if capacity_bytes < 0:
            raise InputError(f"capacity_bytes must be >= 0, got {capacity_bytes}")
        # Set before the first table: lets reclaim() give freed pages back to the file system.
        con.execute("PRAGMA auto_vacuum = INCREMENTAL")
        con.execute("PRAGMA journal_mode = WAL")
        con.execute("BEGIN IMMEDIATE")
        try:
            for stmt in _SCHEMA.split(";"):
                if stmt.strip():
                    con.execute(stmt)
            con.execute("INSERT INTO budget VALUES (1, ?, 0)", (capacity_bytes,))
            con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise

    def close(self) -> None:
        """Close the connection (committed transitions are already durable)."""
        self._con.close()

    def __enter__(self) -> ProductStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ budget

    @property
    def capacity_bytes(self) -> int:
        """The payload budget in bytes."""
        return int(self._con.execute("SELECT capacity_bytes FROM budget").fetchone()[0])

    def usage(self) -> int:
        """Payload bytes held (every product not deleted)."""
        return int(self._con.execute("SELECT usage_bytes FROM budget").fetchone()[0])

    def free_bytes(self) -> int:
        """Bytes left in the budget (``capacity_bytes - usage()``)."""
        cap, use = self._con.execute("SELECT capacity_bytes, usage_bytes FROM budget").fetchone()
        return int(cap - use)

    def set_capacity(self, capacity_bytes: int) -> None:
        """Change the budget; refused below the current usage (nothing may be dropped)."""
        capacity_bytes = _validate.count("capacity_bytes", capacity_bytes)
        with self._write() as cur:
            use = cur.execute("SELECT usage_bytes FROM budget").fetchone()[0]
            if capacity_bytes < use:
                raise InputError(
                    f"{self.path}: capacity {capacity_bytes} bytes is below the usage {use}"
                )
            cur.execute("UPDATE budget SET capacity_bytes = ?", (capacity_bytes,))

    def reclaim(self) -> int:
        """Give the pages freed by deletions back to the file system; returns pages freed.

        The write-ahead log is checkpointed into the file and truncated too, so the file
        and its log together shrink to what the store holds.
        """
        self._check_writable()
        before = self._con.execute("PRAGMA freelist_count").fetchone()[0]
        self._con.executescript("PRAGMA incremental_vacuum;")  # stepped to the end
        after = self._con.execute("PRAGMA freelist_count").fetchone()[0]
        self._con.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
        return int(before - after)

    # ------------------------------------------------------------------ transactions

    def _check_writable(self) -> None:
        if self.readonly:
            raise StoreError(f"{self.path}: the store is open read-only")

    @contextlib.contextmanager
    def _write(self, pid: str | None = None) -> Iterator[sqlite3.Cursor]:
        """One transaction; after its commit, refresh the cached summary of ``pid``."""
        self._check_writable()
        cur = self._con.cursor()
        cur.execute("BEGIN IMMEDIATE")
        try:
            yield cur
        except BaseException:
            cur.execute("ROLLBACK")
            raise
        cur.execute("COMMIT")
        if pid is not None and self._cache is not None:
            row = cur.execute(
                f"SELECT {_SUMMARY_COLS} FROM products WHERE product_id = ?", (pid,)
            ).fetchone()
            if row is not None:
                cache = self._cache
                if pid not in cache and cache and pid < next(reversed(cache)):
                    self._cache_sorted = False
                cache[pid] = _summary_from_row(row)

    def _summaries(self) -> dict[str, ProductSummary]:
        """The cached summaries by id, in id order (loaded or reloaded when needed)."""
        version = self._con.execute("PRAGMA data_version").fetchone()[0]
        if self._cache is None or version != self._cache_version:
            rows = self._con.execute(
                f"SELECT {_SUMMARY_COLS} FROM products ORDER BY product_id"
            ).fetchall()
            try:
                self._cache = {r[0]: _summary_from_row(r) for r in rows}
            except (KeyError, ValueError) as exc:
                raise self._corrupt(exc) from None
            self._cache_version = version
            self._cache_sorted = True
        elif not self._cache_sorted:
            self._cache = dict(sorted(self._cache.items()))
            self._cache_sorted = True
        return self._cache

    @staticmethod
    def _event(
        cur: sqlite3.Cursor,
        pid: str,
        t_utc: str,
        action: str,
        from_state: ProductState | None,
        to_state: ProductState,
        size: int,
        confirmed: int,
        reason: str,
        detail: Mapping[str, Any] | None = None,
        op_key: str | None = None,
    ) -> None:
        if (from_state, to_state) not in TRANSITIONS[action]:
            raise IllegalTransition(
                f"{pid}: {action} is not allowed from state "
                f"{from_state.value if from_state else None} to {to_state.value}"
            )
        cur.execute(
            "INSERT INTO events (product_id, t_utc, action, from_state, to_state, size, "
            "confirmed_bytes, reason, detail, op_key) VALUES (?,?,?,?,?,?,?,?,?,?)",
            (
                pid,
                t_utc,
                action,
                from_state.value if from_state else None,
                to_state.value,
                size,
                confirmed,
                reason,
                json.dumps(dict(detail or {}), sort_keys=True),
                op_key,
            ),
        )

    def _row(self, cur: sqlite3.Cursor, pid: str) -> ProductRecord:
        r = cur.execute(f"SELECT {_RECORD_COLS} FROM products WHERE product_id = ?", (pid,))
        row = r.fetchone()
        if row is None:
            raise UnknownProduct(f"{self.path}: no product {pid!r}")
        try:
            return _record_from_row(row)
        except (KeyError, ValueError) as exc:
            raise self._corrupt(exc) from None

    def _corrupt(self, exc: Exception) -> StoreError:
        return StoreError(f"{self.path}: unreadable product row ({exc!r}); run ilp store check")

    def _replayed(self, cur: sqlite3.Cursor, pid: str, op_key: str | None) -> bool:
        """Whether ``op_key`` was already applied (then the call is a no-op)."""
        if op_key is None:
            return False
        row = cur.execute("SELECT product_id FROM events WHERE op_key = ?", (op_key,)).fetchone()
        if row is None:
            return False
        if row[0] != pid:
            raise InputError(f"op_key {op_key!r} was used for product {row[0]!r}, not {pid!r}")
        return True

    def _add_usage(self, cur: sqlite3.Cursor, pid: str, delta: int) -> None:
        cap, use = cur.execute("SELECT capacity_bytes, usage_bytes FROM budget").fetchone()
        if delta > 0 and use + delta > cap:
            raise StoreFull(
                f"{self.path}: store full: {pid!r} needs {delta} more bytes, "
                f"{cap - use} free of {cap}"
            )
        cur.execute("UPDATE budget SET usage_bytes = ?", (use + delta,))

    # ------------------------------------------------------------------ life cycle

    def put(
        self,
        product_id: str,
        kind: str,
        payload: bytes,
        *,
        frame: int,
        created_utc: str,
        priority: float,
        meta: Mapping[str, Any] | None = None,
        reason: str = "acquired",
    ) -> PutResult:
        """Store a new product in state ``acquired`` (idempotent for replays).

        Parameters
        ----------
        product_id : str
            Deterministic id, e.g. ``"frame-00012/l0"``.
        kind : str
            One of :data:`KINDS`.
        payload : bytes
            The raw product (a 16-bit PNG, raw array bytes, JSON...); non-empty.
        frame : int
            Frame index (>= 0).
        created_utc : str
            Simulated UTC of acquisition, ISO 8601.
        priority : float
            Finite science value; higher goes first.
        meta : mapping, optional
            JSON-serialisable metadata.
        reason : str
            Logged with the event.

        Returns
        -------
        PutResult
            ``status`` tells a new product from a replay (``existing``) and from an id already
            used for other bytes (``conflict``: the stored bytes are kept, never overwritten,
            and the attempt is logged as a ``put_conflict`` event).

        Raises
        ------
        StoreFull
            The payload does not fit the budget (nothing stored; free space and retry).
        InputError
            A bad argument (the message names it).
        """
        pid = self._check_id(product_id)
        if kind not in KINDS:
            raise InputError(f"{pid}: kind must be one of {', '.join(KINDS)}, got {kind!r}")
        if not isinstance(payload, bytes | bytearray | memoryview):
            raise InputError(f"{pid}: payload must be bytes, got {type(payload).__name__}")
        data = bytes(payload)
        if not data:
            raise InputError(f"{pid}: empty payload")
        _validate.count(f"{pid}: frame", frame)
        _validate.finite(f"{pid}: priority", priority)
        _check_time(created_utc, f"{pid}: created_utc")
        try:
            meta_json = json.dumps(dict(meta or {}), sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{pid}: meta is not JSON-serialisable ({exc})") from None
        digest = _sha(data)
        with self._write(pid) as cur:
            row = cur.execute(
                "SELECT original_sha256 FROM products WHERE product_id = ?", (pid,)
            ).fetchone()
            if row is not None:
                rec = self._row(cur, pid)
                if row[0] == digest:
                    return PutResult(rec, "existing")
                self._event(
                    cur, pid, created_utc, "put_conflict", rec.state, rec.state, rec.size,
                    rec.confirmed_bytes, "put again with other bytes; stored bytes kept",
                    {"offered_sha256": digest, "offered_size": len(data)},
                )  # fmt: skip
                return PutResult(rec, "conflict")
            self._add_usage(cur, pid, len(data))
            cur.execute(
                f"INSERT INTO products ({_RECORD_COLS}, n_layers) VALUES "
                "(?,?,?,?,?,?,?,?,'[]',0,0,0,0,0,0,?,?,'raw',?,?,NULL,0)",
                (
                    pid, kind, int(frame), created_utc, float(priority), _S.ACQUIRED.value,
                    len(data), digest, created_utc, meta_json, len(data), digest,
                ),
            )  # fmt: skip
            cur.execute("INSERT INTO payloads VALUES (?, ?)", (pid, data))
            self._event(
                cur, pid, created_utc, "put", None, _S.ACQUIRED, len(data), 0, reason,
                {"kind": kind, "frame": int(frame), "priority": float(priority)},
            )  # fmt: skip
            return PutResult(self._row(cur, pid), "stored")

    def encode(
        self,
        product_id: str,
        codestream: bytes | None = None,
        layer_ends: Sequence[int] | None = None,
        *,
        t_utc: str,
        encoding: str = "j2k",
        reason: str = "encoded",
        op_key: str | None = None,
    ) -> ProductRecord:
        """Replace the raw payload by its encoded form: ``acquired -> encoded``.

        Parameters
        ----------
        product_id : str
            The product.
        codestream : bytes, optional
            The encoded payload (a JPEG 2000 codestream with quality layers). None keeps the
            stored bytes as the final form (metadata, poses), as one layer, ``encoding="raw"``.
        layer_ends : sequence of int, optional
            Byte offset where each quality layer ends, increasing, the last at most the
            codestream's length. None: one layer, the whole codestream.
        t_utc : str
            Simulated UTC, ISO 8601.
        encoding : str
            Name of the encoding, logged in the row.
        reason, op_key : str
            See the class docstring.

        Raises
        ------
        IllegalTransition
            The product is not ``acquired``.
        StoreFull
            The codestream is larger than the raw bytes and the budget cannot hold the growth.
        """
        pid = self._check_id(product_id)
        _check_time(t_utc, f"{pid}: t_utc")
        data = None if codestream is None else bytes(codestream)
        if data is not None and not data:
            raise InputError(f"{pid}: empty codestream")
        with self._write(pid) as cur:
            rec = self._row(cur, pid)
            if self._replayed(cur, pid, op_key):
                return rec
            if data is None:
                data = self._payload(cur, pid)
                encoding = "raw" if layer_ends is None else encoding
            ends = _check_layer_ends(
                [len(data)] if layer_ends is None else layer_ends, len(data), pid
            )
            self._event(
                cur, pid, t_utc, "encode", rec.state, _S.ENCODED, len(data), 0, reason,
                {"encoding": encoding, "bytes_before": rec.size, "layers": len(ends)}, op_key,
            )  # fmt: skip
            self._add_usage(cur, pid, len(data) - rec.size)
            cur.execute("UPDATE payloads SET data = ? WHERE product_id = ?", (data, pid))
            cur.execute(
                "UPDATE products SET state = ?, size = ?, sha256 = ?, layer_ends = ?, "
                "n_layers = ?, encoded_layers = ?, encoding = ?, updated_utc = ? "
                "WHERE product_id = ?",
                (
                    _S.ENCODED.value, len(data), _sha(data), json.dumps(ends), len(ends),
                    len(ends), encoding, t_utc, pid,
                ),
            )  # fmt: skip
            return self._row(cur, pid)

    def truncate_layers(
        self,
        product_id: str,
        keep_layers: int,
        *,
        t_utc: str,
        reason: str = "memory pressure",
        op_key: str | None = None,
    ) -> ProductRecord:
        """Cut the stored codestream to its first ``keep_layers`` quality layers.

        The quality given up (layers and bytes) is added to the row and logged as a
        ``truncate`` event. Allowed in ``encoded``, ``queued`` and ``confirmed``, never below the
        confirmed prefix and never while ``sent`` (bytes in flight). Keeping as many layers as
        are held, or more, changes nothing. A queued product whose cut leaves only confirmed
        bytes becomes ``confirmed`` (deletable).

        Raises
        ------
        IllegalTransition
            The state does not allow it, or the cut would go below the confirmed bytes.
        InputError
            ``keep_layers`` < 1.
        """
        pid = self._check_id(product_id)
        _check_time(t_utc, f"{pid}: t_utc")
        keep = _validate.positive_int(f"{pid}: keep_layers", keep_layers)
        with self._write(pid) as cur:
            rec = self._row(cur, pid)
            if self._replayed(cur, pid, op_key):
                return rec
            if rec.state not in _TRUNCATABLE:
                raise IllegalTransition(f"{pid}: truncate is not allowed in state {rec.state}")
            if keep >= rec.n_layers:
                return rec
            new_size = rec.layer_ends[keep - 1]
            if new_size < rec.confirmed_bytes:
                raise IllegalTransition(
                    f"{pid}: keeping {keep} layers ({new_size} bytes) would cut into the "
                    f"{rec.confirmed_bytes} confirmed bytes"
                )
            queued = min(rec.queued_bytes, new_size)
            to = rec.state
            if rec.state is _S.QUEUED and queued <= rec.confirmed_bytes:
                to = _S.CONFIRMED
                queued = 0
            data = self._payload(cur, pid)[:new_size]
            dropped = rec.n_layers - keep
            self._event(
                cur, pid, t_utc, "truncate", rec.state, to, new_size, rec.confirmed_bytes,
                reason,
                {"layers_kept": keep, "layers_dropped": dropped, "bytes_before": rec.size},
                op_key,
            )  # fmt: skip
            self._add_usage(cur, pid, new_size - rec.size)
            cur.execute("UPDATE payloads SET data = ? WHERE product_id = ?", (data, pid))
            cur.execute(
                "UPDATE products SET state = ?, size = ?, sha256 = ?, layer_ends = ?, "
                "n_layers = ?, layers_dropped = layers_dropped + ?, "
                "bytes_dropped = bytes_dropped + ?, queued_bytes = ?, "
                "sent_bytes = min(sent_bytes, ?), updated_utc = ? WHERE product_id = ?",
                (
                    to.value, new_size, _sha(data), json.dumps(list(rec.layer_ends[:keep])), keep,
                    dropped, rec.size - new_size, queued, new_size, t_utc, pid,
                ),
            )  # fmt: skip
            return self._row(cur, pid)

    def queue(
        self,
        product_id: str,
        *,
        t_utc: str,
        layers: int | None = None,
        n_bytes: int | None = None,
        reason: str = "planned",
        op_key: str | None = None,
    ) -> ProductRecord:
        """Put the product on this pass's downlink list: ``-> queued``.

        Parameters
        ----------
        product_id : str
            The product (``encoded``, ``queued``, ``sent``, or ``confirmed`` with bytes left).
        t_utc : str
            Simulated UTC, ISO 8601.
        layers, n_bytes : int, optional
            The prefix to have sent by the end of the pass: the first ``layers`` quality layers,
            or ``n_bytes`` bytes (at most one of the two; neither: the whole payload). It must
            reach beyond the confirmed bytes.
        reason, op_key : str
            See the class docstring.
        """
        pid = self._check_id(product_id)
        _check_time(t_utc, f"{pid}: t_utc")
        if layers is not None and n_bytes is not None:
            raise InputError(f"{pid}: give layers or n_bytes, not both")
        layers = None if layers is None else _validate.count(f"{pid}: layers", layers)
        n_bytes = None if n_bytes is None else _validate.count(f"{pid}: n_bytes", n_bytes)
        with self._write(pid) as cur:
            rec = self._row(cur, pid)
            if self._replayed(cur, pid, op_key):
                return rec
            if rec.state not in (_S.ENCODED, _S.QUEUED, _S.SENT, _S.CONFIRMED):
                raise IllegalTransition(f"{pid}: queue is not allowed in state {rec.state}")
            if layers is not None:
                if not 1 <= layers <= rec.n_layers:
                    raise InputError(f"{pid}: layers must be 1..{rec.n_layers}, got {layers}")
                target = rec.layer_ends[layers - 1]
            elif n_bytes is not None:
                if not 0 < n_bytes <= rec.size:
                    raise InputError(f"{pid}: n_bytes must be 1..{rec.size}, got {n_bytes}")
                target = int(n_bytes)
            else:
                target = rec.size
            if target <= rec.confirmed_bytes:
                raise IllegalTransition(
                    f"{pid}: nothing to send: the {target}-byte prefix is already confirmed "
                    f"({rec.confirmed_bytes} bytes)"
                )
            self._event(
                cur, pid, t_utc, "queue", rec.state, _S.QUEUED, rec.size, rec.confirmed_bytes,
                reason, {"queued_bytes": target}, op_key,
            )  # fmt: skip
            cur.execute(
                "UPDATE products SET state = ?, queued_bytes = ?, updated_utc = ? "
                "WHERE product_id = ?",
                (_S.QUEUED.value, target, t_utc, pid),
            )
            return self._row(cur, pid)

    def unqueue(
        self,
        product_id: str,
        *,
        t_utc: str,
        reason: str = "pass ended",
        op_key: str | None = None,
    ) -> ProductRecord:
        """Take a queued product off the list: back to ``encoded`` (or ``confirmed``)."""
        pid = self._check_id(product_id)
        _check_time(t_utc, f"{pid}: t_utc")
        with self._write(pid) as cur:
            rec = self._row(cur, pid)
            if self._replayed(cur, pid, op_key):
                return rec
            to = _S.CONFIRMED if rec.confirmed_bytes > 0 else _S.ENCODED
            self._event(
                cur, pid, t_utc, "unqueue", rec.state, to, rec.size, rec.confirmed_bytes,
                reason, {}, op_key,
            )  # fmt: skip
            cur.execute(
                "UPDATE products SET state = ?, queued_bytes = 0, updated_utc = ? "
                "WHERE product_id = ?",
                (to.value, t_utc, pid),
            )
            return self._row(cur, pid)

    def mark_sent(
        self,
        product_id: str,
        n_bytes: int,
        *,
        t_utc: str,
        reason: str = "transmitted",
        op_key: str | None = None,
    ) -> ProductRecord:
        """Record that the link has transmitted the first ``n_bytes``: ``queued|sent -> sent``.

        ``n_bytes`` is the prefix length sent so far (cumulative; it never goes back), at most
        the stored size.
        """
        pid = self._check_id(product_id)
        _check_time(t_utc, f"{pid}: t_utc")
        n_bytes = _validate.count(f"{pid}: n_bytes", n_bytes)
        with self._write(pid) as cur:
            rec = self._row(cur, pid)
            if self._replayed(cur, pid, op_key):
                return rec
            if not 0 < n_bytes <= rec.size:
                raise InputError(f"{pid}: n_bytes must be 1..{rec.size}, got {n_bytes}")
            sent = max(int(n_bytes), rec.sent_bytes)
            self._event(
                cur, pid, t_utc, "send", rec.state, _S.SENT, rec.size, rec.confirmed_bytes,
                reason, {"sent_bytes": sent}, op_key,
            )  # fmt: skip
            cur.execute(
                "UPDATE products SET state = ?, sent_bytes = ?, updated_utc = ? "
                "WHERE product_id = ?",
                (_S.SENT.value, sent, t_utc, pid),
            )
            return self._row(cur, pid)

    def confirm(
        self,
        product_id: str,
        n_bytes: int,
        sha256: str,
        *,
        t_utc: str,
        reason: str = "ground confirmed",
        op_key: str | None = None,
    ) -> ProductRecord:
        """The ground received the first ``n_bytes``, whose SHA-256 it gives: ``-> confirmed``.

        The digest is checked against the stored prefix. A confirmation of no more than what is
        already confirmed (a duplicate) changes nothing.

        Raises
        ------
        DigestMismatch
            The digest is not that of the stored prefix: nothing is marked; the refusal is
            logged as a ``confirm_refused`` event.
        IllegalTransition
            The product is not ``sent`` or ``confirmed``.
        InputError
            ``n_bytes`` beyond what was sent.
        """
        pid = self._check_id(product_id)
        _check_time(t_utc, f"{pid}: t_utc")
        n_bytes = _validate.count(f"{pid}: n_bytes", n_bytes)
        given = str(sha256).lower()
        with self._write(pid) as cur:
            rec = self._row(cur, pid)
            if self._replayed(cur, pid, op_key):
                return rec
            if rec.state not in (_S.SENT, _S.CONFIRMED):
                raise IllegalTransition(f"{pid}: confirm is not allowed in state {rec.state}")
            if not 0 < n_bytes <= rec.sent_bytes:
                raise InputError(
                    f"{pid}: confirmed {n_bytes} bytes but only {rec.sent_bytes} were sent"
                )
            if n_bytes <= rec.confirmed_bytes:
                return rec
            actual = _sha(self._payload(cur, pid)[:n_bytes])
            if actual != given:  # log the refusal (committed), then raise below
                self._event(
                    cur, pid, t_utc, "confirm_refused", rec.state, rec.state, rec.size,
                    rec.confirmed_bytes, "digest mismatch",
                    {"n_bytes": int(n_bytes), "given_sha256": given, "stored_sha256": actual},
                )  # fmt: skip
            else:
                self._event(
                    cur, pid, t_utc, "confirm", rec.state, _S.CONFIRMED, rec.size, int(n_bytes),
                    reason, {"sha256": given}, op_key,
                )  # fmt: skip
                cur.execute(
                    "UPDATE products SET state = ?, confirmed_bytes = ?, confirmed_sha256 = ?, "
                    "queued_bytes = 0, updated_utc = ? WHERE product_id = ?",
                    (_S.CONFIRMED.value, int(n_bytes), given, t_utc, pid),
                )
                return self._row(cur, pid)
        raise DigestMismatch(
            f"{pid}: the ground's SHA-256 of the first {n_bytes} bytes ({given}) is not the "
            f"stored prefix's ({actual}); not confirmed"
        )

    def set_priority(
        self,
        product_id: str,
        priority: float,
        *,
        t_utc: str,
        reason: str = "science assessment",
        op_key: str | None = None,
    ) -> ProductRecord:
        """Change a product's priority (its state, bytes and layers stay as they are).

        The science assessment of a frame ends a few frames after the frame was stored; its
        richness then replaces the provisional priority the frame was put with.

        Raises
        ------
        IllegalTransition
            The product is deleted.
        InputError
            The priority is not finite.
        """
        pid = self._check_id(product_id)
        _check_time(t_utc, f"{pid}: t_utc")
        _validate.finite(f"{pid}: priority", priority)
        with self._write(pid) as cur:
            rec = self._row(cur, pid)
            if self._replayed(cur, pid, op_key):
                return rec
            self._event(
                cur, pid, t_utc, "prioritise", rec.state, rec.state, rec.size,
                rec.confirmed_bytes, reason, {"from": rec.priority, "to": float(priority)},
                op_key,
            )  # fmt: skip
            cur.execute(
                "UPDATE products SET priority = ?, updated_utc = ? WHERE product_id = ?",
                (float(priority), t_utc, pid),
            )
            return self._row(cur, pid)

    def delete(
        self,
        product_id: str,
        *,
        t_utc: str,
        reason: str = "confirmed by ground",
        op_key: str | None = None,
    ) -> ProductRecord:
        """Remove the payload of a fully confirmed product; the row stays as ``deleted``.

        Raises
        ------
        IllegalTransition
            The product is not ``confirmed``, or not all its stored bytes are.
        """
        pid = self._check_id(product_id)
        _check_time(t_utc, f"{pid}: t_utc")
        with self._write(pid) as cur:
            rec = self._row(cur, pid)
            if self._replayed(cur, pid, op_key):
                return rec
            if rec.state is not _S.CONFIRMED or rec.confirmed_bytes != rec.size:
                raise IllegalTransition(
                    f"{pid}: delete needs all {rec.size} bytes confirmed; state {rec.state}, "
                    f"{rec.confirmed_bytes} bytes confirmed"
                )
            self._event(
                cur, pid, t_utc, "delete", rec.state, _S.DELETED, rec.size, rec.confirmed_bytes,
                reason, {}, op_key,
            )  # fmt: skip
            self._add_usage(cur, pid, -rec.size)
            cur.execute("DELETE FROM payloads WHERE product_id = ?", (pid,))
            cur.execute(
                "UPDATE products SET state = ?, updated_utc = ? WHERE product_id = ?",
                (_S.DELETED.value, t_utc, pid),
            )
            return self._row(cur, pid)

    # ------------------------------------------------------------------ reading

    @staticmethod
    def _check_id(product_id: str) -> str:
        if not isinstance(product_id, str) or not product_id or product_id != product_id.strip():
            raise InputError(f"product_id must be a non-empty string, got {product_id!r}")
        return product_id

    def _payload(self, cur: sqlite3.Cursor, pid: str) -> bytes:
        row = cur.execute("SELECT data FROM payloads WHERE product_id = ?", (pid,)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: product {pid!r} holds no payload")
        return bytes(row[0])

    def get(self, product_id: str) -> ProductRecord:
        """The product's full row (without payload).

        Raises
        ------
        UnknownProduct
            No such product.
        """
        return self._row(self._con.cursor(), product_id)

    def __contains__(self, product_id: object) -> bool:
        row = self._con.execute(
            "SELECT 1 FROM products WHERE product_id = ?", (product_id,)
        ).fetchone()
        return row is not None

    def payload(self, product_id: str, n_bytes: int | None = None) -> bytes:
        """The stored payload, or its first ``n_bytes`` (what the link sends).

        Raises
        ------
        StoreError
            The product was deleted.
        """
        data = self._payload(self._con.cursor(), self._check_id(product_id))
        return data if n_bytes is None else data[:n_bytes]

    def summaries(self, states: Sequence[ProductState | str] | None = None) -> list[ProductSummary]:
        """Every product's summary (no payload, no meta), ordered by id.

        The first call reads them all in one query; later calls answer from memory (kept
        current after each commit, reloaded when another connection has written), so the
        downlink planner can read 10,000 products at every pass. The summaries are immutable.

        Parameters
        ----------
        states : sequence of ProductState, optional
            Only products in these states.
        """
        rows = self._summaries().values()
        if states is None:
            return list(rows)
        wanted = {_S(s) for s in states}
        return [r for r in rows if r.state in wanted]

    def events(self, product_id: str | None = None) -> list[StoreEvent]:
        """The transitions log (of one product, or all), in commit order."""
        sql = (
            "SELECT seq, product_id, t_utc, action, from_state, to_state, size, confirmed_bytes,"
            " reason, detail, op_key FROM events"
        )
        if product_id is None:
            rows = self._con.execute(sql + " ORDER BY seq").fetchall()
        else:
            rows = self._con.execute(
                sql + " WHERE product_id = ? ORDER BY seq", (product_id,)
            ).fetchall()
        return [
            StoreEvent(
                r[0],
                r[1],
                r[2],
                r[3],
                _S(r[4]) if r[4] else None,
                _STATE_OF[r[5]],
                r[6],
                r[7],
                r[8],
                json.loads(r[9]),
                r[10],
            )
            for r in rows
        ]

    # ------------------------------------------------------------------ integrity

    def check(self, *, verify_payloads: bool = True) -> list[StoreProblem]:
        """Every integrity problem of the store (an empty list: the store is sound).

        Checks SQLite's ``PRAGMA integrity_check``, the schema version, each row (known state
        and kind, payload present exactly when not deleted, its size and SHA-256, layer ends
        increasing within the size, confirmed <= sent <= size, the confirmed prefix's digest,
        deleted only when fully confirmed), the events (each product's log starts with its put,
        chains from state to state along :data:`TRANSITIONS`, ends in the row's state, size and
        confirmed bytes; confirmed bytes never go back; no event of an unknown product), and
        the budget (recorded usage equals the payload bytes held, within the capacity).

        Parameters
        ----------
        verify_payloads : bool
            Hash every payload (the slow part: about the speed of SHA-256 over the bytes).
        """
        problems: list[StoreProblem] = []
        con = self._con
        try:
            integrity = [r[0] for r in con.execute("PRAGMA integrity_check")]
        except sqlite3.DatabaseError as exc:
            return [StoreProblem(None, f"SQLite cannot read the file: {exc}")]
        if integrity != ["ok"]:
            problems += [StoreProblem(None, f"SQLite integrity_check: {m}") for m in integrity]
        version = con.execute("PRAGMA user_version").fetchone()[0]
        if version != SCHEMA_VERSION:
            problems.append(
                StoreProblem(None, f"unknown schema version {version} (expected {SCHEMA_VERSION})")
            )
            return problems
        try:
            problems += self._check_rows(verify_payloads)
        except (sqlite3.DatabaseError, ValueError, TypeError) as exc:
            problems.append(StoreProblem(None, f"unreadable store contents: {exc}"))
        return problems

    def _check_rows(self, verify_payloads: bool) -> list[StoreProblem]:
        con = self._con
        problems: list[StoreProblem] = []

        def bad(pid: str | None, what: str) -> None:
            problems.append(StoreProblem(pid, what))

        states = {s.value for s in _ALL_STATES}
        rows: dict[str, tuple[Any, ...]] = {}
        held = 0
        for r in con.execute(
            "SELECT p.product_id, p.kind, p.state, p.size, p.sha256, p.layer_ends, p.n_layers, "
            "p.queued_bytes, p.sent_bytes, p.confirmed_bytes, p.confirmed_sha256, "
            "p.encoded_layers, p.layers_dropped, "
            + ("CAST(y.data AS BLOB)" if verify_payloads else "length(CAST(y.data AS BLOB))")
            + ", y.product_id IS NOT NULL, typeof(y.data) FROM products p "
            "LEFT JOIN payloads y ON y.product_id = p.product_id"
        ):
            pid, kind, state, size, sha, ends_json, n_layers, queued, sent, conf = r[:10]
            conf_sha, enc_layers, dropped, data, has_payload, data_type = r[10:]
            rows[pid] = (state, size, conf)
            if kind not in KINDS:
                bad(pid, f"unknown kind {kind!r}")
            if state not in states:
                bad(pid, f"unknown state {state!r}")
                continue
            if not isinstance(size, int) or size <= 0:
                bad(pid, f"size {size!r} is not a positive byte count")
                continue
            deleted = state == _S.DELETED
            if deleted and has_payload:
                bad(pid, "deleted but its payload is still stored")
            if not deleted and not has_payload:
                bad(pid, f"state {state} but no payload stored")
            if has_payload and data_type != "blob":
                bad(pid, f"payload is stored as {data_type}, not as a BLOB")
            if has_payload:
                n = len(data) if verify_payloads else data
                if not deleted:
                    held += int(n)
                if n != size:
                    bad(pid, f"payload holds {n} bytes, the row says {size}")
                elif verify_payloads and _sha(bytes(data)) != sha:
                    bad(pid, "payload SHA-256 does not match the row's (corrupted payload)")
                elif verify_payloads and conf > 0 and _sha(bytes(data[:conf])) != conf_sha:
                    bad(pid, f"SHA-256 of the {conf} confirmed bytes is not the recorded one")
            try:
                ends = json.loads(ends_json)
                if not isinstance(ends, list) or not all(isinstance(e, int) for e in ends):
                    raise ValueError(ends_json)
            except ValueError:
                bad(pid, f"layer_ends is not a list of integers: {ends_json!r}")
                ends = []
            if any(b <= a for a, b in itertools.pairwise(ends)) or (ends and ends[0] <= 0):
                bad(pid, f"layer_ends not increasing: {ends}")
            if ends and ends[-1] > size:
                bad(pid, f"layer_ends {ends} reach beyond the size {size}")
            if n_layers != len(ends):
                bad(pid, f"n_layers {n_layers} but {len(ends)} layer ends")
            if enc_layers != len(ends) + dropped:
                bad(pid, f"encoded_layers {enc_layers} != {len(ends)} held + {dropped} dropped")
            if state == _S.ACQUIRED and (ends or sent or conf or queued):
                bad(pid, "acquired but carries layers or downlink progress")
            if state != _S.ACQUIRED and not ends:
                bad(pid, f"state {state} but no layer ends (never encoded)")
            if not 0 <= conf <= sent <= size:
                bad(pid, f"confirmed {conf} <= sent {sent} <= size {size} does not hold")
            if conf > 0 and conf_sha is None:
                bad(pid, f"{conf} bytes confirmed without a digest")
            if state in (_S.CONFIRMED, _S.DELETED) and conf <= 0:
                bad(pid, f"state {state} without any confirmed bytes")
            if deleted and conf != size:
                bad(pid, f"deleted with {conf} of {size} bytes confirmed")
            if state == _S.QUEUED and not conf < queued <= size:
                bad(pid, f"queued for {queued} bytes with {conf} confirmed of {size}")
            if state == _S.SENT and sent <= 0:
                bad(pid, "sent with no bytes sent")

        last: dict[str, tuple[str, int, int, int]] = {}  # state, size, confirmed, max confirmed
        for seq, pid, action, frm, to, size, conf in con.execute(
            "SELECT seq, product_id, action, from_state, to_state, size, confirmed_bytes "
            "FROM events ORDER BY product_id, seq"
        ):
            prev = last.get(pid)
            edges = TRANSITIONS.get(action)
            try:
                edge = (_S(frm) if frm is not None else None, _S(to))
            except ValueError:
                bad(pid, f"event {seq}: unknown state in {frm!r} -> {to!r}")
                continue
            if edges is None:
                bad(pid, f"event {seq}: unknown action {action!r}")
            elif edge not in edges:
                bad(pid, f"event {seq}: {action} {frm} -> {to} is not a legal transition")
            if prev is None:
                if action != "put":
                    bad(pid, f"event {seq}: the log starts with {action}, not put")
            else:
                if frm != prev[0]:
                    bad(pid, f"event {seq}: {action} from {frm} but the product was {prev[0]}")
                if action not in _SIZE_ACTIONS and size != prev[1]:
                    bad(pid, f"event {seq}: {action} changed the size {prev[1]} -> {size}")
                if conf < prev[3]:
                    bad(pid, f"event {seq}: confirmed bytes went back {prev[3]} -> {conf}")
            if action == "delete" and conf != size:
                bad(pid, f"event {seq}: deleted with {conf} of {size} bytes confirmed")
            last[pid] = (to, size, conf, max(conf, prev[3] if prev else 0))
        for pid, (state, size, conf) in rows.items():
            ev = last.get(pid)
            if ev is None:
                bad(pid, "no events logged")
            elif (ev[0], ev[1], ev[2]) != (state, size, conf):
                bad(
                    pid,
                    f"the row (state {state}, size {size}, confirmed {conf}) is not where its "
                    f"events lead (state {ev[0]}, size {ev[1]}, confirmed {ev[2]})",
                )
        for pid in last.keys() - rows.keys():
            bad(pid, "events logged for a product not in the store")
        for (pid,) in con.execute(
            "SELECT product_id FROM payloads WHERE product_id NOT IN "
            "(SELECT product_id FROM products)"
        ):
            bad(pid, "payload of a product not in the store")

        budget = con.execute("SELECT capacity_bytes, usage_bytes FROM budget").fetchall()
        if len(budget) != 1:
            bad(None, f"budget table has {len(budget)} rows, expected 1")
        else:
            cap, use = budget[0]
            if use != held:
                bad(None, f"recorded usage {use} bytes, payloads held {held}")
            if held > cap:
                bad(None, f"usage {held} bytes is over the capacity {cap}")
        return problems

    def inspect(self, top: int = 10) -> StoreInspection:
        """Contents by state and kind, counts, bytes, usage against capacity, the queue's top."""
        con = self._con
        by_state = {s.value: {"count": 0, "bytes": 0} for s in _ALL_STATES}
        by_kind: dict[str, dict[str, int]] = {}
        for kind, state, count, nbytes in con.execute(
            "SELECT kind, state, count(*), sum(size) FROM products GROUP BY kind, state"
        ):
            slot = by_state.setdefault(state, {"count": 0, "bytes": 0})
            slot["count"] += count
            slot["bytes"] += int(nbytes or 0)
            by_kind.setdefault(kind, {})[state] = count
        n, oldest, newest, ldrop, bdrop = con.execute(
            "SELECT count(*), min(created_utc), max(created_utc), "
            "coalesce(sum(layers_dropped), 0), coalesce(sum(bytes_dropped), 0) FROM products"
        ).fetchone()
        queue = [
            {
                "product_id": r[0],
                "kind": r[1],
                "priority": r[2],
                "queued_bytes": r[3],
                "confirmed_bytes": r[4],
                "size": r[5],
            }
            for r in con.execute(
                "SELECT product_id, kind, priority, queued_bytes, confirmed_bytes, size "
                "FROM products WHERE state = 'queued' ORDER BY priority DESC, product_id LIMIT ?",
                (top,),
            )
        ]
        cap, use = con.execute("SELECT capacity_bytes, usage_bytes FROM budget").fetchone()
        return StoreInspection(
            path=str(self.path),
            schema_version=int(con.execute("PRAGMA user_version").fetchone()[0]),
            capacity_bytes=int(cap),
            usage_bytes=int(use),
            products=int(n),
            events=int(con.execute("SELECT count(*) FROM events").fetchone()[0]),
            by_state=by_state,
            by_kind=by_kind,
            layers_dropped=int(ldrop),
            bytes_dropped=int(bdrop),
            oldest_utc=oldest,
            newest_utc=newest,
            queue_top=queue,
        )


def check_store(path: str | Path, *, verify_payloads: bool = True) -> list[StoreProblem]:
    """Open a store read-only and return its integrity problems (see ProductStore.check).

    Raises
    ------
    StoreFileError
        The file is missing, not SQLite, or not an ILP store.
    """
    with ProductStore.open_readonly(path) as store:
        return store.check(verify_payloads=verify_payloads)


def inspect_store(path: str | Path, top: int = 10) -> StoreInspection:
    """Open a store read-only and report its contents (see ProductStore.inspect).

    Raises
    ------
    StoreFileError
        The file is missing, not SQLite, not an ILP store, or of an unknown schema version.
    """
    path = Path(path)
    with ProductStore.open_readonly(path) as store:
        version = store._con.execute("PRAGMA user_version").fetchone()[0]
        if version != SCHEMA_VERSION:
            raise StoreFileError(
                f"{path}: store schema version {version}, this ILP reads {SCHEMA_VERSION}"
            )
        try:
            return store.inspect(top)
        except sqlite3.DatabaseError as exc:
            raise StoreFileError(f"{path}: cannot read the store ({exc})") from None
