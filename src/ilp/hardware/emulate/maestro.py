"""A Pololu Maestro servo controller on a pty, speaking the compact protocol byte for byte.

The protocol is that of Pololu's *Maestro Servo Controller User's Guide*, sections 5.c
"Serial Protocols" and 5.e "Serial Servo Commands"; the error register is that of section
4.e "Errors" (the encoder and the bit names are in :mod:`ilp.hardware.thrusters`).

What is emulated:

- the compact protocol's commands Set Target (0x84), Set Speed (0x87), Set Acceleration
  (0x89), Get Position (0x90), Get Errors (0xA1, which clears the register) and Go Home
  (0xA2); Set Multiple Targets (0x9F) only when the emulated board has 12 channels or more,
  as on the Mini Maestros (the Micro Maestro 6 does not know the command);
- the serial protocol error (bit 4) for what the guide calls an incorrectly formatted or
  nonsensical packet: an unknown command byte, a command interrupted by another command byte
  (which is how a data byte with its top bit set reads), a data byte with no command, a
  channel the board does not have, a Set Multiple Targets of no targets;
- as the guide says of every error, the channels go to their home positions when one occurs;
- each channel's configured range: a target outside it is clamped, a target of 0 stops the
  pulses (position 0);
- a USB unplug and replug: the pty goes away and a new one appears behind the same path (a
  symlink, as udev's ``/dev/serial/by-id/`` names are), and the board restarts at home.

What is not: speed and acceleration are stored but not applied (the position is the target
at once, as with both set to 0, which the driver does); the Pololu protocol (0xAA), the Mini
SSC protocol (0xFF), CRC mode, scripts, Get Moving State and Set PWM, which read as unknown
commands; the serial time-out.

Fault modes, switchable at run time (:meth:`MaestroEmulator.set_fault`):

``"silent"``
    every byte is read and dropped, nothing is answered (a hung board);
``"garbage"``
    commands are obeyed but every answer byte is noise with its top bit set (so a position
    decodes above 14 bits and an error register has undefined bits);
``"unplugged"``
    the pty is closed and the path removed until the mode is cleared;
``"wrong_baud"``
    what a UART at another rate sees: every byte is a framing error, dropped, and sets the
    serial signal error (bit 0); nothing is answered.
"""

from __future__ import annotations

import os
import select
import threading
import tty
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import numpy as np

from ilp.errors import InputError
from ilp.hardware.thrusters import (
    GET_ERRORS,
    GET_POSITION,
    GO_HOME,
    MAX_TARGET,
    SET_ACCELERATION,
    SET_MULTIPLE_TARGETS,
    SET_SPEED,
    SET_TARGET,
)

__all__ = [
    "FAULT_MODES",
    "PROTOCOL_ERROR_BIT",
    "SIGNAL_ERROR_BIT",
    "CompactParser",
    "MaestroEmulator",
    "ParsedCommand",
]

#: The fault modes :meth:`MaestroEmulator.set_fault` accepts (``None`` clears).
FAULT_MODES = ("silent", "garbage", "unplugged", "wrong_baud")
#: Error register bits (guide §4.e).
SIGNAL_ERROR_BIT = 1 << 0
PROTOCOL_ERROR_BIT = 1 << 4

#: Data bytes after each fixed-length command byte.
_FIXED_LENGTHS = {
    SET_TARGET: 3,
    SET_SPEED: 3,
    SET_ACCELERATION: 3,
    GET_POSITION: 1,
    GET_ERRORS: 0,
    GO_HOME: 0,
}


@dataclass(frozen=True)
class ParsedCommand:
    """One complete, well-formed command packet.

    Parameters
    ----------
    code : int
        The command byte.
    data : tuple of int
        Its data bytes (each 0..127).
    """

    code: int
    data: tuple[int, ...]


class CompactParser:
    """The Maestro's side of the compact protocol: bytes in, command packets out.

    Parameters
    ----------
    channels : int
        The board's channel count (6, 12, 18 or 24); 12 or more knows Set Multiple Targets.

    Attributes
    ----------
    errors : int
        Error bits raised since the owner last cleared them (only the protocol error here).
    """

    def __init__(self, channels: int) -> None:
        if channels not in (6, 12, 18, 24):
            raise InputError(f"Maestro emulator: {channels!r} channels, expected 6, 12, 18 or 24")
        self.channels = channels
        self.errors = 0
        self._code: int | None = None
        self._data: list[int] = []

    def _protocol_error(self) -> None:
        self.errors |= PROTOCOL_ERROR_BIT
        self._code = None
        self._data = []

    def _needed(self) -> int:
        """Data bytes the pending command needs in all (Set Multiple Targets: once counted)."""
        assert self._code is not None
        if self._code == SET_MULTIPLE_TARGETS:
            return 2 + 2 * self._data[0] if self._data else 1
        return _FIXED_LENGTHS[self._code]

    def _known(self, code: int) -> bool:
        return code in _FIXED_LENGTHS or (code == SET_MULTIPLE_TARGETS and self.channels >= 12)

    def feed(self, data: bytes) -> list[ParsedCommand]:
        """Parse bytes; return the packets they complete, flag bad ones in :attr:`errors`."""
        out: list[ParsedCommand] = []
        for byte in data:
            if byte & 0x80:
                if self._code is not None:
                    self._protocol_error()  # an unfinished packet interrupted
                if not self._known(byte):
                    self._protocol_error()
                    continue
                self._code, self._data = byte, []
            elif self._code is None:
                self._protocol_error()  # a data byte with no command
                continue
            else:
                self._data.append(byte)
            if len(self._data) == self._needed():
                command = ParsedCommand(self._code, tuple(self._data))
                self._code, self._data = None, []
                if self._valid(command):
                    out.append(command)
                else:
                    self._protocol_error()
        return out

    def _valid(self, command: ParsedCommand) -> bool:
        if command.code == SET_MULTIPLE_TARGETS:
            count, first = command.data[0], command.data[1]
            return count >= 1 and first + count <= self.channels
        if command.code in (GET_ERRORS, GO_HOME):
            return True
        return command.data[0] < self.channels


class MaestroEmulator:
    """A Maestro behind a path on this machine, answering from a thread.

    Parameters
    ----------
    link : str or Path
        Where the port appears (a symlink to the current pty; replaced on replug). Open it
        with ``serial.Serial(emulator.port)``.
    channels : int
        6 (Micro Maestro) or 12, 18, 24 (Mini Maestro).
    min_us, max_us : float
        Every channel's configured range, microseconds (the Maestro's defaults: 992, 2000).
    home_us : float
        Every channel's home ("on startup or error"), microseconds: neutral for an ESC.
    seed : int
        Seed of the garbage mode's noise.
    """

    def __init__(
        self,
        link: str | Path,
        *,
        channels: int = 6,
        min_us: float = 992.0,
        max_us: float = 2000.0,
        home_us: float = 1500.0,
        seed: int = 0,
    ) -> None:
        self._parser = CompactParser(channels)
        self.channels = channels
        self._min = round(min_us * 4)
        self._max = round(max_us * 4)
        self._home = round(home_us * 4)
        if not 0 < self._min <= self._home <= self._max <= MAX_TARGET:
            raise InputError(
                f"Maestro emulator: need 0 < min_us <= home_us <= max_us <= {MAX_TARGET / 4}, "
                f"got {min_us}, {home_us}, {max_us}"
            )
        self._link = Path(link)
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._targets = [self._home] * channels
        self._speeds = [0] * channels
        self._accelerations = [0] * channels
        self._errors = 0
        self._fault: str | None = None
        self._wanted: str | None = None
        # set_fault asks (a request number), the thread applies and says which it has done.
        self._requests = threading.Condition()
        self._asked = 0
        self._done = 0
        self._stop = threading.Event()
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self.bytes_received = 0

    # -- lifetime ---------------------------------------------------------------------------

    @property
    def port(self) -> str:
        """The path a driver opens."""
        return str(self._link)

    def start(self) -> MaestroEmulator:
        """Plug the board in and start answering."""
        if self._thread is not None:
            raise InputError("Maestro emulator: already started")
        self._plug()
        self._thread = threading.Thread(target=self._run, name="maestro-emulator", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread, close the pty and remove the path."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self._unplug()

    def __enter__(self) -> MaestroEmulator:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- what a test or the simulator sees --------------------------------------------------

    @property
    def fault(self) -> str | None:
        """The fault mode in force, or ``None``."""
        return self._fault

    def set_fault(self, mode: str | None) -> None:
        """Switch to a fault mode of :data:`FAULT_MODES`, or back to normal with ``None``.

        Returns once the emulator's thread has applied it (the port is gone on return from
        ``"unplugged"``, and back on return from ``None``).
        """
        if mode is not None and mode not in FAULT_MODES:
            raise InputError(
                f"Maestro emulator: fault mode {mode!r}, expected one of {FAULT_MODES}"
            )
        if self._thread is None:
            raise InputError("Maestro emulator: not started")
        with self._requests:
            self._wanted = mode
            self._asked += 1
            asked = self._asked
            if not self._requests.wait_for(lambda: self._done >= asked, timeout=5.0):
                raise RuntimeError("Maestro emulator: its thread did not apply the fault mode")

    def pulse_widths_us(self) -> tuple[float, ...]:
        """Each channel's pulse width now, microseconds (0 where pulses are off)."""
        with self._lock:
            return tuple(t / 4 for t in self._targets)

    @property
    def error_register(self) -> int:
        """The error register now (Get Errors reads and clears it)."""
        with self._lock:
            return self._errors

    @property
    def speeds(self) -> tuple[int, ...]:
        """Each channel's speed limit as last set (stored, not applied)."""
        with self._lock:
            return tuple(self._speeds)

    @property
    def accelerations(self) -> tuple[int, ...]:
        """Each channel's acceleration limit as last set (stored, not applied)."""
        with self._lock:
            return tuple(self._accelerations)

    # -- the board --------------------------------------------------------------------------

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing, as pyserial sets it too
        self._master, self._slave = master, slave
        tmp = self._link.with_name(self._link.name + ".new")
        tmp.unlink(missing_ok=True)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self._link)
        with self._lock:  # a USB replug restarts the board
            self._targets = [self._home] * self.channels
            self._errors = 0
            self._parser = CompactParser(self.channels)

    def _unplug(self) -> None:
        self._link.unlink(missing_ok=True)
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._requests:
                if self._done < self._asked:
                    if self._wanted == "unplugged" and self._fault != "unplugged":
                        self._unplug()
                    elif self._wanted != "unplugged" and self._fault == "unplugged":
                        self._plug()
                    self._fault = self._wanted
                    self._done = self._asked
                    self._requests.notify_all()
            master = self._master
            if master is None:
                self._stop.wait(0.01)
                continue
            ready, _, _ = select.select([master], [], [], 0.01)
            if not ready:
                continue
            try:
                data = os.read(master, 4096)
            except OSError:
                continue
            self.bytes_received += len(data)
            answer = self._receive(data)
            if answer:
                try:
                    os.write(master, answer)
                except OSError:
                    pass

    def _receive(self, data: bytes) -> bytes:
        """Obey the bytes as the fault mode allows; return the answer to send."""
        fault = self._fault
        with self._lock:
            if fault == "silent":
                return b""
            if fault == "wrong_baud":
                self._raise_error(SIGNAL_ERROR_BIT)
                return b""
            answer = bytearray()
            commands = self._parser.feed(data)
            if self._parser.errors:
                self._raise_error(self._parser.errors)
                self._parser.errors = 0
            for command in commands:
                answer += self._obey(command)
        if fault == "garbage" and answer:
            noise = self._rng.integers(0x80, 0x100, size=len(answer), dtype=np.uint8)
            return noise.tobytes()
        return bytes(answer)

    def _raise_error(self, bits: int) -> None:
        """Set error bits; every error sends the channels home (guide §4.e)."""
        self._errors |= bits
        self._targets = [self._home] * self.channels

    def _clamp(self, target: int) -> int:
        return 0 if target == 0 else min(max(target, self._min), self._max)

    def _obey(self, command: ParsedCommand) -> bytes:
        d = command.data
        if command.code == SET_TARGET:
            self._targets[d[0]] = self._clamp(d[1] | d[2] << 7)
        elif command.code == SET_MULTIPLE_TARGETS:
            count, first = d[0], d[1]
            for i in range(count):
                self._targets[first + i] = self._clamp(d[2 + 2 * i] | d[3 + 2 * i] << 7)
        elif command.code == SET_SPEED:
            self._speeds[d[0]] = d[1] | d[2] << 7
        elif command.code == SET_ACCELERATION:
            # The guide's range is 0..255; the board takes the 14 bits it is sent.
            self._accelerations[d[0]] = d[1] | d[2] << 7
        elif command.code == GO_HOME:
            self._targets = [self._home] * self.channels
        elif command.code == GET_POSITION:
            position = self._targets[d[0]]
            return bytes((position & 0xFF, position >> 8))
        elif command.code == GET_ERRORS:
            register, self._errors = self._errors, 0
            return bytes((register & 0xFF, register >> 8))
        return b""
