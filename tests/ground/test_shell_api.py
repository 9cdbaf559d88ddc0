"""The shell's API over httpx against the application (no socket): a real flight's run folder,
its listing, summary, trajectory, footprints, messages and thumbnails, and the security rules
(the token, the cookie, no path from the client, no CORS, clear 4xx errors)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest

import ilp.ground.shell.app as shell_app
from ilp.ground.shell import create_app
from ilp.ground.shell.auth import CONTENT_SECURITY_POLICY
from ilp.messages import FrameAcquired, encode
from ilp.record import read_record

pytestmark = pytest.mark.anyio

BASE = "http://127.0.0.1:8765"
#: The cookie a page load sets at that address.
COOKIE = "ilp_shell_8765"


@pytest.fixture(scope="module")
def record(runs_dir: Path) -> list[dict[str, Any]]:
    """The flight record's messages, as the API should give them."""
    return [json.loads(encode(m)) for m in read_record(runs_dir / "a" / "flight.mcap")]


def _error(response: httpx.Response, status: int) -> str:
    """The response's error message, checked to be a JSON error of that status."""
    assert response.status_code == status, (response.status_code, response.text)
    assert response.headers["content-type"] == "application/json"
    body = response.json()
    assert list(body) == ["error"] and body["error"], body
    assert "Traceback" not in body["error"]
    return str(body["error"])


# ---------------------------------------------------------------------- the runs


async def test_runs_lists_the_runs_newest_first(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    r = await client.get("/api/runs", headers=auth)
    assert r.status_code == 200
    assert r.headers["cache-control"] == "no-store"
    runs = r.json()["runs"]
    # The folder without a summary and the file are no runs; b's summary is the newer.
    assert [run["id"] for run in runs] == ["b", "a"]
    summary = json.loads((runs_dir / "a" / "summary.json").read_text())
    a = runs[1]
    assert a == {
        "id": "a",
        "name": "mars-default",
        "environment": "mars",
        "frames": 4,
        "created_utc": summary["created_utc"],
        "start_utc": summary["start_utc"],
        "duration_s": summary["duration_s"],
        "distance_m": summary["truth"]["distance_m"],
        "has_record": True,
        "products_level": "standard",
        "problem": None,
    }
    assert runs[0]["name"] == "newer" and runs[0]["has_record"] is False


async def test_summary_is_the_file_as_it_is(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    r = await client.get("/api/runs/a", headers=auth)
    assert r.status_code == 200
    assert r.headers["content-type"] == "application/json"
    assert r.content == (runs_dir / "a" / "summary.json").read_bytes()


async def test_trajectory_is_numbers_text_and_nulls(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    r = await client.get("/api/runs/a/trajectory", headers=auth)
    assert r.status_code == 200
    body = r.json()
    with open(runs_dir / "a" / "trajectory.csv", newline="") as f:
        table = list(csv.reader(f))
    assert body["columns"] == table[0]
    assert len(body["rows"]) == len(table) - 1 == 4
    col = body["columns"].index
    assert [row[col("frame")] for row in body["rows"]] == [0, 1, 2, 3]
    assert all(isinstance(row[col("utc")], str) for row in body["rows"])
    assert body["rows"][0][col("nav_method")] == "start"
    seen_null = False
    for row, cells in zip(body["rows"], table[1:], strict=True):
        for value, cell in zip(row, cells, strict=True):
            if cell == "":
                assert value is None
                seen_null = True
            elif isinstance(value, str):
                assert value == cell
            else:
                assert value == float(cell)
    assert seen_null  # the short flight has empty cells (no fixes)


async def test_footprints_is_the_file_as_it_is(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    r = await client.get("/api/runs/a/footprints", headers=auth)
    assert r.status_code == 200
    assert r.content == (runs_dir / "a" / "footprints.json").read_bytes()
    assert [f["frame"] for f in r.json()["footprints"]] == [0, 1, 2, 3]


async def test_a_run_without_a_file_says_which(
    client: httpx.AsyncClient, auth: dict[str, str]
) -> None:
    # b holds only a summary.
    assert "footprints.json" in _error(
        await client.get("/api/runs/b/footprints", headers=auth), 404
    )
    assert "trajectory.csv" in _error(await client.get("/api/runs/b/trajectory", headers=auth), 404)
    assert "flight record" in _error(await client.get("/api/runs/b/messages", headers=auth), 404)


# ---------------------------------------------------------------------- the messages


async def test_messages_are_the_record_in_order(
    client: httpx.AsyncClient, auth: dict[str, str], record: list[dict[str, Any]]
) -> None:
    r = await client.get("/api/runs/a/messages", params={"limit": 5000}, headers=auth)
    assert r.status_code == 200
    body = r.json()
    assert body == {"messages": record, "next_from_s": None}
    kinds = {m["kind"] for m in record}
    assert {"frame_acquired", "pose_fused", "truth_pose", "pass_end", "product_received"} <= kinds


async def test_messages_page_by_time_without_repeats_or_gaps(
    client: httpx.AsyncClient, auth: dict[str, str], record: list[dict[str, Any]]
) -> None:
    pages: list[list[dict[str, Any]]] = []
    params: dict[str, Any] = {"limit": 5}
    while True:
        r = await client.get("/api/runs/a/messages", params=params, headers=auth)
        assert r.status_code == 200
        body = r.json()
        pages.append(body["messages"])
        times = {m["t_s"] for m in body["messages"]}
        # Within the limit unless one instant holds more.
        assert len(body["messages"]) <= 5 or len(times) == 1
        # Each page in record order.
        positions = [record.index(m) for m in body["messages"]]
        assert positions == sorted(positions)
        if body["next_from_s"] is None:
            break
        assert all(t < body["next_from_s"] for t in times)
        params["from_s"] = body["next_from_s"]
        assert len(pages) < len(record)
    got = [json.dumps(m, sort_keys=True) for page in pages for m in page]
    assert sorted(got) == sorted(json.dumps(m, sort_keys=True) for m in record)
    assert len(pages) > 3


async def test_messages_by_kind_and_window(
    client: httpx.AsyncClient, auth: dict[str, str], record: list[dict[str, Any]]
) -> None:
    frames = [m for m in record if m["kind"] == "frame_acquired"]
    lo, hi = frames[1]["t_s"], frames[3]["t_s"]
    params = {"kinds": "frame_acquired,pose_fused", "from_s": lo, "to_s": hi}
    r = await client.get("/api/runs/a/messages", params=params, headers=auth)
    assert r.status_code == 200
    want = [
        m for m in record if m["kind"] in ("frame_acquired", "pose_fused") and lo <= m["t_s"] < hi
    ]
    assert r.json() == {"messages": want, "next_from_s": None}
    assert [m["frame"] for m in want] == [1, 1, 2, 2]


@pytest.mark.parametrize(
    ("query", "named"),
    [
        ("from_s=soon", "from_s"),
        ("to_s=nan", "to_s"),
        ("from_s=inf", "from_s"),
        ("from_s=5&to_s=5", "to_s"),
        ("limit=0", "limit"),
        ("limit=5001", "limit"),
        ("limit=1.5", "limit"),
        ("limit=", "limit"),
        ("kinds=selfie", "kinds"),
        ("kinds=", "kinds"),
        ("kinds=frame_acquired,,pose_fused", "kinds"),
        ("limt=5", "limt"),
        ("limit=5&limit=6", "limit"),
    ],
)
async def test_bad_message_parameters_are_400_naming_them(
    client: httpx.AsyncClient, auth: dict[str, str], query: str, named: str
) -> None:
    message = _error(await client.get(f"/api/runs/a/messages?{query}", headers=auth), 400)
    assert named in message


# ---------------------------------------------------------------------- the thumbnails


async def test_a_thumbnail_decodes_to_its_frames_thumbnail(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    (acquired,) = [
        m
        for m in read_record(runs_dir / "a" / "flight.mcap", kinds=["frame_acquired"])
        if isinstance(m, FrameAcquired) and m.frame == 2
    ]
    r = await client.get("/api/runs/a/frames/2/thumbnail", headers=auth)
    assert r.status_code == 200
    assert r.headers["content-type"] == f"image/{acquired.thumbnail.format}"
    assert r.content == acquired.thumbnail.data
    image = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None
    assert image.shape[:2] == (acquired.thumbnail.rows, acquired.thumbnail.cols)


async def test_thumbnails_that_are_not_there(
    client: httpx.AsyncClient, auth: dict[str, str]
) -> None:
    assert "frame 4" in _error(
        await client.get("/api/runs/a/frames/4/thumbnail", headers=auth), 404
    )
    assert "record" in _error(await client.get("/api/runs/b/frames/0/thumbnail", headers=auth), 404)
    for bad in ("-1", "x", "1.0", "%EF%BC%91"):  # the last: a full-width digit one
        message = _error(await client.get(f"/api/runs/a/frames/{bad}/thumbnail", headers=auth), 400)
        assert "frame" in message


# ---------------------------------------------------------------------- the token


PATHS = [
    "/api/runs",
    "/api/runs/a",
    "/api/runs/a/trajectory",
    "/api/runs/a/footprints",
    "/api/runs/a/messages",
    "/api/runs/a/frames/0/thumbnail",
    "/api/runs/zz",
    "/api/nothing",
]


@pytest.mark.parametrize("path", PATHS)
async def test_no_token_is_401(client: httpx.AsyncClient, path: str) -> None:
    r = await client.get(path)
    assert "access token" in _error(r, 401)
    assert r.headers["www-authenticate"].startswith("Bearer")


@pytest.mark.parametrize(
    "headers",
    [
        {"Authorization": "Bearer wrong"},
        {"Authorization": "Bearer "},
        {"Authorization": "Basic dGVzdDp0ZXN0"},
        {"Cookie": f"{COOKIE}=wrong"},
        {"Authorization": "Bearer test-token_012345678"},  # one character short
        {"Authorization": "Bearer test-token_0123456789x"},  # one too many
        {"Authorization": "Bearer tést".encode()},  # not ASCII
    ],
)
async def test_a_wrong_token_is_401(client: httpx.AsyncClient, headers: dict[str, Any]) -> None:
    r = await client.get("/api/runs", headers=headers)
    _error(r, 401)


async def test_the_api_does_not_take_the_token_from_its_url(
    client: httpx.AsyncClient, token: str
) -> None:
    r = await client.get("/api/runs", params={"token": token})
    assert "Authorization" in _error(r, 401)
    assert "set-cookie" not in r.headers


async def test_a_page_load_with_the_token_sets_the_cookie_the_api_takes(
    client: httpx.AsyncClient, token: str
) -> None:
    assert (await client.get("/?token=wrong")).status_code == 401
    r = await client.get("/", params={"token": token})
    assert r.status_code == 503  # no front end built for this app; the cookie comes anyway
    cookie = r.headers["set-cookie"]
    parts = [p.strip() for p in cookie.split(";")]
    assert parts[0] == f"{COOKIE}={token}"
    assert {"HttpOnly", "SameSite=Strict", "Path=/"} <= set(parts[1:])
    # The client keeps it: the page's own fetches carry it.
    r = await client.get("/api/runs")
    assert r.status_code == 200
    assert "set-cookie" not in r.headers
    # A cookie for another port is another shell's.
    client.cookies.clear()
    r = await client.get("/api/runs", headers={"Cookie": f"ilp_shell_9999={token}"})
    _error(r, 401)


async def test_a_page_without_the_token_is_a_401_page(client: httpx.AsyncClient) -> None:
    r = await client.get("/")
    assert r.status_code == 401
    assert r.headers["content-type"].startswith("text/html")
    assert "access token" in r.text and "<script" not in r.text


# ---------------------------------------------------------------------- no path from the client


@pytest.mark.parametrize(
    "run_id",
    [
        "%2e%2e",
        "%2E%2E",
        "..%2F..%2Fetc%2Fpasswd",
        "%2Fetc%2Fpasswd",
        "%2e%2e%2f%2e%2e%2fetc%2fpasswd",
        "a%2F..%2Fa",
        "a%00",
        "nosummary",
        "notes.txt",
        "A",
        "%20a",
    ],
)
async def test_ids_not_in_the_listing_are_404(
    client: httpx.AsyncClient, auth: dict[str, str], run_id: str
) -> None:
    for suffix in ("", "/trajectory", "/footprints", "/messages", "/frames/0/thumbnail"):
        r = await client.get(f"/api/runs/{run_id}{suffix}", headers=auth)
        _error(r, 404)


# ---------------------------------------------------------------------- headers and CORS


async def test_no_cors_headers_for_another_origin(
    client: httpx.AsyncClient, auth: dict[str, str]
) -> None:
    origin = {"Origin": "http://evil.example"}
    r = await client.get("/api/runs", headers={**auth, **origin})
    assert r.status_code == 200
    preflight = await client.options(
        "/api/runs",
        headers={**auth, **origin, "Access-Control-Request-Method": "GET",
                 "Access-Control-Request-Headers": "authorization"},
    )  # fmt: skip
    unauthenticated = await client.get("/api/runs", headers=origin)
    for response in (r, preflight, unauthenticated):
        assert not [h for h in response.headers if h.lower().startswith("access-control-")]
    assert preflight.status_code == 405


async def test_every_response_carries_the_security_headers(
    client: httpx.AsyncClient, auth: dict[str, str]
) -> None:
    for path in ("/api/runs", "/api/runs/a/frames/0/thumbnail", "/api/zz", "/"):
        r = await client.get(path, headers=auth)
        assert r.headers["cache-control"] == "no-store", path
        assert r.headers["content-security-policy"] == CONTENT_SECURITY_POLICY, path
        assert r.headers["x-content-type-options"] == "nosniff", path
        assert r.headers["x-frame-options"] == "DENY", path
        assert "server" not in r.headers
    assert "'self'" in CONTENT_SECURITY_POLICY and "unsafe" not in CONTENT_SECURITY_POLICY


# ---------------------------------------------------------------------- the front end


async def test_the_page_says_the_front_end_is_not_built(
    client: httpx.AsyncClient, auth: dict[str, str]
) -> None:
    r = await client.get("/", headers=auth)
    assert r.status_code == 503
    assert "scripts/setup" in r.text
    _error(await client.get("/assets/index.js", headers=auth), 404)


async def test_a_built_front_end_is_served(
    tmp_path: Path, runs_dir: Path, token: str, auth: dict[str, str]
) -> None:
    dist = tmp_path / "dist"
    (dist / "assets" / "img").mkdir(parents=True)
    (dist / "index.html").write_text('<!doctype html><script type="module" src="/assets/i.js">')
    (dist / "assets" / "i.js").write_text("console.log(1)")
    (dist / "assets" / "i.css").write_text("body{}")
    (dist / "assets" / "img" / "m.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (tmp_path / "secret.txt").write_text("no")
    app = create_app(runs_dir, token, dist)
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url=BASE) as c:
        page = await c.get("/", params={"token": token})
        assert page.status_code == 200
        assert page.headers["content-type"] == "text/html; charset=utf-8"
        assert page.headers["content-security-policy"] == CONTENT_SECURITY_POLICY
        assert page.content == (dist / "index.html").read_bytes()
        # The page's own requests carry the cookie it set.
        js = await c.get("/assets/i.js")
        assert js.status_code == 200 and js.text == "console.log(1)"
        assert js.headers["content-type"].startswith("text/javascript")
        assert (await c.get("/assets/i.css")).headers["content-type"].startswith("text/css")
        assert (await c.get("/assets/img/m.png")).headers["content-type"] == "image/png"
        for bad in ("%2e%2e/secret.txt", "..%2Fsecret.txt", "..%2F..%2Fsecret.txt", "nope.js"):
            _error(await c.get(f"/assets/{bad}"), 404)
        c.cookies.clear()
        assert (await c.get("/assets/i.js")).status_code == 401


# ---------------------------------------------------------------------- broken run folders


async def test_broken_run_files_are_clear_errors(
    tmp_path: Path, token: str, auth: dict[str, str]
) -> None:
    runs = tmp_path / "runs"
    (runs / "bad").mkdir(parents=True)
    (runs / "bad" / "summary.json").write_text('{"created_utc": NaN')
    (runs / "bad" / "trajectory.csv").write_text("frame,t_s\n0,0\n1\n")
    (runs / "bad" / "flight.mcap").write_bytes(b"not mcap")
    app = create_app(runs, token, None)
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url=BASE, headers=auth) as c:
        (listed,) = (await c.get("/api/runs")).json()["runs"]
        assert listed["id"] == "bad" and listed["has_record"] is True
        assert "summary.json is not JSON" in listed["problem"]
        assert listed["created_utc"] is None
        assert "not JSON" in _error(await c.get("/api/runs/bad"), 500)
        assert "line 3" in _error(await c.get("/api/runs/bad/trajectory"), 500)
        assert "flight.mcap" in _error(await c.get("/api/runs/bad/messages"), 500)


async def test_a_bug_is_a_json_500_not_a_traceback(
    client: httpx.AsyncClient, auth: dict[str, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(runs_dir: Path) -> list[dict[str, Any]]:
        raise RuntimeError("a bug")

    monkeypatch.setattr(shell_app, "list_runs", broken)
    r = await client.get("/api/runs", headers=auth)
    message = _error(r, 500)
    assert "a bug" not in message and "internal error" in message
    assert r.headers["cache-control"] == "no-store"


def test_create_app_refuses_a_missing_folder_and_a_bad_token(tmp_path: Path) -> None:
    from ilp.errors import InputError

    with pytest.raises(InputError, match="does not exist"):
        create_app(tmp_path / "none", "T", None)
    (tmp_path / "f").write_text("")
    with pytest.raises(InputError, match="is not a folder"):
        create_app(tmp_path / "f", "T", None)
    for bad in ("", "a b", "x;y", "é", "x" * 513):
        with pytest.raises(InputError, match="token"):
            create_app(tmp_path, bad, None)
