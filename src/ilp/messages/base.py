"""The envelope every ILP message shares, the field types messages are built from, and the
message error.

Every message is a frozen pydantic model that forbids unknown fields and any non-finite
number. Its envelope holds

- ``kind``: the message's name, a string literal each model fixes (the discriminator of the
  unions in :mod:`ilp.messages.wire`);
- ``version``: :data:`MESSAGES_VERSION`, the version of the protocol the sender speaks;
- ``seq``: the sender's sequence number, counting from 0 (each sender numbers its own
  messages: the gondola its telemetry, the ground its commands);
- ``t_s``: the flight time of the message, seconds since the flight's epoch (the scenario's
  start time in simulation; the release in flight).

Frames and units follow ``docs/architecture.md``: positions are in the flight plane (x east,
y north, z up, metres); a camera pose is its position ``p_cam_in_world_m`` and the scalar-first
unit quaternion ``q_world_from_cam_wxyz`` of ``R_world_from_cam``; a pose covariance is 6×6
over ``(dp_x, dp_y, dp_z, dtheta_x, dtheta_y, dtheta_z)``, metres and radians, the rotation
a world-frame rotation vector (``R_true = Exp(dtheta) @ R``), as in
:mod:`ilp.onboard.nav.pose`.
"""

from __future__ import annotations

import base64
import binascii
import math
from datetime import UTC, datetime
from typing import Annotated, Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import (
    AfterValidator,
    AwareDatetime,
    BaseModel,
    ConfigDict,
    Field,
    PlainSerializer,
    PlainValidator,
    WithJsonSchema,
    field_validator,
)

from ilp.errors import InputError

__all__ = [
    "MESSAGES_VERSION",
    "Base64Bytes",
    "Bounds",
    "CameraPose",
    "Covariance2",
    "Covariance6",
    "Envelope",
    "MessageError",
    "MessageModel",
    "NonNegativeFloat",
    "NonNegativeInt",
    "Quaternion",
    "UtcDatetime",
    "Vec2",
    "Vec3",
    "matrix_from_quaternion",
    "quaternion_from_matrix",
]

MESSAGES_VERSION: Final[int] = 1
"""The version of the message protocol. It changes whenever a message's meaning or fields
change in a way an older reader would misread (a field removed, renamed or re-interpreted, a
kind removed); a reader refuses every other version."""

#: Relative tolerance of the symmetry and positive semi-definiteness of covariances.
_COV_TOL = 1e-9
#: Tolerance on the norm of a unit quaternion and on the orthonormality of a rotation.
_UNIT_TOL = 1e-6


class MessageError(InputError):
    """A message that does not validate, or bytes that are not a message.

    The text is one line: the message kind (when known), the dotted field and what is wrong.
    """


# ---------------------------------------------------------------------- field types


def _b64_decode(value: Any) -> bytes:
    if isinstance(value, bytes | bytearray | memoryview):
        return bytes(value)
    if isinstance(value, str):
        try:
            return base64.b64decode(value.encode("ascii"), validate=True)
        except (binascii.Error, UnicodeEncodeError) as exc:
            raise ValueError(f"not standard base64 ({exc})") from None
    raise ValueError(f"expected base64 text or bytes, got {type(value).__name__}")


def _b64_encode(value: bytes) -> str:
    return base64.b64encode(value).decode("ascii")


Base64Bytes = Annotated[
    bytes,
    PlainValidator(_b64_decode),
    PlainSerializer(_b64_encode, return_type=str, when_used="json"),
    WithJsonSchema({"type": "string", "contentEncoding": "base64"}),
]
"""Bytes, carried in JSON as standard (RFC 4648 §4, padded) base64 text."""


def _utc(value: datetime) -> datetime:
    return value.astimezone(UTC)


UtcDatetime = Annotated[AwareDatetime, AfterValidator(_utc)]
"""A zoned time, normalised to UTC."""

NonNegativeInt = Annotated[int, Field(ge=0)]
NonNegativeFloat = Annotated[float, Field(ge=0.0)]
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


def _bounds(value: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    x0, y0, x1, y1 = value
    if not (x1 >= x0 and y1 >= y0):
        raise ValueError(f"need x_min <= x_max and y_min <= y_max, got {value}")
    return value


Bounds = Annotated[tuple[float, float, float, float], AfterValidator(_bounds)]
"""A rectangle of the flight plane, ``(x_min, y_min, x_max, y_max)``, metres."""


def _unit_quaternion(value: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    norm = math.sqrt(sum(v * v for v in value))
    if abs(norm - 1.0) > _UNIT_TOL:
        raise ValueError(f"not a unit quaternion (norm {norm:.9g})")
    return value


Quaternion = Annotated[tuple[float, float, float, float], AfterValidator(_unit_quaternion)]
"""A unit quaternion, scalar first ``(w, x, y, z)``, its norm 1 to within 1e-6."""


def _covariance(value: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
    c = np.asarray(value, dtype=np.float64)
    scale = float(np.max(np.abs(c))) if c.size else 0.0
    asym = float(np.max(np.abs(c - c.T))) if c.size else 0.0
    if asym > _COV_TOL * max(scale, np.finfo(float).tiny):
        i, j = np.unravel_index(int(np.argmax(np.abs(c - c.T))), c.shape)
        raise ValueError(f"not symmetric: [{i}][{j}] is {c[i, j]!r} but [{j}][{i}] is {c[j, i]!r}")
    eig = np.linalg.eigvalsh(0.5 * (c + c.T))
    if eig[0] < -_COV_TOL * max(float(eig[-1]), np.finfo(float).tiny):
        raise ValueError(f"not positive semi-definite: smallest eigenvalue {eig[0]:.6g}")
    return value


_Row2 = tuple[float, float]
_Row6 = tuple[float, float, float, float, float, float]

Covariance2 = Annotated[tuple[_Row2, _Row2], AfterValidator(_covariance)]
"""A 2×2 covariance (rows of 2), symmetric positive semi-definite."""

Covariance6 = Annotated[
    tuple[_Row6, _Row6, _Row6, _Row6, _Row6, _Row6], AfterValidator(_covariance)
]
"""A 6×6 pose covariance (rows of 6), symmetric positive semi-definite, over
``(dp_x, dp_y, dp_z, dtheta_x, dtheta_y, dtheta_z)`` in metres and radians (world-frame
position and rotation-vector errors)."""


# ---------------------------------------------------------------------- rotations


def quaternion_from_matrix(R: ArrayLike) -> tuple[float, float, float, float]:
    """The scalar-first unit quaternion ``(w, x, y, z)`` of a rotation matrix, ``w >= 0``.

    Parameters
    ----------
    R : array_like of shape (3, 3)
        A rotation matrix (orthonormal to within 1e-6, determinant +1).

    Raises
    ------
    InputError
        If ``R`` is not a finite 3×3 rotation matrix.

    Examples
    --------
    >>> quaternion_from_matrix([[1, 0, 0], [0, -1, 0], [0, 0, -1]])
    (0.0, 1.0, 0.0, 0.0)
    """
    m = np.asarray(R, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise InputError(f"R must be a finite 3x3 matrix, got shape {m.shape}")
    if np.max(np.abs(m.T @ m - np.eye(3))) > _UNIT_TOL or np.linalg.det(m) <= 0.0:
        raise InputError(f"R must be a rotation matrix, got {m.tolist()}")
    # Shepperd's method: divide by the largest of the four candidates (no cancellation),
    # the trace first when positive. Not scipy's Rotation.from_matrix: its quaternions differ
    # from these in the last bits (up to 4.4e-16), which the store's pose products carry at
    # full precision, so the same seed would give other bytes than the recorded flights.
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    v = np.asarray(q) / np.linalg.norm(q)
    if v[0] < 0.0:
        v = -v
    w, x, y, z = (float(c) for c in v)
    return (w, x, y, z)


def matrix_from_quaternion(q_wxyz: ArrayLike) -> NDArray[np.float64]:
    """The rotation matrix of a scalar-first quaternion ``(w, x, y, z)`` (normalised first).

    Raises
    ------
    InputError
        If ``q_wxyz`` is not 4 finite numbers with a non-zero norm.
    """
    q = np.asarray(q_wxyz, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or not np.linalg.norm(q) > 0.0:
        raise InputError(f"q_wxyz must be 4 finite numbers, not all zero, got {q.tolist()}")
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


# ---------------------------------------------------------------------- models


class MessageModel(BaseModel):
    """Base of every message and payload model: immutable, no unknown fields, no NaN or
    infinity in any number."""

    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        allow_inf_nan=False,
        json_schema_serialization_defaults_required=True,
    )


class CameraPose(MessageModel):
    """A camera's pose in the flight plane.

    Attributes
    ----------
    p_cam_in_world_m : (float, float, float)
        Position of the camera's projection centre: x east, y north, z up, metres.
    q_world_from_cam_wxyz : (float, float, float, float)
        ``R_world_from_cam`` (camera axes, OpenCV's, into the flight plane) as a scalar-first
        unit quaternion.
    """

    p_cam_in_world_m: Vec3
    q_world_from_cam_wxyz: Quaternion

    @classmethod
    def from_rotation(cls, R_world_from_cam: ArrayLike, p_cam_in_world: ArrayLike) -> CameraPose:
        """The pose of a rotation matrix and a position (metres).

        Raises
        ------
        InputError
            If ``R_world_from_cam`` is not a rotation or ``p_cam_in_world`` not 3 finite
            numbers.
        """
        p = np.asarray(p_cam_in_world, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise InputError(f"p_cam_in_world must be 3 finite numbers, got {p.tolist()}")
        return cls(
            p_cam_in_world_m=(float(p[0]), float(p[1]), float(p[2])),
            q_world_from_cam_wxyz=quaternion_from_matrix(R_world_from_cam),
        )

    def R_world_from_cam(self) -> NDArray[np.float64]:
        """The rotation matrix of the attitude, (3, 3)."""
        return matrix_from_quaternion(self.q_world_from_cam_wxyz)


class Envelope(MessageModel):
    """The fields every message carries (see the module notes); each message sets ``kind``.

    Attributes
    ----------
    kind : str
        The message's kind (a literal per model).
    version : int
        The protocol version, :data:`MESSAGES_VERSION`.
    seq : int
        The sender's sequence number, from 0.
    t_s : float
        Flight time of the message, seconds since the flight's epoch.
    """

    kind: str
    version: int = MESSAGES_VERSION
    seq: NonNegativeInt
    t_s: float

    @field_validator("version")
    @classmethod
    def _this_version(cls, value: int) -> int:
        if value != MESSAGES_VERSION:
            raise ValueError(
                f"message version {value} is not {MESSAGES_VERSION}, the version this "
                "software speaks"
            )
        return value
