"""The truth science score and the richness calibration against it."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from affine import Affine

from ilp.dem import Dem
from ilp.errors import InputError
from ilp.onboard.science.features import COARSE_FEATURES
from ilp.onboard.science.fuzzy import load_system
from ilp.scenario import (
    ChannelSpec,
    CraterSpec,
    DuneSpec,
    RidgeSpec,
    TerrainSpec,
)
from ilp.sim.calibrate import (
    FULL_INPUTS,
    Samples,
    calibrate,
    frame_samples,
    initial_rule_base,
    main,
    rank_flight,
    richness,
    rounded,
    shipped_richness,
    spearman,
    write_system,
)
from ilp.sim.craters import Craters
from ilp.sim.features import Channel, Features
from ilp.sim.science import polygon_area_m2, truth_science
from ilp.sim.terrain import SyntheticTerrain, TerrainWindow
from ilp.sim.world import World

RunWriter = Callable[..., tuple[Path, World]]

REPO = Path(__file__).resolve().parents[2]
SMOOTH = REPO / "scenarios" / "mars-smooth-plain.yaml"
DATA = REPO / "tests" / "data" / "science"
SQUARE = np.array([[-1000.0, -1000.0], [1000.0, -1000.0], [1000.0, 1000.0], [-1000.0, 1000.0]])


@dataclass
class FlatTerrain:
    """A flat truth with a given crater and feature catalogue (the score's inputs, controlled)."""

    craters: Craters
    features: Features = field(default_factory=Features)
    resolution_m: float = 2.0

    def window(
        self, x_min: float, y_min: float, x_max: float, y_max: float, level: int = 0
    ) -> TerrainWindow:
        s = self.resolution_m * 2**level
        i0, i1 = math.floor(x_min / s), math.ceil(x_max / s)
        j0, j1 = math.floor(y_min / s), math.ceil(y_max / s)
        h = np.zeros((j1 - j0, i1 - i0), np.float32)
        return TerrainWindow(Dem(h, Affine(s, 0, i0 * s, 0, -s, j1 * s)), h.copy(), level)

    def height_at(self, x: object, y: object) -> np.ndarray:
        return np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape)

    def mean_height(self, x: object, y: object, radius_m: float) -> float:
        return 0.0

    def crater_catalog(
        self, bounds: tuple[float, float, float, float], min_diameter_m: float | None = None
    ) -> Craters:
        c = self.craters
        keep = (c.x_m >= bounds[0]) & (c.x_m < bounds[2]) & (c.y_m >= bounds[1])
        keep &= (c.y_m < bounds[3]) & (c.diameter_m >= (min_diameter_m or 0.0))
        return Craters(
            c.x_m[keep], c.y_m[keep], c.diameter_m[keep], c.depth_m[keep],
            c.rim_height_m[keep], c.fresh[keep], c.central_peak_m[keep],
        )  # fmt: skip

    def feature_catalog(self, bounds: tuple[float, float, float, float]) -> Features:
        return self.features


def _craters(d: list[float], fresh: list[bool], peak: list[float] | None = None) -> Craters:
    n = len(d)
    xs = np.linspace(-600.0, 600.0, n) if n else np.zeros(0)
    dd = np.asarray(d, dtype=np.float64)
    return Craters(
        xs, np.zeros(n), dd, 0.2 * dd, 0.04 * dd, np.asarray(fresh, dtype=bool),
        np.asarray(peak if peak is not None else [0.0] * n, dtype=np.float64),
    )  # fmt: skip


# ------------------------------------------------------------------------------------------
# The truth score
# ------------------------------------------------------------------------------------------


def test_more_and_bigger_fresh_craters_score_higher() -> None:
    def score(c: Craters) -> float:
        return truth_science(FlatTerrain(c), SQUARE, resolution_m=5.0).score

    none = score(_craters([], []))
    one_small = score(_craters([60.0], [True]))
    three_small = score(_craters([60.0, 60.0, 60.0], [True] * 3))
    one_big = score(_craters([400.0], [True]))
    one_big_degraded = score(_craters([400.0], [False]))
    one_big_peak = score(_craters([400.0], [True], [30.0]))
    assert none < one_small < three_small < one_big
    assert one_big_degraded < one_big < one_big_peak
    # Craters below four DEM cells are not resolvable and do not count.
    assert score(_craters([15.0, 15.0], [True, True])) == none


def test_channel_inside_counts_and_outside_does_not() -> None:
    line = np.column_stack([np.linspace(-3000.0, 3000.0, 61), np.zeros(61)])
    inside = Features(channels=[Channel(line, 50.0, 10.0, "U")])
    outside = Features(channels=[Channel(line + np.array([0.0, 5000.0]), 50.0, 10.0, "U")])
    flat = _craters([], [])
    a = truth_science(FlatTerrain(flat, inside), SQUARE, resolution_m=5.0)
    b = truth_science(FlatTerrain(flat, outside), SQUARE, resolution_m=5.0)
    assert a.channel_length_m == pytest.approx(2000.0, abs=10.0)  # the square's width
    assert b.channel_length_m == 0.0
    assert a.score > b.score
    assert a.linear == pytest.approx(1.0 - math.exp(-1.0), abs=0.01)  # one crossing


def test_flat_smooth_terrain_scores_low_and_the_score_is_bounded() -> None:
    flat = truth_science(FlatTerrain(_craters([], [])), SQUARE, resolution_m=5.0)
    assert flat.score == 0.0 and flat.relief_m == 0.0
    many = _craters([900.0] * 20, [True] * 20, [50.0] * 20)
    full = truth_science(FlatTerrain(many), SQUARE, resolution_m=5.0)
    assert 0.0 <= full.score <= 1.0 and full.craters > 0.99


def _terrain(**kw: object) -> SyntheticTerrain:
    base: dict[str, object] = {
        "tile_cells": 128,
        "cache_mib": 32.0,
        "rms_slope_deg": 0.3,
        "channels": ChannelSpec(enabled=False),
        "ridges": RidgeSpec(enabled=False),
        "dunes": DuneSpec(enabled=False),
    }
    base.update(kw)
    return SyntheticTerrain(TerrainSpec(**base), 2.0, seed=3)  # type: ignore[arg-type]


def test_synthetic_cratered_ground_beats_smooth_and_is_deterministic() -> None:
    smooth = _terrain(craters=CraterSpec(enabled=False))
    cratered = _terrain(rms_slope_deg=3.0, craters=CraterSpec(age_gyr=3.7, saturation_fraction=0.1))
    a = truth_science(smooth, SQUARE, resolution_m=8.0)
    b = truth_science(cratered, SQUARE, resolution_m=8.0)
    assert a.score < 0.2 < b.score
    assert b.n_craters > 10 and b.relief_m > a.relief_m
    again = truth_science(
        _terrain(rms_slope_deg=3.0, craters=CraterSpec(age_gyr=3.7, saturation_fraction=0.1)),
        SQUARE,
        resolution_m=8.0,
    )
    assert again == b


def test_relief_matches_an_independent_percentile_of_the_truth() -> None:
    t = _terrain(rms_slope_deg=4.0, craters=CraterSpec(enabled=False))
    poly = SQUARE * 0.5
    got = truth_science(t, poly, resolution_m=8.0)
    # Independent: heights at random points of the square through height_at.
    rng = np.random.default_rng(0)
    pts = rng.uniform(-500.0, 500.0, (20000, 2))
    z = t.height_at(pts[:, 0], pts[:, 1])
    ref = float(np.percentile(z, 98) - np.percentile(z, 2))
    assert got.relief_m == pytest.approx(ref, rel=0.05)
    assert polygon_area_m2(poly) == pytest.approx(1.0e6)


def test_bad_polygon_is_refused() -> None:
    t = FlatTerrain(_craters([], []))
    with pytest.raises(InputError, match="shape"):
        truth_science(t, [[0.0, 0.0], [1.0, 1.0]], resolution_m=5.0)
    with pytest.raises(InputError, match="resolution_m"):
        truth_science(t, SQUARE, resolution_m=0.0)


# ------------------------------------------------------------------------------------------
# Calibration
# ------------------------------------------------------------------------------------------


def _synthetic(n: int, seed: int) -> Samples:
    """Features jointly as on the flights (more spread of slopes with more relief), a monotone
    truth."""
    rng = np.random.default_rng(seed)
    relief_log = rng.uniform(0.5, 2.7, n)
    spread = np.clip(2.0 * relief_log**1.5 * rng.lognormal(0.0, 0.2, n), 0.2, 20.0)
    contrast = rng.uniform(1.3, 4.0, n)
    # Mostly the slope contrast, which the hand rule base barely reads: the fit must find it.
    truth = 0.7 * (1 - 1 / contrast) + 0.3 * (1 - np.exp(-(10**relief_log) / 100.0))
    wide = spread * rng.uniform(0.3, 0.6, n)
    feats = {"relief_log": relief_log, "slope_std_deg": spread, "slope_contrast": contrast,
             "slope_std_wide_deg": wide}  # fmt: skip
    return Samples(feats, truth, ["synthetic"] * n, np.arange(n))


def test_calibration_recovers_a_known_monotone_relation() -> None:
    res = calibrate(_synthetic(200, 1), _synthetic(150, 2), initial_rule_base(),
                    max_evaluations=15)  # fmt: skip
    assert res.rho_fitted_test > 0.97
    assert res.rho_fitted_test > res.rho_initial_test + 0.05
    assert res.n_train == 200 and res.n_test == 150


@pytest.mark.parametrize("name", ["richness-coarse", "richness-full"])
def test_shipped_richness_loads_and_ranks_held_out_frames(name: str) -> None:
    system = shipped_richness(name)
    path = REPO / "src" / "ilp" / "data" / "science" / f"{name}.yaml"
    assert system == load_system(path)
    assert set(system.names) <= set(COARSE_FEATURES if name.endswith("coarse") else FULL_INPUTS)
    # Features and truth of the held-out flights, as the calibration measured them.
    data = json.loads((DATA / f"{name}-held-out.json").read_text(encoding="utf-8"))
    feats = {n: np.asarray(data["features"][n]) for n in system.names}
    y = system(feats)
    assert np.all((y > -0.15) & (y < 1.15))  # first order: a small overshoot, clipped by users
    rich = richness(system, feats)
    assert np.all((rich >= 0.0) & (rich <= 1.0))
    assert spearman(rich, np.asarray(data["truth"])) == pytest.approx(data["rho_fitted"], abs=1e-3)
    # The header states the same figure.
    assert f"fitted {data['rho_fitted']:.3f}" in path.read_text(encoding="utf-8")


# ------------------------------------------------------------------------------------------
# Run folders
# ------------------------------------------------------------------------------------------


def test_frame_samples_reads_the_dem_under_each_footprint(
    tmp_path: Path, write_run: RunWriter
) -> None:
    run, world = write_run(tmp_path)
    s = frame_samples(run)
    assert len(s) == 2 and s.skipped == {"not_localised": 0, "dem_sparse": 0, "features_nan": 0}
    assert set(s.features) == set(COARSE_FEATURES)
    fps = json.loads((run / "footprints.json").read_text())["footprints"]
    for k, f in enumerate(fps):
        ref = truth_science(world.terrain, f["polygon_xy_m"], resolution_m=5.47)
        assert s.truth[k] == pytest.approx(ref.score, abs=0.02)
        # The tile's relief is the truth's over the same footprint (two code paths).
        assert s.features["relief_m"][k] == pytest.approx(ref.relief_m, rel=0.1)


def test_frame_samples_follows_the_navigation_error(tmp_path: Path, write_run: RunWriter) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    base, _ = write_run(tmp_path / "a")
    moved, _ = write_run(tmp_path / "b", shift_m=(120.0, -80.0))
    a, b = frame_samples(base), frame_samples(moved)
    for n in ("relief_m", "slope_mean_deg", "roughness_m"):
        np.testing.assert_allclose(a.features[n], b.features[n], rtol=0.02)
    np.testing.assert_allclose(a.truth, b.truth)


@pytest.mark.parametrize(
    ("victim", "content", "message"),
    [
        ("summary.json", None, "summary.json"),
        ("summary.json", "{not json", "summary.json: not JSON"),
        ("footprints.json", '{"footprints": [{"frame": 0}]}', "footprints.json: footprint 0"),
        ("trajectory.csv", "frame,true_x_m\n0,1\n", "trajectory.csv, line 2"),
        ("dem.tif", None, "dem.tif"),
    ],
)
def test_bad_run_folder_names_the_file(
    tmp_path: Path, write_run: RunWriter, victim: str, content: str | None, message: str
) -> None:
    run, _ = write_run(tmp_path)
    if content is None:
        (run / victim).unlink()
    else:
        (run / victim).write_text(content, encoding="utf-8")
    with pytest.raises(InputError, match=message.replace(".", r"\.")):
        frame_samples(run)


def test_main_reports_bad_input_without_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["--train", str(tmp_path / "none"), "--test", str(tmp_path), "--out",
                 str(tmp_path / "x.yaml")])  # fmt: skip
    assert code == 2
    assert "not a run folder" in capsys.readouterr().err


def test_written_system_reads_back_the_same(tmp_path: Path) -> None:
    s = _synthetic(50, 4)
    system = initial_rule_base()
    system.fit_consequents(s.features, s.truth)
    system = rounded(system)
    path = write_system(tmp_path / "r.yaml", system, "made by a test\nline two")
    text = path.read_text(encoding="utf-8")
    assert text.startswith("# made by a test\n# line two\n")
    back = load_system(path)
    np.testing.assert_allclose(back(s.features), system(s.features), rtol=1e-12)


def test_a_flight_is_ranked_on_its_own_richness(tmp_path: Path, write_run: RunWriter) -> None:
    run, _ = write_run(tmp_path)
    with pytest.raises(InputError, match=r"science\.json"):
        rank_flight(run)
    frames = [{"frame": 0, "richness": 0.2}, {"frame": 1, "richness": 0.7}]
    frames.append({"frame": 2, "richness": None})  # not rated on board: left out
    (run / "science.json").write_text(json.dumps({"frames": frames}), encoding="utf-8")
    ranked = rank_flight(run)
    truth = frame_samples(run)
    assert ranked.frames.tolist() == [0, 1] and ranked.richness.tolist() == [0.2, 0.7]
    np.testing.assert_allclose(ranked.truth, truth.truth)
    assert math.isnan(ranked.rho)  # two frames: no rank correlation
    (run / "science.json").write_text("{", encoding="utf-8")
    with pytest.raises(InputError, match="not an ILP science record"):
        rank_flight(run)
