"""What a controller knows of the forcing schedule it sent: when it started and when it ends.

A controller sends a schedule with ``header.stamp`` zero ("on arrival"), so that it never
starts in the past, and learns the start from the dynamics node's ``forcing_applied``, which
stamps the schedule's first switch with the time it was made. Poses stamped at or after the end
are then the ones a new plan must start from: in lockstep the dynamics node stops there and
publishes them; without it, the robots have stopped there (zero forcing) by the time they
arrive.

A controller that has no schedule of its own ending at the poses it would plan from (its first
goal, goals changed while a schedule runs, a schedule lost) first sends a *hold*
(:func:`hold_schedule`): zero ``a`` and ``b`` for :data:`HOLD_S`. In lockstep simulated time
stops at the hold's end, so the plan made from the poses there starts exactly where they were,
however long it took to make; without lockstep the robots stand still from there while it is
made. Plain Python, shared by the heading and cell controller nodes.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from bd_ros.core.world.schedule import ForcingSchedule

__all__ = ['SentSchedule', 'hold_schedule', 'HOLD_S']

#: Wall seconds to wait for the dynamics node to start a schedule (its first switch on
#: forcing_applied) before treating it as lost: a schedule it rejected (tighter bounds than the
#: controller's) would otherwise stall the loop.
START_TIMEOUT_S = 5.0
#: Simulated seconds a hold lasts: any positive time stops the clock at its end in lockstep;
#: a millisecond lets the robots diffuse only that long while a plan is made.
HOLD_S = 1e-3


def hold_schedule(third: float) -> ForcingSchedule:
    """A hold: zero ``a`` and ``b`` (no drift, no turn in the averaged model) for
    :data:`HOLD_S`, with ``third`` (the stiffness or rod amplitude in force) unchanged."""
    return ForcingSchedule.from_segments([(HOLD_S, (0.0, 0.0, float(third)))])


@dataclass
class SentSchedule:
    """One schedule as sent: its first forcing and duration, the stamp of the poses it was
    planned from, and (once ``forcing_applied`` shows it) its start."""

    first: tuple[float, float, float]
    duration_ns: int
    from_ns: int
    start_ns: int | None = None
    wall_s: float = field(default_factory=time.monotonic)
    hold: bool = False              # a hold (hold_schedule), not a command

    @classmethod
    def of(cls, schedule: ForcingSchedule, from_ns: int, hold: bool = False) -> 'SentSchedule':
        return cls(tuple(schedule.forcings[0]), schedule.duration_ns, from_ns, hold=hold)

    def on_applied(self, t_ns: int, forcing) -> bool:
        """Take a ``forcing_applied``; True if it is this schedule's start (first seen)."""
        if self.start_ns is None and t_ns >= self.from_ns and tuple(forcing) == self.first:
            self.start_ns = t_ns
            return True
        return False

    def ended_by(self, stamp_ns: int) -> bool:
        """Whether poses stamped ``stamp_ns`` are from at or after the end."""
        return self.start_ns is not None and stamp_ns >= self.start_ns + self.duration_ns

    def lost_by(self, stamp_ns: int) -> bool:
        """Not started although the clock has moved past the poses it was planned from
        (``stamp_ns``, the latest poses' stamp, is later than :attr:`from_ns`) and
        :data:`START_TIMEOUT_S` wall seconds have passed since it was sent.

        Both must hold: in lockstep the dynamics node's clock waits at the poses a schedule
        was planned from until the schedule starts, however long a loaded machine takes to
        deliver it, so a slow delivery never counts as a loss (a plan made twice from the
        same poses would change the run); a schedule the node rejected lets the clock go on
        (at its lockstep time-out, or at once without lockstep).
        """
        return (self.start_ns is None and stamp_ns > self.from_ns
                and time.monotonic() - self.wall_s > START_TIMEOUT_S)

    def executed_s(self, stamp_ns: int) -> float:
        """Simulated seconds of it the robots had felt at ``stamp_ns`` (all of it once it has
        ended; from ``from_ns`` if its start was never seen)."""
        start = self.start_ns if self.start_ns is not None else self.from_ns
        return min(max(stamp_ns - start, 0), self.duration_ns) / 1e9
