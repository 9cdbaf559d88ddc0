"""A flight's on-board richness ranked against the truth, written into its run folder.

``ilp evaluate richness RUN`` (:mod:`ilp.cli.evaluate`) computes it on demand, after a flight:
the truth score needs the terrain rebuilt from the scenario (12–36 s a default flight, most of
it the terrain), which ``ilp fly`` does not spend. :func:`richness_ranking` checks first that
the scenario file ``summary.json`` names is the one the run flew (:func:`flown_scenario`: its
validated scenario's SHA-256 is the summary's), ranks the frames (:func:`ilp.sim.calibrate.
rank_flight`) and returns the document :func:`write_ranking` writes to
``truth/richness_ranking.json`` (:data:`RANKING_FILE`), which the shell serves
(docs/shell.md, *A run's products*)::

    {"schema": "ilp.richness_ranking", "schema_version": 1, "ilp_version", "created_utc",
     "run", "scenario": {"file", "sha256", "file_sha256", "overrides"}, "science_sha256",
     "frames_rated", "frames", "skipped": {reason: n}, "spearman_rho", "kendall_tau",
     "pairs": [{"frame", "richness", "truth"}, ...], "elapsed_s"}

``spearman_rho`` and ``kendall_tau`` are null for fewer than three frames or a constant
series (``note`` says so).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import kendalltau

from ilp import __version__
from ilp.errors import InputError
from ilp.scenario import load_scenario
from ilp.sim.calibrate import rank_flight, scenario_path, spearman
from ilp.sim.summary import scenario_digest

__all__ = [
    "RANKING_FILE",
    "RANKING_SCHEMA",
    "RANKING_SCHEMA_VERSION",
    "FlownScenario",
    "flown_scenario",
    "kendall",
    "richness_ranking",
    "write_ranking",
]

RANKING_FILE = "truth/richness_ranking.json"
"""Where the ranking is written, relative to the run folder."""
RANKING_SCHEMA = "ilp.richness_ranking"
"""The document's ``schema``."""
RANKING_SCHEMA_VERSION = 1
"""The document's ``schema_version``."""


@dataclass(frozen=True)
class FlownScenario:
    """The scenario file a run flew, checked.

    Attributes
    ----------
    path : Path
        The file, resolved as :func:`ilp.sim.calibrate.scenario_path` resolves it.
    sha256 : str
        SHA-256 (hex) of the validated scenario it gives with the run's seed (and, where that
        is what the run flew, its number of frames): ``summary.json``'s ``scenario.sha256``.
    file_sha256 : str
        SHA-256 (hex) of the file's bytes.
    """

    path: Path
    sha256: str
    file_sha256: str


def _summary(run: Path) -> dict[str, Any]:
    path = run / "summary.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected a JSON object")
    return doc


def flown_scenario(
    run_dir: str | Path,
    scenario_root: str | Path | None = None,
    overrides: Sequence[str] = (),
) -> FlownScenario:
    """The scenario file ``summary.json`` names, if it still describes what the run flew.

    The file is loaded with ``overrides`` and the run's seed, as the ranking rebuilds the
    terrain from it, and its validated scenario's SHA-256 compared with the summary's
    ``scenario.sha256`` (that of the scenario flown, overrides applied), as it is and with the
    run's number of frames (an ``ilp fly --frames N``).

    Parameters
    ----------
    run_dir : str or Path
        A run folder of ``ilp fly``.
    scenario_root : str or Path, optional
        Where a relative scenario path is looked for (default: the current folder; then the
        run folder).
    overrides : sequence of str
        The ``--set`` overrides (``key.sub=value``) the run was flown with.

    Raises
    ------
    InputError
        If the summary names no scenario file or no SHA-256, the file is not there or not a
        scenario, or it gives another scenario than the run flew (changed since, or the
        flight had other ``--set`` overrides): ranking it would judge another terrain.
    """
    run = Path(run_dir)
    summary = _summary(run)
    path = scenario_path(run, summary, scenario_root)
    want = (summary.get("scenario") or {}).get("sha256")
    if not isinstance(want, str) or not want:
        raise InputError(
            f"{run / 'summary.json'}: has no scenario.sha256, so {path} cannot be checked "
            "against what the run flew"
        )
    try:
        seed = int(summary["seed"])
        frames = int(summary["frames"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{run / 'summary.json'}: needs seed and frames") from None
    sc = load_scenario(path, [*overrides, f"seed={seed}"])
    digests = {scenario_digest(sc), scenario_digest(sc.with_frames(frames))}
    if want not in digests:
        got = scenario_digest(sc)
        raise InputError(
            f"{path}: is not the scenario the run flew (its SHA-256 {got[:12]}… is not "
            f"summary.json's {want[:12]}…): the file changed since, or the flight had other "
            "--set overrides (give them as it did); the truth would be another terrain's, so "
            "it is not ranked"
        )
    return FlownScenario(path, want, hashlib.sha256(path.read_bytes()).hexdigest())


def kendall(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Kendall's τ-b (scipy); NaN for fewer than three pairs or a constant, as
    :func:`ilp.sim.calibrate.spearman`."""
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return math.nan
    return float(kendalltau(a, b).statistic)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def richness_ranking(
    run_dir: str | Path,
    *,
    scenario_root: str | Path | None = None,
    progress: Callable[[int, int | None], None] | None = None,
    overrides: Sequence[str] = (),
) -> dict[str, Any]:
    """The ranking document of a run (the module's schema), its scenario checked first.

    Parameters
    ----------
    run_dir : str or Path
        A run folder of ``ilp fly`` with ``science.json``.
    scenario_root, overrides
        As :func:`flown_scenario`.
    progress : callable, optional
        ``progress(done, total)`` over the rated frames (:func:`ilp.sim.calibrate.
        frame_samples`).

    Raises
    ------
    InputError
        From :func:`flown_scenario`, or a run file missing or malformed.
    """
    started = time.perf_counter()
    run = Path(run_dir)
    if not run.is_dir():
        raise InputError(f"{run}: not a run folder (no such folder)")
    science = run / "science.json"
    if not science.is_file():
        raise InputError(f"{science}: no such file (the flight rated no frame on board)")
    scenario = flown_scenario(run, scenario_root, overrides)
    science_sha = hashlib.sha256(science.read_bytes()).hexdigest()
    r = rank_flight(run, scenario_root=scenario_root, progress=progress, overrides=overrides)
    doc: dict[str, Any] = {
        "schema": RANKING_SCHEMA,
        "schema_version": RANKING_SCHEMA_VERSION,
        "ilp_version": __version__,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z"),
        "run": run.name,
        "scenario": {
            "file": str(scenario.path.resolve()),
            "sha256": scenario.sha256,
            "file_sha256": scenario.file_sha256,
            "overrides": list(overrides),
        },
        "science_sha256": science_sha,
        "frames_rated": r.rated,
        "frames": int(r.frames.size),
        "skipped": dict(r.skipped),
        "spearman_rho": _finite(spearman(r.richness, r.truth)),
        "kendall_tau": _finite(kendall(r.richness, r.truth)),
        "pairs": [
            {"frame": int(f), "richness": float(x), "truth": float(y)}
            for f, x, y in zip(r.frames, r.richness, r.truth, strict=True)
        ],
    }
    if doc["spearman_rho"] is None:
        doc["note"] = "fewer than three frames ranked, or a constant series: no correlation"
    doc["elapsed_s"] = round(time.perf_counter() - started, 3)
    return doc


def write_ranking(run_dir: str | Path, doc: dict[str, Any]) -> Path:
    """Write a ranking to ``RUN/truth/richness_ranking.json`` at once: a temporary file beside
    it, then renamed over it, so a reader sees the old document or the new, never a part."""
    path = Path(run_dir) / RANKING_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".richness_ranking.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=1)
            fh.write("\n")
        os.chmod(tmp, 0o644)  # mkstemp's 0600 is a secret's, not a product's
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
