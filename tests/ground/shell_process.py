"""What the shell's browser tests share: ``ilp shell`` as a real process on a free port of
127.0.0.1, Debian's chromium through Playwright, screenshots kept as artefacts (never compared
pixel by pixel), and the page's console watched for errors."""

from __future__ import annotations

import queue
import re
import secrets
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from fastapi import FastAPI
from playwright.sync_api import Browser, ConsoleMessage, Page, expect

from ilp.ground.shell import Server, listen

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
INDEX = ROOT / "web" / "dist" / "index.html"
ARTIFACTS = ROOT / "test-artifacts" / "shell-browser"
#: Seconds for the server to print its URL.
START_TIMEOUT_S = 60.0
#: Milliseconds a page step may take.
STEP_MS = 20_000


def skip_without_browser() -> None:
    """Skip the calling module when chromium or the front end's build is missing (both come
    from scripts/setup)."""
    if not CHROMIUM.is_file():
        pytest.skip(
            f"{CHROMIUM} is missing: scripts/setup installs Debian's chromium for these tests",
            allow_module_level=True,
        )
    if not INDEX.is_file():
        pytest.skip(
            f"{INDEX.relative_to(ROOT)} is missing: scripts/setup builds the front end "
            "(npm ci && npm run build in web/)",
            allow_module_level=True,
        )


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ShellProcess:
    """``ilp shell --runs RUNS`` as a subprocess on a free port, with a token of its own."""

    def __init__(self, runs: Path) -> None:
        self.token = secrets.token_urlsafe(24)
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.lines: list[str] = []
        argv = [str(ROOT / ".venv" / "bin" / "ilp"), "shell", "--runs", str(runs)]
        argv += ["--port", str(self.port), "--token", self.token]
        self.proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT
        )
        self._printed: queue.Queue[str | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            self._printed.put(line)
        self._printed.put(None)

    def wait_for_url(self) -> str:
        """The URL with the token the shell printed, once it did."""
        want = re.compile(rf"http://127\.0\.0\.1:{self.port}/\?token=\S+")
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                line = self._printed.get(timeout=0.2)
            except queue.Empty:
                continue
            if line is None:
                break
            found = want.search(line)
            if found:
                return found.group(0)
        output = "\n".join(self.lines)
        raise AssertionError(f"ilp shell printed no URL (exit {self.proc.poll()}):\n{output}")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=15)
        self._reader.join(timeout=5)
        assert self.proc.stdout is not None
        self.proc.stdout.close()


def running_shell(runs: Path) -> Iterator[ShellProcess]:
    """A shell on ``runs`` for a fixture to yield; stopped after."""
    server = ShellProcess(runs)
    try:
        server.wait_for_url()
        yield server
    finally:
        server.stop()


def open_page(
    browser: Browser, height: int, step_ms: int = STEP_MS, *, expect_waits: bool = False
) -> Iterator[Page]:
    """A fresh page (a context and cookies of its own) 1440 px wide and ``height`` tall, its
    steps given ``step_ms``, for a fixture to yield; with ``expect_waits`` Playwright's
    assertions wait as long (their default again after). Closed after."""
    context = browser.new_context(viewport={"width": 1440, "height": height})
    context.set_default_timeout(step_ms)
    if expect_waits:
        expect.set_options(timeout=step_ms)
    try:
        yield context.new_page()
    finally:
        if expect_waits:
            expect.set_options(timeout=None)
        context.close()


def shot(page: Page, name: str) -> None:
    """A full-page screenshot into the artefacts."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


def watch_console(page: Page) -> list[str]:
    """The page's console errors and warnings and its uncaught errors, as they come."""
    problems: list[str] = []

    def note(message: ConsoleMessage) -> None:
        if message.type in ("error", "warning"):
            problems.append(f"{message.type}: {message.text}")

    page.on("console", note)
    page.on("pageerror", lambda exc: problems.append(f"page error: {exc}"))
    return problems


@contextmanager
def served(app: FastAPI) -> Iterator[int]:
    """The shell's application on uvicorn in a thread, on a free port of 127.0.0.1: the
    port; the server is stopped when the block ends."""
    sock = listen("127.0.0.1", 0)
    server = Server(app)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "the server did not start"
        time.sleep(0.01)
    try:
        yield int(sock.getsockname()[1])
    finally:
        server.should_exit = True
        thread.join(timeout=60)
        sock.close()
        assert not thread.is_alive()
