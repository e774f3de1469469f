"""The dynamics node as users run it: real processes, real DDS on loopback.

Every node runs as its own process started through the installed console script
(``dynamics_node``, what ``ros2 run bd_ros dynamics_node`` starts), on a ``ROS_DOMAIN_ID``
leased for this test run. A client node in the pytest process (its own rclpy context, spun in a
thread) publishes commands, calls services and records what the node publishes. Expected
motion is computed with the core (``mean_rates_si``, ``integrate_averaged``, ``Simulator``),
never copied from the node's output.

The tick's rules themselves (:class:`bd_ros.core.world.ticker.DynamicsTicker`, long-run accuracy,
commands between ticks, watchdog, clock jumps) are checked in-process in ``test_ticker.py``;
the tick thread's pacing in ``test_tick_scheduler.py``.
"""
from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import (PoseStamped, PoseWithCovarianceStamped, TwistStamped,  # noqa: E402
                               Vector3Stamped)
from nav_msgs.msg import Odometry, Path as PathMsg  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from bd_ros import conversions as conv  # noqa: E402
from bd_ros.config import DYNAMICS_PARAMS, robot_from_values, validate_values  # noqa: E402
from bd_ros.core.model.averaged import integrate_averaged  # noqa: E402
from bd_ros.core.world.simulator import Simulator, mean_rates_si  # noqa: E402
from ros_helpers import Proc, RosClient, console_script, ros_env, wait_for  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
#: A fast robot for tests: 10x the default excess mass, so that at a forcing of (100, 40) m/s^2
#: it turns with a time constant of about 0.9 s and moves at a few um/s (valid model).
FAST = {'excess_mass_kg': 8e-11}
FORCING = (100.0, 40.0, 9.5e-6)
TIMEOUT = 20.0          # s, for start-up (imports and discovery on a loaded 2-core machine)
WAIT = 8.0              # s, for anything once the graph is up


def _exe() -> str:
    return console_script('dynamics_node')


def _ros_args(params: dict, ns: str | None = None) -> list[str]:
    args = ['--ros-args']
    if ns:
        args += ['-r', f'__ns:={ns}']
    for k, v in params.items():
        if isinstance(v, bool):
            v = 'true' if v else 'false'
        elif isinstance(v, float):
            v = repr(v)
        args += ['-p', f'{k}:={v}']
    return args


def core_values(**params) -> dict:
    return validate_values(DYNAMICS_PARAMS, params)


def core_sim(values: dict, forcing, pose=(0.0, 0.0, 0.0), model='averaged') -> Simulator:
    return Simulator(robot_from_values(values), model, forcing=forcing, pose=pose)


# --------------------------------------------------------------------------- the client node

class Client(RosClient):
    """The test's node (:class:`ros_helpers.RosClient`): records topics, publishes, calls
    services; ``WAIT`` for anything once the graph is up."""

    def __init__(self, domain_id: int, name: str = 'test_client'):
        super().__init__(domain_id, name, wait_s=WAIT)


def diag_of(client: Client, node_fqn: str, t0: float = 0.0, pred=None, timeout=WAIT) -> dict:
    """Key/values of the first /diagnostics status of ``node_fqn`` received after ``t0`` that
    satisfies ``pred``."""
    name = f'{node_fqn}: dynamics'

    def find():
        for arr in reversed(client.since('/diagnostics', t0)):
            for st in arr.status:
                if st.name == name:
                    kv = {k.key: k.value for k in st.values}
                    kv['_message'], kv['_level'] = st.message, st.level
                    kv['_stamp_ns'] = conv.stamp_from_msg(arr.header.stamp)
                    if pred is None or pred(kv):
                        return kv
        return None
    return wait_for(find, timeout, what=f'diagnostics of {node_fqn}')


def rejected(client: Client, ns: str = '/t') -> int:
    """The rejected-command count of the latest diagnostics received from now on."""
    return int(diag_of(client, f'{ns}/dynamics_node', time.monotonic())['rejected_commands'])


def yaw(msg) -> float:
    return conv.yaw_from_msg(msg.pose.orientation)


def state(msg: PoseStamped):
    return (conv.stamp_from_msg(msg.header.stamp), msg.pose.position.x, msg.pose.position.y,
            yaw(msg))


# --------------------------------------------------------------------------- fixtures

@pytest.fixture(scope='module')
def client(domain):
    c = Client(domain)
    for ns in ('/t', '/r1', '/r2', '/r3', '/s', '/f'):
        c.sub(f'{ns}/pose', PoseStamped)
        c.sub(f'{ns}/twist', TwistStamped)
        c.sub(f'{ns}/odom', Odometry)
    c.sub('/t/markers', MarkerArray)
    c.sub('/t/path', PathMsg)
    c.sub('/diagnostics', DiagnosticArray)
    c.sub('/clock', ClockMsg, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    yield c
    c.close()


MAIN_PARAMS = dict(FAST, update_rate_hz=100.0, diagnostics_rate_hz=20.0, marker_rate_hz=10.0,
                   path_rate_hz=20.0, path_max_length=15, initial_x_m=1e-4, initial_y_m=-5e-5,
                   initial_heading_rad=0.3)


@pytest.fixture(scope='class')
def main_node(domain, client):
    """One node in namespace /t: the fast robot, zero initial forcing, 100 Hz."""
    with Proc([_exe(), *_ros_args(MAIN_PARAMS, '/t')], env=ros_env(domain)) as proc:
        try:
            client.wait_msgs('/t/pose', 1, timeout=TIMEOUT)
        except AssertionError:
            raise AssertionError(proc.describe()) from None
        yield proc
        if os.environ.get('BD_TEST_VERBOSE'):
            print(proc.describe())
        proc.send_signal(signal.SIGINT)
        assert proc.wait(5) == 0, proc.describe()


def reset(client: Client) -> float:
    """Reset the main node and return a time after which every message reflects it."""
    res = client.call(Trigger, '/t/dynamics_node/reset', Trigger.Request())
    assert res.success, res.message
    t = time.monotonic()
    x0, y0, h0 = MAIN_PARAMS['initial_x_m'], MAIN_PARAMS['initial_y_m'], 0.3
    client.wait_msgs('/t/odom', 2, t, pred=lambda m: (
        abs(m.pose.pose.position.x - x0) < 1e-12 and abs(m.pose.pose.position.y - y0) < 1e-12
        and m.twist.twist.angular.z == 0.0))
    return time.monotonic()


def send_forcing(client: Client, ns: str, forcing) -> float:
    t = time.monotonic()
    client.pub(f'{ns}/forcing', conv.forcing_to_msg(*forcing))
    return t


# --------------------------------------------------------------------------- start-up

def test_help_runs_without_ros_graph(domain):
    out = Proc([_exe(), '--help'], env=ros_env(domain))
    with out:
        assert out.wait(TIMEOUT) == 0, out.describe()
        text = out.stdout
    for name in ('forcing_timeout_s', 'publish_clock', 'real_time_factor', 'update_rate_hz'):
        assert name in text
    assert '(read-only)' in text


def test_bad_startup_parameters_exit_with_the_reason(domain):
    # Spheres larger than their distance: the core's rule, not a single-parameter range.
    with Proc([_exe(), *_ros_args({'radius1_m': 1.0e-3, 'radius2_m': 6e-4})],
              env=ros_env(domain)) as proc:
        assert proc.wait(TIMEOUT) == 2, proc.describe()
        assert 'rest_length_m must exceed radius1_m + radius2_m' in proc.stderr


def test_a_noise_grid_too_coarse_for_the_full_model_is_logged(domain, client):
    """The full model at room temperature with 50 ms noise cells (the averaged model's shipped
    grid): the node runs, and says once what grid the full model needs."""
    params = {'model': 'full', 'temperature_k': 293.0, 'noise_step_s': 0.05,
              'update_rate_hz': 10.0}
    client.sub('/coarse/pose', PoseStamped)
    with Proc([_exe(), *_ros_args(params, '/coarse')], env=ros_env(domain)) as proc:
        client.wait_msgs('/coarse/pose', 2, timeout=TIMEOUT)
        wait_for(lambda: 'too coarse for the full model' in proc.stderr, WAIT,
                 what='the noise grid warning')
        assert proc.stderr.count('too coarse for the full model') == 1
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0, proc.describe()


BAD_FORCING = [
    ([1.0, 2.0], 'must have 3 values'),
    ([math.nan, 2.0, 9.5e-6], 'forcing a is nan'),
    ([1.0, math.inf, 9.5e-6], 'forcing b is inf'),
    ([1.0, 2.0, -1e-6], 'is negative'),
    ([600.0, 2.0, 9.5e-6], 'exceeds max_amplitude_m_s2'),
    ([1.0, 2.0, 5e-3], 'exceeds the maximum'),
]


def _initialpose_msg(x, y, h, frame='odom') -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = frame
    msg.pose.pose = conv.pose_to_msg((x, y, h))
    return msg


class TestOneRobot:
    """One node in namespace /t (class-scoped, so it has exited before the tests below start
    theirs: its traffic would load the client)."""

    # ----------------------------------------------------------------------- motion

    def test_forcing_moves_pose_at_the_cores_velocity_and_turn_rate(self, client, main_node):
        values = core_values(**MAIN_PARAMS)
        reset(client)
        t_cmd = send_forcing(client, '/t', FORCING)
        moving = lambda m: m.twist.twist.angular.z != 0.0  # noqa: E731
        client.wait_msgs('/t/odom', 1, t_cmd, pred=moving)
        t_moving = time.monotonic()
        poses = [state(m) for m in client.wait_msgs('/t/pose', 40, t_moving)]
        sim = core_sim(values, FORCING)
        robot = sim.robot
        L, om = robot.rest_length_m, robot.omega_rad_s
        checked = 0
        for (t0, x0, y0, h0), (t1, x1, y1, h1) in zip(poses, poses[1:]):
            dt = (t1 - t0) * 1e-9
            assert dt > 0
            # Mean velocity and turn rate between two consecutive poses vs the core's mean rates
            # integrated over the interval by a high-accuracy solver (not the node's stepper).
            # Not the rates at the mid heading: on a loaded machine the wall-clock ticks, and so
            # the intervals, grow, and the rates change along the turn within one.
            _, y = integrate_averaged(sim.params, sim.forcing, (x0 / L, y0 / L, h0), dt * om)
            vx, vy = (y[0, -1] * L - x0) / dt, (y[1, -1] * L - y0) / dt
            w = math.remainder(y[2, -1] - h0, 2 * math.pi) / dt
            assert (x1 - x0) / dt == pytest.approx(vx, rel=0.01, abs=1e-3 * abs(vy))
            assert (y1 - y0) / dt == pytest.approx(vy, rel=0.01, abs=1e-3 * abs(vx))
            assert math.remainder(h1 - h0, 2 * math.pi) / dt == pytest.approx(w, rel=0.01)
            checked += 1
        assert checked >= 39
        # Over the whole window: the core's high-accuracy solution from the first pose.
        (t0, x0, y0, h0), (t1, x1, y1, h1) = poses[0], poses[-1]
        _, y = integrate_averaged(sim.params, sim.forcing, (x0 / L, y0 / L, h0),
                                  (t1 - t0) * 1e-9 * om)
        travelled = math.hypot(x1 - x0, y1 - y0)
        assert travelled > 0
        assert math.hypot(y[0, -1] * L - x1, y[1, -1] * L - y1) < 1e-6 * travelled + 1e-15
        assert abs(math.remainder(y[2, -1] - h1, 2 * math.pi)) < 1e-9

    def test_twist_and_odom_agree_with_the_pose_change(self, client, main_node):
        reset(client)
        t_cmd = send_forcing(client, '/t', FORCING)
        client.wait_msgs('/t/odom', 1, t_cmd, pred=lambda m: m.twist.twist.angular.z != 0.0)
        t1 = time.monotonic()
        poses = {state(m)[0]: state(m) for m in client.wait_msgs('/t/pose', 20, t1)}
        twists = {conv.stamp_from_msg(m.header.stamp): m for m in client.since('/t/twist', t1)}
        odoms = {conv.stamp_from_msg(m.header.stamp): m for m in client.since('/t/odom', t1)}
        stamps = sorted(poses)
        checked = 0
        for a, b in zip(stamps, stamps[1:]):
            if b not in twists or b not in odoms or a not in twists:
                continue
            (_, xa, ya, ha), (_, xb, yb, hb) = poses[a], poses[b]
            tw, od = twists[b], odoms[b]
            assert tw.header.frame_id == 'base_link'
            assert (od.header.frame_id, od.child_frame_id) == ('odom', 'base_link')
            assert (od.pose.pose.position.x, od.pose.pose.position.y, yaw(od.pose)) == \
                pytest.approx((xb, yb, hb), abs=1e-18)
            assert od.twist.twist == tw.twist
            # World velocity from the pose change, into base_link at the mid heading.
            dt = (b - a) * 1e-9
            vx, vy = (xb - xa) / dt, (yb - ya) / dt
            hm = ha + 0.5 * math.remainder(hb - ha, 2 * math.pi)
            v_axis = vx * math.cos(hm) + vy * math.sin(hm)
            v_sigma = -vx * math.sin(hm) + vy * math.cos(hm)
            mean = lambda f: 0.5 * (f(twists[a]) + f(tw))  # noqa: E731
            assert v_sigma == pytest.approx(mean(lambda m: m.twist.linear.y), rel=0.01)
            assert abs(v_axis - mean(lambda m: m.twist.linear.x)) < 0.01 * abs(v_sigma)
            assert math.remainder(hb - ha, 2 * math.pi) / dt == \
                pytest.approx(mean(lambda m: m.twist.angular.z), rel=0.01)
            # Straight travel is perpendicular to the axis: mostly a body-frame y velocity.
            assert abs(tw.twist.linear.x) < 1e-9 * abs(tw.twist.linear.y) + 1e-300
            checked += 1
        assert checked >= 10

    def test_markers_show_two_spheres_of_the_configured_radii(self, client, main_node):
        t0 = reset(client)
        values = core_values(**MAIN_PARAMS)
        arr = client.wait_msgs('/t/markers', 1, t0)[0]
        spheres = sorted((m for m in arr.markers if m.type == Marker.SPHERE), key=lambda m: m.id)
        assert len(spheres) == 2
        assert [m.scale.x for m in spheres] == pytest.approx(
            [2 * values['radius1_m'], 2 * values['radius2_m']], rel=1e-12)
        assert all(m.header.frame_id == 'odom' for m in arr.markers)
        assert any(m.type == Marker.LINE_LIST and len(m.points) == 2 for m in arr.markers)
        # At the reset pose: the centres are where the core puts them.
        sim = core_sim(values, (0.0, 0.0, 9.5e-6), (1e-4, -5e-5, 0.3))
        for m, c in zip(spheres, sim.sphere_centres()):
            assert (m.pose.position.x, m.pose.position.y) == pytest.approx(c, abs=1e-15)
        # The path is bounded by path_max_length.
        client.wait_msgs('/t/path', 1, time.monotonic(),
                         pred=lambda p: len(p.poses) == MAIN_PARAMS['path_max_length'],
                         timeout=WAIT)

    # ----------------------------------------------------------------------- bad input

    def test_bad_forcing_is_rejected_and_changes_nothing(self, client, main_node):
        reset(client)
        t_cmd = send_forcing(client, '/t', FORCING)
        client.wait_msgs('/t/odom', 1, t_cmd, pred=lambda m: m.twist.twist.angular.z != 0.0)
        sim = core_sim(core_values(**MAIN_PARAMS), FORCING)
        for data, reason in BAD_FORCING:
            before = rejected(client)
            t = time.monotonic()
            client.pub('/t/forcing', Float64MultiArray(data=data))
            kv = diag_of(client, '/t/dynamics_node', t,
                         pred=lambda kv: int(kv['rejected_commands']) > before)
            assert int(kv['rejected_commands']) == before + 1
            assert reason in kv['last_rejection']
            # The previous forcing stays.
            assert (float(kv['forcing_a_m_s2']), float(kv['forcing_b_m_s2']),
                    float(kv['forcing_third'])) == FORCING
            wait_for(lambda: reason in main_node.stderr, WAIT, what=f'warning about {reason!r}')
            # The motion is still that of the previous forcing (the core's rates at the heading).
            for m in client.wait_msgs('/t/odom', 3, time.monotonic()):
                assert m.twist.twist.angular.z == pytest.approx(
                    mean_rates_si(sim.robot, sim.params, sim.forcing, yaw(m.pose))[2], rel=1e-9)
        # A flood of one bad kind: every one counted, the warning throttled.
        before = rejected(client)
        warnings_before = main_node.stderr.count('forcing a is nan')
        t = time.monotonic()
        for _ in range(20):
            client.pub('/t/forcing', Float64MultiArray(data=[math.nan, 0.0, 1e-6]))
        # (The subscription keeps the latest 10, like cmd_vel: a burst may lose some.)
        diag_of(client, '/t/dynamics_node', t,
                pred=lambda kv: int(kv['rejected_commands']) >= before + 10)
        assert main_node.stderr.count('forcing a is nan') - warnings_before <= 2

    def test_initialpose_places_the_robot_and_bad_ones_are_rejected(self, client, main_node):
        reset(client)
        t = time.monotonic()
        client.pub('/t/initialpose', _initialpose_msg(3e-4, 2e-4, -1.0))
        m = client.wait_msgs('/t/pose', 1, t, pred=lambda m: abs(m.pose.position.x - 3e-4) < 1e-12)
        assert (m[0].pose.position.y, yaw(m[0])) == pytest.approx((2e-4, -1.0), abs=1e-12)
        for msg, reason in [(_initialpose_msg(1.0, 1.0, 0.0, 'map'), "expected 'odom'"),
                            (_initialpose_msg(math.nan, 0.0, 0.0), 'must be finite'),
                            (_initialpose_msg(0.0, math.inf, 0.0), 'must be finite')]:
            before = rejected(client)
            t = time.monotonic()
            client.pub('/t/initialpose', msg)
            kv = diag_of(client, '/t/dynamics_node', t,
                         pred=lambda kv: int(kv['rejected_commands']) > before)
            assert reason in kv['last_rejection']
            wait_for(lambda: reason in main_node.stderr, WAIT, what=f'warning about {reason!r}')
            # Still where it was put.
            p = client.wait_msgs('/t/pose', 1, time.monotonic())[0]
            assert p.pose.position.x == pytest.approx(3e-4, abs=1e-12)

    def test_reset_restores_the_initial_pose_and_forcing(self, client, main_node):
        send_forcing(client, '/t', FORCING)
        client.pub('/t/initialpose', _initialpose_msg(-2e-4, 0.0, 2.0))
        client.wait_msgs('/t/pose', 1, time.monotonic(),
                         pred=lambda m: abs(m.pose.position.x + 2e-4) < 1e-6)
        t = reset(client)       # waits for the reset pose with zero twist
        later = client.wait_msgs('/t/pose', 5, t)
        assert all((m.pose.position.x, m.pose.position.y, yaw(m)) ==
                   pytest.approx((1e-4, -5e-5, 0.3), abs=1e-14) for m in later)
        kv = diag_of(client, '/t/dynamics_node', t)
        assert kv['regime'] == 'still' and float(kv['forcing_a_m_s2']) == 0.0

    def test_forcing_applied_says_which_forcing_acts_from_when(self, client, main_node):
        """A subscriber joining late gets the forcing in force; each command and a reset then
        arrive with the node-clock time they took effect, which is a tick's time or between
        two ticks (the pose stops moving along the old course from there)."""
        reset(client)
        send_forcing(client, '/t', FORCING)
        client.wait_msgs('/t/odom', 1, time.monotonic(), pred=lambda m: m.twist.twist.angular.z)
        latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        client.sub('/t/forcing_applied', Vector3Stamped, latched)        # late: after both

        def last_received():
            m = client.latest('/t/forcing_applied')
            return None if m is None else (m.vector.x, m.vector.y, m.vector.z)
        wait_for(lambda: last_received() == FORCING, WAIT, what='the forcing in force')
        time.sleep(0.5)                 # the whole history has arrived: still the last
        assert last_received() == FORCING
        t = send_forcing(client, '/t', (-60.0, 80.0, 2e-5))
        (applied,) = client.wait_msgs('/t/forcing_applied', 1, t)
        assert (applied.vector.x, applied.vector.y, applied.vector.z) == (-60.0, 80.0, 2e-5)
        assert applied.header.frame_id == 'odom'
        t_applied = conv.stamp_from_msg(applied.header.stamp)
        # The first pose from then on may come after forcing_applied (another topic).
        wait_for(lambda: any(state(m)[0] >= t_applied for m in client.since('/t/pose', t)),
                 WAIT, what='a pose stamped from the application on')
        poses = [state(m) for m in client.since('/t/pose', t - 1.0)]
        before = [p for p in poses if p[0] < t_applied]
        after = [p for p in poses if p[0] >= t_applied]
        assert before and after and after[0][0] - before[-1][0] <= 2 * 10**7   # ticks: 10 ms
        t = time.monotonic()
        reset(client)
        got = client.wait_msgs('/t/forcing_applied', 1, t,
                               pred=lambda m: (m.vector.x, m.vector.y) == (0.0, 0.0))
        assert got[-1].vector.z == 9.5e-6          # the initial stiffness

    # ----------------------------------------------------------------------- parameters

    def test_parameter_changes_are_validated_as_a_whole(self, client, main_node):
        node = '/t/dynamics_node'
        reset(client)
        send_forcing(client, '/t', FORCING)
        client.wait_msgs('/t/odom', 1, time.monotonic(), pred=lambda m: m.twist.twist.angular.z)
        rejected = {
            'radius1_m': (1.49e-3, 'rest_length_m must exceed'),    # the core's cross-rule
            'model': ('exact', 'must be one of'),
            'update_rate_hz': (-5.0, 'out of range'),              # the descriptor's range
            'robot_type': ('rod', 'read-only'),
            'publish_clock': (True, 'read-only'),
            'max_amplitude_m_s2': (50.0, 'forcing in force'),     # below the current command
            'initial_x_m': (math.nan, 'must be finite'),
        }
        for name, (value, reason) in rejected.items():
            (res,) = client.set_params(node, **{name: value})
            assert not res.successful, name
            assert reason in res.reason, (name, res.reason)
        # Accepted: a heavier robot turns faster, at the core's new rate, from the next tick on.
        values = core_values(**dict(MAIN_PARAMS, excess_mass_kg=1.2e-10))
        (res,) = client.set_params(node, excess_mass_kg=1.2e-10)
        assert res.successful, res.reason
        t = time.monotonic()
        msgs = client.wait_msgs('/t/odom', 3, t)
        sim = core_sim(values, FORCING)
        for m in msgs[1:]:
            _, _, w = mean_rates_si(sim.robot, sim.params, sim.forcing, yaw(m.pose))
            assert m.twist.twist.angular.z == pytest.approx(w, rel=1e-9)
        # Accepted: update rate doubles the pose rate.
        (res,) = client.set_params(node, update_rate_hz=200.0)
        assert res.successful, res.reason
        client.wait_msgs('/t/pose', 5, time.monotonic())
        t = time.monotonic()
        stamps = [conv.stamp_from_msg(m.header.stamp) for m in client.wait_msgs('/t/pose', 60, t)]
        # The mean tick period (late ticks are caught up, so single intervals vary under load).
        assert (stamps[-1] - stamps[0]) / (len(stamps) - 1) == pytest.approx(5e6, rel=0.2)
        # Accepted: a tighter limit makes a previously valid command a rejected one.
        send_forcing(client, '/t', (40.0, 20.0, 9.5e-6))
        diag_of(client, node, time.monotonic(), pred=lambda kv: kv['forcing_a_m_s2'] == '40.0')
        (res,) = client.set_params(node, max_amplitude_m_s2=50.0)
        assert res.successful, res.reason
        t = time.monotonic()
        client.pub('/t/forcing', conv.forcing_to_msg(*FORCING))
        kv = diag_of(client, node, t, pred=lambda kv: 'exceeds max_amplitude_m_s2 = 50'
                     in kv['last_rejection'])
        assert kv['forcing_a_m_s2'] == '40.0'
        results = client.set_params(node, max_amplitude_m_s2=500.0, excess_mass_kg=8e-11,
                                    update_rate_hz=100.0)
        assert [r.successful for r in results] == [True] * 3

    def test_forcing_timeout_zeroes_the_forcing(self, client, main_node):
        node = '/t/dynamics_node'
        reset(client)
        (res,) = client.set_params(node, forcing_timeout_s=0.4)
        assert res.successful, res.reason
        t = send_forcing(client, '/t', FORCING)
        (moving,) = client.wait_msgs('/t/odom', 1, t,
                                     pred=lambda m: m.twist.twist.angular.z != 0.0)[:1]
        t_moving = conv.stamp_from_msg(moving.header.stamp)
        (stopped,) = client.wait_msgs('/t/odom', 1, t, pred=lambda m: (
            m.twist.twist.angular.z == 0.0
            and conv.stamp_from_msg(m.header.stamp) > t_moving))[:1]
        # It stopped about forcing_timeout_s after it started (the command's arrival).
        assert 0.3 < (conv.stamp_from_msg(stopped.header.stamp) - t_moving) * 1e-9 < 0.6
        wait_for(lambda: 'forcing set to zero' in main_node.stderr, WAIT, what='timeout warning')
        kv = diag_of(client, node, t, pred=lambda kv: kv['forcing_timed_out'] == 'true')
        assert kv['regime'] == 'still' and float(kv['forcing_a_m_s2']) == 0.0
        (res,) = client.set_params(node, forcing_timeout_s=0.0)
        assert res.successful


# --------------------------------------------------------------------------- several robots

def test_three_robots_in_three_namespaces_follow_their_own_forcing(domain, client, tmp_path):
    forcings = {'/r1': (100.0, 40.0, 9.5e-6), '/r2': (40.0, 100.0, 9.5e-6),
                '/r3': (-80.0, 30.0, 2e-5)}
    # /r1 takes its parameters from a --params-file: the shipped config's dynamics_node
    # section under a key that matches the node in any namespace.
    shipped = yaml.safe_load((REPO / 'config' / 'bd_ros.yaml').read_text())['/**/dynamics_node']
    shipped['ros__parameters'].update(FAST, diagnostics_rate_hz=10.0)
    params_file = tmp_path / 'r1.yaml'
    params_file.write_text(yaml.safe_dump({'/**/dynamics_node': shipped}))
    args = {'/r1': ['--ros-args', '-r', '__ns:=/r1', '--params-file', str(params_file)],
            '/r2': _ros_args(dict(FAST, update_rate_hz=50.0), '/r2'),
            '/r3': _ros_args(dict(FAST, update_rate_hz=50.0), '/r3')}
    procs = {ns: Proc([_exe(), *args[ns]], env=ros_env(domain)) for ns in forcings}
    try:
        for ns, p in procs.items():
            try:
                client.wait_msgs(f'{ns}/pose', 1, timeout=TIMEOUT)
            except AssertionError:
                raise AssertionError(p.describe()) from None
        kv = diag_of(client, '/r1/dynamics_node')
        file_forcing = shipped['ros__parameters']
        assert (float(kv['forcing_a_m_s2']), float(kv['forcing_b_m_s2'])) == \
            (file_forcing['forcing_a_m_s2'], file_forcing['forcing_b_m_s2'])
        t = time.monotonic()
        for ns, f in forcings.items():
            client.pub(f'{ns}/forcing', conv.forcing_to_msg(*f))
        values = core_values(**FAST)
        for ns, f in forcings.items():
            sim = core_sim(values, f)
            kv = diag_of(client, f'{ns}/dynamics_node', t,
                         pred=lambda kv: float(kv['forcing_a_m_s2']) == f[0])
            # Odometry stamped after that report reflects the new forcing (messages of
            # different topics may be taken in any order).
            msgs = client.wait_msgs(f'{ns}/odom', 3, t, pred=lambda m: conv.stamp_from_msg(
                m.header.stamp) > kv['_stamp_ns'])
            for m in msgs:
                _, _, w = mean_rates_si(sim.robot, sim.params, sim.forcing, yaw(m.pose))
                assert m.twist.twist.angular.z == pytest.approx(w, rel=1e-9), ns
        # SIGINT and SIGTERM: clean exit, status 0, within 2 s.
        for ns, sig in zip(procs, (signal.SIGINT, signal.SIGTERM, signal.SIGINT)):
            t = time.monotonic()
            procs[ns].send_signal(sig)
            assert procs[ns].wait(5) == 0, procs[ns].describe()
            assert time.monotonic() - t < 2.0
    finally:
        for p in procs.values():
            p.__exit__(None, None, None)


# --------------------------------------------------------------------------- time

def test_publish_clock_runs_sim_time_at_the_real_time_factor(domain, client):
    # 0.5 ticks per simulated second at 100x: 50 ticks (and /clock steps) per wall second, a
    # load the client keeps up with (the factor is measured from its receipt times). The
    # default robot: the fast one needs more CPU than 100 simulated seconds a second allow
    # (the node would then slow its clock down, by design).
    params = dict(publish_clock=True, real_time_factor=100.0, update_rate_hz=0.5,
                  forcing_a_m_s2=200.0, forcing_b_m_s2=80.0, use_sim_time=True)
    with Proc([_exe(), *_ros_args(params, '/s')], env=ros_env(domain)) as proc:
        try:
            client.wait_msgs('/s/pose', 5, timeout=TIMEOUT)
        except AssertionError:
            raise AssertionError(proc.describe()) from None
        # Ten simulated seconds take about a hundredth of that on the wall clock.
        first = client.wait_msgs('/clock', 1, time.monotonic())[0]
        t0 = time.monotonic()
        c0 = conv.stamp_from_msg(first.clock)
        wait_for(lambda: conv.stamp_from_msg(client.latest('/clock').clock) - c0 >= 10 * 10**9,
                 WAIT, what='10 simulated seconds')
        wall_10 = time.monotonic() - t0
        assert wall_10 < 1.0, wall_10      # 0.1 s nominal; generous for a loaded machine
        # The factor, measured without the client's own (variable) delay in taking messages:
        # with c = R * t_published + k, the lower envelope of recv - c / 100 against time has
        # slope 1 - R / 100 (the least delayed messages at the start and at the end).
        t1 = time.monotonic()
        wait_for(lambda: time.monotonic() - t1 > 2.0, 5.0)
        samples = [(t, conv.stamp_from_msg(m.clock) * 1e-9) for t, m in list(client.msgs['/clock'])
                   if t >= t1]
        quarter = len(samples) // 4
        head = min(samples[:quarter], key=lambda s: s[0] - s[1] / 100)
        tail = min(samples[-quarter:], key=lambda s: s[0] - s[1] / 100)
        slope = ((tail[0] - tail[1] / 100) - (head[0] - head[1] / 100)) / (tail[0] - head[0])
        assert 100 * (1 - slope) == pytest.approx(100.0, rel=0.1)
        # Stamps follow /clock: poses are stamped with /clock times, monotonic, and in step.
        poses = [conv.stamp_from_msg(m.header.stamp) for m in client.since('/s/pose', t0)]
        # (/clock and pose are separate topics: wait until the clock taken covers the poses.)
        wait_for(lambda: conv.stamp_from_msg(client.latest('/clock').clock) >= max(poses), WAIT,
                 what='/clock up to the last pose')
        clocks = {conv.stamp_from_msg(m.clock) for m in client.since('/clock', t0)}
        assert len(poses) >= 20
        assert all(b > a for a, b in zip(poses, poses[1:]))
        on_clock = sum(p in clocks for p in poses) / len(poses)
        assert on_clock > 0.8, on_clock
        # use_sim_time cannot be switched on an own-clock node.
        (res,) = client.set_params('/s/dynamics_node', use_sim_time=True)
        assert not res.successful and 'owns /clock' in res.reason
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(5) == 0, proc.describe()


def test_use_sim_time_follows_an_external_clock(domain, client):
    """With use_sim_time (a replay, another simulator) the node ticks on /clock alone: nothing
    before the first message, stamps equal to /clock values, motion integrated over simulated
    time."""
    params = dict(FAST, use_sim_time=True, update_rate_hz=10.0, forcing_a_m_s2=100.0,
                  forcing_b_m_s2=40.0)
    client.sub('/e/pose', PoseStamped)
    with Proc([_exe(), *_ros_args(params, '/e')], env=ros_env(domain)) as proc:
        try:
            client.call(Trigger, '/e/dynamics_node/reset', Trigger.Request(), timeout=TIMEOUT)
        except AssertionError:
            raise AssertionError(proc.describe()) from None
        assert not client.msgs['/e/pose']           # no time, no tick
        t0_ns, step = 100 * 10**9, 50_000_000       # 20 Hz of /clock, ticks due every 0.1 s
        stamps = []
        for k in range(21):
            now = t0_ns + k * step

            def seen(now=now):
                # (Re)publish until the node ticks at it: /clock is best effort.
                client.pub('/clock', ClockMsg(clock=conv.stamp_to_msg(now)),
                           wait_subscriber=False)
                got = [m for m in client.since('/e/pose', 0.0)
                       if conv.stamp_from_msg(m.header.stamp) == now]
                return got[-1] if got else None
            if k % 2 == 0:
                stamps.append(state(wait_for(seen, WAIT, what=f'a pose at {now} ns')))
            else:
                seen()
        poses = [state(m) for m in client.since('/e/pose', 0.0)]
        valid = {t0_ns + k * step for k in range(21)}
        assert all(p[0] in valid for p in poses)
        assert all(b[0] > a[0] for a, b in zip(poses, poses[1:]))
        # One simulated second of motion, whatever the wall time it took.
        (ta, xa, ya, ha), (tb, xb, yb, hb) = stamps[0], stamps[-1]
        assert tb - ta == 10**9
        sim = core_sim(core_values(**FAST), FORCING)
        L, om = sim.robot.rest_length_m, sim.robot.omega_rad_s
        _, y = integrate_averaged(sim.params, sim.forcing, (xa / L, ya / L, ha), om)
        assert math.hypot(y[0, -1] * L - xb, y[1, -1] * L - yb) < 1e-6 * math.hypot(
            xb - xa, yb - ya)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(5) == 0, proc.describe()


def test_full_model_shows_the_fast_oscillation(domain, client):
    params = dict(FAST, model='full', update_rate_hz=200.0, forcing_a_m_s2=100.0,
                  forcing_b_m_s2=40.0)
    with Proc([_exe(), *_ros_args(params, '/f')], env=ros_env(domain)) as proc:
        try:
            client.wait_msgs('/f/pose', 1, timeout=TIMEOUT)
        except AssertionError:
            raise AssertionError(proc.describe()) from None
        t = time.monotonic()
        msgs = client.wait_msgs('/f/pose', 120, t, timeout=30.0)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(5) == 0, proc.describe()
    s = np.array([state(m) for m in msgs])
    ts = (s[:, 0] - s[0, 0]) * 1e-9
    omega = core_values(**FAST)['omega_rad_s']

    def harmonic_amplitude(t, xy):
        """Fit mean drift (quadratic) plus the first forcing harmonic; its amplitude and the
        residual."""
        basis = np.column_stack([np.ones_like(t), t, t ** 2, np.cos(omega * t),
                                 np.sin(omega * t)])
        amp2, resid = 0.0, 0.0
        for k in (0, 1):
            coef, *_ = np.linalg.lstsq(basis, xy[:, k], rcond=None)
            amp2 += coef[3] ** 2 + coef[4] ** 2
            resid = max(resid, float(np.std(xy[:, k] - basis @ coef)))
        return math.sqrt(amp2), resid

    amp_node, resid = harmonic_amplitude(ts, s[:, 1:3])
    # The core's full model from the first published pose, sampled at the same times (the
    # amplitude depends on the heading, which turns; not on the forcing phase).
    ref = core_sim(core_values(**FAST), FORCING, pose=tuple(s[0, 1:]), model='full')
    ref_xy = [ref.pose[:2]]
    for dt in np.diff(ts):
        ref.advance(float(dt))
        ref_xy.append(ref.pose[:2])
    amp_core, _ = harmonic_amplitude(ts, np.array(ref_xy))
    assert amp_core > 1e-7
    assert amp_node == pytest.approx(amp_core, rel=0.1)
    assert resid < 0.3 * amp_node
    # The averaged model has no such oscillation.
    avg = core_sim(core_values(**FAST), FORCING, pose=tuple(s[0, 1:]))
    avg_xy = [avg.pose[:2]]
    for dt in np.diff(ts):
        avg.advance(float(dt))
        avg_xy.append(avg.pose[:2])
    assert harmonic_amplitude(ts, np.array(avg_xy))[0] < 0.05 * amp_core
