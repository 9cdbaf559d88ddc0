"""Fixtures of the shell's tests: a real short flight's run folder, flown once, a runs folder
around a copy of it, a flight flown from a scenario file (its truth can be rebuilt), and
Debian's chromium for the browser tests."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import httpx
import pytest
import yaml
from fastapi import FastAPI
from playwright.sync_api import Browser, sync_playwright
from shell_process import CHROMIUM

from ilp.ground.shell import create_app
from ilp.scenario import load_scenario
from ilp.sim.flight import fly

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def flown_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4-frame flight of the default scenario at 256² pixels: its whole run folder."""
    scenario = load_scenario(
        ROOT / "scenarios" / "mars-default.yaml", ["camera.width=256", "camera.height=256"]
    ).with_frames(4)
    out = tmp_path_factory.mktemp("flight") / "a"
    fly(scenario, out)
    return out


@pytest.fixture(scope="session")
def scenario_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 6-frame flight of the default scenario at 256² pixels flown as the shell flies one:
    the validated scenario written as YAML, then ``python -m ilp.cli fly FILE --out RUN`` in a
    process of its own, so its ``summary.json`` names the (absolute) scenario file and the
    truth can be rebuilt from it (``flown_run`` names none)."""
    root = tmp_path_factory.mktemp("scenario-flight")
    scenario = load_scenario(
        ROOT / "scenarios" / "mars-default.yaml", ["camera.width=256", "camera.height=256"]
    ).with_frames(6)
    path = root / "scenario.yaml"
    data = scenario.model_dump(mode="json", exclude_none=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    out = root / "r"
    argv = [sys.executable, "-m", "ilp.cli", "fly", str(path), "--out", str(out), "--no-report"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out


def make_runs_dir(root: Path, flown_run: Path) -> Path:
    """A runs folder: ``a`` (the flight), ``b`` (a newer summary only: no record), a folder
    without a summary and a file, which are no runs."""
    runs = root / "runs"
    runs.mkdir()
    shutil.copytree(flown_run, runs / "a")
    summary = json.loads((flown_run / "summary.json").read_text())
    summary["created_utc"] = "2099-01-01T00:00:00Z"
    summary["scenario"]["name"] = "newer"
    (runs / "b").mkdir()
    (runs / "b" / "summary.json").write_text(json.dumps(summary))
    (runs / "nosummary").mkdir()
    (runs / "nosummary" / "trajectory.csv").write_text("frame\n0\n")
    (runs / "notes.txt").write_text("not a run")
    return runs


@pytest.fixture(scope="module")
def runs_dir(tmp_path_factory: pytest.TempPathFactory, flown_run: Path) -> Path:
    """A runs folder of this module's own (see :func:`make_runs_dir`)."""
    return make_runs_dir(tmp_path_factory.mktemp("shell"), flown_run)


@pytest.fixture(scope="session")
def token() -> str:
    """The shell's access token in the tests."""
    return "test-token_0123456789"


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    """Debian's chromium, headless, for a browser test module (which skips itself when it is
    missing: ``shell_process.skip_without_browser``)."""
    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=str(CHROMIUM), headless=True)
        try:
            yield chromium
        finally:
            chromium.close()


# ---- the API tests' application and client (a module may override `app` or `client`) -------

#: The address the API tests' client speaks to (the application in process, no socket).
API_BASE = "http://127.0.0.1:8765"


@pytest.fixture(scope="module")
def anyio_backend() -> str:
    return "asyncio"


@pytest.fixture(scope="module")
def app(runs_dir: Path, token: str) -> FastAPI:
    """The shell's application on the module's runs folder, no front end."""
    return create_app(runs_dir, token, None)


@pytest.fixture
async def client(app: FastAPI) -> AsyncIterator[httpx.AsyncClient]:
    """A client of the app in process, without the token (see :func:`auth`)."""
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url=API_BASE, timeout=600) as c:
        yield c


@pytest.fixture
def auth(token: str) -> dict[str, str]:
    """The token as a request's header."""
    return {"Authorization": f"Bearer {token}"}
