"""The ensemble planner's tuned constants, in one place.

Each field of :class:`PlannerTuning` says what it trades; docs/ensemble.md, sec. 8 tabulates
them with how each was chosen. An :class:`~bd_ros.core.control.ensemble.EnsemblePlanner`
takes one as its ``tuning`` argument (the defaults are the shipped planner's).
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ['PlannerTuning']


@dataclass(frozen=True)
class PlannerTuning:
    """Tuned constants of :class:`~bd_ros.core.control.ensemble.EnsemblePlanner` (sec. 8 of
    docs/ensemble.md: what each trades and how it was chosen)."""

    # -- the dictionary of shared forcings (sec. 4, time-sharing)
    #: Ellipse angles (at the amplitude bound) x stiffnesses of the dictionary: more columns
    #: fit the displacements better, at the cost of the NNLS and the copy patterns' search.
    n_angles: int = 24
    n_stiffnesses: int = 5
    #: The lowest commanded stiffness, as a fraction of the highest, when the bounds allow 0
    #: (log s must stay finite).
    lowest_stiffness_fraction: float = 1e-3
    #: Typical time constant [s] assumed when no dictionary forcing settles any robot.
    fallback_tau_s: float = 10.0

    # -- the cost of a plan (sec. 4)
    #: Cost of plan duration, in squared goal tolerances per second: prefers quicker plans
    #: among equally accurate ones, small enough never to outweigh a tolerance of miss.
    time_weight: float = 1e-4
    #: ``t_cap`` is time_cap_factor times what the slowest robot needs at its fastest
    #: straight-line speed, plus time_cap_settle_taus typical time constants; plans longer
    #: than it cost overtime_weight tolerances per fraction of it over (long detours against
    #: accuracy).
    time_cap_factor: float = 3.0
    time_cap_settle_taus: float = 20.0
    overtime_weight: float = 10.0
    #: Relative error assumed of the model's straight-line displacements: a robot travelling a
    #: path of length L ends, in expectation, path_error_fraction * L off its prediction, and
    #: each plan's cost counts that error as if it were a predicted miss. Time-sharing that
    #: detours far is ill-conditioned: a detour several times the distance, on a model a tenth
    #: off, ends further from the goals than it started, and re-planning from there diverges.
    path_error_fraction: float = 0.1
    #: ... except when every robot with a goal is within this many tolerances of it: a last
    #: correction may need a detour long against the miss it removes, and what it misses by
    #: is re-planned from a few tolerances, not from far away.
    path_error_beyond_tols: float = 3.0
    #: A robot's path up to path_free_ratio times what it travels in the least time the
    #: goals need (the slowest robot's distance over its top speed, as ``t_cap``) costs
    #: nothing: a plan R times longer than that, on a model wrong by a fraction f, ends
    #: about f R times the distance off, and re-planning from there converges while f R
    #: stays well below one. 0: every metre of path costs.
    path_free_ratio: float = 10.0
    #: Segments starting a robot within margin_rad of an unstable heading cost up to
    #: margin_weight^2 squared tolerances: robustness of the copy reached against accuracy.
    margin_rad: float = 0.2
    margin_weight: float = 3.0

    # -- candidates of a fresh plan (sec. 4, time-sharing and final approach)
    #: Time-sharing patterns (family and copies) made into plans and refined.
    n_patterns: int = 3
    #: Entry segments settle for this many of the slowest robot's time constants.
    settle_taus: float = 5.0
    #: Rounds of feeding the transients' offsets back into the dwell times.
    transient_rounds: int = 3
    #: Dwell times under this many typical time constants are dropped from a plan.
    min_dwell_taus: float = 1e-3
    #: Iterations of the NNLS per dictionary column (scipy's default is 3 per column).
    nnls_iterations_per_column: int = 20
    #: Random short plans tried for the final approach, and how many are refined; each
    #: segment at most random_segment_taus typical time constants long.
    n_random: int = 384
    n_refine: int = 3
    random_segment_taus: float = 4.0

    #: Pooled time-sharing (one linear programme over a sequence of copy patterns): the
    #: starting patterns grown into sequences, the most patterns in a sequence, the
    #: transitions out of its last pattern tried per step (best priced first), and the least
    #: relative gain of a step that lets the sequence grow further.
    pool_starts: int = 1
    pool_blocks: int = 16
    pool_tries: int = 4
    pool_min_gain: float = 0.02
    #: A pooled plan replaced by a fresh one before pool_replaced_fraction of it has run, or
    #: after it has taken some robot more than pool_drift_tols tolerances from where the model
    #: puts it, is a miss; after pool_max_misses in a row the planner leaves pooled plans
    #: (and the path allowance) out until the goals change: their transitions rest on the
    #: robots' turning rates, which a wrong model gets wrong.
    pool_replaced_fraction: float = 0.05
    pool_drift_tols: float = 3.0
    pool_max_misses: int = 3
    #: Transitions between patterns: the pool_exits quickest-settling forcings of each
    #: family as the forcings held before and after, and rotations of rotation_steps
    #: durations, rotation_step_taus typical time constants apart (more transitions reach more
    #: patterns, at the cost of listing them once per planner).
    pool_exits: int = 8
    rotation_steps: int = 32
    rotation_step_taus: float = 1.0 / 16.0
    #: The correction of a pooled plan for its transients: steps of the sequential linear
    #: programme, its first trust region and its difference step (typical time constants).
    pool_transient_rounds: int = 8
    pool_trust_taus: float = 5.0
    pool_step_taus: float = 1e-2
    #: Where a pooled plan needs every robot settled (entering a pattern, before a
    #: transition), the forcing is held this many of the slowest robot's time constants.
    pool_settle_taus: float = 3.0
    #: Price of a miss in the linear programme, in seconds per second of travel at the top
    #: speed: high enough that a reachable displacement is met exactly, finite so that every
    #: sequence has a plan.
    pool_miss_weight: float = 100.0

    # -- refinement through the model (sec. 4, refinement)
    #: Evaluations of the Gauss-Newton of a fresh candidate, and of the plan under way (or a
    #: plan rounded to control periods): accuracy of a plan against planning time.
    fresh_nfev: int = 30
    under_way_nfev: int = 10
    #: Segments a refinement optimises: the last ones of a longer plan (its head is kept).
    refine_segments: int = 12
    #: Relative step of the forward-difference Jacobian (in units of the scaled parameters).
    jacobian_step: float = 1e-6
    #: Longest segment a refinement may make, in typical time constants.
    max_segment_taus: float = 2000.0
    #: A plan rounded to control periods is kept when it costs at most this many squared
    #: tolerances more than the unrounded one.
    rounding_slack: float = 1.0
    #: Segments of a fresh plan shorter than this many typical time constants are dropped
    #: (they only cost a command).
    negligible_segment_taus: float = 1e-6

    # -- the receding horizon (sec. 4, receding horizon and stopping)
    #: A plan is kept (not re-optimised) while each robot's predicted final error is below
    #: the larger of keep_tol_fraction tolerances and keep_dist_fraction of its distance.
    keep_tol_fraction: float = 0.4
    keep_dist_fraction: float = 0.03
    #: A plan that misses by less than the larger of one tolerance and this fraction of the
    #: distance is refined, not replaced.
    refine_dist_fraction: float = 0.1
    #: A new plan replaces the one under way only if its cost is this many times lower
    #: (dithering between near-equal plans against following a better one).
    switch_gain: float = 2.0
    #: Re-arm after arrival when a robot is this many tolerances from its goal.
    rearm_factor: float = 2.0
    #: Least improvement of the total squared distance (in squared tolerances) a plan must
    #: promise; below it the planner stops (best effort).
    min_gain: float = 0.05
    #: Fresh plans in a row that must fail before the planner settles for its best effort,
    #: when some goal is known to be unreachable (the status gives the reason).
    best_effort_tries: int = 3
    #: The same when every goal is feasible (the search missed): under noise or a model that
    #: is off, the robots near their goals move between tries, and a later fresh plan (new
    #: random candidates, from where they are then) often finds a gain.
    best_effort_tries_feasible: int = 10
    #: A plan still ending where it was predicted to is kept this long without a full
    #: re-plan even if that misses the goals (simulated seconds).
    on_course_max_s: float = 60.0
    #: A refinement may put the plan's end later than the end planned by at most this fraction
    #: of the planned duration (or slip_taus typical time constants, if more); beyond it the
    #: plan is re-made from fresh candidates only. A model that is wrong about a long detour
    #: otherwise keeps extending the segment under way and never arrives.
    slip_fraction: float = 0.25
    slip_taus: float = 2.0

    # -- the feasibility report (sec. 5)
    #: Relative tolerance at which two robots count as having the same steering ratio.
    same_ratio_rtol: float = 1e-6
