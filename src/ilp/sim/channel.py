"""The simulated relay channel: bit errors, drop-outs and passes cut short.

:class:`Channel` implements ``ilp.sim.link_pass.LinkChannel``:

* independent bit errors at a bit error rate: the number of flipped bits in a frame of ``L``
  bits is drawn from Binomial(L, BER) and that many distinct bit positions are flipped in the
  frame's bytes, so the receiver's CRC-32 sees real corruption;
* drop-outs from a continuous-time Gilbert–Elliott channel: the link alternates between a good
  state and a bad state with exponentially distributed sojourns (means ``mean_good_s`` and
  ``mean_dropout_s``); in the bad state nothing gets through (a fade or an obstruction), so a
  frame on the air during any part of a bad interval is lost;
* a pass cut short: with probability ``cut_probability`` the pass ends at a uniformly drawn
  time inside its planned span (loss of lock, an early set below the horizon).

Every draw comes from the ``rng`` given at construction, so a seed fixes the channel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ilp import _validate as check
from ilp.link import Direction

__all__ = ["Channel", "ChannelConfig", "ChannelStats"]


@dataclass(frozen=True)
class ChannelConfig:
    """Impairments of the channel.

    Parameters
    ----------
    ber : float
        Bit error rate of the sender-to-receiver direction, 0 .. 0.5.
    reply_ber : float, optional
        Bit error rate of the receiver-to-sender direction; ``ber`` if not given.
    mean_good_s : float
        Mean time between drop-outs, in seconds (``inf``: none).
    mean_dropout_s : float
        Mean length of a drop-out, in seconds.
    cut_probability : float
        Probability that a pass ends at a random time before its planned end.
    """

    ber: float = 0.0
    reply_ber: float | None = None
    mean_good_s: float = math.inf
    mean_dropout_s: float = 0.0
    cut_probability: float = 0.0

    def __post_init__(self) -> None:
        for name in ("ber", "reply_ber"):
            v = getattr(self, name)
            if v is not None:
                check.in_range(f"ChannelConfig.{name}", v, 0, 0.5)
        check.positive("ChannelConfig.mean_good_s", self.mean_good_s, allow_inf=True)
        check.non_negative("ChannelConfig.mean_dropout_s", self.mean_dropout_s)
        check.in_range("ChannelConfig.cut_probability", self.cut_probability, 0, 1)

    @property
    def dropout_fraction(self) -> float:
        """Long-run fraction of time in drop-out, ``mean_dropout / (mean_good + mean_dropout)``."""
        if math.isinf(self.mean_good_s) or self.mean_dropout_s == 0:
            return 0.0
        return self.mean_dropout_s / (self.mean_good_s + self.mean_dropout_s)


@dataclass
class ChannelStats:
    """Counts since the channel was made."""

    frames: int = 0
    lost: int = 0
    corrupted: int = 0
    bits: int = 0
    bits_flipped: int = 0
    passes: int = 0
    passes_cut: int = 0


class Channel:
    """A seeded channel with bit errors, Gilbert–Elliott drop-outs and cut passes.

    Parameters
    ----------
    config : ChannelConfig
        The impairments.
    rng : numpy.random.Generator
        The channel's random stream.

    Examples
    --------
    >>> import numpy as np
    >>> ch = Channel(ChannelConfig(ber=0.0), np.random.default_rng(0))
    >>> ch.begin_pass(0.0, 10.0)
    10.0
    >>> ch.transmit(b"abc", 0.0, 0.1, "to_receiver")
    b'abc'
    """

    def __init__(self, config: ChannelConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.stats = ChannelStats()
        self._bad_starts = np.empty(0)
        self._bad_ends = np.empty(0)

    def begin_pass(self, start_s: float, end_s: float) -> float:
        """Draw the pass's drop-outs and its end; return the time the link ends."""
        cfg = self.config
        self.stats.passes += 1
        end = end_s
        if cfg.cut_probability > 0 and self.rng.random() < cfg.cut_probability:
            end = start_s + float(self.rng.random()) * (end_s - start_s)
            self.stats.passes_cut += 1
        starts: list[float] = []
        ends: list[float] = []
        if cfg.dropout_fraction > 0:
            # Start in the stationary distribution, then alternate exponential sojourns.
            t = start_s
            bad = self.rng.random() < cfg.dropout_fraction
            while t < end:
                mean = cfg.mean_dropout_s if bad else cfg.mean_good_s
                dt = float(self.rng.exponential(mean))
                if bad:
                    starts.append(t)
                    ends.append(t + dt)
                t += dt
                bad = not bad
        self._bad_starts = np.asarray(starts, dtype=float)
        self._bad_ends = np.asarray(ends, dtype=float)
        return end

    @property
    def dropouts(self) -> NDArray[np.float64]:
        """The current pass's drop-outs, ndarray of shape (N, 2): start and end, in seconds."""
        return np.column_stack([self._bad_starts, self._bad_ends]).reshape(-1, 2)

    def in_dropout(self, t0_s: float, t1_s: float) -> bool:
        """Whether any drop-out of the current pass overlaps ``[t0_s, t1_s]``."""
        i = int(np.searchsorted(self._bad_ends, t0_s, side="left"))
        return i < self._bad_starts.size and self._bad_starts[i] <= t1_s

    def transmit(
        self, frame: bytes, t_s: float, duration_s: float, direction: Direction
    ) -> bytes | None:
        """The frame as it arrives, or None if a drop-out swallowed it.

        Parameters
        ----------
        frame : bytes
            The frame sent.
        t_s, duration_s : float
            When it starts and how long it is on the air, in seconds.
        direction : {"to_receiver", "to_sender"}
            Which way it travels (the reply direction may have its own BER).
        """
        self.stats.frames += 1
        if self.in_dropout(t_s, t_s + duration_s):
            self.stats.lost += 1
            return None
        ber = self.config.ber
        if direction == "to_sender" and self.config.reply_ber is not None:
            ber = self.config.reply_ber
        nbits = 8 * len(frame)
        self.stats.bits += nbits
        if ber == 0 or nbits == 0:
            return frame
        k = int(self.rng.binomial(nbits, ber))
        if k == 0:
            return frame
        pos = self.rng.choice(nbits, size=k, replace=False)
        buf = np.frombuffer(frame, dtype=np.uint8).copy()
        np.bitwise_xor.at(buf, pos >> 3, (1 << (pos & 7)).astype(np.uint8))
        self.stats.corrupted += 1
        self.stats.bits_flipped += k
        return buf.tobytes()
