"""The ranking against the truth in a real browser (Debian's chromium, driven by Playwright)
against a real ``ilp shell``: on a 6-frame flight flown from a scenario file, the evaluation's
"Rank against the truth" button makes the server run ``ilp evaluate richness``, then ρ and τ
and the scatter plot of richness against the truth appear; the comparison shows each run's ρ
where known. Screenshots go to ``test-artifacts/shell-browser/`` (git-ignored), to look at.

Skipped only when ``/usr/bin/chromium`` or the front end's build is missing.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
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

#: Milliseconds the ranking may take in the page (the terrain is rebuilt: 5–40 s here).
RANKING_MS = 180_000


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, scenario_run: Path, flown_run: Path) -> Path:
    """``r`` (flown from a scenario file: it can be ranked) and ``a`` (flown from Python
    without one: it cannot)."""
    root = tmp_path_factory.mktemp("ranking-runs")
    shutil.copytree(scenario_run, root / "r")
    shutil.copytree(flown_run, root / "a")
    return root


@pytest.fixture(scope="module")
def shell(runs: Path) -> Iterator[ShellProcess]:
    yield from running_shell(runs)


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    yield from open_page(browser, 1500)


def test_the_button_ranks_the_run_and_the_scatter_plot_appears(
    shell: ShellProcess, page: Page, runs: Path
) -> None:
    problems = watch_console(page)
    page.goto(f"{shell.base}/?token={shell.token}")
    expect(page.get_by_test_id("run-item")).to_have_count(2)
    page.goto(f"{shell.base}/#run=r&view=evaluation")
    server = page.get_by_test_id("eval-server-table")
    expect(server.locator("tr[data-key='ranking']")).to_contain_text("it can be computed")
    plot = page.get_by_test_id("eval-ranking-plot")
    expect(plot).to_be_hidden()
    expect(page.get_by_test_id("eval-ranking")).to_have_count(0)
    button = page.get_by_test_id("eval-ranking-compute")
    expect(button).to_have_text("Rank against the truth")
    shot(page, "ranking-01-before")

    button.click()
    expect(button).to_be_disabled()
    ranking = page.get_by_test_id("eval-ranking")
    expect(ranking).to_be_visible(timeout=RANKING_MS)
    doc = json.loads((runs / "r" / "truth" / "richness_ranking.json").read_text())
    rho, tau = (f"{doc[k]:.3f}".replace("-", "−") for k in ("spearman_rho", "kendall_tau"))
    expect(ranking).to_contain_text(f"Spearman ρ {rho}, Kendall τ {tau} over {doc['frames']}")
    expect(page.get_by_test_id("eval-ranking-compute")).to_have_count(0)
    # The scatter plot: a point per frame, drawn by uPlot; the figures' ρ row too.
    expect(plot).to_be_visible()
    expect(plot).to_have_attribute("data-points", str(len(doc["pairs"])))
    expect(plot.locator("canvas")).to_have_count(1)
    rank_row = page.get_by_test_id("eval-table").locator("tr[data-key='sci.rank_truth']")
    expect(rank_row.locator("td.value")).to_have_text(rho)
    plot.scroll_into_view_if_needed()
    shot(page, "ranking-02-ranked")

    # Run a cannot be ranked: the server's reason, and no button.
    page.goto(f"{shell.base}/#run=a&view=evaluation")
    expect(server.locator("tr[data-key='ranking']")).to_contain_text("not flown from a scenario")
    expect(page.get_by_test_id("eval-ranking-compute")).to_have_count(0)
    expect(plot).to_be_hidden()

    # The comparison: r's ρ, a's "–" with the reason.
    page.goto(f"{shell.base}/#compare=r,a")
    row = page.get_by_test_id("compare-table").locator("tr[data-key='sci.rank_truth']")
    expect(row.locator("td[data-run='r']")).to_have_text(rho)
    expect(row.locator("td[data-run='a']")).to_contain_text("–")
    expect(page.get_by_test_id("compare-notes")).to_contain_text("not flown from a scenario")
    shot(page, "ranking-03-compared")
    expect(page.get_by_test_id("error-banner")).to_be_hidden()
    assert problems == [], problems
