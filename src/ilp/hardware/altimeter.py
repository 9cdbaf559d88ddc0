"""The laser altimeter: a Benewake TFmini-S on a serial port, its protocol and its driver.

The protocol follows Benewake's *TFmini-S Product Manual*, document SJ-PM-TFmini-S, versions
A00 and A01:

- §5.2, Table 6: UART, 115200 baud by default, 8 data bits, 1 stop bit, no parity.
- §5.3, Table 7: the standard data frame, 9 bytes, little endian::

      byte  0     1     2       3       4           5           6       7       8
            0x59  0x59  Dist_L  Dist_H  Strength_L  Strength_H  Temp_L  Temp_H  Checksum

  Dist is in cm, Strength is the signal strength (0..65535), Temp is the chip temperature,
  ``°C = Temp / 8 - 256`` (§5.4). Checksum is the low 8 bits of the sum of bytes 0..7.
- §5.4, Table 8, abnormal values: Dist = -1 when Strength < 100 (the text says "lower than
  100", the table "≤ 100"; this module takes the text, ``< 100``), Dist = -2 with
  Strength = -1 (65535) for a saturated signal, Dist = -4 for ambient light saturation. The
  signed values are sent as two's complement 16-bit words (0xFFFF, 0xFFFE, 0xFFFC). The
  manual's operating range is 0.1..12 m (A00 gives Dist as 0..1200 cm; A01's text says
  0..2000), so readings outside ``[min_range_m, max_range_m]`` (default 0.1..12 m) are called
  out of range. What the device sends for a distance beyond its range with a good strength is
  not stated for the TFmini-S (the older TFmini sent 1200 cm); either way it is out of range.
- §7.3, Table 11: command frames ``0x5A, Len, ID, Payload..., Checksum``: Len is the length
  of the whole frame including head and checksum, the payload is little endian, the checksum
  is the low 8 bits of the sum of every byte before it.
- §7.4, Table 12: the commands (ID, command length, response length): firmware version
  (0x01, 4, 7), system reset (0x02, 4, 5), frame rate (0x03, 6, 6; 0 Hz is trigger mode),
  trigger detection (0x04, 4, answered by a data frame), output format (0x05, 5, 5), baud
  rate (0x06, 8, 8), output enable (0x07, 5, 5), restore factory settings (0x10, 4, 5),
  save settings (0x11, 4, 5). Table 12 prints some status responses with a checksum that
  does not satisfy §7.3 (``5A 05 11 00 6F`` for "save succeeded", whose bytes sum to 0x70):
  this module follows the rule of §7.3, and does not rely on those responses to read ranges.

The driver reads **on demand, in trigger mode**: it sets the frame rate to 0 and saves it, and
each :meth:`TFminiS.read` sends "trigger detection" and waits for the one data frame that
answers it. The gondola reads the altimeter at the instant of the camera trigger, so the
range is measured then, not up to one streaming period earlier, and there is no stream to
drain. A device that ignored the configuration and still streams works too: the first frame
after the trigger is at most one period (10 ms at 100 Hz) old.

Every failure is a named :class:`AltimeterFault` in the :class:`AltimeterReading`, never an
exception: the pipeline takes ``range_m = None`` as a drop-out and the flight goes on.
"""

from __future__ import annotations

import enum
import termios
import time
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import TracebackType

import serial

from ilp.errors import InputError

__all__ = [
    "COMMAND_HEADER",
    "COMMAND_LENGTHS",
    "DATA_FRAME_LENGTH",
    "DATA_HEADER",
    "DIST_AMBIENT",
    "DIST_SATURATED",
    "DIST_WEAK",
    "FIRMWARE_VERSION",
    "ID_BAUD_RATE",
    "ID_FIRMWARE",
    "ID_FRAME_RATE",
    "ID_OUTPUT_ENABLE",
    "ID_OUTPUT_FORMAT",
    "ID_RESET",
    "ID_RESTORE",
    "ID_SAVE",
    "ID_TRIGGER",
    "OUTPUT_FORMAT_CM",
    "OUTPUT_FORMAT_STANDARD_CM",
    "RESPONSE_LENGTHS",
    "SATURATED_STRENGTH",
    "SAVE_SETTINGS",
    "TRIGGER",
    "WEAK_STRENGTH",
    "AltimeterFault",
    "AltimeterReading",
    "CommandFrame",
    "DataFrame",
    "StreamDecoder",
    "TFminiS",
    "checksum",
    "classify",
    "command_frame",
    "device_decoder",
    "encode_data_frame",
    "frame_rate_command",
    "host_decoder",
    "output_enable_command",
]

DATA_HEADER = 0x59
"""Both header bytes of a data frame (§5.3, Table 7)."""
DATA_FRAME_LENGTH = 9
COMMAND_HEADER = 0x5A
"""The head of every command and response frame (§7.3, Table 11)."""

ID_FIRMWARE = 0x01
ID_RESET = 0x02
ID_FRAME_RATE = 0x03
ID_TRIGGER = 0x04
ID_OUTPUT_FORMAT = 0x05
ID_BAUD_RATE = 0x06
ID_OUTPUT_ENABLE = 0x07
ID_RESTORE = 0x10
ID_SAVE = 0x11

COMMAND_LENGTHS: Mapping[int, int] = {
    ID_FIRMWARE: 4,
    ID_RESET: 4,
    ID_FRAME_RATE: 6,
    ID_TRIGGER: 4,
    ID_OUTPUT_FORMAT: 5,
    ID_BAUD_RATE: 8,
    ID_OUTPUT_ENABLE: 5,
    ID_RESTORE: 4,
    ID_SAVE: 4,
}
"""Length of each command the host sends, by ID (§7.4, Table 12)."""

RESPONSE_LENGTHS: Mapping[int, int] = {
    ID_FIRMWARE: 7,
    ID_RESET: 5,
    ID_FRAME_RATE: 6,
    ID_OUTPUT_FORMAT: 5,
    ID_BAUD_RATE: 8,
    ID_OUTPUT_ENABLE: 5,
    ID_RESTORE: 5,
    ID_SAVE: 5,
}
"""Length of each response the device sends, by ID (§7.4, Table 12)."""

OUTPUT_FORMAT_CM = 0x01
"""Output format payload: the standard 9-byte frame in cm (Table 12)."""

WEAK_STRENGTH = 100
"""Below this signal strength the reading is unreliable (§5.4)."""
SATURATED_STRENGTH = 0xFFFF
DIST_WEAK = -1
DIST_SATURATED = -2
DIST_AMBIENT = -4


def checksum(data: bytes | bytearray) -> int:
    """The low 8 bits of the sum of ``data`` (§5.3 for data frames, §7.3 for commands)."""
    return sum(data) & 0xFF


@dataclass(frozen=True)
class DataFrame:
    """One standard data frame (§5.3, Table 7), as its fields.

    Parameters
    ----------
    distance_cm : int
        Dist as a signed 16-bit value, cm; the abnormal values -1, -2, -4 are negative.
    strength : int
        Signal strength, 0..65535.
    temperature_raw : int
        Temp as sent, 0..65535; :attr:`temperature_c` converts it.
    """

    distance_cm: int
    strength: int
    temperature_raw: int

    @property
    def temperature_c(self) -> float:
        """Chip temperature, °C (``Temp / 8 - 256``, §5.4)."""
        return self.temperature_raw / 8.0 - 256.0


@dataclass(frozen=True)
class CommandFrame:
    """A command or a response frame (§7.3): its ID and its payload (between ID and checksum)."""

    cmd_id: int
    payload: bytes


def encode_data_frame(frame: DataFrame) -> bytes:
    """The 9 bytes of a data frame, checksum included (what the emulator sends).

    Raises
    ------
    InputError
        If a field does not fit its 16-bit word.
    """
    if not -0x8000 <= frame.distance_cm <= 0xFFFF:
        raise InputError(f"distance_cm={frame.distance_cm} does not fit 16 bits")
    for name, value in (("strength", frame.strength), ("temperature_raw", frame.temperature_raw)):
        if not 0 <= value <= 0xFFFF:
            raise InputError(f"{name}={value} does not fit an unsigned 16-bit word")
    body = bytes([DATA_HEADER, DATA_HEADER])
    body += (frame.distance_cm & 0xFFFF).to_bytes(2, "little")
    body += frame.strength.to_bytes(2, "little")
    body += frame.temperature_raw.to_bytes(2, "little")
    return body + bytes([checksum(body)])


def command_frame(cmd_id: int, payload: bytes = b"") -> bytes:
    """A command (or response) frame: ``0x5A, Len, ID, payload, checksum`` (§7.3)."""
    body = bytes([COMMAND_HEADER, len(payload) + 4, cmd_id]) + payload
    return body + bytes([checksum(body)])


def frame_rate_command(rate_hz: int) -> bytes:
    """Set the output frame rate, Hz (0 = trigger mode, §7.4); also the device's echo."""
    if not 0 <= rate_hz <= 1000:
        raise InputError(f"frame rate {rate_hz} Hz: the TFmini-S takes 0..1000 Hz")
    return command_frame(ID_FRAME_RATE, rate_hz.to_bytes(2, "little"))


TRIGGER = command_frame(ID_TRIGGER)
"""Trigger one detection (``5A 04 04 62``); answered by one data frame."""
SAVE_SETTINGS = command_frame(ID_SAVE)
"""Save the current settings (``5A 04 11 6F``); answered by ``5A 05 11 status sum``."""
FIRMWARE_VERSION = command_frame(ID_FIRMWARE)
"""Ask for the firmware version (``5A 04 01 5F``); answered by ``5A 07 01 V1 V2 V3 sum``."""
OUTPUT_FORMAT_STANDARD_CM = command_frame(ID_OUTPUT_FORMAT, bytes([OUTPUT_FORMAT_CM]))
"""Standard 9-byte frames in cm (``5A 05 05 01 65``); echoed."""


def output_enable_command(enabled: bool) -> bytes:
    """Enable or disable the data output (``5A 05 07 01 67`` / ``5A 05 07 00 66``); echoed."""
    return command_frame(ID_OUTPUT_ENABLE, bytes([1 if enabled else 0]))


class StreamDecoder:
    """A streaming decoder: bytes in, whole checksum-valid frames out, in order.

    It looks for a data frame (``59 59``, 9 bytes) when ``data_frames`` is set, and for the
    command frames whose (ID, length) ``commands`` lists. A header byte whose frame does not
    follow (a ``0x59`` inside garbage, a bad checksum, a cut frame) costs one byte: the
    decoder drops it and searches again from the next byte, so a good frame right after a
    bad one is never lost. What it drops is counted.

    Parameters
    ----------
    commands : mapping of int to int
        Command or response IDs the stream may carry, and the length of each.
    data_frames : bool
        Whether the stream carries data frames (the device's side does; the host's does not).

    Attributes
    ----------
    dropped_bytes : int
        Bytes that were not part of any valid frame.
    bad_checksums : int
        Candidate frames (right header, right length) whose checksum was wrong.
    """

    def __init__(self, commands: Mapping[int, int], *, data_frames: bool) -> None:
        self._commands = dict(commands)
        self._data_frames = data_frames
        self._buf = bytearray()
        self.dropped_bytes = 0
        self.bad_checksums = 0

    @property
    def pending(self) -> int:
        """Bytes held back as the possible start of a frame not yet complete."""
        return len(self._buf)

    def clear(self) -> None:
        """Forget the pending bytes (counted as dropped), e.g. after a flush of the port."""
        self.dropped_bytes += len(self._buf)
        self._buf.clear()

    def feed(self, data: bytes) -> list[DataFrame | CommandFrame]:
        """Add bytes; return every frame they complete."""
        self._buf += data
        out: list[DataFrame | CommandFrame] = []
        buf = self._buf
        while buf:
            start = self._next_header(buf)
            if start < 0:
                self.dropped_bytes += len(buf)
                buf.clear()
                break
            if start:
                self.dropped_bytes += start
                del buf[:start]
            need = self._frame_length(buf)
            if need is None:  # not a frame header after all
                self.dropped_bytes += 1
                del buf[:1]
                continue
            if need == 0 or len(buf) < need:  # wait for more bytes
                break
            if checksum(buf[: need - 1]) != buf[need - 1]:
                self.bad_checksums += 1
                self.dropped_bytes += 1
                del buf[:1]
                continue
            out.append(self._parse(bytes(buf[:need])))
            del buf[:need]
        return out

    def _next_header(self, buf: bytearray) -> int:
        hits = [buf.find(COMMAND_HEADER)] if self._commands else []
        if self._data_frames:
            hits.append(buf.find(DATA_HEADER))
        hits = [h for h in hits if h >= 0]
        return min(hits) if hits else -1

    def _frame_length(self, buf: bytearray) -> int | None:
        """Length of the frame starting at buf[0]; 0 = too few bytes to say; None = no frame."""
        if buf[0] == DATA_HEADER and self._data_frames:
            if len(buf) < 2:
                return 0
            return DATA_FRAME_LENGTH if buf[1] == DATA_HEADER else None
        if buf[0] == COMMAND_HEADER and self._commands:
            if len(buf) < 3:
                return 0
            length = self._commands.get(buf[2])
            return length if length == buf[1] else None
        return None

    @staticmethod
    def _parse(raw: bytes) -> DataFrame | CommandFrame:
        if raw[0] == DATA_HEADER:
            return DataFrame(
                distance_cm=int.from_bytes(raw[2:4], "little", signed=True),
                strength=int.from_bytes(raw[4:6], "little"),
                temperature_raw=int.from_bytes(raw[6:8], "little"),
            )
        return CommandFrame(cmd_id=raw[2], payload=raw[3:-1])


def device_decoder() -> StreamDecoder:
    """The decoder for what a TFmini-S sends: data frames and responses (the driver's)."""
    return StreamDecoder(RESPONSE_LENGTHS, data_frames=True)


def host_decoder() -> StreamDecoder:
    """The decoder for what a host sends: commands only (the emulator's)."""
    return StreamDecoder(COMMAND_LENGTHS, data_frames=False)


class AltimeterFault(enum.Enum):
    """Why a reading has no range."""

    TIMEOUT = "timeout"
    """No byte at all before the time-out (a silent device)."""
    CHECKSUM = "checksum"
    """Frames came (a header and 9 bytes each), but with bad checksums, and no good one."""
    WEAK_SIGNAL = "weak_signal"
    """Strength below 100, or Dist = -1 (§5.4): no target, or too dark a surface."""
    SATURATED = "saturated"
    """Strength 65535 / Dist = -2, or ambient light saturation, Dist = -4 (§5.4, Table 8)."""
    OUT_OF_RANGE = "out_of_range"
    """A distance outside the operating range (0.1..12 m by default)."""
    UNPLUGGED = "unplugged"
    """The port failed (a SerialException or OSError) or cannot be reopened."""
    GARBAGE = "garbage"
    """Bytes came, but no frame in them (e.g. a wrong baud rate)."""


@dataclass(frozen=True)
class AltimeterReading:
    """One reading: a range, or the fault that stands in its place.

    Parameters
    ----------
    range_m : float or None
        Range along the altimeter's axis, metres (cm resolution); ``None`` with a fault.
    fault : AltimeterFault or None
        Why there is no range; ``None`` for a good reading.
    strength : int or None
        Signal strength of the frame, when a frame came.
    temperature_c : float or None
        Chip temperature of the frame, °C, when a frame came.
    t_s : float
        ``time.monotonic()`` when the reading was taken (the trigger was sent).
    detail : str
        What happened, for the log.
    """

    range_m: float | None
    fault: AltimeterFault | None
    strength: int | None
    temperature_c: float | None
    t_s: float
    detail: str = ""


def classify(
    frame: DataFrame, *, min_range_m: float = 0.1, max_range_m: float = 12.0
) -> AltimeterFault | None:
    """The fault a data frame stands for (§5.4, Table 8), or ``None`` for a good range."""
    if frame.distance_cm == DIST_WEAK or frame.strength < WEAK_STRENGTH:
        return AltimeterFault.WEAK_SIGNAL
    if frame.distance_cm in (DIST_SATURATED, DIST_AMBIENT) or frame.strength >= SATURATED_STRENGTH:
        return AltimeterFault.SATURATED
    if not min_range_m <= frame.distance_cm / 100.0 <= max_range_m:
        return AltimeterFault.OUT_OF_RANGE
    return None


_PORT_ERRORS = (serial.SerialException, OSError, termios.error)


class TFminiS:
    """A TFmini-S on a serial port, read on demand in trigger mode.

    Parameters
    ----------
    port : str
        The serial device (``/dev/ttyUSB0``, a pty's path, a stable symlink).
    baudrate : int
        The UART rate, 115200 by default (§5.2).
    timeout_s : float
        How long :meth:`read` waits for the triggered frame.
    min_range_m, max_range_m : float
        The operating range; a distance outside it is :attr:`AltimeterFault.OUT_OF_RANGE`.
    configure : bool
        Put the device in trigger mode (frame rate 0, saved) when the port opens.

    Raises
    ------
    InputError
        If the port cannot be opened when the driver is made; later failures are faults.

    Examples
    --------
    >>> with TFminiS("/dev/ttyUSB0") as altimeter:  # doctest: +SKIP
    ...     reading = altimeter.read()
    ...     reading.range_m, reading.fault
    """

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 115200,
        timeout_s: float = 0.1,
        min_range_m: float = 0.1,
        max_range_m: float = 12.0,
        configure: bool = True,
    ) -> None:
        if not timeout_s > 0:
            raise InputError(f"timeout_s={timeout_s!r}: must be positive")
        if not 0 <= min_range_m < max_range_m:
            raise InputError(f"range {min_range_m!r}..{max_range_m!r} m is not an interval")
        self.port = port
        self.baudrate = baudrate
        self.timeout_s = timeout_s
        self.min_range_m = min_range_m
        self.max_range_m = max_range_m
        self._configure_on_open = configure
        self._serial: serial.Serial | None = None
        self._decoder = device_decoder()
        self.counts: Counter[AltimeterFault | None] = Counter()
        """Readings by outcome: each fault, and ``None`` for good ranges."""
        self.configured = False
        """Whether the device echoed the trigger-mode frame rate at the last open."""
        try:
            self._open()
        except _PORT_ERRORS as exc:
            raise InputError(f"altimeter: cannot open serial port {port!r}: {exc}") from exc

    # -- the port ------------------------------------------------------------------------------

    def _open(self) -> None:
        self._serial = serial.Serial(self.port, baudrate=self.baudrate, timeout=self.timeout_s)
        if self._configure_on_open:
            self.configured = self._configure()

    def _configure(self) -> bool:
        """Trigger mode, saved; True when the device echoed the frame rate."""
        echo = frame_rate_command(0)
        got = self._exchange(echo, ID_FRAME_RATE)
        if got is None or command_frame(got.cmd_id, got.payload) != echo:
            return False
        self._exchange(SAVE_SETTINGS, ID_SAVE)
        return True

    def _exchange(self, command: bytes, response_id: int) -> CommandFrame | None:
        """Send a command and wait (up to the time-out) for the response with that ID."""
        port = self._require_port()
        port.reset_input_buffer()
        port.write(command)
        for frame in self._frames_until(time.monotonic() + self.timeout_s):
            if isinstance(frame, CommandFrame) and frame.cmd_id == response_id:
                return frame
        return None

    def _frames_until(self, deadline: float) -> Iterable[DataFrame | CommandFrame]:
        port = self._require_port()
        while (remaining := deadline - time.monotonic()) > 0:
            port.timeout = remaining
            chunk = port.read(max(1, port.in_waiting))
            yield from self._decoder.feed(chunk)

    def _require_port(self) -> serial.Serial:
        if self._serial is None:
            raise serial.SerialException(f"{self.port} is closed")
        return self._serial

    @property
    def is_open(self) -> bool:
        """Whether the port is open (it closes itself when the device fails)."""
        return self._serial is not None

    def reopen(self) -> bool:
        """Close and open the port again (a device plugged back in); True when it opened."""
        self.close()
        try:
            self._open()
        except _PORT_ERRORS:
            self.close()
            return False
        return True

    def close(self) -> None:
        """Close the port; a later :meth:`read` tries to reopen it."""
        port, self._serial = self._serial, None
        if port is not None:
            try:
                port.close()
            except _PORT_ERRORS:
                pass

    def __enter__(self) -> TFminiS:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- readings ------------------------------------------------------------------------------

    @property
    def dropped_bytes(self) -> int:
        """Bytes the decoder dropped since the driver was made."""
        return self._decoder.dropped_bytes

    @property
    def bad_checksums(self) -> int:
        """Frames with a bad checksum since the driver was made."""
        return self._decoder.bad_checksums

    def range_m(self) -> float | None:
        """Trigger one reading; its range in metres, or ``None`` for any fault."""
        return self.read().range_m

    def read(self) -> AltimeterReading:
        """Trigger one measurement and return it, or the fault that stands for it.

        Never raises for a device problem: a closed port is reopened first (a fault
        ``unplugged`` if it cannot be), a port error closes the port and is ``unplugged``.
        """
        t_s = time.monotonic()
        if self._serial is None and not self.reopen():
            return self._fault(AltimeterFault.UNPLUGGED, t_s, f"cannot reopen {self.port}")
        dropped0, bad0 = self._decoder.dropped_bytes, self._decoder.bad_checksums
        try:
            port = self._require_port()
            port.reset_input_buffer()
            self._decoder.clear()
            dropped0 = self._decoder.dropped_bytes
            port.write(TRIGGER)
            for frame in self._frames_until(t_s + self.timeout_s):
                if isinstance(frame, DataFrame):
                    return self._reading(frame, t_s)
        except _PORT_ERRORS as exc:
            self.close()
            return self._fault(AltimeterFault.UNPLUGGED, t_s, f"{self.port}: {exc}")
        self._decoder.clear()
        bad = self._decoder.bad_checksums - bad0
        dropped = self._decoder.dropped_bytes - dropped0
        # Checksum: the bytes were frames (right header, right length) with a wrong sum;
        # garbage: bytes that were mostly not frames at all.
        if bad and dropped <= bad * DATA_FRAME_LENGTH:
            return self._fault(AltimeterFault.CHECKSUM, t_s, f"{bad} frames with a bad checksum")
        if dropped:
            return self._fault(AltimeterFault.GARBAGE, t_s, f"{dropped} bytes and no frame")
        return self._fault(AltimeterFault.TIMEOUT, t_s, f"nothing in {self.timeout_s} s")

    def _reading(self, frame: DataFrame, t_s: float) -> AltimeterReading:
        fault = classify(frame, min_range_m=self.min_range_m, max_range_m=self.max_range_m)
        self.counts[fault] += 1
        return AltimeterReading(
            range_m=None if fault else frame.distance_cm / 100.0,
            fault=fault,
            strength=frame.strength,
            temperature_c=frame.temperature_c,
            t_s=t_s,
            detail=f"dist {frame.distance_cm} cm, strength {frame.strength}",
        )

    def _fault(self, fault: AltimeterFault, t_s: float, detail: str) -> AltimeterReading:
        self.counts[fault] += 1
        return AltimeterReading(None, fault, None, None, t_s, detail)
