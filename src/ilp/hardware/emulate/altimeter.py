"""A Benewake TFmini-S on a pty: a serial device that speaks the TFmini-S protocol.

The frames and commands are those of :mod:`ilp.hardware.altimeter` (Benewake, *TFmini-S
Product Manual* SJ-PM-TFmini-S A00/A01, §5.3 and §7.3-7.4). The emulator opens a pseudo
terminal, and a thread plays the device on its master side: it streams data frames at the
frame rate (100 Hz by default, as the device does out of the box), answers the commands a host
sends (frame rate, with 0 Hz the trigger mode; trigger detection; output format; output
enable; firmware version; save settings; system reset; restore factory settings; baud rate),
and the range it reports is a callable of time, so that a simulator can drive it.

Fault modes, switched at run time with :meth:`TFminiEmulator.set_mode`:

``"normal"``
    Frames with the range the callable gives (``None``: no target, a weak-signal frame).
``"silent"``
    Nothing is sent and commands are not answered (a dead or powered-off device).
``"garbage"``
    Uniform random bytes (9 per frame) instead of frames, as from a noisy line.
``"weak_signal"``
    Frames with Dist = -1 and a strength below 100 (§5.4, Table 8).
``"saturated"``
    Frames with Dist = -2 and Strength = 65535 (§5.4, Table 8).
``"bad_checksum"``
    Frames whose checksum byte is wrong.
``"baud_mismatch"``
    The device talks at 9600 baud to a host at 115200: every byte it sends is played through
    :func:`uart_resample`, which samples the 9600-baud waveform the way a 115200-baud UART
    would, and what the host sends reaches the device resampled the other way.

:meth:`TFminiEmulator.unplug` closes the pty (the host's reads and writes fail, as for a USB
adapter pulled out), :meth:`TFminiEmulator.replug` opens a new one. With ``link``, the
emulator keeps a symlink at a stable path pointing to the current pty while it is plugged in,
as udev does for a ``/dev/serial/by-id`` name, so a driver can reopen the same path.
"""

from __future__ import annotations

import contextlib
import os
import queue
import random
import select
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Literal, get_args

from ilp.errors import InputError
from ilp.hardware.altimeter import (
    DIST_SATURATED,
    DIST_WEAK,
    ID_BAUD_RATE,
    ID_FIRMWARE,
    ID_FRAME_RATE,
    ID_OUTPUT_ENABLE,
    ID_OUTPUT_FORMAT,
    ID_RESET,
    ID_RESTORE,
    ID_SAVE,
    ID_TRIGGER,
    OUTPUT_FORMAT_CM,
    CommandFrame,
    DataFrame,
    command_frame,
    encode_data_frame,
    host_decoder,
)

__all__ = ["EmulatorMode", "TFminiEmulator", "uart_resample"]

EmulatorMode = Literal[
    "normal", "silent", "garbage", "weak_signal", "saturated", "bad_checksum", "baud_mismatch"
]
_MODES: tuple[str, ...] = get_args(EmulatorMode)

FIRMWARE = (1, 2, 3)
"""V1, V2, V3 of the firmware-version response (the manual reads them as V3.V2.V1)."""


def uart_resample(data: bytes, tx_baud: int, rx_baud: int) -> bytes:
    """The bytes a UART at ``rx_baud`` reads from a line a UART at ``tx_baud`` drives.

    The transmitter sends ``data`` back to back, 8N1 (a start bit 0, eight data bits least
    significant first, a stop bit 1), then the line idles high. The receiver waits for a
    falling edge, checks the start bit at its middle, samples eight data bits at their
    middles, and delivers the byte even on a framing error (a low stop bit), as a UART with
    framing errors not ignored does; after a low stop bit it waits for the line to go high
    before the next start bit. Equal rates give ``data`` back.

    Parameters
    ----------
    data : bytes
        What the transmitter sends.
    tx_baud, rx_baud : int
        The two ends' bit rates.
    """
    if tx_baud <= 0 or rx_baud <= 0:
        raise InputError(f"baud rates {tx_baud}, {rx_baud}: must be positive")
    bits: list[int] = []
    for byte in data:
        bits += [0, *((byte >> i) & 1 for i in range(8)), 1]
    # Time in units of 1 / (2 * tx_baud * rx_baud) s: a transmitted bit lasts 2 * rx_baud
    # units, a received bit 2 * tx_baud units, and half a received bit tx_baud units.
    tx_bit, rx_bit, half = 2 * rx_baud, 2 * tx_baud, tx_baud
    end = len(bits) * tx_bit

    def level(t: int) -> int:
        k = t // tx_bit
        return bits[k] if 0 <= k < len(bits) else 1

    def next_edge(t: int, to: int) -> int | None:
        """First time >= t at which the line is at level ``to`` (a transition or t itself)."""
        k = t // tx_bit
        if level(t) == to:
            return t
        for j in range(k + 1, len(bits)):
            if bits[j] == to:
                return j * tx_bit
        return None if to == 0 else end

    out = bytearray()
    t = 0
    while t < end:
        edge = next_edge(t, 0)
        if edge is None:
            break
        if level(edge + half) != 0:  # a glitch, not a start bit
            high = next_edge(edge + half, 1)
            t = end if high is None else high
            continue
        out.append(sum(level(edge + half + (i + 1) * rx_bit) << i for i in range(8)))
        stop = edge + half + 9 * rx_bit
        if level(stop) == 1:
            t = stop
        else:
            high = next_edge(stop, 1)
            t = end if high is None else high
    return bytes(out)


class TFminiEmulator:
    """A TFmini-S on a pty, played by a thread.

    Parameters
    ----------
    range_m : callable of float returning float or None
        The range at emulator time ``t_s`` (seconds since :meth:`start`), metres; ``None`` is
        no target.
    rate_hz : int
        The frame rate at power-up (100 Hz, the device's default); the host can change it.
    strength : int
        The signal strength of a good frame (100..65534).
    temperature_c : float
        The chip temperature the frames report.
    link : str or Path or None
        A stable path kept as a symlink to the current pty (see :meth:`replug`).
    host_baud : int
        The host's UART rate; ``"baud_mismatch"`` mode plays the device at ``mismatch_baud``.
    mismatch_baud : int
        The device's rate in ``"baud_mismatch"`` mode.
    seed : int
        Seed of the garbage bytes.

    Examples
    --------
    >>> with TFminiEmulator(lambda t_s: 2.5) as device:  # doctest: +SKIP
    ...     altimeter = TFminiS(device.port)
    """

    def __init__(
        self,
        range_m: Callable[[float], float | None],
        *,
        rate_hz: int = 100,
        strength: int = 1200,
        temperature_c: float = 25.0,
        link: str | Path | None = None,
        host_baud: int = 115200,
        mismatch_baud: int = 9600,
        seed: int = 0,
    ) -> None:
        if not 100 <= strength < 0xFFFF:
            raise InputError(f"strength={strength}: a good frame has 100..65534")
        if not 0 <= rate_hz <= 1000:
            raise InputError(f"rate_hz={rate_hz}: the TFmini-S takes 0..1000 Hz")
        self._range_m = range_m
        self._strength = strength
        self._temperature_raw = round((temperature_c + 256.0) * 8.0)
        self._link = None if link is None else Path(link)
        self._host_baud = host_baud
        self._mismatch_baud = mismatch_baud
        self._rng = random.Random(seed)
        self._saved_rate_hz = rate_hz
        self._rate_hz = rate_hz
        self._output_enabled = True
        self._mode: EmulatorMode = "normal"
        self._master: int | None = None
        self._slave: int | None = None
        self._port = ""
        self._decoder = host_decoder()
        self._t0 = time.monotonic()
        self._requests: queue.Queue[Callable[[], None]] = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames_sent = 0
        """Data frames (or their stand-ins in a fault mode) written."""
        self.commands_received: list[CommandFrame] = []
        """Every command frame the host sent, in order."""
        self._plug()

    # -- the pty ------------------------------------------------------------------------------

    @property
    def port(self) -> str:
        """The path a host opens: the link when one was given, else the pty's slave."""
        return str(self._link) if self._link is not None else self._port

    @property
    def tty_path(self) -> str:
        """The current pty slave's own path."""
        return self._port

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing until a host opens the port
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._port = os.ttyname(slave)
        self._rate_hz = self._saved_rate_hz  # a power cycle restores the saved settings
        self._output_enabled = True
        self._decoder = host_decoder()
        if self._link is not None:
            tmp = self._link.with_name(self._link.name + ".new")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self._port)
            tmp.replace(self._link)

    def _unplug(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None
        # The link goes with the device, as a /dev/serial/by-id name does; a host that kept
        # the old pty's path could open an unrelated pty that reuses its number.
        if self._link is not None:
            with contextlib.suppress(FileNotFoundError):
                self._link.unlink()

    def _run(self, action: Callable[[], None]) -> None:
        """Run ``action`` on the device thread (or here, when it is not running)."""
        thread = self._thread
        if thread is None or not thread.is_alive():
            action()
            return
        done = threading.Event()

        def wrapped() -> None:
            try:
                action()
            finally:
                done.set()

        self._requests.put(wrapped)
        done.wait()

    def unplug(self) -> None:
        """Pull the device out: close the pty, so the host's port fails."""
        self._run(self._unplug)

    def replug(self) -> None:
        """Plug a device in again: a new pty (the link, if any, points to it)."""

        def again() -> None:
            self._unplug()
            self._plug()

        self._run(again)

    @property
    def plugged(self) -> bool:
        """Whether a pty is open."""
        return self._master is not None

    # -- modes --------------------------------------------------------------------------------

    @property
    def mode(self) -> EmulatorMode:
        """The current fault mode (``"normal"`` when healthy)."""
        return self._mode

    def set_mode(self, mode: EmulatorMode) -> None:
        """Switch the fault mode; takes effect from the next frame."""
        if mode not in _MODES:
            raise InputError(f"emulator mode {mode!r}: expected one of {', '.join(_MODES)}")
        self._mode = mode

    @property
    def rate_hz(self) -> int:
        """The current frame rate (0 = trigger mode)."""
        return self._rate_hz

    # -- the thread ---------------------------------------------------------------------------

    def start(self) -> TFminiEmulator:
        """Start the device thread; emulator time starts at 0 now."""
        if self._thread is not None:
            raise InputError("the emulator is already started")
        self._t0 = time.monotonic()
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="tfmini-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread, close the pty, remove the link."""
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            thread.join()
        self._unplug()

    def __enter__(self) -> TFminiEmulator:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def _loop(self) -> None:
        next_frame = time.monotonic()
        while not self._stop.is_set():
            while True:
                try:
                    self._requests.get_nowait()()
                except queue.Empty:
                    break
            now = time.monotonic()
            if self._rate_hz > 0 and self._output_enabled:
                if now >= next_frame:
                    self._send(self._frame())
                    next_frame = max(next_frame + 1.0 / self._rate_hz, now)
                wait = min(next_frame - now, 0.02)
            else:
                next_frame = now
                wait = 0.02
            master = self._master
            if master is None:
                self._stop.wait(wait)
                continue
            readable, _, _ = select.select([master], [], [], max(wait, 0.0))
            if readable:
                self._receive(master)

    def _receive(self, master: int) -> None:
        try:
            data = os.read(master, 4096)
        except OSError:  # EIO with no host on the slave side, or EAGAIN
            return
        if self._mode == "silent":
            return
        if self._mode == "baud_mismatch":
            data = uart_resample(data, self._host_baud, self._mismatch_baud)
        for frame in self._decoder.feed(data):
            if isinstance(frame, CommandFrame):
                self.commands_received.append(frame)
                self._answer(frame)

    def _answer(self, command: CommandFrame) -> None:
        cid, payload = command.cmd_id, command.payload
        if cid == ID_TRIGGER:
            self._send(self._frame())
        elif cid == ID_FRAME_RATE:
            self._rate_hz = min(int.from_bytes(payload, "little"), 1000)
            self._send(command_frame(cid, payload))
        elif cid == ID_OUTPUT_ENABLE:
            self._output_enabled = payload[0] != 0
            self._send(command_frame(cid, payload))
        elif cid == ID_OUTPUT_FORMAT:
            if payload[0] == OUTPUT_FORMAT_CM:  # the only format emulated; others unanswered
                self._send(command_frame(cid, payload))
        elif cid == ID_BAUD_RATE:
            self._send(command_frame(cid, payload))
        elif cid == ID_FIRMWARE:
            self._send(command_frame(cid, bytes(FIRMWARE)))
        elif cid == ID_SAVE:
            self._saved_rate_hz = self._rate_hz
            self._send(command_frame(cid, b"\x00"))
        elif cid == ID_RESET:
            self._rate_hz = self._saved_rate_hz
            self._send(command_frame(cid, b"\x00"))
        elif cid == ID_RESTORE:
            self._rate_hz = self._saved_rate_hz = 100
            self._send(command_frame(cid, b"\x00"))

    def _frame(self) -> bytes:
        """The bytes of one measurement in the current mode."""
        mode = self._mode
        self.frames_sent += 1
        if mode == "garbage":
            return self._rng.randbytes(9)
        temp = self._temperature_raw
        if mode == "weak_signal":
            return encode_data_frame(DataFrame(DIST_WEAK, 40, temp))
        if mode == "saturated":
            return encode_data_frame(DataFrame(DIST_SATURATED, 0xFFFF, temp))
        range_m = self._range_m(time.monotonic() - self._t0)
        if range_m is None:
            frame = DataFrame(DIST_WEAK, 20, temp)
        else:
            frame = DataFrame(min(max(round(range_m * 100.0), 0), 0x7FFF), self._strength, temp)
        raw = encode_data_frame(frame)
        if mode == "bad_checksum":
            return raw[:-1] + bytes([raw[-1] ^ 0x5A])
        return raw

    def _send(self, data: bytes) -> None:
        master = self._master
        if master is None or self._mode == "silent":
            return
        if self._mode == "baud_mismatch":
            data = uart_resample(data, self._mismatch_baud, self._host_baud)
        # A UART whose host does not read loses bytes; it never blocks the device.
        with contextlib.suppress(OSError):
            os.write(master, data)
