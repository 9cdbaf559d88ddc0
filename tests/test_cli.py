"""The ``ilp`` command end to end: a short flight, its run folder, and clean errors."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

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


#: The installed ``ilp`` command (the console script beside this interpreter).
ILP = str(Path(sys.executable).with_name("ilp"))


def _ilp(*args: str) -> subprocess.CompletedProcess[str]:
    """Run the real entry point in a fresh process."""
    return subprocess.run([ILP, *args], capture_output=True, text=True, timeout=120, check=False)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["fly"], "Missing argument"),
        (["fly", DEFAULT], "Missing option '--out'"),
        (["frobnicate"], "No such command 'frobnicate'"),
        (["fly", DEFAULT, "--out", "x", "--frames", "-3"], "Invalid value for '--frames'"),
        (["fly", DEFAULT, "--out", "x", "--frames", "many"], "Invalid value for '--frames'"),
        (["--frobnicate"], "No such option: --frobnicate"),
        (["terrain", "features", "--no-such-flag"], "No such option"),
        (["science", "richness", "d.tif", "--bits", "40"], "Invalid value for '--bits'"),
        (["shell", "--port", "70000"], "Invalid value for '--port'"),
        ([], "Usage: ilp"),
        (["terrain"], "Usage: ilp terrain"),
    ],
)
def test_usage_errors_are_clicks_usage_and_exit_2(args: list[str], message: str) -> None:
    proc = _ilp(*args)
    assert proc.returncode == 2, (args, proc.stdout, proc.stderr)
    text = proc.stdout + proc.stderr
    assert "Usage: ilp" in text, text
    assert message in text, text
    assert "internal error:" not in text and "Traceback" not in text, text


#: Every command of ``ilp``, as its words after ``ilp``.
COMMANDS = [
    ["fly"],
    ["report"],
    ["scenario", "check"],
    ["terrain", "features"],
    ["terrain", "morphometry"],
    ["terrain", "locate"],
    ["store", "inspect"],
    ["store", "check"],
    ["compress"],
    ["passes"],
    ["shell"],
    ["science", "richness"],
    ["evaluate", "richness"],
    ["camera", "calibrate"],
    ["version"],
]


@pytest.mark.parametrize(
    "args", [[], ["scenario"], ["terrain"], ["store"], ["evaluate"], ["camera"], *COMMANDS]
)
def test_help_exits_0_on_every_command(args: list[str]) -> None:
    proc = _ilp(*args, "--help")
    assert proc.returncode == 0, (args, proc.stderr)
    assert proc.stdout.startswith("Usage: ilp"), proc.stdout
    assert proc.stderr == ""


def test_every_command_has_a_help_test() -> None:
    import typer.main

    from ilp.cli import app

    def paths(group: Any, prefix: tuple[str, ...]) -> set[tuple[str, ...]]:
        found: set[tuple[str, ...]] = set()
        for name, cmd in group.commands.items():
            if hasattr(cmd, "commands"):
                found |= paths(cmd, (*prefix, name))
            else:
                found.add((*prefix, name))
        return found

    assert paths(typer.main.get_command(app), ()) == {tuple(c) for c in COMMANDS}


def test_version_flag_prints_what_the_version_command_prints() -> None:
    from ilp import __version__

    flag, command = _ilp("--version"), _ilp("version")
    assert flag.returncode == command.returncode == 0
    assert flag.stdout == command.stdout == f"{__version__}\n"


def test_user_error_is_one_line_exit_2_not_internal() -> None:
    proc = _ilp("store", "check", "/nonexistent/store.sqlite")
    assert proc.returncode == 2
    assert proc.stderr.startswith("error:") and "internal error" not in proc.stderr
    assert "Traceback" not in proc.stderr


def test_minimal_products_keep_the_summary_trajectory_dems_and_report(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["fly", DEFAULT, "--out", str(out), "--frames", "3", "--products", "minimal", *SMALL]
    assert main(args) == 0
    kept = {"summary.json", "trajectory.csv", "dem.tif", "dem_sigma.tif", "dem_valid.tif"}
    assert {p.name for p in out.iterdir()} == kept | {"report.html"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["products_level"] == "minimal"
    assert all((out / path).exists() for path in summary["products"].values())
    assert set(summary["products"].values()) == kept - {"summary.json"}
    assert _ilp("fly", DEFAULT, "--out", str(out), "--products", "some").returncode == 2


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


PLAIN_LINES = [
    [],
    ["--size", "9"],
    ["--size=9", "--constrained", "--zscale", "-2", "--png", "x.png"],
    ["--slope-tolerance", ".5", "--curvature-tolerance", "2E-4", "--size", "+3"],
    ["--auto-fraction", "0.3", "--exponent", "1.5", "--false-alarm", "1."],
    ["--noise-sigma", "0.25", "--size", "007"],
]


@pytest.mark.parametrize("line", PLAIN_LINES)
def test_plain_terrain_features_lines_parse_as_typer_would(line: list[str]) -> None:
    # ``ilp terrain features`` parses a plain command line itself (typer's coercion imports
    # pydantic, 0.2 s of the command): the same values as typer's, defaults included.
    import inspect

    import typer.main

    from ilp.cli import app
    from ilp.cli.terrain import simple_call

    args = [str(ROUGH), "out.tif", *line]
    command = typer.main.get_command(app).commands["terrain"].commands["features"]
    typer_values = command.make_context("features", list(args)).params
    call = simple_call(["terrain", "features", *args])
    assert call is not None
    defaults = {k: p.default for k, p in inspect.signature(call.func).parameters.items()}
    assert {**defaults, **call.keywords} == typer_values


@pytest.mark.parametrize(
    "line",
    [
        ["--help"],
        ["--size", "5.0"],  # typer's int accepts it: left to typer
        ["--size", "9", "--size", "5"],
        ["--size"],
        ["--no-such-flag"],
        ["--constrained=1"],
        ["--slope-tolerance", "nan"],
        ["--png", ""],
        ["extra.tif"],
    ],
)
def test_other_terrain_features_lines_are_left_to_typer(line: list[str]) -> None:
    from ilp.cli.terrain import simple_call

    assert simple_call(["terrain", "features", str(ROUGH), "out.tif", *line]) is None
    assert simple_call(["terrain", "features", str(ROUGH)]) is None
    assert simple_call(["--debug", "terrain", "features", str(ROUGH), "out.tif"]) is None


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


# --------------------------------------------------------------------------------------------
# ilp terrain locate
# --------------------------------------------------------------------------------------------

#: The correction the command must find (flight-plane metres), about 3.1 and 2.3 MOLA cells.
LOCATE_SHIFT = (1234.5, -876.3)


@pytest.fixture(scope="module")
def locate_files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A MOLA-like reference (geographic) and a shifted, offset strip of the truth (plane)."""
    import numpy as np
    from rasterio.crs import CRS
    from rasterio.transform import Affine

    from ilp.dem import Dem, write_dem
    from ilp.mars import FlightFrame
    from ilp.scenario import ReferenceProductSpec, TerrainSpec
    from ilp.sim.reference import make_reference
    from ilp.sim.terrain import SyntheticTerrain

    folder = tmp_path_factory.mktemp("locate")
    frame = FlightFrame(32.0, 20.0)
    terrain = SyntheticTerrain(TerrainSpec(rms_slope_deg=5.0, tile_cells=256), 10.0, 1)
    spec = ReferenceProductSpec(pixels_per_degree=128.0, noise_m=3.0)
    ref = make_reference(terrain, frame, spec, (-9000, -9000, 9000, 9000), np.random.default_rng(1))
    w = terrain.window(-5500.0, -1500.0, 5500.0, 1500.0, level=1).heights
    z = w.array.astype(np.float32) + 55.0
    t = w.transform
    moved = Affine(t.a, 0, t.c - LOCATE_SHIFT[0], 0, t.e, t.f - LOCATE_SHIFT[1])
    crs = CRS.from_wkt(frame.crs.to_wkt())
    local = write_dem(folder / "local.tif", Dem(z, moved, crs, None))
    return local, write_dem(folder / "mola.tif", ref)


def test_terrain_locate_json(
    locate_files: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    local, ref = locate_files
    assert (
        main(["terrain", "locate", str(local), str(ref), "--search-radius", "5000", "--json"]) == 0
    )
    doc = json.loads(capsys.readouterr().out)
    assert doc["found"] is True and "reason" not in doc
    dx, dy = doc["shift_m"]
    cell = doc["cell_m"]
    assert math.hypot(dx - LOCATE_SHIFT[0], dy - LOCATE_SHIFT[1]) < 0.25 * cell
    assert 0.0 < doc["sigma_m"] < 0.25 * cell and 0.0 < doc["confidence"] <= 1.0
    # The strip's true centre is the plane's origin + (0, 0): lat/lon of the origin, and the
    # centre in the reference's (geographic) units is the same point.
    assert doc["lat_deg"] == pytest.approx(32.0, abs=0.002)
    assert doc["lon_deg"] == pytest.approx(20.0, abs=0.002)
    assert doc["center"] == pytest.approx([doc["lon_deg"], doc["lat_deg"]])


def test_terrain_locate_table_and_refusal(
    locate_files: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    local, ref = locate_files
    assert main(["terrain", "locate", str(local), str(ref), "--search-radius", "5000"]) == 0
    text = capsys.readouterr().out
    assert "shift to add" in text and "confidence" in text
    # Flat ground: a valid answer (exit 0), not found, with the reason.
    import numpy as np

    from ilp.dem import Dem, read_dem, write_dem

    dem = read_dem(local)
    flat = write_dem(tmp_path / "flat.tif", Dem(np.zeros(dem.shape, np.float32) - 1500.0,
                                                dem.transform, dem.crs, None))  # fmt: skip
    assert main(["terrain", "locate", str(flat), str(ref), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["found"] is False and "relief" in doc["reason"] and doc["shift_m"] is None


def test_terrain_locate_bad_inputs_are_clean_errors(
    locate_files: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    local, ref = locate_files
    text_file = tmp_path / "notes.txt"
    text_file.write_text("not a raster")
    cases = [
        ([str(tmp_path / "none.tif"), str(ref)], "no such file"),
        ([str(text_file), str(ref)], "not a raster"),
        ([str(local), str(ref), "--search-radius", "-5"], "--search-radius"),
    ]
    for args, message in cases:
        assert main(["terrain", "locate", *args]) == 2, args
        errtext = capsys.readouterr().err
        assert message in errtext and "Traceback" not in errtext
    # A reference somewhere else entirely: no overlap.
    from rasterio.transform import Affine

    from ilp.dem import Dem, read_dem, write_dem

    dem = read_dem(ref)
    t = dem.transform
    away = Affine(t.a, 0, t.c + 90.0, 0, t.e, t.f)
    far = write_dem(tmp_path / "far.tif", Dem(dem.array, away, dem.crs, dem.nodata))
    assert main(["terrain", "locate", str(local), str(far), "--search-radius", "5000"]) == 2
    errtext = capsys.readouterr().err
    assert "no overlap" in errtext and "Traceback" not in errtext


def test_science_richness_json_matches_the_library(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import numpy as np
    from PIL import Image

    from ilp.dem import read_dem
    from ilp.onboard.science.assess import LEVELS, RichnessModel, assess

    assert main(["science", "richness", str(ROUGH), "--level", "coarse", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    want = assess(0, read_dem(ROUGH), None, 12, RichnessModel.shipped(), ("coarse",))
    assert doc["levels"] == ["coarse"] and doc["system"] == want.system
    assert doc["richness"] == pytest.approx(want.richness)
    assert doc["features"] == pytest.approx(want.features, nan_ok=True)
    image = tmp_path / "frame.png"
    rng = np.random.default_rng(1)
    Image.fromarray(rng.integers(0, 4096, (256, 256)).astype(np.uint16)).save(image)
    assert main(["science", "richness", str(ROUGH), "--image", str(image), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["levels"] == list(LEVELS) and 0.0 <= doc["richness"] <= 1.0
    assert main(["science", "richness", str(ROUGH)]) == 0
    assert "richness" in capsys.readouterr().out


def test_science_richness_bad_input_is_one_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["science", "richness", str(ROUGH), "--level", "deep"]) != 0
    err = capsys.readouterr().err
    assert "--levelmustbecoarseorfull" in _flat(err) and "Traceback" not in err
    assert main(["science", "richness", str(tmp_path / "none.tif")]) != 0
    assert "nosuchfile" in _flat(capsys.readouterr().err)
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    assert main(["science", "richness", str(ROUGH), "--image", str(bad)]) != 0
    err = capsys.readouterr().err
    assert "cannotreadtheimage" in _flat(err) and "Traceback" not in err
