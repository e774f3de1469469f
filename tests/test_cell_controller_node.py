"""The cell controller node in closed loop with the real dynamics node simulating a fluid cell.

Both nodes run as their own processes through the installed console scripts, on a leased
``ROS_DOMAIN_ID`` with loopback discovery: the dynamics node owns ``/clock`` (``publish_clock``)
at a real-time factor of 1000 (or 100), with ``lockstep`` or without, and the controller runs on
it (``use_sim_time``). The controller sends its plans as forcing schedules and re-plans from
the poses at each schedule's end; in lockstep, time waits there for the next plan.

A client node in the pytest process publishes the goals (``goals``, every robot's at once) and
records the cell's ``poses``: every distance is measured from those poses (the plant's), never
taken from the controller's status. Lockstep runs are also compared with the same loop run in
this process (:class:`~bd_ros.core.loops.ensemble_loop.ScheduleLoop`: no DDS, no clock), and with
each other at other real-time factors.

The robots are three times as heavy as the shipped build (nine times as fast, a ninth of the
simulated time per case; the model stays valid), each case in fresh processes.
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray, Vector3Stamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from bd_ros import conversions as conv
from bd_ros.config import load_params_file
from bd_ros.core.loops.cell_controller import planner_from_values
from bd_ros.core.loops.ensemble_loop import ScheduleLoop
from ros_helpers import (Proc, RosClient, console_script, domain_id_lease, ros_env, send_until,
                         wait_for)

pytestmark = pytest.mark.timeout(240)
#: The three-robot cases: a second xdist group, so that the other worker runs them beside the
#: rest of this file (every case starts its own processes: nothing is shared between them).
THREE_ROBOT_GROUP = pytest.mark.xdist_group('test_cell_controller_node_b')

UM = 1e-6
STARTUP = 40.0         # s wall: imports and discovery on a loaded 2-core machine
WAIT = 15.0            # s wall: anything once the graph is up
#: Three times the shipped excess mass.
MASS_KG = 2.4e-11
#: The dynamics node ticks once per simulated second; the controller's retry period is 1 s.
UPDATE_HZ = 1.0
CONTROL_HZ = 1.0
HORIZON_S = 10.0

#: The builds of the robots (nested parameters) and where they start.
TWO = {'r1': {'stiffness_scale': 1.0}, 'r2': {'stiffness_scale': 2.0}}
TWO_STARTS = {'r1': (0.0, 0.0, 0.3), 'r2': (50 * UM, 0.0, 0.3)}
#: About 300 um apart, in different directions from the starts.
TWO_GOALS = {'r1': (110 * UM, 130 * UM), 'r2': (-60 * UM, -110 * UM)}
THREE = {'r1': {'stiffness_scale': 1.0},
         'r2': {'radius1_m': 24e-6, 'radius2_m': 16e-6, 'stiffness_scale': 2.0},
         'r3': {'radius1_m': 28e-6, 'radius2_m': 12e-6, 'stiffness_scale': 0.5}}
THREE_STARTS = {'r1': (0.0, 0.0, 0.3), 'r2': (50 * UM, 0.0, 1.0), 'r3': (0.0, 50 * UM, -0.5)}
THREE_GOALS = {'r1': (120 * UM, 0.0), 'r2': (-60 * UM, 80 * UM), 'r3': (20 * UM, -100 * UM)}


_exe = console_script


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
                if isinstance(v, float) and 'e' in text and '.' not in text:
                    text = text.replace('e', '.0e')     # YAML reads 4e-06 as a string
            lines.append(f'    {k}: {text}')
    path.write_text('\n'.join(lines) + '\n')
    return path


def node_params(builds: dict, starts: dict, tolerance_m: float, factor: float,
                lockstep: bool, pose_source: str = 'poses', plant: dict | None = None,
                model: dict | None = None) -> tuple[dict, dict]:
    """The two nodes' parameters (``plant``: more for the dynamics node; ``model``: the
    controller's nested model, default the true builds)."""
    names = list(builds)
    dyn = {'robots': names, 'excess_mass_kg': MASS_KG, 'update_rate_hz': UPDATE_HZ,
           'publish_clock': True, 'real_time_factor': factor, 'lockstep': lockstep,
           'lockstep_timeout_s': 30.0, 'marker_rate_hz': 0.0, 'path_rate_hz': 0.0,
           'robot_topics': pose_source == 'pose', 'diagnostics_rate_hz': 1.0,
           **_nested(builds, starts), **(plant or {})}
    ctl = {'use_sim_time': True, 'robots': names, 'excess_mass_kg': MASS_KG,
           'control_rate_hz': CONTROL_HZ, 'goal_tolerance_m': tolerance_m,
           'pose_source': pose_source, 'schedule_horizon_s': HORIZON_S,
           **(model if model is not None else _nested(builds))}
    return dyn, ctl


def in_process(tmp: Path, dyn: dict, ctl: dict, goals: dict, t_max_s: float):
    """The same closed loop in this process, from the same parameter file: the reference of
    the lockstep runs."""
    tmp.mkdir(parents=True, exist_ok=True)
    path = str(write_params(tmp / 'in_process.yaml', {'dynamics_node': dyn,
                                                      'cell_controller_node': ctl}))
    loop = ScheduleLoop(load_params_file(path, 'dynamics_node'),
                        planner_from_values(load_params_file(path, 'cell_controller_node')),
                        HORIZON_S, 1.0 / CONTROL_HZ)
    return loop.run([goals[n] for n in dyn['robots']], t_max_s)


class Client(RosClient):
    """The test's node (:class:`ros_helpers.RosClient`): records the cell's poses and the
    controller's status, publishes goals."""

    def __init__(self, domain_id: int):
        super().__init__(domain_id, 'test_cell_client', wait_s=WAIT)
        #: Every received ``poses``: stamp (ns) -> (N, 3).
        self.poses: dict[int, np.ndarray] = {}
        self.latest_ns: int | None = None
        self.status: list[dict] = []
        self.diagnostics: list = []         # the cell controller's statuses
        self.applied: list[tuple[int, tuple]] = []     # forcing_applied: (t ns, forcing)
        with self.lock:
            self.node.create_subscription(
                Vector3Stamped, 'forcing_applied',
                lambda m: self.applied.append(conv.forcing_applied_from_msg(m)),
                QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL))
            self.node.create_subscription(PoseArray, 'poses', self._on_poses, 1000)
            self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)
            self.node.create_subscription(String, 'cell_controller_node/status',
                                          self._on_status, 1000)
        self.publisher('goals', PoseArray)     # discovered while the nodes start

    def _on_poses(self, msg):
        poses = np.array(conv.pose_array_from_msg(msg))
        stamp = conv.stamp_from_msg(msg.header.stamp)
        with self.lock:
            self.poses[stamp] = poses
            self.latest_ns = stamp

    def _on_status(self, msg):
        with self.lock:
            self.status.append(json.loads(msg.data))

    def _on_diag(self, msg):
        with self.lock:
            self.diagnostics += [st for st in msg.status if st.name.endswith('cell controller')]

    def send_goals(self, names, goals: dict, frame: str = 'odom') -> None:
        """Publish one goal per robot of ``names``, once the controller subscribes."""
        self.pub('goals', conv.pose_array_to_msg(
            [(goals[n][0], goals[n][1], 0.0) for n in names], 0, frame))


class System:
    """A cell in the dynamics node, the cell controller and a client on one leased domain."""

    def __init__(self, tmp: Path, dyn: dict, ctl: dict):
        self.names = list(dyn['robots'])
        tmp.mkdir(parents=True, exist_ok=True)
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
            # Up once the controller reports on poses (it has discovered the dynamics node).
            wait_for(lambda: self.client.latest_ns is not None and self.client.status
                     and self.client.status[-1].get('mode') == 'idle', STARTUP,
                     what='poses and an idle controller status')
        except AssertionError:
            self.close()
            raise AssertionError('system did not start\ndynamics:\n' + self.dynamics.describe()
                                 + '\ncontroller:\n' + self.controller.describe()) from None

    @property
    def procs(self):
        return (self.dynamics, self.controller)

    def check_alive(self) -> None:
        for p in self.procs:
            if p.popen.poll() is not None:
                raise AssertionError(f'{p.args[0]} exited\n{p.describe()}')

    def send_goals(self, goals: dict, timeout_s: float = WAIT) -> int:
        """Publish the goals until a status shows them (``timeout_s``: the first status comes
        after the first plan); the index of that status."""
        want = [list(goals[name]) for name in self.names]

        def taken():
            with self.client.lock:
                for k, s in enumerate(self.client.status):
                    if [r.get('goal') for r in s.get('robots', [])] == want:
                        return k + 1
            return None
        try:
            return send_until(lambda: self.client.send_goals(self.names, goals), taken,
                              timeout_s, resend_s=2.0, what='the controller taking the goals') - 1
        except AssertionError:
            raise AssertionError('the controller did not take the goals\n'
                                 + self.controller.describe()) from None

    def plans_under_way(self, goals: dict, n: int = 2) -> None:
        """Send the goals and wait until ``n`` plans for them are under way."""
        k = self.send_goals(goals)
        wait_for(lambda: len([s for s in self.client.status[k:]
                              if s.get('mode') == 'planning']) >= n, WAIT,
                 what=f'{n} plans under way')

    def drive(self, goals: dict, t_max_s: float, modes=('reached',),
              wall_s: float = 150.0, first_plan_s: float = WAIT) -> tuple[dict, np.ndarray]:
        """Send every goal; return the first status whose mode is one of ``modes`` (or the
        last, once the schedules have run ``t_max_s`` simulated seconds, or ``wall_s`` have
        passed) and the poses it was made from. Without lockstep most simulated time passes
        between the schedules, with the robots stopped: the schedules' time is what counts."""
        k = self.send_goals(goals, first_plan_s)
        deadline = time.monotonic() + wall_s
        while True:
            with self.client.lock:
                done = [s for s in self.client.status[k:] if s.get('mode') in modes]
                ran = self.client.status[-1].get('scheduled_time_s', 0.0)
            if done or ran > t_max_s or time.monotonic() > deadline:
                break
            self.check_alive()
            time.sleep(0.05)
        st = done[0] if done else self.client.status[-1]
        return st, self.poses_at(st['stamp_s'])

    def poses_at(self, stamp_s: float) -> np.ndarray:
        ns = int(round(stamp_s * 1e9))
        wait_for(lambda: ns in self.client.poses, WAIT, what=f'poses stamped {stamp_s} s')
        with self.client.lock:
            return self.client.poses[ns].copy()

    def failure(self, st: dict, poses, goals) -> str:
        with self.client.lock:
            recent = [(s['stamp_s'], s['mode'], s.get('forcing'),
                       [round(r['distance_to_goal_m'] * 1e6, 2) for r in s.get('robots', [])])
                      for s in self.client.status[-6:]]
        return (f'status: {json.dumps(st)[:2000]}\nposes: {poses.tolist()}\ngoals: {goals}\n'
                f'recent statuses (t, mode, forcing, distances um): {recent}\n'
                f'controller stderr:\n{self.controller.stderr[-3000:]}\n'
                f'dynamics stderr:\n{self.dynamics.stderr[-2000:]}')

    def close(self):
        self.client.close()
        for p in self.procs:
            p.send_signal(signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(30.0)        # a loaded machine: a plan under way finishes first
            finally:
                p.__exit__()
        self._lease.__exit__(None, None, None)


def run_case(tmp: Path, dyn: dict, ctl: dict, goals: dict, t_max_s: float,
             modes=('reached',), first_plan_s: float = WAIT) -> tuple[dict, np.ndarray, System]:
    sysm = System(tmp, dyn, ctl)
    try:
        st, poses = sysm.drive(goals, t_max_s, modes, first_plan_s=first_plan_s)
    finally:
        sysm.close()
    return st, poses, sysm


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


# --------------------------------------------------------------------------- tests

def test_two_robots_in_lockstep_end_where_the_in_process_loop_does_at_every_factor(tmp_path):
    """Lockstep twice at 1000x and once at 100x (a 10 s schedule lasts 10 ms of wall time at
    the one, 100 ms at the other; at both, time waits at its end for the plan made from the
    poses there), the three systems side by side on one machine (each slowed by the others
    and by the loop in this process): the same final positions to 1e-9 m, and the
    same as the loop in this process; every robot within its 1.5 um tolerance (the issue asks
    for 5 um) at the first status that says so, measured on the poses it was made from."""
    from concurrent.futures import ThreadPoolExecutor
    assert math.dist(TWO_GOALS['r1'], TWO_GOALS['r2']) == pytest.approx(300 * UM, rel=0.03)
    factors = (1000.0, 1000.0, 100.0)
    params = [node_params(TWO, TWO_STARTS, 1.5 * UM, f, lockstep=True) for f in factors]
    with ThreadPoolExecutor(len(factors)) as pool:
        runs = [pool.submit(run_case, tmp_path / f'run{k}', dyn, ctl, TWO_GOALS, 3000.0)
                for k, (dyn, ctl) in enumerate(params)]
        ref = in_process(tmp_path, *params[0], TWO_GOALS, 3000.0)
        runs = [r.result() for r in runs]
    assert ref.reached, ref.status
    for k, (factor, (st, poses, sysm)) in enumerate(zip(factors, runs)):
        assert st['mode'] == 'reached', sysm.failure(st, poses, TWO_GOALS)
        assert np.all(distances(poses, TWO_GOALS, sysm.names) <= 1.5 * UM)
        np.testing.assert_allclose(poses[:, :2], ref.poses[:, :2], rtol=0, atol=1e-9,
                                   err_msg=f'factor {factor:g}, run {k}')
        assert st['scheduled_time_s'] == pytest.approx(ref.time_s, abs=1e-6)
        assert 'start passed' not in sysm.dynamics.stderr


def test_two_robots_without_lockstep_at_1000x_still_arrive(tmp_path):
    dyn, ctl = node_params(TWO, TWO_STARTS, 1.5 * UM, 1000.0, lockstep=False)
    st, poses, sysm = run_case(tmp_path, dyn, ctl, TWO_GOALS, 3000.0)
    d = distances(poses, TWO_GOALS, sysm.names)
    assert st['mode'] == 'reached' and np.all(d <= 1.5 * UM), sysm.failure(st, poses, TWO_GOALS)
    wait_for(lambda: 'reached: every robot with a goal within' in sysm.controller.stderr,
             WAIT, what='the arrival in the log')


@THREE_ROBOT_GROUP
@pytest.mark.parametrize('lockstep', [True, False], ids=['lockstep', 'free'])
def test_three_robots_of_different_build_reach_their_goals_at_1000x(tmp_path, lockstep):
    """Within the 4 um tolerance (the issue asks for 10 um) on the poses of the first status
    that says so; the status calls every goal feasible all along (the search's misses are
    reported as such, with the robots' names)."""
    # The free run reads each robot's NAME/pose; the lockstep run the cell's poses, as the
    # in-process loop it is compared with does.
    dyn, ctl = node_params(THREE, THREE_STARTS, 4 * UM, 1000.0, lockstep=lockstep,
                           pose_source='poses' if lockstep else 'pose')
    st, poses, sysm = run_case(tmp_path, dyn, ctl, THREE_GOALS, 3000.0)
    d = distances(poses, THREE_GOALS, sysm.names)
    assert st['mode'] == 'reached' and np.all(d <= 4 * UM), \
        sysm.failure(st, poses, THREE_GOALS)
    planning = [s for s in sysm.client.status if s.get('mode') == 'planning']
    assert planning and all(s['feasible'] is True for s in planning)
    for s in planning:
        assert not s['search'] or 'robot r' in s['search']
    if lockstep:
        # The same schedules executed by the same tick: the same positions to 1e-9 m (the
        # issue's bound; the runs measured here agree to the last bit).
        ref = in_process(tmp_path, dyn, ctl, THREE_GOALS, 3000.0)
        print('node - in-process:', np.abs(poses[:, :2] - ref.poses[:, :2]).max(), 'm')
        np.testing.assert_allclose(poses[:, :2], ref.poses[:, :2], rtol=0, atol=1e-9)


@THREE_ROBOT_GROUP
def test_thermal_noise_and_a_model_10_percent_off_still_reach_the_goals(tmp_path):
    """Re-planning from the measured poses brings every robot within the 4 um tolerance (on
    the poses of the first status that says so) although the plant
    is at room temperature (a 50 ms noise grid, far below the robots' turning times) and the
    controller's model of every robot's size is 10% off (a spring 10% off is closed
    in-process in test_ensemble.py)."""
    dyn, ctl = node_params(THREE, THREE_STARTS, 4 * UM, 1000.0, lockstep=True,
                           plant={'temperature_k': 293.0, 'noise_seed': 7,
                                  'noise_step_s': 0.05},
                           model=sizes_off_by_10_percent(THREE))
    st, poses, sysm = run_case(tmp_path, dyn, ctl, THREE_GOALS, 3000.0)
    d = distances(poses, THREE_GOALS, sysm.names)
    assert st['mode'] == 'reached' and np.all(d <= 4 * UM), \
        sysm.failure(st, poses, THREE_GOALS)
    # Every plan, the first included, started at the poses it was made from (time stood still
    # there while it was made), however long it took: with noise on, a later start would
    # begin from where the robots had diffused to since.
    with sysm.client.lock:
        plans = [s for s in sysm.client.status if s.get('mode') == 'planning']
        starts = {t for t, _ in sysm.client.applied}
    assert plans
    late = [s['stamp_s'] for s in plans if int(round(s['stamp_s'] * 1e9)) not in starts]
    assert not late, (late, sorted(starts)[:10])


def test_goals_changed_mid_schedule_are_planned_from_where_time_stood_still(tmp_path):
    """New goals while a schedule runs (lockstep, 1000x): the controller stops the robots
    first, and the plan for the new goals starts at exactly the poses it was made from, not
    where the old schedule had taken them by the time the plan was ready."""
    dyn, ctl = node_params(TWO, TWO_STARTS, 1.5 * UM, 1000.0, lockstep=True)
    sysm = System(tmp_path, dyn, ctl)
    try:
        sysm.plans_under_way(TWO_GOALS)
        # Goals halfway back, sent at once: a 10 s schedule is 10 ms of wall time here, and
        # most sends land inside one (one landing while time waits between two is planned
        # at once from there, and passes either way).
        new = {n: (g[0] / 2, g[1] / 2) for n, g in TWO_GOALS.items()}
        k2 = sysm.send_goals(new)
        first = sysm.client.status[k2]
        assert first['mode'] == 'planning', first
        stamp_ns = int(round(first['stamp_s'] * 1e9))

        def started():
            with sysm.client.lock:
                return [t for t, _ in sysm.client.applied if t >= stamp_ns][:1]
        assert wait_for(started, WAIT, what='the new plan started') == [stamp_ns]
    finally:
        sysm.close()


def test_a_killed_controller_leaves_the_robots_within_one_horizon(tmp_path):
    """SIGKILL mid-run (no lockstep, 100x): each robot moves less afterwards than one
    schedule horizon at the top speed the bounds allow, and the dynamics node says the
    schedule ran out."""
    dyn, ctl = node_params(THREE, THREE_STARTS, 4 * UM, 100.0, lockstep=False)
    sysm = System(tmp_path, dyn, ctl)
    try:
        sysm.plans_under_way(THREE_GOALS)
        sysm.controller.send_signal(signal.SIGKILL)
        with sysm.client.lock:
            at_kill = sysm.client.poses[sysm.client.latest_ns].copy()
            t_kill = sysm.client.latest_ns
        wait_for(lambda: 'forcing schedule ran out' in sysm.dynamics.stderr, WAIT,
                 what='the dynamics node saying the schedule ran out')
        wait_for(lambda: sysm.client.latest_ns > t_kill + 3 * HORIZON_S * 1e9, WAIT,
                 what='time going on')
        with sysm.client.lock:
            after = sysm.client.poses[sysm.client.latest_ns].copy()
    finally:
        sysm.close()
    planner = planner_from_values(load_params_file(
        str(write_params(tmp_path / 'model.yaml', {'cell_controller_node': ctl})),
        'cell_controller_node'))
    top_speed = np.nanmax(np.hypot(planner.dict_velocity[..., 0],
                                   planner.dict_velocity[..., 1]), axis=0)
    moved = np.hypot(*(after[:, :2] - at_kill[:, :2]).T)
    assert np.all(moved < HORIZON_S * top_speed), (moved, HORIZON_S * top_speed)


def test_bad_goals_are_rejected_and_change_nothing(tmp_path):
    dyn, ctl = node_params(TWO, TWO_STARTS, 1.5 * UM, 1000.0, lockstep=True)
    sysm = System(tmp_path, dyn, ctl)
    try:
        sysm.send_goals(TWO_GOALS)
        sysm.client.send_goals(sysm.names, {'r1': (math.nan, 0.0), 'r2': (0.0, 0.0)})
        sysm.client.send_goals(sysm.names, TWO_GOALS, frame='map')
        sysm.client.pub('goals', conv.pose_array_to_msg([(0.0, 0.0, 0.0)], 0, 'odom'))
        wait_for(lambda: sysm.controller.stderr.count('rejected goals') >= 3, WAIT,
                 what='the rejection warnings')
        assert "in frame 'map'" in sysm.controller.stderr
        assert '1 poses, but robots names 2' in sysm.controller.stderr
        n = len(sysm.client.status)
        wait_for(lambda: len(sysm.client.status) > n + 1, WAIT, what='more statuses')
        assert [r['goal'] for r in sysm.client.status[-1]['robots']] == \
            [list(TWO_GOALS[name]) for name in sysm.names]
    finally:
        sysm.close()


def test_identical_robots_at_one_point_sent_apart_are_infeasible_best_effort(tmp_path):
    """Twins move as one: reported infeasible with the reason; the best effort (least total
    squared distance) is their goals' midpoint, so both end nearer it than they started."""
    twins = {'r1': {'stiffness_scale': 1.0}, 'r2': {'stiffness_scale': 1.0}}
    start = (0.0, 0.0, 0.3)
    goals = {'r1': (60 * UM, 80 * UM), 'r2': (-40 * UM, 20 * UM)}
    dyn, ctl = node_params(twins, {'r1': start, 'r2': start}, 1.5 * UM, 1000.0,
                           lockstep=True)
    st, poses, sysm = run_case(tmp_path, dyn, ctl, goals, 3000.0, modes=('best_effort',))
    assert st['mode'] == 'best_effort' and st['feasible'] is False, \
        sysm.failure(st, poses, goals)
    assert 'same steering ratio' in st['reason'] and 'robots r1 and r2' in st['reason']
    assert all(not r['feasible'] and r['reason'] for r in st['robots'])
    with sysm.client.lock:
        diag = [d for d in sysm.client.diagnostics if 'infeasible' in d.message]
    assert diag and diag[-1].level == DiagnosticStatus.WARN
    assert 'same steering ratio' in diag[-1].message
    midpoint = np.mean(list(goals.values()), axis=0)
    start_d = math.dist(start[:2], midpoint)
    end_d = np.hypot(*(poses[:, :2] - midpoint).T)
    assert np.all(end_d < 0.2 * start_d), sysm.failure(st, poses, goals)


def test_help_needs_no_ros_graph():
    out = subprocess.run([_exe('cell_controller_node'), '--help'], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0
    for name in ('robots', 'pose_source', 'goal_tolerance_m', 'planning_candidates',
                 'schedule_horizon_s'):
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


TEN_ROBOTS = Path(__file__).resolve().parent.parent / 'config' / 'cell_ten.yaml'
TEN_GOALS = TEN_ROBOTS.with_name('cell_ten_goals.yaml')


def _section(path: Path, node: str) -> dict:
    """A node's section of a shipped params file as written (not filled with defaults),
    nested robots dotted as ROS names them."""
    from bd_ros.config import _flatten, read_yaml
    doc = read_yaml(str(path))
    return _flatten(next(v['ros__parameters'] for k, v in doc.items() if k.endswith(node)))


@pytest.mark.xdist_group('test_cell_controller_node_ten')
@pytest.mark.timeout(180)
def test_the_shipped_ten_robot_cell_reaches_its_goals_through_the_nodes(tmp_path):
    """config/cell_ten.yaml as shipped (ten robots of different build, one forcing) and its
    goals (config/cell_ten_goals.yaml, 0.46 to 0.98 mm away), both nodes in lockstep at 1000x:
    every robot within the 5 um goal tolerance on the poses of the first status that says so,
    every goal called feasible all along."""
    import yaml
    dyn = dict(_section(TEN_ROBOTS, 'dynamics_node'), publish_clock=True,
               real_time_factor=1000.0, lockstep=True, lockstep_timeout_s=30.0,
               marker_rate_hz=0.0, path_rate_hz=0.0)
    ctl = dict(_section(TEN_ROBOTS, 'cell_controller_node'), use_sim_time=True)
    goals = {name: tuple(g) for name, g in yaml.safe_load(TEN_GOALS.read_text()).items()}
    tolerance = ctl['goal_tolerance_m']
    assert len(goals) == 10 and tolerance == pytest.approx(5 * UM)
    # The first plan of ten robots takes seconds (a loaded machine: tens).
    st, poses, sysm = run_case(tmp_path, dyn, ctl, goals, 30000.0, first_plan_s=60.0)
    d = distances(poses, goals, sysm.names)
    assert st['mode'] == 'reached' and np.all(d <= tolerance), sysm.failure(st, poses, goals)
    planning = [s for s in sysm.client.status if s.get('mode') == 'planning']
    assert planning and all(s['feasible'] is True for s in planning)
    print(f'ten robots: {st["scheduled_time_s"]:.0f} simulated s, errors (um): '
          f'{np.round(d * 1e6, 2).tolist()}')
