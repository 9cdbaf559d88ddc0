"""ILP messages as Foxglove's well-known JSON messages, so Foxglove and Lichtblick show a
flight as it is.

:class:`FoxgloveView` turns each ILP message of a flight, in the order published, into the
Foxglove messages that show it (a thumbnail as an image, a pose as a pose and a track, a
fault as a log line). Poses are in the flight plane, the frame :data:`FRAME_ID_FLIGHT_PLANE`
(x east, y north, z up, metres: ``docs/architecture.md``); images are in the camera's frame
``camera`` (OpenCV's axes, which are Foxglove's image axes), placed in the plane by the
``/tf`` transforms from the latest pose.

Topics and schemas:

- ``/camera/thumbnail`` (``foxglove.CompressedImage``): each ``frame_acquired``'s thumbnail;
- ``/pose/relative``, ``/pose/fused`` (``foxglove.PoseInFrame``): each ``pose_relative``
  that has a pose, each ``pose_fused``;
- ``/track/relative``, ``/track/fused`` (``foxglove.PosesInFrame``): those poses so far (a
  fused pose as it was first estimated: the fusion's later smoothing is not replayed);
- ``/truth/pose``, ``/truth/track``: the same of ``truth_pose`` (simulated flights only);
- ``/tf`` (``foxglove.FrameTransform``): ``flight_plane`` to ``camera``, from the fused pose
  once the fusion runs, from the relative one before;
- ``/log`` (``foxglove.Log``): each ``fault``.

A track holds at most ``track_max_poses`` poses (evenly thinned, the first and the last
kept) and is published every ``track_every`` poses and at :meth:`FoxgloveView.finish`, so a
long flight's record does not grow with the square of its length. The schemas are written
here from Foxglove's published definitions (``foxglove/schemas``, ``schemas/jsonschema``).
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np

from ilp.errors import InputError
from ilp.messages.base import CameraPose
from ilp.messages.telemetry import FRAME_ID_CAMERA, Fault, FrameAcquired, PoseFused, PoseRelative
from ilp.messages.truth import TruthPose
from ilp.messages.wire import Message

__all__ = [
    "FOXGLOVE_SCHEMAS",
    "FRAME_ID_FLIGHT_PLANE",
    "TOPICS",
    "FoxgloveMessage",
    "FoxgloveView",
    "log_time_ns",
]

FRAME_ID_FLIGHT_PLANE = "flight_plane"
"""Foxglove's name of the flight plane (``ilp.mars.FlightFrame``): x east, y north, z up, m."""

_UNIX_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
#: Foxglove's log levels of the faults' severities.
_LOG_LEVEL = {"info": 2, "warning": 3, "error": 4, "fatal": 5}


def log_time_ns(epoch_utc: datetime, t_s: float) -> int:
    """Nanoseconds since the Unix epoch of flight time ``t_s`` (MCAP's and Foxglove's time).

    Raises
    ------
    InputError
        If ``epoch_utc`` has no time zone, ``t_s`` is not finite, or the time is before 1970.
    """
    if epoch_utc.tzinfo is None:
        raise InputError("epoch_utc needs a time zone")
    if not np.isfinite(t_s):
        raise InputError(f"t_s must be finite, got {t_s}")
    d = epoch_utc - _UNIX_EPOCH
    ns = (d.days * 86_400 + d.seconds) * 1_000_000_000 + d.microseconds * 1000
    ns += round(t_s * 1e9)
    if ns < 0:
        raise InputError(f"flight time {t_s} s after {epoch_utc.isoformat()} is before 1970")
    return ns


# ---------------------------------------------------------------------- schemas


def _object(title: str, properties: dict[str, Any], **extra: Any) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": properties,
        "required": list(properties),
        **extra,
    }


def _time_schema() -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }


def _vector3_schema() -> dict[str, Any]:
    return _object("foxglove.Vector3", {k: {"type": "number"} for k in "xyz"})


def _quaternion_schema() -> dict[str, Any]:
    return _object("foxglove.Quaternion", {k: {"type": "number"} for k in "xyzw"})


def _pose_schema() -> dict[str, Any]:
    return _object(
        "foxglove.Pose", {"position": _vector3_schema(), "orientation": _quaternion_schema()}
    )


def _schemas() -> dict[str, dict[str, Any]]:
    string = {"type": "string"}
    return {
        "foxglove.CompressedImage": _object(
            "foxglove.CompressedImage",
            {
                "timestamp": _time_schema(),
                "frame_id": string,
                "data": {"type": "string", "contentEncoding": "base64"},
                "format": string,
            },
            description="A compressed image",
        ),
        "foxglove.PoseInFrame": _object(
            "foxglove.PoseInFrame",
            {"timestamp": _time_schema(), "frame_id": string, "pose": _pose_schema()},
            description="A timestamped pose for an object or reference frame in 3D space",
        ),
        "foxglove.PosesInFrame": _object(
            "foxglove.PosesInFrame",
            {
                "timestamp": _time_schema(),
                "frame_id": string,
                "poses": {"type": "array", "items": _pose_schema()},
            },
            description="An array of timestamped poses for an object or reference frame",
        ),
        "foxglove.FrameTransform": _object(
            "foxglove.FrameTransform",
            {
                "timestamp": _time_schema(),
                "parent_frame_id": string,
                "child_frame_id": string,
                "translation": _vector3_schema(),
                "rotation": _quaternion_schema(),
            },
            description="A transform between two reference frames in 3D space",
        ),
        "foxglove.Log": _object(
            "foxglove.Log",
            {
                "timestamp": _time_schema(),
                "level": {
                    "title": "foxglove.LogLevel",
                    "oneOf": [
                        {"title": name, "const": code}
                        for code, name in enumerate(
                            ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL")
                        )
                    ],
                },
                "message": string,
                "name": string,
                "file": string,
                "line": {"type": "integer", "minimum": 0},
            },
            description="A log message",
        ),
    }


FOXGLOVE_SCHEMAS: Mapping[str, Mapping[str, Any]] = _schemas()
"""The JSON schemas of the Foxglove messages written, by schema name."""

TOPICS: Mapping[str, str] = {
    "/camera/thumbnail": "foxglove.CompressedImage",
    "/pose/relative": "foxglove.PoseInFrame",
    "/pose/fused": "foxglove.PoseInFrame",
    "/truth/pose": "foxglove.PoseInFrame",
    "/track/relative": "foxglove.PosesInFrame",
    "/track/fused": "foxglove.PosesInFrame",
    "/truth/track": "foxglove.PosesInFrame",
    "/tf": "foxglove.FrameTransform",
    "/log": "foxglove.Log",
}
"""Each Foxglove topic and its schema."""


# ---------------------------------------------------------------------- messages


@dataclass(frozen=True)
class FoxgloveMessage:
    """One Foxglove message: its topic, schema, time and JSON content.

    Attributes
    ----------
    topic : str
        One of :data:`TOPICS`.
    schema_name : str
        Its schema (a key of :data:`FOXGLOVE_SCHEMAS`).
    log_time_ns : int
        Nanoseconds since the Unix epoch.
    payload : dict
        The message, JSON-ready.
    """

    topic: str
    schema_name: str
    log_time_ns: int
    payload: dict[str, Any]

    def json_bytes(self) -> bytes:
        """The payload as compact UTF-8 JSON."""
        return json.dumps(self.payload, separators=(",", ":"), allow_nan=False).encode("utf-8")


def _timestamp(ns: int) -> dict[str, int]:
    sec, nsec = divmod(ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _pose_json(pose: CameraPose, digits: int | None = None) -> dict[str, Any]:
    p = pose.p_cam_in_world_m
    w, x, y, z = pose.q_world_from_cam_wxyz
    if digits is not None:  # tracks are for display: millimetres and 1e-7 are plenty
        p = (round(p[0], 3), round(p[1], 3), round(p[2], 3))
        w, x, y, z = (round(v, digits) for v in (w, x, y, z))
    return {
        "position": {"x": p[0], "y": p[1], "z": p[2]},
        "orientation": {"x": x, "y": y, "z": z, "w": w},
    }


@dataclass
class _Track:
    """The poses of one track so far and how many arrived since it was last published."""

    topic: str
    poses: list[CameraPose] = field(default_factory=list)
    unpublished: int = 0
    last_ns: int = 0


class FoxgloveView:
    """Turns a flight's ILP messages into Foxglove messages, in the order they are published.

    Parameters
    ----------
    epoch_utc : datetime
        The flight's epoch (``t_s = 0``), zoned.
    track_every : int
        Publish each track every this many poses (at least 1).
    track_max_poses : int
        The most poses a track message holds (at least 2).

    Raises
    ------
    InputError
        For an epoch without a time zone or bad track settings.
    """

    def __init__(
        self, epoch_utc: datetime, *, track_every: int = 1, track_max_poses: int = 200
    ) -> None:
        log_time_ns(epoch_utc, 0.0)  # checks the epoch
        if isinstance(track_every, bool) or not isinstance(track_every, int) or track_every < 1:
            raise InputError(f"track_every must be an integer >= 1, got {track_every!r}")
        if (
            isinstance(track_max_poses, bool)
            or not isinstance(track_max_poses, int)
            or track_max_poses < 2
        ):
            raise InputError(f"track_max_poses must be an integer >= 2, got {track_max_poses!r}")
        self.epoch_utc = epoch_utc
        self.track_every = track_every
        self.track_max_poses = track_max_poses
        self._tracks = {
            name: _Track(topic)
            for name, topic in (
                ("relative", "/track/relative"),
                ("fused", "/track/fused"),
                ("truth", "/truth/track"),
            )
        }
        self._fused_seen = False

    def convert(self, message: Message) -> list[FoxgloveMessage]:
        """The Foxglove messages that show ``message`` (none for most kinds)."""
        ns = log_time_ns(self.epoch_utc, message.t_s)
        if isinstance(message, FrameAcquired):
            th = message.thumbnail
            payload = {
                "timestamp": _timestamp(ns),
                "frame_id": FRAME_ID_CAMERA,
                "data": base64.b64encode(th.data).decode("ascii"),
                "format": th.format,
            }
            return [FoxgloveMessage("/camera/thumbnail", "foxglove.CompressedImage", ns, payload)]
        if isinstance(message, PoseRelative):
            if message.pose is None:
                return []
            out = self._pose("/pose/relative", "relative", message.pose, ns)
            if not self._fused_seen:
                out.append(self._transform(message.pose, ns))
            return out
        if isinstance(message, PoseFused):
            self._fused_seen = True
            return [
                *self._pose("/pose/fused", "fused", message.pose, ns),
                self._transform(message.pose, ns),
            ]
        if isinstance(message, TruthPose):
            return self._pose("/truth/pose", "truth", message.pose, ns)
        if isinstance(message, Fault):
            where = "" if message.frame is None else f" (frame {message.frame})"
            log: dict[str, Any] = {
                "timestamp": _timestamp(ns),
                "level": _LOG_LEVEL[message.severity],
                "message": f"{message.code}{where}: {message.message}",
                "name": "ilp",
                "file": "",
                "line": 0,
            }
            return [FoxgloveMessage("/log", "foxglove.Log", ns, log)]
        return []

    def finish(self) -> list[FoxgloveMessage]:
        """The tracks with poses not yet published, stamped at their last pose (call once
        the flight is over)."""
        return [self._track_message(t) for t in self._tracks.values() if t.unpublished]

    def _pose(self, topic: str, track: str, pose: CameraPose, ns: int) -> list[FoxgloveMessage]:
        payload = {
            "timestamp": _timestamp(ns),
            "frame_id": FRAME_ID_FLIGHT_PLANE,
            "pose": _pose_json(pose),
        }
        out = [FoxgloveMessage(topic, "foxglove.PoseInFrame", ns, payload)]
        t = self._tracks[track]
        t.poses.append(pose)
        t.last_ns = ns
        t.unpublished += 1
        if t.unpublished >= self.track_every or len(t.poses) == 1:
            out.append(self._track_message(t))
        return out

    def _track_message(self, t: _Track) -> FoxgloveMessage:
        n = len(t.poses)
        keep: list[int] = list(range(n))
        if n > self.track_max_poses:
            thinned = np.round(np.linspace(0, n - 1, self.track_max_poses)).astype(int)
            keep = [int(k) for k in np.unique(thinned)]
        payload = {
            "timestamp": _timestamp(t.last_ns),
            "frame_id": FRAME_ID_FLIGHT_PLANE,
            "poses": [_pose_json(t.poses[k], digits=7) for k in keep],
        }
        t.unpublished = 0
        return FoxgloveMessage(t.topic, "foxglove.PosesInFrame", t.last_ns, payload)

    def _transform(self, pose: CameraPose, ns: int) -> FoxgloveMessage:
        p = _pose_json(pose)
        payload = {
            "timestamp": _timestamp(ns),
            "parent_frame_id": FRAME_ID_FLIGHT_PLANE,
            "child_frame_id": FRAME_ID_CAMERA,
            "translation": p["position"],
            "rotation": p["orientation"],
        }
        return FoxgloveMessage("/tf", "foxglove.FrameTransform", ns, payload)
