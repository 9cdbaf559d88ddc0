"""Hardware deployment: drivers for the real gondola's devices (docs/hardware.md).

The drivers sit behind the interfaces the simulator implements too
(:class:`ilp.onboard.sensors.Sensors`), so the on-board code is the same in both modes; the
emulators of :mod:`ilp.hardware.emulate` present devices that speak the same protocols.
This package is being built (issue 18): docs/hardware.md says what exists.
"""

__all__: list[str] = []
