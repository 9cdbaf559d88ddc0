"""``ilp evaluate richness``: a real 6-frame flight flown by ``ilp fly`` from a scenario file,
ranked by the command, and the command's JSON against ``rank_flight`` run here."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from scipy.stats import kendalltau, spearmanr

from ilp.cli import main
from ilp.scenario import load_scenario
from ilp.sim.calibrate import rank_flight

ROOT = Path(__file__).resolve().parents[1]
RANKING = "truth/richness_ranking.json"


def write_scenario(path: Path, frames: int) -> Path:
    """The default scenario at 256² pixels for ``frames`` frames, written as the shell writes
    a flight's scenario (the validated model as YAML)."""
    sc = load_scenario(
        ROOT / "scenarios" / "mars-default.yaml", ["camera.width=256", "camera.height=256"]
    ).with_frames(frames)
    data = sc.model_dump(mode="json", exclude_none=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(scenario file, run folder) of a 6-frame flight, ``ilp fly`` run on the file."""
    root = tmp_path_factory.mktemp("evaluate")
    scenario = write_scenario(root / "scenario.yaml", 6)
    run = root / "run"
    assert main(["fly", str(scenario), "--out", str(run), "--no-report"]) == 0
    return scenario, run


@pytest.fixture(scope="module")
def ranked(flight: tuple[Path, Path]) -> tuple[dict[str, Any], str]:
    """The command's document, and what it printed."""
    _, run = flight
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["evaluate", "richness", str(run)])
    assert code == 0
    return json.loads((run / RANKING).read_text()), out.getvalue()


def test_the_ranking_is_rank_flights(
    flight: tuple[Path, Path], ranked: tuple[dict[str, Any], str]
) -> None:
    scenario, run = flight
    doc, printed = ranked
    want = rank_flight(run)
    assert doc["schema"] == "ilp.richness_ranking" and doc["schema_version"] == 1
    assert doc["run"] == "run"
    assert doc["frames"] == want.frames.size == len(doc["pairs"])
    science = json.loads((run / "science.json").read_text())
    assert doc["frames_rated"] == sum(1 for f in science["frames"] if f["richness"] is not None)
    assert [p["frame"] for p in doc["pairs"]] == want.frames.tolist()
    rich = np.array([p["richness"] for p in doc["pairs"]])
    truth = np.array([p["truth"] for p in doc["pairs"]])
    np.testing.assert_array_equal(rich, want.richness)
    np.testing.assert_array_equal(truth, want.truth)
    # The on-board richness is science.json's own, frame by frame.
    by_frame = {f["frame"]: f["richness"] for f in science["frames"]}
    assert [by_frame[p["frame"]] for p in doc["pairs"]] == rich.tolist()
    assert doc["spearman_rho"] == pytest.approx(want.rho)
    assert doc["spearman_rho"] == pytest.approx(spearmanr(rich, truth).statistic)
    assert doc["kendall_tau"] == pytest.approx(kendalltau(rich, truth).statistic)
    summary = json.loads((run / "summary.json").read_text())
    assert doc["scenario"] == {
        "file": str(scenario.resolve()),
        "sha256": summary["scenario"]["sha256"],
        "file_sha256": _sha256(scenario),
        "overrides": [],
    }
    assert doc["science_sha256"] == _sha256(run / "science.json")
    assert 0 < doc["elapsed_s"] < 300
    # One line: the figures and where they went; no temporary file left beside it.
    lines = printed.strip().splitlines()
    assert len(lines) == 1, printed
    assert f"Spearman ρ {doc['spearman_rho']:.3f}" in lines[0]
    assert f"Kendall τ {doc['kendall_tau']:.3f}" in lines[0]
    assert sorted(p.name for p in (run / "truth").iterdir() if "ranking" in p.name) == [
        "richness_ranking.json"
    ]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _copy(run: Path, dest: Path) -> Path:
    shutil.copytree(run, dest, ignore=shutil.ignore_patterns("richness_ranking.json"))
    return dest


def _set_scenario_file(run: Path, file: str | None) -> None:
    path = run / "summary.json"
    summary = json.loads(path.read_text())
    summary["scenario"]["file"] = file
    path.write_text(json.dumps(summary))


def _refused(run: Path, capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert main(["evaluate", "richness", str(run)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    assert not (run / RANKING).exists()
    return lines[0]


def test_a_missing_scenario_file_is_refused(
    flight: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _copy(flight[1], tmp_path / "run")
    _set_scenario_file(run, str(tmp_path / "gone.yaml"))
    line = _refused(run, capsys)
    assert "the scenario file" in line and "gone.yaml" in line and "is not found" in line
    _set_scenario_file(run, None)
    assert "names no scenario file" in _refused(run, capsys)


def test_a_changed_scenario_file_is_refused(
    flight: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario, run = flight
    run = _copy(run, tmp_path / "run")
    changed = tmp_path / "changed.yaml"
    data = yaml.safe_load(scenario.read_text())
    data["terrain"]["rms_slope_deg"] += 1.0  # another terrain under the same seed
    changed.write_text(yaml.safe_dump(data, sort_keys=False))
    _set_scenario_file(run, str(changed))
    line = _refused(run, capsys)
    assert "is not the scenario the run flew" in line and "another terrain" in line


def test_a_run_without_science_is_refused(
    flight: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _copy(flight[1], tmp_path / "run")
    (run / "science.json").unlink()
    assert "science.json: no such file" in _refused(run, capsys)
    assert "not a run folder" in _refused(tmp_path / "none", capsys)


def test_the_flights_overrides_are_given_as_it_flew(
    flight: tuple[Path, Path],
    ranked: tuple[dict[str, Any], str],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    # The same flight as `ilp fly scenarios/mars-default.yaml --frames 6 --set camera...`
    # would record it: the shipped file, the camera overrides not in it.
    run = _copy(flight[1], tmp_path / "run")
    shipped = ROOT / "scenarios" / "mars-default.yaml"
    _set_scenario_file(run, str(shipped))
    line = _refused(run, capsys)
    assert "is not the scenario the run flew" in line and "--set" in line
    small = ["--set", "camera.width=256", "--set", "camera.height=256"]
    assert main(["evaluate", "richness", str(run), *small]) == 0
    doc = json.loads((run / RANKING).read_text())
    assert doc["scenario"]["file"] == str(shipped) and doc["scenario"]["overrides"] == [
        "camera.width=256",
        "camera.height=256",
    ]
    assert doc["pairs"] == ranked[0]["pairs"]
    assert doc["spearman_rho"] == ranked[0]["spearman_rho"]
