"""The on-board product store: life cycle, refusals, budget, integrity checks, kill -9, CLI."""

from __future__ import annotations

import doctest
import hashlib
import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

import ilp.onboard.store as store_mod
from ilp.cli import main
from ilp.errors import IlpError, InputError
from ilp.onboard.store import (
    TRANSITIONS,
    DigestMismatch,
    IllegalTransition,
    ProductState,
    ProductStore,
    PutResult,
    StoreError,
    StoreFileError,
    StoreFull,
    UnknownProduct,
    check_store,
    inspect_store,
)

S = ProductState
T0 = "2030-06-01T12:00:00Z"


def t(i: int) -> str:
    return f"2030-06-01T12:{i // 60 % 60:02d}:{i % 60:02d}Z"


def sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def codestream(seed: int, ends: list[int]) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, ends[-1], dtype=np.uint8).tobytes()


ENDS = [400, 1000, 2500]


@pytest.fixture
def path(tmp_path: Path) -> Path:
    return tmp_path / "store.sqlite"


@pytest.fixture
def store(path: Path) -> Iterator[ProductStore]:
    with ProductStore.open(path, capacity_bytes=100_000, synchronous="NORMAL") as s:
        yield s


def put_image(
    s: ProductStore, pid: str, n: int = 3000, priority: float = 1.0, frame: int = 0
) -> PutResult:
    raw = bytes(np.random.default_rng(len(pid) + n).integers(0, 256, n, dtype=np.uint8))
    return s.put(pid, "image", raw, frame=frame, created_utc=T0, priority=priority, meta={"l": 0})


def encoded(s: ProductStore, pid: str, seed: int = 1, priority: float = 1.0) -> bytes:
    put_image(s, pid, priority=priority)
    cs = codestream(seed, ENDS)
    s.encode(pid, cs, ENDS, t_utc=t(1))
    return cs


def test_doctest_example_runs() -> None:
    result = doctest.testmod(store_mod)
    assert result.attempted > 0 and result.failed == 0


def test_life_cycle_end_to_end(store: ProductStore) -> None:
    raw = put_image(store, "frame-00012/l0", frame=12).record
    assert raw.state is S.ACQUIRED and raw.size == 3000 and raw.layer_ends == ()
    assert raw.meta == {"l": 0} and raw.frame == 12
    cs = codestream(7, ENDS)
    rec = store.encode("frame-00012/l0", cs, ENDS, t_utc=t(1))
    assert (rec.state, rec.size, rec.sha256, rec.layer_ends) == (
        S.ENCODED,
        2500,
        sha(cs),
        (400, 1000, 2500),
    )
    assert store.payload("frame-00012/l0") == cs and store.usage() == 2500
    # Pass 1: two layers out of three.
    rec = store.queue("frame-00012/l0", t_utc=t(2), layers=2)
    assert rec.state is S.QUEUED and rec.queued_bytes == 1000
    store.mark_sent("frame-00012/l0", 600, t_utc=t(3))
    rec = store.mark_sent("frame-00012/l0", 1000, t_utc=t(4))
    assert rec.state is S.SENT and rec.sent_bytes == 1000
    rec = store.confirm("frame-00012/l0", 1000, sha(cs[:1000]), t_utc=t(5))
    assert rec.state is S.CONFIRMED and rec.confirmed_bytes == 1000
    with pytest.raises(IllegalTransition, match="1000 bytes confirmed"):
        store.delete("frame-00012/l0", t_utc=t(6))
    # Pass 2: the last layer.
    rec = store.queue("frame-00012/l0", t_utc=t(7))
    assert rec.state is S.QUEUED and rec.queued_bytes == 2500 and rec.confirmed_bytes == 1000
    store.mark_sent("frame-00012/l0", 2500, t_utc=t(8))
    store.confirm("frame-00012/l0", 2500, sha(cs), t_utc=t(9))
    rec = store.delete("frame-00012/l0", t_utc=t(10))
    assert rec.state is S.DELETED and rec.sha256 == sha(cs) and rec.confirmed_bytes == 2500
    assert store.usage() == 0 and store.free_bytes() == 100_000
    with pytest.raises(StoreError, match="no payload"):
        store.payload("frame-00012/l0")
    actions = [(e.action, e.from_state, e.to_state) for e in store.events("frame-00012/l0")]
    assert actions == [
        ("put", None, S.ACQUIRED),
        ("encode", S.ACQUIRED, S.ENCODED),
        ("queue", S.ENCODED, S.QUEUED),
        ("send", S.QUEUED, S.SENT),
        ("send", S.SENT, S.SENT),
        ("confirm", S.SENT, S.CONFIRMED),
        ("queue", S.CONFIRMED, S.QUEUED),
        ("send", S.QUEUED, S.SENT),
        ("confirm", S.SENT, S.CONFIRMED),
        ("delete", S.CONFIRMED, S.DELETED),
    ]
    assert [e.t_utc for e in store.events("frame-00012/l0")][-1] == t(10)
    assert store.check() == []


def test_raw_products_encode_as_one_layer(store: ProductStore) -> None:
    body = json.dumps({"lat": 1.5, "lon": -3.0}).encode()
    store.put("frame-00001/pose", "pose", body, frame=1, created_utc=T0, priority=5.0)
    rec = store.encode("frame-00001/pose", t_utc=t(1))
    assert rec.encoding == "raw" and rec.layer_ends == (len(body),) and rec.sha256 == sha(body)
    assert store.check() == []


def _snapshot(s: ProductStore, pid: str) -> tuple[object, int]:
    return s.get(pid), len(s.events())


@pytest.mark.parametrize(
    ("setup", "call"),
    [
        ("encoded", lambda s, p: s.encode(p, b"xyz", t_utc=t(5))),
        ("acquired", lambda s, p: s.queue(p, t_utc=t(5))),
        ("encoded", lambda s, p: s.mark_sent(p, 10, t_utc=t(5))),
        ("queued", lambda s, p: s.confirm(p, 10, "00", t_utc=t(5))),
        ("encoded", lambda s, p: s.delete(p, t_utc=t(5))),
        ("sent", lambda s, p: s.delete(p, t_utc=t(5))),
        ("encoded", lambda s, p: s.unqueue(p, t_utc=t(5))),
        ("sent", lambda s, p: s.truncate_layers(p, 1, t_utc=t(5))),
        ("acquired", lambda s, p: s.truncate_layers(p, 1, t_utc=t(5))),
    ],
)
def test_illegal_transitions_are_refused_and_change_nothing(
    store: ProductStore, setup: str, call: Callable[[ProductStore, str], object]
) -> None:
    pid = "frame-00000/l1"
    if setup == "acquired":
        put_image(store, pid)
    else:
        cs = encoded(store, pid)
        if setup in ("queued", "sent"):
            store.queue(pid, t_utc=t(2))
        if setup == "sent":
            store.mark_sent(pid, len(cs), t_utc=t(3))
    before = _snapshot(store, pid)
    with pytest.raises(IllegalTransition):
        call(store, pid)
    assert _snapshot(store, pid) == before
    assert store.check() == []


def test_transition_table_is_explicit() -> None:
    states = set(S)
    for action, edges in TRANSITIONS.items():
        for frm, to in edges:
            assert frm is None or frm in states, action
            assert to in states, action
    assert (S.CONFIRMED, S.DELETED) in TRANSITIONS["delete"]
    assert all(frm is S.CONFIRMED for frm, _ in TRANSITIONS["delete"])
    # nothing leaves `deleted` except logs that change nothing
    leaving = {(a, f, to) for a, e in TRANSITIONS.items() for f, to in e if f is S.DELETED}
    assert {a for a, _, _ in leaving} <= {"put_conflict", "confirm_refused"}
    assert all(to is S.DELETED for _, _, to in leaving)


def test_confirm_with_wrong_digest_is_refused(store: ProductStore) -> None:
    cs = encoded(store, "frame-00003/l0")
    store.queue("frame-00003/l0", t_utc=t(2))
    store.mark_sent("frame-00003/l0", 2500, t_utc=t(3))
    wrong = sha(cs[:1000] + b"x")
    with pytest.raises(DigestMismatch, match="not confirmed"):
        store.confirm("frame-00003/l0", 1000, wrong, t_utc=t(4))
    rec = store.get("frame-00003/l0")
    assert rec.state is S.SENT and rec.confirmed_bytes == 0 and rec.confirmed_sha256 is None
    last = store.events("frame-00003/l0")[-1]
    assert last.action == "confirm_refused" and last.detail["given_sha256"] == wrong
    with pytest.raises(InputError, match="only 2500 were sent"):
        store.confirm("frame-00003/l0", 2600, sha(cs), t_utc=t(5))
    # the right digest of a prefix: accepted; a duplicate of a shorter one changes nothing
    store.confirm("frame-00003/l0", 1000, sha(cs[:1000]).upper(), t_utc=t(6))
    n = len(store.events())
    assert store.confirm("frame-00003/l0", 400, sha(cs[:400]), t_utc=t(7)).confirmed_bytes == 1000
    assert len(store.events()) == n
    assert store.check() == []


def test_put_is_idempotent_and_never_overwrites(store: ProductStore) -> None:
    first = put_image(store, "frame-00004/l0")
    assert first.status == "stored"
    n_events = len(store.events())
    again = put_image(store, "frame-00004/l0")
    assert again.status == "existing" and again.record == first.record
    assert len(store.events()) == n_events and store.usage() == 3000
    # replay after encoding: compared with the bytes put, not the codestream
    store.encode("frame-00004/l0", codestream(3, ENDS), ENDS, t_utc=t(1))
    assert put_image(store, "frame-00004/l0").status == "existing"
    other = store.put(
        "frame-00004/l0", "image", b"other bytes", frame=0, created_utc=T0, priority=1.0
    )
    assert other.status == "conflict"
    assert store.payload("frame-00004/l0") == codestream(3, ENDS)
    assert store.events("frame-00004/l0")[-1].action == "put_conflict"
    assert store.check() == []


def test_op_key_makes_a_replayed_transition_a_no_op(store: ProductStore) -> None:
    encoded(store, "a")
    encoded(store, "b")
    store.queue("a", t_utc=t(2), layers=1, op_key="pass-1/queue/a")
    n = len(store.events())
    rec = store.queue("a", t_utc=t(2), layers=3, op_key="pass-1/queue/a")
    assert rec.queued_bytes == 400 and len(store.events()) == n
    with pytest.raises(InputError, match="was used for product 'a'"):
        store.queue("b", t_utc=t(2), op_key="pass-1/queue/a")


def test_truncate_layers_records_the_quality_lost(store: ProductStore) -> None:
    cs = encoded(store, "frame-00005/l0")
    assert store.usage() == 2500
    rec = store.truncate_layers("frame-00005/l0", 1, t_utc=t(2))
    assert (rec.size, rec.layer_ends, rec.layers_dropped, rec.bytes_dropped) == (
        400,
        (400,),
        2,
        2100,
    )
    assert rec.encoded_layers == 3 and rec.sha256 == sha(cs[:400])
    assert store.payload("frame-00005/l0") == cs[:400] and store.usage() == 400
    ev = store.events("frame-00005/l0")[-1]
    assert ev.action == "truncate" and ev.reason == "memory pressure"
    assert ev.detail == {"layers_kept": 1, "layers_dropped": 2, "bytes_before": 2500}
    # keeping as many layers as held is a no-op
    n = len(store.events())
    assert store.truncate_layers("frame-00005/l0", 1, t_utc=t(3)).size == 400
    assert len(store.events()) == n
    with pytest.raises(InputError):
        store.truncate_layers("frame-00005/l0", 0, t_utc=t(3))
    assert store.check() == []


def test_set_priority_changes_only_the_priority_and_is_logged(store: ProductStore) -> None:
    cs = encoded(store, "frame-00007/image")
    before = store.get("frame-00007/image")
    rec = store.set_priority("frame-00007/image", 0.83, t_utc=t(3), op_key="science/7")
    assert rec.priority == 0.83 and store.summaries()[0].priority == 0.83
    assert (rec.state, rec.size, rec.layer_ends, rec.sha256) == (
        before.state, before.size, before.layer_ends, before.sha256,
    )  # fmt: skip
    assert store.payload("frame-00007/image") == cs
    ev = store.events("frame-00007/image")[-1]
    assert ev.action == "prioritise" and ev.detail == {"from": before.priority, "to": 0.83}
    n = len(store.events())
    store.set_priority("frame-00007/image", 0.1, t_utc=t(4), op_key="science/7")  # a replay
    assert store.get("frame-00007/image").priority == 0.83 and len(store.events()) == n
    for bad in (math.nan, math.inf):
        with pytest.raises(InputError, match="priority must be finite"):
            store.set_priority("frame-00007/image", bad, t_utc=t(4))
    with pytest.raises(UnknownProduct):
        store.set_priority("frame-00099/image", 0.5, t_utc=t(4))
    assert store.check() == []


def test_truncate_respects_the_confirmed_prefix_and_the_queue(store: ProductStore) -> None:
    cs = encoded(store, "p")
    store.queue("p", t_utc=t(2), layers=2)
    store.mark_sent("p", 1000, t_utc=t(3))
    store.confirm("p", 400, sha(cs[:400]), t_utc=t(4))  # only the first layer arrived
    store.queue("p", t_utc=t(5))
    rec = store.truncate_layers("p", 2, t_utc=t(6))
    assert rec.state is S.QUEUED and rec.queued_bytes == 1000 and rec.size == 1000
    rec = store.truncate_layers("p", 1, t_utc=t(7))  # leaves only confirmed bytes
    assert rec.state is S.CONFIRMED and rec.size == 400 and rec.confirmed_bytes == 400
    assert store.delete("p", t_utc=t(8)).state is S.DELETED
    q = encoded(store, "q", seed=2)
    store.queue("q", t_utc=t(2))
    store.mark_sent("q", 2500, t_utc=t(3))
    store.confirm("q", 1000, sha(q[:1000]), t_utc=t(4))
    with pytest.raises(IllegalTransition, match="confirmed bytes"):
        store.truncate_layers("q", 1, t_utc=t(5))
    assert store.check() == []


def test_capacity_budget_is_never_exceeded(tmp_path: Path) -> None:
    with ProductStore.open(tmp_path / "s.sqlite", capacity_bytes=6000) as s:
        put_image(s, "a")
        put_image(s, "b")
        assert (s.usage(), s.free_bytes()) == (6000, 0)
        with pytest.raises(StoreFull, match="store full") as exc:
            put_image(s, "c", n=10)
        assert isinstance(exc.value, IlpError)
        assert "c" not in s and len(s.summaries()) == 2
        # encoding that grows beyond the budget is refused too
        with pytest.raises(StoreFull):
            s.encode("a", bytes(3001), t_utc=t(1))
        assert s.get("a").state is S.ACQUIRED
        with pytest.raises(InputError, match="below the usage"):
            s.set_capacity(5999)
        cs = codestream(1, ENDS)
        s.encode("a", cs, ENDS, t_utc=t(1))
        assert s.free_bytes() == 500
        s.truncate_layers("a", 1, t_utc=t(2))
        assert s.free_bytes() == 2600
        put_image(s, "c", n=2600)
        assert s.free_bytes() == 0 and s.check() == []
    with ProductStore.open(tmp_path / "s.sqlite") as s:  # the budget persists
        assert s.capacity_bytes == 6000


def test_reclaim_returns_freed_pages(tmp_path: Path) -> None:
    with ProductStore.open(tmp_path / "s.sqlite", capacity_bytes=10**7) as s:
        streams = [encoded(s, f"p{i}", seed=i) for i in range(30)]
        for i, cs in enumerate(streams):
            s.queue(f"p{i}", t_utc=t(2))
            s.mark_sent(f"p{i}", len(cs), t_utc=t(3))
            s.confirm(f"p{i}", len(cs), sha(cs), t_utc=t(4))
            s.delete(f"p{i}", t_utc=t(5))
        assert s.reclaim() > 0
        assert s._con.execute("PRAGMA freelist_count").fetchone()[0] == 0
        assert s._con.execute("PRAGMA auto_vacuum").fetchone()[0] == 2  # incremental
        assert s.check() == []
        with pytest.raises(InputError, match="capacity_bytes must be an integer"):
            s.set_capacity("lots")  # type: ignore[arg-type]
        s.set_capacity(np.int64(10**6))  # type: ignore[arg-type]
        assert s.capacity_bytes == 10**6


def test_bad_input_is_refused_with_a_clear_message(store: ProductStore, path: Path) -> None:
    with pytest.raises(InputError, match="kind must be one of"):
        store.put("x", "video", b"1", frame=0, created_utc=T0, priority=1)
    with pytest.raises(InputError, match="empty payload"):
        store.put("x", "image", b"", frame=0, created_utc=T0, priority=1)
    with pytest.raises(InputError, match="not an ISO 8601"):
        store.put("x", "image", b"1", frame=0, created_utc="yesterday", priority=1)
    with pytest.raises(InputError, match="priority must be finite"):
        store.put("x", "image", b"1", frame=0, created_utc=T0, priority=float("nan"))
    with pytest.raises(InputError, match="frame"):
        store.put("x", "image", b"1", frame=-1, created_utc=T0, priority=1)
    with pytest.raises(InputError, match="JSON"):
        store.put("x", "image", b"1", frame=0, created_utc=T0, priority=1, meta={"a": object()})
    put_image(store, "y")
    with pytest.raises(InputError, match="increasing"):
        store.encode("y", bytes(100), [50, 50, 100], t_utc=t(1))
    with pytest.raises(InputError, match="beyond"):
        store.encode("y", bytes(100), [50, 101], t_utc=t(1))
    with pytest.raises(UnknownProduct, match="no product 'zz'"):
        store.get("zz")
    assert "x" not in store and store.check() == []
    with pytest.raises(InputError, match="capacity_bytes is needed"):
        ProductStore.open(path.parent / "new.sqlite")
    with pytest.raises(StoreFileError, match="cannot open the store"):
        ProductStore.open(path.parent / "no-such-folder" / "store.sqlite", capacity_bytes=10)


def test_summaries_are_one_query_without_payloads(store: ProductStore) -> None:
    for i in range(5):
        put_image(store, f"frame-{i:05d}/l0", frame=i, priority=float(i))
    store.encode("frame-00002/l0", t_utc=t(1))
    rows = store.summaries()
    assert [r.product_id for r in rows] == [f"frame-{i:05d}/l0" for i in range(5)]
    assert not hasattr(rows[0], "meta")
    assert [r.product_id for r in store.summaries([S.ENCODED])] == ["frame-00002/l0"]
    assert rows[1].n_layers == 0 and rows[2].n_layers == 1


def test_summaries_follow_other_connections(path: Path) -> None:
    with ProductStore.open(path, capacity_bytes=100_000) as a, ProductStore.open(path) as b:
        put_image(a, "frame-00002/l0")
        assert [r.product_id for r in a.summaries()] == ["frame-00002/l0"]
        put_image(b, "frame-00001/l0")  # another connection writes
        b.encode("frame-00001/l0", t_utc=t(1))
        got = a.summaries()
        assert [(r.product_id, r.state) for r in got] == [
            ("frame-00001/l0", S.ENCODED),
            ("frame-00002/l0", S.ACQUIRED),
        ]
        put_image(a, "frame-00000/l0")  # out of id order: still returned sorted
        assert [r.product_id for r in a.summaries()] == [f"frame-0000{i}/l0" for i in range(3)]
        assert a.summaries() == b.summaries()


def test_readonly_store_refuses_writes_and_files_are_checked(path: Path, tmp_path: Path) -> None:
    with ProductStore.open(path, capacity_bytes=10_000) as s:
        put_image(s, "a")
    with ProductStore.open_readonly(path) as ro:
        assert ro.get("a").size == 3000
        with pytest.raises(StoreError, match="read-only"):
            ro.encode("a", t_utc=t(1))
    missing = tmp_path / "nope.sqlite"
    with pytest.raises(StoreFileError, match="no such store file"):
        check_store(missing)
    assert not missing.exists()
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"not a database at all " * 200)
    with pytest.raises(StoreFileError, match="not an SQLite store"):
        ProductStore.open_readonly(junk)
    with pytest.raises(StoreFileError, match="not an SQLite store"):
        ProductStore.open(junk, capacity_bytes=1)
    assert junk.read_bytes() == b"not a database at all " * 200
    other = tmp_path / "other.sqlite"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.close()
    with pytest.raises(StoreFileError, match="not an ILP store"):
        inspect_store(other)


# ---------------------------------------------------------------- corruption found by check


def _raw(path: Path, *sql: str) -> None:
    con = sqlite3.connect(path, isolation_level=None)
    for q in sql:
        con.execute(q)
    con.close()


@pytest.fixture
def filled(path: Path) -> Path:
    with ProductStore.open(path, capacity_bytes=100_000) as s:
        cs = encoded(s, "enc")
        encoded(s, "sent", seed=2)
        s.queue("sent", t_utc=t(2))
        s.mark_sent("sent", 2500, t_utc=t(3))
        done = encoded(s, "gone", seed=3)
        s.queue("gone", t_utc=t(2))
        s.mark_sent("gone", 2500, t_utc=t(3))
        s.confirm("gone", 2500, sha(done), t_utc=t(4))
        s.delete("gone", t_utc=t(5))
        put_image(s, "raw")
        assert s.check() == [] and len(cs) == 2500
    return path


@pytest.mark.parametrize(
    ("sql", "product", "expected"),
    [
        (
            [
                "UPDATE payloads SET data = CAST(zeroblob(1) AS BLOB) || substr(data, 2) "
                "WHERE product_id = 'enc'"
            ],
            "enc",
            "payload is stored as text",
        ),
        (["UPDATE products SET size = 2499 WHERE product_id = 'enc'"], "enc", "holds 2500 bytes"),
        (["UPDATE products SET state = 'lost' WHERE product_id = 'enc'"], "enc", "unknown state"),
        (
            [
                "UPDATE products SET state = 'deleted' WHERE product_id = 'sent'",
                "DELETE FROM payloads WHERE product_id = 'sent'",
                "UPDATE budget SET usage_bytes = usage_bytes - 2500",
            ],
            "sent",
            "deleted with 0 of 2500 bytes confirmed",
        ),
        (
            [
                "UPDATE products SET confirmed_bytes = 3000, confirmed_sha256 = 'ab' "
                "WHERE product_id = 'sent'"
            ],
            "sent",
            "confirmed 3000 <= sent 2500 <= size 2500",
        ),
        (
            ["UPDATE products SET layer_ends = '[400, 300, 2500]' WHERE product_id = 'enc'"],
            "enc",
            "layer_ends not increasing",
        ),
        (
            ["UPDATE products SET layer_ends = '[400, 1000, 2600]' WHERE product_id = 'enc'"],
            "enc",
            "beyond the size",
        ),
        (
            [
                "DELETE FROM events WHERE seq = (SELECT max(seq) FROM events "
                "WHERE product_id = 'sent')"
            ],
            "sent",
            "not where its events lead",
        ),
        (
            [
                "UPDATE events SET action = 'delete', to_state = 'deleted' "
                "WHERE product_id = 'enc' "
                "AND action = 'encode'"
            ],
            "enc",
            "not a legal transition",
        ),
        (["DELETE FROM payloads WHERE product_id = 'raw'"], "raw", "no payload stored"),
        (["UPDATE budget SET capacity_bytes = 1000"], None, "over the capacity"),
        (["UPDATE budget SET usage_bytes = 7"], None, "recorded usage 7"),
        (["PRAGMA user_version = 99"], None, "unknown schema version 99"),
    ],
)
def test_check_finds_injected_corruption(
    filled: Path, sql: list[str], product: str | None, expected: str
) -> None:
    _raw(filled, *sql)
    problems = check_store(filled)
    assert any(p.product_id == product and expected in p.what for p in problems), problems


def test_a_corrupted_row_reads_as_a_store_error(filled: Path) -> None:
    _raw(filled, "UPDATE products SET state = 'lost' WHERE product_id = 'enc'")
    with ProductStore.open_readonly(filled) as s:
        with pytest.raises(StoreError, match="ilp store check"):
            s.summaries()
        with pytest.raises(StoreError, match="ilp store check"):
            s.get("enc")


def test_check_finds_a_flipped_payload_byte(filled: Path) -> None:
    con = sqlite3.connect(filled, isolation_level=None)
    (data,) = con.execute("SELECT data FROM payloads WHERE product_id = 'sent'").fetchone()
    flipped = bytes([data[0], data[1] ^ 0x10]) + data[2:]
    con.execute("UPDATE payloads SET data = ? WHERE product_id = 'sent'", (flipped,))
    con.close()
    problems = check_store(filled)
    assert [str(p) for p in problems] == [
        "sent: payload SHA-256 does not match the row's (corrupted payload)"
    ]
    assert check_store(filled, verify_payloads=False) == []  # sizes still agree


def test_check_reports_a_damaged_file(filled: Path) -> None:
    # Make the file bigger than a few pages, checkpoint, then scribble over a page in the middle.
    with ProductStore.open(filled) as s:
        for i in range(40):
            put_image(s, f"more-{i}", n=1500)
    _raw(filled, "PRAGMA wal_checkpoint(TRUNCATE)")
    size = filled.stat().st_size
    with filled.open("r+b") as f:
        f.seek(size // 2 // 4096 * 4096)
        f.write(bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8)))
    problems = check_store(filled)
    assert problems and all(isinstance(str(p), str) for p in problems)


@hsettings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(
                [
                    "encode",
                    "truncate",
                    "queue",
                    "unqueue",
                    "send",
                    "confirm",
                    "bad_confirm",
                    "delete",
                ]
            ),
            st.integers(0, 2),
            st.integers(1, 3),
        ),
        max_size=40,
    )
)
def test_any_call_sequence_keeps_the_store_sound(
    tmp_path: Path, ops: list[tuple[str, int, int]]
) -> None:
    p = tmp_path / f"h{len(list(tmp_path.iterdir()))}.sqlite"
    with ProductStore.open(p, capacity_bytes=10_000, synchronous="NORMAL") as s:
        streams = {}
        for i in range(3):
            pid = f"p{i}"
            put_image(s, pid)
            streams[pid] = codestream(i, ENDS)
        s.summaries()  # load the in-memory summaries: they must follow every commit
        for op, i, k in ops:
            pid = f"p{i}"
            before = (s.get(pid), s.usage())
            cs = streams[pid][: s.get(pid).size]
            try:
                if op == "encode":
                    s.encode(pid, streams[pid], ENDS, t_utc=t(1))
                elif op == "truncate":
                    s.truncate_layers(pid, k, t_utc=t(1))
                elif op == "queue":
                    s.queue(pid, t_utc=t(1), layers=min(k, max(s.get(pid).n_layers, 1)))
                elif op == "unqueue":
                    s.unqueue(pid, t_utc=t(1))
                elif op == "send":
                    s.mark_sent(pid, min(ENDS[k - 1], s.get(pid).size), t_utc=t(1))
                elif op == "confirm":
                    n = s.get(pid).sent_bytes
                    s.confirm(pid, n, sha(cs[:n]), t_utc=t(1))
                elif op == "bad_confirm":
                    s.confirm(pid, s.get(pid).sent_bytes, sha(b"wrong"), t_utc=t(1))
                else:
                    s.delete(pid, t_utc=t(1))
            except (StoreError, InputError):
                after = s.get(pid)
                assert after == before[0] and s.usage() == before[1]
            rec = s.get(pid)
            assert rec.confirmed_bytes <= rec.sent_bytes <= rec.size
            assert rec.state is not S.DELETED or rec.confirmed_bytes == rec.size
        assert s.check() == []
        with ProductStore.open_readonly(p) as fresh:
            assert s.summaries() == fresh.summaries()


# ---------------------------------------------------------------- kill -9

_CHILD = r"""
import hashlib, importlib.util, sys
spec = importlib.util.spec_from_file_location("ilp_store_child", sys.argv[1])
m = importlib.util.module_from_spec(spec); sys.modules[spec.name] = m; spec.loader.exec_module(m)
path, n = sys.argv[2], int(sys.argv[3])
def t(i): return "2030-06-01T%02d:%02d:%02dZ" % (i // 3600, i // 60 % 60, i % 60)
def blob(seed, size):
    out = b""
    while len(out) < size:
        out += hashlib.sha256(b"%d/%d" % (seed, len(out))).digest()
    return out[:size]
def say(line):  # one write a line, after the commit
    sys.stdout.write(line + "\n"); sys.stdout.flush()
st = m.ProductStore.open(path, capacity_bytes=10_000_000)
for i in range(n):
    pid = "frame-%05d/l0" % i
    st.put(pid, "image", blob(i, 3000 + 17 * i), frame=i, created_utc=t(i), priority=float(i % 7))
    say("put " + pid)
    ends = [300 + i, 900 + 2 * i, 2000 + 3 * i]
    cs = blob(10_000 + i, ends[-1])
    st.encode(pid, cs, ends, t_utc=t(i), op_key=pid + "/encode")
    if i % 3 == 0:
        st.truncate_layers(pid, 2, t_utc=t(i), op_key=pid + "/truncate")
        cs = cs[: ends[1]]
    if i % 5 == 4:
        continue  # kept encoded, never sent
    st.queue(pid, t_utc=t(i + 1), layers=1, op_key=pid + "/queue1")
    st.mark_sent(pid, ends[0], t_utc=t(i + 1), op_key=pid + "/send1")
    st.confirm(pid, ends[0], hashlib.sha256(cs[: ends[0]]).hexdigest(), t_utc=t(i + 2),
               op_key=pid + "/confirm1")
    say("confirmed %s %d" % (pid, ends[0]))
    if i % 2 == 0:
        st.queue(pid, t_utc=t(i + 3), op_key=pid + "/queue2")
        st.mark_sent(pid, len(cs), t_utc=t(i + 3), op_key=pid + "/send2")
        st.confirm(pid, len(cs), hashlib.sha256(cs).hexdigest(), t_utc=t(i + 4),
                   op_key=pid + "/confirm2")
        st.delete(pid, t_utc=t(i + 4), op_key=pid + "/delete")
        say("deleted " + pid)
st.close()
say("done")
"""
N_CHILD = 40


def _child(path: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", _CHILD, store_mod.__file__, str(path), str(N_CHILD)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path(store_mod.__file__).parents[2])},
    )


def _verify_after_crash(path: Path, lines: list[str], where: str) -> None:
    problems = check_store(path)
    assert problems == [], f"{where}: {problems}"
    with ProductStore.open_readonly(path) as s:
        rows = {r.product_id: r for r in s.summaries()}
    for line in lines:
        word, pid, *rest = line.split()
        assert pid in rows, f"{where}: {pid} was committed ({word}) but is not in the store"
        r = rows[pid]
        if word == "confirmed":
            assert r.confirmed_bytes >= int(rest[0])
        if word == "deleted":
            assert r.state is S.DELETED and r.confirmed_bytes == r.size
        if r.state is S.DELETED:
            assert r.confirmed_bytes == r.size


def test_kill_9_at_random_moments_loses_nothing(tmp_path: Path) -> None:
    """20 SIGKILLs of a child driving the store, each followed by a rerun on the same file.

    The child is the flight in miniature: it replays from the start, puts are idempotent and
    the transitions carry op keys. It imports the store module from its file (importing
    ``ilp.onboard`` would load the whole pipeline: seconds per child).
    """
    rng = np.random.default_rng(20300601)
    path = tmp_path / "store.sqlite"
    seen: list[str] = []
    kills = 0
    reached = 0  # lines the last child printed: its successor replays them first
    mid_run = 0
    while kills < 20:
        proc = _child(path)
        assert proc.stdout is not None
        target = reached + int(rng.integers(1, 5))  # kill a few commits further on
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if len(lines) >= target:
                time.sleep(float(rng.uniform(0.0, 0.004)))  # land inside a transaction
                proc.send_signal(signal.SIGKILL)
                break
        rest = proc.stdout.read()  # what was printed before the kill
        assert proc.stderr is not None
        errors = proc.stderr.read()
        proc.wait()
        proc.stdout.close()
        proc.stderr.close()
        where = f"kill {kills}, target {target}, rc {proc.returncode}, stderr: {errors[-2000:]}"
        lines += rest.splitlines(keepends=True)
        # A line cut by the kill was not fully reported: count only whole lines.
        committed = [ln.strip() for ln in lines if ln.endswith("\n") and ln.strip() != "done"]
        assert committed[: len(seen)] == seen[: len(committed)], where  # the same run again
        reached = max(reached, len(committed))
        seen = committed if len(committed) > len(seen) else seen
        _verify_after_crash(path, seen, where)
        if proc.returncode == -signal.SIGKILL:
            kills += 1
            mid_run += len(committed) < 80  # killed with products still to make
        else:
            assert proc.returncode == 0, where  # finished before the kill
            assert any(ln.strip() == "done" for ln in lines), where
            path.unlink()
            for extra in tmp_path.glob("store.sqlite-*"):
                extra.unlink()
            seen, reached = [], 0
    # Resume to the end; the result is exactly that of a run never interrupted.
    proc = _child(path)
    out, errors = proc.communicate(timeout=120)
    assert proc.returncode == 0 and out.rstrip().endswith("done"), errors
    clean = tmp_path / "clean.sqlite"
    proc = _child(clean)
    proc.communicate(timeout=120)
    assert proc.returncode == 0

    def fingerprint(p: Path) -> tuple[object, ...]:
        with ProductStore.open_readonly(p) as s:
            rows = [
                (r.product_id, r.state, r.size, r.sha256, r.confirmed_bytes) for r in s.summaries()
            ]
            evs = [
                (e.product_id, e.action, e.from_state, e.to_state, e.size, e.op_key)
                for e in s.events()
            ]
        return tuple(rows), tuple(evs)

    assert fingerprint(path) == fingerprint(clean)
    assert check_store(path) == []
    assert len(out.splitlines()) == 89
    assert mid_run >= 15, mid_run  # the kills fell during the work


# ---------------------------------------------------------------- CLI


def test_cli_inspect_and_check(filled: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with ProductStore.open(filled) as s:
        s.queue("enc", t_utc=t(9), layers=2)
    assert main(["store", "inspect", str(filled)]) == 0
    text = capsys.readouterr().out
    assert "Products by state" in text and "Top of the queue" in text and "enc" in text
    assert main(["store", "inspect", str(filled), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["schema"] == "ilp.store-inspection" and doc["products"] == 4
    assert doc["by_state"]["deleted"] == {"count": 1, "bytes": 2500}
    assert doc["by_kind"]["image"] == {"queued": 1, "sent": 1, "deleted": 1, "acquired": 1}
    assert doc["usage_bytes"] == 2500 + 2500 + 3000
    assert doc["queue_top"][0]["product_id"] == "enc"
    assert main(["store", "check", str(filled)]) == 0
    assert capsys.readouterr().out.strip() == "ok"
    _raw(filled, "UPDATE products SET state = 'deleted' WHERE product_id = 'raw'")
    assert main(["store", "check", str(filled)]) == 1
    cap = capsys.readouterr()
    assert "raw: deleted but its payload is still stored" in cap.out
    assert "problem(s)" in cap.err and "Traceback" not in cap.err + cap.out


@pytest.mark.parametrize("command", ["inspect", "check"])
def test_cli_bad_files_are_one_line_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    missing = tmp_path / "missing.sqlite"
    assert main(["store", command, str(missing)]) == 2
    errtext = capsys.readouterr().err
    assert "no such store file" in errtext.replace("\n", "") and "Traceback" not in errtext
    assert errtext.count("error:") == 1  # one message (rich wraps it at the terminal's width)
    assert list(tmp_path.iterdir()) == []
    junk = tmp_path / "junk.sqlite"
    junk.write_text("hello " * 500)
    assert main(["store", command, str(junk)]) == 2
    errtext = capsys.readouterr().err
    assert "not an SQLite store" in errtext.replace("\n", "") and "Traceback" not in errtext
    assert sorted(p.name for p in tmp_path.iterdir()) == ["junk.sqlite"]
    assert main(["store", command, str(tmp_path)]) == 2
    assert "not a file" in capsys.readouterr().err.replace("\n", "")
