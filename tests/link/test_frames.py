"""Frames of the link protocol: round trip, and each fault named by its reason."""

from __future__ import annotations

import struct
import zlib

from hypothesis import given
from hypothesis import strategies as st

from ilp.link import HEADER_BYTES, TRAILER_BYTES, FrameType, decode_frame, encode_frame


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
    buf = encode_frame(ftype, session, seq, ack=seq ^ 5, product=7, offset=offset, payload=payload)
    assert len(buf) == HEADER_BYTES + len(payload) + TRAILER_BYTES
    assert zlib.crc32(buf[:-4]) == struct.unpack(">I", buf[-4:])[0]
    frame = decode_frame(buf, 300)
    assert not isinstance(frame, str)
    assert (frame.type, frame.session, frame.seq, frame.ack) == (ftype, session, seq, seq ^ 5)
    assert (frame.product, frame.offset, frame.payload) == (7, offset, payload)


def test_decode_names_each_fault() -> None:
    good = encode_frame(FrameType.DATA, 1, 1, payload=b"x" * 10)
    assert decode_frame(good[:20], 64) == "truncated"
    flipped = bytearray(good)
    flipped[HEADER_BYTES + 3] ^= 0x10
    assert decode_frame(bytes(flipped), 64) == "bad_crc"
    assert decode_frame(encode_frame(FrameType.DATA, 1, 1, version=9), 64) == "bad_version"
    assert decode_frame(good, 5) == "oversize"

    def forged(head: bytes, payload: bytes = b"") -> bytes:
        body = head + payload
        return body + struct.pack(">I", zlib.crc32(body))

    hdr = struct.Struct(">BBBBIIIIQI")
    assert decode_frame(forged(hdr.pack(1, 99, 0, 0, 1, 1, 0, 0, 0, 0)), 64) == "unknown_type"
    assert decode_frame(forged(hdr.pack(1, 6, 0, 7, 1, 1, 0, 0, 0, 0)), 64) == "bad_header"
    # a valid CRC around an absurd length field
    assert decode_frame(forged(hdr.pack(1, 6, 0, 0, 1, 1, 0, 1, 0, 2**32 - 1), b"ab"), 64) == (
        "oversize"
    )
    assert decode_frame(forged(hdr.pack(1, 6, 0, 0, 1, 1, 0, 1, 0, 40), b"ab"), 64) == "bad_length"
