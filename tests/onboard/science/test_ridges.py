"""The ridge level against the simulator's truth: crest lines on crater rims and a wrinkle ridge.

The DEMs are rendered by the simulator's own crater and ridge renderers
(``ilp.sim.craters.render_craters``, ``ilp.sim.features.render_polyline``) on an FFT fractal
background with white noise (``benchmarks/_crater_scenes.py``): the truth is independent of
the detector, which never sees it.
"""

from __future__ import annotations

import numpy as np
import pytest

from _crater_scenes import (
    CELL,
    N,
    crater_scene,
    distance_to_polyline,
    fractal,
    south_up_dem,
)
from ilp.onboard.science.ridges import RIDGE_FEATURES, estimate_noise, extract_ridges
from ilp.sim.features import render_polyline


def test_crest_lines_follow_the_crater_rims() -> None:
    dem, truth = crater_scene(4, fresh_fraction=1.0)
    ridges = extract_ridges(dem)
    assert set(ridges.features) == set(RIDGE_FEATURES)
    assert ridges.noise_m == pytest.approx(1.0, rel=0.3)
    pts = np.concatenate(ridges.lines_xy_m)
    close = []
    for x, y, d in zip(truth.x_m, truth.y_m, truth.diameter_m, strict=True):
        # Sample the true rim circle: each point's distance to the nearest crest vertex.
        th = np.linspace(0, 2 * np.pi, 72, endpoint=False)
        rim = np.stack([x + 0.5 * d * np.cos(th), y + 0.5 * d * np.sin(th)], axis=1)
        near = np.min(np.hypot(*(rim[:, None, :] - pts[None, :, :]).transpose(2, 0, 1)), axis=1)
        assert np.mean(near < 2.0 * CELL) > 0.6
        close.append(np.mean(near < 1.5 * CELL))
    assert np.median(close) > 0.85
    assert ridges.features["ridge_count"] == len(ridges.lines_xy_m)
    assert ridges.features["ridge_length_km"] == pytest.approx(ridges.length_m.sum() / 1e3)
    # Rims run round: no preferred strike.
    assert ridges.features["ridge_orientation_coherence"] < 0.3


def test_a_wrinkle_ridge_is_a_long_prominent_line_with_a_strike() -> None:
    rng = np.random.default_rng(8)
    h = fractal(N, rng, 2.0) + rng.normal(0.0, 1.0, (N, N))
    xy = np.array([[300.0, 600.0], [1400.0, 1500.0], [2500.0, 2300.0]])
    render_polyline(h, np.zeros_like(h), 0, 0, CELL, xy, 150.0, 20.0, 2, 1, 0.0)
    ridges = extract_ridges(south_up_dem(h))
    true_len = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
    # The lines near the ridge (its crest lies on the steep side of the arch, 30 m off the
    # centreline) cover most of it; the renderer tapers the ends over 10 % each.
    on = [
        k
        for k, ln in enumerate(ridges.lines_xy_m)
        if np.median(distance_to_polyline(ln, xy)) < 60.0
    ]
    assert sum(ridges.length_m[k] for k in on) > 0.7 * true_len
    s = np.linspace(0.0, 1.0, 300)
    along = np.stack([np.interp(s * 2, [0, 1, 2], xy[:, i]) for i in (0, 1)], axis=1)
    pts = np.concatenate([ridges.lines_xy_m[k] for k in on])
    cover = np.min(np.hypot(*(along[:, None, :] - pts[None, :, :]).transpose(2, 0, 1)), axis=1)
    assert np.mean(cover < 60.0) > 0.75
    # Their prominence is the ridge's, well above the fractal's crests.
    assert np.average(ridges.prominence_m[on], weights=ridges.length_m[on]) > 5.0
    assert ridges.features["ridge_prominence_p90_m"] >= ridges.features["ridge_prominence_m"]


def test_noise_estimate_recovers_white_noise() -> None:
    rng = np.random.default_rng(3)
    h = fractal(N, rng, 3.0) + rng.normal(0.0, 1.5, (N, N))
    assert estimate_noise(south_up_dem(h)) == pytest.approx(1.5, rel=0.15)
