"""The ensemble planner: one shared forcing for a cell of spring robots, receding horizon.

:class:`EnsemblePlanner` chooses, each call, the forcing ``(a, b, stiffness)`` to command to a
whole cell from the measured poses: it keeps a plan (a sequence of constant forcings with
durations), checks it against the measured state with the closed-form averaged response of
:mod:`bd_ros.core.control.ensemble_response`, and keeps, refines or replaces it when the
prediction misses the goals (docs/ensemble.md, sec. 4, receding horizon). Fresh plans come from
:mod:`.timeshare` and :mod:`.approach`, refined by :mod:`.refine` under the cost of
:mod:`.cost`; the status is :mod:`.status`'s.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ...model.params import finite_number
from ..ensemble_response import CellResponse, ModelRobot
from ..steering import SteeringBounds
from .approach import random_plans
from .cost import PlanCost
from .dictionary import ForcingDictionary
from .refine import quantize, refine
from .status import infeasibility, status
from .pooled import Transitions, pooled_plans
from .timeshare import timeshare_plans
from .tuning import PlannerTuning

__all__ = ['EnsembleCommand', 'EnsemblePlanner']

_DEFAULT_TUNING = PlannerTuning()


@dataclass(frozen=True)
class EnsembleCommand:
    """One planner update: the forcing ``(a [m/s^2], b [m/s^2], stiffness [N/m])`` to command
    now and the status (JSON-safe; see :meth:`EnsemblePlanner.update`)."""

    forcing: tuple[float, float, float]
    status: dict[str, Any]


class EnsemblePlanner:
    """Receding-horizon planner of one shared forcing for a cell of spring robots.

    Parameters
    ----------
    robots : sequence of ModelRobot
        The planner's model of each robot (it may differ from the real ones: the plan is
        re-checked against the measured poses every call).
    bounds : SteeringBounds
        ``max_amplitude_m_s2`` bounds ``|a|`` and ``|b|``; the commanded stiffness stays in
        ``[min_stiffness_n_m, max_stiffness_n_m]`` (with a zero minimum, the planner uses
        ``lowest_stiffness_fraction * max_stiffness_n_m`` as its lowest, 1e-3 by default).
        The speed mode and margin are not used.
    goal_tolerance_m : float
        A robot is at its goal within this distance; once every robot with a goal is, the
        forcing is zero.
    full_replan_interval_s : float
        Least simulated time between two full re-plans while the current plan is predicted to
        miss (in between, it is only refined).
    control_period_s : float
        Time between calls [s] when known (0: unknown). Segment durations are then whole
        numbers of periods, so that the plan switches forcing exactly when it is executed.
    planning_candidates : int
        Most candidate plans a fresh plan refines through the model, best first (the plan
        under way, when it is offered as a warm start, counts as one). The budget is work,
        never wall time, so a plan is a function of the inputs alone: the same goals, poses
        and seed give the same plan on any machine under any load. 1: the best candidate
        only; :data:`ALL_CANDIDATES` (the default): every one.
    seed : int
        Seed of the random candidates of the final approach.
    names : sequence of str, optional
        The robots' names, used in the status's reasons (default ``r0``, ``r1``, ...).
    tuning : PlannerTuning, optional
        The tuned constants (docs/ensemble.md, sec. 8); the defaults when omitted.
    """

    #: A planning budget that refines every candidate of a fresh plan (there are at most
    #: n_patterns + pool_starts + n_refine of the default tuning, plus the plan under way).
    ALL_CANDIDATES = 8

    def __init__(self, robots: Sequence[ModelRobot], bounds: SteeringBounds,
                 goal_tolerance_m: float = 5e-6, full_replan_interval_s: float = 10.0,
                 control_period_s: float = 0.0, planning_candidates: int = ALL_CANDIDATES,
                 seed: int = 0, names: Sequence[str] | None = None,
                 tuning: PlannerTuning = _DEFAULT_TUNING):
        if not isinstance(bounds, SteeringBounds):
            raise ValueError(f'bounds must be a SteeringBounds, got {type(bounds).__name__}')
        if not isinstance(tuning, PlannerTuning):
            raise ValueError(f'tuning must be a PlannerTuning, got {type(tuning).__name__}')
        if finite_number('goal_tolerance_m', goal_tolerance_m) <= 0:
            raise ValueError(f'goal_tolerance_m must be positive, got {goal_tolerance_m!r}')
        if finite_number('full_replan_interval_s', full_replan_interval_s) < 0:
            raise ValueError('full_replan_interval_s must be >= 0, '
                             f'got {full_replan_interval_s!r}')
        self.tuning = tuning
        self.model = CellResponse(robots)
        self.n = self.model.n
        self.bounds = bounds
        self.tol = float(goal_tolerance_m)
        self.full_interval = float(full_replan_interval_s)
        if finite_number('control_period_s', control_period_s) < 0:
            raise ValueError(f'control_period_s must be >= 0, got {control_period_s!r}')
        self.period = float(control_period_s)
        if (isinstance(planning_candidates, bool) or not isinstance(planning_candidates, int)
                or planning_candidates < 1):
            raise ValueError('planning_candidates must be a whole number >= 1, '
                             f'got {planning_candidates!r}')
        self.candidates = planning_candidates
        names = [f'r{i}' for i in range(self.model.n)] if names is None else list(names)
        if len(names) != self.model.n:
            raise ValueError(f'names must name every robot ({self.model.n}), got {len(names)}')
        self.names = names
        self._rng = np.random.default_rng(seed)
        A = bounds.max_amplitude_m_s2
        self.A = A
        s_hi = bounds.max_stiffness_n_m
        s_lo = (bounds.min_stiffness_n_m if bounds.min_stiffness_n_m > 0
                else tuning.lowest_stiffness_fraction * s_hi)
        self.s_lo, self.s_hi = s_lo, s_hi
        self.steerable = A > 0 and s_hi > 0
        ls = (math.log(s_lo), math.log(s_hi)) if self.steerable else (0.0, 0.0)
        self.dictionary = ForcingDictionary(self.model, A, ls, tuning)
        self.tau_ref = self.dictionary.tau_ref
        self._cost = PlanCost(self.dictionary, self.tol, tuning)
        self._transitions = None        # listed on the first fresh plan
        self._pool_misses = 0           # pooled plans replaced early, in a row
        self._pool_off = False          # no pooled plans (nor path allowance) for these goals
        self._plan_pooled = False       # the plan under way is a pooled one
        self.goals = np.full((self.n, 2), np.nan)
        self.anchors = np.full((self.n, 2), np.nan)
        self._reset_plan()
        self.arrived = False
        self.plans_made = 0
        self._failures = 0

    @property
    def dict_velocity(self) -> np.ndarray:
        """Settled velocity ``(J, N, 2)`` [m/s] of each robot under each dictionary forcing
        (NaN: it turns for ever), in its family's copy 0."""
        return self.dictionary.velocity

    def forcing_of(self, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(a, b, s)`` of parameters ``z[..., 0] = th`` (ellipse angle, at the amplitude
        bound) and ``z[..., 1] = log s``."""
        return self.dictionary.forcing_of(z)

    # ------------------------------------------------------------------ goals and state
    def _reset_plan(self):
        self.plan = np.zeros((0, 3))
        self._plan_t0 = None
        self._last_full_t = -math.inf
        self._step_offset = 0
        self._plan_X0 = None
        self._plan_end = math.inf       # when the last fresh plan was to end [s]
        self._plan_length = 0.0         # and its duration then [s]
        self._ran = []                  # segments executed since the last fresh plan
        self._ran_from = None           # the state that fresh plan started from
        self._cost.t_cap = math.inf

    def set_goals(self, goals: Sequence[Sequence[float] | None], poses) -> None:
        """Set every robot's goal ``(x_m, y_m)`` or ``None`` (hold near its current position,
        taken from ``poses``). Raises ``ValueError`` (nothing changed) on bad input."""
        goals = list(goals)
        if len(goals) != self.n:
            raise ValueError(f'goals must have one entry per robot ({self.n}), got {len(goals)}')
        poses = self._check_poses(poses)
        new = np.full((self.n, 2), np.nan)
        for i, g in enumerate(goals):
            if g is None:
                continue
            if len(g) != 2:
                raise ValueError(f'goals[{i}] must be (x_m, y_m) or None')
            new[i] = [finite_number(f'goals[{i}] x', g[0]), finite_number(f'goals[{i}] y', g[1])]
        if np.array_equal(new, self.goals, equal_nan=True):
            return
        for i in range(self.n):
            if np.isnan(new[i, 0]) and (not np.isnan(self.goals[i, 0])
                                        or np.isnan(self.anchors[i, 0])):
                self.anchors[i] = poses[i, :2]
        self.goals = new
        self.arrived = False
        self._failures = 0
        self._pool_misses, self._pool_off = 0, False
        self._reset_plan()

    def _check_poses(self, poses) -> np.ndarray:
        p = np.asarray(poses, dtype=float)
        if p.shape != (self.n, 3):
            raise ValueError(f'poses must have shape ({self.n}, 3) (x_m, y_m, heading_rad), '
                             f'got {p.shape}')
        if not np.all(np.isfinite(p)):
            raise ValueError('poses must be finite')
        return p

    def _targets(self) -> tuple[np.ndarray, np.ndarray]:
        has_goal = ~np.isnan(self.goals[:, 0])
        return np.where(has_goal[:, None], self.goals, self.anchors), has_goal

    # ------------------------------------------------------------------ the update
    def update(self, t_s: float, poses, goals: Sequence[Sequence[float] | None] | None = None
               ) -> EnsembleCommand:
        """The forcing to command at time ``t_s`` [s] for the measured ``poses``.

        Parameters
        ----------
        t_s : float
            Current (simulated) time; plans are timed against it.
        poses : array_like, shape (N, 3)
            Measured ``(x_m, y_m, heading_rad)`` per robot.
        goals : sequence of (x_m, y_m) or None, optional
            New goals (see :meth:`set_goals`); ``None`` keeps the current ones.

        Returns
        -------
        EnsembleCommand
            Status keys: ``mode`` (``idle``, ``planning``, ``reached``, ``waiting``: no plan
            found this call, zero forcing and a fresh try next call, ``best_effort``),
            ``feasible``, ``reason``, ``plan_step``, ``plan_steps``, ``plan_remaining_s``,
            ``planning_time_s``, ``plans_made``, and ``robots``: per robot ``has_goal``,
            ``distance_to_goal_m`` (to its goal, or to its hold point), ``reached``,
            ``predicted_error_m``, ``copy`` (0: at the current forcing's stable heading
            ``stable_heading_rad`` in ``(-pi/2, pi/2]``, 1: at it plus pi, None: not settling),
            ``regime`` and ``feasible``/``reason``.
        """
        wall0 = time.perf_counter()
        t_s = finite_number('t_s', t_s)
        poses = self._check_poses(poses)
        if goals is not None:
            self.set_goals(goals, poses)
        for i in range(self.n):             # robots never given a goal hold where first seen
            if np.isnan(self.goals[i, 0]) and np.isnan(self.anchors[i, 0]):
                self.anchors[i] = poses[i, :2]
        state = (poses[:, 0].copy(), poses[:, 1].copy(), poses[:, 2].copy())
        targets, has_goal = self._targets()
        dist = np.hypot(*(poses[:, :2] - targets).T)
        reasons = infeasibility(self.dictionary, self.names, self.tol,
                                self.tuning.same_ratio_rtol, poses, targets, has_goal)
        mode = 'planning'
        if not has_goal.any():
            mode = 'idle'
        elif self.arrived and np.all(dist[has_goal] <= self.tuning.rearm_factor * self.tol):
            mode = 'reached'
        elif np.all(dist[has_goal] <= self.tol):
            self.arrived, mode = True, 'reached'
        else:
            self.arrived = False
        if not self.steerable:
            mode = 'idle' if mode == 'idle' else 'best_effort'
            reasons['cell'] = ('max_amplitude_m_s2 = 0 or max_stiffness_n_m = 0: no forcing '
                               'steers the robots')
        predicted = np.stack([state[0], state[1]], -1)
        if mode == 'planning':
            near = np.all(dist[has_goal] <= self.tuning.path_error_beyond_tols * self.tol)
            self._cost.path_error = 0.0 if near else self.tuning.path_error_fraction
            self._cost.path_free = (np.zeros(self.n) if self._pool_off
                                    else self._cost.free_path(dist))
            self._advance_plan(t_s)
            z, cost, predicted = self._choose_plan(t_s, state, targets, has_goal, dist)
            if not self._gains(z, predicted, targets, dist):
                z, cost, predicted = self._choose_plan(t_s, state, targets, has_goal, dist,
                                                       full=True)
            # Best effort: no plan found brings the robots nearer (in total squared distance),
            # on best_effort_tries calls in a row, or best_effort_tries_feasible when no goal
            # is known to be unreachable (the robots wait between them, and every fresh plan
            # draws new random candidates).
            if not self._gains(z, predicted, targets, dist):
                self._failures += 1
                tries = (self.tuning.best_effort_tries if reasons
                         else self.tuning.best_effort_tries_feasible)
                mode = 'best_effort' if self._failures >= tries else 'waiting'
                self._reset_plan()
                predicted = np.stack([state[0], state[1]], -1)
            else:
                self._failures = 0
        if mode == 'planning':
            forcing = self._forcing_tuple(self.plan[0])
        else:
            forcing = (0.0, 0.0, float(self.s_lo))
        plan = {'plan_step': self._step_offset if self.plan.shape[0] else None,
                'plan_steps': self._step_offset + int(self.plan.shape[0]),
                'plan_remaining_s': float(self.plan[:, 2].sum()),
                'planning_time_s': time.perf_counter() - wall0, 'plans_made': self.plans_made}
        doc = status(self.model, self.names, self.tol, mode, forcing, state, targets, has_goal,
                     dist, predicted, reasons, plan)
        return EnsembleCommand(forcing, doc)

    def schedule(self, command: EnsembleCommand, horizon_s: float
                 ) -> list[tuple[float, tuple[float, float, float]]]:
        """The next ``horizon_s`` seconds of the plan after an :meth:`update` that returned
        ``command``, as ``(duration_s, (a, b, stiffness))`` segments (at most ``horizon_s``
        in all): what a controller sends as one forcing schedule. Outside ``planning`` mode,
        the command's (zero) forcing for the whole horizon."""
        horizon_s = finite_number('horizon_s', horizon_s)
        if not horizon_s > 0:
            raise ValueError(f'horizon_s must be positive, got {horizon_s!r}')
        if command.status['mode'] != 'planning' or not self.plan.shape[0]:
            return [(horizon_s, command.forcing)]
        out, left = [], horizon_s
        for z in self.plan:
            if left <= 0:
                break
            d = min(float(z[2]), left)
            if d > 0:
                out.append((d, self._forcing_tuple(z)))
                left -= d
        return out or [(horizon_s, command.forcing)]

    def _forcing_tuple(self, z) -> tuple[float, float, float]:
        a, b, s = self.forcing_of(z)
        s = min(max(float(s), self.bounds.min_stiffness_n_m), self.s_hi)
        return float(np.clip(a, -self.A, self.A)), float(np.clip(b, -self.A, self.A)), s

    def _advance_plan(self, t_s: float) -> None:
        """Drop what of the plan has been executed since it was made (or last advanced)."""
        if self._plan_t0 is None:
            return
        elapsed = max(0.0, t_s - self._plan_t0)
        self._plan_t0 = t_s
        while elapsed > 0 and self.plan.shape[0]:
            if self.plan[0, 2] > elapsed + 1e-9 * (1.0 + elapsed):
                self._ran.append((self.plan[0, 0], self.plan[0, 1], elapsed))
                self.plan[0, 2] -= elapsed
                break
            self._ran.append(tuple(self.plan[0]))
            elapsed -= self.plan[0, 2]
            self.plan = self.plan[1:]
            self._step_offset += 1

    def _keeps(self, X, targets, has_goal, dist, loose: bool = False) -> bool:
        """Whether a plan ending at ``X`` is good enough to execute unchanged (``loose``:
        good enough to keep refining rather than plan afresh)."""
        err = np.hypot(*(X - targets).T)
        if loose:
            limit = np.maximum(self.tol, self.tuning.refine_dist_fraction * dist)
        else:
            limit = self._keep_limit(dist)
        limit = np.where(has_goal, limit, np.maximum(limit, self.tol))
        return bool(np.all(err <= limit))

    def _keep_limit(self, dist) -> np.ndarray:
        """Per robot, the miss a plan kept unchanged may be predicted to make: the larger of
        keep_tol_fraction tolerances and keep_dist_fraction of the distance ``dist``."""
        return np.maximum(self.tuning.keep_tol_fraction * self.tol,
                          self.tuning.keep_dist_fraction * dist)

    def _gains(self, z, X, targets, dist) -> bool:
        """Whether plan ``z`` ending at ``X`` lowers the total squared distance enough."""
        gain = (np.sum(dist ** 2) - np.sum((X - targets) ** 2)) / self.tol ** 2
        return bool(z.shape[0]) and gain > self.tuning.min_gain

    def _choose_plan(self, t_s, state, targets, has_goal, dist, full: bool = False):
        """The plan to follow: the current one if it still does, refined if that suffices,
        else a new one (always with ``full``). Returns the plan, its cost and the predicted
        final positions."""
        z = self.plan
        if z.shape[0] and not full:
            cost, X = self._cost(z[None], state, targets)
            if (self._keeps(X[0], targets, has_goal, dist)
                    or self._still_on_course(X[0], t_s, dist)):
                return z, float(cost[0]), X[0]
            z, c = refine(self._cost, z, state, targets, max_nfev=self.tuning.under_way_nfev)
            z = quantize(self._cost, self.period, z, state, targets)
            cost, X = self._cost(z[None], state, targets)
            slipped = self._slipped(z, t_s)
            if not slipped and (self._keeps(X[0], targets, has_goal, dist, loose=True)
                                or t_s - self._last_full_t < self.full_interval):
                self._set_plan(z, t_s, float(cost[0]), new=False)
                return z, float(cost[0]), X[0]
            if slipped:
                z = self.plan[:0]           # not offered as the warm start either
        self._count_pool_miss(t_s, state)
        self._cost.t_cap = self._cost.time_cap(dist)
        z, c = self._full_plan(state, targets, z if z.shape[0] else None)
        self._last_full_t = t_s
        # Drop segments of (almost) no duration: they only cost a command.
        z = z[z[:, 2] > self.tuning.negligible_segment_taus * self.tau_ref]
        z = quantize(self._cost, self.period, z, state, targets)
        cost, X = self._cost(z[None], state, targets)
        self._set_plan(z, t_s, float(cost[0]), new=True, X=X[0])
        self._ran, self._ran_from = [], tuple(np.copy(v) for v in state)
        return z, float(cost[0]), X[0]

    def _full_plan(self, state, targets, warm: np.ndarray | None):
        """A fresh plan: every candidate refined, best first, while the call's planning
        budget lasts (at least one); the plan under way (``warm``, refined if the budget
        allows) is kept unless the fresh one costs less than 1 / switch_gain of it."""
        cost, tuning = self._cost, self.tuning
        was_pooled = self._plan_pooled
        if self._transitions is None:
            self._transitions = Transitions(self.dictionary, tuning, self.period)
        plain = timeshare_plans(cost, state, targets)
        pooled = ([] if self._pool_off
                  else pooled_plans(cost, self._transitions, state, targets))
        cands = plain + pooled + random_plans(cost, self._rng, state, targets)
        is_pooled = [len(plain) <= k < len(plain) + len(pooled) for k in range(len(cands))]
        costs = [cost.of(z, state, targets) for z in cands]
        best = None
        for k in np.argsort(costs)[:self.candidates]:
            z, c = refine(cost, cands[k], state, targets, max_nfev=tuning.fresh_nfev)
            if best is None or c < best[1]:
                best = (z, c)
                self._plan_pooled = is_pooled[k]
        if warm is not None and warm.shape[0]:
            # Switching between near-equal plans is how a receding-horizon planner dithers.
            if self.candidates <= min(len(cands), tuning.n_patterns + tuning.pool_starts
                                      + tuning.n_refine):
                z, c = warm, cost.of(warm, state, targets)
            else:
                z, c = refine(cost, warm, state, targets, max_nfev=tuning.fresh_nfev)
            if c <= tuning.switch_gain * best[1]:
                best = (z, c)
                self._plan_pooled = was_pooled
        self.plans_made += 1
        return best

    def _count_pool_miss(self, t_s, state) -> None:
        """Before a fresh plan: a pooled plan replaced before pool_replaced_fraction of it has
        run, or one whose executed part has taken some robot further than pool_drift_tols
        tolerances from where the model puts it, is a miss; after pool_max_misses in a row,
        pooled plans (and the path allowance made for them) are left out until the goals
        change. Their transitions rest on every robot's turning rate: a model wrong about
        those makes each pooled plan wrong in a new way, and the planner would replace one by
        the next without arriving."""
        if not self._plan_pooled or self._pool_off:
            return
        ran = t_s - (self._plan_end - self._plan_length)
        if (ran < self.tuning.pool_replaced_fraction * self._plan_length
                or self._drift(state) > self.tuning.pool_drift_tols * self.tol):
            self._pool_misses += 1
            self._pool_off = self._pool_misses >= self.tuning.pool_max_misses
        else:
            self._pool_misses = 0

    def _drift(self, state) -> float:
        """The largest distance [m] between a robot's measured position and where the model
        puts it after the segments executed since the last fresh plan, from the state that
        plan started from."""
        if self._ran_from is None or not self._ran:
            return 0.0
        x, y, phi = self._ran_from
        xe, ye, _ = self.model.rollout(x, y, phi, self.dictionary.segments(np.array(self._ran)))
        return float(np.max(np.hypot(xe - state[0], ye - state[1])))

    def _still_on_course(self, X, t_s, dist) -> bool:
        """The plan still ends where it was predicted to when it was made (a best effort
        that misses the goals is not re-planned every call), and it is recent."""
        if self._plan_X0 is None or t_s - self._last_full_t > self.tuning.on_course_max_s:
            return False
        drift = np.hypot(*(X - self._plan_X0).T)
        return bool(np.all(drift <= self._keep_limit(dist)))

    def _slipped(self, z, t_s) -> bool:
        """Whether plan ``z`` from ``t_s`` ends too much later than the last fresh plan was
        to (see slip_fraction)."""
        slack = max(self.tuning.slip_fraction * self._plan_length,
                    self.tuning.slip_taus * self.tau_ref)
        return t_s + float(np.sum(z[:, 2])) > self._plan_end + slack

    def _set_plan(self, z, t_s, cost, new: bool, X=None):
        if new:
            self._plan_X0 = X
            self._plan_length = float(np.sum(np.asarray(z, float)[:, 2])) if len(z) else 0.0
            self._plan_end = t_s + self._plan_length
        self.plan = np.array(z, float)
        self._plan_t0 = t_s
        if new:
            self._step_offset = 0

