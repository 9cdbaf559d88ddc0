"""The downlink link protocol: delivery byte for byte over a bad channel, resume, hostile frames."""

from __future__ import annotations

import hashlib
import itertools
import struct
import zlib
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ilp.errors import InputError
from ilp.ground.receiver import CommandResult, Receiver, ReceiverConfig
from ilp.link import (
    HEADER_BYTES,
    NONCE_BYTES,
    TRAILER_BYTES,
    CommandCode,
    CommandStatus,
    Direction,
    FrameType,
    LinkKey,
    decode_frame,
    encode_frame,
    frame_context,
    parse_listing,
)
from ilp.onboard.downlink.sender import Sender, SenderConfig, WorkItem
from ilp.scenario import SIMULATOR_TEST_KEY_HEX
from ilp.sim.channel import Channel, ChannelConfig
from ilp.sim.link_pass import IdealChannel, LinkTiming, PassReport, PassWindow, run_pass

RATE_BPS = 256_000.0
KEY = LinkKey.from_hex(SIMULATOR_TEST_KEY_HEX)


def _enc(
    end: Sender | Receiver, ftype: FrameType, session: int, seq: int, **kw: int | bytes
) -> bytes:
    """A frame tagged under the link key in ``end``'s session, as only a key holder can."""
    ctx = end.auth_context
    context = frame_context(ftype, ctx[:NONCE_BYTES], ctx[NONCE_BYTES:]) or b""
    return encode_frame(ftype, session, seq, key=KEY, context=context, **kw)  # type: ignore[arg-type]


def _products(seed: int, count: int, lo: int = 5_000, hi: int = 120_000) -> dict[str, bytes]:
    rng = np.random.default_rng(seed)
    return {
        f"frame-{k:04d}/ortho": rng.integers(0, 256, int(rng.integers(lo, hi)), np.uint8).tobytes()
        for k in range(count)
    }


class _Ground:
    """The flight store's side of the callbacks, checking every confirmation against truth."""

    def __init__(self, receiver: Receiver, truth: dict[str, bytes]) -> None:
        self.receiver = receiver
        self.truth = truth
        self.confirmed: Counter[tuple[str, int]] = Counter()

    def __call__(self, product_id: str, n: int, sha: str) -> None:
        # Nothing is confirmed unless the ground holds the bytes, byte for byte, right now.
        held = self.receiver.read(product_id)
        assert held[:n] == self.truth[product_id][:n]
        assert len(held) >= n
        assert hashlib.sha256(self.truth[product_id][:n]).hexdigest() == sha
        self.confirmed[(product_id, n)] += 1


def _ids(start: int = 1) -> Callable[[], int]:
    counter = itertools.count(start)
    return lambda: next(counter)


def _window(k: int, length_s: float = 10.0, rate: float = RATE_BPS) -> PassWindow:
    return PassWindow.constant(1000.0 * k, 1000.0 * k + length_s, rate)


def _campaign(
    tmp_path: Path,
    products: dict[str, bytes],
    channel: Channel | IdealChannel,
    *,
    max_passes: int,
    length_s: float = 10.0,
    sender_config: SenderConfig | None = None,
    receiver_config: ReceiverConfig | None = None,
) -> tuple[list[PassReport], _Ground, Receiver]:
    receiver = Receiver(
        tmp_path / "ground", receiver_config or ReceiverConfig(durable=False), key=KEY
    )
    ground = _Ground(receiver, products)
    sender = Sender(sender_config, key=KEY, on_confirmed=ground, session_ids=_ids())
    reports = []
    for k in range(max_passes):
        work = [
            WorkItem.of(p, b) for p, b in products.items() if (p, len(b)) not in ground.confirmed
        ]
        if not work:
            break
        sender.set_work(work)
        reports.append(run_pass(sender, receiver, channel, _window(k, length_s)))
    return reports, ground, receiver


# --------------------------------------------------------------------------- clean channel


def test_clean_channel_delivers_everything_in_one_pass(tmp_path: Path) -> None:
    products = _products(1, 6)
    reports, ground, receiver = _campaign(
        tmp_path, products, IdealChannel(), max_passes=3, length_s=60.0
    )
    assert len(reports) == 1
    (rep,) = reports
    assert rep.completed and not rep.cut_short
    assert set(rep.confirmed) == set(products)
    assert all(ground.confirmed[(p, len(b))] == 1 for p, b in products.items())
    for p, b in products.items():
        assert receiver.read(p) == b
        rec = receiver.products()[p]
        assert rec.held == ((0, len(b)),) and rec.verified_sha256 == hashlib.sha256(b).hexdigest()
    volume = sum(len(b) for b in products.values())
    assert rep.goodput_bytes == rep.bytes_offered == volume
    assert rep.retransmitted_bytes == 0 and rep.rejected == {}
    # Goodput efficiency: payload over all air bytes, both ways. At 1024 B payloads a DATA
    # frame carries 1024 of 1080 air bytes (94.8 %: header 32, tag 16, CRC 4, sync marker 4);
    # offers, polls, replies and the turnarounds' partial last frames cost the rest.
    air = HEADER_BYTES + TRAILER_BYTES + 4
    data_frames = sum(-(-len(b) // 1024) for b in products.values())
    assert rep.efficiency <= volume / (volume + air * data_frames)
    assert rep.efficiency > 0.925
    assert rep.time_used_s < 8 * (volume / 0.925) / RATE_BPS + 2.0


def test_same_seed_same_pass(tmp_path: Path) -> None:
    products = _products(2, 3)
    cfg = ChannelConfig(ber=1e-4, mean_good_s=5.0, mean_dropout_s=0.5, cut_probability=0.5)
    runs = []
    for k in range(2):
        ch = Channel(cfg, np.random.default_rng(11))
        reports, _, _ = _campaign(tmp_path / str(k), products, ch, max_passes=4)
        runs.append(reports)
    assert runs[0] == runs[1]


# --------------------------------------------------------------------------- bad channels


@pytest.mark.parametrize(
    ("ber", "seed"),
    [(1e-5, 3), (1e-5, 4), (1e-4, 5), (1e-4, 6)],
)
def test_bad_channel_delivers_every_product_byte_for_byte(
    tmp_path: Path, ber: float, seed: int
) -> None:
    products = _products(seed, 8)
    # Every pass is cut, at a uniformly drawn time.
    cfg = ChannelConfig(ber=ber, mean_good_s=4.0, mean_dropout_s=0.4, cut_probability=1.0)
    channel = Channel(cfg, np.random.default_rng(seed))
    reports, ground, receiver = _campaign(tmp_path, products, channel, max_passes=60, length_s=6.0)
    for p, b in products.items():
        assert ground.confirmed[(p, len(b))] == 1, p  # exactly once
        assert receiver.read(p) == b
    assert len(ground.confirmed) == len(products)
    assert any(r.cut_short for r in reports)
    rejected: Counter[str] = Counter()
    for r in reports:
        rejected.update(r.rejected)
    assert rejected["bad_crc"] > 0
    assert set(rejected) <= {"bad_crc", "stale", "wrong_session", "no_session", "replay"}
    lost = sum(r.frames_lost["to_receiver"] for r in reports)
    assert lost > 0
    # Selective repeat: nothing the receiver held was ever sent to it again.
    assert receiver.stats["duplicate_bytes"] == 0
    volume = sum(len(b) for b in products.values())
    assert sum(r.goodput_bytes for r in reports) == volume


def test_long_loss_and_fragmented_status_still_converge(tmp_path: Path) -> None:
    # STATUS frames of 3 ranges, 2 frames a product: past the 6th range's end (the horizon) the
    # sender waits, and the transfer still ends byte for byte without resending held bytes.
    products = _products(7, 2, 60_000, 90_000)
    cfg = ChannelConfig(ber=2e-4, reply_ber=1e-5, mean_good_s=2.0, mean_dropout_s=0.3)
    channel = Channel(cfg, np.random.default_rng(7))
    reports, ground, receiver = _campaign(
        tmp_path,
        products,
        channel,
        max_passes=80,
        length_s=5.0,
        sender_config=SenderConfig(payload_bytes=512),
        receiver_config=ReceiverConfig(
            max_payload_bytes=128, status_ranges=3, status_frames=2, durable=False
        ),
    )
    for p, b in products.items():
        assert ground.confirmed[(p, len(b))] == 1
        assert receiver.read(p) == b
    assert receiver.stats["duplicate_bytes"] == 0
    assert max(r.retransmitted_frames for r in reports) > 0


# --------------------------------------------------------------------------- increments, resume


def test_a_longer_prefix_extends_and_resends_nothing(tmp_path: Path) -> None:
    code = _products(8, 1, 200_000, 200_001)["frame-0000/ortho"]
    receiver = Receiver(tmp_path / "g", key=KEY)
    seen: list[tuple[str, int, str]] = []
    sender = Sender(key=KEY, on_confirmed=lambda *a: seen.append(a), session_ids=_ids())
    ch = IdealChannel()
    sender.set_work([WorkItem.of("img", code[:30_000], len(code))])
    r1 = run_pass(sender, receiver, ch, _window(0))
    assert r1.confirmed == ("img",) and r1.goodput_bytes == 30_000
    sender.set_work([WorkItem.of("img", code[:120_000], len(code))])
    r2 = run_pass(sender, receiver, ch, _window(1))
    assert r2.confirmed == ("img",)
    assert r2.bytes_offered == r2.goodput_bytes == 90_000  # only the new bytes went out
    assert r2.retransmitted_bytes == 0
    assert receiver.read("img") == code[:120_000]
    assert seen == [
        ("img", 30_000, hashlib.sha256(code[:30_000]).hexdigest()),
        ("img", 120_000, hashlib.sha256(code[:120_000]).hexdigest()),
    ]
    # The same prefix again (a store that has not yet marked it) is confirmed at once, free.
    sender2 = Sender(key=KEY, on_confirmed=lambda *a: seen.append(a), session_ids=_ids(50))
    sender2.set_work([WorkItem.of("img", code[:120_000], len(code))])
    r3 = run_pass(sender2, receiver, ch, _window(2))
    assert r3.confirmed == ("img",) and r3.bytes_offered == 0


def test_resume_after_both_ends_are_recreated(tmp_path: Path) -> None:
    products = _products(9, 3, 80_000, 100_000)
    volume = sum(len(b) for b in products.values())
    ch = IdealChannel()
    receiver = Receiver(tmp_path / "g", key=KEY)
    sender = Sender(key=KEY, session_ids=_ids())
    sender.set_work([WorkItem.of(p, b) for p, b in products.items()])
    r1 = run_pass(sender, receiver, ch, _window(0, length_s=4.0))  # too short for all
    assert r1.goodput_bytes < volume and not r1.completed
    held = sum(sum(e - s for s, e in rec.held) for rec in receiver.products().values())
    assert held == r1.goodput_bytes > 0
    del receiver, sender  # a crash of both ends
    receiver = Receiver(tmp_path / "g", key=KEY)
    assert held == sum(sum(e - s for s, e in rec.held) for rec in receiver.products().values())
    confirmed: list[str] = []
    sender = Sender(key=KEY, on_confirmed=lambda p, n, h: confirmed.append(p), session_ids=_ids())
    sender.set_work([WorkItem.of(p, b) for p, b in products.items()])
    r2 = run_pass(sender, receiver, ch, _window(1, length_s=30.0))
    assert r2.completed
    assert r2.bytes_offered == r2.goodput_bytes == volume - held
    assert sorted(confirmed) == sorted(products)
    for p, b in products.items():
        assert receiver.read(p) == b


def _turns(sender: Sender, receiver: Receiver, n: int, budget: int = 20_000) -> None:
    """Drive ``n`` turns by hand over a perfect link."""
    for _ in range(n):
        for f in sender.burst(budget):
            receiver.receive(f)
        for f in receiver.reply():
            sender.receive(f)


def test_a_crash_mid_pass_loses_only_what_was_not_yet_persisted(tmp_path: Path) -> None:
    data = _products(10, 1, 50_000, 50_001)["frame-0000/ortho"]
    receiver = Receiver(tmp_path / "g", key=KEY)
    sender = Sender(key=KEY, session_ids=_ids())
    sender.set_work([WorkItem.of("p", data)])
    sender.begin_pass()
    receiver.begin_pass()
    _turns(sender, receiver, 3)  # hail, offer, one data burst (persisted before its reply)
    persisted = receiver.products()["p"].held
    assert len(persisted) == 1 and persisted[0][0] == 0 and 0 < persisted[0][1] < len(data)
    for f in sender.burst(20_000):  # a burst that arrives but is never persisted
        receiver.receive(f)
    assert receiver.products()["p"].held != persisted  # in memory only
    del receiver
    receiver = Receiver(tmp_path / "g", key=KEY)
    assert receiver.products()["p"].held == persisted
    sender2 = Sender(key=KEY, session_ids=_ids(100))
    sender2.set_work([WorkItem.of("p", data)])
    rep = run_pass(sender2, receiver, IdealChannel(), _window(1))
    assert rep.completed and receiver.read("p") == data
    assert rep.bytes_offered == len(data) - persisted[0][1]


def test_a_damaged_index_is_refused_with_its_name(tmp_path: Path) -> None:
    receiver = Receiver(tmp_path / "g", key=KEY)
    sender = Sender(key=KEY, session_ids=_ids())
    sender.set_work([WorkItem.of("p", b"abc" * 1000)])
    run_pass(sender, receiver, IdealChannel(), _window(0))
    (index,) = [p for p in (tmp_path / "g").glob("*.json") if p.name != "state.json"]
    index.write_text("{not json", encoding="utf-8")
    with pytest.raises(InputError, match=index.name):
        Receiver(tmp_path / "g", key=KEY)


def test_an_index_claiming_more_than_its_data_is_cut_back(tmp_path: Path) -> None:
    data = b"xyz" * 5000
    receiver = Receiver(tmp_path / "g", key=KEY)
    sender = Sender(key=KEY, session_ids=_ids())
    sender.set_work([WorkItem.of("p", data)])
    run_pass(sender, receiver, IdealChannel(), _window(0))
    (blob,) = (tmp_path / "g").glob("*.data")
    blob.write_bytes(blob.read_bytes()[:4000])  # the data file lost its tail
    again = Receiver(tmp_path / "g", key=KEY)
    rec = again.products()["p"]
    assert rec.held == ((0, 4000),) and rec.verified_bytes == 0
    sender = Sender(key=KEY, session_ids=_ids(10))
    sender.set_work([WorkItem.of("p", data)])
    rep = run_pass(sender, again, IdealChannel(), _window(1))
    assert rep.completed and again.read("p") == data and rep.bytes_offered == len(data) - 4000


# --------------------------------------------------------------------------- commands


class _Scripted:
    """A perfect channel that drops the frames a predicate picks (by direction and frame)."""

    def __init__(self, drop: Callable[[Direction, bytes], bool]) -> None:
        self.drop = drop
        self.dropped = 0

    def begin_pass(self, start_s: float, end_s: float) -> float:
        return end_s

    def transmit(
        self, frame: bytes, t_s: float, duration_s: float, direction: Direction
    ) -> bytes | None:
        if self.drop(direction, frame):
            self.dropped += 1
            return None
        return frame


def _type(frame: bytes) -> FrameType:
    return FrameType(frame[1])


def test_commands_are_executed_and_acknowledged_once(tmp_path: Path) -> None:
    products = _products(12, 3, 2_000, 3_000)
    acks: list[CommandResult] = []
    receiver = Receiver(tmp_path / "g", on_command_ack=acks.append, key=KEY)
    calls: list[bytes] = []

    def on_command(args: bytes) -> bytes:
        calls.append(args)
        return args[::-1]

    sender = Sender(key=KEY, on_command=on_command, session_ids=_ids())
    ids = list(products)
    sender.set_work([WorkItem.of(p, b) for p, b in products.items()])
    c_list = receiver.queue_command(CommandCode.LIST)
    c_cancel = receiver.queue_command(CommandCode.CANCEL, ids[2].encode())
    c_user = receiver.queue_command(CommandCode.USER, b"ping")
    c_missing = receiver.queue_command(CommandCode.CANCEL, b"no-such-product")
    # The first two COMMAND_ACKs are lost: the receiver repeats those commands.
    lost = {"n": 0}

    def drop(direction: Direction, frame: bytes) -> bool:
        if direction == "to_receiver" and _type(frame) is FrameType.COMMAND_ACK and lost["n"] < 2:
            lost["n"] += 1
            return True
        return False

    rep = run_pass(sender, receiver, _Scripted(drop), _window(0))
    assert rep.completed
    assert sender.stats["commands_executed"] == 4
    assert sender.stats["duplicate_commands"] == 2
    assert calls == [b"ping"]
    assert sorted(a.command_id for a in acks) == sorted([c_list, c_cancel, c_user, c_missing])
    res = {a.command_id: a for a in acks}
    listing = parse_listing(res[c_list].result)
    assert listing is not None and {p for p, _, _ in listing} == set(ids)
    assert res[c_cancel].status is CommandStatus.OK
    assert res[c_user].result == b"gnip"
    assert res[c_missing].status is CommandStatus.NOT_FOUND
    assert sender.dropped == {ids[2]: "cancelled"}
    assert set(rep.confirmed) == set(ids[:2])
    assert receiver.pending_commands == []


def test_a_flood_of_one_command_executes_it_once(tmp_path: Path) -> None:
    sender, _ = _open_session(tmp_path, b"abc" * 100)
    calls: list[bytes] = []
    sender.on_command = lambda args: calls.append(args) or b"done"
    body = struct.pack(">IB", 31, int(CommandCode.USER)) + b"ping"
    for k in range(20):  # the same command id repeated under fresh sequence numbers
        frame = _enc(sender, FrameType.COMMAND, sender.session, 100 + k, payload=body)
        assert sender.receive(frame) is None
    assert sender.receive(frame) == "replay"  # the very same frame again
    assert calls == [b"ping"]
    assert sender.stats["commands_executed"] == 1 and sender.stats["duplicate_commands"] == 19
    acks = [f for f in sender.burst(10_000) if _type(f) is FrameType.COMMAND_ACK]
    assert len(acks) == 20  # each copy is answered, with the one cached result
    got = [decode_frame(f, 100, key=KEY, context=sender.auth_context) for f in acks]
    results = {f.payload for f in got}  # type: ignore[union-attr]
    assert results == {struct.pack(">IB", 31, 0) + b"done"}


def test_a_lost_confirm_ack_does_not_confirm_twice(tmp_path: Path) -> None:
    products = _products(13, 2, 3_000, 4_000)
    receiver = Receiver(tmp_path / "g", key=KEY)
    ground = _Ground(receiver, products)
    sender = Sender(key=KEY, on_confirmed=ground, session_ids=_ids())
    sender.set_work([WorkItem.of(p, b) for p, b in products.items()])
    dropped = {"n": 0}

    def drop(direction: Direction, frame: bytes) -> bool:
        if (
            direction == "to_receiver"
            and _type(frame) is FrameType.CONFIRM_ACK
            and dropped["n"] < 3
        ):
            dropped["n"] += 1
            return True
        return False

    rep = run_pass(sender, receiver, _Scripted(drop), _window(0))
    assert rep.completed
    assert all(v == 1 for v in ground.confirmed.values()) and len(ground.confirmed) == 2
    assert sender.stats["duplicate_confirms"] >= 1


# --------------------------------------------------------------------------- hostile frames


def _open_session(tmp_path: Path, data: bytes) -> tuple[Sender, Receiver]:
    receiver = Receiver(
        tmp_path / "g", ReceiverConfig(durable=False, max_product_bytes=10**6), key=KEY
    )
    sender = Sender(key=KEY, session_ids=_ids(77))
    sender.set_work([WorkItem.of("p", data)])
    sender.begin_pass()
    receiver.begin_pass()
    _turns(sender, receiver, 2)
    assert sender.acquired
    return sender, receiver


def test_each_hostile_frame_is_counted_by_its_reason(tmp_path: Path) -> None:
    data = bytes(range(256)) * 40
    sender, receiver = _open_session(tmp_path, data)
    sid = sender.session
    offer = struct.pack(">QQ32sB", 10, 10, b"\0" * 32, 1) + b"q"
    big = struct.pack(">QQ32sB", 10, 10**9, b"\0" * 32, 1) + b"z"
    cases = [
        (b"\x01\x06", "truncated"),
        (
            _enc(receiver, FrameType.DATA, sid, 500, product=1, payload=b"ab")[:-1] + b"\0",
            "bad_crc",
        ),
        (
            _enc(receiver, FrameType.DATA, sid, 501, product=1, payload=b"ab", version=9),
            "bad_version",
        ),
        (_enc(receiver, FrameType.DATA, sid + 1, 502, product=1, payload=b"ab"), "wrong_session"),
        (
            _enc(receiver, FrameType.DATA, sid, 503, product=1, offset=2**60, payload=b"ab"),
            "offset_out_of_range",
        ),
        (
            _enc(
                receiver, FrameType.DATA, sid, 504, product=1, offset=len(data) - 1, payload=b"ab"
            ),
            "offset_out_of_range",
        ),
        (_enc(receiver, FrameType.DATA, sid, 505, product=1), "bad_length"),
        (_enc(receiver, FrameType.DATA, sid, 506, product=42, payload=b"ab"), "unknown_product"),
        (_enc(receiver, FrameType.DATA, sid, 507, product=1, payload=b"x" * 5000), "oversize"),
        (_enc(receiver, FrameType.STATUS, sid, 508), "unexpected_type"),
        (_enc(receiver, FrameType.OFFER, sid, 509, product=9, payload=big), "product_too_big"),
        (_enc(receiver, FrameType.OFFER, sid, 510, product=10, payload=offer[:-3]), "bad_payload"),
        (_enc(receiver, FrameType.OFFER, sid, 511, product=1, payload=offer), "offer_conflict"),
        (_enc(receiver, FrameType.POLL, sid, 512, payload=b"!"), "bad_payload"),
        (
            _enc(receiver, FrameType.COMMAND_ACK, sid, 513, payload=struct.pack(">IB", 4242, 0)),
            "unknown_command",
        ),
        (
            _enc(receiver, FrameType.CONFIRM_ACK, sid, 514, product=1, payload=b"\0" * 40),
            "confirm_mismatch",
        ),
        (_enc(receiver, FrameType.HAIL, sid, 1, payload=b"\0\x10" + bytes(16)), "replay"),
        (_enc(receiver, FrameType.DATA, sid, 2, product=1, payload=b"ab"), "replay"),
    ]
    before = receiver.rejected.copy()
    for buf, reason in cases:
        assert receiver.receive(buf) == reason, reason
    assert sum((receiver.rejected - before).values()) == len(cases)
    # The next pass still delivers the real bytes.
    rep = run_pass(sender, receiver, IdealChannel(), _window(1))
    assert rep.completed and receiver.read("p") == data


def test_a_refused_product_is_dropped_not_retried(tmp_path: Path) -> None:
    receiver = Receiver(tmp_path / "g", ReceiverConfig(max_product_bytes=1000), key=KEY)
    sender = Sender(key=KEY, session_ids=_ids())
    sender.set_work([WorkItem.of("big", b"b" * 5000), WorkItem.of("small", b"s" * 500)])
    rep = run_pass(sender, receiver, IdealChannel(), _window(0))
    assert rep.completed and rep.confirmed == ("small",)
    assert sender.dropped == {"big": "refused"}
    assert rep.rejected == {"product_too_big": 1}


def test_wrong_bytes_with_a_valid_tag_are_never_confirmed(tmp_path: Path) -> None:
    data = _products(14, 1, 20_000, 20_001)["frame-0000/ortho"]
    sender, receiver = _open_session(tmp_path, data)
    # Wrong bytes with a valid tag (only a key holder, or a CRC and tag miss, makes them) in a
    # gap before the real ones.
    forged = _enc(
        receiver,
        FrameType.DATA,
        sender.session,
        10_000,
        product=1,
        offset=19_000,
        payload=b"\xff" * 1000,
    )
    assert receiver.receive(forged) is None
    seen: list[str] = []
    sender.on_confirmed = lambda p, n, h: seen.append(p)
    # Its seq jumped the replay window: the sender's next frames are stale and the session is
    # re-hailed; the digest check then throws the forged bytes away and they are resent.
    for k in range(3):
        run_pass(sender, receiver, IdealChannel(), _window(1 + k))
        if seen:
            break
    assert seen == ["p"]
    assert receiver.read("p") == data
    assert receiver.stats["digest_mismatch"] == 1


_u64 = st.one_of(st.integers(0, 30_000), st.integers(0, 2**64 - 1))
# Payloads shaped like the real ones, with hostile numbers, so the parsers' inner rules run.
_payloads = st.one_of(
    st.binary(max_size=200),
    st.builds(
        lambda n, total, sha, pid: struct.pack(">QQ32sB", n, total, sha, len(pid)) + pid,
        _u64,
        _u64,
        st.binary(min_size=32, max_size=32),
        st.binary(max_size=20),
    ),
    st.builds(
        lambda n, h, fl, rs: (
            struct.pack(">QQBH", n, h, fl, len(rs))
            + b"".join(struct.pack(">QQ", a, b) for a, b in rs)
        ),
        _u64,
        _u64,
        st.integers(0, 255),
        st.lists(st.tuples(_u64, _u64), max_size=5),
    ),
    st.builds(
        lambda n, sha: struct.pack(">Q32s", n, sha), _u64, st.binary(min_size=32, max_size=32)
    ),
    st.builds(
        lambda cid, code, args: struct.pack(">IB", cid, code) + args,
        st.integers(0, 2**32 - 1),
        st.integers(0, 255),
        st.binary(max_size=30),
    ),
)
_Make = Callable[[Sender | Receiver], bytes]


def _spec(t: int, sess: int, seq: int, prod: int, off: int, payload: bytes, flags: int) -> _Make:
    kind = FrameType(t) if t in set(FrameType) else FrameType.DATA
    return lambda end: _enc(
        end, kind, sess, seq, product=prod, offset=off, payload=payload, flags=flags
    )


# Frames a key holder could make in the session (so the parsers behind the tag run), with
# hostile numbers; the tests below cover those of anyone without the key.
_valid_tag = st.builds(
    _spec,
    st.integers(1, 12),
    st.sampled_from([0, 77, 78, 2**32 - 1]),
    st.one_of(st.integers(0, 60), st.integers(0, 2**32 - 1)),
    st.sampled_from([0, 1, 2, 2**32 - 1]),
    _u64,
    _payloads,
    st.integers(0, 255),
)


def _relength(frame: bytes, length: int) -> bytes:
    """The frame with its length field replaced and its CRC made valid again."""
    body = frame[:28] + struct.pack(">I", length) + frame[32:-4]
    return body + struct.pack(">I", zlib.crc32(body))


def _const(b: bytes) -> _Make:
    return lambda end: b


def _cut(f: _Make, k: int) -> _Make:
    return lambda end: f(end)[:k]


def _rel(f: _Make, n: int) -> _Make:
    return lambda end: _relength(f(end), n)


hostile = st.one_of(
    st.builds(_const, st.binary(max_size=120)),
    _valid_tag,
    st.builds(_cut, _valid_tag, st.integers(0, 80)),  # truncated
    st.builds(_rel, _valid_tag, st.integers(0, 2**32 - 1)),  # absurd length, valid CRC
)


@settings(max_examples=80, deadline=None)
@given(st.lists(hostile, min_size=1, max_size=40))
def test_fuzzed_frames_never_break_either_end(
    tmp_path_factory: pytest.TempPathFactory, makes: list[_Make]
) -> None:
    data = bytes(range(256)) * 20
    sender, receiver = _open_session(tmp_path_factory.mktemp("fz"), data)
    r0, s0 = sum(receiver.rejected.values()), sum(sender.rejected.values())
    r_bad = s_bad = 0
    for make in makes:
        buf = make(sender)
        r_bad += receiver.receive(buf) is not None
        s_bad += sender.receive(buf) is not None
    assert sum(receiver.rejected.values()) - r0 == r_bad
    assert sum(sender.rejected.values()) - s0 == s_bad
    # Whatever came in, a fresh pass still delivers the true bytes and confirms only them.
    seen: list[str] = []
    sender.on_confirmed = lambda p, n, h: seen.append(p)
    for k in range(4):
        if seen:
            break
        run_pass(sender, receiver, IdealChannel(), _window(1 + k))
    assert seen == ["p"] and receiver.read("p") == data


def test_flooded_duplicates_are_counted_as_replays(tmp_path: Path) -> None:
    data = bytes(range(256)) * 20
    sender, receiver = _open_session(tmp_path, data)
    frames = list(sender.burst(3000))
    for f in frames:
        assert receiver.receive(f) is None
    for _ in range(50):
        for f in frames:
            assert receiver.receive(f) == "replay"
    assert receiver.rejected["replay"] == 50 * len(frames)
    assert receiver.stats["duplicate_bytes"] == 0


# --------------------------------------------------------------------------- bad arguments


def test_bad_work_and_settings_raise_input_error() -> None:
    sender = Sender(key=KEY)
    with pytest.raises(InputError, match="sha256"):
        sender.set_work([WorkItem("p", b"abc", 3, "00" * 32)])
    with pytest.raises(InputError, match="repeated"):
        sender.set_work([WorkItem.of("p", b"a"), WorkItem.of("p", b"b")])
    with pytest.raises(InputError, match="total_size"):
        sender.set_work([WorkItem.of("p", b"abc", 2)])
    with pytest.raises(InputError, match="product id"):
        sender.set_work([WorkItem.of("", b"abc")])
    with pytest.raises(InputError, match="payload_bytes"):
        SenderConfig(payload_bytes=0)
    with pytest.raises(InputError, match="max_payload_bytes"):
        ReceiverConfig(max_payload_bytes=10)
    with pytest.raises(InputError, match="end_s"):
        PassWindow.constant(10.0, 5.0, 1e5)
    with pytest.raises(InputError, match="burst_s"):
        LinkTiming(burst_s=0.0)


def test_a_bad_rate_raises_input_error(tmp_path: Path) -> None:
    sender = Sender(key=KEY, session_ids=_ids())
    sender.set_work([WorkItem.of("p", b"abc")])
    window = PassWindow(0.0, 10.0, lambda t: 0.0)
    with pytest.raises(InputError, match="data rate"):
        run_pass(sender, Receiver(tmp_path, key=KEY), IdealChannel(), window)


def test_burst_is_lazy() -> None:
    sender = Sender(key=KEY, session_ids=_ids())
    sender.set_work([WorkItem.of("p", b"abc")])
    it: Iterator[bytes] = sender.burst(1000)
    assert sender.stats["frames_sent"] == 0
    sender.begin_pass()
    assert [_type(f) for f in sender.burst(1000)] == [FrameType.HAIL]
    del it


def test_a_sequence_jump_to_the_top_is_cheap_and_counted(tmp_path: Path) -> None:
    sender, receiver = _open_session(tmp_path, b"q" * 3000)
    top = _enc(receiver, FrameType.POLL, sender.session, 2**32 - 1)
    assert receiver.receive(top) is None
    assert receiver.receive(top) == "replay"
    assert receiver.receive(_enc(receiver, FrameType.POLL, sender.session, 5)) == "outside_window"


def test_empty_and_many_products_in_one_session(tmp_path: Path) -> None:
    products = {"empty": b"", **{f"p{k}": bytes([k]) * (100 * k + 1) for k in range(12)}}
    receiver = Receiver(tmp_path / "g", ReceiverConfig(max_open_products=3), key=KEY)
    ground = _Ground(receiver, products)
    sender = Sender(SenderConfig(max_open=2), key=KEY, on_confirmed=ground, session_ids=_ids())
    sender.set_work([WorkItem.of(p, b) for p, b in products.items()])
    rep = run_pass(sender, receiver, IdealChannel(), _window(0))
    assert rep.completed and set(rep.confirmed) == set(products)
    assert all(v == 1 for v in ground.confirmed.values())
    for p, b in products.items():
        if b:
            assert receiver.read(p) == b
    assert receiver.products()["empty"].held == ()


@pytest.mark.parametrize("ber", [3e-5, 1e-4, 3e-4])
def test_adaptive_payload_finds_the_best_frame_for_the_channel(tmp_path: Path, ber: float) -> None:
    products = _products(15, 4, 150_000, 200_000)
    channel = Channel(ChannelConfig(ber=ber), np.random.default_rng(15))
    receiver = Receiver(tmp_path / "g", ReceiverConfig(durable=False), key=KEY)
    sender = Sender(SenderConfig(payload_bytes=2048), key=KEY, session_ids=_ids())
    sender.set_work([WorkItem.of(p, b) for p, b in products.items()])
    run_pass(sender, receiver, channel, _window(0, length_s=20.0))
    chosen = sender.payload_bytes
    # The goodput of one frame, brute-forced over every payload on the 64-byte grid.
    grid = np.arange(64, 2049, 64)
    h = HEADER_BYTES + TRAILER_BYTES + 4
    goodput = grid / (grid + h) * (1.0 - ber) ** (8 * (grid + h))
    best = int(grid[np.argmax(goodput)])
    assert abs(chosen - best) <= 2 * 64, (chosen, best)
    assert goodput[grid == chosen][0] > 0.97 * goodput.max()


def test_fixed_payload_and_a_clean_channel_keep_the_largest_frame(tmp_path: Path) -> None:
    products = _products(16, 2, 50_000, 60_000)
    for adaptive, ch in (
        (False, Channel(ChannelConfig(ber=1e-4), np.random.default_rng(1))),
        (True, IdealChannel()),
    ):
        receiver = Receiver(tmp_path / str(adaptive), ReceiverConfig(durable=False), key=KEY)
        sender = Sender(
            SenderConfig(payload_bytes=512, adaptive_payload=adaptive),
            key=KEY,
            session_ids=_ids(),
        )
        sender.set_work([WorkItem.of(p, b) for p, b in products.items()])
        run_pass(sender, receiver, ch, _window(0, length_s=30.0))
        assert sender.payload_bytes == 512


def test_the_sender_counts_each_bad_reply_by_its_reason(tmp_path: Path) -> None:
    data = b"k" * 5000
    sender, _ = _open_session(tmp_path, data)  # offered as key 1, its first status taken
    sid, poll = sender.session, sender._turn_seq

    def status(seq: int, n: int, horizon: int, ranges: list[tuple[int, int]], **kw: int) -> bytes:
        body = struct.pack(">QQBH", n, horizon, 0, len(ranges))
        body += b"".join(struct.pack(">QQ", a, b) for a, b in ranges)
        return _enc(
            sender, FrameType.STATUS, sid, seq, ack=kw.get("ack", poll), product=1, payload=body
        )

    sha = hashlib.sha256(data).digest()
    cases = [
        (status(50, 4999, 4999, []), "bad_payload"),  # another prefix length
        (status(51, 5000, 6000, []), "bad_payload"),  # horizon past n
        (status(52, 5000, 5000, [(10, 5), (20, 30)]), "bad_payload"),  # empty range
        (status(53, 5000, 5000, [(0, 100), (50, 200)]), "bad_payload"),  # overlapping
        (status(54, 5000, 5000, [(0, 100)], ack=poll - 1), "stale"),
        (
            _enc(
                sender,
                FrameType.CONFIRM,
                sid,
                55,
                product=1,
                payload=struct.pack(">Q32s", 5000, b"\0" * 32),
            ),
            "confirm_mismatch",
        ),
        (
            _enc(
                sender,
                FrameType.CONFIRM,
                sid,
                56,
                product=3,
                payload=struct.pack(">Q32s", 5000, sha),
            ),
            "unknown_product",
        ),
        (_enc(sender, FrameType.COMMAND, sid, 57, payload=b"\0\0"), "bad_payload"),
        (_enc(sender, FrameType.DATA, sid, 58, product=1, payload=b"x"), "unexpected_type"),
        (_enc(sender, FrameType.HAIL_ACK, sid, 59, ack=poll, payload=b"\0"), "bad_payload"),
        (_enc(sender, FrameType.STATUS, sid + 1, 60), "wrong_session"),
    ]
    for buf, reason in cases:
        assert sender.receive(buf) == reason, reason
    assert sum(sender.rejected.values()) == len(cases)
    assert sender.held_bytes("p") == 0  # nothing of the bad reports was taken


@pytest.mark.parametrize(
    "text",
    [
        "[1, 2]",
        '{"format": 1, "product_id": "p", "total_size": 10, "held": [[0, 99]],'
        ' "verified_bytes": 0, "verified_sha256": ""}',
        '{"format": 2}',
    ],
)
def test_index_files_that_lie_are_refused(tmp_path: Path, text: str) -> None:
    receiver = Receiver(tmp_path / "g", key=KEY)
    sender = Sender(key=KEY, session_ids=_ids())
    sender.set_work([WorkItem.of("p", b"abc" * 10)])
    run_pass(sender, receiver, IdealChannel(), _window(0))
    (index,) = [p for p in (tmp_path / "g").glob("*.json") if p.name != "state.json"]
    index.write_text(text, encoding="utf-8")
    with pytest.raises(InputError, match="unreadable product index"):
        Receiver(tmp_path / "g", key=KEY)


def test_session_ids_from_an_rng_are_reproducible() -> None:
    hails = []
    for _ in range(2):
        sender = Sender(key=KEY, rng=np.random.default_rng(3))
        sender.set_work([])
        sender.begin_pass()
        hails.append([list(sender.burst(100)) for _ in range(3)])  # three unanswered hails
    assert hails[0] == hails[1]
    ids = {decode_frame(h[0], 100, key=KEY, context=b"").session for h in hails[0]}  # type: ignore[union-attr]
    assert len(ids) == 3 and 0 not in ids  # a fresh id for every hail
