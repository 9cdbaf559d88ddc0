"""The model library page in a real browser (Debian's chromium, driven by Playwright) against a
real ``ilp shell``: a broken camera file refused with the reader's message next to its form, a
good one listed; a terrain GeoTIFF listed with its hillshade and its place on Mars; an item
deleted. Screenshots go to ``test-artifacts/shell-browser/`` (for a person to look at; nothing
is compared pixel by pixel).

Skipped only when ``/usr/bin/chromium`` or the front end's build (``web/dist/index.html``)
is missing; ``scripts/setup`` installs both.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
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

import rasterio  # noqa: E402
from playwright.sync_api import Browser, Page, expect  # noqa: E402
from rasterio.transform import Affine  # noqa: E402

from ilp.camera import CameraModel, read_camera_yaml, write_ros_camera_info  # noqa: E402
from ilp.errors import InputError  # noqa: E402

CAMERA = CameraModel(width=1024, height=768, fx=900.0, fy=900.0, cx=511.5, cy=383.5)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An empty runs folder: the library needs no run."""
    return tmp_path_factory.mktemp("library-runs")


@pytest.fixture(scope="module")
def shell(runs: Path) -> Iterator[ShellProcess]:
    yield from running_shell(runs)


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    yield from open_page(browser, 1100)


def test_a_user_uploads_a_broken_camera_then_a_good_one_and_a_terrain(
    shell: ShellProcess, runs: Path, page: Page, tmp_path: Path
) -> None:
    problems = watch_console(page)
    good = write_ros_camera_info(tmp_path / "navcam.yaml", CAMERA)
    doc = yaml.safe_load(good.read_text())
    doc["image_width"] = -1024
    broken = tmp_path / "navcam-broken.yaml"
    broken.write_text(yaml.safe_dump(doc))
    with pytest.raises(InputError) as cli:
        read_camera_yaml(broken)
    cli_message = str(cli.value).replace(str(broken), broken.name)

    page.goto(f"{shell.base}/?token={shell.token}#library")
    expect(page.get_by_test_id("page-library")).to_be_visible()
    expect(page.get_by_test_id("library-list")).to_contain_text("The library is empty")

    # The broken file: the reader's message beside the camera form, nothing listed.
    page.get_by_test_id("library-file-camera").set_input_files(str(broken))
    page.get_by_test_id("library-upload-camera").click()
    error = page.get_by_test_id("library-error-camera")
    expect(error).to_be_visible()
    expect(error).to_contain_text(cli_message)
    expect(error).to_contain_text("400")
    assert str(runs) not in (error.text_content() or "")
    expect(page.get_by_test_id("library-error-terrain")).to_be_hidden()
    expect(page.get_by_test_id("library-item")).to_have_count(0)
    shot(page, "library-01-broken-camera")

    # The good one: listed with what it holds, the error gone.
    page.get_by_test_id("library-file-camera").set_input_files(str(good))
    expect(error).to_be_hidden()
    page.get_by_test_id("library-upload-camera").click()
    item = page.locator("[data-testid=library-item][data-kind=camera]")
    expect(item).to_have_count(1)
    expect(item.get_by_test_id("library-label")).to_have_text("navcam.yaml")
    expect(item.get_by_test_id("library-summary")).to_contain_text("1024 × 768 px")
    expect(item.get_by_test_id("library-summary")).to_contain_text("fx 900.00")
    expect(page.get_by_test_id("library-status-camera")).to_contain_text("is in the library")
    camera_id = item.get_attribute("data-id") or ""
    assert re.fullmatch(r"camera-[0-9a-f]{32}", camera_id)
    stored = runs / ".shell" / "library" / f"{camera_id}.yaml"
    assert stored.read_bytes() == good.read_bytes()

    # A terrain: its hillshade shown, and its outline on the plate of Mars where it lies.
    r, c = np.mgrid[0:120, 0:160]
    z = (3000.0 * np.exp(-((r - 60) ** 2 + (c - 80) ** 2) / 800.0) - 4000.0).astype(np.float32)
    dem = tmp_path / "gale-mound.tif"
    with rasterio.open(
        dem, "w", driver="GTiff", width=160, height=120, count=1, dtype="float32",
        crs="IAU_2015:49900", transform=Affine(0.02, 0.0, 136.6, 0.0, -0.02, -4.2),
    ) as dst:  # fmt: skip
        dst.write(z, 1)
    page.get_by_test_id("library-file-terrain").set_input_files(str(dem))
    page.get_by_test_id("library-upload-terrain").click()
    terrain = page.locator("[data-testid=library-item][data-kind=terrain]")
    expect(terrain).to_have_count(1)
    expect(terrain.get_by_test_id("library-summary")).to_contain_text("160 × 120 cells")
    expect(terrain.get_by_test_id("library-summary")).to_contain_text(
        "latitude 6.60° S to 4.20° S, longitude 136.60° E to 139.80° E"
    )
    preview = terrain.get_by_test_id("library-preview")
    page.wait_for_function(
        "() => { const i = document.querySelector('[data-testid=library-preview]');"
        " return i && i.complete && i.naturalWidth === 160 && i.naturalHeight === 120; }"
    )
    expect(preview).to_be_visible()
    footprint = terrain.get_by_test_id("library-footprint")
    expect(footprint).to_have_count(1)
    assert float(footprint.get_attribute("x") or "nan") == pytest.approx(136.6)
    assert float(footprint.get_attribute("y") or "nan") == pytest.approx(4.2)  # -lat_max
    assert float(footprint.get_attribute("width") or "nan") == pytest.approx(3.2)
    # Newest first.
    expect(page.get_by_test_id("library-item").first).to_have_attribute("data-kind", "terrain")
    shot(page, "library-02-camera-and-terrain")

    # The list after a reload: kept by the server.
    page.reload()
    expect(page.get_by_test_id("library-item")).to_have_count(2)

    # Delete the camera (the page asks first).
    page.on("dialog", lambda dialog: dialog.accept())
    page.locator(f"[data-id={camera_id}] [data-testid=library-delete]").click()
    expect(page.get_by_test_id("library-item")).to_have_count(1)
    assert not stored.exists()
    expect(page.get_by_test_id("error-banner")).to_be_hidden()
    shot(page, "library-03-after-delete")

    listed = json.loads(
        page.evaluate("async () => JSON.stringify(await (await fetch('/api/library')).json())")
    )
    assert [i["kind"] for i in listed["items"]] == ["terrain"]
    # The one console error is the browser's own note of the refused request.
    assert [p for p in problems if "status of 400 (Bad Request)" not in p] == [], problems


def test_a_wrong_type_is_refused_beside_its_form(
    shell: ShellProcess, page: Page, tmp_path: Path
) -> None:
    problems = watch_console(page)
    label = tmp_path / "dem.lbl"
    label.write_text("PDS_VERSION_ID = PDS3\n")
    page.goto(f"{shell.base}/?token={shell.token}#library")
    count = "async () => (await (await fetch('/api/library')).json()).items.length"
    before = page.evaluate(count)
    expect(page.get_by_test_id("library-item")).to_have_count(before)
    page.get_by_test_id("library-file-terrain").set_input_files(str(label))
    page.get_by_test_id("library-upload-terrain").click()
    error = page.get_by_test_id("library-error-terrain")
    expect(error).to_contain_text("a PDS3 detached label points at a data file")
    expect(error).to_contain_text("415")
    expect(page.get_by_test_id("library-error-camera")).to_be_hidden()
    expect(page.get_by_test_id("library-item")).to_have_count(before)
    assert page.evaluate(count) == before
    shot(page, "library-04-wrong-type")
    assert [p for p in problems if "status of 415 (Unsupported Media Type)" not in p] == []
