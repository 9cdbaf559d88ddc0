"""A camera as an MJPEG HTTP stream on 127.0.0.1, which OpenCV's VideoCapture opens.

:class:`MjpegEmulator` is a real HTTP server (:mod:`http.server`, one thread per client). A
``GET`` of its path answers ``200`` with ``Content-Type: multipart/x-mixed-replace;
boundary=...`` and then, at the frame rate, one part per frame::

    --ilpframe\\r\\n
    Content-Type: image/jpeg\\r\\n
    Content-Length: N\\r\\n
    \\r\\n
    <N bytes of JPEG>\\r\\n

Each frame is ``image(t_s)`` (seconds since :meth:`MjpegEmulator.start`) encoded with
``cv2.imencode``, so that a simulator can render into it. OpenCV's FFmpeg backend opens the
URL as it is (FFmpeg's ``mpjpeg`` demuxer, found from the Content-Type): no ``?`` hints, no
forced input format. FFmpeg assumes 25 fps for such a stream and its timestamps count frames
at that rate, whatever the real rate (see :mod:`ilp.hardware.camera`).

Fault modes, switched at run time with :meth:`MjpegEmulator.set_mode`:

``"normal"``
    Frames as described.
``"silent"``
    Connections stay open, and nothing is sent.
``"corrupt"``
    Each part carries the first half of the JPEG, with a Content-Length that says so: the
    stream stays in step, the image does not decode.
``"wrong_size"``
    Frames resized by ``wrong_size_scale`` (half size by default).
``"frozen"``
    The same JPEG bytes again and again (a stuck camera).
``"disconnect"``
    Every stream is closed, and the listening socket too: new connections are refused until
    the mode changes, when the server listens again on the same port.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from types import TracebackType
from typing import Any, Literal, get_args

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp.errors import InputError

__all__ = ["BOUNDARY", "CameraMode", "MjpegEmulator", "encode_jpeg"]

CameraMode = Literal["normal", "silent", "corrupt", "wrong_size", "frozen", "disconnect"]
_MODES: tuple[str, ...] = get_args(CameraMode)

BOUNDARY = "ilpframe"
"""The multipart boundary of the stream."""


def encode_jpeg(image: NDArray[Any], quality: int = 90) -> bytes:
    """``image`` as JPEG bytes: uint8 grey (rows, cols) or BGR (rows, cols, 3).

    Raises
    ------
    InputError
        If the image is not uint8 grey or BGR, or does not encode.
    """
    arr = np.asarray(image)
    if arr.dtype != np.uint8 or not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)):
        raise InputError(
            f"camera emulator: image of shape {arr.shape} and dtype {arr.dtype}, "
            "expected uint8 (rows, cols) or (rows, cols, 3)"
        )
    ok, buf = cv2.imencode(".jpg", arr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise InputError(f"camera emulator: cv2.imencode failed for an image of {arr.shape}")
    return bytes(buf.tobytes())


class _Server(ThreadingHTTPServer):
    daemon_threads = False  # server_close() joins the client threads
    block_on_close = True

    def __init__(self, address: tuple[str, int], emulator: MjpegEmulator) -> None:
        self.emulator = emulator
        super().__init__(address, _Handler)


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.0"
    server: _Server
    timeout = 2.0  # a client that stops reading frees its thread once the send blocks

    def log_message(self, format: str, *args: Any) -> None:
        """Quiet: the emulator counts what it does instead of logging each request."""

    def do_GET(self) -> None:
        """Serve the stream at the emulator's path, 404 elsewhere."""
        emulator = self.server.emulator
        if self.path.split("?", 1)[0] != emulator.path:
            self.send_error(404, "no such stream")
            return
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-cache, no-store")
        self.send_header("Pragma", "no-cache")
        self.send_header("Connection", "close")
        self.end_headers()
        with contextlib.suppress(OSError):  # the client went away (reset, broken pipe, timeout)
            emulator._stream(self.wfile)


class MjpegEmulator:
    """A camera serving an MJPEG stream over HTTP on 127.0.0.1, played by threads.

    Parameters
    ----------
    image : callable of float returning ndarray
        The frame at emulator time ``t_s`` (seconds since :meth:`start`): uint8, grey
        ``(rows, cols)`` or BGR ``(rows, cols, 3)``. It is called from the server's threads,
        once per frame and client.
    rate_hz : float
        Frames per second, per client.
    quality : int
        JPEG quality, 1..100.
    port : int
        The TCP port; 0 takes a free one (see :attr:`url`).
    path : str
        The stream's path in the URL.
    wrong_size_scale : float
        The scale of the frames in ``"wrong_size"`` mode.

    Examples
    --------
    >>> with MjpegEmulator(lambda t_s: np.zeros((480, 640), np.uint8)) as emulator:
    ...     emulator.url.startswith("http://127.0.0.1:")
    True
    """

    def __init__(
        self,
        image: Callable[[float], NDArray[Any]],
        *,
        rate_hz: float = 20.0,
        quality: int = 90,
        port: int = 0,
        path: str = "/stream.mjpg",
        wrong_size_scale: float = 0.5,
    ) -> None:
        if not 0 < rate_hz <= 1000:
            raise InputError(f"camera emulator: rate_hz={rate_hz!r}, expected 0 < rate <= 1000")
        if not 1 <= quality <= 100:
            raise InputError(f"camera emulator: quality={quality!r}, expected 1..100")
        if not wrong_size_scale > 0 or wrong_size_scale == 1:
            raise InputError(
                f"camera emulator: wrong_size_scale={wrong_size_scale!r}, expected > 0 and not 1"
            )
        if not path.startswith("/"):
            raise InputError(f"camera emulator: path {path!r} must start with '/'")
        self._image = image
        self.rate_hz = float(rate_hz)
        self.quality = int(quality)
        self.path = path
        self.wrong_size_scale = float(wrong_size_scale)
        self._port = int(port)
        self._mode: CameraMode = "normal"
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._generation = 0  # bumped to end every open stream
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()
        self._frozen: bytes | None = None
        self.frames_sent = 0
        """Parts written, over all clients (faulty ones included)."""
        self.connections = 0
        """Stream requests served."""

    # -- the server ---------------------------------------------------------------------------

    @property
    def port(self) -> int:
        """The TCP port (known once started)."""
        return self._port

    @property
    def url(self) -> str:
        """The URL a VideoCapture opens."""
        return f"http://127.0.0.1:{self._port}{self.path}"

    def _listen(self) -> None:
        server = _Server(("127.0.0.1", self._port), self)
        self._port = server.server_address[1]
        thread = threading.Thread(
            target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
        )
        thread.name = f"mjpeg-emulator :{self._port}"
        self._server, self._thread = server, thread
        thread.start()

    def _unlisten(self) -> None:
        server, thread = self._server, self._thread
        self._server = self._thread = None
        if server is not None:
            server.shutdown()
            server.server_close()  # closes the socket and joins the client threads
        if thread is not None:
            thread.join()

    def start(self) -> MjpegEmulator:
        """Listen on 127.0.0.1; emulator time starts at 0 now."""
        if self._server is not None or self._stop.is_set():
            raise InputError("the camera emulator is already started (or was stopped)")
        self._t0 = time.monotonic()
        try:
            self._listen()
        except OSError as exc:
            raise InputError(f"camera emulator: cannot listen on port {self._port}: {exc}") from exc
        return self

    def stop(self) -> None:
        """End every stream, close the server and join its threads."""
        self._stop.set()
        with self._lock:
            self._generation += 1
        self._unlisten()

    def __enter__(self) -> MjpegEmulator:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    # -- modes --------------------------------------------------------------------------------

    @property
    def mode(self) -> CameraMode:
        """The current fault mode (``"normal"`` when healthy)."""
        return self._mode

    def set_mode(self, mode: CameraMode) -> None:
        """Switch the fault mode; it takes effect from the next frame.

        ``"disconnect"`` closes every stream and the listening socket at once; leaving it
        listens again on the same port.

        Raises
        ------
        InputError
            For an unknown mode, or when the port cannot be listened on again.
        """
        if mode not in _MODES:
            raise InputError(f"camera emulator mode {mode!r}: expected one of {', '.join(_MODES)}")
        previous = self._mode
        with self._lock:
            self._mode = mode
            self._frozen = None
            if mode == "disconnect":
                self._generation += 1
        if mode == "disconnect" and previous != "disconnect":
            self._unlisten()
        elif previous == "disconnect" and mode != "disconnect" and not self._stop.is_set():
            try:
                self._listen()
            except OSError as exc:
                raise InputError(
                    f"camera emulator: cannot listen again on port {self._port}: {exc}"
                ) from exc

    # -- the stream ---------------------------------------------------------------------------

    def _part(self) -> bytes | None:
        """The next part's JPEG bytes in the current mode; None when silent."""
        mode = self._mode
        if mode == "silent":
            return None
        if mode == "frozen":
            with self._lock:
                frozen = self._frozen
            if frozen is not None:
                return frozen
        image = np.asarray(self._image(time.monotonic() - self._t0))
        if mode == "wrong_size":
            rows, cols = image.shape[:2]
            size = (
                max(1, round(cols * self.wrong_size_scale)),
                max(1, round(rows * self.wrong_size_scale)),
            )
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        jpeg = encode_jpeg(image, self.quality)
        if mode == "corrupt":
            return jpeg[: len(jpeg) // 2]
        if mode == "frozen":
            with self._lock:
                self._frozen = jpeg
        return jpeg

    def _stream(self, out: Any) -> None:
        """Write parts to one client until the stream ends (runs in the client's thread)."""
        with self._lock:
            generation = self._generation
            self.connections += 1
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set() and generation == self._generation:
            jpeg = self._part()
            if jpeg is not None:
                head = (
                    f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                    f"Content-Length: {len(jpeg)}\r\n\r\n"
                ).encode("ascii")
                out.write(head + jpeg + b"\r\n")
                out.flush()
                with self._lock:
                    self.frames_sent += 1
            next_t = max(next_t + period, time.monotonic() - period)
            self._stop.wait(max(0.0, next_t - time.monotonic()))
        # Ending the stream: close our side at once so the client sees the end of the stream.
        with contextlib.suppress(OSError):
            out.flush()
