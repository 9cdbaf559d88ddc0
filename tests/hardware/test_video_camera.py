"""The camera driver against the MJPEG emulator over real HTTP, and on a real video file."""

from __future__ import annotations

import itertools
import socket
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from ilp.camera import CameraModel
from ilp.errors import InputError
from ilp.hardware.camera import CameraFault, CameraGrab, VideoCamera, classify_source
from ilp.hardware.emulate.camera import BOUNDARY, MjpegEmulator, encode_jpeg

ROWS, COLS = 96, 128
BAND = 16  # rows of the time code band at the top


def _camera() -> CameraModel:
    return CameraModel(
        width=COLS, height=ROWS, fx=100.0, fy=100.0, cx=(COLS - 1) / 2, cy=(ROWS - 1) / 2
    )


def gradient() -> NDArray[np.uint8]:
    """A horizontal ramp 16..240 DN: what the test checks the frames against."""
    ramp = np.linspace(16, 240, COLS)
    return np.repeat(ramp[None, :], ROWS, axis=0).round().astype(np.uint8)


def scene(t_s: float) -> NDArray[np.uint8]:
    """The ramp, with a top band whose level moves with time (so no two frames are equal)."""
    img = gradient()
    img[:BAND] = 40 + int(t_s * 200.0) % 160
    return img


@pytest.fixture
def emulator() -> Iterator[MjpegEmulator]:
    with MjpegEmulator(scene, rate_hz=25.0) as device:
        yield device


@pytest.fixture
def camera(emulator: MjpegEmulator) -> Iterator[VideoCamera]:
    with VideoCamera(
        emulator.url, _camera(), open_timeout_s=1.0, read_timeout_s=0.5, grab_timeout_s=0.3
    ) as cam:
        yield cam


def grab_until(
    cam: VideoCamera, want: Callable[[CameraGrab], bool], attempts: int = 40
) -> CameraGrab:
    """Grab until ``want`` holds (a fault switched on or off reaches the driver a few frames
    later: the frames in flight come first)."""
    shot = cam.grab()
    for _ in range(attempts):
        if want(shot):
            return shot
        shot = cam.grab()
    return shot


def check_content(shot: CameraGrab) -> None:
    assert shot.fault is None, shot.detail
    assert shot.image is not None
    assert shot.image.dtype == np.uint16
    assert shot.image.shape == (ROWS, COLS)
    assert shot.bits == 8
    body = shot.image[BAND + 8 :].astype(np.int32) - gradient()[BAND + 8 :]
    assert np.abs(body).mean() < 2.0  # JPEG at quality 90 on a smooth ramp
    assert np.abs(body).max() <= 12
    band = shot.image[2 : BAND - 2].astype(np.float64)
    assert band.std() < 2.0  # a flat band stays flat


def test_frames_arrive_with_the_emulators_content(
    emulator: MjpegEmulator, camera: VideoCamera
) -> None:
    shots = [camera.grab() for _ in range(6)]
    for shot in shots:
        check_content(shot)
        assert shot.t_source == "monotonic"
    times = [s.t_s for s in shots]
    assert all(b > a for a, b in itertools.pairwise(times))
    sequences = [s.sequence for s in shots]
    assert all(b > a for a, b in itertools.pairwise(sequences))
    assert camera.raw_mjpeg  # JPEG bytes decoded at the grab
    assert camera.counts[None] == 6
    assert emulator.connections == 1


def test_grab_gives_the_newest_frame_not_the_oldest_queued(
    emulator: MjpegEmulator, camera: VideoCamera
) -> None:
    first = camera.grab()
    sent = emulator.frames_sent
    for _ in range(500):  # let eight frames go out; a reader of the oldest would queue them
        if emulator.frames_sent >= sent + 8:
            break
        time.sleep(0.01)
    assert emulator.frames_sent >= sent + 8
    newest = camera.grab()
    assert first.fault is None and newest.fault is None
    # Not the frame after `first`: all but the last one or two in flight were skipped.
    assert newest.sequence - first.sequence >= 6


def test_properties_a_stream_ignores_are_reported_not_pretended(emulator: MjpegEmulator) -> None:
    with VideoCamera(emulator.url, _camera(), exposure=100.0, gain=4.0) as cam:
        assert set(cam.properties) == {"width", "height", "auto_exposure", "exposure", "gain"}
        for report in cam.properties.values():
            assert not report.applied
        assert set(cam.ignored_properties) == set(cam.properties)
        assert cam.properties["exposure"].accepted is False
        assert cam.grab().fault is None


@pytest.mark.parametrize(
    ("mode", "fault"),
    [
        ("corrupt", CameraFault.CORRUPT),
        ("wrong_size", CameraFault.WRONG_SIZE),
        ("frozen", CameraFault.STALE),
        ("silent", None),  # no_frame or, once the reader gives up on the stream, unplugged
        ("disconnect", CameraFault.UNPLUGGED),
    ],
)
def test_each_fault_is_named_and_the_camera_recovers(
    emulator: MjpegEmulator, camera: VideoCamera, mode: str, fault: CameraFault | None
) -> None:
    check_content(camera.grab())
    emulator.set_mode(mode)  # type: ignore[arg-type]
    expected = {fault} if fault else {CameraFault.NO_FRAME, CameraFault.UNPLUGGED}
    shot = grab_until(camera, lambda s: s.fault in expected)
    assert shot.fault in expected, (shot.fault, shot.detail)
    assert shot.detail
    if fault is CameraFault.WRONG_SIZE:
        assert shot.image is not None
        assert shot.image.shape == (ROWS // 2, COLS // 2)  # kept as it came, never resized
    else:
        assert shot.image is None
    assert camera.counts[shot.fault] >= 1
    emulator.set_mode("normal")
    good = grab_until(camera, lambda s: s.fault is None, attempts=60)
    check_content(good)
    if mode == "disconnect":
        assert camera.read_failures >= 1
        assert camera.reopens >= 1


def test_silent_stream_gives_no_frame_then_unplugged(emulator: MjpegEmulator) -> None:
    with VideoCamera(
        emulator.url, _camera(), open_timeout_s=0.5, read_timeout_s=0.6, grab_timeout_s=0.2
    ) as cam:
        assert cam.grab().fault is None
        emulator.set_mode("silent")
        shot = grab_until(cam, lambda s: s.fault is CameraFault.NO_FRAME)
        assert shot.fault is CameraFault.NO_FRAME
        assert cam.connected  # the connection is up; nothing comes
        # After FFmpeg's read time-out the reader closes the stream and fails to reopen it.
        shot = grab_until(cam, lambda s: s.fault is CameraFault.UNPLUGGED)
        assert shot.fault is CameraFault.UNPLUGGED
        assert cam.read_failures >= 1
        emulator.set_mode("normal")
        check_content(grab_until(cam, lambda s: s.fault is None, attempts=60))


def test_disconnect_refuses_new_connections(emulator: MjpegEmulator) -> None:
    emulator.set_mode("disconnect")
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", emulator.port), timeout=1.0).close()
    with pytest.raises(InputError, match="cannot open"):
        VideoCamera(emulator.url, open_timeout_s=0.5)
    emulator.set_mode("normal")
    with VideoCamera(emulator.url, _camera()) as cam:
        check_content(cam.grab())


def test_the_stream_is_a_proper_multipart(emulator: MjpegEmulator) -> None:
    with urllib.request.urlopen(emulator.url, timeout=2.0) as response:
        kind = response.headers["Content-Type"]
        assert kind == f"multipart/x-mixed-replace; boundary={BOUNDARY}"
        assert response.readline() == f"--{BOUNDARY}\r\n".encode()
        assert response.readline() == b"Content-Type: image/jpeg\r\n"
        length = int(response.readline().split(b":")[1])
        assert response.readline() == b"\r\n"
        jpeg = response.read(length)
        assert jpeg[:2] == b"\xff\xd8" and jpeg[-2:] == b"\xff\xd9"
        decoded = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_UNCHANGED)
        assert decoded.shape == (ROWS, COLS)
    with pytest.raises(urllib.error.HTTPError, match="404"):
        urllib.request.urlopen(emulator.url.replace("stream.mjpg", "nothing"), timeout=2.0)


def test_a_source_that_does_not_exist_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "no-such.avi"
    with pytest.raises(InputError, match=r"no-such\.avi.*FFMPEG.*no such file"):
        VideoCamera(missing)
    with pytest.raises(InputError, match=r"/dev/video99.*V4L2"):
        VideoCamera("/dev/video99")
    with socket.socket() as free:  # a port nobody listens on
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    with pytest.raises(InputError, match=rf"127\.0\.0\.1:{port}.*FFMPEG"):
        VideoCamera(f"http://127.0.0.1:{port}/stream.mjpg", open_timeout_s=0.5)


def test_bad_arguments_are_named() -> None:
    with pytest.raises(InputError, match="GStreamer"):
        classify_source("videotestsrc ! videoconvert ! appsink")
    with pytest.raises(InputError, match="empty"):
        classify_source("  ")
    with pytest.raises(InputError, match="index"):
        classify_source(-1)
    assert classify_source(0) == ("v4l2", 0)
    assert classify_source("2") == ("v4l2", 2)
    assert classify_source("/dev/video0") == ("v4l2", "/dev/video0")
    assert classify_source("rtsp://cam/1") == ("url", "rtsp://cam/1")
    assert classify_source("flight.avi") == ("file", "flight.avi")
    with pytest.raises(InputError, match="grab_timeout_s"):
        VideoCamera("x.avi", grab_timeout_s=0)
    with pytest.raises(InputError, match="mode 'melted'"):
        MjpegEmulator(scene).set_mode("melted")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="rate_hz"):
        MjpegEmulator(scene, rate_hz=0)
    with pytest.raises(InputError, match="uint8"):
        encode_jpeg(np.zeros((4, 4), np.float32))


def test_a_file_source_is_read_in_order_with_its_media_time(tmp_path: Path) -> None:
    path = tmp_path / "flight.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (COLS, ROWS))
    assert writer.isOpened()
    for k in range(5):
        writer.write(cv2.cvtColor(scene(k * 0.1), cv2.COLOR_GRAY2BGR))
    writer.release()
    with VideoCamera(path, _camera()) as cam:
        shots = [cam.grab() for _ in range(5)]
        for shot in shots:
            check_content(shot)
            assert shot.t_source == "stream"
        assert [s.t_s for s in shots] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
        end = cam.grab()
        assert end.fault is CameraFault.NO_FRAME
        assert "end of the file" in end.detail


def test_a_file_of_the_wrong_size_is_named(tmp_path: Path) -> None:
    path = tmp_path / "small.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (64, 48))
    writer.write(np.zeros((48, 64, 3), np.uint8))
    writer.release()
    with VideoCamera(path, _camera()) as cam:
        shot = cam.grab()
        assert shot.fault is CameraFault.WRONG_SIZE
        assert "48×64" in shot.detail and f"{ROWS}×{COLS}" in shot.detail
