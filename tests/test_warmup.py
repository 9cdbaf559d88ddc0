"""The set-up's numba warm-up: after it, a fresh process compiles nothing on the users' paths.

Two fresh interpreters: the first runs ``python -m ilp.warmup`` (what ``scripts/setup`` runs;
with the cache already full it only loads), the second counts numba's compile events
(``numba.core.event``, ``"numba:compile"``: a dispatcher compiling, which a cache hit never
broadcasts) while it flies 3 small frames of the default scenario and runs ``ilp terrain
features`` (unweighted, weighted and with ``--auto-fraction``). None may compile, and the
morphometry kernels compiled ahead of time (for processes without numba) must be there.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHECK = r"""
import collections, json, sys, tempfile
from pathlib import Path

from numba.core import event

compiled = collections.Counter()


class Count(event.Listener):
    def on_start(self, ev):
        d = ev.data["dispatcher"]
        name = f"{d.py_func.__module__}.{d.py_func.__qualname__}"
        compiled[f"{name}{tuple(str(a) for a in ev.data['args'])}"] += 1

    def on_end(self, ev):
        pass


event.register("numba:compile", Count())

from ilp.cli import main
from ilp.scenario import load_scenario
from ilp.sim.flight import fly

root = Path(sys.argv[1])
small = ["camera.width=256", "camera.height=256"]
scenario = load_scenario(root / "scenarios" / "mars-default.yaml", small).with_frames(3)
dem = str(root / "tests" / "data" / "grass" / "rough.tif")
with tempfile.TemporaryDirectory() as tmp:
    fly(scenario, tmp)
    out = str(Path(tmp) / "features.tif")
    for extra in ([], ["--exponent", "1"], ["--auto-fraction", "0.3"]):
        assert main(["terrain", "features", dem, out, "--size", "9", *extra]) == 0
from ilp import morphometry

print(json.dumps({"compiled": sorted(compiled), "aot": morphometry._aot_kernels() is not None}))
"""


def test_nothing_compiles_after_the_warm_up() -> None:
    warm = subprocess.run(
        [sys.executable, "-m", "ilp.warmup"], capture_output=True, text=True, cwd=ROOT
    )
    assert warm.returncode == 0, warm.stderr
    assert warm.stdout.startswith("warm-up: numba cache filled"), warm.stdout
    check = subprocess.run(
        [sys.executable, "-c", CHECK, str(ROOT)], capture_output=True, text=True, cwd=ROOT
    )
    assert check.returncode == 0, check.stderr
    found = json.loads(check.stdout.strip().splitlines()[-1])
    assert found["compiled"] == [], "compiled after the warm-up:\n  " + "\n  ".join(
        found["compiled"]
    )
    # And the morphometry kernels of the processes without numba are built ahead of time.
    assert found["aot"], warm.stdout
