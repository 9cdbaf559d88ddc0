"""The one protocol between gondola and ground: typed telemetry and commands.

Every message is a frozen pydantic model with an envelope (``kind``, ``version``, ``seq``,
``t_s``; :mod:`ilp.messages.base`), encoded as JSON by :func:`encode` and read back by
:func:`decode`, which refuses other versions, unknown kinds and malformed content with a
:class:`MessageError` naming the field. Telemetry is in :mod:`ilp.messages.telemetry`,
commands and uplinks in :mod:`ilp.messages.commands`, the simulator's truth in
:mod:`ilp.messages.truth`, the unions and the publisher interface in
:mod:`ilp.messages.wire`; docs/messages.md lists them.

This is a domain package: it imports pydantic, numpy and ``ilp.errors`` only (``ilp.orbit``
too, inside :meth:`CommsWindowsUplink.comms_config`).

Examples
--------
>>> from ilp.messages import StartCommand, decode, encode
>>> data = encode(StartCommand(seq=0, t_s=0.0, command_id=7))
>>> decode(data).command_id
7
"""

from ilp.messages.base import (
    MESSAGES_VERSION,
    CameraPose,
    Envelope,
    MessageError,
    matrix_from_quaternion,
    quaternion_from_matrix,
)
from ilp.messages.commands import (
    CameraModelUplink,
    CommandBase,
    CommandKind,
    CommsWindow,
    CommsWindowsUplink,
    FixedWindowsRule,
    PauseCommand,
    PeriodicWindowsRule,
    PredictedPassesRule,
    RouteUplink,
    StartCommand,
    StopCommand,
    TerrainReferenceUplink,
    TrajectoryForecastUplink,
)
from ilp.messages.telemetry import (
    FRAME_ID_CAMERA,
    MAX_TRACKED_POINTS,
    AbsoluteFixAttempt,
    Ack,
    DemTileUpdated,
    Fault,
    FrameAcquired,
    PassEnded,
    PassStarted,
    PoseFused,
    PoseRelative,
    ProductReceived,
    RichnessAssessed,
    StoreOccupancy,
    Thumbnail,
    TimeBudget,
)
from ilp.messages.truth import TruthPose
from ilp.messages.wire import (
    COMMAND_KINDS,
    MAX_MESSAGE_BYTES,
    MESSAGE_TYPES,
    SIMULATOR_KINDS,
    TELEMETRY_KINDS,
    Broadcast,
    Command,
    Feed,
    Message,
    Publisher,
    Telemetry,
    decode,
    encode,
    message_json_schema,
)

__all__ = [
    "COMMAND_KINDS",
    "FRAME_ID_CAMERA",
    "MAX_MESSAGE_BYTES",
    "MAX_TRACKED_POINTS",
    "MESSAGES_VERSION",
    "MESSAGE_TYPES",
    "SIMULATOR_KINDS",
    "TELEMETRY_KINDS",
    "AbsoluteFixAttempt",
    "Ack",
    "Broadcast",
    "CameraModelUplink",
    "CameraPose",
    "Command",
    "CommandBase",
    "CommandKind",
    "CommsWindow",
    "CommsWindowsUplink",
    "DemTileUpdated",
    "Envelope",
    "Fault",
    "Feed",
    "FixedWindowsRule",
    "FrameAcquired",
    "Message",
    "MessageError",
    "PassEnded",
    "PassStarted",
    "PauseCommand",
    "PeriodicWindowsRule",
    "PoseFused",
    "PoseRelative",
    "PredictedPassesRule",
    "ProductReceived",
    "Publisher",
    "RichnessAssessed",
    "RouteUplink",
    "StartCommand",
    "StopCommand",
    "StoreOccupancy",
    "Telemetry",
    "TerrainReferenceUplink",
    "Thumbnail",
    "TimeBudget",
    "TrajectoryForecastUplink",
    "TruthPose",
    "decode",
    "encode",
    "matrix_from_quaternion",
    "message_json_schema",
    "quaternion_from_matrix",
]
