"""Scenario files: the shipped ones load, every bad field gets its named error."""

from __future__ import annotations

from pathlib import Path
from typing import get_args

import pytest
import yaml

from ilp.errors import ScenarioError
from ilp.scenario import Scenario, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "scenarios").glob("*.yaml"))

MINIMAL = {
    "name": "t",
    "location": {"lat_deg": 32.0, "lon_deg": 20.0},
    "start_time": "2027-03-01T12:00:00Z",
    "frames": 3,
}


def test_shipped_scenarios_load() -> None:
    names = {p.stem for p in SHIPPED}
    assert {"mars-default", "lab-ptb"} <= names
    for path in SHIPPED:
        sc = load_scenario(path)
        assert isinstance(sc, Scenario)
        assert sc.name == path.stem


def test_default_scenario_matches_the_mission() -> None:
    sc = load_scenario(ROOT / "scenarios" / "mars-default.yaml")
    assert sc.location.lat_deg == pytest.approx(32.0, abs=1.0)
    assert sc.location.lon_deg == pytest.approx(20.0, abs=1.0)
    assert sc.balloon.float_height_m == pytest.approx(2000.0, rel=0.1)
    assert sc.wind.speed_mps == pytest.approx(10.0, rel=0.1)
    assert (sc.camera.width, sc.camera.height, sc.camera.fov_deg) == (1024, 1024, 70.0)
    assert sc.camera.overlap == 0.7
    lab = load_scenario(ROOT / "scenarios" / "lab-ptb.yaml")
    assert lab.environment == "lab"
    assert lab.balloon.float_height_m == 2.5
    assert lab.wind.model == "none"
    assert lab.thrusters.enabled
    assert max(abs(v) for v in lab.thrusters.velocity_mps) <= 0.02


def test_overrides_apply_before_validation() -> None:
    sc = parse_scenario(MINIMAL, overrides=["wind.speed_mps=12.5", "terrain.craters.enabled=false"])
    assert sc.wind.speed_mps == 12.5
    assert sc.terrain.craters.enabled is False


def test_reference_fields_lay_over_defaults() -> None:
    sc = parse_scenario(MINIMAL, overrides=["reference.mola.noise_m=1.5"])
    assert sc.reference.mola.pixels_per_degree == 128.0
    assert sc.reference.mola.noise_m == 1.5
    sc = parse_scenario(MINIMAL, overrides=["reference.mola.resolution_m=400"])
    assert sc.reference.mola.pixels_per_degree is None


@pytest.mark.parametrize(
    ("override", "field", "words"),
    [
        ("location.lat_deg=95", "location.lat_deg", "less than or equal to 89"),
        ("camera.width=-3", "camera.width", "greater than or equal to 16"),
        ("camera.overlap=1.2", "camera.overlap", "less than 0.95"),
        ("wind.sped=3", "wind.sped", "unknown field"),
        ("camera.photometry=hapke", "camera.photometry", "'lambert' or 'lunar_lambert'"),
        ("terrain.source=file", "terrain", "needs a path"),
        ("frames=0", "frames", "greater than or equal to 1"),
        ("start_time=2027-03-01T12:00:00", "start_time", "time zone"),
        ("environment=venus", "environment", "'mars' or 'lab'"),
        ("duration_s=100", "(top level)", "exactly one of 'frames' or 'duration_s'"),
    ],
)
def test_bad_field_is_named(override: str, field: str, words: str) -> None:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(MINIMAL, source="my.yaml", overrides=[override])
    text = str(info.value)
    assert text.startswith("my.yaml: invalid scenario")
    assert any(f == field and words in m for f, m in info.value.problems), text


def test_missing_required_field() -> None:
    data = dict(MINIMAL)
    del data["location"]
    with pytest.raises(ScenarioError, match="location: required field is missing"):
        parse_scenario(data, source="x.yaml")


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match=r"bad\.yaml: invalid scenario") as info:
        load_scenario(bad)
    assert "not valid YAML" in str(info.value)
    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(ScenarioError, match="expected a mapping"):
        load_scenario(listy)


def test_bad_overrides() -> None:
    with pytest.raises(ScenarioError, match="expected key=value"):
        parse_scenario(MINIMAL, overrides=["wind.speed_mps"])
    with pytest.raises(ScenarioError, match="name is a value, not a section"):
        parse_scenario(MINIMAL, overrides=["name.x=1"])


def test_relative_paths_resolve_against_the_file(tmp_path: Path) -> None:
    data = dict(MINIMAL, terrain={"source": "file", "path": "dems/x.tif"})
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    sc = load_scenario(path)
    assert sc.terrain.path == tmp_path / "dems" / "x.tif"


def test_with_frames_replaces_duration() -> None:
    sc = parse_scenario({**{k: v for k, v in MINIMAL.items() if k != "frames"}, "duration_s": 60})
    assert sc.with_frames(4).frames == 4
    assert sc.with_frames(4).duration_s is None


def test_every_field_is_documented() -> None:
    """docs/scenarios.md names every field of every section."""
    from pydantic import BaseModel

    doc = (ROOT / "docs" / "scenarios.md").read_text()

    def walk(model: type[BaseModel]) -> None:
        for name, info in model.model_fields.items():
            assert f"`{name}`" in doc, f"{model.__name__}.{name} is not in docs/scenarios.md"
            ann = info.annotation
            for inner in (ann, *get_args(ann)):
                if isinstance(inner, type) and issubclass(inner, BaseModel):
                    walk(inner)

    walk(Scenario)
