"""The shell on a real server: the replay WebSocket (pacing, seek, pause, bad commands, the
token) over uvicorn in a thread, raw paths over a socket, and ``ilp shell`` itself as a
process (its URL, 127.0.0.1 only, a clean stop on SIGTERM and SIGINT, a port in use)."""

from __future__ import annotations

import http.client
import json
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from shell_process import served
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from ilp.cli import main
from ilp.ground.shell import create_app
from ilp.messages import encode
from ilp.record import read_record

#: The installed ``ilp`` command (the console script beside this interpreter).
ILP = str(Path(sys.executable).with_name("ilp"))
#: Flight seconds a test waits through at most at speed 100 before it seeks past the gap.
GAP_S = 150.0


@pytest.fixture(scope="module")
def port(runs_dir: Path, token: str) -> Iterator[int]:
    """The shell on uvicorn in a thread, on a free port of 127.0.0.1."""
    with served(create_app(runs_dir, token, None)) as port:
        yield port


@pytest.fixture(scope="module")
def record(runs_dir: Path) -> list[dict[str, Any]]:
    return [json.loads(encode(m)) for m in read_record(runs_dir / "a" / "flight.mcap")]


def _replay(port: int, query: str, **kwargs: Any) -> ClientConnection:
    return connect(f"ws://127.0.0.1:{port}/api/runs/a/replay?{query}", open_timeout=10, **kwargs)


def _next(ws: ClientConnection, timeout: float = 10.0) -> dict[str, Any]:
    message = json.loads(ws.recv(timeout=timeout))
    assert isinstance(message, dict)
    return message


def _until_state(ws: ClientConnection) -> dict[str, Any]:
    """The next replay_state answer (the messages sent before it are skipped)."""
    while True:
        m = _next(ws)
        if m["kind"] == "replay_state":
            return m


def _seek_points(record: list[dict[str, Any]]) -> dict[int, float]:
    """Where a client at speed 100 may skip a long idle gap without missing a message: after
    the i-th message, seek to the (i+1)-th's time when no earlier one is as late and no later
    one earlier."""
    points = {}
    for i in range(1, len(record)):
        t = record[i]["t_s"]
        if (
            t - record[i - 1]["t_s"] > GAP_S
            and all(m["t_s"] < t for m in record[:i])
            and all(m["t_s"] >= t for m in record[i:])
        ):
            points[i] = t
    return points


# ---------------------------------------------------------------------- the replay


def test_replay_at_speed_100_sends_the_record_in_order_then_its_end(
    port: int, token: str, record: list[dict[str, Any]]
) -> None:
    points = _seek_points(record)
    assert points  # the relay pass comes hours of flight time after the frames
    got: list[dict[str, Any]] = []
    arrived: list[float] = []
    with _replay(port, f"token={token}&speed=100") as ws:
        while True:
            m = _next(ws)
            if m["kind"] == "replay_state":
                continue
            if m["kind"] == "end_of_record":
                assert m == {"kind": "end_of_record"}
                break
            got.append(m)
            arrived.append(time.monotonic())
            if len(got) in points:
                ws.send(json.dumps({"seek_s": points[len(got)]}))
        # The socket stays open after the end: a seek replays again.
        ws.send(json.dumps({"seek_s": 0}))
        assert _until_state(ws)["t_s"] == 0.0
        assert _next(ws) == record[0]
    assert got == record
    # Paced by flight time over the speed: frame 1 came (t1 - t0) / 100 s after frame 0.
    first = [i for i, m in enumerate(got) if m["kind"] == "frame_acquired"]
    dt_s = (got[first[1]]["t_s"] - got[first[0]]["t_s"]) / 100
    waited = arrived[first[1]] - arrived[first[0]]
    assert 0.8 * dt_s <= waited <= dt_s + 1.0, (waited, dt_s)


def test_replay_from_a_time_pause_resume_and_seek(
    port: int, token: str, record: list[dict[str, Any]]
) -> None:
    frames = [m for m in record if m["kind"] == "frame_acquired"]
    t2 = frames[2]["t_s"]
    with _replay(port, f"token={token}&speed=100&from_s={t2}") as ws:
        first = _next(ws)
        assert first == frames[2]  # nothing before from_s
        batch = [m for m in record if m["t_s"] == t2]
        for want in batch[1:]:
            assert _next(ws) == want
        ws.send(json.dumps({"pause": True}))
        state = _next(ws)
        assert state["kind"] == "replay_state" and state["paused"] is True
        assert state["speed"] == 100.0 and t2 <= state["t_s"] < frames[3]["t_s"]
        with pytest.raises(TimeoutError):  # frame 3 was due in about 1 s
            ws.recv(timeout=1.5)
        ws.send(json.dumps({"pause": False, "speed": 50}))
        state = _next(ws)
        assert state["paused"] is False and state["speed"] == 50.0
        assert _next(ws, timeout=5) == frames[3]
        ws.send(json.dumps({"seek_s": frames[1]["t_s"]}))
        assert _until_state(ws)["t_s"] == frames[1]["t_s"]
        assert _next(ws) == frames[1]  # a seek back sends the messages again


#: Bad commands and what their errors say.
BAD_COMMANDS: list[tuple[str | bytes, str]] = [
    ("not json", "JSON object"),
    ("[1, 2]", "JSON object"),
    ('{"speed": NaN}', "JSON object"),
    ("{}", "empty command"),
    ('{"rewind": 1}', "unknown command 'rewind'"),
    ('{"speed": 0}', "speed must be in [1.0, 100.0]"),
    ('{"speed": 101}', "speed must be in [1.0, 100.0]"),
    ('{"speed": true}', "speed must be a number"),
    ('{"speed": "fast"}', "speed must be a number"),
    ('{"seek_s": "x"}', "seek_s must be a number"),
    ('{"seek_s": 1e999}', "seek_s must be finite"),
    ('{"pause": 1}', "pause must be true or false"),
    (b"\x00\x01", "JSON text"),
]


def test_bad_commands_get_errors_and_the_replay_goes_on(
    port: int, token: str, record: list[dict[str, Any]]
) -> None:
    with _replay(port, f"token={token}&speed=100") as ws:
        assert _next(ws) == record[0]
        for command, _ in BAD_COMMANDS:
            ws.send(command)
        errors = []
        while len(errors) < len(BAD_COMMANDS):
            m = _next(ws)
            assert m["kind"] != "replay_state"  # no bad command changed anything
            if m["kind"] == "error":
                assert set(m) == {"kind", "error"}
                errors.append(m["error"])
        for (command, says), error in zip(BAD_COMMANDS, errors, strict=True):
            assert says in error, (command, error)
        # The replay goes on: the next frame comes.
        while (m := _next(ws, timeout=5))["kind"] != "frame_acquired":
            pass
        assert m["frame"] == 1


def _refused(url: str, **kwargs: Any) -> tuple[int, dict[str, Any]]:
    with pytest.raises(InvalidStatus) as caught, connect(url, open_timeout=10, **kwargs):
        pass
    response = caught.value.response
    return response.status_code, json.loads(response.body)


def test_the_replay_needs_the_token(port: int, token: str) -> None:
    url = f"ws://127.0.0.1:{port}/api/runs/a/replay"
    status, body = _refused(url)
    assert status == 401 and "access token" in body["error"]
    assert _refused(f"{url}?token=wrong")[0] == 401
    assert _refused(url, additional_headers={"Cookie": f"ilp_shell_{port}=wrong"})[0] == 401
    # The page's cookie, the header or the URL's token opens it.
    for headers, query in (
        ({"Cookie": f"ilp_shell_{port}={token}"}, ""),
        ({"Authorization": f"Bearer {token}"}, ""),
        ({}, f"?token={token}"),
    ):
        with connect(f"{url}{query}", additional_headers=headers, open_timeout=10) as ws:
            assert _next(ws)["kind"] == "frame_acquired"
    # Not from another site's page.
    status, body = _refused(f"{url}?token={token}", origin="http://evil.example")
    assert status == 403 and "origin" in body["error"]


@pytest.mark.parametrize(
    ("path", "status", "says"),
    [
        ("a/replay?speed=0", 400, "speed"),
        ("a/replay?speed=fast", 400, "speed"),
        ("a/replay?from_s=nan", 400, "from_s"),
        ("a/replay?rate=2", 400, "rate"),
        ("b/replay?", 404, "flight record"),
        ("nosummary/replay?", 404, "no run"),
        ("%2e%2e/replay?", 404, "no run"),
        ("zz/replay?", 404, "no run"),
    ],
)
def test_a_bad_replay_request_is_refused_with_a_json_error(
    port: int, token: str, path: str, status: int, says: str
) -> None:
    sep = "" if path.endswith("?") else "&"
    got, body = _refused(f"ws://127.0.0.1:{port}/api/runs/{path}{sep}token={token}")
    assert got == status and says in body["error"], body


# ---------------------------------------------------------------------- raw requests


@pytest.mark.parametrize(
    "path",
    [
        "/api/runs/../../etc/passwd",
        "/api/runs/a/../../../etc/passwd",
        "/api/runs/../a",
        "/api/runs/..",
        "/api/runs/a/frames/../../../../etc/passwd/thumbnail",
        "/assets/../../../pyproject.toml",
        "/api/runs//etc/passwd",
    ],
)
def test_raw_dot_dot_paths_reach_no_file(port: int, token: str, path: str) -> None:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.request("GET", path, headers={"Authorization": f"Bearer {token}"})
        response = conn.getresponse()
        body = response.read()
    finally:
        conn.close()
    assert response.status == 404, (path, response.status, body)
    assert list(json.loads(body)) == ["error"]
    assert b"root:" not in body


# ---------------------------------------------------------------------- ilp shell


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start_shell(runs_dir: Path, port: int, cwd: Path) -> tuple[subprocess.Popen[str], str]:
    """``ilp shell`` in a process, and the URL it printed."""
    proc = subprocess.Popen(
        [ILP, "shell", "--runs", str(runs_dir), "--port", str(port), "--token", "T"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
    )
    lines: queue.Queue[str] = queue.Queue()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)
        lines.put("")

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    proc.reader = reader  # type: ignore[attr-defined]  # joined by _stop
    deadline = time.monotonic() + 60
    while True:
        try:
            line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
        except queue.Empty:
            proc.kill()
            raise AssertionError("ilp shell printed no URL within 60 s") from None
        if not line:
            raise AssertionError(f"ilp shell ended: {_stop(proc, None)}")
        if "?token=" in line:
            return proc, line.strip()


def _stop(proc: subprocess.Popen[str], sig: int | None) -> str:
    """Send ``sig`` (None: none), wait for the end, close the pipes and return what the
    process wrote on stderr."""
    if sig is not None:
        proc.send_signal(sig)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise
    finally:
        proc.reader.join(timeout=10)  # type: ignore[attr-defined]
        assert proc.stdout is not None and proc.stderr is not None
        stderr = proc.stderr.read()
        proc.stdout.close()
        proc.stderr.close()
    return stderr


def test_ilp_shell_serves_on_127_0_0_1_and_stops_cleanly(runs_dir: Path, tmp_path: Path) -> None:
    port = _free_port()
    proc, url = _start_shell(runs_dir, port, tmp_path)
    try:
        assert url == f"http://127.0.0.1:{port}/?token=T"
        r = httpx.get(
            f"http://127.0.0.1:{port}/api/runs", headers={"Authorization": "Bearer T"}, timeout=10
        )
        assert r.status_code == 200
        assert [run["id"] for run in r.json()["runs"]] == ["b", "a"]
        assert httpx.get(f"http://127.0.0.1:{port}/api/runs", timeout=10).status_code == 401
        # Bound to 127.0.0.1 only: another loopback address of this machine is not served.
        with pytest.raises(OSError), socket.create_connection(("127.0.0.2", port), timeout=5):
            pass
    finally:
        stderr = _stop(proc, signal.SIGTERM)
    assert proc.returncode == 0, stderr
    assert stderr == ""


def test_ctrl_c_ends_ilp_shell_cleanly(runs_dir: Path, tmp_path: Path) -> None:
    proc, _ = _start_shell(runs_dir, _free_port(), tmp_path)
    stderr = _stop(proc, signal.SIGINT)
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr and "interrupted" not in stderr


def test_a_port_in_use_is_one_error_line(runs_dir: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = subprocess.run(
            [ILP, "shell", "--runs", str(runs_dir), "--port", str(port)],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith(f"error: cannot listen on 127.0.0.1:{port}: the port is in use")
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "?token=" not in proc.stdout


def test_missing_runs_folder_and_bad_token_are_one_error_line(
    tmp_path: Path, runs_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["shell", "--runs", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --runs: the runs folder") and "does not exist" in err
    assert main(["shell", "--runs", str(runs_dir), "--token", "has space"]) == 2
    assert "token" in capsys.readouterr().err
    assert main(["shell", "--runs", str(runs_dir), "--port", "70000"]) == 2
