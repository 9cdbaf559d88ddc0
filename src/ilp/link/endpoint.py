"""What both ends of the link share: the key, the session and its sequence numbers.

``_Endpoint`` is the base of the gondola's ``Sender`` and of the ground's ``Receiver``: it
numbers and tags this end's frames, acknowledges the other end's in each, and checks a
received frame's tag, session and sequence number against the replay window. It is not public
API.
"""

from __future__ import annotations

from ilp.link.auth import LinkKey, ReplayWindow
from ilp.link.frames import (
    FrameType,
    LinkFrame,
    Rejection,
    decode_frame,
    encode_frame,
    frame_context,
)

__all__: list[str] = []

SEQ_MAX = 0xFFFFFFFF
"""The last sequence number of a session (u32); an end never wraps, it ends the session."""


class _Endpoint:
    """What both ends share: the key, the session, this end's sequence counter, the session
    nonces the tags bind, and the window of the other end's sequence numbers (acknowledged in
    every frame)."""

    _key: LinkKey | None
    _session: int
    _seq: int
    _peer: ReplayWindow
    _sender_nonce: bytes
    _receiver_nonce: bytes
    _incoming: frozenset[FrameType]

    @property
    def auth_context(self) -> bytes:
        """The session's tag context (both nonces; shorter before the hail is answered)."""
        return self._sender_nonce + self._receiver_nonce

    def _clear_nonces(self) -> None:
        self._sender_nonce = b""
        self._receiver_nonce = b""

    def _seq_left(self) -> int:
        """Sequence numbers this end may still use in the session."""
        return SEQ_MAX - self._seq

    def _frame(
        self, ftype: FrameType, *, product: int = 0, offset: int = 0, payload: bytes = b""
    ) -> bytes:
        if self._key is None:
            raise RuntimeError("an endpoint without a link key cannot send")
        if self._seq >= SEQ_MAX:
            raise RuntimeError("sequence numbers exhausted: the session must end first")
        ctx = frame_context(ftype, self._sender_nonce, self._receiver_nonce)
        if ctx is None:
            raise RuntimeError(f"no session context for {ftype.name}")
        self._seq += 1
        return encode_frame(
            ftype,
            self._session,
            self._seq,
            key=self._key,
            context=ctx,
            ack=self._peer.top,
            product=product,
            offset=offset,
            payload=payload,
        )

    def _context_for(self, ftype: FrameType) -> bytes | Rejection:
        if ftype not in self._incoming:
            return Rejection.UNEXPECTED_TYPE
        ctx = frame_context(ftype, self._sender_nonce, self._receiver_nonce)
        return Rejection.NO_SESSION if ctx is None else ctx

    def _decode(self, buf: bytes, max_payload: int) -> LinkFrame | Rejection:
        return decode_frame(buf, max_payload, key=self._key, context=self._context_for)

    def _window_verdict(self, seq: int) -> Rejection | None:
        """None if ``seq`` is fresh; else ``REPLAY`` (seen) or ``OUTSIDE_WINDOW`` (too old)."""
        if self._peer.fresh(seq):
            return None
        return Rejection.REPLAY if self._peer.seen(seq) else Rejection.OUTSIDE_WINDOW
