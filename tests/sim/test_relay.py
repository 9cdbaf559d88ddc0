"""The downlink through simulated flights: delivery byte for byte, resume after kill -9."""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from ilp import codec
from ilp.ground.receiver import Receiver
from ilp.onboard.store import ProductState, ProductStore
from ilp.scenario import load_scenario
from ilp.sim.flight import fly
from ilp.sim.relay import audit_run

ROOT = Path(__file__).resolve().parents[2]
#: A short flight whose relay windows open during it: 25 s every 200 s at 16 kbit/s, a harsh
#: channel (BER 1e-5, drop-outs, 60 % of the passes cut short), and passes after the last frame.
DOWNLINK = [
    "camera.width=256",
    "camera.height=256",
    "comms={periodic: {first_aos: '2027-03-01T15:25:20Z', period_s: 200, duration_s: 25, "
    "rate_kbps: 16}}",
    "downlink.link.bit_error_rate=1e-5",
    "downlink.link.dropouts_per_hour=60",
    "downlink.link.cut_probability=0.6",
    "downlink.tail_s=4000",
]


#: The same with a store too small for the flight: a raw 256² frame is 131 kB, the store 170 kB.
PRESSURE = [*DOWNLINK, "downlink.store.capacity_mb=0.17"]


def _flight(frames: int = 6, sets: list[str] = DOWNLINK):  # type: ignore[no-untyped-def]
    return load_scenario(ROOT / "scenarios" / "mars-default.yaml", sets).with_frames(frames)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("downlink")
    fly(_flight(), out)
    return out


def test_every_product_reaches_the_ground_byte_for_byte(run: Path) -> None:
    summary = json.loads((run / "summary.json").read_text())["downlink"]
    assert summary["store_problems"] == []
    assert summary["passes_cut_short"] >= 1
    assert summary["passes_incomplete"] >= 1
    assert summary["frames_rejected"].get("bad_crc", 0) >= 1  # the channel did flip bits
    store = ProductStore.open_readonly(run / "store.sqlite")
    ground = Receiver(run / "ground")
    rows = store.summaries()
    assert len([r for r in rows if r.kind == "image"]) == 6
    assert any(r.kind == "dem_tile" for r in rows)
    for r in rows:
        assert r.state is ProductState.DELETED, r
        data = ground.read(r.product_id)
        assert len(data) == r.size
        assert hashlib.sha256(data).hexdigest() == store.get(r.product_id).confirmed_sha256
    assert summary["bytes_returned"] == sum(r.size for r in rows)
    assert audit_run(run) == []
    store.close()


def test_the_ground_sees_the_frames_that_were_taken(run: Path) -> None:
    import cv2

    ground = Receiver(run / "ground")
    for k in range(6):
        got = codec.decode_frame(ground.read(f"frame-{k:05d}/image")).astype(float)
        raw = cv2.imread(str(run / "frames" / f"frame_{k:05d}.png"), cv2.IMREAD_UNCHANGED)
        err = got - raw.astype(float)
        assert 20 * np.log10(4095 / np.sqrt(np.mean(err**2))) > 40.0
    pose = json.loads(ground.read("frame-00003/pose"))
    assert pose["frame"] == 3 and pose["est_x_m"] is not None


def test_what_the_ground_received_decodes_with_openjpeg(run: Path, tmp_path: Path) -> None:
    """opj_decompress reads a received frame (the ground adds the EOC marker) and a DEM tile."""
    import shutil

    from PIL import Image

    opj = shutil.which("opj_decompress")
    assert opj is not None, "opj_decompress (libopenjp2-tools) is installed by scripts/setup"
    ground = Receiver(run / "ground")
    dem = next(pid for pid in ground.products() if pid.startswith("dem/"))
    for pid in ("frame-00002/image", dem):
        data = ground.read(pid)
        j2k = tmp_path / "product.j2k"
        j2k.write_bytes(data if data.endswith(b"\xff\xd9") else data + b"\xff\xd9")
        out = tmp_path / "product.pgm"
        res = subprocess.run(
            [opj, "-i", str(j2k), "-o", str(out)], capture_output=True, check=False
        )
        assert res.returncode == 0, res.stderr
        with Image.open(out) as im:
            theirs = np.asarray(im)
        ours = codec.decode(j2k.read_bytes())
        assert np.array_equal(theirs, ours)


def _t(utc: str) -> datetime:
    return datetime.fromisoformat(utc.replace("Z", "+00:00"))


def test_every_base_layer_before_any_refinement(run: Path) -> None:
    """No frame was refined in a pass while a frame taken before the pass lacked its base."""
    store = ProductStore.open_readonly(run / "store.sqlite")
    images = {r.product_id: r for r in store.summaries() if r.kind == "image"}
    base_done: dict[str, datetime] = {}
    refined_at: list[datetime] = []
    for e in store.events():
        if e.product_id in images and e.action == "confirm":
            base_done.setdefault(e.product_id, _t(e.t_utc))
            if e.confirmed_bytes > images[e.product_id].layer_ends[0]:
                refined_at.append(_t(e.t_utc))
    passes = [
        json.loads(line) for line in (run / "downlink" / "passes.jsonl").read_text().splitlines()
    ]
    checked = 0
    for p in passes:
        aos, los = _t(p["aos"]), _t(p["los"])
        if not any(t == los for t in refined_at):
            continue
        for pid, r in images.items():
            if _t(r.created_utc) < aos:
                assert pid in base_done and base_done[pid] <= los, (p["key"], pid)
                checked += 1
    assert checked > 0
    store.close()


def test_passes_are_logged_once(run: Path) -> None:
    lines = (run / "downlink" / "passes.jsonl").read_text().splitlines()
    passes = [json.loads(line) for line in lines]
    keys = [p["key"] for p in passes]
    assert len(keys) == len(set(keys)) >= 3
    spans = sorted((p["orbiter"], _t(p["aos"]), _t(p["los"])) for p in passes)
    for a, b in itertools.pairwise(spans):
        assert a[0] != b[0] or a[2] <= b[1], (a, b)  # one orbiter's passes never overlap


def test_orbiter_passes_across_midnight_are_flown_once(tmp_path: Path) -> None:
    """The day-by-day prediction neither cuts a pass at a day's boundary nor counts it twice."""
    from datetime import UTC, timedelta

    from ilp import orbit
    from ilp.sim.relay import FlightDownlink, ellipsoid_height_m

    sc = load_scenario(ROOT / "scenarios" / "mars-default.yaml")
    site = (32.0, 20.0, 500.0)  # above the sphere, as the flight gives it
    over_ellipsoid = (32.0, 20.0, ellipsoid_height_m(32.0, 500.0))
    t = datetime(2027, 3, 2, tzinfo=UTC)
    mro = next(p for p in orbit.comms_passes(sc.comms, over_ellipsoid, t, t + timedelta(days=1))
               if p.orbiter == "MRO" and p.aos > t)  # fmt: skip
    # A flight starting a day before the middle of that pass: its first day ends inside it.
    epoch = mro.aos + timedelta(seconds=0.5 * mro.duration_s) - timedelta(days=1)
    dl = FlightDownlink(sc, tmp_path, epoch, site, 0.0, lambda t_s: site)
    dl._extend(epoch + timedelta(days=2))
    boundary = epoch + timedelta(days=1)
    across = [
        p
        for p in dl.schedule
        if p.orbiter == "MRO" and p.los > boundary > p.aos - timedelta(seconds=1)
    ]
    assert len(across) == 1
    assert abs((across[0].aos - mro.aos).total_seconds()) < 1.0
    assert abs(across[0].duration_s - mro.duration_s) < 1.0
    for name in ("MRO", "ODY", "TGO"):
        mine = sorted((p.aos, p.los) for p in dl.schedule if p.orbiter == name)
        assert len(mine) > 3
        for a, b in itertools.pairwise(mine):
            assert a[1] < b[0]  # disjoint
    dl.store.close()


def test_memory_pressure_lowers_quality_and_still_delivers_every_frame(tmp_path: Path) -> None:
    fly(_flight(8, PRESSURE), tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())["downlink"]
    assert summary["layers_dropped"] > 0
    assert summary["storage_peak_bytes"] <= summary["capacity_bytes"]
    assert summary["frames_returned"] == summary["frames"] == 8
    assert audit_run(tmp_path) == []
    store = ProductStore.open_readonly(tmp_path / "store.sqlite")
    rows = store.summaries()
    assert all(r.state is ProductState.DELETED for r in rows)
    lowered = [r for r in rows if r.kind == "image" and r.layers_dropped > 0]
    assert lowered and all(r.n_layers >= 1 for r in lowered)
    store.close()


def _cli(out: Path, *extra: str) -> list[str]:
    sets = [a for s in PRESSURE for a in ("--set", s)]
    return [sys.executable, "-m", "ilp.cli", "fly", str(ROOT / "scenarios" / "mars-default.yaml"),
            "--out", str(out), "--set", "frames=6", *sets, *extra]  # fmt: skip


def test_kill_9_and_rerun_loses_nothing(tmp_path: Path) -> None:
    """Kill the flight at random moments; each rerun resumes; the audit is clean every time."""
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    rng = np.random.default_rng(5)
    ever: set[str] = set()
    for delay in rng.uniform(0.5, 6.0, size=2):
        proc = subprocess.Popen(_cli(out), env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)  # fmt: skip
        # Killed at a random moment after the store exists (the moments that matter).
        while not (out / "store.sqlite").exists() and proc.poll() is None:
            time.sleep(0.05)
        time.sleep(float(delay))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert (out / "store.sqlite").exists()
        assert audit_run(out) == []
        store = ProductStore.open_readonly(out / "store.sqlite")
        ids = {r.product_id for r in store.summaries()}
        store.close()
        assert ever <= ids  # no product ever stored is gone
        ever = ids
    done = subprocess.run(_cli(out), env=env, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert audit_run(out) == []
    store = ProductStore.open_readonly(out / "store.sqlite")
    rows = store.summaries()
    assert ever <= {r.product_id for r in rows}
    assert all(r.state is ProductState.DELETED for r in rows)
    store.close()


def test_a_rerun_with_another_scenario_is_refused(run: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    with pytest.raises(Exception, match="another flight"):
        fly(_flight().model_copy(update={"seed": 99}), copy)


def test_heights_above_the_sphere_become_heights_above_the_ellipsoid() -> None:
    from ilp.mars import MARS_EQUATORIAL_RADIUS_M, MARS_POLAR_RADIUS_M
    from ilp.sim.relay import ellipsoid_height_m

    assert ellipsoid_height_m(0.0, 100.0) == pytest.approx(100.0)
    assert ellipsoid_height_m(90.0, 0.0) == pytest.approx(
        MARS_EQUATORIAL_RADIUS_M - MARS_POLAR_RADIUS_M
    )
    assert 0.0 < ellipsoid_height_m(32.0, 0.0) < ellipsoid_height_m(60.0, 0.0)
