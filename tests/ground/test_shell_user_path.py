"""A mission team's path through the shell, in a real browser (Debian's chromium, driven by
Playwright) against a real ``ilp shell`` that flies real ``ilp fly`` processes: open the shell,
start a lab flight and watch its frames and track arrive, upload a broken camera file and see
the error, upload a good one and fly with it, define a periodic window rule and see its
timeline, then open the evaluation page and compare the two runs. Screenshots of each step go
to ``test-artifacts/shell-browser/user-path-*.png`` (looked at, not compared)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from shell_process import (
    ShellProcess,
    open_page,
    running_shell,
    shot,
    skip_without_browser,
    watch_console,
)

skip_without_browser()

from playwright.sync_api import Browser, Page, expect  # noqa: E402

from ilp.camera import CameraModel, write_ros_camera_info  # noqa: E402

#: The good camera: small frames, so the lab flight's frames take a fraction of a second.
CAMERA = CameraModel(width=200, height=160, fx=150.0, fy=150.0, cx=99.5, cy=79.5)
#: A flight waits at most this long, milliseconds (its process starts, flies, writes).
FLIGHT_MS = 240_000


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("user-path") / "runs"


@pytest.fixture(scope="module")
def shell(runs: Path) -> Iterator[ShellProcess]:
    runs.mkdir()
    yield from running_shell(runs)


@pytest.fixture(scope="module")
def page(browser: Browser, shell: ShellProcess) -> Iterator[Page]:
    yield from open_page(browser, 1200)


def queue_flight(page: Page, frames: int, overrides: str, camera: str | None = None) -> str:
    """Fill the simulation form and queue the flight; the new flight's id."""
    page.get_by_test_id("flight-scenario").select_option("lab-ptb")
    page.get_by_test_id("flight-frames").fill(str(frames))
    page.get_by_test_id("flight-overrides").fill(overrides)
    if camera is not None:
        page.get_by_test_id("flight-camera").select_option(label=camera)
    before = page.get_by_test_id("flight-row").count()
    page.get_by_test_id("flight-queue").click()
    expect(page.get_by_test_id("flight-row")).to_have_count(before + 1)
    return str(page.get_by_test_id("flight-row").first.get_attribute("data-id"))


def wait_done(page: Page, flight_id: str) -> None:
    row = page.locator(f"[data-testid=flight-row][data-id='{flight_id}']")
    expect(row).to_have_attribute("data-state", "done", timeout=FLIGHT_MS)


def test_a_team_flies_uploads_a_camera_plans_windows_and_evaluates(
    shell: ShellProcess, runs: Path, page: Page, tmp_path: Path
) -> None:
    problems = watch_console(page)
    refused: list[tuple[int, str]] = []
    page.on("response", lambda r: r.status >= 400 and refused.append((r.status, r.url)))
    page.goto(f"{shell.base}/?token={shell.token}#flights")
    expect(page.get_by_test_id("page-flights")).to_be_visible()

    # A bad field: the scenario model's message beside the form, nothing queued.
    queue_flight_form = page.get_by_test_id("flight-overrides")
    page.get_by_test_id("flight-scenario").select_option("lab-ptb")
    queue_flight_form.fill("camera.width=4")
    page.get_by_test_id("flight-queue").click()
    bad = page.locator("[data-testid=flight-errors] li[data-field='camera.width']")
    expect(bad).to_contain_text("greater than or equal to 16")
    expect(page.get_by_test_id("flight-row")).to_have_count(0)
    shot(page, "user-path-01-bad-field")

    # A lab flight: its frames and its track arrive live.
    first = queue_flight(page, 6, "camera.width=192\ncamera.height=192")
    live = page.get_by_test_id("live-panel")
    expect(live).to_be_visible()
    expect(page.get_by_test_id("live-thumbnail")).to_be_visible(timeout=FLIGHT_MS)
    expect(page.get_by_test_id("live-frame-info")).to_contain_text("Frame", timeout=FLIGHT_MS)
    # The latest frame with the points it was tracked by (the first frame has none).
    page.wait_for_function(
        "() => Number(document.querySelector('[data-testid=live-tracked-points]')"
        ".getAttribute('data-points') || 0) > 10",
        timeout=FLIGHT_MS,
    )
    page.wait_for_function(
        "() => { const t = document.querySelector("
        "'[data-testid=live-panel] [data-testid=track-true]');"
        " return t !== null && (t.getAttribute('d') || '').split('L').length >= 3; }",
        timeout=FLIGHT_MS,
    )
    expect(page.get_by_test_id("live-ack").first).to_contain_text("start")
    # The DEM the gondola builds, tile by tile, as its extents on the live map.
    page.wait_for_function(
        "() => Number(document.querySelector('[data-testid=live-map]').dataset.demTiles || 0) >= 2",
        timeout=FLIGHT_MS,
    )
    shot(page, "user-path-02-live")
    wait_done(page, first)
    shot(page, "user-path-03-done")

    # The model library: a broken camera file refused with the reader's message, a good one.
    good = write_ros_camera_info(tmp_path / "navcam-small.yaml", CAMERA)
    doc = yaml.safe_load(good.read_text())
    doc["camera_matrix"]["data"] = doc["camera_matrix"]["data"][:5]
    broken = tmp_path / "navcam-broken.yaml"
    broken.write_text(yaml.safe_dump(doc))
    page.goto(f"{shell.base}/#library")
    page.get_by_test_id("library-file-camera").set_input_files(str(broken))
    page.get_by_test_id("library-upload-camera").click()
    expect(page.get_by_test_id("library-error-camera")).to_contain_text("camera_matrix")
    page.get_by_test_id("library-file-camera").set_input_files(str(good))
    page.get_by_test_id("library-upload-camera").click()
    expect(page.locator("[data-testid=library-item][data-kind=camera]")).to_have_count(1)
    shot(page, "user-path-04-library")

    # Fly with it: the run's frames are the uploaded camera's.
    page.goto(f"{shell.base}/#flights")
    second = queue_flight(page, 4, "", camera="navcam-small.yaml")
    wait_done(page, second)
    summary = json.loads((runs / second / "summary.json").read_text())
    assert (summary["camera"]["width"], summary["camera"]["height"]) == (200, 160)
    shot(page, "user-path-05-flown-with-camera")

    # A periodic window rule and its timeline.
    page.goto(f"{shell.base}/#comms")
    page.get_by_test_id("comms-rule-periodic").check()
    page.get_by_test_id("comms-show").click()
    expect(page.get_by_test_id("comms-window").first).to_be_visible()
    assert page.get_by_test_id("comms-window").count() >= 2
    shot(page, "user-path-06-comms")

    # The evaluation page, then the two runs side by side.
    page.goto(f"{shell.base}/#run={first}&view=evaluation")
    expect(page.get_by_test_id("view-evaluation")).to_be_visible()
    expect(page.get_by_test_id("eval-table")).to_contain_text("Fused")
    shot(page, "user-path-07-evaluation")
    page.goto(f"{shell.base}/#runs")
    for fid in (first, second):
        page.locator(f"li[data-run='{fid}'] input[data-testid=compare-select]").check()
    page.get_by_test_id("compare-open").click()
    expect(page.get_by_test_id("view-compare")).to_be_visible()
    expect(page.get_by_test_id("compare-table")).to_contain_text(first)
    expect(page.get_by_test_id("compare-table")).to_contain_text(second)
    shot(page, "user-path-08-compare")
    # The browser logs each refused request; the two refusals the user met are all there is.
    assert [p for p in problems if "Failed to load resource" not in p] == []
    assert [(status, url.split("?")[0].split("/api/", 1)[1]) for status, url in refused] == [
        (400, "flights"),
        (400, "library/camera"),
    ]
