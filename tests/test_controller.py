"""The closed-loop heading controller (bd_ros.core.control.controller), run against the core's simulator.

Every judgement is made from the simulated poses. Run lengths are counted in the *plant's* own
time constant (:func:`plant_time_constant`), computed from the plant's parameters, never in
the time constant the controller reports from its own (possibly wrong) model.
"""
from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from bd_ros.core.model.angles import angle_difference, wrap_angle
from bd_ros.core.model.averaged import MeanRates
from bd_ros.core.control.controller import HeadingController
from bd_ros.core.model.forcing import Forcing
from bd_ros.core.model.params import RobotParams
from bd_ros.core.world.simulator import Simulator
from bd_ros.core.control.steering import Steering, SteeringBounds

DEG = math.pi / 180


def plant_time_constant(plant: RobotParams, bounds: SteeringBounds, goal_kind: str,
                        goal_rad: float) -> float:
    """Time constant [s] of the plant's own stable state for a goal.

    The forcing is the one an inversion *with the plant's parameters* chooses (what a
    controller with an exact model would command); the time constant is
    ``1 / |d(dphi/dt)/dphi|`` of the plant's averaged rotation rate at the stable state of
    that forcing nearest the goal, from the general harmonic computation
    (:class:`~bd_ros.core.model.averaged.MeanRates`), not from the inversion's closed forms.
    """
    steer = Steering(plant, bounds)
    sol = steer.for_course(goal_rad) if goal_kind == 'course' else steer.for_heading(goal_rad)
    a, b, third = sol.forcing
    p = (plant.dimensionless(rod_amplitude_m=third) if plant.robot_type == 'rod'
         else plant.dimensionless(stiffness_n_m=third))
    stable = [s for s in MeanRates(p, Forcing.elliptic(a, b)).rectilinear_states() if s.stable]
    if goal_kind == 'course':
        state = min(stable, key=lambda s: abs(angle_difference(s.course, goal_rad)))
    else:
        state = min(stable, key=lambda s: abs(angle_difference(s.heading, sol.heading_rad)))
    return abs(1.0 / state.slope) / plant.omega_rad_s


def test_controller_imports_no_ros():
    code = ('import sys, bd_ros.core.control.controller; '
            'sys.exit(1 if any(m.split(".")[0] in ("rclpy", "std_msgs", "geometry_msgs") '
            'for m in sys.modules) else 0)')
    assert subprocess.run([sys.executable, '-c', code]).returncode == 0


def test_plant_time_constant_is_the_rotation_rate_slope_of_the_plant():
    """The reference itself: the time constant is how fast a small heading offset decays in
    the plant's averaged model (integrated, not linearised)."""
    plant = RobotParams()
    bounds = SteeringBounds(300.0, 1e-8, 1e-3)
    c = math.radians(200)
    tau = plant_time_constant(plant, bounds, 'course', c)
    sol = Steering(plant, bounds).for_course(c)
    offset = 1e-4
    sim = Simulator(plant, 'averaged', forcing=sol.forcing,
                    pose=(0.0, 0.0, sol.heading_rad + offset))
    sim.advance(tau)
    assert angle_difference(sim.pose[2], sol.heading_rad) / offset == \
        pytest.approx(math.exp(-1.0), rel=1e-3)


def run_loop(plant, ctl, start_heading, t_end, forcing0, dt=0.1, model='averaged', goal=None):
    sim = Simulator(plant, model, forcing=forcing0, pose=(0.0, 0.0, start_heading))
    log = []
    while sim.time_s < t_end:
        x, y, yaw = sim.pose
        ctl.add_pose(sim.time_s, x, y, yaw)
        out = ctl.update(sim.time_s)
        if out.forcing is not None:
            sim.set_forcing(*out.forcing)
        log.append((sim.time_s, x, y, yaw, out))
        sim.advance(dt)
    return sim, log


def test_rod_closed_loop_reaches_course():
    plant = RobotParams(robot_type='rod')
    bounds = SteeringBounds(300.0)
    steer = Steering(plant, bounds)
    ctl = HeadingController(steer, 0.1)
    c = math.radians(200)
    ctl.set_course_goal(c)
    tau = plant_time_constant(plant, bounds, 'course', c)
    first = steer.for_course(math.radians(20))
    sim, log = run_loop(plant, ctl, first.heading_rad, 5 * tau, first.forcing)
    t, x, y = (np.array([r[i] for r in log]) for i in range(3))
    sel = t > t[-1] - tau / 2
    course = math.atan2(np.polyfit(t[sel], y[sel], 1)[0], np.polyfit(t[sel], x[sel], 1)[0])
    assert abs(wrap_angle(course - c)) < 1 * DEG


@pytest.mark.parametrize('mismatch', [1.0, 1.2])
def test_closed_loop_reverses_course(mismatch):
    """Feedforward alone cannot reverse (the old heading + pi is a stable state of the same
    forcing); the loop does within five of the plant's time constants, also with the model's
    viscosity and excess mass off by 20% (its model then turns slower than the plant)."""
    plant = RobotParams()
    model = dataclasses.replace(plant, viscosity_pa_s=plant.viscosity_pa_s * mismatch,
                                excess_mass_kg=plant.excess_mass_kg / mismatch)
    bounds = SteeringBounds(300.0, 1e-8, 1e-3)
    steer = Steering(model, bounds)
    first = steer.for_course(math.radians(20))
    ctl = HeadingController(steer, 0.1)
    ctl.set_course_goal(math.radians(200))
    tau = plant_time_constant(plant, bounds, 'course', math.radians(200))
    sim, log = run_loop(plant, ctl, first.heading_rad, 5 * tau, first.forcing)
    t, x, y = (np.array([r[i] for r in log]) for i in range(3))
    sel = t > t[-1] - tau / 2
    course = math.atan2(np.polyfit(t[sel], y[sel], 1)[0], np.polyfit(t[sel], x[sel], 1)[0])
    assert abs(wrap_angle(course - math.radians(200))) < 1 * DEG


def test_course_reversed_with_updates_far_apart():
    """Simulated time faster than the controller (the node at 1000x and more): poses every
    2 s, but updates only every 12 s, a large part of the plant's time constant, while the
    controller is configured for 10 Hz: it steps through stable states (status 'stepping'),
    reverses the course and holds it."""
    plant = RobotParams()
    bounds = SteeringBounds(300.0, 1e-8, 1e-3)
    steer = Steering(plant, bounds)
    first = steer.for_course(math.radians(20))
    ctl = HeadingController(steer, 0.1)
    goal = math.radians(200)
    ctl.set_course_goal(goal)
    tau = plant_time_constant(plant, bounds, 'course', goal)
    assert 12.0 > 0.5 * tau
    sim = Simulator(plant, forcing=first.forcing, pose=(0.0, 0.0, first.heading_rad))
    log = []
    while sim.time_s < 20 * tau:
        ctl.add_pose(sim.time_s, *sim.pose)
        if round(sim.time_s) % 12 == 0:
            out = ctl.update(sim.time_s)
            if out.forcing is not None:
                sim.set_forcing(*out.forcing)
                stepping = out.status['stepping']
        log.append((sim.time_s, *sim.pose))
        sim.advance(2.0)
    t, x, y = (np.array([r[i] for r in log]) for i in range(3))
    sel = t > t[-1] - 2 * tau
    course = math.atan2(np.polyfit(t[sel], y[sel], 1)[0], np.polyfit(t[sel], x[sel], 1)[0])
    assert abs(wrap_angle(course - goal)) < 1 * DEG
    assert stepping


def test_goal_pose_arrives_and_stops():
    plant = RobotParams()
    steer = Steering(plant, SteeringBounds(300.0, 1e-8, 1e-3))
    ctl = HeadingController(steer, 0.1, goal_tolerance_m=5e-6)
    ctl.set_goal_pose(-40e-6, 25e-6)
    sim, log = run_loop(plant, ctl, 0.3, 400.0, steer.zero_forcing(1e-6))
    out = log[-1][4]
    assert out.status['arrived'] and out.status['mode'] == 'arrived'
    assert out.forcing[:2] == (0.0, 0.0)
    x, y, _ = sim.pose
    assert math.hypot(x + 40e-6, y - 25e-6) <= 5e-6 * 1.05


@pytest.mark.parametrize('goal_um, start_heading', [
    ((-60.0, 0.0), 0.3),        # due west: a forcing axis
    ((0.0, 50.0), 2.0),         # due north
    ((40.0, 40.0), 0.3),        # a diagonal
    ((100.0, -1.0), 2.0),       # 0.6 deg off an axis
])
def test_goal_pose_on_a_degenerate_bearing_is_reached_without_dithering(goal_um, start_heading):
    """A goal straight along a course no forcing gives (a forcing axis or diagonal) is still
    reached, about as fast as any other, with at most one half turn of the axis on the way:
    aiming straight at it would flip the axis each time the robot drifts across the line (the
    courses on either side need headings half a turn apart) and never arrive."""
    plant = RobotParams()
    steer = Steering(plant, SteeringBounds(300.0, 1e-8, 1e-3))
    ctl = HeadingController(steer, 0.5, goal_tolerance_m=5e-6)
    gx, gy = goal_um[0] * 1e-6, goal_um[1] * 1e-6
    ctl.set_goal_pose(gx, gy)
    sim, log = run_loop(plant, ctl, start_heading, 600.0, steer.zero_forcing(1e-6), dt=0.5)
    arrived = [t for t, *_, out in log if out.status['arrived']]
    assert arrived, f'not arrived in 600 s: {math.hypot(sim.pose[0] - gx, sim.pose[1] - gy)} m'
    assert arrived[0] < 300.0
    x, y, _ = sim.pose
    assert math.hypot(x - gx, y - gy) <= 5e-6 * 1.05
    phi0 = [out.status['phi0'] for *_, out in log if out.status.get('phi0') is not None]
    flips = sum(abs(wrap_angle(b - a)) > 2.0 for a, b in zip(phi0, phi0[1:]))
    assert flips <= 1
    if abs(goal_um[0]) < 1e-9 or abs(goal_um[1] / goal_um[0]) in (0.0, 1.0):
        assert any(out.status.get('tacking') for *_, out in log[:10])   # and says so


def test_controller_rejects_non_finite_goals_and_keeps_the_current_one():
    steer = Steering(RobotParams(), SteeringBounds(300.0, 1e-8, 1e-3))
    ctl = HeadingController(steer, 0.1)
    ctl.set_course_goal(0.5)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError):
            ctl.set_course_goal(bad)
        with pytest.raises(ValueError):
            ctl.set_heading_goal(bad)
        with pytest.raises(ValueError):
            ctl.set_goal_pose(bad, 0.0)
    assert (ctl.goal_kind, ctl.goal_value) == ('course', 0.5)


def test_status_before_pose_and_goal_publishes_nothing():
    ctl = HeadingController(Steering(RobotParams(), SteeringBounds(300.0)), 0.1)
    assert ctl.update(0.0).forcing is None
    ctl.set_heading_goal(0.3)
    out = ctl.update(0.1)
    assert out.forcing is None and out.status['reason'] == 'no pose received yet'


def _course_from_rest(gap_s: float, started: bool, period_s: float = 0.4):
    """A course goal of 20 deg given to a robot at rest; its first command takes effect
    ``gap_s`` later (the robot still at rest meanwhile, poses coming in), then every command
    holds one control period. Returns the headings at the updates after the first command."""
    plant = RobotParams()
    ctl = HeadingController(Steering(plant, SteeringBounds(300.0, 1e-8, 1e-3)), period_s,
                            travel_side=1)
    sim = Simulator(plant, 'averaged', forcing=(0.0, 0.0, 1e-5), pose=(0.0, 0.0, 0.0))
    t = 0.0

    def advance(dt):
        nonlocal t
        sim.advance(dt)
        t += dt
        ctl.add_pose(t, *sim.pose)

    for _ in range(10):
        advance(0.2)
    ctl.set_course_goal(math.radians(20.0))
    out = ctl.update(t)
    for _ in range(int(round(gap_s / 0.2))):
        advance(0.2)
    if started:
        ctl.command_started(t)
    headings = []
    for _ in range(int(60.0 / period_s)):
        sim.set_forcing(*out.forcing)
        advance(period_s / 2)
        advance(period_s / 2)
        out = ctl.update(t)
        headings.append(sim.pose[2])
    return np.array(headings)


def test_a_command_that_took_effect_late_counts_its_period_from_its_start():
    """A simulation faster than the wall clock may start the first command seconds of
    simulated time after the update that made it. Told when it took effect, the controller
    steers as if it had been at once (the poses at rest in its windows aside); left to count
    the interval from the update, it measures a long control period and steers otherwise."""
    ref = _course_from_rest(0.0, True)
    late = _course_from_rest(40.0, True)
    unaware = _course_from_rest(40.0, False)
    assert np.max(np.abs(late - ref)) < 1e-9           # rad
    assert np.max(np.abs(unaware - ref)) > 0.1
