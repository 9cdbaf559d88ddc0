"""How complete a crater catalogue must be to rank frames by the truth's crater term, and how
complete the on-board one is.

On cratered ground the truth science score (:mod:`ilp.sim.science`) orders the frames of a
flight mostly by its crater term: the state-weighted disc area of the craters whose centres lie
in the footprint (:func:`~ilp.sim.science.crater_area_share`). The few largest craters of a
frame carry most of its variation, and a fresh crater weighs more than three degraded ones of
its size. An estimate of that term from the DEM can only be as good as the catalogue it is
built on. Two measurements, over the frames of flown runs:

*census* (:func:`survey`)
    The on-board crater fits of every frame (the ``segments`` level on the frame's tile, on
    the grid the flight used: :func:`ilp.sim.calibrate.flight_tiles`) matched to the truth
    catalogue moved by the navigation error. A true crater of at least ``min_diameter_m`` is
    found when a fit's centre lies within a quarter of its diameter and the diameters agree
    within 30 %. Reported: the share found of fresh and of degraded craters (recall), the share
    of the fits of at least ``min_diameter_m`` that match a true crater of at least half that
    (precision), the median diameter error of the matches.
*sensitivity* (:func:`term_rank_correlation`)
    The truth's crater term recomputed from the truth catalogue spoiled as a detector spoils
    it: each fresh crater kept with probability ``recall_fresh``, each degraded one with
    ``recall_degraded``, diameters scaled by ``exp(N(0, σ))``, the state swapped with
    probability ``state_error``; its Spearman ρ against the exact term over the frames of a
    flight, the mean over Monte Carlo trials. It tells what a catalogue must achieve before a
    crater-based feature can rank a flight's frames as the truth does.

Command line (``RUN`` folders of ``ilp fly``)::

    python -m ilp.sim.crater_census RUN [RUN ...] [--min-diameter-m 100] [--trials 20]
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from rich.progress import Progress

from ilp import _validate as check
from ilp.errors import InputError
from ilp.onboard.science.assess import RichnessModel, assess
from ilp.onboard.science.segment import Segmentation
from ilp.sim.calibrate import flight_tiles, spearman
from ilp.sim.craters import Craters
from ilp.sim.science import (
    TruthScience,
    compose_score,
    crater_term,
    resolvable_craters,
    truth_science,
)

__all__ = [
    "SENSITIVITY_CASES",
    "Census",
    "FrameCraters",
    "Survey",
    "main",
    "survey",
    "term_rank_correlation",
]

#: A fit matches a true crater within this share of its diameter, diameters within 30 %.
_MATCH_OFFSET, _MATCH_RATIO = 0.25, 1.3
#: The catalogue errors the command line evaluates: (recall of fresh craters, of degraded
#: ones, diameter noise σ of log D, state error); the census's own recall is added.
SENSITIVITY_CASES: tuple[tuple[float, float, float, float], ...] = (
    (1.0, 1.0, 0.0, 0.0),
    (1.0, 1.0, 0.1, 0.0),
    (1.0, 1.0, 0.0, 0.2),
    (0.95, 0.9, 0.1, 0.1),
    (0.8, 0.5, 0.1, 0.0),
    (0.8, 0.5, 0.1, 0.2),
)


@dataclass(frozen=True)
class FrameCraters:
    """The craters the truth counts in one frame's footprint
    (:func:`~ilp.sim.science.resolvable_craters`), their centres placed where the navigator put
    the frame (the on-board map's coordinates), and the frame's truth science score and its
    parts (their crater term ``truth.craters``, the footprint's area ``truth.area_m2``).
    """

    frame: int
    craters: Craters
    truth: TruthScience


@dataclass(frozen=True)
class Census:
    """The on-board crater fits of a flight against its truth catalogue (see the module)."""

    run: str
    frames: int
    min_diameter_m: float
    fresh: int
    fresh_found: int
    degraded: int
    degraded_found: int
    fits: int
    fits_matched: int
    diameter_error: float

    @property
    def recall_fresh(self) -> float:
        """Share of the fresh craters found (NaN without any)."""
        return self.fresh_found / self.fresh if self.fresh else math.nan

    @property
    def recall_degraded(self) -> float:
        """Share of the degraded craters found (NaN without any)."""
        return self.degraded_found / self.degraded if self.degraded else math.nan

    @property
    def precision(self) -> float:
        """Share of the fits that match a true crater (NaN without fits)."""
        return self.fits_matched / self.fits if self.fits else math.nan


@dataclass(frozen=True)
class Survey:
    """A flight's census and the truth catalogue of each of its frames."""

    census: Census
    frames: list[FrameCraters]


def _match(
    fit_xy: NDArray[np.float64], fit_d: NDArray[np.float64], x: float, y: float, d: float
) -> int:
    """The closest fit that matches a true crater, else -1."""
    if fit_d.size == 0:
        return -1
    dist = np.hypot(fit_xy[:, 0] - x, fit_xy[:, 1] - y)
    ok = (dist < _MATCH_OFFSET * d) & (fit_d / d < _MATCH_RATIO) & (d / fit_d < _MATCH_RATIO)
    return int(np.argmin(np.where(ok, dist, np.inf))) if ok.any() else -1


def survey(
    run_dir: str | Path,
    *,
    min_diameter_m: float = 100.0,
    scenario_root: str | Path | None = None,
    progress: Progress | None = None,
) -> Survey:
    """The census of a flown run's on-board crater fits and its frames' truth catalogues.

    Parameters
    ----------
    run_dir : str or Path
        A run folder of ``ilp fly``.
    min_diameter_m : float
        The census counts true craters and fits of at least this diameter.
    scenario_root : str or Path, optional
        As :func:`ilp.sim.calibrate.frame_samples`.
    progress : rich.progress.Progress, optional
        Shows the frames done.

    Raises
    ------
    InputError
        A bad diameter, or a run folder that is missing or malformed.
    """
    check.positive("min_diameter_m", min_diameter_m)
    run = Path(run_dir)
    model = RichnessModel.shipped()
    frames: list[FrameCraters] = []
    fresh = fresh_found = degraded = degraded_found = fits = matched = 0
    errors: list[float] = []
    tiles = list(flight_tiles(run, scenario_root=scenario_root))
    task = progress.add_task(f"craters of {run.name}", total=len(tiles)) if progress else None
    for tile in tiles:
        poly = tile.footprint_xy_m
        true = resolvable_craters(tile.world.terrain, poly, tile.cell_m)
        xy = tile.placement(np.column_stack([true.x_m, true.y_m]))
        cr = replace(true, x_m=xy[:, 0].copy(), y_m=xy[:, 1].copy())
        truth = truth_science(tile.world.terrain, poly, resolution_m=tile.cell_m)
        frames.append(FrameCraters(tile.frame, cr, truth))
        done = assess(tile.frame, tile.dem, None, 12, model, ("segments",), tile.footprint_cells)
        seg = done.products["segments"]
        assert isinstance(seg, Segmentation)
        c = seg.craters
        fit_xy = np.column_stack([c.x_m, c.y_m])
        used = np.zeros(len(c), dtype=bool)
        for k in np.flatnonzero(cr.diameter_m >= 0.5 * min_diameter_m):
            d = cr.diameter_m[k]
            j = _match(fit_xy, c.diameter_m, cr.x_m[k], cr.y_m[k], d)
            if j >= 0:
                used[j] = True
            if d < min_diameter_m:
                continue
            if cr.fresh[k]:
                fresh += 1
                fresh_found += j >= 0
            else:
                degraded += 1
                degraded_found += j >= 0
            if j >= 0:
                errors.append(abs(c.diameter_m[j] / d - 1.0))
        big = c.diameter_m >= min_diameter_m
        fits += int(big.sum())
        matched += int((big & used).sum())
        if progress is not None and task is not None:
            progress.advance(task)
    census = Census(
        run.name, len(frames), float(min_diameter_m), fresh, fresh_found, degraded,
        degraded_found, fits, matched, float(np.median(errors)) if errors else math.nan,
    )  # fmt: skip
    return Survey(census, frames)


def term_rank_correlation(
    frames: Sequence[FrameCraters],
    *,
    recall_fresh: float = 1.0,
    recall_degraded: float = 1.0,
    diameter_noise: float = 0.0,
    state_error: float = 0.0,
    trials: int = 20,
    seed: int = 0,
) -> tuple[float, float]:
    """Mean Spearman ρ of the crater term of a spoiled catalogue against the exact one, and of
    the truth score recomposed with it (every other term exact) against the truth score.

    Parameters
    ----------
    frames : sequence of FrameCraters
        The frames of one flight (at least 3).
    recall_fresh, recall_degraded : float
        Probability that a fresh, a degraded crater is kept, in [0, 1].
    diameter_noise : float
        σ of the log of the diameter factor (0.1: about ±10 %), ≥ 0.
    state_error : float
        Probability that a crater's state is swapped, in [0, 1].
    trials : int
        Monte Carlo trials (one suffices when nothing is random).
    seed : int
        Of the random draws.

    Returns
    -------
    rho_term, rho_score : float
        NaN when the flight's exact crater term (score) is the same on every frame.

    Raises
    ------
    InputError
        A probability outside [0, 1], a negative noise, fewer than 3 frames or 1 trial.
    """
    for name, p in (
        ("recall_fresh", recall_fresh),
        ("recall_degraded", recall_degraded),
        ("state_error", state_error),
    ):
        check.in_range(name, p, 0, 1)
    check.non_negative("diameter_noise", diameter_noise)
    if len(frames) < 3 or trials < 1:
        raise InputError(f"need at least 3 frames and 1 trial, got {len(frames)} and {trials}")
    exact = np.array([f.truth.craters for f in frames])
    score = np.array([f.truth.score for f in frames])
    rng = np.random.default_rng(seed)
    rho_term, rho_score = [], []
    for _ in range(trials):
        spoiled = np.empty(len(frames))
        recomposed = np.empty(len(frames))
        for i, f in enumerate(frames):
            cr = f.craters
            n = len(cr)
            keep = rng.random(n) < np.where(cr.fresh, recall_fresh, recall_degraded)
            d = cr.diameter_m * np.exp(rng.normal(0.0, diameter_noise, n))
            state = cr.fresh ^ (rng.random(n) < state_error)
            peak = cr.central_peak_m > 0
            spoiled[i] = crater_term(d[keep], state[keep], peak[keep], f.truth.area_m2)
            t = f.truth
            recomposed[i] = compose_score(spoiled[i], t.linear, t.dunes, t.topography)
        rho_term.append(spearman(spoiled, exact) if np.ptp(exact) > 0 else math.nan)
        rho_score.append(spearman(recomposed, score) if np.ptp(score) > 0 else math.nan)
    return _mean(rho_term), _mean(rho_score)


def _mean(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: each run's census, then the crater term's ρ under each catalogue error."""
    ap = argparse.ArgumentParser(prog="crater_census", description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="Run folders (ilp fly).")
    ap.add_argument("--min-diameter-m", type=float, default=100.0)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--scenario-root", type=Path, default=None)
    args = ap.parse_args(argv)
    try:
        with Progress(transient=True) as progress:
            surveys = [
                survey(r, min_diameter_m=args.min_diameter_m, scenario_root=args.scenario_root,
                       progress=progress)
                for r in args.runs
            ]  # fmt: skip
        for s in surveys:
            c = s.census
            print(
                f"{c.run}: {c.frames} frames; craters >= {c.min_diameter_m:g} m: fresh "
                f"{c.fresh_found}/{c.fresh} found ({c.recall_fresh:.0%}), degraded "
                f"{c.degraded_found}/{c.degraded} ({c.recall_degraded:.0%}); fits "
                f"{c.fits_matched}/{c.fits} true ({c.precision:.0%}); median diameter "
                f"error {c.diameter_error:.0%}"
            )
            cases = list(SENSITIVITY_CASES)
            if math.isfinite(c.recall_fresh) and math.isfinite(c.recall_degraded):
                cases.append((c.recall_fresh, c.recall_degraded, 0.1, 0.0))
            for rf, rd, dn, se in cases:
                rho_term, rho_score = term_rank_correlation(
                    s.frames, recall_fresh=rf, recall_degraded=rd, diameter_noise=dn,
                    state_error=se, trials=args.trials,
                )  # fmt: skip
                print(
                    f"  recall fresh {rf:.2f} degraded {rd:.2f}, diameter noise {dn:.2f}, "
                    f"state error {se:.2f}: rho {rho_term:.3f} against the exact crater "
                    f"term, {rho_score:.3f} against the score"
                )
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
