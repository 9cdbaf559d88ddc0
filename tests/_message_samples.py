"""One message of every kind, every optional field filled in (shared by the message and the
flight record tests)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import cv2
import numpy as np

from ilp import messages as m

EPOCH = datetime(2026, 12, 13, 10, 0, tzinfo=UTC)

#: A nadir camera with heading 0 (columns east, rows south).
R_NADIR = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])

ROS_YAML = """image_width: 256
image_height: 256
camera_name: nadir
camera_matrix:
  rows: 3
  cols: 3
  data: [182.8, 0.0, 127.5, 0.0, 182.8, 127.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0, 0.0, 0.0, 0.0, 0.0]
"""


def thumbnail_png(rows: int = 16, cols: int = 12) -> m.Thumbnail:
    """A small PNG thumbnail of a ramp."""
    codes = (np.arange(rows * cols).reshape(rows, cols) % 256).astype(np.uint8)
    ok, buf = cv2.imencode(".png", codes)
    assert ok
    return m.Thumbnail(
        format="png", data=buf.tobytes(), rows=rows, cols=cols, level=3, dn_low=10, dn_high=900
    )


def pose(x_m: float = 120.0, heading_deg: float = 30.0) -> m.CameraPose:
    """A camera 2 km up, looking down, turned by ``heading_deg`` about the vertical."""
    h = np.radians(heading_deg)
    rz = np.array([[np.cos(h), -np.sin(h), 0.0], [np.sin(h), np.cos(h), 0.0], [0.0, 0.0, 1.0]])
    return m.CameraPose.from_rotation(rz @ R_NADIR, [x_m, -35.5, 2010.25])


def covariance6() -> tuple[tuple[float, ...], ...]:
    """A full symmetric positive definite 6x6 (metres² and radians²)."""
    a = np.random.default_rng(4).normal(size=(6, 6)) * np.array([3, 3, 2, 1e-3, 1e-3, 1e-3])
    c = a @ a.T
    return tuple(tuple(float(v) for v in row) for row in 0.5 * (c + c.T))


def samples() -> list[m.Message]:
    """One message of every kind, in a plausible order of a flight, ``seq`` from 0."""
    t = 84.5
    aos = EPOCH + timedelta(hours=2)
    out: list[m.Message] = [
        m.StartCommand(seq=0, t_s=-60.0, command_id=1),
        m.CameraModelUplink(
            seq=1, t_s=-50.0, command_id=2, format="ros_camera_info", yaml_text=ROS_YAML
        ),
        m.TerrainReferenceUplink(
            seq=2,
            t_s=-40.0,
            command_id=3,
            file_name="ref-0f3a9c.tif",
            sha256="a" * 64,
            size_bytes=123_456,
            product="mola",
            sigma_z_m=5.0,
        ),
        m.CommsWindowsUplink(
            seq=3,
            t_s=-30.0,
            command_id=4,
            function=m.FixedWindowsRule(
                windows=(
                    m.CommsWindow(aos_utc=aos, los_utc=aos + timedelta(minutes=8), rate_kbps=256),
                )
            ),
        ),
        m.RouteUplink(
            seq=4, t_s=-20.0, command_id=5, waypoints_lat_lon_deg=((22.5, -48.0), (22.6, -47.5))
        ),
        m.TrajectoryForecastUplink(
            seq=5, t_s=-10.0, command_id=6, nominal_speed_mps=10.0, toward_deg=90.0
        ),
        m.PauseCommand(seq=6, t_s=-5.0, command_id=7),
        m.StopCommand(seq=7, t_s=9000.0, command_id=8),
        m.Ack(seq=0, t_s=-59.0, command_id=1, command_kind="start", accepted=True),
        m.FrameAcquired(
            seq=1,
            t_s=t,
            frame=1,
            altimeter_range_m=2003.5,
            height_m=2003.5,
            cycle_s=84.1,
            next_trigger_s=t + 84.1,
            image_rows=128,
            image_cols=96,
            thumbnail=thumbnail_png(),
        ),
        m.PoseRelative(
            seq=2,
            t_s=t,
            frame=1,
            method="resection",
            pose=pose(),
            covariance=covariance6(),
            tracks=420,
            inliers=380,
            points_3d=1500,
            rms_px=0.41,
            height_agl_m=2001.0,
            bundle_frames=2,
            bundle_rms_px=0.38,
            reference_frame=0,
            tracked_px=((12.5, 40.0), (1023.4, 0.0), (511.5, 767.9)),
        ),
        m.PoseFused(seq=3, t_s=t, frame=1, pose=pose(121.0), covariance=covariance6(), fixes=1),
        m.AbsoluteFixAttempt(
            seq=4,
            t_s=t,
            frame=1,
            accepted=True,
            window_frames=(0, 2),
            window_m=12_000.0,
            bounds_m=(-500.0, -600.0, 12_500.0, 700.0),
            predicted_shift_m=(3.0, -2.0),
            search_radius_m=3000.0,
            shift_m=(12.5, -4.25),
            confidence=0.8,
            xy_m=(135.5, -41.75),
            covariance_xy_m2=((400.0, 12.0), (12.0, 380.0)),
            alt_m=2009.0,
            sigma_z_m=5.1,
        ),
        m.DemTileUpdated(
            seq=5,
            t_s=t,
            frame=1,
            reference_frame=0,
            added=True,
            bounds_m=(-900.0, -950.0, 1100.0, 1000.0),
            cell_m=4.0,
            valid_cells=90_000,
            filled_cells=1200,
            height_min_m=-1620.5,
            height_max_m=-1380.0,
            points=88_000,
            matched_fraction=0.93,
            geometry="adjusted",
        ),
        m.RichnessAssessed(
            seq=6,
            t_s=t,
            frame=0,
            richness=0.62,
            levels=("coarse", "ridges"),
            system="richness-ridges",
            features={"relief_m": 80.5, "crater_density": None},
            timings_s={"coarse": 0.02, "ridges": 0.05},
            bounds_m=(-900.0, -950.0, 1100.0, 1000.0),
        ),
        m.TimeBudget(
            seq=7,
            t_s=t,
            frame=1,
            cycle_s=84.1,
            onboard_s=12.5,
            overran=False,
            timings_s={"pyramid_s": 0.01, "navigation_s": 1.2},
        ),
        m.StoreOccupancy(
            seq=8,
            t_s=t,
            stored_bytes=3_000_000,
            capacity_bytes=256_000_000,
            products=8,
            raw_products=2,
            pending_products=6,
        ),
        m.PassStarted(
            seq=9,
            t_s=7200.0,
            pass_key="MRO@2026-12-13T12:00:00",
            orbiter="MRO",
            aos_utc=aos,
            los_utc=aos + timedelta(minutes=8),
            predicted_bytes=9_000_000,
            planned_bytes=8_000_000,
            planned_products=40,
            waiting_bases=1,
        ),
        m.PassEnded(
            seq=10,
            t_s=7680.0,
            pass_key="MRO@2026-12-13T12:00:00",
            orbiter="MRO",
            aos_utc=aos,
            los_utc=aos + timedelta(minutes=8),
            bytes_offered=8_100_000,
            goodput_bytes=7_900_000,
            retransmitted_bytes=100_000,
            products_confirmed=38,
            frames_lost=12,
            frames_corrupt=3,
            cut_short=False,
            completed=False,
            store_bytes_after=1_000_000,
        ),
        m.ProductReceived(
            seq=0,
            t_s=7679.0,
            product_id="frame-00001/image",
            total_bytes=400_000,
            received_bytes=400_000,
            verified_bytes=400_000,
            verified_sha256="b" * 64,
        ),
        m.Fault(
            seq=11,
            t_s=t,
            code="tracking_lost",
            severity="warning",
            message="the frame could not be localised",
            frame=1,
        ),
        m.TruthPose(seq=0, t_s=t, frame=1, pose=pose(118.0, 30.5)),
    ]
    return out
