"""The TFmini-S protocol, its driver and its emulator, over a real pty and real pyserial."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import serial
from hypothesis import assume, given
from hypothesis import strategies as st

from ilp.errors import InputError
from ilp.hardware.altimeter import (
    COMMAND_HEADER,
    DATA_HEADER,
    FIRMWARE_VERSION,
    OUTPUT_FORMAT_STANDARD_CM,
    RESPONSE_LENGTHS,
    SAVE_SETTINGS,
    TRIGGER,
    AltimeterFault,
    CommandFrame,
    DataFrame,
    TFminiS,
    checksum,
    classify,
    command_frame,
    device_decoder,
    encode_data_frame,
    frame_rate_command,
    host_decoder,
    output_enable_command,
)
from ilp.hardware.emulate.altimeter import EmulatorMode, TFminiEmulator, uart_resample

# -- frames written by hand from the manual (SJ-PM-TFmini-S A01, §5.3 Table 7, §7.4 Table 12) --

# 1000 cm (03E8, the manual's own example number), strength 400 (0190), Temp 2248 (08C8, that
# is 2248 / 8 - 256 = 25 °C). Sum of the first 8 bytes: 59+59+E8+03+90+01+C8+08 = 0x2FE.
FRAME_1000CM = bytes.fromhex("59 59 E8 03 90 01 C8 08 FE")
# Dist = -1 (FFFF) with strength 50 (0032): the weak-signal frame of Table 8.
# 59+59+FF+FF+32+00+C8+08 = 0x3B2.
FRAME_WEAK = bytes.fromhex("59 59 FF FF 32 00 C8 08 B2")
# 2.5 m, strength 1200 (04B0), Temp 2248: 59+59+FA+00+B0+04+C8+08 = 0x330.
FRAME_250CM = bytes.fromhex("59 59 FA 00 B0 04 C8 08 30")


def test_hand_written_frames_decode_and_encode() -> None:
    assert checksum(FRAME_1000CM[:8]) == 0xFE
    decoded = device_decoder().feed(FRAME_1000CM + FRAME_WEAK + FRAME_250CM)
    assert decoded == [
        DataFrame(1000, 400, 2248),
        DataFrame(-1, 50, 2248),
        DataFrame(250, 1200, 2248),
    ]
    assert isinstance(decoded[0], DataFrame)
    assert decoded[0].temperature_c == 25.0
    assert encode_data_frame(DataFrame(1000, 400, 2248)) == FRAME_1000CM
    assert encode_data_frame(DataFrame(-1, 50, 2248)) == FRAME_WEAK
    assert encode_data_frame(DataFrame(250, 1200, 2248)) == FRAME_250CM


def test_commands_are_the_manuals_bytes() -> None:
    # §7.2's example: 1000 Hz is 5A 06 03 E8 03 4E.
    assert frame_rate_command(1000) == bytes.fromhex("5A 06 03 E8 03 4E")
    assert frame_rate_command(100) == bytes.fromhex("5A 06 03 64 00 C7")
    assert frame_rate_command(0) == bytes.fromhex("5A 06 03 00 00 63")
    assert TRIGGER == bytes.fromhex("5A 04 04 62")
    assert SAVE_SETTINGS == bytes.fromhex("5A 04 11 6F")
    assert FIRMWARE_VERSION == bytes.fromhex("5A 04 01 5F")
    assert OUTPUT_FORMAT_STANDARD_CM == bytes.fromhex("5A 05 05 01 65")
    assert output_enable_command(True) == bytes.fromhex("5A 05 07 01 67")
    assert output_enable_command(False) == bytes.fromhex("5A 05 07 00 66")
    with pytest.raises(InputError, match="1001 Hz"):
        frame_rate_command(1001)


def test_host_decoder_reads_commands_not_data_frames() -> None:
    decoded = host_decoder().feed(FRAME_1000CM + TRIGGER + frame_rate_command(0))
    assert decoded == [CommandFrame(4, b""), CommandFrame(3, b"\x00\x00")]


@pytest.mark.parametrize(
    ("frame", "fault"),
    [
        (DataFrame(250, 1200, 2248), None),
        (DataFrame(250, 100, 2248), None),
        (DataFrame(250, 99, 2248), AltimeterFault.WEAK_SIGNAL),
        (DataFrame(-1, 1200, 2248), AltimeterFault.WEAK_SIGNAL),
        (DataFrame(-2, 0xFFFF, 2248), AltimeterFault.SATURATED),
        (DataFrame(-4, 1200, 2248), AltimeterFault.SATURATED),
        (DataFrame(300, 0xFFFF, 2248), AltimeterFault.SATURATED),
        (DataFrame(9, 1200, 2248), AltimeterFault.OUT_OF_RANGE),
        (DataFrame(10, 1200, 2248), None),
        (DataFrame(1200, 1200, 2248), None),
        (DataFrame(1201, 1200, 2248), AltimeterFault.OUT_OF_RANGE),
        (DataFrame(-300, 1200, 2248), AltimeterFault.OUT_OF_RANGE),
    ],
)
def test_classify_follows_table_8(frame: DataFrame, fault: AltimeterFault | None) -> None:
    assert classify(frame) is fault


def test_decoder_resynchronises_and_counts() -> None:
    dec = device_decoder()
    cut = FRAME_1000CM[:5]  # a frame cut short by a drop-out
    bad = FRAME_250CM[:-1] + b"\x00"  # a bad checksum
    stray = b"\x59\x01\x59"  # header bytes inside garbage
    out = dec.feed(stray + cut + FRAME_WEAK + bad + FRAME_250CM)
    assert out == [DataFrame(-1, 50, 2248), DataFrame(250, 1200, 2248)]
    assert dec.bad_checksums == 3  # from the stray 0x59, the cut frame, the bad one
    assert dec.dropped_bytes == len(stray) + len(cut) + len(bad)


def test_decoder_fed_byte_by_byte() -> None:
    dec = device_decoder()
    stream = b"\x00\x59" + FRAME_1000CM + SAVE_SETTINGS + command_frame(0x11, b"\x00")
    out = [frame for byte in stream for frame in dec.feed(bytes([byte]))]
    assert out == [DataFrame(1000, 400, 2248), CommandFrame(0x11, b"\x00")]
    # SAVE_SETTINGS is a command (4 bytes), not a response (5): the device side drops it.
    assert dec.dropped_bytes == 2 + len(SAVE_SETTINGS)


# -- property tests -----------------------------------------------------------------------------

data_frames = st.builds(
    DataFrame,
    st.integers(-0x8000, 0x7FFF),
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFF),
)
garbage = st.binary(max_size=30) | st.lists(
    st.sampled_from([DATA_HEADER, COMMAND_HEADER, 0x00, 0xFF, 0x05, 0x11]), max_size=20
).map(bytes)


def _valid_frames_at(stream: bytes) -> set[int]:
    """Oracle: every offset at which a checksum-valid data or response frame starts."""
    found = set()
    for i in range(len(stream)):
        if stream[i : i + 2] == b"\x59\x59" and len(stream) >= i + 9:
            if checksum(stream[i : i + 8]) == stream[i + 8]:
                found.add(i)
        if stream[i] == COMMAND_HEADER and len(stream) >= i + 3:
            n = RESPONSE_LENGTHS.get(stream[i + 2])
            if n == stream[i + 1] and len(stream) >= i + n:
                if checksum(stream[i : i + n - 1]) == stream[i + n - 1]:
                    found.add(i)
    return found


@given(
    st.lists(st.tuples(garbage, data_frames), max_size=8),
    garbage,
    st.lists(st.integers(1, 12), min_size=1, max_size=10),
)
def test_garbage_between_frames(
    pairs: list[tuple[bytes, DataFrame]], tail: bytes, chunk_sizes: list[int]
) -> None:
    stream = b""
    placed = set()
    for junk, frame in pairs:
        stream += junk
        placed.add(len(stream))
        stream += encode_data_frame(frame)
    stream += tail
    # Where garbage (with the bytes around it) happens to form a valid frame, the stream is
    # truly ambiguous; the property is about every other stream.
    assume(_valid_frames_at(stream) == placed)
    dec = device_decoder()
    out: list[DataFrame | CommandFrame] = []
    pos, k = 0, 0
    while pos < len(stream):
        size = chunk_sizes[k % len(chunk_sizes)]
        out += dec.feed(stream[pos : pos + size])
        pos, k = pos + size, k + 1
    assert out == [frame for _, frame in pairs]
    assert dec.dropped_bytes + dec.pending == len(stream) - 9 * len(pairs)


@given(data_frames, st.integers(0, 8), st.integers(1, 255))
def test_a_corrupted_byte_is_never_accepted(frame: DataFrame, index: int, flip: int) -> None:
    raw = bytearray(encode_data_frame(frame))
    raw[index] ^= flip
    dec = device_decoder()
    assert dec.feed(bytes(raw)) == []
    dec.clear()
    assert dec.dropped_bytes == 9


@given(st.binary(max_size=40))
def test_uart_at_equal_rates_is_a_wire(data: bytes) -> None:
    assert uart_resample(data, 115200, 115200) == data
    assert uart_resample(data, 9600, 9600) == data


@given(st.lists(data_frames, min_size=1, max_size=5))
def test_uart_at_the_wrong_rate_gives_no_frames(frames: list[DataFrame]) -> None:
    raw = b"".join(encode_data_frame(f) for f in frames)
    seen = uart_resample(raw, 9600, 115200)
    assert seen  # bytes arrive ...
    assert device_decoder().feed(seen) == []  # ... but no frame in them


# -- the driver against the emulator on a pty ---------------------------------------------------

TIMEOUT_S = 0.5  # generous: the machine is shared, and no test asserts a time


class Target:
    """A range the test sets, as the emulator's callable of time."""

    def __init__(self, range_m: float | None) -> None:
        self.range_m = range_m

    def __call__(self, t_s: float) -> float | None:
        return self.range_m


@pytest.fixture
def target() -> Target:
    return Target(2.5)


@pytest.fixture
def emulator(target: Target, tmp_path: Path) -> Iterator[TFminiEmulator]:
    with TFminiEmulator(target, link=tmp_path / "tfmini") as device:
        yield device


@pytest.fixture
def altimeter(emulator: TFminiEmulator) -> Iterator[TFminiS]:
    with TFminiS(emulator.port, timeout_s=TIMEOUT_S) as driver:
        yield driver


def test_driver_reads_the_ranges_it_is_given(
    emulator: TFminiEmulator, altimeter: TFminiS, target: Target
) -> None:
    assert altimeter.configured
    assert emulator.rate_hz == 0  # trigger mode
    assert CommandFrame(0x11, b"") in emulator.commands_received  # saved
    for range_m in (0.1, 0.57, 2.345, 7.0, 11.99, 12.0):
        target.range_m = range_m
        reading = altimeter.read()
        assert reading.fault is None, reading.detail
        assert reading.range_m == round(range_m * 100) / 100
        assert reading.strength == 1200
        assert reading.temperature_c == 25.0
    assert altimeter.counts[None] == 6
    assert altimeter.range_m() == 12.0


@pytest.mark.parametrize(
    ("range_m", "fault"),
    [(None, AltimeterFault.WEAK_SIGNAL), (0.05, AltimeterFault.OUT_OF_RANGE)],
)
def test_no_target_and_too_close(
    altimeter: TFminiS, target: Target, range_m: float | None, fault: AltimeterFault
) -> None:
    target.range_m = range_m
    assert altimeter.read().fault is fault
    target.range_m = 3.0
    assert altimeter.read().range_m == 3.0


@pytest.mark.parametrize(
    ("mode", "fault"),
    [
        ("silent", AltimeterFault.TIMEOUT),
        ("garbage", AltimeterFault.GARBAGE),
        ("weak_signal", AltimeterFault.WEAK_SIGNAL),
        ("saturated", AltimeterFault.SATURATED),
        ("bad_checksum", AltimeterFault.CHECKSUM),
    ],
)
def test_each_fault_mode_is_named_and_the_driver_goes_on(
    emulator: TFminiEmulator, altimeter: TFminiS, mode: EmulatorMode, fault: AltimeterFault
) -> None:
    assert altimeter.read().range_m == 2.5
    emulator.set_mode(mode)
    for _ in range(2):
        reading = altimeter.read()
        assert reading.range_m is None
        assert reading.fault is fault, reading.detail
    assert altimeter.counts[fault] == 2
    emulator.set_mode("normal")
    assert altimeter.read().range_m == 2.5
    assert altimeter.counts[None] == 2


def test_wrong_baud_rate_is_garbage_not_ranges(target: Target) -> None:
    # A device left at 9600 baud streams at its power-up 100 Hz; it cannot hear the
    # driver's configuration either.
    with TFminiEmulator(target) as device:
        device.set_mode("baud_mismatch")
        with TFminiS(device.port, timeout_s=TIMEOUT_S) as driver:
            assert not driver.configured
            for _ in range(3):
                reading = driver.read()
                assert reading.fault is AltimeterFault.GARBAGE, reading.detail
            assert driver.dropped_bytes > 0
            device.set_mode("normal")  # the device is set back to 115200
            assert driver.read().range_m == 2.5
            assert driver.reopen()
            assert driver.configured
            assert driver.read().range_m == 2.5


def test_unplug_then_reopen(emulator: TFminiEmulator, altimeter: TFminiS, target: Target) -> None:
    assert altimeter.read().range_m == 2.5
    emulator.unplug()
    reading = altimeter.read()
    assert reading.fault is AltimeterFault.UNPLUGGED
    assert not altimeter.is_open
    assert altimeter.read().fault is AltimeterFault.UNPLUGGED  # still out: reopen fails
    emulator.replug()
    target.range_m = 4.2
    assert altimeter.read().range_m == 4.2  # read reopened the port by itself
    assert altimeter.is_open
    assert altimeter.counts[AltimeterFault.UNPLUGGED] == 2


def test_a_missing_port_is_a_named_input_error(tmp_path: Path) -> None:
    port = str(tmp_path / "no-such-tty")
    with pytest.raises(InputError, match="no-such-tty"):
        TFminiS(port)


def test_emulator_answers_commands_byte_for_byte(emulator: TFminiEmulator) -> None:
    with serial.Serial(emulator.port, timeout=TIMEOUT_S) as port:
        port.write(output_enable_command(False))
        assert port.read_until(output_enable_command(False))[-5:] == bytes.fromhex("5A 05 07 00 66")
        port.reset_input_buffer()
        for command, response in [
            (FIRMWARE_VERSION, bytes.fromhex("5A 07 01 01 02 03 68")),
            (frame_rate_command(0), bytes.fromhex("5A 06 03 00 00 63")),
            (SAVE_SETTINGS, bytes.fromhex("5A 05 11 00 70")),
            (OUTPUT_FORMAT_STANDARD_CM, bytes.fromhex("5A 05 05 01 65")),
            (TRIGGER, FRAME_250CM),
        ]:
            port.write(command)
            assert port.read(len(response)) == response


def test_emulator_rejects_an_unknown_mode() -> None:
    device = TFminiEmulator(lambda t_s: 1.0)
    try:
        with pytest.raises(InputError, match="sleepy"):
            device.set_mode("sleepy")  # type: ignore[arg-type]
    finally:
        device.stop()


def test_a_pty_opened_by_hand_is_a_port(target: Target) -> None:
    # The emulator's pty is an ordinary tty: os.ttyname and pyserial agree on it.
    with TFminiEmulator(target) as device:
        assert device.port == device.tty_path
        assert os.path.exists(device.port)
        with TFminiS(device.port, timeout_s=TIMEOUT_S) as driver:
            assert driver.read().range_m == 2.5


def test_a_streaming_device_is_read_too(target: Target) -> None:
    # configure=False leaves the device at its power-up 100 Hz stream: read takes the first
    # frame after its trigger, and garbage on the stream is still garbage.
    with TFminiEmulator(target) as device:
        with TFminiS(device.port, timeout_s=TIMEOUT_S, configure=False) as driver:
            assert device.rate_hz == 100
            assert [driver.read().range_m for _ in range(3)] == [2.5, 2.5, 2.5]
            device.set_mode("garbage")
            faults = {driver.read().fault for _ in range(3)}
            assert faults == {AltimeterFault.GARBAGE}
            device.set_mode("normal")
            assert driver.read().range_m == 2.5
