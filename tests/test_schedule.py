"""Forcing schedules in the core: bd_ros.core.world.schedule and the ticker executing them.

In-process, no ROS. Trajectories are checked against the core's simulator stepped segment by
segment on its own (no ticker, no tick grid), so a switch made inside a tick must land at its
time exactly for them to agree.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from bd_ros.config import DYNAMICS_PARAMS, validate_values
from bd_ros.core.world.schedule import ForcingSchedule, ScheduleError
from bd_ros.core.world.build import make_simulator
from bd_ros.core.world.limits import InputError
from bd_ros.core.world.ticker import DynamicsTicker

pytestmark = pytest.mark.timeout(60)

_NS = 1_000_000_000
#: A fast robot (10x the default excess mass) so that the segments move it visibly.
FAST = {'excess_mass_kg': 8e-11, 'initial_heading_rad': 0.4}
SEGMENTS = [(2.3, (100.0, 40.0, 9.5e-6)), (1.7, (-80.0, 60.0, 2e-5)),
            (3.05, (120.0, -30.0, 5e-6))]
T0 = 1_000 * _NS


def ticker(**params) -> DynamicsTicker:
    return DynamicsTicker(validate_values(DYNAMICS_PARAMS, dict(FAST, **params)))


def schedule(segments=SEGMENTS, start_ns=0) -> ForcingSchedule:
    return ForcingSchedule.from_segments(segments, start_ns)


def reference(values_ticker: DynamicsTicker, segments, tail_s: float, end_forcing):
    """The robot stepped segment by segment by the core's simulator alone."""
    sim = make_simulator(values_ticker.values)
    for duration, forcing in segments:
        sim.set_forcing(*forcing)
        sim.advance(duration)
    sim.set_forcing(*end_forcing)
    sim.advance(tail_s)
    return np.array(sim.pose)


def run(t: DynamicsTicker, rate_hz: float, until_s: float, sched=None, jitter_seed=None):
    """Tick from T0 to T0 + until_s at rate_hz (jittered if a seed is given), the schedule
    handed over at the first tick."""
    rng = np.random.default_rng(jitter_seed)
    t.tick(T0)
    if sched is not None:
        assert t.command_schedule(sched, T0) == ''
    now, end = T0, T0 + int(until_s * _NS)
    while now < end:
        step = _NS / rate_hz
        if jitter_seed is not None:
            step *= 1 + 0.5 * (rng.random() - 0.5)
        now = min(end, now + int(step))
        t.tick(now)
    return np.array(t.sim.pose)


@pytest.mark.parametrize('rate_hz, jitter', [(50.0, None), (0.7, None), (13.0, 4)])
def test_switches_land_at_their_times_at_any_tick_rate(rate_hz, jitter):
    """Three segments (switches at 2.3 and 4.0 s, inside ticks at every rate) then the end at
    7.05 s: the same pose, to 1e-12 m, as the simulator stepped segment by segment."""
    t = ticker()
    pose = run(t, rate_hz, 9.0, schedule(), jitter)
    ref = reference(t, SEGMENTS, 9.0 - 7.05, (0.0, 0.0, SEGMENTS[-1][1][2]))
    moved = np.hypot(*(ref[:2] - np.array([0.0, 0.0])))
    assert moved > 5e-6            # the segments moved it several um
    np.testing.assert_allclose(pose[:2], ref[:2], rtol=0, atol=1e-12)
    assert abs(math.remainder(pose[2] - ref[2], 2 * math.pi)) < 1e-9


def test_forcing_applied_records_every_switch_at_its_time():
    t = ticker()
    run(t, 1.0, 9.0, schedule())
    applied = [(a.t_ns - T0, a.forcing, a.cause) for a in t.take_applied()]
    assert applied[0][2] == 'start'
    assert applied[1:] == [
        (0, SEGMENTS[0][1], 'schedule'), (int(2.3 * _NS), SEGMENTS[1][1], 'schedule'),
        (int(4.0 * _NS), SEGMENTS[2][1], 'schedule'),
        (int(7.05 * _NS), (0.0, 0.0, SEGMENTS[2][1][2]), 'schedule_end')]


def test_hold_keeps_the_last_forcing_after_the_end():
    t = ticker(schedule_end='hold')
    pose = run(t, 10.0, 9.0, schedule())
    ref = reference(t, SEGMENTS, 9.0 - 7.05, SEGMENTS[-1][1])
    np.testing.assert_allclose(pose[:2], ref[:2], rtol=0, atol=1e-12)
    assert t.sim.forcing_command == SEGMENTS[-1][1]


def test_a_new_schedule_replaces_the_rest_of_the_old_from_its_start():
    """The second schedule starts 3 s in (inside the first's second segment); the first's
    third segment and end never happen."""
    t = ticker()
    t.tick(T0)
    t.command_schedule(schedule(), T0)
    t.tick(T0 + 1 * _NS)
    second = [(2.0, (50.0, 50.5, 1e-5))]
    assert t.command_schedule(schedule(second, start_ns=T0 + 3 * _NS), T0 + 1 * _NS) == ''
    for k in range(9, 81):
        t.tick(T0 + k * _NS // 8)
    segs = [SEGMENTS[0], (0.7, SEGMENTS[1][1]), second[0]]
    ref = reference(t, segs, 10.0 - 5.0, (0.0, 0.0, 1e-5))
    np.testing.assert_allclose(np.array(t.sim.pose)[:2], ref[:2], rtol=0, atol=1e-12)
    causes = [(a.t_ns - T0, a.cause) for a in t.take_applied()]
    assert causes[-2:] == [(3 * _NS, 'schedule'), (5 * _NS, 'schedule_end')]


def test_a_start_in_the_past_is_applied_from_now_with_a_warning():
    t = ticker()
    t.tick(T0)
    now = T0 + int(3.0 * _NS)        # 3 s after the schedule's start: inside segment two
    t.tick(now)
    warning = t.command_schedule(schedule(start_ns=T0), now)
    assert 'before it arrived' in warning and '1 of its 3 segment(s) skipped' in warning
    t.tick(now + 10 * _NS)
    segs = [(1.0, SEGMENTS[1][1]), SEGMENTS[2]]      # segment two's last second, then three
    ref_t = ticker()
    ref = reference(ref_t, [(3.0, (0.0, 0.0, 9.5e-6))] + segs, 10.0 - 4.05,
                    (0.0, 0.0, SEGMENTS[2][1][2]))
    np.testing.assert_allclose(np.array(t.sim.pose)[:2], ref[:2], rtol=0, atol=1e-12)


@pytest.mark.parametrize('names, points, why', [
    (['a', 'b', 'spring'], [(0, [1, 2, 1e-5]), (_NS, [1, 2, 1e-5])], "unknown joint name"),
    (['a', 'b'], [(0, [1, 2]), (_NS, [1, 2])], 'exactly the joints'),
    (['a', 'b', 'stiffness'], [(0, [1, 2, 1e-5]), (0, [1, 2, 1e-5])], 'does not increase'),
    (['a', 'b', 'stiffness'], [(2 * _NS, [1, 2, 1e-5]), (_NS, [1, 2, 1e-5])],
     'does not increase'),
    (['a', 'b', 'stiffness'], [(-_NS, [1, 2, 1e-5])], 'negative'),
    (['a', 'b', 'stiffness'], [(0, [math.nan, 2, 1e-5])], 'finite'),
    (['a', 'b', 'stiffness'], [(0, [1, 2])], '2 positions for 3 joint names'),
    (['a', 'b', 'stiffness'], [], 'at least one point'),
    (['a', 'b', 'stiffness'], [(0, [900.0, 2, 1e-5]), (_NS, [1, 2, 1e-5])],
     'point 0: forcing a = 900 m/s^2 exceeds max_amplitude_m_s2'),
    (['a', 'b', 'stiffness'], [(0, [1, 2, 1e-5]), (_NS, [1, 2, -1e-5])],
     'point 1: stiffness = -1e-05 N/m is negative'),
])
def test_bad_schedules_are_rejected_with_the_reason_and_change_nothing(names, points, why):
    t = ticker(forcing_a_m_s2=10.0, forcing_b_m_s2=5.0)
    t.tick(T0)
    t.command_schedule(schedule(), T0)
    t.tick(T0 + _NS)
    before = (t.sim.pose, t.sim.forcing_command, t.schedule_end_ns, list(t._events))
    with pytest.raises(InputError, match=re.escape(why)):
        t.command_schedule(t.schedule_from_points(0, names, points), T0 + _NS)
    assert (t.sim.pose, t.sim.forcing_command, t.schedule_end_ns, list(t._events)) == before


def test_joint_order_is_free_and_a_rod_robot_names_its_amplitude():
    t = ticker()
    s = t.schedule_from_points(0, ['stiffness', 'a', 'b'], [(0, [1e-5, 3.0, 4.0]),
                                                            (_NS, [1e-5, 3.0, 4.0])])
    assert s.forcings[0] == (3.0, 4.0, 1e-5)
    rod = ticker(robot_type='rod')
    with pytest.raises(InputError, match='rod_amplitude'):
        rod.schedule_from_points(0, ['a', 'b', 'stiffness'], [(0, [1.0, 2.0, 1e-5])])
    rod.schedule_from_points(0, ['a', 'b', 'rod_amplitude'], [(0, [1.0, 2.0, 5e-5])])


def test_the_watchdog_waits_while_a_schedule_runs_and_counts_from_its_end():
    """forcing_timeout_s 1 s, segments of 2.3, 1.7 and 3.05 s: no zeroing inside the schedule;
    held after its end, the forcing is zeroed 1 s later."""
    t = ticker(forcing_timeout_s=1.0, schedule_end='hold')
    run(t, 20.0, 12.0, schedule())
    causes = [(a.t_ns - T0, a.cause) for a in t.take_applied()]
    assert [c for c in causes if c[1] == 'timeout'] == [(int(8.05 * _NS), 'timeout')]
    assert t.sim.forcing_command[:2] == (0.0, 0.0)


def test_a_single_command_ends_the_schedule_and_lockstep():
    t = ticker(lockstep=True, publish_clock=True)
    t.tick(T0)
    t.command_schedule(schedule(), T0)
    assert t.lockstep_limit_ns == T0 + int(7.05 * _NS)
    t.command_forcing((10.0, 5.0, 1e-5), T0 + _NS)
    assert t.lockstep_limit_ns is None and not t.schedule_running
    t.tick(T0 + 20 * _NS)
    assert t.sim.forcing_command == (10.0, 5.0, 1e-5)


def test_lockstep_limit_is_the_latest_end_and_waiting_is_reported():
    t = ticker(lockstep=True, publish_clock=True)
    assert t.lockstep_limit_ns is None          # no time origin yet
    t.tick(T0)
    # Before the first schedule time stays at the origin, whenever a controller sends it.
    assert t.lockstep_limit_ns == T0 and t.lockstep_waiting and t.holding_start
    t.command_schedule(schedule(), T0)
    assert not t.holding_start
    end = T0 + int(7.05 * _NS)
    t.tick(end)
    assert t.lockstep_waiting and t.take_ran_out() == [end]
    t.command_schedule(schedule([(1.0, (10.0, 20.0, 1e-5))]), end)
    assert t.lockstep_limit_ns == end + _NS and not t.lockstep_waiting
    t.release_lockstep(end)
    assert t.lockstep_limit_ns is None
    t.tick(end + 2 * _NS)
    assert t.sim.forcing_command[:2] == (0.0, 0.0)
    assert t.take_applied()[-1].cause == 'lockstep_timeout'


def test_from_segments_checks_its_input():
    with pytest.raises(ScheduleError, match='at least one segment'):
        ForcingSchedule.from_segments([(0.0, (1.0, 2.0, 3.0))])
    with pytest.raises(ScheduleError, match='negative'):
        ForcingSchedule.from_segments([(-1.0, (1.0, 2.0, 3.0))])
    s = ForcingSchedule.from_segments([(1.5, (1.0, 2.0, 3.0)), (0.5, (4.0, 5.0, 6.0))])
    assert s.offsets_ns == (0, 1_500_000_000, 2_000_000_000)
    assert s.segments() == [(1_500_000_000, (1.0, 2.0, 3.0)), (500_000_000, (4.0, 5.0, 6.0))]


def test_in_lockstep_where_the_ticks_fall_changes_nothing_to_the_last_bit():
    """Ticks whose times follow the wall clock (jittered, two different sequences, and a
    single tick at each switch): in lockstep the state at the schedule's end is the same bit
    for bit. Without lockstep each tick's integration step is its own, and the states differ
    in their last digits (the planner downstream would turn that into different plans)."""
    def end_pose(lockstep, seed):
        t = ticker(lockstep=lockstep, publish_clock=True)
        return run(t, 13.0, 7.05, schedule(), jitter_seed=seed)

    a, b = end_pose(True, 1), end_pose(True, 2)
    assert np.array_equal(a, b)
    c, d = end_pose(False, 1), end_pose(False, 2)
    assert not np.array_equal(c, d)
    np.testing.assert_allclose(c[:2], a[:2], rtol=0, atol=1e-12)     # rounding level
    # One tick per switch (what bd-sim --schedule does) is the same grid.
    t = ticker(lockstep=True, publish_clock=True)
    t.tick(T0)
    t.command_schedule(schedule(), T0)
    for off in (2.3, 4.0, 7.05):
        t.tick(T0 + int(round(off * _NS)))
    assert np.array_equal(np.array(t.sim.pose), a)


@pytest.mark.parametrize('idle_s', [0.0, 1.0, 123.456789, 2_345.678901])
def test_in_lockstep_the_time_a_schedule_starts_at_changes_nothing_to_the_last_bit(idle_s):
    """A controller's first schedule arrives whenever its plan is ready: the robot has sat at
    rest (zero forcing) for a simulated time that depends on the machine's load. The schedule
    then runs from a different absolute simulated time, and its state at the end must be the
    same bit for bit as from a start at the first tick."""
    def end_pose(idle):
        t = ticker(lockstep=True, publish_clock=True)       # zero forcing until the schedule
        t.tick(T0)
        start = T0 + int(round(idle * _NS))
        t.tick(start)       # idle: the state at rest, the simulated time going on
        t.command_schedule(schedule(), start)
        t.tick(start + int(round(7.05 * _NS)))
        return np.array(t.sim.pose)

    assert np.array_equal(end_pose(idle_s), end_pose(0.0))


def test_a_controllers_hold_stops_time_at_its_end_and_moves_no_robot():
    """A controller's hold (zero a and b for a millisecond, sent before it plans): in
    lockstep the state stops exactly at its end, with the robot where it was to the last bit
    (the averaged rates vanish without forcing), and the next schedule runs from there as
    it would have without the hold."""
    from bd_ros.nodes.schedule_client import HOLD_S, hold_schedule

    def run(hold: bool):
        t = ticker(lockstep=True, publish_clock=True, forcing_a_m_s2=300.0,
                   forcing_b_m_s2=40.0)
        t.tick(T0)
        t.tick(T0 + 5 * _NS)            # the initial forcing moves the robot meanwhile
        moved = np.array(t.sim.pose)
        start = T0 + 5 * _NS
        if hold:
            t.command_schedule(hold_schedule(1e-5), start)
            start += int(round(HOLD_S * _NS))
            # The dynamics node's clock may go no further than the limit: the hold's end.
            assert t.lockstep_limit_ns == start
            t.tick(start)
            assert t.lockstep_waiting
            assert np.array_equal(np.array(t.sim.pose), moved)
        t.command_schedule(schedule(), start)
        t.tick(start + int(round(7.05 * _NS)))
        return moved, np.array(t.sim.pose)

    moved, with_hold = run(True)
    _, without = run(False)
    assert not np.array_equal(moved, ticker().sim.pose)     # the initial forcing did move it
    assert np.array_equal(with_hold, without)


def test_in_lockstep_time_stays_at_the_start_until_a_schedule_a_command_or_the_time_out():
    """A controller that starts late changes nothing: before the first schedule the lockstep
    limit is the time origin. A single command lets time go on (commands are never waited
    for); so does the time-out, with the forcing in force kept (not zeroed, as a time-out
    after a schedule does)."""
    t = ticker(lockstep=True, publish_clock=True, forcing_a_m_s2=100.0, forcing_b_m_s2=40.0)
    t.tick(T0)
    assert t.lockstep_limit_ns == T0
    t.release_lockstep(T0)
    assert t.lockstep_limit_ns is None and not t.holding_start
    t.tick(T0 + 5 * _NS)
    assert t.sim.forcing_command[:2] == (100.0, 40.0)
    assert [a.cause for a in t.take_applied()] == ['start']
    c = ticker(lockstep=True, publish_clock=True)
    c.tick(T0)
    c.command_forcing((10.0, 5.0, 1e-5), T0)
    assert c.lockstep_limit_ns is None
    assert ticker(publish_clock=True).lockstep_limit_ns is None    # no lockstep: no limit
