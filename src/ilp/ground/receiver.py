"""The ground's end of the downlink link, and what it keeps on disk.

:class:`Receiver` (on the ground, or the relay side) takes the gondola's frames and persists
what it holds in a directory: per product one data file (the bytes at their offsets) and one
JSON index (the held ranges and the verified prefix, written atomically), and a ``state.json``
of its command counter and recent sessions, so a transfer resumes across passes and across a
crash. It reports held ranges in ``STATUS`` frames, confirms a complete prefix once its SHA-256
matches the offer, and sends commands. The protocol is :mod:`ilp.link`'s; the sending end is
``ilp.onboard.downlink.sender.Sender``, and ``ilp.sim.link_pass.run_pass`` plays a pass between
the two.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ilp.errors import InputError
from ilp.link import (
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
    _OFFER,
    _RANGE,
    _STATUS,
    _STATUS_REFUSED,
    _TO_RECEIVER,
)
from ilp.messages import ProductReceived

__all__ = ["CommandResult", "ProductRecord", "Receiver", "ReceiverConfig"]

_SHA_BYTES = 32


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

    def message(self, *, t_s: float, seq: int) -> ProductReceived:
        """The ground's telemetry of this record (``product_received``)."""
        return ProductReceived(
            seq=seq,
            t_s=t_s,
            product_id=self.product_id,
            total_bytes=self.total_size,
            received_bytes=sum(b - a for a, b in self.held),
            verified_bytes=self.verified_bytes,
            verified_sha256=self.verified_sha256 or None,
        )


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
    key : LinkKey, optional
        The link's pre-shared key: every frame sent is tagged with it, and a frame whose tag
        it does not verify is rejected (``bad_tag``). Without a key the receiver only reads
        its folder (every frame is rejected).
    on_command_ack : callable (CommandResult) -> None, optional
        Called once per command when its acknowledgement arrives.
    rng : numpy.random.Generator, optional
        Draws the session nonces (a reproducible run); without it, :mod:`secrets` does.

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
        key: LinkKey | None = None,
        on_command_ack: Callable[[CommandResult], None] | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.config = config or ReceiverConfig()
        self._key = key
        self._incoming = _TO_RECEIVER
        if rng is not None:
            gen = rng
            self._new_nonce: Callable[[], bytes] = lambda: gen.bytes(NONCE_BYTES)
        else:
            self._new_nonce = new_nonce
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
            ack = _HAIL.pack(self.config.max_payload_bytes, self._receiver_nonce)
            out = [self._frame(FrameType.HAIL_ACK, payload=ack)]
        elif self._session and self._seq_left() < self._most_reply_frames():
            # Sequence numbers never wrap: the session ends, the sender hears nothing and
            # hails a new one after its silent turns (2**32 frames: years at a pass's rate).
            self.flush()
            self._end_session()
            return []
        elif self._poll_seen or self._close_seen:
            self._poll_seen = False
            out = self._turn()
        else:
            return []
        self.stats["frames_sent"] += len(out)
        return out

    def _most_reply_frames(self) -> int:
        """A bound on the frames of one reply."""
        per_product = 1 + self.config.status_frames
        products = len(self._open) + len(self._refused)
        return self.config.max_commands_per_reply + per_product * products + 2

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
        self._peer = ReplayWindow()
        self._clear_nonces()
        self._open: dict[int, _Incoming] = {}
        self._refused: dict[int, int] = {}  # key -> declared n, answered STATUS refused
        self._dirty: set[str] = set()
        self._hail_seen = False
        self._poll_seen = False
        self._close_seen = False

    def _receive(self, buf: bytes) -> Rejection | None:
        frame = self._decode(buf, self.config.max_payload_bytes)
        if isinstance(frame, Rejection):
            return frame
        if frame.type is FrameType.HAIL:
            return self._on_hail(frame)
        if self._session == 0:
            return Rejection.NO_SESSION
        if frame.session != self._session:
            return Rejection.WRONG_SESSION
        verdict = self._window_verdict(frame.seq)
        if verdict is not None:
            return verdict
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
        self._sender_nonce = _HAIL.unpack(frame.payload)[1]
        self._receiver_nonce = self._new_nonce()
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
