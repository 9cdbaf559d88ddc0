"""The coarse science level: class shares, slope, relief and roughness of a DEM tile."""

from __future__ import annotations

import math

import numpy as np
import pytest
from affine import Affine

from ilp.dem import Dem
from ilp.errors import InputError
from ilp.onboard.science.features import COARSE_FEATURES, coarse_features, decimate

CELL = 5.0


def _dem(z: np.ndarray) -> Dem:
    return Dem(z.astype(np.float32), Affine(CELL, 0, 0, 0, -CELL, 0), None, None)


def test_a_tilted_plane_has_its_slope_and_no_features() -> None:
    _, cols = np.mgrid[0:128, 0:128]
    z = 0.1 * cols * CELL  # 10 % grade: 5.71°
    f = coarse_features(_dem(z))
    assert set(f) == set(COARSE_FEATURES)
    assert f["slope_mean_deg"] == pytest.approx(math.degrees(math.atan(0.1)), abs=1e-3)
    assert f["slope_std_deg"] == pytest.approx(0.0, abs=1e-3)
    assert f["slope_contrast"] == pytest.approx(1.0, abs=1e-4)
    assert f["relief_log"] == pytest.approx(math.log10(1.0 + f["relief_m"]))
    assert f["share_planar"] == pytest.approx(1.0)
    assert f["roughness_m"] == pytest.approx(0.0, abs=1e-4)
    assert f["relief_m"] == pytest.approx(0.96 * 0.1 * 127 * CELL, rel=0.02)


def test_a_crater_field_has_pits_and_rims() -> None:
    rows, cols = np.mgrid[0:200, 0:200].astype(float)
    z = np.zeros((200, 200))
    rng = np.random.default_rng(0)
    for _ in range(25):
        r0, c0, rad = rng.uniform(20, 180), rng.uniform(20, 180), rng.uniform(5, 15)
        d = np.hypot(rows - r0, cols - c0) / rad
        z += np.where(
            d < 1,
            -0.2 * rad * CELL * (1 - d**2),
            0.05 * rad * CELL * np.exp(-((d - 1) ** 2) / 0.05),
        )
    f = coarse_features(_dem(z))
    flat = coarse_features(_dem(np.zeros((200, 200))))
    assert f["share_pit"] > 0.001 and f["share_ridge"] + f["share_peak"] > 0.01
    assert f["share_planar"] < 0.95 <= flat["share_planar"]
    assert f["relief_m"] > 10 * max(flat["relief_m"], 1e-6)
    assert sum(
        f[f"share_{n}"] for n in ("planar", "pit", "channel", "pass", "ridge", "peak")
    ) == pytest.approx(1.0)


def test_roughness_measures_the_fine_relief() -> None:
    rng = np.random.default_rng(1)
    smooth = coarse_features(_dem(np.zeros((128, 128))))
    noisy = coarse_features(_dem(rng.normal(0, 2.0, (128, 128))))
    assert smooth["roughness_m"] == pytest.approx(0.0, abs=1e-6)
    assert 1.0 < noisy["roughness_m"] < 2.0  # a 3×3 quadratic absorbs part of white noise


def test_large_tiles_are_averaged_down_and_nodata_is_ignored() -> None:
    z = np.tile(np.arange(1024, dtype=float), (1024, 1))
    small = decimate(_dem(z), 256)
    assert small.array.shape == (256, 256)
    assert small.transform.a == pytest.approx(4 * CELL)
    assert float(small.array[0, 0]) == pytest.approx(1.5)
    z[:, :512] = np.nan
    f = coarse_features(_dem(z))
    assert f["valid_fraction"] == pytest.approx(0.5)
    assert f["slope_mean_deg"] == pytest.approx(math.degrees(math.atan(1 / CELL)), abs=1e-2)


def test_a_given_block_fixes_the_grid_whatever_the_tile_size() -> None:
    """A flight's tiles differ in size (height, heading); with one block they are analysed
    on the same cell, without it each tile's size sets its own."""
    rng = np.random.default_rng(3)
    z = rng.normal(0.0, 1.0, (800, 800))
    small, large = _dem(z[:400, :400]), _dem(z)
    assert decimate(small, 256).transform.a != decimate(large, 256).transform.a
    assert decimate(small, 256, 3).transform.a == decimate(large, 256, 3).transform.a == 3 * CELL
    a, b = coarse_features(small, block=3), coarse_features(large, block=3)
    # The same white noise averaged over the same blocks: the same slope statistics.
    assert a["slope_std_deg"] == pytest.approx(b["slope_std_deg"], rel=0.05)
    for bad in (0, 2.5, True):
        with pytest.raises(InputError, match="block"):
            decimate(small, 256, bad)  # type: ignore[arg-type]


def test_an_empty_tile_gives_nan_and_bad_input_is_named() -> None:
    f = coarse_features(_dem(np.full((64, 64), np.nan)))
    assert f["valid_fraction"] == 0.0 and math.isnan(f["relief_m"])
    with pytest.raises(InputError, match="max_cells"):
        decimate(_dem(np.zeros((16, 16))), 4)
