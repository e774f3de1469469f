"""Forcing schedules and lockstep through the dynamics node: real processes, real DDS.

The node owns ``/clock`` (``publish_clock``) and runs faster than real time; a client in the
pytest process publishes ``forcing_schedule`` (``trajectory_msgs/JointTrajectory``) and reads
``poses``, ``forcing_applied``, ``/clock`` and ``/diagnostics``. The expected trajectory is
``bd-sim --schedule`` on the same config (one process, no tick grid, no DDS).
"""
from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
import yaml

from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from bd_ros import conversions as conv
from bd_ros.core.world.schedule import ForcingSchedule
from ros_helpers import Proc, bd_sim_in_process, ros_env, wait_for
from test_dynamics_node import FAST, TIMEOUT, WAIT, Client, _exe, _ros_args, diag_of

pytestmark = pytest.mark.timeout(120)

_NS = 1_000_000_000
#: Switches at 1.2345 s and 2.0007 s: inside 20 ms ticks, never on one.
SEGMENTS = [(1.2345, (100.0, 40.0, 9.5e-6)), (0.7662, (-80.0, 60.0, 2e-5)),
            (1.1111, (120.0, -30.0, 5e-6))]
PARAMS = dict(FAST, update_rate_hz=50.0, publish_clock=True, real_time_factor=5.0,
              lockstep=True, lockstep_timeout_s=0.0, diagnostics_rate_hz=5.0,
              initial_heading_rad=0.4, marker_rate_hz=0.0, path_rate_hz=0.0)
APPLIED_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def schedule_msg(segments=SEGMENTS, start_ns=0) -> JointTrajectory:
    return conv.forcing_schedule_to_msg(ForcingSchedule.from_segments(segments, start_ns))


def write_config(tmp_path, **params) -> str:
    path = tmp_path / 'robot.yaml'
    path.write_text(yaml.safe_dump({'/**/dynamics_node': {'ros__parameters': params}}))
    return str(path)


def write_schedule(tmp_path, segments=SEGMENTS) -> str:
    s = ForcingSchedule.from_segments(segments)
    path = tmp_path / 'schedule.yaml'
    path.write_text(yaml.safe_dump({'joint_names': ['a', 'b', 'stiffness'], 'points': [
        {'time_from_start': t / _NS, 'positions': list(f)}
        for t, f in zip(s.offsets_ns, s.forcings)]}))
    return str(path)


@pytest.fixture(scope='module')
def client(domain):
    c = Client(domain, 'schedule_test_client')
    c.sub('/s/pose', PoseStamped)
    c.sub('/s/forcing_applied', Vector3Stamped, APPLIED_QOS)
    c.sub('/clock', ClockMsg, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    from diagnostic_msgs.msg import DiagnosticArray
    c.sub('/diagnostics', DiagnosticArray)
    yield c
    c.close()


def start_node(domain, client, tmp_path, **extra):
    params = dict(PARAMS, **extra)
    config = write_config(tmp_path, **{k: v for k, v in params.items()})
    proc = Proc([_exe(), '--ros-args', '-r', '__ns:=/s', '--params-file', config],
                env=ros_env(domain))
    try:
        client.wait_msgs('/s/pose', 1, time.monotonic(), timeout=TIMEOUT)
    except AssertionError:
        proc.__exit__(None, None, None)
        raise AssertionError(proc.describe()) from None
    return proc, config


def stop(proc: Proc) -> None:
    proc.send_signal(signal.SIGINT)
    assert proc.wait(10) == 0, proc.describe()


def pose_at(client: Client, stamp_ns: int, t0: float):
    (msg,) = client.wait_msgs('/s/pose', 1, t0, pred=lambda m: conv.stamp_from_msg(
        m.header.stamp) == stamp_ns, timeout=WAIT)
    return conv.pose_stamped_from_msg(msg)


def latest_clock_ns(client: Client) -> int:
    return conv.stamp_from_msg(client.latest('/clock').clock)


def test_a_schedule_gives_bd_sims_trajectory_and_bad_ones_change_nothing(
        domain, client, tmp_path):
    """Three segments in lockstep: the state is published exactly at the end, where time
    stops, and it is bd-sim's to 1e-9 m; ``forcing_applied`` holds every switch at its time.
    Ten bad schedules sent while it runs are each rejected with their reason, and change
    neither the trajectory nor what was applied."""
    proc, config = start_node(domain, client, tmp_path)
    with proc:
        t0 = time.monotonic()
        client.pub('/s/forcing_schedule', schedule_msg())
        applied = client.wait_msgs('/s/forcing_applied', 1, t0, pred=lambda m: m.vector.x == 100.0)
        start_ns = conv.stamp_from_msg(applied[0].header.stamp)
        bad = {
            'unknown joint name': (['a', 'b', 'spring'], [[1, 2, 1e-5], [1, 2, 1e-5]], [0, 1]),
            'does not increase': (['a', 'b', 'stiffness'], [[1, 2, 1e-5], [1, 2, 1e-5]], [1, 1]),
            'point 0: a must be a finite number': (['a', 'b', 'stiffness'], [[float('nan'), 2, 1e-5]], [0]),
            'exceeds max_amplitude_m_s2': (['a', 'b', 'stiffness'], [[900.0, 2, 1e-5]], [0]),
            'point 1: stiffness = -1e-05 N/m is negative': (
                ['a', 'b', 'stiffness'], [[1, 2, 1e-5], [1, 2, -1e-5]], [0, 1]),
            'at least one point': (['a', 'b', 'stiffness'], [], []),
        }
        for names, points, times in bad.values():
            msg = JointTrajectory(joint_names=names, points=[
                JointTrajectoryPoint(positions=[float(v) for v in p],
                                     time_from_start=conv.duration_to_msg(t * _NS))
                for p, t in zip(points, times)])
            client.pub('/s/forcing_schedule', msg)
        end_ns = start_ns + int(round(sum(d for d, _ in SEGMENTS) * _NS))
        pose = pose_at(client, end_ns, t0)
        try:
            wait_for(lambda: all(reason in proc.stderr for reason in bad), WAIT,
                     what=f'the rejections of {list(bad)}')
        except AssertionError:
            raise AssertionError(proc.describe()) from None
        # Time stops at the end: the clock does not pass it.
        time.sleep(0.3)
        assert latest_clock_ns(client) == end_ns
        diag = diag_of(client, '/s/dynamics_node', time.monotonic(),
                       pred=lambda kv: kv['lockstep_waiting'] == 'true')
        assert int(diag['rejected_commands']) == len(bad)
        got = [(conv.stamp_from_msg(m.header.stamp) - start_ns, (m.vector.x, m.vector.y,
                                                                m.vector.z))
               for m in client.since('/s/forcing_applied', t0)
               if conv.stamp_from_msg(m.header.stamp) >= start_ns]
        # Not the latched start (in lockstep at the same time: time waited there for this).
        got = got[next(i for i, (_, f) in enumerate(got) if f == SEGMENTS[0][1]):]
        stop(proc)
    want_t = np.cumsum([0.0] + [d for d, _ in SEGMENTS])
    assert [t for t, _ in got] == [int(round(t * _NS)) for t in want_t]
    assert [f for _, f in got] == [f for _, f in SEGMENTS] + [(0.0, 0.0, SEGMENTS[-1][1][2])]
    sim = bd_sim_in_process('--config', config, '--schedule', write_schedule(tmp_path),
                            '--json')
    assert sim.returncode == 0, sim.stderr
    final = yaml.safe_load(sim.stdout)['final']['robot']
    assert abs(pose[0] - final['x']) < 1e-9 and abs(pose[1] - final['y']) < 1e-9
    assert np.hypot(final['x'], final['y']) > 3e-6          # it did move, several um


def test_lockstep_waits_for_the_next_schedule_and_gives_up_after_its_timeout(
        domain, client, tmp_path):
    """A second schedule (stamp zero: on arrival) continues from the end of the first; with
    lockstep_timeout_s 1 s and no third, time goes on with zero forcing and the node says so.
    Single forcing commands afterwards are never waited for."""
    proc, _ = start_node(domain, client, tmp_path, lockstep_timeout_s=1.0)
    with proc:
        t0 = time.monotonic()
        client.pub('/s/forcing_schedule', schedule_msg([(0.5, (100.0, 40.0, 9.5e-6))]))
        first = client.wait_msgs('/s/forcing_applied', 1, t0,
                                 pred=lambda m: m.vector.x == 100.0)
        end1 = conv.stamp_from_msg(first[0].header.stamp) + _NS // 2
        pose_at(client, end1, t0)
        t1 = time.monotonic()
        client.pub('/s/forcing_schedule', schedule_msg([(0.25, (50.0, 20.0, 9.5e-6))]))
        (second,) = client.wait_msgs('/s/forcing_applied', 1, t1,
                                     pred=lambda m: m.vector.x == 50.0)
        assert conv.stamp_from_msg(second.header.stamp) == end1     # no time lost between
        pose_at(client, end1 + _NS // 4, t1)
        assert 'waiting for the next (lockstep)' in wait_for(
            lambda: 'waiting for the next' in proc.stderr and proc.stderr, WAIT,
            what='the log of the schedule that ran out')
        wait_for(lambda: 'going on with zero forcing' in proc.stderr, WAIT,
                 what='the lockstep time-out')
        wait_for(lambda: latest_clock_ns(client) > end1 + _NS, WAIT, what='time going on')
        diag = diag_of(client, '/s/dynamics_node', time.monotonic())
        assert float(diag['lockstep_wait_s']) >= 1.0
        assert 0.0 < float(diag['lockstep_wait_share']) < 1.0
        t2 = time.monotonic()
        client.pub('/s/forcing', conv.forcing_to_msg(10.0, 5.0, 9.5e-6))
        client.wait_msgs('/s/forcing_applied', 1, t2, pred=lambda m: m.vector.x == 10.0)
        c2 = latest_clock_ns(client)
        wait_for(lambda: latest_clock_ns(client) > c2 + 2 * _NS, WAIT,
                 what='time going on under a single command')
        stop(proc)


def test_in_lockstep_time_stays_at_the_start_until_the_first_schedule(domain, client, tmp_path):
    """Whenever the controller comes, the run starts at the same simulated time: before the
    first schedule the state at the start goes out again (for nodes that start later), all
    with one stamp; after lockstep_timeout_s time goes on with the node's own forcing (not
    zeroed, as after a schedule) and the node says so."""
    t0 = time.monotonic()
    proc, _ = start_node(domain, client, tmp_path, lockstep_timeout_s=4.0,
                         forcing_a_m_s2=100.0, forcing_b_m_s2=40.0)
    with proc:
        first = client.since('/s/pose', t0)[0]
        start_ns = conv.stamp_from_msg(first.header.stamp)
        # The same state again, stamped at the start (at the diagnostics rate, 5 Hz here).
        held = client.wait_msgs('/s/pose', 3, t0, timeout=WAIT,
                                pred=lambda m: conv.stamp_from_msg(m.header.stamp) == start_ns)
        assert all(conv.pose_stamped_from_msg(m) == conv.pose_stamped_from_msg(first)
                   for m in held)
        assert not proc.stderr.count('going on with')       # all before the time-out
        start_pose = conv.pose_stamped_from_msg(first)
        wait_for(lambda: 'going on with the forcing in force' in proc.stderr, WAIT,
                 what='the lockstep time-out at the start')
        t1 = time.monotonic()
        later = client.wait_msgs('/s/pose', 1, t1, timeout=WAIT,
                                 pred=lambda m: conv.stamp_from_msg(m.header.stamp)
                                 > start_ns + _NS)
        moved = conv.pose_stamped_from_msg(later[0])
        assert math.dist(moved[:2], start_pose[:2]) > 0.0     # under a = 100, b = 40
        stop(proc)


def test_lockstep_needs_an_owned_clock(domain, tmp_path):
    config = write_config(tmp_path, **dict(PARAMS, publish_clock=False))
    with Proc([_exe(), '--ros-args', '--params-file', config], env=ros_env(domain)) as proc:
        assert proc.wait(TIMEOUT) != 0
        assert 'lockstep needs publish_clock' in proc.stderr, proc.describe()


# --------------------------------------------------------------------------- heading controller

def _hc_exe() -> str:
    import shutil
    import sys
    from pathlib import Path
    exe = shutil.which('heading_controller_node') or str(
        Path(sys.executable).parent / 'heading_controller_node')
    assert Path(exe).exists(), 'heading_controller_node is not installed (pip install -e .)'
    return exe


def test_the_heading_controller_in_lockstep_at_1000x_holds_a_course_and_reaches_a_point(
        domain, client, tmp_path):
    """The shipped configuration without noise, the robot three times as heavy (the same
    loop, about a third of the simulated time): in lockstep at 1000x a course goal settles
    on the course within its 1 degree tolerance, measured from the poses over a 20 s window,
    and a goal point 60 um away is reached within its 5 um tolerance, where the robot stops.
    Every update is made from the pose at the end of the last one: the controller's updates
    per simulated second are its control rate."""
    import json

    from std_msgs.msg import Float64, String

    from shipped import NOISE_FREE_CONFIG
    doc = yaml.safe_load(NOISE_FREE_CONFIG.read_text())
    for section in doc.values():
        p = section['ros__parameters']
        p['excess_mass_kg'] = 2.4e-11
    dyn = doc['/**/dynamics_node']['ros__parameters']
    dyn.update(publish_clock=True, real_time_factor=1000.0, lockstep=True,
               lockstep_timeout_s=30.0, forcing_a_m_s2=0.0, forcing_b_m_s2=0.0)
    doc['/**/heading_controller_node']['ros__parameters'].update(use_sim_time=True,
                                                                 lockstep=True)
    config = tmp_path / 'robot.yaml'
    config.write_text(yaml.safe_dump(doc))
    statuses = []
    client.node.create_subscription(
        String, '/h/heading_controller_node/status',
        lambda m: statuses.append(json.loads(m.data)), 1000)
    client.sub('/h/pose', PoseStamped, 10000)
    env = ros_env(domain)
    args = ['--ros-args', '-r', '__ns:=/h', '--params-file', str(config)]
    with Proc([_exe(), *args], env=env) as dyn_proc, Proc([_hc_exe(), *args], env=env) as hc:
        try:
            wait_for(lambda: statuses and client.latest('/h/pose') is not None, TIMEOUT,
                     what='the controller and the dynamics node up')
            course = math.radians(60.0)
            t0 = time.monotonic()
            client.pub('/h/course_goal', Float64(data=course))
            settled = wait_for(lambda: next((s for s in statuses[-50:] if s.get('mode') ==
                                             'course' and s.get('settled')), None),
                               60.0, what='the course settled')
            t_settled = settled['stamp_s']
            wait_for(lambda: conv.stamp_from_msg(client.latest('/h/pose').header.stamp) * 1e-9
                     > t_settled + 20.0, WAIT, what='20 s on the course')
            poses = [(conv.stamp_from_msg(m.header.stamp) * 1e-9, m.pose.position.x,
                      m.pose.position.y) for m in client.since('/h/pose', t0)]
            window = [p for p in poses if t_settled <= p[0] <= t_settled + 20.0]
            (ta, xa, ya), (tb, xb, yb) = window[0], window[-1]
            measured = math.atan2(yb - ya, xb - xa)
            assert abs(math.remainder(measured - course, 2 * math.pi)) < math.radians(1.0)
            in_window = [s for s in statuses if t_settled <= s['stamp_s'] <= t_settled + 20.0]
            assert len(in_window) == pytest.approx(20.0 * 10.0, abs=2)   # 10 Hz, every one
            x, y = poses[-1][1:]
            goal = (x + 60e-6 * math.cos(2.0), y + 60e-6 * math.sin(2.0))
            client.pub('/h/goal_pose', conv.pose_stamped_to_msg((*goal, 0.0), 0, 'odom'))
            wait_for(lambda: any(s.get('mode') == 'arrived' for s in statuses[-50:]), 60.0,
                     what='the goal point reached')
            arrived = next(s for s in statuses if s.get('mode') == 'arrived')
            t_arr = arrived['stamp_s']
            wait_for(lambda: conv.stamp_from_msg(client.latest('/h/pose').header.stamp) * 1e-9
                     > t_arr + 5.0, WAIT, what='5 s after the arrival')
            end = client.latest('/h/pose')
            assert math.dist((end.pose.position.x, end.pose.position.y), goal) < 5e-6
        except AssertionError:
            raise AssertionError(f'{dyn_proc.describe()}\n{hc.describe()}\n'
                                 f'{json.dumps(statuses[-3:])[:1500]}') from None
        for p in (hc, dyn_proc):
            p.send_signal(signal.SIGINT)
            assert p.wait(10) == 0, p.describe()
