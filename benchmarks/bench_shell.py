"""Time the shell on a run folder: its API's latency and how soon a run is ready in the page.

Targets (issue 17, on a 2-core machine): the run list and a run's summary answer with a p99
of at most 50 ms; a 120-frame run is ready in the page within 1.5 s. The peers, in the same
run:

- for the API, Python's own static file server (``python -m http.server``) serving the same
  ``summary.json`` over the same loopback: the floor of an HTTP answer from Python here;
- for the page, the run's self-contained ``report.html`` opened in the same browser (the
  static report every run already has), timed to its ``load`` event.

A run is *ready* when the page shows all of it: the true track through every frame, the
frame counter at the last frame, the last thumbnail decoded and the altitude plot holding
every frame. The real ``ilp shell`` is started as a process on 127.0.0.1 and stopped at the
end; the browser is Debian's chromium, headless, a fresh context (no cache) each time.

Run::

    .venv/bin/python benchmarks/bench_shell.py --runs RUNS_DIR [--run ID] [--requests 500]

``RUNS_DIR`` holds the run folders (e.g. ``ilp fly scenarios/mars-default.yaml --out
RUNS_DIR/mars-default``); the run timed is ``--run``, or the one with the most frames.
"""

from __future__ import annotations

import argparse
import json
import secrets
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import httpx
from playwright.sync_api import sync_playwright

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(
    cmd: list[str], ready_url: str, headers: dict[str, str] | None = None
) -> subprocess.Popen[bytes]:
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(ready_url, headers=headers, timeout=1.0).status_code == 200:
                return proc
        except httpx.TransportError:
            time.sleep(0.1)
    proc.kill()
    raise SystemExit(f"bench_shell: {' '.join(cmd)} did not answer {ready_url}")


def _latencies_ms(url: str, n: int, headers: dict[str, str] | None = None) -> list[float]:
    """Wall time of ``n`` GETs of ``url`` on one keep-alive connection, after 20 to warm up."""
    out = []
    with httpx.Client(headers=headers, timeout=10.0) as client:
        for k in range(n + 20):
            t0 = time.perf_counter()
            r = client.get(url)
            dt = time.perf_counter() - t0
            if r.status_code != 200:
                raise SystemExit(f"bench_shell: {url} answered {r.status_code}")
            if k >= 20:
                out.append(dt * 1e3)
    return out


def _p(values: list[float], q: float) -> float:
    return statistics.quantiles(values, n=100, method="inclusive")[int(q) - 1]


def _ready_s(browser: object, url: str, frames: int, last: int) -> float:
    context = browser.new_context(viewport={"width": 1440, "height": 1300})  # type: ignore[attr-defined]
    page = context.new_page()
    t0 = time.perf_counter()
    page.goto(url)
    page.wait_for_function(
        """([frames, last]) => {
            const track = document.querySelector('[data-testid=track-true]');
            const counter = document.querySelector('[data-testid=frame-counter]');
            const thumb = document.querySelector('[data-testid=thumbnail]');
            const alt = document.querySelector('[data-testid=plot-altitude]');
            return track && track.getAttribute('data-points') === String(frames)
                && counter && counter.getAttribute('data-frame') === String(last)
                && thumb && thumb.complete && thumb.naturalWidth > 0
                && alt && alt.getAttribute('data-points') === String(frames);
        }""",
        arg=[frames, last],
        timeout=60_000,
    )
    dt = time.perf_counter() - t0
    context.close()
    return dt


def _report_load_s(browser: object, path: Path) -> float:
    context = browser.new_context(viewport={"width": 1440, "height": 1300})  # type: ignore[attr-defined]
    page = context.new_page()
    t0 = time.perf_counter()
    page.goto(path.as_uri(), wait_until="load")
    dt = time.perf_counter() - t0
    context.close()
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--run", default=None)
    ap.add_argument("--requests", type=int, default=500)
    ap.add_argument("--loads", type=int, default=5)
    args = ap.parse_args()
    runs = args.runs.resolve()
    found = {p.name: json.loads((p / "summary.json").read_text()) for p in runs.iterdir()
             if (p / "summary.json").is_file()}  # fmt: skip
    if not found:
        raise SystemExit(f"bench_shell: no run folder in {runs}")
    run = args.run or max(found, key=lambda k: found[k]["frames"])
    frames = int(found[run]["frames"])
    with (runs / run / "trajectory.csv").open() as fh:
        last = int(fh.read().strip().splitlines()[-1].split(",")[0])

    token = secrets.token_urlsafe(24)
    port, peer_port = _free_port(), _free_port()
    base = f"http://127.0.0.1:{port}"
    auth = {"Authorization": f"Bearer {token}"}
    shell = _start(
        [str(ROOT / ".venv/bin/ilp"), "shell", "--runs", str(runs), "--port", str(port),
         "--token", token],
        f"{base}/api/runs",
        auth,
    )  # fmt: skip
    peer = _start(
        [sys.executable, "-m", "http.server", str(peer_port), "--bind", "127.0.0.1",
         "--directory", str(runs / run)],
        f"http://127.0.0.1:{peer_port}/summary.json",
    )  # fmt: skip
    try:
        rows = []
        for name, url, headers in (
            ("GET /api/runs", f"{base}/api/runs", auth),
            (f"GET /api/runs/{run}", f"{base}/api/runs/{run}", auth),
            (
                "peer: http.server GET summary.json",
                f"http://127.0.0.1:{peer_port}/summary.json",
                None,
            ),
        ):
            lat = _latencies_ms(url, args.requests, headers)
            rows.append((name, statistics.median(lat), _p(lat, 99)))
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True)
            ready = [_ready_s(browser, f"{base}/?token={token}#run={run}", frames, last)
                     for _ in range(args.loads)]  # fmt: skip
            report = [
                _report_load_s(browser, runs / run / "report.html") for _ in range(args.loads)
            ]
            browser.close()
    finally:
        for proc in (shell, peer):
            proc.terminate()
            proc.wait(timeout=15)

    print(f"ilp shell on {run} ({frames} frames), {args.requests} requests each, 127.0.0.1:")
    print(f"  {'request':40s} {'p50 ms':>8s} {'p99 ms':>8s}")
    for name, p50, p99 in rows:
        print(f"  {name:40s} {p50:8.2f} {p99:8.2f}")
    peer_p99 = rows[2][2]
    print(f"  p99 ratio to the peer: run list {rows[0][2] / peer_p99:.2f}, "
          f"summary {rows[1][2] / peer_p99:.2f} (target p99 <= 50 ms)")  # fmt: skip
    med_ready, med_report = statistics.median(ready), statistics.median(report)
    print(f"  run ready in the page: median {med_ready:.2f} s, max {max(ready):.2f} s "
          f"over {args.loads} loads (target <= 1.5 s)")  # fmt: skip
    print(f"  peer: its report.html loaded: median {med_report:.2f} s; "
          f"ratio {med_ready / med_report:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
