"""Frames of the link protocol: round trip, and each fault named by its reason."""

from __future__ import annotations

import struct
import zlib

from hypothesis import given
from hypothesis import strategies as st

from ilp.link import (
    HEADER_BYTES,
    PROTOCOL_VERSION,
    TAG_BYTES,
    TRAILER_BYTES,
    FrameType,
    LinkKey,
    Rejection,
    decode_frame,
    encode_frame,
)

KEY = LinkKey(bytes(range(32)))
CTX = b"n" * 32


@given(
    st.sampled_from(list(FrameType)),
    st.integers(0, 2**32 - 1),
    st.integers(0, 2**32 - 1),
    st.integers(0, 2**64 - 1),
    st.binary(max_size=300),
)
def test_frame_round_trip(
    ftype: FrameType, session: int, seq: int, offset: int, payload: bytes
) -> None:
    buf = encode_frame(
        ftype, session, seq, key=KEY, context=CTX, ack=seq ^ 5, product=7, offset=offset,
        payload=payload,
    )  # fmt: skip
    assert len(buf) == HEADER_BYTES + len(payload) + TRAILER_BYTES
    assert zlib.crc32(buf[:-4]) == struct.unpack(">I", buf[-4:])[0]
    end = HEADER_BYTES + len(payload)
    assert buf[end : end + TAG_BYTES] == KEY.tag(CTX, buf[:end])
    frame = decode_frame(buf, 300, key=KEY, context=CTX)
    assert not isinstance(frame, str)
    assert (frame.type, frame.session, frame.seq, frame.ack) == (ftype, session, seq, seq ^ 5)
    assert (frame.product, frame.offset, frame.payload) == (7, offset, payload)


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack(">I", zlib.crc32(body))


def _tagged(head: bytes, payload: bytes = b"") -> bytes:
    """A frame with a valid tag and CRC around any header (what only a key holder makes)."""
    return _with_crc(head + payload + KEY.tag(CTX, head + payload))


def test_decode_names_each_fault() -> None:
    def dec(buf: bytes, max_payload: int = 64) -> object:
        return decode_frame(buf, max_payload, key=KEY, context=CTX)

    good = encode_frame(FrameType.DATA, 1, 1, key=KEY, context=CTX, payload=b"x" * 10)
    assert dec(good[:20]) == "truncated"
    flipped = bytearray(good)
    flipped[HEADER_BYTES + 3] ^= 0x10
    assert dec(bytes(flipped)) == "bad_crc"
    assert dec(good, 5) == "oversize"
    assert dec(_with_crc(good[:-8])) == "truncated"  # shorter than its length field says
    assert dec(_with_crc(good[:-4] + b"more")) == "bad_length"  # longer
    assert decode_frame(good, 64, key=KEY, context=b"other") == "bad_tag"
    assert decode_frame(good, 64, key=LinkKey(b"k" * 16), context=CTX) == "bad_tag"
    assert decode_frame(good, 64, key=None, context=CTX) == "bad_tag"
    assert dec(encode_frame(FrameType.DATA, 1, 1, key=KEY, context=CTX, version=9)) == (
        "bad_version"
    )
    hdr = struct.Struct(">BBBBIIIIQI")
    v = PROTOCOL_VERSION
    assert dec(_tagged(hdr.pack(v, 99, 0, 0, 1, 1, 0, 0, 0, 0))) == "unknown_type"
    assert dec(_tagged(hdr.pack(v, 6, 0, 7, 1, 1, 0, 0, 0, 0))) == "bad_header"
    # a valid tag and CRC around an absurd length field
    assert dec(_tagged(hdr.pack(v, 6, 0, 0, 1, 1, 0, 1, 0, 2**32 - 1), b"ab")) == "oversize"
    assert dec(_tagged(hdr.pack(v, 6, 0, 0, 1, 1, 0, 1, 0, 40), b"ab")) == "truncated"
    assert dec(_tagged(hdr.pack(v, 6, 0, 0, 1, 1, 0, 1, 0, 1), b"ab")) == "bad_length"
    # the context rule is asked with the frame's type, and its rejection is returned
    asked: list[FrameType] = []

    def rule(t: FrameType) -> bytes | Rejection:
        asked.append(t)
        return Rejection.NO_SESSION

    assert decode_frame(good, 64, key=KEY, context=rule) == "no_session"
    assert asked == [FrameType.DATA]
