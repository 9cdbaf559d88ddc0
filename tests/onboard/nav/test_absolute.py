"""Absolute localisation: a local DEM located on MOLA-like and HRSC-like references."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from rasterio.crs import CRS
from rasterio.transform import Affine
from scipy import ndimage

from ilp.dem import Dem
from ilp.errors import InputError
from ilp.mars import GEOGRAPHIC_CRS, FlightFrame
from ilp.onboard.nav.absolute import (
    LocateConfig,
    LocateResult,
    gradient_features,
    locate,
    masked_ncc,
    morphometric_features,
)
from ilp.scenario import ReferenceProductSpec, TerrainSpec
from ilp.sim.reference import make_reference
from ilp.sim.terrain import SyntheticTerrain

LAT0, LON0 = 32.0, 20.0
#: Area the references cover (flight-plane metres).
HALF = 16_000.0


@pytest.fixture(scope="module")
def frame() -> FlightFrame:
    return FlightFrame(LAT0, LON0)


@pytest.fixture(scope="module")
def crs(frame: FlightFrame) -> CRS:
    return CRS.from_wkt(frame.crs.to_wkt())


@pytest.fixture(scope="module")
def terrain() -> SyntheticTerrain:
    # The default scenario's rugged, cratered relief, on a 10 m truth grid (fast to make).
    spec = TerrainSpec(mean_height_m=-1500.0, hurst=0.8, rms_slope_deg=5.0, tile_cells=256)
    return SyntheticTerrain(spec, 10.0, 1)


@pytest.fixture(scope="module")
def mola(terrain: SyntheticTerrain, frame: FlightFrame) -> Dem:
    spec = ReferenceProductSpec(pixels_per_degree=128.0, noise_m=3.0, track_offset_m=5.0)
    return make_reference(
        terrain, frame, spec, (-HALF, -HALF, HALF, HALF), np.random.default_rng(2)
    )


@pytest.fixture(scope="module")
def hrsc(terrain: SyntheticTerrain, frame: FlightFrame) -> Dem:
    spec = ReferenceProductSpec(resolution_m=100.0, noise_m=5.0)
    b = (-0.6 * HALF, -0.6 * HALF, 0.6 * HALF, 0.6 * HALF)
    return make_reference(terrain, frame, spec, b, np.random.default_rng(3))


def strip(
    terrain: SyntheticTerrain,
    crs: CRS,
    center: tuple[float, float],
    shift: tuple[float, float],
    rng: np.random.Generator,
    length: float = 11_000.0,
    width: float = 3_000.0,
    noise: float = 2.0,
    holes: float = 0.0,
) -> Dem:
    """A strip of the truth at 20 m with noise, offset, tilt, optional holes, and its
    georeference moved by -shift (so the correction to find is +shift)."""
    cx, cy = center
    w = terrain.window(cx - length / 2, cy - width / 2, cx + length / 2, cy + width / 2, level=1)
    z = w.heights.array.astype(np.float64)
    rows, cols = z.shape
    rr, cc = np.mgrid[0:rows, 0:cols]
    cell = w.heights.transform.a
    z = z + 73.0 + 0.0015 * (cc - cols / 2) * cell - 0.001 * (rr - rows / 2) * cell
    z += rng.normal(0.0, noise, z.shape)
    if holes > 0:
        seeds = rng.random(z.shape) < holes / 85.0
        z[ndimage.binary_dilation(seeds, iterations=6)] = np.nan
    t = w.heights.transform
    moved = Affine(t.a, 0.0, t.c - shift[0], 0.0, t.e, t.f - shift[1])
    return Dem(z.astype(np.float32), moved, crs, float("nan"))


def error_cells(result, shift: tuple[float, float]) -> float:
    return math.hypot(result.shift_m[0] - shift[0], result.shift_m[1] - shift[1]) / result.cell_m


def test_masked_ncc_matches_the_direct_sum() -> None:
    rng = np.random.default_rng(0)
    image = rng.normal(size=(2, 23, 19))
    template = rng.normal(size=(2, 7, 5))
    image[:, rng.random((23, 19)) < 0.2] = np.nan
    template[:, 3, 2] = np.nan
    ncc, overlap = masked_ncc(template, image, min_overlap=0.5)
    mt = np.all(np.isfinite(template), axis=0)
    for k, ll in [(0, 0), (5, 7), (16, 14), (9, 3)]:
        sub = image[:, k : k + 7, ll : ll + 5]
        both = mt & np.all(np.isfinite(sub), axis=0)
        a = np.concatenate([t[both] - t[both].mean() for t in template])
        b = np.concatenate([s[both] - s[both].mean() for s in sub])
        want = a @ b / math.sqrt((a @ a) * (b @ b))
        assert ncc[k, ll] == pytest.approx(want, abs=1e-9)
        assert overlap[k, ll] == pytest.approx(both.sum() / mt.sum())


def test_locates_a_flight_plane_strip_on_the_geographic_mola_like_grid(
    terrain: SyntheticTerrain, crs: CRS, mola: Dem
) -> None:
    # Shift of non-integer reference cells (~393 m cells), offset 73 m and a tilt.
    shift = (1234.5, -876.3)
    local = strip(terrain, crs, (-2000.0, 1500.0), shift, np.random.default_rng(1))
    res = locate(local, mola, LocateConfig(search_radius_m=6000.0))
    assert res.found, res.reason
    assert 380 < res.cell_m < 400  # 1/128 deg of longitude at 32 deg N
    assert error_cells(res, shift) < 0.25
    assert res.confidence > 0.5 and res.overlap > 0.9
    # The height offset is recovered to the reference's noise and striping.
    assert res.height_offset_m == pytest.approx(-73.0, abs=8.0)


def test_locates_a_cropped_resampled_part_of_an_hrsc_like_reference(crs: CRS, hrsc: Dem) -> None:
    """A crop of the reference itself, resampled 4x finer, noisy, shifted, offset, tilted."""
    rng = np.random.default_rng(4)
    errors, sigmas, dz = [], [], []
    for _ in range(4):
        r0, c0 = rng.integers(10, 40, 2)
        crop = hrsc.as_float()[r0 : r0 + 40, c0 : c0 + 70]
        fine = ndimage.zoom(crop, 4, order=3, grid_mode=True, mode="nearest")[4:-4, 4:-4]
        rows, cols = fine.shape
        rr, cc = np.mgrid[0:rows, 0:cols]
        fine = fine - 40.0 + 0.002 * cc * 25.0 + 0.001 * rr * 25.0
        fine += rng.normal(0.0, 2.0, fine.shape)
        shift = tuple(rng.uniform(-1500.0, 1500.0, 2))
        t = hrsc.transform
        x0 = t.c + c0 * t.a + 4 * 25.0
        y0 = t.f + r0 * t.e - 4 * 25.0
        local = Dem(
            fine.astype(np.float32),
            Affine(25.0, 0.0, x0 - shift[0], 0.0, -25.0, y0 - shift[1]),
            crs,
            float("nan"),
        )
        res = locate(local, hrsc, LocateConfig(search_radius_m=2500.0))
        assert res.found, res.reason
        errors.append(error_cells(res, shift))
        sigmas.append(res.sigma_m / res.cell_m)
        # Reference minus local at the local centre: the 40 m offset less the tilt there.
        want = 40.0 - (0.05 * (cols - 1) / 2 + 0.025 * (rows - 1) / 2)
        dz.append((res.height_offset_m - want) / res.height_sigma_m)
        assert 0.0 < res.height_sigma_m < 0.5
    assert np.all(np.abs(dz) < 4.0)
    errors_a, sigmas_a = np.array(errors), np.array(sigmas)
    assert np.all(errors_a < 0.2)
    # The sigma is neither wildly optimistic nor uselessly loose.
    assert np.all(errors_a < 4.0 * sigmas_a + 0.02)
    assert np.all(sigmas_a < 0.2)


def test_flat_ground_is_refused(crs: CRS, mola: Dem) -> None:
    rng = np.random.default_rng(5)
    z = -1500.0 + rng.normal(0.0, 1.0, (150, 550))
    local = Dem(z.astype(np.float32), Affine(20.0, 0, -5000.0, 0, -20.0, 1500.0), crs, None)
    res = locate(local, mola, LocateConfig(search_radius_m=6000.0))
    assert not res.found
    assert "relief" in str(res.reason)
    # Noise alone, made rough enough to pass the relief test, does not correlate either.
    rough = -1500.0 + ndimage.gaussian_filter(rng.normal(0.0, 400.0, (150, 550)), 6.0)
    local = Dem(rough.astype(np.float32), local.transform, crs, None)
    res = locate(local, mola, LocateConfig(search_radius_m=6000.0))
    assert not res.found, res


def test_a_strip_from_outside_the_search_region_is_refused(
    terrain: SyntheticTerrain, crs: CRS, mola: Dem
) -> None:
    rng = np.random.default_rng(6)
    for k in range(4):
        far = (40_000.0 + 9000.0 * k, -30_000.0 + 15_000.0 * k)
        # Content from far away, georeferenced near the origin where the reference lies.
        local = strip(terrain, crs, far, (far[0] - 1000.0 * k, far[1]), rng)
        res = locate(local, mola, LocateConfig(search_radius_m=6000.0))
        assert not res.found, (k, res)
        assert res.reason


def test_holes_in_both_dems_are_handled(terrain: SyntheticTerrain, crs: CRS, mola: Dem) -> None:
    shift = (-1650.0, 2210.0)
    local = strip(terrain, crs, (3000.0, -2500.0), shift, np.random.default_rng(7), holes=0.25)
    assert 0.1 < np.mean(~local.valid_mask()) < 0.5
    holed = mola.array.copy()
    holed[20:30, 25:40] = int(mola.nodata)
    ref = Dem(holed, mola.transform, mola.crs, mola.nodata)
    res = locate(local, ref, LocateConfig(search_radius_m=6000.0))
    assert res.found, res.reason
    assert error_cells(res, shift) < 0.3


def test_bad_inputs_are_input_errors(crs: CRS, mola: Dem) -> None:
    z = np.zeros((50, 50), np.float32)
    bare = Dem(z, Affine(20.0, 0, 0, 0, -20.0, 0), None, None)
    with pytest.raises(InputError, match="no CRS"):
        locate(bare, mola)
    geo = Dem(z, Affine(0.001, 0, 20, 0, -0.001, 32), mola.crs, None)
    with pytest.raises(InputError, match="projected CRS"):
        locate(geo, mola)
    far = Dem(z + 1.0, Affine(20.0, 0, 900_000.0, 0, -20.0, 900_000.0), crs, None)
    with pytest.raises(InputError, match="no overlap"):
        locate(far, mola, LocateConfig(search_radius_m=5000.0))
    with pytest.raises(InputError, match="search_radius_m"):
        LocateConfig(search_radius_m=-1.0)
    empty = Dem(np.full((5, 5), np.nan, np.float32), Affine(20.0, 0, 0, 0, -20.0, 0), crs, None)
    with pytest.raises(InputError, match="no valid cell"):
        locate(empty, mola)


def test_a_patch_too_small_for_the_reference_is_refused(
    terrain: SyntheticTerrain, crs: CRS, mola: Dem, hrsc: Dem
) -> None:
    # 2 km x 1.2 km: a handful of 393 m cells, however rugged.
    local = strip(terrain, crs, (0.0, 0.0), (300.0, 200.0), np.random.default_rng(8),
                  length=2000.0, width=1200.0)  # fmt: skip
    res = locate(local, mola, LocateConfig(search_radius_m=6000.0))
    assert not res.found
    assert "too little overlap" in str(res.reason)
    # The same patch has enough cells of the HRSC-like grid (100 m).
    res = locate(local, hrsc, LocateConfig(search_radius_m=2000.0))
    assert res.found, res.reason
    assert error_cells(res, (300.0, 200.0)) < 0.2


def test_two_grids_without_a_crs_share_units(hrsc: Dem) -> None:
    bare_ref = Dem(hrsc.array, hrsc.transform, None, hrsc.nodata)
    crop = hrsc.as_float()[30:70, 20:100] + 12.0
    t = hrsc.transform
    shift = (-437.0, 264.0)
    moved = Affine(t.a, 0.0, t.c + 20 * t.a - shift[0], 0.0, t.e, t.f + 30 * t.e - shift[1])
    res = locate(Dem(crop, moved, None, None), bare_ref, LocateConfig(search_radius_m=1500.0))
    assert res.found, res.reason
    assert error_cells(res, shift) < 0.05


def test_a_noisy_fine_reference_is_matched_on_smoothed_heights(
    terrain: SyntheticTerrain, crs: CRS, hrsc: Dem
) -> None:
    # 30 m of noise per 100 m cell: its gradients are mostly noise and the peak stays below
    # the refusal threshold, unless both grids are smoothed first (the default 100 m).
    rng = np.random.default_rng(9)
    noisy = Dem(
        (hrsc.as_float() + rng.normal(0.0, 30.0, hrsc.shape)).astype(np.float32),
        hrsc.transform,
        hrsc.crs,
        float("nan"),
    )
    for k in range(3):
        shift = tuple(rng.uniform(-1500.0, 1500.0, 2))
        center = tuple(rng.uniform(-3000.0, 3000.0, 2))
        local = strip(terrain, crs, center, shift, np.random.default_rng(k), length=6000.0)
        raw = locate(local, noisy, LocateConfig(search_radius_m=2500.0, smoothing_m=0.0))
        assert not raw.found
        assert "correlation too low" in str(raw.reason)
        res = locate(local, noisy, LocateConfig(search_radius_m=2500.0))
        assert res.found, res.reason
        assert error_cells(res, shift) < 0.25


def test_the_share_of_relief_explained_is_part_of_the_refusal_rule(
    terrain: SyntheticTerrain, crs: CRS, mola: Dem
) -> None:
    local = strip(terrain, crs, (3000.0, -2500.0), (-1650.0, 2210.0), np.random.default_rng(7))
    res = locate(local, mola, LocateConfig(search_radius_m=6000.0))
    assert res.found, res.reason
    # 2 m of noise on a rugged strip: the reference explains nearly all its relief.
    assert 0.9 < res.explained <= 1.0
    strict = locate(local, mola, LocateConfig(search_radius_m=6000.0, min_explained=0.999))
    assert not strict.found
    assert "explains too little" in str(strict.reason)
    with pytest.raises(InputError, match="min_explained"):
        LocateConfig(min_explained=1.5)


def test_morphometric_feature_maps_mark_the_classes_and_locate(
    terrain: SyntheticTerrain, crs: CRS, mola: Dem
) -> None:
    # A paraboloid peak and pit on a plane: their centres carry the peak and pit maps.
    yy, xx = np.mgrid[0:41, 0:61] * 100.0
    z = 200.0 * np.exp(-((xx - 1500.0) ** 2 + (yy - 2000.0) ** 2) / 600.0**2)
    z -= 150.0 * np.exp(-((xx - 4500.0) ** 2 + (yy - 2000.0) ** 2) / 600.0**2)
    maps = morphometric_features(z, 100.0)
    assert maps.shape == (7, 41, 61)
    grads = gradient_features(z, 100.0)
    np.testing.assert_array_equal(maps[:2], grads)
    peak, pit = maps[6], maps[2]
    assert peak[20, 15] > 0 and pit[20, 15] == 0
    assert pit[20, 45] > 0 and peak[20, 45] == 0
    # The indicators are scaled to the gradients' RMS.
    assert np.nanmax(peak) == pytest.approx(float(np.sqrt(np.nanmean(grads**2))))
    shift = (-1650.0, 2210.0)
    local = strip(terrain, crs, (3000.0, -2500.0), shift, np.random.default_rng(7))
    res = locate(local, mola, LocateConfig(search_radius_m=6000.0, features=morphometric_features))
    assert res.found, res.reason
    assert error_cells(res, shift) < 0.3


def test_a_partly_measured_cell_is_taken_at_the_centroid_of_its_measured_part() -> None:
    from ilp.onboard.nav.absolute import _crs_pair, _Grid, _warp_local

    # 10 m local cells, 40 m matching cells; the left 100 m of the local DEM is a hole, so
    # matching column 2 (80-120 m) is measured over 100-120 m only: centroid +0.25 cell.
    z = np.tile(np.arange(40, dtype=np.float32) * 10.0 + 5.0, (40, 1))  # height = x
    z[:, :10] = np.nan
    local = Dem(z, Affine(10.0, 0, 0, 0, -10.0, 400.0), None, float("nan"))
    crs, _ = _crs_pair(local, local)
    mean, frac, offset = _warp_local(local, crs, _Grid(0.0, 400.0, 40.0, 10, 10))
    np.testing.assert_allclose(frac[:, 2], 0.5)
    np.testing.assert_allclose(offset[1][:, 2], 0.25)
    np.testing.assert_allclose(offset[1][:, 3:], 0.0, atol=1e-12)
    np.testing.assert_allclose(offset[0], 0.0, atol=1e-12)
    # The mean is the height at that centroid (x = 110 m), not at the cell's centre (100 m).
    np.testing.assert_allclose(mean[:, 2], 110.0)


def test_reference_ground_reads_the_product_on_the_flight_plane(
    terrain: SyntheticTerrain, crs: CRS, mola: Dem
) -> None:
    from ilp.onboard.nav.absolute import reference_ground

    height = reference_ground(mola, crs)
    # The geographic MOLA-like grid read on the flight plane follows the truth's area means
    # within the product's noise, striping and sub-cell relief.
    pts = np.random.default_rng(10).uniform(-0.8 * HALF, 0.8 * HALF, (40, 2))
    got = np.array([height(float(x), float(y)) for x, y in pts])
    truth = np.array([float(terrain.height_at(x, y)) for x, y in pts])
    assert np.all(np.isfinite(got))
    # 18 m RMS against 260 m of relief.
    assert float(np.sqrt(np.mean((got - truth) ** 2))) < 30.0
    assert math.isnan(height(10.0 * HALF, 0.0))


# --------------------------------------------------------------------------------------------
# The fix as a document
# --------------------------------------------------------------------------------------------


def _found(shift: tuple[float, float]) -> LocateResult:
    """A fix as :func:`locate` would return it, written by hand."""
    return dataclasses.replace(
        LocateResult.refused("unused"),
        found=True,
        reason=None,
        shift_m=shift,
        covariance_m2=np.array([[4.0, 0.5], [0.5, 9.0]]),
        sigma_m=3.0,
        confidence=0.8,
        peak=0.9,
        secondary=0.3,
        overlap=1.0,
        height_offset_m=73.0,
        explained=0.95,
        height_sigma_m=0.5,
        tilt=(0.001, -0.002),
        cell_m=390.0,
        search_cell_m=780.0,
        cells=1200,
    )


def _plane_dem(crs: CRS | None) -> Dem:
    """20 x 40 cells of 50 m centred on the flight plane's origin."""
    return Dem(np.zeros((20, 40), np.float32), Affine(50.0, 0, -1000.0, 0, -50.0, 500.0), crs, None)


def test_a_fix_as_a_document_places_the_corrected_centre(crs: CRS, frame: FlightFrame) -> None:
    geographic = CRS.from_user_input(GEOGRAPHIC_CRS)
    grid = Affine(0.1, 0, 19.8, 0, -0.1, 32.2)
    reference = Dem(np.zeros((4, 4), np.float32), grid, geographic, None)
    doc = _found((1200.0, -800.0)).to_document(_plane_dem(crs), reference)
    assert json.loads(json.dumps(doc, allow_nan=False)) == doc
    assert doc["found"] is True and "reason" not in doc
    assert doc["shift_m"] == [1200.0, -800.0]
    assert doc["covariance_m2"] == [[4.0, 0.5], [0.5, 9.0]]
    lat, lon = frame.geographic_from_plane(1200.0, -800.0)
    assert doc["lat_deg"] == pytest.approx(float(lat), abs=1e-9)
    assert doc["lon_deg"] == pytest.approx(float(lon), abs=1e-9)
    # The reference is geographic on the same sphere: its centre is that (lon, lat).
    assert doc["center"] == pytest.approx([float(lon), float(lat)], abs=1e-9)
    assert (doc["sigma_m"], doc["confidence"]) == (3.0, 0.8)
    assert (doc["peak"], doc["secondary"]) == (0.9, 0.3)
    assert (doc["overlap"], doc["height_offset_m"], doc["height_sigma_m"]) == (1.0, 73.0, 0.5)
    assert (doc["cell_m"], doc["search_cell_m"]) == (390.0, 780.0)


def test_a_fix_without_crs_is_in_the_local_units() -> None:
    doc = _found((10.0, 20.0)).to_document(_plane_dem(None), _plane_dem(None))
    assert doc["center"] == [10.0, 20.0]
    assert doc["lat_deg"] is None and doc["lon_deg"] is None


def test_a_refusal_as_a_document_has_its_reason_and_no_nan() -> None:
    doc = LocateResult.refused("too little relief").to_document(_plane_dem(None), _plane_dem(None))
    assert json.loads(json.dumps(doc, allow_nan=False)) == doc
    assert doc["found"] is False and doc["reason"] == "too little relief"
    assert doc["shift_m"] is None and doc["center"] is None and "covariance_m2" not in doc
    assert doc["sigma_m"] is None and doc["peak"] is None and doc["cell_m"] is None
    assert doc["confidence"] == 0.0 and doc["overlap"] == 0.0
    assert list(doc) == [
        "found", "shift_m", "center", "sigma_m", "confidence", "lat_deg", "lon_deg", "reason",
        "peak", "secondary", "overlap", "height_offset_m", "height_sigma_m", "cell_m",
        "search_cell_m",
    ]  # fmt: skip
