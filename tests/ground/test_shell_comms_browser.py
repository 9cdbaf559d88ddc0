"""The comms window page in a real browser (Debian's chromium, driven by Playwright) against a
real ``ilp shell``: the editor pre-filled from the default scenario and its predicted passes
drawn; a periodic rule defined and its timeline seen, bar by bar and in the table's totals; a
bad rule's error shown inline; "send up" with no flight running said so. Screenshots go to
``test-artifacts/shell-browser/`` (for a person to look at; nothing is compared pixel by
pixel).

Skipped only when ``/usr/bin/chromium`` or the front end's build (``web/dist/index.html``)
is missing; ``scripts/setup`` installs both.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta

import httpx
import pytest
from shell_process import (
    ROOT,
    ShellProcess,
    open_page,
    running_shell,
    shot,
    skip_without_browser,
    watch_console,
)

skip_without_browser()

from playwright.sync_api import Browser, Page, expect  # noqa: E402

from ilp import orbit  # noqa: E402
from ilp.link import plannable_bytes  # noqa: E402
from ilp.scenario import load_scenario  # noqa: E402

#: Milliseconds a page step may take (the first predicted passes propagate the orbits).
STEP_MS = 30_000
SCENARIO = load_scenario(ROOT / "scenarios" / "mars-default.yaml")


@pytest.fixture(scope="module")
def shell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ShellProcess]:
    """``ilp shell`` on an empty runs folder (the comms page needs no run)."""
    yield from running_shell(tmp_path_factory.mktemp("comms-runs"))


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    # The assertions wait as long as the steps (a machine shared with other tests is slow);
    # Playwright's own 5 s again after the test.
    yield from open_page(browser, 1300, STEP_MS, expect_waits=True)


def _utc(text: str) -> datetime:
    return datetime.fromisoformat(text.replace("Z", "+00:00"))


def test_a_user_defines_a_periodic_rule_and_sees_the_timeline(
    shell: ShellProcess, page: Page
) -> None:
    problems = watch_console(page)

    page.goto(f"{shell.base}/?token={shell.token}")
    page.get_by_test_id("nav-comms").click()
    expect(page.get_by_test_id("page-comms")).to_be_visible()
    # Pre-filled from the default scenario: its start, place, wind and orbiters.
    start = SCENARIO.start_time
    expect(page.get_by_test_id("comms-start")).to_have_value(start.strftime("%Y-%m-%dT%H:%M:%SZ"))
    expect(page.get_by_test_id("comms-lat")).to_have_value(f"{SCENARIO.location.lat_deg:g}")
    expect(page.get_by_test_id("comms-speed")).to_have_value(f"{SCENARIO.wind.speed_mps:g}")
    expect(page.get_by_test_id("comms-rule-predicted")).to_be_checked()
    expect(page.get_by_test_id("comms-orbiter")).to_have_count(len(orbit.SHIPPED_ORBITERS))

    # The scenario's own rule first: the passes of its orbiters over the planned track.
    page.get_by_test_id("comms-show").click()
    alt_m = SCENARIO.terrain.mean_height_m + SCENARIO.balloon.float_height_m
    track = orbit.drift_track(
        SCENARIO.location.lat_deg,
        SCENARIO.location.lon_deg,
        alt_m,
        start,
        SCENARIO.wind.speed_mps,
        SCENARIO.wind.toward_deg,
    )
    want = orbit.comms_passes(SCENARIO.comms, track, start, start + timedelta(hours=24))
    bars = page.get_by_test_id("comms-window")
    # (The server's first prediction propagates the orbits from their epoch: seconds.)
    expect(bars).to_have_count(len(want))
    assert [b.get_attribute("data-bytes") for b in bars.all()] == [str(p.bytes) for p in want]
    assert {b.get_attribute("data-source") for b in bars.all()} == {p.orbiter for p in want}
    shot(page, "comms-01-predicted-passes")

    # A periodic rule: every 90 minutes from 16:00 for 15 minutes at 256 kbit/s.
    page.get_by_test_id("comms-rule-periodic").check()
    expect(page.get_by_test_id("comms-periodic")).to_be_visible()
    expect(page.get_by_test_id("comms-predicted")).to_be_hidden()
    page.get_by_test_id("comms-periodic-first-aos").fill("2027-03-01T16:00:00Z")
    page.get_by_test_id("comms-periodic-period").fill("5400")
    page.get_by_test_id("comms-periodic-duration").fill("900")
    page.get_by_test_id("comms-periodic-rate").fill("256")
    page.get_by_test_id("comms-show").click()

    # 16:00 + k × 1.5 h before 15:25 the next day: k = 0 to 15, 16 windows, each
    # 900 s × 256 kbit/s = 28.8 MB predicted, 85 % of it planned.
    first = datetime(2027, 3, 1, 16, tzinfo=UTC)
    timeline = page.get_by_test_id("comms-timeline")
    expect(timeline).to_have_attribute("data-windows", "16")
    expect(bars).to_have_count(16)
    for k, bar in enumerate(bars.all()):
        aos = _utc(bar.get_attribute("data-aos") or "")
        los = _utc(bar.get_attribute("data-los") or "")
        assert aos == first + timedelta(seconds=5400 * k)
        assert los - aos == timedelta(seconds=900)
        assert bar.get_attribute("data-bytes") == str(900 * 256_000 // 8)
        assert bar.get_attribute("data-source") == "periodic"
    assert "29 MB predicted (28800000 bytes)" in (bars.first.locator("title").text_content() or "")
    totals = page.get_by_test_id("comms-totals")
    planned = plannable_bytes(28_800_000, SCENARIO.downlink.margin)
    expect(totals).to_have_attribute("data-predicted", str(16 * 28_800_000))
    expect(totals).to_have_attribute("data-plannable", str(16 * planned))
    expect(totals).to_contain_text("16 windows")
    expect(totals).to_contain_text("461 MB")  # 460.8 MB predicted
    expect(page.get_by_test_id("comms-row")).to_have_count(16)
    expect(page.get_by_test_id("comms-error")).to_be_hidden()
    shot(page, "comms-02-periodic-timeline")

    # A bad rule: windows longer than their period. The server's error, beside the field.
    page.get_by_test_id("comms-periodic-duration").fill("6000")
    page.get_by_test_id("comms-show").click()
    error = page.get_by_test_id("comms-error")
    expect(error).to_be_visible()
    expect(error).to_contain_text("function.periodic.duration_s: must not exceed period_s")
    inline = page.get_by_test_id("comms-periodic").get_by_test_id("comms-field-error")
    expect(inline).to_have_count(1)
    expect(inline).to_contain_text("must not exceed period_s")
    assert "Traceback" not in (error.text_content() or "")
    shot(page, "comms-03-bad-rule")

    # Mended, and sent up: no flight is running, which the page says.
    page.get_by_test_id("comms-periodic-duration").fill("900")
    page.get_by_test_id("comms-show").click()
    expect(error).to_be_hidden()
    expect(inline).to_have_count(0)
    page.get_by_test_id("comms-send").click()
    expect(page.get_by_test_id("comms-send-status")).to_contain_text("No flight is running")
    shot(page, "comms-04-no-flight-running")
    # The browser logs the one refused request (the bad rule's 400), and nothing else.
    refused = "Failed to load resource: the server responded with a status of 400"
    assert [p for p in problems if refused not in p] == []
    assert len(problems) == 1, problems


def test_fixed_windows_rows_and_an_orbiter_not_ticked(shell: ShellProcess, page: Page) -> None:
    page.goto(f"{shell.base}/?token={shell.token}#comms")
    page.get_by_test_id("comms-rule-fixed").check()
    rows = page.get_by_test_id("comms-fixed-row")
    expect(rows).to_have_count(1)
    page.get_by_test_id("comms-fixed-add").click()
    expect(rows).to_have_count(2)
    second = rows.nth(1)
    second.get_by_test_id("comms-fixed-aos").fill("2027-03-01T20:00:00Z")
    second.get_by_test_id("comms-fixed-los").fill("2027-03-01T19:00:00Z")
    second.get_by_test_id("comms-fixed-rate").fill("32")
    page.get_by_test_id("comms-show").click()
    # LOS before AOS in the second row: the error beside that row's LOS.
    expect(page.get_by_test_id("comms-error")).to_contain_text(
        "function.fixed.windows.1.los_utc: must be after aos_utc"
    )
    expect(second.get_by_test_id("comms-field-error")).to_have_count(1)
    shot(page, "comms-05-fixed-bad-row")
    second.get_by_test_id("comms-fixed-los").fill("2027-03-01T20:10:00Z")
    page.get_by_test_id("comms-show").click()
    bars = page.get_by_test_id("comms-window")
    expect(bars).to_have_count(2)
    # 600 s at 32 kbit/s: 2 400 000 bytes; the first row's default: 600 s at 64 kbit/s.
    assert sorted(b.get_attribute("data-bytes") or "" for b in bars.all()) == ["2400000", "4800000"]
    rows.nth(0).get_by_test_id("comms-fixed-remove").click()
    expect(rows).to_have_count(1)
    page.get_by_test_id("comms-show").click()
    expect(bars).to_have_count(1)
    expect(bars.first).to_have_attribute("data-bytes", "2400000")
    shot(page, "comms-06-fixed-windows")

    # Predicted passes with no orbiter ticked: the server's error names the field.
    page.get_by_test_id("comms-rule-predicted").check()
    for box in page.get_by_test_id("comms-orbiter").all():
        box.uncheck()
    page.get_by_test_id("comms-show").click()
    expect(page.get_by_test_id("comms-error")).to_contain_text("function.predicted.orbiters")


def test_send_up_goes_to_the_running_flight_and_its_gondola_acks(
    shell: ShellProcess, page: Page
) -> None:
    # No flight yet: the page says so, nothing is sent.
    page.goto(f"{shell.base}/?token={shell.token}#comms")
    page.get_by_test_id("comms-rule-periodic").check()
    page.get_by_test_id("comms-send").click()
    status = page.get_by_test_id("comms-send-status")
    expect(status).to_contain_text("No flight is running")

    # A real simulated flight, flown by the shell: the rule goes up, the gondola applies it.
    api = httpx.Client(
        base_url=shell.base, headers={"Authorization": f"Bearer {shell.token}"}, timeout=30
    )
    body = {"scenario": "lab-ptb", "frames": 40, "overrides": {"camera.width": 160}}
    body["overrides"]["camera.height"] = 160
    fid = api.post("/api/flights", json=body).json()["id"]
    deadline = time.monotonic() + 240
    while api.get(f"/api/flights/{fid}").json()["frames"] < 1:
        assert time.monotonic() < deadline, "the flight did not start"
        time.sleep(0.2)
    page.get_by_test_id("comms-periodic-first-aos").fill("2027-03-01T16:00:00Z")
    page.get_by_test_id("comms-periodic-period").fill("5400")
    page.get_by_test_id("comms-periodic-duration").fill("900")
    page.get_by_test_id("comms-periodic-rate").fill("256")
    page.get_by_test_id("comms-send").click()
    expect(status).to_contain_text(f"Sent to flight {fid}", timeout=60_000)
    expect(status).to_contain_text("the gondola accepted it", timeout=60_000)
    commands = api.get(f"/api/flights/{fid}").json()["commands"]
    assert [(c["kind"], c["accepted"]) for c in commands] == [
        ("start", True),
        ("comms_windows", True),
    ]
    shot(page, "comms-07-sent-up")
    api.post(f"/api/flights/{fid}/stop")
    while api.get(f"/api/flights/{fid}").json()["state"] not in ("done", "failed"):
        assert time.monotonic() < deadline + 240, "the flight did not end"
        time.sleep(0.2)
    api.close()

    # A flight named in the address that is not there: said so.
    page.goto(f"{shell.base}/#comms&flight=gone")
    page.reload()
    page.get_by_test_id("comms-send").click()
    expect(status).to_contain_text("No flight running as 'gone'")
