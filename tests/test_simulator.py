"""The SI simulator behind the dynamics node (bd_ros.core.world.simulator)."""
import math

import numpy as np
import pytest

from bd_ros.core import RobotParams, integrate_averaged
from bd_ros.core.model.angles import angle_difference
from bd_ros.core.model.forcing import Forcing
from bd_ros.core.world.simulator import Simulator, mean_rates_si

ROBOT = RobotParams()


def test_averaged_ticks_follow_the_high_accuracy_solution():
    """10,000 ticks of 20 ms: position within 1e-6 of the distance travelled."""
    sim = Simulator(ROBOT, 'averaged', forcing=(200.0, 80.0, None), pose=(1e-4, -2e-4, 0.3))
    for _ in range(10000):
        sim.advance(0.02)
    p = sim.params
    tau_end = 200.0 * ROBOT.omega_rad_s
    L = ROBOT.rest_length_m
    _, ref = integrate_averaged(p, Forcing.elliptic(200.0, 80.0), (1e-4 / L, -2e-4 / L, 0.3),
                                tau_end, t_eval=[tau_end])
    x, y, h = sim.pose
    dist = math.hypot(ref[0, -1] * L - 1e-4, ref[1, -1] * L + 2e-4)
    assert dist > 10e-6
    assert math.hypot(x - ref[0, -1] * L, y - ref[1, -1] * L) < 1e-6 * dist
    assert abs(angle_difference(h, ref[2, -1])) < 1e-9
    assert sim.time_s == pytest.approx(200.0)


def test_velocity_and_body_twist_are_the_mean_rates_in_si():
    sim = Simulator(ROBOT, 'averaged', forcing=(150.0, -60.0, 2e-5), pose=(0, 0, 1.1))
    vx, vy, w = sim.velocity
    ref = mean_rates_si(ROBOT, ROBOT.dimensionless(stiffness_n_m=2e-5),
                        Forcing.elliptic(150.0, -60.0), 1.1)
    np.testing.assert_allclose((vx, vy, w), ref, rtol=1e-12)
    v_axis, v_sigma, w2 = sim.body_twist
    assert abs(v_axis) < 1e-12 * abs(v_sigma)        # drift is perpendicular to the axis
    assert v_sigma == pytest.approx(-vx * math.sin(1.1) + vy * math.cos(1.1))
    assert w2 == w


def test_prediction_in_si_units():
    sim = Simulator(ROBOT, 'averaged', forcing=(200.0, 80.0, None))
    pr = sim.prediction()
    assert pr.regime == 'straight' and len(pr.stable_states) == 2
    p = sim.params
    speed = p.eps ** 2 * abs(p.mu * p.gamma * 200.0 * 80.0) / 2 * ROBOT.velocity_scale_m_s
    for s in pr.stable_states:
        assert s.speed_m_s == pytest.approx(speed, rel=1e-10)
        assert math.sin(2 * s.heading_rad) == pytest.approx(
            -2 * 200.0 * 80.0 * p.K / (200.0 ** 2 - 80.0 ** 2), rel=1e-9)
        assert abs(math.cos(s.course_rad - s.heading_rad)) < 1e-9
    assert Simulator(ROBOT, forcing=(200.0, 190.0, None)).prediction().regime == 'rotating'
    assert Simulator(ROBOT, forcing=(0.0, 0.0, None)).prediction().regime == 'still'
    assert Simulator(ROBOT, forcing=(5000.0, 0.0, None)).prediction().validity_problems


def test_bad_commands_raise_and_change_nothing():
    sim = Simulator(ROBOT, 'averaged', forcing=(200.0, 80.0, None))
    before = (sim.forcing_command, sim.pose, sim.params)
    for bad, word in [((float('nan'), 1.0, 1e-6), 'finite'), ((1.0, float('inf'), 1e-6), 'finite'),
                      ((1.0, 1.0, -1e-6), 'stiffness'), ((1.0, 'x', 1e-6), 'finite')]:
        with pytest.raises(ValueError, match=word):
            sim.set_forcing(*bad)
        assert (sim.forcing_command, sim.pose, sim.params) == before
    with pytest.raises(ValueError, match='heading'):
        sim.set_pose(0.0, 0.0, float('nan'))
    with pytest.raises(ValueError, match='model'):
        Simulator(ROBOT, 'exact')
    rod = Simulator(RobotParams(robot_type='rod'), forcing=(1.0, 1.0, None))
    with pytest.raises(ValueError, match='rod amplitude'):
        rod.set_forcing(1.0, 1.0, 0.0)


def test_full_model_shows_the_fast_oscillation_and_the_mean_drift():
    sim = Simulator(ROBOT, 'full', forcing=(200.0, 80.0, None), pose=(0.0, 0.0, 1.7))
    period = 2 * math.pi / ROBOT.omega_rad_s
    headings = []
    for _ in range(64):
        sim.advance(period / 16)
        headings.append(sim.pose[2])
    headings = np.array(headings)
    # oscillation of the axis within each period: amplitude ~ (2 m / kappa) |g| ~ 0.05 rad
    swing = headings[-16:].max() - headings[-16:].min()
    assert 0.01 < swing < 0.2
    assert sim.length_m != ROBOT.rest_length_m          # the spring breathes
    # The mean axis is the start minus the first-order oscillation at t = 0 (phi~ of eq.
    # first-order-2): phi_mean = phi(0) + (2 m / kappa) g^tau(0).sigma, g^tau(0) = (a, 0).
    p = sim.params
    expected = 1.7 - 2 * p.m / p.kappa * 200.0 * math.sin(1.7)
    assert abs(headings[-16:].mean() - expected) < 0.05 * swing


def test_rod_robot_commands_change_the_amplitude():
    robot = RobotParams(robot_type='rod', rod_amplitude_m=75e-6)
    sim = Simulator(robot, 'averaged', forcing=(100.0, 40.0, None))
    eps0 = sim.params.eps
    sim.set_forcing(100.0, 40.0, 150e-6)
    assert sim.params.eps == pytest.approx(2 * eps0)
    assert sim.params.m == pytest.approx(robot.dimensionless().m)
