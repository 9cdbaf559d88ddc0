"""The gondola's commands: start, pause and stop of the frame loop, and the uplinks.

Commands arrive on any thread (the gondola link's, :mod:`ilp.onboard.gondola_link`) and are
queued by :meth:`FlightControl.submit`; the frame loop takes them between two frames at
:meth:`FlightControl.checkpoint`, in the order they came, and answers each with an ``ack``
on the gondola's own feed (so every message of the gondola is published from the loop's
thread, numbered in order). A pause holds the loop inside the checkpoint until a start or a
stop comes. A command id is used once: a second command with it is refused.

The uplinks (camera model, terrain reference, comms windows, route, trajectory forecast) are
the flight's to apply: the checkpoint hands each to the ``apply`` the loop gives, which
returns why it refuses it, or ``None`` once it is applied.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Literal

from ilp.messages import Ack, Command, Feed, PauseCommand, StartCommand, StopCommand

__all__ = ["FlightControl", "LoopState"]

LoopState = Literal["holding", "running", "paused", "stopped", "ended"]
"""Where the frame loop is: ``holding`` for its first start, ``running``, ``paused``,
``stopped`` (a stop came: the loop ends after this frame), ``ended`` (the loop is over:
commands are refused)."""

#: Commands queued and not yet taken, at most (more are refused at once).
_QUEUE_MAX = 1024
#: The loop's state after each of the commands that move it.
_AFTER: dict[str, LoopState] = {"start": "running", "pause": "paused", "stop": "stopped"}
#: Longest wait between two looks at the queue while held, seconds.
_HOLD_POLL_S = 0.5


class FlightControl:
    """The frame loop's commands.

    Parameters
    ----------
    hold : bool
        Wait for a start command before the first frame (``holding``); otherwise the loop
        starts ``running``.
    """

    def __init__(self, hold: bool = False) -> None:
        self._lock = threading.Condition()
        self._queue: deque[Command] = deque()
        self._state: LoopState = "holding" if hold else "running"
        self._used: set[int] = set()
        #: Refusals decided on the link's thread (queue full, loop over), acked at the next
        #: checkpoint: (command, reason).
        self._late: list[tuple[Command, str]] = []

    @property
    def state(self) -> LoopState:
        """The loop's state now."""
        with self._lock:
            return self._state

    @property
    def waiting(self) -> int:
        """Commands queued and not yet taken."""
        with self._lock:
            return len(self._queue)

    def submit(self, command: Command) -> None:
        """Queue a command (any thread)."""
        with self._lock:
            if self._state == "ended":
                self._late.append((command, "the frame loop has ended"))
            elif len(self._queue) >= _QUEUE_MAX:
                self._late.append((command, f"more than {_QUEUE_MAX} commands are waiting"))
            else:
                self._queue.append(command)
            self._lock.notify_all()

    def checkpoint(
        self, feed: Feed, t_s: float, apply: Callable[[Command], str | None] | None = None
    ) -> bool:
        """Take the commands waiting, answering each on ``feed``; hold while paused.

        Parameters
        ----------
        feed : Feed
            The gondola's feed: each command's ``ack`` is published there.
        t_s : float
            Flight time of the acks, seconds (the loop's clock: it does not move while held).
        apply : callable, optional
            Applies an uplink: returns why it refuses it, or ``None`` once applied. Without
            it every uplink is refused.

        Returns
        -------
        bool
            Whether the loop goes on (False after a stop).
        """
        while True:
            with self._lock:
                taken = list(self._queue)
                self._queue.clear()
                late, self._late = self._late, []
            for command, reason in late:
                self._ack(feed, t_s, command, reason)
            for command in taken:
                self._ack(feed, t_s, command, self._take(command, apply))
            with self._lock:
                if self._state in ("running", "stopped", "ended"):
                    return self._state == "running"
                if not self._queue and not self._late:
                    self._lock.wait(_HOLD_POLL_S)

    def end(self, feed: Feed, t_s: float) -> None:
        """The loop is over: refuse what waits, and every command from now on (acked at
        :meth:`flush`)."""
        with self._lock:
            taken = list(self._queue)
            self._queue.clear()
            self._state = "ended"
        for command in taken:
            self._ack(feed, t_s, command, "the frame loop has ended")
        self.flush(feed, t_s)

    def flush(self, feed: Feed, t_s: float) -> None:
        """Answer the commands refused since the last checkpoint (after :meth:`end`)."""
        with self._lock:
            late, self._late = self._late, []
        for command, reason in late:
            self._ack(feed, t_s, command, reason)

    def _take(self, command: Command, apply: Callable[[Command], str | None] | None) -> str | None:
        """Act on one command: why it is refused, or None."""
        if command.command_id in self._used:
            return f"command id {command.command_id} was used already"
        self._used.add(command.command_id)
        if isinstance(command, StartCommand | PauseCommand | StopCommand):
            with self._lock:
                if self._state == "stopped":
                    return "the frame loop is stopping"
                self._state = _AFTER[command.kind]
            return None
        if apply is None:
            return f"this gondola takes no {command.kind} uplink"
        return apply(command)

    @staticmethod
    def _ack(feed: Feed, t_s: float, command: Command, reason: str | None) -> None:
        feed.publish(
            Ack(
                seq=feed.seq,
                t_s=t_s,
                command_id=command.command_id,
                command_kind=command.kind,
                accepted=reason is None,
                reason=reason,
            )
        )
