"""The simulator's messages: truth, which no gondola ever sends.

A simulated flight records the true pose of each frame beside the telemetry so that a replay
can show both; the flight software never sees these (``ilp.onboard`` does not build them) and
a gondola's link must never carry them.
"""

from __future__ import annotations

from typing import Literal

from ilp.messages.base import CameraPose, Envelope, NonNegativeInt

__all__ = ["TruthPose"]


class TruthPose(Envelope):
    """The simulator's true pose of a frame (``t_s`` is the frame's time).

    Attributes
    ----------
    frame : int
        The frame.
    pose : CameraPose
        The camera's true pose in the flight plane.
    """

    kind: Literal["truth_pose"] = "truth_pose"
    frame: NonNegativeInt
    pose: CameraPose
