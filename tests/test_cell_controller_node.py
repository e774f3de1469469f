"""The cell controller node in closed loop with the real dynamics node simulating a fluid cell.

Both nodes run as their own processes through the installed console scripts, on a leased
``ROS_DOMAIN_ID`` with loopback discovery, both with ``use_sim_time``. A client node in the
pytest process owns ``/clock`` and runs simulated time as fast as the nodes follow it, in
lockstep: it advances the clock by one dynamics tick only once the dynamics node has published
the poses of the last tick due and the controller the status of its last update due. A fresh
plan takes the planner a large fraction of a wall second on a loaded machine; with the
dynamics node's own clock (``publish_clock``) at a high real-time factor, that would be tens of
simulated seconds of the old forcing on every fresh plan, and the closed loop would test the
machine's load. In lockstep the loop's delays are those of a real-time run.

The client publishes the goals and records the cell's ``poses``: every distance is measured
from those poses (the plant's), never taken from the controller's status. Each system is shared
by two cases: between them the robots are sent back with the dynamics node's ``~/reset`` (after
changing their builds or start poses where the case needs it) and the controller gets a new
model (which restarts its planner).
"""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseArray  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from bd_ros import conversions as conv  # noqa: E402
from bd_ros.demo_cell import LOCKSTEP_PLANNING_BUDGET_S, caught_up, graph_up  # noqa: E402
from ros_helpers import (Proc, call_service, domain_id_lease, ros_env, send_until,  # noqa: E402
                         wait_for)

UM = 1e-6
STARTUP = 40.0         # s wall: imports and discovery on a loaded 2-core machine
WAIT = 15.0            # s wall: anything once the graph is up
#: The dynamics node ticks once per simulated second; the clock steps by one tick.
UPDATE_HZ = 1.0
TICK_S = 1.0 / UPDATE_HZ
#: One control update per tick (about ten per time constant of the robots): the clock steps
#: only once the controller has updated, so it never plans on poses more than a tick old
#: (the timer and the poses of one tick are ready together; the timer may go first).
CONTROL_HZ = 1.0

#: The builds of the robots (nested parameters) and where they start.
TWO = {'r1': {'stiffness_scale': 1.0}, 'r2': {'stiffness_scale': 2.0}}
TWO_STARTS = {'r1': (0.0, 0.0, 0.3), 'r2': (50 * UM, 0.0, 0.3)}
# 200 um apart, in different directions from the starts.
TWO_GOALS = {'r1': (60 * UM, 120 * UM), 'r2': (-40 * UM, -55 * UM)}
THREE = {'r1': {'stiffness_scale': 1.0},
         'r2': {'radius1_m': 24e-6, 'radius2_m': 16e-6, 'stiffness_scale': 2.0},
         'r3': {'radius1_m': 28e-6, 'radius2_m': 12e-6, 'stiffness_scale': 0.5}}
THREE_STARTS = {'r1': (0.0, 0.0, 0.3), 'r2': (50 * UM, 0.0, 1.0), 'r3': (0.0, 50 * UM, -0.5)}
THREE_GOALS = {'r1': (120 * UM, 0.0), 'r2': (-60 * UM, 80 * UM), 'r3': (20 * UM, -100 * UM)}


def _exe(name: str) -> str:
    exe = shutil.which(name) or str(Path(sys.executable).parent / name)
    assert Path(exe).exists(), f'{name} is not installed (pip install -e .)'
    return exe


def _nested(builds: dict, starts: dict | None = None) -> dict:
    out = {}
    for name, build in builds.items():
        out.update({f'{name}.{k}': v for k, v in build.items()})
        if starts is not None:
            x, y, h = starts[name]
            out.update({f'{name}.initial_x_m': x, f'{name}.initial_y_m': y,
                        f'{name}.initial_heading_rad': h})
    return out


def write_params(path: Path, sections: dict) -> Path:
    """A ``--params-file`` with a section per node (nested names written dotted: ROS reads
    ``r1.radius1_m: x`` as the nested parameter)."""
    lines = []
    for node, params in sections.items():
        lines += [f'{node}:', '  ros__parameters:']
        for k, v in params.items():
            if isinstance(v, bool):
                text = 'true' if v else 'false'
            elif isinstance(v, (list, tuple)):
                text = '[' + ', '.join(v) + ']'
            else:
                text = repr(v)
            lines.append(f'    {k}: {text}')
    path.write_text('\n'.join(lines) + '\n')
    return path


class Client:
    """A node in the pytest process: records the cell's poses and the controller's status,
    publishes goals."""

    def __init__(self, domain_id: int):
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('test_cell_client', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.lock = threading.Lock()
        self.changed = threading.Condition(self.lock)      # notified on poses and status
        self.clock_s = 0.0
        self._clock_pub = self.node.create_publisher(Clock, '/clock', 10)
        self.poses: tuple[float, np.ndarray] | None = None   # latest (t_s, (N, 3))
        self.status: list[dict] = []
        self.diagnostics: list = []         # the cell controller's statuses
        self.node.create_subscription(PoseArray, 'poses', self._on_poses, 100)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)
        self.node.create_subscription(String, 'cell_controller_node/status',
                                      self._on_status, 1000)
        self._pubs = {}
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - the context is shut down at the end
            pass

    def _on_poses(self, msg):
        poses = np.array(conv.pose_array_from_msg(msg))
        with self.lock:
            self.poses = (conv.stamp_from_msg(msg.header.stamp) * 1e-9, poses)
            self.changed.notify_all()

    def _on_status(self, msg):
        with self.lock:
            self.status.append(json.loads(msg.data))
            self.changed.notify_all()

    def _on_diag(self, msg):
        with self.lock:
            self.diagnostics += [st for st in msg.status if st.name.endswith('cell controller')]

    def tick_clock(self) -> None:
        """Advance ``/clock`` by one dynamics tick."""
        self.clock_s += TICK_S
        ns = int(round(self.clock_s * 1e9))
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(ns, 10 ** 9)
        self._clock_pub.publish(msg)

    def step(self, procs=()) -> None:
        """One lockstep: the clock one tick on, then wait until the dynamics node has
        published the poses of its last tick due and the controller the status of its last
        update due (each is due within a period before the clock)."""
        self.tick_clock()
        t = self.clock_s
        period = 1.0 / CONTROL_HZ
        deadline = time.monotonic() + WAIT

        def followed():
            return caught_up(t, self.poses[0] if self.poses else None,
                             self.status[-1]['stamp_s'] if self.status else None,
                             TICK_S, period)
        with self.changed:
            while not followed():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self.changed.wait(min(left, 0.5))
            ok = followed()
        if not ok:
            for p in procs:
                if p.popen.poll() is not None:
                    raise AssertionError(f'{p.args[0]} exited\n{p.describe()}')
            raise AssertionError(f'the nodes did not follow the clock to {t:g} s')

    def publish(self, topic: str, msg) -> None:
        with self.lock:
            if topic not in self._pubs:
                self._pubs[topic] = self.node.create_publisher(type(msg), topic, 10)
            pub = self._pubs[topic]
        wait_for(lambda: pub.get_subscription_count() > 0, WAIT, what=f'subscriber on {topic}')
        pub.publish(msg)

    def goal(self, name: str, x: float, y: float, frame: str = 'odom') -> None:
        self.publish(f'{name}/goal_pose', conv.pose_stamped_to_msg((x, y, 0.0), 0, frame))

    def run_until(self, pred, t_max_s: float, since: int = 0, procs=()) -> dict | None:
        """Step the clock until a status (from index ``since``) satisfies ``pred``; return it,
        or None once the clock passes ``t_max_s``."""
        while True:
            with self.lock:
                for s in self.status[since:]:
                    if pred(s):
                        return s
                since = len(self.status)
            if self.clock_s >= t_max_s:
                return None
            self.step(procs)

    def call(self, srv_type, name: str, request):
        return call_service(self.node, srv_type, name, request, WAIT, lock=self.lock)

    def set_params(self, node: str, params: dict) -> None:
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                for k, v in params.items()])
        results = self.call(SetParameters, f'/{node}/set_parameters', req).results
        assert all(r.successful for r in results), [r.reason for r in results]

    def close(self):
        rclpy.try_shutdown(context=self.context)
        self._thread.join(5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


class System:
    """A cell in the dynamics node, the cell controller and a client on one leased domain."""

    def __init__(self, tmp: Path, builds: dict, starts: dict, tolerance_m: float,
                 pose_source: str = 'poses'):
        self.names = list(builds)
        dyn = {'use_sim_time': True, 'robots': self.names, 'update_rate_hz': UPDATE_HZ,
               'marker_rate_hz': 0.0, 'path_rate_hz': 0.0,
               'robot_topics': pose_source == 'pose',
               'diagnostics_rate_hz': 0.0, **_nested(builds, starts)}
        # Every candidate of a fresh plan refined, as in the cell demo: the lockstep waits for
        # the plans, and they do not depend on the machine's load.
        ctl = {'use_sim_time': True, 'robots': self.names, 'control_rate_hz': CONTROL_HZ,
               'goal_tolerance_m': tolerance_m, 'pose_source': pose_source,
               'planning_budget_s': LOCKSTEP_PLANNING_BUDGET_S, **_nested(builds)}
        params = write_params(tmp / 'params.yaml', {'dynamics_node': dyn,
                                                    'cell_controller_node': ctl})
        self._lease = domain_id_lease()
        self.domain = self._lease.__enter__()
        env = ros_env(self.domain)
        args = ['--ros-args', '--params-file', str(params)]
        self.dynamics = Proc([_exe('dynamics_node'), *args], env=env)
        self.controller = Proc([_exe('cell_controller_node'), *args], env=env)
        self.client = Client(self.domain)
        try:
            # Until both nodes are up and the controller sees the robots (it has discovered
            # the dynamics node), the clock moves on at a few ticks per wall second.
            def started():
                self.client.tick_clock()
                with self.client.lock:
                    return self.client.poses is not None and graph_up(self.client.status)
            wait_for(started, STARTUP, interval=0.1,
                     what='poses and a controller status on poses')
        except AssertionError:
            self.close()
            raise AssertionError('system did not start\ndynamics:\n' + self.dynamics.describe()
                                 + '\ncontroller:\n' + self.controller.describe()) from None

    @property
    def procs(self):
        return (self.dynamics, self.controller)

    def poses(self) -> np.ndarray:
        with self.client.lock:
            return self.client.poses[1].copy()

    def restart(self, dynamics: dict, controller: dict) -> None:
        """New builds or start poses for the plant, a new model for the controller (which
        plans afresh), and the robots back at their start poses."""
        if dynamics:
            self.client.set_params('dynamics_node', dynamics)
            for _ in range(2):          # applied at the dynamics node's next tick
                self.client.step(self.procs)
        assert self.client.call(Trigger, '/dynamics_node/reset', Trigger.Request()).success
        n = len(self.client.status)
        self.client.set_params('cell_controller_node', controller)
        assert self.client.run_until(lambda s: 'parameters applied' in self.controller.stderr
                                     and s.get('mode') in ('idle', 'planning'),
                                     self.client.clock_s + 60.0, n, self.procs), \
            'the controller after the restart\n' + self.controller.describe()
        self.controller_log_from = len(self.controller.stderr)

    def send_goals(self, goals: dict) -> None:
        """Publish the goals until the controller has logged taking each one: a message
        published just after its publisher matched the subscription can be lost."""
        log_from = len(self.controller.stderr)
        try:
            send_until(lambda: [self.client.goal(name, x, y) for name, (x, y) in goals.items()],
                       lambda: all(f'new goal for {name}:' in self.controller.stderr[log_from:]
                                   for name in goals), WAIT, resend_s=1.0)
        except AssertionError:
            raise AssertionError('the controller did not take the goals\n'
                                 + self.controller.describe()) from None

    def drive(self, goals: dict, t_max_s: float, modes=('reached',)) -> tuple[dict, np.ndarray]:
        """Send every goal; return the first status whose mode is one of ``modes`` after all
        goals were taken (or the last one, ``t_max_s`` simulated seconds on), and the
        poses then."""
        n = len(self.client.status)
        self.send_goals(goals)
        want = [list(goals[name]) for name in self.names]
        started = self.client.run_until(
            lambda s: [r.get('goal') for r in s.get('robots', [])] == want,
            self.client.clock_s + 60.0, n, self.procs)
        assert started is not None, ('the controller did not take the goals; last status: '
                                     + json.dumps(self.client.status[-1:])[:1000])
        self.t_goals = started['stamp_s']
        t_end = self.t_goals + t_max_s
        st = self.client.run_until(lambda s: s['mode'] in modes, t_end, n, self.procs)
        if st is None:
            st = self.client.status[-1]
        return st, self.poses()

    def failure(self, st: dict, poses, goals) -> str:
        with self.client.lock:
            recent = [(s['stamp_s'], s['mode'], s.get('forcing'),
                       [round(r['distance_to_goal_m'] * 1e6, 2) for r in s.get('robots', [])])
                      for s in self.client.status[-6:]]
            t_poses = self.client.poses[0]
        return (f'status: {json.dumps(st)[:2000]}\nposes at {t_poses:g} s: {poses.tolist()}\n'
                f'goals: {goals}\nclock {self.client.clock_s:g} s; recent statuses (t, mode, '
                f'forcing, distances um): {recent}\n'
                f'controller stderr:\n{self.controller.stderr[-3000:]}')

    def close(self):
        self.client.close()
        for p in self.procs:
            p.send_signal(signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(10.0)
            finally:
                p.__exit__()
        self._lease.__exit__(None, None, None)


def distances(poses: np.ndarray, goals: dict, names) -> np.ndarray:
    g = np.array([goals[name] for name in names])
    return np.hypot(*(poses[:, :2] - g).T)


def sizes_off_by_10_percent(builds: dict) -> dict:
    """The controller's model: every robot's size (both radii) 10% off, alternately too large
    and too small; its spring as it is."""
    base = {'radius1_m': 26e-6, 'radius2_m': 14e-6}
    out = {}
    for i, (name, build) in enumerate(builds.items()):
        f = 1.1 if i % 2 == 0 else 0.9
        out.update({f'{name}.{k}': build.get(k, base[k]) * f for k in base})
        out[f'{name}.stiffness_scale'] = build['stiffness_scale']
    return out


@pytest.fixture(scope='module')
def two_robots(tmp_path_factory):
    # The robots stop a tick or so after the controller sees them within its tolerance:
    # 1.5 um keeps that inside the 5 um the test asks for.
    sys_ = System(tmp_path_factory.mktemp('two'), TWO, TWO_STARTS, tolerance_m=1.5 * UM)
    yield sys_
    sys_.close()


@pytest.fixture(scope='module')
def three_robots(tmp_path_factory):
    # The controller reads each robot's NAME/pose here (the two-robot system: the poses).
    sys_ = System(tmp_path_factory.mktemp('three'), THREE, THREE_STARTS, tolerance_m=4 * UM,
                  pose_source='pose')
    yield sys_
    sys_.close()


# --------------------------------------------------------------------------- tests

def test_two_robots_differing_in_stiffness_reach_goals_200_um_apart(two_robots):
    assert math.dist(TWO_GOALS['r1'], TWO_GOALS['r2']) == pytest.approx(200 * UM, rel=0.02)
    st, poses = two_robots.drive(TWO_GOALS, t_max_s=3000.0)
    d = distances(poses, TWO_GOALS, two_robots.names)
    assert st['mode'] == 'reached' and np.all(d < 5 * UM), \
        two_robots.failure(st, poses, TWO_GOALS)
    assert all(r['reached'] for r in st['robots'])
    print(f'two robots: {st["stamp_s"] - two_robots.t_goals:.0f} s simulated, '
          f'distances {np.round(d / UM, 2)} um')
    wait_for(lambda: 'reached: every robot with a goal within' in two_robots.controller.stderr,
             WAIT, what='the arrival in the log')


def test_bad_goals_are_rejected_and_change_nothing(two_robots):
    sysm = two_robots
    # Good goals first (the same as the case before, if it ran: then they are unchanged).
    sysm.send_goals(TWO_GOALS)
    want = [list(TWO_GOALS[name]) for name in sysm.names]
    assert sysm.client.run_until(lambda s: [r.get('goal') for r in s.get('robots', [])] == want,
                                 sysm.client.clock_s + 60.0, 0, sysm.procs) is not None
    n = len(sysm.client.status)
    sysm.client.goal('r1', math.nan, 0.0)
    sysm.client.goal('r2', 10 * UM, 0.0, frame='map')
    wait_for(lambda: 'rejected r1/goal_pose' in sysm.controller.stderr
             and 'rejected r2/goal_pose' in sysm.controller.stderr, WAIT,
             what='the rejection warnings')
    assert "in frame 'map'" in sysm.controller.stderr
    st = sysm.client.run_until(lambda s: s.get('robots'), sysm.client.clock_s + 20.0, n,
                               sysm.procs)
    assert [r['goal'] for r in st['robots']] == [list(TWO_GOALS[name]) for name in sysm.names]


def test_identical_robots_at_one_point_sent_apart_are_infeasible_best_effort(two_robots):
    """Twins move as one: reported infeasible with the reason; the best effort (least total
    squared distance) is their goals' midpoint, so both end nearer it than they started."""
    sysm = two_robots
    start = (0.0, 0.0, 0.3)
    sysm.restart({'r2.stiffness_scale': 1.0, 'r2.initial_x_m': 0.0},
                 {'r2.stiffness_scale': 1.0})
    goals = {'r1': (60 * UM, 80 * UM), 'r2': (-40 * UM, 20 * UM)}
    st, poses = sysm.drive(goals, t_max_s=3000.0, modes=('best_effort',))
    assert st['mode'] == 'best_effort' and st['feasible'] is False, \
        sysm.failure(st, poses, goals)
    assert 'same steering ratio' in st['reason']
    assert all(not r['feasible'] and r['reason'] for r in st['robots'])
    with sysm.client.lock:
        diag = [d for d in sysm.client.diagnostics if 'infeasible' in d.message]
    assert diag and diag[-1].level == DiagnosticStatus.WARN
    assert 'same steering ratio' in diag[-1].message
    midpoint = np.mean(list(goals.values()), axis=0)
    start_d = math.dist(start[:2], midpoint)
    end_d = np.hypot(*(poses[:, :2] - midpoint).T)
    print(f'twins: best effort, {np.round(end_d / UM, 2)} um from the midpoint')
    assert np.all(end_d < 0.2 * start_d), sysm.failure(st, poses, goals)


def test_three_robots_differing_in_radii_and_stiffness_reach_their_goals(three_robots):
    st, poses = three_robots.drive(THREE_GOALS, t_max_s=4000.0)
    d = distances(poses, THREE_GOALS, three_robots.names)
    print(f'three robots: {st["stamp_s"] - three_robots.t_goals:.0f} s simulated, '
          f'distances {np.round(d / UM, 2)} um')
    assert st['mode'] == 'reached' and np.all(d < 10 * UM), \
        three_robots.failure(st, poses, THREE_GOALS)


def test_thermal_noise_and_a_model_10_percent_off_still_reach_the_goals(three_robots):
    """Re-planning from the measured poses brings every robot within 10 um although the plant
    is at room temperature (about 4 um of diffusion over the run; a 50 ms noise grid, far
    below the robots' turning times) and the controller's model of every robot's size is 10%
    off (a spring 10% off is closed in-process in test_ensemble.py)."""
    sysm = three_robots
    sysm.restart({'temperature_k': 293.0, 'noise_seed': 7, 'noise_step_s': 0.05},
                 sizes_off_by_10_percent(THREE))
    st, poses = sysm.drive(THREE_GOALS, t_max_s=4000.0)
    d = distances(poses, THREE_GOALS, sysm.names)
    print(f'sizes 10% off, 293 K: {st["stamp_s"] - sysm.t_goals:.0f} s simulated, '
          f'distances {np.round(d / UM, 2)} um')
    assert st['mode'] == 'reached' and np.all(d < 10 * UM), \
        sysm.failure(st, poses, THREE_GOALS)


def test_help_needs_no_ros_graph():
    out = subprocess.run([_exe('cell_controller_node'), '--help'], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0
    for name in ('robots', 'pose_source', 'goal_tolerance_m', 'planning_budget_s'):
        assert name in out.stdout


def test_a_rod_robot_in_the_model_is_a_one_line_error():
    with domain_id_lease() as domain:
        with Proc([_exe('cell_controller_node'), '--ros-args', '-p', 'robots:=[r1, r2]',
                   '-p', 'r2.robot_type:=rod'], env=ros_env(domain)) as p:
            assert p.wait(60) == 2, p.describe()
            assert 'robot r2: ensemble planning models spring robots only' in p.stderr
            assert 'Traceback' not in p.stderr


def test_a_params_file_gives_the_controller_its_nested_model(tmp_path):
    """The shared schema reads the controller's section (nested names and all) like the
    dynamics node's: the recorder and the demo read run configurations this way."""
    from bd_ros.config import load_params_file
    path = write_params(tmp_path / 'p.yaml', {'cell_controller_node': {
        'robots': ['r1', 'r2'], 'radius1_m': 25e-6, 'r2.stiffness_scale': 2.0}})
    values = load_params_file(str(path), 'cell_controller_node')
    assert values['r1.radius1_m'] == 25e-6 and values['r2.stiffness_scale'] == 2.0
    assert values['r1.stiffness_scale'] == 1.0
    bad = write_params(tmp_path / 'bad.yaml', {'cell_controller_node': {
        'robots': ['r1'], 'r9.radius1_m': 25e-6}})
    with pytest.raises(ValueError, match="unknown robot 'r9'"):
        load_params_file(str(bad), 'cell_controller_node')
