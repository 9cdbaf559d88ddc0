"""Camera calibration from board images, against synthetic boards rendered with a known camera.

The truth is benchmarks/_boards.py's camera (640 × 480, barrel distortion, decentred principal
point); every image is rendered by inverse mapping through it with blur and noise. Targets of
issue 18: RMS ≤ 0.3 px, fx and fy within 0.5 %, the principal point within 2 px.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from _boards import TRUE_CAMERA, BoardView, render_views
from ilp.calibration import (
    BoardSpec,
    Calibration,
    CalibrationError,
    Detection,
    calibrate,
    calibrate_files,
    detect_board,
    parse_board,
    write_calibration,
)
from ilp.camera import read_camera_yaml
from ilp.cli import main
from ilp.errors import InputError

CHESS = "chessboard:9x6:0.03"
CHARUCO = "charuco:8x6:0.03:0.022:DICT_4X4_50"
VIEWS = 14

needs_charuco = pytest.mark.skipif(
    not hasattr(getattr(cv2, "aruco", None), "CharucoDetector"),
    reason="this OpenCV has no cv2.aruco.CharucoDetector",
)


@pytest.fixture(scope="module")
def chess_views() -> list[BoardView]:
    return render_views(parse_board(CHESS), VIEWS, seed=3)


@pytest.fixture(scope="module")
def chess_files(chess_views: list[BoardView], tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("boards")
    for i, view in enumerate(chess_views):
        assert cv2.imwrite(str(folder / f"view_{i:02d}.png"), view.image)
    return folder


def _views_of(paths: list[Path]) -> list[str]:
    return [str(p) for p in paths]


def _detections(views: list[BoardView], board: BoardSpec) -> list[tuple[str, Detection | None]]:
    return [(f"view_{i:02d}", detect_board(v.image, board)) for i, v in enumerate(views)]


def _assert_accurate(result: Calibration) -> None:
    cam = result.camera
    assert result.rms_px <= 0.3
    assert all(v.rms_px <= 0.3 for v in result.views)
    assert abs(cam.fx / TRUE_CAMERA.fx - 1.0) <= 0.005
    assert abs(cam.fy / TRUE_CAMERA.fy - 1.0) <= 0.005
    assert abs(cam.cx - TRUE_CAMERA.cx) <= 2.0
    assert abs(cam.cy - TRUE_CAMERA.cy) <= 2.0
    # The distortion itself: the calibrated model maps points as the true one does (k2 and k3
    # trade off against each other, so their values alone are not a fair test).
    grid = np.stack(np.meshgrid(np.linspace(-0.55, 0.55, 12), np.linspace(-0.4, 0.4, 9)), -1)
    xy = grid.reshape(-1, 2)
    shift = cam.distort_normalised(xy) - TRUE_CAMERA.distort_normalised(xy)
    assert float(np.abs(shift).max()) * TRUE_CAMERA.fx <= 1.0


# ---------------------------------------------------------------------- board specs


def test_board_specs_parse() -> None:
    chess = parse_board("chessboard:9x6:0.025")
    assert (chess.kind, chess.cols, chess.rows, chess.square_m) == ("chessboard", 9, 6, 0.025)
    assert chess.object_points().shape == (54, 3)
    assert parse_board(chess.text) == chess
    charuco = parse_board("ChArUco:8X6:0.03:0.022:4x4_50")
    assert charuco.dictionary == "DICT_4X4_50"
    assert charuco.marker_m == 0.022
    assert parse_board(charuco.text) == charuco


@pytest.mark.parametrize(
    ("spec", "field"),
    [
        ("checker:9x6:0.03", "KIND"),
        ("chessboard:9x6", "3 fields"),
        ("chessboard:9by6:0.03", "COLSxROWS"),
        ("chessboard:1x6:0.03", "COLSxROWS"),
        ("chessboard:9x6:-0.03", "SQUARE_M"),
        ("chessboard:9x6:thirty", "SQUARE_M"),
        ("charuco:8x6:0.03:0.022", "5 fields"),
        ("charuco:8x6:0.03:nan:DICT_4X4_50", "MARKER_M"),
        ("charuco:8x6:0.03:0.04:DICT_4X4_50", "MARKER_M"),
        ("charuco:8x6:0.03:0.022:DICT_9X9_50", "DICT"),
        ("charuco:20x20:0.03:0.022:DICT_4X4_50", "DICT"),
    ],
)
def test_malformed_board_names_the_field(spec: str, field: str) -> None:
    with pytest.raises(InputError, match=field) as info:
        parse_board(spec)
    assert spec in str(info.value)


# ---------------------------------------------------------------------- detection and accuracy


@pytest.mark.parametrize("spec", [CHESS, pytest.param(CHARUCO, marks=needs_charuco)])
def test_detected_corners_lie_on_the_true_projections(spec: str) -> None:
    board = parse_board(spec)
    views = render_views(board, 4, seed=11)
    for view in views:
        found = detect_board(view.image, board)
        assert found is not None
        obj = found.object_points.astype(np.float64)
        truth = TRUE_CAMERA.project(obj @ view.rotation.T + view.translation)
        err = np.linalg.norm(found.image_points - truth, axis=1)
        assert float(np.sqrt(np.mean(err**2))) <= 0.3
        assert float(err.max()) <= 1.2


def test_chessboard_calibration_meets_the_targets(chess_views: list[BoardView]) -> None:
    board = parse_board(CHESS)
    result = calibrate(_detections(chess_views, board), (640, 480), board, min_views=10)
    assert len(result.views) == VIEWS and result.without_board == ()
    assert all(v.points == 54 for v in result.views)
    _assert_accurate(result)


@needs_charuco
def test_charuco_calibration_meets_the_targets() -> None:
    board = parse_board(CHARUCO)
    views = render_views(board, VIEWS, seed=5)
    result = calibrate(_detections(views, board), (640, 480), board, min_views=10)
    # A board spanning a third of the frame has 4×4 markers of about 7 px, 1.2 px a bit: not
    # decodable, as with a real camera. Such a view is named and left out.
    assert len(result.views) + len(result.without_board) == VIEWS
    assert len(result.views) >= VIEWS - 2
    _assert_accurate(result)


# ---------------------------------------------------------------------- files


@pytest.mark.parametrize(("fmt", "name"), [("ros", "cam.yaml"), ("opencv", "cam.yml")])
def test_written_yaml_reads_back_as_the_calibration(
    chess_views: list[BoardView], tmp_path: Path, fmt: str, name: str
) -> None:
    board = parse_board(CHESS)
    result = calibrate(_detections(chess_views, board), (640, 480), board, name="nadir")
    path = write_calibration(tmp_path / name, result, "ros" if fmt == "ros" else "opencv")
    assert read_camera_yaml(path) == result.camera
    if fmt == "ros":
        doc = yaml.safe_load(path.read_text())
        errors = doc["per_view_reprojection_errors"]
        images = doc["calibration_images"]
        avg = doc["avg_reprojection_error"]
    else:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        errors = fs.getNode("per_view_reprojection_errors").mat().ravel().tolist()
        node = fs.getNode("calibration_images")
        images = [node.at(i).string() for i in range(node.size())]
        avg = fs.getNode("avg_reprojection_error").real()
        fs.release()
    assert images == [v.image for v in result.views]
    assert errors == pytest.approx([v.rms_px for v in result.views], rel=1e-12)
    assert avg == pytest.approx(result.rms_px, rel=1e-12)


def test_images_without_a_board_are_named_and_left_out(chess_files: Path, tmp_path: Path) -> None:
    blank = tmp_path / "blank.png"
    noise = tmp_path / "noise.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    rng = np.random.default_rng(1)
    cv2.imwrite(str(noise), rng.integers(0, 256, (480, 640), dtype=np.uint8))
    boards = sorted(chess_files.glob("view_*.png"))
    board = parse_board(CHESS)
    seen: list[int] = []
    result = calibrate_files(
        [blank, *boards, noise], board, progress=lambda done, total, image: seen.append(done)
    )
    assert result.without_board == (str(blank), str(noise))
    assert [v.image for v in result.views] == _views_of(boards)
    assert seen == list(range(1, len(boards) + 3))
    alone = calibrate_files(boards, board)
    assert alone.camera == result.camera
    _assert_accurate(result)


def test_too_few_views_is_a_named_refusal(chess_files: Path, tmp_path: Path) -> None:
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.zeros((480, 640), np.uint8))
    boards = sorted(chess_files.glob("view_*.png"))[:3]
    with pytest.raises(CalibrationError, match="found in 3 of 4 images") as info:
        calibrate_files([*boards, blank], parse_board(CHESS), min_views=5)
    assert "at least 5 views" in str(info.value)
    assert str(blank) in str(info.value)


def test_unreadable_and_mismatched_images_are_named(chess_files: Path, tmp_path: Path) -> None:
    board = parse_board(CHESS)
    first = sorted(chess_files.glob("view_*.png"))[0]
    fake = tmp_path / "fake.png"
    fake.write_text("not an image")
    with pytest.raises(InputError, match=r"fake\.png: cannot be read"):
        calibrate_files([first, fake], board, min_views=1)
    with pytest.raises(InputError, match=r"gone\.png: no such file"):
        calibrate_files([first, tmp_path / "gone.png"], board, min_views=1)
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((240, 320), np.uint8))
    with pytest.raises(CalibrationError, match=r"small\.png: 320x240 pixels"):
        calibrate_files([first, small], board, min_views=1)


# ---------------------------------------------------------------------- the command


def test_cli_calibrates_and_writes_the_yaml(
    chess_files: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 200, np.uint8))
    images = [str(p) for p in sorted(chess_files.glob("view_*.png"))] + [str(blank)]
    out = tmp_path / "calib" / "camera.yaml"
    code = main(["camera", "calibrate", *images, "--board", CHESS, "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0
    assert "no board" in text and "blank.png" in text
    assert "overall RMS" in text and "fx" in text
    cam = read_camera_yaml(out)
    assert abs(cam.fx / TRUE_CAMERA.fx - 1.0) <= 0.005
    assert abs(cam.cx - TRUE_CAMERA.cx) <= 2.0
    doc = yaml.safe_load(out.read_text())  # ROS: a .yaml name
    assert doc["distortion_model"] == "plumb_bob"
    assert doc["images_without_board"] == [str(blank)]
    assert max(doc["per_view_reprojection_errors"]) <= 0.3
    opencv = tmp_path / "camera.yml"
    argv = ["camera", "calibrate", *images[:10], "--board", CHESS, "--out", str(opencv)]
    assert main(argv) == 0
    assert opencv.read_text().startswith("%YAML")
    assert read_camera_yaml(opencv).width == 640


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--board", "chessboard:9x6:0"], "field SQUARE_M"),
        (["--board", CHESS, "--min-views", "30"], "at least 30 views"),
        (["--board", CHESS, "--format", "xml"], "--format must be ros or opencv"),
    ],
)
def test_cli_refusals_are_one_error_line(
    chess_files: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    extra: list[str],
    message: str,
) -> None:
    images = [str(p) for p in sorted(chess_files.glob("view_*.png"))]
    out = tmp_path / "camera.yaml"
    code = main(["camera", "calibrate", *images, "--out", str(out), *extra])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert message in lines[0]
    assert not out.exists()


def test_cli_names_an_unreadable_image(
    chess_files: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"\xff\xd8 truncated")
    first = str(sorted(chess_files.glob("view_*.png"))[0])
    out = tmp_path / "camera.yaml"
    argv = ["camera", "calibrate", first, str(broken), "--board", CHESS, "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: image ") and "broken.jpg" in err
    assert len(err.splitlines()) == 1
