"""The Maestro thrusters: the compact protocol's bytes, the emulator on a real pty, the driver
against it through real pyserial, and every fault mode."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from ilp.errors import InputError
from ilp.hardware.emulate.maestro import (
    PROTOCOL_ERROR_BIT,
    SIGNAL_ERROR_BIT,
    CompactParser,
    MaestroEmulator,
    ParsedCommand,
)
from ilp.hardware.thrusters import (
    ERROR_BITS,
    EscChannel,
    MaestroThrusters,
    ThrusterChannels,
    decode_errors,
    decode_position,
    error_names,
    get_errors,
    get_position,
    go_home,
    set_acceleration,
    set_multiple_targets,
    set_speed,
    set_target,
)
from ilp.onboard.actuators import Actuators, check_thrust

TIMEOUT_S = 0.5


def eventually(predicate: Callable[[], bool]) -> bool:
    """Whether ``predicate`` holds within a few seconds (the emulator answers from a thread)."""
    for _ in range(500):
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.fixture
def emulator(tmp_path: Path) -> Iterator[MaestroEmulator]:
    with MaestroEmulator(tmp_path / "ttyACM-maestro") as emu:
        yield emu


@pytest.fixture
def driver(emulator: MaestroEmulator) -> Iterator[MaestroThrusters]:
    with MaestroThrusters(emulator.port, timeout_s=TIMEOUT_S) as drv:
        yield drv


# -- the protocol's bytes, computed by hand from the guide ---------------------------------


def test_set_target_is_the_guides_example() -> None:
    # 1500 µs = 6000 quarter-µs = 0b101110_1110000: low 7 bits 0x70, high 7 bits 0x2E.
    assert set_target(0, 6000) == bytes((0x84, 0x00, 0x70, 0x2E))
    assert set_target(2, 6000) == bytes((0x84, 0x02, 0x70, 0x2E))


def test_the_other_commands_bytes() -> None:
    assert set_speed(5, 140) == bytes((0x87, 0x05, 0x0C, 0x01))  # 140 = 1·128 + 12
    assert set_acceleration(1, 255) == bytes((0x89, 0x01, 0x7F, 0x01))
    assert get_position(3) == bytes((0x90, 0x03))
    assert get_errors() == bytes((0xA1,))
    assert go_home() == bytes((0xA2,))
    # 8000 = 62·128 + 64.
    assert set_multiple_targets(1, [6000, 8000]) == bytes(
        (0x9F, 0x02, 0x01, 0x70, 0x2E, 0x40, 0x3E)
    )


def test_answers_are_low_byte_first() -> None:
    assert decode_position(bytes((0x70, 0x17))) == 6000
    assert decode_errors(bytes((0x11, 0x00))) == 0x0011
    assert decode_errors(bytes((0x00, 0x01))) == 0x0100
    assert error_names(0x0011) == ["serial_signal_error", "serial_protocol_error"]
    assert error_names(0x0100) == ["script_program_counter_error"]
    assert ERROR_BITS[4] == "serial_protocol_error"
    with pytest.raises(InputError, match="undefined"):
        error_names(0x0200)
    with pytest.raises(InputError, match="2 bytes"):
        decode_position(b"\x00")


@pytest.mark.parametrize(
    "encode",
    [
        lambda: set_target(24, 6000),
        lambda: set_target(0, 16384),
        lambda: set_target(0, -1),
        lambda: set_acceleration(0, 256),
        lambda: set_multiple_targets(23, [6000, 6000]),
        lambda: set_multiple_targets(0, []),
    ],
)
def test_the_encoder_refuses_what_does_not_fit_seven_bit_data(encode: Callable[[], bytes]) -> None:
    with pytest.raises(InputError, match="Maestro"):
        encode()


@given(channel=st.integers(0, 23), target=st.integers(0, 0x3FFF))
def test_data_bytes_have_their_top_bit_clear(channel: int, target: int) -> None:
    packet = set_target(channel, target)
    assert packet[0] & 0x80
    assert all(b < 0x80 for b in packet[1:])
    assert packet[2] | packet[3] << 7 == target


# -- the emulator's parser -----------------------------------------------------------------


def test_a_data_byte_with_its_top_bit_set_is_a_protocol_error() -> None:
    parser = CompactParser(6)
    assert parser.feed(bytes((0x84, 0x00, 0xF0, 0x2E))) == []
    assert parser.errors == PROTOCOL_ERROR_BIT
    parser.errors = 0
    assert parser.feed(set_target(1, 6000)) == [ParsedCommand(0x84, (1, 0x70, 0x2E))]
    assert parser.errors == 0


@pytest.mark.parametrize(
    "data",
    [
        bytes((0x2E,)),  # a data byte with no command
        bytes((0xAA, 0x0C)),  # the Pololu protocol, not emulated
        bytes((0x84, 0x00, 0x90, 0x00)),  # Set Target interrupted by Get Position
        set_target(6, 6000),  # a channel a Micro Maestro 6 does not have
        set_multiple_targets(0, [6000]),  # a Mini Maestro command
    ],
)
def test_nonsensical_packets_raise_the_protocol_error(data: bytes) -> None:
    parser = CompactParser(6)
    parser.feed(data)
    assert parser.errors & PROTOCOL_ERROR_BIT


def test_a_mini_maestro_knows_set_multiple_targets() -> None:
    parser = CompactParser(12)
    assert parser.feed(set_multiple_targets(10, [4000, 8000])) == [
        ParsedCommand(0x9F, (2, 10, 0x20, 0x1F, 0x40, 0x3E))
    ]
    assert parser.errors == 0
    parser.feed(set_multiple_targets(11, [4000, 8000]))  # channel 12 does not exist
    assert parser.errors & PROTOCOL_ERROR_BIT


@given(st.lists(st.integers(0, 255), max_size=40))
def test_byte_by_byte_parses_as_all_at_once(data: list[int]) -> None:
    whole, single = CompactParser(12), CompactParser(12)
    at_once = whole.feed(bytes(data))
    one_by_one = [c for b in data for c in single.feed(bytes((b,)))]
    assert at_once == one_by_one
    assert whole.errors == single.errors


# -- the emulator on a pty, through pyserial -----------------------------------------------


@pytest.fixture(scope="module")
def shared_emulator(tmp_path_factory: pytest.TempPathFactory) -> Iterator[MaestroEmulator]:
    link = tmp_path_factory.mktemp("maestro") / "ttyACM0"
    with MaestroEmulator(link, channels=12, min_us=500.0, max_us=2500.0) as emu:
        yield emu


@settings(max_examples=60, deadline=None)
@given(channel=st.integers(0, 11), target=st.integers(2000, 10000))
def test_any_target_in_range_round_trips_through_the_pty(
    shared_emulator: MaestroEmulator, channel: int, target: int
) -> None:
    with serial.Serial(shared_emulator.port, timeout=TIMEOUT_S) as port:
        port.write(set_target(channel, target) + get_position(channel))
        assert decode_position(port.read(2)) == target
    assert shared_emulator.pulse_widths_us()[channel] == target / 4


def test_the_emulator_clamps_stops_goes_home_and_takes_several_targets(
    shared_emulator: MaestroEmulator,
) -> None:
    with serial.Serial(shared_emulator.port, timeout=TIMEOUT_S) as port:
        port.write(set_target(0, 1000) + set_target(1, 16000) + set_target(2, 0))
        port.write(get_position(0) + get_position(1) + get_position(2))
        answer = port.read(6)
        assert [decode_position(answer[i : i + 2]) for i in (0, 2, 4)] == [2000, 10000, 0]
        port.write(set_multiple_targets(3, [5000, 7000]) + get_position(3) + get_position(4))
        answer = port.read(4)
        assert [decode_position(answer[i : i + 2]) for i in (0, 2)] == [5000, 7000]
        port.write(go_home() + get_position(4) + set_speed(4, 20) + set_acceleration(4, 3))
        assert decode_position(port.read(2)) == 6000
        port.write(get_errors())
        assert decode_errors(port.read(2)) == 0
    assert eventually(lambda: shared_emulator.speeds[4] == 20)
    assert shared_emulator.accelerations[4] == 3


def test_a_protocol_error_sends_the_channels_home(emulator: MaestroEmulator) -> None:
    with serial.Serial(emulator.port, timeout=TIMEOUT_S) as port:
        port.write(set_target(0, 7000) + get_position(0))
        assert decode_position(port.read(2)) == 7000
        port.write(bytes((0x84, 0x00, 0xF0, 0x2E)) + get_position(0) + get_errors())
        answer = port.read(4)
    assert decode_position(answer[:2]) == 6000
    assert decode_errors(answer[2:]) == PROTOCOL_ERROR_BIT
    assert emulator.error_register == 0  # Get Errors cleared it


# -- the driver against the emulator -------------------------------------------------------


def test_the_driver_is_an_actuators(driver: MaestroThrusters) -> None:
    assert isinstance(driver, Actuators)


def test_thrusts_map_to_pulse_widths_and_stop_is_neutral(
    emulator: MaestroEmulator, driver: MaestroThrusters
) -> None:
    driver.command((1.0, -1.0), (0.5, 0.02))  # 0.02 is inside the 0.05 dead band
    expected = (2000.0, 1000.0, 1750.0, 1500.0)
    assert driver.targets_us == expected
    assert emulator.pulse_widths_us()[:4] == expected
    driver.command((-0.25, 0.0), (0.0, 0.06))
    assert emulator.pulse_widths_us()[:4] == (1375.0, 1500.0, 1500.0, 1530.0)
    driver.stop()
    assert emulator.pulse_widths_us()[:4] == (1500.0,) * 4
    assert driver.fault_counts() == {}
    assert driver.drain_faults() == []


def test_the_channel_map_and_pulse_widths_are_per_unit(emulator: MaestroEmulator) -> None:
    channels = ThrusterChannels(
        vertical=(EscChannel(4), EscChannel(5, dead_band=0.0)),
        # mounted backwards, and an ESC with a narrower range
        horizontal=(
            EscChannel(0, reverse_us=2000.0, forward_us=1000.0),
            EscChannel(1, neutral_us=1520.0, reverse_us=1100.0, forward_us=1900.0),
        ),
    )
    with MaestroThrusters(emulator.port, channels, timeout_s=TIMEOUT_S) as drv:
        drv.command((0.5, 0.01), (1.0, -0.5))
        assert emulator.pulse_widths_us() == (1000.0, 1310.0, 1500.0, 1500.0, 1750.0, 1505.0)
        assert drv.fault_counts() == {}


def test_the_driver_sets_speed_and_acceleration_unlimited(tmp_path: Path) -> None:
    with MaestroEmulator(tmp_path / "m") as emu:
        with serial.Serial(emu.port, timeout=TIMEOUT_S) as port:
            port.write(set_speed(2, 50) + set_acceleration(2, 9) + get_errors())
            assert decode_errors(port.read(2)) == 0
        assert emu.speeds[2] == 50
        with MaestroThrusters(emu.port, timeout_s=TIMEOUT_S) as drv:
            drv.command((0.0, 0.0), (0.0, 0.0))
        assert emu.speeds[:4] == (0, 0, 0, 0)
        assert emu.accelerations[:4] == (0, 0, 0, 0)


@pytest.mark.parametrize(
    ("vertical", "horizontal"),
    [
        ((1.5, 0.0), (0.0, 0.0)),
        ((0.0, -1.01), (0.0, 0.0)),
        ((0.0, 0.0), (math.nan, 0.0)),
        ((0.0, 0.0), (0.0, math.inf)),
        ((0.0,), (0.0, 0.0)),
    ],
)
def test_a_thrust_outside_the_unit_range_is_refused(
    emulator: MaestroEmulator,
    driver: MaestroThrusters,
    vertical: tuple[float, float],
    horizontal: tuple[float, float],
) -> None:
    driver.command((0.5, 0.5), (0.5, 0.5))
    with pytest.raises(InputError, match="thrust command"):
        driver.command(vertical, horizontal)
    assert driver.targets_us == (1750.0,) * 4
    assert emulator.pulse_widths_us()[:4] == (1750.0,) * 4


def test_check_thrust_returns_the_units_in_order() -> None:
    assert check_thrust((0.1, 0.2), (-0.3, 1)) == (0.1, 0.2, -0.3, 1.0)


def test_bad_channel_configurations_are_named() -> None:
    with pytest.raises(InputError, match="share a channel"):
        ThrusterChannels(vertical=(EscChannel(0), EscChannel(0)))
    with pytest.raises(InputError, match="not between"):
        EscChannel(0, neutral_us=2100.0)
    with pytest.raises(InputError, match="dead_band"):
        EscChannel(0, dead_band=1.0)
    with pytest.raises(InputError, match="channel"):
        EscChannel(24)


def test_a_missing_port_is_a_named_input_error(tmp_path: Path) -> None:
    missing = tmp_path / "no-maestro-here"
    with pytest.raises(InputError, match="no-maestro-here"):
        MaestroThrusters(str(missing))


def test_a_protocol_error_is_reported_by_the_driver(emulator: MaestroEmulator) -> None:
    with serial.Serial(emulator.port, timeout=TIMEOUT_S) as port:
        port.write(bytes((0x84, 0x00, 0xF0, 0x2E)))
    assert eventually(lambda: emulator.error_register & PROTOCOL_ERROR_BIT != 0)
    with MaestroThrusters(emulator.port, timeout_s=TIMEOUT_S) as drv:
        drv.command((0.2, 0.2), (0.2, 0.2))
        faults = drv.drain_faults()
        assert [f.kind for f in faults] == ["serial_protocol_error"]
        assert "0x0010" in faults[0].detail
        assert emulator.error_register == 0
        drv.command((0.2, 0.2), (0.2, 0.2))
        assert drv.drain_faults() == []
        assert emulator.pulse_widths_us()[:4] == (1600.0,) * 4


def test_a_position_the_maestro_clamped_is_a_mismatch(tmp_path: Path) -> None:
    with MaestroEmulator(tmp_path / "m", min_us=1100.0) as emu:
        with MaestroThrusters(emu.port, timeout_s=TIMEOUT_S) as drv:
            drv.command((-1.0, 0.0), (0.0, 0.0))
            faults = drv.drain_faults()
            assert [f.kind for f in faults] == ["mismatch"]
            assert "4400" in faults[0].detail and "4000" in faults[0].detail
            assert emu.pulse_widths_us()[0] == 1100.0


@pytest.mark.parametrize(
    ("mode", "fault", "afterwards"),
    [
        ("silent", "silent", []),
        ("garbage", "garbage", []),
        # A UART at the wrong rate hears nothing it can answer; its error register says why.
        ("wrong_baud", "silent", ["serial_signal_error"]),
        ("unplugged", "unplugged", []),
    ],
)
def test_each_fault_is_named_and_the_driver_goes_on(
    emulator: MaestroEmulator,
    driver: MaestroThrusters,
    mode: str,
    fault: str,
    afterwards: list[str],
) -> None:
    driver.command((0.4, 0.4), (0.4, 0.4))
    assert driver.drain_faults() == []
    emulator.set_fault(mode)
    driver.command((0.8, 0.8), (0.8, 0.8))
    assert [f.kind for f in driver.drain_faults()] == [fault]
    assert driver.targets_us == (1500.0,) * 4  # fell back to neutral
    if mode == "wrong_baud":
        assert emulator.error_register == SIGNAL_ERROR_BIT
    if mode == "garbage":  # the board obeys, so the fall-back reaches it
        assert eventually(lambda: emulator.pulse_widths_us()[:4] == (1500.0,) * 4)
    driver.command((0.8, 0.8), (0.8, 0.8))
    assert [f.kind for f in driver.drain_faults()] == [fault]
    emulator.set_fault(None)
    driver.command((-0.6, 0.6), (0.6, -0.6))
    assert [f.kind for f in driver.drain_faults()] == afterwards
    driver.command((-0.6, 0.6), (0.6, -0.6))
    assert driver.drain_faults() == []
    assert emulator.pulse_widths_us()[:4] == (1200.0, 1800.0, 1800.0, 1200.0)
    assert driver.fault_counts()[fault] == 2
    assert driver.reopens == (1 if mode == "unplugged" else 0)


def test_unplug_closes_the_port_and_replug_reopens_it(
    emulator: MaestroEmulator, driver: MaestroThrusters
) -> None:
    driver.command((0.4, 0.4), (0.4, 0.4))
    emulator.set_fault("unplugged")
    assert not Path(emulator.port).exists()
    driver.command((0.4, 0.4), (0.4, 0.4))
    assert not driver.is_open
    driver.stop()  # cannot reopen: still a named fault, not a crash
    faults = driver.drain_faults()
    assert [f.kind for f in faults] == ["unplugged", "unplugged"]
    assert "lost" in faults[0].detail and "reopen" in faults[1].detail
    emulator.set_fault(None)
    assert emulator.pulse_widths_us()[:4] == (1500.0,) * 4  # the board restarted at home
    driver.command((0.0, 0.0), (1.0, 0.0))
    assert driver.is_open and driver.reopens == 1
    assert driver.drain_faults() == []
    assert emulator.pulse_widths_us()[:4] == (1500.0, 1500.0, 2000.0, 1500.0)
