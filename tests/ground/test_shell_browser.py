"""The shell's page in a real browser (Debian's chromium, driven by Playwright): a user's path
through two flown runs served by a real ``ilp shell``.

The module's runs folder holds the shell tests' 4-frame flight (``flown_run``) and a 3-frame one
of its own (seed 7); it starts ``ilp shell`` on them as a subprocess on a free port (bound to
127.0.0.1, the default) and walks the page: the run list, a run's map, its
thumbnail and plots, a replay at ×100, the other run; without the token the server's 401; a
run that is not there, the error banner; a run's evaluation view and two runs compared side by
side. Each step's screenshot is kept in
``test-artifacts/shell-browser/`` (git-ignored) for a person to look at; nothing is compared
pixel by pixel.

Skipped only when ``/usr/bin/chromium`` or the front end's build (``web/dist/index.html``)
is missing; ``scripts/setup`` installs both.
"""

from __future__ import annotations

import json
import re
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from shell_process import (
    ROOT,
    STEP_MS,
    ShellProcess,
    open_page,
    shot,
    skip_without_browser,
    watch_console,
)

skip_without_browser()

from playwright.sync_api import Browser, Page, expect  # noqa: E402

from ilp.messages import PoseRelative  # noqa: E402
from ilp.record import read_record  # noqa: E402
from ilp.scenario import load_scenario  # noqa: E402
from ilp.sim.flight import fly  # noqa: E402

SMALL = ["camera.width=256", "camera.height=256"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, flown_run: Path) -> Path:
    """A runs folder with two flown runs: ``a`` (the 4-frame flight) and ``b`` (3 frames,
    seed 7, flown after it: the newest)."""
    root = tmp_path_factory.mktemp("runs")
    shutil.copytree(flown_run, root / "a")
    scenario = load_scenario(ROOT / "scenarios" / "mars-default.yaml", [*SMALL, "seed=7"])
    fly(scenario.with_frames(3), root / "b")
    return root


@pytest.fixture(scope="module")
def shell(runs: Path) -> Iterator[ShellProcess]:
    """``ilp shell`` serving ``runs``; its printed URL checked."""
    server = ShellProcess(runs)
    try:
        url = server.wait_for_url()
        assert url == f"{server.base}/?token={server.token}"
        yield server
    finally:
        server.stop()


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    """A fresh page (its own cookies) the size of a ground-station screen."""
    yield from open_page(browser, 1300)


def _points(page: Page, testid: str) -> int:
    """The number of points the map's track ``testid`` holds."""
    text = page.get_attribute(f"[data-testid={testid}]", "data-points")
    return int(text or 0)


def _frame(page: Page) -> int | None:
    """The frame the page's frame counter shows."""
    text = page.get_attribute("[data-testid=frame-counter]", "data-frame")
    return int(text) if text else None


def test_a_user_opens_a_run_and_replays_it(shell: ShellProcess, runs: Path, page: Page) -> None:
    problems = watch_console(page)

    # The URL the shell printed: the run list, newest first, and the token out of the
    # address bar.
    page.goto(f"{shell.base}/?token={shell.token}")
    items = page.locator("[data-testid=run-item]")
    expect(items).to_have_count(2)
    expect(items.nth(0)).to_have_attribute("data-run", "b")
    expect(items.nth(0)).to_contain_text("3 frames")
    expect(items.nth(1)).to_have_attribute("data-run", "a")
    expect(items.nth(1)).to_contain_text("4 frames")
    assert "token" not in page.url
    shot(page, "01-run-list")

    # Open run a: its map, thumbnail, plots and facts.
    page.locator("[data-testid=run-item][data-run=a] button").click()
    expect(page.get_by_test_id("run-view")).to_be_visible()
    expect(page.get_by_test_id("run-title")).to_contain_text("a")
    track = page.get_by_test_id("track-true")
    expect(track).to_have_attribute("data-points", "4")
    d = track.get_attribute("d") or ""
    assert len(re.findall(r"[ML]\s*-?\d", d)) == 4, d  # an SVG path through four points
    expect(page.get_by_test_id("track-fused")).to_have_attribute("data-points", "4")
    expect(page.get_by_test_id("footprint")).to_have_count(4)
    expect(page.get_by_test_id("frame-counter")).to_have_text("frame 3 / 3")
    thumb = page.get_by_test_id("thumbnail")
    expect(thumb).to_have_attribute("data-frame", "3")
    page.wait_for_function(
        "() => { const i = document.querySelector('[data-testid=thumbnail]');"
        " return i.complete && i.naturalWidth > 0; }"
    )
    # Over it, the points frame 3 was tracked by: those of its pose_relative in the record.
    tracked = next(
        msg.tracked_px
        for msg in read_record(runs / "a" / "flight.mcap")
        if isinstance(msg, PoseRelative) and msg.frame == 3
    )
    assert len(tracked) > 10
    points = page.get_by_test_id("tracked-points")
    expect(points).to_have_attribute("data-points", str(len(tracked)))
    cx = float(points.locator("circle").first.get_attribute("cx") or "nan")
    assert cx == tracked[0][0]
    for name in ("altitude", "cycle", "richness", "store", "passes"):
        plot = page.get_by_test_id(f"plot-{name}")
        expect(plot.locator("canvas")).to_have_count(1)
        assert int(plot.get_attribute("data-points") or 0) > 0, name
    expect(page.get_by_test_id("plot-altitude")).to_have_attribute("data-points", "4")
    expect(page.get_by_test_id("pass-list")).to_contain_text("delivered")
    expect(page.get_by_test_id("error-banner")).to_be_hidden()
    shot(page, "02-run-a")

    # Replay it at ×100: the track starts over and grows to the last frame.
    page.get_by_test_id("replay-speed").select_option("100")
    page.get_by_test_id("replay-play").click()
    expect(page.get_by_test_id("replay-play")).to_have_attribute("data-state", "playing")
    seen: list[int] = []
    deadline = time.monotonic() + STEP_MS / 1000
    shot_mid = False
    while time.monotonic() < deadline:
        seen.append(_points(page, "track-true"))
        if not shot_mid and 1 < seen[-1] < 4:
            shot(page, "03-replay-under-way")
            shot_mid = True
        if _frame(page) == 3 and seen[-1] == 4:
            break
        time.sleep(0.1)
    assert _frame(page) == 3, seen
    assert seen[0] < 4 and seen[-1] == 4, seen
    assert sorted(seen) == seen, f"the track shrank during the replay: {seen}"
    assert len(set(seen)) >= 3, f"the track did not grow frame by frame: {seen}"
    expect(page.get_by_test_id("frame-counter")).to_have_text("frame 3 / 3")
    shot(page, "04-replay-last-frame")

    # Pause, then seek back to the second frame's time: the view goes back with it.
    page.get_by_test_id("replay-play").click()
    expect(page.get_by_test_id("replay-play")).to_have_attribute("data-state", "paused")
    page.get_by_test_id("replay-seek").evaluate(
        "(el) => { el.value = '150'; el.dispatchEvent(new Event('input'));"
        " el.dispatchEvent(new Event('change')); }"
    )
    expect(track).to_have_attribute("data-points", "2")
    expect(page.get_by_test_id("frame-counter")).to_have_text("frame 1 / 3")
    expect(page.get_by_test_id("replay-clock")).to_contain_text("t 0:02:30")
    shot(page, "05-replay-paused-after-seek")

    # The other run: its own track replaces the first's.
    page.locator("[data-testid=run-item][data-run=b] button").click()
    expect(page.get_by_test_id("run-title")).to_contain_text("b")
    expect(track).to_have_attribute("data-points", "3")
    expect(page.get_by_test_id("frame-counter")).to_have_text("frame 2 / 2")
    expect(page.get_by_test_id("replay-play")).to_have_attribute("data-state", "idle")
    shot(page, "06-run-b")

    assert problems == []


def test_without_the_token_the_server_answers_401_not_the_app(
    shell: ShellProcess, page: Page
) -> None:
    response = page.goto(f"{shell.base}/")
    assert response is not None
    assert response.status == 401
    expect(page.locator("body")).to_contain_text("access token")
    expect(page.get_by_test_id("run-list")).to_have_count(0)
    shot(page, "07-no-token-401")

    response = page.goto(f"{shell.base}/?token=not-{shell.token}")
    assert response is not None
    assert response.status == 401
    expect(page.locator("body")).to_contain_text("wrong access token")


def test_an_api_error_shows_the_error_banner(shell: ShellProcess, page: Page) -> None:
    # A bookmark of a run that is no longer there: the server's 404, in the banner.
    page.goto(f"{shell.base}/?token={shell.token}#run=no-such-run")
    banner = page.get_by_test_id("error-banner")
    expect(banner).to_be_visible()
    expect(banner).to_contain_text("no run 'no-such-run'")
    expect(banner).to_contain_text("404")
    # The page is still there: the run list works and another run opens.
    expect(page.get_by_test_id("run-item")).to_have_count(2)
    expect(page.get_by_test_id("run-view")).to_be_hidden()
    shot(page, "08-error-banner")
    page.get_by_role("button", name="Dismiss").click()
    expect(banner).to_be_hidden()
    page.locator("[data-testid=run-item][data-run=a] button").click()
    expect(page.get_by_test_id("track-true")).to_have_attribute("data-points", "4")


def _summary(runs: Path, run: str) -> dict[str, Any]:
    summary: dict[str, Any] = json.loads((runs / run / "summary.json").read_text())
    return summary


def _fixed(value: float, digits: int) -> str:
    """A figure as the evaluation table writes it: fixed decimals, a true minus sign."""
    return f"{value:.{digits}f}".replace("-", "\N{MINUS SIGN}")


def _figures(summary: dict[str, Any]) -> dict[str, str]:
    """A few figures of ``summary`` as the page formats them, by their row's key."""
    est = summary["estimate"]
    return {
        "run.frames": str(summary["frames"]),
        "nav.error_final": _fixed(est["horizontal_error_m"]["final"], 2),
        "nav.drift_final": _fixed(est["drift_pct_of_distance_final"], 3),
        "fused.error_final": _fixed(est["fused"]["horizontal_error_m"]["final"], 2),
        "fix.accepted": str(est["fused"]["fixes_accepted"]),
        "dem.rmse": _fixed(summary["dem"]["mosaic"]["rmse_m"], 2),
        "dem.rmse_coregistered": _fixed(summary["dem"]["mosaic"]["rmse_coregistered_m"], 2),
        "sci.richness_mean": _fixed(summary["science"]["richness"]["mean"], 3),
        "dl.frames_returned": str(summary["downlink"]["frames_returned"]),
        "dl.latency_median": _fixed(summary["downlink"]["latency_s"]["median"] / 60, 1),
    }


def test_a_run_s_evaluation_shows_its_summary_s_figures(
    shell: ShellProcess, runs: Path, page: Page
) -> None:
    problems = watch_console(page)
    summary = _summary(runs, "a")
    page.goto(f"{shell.base}/?token={shell.token}")
    page.locator("[data-testid=run-item][data-run=a] button").click()
    expect(page.get_by_test_id("run-view")).to_be_visible()

    # The run's evaluation tab: its own address, the flight view hidden.
    page.get_by_test_id("tab-evaluation").click()
    view = page.get_by_test_id("view-evaluation")
    expect(view).to_be_visible()
    assert page.url.endswith("#run=a&view=evaluation")
    expect(page.get_by_test_id("run-view")).to_be_hidden()
    expect(page.get_by_test_id("eval-title")).to_contain_text("a")

    table = page.get_by_test_id("eval-table")
    for key, text in _figures(summary).items():
        expect(table.locator(f"tr[data-key='{key}'] td.value")).to_have_text(text)
    # The ranking against the truth is not in the run record: "–" and a note saying so.
    assert not any("spearman" in k.lower() for k in summary["science"])
    rank = table.locator("tr[data-key='sci.rank_truth']")
    expect(rank.locator("td.value")).to_have_text("–")
    expect(rank.locator("td.note")).to_contain_text("not in the run record")
    # A null of the summary is "–" with its reason, not a number: 4 frames, none after the tenth.
    assert summary["estimate"]["drift_pct_of_distance_after_frame_10"]["max"] is None
    drift10 = table.locator("tr[data-key='nav.drift10_max']")
    expect(drift10.locator("td.value")).to_have_text("–")
    expect(drift10.locator("td.note")).to_contain_text("no frame after the tenth")

    # The error plot: relative and fused, a point per frame each.
    plot = page.get_by_test_id("eval-error-plot")
    expect(plot.locator("canvas")).to_have_count(1)
    expect(plot).to_have_attribute("data-series", "2")
    expect(plot).to_have_attribute("data-points", str(2 * summary["frames"]))
    expect(page.get_by_test_id("error-banner")).to_be_hidden()
    shot(page, "09-evaluation-a")

    # Back to the flight: its map again.
    page.get_by_test_id("tab-flight").click()
    expect(page.get_by_test_id("run-view")).to_be_visible()
    expect(view).to_be_hidden()
    expect(page.get_by_test_id("track-true")).to_have_attribute("data-points", "4")
    assert problems == []


def test_two_runs_compared_side_by_side(shell: ShellProcess, runs: Path, page: Page) -> None:
    problems = watch_console(page)
    page.goto(f"{shell.base}/?token={shell.token}")
    expect(page.get_by_test_id("run-item")).to_have_count(2)
    button = page.get_by_test_id("compare-open")
    expect(button).to_be_disabled()
    page.locator("[data-testid=compare-select][data-run=a]").check()
    expect(button).to_be_disabled()
    page.locator("[data-testid=compare-select][data-run=b]").check()
    expect(button).to_be_enabled()
    button.click()

    expect(page.get_by_test_id("view-compare")).to_be_visible()
    expect(page.get_by_test_id("view-evaluation")).to_be_hidden()
    table = page.get_by_test_id("compare-table")
    # A column per run, in the list's order (newest first).
    expect(table.locator("th.run-col")).to_have_text(["b", "a"])
    for run in ("a", "b"):
        for key, text in _figures(_summary(runs, run)).items():
            cell = table.locator(f"tr[data-key='{key}'] td.value[data-run='{run}']")
            expect(cell).to_have_text(text)
    # The figures neither run has: "–", numbered, the reasons listed under the table.
    expect(table.locator("tr[data-key='sci.rank_truth'] td.value")).to_have_count(2)
    for cell in table.locator("tr[data-key='sci.rank_truth'] td.value").all():
        expect(cell).to_contain_text("–")
    expect(page.get_by_test_id("compare-notes")).to_contain_text("not in the run record")

    # One plot: each run's relative and fused errors.
    plot = page.get_by_test_id("compare-error-plot")
    expect(plot.locator("canvas")).to_have_count(1)
    expect(plot).to_have_attribute("data-series", "4")
    frames = sum(_summary(runs, r)["frames"] for r in ("a", "b"))
    expect(plot).to_have_attribute("data-points", str(2 * frames))
    expect(page.get_by_test_id("error-banner")).to_be_hidden()
    shot(page, "10-compare-a-b")
    assert problems == []
