"""The comms window function's API (httpx against the application): each rule's timeline
against ``ilp.orbit`` computed here, the predicted bytes of a fixed window by hand and in the
planner's accounting, the planned and the current track, the shipped orbiters, the editor's
defaults, and every bad body a 400 naming its field."""

from __future__ import annotations

import json
import math
from collections.abc import AsyncIterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import FastAPI

from ilp import orbit
from ilp.ground.shell import create_app
from ilp.ground.shell.comms import MAX_WINDOWS, default_scenario_path
from ilp.link import plannable_bytes
from ilp.mars import MARS_EQUATORIAL_RADIUS_M, MARS_POLAR_RADIUS_M
from ilp.messages import CommsWindowsUplink
from ilp.onboard.downlink.planner import PlanConfig, plan_pass
from ilp.scenario import load_scenario

pytestmark = pytest.mark.anyio

BASE = "http://127.0.0.1:8765"
START = datetime(2027, 3, 1, 15, 25, tzinfo=UTC)
#: The default scenario's planned track: 32°N 20°E, 500 m, drifting at 10 m/s toward 80°.
DRIFT = {
    "kind": "drift",
    "lat_deg": 32.0,
    "lon_deg": 20.0,
    "alt_m": 500.0,
    "speed_mps": 10.0,
    "toward_deg": 80.0,
}
#: The scenario default's downlink margin (DownlinkSpec.margin).
MARGIN = 0.15


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory, token: str) -> FastAPI:
    return create_app(tmp_path_factory.mktemp("comms-runs"), token, None)


@pytest.fixture
async def client(app: FastAPI, token: str) -> AsyncIterator[httpx.AsyncClient]:
    """A client of the app with the token."""
    transport = httpx.ASGITransport(app=app)
    headers = {"Authorization": f"Bearer {token}"}
    async with httpx.AsyncClient(transport=transport, base_url=BASE, headers=headers) as c:
        yield c


def _iso(t: datetime) -> str:
    return t.isoformat().replace("+00:00", "Z")


def _body(function: dict[str, Any], **kw: Any) -> dict[str, Any]:
    body: dict[str, Any] = {
        "function": function,
        "track": DRIFT,
        "start_utc": _iso(START),
        "duration_s": 86400.0,
    }
    body.update(kw)
    return body


async def _timeline(client: httpx.AsyncClient, body: dict[str, Any]) -> dict[str, Any]:
    r = await client.post("/api/comms/timeline", json=body)
    assert r.status_code == 200, r.text
    out: dict[str, Any] = r.json()
    return out


def _parse(text: str) -> datetime:
    return datetime.fromisoformat(text.replace("Z", "+00:00"))


def _same_windows(
    got: list[dict[str, Any]], want: list[orbit.Pass], margin: float = MARGIN
) -> None:
    """The answer's windows are the passes: source, AOS, LOS (to the millisecond shown),
    duration, elevation and bytes, and the margin's share in the planner's accounting."""
    assert len(got) == len(want)
    for w, p in zip(got, want, strict=True):
        assert w["source"] == p.orbiter
        assert abs((_parse(w["aos_utc"]) - p.aos).total_seconds()) < 1e-3
        assert abs((_parse(w["los_utc"]) - p.los).total_seconds()) < 1e-3
        assert w["duration_s"] == pytest.approx(p.duration_s, abs=1e-9)
        assert w["max_elevation_deg"] == p.max_elevation_deg
        assert w["predicted_bytes"] == p.bytes
        budget = plan_pass([], p.bytes, 0.0, config=PlanConfig(margin=margin)).budget_bytes
        assert w["plannable_bytes"] == budget
        assert w["held_back_bytes"] == p.bytes - budget
        assert w["flown"] == (p.bytes > 0)


def _check_totals(answer: dict[str, Any]) -> None:
    ws = answer["windows"]
    totals = answer["totals"]
    assert totals["windows"] == len(ws)
    for key in ("predicted_bytes", "plannable_bytes", "held_back_bytes"):
        assert totals[key] == sum(w[key] for w in ws)
        assert sum(t[key] for t in totals["by_source"].values()) == totals[key]
    assert totals["contact_s"] == pytest.approx(sum(w["duration_s"] for w in ws))


async def test_a_fixed_window_is_its_rate_times_its_duration(client: httpx.AsyncClient) -> None:
    # 600 s at 64 kbit/s: 38.4 Mbit, 4 800 000 bytes; 10 s at 8.1 kbit/s: 10 125 bytes; a
    # window across the span's start is clipped to it: 300 s of 9.6 kbit/s, 360 000 bytes.
    windows: list[dict[str, Any]] = [
        {"aos_utc": "2027-03-01T16:00:00Z", "los_utc": "2027-03-01T16:10:00Z", "rate_kbps": 64},
        {"aos_utc": "2027-03-01T18:00:00Z", "los_utc": "2027-03-01T18:00:10Z", "rate_kbps": 8.1},
        {"aos_utc": "2027-03-01T15:20:00Z", "los_utc": "2027-03-01T15:30:00Z", "rate_kbps": 9.6},
        {"aos_utc": "2027-03-05T00:00:00Z", "los_utc": "2027-03-05T00:10:00Z", "rate_kbps": 64},
    ]
    answer = await _timeline(client, _body({"rule": "fixed", "windows": windows}))
    got = {w["aos_utc"]: w for w in answer["windows"]}
    assert sorted(got) == [
        "2027-03-01T15:25:00.000Z",
        "2027-03-01T16:00:00.000Z",
        "2027-03-01T18:00:00.000Z",
    ]  # the one of 5 March is after the span
    for aos, predicted in [
        ("2027-03-01T16:00:00.000Z", 4_800_000),
        ("2027-03-01T18:00:00.000Z", 10_125),
        ("2027-03-01T15:25:00.000Z", 360_000),
    ]:
        w = got[aos]
        assert w["predicted_bytes"] == predicted
        # The planner holds the margin back and rounds down: 15 % of the prediction.
        assert w["plannable_bytes"] == math.floor(predicted * (1 - MARGIN))
        assert w["held_back_bytes"] == predicted - w["plannable_bytes"]
        assert (
            w["rate_kbps"]["min"] == w["rate_kbps"]["max"] == pytest.approx(w["rate_kbps"]["mean"])
        )
        assert w["max_elevation_deg"] is None and w["range_km"] is None
        assert w["source"] == "window"
    assert got["2027-03-01T18:00:00.000Z"]["plannable_bytes"] == 8606  # 8606.25
    assert answer["sources"] == ["window"]
    assert answer["margin"] == MARGIN
    _check_totals(answer)
    assert answer["totals"]["predicted_bytes"] == 4_800_000 + 10_125 + 360_000

    # The same rule and span in ilp.orbit, without the shell.
    config = orbit.CommsConfig(
        windows=[
            orbit.FixedWindow(
                aos=_parse(w["aos_utc"]), los=_parse(w["los_utc"]), rate_kbps=w["rate_kbps"]
            )
            for w in windows
        ]
    )
    want = orbit.comms_passes(config, (0.0, 0.0, 0.0), START, START + timedelta(days=1))
    _same_windows(answer["windows"], want)


async def test_a_periodic_rule_against_ilp_orbit(client: httpx.AsyncClient) -> None:
    rule = {
        "rule": "periodic",
        "first_aos_utc": "2027-03-01T10:00:00Z",
        "period_s": 7000.0,
        "duration_s": 900.0,
        "rate_kbps": 128.0,
    }
    answer = await _timeline(client, _body(rule, margin=0.25))
    config = orbit.CommsConfig(
        periodic=orbit.PeriodicWindows(
            first_aos=datetime(2027, 3, 1, 10, tzinfo=UTC),
            period_s=7000.0,
            duration_s=900.0,
            rate_kbps=128.0,
        )
    )
    want = orbit.comms_passes(config, (0.0, 0.0, 0.0), START, START + timedelta(days=1))
    assert len(want) >= 12
    assert answer["margin"] == 0.25
    _same_windows(answer["windows"], want, margin=0.25)
    full = [w for w in answer["windows"] if w["duration_s"] == 900.0]
    assert all(w["predicted_bytes"] == 900 * 128_000 // 8 for w in full)
    assert answer["sources"] == ["periodic"]
    _check_totals(answer)
    # What the flights page sends up: the rule as the uplink's function, which a
    # comms_windows command takes as it is.
    assert answer["uplink"]["kind"] == "comms_windows"
    uplink = CommsWindowsUplink.model_validate(
        {"seq": 0, "t_s": 0.0, "command_id": 7, **answer["uplink"]}
    )
    again = orbit.comms_passes(uplink.comms_config(), (0, 0, 0), START, START + timedelta(days=1))
    assert [(p.aos, p.los, p.bytes) for p in again] == [(p.aos, p.los, p.bytes) for p in want]


def _range_bounds_km(
    orb: orbit.Orbiter, lat_deg: float, elevation_deg: float
) -> tuple[float, float]:
    """The range to an orbiter seen at an elevation, from a site on the sphere of the
    ellipsoid's radius at that latitude (within 20 km), the orbiter between its periapsis and
    apoapsis radii: the law of cosines in the triangle centre, site, orbiter."""
    a, b = MARS_EQUATORIAL_RADIUS_M, MARS_POLAR_RADIUS_M
    phi = math.radians(lat_deg)
    r_site = a * b / math.hypot(b * math.cos(phi), a * math.sin(phi)) + 500.0
    e = math.radians(elevation_deg)
    out = []
    for r_orb in (
        orb.semi_major_axis_km * 1000.0 * (1 - orb.eccentricity),
        orb.semi_major_axis_km * 1000.0 * (1 + orb.eccentricity),
    ):
        out.append(
            (math.sqrt(r_orb**2 - (r_site * math.cos(e)) ** 2) - r_site * math.sin(e)) / 1000.0
        )
    return min(out) - 20.0, max(out) + 20.0


async def test_predicted_passes_over_the_planned_track(client: httpx.AsyncClient) -> None:
    rule = {"rule": "predicted", "orbiters": ["MRO", "tgo"], "min_elevation_deg": 10.0}
    answer = await _timeline(client, _body(rule))
    # The flight's prediction: the passes over the forecast drift from the start position.
    track = orbit.drift_track(32.0, 20.0, 500.0, START, 10.0, 80.0)
    want = orbit.find_passes(["MRO", "TGO"], track, START, START + timedelta(days=1), 10.0)
    assert want, "no pass of MRO or TGO in a day: the test needs some"
    _same_windows(answer["windows"], want)
    assert answer["sources"] == ["MRO", "TGO"]
    assert set(answer["totals"]["by_source"]) == {"MRO", "TGO"}
    _check_totals(answer)
    for w in answer["windows"]:
        assert w["max_elevation_deg"] >= 10.0
        lo, hi = _range_bounds_km(orbit.load_orbiter(w["source"]), 32.0, w["max_elevation_deg"])
        assert lo <= w["range_km"] <= hi, (w, lo, hi)
        # The profile's runs: from AOS, each a rate of the ladder, the mean the bytes' rate.
        profile = w["rate_profile"]
        assert profile[0][0] == 0.0
        assert all(r in orbit.DEFAULT_RATES_KBPS or r == 0 for _, r in profile)
        mean = w["predicted_bytes"] * 8 / w["duration_s"] / 1000
        assert w["rate_kbps"]["mean"] == pytest.approx(mean, rel=1e-6, abs=1e-3)
        assert w["rate_kbps"]["min"] <= w["rate_kbps"]["mean"] <= w["rate_kbps"]["max"]


async def test_the_current_track(client: httpx.AsyncClient) -> None:
    rule = {"rule": "predicted", "orbiters": ["ODY"], "min_elevation_deg": 5.0}
    end = START + timedelta(hours=12)
    # A balloon that reported the same place three times: the passes over that fixed site.
    still = {
        "kind": "points",
        "epoch_utc": _iso(START - timedelta(hours=1)),
        "points": [
            [0.0, 32.0, 20.0, 500.0],
            [1800.0, 32.0, 20.0, 500.0],
            [3600.0, 32.0, 20.0, 500.0],
        ],
    }
    answer = await _timeline(client, _body(rule, track=still, duration_s=12 * 3600.0))
    site = (32.0, 20.0, orbit.ellipsoid_height_m(32.0, 500.0))
    want = orbit.find_passes(["ODY"], site, START, end, 5.0)
    assert want
    _same_windows(answer["windows"], want)

    # One reported point and the forecast after it: the planned track from that point.
    one = {
        "kind": "points",
        "epoch_utc": _iso(START),
        "points": [[0.0, 32.0, 20.0, 500.0]],
        "speed_mps": 10.0,
        "toward_deg": 80.0,
    }
    answer = await _timeline(client, _body(rule, track=one, duration_s=12 * 3600.0))
    track = orbit.drift_track(32.0, 20.0, 500.0, START, 10.0, 80.0)
    _same_windows(answer["windows"], orbit.find_passes(["ODY"], track, START, end, 5.0))

    # A reported track far to the south: other passes than over the start.
    south = {
        "kind": "points",
        "epoch_utc": _iso(START),
        "points": [[0.0, -40.0, 200.0, 0.0], [43200.0, -40.0, 201.0, 0.0]],
    }
    answer = await _timeline(client, _body(rule, track=south, duration_s=12 * 3600.0))
    there = [(_parse(w["aos_utc"]), w["predicted_bytes"]) for w in answer["windows"]]
    assert there and there != [(p.aos, p.bytes) for p in want]


async def test_the_shipped_orbiters(client: httpx.AsyncClient) -> None:
    r = await client.get("/api/comms/orbiters")
    assert r.status_code == 200
    got = r.json()["orbiters"]
    assert [o["name"] for o in got] == list(orbit.SHIPPED_ORBITERS)
    for o in got:
        elements = orbit.load_orbiter(o["name"])
        a_km, e = elements.semi_major_axis_km, elements.eccentricity
        assert o["periapsis_km"] == pytest.approx(a_km * (1 - e) - 3396.19)
        assert o["apoapsis_km"] == pytest.approx(a_km * (1 + e) - 3396.19)
        assert o["period_min"] == pytest.approx(elements.period_s / 60)
        assert f"{o['periapsis_km']:.0f} × {o['apoapsis_km']:.0f} km" in o["description"]
        assert o["long_name"]


async def test_the_editor_defaults_are_the_default_scenario(client: httpx.AsyncClient) -> None:
    r = await client.get("/api/comms/defaults")
    assert r.status_code == 200
    got = r.json()
    scenario = load_scenario(default_scenario_path())
    assert got["scenario"] == scenario.name
    assert _parse(got["start_utc"]) == scenario.start_time
    assert (got["lat_deg"], got["lon_deg"]) == (
        scenario.location.lat_deg,
        scenario.location.lon_deg,
    )
    assert got["alt_m"] == scenario.terrain.mean_height_m + scenario.balloon.float_height_m
    assert (got["speed_mps"], got["toward_deg"]) == (
        scenario.wind.speed_mps,
        scenario.wind.toward_deg,
    )
    assert got["margin"] == scenario.downlink.margin
    assert got["function"] == {
        "rule": "predicted",
        "orbiters": list(scenario.comms.orbiters or []),
        "min_elevation_deg": scenario.comms.min_elevation_deg,
    }


PERIODIC = {
    "rule": "periodic",
    "first_aos_utc": "2027-03-01T16:00:00Z",
    "period_s": 3600.0,
    "duration_s": 600.0,
    "rate_kbps": 64.0,
}


@pytest.mark.parametrize(
    ("body", "named"),
    [
        (
            _body({**PERIODIC, "duration_s": 4000.0}),
            "function.periodic.duration_s: must not exceed period_s",
        ),
        (
            _body(
                {
                    "rule": "fixed",
                    "windows": [
                        {
                            "aos_utc": "2027-03-01T16:00:00Z",
                            "los_utc": "2027-03-01T15:00:00Z",
                            "rate_kbps": 8,
                        }
                    ],
                }
            ),
            "function.fixed.windows.0.los_utc: must be after aos_utc",
        ),
        (
            _body({"rule": "predicted", "orbiters": ["MRO", "Viking"]}),
            "function.orbiters.1: unknown orbiter 'Viking'",
        ),
        (
            _body({"rule": "predicted", "orbiters": ["ODY", "Odyssey"]}),
            "function.orbiters.1: 'Odyssey' is ODY",
        ),
        (
            _body({"rule": "predicted", "orbiters": ["README"]}),
            "function.orbiters.0: unknown orbiter",
        ),
        (
            {k: v for k, v in _body(PERIODIC).items() if k != "start_utc"},
            "start_utc: required field is missing",
        ),
        (
            {k: v for k, v in _body(PERIODIC).items() if k != "function"},
            "function: required field is missing",
        ),
        (
            _body(PERIODIC, duration_s=8 * 86400.0),
            "duration_s: Input should be less than or equal to 604800",
        ),
        (_body(PERIODIC, duration_s=0), "duration_s: Input should be greater than 0"),
        (
            _body({**PERIODIC, "period_s": 30.0, "duration_s": 10.0}, duration_s=7 * 86400.0),
            "function.period_s: the rule gives 20091 windows",  # (7 d - 35 min) / 30 s + 1,
        ),
        (
            _body({"rule": "predicted", "orbiters": ["MRO"]}, start_utc="2031-01-01T00:00:00Z"),
            "start_utc: the span is",
        ),
        (_body(PERIODIC, duration_s="86400"), "duration_s: Input should be a valid number"),
        (_body(PERIODIC, start_utc="2027-03-01T16:00:00"), "start_utc:"),
        (_body(PERIODIC, speed=3), "speed: unknown field"),
        (
            _body({**PERIODIC, "rule": "weekly"}),
            "function: Input tag 'weekly' found using 'rule' does not match",
        ),
        (
            _body(PERIODIC, track={**DRIFT, "lat_deg": 95.0}),
            "track.drift.lat_deg: Input should be less than or equal to 90",
        ),
        (
            _body(
                PERIODIC,
                track={
                    "kind": "points",
                    "epoch_utc": "2027-03-01T15:00:00Z",
                    "points": [[10, 1, 2, 3], [5, 1, 2, 3]],
                },
            ),
            "track.points.points: point 1: t_s 5.0 must be after",
        ),
        (
            _body(
                PERIODIC,
                track={
                    "kind": "points",
                    "epoch_utc": "2027-03-01T15:00:00Z",
                    "points": [[0, 1, 2, 3]],
                    "speed_mps": 3,
                },
            ),
            "track.points.speed_mps: give both",
        ),
        (_body(PERIODIC, margin=1.0), "margin: Input should be less than 1"),
    ],
)
async def test_a_bad_body_is_a_400_naming_the_field(
    client: httpx.AsyncClient, body: dict[str, Any], named: str
) -> None:
    r = await client.post("/api/comms/timeline", json=body)
    assert r.status_code == 400, r.text
    assert r.headers["content-type"] == "application/json"
    error = r.json()["error"]
    assert named in error
    assert "Traceback" not in error


async def test_not_json_and_too_many_windows(client: httpx.AsyncClient) -> None:
    r = await client.post("/api/comms/timeline", content=b"{not json")
    assert r.status_code == 400
    assert "Invalid JSON" in r.json()["error"]
    r = await client.post("/api/comms/timeline", content=b"[1, 2]")
    assert r.status_code == 400
    # Too large a body, with its length and streamed without one: refused before it is read.
    big = b'{"x": "' + b"a" * 4_000_001 + b'"}'
    r = await client.post("/api/comms/timeline", content=big)
    assert r.status_code == 400
    assert "more than 4000000" in r.json()["error"]

    async def chunks() -> AsyncIterator[bytes]:
        for _ in range(5):
            yield b" " * 1_000_000

    r = await client.post("/api/comms/timeline", content=chunks())
    assert r.status_code == 400
    assert "more than 4000000" in r.json()["error"]
    # A periodic rule of just MAX_WINDOWS windows over the span is answered.
    span = 7 * 86400.0
    rule = {
        **PERIODIC,
        "first_aos_utc": _iso(START),
        "period_s": span / MAX_WINDOWS + 1e-3,
        "duration_s": 1.0,
    }
    answer = await _timeline(client, _body(rule, duration_s=span))
    assert answer["totals"]["windows"] == MAX_WINDOWS


async def test_the_routes_need_the_token_and_take_no_query(
    app: FastAPI, client: httpx.AsyncClient
) -> None:
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url=BASE) as anonymous:
        for method, path in [
            ("POST", "/api/comms/timeline"),
            ("GET", "/api/comms/orbiters"),
            ("GET", "/api/comms/defaults"),
        ]:
            r = await anonymous.request(method, path, content=json.dumps(_body(PERIODIC)))
            assert r.status_code == 401, path
            assert "token" in r.json()["error"]
            r = await client.request(method, f"{path}?x=1", content=json.dumps(_body(PERIODIC)))
            assert r.status_code == 400, path
            assert "unknown parameter 'x'" in r.json()["error"]
        r = await client.get("/api/comms/timeline")
        assert r.status_code == 405


def test_the_default_scenario_is_there() -> None:
    assert default_scenario_path() == Path(__file__).resolve().parents[2] / "scenarios" / (
        "mars-default.yaml"
    )
    assert default_scenario_path().is_file()
    assert plannable_bytes(4_800_000, MARGIN) == 4_080_000
