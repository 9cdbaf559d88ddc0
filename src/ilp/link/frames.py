"""The link protocol's frames: header, frame types, payload layouts, and why a frame is dropped.

Every frame (big-endian)::

    version u8 | type u8 | flags u8 | reserved u8 | session u32 | seq u32 | ack u32
    | product u32 | offset u64 | length u32 | payload (length bytes) | tag (16) | crc32 u32

The tag is HMAC-SHA256 truncated to 16 bytes over the session's context, the header and the
payload (:mod:`ilp.link.auth`); the CRC-32 (``zlib.crc32``) covers everything before it and
tells channel errors from forgeries. :func:`encode_frame` packs a frame; :func:`decode_frame`
checks one and gives it back as a :class:`LinkFrame`, or the :class:`Rejection` that names its
fault. The payload layouts of the frame types (hail, offer, status, confirmation, command,
listing) are the structs here, which both ends pack and parse.
"""

from __future__ import annotations

import enum
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from ilp.link.auth import NONCE_BYTES, TAG_BYTES, LinkKey

__all__ = [
    "HEADER_BYTES",
    "PROTOCOL_VERSION",
    "TRAILER_BYTES",
    "CommandCode",
    "CommandStatus",
    "ContextFor",
    "Direction",
    "FrameType",
    "LinkFrame",
    "Rejection",
    "decode_frame",
    "encode_frame",
    "frame_context",
    "parse_listing",
]

PROTOCOL_VERSION = 2
"""Version 2: frames carry a tag (version 1 had only the CRC-32)."""
_HEADER = struct.Struct(">BBBBIIIIQI")
_CRC = struct.Struct(">I")
HEADER_BYTES = _HEADER.size
"""Bytes of the frame header (32)."""
TRAILER_BYTES = TAG_BYTES + _CRC.size
"""Bytes after the payload: the tag and the CRC-32 (16 + 4)."""

_OFFER = struct.Struct(">QQ32sB")
_STATUS = struct.Struct(">QQBH")
_RANGE = struct.Struct(">QQ")
_CONFIRM = struct.Struct(">Q32s")
_COMMAND = struct.Struct(">IB")
_HAIL = struct.Struct(f">H{NONCE_BYTES}s")  # largest payload, the session nonce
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
    TRUNCATED = "truncated"  # shorter than a frame, or than its length field says
    BAD_CRC = "bad_crc"
    BAD_TAG = "bad_tag"  # the tag does not verify: another key, altered, or another session
    BAD_VERSION = "bad_version"
    BAD_HEADER = "bad_header"
    UNKNOWN_TYPE = "unknown_type"
    OVERSIZE = "oversize"
    BAD_LENGTH = "bad_length"  # longer than its length field says; a DATA frame without bytes
    # either end: the frame in its session, its payload
    UNEXPECTED_TYPE = "unexpected_type"  # a type only this end sends
    NO_SESSION = "no_session"
    WRONG_SESSION = "wrong_session"
    REPLAY = "replay"  # a sequence number already seen in the window
    OUTSIDE_WINDOW = "outside_window"  # a sequence number below the replay window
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


ContextFor = Callable[[FrameType], "bytes | Rejection"]
"""An endpoint's rule for the context a received frame's tag is checked in: the context, or
the reason the frame cannot be taken (a type this end sends, no session yet)."""


def frame_context(ftype: FrameType, sender_nonce: bytes, receiver_nonce: bytes) -> bytes | None:
    """The context a frame's tag covers, from the session's nonces (None: not known yet).

    A ``HAIL`` has the empty context (it brings the sender's nonce), a ``HAIL_ACK`` the
    sender's nonce (it brings the receiver's), every other frame both nonces.
    """
    if ftype is FrameType.HAIL:
        return b""
    if ftype is FrameType.HAIL_ACK:
        return sender_nonce or None
    if not sender_nonce or not receiver_nonce:
        return None
    return sender_nonce + receiver_nonce


def encode_frame(
    type: FrameType,
    session: int,
    seq: int,
    *,
    key: LinkKey,
    context: bytes = b"",
    ack: int = 0,
    product: int = 0,
    offset: int = 0,
    payload: bytes = b"",
    flags: int = 0,
    version: int = PROTOCOL_VERSION,
) -> bytes:
    """Pack a frame, tag it and append its CRC-32.

    Parameters
    ----------
    type : FrameType
        The frame type.
    session, seq, ack, product : int
        Session id, this frame's sequence number, the highest sequence number received from
        the peer, and the product key (0: none); each 0 .. 2**32 - 1.
    key : LinkKey
        The link's pre-shared key.
    context : bytes
        The session context the tag binds (:func:`frame_context`).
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
    body = head + payload + key.tag(context, head + payload)
    return body + _CRC.pack(zlib.crc32(body))


def decode_frame(
    buf: bytes, max_payload: int, *, key: LinkKey | None, context: ContextFor | bytes
) -> LinkFrame | Rejection:
    """Parse and check a frame; return it, or the reason it is rejected.

    The checks run in this order, so that nothing of the header but its length and type is
    read before the tag is verified: ``TRUNCATED`` (shorter than a frame), ``BAD_CRC``,
    ``OVERSIZE`` (length field over ``max_payload``), ``TRUNCATED`` (shorter than the length
    field says) or ``BAD_LENGTH`` (longer), ``UNKNOWN_TYPE``, the rejection ``context`` gives,
    ``BAD_TAG``, then ``BAD_VERSION`` and ``BAD_HEADER`` (reserved byte set).

    Parameters
    ----------
    buf : bytes
        The frame as received.
    max_payload : int
        Largest payload accepted, in bytes.
    key : LinkKey or None
        The link's pre-shared key; None (an end with no key) rejects every frame ``BAD_TAG``.
    context : bytes or callable (FrameType) -> bytes or Rejection
        The context the tag is checked in, or the rule that gives it for the frame's type.

    Returns
    -------
    LinkFrame or Rejection
        The frame, or the reason.
    """
    size = len(buf)
    if size < HEADER_BYTES + TRAILER_BYTES:
        return Rejection.TRUNCATED
    view = memoryview(buf)
    (crc,) = _CRC.unpack_from(buf, size - _CRC.size)
    if zlib.crc32(view[: size - _CRC.size]) != crc:
        return Rejection.BAD_CRC
    version, ftype, flags, reserved, session, seq, ack, product, offset, length = (
        _HEADER.unpack_from(buf, 0)
    )
    if length > max_payload:
        return Rejection.OVERSIZE
    held = size - HEADER_BYTES - TRAILER_BYTES
    if held < length:
        return Rejection.TRUNCATED
    if held > length:
        return Rejection.BAD_LENGTH
    try:
        kind = FrameType(ftype)
    except ValueError:
        return Rejection.UNKNOWN_TYPE
    ctx = context(kind) if callable(context) else context
    if isinstance(ctx, Rejection):
        return ctx
    end = HEADER_BYTES + length
    if key is None or not key.verify(ctx, view[:end], view[end : end + TAG_BYTES]):
        return Rejection.BAD_TAG
    if version != PROTOCOL_VERSION:
        return Rejection.BAD_VERSION
    if reserved != 0:
        return Rejection.BAD_HEADER
    payload = bytes(buf[HEADER_BYTES:end])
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
