"""The steering inversion (bd_ros.core.control.steering).

The inversion is checked against the core's general computation of the straight-line states
(:class:`~bd_ros.core.model.averaged.MeanRates` on the forcing's harmonics), never against its own
closed forms: for goals sampled around the circle and random robots and bounds, the chosen
forcing must have a *stable* state with the wanted heading or course, the reported time
constant and speed, and stay inside the bounds.
"""
from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from bd_ros.core.model.angles import wrap_angle
from bd_ros.core.model.averaged import MeanRates
from bd_ros.core.model.forcing import Forcing
from bd_ros.core.model.params import RobotParams
from bd_ros.core.control.steering import Steering, SteeringBounds

DEG = math.pi / 180
PROPERTY = settings(max_examples=250, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------- strategies

@st.composite
def robots(draw, robot_type='spring'):
    r1 = draw(st.floats(5e-6, 60e-6))
    r2 = draw(st.floats(5e-6, 60e-6))
    if abs(r1 - r2) < 1e-7:          # mu = 0: no propulsion (tested separately)
        r2 = r1 * 0.6
    L = (r1 + r2) * draw(st.floats(4.0, 80.0))
    kw = dict(robot_type=robot_type, radius1_m=r1, radius2_m=r2, rest_length_m=L,
              viscosity_pa_s=draw(st.floats(3e-4, 5e-3)),
              omega_rad_s=2 * math.pi * draw(st.floats(5.0, 100.0)),
              excess_mass_kg=draw(st.floats(1e-12, 4e-11)))
    if robot_type == 'rod':
        gap = L - r1 - r2
        kw['rod_amplitude_m'] = gap * draw(st.floats(0.01, 0.2))
    return RobotParams(**kw)


@st.composite
def bounds(draw, robot, speed_mode='fastest'):
    """Bounds whose stiffness range lies within K = 1e-3 .. 1e4 of ``robot``: towards K -> 0 the
    reference computation (MeanRates) loses digits to cancellation in ``U + gamma G``
    (relative error ~ 1e-16 |ab| / (K |d|))."""
    scale = robot.stiffness_scale_n_m * robot.dimensionless().kappa / 2   # stiffness of K = 1
    lo = scale * 10 ** draw(st.floats(-3.0, 2.0))
    hi = min(lo * 10 ** draw(st.floats(0.0, 4.0)), scale * 1e4)
    return SteeringBounds(max_amplitude_m_s2=draw(st.floats(5.0, 600.0)),
                          min_stiffness_n_m=lo, max_stiffness_n_m=hi, speed_mode=speed_mode)


@st.composite
def robot_and_bounds(draw, speed_mode='fastest'):
    robot = draw(robots())
    return robot, draw(bounds(robot, speed_mode))


angles = st.floats(-math.pi, math.pi)


def general_stable_states(robot, forcing):
    a, b, third = forcing
    p = (robot.dimensionless(rod_amplitude_m=third) if robot.robot_type == 'rod'
         else robot.dimensionless(stiffness_n_m=third))
    return [s for s in MeanRates(p, Forcing.elliptic(a, b)).rectilinear_states() if s.stable]


def matching_state(robot, sol):
    """The general computation's stable state at the solution's heading."""
    states = general_stable_states(robot, sol.forcing)
    near = [s for s in states if abs(wrap_angle(s.heading - sol.heading_rad)) < 1e-6]
    assert near, (f'no stable state at {sol.heading_rad} for {sol.forcing}: '
                  f'{[(s.heading, s.stable) for s in states]}')
    return near[0]


def assert_within_bounds(sol, b: SteeringBounds, robot):
    a_, b_, third = sol.forcing
    assert all(math.isfinite(v) for v in sol.forcing)
    assert abs(a_) <= b.max_amplitude_m_s2 and abs(b_) <= b.max_amplitude_m_s2
    if robot.robot_type == 'spring':
        assert b.min_stiffness_n_m <= third <= b.max_stiffness_n_m
    else:
        assert third == robot.rod_amplitude_m


def assert_state_as_reported(robot, sol):
    s = matching_state(robot, sol)
    om, V = robot.omega_rad_s, robot.velocity_scale_m_s
    assert s.time_constant / om == pytest.approx(sol.time_constant_s, rel=1e-5)
    assert s.speed * V == pytest.approx(sol.speed_m_s, rel=1e-6)
    assert abs(wrap_angle(s.course - sol.course_rad)) < 1e-6
    if robot.robot_type == 'spring':
        assert math.sin(2 * s.heading) == pytest.approx(sol.Phi, abs=1e-7)
    else:
        assert math.sin(s.heading) == pytest.approx(sol.Phi, abs=1e-7)
    return s


# ---------------------------------------------------------------- the core stays ROS-free

def test_steering_imports_no_ros():
    code = ('import sys, bd_ros.core.control.steering; '
            'sys.exit(1 if any(m.split(".")[0] in ("rclpy", "std_msgs", "geometry_msgs") '
            'for m in sys.modules) else 0)')
    assert subprocess.run([sys.executable, '-c', code]).returncode == 0


# ---------------------------------------------------------------- inversion, spring

@PROPERTY
@given(robot_and_bounds(), angles)
def test_course_inversion_gives_a_stable_state_with_that_course(rb, course):
    robot, b = rb
    steer = Steering(robot, b)
    sol = steer.for_course(course)
    assert_within_bounds(sol, b, robot)
    s = assert_state_as_reported(robot, sol)
    if sol.feasible:
        assert abs(wrap_angle(s.course - course)) < 1e-6
        assert sol.reason == ''
    else:
        # Only degenerate courses (heading on a forcing axis or diagonal) are infeasible.
        assert min(abs(wrap_angle(course - k * math.pi / 4)) for k in range(8)) < b.margin_rad
        assert abs(wrap_angle(s.course - course)) <= b.margin_rad + 1e-9
        assert sol.reason


@PROPERTY
@given(robot_and_bounds(), angles)
def test_heading_inversion_gives_a_stable_state_at_that_heading(rb, heading):
    robot, b = rb
    sol = Steering(robot, b).for_heading(heading)
    assert_within_bounds(sol, b, robot)
    s = assert_state_as_reported(robot, sol)
    if sol.feasible:
        assert abs(wrap_angle(s.heading - heading)) < 1e-9
    else:
        assert abs(wrap_angle(s.heading - heading)) <= b.margin_rad + 1e-9
    # The side of travel is fixed by the heading (sign(mu) sign(sin 4 phi0)).
    mu_sign = np.sign(robot.radius1_m - robot.radius2_m)
    assert sol.travel_side == mu_sign * np.sign(math.sin(4 * s.heading))


@pytest.mark.parametrize('side', [1, -1])
def test_travel_side_is_checked_not_silently_changed(side):
    robot = RobotParams()
    steer = Steering(robot, SteeringBounds(300.0, 1e-8, 1e-3))
    headings = np.radians(np.arange(-177.5, 180, 5.0))
    for h in headings:
        sol = steer.for_heading(h, travel_side=side)
        assert abs(wrap_angle(sol.heading_rad - h)) < 1e-12      # the heading is kept
        if sol.travel_side == side:
            assert sol.feasible
        else:
            assert not sol.feasible and 'only travel along' in sol.reason


def test_every_course_has_exactly_one_heading():
    """A course fixes the heading mod 2 pi; phi0 + pi travels the opposite way."""
    robot = RobotParams()
    steer = Steering(robot, SteeringBounds(300.0, 1e-8, 1e-3))
    for c in np.radians(np.arange(-177.5, 180.0, 7.0)):
        sol = steer.for_course(c)
        assert sol.feasible
        states = general_stable_states(robot, sol.forcing)
        assert len(states) == 2
        offsets = sorted(abs(wrap_angle(s.course - c)) for s in states)
        assert offsets[0] < 1e-6 and offsets[1] == pytest.approx(math.pi, abs=1e-6)


@pytest.mark.parametrize('degenerate_deg', [0, 45, 90, 135, 180, -45, -90, -135])
def test_degenerate_courses_are_infeasible_and_nearest_is_commanded(degenerate_deg):
    robot = RobotParams()
    b = SteeringBounds(300.0, 1e-8, 1e-3, margin_rad=0.5 * DEG)
    steer = Steering(robot, b)
    c = math.radians(degenerate_deg)
    for current in np.radians([-170.0, -100.0, -10.0, 30.0, 95.0, 160.0]):
        sol = steer.for_course(c, current_heading=current)
        assert not sol.feasible and 'nearest achievable course' in sol.reason
        s = assert_state_as_reported(robot, sol)
        assert abs(wrap_angle(s.course - c)) == pytest.approx(0.5 * DEG, abs=1e-9)
        # Of the two neighbouring courses (headings pi apart), the one nearer the axis.
        other = steer.heading_for_course(wrap_angle(2 * c - s.course))
        assert abs(wrap_angle(sol.heading_rad - current)) <= \
            abs(wrap_angle(other - current)) + 1e-9


def test_fastest_maximises_speed_times_convergence_rate():
    robot = RobotParams()
    b = SteeringBounds(300.0, 1e-8, 1e-3)
    steer = Steering(robot, b)
    for h in np.radians([3.0, 12.0, 22.5, 33.0, 41.0, -70.0, 100.0]):
        sol = steer.for_heading(h)
        merit = sol.speed_m_s / sol.time_constant_s
        assert max(abs(sol.forcing[0]), abs(sol.forcing[1])) == pytest.approx(300.0)
        for f in (0.7, 0.99, 1.01, 1.4):   # other stiffnesses, same heading, at the box
            nb = dataclasses.replace(b, min_stiffness_n_m=sol.forcing[2] * f,
                                     max_stiffness_n_m=sol.forcing[2] * f)
            other = Steering(robot, nb).for_heading(h)
            assert abs(wrap_angle(other.heading_rad - h)) < 1e-12
            assert other.speed_m_s / other.time_constant_s < merit


@PROPERTY
@given(robot_and_bounds('set'), angles, st.floats(0.02, 1.0))
def test_set_speed_is_met_when_feasible(rb, course, fraction):
    robot, b = rb
    fastest = Steering(robot, dataclasses.replace(b, speed_mode='fastest')).for_course(course)
    target = fraction * fastest.speed_m_s
    sb = dataclasses.replace(b, target_speed_m_s=target)
    sol = Steering(robot, sb).for_course(course)
    assert_within_bounds(sol, sb, robot)
    assert_state_as_reported(robot, sol)
    assert sol.feasible == fastest.feasible
    assert sol.speed_m_s == pytest.approx(target, rel=1e-6)
    # The largest stiffness the box allows at that speed: any smaller one converges slower.
    for f in (0.5, 0.9):
        k = sol.forcing[2] * f
        if k < sb.min_stiffness_n_m:
            continue
        other = Steering(robot, dataclasses.replace(sb, max_stiffness_n_m=k)).for_course(course)
        if other.speed_m_s == pytest.approx(target, rel=1e-6):
            assert other.time_constant_s >= sol.time_constant_s * (1 - 1e-9)


def test_set_speed_above_fastest_is_infeasible_and_fastest_is_commanded():
    robot = RobotParams()
    b = SteeringBounds(100.0, 1e-8, 1e-3, speed_mode='set', target_speed_m_s=5e-6)
    sol = Steering(robot, b).for_course(math.radians(30))
    fastest = Steering(robot, dataclasses.replace(b, speed_mode='fastest')).for_course(
        math.radians(30))
    assert not sol.feasible and 'target_speed_m_s' in sol.reason
    assert sol.forcing == fastest.forcing
    assert abs(wrap_angle(sol.course_rad - math.radians(30))) < 1e-9


def test_unsteerable_bounds_report_and_command_zero():
    robot = RobotParams()
    for b, word in ((SteeringBounds(0.0), 'max_amplitude'),
                    (SteeringBounds(300.0, 0.0, 0.0), 'max_stiffness')):
        sol = Steering(robot, b).for_course(0.3)
        assert not sol.feasible and word in sol.reason
        assert sol.forcing[:2] == (0.0, 0.0)
    equal = dataclasses.replace(robot, radius2_m=robot.radius1_m, rest_length_m=2e-3)
    sol = Steering(equal, SteeringBounds(300.0)).for_course(0.3)
    assert not sol.feasible and 'mu = 0' in sol.reason


# ---------------------------------------------------------------- inversion, rod

@PROPERTY
@given(robots('rod'), st.floats(5.0, 600.0), angles)
def test_rod_inversion(robot, amplitude, goal):
    b = SteeringBounds(amplitude)
    steer = Steering(robot, b)
    for sol in (steer.for_course(goal), steer.for_heading(goal)):
        if sol.speed_m_s == 0.0:                  # amplitude cannot tilt it at all
            assert not sol.feasible
            continue
        assert_within_bounds(sol, b, robot)
        s = assert_state_as_reported(robot, sol)
        target = s.course if sol.goal_kind == 'course' else s.heading
        if sol.feasible:
            assert abs(wrap_angle(target - goal)) < 1e-6
        else:
            assert sol.reason


def test_rod_heading_beyond_the_amplitude_bound_is_infeasible():
    robot = RobotParams(robot_type='rod')
    gamma = robot.dimensionless().gamma
    b = SteeringBounds(100.0)                       # |sin phi0| <= gamma * 100 ~ 0.49
    sol = Steering(robot, b).for_heading(math.radians(60))
    assert not sol.feasible and 'max_amplitude_m_s2' in sol.reason
    assert abs(sol.forcing[1]) == pytest.approx(100.0)
    assert math.sin(sol.heading_rad) == pytest.approx(gamma * 100.0)
    assert_state_as_reported(robot, sol)


# ---------------------------------------------------------------- feedback primitive

def _check_rate_forcing(steer, sol, phi, frac, third_name):
    """The forcing for ``frac`` of the authority at ``phi`` is safe and gives, under the
    general model (its third component as ``third_name``), the rate it reports, turning the
    way asked."""
    robot = steer.robot
    p_rate = sol.authority_rad_s * frac
    forcing, rate = steer.rate_forcing(sol, phi, p_rate)
    assert steer.safe(forcing) == forcing
    a, b_, third = forcing
    p = robot.dimensionless(**{third_name: third})
    general = MeanRates(p, Forcing.elliptic(a, b_)).rotation_rate(phi) * robot.omega_rad_s
    assert rate == pytest.approx(general, rel=1e-9, abs=1e-9 * sol.authority_rad_s)
    if abs(p_rate) > 1e-6 * sol.authority_rad_s:
        assert rate * p_rate > 0                   # never turns the wrong way


@settings(max_examples=150, deadline=None)
@given(robot_and_bounds(), angles, angles, st.floats(-1.0, 1.0))
def test_rate_forcing_realises_the_asked_rate(rb, goal, phi, frac):
    robot, b = rb
    steer = Steering(robot, b)
    sol = steer.for_course(goal)
    _check_rate_forcing(steer, sol, phi, frac, 'stiffness_n_m')
    # At the state itself, zero rate is the feedforward forcing.
    f0, r0 = steer.rate_forcing(sol, sol.heading_rad, 0.0)
    np.testing.assert_allclose(f0, sol.forcing, rtol=1e-9, atol=1e-9 * b.max_amplitude_m_s2)


@settings(max_examples=100, deadline=None)
@given(robots('rod'), st.floats(50.0, 600.0), angles, angles, st.floats(-1.0, 1.0))
def test_rod_rate_forcing_realises_the_asked_rate(robot, amplitude, goal, phi, frac):
    steer = Steering(robot, SteeringBounds(amplitude))
    sol = steer.for_course(goal)
    assume(sol.speed_m_s != 0.0)      # an amplitude bound that cannot tilt this rod
    _check_rate_forcing(steer, sol, phi, frac, 'rod_amplitude_m')
    # Near the state, on the feedforward's (stable) branch: same forcing at zero rate.
    f0, _ = steer.rate_forcing(sol, sol.heading_rad, 0.0)
    np.testing.assert_allclose(f0, sol.forcing, rtol=1e-9, atol=1e-9 * amplitude)


def test_safe_never_returns_what_the_dynamics_node_rejects():
    robot = RobotParams()
    b = SteeringBounds(300.0, 1e-8, 1e-3)
    steer = Steering(robot, b)
    for f in [(math.nan, 1.0, 1e-6), (1e9, -1e9, 1.0), (1.0, 2.0, -1.0), (1.0, 2.0, math.inf),
              ('x', 1, 2), (math.inf, 0.0, 1e-6)]:
        a, b_, k = steer.safe(f)
        assert all(math.isfinite(v) for v in (a, b_, k))
        assert abs(a) <= 300 and abs(b_) <= 300 and 1e-8 <= k <= 1e-3


def test_bounds_are_validated():
    with pytest.raises(ValueError, match='max_amplitude_m_s2'):
        SteeringBounds(-1.0)
    with pytest.raises(ValueError, match='min_stiffness_n_m'):
        SteeringBounds(1.0, 1e-3, 1e-4)
    with pytest.raises(ValueError, match='speed_mode'):
        SteeringBounds(1.0, speed_mode='warp')
    with pytest.raises(ValueError, match='max_amplitude_m_s2'):
        SteeringBounds(math.nan)
