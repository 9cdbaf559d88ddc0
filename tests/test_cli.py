"""The ``ilp`` command end to end: a short flight, its run folder, and clean errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ilp.cli import main

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = str(ROOT / "scenarios" / "mars-default.yaml")
SMALL = ["--set", "camera.width=256", "--set", "camera.height=256"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    code = main(["fly", DEFAULT, "--out", str(out), "--frames", "3", *SMALL])
    assert code == 0
    return out


def test_fly_writes_the_run_folder(run_dir: Path) -> None:
    for name in ("summary.json", "trajectory.csv", "report.html", "footprints.json"):
        assert (run_dir / name).is_file(), name
    assert sorted(p.name for p in (run_dir / "frames").glob("frame_*.png")) == [
        "frame_00000.png",
        "frame_00001.png",
        "frame_00002.png",
    ]
    assert (run_dir / "frames" / "camera.yaml").is_file()
    assert (run_dir / "reference" / "mola.tif").is_file()
    assert (run_dir / "reference" / "hrsc.tif").is_file()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["schema"] == "ilp.run-summary"
    assert summary["frames"] == 3
    assert summary["estimate"]["frames_localised"] + summary["estimate"]["frames_lost"] == 3


def test_report_is_self_contained(run_dir: Path) -> None:
    page = (run_dir / "report.html").read_text()
    assert "<img" in page and "data:image/png;base64," in page
    # Nothing to fetch: no external scripts, styles or images.
    assert "http://" not in page and "https://" not in page
    assert main(["report", str(run_dir)]) == 0


def test_bad_scenario_field_is_one_clear_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["fly", DEFAULT, "--out", str(tmp_path), "--set", "wind.speed_mps=-4"])
    assert code == 2
    errtext = capsys.readouterr().err
    assert "mars-default.yaml" in errtext
    assert "wind.speed_mps" in errtext
    assert "greater than or equal to 0" in errtext
    assert "Traceback" not in errtext


def test_missing_files_are_clean_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fly", str(tmp_path / "none.yaml"), "--out", str(tmp_path)]) == 2
    assert main(["report", str(tmp_path)]) == 2
    errtext = capsys.readouterr().err
    assert "no such file" in errtext
    assert "Traceback" not in errtext


def test_scenario_check(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenario", "check", DEFAULT, "--set", "seed=9"]) == 0
    text = capsys.readouterr().out
    assert "seed: 9" in text
    assert "pixels_per_degree: 128.0" in text


def test_usage_error_is_not_a_traceback(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fly"]) != 0
    assert "Traceback" not in capsys.readouterr().err


def test_run_folder_that_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "run"
    target.write_text("not a folder")
    assert main(["fly", DEFAULT, "--out", str(target), "--frames", "1", *SMALL]) == 2
    errtext = capsys.readouterr().err
    assert "is a file, not a folder" in errtext
    assert target.read_text() == "not a folder"


# ------------------------------------------------------------------------------------------
# ilp terrain
# ------------------------------------------------------------------------------------------

ROUGH = ROOT / "tests" / "data" / "grass" / "rough.tif"


def _flat(text: str) -> str:
    """Text without whitespace: rich wraps long messages anywhere, even inside a word."""
    return "".join(text.split())


def test_terrain_features_writes_classes_and_png(tmp_path: Path) -> None:
    import numpy as np
    import rasterio
    from PIL import Image

    from ilp.dem import read_dem
    from ilp.morphometry import feature_rgb, features

    out, png = tmp_path / "f.tif", tmp_path / "f.png"
    args = ["terrain", "features", str(ROUGH), str(out), "--size", "5", "--exponent", "1"]
    assert main([*args, "--png", str(png)]) == 0
    with rasterio.open(out) as dst, rasterio.open(ROUGH) as src:
        classes = dst.read(1)
        assert dst.dtypes[0] == "uint8" and dst.nodata == 0
        assert dst.transform == src.transform and dst.crs == src.crs
        assert dst.shape == src.shape
    expected = features(read_dem(ROUGH), size=5, exponent=1.0).classes
    assert np.array_equal(classes, expected)
    assert np.array_equal(np.asarray(Image.open(png).convert("RGB")), feature_rgb(expected))


def test_terrain_features_auto_fraction_and_noise(tmp_path: Path) -> None:
    import numpy as np
    import rasterio

    out = tmp_path / "f.tif"
    assert main(["terrain", "features", str(ROUGH), str(out), "--auto-fraction", "0.25"]) == 0
    with rasterio.open(out) as dst:
        classes = dst.read(1)
    share = np.count_nonzero(classes > 1) / np.count_nonzero(classes)
    assert share == pytest.approx(0.25, abs=1e-3)
    assert main(["terrain", "features", str(ROUGH), str(out), "--noise-sigma", "0.3"]) == 0


def test_terrain_morphometry_writes_the_variable(tmp_path: Path) -> None:
    import numpy as np
    import rasterio

    from ilp.dem import read_dem
    from ilp.morphometry import morphometry

    out = tmp_path / "slope.tif"
    args = ["terrain", "morphometry", str(ROUGH), str(out), "--variable", "slope"]
    assert main([*args, "--size", "7", "--zscale", "2"]) == 0
    with rasterio.open(out) as dst:
        got = dst.read(1)
        assert dst.dtypes[0] == "float32"
    expected = morphometry(read_dem(ROUGH), "slope", 7, zscale=2.0).astype(np.float32)
    assert np.array_equal(got, expected, equal_nan=True)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--size", "4"], "size must be an odd integer in [3, 499], got 4"),
        (["--size", "1"], "got 1"),
        (["--slope-tolerance", "-1"], "slope_tolerance must be finite and >= 0, got -1.0"),
        (["--curvature-tolerance", "-0.1"], "curvature_tolerance must be finite and >= 0"),
        (["--exponent", "7"], "exponent must be in [0, 4], got 7.0"),
        (["--auto-fraction", "1.5"], "auto_fraction must be in (0, 1), got 1.5"),
    ],
)
def test_terrain_bad_options_are_one_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    code = main(["terrain", "features", str(ROUGH), str(tmp_path / "f.tif"), *extra])
    assert code == 2
    errtext = capsys.readouterr().err
    assert _flat(message) in _flat(errtext)
    assert "Traceback" not in errtext
    assert not (tmp_path / "f.tif").exists()


def test_terrain_bad_files_are_one_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = tmp_path / "notes.tif"
    text.write_text("not a raster")
    out = str(tmp_path / "o.tif")
    assert main(["terrain", "features", str(tmp_path / "none.tif"), out]) == 2
    assert main(["terrain", "morphometry", str(text), out, "--variable", "slope"]) == 2
    assert main(["terrain", "morphometry", str(ROUGH), out, "--variable", "curv"]) == 2
    errtext = _flat(capsys.readouterr().err)
    assert _flat("none.tif: no such file") in errtext
    assert _flat("notes.tif: not a raster GDAL can read") in errtext
    assert _flat("variable must be one of") in errtext and _flat("got 'curv'") in errtext
    assert "Traceback" not in errtext
