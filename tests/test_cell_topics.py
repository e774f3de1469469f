"""The dynamics node simulating a fluid cell (``robots``): real processes, real DDS on loopback.

Expected motion is the core's single-robot :class:`~bd_ros.core.world.simulator.Simulator` for each
robot alone, re-run over the node's own tick times (the stamps it published) and forcing times
(``forcing_applied``); never numbers copied from the node's output.
"""
from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest


from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import (PoseArray, PoseStamped, PoseWithCovarianceStamped,  # noqa: E402
                               Vector3Stamped)
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from bd_ros import conversions as conv  # noqa: E402
from bd_ros.core.model.params import RobotParams  # noqa: E402
from bd_ros.core.world.simulator import Simulator  # noqa: E402
from ros_helpers import Proc, ros_env, send_until, wait_for  # noqa: E402
from test_dynamics_node import TIMEOUT, WAIT, Client, _exe, _ros_args  # noqa: E402

LATCHED = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
STIFFNESS = 9.5e-6
#: Fast robots (10x the default excess mass: time constants of about a second at 100 m/s^2).
FAST_MASS = 8e-11
#: The cell: two robots differing only in their spring, one of other spheres and rest length,
#: and a rod; 3 mm apart (dilute: rest lengths are at most 1.5 mm).
ROBOTS = {
    'soft': dict(stiffness_scale=0.5, initial_heading_rad=0.4),
    'stiff': dict(stiffness_scale=2.0, initial_x_m=3e-3, initial_heading_rad=0.4),
    'small': dict(radius1_m=20e-6, radius2_m=16e-6, rest_length_m=1.2e-3, initial_x_m=6e-3,
                  initial_heading_rad=-0.5),
    'rod': dict(robot_type='rod', rod_amplitude_m=60e-6, initial_y_m=3e-3,
                initial_heading_rad=1.0),
}
TOP = dict(excess_mass_kg=FAST_MASS, update_rate_hz=50.0, diagnostics_rate_hz=5.0,
           marker_rate_hz=5.0)
#: (forcing, seconds held): a turn, then a forcing held until both springs travel straight.
COMMANDS = [((-80.0, 50.0, STIFFNESS), 1.2), ((100.0, 40.0, 2 * STIFFNESS), 0.8),
            ((130.0, 52.0, STIFFNESS), 5.0)]


#: The statuses read are the latest of the last STATUS_WINDOW_S of the final hold (wall s):
#: at 5 Hz, the one of the last 0.2 s, or an older one when a loaded machine delays them.
STATUS_WINDOW_S = 2.0


def cell_args(robots: dict, top: dict, ns: str) -> list[str]:
    params = dict(top)
    for name, fields in robots.items():
        params.update({f'{name}.{k}': v for k, v in fields.items()})
    args = _ros_args(params, ns)
    return args + ['-p', f'robots:=[{", ".join(robots)}]']


def build(name: str, robots=ROBOTS, top=TOP) -> tuple[RobotParams, float, tuple]:
    """Robot ``name``'s build, stiffness scale and initial pose, from the defaults and the
    overrides given to the node (independently of the node's own code)."""
    f = {**{k: v for k, v in top.items() if k in RobotParams.__dataclass_fields__},
         **robots[name]}
    pose = tuple(f.pop(k, top.get(k, 0.0))
                 for k in ('initial_x_m', 'initial_y_m', 'initial_heading_rad'))
    scale = f.pop('stiffness_scale', 1.0)
    return RobotParams(**f), scale, pose


def resimulate(robot: RobotParams, scale: float, pose0, applied, stamps) -> dict:
    """Poses of one robot alone at the node's tick ``stamps`` under the ``applied``
    ``(t_ns, (a, b, stiffness))`` forcings (the first one: in force at the first tick)."""
    def third(forcing):
        return scale * forcing[2] if robot.robot_type == 'spring' else robot.rod_amplitude_m
    t0, f0 = applied[0]
    sim = Simulator(robot, 'averaged', forcing=(f0[0], f0[1], third(f0)), pose=pose0)
    changes = dict(applied[1:])
    out, t = {}, t0
    for s in sorted(set(stamps) | set(changes)):
        if s < t0:
            continue
        if s > t:
            sim.advance((s - t) / 1e9)
            t = s
        if s in changes:
            f = changes[s]
            sim.set_forcing(f[0], f[1], third(f))
        out[s] = sim.pose
    return out


# Each helper takes the messages received up to ``until`` (monotonic s): the tests of the
# shared cell run read what it published under COMMANDS, before any other test of the module
# moved or reset its robots.

def received(client: Client, topic: str, until: float = math.inf) -> list:
    return [m for t, m in list(client.msgs[topic]) if t <= until]


def poses_by_stamp(client: Client, topic: str, until: float = math.inf) -> dict:
    return {conv.stamp_from_msg(m.header.stamp): np.array(conv.pose_array_from_msg(m))
            for m in received(client, topic, until)}


def robot_pose_by_stamp(client: Client, topic: str, until: float = math.inf) -> dict:
    return {conv.stamp_from_msg(m.header.stamp): conv.pose_stamped_from_msg(m)
            for m in received(client, topic, until)}


def applied_forcings(client: Client, topic: str, until: float = math.inf) -> list:
    return [conv.forcing_applied_from_msg(m) for m in received(client, topic, until)]


def statuses(client: Client, name: str, t0: float = 0.0,
             until: float = math.inf) -> list[DiagnosticStatus]:
    return [st for t, arr in list(client.msgs['/diagnostics']) if t0 <= t <= until
            for st in arr.status if st.name == name]


def values_of(st: DiagnosticStatus) -> dict:
    return {k.key: k.value for k in st.values}


@pytest.fixture(scope='module')
def client(domain):
    c = Client(domain, 'cell_test_client')
    yield c
    c.close()


class CellRun:
    def __init__(self, proc: Proc, end: float):
        self.proc = proc
        #: When the last command had been held (monotonic s): what the tests of the commanded
        #: motion read was received by then (a later test may move or reset the robots).
        self.end = end


@pytest.fixture(scope='module')
def cell_run(domain, client):
    """The cell in /c, commanded through COMMANDS (its topics recorded from before it starts);
    yields the node process, still running, once the last command has been held."""
    client.sub('/c/poses', PoseArray)
    client.sub('/c/forcing_applied', Vector3Stamped, LATCHED)
    client.sub('/c/markers', MarkerArray)
    client.sub('/diagnostics', DiagnosticArray)
    for name in ROBOTS:
        client.sub(f'/c/{name}/pose', PoseStamped)
        client.sub(f'/c/{name}/odom', Odometry)
    with Proc([_exe(), *cell_args(ROBOTS, TOP, '/c')], env=ros_env(domain)) as proc:
        try:
            client.wait_msgs('/c/poses', 1, timeout=TIMEOUT)
            for name in ROBOTS:
                client.wait_msgs(f'/c/{name}/pose', 1, timeout=TIMEOUT)
        except AssertionError:
            raise AssertionError(proc.describe()) from None
        for forcing, hold in COMMANDS:
            client.pub('/c/forcing', conv.forcing_to_msg(*forcing))
            time.sleep(hold)
        yield CellRun(proc, time.monotonic())
        proc.send_signal(signal.SIGINT)
        assert proc.wait(5) == 0, proc.describe()


def test_each_robot_moves_as_the_core_moves_it_alone(client, cell_run):
    """Three builds and a rod under one sequence of commands: every robot's published pose
    equals the single-robot core's under the same commands at the same times (relative error
    below 1e-9 of the distance travelled); ``poses`` carries the same poses, robots in order."""
    end = cell_run.end
    applied = applied_forcings(client, '/c/forcing_applied', end)
    assert [f for _, f in applied[1:]] == [c for c, _ in COMMANDS]
    cell = poses_by_stamp(client, '/c/poses', end)
    last = max(cell)
    for i, name in enumerate(ROBOTS):
        robot, scale, pose0 = build(name)
        own = robot_pose_by_stamp(client, f'/c/{name}/pose', end)
        ref = resimulate(robot, scale, pose0, applied, set(cell) | set(own))
        x, y, h = ref[last]
        dist = math.hypot(x - pose0[0], y - pose0[1])
        assert dist > 1e-6, name                                  # it travelled
        got = cell[last][i]
        assert math.hypot(got[0] - x, got[1] - y) < 1e-9 * dist, name
        assert abs(math.remainder(got[2] - h, 2 * math.pi)) < 1e-9, name
        common = sorted(set(own) & set(cell))
        assert len(common) > 100
        for s in common:
            assert own[s][:2] == tuple(cell[s][i][:2]), (name, s)
            assert abs(math.remainder(own[s][2] - cell[s][i][2], 2 * math.pi)) < 1e-12
    frames = {m.child_frame_id for m in received(client, '/c/stiff/odom', end)}
    assert frames == {'stiff/base_link'}


def test_robots_differing_only_in_their_spring_take_their_predicted_courses(client,
                                                                             cell_run):
    """Under the last forcing both springs travel straight, on the different courses the core
    predicts for each, and the cell's diagnostics say so robot by robot."""
    cell = poses_by_stamp(client, '/c/poses', cell_run.end)
    stamps = sorted(cell)
    end = stamps[-1]
    start = min(s for s in stamps if s >= end - 1_000_000_000)   # the last second
    a, b, k = COMMANDS[-1][0]
    courses = {}
    for i, name in enumerate(('soft', 'stiff')):
        robot, scale, _ = build(name)
        pr = Simulator(robot, forcing=(a, b, scale * k)).prediction()
        d = cell[end][i][:2] - cell[start][i][:2]
        course = math.atan2(d[1], d[0])
        heading = cell[end][i][2]
        (state,) = [s for s in pr.stable_states
                    if abs(math.remainder(s.heading_rad - heading, 2 * math.pi)) < 0.05]
        assert abs(math.remainder(course - state.course_rad, 2 * math.pi)) < 0.02, name
        courses[name] = course
        (st,) = statuses(client, f'/c/dynamics_node/{name}: dynamics',
                         cell_run.end - STATUS_WINDOW_S, cell_run.end)[-1:]
        kv = values_of(st)
        assert kv['regime'] == 'straight'
        assert float(kv['predicted_speed_m_s']) == pytest.approx(state.speed_m_s, rel=1e-9)
        assert float(kv['stiffness_n_m']) == scale * k
    assert abs(math.remainder(courses['soft'] - courses['stiff'], 2 * math.pi)) > 0.2


def test_markers_and_cell_status(client, cell_run):
    """Markers: every dumbbell in a namespace of its robot; the cell's status counts regimes
    and, the robots being 3 mm apart, reports no close pair."""
    msg = received(client, '/c/markers', cell_run.end)[-1]
    assert {m.ns for m in msg.markers} == set(ROBOTS)
    assert len(msg.markers) == 3 * len(ROBOTS)
    (st,) = statuses(client, '/c/dynamics_node: cell', cell_run.end - STATUS_WINDOW_S,
                     cell_run.end)[-1:]
    kv = values_of(st)
    assert st.level == DiagnosticStatus.OK
    assert int(kv['robots']) == 4 and int(kv['close_pairs']) == 0
    assert int(kv['robots_straight']) + int(kv['robots_rotating']) == 4


def test_initialpose_and_reset_of_every_robot(client, cell_run):
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = 'odom'
    msg.pose.pose = conv.pose_to_msg((1e-2, 2e-2, 0.25))
    # Sent again until it shows: a message published right after discovery can be dropped
    # (the subscriber side may not have matched the new publisher yet); placing is idempotent.
    deadline = time.monotonic() + 2 * WAIT
    while True:
        t = time.monotonic()
        client.pub('/c/small/initialpose', msg)
        try:
            client.wait_msgs('/c/small/pose', 1, t, timeout=2.0,
                             pred=lambda m: abs(m.pose.position.x - 1e-2) < 1e-8)
            break
        except AssertionError:
            if time.monotonic() > deadline:
                raise
    res = client.call(Trigger, '/c/dynamics_node/reset', Trigger.Request())
    assert res.success and '4 robots' in res.message
    t = time.monotonic()
    initial = np.array([build(name)[2] for name in ROBOTS])

    def at_start(m):
        p = np.array(conv.pose_array_from_msg(m))
        return np.allclose(p, initial, rtol=0, atol=1e-12)
    client.wait_msgs('/c/poses', 1, t, pred=at_start)


def test_bad_nested_parameters_are_refused_at_set_time(client, cell_run):
    """A bad value for one robot (its own range, or its build's rule) is refused with a reason
    naming the robot and parameter; a parameter of an unknown robot does not exist."""
    bad = client.set_params('/c/dynamics_node', **{'soft.radius1_m': -1.0})[0]
    assert not bad.successful and 'soft.radius1_m' in bad.reason
    bad = client.set_params('/c/dynamics_node', **{'small.rest_length_m': 3e-5})[0]
    assert not bad.successful
    assert 'robot small' in bad.reason and 'rest_length_m' in bad.reason
    unknown = client.set_params('/c/dynamics_node', **{'ghost.radius1_m': 1e-5})[0]
    assert not unknown.successful
    try:
        ok = client.set_params('/c/dynamics_node', **{'rod.initial_y_m': 4e-3})[0]
        assert ok.successful, ok.reason
    finally:  # the reset test places the rod where ROBOTS starts it, whichever runs first
        client.set_params('/c/dynamics_node', **{'rod.initial_y_m': ROBOTS['rod']['initial_y_m']})


@pytest.mark.parametrize('params, reason', [
    ({'robots': '[a, b]', 'x.radius1_m': 1e-5}, "x.radius1_m: unknown robot 'x'"),
    ({'robots': '[a, b]', 'b.radius1_m': -1e-5}, 'b.radius1_m'),
    ({'robots': '[a, b]', 'b.rest_length_m': 1e-5}, 'robot b: rest_length_m must exceed'),
    ({'robots': '[a, 9b]'}, "'9b' is not a valid robot name"),
    ({'robots': '[a, a]'}, "'a' appears twice"),
])
def test_bad_nested_parameters_are_refused_at_start(domain, params, reason):
    args = ['--ros-args'] + [a for k, v in params.items() for a in ('-p', f'{k}:={v}')]
    with Proc([_exe(), *args], env=ros_env(domain)) as proc:
        assert proc.wait(TIMEOUT) == 2, proc.describe()
        assert reason in proc.stderr, proc.stderr


def test_a_cell_of_one_is_the_single_robot(domain, client):
    """``robots: [r1]`` with the top-level values and the node without ``robots``, side by side
    under the same command: both move as the core's single robot does; the cell's topics are
    in r1's namespace."""
    top = dict(TOP, initial_heading_rad=0.3, initial_x_m=1e-4)
    client.sub('/one/r1/pose', PoseStamped)
    client.sub('/one/forcing_applied', Vector3Stamped, LATCHED)
    client.sub('/single/pose', PoseStamped)
    client.sub('/single/forcing_applied', Vector3Stamped, LATCHED)
    single = Proc([_exe(), *_ros_args(top, '/single')], env=ros_env(domain))
    one = Proc([_exe(), *_ros_args(top, '/one'), '-p', 'robots:=[r1]'], env=ros_env(domain))
    with single, one:
        client.wait_msgs('/one/r1/pose', 1, timeout=TIMEOUT)
        client.wait_msgs('/single/pose', 1, timeout=TIMEOUT)
        forcing = (100.0, 40.0, STIFFNESS)
        for ns, topic in (('/one', '/one/r1/pose'), ('/single', '/single/pose')):
            # Until the node says it applied the command (sent again meanwhile: a message
            # published just after the match can be lost), then 2 s of motion by its stamps.
            t_applied = send_until(
                lambda ns=ns: client.pub(f'{ns}/forcing', conv.forcing_to_msg(*forcing)),
                lambda ns=ns: next((t for t, f in applied_forcings(
                    client, f'{ns}/forcing_applied') if f == forcing), None),
                TIMEOUT, 2.0, what=f'{ns} applying the command')
            client.wait_msgs(topic, 1, timeout=TIMEOUT, pred=lambda m, t=t_applied: (
                conv.stamp_from_msg(m.header.stamp) >= t + 2_000_000_000))
        robot, scale, pose0 = build('r1', {'r1': {}}, top)
        for ns, topic in (('/one', '/one/r1/pose'), ('/single', '/single/pose')):
            own = robot_pose_by_stamp(client, topic)
            applied = applied_forcings(client, f'{ns}/forcing_applied')
            ref = resimulate(robot, scale, pose0, applied, own)
            last = max(own)
            x, y, h = ref[last]
            dist = math.hypot(x - pose0[0], y - pose0[1])
            assert dist > 1e-7
            assert math.hypot(own[last][0] - x, own[last][1] - y) < 1e-9 * dist, ns
        for p in (single, one):
            p.send_signal(signal.SIGINT)
            assert p.wait(5) == 0, p.describe()


def test_two_cells_side_by_side_and_a_close_approach(domain, client):
    """Two cells in two namespaces keep to their own robots; robots closer than their rest
    length give a warning and a diagnostics entry naming them."""
    near = {'p': dict(initial_x_m=0.0), 'q': dict(initial_x_m=5e-4)}
    far = {'u': dict(initial_x_m=0.0), 'v': dict(initial_x_m=5e-3), 'w': dict(initial_y_m=5e-3)}
    top = dict(TOP, diagnostics_rate_hz=5.0, forcing_a_m_s2=100.0, forcing_b_m_s2=40.0)
    client.sub('/n/poses', PoseArray)
    client.sub('/f/poses', PoseArray)
    client.sub('/diagnostics', DiagnosticArray)
    client.sub('/n/q/pose', PoseStamped)
    with Proc([_exe(), *cell_args(near, top, '/n')], env=ros_env(domain)) as pn, \
            Proc([_exe(), *cell_args(far, top, '/f')], env=ros_env(domain)) as pf:
        n_msg = client.wait_msgs('/n/poses', 1, timeout=TIMEOUT)[-1]
        f_msg = client.wait_msgs('/f/poses', 1, timeout=TIMEOUT)[-1]
        assert len(n_msg.poses) == 2 and len(f_msg.poses) == 3
        # q's own topic carries q's pose: the one its cell's poses give at the same stamp (the
        # robots drift as they go; q started 0.5 mm from p).
        q_msg = client.wait_msgs('/n/q/pose', 1, timeout=TIMEOUT)[-1]
        same = client.wait_msgs('/n/poses', 1, timeout=TIMEOUT,
                                pred=lambda m: m.header.stamp == q_msg.header.stamp)[0]
        assert q_msg.pose == same.poses[1] and same.poses[1] != same.poses[0]
        assert abs(q_msg.pose.position.x - same.poses[0].position.x - 5e-4) < 1e-6
        t = time.monotonic()

        def warned():
            got = statuses(client, '/n/dynamics_node: cell', t)
            return got[-1] if got else None
        st = wait_for(warned, WAIT, what='the near cell status')
        assert st.level == DiagnosticStatus.WARN and 'p and q' in st.message
        kv = values_of(st)
        assert kv['closest_pair'] == 'p q'
        # The run's closest approach so far and the pairs that have overlapped, kept in the
        # status; both robots drift at one velocity, so their distance stays 0.5 mm.
        assert kv['closest_approach_pair'] == 'p q'
        assert abs(float(kv['closest_approach_m']) - 5e-4) < 1e-6
        assert int(kv['overlapping_pairs_seen']) == 1 and kv['overlapping_pairs'] == 'p q'
        far_st = wait_for(lambda: (statuses(client, '/f/dynamics_node: cell', t) or [None])[-1],
                          WAIT, what='the far cell status')
        assert far_st.level == DiagnosticStatus.OK
        far_kv = values_of(far_st)
        assert int(far_kv['overlapping_pairs_seen']) == 0
        assert abs(float(far_kv['closest_approach_m']) - 5e-3) < 1e-5
        wait_for(lambda: 'robots p and q are' in pn.stderr, WAIT, what='the warning')
        # Said once per pair, however long the pair stays close: three more statuses (at
        # diagnostics_rate_hz 5) and still one warning.
        t = time.monotonic()
        wait_for(lambda: len(statuses(client, '/n/dynamics_node: cell', t)) >= 3, WAIT,
                 what='three more near-cell statuses')
        assert pn.stderr.count('robots p and q are') == 1, pn.stderr
        for p in (pn, pf):
            p.send_signal(signal.SIGINT)
            assert p.wait(5) == 0, p.describe()
