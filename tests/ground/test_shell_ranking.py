"""The evaluation's ranking of richness against the truth in the shell, over httpx against the
application: ``POST /evaluation/ranking`` runs the real ``ilp evaluate richness`` process on a
6-frame flight flown from a scenario file, ``GET /evaluation`` then gives its figures; a
second request while one runs, runs that cannot be ranked, a stale ranking and the token."""

from __future__ import annotations

import asyncio
import json
import shutil
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from scipy.stats import kendalltau, spearmanr

from ilp.ground.shell import create_app
from ilp.ground.shell.products import RANKING_FILE, RankingError, compute_ranking

pytestmark = pytest.mark.anyio


def _set_scenario_file(run: Path, file: str | None) -> None:
    path = run / "summary.json"
    summary = json.loads(path.read_text())
    summary["scenario"]["file"] = file
    path.write_text(json.dumps(summary))


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, scenario_run: Path, flown_run: Path) -> Path:
    """``r`` and ``busy`` (flown from a scenario file), ``a`` (flown from Python: no scenario
    file), ``noscience`` (no science.json) and ``gone`` (its scenario file deleted)."""
    root = tmp_path_factory.mktemp("ranking") / "runs"
    root.mkdir()
    for name in ("r", "busy", "noscience", "gone"):
        shutil.copytree(scenario_run, root / name)
    shutil.copytree(flown_run, root / "a")
    (root / "noscience" / "science.json").unlink()
    _set_scenario_file(root / "gone", str(root / "deleted-scenario.yaml"))
    return root


@pytest.fixture(scope="module")
def app(runs: Path, token: str) -> FastAPI:
    return create_app(runs, token, None)


def _error(response: httpx.Response, status: int) -> str:
    assert response.status_code == status, (response.status_code, response.text)
    body = response.json()
    assert list(body) == ["error"] and body["error"], body
    assert "Traceback" not in body["error"]
    return str(body["error"])


async def test_post_computes_it_and_get_then_has_it(
    client: httpx.AsyncClient, auth: dict[str, str], runs: Path
) -> None:
    before = (await client.get("/api/runs/r/evaluation", headers=auth)).json()
    ranking = before["richness_ranking"]
    assert ranking["available"] is False and ranking["computable"] is True
    assert ranking["compute"] == "POST /api/runs/{id}/evaluation/ranking"
    assert RANKING_FILE in ranking["reason"] and "it can be computed" in ranking["reason"]

    started = time.perf_counter()
    response = await client.post("/api/runs/r/evaluation/ranking", headers=auth)
    took = time.perf_counter() - started
    assert response.status_code == 200, response.text
    posted = response.json()
    assert posted["run"] == "r" and "latency" in posted
    got = posted["richness_ranking"]
    assert got["available"] is True and got["source"] == RANKING_FILE

    # The figures are the file's, and the file's pairs are science.json's richness.
    doc = json.loads((runs / "r" / RANKING_FILE).read_text())
    assert got["spearman_rho"] == doc["spearman_rho"] and got["kendall_tau"] == doc["kendall_tau"]
    assert got["pairs"] == doc["pairs"] and got["frames"] == doc["frames"] == 6
    science = json.loads((runs / "r" / "science.json").read_text())
    rated = {f["frame"]: f["richness"] for f in science["frames"]}
    rich = np.array([p["richness"] for p in got["pairs"]])
    truth = np.array([p["truth"] for p in got["pairs"]])
    assert rich.tolist() == [rated[p["frame"]] for p in got["pairs"]]
    assert got["spearman_rho"] == pytest.approx(spearmanr(rich, truth).statistic)
    assert got["kendall_tau"] == pytest.approx(kendalltau(rich, truth).statistic)
    summary = json.loads((runs / "r" / "summary.json").read_text())
    assert got["scenario"]["sha256"] == summary["scenario"]["sha256"]
    assert got["scenario"]["file"] == summary["scenario"]["file"]
    assert 0 < got["elapsed_s"] < took

    after = (await client.get("/api/runs/r/evaluation", headers=auth)).json()
    assert after["richness_ranking"] == got


async def test_a_second_post_while_one_runs_is_409(
    client: httpx.AsyncClient, auth: dict[str, str]
) -> None:
    first = asyncio.create_task(client.post("/api/runs/busy/evaluation/ranking", headers=auth))
    await asyncio.sleep(1.0)  # the process takes seconds: its imports alone take two
    assert not first.done()
    message = _error(await client.post("/api/runs/busy/evaluation/ranking", headers=auth), 409)
    assert "being computed" in message
    done = await first
    assert done.status_code == 200, done.text
    assert done.json()["richness_ranking"]["available"] is True
    # Once it is over, the run may be ranked again.
    again = await client.post("/api/runs/busy/evaluation/ranking", headers=auth)
    assert again.status_code == 200, again.text


@pytest.mark.parametrize(
    ("run", "status", "says"),
    [
        ("noscience", 404, "has no science.json"),
        ("a", 422, "not flown from a scenario file"),
        ("gone", 422, "deleted-scenario.yaml' is not found"),
        ("nothere", 404, "no run 'nothere'"),
    ],
)
async def test_runs_that_cannot_be_ranked_are_refused(
    client: httpx.AsyncClient, auth: dict[str, str], runs: Path, run: str, status: int, says: str
) -> None:
    message = _error(await client.post(f"/api/runs/{run}/evaluation/ranking", headers=auth), status)
    assert says in message, message
    if (runs / run).is_dir():
        assert not (runs / run / RANKING_FILE).exists()
        body = (await client.get(f"/api/runs/{run}/evaluation", headers=auth)).json()
        ranking = body["richness_ranking"]
        assert ranking["available"] is False
        # What the GET says beforehand: those two cannot be computed at all, "gone" can try.
        assert ranking["computable"] is (run == "gone")


async def test_without_the_token_is_401(client: httpx.AsyncClient, runs: Path) -> None:
    response = await client.post("/api/runs/r/evaluation/ranking")
    assert response.status_code == 401
    assert (await client.get("/api/runs/r/evaluation")).status_code == 401


async def test_a_ranking_older_than_science_json_is_not_given(
    client: httpx.AsyncClient, auth: dict[str, str], runs: Path, scenario_run: Path
) -> None:
    if not (runs / "r" / RANKING_FILE).is_file():
        assert (await client.post("/api/runs/r/evaluation/ranking", headers=auth)).is_success
    stale = runs / "stale"
    shutil.copytree(runs / "r", stale)
    science = stale / "science.json"
    science.write_text(json.dumps(json.loads(science.read_text()), indent=4))
    ranking = (await client.get("/api/runs/stale/evaluation", headers=auth)).json()[
        "richness_ranking"
    ]
    assert ranking["available"] is False and ranking["computable"] is True
    assert "older science.json" in ranking["reason"]


async def test_compute_ranking_failures_are_their_last_line(runs: Path, tmp_path: Path) -> None:
    # Exit status 2 (the CLI's user error): 422 with its error line.
    with pytest.raises(RankingError) as refused:
        await compute_ranking(tmp_path / "none")
    assert refused.value.status == 422 and "not a run folder" in str(refused.value)
    # Longer than its time: killed, 500.
    with pytest.raises(RankingError) as slow:
        await compute_ranking(runs / "r", timeout_s=0.2)
    assert slow.value.status == 500 and "took longer than 0.2 s" in str(slow.value)
    # A process that dies with a traceback: 500 with its last line only.
    script = tmp_path / "crash.py"
    script.write_text("raise RuntimeError('boom')\n")
    with pytest.raises(RankingError) as crashed:
        await compute_ranking(runs / "r", python=_python_running(script))
    message = str(crashed.value)
    assert crashed.value.status == 500 and "RuntimeError: boom" in message
    assert "Traceback" not in message and "File " not in message


def _python_running(script: Path) -> str:
    """An executable that runs ``script`` whatever its arguments (``-m ilp.cli ...``)."""
    wrapper = script.with_suffix(".sh")
    wrapper.write_text(f'#!/bin/sh\nexec "{sys.executable}" "{script}"\n')
    wrapper.chmod(0o755)
    return str(wrapper)
