"""Morphometry: analytic surfaces, agreement with GRASS r.param.scale, edges, noise, bad input."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.transform import Affine

from ilp import morphometry as mo
from ilp.dem import Dem, read_dem
from ilp.errors import InputError

GRASS = Path(__file__).resolve().parent / "data" / "grass"
CELL = 2.0
N = 41  # analytic grids: 41 × 41 cells of 2 m, centre cell (20, 20) at x = y = 0


def _quadratic_dem(a=0.0, b=0.0, c=0.0, d=0.0, e=0.0, f=100.0) -> Dem:
    """z = a x² + b y² + c xy + d x + e y + f, x east and y SOUTH from the centre cell (m)."""
    h = N // 2
    rows, cols = np.mgrid[-h : h + 1, -h : h + 1] * CELL
    x, y = cols, rows
    z = a * x * x + b * y * y + c * x * y + d * x + e * y + f
    return Dem(z, Affine(CELL, 0.0, -h * CELL - CELL / 2, 0.0, -CELL, h * CELL + CELL / 2))


def _centre(array: np.ndarray) -> float:
    return float(array[N // 2, N // 2])


def _read(name: str) -> np.ndarray:
    with rasterio.open(GRASS / f"{name}.tif") as src:
        return src.read(1)


# ------------------------------------------------------------------------------------------
# Analytic surfaces (a quadratic is fitted exactly by any window and weighting)
# ------------------------------------------------------------------------------------------

FITS = [(3, 0.0), (5, 1.0), (9, 2.5)]


@pytest.mark.parametrize(("size", "exponent"), FITS)
@pytest.mark.parametrize(
    ("surface", "expected", "maxic", "minic"),
    [
        # A paraboloid cap z = -k r²: convex both ways, principal curvatures 2k (convex > 0).
        (dict(a=-0.01, b=-0.01), mo.PEAK, 0.02, 0.02),
        (dict(a=0.01, b=0.01), mo.PIT, -0.02, -0.02),
        # Saddle z = k (x² - y²): convex along y, concave along x.
        (dict(a=0.01, b=-0.01), mo.PASS, 0.02, -0.02),
        # Level cylindrical ridge along y (z = -k x²) and channel (z = k x²).
        (dict(a=-0.01), mo.RIDGE, 0.02, 0.0),
        (dict(a=0.01), mo.CHANNEL, 0.0, -0.02),
    ],
)
def test_level_quadrics_class_and_curvature(size, exponent, surface, expected, maxic, minic):
    dem = _quadratic_dem(**surface)
    fm = mo.features(dem, size=size, exponent=exponent)
    assert fm.classes[N // 2, N // 2] == expected
    assert _centre(mo.morphometry(dem, "slope", size, exponent)) == pytest.approx(0.0, abs=1e-9)
    assert _centre(mo.morphometry(dem, "maxic", size, exponent)) == pytest.approx(maxic, abs=1e-9)
    assert _centre(mo.morphometry(dem, "minic", size, exponent)) == pytest.approx(minic, abs=1e-9)
    assert _centre(mo.morphometry(dem, "elev", size, exponent)) == pytest.approx(100.0, abs=1e-9)


@pytest.mark.parametrize(("size", "exponent"), FITS)
@pytest.mark.parametrize(("k", "expected"), [(-0.01, mo.RIDGE), (0.01, mo.CHANNEL)])
def test_sloping_ridge_and_channel(size, exponent, k, expected):
    # z = k x² + g y: a cylinder along the slope; across it (the contour direction, x) the
    # surface bends by 2k, so crosc = -2k, the contours curve with planc = 2k / g.
    g = 0.2
    dem = _quadratic_dem(a=k, e=g)
    assert mo.features(dem, size=size, exponent=exponent).classes[N // 2, N // 2] == expected
    assert _centre(mo.morphometry(dem, "crosc", size, exponent)) == pytest.approx(-2 * k)
    assert _centre(mo.morphometry(dem, "planc", size, exponent)) == pytest.approx(2 * k / g)
    assert _centre(mo.morphometry(dem, "slope", size, exponent)) == pytest.approx(
        math.degrees(math.atan(g))
    )


@pytest.mark.parametrize(("size", "exponent"), FITS)
def test_profile_curvature_is_the_curvature_of_the_profile(size, exponent):
    # z = g y + k y² (y south): the profile z(y) has curvature h'' / (1 + h'²)^1.5 at y = 0,
    # h'' = 2k > 0 bends upward (concave), which GRASS counts negative. No bend across.
    g, k = 0.3, 0.004
    dem = _quadratic_dem(b=k, e=g)
    profc = _centre(mo.morphometry(dem, "profc", size, exponent))
    assert profc == pytest.approx(-2 * k / (1 + g * g) ** 1.5)
    assert _centre(mo.morphometry(dem, "longc", size, exponent)) == pytest.approx(-2 * k)
    assert _centre(mo.morphometry(dem, "crosc", size, exponent)) == pytest.approx(0.0, abs=1e-12)
    assert _centre(mo.morphometry(dem, "planc", size, exponent)) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    ("east", "north", "aspect"),
    # Aspect is the downslope direction counted from west towards north.
    [(0.1, 0.0, 0.0), (0.0, -0.1, 90.0), (0.0, 0.1, -90.0), (0.1, 0.1, -45.0), (-0.1, 0.0, 180.0)],
)
def test_tilted_plane_slope_and_aspect(east, north, aspect):
    dem = _quadratic_dem(d=east, e=-north)  # y runs south: dz/dy = -dz/dnorth
    slope = _centre(mo.morphometry(dem, "slope", 5))
    assert slope == pytest.approx(math.degrees(math.atan(math.hypot(east, north))))
    got = _centre(mo.morphometry(dem, "aspect", 5))
    assert abs((got - aspect + 180.0) % 360.0 - 180.0) < 1e-9
    fm = mo.features(dem, size=5)
    assert np.all(fm.classes[2:-2, 2:-2] == mo.PLANAR)
    for name in ("profc", "planc", "longc", "crosc", "maxic", "minic"):
        assert _centre(mo.morphometry(dem, name, 5)) == pytest.approx(0.0, abs=1e-12)


def test_zscale_multiplies_heights_but_not_elev():
    dem = _quadratic_dem(a=-0.01, b=-0.01, d=0.05)
    assert _centre(mo.morphometry(dem, "maxic", 3, zscale=3.0)) == pytest.approx(0.06)
    assert _centre(mo.morphometry(dem, "slope", 3, zscale=3.0)) == pytest.approx(
        math.degrees(math.atan(0.15))
    )
    assert _centre(mo.morphometry(dem, "elev", 3, zscale=3.0)) == pytest.approx(100.0)


def test_kernels_reproduce_quadratics_and_constrained_fit_passes_the_centre():
    rng = np.random.default_rng(3)
    h = 3
    rows, cols = np.mgrid[-h : h + 1, -h : h + 1] * 1.5
    coeffs = rng.normal(size=6)
    window = (
        coeffs[0] * cols**2
        + coeffs[1] * rows**2
        + coeffs[2] * cols * rows
        + coeffs[3] * cols
        + coeffs[4] * rows
        + coeffs[5]
    )
    for constrained in (False, True):
        k = mo.fit_kernels(7, 1.5, 1.3, constrained)
        assert np.allclose(np.tensordot(k, window, axes=2), coeffs, atol=1e-10)
    noisy = window + rng.normal(size=window.shape)
    f = np.tensordot(mo.fit_kernels(7, 1.5, 0.0, True), noisy, axes=2)[5]
    assert f == pytest.approx(noisy[h, h])


@pytest.mark.parametrize("exponent", [0.0, 0.7])
@pytest.mark.parametrize("constrained", [False, True])
def test_coefficient_maps_are_the_kernels_applied_to_each_window(exponent, constrained):
    # Exponent 0 takes the separable box-moment scan, others the 2-D correlations: both must
    # be the plain least-squares kernels applied window by window.
    z = np.random.default_rng(5).normal(0.0, 30.0, (23, 19)) + 2000.0
    dem = Dem(z, Affine(3.0, 0, 0, 0, -3.0, 0))
    q = mo.fit_quadratic(dem, 5, exponent, 1.5, constrained)
    k = mo.fit_kernels(5, 3.0, exponent, constrained)
    for r, c in [(2, 2), (10, 7), (20, 16), (11, 2)]:
        direct = np.tensordot(k, z[r - 2 : r + 3, c - 2 : c + 3], axes=2)
        direct[:5] *= 1.5
        assert np.allclose(q.coeffs[:, r, c], direct, rtol=1e-9, atol=1e-9)


def test_cell_size_follows_grass():
    z = np.zeros((5, 5))
    assert mo.cell_size(Dem(z, Affine(10.0, 0, 0, 0, -10.05, 0))) == 10.05
    assert mo.cell_size(Dem(z, Affine(10.0, 0, 0, 0, -10.5, 0))) == pytest.approx(10.25)


# ------------------------------------------------------------------------------------------
# Agreement with GRASS 8.2.1 r.param.scale (tests/data/grass, scripts/make-grass-reference)
# ------------------------------------------------------------------------------------------

FEATURE_SETS = {
    "rough_feature_a": ("rough", dict()),
    "rough_feature_b": (
        "rough",
        dict(size=9, slope_tolerance=2.0, curvature_tolerance=0.0005, exponent=1.5),
    ),
    "rough_feature_c": (
        "rough",
        dict(
            size=5,
            slope_tolerance=0.5,
            curvature_tolerance=0.0002,
            exponent=1.0,
            zscale=2.0,
            constrained=True,
        ),
    ),
    "rect_feature_a": ("rect", dict()),
}


ENGINES = ["numpy", "numba", "aot"]


def _use_kernels(monkeypatch, engine: str) -> None:
    """Make ilp.morphometry run one of its kernels: NumPy's, numba's jitted or ahead of time."""
    aot = mo._aot_kernels()
    if engine == "aot" and aot is None:
        pytest.skip("the ahead-of-time kernels are not built (python -m ilp.warmup)")
    monkeypatch.setattr(mo, "_use_numba", lambda: engine == "numba")
    monkeypatch.setattr(mo, "_aot_kernels", lambda: aot if engine == "aot" else None)


@pytest.fixture(params=ENGINES)
def kernels(request, monkeypatch):
    """Run each of ilp.morphometry's kernels in turn (the same bits all)."""
    _use_kernels(monkeypatch, request.param)
    return request.param


@pytest.mark.parametrize("name", sorted(FEATURE_SETS))
def test_features_match_grass(name, kernels):
    source, kwargs = FEATURE_SETS[name]
    grass = _read(name)
    ours = mo.features(read_dem(GRASS / f"{source}.tif"), **kwargs).classes
    assert ours.dtype == np.uint8
    assert np.array_equal(ours == 0, grass == 0)  # same edges and no-data halo
    valid = grass != 0
    assert np.mean(ours[valid] == grass[valid]) >= 0.995
    # Every class occurs in the reference, so the agreement is not that of a blank map.
    assert set(np.unique(grass[valid])) >= {mo.PLANAR, mo.CHANNEL, mo.RIDGE}


@pytest.mark.parametrize("variable", mo.VARIABLES)
@pytest.mark.parametrize(("tag", "size", "exponent"), [("a", 3, 0.0), ("b", 9, 1.5)])
def test_variables_match_grass(variable, tag, size, exponent, kernels):
    grass = _read(f"rough_{tag}_{variable}").astype(np.float64)
    ours = mo.morphometry(read_dem(GRASS / "rough.tif"), variable, size, exponent)
    assert np.array_equal(np.isnan(ours), np.isnan(grass))
    ok = np.isfinite(grass)
    diff = np.abs(ours[ok] - grass[ok])
    if variable == "aspect":
        diff = np.abs((ours[ok] - grass[ok] + 180.0) % 360.0 - 180.0)
    # The reference is float32: 6e-8 relative rounding; allow 1e-6.
    assert np.all(diff <= 1e-6 * np.abs(grass[ok]) + 1e-12)


# ------------------------------------------------------------------------------------------
# The kernels: numba's jitted and ahead of time, NumPy's, bit for bit
# ------------------------------------------------------------------------------------------


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).view(np.uint8).tobytes()  # -0.0 and 0.0 differ here


def _kernel_dems() -> dict[str, Dem]:
    rng = np.random.default_rng(11)
    z = np.cumsum(rng.normal(0.0, 3.0, (37, 23)), axis=0) + 900.0
    z[15:18, 9:11] = np.nan
    dems = {
        "rough": read_dem(GRASS / "rough.tif"),
        "rect": read_dem(GRASS / "rect.tif"),
        "walk": Dem(z, Affine(2.0, 0, 0, 0, -2.0, 0)),
        "strip": Dem(rng.normal(size=(6, 301)).astype(np.float32), Affine(1.0, 0, 0, 0, -1.0, 0)),
        "flat": Dem(np.full((12, 12), 7.0), Affine(1.0, 0, 0, 0, -1.0, 0)),
    }
    # Planes at the slope tolerance: the atan decides, not the tan² test.
    for deg in (1.0, 3.0):
        x = np.arange(21) * 1.0
        plane = np.add.outer(np.zeros(21), math.tan(math.radians(deg)) * x) + 5.0
        dems[f"plane{deg:g}"] = Dem(plane, Affine(1.0, 0, 0, 0, -1.0, 0))
    return dems


KERNEL_FITS = [
    dict(size=3),
    dict(size=5, constrained=True, zscale=2.5),
    dict(size=9, exponent=1.5),
    dict(size=5, exponent=1.0, constrained=True),
]
KERNEL_TOLERANCES = [
    dict(),
    dict(slope_tolerance=0.0, curvature_tolerance=0.0),
    dict(slope_tolerance=3.0, curvature_tolerance=0.001),
    dict(slope_tolerance=95.0),
    dict(auto_fraction=0.3),
]


@pytest.mark.parametrize("engine", ["numpy", "aot"])
def test_the_kernels_give_numbas_bits(engine, monkeypatch):
    def run(which: str, fn, *args, **kwargs):
        with monkeypatch.context() as m:
            _use_kernels(m, which)
            return fn(*args, **kwargs)

    for name, dem in _kernel_dems().items():
        for fit in KERNEL_FITS:
            if min(dem.shape) < fit["size"]:
                continue
            a = run("numba", mo.fit_quadratic, dem, **fit).coeffs
            b = run(engine, mo.fit_quadratic, dem, **fit).coeffs
            assert _bits(a) == _bits(b), (name, fit)
            for tol in KERNEL_TOLERANCES:
                fa = run("numba", mo.features, dem, **fit, **tol)
                fb = run(engine, mo.features, dem, **fit, **tol)
                assert np.array_equal(fa.classes, fb.classes), (name, fit, tol)
                assert _bits(np.float64(fa.curvature_tolerance)) == _bits(
                    np.float64(fb.curvature_tolerance)
                ), (name, fit, tol)


def test_the_features_command_loads_no_numba_scipy_opencv_rich_or_pydantic(tmp_path):
    # ``ilp terrain features`` starts in about half a second less without them.
    code = (
        "import sys\n"
        "from ilp.cli import main\n"
        f"assert main(['terrain', 'features', {str(GRASS / 'rough.tif')!r}, "
        f"{str(tmp_path / 'f.tif')!r}, '--size', '9']) == 0\n"
        "print(sorted(m for m in ('numba', 'scipy', 'cv2', 'rich', 'matplotlib', 'pydantic') "
        "if m in sys.modules))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]"


# ------------------------------------------------------------------------------------------
# Edges, no data
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("size", [3, 7])
def test_edges_and_nodata_halo(size):
    h = size // 2
    z = np.random.default_rng(1).normal(size=(30, 40)).astype(np.float32)
    z[12, 17] = -32768.0
    dem = Dem(z, Affine(1.0, 0, 0, 0, -1.0, 0), None, -32768.0)
    expected = np.zeros(z.shape, bool)
    expected[:h] = expected[-h:] = True
    expected[:, :h] = expected[:, -h:] = True
    expected[12 - h : 12 + h + 1, 17 - h : 17 + h + 1] = True
    for name in ("slope", "elev", "minic"):
        assert np.array_equal(np.isnan(mo.morphometry(dem, name, size)), expected)
    assert np.array_equal(mo.features(dem, size=size).classes == 0, expected)
    # NaN heights count as invalid too.
    nan_dem = Dem(np.where(z == -32768.0, np.nan, z), dem.transform)
    assert np.array_equal(np.isnan(mo.morphometry(nan_dem, "slope", size)), expected)


@pytest.mark.parametrize("size", [3, 5, 9, 15, 33, 101])
def test_no_data_halo_is_a_box_dilation(size):
    import cv2

    rng = np.random.default_rng(size)
    for shape, share in [((40, 57), 0.01), ((9, 130), 0.2), ((64, 64), 0.5)]:
        mask = rng.random(shape) < share
        box = np.ones((size, size), np.uint8)
        expected = cv2.dilate(mask.astype(np.uint8), box, borderType=cv2.BORDER_CONSTANT)
        assert np.array_equal(mo._grown(mask, size), expected.astype(bool)), shape


def test_dem_smaller_than_the_window_is_all_nodata():
    dem = Dem(np.zeros((4, 4)), Affine(1.0, 0, 0, 0, -1.0, 0))
    fm = mo.features(dem, size=5)
    assert np.all(fm.classes == 0) and math.isnan(fm.feature_fraction)


# ------------------------------------------------------------------------------------------
# Noise-derived thresholds and the automatic fraction
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("size", "exponent", "p"), [(3, 0.0, 0.05), (7, 1.0, 0.02)])
def test_noise_thresholds_hold_their_false_alarm_rate(size, exponent, p):
    sigma, cell = 0.5, 2.0
    z = np.random.default_rng(size).normal(0.0, sigma, (400, 400))
    dem = Dem(z, Affine(cell, 0, 0, 0, -cell, 0))
    nt = mo.noise_thresholds(sigma, size, cell, exponent, false_alarm=p)
    slope = mo.morphometry(dem, "slope", size, exponent)
    share_slope = np.mean(slope[np.isfinite(slope)] > nt.slope_tolerance)
    assert share_slope == pytest.approx(p, rel=0.2)
    fm = mo.features(
        dem,
        size=size,
        exponent=exponent,
        slope_tolerance=nt.slope_tolerance,
        curvature_tolerance=nt.curvature_tolerance,
    )
    # Level cells dominate, and their tolerance is the binding one: close to p, not above.
    assert 0.6 * p < fm.feature_fraction < 1.15 * p
    # With GRASS's default tolerance the same noise is almost all "features".
    assert mo.features(dem, size=size, exponent=exponent).feature_fraction > 0.9


@pytest.mark.parametrize(("size", "exponent"), [(5, 0.0), (7, 1.0)])
def test_noise_threshold_of_sloping_cells_holds_its_rate(size, exponent):
    # A steep plane rising east (every cell sloping, its gradient along x: the worst
    # direction) plus noise: |crosc| exceeds the sloping tolerance with the stated rate.
    p, sigma, cell = 0.05, 0.5, 2.0
    n = 400
    z = 0.5 * cell * np.arange(n) + np.random.default_rng(size).normal(0.0, sigma, (n, n))
    dem = Dem(z, Affine(cell, 0, 0, 0, -cell, 0))
    nt = mo.noise_thresholds(sigma, size, cell, exponent, false_alarm=p)
    fm = mo.features(
        dem,
        size=size,
        exponent=exponent,
        slope_tolerance=nt.slope_tolerance,
        curvature_tolerance=nt.curvature_sloping,
    )
    assert fm.feature_fraction == pytest.approx(p, rel=0.15)
    assert nt.curvature_tolerance == max(nt.curvature_sloping, nt.curvature_level)


def test_noise_thresholds_scale_with_sigma_and_zscale():
    a = mo.noise_thresholds(0.1, 5, 1.0)
    b = mo.noise_thresholds(0.2, 5, 1.0)
    c = mo.noise_thresholds(0.1, 5, 1.0, zscale=2.0)
    assert b.curvature_tolerance == pytest.approx(2 * a.curvature_tolerance, rel=1e-6)
    assert c.curvature_tolerance == pytest.approx(b.curvature_tolerance, rel=1e-9)
    assert b.sigma_gradient == pytest.approx(2 * a.sigma_gradient)


@pytest.mark.parametrize("exponent", [0.0, 1.0])
@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.8])
def test_auto_fraction_reaches_the_wanted_share(fraction, exponent):
    dem = read_dem(GRASS / "rough.tif")
    fm = mo.features(dem, size=5, exponent=exponent, auto_fraction=fraction)
    valid = int(np.count_nonzero(fm.classes))
    assert fraction - 2.0 / valid <= fm.feature_fraction <= fraction + 1e-12
    # The tolerance it reports gives back the same map.
    again = mo.features(dem, size=5, exponent=exponent, curvature_tolerance=fm.curvature_tolerance)
    assert np.array_equal(again.classes, fm.classes)


def test_feature_rgb_uses_the_paper_colours():
    classes = np.array([[0, 1, 2, 3, 4, 5, 6]], dtype=np.uint8)
    rgb = mo.feature_rgb(classes)
    assert rgb.shape == (1, 7, 3) and rgb.dtype == np.uint8
    assert rgb[0].tolist() == [
        [255, 255, 255],  # no data
        [255, 255, 0],  # planar: yellow
        [0, 0, 0],  # pit: black
        [0, 0, 255],  # channel: blue
        [0, 255, 0],  # pass: green
        [255, 0, 255],  # ridge: magenta
        [255, 0, 0],  # peak: red
    ]


# ------------------------------------------------------------------------------------------
# Bad input
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(size=4), "size must be an odd integer in [3, 499], got 4"),
        (dict(size=1), "got 1"),
        (dict(size=501), "got 501"),
        (dict(size=3.0), "got 3.0"),
        (dict(exponent=4.5), "exponent must be in [0, 4], got 4.5"),
        (dict(zscale=0.0), "zscale must be finite and non-zero, got 0.0"),
        (dict(slope_tolerance=-1.0), "slope_tolerance must be finite and >= 0, got -1.0"),
        (dict(curvature_tolerance=float("nan")), "curvature_tolerance"),
        (dict(auto_fraction=1.0), "auto_fraction must be in (0, 1), got 1.0"),
    ],
)
def test_bad_feature_arguments(kwargs, message):
    dem = _quadratic_dem()
    with pytest.raises(InputError) as info:
        mo.features(dem, **kwargs)
    assert message in str(info.value)


def test_bad_variable_and_noise_arguments():
    dem = _quadratic_dem()
    with pytest.raises(InputError, match=r"variable must be one of .*got 'curv'"):
        mo.morphometry(dem, "curv")
    with pytest.raises(InputError, match=r"sigma must be finite and > 0, got 0\.0"):
        mo.noise_thresholds(0.0)
    with pytest.raises(InputError, match=r"false_alarm must be in \(0, 1\), got 1.5"):
        mo.noise_thresholds(1.0, false_alarm=1.5)
    with pytest.raises(InputError, match="cell size must be finite and > 0, got -2"):
        mo.fit_kernels(3, -2.0)
