"""Benchmark: ILP's on-board relative localisation against COLMAP on the same frames.

The peer is COLMAP 3.8 (Debian's ``colmap``; install it with ``scripts/setup-peers``), run
headless on the CPU. The script flies the default scenario for ``--frames`` frames (or takes an
existing run folder with ``--run``) and then:

1. converts the raw 16-bit frames to 8-bit PNGs with ILP's own tracker stretch
   (:func:`ilp.onboard.vision.track.to_8bit`: per frame, the 0.5 and 99.5 percentiles of a
   regular subsample map to 0 and 255, linear in between, saturating outside);
2. runs ``feature_extractor`` (SIFT on the CPU, one camera for all frames with the run's
   calibration from ``frames/camera.yaml`` as ``PINHOLE``/``OPENCV``), ``sequential_matcher``
   (the frames are a sequence: COLMAP 3.8 matches each frame with the next ``--overlap`` − 1,
   no quadratic overlap, no loop detection) and ``mapper`` (one model; focal length, principal
   point and distortion held fixed, as ILP uses the calibration too), each timed. Between the
   first two, the database's images are renumbered in frame order: the extractor's threads
   number them in the order they finish, and the mapper's model depends on that numbering;
3. exports the model as text (``model_converter``) and parses ``cameras.txt``/``images.txt``;
4. aligns COLMAP's reconstruction (arbitrary position, orientation and scale) to the truth in
   two ways:

   - *start-aligned* (fair): camera 0 is put on its true pose and the first baseline (frame 0
     to frame 1) is given its true length. This is what ILP's navigator starts from (the
     release pose, and the altimeter's scale for the first pair); nothing later enters.
   - *7-DoF fit*: the least-squares similarity (Umeyama) of all registered camera centres onto
     the true ones. It gives COLMAP the benefit of a global fit on the truth, which ILP, running
     causally from its start pose, never has: no alignment gives COLMAP a smaller RMS
     position error. Fitted on centres alone, the roll about a near-straight track is weakly
     determined, so this variant's attitude error can exceed the start-aligned one.

5. computes, for COLMAP and for ILP's ``est_*`` columns of the same run, the per-frame 3-D
   position error, the horizontal error as a percentage of the horizontal distance travelled
   (ILP's summary figure: max over frames 10 onwards, and final), the altitude error as a
   percentage of the height above ground (frames 10 onwards, as ILP's summary), the heading
   error (image "up" direction, as :attr:`ilp.onboard.nav.pose.Pose.heading_deg`) and the
   attitude error (angle of the rotation between true and estimated attitude).

Run times: ILP's is the run's navigation time (``summary.json`` ``timings_s.navigation_s``: the
navigator inside the on-board step, tracking included); COLMAP's the sum of the wall times of
its three stages (the 8-bit conversion and the text export are reported apart, not counted).
COLMAP runs with ``--threads`` threads in every stage (default 2, the machine's cores) and its
fixed random seed. Its runs are not bit-reproducible (a few SIFT descriptors and so the matches
change from run to run, on one thread as on two); ``--repeat K`` runs it K times on the same
frames and reports the median and range of every figure.

Run::

    .venv/bin/python benchmarks/bench_colmap.py [--frames 30] [--run RUN_DIR] [--repeat 3]
        [--json OUT.json] [--workspace DIR]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from _colmap_io import (
    ModelError,
    Similarity,
    SparseModel,
    colmap_camera,
    horizontal_travelled,
    number_images_by_name,
    quaternion_to_matrix,
    read_text_model,
    similarity_from_start,
    summarise,
    umeyama,
)
from ilp.camera import CameraModel, read_camera_yaml
from ilp.onboard.nav.pose import Pose
from ilp.onboard.vision.track import to_8bit
from ilp.scenario import load_scenario
from ilp.sim.flight import fly

__all__ = [
    "ColmapError",
    "ColmapRun",
    "Trajectory",
    "evaluate",
    "main",
    "read_trajectory",
    "run_colmap",
    "write_8bit_frames",
]

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "mars-default.yaml"
#: Log lines of a failed COLMAP stage shown in the error.
_LOG_TAIL = 25
#: ILP's summary reports drift over the frames after this one (the start transient excluded).
_DRIFT_FROM_FRAME = 10
_FRAME_NAME = re.compile(r"frame_(\d+)\.png$")

err = Console(stderr=True)
out = Console(highlight=False)
if not out.is_terminal:
    # Piped to a file: a table wide enough not to wrap its cells.
    out = Console(highlight=False, width=110)


class ColmapError(RuntimeError):
    """COLMAP is missing, or one of its stages failed (the message holds its last log lines)."""


# ---------------------------------------------------------------------- the run's truth


@dataclass
class Trajectory:
    """Truth and ILP's estimate per frame of a run (``trajectory.csv``), NaN where empty."""

    frame: NDArray[np.int64]
    true_p: NDArray[np.float64]
    true_R: NDArray[np.float64]
    est_p: NDArray[np.float64]
    est_R: NDArray[np.float64]
    height_agl: NDArray[np.float64]
    nav_method: list[str] = field(default_factory=list)


def _cell(row: dict[str, str], key: str) -> float:
    text = row.get(key, "")
    return float(text) if text else math.nan


def read_trajectory(path: Path) -> Trajectory:
    """Read a run's ``trajectory.csv`` (columns in docs/run-folder.md).

    Parameters
    ----------
    path : Path
        The file.

    Returns
    -------
    Trajectory
    """
    with path.open(encoding="utf-8", newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ColmapError(f"{path}: no frame")
    n = len(rows)
    true_p, est_p = np.zeros((n, 3)), np.full((n, 3), np.nan)
    true_R, est_R = np.zeros((n, 3, 3)), np.full((n, 3, 3), np.nan)
    for i, r in enumerate(rows):
        true_p[i] = [_cell(r, k) for k in ("true_x_m", "true_y_m", "true_alt_m")]
        true_R[i] = quaternion_to_matrix([_cell(r, f"true_q{c}") for c in "wxyz"])
        est_p[i] = [_cell(r, k) for k in ("est_x_m", "est_y_m", "est_alt_m")]
        q = [_cell(r, f"est_q{c}") for c in "wxyz"]
        if all(math.isfinite(v) for v in q) and np.all(np.isfinite(est_p[i])):
            est_R[i] = quaternion_to_matrix(q)
        else:
            est_p[i] = np.nan
    frames = np.array([int(r["frame"]) for r in rows], dtype=np.int64)
    if not np.array_equal(frames, np.arange(n)):
        raise ColmapError(f"{path}: frames are not 0..{n - 1} in order")
    height = np.array([_cell(r, "true_height_agl_m") for r in rows])
    methods = [r.get("nav_method", "") for r in rows]
    return Trajectory(frames, true_p, true_R, est_p, est_R, height, methods)


# ---------------------------------------------------------------------- COLMAP


@dataclass
class ColmapRun:
    """What a COLMAP reconstruction of the frames gave."""

    version: str
    stage_s: dict[str, float]
    stage_cpu_s: dict[str, float]
    convert_s: float
    export_s: float
    model: SparseModel
    camera_model: str
    camera_params: list[float]
    settings: dict[str, Any]

    @property
    def total_s(self) -> float:
        """Wall time of the three stages (feature extraction, matching, mapping)."""
        return sum(self.stage_s.values())


def write_8bit_frames(frames_dir: Path, images_dir: Path) -> list[Path]:
    """Write each raw frame of a run as an 8-bit PNG with ILP's tracker stretch.

    The stretch is :func:`~ilp.onboard.vision.track.to_8bit` with its default percentiles
    (0.5 and 99.5), given 16 significant bits (the PNG's depth): for any frame whose values fit
    its sensor's stated depth the result is the same as with that depth.

    Parameters
    ----------
    frames_dir : Path
        The run's ``frames/`` folder.
    images_dir : Path
        Where the 8-bit PNGs go, under the same names.

    Returns
    -------
    list of Path
        The images written, in frame order.
    """
    raws = sorted(p for p in frames_dir.glob("frame_*.png") if _FRAME_NAME.search(p.name))
    if not raws:
        raise ColmapError(f"{frames_dir}: no frame_NNNNN.png")
    images_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for raw in raws:
        image = cv2.imread(str(raw), cv2.IMREAD_UNCHANGED)
        if image is None or image.dtype != np.uint16 or image.ndim != 2:
            raise ColmapError(f"{raw}: not a 16-bit greyscale frame")
        target = images_dir / raw.name
        if not cv2.imwrite(str(target), to_8bit(np.asarray(image, dtype=np.uint16), 16)):
            raise ColmapError(f"{target}: could not write it")
        written.append(target)
    return written


def _colmap_exe() -> str:
    exe = shutil.which("colmap")
    if exe is None:
        raise ColmapError(
            "colmap is not on PATH: install the benchmark peers with `scripts/setup-peers` "
            "(as root; it installs Debian's colmap package)"
        )
    return exe


def _colmap_version(exe: str) -> str:
    proc = subprocess.run(
        [exe, "help"], capture_output=True, text=True, env=_env(), check=False, timeout=60
    )
    for line in proc.stdout.splitlines():
        if line.startswith("COLMAP"):
            return line.strip()
    return "COLMAP (version unknown)"


def _env() -> dict[str, str]:
    # Headless: Qt must not look for a display (COLMAP links Qt even for its command line).
    return os.environ | {"QT_QPA_PLATFORM": "offscreen"}


def _stage(exe: str, command: str, options: dict[str, Any], log: Path) -> tuple[float, float]:
    """Run one COLMAP command with its output in ``log``; its wall and CPU time in seconds."""
    argv = [exe, command, "--log_to_stderr", "1"]
    for key, value in options.items():
        argv += [f"--{key}", str(value)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with log.open("w", encoding="utf-8") as fh:
        fh.write(" ".join(argv) + "\n")
        fh.flush()
        proc = subprocess.run(argv, stdout=fh, stderr=subprocess.STDOUT, env=_env(), check=False)
    elapsed = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        raise ColmapError(f"colmap {command} failed (exit {proc.returncode}). " + _tail(log))
    return elapsed, cpu


def _tail(log: Path) -> str:
    lines = log.read_text(encoding="utf-8", errors="replace").splitlines()[-_LOG_TAIL:]
    return f"Last lines of {log}:\n" + "\n".join(lines)


def run_colmap(
    frames_dir: Path,
    workspace: Path,
    threads: int = 2,
    overlap: int = 3,
    max_features: int = 8192,
    seed: int = 0,
) -> ColmapRun:
    """Reconstruct a run's frames with COLMAP (extraction, sequential matching, mapping).

    Parameters
    ----------
    frames_dir : Path
        The run's ``frames/`` (raw PNGs and ``camera.yaml``).
    workspace : Path
        COLMAP's folder: ``images/``, ``database.db``, ``sparse/``, ``text/`` and the logs;
        replaced if it exists.
    threads : int
        Threads of every stage (``--SiftExtraction.num_threads``, ``--SiftMatching.num_threads``,
        ``--Mapper.num_threads``).
    overlap : int
        ``--SequentialMatching.overlap`` (COLMAP 3.8 pairs each frame with the next
        ``overlap - 1``).
    max_features : int
        ``--SiftExtraction.max_num_features``.
    seed : int
        COLMAP's ``--random_seed``.

    Returns
    -------
    ColmapRun

    Raises
    ------
    ColmapError
        When colmap is not installed, a stage fails, or no model comes out.
    """
    exe = _colmap_exe()
    cam: CameraModel = read_camera_yaml(frames_dir / "camera.yaml")
    model_name, params = colmap_camera(cam)
    if workspace.exists():
        shutil.rmtree(workspace)
    workspace.mkdir(parents=True)
    images, db, sparse = workspace / "images", workspace / "database.db", workspace / "sparse"
    sparse.mkdir()
    stages = {
        "feature_extractor": {
            "database_path": db,
            "image_path": images,
            "ImageReader.camera_model": model_name,
            "ImageReader.single_camera": 1,
            "ImageReader.camera_params": ",".join(repr(float(v)) for v in params),
            "SiftExtraction.use_gpu": 0,
            "SiftExtraction.num_threads": threads,
            "SiftExtraction.max_num_features": max_features,
        },
        "sequential_matcher": {
            "database_path": db,
            "SiftMatching.use_gpu": 0,
            "SiftMatching.num_threads": threads,
            "SequentialMatching.overlap": overlap,
            "SequentialMatching.quadratic_overlap": 0,
            "SequentialMatching.loop_detection": 0,
        },
        "mapper": {
            "database_path": db,
            "image_path": images,
            "output_path": sparse,
            "Mapper.num_threads": threads,
            "Mapper.multiple_models": 0,
            "Mapper.ba_refine_focal_length": 0,
            "Mapper.ba_refine_principal_point": 0,
            "Mapper.ba_refine_extra_params": 0,
        },
    }
    version = _colmap_version(exe)
    with err.status("COLMAP: 8-bit frames"):
        t0 = time.perf_counter()
        n = len(write_8bit_frames(frames_dir, images))
        convert_s = time.perf_counter() - t0
    stage_s: dict[str, float] = {}
    stage_cpu_s: dict[str, float] = {}
    for command, options in stages.items():
        with err.status(f"COLMAP {command} ({n} frames, {threads} threads)"):
            opts = {"random_seed": seed, **options}
            log = workspace / f"{command}.log"
            stage_s[command], stage_cpu_s[command] = _stage(exe, command, opts, log)
        if command == "feature_extractor":
            # Its threads number the images in the order they finish, and the mapper's model
            # depends on the numbering: frame order takes that out of the run-to-run spread.
            # (Runs still differ a little: COLMAP 3.8's CPU SIFT and matching are not
            # bit-reproducible, even on one thread; hence --repeat.)
            number_images_by_name(db)
        err.print(
            f"  colmap {command}: {stage_s[command]:.1f} s (CPU {stage_cpu_s[command]:.1f} s)"
        )
    models = sorted(p for p in sparse.iterdir() if (p / "images.bin").is_file())
    if not models:
        tail = _tail(workspace / "mapper.log")
        raise ColmapError(f"colmap mapper reconstructed no model. {tail}")
    # One model was asked for (multiple_models 0); should there be several, take the largest.
    text = workspace / "text"
    best: SparseModel | None = None
    t0 = time.perf_counter()
    for i, folder in enumerate(models):
        dest = text / str(i)
        dest.mkdir(parents=True)
        _stage(
            exe,
            "model_converter",
            {"input_path": folder, "output_path": dest, "output_type": "TXT"},
            workspace / f"model_converter_{i}.log",
        )
        try:
            model = read_text_model(dest)
        except ModelError as exc:
            raise ColmapError(f"COLMAP's text model cannot be read: {exc}") from exc
        if best is None or len(model.images) > len(best.images):
            best = model
    export_s = time.perf_counter() - t0
    assert best is not None
    settings = {
        "threads": threads,
        "overlap": overlap,
        "max_features": max_features,
        "seed": seed,
        "models": len(models),
    }
    return ColmapRun(
        version, stage_s, stage_cpu_s, convert_s, export_s, best, model_name, params, settings
    )


# ---------------------------------------------------------------------- errors


def _errors(traj: Trajectory, p: NDArray[np.float64], R: NDArray[np.float64]) -> dict[str, Any]:
    """Error figures of an estimate (NaN rows: not localised) against the truth."""
    ok = np.all(np.isfinite(p), axis=1)
    idx = np.flatnonzero(ok)
    travelled = horizontal_travelled(traj.true_p[:, :2])
    pos, horiz_pct, alt_pct, heading, attitude = [], [], [], [], []
    for i in idx:
        pos.append(float(np.linalg.norm(p[i] - traj.true_p[i])))
        true_pose, est_pose = Pose(traj.true_R[i], traj.true_p[i]), Pose(R[i], p[i])
        d = (est_pose.heading_deg - true_pose.heading_deg + 180.0) % 360.0 - 180.0
        heading.append(abs(d))
        attitude.append(est_pose.angle_to_deg(true_pose))
        if i >= _DRIFT_FROM_FRAME and travelled[i] > 0:
            h = float(np.hypot(*(p[i, :2] - traj.true_p[i, :2])))
            horiz_pct.append(100.0 * h / travelled[i])
            alt_pct.append(100.0 * abs(p[i, 2] - traj.true_p[i, 2]) / traj.height_agl[i])
    return {
        "localised": len(idx),
        "final_frame": int(idx[-1]) if len(idx) else None,
        "position_m": summarise(pos),
        "drift_pct_after_frame_10": summarise(horiz_pct),
        "altitude_pct_of_height_after_frame_10": summarise(alt_pct),
        "heading_deg": summarise(heading),
        "attitude_deg": summarise(attitude),
        "per_frame_position_m": {int(i): e for i, e in zip(idx, pos, strict=True)},
    }


def _aligned(
    model: SparseModel, n: int, sim: Similarity
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    p, R = np.full((n, 3), np.nan), np.full((n, 3, 3), np.nan)
    for name, image in model.images.items():
        m = _FRAME_NAME.search(name)
        if m is None or int(m.group(1)) >= n:
            continue
        i = int(m.group(1))
        p[i] = sim.points(image.centre)
        # Re-orthonormalise: the similarity's rotation and the parsed quaternion each carry
        # rounding at 1e-16, far inside Pose's 1e-6 check; this keeps it so.
        u, _, vt = np.linalg.svd(sim.rotation(image.R_world_from_cam))
        R[i] = u @ vt
    return p, R


def evaluate(traj: Trajectory, model: SparseModel) -> dict[str, Any]:
    """COLMAP's errors under the two alignments (see the module docstring).

    Parameters
    ----------
    traj : Trajectory
        The run's truth.
    model : SparseModel
        COLMAP's reconstruction; images named ``frame_NNNNN.png``.

    Returns
    -------
    dict
        ``{"start": ..., "fit": ...}``: each the figures of :func:`_errors`, the similarity's
        scale, and ``None`` with a ``reason`` where the alignment is not defined.
    """
    n = len(traj.frame)
    by_frame = {}
    for name, image in model.images.items():
        m = _FRAME_NAME.search(name)
        if m is not None and int(m.group(1)) < n:
            by_frame[int(m.group(1))] = image
    out: dict[str, Any] = {"registered": len(by_frame)}
    if 0 in by_frame and 1 in by_frame:
        sim = similarity_from_start(
            by_frame[0].centre,
            by_frame[0].R_world_from_cam,
            by_frame[1].centre,
            traj.true_p[0],
            traj.true_R[0],
            traj.true_p[1],
        )
        out["start"] = _errors(traj, *_aligned(model, n, sim)) | {"scale": sim.scale}
    else:
        out["start"] = {"reason": "frames 0 and 1 are not both registered"}
    keys = sorted(by_frame)
    try:
        sim = umeyama(
            np.array([by_frame[i].centre for i in keys]), traj.true_p[np.array(keys, dtype=int)]
        )
        out["fit"] = _errors(traj, *_aligned(model, n, sim)) | {"scale": sim.scale}
    except ValueError as exc:
        out["fit"] = {"reason": f"no 7-DoF fit: {exc}"}
    return out


# ---------------------------------------------------------------------- report


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0:
        return None
    return a / b


def _cell_text(values: list[float | None], fmt: str) -> str:
    """Median of the runs' values, with their range when they differ."""
    if any(v is None for v in values):
        return "–"
    vals = [float(v) for v in values if v is not None]
    med = float(np.median(vals))
    lo, hi = min(vals), max(vals)
    if len(vals) == 1 or format(lo, fmt) == format(hi, fmt):
        return format(med, fmt)
    return f"{med:{fmt}} ({lo:{fmt}}–{hi:{fmt}})"


def _median(values: list[float | None]) -> float | None:
    if not values or any(v is None for v in values):
        return None
    return float(np.median([float(v) for v in values if v is not None]))


#: Rows of the table: key in the error figures, label, number format, statistics shown.
_ROWS = [
    ("position_m", "position error m", ".1f", ("max", "final", "rms")),
    (
        "drift_pct_after_frame_10",
        "horiz. error % of distance, frames ≥ 10",
        ".3f",
        ("max", "final"),
    ),
    (
        "altitude_pct_of_height_after_frame_10",
        "altitude error % of height, frames ≥ 10",
        ".2f",
        ("max",),
    ),
    ("heading_deg", "heading error °", ".3f", ("max", "final")),
    ("attitude_deg", "attitude error °", ".3f", ("max", "final")),
]


def _table(
    n: int, columns: list[tuple[str, list[dict[str, Any]], list[float]]], repeats: int
) -> Table:
    title = f"Relative localisation on {n} frames"
    if repeats > 1:
        title += f" (COLMAP: median of {repeats} runs, range in brackets)"
    table = Table(title=title, title_justify="left")
    table.add_column("figure")
    for name, _, _ in columns:
        table.add_column(name, justify="right")

    def row(label: str, get: Any, fmt: str) -> None:
        cells = []
        for _, evals, _ in columns:
            if any("reason" in e for e in evals):
                cells.append("n/a")
            else:
                cells.append(_cell_text([get(e) for e in evals], fmt))
        table.add_row(label, *cells)

    row("frames localised", lambda e: e["localised"], ".0f")
    for key, label, fmt, stats in _ROWS:
        for stat in stats:
            row(f"{label}: {stat}", lambda e, k=key, st=stat: e[k][st], fmt)
    not_last = sorted(
        {e["final_frame"] for _, ev, _ in columns for e in ev if e.get("final_frame") != n - 1}
        - {None}
    )
    if not_last:
        table.caption = f"'final' is the last frame localised where it is not {n - 1}"
    cells = [_cell_text([*times], ".2f") for _, _, times in columns]
    table.add_row("run time s", *cells)
    return table


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    doc = __doc__ or ""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30, help="frames to fly (default 30)")
    parser.add_argument("--run", type=Path, help="an existing run folder instead of flying")
    parser.add_argument("--workspace", type=Path, help="keep COLMAP's folder here")
    parser.add_argument("--threads", type=int, default=2, help="COLMAP threads (default 2)")
    parser.add_argument("--overlap", type=int, default=3, help="SequentialMatching.overlap")
    parser.add_argument("--max-features", type=int, default=8192)
    parser.add_argument("--seed", type=int, default=0, help="COLMAP's --random_seed")
    parser.add_argument("--json", type=Path, help="write every figure to this JSON file")
    parser.add_argument(
        "--repeat", type=int, default=1, help="COLMAP runs on the same frames (median, range)"
    )
    args = parser.parse_args(argv)
    if args.frames < 3:
        parser.error("--frames must be at least 3")
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    with tempfile.TemporaryDirectory(prefix="ilp-colmap-") as tmp:
        try:
            _colmap_exe()
            run_dir = args.run or _fly(args.frames, Path(tmp) / "run")
            workspace = args.workspace or Path(tmp) / "colmap"
            return _bench(run_dir, workspace, args)
        except (ColmapError, ModelError) as exc:
            err.print(f"[red]bench_colmap:[/red] {exc}", markup=True, highlight=False)
            return 1


def _fly(frames: int, run_dir: Path) -> Path:
    scenario = load_scenario(SCENARIO).with_frames(frames)
    columns = [TextColumn("fly"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
    with Progress(*columns, console=err, transient=True) as bar:
        task = bar.add_task("fly", total=frames)
        fly(
            scenario,
            run_dir,
            scenario_file=str(SCENARIO),
            progress=lambda done, planned, row: bar.update(task, completed=done, total=planned),
        )
    return run_dir


def _bench(run_dir: Path, workspace: Path, args: argparse.Namespace) -> int:
    summary_path = run_dir / "summary.json"
    if not summary_path.is_file():
        raise ColmapError(f"{run_dir}: not a run folder (no summary.json)")
    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    traj = read_trajectory(run_dir / "trajectory.csv")
    n = len(traj.frame)
    runs: list[ColmapRun] = []
    evals: list[dict[str, Any]] = []
    fixed: list[bool] = []
    for k in range(args.repeat):
        if args.repeat > 1:
            err.print(f"COLMAP run {k + 1}/{args.repeat}")
        folder = workspace / f"run{k}" if args.repeat > 1 else workspace
        run = run_colmap(
            run_dir / "frames", folder, args.threads, args.overlap, args.max_features, args.seed
        )
        cams = list(run.model.cameras.values())
        fixed.append(
            len(cams) == 1 and np.allclose(cams[0].params, run.camera_params, rtol=1e-9, atol=0)
        )
        runs.append(run)
        evals.append(evaluate(traj, run.model))
    ilp = _errors(traj, traj.est_p, traj.est_R)
    nav_s = float(summary["timings_s"]["navigation_s"])
    totals = [r.total_s for r in runs]
    columns = [
        ("ILP (causal, on board)", [ilp], [nav_s]),
        ("COLMAP start-aligned", [e["start"] for e in evals], totals),
        ("COLMAP 7-DoF fit", [e["fit"] for e in evals], totals),
    ]
    out.print(_table(n, columns, args.repeat))
    stage_s = {k: _median([r.stage_s[k] for r in runs]) for k in runs[0].stage_s}
    stage_cpu_s = {k: _median([r.stage_cpu_s[k] for r in runs]) for k in runs[0].stage_cpu_s}
    stages = ", ".join(f"{k} {v:.1f} s (CPU {stage_cpu_s[k]:.1f} s)" for k, v in stage_s.items())
    out.print(f"{runs[0].version}; {args.threads} threads; stages: {stages}")
    out.print(
        f"  not counted: 8-bit conversion {runs[0].convert_s:.1f} s, text export"
        f" {runs[0].export_s:.1f} s; camera {runs[0].camera_model}, intrinsics held fixed:"
        f" {'yes' if all(fixed) else 'NO'}"
    )
    time_ratio = nav_s / float(np.median(totals))
    ratios: dict[str, Any] = {"run_time_ilp_over_colmap": time_ratio}
    out.print(f"ratio ILP/COLMAP run time: {time_ratio:.3g}")
    for key, label in [("start", "start-aligned"), ("fit", "7-DoF fit")]:
        if any("reason" in e[key] for e in evals):
            reasons = "; ".join(sorted({e[key].get("reason", "") for e in evals} - {""}))
            out.print(f"ratio ILP/COLMAP position error ({label}): n/a, {reasons}")
            continue
        for stat in ("rms", "final"):
            per_run = [_ratio(ilp["position_m"][stat], e[key]["position_m"][stat]) for e in evals]
            ratios[f"position_{stat}_ilp_over_colmap_{key}"] = {
                "median": _median(per_run),
                "per_run": per_run,
            }
        rms = ratios[f"position_rms_ilp_over_colmap_{key}"]["per_run"]
        fin = ratios[f"position_final_ilp_over_colmap_{key}"]["per_run"]
        out.print(
            f"ratio ILP/COLMAP position error ({label}):"
            f" RMS {_cell_text(rms, '.3g')}, final {_cell_text(fin, '.3g')}"
        )
    if args.json is not None:
        record = {
            "date_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
            "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
            "run": str(run_dir),
            "frames": n,
            "distance_m": summary["truth"]["distance_m"],
            "colmap_runs": [
                {
                    "version": r.version,
                    "stage_s": r.stage_s,
                    "stage_cpu_s": r.stage_cpu_s,
                    "total_s": r.total_s,
                    "convert_s": r.convert_s,
                    "export_s": r.export_s,
                    "camera_model": r.camera_model,
                    "camera_params": r.camera_params,
                    "intrinsics_fixed": f,
                    "settings": r.settings,
                    **e,
                }
                for r, e, f in zip(runs, evals, fixed, strict=True)
            ],
            "ilp": ilp | {"navigation_s": nav_s, "methods": summary["estimate"].get("methods")},
            "ratios": ratios,
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
