"""Start-up of the ``ilp`` command: ``--help``, ``--version``, ``version`` and a usage error.

The target (issue 16): ``ilp --help`` and ``ilp version`` in at most 0.3 s, process start to
exit. The peer in the same run is the bare interpreter (``python -c pass``), what any Python
command pays before it imports anything; each command is run ``--runs`` times after one
warm-up and the median is reported.

Run::

    .venv/bin/python benchmarks/bench_cli.py [--runs 11]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

ILP = str(Path(sys.executable).with_name("ilp"))
CASES = {
    "python -c pass (peer)": [sys.executable, "-c", "pass"],
    "ilp --help": [ILP, "--help"],
    "ilp --version": [ILP, "--version"],
    "ilp version": [ILP, "version"],
    "ilp fly --help": [ILP, "fly", "--help"],
    "ilp frobnicate (usage error)": [ILP, "frobnicate"],
}


def _median_s(cmd: list[str], runs: int) -> float:
    subprocess.run(cmd, capture_output=True, check=False)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=False)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=11)
    args = parser.parse_args()
    peer = None
    for name, cmd in CASES.items():
        t = _median_s(cmd, args.runs)
        peer = peer or t
        print(f"{name:30s} {t * 1e3:7.0f} ms  ({t / peer:5.1f}x the bare interpreter)")


if __name__ == "__main__":
    main()
