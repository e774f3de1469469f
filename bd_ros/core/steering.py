"""Steering by the forcing: invert the straight-line states, and close the loop on the pose.

Two parts, both ROS-free:

* :class:`Steering` inverts the corrected averaged model (physics.md sections 3-4): given a wanted
  heading or course and bounds on the forcing, it chooses the elliptic forcing ``(a, b, third)``
  whose **stable** straight-line state gives it, and reports what that state is (heading
  ``phi0``, ``Phi``, course, speed, time constant) and whether the goal was feasible.
* :class:`HeadingController` uses it for feedforward and corrects from the measured pose, so that
  it converges when the plant is not its model (full equations, parameters off by 20%).

Physics used (elliptic forcing ``g = (-a sin t, b cos t)``, physics.md section 4):

Spring robot. The mean rotation rate is, with ``d = a^2 - b^2``,
``dphi/dt = C(K) (d sin 2phi + 2abK)``, ``C(K) = eps^2 gamma^2 K / (4 (1 + K^2))``, so
``sin 2phi0 = Phi = -2abK/d``, stable where ``K d cos 2phi0 < 0``, travelling along
``sign(mu a b) sigma(phi0)`` at ``eps^2 |mu gamma a b| / 2``. Writing ``(a, b) = r (cos th,
sin th)``, a stable state at ``phi0`` needs ``(cos 2th, sin 2th) ~ sign(cos 2phi0) (-K, sin
2phi0)``: only the ratio ``b/a`` and ``K`` set the heading, ``|ab|`` sets the speed, and
``sign(ab) = sign(sin 4phi0)``. Hence the side of travel is **fixed by the heading**
(course ``= phi0 + sign(mu) sign(sin 4 phi0) pi/2``) and a course fixes the heading uniquely;
``phi0`` and ``phi0 + pi`` are both stable for the same forcing and travel opposite ways, so a
course reversal is a half turn of the axis. Degenerate goals: headings on the forcing axes
(``sin 2phi0 = 0``) need ``ab = 0`` (no propulsion); headings on the diagonals
(``cos 2phi0 = 0``) are only marginally stable.

Rod robot (``l = L + A sin wt``): ``dphi/dt = eps^2 gamma (a/2) (sin phi + gamma b)``, so
``sin phi0 = Phi = -gamma b``, stable where ``a cos phi0 < 0`` (one stable heading per forcing:
the rate has period 2 pi), velocity as for the spring; ``sign(ab) = sign(sin 2 phi0)``, so
again the heading fixes the side and a course the heading. ``|b| <= max_amplitude`` limits the
headings to ``|sin phi0| <= gamma max_amplitude``. The rod amplitude is the robot's configured
one (the third command entry is not steered).

Speed preference. ``set``: the wanted ``|ab|``, and the largest stiffness the amplitude bound
allows (the convergence rate grows with ``K`` at fixed ``|ab|``). ``fastest``: amplitudes at the
bound and the stiffness that maximises speed x convergence rate. The literal maximum speed
(``K -> 0``, ``a -> b``) has an unbounded time constant, so it is never chosen: beyond this
optimum every gain in speed costs more in convergence. A ``set`` speed above it is reported as
infeasible and the ``fastest`` state commanded.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar

from .averaged import MeanRates, wrap_angle
from .forcing import Forcing
from .params import RobotParams, finite_number

__all__ = ['SPEED_MODES', 'ARRIVAL_ACTIONS', 'SteeringBounds', 'SteeringSolution', 'Steering',
           'HeadingController', 'ControlOutput']

SPEED_MODES = ('fastest', 'set')
ARRIVAL_ACTIONS = ('zero_forcing', 'hold')

#: Default distance (rad) kept from degenerate headings (forcing axes and diagonals, see the
#: module docstring); a goal closer than this is infeasible and the nearest heading this far
#: from it is commanded.
DEFAULT_MARGIN_RAD = math.radians(0.5)
#: Relative slack when checking a computed forcing against its bounds (rounding only).
_BOUND_SLACK = 1e-12
#: Absolute slack (rad) when checking a goal against the margin, so that a nearest achievable
#: goal, placed exactly at the margin, is itself achievable despite rounding.
_ANGLE_SLACK = 1e-12
#: Directions tried when the feedback asks for more rotation than the feedforward ellipse gives.
_N_TURN_DIRECTIONS = 72


@dataclass(frozen=True)
class SteeringBounds:
    """What the steering may command.

    Parameters
    ----------
    max_amplitude_m_s2 : float
        Bound on ``|a|`` and ``|b|`` [m/s^2]; keep it at or below the dynamics node's.
    min_stiffness_n_m, max_stiffness_n_m : float
        Bounds on the commanded stiffness [N/m] (spring robot).
    speed_mode : {'fastest', 'set'}
    target_speed_m_s : float
        Wanted speed when ``speed_mode`` is ``set`` [m/s].
    margin_rad : float
        Distance kept from degenerate headings (see :data:`DEFAULT_MARGIN_RAD`).
    """

    max_amplitude_m_s2: float
    min_stiffness_n_m: float = 0.0
    max_stiffness_n_m: float = 1e-3
    speed_mode: str = 'fastest'
    target_speed_m_s: float = 0.0
    margin_rad: float = DEFAULT_MARGIN_RAD

    def __post_init__(self):
        for name in ('max_amplitude_m_s2', 'min_stiffness_n_m', 'max_stiffness_n_m',
                     'target_speed_m_s', 'margin_rad'):
            if finite_number(name, getattr(self, name)) < 0.0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)!r}')
        if self.min_stiffness_n_m > self.max_stiffness_n_m:
            raise ValueError(f'min_stiffness_n_m ({self.min_stiffness_n_m!r}) must not exceed '
                             f'max_stiffness_n_m ({self.max_stiffness_n_m!r})')
        if self.speed_mode not in SPEED_MODES:
            raise ValueError(f"speed_mode must be one of {', '.join(SPEED_MODES)}, "
                             f'got {self.speed_mode!r}')
        if self.margin_rad >= math.pi / 8:
            raise ValueError(f'margin_rad must be < pi/8, got {self.margin_rad!r}')


@dataclass(frozen=True)
class SteeringSolution:
    """The forcing chosen for a goal and the straight-line state it gives (SI units).

    Attributes
    ----------
    goal_kind : {'heading', 'course'}
    goal_rad : float
        The goal as asked (wrapped to ``(-pi, pi]``).
    forcing : tuple (a, b, third)
        ``a``, ``b`` [m/s^2] and the stiffness [N/m] (spring) or rod amplitude [m] (rod),
        within the bounds.
    heading_rad : float
        ``phi0`` of the chosen stable state (the goal itself if feasible).
    course_rad : float
        Its direction of travel.
    Phi : float
        ``sin 2 phi0`` (spring) or ``sin phi0`` (rod): what the forcing sets.
    speed_m_s, time_constant_s : float
        Predicted speed and linear time constant ``1/|d(dphi/dt)/dphi|`` of the state.
    travel_side : int
        +1 if it travels along ``+sigma(phi0)``, -1 along ``-sigma``, 0 if it does not travel.
    feasible : bool
        Whether the goal itself is produced within the bounds.
    reason : str
        Why not (empty when feasible).
    authority_rad_s : float
        Largest rotation rate the chosen amplitudes and stiffness give near ``phi0`` by changing
        the ellipse alone (used by the feedback).
    """

    goal_kind: str
    goal_rad: float
    forcing: tuple[float, float, float]
    heading_rad: float
    course_rad: float
    Phi: float
    speed_m_s: float
    time_constant_s: float
    travel_side: int
    feasible: bool
    reason: str
    authority_rad_s: float
    # Internals for the feedback: stiffness group K (spring), ellipse size r (dimensionless;
    # rod: |a|), and which branch is the stable one (spring: sign of cos 2 phi0; rod: sign of
    # a, i.e. of -cos phi0).
    K: float = field(default=0.0, repr=False)
    r: float = field(default=0.0, repr=False)
    branch: int = field(default=1, repr=False)

    @property
    def slope_rad_s(self) -> float:
        return 0.0 if not math.isfinite(self.time_constant_s) else 1.0 / self.time_constant_s

    def as_dict(self) -> dict[str, Any]:
        return {
            'goal_kind': self.goal_kind, 'goal_rad': self.goal_rad,
            'forcing': list(self.forcing), 'phi0': self.heading_rad,
            'course_rad': self.course_rad, 'Phi': self.Phi,
            'predicted_speed_m_s': self.speed_m_s,
            'time_constant_s': _json_float(self.time_constant_s),
            'travel_side': self.travel_side, 'feasible': self.feasible, 'reason': self.reason,
        }


def _json_float(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _sign(x: float) -> int:
    return 1 if x > 0 else (-1 if x < 0 else 0)


def _q(w):
    """``sqrt(1 + w^2) - w`` without cancellation: ``|b/a|`` when the heading needs
    ``tan 2th = sin 2phi0 / K`` and ``w = K / |sin 2 phi0|``."""
    return 1.0 / (np.sqrt(1.0 + np.square(w)) + w)


class Steering:
    """Inversion of the straight-line states of the corrected averaged model.

    Parameters
    ----------
    robot : RobotParams
        The robot the steering assumes (its stiffness / rod amplitude is only a default).
    bounds : SteeringBounds
    """

    def __init__(self, robot: RobotParams, bounds: SteeringBounds):
        if not isinstance(robot, RobotParams):
            raise ValueError(f'robot must be a RobotParams, got {type(robot).__name__}')
        if not isinstance(bounds, SteeringBounds):
            raise ValueError(f'bounds must be a SteeringBounds, got {type(bounds).__name__}')
        self.robot, self.bounds = robot, bounds
        self.is_rod = robot.robot_type == 'rod'
        p = robot.dimensionless()
        self._p = p
        self._omega = robot.omega_rad_s
        self._V = robot.velocity_scale_m_s
        self._eps2 = p.eps ** 2
        self._gamma, self._mu, self._kappa = p.gamma, p.mu, p.kappa
        self._A = bounds.max_amplitude_m_s2 / 1.0   # dimensionless amplitude (G_SCALE = 1)
        if self.is_rod:
            self._Kmin = self._Kmax = 0.0
        else:
            self._Kmin = self.K_of_stiffness(bounds.min_stiffness_n_m)
            self._Kmax = self.K_of_stiffness(bounds.max_stiffness_n_m)
        # v_SI = speed_coef * |ab| (physics.md sec. 4: eps^2 |mu gamma a b| / 2, times L omega).
        self._speed_coef = 0.5 * self._eps2 * abs(self._mu * self._gamma) * self._V

    # ------------------------------------------------------------------ units
    def K_of_stiffness(self, stiffness_n_m: float) -> float:
        """``K = 2 k / kappa`` with ``k = stiffness / (6 pi eta R omega)`` (eq. eqn-l-A)."""
        return 2.0 * stiffness_n_m / (self.robot.stiffness_scale_n_m * self._kappa)

    def stiffness_of_K(self, K: float) -> float:
        return K * self._kappa * self.robot.stiffness_scale_n_m / 2.0

    @property
    def third(self) -> float:
        """The rod amplitude commanded with every rod forcing [m]."""
        return self.robot.rod_amplitude_m

    # ------------------------------------------------------------------ closed forms
    def _C(self, K: float) -> float:
        return self._eps2 * self._gamma ** 2 * K / (4.0 * (1.0 + K * K))

    def rotation_rate(self, phi: float, forcing) -> float:
        """Mean rotation rate [rad/s] at heading ``phi`` under ``forcing`` (closed form)."""
        a, b, third = forcing
        if self.is_rod:
            w = self._eps2 * self._gamma * 0.5 * a * (math.sin(phi) + self._gamma * b)
        else:
            K = self.K_of_stiffness(third)
            w = self._C(K) * ((a * a - b * b) * math.sin(2 * phi) + 2 * a * b * K)
        return w * self._omega

    def travel_side_at(self, heading: float) -> int:
        """Side of travel (+1: ``+sigma``) of a stable state at ``heading``."""
        k = 2.0 if self.is_rod else 4.0
        return _sign(self._mu) * _sign(math.sin(k * heading))

    def heading_for_course(self, course: float) -> float:
        """The unique heading whose stable state travels along ``course`` (degenerate courses
        give a degenerate heading: see :meth:`for_course`)."""
        mu = _sign(self._mu)
        if self.is_rod:
            # sign(ab) = sign(sin 2 phi0) and phi0 = c -+ pi/2 give c + sign(mu sin 2c) pi/2.
            return wrap_angle(course + 0.5 * math.pi * mu * _sign(math.sin(2 * course)))
        # sign(ab) = sign(sin 4 phi0) = sign(sin 4c): phi0 = c - sign(mu sin 4c) pi/2.
        return wrap_angle(course - 0.5 * math.pi * mu * _sign(math.sin(4 * course)))

    def stable_states(self, forcing) -> list:
        """Stable straight-line states of ``forcing`` from the core's general computation
        (:class:`~bd_ros.core.averaged.MeanRates`), dimensionless."""
        a, b, third = forcing
        p = (self.robot.dimensionless(rod_amplitude_m=third) if self.is_rod
             else self.robot.dimensionless(stiffness_n_m=third))
        return [s for s in MeanRates(p, Forcing.elliptic(float(a), float(b))).rectilinear_states()
                if s.stable]

    # ------------------------------------------------------------------ bounds
    def safe(self, forcing) -> tuple[float, float, float]:
        """``forcing`` clipped into the bounds; a non-finite one becomes zero forcing.

        The last line of defence before publishing: the result is never rejected by a
        dynamics node whose bounds contain these.
        """
        A = self.bounds.max_amplitude_m_s2
        try:
            a, b, third = (float(v) for v in forcing)
        except (TypeError, ValueError):
            a = b = third = math.nan
        if not (math.isfinite(a) and math.isfinite(b)):
            a = b = 0.0
        a, b = min(max(a, -A), A), min(max(b, -A), A)
        if self.is_rod:
            third = self.third
        else:
            lo, hi = self.bounds.min_stiffness_n_m, self.bounds.max_stiffness_n_m
            third = lo if not math.isfinite(third) else min(max(third, lo), hi)
        return a, b, third

    def zero_forcing(self, third: float | None = None) -> tuple[float, float, float]:
        """No forcing (the robot stops), keeping a valid third entry."""
        return self.safe((0.0, 0.0, self.third if third is None else third))

    # ------------------------------------------------------------------ inversion
    def for_heading(self, heading_rad: float, travel_side: int = 0,
                    current_heading: float | None = None) -> SteeringSolution:
        """The forcing whose stable state has heading ``heading_rad``.

        ``travel_side`` (+1, -1, or 0 for either) is checked, not chosen: the side is fixed by
        the heading (module docstring); a mismatch is reported as infeasible and the heading
        kept. ``current_heading`` breaks ties when a degenerate goal has two nearest
        achievable headings.
        """
        h = wrap_angle(finite_number('heading_rad', heading_rad))
        if travel_side not in (-1, 0, 1):
            raise ValueError(f'travel_side must be -1, 0 or 1, got {travel_side!r}')
        sol = self._solve_heading(h, 'heading', h, current_heading)
        if travel_side and sol.travel_side and travel_side != sol.travel_side:
            why = (f'at heading {math.degrees(sol.heading_rad):.2f} deg the robot can only '
                   f'travel along {"+" if sol.travel_side > 0 else "-"}sigma (course '
                   f'{math.degrees(sol.course_rad):.2f} deg); for the other side use heading '
                   f'{math.degrees(wrap_angle(sol.heading_rad + math.pi)):.2f} deg '
                   f'or a course goal')
            sol = replace(sol, feasible=False, reason=_join(sol.reason, why))
        return sol

    def for_course(self, course_rad: float, current_heading: float | None = None
                   ) -> SteeringSolution:
        """The forcing whose stable state travels along ``course_rad``."""
        c = wrap_angle(finite_number('course_rad', course_rad))
        why = self._unsteerable_reason() or ('' if self._mu != 0 else
                                             'equal spheres (mu = 0): the robot does not travel')
        if why:
            return self._nothing('course', c, why)
        m = self.bounds.margin_rad
        # Degenerate courses: those whose heading lies on a forcing axis or diagonal
        # (rod: on an axis), i.e. courses at multiples of pi/4 (rod: pi/2).
        step = math.pi / 2 if self.is_rod else math.pi / 4
        nearest = step * round(c / step)
        reason = ''
        target = c
        if abs(c - nearest) < m - _ANGLE_SLACK:
            options = [wrap_angle(nearest - m), wrap_angle(nearest + m)]
            # No needless half turn: the two neighbours have headings pi apart; take the one
            # whose heading is nearer the current axis (then the one nearer the goal).
            def cost(o):
                near_goal = abs(wrap_angle(o - c))
                if current_heading is None:
                    return (near_goal,)
                return (round(abs(wrap_angle(self.heading_for_course(o) - current_heading)), 9),
                        near_goal)
            target = min(options, key=cost)
            kind = 'an axis' if (self.is_rod or round(c / step) % 2 == 0) else 'a diagonal'
            reason = (f'course {math.degrees(c):.2f} deg puts the heading on {kind} of the '
                      f'forcing frame (no propulsion, or only marginal stability); nearest '
                      f'achievable course {math.degrees(target):.2f} deg')
        sol = self._solve_heading(self.heading_for_course(target), 'course', c, current_heading)
        if reason:
            sol = replace(sol, feasible=False, reason=_join(reason, sol.reason))
        elif sol.feasible and abs(wrap_angle(sol.course_rad - c)) > 1e-9:
            sol = replace(sol, feasible=False, reason=_join(
                sol.reason, f'nearest achievable course {math.degrees(sol.course_rad):.2f} deg'))
        return sol

    def _unsteerable_reason(self) -> str:
        if self._eps2 == 0.0:
            return 'excess_mass_kg = 0: the forcing exerts no torque on the robot'
        if self.bounds.max_amplitude_m_s2 == 0.0:
            return 'max_amplitude_m_s2 = 0: no forcing allowed'
        if not self.is_rod and self._Kmax == 0.0:
            return ('max_stiffness_n_m = 0: a spring without stiffness has no preferred heading '
                    '(the rotation rate is proportional to K)')
        return ''

    def _nothing(self, kind: str, goal: float, reason: str) -> SteeringSolution:
        f = self.zero_forcing(self.third if self.is_rod else self.bounds.min_stiffness_n_m)
        return SteeringSolution(kind, goal, f, goal, math.nan, math.nan, 0.0, math.inf, 0,
                                False, reason + '; commanding zero forcing', 0.0)

    def _solve_heading(self, h: float, kind: str, goal: float,
                       current_heading: float | None) -> SteeringSolution:
        why = self._unsteerable_reason()
        if why:
            return self._nothing(kind, goal, why)
        if self.is_rod:
            return self._solve_rod(h, kind, goal, current_heading)
        return self._solve_spring(h, kind, goal, current_heading)

    # -- spring
    def _solve_spring(self, h: float, kind: str, goal: float,
                      current_heading: float | None) -> SteeringSolution:
        m = self.bounds.margin_rad
        reasons = []
        # Keep at least m from the forcing axes (multiples of pi/2: no propulsion) and the
        # diagonals (odd multiples of pi/4: marginal stability).
        quarter = math.pi / 4
        j = round(h / quarter)
        if abs(h - j * quarter) < m - _ANGLE_SLACK:
            cands = [wrap_angle(j * quarter - m), wrap_angle(j * quarter + m)]
            ref = h if current_heading is None else current_heading
            t = min(cands, key=lambda o: (round(abs(wrap_angle(o - ref)), 9),
                                          abs(wrap_angle(o - h))))
            kind_txt = 'an axis' if j % 2 == 0 else 'a diagonal'
            why = ('no propulsion (ab = 0)' if j % 2 == 0
                   else 'only marginally stable (cos 2 phi0 = 0)')
            reasons.append(f'heading {math.degrees(h):.2f} deg is on {kind_txt} of the forcing '
                           f'frame: {why}; nearest achievable heading {math.degrees(t):.2f} deg')
            h = t
        s, c = math.sin(2 * h), math.cos(2 * h)
        A = self._A
        K_fast = self._fastest_K(abs(s))
        r_fast, th_fast = self._ellipse_at_box(s, c, K_fast)
        P_fast = 0.5 * r_fast ** 2 * abs(math.sin(2 * th_fast))
        if self.bounds.speed_mode == 'set':
            P = self.bounds.target_speed_m_s / self._speed_coef if self._speed_coef else 0.0
            if P <= 0.0:
                reasons.append('target_speed_m_s = 0: every straight-line state travels; '
                               'commanding the slowest one the bounds allow')
                P = min(P_fast, 1e-12 * A * A) if A > 0 else 0.0
            if P > P_fast * (1 + 1e-9):
                reasons.append(f'target_speed_m_s = {self.bounds.target_speed_m_s:.3g} m/s is '
                               f'above the fastest speed within the bounds at this heading, '
                               f'{P_fast * self._speed_coef:.3g} m/s; commanding that')
                K, r, th = K_fast, r_fast, th_fast
            else:
                # Largest K whose ellipse with |ab| = P fits the box (module docstring).
                R = A * A / P
                K = min(self._Kmax, abs(s) * (R * R - 1) / (2 * R))
                K = max(K, K_fast)
                th = self._theta(s, c, K)
                r = math.sqrt(2 * P / abs(math.sin(2 * th)))
        else:
            K, r, th = K_fast, r_fast, th_fast
        a, b = r * math.cos(th), r * math.sin(th)
        scale = max(abs(a), abs(b)) / A
        if scale > 1.0:   # rounding only
            a, b, r = a / scale, b / scale, r / scale
        forcing = self.safe((a, b, self.stiffness_of_K(K)))
        K = self.K_of_stiffness(forcing[2])
        a, b = forcing[0], forcing[1]
        d = a * a - b * b
        Phi = -2 * a * b * K / d if d else math.copysign(math.inf, -a * b * K)
        slope = 2 * self._C(K) * d * c          # d/dphi of C(K)(d sin 2phi + 2abK) at phi0
        tau = math.inf if slope >= 0 else 1.0 / (-slope * self._omega)
        side = self.travel_side_at(h) if a * b != 0 else 0
        course = wrap_angle(h + side * math.pi / 2) if side else math.nan
        auth = self._C(K) * r * r * math.hypot(s, K) * self._omega
        return SteeringSolution(kind, goal, forcing, h, course, Phi,
                                self._speed_coef * abs(a * b), tau, side, not reasons,
                                '; '.join(reasons), auth, K=K, r=r, branch=1 if c >= 0 else -1)

    @staticmethod
    def _theta(s: float, c: float, K: float) -> float:
        """Ellipse angle of the stable state at ``sin 2phi0 = s``, ``cos 2phi0 = c``:
        ``(cos 2th, sin 2th) ~ sign(c) (-K, s)`` (module docstring)."""
        sg = 1.0 if c >= 0 else -1.0
        return 0.5 * math.atan2(sg * s, -sg * K)

    def _ellipse_at_box(self, s: float, c: float, K: float) -> tuple[float, float]:
        th = self._theta(s, c, K)
        return self._A / max(abs(math.cos(th)), abs(math.sin(th))), th

    def _fastest_K(self, s_abs: float) -> float:
        """``K`` in the bounds maximising speed x convergence rate at the box,
        ``q(K/|s|)^2 K^2 / (1 + K^2)`` (both scale with the same amplitude factor)."""
        lo, hi = self._Kmin, self._Kmax
        if hi <= lo or s_abs == 0.0:
            return hi

        def merit(K):
            return np.square(_q(K / s_abs)) * K * K / (1.0 + K * K)

        lo_pos = lo if lo > 0 else min(hi * 1e-9, s_abs * 1e-6)
        grid = np.geomspace(lo_pos, hi, 97)
        vals = merit(grid)
        i = int(np.argmax(vals))
        a_, b_ = math.log(grid[max(i - 1, 0)]), math.log(grid[min(i + 1, len(grid) - 1)])
        if b_ > a_:
            res = minimize_scalar(lambda x: -merit(math.exp(x)), bounds=(a_, b_),
                                  method='bounded', options={'xatol': 1e-10})
            if res.success and -res.fun >= vals[i]:
                return float(min(max(math.exp(res.x), lo), hi))
        return float(grid[i])

    # -- rod
    def _solve_rod(self, h: float, kind: str, goal: float,
                   current_heading: float | None) -> SteeringSolution:
        m = self.bounds.margin_rad
        A, g = self._A, self._gamma
        reasons = []
        sin_max = min(g * A, math.cos(m))     # |b| <= A, and keep m from cos phi0 = 0
        sin_min = math.sin(m)                 # keep m from b = 0 (no propulsion)
        if sin_max < sin_min:
            return self._nothing(kind, goal, f'max_amplitude_m_s2 = {A:g} cannot tilt the rod '
                                             f'robot off its forcing axis (needs |b| >= '
                                             f'{sin_min / g:.3g} m/s^2)')
        sh, ch = math.sin(h), math.cos(h)
        if abs(sh) > sin_max * (1 + _BOUND_SLACK) or abs(sh) < sin_min * (1 - _BOUND_SLACK):
            ref = h if current_heading is None else current_heading
            new_s = math.copysign(min(max(abs(sh), sin_min), sin_max),
                                  sh if sh != 0 else math.sin(ref) or 1.0)
            new_c = math.copysign(math.sqrt(1 - new_s ** 2), ch if ch != 0 else
                                  math.cos(ref) or 1.0)
            t = math.atan2(new_s, new_c)
            if abs(sh) > sin_max and g * A < math.cos(m):
                why = (f'|sin phi0| = {abs(sh):.3f} needs |b| = {abs(sh) / g:.3g} m/s^2 > '
                       f'max_amplitude_m_s2 = {A:g}')
            elif abs(sh) > sin_max:
                why = 'the heading is perpendicular to the forcing axis (marginal stability)'
            else:
                why = 'the heading is on the forcing axis (b = 0: no propulsion)'
            reasons.append(f'heading {math.degrees(h):.2f} deg: {why}; nearest achievable '
                           f'heading {math.degrees(t):.2f} deg')
            h, sh, ch = t, new_s, new_c
        b = -sh / g                            # physics.md sec. 4: sin phi0 = -gamma b
        a_mag = A
        if self.bounds.speed_mode == 'set':
            P = self.bounds.target_speed_m_s / self._speed_coef if self._speed_coef else 0.0
            if P > A * abs(b) * (1 + 1e-9):
                reasons.append(f'target_speed_m_s = {self.bounds.target_speed_m_s:.3g} m/s is '
                               f'above the fastest speed within the bounds at this heading, '
                               f'{A * abs(b) * self._speed_coef:.3g} m/s; commanding that')
            else:
                a_mag = max(P / abs(b), 1e-12 * A)
        a = -math.copysign(a_mag, ch)          # stable: a cos phi0 < 0
        forcing = self.safe((a, b, self.third))
        a, b = forcing[0], forcing[1]
        slope = self._eps2 * g * 0.5 * a * ch
        tau = math.inf if slope >= 0 else 1.0 / (-slope * self._omega)
        side = self.travel_side_at(h)
        course = wrap_angle(h + side * math.pi / 2) if side else math.nan
        auth = self._eps2 * g * 0.5 * abs(a) * (abs(sh) + g * A) * self._omega
        return SteeringSolution(kind, goal, forcing, h, course, -g * b,
                                self._speed_coef * abs(a * b), tau, side, not reasons,
                                '; '.join(reasons), auth, K=0.0, r=abs(a),
                                branch=1 if a >= 0 else -1)

    # ------------------------------------------------------------------ feedback
    def rate_forcing(self, sol: SteeringSolution, phi: float, rate_rad_s: float
                     ) -> tuple[tuple[float, float, float], float]:
        """A forcing whose model rotation rate at heading ``phi`` is ``rate_rad_s``.

        At ``phi = sol.heading_rad`` and zero rate this is ``sol.forcing``. Near it only the
        ellipse changes (same size and stiffness, stable branch); when that cannot give the
        rate, the strongest turning forcing within the bounds is used (spring: any ellipse, up
        to the stiffness bound; rod: any ``a``, ``b``). Returns the forcing and its model rate.
        """
        if sol.r == 0.0 and sol.authority_rad_s == 0.0:   # nothing to steer with
            return sol.forcing, 0.0
        w = rate_rad_s / self._omega
        if self.is_rod:
            return self._rate_rod(sol, phi, w)
        return self._rate_spring(sol, phi, w)

    def _rate_spring(self, sol, phi, w):
        K, r, A = sol.K, sol.r, self._A
        s2 = math.sin(2 * phi)
        M = math.hypot(s2, K)
        cap = self._C(K) * r * r * M
        st = self.stiffness_of_K(K)
        if cap > 0 and abs(w) <= cap:
            nu = w / cap
            beta = math.atan2(s2, K)
            two_th = (math.pi - math.asin(nu) - beta) if sol.branch > 0 else (math.asin(nu) - beta)
            a, b = r * math.cos(0.5 * two_th), r * math.sin(0.5 * two_th)
            if a * sol.forcing[0] + b * sol.forcing[1] < 0:
                a, b = -a, -b          # the same forcing half a period later: stay continuous
            over = max(abs(a), abs(b)) / A if A > 0 else 0.0
            if over > 1.0:             # shrink the ellipse into the box: same sign of rate
                a, b = a / over, b / over
            f = self.safe((a, b, st))
            return f, self.rotation_rate(phi, f)
        # Turning: all ellipses at the box, at the feedforward stiffness and at the bound.
        th = np.linspace(-math.pi / 2, math.pi / 2, _N_TURN_DIRECTIONS, endpoint=False)
        rbox = A / np.maximum(np.abs(np.cos(th)), np.abs(np.sin(th)))
        best = None
        for Kc in {K, self._Kmax}:
            rates = self._C(Kc) * rbox ** 2 * (np.cos(2 * th) * s2 + Kc * np.sin(2 * th))
            ok = np.flatnonzero(rates * w > 0)
            if ok.size == 0:
                continue
            i = ok[np.argmin(np.abs(rates[ok] - w))]
            if best is None or abs(rates[i] - w) < abs(best[0] - w):
                best = (rates[i], rbox[i] * math.cos(th[i]), rbox[i] * math.sin(th[i]), Kc)
        if best is None:
            return self.safe((0.0, 0.0, st)), 0.0
        f = self.safe((best[1], best[2], self.stiffness_of_K(best[3])))
        return f, self.rotation_rate(phi, f)

    def _rate_rod(self, sol, phi, w):
        A, g = self._A, self._gamma
        sphi = math.sin(phi)
        a = sol.branch * sol.r                 # the feedforward a (its sign: stable branch)
        k = self._eps2 * g * 0.5
        if a != 0.0:
            b = (w / (k * a) - sphi) / g
            if abs(b) <= A * (1 + _BOUND_SLACK):     # (the feedforward b may sit on the bound)
                f = self.safe((a, b, self.third))
                return f, self.rotation_rate(phi, f)
        cands = []
        for aa in (A, -A):
            for bb in (A, -A, (w / (k * aa) - sphi) / g):
                bb = min(max(bb, -A), A)
                cands.append((k * aa * (sphi + g * bb), aa, bb))
        ok = [c for c in cands if c[0] * w > 0] or [min(cands, key=lambda c: abs(c[0] - w))]
        rate, aa, bb = min(ok, key=lambda c: abs(c[0] - w))
        f = self.safe((aa, bb, self.third))
        return f, self.rotation_rate(phi, f)


def _join(*parts: str) -> str:
    return '; '.join(p for p in parts if p)


# ====================================================================== closed loop

class _PoseBuffer:
    """Recent poses ``(t, x, y, yaw)`` (yaw unwrapped), as rows of an array, for window fits."""

    def __init__(self, horizon_s: float):
        self.horizon = horizon_s
        self.clear()

    def clear(self):
        self.rows: list[tuple[float, float, float, float]] = []
        self.head = 0

    def __len__(self):
        return len(self.rows) - self.head

    def append(self, t, x, y, yaw):
        self.rows.append((t, x, y, yaw))
        while self.head < len(self.rows) and self.rows[self.head][0] < t - self.horizon:
            self.head += 1
        if self.head > 1024 and self.head > len(self.rows) // 2:
            self.rows = self.rows[self.head:]
            self.head = 0

    @property
    def last(self):
        return self.rows[-1]

    def times(self, n: int) -> list[float]:
        return [r[0] for r in self.rows[max(self.head, len(self.rows) - n):]]

    def last_rows(self, n: int) -> np.ndarray:
        """The last ``n`` rows (fewer if there are not so many), shape ``(m, 4)``."""
        return np.array(self.rows[max(self.head, len(self.rows) - n):], dtype=float)

    def rows_since(self, t_start: float) -> np.ndarray:
        lo, hi = self.head, len(self.rows)
        while lo < hi:                          # bisect on time
            mid = (lo + hi) // 2
            if self.rows[mid][0] < t_start:
                lo = mid + 1
            else:
                hi = mid
        return np.array(self.rows[lo:], dtype=float)


def _wobble_fit(t: np.ndarray, values: np.ndarray, omega: float, t_eval: float
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """Mean trend of ``values`` (shape ``(m, k)``) sampled at times ``t``: least squares on
    ``1, t`` and the first two harmonics of the forcing frequency ``omega``, so that the full
    model's fast wobble is fitted out whatever the sample times. Returns the trend's value at
    ``t_eval`` and its slope (each shape ``(k,)``), or ``None`` with fewer than two samples.

    When the sample phases do not spread over the forcing period (poses in step with it) the
    wobble cannot be told from the mean and the harmonics are left out.
    """
    m = len(t)
    if m < 2 or t[-1] - t[0] <= 0:
        return None
    tt = t - t_eval
    cols = [np.ones(m), tt]
    if m >= _WOBBLE_MIN_SAMPLES:
        for j in (1, 2):
            ph = np.exp(1j * j * omega * t)
            if abs(ph.mean()) < _WOBBLE_PHASE_SPREAD:
                cols += [ph.real, ph.imag]
    A = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(A, values, rcond=None)
    return coef[0], coef[1]


#: Samples needed before the wobble harmonics are fitted, and the largest resultant length of
#: the sample phases (1: all in step) at which a harmonic is still fitted.
_WOBBLE_MIN_SAMPLES = 10
_WOBBLE_PHASE_SPREAD = 0.7


@dataclass(frozen=True)
class ControlOutput:
    """One control update: the forcing to publish (``None``: publish nothing) and the status."""

    forcing: tuple[float, float, float] | None
    status: dict[str, Any]


class HeadingController:
    """Feedforward from :class:`Steering` plus feedback on the measured pose.

    Heading loop: a rate command ``dphi/dt = -k (e + z / T_i)``, with ``e`` the measured heading
    minus the target and ``z`` its integral, realised with :meth:`Steering.rate_forcing`
    (which gives the feedforward forcing itself at ``e = 0``). ``k`` is GAIN times the faster of
    the chosen state's own convergence rate and its rotation authority, so the loop converges
    faster than the open-loop state and does not rely on that state being stable (diagonal
    headings, a mismatched model). The rate is capped at MAX_TURN_PER_PERIOD_RAD per control
    period (a loop that sees the heading a period late cannot stop a faster turn) and ``k`` at
    0.2 per period. The integral removes the offset a mismatched model leaves; it integrates
    only while the loop is *stalled* (the heading closes on the target at less than
    INTEGRAL_STALL of the rate asked for), so a transient does not wind it up.

    Measurements: the heading is the trend of the yaw over a window of a few forcing periods,
    fitted by least squares together with the first two harmonics of the forcing frequency
    (which removes the full model's fast wobble for any sample times, and has no lag at the
    last pose); the course is the direction of the same kind of trend of the positions over a
    longer window. For course goals the heading
    target is trimmed by the measured angle between travel and the mean axis (zero in the
    averaged model; the full model travels within ~0.15 deg of perpendicular), taken only from
    windows in which the heading stayed settled.

    Works when there are ~25 or more control periods per time constant of the chosen state
    (the default robot at the default 10 Hz has ~100); a reversal takes about
    ``pi / min(plant turning rate, MAX_TURN_PER_PERIOD_RAD / period)``.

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
    #: Course window, in closed-loop time constants (clamped to [COURSE_WINDOW_MIN_PERIODS
    #: forcing periods, COURSE_WINDOW_MAX_S]).
    COURSE_WINDOW_TAU = 1.0
    COURSE_WINDOW_MIN_PERIODS = 40
    COURSE_WINDOW_MAX_S = 60.0
    #: Beyond this heading error (rad) a turn keeps its direction (see _heading_error).
    TURN_COMMIT_RAD = math.radians(150.0)
    #: Largest heading change commanded per control period (rad).
    MAX_TURN_PER_PERIOD_RAD = 0.16
    #: Largest heading trim (rad) the measured course may ask for.
    COURSE_TRIM_MAX_RAD = math.radians(5.0)
    #: Goal pose: a goal whose bearing is this close to a degenerate course is reached by
    #: tacking (see _pose_course).
    NO_GO_RAD = math.radians(5.0)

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
        self._samples = _PoseBuffer(self.COURSE_WINDOW_MAX_S)
        self._omega = steering.robot.omega_rad_s
        self._last_yaw: float | None = None
        self._reset_loop()
        self.last_forcing: tuple[float, float, float] | None = None

    # ------------------------------------------------------------------ goals
    def _reset_loop(self):
        self._z = 0.0
        self._turn_sign: int | None = None
        self._settled_since: float | None = None
        self._trim = 0.0
        self._t_prev: float | None = None
        self.arrived = False
        self._solution: SteeringSolution | None = None
        self._solution_key = None
        self._tack: tuple[float, int] | None = None   # goal pose: (degenerate course, side)

    def set_heading_goal(self, heading_rad: float) -> None:
        """New heading goal; raises ``ValueError`` (goal unchanged) if not finite."""
        h = finite_number('heading goal', heading_rad)
        self.goal_kind, self.goal_value = 'heading', wrap_angle(h)
        self._reset_loop()

    def set_course_goal(self, course_rad: float) -> None:
        c = finite_number('course goal', course_rad)
        self.goal_kind, self.goal_value = 'course', wrap_angle(c)
        self._reset_loop()

    def set_goal_pose(self, x_m: float, y_m: float) -> None:
        x, y = finite_number('goal x', x_m), finite_number('goal y', y_m)
        self.goal_kind, self.goal_value = 'pose', (x, y)
        self._reset_loop()

    def carry_over(self, old: 'HeadingController') -> None:
        """Take the goal, the measured poses and the last command of ``old`` (its parameters
        changed at run time; the loop state restarts)."""
        self._samples, self._last_yaw = old._samples, old._last_yaw
        self.goal_kind, self.goal_value = old.goal_kind, old.goal_value
        self.last_forcing = old.last_forcing
        self._reset_loop()
        self.arrived = old.arrived

    def clear_goal(self) -> None:
        self.goal_kind, self.goal_value = None, None
        self._reset_loop()

    # ------------------------------------------------------------------ measurements
    def add_pose(self, t_s: float, x_m: float, y_m: float, yaw_rad: float) -> None:
        """A measured pose at time ``t_s`` (yaw unwrapped here); non-finite ones are dropped."""
        if not all(math.isfinite(v) for v in (t_s, x_m, y_m, yaw_rad)):
            return
        if len(self._samples) and t_s < self._samples.last[0]:
            self._samples.clear()       # time went backwards (replay, reset): start afresh
            self._last_yaw = None
        if self._last_yaw is not None:
            yaw_rad = self._last_yaw + math.remainder(yaw_rad - self._last_yaw, 2 * math.pi)
        self._last_yaw = yaw_rad
        self._samples.append(t_s, x_m, y_m, yaw_rad)

    def _sample_interval(self) -> float | None:
        """Median interval of the recent poses (robust to a dropped one)."""
        t = self._samples.times(17)
        return float(np.median(np.diff(t))) if len(t) >= 2 else None

    def heading_window_samples(self) -> int:
        """Poses in the heading window: enough to span HEADING_WINDOW_PERIODS forcing periods,
        at least HEADING_WINDOW_SAMPLES, and enough to fit the wobble out when the pose rate
        resolves it (see :func:`_wobble_fit`)."""
        interval = self._sample_interval()
        if not interval or interval <= 0:
            return self.HEADING_WINDOW_SAMPLES
        n = max(self.HEADING_WINDOW_SAMPLES,
                math.ceil(self.HEADING_WINDOW_PERIODS * self.period_s / interval - 1e-9))
        # Poses at phases spread over the forcing period see the wobble, and enough of them
        # fit it out (whether or not the pose rate resolves it: the frequency is known).
        m = _WOBBLE_MIN_SAMPLES + 2
        t = np.array(self._samples.times(m))
        if len(t) == m and abs(np.exp(1j * self._omega * t).mean()) < _WOBBLE_PHASE_SPREAD:
            n = max(n, m)
        return n

    def measured_heading(self) -> tuple[float, float | None] | None:
        """``(heading, rate)``: the mean trend of the (unwrapped) yaw over the heading window,
        at the last pose, and its slope (``None`` from a single pose)."""
        buf = self._samples
        if not len(buf):
            return None
        rows = buf.last_rows(self.heading_window_samples())
        fit = _wobble_fit(rows[:, 0], rows[:, 3:4], self._omega, rows[-1, 0])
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
        rows = buf.rows_since(buf.last[0] - span_s)
        if len(rows) < 3 or rows[-1, 0] - rows[0, 0] < 0.8 * span_s:
            return None
        t_mid = 0.5 * (rows[0, 0] + rows[-1, 0])
        return _wobble_fit(rows[:, 0], rows[:, 1:4], self._omega, t_mid)

    def measured_course_bias(self, span_s: float, side: int) -> float | None:
        """Measured course minus (mean yaw + side * pi/2) over the same window."""
        fit = self._course_fit(span_s)
        if fit is None or (fit[1][0] == 0.0 and fit[1][1] == 0.0):
            return None
        course = math.atan2(fit[1][1], fit[1][0])
        return wrap_angle(course - fit[0][2] - side * math.pi / 2)

    # ------------------------------------------------------------------ the loop
    def _solve(self, phi: float | None) -> SteeringSolution:
        kind, value = self.goal_kind, self.goal_value
        if kind == 'heading':
            key = ('heading', value)
            if key != self._solution_key:
                self._solution = self.steering.for_heading(value, self.travel_side, phi)
        else:
            c = value if kind == 'course' else None
            if kind == 'pose':
                x, y = self._samples.last[1:3]
                c = self._pose_course(math.atan2(value[1] - y, value[0] - x), phi)
            key = ('course', round(c, 6))
            if key != self._solution_key:
                self._solution = self.steering.for_course(c, phi)
        self._solution_key = key
        return self._solution

    def _pose_course(self, bearing: float, phi: float | None) -> float:
        """The course to steer for a goal pose at ``bearing`` from the robot.

        Straight at the goal, unless the bearing is within NO_GO_RAD of a degenerate course
        (a multiple of pi/4, pi/2 for the rod: see :meth:`Steering.for_course`). Those
        cannot be travelled, and the courses on either side of one need headings half a turn
        apart, so aiming straight at such a goal makes the robot flip its axis every time it
        drifts across the line, and never arrive. Instead it tacks: it travels the middle of
        the feasible sector on the side whose heading is nearer its axis until the goal lies
        in the middle of the sector on the other side (one half turn), or back out of the
        cone on its own side; then straight at the goal again.
        """
        step = math.pi / 2 if self.steering.is_rod else math.pi / 4
        if self._tack is not None:
            line, side = self._tack
            off = side * wrap_angle(bearing - line)
            if -0.5 * step <= off <= self.NO_GO_RAD:
                return wrap_angle(line + side * 0.5 * step)
            self._tack = None
        line = step * round(bearing / step)
        if abs(wrap_angle(bearing - line)) >= self.NO_GO_RAD:
            return bearing
        options = (1, -1)
        if phi is not None:
            options = sorted(options, key=lambda sd: (round(abs(wrap_angle(
                self.steering.heading_for_course(line + sd * 0.5 * step) - phi)), 9),
                abs(wrap_angle(line + sd * 0.5 * step - bearing))))
        self._tack = (line, options[0])
        return wrap_angle(line + options[0] * 0.5 * step)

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
        x, y = self._samples.last[1:3]
        status['heading_rad'] = wrap_angle(phi)
        if self.goal_kind == 'pose':
            dist = math.hypot(self.goal_value[0] - x, self.goal_value[1] - y)
            status['distance_to_goal_m'] = dist
            status['tacking'] = False
            if self.arrived or dist <= self.goal_tol:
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
        sol = self._solve(phi)
        status.update(sol.as_dict())
        if self.goal_kind == 'pose':
            status['tacking'] = self._tack is not None
        if sol.speed_m_s == 0.0 and sol.forcing[0] == 0.0 and sol.forcing[1] == 0.0:
            self.last_forcing = sol.forcing
            return ControlOutput(sol.forcing, status)
        target = wrap_angle(sol.heading_rad + self._trim)
        e = self._heading_error(phi, target)
        course_span = self.course_window_s(sol)
        meas = self.measured_course(course_span)
        course_goal = (self.goal_value if self.goal_kind == 'course'
                       else sol.goal_rad if self.goal_kind == 'pose' else sol.course_rad)
        if self.feedback:
            k = self._gain(sol)
            t_i = self.INTEGRAL_TIME / k if k > 0 else math.inf
            # Integrate only while the loop is stalled: the heading moves towards the target
            # much slower than the proportional loop asks (an offset left by a mismatched
            # model). A transient converging at the designed rate never winds it up. The band
            # is the loop's linear range, where such an offset can sit.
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
            # Course goals: trim the heading target by the measured angle between the travel
            # direction and the mean axis over the same window (zero in the averaged model,
            # ~0.1 deg in the full one); the window's lag cancels in the difference.
            # Only from a window in which the heading stayed settled and the robot travelled
            # at about the predicted speed: in a transient the direction of travel says little.
            if abs(e) <= self.heading_tol:
                if self._settled_since is None:
                    self._settled_since = t_s
            else:
                self._settled_since = None
            if (self.goal_kind in ('course', 'pose') and dt > 0 and sol.travel_side
                    and meas is not None and self._settled_since is not None
                    and t_s - self._settled_since >= course_span
                    and 0.5 * sol.speed_m_s <= meas[1] <= 2.0 * sol.speed_m_s):
                bias = self.measured_course_bias(course_span, sol.travel_side)
                if bias is not None and abs(bias) < self.COURSE_TRIM_MAX_RAD:
                    self._trim += (-bias - self._trim) * min(1.0, dt / course_span)
                    self._trim = min(max(self._trim, -self.COURSE_TRIM_MAX_RAD),
                                     self.COURSE_TRIM_MAX_RAD)
        else:
            forcing = sol.forcing
        forcing = self.steering.safe(forcing)
        self.last_forcing = forcing
        status.update({
            'forcing': list(forcing), 'phi0': target, 'heading_error_rad': e,
            'heading_trim_rad': self._trim,
            'course_measured_rad': None if meas is None else meas[0],
            'speed_measured_m_s': None if meas is None else meas[1],
            'course_error_rad': None if meas is None or course_goal is None
            or not math.isfinite(course_goal) else wrap_angle(meas[0] - course_goal),
        })
        if self.goal_kind == 'heading':
            status['heading_error_rad'] = wrap_angle(phi - self.goal_value)
        status['settled'] = self._settled(status)
        return ControlOutput(forcing, status)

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
