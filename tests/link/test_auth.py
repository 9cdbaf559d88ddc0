"""The authenticated link: the key, the replay window, and both ends under hostile frames.

The fuzzing works on frames captured from a real session (the gondola's ``DATA`` burst and the
ground's reply) and checks that every altered, truncated, extended or replayed copy is
rejected, each with its reason, and that the true frame is still taken afterwards.
"""

from __future__ import annotations

import hashlib
import pickle
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ilp.errors import InputError
from ilp.ground.receiver import Receiver, ReceiverConfig
from ilp.link import (
    HEADER_BYTES,
    NONCE_BYTES,
    TRAILER_BYTES,
    FrameType,
    LinkKey,
    ReplayWindow,
    encode_frame,
    frame_context,
)
from ilp.link.endpoint import SEQ_MAX
from ilp.onboard.downlink.sender import Sender, WorkItem
from ilp.scenario import SIMULATOR_TEST_KEY_HEX, LinkSpec
from ilp.sim.channel import Channel, ChannelConfig
from ilp.sim.link_pass import IdealChannel, PassWindow, run_pass

KEY = LinkKey.from_hex(SIMULATOR_TEST_KEY_HEX)
OTHER = LinkKey(b"another ground station's key....")
DATA = bytes(range(256)) * 24  # 6144 B: six DATA frames of 1024 B

# --------------------------------------------------------------------------- the key


def test_a_key_is_at_least_16_bytes_and_never_shown() -> None:
    with pytest.raises(InputError, match="at least 16 bytes"):
        LinkKey(b"x" * 15)
    with pytest.raises(InputError, match="auth_key_hex: not hexadecimal"):
        LinkKey.from_hex("zz" * 16, where="auth_key_hex")
    with pytest.raises(InputError, match="auth_key_hex: must be at least 16 bytes"):
        LinkKey.from_hex("ab" * 15, where="auth_key_hex")
    secret = "c0ffee" * 8
    key = LinkKey.from_hex(secret)
    assert secret not in repr(key) and secret not in str(key) and "24 bytes" in repr(key)
    assert key == LinkKey(bytes.fromhex(secret)) and key != KEY
    with pytest.raises(TypeError, match="not pickled"):
        pickle.dumps(key)
    # RFC 4231, test case 5 (HMAC-SHA-256 truncated to 128 bits), with an empty context.
    rfc = LinkKey(b"\x0c" * 20)
    assert rfc.tag(b"", b"Test With Truncation").hex() == "a3b6167473100ee06e0c796c2955552b"
    assert rfc.verify(
        b"", b"Test With Truncation", bytes.fromhex("a3b6167473100ee06e0c796c2955552b")
    )
    assert not rfc.verify(b"x", b"Test With Truncation", rfc.tag(b"", b"Test With Truncation"))


def test_the_scenario_key_is_validated_with_a_named_error() -> None:
    assert LinkSpec().auth_key == KEY  # the simulator's published test key
    assert LinkSpec(auth_key_hex="00" * 32).auth_key == LinkKey(bytes(32))
    for bad, why in (("12" * 8 + "x", "not hexadecimal"), ("ab" * 10, "must be at least 16 bytes")):
        with pytest.raises(ValueError, match=f"auth_key_hex: {why}"):
            LinkSpec(auth_key_hex=bad)
    assert SIMULATOR_TEST_KEY_HEX not in repr(LinkSpec())


# --------------------------------------------------------------------------- the window


@settings(max_examples=200)
@given(st.integers(1, 70), st.lists(st.integers(0, 300), max_size=200))
def test_the_window_matches_its_definition(size: int, seqs: list[int]) -> None:
    """Fresh iff above the bottom of the window and never accepted before (a set model)."""
    window = ReplayWindow(size)
    taken: set[int] = set()
    for seq in seqs:
        fresh = seq > 0 and seq > window.top - size and seq not in taken
        assert window.fresh(seq) == fresh, (seq, window.top)
        assert window.seen(seq) == (seq in taken and seq > window.top - size)
        if fresh:
            window.mark(seq)
            taken.add(seq)


def test_a_jump_to_the_top_of_the_u32_space_is_cheap() -> None:
    window = ReplayWindow()
    window.mark(3)
    window.mark(SEQ_MAX)
    assert window.top == SEQ_MAX and window._bits.bit_length() <= window.size
    assert not window.fresh(SEQ_MAX) and not window.fresh(3) and not window.seen(3)


# --------------------------------------------------------------------------- both ends


def _turns(sender: Sender, receiver: Receiver, n: int, budget: int = 20_000) -> None:
    for _ in range(n):
        for f in sender.burst(budget):
            receiver.receive(f)
        for f in receiver.reply():
            sender.receive(f)


def _pair(root: Path, *, seed: int = 0, key: LinkKey = KEY) -> tuple[Sender, Receiver]:
    receiver = Receiver(
        root / "g", ReceiverConfig(durable=False), key=KEY, rng=np.random.default_rng(seed)
    )
    sender = Sender(key=key, rng=np.random.default_rng(seed + 1))
    sender.set_work([WorkItem.of("p", DATA)])
    sender.begin_pass()
    receiver.begin_pass()
    return sender, receiver


def _captured(root: Path, seed: int = 0) -> tuple[Sender, Receiver, list[bytes]]:
    """An open session and its next sender burst (not delivered)."""
    sender, receiver = _pair(root, seed=seed)
    _turns(sender, receiver, 2)  # hail; offer and its status
    assert sender.acquired and sender.held_bytes("p") == 0
    down = list(sender.burst(10_000))
    assert [FrameType(f[1]) for f in down[-2:]] == [FrameType.DATA, FrameType.POLL]
    return sender, receiver, down


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack(">I", zlib.crc32(body))


def _expected(altered: bytes, kind: str, repaired: bool, positions: list[int]) -> set[str]:
    """The reasons an altered frame may be rejected with."""
    minimum = HEADER_BYTES + TRAILER_BYTES
    if not repaired:  # the channel's damage, or a forger who leaves the CRC alone
        return {"truncated"} if kind == "truncate" and len(altered) < minimum else {"bad_crc"}
    if kind == "truncate":
        return {"truncated"}
    if kind == "extend":
        return {"bad_length"}
    if any(28 <= p < 32 for p in positions):  # the length field
        return {"oversize", "truncated", "bad_length"}
    if 1 in positions:  # the type: another context, or a type this end never takes
        return {"bad_tag", "unknown_type", "unexpected_type", "no_session"}
    return {"bad_tag"}


@st.composite
def _alterations(draw: st.DrawFn) -> tuple[str, bool, int, list[int], list[int], bytes]:
    kind = draw(st.sampled_from(["flip", "truncate", "extend"]))
    repaired = draw(st.booleans())
    index = draw(st.integers(0, 10_000))
    positions = draw(st.lists(st.integers(0, 2000), min_size=1, max_size=8, unique=True))
    masks = draw(st.lists(st.integers(1, 255), min_size=8, max_size=8))
    tail = draw(st.binary(min_size=1, max_size=64))
    return kind, repaired, index, positions, masks, tail


def _alter(
    frame: bytes, kind: str, repaired: bool, positions: list[int], masks: list[int], tail: bytes
) -> tuple[bytes, list[int]]:
    body = frame[:-4] if repaired else frame
    if kind == "flip":
        at = sorted({p % len(body) for p in positions})
        out = bytearray(body)
        for p, m in zip(at, masks, strict=False):
            out[p] ^= m
        altered, positions = bytes(out), at
    elif kind == "truncate":
        altered = body[: positions[0] % len(body)]
    else:
        altered = body + tail
    return (_with_crc(altered) if repaired else altered), positions


@settings(max_examples=300, deadline=None)
@given(_alterations(), st.booleans())
def test_every_altered_frame_is_rejected_with_its_reason(
    tmp_path_factory: pytest.TempPathFactory,
    alteration: tuple[str, bool, int, list[int], list[int], bytes],
    upward: bool,
) -> None:
    kind, repaired, index, positions, masks, tail = alteration
    sender, receiver, down = _captured(tmp_path_factory.mktemp("alt"))
    target: Sender | Receiver
    if upward:  # a ground reply (CONFIRM, STATUS) on its way to the gondola
        for f in down:
            assert receiver.receive(f) is None
        frames, target = receiver.reply(), sender
    else:
        frames, target = down, receiver
    frame = frames[index % len(frames)]
    altered, positions = _alter(frame, kind, repaired, positions, masks, tail)
    reason = target.receive(altered)
    assert reason in _expected(altered, kind, repaired, positions), (kind, repaired, reason)
    assert target.rejected[reason] == 1
    # Nothing of the altered copy was taken: the true frames all still are.
    for f in frames:
        assert target.receive(f) is None


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 1000), min_size=1, max_size=30), st.booleans())
def test_every_replayed_frame_is_rejected(
    tmp_path_factory: pytest.TempPathFactory, picks: list[int], upward: bool
) -> None:
    sender, receiver, down = _captured(tmp_path_factory.mktemp("rep"))
    for f in down:
        assert receiver.receive(f) is None
    up = receiver.reply()
    for f in up:
        assert sender.receive(f) is None
    frames, target = (up, sender) if upward else (down, receiver)
    for k in picks:
        assert target.receive(frames[k % len(frames)]) == "replay"
    assert target.rejected == {"replay": len(picks)}


def test_frames_of_an_earlier_session_fail_their_tag_in_the_next(tmp_path: Path) -> None:
    sender, receiver = _pair(tmp_path)
    hail = next(iter(sender.burst(4000)))
    assert receiver.receive(hail) is None
    hail_ack = receiver.reply()
    for f in hail_ack:
        sender.receive(f)
    down = list(sender.burst(4000))
    for f in down:
        receiver.receive(f)
    up = receiver.reply()
    # The next pass: a new session, new nonces; the old frames replayed into it.
    sender.begin_pass()
    receiver.begin_pass()
    _turns(sender, receiver, 2)
    assert sender.acquired
    assert receiver.receive(hail) == "replay"  # its session id is one of the recent ones
    assert {receiver.receive(f) for f in down} == {"bad_tag"}
    assert {sender.receive(f) for f in [*hail_ack, *up]} == {"bad_tag"}
    rep = run_pass(sender, receiver, IdealChannel(), PassWindow.constant(0.0, 60.0, 256_000.0))
    assert rep.completed and receiver.read("p") == DATA


@settings(max_examples=40, deadline=None)
@given(st.permutations(range(5)))
def test_frames_reordered_inside_the_window_are_taken(
    tmp_path_factory: pytest.TempPathFactory, order: list[int]
) -> None:
    sender, receiver, down = _captured(tmp_path_factory.mktemp("ord"))
    data = [f for f in down if FrameType(f[1]) is FrameType.DATA]
    assert len(data) >= 5
    rest = [f for f in down if FrameType(f[1]) is not FrameType.DATA]
    shuffled = [data[k] for k in order] + data[5:]
    for f in shuffled + rest:
        assert receiver.receive(f) is None
    assert receiver.rejected == {}
    for f in receiver.reply():
        sender.receive(f)
    _turns(sender, receiver, 3)
    assert receiver.read("p") == DATA


def test_a_frame_older_than_the_window_is_rejected(tmp_path: Path) -> None:
    sender, receiver, down = _captured(tmp_path)
    late = down[0]
    ahead = _sealed(receiver, FrameType.POLL, sender.session, _seq(late) + 2000)
    assert receiver.receive(ahead) is None
    assert receiver.receive(late) == "outside_window"


def _seq(frame: bytes) -> int:
    return int(struct.unpack_from(">I", frame, 8)[0])


def _sealed(
    end: Sender | Receiver,
    ftype: FrameType,
    session: int,
    seq: int,
    *,
    key: LinkKey = KEY,
    **kw: int | bytes,
) -> bytes:
    """A frame tagged in ``end``'s session (its nonces travel in clear) under ``key``."""
    ctx = end.auth_context
    context = frame_context(ftype, ctx[:NONCE_BYTES], ctx[NONCE_BYTES:]) or b""
    return encode_frame(ftype, session, seq, key=key, context=context, **kw)  # type: ignore[arg-type]


def test_a_forged_confirm_without_the_key_is_rejected(tmp_path: Path) -> None:
    """Everything right but the key: the session, the sequence, the product key, the length and
    the digest (all seen on the air in the offer), the nonces, the format."""
    confirmed: list[tuple[str, int, str]] = []
    sender, receiver = _pair(tmp_path)
    sender.on_confirmed = lambda p, n, h: confirmed.append((p, n, h))
    _turns(sender, receiver, 1)
    for f in sender.burst(4000):
        receiver.receive(f)
    up = receiver.reply()  # the status of the offer: a real frame of the ground's
    for f in up:
        assert sender.receive(f) is None
    body = struct.pack(">Q32s", len(DATA), hashlib.sha256(DATA).digest())
    for seq, key in ((1000, OTHER), (1001, LinkKey(b"\0" * 32))):
        forged = _sealed(sender, FrameType.CONFIRM, sender.session, seq, key=key, product=1,
                         payload=body)  # fmt: skip
        assert sender.receive(forged) == "bad_tag"
    # Copying a real frame's tag onto the forged bytes does not help either.
    real = up[-1]
    forged = _sealed(sender, FrameType.CONFIRM, sender.session, 1002, key=OTHER, product=1,
                     payload=body)  # fmt: skip
    forged = _with_crc(forged[:-20] + real[-20:-4])
    assert sender.receive(forged) == "bad_tag"
    assert confirmed == [] and sender.rejected == {"bad_tag": 3}
    # The real ground confirms it after the real bytes arrive.
    rep = run_pass(sender, receiver, IdealChannel(), PassWindow.constant(0.0, 60.0, 256_000.0))
    assert rep.completed and [p for p, _, _ in confirmed] == ["p"]


def test_another_key_delivers_nothing(tmp_path: Path) -> None:
    sender, receiver = _pair(tmp_path, key=OTHER)
    seen: list[str] = []
    sender.on_confirmed = lambda p, n, h: seen.append(p)
    rep = run_pass(sender, receiver, IdealChannel(), PassWindow.constant(0.0, 20.0, 256_000.0))
    assert not rep.completed and seen == [] and receiver.products() == {}
    assert set(receiver.rejected) == {"bad_tag"} and receiver.stats["sessions"] == 0


def test_a_receiver_without_a_key_takes_nothing(tmp_path: Path) -> None:
    sender, _ = _pair(tmp_path)
    reader = Receiver(tmp_path / "r")  # reading a ground folder needs no key
    assert reader.receive(next(iter(sender.burst(4000)))) == "bad_tag"
    assert reader.reply() == []


def test_the_sender_rehails_before_its_sequence_numbers_run_out(tmp_path: Path) -> None:
    sender, receiver = _pair(tmp_path)
    _turns(sender, receiver, 2)
    first = sender.session
    sender._seq = SEQ_MAX - 20  # as if 2**32 frames had gone out in this session
    frames = list(sender.burst(20_000))
    assert [FrameType(f[1]) for f in frames] == [FrameType.HAIL] and sender.session != first
    rep = run_pass(sender, receiver, IdealChannel(), PassWindow.constant(0.0, 60.0, 256_000.0))
    assert rep.completed and receiver.read("p") == DATA


def test_the_receiver_ends_a_session_before_its_sequence_numbers_run_out(
    tmp_path: Path,
) -> None:
    sender, receiver = _pair(tmp_path)
    _turns(sender, receiver, 2)
    first = sender.session
    receiver._seq = SEQ_MAX - 5
    for f in sender.burst(4000):
        receiver.receive(f)
    assert receiver.reply() == [] and receiver.auth_context == b""  # the session is over
    # The sender hears nothing, hails anew after its silent turns, and finishes.
    rep = run_pass(sender, receiver, IdealChannel(), PassWindow.constant(0.0, 60.0, 256_000.0))
    assert rep.completed and sender.session != first and receiver.read("p") == DATA


def test_a_lossy_pass_with_the_key_still_delivers_and_confirms(tmp_path: Path) -> None:
    products = {f"p{k}": bytes([k]) * (20_000 + 997 * k) for k in range(6)}
    receiver = Receiver(tmp_path / "g", ReceiverConfig(durable=False), key=KEY)
    confirmed: list[str] = []
    sender = Sender(key=KEY, on_confirmed=lambda p, n, h: confirmed.append(p))
    sender.set_work([WorkItem.of(p, b) for p, b in products.items()])
    channel = Channel(
        ChannelConfig(ber=3e-5, mean_good_s=20.0, mean_dropout_s=1.0), np.random.default_rng(4)
    )
    rep = run_pass(sender, receiver, channel, PassWindow.constant(0.0, 120.0, 256_000.0))
    assert rep.completed and sorted(confirmed) == sorted(products)
    assert all(receiver.read(p) == b for p, b in products.items())
    # The channel's damage is caught by the CRC, not mistaken for forgery.
    assert rep.rejected.get("bad_crc", 0) >= 1 and "bad_tag" not in rep.rejected
