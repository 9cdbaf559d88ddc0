"""The camera: OpenCV VideoCapture on a V4L2 device, a stream URL or a video file.

:class:`VideoCamera` opens its source through the backend that fits it (``CAP_V4L2`` for a
``/dev/video*`` path or an index, ``CAP_FFMPEG`` for an ``http``/``rtsp``/... URL or a file),
asks for the camera model's resolution and for an exposure and a gain when they are given,
and reads back what the device applied (:attr:`VideoCamera.properties`): many devices, and
every HTTP stream, ignore some or all of them, and the report says so.

**The newest frame at the trigger.** A live source buffers frames (the device's V4L2 queue,
the TCP socket and FFmpeg's demuxer for a stream), so reading at the trigger would give the
oldest queued frame, not the one taken now. For a live source a reader thread therefore
grabs frames as fast as they come and keeps only the newest; :meth:`VideoCamera.grab` hands
out that one (waiting up to ``grab_timeout_s`` for a frame newer than the last one handed
out). A file is not live: it is read frame by frame, in order, with no thread.

**Decoding at the trigger.** For an MJPEG source read through FFmpeg (an MJPEG HTTP stream,
an MJPEG AVI) the capture is put in raw mode (``CAP_PROP_FORMAT = -1``): the reader thread
keeps the newest JPEG's bytes, and :meth:`~VideoCamera.grab` decodes only that one with
``cv2.imdecode``. Frames nobody asked for cost no decoding, a JPEG that does not decode is
the fault ``corrupt`` for that frame (in decoded mode FFmpeg's read fails instead, which
cannot be told from a lost stream), and a grey JPEG comes out as one channel.

**Timestamps.** :attr:`CameraGrab.t_source` says which clock gave :attr:`CameraGrab.t_s`:

``"device"``
    V4L2: ``CAP_PROP_POS_MSEC`` is the buffer's timestamp in ms, on CLOCK_MONOTONIC (the clock
    of ``time.monotonic()``) for drivers that flag ``V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC``, as
    most do; it is used only when it is within 10 s of ``time.monotonic()``.
``"stream"``
    A file: the frame's media time, ``CAP_PROP_POS_MSEC`` / 1000, from the file's start.
``"monotonic"``
    Otherwise, ``time.monotonic()`` when the frame's read returned. An HTTP MJPEG stream has
    no timestamps: FFmpeg's ``CAP_PROP_POS_MSEC`` for it counts frames at an assumed 25 fps
    (40 ms steps whatever the real rate), so it is not used.

**Faults** (:class:`CameraFault`) are named in the :class:`CameraGrab`, counted in
:attr:`VideoCamera.counts`, and never raised: ``unplugged`` (the source cannot be read or
reopened), ``no_frame`` (no new frame within the time-out: a silent stream, the end of a
file), ``stale`` (a frame identical to the last one, or a timestamp that did not move),
``wrong_size`` (not the camera model's size; never resized), ``corrupt`` (it does not
decode). After a failed read the reader thread closes the capture and reopens it with a
back-off (0.1 s doubling to 2 s), and the flight goes on.

GenICam cameras (``harvesters``) are not supported: the package is not installed here.
"""

from __future__ import annotations

import enum
import hashlib
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Literal, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp.camera import CameraModel
from ilp.errors import InputError

__all__ = [
    "URL_SCHEMES",
    "CameraFault",
    "CameraGrab",
    "PropertyReport",
    "SourceKind",
    "TimeSource",
    "VideoCamera",
    "classify_source",
]

SourceKind = Literal["v4l2", "url", "file"]
TimeSource = Literal["device", "stream", "monotonic"]

URL_SCHEMES = ("http://", "https://", "rtsp://", "rtsps://", "rtmp://", "udp://", "tcp://")
"""Sources opened as stream URLs through FFmpeg."""

_MJPG = cv2.VideoWriter.fourcc(*"MJPG")
_DEVICE_CLOCK_TOLERANCE_S = 10.0
_BACKOFF_S = (0.1, 2.0)


class CameraFault(enum.Enum):
    """Why a grab has no usable image."""

    UNPLUGGED = "unplugged"
    """The source cannot be read, or reopened (a device pulled out, a server gone)."""
    NO_FRAME = "no_frame"
    """The source is open but no new frame came within the time-out (silent; end of file)."""
    STALE = "stale"
    """The same frame again (identical content), or a device timestamp that did not move."""
    WRONG_SIZE = "wrong_size"
    """A frame whose size is not the camera model's."""
    CORRUPT = "corrupt"
    """A frame that does not decode."""


@dataclass(frozen=True)
class CameraGrab:
    """One grab: a grey image with its time, or the fault that stands in its place.

    Parameters
    ----------
    image : ndarray of shape (rows, cols), uint16, or None
        The frame in digital numbers (``bits`` significant bits); ``None`` with a fault
        (a ``wrong_size`` frame is kept, at its own size, for the log).
    bits : int
        Significant bits per pixel: 8 for an 8-bit stream (JPEG), 16 for a 16-bit one.
    t_s : float
        Time of the frame, seconds, on the clock ``t_source`` names.
    t_source : {"device", "stream", "monotonic"}
        Where ``t_s`` comes from (see the module's notes).
    fault : CameraFault or None
        Why there is no usable image; ``None`` for a good frame.
    sequence : int
        The reader's count of frames read from the source when this one came (0 before any).
    detail : str
        What happened, for the log.
    """

    image: NDArray[np.uint16] | None
    bits: int
    t_s: float
    t_source: TimeSource
    fault: CameraFault | None
    sequence: int
    detail: str = ""


@dataclass(frozen=True)
class PropertyReport:
    """What became of one requested capture property.

    Parameters
    ----------
    name : str
        ``"width"``, ``"height"``, ``"exposure"``, ``"gain"`` or ``"auto_exposure"``.
    requested : float
        The value asked for, in the device's unit (V4L2 exposure: ``exposure_time_absolute``,
        100 µs).
    accepted : bool
        Whether ``VideoCapture.set`` returned True.
    read_back : float or None
        What ``VideoCapture.get`` gives afterwards; ``None`` when the backend has no value (-1
        or 0 from a backend that does not know the property).
    """

    name: str
    requested: float
    accepted: bool
    read_back: float | None

    @property
    def applied(self) -> bool:
        """Whether the device took the value: accepted and read back within 1 %."""
        if not self.accepted or self.read_back is None:
            return False
        return abs(self.read_back - self.requested) <= 0.01 * max(abs(self.requested), 1.0)


def classify_source(source: str | int | Path) -> tuple[SourceKind, str | int]:
    """The kind of a camera source and what to hand VideoCapture.

    An int, a string of digits, or a ``/dev/video*`` path is a V4L2 device; a string that
    starts with one of :data:`URL_SCHEMES` is a stream URL; anything else is a file.

    Raises
    ------
    InputError
        For a GStreamer pipeline (this OpenCV is built without GStreamer), or an empty source.
    """
    if isinstance(source, bool):
        raise InputError(f"camera source {source!r}: expected a device, a URL or a file")
    if isinstance(source, int):
        if source < 0:
            raise InputError(f"camera source {source}: a V4L2 index is 0 or more")
        return "v4l2", source
    text = str(source).strip()
    if not text:
        raise InputError("camera source is empty: expected a device, a URL or a file")
    if text.isdigit():
        return "v4l2", int(text)
    if text.startswith("/dev/video") or text.startswith("/dev/v4l/"):
        return "v4l2", text
    if text.lower().startswith(URL_SCHEMES):
        return "url", text
    if " ! " in text:
        raise InputError(
            f"camera source {text!r} looks like a GStreamer pipeline, and this OpenCV is "
            "built without GStreamer: use a V4L2 device, a stream URL or a file"
        )
    return "file", text


@dataclass
class _Latest:
    """The reader's newest frame (raw JPEG bytes in raw mode, else the decoded image)."""

    sequence: int = 0
    data: NDArray[np.generic] | None = None
    t_read_s: float = 0.0
    pos_msec: float = -1.0
    retrieved: bool = False
    raw: bool = False


class VideoCamera:
    """A camera through OpenCV VideoCapture, giving the newest frame as uint16 grey.

    Parameters
    ----------
    source : str or int or Path
        A V4L2 device (``/dev/video0``, a ``/dev/v4l/by-id/...`` link, or an index), a stream
        URL (``http://host:port/stream.mjpg``, ``rtsp://...``) or a video file.
    camera : CameraModel or None
        The calibrated camera: its size is requested from the device and every frame is
        checked against it (``wrong_size``). ``None`` takes any size and requests none.
    exposure, gain : float or None
        Requested exposure and gain, in the device's units; ``None`` leaves them alone. With an
        exposure, manual exposure is requested first (V4L2 ``CAP_PROP_AUTO_EXPOSURE = 1``).
    open_timeout_s, read_timeout_s : float
        FFmpeg's time-outs to open a URL and to read one frame (``CAP_PROP_OPEN_TIMEOUT_MSEC``,
        ``CAP_PROP_READ_TIMEOUT_MSEC``); V4L2 uses its backend's own.
    grab_timeout_s : float
        How long :meth:`grab` waits for a frame newer than the last one it handed out.
    identical_is_stale : bool
        Whether a frame whose content is bit for bit the last one's is ``stale``. A sensor's
        noise makes this never happen by chance; a noiseless synthetic static scene would.

    Raises
    ------
    InputError
        If the source cannot be opened when the camera is made (naming the source and the
        backend); later failures are faults.

    Examples
    --------
    >>> with VideoCamera("http://127.0.0.1:8080/stream.mjpg", camera) as cam:  # doctest: +SKIP
    ...     shot = cam.grab()
    ...     shot.image, shot.bits, shot.t_s, shot.t_source, shot.fault
    """

    def __init__(
        self,
        source: str | int | Path,
        camera: CameraModel | None = None,
        *,
        exposure: float | None = None,
        gain: float | None = None,
        open_timeout_s: float = 2.0,
        read_timeout_s: float = 1.0,
        grab_timeout_s: float = 0.5,
        identical_is_stale: bool = True,
    ) -> None:
        for name, value in (
            ("open_timeout_s", open_timeout_s),
            ("read_timeout_s", read_timeout_s),
            ("grab_timeout_s", grab_timeout_s),
        ):
            if not value > 0:
                raise InputError(f"camera: {name}={value!r}, must be positive")
        self.kind, self._target = classify_source(source)
        self.source = str(source)
        self.camera = camera
        self.exposure = exposure
        self.gain = gain
        self.open_timeout_s = open_timeout_s
        self.read_timeout_s = read_timeout_s
        self.grab_timeout_s = grab_timeout_s
        self.identical_is_stale = identical_is_stale
        self.backend = "V4L2" if self.kind == "v4l2" else "FFMPEG"
        self.counts: Counter[CameraFault | None] = Counter()
        """Grabs by outcome: each fault, and ``None`` for good frames."""
        self.reopens = 0
        """Successful reopens after a failure."""
        self.read_failures = 0
        """Reads from the source that failed (each closes the capture)."""
        self.properties: dict[str, PropertyReport] = {}
        """What became of each requested property at the last open."""
        self.raw_mjpeg = False
        """Whether JPEG bytes are read raw and decoded at :meth:`grab` (see the module)."""
        self._cap: cv2.VideoCapture | None = None
        self._lock = threading.Condition()
        self._latest = _Latest()
        self._connected = False
        self._last_detail = ""
        self._handed_sequence = 0
        self._last_digest: bytes | None = None
        self._last_t_s: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        cap = self._open()
        if cap is None:
            raise InputError(
                f"camera: cannot open {self.source!r} with OpenCV's {self.backend} backend"
                + (f" ({self._last_detail})" if self._last_detail else "")
            )
        self._cap = cap
        self._connected = True
        if self.kind != "file":
            self._thread = threading.Thread(
                target=self._reader, name=f"camera-reader {self.source}", daemon=True
            )
            self._thread.start()

    # -- opening ------------------------------------------------------------------------------

    def _open(self) -> cv2.VideoCapture | None:
        """Open the source and apply the properties; None (and a detail) when it fails."""
        if self.kind == "v4l2":
            cap = cv2.VideoCapture(self._target, cv2.CAP_V4L2)
        else:
            params = [
                cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
                round(self.open_timeout_s * 1000),
                cv2.CAP_PROP_READ_TIMEOUT_MSEC,
                round(self.read_timeout_s * 1000),
            ]
            cap = cv2.VideoCapture(str(self._target), cv2.CAP_FFMPEG, params)
        if not cap.isOpened():
            cap.release()
            if self.kind == "file" and not Path(str(self._target)).exists():
                self._last_detail = "no such file"
            else:
                self._last_detail = "VideoCapture did not open"
            return None
        self._apply_properties(cap)
        self.raw_mjpeg = False
        if self.kind != "v4l2" and int(cap.get(cv2.CAP_PROP_FOURCC)) == _MJPG:
            self.raw_mjpeg = bool(cap.set(cv2.CAP_PROP_FORMAT, -1))
        return cap

    def _apply_properties(self, cap: cv2.VideoCapture) -> None:
        wanted: list[tuple[str, int, float]] = []
        if self.camera is not None:
            wanted += [
                ("width", cv2.CAP_PROP_FRAME_WIDTH, float(self.camera.width)),
                ("height", cv2.CAP_PROP_FRAME_HEIGHT, float(self.camera.height)),
            ]
        if self.exposure is not None:
            wanted += [
                ("auto_exposure", cv2.CAP_PROP_AUTO_EXPOSURE, 1.0),
                ("exposure", cv2.CAP_PROP_EXPOSURE, float(self.exposure)),
            ]
        if self.gain is not None:
            wanted.append(("gain", cv2.CAP_PROP_GAIN, float(self.gain)))
        reports: dict[str, PropertyReport] = {}
        for name, prop, value in wanted:
            if self.kind == "v4l2":
                accepted = bool(cap.set(prop, value))
            elif name in ("width", "height"):
                # FFmpeg gives a stream's or a file's frames at their own size; asking is
                # pointless, and the check of each frame against the model is what counts.
                accepted = False
            else:
                accepted = bool(cap.set(prop, value))
            got = float(cap.get(prop))
            reports[name] = PropertyReport(name, value, accepted, got if got > 0 else None)
        self.properties = reports

    @property
    def ignored_properties(self) -> list[str]:
        """The requested properties the device did not apply (see :attr:`properties`)."""
        return [name for name, report in self.properties.items() if not report.applied]

    # -- the reader thread (live sources) -----------------------------------------------------

    def _reader(self) -> None:
        delay = _BACKOFF_S[0]
        while not self._stop.is_set():
            cap = self._cap
            if cap is None:
                cap = self._open()
                if cap is None:
                    with self._lock:
                        self._connected = False
                    self._stop.wait(delay)
                    delay = min(2.0 * delay, _BACKOFF_S[1])
                    continue
                self._cap = cap
                self.reopens += 1
                with self._lock:
                    self._connected = True
            why = "read failed"
            try:
                ok = cap.grab()
                t_read_s = time.monotonic()
                retrieved, data = cap.retrieve() if ok else (False, None)
                pos_msec = float(cap.get(cv2.CAP_PROP_POS_MSEC))
            except cv2.error as exc:  # a backend that throws is a failed read, not a dead thread
                ok, t_read_s, retrieved, data = False, time.monotonic(), False, None
                why = f"read failed: {exc}"
            if not ok:
                self.read_failures += 1
                self._cap = None
                cap.release()
                with self._lock:
                    self._connected = False
                    self._last_detail = why
                    self._lock.notify_all()
                continue
            delay = _BACKOFF_S[0]
            with self._lock:
                latest = self._latest
                self._latest = _Latest(
                    latest.sequence + 1,
                    data if retrieved else None,
                    t_read_s,
                    pos_msec,
                    bool(retrieved and data is not None),
                    self.raw_mjpeg,
                )
                self._lock.notify_all()
        cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()

    def _read_file(self) -> _Latest | None:
        cap = self._cap
        if cap is None:
            return None
        ok = cap.grab()
        if not ok:
            return None
        retrieved, data = cap.retrieve()
        pos_msec = float(cap.get(cv2.CAP_PROP_POS_MSEC))
        latest = self._latest
        self._latest = _Latest(
            latest.sequence + 1,
            data if retrieved else None,
            time.monotonic(),
            pos_msec,
            bool(retrieved and data is not None),
            self.raw_mjpeg,
        )
        return self._latest

    # -- grabbing -----------------------------------------------------------------------------

    def grab(self) -> CameraGrab:
        """The newest frame, or the fault that stands for it. Never raises for a device fault.

        For a live source this is the newest frame the reader thread holds, if the last grab
        did not already hand it out; otherwise it waits up to ``grab_timeout_s`` for the next
        one. For a file it is the next frame of the file.
        """
        t_now = time.monotonic()
        if self.kind == "file":
            latest = self._read_file()
            if latest is None:
                return self._fault(CameraFault.NO_FRAME, t_now, "end of the file, or a bad read")
        else:
            deadline = t_now + self.grab_timeout_s
            with self._lock:
                while self._latest.sequence <= self._handed_sequence:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0 or self._thread is None:
                        break
                    self._lock.wait(remaining)
                latest = self._latest
                connected = self._connected
                detail = self._last_detail
            if latest.sequence <= self._handed_sequence:
                if not connected:
                    return self._fault(
                        CameraFault.UNPLUGGED, t_now, f"{self.source}: {detail or 'closed'}"
                    )
                return self._fault(
                    CameraFault.NO_FRAME, t_now, f"no new frame in {self.grab_timeout_s} s"
                )
        self._handed_sequence = latest.sequence
        return self._frame(latest)

    def _frame(self, latest: _Latest) -> CameraGrab:
        t_s, t_source = self._timestamp(latest)
        seq = latest.sequence
        if not latest.retrieved or latest.data is None:
            return self._fault(CameraFault.CORRUPT, t_s, "the frame did not decode", t_source, seq)
        data = latest.data
        digest = hashlib.blake2b(np.ascontiguousarray(data).tobytes(), digest_size=16).digest()
        same = digest == self._last_digest
        moved = self._last_t_s is None or t_source == "monotonic" or t_s > self._last_t_s
        self._last_digest = digest
        self._last_t_s = t_s
        if latest.raw:
            try:
                decoded = cv2.imdecode(
                    np.asarray(data, dtype=np.uint8).ravel(), cv2.IMREAD_UNCHANGED
                )
            except cv2.error:
                decoded = None
            if decoded is None:
                n = int(np.asarray(data).size)
                return self._fault(
                    CameraFault.CORRUPT, t_s, f"{n} bytes that do not decode as JPEG", t_source, seq
                )
            data = decoded
        if self.identical_is_stale and same:
            return self._fault(CameraFault.STALE, t_s, "the same frame again", t_source, seq)
        if not moved:
            return self._fault(
                CameraFault.STALE, t_s, f"timestamp {t_s:.6f} s did not move", t_source, seq
            )
        image, bits = _to_grey_uint16(data)
        if image is None:
            return self._fault(
                CameraFault.CORRUPT, t_s, f"unusable frame {data.shape} {data.dtype}", t_source, seq
            )
        cam = self.camera
        if cam is not None and image.shape != (cam.height, cam.width):
            self.counts[CameraFault.WRONG_SIZE] += 1
            return CameraGrab(
                image,
                bits,
                t_s,
                t_source,
                CameraFault.WRONG_SIZE,
                seq,
                f"frame {image.shape[0]}×{image.shape[1]}, the camera is {cam.height}×{cam.width}",
            )
        self.counts[None] += 1
        return CameraGrab(image, bits, t_s, t_source, None, seq)

    def _timestamp(self, latest: _Latest) -> tuple[float, TimeSource]:
        if self.kind == "file" and latest.pos_msec >= 0:
            return latest.pos_msec / 1000.0, "stream"
        if self.kind == "v4l2" and latest.pos_msec > 0:
            t_dev_s = latest.pos_msec / 1000.0
            if abs(t_dev_s - latest.t_read_s) <= _DEVICE_CLOCK_TOLERANCE_S:
                return t_dev_s, "device"
        return latest.t_read_s, "monotonic"

    def _fault(
        self,
        fault: CameraFault,
        t_s: float,
        detail: str,
        t_source: TimeSource = "monotonic",
        sequence: int | None = None,
    ) -> CameraGrab:
        self.counts[fault] += 1
        seq = self._latest.sequence if sequence is None else sequence
        return CameraGrab(None, 0, t_s, t_source, fault, seq, detail)

    # -- closing ------------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        """Whether the capture is open now (the reader closes it after a failed read)."""
        with self._lock:
            return self._connected

    def close(self) -> None:
        """Stop the reader (it finishes its current read first) and release the capture."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            with self._lock:
                self._lock.notify_all()
            thread.join()
        cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()
        with self._lock:
            self._connected = False

    def __enter__(self) -> VideoCamera:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _to_grey_uint16(data: NDArray[np.generic]) -> tuple[NDArray[np.uint16] | None, int]:
    """A decoded frame as (rows, cols) uint16 and its bits; (None, 0) if it is no image."""
    if data.ndim == 3 and data.shape[2] == 1:
        data = data[:, :, 0]
    if data.ndim == 3 and data.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if data.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        data = cv2.cvtColor(cast("NDArray[np.uint8]", data), code)
    if data.ndim != 2 or data.size == 0:
        return None, 0
    if data.dtype == np.uint8:
        return data.astype(np.uint16), 8
    if data.dtype == np.uint16:
        return np.ascontiguousarray(data, dtype=np.uint16), 16
    return None, 0
