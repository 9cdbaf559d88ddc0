"""The door through which the flight software moves the gondola: its micro-propulsion units.

The laboratory rig (paper §2) carries 2 vertical and 2 horizontal propulsion units. The
on-board controller (the next step of issue 18: it holds ground speed under 2 cm/s and the
height, and limits the thrust for that) calls :meth:`Actuators.command` once per control cycle
with a normalised thrust per unit, :meth:`Actuators.stop` when the flight ends or the
controller gives up, and :meth:`Actuators.drain_faults` to put new device faults into the
telemetry. A driver never raises for a device fault: it names and counts it and the flight goes
on. The thrust limit belongs to that controller, not to the drivers; a driver only refuses
commands outside ``[-1, 1]`` (:func:`check_thrust`).

The gondola's Pololu Maestro driver (:mod:`ilp.hardware.thrusters`) implements
:class:`Actuators`; the simulator will too. This module imports nothing from either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from ilp.errors import InputError

__all__ = ["UNIT_NAMES", "ActuatorFault", "Actuators", "check_thrust"]

#: The four units in the order :func:`check_thrust` returns them.
UNIT_NAMES: tuple[str, str, str, str] = (
    "vertical_0",
    "vertical_1",
    "horizontal_0",
    "horizontal_1",
)


@dataclass(frozen=True)
class ActuatorFault:
    """One device fault, as a driver names it.

    Parameters
    ----------
    kind : str
        The fault's name (a driver lists its names, e.g. ``"silent"``, ``"unplugged"``).
    detail : str
        What happened, for the log: the port, the bytes, the channel.
    """

    kind: str
    detail: str


@runtime_checkable
class Actuators(Protocol):
    """What the gondola's propulsion offers the flight software."""

    def command(self, vertical: tuple[float, float], horizontal: tuple[float, float]) -> None:
        """Set each unit's thrust, normalised to ``[-1, 1]`` (0 is no thrust).

        Raises
        ------
        InputError
            If a thrust is outside ``[-1, 1]`` or not finite (see :func:`check_thrust`).
            Device faults never raise: they are counted (:meth:`fault_counts`).
        """
        ...

    def stop(self) -> None:
        """Set every unit to no thrust (neutral)."""
        ...

    def drain_faults(self) -> list[ActuatorFault]:
        """The faults since the last call, oldest first."""
        ...

    def fault_counts(self) -> dict[str, int]:
        """Every fault so far, counted by name."""
        ...


def check_thrust(
    vertical: tuple[float, float], horizontal: tuple[float, float]
) -> tuple[float, float, float, float]:
    """Validate a thrust command for the four units, in :data:`UNIT_NAMES` order.

    Parameters
    ----------
    vertical, horizontal : tuple of 2 floats
        Normalised thrust of each unit, in ``[-1, 1]``.

    Returns
    -------
    tuple of 4 floats
        ``(vertical_0, vertical_1, horizontal_0, horizontal_1)``.

    Raises
    ------
    InputError
        If either pair does not have two values, or a value is not a finite number in
        ``[-1, 1]``; the message names the unit and the value.
    """
    values: list[float] = []
    for name, pair in (("vertical", vertical), ("horizontal", horizontal)):
        if len(pair) != 2:
            raise InputError(f"thrust command: {name} needs 2 values, got {pair!r}")
        for i, value in enumerate(pair):
            try:
                v = float(value)
            except (TypeError, ValueError) as exc:
                raise InputError(f"thrust command: {name}_{i} = {value!r} is not a number") from exc
            if not math.isfinite(v) or not -1.0 <= v <= 1.0:
                raise InputError(
                    f"thrust command: {name}_{i} = {value!r}, expected a finite value in [-1, 1]"
                )
            values.append(v)
    return values[0], values[1], values[2], values[3]
