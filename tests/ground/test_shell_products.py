"""The shell's product routes over httpx against the application, on the shell tests' real
4-frame flight: the map layers and their tiles against the run's GeoTIFFs read here with
rasterio, the feature classes against ilp.morphometry run here, the ground's received products
against its folder and the record, the previews against OpenJPEG's own decode, the latency
against the record's messages, and the errors."""

from __future__ import annotations

import hashlib
import io
import json
import math
import shutil
import struct
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import rasterio
from PIL import Image

from ilp import codec, morphometry
from ilp.dem import Dem
from ilp.ground.shell import create_app
from ilp.ground.shell.products import DEM_RAMP, dem_rgba, feature_block
from ilp.messages import FrameAcquired, ProductReceived
from ilp.record import read_record

pytestmark = pytest.mark.anyio

BASE = "http://127.0.0.1:8765"
EOC = b"\xff\xd9"


def _error(response: httpx.Response, status: int) -> str:
    assert response.status_code == status, (response.status_code, response.text)
    assert response.headers["content-type"] == "application/json"
    body = response.json()
    assert list(body) == ["error"] and body["error"], body
    assert "Traceback" not in body["error"]
    return str(body["error"])


def _raster(path: Path) -> tuple[np.ndarray[Any, Any], Any]:
    with rasterio.open(path) as src:
        return src.read(1).astype(np.float64), src.transform


def _npy(response: httpx.Response) -> np.ndarray[Any, Any]:
    assert response.status_code == 200, response.text
    return np.load(io.BytesIO(response.content), allow_pickle=False)


def _png(response: httpx.Response) -> np.ndarray[Any, Any]:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    return np.asarray(Image.open(io.BytesIO(response.content)))


def _centres(z: int, x: int, y: int) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """Leaflet's simple CRS with y up: tile pixel (i, j)'s centre in flight-plane metres."""
    m = 2.0**-z
    k = np.arange(256) + 0.5
    return (256 * x + k) * m, -(256 * y + k) * m


def _tile_of(x_m: float, y_m: float, z: int) -> tuple[int, int]:
    return math.floor(x_m * 2.0**z / 256), math.floor(-y_m * 2.0**z / 256)


def _block_means(z: np.ndarray[Any, Any], k: int) -> np.ndarray[Any, Any]:
    rows, cols = -(-z.shape[0] // k) * k, -(-z.shape[1] // k) * k
    padded = np.full((rows, cols), np.nan)
    padded[: z.shape[0], : z.shape[1]] = z
    blocks = (
        padded.reshape(rows // k, k, cols // k, k)
        .transpose(0, 2, 1, 3)
        .reshape(rows // k, cols // k, k * k)
    )
    with np.errstate(all="ignore"):
        valid = np.isfinite(blocks)
        total = np.where(valid, blocks, 0.0).sum(axis=2)
        count = valid.sum(axis=2)
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _sampled(grid: np.ndarray[Any, Any], transform: Any, cell: float, z: int, x: int, y: int,
             fill: Any) -> np.ndarray[Any, Any]:  # fmt: skip
    xs, ys = _centres(z, x, y)
    cols = np.floor((xs - transform.c) / cell).astype(int)
    rows = np.floor((transform.f - ys) / cell).astype(int)
    out = np.full((256, 256), fill, dtype=grid.dtype)
    for i, r in enumerate(rows):
        for j, c in enumerate(cols):
            if 0 <= r < grid.shape[0] and 0 <= c < grid.shape[1]:
                out[i, j] = grid[r, c]
    return out


# ---------------------------------------------------------------------- the layers


async def test_layers_list_the_run_rasters(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    r = await client.get("/api/runs/a/layers", headers=auth)
    assert r.status_code == 200
    body = r.json()
    assert [layer["name"] for layer in body["layers"]] == ["dem", "ortho", "features"]
    assert body["missing"] == []
    summary = json.loads((runs_dir / "a" / "summary.json").read_text())
    for layer in body["layers"]:
        with rasterio.open(runs_dir / "a" / layer["file"]) as src:
            z = src.read(1).astype(np.float64)
            assert layer["bounds_m"] == pytest.approx(list(src.bounds), abs=1e-6)
            assert layer["shape"] == [src.height, src.width]
            cell = src.transform.a
        if layer["name"] == "dem":
            assert layer["range"] == pytest.approx([np.nanmin(z), np.nanmax(z)])
            assert layer["ramp"][0][0] == 0.0 and layer["ramp"][-1][0] == 1.0
            assert layer["cell_m"] == pytest.approx(cell)
        elif layer["name"] == "ortho":
            assert layer["value_range"] == pytest.approx([np.nanmin(z), np.nanmax(z)])
            lo, hi = layer["range"]
            assert np.nanmin(z) <= lo < hi <= np.nanmax(z)
        else:
            camera = summary["camera"]
            side = camera["gsd_m"]["mean"] * max(camera["width"], camera["height"])
            block = max(1, math.ceil(math.sqrt(2) * side / cell / 256))
            assert layer["block_cells"] == block
            assert layer["cell_m"] == pytest.approx(cell * block)
            assert {c["name"]: c["colour"] for c in layer["classes"]} == {
                "planar": "#ffff00",
                "pit": "#000000",
                "channel": "#0000ff",
                "pass": "#00ff00",
                "ridge": "#ff00ff",
                "peak": "#ff0000",
            }


async def test_dem_tile_values_are_the_cells_under_each_pixel(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    dem, t = _raster(runs_dir / "a" / "dem.tif")
    cell = t.a
    rows, cols = np.nonzero(np.isfinite(dem))
    # A point of the mosaic that holds a height, and tiles of it at three levels: the cells
    # themselves (a tile pixel narrower than a cell), 2 x 2 blocks (read from the file) and
    # 8 x 8 blocks (from the pyramid kept in memory).
    r0, c0 = int(np.median(rows)), int(np.median(cols))
    x_m, y_m = t.c + (c0 + 0.5) * cell, t.f - (r0 + 0.5) * cell
    for z, k in ((-3, 1), (-6, 2), (-8, 8)):
        assert 2.0**-z / cell < 2 if k == 1 else k <= 2.0**-z / cell < 2 * k
        x, y = _tile_of(x_m, y_m, z)
        got = _npy(
            await client.get(f"/api/runs/a/layers/dem/{z}/{x}/{y}.png?format=values", headers=auth)
        )
        assert got.dtype == np.float32 and got.shape == (256, 256)
        want = _sampled(_block_means(dem, k), t, cell * k, z, x, y, np.nan)
        assert np.array_equal(np.isnan(got), np.isnan(want))
        assert np.isfinite(got).sum() > 50
        if k == 1:
            assert np.array_equal(got[np.isfinite(got)], want[np.isfinite(want)].astype(np.float32))
        else:
            np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], rtol=1e-6)
        # The PNG is the same values in the ramp over the DEM's range, transparent without.
        png = _png(await client.get(f"/api/runs/a/layers/dem/{z}/{x}/{y}.png", headers=auth))
        assert png.shape == (256, 256, 4)
        lo, hi = float(np.nanmin(dem)), float(np.nanmax(dem))
        assert np.array_equal(png, dem_rgba(got, lo, hi))
        assert np.array_equal(png[..., 3] == 0, np.isnan(got))


def test_dem_ramp_goes_from_its_first_colour_to_its_last() -> None:
    rgba = dem_rgba(np.array([[10.0, 20.0, np.nan, 15.0]]), 10.0, 20.0)
    assert tuple(rgba[0, 0, :3]) == DEM_RAMP[0][1]
    assert tuple(rgba[0, 1, :3]) == DEM_RAMP[-1][1]
    assert rgba[0, 2, 3] == 0 and rgba[0, 0, 3] == 255
    assert tuple(rgba[0, 3, :3]) == DEM_RAMP[2][1]  # the middle stop at 0.5


async def test_ortho_tile_is_grey_of_the_ortho_mosaic(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    ortho, t = _raster(runs_dir / "a" / "ortho.tif")
    rows, cols = np.nonzero(np.isfinite(ortho))
    r0, c0 = int(np.median(rows)), int(np.median(cols))
    x, y = _tile_of(t.c + (c0 + 0.5) * t.a, t.f - (r0 + 0.5) * t.a, -3)
    url = f"/api/runs/a/layers/ortho/-3/{x}/{y}.png"
    got = _npy(await client.get(url + "?format=values", headers=auth))
    want = _sampled(ortho, t, t.a, -3, x, y, np.nan)
    assert np.array_equal(got[np.isfinite(got)], want[np.isfinite(want)].astype(np.float32))
    png = _png(await client.get(url, headers=auth))
    assert np.array_equal(png[..., 0], png[..., 1]) and np.array_equal(png[..., 0], png[..., 2])
    valid = np.isfinite(got)
    assert np.array_equal(png[..., 3] == 255, valid)
    # Brighter ground is lighter grey.
    order = np.argsort(got[valid])
    grey = png[..., 0][valid][order].astype(int)
    assert np.all(np.diff(grey) >= 0) and grey[-1] > grey[0]


async def test_feature_classes_are_morphometry_of_the_dem(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    dem, t = _raster(runs_dir / "a" / "dem.tif")
    summary = json.loads((runs_dir / "a" / "summary.json").read_text())
    block = feature_block(summary, t.a)
    grid = _block_means(dem, block) if block > 1 else dem
    classes = morphometry.features(
        Dem(grid, t @ rasterio.Affine.scale(block)),
        size=3,
        slope_tolerance=1.0,
        curvature_tolerance=1e-4,
    ).classes
    rows, cols = np.nonzero(classes)
    r0, c0 = int(np.median(rows)), int(np.median(cols))
    cell = t.a * block
    for z in (-3, -7):
        x, y = _tile_of(t.c + (c0 + 0.5) * cell, t.f - (r0 + 0.5) * cell, z)
        url = f"/api/runs/a/layers/features/{z}/{x}/{y}.png"
        got = _npy(await client.get(url + "?format=values", headers=auth))
        assert got.dtype == np.uint8
        want = _sampled(classes, t, cell, z, x, y, np.uint8(0))
        assert np.array_equal(got, want)
        assert len(np.unique(got[got > 0])) >= 2
        png = _png(await client.get(url, headers=auth))
        for code, rgb in morphometry.FEATURE_COLOURS.items():
            here = got == code
            if code == morphometry.FEATURE_NODATA:
                assert np.all(png[here][:, 3] == 0)
            elif here.any():
                assert np.all(png[here][:, :3] == rgb) and np.all(png[here][:, 3] == 255)


async def test_a_tile_beyond_the_raster_is_transparent(
    client: httpx.AsyncClient, auth: dict[str, str]
) -> None:
    for layer in ("dem", "ortho", "features"):
        png = _png(await client.get(f"/api/runs/a/layers/{layer}/0/500/500.png", headers=auth))
        assert png.shape == (256, 256, 4) and not png[..., 3].any()


async def test_bad_tiles_are_refused(client: httpx.AsyncClient, auth: dict[str, str]) -> None:
    for path, status, says in [
        ("/api/runs/a/layers/dem/x/0/0.png", 400, "z must be an integer"),
        ("/api/runs/a/layers/dem/0/1.5/0.png", 400, "x must be an integer"),
        ("/api/runs/a/layers/dem/0/0/+1.png", 400, "y must be an integer"),
        ("/api/runs/a/layers/dem/0/0/99999999999.png", 400, "y must be an integer"),
        ("/api/runs/a/layers/dem/0/0/4294967296.png", 400, "y must be within"),
        ("/api/runs/a/layers/dem/9/0/0.png", 404, "no zoom 9"),
        ("/api/runs/a/layers/dem/-17/0/0.png", 404, "no zoom -17"),
        ("/api/runs/a/layers/hillshade/0/0/0.png", 404, "no layer 'hillshade'"),
        ("/api/runs/a/layers/dem/0/0/0.png?format=tiff", 400, "format must be png or values"),
        ("/api/runs/a/layers/dem/0/0/0.png?zoom=2", 400, "unknown parameter 'zoom'"),
        ("/api/runs/a/layers/dem/0/0/0.png?v=1&v=2", 400, "v: given more than once"),
        ("/api/runs/nope/layers/dem/0/0/0.png", 404, "no run 'nope'"),
        ("/api/runs/a/layers?x=1", 400, "unknown parameter 'x'"),
    ]:
        assert says in _error(await client.get(path, headers=auth), status), path


async def test_layers_follow_the_file_as_it_is_rewritten(
    tmp_path: Path, flown_run: Path, token: str, auth: dict[str, str]
) -> None:
    runs = tmp_path / "runs"
    shutil.copytree(flown_run, runs / "g")
    app = create_app(runs, token, None)
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url=BASE) as c:
        first = (await c.get("/api/runs/g/layers", headers=auth)).json()["layers"][0]
        dem, t = _raster(runs / "g" / "dem.tif")
        rows, cols = np.nonzero(np.isfinite(dem))
        r0, c0 = int(np.median(rows)), int(np.median(cols))
        x, y = _tile_of(t.c + (c0 + 0.5) * t.a, t.f - (r0 + 0.5) * t.a, -3)
        url = f"/api/runs/g/layers/dem/-3/{x}/{y}.png?format=values"
        before = _npy(await c.get(url, headers=auth))
        # The mosaic is rewritten (as during a flight): 100 m higher everywhere.
        with rasterio.open(runs / "g" / "dem.tif") as src:
            profile, band = src.profile, src.read(1)
        with rasterio.open(runs / "g" / "dem.tif", "w", **profile) as dst:
            dst.write(band + np.float32(100.0), 1)
        second = (await c.get("/api/runs/g/layers", headers=auth)).json()["layers"][0]
        assert second["version"] != first["version"]
        assert second["range"] == pytest.approx([v + 100.0 for v in first["range"]])
        after = _npy(await c.get(url, headers=auth))
        ok = np.isfinite(before)
        np.testing.assert_allclose(after[ok], before[ok] + 100.0, rtol=1e-6)
        # Half written: the file is not a GeoTIFF yet. A 503 saying so, then the tiles again.
        good = (runs / "g" / "dem.tif").read_bytes()
        (runs / "g" / "dem.tif").write_bytes(good[:300])
        for path in (url, "/api/runs/g/layers"):
            assert "being written" in _error(await c.get(path, headers=auth), 503)
        (runs / "g" / "dem.tif").write_bytes(good)
        np.testing.assert_allclose(_npy(await c.get(url, headers=auth))[ok], after[ok])
        # Without an ortho-mosaic, the list says so, and its tiles are a 404.
        (runs / "g" / "ortho.tif").unlink()
        body = (await c.get("/api/runs/g/layers", headers=auth)).json()
        assert [layer["name"] for layer in body["layers"]] == ["dem", "features"]
        assert body["missing"] == [{"name": "ortho", "reason": "run 'g' has no ortho.tif"}]
        says = _error(await c.get("/api/runs/g/layers/ortho/0/0/0.png", headers=auth), 404)
        assert says == "run 'g' has no ortho.tif"


# ---------------------------------------------------------------------- received products


def _ground_index(run: Path) -> dict[str, dict[str, Any]]:
    """The ground folder's product indexes, read here as JSON, by product id."""
    out = {}
    for path in (run / "ground").glob("*.json"):
        doc = json.loads(path.read_text())
        if "product_id" in doc:
            doc["data"] = path.with_suffix(".data")
            out[doc["product_id"]] = doc
    return out


def _cod_layers(data: bytes) -> int:
    at = data.index(b"\xff\x52")
    return int(struct.unpack_from(">H", data, at + 6)[0])


async def test_received_lists_the_ground_folder(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    r = await client.get("/api/runs/a/received", headers=auth)
    assert r.status_code == 200
    assert r.json()["reason"] is None
    products = r.json()["products"]
    index = _ground_index(runs_dir / "a")
    assert {p["product_id"] for p in products} == set(index)
    assert len(products) == 16  # 4 frames x (image, pose, metadata) and 4 DEM tiles
    firsts: dict[str, float] = {}
    completes: dict[str, float] = {}
    for m in read_record(runs_dir / "a" / "flight.mcap"):
        if isinstance(m, ProductReceived):
            if m.verified_bytes:
                firsts.setdefault(m.product_id, m.t_s)
            if m.complete:
                completes.setdefault(m.product_id, m.t_s)
    kinds = {"image": 0, "pose": 0, "metadata": 0, "dem_tile": 0}
    for p in products:
        doc = index[p["product_id"]]
        kinds[p["kind"]] += 1
        assert p["key"] == p["product_id"].replace("/", ".")
        assert p["total_bytes"] == doc["total_size"]
        assert p["verified_bytes"] == doc["verified_bytes"]
        assert p["received_bytes"] == sum(b - a for a, b in doc["held"])
        assert p["complete"] == (doc["verified_bytes"] == doc["total_size"])
        assert p["first_s"] == firsts.get(p["product_id"])
        assert p["complete_s"] == completes.get(p["product_id"])
        if p["kind"] in ("image", "dem_tile"):
            data = doc["data"].read_bytes()[: doc["verified_bytes"]]
            assert p["layers_total"] == _cod_layers(data)
            assert p["layers_received"] == p["layers_total"]  # the short flight got all
            # The last layer's codestream is the whole of it, with its EOC marker.
            assert len(p["layer_bytes"]) == p["layers_total"]
            assert p["layer_bytes"][-1] == doc["total_size"] + 2
            assert p["layer_bytes"] == sorted(p["layer_bytes"])
        else:
            assert (p["layers_received"], p["layers_total"], p["layer_bytes"]) == (1, 1, [])
        if p["kind"] == "dem_tile":
            assert p["frame"] is None
        else:
            assert p["product_id"] == f"frame-{p['frame']:05d}/{p['product_id'].split('/')[1]}"
    assert kinds == {"image": 4, "pose": 4, "metadata": 4, "dem_tile": 4}
    assert [p["kind"] for p in products][:4] == ["image"] * 4
    assert [p["frame"] for p in products][:4] == [0, 1, 2, 3]


async def test_preview_at_all_layers_is_openjpeg_decode_and_fewer_layers_are_worse(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    doc = _ground_index(runs_dir / "a")["frame-00002/image"]
    data = doc["data"].read_bytes()[: doc["verified_bytes"]]
    # What the link carries is the codestream without its EOC marker (codec.decode_frame
    # adds it): OpenJPEG needs it.
    assert not data.endswith(EOC)
    data += EOC
    with Image.open(io.BytesIO(data), formats=["JPEG2000"]) as im:
        full = np.asarray(im)
    url = "/api/runs/a/received/frame-00002.image/preview.png"
    whole = _png(await client.get(url, headers=auth))
    assert np.array_equal(whole, full)
    n = _cod_layers(data)
    assert np.array_equal(_png(await client.get(f"{url}?layers={n}", headers=auth)), full)
    raw = np.asarray(Image.open(runs_dir / "a" / "frames" / "frame_00002.png")).astype(np.uint16)
    bits = int(codec.read_metadata(data)["bits"])
    quality = []
    for layers in (1, 3, n):
        codes = _png(await client.get(f"{url}?layers={layers}", headers=auth))
        # OpenJPEG's own decode of the first layers agrees.
        assert np.array_equal(codes, codec.decode(data, layers=layers))
        quality.append(codec.psnr(codec.expand_sqrt(codes, bits), raw, 2**bits - 1))
    assert quality[0] < quality[1] < quality[2]
    for bad, says in [
        ("layers=0", f"layers must be from 1 to {n}"),
        (f"layers={n + 1}", f"layers must be from 1 to {n}"),
        ("layers=two", "layers must be a whole number"),
        ("size=2", "unknown parameter 'size'"),
    ]:
        assert says in _error(await client.get(f"{url}?{bad}", headers=auth), 400)


async def test_dem_tile_preview_keeps_the_tile_nodata(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    doc = _ground_index(runs_dir / "a")["dem/r000c000"]
    heights = codec.decode_dem(doc["data"].read_bytes()[: doc["verified_bytes"]] + EOC)
    png = _png(await client.get("/api/runs/a/received/dem.r000c000/preview.png", headers=auth))
    assert png.shape == (*heights.shape, 4)
    assert np.array_equal(png[..., 3] == 0, np.isnan(heights))
    assert np.array_equal(png, dem_rgba(heights, np.nanmin(heights), np.nanmax(heights)))


async def test_download_is_the_verified_bytes(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    index = _ground_index(runs_dir / "a")
    for key, pid, name in [
        ("frame-00001.image", "frame-00001/image", "a_frame-00001_image.j2k"),
        ("frame-00001.pose", "frame-00001/pose", "a_frame-00001_pose.json"),
        ("dem.r001c000", "dem/r001c000", "a_dem_r001c000.j2k"),
    ]:
        r = await client.get(f"/api/runs/a/received/{key}/download", headers=auth)
        assert r.status_code == 200
        doc = index[pid]
        assert r.content == doc["data"].read_bytes()[: doc["verified_bytes"]]
        assert hashlib.sha256(r.content).hexdigest() == doc["verified_sha256"]
        assert r.headers["content-disposition"] == f'attachment; filename="{name}"'
    pose = await client.get("/api/runs/a/received/frame-00001.pose/download", headers=auth)
    assert pose.headers["content-type"] == "application/json" and pose.json()["frame"] == 1


async def test_received_errors(client: httpx.AsyncClient, auth: dict[str, str]) -> None:
    for path, status, says in [
        ("/api/runs/a/received/frame-00009.image/download", 404, "holds no product"),
        ("/api/runs/a/received/frame-00001%2Fimage/download", 404, "no such path"),
        ("/api/runs/a/received/frame-00001.meta/preview.png", 404, "is a metadata"),
        ("/api/runs/a/received/..%2F..%2Fsummary.json/download", 404, "no such path"),
        ("/api/runs/a/received/frame-00001.image/download?x=1", 400, "unknown parameter"),
        ("/api/runs/b/received/frame-00000.image/download", 404, "run 'b' has no ground/"),
        ("/api/runs/nope/received", 404, "no run 'nope'"),
    ]:
        assert says in _error(await client.get(path, headers=auth), status), path


async def test_a_run_without_a_ground_folder_received_nothing(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    r = await client.get("/api/runs/b/received", headers=auth)
    assert r.status_code == 200
    assert r.json() == {
        "run": "b",
        "products": [],
        "reason": "run 'b' has no ground/ folder: nothing received",
    }
    assert not (runs_dir / "b" / "ground").exists()  # the receiver was not made to create it


async def test_a_product_half_received(
    tmp_path: Path, flown_run: Path, token: str, auth: dict[str, str]
) -> None:
    """A frame of which the ground holds a prefix: the whole layers in it are counted, the
    preview decodes them as OpenJPEG does the full codestream at that many layers, and a
    later layer is refused."""
    runs = tmp_path / "runs"
    shutil.copytree(flown_run, runs / "h")
    doc = _ground_index(runs / "h")["frame-00001/image"]
    full = doc["data"].read_bytes()
    cut = int(0.45 * len(full))
    prefix = full[:cut]
    index_path = doc["data"].with_suffix(".json")
    stored = json.loads(index_path.read_text())
    stored |= {
        "held": [[0, cut]],
        "verified_bytes": cut,
        "verified_sha256": hashlib.sha256(prefix).hexdigest(),
    }
    index_path.write_text(json.dumps(stored))
    doc["data"].write_bytes(prefix)
    app = create_app(runs, token, None)
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url=BASE) as c:
        products = (await c.get("/api/runs/h/received", headers=auth)).json()["products"]
        p = next(p for p in products if p["product_id"] == "frame-00001/image")
        total = _cod_layers(full)
        assert p["layers_total"] == total
        assert 1 <= p["layers_received"] < total
        assert p["complete"] is False and p["verified_bytes"] == cut
        got = p["layers_received"]
        assert len(p["layer_bytes"]) == got and p["layer_bytes"][-1] <= cut + 2
        url = "/api/runs/h/received/frame-00001.image/preview.png"
        want = codec.decode(full + EOC, layers=got)
        assert np.array_equal(_png(await c.get(url, headers=auth)), want)
        says = _error(await c.get(f"{url}?layers={got + 1}", headers=auth), 400)
        assert f"layers must be from 1 to {got}" in says
        r = await c.get("/api/runs/h/received/frame-00001.image/download", headers=auth)
        assert r.content == prefix


# ---------------------------------------------------------------------- evaluation


async def test_evaluation_latency_from_the_record(
    client: httpx.AsyncClient, auth: dict[str, str], runs_dir: Path
) -> None:
    r = await client.get("/api/runs/a/evaluation", headers=auth)
    assert r.status_code == 200
    body = r.json()
    frames: dict[int, float] = {}
    first: dict[str, float] = {}
    complete: dict[str, float] = {}
    for m in read_record(runs_dir / "a" / "flight.mcap"):
        if isinstance(m, FrameAcquired):
            frames[m.frame] = m.t_s
        elif isinstance(m, ProductReceived):
            if m.verified_bytes > 0:
                first.setdefault(m.product_id, m.t_s)
            if m.verified_bytes == m.total_bytes:
                complete.setdefault(m.product_id, m.t_s)
    latency = body["latency"]
    assert latency["available"] is True and latency["frames"] == 4
    for kind, suffix in (("image", "image"), ("pose", "pose"), ("metadata", "meta")):
        delays = [first[f"frame-{f:05d}/{suffix}"] - t for f, t in frames.items()]
        whole = [complete[f"frame-{f:05d}/{suffix}"] - t for f, t in frames.items()]
        got = latency["kinds"][kind]
        assert got["products"] == got["received"] == got["complete"] == 4
        assert got["never_received"] == 0
        for key, values in (("first_s", delays), ("complete_s", whole)):
            assert got[key]["count"] == 4
            assert got[key]["median"] == pytest.approx(np.median(values))
            assert got[key]["p90"] == pytest.approx(np.percentile(values, 90))
            assert got[key]["max"] == pytest.approx(max(values))
    # The images' first receipt is the summary's latency (its base layer's confirmation).
    summary = json.loads((runs_dir / "a" / "summary.json").read_text())
    want = summary["downlink"]["latency_s"]
    assert latency["kinds"]["image"]["first_s"]["median"] == pytest.approx(want["median"])
    assert latency["kinds"]["image"]["first_s"]["max"] == pytest.approx(want["max"])
    tiles = latency["kinds"]["dem_tile"]
    last = max(frames.values())
    dem_delays = [t - last for pid, t in first.items() if pid.startswith("dem/")]
    assert tiles["received"] == 4 and tiles["first_s"]["max"] == pytest.approx(max(dem_delays))
    assert tiles["products"] == summary["downlink"]["products"] - 12
    ranking = body["richness_ranking"]
    assert ranking["available"] is False
    assert ranking["reason"].startswith("not in the run record")


async def test_evaluation_without_a_record_says_why(
    client: httpx.AsyncClient, auth: dict[str, str]
) -> None:
    body = (await client.get("/api/runs/b/evaluation", headers=auth)).json()
    assert body["latency"] == {
        "available": False,
        "reason": "not in the run record: the run has no flight record (flight.mcap)",
    }


async def test_every_product_route_needs_the_token(client: httpx.AsyncClient) -> None:
    for path in (
        "/api/runs/a/layers",
        "/api/runs/a/layers/dem/0/0/0.png",
        "/api/runs/a/received",
        "/api/runs/a/received/frame-00000.image/preview.png",
        "/api/runs/a/received/frame-00000.image/download",
        "/api/runs/a/evaluation",
    ):
        r = await client.get(path)
        assert r.status_code == 401, path
        assert r.headers["www-authenticate"].startswith("Bearer")
        r = await client.get(path, headers={"Authorization": "Bearer wrong-token-000"})
        assert r.status_code == 401, path
