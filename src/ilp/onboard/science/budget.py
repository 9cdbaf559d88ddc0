"""The science time budget: how deep the assessment of a frame may go before the next one.

Each level of the assessment (coarse, then deeper ones) has a cost that varies from frame to
frame. :class:`TimeModel` keeps, per level, the recent costs measured on this computer and
predicts a level's cost on the flight computer as a high quantile of them times the
scenario's processor factor (``processor.slowdown``) times a safety margin. :meth:`choose`
takes the deepest level whose predicted cumulative cost fits the time left in the frame
cycle; when not even the first (coarse) level fits, it chooses none and the frame waits for
a cycle with time to spare. A level never measured yet is predicted from its prior.

Hand-written because it is a few lines of bookkeeping specific to this loop.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ilp import _validate as check
from ilp.errors import InputError

__all__ = ["LevelChoice", "TimeModel"]


@dataclass(frozen=True)
class LevelChoice:
    """What :meth:`TimeModel.choose` decided.

    ``levels`` are the levels to run, in order (empty when not even the first fits);
    ``predicted_s`` their predicted cumulative cost on the flight computer; ``time_left_s``
    the time there was.
    """

    levels: tuple[str, ...]
    predicted_s: float
    time_left_s: float


@dataclass
class TimeModel:
    """Per-level cost model on the flight computer.

    Parameters
    ----------
    levels : sequence of str
        The levels, shallowest first.
    priors_s : sequence of float
        Each level's cost on this machine before any is measured.
    slowdown : float
        The flight computer's slowness against this machine (``processor.slowdown``).
    quantile : float
        The quantile of the recent costs that stands for the next one.
    margin : float
        Factor on the prediction (≥ 1).
    window : int
        How many recent costs per level are kept.
    """

    levels: Sequence[str]
    priors_s: Sequence[float]
    slowdown: float = 1.0
    quantile: float = 0.95
    margin: float = 1.2
    window: int = 50
    _costs: dict[str, deque[float]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.levels or len(self.levels) != len(self.priors_s):
            raise InputError(
                f"need one prior per level, got {len(self.levels)} levels and "
                f"{len(self.priors_s)} priors"
            )
        if not all(p > 0 for p in self.priors_s):
            raise InputError(f"priors_s must be positive, got {list(self.priors_s)}")
        if not self.slowdown >= 1.0:
            raise InputError(f"slowdown must be >= 1, got {self.slowdown}")
        if not 0.5 <= self.quantile <= 1.0 or not self.margin >= 1.0 or self.window < 1:
            raise InputError(
                "quantile must be in [0.5, 1], margin >= 1 and window >= 1, got "
                f"{self.quantile}, {self.margin}, {self.window}"
            )
        self._costs = {name: deque(maxlen=self.window) for name in self.levels}

    def record(self, level: str, seconds: float) -> None:
        """A measured cost of ``level`` on this machine (seconds of the step)."""
        if level not in self._costs:
            raise InputError(f"unknown level {level!r}; the levels are {list(self.levels)}")
        check.non_negative(f"{level}: a cost", seconds)
        self._costs[level].append(float(seconds))

    def predict_s(self, level: str) -> float:
        """The predicted cost of ``level`` on the flight computer, seconds."""
        if level not in self._costs:
            raise InputError(f"unknown level {level!r}; the levels are {list(self.levels)}")
        seen = self._costs[level]
        base = (
            float(np.quantile(np.asarray(seen), self.quantile))
            if seen
            else float(self.priors_s[list(self.levels).index(level)])
        )
        return base * self.slowdown * self.margin

    def choose(self, time_left_s: float) -> LevelChoice:
        """The deepest levels whose predicted cumulative cost fits ``time_left_s``."""
        chosen: list[str] = []
        total = 0.0
        for name in self.levels:
            cost = self.predict_s(name)
            if total + cost > time_left_s:
                break
            chosen.append(name)
            total += cost
        return LevelChoice(tuple(chosen), total, float(time_left_s))
