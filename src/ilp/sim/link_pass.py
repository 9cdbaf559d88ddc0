"""The pass player: one relay pass of the link protocol played in simulated time.

:func:`run_pass` carries the frames of the gondola's
:class:`~ilp.onboard.downlink.sender.Sender` and the ground's
:class:`~ilp.ground.receiver.Receiver` over a :class:`LinkChannel` (the simulator's
:class:`ilp.sim.channel.Channel`, or :class:`IdealChannel`), with air time at the pass's data
rates, turnarounds and the pass's end (:class:`PassWindow`, :class:`LinkTiming`), and returns a
:class:`PassReport`. The simulator flies both ends, so this is where they meet; the protocol
itself is :mod:`ilp.link`'s.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Protocol

from ilp.errors import InputError
from ilp.ground.receiver import Receiver
from ilp.link import Direction
from ilp.onboard.downlink.sender import Sender

__all__ = ["IdealChannel", "LinkChannel", "LinkTiming", "PassReport", "PassWindow", "run_pass"]


# --------------------------------------------------------------------------- the channel


class LinkChannel(Protocol):
    """What :func:`run_pass` needs of a channel (``ilp.sim.channel.Channel`` is one)."""

    def begin_pass(self, start_s: float, end_s: float) -> float:
        """Start a pass planned for ``[start_s, end_s]``; return when the link really ends."""
        ...

    def transmit(
        self, frame: bytes, t_s: float, duration_s: float, direction: Direction
    ) -> bytes | None:
        """The frame as it arrives (possibly with flipped bits), or None if it is lost."""
        ...


class IdealChannel:
    """A channel that delivers every frame intact and never cuts a pass."""

    def begin_pass(self, start_s: float, end_s: float) -> float:
        """The pass ends when planned."""
        return end_s

    def transmit(
        self, frame: bytes, t_s: float, duration_s: float, direction: Direction
    ) -> bytes | None:
        """The frame, unchanged."""
        return frame


# --------------------------------------------------------------------------- a pass


@dataclass(frozen=True)
class PassWindow:
    """A pass: the usable time span and the link's data rates.

    Parameters
    ----------
    start_s, end_s : float
        Start and end of the pass, in seconds of simulated time.
    rate_bps : callable (t_s) -> float
        Sender-to-receiver data rate at time ``t_s`` (adaptive rate), in bit/s.
    reply_rate_bps : callable (t_s) -> float, optional
        Receiver-to-sender rate; the same as ``rate_bps`` if not given.
    """

    start_s: float
    end_s: float
    rate_bps: Callable[[float], float]
    reply_rate_bps: Callable[[float], float] | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_s) and math.isfinite(self.end_s)):
            raise InputError(f"PassWindow: times must be finite, got {self.start_s}, {self.end_s}")
        if self.end_s < self.start_s:
            raise InputError(f"PassWindow: end_s {self.end_s} is before start_s {self.start_s}")

    @staticmethod
    def constant(
        start_s: float, end_s: float, rate_bps: float, reply_bps: float | None = None
    ) -> PassWindow:
        """A pass at fixed rates."""
        reply = rate_bps if reply_bps is None else reply_bps
        return PassWindow(start_s, end_s, lambda t: rate_bps, lambda t: reply)


@dataclass(frozen=True)
class LinkTiming:
    """Timing of the half-duplex link.

    Parameters
    ----------
    turnaround_s : float
        Time from the end of one side's burst to the start of the other's: the one-way light
        time plus the radio's transmit/receive switch and the acquisition of the carrier.
    reply_timeout_s : float
        How long the sender waits for a reply that does not come before its next burst.
    burst_s : float
        Air time of a sender burst at the current rate (data frames fill it).
    frame_overhead_bytes : int
        Bytes on the air per frame outside the frame itself (the attached sync marker).
    """

    turnaround_s: float = 0.05
    reply_timeout_s: float = 0.25
    burst_s: float = 2.0
    frame_overhead_bytes: int = 4

    def __post_init__(self) -> None:
        if not (self.turnaround_s >= 0 and self.reply_timeout_s > 0 and self.burst_s > 0):
            raise InputError(
                "LinkTiming: turnaround_s must be >= 0, reply_timeout_s and burst_s > 0, got "
                f"{self.turnaround_s}, {self.reply_timeout_s}, {self.burst_s}"
            )
        if self.frame_overhead_bytes < 0:
            raise InputError(
                f"LinkTiming.frame_overhead_bytes must be >= 0, got {self.frame_overhead_bytes}"
            )


@dataclass(frozen=True)
class PassReport:
    """What happened in one pass.

    Attributes
    ----------
    start_s, end_s : float
        Start of the pass and when the link stopped being used.
    link_end_s : float
        When the channel ended the link (earlier than planned if the pass was cut).
    cut_short : bool
        The channel cut the pass before its planned end while work was left.
    completed : bool
        The sender finished its work list and the session was closed.
    bytes_offered : int
        Payload bytes sent in ``DATA`` frames (retransmissions included).
    goodput_bytes : int
        New product bytes the receiver persisted.
    air_bytes_to_receiver, air_bytes_to_sender : int
        Bytes on the air each way, sync markers included, frames cut by the end included.
    frames_sent, frames_lost, frames_corrupt : dict of str to int
        Per direction; corrupt frames arrived with flipped bits.
    rejected : dict of str to int
        Frames dropped by either endpoint this pass, by reason.
    retransmitted_frames, retransmitted_bytes : int
        ``DATA`` frames (bytes) that repeated bytes sent earlier in the session.
    confirmed : tuple of str
        Products confirmed this pass.
    turns : int
        Sender bursts.
    hails : int
        Hails sent (more than one: a session was lost and re-opened).
    commands_executed : int
        Commands the sender executed (repeats of one command id not counted).
    dropped : dict of str to str
        Products the sender dropped this pass, with why (``"cancelled"``, ``"refused"``).
    """

    start_s: float
    end_s: float
    link_end_s: float
    cut_short: bool
    completed: bool
    bytes_offered: int
    goodput_bytes: int
    air_bytes_to_receiver: int
    air_bytes_to_sender: int
    frames_sent: dict[str, int]
    frames_lost: dict[str, int]
    frames_corrupt: dict[str, int]
    rejected: dict[str, int]
    retransmitted_frames: int
    retransmitted_bytes: int
    confirmed: tuple[str, ...]
    turns: int
    hails: int
    commands_executed: int
    dropped: dict[str, str]

    @property
    def time_used_s(self) -> float:
        """Seconds of the pass used."""
        return self.end_s - self.start_s

    @property
    def efficiency(self) -> float:
        """Goodput bytes over all bytes on the air (both ways)."""
        air = self.air_bytes_to_receiver + self.air_bytes_to_sender
        return self.goodput_bytes / air if air else 0.0


def _rate(fn: Callable[[float], float], t: float) -> float:
    r = float(fn(t))
    if not (math.isfinite(r) and r > 0):
        raise InputError(f"PassWindow: data rate at t = {t:.3f} s must be positive, got {r}")
    return r


def run_pass(
    sender: Sender,
    receiver: Receiver,
    channel: LinkChannel,
    window: PassWindow,
    timing: LinkTiming | None = None,
) -> PassReport:
    """Simulate one pass: hail, then bursts and replies until done or the link ends.

    A frame of ``L`` bytes takes ``(L + frame_overhead_bytes) * 8 / rate`` seconds on the air;
    a frame still on the air when the link ends is lost. Each side's turn starts
    ``turnaround_s`` after the other's last frame; a sender whose poll goes unanswered waits
    ``reply_timeout_s``.

    Parameters
    ----------
    sender, receiver : Sender, Receiver
        The endpoints; the sender holds the pass's work list.
    channel : LinkChannel
        Loss, bit errors and the pass's real end.
    window : PassWindow
        The planned pass and its rates.
    timing : LinkTiming, optional
        Turnaround, timeout, burst length, per-frame overhead.

    Returns
    -------
    PassReport
    """
    timing = timing or LinkTiming()
    reply_fn = window.reply_rate_bps or window.rate_bps
    link_end = min(float(channel.begin_pass(window.start_s, window.end_s)), window.end_s)
    s_rej0, r_rej0 = sender.rejected.copy(), receiver.rejected.copy()
    s_st0, r_st0 = sender.stats.copy(), receiver.stats.copy()
    sender.begin_pass()
    receiver.begin_pass()
    sent = {"to_receiver": 0, "to_sender": 0}
    lost = {"to_receiver": 0, "to_sender": 0}
    corrupt = {"to_receiver": 0, "to_sender": 0}
    air = {"to_receiver": 0, "to_sender": 0}
    t = window.start_s
    turns = 0

    def send(
        frames: Iterable[bytes], direction: Direction, rate_fn: Callable[[float], float]
    ) -> int:
        """Put frames on the air until done or the link ends; -1 if it ended."""
        nonlocal t
        sink = receiver.receive if direction == "to_receiver" else sender.receive
        count = 0
        for f in frames:
            count += 1
            dur = (len(f) + timing.frame_overhead_bytes) * 8.0 / _rate(rate_fn, t)
            sent[direction] += 1
            if t + dur > link_end:
                air[direction] += int((link_end - t) / dur * (len(f) + timing.frame_overhead_bytes))
                lost[direction] += 1
                t = link_end
                return -1
            got = channel.transmit(f, t, dur, direction)
            t += dur
            air[direction] += len(f) + timing.frame_overhead_bytes
            if got is None:
                lost[direction] += 1
                continue
            if got != f:
                corrupt[direction] += 1
            sink(got)
        return count

    while t < link_end and not sender.closed:
        budget = int(_rate(window.rate_bps, t) * timing.burst_s / 8)
        n_sent = send(sender.burst(budget), "to_receiver", window.rate_bps)
        if n_sent == 0:
            break
        turns += 1
        if n_sent < 0:
            break
        t += timing.turnaround_s
        if t >= link_end:
            break
        replies = receiver.reply()
        if not replies:
            t += timing.reply_timeout_s
            continue
        if send(replies, "to_sender", reply_fn) < 0:
            break
        t += timing.turnaround_s
    # Whatever arrived is on disk before the pass is reported (the ground's end of a pass).
    receiver.flush()
    s_st = sender.stats - s_st0
    r_st = receiver.stats - r_st0
    rejected = (sender.rejected - s_rej0) + (receiver.rejected - r_rej0)
    return PassReport(
        start_s=window.start_s,
        end_s=min(t, link_end),
        link_end_s=link_end,
        cut_short=link_end < window.end_s and not sender.done,
        completed=sender.closed,
        bytes_offered=s_st["data_bytes"],
        goodput_bytes=r_st["goodput_bytes"],
        air_bytes_to_receiver=air["to_receiver"],
        air_bytes_to_sender=air["to_sender"],
        frames_sent=dict(sent),
        frames_lost=dict(lost),
        frames_corrupt=dict(corrupt),
        rejected=dict(rejected),
        retransmitted_frames=s_st["retransmitted_frames"],
        retransmitted_bytes=s_st["retransmitted_bytes"],
        confirmed=tuple(sender.confirmed_this_pass),
        turns=turns,
        hails=s_st["hails"],
        commands_executed=s_st["commands_executed"],
        dropped=dict(sender.dropped),
    )
