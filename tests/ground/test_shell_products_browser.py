"""The run's products in a real browser (Debian's chromium, driven by Playwright) against a
real ``ilp shell`` on the shell tests' 4-frame flight: the map's DEM and feature-class layers
switched on and their tiles loaded, the legend, the "Received on the ground" panel with a frame
shown at its quality layers as the slider moves, a download, and the evaluation's latency and
ranking. Screenshots go to ``test-artifacts/shell-browser/`` (git-ignored), to look at.

Skipped only when ``/usr/bin/chromium`` or the front end's build (``web/dist/index.html``)
is missing; ``scripts/setup`` installs both.
"""

from __future__ import annotations

import json
import queue
import re
import secrets
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rasterio

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
INDEX = ROOT / "web" / "dist" / "index.html"
ARTIFACTS = ROOT / "test-artifacts" / "shell-browser"

if not CHROMIUM.is_file():
    pytest.skip(
        f"{CHROMIUM} is missing: scripts/setup installs Debian's chromium for these tests",
        allow_module_level=True,
    )
if not INDEX.is_file():
    pytest.skip(
        f"{INDEX.relative_to(ROOT)} is missing: scripts/setup builds the front end",
        allow_module_level=True,
    )

from playwright.sync_api import Browser, ConsoleMessage, Page, expect, sync_playwright  # noqa: E402

STEP_MS = 20_000


@pytest.fixture(scope="module")
def shell(tmp_path_factory: pytest.TempPathFactory, flown_run: Path) -> Iterator[dict[str, str]]:
    """``ilp shell`` as a process on a free port, serving a copy of the 4-frame flight."""
    runs = tmp_path_factory.mktemp("product-runs")
    shutil.copytree(flown_run, runs / "a")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    token = secrets.token_urlsafe(24)
    proc = subprocess.Popen(
        [str(ROOT / ".venv" / "bin" / "ilp"), "shell", "--runs", str(runs), "--port",
         str(port), "--token", token],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
    )  # fmt: skip
    lines: queue.Queue[str] = queue.Queue()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = time.monotonic() + 60
    printed = []
    try:
        while time.monotonic() < deadline:
            try:
                printed.append(lines.get(timeout=0.2))
            except queue.Empty:
                if proc.poll() is not None:
                    break
                continue
            if re.search(rf"http://127\.0\.0\.1:{port}/\?token=", printed[-1]):
                break
        else:
            raise AssertionError(f"ilp shell printed no URL: {''.join(printed)}")
        yield {"base": f"http://127.0.0.1:{port}", "token": token, "runs": str(runs)}
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=15)
        reader.join(timeout=5)
        assert proc.stdout is not None
        proc.stdout.close()


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=str(CHROMIUM), headless=True)
        try:
            yield chromium
        finally:
            chromium.close()


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    context = browser.new_context(viewport={"width": 1440, "height": 1500})
    context.set_default_timeout(STEP_MS)
    try:
        yield context.new_page()
    finally:
        context.close()


def _shot(page: Page, name: str) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


def _loaded_tiles(page: Page, layer: str) -> int:
    return int(
        page.evaluate(
            "(layer) => [...document.querySelectorAll(`.layer-tiles-${layer} img`)]"
            ".filter((i) => i.classList.contains('leaflet-tile-loaded') && i.naturalWidth === 256)"
            ".length",
            layer,
        )
    )


def _tile_srcs(page: Page, layer: str) -> list[str]:
    return list(
        page.evaluate(
            "(layer) => [...document.querySelectorAll(`.layer-tiles-${layer} img`)]"
            ".map((i) => i.getAttribute('src'))",
            layer,
        )
    )


def test_a_user_looks_at_the_run_products(shell: dict[str, str], page: Page) -> None:
    problems: list[str] = []

    def note(message: ConsoleMessage) -> None:
        if message.type in ("error", "warning"):
            problems.append(f"{message.type}: {message.text}")

    page.on("console", note)
    page.on("pageerror", lambda exc: problems.append(f"page error: {exc}"))
    page.goto(f"{shell['base']}/?token={shell['token']}")
    page.locator("[data-testid=run-item][data-run=a] button").click()
    expect(page.get_by_test_id("run-view")).to_be_visible()
    layers = page.request.get(f"{shell['base']}/api/runs/a/layers").json()["layers"]
    dem = next(layer for layer in layers if layer["name"] == "dem")

    # The layer control: the three layers, none drawn until ticked.
    control = page.get_by_test_id("map-layers")
    for name in ("dem", "ortho", "features"):
        expect(control.get_by_test_id(f"layer-{name}")).to_be_enabled()
        expect(control.get_by_test_id(f"layer-{name}")).not_to_be_checked()
    assert _loaded_tiles(page, "dem") == 0

    # The DEM on: its tiles load, and the legend gives its range.
    control.get_by_test_id("layer-dem").check()
    page.wait_for_function(
        "() => document.querySelectorAll('.layer-tiles-dem img.leaflet-tile-loaded').length > 0"
    )
    assert _loaded_tiles(page, "dem") > 0
    legend = page.get_by_test_id("legend-dem")
    low, high = (f"{v:.0f}".replace("-", "−") + " m" for v in dem["range"])
    expect(legend).to_contain_text(low)
    expect(legend).to_contain_text(high)
    _shot(page, "products-01-dem-layer")

    # The feature classes over it, with the paper's colours in the legend.
    control.get_by_test_id("layer-features").check()
    page.wait_for_function(
        "() => document.querySelectorAll('.layer-tiles-features img.leaflet-tile-loaded')"
        ".length > 0"
    )
    classes = page.get_by_test_id("legend-features").locator("li")
    expect(classes).to_have_count(6)
    expect(page.get_by_test_id("legend-features")).to_contain_text("channel")
    _shot(page, "products-02-feature-classes")
    control.get_by_test_id("layer-dem").uncheck()
    expect(page.get_by_test_id("legend-dem")).to_have_count(0)
    assert page.locator(".layer-tiles-dem").count() == 0

    # Served while it grows: the mosaic is rewritten (100 m higher), and the replay's
    # dem_tile_updated messages make the page look again and draw the new tiles.
    control.get_by_test_id("layer-features").uncheck()
    control.get_by_test_id("layer-dem").check()
    page.wait_for_function(
        "() => document.querySelectorAll('.layer-tiles-dem img.leaflet-tile-loaded').length > 0"
    )
    old = f"v={dem['version']}"
    assert all(old in (src or "") for src in _tile_srcs(page, "dem"))
    path = Path(shell["runs"]) / "a" / "dem.tif"
    with rasterio.open(path) as src:
        profile, band = src.profile, src.read(1)
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(band + np.float32(100.0), 1)
    new_dem = next(
        layer
        for layer in page.request.get(f"{shell['base']}/api/runs/a/layers").json()["layers"]
        if layer["name"] == "dem"
    )
    assert new_dem["version"] != dem["version"]
    time.sleep(0.5)
    assert all(old in (src or "") for src in _tile_srcs(page, "dem"))  # nothing asked yet
    page.get_by_test_id("replay-speed").select_option("100")
    page.get_by_test_id("replay-play").click()
    page.wait_for_function(
        "(v) => [...document.querySelectorAll('.layer-tiles-dem img.leaflet-tile-loaded')]"
        ".some((i) => i.src.endsWith(v) && i.naturalWidth === 256)",
        arg=f"v={new_dem['version']}",
    )
    expect(page.get_by_test_id("legend-dem")).to_contain_text(
        f"{new_dem['range'][1]:.0f}".replace("-", "−") + " m"
    )
    # (The pass after the flight is hours of flight time away: the replay is paused.)
    page.get_by_test_id("replay-play").click()
    expect(page.get_by_test_id("replay-play")).to_have_attribute("data-state", "paused")
    _shot(page, "products-03-dem-rewritten")
    control.get_by_test_id("layer-dem").uncheck()

    # What the ground received: the frames first, then everything.
    panel = page.get_by_test_id("received-panel")
    panel.scroll_into_view_if_needed()
    rows = panel.get_by_test_id("received-row")
    expect(rows).to_have_count(4)
    expect(panel.get_by_test_id("received-status")).to_contain_text("16 products on the ground")
    panel.get_by_test_id("received-filter").select_option("all")
    expect(rows).to_have_count(16)
    panel.get_by_test_id("received-filter").select_option("image")
    expect(rows).to_have_count(4)
    row = panel.locator("[data-testid=received-row][data-key='frame-00002.image']")
    expect(row).to_contain_text("7 / 7")
    row.get_by_test_id("received-view").click()
    preview = panel.get_by_test_id("received-preview")
    slider = panel.get_by_test_id("received-layer-slider")
    expect(slider).to_have_attribute("max", "7")
    expect(preview).to_have_attribute("src", re.compile(r"layers=7$"))
    page.wait_for_function(
        "() => { const i = document.querySelector('[data-testid=received-preview]');"
        " return i.complete && i.naturalWidth === 256; }"
    )
    _shot(page, "products-04-received-all-layers")
    # The slider down to the base layer: the picture is decoded again from one layer.
    slider.fill("1")
    expect(preview).to_have_attribute("src", re.compile(r"layers=1$"))
    expect(panel.get_by_test_id("received-layer-text")).to_contain_text("1 of 7")
    page.wait_for_function(
        "() => { const i = document.querySelector('[data-testid=received-preview]');"
        " return i.complete && i.naturalWidth === 256 && i.src.endsWith('layers=1'); }"
    )
    _shot(page, "products-05-received-one-layer")
    # The download link gives the bytes the ground holds.
    href = panel.get_by_test_id("received-download").get_attribute("href")
    assert href == "/api/runs/a/received/frame-00002.image/download"
    got = page.request.get(f"{shell['base']}{href}")
    ground = Path(shell["runs"]) / "a" / "ground"
    index = next(
        json.loads(p.read_text())
        for p in ground.glob("*.json")
        if json.loads(p.read_text()).get("product_id") == "frame-00002/image"
    )
    held = next(
        p.with_suffix(".data")
        for p in ground.glob("*.json")
        if json.loads(p.read_text()).get("product_id") == "frame-00002/image"
    )
    assert got.body() == held.read_bytes()[: index["verified_bytes"]]

    # The evaluation: the latency per kind and why the ranking is missing.
    page.get_by_test_id("tab-evaluation").click()
    table = page.get_by_test_id("eval-server-table")
    evaluation = page.request.get(f"{shell['base']}/api/runs/a/evaluation").json()
    image = evaluation["latency"]["kinds"]["image"]["first_s"]
    expect(table.locator("tr[data-key='latency.image']")).to_contain_text(
        f"{image['median'] / 60:.1f} / {image['p90'] / 60:.1f} / {image['max'] / 60:.1f}"
    )
    expect(table.locator("tr[data-key='latency.image']")).to_contain_text("4 / 4")
    expect(table.locator("tr[data-key='ranking']")).to_contain_text("not in the run record")
    _shot(page, "products-06-evaluation")
    expect(page.get_by_test_id("error-banner")).to_be_hidden()
    assert problems == [], problems
