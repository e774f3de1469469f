"""The heading controller node in closed loop with the real dynamics node.

Both nodes run as their own processes through the installed console scripts (what ``ros2 run
bd_ros <node>`` starts), on a ``ROS_DOMAIN_ID`` leased for the run, with loopback discovery. The
dynamics node owns ``/clock`` (``publish_clock``) and the controller runs with ``use_sim_time``,
both in ``lockstep`` (see LOCKSTEP_RTF): the loop is the same update for update whatever the
machine's load, and runs as fast as the controller's updates go. A client node in the pytest process publishes goals and records
the poses the dynamics node publishes: every judgement (direction of travel, settling time, yaw,
arrival) is made from those poses, never from what the controller says about itself. Settling
times are counted in the plant's own time constant (``test_controller.plant_time_constant``,
from the dynamics node's robot parameters), not in the one the controller reports from its
model, which is wrong on purpose in the mismatch test.
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, Vector3Stamped  # noqa: E402
from std_msgs.msg import Float64, String  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from bd_ros import conversions as conv  # noqa: E402
from bd_ros.config import CONTROLLER_PARAMS, ROBOT_PARAMS, defaults, robot_from_values  # noqa: E402
from bd_ros.core.model.angles import wrap_angle  # noqa: E402
from bd_ros.nodes.heading_controller_node import make_steering  # noqa: E402
from bd_ros.nodes.qos import FORCING_APPLIED_QOS  # noqa: E402
from ros_helpers import (Proc, RosClient, console_script, domain_id_lease,  # noqa: E402
                         harmonic_trend, ros_env, send_until, wait_for)
from test_controller import plant_time_constant  # noqa: E402

DEG = math.pi / 180
STARTUP = 30.0         # s wall: imports and discovery on a loaded 2-core machine
WAIT = 10.0            # s wall: anything once the graph is up
#: The loop runs in lockstep (``lockstep`` on both nodes): each control update commands one
#: control period, the dynamics node stops time at its end and publishes the pose there, the
#: controller's next update is made from it. So the loop is the one a real-time run has,
#: update for update, at any real-time factor and whatever the machine's load: the factor is
#: only the most simulated time runs (the controller's updates pace it, a few hundred a wall
#: second). A run paced in wall time instead (``lockstep=False``: the tracked pose, which
#: comes after the schedule's end) runs at WALL_PACED_RTF: the node skips ticks (jumps its
#: clock) when it cannot keep up, so the rate is chosen for ~60 dynamics ticks and ~25
#: control ticks per wall second.
LOCKSTEP_RTF = 1000.0
WALL_PACED_RTF = {'averaged': 12.0, 'full': 5.0}
#: Simulated seconds per wall second a lockstep run is given at least (its timeouts).
LOCKSTEP_MIN_RATE = 2.0
#: Pose rate: the full model wobbles at the forcing frequency (20 Hz), which the controller
#: fits out from poses at phases spread over its period (12.5 Hz, or any irregular rate).
UPDATE_HZ = {'averaged': 5.0, 'full': 12.5}
#: Control rate: 25 updates per time constant of the default robot's states (~10 s).
CONTROL_HZ = 2.5


_exe = console_script


def _yaml_value(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, str):
        return v
    return repr(v)


def write_params(path: Path, dynamics: dict, controller: dict) -> Path:
    """A ``--params-file`` with a section per node."""
    lines = []
    for node, params in (('dynamics_node', dynamics), ('heading_controller_node', controller)):
        lines += [f'{node}:', '  ros__parameters:']
        lines += [f'    {k}: {_yaml_value(v)}' for k, v in params.items()]
    path.write_text('\n'.join(lines) + '\n')
    return path


# --------------------------------------------------------------------------- the client

class Client(RosClient):
    """The test's node (:class:`ros_helpers.RosClient`): records poses, status, forcing;
    publishes goals."""

    def __init__(self, domain_id: int):
        super().__init__(domain_id, 'test_heading_client', wait_s=WAIT)
        self.poses: list[tuple[float, float, float, float]] = []   # (t_s, x, y, yaw)
        self.status: list[dict] = []
        self.forcing: list[tuple[float, ...]] = []
        self.diagnostics: list = []
        self.applied: list[tuple[float, tuple]] = []    # (t_s, forcing) as it took effect
        with self.lock:
            self.node.create_subscription(Vector3Stamped, 'forcing_applied', self._on_applied,
                                          FORCING_APPLIED_QOS)
            self.node.create_subscription(PoseStamped, 'pose', self._on_pose, 1000)
            self.node.create_subscription(String, 'heading_controller_node/status',
                                          self._on_status, 1000)
            self.node.create_subscription(JointTrajectory, 'forcing_schedule',
                                          self._on_forcing, 1000)
            self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)

    def _on_pose(self, msg):
        x, y, yaw = conv.pose_stamped_from_msg(msg)
        with self.lock:
            self.poses.append((conv.stamp_from_msg(msg.header.stamp) * 1e-9, x, y, yaw))

    def _on_status(self, msg):
        with self.lock:
            self.status.append(json.loads(msg.data))

    def _on_forcing(self, msg):
        # Each command is a one-segment schedule: its first point's (a, b, third).
        with self.lock:
            self.forcing.append(tuple(msg.points[0].positions))

    def _on_applied(self, msg):
        t_ns, forcing = conv.forcing_applied_from_msg(msg)
        with self.lock:
            self.applied.append((t_ns * 1e-9, tuple(forcing)))

    def _on_diag(self, msg):
        with self.lock:
            self.diagnostics.append(msg)

    def sim_now(self) -> float:
        with self.lock:
            return self.poses[-1][0] if self.poses else 0.0

    def pose_array(self, t0: float, t1: float = math.inf) -> np.ndarray:
        with self.lock:
            rows = [p for p in self.poses if t0 <= p[0] <= t1]
        return np.array(rows).reshape(-1, 4)

    def wait_status(self, pred, timeout: float = WAIT, what: str = 'status',
                    since: int = 0) -> dict:
        """The first status (from index ``since``) satisfying ``pred``."""
        return wait_for(lambda: self.find_status(pred, since), timeout, what=what)

    def find_status(self, pred, since: int = 0) -> dict | None:
        """The first status received so far (from index ``since``) satisfying ``pred``."""
        with self.lock:
            for s in self.status[since:]:
                if pred(s):
                    return s
        return None

    def wait_sim_time(self, t: float, timeout: float, procs=()) -> None:
        def reached():
            for p in procs:
                if p.popen.poll() is not None:
                    raise AssertionError(f'{p.args[0]} exited\n{p.describe()}')
            return self.sim_now() >= t
        wait_for(reached, timeout, interval=0.05, what=f'simulated time {t:.1f} s')


# --------------------------------------------------------------------------- the system

class System:
    """The dynamics node, the controller and a client on one leased domain."""

    def __init__(self, tmp: Path, model: str = 'averaged', controller: dict | None = None,
                 dynamics: dict | None = None, lockstep: bool = True):
        self.model = model
        self.lockstep = lockstep
        dyn = {'model': model, 'forcing_a_m_s2': 0.0, 'forcing_b_m_s2': 0.0,
               'update_rate_hz': UPDATE_HZ[model], 'publish_clock': True,
               'real_time_factor': LOCKSTEP_RTF if lockstep else WALL_PACED_RTF[model],
               'lockstep': lockstep, 'lockstep_timeout_s': 30.0,
               'marker_rate_hz': 0.0, 'path_rate_hz': 0.0, 'diagnostics_rate_hz': 0.5}
        dyn.update(dynamics or {})
        ctl = {'use_sim_time': True, 'control_rate_hz': CONTROL_HZ, 'lockstep': lockstep}
        ctl.update(controller or {})
        # The plant (the dynamics node's robot) and the bounds the controller steers within.
        robot_names = {p.name for p in ROBOT_PARAMS}
        self.plant = robot_from_values({**defaults(ROBOT_PARAMS),
                                        **{k: v for k, v in dyn.items() if k in robot_names}})
        ctl_names = {p.name for p in CONTROLLER_PARAMS}
        self.bounds = make_steering({**defaults(CONTROLLER_PARAMS),
                                     **{k: v for k, v in ctl.items() if k in ctl_names}}).bounds
        self.params_file = write_params(tmp / f'params_{model}.yaml', dyn, ctl)
        self._lease = domain_id_lease()
        self.domain = self._lease.__enter__()
        env = ros_env(self.domain)
        args = ['--ros-args', '--params-file', str(self.params_file)]
        self.dynamics = Proc([_exe('dynamics_node'), *args], env=env)
        self.controller = Proc([_exe('heading_controller_node'), *args], env=env)
        self.client = Client(self.domain)
        try:
            # In lockstep time stays at the start until the first goal's schedule: the
            # dynamics node repeats its pose there, the controller reports once.
            few = 0 if lockstep else (5, 2)
            wait_for(lambda: len(self.client.poses) > (few and few[0])
                     and len(self.client.status) > (few and few[1]),
                     STARTUP, what='poses and controller status')
        except AssertionError:
            self.close()
            raise AssertionError('system did not start\ndynamics:\n' + self.dynamics.describe()
                                 + '\ncontroller:\n' + self.controller.describe()) from None

    def effect_time(self, status: dict) -> float:
        """When the command of a goal's first status took effect [s, simulated]: the
        dynamics node's ``forcing_applied`` of it. In lockstep that is the status's own stamp
        (time waits there for the command; before the first, the controller's hold stopped
        it there), which the callers check."""
        forcing = tuple(status['forcing'])

        def applied():
            with self.client.lock:
                return next((t for t, f in self.client.applied
                             if t >= status['stamp_s'] - 1e-9 and f == forcing), None)
        return wait_for(applied, WAIT, what=f'forcing_applied of {forcing}')

    def plant_tau(self, goal_kind: str, goal_rad: float) -> float:
        """The plant's own time constant [s] for a goal (independent of the controller)."""
        return plant_time_constant(self.plant, self.bounds, goal_kind, goal_rad)

    @property
    def procs(self):
        return (self.dynamics, self.controller)

    #: Wall seconds between two sends of a goal the controller's status does not show yet.
    GOAL_RESEND_S = 2.0

    def goal(self, topic: str, msg, match) -> dict:
        """Publish a goal until the controller's status shows it (a message published just
        after its publisher matched the subscription can be lost); return the first status
        of the controller that has taken it."""
        n = len(self.client.status)
        return send_until(
            lambda: self.client.pub(topic, msg),
            lambda: self.client.find_status(
                lambda s: match(s.get('goal') or {}) and s.get('time_constant_s') is not None, n),
            WAIT, self.GOAL_RESEND_S, what=f'controller taking the goal on {topic}')

    def run_for(self, t_end: float) -> None:
        """Wait until the simulation reaches ``t_end`` (s, simulated)."""
        remaining = t_end - self.client.sim_now()
        rate = LOCKSTEP_MIN_RATE if self.lockstep else WALL_PACED_RTF[self.model] / 4.0
        self.client.wait_sim_time(t_end, timeout=30.0 + remaining / rate,
                                  procs=self.procs)

    def dynamics_diagnostics(self) -> dict:
        for arr in reversed(list(self.client.diagnostics)):
            for st in arr.status:
                if st.name.endswith(': dynamics'):
                    return {kv.key: kv.value for kv in st.values}
        return {}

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


@pytest.fixture(scope='module')
def averaged_system(tmp_path_factory):
    # travel_side 1 (not the default, either side) so that the side check shows.
    sys_ = System(tmp_path_factory.mktemp('averaged'), controller={'travel_side': 1})
    yield sys_
    sys_.close()


# --------------------------------------------------------------------------- measurements

#: Angular frequency of the default robot's forcing (20 Hz): the full model wobbles at it.
OMEGA = 2 * math.pi * 20


def trend(t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``[mean, slope]`` of ``values`` at ``t``, the forcing's harmonics fitted out."""
    return harmonic_trend(t, values, OMEGA)


def travel_errors(poses: np.ndarray, goal: float, window_s: float, step_s: float):
    """``(window centres, |direction of travel - goal|)`` over sliding windows (trend of the
    positions)."""
    t = poses[:, 0]
    centres, errs = [], []
    end = t[0] + window_s
    while end <= t[-1] + 1e-9:
        i1 = int(np.searchsorted(t, end, side='right'))
        i0 = int(np.searchsorted(t, end - window_s, side='left'))
        if i1 - i0 >= 3:
            vx, vy = trend(t[i0:i1], poses[i0:i1, 1:3])[1]
            centres.append(end - window_s / 2)
            errs.append(abs(wrap_angle(math.atan2(vy, vx) - goal)))
        end += step_s
    return np.array(centres), np.array(errs)


def yaw_errors(poses: np.ndarray, goal: float, window_s: float, step_s: float):
    t, yaw = poses[:, 0], np.unwrap(poses[:, 3])
    centres, errs = [], []
    end = t[0] + window_s
    while end <= t[-1] + 1e-9:
        sel = (t >= end - window_s) & (t <= end)
        if sel.sum():
            centres.append(end - window_s / 2)
            errs.append(abs(wrap_angle(float(np.mean(yaw[sel])) - goal)))
        end += step_s
    return np.array(centres), np.array(errs)


def settle_time(centres: np.ndarray, errs: np.ndarray, tol: float) -> float:
    """First window centre after which every window is within ``tol`` (inf if the last is
    not)."""
    bad = np.flatnonzero(errs > tol)
    if bad.size == 0:
        return float(centres[0])
    if bad[-1] == len(errs) - 1:
        return math.inf
    return float(centres[bad[-1] + 1])


def course_window(tau: float) -> float:
    """Fit window: a quarter of the time constant, and at least 2 s (40 forcing periods, so the
    full model's wobble averages out)."""
    return max(0.25 * tau, 2.0)


def hold_until_settled(system: System, t0: float, tau: float, errors, tol: float,
                       window_s: float, max_tau: float = 6.5):
    """Let the goal run until its error has stayed within ``tol`` for a confirmation span
    (half a time constant, and three fit windows), or ``max_tau`` time constants pass.
    ``errors(poses)`` gives ``(window centres, errors)``. Returns ``(settle time after t0,
    largest error over the confirmation span, t_end)``."""
    confirm = max(0.5 * tau, 3 * window_s)
    t_max = t0 + max_tau * tau
    t_end = t0
    while True:
        t_end = min(t_end + max(confirm / 2, 2.0), t_max)
        system.run_for(t_end)
        centres, errs = errors(system.client.pose_array(t0, t_end))
        if len(errs):
            settle = settle_time(centres, errs, tol)
            if settle <= t_end - confirm or t_end >= t_max:
                final = errs[centres >= t_end - confirm]
                return settle - t0, float(final.max()) if final.size else math.inf, t_end


def drive_courses(system: System, courses_deg, tol: float, settle_tau_max: float = 5.0
                  ) -> list[dict]:
    """Command each course in turn; return per goal the plant's time constant, the settle
    time and the final error, measured from the poses (and the controller's time constant,
    for the record)."""
    out = []
    for c_deg in courses_deg:
        c = wrap_angle(math.radians(c_deg))
        st = system.goal('course_goal', Float64(data=c),
                         lambda g: g.get('kind') == 'course' and abs(g['rad'] - c) < 1e-9)
        assert st['feasible'], st
        tau, t0 = system.plant_tau('course', c), system.effect_time(st)
        if system.lockstep:     # the first command too, however long it took to deliver
            assert t0 == pytest.approx(st['stamp_s'], abs=1e-9), (c_deg, t0, st['stamp_s'])
        w = course_window(tau)
        settle, final, _ = hold_until_settled(
            system, t0, tau, lambda poses: travel_errors(poses, c, w, w / 5), tol, w)
        out.append({'course_deg': c_deg, 'tau_s': round(tau, 2),
                    'controller_tau_s': round(st['time_constant_s'], 2),
                    'settle_s': round(settle, 1),
                    'settle_tau': round(settle / tau, 2),
                    'final_error_deg': round(math.degrees(final), 3)})
    for r in out:
        assert r['settle_tau'] <= settle_tau_max and r['final_error_deg'] <= math.degrees(tol), \
            f'course goals: {out}\ncontroller stderr:\n{system.controller.stderr[-3000:]}'
    return out


# --------------------------------------------------------------------------- tests

#: A reversal first (20 -> 200 deg), then the other quadrants, then a second reversal.
COURSES_DEG = (20.0, 200.0, 110.0, -70.0)


def test_course_goals_settle_within_five_time_constants(averaged_system):
    rows = drive_courses(averaged_system, COURSES_DEG, tol=1 * DEG)
    print('averaged plant:', rows)


def test_heading_goals_settle(averaged_system):
    sysm = averaged_system
    for h_deg in (-60.0, 100.0, 60.0):
        h = math.radians(h_deg)
        st = sysm.goal('heading_goal', Float64(data=h),
                       lambda g: g.get('kind') == 'heading' and abs(g['rad'] - h) < 1e-9)
        tau, t0 = sysm.plant_tau('heading', h), sysm.effect_time(st)
        if h_deg == 60.0:
            # At 60 deg the robot can only travel along -sigma: travel_side 1 is reported as
            # infeasible, and the heading is held all the same.
            assert not st['feasible'] and 'only travel along -sigma' in st['reason']
        else:
            assert st['feasible'], st
        settle, final, _ = hold_until_settled(
            sysm, t0, tau, lambda poses: yaw_errors(poses, h, 1.0, 0.5), 1 * DEG, 1.0)
        assert settle <= 5 * tau, (h_deg, settle, tau)
        assert math.degrees(final) <= 1.0, (h_deg, math.degrees(final))


def test_non_finite_goal_is_rejected_and_the_goal_kept(averaged_system):
    sysm = averaged_system
    c = math.radians(110.0)
    sysm.goal('course_goal', Float64(data=c),
              lambda g: g.get('kind') == 'course' and abs(g['rad'] - c) < 1e-9)
    n = len(sysm.client.status)
    for bad in (math.nan, math.inf):
        sysm.client.pub('course_goal', Float64(data=bad))
        sysm.client.pub('heading_goal', Float64(data=bad))
    wait_for(lambda: 'rejected' in sysm.controller.stderr, WAIT, what='a rejection warning')
    assert 'keeping the current goal' in sysm.controller.stderr
    # Later statuses still carry the course goal.
    wait_for(lambda: len(sysm.client.status) > n + 5, WAIT, what='statuses')
    for s in sysm.client.status[n:]:
        assert s['goal'] == {'kind': 'course', 'rad': pytest.approx(c)}


def test_infeasible_bounds_report_and_command_the_nearest(averaged_system):
    """A set speed no forcing within the amplitude bound reaches: reported infeasible, the
    fastest state at that course commanded (it still travels along the course), and the
    dynamics node rejects nothing."""
    sysm = averaged_system
    res = sysm.client.set_params('/heading_controller_node', speed_mode='set',
                                 target_speed_m_s=5e-6, max_amplitude_m_s2=150.0)
    assert all(r.successful for r in res), res
    try:
        c = math.radians(-70.0)
        n = len(sysm.client.status)
        sysm.goal('course_goal', Float64(data=c),
                  lambda g: g.get('kind') == 'course' and abs(g['rad'] - c) < 1e-9)
        st = sysm.client.wait_status(
            since=n, pred=lambda s: s.get('feasible') is False
            and 'target_speed_m_s' in (s.get('reason') or '')
            and (s.get('goal') or {}).get('rad') == pytest.approx(c), timeout=WAIT,
            what='an infeasible status')
        assert st['predicted_speed_m_s'] < 5e-6
        t0, tau = st['stamp_s'], st['time_constant_s']
        n_forcing = len(sysm.client.forcing)
        sysm.run_for(t0 + 3 * tau)
        sent = sysm.client.forcing[n_forcing:]
        assert sent and all(abs(a) <= 150.0 and abs(b) <= 150.0 and 1e-8 <= k <= 1e-3
                            for a, b, k in sent)
        # The dynamics node applied them: its diagnostics count no rejection.
        wait_for(lambda: sysm.dynamics_diagnostics().get('rejected_commands') == '0'
                 and float(sysm.dynamics_diagnostics().get('sim_time_s', 0)) > t0 + tau,
                 WAIT, what='dynamics diagnostics after the infeasible goal')
        assert 'rejected' not in sysm.dynamics.stderr
        # Nearest achievable: the course itself, at the fastest speed within the bounds.
        centres, errs = travel_errors(sysm.client.pose_array(t0 + 2 * tau, t0 + 3 * tau), c,
                                      course_window(tau), 1.0)
        assert math.degrees(errs.max()) <= 1.0
    finally:
        res = sysm.client.set_params('/heading_controller_node', speed_mode='fastest',
                                     max_amplitude_m_s2=300.0)
        assert all(r.successful for r in res), res


def test_control_rate_changed_at_run_time_takes_effect(averaged_system):
    """A new control_rate_hz set on the running node: its statuses (one per update) come at
    the new rate in simulated time, and at the old one again once restored."""
    sysm = averaged_system

    def status_rate(rate_hz: float) -> float:
        res = sysm.client.set_params('/heading_controller_node', control_rate_hz=rate_hz)
        assert all(r.successful for r in res), res
        wait_for(lambda: 'parameters applied: control_rate_hz' in sysm.controller.stderr,
                 WAIT, what='the applied parameter in the log')
        t0 = sysm.client.sim_now() + 1.0
        sysm.run_for(t0 + 10.0)
        with sysm.client.lock:
            stamps = [x['stamp_s'] for x in sysm.client.status if t0 <= x['stamp_s']]
        return (len(stamps) - 1) / (stamps[-1] - stamps[0])

    try:
        assert status_rate(CONTROL_HZ / 2) == pytest.approx(CONTROL_HZ / 2, rel=0.1)
    finally:
        assert status_rate(CONTROL_HZ) == pytest.approx(CONTROL_HZ, rel=0.1)


def test_goal_pose_arrives_and_stops(averaged_system):
    sysm = averaged_system
    t, x, y, _ = sysm.client.poses[-1]
    gx, gy = x - 40e-6, y + 30e-6                      # 50 um away, behind-left
    msg = PoseStamped()
    msg.header.frame_id = 'odom'
    msg.pose.position.x, msg.pose.position.y = gx, gy
    msg.pose.orientation.w = 1.0
    n = len(sysm.client.status)
    st = sysm.goal('goal_pose', msg, lambda g: g.get('kind') == 'pose'
                   and g['x_m'] == pytest.approx(gx) and g['y_m'] == pytest.approx(gy))
    # 50 um when sent; the controller's distance is the one from the pose of its update (in
    # lockstep simulated time runs on while the goal is in flight, and the robot with it).
    with sysm.client.lock:
        _, xs, ys, _ = min(sysm.client.poses, key=lambda p: abs(p[0] - st['stamp_s']))
    assert math.hypot(gx - x, gy - y) == pytest.approx(50e-6, rel=1e-9)
    assert st['distance_to_goal_m'] == pytest.approx(math.hypot(gx - xs, gy - ys), rel=0.05)
    arrived = sysm.client.wait_status(lambda s: s.get('arrived'), 90.0, what='arrival',
                                      since=n)
    wait_for(lambda: sysm.client.forcing and sysm.client.forcing[-1][:2] == (0.0, 0.0), WAIT,
             what='zero forcing')
    t_arr = arrived['stamp_s']
    sysm.run_for(t_arr + 20.0)
    # Stopped within the tolerance (20 um default) and stays there.
    after = sysm.client.pose_array(t_arr + 1.0)
    d = np.hypot(after[:, 1] - gx, after[:, 2] - gy)
    assert d.max() <= 20e-6
    assert np.ptp(after[:, 1]) < 1e-9 and np.ptp(after[:, 2]) < 1e-9
    assert sysm.client.forcing[-1][:2] == (0.0, 0.0)


def test_status_and_diagnostics_carry_the_state(averaged_system):
    """With a goal of its own (whatever ran before), the status and the diagnostics carry the
    chosen state."""
    sysm = averaged_system
    h = math.radians(-60.0)
    n_diag = len(sysm.client.diagnostics)
    s = sysm.goal('heading_goal', Float64(data=h),
                  lambda g: g.get('kind') == 'heading' and abs(g['rad'] - h) < 1e-9)
    for key in ('mode', 'goal', 'phi0', 'Phi', 'predicted_speed_m_s', 'time_constant_s',
                'heading_rad', 'feasible', 'reason', 'forcing', 'stamp_s'):
        assert key in s, key
    assert s['mode'] == 'heading' and s['phi0'] == pytest.approx(h, abs=1e-9)
    # The control rate it reports is the one its status messages show: those of the last 20
    # simulated seconds (the controller's own window is its last 2 wall seconds: in lockstep
    # every control period has its update, so the two agree; 30 % as when the run was paced
    # in wall time), and not above the one configured.
    with sysm.client.lock:
        stamps = [x['stamp_s'] for x in sysm.client.status if s['stamp_s'] - 20.0 < x['stamp_s']
                  <= s['stamp_s']]
    counted = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert s['achieved_control_rate_hz'] == pytest.approx(counted, rel=0.3)
    assert s['achieved_control_rate_hz'] <= 1.1 * CONTROL_HZ

    def controller_diag():
        for arr in reversed(list(sysm.client.diagnostics)[n_diag:]):
            for st in arr.status:
                if st.name.endswith(': heading controller'):
                    kv = {kv.key: kv.value for kv in st.values}
                    if kv.get('mode') == 'heading':
                        return kv
        return None
    kv = wait_for(controller_diag, WAIT, what='controller diagnostics of the heading goal')
    assert {'phi0', 'feasible', 'reason', 'mode', 'achieved_control_rate_hz'} <= set(kv)
    assert float(kv['phi0']) == pytest.approx(h, abs=1e-6)


def test_full_model_plant(tmp_path):
    # Paced in wall time, not in lockstep: in lockstep every update is made from the pose at
    # a schedule's end, and a control period (0.4 s) is a whole number of forcing periods
    # (8 at 20 Hz), so each update sees the full model's wobble at the same phase; the
    # reversal then settles in 5.4 time constants (every run alike: lockstep is exact).
    sysm = System(tmp_path, model='full', lockstep=False)
    try:
        rows = drive_courses(sysm, (20.0, 200.0, 110.0), tol=2 * DEG)
        print('full plant:', rows)
    finally:
        sysm.close()


def test_twenty_percent_mismatch(tmp_path):
    """The controller believes a viscosity 20% higher, an excess mass 20% lower and a sphere 1
    20% larger than the plant's (its model turns slower and predicts headings a few degrees
    off): the courses still settle within five of the plant's own time constants."""
    mismatch = {'viscosity_pa_s': 1.2e-3, 'excess_mass_kg': 6.4e-12, 'radius1_m': 31.2e-6}
    sysm = System(tmp_path, controller=mismatch)
    try:
        rows = drive_courses(sysm, COURSES_DEG, tol=1 * DEG)
        print('mismatched model:', rows)
    finally:
        sysm.close()


def test_rod_robot(tmp_path):
    """The rod robot (sin phi0 = -gamma b): course goals, and a heading beyond what the
    amplitude bound can tilt it to, reported infeasible with the nearest heading commanded."""
    sysm = System(tmp_path, dynamics={'robot_type': 'rod'},
                  controller={'robot_type': 'rod', 'max_amplitude_m_s2': 100.0})
    try:
        # Within |sin phi0| <= gamma * 100 ~ 0.49: headings near the forcing axis, so courses
        # near +-90 deg (a reversal).
        rows = drive_courses(sysm, (110.0, -70.0), tol=1 * DEG)
        print('rod:', rows)
        h = math.radians(60.0)
        st = sysm.goal('heading_goal', Float64(data=h),
                       lambda g: g.get('kind') == 'heading' and abs(g['rad'] - h) < 1e-9)
        assert not st['feasible'] and 'max_amplitude_m_s2' in st['reason'], st
        nearest, tau, t0 = st['phi0'], sysm.plant_tau('heading', h), st['stamp_s']
        assert math.sin(nearest) < math.sin(h)
        n_forcing = len(sysm.client.forcing)
        settle, final, _ = hold_until_settled(
            sysm, t0, tau, lambda poses: yaw_errors(poses, nearest, 1.0, 0.5), 1 * DEG, 1.0)
        assert settle <= 5 * tau and math.degrees(final) <= 1.0, (settle, tau, final)
        sent = sysm.client.forcing[n_forcing:]
        assert sent and all(abs(a) <= 100.0 and abs(b) <= 100.0 and k == 75e-6
                            for a, b, k in sent)
        wait_for(lambda: sysm.dynamics_diagnostics().get('rejected_commands') == '0'
                 and float(sysm.dynamics_diagnostics().get('sim_time_s', 0)) > t0, WAIT,
                 what='dynamics diagnostics')
    finally:
        sysm.close()


def test_help_needs_no_ros_graph():
    out = subprocess.run([_exe('heading_controller_node'), '--help'], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0
    for name in ('max_amplitude_m_s2', 'speed_mode', 'travel_side', 'arrival_action'):
        assert name in out.stdout
