"""Device emulators: the gondola's devices as the operating system presents them (a serial
port on a pty, a camera stream), speaking their protocols byte for byte, for tests and for
hardware-in-the-loop flights."""

__all__: list[str] = []
