"""Ensemble steering: several spring robots to their own goals through one shared forcing.

:class:`EnsemblePlanner` chooses, each call, the forcing ``(a, b, stiffness)`` to command to a
whole cell from the measured poses: it keeps a plan (a sequence of constant forcings with
durations), checks it against the measured state with the closed-form averaged response of
:mod:`bd_ros.core.control.ensemble_response`, and refines or replaces it when the prediction misses the
goals. New plans come from time-sharing over a dictionary of shared forcings (non-negative least
squares for the dwell times, with each robot's stable copy tracked and the transients corrected
through the model) and from short plans optimised through the model for the final approach. The
method, its assumptions and its limits are in docs/ensemble.md. ROS-free: a cell controller node
wires it to topics.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from scipy.optimize import least_squares, nnls

from ..model.angles import wrap_angle
from .ensemble_response import CellResponse, ModelRobot
from ..model.params import G_SCALE, finite_number
from .steering import SteeringBounds

__all__ = ['EnsembleCommand', 'EnsemblePlanner']

#: Relative tolerance at which two robots count as having the same steering ratio.
_SAME_RATIO_RTOL = 1e-6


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
        ``1e-3 * max_stiffness_n_m`` as its lowest). The speed mode and margin are not used.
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
    """

    #: A planning budget that refines every candidate of a fresh plan (there are at most
    #: N_PATTERNS + N_REFINE, plus the plan under way).
    ALL_CANDIDATES = 8
    #: Dictionary of shared forcings: ellipse angles (at the amplitude bound) x stiffnesses.
    N_ANGLES = 24
    N_STIFFNESSES = 5
    #: Cost of plan duration, in squared goal tolerances per second (prefers quicker plans
    #: among equally accurate ones).
    TIME_WEIGHT = 1e-4
    #: A plan is kept (not re-optimised) while each robot's predicted final error is below
    #: the larger of KEEP_TOL_FRACTION tolerances and KEEP_DIST_FRACTION of its distance.
    KEEP_TOL_FRACTION = 0.4
    KEEP_DIST_FRACTION = 0.03
    #: A plan that misses by less than the larger of one tolerance and this fraction of the
    #: distance is refined, not replaced.
    REFINE_DIST_FRACTION = 0.1
    #: A new plan replaces the one under way only if its cost is this many times lower.
    SWITCH_GAIN = 2.0
    #: Re-arm after arrival when a robot is this many tolerances from its goal.
    REARM_FACTOR = 2.0
    #: Random short plans tried for the final approach, and how many are refined.
    N_RANDOM = 384
    N_REFINE = 3
    #: Time-sharing patterns (family and copies) refined through the model.
    N_PATTERNS = 3
    #: Segments settle for this many of the slowest robot's time constants.
    SETTLE_TAUS = 5.0
    #: Plans longer than ``t_cap`` (a few times the time the fastest straight lines would
    #: take, see :meth:`_time_cap`) cost this many tolerances per fraction of it over.
    OVERTIME_WEIGHT = 10.0
    #: Relative error assumed of the model's straight-line displacements: a robot travelling a
    #: path of length L ends, in expectation, PATH_ERROR_FRACTION * L off its prediction, and
    #: each plan's cost counts that error as if it were a predicted miss. Time-sharing that
    #: detours far is ill-conditioned: a detour several times the distance, on a model a tenth
    #: off, ends further from the goals than it started, and re-planning from there diverges.
    PATH_ERROR_FRACTION = 0.1
    #: ... except when every robot with a goal is within this many tolerances of it: a last
    #: correction may need a detour long against the miss it removes, and what it misses by
    #: is re-planned from a few tolerances, not from far away.
    PATH_ERROR_BEYOND_TOLS = 3.0
    #: Segments starting a robot within MARGIN_RAD of an unstable heading cost up to
    #: MARGIN_WEIGHT^2 squared tolerances.
    MARGIN_RAD = 0.2
    MARGIN_WEIGHT = 3.0
    #: Least improvement of the total squared distance (in squared tolerances) a plan must
    #: promise; below it the planner stops (best effort).
    MIN_GAIN = 0.05
    #: Fresh plans in a row that must fail before the planner settles for its best effort.
    BEST_EFFORT_TRIES = 3
    #: A plan still ending where it was predicted to is kept this long without a full
    #: re-plan even if that misses the goals (simulated seconds).
    ON_COURSE_MAX_S = 60.0
    #: Longest segment a refinement may make, in typical time constants.
    MAX_SEGMENT_TAUS = 2000.0
    #: A refinement may put the plan's end later than the end planned by at most this fraction
    #: of the planned duration (or SLIP_TAUS typical time constants, if more); beyond it the
    #: plan is re-made from fresh candidates only. A model that is wrong about a long detour
    #: otherwise keeps extending the segment under way and never arrives.
    SLIP_FRACTION = 0.25
    SLIP_TAUS = 2.0

    def __init__(self, robots: Sequence[ModelRobot], bounds: SteeringBounds,
                 goal_tolerance_m: float = 5e-6, full_replan_interval_s: float = 10.0,
                 control_period_s: float = 0.0, planning_candidates: int = ALL_CANDIDATES,
                 seed: int = 0, names: Sequence[str] | None = None):
        if not isinstance(bounds, SteeringBounds):
            raise ValueError(f'bounds must be a SteeringBounds, got {type(bounds).__name__}')
        if finite_number('goal_tolerance_m', goal_tolerance_m) <= 0:
            raise ValueError(f'goal_tolerance_m must be positive, got {goal_tolerance_m!r}')
        if finite_number('full_replan_interval_s', full_replan_interval_s) < 0:
            raise ValueError('full_replan_interval_s must be >= 0, '
                             f'got {full_replan_interval_s!r}')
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
        self._path_error = self.PATH_ERROR_FRACTION
        self._rng = np.random.default_rng(seed)
        A = bounds.max_amplitude_m_s2
        self.A = A
        s_hi = bounds.max_stiffness_n_m
        s_lo = bounds.min_stiffness_n_m if bounds.min_stiffness_n_m > 0 else 1e-3 * s_hi
        self.s_lo, self.s_hi = s_lo, s_hi
        self.steerable = A > 0 and s_hi > 0
        self._ls = (math.log(s_lo), math.log(s_hi)) if self.steerable else (0.0, 0.0)
        self._build_dictionary()
        self.goals = np.full((self.n, 2), np.nan)
        self.anchors = np.full((self.n, 2), np.nan)
        self._reset_plan()
        self.arrived = False
        self.plans_made = 0
        self._failures = 0

    # ------------------------------------------------------------------ forcings
    def forcing_of(self, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(a, b, s)`` of parameters ``z[..., 0] = th`` (ellipse angle, at the amplitude
        bound) and ``z[..., 1] = log s``."""
        z = np.asarray(z, float)
        th = z[..., 0]
        c, s = np.cos(th), np.sin(th)
        m = np.maximum(np.abs(c), np.abs(s))
        return self.A * c / m, self.A * s / m, np.exp(z[..., 1])

    def _segments(self, z) -> np.ndarray:
        """``(a, b, s, T)`` rows of plans ``z`` (``B + (M, 3)``: th, log s, T)."""
        a, b, s = self.forcing_of(z)
        return np.stack([a, b, s, np.asarray(z, float)[..., 2]], axis=-1)

    def _build_dictionary(self):
        th = -0.5 * math.pi + (np.arange(self.N_ANGLES) + 0.5) * math.pi / self.N_ANGLES
        ls = np.linspace(*self._ls, self.N_STIFFNESSES)
        T, L = np.meshgrid(th, ls, indexing='ij')
        self.dict_z = np.stack([T.ravel(), L.ravel()], axis=-1)        # (J, 2)
        a, b, s = self.forcing_of(self.dict_z)
        self.dict_abs = (a, b, s)
        #: Family: 0 where |a| > |b| (stable axes within pi/4 of +-y), 1 otherwise (of +-x);
        #: within one family every robot keeps its copy (docs/ensemble.md, sec. 3).
        self.dict_family = (np.abs(b) > np.abs(a)).astype(int)
        # Reference headings of each family's "copy 0" region, and each forcing's stable
        # state there (NaN: the robot turns for ever under that forcing).
        ref = np.where(self.dict_family == 1, 0.0, 0.5 * math.pi)[:, None]
        self.dict_heading, self.dict_velocity = self.model.settled(ref, a, b, s)
        c = self.model.coefficients(a, b, s)
        lam = np.sqrt(np.maximum(c['nu'] ** 2 - c['wpsi'] ** 2, 0.0))   # |d psi' / d psi|
        with np.errstate(divide='ignore'):
            self.dict_tau = np.where(lam > 0, 1.0 / np.maximum(lam, 1e-300), np.inf)
        finite = self.dict_tau[np.isfinite(self.dict_tau)]
        self.tau_ref = float(np.median(finite)) if finite.size else 10.0

    # ------------------------------------------------------------------ goals and state
    def _reset_plan(self):
        self.plan = np.zeros((0, 3))
        self._plan_t0 = None
        self._last_full_t = -math.inf
        self._step_offset = 0
        self._plan_X0 = None
        self._plan_end = math.inf       # when the last fresh plan was to end [s]
        self._plan_length = 0.0         # and its duration then [s]
        self._t_cap = math.inf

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

    # ------------------------------------------------------------------ costs
    def _cost(self, z, state, targets) -> tuple[np.ndarray, np.ndarray]:
        """Cost of plans ``z`` (``B + (M, 3)``) from ``state``: squared final distances in
        tolerances (all robots, held ones at their anchors) plus the time term. Returns the
        cost (``B``) and the final positions (``B + (N, 2)``)."""
        x, y, phi = state
        z = np.asarray(z, float)
        risk = 0.0
        if z.shape[-2] == 0:
            X = np.broadcast_to(np.stack([x, y], -1), z.shape[:-2] + (self.n, 2))
        else:
            xe, ye, _, margin = self.model.rollout(x, y, phi, self._segments(z), margin=True)
            X = np.stack([xe, ye], axis=-1)
            risk = np.sum(self._margin_residuals(z, margin) ** 2, axis=-1)
        err = np.sum((X - targets) ** 2, axis=(-1, -2)) / self.tol ** 2
        total = np.sum(z[..., 2], axis=-1)
        over = self.OVERTIME_WEIGHT * np.maximum(total / self._t_cap - 1.0, 0.0)
        path = np.sum(self._path_residuals(z) ** 2, axis=-1) if z.shape[-2] else 0.0
        return err + self.TIME_WEIGHT * total + over ** 2 + path + risk, X

    # ------------------------------------------------------------------ local refinement
    def _residuals(self, z, state, targets) -> np.ndarray:
        """Residuals whose squares sum to :meth:`_cost` (``B + (2N + 1,)``)."""
        x, y, phi = state
        xe, ye, _, margin = self.model.rollout(x, y, phi, self._segments(z), margin=True)
        r = (np.stack([xe, ye], axis=-1) - targets) / self.tol
        r = r.reshape(r.shape[:-2] + (2 * self.n,))
        rm = self._margin_residuals(z, margin)
        total = np.maximum(np.sum(z[..., 2], axis=-1), 0.0)
        rt = np.sqrt(self.TIME_WEIGHT * total)
        rcap = self.OVERTIME_WEIGHT * np.maximum(total / self._t_cap - 1.0, 0.0)
        return np.concatenate([r, rt[..., None], rcap[..., None], self._path_residuals(z), rm],
                              axis=-1)

    def _margin_residuals(self, z, margin) -> np.ndarray:
        """``B + (M N,)``: how near each segment starts a robot to an unstable heading (1 on
        it, 0 beyond MARGIN_RAD), weighted by how much of a transient the segment has: a
        plan must not rest on which side of one a mismatched or noisy robot falls."""
        near = np.maximum(1.0 - margin / self.MARGIN_RAD, 0.0)
        weight = 1.0 - np.exp(-np.asarray(z, float)[..., 2] / self.tau_ref)
        r = self.MARGIN_WEIGHT * near * weight[..., None]
        return r.reshape(r.shape[:-2] + (-1,))

    def _path_residuals(self, z) -> np.ndarray:
        """``B + (N,)``: each robot's expected miss from model error, in tolerances:
        PATH_ERROR_FRACTION (0 near the goals, see PATH_ERROR_BEYOND_TOLS) times its
        straight-line path over plans ``z`` (speed
        ``eps^2 mu gamma |ab| / 2``, physics.md sec. 4, times the durations)."""
        a, b, _ = self.forcing_of(z)
        ab_t = np.sum(np.abs(a * b) / G_SCALE ** 2 * np.asarray(z, float)[..., 2], axis=-1)
        return (self._path_error / self.tol) * ab_t[..., None] * self.model.speed_per_ab

    def _refine(self, z0: np.ndarray, state, targets, max_nfev: int,
                fixed_durations: bool = False) -> tuple[np.ndarray, float]:
        """Gauss-Newton (scipy's bounded trust region) on all segments' ``(th, log s, T)``
        (``fixed_durations``: on ``th`` and ``log s`` only), the Jacobian by differences
        evaluated as one batch of rollouts. Returns the better of the result and ``z0``."""
        M = z0.shape[0]
        c0 = float(self._cost(z0[None], state, targets)[0][0])
        if M == 0:
            return z0, c0
        scale = np.tile([1.0, 1.0, self.tau_ref], M)
        lo = np.tile([-0.5 * math.pi, self._ls[0], 0.0], M) / scale
        hi = np.tile([0.5 * math.pi, self._ls[1] + 1e-9,
                      self.MAX_SEGMENT_TAUS * self.tau_ref], M) / scale
        free = np.ones(3 * M, bool)
        if fixed_durations:
            free[2::3] = False
        n = int(free.sum())
        step = 1e-6
        full0 = np.clip(z0.ravel() / scale, lo, hi)
        lo, hi = lo[free], hi[free]
        cache = {}

        def evaluate(u):
            key = u.tobytes()
            if key not in cache:
                # Steps away from the nearer bound, so that every point is inside.
                h = np.where(u + step <= hi, step, -step)
                U = np.tile(full0, (n + 1, 1))
                U[:, free] = np.vstack([u, u + h[:, None] * np.eye(n)])
                R = self._residuals((U * scale).reshape(n + 1, M, 3), state, targets)
                cache.clear()
                cache[key] = (R[0], ((R[1:] - R[0]) / h[:, None]).T)
            return cache[key]

        res = least_squares(lambda u: evaluate(u)[0], full0[free],
                            jac=lambda u: evaluate(u)[1], bounds=(lo, hi), method='trf',
                            max_nfev=max_nfev, x_scale='jac')
        u = full0.copy()
        u[free] = res.x
        z = (u * scale).reshape(M, 3)
        c = float(self._cost(z[None], state, targets)[0][0])
        return (z, c) if c <= c0 else (z0, c0)

    # ------------------------------------------------------------------ time-sharing
    def _bits(self, heading, family):
        """Which copy (0/1) of a family's stable states the headings are in."""
        return np.where(family == 1, np.cos(heading) < 0, np.sin(heading) < 0).astype(int)

    def _columns(self, family: int, bits: np.ndarray):
        """Dictionary columns of one family usable with copies ``bits``: indices and velocity
        matrix (2N x J), held robots' rows included."""
        idx = np.flatnonzero((self.dict_family == family)
                             & np.all(np.isfinite(self.dict_heading), axis=1))
        sign = np.where(bits == 1, -1.0, 1.0)
        V = self.dict_velocity[idx] * sign[None, :, None]              # (J, N, 2)
        return idx, V.transpose(1, 2, 0).reshape(2 * self.n, len(idx))

    def _nnls(self, V, D):
        """Dwell times ``t >= 0`` minimising
        ``|V t - D|^2 + (tol sum(t) / t_cap)^2 + sum_i (f path_i(t))^2`` (``f``: as in
        :meth:`_path_residuals`; the last two keep ill-conditioned time-sharing from long
        detours); and that value in squared tolerances."""
        miss = self._path_error * np.hypot(V[0::2], V[1::2])   # (N, J): expected miss per s
        rows = np.vstack([V, self.tol / self._t_cap * np.ones(V.shape[1]), miss])
        rhs = np.concatenate([D.ravel(), np.zeros(1 + self.n)])
        scale = np.maximum(np.abs(rows).max(axis=0), 1e-300)
        t, _ = nnls(rows / scale, rhs, maxiter=20 * rows.shape[1])
        t = t / scale
        resid = np.sum((V @ t - D.ravel()) ** 2) / self.tol ** 2
        return t, (resid + (t.sum() / self._t_cap) ** 2
                   + np.sum((miss @ t) ** 2) / self.tol ** 2)

    def _entries(self, phi):
        """Entry sequences (one or two dictionary forcings from the current headings) and the
        family and copies each leaves the robots in: ``[(entry indices, family, bits)]``, one
        per pattern reached (the shortest entry found for it)."""
        a, b, s = self.dict_abs
        fam = self.dict_family
        weights = 2 ** np.arange(self.n)
        h1, _ = self.model.settled(phi, a, b, s)                          # (J, N)
        ok1 = np.all(np.isfinite(h1), axis=1)
        code1 = self._bits(h1, fam[:, None]) @ weights + fam * 2 ** self.n
        # Two steps: the second forcing sets the copies from where the first left them.
        h2, _ = self.model.settled(np.where(ok1[:, None, None], h1[:, None, :], 0.0),
                                   a[None, :], b[None, :], s[None, :])     # (J, J, N)
        ok2 = ok1[:, None] & np.all(np.isfinite(h2), axis=2)
        code2 = self._bits(h2, fam[None, :, None]) @ weights + fam[None, :] * 2 ** self.n
        j1 = np.flatnonzero(ok1)
        p1, p2 = np.nonzero(ok2)
        codes = np.concatenate([code1[j1], code2[p1, p2]])
        seqs = [(int(j),) for j in j1] + list(zip(p1.tolist(), p2.tolist()))
        _, first = np.unique(codes, return_index=True)        # one-step entries come first
        out = []
        for k in first:
            c = int(codes[k])
            bits = (c % 2 ** self.n) // weights % 2
            out.append((seqs[k], c >> self.n, bits))
        return out

    def _settle_time(self, j: int) -> float:
        tau = self.dict_tau[j]
        return float(self.SETTLE_TAUS * np.max(tau[np.isfinite(tau)], initial=0.0))

    def _timeshare_plans(self, state, targets) -> list[np.ndarray]:
        x, y, phi = state
        D = targets - np.stack([x, y], -1)
        scored = []
        for entry, fam, bits in self._entries(phi):
            idx, V = self._columns(fam, bits)
            if not len(idx):
                continue
            t, c = self._nnls(V, D)
            scored.append((c, entry, fam, bits, idx, V))
        scored.sort(key=lambda r: r[0])
        plans = []
        for c, entry, fam, bits, idx, V in scored[:self.N_PATTERNS]:
            head = np.array([[*self.dict_z[j], self._settle_time(j)] for j in entry])
            D_eff = D.copy()
            best = None
            for _ in range(3):
                t, _ = self._nnls(V, D_eff)
                act = np.flatnonzero(t > 1e-3 * self.tau_ref)
                order = act[np.argsort(self.dict_z[idx[act], 0])]
                body = np.array([[*self.dict_z[idx[k]], t[k]] for k in order]).reshape(-1, 3)
                z = np.vstack([head, body])
                cost, X = self._cost(z[None], state, targets)
                if best is None or cost[0] < best[0]:
                    best = (cost[0], z)
                # Transient offsets: what the model does beyond the straight-line prediction.
                straight = (V @ t).reshape(self.n, 2)
                D_eff = D - (X[0] - np.stack([x, y], -1) - straight)
            plans.append(best[1])
        return plans

    def _random_plans(self, state, targets) -> list[np.ndarray]:
        M = max(4, math.ceil(2 * self.n / 3) + 2)
        B = self.N_RANDOM
        z = np.empty((B, M, 3))
        z[..., 0] = self._rng.uniform(-0.5 * math.pi, 0.5 * math.pi, (B, M))
        z[..., 1] = self._rng.uniform(*self._ls, (B, M))
        z[..., 2] = self._rng.uniform(0.0, 4.0 * self.tau_ref, (B, M))
        cost, _ = self._cost(z, state, targets)
        return [z[i] for i in np.argsort(cost)[:self.N_REFINE]]

    def _full_plan(self, state, targets, warm: np.ndarray | None):
        """A fresh plan: every candidate refined, best first, while the call's planning
        budget lasts (at least one); the plan under way (``warm``, refined if the budget
        allows) is kept unless the fresh one costs less than 1 / SWITCH_GAIN of it."""
        cands = self._timeshare_plans(state, targets) + self._random_plans(state, targets)
        costs = [float(self._cost(z[None], state, targets)[0][0]) for z in cands]
        best = None
        for k in np.argsort(costs)[:self.candidates]:
            z, c = self._refine(cands[k], state, targets, max_nfev=30)
            if best is None or c < best[1]:
                best = (z, c)
        if warm is not None and warm.shape[0]:
            # Switching between near-equal plans is how a receding-horizon planner dithers.
            if self.candidates <= min(len(cands), self.N_PATTERNS + self.N_REFINE):
                z, c = warm, float(self._cost(warm[None], state, targets)[0][0])
            else:
                z, c = self._refine(warm, state, targets, max_nfev=30)
            if c <= self.SWITCH_GAIN * best[1]:
                best = (z, c)
        self.plans_made += 1
        return best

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
        reasons = self._infeasibility(poses, targets, has_goal)
        mode = 'planning'
        if not has_goal.any():
            mode = 'idle'
        elif self.arrived and np.all(dist[has_goal] <= self.REARM_FACTOR * self.tol):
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
            near = np.all(dist[has_goal] <= self.PATH_ERROR_BEYOND_TOLS * self.tol)
            self._path_error = 0.0 if near else self.PATH_ERROR_FRACTION
            self._advance_plan(t_s)
            z, cost, predicted = self._choose_plan(t_s, state, targets, has_goal, dist)
            if not self._gains(z, predicted, targets, dist):
                z, cost, predicted = self._choose_plan(t_s, state, targets, has_goal, dist,
                                                       full=True)
            # Best effort: no plan found brings the robots nearer (in total squared distance),
            # on BEST_EFFORT_TRIES calls in a row (the robots wait between them, and every
            # fresh plan draws new random candidates).
            if not self._gains(z, predicted, targets, dist):
                self._failures += 1
                mode = 'best_effort' if self._failures >= self.BEST_EFFORT_TRIES else 'waiting'
                self._reset_plan()
                predicted = np.stack([state[0], state[1]], -1)
            else:
                self._failures = 0
        if mode == 'planning':
            forcing = self._forcing_tuple(self.plan[0])
        else:
            forcing = (0.0, 0.0, float(self.s_lo))
        status = self._status(mode, forcing, state, targets, has_goal, dist, predicted,
                              reasons, time.perf_counter() - wall0)
        return EnsembleCommand(forcing, status)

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

    def _time_cap(self, dist) -> float:
        """Plan duration [s] beyond which time costs: three times what the slowest robot
        would need at its fastest straight-line speed, plus settling."""
        speed = np.nanmax(np.hypot(self.dict_velocity[..., 0], self.dict_velocity[..., 1]),
                          axis=0, initial=0.0)
        need = np.where(speed > 0, dist / np.maximum(speed, 1e-300), 0.0)
        return float(3.0 * need.max() + 20.0 * self.tau_ref)

    def _quantize(self, z, state, targets):
        """Durations in whole control periods (segments under half a period dropped), the
        forcings then refined for the rounded durations; the unrounded plan if rounding
        costs more than a squared tolerance."""
        if self.period <= 0 or not z.shape[0]:
            return z
        q = z.copy()
        q[:, 2] = np.round(q[:, 2] / self.period) * self.period
        q = q[q[:, 2] > 0]
        q, cq = self._refine(q, state, targets, max_nfev=10, fixed_durations=True)
        c = float(self._cost(z[None], state, targets)[0][0])
        return q if cq <= c + 1.0 else z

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
                self.plan[0, 2] -= elapsed
                break
            elapsed -= self.plan[0, 2]
            self.plan = self.plan[1:]
            self._step_offset += 1

    def _keeps(self, X, targets, has_goal, dist, loose: bool = False) -> bool:
        """Whether a plan ending at ``X`` is good enough to execute unchanged (``loose``:
        good enough to keep refining rather than plan afresh)."""
        err = np.hypot(*(X - targets).T)
        if loose:
            limit = np.maximum(self.tol, self.REFINE_DIST_FRACTION * dist)
        else:
            limit = np.maximum(self.KEEP_TOL_FRACTION * self.tol, self.KEEP_DIST_FRACTION * dist)
        limit = np.where(has_goal, limit, np.maximum(limit, self.tol))
        return bool(np.all(err <= limit))

    def _gains(self, z, X, targets, dist) -> bool:
        """Whether plan ``z`` ending at ``X`` lowers the total squared distance enough."""
        gain = (np.sum(dist ** 2) - np.sum((X - targets) ** 2)) / self.tol ** 2
        return bool(z.shape[0]) and gain > self.MIN_GAIN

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
            z, c = self._refine(z, state, targets, max_nfev=10)
            z = self._quantize(z, state, targets)
            cost, X = self._cost(z[None], state, targets)
            slipped = self._slipped(z, t_s)
            if not slipped and (self._keeps(X[0], targets, has_goal, dist, loose=True)
                                or t_s - self._last_full_t < self.full_interval):
                self._set_plan(z, t_s, float(cost[0]), new=False)
                return z, float(cost[0]), X[0]
            if slipped:
                z = self.plan[:0]           # not offered as the warm start either
        self._t_cap = self._time_cap(dist)
        z, c = self._full_plan(state, targets, z if z.shape[0] else None)
        self._last_full_t = t_s
        # Drop segments of (almost) no duration: they only cost a command.
        z = self._quantize(z[z[:, 2] > 1e-6 * self.tau_ref], state, targets)
        cost, X = self._cost(z[None], state, targets)
        self._set_plan(z, t_s, float(cost[0]), new=True, X=X[0])
        return z, float(cost[0]), X[0]

    def _still_on_course(self, X, t_s, dist) -> bool:
        """The plan still ends where it was predicted to when it was made (a best effort
        that misses the goals is not re-planned every call), and it is recent."""
        if self._plan_X0 is None or t_s - self._last_full_t > self.ON_COURSE_MAX_S:
            return False
        drift = np.hypot(*(X - self._plan_X0).T)
        return bool(np.all(drift <= np.maximum(self.KEEP_TOL_FRACTION * self.tol,
                                               self.KEEP_DIST_FRACTION * dist)))

    def _slipped(self, z, t_s) -> bool:
        """Whether plan ``z`` from ``t_s`` ends too much later than the last fresh plan was
        to (see SLIP_FRACTION)."""
        slack = max(self.SLIP_FRACTION * self._plan_length, self.SLIP_TAUS * self.tau_ref)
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

    # ------------------------------------------------------------------ feasibility
    def _infeasibility(self, poses, targets, has_goal) -> dict[Any, str]:
        """Goals that cannot be reached independently, with the reason (keys: robot index)."""
        out: dict[Any, str] = {}
        m = self.model
        vel = m.eps2 * m.mu * m.gamma * m.velocity_scale
        ok = np.isfinite(self.dict_heading) & (np.hypot(*self.dict_velocity.T).T > 0)
        for i in range(self.n):
            if not has_goal[i]:
                continue
            if vel[i] == 0:
                out[i] = (f'robot {self.names[i]} does not travel (equal spheres or no excess '
                          'mass)')
            elif not ok[:, i].any():
                out[i] = (f'robot {self.names[i]}: no straight course within the bounds (no '
                          'forcing '
                          'allowed gives it a stable straight-line state: it turns for ever, '
                          'or its spring gives it no preferred heading)')
        D = targets - poses[:, :2]
        for i in range(self.n):
            for j in range(i + 1, self.n):
                if not (has_goal[i] or has_goal[j]) or vel[i] == 0 or vel[j] == 0:
                    continue
                ki, kj = m.K_per_stiffness[i], m.K_per_stiffness[j]
                if abs(ki - kj) > _SAME_RATIO_RTOL * max(ki, kj):
                    continue
                c = vel[j] / vel[i]
                gap = float(np.hypot(*(D[j] - c * D[i])))
                if gap > self.tol * (1 + abs(c)):
                    why = (f'robots {self.names[i]} and {self.names[j]} have the same '
                           'steering ratio K/stiffness '
                           f'({ki:.4g} m/N): they settle on the same headings and their '
                           f'straight-line displacements stay in the ratio {c:.3g}; the '
                           f'goals need {gap * 1e6:.1f} um more than that allows')
                    for r in (i, j):
                        if has_goal[r]:
                            out[r] = (out[r] + '; ' if r in out else '') + why
        return out

    # ------------------------------------------------------------------ status
    def _status(self, mode, forcing, state, targets, has_goal, dist, predicted, reasons,
                wall_s) -> dict[str, Any]:
        a, b, s = forcing
        h, _ = self.model.settled(state[2], a, b, s)
        c = self.model.coefficients(a, b, s)
        lock = np.abs(c['wpsi']) <= np.abs(c['nu'])
        moving = (c['wpsi'] != 0) | (c['nu'] != 0)
        err = np.hypot(*(predicted - targets).T)
        robots = []
        for i in range(self.n):
            copy, stable = None, None
            if np.isfinite(h[i]):
                w = wrap_angle(float(h[i]))
                stable = w if -0.5 * math.pi < w <= 0.5 * math.pi else wrap_angle(w - math.pi)
                copy = 0 if abs(wrap_angle(w - stable)) < 1e-6 else 1
            # A plan that misses is the search's state, not the physics': "feasible" is
            # false only where the physics or the bounds forbid the goal (_infeasibility).
            planner_miss = (mode in ('planning', 'waiting', 'best_effort') and has_goal[i]
                            and err[i] > self.tol and i not in reasons)
            reason = reasons.get(i, '')
            search = ''
            if planner_miss:
                search = (f'{"no plan found" if mode == "best_effort" else "no plan found yet"}'
                          f' brings robot {self.names[i]} within the tolerance: the best so far '
                          f'leaves it {err[i] * 1e6:.1f} um from its goal')
            robots.append({
                'has_goal': bool(has_goal[i]),
                'distance_to_goal_m': float(dist[i]),
                'reached': bool(has_goal[i] and dist[i] <= self.tol),
                'predicted_error_m': float(err[i]),
                'copy': copy, 'stable_heading_rad': stable,
                'regime': ('still' if not moving[i] else 'straight' if lock[i] else 'rotating'),
                'feasible': not reason, 'reason': reason, 'search': search,
            })
        cell_reason = reasons.get('cell', '')
        all_reasons = [r['reason'] for r in robots if r['reason']] + (
            [cell_reason] if cell_reason else [])
        searches = [r['search'] for r in robots if r['search']]
        return {
            'mode': mode, 'forcing': [a, b, s],
            'feasible': not all_reasons, 'reason': '; '.join(dict.fromkeys(all_reasons)),
            'searching': bool(searches), 'search': '; '.join(searches),
            'plan_step': self._step_offset if self.plan.shape[0] else None,
            'plan_steps': self._step_offset + int(self.plan.shape[0]),
            'plan_remaining_s': float(self.plan[:, 2].sum()),
            'planning_time_s': wall_s, 'plans_made': self.plans_made,
            'robots': robots,
        }
