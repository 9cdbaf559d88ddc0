"""What a pass's planner may share: its predicted bytes less the margin it holds back.

Before a relay pass the gondola predicts the bytes the pass will carry (the integral of its
rate profile, ``ilp.orbit.Pass.bytes``) and its downlink planner shares all of them but a
fraction, the margin (the scenario's ``downlink.margin``), kept for retransmissions, the
link's framing and a pass cut short. The same sum serves the planner on board
(``ilp.onboard.downlink.planner.plan_pass``) and the ground's view of a window function
(the shell's comms timeline), so both count a pass's bytes alike.
"""

from __future__ import annotations

from ilp import _validate as check
from ilp.errors import InputError

__all__ = ["plannable_bytes"]


def plannable_bytes(predicted_bytes: int, margin: float) -> int:
    """The bytes a planner shares out of a pass predicted to carry ``predicted_bytes``.

    Parameters
    ----------
    predicted_bytes : int
        The pass's predicted bytes, at least 0.
    margin : float
        The fraction held back, in [0, 1).

    Returns
    -------
    int
        ``int(predicted_bytes * (1 - margin))``: rounded down, never more than predicted.

    Raises
    ------
    InputError
        On negative bytes or a margin outside [0, 1).

    Examples
    --------
    >>> plannable_bytes(1_000_000, 0.15)
    850000
    """
    if predicted_bytes < 0:
        raise InputError(f"predicted_bytes must be >= 0, got {predicted_bytes}")
    check.in_range("margin", margin, 0, 1, high_open=True)
    return int(predicted_bytes * (1.0 - margin))
