"""Run a timing script in GRASS GIS (the benchmarks' peer) and read what it printed.

The script runs in a temporary XY location with ``OMP_NUM_THREADS=1``; each line it prints
as ``KEY SECONDS`` is one timing, and ``g.version``'s ``GRASS ...`` line names the version.
The whole ``grass`` process (session start, the script, clean-up) is timed too.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Sequence


def run_grass(script: str, args: Sequence[str], keys: Sequence[str]) -> dict[str, object] | None:
    """Run ``script`` (bash) with ``args``; the timings of each of ``keys`` and the version.

    The returned ``"wall"`` is the seconds of the whole ``grass`` process, from its start to
    its exit. Returns ``None`` when GRASS is not installed (``scripts/setup-peers``).
    """
    if shutil.which("grass") is None:
        return None
    with tempfile.NamedTemporaryFile("w", suffix=".sh", delete=False) as f:
        f.write(script)
        path = f.name
    env = dict(os.environ, OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(
            ["grass", "--tmp-location", "XY", "--exec", "bash", path, *args],
            capture_output=True, text=True, env=env, check=True,
        )  # fmt: skip
    finally:
        wall = time.perf_counter() - t0
        os.unlink(path)
    times: dict[str, list[float]] = {k: [] for k in keys}
    version = ""
    for line in proc.stdout.splitlines():
        key, _, value = line.partition(" ")
        if key in times:
            times[key].append(float(value))
        elif line.startswith("GRASS "):
            version = line.strip()
    return {"times": times, "version": version, "wall": wall}
