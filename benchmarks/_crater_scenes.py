"""Synthetic crater scenes with their truth, for the crater level's tests and accuracy figures.

Everything is rendered by the simulator's own crater renderer (``ilp.sim.craters``) on an FFT
fractal background with white noise: the truth catalogues are independent of the detector,
which never sees them. Tiles are 512 × 512 cells of 5.5 m, north up. The ridge and channel
tests draw their backgrounds here too, and measure their lines with
:func:`distance_to_polyline`.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from affine import Affine
from numpy.typing import NDArray

from ilp.dem import Dem
from ilp.onboard.science.craters import CraterFits
from ilp.sim import craters as sim_craters

__all__ = [
    "CELL",
    "SIDE",
    "N",
    "crater_scene",
    "dense_scene",
    "distance_to_polyline",
    "fractal",
    "match_fits",
    "south_up_dem",
]

CELL = 5.5
N = 512
SIDE = N * CELL


def fractal(
    n: int, rng: np.random.Generator, std_m: float, hurst: float = 0.8
) -> NDArray[np.float64]:
    """A periodic fractal surface by spectral synthesis (an independent background)."""
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.rfftfreq(n)[None, :]
    f = np.hypot(fx, fy)
    f[0, 0] = 1.0
    amp = f ** -(hurst + 1.0)
    amp[0, 0] = 0.0
    spec = (rng.standard_normal(amp.shape) + 1j * rng.standard_normal(amp.shape)) * amp
    z = np.fft.irfft2(spec, s=(n, n))
    return np.asarray(z / z.std() * std_m)


def south_up_dem(grid_south_up: NDArray[np.float64]) -> Dem:
    """A north-up Dem of a simulator grid (its row 0 is the south)."""
    return Dem(grid_south_up[::-1].astype(np.float32), Affine(CELL, 0, 0, 0, -CELL, SIDE))


def crater_scene(
    seed: int, n: int = 14, fresh_fraction: float = 0.5, noise_m: float = 1.0
) -> tuple[Dem, sim_craters.Craters]:
    """Separate craters of 12-80 cells across on a fractal, with noise and three NaN gaps."""
    rng = np.random.default_rng(seed)
    placed: list[tuple[float, float, float]] = []
    while len(placed) < n:
        d = math.exp(rng.uniform(math.log(12 * CELL), math.log(80 * CELL)))
        x, y = rng.uniform(0.1 * SIDE, 0.9 * SIDE, 2)
        # Apart by their ejecta reach: each crater is seen whole, the truth is unambiguous.
        if all(math.hypot(x - a, y - b) > 1.3 * (d + e) for a, b, e in placed):
            placed.append((x, y, d))
    p = np.array(placed)
    u = rng.uniform(0.0, 1.0, (n, 3))
    raw = np.column_stack([p, u, np.zeros(n)])
    table = sim_craters.render_table(raw, fresh_fraction, 1.0, 0.2)
    truth = sim_craters.catalog(raw, fresh_fraction, 1.0)
    h = fractal(N, rng, 3.0)
    sim_craters.render_craters(h, np.zeros_like(h), 0, 0, CELL, table)
    h += rng.normal(0.0, noise_m, h.shape)
    z = h[::-1].copy()
    rows, cols = np.mgrid[:N, :N]
    gaps = 0
    while gaps < 3:  # gaps away from the craters (a gap in a rim is a different test)
        r, c = rng.uniform(0, N, 2)
        x, y = (c + 0.5) * CELL, SIDE - (r + 0.5) * CELL
        if all(math.hypot(x - a, y - b) > 1.3 * e + 15 * CELL for a, b, e in placed):
            z[(rows - r) ** 2 + (cols - c) ** 2 < 10**2] = np.nan
            gaps += 1
    return Dem(z.astype(np.float32), Affine(CELL, 0, 0, 0, -CELL, SIDE)), truth


def match_fits(fits: CraterFits, truth: sim_craters.Craters) -> list[int]:
    """For each true crater the closest fit within a quarter of its diameter, else -1."""
    out = []
    for x, y, d in zip(truth.x_m, truth.y_m, truth.diameter_m, strict=True):
        if len(fits) == 0:
            out.append(-1)
            continue
        dist = np.hypot(fits.x_m - x, fits.y_m - y)
        j = int(np.argmin(dist))
        ok = dist[j] < 0.25 * d and 0.7 < fits.diameter_m[j] / d < 1.3
        out.append(j if ok else -1)
    return out


def dense_scene(seed: int, n: int = 400) -> tuple[Dem, sim_craters.Craters]:
    """A saturated field: craters of 6-90 cells, a power law in diameter, overlapping freely
    (half fresh), on a fractal with 1 m noise."""
    rng = np.random.default_rng(seed)
    d = np.minimum(6 * CELL * (1.0 - rng.random(n)) ** (-1.0 / 1.5), 90 * CELL)
    x, y = rng.uniform(0.0, SIDE, (2, n))
    raw = np.column_stack([x, y, d, rng.uniform(0.0, 1.0, (n, 3)), np.zeros(n)])
    h = fractal(N, rng, 3.0)
    table = sim_craters.render_table(raw, 0.5, 1.0, 0.2)
    sim_craters.render_craters(h, np.zeros_like(h), 0, 0, CELL, table)
    h += rng.normal(0.0, 1.0, h.shape)
    return south_up_dem(h), sim_craters.catalog(raw, 0.5, 1.0)


def distance_to_polyline(p: NDArray, xy: NDArray) -> NDArray:
    """Distance of points (n, 2) to a polyline (m, 2)."""
    best = np.full(len(p), np.inf)
    for a, b in itertools.pairwise(xy):
        e = b - a
        t = np.clip(((p - a) @ e) / (e @ e), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(p - (a + t[:, None] * e)).T))
    return best
