"""Ensemble steering (bd_ros.core.control.ensemble and ensemble_response), closing the loop in-process.

The plant is the core's averaged :class:`~bd_ros.core.world.simulator.Simulator`, one per robot, all
given the same forcing (each robot's spring at its own ``stiffness_scale`` times the commanded
stiffness); the planner only sees the poses. Every judgement is made from the plant's poses.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from bd_ros.config import load_params_file, robot_from_values
from bd_ros.core.model.angles import angle_difference
from bd_ros.core.model.averaged import MeanRates, spring_elliptic_headings
from bd_ros.core.control.ensemble import EnsemblePlanner, PlannerTuning
from bd_ros.core.control.ensemble.pooled import Transitions, pooled_plans
from bd_ros.core.control.ensemble.refine import refine
from bd_ros.core.control.ensemble_response import CellResponse, ModelRobot
from bd_ros.core.model.forcing import Forcing
from bd_ros.core.model.noise import NoiseSettings
from bd_ros.core.model.params import RobotParams
from bd_ros.core.world.simulator import Simulator
from bd_ros.core.control.steering import SteeringBounds

CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'bd_ros.yaml'
BASE = robot_from_values(load_params_file(str(CONFIG)))
BOUNDS = SteeringBounds(max_amplitude_m_s2=300.0, min_stiffness_n_m=1e-7,
                        max_stiffness_n_m=1e-4)
UM = 1e-6
#: Control period of the closed loops [s] (a few per time constant of the robots).
CONTROL_PERIOD_S = 4.0


def build(r1_m: float, r2_m: float) -> RobotParams:
    return dataclasses.replace(BASE, radius1_m=r1_m, radius2_m=r2_m)


TWO = [ModelRobot(BASE, 1.0), ModelRobot(BASE, 2.0)]
TWO_STARTS = [(0.0, 0.0, 0.3), (50 * UM, 0.0, 0.3)]
# 200 um apart, in different directions from the starts.
TWO_GOALS = [(60 * UM, 120 * UM), (-40 * UM, -55 * UM)]
THREE = [ModelRobot(BASE, 1.0), ModelRobot(build(24e-6, 16e-6), 2.0),
         ModelRobot(build(28e-6, 12e-6), 0.5)]
THREE_STARTS = [(0.0, 0.0, 0.3), (50 * UM, 0.0, 1.0), (0.0, 50 * UM, -0.5)]
THREE_GOALS = [(120 * UM, 0.0), (-60 * UM, 80 * UM), (20 * UM, -100 * UM)]


def closed_loop(model, plant, starts, goals, tolerance_m, t_max_s=6000.0,
                candidates=EnsemblePlanner.ALL_CANDIDATES, noise=None):
    """Run the planner (its ``model`` of the robots) on the ``plant``'s simulators until it
    stops commanding (arrival or best effort) or ``t_max_s``; return the final poses, the
    last status and the time. ``noise``: one NoiseSettings per plant robot. The loop stops at
    the first 'reached', so the final poses are the ones the planner judged: a test of
    arrival checks them against the goal tolerance itself."""
    # The planning budget is work (candidates refined), so the plans do not depend on the
    # machine's load.
    planner = EnsemblePlanner(model, BOUNDS, goal_tolerance_m=tolerance_m,
                              control_period_s=CONTROL_PERIOD_S, planning_candidates=candidates)
    sims = [Simulator(r.params, forcing=(0.0, 0.0, BASE.stiffness_n_m), pose=p,
                      noise=None if noise is None else noise[i])
            for i, (r, p) in enumerate(zip(plant, starts))]
    t = 0.0
    while True:
        cmd = planner.update(t, [s.pose for s in sims], goals)
        if cmd.status['mode'] not in ('planning', 'waiting') or t >= t_max_s:
            break
        a, b, s = cmd.forcing
        assert abs(a) <= BOUNDS.max_amplitude_m_s2 and abs(b) <= BOUNDS.max_amplitude_m_s2
        assert BOUNDS.min_stiffness_n_m <= s <= BOUNDS.max_stiffness_n_m
        for r, sim in zip(plant, sims):
            sim.set_forcing(a, b, s * r.stiffness_scale)
            sim.advance(CONTROL_PERIOD_S)
        t += CONTROL_PERIOD_S
    return np.array([s.pose for s in sims]), cmd, t


def distances(poses, goals):
    return np.hypot(*(poses[:, :2] - np.array(goals)).T)


def off_by_10_percent(robots, what):
    """The planner's model: every robot's size (both radii) or spring 10% off, alternately
    too large and too small."""
    out = []
    for i, r in enumerate(robots):
        f = 1.1 if i % 2 == 0 else 0.9
        if what == 'radii':
            p = r.params
            out.append(ModelRobot(dataclasses.replace(p, radius1_m=p.radius1_m * f,
                                                     radius2_m=p.radius2_m * f),
                                 r.stiffness_scale))
        else:
            out.append(ModelRobot(r.params, r.stiffness_scale * f))
    return out


# ---------------------------------------------------------------------- the response model

def test_segment_response_matches_the_simulator():
    """Closed-form heading and quadrature displacement against the simulator's RK4 of the
    general harmonic averaged model, in both regimes."""
    cell = CellResponse(THREE)
    rng = np.random.default_rng(3)
    regimes = set()
    for _ in range(8):
        a, b = rng.uniform(-300, 300, 2)
        s = 10 ** rng.uniform(-6.5, -4.5)
        T = rng.uniform(5, 300)
        phi0 = rng.uniform(-math.pi, math.pi, 3)
        x, y, phi = cell.advance(np.zeros(3), np.zeros(3), phi0, a, b, s, T)
        for i, r in enumerate(THREE):
            sim = Simulator(r.params, forcing=(a, b, s * r.stiffness_scale),
                            pose=(0.0, 0.0, phi0[i]))
            regimes.add(sim.prediction().regime)
            sim.advance(T)
            px, py, ph = sim.pose
            assert math.hypot(x[i] - px, y[i] - py) < 1e-3 * UM + 1e-6 * math.hypot(px, py)
            assert abs(angle_difference(phi[i], ph)) < 1e-6
    assert regimes == {'straight', 'rotating'}


def test_settled_heading_is_the_stable_closed_form_and_its_basin():
    """The settled heading is a stable root of sin 2phi0 = Phi (physics.md sec. 4), the copy
    the robot reaches from where it is (a long simulation ends there), with the velocity of
    the averaged model there; the rates anywhere are the general harmonic model's."""
    cell = CellResponse(TWO)
    a, b, s = 250.0, 60.0, 9.5e-6
    for phi0 in np.linspace(-3.0, 3.0, 7):
        h, v = cell.settled(np.full(2, phi0), a, b, s)
        for i, r in enumerate(TWO):
            p = r.params.dimensionless(stiffness_n_m=s * r.stiffness_scale)
            stable = [hh for hh, st in spring_elliptic_headings(a, b, p.K) if st]
            assert min(abs(angle_difference(h[i], hh)) for hh in stable) < 1e-9
            sim = Simulator(r.params, forcing=(a, b, s * r.stiffness_scale),
                            pose=(0.0, 0.0, phi0))
            sim.advance(2000.0)
            assert abs(angle_difference(sim.pose[2], h[i])) < 1e-6
            rates = MeanRates(p, Forcing.elliptic(a, b))
            V, om = r.params.velocity_scale_m_s, r.params.omega_rad_s
            assert np.allclose(v[i], np.array(rates.velocity(h[i])) * V, rtol=1e-9, atol=1e-18)
            vx, vy, w = cell.rates(np.full(2, phi0), a, b, s)
            ref = np.array(rates.rhs(phi0)) * [V, V, om]
            assert np.allclose([vx[i], vy[i], w[i]], ref, rtol=1e-9, atol=1e-18)


# ---------------------------------------------------------------------- pooled time-sharing

def simulate_plan(robots, poses, plan, forcing_of):
    """Run plan rows ``(th, log s, T)`` on one core Simulator per robot; the final poses."""
    sims = [Simulator(r.params, forcing=(0.0, 0.0, BASE.stiffness_n_m), pose=p)
            for r, p in zip(robots, poses)]
    for row in plan:
        a, b, s = (float(v) for v in forcing_of(row[:2]))
        for r, sim in zip(robots, sims):
            sim.set_forcing(a, b, s * r.stiffness_scale)
            sim.advance(float(row[2]))
    return np.array([sim.pose for sim in sims])


def test_a_transition_between_patterns_flips_the_copies_it_lists():
    """From robots settled under a forcing ``j`` in given copies, a rotation then a forcing
    ``k`` held to settle leave each robot in its copy XOR the transition's flip: checked on
    the core's simulator (RK4 of the general averaged model)."""
    planner = EnsemblePlanner(THREE, BOUNDS, control_period_s=CONTROL_PERIOD_S)
    d = planner.dictionary
    trans = Transitions(d, planner.tuning, CONTROL_PERIOD_S)
    bits = np.array([1, 0, 1])
    checked = 0
    for fam in (0, 1):
        for f in range(0, len(trans.flips[fam]), max(1, len(trans.flips[fam]) // 2)):
            j, r, k = trans.triples[fam][f][0]
            starts = [(0.0, 0.0, h) for h in d.heading[j] + math.pi * bits]
            rows = [trans.rotations[r], [*d.z[k], 8 * np.max(d.tau[k])]]
            end = simulate_plan(THREE, starts, rows, d.forcing_of)
            copies = bits ^ trans.flips[fam][f]
            for i in range(3):
                want = d.heading[k, i] + math.pi * copies[i]
                assert abs(angle_difference(end[i, 2], want)) < 0.02, (fam, f, i)
            checked += 1
    assert checked >= 2


def test_a_pooled_plan_takes_the_robots_to_their_goals_on_the_simulator():
    """One linear programme over a sequence of copy patterns, corrected through the model's
    transients: run open loop on the core's simulator, the plan takes every robot most of the
    way (within a tenth of its distance), and refined as a fresh candidate is, to its goal."""
    planner = EnsemblePlanner(THREE, BOUNDS, control_period_s=CONTROL_PERIOD_S)
    d, cost = planner.dictionary, planner._cost
    poses = np.array(THREE_STARTS)
    targets = np.array(THREE_GOALS)
    state = (poses[:, 0].copy(), poses[:, 1].copy(), poses[:, 2].copy())
    dist = distances(poses, THREE_GOALS)
    cost.t_cap, cost.path_free = cost.time_cap(dist), cost.free_path(dist)
    plans = pooled_plans(cost, Transitions(d, planner.tuning, CONTROL_PERIOD_S), state,
                         targets)
    assert plans
    end = simulate_plan(THREE, THREE_STARTS, plans[0], d.forcing_of)
    assert np.all(distances(end, THREE_GOALS) < 0.1 * dist), distances(end, THREE_GOALS)
    z, _ = refine(cost, plans[0], state, targets, max_nfev=planner.tuning.fresh_nfev)
    end = simulate_plan(THREE, THREE_STARTS, z, d.forcing_of)
    assert np.all(distances(end, THREE_GOALS) < 0.1 * UM), distances(end, THREE_GOALS)


# ---------------------------------------------------------------------- closed loops

def test_two_robots_differing_in_stiffness_reach_goals_apart():
    poses, cmd, _ = closed_loop(TWO, TWO, TWO_STARTS, TWO_GOALS, tolerance_m=2 * UM)
    assert math.dist(TWO_GOALS[0], TWO_GOALS[1]) == pytest.approx(200 * UM, rel=0.02)
    assert cmd.status['mode'] == 'reached'
    assert cmd.forcing[:2] == (0.0, 0.0)
    assert np.all(distances(poses, TWO_GOALS) <= 2 * UM)


def test_three_robots_differing_in_radii_and_stiffness_reach_their_goals():
    poses, cmd, _ = closed_loop(THREE, THREE, THREE_STARTS, THREE_GOALS, tolerance_m=4 * UM)
    assert cmd.status['mode'] == 'reached'
    assert np.all(distances(poses, THREE_GOALS) <= 4 * UM)


def test_a_model_10_percent_off_still_reaches_the_goals():
    """Two robots, the model's springs 10% off (the sizes 10% off with noise: the detour test
    below, and three robots through the real nodes in test_cell_controller_node.py)."""
    model = off_by_10_percent(TWO, 'stiffness')
    poses, cmd, _ = closed_loop(model, TWO, TWO_STARTS, TWO_GOALS, tolerance_m=2 * UM)
    assert cmd.status['mode'] == 'reached'
    assert np.all(distances(poses, TWO_GOALS) <= 2 * UM)


def test_pooled_plans_the_robots_do_not_follow_are_given_up():
    """Pooled plans turn the robots through the rotating regime between their patterns, and
    which copy a robot then reaches rests on its turning rate: with the model's sizes 10% off
    (no noise), the robots left the paths the model gave them, and each new pooled plan went
    wrong in a new way. Once three pooled plans in a row have taken some robot more than three
    tolerances from where the model put it, the planner leaves them out: the robots arrive in
    under twice the time the exact model takes (run here), which keeps its pooled plans."""
    made = []

    class Recording(EnsemblePlanner):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)
    runs = {}
    for name, model in (('exact', THREE), ('off', off_by_10_percent(THREE, 'radii'))):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(sys.modules[__name__], 'EnsemblePlanner', Recording)
            poses, cmd, t = closed_loop(model, THREE, THREE_STARTS, THREE_GOALS,
                                        tolerance_m=4 * UM, t_max_s=8000.0)
        assert cmd.status['mode'] == 'reached', (name, t, cmd.status)
        assert np.all(distances(poses, THREE_GOALS) <= 4 * UM)
        runs[name] = (t, made[-1]._pool_off)
    assert runs['exact'][1] is False and runs['off'][1] is True, runs
    assert runs['off'][0] < 2.0 * runs['exact'][0], runs


def test_with_one_candidate_per_plan_a_wrong_model_and_noise_still_arrive():
    """The least planning budget (planning_candidates 1: only the best candidate of each
    fresh plan refined), with the model's sizes 10% off and room-temperature noise: the first plan
    here was a long detour, and refining it from the measured poses kept extending the segment
    under way (the robots drifted hundreds of um away, never arriving). Two rules guard this
    now: a plan whose end slips is re-made from fresh candidates, and a detour's path is
    costed as an expected miss (either alone brings these robots in)."""
    noise = [NoiseSettings(293.0, 4 + i, 0.05, (0.0, 0.0)) for i in range(3)]
    poses, cmd, t = closed_loop(off_by_10_percent(THREE, 'radii'), THREE, THREE_STARTS,
                                THREE_GOALS, tolerance_m=4 * UM, t_max_s=4000.0,
                                candidates=1, noise=noise)
    assert cmd.status['mode'] == 'reached', (t, cmd.status)
    assert np.all(distances(poses, THREE_GOALS) <= 4 * UM)


def test_the_compiled_rollout_is_the_numpy_one():
    """The planner's rollouts run compiled (numba, the extra bd_ros[fast]); they are the numpy
    formulas element by element: random plans of six segments whose robots lock, rotate or
    stand still (no forcing) agree to rounding, positions and headings and start margins."""
    model = CellResponse(THREE)
    rng = np.random.default_rng(3)
    f = np.empty((40, 6, 4))
    f[..., :2] = rng.uniform(-300.0, 300.0, (40, 6, 2))
    f[..., 2] = np.exp(rng.uniform(math.log(1e-8), math.log(1e-3), (40, 6)))
    f[..., 3] = rng.uniform(0.0, 300.0, (40, 6))
    f[0, 2, :2] = 0.0
    start = ([0.0, 50 * UM, 0.0], [0.0, 0.0, 50 * UM], [0.3, 1.0, -0.5])
    ref = model._rollout_numpy(*start, f, True)
    out = model._rollout_compiled(*start, f, True)
    lock = model.coefficients(f[..., 0], f[..., 1], f[..., 2])
    rotating = np.abs(lock['wpsi']) > np.abs(lock['nu'])
    assert 0.2 < rotating.mean() < 0.8          # both regimes are exercised
    for r, o in zip(ref[:2], out[:2]):
        np.testing.assert_allclose(o, r, rtol=0, atol=1e-15)        # m, of ~1e-4 m
    np.testing.assert_allclose(out[2], ref[2], rtol=0, atol=1e-9)   # rad, of up to ~1e2
    np.testing.assert_array_equal(out[3], ref[3])


def test_detours_are_costed_by_the_model_error_they_would_accumulate():
    """The model's sizes 10% off and room-temperature noise, every candidate refined (no
    budget: the run does not depend on the machine). The most accurate plan on the model was
    a detour several times the distance; run on the real robots it ended further from the
    goals than it started, and the robots never arrived. Each plan's cost now counts the miss
    a model a tenth off would make over its path."""
    noise = [NoiseSettings(293.0, 30 + i, 0.05, (0.0, 0.0)) for i in range(3)]
    poses, cmd, t = closed_loop(off_by_10_percent(THREE, 'radii'), THREE, THREE_STARTS,
                                THREE_GOALS, tolerance_m=4 * UM, t_max_s=4000.0, noise=noise)
    assert cmd.status['mode'] == 'reached', (t, cmd.status)
    assert np.all(distances(poses, THREE_GOALS) <= 4 * UM)


def test_identical_robots_sent_apart_are_infeasible_and_meet_halfway():
    """Two identical robots at one point move as one: the least total squared distance to
    two goals is at their midpoint."""
    twins = [ModelRobot(BASE, 1.0), ModelRobot(BASE, 1.0)]
    starts = [(0.0, 0.0, 0.3)] * 2
    goals = [(60 * UM, 80 * UM), (-40 * UM, 20 * UM)]
    poses, cmd, _ = closed_loop(twins, twins, starts, goals, tolerance_m=2 * UM)
    status = cmd.status
    assert status['mode'] == 'best_effort' and status['feasible'] is False
    assert 'same steering ratio' in status['reason']
    assert all(not r['feasible'] for r in status['robots'])
    midpoint = np.mean(goals, axis=0)
    assert np.all(np.hypot(*(poses[:, :2] - midpoint).T) < 5 * UM)


def test_a_feasible_goal_set_is_tried_longer_before_a_best_effort():
    """When no plan gains (here: a least gain out of reach), twins sent apart (known
    unreachable, with the reason) settle for their best effort after best_effort_tries calls;
    robots of different build, whose goals are feasible (the search missed), only after
    best_effort_tries_feasible: under noise or a wrong model they move between tries, and a
    later fresh plan can find the gain."""
    tuning = PlannerTuning(min_gain=1e30)
    twins = [ModelRobot(BASE, 1.0), ModelRobot(BASE, 1.0)]

    def modes(robots, starts, goals, calls):
        planner = EnsemblePlanner(robots, BOUNDS, goal_tolerance_m=2 * UM, tuning=tuning,
                                  planning_candidates=1)
        out = [planner.update(0.0, starts, goals).status]
        out += [planner.update(float(k), starts).status for k in range(1, calls)]
        return [st['mode'] for st in out], out[-1]

    got, last = modes(twins, [(0.0, 0.0, 0.3)] * 2, [(60 * UM, 80 * UM), (-40 * UM, 20 * UM)],
                      4)
    assert got == ['waiting', 'waiting', 'best_effort', 'best_effort']
    assert last['feasible'] is False
    n = tuning.best_effort_tries_feasible
    assert n > tuning.best_effort_tries
    got, last = modes(TWO, TWO_STARTS, TWO_GOALS, n)
    assert got == ['waiting'] * (n - 1) + ['best_effort'] and last['feasible'] is True


def test_a_robot_without_a_goal_stays_near_where_it_is():
    goals = [TWO_GOALS[0], None]
    poses, cmd, _ = closed_loop(TWO, TWO, TWO_STARTS, goals, tolerance_m=2 * UM)
    assert cmd.status['mode'] == 'reached'
    assert math.dist(poses[0, :2], TWO_GOALS[0]) <= 2 * UM
    assert math.dist(poses[1, :2], TWO_STARTS[1][:2]) < 5 * UM
    assert cmd.status['robots'][1]['has_goal'] is False


def test_a_robot_without_a_straight_course_is_reported():
    """A spring of zero stiffness gives no preferred heading: no forcing steers it."""
    robots = [ModelRobot(BASE, 1.0), ModelRobot(BASE, 0.0)]
    cmd = EnsemblePlanner(robots, BOUNDS).update(0.0, TWO_STARTS, TWO_GOALS)
    assert cmd.status['feasible'] is False
    assert 'no straight course' not in cmd.status['robots'][0]['reason']
    assert 'no straight course' in cmd.status['robots'][1]['reason']


# ---------------------------------------------------------------------- interface

def test_bad_input_is_a_one_line_error_and_changes_nothing():
    planner = EnsemblePlanner(TWO, BOUNDS)
    with pytest.raises(ValueError, match='poses must have shape'):
        planner.update(0.0, [(0.0, 0.0, 0.0)], [None, None])
    with pytest.raises(ValueError, match='goals'):
        planner.update(0.0, TWO_STARTS, [(1.0, math.nan), None])
    with pytest.raises(ValueError, match='one entry per robot'):
        planner.update(0.0, TWO_STARTS, [None])
    assert np.all(np.isnan(planner.goals))
    with pytest.raises(ValueError, match='spring robots only'):
        ModelRobot(dataclasses.replace(BASE, robot_type='rod'))
    with pytest.raises(ValueError, match='stiffness_scale'):
        ModelRobot(BASE, -1.0)


def test_without_goals_the_forcing_is_zero():
    cmd = EnsemblePlanner(TWO, BOUNDS).update(0.0, TWO_STARTS, [None, None])
    assert cmd.status['mode'] == 'idle' and cmd.forcing[:2] == (0.0, 0.0)



def test_plans_are_a_function_of_the_inputs_and_a_schedule_is_the_plans_next_horizon():
    """Two planners given the same inputs make the same plan bit for bit (the budget is work,
    not wall time); the schedule is the plan's first 10 s, segment by segment."""
    a = EnsemblePlanner(THREE, BOUNDS, goal_tolerance_m=4 * UM, control_period_s=1.0)
    b = EnsemblePlanner(THREE, BOUNDS, goal_tolerance_m=4 * UM, control_period_s=1.0)
    ca = a.update(0.0, THREE_STARTS, THREE_GOALS)
    cb = b.update(0.0, THREE_STARTS, THREE_GOALS)
    assert ca.forcing == cb.forcing and np.array_equal(a.plan, b.plan)
    segs = a.schedule(ca, 10.0)
    assert sum(d for d, _ in segs) == pytest.approx(min(10.0, a.plan[:, 2].sum()), abs=1e-9)
    assert segs[0][1] == ca.forcing
    durations = np.cumsum(a.plan[:, 2])
    assert len(segs) == 1 + int(np.searchsorted(durations, 10.0 - 1e-9))


def test_a_reachable_goal_set_is_feasible_while_the_search_has_not_found_a_plan():
    """A single refined candidate from far away misses the tolerance: the status says the
    search has not found one yet, with the robots' names, and does not call the goals
    infeasible. (The pooled time-sharing plan would meet even this tolerance on the model:
    it is left out, so that the search has not found a plan.)"""
    planner = EnsemblePlanner(THREE, BOUNDS, goal_tolerance_m=0.01 * UM,
                              planning_candidates=1, names=['left', 'middle', 'right'],
                              tuning=PlannerTuning(pool_starts=0))
    cmd = planner.update(0.0, THREE_STARTS, THREE_GOALS)
    st = cmd.status
    assert st['mode'] == 'planning' and st['feasible'] is True and st['reason'] == ''
    assert st['searching'] is True and 'no plan found yet brings robot' in st['search']
    assert any(name in st['search'] for name in ('left', 'middle', 'right'))
    assert all(r['feasible'] for r in st['robots'])


def test_the_schedule_loop_reaches_the_goals_as_the_nodes_would(tmp_path):
    """The cell controller's loop in process (plans sent as 10 s schedules, executed by the
    dynamics node's tick) brings three robots of different build within the tolerance."""
    import yaml

    from bd_ros.config import load_params_file
    from bd_ros.core.loops.cell_controller import planner_from_values
    from bd_ros.core.loops.ensemble_loop import ScheduleLoop
    builds = {'r1': {}, 'r2': {'radius1_m': 24e-6, 'radius2_m': 16e-6, 'stiffness_scale': 2.0},
              'r3': {'radius1_m': 28e-6, 'radius2_m': 12e-6, 'stiffness_scale': 0.5}}
    plant = {n: dict(b, initial_x_m=x, initial_y_m=y, initial_heading_rad=h)
             for (n, b), (x, y, h) in zip(builds.items(), THREE_STARTS)}
    path = tmp_path / 'cell.yaml'
    path.write_text(yaml.safe_dump({
        'dynamics_node': {'ros__parameters': {'robots': list(builds), 'update_rate_hz': 1.0,
                                              **plant}},
        'cell_controller_node': {'ros__parameters': {'robots': list(builds),
                                                     'control_rate_hz': 1.0,
                                                     'goal_tolerance_m': 4 * UM, **builds}}}))
    loop = ScheduleLoop(load_params_file(str(path), 'dynamics_node'),
                        planner_from_values(load_params_file(str(path), 'cell_controller_node')),
                        horizon_s=10.0, retry_s=1.0)
    result = loop.run(THREE_GOALS, t_max_s=4000.0)
    assert result.reached, result.status
    assert np.all(distances(result.poses, THREE_GOALS) < 4 * UM)
    assert result.closest_approach_m < 60 * UM      # these scenarios overlap (not physical)
