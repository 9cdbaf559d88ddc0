"""DEM files in and out: GeoTIFF round trips, PDS3 MOLA MEGDR labels, PDS4, bad files."""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import numpy as np
import pyproj
import pytest
import rasterio
from rasterio.crs import CRS
from rasterio.errors import NotGeoreferencedWarning
from rasterio.transform import Affine

from ilp.dem import Dem, read_dem, read_window, write_dem
from ilp.errors import InputError

MARS_EQUIRECT_WKT = (
    'PROJCS["Mars (2015) equirectangular",GEOGCS["Mars (2015) - Sphere / Ocentric",'
    'DATUM["Mars (2015) - Sphere",SPHEROID["Mars (2015) - Sphere",3396190,0]],'
    'PRIMEM["Reference Meridian",0],UNIT["degree",0.0174532925199433]],'
    'PROJECTION["Equirectangular"],PARAMETER["standard_parallel_1",0],'
    'PARAMETER["central_meridian",0],PARAMETER["false_easting",0],'
    'PARAMETER["false_northing",0],UNIT["metre",1]]'
)


# ------------------------------------------------------------------------------------------
# GeoTIFF
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("dtype", "crs", "nodata"),
    [
        ("float32", "IAU_2015:49900", float("nan")),
        ("int16", "IAU_2015:49900", -32768.0),
        ("float64", None, None),
        ("float32", MARS_EQUIRECT_WKT, -3.4028234663852886e38),
    ],
)
def test_geotiff_round_trip(tmp_path: Path, dtype: str, crs: str | None, nodata) -> None:
    rng = np.random.default_rng(0)
    array = (rng.normal(0.0, 1000.0, (300, 257))).astype(dtype)
    if nodata is not None:
        array[5, 7] = nodata
    transform = (
        Affine(1 / 128, 0.0, -48.25, 0.0, -1 / 128, 22.75)
        if crs == "IAU_2015:49900"
        else Affine(50.0, 0.0, -6500.0, 0.0, -50.0, 4200.0)
    )
    rio_crs = None if crs is None else CRS.from_user_input(crs)
    dem = Dem(array, transform, rio_crs, nodata)
    path = write_dem(tmp_path / "sub" / "dem.tif", dem)
    back = read_dem(path)
    assert back.array.dtype == np.dtype(dtype)
    assert back.transform.almost_equals(transform, precision=1e-12)
    assert back.crs == rio_crs
    assert np.array_equal(back.valid_mask(), dem.valid_mask())
    assert not back.valid_mask()[5, 7] or nodata is None
    assert np.array_equal(back.as_float(), dem.as_float(), equal_nan=True)
    with rasterio.open(path) as src:
        assert src.profile["tiled"] and src.profile["compress"] == "deflate"
    if crs == "IAU_2015:49900":
        assert back.crs.to_authority() == ("IAU_2015", "49900")


def test_write_casts_to_the_requested_dtype(tmp_path: Path) -> None:
    dem = Dem(np.array([[1.4, -2.6]]), Affine(1, 0, 0, 0, -1, 1), None, None)
    back = read_dem(write_dem(tmp_path / "c.tif", dem, dtype="int16"))
    assert back.array.dtype == np.int16 and back.array.tolist() == [[1, -2]]


# ------------------------------------------------------------------------------------------
# PDS3: a MOLA MEGDR tile written by hand
# ------------------------------------------------------------------------------------------

MEGDR_RADIUS_KM = 3396.0


def _megdr(tmp_path: Path, *, ppd: float = 16.0, max_lat: float = 44.0, west_lon: float = 270.0,
           lines: int = 4, samples: int = 6) -> tuple[Path, np.ndarray]:  # fmt: skip
    """A tiny MEGDR-style topography tile: big-endian int16 with a PDS3 label.

    The keywords and their layout follow the MEGDR labels (e.g. MEGT44N270HB.LBL of
    MGS-M-MOLA-5-MEGDR-L3-V1.0): SIMPLE CYLINDRICAL on the 3396 km sphere, planetocentric,
    east longitudes, CENTER_LONGITUDE 180, and line/sample projection offsets of the pixel
    grid's origin from the projection's (lat 0, lon 180), in pixels.
    """
    values = (np.arange(lines * samples).reshape(lines, samples) * 37 - 4000).astype(">i2")
    values[0, 0] = -32768  # a missing value
    img = tmp_path / "MEGT44N270HB.IMG"
    values.tofile(img)
    scale_km = math.radians(1.0 / ppd) * MEGDR_RADIUS_KM
    label = f"""PDS_VERSION_ID               = "PDS3"
RECORD_TYPE                  = FIXED_LENGTH
RECORD_BYTES                 = {2 * samples}
FILE_RECORDS                 = {lines}
^IMAGE                       = "{img.name}"
DATA_SET_ID                  = "MGS-M-MOLA-5-MEGDR-L3-V1.0"
PRODUCT_ID                   = "{img.name}"
SPACECRAFT_NAME              = "MARS GLOBAL SURVEYOR"
INSTRUMENT_ID                = MOLA
INSTRUMENT_NAME              = "MARS ORBITER LASER ALTIMETER"
TARGET_NAME                  = MARS
PRODUCT_TYPE                 = MEGDR
DESCRIPTION                  = "Gridded topography relative to the areoid (test tile)."

OBJECT                       = IMAGE
  NAME                       = TOPOGRAPHY
  LINES                      = {lines}
  LINE_SAMPLES               = {samples}
  SAMPLE_TYPE                = MSB_INTEGER
  SAMPLE_BITS                = 16
  UNIT                       = METER
  SCALING_FACTOR             = 1
  OFFSET                     = 0
  MISSING_CONSTANT           = -32768
END_OBJECT                   = IMAGE

OBJECT                       = IMAGE_MAP_PROJECTION
  ^DATA_SET_MAP_PROJECTION     = "DSMAP.CAT"
  MAP_PROJECTION_TYPE          = "SIMPLE CYLINDRICAL"
  A_AXIS_RADIUS                = {MEGDR_RADIUS_KM} <KM>
  B_AXIS_RADIUS                = {MEGDR_RADIUS_KM} <KM>
  C_AXIS_RADIUS                = {MEGDR_RADIUS_KM} <KM>
  FIRST_STANDARD_PARALLEL      = "N/A"
  SECOND_STANDARD_PARALLEL     = "N/A"
  POSITIVE_LONGITUDE_DIRECTION = "EAST"
  CENTER_LATITUDE              = 0.0 <DEGREE>
  CENTER_LONGITUDE             = 180.0 <DEGREE>
  REFERENCE_LATITUDE           = "N/A"
  REFERENCE_LONGITUDE          = "N/A"
  LINE_FIRST_PIXEL             = 1
  LINE_LAST_PIXEL              = {lines}
  SAMPLE_FIRST_PIXEL           = 1
  SAMPLE_LAST_PIXEL            = {samples}
  MAP_PROJECTION_ROTATION      = 0.0
  MAP_RESOLUTION               = {ppd} <PIX/DEG>
  MAP_SCALE                    = {scale_km:.10f} <KM/PIXEL>
  MAXIMUM_LATITUDE             = {max_lat} <DEGREE>
  MINIMUM_LATITUDE             = {max_lat - lines / ppd} <DEGREE>
  WESTERNMOST_LONGITUDE        = {west_lon} <DEGREE>
  EASTERNMOST_LONGITUDE        = {west_lon + samples / ppd} <DEGREE>
  LINE_PROJECTION_OFFSET       = {max_lat * ppd - 0.5} <PIXEL>
  SAMPLE_PROJECTION_OFFSET     = {(180.0 - west_lon) * ppd - 0.5} <PIXEL>
  COORDINATE_SYSTEM_TYPE       = "BODY-FIXED ROTATING"
  COORDINATE_SYSTEM_NAME       = "PLANETOCENTRIC"
END_OBJECT                   = IMAGE_MAP_PROJECTION
END
"""
    lbl = tmp_path / "MEGT44N270HB.LBL"
    lbl.write_text(label.replace("\n", "\r\n"), encoding="ascii")
    return lbl, values.astype(np.int16)


def test_pds3_megdr_label_gives_the_georeference_and_values(tmp_path: Path) -> None:
    ppd, max_lat, west_lon = 16.0, 44.0, 270.0
    lbl, values = _megdr(tmp_path, ppd=ppd, max_lat=max_lat, west_lon=west_lon)
    with rasterio.open(lbl) as src:
        assert src.driver == "PDS"
    dem = read_dem(lbl)
    assert np.array_equal(dem.array, values)  # big-endian int16 decoded
    assert dem.nodata == -32768 and not dem.valid_mask()[0, 0] and dem.valid_mask()[0, 1]
    # GDAL maps SIMPLE CYLINDRICAL to an equirectangular CRS in metres on the label's sphere.
    assert dem.crs is not None and dem.crs.is_projected
    scale_m = math.radians(1.0 / ppd) * MEGDR_RADIUS_KM * 1000.0
    assert dem.resolution == pytest.approx((scale_m, scale_m), rel=1e-9)
    # Pixel centres back to planetocentric lon/lat through the file's CRS.
    to_geo = pyproj.Transformer.from_crs(
        pyproj.CRS.from_wkt(dem.crs.to_wkt()),
        pyproj.CRS.from_wkt(dem.crs.to_wkt()).geodetic_crs,
        always_xy=True,
    )
    xs, ys = dem.cell_centers()
    lon, lat = to_geo.transform(*np.meshgrid(xs, ys))
    rows, cols = dem.shape
    want_lon = west_lon + (np.arange(cols) + 0.5) / ppd
    want_lat = max_lat - (np.arange(rows) + 0.5) / ppd
    assert np.allclose(lon % 360.0, want_lon[None, :], atol=1e-9)
    assert np.allclose(lat, want_lat[:, None], atol=1e-9)
    sphere = pyproj.CRS.from_wkt(dem.crs.to_wkt()).ellipsoid
    assert sphere.semi_major_metre == pytest.approx(MEGDR_RADIUS_KM * 1000.0)


# ------------------------------------------------------------------------------------------
# PDS4 through GDAL's PDS4 driver
# ------------------------------------------------------------------------------------------


def test_pds4_written_by_gdal_reads_back(tmp_path: Path) -> None:
    z = np.linspace(-4000.0, 1500.0, 35 * 23, dtype=np.float32).reshape(35, 23)
    z[3, 4] = -32768.0
    transform = Affine(463.0, 0.0, -2.0e5, 0.0, -463.0, 1.3e6)
    crs = CRS.from_wkt(MARS_EQUIRECT_WKT)
    path = tmp_path / "dem.xml"
    with rasterio.open(
        path, "w", driver="PDS4", height=35, width=23, count=1, dtype="float32",
        crs=crs, transform=transform, nodata=-32768.0,
    ) as dst:  # fmt: skip
        dst.write(z, 1)
    assert path.with_suffix(".img").exists()
    dem = read_dem(path)
    with rasterio.open(path) as src:
        assert src.driver == "PDS4"
    assert np.array_equal(dem.array, z)
    assert dem.nodata == -32768.0 and not dem.valid_mask()[3, 4]
    assert dem.transform.almost_equals(transform, precision=1e-6)
    assert "Mars (2015)" in dem.crs.to_wkt() and dem.crs.is_projected
    a = pyproj.CRS.from_wkt(dem.crs.to_wkt()).ellipsoid.semi_major_metre
    assert a == pytest.approx(3396190.0)


# ------------------------------------------------------------------------------------------
# Bad files
# ------------------------------------------------------------------------------------------


def test_bad_files_raise_input_errors_naming_the_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=re.escape("nowhere.tif: no such file")):
        read_dem(tmp_path / "nowhere.tif")
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"this is not a raster at all")
    with pytest.raises(InputError, match=re.escape("junk.tif")):
        read_dem(junk)
    with pytest.raises(InputError, match=re.escape(tmp_path.name)):
        read_dem(tmp_path)  # a folder
    # A label whose image file is missing.
    lbl, _ = _megdr(tmp_path)
    (tmp_path / "MEGT44N270HB.IMG").unlink()
    with pytest.raises(InputError, match=re.escape("MEGT44N270HB.LBL")):
        read_dem(lbl)
    # A raster without georeference.
    bare = tmp_path / "bare.tif"
    with warnings.catch_warnings():  # rasterio warns when writing one, too
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with rasterio.open(bare, "w", driver="GTiff", height=3, width=3, count=1,
                           dtype="int16") as dst:  # fmt: skip
            dst.write(np.zeros((3, 3), np.int16), 1)
    with pytest.raises(InputError, match=re.escape("bare.tif: the raster has no georeference")):
        read_dem(bare)
    # A band that is not there.
    good = write_dem(tmp_path / "good.tif", Dem(np.zeros((2, 2)), Affine(1, 0, 0, 0, -1, 2)))
    with pytest.raises(InputError, match=re.escape("good.tif: band 2 requested, the file has 1")):
        read_dem(good, band=2)
    # A rotated raster: not north-up.
    rot = tmp_path / "rot.tif"
    with rasterio.open(rot, "w", driver="GTiff", height=3, width=3, count=1, dtype="int16",
                       transform=Affine(1.0, 0.2, 0.0, 0.1, -1.0, 3.0)) as dst:  # fmt: skip
        dst.write(np.zeros((3, 3), np.int16), 1)
    with pytest.raises(InputError, match=re.escape("rot.tif: Dem transform must be north-up")):
        read_dem(rot)


def test_dem_type_checks_its_grid() -> None:
    with pytest.raises(InputError):
        Dem(np.zeros(3), Affine(1, 0, 0, 0, -1, 0))
    with pytest.raises(InputError):
        Dem(np.zeros((2, 2)), Affine(1, 0, 0, 0, 1, 0))  # south-up
    dem = Dem(np.zeros((2, 3)), Affine(2, 0, 10, 0, -2, 20))
    assert dem.bounds == (10, 16, 16, 20) and dem.resolution == (2.0, 2.0)
    xs, ys = dem.cell_centers()
    assert xs.tolist() == [11.0, 13.0, 15.0] and ys.tolist() == [19.0, 17.0]


def test_a_window_is_read_with_its_cells_and_nan_beyond_the_raster(tmp_path: Path) -> None:
    z = np.arange(20 * 30, dtype=np.float32).reshape(20, 30)
    z[3, 4] = -9999.0
    path = write_dem(tmp_path / "d.tif", Dem(z, Affine(10, 0, 1000, 0, -10, 5000), None, -9999.0))
    with rasterio.open(path) as src:
        # Cells 2..5 of columns, rows 1..4, plus a strip west of the raster.
        w = read_window(src, (1021.0, 4951.0, 1059.0, 4989.0))
        assert w.shape == (4, 4) and w.transform == Affine(10, 0, 1020, 0, -10, 4990)
        np.testing.assert_array_equal(w.array[0], z[1, 2:6])
        assert math.isnan(w.array[2, 2])  # the no-data cell (row 3, column 4)
        edge = read_window(src, (985.0, 4985.0, 1015.0, 5000.0))
        assert edge.shape == (2, 4) and np.isnan(edge.array[:, :2]).all()
        np.testing.assert_array_equal(edge.array[:, 2:], z[0:2, 0:2])
        with pytest.raises(InputError, match="empty window"):
            read_window(src, (1050.0, 4950.0, 1040.0, 4990.0))
