"""Benchmark: the accuracy of ``ilp.calibration`` on synthetic boards of a known camera.

Issue 18's targets: RMS reprojection error <= 0.3 px, fx and fy within 0.5 %, the principal
point within 2 px. Run::

    .venv/bin/python benchmarks/bench_calibration.py [--seeds 10] [--views 14]

For each seed and board (a 9x6 chessboard of 30 mm squares; an 8x6 ChArUco board of 30 mm
squares and 22 mm DICT_4X4_50 markers) ``--views`` images are rendered by
``benchmarks/_boards.py`` (640 x 480, fx 530, fy 527.5, k1 -0.21, tilts up to 40°, the board
spanning 30-80 % of the frame, blur σ 0.7 px, noise σ 2 DN), the board found in each and the
camera calibrated. Printed per board: how many views were used, the RMS, the focal length
errors, the principal point's error and the largest distortion mapping error inside the image
(the calibrated against the true polynomial, in pixels): median and worst over the seeds.
"""

from __future__ import annotations

import argparse

import numpy as np

from _boards import TRUE_CAMERA, render_views
from ilp.calibration import calibrate, detect_board, parse_board
from ilp.camera import CameraModel

BOARDS = ("chessboard:9x6:0.03", "charuco:8x6:0.03:0.022:DICT_4X4_50")


def _distortion_error_px(cam: CameraModel) -> float:
    grid = np.stack(np.meshgrid(np.linspace(-0.55, 0.55, 23), np.linspace(-0.4, 0.4, 17)), -1)
    xy = grid.reshape(-1, 2)
    shift = cam.distort_normalised(xy) - TRUE_CAMERA.distort_normalised(xy)
    return float(np.abs(shift).max()) * TRUE_CAMERA.fx


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--views", type=int, default=14)
    args = parser.parse_args()
    for spec in BOARDS:
        board = parse_board(spec)
        rows = []
        for seed in range(1, args.seeds + 1):
            views = render_views(board, args.views, seed=seed)
            found = [(str(i), detect_board(v.image, board)) for i, v in enumerate(views)]
            result = calibrate(found, (TRUE_CAMERA.width, TRUE_CAMERA.height), board, min_views=6)
            cam = result.camera
            rows.append(
                (
                    len(result.views),
                    result.rms_px,
                    100.0 * abs(cam.fx / TRUE_CAMERA.fx - 1.0),
                    100.0 * abs(cam.fy / TRUE_CAMERA.fy - 1.0),
                    float(np.hypot(cam.cx - TRUE_CAMERA.cx, cam.cy - TRUE_CAMERA.cy)),
                    _distortion_error_px(cam),
                )
            )
        table = np.array(rows)
        print(f"{spec}: {args.seeds} seeds x {args.views} views")
        names = ("views used", "RMS px", "|fx| err %", "|fy| err %", "pp err px", "dist err px")
        for j, name in enumerate(names):
            col = table[:, j]
            worst = col.min() if j == 0 else col.max()
            print(f"  {name:<12} median {np.median(col):8.3f}   worst {worst:8.3f}")


if __name__ == "__main__":
    main()
