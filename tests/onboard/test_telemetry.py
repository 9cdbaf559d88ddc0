"""Telemetry built on board: from a real short run of the frame loop, the store and the passes."""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path

import cv2
import numpy as np
import pytest

from ilp import messages as m
from ilp.errors import InputError, SensorError
from ilp.onboard import Pipeline, PipelineConfig
from ilp.onboard import telemetry as tm
from ilp.onboard.downlink.manager import PassWork
from ilp.onboard.downlink.planner import Plan
from ilp.onboard.mapping.builder import PairDem
from ilp.onboard.nav.absolute import LocateResult
from ilp.onboard.nav.fusion import FusedPose, FusionConfig
from ilp.onboard.nav.pose import Pose
from ilp.onboard.nav.relative import NavStep
from ilp.onboard.pipeline import AbsoluteFix, FrameResult
from ilp.onboard.science.assess import Assessment, RichnessModel
from ilp.onboard.store import ProductStore

ROOT = Path(__file__).resolve().parents[2]
FRAMES = 4


@dataclass
class _Run:
    results: list[FrameResult]
    pairs: list[PairDem]
    science: list[Assessment]


@pytest.fixture(scope="module")
def run() -> _Run:
    """A 4-frame flight of the default scenario at 256², with an uploaded MOLA-like
    reference and fix windows short enough for the loop to try fixes."""
    from ilp.scenario import load_scenario
    from ilp.sim.reference import make_reference
    from ilp.sim.sensors import SimSensors
    from ilp.sim.world import World
    from ilp.streams import stream

    sc = load_scenario(
        ROOT / "scenarios" / "mars-default.yaml", ["camera.width=256", "camera.height=256"]
    ).with_frames(FRAMES)
    world = World(sc)
    sensors = SimSensors(world)
    start = world.truth()
    x, y = float(start.p_cam_in_world[0]), float(start.p_cam_in_world[1])
    reference = make_reference(
        world.terrain,
        world.frame,
        sc.reference.mola,
        (x - 8000.0, y - 8000.0, x + 8000.0, y + 8000.0),
        stream(sc.seed, "mola"),
    )
    config = PipelineConfig(
        overlap=sc.camera.overlap,
        nominal_speed_mps=sc.wind.speed_mps,
        initial_height_m=sc.balloon.float_height_m,
        initial_pose=Pose(start.R_world_from_cam, start.p_cam_in_world),
        dem_cell_m=2.0 * world.camera.gsd_m(sc.balloon.float_height_m),
        map_crs=world.frame.crs,
        reference_dem=reference,
        fix_track_m=1500.0,
        dem_lag=1,
        fusion=FusionConfig(prior_sigma_position_m=1.0, prior_sigma_attitude_deg=0.05),
        science_model=RichnessModel.shipped(),
        bits=sc.camera.bits,
    )
    pipeline = Pipeline(world.camera, config)
    results = []
    t_s = 0.0
    for _ in range(FRAMES):
        sensors.wait_until(t_s)
        frame = sensors.read()
        assert frame is not None
        result = pipeline.step(frame)
        results.append(result)
        t_s = result.next_trigger_s
    return _Run(results, pipeline.finish(), pipeline.finish_science())


def _flight_telemetry(run: _Run) -> list[m.Telemetry]:
    out: list[m.Telemetry] = []
    for r in run.results:
        out += tm.frame_telemetry(r, seq=len(out))
    out += tm.finish_telemetry(run.pairs, run.science, t_s=run.results[-1].t_s, seq=len(out))
    return out


def _same_pose(msg: m.CameraPose, pose: Pose) -> None:
    np.testing.assert_allclose(msg.p_cam_in_world_m, pose.p_cam_in_world, rtol=0, atol=1e-9)
    np.testing.assert_allclose(msg.R_world_from_cam(), pose.R_world_from_cam, atol=1e-9)


# ---------------------------------------------------------------------- a real run


def test_each_step_gives_its_messages_in_order(run: _Run) -> None:
    msgs = _flight_telemetry(run)
    assert [msg.seq for msg in msgs] == list(range(len(msgs)))
    acquired = [msg for msg in msgs if isinstance(msg, m.FrameAcquired)]
    assert [msg.frame for msg in acquired] == list(range(FRAMES))
    for r in run.results:
        step = [msg for msg in msgs if msg.t_s == r.t_s and msg.kind != "richness"]
        assert step[0].kind == "frame_acquired" and step[0].frame == r.index  # type: ignore[union-attr]
        kinds = [msg.kind for msg in step]
        assert kinds[:3] == ["frame_acquired", "pose_relative", "pose_fused"]
        assert "time_budget" in kinds
        for msg in step:
            if isinstance(msg, m.PoseRelative | m.PoseFused | m.TimeBudget | m.FrameAcquired):
                assert msg.frame == r.index
    # Every message survives the wire.
    for msg in msgs:
        assert m.decode(m.encode(msg)) == msg


def test_frame_acquired_carries_the_altimeter_and_the_trigger(run: _Run) -> None:
    for r in run.results:
        msg = tm.frame_acquired(r, seq=0)
        assert msg.t_s == r.t_s
        assert msg.altimeter_range_m == r.altimeter_range_m
        assert msg.height_m == r.height_m and msg.cycle_s == r.cycle_s
        assert msg.next_trigger_s == r.next_trigger_s
        assert (msg.image_rows, msg.image_cols) == (256, 256)


def test_the_thumbnail_decodes_to_the_smallest_pyramid_level(run: _Run) -> None:
    for r in run.results:
        small = r.pyramid[-1]
        msg = tm.frame_acquired(r, seq=0)
        th = msg.thumbnail
        assert th.format == "jpeg" and th.level == len(r.pyramid) - 1
        img = cv2.imdecode(np.frombuffer(th.data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert img.shape == small.shape == (th.rows, th.cols) == (32, 32)
        lo, hi = np.percentile(small, [0.5, 99.5])
        assert (th.dn_low, th.dn_high) == (lo, hi)
        want = np.clip(np.rint((small - lo) * 255.0 / (hi - lo)), 0, 255)
        assert np.mean(np.abs(img - want)) < 4.0  # JPEG at quality 85
        png = tm.frame_acquired(r, seq=0, thumbnail_format="png").thumbnail
        exact = cv2.imdecode(np.frombuffer(png.data, np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(exact, want.astype(np.uint8))
    level1 = tm.frame_acquired(run.results[0], seq=0, thumbnail_level=1).thumbnail
    assert (level1.rows, level1.cols, level1.level) == (128, 128, 1)


def test_poses_are_the_navigators_and_finite(run: _Run) -> None:
    for r in run.results:
        assert r.nav is not None and r.nav.pose is not None and r.fused is not None
        rel = tm.pose_relative(r.nav, t_s=r.t_s, seq=0)
        assert rel.frame == r.index and rel.method == r.nav.method
        assert rel.pose is not None
        _same_pose(rel.pose, r.nav.pose)
        assert all(math.isfinite(v) for v in rel.pose.p_cam_in_world_m)
        assert rel.tracks == r.nav.tracks and rel.reference_frame == r.nav.reference_index
        # The tracked points where they are in this frame (the navigator's own), in it.
        if r.nav.matches is None:
            assert rel.tracked_px == ()
        else:
            uv = np.asarray(r.nav.matches[1])
            assert 0 < len(rel.tracked_px) == min(len(uv), m.MAX_TRACKED_POINTS)
            picked = np.array(rel.tracked_px)
            # Each point shown is one of the tracked ones, to the 0.1 pixel it is rounded to.
            nearest = np.abs(picked[:, None, :] - uv[None, :, :]).max(axis=2).min(axis=1)
            assert nearest.max() <= 0.05 + 1e-9
            assert (picked >= -0.5).all()
            rows, cols = r.pyramid[0].shape
            assert (picked[:, 0] < cols).all() and (picked[:, 1] < rows).all()
        fused = tm.pose_fused(r.fused, t_s=r.t_s, seq=0)
        _same_pose(fused.pose, r.fused.pose)
        # The world-frame covariance gives the fusion's own σ of the position.
        cov = np.array(fused.covariance)
        np.testing.assert_allclose(np.sqrt(np.diag(cov)[:3]), r.fused.sigma_position_m, rtol=1e-9)
    resected = [r for r in run.results if r.nav is not None and r.nav.covariance is not None]
    assert resected
    for r in resected:
        assert r.nav is not None and r.nav.covariance is not None
        rel = tm.pose_relative(r.nav, t_s=r.t_s, seq=0)
        assert rel.covariance is not None
        np.testing.assert_allclose(np.array(rel.covariance), r.nav.covariance, atol=1e-12)


def test_fix_attempts_say_why_they_were_refused(run: _Run) -> None:
    tried = [r for r in run.results if r.fix is not None]
    assert tried
    for r in tried:
        assert r.fix is not None
        msg = tm.absolute_fix(r.fix, t_s=r.t_s, seq=0)
        assert msg.frame == r.fix.frame and msg.window_frames == r.fix.frames
        assert msg.bounds_m == r.fix.bounds
        assert msg.accepted == r.fix.result.found
        if not msg.accepted:
            assert msg.reason == r.fix.result.reason and msg.xy_m is None


def test_dem_tiles_are_those_the_pairs_gave(run: _Run) -> None:
    pairs = [r.dem for r in run.results if r.dem is not None] + run.pairs
    assert pairs
    for pair in pairs:
        msg = tm.dem_tile_updated(pair, t_s=0.0, seq=0)
        assert (msg.frame, msg.reference_frame) == (pair.index, pair.reference_index)
        assert msg.added == (pair.tile is not None)
        if pair.tile is not None:
            assert msg.bounds_m == pair.tile.dem.bounds
            assert msg.valid_cells == int(np.count_nonzero(pair.tile.valid)) > 0
            assert msg.height_min_m is not None and msg.height_max_m is not None
            assert msg.height_min_m <= msg.height_max_m


def test_the_science_and_the_time_budget(run: _Run) -> None:
    assert run.science
    msgs = tm.finish_telemetry(run.pairs, run.science, t_s=400.0, seq=10)
    rich = [msg for msg in msgs if isinstance(msg, m.RichnessAssessed)]
    assert [msg.frame for msg in rich] == [a.frame for a in run.science]
    for msg, a in zip(rich, run.science, strict=True):
        assert msg.t_s == 400.0 and msg.levels == a.levels
        assert msg.richness is not None and msg.richness == pytest.approx(a.richness)
    for r in run.results:
        budget = tm.time_budget(r, seq=0)
        assert budget.onboard_s == r.onboard_s and budget.overran == r.overran
        assert set(budget.timings_s) == set(r.timings_s)


def test_the_flight_records_and_replays(run: _Run, tmp_path: Path) -> None:
    from ilp.record import FlightRecord, FlightRecorder

    msgs = _flight_telemetry(run)
    epoch = datetime(2026, 12, 13, 10, tzinfo=UTC)
    path = tmp_path / "flight.mcap"
    with FlightRecorder(path, epoch) as rec:
        for msg in msgs:
            rec.publish(msg)
    with FlightRecord(path) as record:
        assert list(record.messages()) == msgs
        images = list(record.foxglove_messages("/camera/thumbnail"))
        fused = list(record.foxglove_messages("/pose/fused"))
    assert len(images) == len(fused) == FRAMES
    for (_, image), r in zip(images, run.results, strict=True):
        assert image["format"] == "jpeg"
        img = cv2.imdecode(np.frombuffer(base64.b64decode(image["data"]), np.uint8), 0)
        assert img.shape == r.pyramid[-1].shape
    for (_, fox), r in zip(fused, run.results, strict=True):
        assert r.fused is not None
        p = fox["pose"]["position"]
        np.testing.assert_allclose([p["x"], p["y"], p["z"]], r.fused.pose.p_cam_in_world)


# ---------------------------------------------------------------------- made-up steps


def _pose() -> Pose:
    return Pose.nadir([100.0, -50.0, 2000.0], heading_deg=30.0)


def _result(**kw: object) -> FrameResult:
    base: dict[str, object] = {
        "index": 5,
        "t_s": 420.0,
        "altimeter_range_m": 2000.0,
        "height_m": 2000.0,
        "cycle_s": 84.0,
        "next_trigger_s": 504.0,
        "pyramid": (np.full((16, 16), 300, np.uint16),),
    }
    base.update(kw)
    return FrameResult(**base)  # type: ignore[arg-type]


def test_the_fused_covariance_is_turned_into_the_world_frame() -> None:
    pose = _pose()
    r = pose.R_world_from_cam
    rot, trans = np.array([1e-6, 2e-6, 3e-6]), np.array([4.0, 9.0, 16.0])
    gtsam_cov = np.diag(np.concatenate([rot, trans]))
    gtsam_cov[0, 3] = gtsam_cov[3, 0] = 1e-4  # a rotation-translation correlation
    sigma = np.sqrt(np.diag(r @ np.diag(trans) @ r.T))
    msg = tm.pose_fused(FusedPose(5, pose, gtsam_cov, sigma, 2), t_s=1.0, seq=0)
    cov = np.array(msg.covariance)
    np.testing.assert_allclose(cov[:3, :3], r @ np.diag(trans) @ r.T, atol=1e-12)
    np.testing.assert_allclose(cov[3:, 3:], r @ np.diag(rot) @ r.T, atol=1e-18)
    # (omega_x, v_x) in the camera frame is (dtheta, dp) along the camera's x in the world.
    np.testing.assert_allclose(cov[:3, 3:], 1e-4 * np.outer(r[:, 0], r[:, 0]), atol=1e-15)
    assert msg.fixes == 2
    with pytest.raises(InputError, match="not finite"):
        tm.pose_fused(FusedPose(5, pose, np.full((6, 6), np.nan), sigma, 0), t_s=1.0, seq=0)


def _locate(found: bool) -> LocateResult:
    return LocateResult(
        found=found,
        shift_m=(12.0, -3.0),
        covariance_m2=np.array([[100.0, 5.0], [5.0, 80.0]]),
        sigma_m=10.2,
        confidence=0.7,
        reason=None if found else "not distinct",
        peak=0.8,
        secondary=0.3,
        overlap=0.9,
        height_offset_m=2.0,
        explained=0.8,
        height_sigma_m=1.0,
        tilt=(0.0, 0.0),
        cell_m=460.0,
        search_cell_m=920.0,
        cells=300,
    )


def test_an_accepted_fix_carries_its_position_and_covariance() -> None:
    cov = np.array([[200.0, 5.0], [5.0, 180.0]])
    fix = AbsoluteFix(
        frame=4, result=_locate(True), xy_m=(1012.0, -3.0), bounds=(0.0, -500.0, 2000.0, 500.0),
        frames=(2, 6), window_m=2000.0, covariance_xy_m2=cov, alt_m=2003.0, sigma_z_m=5.1,
        predicted_m=(1.0, 0.5), search_radius_m=3000.0,
    )  # fmt: skip
    msg = tm.absolute_fix(fix, t_s=600.0, seq=3)
    assert msg.accepted and msg.reason is None
    assert msg.xy_m == (1012.0, -3.0) and msg.covariance_xy_m2 == ((200.0, 5.0), (5.0, 180.0))
    assert (msg.alt_m, msg.sigma_z_m, msg.search_radius_m) == (2003.0, 5.1, 3000.0)
    assert msg.shift_m == (12.0, -3.0) and msg.confidence == 0.7
    refused = AbsoluteFix(
        frame=4, result=_locate(False), xy_m=None, bounds=(0.0, -500.0, 2000.0, 500.0),
        frames=(2, 6), window_m=2000.0,
    )  # fmt: skip
    msg = tm.absolute_fix(refused, t_s=600.0, seq=3)
    assert not msg.accepted and msg.reason == "not distinct" and msg.search_radius_m is None
    bare = AbsoluteFix(
        frame=4, result=LocateResult.refused("window outside the reference"), xy_m=None,
        bounds=(0, 0, 1, 1), frames=(2, 6), window_m=9.0,
    )  # fmt: skip
    assert tm.absolute_fix(bare, t_s=0.0, seq=0).reason == "window outside the reference"


def test_a_skipped_pair_says_why() -> None:
    pair = PairDem(3, 4, None, None, 0, 0.0, reason="too little parallax")
    msg = tm.dem_tile_updated(pair, t_s=0.0, seq=0)
    assert not msg.added and msg.reason == "too little parallax" and msg.bounds_m is None


def test_a_lost_frame_is_a_pose_message_without_a_pose_and_a_fault() -> None:
    nav = NavStep.lost(5, 10)
    result = _result(nav=nav, altimeter_range_m=None, overran=True, onboard_s=90.0)
    msgs = tm.frame_telemetry(result, seq=7)
    assert [msg.seq for msg in msgs] == list(range(7, 7 + len(msgs)))
    rel = msgs[1]
    assert isinstance(rel, m.PoseRelative) and rel.pose is None and rel.method == "lost"
    assert rel.rms_px is None and rel.tracked_px == ()
    faults = [msg for msg in msgs if isinstance(msg, m.Fault)]
    assert [(f.code, f.severity) for f in faults] == [
        ("altimeter_dropout", "info"),
        ("tracking_lost", "warning"),
        ("cycle_overrun", "warning"),
    ]
    assert all(f.frame == 5 and f.t_s == 420.0 for f in faults)
    assert "90.00 s on board, the cycle 84.00 s" in faults[2].message
    assert tm.frame_faults(_result(), seq=0) == []


def test_thumbnails() -> None:
    ramp = (np.arange(64 * 48).reshape(64, 48) * 2).astype(np.uint16)
    pyramid = (ramp, ramp[::2, ::2].copy())
    th = tm.thumbnail(pyramid, format="png")
    assert (th.rows, th.cols, th.level) == (32, 24, 1)
    flat = tm.thumbnail((np.full((8, 8), 700, np.uint16),), format="png")
    img = cv2.imdecode(np.frombuffer(flat.data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert not img.any() and flat.dn_low == flat.dn_high == 700.0
    small = tm.thumbnail(pyramid, level=0, jpeg_quality=20)
    assert small.format == "jpeg" and len(small.data) < len(tm.thumbnail(pyramid, level=0).data)


@pytest.mark.parametrize(
    ("kw", "words"),
    [
        ({"pyramid": ()}, "no pyramid"),
        ({"level": 2}, r"level must be in 0\.\.1"),
        ({"level": True}, "level must be"),
        ({"format": "gif"}, "format must be"),
        ({"jpeg_quality": 0}, "jpeg_quality must be in 1..100"),
        ({"jpeg_quality": 9.5}, "jpeg_quality must be an integer"),
        ({"pyramid": (np.zeros((8, 8), np.uint8),)}, "2-D uint16"),
    ],
)
def test_bad_thumbnail_requests_are_refused(kw: dict[str, object], words: str) -> None:
    args: dict[str, object] = {"pyramid": (np.zeros((8, 8), np.uint16),) * 2, **kw}
    pyramid = args.pop("pyramid")
    with pytest.raises(InputError, match=words):
        tm.thumbnail(pyramid, **args)  # type: ignore[arg-type]


def test_store_occupancy_counts_what_the_store_holds(tmp_path: Path) -> None:
    utc = "2026-12-13T10:00:00Z"
    with ProductStore.open(tmp_path / "store.sqlite", capacity_bytes=10_000) as store:
        for k in range(3):
            store.put(f"frame-{k:05d}/image", "image", bytes(100 + k), frame=k, created_utc=utc,
                      priority=0.5)  # fmt: skip
        store.encode("frame-00000/image", bytes(50), t_utc=utc)
        msg = tm.store_occupancy(store, t_s=12.0, seq=4)
    assert (msg.stored_bytes, msg.capacity_bytes) == (50 + 101 + 102, 10_000)
    assert (msg.products, msg.raw_products, msg.pending_products) == (3, 2, 3)


@dataclass(frozen=True)
class _Phase:
    goodput_bytes: int
    bytes_offered: int
    retransmitted_bytes: int
    confirmed: tuple[str, ...]
    frames_lost: dict[str, int] = field(default_factory=dict)
    frames_corrupt: dict[str, int] = field(default_factory=dict)


def test_a_pass_from_its_plan_to_its_end() -> None:
    aos = datetime(2026, 12, 13, 12, tzinfo=UTC)
    los = aos + timedelta(minutes=8)
    work = PassWork(
        Plan(budget_bytes=9000, planned_bytes=8000, waiting_bases=2),
        first=[("frame-00001/image", b"a"), ("frame-00002/image", b"b")],
        then=[("frame-00001/image", b"ab")],
    )
    start = tm.pass_started(
        work, pass_key="MRO@x", orbiter="MRO", aos_utc=aos, los_utc=los, t_s=7200.0, seq=0
    )
    assert (start.predicted_bytes, start.planned_bytes, start.planned_products) == (9000, 8000, 2)
    assert start.waiting_bases == 2
    phases = [
        _Phase(5000, 5200, 200, ("a", "b"), {"to_receiver": 3, "to_sender": 1}, {"x": 2}),
        _Phase(2000, 2100, 100, ("c",), {"to_receiver": 1}),
    ]
    end = tm.pass_ended(
        phases, pass_key="MRO@x", orbiter="MRO", aos_utc=aos, los_utc=los, cut_short=True,
        completed=False, store_bytes_after=123, t_s=7680.0, seq=1,
    )  # fmt: skip
    assert (end.goodput_bytes, end.bytes_offered, end.retransmitted_bytes) == (7000, 7300, 300)
    assert (end.products_confirmed, end.frames_lost, end.frames_corrupt) == (3, 5, 2)
    assert end.cut_short and not end.completed and end.store_bytes_after == 123
    empty = tm.pass_ended(
        [], pass_key="MRO@x", orbiter="MRO", aos_utc=aos, los_utc=los, cut_short=False,
        completed=True, store_bytes_after=0, t_s=7680.0, seq=2,
    )  # fmt: skip
    assert empty.goodput_bytes == 0 and empty.completed


def test_faults_from_errors_and_acks_of_commands() -> None:
    f = tm.fault_from_error(SensorError("frame 3: image exceeds 12 bits\nmore"), t_s=1.0, seq=0)
    assert (f.code, f.severity, f.message) == (
        "sensor_error",
        "error",
        "frame 3: image exceeds 12 bits",
    )
    assert tm.fault_from_error(InputError("bad"), t_s=1.0, seq=0, frame=2).code == "error"
    assert tm.fault_from_error(ZeroDivisionError(), t_s=1.0, seq=0).message == "ZeroDivisionError"
    command = m.RouteUplink(seq=3, t_s=0.0, command_id=11, waypoints_xy_m=((0.0, 0.0),))
    a = tm.ack(command, accepted=False, reason="no thrusters on this gondola", t_s=2.0, seq=5)
    assert (a.command_id, a.command_kind, a.accepted) == (11, "route", False)
    assert tm.ack(command, accepted=True, t_s=2.0, seq=6).reason is None
