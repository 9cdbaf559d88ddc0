"""The shell's model library over httpx against the application (no socket): uploads of each
kind, good and broken (the CLI reader's message), the limits on size and type, names from the
client that are only labels, the items listed, fetched, downloaded and deleted, kept across a
restart; and the Python side the flights use (paths, scenario overrides)."""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import rasterio
import yaml
from fastapi import FastAPI
from PIL import Image
from rasterio.crs import CRS
from rasterio.transform import Affine

import ilp.ground.shell.library as library_module
from ilp.camera import CameraModel, read_camera_yaml, write_opencv_yaml, write_ros_camera_info
from ilp.errors import InputError
from ilp.ground.shell import create_app
from ilp.ground.shell.library import Library, scenario_overrides, upload_label
from ilp.mars import MARS_RADIUS_M, FlightFrame, flight_plane_crs
from ilp.orbit import load_antenna, load_orbiter
from ilp.scenario import load_scenario

pytestmark = pytest.mark.anyio

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "src" / "ilp" / "data"
BASE = "http://127.0.0.1:8765"
#: A stored file's name: its kind, 32 hex digits and the stored suffix.
STORED = re.compile(r"(camera|antenna|terrain|orbiter)-[0-9a-f]{32}\.(yaml|tif|img|json|png)")
CAMERA = CameraModel(
    width=640, height=480, fx=600.0, fy=601.0, cx=319.5, cy=239.5,
    distortion=(-0.1, 0.01, 0.001, -0.002, 0.0), name="navcam",
)  # fmt: skip


@pytest.fixture
def runs(tmp_path: Path) -> Path:
    """A runs folder of the test's own: one run, ``a``, with a summary only."""
    runs = tmp_path / "runs"
    (runs / "a").mkdir(parents=True)
    (runs / "a" / "summary.json").write_text(json.dumps({"created_utc": "2026-01-01T00:00:00Z"}))
    return runs


@pytest.fixture
def lib_dir(runs: Path) -> Path:
    return runs / ".shell" / "library"


@pytest.fixture
def app(runs: Path, token: str) -> FastAPI:
    return create_app(runs, token, None)


@pytest.fixture
async def client(app: FastAPI, token: str) -> AsyncIterator[httpx.AsyncClient]:
    """A client of the app with the token."""
    transport = httpx.ASGITransport(app=app)
    headers = {"Authorization": f"Bearer {token}"}
    async with httpx.AsyncClient(transport=transport, base_url=BASE, headers=headers) as c:
        yield c


def _error(response: httpx.Response, status: int) -> str:
    """The response's error message, checked to be a JSON error of that status."""
    assert response.status_code == status, (response.status_code, response.text)
    assert response.headers["content-type"] == "application/json"
    body = response.json()
    assert list(body) == ["error"] and body["error"], body
    assert "Traceback" not in body["error"]
    return str(body["error"])


def _stored(lib_dir: Path) -> list[str]:
    """Every file in the library folder, by name (none when it was never made)."""
    return sorted(p.name for p in lib_dir.iterdir()) if lib_dir.is_dir() else []


async def _upload(
    client: httpx.AsyncClient, kind: str, name: str, content: bytes | AsyncIterator[bytes]
) -> httpx.Response:
    return await client.post(f"/api/library/{kind}", params={"name": name}, content=content)


async def _chunks(*parts: bytes) -> AsyncIterator[bytes]:
    """A body streamed in parts, without a Content-Length."""
    for part in parts:
        yield part


def _cli_message(reader: Any, path: Path, label: str) -> str:
    """What the CLI says of ``path``, a file named ``label``, read by ``reader`` (the path in
    the message is the file's as the user typed it: its name)."""
    with pytest.raises(InputError) as err:
        reader(path)
    return str(err.value).replace(str(path), label)


# ---------------------------------------------------------------------- the files


def _ros(tmp: Path, cam: CameraModel = CAMERA) -> bytes:
    return write_ros_camera_info(tmp / "ros.yaml", cam).read_bytes()


def _opencv(tmp: Path) -> bytes:
    return write_opencv_yaml(tmp / "cv.yaml", CAMERA).read_bytes()


def _broken_ros(tmp: Path) -> Path:
    """A ROS camera_info file whose camera matrix has skew."""
    doc = yaml.safe_load(_ros(tmp))
    doc["camera_matrix"]["data"][1] = 3.0
    path = tmp / "broken-cam.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _hill(rows: int, cols: int, top_m: float = 500.0) -> np.ndarray:
    """Heights: a round hill ``top_m`` high on a floor at -1000 m."""
    r, c = np.mgrid[0:rows, 0:cols]
    d2 = (r - rows / 2) ** 2 + (c - cols / 2) ** 2
    return (top_m * np.exp(-d2 / (0.02 * rows * cols)) - 1000.0).astype(np.float32)


def _geotiff(
    path: Path,
    z: np.ndarray,
    crs: Any = "IAU_2015:49900",
    transform: Any = None,
    nodata: float | None = None,
) -> Path:
    """A GeoTIFF of ``z`` (one band, or several for a 3-D array)."""
    bands = z if z.ndim == 3 else z[None]
    if transform is None:
        transform = Affine(0.01, 0.0, 137.0, 0.0, -0.01, -4.0)  # Gale crater's neighbourhood
    with rasterio.open(
        path, "w", driver="GTiff", width=bands.shape[2], height=bands.shape[1],
        count=bands.shape[0], dtype=bands.dtype.name, crs=crs, transform=transform,
        nodata=nodata,
    ) as dst:  # fmt: skip
        dst.write(bands)
    return path


def _pds3(path: Path, pointer: str | None = None) -> Path:
    """A PDS3 image with an attached label: 40 × 60 int16 heights in simple cylindrical
    projection on the Mars sphere (0.5927 km cells), its data right after the label."""
    lines, samples, label_records = 40, 60, 8
    record = samples * 2
    z = (np.arange(lines * samples).reshape(lines, samples) % 500 - 250).astype("<i2")
    label = (
        "PDS_VERSION_ID = PDS3\nRECORD_TYPE = FIXED_LENGTH\n"
        f"RECORD_BYTES = {record}\nFILE_RECORDS = {lines + label_records}\n"
        f"LABEL_RECORDS = {label_records}\n^IMAGE = {pointer or label_records + 1}\n"
        f"OBJECT = IMAGE\n  LINES = {lines}\n  LINE_SAMPLES = {samples}\n"
        "  SAMPLE_TYPE = LSB_INTEGER\n  SAMPLE_BITS = 16\n  BANDS = 1\n"
        "  MISSING_CONSTANT = -32768\nEND_OBJECT = IMAGE\n"
        'OBJECT = IMAGE_MAP_PROJECTION\n  MAP_PROJECTION_TYPE = "SIMPLE CYLINDRICAL"\n'
        "  A_AXIS_RADIUS = 3396.19 <KM>\n  B_AXIS_RADIUS = 3396.19 <KM>\n"
        '  C_AXIS_RADIUS = 3396.19 <KM>\n  COORDINATE_SYSTEM_NAME = "PLANETOCENTRIC"\n'
        '  POSITIVE_LONGITUDE_DIRECTION = "EAST"\n  CENTER_LATITUDE = 0.0 <DEG>\n'
        "  CENTER_LONGITUDE = 0.0 <DEG>\n  MAP_RESOLUTION = 100.0 <PIX/DEG>\n"
        "  MAP_SCALE = 0.5927 <KM/PIXEL>\n  LINE_PROJECTION_OFFSET = -450.0 <PIXEL>\n"
        "  SAMPLE_PROJECTION_OFFSET = -13700.0 <PIXEL>\nEND_OBJECT = IMAGE_MAP_PROJECTION\nEND\n"
    ).encode("ascii")
    path.write_bytes(label.ljust(label_records * record, b" ") + z.tobytes())
    return path


# ---------------------------------------------------------------------- cameras


async def test_a_ros_camera_is_kept_under_a_generated_name(
    client: httpx.AsyncClient, lib_dir: Path, tmp_path: Path
) -> None:
    data = _ros(tmp_path)
    r = await _upload(client, "camera", "navcam.yaml", data)
    assert r.status_code == 201, r.text
    item = r.json()
    assert re.fullmatch(r"camera-[0-9a-f]{32}", item["id"])
    assert item["kind"] == "camera" and item["label"] == "navcam.yaml"
    assert item["file_name"] == f"{item['id']}.yaml"
    assert item["size_bytes"] == len(data)
    assert item["sha256"] == hashlib.sha256(data).hexdigest()
    s = item["summary"]
    assert (s["width"], s["height"], s["fx"], s["fy"], s["cx"], s["cy"]) == (
        640, 480, 600.0, 601.0, 319.5, 239.5,
    )  # fmt: skip
    assert s["distortion"] == [-0.1, 0.01, 0.001, -0.002, 0.0]
    assert s["distortion_model"] == "plumb_bob" and s["format"] == "ros_camera_info"
    assert s["name"] == "navcam"
    assert s["fov_deg"] == pytest.approx(list(CAMERA.fov_deg))
    assert _stored(lib_dir) == sorted([item["file_name"], f"{item['id']}.json"])
    assert (lib_dir / item["file_name"]).read_bytes() == data


async def test_an_opencv_camera_is_read_as_opencv(
    client: httpx.AsyncClient, tmp_path: Path
) -> None:
    r = await _upload(client, "camera", "cv.yml", _opencv(tmp_path))
    assert r.status_code == 201, r.text
    s = r.json()["summary"]
    assert s["format"] == "opencv" and s["fx"] == 600.0 and s["width"] == 640
    assert r.json()["file_name"].endswith(".yaml")  # .yml is stored as .yaml


async def test_a_broken_camera_is_the_cli_s_message_and_nothing_stored(
    client: httpx.AsyncClient, lib_dir: Path, tmp_path: Path
) -> None:
    broken = _broken_ros(tmp_path)
    r = await _upload(client, "camera", "broken-cam.yaml", broken.read_bytes())
    message = _error(r, 400)
    assert message == _cli_message(read_camera_yaml, broken, "broken-cam.yaml")
    assert message.startswith("broken-cam.yaml: field 'camera_matrix' must be")
    assert str(lib_dir) not in message and ".part" not in message
    assert _stored(lib_dir) == []


async def test_a_camera_without_its_name_is_named_after_the_label(
    client: httpx.AsyncClient, tmp_path: Path
) -> None:
    doc = yaml.safe_load(_ros(tmp_path))
    del doc["camera_name"]
    r = await _upload(client, "camera", "gondola-cam.yaml", yaml.safe_dump(doc).encode())
    assert r.status_code == 201, r.text
    assert r.json()["summary"]["name"] == "gondola-cam"


# ---------------------------------------------------------------------- antennas and orbiters


async def test_the_shipped_antenna_and_orbiter_files_are_taken(client: httpx.AsyncClient) -> None:
    antenna_file = DATA / "antennas" / "balloon-uhf-helix.yaml"
    r = await _upload(client, "antenna", "helix.yaml", antenna_file.read_bytes())
    assert r.status_code == 201, r.text
    pattern = load_antenna(antenna_file)
    s = r.json()["summary"]
    assert s["name"] == pattern.name
    assert s["peak_gain_dbi"] == max(pattern.gain_dbi) == 3.0
    assert s["points"] == len(pattern.gain_dbi)

    orbiter_file = DATA / "orbiters" / "mro.yaml"
    r = await _upload(client, "orbiter", "mro.yaml", orbiter_file.read_bytes())
    assert r.status_code == 201, r.text
    mro = load_orbiter(orbiter_file)
    s = r.json()["summary"]
    assert s["name"] == "MRO" and s["epoch_utc"] == "2026-12-01T00:00:00Z"
    assert s["elements"] == {
        "semi_major_axis_km": mro.semi_major_axis_km,
        "eccentricity": mro.eccentricity,
        "inclination_deg": mro.inclination_deg,
        "raan_deg": mro.raan_deg,
        "arg_periapsis_deg": mro.arg_periapsis_deg,
        "mean_anomaly_deg": mro.mean_anomaly_deg,
    }
    assert s["period_min"] == pytest.approx(mro.period_s / 60)
    # 255 x 320 km (the file's comment).
    assert s["periapsis_altitude_km"] == pytest.approx(255.0, abs=0.5)
    assert s["apoapsis_altitude_km"] == pytest.approx(320.0, abs=0.5)


async def test_broken_antenna_and_orbiter_files_are_the_cli_s_messages(
    client: httpx.AsyncClient, lib_dir: Path, tmp_path: Path
) -> None:
    antenna = yaml.safe_load((DATA / "antennas" / "balloon-uhf-helix.yaml").read_text())
    antenna["gain_dbi"] = antenna["gain_dbi"][:-1]
    bad_antenna = tmp_path / "short.yaml"
    bad_antenna.write_text(yaml.safe_dump(antenna))
    message = _error(await _upload(client, "antenna", "short.yaml", bad_antenna.read_bytes()), 400)
    assert message == _cli_message(load_antenna, bad_antenna, "short.yaml")
    assert "gain_dbi has 10 values but off_boresight_deg has 11" in message

    orbiter = yaml.safe_load((DATA / "orbiters" / "mro.yaml").read_text())
    orbiter["semi_major_axis_km"] = 3000.0  # an altitude mistaken for a radius: inside Mars
    bad_orbiter = tmp_path / "low.yaml"
    bad_orbiter.write_text(yaml.safe_dump(orbiter))
    message = _error(await _upload(client, "orbiter", "low.yaml", bad_orbiter.read_bytes()), 400)
    assert message == _cli_message(load_orbiter, bad_orbiter, "low.yaml")
    assert message.startswith("low.yaml: ") and "inside Mars" in message

    not_yaml = b"name: [unclosed\n"
    message = _error(await _upload(client, "orbiter", "x.yaml", not_yaml), 400)
    assert message.startswith("x.yaml: not valid YAML")
    assert _stored(lib_dir) == []


# ---------------------------------------------------------------------- terrain


async def test_a_geographic_geotiff_says_where_it_lies_with_a_hillshade(
    client: httpx.AsyncClient, lib_dir: Path, tmp_path: Path
) -> None:
    z = _hill(48, 64, top_m=5000.0)  # a Gale-sized mound: its flanks 10 to 20 deg steep
    path = _geotiff(tmp_path / "gale.tif", z)
    r = await _upload(client, "terrain", "gale.tif", path.read_bytes())
    assert r.status_code == 201, r.text
    item = r.json()
    s = item["summary"]
    assert s["format"] == "GeoTIFF" and s["crs_geographic"] is True
    assert s["crs_name"] == "Mars (2015) - Sphere / Ocentric"
    assert (s["width"], s["height"]) == (64, 48)
    assert s["resolution"] == [0.01, 0.01] and s["resolution_unit"] == "deg"
    b = s["bounds_lat_lon_deg"]
    assert b["lat_min"] == pytest.approx(-4.48) and b["lat_max"] == pytest.approx(-4.0)
    assert b["lon_min"] == pytest.approx(137.0) and b["lon_max"] == pytest.approx(137.64)
    assert s["centre_lat_lon_deg"] == pytest.approx([-4.24, 137.32])
    assert s["height_range_m"] == [float(z.min()), float(z.max())]
    # 0.01 deg north-south is 0.01 rad/deg of the sphere's radius; east-west shrinks by cos.
    ns = np.radians(0.01) * MARS_RADIUS_M
    assert s["resolution_m"] == pytest.approx([ns * np.cos(np.radians(-4.24)), ns])
    assert item["has_preview"] is True
    assert _stored(lib_dir) == sorted(f"{item['id']}{e}" for e in (".tif", ".json", ".png"))

    png = await client.get(f"/api/library/{item['id']}/preview.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    image = Image.open(io.BytesIO(png.content))
    assert image.size == (64, 48) and image.mode == "LA"
    grey = np.asarray(image)[:, :, 0].astype(float)
    # Lit from the north-west: the hill's north-west flank is brighter than its south-east.
    assert grey[17, 25] > grey[24, 32] + 40  # the top, as lit as the floor
    assert grey[24, 32] > grey[31, 39] + 40
    assert abs(float(grey[24, 32]) - float(grey[2, 2])) < 10
    # Stretched: the levels span (nearly) black to white.
    assert grey.min() < 10 and grey.max() > 245


async def test_a_large_terrain_s_preview_is_at_most_512_a_side(
    client: httpx.AsyncClient, tmp_path: Path
) -> None:
    path = _geotiff(tmp_path / "big.tif", _hill(700, 1100))
    r = await _upload(client, "terrain", "big.tiff", path.read_bytes())
    assert r.status_code == 201, r.text
    png = await client.get(f"/api/library/{r.json()['id']}/preview.png")
    assert Image.open(io.BytesIO(png.content)).size == (512, 326)


async def test_a_projected_geotiff_with_nodata_is_placed_by_its_projection(
    client: httpx.AsyncClient, tmp_path: Path
) -> None:
    lat0, lon0 = 18.4, 77.5  # Jezero
    crs = CRS.from_wkt(flight_plane_crs(lat0, lon0).to_wkt())
    z = (_hill(50, 80) * 1).astype(np.int16)
    z[:5, :5] = -32768
    transform = Affine(20.0, 0.0, -800.0, 0.0, -20.0, 500.0)
    path = _geotiff(tmp_path / "jezero.tif", z, crs=crs, transform=transform, nodata=-32768)
    r = await _upload(client, "terrain", "jezero.tif", path.read_bytes())
    assert r.status_code == 201, r.text
    s = r.json()["summary"]
    assert s["crs_geographic"] is False and s["resolution_m"] == [20.0, 20.0]
    valid = z[z != -32768]
    assert s["height_range_m"] == [float(valid.min()), float(valid.max())]
    assert s["nodata"] == -32768.0 and s["valid_fraction"] == pytest.approx(1 - 25 / 4000)
    frame = FlightFrame(lat0, lon0)
    xs, ys = np.meshgrid(np.linspace(-800, 800, 21), np.linspace(-500, 500, 21))
    lat, lon = frame.geographic_from_plane(xs, ys)
    b = s["bounds_lat_lon_deg"]
    assert [b["lat_min"], b["lat_max"]] == pytest.approx([lat.min(), lat.max()], abs=1e-9)
    assert [b["lon_min"], b["lon_max"]] == pytest.approx([lon.min(), lon.max()], abs=1e-9)
    assert s["centre_lat_lon_deg"] == pytest.approx([lat0, lon0], abs=1e-9)


async def test_a_pds3_image_with_its_label_attached_is_taken(
    client: httpx.AsyncClient, tmp_path: Path
) -> None:
    path = _pds3(tmp_path / "gale.img")
    r = await _upload(client, "terrain", "GALE.IMG", path.read_bytes())
    assert r.status_code == 201, r.text
    item = r.json()
    assert item["file_name"] == f"{item['id']}.img"
    s = item["summary"]
    assert s["format"] == "PDS3" and (s["width"], s["height"]) == (60, 40)
    assert s["height_range_m"] == [-250.0, 249.0] and s["nodata"] == -32768.0
    assert s["resolution_m"] == pytest.approx([592.7, 592.7])
    # Simple cylindrical on the sphere: degrees are x and y over the radius in radians.
    with rasterio.open(path) as src:
        x0, y0, x1, y1 = src.bounds
    deg = np.radians(1.0) * 3396190.0
    b = s["bounds_lat_lon_deg"]
    assert [b["lon_min"], b["lon_max"]] == pytest.approx([x0 / deg, x1 / deg])
    assert [b["lat_min"], b["lat_max"]] == pytest.approx([y0 / deg, y1 / deg])


async def test_a_pds3_label_pointing_at_another_file_is_refused(
    client: httpx.AsyncClient, lib_dir: Path, tmp_path: Path
) -> None:
    path = _pds3(tmp_path / "p.img", pointer='("../../../etc/passwd.img", 1)')
    message = _error(await _upload(client, "terrain", "p.img", path.read_bytes()), 400)
    assert message.startswith("p.img: its label's pointer ^IMAGE = ") and "another file" in message
    assert _stored(lib_dir) == []


@pytest.mark.parametrize(
    ("case", "expected"),
    [
        ("earth", "p.tif: its CRS is not a Mars one: 'EPSG:4326' is on the ellipsoid 'WGS 84'"),
        ("no-crs", "p.tif: the raster has no CRS, so where it lies on Mars is unknown"),
        ("bands", "p.tif: a terrain must hold one band of heights, the file has 2"),
        ("empty", "p.tif: the raster holds no valid height (every cell is no-data)"),
        ("south-up", "p.tif: Dem transform must have positive x and negative y pixel sizes"),
    ],
)
async def test_a_bad_terrain_is_refused_naming_what_is_wrong(
    client: httpx.AsyncClient, lib_dir: Path, tmp_path: Path, case: str, expected: str
) -> None:
    z = _hill(20, 30)
    path = tmp_path / "p.tif"
    if case == "earth":
        _geotiff(path, z, crs="EPSG:4326")
    elif case == "no-crs":
        _geotiff(path, z, crs=None)
    elif case == "bands":
        _geotiff(path, np.stack([z, z]))
    elif case == "empty":
        _geotiff(path, np.full_like(z, -9999.0), nodata=-9999.0)
    else:
        _geotiff(path, z, transform=Affine(0.01, 0, 137.0, 0, 0.01, -4.0))
    message = _error(await _upload(client, "terrain", "p.tif", path.read_bytes()), 400)
    assert message.startswith(expected), message
    assert _stored(lib_dir) == []


@pytest.mark.parametrize(
    ("name", "content", "expected"),
    [
        ("dem.lbl", b"PDS_VERSION_ID = PDS3\n", "a PDS3 detached label points at a data file"),
        ("dem.xml", b"<Product_Observational/>", "a PDS4 product is an .xml label"),
        ("dem.cub", b"Object = IsisCube\n", "an ISIS3 cube's label may point at other files"),
        ("dem.tif", b"%YAML 1.2\nnot: a tiff\n", "not a TIFF file (no TIFF header)"),
        ("dem.img", b"II*\x00" + bytes(60), "not a PDS3 image with an attached label"),
        ("dem.png", b"\x89PNG\r\n\x1a\n", "a terrain file must end in .tif, .tiff, .img"),
    ],
)
async def test_terrain_of_a_type_the_library_does_not_take_is_415(
    client: httpx.AsyncClient, lib_dir: Path, name: str, content: bytes, expected: str
) -> None:
    message = _error(await _upload(client, "terrain", name, content), 415)
    assert expected in message
    if name.endswith((".lbl", ".xml", ".cub", ".tif", ".img")):
        assert "one upload is one file" in message
    assert _stored(lib_dir) == []


# ---------------------------------------------------------------------- limits and names


@pytest.mark.parametrize("declared", [True, False])
async def test_an_oversized_upload_is_413_and_nothing_stored(
    client: httpx.AsyncClient, lib_dir: Path, tmp_path: Path, declared: bool
) -> None:
    good = _ros(tmp_path)
    body = good + b"#" * (64 * 1024 + 1 - len(good))  # still a good camera file, 1 byte over
    if declared:  # said by its Content-Length: refused before the body is read
        r = await _upload(client, "camera", "cam.yaml", body)
    else:  # streamed without a length: refused as the body passes the limit
        r = await _upload(client, "camera", "cam.yaml", _chunks(body[:40000], body[40000:]))
        assert "content-length" not in r.request.headers
    assert _error(r, 413) == "a camera upload may be at most 64 KiB (65536 bytes)"
    assert _stored(lib_dir) == []
    # At the limit it is taken.
    r = await _upload(client, "camera", "cam.yaml", body[:-1])
    assert r.status_code == 201, r.text


async def test_an_oversized_terrain_is_413(
    client: httpx.AsyncClient, lib_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = _geotiff(tmp_path / "t.tif", _hill(40, 40)).read_bytes()
    monkeypatch.setitem(library_module.MAX_BYTES, "terrain", len(data) - 1)
    _error(await _upload(client, "terrain", "t.tif", data), 413)
    _error(await _upload(client, "terrain", "t.tif", _chunks(data[:100], data[100:])), 413)
    assert _stored(lib_dir) == []


@pytest.mark.parametrize(
    "name",
    [
        "../../evil.yaml",
        "..\\..\\evil.yaml",
        "a/b/../../../evil.yaml",
        "/etc/cron.d/evil.yaml",
        "C:\\Windows\\evil.yaml",
        "evil\x00.yaml",
    ],
)
async def test_a_name_with_a_path_is_a_label_only(
    client: httpx.AsyncClient, lib_dir: Path, tmp_path: Path, name: str
) -> None:
    r = await _upload(client, "camera", name, _ros(tmp_path))
    assert r.status_code == 201, r.text
    item = r.json()
    assert item["label"] == "evil.yaml"
    assert re.fullmatch(r"camera-[0-9a-f]{32}\.yaml", item["file_name"])
    assert all(STORED.fullmatch(n) for n in _stored(lib_dir)), _stored(lib_dir)
    # Nothing named after the client anywhere under the test's folder.
    assert [p for p in tmp_path.rglob("*evil*")] == []
    assert not Path("/etc/cron.d/evil.yaml").exists()


def test_a_label_is_the_last_part_of_a_name_cleaned_and_short() -> None:
    assert upload_label("../../x.yaml") == "x.yaml"
    assert upload_label("a\\b\\c.yml") == "c.yml"
    assert upload_label("C:\\x") == "x"
    assert upload_label("n\x00u\x07l.yaml") == "nul.yaml"
    long = upload_label("a" * 300 + ".yaml")
    assert len(long) == 120 and long.endswith("….yaml")
    assert upload_label("dir/") == ""


@pytest.mark.parametrize(
    ("kind", "name", "content", "status", "expected"),
    [
        ("camera", "cam.txt", b"x: 1\n", 415, "'cam.txt': a camera file must end in .yaml, .yml"),
        ("camera", "cam", b"x: 1\n", 415, "'cam': a camera file must end in .yaml, .yml"),
        ("antenna", "a.txt", b"x: 1\n", 415, "'a.txt': an antenna file must end in .yaml"),
        ("camera", "C:\\x", b"x: 1\n", 415, "it has no suffix"),
        ("orbiter", "o.yaml", b"name: \xff\xfe\n", 415, "o.yaml: not UTF-8 text (byte 6"),
        ("antenna", "a.yaml", b"name: a\x00\n", 415, "a.yaml: not a text file"),
        ("camera", "cam.yaml", b"", 400, "cam.yaml: the upload is empty"),
        ("model", "m.yaml", b"x: 1\n", 400, "unknown kind 'model' (the library holds: camera"),
        ("camera", "", b"x: 1\n", 400, "name: the upload's file name is needed"),
        ("camera", "dir/", b"x: 1\n", 400, "name: the upload's file name is needed"),
    ],
)
async def test_a_wrong_type_or_name_is_a_4xx_naming_it(
    client: httpx.AsyncClient,
    lib_dir: Path,
    kind: str,
    name: str,
    content: bytes,
    status: int,
    expected: str,
) -> None:
    message = _error(await _upload(client, kind, name, content), status)
    assert expected in message, message
    assert _stored(lib_dir) == []


async def test_upload_parameters_are_strict(client: httpx.AsyncClient) -> None:
    r = await client.post("/api/library/camera", content=b"x: 1\n")
    assert "name: the upload's file name is needed" in _error(r, 400)
    r = await client.post("/api/library/camera?name=a.yaml&path=/tmp", content=b"x")
    assert "unknown parameter 'path'" in _error(r, 400)
    r = await client.post("/api/library/camera?name=a.yaml&name=b.yaml", content=b"x")
    assert _error(r, 400) == "name: given more than once"
    r = await client.post(
        "/api/library/camera?name=a.yaml", content=b"x", headers={"Content-Length": "-1"}
    )
    assert _error(r, 400) == "Content-Length must be a number, got '-1'"
    # A length over the limit is refused before a byte of the body is read.
    r = await client.post(
        "/api/library/camera?name=a.yaml", content=b"x", headers={"Content-Length": "99999999"}
    )
    assert _error(r, 413) == "a camera upload may be at most 64 KiB (65536 bytes)"


# ---------------------------------------------------------------------- the items


async def test_items_are_listed_fetched_downloaded_and_deleted(
    client: httpx.AsyncClient, lib_dir: Path, tmp_path: Path
) -> None:
    cam = (await _upload(client, "camera", "navcam.yaml", _ros(tmp_path))).json()
    orbiter_bytes = (DATA / "orbiters" / "tgo.yaml").read_bytes()
    orb = (await _upload(client, "orbiter", "tgo.yaml", orbiter_bytes)).json()

    listed = (await client.get("/api/library")).json()["items"]
    assert [i["id"] for i in listed] == [orb["id"], cam["id"]]  # newest first
    assert listed[1] == cam
    only = (await client.get("/api/library", params={"kind": "orbiter"})).json()["items"]
    assert [i["id"] for i in only] == [orb["id"]]
    assert "unknown kind 'dem'" in _error(await client.get("/api/library?kind=dem"), 400)

    assert (await client.get(f"/api/library/{cam['id']}")).json() == cam
    download = await client.get(f"/api/library/{orb['id']}/file")
    assert download.status_code == 200 and download.content == orbiter_bytes
    assert orb["file_name"] in download.headers["content-disposition"]
    assert "tgo" not in download.headers["content-disposition"]
    assert "has no preview" in _error(
        await client.get(f"/api/library/{cam['id']}/preview.png"), 404
    )

    r = await client.delete(f"/api/library/{cam['id']}")
    assert r.status_code == 200 and r.json()["deleted"]["id"] == cam["id"]
    assert [i["id"] for i in (await client.get("/api/library")).json()["items"]] == [orb["id"]]
    assert _stored(lib_dir) == sorted([orb["file_name"], f"{orb['id']}.json"])
    _error(await client.delete(f"/api/library/{cam['id']}"), 404)


@pytest.mark.parametrize(
    "item_id",
    [
        "camera-00000000000000000000000000000000",
        "..%2F..%2Fa%2Fsummary",
        "..",
        "%2e%2e",
        ".shell",
        "camera-00000000000000000000000000000000.yaml",
    ],
)
async def test_an_unknown_id_is_404(
    client: httpx.AsyncClient, tmp_path: Path, item_id: str
) -> None:
    await _upload(client, "camera", "c.yaml", _ros(tmp_path))
    for path in ("", "/file", "/preview.png"):
        r = await client.get(f"/api/library/{item_id}{path}")
        assert r.status_code == 404, (item_id, path, r.text)
        assert "error" in r.json()
    r = await client.delete(f"/api/library/{item_id}")
    assert r.status_code in (404, 405), r.text
    assert len((await client.get("/api/library")).json()["items"]) == 1


async def test_the_library_is_kept_across_a_restart_and_is_no_run(
    runs: Path, token: str, tmp_path: Path
) -> None:
    headers = {"Authorization": f"Bearer {token}"}
    first = httpx.ASGITransport(app=create_app(runs, token, None))
    async with httpx.AsyncClient(transport=first, base_url=BASE, headers=headers) as c:
        item = (await _upload(c, "camera", "navcam.yaml", _ros(tmp_path))).json()
    second = httpx.ASGITransport(app=create_app(runs, token, None))
    async with httpx.AsyncClient(transport=second, base_url=BASE, headers=headers) as c:
        assert (await c.get("/api/library")).json()["items"] == [item]
        # The library's folder (runs/.shell) is not a run.
        assert [r["id"] for r in (await c.get("/api/runs")).json()["runs"]] == ["a"]
        _error(await c.get("/api/runs/.shell"), 404)


async def test_a_damaged_sidecar_hides_its_item_and_breaks_nothing(
    client: httpx.AsyncClient, lib_dir: Path, tmp_path: Path
) -> None:
    a = (await _upload(client, "camera", "a.yaml", _ros(tmp_path))).json()
    b = (await _upload(client, "camera", "b.yaml", _ros(tmp_path))).json()
    (lib_dir / f"{a['id']}.json").write_text("{not json")
    (lib_dir / b["file_name"]).unlink()
    (lib_dir / "camera-zz.json").write_text("{}")
    assert (await client.get("/api/library")).json()["items"] == []


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/api/library"),
        ("POST", "/api/library/camera?name=c.yaml"),
        ("GET", "/api/library/camera-00000000000000000000000000000000"),
        ("GET", "/api/library/camera-00000000000000000000000000000000/file"),
        ("GET", "/api/library/terrain-00000000000000000000000000000000/preview.png"),
        ("DELETE", "/api/library/camera-00000000000000000000000000000000"),
    ],
)
async def test_no_token_is_401(app: FastAPI, lib_dir: Path, method: str, path: str) -> None:
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url=BASE) as c:
        r = await c.request(method, path, content=b"name: x\n" if method == "POST" else None)
    assert "access token" in _error(r, 401)
    assert _stored(lib_dir) == []


# ---------------------------------------------------------------------- for the flights


def test_paths_texts_and_scenario_overrides_fly(tmp_path: Path) -> None:
    lib = Library(tmp_path / "lib")
    cam = lib.add("camera", _ros(tmp_path), "navcam.yaml")
    dem = lib.add("terrain", _geotiff(tmp_path / "g.tif", _hill(30, 30)).read_bytes(), "g.tif")
    orb = lib.add("orbiter", (DATA / "orbiters" / "odyssey.yaml").read_bytes(), "ody.yaml")
    ant = lib.add("antenna", (DATA / "antennas" / "electra-uhf-helix.yaml").read_bytes(), "e.yml")

    assert lib.path_of(cam.id, "camera") == cam.path == tmp_path / "lib" / cam.file_name
    assert read_camera_yaml(lib.path_of(cam.id, "camera")) == CAMERA
    assert lib.text_of(cam.id) == _ros(tmp_path).decode()
    assert [i.id for i in lib.items("terrain")] == [dem.id]
    with pytest.raises(InputError, match="is a camera, not a terrain"):
        lib.path_of(cam.id, "terrain")
    with pytest.raises(InputError, match="is a terrain, not a text file"):
        lib.text_of(dem.id)

    overrides = [
        *scenario_overrides(cam),
        *scenario_overrides(dem),
        *scenario_overrides(dem, "mola"),
        *scenario_overrides(orb),
        *scenario_overrides(ant, "orbiter"),
    ]
    scenario = load_scenario(ROOT / "scenarios" / "mars-default.yaml", overrides)
    assert scenario.camera.calibration_file == cam.path
    assert scenario.terrain.source == "file" and scenario.terrain.path == dem.path
    assert scenario.reference.mola.source == "file" and scenario.reference.mola.path == dem.path
    assert scenario.comms.orbiters == [str(orb.path)]
    assert load_orbiter(scenario.comms.orbiters[0]).name == "ODY"
    assert scenario.comms.link.orbiter_antenna == str(ant.path)
    assert scenario.comms.link.patterns()[1].name == "electra-uhf-helix"
    with pytest.raises(InputError, match="takes the roles 'site', 'orbiter', got 'mola'"):
        scenario_overrides(ant, "mola")

    lib.delete(cam.id)
    assert {i.id for i in lib.items()} == {dem.id, orb.id, ant.id}


def test_a_path_with_odd_characters_is_quoted_for_the_scenario(tmp_path: Path) -> None:
    lib = Library(tmp_path / "a folder: with #odd, 'chars'")
    cam = lib.add("camera", _ros(tmp_path), "c.yaml")
    scenario = load_scenario(ROOT / "scenarios" / "mars-default.yaml", scenario_overrides(cam))
    assert scenario.camera.calibration_file == cam.path


def test_a_crashed_upload_s_temporary_file_is_removed_later(tmp_path: Path) -> None:
    lib = Library(tmp_path / "lib")
    part = lib.new_part()
    part.write_bytes(b"half an upload")
    fresh = lib.new_part()
    fresh.write_bytes(b"under way")
    os.utime(part, (0, 0))
    Library(tmp_path / "lib")
    assert not part.exists() and fresh.exists()
