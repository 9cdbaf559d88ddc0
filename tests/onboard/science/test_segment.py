"""The segments level's craters against the simulator's truth; the deeper levels' shapes and input.

The craters of ``ilp.onboard.science.craters`` are tested here, through
:func:`ilp.onboard.science.segment.segment` (``test_craters.py`` is the simulator's, and test
files need distinct names). The DEMs are rendered by the simulator's own crater renderer
(``ilp.sim.craters.render_craters``) on an FFT fractal background with white noise and NaN
gaps: the truth catalogues are independent of the detector, which never sees them. The crest
lines, channels and texture have their own files (``test_ridges.py``, ``test_channels.py``,
``test_texture.py``); the names, empty tiles and bad input of all three levels stay here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from affine import Affine
from numpy.typing import NDArray
from scipy import optimize

from _crater_scenes import (
    CELL,
    SIDE,
    N,
    crater_scene,
    dense_scene,
    fractal,
    match_fits,
    south_up_dem,
)
from ilp.dem import Dem
from ilp.errors import InputError
from ilp.onboard.science import craters as cr
from ilp.onboard.science.ridges import RIDGE_FEATURES, extract_ridges
from ilp.onboard.science.segment import FULL_LEVELS, SEGMENT_FEATURES, segment
from ilp.onboard.science.texture import TEXTURE_FEATURES, image_texture
from ilp.sim import craters as sim_craters

# ------------------------------------------------------------------------------------------
# Craters
# ------------------------------------------------------------------------------------------


def test_craters_are_found_and_measured() -> None:
    # Three tiles of 14 craters, half fresh, half degraded (rims of 0.5-4 m under 1 m noise).
    found = fresh_found = n_fresh = total = 0
    d_err_fresh: list[float] = []
    d_err_degraded: list[float] = []
    for seed in (1, 2, 3):
        dem, truth = crater_scene(seed)
        seg = segment(dem, extract_ridges(dem))
        assert set(seg.features) == set(SEGMENT_FEATURES)
        fits = seg.craters
        match = match_fits(fits, truth)
        total += len(truth)
        n_fresh += int(truth.fresh.sum())
        for i, j in enumerate(match):
            if j < 0:
                continue
            found += 1
            d = truth.diameter_m[i]
            err = abs(fits.diameter_m[j] / d - 1.0)
            if truth.fresh[i]:
                fresh_found += 1
                d_err_fresh.append(err)
            else:
                d_err_degraded.append(err)
            assert fits.depth_m[j] == pytest.approx(truth.depth_m[i], rel=0.25)
            off = math.hypot(fits.x_m[j] - truth.x_m[i], fits.y_m[j] - truth.y_m[i])
            assert off < 0.1 * d
            assert 0.0 < fits.completeness[j] <= 1.0
        # Few false craters: fits matching no true crater.
        assert len(fits) - len({j for j in match if j >= 0}) <= 1
        assert seg.features["crater_count"] == len(fits)
        assert seg.features["crater_largest_d_m"] == pytest.approx(fits.diameter_m.max())
        ratio = np.mean(fits.depth_m / fits.diameter_m)
        assert seg.features["crater_depth_ratio"] == pytest.approx(ratio)
        # The area share is the found craters' true disc area share within 25 %.
        hit = [i for i, j in enumerate(match) if j >= 0]
        true_share = float(np.sum(np.pi * (truth.diameter_m[hit] / 2) ** 2)) / SIDE**2
        assert seg.features["crater_area_share"] == pytest.approx(true_share, rel=0.25)
    assert fresh_found == n_fresh
    assert found >= 0.85 * total, (found, total)
    # Diameters: fresh (sharp rims) all within 10 %; degraded (low rounded rims) mostly.
    assert max(d_err_fresh) < 0.10
    assert np.mean(np.array(d_err_degraded) < 0.10) >= 0.85
    assert max(d_err_degraded) < 0.20


def test_large_fresh_craters_are_found_in_a_dense_field() -> None:
    # Small craters on a large one's floor and walls must not hide it (the rays start out at
    # 0.6 of the template's radius), nor a slope (the template score is detrended).
    found = total = false = fits_n = 0
    for seed in (1, 2):
        dem, truth = dense_scene(seed)
        fits = segment(dem, extract_ridges(dem)).craters
        match = np.array(match_fits(fits, truth))
        away = (np.minimum(truth.x_m, truth.y_m) > 0.1 * SIDE) & (
            np.maximum(truth.x_m, truth.y_m) < 0.9 * SIDE
        )
        big = away & (truth.diameter_m >= 20 * CELL) & truth.fresh
        found += int((match[big] >= 0).sum())
        total += int(big.sum())
        fits_n += len(fits)
        false += len(fits) - len(set(match[match >= 0].tolist()))
    assert found >= 0.75 * total, (found, total)
    assert false <= 0.1 * fits_n, (false, fits_n)


def test_fresh_craters_fit_tightly() -> None:
    dem, truth = crater_scene(7, fresh_fraction=1.0)
    fits = segment(dem, extract_ridges(dem)).craters
    match = match_fits(fits, truth)
    assert all(j >= 0 for j in match)
    j = np.array(match)
    err = np.abs(fits.diameter_m[j] / truth.diameter_m - 1.0)
    assert np.median(err) < 0.03
    assert np.all(err < 0.08)
    assert np.all(np.abs(fits.depth_m[j] / truth.depth_m - 1.0) < 0.2)


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_rough_terrain_without_craters_has_few_false_craters(seed: int) -> None:
    rng = np.random.default_rng(seed)
    h = fractal(N, rng, 6.0, hurst=0.7) + rng.normal(0.0, 2.0, (N, N))
    seg = segment(south_up_dem(h), extract_ridges(south_up_dem(h)))
    assert len(seg.craters) <= 1


def test_a_noisy_bowl_is_not_a_crater_without_a_rim_closed_enough() -> None:
    # Half a crater: the tile edge cuts it, so at most half its rim is seen.
    rng = np.random.default_rng(5)
    h = fractal(N, rng, 1.0)
    raw = np.array([[2.0 * CELL, SIDE / 2, 60 * CELL, 0.1, 0.5, 0.5, 0.0]])
    sim_craters.render_craters(
        h, np.zeros_like(h), 0, 0, CELL, sim_craters.render_table(raw, 1.0, 1.0, 0.2)
    )
    seg = segment(south_up_dem(h), extract_ridges(south_up_dem(h)))
    assert len(seg.craters) == 0


# ------------------------------------------------------------------------------------------
# The circle fit against scipy's geometric least squares
# ------------------------------------------------------------------------------------------


def test_the_circle_fit_matches_scipy_least_squares() -> None:
    rng = np.random.default_rng(9)
    th = rng.uniform(0.3, 2 * np.pi, 40)  # an arc with a gap
    cy, cx, r = 100.3, 57.8, 21.4
    ys = cy + r * np.sin(th) + rng.normal(0, 0.4, th.size)
    xs = cx + r * np.cos(th) + rng.normal(0, 0.4, th.size)
    keep = np.zeros(th.size, bool)
    fy, fx, fr, rms, kept = cr._fit_circle(ys, xs, th.size, keep, cy + 3.0, cx - 2.0)

    def resid(p: NDArray) -> NDArray:
        return np.hypot(xs - p[0], ys - p[1]) - p[2]

    ref = optimize.least_squares(resid, x0=[cx - 2.0, cy + 3.0, 15.0]).x
    assert kept == th.size
    assert (fx, fy, fr) == pytest.approx(tuple(ref), abs=1e-3)
    assert rms == pytest.approx(float(np.sqrt(np.mean(resid(ref) ** 2))), rel=1e-3)


# ------------------------------------------------------------------------------------------
# Shapes, empty tiles, bad input
# ------------------------------------------------------------------------------------------


def test_levels_and_names() -> None:
    assert FULL_LEVELS == ("ridges", "segments", "texture")
    assert len(set(RIDGE_FEATURES + SEGMENT_FEATURES + TEXTURE_FEATURES)) == (
        len(RIDGE_FEATURES) + len(SEGMENT_FEATURES) + len(TEXTURE_FEATURES)
    )


@pytest.mark.parametrize("fill", [np.nan, 7.0])
def test_empty_and_flat_tiles_give_nan_or_zero_features(fill: float) -> None:
    dem = Dem(np.full((64, 64), fill, np.float32), Affine(CELL, 0, 0, 0, -CELL, 0))
    ridges = extract_ridges(dem)
    seg = segment(dem, ridges)
    assert ridges.lines_xy_m == () and len(seg.craters) == 0 and len(seg.channels) == 0
    for value in [*ridges.features.values(), *seg.features.values()]:
        assert math.isnan(value) or value == 0.0
    if math.isnan(fill):
        assert all(math.isnan(v) for v in seg.features.values())
    tiny = Dem(np.zeros((0, 0), np.float32), Affine(CELL, 0, 0, 0, -CELL, 0))
    assert all(math.isnan(v) for v in segment(tiny, extract_ridges(tiny)).features.values())
    empty = image_texture(np.zeros((0, 0), np.uint16), 12)
    assert all(math.isnan(v) for v in empty.features.values())


def test_bad_input_is_an_input_error() -> None:
    dem = Dem(np.zeros((32, 32), np.float32), Affine(CELL, 0, 0, 0, -CELL, 0))
    with pytest.raises(InputError, match="dem must be"):
        extract_ridges(np.zeros((32, 32)))  # type: ignore[arg-type]
    with pytest.raises(InputError, match="numeric"):
        extract_ridges(Dem(np.zeros((32, 32), bool), Affine(CELL, 0, 0, 0, -CELL, 0)))
    with pytest.raises(InputError, match="sigma_cells"):
        extract_ridges(dem, sigma_cells=(0.0,))
    with pytest.raises(InputError, match="another grid"):
        other = Dem(np.zeros((40, 32), np.float32), Affine(CELL, 0, 0, 0, -CELL, 0))
        segment(other, extract_ridges(dem))
    with pytest.raises(InputError, match="ridges must be"):
        segment(dem, None)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="min_template_score"):
        segment(dem, extract_ridges(dem), min_template_score=0.0)
    with pytest.raises(InputError, match="2-D"):
        image_texture(np.zeros((4, 4, 3), np.uint16), 12)
    with pytest.raises(InputError, match="dtype"):
        image_texture(np.zeros((64, 64), bool), 12)
    with pytest.raises(InputError, match="bits"):
        image_texture(np.zeros((64, 64), np.uint16), 0)
    with pytest.raises(InputError, match="non-finite"):
        image_texture(np.full((64, 64), np.nan), 12)
