"""Time the shell's live feed: how soon a flight's messages reach the page, and what 20 viewers
cost the flight.

Targets (issue 17, on a 2-core machine): live updates reach the page within 1 s of the flight
publishing them; 20 concurrent viewers of a live flight leave its run time within 5 % of a
flight with no viewer. The peers, in the same run:

- for the latency, a ground of the benchmark's own connected straight to the gondola's link
  (a raw socket, no shell): each message's arrival there is "published"; the page's arrival
  of the same message, through the shell, is measured against it (the same machine's clock).
  Two arrivals in the page: the live socket's message (``WebSocket.onmessage`` in Chromium)
  and the frame shown (the live panel's frame line changing, seen by a MutationObserver);
- for the viewers, the same flight flown by the shell with no viewer, alternated with the
  flights with 20 (each viewer a WebSocket client reading the whole live feed), the run time
  being the flight's own ``timings_s.total_s``.

The gondola of the latency run is the gondola stand-in (``ilp fly --serve --hold``),
connected in the shell's hardware mode; the viewers' flights are the shell's own simulated
ones. The real ``ilp shell`` runs as a process on 127.0.0.1.

Run::

    .venv/bin/python benchmarks/bench_live.py [--frames 20] [--trials 3] [--viewers 20]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import secrets
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import websockets
from playwright.sync_api import sync_playwright

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
ILP = str(ROOT / ".venv" / "bin" / "ilp")
LAB = str(ROOT / "scenarios" / "lab-ptb.yaml")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Shell:
    def __init__(self, runs: Path) -> None:
        self.token = secrets.token_urlsafe(24)
        self.port = _free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.proc = subprocess.Popen(
            [ILP, "shell", "--runs", str(runs), "--port", str(self.port), "--token", self.token],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            cwd=ROOT,
        )
        self.http = httpx.Client(
            base_url=self.base, headers={"Authorization": f"Bearer {self.token}"}, timeout=60
        )
        deadline = time.monotonic() + 60
        while True:
            try:
                if self.http.get("/api/flights").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise SystemExit("ilp shell did not start")
            time.sleep(0.1)

    def wait_over(self, fid: str, timeout: float = 1800) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            f = self.http.get(f"/api/flights/{fid}").json()
            if f["state"] in ("done", "failed", "cancelled", "disconnected"):
                return dict(f)
            time.sleep(0.2)
        raise SystemExit(f"flight {fid} did not end")

    def stop(self) -> None:
        self.http.close()
        self.proc.terminate()
        self.proc.wait(timeout=60)


def _direct_ground(
    host: str, port: int, token: str, arrivals: dict[tuple[str, int], float]
) -> None:
    """The reference ground: straight to the gondola's link, each message's arrival time."""
    sock = socket.create_connection((host, port))
    hello = {"hello": "ilp", "role": "ground", "version": 1, "token": token}
    sock.sendall(json.dumps(hello).encode() + b"\n")
    buf = b""
    first = True
    while data := sock.recv(1 << 16):
        now = time.time()
        buf += data
        *lines, buf = buf.split(b"\n")
        for line in lines:
            if first:
                first = False
                continue
            m = json.loads(line)
            arrivals.setdefault((m["kind"], m["seq"]), now)
    sock.close()


_PAGE_PROBE = """
(flightId) => {
  window.__arrivals = [];
  window.__shown = [];
  const url = new URL(`api/flights/${encodeURIComponent(flightId)}/live`, location.href);
  url.protocol = "ws:";
  const ws = new WebSocket(url);
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    window.__arrivals.push([m.kind, m.seq ?? -1, Date.now()]);
  };
  const info = document.querySelector("[data-testid=live-frame-info]");
  new MutationObserver(() => {
    const n = /Frame (\\d+)/.exec(info.textContent || "");
    if (n) window.__shown.push([Number(n[1]), Date.now()]);
  }).observe(info, { childList: true, characterData: true, subtree: true });
}
"""


def latency(shell: Shell, frames: int) -> dict[str, Any]:
    """The live feed's latency on a stand-in gondola's flight, as the page sees it."""
    token = secrets.token_urlsafe(24)
    out = Path(tempfile.mkdtemp(prefix="bench-live-")) / "standin"
    argv = [sys.executable, "-m", "ilp.cli", "fly", LAB, "--out", str(out), "--frames", str(frames)]
    argv += ["--no-report", "--serve", "127.0.0.1:0", "--hold"]
    env = dict(os.environ, ILP_GONDOLA_TOKEN=token)
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, text=True
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    host, port = line.rsplit(" ", 1)[1].strip().rsplit(":", 1)
    direct: dict[tuple[str, int], float] = {}
    ground = threading.Thread(target=_direct_ground, args=(host, int(port), token, direct))
    ground.start()
    f = shell.http.post("/api/flights/connect", json={"address": f"{host}:{port}", "token": token})
    f.raise_for_status()
    fid = f.json()["id"]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True)
        page = browser.new_page(viewport={"width": 1440, "height": 1100})
        page.goto(f"{shell.base}/?token={shell.token}#flights&flight={fid}")
        page.get_by_test_id("live-panel").wait_for(state="visible")
        page.evaluate(_PAGE_PROBE, fid)
        shell.http.post(f"/api/flights/{fid}/resume").raise_for_status()
        shell.wait_over(fid)
        page.wait_for_timeout(500)
        arrivals = page.evaluate("window.__arrivals")
        shown = page.evaluate("window.__shown")
        browser.close()
    ground.join(timeout=60)
    proc.wait(timeout=120)
    proc.stdout.close()
    socket_ms = [
        t_ms - 1000.0 * direct[(kind, seq)]
        for kind, seq, t_ms in arrivals
        if (kind, seq) in direct and kind != "truth_pose"
    ]
    frame_seq = {}
    for (kind, seq), _ in direct.items():
        if kind == "frame_acquired":
            frame_seq[len(frame_seq)] = seq
    shown_ms = []
    seen: set[int] = set()
    for frame, t_ms in shown:
        if frame in seen or frame not in frame_seq:
            continue
        seen.add(frame)
        shown_ms.append(t_ms - 1000.0 * direct[("frame_acquired", frame_seq[frame])])
    return {"socket_ms": socket_ms, "shown_ms": shown_ms}


async def _viewer(url: str, counts: list[int]) -> None:
    async with websockets.connect(url, max_size=None) as ws:
        n = 0
        async for text in ws:
            n += 1
            if json.loads(text)["kind"] == "end_of_flight":
                break
        counts.append(n)


def flight_time(
    shell: Shell, runs: Path, frames: int, viewers: int, seed: int
) -> tuple[float, int]:
    """One simulated flight by the shell with ``viewers`` live viewers: its total_s, and the
    messages each viewer got (the least)."""
    body = {
        "scenario": "mars-default",
        "frames": frames,
        "seed": seed,
        "overrides": {"camera.width": 512, "camera.height": 512},
    }
    fid = shell.http.post("/api/flights", json=body).json()["id"]
    counts: list[int] = []
    url = f"ws://127.0.0.1:{shell.port}/api/flights/{fid}/live?token={shell.token}"

    async def watch() -> None:
        await asyncio.gather(*(_viewer(url, counts) for _ in range(viewers)))

    watcher = threading.Thread(target=lambda: asyncio.run(watch()))
    watcher.start()
    shell.wait_over(fid)
    watcher.join(timeout=120)
    summary = json.loads((runs / fid / "summary.json").read_text())
    return float(summary["timings_s"]["total_s"]), min(counts, default=0)


def _p(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=20, help="frames of each viewers' flight")
    ap.add_argument("--latency-frames", type=int, default=20, help="frames of the latency flight")
    ap.add_argument("--trials", type=int, default=3, help="flights with and without viewers each")
    ap.add_argument("--viewers", type=int, default=20)
    args = ap.parse_args()
    runs = Path(tempfile.mkdtemp(prefix="bench-live-runs-"))
    shell = Shell(runs)
    try:
        lat = latency(shell, args.latency_frames)
        s, f = lat["socket_ms"], lat["shown_ms"]
        print(
            f"latency, live socket in the page: {len(s)} messages, "
            f"median {statistics.median(s):.1f} ms, "
            f"p99 {_p(s, 0.99):.1f} ms, max {max(s):.1f} ms (target <= 1000 ms)"
        )
        print(
            f"latency, frame shown in the page: {len(f)} frames, "
            f"median {statistics.median(f):.1f} ms, "
            f"max {max(f):.1f} ms"
        )
        alone: list[float] = []
        watched: list[float] = []
        for k in range(args.trials):
            t0, _ = flight_time(shell, runs, args.frames, 0, seed=k)
            t1, got = flight_time(shell, runs, args.frames, args.viewers, seed=k)
            alone.append(t0)
            watched.append(t1)
            print(
                f"trial {k}: no viewer {t0:.2f} s, {args.viewers} viewers {t1:.2f} s "
                f"(each got {got} messages)"
            )
        ratio = statistics.median(watched) / statistics.median(alone)
        print(
            f"run time with {args.viewers} viewers / with none: {ratio:.3f} "
            f"(medians {statistics.median(watched):.2f} s / {statistics.median(alone):.2f} s; "
            "target <= 1.05)"
        )
    finally:
        shell.stop()


if __name__ == "__main__":
    main()
