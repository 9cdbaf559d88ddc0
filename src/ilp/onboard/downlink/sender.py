"""The downlink link protocol: hail, commands, selective-repeat transfer, confirmation.

Modelled on CCSDS Proximity-1 (CCSDS 211.0-B): a pass starts with a hail that opens a
session, the responder can send directives, and the data move as framed, sequence-numbered,
CRC-protected transfers. The reliable part is selective repeat with range acknowledgements
(the receiver reports which byte ranges of each product it holds, the sender resends only the
gaps) and an end-to-end receipt confirmation by SHA-256, after which the flight store may
delete its copy.

Two endpoints, driven by simulated time (no sockets, threads or sleeping):

* :class:`Sender`, on the gondola: given the planner's ordered work list for a pass
  (:class:`WorkItem`: a product's codestream prefix and its digest), it hails, offers products,
  sends ``DATA`` frames and answers commands.
* :class:`Receiver`, on the ground or relay side: persists what it holds in a directory (one
  data file and one JSON index per product, the index written atomically) so a transfer resumes
  across passes and across a crash; it reports held ranges, confirms complete prefixes and
  sends commands.

The link is half-duplex: the sender transmits a burst (offers, data, acknowledgements) closed
by a ``POLL``; after a turnaround the receiver answers (commands, ``CONFIRM`` and ``STATUS``
frames). ``ilp.sim.link_pass.run_pass`` plays a pass between the two over a simulated channel.

The frames, their checks, the range sets and what both ends share are :mod:`ilp.link`'s.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import secrets
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from ilp.errors import InputError
from ilp.link import (
    HEADER_BYTES,
    TRAILER_BYTES,
    CommandCode,
    CommandStatus,
    FrameType,
    LinkFrame,
    RangeSet,
    Rejection,
    decode_frame,
)
from ilp.link.endpoint import _Endpoint, _ReplayWindow
from ilp.link.frames import (
    _COMMAND,
    _CONFIRM,
    _HAIL,
    _LIST_ENTRY,
    _OFFER,
    _RANGE,
    _STATUS,
    _STATUS_REFUSED,
    _TO_RECEIVER,
    _TO_SENDER,
    _TURN_ANSWERS,
)
from ilp.link.ranges import _parse_ranges

__all__ = [
    "CommandResult",
    "ProductRecord",
    "Receiver",
    "ReceiverConfig",
    "Sender",
    "SenderConfig",
    "WorkItem",
]

_U32 = 0xFFFFFFFF
_AIR_OVERHEAD = 36 + 4  # header and CRC, and the attached sync marker of the radio
_LOSS_DECAY = 0.8
_MAX_PAYLOAD = 65535
_MAX_ID_BYTES = 255
_SHA_BYTES = 32


# --------------------------------------------------------------------------- the sender


@dataclass(frozen=True)
class WorkItem:
    """One product to deliver this pass: a prefix of its codestream.

    Parameters
    ----------
    product_id : str
        The product's id (1 to 255 bytes of UTF-8).
    data : bytes
        The prefix to deliver, ``codestream[:len(data)]``.
    total_size : int
        Size of the whole codestream in bytes, at least ``len(data)``.
    sha256 : str
        SHA-256 of ``data``, 64 lowercase hex digits.
    """

    product_id: str
    data: bytes
    total_size: int
    sha256: str

    @staticmethod
    def of(product_id: str, data: bytes, total_size: int | None = None) -> WorkItem:
        """A work item with its digest computed."""
        size = len(data) if total_size is None else total_size
        return WorkItem(product_id, data, size, hashlib.sha256(data).hexdigest())


@dataclass(frozen=True)
class SenderConfig:
    """Settings of the :class:`Sender`.

    Parameters
    ----------
    payload_bytes : int
        Data payload per ``DATA`` frame (lowered to the receiver's limit at the hail).
    max_open : int
        Products offered at once; the next is offered when one is confirmed or dropped.
    max_silent_turns : int
        Turns without one valid reply after which the sender hails again (a new session).
    command_cache : int
        How many command ids (and their results) are remembered to answer repeats.
    adaptive_payload : bool
        Size DATA payloads to the channel: the bit error rate is estimated from which frames
        the receiver reports lost, and the payload maximising the expected goodput of a frame,
        ``P / (P + H) * (1 - BER) ** (8 * (P + H))``, is used (between ``min_payload_bytes``
        and ``payload_bytes``, in steps of 64 bytes).
    min_payload_bytes : int
        Smallest adaptive payload.
    """

    payload_bytes: int = 1024
    max_open: int = 4
    max_silent_turns: int = 3
    command_cache: int = 4096
    adaptive_payload: bool = True
    min_payload_bytes: int = 64

    def __post_init__(self) -> None:
        if not 1 <= self.payload_bytes <= _MAX_PAYLOAD:
            raise InputError(
                f"SenderConfig.payload_bytes must be 1..{_MAX_PAYLOAD}, got {self.payload_bytes}"
            )
        if self.max_open < 1:
            raise InputError(f"SenderConfig.max_open must be >= 1, got {self.max_open}")
        if self.max_silent_turns < 1:
            raise InputError(
                f"SenderConfig.max_silent_turns must be >= 1, got {self.max_silent_turns}"
            )
        if self.command_cache < 1:
            raise InputError(f"SenderConfig.command_cache must be >= 1, got {self.command_cache}")
        if not 1 <= self.min_payload_bytes <= self.payload_bytes:
            raise InputError(
                f"SenderConfig.min_payload_bytes must be 1..payload_bytes, got "
                f"{self.min_payload_bytes}"
            )


@dataclass
class _Outgoing:
    item: WorkItem
    key: int
    sha: bytes
    status_known: bool = False
    missing: RangeSet = field(default_factory=RangeSet)
    held: RangeSet = field(default_factory=RangeSet)
    unjudged: list[tuple[int, int]] = field(default_factory=list)  # DATA of the last burst
    sent: RangeSet = field(default_factory=RangeSet)


ConfirmedCallback = Callable[[str, int, str], None]
CommandCallback = Callable[[bytes], bytes]


class Sender(_Endpoint):
    """The gondola's end of the link.

    Parameters
    ----------
    config : SenderConfig, optional
        Frame size, offers in flight, re-hail rule.
    on_confirmed : callable (product_id, n_bytes, sha256_hex) -> None, optional
        Called once per product prefix when the receiver confirms it holds the bytes
        ``[0, n_bytes)`` with that digest; the store marks it confirmed and may delete it.
    on_command : callable (bytes) -> bytes, optional
        Handles ``CommandCode.USER`` commands; without it they are answered ``UNSUPPORTED``.
    session_ids : callable () -> int, optional
        Source of session ids (1 .. 2**32 - 1), one per hail.
    rng : numpy.random.Generator, optional
        Draws the session ids when ``session_ids`` is not given (a reproducible run); without
        either, they come from :mod:`secrets`.

    Attributes
    ----------
    rejected : Counter
        Frames dropped, by reason (a :class:`~ilp.link.Rejection`).
    stats : Counter
        Events: ``frames_sent``, ``data_frames``, ``data_bytes``, ``retransmitted_frames``,
        ``retransmitted_bytes``, ``hails``, ``commands_executed``, ``duplicate_commands``,
        ``confirmed``, ``duplicate_confirms``.
    """

    _session: int
    _seq: int
    _turn_seq: int
    _silent: int
    _heard: bool
    _payload: int
    _cap: int

    def __init__(
        self,
        config: SenderConfig | None = None,
        *,
        on_confirmed: ConfirmedCallback | None = None,
        on_command: CommandCallback | None = None,
        session_ids: Callable[[], int] | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.config = config or SenderConfig()
        self.on_confirmed = on_confirmed
        self.on_command = on_command
        if session_ids is None:
            if rng is not None:
                gen = rng
                session_ids = lambda: int(gen.integers(1, _U32, endpoint=True))  # noqa: E731
            else:
                session_ids = lambda: 1 + secrets.randbelow(_U32)  # noqa: E731
        self._session_ids = session_ids
        self.rejected: Counter[str] = Counter()
        self.stats: Counter[str] = Counter()
        self._work: list[WorkItem] = []
        self._confirmed: set[tuple[str, int, str]] = set()
        self._dropped: dict[str, str] = {}
        self._commands: OrderedDict[int, tuple[CommandStatus, bytes]] = OrderedDict()
        self._pass_confirmed: list[str] = []
        # Frames judged arrived or lost, decayed each turn: the channel estimate outlives
        # sessions (the same radio, the same relay).
        self._loss_frames = 0.0
        self._loss_lost = 0.0
        self._loss_bits = 0.0
        self._reset_session()
        self._state: Literal["idle", "hailing", "open", "closed"] = "idle"

    # -- public API

    def set_work(self, items: Sequence[WorkItem]) -> None:
        """Replace the work list (in the planner's order) and end any session.

        Raises
        ------
        InputError
            If an item's id is empty, too long or repeated, its digest does not match its
            data, or its total size is smaller than its data.
        """
        seen: set[str] = set()
        for k, it in enumerate(items):
            where = f"work item {k} ({it.product_id!r})"
            raw = it.product_id.encode("utf-8", "surrogatepass")
            if not 1 <= len(raw) <= _MAX_ID_BYTES:
                raise InputError(f"{where}: product id must be 1..255 bytes of UTF-8")
            if it.product_id in seen:
                raise InputError(f"{where}: product id repeated in the work list")
            seen.add(it.product_id)
            if it.total_size < len(it.data):
                raise InputError(
                    f"{where}: total_size {it.total_size} is less than the data ({len(it.data)} B)"
                )
            if hashlib.sha256(it.data).hexdigest() != it.sha256.lower():
                raise InputError(f"{where}: sha256 does not match the data")
        self._work = list(items)
        self._dropped = {}
        self._state = "idle"
        self._reset_session()

    def begin_pass(self) -> None:
        """Start a pass: the next burst hails (Proximity-1 opens a session every pass)."""
        self._state = "hailing"
        self._reset_session()
        self._pass_confirmed = []

    @property
    def done(self) -> bool:
        """Whether every work item is confirmed or dropped."""
        return all(self._finished(it) for it in self._work)

    @property
    def closed(self) -> bool:
        """Whether the session was closed by a ``CLOSE_ACK``."""
        return self._state == "closed"

    @property
    def acquired(self) -> bool:
        """Whether a session is open."""
        return self._state == "open"

    @property
    def session(self) -> int:
        """The current session id (0: none)."""
        return self._session

    @property
    def dropped(self) -> Mapping[str, str]:
        """Products dropped from the work list, with why (``"cancelled"``, ``"refused"``)."""
        return dict(self._dropped)

    @property
    def confirmed_this_pass(self) -> list[str]:
        """Product ids confirmed since :meth:`begin_pass`."""
        return list(self._pass_confirmed)

    def held_bytes(self, product_id: str) -> int | None:
        """Bytes of a product's prefix the receiver last reported holding (None: no report)."""
        for out in self._open.values():
            if out.item.product_id == product_id and out.status_known:
                return out.held.total
        return None

    def burst(self, budget_bytes: int) -> Iterator[bytes]:
        """The frames of the sender's next turn, about ``budget_bytes`` of them, in order.

        Acknowledgements and offers come first and the closing ``POLL`` last; data frames fill
        the rest of the budget, lowest missing offset first (at least one goes out). Frames are
        made as they are taken, so a turn the link cuts short counts only what went out.
        """
        if self._state in ("idle", "closed"):
            return
        if self._turn_seq and not self._heard:
            self._silent += 1
        self._heard = False
        if self._state == "hailing" or self._silent >= self.config.max_silent_turns:
            yield self._count(self._hail())
            return
        used = HEADER_BYTES + TRAILER_BYTES  # the POLL
        for f in self._acks():
            used += len(f)
            yield self._count(f)
        if self.done:
            self._turn_seq = self._seq + 1
            yield self._count(self._frame(FrameType.CLOSE))
            return
        self._open_more()
        for out in self._open.values():
            out.unjudged = []
        self._payload = self._choose_payload()
        self._loss_frames *= _LOSS_DECAY
        self._loss_lost *= _LOSS_DECAY
        self._loss_bits *= _LOSS_DECAY
        for out in list(self._open.values()):
            if not out.status_known and not self._finished(out.item):
                f = self._offer(out)
                used += len(f)
                yield self._count(f)
        first = True  # one data frame goes out even if the control frames fill the budget
        for out in list(self._open.values()):
            if not out.status_known or self._finished(out.item):
                continue
            while (span := out.missing.first()) is not None:
                room = budget_bytes - used - HEADER_BYTES - TRAILER_BYTES
                if room <= 0 and not first:
                    break
                s, e = span
                end = min(e, s + self._payload)
                if not first:
                    end = min(end, s + room)
                first = False
                out.missing.remove(s, end)
                used += HEADER_BYTES + TRAILER_BYTES + (end - s)
                yield self._count(self._data(out, s, end))
        self._turn_seq = self._seq + 1
        yield self._count(self._frame(FrameType.POLL))

    def _count(self, frame: bytes) -> bytes:
        self.stats["frames_sent"] += 1
        return frame

    def receive(self, buf: bytes) -> Rejection | None:
        """Take a frame from the receiver; return None, or why it was rejected."""
        reason = self._receive(buf)
        if reason is not None:
            self.rejected[reason] += 1
        return reason

    # -- internals

    def _reset_session(self) -> None:
        self._session = 0
        self._seq = 0
        self._turn_seq = 0
        self._silent = 0
        self._heard = False
        self._peer = _ReplayWindow()
        self._cap = self.config.payload_bytes
        self._payload = self._cap
        self._open: dict[int, _Outgoing] = {}
        self._by_id: dict[str, int] = {}
        self._next_key = 1
        self._pending_acks: list[tuple[FrameType, int, bytes]] = []

    def _finished(self, item: WorkItem) -> bool:
        return (
            item.product_id in self._dropped
            or (item.product_id, len(item.data), item.sha256.lower()) in self._confirmed
        )

    def _hail(self) -> bytes:
        self._reset_session()
        self._state = "hailing"
        self._session = self._session_ids() & _U32 or 1
        self.stats["hails"] += 1
        frame = self._frame(FrameType.HAIL, payload=_HAIL.pack(self.config.payload_bytes))
        self._turn_seq = self._seq
        return frame

    def _acks(self) -> list[bytes]:
        # Acknowledgements are numbered when they go out, in the order they were owed.
        frames = [self._frame(t, product=k, payload=p) for t, k, p in self._pending_acks]
        self._pending_acks = []
        return frames

    def _open_more(self) -> None:
        live = sum(1 for o in self._open.values() if not self._finished(o.item))
        for it in self._work:
            if live >= self.config.max_open:
                break
            if it.product_id in self._by_id or self._finished(it):
                continue
            key = self._next_key
            self._next_key += 1
            self._open[key] = _Outgoing(it, key, bytes.fromhex(it.sha256))
            self._by_id[it.product_id] = key
            live += 1

    def _offer(self, out: _Outgoing) -> bytes:
        raw = out.item.product_id.encode("utf-8", "surrogatepass")
        body = _OFFER.pack(len(out.item.data), out.item.total_size, out.sha, len(raw)) + raw
        return self._frame(FrameType.OFFER, product=out.key, payload=body)

    def _data(self, out: _Outgoing, start: int, end: int) -> bytes:
        n = end - start
        self.stats["data_frames"] += 1
        self.stats["data_bytes"] += n
        again = out.sent.covered(start, end)
        if again:
            self.stats["retransmitted_frames"] += 1
            self.stats["retransmitted_bytes"] += again
        out.sent.add(start, end)
        out.unjudged.append((start, end))
        return self._frame(
            FrameType.DATA, product=out.key, offset=start, payload=out.item.data[start:end]
        )

    def _receive(self, buf: bytes) -> Rejection | None:
        frame = decode_frame(buf, _MAX_PAYLOAD)
        if isinstance(frame, Rejection):
            return frame
        if frame.type not in _TO_SENDER:
            return Rejection.UNEXPECTED_TYPE
        if self._state not in ("hailing", "open") or frame.session != self._session:
            return Rejection.WRONG_SESSION
        if not self._peer.fresh(frame.seq):
            return Rejection.REPLAY
        if frame.type is FrameType.HAIL_ACK:
            reason = self._on_hail_ack(frame)
        elif self._state != "open":
            return Rejection.NO_SESSION
        elif frame.type is FrameType.STATUS:
            reason = self._on_status(frame)
        elif frame.type is FrameType.CONFIRM:
            reason = self._on_confirm(frame)
        elif frame.type is FrameType.COMMAND:
            reason = self._on_command(frame)
        else:  # CLOSE_ACK
            reason = None if frame.payload == b"" else Rejection.BAD_PAYLOAD
            if reason is None:
                self._state = "closed"
        if reason is None:
            self._peer.mark(frame.seq)
            # Only an answer to this turn's poll shows the session is alive and in step; a
            # session that hears none for max_silent_turns turns is hailed anew.
            if frame.ack == self._turn_seq and frame.type in _TURN_ANSWERS:
                self._heard = True
                self._silent = 0
        return reason

    def _on_hail_ack(self, frame: LinkFrame) -> Rejection | None:
        if len(frame.payload) != _HAIL.size:
            return Rejection.BAD_PAYLOAD
        if frame.ack != self._turn_seq:
            return Rejection.STALE
        (limit,) = _HAIL.unpack(frame.payload)
        if limit < 1:
            return Rejection.BAD_PAYLOAD
        if self._state == "open":
            return None  # a repeat of the acknowledgement
        self._cap = min(self.config.payload_bytes, limit)
        self._payload = self._cap
        self._state = "open"
        return None

    def _on_status(self, frame: LinkFrame) -> Rejection | None:
        if frame.product == 0:
            if frame.payload != b"":
                return Rejection.BAD_PAYLOAD
            return None if frame.ack == self._turn_seq else Rejection.STALE
        out = self._open.get(frame.product)
        if out is None:
            return Rejection.UNKNOWN_PRODUCT
        if len(frame.payload) < _STATUS.size:
            return Rejection.BAD_PAYLOAD
        n, horizon, flags, count = _STATUS.unpack_from(frame.payload, 0)
        start = frame.offset
        if n != len(out.item.data) or not start <= horizon <= n:
            return Rejection.BAD_PAYLOAD
        held = _parse_ranges(frame.payload, _STATUS.size, count, start, horizon)
        if held is None:
            return Rejection.BAD_PAYLOAD
        if frame.ack != self._turn_seq:
            return Rejection.STALE  # answers an older poll: the gaps it lists may be filled since
        if flags & _STATUS_REFUSED:
            self._dropped[out.item.product_id] = "refused"
            return None
        # The frame tells what is held in [start, horizon) as of this turn's poll; elsewhere
        # the last word stands (less what has been sent since).
        out.status_known = True
        self._judge(out, start, horizon, held)
        out.held.remove(start, horizon)
        out.missing.remove(start, horizon)
        for a, b in held:
            out.held.add(a, b)
        for a, b in held.gaps(start, horizon):
            out.missing.add(a, b)
        return None

    def _judge(self, out: _Outgoing, start: int, horizon: int, held: RangeSet) -> None:
        """Count the last burst's DATA frames in ``[start, horizon)`` as arrived or lost."""
        keep = []
        for a, b in out.unjudged:
            if start <= a and b <= horizon:
                self._loss_frames += 1.0
                self._loss_bits += 8.0 * (b - a + _AIR_OVERHEAD)
                self._loss_lost += 0.0 if held.contains(a, b) else 1.0
            else:
                keep.append((a, b))
        out.unjudged = keep

    def _choose_payload(self) -> int:
        """The payload for the next burst, from the estimated bit error rate."""
        cfg = self.config
        if not cfg.adaptive_payload or self._loss_frames < 16:
            return self._cap
        fer = min(self._loss_lost / self._loss_frames, 0.99)
        if fer <= 0:
            return self._cap
        # FER = 1 - (1 - BER)^bits for frames of the mean length; then the goodput of a frame,
        # P/(P+H) (1-BER)^(8(P+H)), is largest at P = (-H + sqrt(H^2 + 4H/x)) / 2 with
        # x = -8 ln(1 - BER).
        mean_bits = self._loss_bits / self._loss_frames
        x = -8.0 * math.log1p(-fer) / mean_bits
        h = float(_AIR_OVERHEAD)
        best = (-h + math.sqrt(h * h + 4.0 * h / x)) / 2.0
        lo = min(cfg.min_payload_bytes, self._cap)
        below = int(best // 64) * 64
        # The goodput is unimodal in P: the better of the two grid steps around the optimum.
        cands = {max(lo, min(self._cap, c)) for c in (below, below + 64) if c > 0} or {lo}
        return max(cands, key=lambda c: c / (c + h) * math.exp(-x * (c + h)))

    @property
    def payload_bytes(self) -> int:
        """The DATA payload of the last burst."""
        return self._payload

    def _on_confirm(self, frame: LinkFrame) -> Rejection | None:
        out = self._open.get(frame.product)
        if out is None:
            return Rejection.UNKNOWN_PRODUCT
        if len(frame.payload) != _CONFIRM.size:
            return Rejection.BAD_PAYLOAD
        n, sha = _CONFIRM.unpack(frame.payload)
        if n != len(out.item.data) or sha != out.sha:
            return Rejection.CONFIRM_MISMATCH
        key = (out.item.product_id, n, out.item.sha256.lower())
        if key in self._confirmed:
            self.stats["duplicate_confirms"] += 1
        else:
            # The callback runs first: if the store fails, nothing is acknowledged and the
            # receiver confirms again next turn.
            if self.on_confirmed is not None:
                self.on_confirmed(out.item.product_id, n, out.item.sha256.lower())
            self._confirmed.add(key)
            self._pass_confirmed.append(out.item.product_id)
            self.stats["confirmed"] += 1
            out.missing = RangeSet()
        self._pending_acks.append((FrameType.CONFIRM_ACK, out.key, frame.payload))
        return None

    def _on_command(self, frame: LinkFrame) -> Rejection | None:
        if len(frame.payload) < _COMMAND.size:
            return Rejection.BAD_PAYLOAD
        cid, code = _COMMAND.unpack_from(frame.payload, 0)
        if cid == 0:
            return Rejection.BAD_PAYLOAD
        args = frame.payload[_COMMAND.size :]
        cached = self._commands.get(cid)
        if cached is None:
            cached = self._execute(code, args)
            self._commands[cid] = cached
            while len(self._commands) > self.config.command_cache:
                self._commands.popitem(last=False)
            self.stats["commands_executed"] += 1
        else:
            self.stats["duplicate_commands"] += 1
        status, result = cached
        limit = self._payload - _COMMAND.size
        body = _COMMAND.pack(cid, int(status)) + result[: max(0, limit)]
        self._pending_acks.append((FrameType.COMMAND_ACK, 0, body))
        return None

    def _execute(self, code: int, args: bytes) -> tuple[CommandStatus, bytes]:
        if code == CommandCode.LIST:
            if args:
                return CommandStatus.BAD_ARGUMENT, b""
            return CommandStatus.OK, self._listing()
        if code == CommandCode.CANCEL:
            try:
                pid = args.decode("utf-8")
            except UnicodeDecodeError:
                return CommandStatus.BAD_ARGUMENT, b""
            if not any(it.product_id == pid and not self._finished(it) for it in self._work):
                return CommandStatus.NOT_FOUND, b""
            self._dropped[pid] = "cancelled"
            return CommandStatus.OK, b""
        if code == CommandCode.USER:
            if self.on_command is None:
                return CommandStatus.UNSUPPORTED, b""
            try:
                return CommandStatus.OK, bytes(self.on_command(args))
            except InputError:
                return CommandStatus.BAD_ARGUMENT, b""
        return CommandStatus.UNSUPPORTED, b""

    def _listing(self) -> bytes:
        """Work items not finished: count u16, then (n u64, total u64, id_len u8, id)."""
        body = b""
        count = 0
        room = self._payload - _COMMAND.size - 2
        for it in self._work:
            if self._finished(it):
                continue
            raw = it.product_id.encode("utf-8", "surrogatepass")
            entry = _LIST_ENTRY.pack(len(it.data), it.total_size, len(raw)) + raw
            if len(body) + len(entry) > room:
                break
            body += entry
            count += 1
        return count.to_bytes(2, "big") + body


# --------------------------------------------------------------------------- the receiver


@dataclass(frozen=True)
class ReceiverConfig:
    """Limits and settings of the :class:`Receiver`.

    Parameters
    ----------
    max_payload_bytes : int
        Largest frame payload accepted (advertised to the sender at the hail).
    max_product_bytes : int
        Largest product (total size) accepted; bigger offers are refused.
    max_ranges : int
        Most disjoint held ranges per product (a bound on fragmentation by hostile frames).
    max_open_products : int
        Most products offered in one session.
    max_commands_per_reply : int
        Pending commands sent in one reply.
    status_ranges : int
        Held ranges per STATUS frame (small frames survive a bad channel better).
    status_frames : int
        STATUS frames per product per reply; past them the report stops at a horizon.
    durable : bool
        fsync data files, index files and the directory (off only for scratch runs).
    """

    max_payload_bytes: int = 4096
    max_product_bytes: int = 1 << 32
    max_ranges: int = 4096
    max_open_products: int = 256
    max_commands_per_reply: int = 8
    status_ranges: int = 16
    status_frames: int = 16
    durable: bool = True

    def __post_init__(self) -> None:
        if not 64 <= self.max_payload_bytes <= 65535:
            raise InputError(
                f"ReceiverConfig.max_payload_bytes must be 64..65535, got {self.max_payload_bytes}"
            )
        for name in (
            "max_product_bytes",
            "max_ranges",
            "max_open_products",
            "status_ranges",
            "status_frames",
        ):
            if getattr(self, name) < 1:
                raise InputError(f"ReceiverConfig.{name} must be >= 1, got {getattr(self, name)}")


@dataclass(frozen=True)
class ProductRecord:
    """What the receiver holds of a product.

    Attributes
    ----------
    product_id : str
        The product's id.
    total_size : int
        The whole codestream's size, as offered.
    held : tuple of (int, int)
        Byte ranges received (all on disk after each turn and at the end of a pass).
    verified_bytes : int
        Length of the longest prefix whose SHA-256 matched an offer (with an empty digest:
        none).
    verified_sha256 : str
        That prefix's digest (hex; empty if none).
    """

    product_id: str
    total_size: int
    held: tuple[tuple[int, int], ...]
    verified_bytes: int
    verified_sha256: str


@dataclass(frozen=True)
class CommandResult:
    """A command's acknowledgement as the receiver took it."""

    command_id: int
    code: CommandCode
    status: CommandStatus
    result: bytes


class _Stored:
    """One product on disk: ``<name>.data`` (bytes at their offsets) and ``<name>.json``."""

    def __init__(self, root: Path, product_id: str, total_size: int) -> None:
        name = hashlib.sha256(product_id.encode("utf-8", "surrogatepass")).hexdigest()[:32]
        self.data_path = root / f"{name}.data"
        self.index_path = root / f"{name}.json"
        self.product_id = product_id
        self.total_size = total_size
        self.held = RangeSet()
        self.verified = 0
        self.verified_sha = ""
        self.pending: list[tuple[int, bytes]] = []

    def record(self) -> ProductRecord:
        return ProductRecord(
            self.product_id, self.total_size, tuple(self.held), self.verified, self.verified_sha
        )


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_atomic(path: Path, text: str, durable: bool) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        if durable:
            os.fsync(fh.fileno())
    os.replace(tmp, path)
    if durable:
        _fsync_dir(path.parent)


@dataclass
class _Incoming:
    stored: _Stored
    n: int
    sha: bytes
    confirmed: bool = False  # digest matched: CONFIRM goes out until acknowledged
    acked: bool = False


class Receiver(_Endpoint):
    """The ground (or relay) end of the link, persisting what it holds in ``directory``.

    Parameters
    ----------
    directory : path
        Folder of the received products (created if missing). Reopening a folder resumes.
    config : ReceiverConfig, optional
        Limits.
    on_command_ack : callable (CommandResult) -> None, optional
        Called once per command when its acknowledgement arrives.

    Attributes
    ----------
    rejected : Counter
        Frames dropped, by reason (a :class:`~ilp.link.Rejection`).
    stats : Counter
        Events: ``frames_sent``, ``goodput_bytes`` (new bytes received; on disk at the end of
        each turn), ``duplicate_bytes``,
        ``sessions``, ``confirms_sent``, ``digest_mismatch``, ``duplicate_acks``.

    Raises
    ------
    InputError
        If an index file in ``directory`` cannot be read.
    """

    _session: int
    _seq: int
    _hail_seen: bool
    _poll_seen: bool
    _close_seen: bool

    def __init__(
        self,
        directory: str | os.PathLike[str],
        config: ReceiverConfig | None = None,
        *,
        on_command_ack: Callable[[CommandResult], None] | None = None,
    ) -> None:
        self.config = config or ReceiverConfig()
        self.root = Path(directory)
        self.root.mkdir(parents=True, exist_ok=True)
        self.on_command_ack = on_command_ack
        self.rejected: Counter[str] = Counter()
        self.stats: Counter[str] = Counter()
        self._store: dict[str, _Stored] = {}
        self._recent_sessions: list[int] = []
        self._next_command = 1
        self._load()
        self._commands: OrderedDict[int, tuple[CommandCode, bytes]] = OrderedDict()
        self._results: dict[int, CommandResult] = {}
        self._end_session()

    # -- public API

    def begin_pass(self) -> None:
        """Start a pass: any session of an earlier pass is over."""
        self.flush()
        self._end_session()

    def flush(self) -> None:
        """Persist every byte received so far (data synced, then the index renamed in)."""
        for pid in sorted(self._dirty):
            self._flush(self._store[pid])
        self._dirty.clear()

    def queue_command(self, code: CommandCode, args: bytes = b"") -> int:
        """Queue a command for the sender; return its id. It is sent until acknowledged."""
        code = CommandCode(code)
        if len(args) > self.config.max_payload_bytes - _COMMAND.size:
            raise InputError(f"command arguments too long: {len(args)} B")
        cid = self._next_command
        self._next_command += 1
        self._save_state()
        self._commands[cid] = (code, bytes(args))
        return cid

    def command_result(self, command_id: int) -> CommandResult | None:
        """The acknowledgement of a command, once it has arrived."""
        return self._results.get(command_id)

    @property
    def pending_commands(self) -> list[int]:
        """Ids of the commands not yet acknowledged."""
        return list(self._commands)

    def products(self) -> dict[str, ProductRecord]:
        """What is held, by product id."""
        return {pid: s.record() for pid, s in self._store.items()}

    def read(self, product_id: str) -> bytes:
        """The verified prefix of a product (its SHA-256 matched the sender's offer).

        Raises
        ------
        InputError
            If nothing of the product has been verified.
        """
        s = self._store.get(product_id)
        if s is None or not s.verified_sha:
            raise InputError(f"product {product_id!r}: no verified bytes held")
        if s.verified == 0:
            return b""
        with open(s.data_path, "rb") as fh:
            return fh.read(s.verified)

    def receive(self, buf: bytes) -> Rejection | None:
        """Take a frame from the sender; return None, or why it was rejected."""
        reason = self._receive(buf)
        if reason is not None:
            self.rejected[reason] += 1
        return reason

    def reply(self) -> list[bytes]:
        """The receiver's turn: its frames if the sender's last burst asked for a reply."""
        if self._hail_seen:
            self._hail_seen = False
            self._poll_seen = False
            out = [
                self._frame(FrameType.HAIL_ACK, payload=_HAIL.pack(self.config.max_payload_bytes))
            ]
        elif self._poll_seen or self._close_seen:
            self._poll_seen = False
            out = self._turn()
        else:
            return []
        self.stats["frames_sent"] += len(out)
        return out

    # -- persistence

    def _load(self) -> None:
        state = self.root / "state.json"
        if state.exists():
            try:
                doc = json.loads(state.read_text(encoding="utf-8"))
                self._next_command = int(doc["next_command"])
                self._recent_sessions = [int(x) for x in doc["recent_sessions"]]
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                raise InputError(f"{state}: unreadable receiver state ({exc})") from exc
        for path in sorted(self.root.glob("*.json")):
            if path.name == "state.json":
                continue
            try:
                doc = json.loads(path.read_text(encoding="utf-8"))
                if doc.get("format") != 1:
                    raise ValueError(f"format {doc.get('format')!r}, expected 1")
                s = _Stored(self.root, str(doc["product_id"]), int(doc["total_size"]))
                spans = [(int(a), int(b)) for a, b in doc["held"]]
                if any(not 0 <= a < b <= s.total_size for a, b in spans):
                    raise ValueError(f"held ranges outside [0, {s.total_size}): {spans[:4]}")
                held = RangeSet(spans)
                s.verified = int(doc["verified_bytes"])
                s.verified_sha = str(doc["verified_sha256"])
                if s.verified_sha and len(bytes.fromhex(s.verified_sha)) != _SHA_BYTES:
                    raise ValueError("verified_sha256 is not a SHA-256")
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                raise InputError(f"{path}: unreadable product index ({exc})") from exc
            if s.index_path != path:
                raise InputError(f"{path}: index of {s.product_id!r} under another name")
            # The index never claims more than the data file has (it is written after the
            # data are synced); a shorter file means damage, and the claim is cut back.
            size = s.data_path.stat().st_size if s.data_path.exists() else 0
            s.held = held.clip(size)
            if not s.held.contains(0, s.verified):
                s.verified, s.verified_sha = 0, ""
            self._store[s.product_id] = s

    def _save_state(self) -> None:
        doc = {"next_command": self._next_command, "recent_sessions": self._recent_sessions}
        _write_atomic(self.root / "state.json", json.dumps(doc), self.config.durable)

    def _flush(self, s: _Stored) -> None:
        """Write pending bytes, sync, then commit the index (temp + fsync + rename)."""
        if s.pending:
            mode = "r+b" if s.data_path.exists() else "w+b"
            with open(s.data_path, mode) as fh:
                for offset, chunk in s.pending:
                    fh.seek(offset)
                    fh.write(chunk)
                fh.flush()
                if self.config.durable:
                    os.fsync(fh.fileno())
            s.pending = []
        doc = {
            "format": 1,
            "product_id": s.product_id,
            "total_size": s.total_size,
            "held": [list(r) for r in s.held],
            "verified_bytes": s.verified,
            "verified_sha256": s.verified_sha,
        }
        _write_atomic(s.index_path, json.dumps(doc), self.config.durable)

    def _digest(self, s: _Stored, n: int) -> bytes:
        h = hashlib.sha256()
        if not s.data_path.exists():
            return h.digest()  # nothing written yet: the digest of no bytes
        with open(s.data_path, "rb") as fh:
            left = n
            while left > 0:
                chunk = fh.read(min(left, 1 << 20))
                if not chunk:
                    break
                h.update(chunk)
                left -= len(chunk)
        return h.digest()

    # -- session

    def _end_session(self) -> None:
        self._session = 0
        self._seq = 0
        self._peer = _ReplayWindow()
        self._open: dict[int, _Incoming] = {}
        self._refused: dict[int, int] = {}  # key -> declared n, answered STATUS refused
        self._dirty: set[str] = set()
        self._hail_seen = False
        self._poll_seen = False
        self._close_seen = False

    def _receive(self, buf: bytes) -> Rejection | None:
        frame = decode_frame(buf, self.config.max_payload_bytes)
        if isinstance(frame, Rejection):
            return frame
        if frame.type not in _TO_RECEIVER:
            return Rejection.UNEXPECTED_TYPE
        if frame.type is FrameType.HAIL:
            return self._on_hail(frame)
        if self._session == 0:
            return Rejection.NO_SESSION
        if frame.session != self._session:
            return Rejection.WRONG_SESSION
        if not self._peer.fresh(frame.seq):
            return Rejection.REPLAY
        if frame.type is FrameType.DATA:
            reason = self._on_data(frame)
        elif frame.type is FrameType.OFFER:
            reason = self._on_offer(frame)
        elif frame.type is FrameType.CONFIRM_ACK:
            reason = self._on_confirm_ack(frame)
        elif frame.type is FrameType.COMMAND_ACK:
            reason = self._on_command_ack(frame)
        else:  # POLL, CLOSE
            reason = None if frame.payload == b"" and frame.product == 0 else Rejection.BAD_PAYLOAD
            if reason is None:
                if frame.type is FrameType.POLL:
                    self._poll_seen = True
                else:
                    self._close_seen = True
        if reason is None:
            self._peer.mark(frame.seq)
        return reason

    def _on_hail(self, frame: LinkFrame) -> Rejection | None:
        if len(frame.payload) != _HAIL.size or frame.seq != 1 or frame.session == 0:
            return Rejection.BAD_PAYLOAD
        if frame.session == self._session or frame.session in self._recent_sessions:
            return Rejection.REPLAY
        self.flush()
        self._end_session()
        self._session = frame.session
        self._peer.mark(frame.seq)
        self._hail_seen = True
        self._recent_sessions = [*self._recent_sessions[-255:], frame.session]
        self._save_state()
        self.stats["sessions"] += 1
        return None

    def _on_offer(self, frame: LinkFrame) -> Rejection | None:
        key = frame.product
        p = frame.payload
        if key == 0 or len(p) < _OFFER.size:
            return Rejection.BAD_PAYLOAD
        n, total, sha, k = _OFFER.unpack_from(p, 0)
        if len(p) != _OFFER.size + k or k == 0 or n > total:
            return Rejection.BAD_PAYLOAD
        try:
            pid = p[_OFFER.size :].decode("utf-8")
        except UnicodeDecodeError:
            return Rejection.BAD_PAYLOAD
        known = self._open.get(key)
        if known is not None:
            same = known.stored.product_id == pid and known.n == n and known.sha == sha
            return None if same and known.stored.total_size == total else Rejection.OFFER_CONFLICT
        if key in self._refused:
            return None if self._refused[key] == n else Rejection.OFFER_CONFLICT
        if any(o.stored.product_id == pid for o in self._open.values()):
            return Rejection.OFFER_CONFLICT
        stored = self._store.get(pid)
        reason: Rejection | None = None
        if total > self.config.max_product_bytes:
            reason = Rejection.PRODUCT_TOO_BIG
        elif sum(not o.acked for o in self._open.values()) >= self.config.max_open_products:
            reason = Rejection.TOO_MANY_PRODUCTS
        elif stored is not None and stored.total_size != total:
            reason = Rejection.PRODUCT_CONFLICT
        elif (
            stored is not None and 0 < n <= stored.verified and not self._prefix_ok(stored, n, sha)
        ):
            reason = Rejection.PRODUCT_CONFLICT
        if reason is not None:
            self._refused[key] = n  # answered with a refusing STATUS in the next reply
            return reason
        if stored is None:
            stored = _Stored(self.root, pid, total)
            self._store[pid] = stored
        self._open[key] = _Incoming(stored, n, sha)
        return None

    def _prefix_ok(self, s: _Stored, n: int, sha: bytes) -> bool:
        s_pending = bool(s.pending)
        if s_pending:
            self._flush(s)
        return self._digest(s, n) == sha

    def _on_data(self, frame: LinkFrame) -> Rejection | None:
        inc = self._open.get(frame.product)
        if inc is None:
            return (
                Rejection.REFUSED_PRODUCT
                if frame.product in self._refused
                else Rejection.UNKNOWN_PRODUCT
            )
        n = len(frame.payload)
        if n == 0:
            return Rejection.BAD_LENGTH
        if frame.offset + n > inc.n:
            return Rejection.OFFSET_OUT_OF_RANGE
        s = inc.stored
        gaps = s.held.gaps(frame.offset, frame.offset + n)
        if not gaps:
            self.stats["duplicate_bytes"] += n
            return None
        trial = s.held.copy()
        for a, b in gaps:
            trial.add(a, b)
        if len(trial) > self.config.max_ranges:
            return Rejection.TOO_FRAGMENTED
        # Bytes already held are kept as they are; only the gaps are written.
        for a, b in gaps:
            s.pending.append((a, frame.payload[a - frame.offset : b - frame.offset]))
        self.stats["duplicate_bytes"] += n - sum(b - a for a, b in gaps)
        self.stats["goodput_bytes"] += sum(b - a for a, b in gaps)
        s.held = trial
        self._dirty.add(s.product_id)
        return None

    def _on_confirm_ack(self, frame: LinkFrame) -> Rejection | None:
        inc = self._open.get(frame.product)
        if inc is None:
            return Rejection.UNKNOWN_PRODUCT
        if len(frame.payload) != _CONFIRM.size:
            return Rejection.BAD_PAYLOAD
        n, sha = _CONFIRM.unpack(frame.payload)
        if not inc.confirmed or n != inc.n or sha != inc.sha:
            return Rejection.CONFIRM_MISMATCH
        if inc.acked:
            self.stats["duplicate_acks"] += 1
        inc.acked = True
        return None

    def _on_command_ack(self, frame: LinkFrame) -> Rejection | None:
        if len(frame.payload) < _COMMAND.size:
            return Rejection.BAD_PAYLOAD
        cid, status = _COMMAND.unpack_from(frame.payload, 0)
        try:
            st = CommandStatus(status)
        except ValueError:
            return Rejection.BAD_PAYLOAD
        pending = self._commands.pop(cid, None)
        if pending is None:
            if cid in self._results:
                self.stats["duplicate_acks"] += 1
                return None
            return Rejection.UNKNOWN_COMMAND
        res = CommandResult(cid, pending[0], st, frame.payload[_COMMAND.size :])
        self._results[cid] = res
        if self.on_command_ack is not None:
            self.on_command_ack(res)
        return None

    def _turn(self) -> list[bytes]:
        """Persist, verify complete prefixes, then commands, confirmations and statuses."""
        self.flush()
        out: list[bytes] = []
        for cid, (code, args) in list(self._commands.items())[: self.config.max_commands_per_reply]:
            out.append(self._frame(FrameType.COMMAND, payload=_COMMAND.pack(cid, int(code)) + args))
        for key, inc in self._open.items():
            s = inc.stored
            if inc.acked:
                continue
            if not inc.confirmed and s.held.contains(0, inc.n):
                if self._digest(s, inc.n) == inc.sha:
                    inc.confirmed = True
                    if inc.n > s.verified or not s.verified_sha:
                        s.verified, s.verified_sha = inc.n, inc.sha.hex()
                        self._flush(s)
                else:
                    # Bytes that passed the CRC but not the digest (a CRC miss or a hostile
                    # frame): everything past the verified prefix is dropped and resent.
                    self.stats["digest_mismatch"] += 1
                    s.held = RangeSet([(0, s.verified)]) if s.verified else RangeSet()
                    self._flush(s)
            if inc.confirmed:
                self.stats["confirms_sent"] += 1
                out.append(
                    self._frame(
                        FrameType.CONFIRM, product=key, payload=_CONFIRM.pack(inc.n, inc.sha)
                    )
                )
            out += self._statuses(key, inc.n, s.held.clip(inc.n), 0)
        for key, n in self._refused.items():
            out += self._statuses(key, n, RangeSet(), _STATUS_REFUSED)
        if self._close_seen and not self._commands:
            self._close_seen = False
            out.append(self._frame(FrameType.CLOSE_ACK))
            return out
        self._close_seen = False
        # A short closing frame: the sender knows the session lives even when every longer
        # frame of the reply is corrupted.
        out.append(self._frame(FrameType.STATUS))
        return out

    def _statuses(self, key: int, n: int, held: RangeSet, flags: int) -> list[bytes]:
        """STATUS frames of one product: its held ranges, a few to a frame.

        Frame ``i`` covers ``[offset, horizon)`` (its header's offset and its payload's
        horizon), the spans tiling ``[0, n)`` in order, so a lost frame leaves only its span
        unknown. Past ``status_frames`` frames the report stops: beyond the last horizon the
        sender learns nothing this turn and sends nothing there.
        """
        k = min(
            self.config.status_ranges, (self.config.max_payload_bytes - _STATUS.size) // _RANGE.size
        )
        ranges = list(held)
        chunks = [ranges[i : i + k] for i in range(0, len(ranges), k)] or [[]]
        complete = len(chunks) <= self.config.status_frames
        chunks = chunks[: self.config.status_frames]
        out = []
        start = 0
        for i, chunk in enumerate(chunks):
            if i + 1 < len(chunks):
                end = chunks[i + 1][0][0]
            else:
                end = n if complete else chunk[-1][1]
            body = _STATUS.pack(n, end, flags, len(chunk)) + b"".join(
                _RANGE.pack(a, b) for a, b in chunk
            )
            out.append(self._frame(FrameType.STATUS, product=key, offset=start, payload=body))
            start = end
        return out
