"""The dynamics node's tick: one robot advanced to clock times, with its commands and watchdog.

:class:`DynamicsTicker` holds the rules both the dynamics node and the log replay
(``bd-sim --forcing-from``) run, so that a replay reproduces a run exactly:

1. A command takes effect at the clock time it arrived, inside the next :meth:`~DynamicsTicker.
   tick`: the state is advanced to that time with the old forcing and from it with the new
   one (clamped to the interval being integrated), so the motion does not depend on where
   the command fell between ticks.
2. The watchdog (``forcing_timeout_s > 0``) zeroes ``a`` and ``b`` exactly at the last command
   plus the timeout.
3. The first tick sets the time origin; a clock that jumps back (a replayed or restarted
   ``/clock``) restarts it without integrating.
4. The full model integrates at most four tick periods per tick: a model slower than the clock
   lags (:attr:`~DynamicsTicker.lag_s`) instead of making every tick longer than the last.
5. A forcing schedule (:mod:`bd_ros.core.world.schedule`) makes each of its switches at its own
   clock time, inside whatever tick it falls in, and runs out at its end (forcing zero, or
   its last forcing held: ``schedule_end``). A new schedule replaces what is left of the old
   one from its start; one whose start has passed is applied from now, the elapsed part
   skipped. A single forcing command or a reset ends the schedule. While a schedule runs the
   watchdog waits; from its end it counts as from a command.
6. Lockstep (``lockstep`` with an owned clock): simulated time may not pass the end of the
   latest schedule (:attr:`~DynamicsTicker.lockstep_limit_ns`), so the state stops exactly
   there until the next schedule arrives; before the first one it stays at the time origin
   (:attr:`~DynamicsTicker.holding_start`), so that nothing a run does depends on how long
   its controller took to start. A single command, a reset or a lockstep time-out lets time
   go on (the time-out at the start with the forcing in force, later with zero forcing). The ticks' times then follow
   the wall clock, so the averaged models integrate on a grid of tick periods laid from each
   forcing change, pose or reset, and a tick's state is integrated from the last grid point:
   where the ticks fall changes nothing of the state at the next switch, and a run is the
   same to the last bit at any real-time factor.

Every forcing that takes effect (the one in force at a time origin, each command, a reset, the
watchdog's zeroing, each schedule switch and a schedule's end) is recorded with the clock time it took effect
(:meth:`~DynamicsTicker.take_applied`): what the node publishes on ``forcing_applied``.

A parameter set here is a mapping with the dynamics node's parameter names
(``bd_ros.config.DYNAMICS_PARAMS``), from which :mod:`bd_ros.core.world.build` builds the world;
:mod:`bd_ros.core.world.limits` bounds the commands. Times are integer nanoseconds of the node
clock.

With a non-empty ``robots`` list the ticker drives a fluid cell
(:class:`~bd_ros.core.world.cell.Cell`) by the same rules: one forcing ``(a, b, stiffness)`` for
all robots, each built from the nested parameters ``NAME.field`` (missing ones take the
top-level value; see :func:`~bd_ros.core.world.build.cell_robots_from_values`). A single robot
is a cell of one (:class:`~bd_ros.core.world.simulator.Simulator`), with its own forcing's third
value (the rod amplitude, for a rod) and topics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..model.averaged import REGIMES
from ..model.noise import noise_diagnostics, noise_step_problem
from ..model.params import RobotParams, finite_number
from .build import (NOISE_FIELDS, ROBOT_FIELDS, TRACKER_FIELDS, initial_forcing, initial_pose,
                    make_simulator, noise_from_values, third_name, tracker_from_values)
from .cell import Cell
from .limits import ForcingLimits, InputError
from .schedule import ForcingSchedule, ScheduleError, joint_names_for
from .tracker import PoseTracker, TrackedFrame

__all__ = ['AppliedForcing', 'DynamicsTicker']

_NS = 1_000_000_000
#: Tick periods of simulated time that one full-model tick integrates at most, and that an
#: owned clock may run ahead of the state.
_LEAD_TICKS = 4


@dataclass(frozen=True)
class AppliedForcing:
    """A forcing that took effect at node-clock time ``t_ns``.

    ``cause``: ``'start'`` (in force at a time origin: the first tick, or a clock that went
    back), ``'command'``, ``'reset'`` or ``'timeout'`` (the watchdog's zeroing).
    """

    t_ns: int
    forcing: tuple[float, float, float]
    cause: str


@dataclass
class _Event:
    """A command waiting for the next tick, applied at the node-clock time it arrived."""

    t_ns: int
    kind: str           # 'forcing', 'pose', 'reset', 'schedule', 'schedule_end'
    payload: Any = None


class DynamicsTicker:
    """One robot, its pending commands, watchdog and rejected count, advanced by :meth:`tick`.

    Parameters
    ----------
    values : mapping
        A complete, validated parameter set of the dynamics node.

    Commands (:meth:`command_forcing`, :meth:`command_pose`, :meth:`request_reset`) are checked
    at once (a bad one raises :class:`InputError` and changes nothing) and take effect inside
    the next :meth:`tick`, at the time they arrived (rule 1 of the module).
    """

    def __init__(self, values: Mapping[str, Any]):
        self._set_values(values)
        self.sim = make_simulator(self.values)
        self.limits.check(*initial_forcing(self.values))
        self.rejected_commands = 0
        self.last_rejection = ''
        self.state_ns: int | None = None        # node-clock time of the state
        self.last_tick_ns: int | None = None    # node-clock time of the last tick
        self.sim_time_s = 0.0           # simulated seconds integrated so far
        self.timed_out = False          # the watchdog zeroed the forcing
        self._events: list[_Event] = []
        self._applied: list[AppliedForcing] = []
        self._last_command_ns: int | None = None   # watchdog reference (None: node start)
        self._prediction = None
        self.sim_ns = 0                 # simulated ns integrated so far (the tracker's grid)
        self._tracked: list[tuple[int, TrackedFrame]] = []
        self._make_tracker()
        self._grid = self._grid_ns = self._grid_origin_ns = None
        #: Absolute end of the latest schedule [ns] (None: none since the last single
        #: command, reset or lockstep time-out): the lockstep limit.
        self.schedule_end_ns: int | None = None
        #: Lockstep before the first schedule, single command, reset or time-out: time
        #: stays at the first tick's time (``_start_ns``).
        self.holding_start = bool(self.values.get('lockstep', False))
        self._start_ns: int | None = None
        self.schedules_received = 0
        #: Schedules that ran out since the last :meth:`take_ran_out` (their end times).
        self._ran_out: list[int] = []

    # ------------------------------------------------------------------ commands
    def check_forcing(self, a: float, b: float, third: float, values=None) -> None:
        """Raise :class:`InputError` unless the command is acceptable under ``values`` (a
        parameter set accepted but not yet applied) or the current parameters."""
        limits = self.limits if values is None else ForcingLimits.from_values(values)
        limits.check(a, b, third)
        # A cell's check does not depend on the robots' builds (and is not worth rebuilding
        # thousands of robots for).
        sim = self.sim if values is None or self.is_cell else make_simulator(
            values, (a, b, third), self.sim.poses)
        try:
            sim.check_forcing(a, b, third)
        except ValueError as exc:
            raise InputError(str(exc)) from None

    def command_forcing(self, forcing: tuple[float, float, float], t_ns: int,
                        values: Mapping[str, Any] | None = None) -> None:
        """Queue a forcing command that arrived at ``t_ns``; check it first against ``values``
        (parameters accepted but not yet applied) or the current ones."""
        self.check_forcing(*forcing, values=values)
        self._end_schedule()
        self._events.append(_Event(t_ns, 'forcing', tuple(forcing)))

    def _end_schedule(self) -> None:
        """A single command or a reset ends the schedule (and lockstep's wait for one)."""
        self._events = [e for e in self._events if e.kind not in ('schedule', 'schedule_end')]
        self.schedule_end_ns = None
        self.holding_start = False

    def command_schedule(self, schedule: ForcingSchedule, now_ns: int,
                         values: Mapping[str, Any] | None = None) -> str:
        """Queue a forcing schedule that arrived at ``now_ns`` (rule 5 of the module).

        Every forcing is checked first, against ``values`` (parameters accepted but not yet
        applied) or the current ones; a bad one raises :class:`InputError` naming the point
        and nothing changes. Returns a warning (empty: none) when the start has passed and
        the elapsed part is skipped.
        """
        if now_ns <= 0:
            raise InputError('the node clock has not started (no /clock yet): send the '
                             'schedule once it has')
        for k, forcing in enumerate(schedule.forcings):
            try:
                self.check_forcing(*forcing, values=values)
            except InputError as exc:
                raise InputError(f'point {k}: {exc}') from None
        start = schedule.start_ns or now_ns
        switches, end_ns, skipped = schedule.switches(start, now_ns)
        warning = ''
        if start < now_ns:
            late = (now_ns - start) / _NS
            warning = (f'the schedule started {late:.6g} s before it arrived: applied from '
                       f'now, {skipped} of its {len(schedule.offsets_ns) - 1} segment(s) '
                       f'skipped entirely' + (' (it had run out: its end applies now)'
                                              if end_ns <= now_ns else ''))
        # What is left of the previous schedule from this one's start is replaced.
        cut = max(start, now_ns)
        self._events = [e for e in self._events
                        if not (e.kind in ('schedule', 'schedule_end') and e.t_ns >= cut)]
        for t_ns, forcing in switches:
            self._events.append(_Event(t_ns, 'schedule', forcing))
        self._events.append(_Event(max(end_ns, now_ns), 'schedule_end',
                                   schedule.forcings[-1]))
        self.schedule_end_ns = max(end_ns, now_ns)
        self.holding_start = False
        self.schedules_received += 1
        return warning

    def schedule_from_points(self, start_ns: int, joint_names, points) -> ForcingSchedule:
        """A :class:`~bd_ros.core.world.schedule.ForcingSchedule` of this robot's joints (``a``,
        ``b`` and ``stiffness`` or, for a rod robot, ``rod_amplitude``); :class:`InputError`
        naming the problem."""
        third = 'rod_amplitude' if third_name(self.values) == 'rod_amplitude_m' else 'stiffness'
        try:
            return ForcingSchedule.from_points(start_ns, joint_names, points,
                                               joint_names_for(third))
        except ScheduleError as exc:
            raise InputError(str(exc)) from None

    @property
    def schedule_running(self) -> bool:
        """True while a schedule's switches or end are still to come."""
        return any(e.kind in ('schedule', 'schedule_end') for e in self._events)

    def schedule_remaining_s(self, now_ns: int) -> float:
        """Simulated seconds until the latest schedule runs out (0: it has, or none)."""
        if self.schedule_end_ns is None or not self.schedule_running:
            return 0.0
        return max(0, self.schedule_end_ns - now_ns) / _NS

    @property
    def lockstep_limit_ns(self) -> int | None:
        """With ``lockstep``: the end of the latest schedule, which simulated time may not
        pass; before the first, the time origin (None: no limit, after a single command, a
        reset or a lockstep time-out, or before the first tick)."""
        if not self.values.get('lockstep', False):
            return None
        if self.holding_start:
            return self._start_ns
        return self.schedule_end_ns

    @property
    def lockstep_waiting(self) -> bool:
        """True when the state has reached the lockstep limit: waiting for a schedule."""
        limit = self.lockstep_limit_ns
        return limit is not None and self.state_ns is not None and self.state_ns >= limit

    def release_lockstep(self, now_ns: int) -> None:
        """Stop waiting for a schedule: time goes on, with zero forcing from ``now_ns``
        (the lockstep time-out), until the next schedule; at the start, with the forcing in
        force."""
        if self.holding_start:
            self.holding_start = False
            return
        self.schedule_end_ns = None
        self._events = [e for e in self._events if e.kind not in ('schedule', 'schedule_end')]
        self._events.append(_Event(now_ns, 'lockstep_timeout'))

    def take_ran_out(self) -> list[int]:
        """The end times of the schedules that ran out since the last call."""
        out, self._ran_out = self._ran_out, []
        return out

    def command_pose(self, pose: tuple[float, float, float], t_ns: int,
                     robot: int | None = None) -> None:
        """Queue a pose ``(x_m, y_m, heading_rad)`` to place the robot (of a cell: robot
        number ``robot``) at, arrived at ``t_ns``."""
        try:
            for v in pose:
                finite_number('pose', v)
        except ValueError:
            raise InputError(f'pose must be finite, got {tuple(pose)}') from None
        if self.is_cell != (robot is not None) or (
                robot is not None and not 0 <= robot < self.sim.n):
            raise InputError(f'no robot {robot!r} to place')
        payload = tuple(pose) if robot is None else (robot,) + tuple(pose)
        self._events.append(_Event(t_ns, 'pose', payload))

    def request_reset(self, t_ns: int) -> None:
        """Queue a return to the initial pose and forcing of the parameters (ending any
        schedule)."""
        self._end_schedule()
        self._events.append(_Event(t_ns, 'reset'))

    def reject(self, reason: str) -> None:
        """Count a command refused before it reached the ticker (shown in the diagnostics)."""
        self.rejected_commands += 1
        self.last_rejection = reason

    def commands_in_force(self) -> list[tuple[float, float, float]]:
        """The current forcing and every pending one (a parameter change must keep them
        valid)."""
        return [self.sim.forcing_command] + [e.payload for e in self._events
                                             if e.kind in ('forcing', 'schedule')]

    # ------------------------------------------------------------------ parameters
    def apply_values(self, values: Mapping[str, Any], changed: set[str]) -> None:
        """Make a validated parameter set current (at a tick boundary)."""
        self._set_values(values)
        if changed & ROBOT_FIELDS or any('.' in name for name in changed):
            old = self.sim
            poses = old.poses
            sim = make_simulator(self.values, old.forcing_command, poses)
            # The rebuilt robots carry on at the same simulated time: their noise (a function
            # of simulated time) goes on instead of starting again, and the full model's
            # forcing phase with it (placing them again restarts the full model there).
            sim.tau = old.tau
            sim.set_poses(poses)
            self.sim = sim
            self._prediction = None
        elif changed & NOISE_FIELDS:
            self.sim.set_noise(noise_from_values(self.values))
        self._rebase()
        if changed & TRACKER_FIELDS or 'noise_seed' in changed:
            self._make_tracker()

    def noise_step_problems(self) -> list[str]:
        """Why the noise grid is too coarse for the model, per robot (empty: it is not)."""
        noise = noise_from_values(self.values)
        robots = ([(r.name, r.build) for r in self.sim.robots] if self.is_cell
                  else [(None, self.sim.robot)])
        out = []
        for name, robot in robots:
            problem = noise_step_problem(robot, self.values['model'], noise)
            if problem:
                out.append(problem if name is None else f'robot {name}: {problem}')
        return out

    def _make_tracker(self) -> None:
        settings = tracker_from_values(self.values)
        self.tracker = (PoseTracker(settings, self.values.get('noise_seed', 0), self.sim.n)
                        if settings.on else None)
        self._next_frame = None if self.tracker is None else self.tracker.next_index(
            self.sim_ns)

    def take_tracked(self, now_ns: int) -> list[tuple[int, TrackedFrame]]:
        """Frames due by node-clock time ``now_ns`` (capture stamp plus latency), in order,
        as ``(stamp_ns, frame)``; they are forgotten. Frames in which every robot was lost
        are not returned."""
        if not self._tracked:
            return []
        latency = 0 if self.tracker is None else int(round(
            self.tracker.settings.latency_s * _NS))
        due = [f for f in self._tracked if f[0] + latency <= now_ns]
        self._tracked = self._tracked[len(due):]
        return due

    @property
    def is_cell(self) -> bool:
        """True if :attr:`sim` is a :class:`~bd_ros.core.world.cell.Cell`."""
        return isinstance(self.sim, Cell)

    def _set_values(self, values: Mapping[str, Any]) -> None:
        """The parameter set and what the tick derives from it."""
        self.values = dict(values)
        self.limits = ForcingLimits.from_values(self.values)
        self._timeout_ns = int(round(self.values['forcing_timeout_s'] * _NS))
        self._lead_ns = int(_LEAD_TICKS * _NS / self.values['update_rate_hz'])

    # ------------------------------------------------------------------ stepping
    @property
    def max_step_ns(self) -> int | None:
        """Most simulated time one tick integrates: unlimited for the averaged models (their
        steps are cheap and exact however long); four tick periods for the full model (rule 4
        of the module)."""
        return self._lead_ns if self.sim.model == 'full' else None

    @property
    def lead_ns(self) -> int | None:
        """How far an owned clock (``publish_clock``) may run ahead of the state: the step
        cap (:attr:`max_step_ns`), so that a model that cannot integrate
        ``real_time_factor`` simulated seconds per second slows simulated time down instead
        of falling ever further behind it; unlimited (None) for the averaged models, whose
        ticks integrate any step exactly."""
        return self.max_step_ns

    @property
    def lag_s(self) -> float:
        """How far the state is behind the last tick's clock time (0 unless the full model
        cannot keep up)."""
        if self.state_ns is None or self.last_tick_ns is None:
            return 0.0
        return (self.last_tick_ns - self.state_ns) / _NS

    def tick(self, now_ns: int) -> bool:
        """Advance the state to node-clock time ``now_ns``, applying what arrived meanwhile.

        Returns False, doing nothing, before the clock has started (``now_ns <= 0``, e.g. no
        ``/clock`` received yet). See the module's rules for the rest.
        """
        if now_ns <= 0:
            return False
        if self.state_ns is None or now_ns < self.state_ns:
            self._restart(now_ns)
        self.last_tick_ns = now_ns
        target = now_ns
        if self.sim.model == 'full':
            target = min(target, self.state_ns + self._lead_ns)
        events = self._events
        if len(events) > 1:
            events.sort(key=lambda e: e.t_ns)
        while events and events[0].t_ns <= target:
            # The watchdog looks before the event leaves the queue: a schedule's last
            # segment still counts as running up to its end.
            events[0].t_ns = max(events[0].t_ns, self.state_ns)
            self._watchdog(events[0].t_ns)
            ev = events.pop(0)
            self._advance_to(ev.t_ns)
            self._apply(ev)
        self._watchdog(target)
        self._advance_to(target)
        return True

    def take_applied(self) -> list[AppliedForcing]:
        """The forcings that took effect since the last call, in order (and forget them)."""
        out, self._applied = self._applied, []
        return out

    def _restart(self, now_ns: int) -> None:
        """A time origin at ``now_ns``: the first tick, or a clock that went back."""
        if self.state_ns is not None:
            # A clock that went back: a schedule's times belong to the old run.
            self._end_schedule()
        self.state_ns = now_ns
        if self._start_ns is None:
            self._start_ns = now_ns
        for ev in self._events:
            ev.t_ns = min(ev.t_ns, now_ns)
        if self._last_command_ns is None or self._last_command_ns > now_ns:
            self._last_command_ns = now_ns
        self._rebase()
        self._applied.append(AppliedForcing(now_ns, self.sim.forcing_command, 'start'))

    def _advance_to(self, t_ns: int) -> None:
        # The tracker's captures cut the interval; the noise does not depend on the cuts.
        while self.tracker is not None:
            capture = self.tracker.capture_ns(self._next_frame)
            if capture > self.sim_ns + (t_ns - self.state_ns):
                break
            self._advance_by(capture - self.sim_ns)
            frame = self.tracker.capture(self._next_frame, self.sim.poses)
            if frame.seen.any():
                self._tracked.append((self.state_ns, frame))
            self._next_frame += 1
        self._advance_by(t_ns - self.state_ns)

    def _advance_by(self, dt_ns: int) -> None:
        if dt_ns > 0:
            if self._on_grid():
                self._advance_on_grid(self.state_ns + dt_ns)
            else:
                self.sim.advance(dt_ns / _NS)
            self.sim_time_s += dt_ns / _NS
            self.sim_ns += dt_ns
            self.state_ns += dt_ns

    # The integration grid of lockstep (rule 6): ``_grid`` is the state at grid point
    # ``_grid_ns``; grid points lie a tick period apart from ``_grid_origin_ns``.
    def _on_grid(self) -> bool:
        return bool(self.values.get('lockstep', False)) and self.sim.model != 'full'

    def _rebase(self) -> None:
        """The current state is a grid point, and the grid's origin (a forcing change, a
        pose, a reset, a new robot)."""
        if self._on_grid() and self.state_ns is not None:
            self._grid = self.sim.snapshot()
            self._grid_ns = self._grid_origin_ns = self.state_ns
        else:
            self._grid = self._grid_ns = self._grid_origin_ns = None

    def _advance_on_grid(self, t_ns: int) -> None:
        if self._grid is None:
            self._rebase()
        if self.state_ns != self._grid_ns:
            self.sim.restore(self._grid)
        period = int(_NS / self.values['update_rate_hz'])
        cur = self._grid_ns
        nxt = self._grid_origin_ns + ((cur - self._grid_origin_ns) // period + 1) * period
        while nxt <= t_ns:
            self.sim.advance((nxt - cur) / _NS)
            cur = nxt
            nxt += period
        if cur != self._grid_ns:
            self._grid, self._grid_ns = self.sim.snapshot(), cur
        if t_ns > cur:
            self.sim.advance((t_ns - cur) / _NS)

    def _set_forcing(self, forcing, t_ns: int, cause: str) -> None:
        forcing = tuple(forcing)
        if forcing != self.sim.forcing_command:
            self.sim.set_forcing(*forcing)
            self._prediction = None
        self._rebase()
        self._applied.append(AppliedForcing(t_ns, self.sim.forcing_command, cause))

    def _apply(self, ev: _Event) -> None:
        if ev.kind == 'forcing':
            self._set_forcing(ev.payload, ev.t_ns, 'command')
        elif ev.kind == 'pose':
            self.sim.set_pose(*ev.payload)
            self._rebase()
        elif ev.kind == 'reset':
            self._set_forcing(initial_forcing(self.values), ev.t_ns, 'reset')
            if self.is_cell:
                self.sim.reset()
            else:
                self.sim.set_pose(*initial_pose(self.values))
            self._rebase()
        elif ev.kind == 'schedule':
            self._set_forcing(ev.payload, ev.t_ns, 'schedule')
        elif ev.kind == 'schedule_end':
            hold = self.values.get('schedule_end', 'zero') == 'hold'
            self._set_forcing(ev.payload if hold else
                              (0.0, 0.0, self.sim.forcing_command[2]), ev.t_ns, 'schedule_end')
            self._ran_out.append(ev.t_ns)
        elif ev.kind == 'lockstep_timeout':
            self._set_forcing((0.0, 0.0, self.sim.forcing_command[2]), ev.t_ns,
                              'lockstep_timeout')
        if ev.kind != 'pose':
            self._last_command_ns = ev.t_ns
            self.timed_out = False

    def _watchdog(self, until_ns: int) -> None:
        """Zero the forcing at ``last command + timeout`` if that falls before ``until_ns``."""
        if (self._timeout_ns <= 0 or self.timed_out or self._last_command_ns is None
                or self.schedule_running):
            return
        expiry = self._last_command_ns + self._timeout_ns
        if expiry <= until_ns:
            expiry = max(expiry, self.state_ns)
            self._advance_to(expiry)
            self._set_forcing((0.0, 0.0, self.sim.forcing_command[2]), expiry, 'timeout')
            self.timed_out = True

    # ------------------------------------------------------------------ outputs
    def prediction(self):
        """The core's :class:`~bd_ros.core.world.simulator.Prediction` for the current forcing
        (cached until the forcing changes); for a cell, the
        :class:`~bd_ros.core.world.cell.CellPrediction` of all robots."""
        if self._prediction is None:
            self._prediction = (self.sim.predicted_motion() if self.is_cell
                                else self.sim.prediction())
        return self._prediction

    def robot_diagnostic_values(self) -> list[dict[str, Any]]:
        """A cell's per-robot status values (in ``robots`` order): regime, the predicted
        stable state as in :meth:`diagnostic_values`, the build's stiffness and the pose."""
        pr = self.prediction()
        poses = self.sim.poses
        out = []
        for i, name in enumerate(self.sim.names):
            out.append({
                'robot': name,
                'robot_type': self.sim.robots[i].build.robot_type,
                'regime': str(pr.regime[i]),
                'stable_heading_rad': float(pr.stable_heading_rad[i]),
                'predicted_speed_m_s': float(pr.speed_m_s[i]),
                'predicted_course_rad': float(pr.course_rad[i]),
                'time_constant_s': float(pr.time_constant_s[i]),
                'stiffness_n_m': float(self.sim.spring_stiffness_n_m[i]),
                'x_m': float(poses[i, 0]), 'y_m': float(poses[i, 1]),
                'heading_rad': float(poses[i, 2]),
                **self._noise_values(self.sim.robots[i].build,
                                     float(np.nan_to_num(pr.speed_m_s[i]))),
            })
        return out

    def cell_diagnostic_values(self) -> dict[str, Any]:
        """A cell's own status values: the forcing, the robots per regime, the close pairs
        (where the dilute-cell assumption fails), simulated time and rejected commands."""
        pr = self.prediction()
        a, b, stiffness = self.sim.forcing_command
        pairs = self.sim.close_pairs()
        names = self.sim.names
        regimes = {r: int(np.count_nonzero(pr.regime == r)) for r in REGIMES}
        return {
            'model': self.sim.model,
            'robots': self.sim.n,
            **{f'robots_{r}': n for r, n in regimes.items()},
            'forcing_a_m_s2': a,
            'forcing_b_m_s2': b,
            'forcing_stiffness_n_m': stiffness,
            'close_pairs': len(pairs),
            'closest_pair': (f'{names[pairs[0][0]]} {names[pairs[0][1]]}' if pairs else ''),
            'closest_pair_distance_m': pairs[0][2] if pairs else math.nan,
            'sim_time_s': self.sim_time_s,
            'rejected_commands': self.rejected_commands,
            'last_rejection': self.last_rejection,
            'forcing_timed_out': self.timed_out,
        }

    def diagnostic_values(self) -> dict[str, Any]:
        """Key/values of the node's status: validity, regime, predicted stable state, forcing,
        simulated time and rejected commands. NaN means "does not exist" (no stable straight
        state in the rotating regime)."""
        prediction = self.prediction()
        stable = prediction.stable_states
        first = stable[0] if stable else None
        a, b, third = self.sim.forcing_command
        return {
            'model': self.sim.model,
            'valid': not prediction.validity_problems,
            'validity_problems': '; '.join(prediction.validity_problems),
            'regime': prediction.regime,
            'stable_heading_rad': first.heading_rad if first else math.nan,
            'stable_headings_rad': ' '.join(repr(s.heading_rad) for s in stable),
            'predicted_speed_m_s': first.speed_m_s if first else math.nan,
            'predicted_course_rad': first.course_rad if first else math.nan,
            'time_constant_s': first.time_constant_s if first else math.nan,
            'forcing_a_m_s2': a,
            'forcing_b_m_s2': b,
            'forcing_third': third,
            'sim_time_s': self.sim_time_s,
            'rejected_commands': self.rejected_commands,
            'last_rejection': self.last_rejection,
            'forcing_third_is': third_name(self.values),
            'forcing_timed_out': self.timed_out,
            **self._noise_values(self.sim.robot, first.speed_m_s if first else 0.0),
        }

    def _noise_values(self, robot: RobotParams, speed_m_s: float) -> dict[str, float]:
        """``D_t``, ``D_r``, the Peclet number over one body length and the time after which
        the drift dominates the diffusion, at the predicted speed (docs/noise.md sec. 5)."""
        d = noise_diagnostics(robot, self.values.get('temperature_k', 0.0), speed_m_s)
        return {'translational_diffusion_m2_s': d.translational_diffusion_m2_s,
                'rotational_diffusion_rad2_s': d.rotational_diffusion_rad2_s,
                'peclet_number': d.peclet_number,
                'drift_dominates_after_s': d.drift_dominates_after_s}
