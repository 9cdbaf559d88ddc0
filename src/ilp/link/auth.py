"""Frame authentication: the pre-shared key, the tag, and the context that binds a session.

Every frame carries a tag, HMAC-SHA256 (RFC 2104, FIPS 198-1) truncated to its first
:data:`TAG_BYTES` (16) bytes, over the session's context and the frame's header and payload::

    tag = HMAC-SHA256(key, context || header || payload)[:16]

The context makes a tag valid in one session only. The sender's ``HAIL`` carries a fresh
16-byte nonce, the receiver's ``HAIL_ACK`` another; the ``HAIL`` is tagged with an empty
context, the ``HAIL_ACK`` with the sender's nonce, and every later frame, either way, with both
nonces. A frame captured in one session therefore fails its tag in any other, and within a
session the sequence numbers and the replay window (:class:`ReplayWindow`) reject a frame seen
before.

Why 16 bytes: a forger's chance per attempt is 2**-128, and every attempt costs air time on a
link the ground watches; CCSDS SDLS (355.0-B) and the CCSDS cryptographic algorithms (352.0-B)
allow HMAC-SHA-256 with a truncated MAC, and IPsec's HMAC-SHA-256-128 (RFC 4868) truncates to
the same length; 16 bytes saved per frame is 1.5 % of a 1024-byte data frame. A tag is compared
with :func:`hmac.compare_digest` (constant time).
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

from ilp.errors import InputError

__all__ = [
    "KEY_MIN_BYTES",
    "NONCE_BYTES",
    "TAG_BYTES",
    "LinkKey",
    "ReplayWindow",
    "new_nonce",
]

TAG_BYTES = 16
"""Bytes of a frame's tag: HMAC-SHA256 truncated to 128 bits."""
KEY_MIN_BYTES = 16
"""Shortest pre-shared key accepted (128 bits)."""
NONCE_BYTES = 16
"""Bytes of each end's session nonce (in ``HAIL`` and ``HAIL_ACK``)."""


class LinkKey:
    """The link's pre-shared key. Its bytes are never shown: not by ``repr``, ``str`` or logs.

    Parameters
    ----------
    key : bytes
        At least :data:`KEY_MIN_BYTES` bytes (32 random bytes are the norm for HMAC-SHA256).

    Raises
    ------
    InputError
        If the key is shorter than 16 bytes.
    """

    __slots__ = ("_key",)

    def __init__(self, key: bytes) -> None:
        if len(key) < KEY_MIN_BYTES:
            raise InputError(
                f"link key must be at least {KEY_MIN_BYTES} bytes, got {len(key)} bytes"
            )
        self._key = bytes(key)

    @classmethod
    def from_hex(cls, text: str, *, where: str = "link key") -> LinkKey:
        """Read a key from hexadecimal (whitespace ignored).

        Parameters
        ----------
        text : str
            The key as hex digits, e.g. the output of ``openssl rand -hex 32``.
        where : str
            What to call the key in an error (the config field).

        Raises
        ------
        InputError
            If ``text`` is not hexadecimal or decodes to fewer than 16 bytes; the message
            names ``where`` and never repeats the text.
        """
        try:
            raw = bytes.fromhex("".join(text.split()))
        except ValueError:
            raise InputError(f"{where}: not hexadecimal") from None
        if len(raw) < KEY_MIN_BYTES:
            raise InputError(
                f"{where}: must be at least {KEY_MIN_BYTES} bytes "
                f"({2 * KEY_MIN_BYTES} hex digits), got {len(raw)} bytes"
            )
        return cls(raw)

    def tag(self, context: bytes, body: bytes | memoryview) -> bytes:
        """The tag of ``body`` (a frame's header and payload) in ``context``."""
        mac = hmac.new(self._key, context, hashlib.sha256)
        mac.update(body)
        return mac.digest()[:TAG_BYTES]

    def verify(self, context: bytes, body: bytes | memoryview, tag: bytes | memoryview) -> bool:
        """Whether ``tag`` is the tag of ``body`` in ``context`` (compared in constant time)."""
        return hmac.compare_digest(self.tag(context, body), bytes(tag))

    def __repr__(self) -> str:
        return f"LinkKey(<{len(self._key)} bytes, hidden>)"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LinkKey):
            return NotImplemented
        return hmac.compare_digest(self._key, other._key)

    def __hash__(self) -> int:
        # Hash a one-way function of the key, never the key itself.
        return hash(hashlib.sha256(b"ilp-link-key-hash" + self._key).digest())

    def __reduce__(self) -> tuple[object, ...]:
        raise TypeError("a LinkKey is not pickled (it would write the key out)")


def new_nonce() -> bytes:
    """A fresh session nonce from :mod:`secrets`."""
    return secrets.token_bytes(NONCE_BYTES)


class ReplayWindow:
    """Anti-replay window over the peer's sequence numbers (RFC 4303, §3.4.3).

    A sliding bitmap of the ``size`` sequence numbers up to the highest one accepted: a number
    above it is fresh and moves the window; one inside it is fresh once; one below it is
    rejected. Frames reordered by up to ``size - 1`` positions are accepted.

    Parameters
    ----------
    size : int
        Width of the window, in sequence numbers (1024 by default: more than the frames of
        one 2 s burst at 1 Mbit/s and 256-byte payloads, about 870, so a datagram network may
        reorder a whole burst; the bitmap is 128 bytes).
    """

    def __init__(self, size: int = 1024) -> None:
        if size < 1:
            raise InputError(f"replay window size must be >= 1, got {size}")
        self.size = size
        self.top = 0
        self._bits = 0

    def fresh(self, seq: int) -> bool:
        """Whether ``seq`` (sequence numbers start at 1) has not been seen and is not too old."""
        if seq <= 0:
            return False
        if seq > self.top:
            return True
        back = self.top - seq
        return back < self.size and not (self._bits >> back) & 1

    def seen(self, seq: int) -> bool:
        """Whether ``seq`` is inside the window and already marked (a replay, not a stale one)."""
        back = self.top - seq
        return seq > 0 and 0 <= back < self.size and bool((self._bits >> back) & 1)

    def mark(self, seq: int) -> None:
        """Record ``seq`` as seen (call only after the frame was accepted)."""
        if seq > self.top:
            jump = seq - self.top
            # A jump past the window clears it (and never builds a 2**32-bit integer).
            kept = (self._bits << jump) & ((1 << self.size) - 1) if jump < self.size else 0
            self._bits = kept | 1
            self.top = seq
        else:
            self._bits |= 1 << (self.top - seq)
