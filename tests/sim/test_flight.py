"""A short simulated flight: reproducible bytes, the overlap rule, footprints and altimeter."""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import platform
from pathlib import Path

import numpy as np
import pytest

from ilp.camera import read_camera_yaml
from ilp.scenario import Scenario, load_scenario
from ilp.sim.flight import TRAJECTORY_COLUMNS, fly

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["camera.width=256", "camera.height=256"]


def _scenario(name: str, *overrides: str) -> Scenario:
    return load_scenario(ROOT / "scenarios" / f"{name}.yaml", [*SMALL, *overrides])


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def _rows(run: Path) -> list[dict[str, str]]:
    return _csv(run / "trajectory.csv")


@pytest.fixture(scope="module")
def mars_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mars")
    fly(_scenario("mars-default").with_frames(6), out, products="full")
    return out


#: The fixture's flight as recorded before issue 23 moved the code (rewritten, deliberately,
#: with ``ILP_WRITE_GOLDEN=1`` when a change is meant to change what a flight gives).
GOLDEN = ROOT / "tests" / "data" / "golden" / "mars_default_6_frames.json"


def _cpu() -> list[str]:
    """The SIMD features NumPy dispatches on here: its maths differ in the last bit between
    them (e.g. AVX-512's exp and log), and the flight's bytes with it."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return [platform.machine(), *(f for f in __cpu_dispatch__ if __cpu_features__.get(f))]


def _record_without_times(run: Path) -> str:
    """SHA-256 of the flight record's messages without the step times measured on board."""
    from ilp.record import read_record

    docs = []
    for message in read_record(run / "flight.mcap"):
        doc = message.model_dump(mode="json")
        if doc["kind"] == "time_budget":
            for key in ("onboard_s", "timings_s", "overran"):
                doc.pop(key)
        if doc["kind"] == "richness":
            doc.pop("timings_s")
        docs.append(doc)
    return hashlib.sha256(json.dumps(docs, sort_keys=True).encode()).hexdigest()


def _fingerprint(run: Path) -> dict[str, object]:
    """SHA-256 of every file a flight writes, and the three records that carry measured times
    or random session numbers without them."""
    summary = json.loads((run / "summary.json").read_text())
    for key in ("created_utc", "timings_s"):
        summary.pop(key)
    summary["science"].pop("onboard_fraction_of_cycle_max")
    state = json.loads((run / "ground" / "state.json").read_text())
    state.pop("recent_sessions")
    science = json.dumps(_science_without_times(run), sort_keys=True).encode()
    normalised = {
        "summary.json": summary,
        "science.json": hashlib.sha256(science).hexdigest(),
        "ground/state.json": state,
        "flight.mcap": _record_without_times(run),
    }
    files = {
        str(p.relative_to(run)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(run.rglob("*"))
        if p.is_file()
        and str(p.relative_to(run)) not in {*normalised, "report.html", "flight.mcap"}
    }
    return {"cpu": _cpu(), "files": files, "records": normalised}


def test_same_seed_same_bytes_as_recorded(mars_run: Path) -> None:
    got = _fingerprint(mars_run)
    if os.environ.get("ILP_WRITE_GOLDEN") == "1":
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        GOLDEN.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
    want = json.loads(GOLDEN.read_text())
    if want["cpu"] != got["cpu"]:
        pytest.skip(f"recorded on {want['cpu']}, this CPU dispatches {got['cpu']}")
    assert sorted(got["files"]) == sorted(want["files"])
    changed = [name for name, digest in want["files"].items() if got["files"][name] != digest]
    assert not changed, f"{len(changed)} files changed, e.g. {changed[:5]}"
    # Round-tripped through JSON as the recording was, so the comparison is exact.
    records = json.loads(json.dumps(got["records"]))
    for name, record in want["records"].items():
        assert records[name] == record, name


def test_full_products_add_each_pairs_tiles(mars_run: Path) -> None:
    import rasterio

    summary = json.loads((mars_run / "summary.json").read_text())
    assert summary["products_level"] == "full" and summary["products"]["pairs"] == "pairs/"
    pairs = _csv(mars_run / "dem_pairs.csv")
    built = [p for p in pairs if not p["skipped"]]
    assert built
    dem_crs = rasterio.open(mars_run / "dem.tif").crs
    for p in built:
        stem = mars_run / "pairs" / f"pair_{int(p['reference_frame']):05d}_{int(p['frame']):05d}"
        with rasterio.open(f"{stem}_dem.tif") as src:
            heights = src.read(1)
            assert src.crs == dem_crs
        assert np.isfinite(heights).any()
        assert rasterio.open(f"{stem}_ortho.tif").shape == heights.shape


def _science_without_times(run: Path) -> list[dict[str, object]]:
    frames = json.loads((run / "science.json").read_text())["frames"]
    return [{k: v for k, v in f.items() if k != "timings_s"} for f in frames]


def test_same_seed_same_bytes_whatever_the_scheduling(mars_run: Path, tmp_path: Path) -> None:
    # The fixture flew with the simulator on its own thread; this run takes turns on one.
    fly(_scenario("mars-default").with_frames(6), tmp_path, concurrent=False)
    names = [
        "trajectory.csv",
        "footprints.json",
        "dem_pairs.csv",
        "dem.tif",
        "dem_sigma.tif",
        "dem_valid.tif",
        "ortho.tif",
        "truth/dem_error.tif",
        "truth/overview_dem.tif",
        "reference/mola.tif",
        "reference/hrsc.tif",
        *(str(p.relative_to(mars_run)) for p in sorted((mars_run / "frames").rglob("*.png"))),
        *(str(p.relative_to(mars_run)) for p in sorted((mars_run / "ground").glob("*.data"))),
    ]
    assert len(names) > 11 + 6 * 4 + 6  # the frames, their pyramids, what the ground got
    for name in names:
        assert (mars_run / name).read_bytes() == (tmp_path / name).read_bytes(), name
    assert _science_without_times(mars_run) == _science_without_times(tmp_path)
    assert _record_without_times(mars_run) == _record_without_times(tmp_path)


def test_the_flight_publishes_what_it_records(tmp_path: Path) -> None:
    from ilp.record import FlightRecord, read_record

    class Collect:
        def __init__(self) -> None:
            self.messages: list[object] = []

        def publish(self, message: object) -> None:
            self.messages.append(message)

    live = Collect()
    fly(_scenario("mars-default").with_frames(3), tmp_path, publish=live)
    recorded = list(read_record(tmp_path / "flight.mcap"))
    assert recorded == live.messages
    kinds = [m.kind for m in recorded]
    for kind in ("frame_acquired", "pose_relative", "time_budget", "truth_pose", "pass_end"):
        assert kind in kinds
    assert kinds.count("frame_acquired") == kinds.count("truth_pose") == 3
    # Each sender numbers its own messages: the gondola's run 0, 1, 2, ... in order.
    truth = [m.seq for m in recorded if m.kind == "truth_pose"]
    received = [m.seq for m in recorded if m.kind == "product_received"]
    gondola = [m.seq for m in recorded if m.kind not in ("truth_pose", "product_received")]
    assert truth == [0, 1, 2] and gondola == list(range(len(gondola)))
    assert received == list(range(len(received)))
    with FlightRecord(tmp_path / "flight.mcap") as record:
        topics = record.channels()
    assert topics["/camera/thumbnail"].schema_name == "foxglove.CompressedImage"
    assert topics["/truth/track"].schema_name == "foxglove.PosesInFrame"


def test_other_seed_other_world(mars_run: Path, tmp_path: Path) -> None:
    fly(_scenario("mars-default", "seed=77").with_frames(1), tmp_path)
    a = (mars_run / "frames" / "frame_00000.png").read_bytes()
    assert a != (tmp_path / "frames" / "frame_00000.png").read_bytes()


def test_trajectory_columns_and_estimates(mars_run: Path) -> None:
    rows = _rows(mars_run)
    assert list(rows[0].keys()) == TRAJECTORY_COLUMNS
    assert len(rows) == 6
    assert rows[0]["nav_method"] == "start"
    for row in rows:
        est = [c for c in TRAJECTORY_COLUMNS if c.startswith("est_")]
        # An estimate is all there or all empty (a lost frame), never partly filled.
        filled = {row[c] != "" for c in est}
        assert len(filled) == 1
        assert (row["nav_method"] == "lost") == (filled == {False})
        assert float(row["true_height_agl_m"]) == pytest.approx(2000.0, rel=0.25)
    summary = json.loads((mars_run / "summary.json").read_text())
    assert summary["estimate"]["available"]
    assert summary["estimate"]["frames_localised"] == sum(r["est_x_m"] != "" for r in rows)


def test_cycle_time_follows_the_overlap_rule(mars_run: Path) -> None:
    cam = read_camera_yaml(mars_run / "frames" / "camera.yaml")
    rows = _rows(mars_run)
    height = 2000.0
    for row in rows:
        if row["altimeter_range_m"]:
            height = float(row["altimeter_range_m"])
        fov = math.radians(cam.fov_deg[1])
        expected = 0.3 * 2.0 * height * math.tan(fov / 2.0) / 10.0
        assert float(row["cycle_s"]) == pytest.approx(expected, rel=1e-6)
    times = [float(r["t_s"]) for r in rows]
    assert np.allclose(np.diff(times), [float(r["cycle_s"]) for r in rows[:-1]], atol=1e-6)


def test_footprints_and_overlap(mars_run: Path) -> None:
    summary = json.loads((mars_run / "summary.json").read_text())
    overlap = summary["coverage"]["forward_overlap"]
    # The trigger assumes the nominal 10 m/s; turbulence moves the real speed by about 10 %.
    assert overlap["mean"] == pytest.approx(0.70, abs=0.06)
    cam = read_camera_yaml(mars_run / "frames" / "camera.yaml")
    prints = json.loads((mars_run / "footprints.json").read_text())["footprints"]
    rows = _rows(mars_run)
    for fp, row in zip(prints, rows, strict=True):
        poly = np.asarray(fp["polygon_xy_m"])
        x, y = poly[:, 0], poly[:, 1]
        area = 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))
        along, across = cam.footprint_m(float(row["true_height_agl_m"]))
        # Relief and distortion move the border: the area stays within 15 % of flat ground.
        assert area == pytest.approx(along * across, rel=0.15)


def test_altimeter_against_truth(mars_run: Path) -> None:
    rows = _rows(mars_run)
    got = [
        (float(r["altimeter_range_m"]), float(r["true_range_m"]))
        for r in rows
        if r["altimeter_range_m"]
    ]
    assert got
    err = np.array([a - b for a, b in got])
    assert np.all(np.abs(err) < 5 * math.hypot(0.1, 1e-4 * 2000.0))
    for row in rows:
        # Near nadir, the range along the axis is close to the height above the ground.
        assert float(row["true_range_m"]) == pytest.approx(float(row["true_height_agl_m"]), rel=0.1)


def test_lab_flight(tmp_path: Path) -> None:
    result = fly(_scenario("lab-ptb").with_frames(3), tmp_path)
    s = result.summary
    assert s["truth"]["height_agl_m"]["mean"] == pytest.approx(2.5, rel=0.15)
    assert s["truth"]["mean_ground_speed_mps"] == pytest.approx(0.02, rel=0.2)
    assert s["cycle_s"]["mean"] == pytest.approx(0.42 * 2.5 / 0.02, rel=0.15)


@pytest.mark.parametrize("name", ["mars-cratered-plain", "mars-smooth-plain"])
def test_the_plains_are_flown_and_localised(name: str, tmp_path: Path) -> None:
    # The two other terrains of the absolute-fix campaign: every frame localised (the smooth
    # plain needs the flat-ground branch of the relative orientation) and a small drift. At
    # the full 1024 px: the smooth plain's texture is too faint at the small camera's 5.5 m.
    result = fly(load_scenario(ROOT / "scenarios" / f"{name}.yaml").with_frames(5), tmp_path)
    rows = _rows(tmp_path)
    assert all(r["nav_method"] != "lost" for r in rows)
    true = np.array([[float(r["true_x_m"]), float(r["true_y_m"])] for r in rows])
    est = np.array([[float(r["est_x_m"]), float(r["est_y_m"])] for r in rows])
    travelled = float(np.linalg.norm(true[-1] - true[0]))
    assert travelled > 3000.0
    assert np.max(np.linalg.norm(est - true, axis=1)) < 0.01 * travelled
    assert result.summary["truth"]["height_agl_m"]["mean"] == pytest.approx(2000.0, rel=0.05)


def test_real_dem_file_replaces_the_synthetic_truth(mars_run: Path, tmp_path: Path) -> None:
    """A GeoTIFF in an IAU 2015 CRS (here the previous run's truth overview) as the truth."""
    dem_file = mars_run / "truth" / "overview_dem.tif"
    sc = _scenario(
        "mars-default",
        "terrain.source=file",
        f"terrain.path={dem_file}",
        "reference.mola.margin_m=5000",
    ).with_frames(2)
    result = fly(sc, tmp_path)
    assert result.summary["terrain"]["source"] == "file"
    rows = _rows(tmp_path)
    truth = _rows(mars_run)
    # Same place, same file heights: the ground under the first frame agrees to metres.
    ground = float(truth[0]["true_ground_m"])
    assert float(rows[0]["true_ground_m"]) == pytest.approx(ground, abs=15)


def test_attitude_quaternions_are_nadir_rotations(mars_run: Path) -> None:
    for row in _rows(mars_run):
        w, x, y, z = (float(row[k]) for k in ("true_qw", "true_qx", "true_qy", "true_qz"))
        assert math.isclose(w * w + x * x + y * y + z * z, 1.0, rel_tol=1e-9)
        # Third column of the rotation matrix: the optical axis in world axes.
        axis = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
        off_nadir = math.degrees(math.acos(-axis[2]))
        assert off_nadir < 1.5  # 0.2° RMS jitter about two axes


def test_dem_mosaic_products_against_the_truth(mars_run: Path) -> None:
    import rasterio

    summary = json.loads((mars_run / "summary.json").read_text())
    dem = summary["dem"]
    assert dem["available"] and dem["pairs"] == 5 and dem["pairs_skipped"] == 0
    # Every pair waited for the adjustment, the flight's last two too (built at its end).
    with (mars_run / "dem_pairs.csv").open() as f:
        pairs = list(csv.DictReader(f))
    assert [int(p["frame"]) for p in pairs] == [1, 2, 3, 4, 5]
    assert {p["geometry"] for p in pairs} == {"adjusted"}
    # Each pair's DEM, once its navigation shift is removed, is within 2 × GSD of the truth.
    assert dem["pair_rmse_coregistered_m"]["max"] <= 2.0 * dem["gsd_m"]
    assert dem["footprint_measured_fraction"]["median"] >= 0.9
    for key in ("dem", "dem_sigma", "dem_valid", "ortho", "dem_error", "dem_pairs"):
        assert (mars_run / summary["products"][key]).is_file(), key
    with rasterio.open(mars_run / "dem.tif") as src:
        heights = src.read(1)
        assert src.crs is not None and src.res == pytest.approx((dem["cell_m"],) * 2)
    with rasterio.open(mars_run / "dem_valid.tif") as src:
        valid = src.read(1)
    with rasterio.open(mars_run / "truth" / "dem_error.tif") as src:
        error = src.read(1)
    assert set(np.unique(valid)) <= {0, 1, 2}
    assert np.array_equal(np.isfinite(heights), valid > 0)
    assert np.array_equal(np.isfinite(error), valid > 0)
    assert float(np.sqrt(np.nanmean(error**2))) == pytest.approx(dem["mosaic"]["rmse_m"], 1e-4)
    stages = summary["timings_s"]
    assert all(stages[k] > 0 for k in ("pyramid_s", "stereo_s", "grid_s", "mosaic_s"))


def test_image_pyramid_of_every_frame(mars_run: Path) -> None:
    import cv2

    for level, side in ((1, 128), (2, 64), (3, 32)):
        images = sorted((mars_run / "frames" / f"l{level}").glob("frame_*.png"))
        assert len(images) == 6
        image = cv2.imread(str(images[0]), cv2.IMREAD_UNCHANGED)
        assert image.shape == (side, side) and image.dtype == np.uint16


def test_blanked_frame_is_recorded_and_the_flight_recovers(tmp_path: Path) -> None:
    sc = _scenario("mars-default", "faults=[{frame: 3, kind: blank}]").with_frames(8)
    result = fly(sc, tmp_path)
    rows = _rows(tmp_path)
    assert [r["fault"] for r in rows] == ["", "", "", "blank", "", "", "", ""]
    assert rows[3]["nav_method"] == "lost" and rows[3]["est_x_m"] == ""
    # The run goes on: every later frame is localised again (motion model, then the chain).
    assert all(r["est_x_m"] != "" for r in rows[4:])
    assert rows[-1]["nav_method"] == "resection"
    est = result.summary["estimate"]
    assert est["frames_lost"] == 1 and est["frames_localised"] == 7
    travelled = result.summary["truth"]["distance_m"]
    last = rows[-1]
    err = math.hypot(
        float(last["est_x_m"]) - float(last["true_x_m"]),
        float(last["est_y_m"]) - float(last["true_y_m"]),
    )
    assert err <= 0.05 * travelled, (err, travelled)
    # The lost frame is out of the DEM; the chain's pairs either side of it are in.
    assert result.summary["dem"]["pairs"] >= 4


def test_absolute_fixes_on_board_are_fused(tmp_path: Path) -> None:
    # 20 frames (about 16 km): one fix of the mosaic's first 12 km on the MOLA-like product
    # uploaded before the flight, fused with the relative chain.
    result = fly(_scenario("mars-default").with_frames(20), tmp_path)
    fused = result.summary["estimate"]["fused"]
    assert fused["available"] and fused["fixes_attempted"] == 1, fused
    assert fused["fixes_accepted"] == 1, fused["refusals"]
    assert fused["fix_error_m"]["max"] <= 0.25 * 463.0
    # A fix this early is about as good as the chain; the fused track stays close to both.
    relative = result.summary["estimate"]["horizontal_error_m"]["max"]
    assert fused["horizontal_error_m"]["max"] <= max(2.0 * relative, 0.25 * 463.0)
    rows = _rows(tmp_path)
    fix_rows = [r for r in rows if r["fix_frame"]]
    assert len(fix_rows) == 1 and int(fix_rows[0]["fix_frame"]) < int(fix_rows[0]["frame"])
    assert all(r["fused_x_m"] for r in rows)
    # The window runs from the first frame to the last one whose pair is in the mosaic.
    got = fix_rows[0]
    assert int(got["fix_first_frame"]) == 0
    assert int(got["fix_last_frame"]) == int(got["frame"]) - 2  # dem_lag
    assert 0.8 * 12_000.0 <= float(got["fix_window_m"]) <= 12_000.0
    # The search is centred on the fusion's prediction (fused minus real-time position of the
    # fix frame, the fusion's drift so far: zero before the first fix) over the least radius.
    assert float(got["fix_search_radius_m"]) == 3000.0
    assert abs(float(got["fix_search_dx_m"])) < 1.0 and abs(float(got["fix_search_dy_m"])) < 1.0
    # The fused covariance holds the match's and the in-window drift's (0.2 % of it).
    drift = (0.002 * float(got["fix_window_m"])) ** 2
    assert float(got["fix_cov_xx_m2"]) >= drift and float(got["fix_cov_yy_m2"]) >= drift
    # The fix's height: the frame's altitude corrected within 3 of its σ ...
    truth = rows[int(got["fix_frame"])]
    sigma_z = float(got["fix_sigma_z_m"])
    assert 5.0 <= sigma_z <= 20.0
    assert abs(float(got["fix_alt_m"]) - float(truth["true_alt_m"])) <= 3.0 * sigma_z
    assert fused["fixes_with_height"] == 1
    # ... which the fusion takes: after the fix the fused altitude is nearer the truth than
    # the relative chain's (which keeps drifting).
    after = rows[int(got["frame"]) :]
    fused_dz = [abs(float(r["fused_alt_m"]) - float(r["true_alt_m"])) for r in after]
    chain_dz = [abs(float(r["est_alt_m"]) - float(r["true_alt_m"])) for r in after]
    assert np.mean(fused_dz) < np.mean(chain_dz) - 3.0, (fused_dz, chain_dz)
    rel = fused["relative_only"]
    assert rel["altitude_error_m"]["final"] == pytest.approx(chain_dz[-1], abs=1e-3)
    assert fused["altitude_error_m"]["final"] == pytest.approx(fused_dz[-1], abs=1e-3)
    assert rel["horizontal_error_m"] == result.summary["estimate"]["horizontal_error_m"]
    # The product the flight used on board is the one written with the run.
    assert (tmp_path / "reference" / "mola.tif").is_file()


def test_a_fix_the_reference_cannot_give_is_refused_and_the_flight_goes_on(
    tmp_path: Path,
) -> None:
    from rasterio.crs import CRS
    from rasterio.transform import Affine

    from ilp.dem import Dem, write_dem
    from ilp.mars import GEOGRAPHIC_CRS

    # An uploaded product of the wrong region (the flight is at 32° N, 20° E).
    heights = np.random.default_rng(0).normal(0.0, 50.0, (128, 128)).astype(np.float32)
    wrong = Dem(
        heights,
        Affine(1 / 128, 0.0, 100.0, 0.0, -1 / 128, 1.0),
        CRS.from_user_input(GEOGRAPHIC_CRS),
        None,
    )
    path = write_dem(tmp_path / "elsewhere.tif", wrong)
    sc = _scenario(
        "mars-default", "reference.mola.source=file", f"reference.mola.path={path}"
    ).with_frames(18)
    result = fly(sc, tmp_path / "run")
    fused = result.summary["estimate"]["fused"]
    assert fused["fixes_attempted"] == 1 and fused["fixes_accepted"] == 0
    assert fused["refusals"] and fused["refusals"][0]
    # Nothing was fused in: the fused track is the relative chain's.
    assert fused["horizontal_error_m"]["max"] == pytest.approx(
        result.summary["estimate"]["horizontal_error_m"]["max"], abs=0.5
    )


def test_every_frame_is_rated_and_the_record_agrees(mars_run: Path) -> None:
    doc = json.loads((mars_run / "science.json").read_text())
    summary = json.loads((mars_run / "summary.json").read_text())["science"]
    rated = {r["frame"]: r for r in doc["frames"]}
    assert sorted(rated) == list(range(6))
    rows = _rows(mars_run)
    for row in rows:
        rec = rated[int(row["frame"])]
        assert rec["richness"] is not None and 0.0 <= rec["richness"] <= 1.0
        assert float(row["richness"]) == pytest.approx(rec["richness"])
        assert row["science_levels"] == "+".join(rec["levels"]) and rec["levels"][0] == "coarse"
        # The tile is complete once the pair starting at the frame is in: dem_lag + 1 later.
        if row["science_step"]:
            assert int(row["science_step"]) >= int(row["frame"]) + 3
    assert summary["frames_rated"] == 6 and summary["steps_overran"] == 0
    assert [s["frame"] for s in doc["steps"]] == list(range(6))


def test_a_slow_flight_computer_never_overruns_a_cycle(tmp_path: Path) -> None:
    """Processor factor 20: each step's time on board stays within its cycle."""
    fly(_scenario("mars-default", "processor.slowdown=20").with_frames(10), tmp_path)
    doc = json.loads((tmp_path / "science.json").read_text())
    summary = json.loads((tmp_path / "summary.json").read_text())["science"]
    assert summary["processor_slowdown"] == 20.0 and summary["steps_overran"] == 0
    assert all(s["onboard_s"] <= s["cycle_s"] for s in doc["steps"])
    assert summary["frames_rated"] == 10 and sum(summary["levels_in_flight"].values()) >= 4
    # A frame waits until no pair still to come covers it: about six cycles here.
    waited = [f["step"] - f["frame"] for f in doc["frames"] if f["step"] >= 0]
    assert waited and min(waited) >= 4


def test_the_report_shows_the_science(mars_run: Path, tmp_path: Path) -> None:
    import re
    import shutil

    from ilp.errors import InputError
    from ilp.ground.report import write_report

    page = write_report(mars_run).read_text()
    section = page[page.index("<h2>Science richness</h2>") :]
    section = section[: section.index("<h2>", 5)]
    assert "6 frames rated" in section and "0 cycles overran" in section
    figures = re.findall(r'<img alt="([^"]+)"', section)
    assert figures == [
        "richness along the track and the cycle&#x27;s time used",
        "highest- and lowest-rated frames with their segmentations",
    ]
    broken = tmp_path / "run"
    shutil.copytree(mars_run, broken, ignore=shutil.ignore_patterns("frames", "store*"))
    (broken / "science.json").write_text("{", encoding="utf-8")
    with pytest.raises(InputError, match=r"science\.json: not valid JSON"):
        write_report(broken)
