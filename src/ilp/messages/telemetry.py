"""Telemetry: what the gondola tells the ground, and what the ground's receiver reports.

One model per kind; each carries the envelope of :class:`ilp.messages.base.Envelope`. The
fields are those the flight software has (``ilp.onboard``); :mod:`ilp.onboard.telemetry`
builds them from the frame loop's results. A number the flight software leaves NaN (not
measured) is ``None`` here: messages hold finite numbers only.

=====================  ==========================================================
kind                   says
=====================  ==========================================================
``frame_acquired``     a frame was taken: its altimeter reading, the trigger, a thumbnail
``pose_relative``      the relative navigator's pose of a frame (or that it was lost)
``pose_fused``         the fused pose of a frame, with its covariance
``absolute_fix``       an absolute-fix attempt of the mosaic, accepted or refused
``dem_tile_updated``   a stereo pair's DEM tile went into the mosaic (or was skipped)
``richness``           the science assessment of a frame
``time_budget``        a step's time on the flight computer against its cycle
``store_occupancy``    the on-board store's bytes and products
``pass_start``         a relay pass begins: what the gondola plans to send
``pass_end``           a relay pass ended: what went down
``product_received``   the ground's receiver holds (part of) a product
``fault``              something went wrong on board
``ack``                the gondola's answer to a command
=====================  ==========================================================
"""

from __future__ import annotations

from typing import Annotated, Literal, Self

from pydantic import Field, model_validator

from ilp.messages.base import (
    Base64Bytes,
    Bounds,
    CameraPose,
    Covariance2,
    Covariance6,
    Envelope,
    MessageModel,
    NonNegativeFloat,
    NonNegativeInt,
    UtcDatetime,
    Vec2,
)
from ilp.messages.commands import CommandKind

__all__ = [
    "FRAME_ID_CAMERA",
    "MAX_TRACKED_POINTS",
    "AbsoluteFixAttempt",
    "Ack",
    "DemTileUpdated",
    "Fault",
    "FrameAcquired",
    "PassEnded",
    "PassStarted",
    "PoseFused",
    "PoseRelative",
    "ProductReceived",
    "RichnessAssessed",
    "StoreOccupancy",
    "Thumbnail",
    "TimeBudget",
]

#: The camera's frame (OpenCV: x right, y down, z along the optical axis), as images name it.
FRAME_ID_CAMERA = "camera"

#: Magic bytes of the thumbnail formats.
_SIGNATURES = {"png": b"\x89PNG\r\n\x1a\n", "jpeg": b"\xff\xd8\xff"}
#: Largest thumbnail, bytes.
_MAX_THUMBNAIL_BYTES = 1 << 20

MAX_TRACKED_POINTS = 400
"""Tracked points a ``pose_relative`` carries at most."""
Fraction = Annotated[float, Field(ge=0.0, le=1.0)]
Text = Annotated[str, Field(min_length=1, max_length=2000)]
Name = Annotated[str, Field(min_length=1, max_length=200)]
Sha256Hex = Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]


class Thumbnail(MessageModel):
    """A small 8-bit image of a frame: a level of its image pyramid, stretched and compressed.

    Attributes
    ----------
    format : {"jpeg", "png"}
        The compression (``data`` starts with that format's signature).
    data : bytes
        The compressed image (base64 in JSON), at most 1 MiB.
    rows, cols : int
        Its size, pixels.
    level : int
        The pyramid level it is (level ``k`` is the frame reduced ``2**k`` times).
    dn_low, dn_high : float
        The stretch: code 0 is ``dn_low`` and code 255 ``dn_high`` of the frame's samples,
        linearly in between (``dn_high >= dn_low``).
    """

    format: Literal["jpeg", "png"]
    data: Base64Bytes
    rows: Annotated[int, Field(ge=1)]
    cols: Annotated[int, Field(ge=1)]
    level: NonNegativeInt
    dn_low: NonNegativeFloat
    dn_high: NonNegativeFloat

    @model_validator(mode="after")
    def _check(self) -> Self:
        if len(self.data) > _MAX_THUMBNAIL_BYTES:
            raise ValueError(f"data: {len(self.data)} bytes, more than {_MAX_THUMBNAIL_BYTES}")
        if not self.data.startswith(_SIGNATURES[self.format]):
            raise ValueError(f"data: does not start with the {self.format} signature")
        if self.dn_high < self.dn_low:
            raise ValueError(f"dn_high {self.dn_high} is below dn_low {self.dn_low}")
        return self


class FrameAcquired(Envelope):
    """A frame was taken (``t_s`` is its time).

    Attributes
    ----------
    frame : int
        The frame's index, from 0.
    altimeter_range_m : float or None
        The altimeter's range, metres; ``None``: a drop-out.
    height_m : float
        The height the trigger used (the last valid range after a drop-out), metres.
    cycle_s : float
        The cycle time to the next frame the trigger rule gave, seconds.
    next_trigger_s : float
        The flight time of the next frame.
    image_rows, image_cols : int
        The frame's size, pixels.
    thumbnail : Thumbnail
        A small image of it.
    """

    kind: Literal["frame_acquired"] = "frame_acquired"
    frame: NonNegativeInt
    altimeter_range_m: Annotated[float, Field(gt=0.0)] | None
    height_m: Annotated[float, Field(gt=0.0)]
    cycle_s: Annotated[float, Field(gt=0.0)]
    next_trigger_s: float
    image_rows: Annotated[int, Field(ge=1)]
    image_cols: Annotated[int, Field(ge=1)]
    thumbnail: Thumbnail


NavMethod = Literal["start", "resection", "relative", "predicted", "lost"]


class PoseRelative(Envelope):
    """The relative navigator's answer for a frame (``ilp.onboard.nav.relative.NavStep``).

    Attributes
    ----------
    frame : int
        The frame.
    method : {"start", "resection", "relative", "predicted", "lost"}
        How the pose was found; ``"lost"``: it was not (``pose`` is ``None``).
    pose : CameraPose or None
        The pose after the navigator's windowed adjustment.
    covariance : 6×6 or None
        Covariance of the resection (or relative orientation) before the adjustment (see
        :data:`ilp.messages.base.Covariance6`); ``None`` when there is none.
    tracks, inliers, points_3d : int
        Tracked points, the pose's inliers, the 3-D points it rests on.
    rms_px : float or None
        RMS reprojection error of the resection, pixels.
    height_agl_m : float or None
        The navigator's height of the camera above its reconstructed ground, metres.
    bundle_frames : int
        Frames in the adjustment window (0: none).
    bundle_rms_px : float or None
        The adjustment's final RMS reprojection error, pixels.
    reference_frame : int or None
        The frame the pose was tracked from.
    tracked_px : tuple of (float, float)
        Where the points tracked from the reference frame are in this frame: (column, row)
        in the full-resolution image, pixels (at most :data:`MAX_TRACKED_POINTS`, evenly
        picked from all of them; ``tracks`` counts all). Empty when the frame was not
        tracked.
    """

    kind: Literal["pose_relative"] = "pose_relative"
    frame: NonNegativeInt
    method: NavMethod
    pose: CameraPose | None
    covariance: Covariance6 | None = None
    tracks: NonNegativeInt = 0
    inliers: NonNegativeInt = 0
    points_3d: NonNegativeInt = 0
    rms_px: NonNegativeFloat | None = None
    height_agl_m: float | None = None
    bundle_frames: NonNegativeInt = 0
    bundle_rms_px: NonNegativeFloat | None = None
    reference_frame: NonNegativeInt | None = None
    tracked_px: Annotated[
        tuple[tuple[float, float], ...], Field(max_length=MAX_TRACKED_POINTS)
    ] = ()

    @model_validator(mode="after")
    def _lost_has_no_pose(self) -> Self:
        if (self.method == "lost") != (self.pose is None):
            raise ValueError("pose: a frame is lost exactly when it has no pose")
        return self


class PoseFused(Envelope):
    """The fused estimate of a frame (``ilp.onboard.nav.fusion.FusedPose``).

    Attributes
    ----------
    frame : int
        The frame.
    pose : CameraPose
        The fused pose.
    covariance : 6×6
        Its marginal covariance, world-frame position and rotation-vector errors (see
        :data:`ilp.messages.base.Covariance6`).
    fixes : int
        Absolute fixes in the fusion so far.
    """

    kind: Literal["pose_fused"] = "pose_fused"
    frame: NonNegativeInt
    pose: CameraPose
    covariance: Covariance6
    fixes: NonNegativeInt


class AbsoluteFixAttempt(Envelope):
    """An absolute-fix attempt: the mosaic of a stretch of track matched on the uploaded
    orbital DEM (``ilp.onboard.pipeline.AbsoluteFix``).

    Attributes
    ----------
    frame : int
        The frame the fix is for (the middle of the window).
    accepted : bool
        The match passed every test of the refusal rule.
    reason : str or None
        Why it was refused (``None`` when accepted).
    window_frames : (int, int)
        First and last frame of the window matched.
    window_m : float
        The window's track length, metres.
    bounds_m : (x_min, y_min, x_max, y_max)
        The mosaic rectangle matched, metres.
    predicted_shift_m : (float, float)
        The shift the fusion predicted, on which the search was centred, metres.
    search_radius_m : float or None
        The search's radius about it, metres.
    shift_m : (float, float)
        The match's correction beyond the prediction (filled in when refused too), metres.
    confidence : float or None
        The match's confidence in [0, 1].
    xy_m : (float, float) or None
        The fixed position of ``frame`` (accepted only), metres.
    covariance_xy_m2 : 2×2 or None
        Its covariance as given to the fusion, m² (accepted only).
    alt_m, sigma_z_m : float or None
        The fixed altitude of ``frame`` and its σ, metres, when the match gave a height.
    """

    kind: Literal["absolute_fix"] = "absolute_fix"
    frame: NonNegativeInt
    accepted: bool
    reason: Text | None = None
    window_frames: tuple[NonNegativeInt, NonNegativeInt]
    window_m: NonNegativeFloat
    bounds_m: Bounds
    predicted_shift_m: Vec2 = (0.0, 0.0)
    search_radius_m: NonNegativeFloat | None = None
    shift_m: Vec2 = (0.0, 0.0)
    confidence: Fraction | None = None
    xy_m: Vec2 | None = None
    covariance_xy_m2: Covariance2 | None = None
    alt_m: float | None = None
    sigma_z_m: Annotated[float, Field(gt=0.0)] | None = None

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.accepted:
            if self.reason is not None:
                raise ValueError("reason: an accepted fix has no reason")
            if self.xy_m is None or self.covariance_xy_m2 is None:
                raise ValueError("xy_m: an accepted fix needs xy_m and covariance_xy_m2")
        else:
            if self.reason is None:
                raise ValueError("reason: a refused fix needs its reason")
            if self.xy_m is not None or self.covariance_xy_m2 is not None:
                raise ValueError("xy_m: a refused fix has no position")
        if (self.alt_m is None) != (self.sigma_z_m is None):
            raise ValueError("alt_m: alt_m and sigma_z_m come together")
        if self.window_frames[1] < self.window_frames[0]:
            raise ValueError(f"window_frames: {self.window_frames} is not in order")
        return self


class DemTileUpdated(Envelope):
    """A stereo pair's DEM tile and the mosaic (``ilp.onboard.mapping.builder.PairDem``).

    Attributes
    ----------
    frame, reference_frame : int
        The pair: this frame and the one before it in the pair.
    added : bool
        The tile went into the mosaic; otherwise the pair was skipped (``reason`` says why).
    reason : str or None
        Why the pair was skipped.
    bounds_m : (x_min, y_min, x_max, y_max) or None
        The tile's outer edges, metres (``None`` when skipped).
    cell_m : float or None
        The tile's cell, metres.
    valid_cells, filled_cells : int
        Cells holding a height, and those of them filled from their neighbours.
    height_min_m, height_max_m : float or None
        The range of the tile's heights, metres (``None`` without a valid cell).
    points : int
        Triangulated points of the pair.
    matched_fraction : float
        Share of the pixels the stereo matcher matched.
    geometry : str
        Whose poses built it: ``"adjusted"``, ``"real-time"`` or ``"given"`` (or ``""``).
    """

    kind: Literal["dem_tile_updated"] = "dem_tile_updated"
    frame: NonNegativeInt
    reference_frame: NonNegativeInt
    added: bool
    reason: Text | None = None
    bounds_m: Bounds | None = None
    cell_m: Annotated[float, Field(gt=0.0)] | None = None
    valid_cells: NonNegativeInt = 0
    filled_cells: NonNegativeInt = 0
    height_min_m: float | None = None
    height_max_m: float | None = None
    points: NonNegativeInt = 0
    matched_fraction: Fraction = 0.0
    geometry: Literal["adjusted", "real-time", "given", ""] = ""

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.added and (self.bounds_m is None or self.cell_m is None):
            raise ValueError("bounds_m: an added tile needs bounds_m and cell_m")
        if not self.added and self.reason is None:
            raise ValueError("reason: a skipped pair needs its reason")
        if self.filled_cells > self.valid_cells:
            raise ValueError("filled_cells: more than valid_cells")
        if (self.height_min_m is None) != (self.height_max_m is None):
            raise ValueError("height_min_m: height_min_m and height_max_m come together")
        if (
            self.height_min_m is not None
            and self.height_max_m is not None
            and self.height_max_m < self.height_min_m
        ):
            raise ValueError("height_max_m: below height_min_m")
        return self


class RichnessAssessed(Envelope):
    """The science assessment of a frame (``ilp.onboard.science.assess.Assessment``).

    Attributes
    ----------
    frame : int
        The frame assessed (``t_s`` is when, usually a later frame's step).
    richness : float or None
        In [0, 1]; ``None`` when the frame was not assessed or no rule base had its inputs.
    levels : tuple of str
        The levels run, shallowest first.
    system : str or None
        The rule base that gave the richness.
    reason : str or None
        Why the frame was not assessed.
    features : dict of str to float or None
        The feature vector of the levels run (``None``: not measured).
    timings_s : dict of str to float
        Each level's measured cost on the computer that ran it, seconds.
    bounds_m : (x_min, y_min, x_max, y_max) or None
        The frame's DEM tile, metres.
    """

    kind: Literal["richness"] = "richness"
    frame: NonNegativeInt
    richness: Fraction | None
    levels: tuple[Name, ...] = ()
    system: Name | None = None
    reason: Text | None = None
    features: dict[Name, float | None] = Field(default_factory=dict)
    timings_s: dict[Name, NonNegativeFloat] = Field(default_factory=dict)
    bounds_m: Bounds | None = None


class TimeBudget(Envelope):
    """A step of the frame loop against the time its cycle gives.

    Attributes
    ----------
    frame : int
        The frame of the step.
    cycle_s : float
        The cycle: the time to the next frame, seconds.
    onboard_s : float
        The step's time on the flight computer (wall time × the processor's slowdown).
    overran : bool
        ``onboard_s`` exceeded ``cycle_s``.
    timings_s : dict of str to float
        Wall time of each stage on the computer that ran it (``pyramid_s``,
        ``navigation_s``, ``stereo_s``, ``grid_s``, ``mosaic_s``, ``fix_s``, ``science_s``).
    """

    kind: Literal["time_budget"] = "time_budget"
    frame: NonNegativeInt
    cycle_s: Annotated[float, Field(gt=0.0)]
    onboard_s: NonNegativeFloat
    overran: bool
    timings_s: dict[Name, NonNegativeFloat] = Field(default_factory=dict)


class StoreOccupancy(Envelope):
    """The on-board product store (the columns of ``downlink/occupancy.csv``).

    Attributes
    ----------
    stored_bytes, capacity_bytes : int
        Payload bytes held and the budget.
    products : int
        Products in the store not yet deleted.
    raw_products : int
        Products still as acquired (not yet encoded).
    pending_products : int
        Products not yet all on the ground.
    """

    kind: Literal["store_occupancy"] = "store_occupancy"
    stored_bytes: NonNegativeInt
    capacity_bytes: NonNegativeInt
    products: NonNegativeInt
    raw_products: NonNegativeInt
    pending_products: NonNegativeInt

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.raw_products > self.products or self.pending_products > self.products:
            raise ValueError("products: fewer than raw_products or pending_products")
        return self


class _PassTimes(Envelope):
    """The fields naming a relay pass."""

    pass_key: Name
    orbiter: Name
    aos_utc: UtcDatetime
    los_utc: UtcDatetime

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.los_utc < self.aos_utc:
            raise ValueError("los_utc: before aos_utc")
        return self


class PassStarted(_PassTimes):
    """A relay pass begins: the gondola's plan for it (``ilp.onboard.downlink.manager.PassWork``).

    Attributes
    ----------
    pass_key : str
        The pass's name (``orbiter@AOS``).
    orbiter : str
        The orbiter.
    aos_utc, los_utc : datetime
        The pass as the gondola predicts it.
    predicted_bytes : int
        The bytes the gondola predicts the pass will carry (the planner's budget).
    planned_bytes : int
        The bytes planned (at most ``predicted_bytes``).
    planned_products : int
        Products with bytes in the plan.
    waiting_bases : int
        Base layers that did not fit.
    """

    kind: Literal["pass_start"] = "pass_start"
    predicted_bytes: NonNegativeInt
    planned_bytes: NonNegativeInt
    planned_products: NonNegativeInt
    waiting_bases: NonNegativeInt = 0

    @model_validator(mode="after")
    def _fits(self) -> Self:
        if self.planned_bytes > self.predicted_bytes:
            raise ValueError("planned_bytes: more than predicted_bytes")
        return self


class PassEnded(_PassTimes):
    """A relay pass ended: what the link did (``ilp.onboard.downlink.link.PassReport``).

    Attributes
    ----------
    pass_key, orbiter, aos_utc, los_utc
        The pass, as in :class:`PassStarted` (``los_utc``: when it ended).
    bytes_offered : int
        Payload bytes sent, retransmissions included.
    goodput_bytes : int
        New product bytes the ground persisted.
    retransmitted_bytes : int
        Bytes sent again.
    products_confirmed : int
        Confirmations the ground returned.
    frames_lost, frames_corrupt : int
        Link frames lost, or arrived with flipped bits, both ways.
    cut_short : bool
        The link ended before the pass's planned end.
    completed : bool
        The pass's work list was all delivered and confirmed.
    store_bytes_after : int
        The store's payload bytes after the pass.
    """

    kind: Literal["pass_end"] = "pass_end"
    bytes_offered: NonNegativeInt
    goodput_bytes: NonNegativeInt
    retransmitted_bytes: NonNegativeInt = 0
    products_confirmed: NonNegativeInt = 0
    frames_lost: NonNegativeInt = 0
    frames_corrupt: NonNegativeInt = 0
    cut_short: bool
    completed: bool
    store_bytes_after: NonNegativeInt


class ProductReceived(Envelope):
    """The ground's receiver holds (part of) a product (sent by the ground's receiver, not
    the gondola).

    Attributes
    ----------
    product_id : str
        The store's id of the product (``frame-00012/image``).
    total_bytes : int
        The product's size as offered.
    received_bytes : int
        Bytes held.
    verified_bytes : int
        Length of the longest prefix whose SHA-256 matched an offer.
    verified_sha256 : str or None
        That prefix's digest (lower-case hex); ``None`` when none is verified.
    """

    kind: Literal["product_received"] = "product_received"
    product_id: Name
    total_bytes: NonNegativeInt
    received_bytes: NonNegativeInt
    verified_bytes: NonNegativeInt
    verified_sha256: Sha256Hex | None = None

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.received_bytes > self.total_bytes:
            raise ValueError("received_bytes: more than total_bytes")
        if self.verified_bytes > self.received_bytes:
            raise ValueError("verified_bytes: more than received_bytes")
        if (self.verified_bytes > 0) != (self.verified_sha256 is not None):
            raise ValueError("verified_sha256: given exactly when verified_bytes > 0")
        return self

    @property
    def complete(self) -> bool:
        """Every byte of the product is on the ground and verified."""
        return self.verified_bytes == self.total_bytes


Severity = Literal["info", "warning", "error", "fatal"]


class Fault(Envelope):
    """Something went wrong on board.

    Attributes
    ----------
    code : str
        What (``snake_case``): ``tracking_lost``, ``cycle_overrun``, ``sensor_error``, ...
    severity : {"info", "warning", "error", "fatal"}
        How bad.
    message : str
        One line a person reads.
    frame : int or None
        The frame it concerns.
    """

    kind: Literal["fault"] = "fault"
    code: Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]{0,63}$")]
    severity: Severity
    message: Text
    frame: NonNegativeInt | None = None


class Ack(Envelope):
    """The gondola's answer to a command.

    Attributes
    ----------
    command_id : int
        The command's id.
    command_kind : str
        The command's kind (one of :data:`ilp.messages.commands.CommandKind`).
    accepted : bool
        Whether the gondola took it.
    reason : str or None
        Why it was refused (``None`` when accepted).
    """

    kind: Literal["ack"] = "ack"
    command_id: Annotated[int, Field(ge=0, lt=2**32)]
    command_kind: CommandKind
    accepted: bool
    reason: Text | None = None

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.accepted and self.reason is not None:
            raise ValueError("reason: an accepted command has no reason")
        if not self.accepted and self.reason is None:
            raise ValueError("reason: a refused command needs its reason")
        return self
