"""The crater census: the on-board fits against the truth catalogue, and what catalogue errors
cost the crater term's ranking (checked against scipy's Spearman on hand-spoiled catalogues)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import spearmanr

from ilp.errors import InputError
from ilp.sim.crater_census import FrameCraters, main, survey, term_rank_correlation
from ilp.sim.craters import Craters
from ilp.sim.science import (
    SCIENCE_SCALES,
    TruthScience,
    compose_score,
    crater_area_share,
    crater_term,
    truth_science,
)
from ilp.sim.world import World

RunWriter = Callable[..., tuple[Path, World]]
CRATERED = Path(__file__).resolve().parents[2] / "scenarios" / "mars-cratered-plain.yaml"
CENTRES = ((0.0, 0.0), (900.0, 200.0), (1800.0, -100.0))


def _truth(craters: float, topography: float, area_m2: float) -> TruthScience:
    score = compose_score(craters, 0.0, 0.0, topography)
    return TruthScience(score, craters, topography, craters, 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0,
                        0.0, 0.0, 0.0, 0.0, area_m2)  # fmt: skip


def _frames(n: int, seed: int) -> list[FrameCraters]:
    """Frames of a 2 km square, each with a power-law population of craters of 50-800 m."""
    rng = np.random.default_rng(seed)
    area = 4.0e6
    out = []
    for k in range(n):
        m = int(rng.integers(5, 40))
        d = 50.0 * (1.0 - rng.random(m)) ** (-1.0 / 1.8)
        d = np.minimum(d, 800.0)
        fresh = rng.random(m) < 0.3
        x, y = rng.uniform(0, 2000, (2, m))
        cr = Craters(x, y, d, 0.2 * d, 0.04 * d, fresh, np.zeros(m))
        s_c = crater_term(d, fresh, np.zeros(m, dtype=bool), area)
        out.append(FrameCraters(k, cr, _truth(s_c, float(rng.uniform(0.2, 0.6)), area)))
    return out


def test_the_crater_term_is_the_truths() -> None:
    d, fresh, peak = np.array([100.0, 300.0]), np.array([True, False]), np.array([False, True])
    q = crater_area_share(d, fresh, peak, 1.0e6)
    # Fresh weighs 1, degraded 0.3, a central peak doubles it.
    assert q == pytest.approx((math.pi / 4) * (100.0**2 + 0.3 * 2 * 300.0**2) / 1.0e6)
    s_c = crater_term(d, fresh, peak, 1.0e6)
    assert s_c == pytest.approx(1 - math.exp(-q / SCIENCE_SCALES["crater_area_share"]))


def test_an_exact_catalogue_ranks_perfectly_and_losses_cost_rank() -> None:
    frames = _frames(40, 1)
    assert term_rank_correlation(frames, trials=1) == (pytest.approx(1.0), pytest.approx(1.0))
    rho = [term_rank_correlation(frames, recall_fresh=r, recall_degraded=r, trials=30)[0]
           for r in (0.3, 0.6, 0.9)]  # fmt: skip
    assert rho[0] < rho[1] < rho[2] < 1.0

    # Every state swapped (no randomness): the term of the swapped catalogue, by hand.
    def term(f: FrameCraters, fresh: np.ndarray) -> float:
        return crater_term(f.craters.diameter_m, fresh, f.craters.central_peak_m > 0,
                           f.truth.area_m2)  # fmt: skip

    swapped = [term(f, ~f.craters.fresh) for f in frames]
    exact = [term(f, f.craters.fresh) for f in frames]
    rho_term, rho_score = term_rank_correlation(frames, state_error=1.0, trials=1)
    assert rho_term == pytest.approx(spearmanr(swapped, exact).statistic)
    topo = [f.truth.topography for f in frames]
    recomposed = [compose_score(s, 0.0, 0.0, t) for s, t in zip(swapped, topo, strict=True)]
    assert rho_score == pytest.approx(
        spearmanr(recomposed, [f.truth.score for f in frames]).statistic
    )


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"recall_fresh": 1.5}, "recall_fresh"),
        ({"state_error": -0.1}, "state_error"),
        ({"diameter_noise": -1.0}, "diameter_noise"),
        ({"trials": 0}, "1 trial"),
    ],
)
def test_bad_arguments_are_named(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(InputError, match=message):
        term_rank_correlation(_frames(5, 2), **kwargs)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="3 frames"):
        term_rank_correlation(_frames(2, 2))


def test_the_census_of_a_run_written_from_the_truth(tmp_path: Path, write_run: RunWriter) -> None:
    run, world = write_run(tmp_path / "a", scenario=CRATERED, centres=CENTRES)
    s = survey(run, min_diameter_m=60.0)
    c = s.census
    assert c.frames == len(s.frames) == 3
    cell = 2.0 * world.camera.gsd_m(world.scenario.balloon.float_height_m)  # as the run's DEM
    n_big = 0
    for f, centre in zip(s.frames, CENTRES, strict=True):
        square = np.array([[-700.0, -700.0], [700.0, -700.0], [700.0, 700.0], [-700.0, 700.0]])
        ref = truth_science(world.terrain, square + centre, resolution_m=cell)
        assert f.truth.score == pytest.approx(ref.score)
        cr = f.craters
        assert len(cr) == ref.n_craters
        term = crater_term(cr.diameter_m, cr.fresh, cr.central_peak_m > 0, ref.area_m2)
        assert term == pytest.approx(ref.craters)
        n_big += int((cr.diameter_m >= 60.0).sum())
    assert c.fresh + c.degraded == n_big > 0
    assert 0 < c.fresh_found <= c.fresh and 0 <= c.degraded_found <= c.degraded
    assert 0 < c.fits_matched <= c.fits
    assert c.diameter_error < 0.15
    # The navigator's error moves the map and the truth with it: the same census.
    moved, _ = write_run(tmp_path / "b", shift_m=(120.0, -80.0), scenario=CRATERED,
                         centres=CENTRES)  # fmt: skip
    m = survey(moved, min_diameter_m=60.0).census
    assert (m.fresh, m.degraded) == (c.fresh, c.degraded)
    assert abs(m.fresh_found - c.fresh_found) <= max(1, 0.1 * c.fresh_found)
    assert abs(m.fits_matched - c.fits_matched) <= max(1, 0.1 * c.fits_matched)


def test_the_command_line(
    tmp_path: Path, write_run: RunWriter, capsys: pytest.CaptureFixture[str]
) -> None:
    run, _ = write_run(tmp_path, scenario=CRATERED, centres=CENTRES)
    assert main([str(run), "--min-diameter-m", "60", "--trials", "3"]) == 0
    out = capsys.readouterr().out
    assert "3 frames; craters >= 60 m: fresh" in out
    assert out.count("against the score") == 7
    assert main([str(tmp_path / "none")]) == 2
    assert "not a run folder" in capsys.readouterr().err
