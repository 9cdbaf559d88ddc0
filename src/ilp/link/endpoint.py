"""What both ends of the link share: the session and its sequence numbers.

``_Endpoint`` is the base of the gondola's ``Sender`` and of the ground's ``Receiver``: it
numbers this end's frames and acknowledges the other end's in each. ``_ReplayWindow`` is the
anti-replay window over the other end's sequence numbers. Neither is public API.
"""

from __future__ import annotations

from ilp.link.frames import FrameType, encode_frame

__all__: list[str] = []


class _ReplayWindow:
    """Anti-replay window over sequence numbers (the sliding bitmap of RFC 4303, §3.4.3)."""

    def __init__(self, size: int = 256) -> None:
        self.size = size
        self.top = 0
        self._bits = 0

    def fresh(self, seq: int) -> bool:
        if seq == 0:
            return False
        if seq > self.top:
            return True
        back = self.top - seq
        return back < self.size and not (self._bits >> back) & 1

    def mark(self, seq: int) -> None:
        if seq > self.top:
            jump = seq - self.top
            # A jump past the window clears it (and never builds a 2**32-bit integer).
            kept = (self._bits << jump) & ((1 << self.size) - 1) if jump < self.size else 0
            self._bits = kept | 1
            self.top = seq
        else:
            self._bits |= 1 << (self.top - seq)


class _Endpoint:
    """What both ends share: the session, this end's sequence counter and the window of the
    other end's sequence numbers (acknowledged in every frame)."""

    _session: int
    _seq: int
    _peer: _ReplayWindow

    def _frame(
        self, ftype: FrameType, *, product: int = 0, offset: int = 0, payload: bytes = b""
    ) -> bytes:
        self._seq += 1
        return encode_frame(
            ftype,
            self._session,
            self._seq,
            ack=self._peer.top,
            product=product,
            offset=offset,
            payload=payload,
        )
