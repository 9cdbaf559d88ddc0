"""The link protocol's frames: header, frame types, payload layouts, and why a frame is dropped.

Every frame (big-endian)::

    version u8 | type u8 | flags u8 | reserved u8 | session u32 | seq u32 | ack u32
    | product u32 | offset u64 | length u32 | payload (length bytes) | crc32 u32

The CRC-32 (``zlib.crc32``) covers everything before it. :func:`encode_frame` packs a frame;
:func:`decode_frame` checks one and gives it back as a :class:`LinkFrame`, or the
:class:`Rejection` that names its fault. The payload layouts of the frame types (hail, offer,
status, confirmation, command, listing) are the structs here, which both ends pack and parse.
"""

from __future__ import annotations

import enum
import struct
import zlib
from dataclasses import dataclass
from typing import Literal

__all__ = [
    "HEADER_BYTES",
    "PROTOCOL_VERSION",
    "TRAILER_BYTES",
    "CommandCode",
    "CommandStatus",
    "Direction",
    "FrameType",
    "LinkFrame",
    "Rejection",
    "decode_frame",
    "encode_frame",
    "parse_listing",
]

PROTOCOL_VERSION = 1
_HEADER = struct.Struct(">BBBBIIIIQI")
_CRC = struct.Struct(">I")
HEADER_BYTES = _HEADER.size
"""Bytes of the frame header (32)."""
TRAILER_BYTES = _CRC.size
"""Bytes of the CRC-32 trailer (4)."""

_OFFER = struct.Struct(">QQ32sB")
_STATUS = struct.Struct(">QQBH")
_RANGE = struct.Struct(">QQ")
_CONFIRM = struct.Struct(">Q32s")
_COMMAND = struct.Struct(">IB")
_HAIL = struct.Struct(">H")
_LIST_ENTRY = struct.Struct(">QQB")

_STATUS_REFUSED = 0x01

Direction = Literal["to_receiver", "to_sender"]
"""Which way a frame travels: sender to receiver (data) or back (replies)."""


class FrameType(enum.IntEnum):
    """The frame types; the comment says which endpoint sends each."""

    HAIL = 1  # sender: open a session
    HAIL_ACK = 2  # receiver: session acquired
    COMMAND = 3  # receiver: a directive with an id
    COMMAND_ACK = 4  # sender: the directive's result
    OFFER = 5  # sender: a product prefix (id, length, total size, digest) under a key
    DATA = 6  # sender: bytes [offset, offset + length) of an offered product
    POLL = 7  # sender: end of a burst, the receiver's turn
    STATUS = 8  # receiver: held ranges of an offered product (key 0: nothing to report)
    CONFIRM = 9  # receiver: the prefix is held and its digest matches
    CONFIRM_ACK = 10  # sender: the confirmation was taken
    CLOSE = 11  # sender: nothing more to send this pass
    CLOSE_ACK = 12  # receiver: session closed


_TO_RECEIVER = frozenset(
    {
        FrameType.HAIL,
        FrameType.COMMAND_ACK,
        FrameType.OFFER,
        FrameType.DATA,
        FrameType.POLL,
        FrameType.CONFIRM_ACK,
        FrameType.CLOSE,
    }
)
_TURN_ANSWERS = frozenset({FrameType.HAIL_ACK, FrameType.STATUS, FrameType.CLOSE_ACK})
_TO_SENDER = frozenset(
    {
        FrameType.HAIL_ACK,
        FrameType.COMMAND,
        FrameType.STATUS,
        FrameType.CONFIRM,
        FrameType.CLOSE_ACK,
    }
)


class CommandCode(enum.IntEnum):
    """Directives the receiver can send to the gondola."""

    LIST = 1
    """List the pass's work items not yet confirmed (result: id, prefix length, total size)."""
    CANCEL = 2
    """Drop a product (argument: its id, UTF-8) from the rest of the pass."""
    USER = 3
    """Opaque bytes handed to the sender's ``on_command`` callback, which returns the result."""


class CommandStatus(enum.IntEnum):
    """How the sender took a command."""

    OK = 0
    NOT_FOUND = 1
    UNSUPPORTED = 2
    BAD_ARGUMENT = 3


class Rejection(enum.StrEnum):
    """Why an endpoint drops a frame; the value names it in the ``rejected`` counters (and so
    in the pass records and the flight summary)."""

    # decode_frame: the frame itself
    TRUNCATED = "truncated"
    BAD_CRC = "bad_crc"
    BAD_VERSION = "bad_version"
    BAD_HEADER = "bad_header"
    UNKNOWN_TYPE = "unknown_type"
    OVERSIZE = "oversize"
    BAD_LENGTH = "bad_length"  # also a DATA frame without bytes
    # either end: the frame in its session, its payload
    UNEXPECTED_TYPE = "unexpected_type"  # a type only this end sends
    NO_SESSION = "no_session"
    WRONG_SESSION = "wrong_session"
    REPLAY = "replay"
    BAD_PAYLOAD = "bad_payload"
    UNKNOWN_PRODUCT = "unknown_product"
    CONFIRM_MISMATCH = "confirm_mismatch"
    # the sender: a reply to an older poll or hail
    STALE = "stale"
    # the receiver: offers, data, command acknowledgements
    OFFER_CONFLICT = "offer_conflict"
    PRODUCT_TOO_BIG = "product_too_big"
    TOO_MANY_PRODUCTS = "too_many_products"
    PRODUCT_CONFLICT = "product_conflict"
    REFUSED_PRODUCT = "refused_product"
    OFFSET_OUT_OF_RANGE = "offset_out_of_range"
    TOO_FRAGMENTED = "too_fragmented"
    UNKNOWN_COMMAND = "unknown_command"


@dataclass(frozen=True)
class LinkFrame:
    """A decoded frame (the header fields and the payload)."""

    type: FrameType
    session: int
    seq: int
    ack: int
    product: int
    offset: int
    payload: bytes
    flags: int = 0


def encode_frame(
    type: FrameType,
    session: int,
    seq: int,
    *,
    ack: int = 0,
    product: int = 0,
    offset: int = 0,
    payload: bytes = b"",
    flags: int = 0,
    version: int = PROTOCOL_VERSION,
) -> bytes:
    """Pack a frame and append its CRC-32.

    Parameters
    ----------
    type : FrameType
        The frame type.
    session, seq, ack, product : int
        Session id, this frame's sequence number, the highest sequence number received from
        the peer, and the product key (0: none); each 0 .. 2**32 - 1.
    offset : int
        Byte offset of a ``DATA`` payload in its product (0 .. 2**64 - 1).
    payload : bytes
        The frame's payload.
    flags : int
        Type-specific flag bits (0 .. 255).
    version : int
        Protocol version; only tests of the rejection path set it.

    Returns
    -------
    bytes
        ``HEADER_BYTES + len(payload) + TRAILER_BYTES`` bytes.
    """
    head = _HEADER.pack(
        version, int(type), flags, 0, session, seq, ack, product, offset, len(payload)
    )
    body = head + payload
    return body + _CRC.pack(zlib.crc32(body))


def decode_frame(buf: bytes, max_payload: int) -> LinkFrame | Rejection:
    """Parse and check a frame; return it, or the reason it is rejected.

    Parameters
    ----------
    buf : bytes
        The frame as received.
    max_payload : int
        Largest payload accepted, in bytes.

    Returns
    -------
    LinkFrame or Rejection
        The frame, or one of ``TRUNCATED``, ``BAD_CRC``, ``BAD_VERSION``, ``BAD_HEADER``,
        ``UNKNOWN_TYPE``, ``BAD_LENGTH``, ``OVERSIZE``.
    """
    if len(buf) < HEADER_BYTES + TRAILER_BYTES:
        return Rejection.TRUNCATED
    (crc,) = _CRC.unpack_from(buf, len(buf) - TRAILER_BYTES)
    if zlib.crc32(memoryview(buf)[: len(buf) - TRAILER_BYTES]) != crc:
        return Rejection.BAD_CRC
    version, ftype, flags, reserved, session, seq, ack, product, offset, length = (
        _HEADER.unpack_from(buf, 0)
    )
    if version != PROTOCOL_VERSION:
        return Rejection.BAD_VERSION
    if reserved != 0:
        return Rejection.BAD_HEADER
    try:
        kind = FrameType(ftype)
    except ValueError:
        return Rejection.UNKNOWN_TYPE
    if length > max_payload:
        return Rejection.OVERSIZE
    if length != len(buf) - HEADER_BYTES - TRAILER_BYTES:
        return Rejection.BAD_LENGTH
    payload = bytes(buf[HEADER_BYTES : HEADER_BYTES + length])
    return LinkFrame(kind, session, seq, ack, product, offset, payload, flags)


def parse_listing(result: bytes) -> list[tuple[str, int, int]] | None:
    """Decode a ``LIST`` result into (product_id, prefix bytes, total size); None if bad."""
    if len(result) < 2:
        return None
    count = int.from_bytes(result[:2], "big")
    pos = 2
    out: list[tuple[str, int, int]] = []
    for _ in range(count):
        if pos + _LIST_ENTRY.size > len(result):
            return None
        n, total, k = _LIST_ENTRY.unpack_from(result, pos)
        pos += _LIST_ENTRY.size
        if pos + k > len(result):
            return None
        try:
            pid = result[pos : pos + k].decode("utf-8")
        except UnicodeDecodeError:
            return None
        pos += k
        out.append((pid, n, total))
    return out if pos == len(result) else None
