"""bd_ros.core.world.ticker: the tick's rules, as the dynamics node and the log replay run them.

In-process, no ROS: jittered tick times, commands between ticks, the watchdog, clock jumps and
the full model's step cap, checked against the core's own integrators on the same equations.
"""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from bd_ros.config import DYNAMICS_PARAMS, robot_from_values, validate_values
from bd_ros.core.model.averaged import integrate_averaged
from bd_ros.core.world.simulator import Simulator
from bd_ros.core.world.limits import InputError
from bd_ros.core.world.ticker import DynamicsTicker

#: A fast robot: 10x the default excess mass (a few um/s at (100, 40) m/s^2).
FAST = {'excess_mass_kg': 8e-11}
FORCING = (100.0, 40.0, 9.5e-6)


def core_values(**params) -> dict:
    return validate_values(DYNAMICS_PARAMS, params)


def core_sim(values: dict, forcing) -> Simulator:
    return Simulator(robot_from_values(values), 'averaged', forcing=forcing)


# --------------------------------------------------------------------------- accuracy

def test_ten_thousand_ticks_match_the_cores_high_accuracy_solution():
    """The node's tick logic over 10,000 jittered ticks, with a forcing command arriving
    between two ticks half-way, against DOP853 on the averaged equations (rtol 1e-11)."""
    values = core_values(**dict(FAST, forcing_a_m_s2=100.0, forcing_b_m_s2=40.0,
                                update_rate_hz=50.0, initial_heading_rad=0.4))
    ticker = DynamicsTicker(values)
    rng = random.Random(3)
    t0 = now = 1_797_000_000 * 10**9
    ticker.tick(now)
    second = (30.0, -90.0, 4e-5)
    t_cmd = None
    for i in range(10_000):
        now += int(20e6 * (1 + 0.5 * (rng.random() - 0.5)))
        if i == 5000:
            t_cmd = now - 7_345_678      # arrived 7.3 ms before this tick
            ticker.command_forcing(second, t_cmd)
        ticker.tick(now)
    sim1, sim2 = core_sim(values, FORCING[:2] + (9.5e-6,)), core_sim(values, second)
    L, om = sim1.robot.rest_length_m, sim1.robot.omega_rad_s
    T1, T2 = (t_cmd - t0) * 1e-9 * om, (now - t_cmd) * 1e-9 * om
    ta, ya = integrate_averaged(sim1.params, sim1.forcing, (0.0, 0.0, 0.4), T1,
                                t_eval=np.linspace(0, T1, 5001))
    tb, yb = integrate_averaged(sim2.params, sim2.forcing, ya[:, -1], T2,
                                t_eval=np.linspace(0, T2, 5001))
    path = np.hstack([ya, yb]) * np.array([[L], [L], [1.0]])
    travelled = np.sum(np.hypot(np.diff(path[0]), np.diff(path[1])))
    x, y, h = ticker.sim.pose
    err = math.hypot(x - path[0, -1], y - path[1, -1])
    assert travelled > 1e-4
    assert err < 1e-6 * travelled, err / travelled
    assert abs(math.remainder(h - path[2, -1], 2 * math.pi)) < 1e-8
    assert ticker.sim_time_s == pytest.approx((now - t0) * 1e-9, abs=1e-9)


def _ticker(**params) -> DynamicsTicker:
    return DynamicsTicker(core_values(**dict(FAST, forcing_a_m_s2=100.0, forcing_b_m_s2=40.0,
                                             **params)))


def test_a_command_between_ticks_acts_from_its_arrival():
    """Ticks at 0, 20, 40 ms with a command arriving at 13 ms give the state of ticks at 0,
    13, 40 ms with the command at 13 ms: where a command falls between ticks does not
    matter."""
    ms = 1_000_000
    t0 = 10**12
    a, b = _ticker(), _ticker()
    a.tick(t0)
    b.tick(t0)
    a.command_forcing((30.0, -90.0, 4e-5), t0 + 13 * ms)
    a.tick(t0 + 20 * ms)
    a.tick(t0 + 40 * ms)
    b.tick(t0 + 13 * ms)
    b.command_forcing((30.0, -90.0, 4e-5), t0 + 13 * ms)
    b.tick(t0 + 13 * ms)
    b.tick(t0 + 40 * ms)
    assert a.sim.forcing_command == b.sim.forcing_command == (30.0, -90.0, 4e-5)
    assert a.sim.pose == pytest.approx(b.sim.pose, rel=1e-12, abs=1e-18)


def test_watchdog_zeroes_the_forcing_exactly_at_the_timeout():
    ms = 1_000_000
    t0 = 10**12
    w = _ticker(forcing_timeout_s=0.5)
    ref = _ticker()
    w.tick(t0)
    ref.tick(t0)
    w.command_forcing((100.0, 40.0, 9.5e-6), t0 + 100 * ms)
    for k in range(1, 6):
        w.tick(t0 + k * 200 * ms)
    assert w.timed_out and w.sim.forcing_command[:2] == (0.0, 0.0)
    ref.tick(t0 + 600 * ms)         # where the command ran out (100 ms + 500 ms)
    assert w.sim.pose == pytest.approx(ref.sim.pose, rel=1e-12, abs=1e-18)
    assert w.prediction().regime == 'still'
    w.command_forcing((100.0, 40.0, 9.5e-6), t0 + 1100 * ms)   # a new command: moving again
    w.tick(t0 + 1200 * ms)
    assert not w.timed_out and w.sim.body_twist[2] != 0.0


def test_a_clock_jumping_back_restarts_the_origin_without_integrating():
    t = _ticker()
    t.tick(10**12)
    t.tick(10**12 + 10**8)
    pose, time_s = t.sim.pose, t.sim_time_s
    assert t.tick(5 * 10**11)           # e.g. a replay looping
    assert t.sim.pose == pose and t.sim_time_s == time_s
    t.tick(5 * 10**11 + 10**8)
    assert t.sim_time_s == pytest.approx(time_s + 0.1)
    assert not t.tick(0)                # no clock yet: nothing


def test_the_ticker_records_each_forcing_when_it_takes_effect():
    """What forcing_applied publishes: the forcing in force at the first tick, a command at
    its arrival, the watchdog's zeroing at its expiry, a reset at its request; a clock that
    goes back starts again with the forcing in force."""
    ms = 1_000_000
    t0 = 10**12
    t = _ticker(forcing_timeout_s=0.5)
    t.tick(t0)
    t.command_forcing((30.0, -90.0, 4e-5), t0 + 13 * ms)
    t.tick(t0 + 20 * ms)
    t.tick(t0 + 600 * ms)
    t.request_reset(t0 + 650 * ms)
    t.tick(t0 + 700 * ms)
    t.tick(t0 - 10**9)
    initial = (100.0, 40.0, 9.5e-6)
    assert [(a.t_ns - t0, a.forcing, a.cause) for a in t.take_applied()] == [
        (0, initial, 'start'), (13 * ms, (30.0, -90.0, 4e-5), 'command'),
        (513 * ms, (0.0, 0.0, 4e-5), 'timeout'), (650 * ms, initial, 'reset'),
        (-10**9, initial, 'start')]
    assert t.take_applied() == []


def test_rejected_commands_change_nothing_in_the_ticker():
    t = _ticker(max_amplitude_m_s2=200.0)
    t.tick(10**12)
    before = (t.sim.forcing_command, t.sim.pose)
    for bad in [(300.0, 0.0, 1e-6), (0.0, 0.0, -1e-6), (0.0, 0.0, 2e-3)]:
        with pytest.raises(InputError):
            t.command_forcing(bad, 10**12 + 1)
    with pytest.raises(InputError):
        t.command_pose((math.nan, 0.0, 0.0), 10**12 + 1)
    t.tick(10**12 + 10**6)
    assert t.sim.forcing_command == before[0]


def test_full_model_lags_instead_of_stalling():
    """A full-model tick integrates at most four tick periods: a clock far ahead makes the
    state lag (reported), and the stamps (state time) stay truthful."""
    t = _ticker(model='full', update_rate_hz=100.0)
    t.tick(10**12)
    t.tick(10**12 + 10**9)              # one second later: only 40 ms integrated
    assert t.state_ns == 10**12 + 40_000_000
    assert t.lag_s == pytest.approx(0.96)
    assert t.sim.time_s == pytest.approx(0.04)


# --------------------------------------------------------------------------- a fluid cell

def cell_values(**robots) -> dict:
    """A parameter set of a cell: ``robots`` maps each name to its nested parameters."""
    values = core_values(**dict(FAST, robots=list(robots)))
    for name, fields in robots.items():
        values.update({f'{name}.{k}': v for k, v in fields.items()})
    return values


def test_a_cell_applies_commands_between_ticks_to_every_robot_and_resets_them_all():
    """The tick's rules for a cell: a command between two ticks acts from its arrival on every
    robot (each as the single-robot simulator moves it), a placement moves one robot, a reset
    returns every robot to its start with the initial forcing; the third value is the
    stiffness, spring i getting its scale times it."""
    values = cell_values(p={'stiffness_scale': 0.5, 'initial_heading_rad': 0.3},
                         q={'robot_type': 'rod', 'rod_amplitude_m': 6e-5,
                            'initial_x_m': 5e-3})
    ticker = DynamicsTicker(values)
    assert ticker.is_cell and ticker.sim.names == ('p', 'q')
    ticker.tick(10**9)
    ticker.command_forcing(FORCING, 10**9 + 7_000_000)             # between two ticks
    for k in range(1, 101):
        ticker.tick(10**9 + k * 20_000_000)
    builds = [robot_from_values(dict(values, robot_type='spring')),
              robot_from_values(dict(values, robot_type='rod', rod_amplitude_m=6e-5))]
    sims = [Simulator(builds[0], forcing=(0.0, 0.0, 0.5 * FORCING[2]), pose=(0, 0, 0.3)),
            Simulator(builds[1], forcing=(0.0, 0.0, 6e-5), pose=(5e-3, 0, 0))]
    sims[0].advance(0.007)
    sims[1].advance(0.007)
    sims[0].set_forcing(FORCING[0], FORCING[1], 0.5 * FORCING[2])
    sims[1].set_forcing(FORCING[0], FORCING[1], 6e-5)
    for s in sims:
        s.advance(0.013)
        for _ in range(99):
            s.advance(0.02)
    for i, s in enumerate(sims):
        np.testing.assert_allclose(ticker.sim.poses[i, :2], s.pose[:2], rtol=1e-12, atol=0)
    ticker.command_pose((1e-3, 2e-3, 0.5), 10**9 + 101 * 20_000_000, robot=1)
    ticker.tick(10**9 + 101 * 20_000_000)
    assert tuple(ticker.sim.poses[1]) == pytest.approx((1e-3, 2e-3, 0.5))
    with pytest.raises(InputError, match='no robot'):
        ticker.command_pose((0.0, 0.0, 0.0), 10**9, robot=2)
    with pytest.raises(InputError, match='no robot'):
        ticker.command_pose((0.0, 0.0, 0.0), 10**9)
    with pytest.raises(InputError, match='stiffness'):
        ticker.command_forcing((1.0, 2.0, 5e-3), 10**9)      # above max_stiffness_n_m
    ticker.request_reset(10**9 + 102 * 20_000_000)
    ticker.tick(10**9 + 102 * 20_000_000)
    np.testing.assert_array_equal(ticker.sim.poses, [[0, 0, 0.3], [5e-3, 0, 0]])
    assert ticker.sim.forcing_command == (0.0, 0.0, values['stiffness_n_m'])
    cell = ticker.cell_diagnostic_values()
    assert cell['robots'] == 2 and cell['robots_still'] == 2 and cell['close_pairs'] == 0
    assert [v['robot'] for v in ticker.robot_diagnostic_values()] == ['p', 'q']


def test_a_cell_parameter_change_rebuilds_it_keeping_the_poses():
    values = cell_values(p={}, q={'initial_x_m': 5e-3})
    ticker = DynamicsTicker(dict(values, forcing_a_m_s2=100.0, forcing_b_m_s2=40.0))
    ticker.tick(10**9)
    ticker.tick(3 * 10**9)
    before = ticker.sim.poses
    ticker.apply_values(dict(ticker.values, **{'q.radius1_m': 20e-6}), {'q.radius1_m'})
    np.testing.assert_allclose(ticker.sim.poses, before, rtol=1e-15)
    assert ticker.sim.robots[1].build.radius1_m == 20e-6


@pytest.mark.parametrize('robots', [False, True], ids=['robot', 'cell'])
def test_a_robot_parameter_change_keeps_the_noise_going(robots):
    """Pure diffusion (no forcing) with a change of the excess mass half-way: the mass sets
    only the drift, so the trajectory is the one without the change (the noise is a function
    of simulated time; a rebuilt robot must not draw its first noise cells again)."""
    noise = dict(temperature_k=293.0, noise_seed=3, noise_step_s=0.05)
    if robots:
        base = cell_values(p={}, q={'initial_x_m': 5e-3})
        change = {'q.excess_mass_kg': 4e-11}
    else:
        base = core_values(**FAST)
        change = {'excess_mass_kg': 4e-11}
    runs = []
    for changed in (False, True):
        ticker = DynamicsTicker(dict(base, **noise))
        start = np.array(ticker.sim.poses if robots else [ticker.sim.pose])
        for k in range(1, 201):
            if changed and k == 101:
                ticker.apply_values(dict(ticker.values, **change), set(change))
            ticker.tick(k * 10**8)
        runs.append(np.array(ticker.sim.poses if robots else [ticker.sim.pose]))
    moved = np.hypot(*(runs[0][:, :2] - start[:, :2]).T)
    assert np.all(moved > 1e-8)                 # it diffused (about 0.5 um in 20 s)
    np.testing.assert_allclose(runs[1], runs[0], rtol=0, atol=1e-18)
