"""Closed-loop heading controller: feedforward from the steering, feedback on the measured pose.

:class:`HeadingController` chooses each control period the forcing to command for a heading,
course or goal-point goal, from the inversion of
:class:`~bd_ros.core.control.steering.Steering` and the poses it is given; the loop, its
measurements and the tacking to a goal point are described in docs/model.md, sec. 7. This
module is the loop (goals, the rate command, stepping through stable states when updates are
sparse, arrival); the measurements' fits are :mod:`.pose_fit`'s, the course guidance
:mod:`.guidance`'s. ROS-free: the heading controller node wires it to topics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..model.angles import wrap_angle
from ..model.params import finite_number
from .guidance import LineOfSightGuidance
from .pose_fit import PoseBuffer, WOBBLE_MIN_SAMPLES, position_fit, wobble_fit, wobble_resolved
from .steering import Steering, SteeringSolution

__all__ = ['ARRIVAL_ACTIONS', 'HeadingController', 'ControlOutput']

ARRIVAL_ACTIONS = ('zero_forcing', 'hold')


@dataclass(frozen=True)
class ControlOutput:
    """One control update: the forcing to publish (``None``: publish nothing) and the status."""

    forcing: tuple[float, float, float] | None
    status: dict[str, Any]


class HeadingController(LineOfSightGuidance):
    """Feedforward from :class:`Steering` plus feedback on the measured pose.

    Each :meth:`update` returns the forcing for the current goal: the rate command
    ``dphi/dt = -k (e + z / T_i)`` on the heading error ``e`` and its integral ``z``, realised
    with :meth:`Steering.rate_forcing`, with the heading and position measured by trend fits
    over recent poses (docs/model.md, sec. 7). Course and goal-point goals steer the heading
    by line-of-sight guidance on the filtered position, with an observer of the cross flow
    (docs/noise.md, sec. 6). Poses come in through :meth:`add_pose`, goals through
    the ``set_*`` methods (a new goal restarts the loop).

    Parameters
    ----------
    steering : Steering
    control_period_s : float
        Time between :meth:`update` calls (limits the gain for discrete-time stability).
    heading_tolerance_rad, course_tolerance_rad, goal_tolerance_m : float
    travel_side : {-1, 0, 1}
        Checked for heading goals (see :meth:`Steering.for_heading`).
    arrival_action : {'zero_forcing', 'hold'}
        On reaching a goal pose: zero forcing (stop), or keep the last forcing.
    feedback : bool
        ``False``: feedforward only (for comparison).
    """

    #: Loop gain relative to the faster of the state's rate and its rotation authority.
    GAIN = 3.0
    #: Integral time in units of 1/k, and the largest error (rad) at which it integrates
    #: (also at most the loop's linear range, authority / k).
    INTEGRAL_TIME = 2.0
    INTEGRAL_BAND_RAD = 0.5
    #: The loop counts as stalled when the heading closes on the target at less than this
    #: fraction of the rate the proportional term asks for.
    INTEGRAL_STALL = 0.5
    #: Heading window: at least this many forcing periods and pose samples (see
    #: heading_window_samples).
    HEADING_WINDOW_PERIODS = 2
    HEADING_WINDOW_SAMPLES = 3
    #: Course window (the measured course of the status), in units of 1/k: four lookahead
    #: times of the guidance, over which it holds the course (clamped to
    #: [COURSE_WINDOW_MIN_PERIODS forcing periods, COURSE_WINDOW_MAX_S]).
    COURSE_WINDOW_TAU = 16.0
    COURSE_WINDOW_MIN_PERIODS = 40
    COURSE_WINDOW_MAX_S = 60.0
    #: At most about twice this many poses are fitted for the course (evenly thinned).
    COURSE_FIT_ROWS = 200
    #: Position window: the filtered position is the trend of the positions over this span,
    #: in units of 1/k (at least the heading window's poses).
    POSITION_WINDOW_TAU = 0.3
    #: Goal pose: arrived when the filtered distance is within the tolerance less this many
    #: standard errors of the filtered position (so the true distance is within it).
    ARRIVAL_SIGMAS = 3.0
    #: Beyond this heading error (rad) a turn keeps its direction (see _heading_error).
    TURN_COMMIT_RAD = math.radians(150.0)
    #: Largest heading change commanded per control period (rad).
    MAX_TURN_PER_PERIOD_RAD = 0.16
    #: Updates further apart than this fraction of the robot's time constant at the target
    #: (1 / slope): a rate command held that long carries the heading far past what it asked
    #: (the robot relaxes toward the commanded forcing's own stable state meanwhile), so the
    #: loop steps through stable states instead: the target's forcing itself once the heading
    #: is within SLOW_STEP_RAD of it, else the forcing whose stable heading lies SLOW_STEP_RAD
    #: from the current one toward the target (well inside its basin: the robot settles there
    #: however long the update takes).
    SLOW_PERIOD_TAU = 0.3
    SLOW_STEP_RAD = math.radians(60.0)
    def __init__(self, steering: Steering, control_period_s: float,
                 heading_tolerance_rad: float = math.radians(1.0),
                 course_tolerance_rad: float = math.radians(1.0),
                 goal_tolerance_m: float = 20e-6, travel_side: int = 0,
                 arrival_action: str = 'zero_forcing', feedback: bool = True):
        if finite_number('control_period_s', control_period_s) <= 0:
            raise ValueError(f'control_period_s must be positive, got {control_period_s!r}')
        for name, v in (('heading_tolerance_rad', heading_tolerance_rad),
                        ('course_tolerance_rad', course_tolerance_rad),
                        ('goal_tolerance_m', goal_tolerance_m)):
            if finite_number(name, v) < 0:
                raise ValueError(f'{name} must be >= 0, got {v!r}')
        if travel_side not in (-1, 0, 1):
            raise ValueError(f'travel_side must be -1, 0 or 1, got {travel_side!r}')
        if arrival_action not in ARRIVAL_ACTIONS:
            raise ValueError(f"arrival_action must be one of {', '.join(ARRIVAL_ACTIONS)}, "
                             f'got {arrival_action!r}')
        self.steering = steering
        self.dt = float(control_period_s)
        self.heading_tol, self.course_tol = heading_tolerance_rad, course_tolerance_rad
        self.goal_tol = goal_tolerance_m
        self.travel_side, self.arrival_action = travel_side, arrival_action
        self.feedback = feedback
        self.period_s = 2 * math.pi / steering.robot.omega_rad_s
        self.goal_kind: str | None = None
        self.goal_value: Any = None
        self._dt_measured = self.dt
        self._samples = PoseBuffer(self.COURSE_WINDOW_MAX_S)
        self._window_n: tuple = (None, None, None)    # (buffer, its version, poses)
        self._omega = steering.robot.omega_rad_s
        self._reset_loop()
        self.last_forcing: tuple[float, float, float] | None = None

    # ------------------------------------------------------------------ goals
    def _reset_loop(self):
        self._z = 0.0
        self._turn_sign: int | None = None
        self._guidance_dt = 0.0
        self._t_prev: float | None = None
        self.arrived = False
        self._solution: SteeringSolution | None = None
        self._solution_key = None
        self._reset_guidance()
        self._rate_prev: float | None = None
        self._heading_err_prev: float | None = None
        self._position: tuple[float, float, float] | None = None

    def set_heading_goal(self, heading_rad: float) -> None:
        """New heading goal; raises ``ValueError`` (goal unchanged) if not finite."""
        h = finite_number('heading goal', heading_rad)
        self.goal_kind, self.goal_value = 'heading', wrap_angle(h)
        self._reset_loop()

    def set_course_goal(self, course_rad: float) -> None:
        """New course goal (direction of travel); raises ``ValueError`` (goal unchanged) if
        not finite."""
        c = finite_number('course goal', course_rad)
        self.goal_kind, self.goal_value = 'course', wrap_angle(c)
        self._reset_loop()

    def set_goal_pose(self, x_m: float, y_m: float) -> None:
        """New goal point [m]: travel there and stop (``arrival_action``); raises
        ``ValueError`` (goal unchanged) if not finite."""
        x, y = finite_number('goal x', x_m), finite_number('goal y', y_m)
        self.goal_kind, self.goal_value = 'pose', (x, y)
        self._reset_loop()

    def carry_over(self, old: 'HeadingController') -> None:
        """Take the goal, the measured poses and the last command of ``old`` (its parameters
        changed at run time; the loop state restarts)."""
        self._samples = old._samples
        self.goal_kind, self.goal_value = old.goal_kind, old.goal_value
        self.last_forcing = old.last_forcing
        self._reset_loop()
        self.arrived = old.arrived

    def command_started(self, t_s: float) -> None:
        """The last command took effect at ``t_s``, later than the update that made it.

        A simulation that runs faster than the wall clock and starts a command on arrival
        while its clock runs freely (the node stops time with a hold before its first
        command; this keeps the loop right whenever a command does start late) leaves the
        robot under the old forcing meanwhile: that interval is not one of the loop's, and
        must not count as a control period (it would widen the measured period, cut the gain and wind up the
        integral). The next update's interval then counts from ``t_s``."""
        if self._t_prev is not None and t_s > self._t_prev:
            self._t_prev = t_s

    # ------------------------------------------------------------------ measurements
    def add_pose(self, t_s: float, x_m: float, y_m: float, yaw_rad: float) -> None:
        """A measured pose at time ``t_s`` (yaw unwrapped here); non-finite ones are dropped."""
        self._samples.add(t_s, x_m, y_m, yaw_rad)

    def _sample_interval(self) -> float | None:
        """Median interval of the recent poses (robust to a dropped one)."""
        t = self._samples.times(17).tolist()
        if len(t) < 2:
            return None
        d = sorted(b - a for a, b in zip(t, t[1:]))
        m = len(d) // 2
        return d[m] if len(d) % 2 else 0.5 * (d[m - 1] + d[m])

    def heading_window_samples(self) -> int:
        """Poses in the heading window: enough to span HEADING_WINDOW_PERIODS forcing periods,
        at least HEADING_WINDOW_SAMPLES, and enough to fit the wobble out when the pose rate
        resolves it (see :func:`~.pose_fit.wobble_fit`). Kept until a pose comes in: an
        update asks twice."""
        buf = self._samples
        kept_buf, version, n = self._window_n
        if kept_buf is buf and version == buf.version:
            return n
        n = self._heading_window_samples()
        self._window_n = (buf, buf.version, n)
        return n

    def _heading_window_samples(self) -> int:
        interval = self._sample_interval()
        if not interval or interval <= 0:
            return self.HEADING_WINDOW_SAMPLES
        n = max(self.HEADING_WINDOW_SAMPLES,
                math.ceil(self.HEADING_WINDOW_PERIODS * self.period_s / interval - 1e-9))
        # Poses at phases spread over the forcing period see the wobble, and enough of them
        # fit it out (whether or not the pose rate resolves it: the frequency is known).
        m = WOBBLE_MIN_SAMPLES + 2
        t = self._samples.times(m)
        if len(t) == m and wobble_resolved(t, self._omega):
            n = max(n, m)
        return n

    def measured_heading(self) -> tuple[float, float | None] | None:
        """``(heading, rate)``: the mean trend of the (unwrapped) yaw over the heading window,
        at the last pose, and its slope (``None`` from a single pose)."""
        buf = self._samples
        if not len(buf):
            return None
        rows = buf.last_rows(self.heading_window_samples())
        fit = wobble_fit(rows[:, 0], rows[:, 3:4], self._omega, rows[-1, 0])
        if fit is None:
            return float(rows[-1, 3]), None
        return float(fit[0][0]), float(fit[1][0])

    def measured_course(self, span_s: float) -> tuple[float, float] | None:
        """``(course, speed)``: direction and size of the mean velocity over the last
        ``span_s`` (trend fit of the positions, wobble fitted out); ``None`` until the window
        is (nearly) full."""
        fit = self._course_fit(span_s)
        if fit is None:
            return None
        vx, vy = fit[1][0], fit[1][1]
        if vx == 0.0 and vy == 0.0:
            return None
        return math.atan2(vy, vx), math.hypot(vx, vy)

    def _course_fit(self, span_s: float):
        buf = self._samples
        if not len(buf):
            return None
        rows = buf.rows_since(buf.last[0] - span_s, self.COURSE_FIT_ROWS)
        if len(rows) < 3 or rows[-1, 0] - rows[0, 0] < 0.8 * span_s:
            return None
        t_mid = 0.5 * (rows[0, 0] + rows[-1, 0])
        return wobble_fit(rows[:, 0], rows[:, 1:4], self._omega, t_mid)

    # ------------------------------------------------------------------ the loop
    def _solve(self, phi: float | None) -> SteeringSolution:
        kind, value = self.goal_kind, self.goal_value
        if kind == 'heading':
            key = ('heading', value)
            if key != self._solution_key:
                self._solution = self.steering.for_heading(value, self.travel_side, phi)
        else:
            c = self._guided_course(phi)
            key = ('course', round(c, 6))
            if key != self._solution_key:
                self._solution = self.steering.for_course(c, phi)
        self._solution_key = key
        return self._solution

    def position_window_s(self, sol: SteeringSolution | None) -> float:
        """Span of the position trend (see POSITION_WINDOW_TAU)."""
        k = self._gain(sol) if sol is not None else 0.0
        return self.POSITION_WINDOW_TAU / k if k > 0 else self.period_s

    def filtered_position(self, span_s: float) -> tuple[float, float, float] | None:
        """``(x, y, se)``: the trend of the positions over the last ``span_s`` (at least the
        heading window's poses) at the last pose, and the standard error of each coordinate
        (see :func:`~.pose_fit.position_fit`)."""
        buf = self._samples
        if not len(buf):
            return None
        rows = buf.rows_since(buf.last[0] - span_s)
        n = self.heading_window_samples()
        if len(rows) < n:
            rows = buf.last_rows(n)
        fit = position_fit(rows[:, 0], rows[:, 1:3], self._omega)
        if fit is None:
            return float(rows[-1, 1]), float(rows[-1, 2]), 0.0
        return fit

    def course_window_s(self, sol: SteeringSolution) -> float:
        k = self._gain(sol)
        span = self.COURSE_WINDOW_TAU / k if k > 0 else self.COURSE_WINDOW_MAX_S
        return min(max(span, self.COURSE_WINDOW_MIN_PERIODS * self.period_s),
                   self.COURSE_WINDOW_MAX_S)

    @property
    def control_period_s(self) -> float:
        """The configured period, or the measured one when updates come further apart (a
        simulation that cannot keep up with its clock skips ticks)."""
        return max(self.dt, self._dt_measured)

    def _gain(self, sol: SteeringSolution) -> float:
        k = self.GAIN * max(sol.slope_rad_s, sol.authority_rad_s)
        return min(k, 0.2 / self.control_period_s)

    def update(self, t_s: float) -> ControlOutput:
        """One control step at time ``t_s``: the forcing to command and the status."""
        status: dict[str, Any] = {'mode': self.goal_kind or 'idle', 'goal': self._goal_doc(),
                                  'arrived': self.arrived}
        measured = self.measured_heading()
        phi, rate_measured = measured if measured is not None else (None, None)
        if self.goal_kind is None or phi is None:
            status.update({'feasible': None, 'reason': 'no goal' if self.goal_kind is None
                           else 'no pose received yet'})
            return ControlOutput(None, status)
        dt = 0.0 if self._t_prev is None else max(0.0, t_s - self._t_prev)
        self._t_prev = t_s
        if dt > 0:
            self._dt_measured += (dt - self._dt_measured) * 0.1
        status['heading_rad'] = wrap_angle(phi)
        if self.goal_kind in ('course', 'pose'):
            ref = self._track[3] if self._track is not None else self._solution
            self._position = self.filtered_position(self.position_window_s(ref))
            status['position_se_m'] = self._position[2]
        if self.goal_kind == 'pose':
            x, y, se = self._position
            dist = math.hypot(self.goal_value[0] - x, self.goal_value[1] - y)
            status['distance_to_goal_m'] = dist
            status['tacking'] = False
            # The filtered position is uncertain by se per coordinate: arrive only when the
            # true distance is within the tolerance with that margin (the margin at most half
            # the tolerance, for a tracker too noisy to tell).
            if self.arrived or dist <= max(self.goal_tol - self.ARRIVAL_SIGMAS * se,
                                           0.5 * self.goal_tol):
                return self._arrival(status)
        self._guidance_dt, self._rate_prev = dt, rate_measured
        sol = self._solve(phi)
        status.update(sol.as_dict())
        if self.goal_kind == 'pose':
            status['tacking'] = self._tack is not None
        if self.goal_kind in ('course', 'pose'):
            status.update({'cross_track_error_m': self._cross_track,
                           'cross_flow_m_s': self._offset,
                           'track_course_rad': None if self._track is None
                           else self._track[2]})
        if sol.speed_m_s == 0.0 and sol.forcing[0] == 0.0 and sol.forcing[1] == 0.0:
            self.last_forcing = sol.forcing
            return ControlOutput(sol.forcing, status)
        target = sol.heading_rad
        e = self._heading_error(phi, target)
        self._heading_err_prev = e
        course_span = self.course_window_s(sol)
        meas = self.measured_course(course_span)
        slow = self.feedback and self._updates_too_slow(sol)
        status['stepping'] = slow
        if slow:
            forcing = self._stepping_forcing(sol, phi, e)
        elif self.feedback:
            forcing = self._feedback_forcing(sol, phi, e, rate_measured, dt)
        else:
            forcing = sol.forcing
        forcing = self.steering.safe(forcing)
        self.last_forcing = forcing
        course_goal = self._ground_course_goal(sol)
        status.update({
            'forcing': list(forcing), 'phi0': target, 'heading_error_rad': e,
            'course_measured_rad': None if meas is None else meas[0],
            'speed_measured_m_s': None if meas is None else meas[1],
            'course_error_rad': None if meas is None or course_goal is None
            or not math.isfinite(course_goal) else wrap_angle(meas[0] - course_goal),
        })
        if self.goal_kind == 'heading':
            status['heading_error_rad'] = wrap_angle(phi - self.goal_value)
        status['settled'] = self._settled(status)
        return ControlOutput(forcing, status)

    def _ground_course_goal(self, sol: SteeringSolution) -> float | None:
        """The course wanted over ground: the goal, a goal pose's track (or, before it is
        laid, the course steered for it), or the heading goal's course."""
        if self.goal_kind == 'course':
            return self.goal_value
        if self.goal_kind == 'pose':
            return self._track[2] if self._track is not None else sol.goal_rad
        return sol.course_rad

    def _arrival(self, status: dict[str, Any]) -> ControlOutput:
        """At the goal pose: zero forcing (or the last one held) from now on."""
        if not self.arrived:
            self.arrived = True
            if self.arrival_action == 'zero_forcing' or self.last_forcing is None:
                third = self.last_forcing[2] if self.last_forcing else None
                self.last_forcing = self.steering.zero_forcing(third)
        if self._solution is not None:      # the last state, for plots and logs
            status.update(self._solution.as_dict())
        status.update({'arrived': True, 'mode': 'arrived', 'feasible': True,
                       'reason': '', 'forcing': list(self.last_forcing),
                       'predicted_speed_m_s': 0.0 if self.arrival_action ==
                       'zero_forcing' else status.get('predicted_speed_m_s'),
                       'heading_error_rad': None, 'course_error_rad': None,
                       'settled': True})
        return ControlOutput(self.last_forcing, status)

    def _updates_too_slow(self, sol: SteeringSolution) -> bool:
        """Whether the updates come too far apart for the rate loop (SLOW_PERIOD_TAU)."""
        return sol.slope_rad_s * self.control_period_s > self.SLOW_PERIOD_TAU

    def _stepping_forcing(self, sol: SteeringSolution, phi: float, e: float
                          ) -> tuple[float, float, float]:
        """The forcing of slow updates: a stable state at most SLOW_STEP_RAD from ``phi``
        toward the target (``e = phi - target``, its sign kept through a half turn)."""
        if abs(e) <= self.SLOW_STEP_RAD:
            return sol.forcing
        waypoint = wrap_angle(phi - math.copysign(self.SLOW_STEP_RAD, e))
        return self.steering.for_heading(waypoint, 0, phi).forcing

    def _feedback_forcing(self, sol: SteeringSolution, phi: float, e: float,
                          rate_measured: float | None, dt: float
                          ) -> tuple[float, float, float]:
        """The forcing of the rate command ``-k (e + z / T_i)`` (docs/model.md, sec. 7)."""
        k = self._gain(sol)
        t_i = self.INTEGRAL_TIME / k if k > 0 else math.inf
        # Integrate only while the loop is stalled, within its linear range (sec. 7).
        band = min(self.INTEGRAL_BAND_RAD, sol.authority_rad_s / k) if k > 0 else 0.0
        stalled = (rate_measured is not None
                   and -rate_measured * math.copysign(1.0, e)
                   < self.INTEGRAL_STALL * k * abs(e))
        if abs(e) < band and stalled and dt > 0:
            self._z += e * dt
            z_max = 0.5 * sol.authority_rad_s * t_i / k if k > 0 else 0.0
            self._z = min(max(self._z, -z_max), z_max)
        rate = -k * (e + self._z / t_i)
        # A turn faster than MAX_TURN_PER_PERIOD per control period cannot be stopped in
        # time by a loop that sees the heading a period or two late.
        rate_max = self.MAX_TURN_PER_PERIOD_RAD / self.control_period_s
        rate = min(max(rate, -rate_max), rate_max)
        forcing, _ = self.steering.rate_forcing(sol, phi, rate)
        return forcing

    def _heading_error(self, phi: float, target: float) -> float:
        """``phi - target`` wrapped, except near half a turn: there the turn keeps the
        direction it started in (the wrapped error would flip sign as it crosses pi and the
        robot would dither at the antipode)."""
        e = wrap_angle(phi - target)
        if abs(e) > self.TURN_COMMIT_RAD:
            turn = -1 if e > 0 else 1               # direction the rate command turns
            if self._turn_sign is None:
                self._turn_sign = turn
            elif turn != self._turn_sign:
                e -= math.copysign(2 * math.pi, e)  # the same error, the other way round
        elif abs(e) < 0.5 * math.pi:
            self._turn_sign = None
        return e

    def _settled(self, status: dict) -> bool:
        if self.goal_kind == 'heading':
            return abs(status['heading_error_rad']) <= self.heading_tol
        ce = status.get('course_error_rad')
        return ce is not None and abs(ce) <= self.course_tol

    def _goal_doc(self) -> dict[str, Any] | None:
        if self.goal_kind is None:
            return None
        if self.goal_kind == 'pose':
            return {'kind': 'pose', 'x_m': self.goal_value[0], 'y_m': self.goal_value[1]}
        return {'kind': self.goal_kind, 'rad': self.goal_value}
