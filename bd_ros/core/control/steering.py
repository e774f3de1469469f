"""Steering by the forcing: invert the straight-line states of the corrected averaged model.

:class:`Steering` takes a wanted heading or course and bounds on the forcing, chooses the
elliptic forcing ``(a, b, third)`` whose **stable** straight-line state gives it, and reports
that state (heading ``phi0``, ``Phi``, course, speed, time constant) and whether the goal was
feasible; :meth:`Steering.rate_forcing` gives a forcing for a wanted rotation rate, for the
closed loop of :mod:`bd_ros.core.control.controller`. The closed forms it inverts, the
degenerate goals and the speed preference are derived in docs/model.md, sec. 6.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..model.angles import wrap_angle
from ..model.params import RobotParams, finite_number

__all__ = ['SPEED_MODES', 'SteeringBounds', 'SteeringSolution', 'Steering']

SPEED_MODES = ('fastest', 'set')

#: Default distance (rad) kept from degenerate headings (forcing axes and diagonals,
#: docs/model.md, sec. 6); a goal closer than this is infeasible and the nearest heading this
#: far from it is commanded.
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
        #: Spacing of the degenerate courses, those whose heading lies on a forcing axis or
        #: diagonal (rod: on an axis): pi/4 (rod: pi/2).
        self.degenerate_step_rad = math.pi / 2 if self.is_rod else math.pi / 4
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
        the heading (docs/model.md, sec. 6); a mismatch is reported as infeasible and the heading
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
        # Degenerate courses: at multiples of degenerate_step_rad.
        step = self.degenerate_step_rad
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
                # Largest K whose ellipse with |ab| = P fits the box (docs/model.md, sec. 6).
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
        ``(cos 2th, sin 2th) ~ sign(c) (-K, s)`` (docs/model.md, sec. 6)."""
        sg = 1.0 if c >= 0 else -1.0
        return 0.5 * math.atan2(sg * s, -sg * K)

    def _ellipse_at_box(self, s: float, c: float, K: float) -> tuple[float, float]:
        th = self._theta(s, c, K)
        return self._A / max(abs(math.cos(th)), abs(math.sin(th))), th

    def _fastest_K(self, s_abs: float) -> float:
        """``K`` in the bounds maximising speed x convergence rate at the box,
        ``q(K/|s|)^2 K^2 / (1 + K^2)`` (both scale with the same amplitude factor).

        With ``w = K / |s|`` and ``r = sqrt(1 + w^2)`` (so ``q = r - w``), the merit's
        logarithmic derivative in ``w`` vanishes where ``1 / (r (r + w)) = K^2 / (1 + K^2)``.
        The left side falls from 1 to 0 and the right rises from 0 to 1, so there is one
        maximum; squaring away the root leaves ``K^4 (K^2 + 2) = s^2``, a cubic in ``K^2``
        with one positive root. The best ``K`` in the bounds is that maximum clipped to them."""
        lo, hi = self._Kmin, self._Kmax
        if hi <= lo or s_abs == 0.0:
            return hi
        s2 = s_abs * s_abs
        # Newton on v^3 + 2 v^2 - s^2, convex for v > 0: from v = |s| / sqrt(2), where it is
        # positive, the iterates fall monotonically to the root.
        v = s_abs / math.sqrt(2.0)
        for _ in range(100):
            step = (v * v * (v + 2.0) - s2) / (v * (3.0 * v + 4.0))
            if not step > 0.0:
                break
            v -= step
        return float(min(max(math.sqrt(v), lo), hi))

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
        to the stiffness bound; rod: any ``a``, ``b``); docs/model.md, sec. 6. Returns the
        forcing and its model rate.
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
