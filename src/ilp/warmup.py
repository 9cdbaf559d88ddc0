"""Fill numba's on-disk cache and build the ahead-of-time kernels at set-up: no first call compiles.

Every numba function of ILP is compiled with ``cache=True``: its machine code goes to the
``__pycache__`` folder beside its source (an ``*.nbi`` index and ``*.nbc`` code per function)
and a later process loads it instead of compiling, as long as the source file is unchanged.
numba 0.68 stamps the index with a SHA-256 of the file's content (not its modification time),
so a fresh clone's cache stays valid from the set-up on, whatever its files' times; editing a
file recompiles its functions on their next call. The code is also keyed on the CPU: a
cache made on another machine is not used. ``python -m ilp.warmup`` (run by
``scripts/setup``) runs once the paths users run, so that every function they reach is
compiled for the argument types they give it and stored:

- a short flight of the default scenario with small frames (3 frames of 256 × 256): the
  simulator (terrain, craters, channels, dunes, rendering and ray casting), tracking, stereo,
  the DEM grid and mosaic, every science level (coarse, ridges, segments, texture: a short
  flight assesses its frames after the last one, with the same code as in flight) and the
  downlink;
- the laboratory scenario, 2 small frames, with its lamp moved to the south: shadows swept
  along the rows (the Mars scenarios' morning sun sweeps them along the columns); its
  downlink off, as it has no numba code and the first flight ran it;
- a truth terrain from a DEM file (``terrain.source: file``, its bicubic base);
- terrain features and morphometry of float32 and float64 DEMs with the options of ``ilp
  terrain features`` and ``ilp terrain morphometry``, in a process that has numba;
- and, for the processes without numba (``ilp terrain features``: numba's import and cache
  load alone take about 0.5 s), the morphometry kernels compiled ahead of time into an
  extension module (:func:`ilp._morphometry_numba.build_ahead_of_time`, about 10 s, once per
  version of the kernels; without a C compiler those processes run the kernels' NumPy twins).

Longer flights compile nothing more: after this warm-up a 20-frame flight (science in flight,
absolute fixes) and the laboratory's own lamp compiled no function (measured with numba's
compile events, as ``tests/test_warmup.py`` does for a 3-frame flight and the features).

Run::

    python -m ilp.warmup
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["main", "warm_up"]

#: The repository root (the package is installed editable from ``src/``).
ROOT = Path(__file__).resolve().parents[2]

#: Small frames: the code paths of a full-size flight at a fraction of its time.
_SMALL = ["camera.width=256", "camera.height=256"]


def _flight(scenario: Path, overrides: list[str], frames: int) -> None:
    from ilp.scenario import load_scenario
    from ilp.sim.flight import fly

    sc = load_scenario(scenario, overrides).with_frames(frames)
    with tempfile.TemporaryDirectory(prefix="ilp-warmup-") as tmp:
        fly(sc, tmp)


def _morphometry() -> None:
    import numba  # noqa: F401 - loaded, so that ilp.morphometry runs (and caches) its numba kernels
    import numpy as np
    from rasterio.transform import Affine

    from ilp import morphometry as mo
    from ilp.dem import Dem

    rng = np.random.default_rng(0)
    z = np.cumsum(np.cumsum(rng.normal(0.0, 1.0, (48, 40)), axis=0), axis=1)
    z[20:23, 15:17] = np.nan  # a hole: its halo is no data
    for dtype in (np.float32, np.float64):
        dem = Dem(z.astype(dtype), Affine(10.0, 0.0, 0.0, 0.0, -10.0, 0.0))
        nt = mo.noise_thresholds(0.5, 5, mo.cell_size(dem))
        options: list[dict[str, Any]] = [
            dict(size=3),
            dict(size=5, exponent=1.0),
            dict(size=5, constrained=True, zscale=2.0),
            dict(size=3, auto_fraction=0.3),
            dict(size=5, exponent=1.0, auto_fraction=0.3),
            dict(
                size=5,
                slope_tolerance=nt.slope_tolerance,
                curvature_tolerance=nt.curvature_tolerance,
            ),
        ]
        for kw in options:
            mo.features(dem, **kw)
        for name in mo.VARIABLES:
            mo.morphometry(dem, name, 3)
            mo.morphometry(dem, name, 5, exponent=1.0, constrained=True)


def _file_terrain() -> None:
    """A truth terrain from a DEM file (``terrain.source: file``): its bicubic base."""
    import numpy as np
    from rasterio.transform import Affine

    from ilp.dem import Dem, write_dem
    from ilp.mars import FlightFrame
    from ilp.scenario import TerrainSpec
    from ilp.sim.terrain import make_terrain

    frame = FlightFrame(32.0, 20.0)
    z = np.cumsum(np.random.default_rng(0).normal(0.0, 5.0, (64, 64)), axis=0)
    with tempfile.TemporaryDirectory(prefix="ilp-warmup-") as tmp:
        grid = Affine(100.0, 0.0, -3200.0, 0.0, -100.0, 3200.0)
        path = write_dem(Path(tmp) / "dem.tif", Dem(z.astype(np.float32), grid, frame.crs))
        terrain = make_terrain(TerrainSpec(source="file", path=path), 10.0, 1, frame)
        terrain.synthesize(-500.0, -500.0, 500.0, 500.0)


def _ahead_of_time() -> str:
    """Build the morphometry kernels' ahead-of-time module unless it is built for this source.

    Returns what happened: ``"built"``, ``"up to date"`` or why it could not be built (then
    the processes without numba run the NumPy twins of the kernels).
    """
    from ilp import morphometry

    if morphometry._aot_kernels() is not None:
        return "up to date"
    from ilp._morphometry_numba import build_ahead_of_time

    try:
        build_ahead_of_time()
    except Exception as exc:  # no C compiler, no setuptools: the NumPy twins serve
        return f"not built ({type(exc).__name__}: {exc})"
    morphometry._aot_kernels.cache_clear()
    return "built" if morphometry._aot_kernels() is not None else "not loadable"


def warm_up(root: Path = ROOT) -> dict[str, Any]:
    """Run the paths users run once; numba compiles and caches what they need.

    Parameters
    ----------
    root : Path
        The repository, whose ``scenarios/`` are flown.

    Returns
    -------
    dict
        ``"seconds"``: each step's time (``flight``, ``lab``, ``file terrain``,
        ``morphometry``, ``ahead of time``) and the ``total``; ``"compiled"``: how many numba
        functions (signatures) the steps before the ahead-of-time build compiled (0 when the
        cache already held everything); ``"ahead_of_time"``: what became of the
        ahead-of-time module (see :func:`_ahead_of_time`).
    """
    from numba.core import event

    compiled = 0

    class Count(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            nonlocal compiled
            compiled += 1

        def on_end(self, ev: event.Event) -> None:
            pass

    listener = Count()
    seconds: dict[str, float] = {}
    event.register("numba:compile", listener)
    try:
        steps = [
            ("flight", lambda: _flight(root / "scenarios" / "mars-default.yaml", _SMALL, 3)),
            (
                "lab",
                lambda: _flight(
                    root / "scenarios" / "lab-ptb.yaml",
                    [*_SMALL, "light.azimuth_deg=180", "downlink.enabled=false"],
                    2,
                ),
            ),
            ("file terrain", _file_terrain),
            ("morphometry", _morphometry),
        ]
        for name, step in steps:
            t0 = time.perf_counter()
            step()
            seconds[name] = time.perf_counter() - t0
    finally:
        event.unregister("numba:compile", listener)
    t0 = time.perf_counter()
    aot = _ahead_of_time()
    seconds["ahead of time"] = time.perf_counter() - t0
    seconds["total"] = sum(seconds.values())
    return {"seconds": seconds, "compiled": compiled, "ahead_of_time": aot}


def main(argv: list[str] | None = None) -> int:
    """``python -m ilp.warmup``: warm the cache up and print one line of what it did."""
    args = sys.argv[1:] if argv is None else argv
    if args:
        print("usage: python -m ilp.warmup", file=sys.stderr)
        return 2
    done = warm_up()
    s = done["seconds"]
    print(
        f"warm-up: numba cache filled in {s['total']:.1f} s, {done['compiled']} functions "
        f"compiled (default flight, 3 small frames {s['flight']:.1f} s; laboratory, 2 frames "
        f"{s['lab']:.1f} s; a DEM-file terrain {s['file terrain']:.1f} s; terrain features and "
        f"morphometry {s['morphometry']:.1f} s); morphometry kernels ahead of time: "
        f"{done['ahead_of_time']} ({s['ahead of time']:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
