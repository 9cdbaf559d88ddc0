"""Telemetry built on board: the frame loop's results, the store and the passes as messages.

Pure functions from what the flight software has (``FrameResult`` and its navigation step,
fused pose, fix attempt, stereo pair and science assessments; the product store; a pass's
plan and link statistics) to :mod:`ilp.messages`. The gondola sends these, so they are built
here, from the flight software's own values only (never the simulator's).

Every builder takes the message's ``seq`` (the gondola numbers its messages, from 0); the
builders of several messages (:func:`frame_telemetry`, :func:`finish_telemetry`) number them
from ``seq`` on, so the caller continues at ``seq + len(messages)``. A number the flight
software leaves NaN is ``None`` in the message.

Covariances. A relative pose's covariance is already over world-frame ``(dp, dtheta)``
(:mod:`ilp.onboard.nav.pose`); the fusion's is GTSAM's, over the camera-frame tangent
``(omega, v)`` (rotation then translation), and is turned into the world frame to first
order: ``dtheta = R omega``, ``dp = R v``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from datetime import datetime
from typing import Literal, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp.errors import IlpError, InputError, SensorError
from ilp.messages import (
    MAX_TRACKED_POINTS,
    AbsoluteFixAttempt,
    Ack,
    CameraPose,
    CommandBase,
    DemTileUpdated,
    Fault,
    FrameAcquired,
    PassEnded,
    PassStarted,
    PoseFused,
    PoseRelative,
    RichnessAssessed,
    StoreOccupancy,
    Telemetry,
    Thumbnail,
    TimeBudget,
)
from ilp.onboard.downlink.manager import PassWork
from ilp.onboard.mapping.builder import PairDem
from ilp.onboard.nav.fusion import FusedPose
from ilp.onboard.nav.pose import Pose
from ilp.onboard.nav.relative import NavStep
from ilp.onboard.pipeline import AbsoluteFix, FrameResult
from ilp.onboard.science.assess import Assessment
from ilp.onboard.store import ProductState, ProductStore

__all__ = [
    "LinkPassStats",
    "absolute_fix",
    "ack",
    "camera_pose",
    "dem_tile_updated",
    "fault_from_error",
    "finish_telemetry",
    "frame_acquired",
    "frame_faults",
    "frame_telemetry",
    "pass_ended",
    "pass_started",
    "pose_fused",
    "pose_relative",
    "richness",
    "store_occupancy",
    "thumbnail",
    "time_budget",
    "tracked_points",
]

#: The thumbnail's stretch: these percentiles of the samples go to codes 0 and 255 (as the
#: report shows frames).
_STRETCH_PERCENT = (0.5, 99.5)


def _num(value: float | None) -> float | None:
    """A finite float, or ``None`` for None and NaN (and infinities)."""
    if value is None:
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def _symmetric(c: NDArray[np.float64]) -> tuple[tuple[float, ...], ...] | None:
    """A covariance as nested tuples, symmetrised; ``None`` when not finite."""
    m = np.asarray(c, dtype=np.float64)
    if not np.all(np.isfinite(m)):
        return None
    m = 0.5 * (m + m.T)
    return tuple(tuple(float(v) for v in row) for row in m)


def camera_pose(pose: Pose) -> CameraPose:
    """The message form of an on-board pose."""
    return CameraPose.from_rotation(pose.R_world_from_cam, pose.p_cam_in_world)


def thumbnail(
    pyramid: Sequence[NDArray[np.uint16]],
    *,
    level: int | None = None,
    format: Literal["jpeg", "png"] = "jpeg",
    jpeg_quality: int = 85,
) -> Thumbnail:
    """A frame's thumbnail: a level of its image pyramid, stretched to 8 bits, compressed.

    The samples between the 0.5th and the 99.5th percentiles of the level are mapped
    linearly onto codes 0 to 255 (clipped beyond); the thumbnail records the two sample
    values (``dn_low``, ``dn_high``). A level with a single value gives code 0 throughout.

    Parameters
    ----------
    pyramid : sequence of ndarray of shape (rows, cols), uint16
        The frame's pyramid, full resolution first (``FrameResult.pyramid``).
    level : int, optional
        The level to send; the smallest by default.
    format : {"jpeg", "png"}
        JPEG (lossy, small) or PNG (lossless).
    jpeg_quality : int
        JPEG quality, 1 to 100.

    Raises
    ------
    InputError
        If the pyramid is empty, the level out of range or not a 2-D uint16 image, or the
        format or quality bad.
    """
    if not pyramid:
        raise InputError("the frame has no pyramid to make a thumbnail of")
    k = len(pyramid) - 1 if level is None else level
    if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < len(pyramid):
        raise InputError(f"level must be in 0..{len(pyramid) - 1}, got {level!r}")
    img = pyramid[k]
    if not isinstance(img, np.ndarray) or img.ndim != 2 or img.dtype != np.uint16:
        raise InputError(f"pyramid level {k} must be a 2-D uint16 image")
    if format not in ("jpeg", "png"):
        raise InputError(f"format must be 'jpeg' or 'png', got {format!r}")
    if isinstance(jpeg_quality, bool) or not isinstance(jpeg_quality, int):
        raise InputError(f"jpeg_quality must be an integer in 1..100, got {jpeg_quality!r}")
    if not 1 <= jpeg_quality <= 100:
        raise InputError(f"jpeg_quality must be in 1..100, got {jpeg_quality}")
    lo, hi = (float(v) for v in np.percentile(img, _STRETCH_PERCENT))
    if hi > lo:
        scaled = (img.astype(np.float64) - lo) * (255.0 / (hi - lo))
        codes = np.clip(np.rint(scaled), 0, 255).astype(np.uint8)
    else:
        hi = lo
        codes = np.zeros(img.shape, np.uint8)
    if format == "jpeg":
        ok, buf = cv2.imencode(".jpg", codes, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    else:
        ok, buf = cv2.imencode(".png", codes)
    if not ok:  # OpenCV refuses only what the checks above rule out
        raise InputError(f"OpenCV could not encode a {codes.shape} thumbnail as {format}")
    return Thumbnail(
        format=format,
        data=buf.tobytes(),
        rows=int(codes.shape[0]),
        cols=int(codes.shape[1]),
        level=k,
        dn_low=lo,
        dn_high=hi,
    )


def frame_acquired(
    result: FrameResult,
    *,
    seq: int,
    thumbnail_level: int | None = None,
    thumbnail_format: Literal["jpeg", "png"] = "jpeg",
) -> FrameAcquired:
    """The ``frame_acquired`` message of a step (its thumbnail from the step's pyramid)."""
    if not result.pyramid:
        raise InputError(f"frame {result.index}: the result has no image pyramid")
    rows, cols = result.pyramid[0].shape
    return FrameAcquired(
        seq=seq,
        t_s=result.t_s,
        frame=result.index,
        altimeter_range_m=result.altimeter_range_m,
        height_m=result.height_m,
        cycle_s=result.cycle_s,
        next_trigger_s=result.next_trigger_s,
        image_rows=int(rows),
        image_cols=int(cols),
        thumbnail=thumbnail(result.pyramid, level=thumbnail_level, format=thumbnail_format),
    )


def pose_relative(nav: NavStep, *, t_s: float, seq: int) -> PoseRelative:
    """The relative navigator's answer for a frame."""
    cov = None if nav.covariance is None else _symmetric(nav.covariance)
    return PoseRelative.model_validate(
        {
            "seq": seq,
            "t_s": t_s,
            "frame": nav.index,
            "method": nav.method,
            "pose": None if nav.pose is None else camera_pose(nav.pose),
            "covariance": cov,
            "tracks": nav.tracks,
            "inliers": nav.inliers,
            "points_3d": nav.points_3d,
            "rms_px": _num(nav.rms_px) if nav.pose is not None else None,
            "height_agl_m": _num(nav.height_agl_m),
            "bundle_frames": nav.bundle_frames,
            "bundle_rms_px": _num(nav.bundle_rms_px),
            "reference_frame": nav.reference_index,
            "tracked_px": tracked_points(nav),
        }
    )


def tracked_points(nav: NavStep) -> tuple[tuple[float, float], ...]:
    """The points a frame was tracked by, where they are in it: at most
    :data:`~ilp.messages.MAX_TRACKED_POINTS`, evenly picked, rounded to 0.1 pixel."""
    if nav.matches is None:
        return ()
    uv = np.asarray(nav.matches[1], dtype=np.float64).reshape(-1, 2)
    uv = uv[np.isfinite(uv).all(axis=1)]
    if len(uv) > MAX_TRACKED_POINTS:
        uv = uv[np.linspace(0, len(uv) - 1, MAX_TRACKED_POINTS).round().astype(np.int64)]
    return tuple((round(float(u), 1), round(float(v), 1)) for u, v in uv)


def pose_fused(fused: FusedPose, *, t_s: float, seq: int) -> PoseFused:
    """The fused estimate of a frame, its covariance turned into the world frame.

    Raises
    ------
    InputError
        If the fusion's covariance is not finite.
    """
    r = np.asarray(fused.pose.R_world_from_cam, dtype=np.float64)
    # GTSAM's tangent is (omega, v) in the camera frame; the message's is (dp, dtheta) in
    # the world: dp = R v, dtheta = R omega.
    j = np.zeros((6, 6))
    j[:3, 3:] = r
    j[3:, :3] = r
    cov = _symmetric(j @ np.asarray(fused.covariance, dtype=np.float64) @ j.T)
    if cov is None:
        raise InputError(f"frame {fused.index}: the fused covariance is not finite")
    return PoseFused.model_validate(
        {
            "seq": seq,
            "t_s": t_s,
            "frame": fused.index,
            "pose": camera_pose(fused.pose),
            "covariance": cov,
            "fixes": fused.fixes,
        }
    )


def absolute_fix(fix: AbsoluteFix, *, t_s: float, seq: int) -> AbsoluteFixAttempt:
    """An absolute-fix attempt, accepted or refused with its reason."""
    res = fix.result
    accepted = fix.xy_m is not None and fix.covariance_xy_m2 is not None
    reason = None
    if not accepted:
        reason = res.reason or "refused"
    # The match fills its best shift in when refused too; zero when it found no peak.
    shift = tuple(v if math.isfinite(v) else 0.0 for v in map(float, res.shift_m))
    return AbsoluteFixAttempt.model_validate(
        {
            "seq": seq,
            "t_s": t_s,
            "frame": fix.frame,
            "accepted": accepted,
            "reason": reason,
            "window_frames": fix.frames,
            "window_m": fix.window_m,
            "bounds_m": fix.bounds,
            "predicted_shift_m": fix.predicted_m,
            "search_radius_m": _num(fix.search_radius_m),
            "shift_m": shift,
            "confidence": _num(res.confidence),
            "xy_m": fix.xy_m if accepted else None,
            "covariance_xy_m2": (
                _symmetric(fix.covariance_xy_m2)
                if accepted and fix.covariance_xy_m2 is not None
                else None
            ),
            "alt_m": _num(fix.alt_m) if accepted else None,
            "sigma_z_m": _num(fix.sigma_z_m) if accepted else None,
        }
    )


def dem_tile_updated(pair: PairDem, *, t_s: float, seq: int) -> DemTileUpdated:
    """What a stereo pair gave the mosaic (its tile, or why it was skipped)."""
    fields: dict[str, object] = {
        "seq": seq,
        "t_s": t_s,
        "frame": pair.index,
        "reference_frame": pair.reference_index,
        "added": pair.tile is not None,
        "reason": pair.reason or (None if pair.tile is not None else "skipped"),
        "points": pair.points,
        "matched_fraction": _num(pair.matched_fraction) or 0.0,
        "geometry": pair.geometry,
    }
    tile = pair.tile
    if tile is not None:
        fields["reason"] = None
        fields["bounds_m"] = tile.dem.bounds
        fields["cell_m"] = tile.dem.resolution[0]
        fields["valid_cells"] = int(np.count_nonzero(tile.valid))
        fields["filled_cells"] = int(np.count_nonzero(tile.filled & tile.valid))
        heights = np.asarray(tile.dem.array, dtype=np.float64)[tile.valid]
        heights = heights[np.isfinite(heights)]
        if heights.size:
            fields["height_min_m"] = float(heights.min())
            fields["height_max_m"] = float(heights.max())
    return DemTileUpdated.model_validate(fields)


def richness(assessment: Assessment, *, t_s: float, seq: int) -> RichnessAssessed:
    """A frame's science assessment (``t_s``: when it was made)."""
    a = assessment
    return RichnessAssessed.model_validate(
        {
            "seq": seq,
            "t_s": t_s,
            "frame": a.frame,
            "richness": _num(a.richness),
            "levels": a.levels,
            "system": a.system,
            "reason": a.reason or None,
            "features": {k: _num(v) for k, v in a.features.items()},
            "timings_s": dict(a.timings_s),
            "bounds_m": a.bounds,
        }
    )


def time_budget(result: FrameResult, *, seq: int) -> TimeBudget:
    """A step's time on the flight computer against its cycle."""
    return TimeBudget(
        seq=seq,
        t_s=result.t_s,
        frame=result.index,
        cycle_s=result.cycle_s,
        onboard_s=result.onboard_s,
        overran=result.overran,
        timings_s=dict(result.timings_s),
    )


def frame_faults(result: FrameResult, *, seq: int) -> list[Fault]:
    """The faults a step shows: an altimeter drop-out (info), a lost track (warning), a
    step longer than its cycle (warning); numbered from ``seq``."""
    out: list[Fault] = []

    def add(code: str, severity: Literal["info", "warning"], message: str) -> None:
        out.append(
            Fault(
                seq=seq + len(out),
                t_s=result.t_s,
                code=code,
                severity=severity,
                message=message,
                frame=result.index,
            )
        )

    if result.altimeter_range_m is None:
        add("altimeter_dropout", "info", f"no range; the trigger kept {result.height_m:.1f} m")
    if result.nav is not None and result.nav.pose is None:
        add("tracking_lost", "warning", "the frame could not be localised")
    if result.overran:
        add(
            "cycle_overrun",
            "warning",
            f"the step took {result.onboard_s:.2f} s on board, the cycle {result.cycle_s:.2f} s",
        )
    return out


def frame_telemetry(
    result: FrameResult,
    *,
    seq: int,
    thumbnail_level: int | None = None,
    thumbnail_format: Literal["jpeg", "png"] = "jpeg",
) -> list[Telemetry]:
    """Every message of one step of the frame loop, numbered from ``seq``.

    In order: ``frame_acquired``; ``pose_relative`` (with localisation); ``pose_fused``
    (with the fusion); ``absolute_fix`` (when one was tried); ``dem_tile_updated`` (when a
    pair was built); one ``richness`` per assessment made; ``time_budget``; the
    :func:`frame_faults`. All carry the step's ``t_s``.

    Raises
    ------
    InputError
        If the result has no pyramid (the thumbnail) or a non-finite fused covariance.
    """
    t = result.t_s
    out: list[Telemetry] = [
        frame_acquired(
            result, seq=seq, thumbnail_level=thumbnail_level, thumbnail_format=thumbnail_format
        )
    ]
    if result.nav is not None:
        out.append(pose_relative(result.nav, t_s=t, seq=seq + len(out)))
    if result.fused is not None:
        out.append(pose_fused(result.fused, t_s=t, seq=seq + len(out)))
    if result.fix is not None:
        out.append(absolute_fix(result.fix, t_s=t, seq=seq + len(out)))
    if result.dem is not None:
        out.append(dem_tile_updated(result.dem, t_s=t, seq=seq + len(out)))
    for a in result.science:
        out.append(richness(a, t_s=t, seq=seq + len(out)))
    out.append(time_budget(result, seq=seq + len(out)))
    out += frame_faults(result, seq=seq + len(out))
    return out


def finish_telemetry(
    pairs: Sequence[PairDem], assessments: Sequence[Assessment], *, t_s: float, seq: int
) -> list[Telemetry]:
    """The messages of the flight's end: the pairs of :meth:`Pipeline.finish
    <ilp.onboard.pipeline.Pipeline.finish>` and the assessments of
    :meth:`~ilp.onboard.pipeline.Pipeline.finish_science`, numbered from ``seq``, at ``t_s``
    (the last frame's time)."""
    out: list[Telemetry] = []
    for pair in pairs:
        out.append(dem_tile_updated(pair, t_s=t_s, seq=seq + len(out)))
    for a in assessments:
        out.append(richness(a, t_s=t_s, seq=seq + len(out)))
    return out


def store_occupancy(store: ProductStore, *, t_s: float, seq: int) -> StoreOccupancy:
    """The store's bytes and products (the columns of ``downlink/occupancy.csv``)."""
    rows = [r for r in store.summaries() if r.state is not ProductState.DELETED]
    return StoreOccupancy(
        seq=seq,
        t_s=t_s,
        stored_bytes=store.usage(),
        capacity_bytes=store.capacity_bytes,
        products=len(rows),
        raw_products=sum(r.state is ProductState.ACQUIRED for r in rows),
        pending_products=sum(r.confirmed_bytes < r.size for r in rows),
    )


def pass_started(
    work: PassWork,
    *,
    pass_key: str,
    orbiter: str,
    aos_utc: datetime,
    los_utc: datetime,
    t_s: float,
    seq: int,
) -> PassStarted:
    """A pass begins: the plan :meth:`Downlink.plan
    <ilp.onboard.downlink.manager.Downlink.plan>` made for it (its budget is the bytes the
    gondola predicted)."""
    products = {pid for pid, _ in (*work.first, *work.then)}
    return PassStarted(
        seq=seq,
        t_s=t_s,
        pass_key=pass_key,
        orbiter=orbiter,
        aos_utc=aos_utc,
        los_utc=los_utc,
        predicted_bytes=work.plan.budget_bytes,
        planned_bytes=work.plan.planned_bytes,
        planned_products=len(products),
        waiting_bases=work.plan.waiting_bases,
    )


class LinkPassStats(Protocol):
    """The link's account of (a phase of) a pass, as the sender's end keeps it (in
    simulation, ``ilp.sim.link_pass.PassReport``)."""

    @property
    def goodput_bytes(self) -> int:
        """New product bytes the ground persisted."""

    @property
    def bytes_offered(self) -> int:
        """Payload bytes sent, retransmissions included."""

    @property
    def retransmitted_bytes(self) -> int:
        """Bytes sent again."""

    @property
    def confirmed(self) -> Sequence[str]:
        """Products confirmed."""

    @property
    def frames_lost(self) -> Mapping[str, int]:
        """Link frames lost, per direction."""

    @property
    def frames_corrupt(self) -> Mapping[str, int]:
        """Link frames that arrived with flipped bits, per direction."""


def pass_ended(
    reports: Sequence[LinkPassStats],
    *,
    pass_key: str,
    orbiter: str,
    aos_utc: datetime,
    los_utc: datetime,
    cut_short: bool,
    completed: bool,
    store_bytes_after: int,
    t_s: float,
    seq: int,
) -> PassEnded:
    """A pass ended: the sums over its link phases (none when nothing was sent).

    ``cut_short`` (the link ended before the pass's planned end) and ``completed`` (the
    pass's work list all delivered and confirmed) are the downlink's verdicts on the whole
    pass, which no single phase holds.
    """
    return PassEnded(
        seq=seq,
        t_s=t_s,
        pass_key=pass_key,
        orbiter=orbiter,
        aos_utc=aos_utc,
        los_utc=los_utc,
        bytes_offered=sum(r.bytes_offered for r in reports),
        goodput_bytes=sum(r.goodput_bytes for r in reports),
        retransmitted_bytes=sum(r.retransmitted_bytes for r in reports),
        products_confirmed=sum(len(r.confirmed) for r in reports),
        frames_lost=sum(sum(r.frames_lost.values()) for r in reports),
        frames_corrupt=sum(sum(r.frames_corrupt.values()) for r in reports),
        cut_short=cut_short,
        completed=completed,
        store_bytes_after=store_bytes_after,
    )


def fault_from_error(error: Exception, *, t_s: float, seq: int, frame: int | None = None) -> Fault:
    """A fault from an error the flight software caught: a bad sensor reading
    (:class:`~ilp.errors.SensorError`, ``sensor_error``), another ILP error (``error``),
    anything else (``internal_error``, severity ``error`` too). The message is the error's
    first line."""
    if isinstance(error, SensorError):
        code = "sensor_error"
    elif isinstance(error, IlpError):
        code = "error"
    else:
        code = "internal_error"
    text = str(error).strip().splitlines()
    message = text[0][:2000] if text else type(error).__name__
    return Fault(seq=seq, t_s=t_s, code=code, severity="error", message=message, frame=frame)


def ack(
    command: CommandBase, *, accepted: bool, t_s: float, seq: int, reason: str | None = None
) -> Ack:
    """The gondola's answer to a command (a refusal says why)."""
    return Ack(
        seq=seq,
        t_s=t_s,
        command_id=command.command_id,
        command_kind=command.kind,  # type: ignore[arg-type]
        accepted=accepted,
        reason=reason,
    )
