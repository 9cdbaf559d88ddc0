"""The gondola's end of the downlink link: it offers a pass's products and sends their bytes.

:class:`Sender` takes the planner's ordered work list for a pass (:class:`WorkItem`: a
product's codestream prefix and its digest); it hails, offers the products, sends ``DATA``
frames of the gaps the ground reports, answers the ground's commands, sizes its frames to the
loss it sees, and calls back once per prefix the ground confirms by SHA-256, after which the
flight store may delete its copy. It is driven by simulated time (no sockets, threads or
sleeping) and turns frames (bytes) into frames: the protocol is :mod:`ilp.link`'s, the
receiving end is ``ilp.ground.receiver.Receiver``, and ``ilp.sim.link_pass.run_pass`` plays a
pass between the two.
"""

from __future__ import annotations

import hashlib
import math
import secrets
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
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
)
from ilp.link.auth import NONCE_BYTES, LinkKey, ReplayWindow, new_nonce
from ilp.link.endpoint import _Endpoint
from ilp.link.frames import (
    _COMMAND,
    _CONFIRM,
    _HAIL,
    _LIST_ENTRY,
    _OFFER,
    _STATUS,
    _STATUS_REFUSED,
    _TO_SENDER,
    _TURN_ANSWERS,
)
from ilp.link.ranges import _parse_ranges

__all__ = ["Sender", "SenderConfig", "WorkItem"]

_U32 = 0xFFFFFFFF
_AIR_OVERHEAD = HEADER_BYTES + TRAILER_BYTES + 4  # header, tag, CRC and the radio's sync marker
_LOSS_DECAY = 0.8
_MAX_PAYLOAD = 65535
_MAX_ID_BYTES = 255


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
    key : LinkKey
        The link's pre-shared key: every frame sent is tagged with it, and a frame received
        whose tag it does not verify is rejected (``bad_tag``), so nothing but the ground that
        holds the key can confirm (and so delete) a product.
    on_confirmed : callable (product_id, n_bytes, sha256_hex) -> None, optional
        Called once per product prefix when the receiver confirms it holds the bytes
        ``[0, n_bytes)`` with that digest; the store marks it confirmed and may delete it.
    on_command : callable (bytes) -> bytes, optional
        Handles ``CommandCode.USER`` commands; without it they are answered ``UNSUPPORTED``.
    session_ids : callable () -> int, optional
        Source of session ids (1 .. 2**32 - 1), one per hail.
    rng : numpy.random.Generator, optional
        Draws the session ids when ``session_ids`` is not given, and the session nonces (a
        reproducible run); without it, they come from :mod:`secrets`.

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
        key: LinkKey,
        on_confirmed: ConfirmedCallback | None = None,
        on_command: CommandCallback | None = None,
        session_ids: Callable[[], int] | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.config = config or SenderConfig()
        self._key = key
        self._incoming = _TO_SENDER
        self.on_confirmed = on_confirmed
        self.on_command = on_command
        if session_ids is None:
            if rng is not None:
                gen = rng
                session_ids = lambda: int(gen.integers(1, _U32, endpoint=True))  # noqa: E731
            else:
                session_ids = lambda: 1 + secrets.randbelow(_U32)  # noqa: E731
        self._session_ids = session_ids
        if rng is not None:
            gen_nonce = rng
            self._new_nonce = lambda: gen_nonce.bytes(NONCE_BYTES)
        else:
            self._new_nonce = new_nonce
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
        # A burst never runs out of sequence numbers: near the end of the u32 space (2**32
        # frames, years of a pass's rate) the session ends and a new hail opens a fresh one.
        most = len(self._pending_acks) + self.config.max_open + 3
        most += budget_bytes // (HEADER_BYTES + TRAILER_BYTES + 1)
        if (
            self._state == "hailing"
            or self._silent >= self.config.max_silent_turns
            or self._seq_left() < most
        ):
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
        self._peer = ReplayWindow()
        self._clear_nonces()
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
        self._sender_nonce = self._new_nonce()
        self.stats["hails"] += 1
        frame = self._frame(
            FrameType.HAIL, payload=_HAIL.pack(self.config.payload_bytes, self._sender_nonce)
        )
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
        frame = self._decode(buf, _MAX_PAYLOAD)
        if isinstance(frame, Rejection):
            return frame
        if self._state not in ("hailing", "open") or frame.session != self._session:
            return Rejection.WRONG_SESSION
        verdict = self._window_verdict(frame.seq)
        if verdict is not None:
            return verdict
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
        limit, nonce = _HAIL.unpack(frame.payload)
        if limit < 1:
            return Rejection.BAD_PAYLOAD
        if self._state == "open":
            # A repeat of the acknowledgement (the same nonce, or the session would change).
            return None if nonce == self._receiver_nonce else Rejection.BAD_PAYLOAD
        self._cap = min(self.config.payload_bytes, limit)
        self._payload = self._cap
        self._receiver_nonce = nonce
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
