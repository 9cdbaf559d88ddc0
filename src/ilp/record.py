"""The flight record: a flight's messages in an MCAP file, for Foxglove, Lichtblick and replay.

:class:`FlightRecorder` is a :class:`~ilp.messages.Publisher`: every message published to it
is written twice, in JSON (MCAP message encoding ``json``, schemas ``jsonschema``):

- on ``/ilp/<kind>``, the ILP message itself (its :func:`~ilp.messages.encode` bytes; the
  schema is the model's JSON schema, named ``ilp.<Model>``, e.g. ``ilp.FrameAcquired``), so
  :func:`read_record` replays the record into the same messages;
- on Foxglove's topics, as Foxglove's well-known messages (``foxglove.CompressedImage``,
  ``foxglove.PoseInFrame``, ``foxglove.PosesInFrame``, ``foxglove.FrameTransform``,
  ``foxglove.Log``; :mod:`ilp.messages.foxglove`), so Foxglove and Lichtblick show the
  flight as it is.

Each message's MCAP log time (and publish time) is the flight's epoch plus its ``t_s``, in
nanoseconds since 1970; its MCAP sequence is the ILP ``seq``. A metadata record ``ilp.flight``
written first holds the epoch, the record and message versions and the caller's metadata.

Crash safety. The file is chunked (zstd): messages gather in the chunk in progress, in
memory, and each chunk is written whole, then the file is flushed to the operating system
(and synced to the disk with ``fsync=True``). A chunk closes when it reaches ``chunk_size``
bytes, when a message comes ``flush_interval_s`` of flight time or more after the chunk's
first (that message opens the next chunk), and at :meth:`FlightRecorder.flush`. A
flight that stops without :meth:`FlightRecorder.close` (a crash, a kill) leaves a file without
its summary (indexes, statistics) whose complete chunks hold every message up to the last
one flushed: :class:`FlightRecord` reads such a file by a linear scan and sets
``complete = False``. What is lost is the chunk in progress (at most ``flush_interval_s`` of
flight time or ``chunk_size`` bytes of messages) and, without ``fsync``, what the operating
system had not yet written when the power went.

Examples
--------
>>> from datetime import UTC, datetime
>>> from ilp.messages import StartCommand
>>> with FlightRecorder("run/flight.mcap", datetime(2026, 12, 13, tzinfo=UTC)) as rec:
...     rec.publish(StartCommand(seq=0, t_s=0.0, command_id=1))  # doctest: +SKIP
>>> [m.kind for m in read_record("run/flight.mcap")]  # doctest: +SKIP
['start']
"""

from __future__ import annotations

import json
import os
import struct
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import IO, Any, Self

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from ilp import messages
from ilp.errors import InputError
from ilp.messages.foxglove import FOXGLOVE_SCHEMAS, FoxgloveMessage, FoxgloveView, log_time_ns

__all__ = [
    "FLIGHT_METADATA",
    "ILP_TOPIC_PREFIX",
    "RECORD_VERSION",
    "ChannelSummary",
    "FlightRecord",
    "FlightRecorder",
    "RecordError",
    "ilp_topic",
    "read_record",
]

RECORD_VERSION = 1
"""The layout of the record (topics, metadata); it changes when a reader would misread it."""

FLIGHT_METADATA = "ilp.flight"
"""Name of the metadata record holding the epoch and the versions."""

ILP_TOPIC_PREFIX = "/ilp/"
"""Topics of the ILP messages: ``/ilp/<kind>``."""

_PROFILE = ""  # no MCAP profile: JSON with JSON schemas is self-describing


class RecordError(InputError):
    """A file that is not a readable flight record."""


def ilp_topic(kind: str) -> str:
    """The topic of an ILP message kind (``/ilp/frame_acquired``).

    Raises
    ------
    MessageError
        If the kind is unknown.
    """
    if kind not in messages.MESSAGE_TYPES:
        raise messages.MessageError(f"kind: unknown message kind {kind!r}")
    return ILP_TOPIC_PREFIX + kind


class FlightRecorder:
    """Writes a flight's messages to an MCAP file as they are published.

    Parameters
    ----------
    path : str or Path
        The file to write (``RUN_DIR/flight.mcap``); replaced if it exists. Its folder must
        exist.
    epoch_utc : datetime
        The flight's ``t_s = 0``, zoned (the scenario's start time).
    foxglove : bool
        Also write Foxglove's well-known messages (the default).
    chunk_size : int
        Bytes of messages at which a chunk is closed and written.
    flush_interval_s : float
        Flight time a chunk's messages may span before it is closed and written, seconds.
    fsync : bool
        Sync the file to the disk after every chunk (survives a power cut, not only a crash).
    track_every, track_max_poses : int
        How often the Foxglove tracks are written and how many poses they hold
        (:class:`~ilp.messages.foxglove.FoxgloveView`).
    metadata : mapping of str to str, optional
        More of the flight to keep in the ``ilp.flight`` metadata (the scenario, the seed).

    Raises
    ------
    InputError
        For bad settings or a file that cannot be created.
    """

    def __init__(
        self,
        path: str | Path,
        epoch_utc: datetime,
        *,
        foxglove: bool = True,
        chunk_size: int = 1 << 20,
        flush_interval_s: float = 60.0,
        fsync: bool = False,
        track_every: int = 1,
        track_max_poses: int = 200,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.epoch_utc = epoch_utc
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise InputError(f"chunk_size must be a positive integer, got {chunk_size!r}")
        if not (isinstance(flush_interval_s, int | float) and flush_interval_s > 0):
            raise InputError(f"flush_interval_s must be positive, got {flush_interval_s!r}")
        self._view = (
            FoxgloveView(epoch_utc, track_every=track_every, track_max_poses=track_max_poses)
            if foxglove
            else None
        )
        log_time_ns(epoch_utc, 0.0)  # the epoch is zoned and after 1970
        extra = dict(metadata or {})
        for key, value in extra.items():
            if not (isinstance(key, str) and isinstance(value, str)):
                raise InputError(f"metadata must map text to text, got {key!r}: {value!r}")
        self.flush_interval_s = float(flush_interval_s)
        self.fsync = fsync
        try:
            self._file: IO[bytes] = open(self.path, "wb")
        except OSError as exc:
            raise InputError(f"{self.path}: cannot create the record ({exc.strerror})") from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=_PROFILE, library=f"ilp; {LIBRARY_IDENTIFIER}")
        self._writer.add_metadata(
            FLIGHT_METADATA,
            {
                **extra,
                "record_version": str(RECORD_VERSION),
                "messages_version": str(messages.MESSAGES_VERSION),
                "epoch_utc": epoch_utc.isoformat(),
                "frame_id": "flight_plane",
            },
        )
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        #: Messages written per topic.
        self.counts: Counter[str] = Counter()
        self._chunk_t0_s: float | None = None  # flight time of the chunk in progress's start
        self._sync()
        self._written = self._file.tell()
        self.closed = False

    # ------------------------------------------------------------------ publishing

    def publish(self, message: messages.Message) -> None:
        """Write one message (and its Foxglove messages).

        Raises
        ------
        MessageError
            If ``message`` is not an ILP message.
        InputError
            If the recorder is closed, or the message's time is before 1970.
        """
        if self.closed:
            raise InputError(f"{self.path}: the record is closed")
        data = messages.encode(message)
        ns = log_time_ns(self.epoch_utc, message.t_s)
        self._before(message.t_s)
        kind = message.kind
        schema = f"ilp.{type(message).__name__}"
        if schema not in self._schema_ids:
            text = json.dumps(messages.message_json_schema(kind), separators=(",", ":"))
            self._schema_ids[schema] = self._writer.register_schema(
                schema, "jsonschema", text.encode("utf-8")
            )
        self._add(ilp_topic(kind), schema, data, ns, message.seq, {"ilp.kind": kind})
        if self._view is not None:
            for fm in self._view.convert(message):
                self._add_foxglove(fm)
        self._after()

    def flush(self) -> None:
        """Close the chunk in progress and write it, then flush (and with ``fsync``, sync)."""
        if self.closed:
            return
        self._writer.flush()
        self._sync()
        self._written = self._file.tell()
        self._chunk_t0_s = None

    def close(self) -> None:
        """Write the last tracks, the chunk in progress and the summary; close the file.

        Closing twice does nothing.
        """
        if self.closed:
            return
        if self._view is not None:
            for fm in self._view.finish():
                self._add_foxglove(fm)
        self._writer.finish()
        self._sync()
        self._file.close()
        self.closed = True

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abandon()

    def abandon(self) -> None:
        """Write the chunk in progress and close the file without the summary: the record of
        a flight that stopped early (read back with ``complete`` false)."""
        if self.closed:
            return
        self.flush()
        self._file.close()
        self.closed = True

    # ------------------------------------------------------------------ internals

    def _add_foxglove(self, fm: FoxgloveMessage) -> None:
        if fm.schema_name not in self._schema_ids:
            text = json.dumps(FOXGLOVE_SCHEMAS[fm.schema_name], separators=(",", ":"))
            self._schema_ids[fm.schema_name] = self._writer.register_schema(
                fm.schema_name, "jsonschema", text.encode("utf-8")
            )
        self._add(fm.topic, fm.schema_name, fm.json_bytes(), fm.log_time_ns, 0, {})

    def _add(
        self, topic: str, schema: str, data: bytes, ns: int, seq: int, meta: dict[str, str]
    ) -> None:
        channel = self._channel_ids.get(topic)
        if channel is None:
            channel = self._writer.register_channel(
                topic, "json", self._schema_ids[schema], metadata=meta
            )
            self._channel_ids[topic] = channel
        self._writer.add_message(channel, log_time=ns, data=data, publish_time=ns, sequence=seq)
        self.counts[topic] += 1

    def _before(self, t_s: float) -> None:
        """Close the chunk in progress if this message falls outside its time span."""
        if self._chunk_t0_s is None:
            self._chunk_t0_s = t_s
        elif abs(t_s - self._chunk_t0_s) >= self.flush_interval_s:
            self.flush()
            self._chunk_t0_s = t_s

    def _after(self) -> None:
        """Sync the file when the writer closed a chunk at its size."""
        if self._file.tell() != self._written:
            self._sync()
            self._written = self._file.tell()
            self._chunk_t0_s = None

    def _sync(self) -> None:
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())


# ---------------------------------------------------------------------- reading


@dataclass(frozen=True)
class ChannelSummary:
    """One topic of a record.

    Attributes
    ----------
    topic : str
        The topic.
    schema_name : str
        Its schema's name (``foxglove.CompressedImage``, ``ilp.FrameAcquired``).
    message_encoding : str
        ``json``.
    message_count : int
        Messages on it.
    """

    topic: str
    schema_name: str
    message_encoding: str
    message_count: int


class FlightRecord:
    """A flight record opened for reading (a complete one, or what a crash left).

    One iteration at a time: the iterators share the open file.

    Parameters
    ----------
    path : str or Path
        The MCAP file.

    Attributes
    ----------
    complete : bool
        The recorder closed the file (its summary is there); ``False``: the flight stopped
        before, and the record holds the messages of its complete chunks.
    epoch_utc : datetime
        The flight's ``t_s = 0``.
    metadata : dict of str to str
        The ``ilp.flight`` metadata.

    Raises
    ------
    RecordError
        If the file is missing, not MCAP, or not an ILP flight record of this version.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._file: IO[bytes] = open(self.path, "rb")
        except OSError as exc:
            raise RecordError(f"{self.path}: cannot open the record ({exc.strerror})") from None
        try:
            self.metadata = self._read_metadata()
            self.complete = self._has_summary()
        except BaseException:
            self._file.close()
            raise
        try:
            self.epoch_utc = datetime.fromisoformat(self.metadata["epoch_utc"])
            version = int(self.metadata["record_version"])
        except (KeyError, ValueError) as exc:
            self._file.close()
            raise RecordError(f"{self.path}: bad {FLIGHT_METADATA} metadata ({exc})") from None
        if version != RECORD_VERSION:
            self._file.close()
            raise RecordError(
                f"{self.path}: record version {version} is not {RECORD_VERSION}, the version "
                "this software reads"
            )

    def close(self) -> None:
        """Close the file."""
        self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _read_metadata(self) -> dict[str, str]:
        """The ``ilp.flight`` metadata, which the recorder writes right after the header."""
        self._file.seek(0)
        try:
            for record in StreamReader(self._file).records:
                if isinstance(record, Metadata) and record.name == FLIGHT_METADATA:
                    return dict(record.metadata)
                if isinstance(record, Channel | McapMessage):
                    break
        except (McapError, struct.error, ValueError, EOFError) as exc:
            raise RecordError(f"{self.path}: not an MCAP file ({exc})") from None
        raise RecordError(f"{self.path}: not an ILP flight record (no {FLIGHT_METADATA})")

    def _has_summary(self) -> bool:
        self._file.seek(0)
        try:
            summary = SeekingReader(self._file).get_summary()
        except (McapError, struct.error, ValueError, EOFError, OSError):
            return False
        return summary is not None and bool(summary.chunk_indexes)

    def _scan(self) -> Iterator[tuple[Channel, McapMessage]]:
        """Every message in file order, from a linear scan that stops at a cut."""
        self._file.seek(0)
        channels: dict[int, Channel] = {}
        records = StreamReader(self._file, validate_crcs=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except (McapError, struct.error, ValueError, EOFError):
                return  # the cut: what follows the last complete chunk is lost
            if isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, McapMessage) and record.channel_id in channels:
                yield channels[record.channel_id], record

    def _messages(
        self, topics: list[str] | None, start_ns: int | None, end_ns: int | None
    ) -> Iterator[tuple[Channel, McapMessage]]:
        if self.complete:
            self._file.seek(0)
            reader = SeekingReader(self._file)
            for _, channel, msg in reader.iter_messages(
                topics, log_time_order=False, starting_at=start_ns, ending_before=end_ns
            ):
                yield channel, msg
            return
        wanted = None if topics is None else set(topics)
        for channel, msg in self._scan():
            if wanted is not None and channel.topic not in wanted:
                continue
            if start_ns is not None and msg.log_time < start_ns:
                continue
            if end_ns is not None and msg.log_time >= end_ns:
                continue
            yield channel, msg

    def channels(self) -> dict[str, ChannelSummary]:
        """Each topic with its schema and message count."""
        schemas: dict[int, str] = {}
        counts: Counter[int] = Counter()
        chans: dict[int, Channel] = {}
        if self.complete:
            self._file.seek(0)
            summary = SeekingReader(self._file).get_summary()
            if summary is None:  # complete: it was there when the record was opened
                raise RecordError(f"{self.path}: the summary is gone")
            schemas = {k: s.name for k, s in summary.schemas.items()}
            chans = dict(summary.channels)
            if summary.statistics is not None:
                counts.update(summary.statistics.channel_message_counts)
        else:
            self._file.seek(0)
            records = StreamReader(self._file).records
            try:
                for record in records:
                    if isinstance(record, Channel):
                        chans[record.id] = record
                    elif isinstance(record, McapMessage):
                        counts[record.channel_id] += 1
                    elif isinstance(record, Schema):
                        schemas[record.id] = record.name
            except (McapError, struct.error, ValueError, EOFError):
                pass  # the cut
        return {
            c.topic: ChannelSummary(c.topic, schemas.get(c.schema_id, ""), c.message_encoding,
                                    counts[c.id])
            for c in chans.values()
        }  # fmt: skip

    def messages(
        self,
        *,
        start_s: float | None = None,
        end_s: float | None = None,
        kinds: Iterable[str] | None = None,
    ) -> Iterator[messages.Message]:
        """The ILP messages of the record, in the order they were published.

        Parameters
        ----------
        start_s, end_s : float, optional
            Only messages with ``start_s <= t_s < end_s`` (flight time, seconds); with a
            complete record the chunks outside are not read.
        kinds : iterable of str, optional
            Only these kinds.

        Raises
        ------
        MessageError
            If a kind is unknown, or a message in the record does not decode.
        """
        topics = None
        if kinds is not None:
            topics = [ilp_topic(k) for k in kinds]
        start = None if start_s is None else log_time_ns(self.epoch_utc, start_s)
        end = None if end_s is None else log_time_ns(self.epoch_utc, end_s)
        for channel, msg in self._messages(topics, start, end):
            if channel.topic.startswith(ILP_TOPIC_PREFIX):
                yield messages.decode(msg.data)

    def foxglove_messages(self, topic: str) -> Iterator[tuple[int, dict[str, Any]]]:
        """The JSON messages of one topic (a Foxglove one, say) with their log times (ns)."""
        for _, msg in self._messages([topic], None, None):
            yield msg.log_time, json.loads(msg.data)


def read_record(
    path: str | Path,
    *,
    start_s: float | None = None,
    end_s: float | None = None,
    kinds: Iterable[str] | None = None,
) -> Iterator[messages.Message]:
    """The ILP messages of a flight record, in the order published (see
    :meth:`FlightRecord.messages`); the file is opened when the iteration starts and closed
    when it ends.

    Raises
    ------
    RecordError
        If the file is not a readable flight record (on the first ``next``).
    MessageError
        If a message in it does not decode.
    """
    with FlightRecord(path) as record:
        yield from record.messages(start_s=start_s, end_s=end_s, kinds=kinds)
