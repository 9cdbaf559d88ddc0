"""The channel level against the simulator's truth: a sinuous channel traced along its axis.

The DEMs are rendered by the simulator's own channel renderer
(``ilp.sim.features.render_polyline``) on an FFT fractal background with white noise and a NaN
gap (``benchmarks/_crater_scenes.py``): the truth is independent of the detector, which never
sees it. Channels come out of :func:`ilp.onboard.science.segment.segment`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from affine import Affine

from _crater_scenes import CELL, SIDE, N, distance_to_polyline, fractal
from ilp.dem import Dem
from ilp.onboard.science.ridges import extract_ridges
from ilp.onboard.science.segment import segment
from ilp.sim.features import render_polyline


@pytest.mark.parametrize("seed", [21, 22])
def test_a_channel_is_traced_along_its_axis(seed: int) -> None:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, 200)
    xy = np.stack([400.0 + 2000.0 * t, SIDE / 2 + 150.0 * np.sin(2 * np.pi * 1.5 * t + seed)], 1)
    true_len = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
    width, depth = 80.0, 8.0
    h = fractal(N, rng, 3.0)
    render_polyline(h, np.zeros_like(h), 0, 0, CELL, xy, width / 2, depth, 0, 1, 0.0)
    h += rng.normal(0.0, 1.0, h.shape)
    z = h[::-1].copy()
    z[250:262, 100:112] = np.nan  # a gap beside the channel
    dem = Dem(z.astype(np.float32), Affine(CELL, 0, 0, 0, -CELL, SIDE))
    seg = segment(dem, extract_ridges(dem))
    ch = seg.channels
    assert len(ch) >= 1
    k = int(np.argmax(ch.length_m))
    assert ch.length_m[k] == pytest.approx(true_len, rel=0.15)
    d = distance_to_polyline(ch.lines_xy_m[k], xy)
    assert np.median(d) < CELL
    assert np.percentile(d, 95) < 3 * CELL
    # A U (parabolic) section is 1/√2 of its full width at half depth.
    assert ch.width_m[k] == pytest.approx(width / math.sqrt(2), rel=0.2)
    assert ch.depth_m[k] == pytest.approx(depth, rel=0.25)
    assert seg.features["channel_length_km"] == pytest.approx(ch.length_m.sum() / 1e3)
    assert len(seg.craters) == 0
