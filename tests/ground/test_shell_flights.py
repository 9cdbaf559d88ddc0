"""Flights from the shell on a real server: simulated flights queued and flown as ``ilp fly``
processes (pause, resume, stop, the live feed, the scenario checked by its model), and the
hardware mode connected to a gondola stand-in (``ilp fly --serve`` in a process of its own)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from shell_process import served
from websockets.sync.client import connect

from ilp.camera import CameraModel, write_ros_camera_info
from ilp.ground.shell import create_app

ROOT = Path(__file__).resolve().parents[2]
#: A short laboratory flight: small frames, so each takes a fraction of a second.
SMALL = {"camera.width": 192, "camera.height": 192}
STANDIN_TOKEN = "standin-token_0123456789"


@pytest.fixture(scope="module")
def shell(tmp_path_factory: pytest.TempPathFactory, token: str) -> Iterator[dict[str, Any]]:
    """The shell on uvicorn in a thread over an empty runs folder."""
    runs = tmp_path_factory.mktemp("flights") / "runs"
    runs.mkdir()
    with served(create_app(runs, token, None)) as port:
        headers = {"Authorization": f"Bearer {token}"}
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=headers, timeout=30) as c:
            yield {"client": c, "port": port, "runs": runs, "token": token}


def wait_for(what: Callable[[], Any], timeout: float = 240.0, step: float = 0.1) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if (value := what()) is not None and value is not False:
            return value
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s")


def flight(client: httpx.Client, fid: str) -> dict[str, Any]:
    response = client.get(f"/api/flights/{fid}")
    assert response.status_code == 200, response.text
    return dict(response.json())


def over(client: httpx.Client, fid: str) -> dict[str, Any] | None:
    f = flight(client, fid)
    return f if f["state"] in ("done", "failed", "cancelled", "disconnected") else None


def live(port: int, fid: str, token: str) -> list[dict[str, Any]]:
    """The flight's whole live feed, to its end_of_flight."""
    out = []
    with connect(
        f"ws://127.0.0.1:{port}/api/flights/{fid}/live?token={token}", open_timeout=10
    ) as ws:
        while True:
            m = json.loads(ws.recv(timeout=240))
            out.append(m)
            if m["kind"] == "end_of_flight":
                return out


def test_the_scenario_is_checked_by_its_model_and_each_bad_field_named(
    shell: dict[str, Any],
) -> None:
    client = shell["client"]
    names = [s["name"] for s in client.get("/api/scenarios").json()["scenarios"]]
    assert {"lab-ptb", "mars-default"} <= set(names)
    bad = client.post(
        "/api/flights/validate",
        json={"scenario": "lab-ptb", "overrides": {"camera.width": 4, "wind.speed_mps": -1}},
    )
    assert bad.status_code == 400
    fields = {f["field"]: f["message"] for f in bad.json()["fields"]}
    assert set(fields) == {"camera.width", "wind.speed_mps"}
    assert "greater than or equal to 16" in fields["camera.width"]
    unknown = client.post("/api/flights", json={"scenario": "lab-ptb", "overrides": {"nope": 1}})
    assert unknown.status_code == 400 and unknown.json()["fields"][0]["field"] == "nope"
    assert client.post("/api/flights", json={"scenario": "../x"}).status_code == 400
    missing = client.post("/api/flights", json={"scenario": "no-such"})
    assert missing.status_code == 404 and "lab-ptb" in missing.json()["error"]
    assert (
        client.post("/api/flights", content=b"{").json()["error"] == "the request body is not JSON"
    )
    good = client.post(
        "/api/flights/validate", json={"scenario": "lab-ptb", "frames": 3, "overrides": SMALL}
    )
    assert good.status_code == 200
    assert good.json()["scenario"]["camera"]["width"] == 192
    assert client.get("/api/flights").json()["flights"] == []  # nothing was queued


def test_queued_flights_fly_one_after_the_other_with_a_live_feed(shell: dict[str, Any]) -> None:
    client, port, token = shell["client"], shell["port"], shell["token"]
    body = {"scenario": "lab-ptb", "frames": 3, "seed": 5, "overrides": SMALL}
    first = client.post("/api/flights", json=body).json()
    second = client.post("/api/flights", json={**body, "seed": 6}).json()
    assert first["state"] in ("queued", "starting") and second["state"] == "queued"
    feed = live(port, first["id"], token)
    kinds = [m["kind"] for m in feed]
    assert kinds.count("frame_acquired") == 3 and kinds.count("truth_pose") == 3
    start_ack = next(m for m in feed if m["kind"] == "ack")
    assert start_ack["command_kind"] == "start" and start_ack["accepted"] is True
    assert feed[-1] == {"kind": "end_of_flight", "state": "done", "error": None}
    done = wait_for(lambda: over(client, second["id"]))
    assert done["state"] == "done" and done["frames"] == 3
    for f in (first, second):
        summary = json.loads((shell["runs"] / f["id"] / "summary.json").read_text())
        assert summary["frames"] == 3
    seeds = [
        json.loads((shell["runs"] / f["id"] / "summary.json").read_text())["seed"]
        for f in (first, second)
    ]
    assert seeds == [5, 6]
    # The runs list has them: the shell serves what its flights wrote.
    ids = {r["id"] for r in client.get("/api/runs").json()["runs"]}
    assert {first["id"], second["id"]} <= ids


def test_pause_holds_the_frames_resume_goes_on_stop_ends_early(shell: dict[str, Any]) -> None:
    client = shell["client"]
    f = client.post(
        "/api/flights", json={"scenario": "lab-ptb", "frames": 40, "overrides": SMALL}
    ).json()
    fid = f["id"]
    wait_for(lambda: flight(client, fid)["frames"] >= 1)
    paused = client.post(f"/api/flights/{fid}/pause")
    assert paused.status_code == 202
    wait_for(lambda: flight(client, fid)["state"] == "paused")
    held = flight(client, fid)["frames"]
    time.sleep(1.5)
    assert flight(client, fid)["frames"] == held  # no frame while paused
    client.post(f"/api/flights/{fid}/resume")
    wait_for(lambda: flight(client, fid)["frames"] > held)
    stop = client.post(f"/api/flights/{fid}/stop").json()
    done = wait_for(lambda: over(client, fid))
    assert done["state"] == "done"
    acks = {c["command_id"]: c for c in done["commands"]}
    assert acks[stop["command_id"]] == {
        "command_id": stop["command_id"],
        "kind": "stop",
        "accepted": True,
        "reason": None,
    }
    summary = json.loads((shell["runs"] / fid / "summary.json").read_text())
    assert summary["frames"] == done["frames"] < 40
    assert summary["stopped_by_command"] == {"frames": done["frames"], "planned": 40}
    # Over: no link, so no command.
    late = client.post(f"/api/flights/{fid}/pause")
    assert late.status_code == 400 and "no link" in late.json()["error"]


def test_a_queued_flight_is_cancelled_and_an_uplink_is_acked(shell: dict[str, Any]) -> None:
    client = shell["client"]
    body = {"scenario": "lab-ptb", "frames": 30, "overrides": SMALL}
    running = client.post("/api/flights", json=body).json()["id"]
    queued = client.post("/api/flights", json=body).json()["id"]
    assert client.post(f"/api/flights/{queued}/stop").json()["state"] == "cancelled"
    wait_for(lambda: flight(client, running)["frames"] >= 1)
    taken = client.post(
        f"/api/flights/{running}/uplink",
        json={"kind": "trajectory_forecast", "nominal_speed_mps": 0.03},
    )
    refused = client.post(
        f"/api/flights/{running}/uplink",
        json={"kind": "route", "waypoints_xy_m": [[0.0, 9.0]]},
    )
    bad = client.post(
        f"/api/flights/{running}/uplink",
        json={"kind": "trajectory_forecast", "nominal_speed_mps": -3},
    )
    assert bad.status_code == 400 and "nominal_speed_mps" in bad.json()["error"]
    not_uplink = client.post(f"/api/flights/{running}/uplink", json={"kind": "fault"})
    assert not_uplink.status_code == 400
    ids = (taken.json()["command_id"], refused.json()["command_id"])

    def acked() -> dict[int, Any] | None:
        cmds = {c["command_id"]: c for c in flight(client, running)["commands"]}
        return cmds if all(cmds[i]["accepted"] is not None for i in ids) else None

    cmds = wait_for(acked)
    assert cmds[ids[0]]["accepted"] is True
    # The lab rig flies routes; one leaving the mock terrain's geofence is refused.
    assert cmds[ids[1]]["accepted"] is False and "geofence" in cmds[ids[1]]["reason"]
    client.post(f"/api/flights/{running}/stop")
    assert wait_for(lambda: over(client, running))["state"] == "done"
    assert flight(client, queued)["state"] == "cancelled"
    assert not (shell["runs"] / queued).exists()


def test_unknown_flight_and_no_token(shell: dict[str, Any]) -> None:
    client, port = shell["client"], shell["port"]
    assert client.get("/api/flights/nope").status_code == 404
    assert client.post("/api/flights/nope/pause").status_code == 404
    bare = httpx.get(f"http://127.0.0.1:{port}/api/flights")
    assert bare.status_code == 401
    wrong = httpx.post(
        f"http://127.0.0.1:{port}/api/flights",
        json={"scenario": "lab-ptb"},
        headers={"Authorization": "Bearer wrong-token_0123456789"},
    )
    assert wrong.status_code == 401


@pytest.fixture
def gondola_standin(tmp_path: Path) -> Iterator[tuple[str, subprocess.Popen[str]]]:
    """The gondola stand-in: a simulated gondola (``ilp fly --serve --hold``) in a process of
    its own, speaking the messages over the network as the real one will (issue 18)."""
    env = dict(os.environ, ILP_GONDOLA_TOKEN=STANDIN_TOKEN)
    argv = [sys.executable, "-m", "ilp.cli", "fly", str(ROOT / "scenarios" / "lab-ptb.yaml")]
    argv += ["--out", str(tmp_path / "standin"), "--frames", "3", "--no-report"]
    argv += ["--set", "camera.width=192", "--set", "camera.height=192"]
    argv += ["--serve", "127.0.0.1:0", "--hold"]
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, text=True
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.startswith("gondola link: listening on "), line
    try:
        yield line.rsplit(" ", 1)[1].strip(), proc
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()


def test_hardware_mode_connects_to_the_gondola_standin(
    shell: dict[str, Any], gondola_standin: tuple[str, subprocess.Popen[str]]
) -> None:
    client = shell["client"]
    address, proc = gondola_standin
    wrong = client.post(
        "/api/flights/connect", json={"address": address, "token": "wrong-token_0123456789"}
    )
    assert wrong.status_code == 400 and "wrong token" in wrong.json()["error"]
    assert (
        client.post("/api/flights/connect", json={"address": "nowhere", "token": "x"}).status_code
        == 400
    )
    f = client.post(
        "/api/flights/connect", json={"address": address, "token": STANDIN_TOKEN}
    ).json()
    assert f["mode"] == "hardware" and f["state"] == "running"
    time.sleep(0.5)
    assert flight(client, f["id"])["frames"] == 0  # the stand-in holds for its start
    client.post(f"/api/flights/{f['id']}/resume")
    ended = wait_for(lambda: over(client, f["id"]))
    assert ended["state"] == "disconnected" and ended["frames"] == 3
    assert proc.wait(timeout=120) == 0


def test_library_models_fly_and_go_up_as_uplinks(shell: dict[str, Any], tmp_path: Path) -> None:
    client = shell["client"]
    camera = CameraModel(width=176, height=144, fx=130.0, fy=130.0, cx=87.5, cy=71.5)
    path = write_ros_camera_info(tmp_path / "small.yaml", camera)
    item = client.post("/api/library/camera?name=small.yaml", content=path.read_bytes()).json()
    unknown = client.post("/api/flights", json={"scenario": "lab-ptb", "models": [{"id": "nope"}]})
    assert unknown.status_code == 404
    wrong_role = client.post(
        "/api/flights/validate",
        json={"scenario": "lab-ptb", "models": [{"id": item["id"], "role": "mola"}]},
    )
    assert wrong_role.status_code == 400 and "role" in wrong_role.json()["error"]
    f = client.post(
        "/api/flights", json={"scenario": "lab-ptb", "frames": 30, "models": [{"id": item["id"]}]}
    ).json()
    wait_for(lambda: flight(client, f["id"])["frames"] >= 1)
    sent = client.post(
        f"/api/flights/{f['id']}/uplink", json={"kind": "camera_model", "library_id": item["id"]}
    ).json()

    def ack() -> dict[str, Any] | None:
        c = {c["command_id"]: c for c in flight(client, f["id"])["commands"]}[sent["command_id"]]
        return c if c["accepted"] is not None else None

    answer = wait_for(ack)
    assert answer["accepted"] is False and "camera model during a flight" in answer["reason"]
    not_terrain = client.post(
        f"/api/flights/{f['id']}/uplink",
        json={"kind": "terrain_reference", "library_id": item["id"]},
    )
    assert not_terrain.status_code == 400 and "not terrain" in not_terrain.json()["error"]
    client.post(f"/api/flights/{f['id']}/stop")
    assert wait_for(lambda: over(client, f["id"]))["state"] == "done"
    summary = json.loads((shell["runs"] / f["id"] / "summary.json").read_text())
    assert (summary["camera"]["width"], summary["camera"]["height"]) == (176, 144)


def test_a_flight_that_fails_says_why_and_the_queue_goes_on(shell: dict[str, Any]) -> None:
    client = shell["client"]
    # Valid as a scenario (a path is a path), but no DEM: the flight's process fails.
    broken = {"terrain.source": "file", "terrain.path": "/etc/hostname", **SMALL}
    bad = client.post("/api/flights", json={"scenario": "lab-ptb", "overrides": broken}).json()
    good = client.post(
        "/api/flights", json={"scenario": "lab-ptb", "frames": 2, "overrides": SMALL}
    ).json()
    failed = wait_for(lambda: over(client, bad["id"]))
    assert failed["state"] == "failed"
    assert "ilp fly ended with exit status" in failed["error"] and "hostname" in failed["error"]
    assert "Traceback" not in failed["error"]
    assert wait_for(lambda: over(client, good["id"]))["state"] == "done"
