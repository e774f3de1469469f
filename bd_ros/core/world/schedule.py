"""Forcing schedules: piecewise-constant forcings over simulated time, executed exactly.

A schedule is what a controller that plans ahead sends: the forcings ``(a, b, third)`` to
apply and when, as the points of a ``trajectory_msgs/JointTrajectory`` (ros2_control's
``joint_trajectory_controller`` convention). It is **piecewise constant, not interpolated**:

- point ``k``'s forcing holds from its ``time_from_start`` until the next point's;
- the last point's ``time_from_start`` is the schedule's **end**: there it runs out, and the
  forcing goes to zero (``a = b = 0``, the robots stop) or, if the executor holds it, to the
  last point's forcing;
- ``start_ns`` (the message's ``header.stamp``) is on the executor's clock; 0 means "when it
  arrives".

The executor (:class:`~bd_ros.core.world.ticker.DynamicsTicker`) makes every switch at its time,
inside whatever tick it falls in, so a schedule gives the same trajectory at any tick rate.
This module only describes and checks schedules; times are integer nanoseconds.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

from ..model.params import finite_number

__all__ = ['ScheduleError', 'ForcingSchedule', 'joint_names_for', 'SCHEDULE_END_CHOICES']

_NS = 1_000_000_000
#: What a schedule that runs out leaves in force: zero forcing, or its last point's.
SCHEDULE_END_CHOICES = ('zero', 'hold')


class ScheduleError(ValueError):
    """A schedule that cannot be used; the message (one line) says why."""


def joint_names_for(third_name: str) -> tuple[str, str, str]:
    """The joint names of a schedule's three values: ``a``, ``b`` and the third value's
    name (``stiffness`` for a spring robot or a cell, ``rod_amplitude`` for a rod robot)."""
    return ('a', 'b', third_name)


@dataclass(frozen=True)
class ForcingSchedule:
    """A checked schedule: forcings ``(a, b, third)`` from offsets after ``start_ns``.

    Attributes
    ----------
    start_ns : int
        Start on the executor's clock [ns]; 0: when it arrives.
    offsets_ns : tuple of int
        Each point's ``time_from_start`` [ns], strictly increasing from ``>= 0``; the last is
        the end.
    forcings : tuple of (a, b, third)
        Each point's forcing, in the units of the executor (m/s^2, m/s^2, N/m or m).
    """

    start_ns: int
    offsets_ns: tuple[int, ...]
    forcings: tuple[tuple[float, float, float], ...]

    @classmethod
    def from_points(cls, start_ns: int, joint_names: Sequence[str],
                    points: Iterable[tuple[int, Sequence[float]]],
                    expected_names: Sequence[str] = ('a', 'b', 'stiffness')
                    ) -> 'ForcingSchedule':
        """A schedule from ``(time_from_start_ns, positions)`` pairs whose ``positions`` are
        ordered as ``joint_names`` (any order of ``expected_names``). Raises
        :class:`ScheduleError` naming the first problem."""
        names = list(joint_names)
        expected = list(expected_names)
        if sorted(names) != sorted(expected) or len(set(names)) != len(names):
            unknown = [n for n in names if n not in expected]
            what = (f'unknown joint name(s) {unknown}' if unknown
                    else f'joint names {names}')
            raise ScheduleError(f'{what}: a forcing schedule has exactly the joints '
                                f'{expected} (in any order)')
        order = [names.index(n) for n in expected]
        if isinstance(start_ns, bool) or not isinstance(start_ns, int) or start_ns < 0:
            raise ScheduleError(f'start must be a time >= 0 ns, got {start_ns!r}')
        offsets, forcings = [], []
        for k, (t_ns, positions) in enumerate(points):
            positions = list(positions)
            if len(positions) != len(names):
                raise ScheduleError(f'point {k} has {len(positions)} positions for '
                                    f'{len(names)} joint names')
            try:
                values = tuple(finite_number(f'point {k}: {names[i]}', positions[i])
                               for i in order)
            except ValueError as exc:
                raise ScheduleError(f'{exc}') from None
            if isinstance(t_ns, bool) or not isinstance(t_ns, int):
                raise ScheduleError(f'point {k}: time_from_start must be whole nanoseconds, '
                                    f'got {t_ns!r}')
            if t_ns < 0:
                raise ScheduleError(f'point {k}: time_from_start {t_ns / _NS:g} s is '
                                    f'negative')
            if offsets and t_ns <= offsets[-1]:
                raise ScheduleError(f'point {k}: time_from_start {t_ns / _NS:.9g} s does not '
                                    f'increase (point {k - 1} is at {offsets[-1] / _NS:.9g} s)')
            offsets.append(t_ns)
            forcings.append(values)
        if not offsets:
            raise ScheduleError('a forcing schedule needs at least one point')
        return cls(start_ns, tuple(offsets), tuple(forcings))

    @classmethod
    def from_segments(cls, segments: Iterable[tuple[float, Sequence[float]]],
                      start_ns: int = 0) -> 'ForcingSchedule':
        """A schedule of ``(duration_s, (a, b, third))`` segments one after another, ending
        after the last (whose forcing is also the end point's). Durations are rounded to
        whole nanoseconds; segments shorter than that are dropped."""
        points, t_ns, last = [], 0, None
        for duration_s, forcing in segments:
            d_ns = int(round(finite_number('segment duration', duration_s) * _NS))
            if d_ns < 0:
                raise ScheduleError(f'segment duration {duration_s!r} s is negative')
            if d_ns == 0:
                continue
            points.append((t_ns, tuple(forcing)))
            t_ns += d_ns
            last = tuple(forcing)
        if last is None:
            raise ScheduleError('a forcing schedule needs at least one segment longer '
                                'than 1 ns')
        points.append((t_ns, last))
        return cls.from_points(start_ns, ('a', 'b', 'stiffness'), points)

    @property
    def duration_ns(self) -> int:
        """From the start to the end [ns]."""
        return self.offsets_ns[-1]

    def segments(self) -> list[tuple[int, tuple[float, float, float]]]:
        """``(duration_ns, forcing)`` of each segment before the end (the end point has
        none)."""
        return [(self.offsets_ns[k + 1] - self.offsets_ns[k], self.forcings[k])
                for k in range(len(self.offsets_ns) - 1)]

    def switches(self, start_ns: int, now_ns: int
                 ) -> tuple[list[tuple[int, tuple[float, float, float]]], int, int]:
        """The schedule run from ``start_ns`` as seen at ``now_ns``.

        Returns ``(switches, end_ns, skipped)``: each switch ``(t_ns, forcing)`` still to
        make (a start in the past puts the forcing in force at ``now_ns`` first, at
        ``now_ns``: the elapsed part is skipped), the absolute end, and how many points were
        skipped entirely.
        """
        end_ns = start_ns + self.offsets_ns[-1]
        out, skipped = [], 0
        times = [start_ns + t for t in self.offsets_ns[:-1]]
        for k, t in enumerate(times):
            nxt = times[k + 1] if k + 1 < len(times) else end_ns
            if nxt <= now_ns:
                skipped += 1
                continue
            out.append((max(t, now_ns), self.forcings[k]))
        return out, end_ns, skipped
