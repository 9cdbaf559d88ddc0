"""The lab rig's 2 + 2 micro-propulsion units on a Pololu Maestro servo controller.

Why the Maestro: the rig's units are small propellers on bidirectional ESCs, and an ESC is
driven by the same 50 Hz servo pulse as a hobby servo (1500 µs neutral, 1000 / 2000 µs full
reverse / forward). The Maestro makes those pulses, shows up on the gondola's computer as a
USB virtual serial port (no driver to build), and its serial protocol is a short, documented
binary one. The alternative the issue offers, MAVLink actuator commands to a flight
controller, needs pymavlink, which the project does not depend on.

The protocol follows Pololu's *Maestro Servo Controller User's Guide*: section 5.c "Serial
Protocols" (the compact protocol: a command byte with its top bit set, then data bytes with
their top bit clear, and the example 0x84 0x00 0x70 0x2E that sets channel 0 to 1500 µs),
section 5.e "Serial Servo Commands" (Set Target 0x84, Set Multiple Targets 0x9F, Set Speed
0x87, Set Acceleration 0x89, Get Position 0x90, Get Errors 0xA1, Go Home 0xA2) and section
4.e "Errors" (the bits of the error register). Targets are in quarter-microseconds, 14 bits
sent as the low 7 bits then the high 7 bits; answers are whole bytes, low byte first.

The driver, :class:`MaestroThrusters`, implements :class:`ilp.onboard.actuators.Actuators`.
Each command sends Set Target for the four channels and reads back Get Position for each (one
write, one 8-byte read), and every ``errors_every`` commands (and after every fault or reopen)
Get Errors. Device faults are named (:data:`FAULT_KINDS`), counted and never raised:

``unplugged``
    the port cannot be opened, read or written (the driver closes it and reopens it on the
    next command);
``silent``
    no answer within the time-out;
``garbage``
    a short answer, a position above 14 bits, an undefined error bit, or unsolicited bytes;
``mismatch``
    a position read back that is not the target sent (the Maestro clamps targets to each
    channel's configured range);
``serial_signal_error`` … ``script_program_counter_error``
    the Maestro's own error bits, from Get Errors (:data:`ERROR_BITS`).

When a command cannot be confirmed the driver falls back to :meth:`MaestroThrusters.stop`'s
neutral targets, sent without waiting for an answer. When the Maestro cannot be reached at
all (unplugged, hung) nothing can be sent: then the Maestro's own serial time-out, set in the
Maestro Control Center with each channel's home ("on startup or error") at 1500 µs, takes the
units to neutral; the guide's section 4.e says every error sends the channels home.

Holding the rig under 2 cm/s ground speed, and the thrust limit that goes with it, is the
on-board controller's concern (the next step of issue 18), which calls this driver through
:class:`~ilp.onboard.actuators.Actuators`; the driver only refuses thrusts outside [-1, 1].
"""

from __future__ import annotations

import math
import termios
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import TracebackType

import serial

from ilp.errors import InputError
from ilp.onboard.actuators import ActuatorFault, check_thrust

__all__ = [
    "ERROR_BITS",
    "FAULT_KINDS",
    "GET_ERRORS",
    "GET_POSITION",
    "GO_HOME",
    "MAX_CHANNELS",
    "MAX_TARGET",
    "SET_ACCELERATION",
    "SET_MULTIPLE_TARGETS",
    "SET_SPEED",
    "SET_TARGET",
    "EscChannel",
    "MaestroThrusters",
    "ThrusterChannels",
    "decode_errors",
    "decode_position",
    "error_names",
    "get_errors",
    "get_position",
    "go_home",
    "set_acceleration",
    "set_multiple_targets",
    "set_speed",
    "set_target",
]

# Command bytes of the compact protocol (guide §5.e).
SET_TARGET = 0x84
SET_SPEED = 0x87
SET_ACCELERATION = 0x89
GET_POSITION = 0x90
#: Mini Maestro 12, 18 and 24 only; the Micro Maestro 6 does not know it.
SET_MULTIPLE_TARGETS = 0x9F
GET_ERRORS = 0xA1
GO_HOME = 0xA2

#: The largest Maestro (Mini Maestro 24) has channels 0 to 23.
MAX_CHANNELS = 24
#: A target, speed or acceleration is sent in two 7-bit data bytes: 14 bits.
MAX_TARGET = 0x3FFF

#: The error register's bits (guide §4.e), by bit number; bits 9 to 15 are not defined.
ERROR_BITS: dict[int, str] = {
    0: "serial_signal_error",
    1: "serial_overrun_error",
    2: "serial_buffer_full_error",
    3: "serial_crc_error",
    4: "serial_protocol_error",
    5: "serial_timeout_error",
    6: "script_stack_error",
    7: "script_call_stack_error",
    8: "script_program_counter_error",
}

#: Every fault name the driver gives.
FAULT_KINDS: tuple[str, ...] = ("unplugged", "silent", "garbage", "mismatch", *ERROR_BITS.values())


def _channel(channel: int) -> int:
    if not isinstance(channel, int) or not 0 <= channel < MAX_CHANNELS:
        raise InputError(f"Maestro channel {channel!r}: expected an integer 0..{MAX_CHANNELS - 1}")
    return channel


def _fourteen_bits(value: int, what: str, limit: int = MAX_TARGET) -> bytes:
    """Two data bytes: the low 7 bits, then the high 7 bits (each with its top bit clear)."""
    if not isinstance(value, int) or not 0 <= value <= limit:
        raise InputError(f"Maestro {what} {value!r}: expected an integer 0..{limit}")
    return bytes((value & 0x7F, (value >> 7) & 0x7F))


def set_target(channel: int, target_qus: int) -> bytes:
    """Set Target: ``0x84, channel, target low 7 bits, target high 7 bits``.

    Parameters
    ----------
    channel : int
        Channel 0..23.
    target_qus : int
        Pulse width in quarter-microseconds (6000 is 1500 µs), 0..16383; 0 stops the pulses.

    Examples
    --------
    >>> set_target(0, 6000).hex(" ")
    '84 00 70 2e'
    """
    return bytes((SET_TARGET, _channel(channel))) + _fourteen_bits(target_qus, "target")


def set_multiple_targets(first_channel: int, targets_qus: Sequence[int]) -> bytes:
    """Set Multiple Targets (Mini Maestro 12, 18, 24 only): ``0x9F, count, first channel,``
    then each target's low and high 7 bits, for contiguous channels from ``first_channel``.
    """
    if not 1 <= len(targets_qus) <= MAX_CHANNELS - _channel(first_channel):
        raise InputError(
            f"Maestro Set Multiple Targets: {len(targets_qus)} targets from channel "
            f"{first_channel} do not fit channels 0..{MAX_CHANNELS - 1}"
        )
    out = bytearray((SET_MULTIPLE_TARGETS, len(targets_qus), first_channel))
    for target in targets_qus:
        out += _fourteen_bits(target, "target")
    return bytes(out)


def set_speed(channel: int, speed: int) -> bytes:
    """Set Speed: ``0x87, channel, low 7 bits, high 7 bits``; units of 0.25 µs per 10 ms,
    0 is unlimited."""
    return bytes((SET_SPEED, _channel(channel))) + _fourteen_bits(speed, "speed")


def set_acceleration(channel: int, acceleration: int) -> bytes:
    """Set Acceleration: ``0x89, channel, low 7 bits, high 7 bits``; 0..255 in units of
    0.25 µs per 10 ms per 80 ms, 0 is unlimited."""
    return bytes((SET_ACCELERATION, _channel(channel))) + _fourteen_bits(
        acceleration, "acceleration", limit=255
    )


def get_position(channel: int) -> bytes:
    """Get Position: ``0x90, channel``; the Maestro answers 2 bytes (:func:`decode_position`)."""
    return bytes((GET_POSITION, _channel(channel)))


def get_errors() -> bytes:
    """Get Errors: ``0xA1``; the Maestro answers 2 bytes (:func:`decode_errors`) and clears
    its error register."""
    return bytes((GET_ERRORS,))


def go_home() -> bytes:
    """Go Home: ``0xA2``; every channel to its configured home position."""
    return bytes((GO_HOME,))


def _two_bytes(answer: bytes, what: str) -> int:
    if len(answer) != 2:
        raise InputError(f"Maestro {what} answer: expected 2 bytes, got {answer.hex(' ')!r}")
    return answer[0] | (answer[1] << 8)


def decode_position(answer: bytes) -> int:
    """A Get Position answer (low byte, high byte) as quarter-microseconds."""
    return _two_bytes(answer, "Get Position")


def decode_errors(answer: bytes) -> int:
    """A Get Errors answer (bits 0-7, bits 8-15) as the 16-bit error register."""
    return _two_bytes(answer, "Get Errors")


def error_names(register: int) -> list[str]:
    """The names of the bits set in an error register, lowest bit first.

    Raises
    ------
    InputError
        If a bit the guide does not define (9..15) is set.
    """
    undefined = register & ~sum(1 << bit for bit in ERROR_BITS) & 0xFFFF
    if undefined or not 0 <= register <= 0xFFFF:
        raise InputError(f"Maestro error register 0x{register:04x}: undefined bits set")
    return [name for bit, name in ERROR_BITS.items() if register & (1 << bit)]


@dataclass(frozen=True)
class EscChannel:
    """One unit's ESC on a Maestro channel, and its pulse widths.

    A thrust ``t`` in ``[-1, 1]`` gives ``neutral_us`` when ``|t| <= dead_band`` (so a unit
    asked for almost nothing is stopped, not creeping), otherwise ``neutral_us + t ·
    (forward_us - neutral_us)`` for ``t > 0`` and ``neutral_us + |t| · (reverse_us -
    neutral_us)`` for ``t < 0``. A unit mounted the other way round swaps ``reverse_us`` and
    ``forward_us``.

    Parameters
    ----------
    channel : int
        Maestro channel, 0..23.
    neutral_us, reverse_us, forward_us : float
        Pulse widths in microseconds for no, full reverse and full forward thrust;
        ``neutral_us`` strictly between the two others, all within 14 bits of quarter-µs.
    dead_band : float
        Thrust magnitude, in ``[0, 1)``, below which the unit is at neutral.
    """

    channel: int
    neutral_us: float = 1500.0
    reverse_us: float = 1000.0
    forward_us: float = 2000.0
    dead_band: float = 0.05

    def __post_init__(self) -> None:
        _channel(self.channel)
        pulses = (self.neutral_us, self.reverse_us, self.forward_us)
        if not all(math.isfinite(p) and 0 < p * 4 <= MAX_TARGET for p in pulses):
            raise InputError(
                f"ESC on channel {self.channel}: pulse widths {pulses!r} µs must be in "
                f"(0, {MAX_TARGET / 4}]"
            )
        lo, hi = sorted((self.reverse_us, self.forward_us))
        if not lo < self.neutral_us < hi:
            raise InputError(
                f"ESC on channel {self.channel}: neutral {self.neutral_us} µs is not between "
                f"reverse {self.reverse_us} µs and forward {self.forward_us} µs"
            )
        if not (math.isfinite(self.dead_band) and 0 <= self.dead_band < 1):
            raise InputError(
                f"ESC on channel {self.channel}: dead_band {self.dead_band!r}, expected [0, 1)"
            )

    def pulse_us(self, thrust: float) -> float:
        """The pulse width, microseconds, for a normalised thrust in ``[-1, 1]``."""
        if abs(thrust) <= self.dead_band:
            return self.neutral_us
        end = self.forward_us if thrust > 0 else self.reverse_us
        return self.neutral_us + abs(thrust) * (end - self.neutral_us)

    def target_qus(self, thrust: float) -> int:
        """The Set Target value, quarter-microseconds, for a normalised thrust."""
        return round(self.pulse_us(thrust) * 4)


@dataclass(frozen=True)
class ThrusterChannels:
    """Which Maestro channel drives which unit (by default vertical 0, 1 and horizontal 2, 3).

    Raises
    ------
    InputError
        If two units share a channel.
    """

    vertical: tuple[EscChannel, EscChannel] = field(
        default_factory=lambda: (EscChannel(0), EscChannel(1))
    )
    horizontal: tuple[EscChannel, EscChannel] = field(
        default_factory=lambda: (EscChannel(2), EscChannel(3))
    )

    def __post_init__(self) -> None:
        if len(self.vertical) != 2 or len(self.horizontal) != 2:
            raise InputError("thruster channels: 2 vertical and 2 horizontal units expected")
        numbers = [unit.channel for unit in self.units()]
        if len(set(numbers)) != len(numbers):
            raise InputError(f"thruster channels: units share a channel, {numbers!r}")

    def units(self) -> tuple[EscChannel, EscChannel, EscChannel, EscChannel]:
        """The four units in :data:`ilp.onboard.actuators.UNIT_NAMES` order."""
        return self.vertical[0], self.vertical[1], self.horizontal[0], self.horizontal[1]


#: What a serial port that has gone away raises: pyserial's own error, the OS's, or termios'.
_PORT_ERRORS = (serial.SerialException, OSError, termios.error)


class MaestroThrusters:
    """The 2 + 2 propulsion units on a Maestro's serial port (see the module docstring).

    Parameters
    ----------
    port : str
        The Maestro's command port (e.g. ``/dev/serial/by-id/usb-Pololu_...-if00``).
    channels : ThrusterChannels, optional
        The channel and pulse widths of each unit.
    timeout_s : float
        How long to wait for an answer before the Maestro is ``silent``.
    baudrate : int
        Serial rate (the Maestro's USB port ignores it; its TTL port must match it).
    errors_every : int
        Ask Get Errors every this many commands (and after every fault or reopen).

    Raises
    ------
    InputError
        If the port cannot be opened at start (a missing or wrong port is a configuration
        mistake; an unplug after start is a fault), or a parameter is out of range.
    """

    def __init__(
        self,
        port: str,
        channels: ThrusterChannels | None = None,
        *,
        timeout_s: float = 0.1,
        baudrate: int = 115200,
        errors_every: int = 10,
    ) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise InputError(f"Maestro timeout_s {timeout_s!r}: expected a positive number")
        if errors_every < 1:
            raise InputError(f"Maestro errors_every {errors_every!r}: expected >= 1")
        self.port = port
        self.channels = channels if channels is not None else ThrusterChannels()
        self.timeout_s = float(timeout_s)
        self.baudrate = baudrate
        self.errors_every = errors_every
        self.reopens = 0
        self._counts: Counter[str] = Counter()
        self._new: list[ActuatorFault] = []
        self._units = self.channels.units()
        self._neutral = tuple(round(unit.neutral_us * 4) for unit in self._units)
        self._targets: tuple[int, ...] = self._neutral
        self._since_errors = errors_every
        try:
            self._serial: serial.Serial | None = self._open()
        except _PORT_ERRORS as exc:
            raise InputError(f"Maestro port {port!r}: cannot open it ({exc})") from exc

    # -- the Actuators interface ------------------------------------------------------------

    def command(self, vertical: tuple[float, float], horizontal: tuple[float, float]) -> None:
        """Set each unit's normalised thrust; falls back to neutral if it is not confirmed.

        Raises
        ------
        InputError
            If a thrust is outside ``[-1, 1]`` or not finite.
        """
        thrusts = check_thrust(vertical, horizontal)
        targets = tuple(unit.target_qus(t) for unit, t in zip(self._units, thrusts, strict=True))
        self._targets = targets
        if not self._exchange(targets):
            self._fall_back()

    def stop(self) -> None:
        """Every unit to its neutral pulse (confirmed by Get Position like any command)."""
        self._targets = self._neutral
        if not self._exchange(self._neutral):
            self._fall_back()

    def drain_faults(self) -> list[ActuatorFault]:
        """The faults since the last call, oldest first."""
        new, self._new = self._new, []
        return new

    def fault_counts(self) -> dict[str, int]:
        """Every fault so far, counted by name (:data:`FAULT_KINDS`)."""
        return dict(self._counts)

    # -- state and lifetime -----------------------------------------------------------------

    @property
    def targets_us(self) -> tuple[float, float, float, float]:
        """The pulse widths last commanded, microseconds, in unit order."""
        t = self._targets
        return t[0] / 4, t[1] / 4, t[2] / 4, t[3] / 4

    @property
    def is_open(self) -> bool:
        """Whether the port is open now (it is closed between an unplug and a reopen)."""
        return self._serial is not None

    def close(self) -> None:
        """Close the port (the Maestro keeps its last targets, or its serial time-out acts)."""
        if self._serial is not None:
            self._serial.close()
            self._serial = None

    def __enter__(self) -> MaestroThrusters:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- the exchange -----------------------------------------------------------------------

    def _open(self) -> serial.Serial:
        port = serial.Serial(
            self.port, self.baudrate, timeout=self.timeout_s, write_timeout=self.timeout_s
        )
        try:
            # Speed and acceleration 0 (unlimited): the position is the target at once, so
            # Get Position confirms the command.
            setup = b"".join(
                set_speed(u.channel, 0) + set_acceleration(u.channel, 0) for u in self._units
            )
            port.write(setup)
        except _PORT_ERRORS:
            port.close()
            raise
        self._since_errors = self.errors_every
        return port

    def _fault(self, kind: str, detail: str) -> None:
        self._counts[kind] += 1
        self._new.append(ActuatorFault(kind, f"{self.port}: {detail}"))
        self._since_errors = self.errors_every

    def _lost(self, exc: BaseException) -> None:
        self._fault("unplugged", f"port lost ({exc})")
        if self._serial is not None:
            try:
                self._serial.close()
            except _PORT_ERRORS:
                pass
            self._serial = None

    def _ensure_open(self) -> serial.Serial | None:
        if self._serial is None:
            try:
                self._serial = self._open()
            except _PORT_ERRORS as exc:
                self._fault("unplugged", f"cannot reopen ({exc})")
                return None
            self.reopens += 1
        return self._serial

    def _exchange(self, targets: Sequence[int]) -> bool:
        """Send the targets, read them back; True when the Maestro answered sensibly."""
        port = self._ensure_open()
        if port is None:
            return False
        ask_errors = self._since_errors >= self.errors_every
        request = b"".join(
            set_target(u.channel, t) for u, t in zip(self._units, targets, strict=True)
        )
        request += b"".join(get_position(u.channel) for u in self._units)
        if ask_errors:
            request += get_errors()
        expected = 2 * len(self._units) + (2 if ask_errors else 0)
        try:
            stale = port.in_waiting
            if stale:
                junk = port.read(stale)
                self._fault("garbage", f"{len(junk)} unsolicited bytes {junk[:16].hex(' ')}")
            port.write(request)
            answer = port.read(expected)
        except _PORT_ERRORS as exc:
            self._lost(exc)
            return False
        if not answer:
            self._fault("silent", f"no answer within {self.timeout_s} s")
            return False
        if len(answer) < expected:
            self._fault("garbage", f"short answer {answer.hex(' ')} ({expected} bytes expected)")
            return False
        for i, (unit, target) in enumerate(zip(self._units, targets, strict=True)):
            position = decode_position(answer[2 * i : 2 * i + 2])
            if position > MAX_TARGET:
                self._fault("garbage", f"channel {unit.channel} position {position} > 14 bits")
                return False
            if position != target:
                self._fault(
                    "mismatch", f"channel {unit.channel} at {position} qus, target {target}"
                )
        if ask_errors:
            register = decode_errors(answer[-2:])
            try:
                names = error_names(register)
            except InputError as exc:
                self._fault("garbage", str(exc))
                return False
            for name in names:
                self._fault(name, f"Maestro error register 0x{register:04x}")
            if not names:
                self._since_errors = 0
        self._since_errors += 1
        return True

    def _fall_back(self) -> None:
        """Neutral on every channel, not waiting for an answer (best effort)."""
        self._targets = self._neutral
        if self._serial is None:
            return
        try:
            self._serial.write(
                b"".join(
                    set_target(u.channel, t)
                    for u, t in zip(self._units, self._neutral, strict=True)
                )
            )
        except _PORT_ERRORS as exc:
            self._lost(exc)
